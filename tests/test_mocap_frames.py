"""Axis conventions of spec mocap.md "Frames -> NED" and the Vicon Euler XYZ convention."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.geometry import euler_from_quat, quat_to_rot
from companion.mocap.frames import AXIS_MATRICES, FrameTransform, euler_xyz_to_quat

UP_1M2 = {
    "ned": (0.0, 0.0, -1.2),
    "y-up": (0.0, 1.2, 0.0),
    "z-up": (0.0, 0.0, 1.2),
    "enu": (0, 0, 1.2),
}
# Unit "up" axis in each convention: a CCW turn seen from above is a right-handed turn about it.
UP_AXIS = {"ned": (0, 0, -1), "y-up": (0, 1, 0), "z-up": (0, 0, 1), "enu": (0, 0, 1)}


def _axis_angle(axis, deg):
    h = math.radians(deg) / 2
    return (math.cos(h), *(math.sin(h) * a for a in axis))


@pytest.mark.parametrize("axes", sorted(AXIS_MATRICES))
def test_height_is_negative_down(axes):
    p = FrameTransform(axes).position(UP_1M2[axes])
    assert p == pytest.approx((0.0, 0.0, -1.2), abs=1e-12)


@pytest.mark.parametrize("axes", sorted(AXIS_MATRICES))
def test_ccw_turn_is_negative_ned_yaw(axes):
    q = FrameTransform(axes).quaternion(_axis_angle(UP_AXIS[axes], 30.0))
    roll, pitch, yaw = euler_from_quat(q)
    assert math.degrees(yaw) == pytest.approx(-30.0, abs=1e-9)
    assert roll == pytest.approx(0.0, abs=1e-12) and pitch == pytest.approx(0.0, abs=1e-12)


def test_spec_table_rows():
    p = (1.0, 2.0, 3.0)
    q = (0.5, 0.1, 0.2, 0.3)
    assert FrameTransform("y-up").position(p) == (1.0, 3.0, -2.0)
    assert FrameTransform("z-up").position(p) == (1.0, -2.0, -3.0)
    assert FrameTransform("enu").position(p) == (2.0, 1.0, -3.0)
    assert FrameTransform("ned").position(p) == p
    assert FrameTransform("y-up").quaternion(q) == pytest.approx((0.5, 0.1, 0.3, -0.2))
    assert FrameTransform("z-up").quaternion(q) == pytest.approx((0.5, 0.1, -0.2, -0.3))
    assert FrameTransform("enu").quaternion(q) == pytest.approx((0.5, 0.2, 0.1, -0.3))


@pytest.mark.parametrize("axes", sorted(AXIS_MATRICES))
def test_matrices_are_proper_rotations(axes):
    p = np.array(AXIS_MATRICES[axes])
    assert np.allclose(p @ p.T, np.eye(3)) and np.isclose(np.linalg.det(p), 1.0)


def test_yaw_offset_rotates_position_and_heading():
    tf = FrameTransform("ned", 90.0)
    assert tf.position((1.0, 0.0, -1.0)) == pytest.approx((0.0, 1.0, -1.0), abs=1e-12)
    _, _, yaw = euler_from_quat(tf.quaternion((1.0, 0.0, 0.0, 0.0)))
    assert math.degrees(yaw) == pytest.approx(90.0)
    # Offset applies after P: Z-up body turned +30 CCW, offset +30 -> NED yaw 0.
    q = FrameTransform("z-up", 30.0).quaternion(_axis_angle((0, 0, 1), 30.0))
    assert q == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-12)


def test_unknown_axes_rejected():
    with pytest.raises(ValueError):
        FrameTransform("x-up")


unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(sorted(AXIS_MATRICES)), st.tuples(unit, unit, unit, unit), unit)
def test_quaternion_rule_matches_matrix_rule(axes, q, yaw_unit):
    """(w, P v) with the yaw offset equals R_ned = Rz P R P^T for any attitude."""
    n = math.sqrt(sum(c * c for c in q))
    if n < 1e-3:
        return
    q = tuple(c / n for c in q)
    yaw = 180.0 * yaw_unit
    tf = FrameTransform(axes, yaw)
    p = np.array(AXIS_MATRICES[axes])
    c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    expect = rz @ p @ np.array(quat_to_rot(q)) @ p.T
    assert np.allclose(np.array(quat_to_rot(tf.quaternion(q))), expect, atol=1e-9)
    v = (0.3, -1.0, 2.0)
    assert np.allclose(tf.position(v), rz @ p @ np.array(v))


def test_euler_xyz_is_rx_ry_rz():
    rx, ry, rz = 0.3, -0.5, 1.1
    cx, sx, cy, sy, cz, sz = (
        math.cos(rx),
        math.sin(rx),
        math.cos(ry),
        math.sin(ry),
        math.cos(rz),
        math.sin(rz),
    )
    mx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    my = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    mz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    q = euler_xyz_to_quat(rx, ry, rz)
    assert np.allclose(np.array(quat_to_rot(q)), mx @ my @ mz)
    assert q[0] >= 0.0
