"""``companion run`` end to end over loopback: a real subprocess, real MAVLink bytes to a minimal
test-side autopilot, real QSLM datagrams (spec mocap.md) from a test-side sender."""

from __future__ import annotations

import csv
import os
import signal
import socket
import statistics
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_runtime_harness import (
    ARDUPILOT_CONFIG,
    PX4_CONFIG,
    FakeAutopilot,
    QslmSender,
    free_udp_port,
    quat_norm,
    run_companion,
)

from companion.config import load_config

PX4 = load_config(PX4_CONFIG).config


@pytest.fixture
def peers(request: pytest.FixtureRequest) -> Iterator[dict]:
    """Ports plus started peers; everything is stopped and closed afterwards."""
    made: list = []

    def make(autopilot: str = "px4", **kw) -> tuple[FakeAutopilot, QslmSender, int, int]:
        mav_port, mocap_port = free_udp_port(), free_udp_port()
        ap = FakeAutopilot(autopilot, mav_port, **kw.pop("ap", {})).start()
        tx = QslmSender(mocap_port, **kw).start()
        made.extend([ap, tx])
        return ap, tx, mav_port, mocap_port

    yield {"make": make}
    for p in made:
        p.stop()


def _wait_for(pred, timeout: float, step: float = 0.01) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step)
    return pred()


def _check_setpoints(msgs) -> None:
    tm, lim, v = PX4.thrust_model, PX4.limits, PX4.vehicle
    hover_n = (v.quad_mass + v.load_mass) * v.gravity
    assert msgs
    for r in msgs:
        m = r.msg
        assert m.type_mask == 7
        assert abs(quat_norm(m.q) - 1.0) < 1e-6
        assert tm.throttle_min - 1e-6 <= m.thrust <= tm.throttle_max + 1e-6
        # Back through the linear thrust model: the force stays inside limits.thrust_min..max.
        thrust_n = m.thrust / tm.hover_throttle * hover_n
        assert lim.thrust_min - 1e-3 <= thrust_n <= lim.thrust_max + 1e-3


def _rate(msgs, t0: float, t1: float) -> tuple[float, list[float]]:
    ts = [r.t for r in msgs if t0 <= r.t <= t1]
    gaps = [b - a for a, b in zip(ts, ts[1:], strict=False)]
    return (len(ts) - 1) / (ts[-1] - ts[0]), gaps


def _assert_clock_ticks(app, summary: dict, rate_hz: float) -> list[dict]:  # noqa: ANN001
    """The clock loop's accounting, from the companion's own flight log (returned): between its
    first and last cycle every tick of ``rate_hz`` is a cycle or a counted skip (the first and
    the last cycle are each less than a period late), so cycles + skips = rate x time however
    slow the machine; and no window of 5 periods holds more than 5 cycles + 1 for its edge (a
    late cycle never bunches the next ones to catch up). What rate a Python loop holds on a
    given machine belongs to tools/bench.py, not here."""
    rows = list(csv.DictReader(app.log.open()))
    ts = [float(r["t"]) for r in rows]
    assert len(ts) == summary["cycles"]  # flushed on exit
    ticks = summary["cycles"] + summary["skipped_ticks"] - 1
    assert abs(ticks - rate_hz * (ts[-1] - ts[0])) <= 2.0, (ticks, ts[-1] - ts[0])
    window = 5.0 / rate_hz
    j = 0
    for i, t in enumerate(ts):
        while ts[j] <= t - window:
            j += 1
        assert i - j + 1 <= 6, (t, ts[j : i + 1])
    return rows


def _assert_each_send_arrived(rows: list[dict], sps) -> None:  # noqa: ANN001
    """Every cycle that sent a set point reached the autopilot (loopback loses nothing)."""
    assert len(sps) == sum(r["sent"] == "1" for r in rows), (len(sps), len(rows))


