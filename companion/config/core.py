"""Config sections of the pure core: nominal vehicle, controller, limits, thrust model, plant truth,
simulation and scenario (reference, initial condition, noise)."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from .autopilot import ArduPilotParams, PX4Params
from .base import Strict

Vec3List = tuple[float, float, float]


class VehicleModel(Strict):
    """Nominal model: the only masses and length the controller knows."""

    quad_mass: float = Field(0.21, gt=0, description="m_Q, kg")
    load_mass: float = Field(0.09, gt=0, description="nominal load mass m_L0, kg")
    cable_length: float = Field(0.6, gt=0, description="l, m")
    gravity: float = Field(9.81, gt=0)


class ProposedGains(Strict):
    k_p: float = Field(0.8, gt=0)
    k_v: float = Field(1.5, gt=0)
    k_q: float = Field(5.0, gt=0)
    k_omega: float = Field(20.0, gt=0)
    k_f: float = Field(15.0, gt=0, description="cable-direction command filter (28)")
    k_fgamma: float = Field(15.0, gt=0, description="cable-rate command filter (34)")


class ObserverConfig(Strict):
    """Finite-time disturbance observers (18), (25), (38)."""

    enabled: bool = True
    k_d1: float = Field(6.0, ge=0)
    k_d2: float = Field(8.0, ge=0)
    # 'super-twisting' is the paper's; 'boundary-layer' replaces e/|e| by e/max(|e|, phi) so the
    # estimate stops chattering / random-walking on noise.
    variant: Literal["super-twisting", "boundary-layer"] = "super-twisting"
    boundary_layer: float = Field(0.05, gt=0, description="phi of the boundary-layer variant")
    output_filter_hz: float = Field(0.0, ge=0, description="low-pass on the estimate, 0 = off")
    max_force: float = Field(5.0, gt=0, description="clamp of |dist_F hat|, N (anti-windup)")
    max_moment: float = Field(50.0, gt=0, description="clamp of |dist_M hat|, rad/s^2")


class PrefilterConfig(Strict):
    """Model-aided Kalman filter of the load state ahead of the controller (control/prefilter.py).

    Off by default (the paper feeds the raw measurements). Noise figures are what the filter
    assumes, not what the simulator adds.
    """

    enabled: bool = False
    sigma_p: float = Field(0.05, gt=0, description="assumed std of the p_L measurement, m")
    sigma_v: float = Field(0.1, gt=0, description="assumed std of the v_L measurement, m/s")
    use_velocity: bool = Field(True, description="fuse the v_L measurement (else p_L only)")
    accel_noise: float = Field(
        0.5, gt=0, description="unmodelled acceleration, m/s^2/sqrt(Hz) (trust in the model)"
    )
    # Disturbance model: 'constant' (d is a random walk) or 'ramp' (d has a rate state, so a slowly
    # rotating disturbance is tracked with a second-order lag).
    dist_model: Literal["constant", "ramp"] = "constant"
    dist_noise: float = Field(
        2.0,
        gt=0,
        description="drive of d = Delta_F/m_A0: m/s^3/sqrt(Hz) (constant), m/s^4/sqrt(Hz) (ramp)",
    )
    # Feed the filter's d (= Delta_F hat / m_A0) to loop 2 instead of the v-DO's estimate.
    disturbance_feed: bool = False
    max_dist: float = Field(20.0, gt=0, description="clamp of |d|, m/s^2 (anti-windup)")


class QuadGains(Strict):
    """The paper's conventional quadrotor baseline ('quad')."""

    k1: float = Field(1.0, gt=0)
    k2: float = Field(2.4, gt=0)
    k_i: float = Field(1.5, ge=0)
    k_f: float = Field(15.0, gt=0)


class AntiWindupConfig(Strict):
    """Saturation handling beyond the force clamp of control/base.py (all off: the paper's)."""

    # Loop 1: |K_p e_p| <= this (m/s, 0 = off): a large position error asks for a bounded approach
    # speed instead of a force the vehicle cannot give.
    max_approach_speed: float = Field(0.0, ge=0)
    # Clamp the target force F_t to the limits before q_t (27), so the command filters (28), (34)
    # follow a reachable cable direction.
    saturate_targets: bool = False
    # Hold the disturbance estimates (DO integrators, prefilter's d) while the force is clipped.
    freeze_observers: bool = False


