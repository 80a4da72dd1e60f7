"""Config sections of the flight runtime: mocap input, MAVLink link, control loop, mission,
safety supervisor, flight log, estimator forwarding."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator

from .core import IdentifyExcitation, ReferenceConfig, Strict


class MocapBodies(Strict):
    """Rigid-body ids (or names, for NatNet/Vicon) of the two tracked bodies."""

    vehicle: int | str = 1
    load: int | str = 2


class MocapConfig(Strict):
    format: Literal["qslm", "natnet", "vicon"] = "qslm"
    listen: str = Field("127.0.0.1:15005", description="HOST:PORT to bind")
    allow_from: list[str] = Field(default_factory=lambda: ["127.0.0.1"])
    bodies: MocapBodies = MocapBodies()
    axes: Literal["ned", "y-up", "z-up", "enu"] = "ned"
    yaw_offset_deg: float = 0.0
    rcvbuf_bytes: int = Field(1 << 20, ge=4096)
    # What the mocap system is set to stream at (the wire formats carry no rate): check-config
    # compares it with the control and forwarding rates.
    expected_rate_hz: float = Field(120.0, gt=0, le=2000, description="frames per second")
    # The QSLM sender's t_us clock: "own" (unknown to the companion), or "shared": this host's
    # CLOCK_MONOTONIC (a sender on the same machine), so each frame's age since its capture is
    # known and logged (mocap_exposure_age_ms, for companion identify). NatNet gives the age
    # itself (mid-exposure and transmit stamps), whatever this says.
    sender_clock: Literal["own", "shared"] = "own"
    # NatNet specifics
    natnet_server: str | None = None
    natnet_version: str | None = None
    natnet_multicast: str = "239.255.42.99"
    natnet_keepalive_s: float = Field(1.0, gt=0)
    natnet_command_port: int = Field(
        1510, ge=1, le=65535, description="server command port (NAT_CONNECT, keep-alives)"
    )


# Telemetry the companion can ask for with MAV_CMD_SET_MESSAGE_INTERVAL (message name -> Hz).
StreamName = Literal[
    "ATTITUDE_QUATERNION",
    "ATTITUDE",
    "LOCAL_POSITION_NED",
    "ODOMETRY",
    "HIGHRES_IMU",
    "ATTITUDE_TARGET",
    "EXTENDED_SYS_STATE",
    "SYS_STATUS",
    "BATTERY_STATUS",
]
StreamRate = Annotated[float, Field(gt=0, le=1000)]


class MavlinkConfig(Strict):
    url: str = "udpin:127.0.0.1:14540"
    autopilot: Literal["px4", "ardupilot"] = "px4"
    source_system: int = Field(1, ge=1, le=255)
    source_component: int = Field(195, ge=1, le=255)
    target_system: int = Field(1, ge=0, le=255)
    target_component: int = Field(1, ge=0, le=255)
    signing_key_file: str | None = None
    heartbeat_timeout_s: float = Field(3.0, gt=0)
    arm: bool = False
    handback_mode: Literal["posctl", "hold", "land"] = "posctl"
    # Asked for in turn when the autopilot refuses handback_mode (PX4 without RC refuses
    # Position): a hand-back must not end with the stream just stopping.
    handback_fallback: list[Literal["posctl", "hold", "land"]] = ["hold", "land"]
    # Requested at start on this link with MAV_CMD_SET_MESSAGE_INTERVAL (the interval applies to
    # the link the command arrives on) and re-requested while they do not arrive. The runtime
    # consumes ATTITUDE_QUATERNION (thrust projection, angle-boost compensation, tilt check);
    # ArduPilot never streams it unless asked, PX4 streams it at 50 Hz on an Onboard link.
    message_rates: dict[StreamName, StreamRate] = Field(
        default_factory=lambda: {"ATTITUDE_QUATERNION": 50.0}
    )
    attitude_min_rate_hz: float = Field(
        20.0, gt=0, description="engage only while ATTITUDE_QUATERNION arrives at least this fast"
    )
    stream_timeout_s: float = Field(
        3.0, gt=0, description="start-up: wait this long for the requested streams, then refuse"
    )
    stream_retry_s: float = Field(1.0, gt=0, description="re-request a stream not arriving")


class EstimatorConfig(Strict):
    """Velocity filter over timestamped mocap positions (see runtime.estimation)."""

    velocity_cutoff_hz: float = Field(8.0, gt=0)
    cable_rate_cutoff_hz: float = Field(8.0, gt=0)
    cable_length_tolerance: float = Field(0.15, gt=0, description="m, |p_L - p_Q| vs l")


class PerBody(Strict):
    """One threshold for the vehicle and one for the load (``null``: that check is off)."""

    vehicle: float | None = Field(..., gt=0)
    load: float | None = Field(..., gt=0)


class SupervisorConfig(Strict):
    """Safety supervisor (runtime.supervisor). The divergence checks (floor margin, swing,
    saturation, vertical speed, tracking error) hand back *before* a crash; before engagement the
    estimate-based ones read 'not ready'. Defaults suit a motion-capture room with its floor at
    z = 0 (NED) and missions of walking pace; a check whose threshold is ``null`` is off."""

    mocap_hold_s: float = Field(0.1, gt=0)
    mocap_timeout_s: float = Field(0.5, gt=0)
    geofence_min: tuple[float, float, float] = (-5.0, -5.0, -4.0)
    geofence_max: tuple[float, float, float] = (5.0, 5.0, 0.2)
    tilt_abort_deg: float = Field(60.0, gt=0, le=90)
    slack_tension_n: float = Field(0.05, ge=0, description="estimated tension below = slack")
    slack_hold_s: float = Field(0.2, ge=0)
    # Floor: the height above the floor *predicted* once the autopilot has stopped the descent
    # after the hand-back, so a fast descent hands back while there is still room to brake. The
    # stop follows the autopilots' stopping-point rule (ArduPilot AC_PosControl
    # get_stopping_point_z_cm / AP_Math stopping_distance): v/P below decel/P, else
    # decel/(2 P^2) + v^2/(2 decel), after a reaction delay.
    floor_z: float = Field(0.0, description="NED z of the floor in the mocap frame, m")
    floor_margin_m: PerBody = Field(
        PerBody(vehicle=0.5, load=0.2),
        description="m: abort when a body's predicted height above the floor falls below",
    )
    floor_stop_p: float = Field(
        1.0,
        gt=0,
        description="1/s: the autopilot's vertical position gain (ArduPilot PSC_POSZ_P, PX4 "
        "MPC_Z_P, both 1.0 by default)",
    )
    floor_decel_m_s2: float = Field(
        2.5,
        gt=0,
        description="m/s^2: deceleration the autopilot stops a descent with (ArduPilot "
        "PILOT_ACCEL_Z 250 cm/s^2; PX4 MPC_ACC_UP_MAX 4 m/s^2)",
    )
    floor_reaction_s: float = Field(
        0.2, ge=0, description="s: from the abort to the autopilot braking (mode switch, latency)"
    )
    # Cable swing: the angle between the cable (estimate q) and the vertical.
    swing_max_deg: float | None = Field(
        45.0, gt=0, le=180, description="deg: abort above this for swing_hold_s"
    )
    swing_hold_s: float = Field(0.2, ge=0, description="s the swing must stay above the limit")
    # Vertical speed |v_z| of each body (estimate).
    vz_max_m_s: PerBody = Field(
        PerBody(vehicle=1.5, load=2.0), description="m/s: abort above this for vz_hold_s"
    )
    vz_hold_s: float = Field(0.1, ge=0, description="s the speed must stay above the limit")
    # Saturation: the share of commands clipped (controller thrust/tilt limits, or the set-point
    # gate's tilt/throttle clamp) over a sliding window while engaged.
    saturation_fraction: float | None = Field(
        0.8, gt=0, le=1, description="abort when at least this share of the window is clipped"
    )
    saturation_window_s: float = Field(1.0, gt=0, description="s, sliding window")
    # Tracking error |e_p| (load position minus reference) while engaged.
    track_err_max_m: float | None = Field(
        1.0, gt=0, description="m: abort above this for track_err_hold_s"
    )
    track_err_hold_s: float = Field(0.2, ge=0)
    # Growth: the error envelope (max |e_p| per block) rising block after block for
    # track_growth_s, ending above track_growth_floor_m and track_growth_ratio times where it
    # started. The floor keeps a start-up transient (a blend into the trajectory) from tripping it.
    track_growth_s: float | None = Field(
        3.0, gt=0, description="s of uninterrupted envelope growth that abort"
    )
    track_growth_block_s: float = Field(
        1.0,
        gt=0,
        description="s per envelope block: longer than the period of |e_p| in a swing (half the "
        "pendulum period, 0.8 s for a 0.6 m cable)",
    )
    track_growth_floor_m: float = Field(0.3, ge=0, description="m: growth below this is ignored")
    track_growth_grace: float = Field(
        1.0,
        ge=0,
        description="x mission.blend_s after engagement: the growth check records the error's "
        "peak and growth counts only above it (0: from the first command, the old check)",
    )
    track_growth_ratio: float = Field(
        1.5, ge=1, description="last envelope / first envelope of the growing run"
    )


class MissionConfig(Strict):
    prestream_s: float = Field(1.2, ge=1.0)
    # The pre-stream's attitude (hover thrust): 'level' at the measured yaw, or the 'measured'
    # attitude held. The autopilot flies it from its switch until its 1 Hz HEARTBEAT shows the
    # mode (0.8 s on PX4 SIH): a held tilt keeps accelerating the vehicle there (0.3 m/s at the
    # engage in the truth-mode flights), level only lets it coast.
    prestream_attitude: Literal["level", "measured"] = "level"
    # With 'level': brake the measured velocity over this time constant (tilt <= ~5 deg, the
    # thrust about the hover thrust), so that a hover throttle a few percent off or the
    # autopilot's hold drift does not grow through the ~1 s before the mode is seen (PX4 SIH,
    # truth mode: 0.25 m/s^2 upwards on 0.515 throttle, engage peaks 0.30-0.34 m). 0: off.
    prestream_damping_s: float = Field(
        1.0, ge=0, le=10, description="s, the pre-stream's velocity braking (0: off)"
    )
    blend_s: float = Field(
        3.0, ge=0, description="from the load's engage point into the trajectory"
    )
    duration: float = Field(20.0, gt=0, description="trajectory time before handing back")
    reference: ReferenceConfig = ReferenceConfig(
        kind="circle", center=(0.0, 0.0, -1.0), radius=1.0, omega=1.0, climb_rate=0.0
    )
    relative: bool = Field(True, description="reference is offset so it starts at the load")
    # Where the engage blend starts. 'load': at the load, at rest. 'below-vehicle': at the load's
    # hanging point below the vehicle (measured cable length), moving with the vehicle's velocity,
    # which decays over engage_coast_s: a swing or a drift at the engage is then an error the
    # controller removes, not a reference that stops dead where the swing happened to be.
    engage_from: Literal["load", "below-vehicle"] = "load"
    engage_coast_s: float = Field(
        0.5, ge=0, le=5, description="s, decay of the start velocity (below-vehicle)"
    )
    # The mode is requested only once the vehicle holds still: on PX4 SIH the autopilot's Hold was
    # still drifting at 0.06-0.47 m/s when the pre-stream ended, and every engage peak over 0.3 m
    # (3 of 16 flights, docs/firmware_sitl.md) started from such a drift.
    engage_max_speed: float | None = Field(
        0.15,
        gt=0,
        description="m/s: request OFFBOARD/GUIDED only when the measured vehicle speed is below "
        "this (null: no check); with mission.engage: pilot it is not checked",
    )
    engage_settle_timeout_s: float = Field(
        20.0,
        gt=0,
        description="s after the pre-stream: still not below engage_max_speed, the flight ends "
        "without engaging",
    )
    # Identification doublets on the set point (companion identify; docs/identify.md).
    identify: IdentifyExcitation = IdentifyExcitation()
    # 'request': after the pre-stream the app asks for OFFBOARD/GUIDED itself. 'pilot': it keeps
    # pre-streaming and engages only when the pilot selects that mode (the safe choice for a
    # service that may be restarted mid-flight: it never takes control on its own).
    engage: Literal["request", "pilot"] = "request"


class OriginConfig(Strict):
    """Where the lab is: the EKF origin and home sent to an ArduPilot without GPS. Indoors with
    mocap any point works for navigation (positions are local); the real one gives the right
    magnetic declination and logs that plot on a map. Default: ArduPilot SITL's (CMAC)."""

    lat_deg: float = Field(-35.363261, ge=-90, le=90)
    lon_deg: float = Field(149.165230, ge=-180, le=180)
    alt_m: float = Field(584.0, ge=-500, le=9000, description="m above mean sea level")


