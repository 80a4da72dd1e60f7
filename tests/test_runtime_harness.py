"""Test-side peers of ``companion run`` over real loopback sockets (no tests here).

* :class:`FakeAutopilot`: a minimal PX4 / ArduPilot on a UDP socket speaking real MAVLink 2 bytes
  through pymavlink: HEARTBEAT with ``custom_mode``, ATTITUDE_QUATERNION (``attitude_rate`` 0:
  only once asked with SET_MESSAGE_INTERVAL, as ArduPilot), COMMAND_ACK for DO_SET_MODE (and
  applies it; ``double_ack``: PX4's early ACCEPTED first), arm, SET_MESSAGE_INTERVAL, PARAM_VALUE
  for the parameters of ``params`` (PX4 integers bytewise); a pilot can switch modes.
* :class:`QslmSender`: QSLM v1 frames built with ``struct`` straight from spec ``mocap.md`` (not
  with the project's encoder), plus malformed datagrams on demand.
* :func:`run_companion`: the app as a real subprocess (``python -m companion.cli run``).
"""

from __future__ import annotations

import atexit
import json
import math
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mav_common

ROOT = Path(__file__).resolve().parent.parent
_FILLED_DIR = Path(tempfile.mkdtemp(prefix="companion-test-configs-"))
atexit.register(shutil.rmtree, _FILLED_DIR, True)


def filled_deployment(name: str) -> Path:
    """The shipped deployment ``name`` with its unset vehicle values filled in as a user would
    (the 1 kg test vehicle, hover throttle 0.5), in a temporary directory."""
    text = (ROOT / "configs" / name).read_text()
    for key, value in (("quad_mass", "1.0"), ("hover_throttle", "0.5")):
        assert f"  {key}: null" in text, f"{name} ships {key} set"
        text = text.replace(f"  {key}: null", f"  {key}: {value}")
    out = _FILLED_DIR / name
    out.write_text(text)
    return out


PX4_CONFIG = filled_deployment("px4_mocap.yaml")
ARDUPILOT_CONFIG = filled_deployment("ardupilot_mocap.yaml")
# The test-side mocap streams are open loop (a static or scripted vehicle that never follows the
# commands), so the supervisor's checks of the flight against the commands (saturation, tracking
# error) are off wherever the app flies them.
OPEN_LOOP_SETS = [
    "supervisor.saturation_fraction=null",
    "supervisor.track_err_max_m=null",
    "supervisor.track_growth_s=null",
]

PX4_MODES = {"posctl": 3 << 16, "offboard": 6 << 16, "hold": (4 << 16) | (3 << 24)}
ARDUPILOT_MODES = {"guided": 4, "loiter": 5, "poshold": 16, "land": 9}

# name -> (value, MAV_PARAM_TYPE): what the companion reads at start.
PX4_PARAMS = {"MPC_THR_HOVER": (0.5, 9), "THR_MDL_FAC": (0.0, 9), "COM_OF_LOSS_T": (1.0, 9),
              "COM_OBL_RC_ACT": (0, 6), "NAV_RCL_ACT": (2, 6), "COM_RCL_EXCEPT": (0, 6),
              "EKF2_EV_CTRL": (11, 6), "EKF2_HGT_REF": (3, 6)}  # fmt: skip
ARDUPILOT_PARAMS = {"MOT_THST_HOVER": (0.5, 9), "GUID_OPTIONS": (8, 6), "GUID_TIMEOUT": (3.0, 9),
                    "ATC_ANGLE_BOOST": (0, 2), "MOT_THST_EXPO": (0.65, 9),
                    "MOT_SPIN_MIN": (0.15, 9), "MOT_SPIN_MAX": (0.95, 9),
                    "MOT_HOVER_LEARN": (2, 2), "GPS1_TYPE": (0, 2), "EK3_SRC1_POSXY": (6, 2),
                    "EK3_SRC1_VELXY": (6, 2), "EK3_SRC1_POSZ": (6, 2), "EK3_SRC1_YAW": (6, 2),
                    "VISO_TYPE": (1, 2)}  # fmt: skip


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class _Writer:
    """File-like target of pymavlink's encoder: every packet is one datagram to the companion."""

    def __init__(self, sock: socket.socket, addr: tuple[str, int]) -> None:
        self.sock, self.addr = sock, addr

    def write(self, buf: bytes) -> None:
        try:
            self.sock.sendto(buf, self.addr)
        except OSError:
            pass  # companion not up (ICMP port unreachable): like a real radio, keep going


@dataclass
class Received:
    t: float
    msg: Any


