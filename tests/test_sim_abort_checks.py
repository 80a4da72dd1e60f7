"""The runtime supervisor's abort checks on simulated runs (issue 18, item 4): ``sim``,
``montecarlo`` and ``tune`` say when ``companion run`` would have handed a run back."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.cli import main as cli
from companion.config import load_config
from companion.runtime.supervisor import Supervisor
from companion.sim import abort_checks as A
from companion.sim.montecarlo import _outcome, draw_samples, run_montecarlo, summarize
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario

SHORT = ["scenario.duration=6", "scenario.steady_after=3"]


def _sim_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    assert cli(["sim", "--json", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_sim_reports_the_hand_back_of_a_long_cable_on_px4_mocap(capsys) -> None:  # noqa: ANN001
    # The case: a 1.5 m cable on the px4_mocap deployment tracks 1 m+ off, which the
    # supervisor's 1 m bound (track_err_max_m, for track_err_hold_s) hands back.
    m = _sim_json(["--config", "px4_mocap", "--vehicle-preset", "px4-sih", "--scenario",
                   "circle", "--set", "plant.cable_length=1.5"], capsys)  # fmt: skip
    assert m["diverged"] is False and m["rmse_steady_m"] > 1.0
    wa = m["would_abort"]
    assert wa["check"] == "tracking_error" and "> 1.0 m" in wa["reason"]
    assert 0.2 <= wa["t_s"] < 5.0
    # The text report says so too.
    assert cli(["sim", "--config", "px4_mocap", "--vehicle-preset", "px4-sih", "--scenario",
                "circle", "--set", "plant.cable_length=1.5", "--duration", "4"]) == 0  # fmt: skip
    assert "would_abort: companion run would hand this run back at t = " in capsys.readouterr().out
    # The shipped cable flies the same circle without a hand-back.
    m = _sim_json(["--config", "px4_mocap", "--vehicle-preset", "px4-sih", "--scenario",
                   "circle"], capsys)  # fmt: skip
    assert m["would_abort"] is None


def test_a_start_the_runtime_would_not_engage_from_leaves_that_check_out(capsys) -> None:  # noqa: ANN001
    # The paper's hover case starts with the load on the floor (z = 0): the floor check reads
    # "wait" there, so it cannot hand the run back; the 3 m step without a blend still does.
    m = _sim_json(["--config", "robust", "--scenario", "hover"], capsys)
    assert any(n.startswith("floor_margin check not applied") for n in m["notes"])
    assert m["would_abort"]["check"] == "tracking_error"
    assert m["would_abort"]["t_s"] == pytest.approx(0.21, abs=0.011)
    # With the engage blend of the tuned profile the same step is flown without a hand-back.
    m = _sim_json(["--config", "robust_tuned", "--scenario", "hover"], capsys)
    assert m["would_abort"] is None


def test_the_verdict_is_the_supervisor_s_own(monkeypatch) -> None:  # noqa: ANN001
    """The monitor drives the runtime's Supervisor: a stricter supervisor config, a verdict."""
    cfg = with_scenario(load_config("robust").config, "circle-noise", SHORT)
    calls = {"assess": 0, "record": 0}
    assess, record = Supervisor.assess, Supervisor.record_command

    def spy_assess(self, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls["assess"] += 1
        return assess(self, *a, **k)

    def spy_record(self, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls["record"] += 1
        return record(self, *a, **k)

    monkeypatch.setattr(Supervisor, "assess", spy_assess)
    monkeypatch.setattr(Supervisor, "record_command", spy_record)
    mon = A.AbortMonitor(cfg)
    res = simulate(cfg, seed=3, monitor=mon)
    n = len(res.record.t)
    assert mon.verdict is None and calls["record"] == n and calls["assess"] == n  # 1 at start
    strict = cfg.model_copy(deep=True)
    strict.supervisor.swing_max_deg = 2.0
    mon = A.AbortMonitor(strict)
    simulate(strict, seed=3, monitor=mon)
    assert mon.verdict is not None and mon.verdict.check == "swing"
    assert "cable swing" in mon.verdict.reason and mon.verdict.t > strict.supervisor.swing_hold_s


def test_batched_and_scalar_engines_give_the_same_verdict_per_run() -> None:
    cfg = with_scenario(
        load_config("robust", ["supervisor.track_err_max_m=0.3"]).config, "circle-noise", SHORT
    )
    st: dict = {}
    b = run_montecarlo(cfg, 8, seed=0, progress=False, engine="batched", stats=st)
    s = run_montecarlo(cfg, 8, seed=0, progress=False, engine="scalar")
    assert st["engine"] == "batched"
    verdicts = [r["would_abort"] for r in b]
    assert verdicts == [r["would_abort"] for r in s]
    assert 0 < sum(v is not None for v in verdicts) < 8  # some handed back, some not
    for r in b:
        assert ("would_abort" in r["reasons"]) == (r["would_abort"] is not None)
        assert r["failed"] or r["would_abort"] is None
    summ = summarize(b)
    n = sum(v is not None for v in verdicts)
    assert summ["failure_reasons"]["would_abort"] == n and summ["failures"] >= n
    assert summ["would_abort_checks"] == {"tracking_error": n}


def test_the_batched_screen_clears_healthy_runs_without_the_scalar_engine() -> None:
    cfg = with_scenario(load_config("robust").config, "circle-noise", SHORT)
    st: dict = {}
    res = run_montecarlo(cfg, 8, seed=0, progress=False, engine="batched", stats=st)
    assert all(r["would_abort"] is None for r in res)
    assert st["scalar_reruns"] <= 2  # healthy runs are not flown twice


def test_screen_flags_every_run_the_supervisor_hands_back() -> None:
    """The screen is a necessary condition: on a sweep of supervisor bounds every run with a
    scalar verdict was flagged by the batched engine's screen."""
    from companion.sim.batched import simulate_batch
    from companion.sim.montecarlo import FACTORS

    ss = draw_samples(6, 2)
    checks: set[str] = set()
    fac = {k: np.array([getattr(s, k) for s in ss]) for k in FACTORS}
    for config, sets, scen in (
        ("robust", ["supervisor.swing_max_deg=8"], []),
        ("robust_tuned", ["supervisor.saturation_fraction=0.2"], []),
        ("paper_sim", [], []),  # the proposed controller on case 3 (tracking, vertical speed)
        (
            "robust",
            [
                "supervisor.track_growth_s=1",
                "supervisor.track_growth_block_s=0.5",
                "supervisor.track_growth_floor_m=0.05",
                "supervisor.track_growth_ratio=1.05",
                "supervisor.track_err_max_m=null",
            ],
            [],
        ),  # fmt: skip
        ("robust", [], ["scenario.reference.climb_rate=-0.25"]),  # descends onto the floor
    ):
        cfg = with_scenario(load_config(config, sets).config, "circle-noise", [*SHORT, *scen])
        flagged = simulate_batch(cfg, [s.seed for s in ss], fac).maybe_abort
        hits = 0
        for i, smp in enumerate(ss):
            from companion.sim.montecarlo import apply_sample

            c = apply_sample(cfg, smp)
            mon = A.AbortMonitor(c)
            simulate(c, seed=smp.seed, monitor=mon)
            if mon.verdict is not None:
                hits += 1
                checks.add(mon.verdict.check)
                assert flagged[i], (sets, i, mon.verdict)
        assert hits > 0, (config, sets, scen)  # the sweep makes the check fire
    assert {"swing", "saturation", "tracking_growth", "floor_margin"} <= checks, checks


def test_a_would_abort_run_is_a_failure_for_montecarlo_and_tune() -> None:
    from companion.sim import tune as T

    s = draw_samples(1, 0)[0]
    ok = {"rmse_steady_m": 0.05, "diverged": False, "slack": False, "saturated_fraction": 0.0}
    wa = {"check": "swing", "t_s": 2.0, "reason": "cable swing 50 deg > 45 deg for 0.20 s"}
    good, bad = _outcome(s, dict(ok), 0.2), _outcome(s, dict(ok, would_abort=wa), 0.2)
    assert not good["failed"] and bad["failed"] and bad["reasons"] == ["would_abort"]
    cfg = load_config("robust").config
    assert T.score([bad], cfg)["failures"] == 1 and T.score([good], cfg)["failures"] == 0
