"""OptiTrack NatNet 3.0-4.x rigid-body parsing (spec ``mocap.md``, section "OptiTrack NatNet
3.0-4.x (rigid bodies)"): NAT_FRAMEOFDATA, NAT_SERVERINFO, NAT_MODELDEF (rigid-body names) and
the command packets a unicast client sends.

Every count is bounded by the bytes that remain before anything is allocated or looped over, so a
hostile or corrupt datagram costs at most one pass over its own bytes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from ..types import Quat
from .base import BodyPose, MocapFrame, MocapParseError, finite3, unit_quat
from .frames import FrameTransform

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"

HEADER = struct.Struct("<HH")
RIGID_BODY = struct.Struct("<i3f4ffh")  # id, x y z, qx qy qz qw, mean error, params
SUFFIX = struct.Struct("<IIdQQQ")  # timecode, subframe, timestamp s, mid-exposure, rx, tx ticks
PRECISION_TS = struct.Struct("<II")
TRAILER = struct.Struct("<hi")  # frame params, end-of-data tag
LABELED_MARKER_SIZE = 26  # <i3ffhf: id, x y z, size, params, residual (3.0+)
_I32 = struct.Struct("<i")
_3F = struct.Struct("<3f")

Version = tuple[int, int]
_IDENTITY = FrameTransform()
_IDENTITY_Q: Quat = (1.0, 0.0, 0.0, 0.0)


def parse_version(text: str) -> Version:
    """'4.1' or '4.1.0.0' -> (4, 1); only NatNet 3.0-4.x is supported."""
    try:
        parts = [int(x) for x in text.strip().split(".")]
    except ValueError:
        raise ValueError(f"bad NatNet version {text!r}") from None
    if not parts or len(parts) > 4:
        raise ValueError(f"bad NatNet version {text!r}")
    ver = (parts[0], parts[1] if len(parts) > 1 else 0)
    if not (3, 0) <= ver < (5, 0):
        raise ValueError(f"NatNet {text} not supported (3.0-4.x)")
    return ver


class _Reader:
    """Bounds-checked cursor over a buffer; every overrun is a MocapParseError("truncated")."""

    __slots__ = ("buf", "off", "end")

    def __init__(self, buf: bytes | memoryview, off: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.off = off
        self.end = len(buf) if end is None else end

    @property
    def remaining(self) -> int:
        return self.end - self.off

    def take(self, st: struct.Struct) -> tuple:
        if st.size > self.end - self.off:
            raise MocapParseError("truncated", f"need {st.size} at {self.off}")
        v = st.unpack_from(self.buf, self.off)
        self.off += st.size
        return v

    def i32(self) -> int:
        return self.take(_I32)[0]

    def skip(self, n: int) -> None:
        if n < 0 or n > self.end - self.off:
            raise MocapParseError("truncated", f"skip {n} at {self.off}")
        self.off += n

    def count(self, min_item: int) -> int:
        """A section count; it must fit in the remaining bytes at ``min_item`` bytes per item."""
        n = self.i32()
        if n < 0 or n * min_item > self.end - self.off:
            raise MocapParseError("count", f"{n} items at {self.off}")
        return n

    def cstring(self) -> str:
        i = bytes(self.buf[self.off : self.end]).find(b"\0") if self.off < self.end else -1
        if i < 0:
            raise MocapParseError("truncated", "unterminated string")
        s = bytes(self.buf[self.off : self.off + i]).decode("utf-8", "replace")
        self.off += i + 1
        return s


def split_packet(data: bytes) -> tuple[int, memoryview]:
    """NatNet packet header ``<HH`` (message id, payload length) -> (id, payload)."""
    if len(data) < HEADER.size:
        raise MocapParseError("length", "shorter than header")
    msg_id, n = HEADER.unpack_from(data, 0)
    if n != len(data) - HEADER.size:
        raise MocapParseError("length", f"payload length {n} != {len(data) - HEADER.size}")
    return msg_id, memoryview(data)[HEADER.size :]


def encode_command(msg_id: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(msg_id, len(payload)) + payload


def encode_connect() -> bytes:
    # Motive answers any NAT_CONNECT with NAT_SERVERINFO; the payload is a conventional string.
    return encode_command(NAT_CONNECT, b"Ping\0")


def encode_keepalive() -> bytes:
    return encode_command(NAT_KEEPALIVE)


def encode_request_modeldef() -> bytes:
    return encode_command(NAT_REQUEST_MODELDEF)


@dataclass(slots=True)
class ServerInfo:
    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    # The server's high-resolution clock (ticks per second; NatNet 3.0+ appends it), which the
    # frames' mid-exposure and transmit stamps count in. None: not sent.
    clock_hz: int | None = None

    @property
    def version(self) -> Version:
        return (self.natnet_version[0], self.natnet_version[1])


def parse_server_info(payload: bytes | memoryview) -> ServerInfo:
    """NAT_SERVERINFO payload: 256-byte NUL-padded app name, app version, NatNet version (4 B each);
    3.0+ servers append the high-resolution clock's frequency (``<Q``, kept: it converts the
    frames' exposure stamps) and the data port, multicast flag and group (ignored)."""
    if len(payload) < 264:
        raise MocapParseError("truncated", "server info")
    raw = bytes(payload[:256])
    name = raw.split(b"\0", 1)[0].decode("utf-8", "replace")
    app = tuple(payload[256:260])
    nat = tuple(payload[260:264])
    hz: int | None = None
    if nat[0] >= 3 and len(payload) >= 272:
        hz = struct.unpack_from("<Q", payload, 264)[0] or None
    return ServerInfo(name, app, nat, hz)  # type: ignore[arg-type]


