"""Identification doublets on the set point (``mission.identify`` / ``scenario.identify``).

The controller (the ``quad`` baseline for the identification mission) holds position; on top of
its set point, one axis at a time gets a doublet: ``+A`` for half of ``doublet_s``, ``-A`` for the
other half, then ``gap_s`` at rest. Roll, pitch and yaw doublets rotate the set-point attitude
about its own body x, y, z axes by ``A = amplitude_deg``; a thrust doublet multiplies the
normalised thrust (and its newtons) by ``1 +- thrust_fraction``. A doublet has no mean, so the
hold drifts little; its spectrum is broad around ``1/doublet_s``, where an attitude loop of 5-20
rad/s has its corner. The result goes through the supervisor's safety gate as any set point (tilt
and throttle limits, NaN rejection). Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import replace

from companion.config.core import IdentifyExcitation
from companion.geometry import body_z_of, quat_mul, tilt_of

from .setpoint import Setpoint

_AXIS = {"roll": (1.0, 0.0, 0.0), "pitch": (0.0, 1.0, 0.0), "yaw": (0.0, 0.0, 1.0)}


class Doublets:
    """The doublet schedule of an :class:`IdentifyExcitation`; :meth:`apply` adds it."""

    def __init__(self, cfg: IdentifyExcitation) -> None:
        self.cfg = cfg
        self.period = cfg.doublet_s + cfg.gap_s
        self.end = cfg.duration_s

    def value(self, t: float) -> tuple[str | None, float]:
        """(axis, sign in {-1, 0, +1}) at mission time ``t``."""
        c = self.cfg
        s = t - c.start_s
        if s < 0.0 or t >= self.end:
            return None, 0.0
        k = int(s // self.period)
        r = s - k * self.period
        axis = c.axes[k % len(c.axes)]
        if r < 0.5 * c.doublet_s:
            return axis, 1.0
        if r < c.doublet_s:
            return axis, -1.0
        return axis, 0.0

    def apply(self, t: float, sp: Setpoint) -> Setpoint:
        """``sp`` with the doublet of mission time ``t`` added."""
        axis, sign = self.value(t)
        if axis is None or sign == 0.0:
            return sp
        if axis == "thrust":
            k = 1.0 + sign * self.cfg.thrust_fraction
            return replace(sp, thrust_norm=sp.thrust_norm * k, thrust_n=sp.thrust_n * k)
        half = 0.5 * math.radians(sign * self.cfg.amplitude_deg)
        e = _AXIS[axis]
        s = math.sin(half)
        q = quat_mul(sp.q, (math.cos(half), s * e[0], s * e[1], s * e[2]))
        return replace(sp, q=q, tilt_deg=math.degrees(tilt_of(body_z_of(q))))


def make_doublets(cfg: IdentifyExcitation) -> Doublets | None:
    """The schedule when enabled, else None."""
    return Doublets(cfg) if cfg.enabled else None
