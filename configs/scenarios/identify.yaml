# The identification mission (issue 16, item 3; docs/identify.md): hold the load 1 m up while
# roll, pitch, yaw and thrust doublets (4 deg, 8 % of the thrust, 0.6 s each, 1.4 s apart, three
# rounds) are added to the set point after the controller. Fly it with the quad baseline and
# write the flight log that companion identify reads:
#   companion sim --config px4_mocap --vehicle-preset px4-sih --controller quad \
#     --scenario identify --flight-log ident.csv
#   companion identify ident.csv --config px4_mocap --vehicle-preset px4-sih --out vehicle.yaml
name: identify
duration: 30.0
steady_after: 3.0
reference: {kind: hover, point: [0.0, 0.0, -1.0]}
initial: {p_L: null}
identify:
  enabled: true
  axes: [roll, pitch, yaw, thrust]
  amplitude_deg: 4.0
  thrust_fraction: 0.08
  doublet_s: 0.6
  gap_s: 1.4
  start_s: 4.0
  repeats: 3
