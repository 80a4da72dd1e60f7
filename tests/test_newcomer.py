"""What a newcomer still hit (issue 18): replay with a config that leaves the hover throttle to the
autopilot, tune without a storage, the README's commands."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    demo = _cli("demo", "--json", "--no-plot", "--out", str(out), "--duration", "6")
    assert demo.returncode == 0, demo.stderr[-2000:]
    return Path(json.loads(demo.stdout.strip().splitlines()[-1])["log_path"])


# -- item 1: replay with a config without thrust_model.hover_throttle ------------------------------


def test_replay_with_the_demo_config_takes_the_flown_hover_throttle(demo_log: Path) -> None:
    # The shipped demo config leaves the hover throttle to the autopilot; the demo flight flew
    # the px4-sih preset's 0.515 (recorded next to the log).
    res = _cli("replay", str(demo_log), "--config", "demo", "--json")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    rep = json.loads(res.stdout)
    assert rep["replayed"] > 400
    note = next(n for n in rep["notes"] if "hover_throttle" in n)
    assert "0.515" in note and "recorded config" in note
    # The same replay with the value given explicitly: the same commands.
    res2 = _cli("replay", str(demo_log), "--config", "demo", "--json",
                "--set", "thrust_model.hover_throttle=0.515")  # fmt: skip
    rep2 = json.loads(res2.stdout)
    assert rep2["throttle"] == rep["throttle"] and rep2["F"] == rep["F"]


def test_replay_without_a_recorded_config_reads_the_throttle_from_the_rows(
    demo_log: Path, tmp_path: Path
) -> None:
    from companion.commands.replay import flown_hover_throttle
    from companion.runtime.logread import read_flightlog

    bare = tmp_path / "bare.csv"
    shutil.copy(demo_log, bare)  # no bare.csv.config.yaml next to it
    # From the logged set points alone, whatever hover thrust the replay config assumes.
    for assumed in (1.0, 10.3, 40.0):
        assert flown_hover_throttle(read_flightlog(bare), assumed) == pytest.approx(0.515, 1e-3)
    res = _cli("replay", str(bare), "--config", "demo", "--json")
    assert res.returncode == 0, res.stderr[-2000:]
    note = next(n for n in json.loads(res.stdout)["notes"] if "hover_throttle" in n)
    assert "logged set points" in note


def test_replay_of_a_log_without_set_points_says_what_is_missing(
    demo_log: Path, tmp_path: Path
) -> None:
    head = tmp_path / "head.csv"
    head.write_text("".join(demo_log.read_text().splitlines(keepends=True)[:3]))
    res = _cli("replay", str(head), "--config", "demo")
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "thrust_model.hover_throttle" in lines[0]


# -- item 3: tune without --storage, --study or --out ----------------------------------------------


def test_tune_defaults_its_storage_and_study_and_resumes(tmp_path, monkeypatch, capsys) -> None:  # noqa: ANN001
    optuna = pytest.importorskip("optuna")
    from companion.cli import main as cli

    monkeypatch.chdir(tmp_path)
    argv = ["tune", "--config", "robust", "--trials", "2", "--runs", "2", "--params", "k_p",
            "--no-progress", "--json", "--set", "scenario.duration=2",
            "--set", "scenario.steady_after=1"]  # fmt: skip
    assert cli(argv) == 0
    out = capsys.readouterr()
    first = json.loads(out.out)
    assert "study 'robust-circle-noise' in sqlite:///out/tune/tune.db" in out.err
    assert "run the same command again to resume" in out.err
    assert first["study"] == "robust-circle-noise" and first["trials"] == 2
    assert Path(first["out"]) == Path("out/tune/robust-circle-noise.yaml")
    assert (tmp_path / "out/tune/robust-circle-noise.yaml").read_text().startswith("# Tuned")
    # The same command again resumes the same study.
    assert cli(argv) == 0
    second = json.loads(capsys.readouterr().out)
    assert first["new_trials"] == 2
    assert second["trials"] == 4 and second["new_trials"] == 2
    study = optuna.load_study(
        study_name="robust-circle-noise", storage=f"sqlite:///{tmp_path}/out/tune/tune.db"
    )
    assert len(study.trials) == 4


def test_default_study_names_the_config_and_scenarios() -> None:
    from companion.commands.tune import default_study

    assert default_study("robust", ["circle-noise"]) == "robust-circle-noise"
    assert (
        default_study("configs/my prof.yaml", ["circle", "x/hover.yaml"]) == "my_prof-circle-hover"
    )


# -- item 6: the README as a front page --------------------------------------------------------------


def test_readme_is_a_front_page_whose_links_resolve() -> None:
    import re

    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) < 250
    # The two quick-start commands, exactly.
    assert (
        "python -m pip install -e . && companion demo                         # fly the simulated"
        " vehicle (SITL-style, ~20 s)\n"
        "python -m pip install -e '.[test]' && python -m pytest -q            # the tests (what CI"
        " runs)\n"
    ) in text
    for section in ("## Quick start", "## The commands", "## Architecture", "## Headline numbers",
                    "## Flying real firmware"):  # fmt: skip
        assert section in text, section
    links = re.findall(r"\]\(([^)#]+)\)", text)
    assert len(links) >= 10
    for link in links:
        assert (ROOT / link).is_file(), link
    # What moved out is on a linked page.
    for page, what in (("docs/paper.md", "### Case 3: circle with noise"),
                       ("docs/robust_profile.md", "thrust gain"),
                       ("docs/tuning.md", "On a cluster"),
                       ("docs/performance.md", "python tools/bench.py --latency"),
                       ("docs/known_limits.md", "Vicon UDP layout")):  # fmt: skip
        assert page in links and what in (ROOT / page).read_text(), (page, what)


# -- item 9: what else a newcomer hit ----------------------------------------------------------------


def test_a_shortened_run_without_a_steady_window_is_a_clear_error(capsys) -> None:  # noqa: ANN001
    """``--set scenario.duration=3`` left the default steady window (t >= 5 s) empty: every run
    "failed" on an RMSE of nan. Now montecarlo and tune say so (exit 2); sim, which prints the
    full-run RMSE beside it, stays quiet (issue 12: warnings only where the user can act)."""
    from companion.cli import main as cli

    short = ["--no-progress", "--set", "scenario.duration=3"]
    assert cli(["montecarlo", "--runs", "2", *short]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scenario.steady_after 5 s" in err
    assert cli(["montecarlo", "--runs", "1", *short, "--set", "scenario.steady_after=1"]) == 0
    capsys.readouterr()
    assert cli(["tune", "--trials", "1", *short]) == 2
    assert "no steady window" in capsys.readouterr().err


def test_replay_takes_a_vehicle_preset_for_a_deployment_config(demo_log: Path) -> None:
    """The deployments leave vehicle.quad_mass to the vehicle: replaying a demo log with
    px4_mocap needs the preset the demo flew, as check-config and sim take it."""
    res = _cli("replay", str(demo_log), "--config", "px4_mocap")
    assert res.returncode == 2 and "vehicle.quad_mass" in res.stderr
    res = _cli("replay", str(demo_log), "--config", "px4_mocap", "--vehicle-preset", "px4-sih",
               "--json")  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    rep = json.loads(res.stdout)
    # The demo flew px4_mocap's controller on the px4-sih preset: the same commands.
    assert rep["replayed"] > 400 and rep["F"]["rms"] < 0.01
