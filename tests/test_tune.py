"""``companion tune`` (issue 11, item 2): search space, objective, resumable study, tuned YAML."""

from __future__ import annotations

import json
import math

import pytest

from companion.cli import main as cli
from companion.config import load_config
from companion.sim import tune as T
from companion.sim.montecarlo import run_montecarlo, summarize
from companion.sim.scenarios import with_scenario

pytest.importorskip("optuna")

SHORT = ["scenario.duration=3", "scenario.steady_after=1.5"]
PROOF = {"k_p": 0.5, "k_v": 2.0, "k_q": 2.0, "k_omega": 1.5}


def short_cfg(config: str = "robust", scenario: str = "circle-noise"):  # noqa: ANN201
    return with_scenario(load_config(config).config, scenario, SHORT)


def test_search_space_follows_the_profile_and_the_proof() -> None:
    robust = load_config("robust").config
    names = [p.name for p in T.search_space(robust)]
    assert names[:6] == ["k_p", "k_v", "k_q", "k_omega", "k_f", "k_fgamma"]
    assert {"k_d1", "k_d2", "accel_noise", "dist_noise"} <= set(names)
    assert "attitude_lead" not in names  # paper plant: no inner loop to lead
    paper = [p.name for p in T.search_space(load_config("paper_sim").config)]
    assert "accel_noise" not in paper  # its prefilter is off
    rigid = load_config("px4_mocap", vehicle_preset="px4-sih").config
    rn = [p.name for p in T.search_space(rigid)]
    assert "attitude_lead" in rn and "velocity_cutoff_hz" in rn
    for p in T.search_space(robust):
        assert p.low < p.high
        if p.name in PROOF:
            assert p.low > 1.09 * PROOF[p.name]  # 10 % inside Theorem 1's conditions
    assert [p.name for p in T.search_space(robust, ["k_q", "k_p"])] == ["k_p", "k_q"]
    with pytest.raises(ValueError, match="attitude_lead"):
        T.search_space(robust, ["attitude_lead"])
    with pytest.raises(ValueError, match="proposed or no-do"):
        T.search_space(load_config("robust", ["controller.type=quad"]).config)


def test_start_point_is_the_profile_clipped_and_applied() -> None:
    cfg = load_config("robust", ["controller.gains.k_v=1.5"]).config
    space = T.search_space(cfg)
    start = T.start_point(cfg, space)
    assert start["k_p"] == 1.38 and start["k_v"] == 2.2  # 1.5 is below the searched bound
    c2 = T.apply_params(cfg, {"k_p": 2.5, "dist_noise": 3.0}, space)
    assert c2.controller.gains.k_p == 2.5 and c2.controller.prefilter.dist_noise == 3.0
    assert c2.controller.gains.k_q == cfg.controller.gains.k_q


def test_score_penalises_failures_and_aborts() -> None:
    cfg = short_cfg()
    ok = {"rmse_steady_m": 0.05, "failed": False, "reasons": [], "slack": False,
          "saturated_fraction": 0.0, "max_tilt_deg": 20.0}  # fmt: skip
    runs = [dict(ok, rmse_steady_m=0.01 * (i + 1)) for i in range(10)]
    s = T.score(runs, cfg)
    assert s["failures"] == 0
    assert s["objective"] == pytest.approx(summarize(runs)["p95_rmse_steady_m"])
    assert s["objective"] == pytest.approx(0.0955)  # numpy's linear p95 of 0.01..0.10
    tilted = runs[:9] + [dict(ok, rmse_steady_m=0.10, max_tilt_deg=61.0)]  # abort at 60 deg
    s = T.score(tilted, cfg)
    assert s["failures"] == 1 and s["failure_reasons"]["abort"] == 1
    assert s["objective"] == pytest.approx(0.0955 + T.FAILURE_PENALTY_M)
    dead = [dict(ok, rmse_steady_m=math.nan, failed=True, reasons=["diverged"])] * 3
    # no finite run: the p95 term is the cap (fail_rmse), each failure 1 m
    assert T.score(dead, cfg)["objective"] == pytest.approx(0.2 + 3.0)


