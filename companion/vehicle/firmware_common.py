"""I/O shared by the two firmware physics servers: the mocap publisher (the same QSLM emitter as
the simulated vehicle, vehicle = body 1, load = body 2, latency from ``plant.delays``), the
optional lock-step with the companion (acknowledgements of :mod:`companion.mocap.lockstep`), and
the IMU noise of ``plant.delays`` (the firmware runs its own estimator on it, so the delay model's
attitude-estimate error and telemetry delays are the firmware's own, not modelled here)."""

from __future__ import annotations

import select
import time
from collections.abc import Callable

from companion.config import Config
from companion.config.sim_vehicle import MocapEmitterConfig
from companion.mocap.lockstep import parse_ack
from companion.types import Vec3

from .emitter import MocapEmitter, emitter_config
from .firmware_plant import FirmwarePlant


def imu_noise(cfg: Config) -> tuple[Vec3, Vec3] | None:
    """(gyro rad/s, accel m/s^2) std per axis of ``plant.delays`` for the IMU a server feeds the
    firmware; None when both are zero (the server keeps its own default)."""
    d = cfg.plant.delays
    g, a = tuple(d.gyro_noise), tuple(d.accel_noise)
    if not any(x > 0.0 for x in g + a):
        return None
    return g, a  # type: ignore[return-value]


def mocap_publisher(cfg: Config, out: Callable[[str], None] | None) -> MocapPublisher:
    """The servers' mocap: ``sim_vehicle.mocap`` under ``plant.delays`` (emitter_config)."""
    mc, note = emitter_config(cfg)
    if note is not None and out is not None:
        out(f"warning: {note}")
    fc = cfg.sim_vehicle.firmware
    return MocapPublisher(mc, cfg.sim_vehicle.seed, fc.companion_lockstep, fc.companion_timeout_s)


def _seq_at_least(a: int, b: int) -> bool:
    """a >= b in 32-bit sequence arithmetic."""
    return ((a - b) & 0xFFFFFFFF) < 1 << 31


class CompanionSync:
    """Waits, after each mocap frame sent, for the companion's acknowledgement of it.

    The very first frame is waited for (up to ``timeout_s``, wall): a companion started before the
    physics is in lock-step from the first frame, so the run repeats exactly. Without one the
    physics goes on and waits for nothing until an acknowledgement arrives (the companion joins
    then, e.g. started later); a frame not acknowledged within ``timeout_s`` drops it out again
    until the next acknowledgement (``timeouts`` counts these).
    """

    def __init__(
        self,
        emitter: MocapEmitter,
        enabled: bool,
        timeout_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.emitter = emitter
        self.enabled = enabled
        self.timeout_s = timeout_s
        self.clock = clock
        self.joined = False
        self._first = True
        self.acks = 0
        self.waits = 0
        self.timeouts = 0
        self._done: int | None = None  # newest seq acknowledged
        self._checked: int | None = None

    def _drain(self, timeout: float) -> None:
        sock = self.emitter.socket
        if sock is None:
            return
        r, _, _ = select.select([sock], [], [], max(0.0, timeout))
        while r:
            try:
                data = sock.recv(64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP refused from an earlier send: not an acknowledgement
                return
            ack = parse_ack(data)
            if ack is not None:
                self.acks += 1
                self.joined = True
                if self._done is None or _seq_at_least(ack[0], self._done):
                    self._done = ack[0]
            r, _, _ = select.select([sock], [], [], 0.0)

    def after_flush(self) -> None:
        """Call after ``emitter.flush``: blocks until the newest frame sent is acknowledged."""
        if not self.enabled:
            return
        seq = self.emitter.last_sent_seq
        if seq is None or seq == self._checked:
            return
        self._checked = seq
        self._drain(0.0)
        if not self.joined and not self._first:
            return
        self._first = False
        self.waits += 1
        deadline = self.clock() + self.timeout_s
        while self._done is None or not _seq_at_least(self._done, seq):
            left = deadline - self.clock()
            if left <= 0.0:
                if self.joined:
                    self.timeouts += 1
                self.joined = False
                return
            self._drain(left)


class MocapPublisher:
    """Samples the firmware plant into QSLM frames on the simulation clock."""

    def __init__(
        self, cfg: MocapEmitterConfig, seed: int, lockstep: bool, timeout_s: float
    ) -> None:
        self.emitter = MocapEmitter(cfg, seed=seed)
        self.sync = CompanionSync(self.emitter, lockstep, timeout_s)

    def open(self) -> None:
        self.emitter.open()

    def close(self) -> None:
        self.emitter.close()

    def restart(self) -> None:
        self.emitter.restart()

    def publish(self, fp: FirmwarePlant) -> None:
        t = fp.t
        if self.emitter.due(t):
            self.emitter.capture(t, fp.p_Q, fp.att, fp.v_Q, fp.p_L, fp.v_L)
        self.emitter.flush(t)
        self.sync.after_flush()
