"""Unit tests of the runtime's pure modules: estimation, supervisor, state machine, flight log."""

from __future__ import annotations

import csv
import math
import random
from dataclasses import dataclass

import pytest

from companion.config import Config
from companion.runtime.estimation import (
    Estimator,
    KinematicFilter3,
    cable_tension,
    thrust_dir_of,
)
from companion.runtime.flightlog import COLUMNS, CycleRecord, FlightLog, summary_line
from companion.runtime.statemachine import (
    CONTROL,
    HOLD,
    HOVER,
    NONE,
    FlightStateMachine,
    Inputs,
    Phase,
)
from companion.runtime.supervisor import ABORT, OK, STOP, WAIT, Supervisor
from companion.types import SlungState


@dataclass
class Pose:
    valid: bool
    p: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass
class Frame:
    seq: int
    t_sender: float | None
    t_recv: float
    vehicle: Pose | None
    load: Pose | None


def cfg(**over: object) -> Config:
    c = Config()
    c.vehicle.cable_length = 0.4
    for k, v in over.items():
        sec, key = k.split("__")
        setattr(getattr(c, sec), key, v)
    return c


# -- estimation ----------------------------------------------------------------------------------
def test_filter_tracks_constant_velocity_without_lag_and_with_jittered_dt() -> None:
    f = KinematicFilter3(8.0)
    rng = random.Random(1)
    t = 0.0
    for _ in range(300):
        t += 0.008 + rng.uniform(-0.003, 0.003)
        f.update(t, (1.0 * t, -2.0 * t, 0.5))
    assert f.v == pytest.approx((1.0, -2.0, 0.0), abs=1e-6)


def test_filter_smooths_noise_better_than_finite_differences() -> None:
    f = KinematicFilter3(8.0)
    rng = random.Random(2)
    dt, sigma = 1 / 120, 0.001
    errs, fd = [], []
    prev = None
    for k in range(1, 1200):
        t = k * dt
        z = (0.3 * t + rng.gauss(0, sigma), 0.0, 0.0)
        f.update(t, z)
        if k > 50:
            errs.append(f.v[0] - 0.3)
            fd.append((z[0] - prev) / dt - 0.3)
        prev = z[0]
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    rms_fd = math.sqrt(sum(e * e for e in fd) / len(fd))
    assert rms < 0.35 * rms_fd


def test_filter_ignores_old_samples_and_restarts_after_gap() -> None:
    f = KinematicFilter3(8.0)
    for k in range(10):
        f.update(k * 0.01, (k * 0.01, 0.0, 0.0))
    assert not f.update(0.05, (5.0, 0.0, 0.0))  # out of order: not used
    assert f.update(2.0, (7.0, 0.0, 0.0))  # long gap: restart at the sample, unknown velocity
    assert f.x == (7.0, 0.0, 0.0) and f.v == (0.0, 0.0, 0.0) and not f.warm


