"""Frame/attitude conversions: round trips and the spec's force-to-attitude construction."""

import math
import random

import numpy as np
import pytest

from companion import geometry as G


def rand_quat(rng: random.Random) -> tuple[float, float, float, float]:
    q = [rng.gauss(0, 1) for _ in range(4)]
    return G.quat_normalize(tuple(q))


def test_quat_rot_round_trip():
    rng = random.Random(1)
    for _ in range(500):
        q = rand_quat(rng)
        q2 = G.rot_to_quat(G.quat_to_rot(q))
        assert np.allclose(q, q2, atol=1e-12)
        R = np.array(G.quat_to_rot(q))
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_quat_rotate_matches_matrix_and_euler_round_trip():
    rng = random.Random(2)
    for _ in range(200):
        q = rand_quat(rng)
        v = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
        assert np.allclose(G.quat_rotate(q, v), np.array(G.quat_to_rot(q)) @ v, atol=1e-12)
        r, p, y = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        e = G.euler_from_quat(G.quat_from_euler(r, p, y))
        assert np.allclose(e, (r, p, y), atol=1e-9)


def test_projections_and_skew():
    q = G.normalize((0.3, -0.2, 0.9))
    y = (1.0, 2.0, -0.5)
    S = np.array(G.skew(q))
    assert np.allclose(S @ y, G.cross(q, y))
    # Pi_q(y) = -S(q)^2 y and P_q + Pi_q = identity
    assert np.allclose(G.proj_perp(q, y), -(S @ S) @ y)
    assert np.allclose(np.add(G.proj_along(q, y), G.proj_perp(q, y)), y)


def test_force_to_attitude_hover_is_identity():
    q, T = G.force_to_attitude((0.0, 0.0, -2.55), 0.0)
    assert T == pytest.approx(2.55)
    assert np.allclose(q, (1, 0, 0, 0), atol=1e-12)


def test_force_to_attitude_body_z_opposes_force_and_keeps_heading():
    rng = random.Random(3)
    for _ in range(300):
        F = (rng.uniform(-2, 2), rng.uniform(-2, 2), -rng.uniform(0.5, 5))
        yaw = rng.uniform(-math.pi, math.pi)
        q, T = G.force_to_attitude(F, yaw)
        assert sum(c * c for c in q) == pytest.approx(1.0, abs=1e-12)
        assert q[0] >= 0
        # F = -T R e3 for an FRD body
        assert np.allclose(np.multiply(-T, G.body_z_of(q)), F, atol=1e-9)
        # body x axis lies in the vertical plane of the heading: b2 . [cos, sin, 0] = 0
        b2 = G.quat_rotate(q, (0.0, 1.0, 0.0))
        assert abs(b2[0] * math.cos(yaw) + b2[1] * math.sin(yaw)) < 1e-9


def test_forward_tilt_pitches_nose_down():
    # Thrust tilted towards +N (north) at yaw 0: FRD pitch is negative (nose down).
    q, _ = G.force_to_attitude((1.0, 0.0, -3.0), 0.0)
    roll, pitch, yaw = G.euler_from_quat(q)
    assert pitch < -0.3 and abs(roll) < 1e-9 and abs(yaw) < 1e-9
