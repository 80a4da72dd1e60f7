# Designed profile (companion design, issue 16): gains, attitude lead, tilt limit,
# observer clamp and hover throttle for the vehicle below; the rest is the base config.
#   companion design --config px4_mocap --vehicle-preset px4-sih --set vehicle.cable_length=1.0 --set plant.cable_length=1.0 --set vehicle.load_mass=0.05 --set plant.load_mass=0.05 --out configs/designed/px4-sih_1.0m.yaml
# Base: px4_mocap, vehicle preset px4-sih
# The vehicle values are written (vehicle.*): this file is self-contained for the vehicle
# it was designed for (the deployment files leave vehicle.quad_mass unset on purpose).
# Inputs:
#   vehicle: m_Q 1.0 kg, m_L 0.05 kg (m_L/m_Q 0.050), cable 1.0 m
#   thrust: limits.thrust_max 17.0 N (1.65 x weight)
#   inner loop (auto, fit to the px4 inner-loop model's 3 deg roll step): second order, natural frequency 10.42 rad/s, damping 1.00, delay 47.8 ms (fit rms 0.010 of the step)
#   thrust response (plant.rigid_body.motor_tau): 20.0 rad/s, delay 0.0 ms
#   delays: mocap path 22.2 ms (latency + half a frame + one 10 ms control period), attitude telemetry 24.0 ms, set point 4.0 ms
# Method (companion/design/, docs/design.md): the hover linearisation of loops 1-4 with
#   the estimator's filters, the attitude lead, the inner loop above and second-order Pade
#   delays (horizontal and vertical axes; observers not modelled); gains minimise the
#   predicted error on a 0.8 m circle at 1 m/s (reference jerk fed forward; clamped at 3.12 m/s^3 in flight) subject to
#   margins: nominal decay >= 0.3 1/s,
#   damping >= 0.15; each of m_Q, m_L, cable, thrust gain, inner-loop bandwidth at +-30 % alone
#   and the nominal point at 2x every delay: decay >= 0.05 1/s, damping >= 0.03.
#   Predicted circle RMSE: 0.117 m; margins met
#   Reference preview (controller.reference_preview_s, a feed-forward: the margins are the same): 0.265 s, the linear model's choice on the nominal circle with the body drag (1 N/(m/s), fed forward: controller.drag_ff) modelled: 0.028 m predicted
# Margins achieved (decay rate = -max Re(lambda), 1/s; damping = least zeta):
#   nominal: decay 0.448, damping 0.150
#   worst of the robust set: decay 0.161
#   (the full box, all 32 corners of the five errors at once, is reported, not required:)
#   worst of the 32 corners, nominal delays: decay -1.817, damping -0.344
#   worst of the 32 corners, 2x delays: decay -2.237, damping -0.452
#   worst corner: m_Q -30%, m_L -30%, l +30%, b +30%, w_att -30%, delays x2
#   delay margin at the nominal point: stable up to 2.33 x every delay
#   thrust gain at the nominal point: stable for 0.18-1.43 x nominal
# Proof's sufficient conditions (k_p > 0.5, k_v > 2, k_q > 2, k_omega > 1.5): met
# Not every corner of the full box is stable in the linear model (see above): the loop gain b m_A0/m_A spans 0.54-1.86 there
# Nonlinear hover check (offline sim; pass: <= 0.04 m and <= the quad baseline's 0.149 m + 0.005 m): margins x1: hover 0.030 m
# Reference preview on the offline mission-circle (the linear model leaves the observers out): 0.000 s 0.104 m, 0.133 s 0.050 m, 0.265 s 0.102 m; written: 0.133 s, hover with it 0.032 m
# Delay check (offline mission-circle at the mocap latency + 30 ms, 38 ms; pass: <= 0.08 m): 0.043 m
# Offline check (companion sim, engaged over 3 s; steady RMSE t >= 5 s):
#   hover: 0.032 m (quad baseline 0.144 m)
#   mission-circle: 0.050 m (quad baseline 0.235 m; with the preview and drag_ff 0.238 m)

vehicle: {quad_mass: 1.0, load_mass: 0.05, cable_length: 1.0, gravity: 9.81}
controller:
  type: proposed
  gains: {k_p: 0.745, k_v: 2.264, k_q: 2.471, k_omega: 3.526, k_f: 3.056, k_fgamma: 4.834}
  observer: {enabled: true, k_d1: 6.0, k_d2: 8.0, variant: boundary-layer, boundary_layer: 0.02, max_force: 5.0}
  epsilon_t: -0.5
  init: input
  project_thrust: true
  attitude_lead: 0.564
  cable_length_filter_hz: 1.0
  anti_windup: {max_approach_speed: 1.0, saturate_targets: true}
  reference_jerk_ff: true
  reference_jerk_ff_max: 3.12
  reference_preview_s: 0.133
  drag_ff: 1.0
  drag_ff_thrust_share: 0.5
  thrust_gain: {enabled: true, method: observer, scale_loop4: true, observer_feedback: full, observer_headroom: 0.15,
    observer_gate_headroom: 0.05}
limits: {thrust_max: 17.0, thrust_min: 2.0, tilt_max_deg: 35.0, saturate: true}
thrust_model: {kind: linear, hover_throttle: 0.515, throttle_min: 0.08, throttle_max: 0.9, hover_thrust: null}
mocap:
  format: qslm
  listen: 127.0.0.1:15005
  allow_from: [127.0.0.1]
  bodies: {vehicle: 1, load: 2}
  axes: ned
  rcvbuf_bytes: 1048576
mavlink:
  url: udpin:127.0.0.1:14540
  autopilot: px4
  source_system: 1
  source_component: 195
  target_system: 1
  target_component: 1
  signing_key_file: null
  heartbeat_timeout_s: 1.5
  arm: false
  handback_mode: posctl
  message_rates: {ATTITUDE_QUATERNION: 50.0}
  attitude_min_rate_hz: 20.0
estimator: {velocity_cutoff_hz: 14.514, cable_rate_cutoff_hz: 9.914, cable_length_tolerance: 0.1}
supervisor:
  mocap_hold_s: 0.1
  mocap_timeout_s: 0.5
  geofence_min: [-3.0, -3.0, -3.0]
  geofence_max: [3.0, 3.0, 0.0]
  tilt_abort_deg: 50.0
  slack_tension_n: 0.1
  slack_hold_s: 0.2
  floor_z: 0.0
  floor_margin_m: {vehicle: 0.5, load: 0.2}
mission:
  engage: pilot
  prestream_s: 1.2
  blend_s: 3.0
  duration: 30.0
  relative: true
  reference:
    kind: circle
    center: [0.0, 0.0, -1.2]
    radius: 0.8
    omega: 1.2566
    climb_rate: 0.0
    yaw: 0.0
forward: {enabled: false, message: odometry, rate_hz: 30.0, frame: local_frd}
runtime: {rate_hz: 100.0, trigger: clock, dry_run: false, log_dir: logs, attitude_fresh_s: 0.1}
sim: {measurement: mocap, mocap_noise_m: 0.0005}
vehicle_preset: px4-sih
plant: {cable_length: 1.0, load_mass: 0.05}