def _swing(t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    # Quadrotor moving along x at 0.5 m/s, cable swinging in the x-z plane.
    th = 0.2 * math.sin(3.0 * t)
    p_Q = (0.5 * t, 0.0, -1.5)
    p_L = (p_Q[0] + 0.4 * math.sin(th), 0.0, p_Q[2] + 0.4 * math.cos(th))
    return p_Q, p_L


def test_estimator_state_cable_direction_and_rate() -> None:
    est = Estimator(cfg())
    e = None
    for k in range(400):
        t = k / 200
        p_Q, p_L = _swing(t)
        e = est.update(Frame(k, t, t + 0.001, Pose(True, p_Q), Pose(True, p_L)))
    assert e is not None and e.valid and e.flags() == ""
    s = e.state
    assert s is not None
    t = 399 / 200
    th = 0.2 * math.sin(3.0 * t)
    thd = 0.6 * math.cos(3.0 * t)
    assert s.q == pytest.approx((math.sin(th), 0.0, math.cos(th)), abs=1e-9)
    # q = (sin th, 0, cos th) -> omega = q x q_dot = (0, thd, 0) ... sign: q x dq/dt.
    assert s.omega[1] == pytest.approx(thd, abs=0.08)
    assert abs(sum(a * b for a, b in zip(s.omega, s.q, strict=True))) < 1e-9
    assert s.v_Q[0] == pytest.approx(0.5, abs=1e-3)
    assert s.t == pytest.approx(t + 0.001)


def test_estimator_flags() -> None:
    est = Estimator(cfg())
    for k in range(5):
        e = est.update(
            Frame(k, k * 0.01, k * 0.01, Pose(True, (0, 0, -1.5)), Pose(True, (0, 0, -1.1)))
        )
    assert e.valid
    e = est.update(Frame(6, 0.06, 0.06, Pose(True, (0, 0, -1.5)), Pose(False, (0, 0, -1.1))))
    assert not e.valid and e.state is None and "load" in e.flags()
    e = est.update(Frame(7, 0.07, 0.07, None, Pose(True, (0, 0, -1.1))))
    assert not e.valid and "vehicle" in e.flags()
    e = est.update(Frame(8, 0.08, 0.08, Pose(True, (0, 0, -1.5)), Pose(True, (0, 0, -1.45))))
    assert e.tracked and not e.cable_ok and not e.valid and "cable" in e.flags()
    e = est.update(Frame(9, 0.09, 0.09, Pose(True, (0, 0, -1.5)), Pose(True, (math.nan, 0, 0))))
    assert not e.valid


def test_thrust_dir_and_tension() -> None:
    assert thrust_dir_of((1.0, 0.0, 0.0, 0.0)) == pytest.approx((0.0, 0.0, -1.0))
    s = SlungState(0.0, (0, 0, -1), (0, 0, 0), (0, 0, 1), (0, 0, 0), (0, 0, -1.4), (0, 0, 0))
    m_Q, m_L, g = 0.5, 0.05, 9.81
    T = cable_tension(s, (0, 0, -(m_Q + m_L) * g), m_Q, m_L, 0.4)
    assert T == pytest.approx(m_L * g)
    # Thrust giving the quadrotor more than g upward... only a lighter push: load falls freely.
    assert cable_tension(s, (0, 0, 0.0), m_Q, m_L, 0.4) == pytest.approx(0.0)


# -- supervisor ----------------------------------------------------------------------------------
def _est(sup_cfg: Config, t: float, p_L=(0.0, 0.0, -1.1), p_Q=(0.0, 0.0, -1.5), load_ok=True):
    est = Estimator(sup_cfg)
    e = None
    for k in range(4):
        tk = t - 0.03 + k * 0.01
        e = est.update(Frame(k, tk, tk, Pose(True, p_Q), Pose(load_ok, p_L)))
    return e


def test_supervisor_mocap_hold_then_abort_with_reasons() -> None:
    c = cfg()
    sup = Supervisor(c)
    e = _est(c, 1.0)
    assert sup.assess(1.0, e, True, True, 0.5).level == OK
    assert sup.assess(1.05, e, True, True, 0.5).level == OK
    assert sup.assess(1.15, e, True, True, 0.5).level == "hold"
    h = sup.assess(1.51, e, True, True, 0.5)
    assert h.level == ABORT and "stale" in h.reason
    # Latched while engaged even if mocap comes back.
    assert sup.assess(1.52, _est(c, 1.52), True, True, 0.5).level == ABORT
    assert [ev.new for ev in sup.events] == ["hold", "abort"]


def test_supervisor_before_engagement_waits_instead_of_aborting() -> None:
    c = cfg()
    sup = Supervisor(c)
    assert sup.assess(0.0, None, True, False).level == WAIT
    assert sup.assess(1.0, _est(c, 1.0), True, False).level == OK
    assert sup.assess(1.0, _est(c, 1.0), False, False).level == STOP


def test_supervisor_geofence_slack_and_tilt() -> None:
    c = cfg()
    sup = Supervisor(c)
    h = sup.assess(1.0, _est(c, 1.0, p_L=(6.0, 0, -1.1), p_Q=(6.0, 0, -1.5)), True, True, 0.5)
    assert h.level == ABORT and "geofence" in h.reason
    sup = Supervisor(c)
    e = _est(c, 1.0)
    assert sup.assess(1.0, e, True, True, 0.01).level == "hold"  # low tension: debounce
    assert sup.assess(1.1, _est(c, 1.1), True, True, 0.01).level == "hold"
    h = sup.assess(1.21, _est(c, 1.21), True, True, 0.01)
    assert h.level == ABORT and "slack" in h.reason
    sup = Supervisor(c)
    assert sup.assess(0.95, _est(c, 0.95), True, True, 0.5).level == OK
    e = _est(c, 1.0, p_L=(0, 0, -1.45))  # cable 0.05 m: the load sits on something
    assert sup.assess(1.0, e, True, True, 0.5).level == "hold"
    assert sup.assess(1.25, _est(c, 1.25, p_L=(0, 0, -1.45)), True, True, 0.5).level == ABORT
    sup = Supervisor(c)
    e = _est(c, 1.0)
    e.state.thrust_dir = (math.sin(1.2), 0.0, -math.cos(1.2))
    assert "attitude" in sup.assess(1.0, e, True, True, 0.5).reason


@dataclass
class SP:
    q: tuple[float, float, float, float]
    thrust_norm: float
    thrust_n: float


def test_gate_rejects_nonfinite_and_clamps() -> None:
    c = cfg()
    sup = Supervisor(c)
    assert sup.gate(SP((math.nan, 0, 0, 0), 0.5, 3.0)) is None
    assert sup.gate(SP((1, 0, 0, 0), math.inf, 3.0)) is None
    out = sup.gate(SP((2.0, 0, 0, 0), 1.5, 3.0))
    assert out.q == (1.0, 0.0, 0.0, 0.0) and out.thrust == c.thrust_model.throttle_max
    # 60 deg roll -> clamped to tilt_max, heading kept.
    r = math.radians(60) / 2
    out = sup.gate(SP((math.cos(r), math.sin(r), 0, 0), 0.5, 3.0))
    assert out.tilt_deg == pytest.approx(c.limits.tilt_max_deg)
    w, x, y, z = out.q
    assert math.degrees(2 * math.atan2(x, w)) == pytest.approx(c.limits.tilt_max_deg, abs=1e-6)
    assert abs(y) < 1e-9 and abs(z) < 1e-9
    assert abs(math.sqrt(w * w + x * x + y * y + z * z) - 1) < 1e-12
    assert sup.last_safe is out
    assert sup.gate(SP((0.0, 1.0, 0.0, 0.0), 0.5, 3.0)) is None  # upside down


# -- state machine -------------------------------------------------------------------------------
def _inp(t, link=True, in_mode=False, armed=True, health="ok", mode="posctl", reason="", speed=0.0):
    return Inputs(t, link, in_mode, armed, health, reason, mode, speed)


def _to_request(sm: FlightStateMachine) -> float:
    assert sm.step(_inp(0.0, link=False)).stream == NONE
    assert sm.step(_inp(0.1, health="wait")).stream == NONE
    assert sm.phase == Phase.WAIT_MOCAP
    assert sm.step(_inp(0.2)).stream == HOVER
    assert sm.phase == Phase.PRESTREAM
    t = 0.2
    while True:
        t += 0.01
        a = sm.step(_inp(t))
        assert a.stream == HOVER
        if a.request_mode:
            return t


def test_statemachine_main_flow_px4() -> None:
    c = cfg()
    sm = FlightStateMachine(c)
    t = _to_request(sm)
    assert t - 0.2 >= c.mission.prestream_s >= 1.0
    assert sm.phase == Phase.REQUEST_MODE
    a = sm.step(_inp(t + 0.01))
    assert a.stream == HOVER and a.request_mode is None  # requested once only
    a = sm.step(_inp(t + 0.05, in_mode=True, mode="offboard"))
    assert a.engage and a.stream == CONTROL and sm.phase == Phase.ENGAGED
    assert sm.step(_inp(t + 0.06, in_mode=True, health="hold")).stream == HOLD
    a = sm.step(_inp(t + 0.07, in_mode=True, health="abort", reason="mocap lost"))
    assert a.handback == "posctl" and a.stream == HOLD and sm.phase == Phase.HANDBACK
    assert sm.step(_inp(t + 0.08, in_mode=True, health="abort")).handback is None
    a = sm.step(_inp(t + 0.1, in_mode=False))
    assert a.finished and sm.phase == Phase.ABORT and "mocap lost" in sm.final_reason
    assert sm.aborts == 1


def test_statemachine_pilot_takeover_stops_at_once_and_never_rerequests() -> None:
    sm = FlightStateMachine(cfg(mavlink__autopilot="ardupilot"))
    t = _to_request(sm)
    assert sm.target_mode == "guided"
    sm.step(_inp(t + 0.05, in_mode=True, mode="guided"))
    a = sm.step(_inp(t + 0.06, in_mode=False, mode="loiter"))
    assert a.stream == NONE and a.finished and a.request_mode is None and a.handback is None
    assert sm.phase == Phase.DONE and "loiter" in sm.final_reason
    for k in range(10):
        a = sm.step(_inp(t + 0.1 + k, in_mode=k % 2 == 0))
        assert a.stream == NONE and a.request_mode is None


def test_statemachine_mission_end_hands_back_and_times_out() -> None:
    c = cfg()
    c.mission.duration = 1.0
    sm = FlightStateMachine(c)
    t = _to_request(sm)
    sm.step(_inp(t, in_mode=True))
    assert sm.step(_inp(t + 0.5, in_mode=True)).stream == CONTROL
    a = sm.step(_inp(t + 1.0, in_mode=True))
    assert a.handback == "posctl" and a.stream == CONTROL
    assert sm.step(_inp(t + 2.0, in_mode=True)).stream == CONTROL
    a = sm.step(_inp(t + 3.1, in_mode=True))  # hand-back never confirmed: stop anyway
    assert a.finished and sm.phase == Phase.DONE


def test_statemachine_refused_mode_link_loss_and_disarmed() -> None:
    sm = FlightStateMachine(cfg())
    t = _to_request(sm)
    sm.on_mode_result(t, False)
    assert sm.step(_inp(t + 0.1)).finished and sm.phase == Phase.ABORT
    # Disarmed vehicle without mavlink.arm: wait for the pilot.
    sm = FlightStateMachine(cfg())
    sm.step(_inp(0.0))
    sm.step(_inp(0.1, armed=False))
    assert sm.phase == Phase.WAIT_MOCAP
    # Heartbeat lost while engaged: stop, then end when it comes back in another mode.
    sm = FlightStateMachine(cfg())
    t = _to_request(sm)
    sm.step(_inp(t, in_mode=True))
    assert sm.step(_inp(t + 0.1, link=False, in_mode=True)).stream == NONE
    assert sm.phase == Phase.LINK_LOST
    assert sm.step(_inp(t + 2.0, link=True, in_mode=False)).finished
    assert sm.phase == Phase.ABORT


def test_statemachine_arm_and_operator_stop() -> None:
    c = cfg()
    c.mavlink.arm = True
    sm = FlightStateMachine(c)
    t = _to_request(sm)
    a = sm.step(_inp(t + 0.05, in_mode=True, armed=False))
    assert a.arm and not a.engage
    assert not sm.step(_inp(t + 0.06, in_mode=True, armed=False)).arm
    assert sm.step(_inp(t + 0.2, in_mode=True, armed=True)).engage
    sm.request_end("SIGINT")
    a = sm.step(_inp(t + 0.3, in_mode=True))
    assert a.handback == "posctl" and sm.phase == Phase.HANDBACK
    assert sm.step(_inp(t + 0.4, in_mode=False)).finished and sm.phase == Phase.DONE


def test_statemachine_dry_run_engages_without_mode() -> None:
    sm = FlightStateMachine(cfg(), dry_run=True)
    sm.step(_inp(0.0, link=False))
    sm.step(_inp(0.1, link=False))
    t = 0.1
    while sm.phase != Phase.ENGAGED:
        t += 0.01
        a = sm.step(_inp(t, link=False))
        assert a.request_mode is None
    assert sm.step(_inp(t + 0.01, link=False)).stream == CONTROL


# -- flight log ----------------------------------------------------------------------------------
def test_flightlog_csv_and_summary(tmp_path) -> None:
    path = tmp_path / "f.csv"
    fl = FlightLog(path)
    for k in range(100):
        fl.write(
            CycleRecord(
                t=k * 0.01,
                phase="ENGAGED" if k >= 50 else "PRESTREAM",
                supervisor="ok",
                mode="offboard",
                armed=True,
                seq=k,
                p_L=(0.0, 0.0, -1.0),
                e_p=(0.1, 0.0, 0.0) if k >= 50 else None,
                sp_q=(1.0, 0.0, 0.0, 0.0),
                sp_thrust=0.5,
                sent=True,
                late=k == 3,
                latency_ms=0.2,
                flags="a,b",
            )
        )
    fl.close()
    rows = list(csv.reader(path.open()))
    assert rows[0] == COLUMNS and len(rows) == 101
    assert all(len(r) == len(COLUMNS) for r in rows)
    s = fl.summary(result="done", reason="x", aborts=0)
    assert s["cycles"] == 100 and s["late_cycles"] == 1 and s["rmse_m"] == pytest.approx(0.1)
    assert s["latency_p50_ms"] == pytest.approx(0.2, abs=0.0101)  # 10 us histogram bins
    assert "rmse 0.100 m" in summary_line(s)


def test_statemachine_pilot_engage_never_requests_the_mode() -> None:
    """mission.engage: pilot: pre-stream forever, engage only on the pilot's switch."""
    sm = FlightStateMachine(cfg(mission__engage="pilot"))
    sm.step(_inp(0.0))
    sm.step(_inp(0.1))
    assert sm.phase == Phase.PRESTREAM
    t = 0.1
    for _ in range(500):  # 5 s: far past prestream_s, still waiting, never asking
        t += 0.01
        a = sm.step(_inp(t))
        assert a.stream == HOVER and a.request_mode is None
    assert sm.phase == Phase.PRESTREAM
    a = sm.step(_inp(t + 0.01, in_mode=True, mode="offboard"))
    assert a.engage and a.stream == CONTROL and sm.phase == Phase.ENGAGED
    # A pilot switch right after the app starts (before a full pre-stream) does not engage yet.
    sm2 = FlightStateMachine(cfg(mission__engage="pilot"))
    sm2.step(_inp(0.0))
    sm2.step(_inp(0.1))
    assert not sm2.step(_inp(0.2, in_mode=True, mode="offboard")).engage


def test_statemachine_prestream_in_the_companion_mode_hands_back_when_not_ready() -> None:
    """Pre-streaming with the autopilot already in GUIDED (the pilot switched early): losing
    readiness hands back instead of going silent (real ArduPilot SITL flew the last pre-stream
    set point until GUID_TIMEOUT)."""
    sm = FlightStateMachine(cfg(mavlink__autopilot="ardupilot", mission__engage="pilot"))
    sm.step(_inp(0.0))
    sm.step(_inp(0.1))
    assert sm.phase == Phase.PRESTREAM
    a = sm.step(_inp(0.2, in_mode=True, mode="guided", health="wait", reason="geofence"))
    assert sm.phase == Phase.HANDBACK and a.stream == HOVER
    assert a.handback == sm.cfg.mavlink.handback_mode
    assert not sm.step(_inp(0.3, in_mode=False, mode="loiter")).engage
    assert sm.phase == Phase.ABORT and "geofence" in sm.final_reason
    # Not in our mode: back to waiting, nothing to hand back.
    sm2 = FlightStateMachine(cfg(mavlink__autopilot="ardupilot", mission__engage="pilot"))
    sm2.step(_inp(0.0))
    sm2.step(_inp(0.1))
    a = sm2.step(_inp(0.2, mode="loiter", health="wait", reason="geofence"))
    assert sm2.phase == Phase.WAIT_MOCAP and a.handback is None and a.stream == NONE


def test_latency_histogram_is_fixed_memory_and_accurate() -> None:
    from companion.runtime.flightlog import LatencyHistogram

    h = LatencyHistogram()
    rng = random.Random(5)
    xs = [rng.expovariate(1 / 0.4) for _ in range(20000)] + [float("nan"), -1.0, 80.0]
    for x in xs:
        h.add(x)
    good = sorted(x for x in xs if x >= 0)
    assert h.n == len(good)
    for p in (50, 99):
        exact = good[math.ceil(p / 100 * len(good)) - 1]
        assert exact <= h.percentile(p) <= exact + h.BIN_MS + 1e-12
    assert len(h.counts) == h.N_BINS + 1  # no growth with the number of samples
    assert h.percentile(100) == math.inf  # the 80 ms sample is in the overflow bin


def _prestreamed(sm: FlightStateMachine) -> float:
    """To PRESTREAM at t = 0.2 with the vehicle at rest; returns that time."""
    sm.step(_inp(0.0, link=False))
    sm.step(_inp(0.1, health="wait"))
    assert sm.step(_inp(0.2)).stream == HOVER and sm.phase == Phase.PRESTREAM
    return 0.2


def test_statemachine_requests_the_mode_only_once_the_vehicle_holds_still() -> None:
    c = cfg()
    assert c.mission.engage_max_speed == 0.15
    sm = FlightStateMachine(c)
    t0 = _prestreamed(sm)
    t = t0
    # Drifting at 0.3 m/s well past the pre-stream: keep pre-streaming, request nothing.
    while t < t0 + c.mission.prestream_s + 5.0:
        t += 0.01
        a = sm.step(_inp(t, speed=0.3))
        assert a.stream == HOVER and a.request_mode is None
    assert sm.phase == Phase.PRESTREAM
    a = sm.step(_inp(t + 0.01, speed=None))  # no estimate of the speed: not settled either
    assert a.request_mode is None
    a = sm.step(_inp(t + 0.02, speed=0.14))
    assert a.request_mode == "offboard" and sm.phase == Phase.REQUEST_MODE


def test_statemachine_ends_without_engaging_when_the_vehicle_never_settles() -> None:
    c = cfg()
    sm = FlightStateMachine(c)
    t = _prestreamed(sm)
    end = t + c.mission.prestream_s + c.mission.engage_settle_timeout_s
    while not sm.terminal:
        t += 0.05
        a = sm.step(_inp(t, speed=0.4))
        assert a.request_mode is None and a.engage is False
    assert sm.phase == Phase.DONE and end <= t <= end + 0.06
    assert "engage_max_speed" in sm.final_reason and "0.40 m/s" in sm.final_reason


def test_statemachine_speed_gate_off_and_pilot_engage() -> None:
    c = cfg()
    c.mission.engage_max_speed = None
    sm = FlightStateMachine(c)
    t = _prestreamed(sm) + c.mission.prestream_s + 0.01
    assert sm.step(_inp(t, speed=2.0)).request_mode == "offboard"
    # The pilot's own switch is the pilot's call: not gated on the speed.
    c = cfg()
    c.mission.engage = "pilot"
    sm = FlightStateMachine(c)
    t = _prestreamed(sm) + c.mission.prestream_s + 0.01
    a = sm.step(_inp(t, in_mode=True, mode="offboard", speed=0.5))
    assert a.engage and sm.phase == Phase.ENGAGED
