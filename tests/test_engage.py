"""Engaging on a plant we did not write (issue 16 item 5): the deployments on the rigid body behind
the PX4 / ArduPilot inner-loop models, with the loop's delays and the autopilot's sensing noise
(plant.delays), engaged as ``companion run`` engages (``sim.engage_blend_s`` = mission.blend_s,
from the load at rest into the mission), with the runtime's supervisor watching every command.

- the engagement stays bounded and no supervisor check trips on a normal engagement: both presets,
  hover and the deployment's circle, mocap latencies 0-40 ms, thrust scales 0.7-1.3;
- the growth check's engagement grace (supervisor.track_growth_grace x mission.blend_s, its
  envelope then counted from the engagement's own peak) is what keeps it from tripping on the
  circle: with the old check (grace 0) the same engagement trips it;
- a divergent gain set (k_omega 40) is still handed back, with and without a blend.
"""

from __future__ import annotations

import math

import pytest

from companion.config import Config, load_config
from companion.control.base import Controller, make_controller
from companion.runtime.estimation import Estimate
from companion.runtime.supervisor import ABORT, Supervisor
from companion.sim.offline import simulate
from companion.types import ControlCommand, RefPoint, SlungState

PRESETS = {"px4": ("px4_mocap", "px4-sih"), "ardupilot": ("ardupilot_mocap", "ardupilot-quad")}
OBSERVER = [
    "controller.thrust_gain.enabled=true",
    "controller.thrust_gain.method=observer",
    "controller.thrust_gain.scale_loop4=true",
]
# Loops 2 and 4 in the vehicle's newtons at every b_hat on ArduPilot; on PX4 SIH (whose limits
# leave 15 % over the hover thrust at thrust scale 0.7) not sped up below b_hat = 1.
FEEDBACK = {"px4": "no-boost", "ardupilot": "full"}


def observer(which: str) -> list[str]:
    return [*OBSERVER, f"controller.thrust_gain.observer_feedback={FEEDBACK[which]}"]


class Supervised:
    """The configured controller with the runtime's supervisor in front of every step (assess on
    the state the controller gets, then record the command); the first abort stops the run."""

    def __init__(self, cfg: Config) -> None:
        self.inner: Controller = make_controller(cfg)
        self.name = self.inner.name
        self.sup = Supervisor(cfg)
        self.L = cfg.vehicle.cable_length
        self.abort: tuple[float, str, str] | None = None
        self.peak = 0.0
        self.k = 0

    def __getattr__(self, name: str):  # set_engage_hover, thrust_gain, ...
        return getattr(self.inner, name)

    def reset(self, state: SlungState, ref: RefPoint) -> None:
        self.inner.reset(state, ref)
        self.sup.engage(state.t)

    def step(self, state: SlungState, ref: RefPoint, dt: float) -> ControlCommand:
        self.k += 1
        e = Estimate(state.t, self.k, state, True, True, True, True, True, self.L)
        h = self.sup.assess(state.t, e, True, True, None)
        if h.level == ABORT:
            self.abort = (state.t, self.sup.abort_check or "", h.reason)
            raise FloatingPointError(f"supervisor abort: {h.reason}")
        c = self.inner.step(state, ref, dt)
        self.sup.record_command(state.t, c)
        self.peak = max(self.peak, math.sqrt(sum(x * x for x in c.e_p)))
        return c


