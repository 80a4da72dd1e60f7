"""State estimation for the flight runtime: mocap poses of the vehicle and the load -> SlungState.

Velocities come from a fading-memory (critically damped) alpha-beta filter per axis over the
timestamped positions, with gains recomputed from each sample's dt: for ``theta = exp(-w_c dt)``,
``alpha = 1 - theta^2`` and ``beta = (1 - theta)^2``. It tracks a constant velocity without lag and
is stable for any dt, which a raw finite difference (noise amplified by 1/dt) is not.

The cable direction comes from the two measured positions, ``q = (p_L - p_Q)/|p_L - p_Q|``, and the
cable rate from a filtered derivative of the relative position ``d = p_L - p_Q``:
``omega = q x d_dot / |d|`` (the part of ``d_dot`` along ``q``, i.e. cable stretch, drops out of the
cross product, so ``omega . q = 0`` by construction).

Pure: no I/O, no clock. Plain float tuples on the hot path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from companion.config import Config
from companion.types import SlungState, Vec3

# Above this gap between samples the filter's memory is worthless: restart it from the sample.
MAX_GAP_S = 0.25
# Samples after a (re)start before the velocity estimate is trusted.
WARMUP_SAMPLES = 3
# The sender's clock and the receive clock disagreeing by more than this = a clock jump.
CLOCK_JUMP_S = 0.5
# Consecutive frames whose sender clock is behind what was already fused, each newer than the one
# before, taken as a restarted sender (re-anchor) rather than late or replayed frames.
RESTART_FRAMES = 10


class PoseLike(Protocol):
    valid: bool
    p: Vec3


class FrameLike(Protocol):
    seq: int
    t_sender: float | None
    t_recv: float
    vehicle: Any
    load: Any


class KinematicFilter3:
    """Alpha-beta (position, velocity) filter on a 3-vector with variable sample time."""

    __slots__ = ("w_c", "x", "v", "t", "n")

    def __init__(self, cutoff_hz: float) -> None:
        self.w_c = 2.0 * math.pi * cutoff_hz
        self.x: Vec3 = (0.0, 0.0, 0.0)
        self.v: Vec3 = (0.0, 0.0, 0.0)
        self.t: float | None = None
        self.n = 0

    def clear(self) -> None:
        """Forget everything: the next sample restarts the filter (and its warm-up)."""
        self.t = None
        self.n = 0

    def reset(self, t: float, z: Vec3) -> None:
        self.x = z
        self.v = (0.0, 0.0, 0.0)
        self.t = t
        self.n = 1

    @property
    def warm(self) -> bool:
        return self.n >= WARMUP_SAMPLES

    def update(self, t: float, z: Vec3) -> bool:
        """Fuse the measurement ``z`` taken at time ``t``; False when it was not used (old)."""
        if self.t is None:
            self.reset(t, z)
            return True
        dt = t - self.t
        if dt <= 0.0:
            return False  # duplicate or out-of-order sample: never go back in time
        if dt > MAX_GAP_S:
            self.reset(t, z)
            return True
        theta = math.exp(-self.w_c * dt)
        a = 1.0 - theta * theta
        b = (1.0 - theta) * (1.0 - theta) / dt
        x, v = self.x, self.v
        px = x[0] + v[0] * dt
        py = x[1] + v[1] * dt
        pz = x[2] + v[2] * dt
        rx, ry, rz = z[0] - px, z[1] - py, z[2] - pz
        self.x = (px + a * rx, py + a * ry, pz + a * rz)
        self.v = (v[0] + b * rx, v[1] + b * ry, v[2] + b * rz)
        self.t = t
        self.n += 1
        return True


@dataclass(slots=True)
class Estimate:
    """One estimate per mocap frame. ``state`` is None when the frame cannot give one.

    ``t`` is the frame's local receive time (monotonic), used for staleness; ``cable_length`` is
    the measured |p_L - p_Q| (NaN when unknown).
    """

    t: float
    seq: int
    state: SlungState | None
    load_ok: bool
    vehicle_ok: bool
    cable_ok: bool
    finite: bool
    warm: bool
    cable_length: float

    @property
    def tracked(self) -> bool:
        """Both bodies tracked with finite numbers and settled filters (regardless of the cable)."""
        return self.load_ok and self.vehicle_ok and self.finite and self.warm

    @property
    def valid(self) -> bool:
        """Good enough to control on: tracked, and the cable length is plausible (taut)."""
        return self.tracked and self.cable_ok and self.state is not None

    def flags(self) -> str:
        """Short code of what is wrong, '' when valid (for the flight log)."""
        out = []
        if not self.load_ok:
            out.append("load")
        if not self.vehicle_ok:
            out.append("vehicle")
        if not self.cable_ok:
            out.append("cable")
        if not self.finite:
            out.append("nan")
        if not self.warm:
            out.append("warmup")
        return "|".join(out)


def _finite3(v: Vec3) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


class Estimator:
    """Mocap frames -> :class:`Estimate`. Feed every new frame to :meth:`update`."""

    def __init__(self, cfg: Config) -> None:
        e = cfg.estimator
        self.cable_length = cfg.vehicle.cable_length
        self.tolerance = e.cable_length_tolerance
        self._load = KinematicFilter3(e.velocity_cutoff_hz)
        self._quad = KinematicFilter3(e.velocity_cutoff_hz)
        self._rel = KinematicFilter3(e.cable_rate_cutoff_hz)
        self._last_t_sender: float | None = None
        self._last_t_recv: float | None = None
        self._clock_offset: float | None = None
        self._t_fused: float | None = None  # sample time of the newest frame used
        self._behind: list[float] = []  # sender times of the current run of frames behind it
        self.last: Estimate | None = None
        self.stale_frames = 0  # frames older (by the sender's clock) than one already used
        self.clock_jumps = 0  # re-anchors after the first frame: filters restarted

    def _clear_filters(self) -> None:
        self._load.clear()
        self._quad.clear()
        self._rel.clear()

    def _sample_time(self, frame: FrameLike) -> float | None:
        """Time of the frame for the filters, on the local clock; None = stale, do not use.

        The sender's timestamp (exposure time) is free of network jitter, so it drives the filters'
        dt; it is mapped onto the receive clock by the offset seen on the first frame. Frames
        without a sender clock fall back to the receive time.

        A frame whose sender time is not after the newest frame already used is stale (late,
        duplicated or replayed: the receiver follows a run of older sequence numbers, which a
        replayed burst also is) and is not used. Only a run of RESTART_FRAMES such frames, each
        newer than the one before, is a restarted sender. A clock jump (the sender clock off the
        receive clock by more than CLOCK_JUMP_S: restart, pause) re-anchors the clock and restarts
        the filters, so nothing is differentiated across it and the estimate warms up again.
        """
        ts = frame.t_sender
        if ts is None or not math.isfinite(ts):
            return frame.t_recv
        if self._clock_offset is None:
            self._clock_offset = frame.t_recv - ts
            return ts + self._clock_offset
        t = ts + self._clock_offset
        if self._t_fused is not None and t <= self._t_fused:
            run = self._behind
            if run and ts <= run[-1]:
                run.clear()
            run.append(ts)
            if len(run) < RESTART_FRAMES:
                self.stale_frames += 1
                return None
            run.clear()
            self._reanchor(frame.t_recv - ts)
            return frame.t_recv
        self._behind.clear()
        if abs(t - frame.t_recv) > CLOCK_JUMP_S:
            self._reanchor(frame.t_recv - ts)
            return frame.t_recv
        return t

    def _reanchor(self, offset: float) -> None:
        self._clock_offset = offset
        self.clock_jumps += 1
        self._clear_filters()

    def update(self, frame: FrameLike, thrust_dir: Vec3 | None = None) -> Estimate:
        """The estimate after ``frame``; a stale frame leaves the previous estimate in place (its
        receive time keeps ageing, so the supervisor holds and times out as without frames)."""
        t_s = self._sample_time(frame)
        if t_s is None and self.last is not None:
            if self.last.state is not None:
                self.last.state.thrust_dir = thrust_dir
            return self.last
        t = frame.t_recv if t_s is None else t_s
        self._t_fused = t if self._t_fused is None else max(self._t_fused, t)
        veh, load = frame.vehicle, frame.load
        vehicle_ok = veh is not None and bool(veh.valid) and _finite3(veh.p)
        load_ok = load is not None and bool(load.valid) and _finite3(load.p)
        if vehicle_ok:
            self._quad.update(t, veh.p)
        if load_ok:
            self._load.update(t, load.p)
        if not (vehicle_ok and load_ok):
            est = Estimate(
                frame.t_recv, frame.seq, None, load_ok, vehicle_ok, False, True, False, math.nan
            )
            self.last = est
            return est
        p_Q: Vec3 = veh.p
        p_L: Vec3 = load.p
        d = (p_L[0] - p_Q[0], p_L[1] - p_Q[1], p_L[2] - p_Q[2])
        self._rel.update(t, d)
        length = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        cable_ok = abs(length - self.cable_length) <= self.tolerance
        warm = self._load.warm and self._quad.warm and self._rel.warm
        state = None
        finite = math.isfinite(length)
        if finite and length > 1e-6:
            inv = 1.0 / length
            q = (d[0] * inv, d[1] * inv, d[2] * inv)
            dd = self._rel.v
            # omega = q x d_dot / |d|
            omega = (
                (q[1] * dd[2] - q[2] * dd[1]) * inv,
                (q[2] * dd[0] - q[0] * dd[2]) * inv,
                (q[0] * dd[1] - q[1] * dd[0]) * inv,
            )
            v_L, v_Q = self._load.v, self._quad.v
            finite = _finite3(omega) and _finite3(v_L) and _finite3(v_Q)
            if finite:
                state = SlungState(frame.t_recv, p_L, v_L, q, omega, p_Q, v_Q, thrust_dir)
        else:
            finite = False
        est = Estimate(frame.t_recv, frame.seq, state, True, True, cable_ok, finite, warm, length)
        self.last = est
        return est


def thrust_dir_of(q_att: tuple[float, float, float, float]) -> Vec3:
    """Unit thrust direction ``-R e3`` of an FRD body attitude (w, x, y, z)."""
    w, x, y, z = q_att
    return (-2.0 * (x * z + w * y), -2.0 * (y * z - w * x), -(1.0 - 2.0 * (x * x + y * y)))


def cable_tension(state: SlungState, F: Vec3, m_Q: float, m_L: float, length: float) -> float:
    """Model estimate of the cable tension (N) from the state and the applied thrust force.

    The taut two-body model's ``T_L = [l|w|^2 - q.F/m_Q] / (1/m_L + 1/m_Q)`` (disturbances
    dropped). At hover ``q = e3`` and ``F = -m_A g e3`` give ``T_L = m_L g``; a non-positive value
    means the commanded thrust would let the load fall freely, i.e. slack.
    """
    q, w = state.q, state.omega
    w2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    qF = q[0] * F[0] + q[1] * F[1] + q[2] * F[2]
    return (length * w2 - qF / m_Q) / (1.0 / m_L + 1.0 / m_Q)
