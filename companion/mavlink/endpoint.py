"""A pymavlink connection driven by asyncio: non-blocking reads, dispatch, counters, signing.

Both ends of the project's MAVLink traffic use it: :class:`companion.mavlink.link.MavLink` (the
companion) and the simulated vehicle. The connection comes from ``mavutil.mavlink_connection``
(every URL pymavlink knows works: ``udpin:``, ``udpout:``, ``tcp:``, serial ...), but its
protocol object is replaced by a MAVLink 2 one of the chosen dialect: mavutil only switches to
MAVLink 2 through a process-wide environment variable, and ODOMETRY (331) and signing need it.
"""

from __future__ import annotations

import asyncio
import hashlib
import importlib
import logging
import struct
import time
from collections import Counter
from collections.abc import Callable
from functools import partial
from pathlib import Path
from types import ModuleType
from typing import Any

from pymavlink import mavutil

log = logging.getLogger(__name__)

MessageHandler = Callable[[Any, float], None]


class SigningKeyError(ValueError):
    """The signing key file is missing, unreadable or holds no usable key."""


def load_signing_key(path: str | Path) -> bytes:
    """32-byte MAVLink 2 signing key from a file.

    A file of exactly 32 bytes is the raw key; otherwise its first line is a passphrase and the key
    is ``sha256(passphrase)`` (the convention of MAVProxy and QGroundControl).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key file {p}: cannot read: {exc.strerror or exc}") from exc
    if len(raw) == 32:
        return raw
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SigningKeyError(
            f"signing key file {p}: {len(raw)} bytes of binary data; expected 32 raw bytes "
            "or a passphrase line"
        ) from exc
    lines = text.splitlines()
    phrase = lines[0].strip() if lines else ""
    if not phrase:
        raise SigningKeyError(f"signing key file {p}: empty; expected 32 raw bytes or a passphrase")
    return hashlib.sha256(phrase.encode("utf-8")).digest()


def check_signature(mav: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """MAVLink 2 signature check of one signed frame, the signature verified first.

    Same rules as pymavlink's ``MAVLink.check_signature`` (HMAC-SHA256 of key + frame, first 6
    bytes; per-(link, system, component) stream timestamps strictly increasing; a new stream at
    most one minute behind our clock), but a stream's timestamp is recorded only once the
    signature is good, so a forged or corrupted frame cannot move it.
    """
    s = mav.signing
    h = hashlib.sha256()
    h.update(s.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    tlow, thigh = struct.unpack("<IH", msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], src_system, src_component)
    last = s.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:
            return False  # replay, or older than what this stream already sent
    elif timestamp + 6_000_000 < s.timestamp:
        return False  # a new stream more than a minute (10 us units) in the past
    s.stream_timestamps[stream] = timestamp
    s.timestamp = max(s.timestamp, timestamp)
    return True


def dialect_module(dialect: str) -> ModuleType:
    """The MAVLink 2 module of a pymavlink dialect (``common``, ``ardupilotmega``)."""
    return importlib.import_module(f"pymavlink.dialects.v20.{dialect}")


class MavEndpoint:
    """One MAVLink connection read by the event loop; every decoded message goes to ``on_message``.

    ``on_message(msg, t_recv)`` is called from the loop's reader callback with the monotonic receive
    time, so handlers must be quick and must not block.
    """

    def __init__(
        self,
        url: str,
        source_system: int,
        source_component: int,
        dialect: str,
        on_message: MessageHandler,
        signing_key: bytes | None = None,
        allow_unsigned: Callable[[int], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
        peer_filter: Callable[[Any], bool] | None = None,
    ) -> None:
        self.url = url
        self.source_system = source_system
        self.source_component = source_component
        self.dialect = dialect
        self.mod = dialect_module(dialect)
        self._on_message = on_message
        self._signing_key = signing_key
        self._allow_unsigned = allow_unsigned
        self._clock = clock
        self.conn: Any = None
        self.mav: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fd: int | None = None
        self._poll_task: asyncio.Task[None] | None = None
        self.sent: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self.bad_packets = 0
        self.crc_errors = 0
        self.signing_rejections = 0
        self.send_errors = 0
        self.truncated = 0  # datagrams that ended inside a frame (the partial frame is dropped)
        self.unknown_ids = 0  # frames of message ids the dialect does not know (no CRC check)
        # One datagram carries whole frames: a partial frame left at its end is dropped, so a
        # truncated datagram cannot swallow the valid frames of the next ones. Streams (serial,
        # TCP) keep the parser's buffer across reads.
        self.datagram = url.startswith("udp")
        # udpin: pymavlink sends to every address that ever sent us a datagram, so any local
        # process could collect our set points. With a peer filter, once a datagram carried a
        # message passing it (the autopilot's HEARTBEAT) only that address is sent to; a new
        # one (the autopilot restarted on another port) replaces it.
        self._peer_filter = peer_filter
        self.peer: tuple[str, int] | None = None
        self.peer_changes = 0
        self._src: tuple[str, int] | None = None

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        """Open the connection and start reading (needs a running event loop)."""
        if self.conn is not None:
            return
        self._loop = asyncio.get_running_loop()
        self.conn = mavutil.mavlink_connection(
            self.url,
            source_system=self.source_system,
            source_component=self.source_component,
            dialect=self.dialect,
        )
        mav = self.mod.MAVLink(
            self.conn, srcSystem=self.source_system, srcComponent=self.source_component
        )
        mav.robust_parsing = True  # bad bytes become BAD_DATA messages (counted), not exceptions
        self.conn.mav = mav
        # We parse ourselves; stop mavutil from flipping its global protocol version.
        self.conn.first_byte = False
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.mav = mav
        if self._signing_key is not None:
            s = mav.signing
            s.secret_key = self._signing_key
            s.sign_outgoing = True
            s.link_id = 1
            # 10 us units since 2015-01-01, as the signing spec requires.
            s.timestamp = int((max(time.time(), 1420070400) - 1420070400) * 100_000)
            if self._allow_unsigned is not None:
                allow = self._allow_unsigned
                s.allow_unsigned_callback = lambda _mav, msg_id: allow(msg_id)
            # pymavlink's own check records a stream's timestamp before it verifies the signature:
            # one forged frame with a far-future timestamp then locks the real sender out.
            mav.check_signature = partial(check_signature, mav)
        fd = getattr(self.conn, "fd", None)
        try:
            if fd is None:
                raise ValueError("no fd")
            self._loop.add_reader(fd, self._on_readable)
            self._fd = fd
        except (ValueError, NotImplementedError, OSError):
            # No selectable fd (or a loop without add_reader): poll without blocking.
            self._poll_task = self._loop.create_task(self._poll())

    def close(self) -> None:
        if self.conn is None:
            return
        if self._fd is not None and self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.remove_reader(self._fd)
            except (ValueError, OSError):
                pass
        self._fd = None
        if self._poll_task is not None:
            self._poll_task.cancel()
            self._poll_task = None
        try:
            self.conn.close()
        except OSError:
            pass
        self.conn = None

    @property
    def is_open(self) -> bool:
        return self.conn is not None

    # -- receive ---------------------------------------------------------------------------------
    async def _poll(self) -> None:
        while self.conn is not None:
            self._on_readable()
            await asyncio.sleep(0.001)

    def _on_readable(self) -> None:
        conn = self.conn
        if conn is None:
            return
        pinned = self._peer_filter is not None and getattr(conn, "udp_server", False)
        # Drain what is queued (bounded, so a flood cannot starve the loop).
        for _ in range(256):
            try:
                if pinned:
                    # Read the socket ourselves: conn.recv() would add the sender to the
                    # connection's send list, whoever it is.
                    data, self._src = conn.port.recvfrom(65535)
                else:
                    data = conn.recv()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.debug("mavlink recv error: %s", exc)
                return
            if not data:
                return
            if pinned and self.peer is None:
                # Until the autopilot is identified, answer whoever talks (pymavlink's way);
                # the state machine sends no set point before an autopilot HEARTBEAT anyway.
                conn.clients.add(self._src)
                conn.clients_last_alive[self._src] = time.time()
            self.feed(data)

    def feed(self, data: bytes) -> None:
        """Parse raw bytes and dispatch the messages (also usable for tests and replays)."""
        t = self._clock()
        mav = self.mav
        try:
            msgs = mav.parse_buffer(data)
        except Exception as exc:  # noqa: BLE001 - pymavlink raises bare MAVError/struct errors
            self.bad_packets += 1
            log.debug("mavlink parse error: %s", exc)
            if self.datagram:
                self._reset_parser()
            return
        if self.datagram and mav.buf_len() > 0:
            self.bad_packets += 1
            self.truncated += 1
            self._reset_parser()
        if not msgs:
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA":
                self.bad_packets += 1
                reason = str(getattr(m, "reason", ""))
                if "signature" in reason:
                    self.signing_rejections += 1
                elif "CRC" in reason:
                    self.crc_errors += 1
                continue
            if mtype.startswith("UNKNOWN_"):
                # One counter, not one per id: random bytes would grow the Counter without bound.
                self.unknown_ids += 1
                continue
            self.received[mtype] += 1
            if self._src is not None and self._peer_filter is not None and self._peer_filter(m):
                self._pin(self._src)
            try:
                self._on_message(m, t)
            except Exception:  # a handler bug must not kill the reader
                log.exception("mavlink handler failed on %s", mtype)

    def _pin(self, addr: tuple[str, int]) -> None:
        if addr != self.peer:
            if self.peer is not None:
                log.warning("autopilot address changed %s -> %s", self.peer, addr)
            self.peer = addr
            self.peer_changes += 1
        conn = self.conn
        conn.clients = {addr}
        conn.clients_last_alive = {addr: time.time()}

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = self.mod.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    # -- send ------------------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        """Pack (and sign) and write one message; counted by type."""
        if self.conn is None:
            raise RuntimeError("MAVLink connection is not open")
        try:
            self.mav.send(msg)
        except OSError:
            self.send_errors += 1
            return
        self.sent[msg._type] += 1

    def stats(self) -> dict[str, Any]:
        s = self.mav.signing if self.mav is not None else None
        return {
            "sent": dict(self.sent),
            "received": dict(self.received),
            "sent_total": sum(self.sent.values()),
            "received_total": sum(self.received.values()),
            "bad_packets": self.bad_packets,
            "crc_errors": self.crc_errors,
            "signing_rejections": self.signing_rejections,
            "truncated": self.truncated,
            "unknown_ids": self.unknown_ids,
            "send_errors": self.send_errors,
            "peer": list(self.peer) if self.peer is not None else None,
            "peer_changes": self.peer_changes,
            "signed": bool(s is not None and s.secret_key is not None),
        }
