"""Pure parts of the autopilot set-up: the angle-boost model and its compensation in the set-point
converter, the thrust model without a configured hover throttle, EVENT encoding/decoding, the
rate meter and the config checks."""

from __future__ import annotations

import math
import struct

import pytest

from companion.config import ConfigError, load_config
from companion.control.setpoint import (
    SetpointConverter,
    ThrustMap,
    angle_boost_compensation,
    ardupilot_throttle_boosted,
)
from companion.geometry import quat_from_euler
from companion.mavlink.events import KNOWN_EVENTS, decode_event, encode_event, event_id
from companion.mavlink.streams import RateMeter
from companion.types import ControlCommand


def _cfg(*sets: str):
    return load_config(None, ["thrust_model.hover_throttle=0.4", *sets]).config


def test_ardupilot_boost_model() -> None:
    # get_throttle_boosted: 1/cos(tilt), cos clamped at 0.1, faded out beyond 84 deg.
    assert ardupilot_throttle_boosted(0.5, 1.0) == 0.5
    assert ardupilot_throttle_boosted(0.5, math.cos(math.radians(30))) == pytest.approx(0.57735)
    assert ardupilot_throttle_boosted(0.5, 0.1) == pytest.approx(0.5 * 1.0 / 0.1)
    assert ardupilot_throttle_boosted(0.5, 0.05) == pytest.approx(0.5 * 0.5 / 0.1)
    for deg in (0, 10, 30, 45, 60, 80):
        c = math.cos(math.radians(deg))
        assert ardupilot_throttle_boosted(0.37 * angle_boost_compensation(c), c) == pytest.approx(
            0.37
        )


def _cmd(roll_deg: float, thrust: float) -> ControlCommand:
    q = quat_from_euler(math.radians(roll_deg), 0.0, 0.0)
    r = math.radians(roll_deg)
    F = (0.0, thrust * math.sin(r), -thrust * math.cos(r))  # -b3 * thrust, b3 rolled about x
    z = (0.0, 0.0, 0.0)
    return ControlCommand(F=F, thrust=thrust, attitude=q, e_p=z, e_v=z, dist_F=z, dist_M=z)


def test_converter_compensates_with_the_measured_tilt() -> None:
    cfg = _cfg()
    plain = SetpointConverter(cfg)
    boosted = SetpointConverter(cfg, angle_boost=True)
    cmd = _cmd(20.0, 3.0)
    u = plain.convert(cmd).thrust_norm
    # No measured attitude: the commanded tilt (20 deg).
    assert boosted.convert(cmd).thrust_norm == pytest.approx(u * math.cos(math.radians(20)))
    # Measured 30 deg: thrust projected on the measured axis, then times cos(30).
    meas = quat_from_euler(math.radians(30.0), 0.0, 0.0)
    u_proj = plain.convert(cmd, meas).thrust_norm
    assert u_proj == pytest.approx(u * math.cos(math.radians(10)))
    sp = boosted.convert(cmd, meas)
    assert sp.thrust_norm == pytest.approx(u_proj * math.cos(math.radians(30)))
    assert ardupilot_throttle_boosted(sp.thrust_norm, math.cos(math.radians(30))) == (
        pytest.approx(u_proj)
    )
    assert boosted.hover(meas).thrust_norm == pytest.approx(0.4 * math.cos(math.radians(30)))
    assert plain.hover(meas).thrust_norm == pytest.approx(0.4)


def test_hover_throttle_from_the_autopilot_or_error() -> None:
    cfg = load_config(None).config
    assert cfg.thrust_model.hover_throttle is None and cfg.thrust_model.angle_boost == "compensate"
    with pytest.raises(ValueError, match="hover_throttle"):
        ThrustMap(cfg)
    m = ThrustMap(cfg, hover_throttle=0.42)
    assert m.to_norm(m.hover_thrust) == (pytest.approx(0.42), False)
    # A configured value wins over the autopilot's only when the runtime passes none.
    assert ThrustMap(_cfg()).hover_throttle == 0.4


def test_event_round_trip_and_ids() -> None:
    # FNV-1a of the name, 24 bits, PX4's component 1 on top (events::ID).
    assert event_id("commander_failsafe_enter_generic") >> 24 == 1
    assert all(eid == event_id(s.name) for eid, s in KNOWN_EVENTS.items())
    msg = encode_event(
        "commander_failsafe_enter_generic",
        struct.pack("<IB", 4 << 16 | 5 << 24, 6),  # AUTO RTL, action rtl
        sequence=3,
        time_boot_ms=1000,
        level=2,
        internal_level=4,
    )
    assert msg.log_levels == 0x42
    ev = decode_event(msg, 0.0, lambda cm: f"mode {cm}")
    assert ev.name == "commander_failsafe_enter_generic" and ev.level == "critical"
    assert ev.args == {"user_intended_mode": f"mode {4 << 16 | 5 << 24}", "action": "rtl"}