def engagement(
    which: str, mission: str, *sets: str, duration: float = 12.0
) -> tuple[Supervised, dict]:
    """One engagement of a deployment as companion run flies it: the load at rest at the mission's
    start, the controller's reference blending into the mission over mission.blend_s."""
    name, preset = PRESETS[which]
    base = load_config(name, list(sets), vehicle_preset=preset).config
    m = base.mission
    c = (0.0, 0.0, -1.2)
    if mission == "circle":
        ref = {"kind": "circle", "center": list(c), "radius": m.reference.radius,
               "omega": m.reference.omega, "climb_rate": 0.0}  # fmt: skip
        p0 = [c[0] + m.reference.radius, c[1], c[2]]
    else:
        ref = {"kind": "hover", "point": list(c)}
        p0 = list(c)
    data = base.model_dump()
    data["scenario"] = {
        "name": f"engage-{mission}",
        "duration": duration,
        "reference": ref,
        "initial": {"p_L": p0},
        "steady_after": 6.0,
    }
    data["sim"]["engage_blend_s"] = m.blend_s
    cfg = Config.model_validate(data)
    ctrl = Supervised(cfg)
    res = simulate(cfg, controller=ctrl)
    r = res.record
    n = len(r.t)
    e = [math.dist(r.p_L[i], r.p_d[i]) for i in range(n)]
    late = [x for t, x in zip(r.t, e) if t >= 6.0]
    out = {
        "diverged": res.diverged,
        "peak_engage_m": max(x for t, x in zip(r.t, e) if t < 6.0),
        "rmse_after_6s": math.sqrt(sum(x * x for x in late) / max(len(late), 1)),
        "abort": ctrl.abort,
    }
    return ctrl, out


# PX4 at thrust scale 0.7 is left out (hovering at 87 % of limits.thrust_max it engages the
# circle with a 0.9 m peak; test_thrust_deploy.py), and so are 40 ms on PX4, and 20 ms at 0.7:
# the px4_mocap profile loses
# the load there with or without the thrust-gain estimate (a floor-margin or 1 m tracking abort
# 1.3-2.9 s after engaging, never the growth check; docs/engage.md): the profile's delay
# margin, which `companion design` is to give.
GRID = (
    [("px4", m, lat, ts) for m in ("hover", "circle") for lat, ts in
     ((0.0, 0.8), (0.0, 1.3), (0.02, 1.0), (0.02, 1.3))]
    + [("ardupilot", m, lat, ts) for m in ("hover", "circle") for lat in (0.0, 0.04)
       for ts in (0.7, 1.3)]
)  # fmt: skip


@pytest.mark.parametrize(("which", "mission", "lat", "ts"), GRID)
def test_normal_engagements_are_bounded_and_trip_no_check(which, mission, lat, ts) -> None:
    ctrl, out = engagement(
        which,
        mission,
        *observer(which),
        f"plant.delays.mocap_latency_s={lat}",
        f"plant.thrust_scale={ts}",
    )
    assert out["abort"] is None, out
    assert not out["diverged"], out
    # Bounded: the error against the controller's (blended) reference, what the supervisor
    # watches, stays at half its 1 m bound; the flight settles after the blend.
    assert ctrl.peak < 0.5, (ctrl.peak, out)
    assert out["rmse_after_6s"] < 0.35, out
    assert ctrl.sup.events == []


def test_the_grace_is_what_keeps_the_growth_check_quiet_on_the_circle() -> None:
    """ardupilot_mocap as shipped (no thrust-gain estimate) engaging the circle at thrust scale
    0.7: the old growth check (no grace) reads the engagement's rising error as growth and aborts
    4 s in, as on PX4 SIH (firmware.md); with the grace the flight goes on."""
    _, new = engagement("ardupilot", "circle", "plant.thrust_scale=0.7")
    _, old = engagement(
        "ardupilot", "circle", "plant.thrust_scale=0.7", "supervisor.track_growth_grace=0"
    )
    assert new["abort"] is None and not new["diverged"], new
    assert old["abort"] is not None and old["abort"][1] == "tracking_growth", old
    assert 3.9 < old["abort"][0] < 4.2, old


@pytest.mark.parametrize("blend", [0.0, 3.0])
@pytest.mark.parametrize("which", list(PRESETS))
def test_k_omega_40_is_still_handed_back(which: str, blend: float) -> None:
    ctrl, out = engagement(
        which,
        "circle",
        "controller.gains.k_omega=40",
        f"mission.blend_s={blend}",
        duration=15.0,
    )
    assert out["abort"] is not None, out
    t, check, _ = out["abort"]
    assert t < 12.0, out
