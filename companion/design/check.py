"""The short nonlinear check of a designed profile (issue 16, item 2): the offline simulator
(companion.sim.offline) at hover and on the deployments' circle (scenario ``mission-circle``),
engaged as ``companion run`` engages (``sim.engage_blend_s``), with the ``quad`` baseline on the
same config; and the reference preview chosen on that circle (``preview_on_circle``: three runs,
the fit of the linear model's form through them, its minimum). Pure computation: no I/O beyond
reading the shipped scenario files.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.config import Config
from companion.sim.metrics import compute_metrics
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario

ENGAGE_BLEND_S = 3.0
# s: a fitted preview this close to one already flown is not flown again (that one is kept)
PREVIEW_RESOLUTION_S = 0.01


def fly(
    cfg: Config,
    scenario: str,
    controller: str | None = None,
    duration: float | None = None,
    sets: list[str] | None = None,
) -> dict[str, Any]:
    """Metrics of one offline run of ``scenario`` on ``cfg`` (``controller`` overrides the type)."""
    c = with_scenario(cfg, scenario, list(sets or []))
    c.sim.engage_blend_s = ENGAGE_BLEND_S
    if controller is not None:
        c.controller.type = controller  # type: ignore[assignment]
    if duration is not None:
        c.scenario.duration = duration
    m = compute_metrics(simulate(c), steady_after=c.scenario.steady_after)
    return {
        "rmse_steady_m": m["rmse_steady_m"],
        "max_error_steady_m": m["max_error_steady_m"],
        "max_tilt_deg": m["max_tilt_deg"],
        "saturated_fraction": m["saturated_fraction"],
        "diverged": bool(m["diverged"]),
    }


def quad_baseline(cfg: Config) -> Config:
    """The ``quad`` baseline the grid and the design Monte Carlo judge against, on ``cfg``'s
    file: the paper's swing-ignoring controller as the paper flies it, without the designed
    feed-forwards (no reference preview, no drag feed-forward)."""
    c = cfg.model_copy(deep=True)
    c.controller.type = "quad"
    c.controller.reference_preview_s = 0.0
    c.controller.drag_ff = 0.0
    return c


def preview_fit_minimum(
    taus: tuple[float, float, float], e2: tuple[float, float, float], omega: float, tau_max: float
) -> float:
    """The preview in [0, ``tau_max``] minimising ``A + B cos(omega tau) + C sin(omega tau)``
    fitted through the three (``taus``, ``e2``) points: the form of the squared steady circle
    error ``|fb + ff e^{j omega tau}|^2`` (design/linear.py ``_circle_parts``) plus a part the
    preview does not change (noise, what is left of the engage)."""
    m = np.array([[1.0, math.cos(omega * t), math.sin(omega * t)] for t in taus])
    try:
        _, b, c = np.linalg.solve(m, np.asarray(e2, dtype=float))
    except np.linalg.LinAlgError:
        return float(taus[int(np.argmin(e2))])
    # B cos x + C sin x = R cos(x - atan2(C, B)): least at x = atan2(C, B) + pi.
    x = (math.atan2(c, b) + math.pi) % (2.0 * math.pi)
    cands = [0.0, tau_max] + ([x / omega] if x / omega <= tau_max else [])
    return float(min(cands, key=lambda t: b * math.cos(omega * t) + c * math.sin(omega * t)))


def preview_on_circle(
    cfg: Config, tau_linear: float, tau_max: float, omega: float
) -> tuple[float, list[tuple[float, float]]]:
    """The reference preview chosen on the offline ``mission-circle`` (the nonlinear plant, its
    observers and the engage included) for the gains of ``cfg``: the circle flown at previews 0,
    ``tau_linear``/2 and ``tau_linear`` (the linear model's choice), the fit of
    :func:`preview_fit_minimum` through them, its minimum flown too; the best flown is kept.
    Returns (preview, [(preview, steady RMSE), ...] as flown; a diverged run counts as inf).

    Why: the linear model leaves the observers out, and its optimum can sit far from the
    nonlinear one. px4-sih, 0.05 kg on 1.0 m: the linear choice 0.265 s (at its cap) flew
    0.102 m offline and 0.106-0.126 m on PX4 SIH's own physics; 0.15 s flies 0.052 m offline."""
    flown: list[tuple[float, float]] = []

    def circle(tau: float) -> float:
        c = cfg.model_copy(deep=True)
        c.controller.reference_preview_s = round(tau, 3)
        r = fly(c, "mission-circle")
        e = math.inf if r["diverged"] else float(r["rmse_steady_m"])
        flown.append((round(tau, 3), e))
        return e

    if tau_linear <= 0.0:
        return 0.0, flown
    taus = (0.0, 0.5 * tau_linear, tau_linear)
    errs = tuple(circle(t) for t in taus)
    if all(math.isfinite(e) for e in errs):
        t_fit = round(preview_fit_minimum(taus, tuple(e * e for e in errs), omega, tau_max), 3)
        if all(abs(t_fit - t) > PREVIEW_RESOLUTION_S for t, _ in flown):
            circle(t_fit)
    best = min(flown, key=lambda x: x[1])
    return best[0], flown