def test_rate_meter() -> None:
    m = RateMeter(window=1.0)
    for k in range(200):
        m.add(k * 0.02)  # 50 Hz for 4 s
    assert m.rate(3.99) == pytest.approx(50.0, rel=0.01)
    assert m.mean_rate() == pytest.approx(50.0)
    assert m.rate(4.5) == pytest.approx(50.0, rel=0.05)  # half a window later: older samples
    assert m.rate(5.5) == 0.0  # stopped for more than a window
    assert m.count == 200 and m.age(5.5) == pytest.approx(5.5 - 3.98)


def test_config_checks_of_the_stream_request(tmp_path) -> None:
    loaded = load_config(
        None,
        ["mavlink.autopilot=ardupilot", "mavlink.message_rates={LOCAL_POSITION_NED: 30}"],
    )
    assert any("does not request ATTITUDE_QUATERNION" in w for w in loaded.warnings)
    loaded = load_config(None, ["mavlink.message_rates={ATTITUDE_QUATERNION: 10}"])
    assert any("below mavlink.attitude_min_rate_hz" in w for w in loaded.warnings)
    with pytest.raises(ConfigError, match="message_rates"):
        load_config(None, ["mavlink.message_rates={GPS_RAW_INT: 5}"])
    with pytest.raises(ConfigError, match="angle_boost"):
        load_config(None, ["thrust_model.angle_boost=maybe"])


def test_prestream_hover_is_level_at_the_measured_yaw() -> None:
    """mission.prestream_attitude level (the default): the pre-stream, which the autopilot flies
    from its switch until its HEARTBEAT shows the mode, is level at the measured yaw, so a tilt
    the autopilot happened to hold does not keep accelerating the vehicle; the throttle keeps
    the measured tilt's boost compensation."""
    from companion.geometry import euler_from_quat

    cfg = _cfg()
    assert cfg.mission.prestream_attitude == "level"
    boosted = SetpointConverter(cfg, angle_boost=True)
    meas = quat_from_euler(math.radians(-1.2), math.radians(2.0), math.radians(40.0))
    sp = boosted.hover(meas, level=True)
    roll, pitch, yaw = euler_from_quat(sp.q)
    assert roll == pytest.approx(0.0, abs=1e-12) and pitch == pytest.approx(0.0, abs=1e-12)
    assert yaw == pytest.approx(math.radians(40.0))
    assert sp.tilt_deg == pytest.approx(0.0, abs=1e-9)
    assert sp.thrust_norm == pytest.approx(boosted.hover(meas).thrust_norm)
    assert boosted.hover(meas).q == meas  # 'measured': held as it is


def test_prestream_brakes_the_measured_velocity() -> None:
    """mission.prestream_damping_s: with a measured velocity the level pre-stream brakes it over
    the time constant (tilt against the horizontal drift, less thrust while climbing), capped at
    PRESTREAM_ACCEL_MAX; without a velocity, or with 0, it is the plain level hover."""
    from companion.control.setpoint import PRESTREAM_ACCEL_MAX
    from companion.geometry import body_z_of, euler_from_quat

    cfg = _cfg()
    assert cfg.mission.prestream_damping_s == 1.0
    conv = SetpointConverter(cfg)
    meas = quat_from_euler(0.0, 0.0, math.radians(90.0))
    plain = conv.hover(meas, level=True)
    # Drifting north at 0.3 m/s and climbing at 0.3 m/s (NED: v_z < 0).
    sp = conv.hover(meas, level=True, velocity=(0.3, 0.0, -0.3), damping_s=1.0)
    g = cfg.vehicle.gravity
    b3 = body_z_of(sp.q)
    # Thrust along -b3 points south: the body z axis leans north, by atan(0.3 / (g - 0.3)).
    assert b3[0] > 0.0 and abs(b3[1]) < 1e-12
    assert sp.tilt_deg == pytest.approx(math.degrees(math.atan2(0.3, g - 0.3)), rel=1e-9)
    assert sp.thrust_n == pytest.approx(plain.thrust_n * math.hypot(0.3, g - 0.3) / g, rel=1e-9)
    assert sp.thrust_norm < plain.thrust_norm
    assert euler_from_quat(sp.q)[2] == pytest.approx(math.radians(90.0))
    # A fast drift: the braking acceleration is capped.
    fast = conv.hover(meas, level=True, velocity=(0.0, 3.0, 0.0), damping_s=1.0)
    assert fast.tilt_deg == pytest.approx(math.degrees(math.atan2(PRESTREAM_ACCEL_MAX, g)))
    assert conv.hover(meas, level=True, velocity=(0.3, 0.0, -0.3), damping_s=0.0) == plain
    assert conv.hover(meas, level=True, velocity=None, damping_s=1.0) == plain