def test_one_more_failure_always_costs_more_than_any_p95_gain() -> None:
    """Uncapped, a search on ArduPilot's deployment preferred 8 failures of 16 at p95 0.35 m to
    6 at 0.91 m: the p95 of a batch with failures is the failures' RMSE."""
    cfg = short_cfg()
    ok = {"rmse_steady_m": 0.05, "failed": False, "reasons": [], "slack": False,
          "saturated_fraction": 0.0, "max_tilt_deg": 20.0}  # fmt: skip
    bad = dict(ok, failed=True, reasons=["rmse"])
    six = [ok] * 10 + [dict(bad, rmse_steady_m=0.9 + 0.01 * i) for i in range(6)]
    eight = [ok] * 8 + [dict(bad, rmse_steady_m=0.21 + 0.01 * i) for i in range(8)]
    for target in (None, 0.12, 0.03):
        a, b = T.score(six, cfg, 0.2, target), T.score(eight, cfg, 0.2, target)
        assert (a["failures"], b["failures"]) == (6, 8)
        assert b["p95_rmse_steady_m"] < a["p95_rmse_steady_m"]  # reported uncapped
        assert a["objective"] < b["objective"], target
    assert T.failure_cost(0.2, 0.12) == pytest.approx(0.2 / 0.12)
    assert T.failure_cost(0.2, None) == T.FAILURE_PENALTY_M
    # no failure: the p95 over its target, as before
    assert T.score([ok] * 16, cfg, 0.2, 0.1)["objective"] == pytest.approx(0.5)


def test_nominal_score_counts_recovery_not_slack() -> None:
    cfg = short_cfg()
    base = {"rmse_steady_m": 0.05, "failed": False, "reasons": [], "max_tilt_deg": 20.0}
    assert T.nominal_score(base, cfg, 0.1)["objective"] == pytest.approx(0.5)
    # slack-gust slackens the cable by design: recovered, it is its RMSE alone
    slack = dict(base, failed=True, reasons=["slack"])
    assert T.nominal_score(slack, cfg, 0.1)["objective"] == pytest.approx(0.5)
    lost = dict(base, rmse_steady_m=0.9, failed=True, reasons=["rmse", "slack"])
    # 0.9 m over 0.1, + one failure: at least the cap over the target, 0.2 / 0.1
    assert T.nominal_score(lost, cfg, 0.1)["objective"] == pytest.approx(9.0 + 2.0)
    tilted = dict(base, max_tilt_deg=65.0)
    assert T.nominal_score(tilted, cfg, 0.1)["failed"]


def test_objective_equals_a_direct_montecarlo_batch() -> None:
    cfg = short_cfg()
    space = T.search_space(cfg)
    params = {"k_p": 1.9, "k_v": 4.0, "k_q": 3.5}
    ev = T.evaluate({"circle-noise": cfg}, params, space, runs=4, seed=7)
    direct_cfg = load_config("robust", [f"controller.gains.{k}={v}" for k, v in params.items()])
    direct = run_montecarlo(
        with_scenario(direct_cfg.config, "circle-noise", SHORT), 4, seed=7, progress=False
    )
    s = summarize(direct)
    tilt = [r["max_tilt_deg"] >= 60.0 for r in direct]
    failures = sum(r["failed"] or a for r, a in zip(direct, tilt))
    assert ev["scenarios"]["circle-noise"]["failures"] == failures
    assert ev["objective"] == pytest.approx(s["p95_rmse_steady_m"] + failures, rel=1e-12)
    assert 0.0 < s["p95_rmse_steady_m"] < 1.0
    # Two scenarios: the worse one is the objective.
    ev2 = T.evaluate(
        {"circle-noise": cfg, "hover": short_cfg(scenario="hover")}, params, space, runs=4, seed=7
    )
    per = ev2["scenarios"]
    assert per["circle-noise"]["objective"] == pytest.approx(ev["objective"], rel=1e-12)
    assert ev2["objective"] == max(v["objective"] for v in per.values())


def test_tuned_yaml_replaces_in_place_or_rewrites() -> None:
    src = "# top comment\nc:\n  g: {a: 1.0, b: 2.0}  # why\n  h: 3\n"
    out = T.tuned_yaml(src, {"c.g.b": 2.123456, "c.h": 4.0}, ["prov"])
    assert out == "# prov\n#\n# top comment\nc:\n  g: {a: 1.0, b: 2.123}  # why\n  h: 4.0\n"
    out = T.tuned_yaml(src, {"c.k": 5.0}, ["prov"])
    assert "comments dropped" in out and "k: 5.0" in out and "why" not in out


