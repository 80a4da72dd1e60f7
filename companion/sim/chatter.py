"""Set-point chatter (issue 16, Done-when): the rms of the sent roll and pitch set points above
2 Hz, in degrees. One definition for ``companion sim`` (companion/sim/metrics.py), ``companion
demo`` and ``companion run`` (companion/runtime/flightlog.py summary).

Roll and pitch are the ZYX Euler angles of the sent attitude quaternion (body FRD -> NED). Each
goes through a 4th-order Butterworth high-pass at ``cutoff_hz`` (two RBJ biquads, bilinear with
pre-warping, coefficients recomputed when the sample interval changes by more than 1 %): a sine
at 2.5 x the cutoff passes at 0.9997 of its amplitude, one at a quarter of it at 0.004. The first
``settle_s`` after a (re)start are not counted (the filter's transient), nor a gap longer than
``max_gap_s`` (the filter restarts). Streaming, fixed memory: a flight of hours costs nothing.

Pure: no I/O; plain floats per sample (about 3 us per sample here).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from companion.types import Quat

CUTOFF_HZ = 2.0
SETTLE_S = 1.0
MAX_GAP_S = 0.2
# Butterworth 4th order = two biquads with these quality factors.
_QS = (1.0 / (2.0 * math.cos(math.pi / 8.0)), 1.0 / (2.0 * math.cos(3.0 * math.pi / 8.0)))


def roll_pitch(q: Quat) -> tuple[float, float]:
    """ZYX roll and pitch (rad) of a body -> NED quaternion (w, x, y, z)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    return roll, math.asin(max(-1.0, min(1.0, s)))


class _Biquad:
    __slots__ = ("b0", "b1", "b2", "a1", "a2", "x1", "x2", "y1", "y2")

    def __init__(self) -> None:
        self.b0 = self.b1 = self.b2 = self.a1 = self.a2 = 0.0
        self.x1 = self.x2 = self.y1 = self.y2 = 0.0

    def set_highpass(self, fc: float, dt: float, q: float) -> None:
        w0 = 2.0 * math.pi * fc * dt
        c, s = math.cos(w0), math.sin(w0)
        alpha = s / (2.0 * q)
        a0 = 1.0 + alpha
        self.b0 = self.b2 = (1.0 + c) / 2.0 / a0
        self.b1 = -(1.0 + c) / a0
        self.a1 = -2.0 * c / a0
        self.a2 = (1.0 - alpha) / a0

    def reset(self, x: float) -> None:
        """Steady state for a constant input ``x`` (a high-pass outputs 0)."""
        self.x1 = self.x2 = x
        self.y1 = self.y2 = 0.0


class ChatterMeter:
    """Streaming rms above ``cutoff_hz`` of the roll and pitch of a set-point sequence."""

    def __init__(
        self, cutoff_hz: float = CUTOFF_HZ, settle_s: float = SETTLE_S, max_gap_s: float = MAX_GAP_S
    ) -> None:
        if not cutoff_hz > 0.0:
            raise ValueError(f"cutoff_hz must be > 0, got {cutoff_hz!r}")
        self.fc = cutoff_hz
        self.settle = settle_s
        self.max_gap = max_gap_s
        self._f = [[_Biquad(), _Biquad()], [_Biquad(), _Biquad()]]  # roll, pitch
        self._dt = 0.0
        self._t: float | None = None
        self._t_start = 0.0
        self._ss = [0.0, 0.0]
        self.n = 0

    def _restart(self, t: float, rp: tuple[float, float]) -> None:
        self._t = t
        self._t_start = t
        self._dt = 0.0
        for axis in range(2):
            first, second = self._f[axis]
            first.reset(rp[axis])
            second.reset(0.0)  # it sees the first's output, 0 in the steady state

    def add(self, t: float, q: Quat, count: bool = True) -> None:
        """One sent set point at time ``t`` (s); ``count`` False: filter it, do not count it."""
        rp = roll_pitch(q)
        if not (math.isfinite(rp[0]) and math.isfinite(rp[1]) and math.isfinite(t)):
            return
        prev = self._t
        if prev is None or t - prev > self.max_gap or t <= prev:
            if prev is None or t > prev:
                self._restart(t, rp)
            return
        dt = t - prev
        self._t = t
        if 2.0 * self.fc * dt >= 0.9:
            return  # sampled too slowly to see above the cutoff
        if self._dt == 0.0 or abs(dt - self._dt) > 0.01 * self._dt:
            self._dt = dt
            for axis in range(2):
                for bq, qf in zip(self._f[axis], _QS):
                    bq.set_highpass(self.fc, dt, qf)
        counted = count and t - self._t_start >= self.settle
        for axis in range(2):
            f1, f2 = self._f[axis]
            x = rp[axis]
            # two biquads, inlined (the run loop calls this every cycle)
            y1 = f1.b0 * x + f1.b1 * f1.x1 + f1.b2 * f1.x2 - f1.a1 * f1.y1 - f1.a2 * f1.y2
            f1.x2, f1.x1, f1.y2, f1.y1 = f1.x1, x, f1.y1, y1
            y = f2.b0 * y1 + f2.b1 * f2.x1 + f2.b2 * f2.x2 - f2.a1 * f2.y1 - f2.a2 * f2.y2
            f2.x2, f2.x1, f2.y2, f2.y1 = f2.x1, y1, f2.y1, y
            if counted:
                self._ss[axis] += y * y
        if counted:
            self.n += 1

    def rms_deg(self) -> tuple[float, float]:
        """(roll, pitch) rms above the cutoff, degrees; NaN when nothing was counted."""
        if self.n == 0:
            return math.nan, math.nan
        return (
            math.degrees(math.sqrt(self._ss[0] / self.n)),
            math.degrees(math.sqrt(self._ss[1] / self.n)),
        )


def setpoint_chatter(
    t: Iterable[float], q: Iterable[Quat], after: float = -math.inf, cutoff_hz: float = CUTOFF_HZ
) -> dict[str, float]:
    """The chatter of a recorded set-point sequence: samples before ``after`` are filtered but
    not counted. Keys ``roll_deg``, ``pitch_deg`` and ``max_deg`` (the larger of the two)."""
    m = ChatterMeter(cutoff_hz)
    for ti, qi in zip(t, q):
        ti = float(ti)
        m.add(ti, (float(qi[0]), float(qi[1]), float(qi[2]), float(qi[3])), ti >= after)
    r, p = m.rms_deg()
    return {"roll_deg": r, "pitch_deg": p, "max_deg": max(r, p) if m.n else math.nan}
