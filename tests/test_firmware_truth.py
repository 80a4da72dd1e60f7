"""Truth mode (``companion vehicle --firmware-truth``) against a fake firmware written here.

The fake does what the firmware does on its MAVLink link: it sends HEARTBEATs until asked, answers
``MAV_CMD_SET_MESSAGE_INTERVAL`` with ``COMMAND_ACK`` and then streams a known motion on its own
clock: PX4 style (``HIL_STATE_QUATERNION`` with ``time_usec`` 0, as PX4's stream leaves it, and
``SYSTEM_TIME``), ArduPilot style (``SIM_STATE`` + ``SYSTEM_TIME``) or the estimator's
(``LOCAL_POSITION_NED`` + ``ATTITUDE_QUATERNION``). The motion: hover, a horizontal acceleration
step of 1 m/s^2 for 1 s, then constant speed. The mocap frames are read back from a real UDP
socket and decoded with the companion's own QSLM parser.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.config import load_config
from companion.mocap.qslm import parse_qslm
from companion.vehicle.firmware_truth import FirmwareTruthVehicle
from companion.vehicle.sitl_hil import ned_to_geodetic

G = 9.81
L = 0.4
A = 1.0  # m/s^2, the acceleration step
T_HOVER, T_ACC, T_END = 2.0, 1.0, 8.0
DT = 0.01  # the fake's 100 Hz
HOME = (47.397742, 8.545594, 488.0)
AP_HOME = (-35.363261, 149.165230, 584.0)
AP_M_PER_E7 = 0.011131884502145034  # ArduPilot's LOCATION_SCALING_FACTOR


def motion(t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Vehicle position and velocity (NED) at time t."""
    z = -2.0
    if t <= T_HOVER:
        return (0.0, 0.0, z), (0.0, 0.0, 0.0)
    if t <= T_HOVER + T_ACC:
        s = t - T_HOVER
        return (0.5 * A * s * s, 0.0, z), (A * s, 0.0, 0.0)
    s = t - T_HOVER - T_ACC
    return (0.5 * A * T_ACC**2 + A * T_ACC * s, 0.0, z), (A * T_ACC, 0.0, 0.0)


