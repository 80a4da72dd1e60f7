"""The paper's cases on the offline simulator: the numbers the core issue promises."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_config
from companion.sim.metrics import compute_metrics, settling_time
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def runs():
    out = {}
    for scen in ("hover", "circle"):
        for ctrl in ("proposed", "no-do", "quad"):
            cfg = load_config(ROOT / "configs/paper_sim.yaml", [f"controller.type={ctrl}"]).config
            res = simulate(with_scenario(cfg, scen))
            out[scen, ctrl] = (res, compute_metrics(res))
    return out


def test_proposed_beats_baselines_with_paper_parameters(runs):
    for scen, bound in (("hover", 0.05), ("circle", 0.08)):
        m = runs[scen, "proposed"][1]
        assert m["rmse_steady_m"] < bound
        assert m["rmse_steady_m"] < runs[scen, "no-do"][1]["rmse_steady_m"]
        assert m["rmse_steady_m"] < runs[scen, "quad"][1]["rmse_steady_m"]
        assert not m["diverged"] and not m["slack"]


def test_no_do_altitude_offset_matches_spec_prediction(runs):
    res, _ = runs["hover", "no-do"]
    r = res.record
    steady = r.t >= 10
    e_z = np.mean((r.p_L - r.p_d)[steady, 2])
    # (1 - m_A/m_A0) g/(K_p K_v) = (1 - 0.26/0.30) 9.81 / 1.2 = 1.09 m, load too high (e_z < 0)
    assert e_z == pytest.approx(-(1 - 0.26 / 0.30) * 9.81 / (0.8 * 1.5), rel=0.05)


def test_disturbance_estimates_within_10_percent(runs):
    for scen in ("hover", "circle"):
        m = runs[scen, "proposed"][1]
        assert m["do_error_force_rel"] < 0.10
        assert m["do_error_moment_rel"] < 0.10
    r = runs["hover", "proposed"][0].record
    # At hover the lumped force tends to (m_L - m_L0) g e3 = -0.392 e3 N (spec).
    assert r.dist_F_hat[-1, 2] == pytest.approx(-0.04 * 9.81, abs=0.03)


def test_peak_thrust_and_no_kick(runs):
    for scen in ("hover", "circle"):
        m = runs[scen, "proposed"][1]
        assert m["peak_thrust_after_0p5s_n"] < 4.0
        assert m["peak_thrust_n"] < 6.0  # the paper's 12-18 N came from the filter kick
        assert m["min_tension_n"] > 0.2


def test_settling_time_definition():
    t = np.arange(10) * 1.0
    assert settling_time(t, np.array([1, 1, 0.05, 0.2, 0.05, 0.05, 0.01, 0, 0, 0])) == 4.0
    assert settling_time(t, np.full(10, 0.5)) is None


def test_noise_is_seeded():
    cfg = load_config(ROOT / "configs/paper_sim.yaml", ["scenario.duration=2.0"]).config
    cfg = with_scenario(cfg, "circle-noise", ["scenario.duration=2.0"])
    a = compute_metrics(simulate(cfg, seed=1))["rmse_m"]
    b = compute_metrics(simulate(cfg, seed=1))["rmse_m"]
    c = compute_metrics(simulate(cfg, seed=2))["rmse_m"]
    assert a == b and a != c


def test_sim_cli_json_and_plot(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "sim",
            "--config",
            str(ROOT / "configs/paper_sim.yaml"),
            "--scenario",
            "hover",
            "--controller",
            "proposed",
            "--duration",
            "6",
            "--json",
            "--plot",
            str(tmp_path),
            "--log",
            str(tmp_path / "run.csv"),
            "--set",
            "plant.load_mass=0.06",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    for k in (
        "rmse_m",
        "rmse_steady_m",
        "settling_time_s",
        "peak_thrust_n",
        "peak_thrust_after_0p5s_n",
        "max_tilt_deg",
        "min_tension_n",
        "do_error_force_n",
        "do_error_moment",
        "wall_time_s",
    ):
        assert k in d
    assert d["duration_s"] == pytest.approx(6.0)
    assert len(list(tmp_path.glob("*.png"))) == 5
    assert (tmp_path / "run.csv").read_text().count("\n") == 601


def test_scenario_file_plant_overlay_and_set_precedence(tmp_path):
    f = tmp_path / "windy.yaml"
    f.write_text(
        "name: windy\nduration: 1.0\nreference: {kind: hover, point: [0, 0, -1]}\n"
        "initial: {p_L: [0, 0, -1]}\nplant: {load_mass: 0.07, gust: {step_time: 0.5}}\n"
    )
    base = load_config(ROOT / "configs/paper_sim.yaml").config
    cfg = with_scenario(base, str(f))
    assert cfg.plant.load_mass == 0.07 and cfg.plant.gust.step_time == 0.5
    assert cfg.plant.quad_mass == base.plant.quad_mass  # merged key by key, not replaced
    cfg = with_scenario(base, str(f), ["plant.load_mass=0.06"])
    assert cfg.plant.load_mass == 0.06