@dataclass
class FakeAutopilot:
    autopilot: str  # "px4" | "ardupilot"
    companion_port: int
    mode: str = "posctl"
    armed: bool = True
    guid_options: int = 8
    hb_rate: float = 10.0
    attitude_rate: float = 50.0
    ack_set_mode: bool = True
    double_ack: bool = False
    set_mode_result: int = 0  # the (last) ACK's result for a known mode
    refuse_modes: tuple[str, ...] = ()  # modes answered DENIED (PX4 without RC: posctl)
    params: dict[str, tuple[float, int]] | None = None  # None: the autopilot's table above
    honour_message_interval: bool = True
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # the attitude it reports
    received: list[Received] = field(default_factory=list)
    mode_log: list[tuple[float, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.autopilot == "ardupilot" and self.mode == "posctl":
            self.mode = "loiter"
        if self.params is None:
            table = ARDUPILOT_PARAMS if self.autopilot == "ardupilot" else PX4_PARAMS
            self.params = dict(table)
        if self.autopilot == "ardupilot":
            self.params["GUID_OPTIONS"] = (self.guid_options, 6)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.005)
        mod = apm if self.autopilot == "ardupilot" else mav_common
        self.mav = mod.MAVLink(_Writer(self.sock, ("127.0.0.1", self.companion_port)), 1, 1)
        self.parser = mod.MAVLink(None, 250, 1)
        self.parser.robust_parsing = True
        self.lock = threading.Lock()
        self.heartbeats = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.mode_log.append((time.monotonic(), self.mode))

    # -- control from the test -------------------------------------------------------------------
    def start(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def pilot_switch(self, mode: str) -> float:
        """The pilot flips the mode switch: new mode in the next HEARTBEAT (sent now)."""
        with self.lock:
            self.mode = mode
            t = time.monotonic()
            self.mode_log.append((t, mode))
            self._heartbeat()
        return t

    def custom_mode(self) -> int:
        table = ARDUPILOT_MODES if self.autopilot == "ardupilot" else PX4_MODES
        return table[self.mode]

    def messages(self, mtype: str) -> list[Received]:
        with self.lock:
            return [r for r in self.received if r.msg.get_type() == mtype]

    def commands(self, command: int) -> list[Received]:
        return [r for r in self.messages("COMMAND_LONG") if r.msg.command == command]

    # -- wire ------------------------------------------------------------------------------------
    def _heartbeat(self) -> None:
        base = 1 | (128 if self.armed else 0)
        ap = 3 if self.autopilot == "ardupilot" else 12
        self.mav.heartbeat_send(2, ap, base, self.custom_mode(), 4)

    def _attitude(self) -> None:
        t_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        self.mav.attitude_quaternion_send(t_ms, *self.q, 0.0, 0.0, 0.0)

    def _on_message(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype == "COMMAND_LONG":
            if m.command == 176:
                new = self._decode_set_mode(m)
                if self.double_ack and self.ack_set_mode:
                    self.mav.command_ack_send(176, 0)  # PX4 mavlink_receiver: always ACCEPTED
                if new is not None and new in self.refuse_modes:
                    self.mav.command_ack_send(176, 2)
                elif new is not None and self.ack_set_mode:
                    self.mav.command_ack_send(176, self.set_mode_result)
                    if self.set_mode_result == 0:
                        self.mode = new
                        self.mode_log.append((time.monotonic(), new))
                        self._heartbeat()
                elif new is None:
                    self.mav.command_ack_send(176, 2)
            elif m.command == 511 and self.honour_message_interval:
                if int(m.param1) == 31 and m.param2 > 0:
                    self.attitude_rate = 1e6 / m.param2
                    self.mav.command_ack_send(511, 0)
                else:
                    self.mav.command_ack_send(511, 4)  # FAILED
            elif m.command == 400:
                self.armed = m.param1 >= 0.5
                self.mav.command_ack_send(400, 0)
                self._heartbeat()
            else:
                self.mav.command_ack_send(m.command, 3)
        elif mtype == "PARAM_REQUEST_READ":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            name = pid.rstrip("\x00")
            assert self.params is not None
            if name in self.params:
                value, ptype = self.params[name]
                wire = float(value)
                if ptype != 9 and self.autopilot == "px4":
                    fmt = {2: "<b", 6: "<i"}[ptype]
                    wire = struct.unpack("<f", struct.pack(fmt, int(value)).ljust(4, b"\x00"))[0]
                idx = list(self.params).index(name)
                self.mav.param_value_send(name.encode(), wire, ptype, len(self.params), idx)

    def _decode_set_mode(self, m: Any) -> str | None:
        if self.autopilot == "ardupilot":
            table = {v: k for k, v in ARDUPILOT_MODES.items()}
            return table.get(int(m.param2))
        cm = (int(m.param2) << 16) | (int(m.param3) << 24)
        return {v: k for k, v in PX4_MODES.items()}.get(cm)

    def _run(self) -> None:
        t_hb = t_att = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            with self.lock:
                if self.heartbeats and now - t_hb >= 1.0 / self.hb_rate:
                    self._heartbeat()
                    t_hb = now
                if self.attitude_rate > 0 and now - t_att >= 1.0 / self.attitude_rate:
                    self._attitude()
                    # Absolute schedule: the 5 ms receive timeout must not stretch the period.
                    t_att = max(t_att + 1.0 / self.attitude_rate, now - 1.0 / self.attitude_rate)
            try:
                data, _ = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:
                continue
            t = time.monotonic()
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a bad packet from the companion is a test failure
                msgs = []
            with self.lock:
                for m in msgs:
                    if m.get_type() == "BAD_DATA":
                        continue
                    self.received.append(Received(t, m))
                    self._on_message(m)


# -- QSLM ----------------------------------------------------------------------------------------
QSLM_HEADER = "<4sBBHIQ"
QSLM_BODY = "<HH3f4f3ff"


def qslm_frame(seq: int, t_us: int, bodies: list[tuple[int, tuple[float, float, float]]]) -> bytes:
    out = struct.pack(QSLM_HEADER, b"QSLM", 1, 0, len(bodies), seq & 0xFFFFFFFF, t_us)
    nan = math.nan
    for body_id, (x, y, z) in bodies:
        out += struct.pack(QSLM_BODY, body_id, 1, x, y, z, 1.0, 0.0, 0.0, 0.0, nan, nan, nan, 0.001)
    return out


MALFORMED: dict[str, bytes] = {
    "length": b"QSLM\x01\x00",
    "magic": struct.pack(QSLM_HEADER, b"XXXX", 1, 0, 0, 1, 0),
    "version": struct.pack(QSLM_HEADER, b"QSLM", 9, 0, 0, 1, 0),
}


@dataclass
class QslmSender:
    port: int
    rate_hz: float = 120.0
    vehicle: tuple[float, float, float] = (0.0, 0.0, -1.5)
    load: tuple[float, float, float] = (0.0, 0.0, -1.1)
    garbage_every: int = 0  # every n-th frame also send one malformed datagram of each kind
    stamp_age_s: float = 0.0  # the capture stamp this much before the send (a mocap latency)
    sent: int = 0
    garbage_sent: int = 0
    t_last: float = 0.0

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.running = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> QslmSender:
        self._thread.start()
        return self

    def pause(self) -> float:
        """Stop sending frames (mocap loss); returns the time of the last frame sent."""
        self.running = False
        time.sleep(2.0 / self.rate_hz)
        return self.t_last

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        t_next = time.monotonic()
        seq = 0
        while not self._stop.is_set():
            t_next += period
            d = t_next - time.monotonic()
            if d > 0:
                time.sleep(d)
            if not self.running:
                continue
            seq += 1
            now = time.monotonic()
            stamp = int((now - self.stamp_age_s) * 1e6)
            pkt = qslm_frame(seq, stamp, [(1, self.vehicle), (2, self.load)])
            try:
                self.sock.sendto(pkt, ("127.0.0.1", self.port))
                self.t_last = now
                self.sent += 1
                if self.garbage_every and seq % self.garbage_every == 0:
                    for bad in MALFORMED.values():
                        self.sock.sendto(bad, ("127.0.0.1", self.port))
                    self.garbage_sent += 1
            except OSError:
                pass


# -- the app -------------------------------------------------------------------------------------
@dataclass
class Companion:
    proc: subprocess.Popen[str]
    mavlink_port: int
    mocap_port: int
    log: Path

    def wait(self, timeout: float) -> tuple[int, dict[str, Any] | None, str, str]:
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
            raise AssertionError(f"companion did not exit in {timeout} s\n{err[-3000:]}") from None
        summary = None
        for line in reversed(out.strip().splitlines()):
            if line.startswith("{"):
                summary = json.loads(line)
                break
        return self.proc.returncode, summary, out, err


def run_companion(
    tmp: Path,
    config: Path,
    *,
    mavlink_port: int | None = None,
    mocap_port: int | None = None,
    sets: list[str] | None = None,
    extra: list[str] | None = None,
    duration: float = 12.0,
) -> Companion:
    mavlink_port = mavlink_port or free_udp_port()
    mocap_port = mocap_port or free_udp_port()
    log = tmp / "flight.csv"
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "run",
        "--config",
        str(config),
        "--mavlink",
        f"udpin:127.0.0.1:{mavlink_port}",
        "--mocap-listen",
        f"127.0.0.1:{mocap_port}",
        "--duration",
        str(duration),
        "--log",
        str(log),
        "--json",
        "--set",
        "mavlink.heartbeat_timeout_s=1.0",
        "--set",
        "mission.prestream_s=1.1",  # PX4 wants > 1 s; 0.1 s of margin over loopback jitter
        "--set",
        "mission.engage=request",  # these tests watch the app ask for the mode
        *[a for s in OPEN_LOOP_SETS for a in ("--set", s)],
    ]
    for s in sets or []:
        cmd += ["--set", s]
    cmd += extra or []
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        cmd, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    return Companion(proc, mavlink_port, mocap_port, log)


def quat_norm(q: Any) -> float:
    return math.sqrt(sum(float(x) * float(x) for x in q))