class ThrustGainConfig(Strict):
    """Online estimate ``b_hat`` of the thrust gain ``b = k_T m_A0 / m_A`` (the vehicle's acceleration
    per commanded newton over the nominal model's), off by default (the paper's nominal model).

    ``method: calibrate``: while ``b_hat`` learns (always, or the first ``calibrate_time`` s),
    ``b`` is the only vertical unknown: the prefilter's vertical disturbance state is held at zero and its vertical correction
    updates ``b_hat`` instead (d_z = (b - b_hat) r_z with ``r_z = (q.F_o) q_z / m_A0``). The
    prefilter and the omega-DO are fed ``b_hat F_o``; loop 2's ``m_A0`` becomes ``m_A0 / b_hat``
    (and loop 4's / (31)'s ``m_Q l`` with ``scale_loop4``).
    ``method: rls``: after the calibration window (if any) ``b_hat`` is tracked all flight by
    least squares with forgetting on a small thrust dither (control/thrust_gain.py) and the
    prefilter's ``d_z`` stays a disturbance state.
    Both need ``prefilter.enabled`` and ``prefilter.disturbance_feed`` (else ``b_hat`` stays 1).
    ``method: observer`` (the deployment path: no prefilter, the v-DO (25) as the disturbance
    estimate; control/thrust_gain.py ``ThrustGainObserver``): ``b_hat`` takes over the v-DO's
    vertical estimate with time constant ``observer_tau`` (the DO's state is moved into ``b_hat``,
    so the modelled acceleration is continuous), rate-limited to ``observer_max_rate`` and
    clamped to ``[b_min, b_max]``; loop 2's ``m_A0`` becomes ``m_A0 / b_hat`` and both DOs are fed
    ``b_hat F_o``. ``engage_from_hover``: ``b_hat`` starts at the ratio of the hover throttle the
    thrust model assumes to the one the autopilot was flying with at engagement (when known).
    """

    enabled: bool = False
    # 'calibrate': b_hat is learnt by the prefilter from its vertical correction (below, with
    # calibrate_time). 'rls': recursive least squares with forgetting on [b, d_z] all flight
    # (control/thrust_gain.py), the prefilter's d_z always a disturbance state.
    # 'observer': from the v-DO's vertical estimate, no prefilter (the deployment profiles).
    method: Literal["calibrate", "rls", "observer"] = "calibrate"
    b_min: float = Field(0.5, gt=0, description="lower clamp of b_hat")
    b_max: float = Field(2.5, gt=0, description="upper clamp of b_hat")
    max_rate: float = Field(5.0, gt=0, description="rate limit of b_hat, 1/s")
    # The vertical correction is divided by r_z: no update while |r_z| < min_accel g.
    min_accel: float = Field(0.3, gt=0, le=1.0, description="fraction of g")
    gain: float = Field(1.0, gt=0, description="multiplier of the filter's d-gain for b_hat")
    scale_loop4: bool = Field(False, description="loop 4 and (31) use m_Q l / b_hat")
    max_tilt_deg: float = Field(89.0, gt=0, le=90.0, description="b_hat learns within this")
    # 0: b_hat learns all flight and is the only vertical unknown. > 0: it learns for this long
    # after reset, then is held and the prefilter's d_z is a disturbance state again (a constant
    # vertical force and a gain change look alike at constant thrust).
    calibrate_time: float = Field(0.0, ge=0, description="s")
    track_rate: float = Field(
        0.0, ge=0, description="after calibration: share of d_z to b_hat, 1/s"
    )
    # method 'rls' (control/thrust_gain.py): min_accel and max_tilt_deg gate its samples,
    # b_min/b_max clamp it; with calibrate_time > 0 it starts from the calibrated b_hat.
    forget_time: float = Field(
        20.0, gt=0, description="rls: memory h/(1-lambda), s (lambda = exp(-h/forget_time))"
    )
    rls_max_rate: float = Field(0.1, gt=0, description="rls: rate limit of b_hat, 1/s")
    filter_tau: float = Field(0.05, gt=0, description="rls: band-pass low-pass (2 stages), s")
    highpass_tau: float = Field(0.5, gt=0, description="rls: band-pass high-pass, s")
    noise: float = Field(0.5, gt=0, description="rls: initial residual std in the band, m/s^2")
    b_std: float = Field(0.1, gt=0, description="rls: prior std and covariance bound of b_hat")
    gate: float = Field(
        4.0, gt=0, description="rls: samples with a residual beyond gate x its rms are dropped"
    )
    # The excitation that makes b identifiable (control/thrust_gain.py): T (1 + dither sin wt).
    dither: float = Field(0.03, ge=0, lt=0.5, description="rls: thrust dither, fraction")
    dither_hz: float = Field(2.0, gt=0, description="rls: dither frequency, Hz")
    thrust_lag: float = Field(
        0.0, ge=0, description="rls: lag of the applied thrust behind the command, s"
    )
    observer_tau: float = Field(
        1.5, gt=0, description="observer: time constant of b_hat taking over the v-DO's d_z, s"
    )
    observer_max_rate: float = Field(0.3, gt=0, description="observer: rate limit of b_hat, 1/s")
    observer_headroom: float = Field(
        0.2,
        ge=0,
        description="observer: b_hat >= m_A0 g (1 + this) / limits.thrust_max (hover thrust "
        "headroom below the limit)",
    )
    # None: the learning gate is at limits.thrust_max / (1 + observer_headroom), as before this
    # key. A smaller value lets b_hat learn a vehicle that hovers close to observer_headroom's
    # floor (its circle's thrust rises above the hover by a few per cent).
    observer_gate_headroom: float | None = Field(
        None,
        ge=0,
        le=1.0,
        description="observer: no learning while the thrust command is above "
        "limits.thrust_max / (1 + this); null = observer_headroom",
    )
    # 'full': loop 2 entirely in the vehicle's newtons (m_A0 / b_hat); 'no-boost': with
    # b_hat < 1 only gravity, feed-forward and the disturbance are, the feedback stays at m_A0
    # (weaker rotors also give a slower attitude loop: the outer loops must not speed up).
    observer_feedback: Literal["full", "no-boost"] = "no-boost"
    engage_from_hover: bool = Field(
        True,
        description="observer: b_hat starts at the thrust model's hover throttle over the "
        "autopilot's own hover throttle at engagement (1 when unknown)",
    )

    @model_validator(mode="after")
    def _gate_above_floor(self) -> ThrustGainConfig:
        # A gate below b_hat's floor would stop the learning before b_hat can reach the floor.
        g = self.observer_gate_headroom
        if g is not None and g > self.observer_headroom:
            raise ValueError(
                f"controller.thrust_gain.observer_gate_headroom: {g} is above observer_headroom "
                f"{self.observer_headroom}: the learning would stop (thrust above thrust_max / "
                f"(1 + {g})) before b_hat reaches its floor (a hover at thrust_max / "
                f"(1 + {self.observer_headroom})); use at most {self.observer_headroom}"
            )
        return self


