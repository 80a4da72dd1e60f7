"""``controller.drag_ff_thrust_share`` (docs/design.md "Light vehicles (run 166)"): the body drag
fed forward in newtons / k_T, with k_T taken as ``b_hat ** share`` of the thrust-gain estimate
(which cannot tell a thrust error from a mass error); the observers know exactly the drag that
is fed forward, so they learn only its error; designed profiles split ``b_hat`` evenly."""

from __future__ import annotations

import math
from dataclasses import asdict

import pytest

from companion.config import load_config
from companion.control.proposed import CompositeBackstepping
from companion.types import RefPoint, SlungState

OBS = [
    "controller.thrust_gain.enabled=true",
    "controller.thrust_gain.method=observer",
    "controller.thrust_gain.observer_feedback=full",
    "controller.thrust_gain.engage_from_hover=true",
]
B0 = 1.5  # b_hat at engagement: hover throttle assumed 0.6, the autopilot's 0.4


def _first_step(sets: list[str]) -> tuple[CompositeBackstepping, tuple[float, float, float]]:
    """A proposed controller with b_hat = B0, one step in level flight at 1 m/s, errors zero
    (no measured thrust direction: the observers are fed the command itself)."""
    cfg = load_config("px4_mocap", OBS + sets, vehicle_preset="px4-sih").config
    z = (0.0, 0.0, 0.0)
    v = (1.0, 0.0, 0.0)
    l = cfg.vehicle.cable_length
    st = SlungState(0.0, (0.0, 0.0, -1.2), v, (0.0, 0.0, 1.0), z, (0.0, 0.0, -1.2 - l), v)
    ref = RefPoint((0.0, 0.0, -1.2), v, z, 0.0)
    c = CompositeBackstepping(cfg)
    c.set_engage_hover(0.6, 0.4)
    c.reset(st, ref)
    assert c.thrust_gain == pytest.approx(B0)
    return c, c.step(st, ref, 0.01).F


@pytest.mark.parametrize("share", [1.0, 0.5, 0.0])
def test_drag_is_fed_forward_in_newtons_over_b_hat_to_the_share(share: float) -> None:
    # The drag c v_d on the vehicle in commanded newtons: c v_d / b_hat**share (1: the old
    # c v_d / b_hat, b_hat all thrust; 0: c v_d, b_hat all mass).
    c0, f0 = _first_step([])
    c1, f1 = _first_step(["controller.drag_ff=0.8", f"controller.drag_ff_thrust_share={share}"])
    assert math.isclose(f1[0] - f0[0], 0.8 / B0**share, rel_tol=1e-9)
    assert math.isclose(f1[1], f0[1], abs_tol=1e-12)
    # The observers' model has the drag the feed-forward assumes (b_hat x its newtons): the
    # feed-forward itself teaches them nothing, at any share.
    for a, b in ((c0.do_F, c1.do_F), (c0.do_M, c1.do_M)):
        for x, y in zip(a.d_hat + a.x_hat, b.d_hat + b.x_hat, strict=True):
            assert math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12)


def test_share_one_is_the_old_drag_feedforward_bit_for_bit() -> None:
    _, old = _first_step(["controller.drag_ff=0.8"])
    _, one = _first_step(["controller.drag_ff=0.8", "controller.drag_ff_thrust_share=1.0"])
    assert old == one
    cfg = load_config("px4_mocap", [], vehicle_preset="px4-sih").config
    assert cfg.controller.drag_ff_thrust_share == 1.0  # the default: behaviour as before


def test_share_outside_zero_one_is_refused_with_its_key() -> None:
    from companion.config import ConfigError

    with pytest.raises(ConfigError, match="drag_ff_thrust_share"):
        load_config("px4_mocap", ["controller.drag_ff_thrust_share=1.5"], vehicle_preset="px4-sih")


def test_designed_px4_profile_flies_the_light_strong_monte_carlo_draw() -> None:
    # Run 166 of tools/design_montecarlo.py on px4-sih: a light vehicle on strong rotors (quad
    # mass x0.79, thrust x1.21, cable x0.75; b = 1.53). With b_hat taken as all thrust the drag
    # feed-forward gave it 0.79 of its drag; the circle flew 0.200 m steady and was handed back
    # by the growth check (envelope 0.17 -> 0.36 m). With the even split it gets 0.97 of it.
    from companion.design.check import ENGAGE_BLEND_S
    from companion.design.profile import DRAG_THRUST_SHARE, apply_sections, design_profile
    from companion.sim.montecarlo import draw_sample, run_one
    from companion.sim.scenarios import with_scenario

    cfg = load_config("px4_mocap", ["plant.delays.mocap_latency_s=0.01"], vehicle_preset="px4-sih")
    r = design_profile(cfg.config, check=False)
    assert r.sections["controller"]["drag_ff_thrust_share"] == DRAG_THRUST_SHARE == 0.5
    designed = with_scenario(apply_sections(cfg.config, r.sections), "mission-circle")
    designed.sim.engage_blend_s = ENGAGE_BLEND_S
    old = designed.model_dump()
    old["controller"]["drag_ff_thrust_share"] = 1.0
    s = asdict(draw_sample(166))
    new_run, old_run = run_one((designed.model_dump(), s, 0.2)), run_one((old, s, 0.2))
    assert old_run["rmse_steady_m"] > 0.19 and old_run["failed"]
    assert new_run["rmse_steady_m"] < 0.17
    assert new_run["max_error_steady_m"] < old_run["max_error_steady_m"] - 0.04
