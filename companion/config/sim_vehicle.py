"""Config section of the simulated MAVLink vehicle (`companion vehicle`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .core import Strict
from .firmware_truth import FirmwareTruthConfig


class MocapEmitterConfig(Strict):
    to: str = "127.0.0.1:15005"
    rate_hz: float = Field(120.0, gt=0, le=1000)
    noise_p: float = Field(0.0, ge=0, description="m, per axis")
    # Deprecated: adds to plant.delays.mocap_latency_s (companion.vehicle.emitter.emitter_config).
    latency_s: float = Field(0.0, ge=0, description="deprecated: use plant.delays.mocap_latency_s")
    jitter_s: float = Field(0.0, ge=0)
    drop_prob: float = Field(0.0, ge=0, le=1)
    reorder_prob: float = Field(0.0, ge=0, le=1)
    load_occlusion_prob: float = Field(0.0, ge=0, le=1)
    dropout_at_s: float | None = Field(None, description="all frames stop at this time")
    dropout_for_s: float = Field(0.0, ge=0)
    # Real mocap rarely streams velocities; the truth velocity would make estimation trivial.
    send_velocity: bool = Field(False, description="fill vx vy vz (bit1) with truth + noise")
    noise_v: float = Field(0.0, ge=0, description="m/s, per axis, when send_velocity")


class ArduPilotJsonConfig(Strict):
    """``companion vehicle --firmware ardupilot-json`` (ArduPilot SITL ``--model JSON``)."""

    listen: str = Field("127.0.0.1:9002", description="UDP HOST:PORT SITL sends servo packets to")
    # AP_Motors' output range (the firmware's MOT_PWM_MIN/MAX: set them to the same values).
    MOT_PWM_MIN: int = Field(1000, ge=0, le=3000)
    MOT_PWM_MAX: int = Field(2000, ge=0, le=3000)
    motor_channels: tuple[int, int, int, int] = Field(
        (1, 2, 3, 4), description="SERVOn (1-based) of motors 1-4 (SERVOn_FUNCTION 33-36)"
    )
    default_rate_hz: float = Field(1200.0, gt=0, description="step rate if frame_rate is 0")
    max_step_s: float = Field(0.01, gt=0, description="longest physics step for one frame")

    @model_validator(mode="after")
    def _pwm(self) -> ArduPilotJsonConfig:
        if self.MOT_PWM_MAX <= self.MOT_PWM_MIN:
            raise ValueError(f"MOT_PWM_MAX ({self.MOT_PWM_MAX}) must exceed MOT_PWM_MIN")
        if any(not 1 <= c <= 32 for c in self.motor_channels):
            raise ValueError("motor_channels must be servo numbers 1..32")
        return self


class PX4SimConfig(Strict):
    """``companion vehicle --firmware px4-sim`` (PX4 ``simulator_mavlink``, PX4 is the client)."""

    host: str = Field("127.0.0.1", description="address the TCP server binds")
    port: int = Field(4560, ge=1, le=65535, description="base port; PX4 connects to port+instance")
    instance: int = Field(0, ge=0, le=255, description="PX4 instance (px4 -i N)")
    sensor_rate_hz: float = Field(250.0, gt=0, le=2000, description="HIL_SENSOR = physics step")
    mag_rate_hz: float = Field(100.0, gt=0)
    baro_rate_hz: float = Field(50.0, gt=0)
    gps: bool = Field(True, description="send HIL_GPS (off: mocap-only, see docs/firmware_sitl)")
    gps_rate_hz: float = Field(10.0, gt=0)
    accel_noise: float = Field(0.05, ge=0, description="m/s^2, 1 sigma")
    gyro_noise: float = Field(0.003, ge=0, description="rad/s, 1 sigma")
    mag_noise: float = Field(0.002, ge=0, description="gauss, 1 sigma")
    baro_noise: float = Field(0.005, ge=0, description="hPa, 1 sigma")
    # PX4's own simulators' default home; the field is the Earth's field there (approximate WMM
    # values): PX4 compares the measured strength / inclination with its own tables.
    home_lat: float = Field(47.397742, ge=-90, le=90)
    home_lon: float = Field(8.545594, ge=-180, le=180)
    home_alt: float = Field(488.0, description="m AMSL")
    mag_field_ned: tuple[float, float, float] = Field(
        (0.2152, 0.0124, 0.4323), description="gauss, NED"
    )
    lockstep_timeout_s: float = Field(
        1.0, gt=0, description="wall s to wait for HIL_ACTUATOR_CONTROLS before stepping anyway"
    )


class FirmwareBridgeConfig(Strict):
    """The physics server for real firmware (companion/vehicle/firmware_*.py)."""

    ardupilot: ArduPilotJsonConfig = ArduPilotJsonConfig()
    px4: PX4SimConfig = PX4SimConfig()
    # The vehicle waits on a stand at sim_vehicle.start_position until the commanded static
    # thrust reaches this fraction of the weight of vehicle + load.
    stand_release: float = Field(1.0, gt=0, le=2.0)
    # Lock-step with the companion too: after each mocap frame wait (wall, bounded) until
    # `companion run` with runtime.lockstep has acknowledged it (it joins with its first ack).
    companion_lockstep: bool = False
    companion_timeout_s: float = Field(1.0, gt=0, description="wall s per frame, then go on")
    # The truth mode: the firmware's own physics, a load simulated from its ground truth.
    truth: FirmwareTruthConfig = FirmwareTruthConfig()


class SimVehicleConfig(Strict):
    mavlink: str = "udpout:127.0.0.1:14540"
    autopilot: Literal["px4", "ardupilot"] = "px4"
    system_id: int = Field(1, ge=1, le=255)
    # Default stream rates: PX4 (Onboard link) ATTITUDE_QUATERNION + LOCAL_POSITION_NED;
    # ArduPilot ATTITUDE (EXTRA1) + LOCAL_POSITION_NED (POSITION), ATTITUDE_QUATERNION only when
    # asked with SET_MESSAGE_INTERVAL. The companion's requests change them on the link.
    attitude_rate_hz: float = Field(50.0, gt=0)
    position_rate_hz: float = Field(30.0, gt=0)
    truth_rate_hz: float = Field(1000.0, gt=0)
    speed: float = Field(1.0, gt=0, description="sim seconds per wall second")
    # Vehicle's own thrust model (may differ from the companion's).
    hover_throttle: float = Field(0.5, gt=0, lt=1)
    com_of_loss_t: float = Field(1.0, gt=0)
    # PX4 offboard-loss action with RC (COM_OBL_RC_ACT, 0 = Position) and the RC-loss action that
    # replaces a manual-control fallback without RC (NAV_RCL_ACT, 2 = Return), PX4 defaults.
    com_obl_rc_act: int = Field(0, ge=0, le=7)
    nav_rcl_act: int = Field(2, ge=1, le=7)
    rc_connected: bool = Field(False, description="an RC link is present (as in SITL: none)")
    guid_timeout: float = Field(3.0, gt=0)
    guid_options: int = 8
    # Firmware parameters over the personality's defaults (sim_vehicle.py _default_params: the
    # firmware's own defaults for the EKF sources and GPS), e.g. {"EK3_SRC1_POSXY": 6}.
    params: dict[str, float] = Field(default_factory=dict)
    # GPS_RAW_INT fix_type the ArduPilot personality reports while GPS1_TYPE != 0 (3 = 3D fix;
    # 1 = a receiver without a fix, as indoors); with GPS1_TYPE = 0 it reports 0 (no GPS).
    gps_fix_type: int = Field(3, ge=0, le=8)
    start_position: tuple[float, float, float] = (0.0, 0.0, -1.5)
    start_mode: Literal["hold", "posctl"] = "posctl"
    start_armed: bool = True
    mocap: MocapEmitterConfig = MocapEmitterConfig()
    disturbances: bool = Field(True, description="plant disturbances (plant.quad_disturbance...)")
    signing_key_file: str | None = Field(None, description="MAVLink2 signing key (32 B or phrase)")
    seed: int = 0
    # A scripted pilot: flips the RC mode switch this long after the vehicle entered the
    # companion's mode (OFFBOARD / GUIDED), as a pilot taking over mid-flight would.
    pilot_takeover_after_s: float | None = Field(None, gt=0)
    pilot_takeover_mode: Literal["posctl", "hold", "land"] = "posctl"
    firmware: FirmwareBridgeConfig = FirmwareBridgeConfig()