class ControllerConfig(Strict):
    type: Literal["proposed", "no-do", "quad"] = "proposed"
    gains: ProposedGains = ProposedGains()
    observer: ObserverConfig = ObserverConfig()
    quad: QuadGains = QuadGains()
    epsilon_t: float = Field(-0.5, lt=0, description="upper bound of F_t,z (29), N")
    # 'input': command filters start at their inputs (no start-up kick); 'zero': the paper's.
    init: Literal["input", "zero"] = "input"
    # Thrust magnitude projected on the measured thrust axis when a fresh attitude is known.
    project_thrust: bool = False
    # Feed-forward of omega_Ld derivative in loop 4 (the paper's); can be turned off for noise.
    rate_feedforward: bool = True
    # Low-pass (Hz, 0 = off) of the target force F_t ahead of the command filter (28), and of the
    # omega_Ld_dot feed-forward of loop 4 (36)-(41): the two places velocity noise is amplified.
    target_filter_hz: float = Field(0.0, ge=0)
    feedforward_filter_hz: float = Field(0.0, ge=0)
    anti_windup: AntiWindupConfig = AntiWindupConfig()
    # Inner-loop lead (set-point conversion, with a fresh measured attitude): the attitude set
    # point's body z axis is b3_cmd + k (b3_cmd - b3_measured), so an autopilot whose attitude
    # loop is a first-order lag of bandwidth w reaches the command with bandwidth (1 + k) w.
    attitude_lead: float = Field(0.0, ge=0, le=5)
    # Use the measured cable length |p_L - p_Q| (low-passed at this frequency, Hz) instead of
    # vehicle.cable_length in loops 3-4, (31) and the omega-DO; 0 = the nominal length. Mocap
    # measures both bodies, so the length is known in flight even when the YAML is off.
    cable_length_filter_hz: float = Field(0.0, ge=0)
    # Body-rate feed-forward in SET_ATTITUDE_TARGET: the attitude set point's own rate (finite
    # difference, low-passed at this frequency, Hz); 0 = rates ignored (type_mask).
    rate_ff_hz: float = Field(0.0, ge=0)
    # Feed-forward of the reference's jerk through the command filter (28): omega_d gets
    # q_t x q_t_dot of the reference part of F_t (m_A0 j_d, j_d the finite difference of the
    # reference acceleration), so the filtered cable direction does not lag a moving reference
    # by 1/K_f. The reference is analytic (no measurement noise enters); |j_d| is clamped.
    reference_jerk_ff: bool = False
    # m/s^3: |j_d| fed forward is clamped here. A designed profile sizes it to the circle it was
    # designed for (design/profile.py): an engage blend's larger jerk (the hover check's 3 m move
    # in 3 s: 6.6 m/s^3) fed forward in full drove long cables to the tilt limit.
    reference_jerk_ff_max: float = Field(20.0, gt=0)
    # Reference preview (s, 0 = off): the feed-forward terms (the reference acceleration in
    # loop 2 and the jerk of reference_jerk_ff; the quad baseline's reference velocity) are
    # sampled this far ahead, while the errors stay against the reference now. The reference is
    # known ahead of time, so this compensates the inner loop's lag and the loop's delays
    # without changing the loop itself (docs/design.md "Reference preview").
    reference_preview_s: float = Field(0.0, ge=0.0, le=1.0)
    # The vehicle's linear body drag (N per m/s), fed forward on the reference velocity (taken
    # reference_preview_s ahead) as a force on the vehicle, F += c v_d, and the same drag at the
    # reference velocity in the observers' known force, so they learn only its error and it is
    # not compensated twice. A function of the reference only: at rest nothing changes. 0 = off.
    drag_ff: float = Field(0.0, ge=0.0, le=20.0, description="N/(m/s)")
    # The drag is a force, the command is in newtons of the nominal thrust model: the drag fed
    # forward is c v_d / k_T, k_T the rotors' thrust scale. A thrust-gain estimate b_hat
    # (thrust_gain) is k_T m_A0 / m_A and cannot tell a thrust error from a mass error, so k_T is
    # taken as b_hat ** drag_ff_thrust_share: 1 = b_hat is all thrust (the mass is right), 0 =
    # all mass, 0.5 = the even split, the least error when both are as uncertain (docs/design.md
    # "Light vehicles (run 166)"). Without an estimate b_hat = 1 and this does nothing.
    drag_ff_thrust_share: float = Field(1.0, ge=0.0, le=1.0)
    prefilter: PrefilterConfig = PrefilterConfig()
    thrust_gain: ThrustGainConfig = ThrustGainConfig()

    @model_validator(mode="after")
    def _thrust_gain_source(self) -> ControllerConfig:
        tg, pf = self.thrust_gain, self.prefilter
        if tg.enabled and tg.method == "observer" and pf.enabled and pf.disturbance_feed:
            raise ValueError(
                "controller.thrust_gain.method observer learns b_hat from the v-DO, but "
                "controller.prefilter.disturbance_feed replaces the v-DO by the prefilter: use "
                "method calibrate or rls with the prefilter, or turn its disturbance_feed off"
            )
        return self


