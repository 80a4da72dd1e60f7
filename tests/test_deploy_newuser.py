"""What a new user hits first (issue 12 items 1-4, 6): replay of a real demo log with the config it
flew, placeholder vehicle values refused, one-line errors with exit 2, warnings only where the
user can act, and documented commands that parse."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


# -- 1. replay round trip on a real demo flight ---------------------------------------------------


def test_replay_of_a_demo_log_with_its_recorded_config_reproduces_the_commands(tmp_path):
    demo = _cli("demo", "--json", "--no-plot", "--out", str(tmp_path), "--duration", "6",
                timeout=120)  # fmt: skip
    assert demo.returncode == 0, demo.stderr[-2000:]
    log = Path(json.loads(demo.stdout.strip().splitlines()[-1])["log_path"])
    flown = log.with_name(log.name + ".config.yaml")
    assert flown.exists()
    for extra in ([], ["--config", str(flown)]):
        res = _cli("replay", str(log), "--json", *extra)
        assert res.returncode == 0, res.stderr
        rep = json.loads(res.stdout)
        assert rep["attitude_logged"] is True
        assert rep["replayed"] > 400
        assert rep["reference"] == "mission"
        assert rep["F"]["rms"] < 0.01 and rep["thrust_n"]["rms"] < 0.01
        assert rep["tilt_deg"]["rms"] < 0.1 and rep["tilt_deg"]["max"] < 0.5
    # A gain change on top of the flown config shows up as a difference.
    res = _cli("replay", str(log), "--json", "--set", "controller.gains.k_p=4.0")
    assert json.loads(res.stdout)["F"]["rms"] > 0.05


def _main(argv: list[str], capsys) -> tuple[int, str, str]:  # noqa: ANN001 - pytest fixture
    """``companion ARGV`` in this process: (exit code, stdout, stderr)."""
    from companion.cli import main

    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = int(exc.code or 0)
    out = capsys.readouterr()
    return rc, out.out, out.err


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    line = lines[0]
    assert "error:" in line
    for junk in ("validation error", "pydantic", "http", "['", "None", "Traceback", "usage:"):
        assert junk not in line, line
    return line


# -- 2. placeholder vehicle values: shipped unset, refused the same way by check-config and run ---


def test_deployments_ship_the_vehicle_mass_and_hover_throttle_unset():
    import yaml

    for name in ("px4_mocap", "ardupilot_mocap"):
        data = yaml.safe_load((ROOT / "configs" / f"{name}.yaml").read_text())
        assert data["vehicle"]["quad_mass"] is None
        assert data["thrust_model"]["hover_throttle"] is None


def test_check_config_and_run_refuse_the_shipped_deployment_with_the_same_line(capsys, tmp_path):
    for name in ("px4_mocap", "ardupilot_mocap"):
        rc, out, err = _main(["check-config", name], capsys)
        assert rc == 2 and "ok:" not in out
        line = _one_error_line(err)
        assert f"{name}.yaml: not set: vehicle.quad_mass (line " in line
        assert "--vehicle-preset px4-sih" in line
        rc, _, err_run = _main(["run", "--config", name, "--dry-run", "--duration", "1",
                                "--log", str(tmp_path / "x.csv")], capsys)  # fmt: skip
        assert rc == 2 and _one_error_line(err_run) == line
        assert not (tmp_path / "x.csv").exists()
        # Filled in, both accept it.
        rc, out, _ = _main(["check-config", name, "--set", "vehicle.quad_mass=1.4"], capsys)
        assert rc == 0 and out.startswith("ok:")


def test_every_unset_vehicle_value_is_listed_at_once(capsys, tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text("vehicle:\n  quad_mass: null\nlimits:\n  thrust_max: 20.0\n")
    rc, _, err = _main(["check-config", str(p)], capsys)
    line = _one_error_line(err)
    assert rc == 2
    assert (
        f"{p}: not set: vehicle.quad_mass (line 2), vehicle.load_mass, vehicle.cable_length: "
        "measure them" in line
    )
    rc, _, err_run = _main(["run", "--config", str(p), "--dry-run"], capsys)
    assert rc == 2 and _one_error_line(err_run) == line
    # Other problems too, each on its own line, after the unset keys.
    p.write_text("vehicle:\n  quad_mass: null\nmocap:\n  bogus: 1\n")
    rc, _, err = _main(["check-config", str(p)], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 2
    assert "not set: vehicle.quad_mass (line 2), vehicle.load_mass" in lines[0]
    assert f"{p}:4: mocap.bogus: unknown key" in lines[1]


def test_the_offline_tools_need_the_vehicle_too_or_a_preset(capsys):
    rc, _, err = _main(["sim", "--config", "px4_mocap", "--scenario", "circle"], capsys)
    assert rc == 2 and "not set: vehicle.quad_mass" in _one_error_line(err)
    rc, out, err = _main(["sim", "--config", "px4_mocap", "--vehicle-preset", "px4-sih",
                          "--scenario", "circle", "--duration", "3", "--json"], capsys)  # fmt: skip
    assert rc == 0, err
    m = json.loads(out)
    assert m["rmse_m"] < 0.3 and not m["diverged"]
    assert "warning:" not in err


# -- 3. one clear line, exit 2, on every subcommand ------------------------------------------------


def test_bad_arguments_are_one_line_with_exit_2(capsys, tmp_path):
    cases = [
        (["demo", "--duration", "-1"], "--duration"),
        (["sim", "--duration", "-1"], "--duration"),
        (["run", "--config", "px4_mocap", "--duration", "-1"], "--duration"),
        (["vehicle", "--speed", "-1"], "--speed"),
        (["montecarlo", "--runs", "0"], "--runs"),
        (["montecarlo", "--workers", "x"], "--workers"),
        (["check-config", str(tmp_path / "nope.yaml")], "nope.yaml"),
        (["replay", str(tmp_path / "nope.csv")], "nope.csv"),
        (["plot", str(tmp_path / "nope.csv"), "--out", str(tmp_path)], "nope.csv"),
        (["sim", "--set", "scenario.duration=-1"], "--set: scenario.duration"),
        (["sim", "--bogus"], "--bogus"),
        (["demo", "--config", "px4_mocap"], "not set: vehicle.quad_mass"),
    ]
    for argv, named in cases:
        rc, _, err = _main(argv, capsys)
        assert rc == 2, (argv, err)
        assert named in _one_error_line(err), (argv, err)


def test_yaml_syntax_errors_name_the_line_of_the_mistake(capsys, tmp_path):
    cases = {
        "vehicle:\n  quad_mass 1.0\n  load_mass: 0.05\n": 2,  # key without ':'
        "vehicle:\n  quad_mass: 1.0\n  load_mass: [0.05\n  cable_length: 0.4\n": 3,  # unclosed [
        "vehicle:\n  quad_mass: 1.0\n  cable_length 0.4\n": 3,  # last key without ':'
        'mission:\n  reference:\n    kind: "circle\n  duration: 3\n': 3,  # unclosed quote
        "vehicle:\n  quad_mass: 1.0\n load_mass: 0.05\n": 3,  # indentation
    }
    for i, (text, line) in enumerate(cases.items()):
        p = tmp_path / f"bad{i}.yaml"
        p.write_text(text)
        for argv in (["check-config", str(p)], ["sim", "--config", str(p)],
                     ["run", "--config", str(p)]):  # fmt: skip
            rc, _, err = _main(argv, capsys)
            assert rc == 2
            assert f"{p}:{line}: not valid YAML" in _one_error_line(err), (text, err)


# -- 4. warnings the user can act on; the paper's own settings are notes ---------------------------


def test_the_papers_own_settings_do_not_warn_on_every_run(capsys):
    for name in ("paper_sim", "paper_experiment", "robust"):
        rc, _, err = _main(["sim", "--config", name, "--duration", "1"], capsys)
        assert rc == 0 and "warning" not in err, (name, err)
    rc, _, err = _main(["sim", "--config", "paper_sim", "--duration", "1", "--verbose"], capsys)
    assert "note: " in err and "k_v: 1.5 misses the proof's sufficient condition" in err
    rc, out, _ = _main(["check-config", "paper_sim"], capsys)
    assert "sufficient condition" not in out and "1 note(s): --verbose shows them" in out
    # check-config still warns about what a flight would hit (tilt limit above the abort).
    assert "warning:" in out and "tilt_abort_deg" in out
    rc, out, _ = _main(["check-config", "paper_sim", "-v"], capsys)
    assert "note: " in out and "k_v: 1.5" in out


def test_deployments_and_the_demo_configs_have_no_standing_warnings():
    from companion.commands.demo import DEFAULT_PRESETS, deployment_sections
    from companion.config import load_for_flight

    for ap, preset in DEFAULT_PRESETS.items():
        sets = [*deployment_sections(ap), f"mavlink.autopilot={ap}"]
        assert load_for_flight("demo", sets, preset).warnings == []
        dep = "px4_mocap" if ap == "px4" else "ardupilot_mocap"
        assert load_for_flight(dep, [], preset).warnings == []
        assert load_for_flight(dep, ["vehicle.quad_mass=1.2"]).warnings == []


def test_actionable_warnings_still_print(capsys):
    rc, _, err = _main(["sim", "--config", "paper_sim", "--duration", "1",
                        "--set", "limits.thrust_max=2.0"], capsys)  # fmt: skip
    assert "warning: --set: limits.thrust_max: 2.0 N cannot lift the configured mass" in err


# -- 6. documented commands parse ------------------------------------------------------------------


def test_montecarlo_help_shows_percent_signs_once(capsys):
    rc, out, _ = _main(["montecarlo", "--help"], capsys)
    assert rc == 0 and "+-30 % model errors" in out and "%%" not in out


def test_robust_results_model_error_rows_paste_as_arguments():
    import re
    import shlex

    import pytest
    import yaml

    from companion.cli import build_parser
    from companion.config import load_config
    from companion.sim.scenarios import with_scenario

    text = (ROOT / "docs" / "robust_results.md").read_text()
    table = text[text.index("| case (circle) | ARGUMENTS |") :].split("\n\n", 1)[0]
    cells = re.findall(r"^\| [^|]+ \| `([^`]+)` \|", table, re.M)
    assert len(cells) == 15
    for cell in cells:
        for profile in ("paper_sim", "robust"):
            argv = ["sim", "--config", profile, "--scenario", "circle", *shlex.split(cell)]
            args = build_parser(argv).parse_args(argv)
            loaded = load_config(args.config, [s for s in args.set if not s.startswith("scenario")])
            cfg = with_scenario(loaded.config, args.scenario, args.set)
            for s in args.set:
                key, value = s.split("=", 1)
                node = cfg
                for part in key.split("."):
                    node = getattr(node, part)
                want = yaml.safe_load(value)  # the pasted value reached the config
                got = list(node) if isinstance(want, list) else node
                assert got == pytest.approx(want), (s, node)


def test_readme_command_table_matches_each_help():
    import argparse
    import re

    from companion.cli import COMMANDS, build_parser

    text = (ROOT / "README.md").read_text()
    table = text[text.index("| command | what it does |") :].split("\n\n", 1)[0]
    usages = re.findall(
        r"`(companion [^`]+)`", "\n".join(r.split(" | ")[0] for r in table.splitlines()[2:])
    )
    assert {u.split()[1] for u in usages} == set(COMMANDS)
    for usage in usages:
        words = usage.replace("\\|", "|").split()
        cmd = words[1]
        sub = next(
            a for a in build_parser([cmd])._actions if isinstance(a, argparse._SubParsersAction)
        ).choices[cmd]
        flags = {o: a for a in sub._actions for o in a.option_strings}
        depth, optional_shown, plain_shown = 0, set(), set()
        for w in words[2:]:
            depth += w.count("[")
            flag = w.strip("[]")
            if flag.startswith("-"):
                assert flag in flags, (usage, flag)
                (optional_shown if depth else plain_shown).add(flag)
            depth -= w.count("]")
        required = {o for o, a in flags.items() if a.required and o.startswith("--")}
        # Shown bare = required (`vehicle --firmware` / `--firmware-truth` name the mode of their
        # row).
        modes = {"--firmware", "--firmware-truth"}
        assert plain_shown - modes <= required, (usage, plain_shown - required)
        assert required <= plain_shown, (usage, required - plain_shown)
        assert not optional_shown & required, usage