def _tune(tmp_path, trials: int, study: str = "s", extra: list[str] | None = None) -> int:  # noqa: ANN001
    argv = ["tune", "--config", "robust", "--scenario", "circle-noise", "--trials", str(trials),
            "--runs", "3", "--seed", "1", "--storage", f"sqlite:///{tmp_path / 't.db'}",
            "--study", study, "--out", str(tmp_path / "tuned.yaml"), "--params", "k_p,k_v,k_q",
            "--no-progress", "--json"]  # fmt: skip
    for s in SHORT:
        argv += ["--set", s]
    return cli(argv + (extra or []))


def test_tune_resumes_its_study_and_writes_a_valid_yaml(tmp_path, capsys) -> None:
    import optuna

    storage = f"sqlite:///{tmp_path / 't.db'}"
    assert _tune(tmp_path, 3) == 0
    first = json.loads(capsys.readouterr().out)
    study = optuna.load_study(study_name="s", storage=storage)
    assert len(study.trials) == 3 and first["trials"] == 3
    # Trial 0 is the input profile itself.
    assert study.trials[0].params == {"k_p": 1.38, "k_v": 3.45, "k_q": 3.0}
    assert first["start_value"] == study.trials[0].value
    assert first["best_value"] == min(t.value for t in study.trials)

    assert _tune(tmp_path, 2) == 0
    second = json.loads(capsys.readouterr().out)
    study = optuna.load_study(study_name="s", storage=storage)
    assert len(study.trials) == 5 and second["new_trials"] == 2
    assert second["best_value"] <= first["best_value"]
    assert second["best_value"] == min(t.value for t in study.trials)
    assert study.trials[first["best_trial"]].value == first["best_value"]  # kept

    out = tmp_path / "tuned.yaml"
    text = out.read_text()
    assert text.startswith("# Tuned by `companion tune`")
    assert "command: companion tune --config robust" in text and "--seed 1" in text
    assert f"best: {second['best_value']:.4g} (trial {second['best_trial']} of 5" in text
    assert "Robust profile on the paper's vehicle" in text  # the input's comments are kept
    tuned = load_config(out).config
    best = second["best"]
    g = tuned.controller.gains
    assert (g.k_p, g.k_v, g.k_q) == (best["k_p"], best["k_v"], best["k_q"])
    assert g.k_omega == 20.0  # not searched: the input's
    assert cli(["check-config", str(out)]) == 0
    assert "ok:" in capsys.readouterr().out
    assert (tmp_path / "tuned.png").stat().st_size > 5000

    # The tuned file's objective is the study's best (same samples, same seeds).
    ev = T.evaluate(
        {"circle-noise": with_scenario(tuned, "circle-noise", SHORT)}, {}, [], runs=3, seed=1
    )
    assert ev["objective"] == pytest.approx(second["best_value"], rel=1e-12)

    # Another setup under the same study name is refused.
    assert _tune(tmp_path, 1, extra=["--runs", "4"]) == 2
    assert "another setup" in capsys.readouterr().err


def test_tune_cmaes_sampler(tmp_path, capsys) -> None:
    pytest.importorskip("cmaes")
    assert _tune(tmp_path, 3, study="c", extra=["--sampler", "cmaes"]) == 0
    import optuna

    out = json.loads(capsys.readouterr().out)
    assert out["trials"] == 3
    study = optuna.load_study(study_name="c", storage=f"sqlite:///{tmp_path / 't.db'}")
    for t in study.trials[1:]:  # CMA-ES proposals, inside the bounds, not the start
        assert t.params != study.trials[0].params
        assert 0.55 <= t.params["k_p"] <= 5.0 and 2.2 <= t.params["k_q"] <= 15.0


