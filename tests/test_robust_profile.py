"""Robust profile (issue 6): case 3 under noise, saturation, a model-error corner, slack reporting.

Each simulation of 15 s takes ~0.4 s; the whole file stays well under the 60 s budget.
"""

from __future__ import annotations

import math

import pytest

from companion.config import load_config
from companion.sim.metrics import compute_metrics
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario


def _run(config: str, scenario: str, sets: list[str] | None = None, seed: int = 0) -> dict:
    cfg = with_scenario(load_config(config, sets or []).config, scenario)
    return compute_metrics(simulate(cfg, seed=seed), steady_after=cfg.scenario.steady_after)


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_case3_noise_robust_profile_under_015(seed: int) -> None:
    m = _run("robust", "circle-noise", seed=seed)
    assert not m["diverged"] and not m["slack"]
    assert m["rmse_steady_m"] < 0.15, m["rmse_steady_m"]


def test_robust_profile_cases_1_2() -> None:
    assert _run("robust", "hover")["rmse_steady_m"] < 0.05
    assert _run("robust", "circle")["rmse_steady_m"] < 0.08


def test_saturation_scenario_bounded_with_tight_limits() -> None:
    """Fast large circle with 35 deg / 4 N: saturated, but no divergence and a bounded error."""
    m = _run("robust", "saturation", ["limits.tilt_max_deg=35", "limits.thrust_max=4.0"])
    assert not m["diverged"]
    assert m["saturated_fraction"] > 0.0
    # The 2 m circle is infeasible: the load flies a smaller, lagging one. Bounded (the paper's
    # profile without the target saturation: 5.2 m RMSE, 7.4 m max, saturated all the time).
    assert math.isfinite(m["rmse_steady_m"]) and m["rmse_steady_m"] < 3.0
    assert m["max_error_steady_m"] < 4.5
    assert m["saturated_fraction"] < 0.5


def test_model_error_corner_under_02() -> None:
    """Heavy corner: load, cable, quadrotor mass and thrust scale all +30 %."""
    sets = [
        "plant.load_mass=0.065",
        "plant.cable_length=0.78",
        "plant.quad_mass=0.273",
        "plant.thrust_scale=1.3",
    ]
    m = _run("robust", "circle-noise", sets, seed=1)
    assert not m["diverged"] and not m["slack"]
    assert m["rmse_steady_m"] < 0.2, m["rmse_steady_m"]


def test_slack_gust_is_reported() -> None:
    m = _run("robust", "slack-gust", [])  # the downburst is the scenario file's plant overlay
    assert m["slack"] and m["min_tension_n"] <= 0.0
    assert any("slack" in n for n in m["notes"])
    assert not m["diverged"]
