"""The short nonlinear check of a designed profile (issue 16, item 2): the offline simulator
(companion.sim.offline) at hover and on the deployments' circle (scenario ``mission-circle``),
engaged as ``companion run`` engages (``sim.engage_blend_s``), with the ``quad`` baseline on the
same config. Pure computation: no I/O beyond reading the shipped scenario files.
"""

from __future__ import annotations

from typing import Any

from companion.config import Config
from companion.sim.metrics import compute_metrics
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario

ENGAGE_BLEND_S = 3.0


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
