"""``companion design``'s nonlinear checks (issue 16, items 2 and the Done-when's grid and delay
rows): the hover retry with a heavier noise cost and faster observers on a short cable, and the
delay check that redesigns for a longer latency when the circle at +30 ms misses.

Both points are the ones main missed (docs/design.md "Short cables" and "The delay check"); each
test designs one point (20-60 s)."""

from __future__ import annotations

import pytest

from companion.config import load_config
from companion.design.check import fly
from companion.design.profile import (
    DELAY_OK_M,
    DELAY_ROOM_S,
    HOVER_OK_M,
    OBSERVER,
    apply_sections,
    design_profile,
)


def _point(preset: str, cable: float, load: float, latency: float = 0.01) -> list[str]:
    return [
        f"vehicle.cable_length={cable}",
        f"plant.cable_length={cable}",
        f"vehicle.load_mass={load}",
        f"plant.load_mass={load}",
        "plant.inner_loop=px4",
        f"plant.delays.mocap_latency_s={latency}",
    ]


def test_short_cable_hover_passes_with_the_noise_retry() -> None:
    # px4-sih, 0.05 kg on 0.3 m: every margin scale hovered above the bound (0.052 / 0.080 /
    # 0.203 m at x1 / x2 / x4); the retry with a 16x noise cost and k_d2 x2 hovers 0.039-0.040 m.
    cfg = load_config("px4_mocap", _point("px4-sih", 0.3, 0.05), vehicle_preset="px4-sih").config
    r = design_profile(cfg)
    assert r.hover_check is not None and not r.hover_check["diverged"]
    assert r.hover_check["rmse_steady_m"] <= HOVER_OK_M + 0.002
    line = next(x for x in r.header if x.startswith("Nonlinear hover check"))
    # The noise retry comes right after the first design, and the retries stop at the first
    # hover that passes: the stricter margins (worse here) are not designed at all.
    tried = [a.split(": hover ") for a in line.split("the best kept: ")[1].split("; ")]
    assert [label for label, _ in tried[:2]] == ["margins x1", "noise cost x16, observer k_d2 x2"]
    noise_hover = float(tried[1][1].split()[0])
    assert noise_hover <= HOVER_OK_M
    assert len(tried) == 2
    assert r.sections["controller"]["observer"]["k_d2"] == pytest.approx(2.0 * OBSERVER[1])
    # The written file flies what the check flew.
    designed = apply_sections(cfg, r.sections)
    again = fly(designed, "hover")
    assert again["rmse_steady_m"] == pytest.approx(r.hover_check["rmse_steady_m"], rel=1e-9)
    circle = fly(designed, "mission-circle")
    assert not circle["diverged"] and circle["rmse_steady_m"] <= 0.10


def test_delay_check_redesigns_for_a_longer_latency() -> None:
    # x500-px4, 0.08 kg on 0.8 m, designed for 10 ms: the design for 10 ms flew the circle 0.020 m
    # at 10 ms but 0.104 m at 40 ms; the redesign for 25 ms flies 0.026 / 0.035 m.
    cfg = load_config("px4_mocap", _point("x500-px4", 0.8, 0.08), vehicle_preset="x500-px4").config
    r = design_profile(cfg)
    assert r.delay_check is not None
    assert r.delay_check["designed_latency_s"] == pytest.approx(0.01 + 0.5 * DELAY_ROOM_S)
    assert any(x.startswith("Delay check") and "is written" in x for x in r.header)
    designed = apply_sections(cfg, r.sections)
    # The profile is for the user's latency: only the gains were designed for 25 ms.
    assert designed.plant.delays.mocap_latency_s == pytest.approx(0.01)
    for latency in (0.0, 0.01, 0.04):
        c = designed.model_copy(deep=True)
        c.plant.delays.mocap_latency_s = latency
        m = fly(c, "mission-circle")
        assert not m["diverged"] and m["rmse_steady_m"] <= 0.06, latency
    assert r.hover_check is not None and r.hover_check["rmse_steady_m"] <= HOVER_OK_M


def test_delay_check_keeps_a_design_that_holds() -> None:
    # ardupilot-quad's own point holds 40 ms (0.046 m): no redesign, one extra circle flown.
    sets = _point("ardupilot-quad", 0.4, 0.05)
    sets[4] = "plant.inner_loop=ardupilot"
    cfg = load_config("ardupilot_mocap", sets, vehicle_preset="ardupilot-quad").config
    r = design_profile(cfg)
    assert r.delay_check is not None and "designed_latency_s" not in r.delay_check
    assert r.delay_check["circle_m"] <= DELAY_OK_M
    assert r.delay_check["latency_s"] == pytest.approx(0.01 + DELAY_ROOM_S)
