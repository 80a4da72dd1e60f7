# Tuned robust profile (issue 11): configs/robust.yaml with the gains and prefilter noise figures
# found by `companion tune`, a 50 deg tilt limit and the runtime's engage blend in the simulator.
# Everything else (thrust gain, observer form, anti-windup, plant) is robust.yaml's, whose
# comments below still say why. Numbers and commands: docs/robust_results.md "Tuned profile".
#
# How it was found (2026-12-19, 2 cores; tune database not shipped, the commands reproduce it):
# 1. By hand, from robust.yaml (companion tune's evaluation, 200 circle-noise runs, seed 1):
#    the nominal case 2 error is mostly the lag of the disturbance estimate (dist_noise 2 -> 8 and
#    K_p/K_v up: 0.061 -> 0.025 m), but those gains abort or diverge in the Monte Carlo from the
#    start transient (a 1 m/s velocity step at t = 0) and the noise: tilt 70 -> 50 deg and
#    sim.engage_blend_s 3 fixed that, K_q 2.5 (4: 24 of 200 diverge) kept long cables stable.
#    Start point: K_p 2.5, K_v 5, K_q 2.5, accel_noise 0.2, dist_noise 8 (the rest robust.yaml's).
# 2. companion tune --config START.yaml --storage sqlite:///tune.db --study r1 --out r1.yaml
#        --runs 200 --seed 1 --workers 2 --batch 8 --trials 200 --target-p95 0.1
#        --nominal circle=0.03
#    200 trials, best objective 0.772 (the start point 0.839). The 6 best trials flown on 1000
#    held-out runs (seed 0): only the 6th-ranked one, this file, had 0 failures (the others
#    1-5), so it was kept.
# 3. The same command from this file with --runs 600 --seed 2 --study r2 --trials 80: this
#    file scored 0.777 (0/600 failures, p95 0.078 m); r2's best (0.708, 0/600) failed 2 of the
#    held-out 1000, so it was not taken.
# Held out, companion montecarlo --config robust_tuned --scenario circle-noise --runs 1000:
#   seed 0: p95 0.078 m, median 0.051 m, 0 failures; seeds 3 / 4: p95 0.079 / 0.080 m,
#   2 / 1 failures (the light-quadrotor / strong-thrust corner, b = 1.9, at the start).
#   robust.yaml, same seeds: p95 0.123-0.126 m, median 0.073-0.074 m, 2 failures each.
# Case 2 (companion sim --config robust_tuned --scenario circle): steady RMSE 0.023 m
# (robust.yaml 0.061 m); hover 0.011, gust 0.030, payload-change 0.023, battery-sag 0.030 m.
#
# Not for: slack-gust (a persistent 6 N downburst, 3.4x hover thrust). This profile loses the
# load there 3 s after the cable is taut again (robust.yaml: 0.095 m): at that thrust the
# faster disturbance estimate (dist_noise 8.95) follows the load's swing and feeds it back, and
# the swing grows. A third stage with --nominal slack-gust=0.1 (96 trials) found nothing that
# keeps case 2 <= 0.03 m and the Monte Carlo failures near 0; the best compromise measured,
# dist_noise 4.5 with K_p 1.6 (slack-gust 0.057 m, case 2 0.0285 m), fails 9 of the 1000
# held-out runs. On a vehicle the supervisor hands back on a slack cable in any case.
#
vehicle:            # what the controller knows (nominal), as the paper: the load mass is 80 % off
  quad_mass: 0.21
  load_mass: 0.09
  cable_length: 0.6
