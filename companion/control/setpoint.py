"""Thrust force command -> autopilot set point (spec "Force to set point").

Attitude quaternion from ``b3 = -F/|F|`` and the yaw set point (companion.geometry); thrust in
Newtons (``|F|``, or ``F`` projected on the measured thrust axis when a fresh attitude is known)
mapped to the autopilot's normalised 0..1 thrust through the configured thrust model, clamped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.config import Config
from companion.geometry import body_z_of, tilt_of
from companion.types import ControlCommand, Quat


@dataclass(slots=True)
class Setpoint:
    q: Quat
    thrust_norm: float
    thrust_n: float
    tilt_deg: float
    clamped: bool


class ThrustMap:
    """Newtons <-> normalised thrust (see config.core.ThrustModel)."""

    def __init__(self, cfg: Config) -> None:
        tm = cfg.thrust_model
        self.kind = tm.kind
        self.hover_throttle = tm.hover_throttle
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


class SetpointConverter:
    def __init__(self, cfg: Config) -> None:
        self.map = ThrustMap(cfg)
        self.limits = cfg.limits

    def convert(self, cmd: ControlCommand, attitude: Quat | None = None) -> Setpoint:
        """``attitude`` is the measured one when fresh (projected thrust), else None."""
        T = cmd.thrust
        if attitude is not None:
            b3 = body_z_of(attitude)
            T = max(-(cmd.F[0] * b3[0] + cmd.F[1] * b3[1] + cmd.F[2] * b3[2]), 0.0)
        lim = self.limits
        Tc = min(max(T, lim.thrust_min), lim.thrust_max)
        u, clamped = self.map.to_norm(Tc)
        tilt = math.degrees(tilt_of(body_z_of(cmd.attitude)))
        return Setpoint(cmd.attitude, u, Tc, tilt, clamped or Tc != T)

    def hover(self, attitude: Quat) -> Setpoint:
        """Hold ``attitude`` with the nominal hover thrust (the pre-stream before OFFBOARD)."""
        T = self.map.hover_thrust
        u, clamped = self.map.to_norm(T)
        return Setpoint(attitude, u, T, math.degrees(tilt_of(body_z_of(attitude))), clamped)
