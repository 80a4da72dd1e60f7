"""Project mocap format "QSLM" v1 (spec ``mocap.md``, section 'Project format "QSLM" v1'):
strict parser and encoder. One datagram per frame, NED world / FRD body, metres."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable

from ..types import Quat, Vec3
from .base import BodyPose, MocapFrame, MocapParseError, finite3, unit_quat
from .frames import FrameTransform

MAGIC = b"QSLM"
VERSION = 1
FRAME_NED = 0
HEADER = struct.Struct("<4sBBHIQ")
BODY = struct.Struct("<HH3f4f3ff")
FLAG_VALID = 0x1
FLAG_VEL = 0x2
MAX_BODIES = 0xFFFF

_IDENTITY = FrameTransform()


def parse_qslm(data: bytes, transform: FrameTransform = _IDENTITY) -> MocapFrame:
    """Decode one QSLM v1 datagram; raises MocapParseError on any deviation from the spec."""
    if len(data) < HEADER.size:
        raise MocapParseError("length", f"{len(data)} < header")
    magic, version, frame, n, seq, t_us = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise MocapParseError("magic")
    if version != VERSION:
        raise MocapParseError("version", str(version))
    if frame != FRAME_NED:
        raise MocapParseError("frame", str(frame))
    if len(data) != HEADER.size + BODY.size * n:
        raise MocapParseError("length", f"{len(data)} bytes for {n} bodies")
    bodies: list[BodyPose] = []
    off = HEADER.size
    for _ in range(n):
        bid, flags, x, y, z, qw, qx, qy, qz, vx, vy, vz, err = BODY.unpack_from(data, off)
        off += BODY.size
        p = (x, y, z)
        if not finite3(p):
            raise MocapParseError("nonfinite", f"position of body {bid}")
        q = unit_quat((qw, qx, qy, qz))
        vel: Vec3 | None = None
        if flags & FLAG_VEL:
            vel = (vx, vy, vz)
            if not finite3(vel):
                raise MocapParseError("nonfinite", f"velocity of body {bid}")
            vel = transform.vector(vel)
        error: float | None = None
        if not math.isnan(err):
            if not math.isfinite(err):
                raise MocapParseError("nonfinite", f"error of body {bid}")
            error = err
        bodies.append(
            BodyPose(
                body_id=bid,
                name="",
                valid=bool(flags & FLAG_VALID),
                p=transform.position(p),
                quat=transform.quaternion(q),
                vel=vel,
                error=error,
            )
        )
    return MocapFrame(seq=seq, t_sender=t_us * 1e-6, bodies=bodies)


def encode_qslm(seq: int, t_us: int, bodies: Iterable[BodyPose]) -> bytes:
    """Encode one QSLM v1 datagram (poses already NED/FRD). ``seq`` wraps modulo 2**32."""
    items = list(bodies)
    if len(items) > MAX_BODIES:
        raise ValueError(f"too many bodies: {len(items)}")
    parts = [HEADER.pack(MAGIC, VERSION, FRAME_NED, len(items), seq & 0xFFFFFFFF, int(t_us))]
    nan = float("nan")
    for b in items:
        flags = (FLAG_VALID if b.valid else 0) | (FLAG_VEL if b.vel is not None else 0)
        v = b.vel if b.vel is not None else (nan, nan, nan)
        q: Quat = b.quat
        err = nan if b.error is None else b.error
        parts.append(BODY.pack(b.body_id, flags, *b.p, *q, *v, err))
    return b"".join(parts)
