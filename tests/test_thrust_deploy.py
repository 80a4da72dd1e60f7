"""Thrust robustness on the deployment path (issue 16 item 6): ``controller.thrust_gain.method:
observer`` (control/thrust_gain.py ``ThrustGainObserver``) on the deployments as `companion sim`
flies them (proposed controller, no prefilter, mocap measurement through the runtime estimator,
rigid body behind the PX4 / ArduPilot inner-loop models, the presets' delays and noise).

- b_hat converges to the true thrust gain (the thrust model's hover throttle over the vehicle's
  true one) at hover with mocap noise;
- the +-30 % thrust-scale runs that fail today (ArduPilot circle-noise at 1.3: 1.2 m steady
  RMSE, and 0.37 m at 0.7) fly below the Monte Carlo failure bound (0.2 m);
- the estimate is clamped and rate-limited, ignores non-finite input, never asks a hover thrust
  above the limit's headroom; the command path still clamps every thrust;
- config: a clear error when the v-DO it learns from is replaced by the prefilter; the batched
  Monte Carlo engine names it as unsupported.
"""

from __future__ import annotations

import math

import pytest

from companion.config import ConfigError, load_config
from companion.config.core import ThrustGainConfig
from companion.control.base import make_controller
from companion.control.thrust_gain import ThrustGainObserver
from companion.model.airframe import Airframe
from companion.sim.batched import unsupported
from companion.sim.metrics import compute_metrics
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario

PRESETS = {"px4": ("px4_mocap", "px4-sih"), "ardupilot": ("ardupilot_mocap", "ardupilot-quad")}
ON = [
    "controller.thrust_gain.enabled=true",
    "controller.thrust_gain.method=observer",
    "controller.thrust_gain.scale_loop4=true",
]
FEEDBACK = {"px4": "no-boost", "ardupilot": "full"}


def deploy(which: str, scenario: str, *sets: str):
    name, preset = PRESETS[which]
    cfg = load_config(name, list(sets), vehicle_preset=preset).config
    return with_scenario(cfg, scenario)


# PX4 SIH at 0.7 is below the estimate's floor (b_hat >= m_A0 g 1.2 / limits.thrust_max = 0.73:
# the vehicle would hover at 87 % of its thrust limit), so its low case is 0.8.
@pytest.mark.parametrize(
    ("which", "ts"), [("px4", 0.8), ("px4", 1.3), ("ardupilot", 0.7), ("ardupilot", 1.3)]
)
def test_b_hat_converges_to_the_true_gain_at_hover(which: str, ts: float) -> None:
    # Started at 1 (engage_from_hover off), 0.5 mm mocap noise, the preset's delays: within 3 %
    # of the truth 8 s in and for the rest of the 15 s flight.
    sets = [*ON, f"plant.thrust_scale={ts}", "controller.thrust_gain.engage_from_hover=false"]
    cfg = deploy(which, "hover", *sets)
    assert cfg.sim.measurement == "mocap" and cfg.sim.mocap_noise_m > 0
    ctrl = make_controller(cfg)
    b_true = cfg.thrust_model.hover_throttle / Airframe(cfg, personality=which).hover_throttle
    trace: list[tuple[float, float]] = []
    step = ctrl.step

    def logged(state, ref, dt):
        c = step(state, ref, dt)
        trace.append((state.t, ctrl.thrust_gain))
        return c

    ctrl.step = logged  # type: ignore[method-assign]
    res = simulate(cfg, controller=ctrl)
    assert not res.diverged
    assert trace[0][1] == 1.0
    late = [b for t, b in trace if t >= 8.0]
    err = max(abs(b / b_true - 1.0) for b in late)
    assert err < 0.03, (b_true, late[0], late[-1])
    # Rate limit: no sample moved b_hat by more than observer_max_rate x dt.
    rate = cfg.controller.thrust_gain.observer_max_rate
    steps = [abs(b1 - b0) for (_, b0), (_, b1) in zip(trace, trace[1:])]
    assert max(steps) <= rate / cfg.sim.control_rate + 1e-12


@pytest.mark.parametrize("ts", [0.7, 1.3])
def test_thirty_percent_thrust_scale_no_longer_fails(ts: float) -> None:
    # ArduPilot's 3 kg preset: the v-DO's 5 N clamp is below a 30 % error of its 30 N weight.
    sets = [f"plant.thrust_scale={ts}"]
    off = compute_metrics(simulate(deploy("ardupilot", "circle-noise", *sets)))
    on_sets = [*ON, "controller.thrust_gain.observer_feedback=full", *sets]
    on = compute_metrics(simulate(deploy("ardupilot", "circle-noise", *on_sets)))
    assert off["rmse_steady_m"] > 0.3, off  # today: 0.37 m at 0.7, 1.2 m at 1.3
    assert not on["diverged"] and on["rmse_steady_m"] < 0.15, on


@pytest.mark.parametrize(("sc", "ts"), [("hover", 0.7), ("hover", 1.3), ("circle-noise", 1.3)])
def test_px4_thirty_percent_thrust_scale_flies(sc: str, ts: float) -> None:
    # Not circle-noise at 0.7: with the preset's delays and noise the vehicle, hovering at 87 %
    # of limits.thrust_max, loses the load 4.5 s in with or without the estimate (docs).
    off = compute_metrics(simulate(deploy("px4", sc, f"plant.thrust_scale={ts}")))
    m = compute_metrics(simulate(deploy("px4", sc, *ON, f"plant.thrust_scale={ts}")))
    assert not m["diverged"] and m["rmse_steady_m"] < 0.15, m
    assert m["rmse_steady_m"] < off["rmse_steady_m"], (m, off)