class Limits(Strict):
    """What the command path (and the safety gate) allows."""

    thrust_max: float = Field(6.0, gt=0, description="N")
    thrust_min: float = Field(0.3, ge=0, description="N")
    tilt_max_deg: float = Field(40.0, gt=0, le=89.0)
    saturate: bool = True

    @model_validator(mode="after")
    def _order(self) -> Limits:
        if self.thrust_min >= self.thrust_max:
            raise ValueError(
                f"thrust_min ({self.thrust_min}) must be below thrust_max ({self.thrust_max})"
            )
        return self


class ThrustModel(Strict):
    """Newtons <-> normalised throttle (0..1) of the autopilot.

    linear: throttle = hover_throttle * T / hover_thrust (hover_thrust defaults to m_A0 g);
    quadratic: T = max_thrust * throttle^2.

    ``hover_throttle`` None: ``companion run`` reads it from the autopilot at start
    (MPC_THR_HOVER / MOT_THST_HOVER) and refuses to engage without it; a value here overrides.
    ``angle_boost`` (ArduPilot ATC_ANGLE_BOOST = 1 multiplies the throttle by 1/cos(tilt)):
    'compensate' sends throttle * cos(tilt) so the boosted throttle is the one meant, 'refuse'
    does not fly until ATC_ANGLE_BOOST = 0.
    """

    kind: Literal["linear", "quadratic"] = "linear"
    hover_throttle: float | None = Field(None, gt=0, lt=1)
    angle_boost: Literal["compensate", "refuse"] = "compensate"
    hover_thrust: float | None = Field(None, gt=0, description="N; default m_A0 g")
    max_thrust: float = Field(8.0, gt=0, description="N at throttle 1 (quadratic)")
    throttle_min: float = Field(0.05, ge=0, le=1)
    throttle_max: float = Field(0.95, gt=0, le=1)


