"""Mocap emitter of the simulated vehicle: QSLM v1 frames of body 1 (vehicle) and body 2 (load).

Encoded here with ``struct`` (layout in the mocap spec) so the simulator stays independent of the
receiver it is meant to test. Imperfections, each a knob of ``MocapEmitterConfig``: position noise,
latency + jitter, random drops, reordering (a frame held back one period so the next overtakes
it), load occlusion (body 2 sent with the valid bit cleared) and a scheduled total dropout.
Times are simulation seconds; ``t_us`` in the header is the capture time on the sim clock.
"""

from __future__ import annotations

import heapq
import math
import random
import socket
import struct
from dataclasses import dataclass

from companion.config import Config
from companion.config.sim_vehicle import MocapEmitterConfig
from companion.mocap.receiver import parse_hostport
from companion.types import Quat, Vec3

QSLM_HEADER = struct.Struct("<4sBBHIQ")
QSLM_BODY = struct.Struct("<HH3f4f3ff")
QSLM_MAGIC = b"QSLM"
QSLM_VERSION = 1
FLAG_VALID = 1
FLAG_VEL_VALID = 2

_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(slots=True)
class BodySample:
    body_id: int
    p: Vec3
    q: Quat
    v: Vec3 | None = None
    valid: bool = True
    error: float = math.nan


def encode_qslm(seq: int, t_us: int, bodies: list[BodySample]) -> bytes:
    """One QSLM v1 datagram (NED world, FRD body)."""
    parts = [QSLM_HEADER.pack(QSLM_MAGIC, QSLM_VERSION, 0, len(bodies), seq & 0xFFFFFFFF, t_us)]
    for b in bodies:
        flags = (FLAG_VALID if b.valid else 0) | (FLAG_VEL_VALID if b.v is not None else 0)
        v = b.v if b.v is not None else _NAN3
        parts.append(QSLM_BODY.pack(b.body_id, flags, *b.p, *b.q, *v, b.error))
    return b"".join(parts)


def emitter_config(cfg: Config) -> tuple[MocapEmitterConfig, str | None]:
    """The emitter's settings under the one delay model of every simulator (``plant.delays``,
    companion/model/sensing.py): latency ``plant.delays.mocap_latency_s`` and, when set,
    ``plant.delays.mocap_rate_hz`` in place of ``sim_vehicle.mocap.rate_hz``. The older
    ``sim_vehicle.mocap.latency_s`` is a deprecated alias that adds to it; the second item is the
    message saying so (None when it is 0)."""
    mc, d = cfg.sim_vehicle.mocap, cfg.plant.delays
    note = None
    if mc.latency_s > 0.0:
        note = (
            f"sim_vehicle.mocap.latency_s ({mc.latency_s:g} s) is deprecated: it adds to "
            f"plant.delays.mocap_latency_s ({d.mocap_latency_s:g} s), the mocap latency every "
            "simulator models; set that instead"
        )
    upd: dict[str, float] = {"latency_s": d.mocap_latency_s + mc.latency_s}
    if d.mocap_rate_hz is not None:
        upd["rate_hz"] = d.mocap_rate_hz
    return mc.model_copy(update=upd), note


def destination(text: str) -> tuple[str, int]:
    """'HOST:PORT' to send to (the receiver's parser; a destination needs a host)."""
    host, port = parse_hostport(text)
    if not host:
        raise ValueError(f"{text!r}: expected HOST:PORT with a host to send to")
    return host, port