def _skip_rb_desc(r: _Reader, ver: Version, names: dict[int, str]) -> None:
    name = r.cstring()
    rb_id, _parent = r.take(struct.Struct("<ii"))
    r.skip(_3F.size)
    n = r.count(16)  # offset 3f + active label i per marker
    r.skip(n * 16)
    if ver[0] >= 4:
        for _ in range(n):
            r.cstring()
    names[rb_id] = name


def parse_model_def(payload: bytes | memoryview, ver: Version) -> dict[int, str]:
    """NAT_MODELDEF payload -> {rigid-body id: name}. From 4.1 each description carries its byte
    size so unknown types are skipped; before 4.1 parsing stops at the first type that is neither a
    marker set, rigid body nor skeleton (the names found so far are returned)."""
    r = _Reader(payload)
    names: dict[int, str] = {}
    n = r.count(4)
    sized = ver >= (4, 1)
    for _ in range(n):
        dtype = r.i32()
        if sized:
            size = r.i32()
            if size < 0 or size > r.remaining:
                raise MocapParseError("truncated", "description size")
            sub = _Reader(r.buf, r.off, r.off + size)
            r.skip(size)
            if dtype == 1:
                name = sub.cstring()
                names[sub.i32()] = name
            continue
        if dtype == 0:  # marker set: name, n, n names
            r.cstring()
            for _ in range(r.count(1)):
                r.cstring()
        elif dtype == 1:
            _skip_rb_desc(r, ver, names)
        elif dtype == 2:  # skeleton: name, id, n rigid-body descriptions
            r.cstring()
            r.i32()
            for _ in range(r.count(1)):
                _skip_rb_desc(r, ver, names)
        else:
            break
    return names


def _skip_channels(r: _Reader) -> None:
    """Force plates and devices share a layout: id, channel count, per channel n frames of f32."""
    for _ in range(r.count(8)):
        r.i32()
        for _ in range(r.count(4)):
            r.skip(4 * r.count(4))


