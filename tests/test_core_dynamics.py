"""The truth plant's reduced model against an independent two-body Newton model, its invariants,
and the slack phase."""

import math
import random

import numpy as np
import pytest

from companion.config.core import PlantConfig
from companion.model.plant import SlungLoadPlant


def newton_two_body(p_L, v_L, q, omega, F, dq, dl, m_Q, m_L, l, g):
    """Tension from the rigid-cable constraint, then Newton on each mass (paper (3), (4))."""
    e3 = np.array([0, 0, 1.0])
    q = np.asarray(q)
    v_rel = np.cross(omega, q) * l  # v_L - v_Q = l q_dot
    # q . (a_L - a_Q) l = -|v_rel|^2 with a_Q = (F + dq + T q)/m_Q + g e3, a_L = (-T q + dl)/m_L + g e3
    rhs = -(v_rel @ v_rel) / l
    T = (q @ (dl / m_L - (F + dq) / m_Q) - rhs) / (1 / m_L + 1 / m_Q)
    a_Q = (F + dq + T * q) / m_Q + g * e3
    a_L = (-T * q + dl) / m_L + g * e3
    omega_dot = np.cross(q, a_L - a_Q) / l
    return a_L, omega_dot, T


def test_reduced_model_matches_newton_two_body():
    cfg = PlantConfig()
    plant = SlungLoadPlant(cfg)
    rng = np.random.default_rng(4)
    for _ in range(200):
        q = rng.normal(size=3)
        q /= np.linalg.norm(q)
        q = q if q[2] > 0 else -q
        omega = np.cross(q, rng.normal(size=3))
        v_L = rng.normal(size=3)
        F = np.array([*rng.normal(size=2), -abs(rng.normal(3, 0.5))])
        t = rng.uniform(0, 10)
        s = [*rng.normal(size=3), *v_L, *q, *omega, *(F / np.linalg.norm(F))]
        d = plant._deriv(t, s, tuple(F / np.linalg.norm(F)), float(np.linalg.norm(F)))
        dq = np.array(plant.quad_force(t))
        dl = -cfg.load_drag * np.array([v_L[0] * abs(v_L[0]), v_L[1] * abs(v_L[1]), 0])
        a_L, w_dot, T = newton_two_body(
            None,
            v_L,
            q,
            omega,
            F,
            dq,
            dl,
            cfg.quad_mass,
            cfg.load_mass,
            cfg.cable_length,
            cfg.gravity,
        )
        assert np.allclose(d[3:6], a_L, atol=1e-12)
        assert np.allclose(d[9:12], w_dot, atol=1e-12)
        assert plant.tension_of(t, s, float(np.linalg.norm(F))) == pytest.approx(T, abs=1e-12)


def test_invariants_and_momentum_with_vertical_thrust():
    cfg = PlantConfig()
    p = SlungLoadPlant(cfg, disturbances=False)
    p.reset((0.0, 0.0, -1.0), q=(0.1, 0.0, 1.0), omega=(0.0, 0.5, 0.0))
    m_Q, m_L = cfg.quad_mass, cfg.load_mass
    w = (m_Q + m_L) * cfg.gravity

    def com():
        return (m_Q * np.array(p.p_Q) + m_L * np.array(p.p_L)) / (m_Q + m_L)

    def com_v():
        return (m_Q * np.array(p.v_Q) + m_L * np.array(p.v_L)) / (m_Q + m_L)

    c0, v0 = com(), com_v()
    for _ in range(300):
        p.step((0.0, 0.0, -1.0), w, 0.01)
        q, om = p.q, p.omega
        assert math.isclose(sum(c * c for c in q), 1.0, abs_tol=1e-12)
        assert abs(sum(a * b for a, b in zip(q, om))) < 1e-12
    # Vertical thrust equal to the weight: the centre of mass moves at constant velocity
    # while the load swings (internal cable forces cancel).
    assert np.allclose(com_v(), v0, atol=1e-6)
    assert np.allclose(com(), c0 + 3.0 * v0, atol=1e-5)
    assert p.min_tension > 0


def test_attitude_lag_first_order():
    cfg = PlantConfig()
    p = SlungLoadPlant(cfg, disturbances=False)
    p.reset((0.0, 0.0, -1.0))
    c = (math.sin(0.3), 0.0, -math.cos(0.3))
    p.step(c, 2.5, cfg.attitude_tau)  # one time constant
    # x_F = c + (x0 - c) e^-1 before normalisation
    x = [c[i] + ((0, 0, -1)[i] - c[i]) * math.exp(-1) for i in range(3)]
    n = math.sqrt(sum(v * v for v in x))
    assert np.allclose(p.thrust_dir, [v / n for v in x], atol=1e-6)


def test_thrust_and_tilt_saturation():
    cfg = PlantConfig(thrust_max=4.0, tilt_max_deg=30.0)
    p = SlungLoadPlant(cfg, disturbances=False)
    p.reset((0.0, 0.0, -1.0))
    p.step((1.0, 0.0, -0.2), 10.0, 2.0)
    assert p.thrust == 4.0
    tilt = math.degrees(math.acos(-p.thrust_dir[2]))
    assert tilt == pytest.approx(30.0, abs=0.1)


def test_slack_phase_and_retension():
    cfg = PlantConfig()
    p = SlungLoadPlant(cfg, disturbances=False)
    # Load level with the quadrotor, at rest; thrust tilted towards it pushes the quadrotor
    # towards the load: the taut model's tension would go negative, the cable goes slack.
    p.reset((0.0, 0.0, -2.0), q=(1.0, 0.0, 0.0))
    for _ in range(20):
        p.step((0.8, 0.0, -0.6), 4.0, 0.01)
        if p.slack:
            break
    assert p.slack and p.slack_events == 1
    assert p.tension == 0.0 and p.min_tension < 0.0
    d = np.linalg.norm(np.subtract(p.p_L, p.p_Q))
    assert d < cfg.cable_length
    # Thrust straight up: the load falls, the cable jerks taut again at length l.
    for _ in range(200):
        p.step((0.0, 0.0, -1.0), 2.0, 0.01)
        if not p.slack:
            break
    assert not p.slack
    d = np.subtract(p.p_L, p.p_Q)
    assert np.linalg.norm(d) == pytest.approx(cfg.cable_length, abs=1e-9)
    # After the jerk the relative velocity has no radial part.
    dv = np.subtract(p.v_L, p.v_Q)
    assert abs(dv @ d) < 1e-9


def test_reproducible_gust_turbulence():
    cfg = PlantConfig(gust={"turbulence_sigma": 0.2, "turbulence_tau": 0.5})
    a = SlungLoadPlant(cfg, seed=3).quad_force
    b = SlungLoadPlant(cfg, seed=3).quad_force
    c = SlungLoadPlant(cfg, seed=4).quad_force
    ts = [random.Random(0).uniform(0, 20) for _ in range(5)]
    assert [a(t) for t in ts] == [b(t) for t in ts]
    assert [a(t) for t in ts] != [c(t) for t in ts]
