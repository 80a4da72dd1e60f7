"""The tuned robust profile (configs/robust_tuned.yaml, issue 11): the targets it was tuned for,
on draws it was not tuned on, and the scenarios outside the objective that it must still fly."""

from __future__ import annotations

from companion.cli import main as cli
from companion.config import load_config
from companion.sim import tune as T
from companion.sim.metrics import compute_metrics
from companion.sim.montecarlo import run_montecarlo
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario


def _run(scenario: str, config: str = "robust_tuned") -> dict:
    cfg = with_scenario(load_config(config).config, scenario)
    return compute_metrics(simulate(cfg), steady_after=cfg.scenario.steady_after)


def test_case2_nominal_meets_the_target_and_beats_robust() -> None:
    tuned, robust = _run("circle"), _run("circle", "robust")
    assert not tuned["diverged"]
    assert tuned["rmse_steady_m"] <= 0.030, tuned["rmse_steady_m"]
    assert tuned["rmse_steady_m"] < 0.5 * robust["rmse_steady_m"]


def test_montecarlo_on_held_out_draws() -> None:
    """Seed 5 was used by no tuning stage (1, 2) nor by the reported checks (0, 3, 4)."""
    cfg = with_scenario(load_config("robust_tuned").config, "circle-noise")
    res = run_montecarlo(cfg, 100, workers=1, seed=5, progress=False)
    s = T.score(res, cfg)  # failures as the tuner counts them: montecarlo's and tilt aborts
    # Since issue 18 a failure also counts the runs companion run's supervisor would hand back:
    # 1 of these 100 (run 19: thrust_scale x1.30, quad_mass x0.81) clips 82 % of its commands
    # over its first second (saturation check, at 1.0 s); none diverges, none misses 0.2 m.
    assert s["failures"] <= 1, s["failure_reasons"]
    assert s["failures"] == s["failure_reasons"]["would_abort"], s["failure_reasons"]
    assert s["p95_rmse_steady_m"] <= 0.10, s


def test_scenarios_outside_the_objective_still_fly() -> None:
    """Not slack-gust: this profile loses the load there (docs/robust_results.md "Tuned
    profile"), robust.yaml does not."""
    for name, bound in (("hover", 0.03), ("gust", 0.07), ("payload-change", 0.05)):
        m = _run(name)
        assert not m["diverged"] and m["rmse_steady_m"] <= bound, (name, m["rmse_steady_m"])


def test_the_file_carries_its_provenance_and_passes_check_config(capsys) -> None:
    cfg = load_config("robust_tuned")
    text = cfg.path.read_text()
    for what in ("companion tune --config", "--target-p95 0.1", "--nominal circle=0.03",
                 "Held out", "seed 0"):  # fmt: skip
        assert what in text, what
    assert cli(["check-config", "robust_tuned"]) == 0
    assert "(0 warning(s))" in capsys.readouterr().out
