"""The designed profile's reference preview is chosen on the offline circle, not only in the
linear model (design/check.py ``preview_on_circle``): on px4-sih with 0.05 kg on 1.0 m the
linear model's choice (0.265 s, at its cap) flew 0.102 m offline and 0.106-0.126 m on PX4 SIH's
own physics (docs/firmware_sitl.md); the circle's own fit picks about half of it."""

from __future__ import annotations

import math

import pytest

from companion.config import load_config
from companion.design.check import fly, preview_fit_minimum


@pytest.mark.parametrize("tau_true", [0.0, 0.07, 0.15, 0.26])
def test_the_fit_recovers_the_minimum_of_the_linear_models_form(tau_true: float) -> None:
    # e^2 = |fb + ff e^{j w tau}|^2 + n^2: least where ff e^{j w tau} opposes fb.
    w = 1.25
    ff = 0.09 * complex(math.cos(0.4), math.sin(0.4))
    fb = -ff * complex(math.cos(w * tau_true), math.sin(w * tau_true))
    fb *= 1.2  # not a perfect cancellation: the minimum stays where the phases oppose

    def e2(t: float) -> float:
        return abs(fb + ff * complex(math.cos(w * t), math.sin(w * t))) ** 2 + 0.02**2

    taus = (0.0, 0.12, 0.24)
    got = preview_fit_minimum(taus, tuple(e2(t) for t in taus), w, 0.3)
    assert got == pytest.approx(tau_true, abs=1e-6)


def test_the_fit_stays_in_its_range() -> None:
    # A minimum beyond tau_max: the nearer end that is lower on the fit.
    w = 1.25
    taus = (0.0, 0.1, 0.2)
    e2 = tuple(1.0 + math.cos(w * (t - 1.0)) for t in taus)  # least at 1.0 + pi/w, far out
    got = preview_fit_minimum(taus, e2, w, 0.25)
    assert got in (0.0, 0.25)
    assert got == min((0.0, 0.25), key=lambda t: math.cos(w * (t - 1.0)))


def test_designed_preview_flies_the_long_cable_circle_within_the_bound() -> None:
    # px4-sih, 0.05 kg on 1.0 m (the PX4 SIH flights of docs/firmware_sitl.md). The linear
    # model's preview flew 0.102 m on mission-circle; the written one must fly <= 0.07 m and at
    # most 0.7x that, with the hover still inside the design's own bound.
    from companion.design.profile import apply_sections, design_profile

    sets = [
        "vehicle.cable_length=1.0",
        "plant.cable_length=1.0",
        "vehicle.load_mass=0.05",
        "plant.load_mass=0.05",
    ]
    cfg = load_config("px4_mocap", sets, vehicle_preset="px4-sih").config
    r = design_profile(cfg)
    assert any(x.startswith("Reference preview on the offline") for x in r.header)
    flown = dict(r.preview_flown)
    tau, linear = r.sections["controller"]["reference_preview_s"], r.preview_linear_s
    assert tau == r.preview_s and linear in flown and tau in flown
    assert 0.05 < tau < linear
    assert flown[tau] == min(flown.values())
    again = fly(apply_sections(cfg, r.sections), "mission-circle")
    assert not again["diverged"]
    assert again["rmse_steady_m"] == pytest.approx(flown[tau], abs=1e-3)
    assert again["rmse_steady_m"] <= 0.07
    assert again["rmse_steady_m"] <= 0.7 * flown[linear]
    assert r.hover_check is not None and r.hover_check["rmse_steady_m"] <= 0.04