class QuadDisturbance(Strict):
    """Delta_q = const + amp * sin(freq t + phase) per axis (N). Paper: sin 0.5t, cos 0.25t."""

    const: Vec3List = (0.2, 0.2, 0.0)
    amp: Vec3List = (0.3, 0.3, 0.0)
    freq: Vec3List = (0.5, 0.25, 0.0)
    phase: Vec3List = (0.0, 1.5707963267948966, 0.0)


class GustConfig(Strict):
    """Wind gust force on the quadrotor: a step (1-cos ramp) and/or Dryden-like coloured noise."""

    step_force: Vec3List = (0.0, 0.0, 0.0)
    step_time: float = 1e9
    ramp_time: float = Field(0.5, gt=0)
    turbulence_sigma: float = Field(0.0, ge=0, description="N, per axis")
    turbulence_tau: float = Field(1.0, gt=0, description="s, correlation time")


class RigidBodyConfig(Strict):
    """The 6-DoF quadrotor (X frame) of ``plant.model: rigid-body`` (companion/model/rigid_body.py).

    Rotor i gives ``T_i = motor_thrust_max n_i^2`` and a drag torque ``motor_torque_max n_i^2``,
    where the normalised rotor speed ``n_i`` follows ``sqrt(f(u_i))`` with time constant
    ``motor_tau``, ``u_i`` the actuator output (0..1) and ``f`` the thrust curve
    ``f(s) = (1 - thrust_expo) s + thrust_expo s^2`` of ``s = (u - spin_min)/(spin_max - spin_min)``
    clamped to [0, 1] (linear: ``thrust_expo`` 0).
    """

    inertia: Vec3List = Field((0.025, 0.025, 0.030), description="diag(Jxx, Jyy, Jzz), kg m^2")
    arm_length: float = Field(0.2828, gt=0, description="centre to rotor, m (X frame, 45 deg)")
    motor_tau: float = Field(0.05, gt=0, description="rotor speed time constant, s")
    motor_thrust_max: float = Field(5.0, gt=0, description="thrust of one rotor at full speed, N")
    motor_torque_max: float = Field(0.1, ge=0, description="drag torque of one rotor, N m")
    thrust_expo: float = Field(0.0, ge=0, le=1, description="curvature of the thrust curve")
    spin_min: float = Field(0.0, ge=0, lt=1, description="actuator output where thrust starts")
    spin_max: float = Field(1.0, gt=0, le=1, description="actuator output of full thrust")
    body_drag: float = Field(1.0, ge=0, description="linear drag of the body, N/(m/s)")
    angular_drag: float = Field(0.025, ge=0, description="rotational damping, N m/(rad/s)")