class ForwardConfig(Strict):
    """Mocap pose of the vehicle to the autopilot's estimator. When enabled the preflight checks
    that the estimator fuses it (ArduPilot EK3_SRC1_* / VISO_TYPE, PX4 EKF2_EV_CTRL /
    EKF2_HGT_REF) and, on an ArduPilot without GPS, sets the EKF origin and home."""

    enabled: bool = False
    message: Literal["odometry", "vision_position_estimate"] = "odometry"
    rate_hz: float = Field(30.0, gt=0, le=200)
    frame: Literal["local_ned", "local_frd"] = "local_frd"
    # auto: send SET_GPS_GLOBAL_ORIGIN + MAV_CMD_DO_SET_HOME when ArduPilot has no GPS
    # (GPS1_TYPE / GPS_TYPE = 0, or no 3D fix in GPS_RAW_INT); always / never: regardless.
    set_origin: Literal["auto", "always", "never"] = "auto"
    origin: OriginConfig = OriginConfig()
    # false: skip the estimator-source check (a deliberately mixed set-up, e.g. GPS + vision).
    check_ekf_sources: bool = True


class TelemetryConfig(Strict):
    """Live view of the controller's internals while flying (companion/runtime/telemetry.py).

    Off by default. Sent after the set point has left (an ``on_cycle`` hook), at ``rate_hz``.
    """

    # PlotJuggler's "UDP Server" data source with the JSON message protocol: one JSON object per
    # datagram, its "timestamp" field (s) the time axis. HOST:PORT, or null = off.
    plotjuggler: str | None = None
    rate_hz: float = Field(50.0, gt=0, le=500, description="PlotJuggler datagrams per second")
    # NAMED_VALUE_FLOAT / DEBUG_VECT to the autopilot, which logs them (PX4: topics
    # debug_key_value / debug_vect, logged with SDLOG_PROFILE bit 5 "debug").
    autopilot_debug: bool = False
    autopilot_rate_hz: float = Field(
        5.0, gt=0, le=50, description="complete sets of debug messages per second"
    )
    # At most this many debug messages per control cycle (a set is spread over cycles).
    autopilot_max_per_cycle: int = Field(2, ge=1, le=20)

    @field_validator("plotjuggler")
    @classmethod
    def _host_port(cls, v: str | None) -> str | None:
        if v is None:
            return v
        host, sep, port = v.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"expected HOST:PORT (e.g. 127.0.0.1:9870), got {v!r}")
        return v


class RuntimeConfig(Strict):
    rate_hz: float = Field(100.0, ge=10, le=500)
    trigger: Literal["clock", "mocap"] = "clock"
    dry_run: bool = False
    log_dir: str = "logs"
    log_format: Literal["csv"] = "csv"
    attitude_fresh_s: float = Field(0.1, gt=0)
    # Lock-step with a simulator (companion vehicle --firmware ... with
    # sim_vehicle.firmware.companion_lockstep): the clock is the mocap frames' sender time (QSLM
    # t_us = simulation time), a control cycle runs when it passes each 1/rate_hz deadline, and
    # every frame is acknowledged to its sender (companion/mocap/lockstep.py). QSLM only.
    lockstep: bool = False
