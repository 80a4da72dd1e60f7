"""The set-point chatter metric (issue 16, Done-when): rms of the sent roll / pitch above 2 Hz."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.geometry import quat_from_euler
from companion.sim.chatter import ChatterMeter, roll_pitch, setpoint_chatter


def _signal(f_hz: float, amp_deg: float, axis: int, rate: float = 100.0, dur: float = 20.0):
    t = np.arange(0.0, dur, 1.0 / rate)
    a = math.radians(amp_deg) * np.sin(2.0 * math.pi * f_hz * t)
    q = [quat_from_euler(x if axis == 0 else 0.02, x if axis == 1 else -0.01, 0.3) for x in a]
    return t, q


@pytest.mark.parametrize("axis", [0, 1])
def test_a_5hz_sine_gives_its_rms_and_a_half_hz_one_nothing(axis):
    t, q = _signal(5.0, 3.0, axis)
    c = setpoint_chatter(t, q)
    key, other = ("roll_deg", "pitch_deg") if axis == 0 else ("pitch_deg", "roll_deg")
    assert c[key] == pytest.approx(3.0 / math.sqrt(2.0), rel=0.02)
    assert c[other] < 0.01
    assert c["max_deg"] == c[key]
    t, q = _signal(0.5, 10.0, axis)
    assert setpoint_chatter(t, q)[key] < 0.05
    # A constant tilt is no chatter.
    assert setpoint_chatter(t, [quat_from_euler(0.3, -0.2, 1.0)] * len(t))["max_deg"] < 1e-9


def test_chatter_at_other_rates_after_and_gaps():
    t, q = _signal(8.0, 2.0, 0, rate=250.0, dur=10.0)
    assert setpoint_chatter(t, q)["roll_deg"] == pytest.approx(2.0 / math.sqrt(2.0), rel=0.02)
    # Only the samples from ``after`` count: a burst before it does not.
    t1, q1 = _signal(5.0, 3.0, 0, dur=10.0)
    quiet = [quat_from_euler(0.0, 0.0, 0.0)] * len(t1)
    qs = list(q1[:500]) + quiet[500:]
    assert setpoint_chatter(t1, qs, after=7.0)["roll_deg"] < 0.01
    assert setpoint_chatter(t1, qs)["roll_deg"] > 1.0
    # Nothing to measure: NaN, not 0.
    assert math.isnan(setpoint_chatter([0.0], [quat_from_euler(0, 0, 0)])["max_deg"])
    m = ChatterMeter()
    m.add(0.0, (1.0, 0.0, 0.0, 0.0))
    m.add(0.0, (1.0, 0.0, 0.0, 0.0))  # a duplicate time is ignored
    m.add(math.nan, (1.0, 0.0, 0.0, 0.0))
    assert m.n == 0
    assert roll_pitch(quat_from_euler(0.1, -0.2, 2.0)) == pytest.approx((0.1, -0.2))


def test_flight_log_summary_reports_the_chatter_of_engaged_sent_set_points(tmp_path):
    from companion.runtime.flightlog import CycleRecord, FlightLog, summary_line

    log = FlightLog(tmp_path / "f.csv")
    for k in range(2000):
        t = k * 0.01
        engaged = 2.0 <= t < 18.0
        amp = 3.0 if engaged else 20.0  # what is not engaged must not count
        roll = math.radians(amp) * math.sin(2.0 * math.pi * 5.0 * t)
        log.write(
            CycleRecord(
                t,
                "ENGAGED" if engaged else "HOLD",
                "OK",
                "offboard",
                True,
                sp_q=quat_from_euler(roll, 0.0, 0.0),
                sent=engaged or k % 2 == 0,
            )
        )
    log.close()
    s = log.summary()
    assert s["chatter_roll_deg"] == pytest.approx(3.0 / math.sqrt(2.0), rel=0.02)
    assert s["chatter_pitch_deg"] < 0.01 and s["chatter_deg"] == s["chatter_roll_deg"]
    assert "chatter (roll/pitch > 2 Hz) 2.1/0.0 deg" in summary_line({**s, "result": "DONE"})
    empty = FlightLog(None).summary()
    assert empty["chatter_deg"] is None and "chatter (roll/pitch > 2 Hz) n/a" in summary_line(empty)
    # companion demo reads the same measure back from the log (its steady window: t >= 5 s).
    from companion.commands.demo import steady_chatter

    c = steady_chatter(tmp_path / "f.csv")
    assert c["roll_deg"] == pytest.approx(3.0 / math.sqrt(2.0), rel=0.03)
