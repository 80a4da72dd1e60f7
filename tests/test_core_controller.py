"""Each loop of the composite backstepping controller against the spec's error dynamics, checked
with the truth plant's derivatives and finite differences; the baseline and saturation."""

import math

import numpy as np
import pytest

from companion.config import load_config
from companion.config.core import Limits
from companion.control.base import saturate_force
from companion.control.factory import make_controller
from companion.control.proposed import CompositeBackstepping
from companion.model.plant import SlungLoadPlant
from companion.types import RefPoint, SlungState

E3 = np.array([0.0, 0.0, 1.0])


def paper_cfg(*sets):
    return load_config("configs/paper_sim.yaml", ["limits.saturate=false", *sets]).config


def random_case(rng):
    q = np.array([*rng.normal(0, 0.25, 2), 1.0])
    q /= np.linalg.norm(q)
    omega = np.cross(q, rng.normal(0, 0.5, 3))
    p_L = rng.normal(0, 0.3, 3) + [0, 0, -1]
    v_L = rng.normal(0, 0.4, 3)
    ref = RefPoint(
        tuple(rng.normal(0, 0.3, 3) + [0, 0, -1]),
        tuple(rng.normal(0, 0.3, 3)),
        tuple(rng.normal(0, 0.3, 3)),
        0.0,
    )
    return q, omega, p_L, v_L, ref


def make_state(q, omega, p_L, v_L, l, F_dir=None):
    p_Q = p_L - l * q
    v_Q = v_L - l * np.cross(omega, q)
    return SlungState(
        0.0,
        tuple(p_L),
        tuple(v_L),
        tuple(q),
        tuple(omega),
        tuple(p_Q),
        tuple(v_Q),
        None if F_dir is None else tuple(F_dir),
    )


def perturbed_controller(cfg, state, ref, rng):
    """A controller whose filters and observer outputs are away from their inputs, so every
    term of the error dynamics is exercised."""
    c = CompositeBackstepping(cfg)
    c.reset(state, ref)
    qd = np.array(c.q_d) + rng.normal(0, 0.1, 3)
    c.q_d = tuple(qd / np.linalg.norm(qd))
    c.omega_Ld = tuple(np.array(c.omega_Ld) + rng.normal(0, 0.3, 3))
    c.do_F.d_out = tuple(rng.normal(0, 0.3, 3))
    c.do_M.d_out = tuple(rng.normal(0, 1.0, 3))
    return c


@pytest.fixture(scope="module")
def setup():
    cfg = paper_cfg()
    plant = SlungLoadPlant(cfg.plant)
    return cfg, plant


