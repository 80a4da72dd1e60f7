"""PX4 ``simulator_mavlink`` side of the HIL messages, pure (no sockets): sensor synthesis for
``HIL_SENSOR`` / ``HIL_GPS`` / ``HIL_STATE_QUATERNION``, ``HIL_ACTUATOR_CONTROLS`` -> motors, and the
lock-step sequencing.

From PX4 ``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp`` and MAVLink
``common.xml``:

- ``handle_message_hil_sensor``: for ``id`` 0 the HIL_SENSOR ``time_usec`` *sets PX4's clock*
  (``px4_clock_settime``) and releases one lock-step (``px4_lockstep_progress``); PX4 time only
  moves with HIL_SENSOR. ``update_sensors`` takes accel/gyro/mag/baro only when all bits of their
  group are set in ``fields_updated`` (``SensorSource``: ACCEL 0b111, GYRO 0b111000, MAG
  0b111000000, BARO 0b1101000000000 = abs_pressure, pressure_alt, temperature; DIFF_PRESS
  0b10000000000). Units: m/s^2, rad/s, gauss, hPa (PX4 multiplies by 100), degC.
- ``handle_message_hil_gps``: lat/lon degE7, alt mm (AMSL), eph/epv cm, vel/vn/ve/vd cm/s, cog
  cdeg (65535 unknown), ``satellites_visible``, ``fix_type``.
- ``send_controls`` / ``actuator_controls_from_outputs``: HIL_ACTUATOR_CONTROLS with
  ``controls[i]`` = ``actuator_outputs_sim`` (``pwm_out_sim`` scales motors to [0, 1], other
  outputs to [-1, 1]), all zero unless armed; ``mode`` = 1 | 128 when armed
  (MAV_MODE_FLAG_SAFETY_ARMED); ``flags`` bit 0 = lock-step. One message after each sensor step.
- ``request_hil_state_quaternion``: on connecting PX4 asks for HIL_STATE_QUATERNION (115) with
  MAV_CMD_SET_MESSAGE_INTERVAL, 5000 us; it is used as ground truth only. Its xacc..zacc are mG.
- PX4 sends one HEARTBEAT when it connects and has no handler for a simulator's; it connects as
  the TCP client to port 4560 + instance (``px4-rc.simulator``: ``simulator_mavlink start -c``).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from companion.geometry import quat_conj, quat_rotate
from companion.types import Quat, Vec3

ACCEL_BITS = 0b111
GYRO_BITS = 0b111000
MAG_BITS = 0b111000000
BARO_BITS = 0b1101000000000  # abs_pressure (9), pressure_alt (11), temperature (12)
MAV_MODE_FLAG_SAFETY_ARMED = 128
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP = 1
EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH
G0 = 9.80665

# International Standard Atmosphere, troposphere.
ISA_P0_HPA = 1013.25
ISA_T0_K = 288.15
ISA_LAPSE = 0.0065  # K/m
ISA_EXP = 5.255877  # g0 M / (R L)


def isa_pressure_hpa(alt_amsl: float) -> float:
    return ISA_P0_HPA * (1.0 - ISA_LAPSE * alt_amsl / ISA_T0_K) ** ISA_EXP


def isa_altitude(p_hpa: float) -> float:
    """Inverse of :func:`isa_pressure_hpa` (what a barometric altimeter computes)."""
    return ISA_T0_K / ISA_LAPSE * (1.0 - (p_hpa / ISA_P0_HPA) ** (1.0 / ISA_EXP))


def isa_temperature_c(alt_amsl: float) -> float:
    return ISA_T0_K - ISA_LAPSE * alt_amsl - 273.15


def ned_to_geodetic(
    p: Vec3, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[float, float, float]:
    """Local NED (m, origin at home) -> (lat deg, lon deg, alt AMSL m), flat Earth about home
    (metres-level error is far below GPS noise over a lab-sized flight)."""
    lat0 = math.radians(lat0_deg)
    lat = lat0_deg + math.degrees(p[0] / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(p[1] / (EARTH_RADIUS_M * math.cos(lat0)))
    return lat, lon, alt0_m - p[2]


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> Vec3:
    """Inverse of :func:`ned_to_geodetic`."""
    lat0 = math.radians(lat0_deg)
    n = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(lat0)
    return n, e, alt0_m - alt_m


@dataclass(frozen=True, slots=True)
class SensorModel:
    """Noise (1 sigma, white) and the environment the sensors see."""

    accel_noise: float | Vec3 = 0.05  # m/s^2, or per axis (FRD)
    gyro_noise: float | Vec3 = 0.003  # rad/s, or per axis (FRD)
    mag_noise: float = 0.002  # gauss
    baro_noise: float = 0.005  # hPa (~4 cm)
    mag_field_ned: Vec3 = (0.2152, 0.0124, 0.4323)  # gauss
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)  # lat, lon deg, alt AMSL m
    gps_eph_cm: int = 30
    gps_epv_cm: int = 40
    gps_satellites: int = 12


@dataclass(frozen=True, slots=True)
class Truth:
    """The plant's state at one instant (what the sensors are synthesised from)."""

    t: float
    p: Vec3  # NED m, relative to home
    v: Vec3  # NED m/s
    att: Quat  # body FRD -> NED
    rates: Vec3  # FRD rad/s
    accel_body: Vec3  # specific force FRD m/s^2