controller:
  type: proposed
  # Tuned (header). Theorem 1's sufficient conditions hold: K_p > 0.5, K_v > 2, K_q > 2,
  # K_omega > 1.5. K_v/K_p is 4.8 (robust.yaml 2.5): a well-damped load position loop that
  # answers the velocity more than the (noisier) position. K_q stays low: loop 3 is the one that
  # goes unstable with long cables and strong thrust (K_q 4: 24 of 200 runs diverge).
  gains: {k_p: 1.351, k_v: 6.45, k_q: 2.759, k_omega: 15.37, k_f: 15.74, k_fgamma: 7.586}
  # Online thrust gain b_hat = k_T m_A0/m_A (control/prefilter.py): for the first calibrate_time s
  # it is the only vertical unknown (the prefilter's d_z held at 0, its vertical correction goes to
  # b_hat), learning only with the cable within max_tilt_deg of vertical (on the saturation circle
  # the tilted load drag otherwise drove it to its 2.5 clamp); then b_hat is held and d_z is a
  # disturbance state again (at constant thrust a vertical force looks like a gain: learning all
  # flight put slack-gust's downburst into b_hat, 0.18 -> 1.45 m). Loop 2 uses m_A0/b_hat, the
  # filter and the omega-DO b_hat F_o. Without it the light/long/strong corner (b = 1.98) flies
  # away (474 m) and 13 of 200 circle Monte Carlo runs fail. scale_loop4 (m_Q l/b_hat in loop 4)
  # measured worse on case 2 (0.071 -> 0.094 m): off.
  # method: calibrate, not rls (continuous IV-RLS on a 3 % thrust dither, control/thrust_gain.py):
  # rls flies the same (payload-change 0.055 vs 0.057 m, battery-sag 0.072 vs 0.073 m, circle-noise
  # seeds 0-3 within 0.003 m) but its b_hat wanders ~18 % rms under case 3's noise and the circle-
  # noise Monte Carlo fails 3 of 200 (calibrate: 0). docs/robust_results.md "Continuous thrust gain".
  thrust_gain:
    enabled: true
    method: calibrate
    b_min: 0.5
    b_max: 2.5
    max_rate: 5.0
    max_tilt_deg: 20.0
    calibrate_time: 3.0
    scale_loop4: false
  # The omega-DO (38) keeps the paper's super-twisting form: omega is not noisy in case 3 and it
  # sees the applied force. The v-DO (25) is replaced by the prefilter's disturbance state below
  # (disturbance_feed), which is a linear estimator of the same Delta_F/m_A0 that does not
  # random-walk on velocity noise.
  observer: {k_d1: 6.749, k_d2: 12.91, variant: super-twisting}
  prefilter:
    enabled: true         # model-aided Kalman filter on [p_L, v_L, d, d_dot] (control/prefilter.py)
    sigma_p: 0.05         # assumed measurement noise = case 3's
    sigma_v: 0.1
    use_velocity: true    # fuse v_L too: position-only differentiation is noisier at 100 Hz
    # Trust in the model (9): with q, omega and the applied force known, the unmodelled part of
    # v_L_dot is small apart from Delta_F, which has its own states.
    accel_noise: 0.2821  # tuned (robust.yaml 0.05)
    # 'ramp': Delta_F has a rate state, so the load's drag, which rotates at 1 rad/s on the circle
    # (about 0.5 N through (m_Q/m_L) Pi_q Delta_l), is tracked with a second-order lag.
    dist_model: ramp
    dist_noise: 8.954     # tuned (robust.yaml 2): the Delta_F estimate's bandwidth, case 2's error
    disturbance_feed: true
    # 20 -> 30 with thrust_gain: d is then the true disturbance acceleration (the old d_z also held
    # -(b-1) g/b), and slack-gust's 6 N downburst is 23 m/s^2 (20: 0.82 m, 30: 0.095 m steady).
    max_dist: 30.0
  quad: {k1: 1.0, k2: 2.4, k_i: 1.5, k_f: 15.0}
  epsilon_t: -0.5
  init: input               # filters start at their inputs: no start-up kick
  # Thrust magnitude projected on the measured thrust axis (spec "Force to set point"): with a
  # lagging attitude, |F_cmd| turns sideways noise into lift (the ~1 m offset of case 3).
  project_thrust: true
  rate_feedforward: true    # the omega_Ld_dot feed-forward stays: without it case 3 gets worse
  target_filter_hz: 0.0     # measured: a low-pass on F_t costs case 2 more than it gives case 3
  feedforward_filter_hz: 0.0  # a low-pass here adds phase in loop 4 and destabilises it
  anti_windup:
    # Loop 1: |K_p e_p| <= 1.5 m/s. The 3 m step of case 1 otherwise asks for 67 deg of tilt and
    # 6.4 N; with it 47 deg and 5.1 N, settling 3.55 -> 3.72 s, steady error unchanged.
    max_approach_speed: 1.5
    # F_t clamped to the limits before q_t (27): the command filters follow a reachable cable
    # direction. This is what keeps configs/scenarios/saturation.yaml bounded with tight limits.
    saturate_targets: true
    # Off: the observers are fed the applied (saturated) force, so they do not wind up; freezing
    # them only hides the real disturbance while saturated (measured: no better).
    freeze_observers: false
limits:
  thrust_max: 20.0
  thrust_min: 0.1
  # 70 -> 50: below supervisor.tilt_abort_deg (60), so the noise peaks of the faster gains are
  # clipped instead of handing back: at 70, 111 of 1000 Monte Carlo runs reach 60 deg.
  tilt_max_deg: 50.0
plant:              # truth: the paper's Section 4 plant
  quad_mass: 0.21
  load_mass: 0.05
  cable_length: 0.6
  attitude_tau: 0.0666667
  thrust_max: 25.0
  tilt_max_deg: 80.0
  quad_disturbance:
    const: [0.2, 0.2, 0.0]
    amp: [0.3, 0.3, 0.0]
    freq: [0.5, 0.25, 0.0]
    phase: [0.0, 1.5707963, 0.0]
  load_drag: 0.1
sim:
  control_rate: 100.0
  truth_rate: 1000.0
  # Engage as companion run does (mission.blend_s 3): the reference blends from the load at rest
  # into the trajectory. Errors are still measured against the paper's p_Ld(t). Without it
  # (case 2's 1 m/s velocity step at t = 0) 38 of 1000 Monte Carlo runs fail.
  engage_blend_s: 3.0
