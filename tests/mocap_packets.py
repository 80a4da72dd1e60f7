"""Test-side mocap packet builders, written from the tables of spec ``mocap.md`` with ``struct``
only (deliberately independent of ``companion.mocap``'s encoders and parsers)."""

from __future__ import annotations

import struct
from collections.abc import Sequence

NAN = float("nan")

# --- QSLM v1 ---------------------------------------------------------------------------------


def qslm_body(
    body_id: int,
    p: Sequence[float] = (0.0, 0.0, 0.0),
    q: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    v: Sequence[float] | None = None,
    valid: bool = True,
    err: float = NAN,
    flags: int | None = None,
) -> bytes:
    if flags is None:
        flags = (1 if valid else 0) | (2 if v is not None else 0)
    vel = tuple(v) if v is not None else (NAN, NAN, NAN)
    return struct.pack("<HH3f4f3ff", body_id, flags, *p, *q, *vel, err)


def qslm_packet(
    seq: int,
    t_us: int,
    bodies: Sequence[bytes],
    *,
    magic: bytes = b"QSLM",
    version: int = 1,
    frame: int = 0,
    n: int | None = None,
) -> bytes:
    count = len(bodies) if n is None else n
    return struct.pack("<4sBBHIQ", magic, version, frame, count, seq, t_us) + b"".join(bodies)


# --- NatNet ----------------------------------------------------------------------------------


def _section(count: int, body: bytes, sized: bool) -> bytes:
    return struct.pack("<i", count) + (struct.pack("<i", len(body)) if sized else b"") + body


def natnet_rigid_body(
    rb_id: int,
    p: Sequence[float] = (0.0, 0.0, 0.0),
    q_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    err: float = 0.001,
    valid: bool = True,
) -> bytes:
    return struct.pack("<i3f4ffh", rb_id, *p, *q_xyzw, err, 1 if valid else 0)


def natnet_frame(
    version: tuple[int, int],
    frame_no: int,
    rigid_bodies: Sequence[bytes] = (),
    *,
    marker_sets: Sequence[tuple[str, Sequence[Sequence[float]]]] = (),
    unlabeled: Sequence[Sequence[float]] = (),
    skeletons: Sequence[tuple[int, Sequence[bytes]]] = (),
    assets_raw: tuple[int, bytes] = (0, b""),
    labeled: int = 0,
    force_plates: Sequence[tuple[int, Sequence[Sequence[float]]]] = (),
    devices: Sequence[tuple[int, Sequence[Sequence[float]]]] = (),
    timestamp: float = 12.5,
    precision: bool | None = None,
    rb_size_override: int | None = None,
    header_len_delta: int = 0,
    ticks: tuple[int, int, int] = (111, 222, 333),
) -> bytes:
    """A complete NAT_FRAMEOFDATA packet (with ``<HH`` header); ``ticks``: the suffix's
    mid-exposure, data-received and transmit stamps (server clock ticks)."""
    sized = version >= (4, 1)
    out = struct.pack("<i", frame_no)
    ms = b"".join(
        name.encode()
        + b"\0"
        + struct.pack("<i", len(pts))
        + b"".join(struct.pack("<3f", *m) for m in pts)
        for name, pts in marker_sets
    )
    out += _section(len(marker_sets), ms, sized)
    out += _section(len(unlabeled), b"".join(struct.pack("<3f", *m) for m in unlabeled), sized)
    rbs = b"".join(rigid_bodies)
    if rb_size_override is not None and sized:
        out += struct.pack("<ii", len(rigid_bodies), rb_size_override) + rbs
    else:
        out += _section(len(rigid_bodies), rbs, sized)
    sk = b"".join(struct.pack("<ii", sid, len(rbl)) + b"".join(rbl) for sid, rbl in skeletons)
    out += _section(len(skeletons), sk, sized)
    if sized:
        out += _section(assets_raw[0], assets_raw[1], True)
    lm = b"".join(
        struct.pack("<i3ffhf", 1000 + i, 0.1 * i, 0.2, 0.3, 0.01, 0, 0.0005) for i in range(labeled)
    )
    out += _section(labeled, lm, sized)
    for group in (force_plates, devices):
        g = b""
        for gid, channels in group:
            g += struct.pack("<ii", gid, len(channels))
            for ch in channels:
                g += struct.pack("<i", len(ch)) + b"".join(struct.pack("<f", f) for f in ch)
        out += _section(len(group), g, sized)
    out += struct.pack("<IIdQQQ", 0x01020304, 0, timestamp, *ticks)
    if precision is None:
        precision = sized
    if precision:
        out += struct.pack("<II", 1700000000, 123456)
    out += struct.pack("<hi", 0, 0)
    return struct.pack("<HH", 7, len(out) + header_len_delta) + out


def natnet_server_info(
    natnet_version: tuple[int, int, int, int] = (4, 1, 0, 0),
    name: str = "Motive",
    clock_hz: int = 10_000_000,
) -> bytes:
    payload = name.encode().ljust(256, b"\0") + bytes((3, 1, 0, 0)) + bytes(natnet_version)
    # Newer servers append: high-res clock frequency, data port, multicast flag and group.
    payload += struct.pack("<QHB4B", clock_hz, 1511, 0, 239, 255, 42, 99)
    return struct.pack("<HH", 1, len(payload)) + payload


def natnet_modeldef(version: tuple[int, int], rigid_bodies: Sequence[tuple[str, int]]) -> bytes:
    """NAT_MODELDEF with one marker set and rigid-body descriptions (2 markers each)."""
    sized = version >= (4, 1)
    descs: list[tuple[int, bytes]] = [(0, b"all\0" + struct.pack("<i", 1) + b"m1\0")]
    for name, rb_id in rigid_bodies:
        d = name.encode() + b"\0" + struct.pack("<ii3f", rb_id, -1, 0.0, 0.0, 0.0)
        d += struct.pack("<i", 2) + struct.pack("<3f3f", 0.01, 0, 0, -0.01, 0, 0)
        d += struct.pack("<ii", 0, 0)
        if version[0] >= 4:
            d += b"a\0b\0"
        descs.append((1, d))
    out = struct.pack("<i", len(descs))
    for dtype, d in descs:
        out += struct.pack("<i", dtype) + (struct.pack("<i", len(d)) if sized else b"") + d
    return struct.pack("<HH", 5, len(out)) + out


def natnet_command(msg_id: int, payload: bytes = b"") -> bytes:
    return struct.pack("<HH", msg_id, len(payload)) + payload


# --- Vicon -----------------------------------------------------------------------------------


def vicon_object(name: str, t_mm: Sequence[float], r_rad: Sequence[float]) -> bytes:
    return struct.pack("<BH", 0, 72) + struct.pack("<24s6d", name.encode(), *t_mm, *r_rad)


def vicon_packet(frame_no: int, items: Sequence[bytes], n: int | None = None) -> bytes:
    return struct.pack("<IB", frame_no, len(items) if n is None else n) + b"".join(items)
