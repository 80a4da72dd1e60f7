"""ArduPilot Copter's inner loop in GUIDED with SET_ATTITUDE_TARGET (issue 9 item 2).

A model with the firmware's structure, parameter names and defaults (ArduPilot master, checked
in its public source; parameters in :class:`companion.config.autopilot.ArduPilotParams`):

- ArduCopter/mode_guided.cpp ``ModeGuided::angle_control_run``: the quaternion and body rates of
  the last SET_ATTITUDE_TARGET go to ``input_quaternion``; with GUID_OPTIONS bit 3 the thrust goes
  to ``set_throttle_out(thrust, apply_angle_boost=true, PILOT_THR_FILT)``. Between messages the
  desired quaternion is carried forward by the body rates (``input_quaternion`` updates it).
- Scheduling (ArduCopter fast tasks at SCHED_LOOP_RATE): ``run_rate_controller`` ->
  ``motors_output`` -> ... -> ``update_flight_mode``; the rate loop therefore uses the rate target
  of the previous cycle and the mixer the previous cycle's throttle. The plant calls
  :meth:`ArduPilotInnerLoop.update` every 1 ms; a cycle runs each 1/SCHED_LOOP_RATE of
  accumulated time and the outputs are held in between.
- AC_AttitudeControl.cpp ``input_quaternion``: ``update_attitude_target`` (the target attitude
  integrates its own angular velocity), the feed-forward rates rotated by the desired attitude
  (``attitude_desired_quat * ang_vel_body``, as master has it: the identity at zero yaw and
  tilt), ``input_shaping_angle`` per axis = ``sqrt_controller(error, 1/ATC_INPUT_TC,
  ATC_ACCEL_x_MAX)`` + feed-forward, clamped to ATC_RATE_x_MAX, then slewed by ATC_ACCEL_x_MAX
  (ATC_RATE_FF_ENAB 0: the target jumps to the desired attitude);
  ``attitude_controller_run_quat``: ``thrust_heading_rotation_angles`` (thrust-vector error
  first, heading error second, the heading error clamped to what saturates the yaw rate loop,
  at most 45 deg), ``update_ang_vel_target_from_att_error`` (``sqrt_controller`` with
  ATC_ANG_x_P and half of ATC_ACCEL_x_MAX, held to 40..720 deg/s^2 roll/pitch, 10..120 yaw),
  ``ang_vel_limit``, the target rates rotated into the body frame and added, yaw feed-forward
  faded out for thrust errors of 30..60 deg (AC_ATTITUDE_THRUST_ERROR_ANGLE_RAD).
- AC_AttitudeControl_Multi.cpp ``rate_controller_run_dt`` with AC_PID ``update_all``
  (ATC_RAT_x_P/I/D/FF/IMAX/FLTT/FLTE/FLTD/PDMX/D_FF; the integrator only shrinks while the
  mixer flags that axis limited), ``update_throttle_rpy_mix`` (slew of the mix towards
  ATC_THR_MIX_MAX: ArduCopter's ``update_throttle_mix`` picks ``set_throttle_mix_max`` in
  flight when no descent is demanded), ``set_throttle_out`` / ``get_throttle_boosted`` (ANGLE
  BOOST uses the *measured* tilt: ``cos_tilt_target = cosf(_thrust_angle_rad)`` where
  ``_thrust_angle_rad`` is computed from ``attitude_body`` in ``thrust_vector_rotation_angles``;
  the inverted factor clamp(10 cos tilt, 0, 1) also from the measured attitude),
  ``get_throttle_avg_max``.
- AP_MotorsMatrix.cpp ``output_armed_stabilizing`` (quad X / + factors from the motor angles,
  ``normalise_rpy_factors`` to +-0.5; yaw limited first to the room of each motor at the best
  throttle, never below MOT_YAW_HEADROOM/1000; roll+pitch+yaw scaled only if they do not fit;
  throttle then moved as close to the request as the room allows, i.e. lowered to keep
  attitude authority), AP_MotorsMulticopter.cpp (``update_throttle_filter``, spool state
  THROTTLE_UNLIMITED, ``set_actuator_with_slew`` with MOT_SLEW_UP/DN_TIME,
  ``update_throttle_hover`` with MOT_HOVER_LEARN, time constant 10 s, at 100 Hz) and
  AP_Motors_Thrust_Linearization.cpp ``thrust_to_actuator`` (MOT_THST_EXPO, MOT_SPIN_MIN/MAX).

Not modelled: the SlewLimiter of ATC_RAT_x_SMAX (only 0 accepted), ATC_THR_G_BOOST (0 = off by
default), the notch filters, battery-voltage compensation (MOT_BAT_VOLT_MAX 0 = off), the
GUIDED 3 s set-point timeout, spool-up (the vehicle is flying), the hover learner's
climb-rate test (only its < 5 deg roll/pitch test: the model sees no velocity). The air-density
compensation of ``get_compensation_gain`` is ``air_density_ratio`` (1 = sea level).

Outputs: four actuator values 0..1 = (PWM - MOT_PWM_MIN)/(MOT_PWM_MAX - MOT_PWM_MIN), in
X_LAYOUT order (ArduPilot's motor numbers 1..4 for the quad X). Plain floats, no I/O.
"""