def test_candidates_in_one_batch_score_as_each_alone() -> None:
    """evaluate_many (one batch per scenario, the nominal circle inside the circle-noise batch)
    gives every candidate the objective evaluate gives it alone; targets divide the terms."""
    cfg = short_cfg()
    nominal = {"circle": short_cfg(scenario="circle")}
    space = T.search_space(cfg)
    start = T.start_point(cfg, space)
    cands = [start, dict(start, k_q=5.0, dist_noise=4.0, k_d1=9.0)]
    tg = T.Targets(p95=0.1, nominal=(("circle", 0.03),))
    many = T.evaluate_many(
        {"circle-noise": cfg}, cands, space, 3, seed=2, targets=tg, nominal_cfgs=nominal
    )
    for c, m in zip(cands, many):
        one = T.evaluate(
            {"circle-noise": cfg}, c, space, 3, seed=2, targets=tg, nominal_cfgs=nominal
        )
        assert m["objective"] == one["objective"]
        sc, nom = m["scenarios"]["circle-noise"], m["nominal"]["circle"]
        assert sc["objective"] == pytest.approx(
            min(sc["p95_rmse_steady_m"], 0.2) / 0.1 + T.failure_cost(0.2, 0.1) * sc["failures"],
            rel=1e-12,
        )
        assert nom["objective"] == pytest.approx(nom["rmse_steady_m"] / 0.03 + nom["failed"])
        assert m["objective"] == max(sc["objective"], nom["objective"])
    assert many[0]["objective"] != many[1]["objective"]
    # The nominal run is the scalar engine's noise-free circle with the candidate's values.
    from companion.sim.metrics import compute_metrics
    from companion.sim.offline import simulate

    c1 = T.apply_params(nominal["circle"], cands[1], space)
    m = compute_metrics(simulate(c1, seed=2), steady_after=c1.scenario.steady_after)
    assert many[1]["nominal"]["circle"]["rmse_steady_m"] == m["rmse_steady_m"]


def test_tune_batches_trials_with_targets_in_the_provenance(tmp_path, capsys) -> None:
    import optuna

    extra = ["--batch", "3", "--target-p95", "0.1", "--nominal", "circle=0.03"]
    assert _tune(tmp_path, 5, study="b", extra=extra) == 0
    out = json.loads(capsys.readouterr().out)
    study = optuna.load_study(study_name="b", storage=f"sqlite:///{tmp_path / 't.db'}")
    assert len(study.trials) == 5  # batches of 3 and 2
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    nom = out["nominal"]["circle"]
    assert nom["target_m"] == 0.03 and out["best_value"] >= nom["rmse_steady_m"] / 0.03
    text = (tmp_path / "tuned.yaml").read_text()
    assert "/ 0.1 m, circle's nominal steady RMSE / 0.03 m" in text
    assert "circle nominal (no model error): steady RMSE" in text
    for bad in (["--nominal", "circle"], ["--nominal", "circle=-1"], ["--target-p95", "0"],
                ["--batch", "0"]):  # fmt: skip
        assert _tune(tmp_path, 1, study="x", extra=bad) == 2
        assert "error:" in capsys.readouterr().err


def test_scalar_engine_jobs_fly_their_own_values() -> None:
    """Where the batched engine does not run (rigid body, mocap), jobs carry their values to
    the scalar engine: the same results as a config carrying them."""
    from companion.sim.montecarlo import Job, draw_samples, run_jobs

    cfg = short_cfg()
    jobs = [Job(s, (("controller.gains.k_q", 4.5),), 0.0) for s in draw_samples(2, 5)]
    got = run_jobs(cfg, jobs, engine="scalar")
    sets = ["controller.gains.k_q=4.5", "scenario.noise.sigma_p=0", "scenario.noise.sigma_v=0"]
    want = run_montecarlo(
        with_scenario(load_config("robust", sets[:1]).config, "circle-noise", SHORT + sets[1:]),
        2, seed=5, progress=False, engine="scalar",
    )  # fmt: skip
    assert [r["rmse_steady_m"] for r in got] == [r["rmse_steady_m"] for r in want]
    plain = run_jobs(cfg, [Job(s) for s in draw_samples(2, 5)], engine="scalar")
    assert plain[0]["rmse_steady_m"] != got[0]["rmse_steady_m"]


def test_tune_a_deployment_profile_on_its_vehicle_preset(tmp_path, capsys) -> None:
    """px4_mocap leaves vehicle.quad_mass to the vehicle: the search flies it with the preset's,
    and the tuned file is checked the same way (it used to be refused after the whole search)."""
    out = tmp_path / "px4_tuned.yaml"
    argv = ["tune", "--config", "px4_mocap", "--vehicle-preset", "px4-sih", "--scenario",
            "circle-noise", "--trials", "2", "--batch", "2", "--runs", "1", "--params", "k_p",
            "--storage", f"sqlite:///{tmp_path / 't.db'}", "--study", "p", "--out", str(out),
            "--no-progress", "--json", "--set", "scenario.duration=1.5",
            "--set", "scenario.steady_after=0.5"]  # fmt: skip
    assert cli(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["trials"] == 2
    tuned = load_config(out, vehicle_preset="px4-sih").config
    assert tuned.controller.gains.k_p == d["best"]["k_p"]
    assert tuned.plant.model == "rigid-body"
