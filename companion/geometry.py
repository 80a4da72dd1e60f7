"""Vector, quaternion and attitude geometry on plain float tuples (no numpy on the hot path).

Implements the spec's operators ``S(a) b = a x b``, ``P_q(y) = q q^T y``, ``Pi_q(y) = (I - q q^T) y``
and the force-to-attitude conversion ("Force to set point": ``b3 = -F/|F|``, yaw set point,
``R_d = [b1 b2 b3]``, quaternion (w, x, y, z) body FRD -> NED).
"""

from __future__ import annotations

import math

from .types import Quat, Vec3

Mat3 = tuple[Vec3, Vec3, Vec3]


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(k: float, a: Vec3) -> Vec3:
    return (k * a[0], k * a[1], k * a[2])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def normalize(a: Vec3) -> Vec3:
    n = norm(a)
    if n <= 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalise vector {a}")
    return (a[0] / n, a[1] / n, a[2] / n)


def skew(a: Vec3) -> Mat3:
    """S(a), with S(a) b = a x b."""
    return ((0.0, -a[2], a[1]), (a[2], 0.0, -a[0]), (-a[1], a[0], 0.0))


def proj_along(q: Vec3, y: Vec3) -> Vec3:
    """P_q(y) = q q^T y."""
    return scale(dot(q, y), q)


def proj_perp(q: Vec3, y: Vec3) -> Vec3:
    """Pi_q(y) = (I - q q^T) y = -S(q)^2 y."""
    d = dot(q, y)
    return (y[0] - d * q[0], y[1] - d * q[1], y[2] - d * q[2])


def matvec(m: Mat3, v: Vec3) -> Vec3:
    return (dot(m[0], v), dot(m[1], v), dot(m[2], v))


def transpose(m: Mat3) -> Mat3:
    return ((m[0][0], m[1][0], m[2][0]), (m[0][1], m[1][1], m[2][1]), (m[0][2], m[1][2], m[2][2]))


def quat_normalize(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n <= 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalise quaternion {q}")
    s = 1.0 / n if q[0] >= 0.0 else -1.0 / n  # canonical hemisphere: w >= 0
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def quat_mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_to_rot(q: Quat) -> Mat3:
    """Rotation matrix (rows) of a unit quaternion (w, x, y, z): v_ned = R v_body."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def rot_to_quat(m: Mat3) -> Quat:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method, branch on the largest)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = m
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return quat_normalize(q)


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """R(q) v without building the matrix."""
    w, x, y, z = q
    # t = 2 (u x v); v' = v + w t + u x t
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


def body_z_of(q: Quat) -> Vec3:
    """Third column of R(q): the body FRD z axis (down through the belly) in NED."""
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX (yaw, pitch, roll) Euler angles, aerospace convention, to (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q: Quat) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, ZYX convention."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    pitch = math.asin(s)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def tilt_of(b3: Vec3) -> float:
    """Angle (rad) between a body z axis (or -thrust direction) and NED down."""
    return math.acos(max(-1.0, min(1.0, b3[2] / norm(b3))))


def attitude_from_b3(b3: Vec3, yaw: float) -> Quat:
    """Attitude whose body z axis is the unit vector ``b3``, with heading ``yaw`` (spec 'Force to set
    point'): b1c = [cos yaw, sin yaw, 0], b2 = b3 x b1c / |.|, b1 = b2 x b3."""
    b1c = (math.cos(yaw), math.sin(yaw), 0.0)
    b2 = cross(b3, b1c)
    n2 = norm(b2)
    if n2 < 1e-6:
        # b3 horizontal along the heading: any b2 orthogonal to b3 will do; keep it continuous.
        b2 = cross(b3, (-math.sin(yaw), math.cos(yaw), 0.0))
        n2 = norm(b2)
    b2 = (b2[0] / n2, b2[1] / n2, b2[2] / n2)
    b1 = cross(b2, b3)
    m = ((b1[0], b2[0], b3[0]), (b1[1], b2[1], b3[1]), (b1[2], b2[2], b3[2]))
    return rot_to_quat(m)


def force_to_attitude(F: Vec3, yaw: float) -> tuple[Quat, float]:
    """Thrust force (inertial, N) -> (attitude set point quaternion, thrust magnitude T = |F|).

    For an FRD body ``F = -T R e3``, so the desired body z axis is ``b3 = -F/|F|``.
    """
    T = norm(F)
    if T <= 1e-9 or not math.isfinite(T):
        raise ValueError(f"thrust force {F} has no direction")
    b3 = (-F[0] / T, -F[1] / T, -F[2] / T)
    return attitude_from_b3(b3, yaw), T
