"""``companion vehicle --firmware px4-sim``: the simulator end of PX4's ``simulator_mavlink``
(``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp``): a TCP server on
``host:port+instance`` that PX4 connects to, serving HIL sensors from the rigid-body plant.

Lock-step (PX4's clock only moves with ``HIL_SENSOR``): step the physics 1/sensor_rate with the
last motor outputs, send ``HIL_SENSOR`` (IMU every step, mag / baro at their rates), ``HIL_GPS`` at
its rate, ``HIL_STATE_QUATERNION`` at the interval PX4 asked for, then wait for the
``HIL_ACTUATOR_CONTROLS`` that step produced before the next one (:class:`.sitl_hil.HilLockstep`).
Until PX4 sends its first actuator message (boot) the physics free-runs with motors off at
``sim_vehicle.speed`` x real time; afterwards it runs as fast as PX4 answers, but never faster than
``speed`` x real time. PX4 disconnecting (it exited) resets the physics for the next connection.
A HEARTBEAT goes out at 1 Hz (PX4 ignores it; a MAVLink peer that waits for one gets it).
"""

from __future__ import annotations

import random
import select
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from companion.config import Config

from .firmware_common import imu_noise, mocap_publisher
from .firmware_plant import FirmwarePlant, PlantFactory
from .sitl_hil import (
    HilLockstep,
    Schedule,
    SensorModel,
    Truth,
    hil_gps_fields,
    hil_sensor_fields,
    hil_state_quaternion_fields,
    motors_from_controls,
)

POLL_S = 0.1
MSG_ID_HIL_STATE_QUATERNION = 115
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_UNSUPPORTED = 3
DEFAULT_STATE_RATE_HZ = 50.0  # SET_MESSAGE_INTERVAL with interval 0 = "default rate"
SIM_SYSTEM_ID = 1
SIM_COMPONENT_ID = 51  # MAV_COMP_ID_USER27: an arbitrary id of this private link


class _Disconnected(Exception):
    pass


