# The identification mission (issue 16, item 3; docs/identify.md): hold the load 1 m up while
# roll, pitch, yaw and thrust doublets (4 deg, 8 % of the thrust, 0.6 s each, 1.4 s apart, six
# rounds, 48 s) are added to the set point after the controller. Six, not three: under px4-sih's
# IMU noise three rounds left roll's delay at 80 +- 29 ms (pitch 57 +- 12), six give 63 +- 13
# (pitch 60 +- 11), and the design from them meets the circle (docs/bringup.md). Fly it with the quad baseline and
# write the flight log that companion identify reads:
#   companion sim --config px4_mocap --vehicle-preset px4-sih --controller quad \
#     --scenario identify --flight-log ident.csv
#   companion identify ident.csv --config px4_mocap --vehicle-preset px4-sih --out vehicle.yaml
# After the doublets (52 s), legs of +-1 m along x then y (rest to rest, 2.5 s per 2 m: up to
# 1.5 m/s, 1.9 m/s^2) give the horizontal speed the body-drag fit needs
# (plant.rigid_body.body_drag; docs/identify.md).
name: identify
duration: 68.0
steady_after: 3.0
reference:
  kind: waypoints
  waypoints:
    - [0.0, 0.0, 0.0, -1.0]
    - [52.0, 0.0, 0.0, -1.0]
    - [53.5, 1.0, 0.0, -1.0]
    - [54.0, 1.0, 0.0, -1.0]
    - [56.5, -1.0, 0.0, -1.0]
    - [57.0, -1.0, 0.0, -1.0]
    - [58.5, 0.0, 0.0, -1.0]
    - [59.0, 0.0, 0.0, -1.0]
    - [60.5, 0.0, 1.0, -1.0]
    - [61.0, 0.0, 1.0, -1.0]
    - [63.5, 0.0, -1.0, -1.0]
    - [64.0, 0.0, -1.0, -1.0]
    - [65.5, 0.0, 0.0, -1.0]
initial: {p_L: null}
identify:
  enabled: true
  axes: [roll, pitch, yaw, thrust]
  amplitude_deg: 4.0
  thrust_fraction: 0.08
  doublet_s: 0.6
  gap_s: 1.4
  start_s: 4.0
  repeats: 6