from __future__ import annotations

import math

from companion.config.autopilot import ArduPilotParams
from companion.geometry import quat_conj, quat_mul
from companion.types import Quat, Vec3

from .base import AttitudeTarget, BodyState, Motors

CDEG = math.pi / 18000.0  # centidegrees -> rad
THRUST_ERROR_ANGLE = math.radians(30.0)  # AC_ATTITUDE_THRUST_ERROR_ANGLE_RAD
YAW_MAX_ERROR_ANGLE = math.radians(45.0)  # AC_ATTITUDE_YAW_MAX_ERROR_ANGLE_RAD
ACCEL_RP_CTRL = (math.radians(40.0), math.radians(720.0))  # AC_ATTITUDE_ACCEL_RP_CONTROLLER_*
ACCEL_Y_CTRL = (math.radians(10.0), math.radians(120.0))  # AC_ATTITUDE_ACCEL_Y_CONTROLLER_*
THST_HOVER_TC = 10.0  # AP_MOTORS_THST_HOVER_TC, s
THST_HOVER_RANGE = (0.125, 0.6875)  # AP_MOTORS_THST_HOVER_MIN/MAX
THR_MIX_LIMIT = (0.1, 5.0)  # update_throttle_rpy_mix clamp (AC_ATTITUDE_CONTROL_MAX)
THR_MIX_DEFAULT = 0.5  # AC_ATTITUDE_CONTROL_THR_MIX_DEFAULT
# AP_MotorsMatrix::setup_quad_matrix: (angle deg, yaw factor) of motors 1..4 (CCW = +1).
QUAD_FRAMES = {
    1: ((45.0, 1.0), (-135.0, 1.0), (-45.0, -1.0), (135.0, -1.0)),  # X
    0: ((90.0, 1.0), (-90.0, 1.0), (0.0, -1.0), (180.0, -1.0)),  # plus
}


# ------------------------------------------------------------------ AP_Math (own implementation)
def wrap_pi(a: float) -> float:
    if -math.pi <= a <= math.pi:
        return a
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """AP_Math control.cpp ``sqrt_controller``: linear (gain ``p``) near zero, then the square
    root that decelerates at ``second_ord_lim``; never more than ``|error|/dt``."""
    if second_ord_lim <= 0.0:
        out = error * p
    elif p == 0.0:
        out = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        lin = second_ord_lim / (p * p)
        if error > lin:
            out = math.sqrt(2.0 * second_ord_lim * (error - 0.5 * lin))
        elif error < -lin:
            out = -math.sqrt(2.0 * second_ord_lim * (-error - 0.5 * lin))
        else:
            out = error * p
    if dt > 0.0:
        lim = abs(error) / dt
        return min(max(out, -lim), lim)
    return out


def inv_sqrt_controller(output: float, p: float, d_max: float) -> float:
    """AP_Math ``inv_sqrt_controller``: the error at which ``sqrt_controller`` gives ``output``."""
    if d_max > 0.0 and p == 0.0:
        return output * output / (2.0 * d_max)
    if d_max <= 0.0:
        return output / p if p != 0.0 else 0.0
    if abs(output) < d_max / p:
        return output / p
    dist = 0.5 * d_max / (p * p) + output * output / (2.0 * d_max)
    return dist if output > 0.0 else -dist


