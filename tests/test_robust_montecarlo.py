"""Monte Carlo tool (issue 6, item 4): 4 runs on 2 workers, sane JSON."""

from __future__ import annotations

import json
import subprocess
import sys

from companion.sim.montecarlo import draw_samples


def test_draws_are_reproducible_and_within_spread() -> None:
    a, b = draw_samples(20, seed=3), draw_samples(20, seed=3)
    assert a == b
    for s in a:
        for f in (s.load_mass, s.cable_length, s.quad_mass, s.thrust_scale):
            assert 0.7 <= f <= 1.3
    assert len({s.seed for s in a}) == 20


def test_montecarlo_cli_4_runs_2_workers(tmp_path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "montecarlo",
        "--config",
        "robust",
        "--scenario",
        "circle",
        "--runs",
        "4",
        "--workers",
        "2",
        "--json",
        "--no-progress",
        "--set",
        "scenario.duration=6",
        "--plot",
        str(tmp_path),
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    d = json.loads(out.stdout)
    assert d["runs"] == 4 and d["workers"] == 2
    assert 0.0 <= d["median_rmse_steady_m"] <= d["p95_rmse_steady_m"] <= d["max_rmse_steady_m"]
    assert 0 <= d["failures"] <= 4
    assert set(d["failure_reasons"]) >= {"diverged", "rmse", "slack"}
    assert (tmp_path / "montecarlo_rmse_hist.png").stat().st_size > 1000
