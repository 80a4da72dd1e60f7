"""Units of the robust measurement path and the anti-windup (issue 6)."""

from __future__ import annotations

import random

from companion.config import load_config
from companion.config.core import ObserverConfig, PrefilterConfig
from companion.control.factory import make_controller
from companion.control.observers import FiniteTimeObserver
from companion.control.prefilter import LoadStateFilter, steady_state_gain
from companion.types import RefPoint, SlungState


def test_observer_hold_freezes_the_integrator() -> None:
    obs = FiniteTimeObserver(ObserverConfig(), clamp=5.0)
    obs.reset((0.0, 0.0, 0.0))
    for _ in range(50):  # a constant unmodelled acceleration of 1 m/s^2 along x
        obs.update((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 0.01)
    d = obs.d_hat
    for _ in range(50):
        obs.update((0.0, 0.0, 0.0), (-1.0, 0.0, 0.0), 0.01, hold=True)
    assert obs.d_hat == d


def test_observer_sees_the_saturated_force_and_does_not_wind_up() -> None:
    """A force clipped by the limits is what the v-DO is fed: with a plant that receives exactly
    that force, the estimate stays at the true disturbance (zero) however long the clip lasts."""
    cfg = load_config("paper_sim", ["limits.tilt_max_deg=10"]).config
    ctrl = make_controller(cfg)
    s = SlungState(
        0.0,
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, -0.6),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, -1.0),
    )
    far = RefPoint((50.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctrl.reset(s, far)
    sat = 0
    for _ in range(200):
        cmd = ctrl.step(s, far, 0.01)
        sat += cmd.saturated
    assert sat == 200
    # The state does not move (no plant): the observer's model must explain v = 0 with the
    # applied force, so |d_hat| is bounded by its clamp and does not grow step after step.
    d1 = ctrl.dist_F_hat()
    for _ in range(200):
        ctrl.step(s, far, 0.01)
    d2 = ctrl.dist_F_hat()
    assert sum(x * x for x in d2) ** 0.5 <= cfg.controller.observer.max_force + 1e-9
    assert sum(x * x for x in d2) ** 0.5 <= sum(x * x for x in d1) ** 0.5 + 0.5


def test_saturated_targets_keep_the_cable_command_reachable() -> None:
    sets = ["limits.tilt_max_deg=20", "controller.anti_windup.saturate_targets=true"]
    cfg = load_config("paper_sim", sets).config
    ctrl = make_controller(cfg)
    s = SlungState(
        0.0,
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, -0.6),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, -1.0),
    )
    far = RefPoint((50.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctrl.reset(s, far)
    for _ in range(100):
        cmd = ctrl.step(s, far, 0.01)
        # q_d stays within the tilt cone (plus the filter's transient): cos(20 deg) = 0.94
        assert cmd.q_d[2] > 0.93


def test_approach_speed_limit_bounds_the_target_velocity() -> None:
    sets = ["controller.anti_windup.max_approach_speed=1.0"]
    cfg = load_config("paper_sim", sets).config
    ctrl = make_controller(cfg)
    s = SlungState(
        0.0,
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, -0.6),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, -1.0),
    )
    far = RefPoint((10.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctrl.reset(s, far)
    cmd = ctrl.step(s, far, 0.01)
    # e_v = v - v_Lt with v = 0: |v_Lt| = 1 m/s instead of K_p * 10 = 8 m/s
    assert abs(sum(x * x for x in cmd.e_v) ** 0.5 - 1.0) < 1e-9


def test_prefilter_cuts_velocity_noise_without_bias() -> None:
    cfg = PrefilterConfig(enabled=True, accel_noise=0.05, dist_model="ramp", dist_noise=2.0)
    f = LoadStateFilter(cfg, 0.01)
    rng = random.Random(1)
    f.reset((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    errs = []
    for k in range(1, 2000):  # constant velocity 1 m/s along x, known input 0
        t = 0.01 * k
        zp = (t + rng.gauss(0, 0.05), rng.gauss(0, 0.05), rng.gauss(0, 0.05))
        zv = (1.0 + rng.gauss(0, 0.1), rng.gauss(0, 0.1), rng.gauss(0, 0.1))
        _, v = f.update(zp, zv, 0.01)
        if k > 500:
            errs.append(v[0] - 1.0)
    rms = (sum(e * e for e in errs) / len(errs)) ** 0.5
    mean = sum(errs) / len(errs)
    assert rms < 0.05 and abs(mean) < 0.01


def test_steady_state_gain_shapes() -> None:
    k = steady_state_gain(0.01, 0.05, 0.1, 0.05, 2.0, ramp=True)
    assert len(k) == 4 and all(len(r) == 2 for r in k)
    k1 = steady_state_gain(0.01, 0.05, None, 0.05, 2.0)
    assert len(k1) == 4 and all(len(r) == 1 for r in k1) and k1[3] == (0.0,)
