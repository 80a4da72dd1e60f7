"""References: analytic derivatives against finite differences; blending without steps."""

import numpy as np
import pytest

from companion.config.core import ReferenceConfig
from companion.reference import Blended, Circle, Hover, Waypoints, make_reference, read_csv


def fd_check(ref, ts, h=1e-5, tol=1e-5):
    for t in ts:
        r0, rp, rm = ref.sample(t), ref.sample(t + h), ref.sample(t - h)
        assert np.allclose((np.array(rp.p) - rm.p) / (2 * h), r0.v, atol=tol)
        assert np.allclose((np.array(rp.v) - rm.v) / (2 * h), r0.a, atol=tol)


def test_circle_matches_paper_case2_and_derivatives():
    ref = make_reference(
        ReferenceConfig(kind="circle", center=(0, 0, -1), radius=1, omega=1, climb_rate=0.1)
    )
    r = ref.sample(2.0)
    assert np.allclose(r.p, (np.cos(2), np.sin(2), -(1 + 0.2)))
    fd_check(ref, np.linspace(0.1, 14, 20))


def test_waypoints_min_jerk_rest_to_rest(tmp_path):
    wp = Waypoints([(0, 0, 0, -1), (2, 1, 0, -1), (5, 1, 1, -2)])
    fd_check(wp, [0.3, 1.0, 1.7, 2.5, 4.9], tol=1e-4)
    for t in (0.0, 2.0, 5.0, 9.0):
        assert np.allclose(wp.sample(t).v, 0, atol=1e-12)
    assert np.allclose(wp.sample(2.0).p, (1, 0, -1))
    f = tmp_path / "traj.csv"
    f.write_text("t,x,y,z\n0,0,0,-1\n3,1,1,-1.5\n")
    rows = read_csv(f)
    assert rows == [(0.0, 0.0, 0.0, -1.0), (3.0, 1.0, 1.0, -1.5)]
    with pytest.raises(ValueError, match="strictly increasing"):
        Waypoints([(1, 0, 0, 0), (1, 1, 1, 1)])


def test_blend_starts_at_rest_and_joins_target():
    target = Circle((0, 0, -1), 1.0, 1.0, 0.1)
    b = Blended((3.0, -1.0, -0.5), target, 3.0)
    r0 = b.sample(0.0)
    assert np.allclose(r0.p, (3, -1, -0.5)) and np.allclose(r0.v, 0) and np.allclose(r0.a, 0)
    fd_check(b, np.linspace(0.05, 5, 30), tol=1e-4)
    for t in (3.0, 4.0):
        assert np.allclose(b.sample(t).p, target.sample(t).p)
    assert Hover((1, 2, 3)).sample(5).p == (1, 2, 3)