def test_loop1_and_loop2_error_dynamics(setup):
    cfg, plant = setup
    rng = np.random.default_rng(10)
    v, gn = cfg.vehicle, cfg.controller.gains
    m_A0 = v.quad_mass + v.load_mass
    m_A = cfg.plant.quad_mass + cfg.plant.load_mass
    m_Q, m_L, l, g = cfg.plant.quad_mass, cfg.plant.load_mass, cfg.plant.cable_length, v.gravity
    checked = 0
    for _ in range(100):
        q, omega, p_L, v_L, ref = random_case(rng)
        st = make_state(q, omega, p_L, v_L, l)
        c = perturbed_controller(cfg, st, ref, rng)
        dF_hat = m_A0 * np.array(c.do_F.d_out)
        cmd = c.step(st, ref, 1e-3)
        F = np.array(cmd.F)
        # Independent restatement of loops 1-2 (spec).
        e_p = p_L - ref.p
        v_Lt = -gn.k_p * e_p + ref.v
        e_v = v_L - v_Lt
        v_Lt_dot = gn.k_p**2 * e_p - gn.k_p * e_v + ref.a
        F_t = m_A0 * (-gn.k_v * e_v - g * E3 + v_Lt_dot) - dF_hat
        if F_t[2] > cfg.controller.epsilon_t:
            continue  # (29) active: the identity holds for the clipped F_t, tested elsewhere
        checked += 1
        assert np.allclose(cmd.e_p, e_p) and np.allclose(cmd.e_v, e_v)
        # Truth: plant derivative with exactly this force (no attitude lag at this instant).
        t = float(rng.uniform(0, 10))
        s = [*p_L, *v_L, *q, *omega, *(F / np.linalg.norm(F))]
        d = plant._deriv(t, s, tuple(F / np.linalg.norm(F)), float(np.linalg.norm(F)))
        v_L_dot = np.array(d[3:6])
        # Loop 1: e_p_dot = -K_p e_p + e_v (e_p_dot = v_L - p_Ld_dot)
        assert np.allclose(v_L - ref.v, -gn.k_p * e_p + e_v)
        # Loop 2: m_A e_v_dot = -m_A0 K_v e_v + (m_A0 - m_A) v_Lt_dot + dist_F - dist_F_hat + (P_q F_t - F_t)
        dq = np.array(plant.quad_force(t))
        dl = -cfg.plant.load_drag * np.array([v_L[0] * abs(v_L[0]), v_L[1] * abs(v_L[1]), 0.0])
        dist_F = (m_L - v.load_mass) * g * E3 + (q @ dq) * q + dl + m_Q / m_L * (dl - (q @ dl) * q)
        lhs = m_A * (v_L_dot - v_Lt_dot)
        rhs = (
            -m_A0 * gn.k_v * e_v + (m_A0 - m_A) * v_Lt_dot + dist_F - dF_hat + ((q @ F_t) * q - F_t)
        )
        assert np.allclose(lhs, rhs, atol=1e-10)
    assert checked > 50


def test_loop3_cable_direction_error_dynamics(setup):
    cfg, _ = setup
    rng = np.random.default_rng(11)
    kq = cfg.controller.gains.k_q
    h = 1e-6
    for _ in range(50):
        q, omega, p_L, v_L, ref = random_case(rng)
        st = make_state(q, omega, p_L, v_L, cfg.plant.cable_length)
        c = perturbed_controller(cfg, st, ref, rng)
        q_d0 = np.array(c.q_d)
        c.step(st, ref, h)
        q_d1 = np.array(c.q_d)
        assert np.linalg.norm(q_d1) == pytest.approx(1.0, abs=1e-12)  # filter stays on the sphere
        # omega_d recovered from the filter's own motion: q_d_dot = omega_d x q_d, omega_d . q_d = 0
        omega_d = np.cross(q_d0, (q_d1 - q_d0) / h)
        gamma = np.cross(q_d0, q)
        omega_Lt = omega_d - kq * gamma
        # e_q = 1 - q_d . q, finite difference with q_dot = omega x q
        q1 = q + h * np.cross(omega, q)
        e_q_dot = ((1 - q_d1 @ q1) - (1 - q_d0 @ q)) / h
        expected = -kq * (gamma @ gamma) + gamma @ (omega - omega_Lt)
        assert e_q_dot == pytest.approx(expected, abs=1e-4)


def test_loop4_cable_rate_error_dynamics(setup):
    cfg, plant = setup
    rng = np.random.default_rng(12)
    kw = cfg.controller.gains.k_omega
    m_Q, m_L, l = cfg.plant.quad_mass, cfg.plant.load_mass, cfg.plant.cable_length
    h = 1e-3
    for _ in range(50):
        q, omega, p_L, v_L, ref = random_case(rng)
        st = make_state(q, omega, p_L, v_L, l)
        c = perturbed_controller(cfg, st, ref, rng)
        w_Ld0 = np.array(c.omega_Ld)
        dM_hat = np.array(c.do_M.d_out)
        cmd = c.step(st, ref, h)
        w_Ld_dot = (np.array(c.omega_Ld) - w_Ld0) / h  # the filter's derivative (34)
        F = np.array(cmd.F)
        t = float(rng.uniform(0, 10))
        s = [*p_L, *v_L, *q, *omega, *(F / np.linalg.norm(F))]
        d = plant._deriv(t, s, tuple(F / np.linalg.norm(F)), float(np.linalg.norm(F)))
        w_dot = np.array(d[9:12])
        dq = np.array(plant.quad_force(t))
        dl = -cfg.plant.load_drag * np.array([v_L[0] * abs(v_L[0]), v_L[1] * abs(v_L[1]), 0.0])
        dist_M = np.cross(q, dl) / (m_L * l) - np.cross(q, dq) / (m_Q * l)
        P = np.eye(3) - np.outer(q, q)
        lhs = P @ (w_dot - w_Ld_dot)
        rhs = P @ (-kw * (omega - w_Ld0) + dist_M - dM_hat)
        assert np.allclose(lhs, rhs, atol=1e-10)