class FakeFirmware(threading.Thread):
    """See the module docstring. ``stall_at``/``stall_s``: the fake stops sending for that many
    wall seconds at that firmware time, then sends the backlog at once (as a busy host would
    deliver it)."""

    def __init__(
        self,
        target: tuple[str, int],
        style: str,
        stall_at: float | None = None,
        stall_s: float = 0.0,
        duplicate_at: float | None = None,
    ) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.target = target
        self.style = style
        self.stall_at = stall_at
        self.stall_s = stall_s
        self.duplicate_at = duplicate_at
        self.mav = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.asked: dict[int, float] = {}
        self.done = threading.Event()
        self.error: BaseException | None = None
        self.wanted = {
            "px4": {115, 2},
            "ardupilot": {108, 2},
            "ekf": {32, 31},
        }[style]

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.target)

    def _poll(self) -> None:
        try:
            data, _ = self.sock.recvfrom(4096)
        except TimeoutError:
            return
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_LONG" and m.command == 511:
                assert (m.target_system, m.target_component) == (1, 1)
                self.asked[int(m.param1)] = m.param2
                self.send(self.mav.command_ack_encode(511, 0))

    def messages(self, t: float) -> list:
        p, v = motion(t)
        ms = int(round(t * 1000))
        if self.style == "px4":
            lat, lon, alt = ned_to_geodetic(p, *HOME)
            return [
                self.mav.system_time_encode(0, ms),
                self.mav.hil_state_quaternion_encode(
                    0,  # PX4's stream never sets time_usec
                    [1.0, 0.0, 0.0, 0.0],
                    0.0,
                    0.0,
                    0.0,
                    int(round(lat * 1e7)),
                    int(round(lon * 1e7)),
                    int(round(alt * 1000)),
                    int(round(v[0] * 100)),
                    int(round(v[1] * 100)),
                    int(round(v[2] * 100)),
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
            ]
        if self.style == "ardupilot":
            lat = AP_HOME[0] + p[0] / AP_M_PER_E7 * 1e-7
            lon = AP_HOME[1] + p[1] / (AP_M_PER_E7 * math.cos(math.radians(AP_HOME[0]))) * 1e-7
            lat_i, lon_i = int(round(lat * 1e7)), int(round(lon * 1e7))
            return [
                self.mav.system_time_encode(0, ms),
                self.mav.sim_state_encode(
                    *(1.0, 0.0, 0.0, 0.0),
                    *(0.0, 0.0, 0.0),
                    *(0.0, 0.0, -G),
                    *(0.0, 0.0, 0.0),
                    lat * 1e7,  # as ArduPilot fills it: degrees x 1e7 in the float field
                    lon * 1e7,
                    AP_HOME[2] - p[2],
                    0.0,
                    0.0,
                    *v,
                    lat_i,
                    lon_i,
                ),
            ]
        return [
            self.mav.attitude_quaternion_encode(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            self.mav.local_position_ned_encode(ms, *p, *v),
        ]

    def run(self) -> None:
        try:
            end = time.monotonic() + 5.0
            while not self.wanted <= set(self.asked):
                assert time.monotonic() < end, f"not asked for {self.wanted}: {self.asked}"
                self.send(self.mav.heartbeat_encode(2, 12, 0, 0, 0))
                self._poll()
            n = int(round(T_END / DT))
            for k in range(n + 1):
                t = k * DT
                if self.stall_at is not None and abs(t - self.stall_at) < 1e-9:
                    time.sleep(self.stall_s)
                for m in self.messages(t):
                    self.send(m)
                if self.duplicate_at is not None and abs(t - self.duplicate_at) < 1e-9:
                    self.send(self.messages(t)[-1])
                if k % 10 == 9:
                    time.sleep(0.002)  # a socket buffer's worth at most, far faster than real time
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
        finally:
            self.done.set()

    def close(self) -> None:
        self.sock.close()


def mocap_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def read_frames(s: socket.socket) -> list[tuple[float, tuple[float, float, float]]]:
    """(firmware time, load minus vehicle position) of each frame received."""
    out = []
    while True:
        try:
            data = s.recv(65535)
        except TimeoutError:
            return sorted(out)
        f = parse_qslm(data)
        b = {x.body_id: x for x in f.bodies}
        rel = tuple(b[2].p[i] - b[1].p[i] for i in range(3))
        out.append((f.t_sender, rel))


def overrides(firmware: str, source: str, mocap: tuple[str, int]) -> list[str]:
    return [
        f"sim_vehicle.firmware.truth.firmware={firmware}",
        f"sim_vehicle.firmware.truth.source={source}",
        "sim_vehicle.firmware.truth.mavlink=udpin:127.0.0.1:0",
        "sim_vehicle.firmware.truth.floor_z=null",  # the fake's first fix is in the air
        f"sim_vehicle.mocap.to={mocap[0]}:{mocap[1]}",
        "sim_vehicle.mocap.rate_hz=1000",  # one frame per sample
        "sim_vehicle.disturbances=false",  # no load drag: the textbook pendulum
        "plant.quad_mass=1.0",
        "plant.load_mass=0.05",
        f"plant.cable_length={L}",
    ]


def fly(style: str, **fake_kw) -> tuple[list, FirmwareTruthVehicle, FakeFirmware]:
    firmware, source = {
        "px4": ("px4", "auto"),
        "ardupilot": ("ardupilot", "auto"),
        "ekf": ("ardupilot", "ekf"),
    }[style]
    ms = mocap_socket()
    cfg = load_config(None, overrides(firmware, source, ms.getsockname())).config
    veh = FirmwareTruthVehicle(cfg, out=lambda s: None)
    veh.open()
    fake = FakeFirmware(veh.address, style, **fake_kw)
    th = threading.Thread(target=veh.serve, kwargs={"duration_s": 20.0}, daemon=True)
    try:
        th.start()
        fake.start()
        assert fake.done.wait(15.0), "fake firmware did not finish"
        assert fake.error is None, fake.error
        end = time.monotonic() + 3.0
        while veh.load.t < T_END - 1e-9 and time.monotonic() < end:
            time.sleep(0.02)
        veh.stop()
        th.join(2.0)
        assert not th.is_alive()
        frames = read_frames(ms)
    finally:
        veh.stop()
        veh.close()
        fake.close()
        ms.close()
    return frames, veh, fake


def crossings(ts: list[float], xs: list[float]) -> list[float]:
    out = []
    for i in range(1, len(xs)):
        if xs[i - 1] < 0.0 <= xs[i]:
            out.append(ts[i - 1] + (ts[i] - ts[i - 1]) * (-xs[i - 1]) / (xs[i] - xs[i - 1]))
    return out


def check_swing(frames: list) -> None:
    ts = [f[0] for f in frames]
    assert ts[0] == pytest.approx(0.0, abs=1e-9) and ts[-1] == pytest.approx(T_END, abs=1e-6)
    hover_f = [r for t, r in frames if t <= T_HOVER]
    # Hangs at rest: straight below, the cable's length.
    for r in hover_f:
        assert r == pytest.approx((0.0, 0.0, L), abs=2e-5)
    acc = [(t, r) for t, r in frames if T_HOVER < t <= T_HOVER + T_ACC]
    # Swings opposite to the acceleration, to 2 atan(a/g) from the vertical.
    assert all(r[0] <= 2e-5 for _, r in acc)
    peak = max(math.atan2(-r[0], r[2]) for _, r in acc)
    assert peak == pytest.approx(2.0 * math.atan(A / G), rel=0.03)
    coast = [(t, r) for t, r in frames if t > T_HOVER + T_ACC + 0.05]
    c = crossings([t for t, _ in coast], [r[0] for _, r in coast])
    assert len(c) >= 3
    period = (c[-1] - c[0]) / (len(c) - 1)
    assert period == pytest.approx(2 * math.pi * math.sqrt(L / G), rel=0.01)


@pytest.mark.parametrize("style", ["px4", "ardupilot", "ekf"])
def test_load_swings_as_a_pendulum_below_the_firmware_vehicle(style: str) -> None:
    frames, veh, fake = fly(style)
    wanted = {"px4": {115: 1e4, 2: 5e3}, "ardupilot": {108: 1e4, 2: 5e3}, "ekf": {32: 1e4, 31: 1e4}}
    assert fake.asked == wanted[style]  # 100 Hz truth, the clock at 200 Hz
    assert veh.samples == int(round(T_END / DT)) + 1
    assert veh.load.counts["jump"] == veh.load.counts["restart"] == 0
    assert len(frames) == veh.samples
    check_swing(frames)
    assert veh.truth_rate_hz() == pytest.approx(100.0, rel=1e-6)


def test_a_wall_clock_stall_does_not_change_the_physics() -> None:
    """The same samples, once with the fake stalled 0.6 s (wall) in the middle of the swing and
    its backlog delivered at once: the load's motion is the same at every firmware time."""
    calm, veh_a, _ = fly("px4")
    stalled, veh_b, _ = fly("px4", stall_at=T_HOVER + 0.5, stall_s=0.6, duplicate_at=4.0)
    assert veh_a.max_wall_gap_s < 0.4 <= 0.55 < veh_b.max_wall_gap_s  # the stall happened
    assert veh_b.load.counts["repeat"] == 1  # the duplicate was ignored
    assert [t for t, _ in calm] == [t for t, _ in stalled]
    worst = max(
        max(abs(a[i] - b[i]) for i in range(3))
        for (_, a), (_, b) in zip(calm, stalled, strict=True)
    )
    assert worst < 2e-6  # float32 of the frames
    check_swing(stalled)


def test_refuses_a_truth_link_off_this_host() -> None:
    cfg = load_config(
        None, ["sim_vehicle.firmware.truth.mavlink=udpin:10.0.0.5:14553", "plant.quad_mass=3"]
    ).config
    with pytest.raises(ValueError, match="127.0.0.1"):
        FirmwareTruthVehicle(cfg)
    cfg = load_config(
        None, ["sim_vehicle.firmware.truth.mavlink=tcp:127.0.0.1:5760", "plant.quad_mass=3"]
    ).config
    with pytest.raises(ValueError, match="udpin:HOST:PORT"):
        FirmwareTruthVehicle(cfg)
    cfg = load_config(
        None, ["sim_vehicle.firmware.truth.source=sim_state", "plant.quad_mass=3"]
    ).config
    with pytest.raises(ValueError, match="not streamed by px4"):
        FirmwareTruthVehicle(cfg)


def test_warns_when_the_load_is_heavier_than_five_percent() -> None:
    light = load_config(None, ["plant.quad_mass=1.0", "plant.load_mass=0.05"]).config
    heavy = load_config(None, ["plant.quad_mass=1.0", "plant.load_mass=0.06"]).config
    assert FirmwareTruthVehicle(light).warnings == []
    (w,) = FirmwareTruthVehicle(heavy).warnings
    assert "6.0 %" in w and "does not feel it" in w


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_cli_truth_mode_end_to_end() -> None:
    """``companion vehicle --firmware-truth px4`` as a process: asks, steps, streams, and prints
    its summary on SIGINT."""
    ms = mocap_socket()
    port = free_port()
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "vehicle",
        "--firmware-truth",
        "px4",
        "--mavlink",
        f"udpin:127.0.0.1:{port}",
        "--mocap-to",
        f"127.0.0.1:{ms.getsockname()[1]}",
        "--set",
        "sim_vehicle.firmware.truth.floor_z=null",
        "--set",
        "sim_vehicle.mocap.rate_hz=1000",
        "--set",
        "sim_vehicle.disturbances=false",
        "--set",
        "plant.quad_mass=1.0",
        "--set",
        f"plant.cable_length={L}",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ)
    )
    fake = FakeFirmware(("127.0.0.1", port), "px4")
    try:
        line = proc.stdout.readline()  # the banner: the socket is bound
        assert line.startswith("truth: px4 ground truth (HIL_STATE_QUATERNION)"), line
        fake.start()
        assert fake.done.wait(15.0) and fake.error is None, fake.error
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        fake.close()
    frames = read_frames(ms)
    ms.close()
    assert proc.returncode == 0, err
    assert "truth: 801 samples of HIL_STATE_QUATERNION (100.0 Hz firmware time)" in out
    assert "warning" not in err
    check_swing(frames)
