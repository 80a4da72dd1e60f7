"""The controller interface and the force saturation shared by all (the factory by name is
companion.control.factory).

Every controller has ``reset(state, ref)`` (bumpless: filters start at their inputs unless the
paper's zero initialisation is configured) and ``step(state, ref, dt) -> ControlCommand``.
"""

from __future__ import annotations

import math
from typing import Protocol

from companion.config.core import Limits
from companion.types import ControlCommand, RefPoint, SlungState, Vec3


class Controller(Protocol):
    name: str

    def reset(self, state: SlungState, ref: RefPoint) -> None: ...

    def step(self, state: SlungState, ref: RefPoint, dt: float) -> ControlCommand: ...


def saturate_force(F: Vec3, limits: Limits) -> tuple[Vec3, bool]:
    """Clamp a thrust force to the thrust and tilt limits, vertical component first.

    The upward part (-F_z) is kept inside [thrust_min cos(tilt_max), thrust_max]; the horizontal
    part is then scaled down to respect the tilt limit and the remaining thrust budget, so under
    saturation the vehicle keeps its altitude authority and gives up lateral tracking.
    """
    if not limits.saturate:
        return F, False
    fx, fy, fz = F
    up = -fz
    t_max, t_min = limits.thrust_max, limits.thrust_min
    tan_t = math.tan(math.radians(limits.tilt_max_deg))
    sat = False
    up_min = t_min * math.cos(math.radians(limits.tilt_max_deg))
    if up > t_max:
        up, sat = t_max, True
    elif up < up_min:
        up, sat = up_min, True
    h = math.sqrt(fx * fx + fy * fy)
    h_max = min(up * tan_t, math.sqrt(max(t_max * t_max - up * up, 0.0)))
    if h > h_max:
        k = h_max / h
        fx, fy, sat = fx * k, fy * k, True
    return (fx, fy, -up), sat


def __getattr__(name: str) -> object:
    """``make_controller`` and ``CONTROLLERS`` lived here; they are companion.control.factory's
    now (so that no controller module imports its own factory back). Old imports still work."""
    if name in ("make_controller", "CONTROLLERS"):
        from . import factory

        return getattr(factory, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