class ThrustSag(Strict):
    """Battery sag: the true thrust scale falls linearly by ``fraction`` over ``duration`` s."""

    fraction: float = Field(0.0, ge=0, lt=1)
    start: float = Field(0.0, ge=0, description="s")
    duration: float = Field(60.0, gt=0, description="s")


class PayloadChange(Strict):
    """The load's true mass is multiplied by ``factor`` at ``time`` (a pick-up mid-flight)."""

    time: float | None = Field(None, ge=0, description="s; None = no change")
    factor: float = Field(1.5, gt=0)


class LoopDelays(Strict):
    """The loop's delays and the autopilot's sensing noise (issue 16): one model that the offline
    simulator, the simulated MAVLink vehicle and the physics server all apply
    (companion/model/sensing.py). Zero everywhere = the ideal loop of earlier releases.

    - mocap: the positions the companion receives are ``mocap_latency_s`` old and arrive at
      ``mocap_rate_hz`` (None: one frame per control cycle offline, the emitter's rate online);
    - attitude telemetry (``ATTITUDE_QUATERNION``, out of the autopilot's estimator): delayed by
      ``attitude_delay_s``, at ``attitude_rate_hz`` (None: every control cycle);
    - set point transport (companion -> autopilot): ``setpoint_delay_s``;
    - the autopilot's IMU: white gyro noise (``gyro_noise``, rad/s std per axis, FRD) on the rate
      loop's feedback, low-passed at ``gyro_cutoff_hz`` as the firmware's gyro filter does; the
      attitude estimate's error, a first-order Gauss-Markov rotation of ``attitude_noise_deg`` rms
      per axis and correlation time ``attitude_noise_tau_s``, seen by the inner loop and in the
      telemetry; white accelerometer noise (``accel_noise``, m/s^2 std per axis, FRD), used only
      where a firmware runs its own estimator on our IMU (the physics servers' HIL_SENSOR / JSON).
    """

    mocap_latency_s: float = Field(0.0, ge=0, le=0.5, description="s")
    mocap_rate_hz: float | None = Field(None, gt=0, le=2000, description="Hz; None: control rate")
    attitude_delay_s: float = Field(0.0, ge=0, le=0.5, description="s")
    attitude_rate_hz: float | None = Field(None, gt=0, le=2000, description="Hz; None: control")
    setpoint_delay_s: float = Field(0.0, ge=0, le=0.5, description="s")
    gyro_noise: Vec3List = Field((0.0, 0.0, 0.0), description="rad/s std per axis (FRD)")
    accel_noise: Vec3List = Field((0.0, 0.0, 0.0), description="m/s^2 std per axis (FRD)")
    gyro_cutoff_hz: float = Field(40.0, gt=0, description="the rate loop's gyro low-pass, Hz")
    attitude_noise_deg: float = Field(0.0, ge=0, le=20, description="deg rms per axis")
    attitude_noise_tau_s: float = Field(0.2, gt=0, description="s")

    @model_validator(mode="after")
    def _noise_levels(self) -> LoopDelays:
        for name in ("gyro_noise", "accel_noise"):
            v = getattr(self, name)
            if not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise ValueError(f"{name}: expected three finite standard deviations >= 0, got {v}")
        return self


