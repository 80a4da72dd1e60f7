"""Decoded mocap messages and the single parse-error type shared by every wire format of spec
``mocap.md`` (QSLM, NatNet, Vicon). Poses here are already NED world / FRD body, SI units."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from ..types import Quat, Vec3

QUAT_NORM_TOL = 0.01


class MocapParseError(ValueError):
    """A datagram was rejected. ``reason`` is a short code ("length", "magic", "version",
    "nonfinite", "quaternion", "truncated", "count", ...) so rejections can be counted by reason."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


@dataclass(slots=True)
class BodyPose:
    """One rigid body in NED/FRD. ``vel`` is None when the sender gives none, ``error`` (m) when
    unknown."""

    body_id: int
    name: str
    valid: bool
    p: Vec3
    quat: Quat
    vel: Vec3 | None = None
    error: float | None = None


@dataclass(slots=True)
class MocapFrame:
    """All bodies of one mocap frame. ``t_sender`` is the sender's clock in seconds, if known;
    ``sender_latency_s``: how old the exposure was when the sender sent it, if the protocol says
    (NatNet's mid-exposure and transmit stamps)."""

    seq: int
    t_sender: float | None
    bodies: list[BodyPose] = field(default_factory=list)
    sender_latency_s: float | None = None


# A parser maps one datagram to a frame, or to None when the datagram is a valid non-frame message
# (e.g. a NatNet server-info reply); it raises MocapParseError for anything malformed.
Parser = Callable[[bytes], "MocapFrame | None"]


def finite3(v: tuple[float, ...]) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


def unit_quat(q: Quat, tol: float = QUAT_NORM_TOL) -> Quat:
    """Normalised copy of ``q``; rejects non-finite or clearly non-unit quaternions (a sender bug
    or corruption, not rounding)."""
    w, x, y, z = q
    if not (math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise MocapParseError("nonfinite", "quaternion")
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or abs(n - 1.0) > tol:
        raise MocapParseError("quaternion", f"|q| = {n:.4g}")
    s = 1.0 / n if w >= 0.0 else -1.0 / n
    return (w * s, x * s, y * s, z * s)
