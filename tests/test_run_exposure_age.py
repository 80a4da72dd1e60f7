"""``companion run`` logs how old each mocap frame's exposure was (``mocap_exposure_age_ms``,
which ``companion identify`` splits the mocap latency with) where the stream says: a real
subprocess, a test-side QSLM sender on this host's CLOCK_MONOTONIC over 127.0.0.1."""

from __future__ import annotations

import csv
import statistics
from pathlib import Path

import pytest
from test_runtime_harness import PX4_CONFIG, FakeAutopilot, QslmSender, free_udp_port, run_companion

STAMP_AGE_S = 0.02  # the sender stamps each frame's capture this long before it sends it


@pytest.mark.parametrize("clock", ["shared", "own"])
def test_run_logs_the_exposure_age_of_a_shared_clock_sender(tmp_path: Path, clock: str) -> None:
    mav_port, mocap_port = free_udp_port(), free_udp_port()
    ap = FakeAutopilot("px4", mav_port).start()
    tx = QslmSender(mocap_port, stamp_age_s=STAMP_AGE_S).start()
    try:
        app = run_companion(
            tmp_path,
            PX4_CONFIG,
            mavlink_port=mav_port,
            mocap_port=mocap_port,
            sets=[f"mocap.sender_clock={clock}"],
            extra=["--dry-run"],
            duration=3.0,
        )
        code, _summary, _out, err = app.wait(20.0)
    finally:
        tx.stop()
        ap.stop()
    assert code == 0, err[-2000:]
    rows = [r for r in csv.DictReader(app.log.open()) if r["p_Q_x"]]
    assert len(rows) > 50
    ages = [r["mocap_exposure_age_ms"] for r in rows]
    if clock == "own":
        assert all(a == "" for a in ages)
        return
    ms = [float(a) for a in ages]
    # At least the stamp's age; at most that plus a 120 Hz frame's hold, a 100 Hz cycle and
    # loopback scheduling on a busy machine.
    assert min(ms) >= 1e3 * STAMP_AGE_S - 0.5
    assert statistics.median(ms) < 1e3 * STAMP_AGE_S + 25.0