def input_shaping_angle(
    error: float,
    input_tc: float,
    accel_max: float,
    target_ang_vel: float,
    desired_ang_vel: float,
    max_ang_vel: float,
    dt: float,
) -> float:
    """AC_AttitudeControl ``input_shaping_angle`` (+ ``input_shaping_ang_vel`` with no rate
    time constant): the shaped target rate after one step of ``dt``."""
    v = desired_ang_vel + sqrt_controller(error, 1.0 / max(input_tc, 0.01), accel_max, dt)
    if max_ang_vel > 0.0:
        v = min(max(v, -max_ang_vel), max_ang_vel)
    if accel_max > 0.0:
        dv = accel_max * dt
        v = min(max(v, target_ang_vel - dv), target_ang_vel + dv)
    return v


def lowpass_alpha(dt: float, hz: float) -> float:
    """AP_Math ``calc_lowpass_alpha_dt`` (1 = no filter)."""
    if hz <= 0.0 or dt <= 0.0:
        return 1.0
    return dt / (dt + 1.0 / (2.0 * math.pi * hz))


def ang_vel_limit(x: float, y: float, z: float, rx: float, ry: float, rz: float) -> Vec3:
    """AC_AttitudeControl::ang_vel_limit: roll/pitch as one 2-D limit, yaw on its own (rate
    limits ``rx, ry, rz``, 0 = none). Plain floats: the batched engine compiles this function."""
    if rx == 0.0 or ry == 0.0:
        if rx != 0.0:
            x = min(max(x, -rx), rx)
        if ry != 0.0:
            y = min(max(y, -ry), ry)
    else:
        a, b = x / rx, y / ry
        # sqrt of the sum of squares, not math.hypot: the compiled kernel computes it so
        n = math.sqrt(a * a + b * b)
        if n > 1.0:
            x, y = x / n, y / n
    if rz != 0.0:
        z = min(max(z, -rz), rz)
    return (x, y, z)


def throttle_boosted(throttle: float, cos_tilt: float, enabled: bool) -> float:
    """AC_AttitudeControl_Multi ``get_throttle_boosted`` with the measured ``cos_tilt`` (R33):
    x clamp(10 cos, 0, 1) / clamp(cos, 0.1, 1)."""
    if not enabled:
        return throttle
    inverted = min(max(10.0 * cos_tilt, 0.0), 1.0)
    return throttle * inverted / min(max(cos_tilt, 0.1), 1.0)


def thrust_to_actuator(thrust: float, expo: float, spin_min: float, spin_max: float) -> float:
    """Thrust_Linearization ``thrust_to_actuator`` (lift_max 1, no battery scaling)."""
    t = min(max(thrust, 0.0), 1.0)
    e = min(max(expo, -1.0), 1.0)
    if e == 0.0:
        r = t
    else:
        r = ((e - 1.0) + math.sqrt(max((1.0 - e) * (1.0 - e) + 4.0 * e * t, 0.0))) / (2.0 * e)
        r = min(max(r, 0.0), 1.0)
    return spin_min + (spin_max - spin_min) * r


def actuator_to_thrust(actuator: float, expo: float, spin_min: float, spin_max: float) -> float:
    """Thrust_Linearization ``actuator_to_thrust`` (the inverse of the above)."""
    a = (actuator - spin_min) / (spin_max - spin_min)
    e = min(max(expo, -1.0), 1.0)
    if e == 0.0:
        return min(max(a, 0.0), 1.0)
    t = a * 2.0 * e - (e - 1.0)
    t = (t * t - (1.0 - e) * (1.0 - e)) / (4.0 * e)
    return min(max(t, 0.0), 1.0)