class PX4SimServer:
    """``serve()`` until :meth:`stop`: accepts PX4, runs one lock-stepped session per connection."""

    def __init__(
        self,
        cfg: Config,
        plant_factory: PlantFactory | None = None,
        out: Callable[[str], None] | None = print,
        clock: Callable[[], float] = time.monotonic,
        port: int | None = None,
    ) -> None:
        self.cfg = cfg
        sv = cfg.sim_vehicle
        fc = sv.firmware
        self.pc = fc.px4
        self.speed = sv.speed
        self.addr = (self.pc.host, port if port is not None else self.pc.port + self.pc.instance)
        self.fp = FirmwarePlant(cfg, plant_factory, fc.stand_release)
        self.mocap = mocap_publisher(cfg, out)
        pc = self.pc
        # plant.delays' IMU noise when set (e.g. the px4-sih preset: SIH's own levels), else
        # this server's defaults.
        noise = imu_noise(cfg)
        self.model = SensorModel(
            accel_noise=pc.accel_noise if noise is None else noise[1],
            gyro_noise=pc.gyro_noise if noise is None else noise[0],
            mag_noise=pc.mag_noise,
            baro_noise=pc.baro_noise,
            mag_field_ned=pc.mag_field_ned,
            home=(pc.home_lat, pc.home_lon, pc.home_alt),
        )
        self.dt = 1.0 / pc.sensor_rate_hz
        self.seed = sv.seed
        self._clock = clock
        self._out = out
        self._listen: socket.socket | None = None
        self._stop = threading.Event()
        self.sessions = 0
        self.sensor_msgs = 0
        self.gps_msgs = 0
        self.state_msgs = 0
        self.commands: dict[int, int] = {}
        self.heartbeats_in = 0
        self.bad_packets = 0
        self.last_lockstep_flag: bool | None = None
        self.armed = False
        self._new_session()

    # -- session state -----------------------------------------------------------------------------
    def _new_session(self) -> None:
        self.lock = HilLockstep()
        self.rng = random.Random(self.seed)
        self.motors = (0.0, 0.0, 0.0, 0.0)
        self.mag_sched = Schedule(self.pc.mag_rate_hz)
        self.baro_sched = Schedule(self.pc.baro_rate_hz)
        self.gps_sched = Schedule(self.pc.gps_rate_hz if self.pc.gps else 0.0)
        self.state_sched = Schedule(0.0)  # off until PX4 asks for it
        self.hb_sched = Schedule(1.0)
        self.mav = mavlink2.MAVLink(None, srcSystem=SIM_SYSTEM_ID, srcComponent=SIM_COMPONENT_ID)

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(self.addr)
            s.listen(1)
        except OSError:
            s.close()
            raise
        self._listen = s
        self.addr = s.getsockname()[:2]
        self.mocap.open()

    def close(self) -> None:
        if self._listen is not None:
            self._listen.close()
            self._listen = None
        self.mocap.close()

    def stop(self) -> None:
        self._stop.set()

    def serve(self) -> None:
        if self._listen is None:
            self.open()
        lsock = self._listen
        assert lsock is not None
        try:
            while not self._stop.is_set():
                r, _, _ = select.select([lsock], [], [], POLL_S)
                if not r:
                    continue
                conn, peer = lsock.accept()
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.sessions += 1
                self._event(f"PX4 connected from {peer[0]}:{peer[1]}")
                try:
                    self._session(conn)
                except _Disconnected:
                    self._event(f"PX4 disconnected at t={self.fp.t:.2f} s: physics reset")
                finally:
                    conn.close()
                self.fp.reset()
                self.mocap.restart()
                self._new_session()
        finally:
            self.close()

    # -- one connection --------------------------------------------------------------------------
    def _session(self, conn: socket.socket) -> None:
        lock = self.lock
        w0, t0 = self._clock(), self.fp.t
        self._sensor_step(conn)
        wait_deadline = self._clock() + self.pc.lockstep_timeout_s
        while not self._stop.is_set():
            now = self._clock()
            pace_at = w0 + (self.fp.t - t0) / self.speed
            if lock.engaged and lock.awaiting:
                timeout = wait_deadline - now
            else:
                timeout = pace_at - now
            r, _, _ = select.select([conn], [], [], min(max(0.0, timeout), POLL_S))
            if r:
                try:
                    data = conn.recv(65536)
                except ConnectionError as exc:
                    raise _Disconnected() from exc
                if not data:
                    raise _Disconnected()
                self._receive(conn, data)
            now = self._clock()
            if lock.engaged and lock.awaiting:
                if now < wait_deadline:
                    continue
                lock.on_timeout()
                self._event(f"no HIL_ACTUATOR_CONTROLS for {self.pc.lockstep_timeout_s:g} s")
            if now < w0 + (self.fp.t - t0) / self.speed:
                continue
            self._sensor_step(conn)
            wait_deadline = self._clock() + self.pc.lockstep_timeout_s

    def _receive(self, conn: socket.socket, data: bytes) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink2.MAVError:
            self.bad_packets += 1
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "HIL_ACTUATOR_CONTROLS":
                self.motors = motors_from_controls(m.controls, m.mode)
                self.armed = bool(m.mode & 128)
                self.last_lockstep_flag = bool(m.flags & 1)
                self.lock.on_actuator()
            elif mtype == "COMMAND_LONG":
                self._on_command(conn, m)
            elif mtype == "HEARTBEAT":
                self.heartbeats_in += 1
            elif mtype == "BAD_DATA":
                self.bad_packets += 1

    def _on_command(self, conn: socket.socket, m: Any) -> None:
        self.commands[m.command] = self.commands.get(m.command, 0) + 1
        result = MAV_RESULT_UNSUPPORTED
        if (
            m.command == MAV_CMD_SET_MESSAGE_INTERVAL
            and int(m.param1) == MSG_ID_HIL_STATE_QUATERNION
        ):
            interval_us = m.param2
            if interval_us < 0:
                self.state_sched = Schedule(0.0)
            elif interval_us == 0:
                self.state_sched = Schedule(DEFAULT_STATE_RATE_HZ)
            else:
                self.state_sched = Schedule(1e6 / interval_us)
            result = MAV_RESULT_ACCEPTED
        msg = self.mav.command_ack_encode(m.command, result)
        self._send(conn, msg)

    def _send(self, conn: socket.socket, msg: Any) -> None:
        try:
            conn.sendall(msg.pack(self.mav))
        except OSError as exc:
            raise _Disconnected() from exc

    def _sensor_step(self, conn: socket.socket) -> None:
        """Physics step with the last motors, mocap, then the sensors of the new instant."""
        fp = self.fp
        held = fp.held
        fp.step(self.motors, self.dt)
        if held and not fp.held:
            self._event(f"lifted off the stand at t={fp.t:.2f} s")
        self.mocap.publish(fp)
        truth = Truth(fp.t, fp.p_Q, fp.v_Q, fp.att, fp.rates, fp.accel_body)
        t = fp.t
        mav = self.mav
        if self.hb_sched.due(t):
            # MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID: a simulator, not an autopilot.
            self._send(conn, mav.heartbeat_encode(0, 8, 0, 0, 0))
        fields = hil_sensor_fields(
            truth, self.model, self.rng, self.mag_sched.due(t), self.baro_sched.due(t)
        )
        self._send(conn, mav.hil_sensor_encode(**fields, id=0))
        self.sensor_msgs += 1
        if self.gps_sched.due(t):
            self._send(conn, mav.hil_gps_encode(**hil_gps_fields(truth, self.model)))
            self.gps_msgs += 1
        if self.state_sched.due(t):
            self._send(
                conn,
                mav.hil_state_quaternion_encode(**hil_state_quaternion_fields(truth, self.model)),
            )
            self.state_msgs += 1
        self.lock.sensor_sent()

    # -- reporting -------------------------------------------------------------------------------
    def _event(self, text: str) -> None:
        if self._out is not None:
            self._out(f"[physics] {text}")

    def stats(self) -> dict[str, Any]:
        return {
            "t": self.fp.t,
            "sessions": self.sessions,
            "hil_sensor": self.sensor_msgs,
            "hil_gps": self.gps_msgs,
            "hil_state_quaternion": self.state_msgs,
            "actuator_msgs": self.lock.actuator_msgs,
            "lockstep_timeouts": self.lock.timeouts,
            "armed": self.armed,
            "on_stand": self.fp.held,
            "floor_events": self.fp.floor_events,
            "mocap": self.mocap.emitter.stats(),
            "companion_acks": self.mocap.sync.acks,
            "companion_timeouts": self.mocap.sync.timeouts,
        }

    def summary(self) -> str:
        s = self.stats()
        return (
            f"physics: t={s['t']:.1f} s sessions={s['sessions']} hil_sensor={s['hil_sensor']} "
            f"actuator={s['actuator_msgs']} lockstep_timeouts={s['lockstep_timeouts']} "
            f"floor_events={s['floor_events']} mocap frames={s['mocap']['frames_sent']}"
        )
