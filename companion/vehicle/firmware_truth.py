"""``companion vehicle --firmware-truth px4|ardupilot``: the firmware flies its own vehicle on its
own physics (PX4 SIH, ArduPilot SITL's built-in models); this mode reads that vehicle's ground
truth over MAVLink, hangs a simulated load below it (:mod:`companion.model.driven_load`) and
streams vehicle (body 1) and load (body 2) as QSLM mocap, so ``companion run`` flies it unchanged.

Its own MAVLink link (``sim_vehicle.firmware.truth.mavlink``, 127.0.0.1 only) to the firmware, on
which it asks with ``MAV_CMD_SET_MESSAGE_INTERVAL`` (re-asked while a stream is missing) for:

- PX4 (``source: hil_state``): ``HIL_STATE_QUATERNION``. PX4's stream
  (``src/modules/mavlink/streams/HIL_STATE_QUATERNION.hpp``) fills it from the
  ``vehicle_*_groundtruth`` topics SIH publishes: ``lat``/``lon`` 1e-7 deg, ``alt`` mm AMSL,
  ``vx/vy/vz`` cm/s of the local ground truth, ``attitude_quaternion`` (w, x, y, z). It leaves
  ``time_usec`` at 0, so such a sample takes the firmware time of the newest ``SYSTEM_TIME``
  (``time_boot_ms``) that arrived before it; a non-zero ``time_usec`` is used as is.
- ArduPilot (``source: sim_state``): ``SIM_STATE`` (``SIM::sim_state_send``, libraries/SITL):
  ``q1..q4`` of the physics, ``lat_int``/``lon_int`` 1e-7 deg, ``alt`` m, ``vn/ve/vd`` m/s; no time
  field, stamped by ``SYSTEM_TIME`` as above. (``SIMSTATE`` has no altitude or velocity.)
- ``source: ekf`` (either firmware): ``LOCAL_POSITION_NED`` (``time_boot_ms``, position and
  velocity of the estimator) with the newest ``ATTITUDE_QUATERNION``.

Geodetic fixes become NED about the first fix on the firmware's own sphere, smoothed with the
truth velocity (their 1e-7 degree steps are 1.1 cm: ``fix_smoothing_s``). Everything is stepped
on the firmware's time, never the host's: a stalled host delivers a backlog of samples that are
integrated exactly as if they had arrived on time. The mocap frames carry the firmware time
(QSLM ``t_us``) and go out as each sample is taken, with ``sim_vehicle.mocap``'s imperfections.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.config import Config
from companion.mocap.receiver import parse_hostport
from companion.model.driven_load import (
    EARTH_RADIUS_ARDUPILOT,
    EARTH_RADIUS_PX4,
    Advance,
    DrivenLoad,
    FixSmoother,
    GeoOrigin,
    LoadParams,
    PivotSample,
    ned_from_geodetic,
)
from companion.types import Quat

from .emitter import MocapEmitter

PX4_TRUTH_PORT = 19410  # px4-rc.mavlink: the SIH display link sends from 19450+i to 19410+i
ARDUPILOT_TRUTH_PORT = 14553  # arducopter --serial2 udpclient:127.0.0.1:14553
MAV_CMD_SET_MESSAGE_INTERVAL = 511


@dataclass(frozen=True, slots=True)
class Link:
    """Parsed ``sim_vehicle.firmware.truth.mavlink``."""

    mode: str  # "udpin": bind and answer the sender; "udpout": send to
    host: str
    port: int


def parse_link(url: str) -> Link:
    mode, _, rest = url.partition(":")
    if mode not in ("udpin", "udpout") or not rest:
        raise ValueError(
            f"sim_vehicle.firmware.truth.mavlink: {url!r}: expected udpin:HOST:PORT "
            "(bind, answer the firmware) or udpout:HOST:PORT"
        )
    host, port = parse_hostport(rest)
    host = host or "127.0.0.1"
    return Link(mode, host, port)


def default_link(firmware: str, instance: int) -> str:
    if firmware == "px4":
        return f"udpin:127.0.0.1:{PX4_TRUTH_PORT + instance}"
    return f"udpin:127.0.0.1:{ARDUPILOT_TRUTH_PORT}"


@dataclass(slots=True)
class Truth:
    """One ground-truth sample of the firmware's vehicle."""

    t: float
    lat: float | None  # degrees (None: ``p`` is already local NED)
    lon: float | None
    alt: float | None  # m AMSL
    p: tuple[float, float, float] | None
    v: tuple[float, float, float]
    q: Quat | None