def time_usec(t: float) -> int:
    return int(round(t * 1e6))


def _per_axis(s: float | Vec3) -> Vec3:
    return (s, s, s) if isinstance(s, (int, float)) else (s[0], s[1], s[2])


def hil_sensor_fields(
    truth: Truth, model: SensorModel, rng: random.Random, mag: bool, baro: bool
) -> dict[str, float | int]:
    """Keyword arguments of ``hil_sensor_encode`` (without ``id``); IMU always, mag / baro when
    due (their ``fields_updated`` bits set only then)."""
    g = rng.gauss
    a, w = truth.accel_body, truth.rates
    sa, sw = _per_axis(model.accel_noise), _per_axis(model.gyro_noise)
    fields: dict[str, float | int] = {
        "time_usec": time_usec(truth.t),
        "xacc": a[0] + g(0.0, sa[0]),
        "yacc": a[1] + g(0.0, sa[1]),
        "zacc": a[2] + g(0.0, sa[2]),
        "xgyro": w[0] + g(0.0, sw[0]),
        "ygyro": w[1] + g(0.0, sw[1]),
        "zgyro": w[2] + g(0.0, sw[2]),
        "xmag": 0.0,
        "ymag": 0.0,
        "zmag": 0.0,
        "abs_pressure": 0.0,
        "diff_pressure": 0.0,
        "pressure_alt": 0.0,
        "temperature": 0.0,
    }
    bits = ACCEL_BITS | GYRO_BITS
    if mag:
        # The Earth's field is fixed in NED; the magnetometer sees it in body axes: R^T B.
        m = quat_rotate(quat_conj(truth.att), model.mag_field_ned)
        sm = model.mag_noise
        fields["xmag"] = m[0] + g(0.0, sm)
        fields["ymag"] = m[1] + g(0.0, sm)
        fields["zmag"] = m[2] + g(0.0, sm)
        bits |= MAG_BITS
    if baro:
        alt = model.home[2] - truth.p[2]
        p_hpa = isa_pressure_hpa(alt) + g(0.0, model.baro_noise)
        fields["abs_pressure"] = p_hpa
        fields["pressure_alt"] = isa_altitude(p_hpa)
        fields["temperature"] = isa_temperature_c(alt)
        bits |= BARO_BITS
    fields["fields_updated"] = bits
    return fields


