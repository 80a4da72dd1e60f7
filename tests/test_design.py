"""``companion design`` (issue 16, item 2): the designed file loads for flight, its linear model keeps
the margins it claims, a designed profile flies where the deployment does not, bad input names
its key; and the inner-loop fit recovers a known response."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.cli import main as cli
from companion.config import load_config, load_for_flight
from companion.design.check import fly
from companion.design.inner import fit_second_order_delay, second_order_step
from companion.design.linear import margins
from companion.design.optimize import robust_set
from companion.design.profile import DesignError, apply_sections, design_profile
from companion.runtime.preflight import HOVER_SHARE_MAX

LONG = ["vehicle.cable_length=1.0", "plant.cable_length=1.0", "plant.delays.mocap_latency_s=0.01"]


@pytest.fixture(scope="module")
def designed_long(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """px4-sih with a 1.0 m cable (the deployment limit-cycles there), designed by the CLI."""
    out = tmp_path_factory.mktemp("design") / "long.yaml"
    argv = ["design", "--vehicle-preset", "px4-sih", "--out", str(out), "--no-check"]
    for s in LONG:
        argv += ["--set", s]
    assert cli(argv) == 0
    return out


def test_designed_file_passes_check_config(designed_long: Path, capsys) -> None:
    assert cli(["check-config", str(designed_long)]) == 0
    assert "ok:" in capsys.readouterr().out
    loaded = load_for_flight(designed_long)
    cfg = loaded.config
    # Self-contained: the designed vehicle's values are in the file itself.
    data = yaml.safe_load(designed_long.read_text())
    assert data["vehicle"]["quad_mass"] == 1.0
    assert data["vehicle"]["cable_length"] == 1.0
    assert cfg.plant.cable_length == 1.0 and cfg.plant.delays.mocap_latency_s == 0.01
    head = designed_long.read_text().split("\n\n", 1)[0]
    assert "Margins achieved" in head and "Inputs:" in head and "Method" in head
    # The gains the file carries are the designed ones, not the base file's.
    assert cfg.controller.gains.k_p != 1.975


def test_designed_linear_model_keeps_its_margins() -> None:
    cfg = load_config("px4_mocap", LONG, vehicle_preset="px4-sih").config
    r = design_profile(cfg, check=False)
    d, m = r.design, r.required
    assert d.meets
    s_n, z_n = margins(d.gains, r.nominal)
    assert s_n >= m.sigma_nominal - 1e-6 and z_n >= m.zeta_nominal - 1e-6
    assert math.isclose(s_n, d.sigma_nominal, rel_tol=1e-9)
    for p in robust_set(r.nominal):
        s, z = margins(d.gains, p)
        assert s >= m.sigma_robust - 1e-6 and z >= m.zeta_robust - 1e-6
    # The header states what was achieved.
    assert f"nominal: decay {d.sigma_nominal:.3f}" in "\n".join(r.header)
    # The rounded gains written to the file keep them too.
    g = r.sections["controller"]["gains"]
    from companion.design.linear import Gains

    written = Gains(
        g["k_p"],
        g["k_v"],
        g["k_q"],
        g["k_omega"],
        g["k_f"],
        g["k_fgamma"],
        r.sections["controller"]["attitude_lead"],
    )
    assert min(margins(written, p)[0] for p in robust_set(r.nominal)) > 0.0
    assert d.delay_margin >= 2.0


def test_designed_profile_hovers_where_the_deployment_limit_cycles() -> None:
    # 0.8 m: where the deployment's limit cycle starts (0.35 m hover with the preset's delays
    # and IMU noise); with a 1.0 m cable the designed hover is 0.050 m, at the target's edge.
    sets = ["vehicle.cable_length=0.8", "plant.cable_length=0.8"]
    old = load_config("px4_mocap", sets, vehicle_preset="px4-sih").config
    r = design_profile(old)  # with its own hover check (and a stricter redesign if it misses)
    assert r.hover_check is not None
    ours = fly(apply_sections(old, r.sections), "hover")
    assert ours["rmse_steady_m"] == pytest.approx(r.hover_check["rmse_steady_m"], rel=1e-9)
    theirs = fly(old, "hover")
    assert not ours["diverged"]
    assert ours["rmse_steady_m"] <= 0.05
    assert theirs["rmse_steady_m"] > 0.1  # the point design's limit cycle


def test_zero_cable_is_rejected_with_its_key(tmp_path: Path, capsys) -> None:
    rc = cli(
        [
            "design",
            "--vehicle-preset",
            "px4-sih",
            "--set",
            "vehicle.cable_length=0",
            "--out",
            str(tmp_path / "x.yaml"),
            "--no-check",
        ]
    )
    assert rc == 2
    assert "vehicle.cable_length" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()


def test_load_beyond_thrust_is_rejected_with_its_key(tmp_path: Path, capsys) -> None:
    rc = cli(
        [
            "design",
            "--vehicle-preset",
            "px4-sih",
            "--set",
            "vehicle.load_mass=0.6",
            "--out",
            str(tmp_path / "x.yaml"),
            "--no-check",
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert "vehicle.load_mass" in err and "limits.thrust_max" in err
    cfg = load_config("px4_mocap", ["vehicle.load_mass=0.6"], vehicle_preset="px4-sih").config
    with pytest.raises(DesignError, match=r"^vehicle\.load_mass"):
        design_profile(cfg)


def test_inner_loop_fit_recovers_a_known_response() -> None:
    t = np.arange(1, 1001) * 1e-3
    y = second_order_step(t, 9.0, 0.6, 0.03)
    w, z, d, e = fit_second_order_delay(t, y)
    assert abs(w / 9.0 - 1) < 0.02 and abs(z / 0.6 - 1) < 0.02 and abs(d - 0.03) < 2e-3
    assert e < 1e-3


def test_designed_profile_carries_the_thrust_gain_observer_per_autopilot() -> None:
    from companion.design.profile import thrust_gain_section

    px4 = load_config("px4_mocap", [], vehicle_preset="px4-sih").config
    ap = load_config("ardupilot_mocap", [], vehicle_preset="ardupilot-quad").config
    # Behind PX4: the feedback in the vehicle's newtons too, b_hat's floor at the preflight's
    # hover share and its learning gate 5 % below the thrust limit (docs/design.md "Monte Carlo").
    assert thrust_gain_section(px4) == {
        "enabled": True,
        "method": "observer",
        "scale_loop4": True,
        "observer_feedback": "full",
        "observer_headroom": 0.15,
        "observer_gate_headroom": 0.05,
    }
    tg = apply_sections(px4, {"controller": {"thrust_gain": thrust_gain_section(px4)}})
    assert tg.controller.thrust_gain.observer_headroom == pytest.approx(1.0 / HOVER_SHARE_MAX - 1)
    assert thrust_gain_section(ap)["observer_feedback"] == "full"
    assert "observer_headroom" not in thrust_gain_section(ap)  # ArduPilot's: the defaults
    # An identified inner loop: the firmware is the MAVLink link's.
    ident = px4.model_copy(deep=True)
    ident.plant.inner_loop = "identified"  # type: ignore[assignment]
    ident.mavlink.autopilot = "ardupilot"  # type: ignore[assignment]
    assert thrust_gain_section(ident)["observer_feedback"] == "full"


@pytest.mark.parametrize("ts", [0.7, 1.3])
def test_designed_profile_hovers_through_a_thirty_percent_thrust_error(ts: float) -> None:
    # ardupilot-quad at its preset point: without the observer a 30 % thrust error costs the
    # designed gains 0.2 m (x0.7); with it 0.012 m. At x1.3 it cost a 1.6 m limit cycle while
    # the engage's jerk was fed forward in full (clamp 20 m/s^3); the profile's clamp (3.12
    # m/s^3, docs/design.md "Hover at 1.5 m") removes that one, but with the reference preview
    # the profile also carries (0.09 s here) the x1.3 hover diverges again without the observer:
    # the designed file needs its observer, and carries it.
    cfg = load_config("ardupilot_mocap", [], vehicle_preset="ardupilot-quad").config
    r = design_profile(cfg, check=False)
    tg = r.sections["controller"]["thrust_gain"]
    assert tg == {
        "enabled": True,
        "method": "observer",
        "scale_loop4": True,
        "observer_feedback": "full",
    }
    on = apply_sections(cfg, r.sections)
    assert on.controller.thrust_gain.enabled and on.controller.thrust_gain.method == "observer"
    assert on.controller.reference_preview_s > 0.0
    off = on.model_copy(deep=True)
    off.controller.thrust_gain.enabled = False
    sets = [f"plant.thrust_scale={ts}"]
    with_it, without = fly(on, "hover", sets=sets), fly(off, "hover", sets=sets)
    assert not with_it["diverged"]
    assert with_it["rmse_steady_m"] <= 0.03
    assert without["rmse_steady_m"] > 0.1
    if ts > 1.0:
        no_preview = off.model_copy(deep=True)
        no_preview.controller.reference_preview_s = 0.0
        assert fly(no_preview, "hover", sets=sets)["rmse_steady_m"] <= 0.03  # the clamp's part
        no_preview.controller.reference_jerk_ff_max = 20.0
        assert fly(no_preview, "hover", sets=sets)["rmse_steady_m"] > 0.5  # the old limit cycle


def test_reference_jerk_feedforward_cuts_the_circle_lag_behind_px4() -> None:
    # x500-px4 at its preset point behind PX4's attitude loop: the same designed gains without
    # the jerk through the command filter (28) lag the circle by 1/K_f (0.14 m before it).
    from dataclasses import replace

    from companion.design.linear import circle_error, horizontal_matrix
    from companion.sim.batched import unsupported

    cfg = load_config("px4_mocap", [], vehicle_preset="x500-px4").config
    r = design_profile(cfg, check=False)
    assert r.sections["controller"]["reference_jerk_ff"] is True
    g, p = r.design.gains, r.nominal
    assert p.jerk_ff
    lin_on, lin_off = circle_error(g, p, 1.25), circle_error(g, replace(p, jerk_ff=False), 1.25)
    assert lin_on < 0.6 * lin_off
    # A feed-forward: the loop's dynamics (hence every margin) are unchanged.
    assert np.array_equal(horizontal_matrix(g, p), horizontal_matrix(g, replace(p, jerk_ff=False)))
    on = apply_sections(cfg, r.sections)
    off = on.model_copy(deep=True)
    off.controller.reference_jerk_ff = False
    a, b = fly(on, "mission-circle"), fly(off, "mission-circle")
    q = fly(on, "mission-circle", controller="quad")
    assert not a["diverged"]
    assert a["rmse_steady_m"] <= 0.10 < b["rmse_steady_m"]
    assert a["rmse_steady_m"] < q["rmse_steady_m"]
    assert "controller.reference_jerk_ff" in " ".join(unsupported(on))


def test_reference_jerk_feedforward_is_bounded_on_an_acceleration_step() -> None:
    from companion.control.proposed import JERK_FF_MAX, CompositeBackstepping
    from companion.types import RefPoint

    cfg = load_config(
        "px4_mocap", ["controller.reference_jerk_ff=true"], vehicle_preset="px4-sih"
    ).config
    st = _hover_state(cfg)
    ctl = CompositeBackstepping(cfg)
    z = (0.0, 0.0, 0.0)
    ctl.reset(st, RefPoint(st.p_L, z, z, 0.0))
    ctl.step(st, RefPoint(st.p_L, z, z, 0.0), 0.01)
    q0 = ctl.q_d
    # A 50 m/s^2 step in one sample: the jerk fed forward is clamped to JERK_FF_MAX, the
    # config's default.
    assert cfg.controller.reference_jerk_ff_max == JERK_FF_MAX
    cmd = ctl.step(st, RefPoint(st.p_L, z, (50.0, 0.0, 0.0), 0.0), 0.01)
    assert all(math.isfinite(x) for x in cmd.F)
    turn = math.acos(max(-1.0, min(1.0, sum(a * b for a, b in zip(q0, ctl.q_d)))))
    m_A0 = cfg.vehicle.quad_mass + cfg.vehicle.load_mass
    assert turn <= 0.01 * (JERK_FF_MAX * m_A0 / (m_A0 * 9.0) + cfg.controller.gains.k_f) + 1e-6
    assert turn > 0.0
    # The clamp is the config's: a designed profile's 3.12 m/s^3 turns q_d less on that step.
    small = cfg.model_copy(deep=True)
    small.controller.reference_jerk_ff_max = 3.12
    ctl = CompositeBackstepping(small)
    ctl.reset(st, RefPoint(st.p_L, z, z, 0.0))
    ctl.step(st, RefPoint(st.p_L, z, z, 0.0), 0.01)
    q0 = ctl.q_d
    ctl.step(st, RefPoint(st.p_L, z, (50.0, 0.0, 0.0), 0.0), 0.01)
    turn2 = math.acos(max(-1.0, min(1.0, sum(a * b for a, b in zip(q0, ctl.q_d)))))
    assert 0.0 < turn2 < turn
    assert turn2 <= 0.01 * (3.12 / 9.0 + cfg.controller.gains.k_f) + 1e-6


def _hover_state(cfg):  # noqa: ANN001, ANN202
    from companion.types import SlungState

    z = (0.0, 0.0, 0.0)
    l = cfg.vehicle.cable_length
    return SlungState(
        t=0.0,
        p_L=(0.0, 0.0, -1.0),
        v_L=z,
        q=(0.0, 0.0, 1.0),
        omega=z,
        p_Q=(0.0, 0.0, -1.0 - l),
        v_Q=z,
    )


def test_designed_profile_hovers_a_long_cable_within_the_grid_bound() -> None:
    # px4-sih with 0.05 kg on 1.5 m (docs/design.md "Hover at 1.5 m"): the engage blend's 3 m
    # move in 3 s has a jerk of 6.6 m/s^3; fed forward in full (the old clamp of 20 m/s^3) it
    # drove the long cable to 23 deg of tilt and the hover to 0.085 m. The profile clamps it at
    # twice the designed circle's (3.1 m/s^3): the grid's bound, <= 0.05 m and within 0.01 m of
    # the quad baseline, holds.
    from companion.design.profile import JERK_FF_MAX

    sets = [
        "vehicle.cable_length=1.5",
        "plant.cable_length=1.5",
        "vehicle.load_mass=0.05",
        "plant.load_mass=0.05",
        "plant.delays.mocap_latency_s=0.01",
    ]
    cfg = load_config("px4_mocap", sets, vehicle_preset="px4-sih").config
    r = design_profile(cfg)
    c = r.sections["controller"]
    assert c["reference_jerk_ff"] is True
    assert c["reference_jerk_ff_max"] == pytest.approx(JERK_FF_MAX, abs=0.01)
    assert JERK_FF_MAX == pytest.approx(2.0 * 0.8 * 1.25**3)
    designed = apply_sections(cfg, r.sections)
    assert designed.controller.reference_jerk_ff_max == pytest.approx(3.12, abs=0.01)
    ours, quad = r.hover_check, fly(designed, "hover", controller="quad")
    assert ours is not None and not ours["diverged"]
    assert ours["rmse_steady_m"] <= 0.05
    assert ours["rmse_steady_m"] <= quad["rmse_steady_m"] + 0.01
    # The clamp's own part: the same gains without the preview and drag feed-forwards (which
    # the merged design added after; with them the old clamp flies 0.040 m here).
    full = designed.model_copy(deep=True)
    full.controller.reference_preview_s = 0.0
    full.controller.drag_ff = 0.0
    clamped = fly(full, "hover")["rmse_steady_m"]
    full.controller.reference_jerk_ff_max = 20.0
    assert fly(full, "hover")["rmse_steady_m"] > max(0.06, clamped + 0.02)
    assert any("quad baseline" in x for x in r.header)


def test_designed_px4_profile_flies_a_heavy_weak_thrust_monte_carlo_draw() -> None:
    # Run 41 of tools/design_montecarlo.py on px4-sih (quad mass x1.11, thrust x0.78, load x0.85,
    # cable x1.19: 85 % of limits.thrust_max to hover, a draw the preflight accepts) failed the
    # circle at 0.23 m with the old thrust-gain section (no-boost, b_hat gated at 17 / 1.2 N,
    # floor 0.73): b_hat held near 1 and the feedback at the true 0.71 of the designed gain.
    from dataclasses import asdict

    from companion.design.check import ENGAGE_BLEND_S
    from companion.sim.montecarlo import draw_sample, run_one
    from companion.sim.scenarios import with_scenario

    cfg = load_config("px4_mocap", ["plant.delays.mocap_latency_s=0.01"], vehicle_preset="px4-sih")
    r = design_profile(cfg.config, check=False)
    designed = with_scenario(apply_sections(cfg.config, r.sections), "mission-circle")
    designed.sim.engage_blend_s = ENGAGE_BLEND_S
    old = designed.model_dump()
    tg = old["controller"]["thrust_gain"]
    tg.update(observer_feedback="no-boost", observer_headroom=0.2)
    tg.pop("observer_gate_headroom", None)
    s = asdict(draw_sample(41))
    new_run = run_one((designed.model_dump(), s, 0.2))
    old_run = run_one((old, s, 0.2))
    assert 0.8 < new_run["hover_share"] < 0.87 and not new_run["infeasible"]
    assert old_run["failed"] and old_run["rmse_steady_m"] > 0.2
    assert not new_run["failed"] and new_run["rmse_steady_m"] < 0.12


def test_preview_pinned_at_the_cap_is_chosen_by_the_circle_flown() -> None:
    # px4-sih with 0.05 kg on 1.5 m: the linear model's best preview is the loop-lag cap (0.267
    # s), which flew mission-circle at 0.101 m (the grid's bound is 0.10 m); the preview chosen on
    # the offline circle (design/check.py preview_on_circle) is about half of it (0.056 m).
    from companion.design.optimize import loop_lag
    from companion.design.profile import performance_plant

    sets = [
        "vehicle.cable_length=1.5",
        "plant.cable_length=1.5",
        "vehicle.load_mass=0.05",
        "plant.load_mass=0.05",
        "plant.delays.mocap_latency_s=0.01",
    ]
    cfg = load_config("px4_mocap", sets, vehicle_preset="px4-sih").config
    r = design_profile(cfg)
    cap = loop_lag(performance_plant(cfg, r.nominal))
    tau = r.sections["controller"]["reference_preview_s"]
    assert tau == r.preview_s < cap - 0.05
    assert any(
        x.startswith("Reference preview on the offline mission-circle")
        and f"written: {tau:.3f} s" in x
        for x in r.header
    )
    designed = apply_sections(cfg, r.sections)
    circle = fly(designed, "mission-circle")
    assert not circle["diverged"] and circle["rmse_steady_m"] <= 0.08
    assert r.hover_check is not None and r.hover_check["rmse_steady_m"] <= 0.04