@dataclass(slots=True)
class StreamStats:
    received: int = 0
    first_wall: float | None = None
    last_wall: float | None = None
    asked: int = 0


class TruthDecoder:
    """MAVLink messages of the firmware -> :class:`Truth` samples (unit conversions only)."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.clock: float | None = None  # newest SYSTEM_TIME, s
        self.att: Quat | None = None  # newest ATTITUDE_QUATERNION (ekf source)
        self.unstamped = 0  # truth before any SYSTEM_TIME

    @property
    def truth_type(self) -> str:
        return {
            "hil_state": "HIL_STATE_QUATERNION",
            "sim_state": "SIM_STATE",
            "ekf": "LOCAL_POSITION_NED",
        }[self.source]

    def wanted(self) -> dict[str, int]:
        """Message name -> id this source needs streamed."""
        if self.source == "hil_state":
            return {"HIL_STATE_QUATERNION": 115, "SYSTEM_TIME": 2}
        if self.source == "sim_state":
            return {"SIM_STATE": 108, "SYSTEM_TIME": 2}
        return {"LOCAL_POSITION_NED": 32, "ATTITUDE_QUATERNION": 31}

    def _stamp(self) -> float | None:
        if self.clock is None:
            self.unstamped += 1
        return self.clock

    def decode(self, m: Any) -> Truth | None:
        kind = m.get_type()
        if kind == "SYSTEM_TIME":
            self.clock = m.time_boot_ms * 1e-3
            return None
        if kind == "ATTITUDE_QUATERNION":
            self.att = (m.q1, m.q2, m.q3, m.q4)
            return None
        if kind == "HIL_STATE_QUATERNION" and self.source == "hil_state":
            t = m.time_usec * 1e-6 if m.time_usec else self._stamp()
            if t is None:
                return None
            q = tuple(float(c) for c in m.attitude_quaternion)
            return Truth(
                t,
                m.lat * 1e-7,
                m.lon * 1e-7,
                m.alt * 1e-3,
                None,
                (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01),
                (q[0], q[1], q[2], q[3]),
            )
        if kind == "SIM_STATE" and self.source == "sim_state":
            t = self._stamp()
            if t is None:
                return None
            # ArduPilot fills the float lat/lon with degrees x 1e7 too: the int fields are exact.
            lat = m.lat_int * 1e-7 if m.lat_int else m.lat
            lon = m.lon_int * 1e-7 if m.lon_int else m.lon
            return Truth(t, lat, lon, m.alt, None, (m.vn, m.ve, m.vd), (m.q1, m.q2, m.q3, m.q4))
        if kind == "LOCAL_POSITION_NED" and self.source == "ekf":
            return Truth(
                m.time_boot_ms * 1e-3,
                None,
                None,
                None,
                (m.x, m.y, m.z),
                (m.vx, m.vy, m.vz),
                self.att,
            )
        return None


def _unit_quat(q: Quat | None) -> Quat:
    if q is None:
        return (1.0, 0.0, 0.0, 0.0)
    n = math.sqrt(sum(c * c for c in q))
    if not (math.isfinite(n) and n > 0.5):
        return (1.0, 0.0, 0.0, 0.0)
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


class FirmwareTruthVehicle:
    """The truth mode; :meth:`open`, then :meth:`serve` (blocking) until :meth:`stop`."""

    def __init__(
        self,
        cfg: Config,
        out: Callable[[str], None] = print,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        sv = cfg.sim_vehicle
        tc = sv.firmware.truth
        pc = cfg.plant
        self.cfg = cfg
        self.tc = tc
        self.out = out
        self.wall = wall
        source = tc.source
        if source == "auto":
            source = "hil_state" if tc.firmware == "px4" else "sim_state"
        if (tc.firmware, source) in (("px4", "sim_state"), ("ardupilot", "hil_state")):
            raise ValueError(
                f"sim_vehicle.firmware.truth.source: {source!r} is not streamed by "
                f"{tc.firmware} (px4: hil_state or ekf; ardupilot: sim_state or ekf)"
            )
        self.source = source
        self.link = parse_link(tc.mavlink or default_link(tc.firmware, tc.instance))
        if self.link.host not in ("127.0.0.1", "localhost"):
            raise ValueError(
                f"sim_vehicle.firmware.truth.mavlink: {self.link.host}: the truth link is "
                "local to the SITL host (127.0.0.1)"
            )
        self.radius = EARTH_RADIUS_PX4 if tc.firmware == "px4" else EARTH_RADIUS_ARDUPILOT
        self.params = LoadParams(
            cable_length=pc.cable_length,
            load_mass=pc.load_mass,
            gravity=pc.gravity,
            load_drag=pc.load_drag if sv.disturbances else 0.0,
            floor_z=tc.floor_z,
            max_substep_s=tc.max_substep_s,
            max_gap_s=tc.max_gap_s,
            restart_s=tc.restart_s,
        )
        self.load = DrivenLoad(self.params)
        self.smoother = FixSmoother(tc.fix_smoothing_s)
        self.decoder = TruthDecoder(source)
        self.emitter = MocapEmitter(sv.mocap, seed=sv.seed)
        self.origin: GeoOrigin | None = None
        self.mav = mav2.MAVLink(None, srcSystem=tc.source_system, srcComponent=tc.source_component)
        self.mav.robust_parsing = True
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._running = False
        self.streams: dict[str, StreamStats] = {k: StreamStats() for k in self.decoder.wanted()}
        self._next_ask = 0.0
        self.acks: dict[int, int] = {}  # MAV_RESULT of SET_MESSAGE_INTERVAL -> count
        self.samples = 0
        self.max_swing_deg = 0.0
        self.max_wall_gap_s = 0.0
        self.t_first: float | None = None
        self.ratio = pc.load_mass / pc.quad_mass
        self.warnings: list[str] = []
        if self.ratio > tc.max_load_ratio:
            self.warnings.append(
                f"load {pc.load_mass:g} kg is {100 * self.ratio:.1f} % of plant.quad_mass "
                f"{pc.quad_mass:g} kg (> {100 * tc.max_load_ratio:g} %): the firmware's vehicle "
                "does not feel it, so this is not the coupled flight"
            )

    # ------------------------------------------------------------------ I/O
    def open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if self.link.mode == "udpin":
                s.bind((self.link.host, self.link.port))
            else:
                self._peer = (self.link.host, self.link.port)
        except OSError:
            s.close()
            raise
        s.setblocking(False)
        self._sock = s
        self.emitter.open()

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self.emitter.close()

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            raise RuntimeError("not open")
        return self._sock.getsockname()

    def stop(self) -> None:
        self._running = False

    def _send(self, msg: Any) -> None:
        if self._sock is None or self._peer is None:
            return
        try:
            self._sock.sendto(msg.pack(self.mav), self._peer)
        except OSError:
            pass  # the firmware is gone (ICMP refused): asked again later

    def _ask_streams(self, now: float) -> None:
        """SET_MESSAGE_INTERVAL for each wanted stream not yet arriving (re-asked each
        ``request_every_s``); the clock at its own rate, the truth at ``rate_hz``."""
        if self._peer is None or now < self._next_ask:
            return
        self._next_ask = now + self.tc.request_every_s
        for name, msg_id in self.decoder.wanted().items():
            st = self.streams[name]
            if st.received >= 2 and st.last_wall is not None and now - st.last_wall < 0.5:
                continue
            rate = self.tc.clock_rate_hz if name == "SYSTEM_TIME" else self.tc.rate_hz
            st.asked += 1
            self._send(
                self.mav.command_long_encode(
                    self.tc.target_system,
                    self.tc.target_component,
                    MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    float(msg_id),
                    1e6 / rate,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                )
            )

    def serve(self, duration_s: float | None = None) -> None:
        """Receive, step and publish until :meth:`stop` (or ``duration_s`` wall seconds)."""
        if self._sock is None:
            self.open()
        sock = self._sock
        assert sock is not None
        self._running = True
        end = None if duration_s is None else self.wall() + duration_s
        last_rx: float | None = None
        while self._running:
            now = self.wall()
            if end is not None and now >= end:
                break
            self._ask_streams(now)
            r, _, _ = select.select([sock], [], [], 0.1)
            if not r:
                continue
            while True:
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # ICMP refused from an earlier send
                now = self.wall()
                if last_rx is not None:
                    self.max_wall_gap_s = max(self.max_wall_gap_s, now - last_rx)
                last_rx = now
                if self.link.mode == "udpin":
                    self._peer = addr
                for m in self.mav.parse_buffer(data) or []:
                    self.handle(m, now)
        self._running = False

    # ------------------------------------------------------------ messages
    def handle(self, m: Any, now: float) -> None:
        """One message of the firmware (only its autopilot's, by system and component)."""
        if m.get_type() == "BAD_DATA":
            return
        tc = self.tc
        if m.get_srcSystem() != tc.target_system or m.get_srcComponent() != tc.target_component:
            return
        kind = m.get_type()
        st = self.streams.get(kind)
        if st is not None:
            st.received += 1
            if st.first_wall is None:
                st.first_wall = now
            st.last_wall = now
        if kind == "COMMAND_ACK" and m.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            self.acks[m.result] = self.acks.get(m.result, 0) + 1
            return
        truth = self.decoder.decode(m)
        if truth is not None:
            self.take(truth)

    def take(self, tr: Truth) -> Advance | None:
        """Step the load to this sample and publish the mocap frame."""
        if tr.p is not None:
            p = tr.p
        else:
            assert tr.lat is not None and tr.lon is not None and tr.alt is not None
            if self.origin is None:
                self.origin = GeoOrigin(tr.lat, tr.lon, tr.alt, self.radius)
                self.out(
                    f"[truth] origin lat {tr.lat:.7f} lon {tr.lon:.7f} alt {tr.alt:.3f} m "
                    "(NED about the first fix; the floor is sim_vehicle.firmware.truth.floor_z "
                    "below it: start this mode before take-off)"
                )
            p = self.smoother.update(
                tr.t, ned_from_geodetic(tr.lat, tr.lon, tr.alt, self.origin), tr.v
            )
        try:
            res = self.load.advance(PivotSample(tr.t, p, tr.v))
        except ValueError:
            return None  # a non-finite sample: nothing of it is used
        if res in (Advance.REPEAT, Advance.OUT_OF_ORDER):
            return res
        if res is Advance.RESTART:
            self.out(f"[truth] firmware time went back to {tr.t:.3f} s: restarted, load re-hung")
            self.emitter.restart()
            self.smoother.reset()
        elif res is Advance.JUMP:
            self.out(f"[truth] no sample for > {self.params.max_gap_s:g} s: load re-hung at rest")
        self.samples += 1
        if self.t_first is None:
            self.t_first = tr.t
        if self.load.taut:  # on the floor or slack the cable's angle is no swing
            self.max_swing_deg = max(self.max_swing_deg, self.load.swing_deg())
        em = self.emitter
        # Half a period early still counts: the samples' own jitter must not thin the frames
        # (at most mocap.rate_hz, each on a sample, never interpolated).
        if em.due(tr.t + 0.5 * em.period):
            em.capture(tr.t, p, _unit_quat(tr.q), tr.v, self.load.p_L, self.load.v_L)
        em.flush(tr.t)
        return res

    # ------------------------------------------------------------ summary
    def truth_rate_hz(self) -> float:
        """Samples per second of firmware time."""
        if self.t_first is None or self.samples < 2:
            return 0.0
        span = self.load.t - self.t_first
        return (self.samples - 1) / span if span > 0 else 0.0

    def summary(self) -> str:
        c = self.load.counts
        return (
            f"truth: {self.samples} samples of {self.decoder.truth_type} "
            f"({self.truth_rate_hz():.1f} Hz firmware time), repeats {c['repeat']}, "
            f"out of order {c['out_of_order']}, jumps {c['jump']}, restarts {c['restart']}, "
            f"unstamped {self.decoder.unstamped}; largest gap {self.load.largest_gap_s:.3f} s "
            f"firmware, {self.max_wall_gap_s:.3f} s wall; max swing {self.max_swing_deg:.1f} deg; "
            f"mocap {self.emitter.stats()['frames_sent']} frames"
        )
