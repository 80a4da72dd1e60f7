"""Flight-log tools and check-config warnings: ``companion plot`` draws the sim figures from a
real flight log; ``companion replay`` with the flown config reproduces the logged commands
(~0 difference) and with other gains reports a nonzero one; located warnings."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_deploy_helpers import (
    PX4_CONFIG,
    ROOT,
    NotifyListener,
    SwingingQslm,
    free_udp_port,
    start_app,
    stop_app,
)

from companion.commands.replay import replay
from companion.config import load_config
from companion.runtime.logread import LogFormatError, read_flightlog

FLOWN_SETS = ["mission.blend_s=1.0", "mission.prestream_s=1.0"]


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dry-run flight of px4_mocap.yaml (circle mission) over a swinging QSLM stream."""
    tmp = tmp_path_factory.mktemp("flight")
    port = free_udp_port()
    tx = SwingingQslm(port).start()
    args = ["--dry-run", "--mocap-listen", f"127.0.0.1:{port}", "--log", "f.csv"]
    for s in FLOWN_SETS:
        args += ["--set", s]
    listener = NotifyListener(tmp / "notify.sock")
    proc = start_app(tmp, PX4_CONFIG, args, env={"NOTIFY_SOCKET": str(listener.path)})
    try:
        # From READY (loop running, independent of the machine's start-up time): 1 s pre-stream,
        # then about 3.5 s engaged.
        assert listener.wait_for("READY=1", 15.0) is not None
        time.sleep(4.5)
    finally:
        rc, out, err = stop_app(proc)
        tx.stop()
        listener.close()
    assert rc == 0, err[-3000:]
    return tmp / "f.csv"


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )


def test_plot_draws_the_figures(flight_log: Path, tmp_path: Path) -> None:
    res = _cli("plot", str(flight_log), "--out", str(tmp_path / "fig"))
    assert res.returncode == 0, res.stderr
    names = {p.name for p in (tmp_path / "fig").glob("*.png")}
    assert names == {
        "path3d.png",
        "position_error.png",
        "velocity_error.png",
        "disturbances.png",
        "control.png",
    }
    assert all((tmp_path / "fig" / n).stat().st_size > 10_000 for n in names)
    events = read_flightlog(flight_log).events()
    labels = [e[1] for e in events]
    assert "ENGAGED" in labels and "PRESTREAM" in labels, labels
    assert f"{len(events)} event markers" in res.stdout


def test_replay_same_config_reproduces_the_log(flight_log: Path) -> None:
    rep = replay(str(flight_log), str(PX4_CONFIG), FLOWN_SETS).report
    print(
        f"same config: {rep.replayed} steps, F rms {rep.F.rms:.2e} max {rep.F.max:.2e} N, "
        f"thrust max {rep.thrust_n.max:.2e} N, tilt max {rep.tilt_deg.max:.2e} deg"
    )
    assert rep.replayed > 200 and rep.engagements == 1 and rep.reference == "mission"
    assert rep.reference_mismatch_m is not None and rep.reference_mismatch_m < 1e-4
    # The log keeps 6 significant digits; the flown thrust is ~10 N.
    assert rep.F.max < 1e-3 and rep.thrust_n.max < 1e-3 and rep.tilt_deg.max < 1e-2


def test_replay_other_gains_differ(flight_log: Path) -> None:
    res = _cli(
        "replay",
        str(flight_log),
        "--config",
        str(PX4_CONFIG),
        *[a for s in FLOWN_SETS for a in ("--set", s)],
        "--set",
        "controller.gains.k_p=1.2",
        "--set",
        "controller.gains.k_v=2.5",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    print(f"other gains: F rms {rep['F']['rms']:.3f} max {rep['F']['max']:.3f} N")
    assert rep["F"]["rms"] > 0.05 and rep["tilt_deg"]["max"] > 0.5


def test_replay_with_another_mission_uses_the_logged_reference(flight_log: Path) -> None:
    rep = replay(str(flight_log), str(PX4_CONFIG), [*FLOWN_SETS, "mission.reference.radius=0.5"])
    rep = rep.report
    assert rep.reference == "logged" and rep.reference_mismatch_m > 1e-2
    # Same gains: only the numerical acceleration differs from the flown reference.
    assert rep.F.rms < 0.05


def test_reader_rejects_non_logs(tmp_path: Path) -> None:
    p = tmp_path / "x.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(LogFormatError, match=r"x.csv:1: not a flight log"):
        read_flightlog(p)
    res = _cli("replay", str(p), "--config", str(PX4_CONFIG))
    assert res.returncode == 2 and "not a flight log" in res.stderr


# -- check-config warnings -----------------------------------------------------------------------
def _warnings(tmp_path: Path, text: str) -> list[str]:
    p = tmp_path / "w.yaml"
    p.write_text(text)
    return load_config(p).warnings


def test_warning_rate_above_mocap(tmp_path: Path) -> None:
    w = _warnings(tmp_path, "runtime:\n  rate_hz: 200\nmocap:\n  expected_rate_hz: 100\n")
    hit = [x for x in w if "runtime.rate_hz" in x]
    assert hit and hit[0].startswith(f"{tmp_path / 'w.yaml'}:2: runtime.rate_hz:")
    assert "reuse frames" in hit[0]
    assert not any("reuse" in x for x in _warnings(tmp_path, "runtime:\n  rate_hz: 100\n"))


def test_warning_thrust_model_and_tilt(tmp_path: Path) -> None:
    w = _warnings(
        tmp_path,
        "vehicle:\n  quad_mass: 1.0\n  load_mass: 0.1\n"
        "limits:\n  thrust_max: 11.0\n  tilt_max_deg: 65\n"
        "thrust_model:\n  hover_thrust: 5.0\n",
    )
    text = "\n".join(w)
    assert ":8: thrust_model.hover_thrust:" in text and "differs from the configured weight" in text
    assert ":6: limits.tilt_max_deg:" in text and "tilt_abort_deg" in text
    assert "limits.thrust_max" in text  # 11 N is under 20 % above the 10.8 N weight


def test_warning_forward_ardupilot_frame(tmp_path: Path) -> None:
    w = _warnings(
        tmp_path,
        "mavlink:\n  autopilot: ardupilot\nforward:\n  enabled: true\n  frame: local_ned\n",
    )
    assert any(x.endswith("local_frd will be sent instead of local_ned") for x in w), w
    assert any(":5: forward.frame:" in x for x in w)


def test_check_config_prints_located_warnings() -> None:
    res = _cli("check-config", str(PX4_CONFIG), "--set", "runtime.rate_hz=240")
    assert res.returncode == 0
    assert f"warning: {PX4_CONFIG}:" in res.stdout
    assert "warning: --set: runtime.rate_hz:" in res.stdout
