"""The supervisor's divergence checks (issue 9 item 5): hand back *before* a crash.

Each abort fires with its reason on a scripted estimate/command sequence; none fires on the
nominal closed loop (the truth plant flown by the demo's controller through the runtime's set-point
converter and gate) in hover, on the circle, or blending in from 0.5 m away; a divergent gain set
is handed back high above the floor, in the pure closed loop and with the companion and the
simulated vehicle as two real processes.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from companion.config import Config, load_config
from companion.config.core import ReferenceConfig
from companion.control.base import make_controller
from companion.control.setpoint import SetpointConverter
from companion.model.plant import SlungLoadPlant
from companion.reference import Blended, Reference, make_reference
from companion.runtime.estimation import Estimate
from companion.runtime.supervisor import (
    ABORT,
    CHECK_FLOOR,
    CHECK_GROWTH,
    CHECK_SATURATION,
    CHECK_SWING,
    CHECK_TRACKING,
    CHECK_VZ,
    OK,
    WAIT,
    Health,
    Supervisor,
    stopping_distance,
)
from companion.types import ControlCommand, SlungState, Vec3

L = 0.6  # cable length of the scripted sequences (the demo's)
DT = 0.01  # 100 Hz control


def room(*sets: str) -> Config:
    """The defaults (a mocap room, floor at z = 0) with a 0.6 m cable and a tall geofence."""
    base = ["vehicle.cable_length=0.6", "supervisor.geofence_min=[-9, -9, -9]"]
    return load_config(None, [*base, *sets]).config


def est(t: float, p_Q: Vec3, v_Q: Vec3 = (0, 0, 0), swing_deg: float = 0.0) -> Estimate:
    """A valid estimate: the load hangs ``L`` below the vehicle at ``swing_deg`` from the vertical
    (in the x-z plane), moving with the vehicle."""
    a = math.radians(swing_deg)
    q = (math.sin(a), 0.0, math.cos(a))
    p_L = (p_Q[0] + L * q[0], p_Q[1], p_Q[2] + L * q[2])
    st = SlungState(t, p_L, v_Q, q, (0.0, 0.0, 0.0), p_Q, v_Q)
    return Estimate(t, int(t * 1000), st, True, True, True, True, True, L)


def cmd(e: float = 0.0, saturated: bool = False) -> ControlCommand:
    return ControlCommand(
        (0.0, 0.0, -2.5), 2.5, (1.0, 0.0, 0.0, 0.0), (e, 0.0, 0.0), saturated=saturated
    )


def first_abort(
    sup: Supervisor,
    steps: Iterator[tuple[float, Estimate, ControlCommand | None]],
    engaged: bool = True,
) -> tuple[float, Health, Estimate] | None:
    """Run ``(t, estimate, command)`` steps the way the runtime does (assess, then the controller's
    command); the first abort (or wait, when not engaged) with its time and estimate."""
    bad = ABORT if engaged else WAIT
    for t, e, c in steps:
        h = sup.assess(t, e, True, engaged, 0.5)
        if h.level == bad:
            return t, h, e
        if c is not None:
            sup.record_command(t, c)
    return None


def engaged_sup(cfg: Config, t0: float = 0.0) -> Supervisor:
    sup = Supervisor(cfg)
    sup.engage(t0)
    return sup


def times(t_end: float, t0: float = 0.0) -> Iterator[float]:
    for k in range(int(round((t_end - t0) / DT)) + 1):
        yield t0 + k * DT


# -- floor margin --------------------------------------------------------------------------------
def test_stopping_distance_is_the_sqrt_controller_rule() -> None:
    # P = 1/s, 2.5 m/s^2: linear up to 2.5 m/s, then a/(2P^2) + v^2/(2a).
    assert stopping_distance(0.0, 1.0, 2.5) == 0.0
    assert stopping_distance(1.0, 1.0, 2.5) == pytest.approx(1.0)
    assert stopping_distance(2.5, 1.0, 2.5) == pytest.approx(2.5)
    assert stopping_distance(4.0, 1.0, 2.5) == pytest.approx(1.25 + 16.0 / 5.0)
    # Continuous at the switch.
    assert stopping_distance(2.5 - 1e-9, 1.0, 2.5) == pytest.approx(2.5, abs=1e-6)


def test_predicted_floor_abort_fires_while_still_high_when_descending_at_2_m_s() -> None:
    sup = engaged_sup(room("supervisor.vz_max_m_s.vehicle=null", "supervisor.vz_max_m_s.load=null"))
    v = 2.0
    steps = ((t, est(t, (0.0, 0.0, -5.0 + v * t), (0.0, 0.0, v)), cmd()) for t in times(3.0))
    t, h, e = first_abort(sup, steps)
    assert sup.check == CHECK_FLOOR
    assert h.reason.startswith("floor margin: load") and "descending 2.00 m/s" in h.reason
    h_load, h_veh = -e.state.p_L[2], -e.state.p_Q[2]
    # Stop from 2 m/s: 0.2 s reaction + 2.0 m (v/P) -> the load hands back 2.4 m above its margin.
    assert h_load == pytest.approx(0.2 + 0.2 * v + 2.0, abs=v * DT + 1e-9)
    assert h_veh > 3.0 and h_load > 10 * 0.2  # far above both margins, not at them
    # The same descent at 0.5 m/s hands back lower: the prediction scales with the speed.
    sup = engaged_sup(room())
    steps = ((t, est(t, (0.0, 0.0, -3.0 + 0.5 * t), (0.0, 0.0, 0.5)), cmd()) for t in times(6.0))
    t, h, e = first_abort(sup, steps)
    assert sup.check == CHECK_FLOOR
    assert -e.state.p_L[2] == pytest.approx(0.2 + 0.1 + 0.5, abs=0.5 * DT + 1e-9)


def test_floor_margin_at_rest_and_per_body_and_before_engagement() -> None:
    cfg = room()
    assert engaged_sup(cfg).assess(0.0, est(0.0, (0, 0, -0.85)), True, True).level == OK
    h = engaged_sup(cfg).assess(0.0, est(0.0, (0, 0, -0.75)), True, True)  # load 0.15 m up
    assert h.level == ABORT and h.reason == "floor margin: load 0.15 m above the floor < 0.2 m"
    # The vehicle's own margin (a load hanging beside it, say), and a floor that is not at z = 0.
    cfg = room("supervisor.floor_margin_m.load=null", "supervisor.floor_z=-1.0")
    h = engaged_sup(cfg).assess(0.0, est(0.0, (0, 0, -1.45)), True, True)
    assert h.level == ABORT and h.reason.startswith("floor margin: vehicle 0.45 m above the floor")
    # Not engaged: not ready to engage (and it does not latch).
    sup = Supervisor(room())
    h = sup.assess(0.0, est(0.0, (0, 0, -0.75)), True, False)
    assert h.level == WAIT and "floor margin" in h.reason
    assert sup.assess(0.1, est(0.1, (0, 0, -1.5)), True, False).level == OK


# -- swing, vertical speed -----------------------------------------------------------------------
def test_swing_abort_needs_the_angle_held() -> None:
    cfg = room()
    # A 0.15 s excursion to 60 deg, then hanging again: no abort.
    sup = engaged_sup(cfg)
    steps = ((t, est(t, (0, 0, -2.0), swing_deg=60.0 if 0.5 <= t < 0.65 else 10.0), cmd())
             for t in times(2.0))  # fmt: skip
    assert first_abort(sup, steps) is None
    # Held at 50 deg: abort 0.2 s after it crossed 45.
    sup = engaged_sup(cfg)
    steps = ((t, est(t, (0, 0, -2.0), swing_deg=50.0 if t >= 0.5 else 10.0), cmd())
             for t in times(2.0))  # fmt: skip
    t, h, _ = first_abort(sup, steps)
    assert sup.check == CHECK_SWING and t == pytest.approx(0.7)
    assert h.reason == "cable swing 50 deg > 45 deg for 0.20 s"
    # Before engagement a swinging load is "not ready".
    sup = Supervisor(cfg)
    steps = ((t, est(t, (0, 0, -2.0), swing_deg=50.0), None) for t in times(1.0))
    assert "cable swing" in first_abort(sup, steps, engaged=False)[1].reason


def test_vertical_speed_abort_vehicle_climbing_and_load_moving() -> None:
    sup = engaged_sup(room())
    steps = ((t, est(t, (0, 0, -2.0 - 2.0 * t), (0, 0, -2.0)), cmd()) for t in times(1.0))
    t, h, _ = first_abort(sup, steps)
    assert sup.check == CHECK_VZ and t == pytest.approx(0.1)
    assert h.reason == "vertical speed: vehicle 2.00 m/s up > 1.5 m/s for 0.10 s"
    # The load alone (vehicle limit off) at 2.2 m/s up.
    sup = engaged_sup(room("supervisor.vz_max_m_s.vehicle=null"))
    steps = ((t, est(t, (0, 0, -2.0 - 2.2 * t), (0, 0, -2.2)), cmd()) for t in times(1.0))
    t, h, _ = first_abort(sup, steps)
    assert h.reason.startswith("vertical speed: load 2.20 m/s up > 2.0 m/s")
    # 1.4 m/s climbs are fine.
    sup = engaged_sup(room())
    steps = ((t, est(t, (0, 0, -2.0 - 1.4 * t), (0, 0, -1.4)), cmd()) for t in times(1.0))
    assert first_abort(sup, steps) is None


# -- saturation ----------------------------------------------------------------------------------
def test_sustained_saturation_aborts_brief_or_partial_does_not() -> None:
    cfg = room()

    def run(pattern: Callable[[int], bool], t_end: float = 3.0):
        sup = engaged_sup(cfg)
        k = iter(range(10**6))
        steps = ((t, est(t, (0, 0, -2.0)), cmd(saturated=pattern(next(k)))) for t in times(t_end))
        return sup, first_abort(sup, steps)

    # Saturated from the first command: nothing before the window is full, then abort.
    sup, (t, h, _) = run(lambda k: True)
    assert sup.check == CHECK_SATURATION and t == pytest.approx(1.0)
    assert h.reason.startswith("saturation: 100% of the commands over 1 s clipped")
    # 7 of 10 clipped (below 80 %): flies on. 0.5 s fully clipped (a start-up kick): flies on.
    assert run(lambda k: k % 10 < 7)[1] is None
    assert run(lambda k: k < 50)[1] is None
    # 9 of 10 from t = 1 s on: aborts once 80 % of the last second is clipped.
    sup, (t, h, _) = run(lambda k: k >= 100 and k % 10 < 9)
    assert sup.check == CHECK_SATURATION and 1.85 <= t <= 1.95
    # The gate's clamp counts too.
    sup = engaged_sup(cfg)
    for t in times(1.0):
        sup.assess(t, est(t, (0, 0, -2.0)), True, True)
        sup.record_command(t, cmd(), clamped=True)
    assert sup.assess(1.01, est(1.01, (0, 0, -2.0)), True, True).level == ABORT


# -- tracking error ------------------------------------------------------------------------------
def test_tracking_error_bound_needs_the_error_held() -> None:
    cfg = room()
    sup = engaged_sup(cfg)
    steps = ((t, est(t, (0, 0, -2.0)), cmd(1.5 if 1.0 <= t < 1.15 else 0.1)) for t in times(3.0))
    assert first_abort(sup, steps) is None
    sup = engaged_sup(cfg)
    steps = ((t, est(t, (0, 0, -2.0)), cmd(1.2 if t >= 1.0 else 0.1)) for t in times(3.0))
    t, h, _ = first_abort(sup, steps)
    # Judged on the newest command (one cycle old): 0.2 s after it first exceeded, +1 cycle.
    assert sup.check == CHECK_TRACKING and t == pytest.approx(1.21, abs=DT + 1e-9)
    assert h.reason.startswith("tracking error 1.20 m > 1.0 m for 0.2")


def oscillating(amplitude: Callable[[float], float], period: float = 0.6):
    return lambda t: amplitude(t) * abs(math.sin(2 * math.pi * t / period))


def test_growing_tracking_error_aborts_before_the_bound() -> None:
    # The hover failure on real firmware: a swing of period ~0.6 s growing at 35 %/s.
    # Engaged on the trajectory (no blend, so no engagement grace: tests/test_engage.py).
    err = oscillating(lambda t: 0.15 * math.exp(0.35 * t))
    sup = engaged_sup(room("mission.blend_s=0"))
    steps = ((t, est(t, (0, 0, -2.0)), cmd(err(t))) for t in times(8.0))
    t, h, _ = first_abort(sup, steps)
    assert sup.check == CHECK_GROWTH, h.reason
    assert h.reason.startswith("tracking error growing: envelope 0.")
    assert 4.0 <= t <= 4.1 and err(t) < 1.0  # four rising 1 s blocks, well before the 1 m bound
    # A steady oscillation, a decaying one and a slow drift below the floor never trip it.
    for amp in (lambda t: 0.5, lambda t: 0.8 * math.exp(-0.3 * t), lambda t: 0.05 + 0.03 * t):
        sup = engaged_sup(room("mission.blend_s=0"))
        steps = ((t, est(t, (0, 0, -2.0)), cmd(oscillating(amp)(t))) for t in times(8.0))
        assert first_abort(sup, steps) is None


def test_engage_restarts_the_command_windows() -> None:
    sup = engaged_sup(room())
    for t in times(0.9):
        assert sup.assess(t, est(t, (0, 0, -2.0)), True, True).level == OK
        sup.record_command(t, cmd(0.9, saturated=True))
    sup.engage(0.95)  # e.g. a second attempt: what came before does not count
    for t in times(1.9, 0.95):  # without the restart the saturation window is full at t = 1
        h = sup.assess(t, est(t, (0, 0, -2.0)), True, True)
        assert h.level == OK, (t, h.reason)
        sup.record_command(t, cmd(0.1, saturated=True))
    assert sup.assess(1.96, est(1.96, (0, 0, -2.0)), True, True).level == ABORT


# -- closed loop: nominal flights do not trip, a divergent gain set is handed back high ----------
def closed_loop(
    cfg: Config, ref_of: Callable[[Vec3], Reference], p_L0: Vec3, t_end: float
) -> tuple[Supervisor, list[tuple[float, Health, Vec3, Vec3, float]]]:
    """The truth plant flown by the configured controller at 100 Hz, through the runtime's
    set-point converter and gate, with the supervisor watching the truth state as its estimate.
    Stops at the first abort; returns (t, health, p_Q, p_L, |e_p|) per step."""
    plant = SlungLoadPlant(cfg.plant, disturbances=True, seed=1)
    plant.reset(p_L0)
    ctrl, conv, sup = make_controller(cfg), SetpointConverter(cfg), Supervisor(cfg)
    ref = ref_of(p_L0)
    out = []
    for k in range(int(round(t_end / DT))):
        t = k * DT
        st = SlungState(t, plant.p_L, plant.v_L, plant.q, plant.omega, plant.p_Q, plant.v_Q,
                        plant.thrust_dir)  # fmt: skip
        e = Estimate(t, k, st, True, True, True, True, True, cfg.plant.cable_length)
        if k == 0:
            ctrl.reset(st, ref.sample(0.0))
            sup.engage(t)
        h = sup.assess(t, e, True, True, plant.tension)
        if h.level == ABORT:
            out.append((t, h, st.p_Q, st.p_L, math.nan))
            break
        c = ctrl.step(st, ref.sample(t), DT)
        safe = sup.gate(conv.convert(c, None))
        assert safe is not None
        sup.record_command(t, c, safe.modified)
        ep = math.sqrt(sum(x * x for x in c.e_p))
        out.append((t, h, st.p_Q, st.p_L, ep))
        F = c.F
        n = math.sqrt(F[0] ** 2 + F[1] ** 2 + F[2] ** 2)
        plant.step((F[0] / n, F[1] / n, F[2] / n), c.thrust, DT)
    return sup, out


PAPER_DEMO = Path(__file__).parent / "data" / "paper_demo.yaml"


def demo_cfg(*sets: str) -> Config:
    """The paper-plant demo (the paper's vehicle and gains, first-order attitude lag)."""
    return load_config(PAPER_DEMO, list(sets)).config


def hover_at(p: Vec3) -> Callable[[Vec3], Reference]:
    return lambda p_L0: make_reference(ReferenceConfig(kind="hover", point=p))


def circle(p_L0: Vec3) -> Reference:
    return make_reference(demo_cfg().mission.reference)


def blended(target: Callable[[Vec3], Reference]) -> Callable[[Vec3], Reference]:
    """The runtime's engagement: from the load's engage point into the target over 3 s."""
    return lambda p_L0: Blended(p_L0, target(p_L0), 3.0)


@pytest.mark.parametrize(
    ("name", "ref_of", "p_L0"),
    [
        ("hover", hover_at((0.0, 0.0, -1.0)), (0.0, 0.0, -1.0)),
        ("circle", circle, (1.0, 0.0, -1.0)),
        ("blend 0.5 m into the hover", blended(hover_at((0.0, 0.0, -1.0))), (0.5, 0.0, -1.0)),
        ("blend 0.5 m into the circle", blended(circle), (1.0, 0.5, -1.0)),
    ],
)
def test_nominal_flights_never_trip_a_divergence_check(name, ref_of, p_L0) -> None:
    sup, out = closed_loop(demo_cfg(), ref_of, p_L0, 10.0)
    assert all(h.level == OK for _, h, *_ in out), next(h.reason for _, h, *_ in out if h.level)
    assert sup.events == []
    errs = [ep for *_, ep in out]
    if name.startswith("blend"):
        # The blend moved the reference 0.5 m; the error it left stayed below the growth floor.
        assert 0.02 < max(errs[:300]) < 0.3, max(errs[:300])
    assert max(errs[500:]) < 0.15


def test_divergent_gains_are_handed_back_high_above_the_floor() -> None:
    # k_q 20 diverges on the paper plant (the vehicle shoots off, oscillating): the supervisor
    # hands back within half a second, with the load still 0.9 m above the floor.
    sup, out = closed_loop(demo_cfg("controller.gains.k_q=20"), circle, (1.0, 0.0, -1.0), 10.0)
    t, h, p_Q, p_L, _ = out[-1]
    assert h.level == ABORT and sup.abort_check in (CHECK_VZ, CHECK_SATURATION, CHECK_SWING), h
    assert t < 1.0 and -p_Q[2] >= 0.5 and -p_L[2] >= 0.5
    assert min(-q[2] for _, _, q, _, _ in out) >= 0.5


# -- two real processes: companion run + the simulated vehicle -----------------------------------
PY = [sys.executable, "-m", "companion.cli"]
NEW_CHECKS = {CHECK_FLOOR, CHECK_SWING, CHECK_VZ, CHECK_SATURATION, CHECK_TRACKING, CHECK_GROWTH}
# (config, overrides): the paper plant's divergent gains and a mission into the floor, and the
# acceptance case of issue 9: the rigid-body demo (PX4 inner loop) with k_omega 40.
DIVERGENT = {
    "unstable gains, paper plant": (str(PAPER_DEMO), ["controller.gains.k_q=20"]),
    "mission into the floor": (str(PAPER_DEMO), ["mission.reference.climb_rate=-0.6"]),
    "k_omega 40, rigid body + PX4": ("demo", ["controller.gains.k_omega=40"]),
    "k_omega 40, rigid body + ArduPilot": (
        "demo",
        ["controller.gains.k_omega=40", "--autopilot", "ardupilot"],
    ),
}


@pytest.mark.parametrize(("config", "sets"), list(DIVERGENT.values()), ids=list(DIVERGENT))
def test_demo_hands_back_before_the_floor(tmp_path: Path, config: str, sets: list[str]) -> None:
    args = ["demo", "--config", config, "--json", "--no-plot", "--out", str(tmp_path)]
    args += ["--linger", "2"]
    flags = sets[sets.index("--autopilot") :] if "--autopilot" in sets else []
    args += [a for s in sets if s not in flags for a in ("--set", s)] + flags
    out = subprocess.run(PY + args, capture_output=True, text=True, timeout=90)
    d = json.loads(out.stdout.strip().splitlines()[-1])
    assert d["result"] == "ABORT" and d["companion_exit"] == 3, d
    assert d["abort_check"] in NEW_CHECKS, d["reason"]
    assert d["floor_events"] == 0, d  # not during the flight, nor 2 s into the vehicle's own hold
    rows = list(csv.DictReader(open(d["log_path"])))
    handback = next(r for r in rows if r["phase"] == "HANDBACK")
    flown = [r for r in rows if r["phase"] in ("ENGAGED", "HANDBACK") and r["p_Q_z"]]
    assert -float(handback["p_Q_z"]) >= 0.5
    assert min(-float(r["p_Q_z"]) for r in flown) >= 0.5
    assert any(t["to"] == "HANDBACK" and t["why"].startswith("abort: ") for t in d["transitions"])


def test_check_config_warns_when_the_mission_climbs_near_the_vertical_speed_limit() -> None:
    from companion.config import config_warnings

    assert not [w for w in config_warnings(demo_cfg()) if "vz_max" in w]
    warns = config_warnings(demo_cfg("mission.reference.climb_rate=1.3"))
    assert [w for w in warns if "supervisor.vz_max_m_s.vehicle" in w and "1.3 m/s" in w]