def hil_gps_fields(truth: Truth, model: SensorModel) -> dict[str, float | int]:
    """Keyword arguments of ``hil_gps_encode`` (3D fix at the truth position; noise-free, the
    firmware's estimator weighs it by eph/epv)."""
    lat, lon, alt = ned_to_geodetic(truth.p, *model.home)
    vn, ve, vd = truth.v
    ground = math.hypot(vn, ve)
    cog = 65535 if ground < 0.05 else int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
    return {
        "time_usec": time_usec(truth.t),
        "fix_type": 3,
        "lat": int(round(lat * 1e7)),
        "lon": int(round(lon * 1e7)),
        "alt": int(round(alt * 1000.0)),
        "eph": model.gps_eph_cm,
        "epv": model.gps_epv_cm,
        "vel": int(round(ground * 100.0)),
        "vn": int(round(vn * 100.0)),
        "ve": int(round(ve * 100.0)),
        "vd": int(round(vd * 100.0)),
        "cog": cog,
        "satellites_visible": model.gps_satellites,
        "id": 0,
        "yaw": 0,  # 0 = no GPS heading
    }


def hil_state_quaternion_fields(truth: Truth, model: SensorModel) -> dict[str, object]:
    """Keyword arguments of ``hil_state_quaternion_encode`` (ground truth; accelerations in mG)."""
    lat, lon, alt = ned_to_geodetic(truth.p, *model.home)
    a = truth.accel_body
    speed = math.sqrt(truth.v[0] ** 2 + truth.v[1] ** 2 + truth.v[2] ** 2)
    return {
        "time_usec": time_usec(truth.t),
        "attitude_quaternion": list(truth.att),
        "rollspeed": truth.rates[0],
        "pitchspeed": truth.rates[1],
        "yawspeed": truth.rates[2],
        "lat": int(round(lat * 1e7)),
        "lon": int(round(lon * 1e7)),
        "alt": int(round(alt * 1000.0)),
        "vx": int(round(truth.v[0] * 100.0)),
        "vy": int(round(truth.v[1] * 100.0)),
        "vz": int(round(truth.v[2] * 100.0)),
        "ind_airspeed": int(round(speed * 100.0)),
        "true_airspeed": int(round(speed * 100.0)),
        "xacc": int(round(a[0] / G0 * 1000.0)),
        "yacc": int(round(a[1] / G0 * 1000.0)),
        "zacc": int(round(a[2] / G0 * 1000.0)),
    }


def motors_from_controls(
    controls: list[float] | tuple[float, ...], mode: int
) -> tuple[float, float, float, float]:
    """HIL_ACTUATOR_CONTROLS -> the four motor outputs (0..1; zero when not armed)."""
    if not mode & MAV_MODE_FLAG_SAFETY_ARMED:
        return (0.0, 0.0, 0.0, 0.0)

    def c(x: float) -> float:
        x = float(x)
        if not math.isfinite(x) or x < 0.0:
            return 0.0
        return 1.0 if x > 1.0 else x

    return (c(controls[0]), c(controls[1]), c(controls[2]), c(controls[3]))


class Schedule:
    """A rate on the simulation clock: ``due(t)`` once per period, never in bursts."""

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz if rate_hz > 0 else math.inf
        self.next_t = 0.0

    def due(self, t: float) -> bool:
        if t + 1e-9 < self.next_t:
            return False
        self.next_t = max(self.next_t + self.period, t)
        return True

    def reset(self) -> None:
        self.next_t = 0.0


class HilLockstep:
    """Lock-step of the simulator side: send one sensor step, wait for the actuator message it
    produced, step the physics, send the next.

    Before PX4's first HIL_ACTUATOR_CONTROLS (booting) the simulator free-runs: it steps with zero
    motors and sends sensors at the configured pace. Once actuator messages come, each sensor step
    waits for one; extra actuator messages only update the motors; a wait longer than the timeout
    steps with the last motors (PX4 stalled), counted in ``timeouts``.
    """

    def __init__(self) -> None:
        self.engaged = False
        self.awaiting = False  # a sensor step was sent and its actuator reply has not come
        self.actuator_msgs = 0
        self.extra = 0
        self.timeouts = 0

    def sensor_sent(self) -> None:
        self.awaiting = True

    def on_actuator(self) -> bool:
        """An actuator message arrived; True if it is the reply that lets the physics step."""
        self.actuator_msgs += 1
        self.engaged = True
        if self.awaiting:
            self.awaiting = False
            return True
        self.extra += 1
        return False

    def on_timeout(self) -> None:
        self.timeouts += 1
        self.awaiting = False