class MocapEmitter:
    """Schedules, degrades and sends QSLM frames; call :meth:`capture` when ``due(t)``."""

    def __init__(self, cfg: MocapEmitterConfig, seed: int = 0, to: str | None = None) -> None:
        self.cfg = cfg
        self.addr = destination(to or cfg.to)
        self.rng = random.Random(seed)
        self.period = 1.0 / cfg.rate_hz
        self.next_t = 0.0
        self.seq = 0
        self._queue: list[tuple[float, int, bytes]] = []
        self._sock: socket.socket | None = None
        self.sent = 0
        self.dropped = 0
        self.occluded = 0
        self.reordered = 0
        self.in_dropout = 0
        self.send_errors = 0
        self.last_sent_seq: int | None = None

    @property
    def socket(self) -> socket.socket | None:
        """The sending socket (lock-step acknowledgements come back to it)."""
        return self._sock

    def open(self) -> None:
        if self._sock is None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setblocking(False)
            self._sock = s

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def restart(self) -> None:
        """The simulation clock restarted at 0 (physics reset): reschedule, drop queued frames."""
        self.next_t = 0.0
        self._queue.clear()

    def due(self, t: float) -> bool:
        return t + 1e-9 >= self.next_t

    def capture(self, t: float, p_Q: Vec3, q_Q: Quat, v_Q: Vec3, p_L: Vec3, v_L: Vec3) -> None:
        """Sample the truth at sim time ``t`` and queue the frame (or drop it)."""
        c, rng = self.cfg, self.rng
        self.next_t += self.period
        if self.next_t < t:  # fell far behind (sim paused): do not emit a burst
            self.next_t = t + self.period
        seq = self.seq
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        if c.dropout_at_s is not None and c.dropout_at_s <= t < c.dropout_at_s + c.dropout_for_s:
            self.in_dropout += 1
            return
        if c.drop_prob > 0.0 and rng.random() < c.drop_prob:
            self.dropped += 1
            return
        err = c.noise_p if c.noise_p > 0.0 else math.nan
        load_ok = not (c.load_occlusion_prob > 0.0 and rng.random() < c.load_occlusion_prob)
        if not load_ok:
            self.occluded += 1
        bodies = [
            BodySample(1, self._noisy(p_Q), q_Q, self._vel(v_Q), True, err),
            BodySample(
                2,
                self._noisy(p_L) if load_ok else _NAN3,
                (1.0, 0.0, 0.0, 0.0),
                self._vel(v_L) if load_ok else None,
                load_ok,
                err,
            ),
        ]
        data = encode_qslm(seq, int(round(t * 1e6)), bodies)
        delay = c.latency_s + (rng.uniform(0.0, c.jitter_s) if c.jitter_s > 0.0 else 0.0)
        if c.reorder_prob > 0.0 and rng.random() < c.reorder_prob:
            # Held back by 1.5 periods: the next frame is sent before this one.
            delay += 1.5 * self.period
            self.reordered += 1
        heapq.heappush(self._queue, (t + delay, seq, data))

    def _noisy(self, p: Vec3) -> Vec3:
        s = self.cfg.noise_p
        if s <= 0.0:
            return p
        g = self.rng.gauss
        return (p[0] + g(0.0, s), p[1] + g(0.0, s), p[2] + g(0.0, s))

    def _vel(self, v: Vec3) -> Vec3 | None:
        if not self.cfg.send_velocity:
            return None
        s = self.cfg.noise_v
        if s <= 0.0:
            return v
        g = self.rng.gauss
        return (v[0] + g(0.0, s), v[1] + g(0.0, s), v[2] + g(0.0, s))

    def flush(self, t: float) -> None:
        """Send every queued frame whose (delayed) send time has come."""
        q = self._queue
        while q and q[0][0] <= t:
            _, seq, data = heapq.heappop(q)
            if self._sock is None:
                continue
            try:
                self._sock.sendto(data, self.addr)
                self.sent += 1
                self.last_sent_seq = seq
            except OSError:
                # Nobody listening (ICMP refused) or buffer full: a lost frame, as on a real LAN.
                self.send_errors += 1

    def stats(self) -> dict[str, int]:
        return {
            "frames_sent": self.sent,
            "frames_dropped": self.dropped,
            "load_occluded": self.occluded,
            "reordered": self.reordered,
            "dropout_frames": self.in_dropout,
            "send_errors": self.send_errors,
        }