def parse_frame_of_data(
    payload: bytes | memoryview,
    ver: Version,
    transform: FrameTransform = _IDENTITY,
    names: dict[int, str] | None = None,
    clock_hz: int | None = None,
) -> MocapFrame:
    """NAT_FRAMEOFDATA payload (after the ``<HH`` header) -> rigid bodies in NED/FRD. With the
    server's clock frequency ``clock_hz`` (NAT_SERVERINFO), ``sender_latency_s`` is the server's
    own latency, mid-exposure to transmit (the suffix's ticks)."""
    if not (3, 0) <= ver < (5, 0):
        raise MocapParseError("version", f"NatNet {ver} unsupported")
    sized = ver >= (4, 1)
    r = _Reader(payload)
    frame_no = r.i32()

    def section(min_item: int) -> tuple[int, int | None]:
        n = r.count(min_item)
        if not sized:
            return n, None
        size = r.i32()
        if size < 0 or size > r.remaining:
            raise MocapParseError("truncated", f"section size {size}")
        if n * min_item > size:
            raise MocapParseError("count", f"{n} items in {size} bytes")
        return n, size

    # Marker sets: name, n, n x 3f.
    n, size = section(5)
    if size is not None:
        r.skip(size)
    else:
        for _ in range(n):
            r.cstring()
            r.skip(_3F.size * r.count(_3F.size))
    # Legacy unlabeled markers.
    n, size = section(_3F.size)
    r.skip(size if size is not None else n * _3F.size)
    # Rigid bodies.
    n, size = section(RIGID_BODY.size)
    if size is not None and size != n * RIGID_BODY.size:
        # A 4.1 byte size that disagrees with the 38-byte 3.0+ layout: the sender speaks another
        # NatNet version than the one we parse with.
        raise MocapParseError("version", f"rigid-body section {size} bytes for {n} bodies")
    names = names or {}
    bodies: list[BodyPose] = []
    for _ in range(n):
        rb_id, x, y, z, qx, qy, qz, qw, err, params = r.take(RIGID_BODY)
        valid = bool(params & 0x1)
        p = (x, y, z)
        if not finite3(p):
            raise MocapParseError("nonfinite", f"rigid body {rb_id} position")
        try:
            q = unit_quat((qw, qx, qy, qz))
        except MocapParseError:
            if valid:
                raise
            # Motive zero-fills untracked bodies; keep the body (as invalid) so it can be mapped.
            q = _IDENTITY_Q
        bodies.append(
            BodyPose(
                body_id=rb_id,
                name=names.get(rb_id, ""),
                valid=valid,
                p=transform.position(p),
                quat=transform.quaternion(q),
                vel=None,
                error=err if math.isfinite(err) and err >= 0.0 else None,
            )
        )
    # Skeletons: id, n rigid bodies.
    n, size = section(8)
    if size is not None:
        r.skip(size)
    else:
        for _ in range(n):
            r.i32()
            r.skip(RIGID_BODY.size * r.count(RIGID_BODY.size))
    if sized:  # assets (4.1+)
        _n, size = section(8)
        r.skip(size or 0)
    # Labeled markers.
    n, size = section(LABELED_MARKER_SIZE)
    r.skip(size if size is not None else n * LABELED_MARKER_SIZE)
    # Force plates, devices.
    for _ in range(2):
        if sized:
            r.skip(section(8)[1] or 0)
        else:
            _skip_channels(r)
    rest = r.remaining
    short = SUFFIX.size + TRAILER.size
    long_ = short + PRECISION_TS.size
    # 3.x has no precision timestamp, 4.1+ always has one, some 4.0 senders do.
    allowed = (short,) if ver[0] == 3 else (long_,) if sized else (short, long_)
    if rest not in allowed:
        if rest < short:
            raise MocapParseError("truncated", f"suffix {rest} bytes")
        raise MocapParseError("length", f"{rest} bytes after devices")
    _tc, _sub, ts, mid_exposure, _rx, tx = r.take(SUFFIX)
    latency: float | None = None
    # Ticks of one clock: a transmit before the exposure, or a second or more, is not a latency.
    if clock_hz and 0 < mid_exposure <= tx and tx - mid_exposure < clock_hz:
        latency = (tx - mid_exposure) / clock_hz
    return MocapFrame(
        seq=frame_no,
        t_sender=ts if math.isfinite(ts) else None,
        bodies=bodies,
        sender_latency_s=latency,
    )


@dataclass(slots=True)
class NatNetParser:
    """Stateful NatNet datagram parser: learns the version from NAT_SERVERINFO (unless configured)
    and rigid-body names from NAT_MODELDEF. Returns None for valid non-frame messages."""

    version: Version | None = None
    transform: FrameTransform = _IDENTITY
    names: dict[int, str] = field(default_factory=dict)
    server: ServerInfo | None = None
    fixed_version: bool = False

    def __call__(self, data: bytes) -> MocapFrame | None:
        msg_id, payload = split_packet(data)
        if msg_id == NAT_FRAMEOFDATA:
            if self.version is None:
                raise MocapParseError("noversion", "NatNet version not known yet")
            hz = self.server.clock_hz if self.server is not None else None
            return parse_frame_of_data(payload, self.version, self.transform, self.names, hz)
        if msg_id == NAT_SERVERINFO:
            info = parse_server_info(payload)
            self.server = info
            if not self.fixed_version:
                if not (3, 0) <= info.version < (5, 0):
                    raise MocapParseError("version", f"server speaks NatNet {info.version}")
                self.version = info.version
            return None
        if msg_id == NAT_MODELDEF:
            if self.version is not None:
                self.names.update(parse_model_def(payload, self.version))
            return None
        if msg_id in (NAT_RESPONSE, NAT_MESSAGESTRING, NAT_UNRECOGNIZED_REQUEST, NAT_KEEPALIVE):
            return None
        raise MocapParseError("msgid", str(msg_id))
