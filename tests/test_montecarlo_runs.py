"""Monte Carlo runs that stand alone (issue 18, item 8): run i's draws depend on --seed and i
only, and --runs-detail names the command that flies one run alone."""

from __future__ import annotations

import json
import shlex

import pytest

from companion.cli import main as cli
from companion.sim.montecarlo import draw_sample, draw_samples


def test_run_i_draws_the_same_in_a_study_of_any_size() -> None:
    small, big = draw_samples(4, seed=31), draw_samples(8, seed=31)
    assert big[:4] == small  # model errors and noise seed
    assert draw_sample(6, 31) == big[6]
    assert draw_sample(0, 31) != draw_sample(0, 32)
    assert len({s.seed for s in draw_samples(200, 5)}) == 200
    with pytest.raises(ValueError, match="spread"):
        draw_sample(0, 0, 1.0)
    with pytest.raises(ValueError, match=">= 0"):
        draw_sample(0, -1)


def _json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    assert cli(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_runs_detail_names_the_command_that_replays_a_run_alone(capsys) -> None:  # noqa: ANN001
    base = ["montecarlo", "--config", "robust", "--scenario", "circle-noise", "--seed", "31",
            "--no-progress", "--json", "--runs-detail", "--set", "scenario.duration=4",
            "--set", "scenario.steady_after=2"]  # fmt: skip
    study = _json(base + ["--runs", "3"], capsys)  # the batched engine
    bigger = _json(base + ["--runs", "5", "--engine", "scalar"], capsys)
    for a, b in zip(study["results"], bigger["results"][:3], strict=True):
        assert (a["seed"], a["load_mass"]) == (b["seed"], b["load_mass"])
        assert a["rmse_steady_m"] == pytest.approx(b["rmse_steady_m"], abs=1e-9)
    run2 = study["results"][2]
    cmd = shlex.split(run2["replay"])
    assert cmd[:2] == ["companion", "montecarlo"] and "--run-index" in cmd
    alone = _json(cmd[1:] + ["--no-progress"], capsys)
    assert alone["runs"] == 1 and alone["engine"] == "scalar"
    r = alone["results"][0]
    assert (r["index"], r["seed"], r["thrust_scale"]) == (2, run2["seed"], run2["thrust_scale"])
    assert r["rmse_steady_m"] == pytest.approx(run2["rmse_steady_m"], abs=1e-9)
    assert r["replay"] == run2["replay"]


def test_run_index_in_text_mode_prints_the_run(capsys) -> None:  # noqa: ANN001
    argv = ["montecarlo", "--config", "robust", "--seed", "3", "--run-index", "7",
            "--run-index", "1", "--no-progress", "--set", "scenario.duration=3",
            "--set", "scenario.steady_after=1"]  # fmt: skip
    assert cli(argv) == 0
    out = capsys.readouterr().out
    s7, s1 = draw_sample(7, 3), draw_sample(1, 3)
    assert "run 7: steady RMSE" in out and f"seed {s7.seed}," in out
    assert "run 1: steady RMSE" in out and f"seed {s1.seed}," in out
    assert "--run-index 7 --engine scalar" in out
    assert cli(argv[:5] + ["--run-index", "-1"]) == 2
