"""Online thrust-gain estimate b_hat (controller.thrust_gain): the light/long/strong corner that
flew away without it, convergence of b_hat, and the default (off) leaves the nominal model alone.

Each simulation of 15 s takes ~0.3-0.4 s.
"""

from __future__ import annotations

import pytest

from companion.config import load_config
from companion.control.factory import make_controller
from companion.sim.metrics import compute_metrics
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario

CORNER = ["plant.quad_mass=0.147", "plant.cable_length=0.78", "plant.thrust_scale=1.3"]


def _run(scenario: str, sets: list[str], seed: int = 0) -> dict:
    cfg = with_scenario(load_config("robust", sets).config, scenario)
    return compute_metrics(simulate(cfg, seed=seed), steady_after=cfg.scenario.steady_after)


@pytest.mark.parametrize("scenario", ["circle", "hover"])
def test_light_long_strong_corner_under_02(scenario: str) -> None:
    """b = 1.98: without b_hat loops 1-2 ran at ~2x their gains and the vehicle flew away."""
    m = _run(scenario, CORNER)
    assert not m["diverged"] and not m["slack"]
    assert m["rmse_steady_m"] < 0.2, m["rmse_steady_m"]


def test_b_hat_converges_on_hover_with_thrust_scale_13() -> None:
    cfg = with_scenario(load_config("robust", ["plant.thrust_scale=1.3"]).config, "hover")
    assert cfg.controller.thrust_gain.enabled
    p, v = cfg.plant, cfg.vehicle
    b_true = p.thrust_scale * (v.quad_mass + v.load_mass) / (p.quad_mass + p.load_mass)
    ctrl = make_controller(cfg)
    trace: list[tuple[float, float]] = []
    step = ctrl.step

    def traced(s, r, dt):  # type: ignore[no-untyped-def]
        out = step(s, r, dt)
        trace.append((s.t, ctrl.pf.b))  # type: ignore[attr-defined]
        return out

    ctrl.step = traced  # type: ignore[method-assign]
    res = simulate(cfg, controller=ctrl)
    assert not res.diverged
    outside = [t for t, b in trace if abs(b - b_true) > 0.1 * b_true]
    t_in = max(outside) if outside else 0.0
    assert t_in < 5.0, (t_in, b_true)
    assert abs(trace[-1][1] - b_true) < 0.05 * b_true, (trace[-1][1], b_true)


def test_thrust_gain_is_off_by_default() -> None:
    """paper_sim has no thrust_gain: b_hat stays 1 and the prefilter keeps its d_z."""
    cfg = load_config("paper_sim", []).config
    assert not cfg.controller.thrust_gain.enabled
    ctrl = make_controller(cfg)
    assert not ctrl.tg  # type: ignore[attr-defined]
    off = load_config("robust", ["controller.thrust_gain.enabled=false"]).config
    c2 = make_controller(off)
    assert not c2.tg and c2.pf.tg is None  # type: ignore[attr-defined]
