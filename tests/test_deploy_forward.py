"""Mocap forwarding to the autopilot's estimator over loopback: ``companion run`` (real
subprocess) against the harness's minimal autopilot and a QSLM sender; ODOMETRY /
VISION_POSITION_ESTIMATE arrive at ``forward.rate_hz`` with the frame ids of spec mavlink.md
(ArduPilot: LOCAL_FRD/BODY_FRD only), carrying the vehicle's mocap pose."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from test_deploy_helpers import SwingingQslm, free_udp_port, start_app, stop_app
from test_runtime_harness import ARDUPILOT_CONFIG, PX4_CONFIG, FakeAutopilot

MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_FRD = 1, 12, 20
MAV_ESTIMATOR_TYPE_VISION = 2
RATE_HZ = 30.0
RUN_S = 3.0


def _run(tmp: Path, autopilot: str, sets: list[str]) -> tuple[FakeAutopilot, str]:
    mav_port, mocap_port = free_udp_port(), free_udp_port()
    # Disarmed: the companion waits (WAIT_MOCAP) and never engages, forwarding goes on anyway.
    ap = FakeAutopilot(autopilot, mav_port, armed=False).start()
    tx = SwingingQslm(mocap_port).start()
    config = ARDUPILOT_CONFIG if autopilot == "ardupilot" else PX4_CONFIG
    args = ["--mavlink", f"udpin:127.0.0.1:{mav_port}", "--mocap-listen", f"127.0.0.1:{mocap_port}"]
    args += [
        "--log",
        "f.csv",
        "--set",
        "forward.enabled=true",
        "--set",
        f"forward.rate_hz={RATE_HZ}",
    ]
    for s in sets:
        args += ["--set", s]
    proc = start_app(tmp, config, args)
    try:
        # Start-up time varies with the machine's load: count from the companion's first
        # HEARTBEAT (its link is up), then a fixed window.
        t_end = time.monotonic() + 15.0
        while time.monotonic() < t_end and proc.poll() is None and not ap.messages("HEARTBEAT"):
            time.sleep(0.02)
        time.sleep(RUN_S)
    finally:
        rc, out, err = stop_app(proc)
        tx.stop()
        ap.stop()
    assert rc == 0, err[-3000:]
    return ap, err


def _rate(ts: list[float]) -> float:
    ts = ts[5:]  # after the estimator's warm-up
    return (len(ts) - 1) / (ts[-1] - ts[0])


@pytest.mark.parametrize(
    ("autopilot", "frame", "expect_frame"),
    [
        ("px4", "local_frd", MAV_FRAME_LOCAL_FRD),
        ("px4", "local_ned", MAV_FRAME_LOCAL_NED),
        # ArduPilot takes ODOMETRY only in LOCAL_FRD / BODY_FRD: local_ned is replaced.
        ("ardupilot", "local_ned", MAV_FRAME_LOCAL_FRD),
    ],
)
def test_odometry_rate_and_frames(
    tmp_path: Path, autopilot: str, frame: str, expect_frame: int
) -> None:
    ap, err = _run(tmp_path, autopilot, ["forward.message=odometry", f"forward.frame={frame}"])
    msgs = ap.messages("ODOMETRY")
    assert len(msgs) > 40, err[-2000:]
    rate = _rate([r.t for r in msgs])
    print(f"{autopilot} {frame}: {len(msgs)} ODOMETRY, {rate:.2f} Hz (configured {RATE_HZ:g})")
    assert abs(rate - RATE_HZ) < 0.1 * RATE_HZ
    for r in msgs:
        m = r.msg
        assert (m.frame_id, m.child_frame_id) == (expect_frame, MAV_FRAME_BODY_FRD)
        assert m.estimator_type == MAV_ESTIMATOR_TYPE_VISION
        # The vehicle body (id 1) of the swinging sender: |x| <= 0.1, y = 0, z = -1.5.
        assert abs(m.x) <= 0.1 + 1e-4 and abs(m.y) < 1e-4 and abs(m.z + 1.5) < 1e-4
        assert abs(math.sqrt(sum(c * c for c in m.q)) - 1.0) < 1e-4
    # Velocity from the estimator once it is warm: finite, within the swing's 0.2 m/s.
    late = msgs[-10:]
    assert all(math.isfinite(r.msg.vx) and abs(r.msg.vx) < 0.3 for r in late)
    stamps = [r.msg.time_usec for r in msgs]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)  # only new frames
    if autopilot == "ardupilot" and frame == "local_ned":
        assert "local_frd" in err  # the replacement is logged (and check-config warns)


def test_vision_position_estimate_rate(tmp_path: Path) -> None:
    ap, err = _run(tmp_path, "px4", ["forward.message=vision_position_estimate"])
    msgs = ap.messages("VISION_POSITION_ESTIMATE")
    assert not ap.messages("ODOMETRY")
    assert len(msgs) > 40, err[-2000:]
    rate = _rate([r.t for r in msgs])
    print(f"px4: {len(msgs)} VISION_POSITION_ESTIMATE, {rate:.2f} Hz")
    assert abs(rate - RATE_HZ) < 0.1 * RATE_HZ
    assert all(abs(r.msg.z + 1.5) < 1e-4 and abs(r.msg.yaw) < 1e-4 for r in msgs)


def test_forwarding_off_by_default(tmp_path: Path) -> None:
    ap, _ = _run(tmp_path, "px4", ["forward.enabled=false"])
    assert not ap.messages("ODOMETRY") and not ap.messages("VISION_POSITION_ESTIMATE")
