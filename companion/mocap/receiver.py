"""asyncio UDP mocap receiver (spec ``mocap.md``: all formats, "Operational notes"): enlarged
SO_RCVBUF, source allowlist, newest-frame-wins with loss / reorder / duplicate accounting, body
mapping to vehicle and load, and the NatNet unicast client (NAT_CONNECT, NAT_SERVERINFO,
NAT_KEEPALIVE) or multicast join.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import math
import socket
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import partial
from types import MappingProxyType

from ..config.runtime import MocapConfig
from .base import BodyPose, MocapFrame, MocapParseError, Parser
from .frames import FrameTransform
from .natnet import (
    NAT_DISCONNECT,
    NatNetParser,
    encode_command,
    encode_connect,
    encode_keepalive,
    encode_request_modeldef,
    parse_version,
)
from .qslm import parse_qslm
from .vicon import parse_vicon

log = logging.getLogger(__name__)

ParserFactory = Callable[[MocapConfig, FrameTransform], Parser]

# A run of this many consecutive older frames means the sender restarted its counter: follow it
# (a single late datagram must never be acted on, a restarted sender must not be locked out).
RESYNC_RUN = 3
# A forward jump larger than this is a restart/resync too, not that many lost frames.
MAX_GAP = 1 << 16
# mocap.sender_clock: shared: a capture stamp this far behind the receive time (or ahead of it) is
# not on this clock: counted (stats.exposure_clock_mismatch), no exposure time.
MAX_EXPOSURE_AGE_S = 1.0
_U32 = 0xFFFFFFFF


def _natnet_factory(cfg: MocapConfig, tf: FrameTransform) -> Parser:
    fixed = cfg.natnet_version is not None
    ver = parse_version(cfg.natnet_version) if cfg.natnet_version else None
    return NatNetParser(version=ver, transform=tf, fixed_version=fixed)


FORMATS: Mapping[str, ParserFactory] = MappingProxyType(
    {
        "qslm": lambda cfg, tf: partial(parse_qslm, transform=tf),
        "natnet": _natnet_factory,
        "vicon": lambda cfg, tf: partial(parse_vicon, transform=tf),
    }
)


def parse_hostport(text: str) -> tuple[str, int]:
    """'HOST:PORT' (HOST may be empty = all interfaces) -> (host, port); ValueError if malformed."""
    host, sep, port_s = text.rpartition(":")
    if not sep:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"bad port in {text!r}") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"port out of range in {text!r}")
    return host.strip("[]") or "0.0.0.0", port


@dataclass(slots=True)
class TrackedFrame:
    """The newest accepted frame with the two bodies the controller needs (None = not in frame)."""

    seq: int
    t_sender: float | None
    t_recv: float
    vehicle: BodyPose | None
    load: BodyPose | None
    bodies: list[BodyPose] = field(default_factory=list)
    # When the exposure was, on the receive clock (None: the stream does not say): NatNet's
    # mid-exposure-to-transmit stamps before ``t_recv`` (the LAN's transit not counted), or the
    # QSLM capture stamp itself when ``mocap.sender_clock: shared``.
    t_exposure: float | None = None


@dataclass(slots=True)
class ReceiverStats:
    """Counters since start. ``gaps`` counts sequence numbers skipped when a newer frame arrived
    (a late frame filling a gap is counted in ``reordered``, not subtracted from ``gaps``)."""

    received: int = 0
    accepted: int = 0
    malformed: dict[str, int] = field(default_factory=dict)
    rejected_source: int = 0
    gaps: int = 0
    reordered: int = 0
    duplicates: int = 0
    resyncs: int = 0
    control: int = 0  # valid non-frame messages (NatNet server info, model definitions)
    callback_errors: int = 0
    exposure_clock_mismatch: int = 0  # sender_clock: shared, but a stamp off this clock
    last_rx_time: float | None = None

    @property
    def malformed_total(self) -> int:
        return sum(self.malformed.values())


def _matcher(sel: int | str) -> Callable[[BodyPose], bool]:
    if isinstance(sel, int):
        return lambda b: b.body_id == sel
    return lambda b: b.name == sel


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, owner: MocapReceiver) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self.owner.feed(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from a NatNet server that is not up yet: keep going.
        log.debug("mocap socket error: %s", exc)


class MocapReceiver:
    """Receives one mocap stream; ``latest`` is always the newest accepted frame."""

    def __init__(
        self,
        cfg: MocapConfig,
        clock: Callable[[], float] = time.monotonic,
        *,
        on_frame: Callable[[TrackedFrame], None] | None = None,
        formats: Mapping[str, ParserFactory] | None = None,
        sender_clock: Callable[[float], float] | None = None,
    ) -> None:
        self.cfg = cfg
        self.clock = clock
        self.on_frame = on_frame
        # Lock-step (runtime.lockstep): a frame's sender time advances the receiver's clock and is
        # its receive time (``sender_clock(t_sender)`` returns the clock after the advance).
        self.sender_clock = sender_clock
        self.last_source: tuple[str, int] | None = None
        factories = FORMATS if formats is None else formats
        if cfg.format not in factories:
            raise ValueError(f"unknown mocap format {cfg.format!r}")
        self.transform = FrameTransform(cfg.axes, cfg.yaw_offset_deg)
        self.parser: Parser = factories[cfg.format](cfg, self.transform)
        self.stats = ReceiverStats()
        self.latest: TrackedFrame | None = None
        self.rcvbuf_granted: int | None = None
        self.local_address: tuple[str, int] | None = None
        self._allow = [ipaddress.ip_network(a, strict=False) for a in cfg.allow_from]
        self._is_vehicle = _matcher(cfg.bodies.vehicle)
        self._is_load = _matcher(cfg.bodies.load)
        self._last_seq: int | None = None
        self._behind_seq: int | None = None
        self._behind_run = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._server: tuple[str, int] | None = None
        self._keepalive: asyncio.Task | None = None
        self._modeldef_requested = False

    # --- socket side -------------------------------------------------------------------------
    @property
    def natnet_unicast(self) -> bool:
        return self.cfg.format == "natnet" and self.cfg.natnet_server is not None

    @property
    def natnet_multicast(self) -> bool:
        return self.cfg.format == "natnet" and self.cfg.natnet_server is None

    async def start(self) -> None:
        """Bind the socket (OSError if the address is in use) and start the NatNet client."""
        loop = asyncio.get_running_loop()
        host, port = parse_hostport(self.cfg.listen)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.natnet_multicast:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.cfg.rcvbuf_bytes)
            if self.natnet_multicast:
                # Bind the group port on all interfaces, join on the listen host's interface.
                sock.bind(("", port))
                iface = socket.inet_aton("0.0.0.0" if host in ("", "0.0.0.0") else host)
                mreq = socket.inet_aton(self.cfg.natnet_multicast) + iface
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            else:
                sock.bind((host, port))
            sock.setblocking(False)
            self.rcvbuf_granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            if self.rcvbuf_granted < self.cfg.rcvbuf_bytes:
                log.warning(
                    "SO_RCVBUF: asked %d, granted %d (raise net.core.rmem_max)",
                    self.cfg.rcvbuf_bytes,
                    self.rcvbuf_granted,
                )
            self.local_address = sock.getsockname()[:2]
            if self.natnet_unicast:
                assert self.cfg.natnet_server is not None
                infos = await loop.getaddrinfo(
                    self.cfg.natnet_server, self.cfg.natnet_command_port, family=socket.AF_INET
                )
                self._server = infos[0][4][:2]
                if self._allow:  # the server's replies and frames must not be dropped
                    self._allow.append(ipaddress.ip_network(self._server[0]))
            transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), sock=sock)
        except BaseException:
            sock.close()
            raise
        self._transport = transport  # type: ignore[assignment]
        if self.natnet_multicast and self.cfg.natnet_version is None:
            log.warning("NatNet multicast without natnet_version: frames cannot be parsed")
        if self._server is not None:
            self._send(encode_connect())
            self._keepalive = loop.create_task(self._keepalive_loop())

    def _send(self, data: bytes) -> None:
        if self._transport is not None and self._server is not None:
            self._transport.sendto(data, self._server)

    async def _keepalive_loop(self) -> None:
        parser = self.parser
        while True:
            await asyncio.sleep(self.cfg.natnet_keepalive_s)
            # Until the server has answered, repeat NAT_CONNECT (Motive may start after us).
            if isinstance(parser, NatNetParser) and parser.server is None:
                self._send(encode_connect())
            self._send(encode_keepalive())

    def close(self) -> None:
        if self._keepalive is not None:
            self._keepalive.cancel()
            self._keepalive = None
        if self._transport is not None:
            with contextlib.suppress(Exception):
                self._send(encode_command(NAT_DISCONNECT))
            self._transport.close()
            self._transport = None

    async def __aenter__(self) -> MocapReceiver:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    # --- datagram side -----------------------------------------------------------------------
    def age(self, now: float | None = None) -> float:
        """Seconds since the newest accepted frame was received (inf if none yet)."""
        if self.latest is None:
            return float("inf")
        return (self.clock() if now is None else now) - self.latest.t_recv

    def _allowed(self, host: str) -> bool:
        if not self._allow:
            return True
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            return False
        return any(ip in net for net in self._allow)

    def feed(self, data: bytes, addr: tuple) -> TrackedFrame | None:
        """Process one datagram from ``addr``; returns the frame if it became ``latest``."""
        t = self.clock()
        st = self.stats
        st.received += 1
        st.last_rx_time = t
        if not self._allowed(addr[0]):
            st.rejected_source += 1
            return None
        try:
            frame = self.parser(data)
        except MocapParseError as e:
            st.malformed[e.reason] = st.malformed.get(e.reason, 0) + 1
            return None
        if frame is None:
            st.control += 1
            self._after_control()
            return None
        if not self._sequence_ok(frame.seq & _U32):
            return None
        self.last_source = (addr[0], addr[1])
        if self.sender_clock is not None and frame.t_sender is not None:
            t = self.sender_clock(frame.t_sender)
        return self._accept(frame, t)

    def reply(self, data: bytes) -> None:
        """Send ``data`` to the source of the newest accepted frame (lock-step acknowledgement)."""
        if self._transport is not None and self.last_source is not None:
            self._transport.sendto(data, self.last_source)

    def _after_control(self) -> None:
        p = self.parser
        if isinstance(p, NatNetParser) and p.server is not None and not self._modeldef_requested:
            self._modeldef_requested = True
            self._send(encode_request_modeldef())  # for rigid-body names

    def _sequence_ok(self, seq: int) -> bool:
        st = self.stats
        last = self._last_seq
        if last is None:
            self._last_seq = seq
            return True
        d = (seq - last) & _U32
        if d == 0:
            st.duplicates += 1
            return False
        if d < 1 << 31:
            if d - 1 > MAX_GAP:
                st.resyncs += 1
            else:
                st.gaps += d - 1
            self._last_seq = seq
            self._behind_run = 0
            return True
        # Older than the newest: never act on it, unless the sender has clearly restarted.
        if self._behind_seq is not None and seq == (self._behind_seq + 1) & _U32:
            self._behind_run += 1
        else:
            self._behind_run = 1
        self._behind_seq = seq
        if self._behind_run >= RESYNC_RUN:
            st.resyncs += 1
            self._last_seq = seq
            self._behind_run = 0
            return True
        st.reordered += 1
        return False

    def _exposure(self, frame: MocapFrame, t: float) -> float | None:
        """The frame's exposure time on the receive clock, if the stream gives it."""
        if frame.sender_latency_s is not None:
            return t - frame.sender_latency_s
        ts = frame.t_sender
        if self.cfg.sender_clock == "shared" and ts is not None and math.isfinite(ts):
            if 0.0 <= t - ts <= MAX_EXPOSURE_AGE_S:
                return ts
            self.stats.exposure_clock_mismatch += 1
        return None

    def _accept(self, frame: MocapFrame, t: float) -> TrackedFrame:
        vehicle = next((b for b in frame.bodies if self._is_vehicle(b)), None)
        load = next((b for b in frame.bodies if self._is_load(b)), None)
        tf = TrackedFrame(
            frame.seq, frame.t_sender, t, vehicle, load, frame.bodies, self._exposure(frame, t)
        )
        self.latest = tf
        self.stats.accepted += 1
        if self.on_frame is not None:
            try:
                self.on_frame(tf)
            except Exception:  # a consumer bug must not kill the receive path
                self.stats.callback_errors += 1
                log.exception("mocap on_frame callback failed")
        return tf