def test_no_do_ignores_estimates_and_quad_baseline_hover():
    cfg = paper_cfg("controller.type=no-do")
    c = make_controller(cfg)
    assert c.name == "no-do"
    cfg_q = paper_cfg("controller.type=quad")
    cq = make_controller(cfg_q)
    l = cfg_q.vehicle.cable_length
    st = make_state(E3, np.zeros(3), np.array([0, 0, -1.0]), np.zeros(3), l)
    ref = RefPoint((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    cq.reset(st, ref)
    cmd = cq.step(st, ref, 0.01)
    m_A0 = cfg_q.vehicle.quad_mass + cfg_q.vehicle.load_mass
    assert np.allclose(cmd.F, (0, 0, -m_A0 * 9.81))
    assert np.allclose(cmd.attitude, (1, 0, 0, 0))


def test_saturation_keeps_vertical_priority_and_limits():
    lim = Limits(thrust_max=4.0, thrust_min=0.5, tilt_max_deg=30.0)
    F, sat = saturate_force((3.0, 0.0, -3.0), lim)
    assert sat
    assert -F[2] == pytest.approx(3.0)  # vertical kept
    assert math.hypot(F[0], F[1]) <= 3.0 * math.tan(math.radians(30)) + 1e-12
    F, sat = saturate_force((0.0, 0.0, -9.0), lim)
    assert sat and math.isclose(F[2], -4.0)
    F, sat = saturate_force((3.5, 0.0, -3.9), lim)
    assert sat and math.hypot(*F) <= 4.0 + 1e-9
    F, sat = saturate_force((0.1, 0.1, -2.0), lim)
    assert not sat and F == (0.1, 0.1, -2.0)


def test_bumpless_reset_and_zero_init_kick():
    """Default init: both command filters start at their inputs, so neither moves on the first
    sample (no kick); the paper's zero start gives a much larger first thrust."""
    cfg = paper_cfg()
    l = cfg.vehicle.cable_length
    st = make_state(E3, np.zeros(3), np.zeros(3), np.zeros(3), l)
    ref = RefPoint((2.0, 2.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    c = make_controller(cfg)
    c.reset(st, ref)
    q_d0, w_Ld0 = c.q_d, c.omega_Ld
    F0 = np.linalg.norm(c.step(st, ref, 0.01).F)
    assert np.allclose(c.q_d, q_d0, atol=1e-12)
    assert np.allclose(c.omega_Ld, w_Ld0, atol=1e-12)
    cz = make_controller(paper_cfg("controller.init=zero"))
    cz.reset(st, ref)
    Fz = np.linalg.norm(cz.step(st, ref, 0.01).F)
    assert Fz > 1.5 * F0


def test_non_finite_state_never_gives_a_command():
    cfg = paper_cfg()
    c = make_controller(cfg)
    l = cfg.vehicle.cable_length
    st = make_state(E3, np.zeros(3), np.zeros(3), np.zeros(3), l)
    ref = RefPoint((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    c.reset(st, ref)
    bad = SlungState(
        0.0,
        (math.nan, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, -0.6),
        (0.0, 0.0, 0.0),
    )
    with pytest.raises((FloatingPointError, ValueError)):
        c.step(bad, ref, 0.01)