def test_px4_prestream_offboard_rate_and_handback(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("px4")
    app = run_companion(
        tmp_path,
        PX4_CONFIG,
        mavlink_port=mav_port,
        mocap_port=mocap_port,
        sets=["mission.duration=3.0"],
    )
    code, summary, out, err = app.wait(18.0)
    assert code == 0, err[-2000:]
    assert summary is not None and summary["result"] == "DONE", summary
    assert summary["reason"] == "mission complete"

    sps = ap.messages("SET_ATTITUDE_TARGET")
    modes = ap.commands(176)
    # One request into OFFBOARD (custom mode 6 << 16 = 393216, armed base mode), one hand-back.
    assert len(modes) == 2, [(m.msg.param1, m.msg.param2) for m in modes]
    req, back = modes[0], modes[1]
    assert (req.msg.param1, req.msg.param2, req.msg.param3) == (129.0, 6.0, 0.0)
    assert (int(req.msg.param2) << 16) | (int(req.msg.param3) << 24) == 393216
    assert (back.msg.param2, back.msg.param3) == (3.0, 0.0)  # POSCTL

    # Pre-stream: >= 1 s of set points at > 2 Hz before the mode request, at hover thrust.
    pre = [r for r in sps if r.t < req.t]
    assert pre and req.t - pre[0].t > 1.0  # PX4: more than 1 s (configured 1.1 s)
    assert len(pre) / (req.t - pre[0].t) > 2.0
    assert all(abs(r.msg.thrust - PX4.thrust_model.hover_throttle) < 1e-6 for r in pre)

    # Engaged: all set points well formed, every tick a cycle or a counted skip, none bunched,
    # each sent one received, and no hole near PX4's offboard-loss timeout.
    _check_setpoints(sps)
    t_on = next(t for t, m in ap.mode_log if m == "offboard")
    rate, gaps = _rate(sps, t_on + 0.2, back.t - 0.05)
    rows = _assert_clock_ticks(app, summary, PX4.runtime.rate_hz)
    _assert_each_send_arrived(rows, sps)
    assert max(gaps) < 0.25
    print(
        f"\n100 Hz: measured {rate:.2f} Hz, gap p50 {statistics.median(gaps) * 1e3:.2f} ms,"
        f" max {max(gaps) * 1e3:.2f} ms, late cycles {summary['late_cycles']},"
        f" skipped {summary['skipped_ticks']}"
    )
    # Streaming stops once the autopilot shows the hand-back mode.
    t_back = next(t for t, m in ap.mode_log if m == "posctl" and t > t_on)
    assert not [r for r in sps if r.t > t_back + 0.05]

    # The flight log: header plus one row per cycle, readable as CSV.
    assert len(rows) == summary["cycles"]
    phases = {r["phase"] for r in rows}
    assert {"PRESTREAM", "REQUEST_MODE", "ENGAGED"} <= phases
    assert "summary: DONE" in out or "summary: DONE" in err


def test_ardupilot_guided_and_pilot_takeover_stops_at_once(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("ardupilot", ap={"mode": "loiter"})
    app = run_companion(
        tmp_path,
        ARDUPILOT_CONFIG,
        mavlink_port=mav_port,
        mocap_port=mocap_port,
        sets=["runtime.rate_hz=50"],
    )
    assert _wait_for(lambda: ap.mode == "guided", 8.0), app.proc.poll()
    # ArduPilot: p1 = custom-mode flag, p2 = GUIDED (4).
    req = ap.commands(176)[0].msg
    assert (req.param1, req.param2) == (1.0, 4.0)
    assert ap.messages("PARAM_REQUEST_READ"), "GUID_OPTIONS was not checked"
    time.sleep(1.5)
    t_switch = ap.pilot_switch("loiter")
    code, summary, out, err = app.wait(10.0)
    assert code == 0, err[-2000:]
    assert summary["result"] == "DONE" and "loiter" in summary["reason"]
    sps = ap.messages("SET_ATTITUDE_TARGET")
    _check_setpoints(sps)
    _assert_each_send_arrived(_assert_clock_ticks(app, summary, 50.0), sps)
    # Stop in the cycle that sees the HEARTBEAT: nothing later than one period (+ loopback).
    late = [r.t - t_switch for r in sps if r.t > t_switch]
    assert not late or max(late) < 1.0 / 50 + 0.01, late
    # Never fights the pilot: no second GUIDED request, no hand-back request either.
    assert len(ap.commands(176)) == 1


def test_ardupilot_without_guid_options_bit3_refuses(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("ardupilot", ap={"guid_options": 0})
    app = run_companion(tmp_path, ARDUPILOT_CONFIG, mavlink_port=mav_port, mocap_port=mocap_port)
    code, summary, out, err = app.wait(10.0)
    assert code == 2
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "GUID_OPTIONS" in errors[0] and "bit 3" in errors[0]
    assert not ap.messages("SET_ATTITUDE_TARGET")
    assert not ap.commands(176)


def test_mocap_loss_holds_then_aborts_within_timeout(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("px4")
    app = run_companion(tmp_path, PX4_CONFIG, mavlink_port=mav_port, mocap_port=mocap_port)
    assert _wait_for(lambda: ap.mode == "offboard", 8.0)
    time.sleep(1.0)
    t_last = tx.pause()
    code, summary, out, err = app.wait(10.0)
    assert code == 3, err[-2000:]
    assert summary["result"] == "ABORT" and "mocap" in summary["reason"], summary["reason"]
    back = ap.commands(176)[-1]
    assert back.msg.param2 == 3.0  # hand back to POSCTL
    timeout = PX4.supervisor.mocap_timeout_s
    assert timeout <= back.t - t_last <= timeout + 0.1, back.t - t_last
    # Between the hold time and the abort, the last safe set point is repeated (no new commands).
    sps = ap.messages("SET_ATTITUDE_TARGET")
    held = [r.msg for r in sps if t_last + PX4.supervisor.mocap_hold_s + 0.03 < r.t < back.t]
    assert held and len({(tuple(m.q), m.thrust) for m in held}) == 1
    assert summary["holds"] >= 1 and summary["aborts"] == 1


def test_malformed_datagrams_counted_loop_keeps_flying(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("px4", garbage_every=3)
    app = run_companion(
        tmp_path,
        PX4_CONFIG,
        mavlink_port=mav_port,
        mocap_port=mocap_port,
        sets=["mission.duration=2.0"],
    )
    code, summary, out, err = app.wait(15.0)
    assert code == 0, err[-2000:]
    bad = summary["mocap_malformed"]
    assert set(bad) == {"length", "magic", "version"}, bad
    # Every third accepted frame came with one datagram of each kind: all counted, none lost.
    for n in bad.values():
        assert abs(n - summary["mocap_accepted"] / 3) <= 3, (bad, summary["mocap_accepted"])
    assert summary["result"] == "DONE" and summary["mocap_accepted"] > 100
    rows = _assert_clock_ticks(app, summary, 100.0)
    _assert_each_send_arrived(rows, ap.messages("SET_ATTITUDE_TARGET"))


def test_frames_from_a_non_allowlisted_source_are_refused(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("px4")
    app = run_companion(
        tmp_path,
        PX4_CONFIG,
        mavlink_port=mav_port,
        mocap_port=mocap_port,
        sets=["mocap.allow_from=[127.0.0.9]"],
        duration=2.5,
    )
    code, summary, out, err = app.wait(10.0)
    assert code == 0, err[-2000:]
    assert summary["mocap_rejected_source"] > 100 and summary["mocap_accepted"] == 0
    assert summary["result"] == "DONE"
    assert not ap.messages("SET_ATTITUDE_TARGET") and not ap.commands(176)


def test_500hz_rate_and_sigint_hands_back(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("px4", rate_hz=250.0)
    app = run_companion(
        tmp_path,
        PX4_CONFIG,
        mavlink_port=mav_port,
        mocap_port=mocap_port,
        sets=["runtime.rate_hz=500"],
    )
    assert _wait_for(lambda: ap.mode == "offboard", 8.0)
    t_on = time.monotonic()
    time.sleep(2.0)
    app.proc.send_signal(signal.SIGINT)
    code, summary, out, err = app.wait(8.0)
    assert code == 0, err[-2000:]
    assert summary["result"] == "DONE" and "SIGINT" in summary["reason"]
    assert ap.commands(176)[-1].msg.param2 == 3.0
    sps = ap.messages("SET_ATTITUDE_TARGET")
    _check_setpoints(sps)
    rate, gaps = _rate(sps, t_on + 0.1, t_on + 1.9)
    print(
        f"\n500 Hz: measured {rate:.2f} Hz, gap p50 {statistics.median(gaps) * 1e3:.3f} ms,"
        f" p99 {sorted(gaps)[int(0.99 * len(gaps))] * 1e3:.3f} ms, late cycles"
        f" {summary['late_cycles']}/{summary['cycles']}, skipped {summary['skipped_ticks']},"
        f" frame->send latency p50 {summary['latency_p50_ms']} ms, load {os.getloadavg()}"
    )
    # The loop runs on absolute deadlines: every 2 ms tick is either a cycle or a counted skip,
    # so over the run (start -> SIGINT) cycles + skips = 500 Hz x run time, however slow the box.
    t_end = summary["transitions"][-1]["t"]
    ticks = summary["cycles"] + summary["skipped_ticks"]
    assert ticks / t_end == pytest.approx(500.0, rel=0.02), (ticks, t_end)
    # ... and never bunched to catch up: in the flight log (the loop's own wake times; the
    # receiver's timestamps here carry this process's jitter too) no 10 ms holds more than the
    # 5 ticks of 10 ms, +1 for the window's edge.
    rows = list(csv.DictReader(app.log.open()))
    assert len(rows) == summary["cycles"]  # flushed on exit
    ts = [float(r["t"]) for r in rows]
    j = 0
    for i, t in enumerate(ts):
        while ts[j] <= t - 0.010:
            j += 1
        assert i - j + 1 <= 6, (t, ts[j : i + 1])
    # What a Python loop holds depends on the machine: a quiet one holds 500 Hz with few late
    # cycles (late = woke > half a period after the deadline); a shared, slow VM (this suite's
    # CI) has measured 350-470 Hz, the rest skipped as above. Below half is a regression.
    if rate >= 0.97 * 500.0:
        assert summary["late_cycles"] <= 0.05 * summary["cycles"]
    assert rate >= 0.5 * 500.0, (rate, os.getloadavg())


def test_dry_run_sends_nothing_but_logs_setpoints(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("px4")
    app = run_companion(
        tmp_path,
        PX4_CONFIG,
        mavlink_port=mav_port,
        mocap_port=mocap_port,
        extra=["--dry-run"],
        duration=3.0,
    )
    code, summary, out, err = app.wait(10.0)
    assert code == 0, err[-2000:]
    assert "DRY RUN" in err
    assert not ap.received  # not even a heartbeat
    rows = [r for r in csv.DictReader(app.log.open()) if r["phase"] == "ENGAGED"]
    assert rows and all(r["sp_qw"] and r["sent"] == "0" for r in rows)


# -- bad config: one line, exit 2, nothing sent ---------------------------------------------------
def _bad(tmp_path: Path, peers, config: Path, sets=(), mocap_port=None, mav_port=None):
    ap, tx, ap_port, mport = peers["make"]("px4")
    app = run_companion(
        tmp_path,
        config,
        mavlink_port=mav_port or ap_port,
        mocap_port=mocap_port or mport,
        sets=list(sets),
    )
    code, summary, out, err = app.wait(8.0)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    time.sleep(0.1)
    assert not ap.received, [r.msg.get_type() for r in ap.received]
    return code, lines


def test_bad_config_missing_key(peers, tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(PX4_CONFIG.read_text().replace("  quad_mass: 1.0\n", ""))
    code, lines = _bad(tmp_path, peers, cfg)
    assert code == 2 and len(lines) == 1 and "vehicle.quad_mass" in lines[0], lines


def test_bad_config_wrong_type(peers, tmp_path: Path) -> None:
    code, lines = _bad(tmp_path, peers, PX4_CONFIG, sets=["runtime.rate_hz=fast"])
    assert code == 2 and len(lines) == 1 and "runtime.rate_hz" in lines[0], lines


def test_bad_config_unreadable_key_file(peers, tmp_path: Path) -> None:
    sets = [f"mavlink.signing_key_file={tmp_path / 'missing.key'}"]
    code, lines = _bad(tmp_path, peers, PX4_CONFIG, sets=sets)
    assert code == 2 and len(lines) == 1 and "signing_key_file" in lines[0], lines


@pytest.mark.parametrize("which", ["mocap", "mavlink"])
def test_bad_config_port_in_use(peers, tmp_path: Path, which: str) -> None:
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    port = blocker.getsockname()[1]
    try:
        kw = {"mocap_port": port} if which == "mocap" else {"mav_port": port}
        code, lines = _bad(tmp_path, peers, PX4_CONFIG, **kw)
    finally:
        blocker.close()
    assert code == 2 and len(lines) == 1, lines
    assert f"{which}." in lines[0] and str(port) in lines[0], lines


def test_mocap_trigger_one_cycle_per_frame_and_estimator_feed(peers, tmp_path: Path) -> None:
    ap, tx, mav_port, mocap_port = peers["make"]("px4", rate_hz=200.0)
    app = run_companion(
        tmp_path,
        PX4_CONFIG,
        mavlink_port=mav_port,
        mocap_port=mocap_port,
        sets=["runtime.trigger=mocap", "mission.duration=2.0", "forward.enabled=true"],
    )
    code, summary, out, err = app.wait(15.0)
    assert code == 0, err[-2000:]
    sps = ap.messages("SET_ATTITUDE_TARGET")
    _check_setpoints(sps)
    t_on = next(t for t, m in ap.mode_log if m == "offboard")
    rate, _ = _rate(sps, t_on + 0.2, t_on + 1.8)
    print(
        f"\nper-frame trigger: {rate:.1f} Hz, frame->send latency p50"
        f" {summary['latency_p50_ms']} ms, p99 {summary['latency_p99_ms']} ms"
    )
    # The cycle runs on the frame, not on a clock tick: every engaged cycle answers a frame of
    # its own (none twice), and the frames answered are the frames that came, but for those
    # that came in one wake-up with the next (a burst of the test's sender thread). How fast
    # the cycle itself is belongs to tools/bench.py --latency.
    rows = [r for r in csv.DictReader(app.log.open()) if r["phase"] == "ENGAGED"]
    seqs = [int(r["seq"]) for r in rows]
    assert len(seqs) > 200
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False)), "a frame got two cycles"
    assert len(seqs) >= 0.9 * (seqs[-1] - seqs[0] + 1), (len(seqs), seqs[0], seqs[-1])
    assert all(r["sent"] == "1" for r in rows)
    odo = ap.messages("ODOMETRY")
    assert odo and all(r.msg.frame_id == 20 and r.msg.child_frame_id == 12 for r in odo)
    # Forwarded at forward.rate_hz at most (from frame-triggered cycles: a frame's jitter
    # above it), and not starved.
    span = odo[-1].t - odo[0].t
    assert len(odo) - 1 <= PX4.forward.rate_hz * span * 1.1 + 1, (len(odo), span)
    assert len(odo) - 1 >= 0.5 * PX4.forward.rate_hz * span, (len(odo), span)
    assert odo[-1].msg.z == pytest.approx(-1.5, abs=1e-6)


def test_pilot_engage_waits_for_the_pilots_switch(peers, tmp_path: Path) -> None:
    """mission.engage: pilot (the shipped deployments): the app streams hover set points, never
    sends DO_SET_MODE, and flies only once the pilot selects OFFBOARD."""
    ap, tx, mav_port, mocap_port = peers["make"]("px4")
    app = run_companion(
        tmp_path,
        PX4_CONFIG,
        mavlink_port=mav_port,
        mocap_port=mocap_port,
        sets=["mission.engage=pilot", "runtime.rate_hz=50"],
    )
    assert _wait_for(lambda: len(ap.messages("SET_ATTITUDE_TARGET")) > 100, 8.0), app.proc.poll()
    time.sleep(1.0)
    assert not ap.commands(176), "the app asked for a mode on its own"
    t_switch = ap.pilot_switch("offboard")
    assert _wait_for(
        lambda: any(r.t > t_switch + 0.5 for r in ap.messages("SET_ATTITUDE_TARGET")), 5.0
    )
    app.proc.send_signal(2)  # operator stop: hand back
    code, summary, out, err = app.wait(10.0)
    assert code == 0, err[-2000:]
    assert any(t["to"] == "ENGAGED" and "pilot" in t["why"] for t in summary["transitions"]), (
        summary
    )
    assert ap.commands(176)  # only now: the hand-back request