def test_observer_is_clamped_rate_limited_and_ignores_non_finite_input() -> None:
    cfg = ThrustGainConfig(enabled=True, method="observer", observer_tau=1.0)
    est = ThrustGainObserver(cfg, 9.81, hover_thrust=10.0, thrust_max=17.0)
    r = (0.0, 0.0, -9.81)  # hover: the nominal thrust acceleration, up
    assert est.lo == pytest.approx(10.0 * 1.2 / 17.0)  # headroom floor above b_min 0.5
    est.reset(1.0)
    h = 0.01
    db = est.transfer((0.0, 0.0, -9.81 * 0.5), r, h)  # the DO says: 50 % more thrust than modelled
    assert db == pytest.approx(cfg.observer_max_rate * h)  # rate-limited, not 0.5 h / tau
    for bad in (math.nan, math.inf):
        assert est.transfer((0.0, 0.0, bad), r, h) == 0.0
    for _ in range(100000):
        est.transfer((0.0, 0.0, 1e3), r, h)  # less thrust than modelled, for a long time
    assert est.b == pytest.approx(est.lo)
    for _ in range(100000):
        est.transfer((0.0, 0.0, -1e3), r, h)
    assert est.b == cfg.b_max
    # No update in free fall or beyond the tilt gate.
    assert est.transfer((0.0, 0.0, 1.0), (0.0, 0.0, -0.1), h) == 0.0
    est.reset(math.nan)
    assert est.b == 1.0


def test_commands_stay_finite_and_inside_the_limits_with_the_estimate() -> None:
    from companion.control.setpoint import SetpointConverter

    cfg = deploy("ardupilot", "circle-noise", *ON, "plant.thrust_scale=1.3")
    ctrl = make_controller(cfg)
    conv = SetpointConverter(cfg, hover_throttle=cfg.thrust_model.hover_throttle)
    seen: list[tuple[float, float]] = []
    step = ctrl.step

    def checked(state, ref, dt):
        c = step(state, ref, dt)
        sp = conv.convert(c, None)
        seen.append((c.thrust, sp.thrust_norm))
        return c

    ctrl.step = checked  # type: ignore[method-assign]
    simulate(cfg, controller=ctrl)
    lim, tm = cfg.limits, cfg.thrust_model
    assert all(math.isfinite(T) and T <= lim.thrust_max + 1e-9 for T, _ in seen)
    assert all(tm.throttle_min <= u <= tm.throttle_max for _, u in seen)


def test_observer_with_the_prefilter_disturbance_feed_is_refused() -> None:
    sets = [*ON, "controller.prefilter.enabled=true", "controller.prefilter.disturbance_feed=true"]
    with pytest.raises(ConfigError, match="thrust_gain.method observer"):
        load_config("px4_mocap", sets, vehicle_preset="px4-sih")


def test_defaults_keep_todays_behaviour_and_batched_names_the_observer() -> None:
    cfg = load_config("robust", ["controller.thrust_gain.method=observer",
                                 "controller.prefilter.disturbance_feed=false"]).config  # fmt: skip
    assert any("observer" in w for w in unsupported(cfg))
    from companion.sim.batched_rigid import unsupported_rigid

    rigid = load_config("px4_mocap", [*ON, "sim.measurement=truth"], vehicle_preset="px4-sih")
    assert any("observer" in w for w in unsupported_rigid(rigid.config))
    off = load_config("px4_mocap", [], vehicle_preset="px4-sih").config
    assert not off.controller.thrust_gain.enabled
    c = make_controller(off)
    assert c.tgo is None and c.thrust_gain == 1.0  # type: ignore[attr-defined]


def test_gate_headroom_lets_b_hat_learn_a_vehicle_near_its_floor() -> None:
    # A vehicle hovering at 15 N of a 17 N limit (88 %, the preflight's bound): with the default
    # gate (17 / 1.2 = 14.2 N) b_hat never learns there; with observer_gate_headroom 0.05 (16.2
    # N) it does, down to the floor observer_headroom 0.15 sets (10 x 1.15 / 17).
    r, h, d = (0.0, 0.0, -9.81), 0.01, (0.0, 0.0, 3.0)  # the DO: less thrust than modelled
    old = ThrustGainObserver(
        ThrustGainConfig(enabled=True, method="observer"), 9.81, hover_thrust=10.0, thrust_max=17.0
    )
    assert old.t_gate == pytest.approx(17.0 / 1.2)
    assert old.transfer(d, r, h, thrust=15.0) == 0.0
    cfg = ThrustGainConfig(
        enabled=True, method="observer", observer_headroom=0.15, observer_gate_headroom=0.05
    )
    new = ThrustGainObserver(cfg, 9.81, hover_thrust=10.0, thrust_max=17.0)
    assert new.t_gate == pytest.approx(17.0 / 1.05)
    assert new.lo == pytest.approx(10.0 * 1.15 / 17.0)
    assert new.transfer(d, r, h, thrust=15.0) < 0.0
    assert new.transfer(d, r, h, thrust=16.5) == 0.0  # still gated in the top 5 %
    for _ in range(100000):
        new.transfer(d, r, h, thrust=15.0)
    assert new.b == pytest.approx(new.lo)


def test_gate_headroom_above_the_floor_headroom_is_refused() -> None:
    with pytest.raises(ConfigError, match="observer_gate_headroom: 0.3 is above observer_headroom"):
        load_config(
            "px4_mocap",
            [*ON, "controller.thrust_gain.observer_gate_headroom=0.3"],
            vehicle_preset="px4-sih",
        )
    # null (the default) is observer_headroom: the gate of before.
    cfg = load_config("px4_mocap", ON, vehicle_preset="px4-sih").config
    assert cfg.controller.thrust_gain.observer_gate_headroom is None