class AxisResponse(Strict):
    """One axis of an identified attitude loop after a pure delay ``delay_s``: first order with
    bandwidth ``bandwidth_rad_s`` (1/time constant) when ``damping`` is None (the files written
    before it existed), else second order ``w^2 / (s^2 + 2 damping w s + w^2)`` of natural
    frequency ``w`` = ``bandwidth_rad_s``."""

    bandwidth_rad_s: float = Field(8.0, gt=0, le=200, description="rad/s")
    delay_s: float = Field(0.0, ge=0, le=0.5, description="s")
    damping: float | None = Field(
        None, gt=0, le=5, description="second order's damping ratio; None: first order"
    )


class IdentifiedInnerLoop(Strict):
    """``plant.inner_loop: identified``: the autopilot's attitude and thrust response as
    ``companion identify`` fits it from a flight log (per axis first or second order + delay)."""

    roll: AxisResponse = AxisResponse()
    pitch: AxisResponse = AxisResponse()
    yaw: AxisResponse = AxisResponse(bandwidth_rad_s=3.0)
    thrust: AxisResponse = AxisResponse(bandwidth_rad_s=20.0)


class PlantConfig(Strict):
    """Truth model of the simulator (may differ from the nominal 'vehicle').

    ``model``: 'paper' is the reduced model with the paper's first-order thrust-direction lag as
    its inner loop; 'rigid-body' is a 6-DoF quadrotor with rotors behind an autopilot inner loop
    (``inner_loop``: 'px4', 'ardupilot', or 'paper' = an ideal attitude that follows the paper's
    lag; 'identified' = per-axis first or second order + delay, ``identified``, as ``companion identify``
    fits it; 'auto' = the vehicle's wire personality). ``delays``: the loop's delays and the
    autopilot's sensing noise.
    """

    model: Literal["paper", "rigid-body"] = "paper"
    inner_loop: Literal["auto", "paper", "px4", "ardupilot", "identified"] = "auto"

    quad_mass: float = Field(0.21, gt=0)
    load_mass: float = Field(0.05, gt=0)
    cable_length: float = Field(0.6, gt=0)
    gravity: float = Field(9.81, gt=0)
    attitude_tau: float = Field(1.0 / 15.0, gt=0, description="thrust-direction lag, s")
    thrust_max: float = Field(8.0, gt=0, description="what the rotors can give, N")
    tilt_max_deg: float = Field(60.0, gt=0, le=89.0)
    thrust_scale: float = Field(1.0, gt=0, description="true thrust / commanded (model error)")
    quad_disturbance: QuadDisturbance = QuadDisturbance()
    load_drag: float = Field(0.1, ge=0, description="Delta_l = -c v|v| on x, y")
    gust: GustConfig = GustConfig()
    # Model the slack phase (load in free flight, cable inextensible above l) instead of stopping.
    slack_model: bool = True
    rigid_body: RigidBodyConfig = RigidBodyConfig()
    thrust_sag: ThrustSag = ThrustSag()
    payload_change: PayloadChange = PayloadChange()
    px4: PX4Params = PX4Params()
    ardupilot: ArduPilotParams = ArduPilotParams()
    identified: IdentifiedInnerLoop = IdentifiedInnerLoop()
    delays: LoopDelays = LoopDelays()

    @model_validator(mode="after")
    def _identified_needs_rigid_body(self) -> PlantConfig:
        if self.inner_loop == "identified" and self.model != "rigid-body":
            raise ValueError(
                "inner_loop: identified needs model: rigid-body (the paper plant has only the "
                "paper's first-order lag)"
            )
        return self


class NoiseConfig(Strict):
    sigma_p: float = Field(0.0, ge=0, description="m, on p_L fed to the controller")
    sigma_v: float = Field(0.0, ge=0, description="m/s, on v_L fed to the controller")


class ReferenceConfig(Strict):
    """hover: point. circle: p = center + [r cos wt, r sin wt, -climb t]. waypoints: minimum-snap-free
    minimum-jerk segments through [t, x, y, z] rows. csv: a file of t,x,y,z rows (smoothed)."""

    kind: Literal["hover", "circle", "waypoints", "csv"] = "hover"
    point: Vec3List = (2.0, 2.0, -1.0)
    center: Vec3List = (0.0, 0.0, -1.0)
    radius: float = Field(1.0, ge=0)
    omega: float = 1.0
    climb_rate: float = 0.1
    waypoints: list[tuple[float, float, float, float]] = []
    csv: str | None = None
    yaw: float = 0.0


