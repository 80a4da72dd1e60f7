"""Simulated MAVLink vehicle: the slung-load truth plant behind a PX4- or ArduPilot-like wire face.

plant.delays (companion/model/sensing.py): ATTITUDE_QUATERNION / ATTITUDE report the estimate
(the airframe's attitude-estimate noise) as it was ``attitude_delay_s`` ago, a SET_ATTITUDE_TARGET
acts ``setpoint_delay_s`` after it arrives, and the mocap emitter has ``mocap_latency_s`` (and
``mocap_rate_hz`` when set; the deprecated ``sim_vehicle.mocap.latency_s`` adds to it).

On the wire (component 1, MAVLink 2): HEARTBEAT at 1 Hz and after each state change, telemetry
as each firmware streams it by default, changed per message by MAV_CMD_SET_MESSAGE_INTERVAL
(ACCEPTED; FAILED for a message it cannot stream; ArduPilot rounds the interval to whole ms):

* PX4 (Onboard link, ``Mavlink::configure_streams_to_default``): ATTITUDE_QUATERNION and
  LOCAL_POSITION_NED, EXTENDED_SYS_STATE, SYS_STATUS, TIMESYNC requests; status reports as EVENT
  (410) messages, not STATUSTEXT; DO_SET_MODE answered by two COMMAND_ACKs, ACCEPTED from the
  MAVLink receiver and then Commander's result (PX4 pull request 27343).
* ArduPilot (stream groups of ``GCS_MAVLINK_Copter.cpp``): ATTITUDE (EXTRA1), LOCAL_POSITION_NED
  (POSITION), SYS_STATUS and GPS_RAW_INT at 1 Hz (EXTENDED_STATUS); never ATTITUDE_QUATERNION
  unless asked. GPS_RAW_INT's fix_type is 0 (no GPS) with GPS1_TYPE = 0, else
  ``sim_vehicle.gps_fix_type``. SET_GPS_GLOBAL_ORIGIN sets the EKF origin (the first one only);
  MAV_CMD_DO_SET_HOME (COMMAND_INT, MAV_FRAME_GLOBAL) is FAILED
  until an origin is set (``Copter::set_home``: "check EKF origin has been set",
  ArduCopter/commands.cpp), ACCEPTED after.

COMMAND_ACK for every COMMAND_LONG / COMMAND_INT, PARAM_VALUE for the parameters the companion
reads (PX4 sends integer parameters bytewise in the float), with the firmware's defaults for the
estimator sources and GPS (ArduPilot AP_NavEKF_Source.cpp: EK3_SRC1_POSXY/VELXY 3 GPS, POSZ 1
Baro, YAW 1 Compass; AP_VisualOdom.cpp VISO_TYPE 0; AP_GPS_Params.cpp GPS1_TYPE 1 AUTO; PX4
params_external_vision.yaml EKF2_EV_CTRL 0, ekf2 params EKF2_HGT_REF 1 GPS) unless
``sim_vehicle.params`` overrides them. It flies
SET_ATTITUDE_TARGET (attitude + normalised thrust, converted to Newtons by the vehicle's own linear
thrust model through ``hover_throttle`` at the true hover weight) in OFFBOARD (PX4) / GUIDED
(ArduPilot) and otherwise holds position with its own controller (:mod:`.hold`).

The autopilot rules that matter for a companion are modelled: PX4 refuses OFFBOARD unless set
points have streamed at > 2 Hz for > 1 s and after COM_OF_LOSS_T without them switches to
COM_OBL_RC_ACT (Position) or, without RC, to NAV_RCL_ACT (Return: fly back over the start point
and hold) (``Failsafe::checkModeFallback``, commander/failsafe/failsafe.cpp); ArduPilot takes
attitude targets only in GUIDED(_NOGPS), treats thrust as a climb rate unless GUID_OPTIONS bit 3
is set, boosts the thrust by 1/cos(tilt) of the measured attitude with ATC_ANGLE_BOOST = 1
(``companion.control.setpoint.ardupilot_throttle_boosted``), and holds position after
``guid_timeout`` without targets.

Time: simulation time advances at ``speed`` x wall time in 1/truth_rate steps, several per event
loop wakeup; falling more than 20 ms (wall) behind is an overrun, counted and reported. Every
schedule (telemetry, mocap, timeouts) runs on the simulation clock.

The floor (z = 0 NED) is a contact, not a pass-through: a body reaching it stops there, the event
is counted, announced in STATUSTEXT and printed.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from companion.config import Config
from companion.control.setpoint import ardupilot_throttle_boosted
from companion.geometry import body_z_of, euler_from_quat, quat_conj, quat_mul
from companion.mavlink import modes
from companion.mavlink.endpoint import MavEndpoint, load_signing_key
from companion.mavlink.events import FAILSAFE_ACTIONS, encode_event
from companion.mavlink.streams import MAV_CMD_SET_MESSAGE_INTERVAL, MESSAGE_IDS
from companion.model.airframe import Airframe
from companion.model.inner_loop.base import AttitudeTarget
from companion.model.sensing import DelayLine
from companion.types import Quat, Vec3

from .emitter import MocapEmitter, emitter_config
from .hold import PositionHold

MAV_TYPE_QUADROTOR = 2
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_LANDING = 4

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_CMD_DO_SET_HOME = 179
MAV_FRAME_GLOBAL = 0

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400

MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
_INT_FORMATS = {MAV_PARAM_TYPE_INT8: "<b", MAV_PARAM_TYPE_INT32: "<i"}

# What the vehicle can stream (others: SET_MESSAGE_INTERVAL FAILED).
STREAMABLE = ("ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE",
              "SYS_STATUS")  # fmt: skip
_STREAM_BY_ID = {MESSAGE_IDS[n]: n for n in STREAMABLE}
# PX4 COM_OBL_RC_ACT / NAV_RCL_ACT values -> mode (Failsafe::fromOffboardLossActParam,
# fromNavDllOrRclActParam) and the failsafe action reported in the EVENT.
PX4_OBL_MODES = {0: ("posctl", 2), 1: ("altctl", 3), 2: ("stabilized", 4), 3: ("rtl", 6),
                 4: ("land", 7), 5: ("hold", 5)}  # fmt: skip
PX4_RCL_MODES = {1: ("hold", 5), 2: ("rtl", 6), 3: ("land", 7), 7: ("hold", 5)}

# SET_ATTITUDE_TARGET type_mask bits that make a set point useless to this vehicle.
MASK_IGNORE_RATES = 7  # roll, pitch and yaw rate bits
MASK_IGNORE_THROTTLE = 64
MASK_IGNORE_ATTITUDE = 128

# PX4 "proof of life": set points closer than this keep a stream alive (> 2 Hz).
PX4_STREAM_GAP_S = 0.5
PX4_STREAM_MIN_S = 1.0
OVERRUN_S = 0.02
LAND_RATE = 0.5  # m/s, descent of LAND
ARDUPILOT_CLIMB_MAX = 2.5  # m/s at thrust 1 when thrust is a climb rate
FLOOR_REARM_M = 0.02  # a body must leave the floor by this much before a new contact counts


class SimVehicle:
    """The simulated vehicle. ``await run()`` until :meth:`stop`; :meth:`stats` any time."""

    def __init__(
        self,
        cfg: Config,
        clock: Callable[[], float] = time.monotonic,
        out: Callable[[str], None] | None = print,
    ) -> None:
        self.cfg = cfg
        sv = cfg.sim_vehicle
        self.sv = sv
        self.ap: modes.Autopilot = sv.autopilot
        self.sysid = sv.system_id
        self._clock = clock
        self._out = out
        self.dt = 1.0 / sv.truth_rate_hz
        pc = cfg.plant
        # Plant + the autopilot's inner loop (the paper's lag, or PX4's / ArduPilot's controllers
        # in front of the rigid body): its personality is this vehicle's unless configured.
        self.airframe = Airframe(
            cfg,
            personality=self.ap,
            disturbances=sv.disturbances,
            truth_rate=sv.truth_rate_hz,
            seed=sv.seed,
            hover_throttle=sv.hover_throttle,
        )
        self.plant = self.airframe.plant
        self.m_A = pc.quad_mass + pc.load_mass
        self.g = pc.gravity
        # The vehicle's own thrust model: linear, hover_throttle at the true hover weight.
        self.hover_thrust = self.m_A * self.g
        p0 = sv.start_position
        self.airframe.reset((p0[0], p0[1], p0[2] + pc.cable_length))
        self.hold = PositionHold(self.m_A, self.g)
        self.hold.hold_at(p0, keep_integral=False)
        self.mode = modes.normalize_name(self.ap, sv.start_mode)
        self.armed = sv.start_armed
        self.yaw = 0.0
        self.fw_params = self._default_params()
        self.guid_options = int(self.fw_params.get("GUID_OPTIONS", sv.guid_options))
        # Telemetry: message name -> rate (Hz, 0 = off) on the (single) link, per personality.
        self.streams: dict[str, float] = self._default_streams()
        self._next_msg: dict[str, float] = dict.fromkeys(STREAMABLE, 0.0)
        self._event_seq = 0
        key = load_signing_key(sv.signing_key_file) if sv.signing_key_file else None
        self.endpoint = MavEndpoint(
            sv.mavlink,
            self.sysid,
            1,
            "ardupilotmega" if self.ap == "ardupilot" else "common",
            self._on_message,
            signing_key=key,
            clock=clock,
        )
        # plant.delays (companion/model/sensing.py): the mocap latency / rate of the emitter, the
        # attitude telemetry's delay (the estimate's noise is the airframe's), the set points'
        # transport delay.
        mocap_cfg, note = emitter_config(cfg)
        if note is not None and out is not None:
            out(f"warning: {note}")
        self.emitter = MocapEmitter(mocap_cfg, seed=sv.seed)
        dl = pc.delays
        self._att_line: DelayLine[Quat] | None = (
            DelayLine(dl.attitude_delay_s) if dl.attitude_delay_s > 0.0 else None
        )
        self.sp_delay = dl.setpoint_delay_s
        self._sp_queue: deque[tuple[float, Any]] = deque()
        # Set point state (sim times).
        self.sp_q: Quat = (1.0, 0.0, 0.0, 0.0)
        self.sp_thrust = 0.0  # normalised
        self.sp_rates: Vec3 | None = None  # body-rate feed-forward, when not ignored
        self.sp_t: float | None = None
        self.sp_stream_start: float | None = None
        self.guided_timed_out = False
        self._mode_t = 0.0
        # Schedules (sim time).
        self._next_hb = 0.0
        self._next_slow = 0.0
        self._last_att: dict[str, tuple[float, Quat]] = {}
        self._on_floor = {"load": False, "vehicle": False}
        self._landed = False
        # Counters.
        self.setpoints_received = 0
        self.setpoints_applied = 0
        self.setpoints_rejected = 0
        self.offboard_refusals = 0
        self.failsafes = 0
        self.guided_timeouts = 0
        self.floor_events = 0
        self.overruns = 0
        self.max_lag_s = 0.0
        self.time_slips = 0
        self.odometry_received = 0
        self.vision_received = 0
        # (lat degE7, lon degE7, alt mm) as received; None until set.
        self.ekf_origin: tuple[int, int, int] | None = None
        self.home: tuple[int, int, float] | None = None
        self.timesync_replies = 0
        self.commands: dict[int, int] = {}
        self.stream_requests: list[tuple[str, float]] = []  # (message, interval us) accepted
        self.events: list[str] = []
        self._stop = asyncio.Event()
        self._running = False

    # -- public ----------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.plant.t

    def stop(self) -> None:
        self._stop.set()

    def open(self) -> None:
        """Open the MAVLink endpoint and the mocap socket (``run`` does this)."""
        self.endpoint.open()
        self.emitter.open()

    def close(self) -> None:
        self.endpoint.close()
        self.emitter.close()

    async def run(self) -> None:
        """Real-time loop: sim time = speed x wall time, until :meth:`stop`."""
        self.open()
        self._running = True
        speed = self.sv.speed
        dt = self.dt
        # Enough steps per wakeup to catch up from a 20 ms stall without starving the reader.
        max_batch = max(20, int(0.05 * speed / dt))
        w0 = self._clock()
        t0 = self.t
        in_overrun = False
        try:
            self._heartbeat()
            while not self._stop.is_set():
                target = t0 + speed * (self._clock() - w0)
                n = int((target - self.t) / dt + 1e-9)
                for _ in range(min(n, max_batch)):
                    self.step(dt)
                lag_wall = (target - self.t) / speed
                if lag_wall > self.max_lag_s:
                    self.max_lag_s = lag_wall
                if lag_wall > OVERRUN_S:
                    if not in_overrun:
                        in_overrun = True
                        self.overruns += 1
                        self._event(f"overrun: simulation {lag_wall * 1e3:.0f} ms behind wall time")
                    if lag_wall > 0.25:
                        # Cannot catch up: let simulation time slip instead of a death spiral.
                        w0 = self._clock()
                        t0 = self.t
                        self.time_slips += 1
                elif lag_wall < 0.005:
                    in_overrun = False
                try:
                    await asyncio.wait_for(self._stop.wait(), 0.001)
                except asyncio.TimeoutError:
                    pass
        finally:
            self._running = False
            self.close()

    def stats(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "autopilot": self.ap,
            "mode": self.mode,
            "armed": self.armed,
            "setpoints_received": self.setpoints_received,
            "setpoints_applied": self.setpoints_applied,
            "setpoints_rejected": self.setpoints_rejected,
            "offboard_refusals": self.offboard_refusals,
            "failsafes": self.failsafes,
            "guided_timeouts": self.guided_timeouts,
            "floor_events": self.floor_events,
            "overruns": self.overruns,
            "max_lag_ms": self.max_lag_s * 1e3,
            "time_slips": self.time_slips,
            "odometry_received": self.odometry_received,
            "vision_received": self.vision_received,
            "timesync_replies": self.timesync_replies,
            "mavlink": self.endpoint.stats() if self.endpoint.mav is not None else {},
            "mocap": self.emitter.stats(),
        }

    def summary(self) -> str:
        s = self.stats()
        return (
            f"vehicle: t={s['t']:.1f} s mode={s['mode']} armed={s['armed']} "
            f"overruns={s['overruns']} floor_events={s['floor_events']} "
            f"setpoints received={s['setpoints_received']} applied={s['setpoints_applied']} "
            f"rejected={s['setpoints_rejected']} failsafes={s['failsafes'] + s['guided_timeouts']} "
            f"mocap frames={s['mocap']['frames_sent']} "
            f"ekf_origin={'set' if self.ekf_origin is not None else 'none'} "
            f"home={'set' if self.home is not None else 'none'}"
        )

    # -- simulation ------------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """One truth step: autopilot logic, plant, floor, then whatever telemetry is due."""
        t = self.t
        q_sp = self._sp_queue
        while q_sp and q_sp[0][0] <= t + 1e-9:  # set points whose transport delay has passed
            self._on_attitude_target(q_sp.popleft()[1])
        self._supervise(t)
        target = self._target(t)
        if target is not None:
            self.airframe.step(target, dt)
        else:
            d, T = self._command(t, dt)
            self.airframe.step_force(d, T, dt, self.yaw)
        self._floor()
        t = self.t
        if self._att_line is not None:
            self._att_line.offer(t, self.airframe.attitude_estimate(self.yaw))
        if self.emitter.due(t):
            p = self.plant
            self.emitter.capture(t, p.p_Q, self.attitude(), p.v_Q, p.p_L, p.v_L)
        self.emitter.flush(t)
        if self.endpoint.mav is not None:
            self._telemetry(t)

    def attitude(self) -> Quat:
        return self.plant.attitude(self.yaw)

    def telemetry_attitude(self) -> Quat:
        """The attitude the autopilot reports now: its estimate (plant.delays noise),
        ``plant.delays.attitude_delay_s`` old."""
        line = self._att_line
        if line is None:
            return self.airframe.attitude_estimate(self.yaw)
        q = line.get(self.t)
        return q if q is not None else (line.oldest() or self.attitude())

    def in_companion_mode(self) -> bool:
        return modes.is_companion_mode(self.ap, self.mode)

    def _sp_fresh(self, t: float, timeout: float) -> bool:
        return self.sp_t is not None and t - self.sp_t <= timeout

    def _supervise(self, t: float) -> None:
        """Offboard-loss failsafe (PX4) and guided timeout (ArduPilot)."""
        if not self.in_companion_mode():
            return
        after = self.sv.pilot_takeover_after_s
        if after is not None and t - self._mode_t >= after:
            mode = self.sv.pilot_takeover_mode
            self._statustext(
                f"RC: pilot switched to {mode}", 4, "sim_pilot_switch",
                struct.pack("<I", modes.encode_custom_mode(self.ap, mode)),
            )  # fmt: skip
            self._set_mode(mode)
            return
        if self.ap == "px4":
            if not self._sp_fresh(t, self.fw_params["COM_OF_LOSS_T"]):
                self.failsafes += 1
                mode, action = self._offboard_loss_fallback()
                self._statustext(
                    f"Failsafe activated: switching to {FAILSAFE_ACTIONS[action]}", 2,
                    "commander_failsafe_enter_generic",
                    struct.pack("<IB", modes.encode_custom_mode("px4", "offboard"), action),
                )  # fmt: skip
                self._set_mode(mode)
        else:
            # Timed from the last target, or from entering GUIDED when none came yet.
            last = self.sp_t if self.sp_t is not None else self._mode_t
            fresh = t - last <= self.sv.guid_timeout
            if not fresh and not self.guided_timed_out:
                self.guided_timed_out = True
                self.guided_timeouts += 1
                self._hold_here()
                self._statustext("GUIDED: attitude target timeout, holding", 4)
            elif fresh and self.guided_timed_out:
                self.guided_timed_out = False

    def _flying_setpoint(self) -> bool:
        return (
            self.armed
            and self.in_companion_mode()
            and self.sp_t is not None
            and not self.guided_timed_out
        )

    def _target(self, t: float) -> AttitudeTarget | None:
        """The companion's set point as the inner loop gets it, when it is what flies."""
        if not self._flying_setpoint():
            return None
        if self.ap == "ardupilot" and not (self.guid_options & 8):
            return None  # thrust is a climb rate: the vehicle's own vertical loop (_command)
        thrust = self.sp_thrust
        if self.airframe.inner is None:
            # The paper plant has no firmware inner loop: apply ArduPilot's angle boost here (the
            # rigid-body ArduPilot inner loop applies its own).
            thrust = self._throttle_out(thrust)
        return AttitudeTarget(self.sp_q, thrust, self.sp_rates)

    def _command(self, t: float, dt: float) -> tuple[Vec3, float]:
        p = self.plant
        if not self.armed:
            return p.thrust_dir, 0.0
        if self._flying_setpoint():
            d = body_z_of(self.sp_q)
            thrust_dir = (-d[0], -d[1], -d[2])
            if self.ap == "ardupilot" and not (self.guid_options & 8):
                # Thrust is a climb-rate request (0.5 = hold altitude).
                climb = (self.sp_thrust - 0.5) * 2.0 * ARDUPILOT_CLIMB_MAX
                up = max(-thrust_dir[2], 0.3)
                az = 2.0 * (-climb - p.v_Q[2])  # NED: climbing is negative vz
                return thrust_dir, max(0.0, self.m_A * (self.g - az) / up)
            return thrust_dir, self.sp_thrust / self.sv.hover_throttle * self.hover_thrust
        if self.mode == "land":
            self.hold.descend(LAND_RATE, dt)
        return self.hold.update(p.p_Q, p.v_Q, dt)

    def _hold_here(self) -> None:
        self.hold.hold_at(self.plant.p_Q, self.plant.v_Q)

    def _throttle_out(self, throttle: float) -> float:
        """The attitude-target throttle after ArduPilot's angle boost (ATC_ANGLE_BOOST) with the
        measured tilt, saturated at full throttle (PX4: unchanged)."""
        if self.ap == "ardupilot" and int(self.fw_params["ATC_ANGLE_BOOST"]):
            throttle = ardupilot_throttle_boosted(throttle, body_z_of(self.attitude())[2])
        return min(throttle, 1.0)

    def _offboard_loss_fallback(self) -> tuple[str, int]:
        """PX4's mode after offboard loss and the failsafe action it reports."""
        p = self.fw_params
        mode, action = PX4_OBL_MODES.get(int(p["COM_OBL_RC_ACT"]), ("posctl", 2))
        if action in (2, 3, 4) and not self.sv.rc_connected:
            # A manual-control fallback without manual control: the RC-loss action instead.
            mode, action = PX4_RCL_MODES.get(int(p["NAV_RCL_ACT"]), ("rtl", 6))
        return mode, action

    def _floor(self) -> None:
        """Floor contact at z = 0 (the plant enforces it); report each body's touchdown."""
        z_Q, z_L = self.plant.floor_contact(0.0)
        self._contact("load", z_L)
        self._contact("vehicle", z_Q)

    def _contact(self, name: str, z: float) -> None:
        on = self._on_floor[name]
        if not on and z >= 0.0:
            self._on_floor[name] = True
            self.floor_events += 1
            self._event(f"floor: {name} reached the floor at t={self.t:.2f} s")
            body = struct.pack("<B", 0 if name == "vehicle" else 1)
            self._statustext(f"Floor contact: {name}", 2, "sim_floor_contact", body)
        elif on and z < -FLOOR_REARM_M:
            self._on_floor[name] = False
        if name == "vehicle":
            landed = self._on_floor["vehicle"]
            if landed != self._landed:
                self._landed = landed
                if landed and self.mode == "land" and self.armed:
                    self.armed = False
                    self._statustext("Landing detected, disarmed", 6, "sim_landed_disarmed")
                    self._state_changed()

    # -- modes -----------------------------------------------------------------------------------
    def _set_mode(self, name: str) -> None:
        name = modes.normalize_name(self.ap, name)
        if name == self.mode:
            return
        old = self.mode
        self.mode = name
        if not modes.is_companion_mode(self.ap, name):
            self._hold_here()
        if name == "rtl":
            # Return: back over the start point at the current altitude, and hold there.
            p0 = self.sv.start_position
            self.hold.hold_at((p0[0], p0[1], self.plant.p_Q[2]))
        self.guided_timed_out = False
        self._mode_t = self.t
        self._event(f"mode: {old} -> {name}")
        self._state_changed()

    def _offboard_ready(self, t: float) -> bool:
        return (
            self.sp_t is not None
            and self.sp_stream_start is not None
            and t - self.sp_t < PX4_STREAM_GAP_S
            and t - self.sp_stream_start > PX4_STREAM_MIN_S
        )

    def _state_changed(self) -> None:
        if self.endpoint.mav is not None:
            self._heartbeat()

    # -- MAVLink out -----------------------------------------------------------------------------
    def _event(self, text: str) -> None:
        self.events.append(text)
        if self._out is not None:
            self._out(f"[vehicle] {text}")

    def _statustext(
        self, text: str, severity: int = 6, event: str | None = None, args: bytes = b""
    ) -> None:
        """A status report: STATUSTEXT on ArduPilot, EVENT ``event`` (PX4's name, or the
        vehicle's own ``sim_...``) with ``args`` on PX4; ``severity`` is the MAV_SEVERITY /
        event log level (the same scale)."""
        if self.endpoint.mav is None:
            return
        if self.ap == "px4":
            self._event_seq = (self._event_seq + 1) & 0xFFFF
            ms = int(self.t * 1000.0)
            msg = encode_event(
                event or "sim_text", args, sequence=self._event_seq, time_boot_ms=ms,
                level=severity,
            )  # fmt: skip
            self.endpoint.send(msg)
        else:
            self.endpoint.send(self.endpoint.mav.statustext_encode(severity, text.encode()[:50]))

    def _heartbeat(self) -> None:
        base = modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= modes.MAV_MODE_FLAG_SAFETY_ARMED
        self.endpoint.send(
            self.endpoint.mav.heartbeat_encode(
                MAV_TYPE_QUADROTOR,
                modes.autopilot_id(self.ap),
                base,
                modes.encode_custom_mode(self.ap, self.mode),
                MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY,
            )
        )

    def _telemetry(self, t: float) -> None:
        mav = self.endpoint.mav
        send = self.endpoint.send
        ms = int(t * 1000.0) & 0xFFFFFFFF
        if t >= self._next_hb:
            self._next_hb = max(self._next_hb + 1.0, t)
            self._heartbeat()
        nxt = self._next_msg
        for name, rate in self.streams.items():
            if rate <= 0.0 or t < nxt[name]:
                continue
            nxt[name] = max(nxt[name] + 1.0 / rate, t)
            self._send_stream(name, t, ms)
        if t >= self._next_slow:
            self._next_slow = max(self._next_slow + 1.0, t)
            if self.ap == "px4":
                send(mav.timesync_encode(0, int(t * 1e9)))
            else:
                has_gps = int(self.fw_params.get("GPS1_TYPE", 0.0)) != 0
                fix = self.sv.gps_fix_type if has_gps else 0
                sats = 12 if fix >= 3 else 0
                send(mav.gps_raw_int_encode(int(t * 1e6), fix, 0, 0, 0, 65535, 65535, 0, 65535,
                                            sats))  # fmt: skip

    def _send_stream(self, name: str, t: float, ms: int) -> None:
        mav, send = self.endpoint.mav, self.endpoint.send
        if name in ("ATTITUDE_QUATERNION", "ATTITUDE"):
            q = self.telemetry_attitude()
            rates = (0.0, 0.0, 0.0)
            last = self._last_att.get(name)
            if self.airframe.rigid:
                rates = self.plant.rates  # type: ignore[attr-defined]
            elif last is not None and t > last[0]:
                # Body rates from consecutive attitudes: omega_b = 2 vec(q_prev^* q) / dt.
                dq = quat_mul(quat_conj(last[1]), q)
                s = 2.0 / (t - last[0]) * (1.0 if dq[0] >= 0.0 else -1.0)
                rates = (s * dq[1], s * dq[2], s * dq[3])
            self._last_att[name] = (t, q)
            if name == "ATTITUDE":
                send(mav.attitude_encode(ms, *euler_from_quat(q), *rates))
            else:
                send(mav.attitude_quaternion_encode(ms, q[0], q[1], q[2], q[3], *rates))
        elif name == "LOCAL_POSITION_NED":
            p, v = self.plant.p_Q, self.plant.v_Q
            send(mav.local_position_ned_encode(ms, p[0], p[1], p[2], v[0], v[1], v[2]))
        elif name == "EXTENDED_SYS_STATE":
            landed = MAV_LANDED_STATE_ON_GROUND if self._landed else MAV_LANDED_STATE_IN_AIR
            if self.mode == "land" and not self._landed:
                landed = MAV_LANDED_STATE_LANDING
            send(mav.extended_sys_state_encode(0, landed))
        elif name == "SYS_STATUS":
            send(mav.sys_status_encode(0, 0, 0, 100, 12600, -1, -1, 0, 0, 0, 0, 0, 0))

    def _default_streams(self) -> dict[str, float]:
        sv = self.sv
        if self.ap == "px4":
            return {
                "ATTITUDE_QUATERNION": sv.attitude_rate_hz,
                "LOCAL_POSITION_NED": sv.position_rate_hz,
                "EXTENDED_SYS_STATE": 1.0,
                "SYS_STATUS": 1.0,
            }
        return {
            "ATTITUDE": sv.attitude_rate_hz,
            "LOCAL_POSITION_NED": sv.position_rate_hz,
            "SYS_STATUS": 1.0,
        }

    def _set_message_interval(self, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on this link: the MAV_RESULT the firmware answers."""
        name = _STREAM_BY_ID.get(msg_id)
        if name is None:
            return MAV_RESULT_FAILED
        if interval_us < -0.5:
            rate = 0.0  # -1: stop
        elif interval_us < 0.5:
            # 0: the default rate (ArduPilot: FAILED for a message in none of its groups).
            rate = self._default_streams().get(name, 0.0)
            if rate == 0.0 and self.ap == "ardupilot":
                return MAV_RESULT_FAILED
        elif self.ap == "ardupilot":
            rate = 1000.0 / max(1, int(interval_us) // 1000)  # whole milliseconds
        else:
            rate = 1e6 / interval_us
        self.streams[name] = rate
        self._next_msg[name] = self.t
        self.stream_requests.append((name, interval_us))
        return MAV_RESULT_ACCEPTED

    # -- MAVLink in ------------------------------------------------------------------------------
    def _for_me(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.sysid) and target_component in (0, 1)

    def _on_message(self, m: Any, t_wall: float) -> None:
        mtype = m.get_type()
        if mtype == "SET_ATTITUDE_TARGET":
            if self.sp_delay > 0.0:
                self._sp_queue.append((self.t + self.sp_delay, m))
            else:
                self._on_attitude_target(m)
        elif mtype == "COMMAND_LONG":
            if self._for_me(m.target_system, m.target_component):
                self._on_command_long(m)
        elif mtype == "COMMAND_INT":
            if self._for_me(m.target_system, m.target_component):
                self._on_command_int(m)
        elif mtype == "SET_GPS_GLOBAL_ORIGIN":
            if m.target_system in (0, self.sysid) and self.ekf_origin is None:
                self.ekf_origin = (m.latitude, m.longitude, m.altitude)
                self.events.append("ekf origin set")
        elif mtype == "PARAM_REQUEST_READ":
            if self._for_me(m.target_system, m.target_component):
                self._on_param_request(m)
        elif mtype == "PARAM_SET":
            if self._for_me(m.target_system, m.target_component):
                self._on_param_set(m)
        elif mtype == "ODOMETRY":
            self.odometry_received += 1
        elif mtype == "VISION_POSITION_ESTIMATE":
            self.vision_received += 1
        elif mtype == "TIMESYNC":
            if m.tc1 != 0:
                self.timesync_replies += 1

    def _on_attitude_target(self, m: Any) -> None:
        self.setpoints_received += 1
        if not self._for_me(m.target_system, m.target_component):
            self.setpoints_rejected += 1
            return
        if m.type_mask & (MASK_IGNORE_ATTITUDE | MASK_IGNORE_THROTTLE):
            self.setpoints_rejected += 1
            return
        q = tuple(float(x) for x in m.q)
        n = math.sqrt(sum(x * x for x in q))
        thrust = float(m.thrust)
        if not (abs(n - 1.0) <= 1e-3) or not (0.0 <= thrust <= 1.0):
            self.setpoints_rejected += 1
            return
        t = self.t
        if self.ap == "ardupilot" and not self.in_companion_mode():
            # ArduPilot ignores attitude targets outside GUIDED.
            self.setpoints_rejected += 1
            return
        # PX4: any accepted set point is offboard "proof of life", in any mode.
        if self.sp_t is None or t - self.sp_t > PX4_STREAM_GAP_S:
            self.sp_stream_start = t
        self.sp_t = t
        self.sp_q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        self.sp_thrust = thrust
        rates = (float(m.body_roll_rate), float(m.body_pitch_rate), float(m.body_yaw_rate))
        self.sp_rates = (
            rates
            if not (m.type_mask & MASK_IGNORE_RATES) and all(map(math.isfinite, rates))
            else None
        )
        if self.in_companion_mode():
            self.setpoints_applied += 1
            self.yaw = euler_from_quat(self.sp_q)[2]

    def _ack(self, m: Any, command: int, result: int) -> None:
        self.endpoint.send(
            self.endpoint.mav.command_ack_encode(
                command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        )

    def _on_command_int(self, m: Any) -> None:
        if m.command == MAV_CMD_DO_SET_HOME and self.ap == "ardupilot":
            if self.ekf_origin is None or m.param1 >= 0.5 or m.frame != MAV_FRAME_GLOBAL:
                self._ack(m, m.command, MAV_RESULT_FAILED)
                return
            self.home = (m.x, m.y, m.z)
            self._ack(m, m.command, MAV_RESULT_ACCEPTED)
            return
        self._ack(m, m.command, MAV_RESULT_UNSUPPORTED)

    def _on_command_long(self, m: Any) -> None:
        cmd = m.command
        self.commands[cmd] = self.commands.get(cmd, 0) + 1
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            on = m.param1 >= 0.5
            self._ack(m, cmd, MAV_RESULT_ACCEPTED)
            if on != self.armed:
                self.armed = on
                if on:
                    self._hold_here()
                self._event("armed" if on else "disarmed")
                self._state_changed()
        elif cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(m, cmd, self._set_message_interval(int(m.param1 + 0.5), m.param2))
        elif cmd == MAV_CMD_DO_SET_MODE:
            if self.ap == "px4":
                # mavlink_receiver's own ACK, before Commander's answer (PX4 PR 27343).
                self._ack(m, cmd, MAV_RESULT_ACCEPTED)
            name = modes.mode_from_set_mode_params(self.ap, m.param1, m.param2, m.param3)
            if name is None:
                self._ack(m, cmd, MAV_RESULT_DENIED)
                return
            if self.ap == "px4" and name == "offboard" and self.mode != "offboard":
                if not self._offboard_ready(self.t):
                    self.offboard_refusals += 1
                    self._ack(m, cmd, MAV_RESULT_TEMPORARILY_REJECTED)
                    self._statustext(
                        "Offboard: no set point stream, switch refused", 4, "sim_offboard_refused"
                    )
                    return
            if self.ap == "ardupilot" and modes.is_companion_mode(self.ap, name):
                # A fresh GUIDED starts without targets: it holds until the first one arrives.
                self.sp_t = None
            self._ack(m, cmd, MAV_RESULT_ACCEPTED)
            self._set_mode(name)
        else:
            self._ack(m, cmd, MAV_RESULT_UNSUPPORTED)

    def _default_params(self) -> dict[str, float]:
        params = self._firmware_params()
        for name, value in self.sv.params.items():
            if name not in params:
                raise ValueError(f"sim_vehicle.params: {name} is not a parameter of {self.ap}")
            params[name] = float(value)
        return params

    def _firmware_params(self) -> dict[str, float]:
        sv, pc = self.sv, self.cfg.plant
        if self.ap == "px4":
            return {
                "COM_OF_LOSS_T": sv.com_of_loss_t,
                "MPC_THR_HOVER": sv.hover_throttle,
                "THR_MDL_FAC": pc.px4.THR_MDL_FAC,
                "COM_OBL_RC_ACT": float(sv.com_obl_rc_act),
                "NAV_RCL_ACT": float(sv.nav_rcl_act),
                "COM_RCL_EXCEPT": 0.0,
                "EKF2_EV_CTRL": 0.0,
                "EKF2_HGT_REF": 1.0,
            }
        return {
            "GUID_OPTIONS": float(sv.guid_options),
            "GUID_TIMEOUT": sv.guid_timeout,
            "MOT_THST_HOVER": sv.hover_throttle,
            "ATC_ANGLE_BOOST": float(pc.ardupilot.ATC_ANGLE_BOOST),
            "MOT_THST_EXPO": pc.ardupilot.MOT_THST_EXPO,
            "MOT_SPIN_MIN": 0.15,
            "MOT_SPIN_MAX": 0.95,
            "MOT_HOVER_LEARN": 2.0,
            "GPS1_TYPE": 1.0,
            "EK3_SRC1_POSXY": 3.0,
            "EK3_SRC1_VELXY": 3.0,
            "EK3_SRC1_POSZ": 1.0,
            "EK3_SRC1_YAW": 1.0,
            "VISO_TYPE": 0.0,
        }

    _PARAM_TYPES = {
        "COM_OBL_RC_ACT": MAV_PARAM_TYPE_INT32,
        "NAV_RCL_ACT": MAV_PARAM_TYPE_INT32,
        "COM_RCL_EXCEPT": MAV_PARAM_TYPE_INT32,
        "GUID_OPTIONS": MAV_PARAM_TYPE_INT32,
        "ATC_ANGLE_BOOST": MAV_PARAM_TYPE_INT8,
        "MOT_HOVER_LEARN": MAV_PARAM_TYPE_INT8,
        "GPS1_TYPE": MAV_PARAM_TYPE_INT8,
        "EK3_SRC1_POSXY": MAV_PARAM_TYPE_INT8,
        "EK3_SRC1_VELXY": MAV_PARAM_TYPE_INT8,
        "EK3_SRC1_POSZ": MAV_PARAM_TYPE_INT8,
        "EK3_SRC1_YAW": MAV_PARAM_TYPE_INT8,
        "VISO_TYPE": MAV_PARAM_TYPE_INT8,
        "EKF2_EV_CTRL": MAV_PARAM_TYPE_INT32,
        "EKF2_HGT_REF": MAV_PARAM_TYPE_INT32,
    }

    def _send_param(self, name: str) -> bool:
        params = self.fw_params
        if name not in params:
            return False
        value = params[name]
        ptype = self._PARAM_TYPES.get(name, MAV_PARAM_TYPE_REAL32)
        idx = list(params).index(name)
        fmt = _INT_FORMATS.get(ptype)
        if fmt is not None and self.ap == "px4":
            # PX4 puts the integer's bytes into the float field; ArduPilot casts it.
            raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
            value = struct.unpack("<f", raw)[0]
        self.endpoint.send(
            self.endpoint.mav.param_value_encode(name.encode(), value, ptype, len(params), idx)
        )
        return True

    def _on_param_request(self, m: Any) -> None:
        pid = m.param_id
        name = (pid.decode("ascii", "replace") if isinstance(pid, bytes) else pid).rstrip("\x00")
        if m.param_index >= 0:
            names = list(self.fw_params)
            if m.param_index < len(names):
                name = names[m.param_index]
        self._send_param(name)

    def _on_param_set(self, m: Any) -> None:
        pid = m.param_id
        name = (pid.decode("ascii", "replace") if isinstance(pid, bytes) else pid).rstrip("\x00")
        if name in self.fw_params:
            value = float(m.param_value)
            fmt = _INT_FORMATS.get(self._PARAM_TYPES.get(name, MAV_PARAM_TYPE_REAL32))
            if fmt is not None and self.ap == "px4":
                value = float(
                    struct.unpack(fmt, struct.pack("<f", m.param_value)[: 1 if fmt == "<b" else 4])[
                        0
                    ]
                )
            self.fw_params[name] = value
            if name == "GUID_OPTIONS":
                self.guid_options = int(value)
            inner_p = getattr(self.airframe.inner, "p", None)
            if name == "ATC_ANGLE_BOOST" and hasattr(inner_p, name):
                setattr(inner_p, name, int(value))  # the rigid-body inner loop's own boost
        self._send_param(name)