# quaternions (w, x, y, z), body -> NED
def _qnorm(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n <= 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _qrot(q: Quat, v: Vec3) -> Vec3:
    """Rotate ``v`` by ``q`` (body -> earth for a body->NED quaternion)."""
    w, x, y, z = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def _q_axis_angle(q: Quat) -> Vec3:
    """Quaternion ``to_axis_angle``: rotation vector, angle wrapped to +-pi."""
    w, x, y, z = q
    s = math.sqrt(x * x + y * y + z * z)
    if s == 0.0:
        return (x, y, z)
    k = wrap_pi(2.0 * math.atan2(s, w)) / s
    return (x * k, y * k, z * k)


def _q_from_rotvec(x: float, y: float, z: float) -> Quat:
    th = math.sqrt(x * x + y * y + z * z)
    if th == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(0.5 * th) / th
    return (math.cos(0.5 * th), x * s, y * s, z * s)


def thrust_vector_rotation_angles(target: Quat, body: Quat) -> tuple[Quat, Vec3, float, float]:
    """AC_AttitudeControl ``thrust_vector_rotation_angles``: (thrust-vector correction in the
    body frame, error rotation vector (x, y: thrust; z: heading), measured tilt, thrust error)."""
    up = (0.0, 0.0, -1.0)
    t_vec = _qrot(target, up)
    b_vec = _qrot(body, up)
    thrust_angle = math.acos(min(max(-b_vec[2], -1.0), 1.0))
    cx = b_vec[1] * t_vec[2] - b_vec[2] * t_vec[1]
    cy = b_vec[2] * t_vec[0] - b_vec[0] * t_vec[2]
    cz = b_vec[0] * t_vec[1] - b_vec[1] * t_vec[0]
    dot = b_vec[0] * t_vec[0] + b_vec[1] * t_vec[1] + b_vec[2] * t_vec[2]
    err_angle = math.acos(min(max(dot, -1.0), 1.0))
    n = math.sqrt(cx * cx + cy * cy + cz * cz)
    if n == 0.0 or err_angle == 0.0:
        axis = up
    else:
        axis = (cx / n, cy / n, cz / n)
    axis = _qrot(quat_conj(body), axis)
    corr = _q_from_rotvec(axis[0] * err_angle, axis[1] * err_angle, axis[2] * err_angle)
    rot = _q_axis_angle(corr)
    heading = quat_mul(quat_mul(quat_conj(corr), quat_conj(body)), target)
    return corr, (rot[0], rot[1], _q_axis_angle(heading)[2]), thrust_angle, err_angle


class ACPID:
    """AC_PID ``update_all`` (target/error/derivative filters, integrator that only shrinks while
    limited, P+D sum limit); ``ff`` is ``get_ff`` (target FF + target-derivative FF)."""

    __slots__ = (
        "kp", "ki", "kd", "kff", "kimax", "flt_t", "flt_e", "flt_d", "kpdmax", "kdff",
        "target", "error", "derivative", "target_derivative", "integrator", "reset_filter",
        "ff", "P", "D",
    )  # fmt: skip

    def __init__(self, p: ArduPilotParams, axis: str) -> None:
        g = lambda k: float(getattr(p, f"ATC_RAT_{axis}_{k}"))  # noqa: E731
        if g("SMAX") > 0.0:
            raise ValueError(f"ATC_RAT_{axis}_SMAX > 0 is not modelled")
        self.kp, self.ki, self.kd, self.kff = g("P"), g("I"), g("D"), g("FF")
        self.kimax, self.kpdmax, self.kdff = g("IMAX"), g("PDMX"), g("D_FF")
        self.flt_t, self.flt_e, self.flt_d = g("FLTT"), g("FLTE"), g("FLTD")
        self.reset()

    def reset(self) -> None:
        self.target = self.error = self.derivative = self.target_derivative = 0.0
        self.integrator = self.ff = self.P = self.D = 0.0
        self.reset_filter = True

    def update_all(self, target: float, measurement: float, dt: float, limit: bool) -> float:
        if self.reset_filter:
            self.reset_filter = False
            self.target = target
            self.error = target - measurement
            self.derivative = self.target_derivative = 0.0
        else:
            t_last = self.target
            self.target += lowpass_alpha(dt, self.flt_t) * (target - self.target)
            e_last = self.error
            self.error += lowpass_alpha(dt, self.flt_e) * ((self.target - measurement) - self.error)
            if dt > 0.0:
                d = (self.error - e_last) / dt
                self.derivative += lowpass_alpha(dt, self.flt_d) * (d - self.derivative)
                self.target_derivative = (self.target - t_last) / dt
        e = self.error
        if self.ki != 0.0 and dt > 0.0:
            i = self.integrator
            if not limit or (i > 0.0 and e < 0.0) or (i < 0.0 and e > 0.0):
                i += e * self.ki * dt
                self.integrator = min(max(i, -self.kimax), self.kimax)
        else:
            self.integrator = 0.0
        P = e * self.kp
        D = self.derivative * self.kd
        if self.kpdmax > 0.0:
            s = abs(P + D)
            if s > self.kpdmax:
                P *= self.kpdmax / s
                D *= self.kpdmax / s
        self.P, self.D = P, D
        self.ff = self.target * self.kff + self.target_derivative * self.kdff
        return P + D + self.integrator


class MotorsMatrix:
    """AP_MotorsMatrix + AP_MotorsMulticopter + Thrust_Linearization for a quad, flying
    (spool state THROTTLE_UNLIMITED, throttle_thrust_max 1)."""

    def __init__(self, p: ArduPilotParams, loop_rate: float, air_density_ratio: float) -> None:
        self.p = p
        self.loop_rate = loop_rate
        defs = QUAD_FRAMES[p.FRAME_TYPE]
        roll = [math.cos(math.radians(a + 90.0)) for a, _ in defs]
        pitch = [math.cos(math.radians(a)) for a, _ in defs]
        yaw = [y for _, y in defs]
        rn = 0.5 / max(abs(v) for v in roll)
        pn = 0.5 / max(abs(v) for v in pitch)
        yn = 0.5 / max(abs(v) for v in yaw)
        self.factors = tuple(
            (roll[i] * rn, pitch[i] * pn, yaw[i] * yn) for i in range(4)
        )  # normalise_rpy_factors
        # get_compensation_gain: lift_max 1 (no voltage compensation), air density (baro).
        g = 1.0
        if 0.3 < air_density_ratio < 1.5:
            g /= min(max(air_density_ratio, 0.5), 1.25)
        self.compensation_gain = g
        self.reset()

    def reset(self) -> None:
        p = self.p
        self.roll_in = self.pitch_in = self.yaw_in = 0.0
        self.roll_ff = self.pitch_ff = self.yaw_ff = 0.0
        self.throttle_in = 0.0
        self.throttle_filter = 0.0
        self.throttle_filter_hz = p.PILOT_THR_FILT
        self.throttle_avg_max = 0.0
        self.throttle_hover = p.MOT_THST_HOVER
        self.limit_roll = self.limit_pitch = self.limit_yaw = False
        self.limit_throttle_lower = self.limit_throttle_upper = False
        self.thrust_out = [0.0] * 4
        self.actuator = [0.0] * 4
        self.throttle_out = 0.0

    def get_throttle(self) -> float:
        return min(max(self.throttle_filter, 0.0), 1.0)

    def get_throttle_hover(self) -> float:
        return min(max(self.throttle_hover, THST_HOVER_RANGE[0]), THST_HOVER_RANGE[1])

    def output(self) -> Motors:
        """``AP_MotorsMulticopter::output``: throttle filter, spool logic, mixer, actuators."""
        dt = 1.0 / self.loop_rate
        self.throttle_filter += lowpass_alpha(dt, self.throttle_filter_hz) * (
            self.throttle_in - self.throttle_filter
        )
        self.throttle_filter = min(max(self.throttle_filter, 0.0), 1.0)
        self.limit_roll = self.limit_pitch = self.limit_yaw = False
        self.limit_throttle_lower = self.limit_throttle_upper = False
        self.output_armed_stabilizing()
        p = self.p
        up = 1.0 / (p.MOT_SLEW_UP_TIME * self.loop_rate) if p.MOT_SLEW_UP_TIME > 0.0 else 2.0
        dn = 1.0 / (p.MOT_SLEW_DN_TIME * self.loop_rate) if p.MOT_SLEW_DN_TIME > 0.0 else 2.0
        act = self.actuator
        slew = up < 1.0 or dn < 1.0
        for i in range(4):
            a = thrust_to_actuator(
                self.thrust_out[i], p.MOT_THST_EXPO, p.MOT_SPIN_MIN, p.MOT_SPIN_MAX
            )
            if slew:
                lo = min(max(act[i] - dn, 0.0), 1.0)
                hi = min(max(act[i] + up, 0.0), 1.0)
                a = min(max(a, lo), hi)
            act[i] = a
        return (act[0], act[1], act[2], act[3])

    def output_armed_stabilizing(self) -> None:
        g = self.compensation_gain
        roll = (self.roll_in + self.roll_ff) * g
        pitch = (self.pitch_in + self.pitch_ff) * g
        yaw = (self.yaw_in + self.yaw_ff) * g
        thr = self.get_throttle() * g
        avg_max = self.throttle_avg_max * g
        thr_max = 1.0 * g  # _throttle_thrust_max (no current limit) x compensation
        if thr <= 0.0:
            thr = 0.0
            self.limit_throttle_lower = True
        if thr >= thr_max:
            thr = thr_max
            self.limit_throttle_upper = True
        avg_max = min(max(avg_max, thr), thr_max)
        best = min(0.5, avg_max)

        fac = self.factors
        rp = [roll * f[0] + pitch * f[1] for f in fac]
        yaw_allowed = 1.0
        for i in range(4):
            yf = fac[i][2]
            if yf != 0.0:
                base = best + rp[i]
                room = 1.0 - base if yaw * yf > 0.0 else base
                yaw_allowed = min(yaw_allowed, max(room, 0.0) / abs(yf))
        yaw_allowed = max(yaw_allowed, self.p.MOT_YAW_HEADROOM * 0.001)
        if abs(yaw) > yaw_allowed:
            yaw = min(max(yaw, -yaw_allowed), yaw_allowed)
            self.limit_yaw = True

        out = [rp[i] + yaw * fac[i][2] for i in range(4)]
        rpy_low = min(1.0, min(out))
        rpy_high = max(-1.0, max(out))
        scale = 1.0
        if rpy_high - rpy_low > 1.0:
            scale = 1.0 / (rpy_high - rpy_low)
        if avg_max + rpy_low < 0.0:
            scale = min(scale, -avg_max / rpy_low)
        rpy_high *= scale
        rpy_low *= scale
        best = -rpy_low
        thr_adj = thr - best
        if scale < 1.0:
            self.limit_roll = self.limit_pitch = self.limit_yaw = True
            if thr_adj > 0.0:
                self.limit_throttle_upper = True
            thr_adj = 0.0
        elif thr_adj < 0.0:
            thr_adj = 0.0  # throttle cannot be lowered below what keeps the lowest motor >= 0
        elif thr_adj > 1.0 - (best + rpy_high):
            thr_adj = 1.0 - (best + rpy_high)
            self.limit_throttle_upper = True
        base = best + thr_adj
        self.thrust_out = [base + scale * v for v in out]
        self.throttle_out = base / g


class ArduPilotInnerLoop:
    """ArduPilot Copter GUIDED attitude-target inner loop; see the module docstring."""

    name = "ardupilot"

    def __init__(
        self,
        params: ArduPilotParams | None = None,
        airframe: object | None = None,
        *,
        air_density_ratio: float = 1.0,
    ) -> None:
        # ``airframe`` (RigidBodyConfig) is accepted for the common constructor; the firmware
        # knows nothing of its vehicle beyond its parameters, and runs at SCHED_LOOP_RATE.
        self.p = p = params if params is not None else ArduPilotParams()
        self.dt = 1.0 / p.SCHED_LOOP_RATE
        self.pids = (ACPID(p, "RLL"), ACPID(p, "PIT"), ACPID(p, "YAW"))
        self.motors = MotorsMatrix(p, float(p.SCHED_LOOP_RATE), air_density_ratio)
        self.accel_max = (
            p.ATC_ACCEL_R_MAX * CDEG,
            p.ATC_ACCEL_P_MAX * CDEG,
            p.ATC_ACCEL_Y_MAX * CDEG,
        )
        self.rate_max = tuple(
            math.radians(v) for v in (p.ATC_RATE_R_MAX, p.ATC_RATE_P_MAX, p.ATC_RATE_Y_MAX)
        )
        self.ang_p = (p.ATC_ANG_RLL_P, p.ATC_ANG_PIT_P, p.ATC_ANG_YAW_P)
        a = self.accel_max
        self.ctrl_accel = (
            min(max(a[0] / 2.0, ACCEL_RP_CTRL[0]), ACCEL_RP_CTRL[1]) if a[0] > 0.0 else 0.0,
            min(max(a[1] / 2.0, ACCEL_RP_CTRL[0]), ACCEL_RP_CTRL[1]) if a[1] > 0.0 else 0.0,
            min(max(a[2] / 2.0, ACCEL_Y_CTRL[0]), ACCEL_Y_CTRL[1]) if a[2] > 0.0 else 0.0,
        )
        heading_accel = min(max(a[2] / 2.0, ACCEL_Y_CTRL[0]), ACCEL_Y_CTRL[1])
        kp_yaw = p.ATC_RAT_YAW_P
        self.heading_error_max = (
            min(
                inv_sqrt_controller(1.0 / kp_yaw, p.ATC_ANG_YAW_P, heading_accel),
                YAW_MAX_ERROR_ANGLE,
            )
            if kp_yaw != 0.0
            else math.inf
        )
        self.reset()

    def reset(self) -> None:
        self.motors.reset()
        for pid in self.pids:
            pid.reset()
        self._started = False
        self._acc = 0.0
        self._out: Motors = (0.0, 0.0, 0.0, 0.0)
        self._cycles = 0
        self._last_msg: tuple | None = None
        self.att_desired: Quat = (1.0, 0.0, 0.0, 0.0)
        self.ang_vel_desired: Vec3 = (0.0, 0.0, 0.0)
        self.att_target: Quat = (1.0, 0.0, 0.0, 0.0)
        self.ang_vel_target: Vec3 = (0.0, 0.0, 0.0)  # shaped, in the target frame
        self.ang_vel_body: Vec3 = (0.0, 0.0, 0.0)  # rate-loop target
        self.thrust_angle = 0.0
        self.thrust_error_angle = 0.0
        self.feedforward_scalar = 1.0
        self.throttle_rpy_mix = THR_MIX_DEFAULT
        self.throttle_rpy_mix_desired = self.p.ATC_THR_MIX_MAX

    # ------------------------------------------------------------------ protocol
    def update(self, target: AttitudeTarget, body: BodyState, dt: float) -> Motors:
        """Advance ``dt`` s; a firmware cycle runs each 1/SCHED_LOOP_RATE of elapsed time."""
        if not self._started:
            self._start(target, body)
        self._acc += dt
        while self._acc >= self.dt * (1.0 - 1e-9):
            self._acc -= self.dt
            self._out = self.cycle(target, body)
        return self._out

    # ------------------------------------------------------------------ firmware cycle
    def _start(self, target: AttitudeTarget, body: BodyState) -> None:
        """Enter GUIDED in flight: ``relax_attitude_controllers`` at the measured attitude and
        rates, and a first attitude/throttle pass so the first mixer run has a throttle."""
        self._started = True
        self._acc = self.dt  # the first call runs a cycle
        self.att_target = _qnorm(body.q)
        self.ang_vel_target = tuple(body.rates)  # type: ignore[assignment]
        self.ang_vel_body = tuple(body.rates)  # type: ignore[assignment]
        self._flight_mode(target, body)

    def cycle(self, target: AttitudeTarget, body: BodyState) -> Motors:
        """One fast-loop pass: rate controller, motors output, flight mode (attitude + throttle)."""
        self._rate_controller(body.rates)
        out = self.motors.output()
        self._flight_mode(target, body)
        self._cycles += 1
        if self._cycles % max(1, round(self.p.SCHED_LOOP_RATE / 100)) == 0:
            self._update_throttle_hover(body.q)
        return out

    def _rate_controller(self, gyro: Vec3) -> None:
        """AC_AttitudeControl_Multi::rate_controller_run_dt."""
        self._update_throttle_rpy_mix()
        m = self.motors
        dt = self.dt
        r, pch, y = self.pids
        t = self.ang_vel_body
        m.roll_in = r.update_all(t[0], gyro[0], dt, m.limit_roll)
        m.roll_ff = r.ff
        m.pitch_in = pch.update_all(t[1], gyro[1], dt, m.limit_pitch)
        m.pitch_ff = pch.ff
        m.yaw_in = y.update_all(t[2], gyro[2], dt, m.limit_yaw)
        m.yaw_ff = y.ff * self.feedforward_scalar

    def _update_throttle_rpy_mix(self) -> None:
        m = self.motors
        mix, want, dt = self.throttle_rpy_mix, self.throttle_rpy_mix_desired, self.dt
        if mix < want:
            mix += min(2.0 * dt, want - mix)
        elif mix > want:
            mix -= min(0.5 * dt, mix - want)
            hover = m.get_throttle_hover()
            thr_in = m.get_throttle()
            thr_out = max(m.throttle_out, thr_in)
            if thr_out < hover:
                used = (thr_out - thr_in) / (hover - thr_in)
            else:
                used = thr_out / hover
            mix = min(mix, max(used, want))
        self.throttle_rpy_mix = min(max(mix, THR_MIX_LIMIT[0]), THR_MIX_LIMIT[1])

    def _flight_mode(self, target: AttitudeTarget, body: BodyState) -> None:
        """ModeGuided::angle_control_run: input_quaternion, then set_throttle_out."""
        msg = (target.q, target.body_rates)
        if msg != self._last_msg:  # a new SET_ATTITUDE_TARGET (ModeGuided::set_angle)
            self._last_msg = msg
            self.att_desired = _qnorm(target.q)
            br = target.body_rates
            self.ang_vel_desired = (0.0, 0.0, 0.0) if br is None else (br[0], br[1], br[2])
        self.input_quaternion(body)
        self.set_throttle_out(target.thrust)

    def input_quaternion(self, body: BodyState) -> None:
        """AC_AttitudeControl::input_quaternion (+ attitude_controller_run_quat)."""
        dt = self.dt
        w = self.ang_vel_target
        self.att_target = _qnorm(
            quat_mul(self.att_target, _q_from_rotvec(w[0] * dt, w[1] * dt, w[2] * dt))
        )
        bv = self._ang_vel_limit(self.ang_vel_desired)
        ff = _qrot(self.att_desired, bv)
        if self.p.ATC_RATE_FF_ENAB:
            err = _q_axis_angle(quat_mul(quat_conj(self.att_target), self.att_desired))
            a, rm, tc = self.accel_max, self.rate_max, self.p.ATC_INPUT_TC
            self.ang_vel_target = tuple(  # type: ignore[assignment]
                input_shaping_angle(wrap_pi(err[k]), tc, a[k], w[k], ff[k], rm[k], dt)
                for k in range(3)
            )
        else:
            self.att_target = self.att_desired
            self.ang_vel_target = ff
        self.att_desired = _qnorm(
            quat_mul(self.att_desired, _q_from_rotvec(ff[0] * dt, ff[1] * dt, ff[2] * dt))
        )
        self.attitude_controller_run_quat(body)

    def _ang_vel_limit(self, v: Vec3) -> Vec3:
        return ang_vel_limit(v[0], v[1], v[2], *self.rate_max)

    def attitude_controller_run_quat(self, body: BodyState) -> None:
        q_body = _qnorm(body.q)
        corr, err, self.thrust_angle, self.thrust_error_angle = thrust_vector_rotation_angles(
            self.att_target, q_body
        )
        # thrust_heading_rotation_angles: limit the heading error to what saturates yaw.
        if self.ang_p[2] != 0.0 and abs(err[2]) > self.heading_error_max:
            ez = min(max(wrap_pi(err[2]), -self.heading_error_max), self.heading_error_max)
            err = (err[0], err[1], ez)
            self.att_target = quat_mul(quat_mul(q_body, corr), _q_from_rotvec(0.0, 0.0, ez))
        ca, kp, dt = self.ctrl_accel, self.ang_p, self.dt
        rate = self._ang_vel_limit(
            (
                sqrt_controller(err[0], kp[0], ca[0], dt),
                sqrt_controller(err[1], kp[1], ca[1], dt),
                sqrt_controller(err[2], kp[2], ca[2], dt),
            )
        )
        ff = _qrot(quat_mul(quat_conj(q_body), self.att_target), self.ang_vel_target)
        te = self.thrust_error_angle
        self.feedforward_scalar = 1.0
        gz = body.rates[2]
        if te > 2.0 * THRUST_ERROR_ANGLE:
            rate = (rate[0], rate[1], gz)
        elif te > THRUST_ERROR_ANGLE:
            s = 1.0 - (te - THRUST_ERROR_ANGLE) / THRUST_ERROR_ANGLE
            self.feedforward_scalar = s
            rz = rate[2] + ff[2]
            rate = (rate[0] + ff[0] * s, rate[1] + ff[1] * s, gz * (1.0 - s) + rz * s)
        else:
            rate = (rate[0] + ff[0], rate[1] + ff[1], rate[2] + ff[2])
        self.ang_vel_body = rate

    def set_throttle_out(self, throttle: float) -> None:
        """AC_AttitudeControl_Multi::set_throttle_out(throttle, apply_angle_boost=true, filt)."""
        m = self.motors
        boosted = throttle_boosted(
            throttle, math.cos(self.thrust_angle), self.p.ATC_ANGLE_BOOST == 1
        )
        m.throttle_in = boosted
        t = min(max(max(boosted, throttle), 0.0), 1.0)
        mix = self.throttle_rpy_mix
        m.throttle_avg_max = max(t, t * max(0.0, 1.0 - mix) + m.get_throttle_hover() * mix)

    def _update_throttle_hover(self, q: Quat) -> None:
        """Copter::update_throttle_hover (100 Hz): learn in a level hover (< 5 deg)."""
        if self.p.MOT_HOVER_LEARN == 0:
            return
        m = self.motors
        thr = m.get_throttle()
        w, x, y, z = q
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
        if thr > 0.0 and abs(roll) < math.radians(5.0) and abs(pitch) < math.radians(5.0):
            h = 0.01
            m.throttle_hover = min(
                max(
                    m.throttle_hover + h / (h + THST_HOVER_TC) * (thr - m.throttle_hover),
                    THST_HOVER_RANGE[0],
                ),
                THST_HOVER_RANGE[1],
            )