class IdentifyExcitation(Strict):
    """Doublets added to the set point for ``companion identify`` (control/excitation.py): on each
    axis of ``axes`` in turn, ``+amplitude`` for ``doublet_s / 2`` then ``-amplitude`` as long,
    then ``gap_s`` at rest; the cycle over the axes runs ``repeats`` times from ``start_s`` of
    mission (scenario) time. Roll, pitch and yaw are rotations of the set point about its own
    body axes by ``amplitude_deg``; thrust multiplies the normalised thrust by
    ``1 +- thrust_fraction``. They are added after the controller, before the safety gate, so
    the tilt and throttle limits and the supervisor still apply."""

    enabled: bool = False
    axes: list[Literal["roll", "pitch", "yaw", "thrust"]] = ["roll", "pitch", "yaw", "thrust"]
    amplitude_deg: float = Field(4.0, gt=0, le=10.0, description="deg")
    thrust_fraction: float = Field(0.08, gt=0, le=0.25, description="of the sent thrust")
    doublet_s: float = Field(0.6, gt=0, le=5.0, description="s, both halves")
    gap_s: float = Field(1.4, ge=0, description="s at rest after each doublet")
    start_s: float = Field(4.0, ge=0, description="s of mission time")
    repeats: int = Field(3, ge=1, le=100)

    @property
    def duration_s(self) -> float:
        """Mission time at which the last doublet has ended."""
        return self.start_s + self.repeats * len(self.axes) * (self.doublet_s + self.gap_s)


class InitialCondition(Strict):
    """Start at rest with the load hanging below the quadrotor; at the reference start if None."""

    p_L: Vec3List | None = (0.0, 0.0, 0.0)
    v_L: Vec3List = (0.0, 0.0, 0.0)
    q: Vec3List = (0.0, 0.0, 1.0)


class ScenarioConfig(Strict):
    name: str = "hover"
    duration: float = Field(15.0, gt=0)
    reference: ReferenceConfig = ReferenceConfig()
    initial: InitialCondition = InitialCondition()
    noise: NoiseConfig = NoiseConfig()
    disturbances: bool = True
    steady_after: float = Field(5.0, ge=0, description="start of the steady RMSE window, s")
    # Identification doublets on the set point (companion identify), off by default.
    identify: IdentifyExcitation = IdentifyExcitation()
    # A run whose load gets this far from its reference has left any flight volume: it is
    # stopped and reported diverged (None: only non-finite states count).
    max_error_m: float | None = Field(5.0, gt=0, description="m")


class SimConfig(Strict):
    control_rate: float = Field(100.0, gt=0, le=2000)
    truth_rate: float = Field(1000.0, gt=0, le=20000)
    seed: int = 0
    # What the controller sees. 'truth': the plant's state (+ the scenario's noise), as the
    # paper. 'mocap': what `companion run` sees: both bodies' positions (+ mocap_noise_m) through
    # the runtime estimator (velocities, cable direction and rate: runtime/estimation.py, with the
    # `estimator` settings), sampled at the control rate, and the vehicle's attitude one control
    # period old (autopilot telemetry); the scenario's noise is added after the estimator.
    measurement: Literal["truth", "mocap"] = "truth"
    mocap_noise_m: float = Field(0.0, ge=0, description="std of each mocap position axis, m")
    # How the controller is engaged. 0: on the scenario's trajectory from t = 0, the load at rest
    # (the paper's cases: a velocity step at the start of the circle). > 0: as `companion run`
    # engages (mission.blend_s): the controller's reference starts at the load, at rest, and
    # blends into the trajectory over this many seconds. Errors are still measured against the
    # scenario's trajectory.
    engage_blend_s: float = Field(0.0, ge=0, description="s")
