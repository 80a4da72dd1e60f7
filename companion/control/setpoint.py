"""Thrust force command -> autopilot set point (spec "Force to set point").

Attitude quaternion from ``b3 = -F/|F|`` and the yaw set point (companion.geometry); thrust in
Newtons (``|F|``, or ``F`` projected on the measured thrust axis when a fresh attitude is known)
mapped to the autopilot's normalised 0..1 thrust through the configured thrust model, clamped.

ArduPilot angle boost: with ``ATC_ANGLE_BOOST`` = 1, ``ModeGuided::angle_control_run`` passes the
attitude-target thrust through ``AC_AttitudeControl_Multi::get_throttle_boosted``, which multiplies
it by ``1/max(cos(tilt), 0.1)`` (and by ``clamp(10 cos(tilt), 0, 1)``, 1 below 84 deg). ``tilt``
there is ``_thrust_angle_rad``, set in ``AC_AttitudeControl::thrust_vector_rotation_angles`` from
the *measured* attitude (the AHRS body thrust axis), not the target. :func:`ardupilot_throttle_boosted`
models it; a converter built with ``angle_boost=True`` sends ``u * max(cos(tilt), 0.1)`` with the
same angle (the measured attitude when known, else the commanded one), so the boosted throttle is u.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.config import Config
from companion.geometry import (
    body_z_of,
    euler_from_quat,
    force_to_attitude,
    quat_conj,
    quat_from_euler,
    quat_mul,
    tilt_of,
)
from companion.types import ControlCommand, Quat, Vec3

# m/s^2: the pre-stream's braking (SetpointConverter.hover) tilts at most ~5 deg
PRESTREAM_ACCEL_MAX = 0.8
ANGLE_BOOST_COS_MIN = 0.1  # get_throttle_boosted: constrain_float(cos_tilt_target, 0.1, 1.0)


def ardupilot_throttle_boosted(throttle: float, cos_tilt: float) -> float:
    """The throttle ArduPilot's motors get for ``throttle`` at ``cos(tilt)`` with ATC_ANGLE_BOOST 1
    (``AC_AttitudeControl_Multi::get_throttle_boosted``; ``cos_tilt`` of the measured attitude)."""
    inverted_factor = min(max(10.0 * cos_tilt, 0.0), 1.0)
    return throttle * inverted_factor / min(max(cos_tilt, ANGLE_BOOST_COS_MIN), 1.0)


def angle_boost_compensation(cos_tilt: float) -> float:
    """The factor that undoes :func:`ardupilot_throttle_boosted` at ``cos(tilt)`` (exact up to
    84 deg, where the firmware starts to fade the throttle out for inverted flight)."""
    return min(max(cos_tilt, ANGLE_BOOST_COS_MIN), 1.0)


@dataclass(slots=True)
class Setpoint:
    q: Quat
    thrust_norm: float
    thrust_n: float
    tilt_deg: float
    clamped: bool
    body_rates: Vec3 | None = None  # feed-forward, FRD rad/s (None: not sent)


class ThrustMap:
    """Newtons <-> normalised thrust (see config.core.ThrustModel).

    ``hover_throttle`` overrides ``thrust_model.hover_throttle`` (the runtime passes the value it
    read from the autopilot when the config leaves it unset); the linear model needs one.
    """

    def __init__(self, cfg: Config, hover_throttle: float | None = None) -> None:
        tm = cfg.thrust_model
        self.kind = tm.kind
        hov = hover_throttle if hover_throttle is not None else tm.hover_throttle
        if hov is None and tm.kind == "linear":
            raise ValueError(
                "thrust_model.hover_throttle is not set (and no autopilot value was given)"
            )
        self.hover_throttle: float = hov if hov is not None else 0.0
        v = cfg.vehicle
        self.hover_thrust = tm.hover_thrust or (v.quad_mass + v.load_mass) * v.gravity
        self.max_thrust = tm.max_thrust
        self.lo, self.hi = tm.throttle_min, tm.throttle_max

    def to_norm(self, thrust_n: float) -> tuple[float, bool]:
        if self.kind == "linear":
            u = self.hover_throttle * thrust_n / self.hover_thrust
        else:
            u = math.sqrt(max(thrust_n, 0.0) / self.max_thrust)
        c = min(max(u, self.lo), self.hi)
        return c, c != u

    def to_newton(self, u: float) -> float:
        if self.kind == "linear":
            return u / self.hover_throttle * self.hover_thrust
        return self.max_thrust * u * u


def _swing(a: Vec3, b: Vec3) -> Quat:
    """Shortest rotation taking unit vector ``a`` to unit vector ``b`` (NED frame)."""
    c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    x, y, z = a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]
    w = 1.0 + c
    if w < 1e-9:  # opposite: never asked for by a tilt-limited set point
        return (1.0, 0.0, 0.0, 0.0)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


class SetpointConverter:
    """Force command -> :class:`Setpoint`. Pure; the offline simulator can use it as is.

    ``hover_throttle``: see :class:`ThrustMap`. ``angle_boost``: the autopilot boosts the throttle
    by 1/cos(tilt) (ArduPilot ATC_ANGLE_BOOST = 1), so the sent throttle is pre-multiplied by
    :func:`angle_boost_compensation` of the measured tilt (the commanded one without a measure).
    """

    def __init__(
        self, cfg: Config, hover_throttle: float | None = None, angle_boost: bool = False
    ) -> None:
        self.map = ThrustMap(cfg, hover_throttle)
        self.limits = cfg.limits
        self.angle_boost = angle_boost
        self.gravity = cfg.vehicle.gravity
        c = cfg.controller
        self.lead = c.attitude_lead
        self.cos_tilt = math.cos(math.radians(cfg.limits.tilt_max_deg))
        self.a_ff = 2.0 * math.pi * c.rate_ff_hz
        self.dt = 1.0 / cfg.runtime.rate_hz if cfg.runtime.rate_hz else 0.01
        self._prev: tuple[float, Quat] | None = None
        self._rates: Vec3 = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        self._prev = None
        self._rates = (0.0, 0.0, 0.0)

    def convert(
        self, cmd: ControlCommand, attitude: Quat | None = None, t: float | None = None
    ) -> Setpoint:
        """``attitude`` is the measured one when fresh (projected thrust, lead), else None;
        ``t`` the time of the sample, for the body-rate feed-forward."""
        T = cmd.thrust
        q_sp = cmd.attitude
        if attitude is not None:
            b3 = body_z_of(attitude)
            T = max(-(cmd.F[0] * b3[0] + cmd.F[1] * b3[1] + cmd.F[2] * b3[2]), 0.0)
            if self.lead > 0.0:
                c = body_z_of(q_sp)
                k = self.lead
                d = (
                    c[0] + k * (c[0] - b3[0]),
                    c[1] + k * (c[1] - b3[1]),
                    c[2] + k * (c[2] - b3[2]),
                )
                n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                if n > 1e-9:
                    q_sp = quat_mul(_swing(c, self._tilt_limited(d, n)), q_sp)
        lim = self.limits
        Tc = min(max(T, lim.thrust_min), lim.thrust_max)
        u, clamped = self.map.to_norm(Tc)
        # The firmware boosts with its measured tilt: compensate with the measured attitude.
        u *= self.boost_compensation(attitude if attitude is not None else q_sp)
        tilt = math.degrees(tilt_of(body_z_of(q_sp)))
        return Setpoint(q_sp, u, Tc, tilt, clamped or Tc != T, self._feedforward(q_sp, t))

    def _tilt_limited(self, d: Vec3, n: float) -> Vec3:
        """Unit ``d / n`` with its tilt from NED down clamped to ``limits.tilt_max_deg``."""
        x, y, z = d[0] / n, d[1] / n, d[2] / n
        if z < self.cos_tilt:
            h = math.sqrt(x * x + y * y)
            s = math.sqrt(1.0 - self.cos_tilt**2)
            x, y, z = (x / h * s, y / h * s, self.cos_tilt) if h > 1e-12 else (0.0, 0.0, 1.0)
        return (x, y, z)

    def _feedforward(self, q: Quat, t: float | None) -> Vec3 | None:
        """Body rates of the set point sequence, omega_b = 2 vec(q_prev^* q)/dt, low-passed."""
        if self.a_ff <= 0.0:
            return None
        prev = self._prev
        self._prev = (t if t is not None else (prev[0] + self.dt if prev else 0.0), q)
        if prev is None:
            return self._rates
        dt = self._prev[0] - prev[0]
        if not dt > 0.0:
            return self._rates
        dq = quat_mul(quat_conj(prev[1]), q)
        s = 2.0 / dt * (1.0 if dq[0] >= 0.0 else -1.0)
        a = 1.0 - math.exp(-self.a_ff * dt)
        r = self._rates
        self._rates = (
            r[0] + a * (s * dq[1] - r[0]),
            r[1] + a * (s * dq[2] - r[1]),
            r[2] + a * (s * dq[3] - r[2]),
        )
        return self._rates

    def hover(
        self,
        attitude: Quat,
        level: bool = False,
        velocity: Vec3 | None = None,
        damping_s: float = 0.0,
    ) -> Setpoint:
        """Hold ``attitude`` (``level``: level at its yaw) with the nominal hover thrust (the
        pre-stream before OFFBOARD); the angle-boost compensation is that of ``attitude``.

        With ``level``, a measured ``velocity`` (NED) and ``damping_s`` > 0 the set point brakes
        it instead: the force ``m (-v / damping_s - g e3)`` (``m`` the mass the hover thrust
        holds), its acceleration capped at :data:`PRESTREAM_ACCEL_MAX`. The autopilot flies this
        set point from its mode switch until the companion sees the mode (up to its 1 Hz
        HEARTBEAT): a hover throttle a few percent off, or a drift left from the autopilot's own
        hold, then grows into the engage error instead of decaying."""
        T = self.map.hover_thrust
        yaw = euler_from_quat(attitude)[2]
        if level and velocity is not None and damping_s > 0.0:
            a = (-velocity[0] / damping_s, -velocity[1] / damping_s, -velocity[2] / damping_s)
            n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
            if n > PRESTREAM_ACCEL_MAX:
                a = (
                    a[0] * PRESTREAM_ACCEL_MAX / n,
                    a[1] * PRESTREAM_ACCEL_MAX / n,
                    a[2] * PRESTREAM_ACCEL_MAX / n,
                )
            g = self.gravity
            m = T / g
            q, T = force_to_attitude((m * a[0], m * a[1], m * (a[2] - g)), yaw)
        else:
            q = quat_from_euler(0.0, 0.0, yaw) if level else attitude
        lim = self.limits
        Tc = min(max(T, lim.thrust_min), lim.thrust_max)
        u, clamped = self.map.to_norm(Tc)
        u *= self.boost_compensation(attitude)
        return Setpoint(q, u, Tc, math.degrees(tilt_of(body_z_of(q))), clamped or Tc != T)

    def boost_compensation(self, attitude: Quat) -> float:
        """Throttle factor against the autopilot's angle boost at ``attitude`` (1 when off)."""
        if not self.angle_boost:
            return 1.0
        return angle_boost_compensation(body_z_of(attitude)[2])
