"""Mocap world/body axes -> NED world / FRD body: the one place where axes are converted.

Implements spec ``mocap.md`` section "Frames -> NED": a fixed proper rotation ``P`` (rows = N, E, D
axes expressed in mocap axes) gives ``p_ned = P p`` and ``q_ned = (w, P [x, y, z])``, followed by a
configured yaw offset (rotation about NED down) because mocap "north" is arbitrary. Also the Vicon
Euler XYZ (``R = Rx Ry Rz``) to quaternion conversion of section "Vicon Tracker UDP Object Stream".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from ..geometry import Mat3, quat_mul
from ..types import Quat, Vec3

AxisConvention = Literal["ned", "y-up", "z-up", "enu"]

AXIS_MATRICES: dict[str, Mat3] = {
    "ned": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    # Motive default: x forward, y up, z right.
    "y-up": ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)),
    # Vicon / Motive Z-up: x forward, y left, z up.
    "z-up": ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)),
    # x east, y north, z up.
    "enu": ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0)),
}


def axis_matrix(axes: str) -> Mat3:
    """``P`` of an axis convention; ValueError for an unknown name."""
    try:
        return AXIS_MATRICES[axes]
    except KeyError:
        known = sorted(AXIS_MATRICES)
        raise ValueError(f"unknown axis convention {axes!r}; one of {known}") from None


@dataclass(frozen=True, slots=True)
class FrameTransform:
    """Mocap -> NED/FRD conversion: ``P`` of ``axes`` then a yaw offset about NED down (deg)."""

    axes: str = "ned"
    yaw_offset_deg: float = 0.0
    _p: Mat3 = field(init=False, repr=False, compare=False)
    _m: Mat3 = field(init=False, repr=False, compare=False)
    _qyaw: Quat = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p = axis_matrix(self.axes)
        if not math.isfinite(self.yaw_offset_deg):
            raise ValueError("yaw_offset_deg must be finite")
        psi = math.radians(self.yaw_offset_deg)
        c, s = math.cos(psi), math.sin(psi)
        rz = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
        # Fold the yaw offset into one matrix M = Rz P so a position costs one mat-vec.
        m = tuple(
            tuple(sum(rz[i][k] * p[k][j] for k in range(3)) for j in range(3)) for i in range(3)
        )
        object.__setattr__(self, "_p", p)
        object.__setattr__(self, "_m", m)
        object.__setattr__(self, "_qyaw", (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)))

    def vector(self, v: Vec3) -> Vec3:
        """A world vector (position, velocity) in mocap axes -> NED."""
        m = self._m
        x, y, z = v
        return (
            m[0][0] * x + m[0][1] * y + m[0][2] * z,
            m[1][0] * x + m[1][1] * y + m[1][2] * z,
            m[2][0] * x + m[2][1] * y + m[2][2] * z,
        )

    def position(self, p: Vec3) -> Vec3:
        return self.vector(p)

    def quaternion(self, q: Quat) -> Quat:
        """Body->mocap-world quaternion (w, x, y, z) -> body FRD -> NED, w >= 0."""
        p = self._p
        w, x, y, z = q
        v = (
            p[0][0] * x + p[0][1] * y + p[0][2] * z,
            p[1][0] * x + p[1][1] * y + p[1][2] * z,
            p[2][0] * x + p[2][1] * y + p[2][2] * z,
        )
        out = quat_mul(self._qyaw, (w, v[0], v[1], v[2]))
        return out if out[0] >= 0.0 else (-out[0], -out[1], -out[2], -out[3])


def to_ned_position(p: Vec3, axes: str = "ned", yaw_offset_deg: float = 0.0) -> Vec3:
    return FrameTransform(axes, yaw_offset_deg).position(p)


def to_ned_quaternion(q: Quat, axes: str = "ned", yaw_offset_deg: float = 0.0) -> Quat:
    return FrameTransform(axes, yaw_offset_deg).quaternion(q)


def euler_xyz_to_quat(rx: float, ry: float, rz: float) -> Quat:
    """Vicon Euler XYZ (rad, ``R = Rx(rx) Ry(ry) Rz(rz)``) -> quaternion (w, x, y, z), w >= 0."""
    qx = (math.cos(rx / 2), math.sin(rx / 2), 0.0, 0.0)
    qy = (math.cos(ry / 2), 0.0, math.sin(ry / 2), 0.0)
    qz = (math.cos(rz / 2), 0.0, 0.0, math.sin(rz / 2))
    q = quat_mul(quat_mul(qx, qy), qz)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])
