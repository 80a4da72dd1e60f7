"""``companion vehicle --firmware ardupilot-json``: the physics of an ArduPilot SITL started with
``--model JSON`` (``libraries/SITL/SIM_JSON.cpp``): a UDP server that answers every servo packet
with one state line, lock-stepped on the packet's frame count.

Per datagram (protocol in :mod:`.sitl_json`): decode the servo packet, map the motor channels'
PWM to actuator outputs through MOT_PWM_MIN/MAX, classify the frame count (new: one physics step of
1/frame_rate; repeated: no step; gone back: SITL restarted, physics reset first), publish mocap
when due, and reply with the state to the sender's address. Simulation time is the physics time:
SITL's ``--speedup`` sets how fast it runs. Blocking sockets with short timeouts (no asyncio): the
firmware is the clock.
"""

from __future__ import annotations

import math
import select
import socket
import threading
from collections.abc import Callable
from typing import Any

from companion.config import Config
from companion.mocap.receiver import parse_hostport
from companion.model.sensing import Normals, sub_seed

from .firmware_common import imu_noise, mocap_publisher
from .firmware_plant import FirmwarePlant, PlantFactory
from .sitl_json import (
    FrameLockstep,
    ServoPacketError,
    encode_state,
    motors_from_pwm,
    parse_servo_packet,
    step_dt,
)

POLL_S = 0.1


class ArduPilotJsonServer:
    """``serve()`` until :meth:`stop`; :meth:`handle` is one datagram in, the reply out."""

    def __init__(
        self,
        cfg: Config,
        plant_factory: PlantFactory | None = None,
        out: Callable[[str], None] | None = print,
        listen: str | None = None,
    ) -> None:
        self.cfg = cfg
        sv = cfg.sim_vehicle
        fc = sv.firmware
        self.ac = fc.ardupilot
        self.addr = parse_hostport(listen or self.ac.listen)
        self.fp = FirmwarePlant(cfg, plant_factory, fc.stand_release)
        self.lock = FrameLockstep()
        self.mocap = mocap_publisher(cfg, out)
        # plant.delays' IMU noise on the JSON imu (SITL adds its own SIM_GYR*_RND on top).
        self.noise = imu_noise(cfg)
        self._normals = Normals(sub_seed(sv.seed, "json-imu"))
        self._out = out
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self.peer: tuple[str, int] | None = None
        self.packets = 0
        self.replies = 0
        self.bad_packets: dict[str, int] = {}
        self.bad_state = 0
        self.send_errors = 0
        self.channels = 0
        self._released_reported = False
        self._floor_reported = 0

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(self.addr)
        except OSError:
            s.close()
            raise
        s.setblocking(False)
        self._sock = s
        self.addr = s.getsockname()[:2]
        self.mocap.open()

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self.mocap.close()

    def stop(self) -> None:
        self._stop.set()

    def serve(self) -> None:
        """Answer servo packets until :meth:`stop` (opens and closes the sockets)."""
        if self._sock is None:
            self.open()
        sock = self._sock
        assert sock is not None
        try:
            while not self._stop.is_set():
                r, _, _ = select.select([sock], [], [], POLL_S)
                if not r:
                    continue
                try:
                    data, addr = sock.recvfrom(2048)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:  # ICMP refused from a reply to a SITL that has gone
                    continue
                reply = self.handle(data, addr)
                if reply is not None:
                    self.replies += 1
                    try:
                        sock.sendto(reply, addr)
                    except OSError:
                        self.send_errors += 1
        finally:
            self.close()

    # -- one datagram ----------------------------------------------------------------------------
    def handle(self, data: bytes, addr: tuple[str, int]) -> bytes | None:
        """The reply to one datagram (None: not a servo packet, nothing is sent)."""
        try:
            pkt = parse_servo_packet(data)
        except ServoPacketError as exc:
            self.bad_packets[exc.reason] = self.bad_packets.get(exc.reason, 0) + 1
            return None
        self.packets += 1
        if self.peer != addr:
            self._event(f"SITL at {addr[0]}:{addr[1]} ({len(pkt.pwm)} channels)")
            self.peer = addr
        self.channels = len(pkt.pwm)
        ac = self.ac
        action = self.lock.classify(pkt.frame_count)
        if action == "reset":
            self._event(
                f"frame count went back to {pkt.frame_count}: SITL restarted, physics reset"
            )
            self.fp.reset()
            self.mocap.restart()
            self._released_reported = False
            action = "step"
        if action == "step":
            motors = motors_from_pwm(pkt.pwm, ac.motor_channels, ac.MOT_PWM_MIN, ac.MOT_PWM_MAX)
            self.fp.step(motors, step_dt(pkt.frame_rate, ac.default_rate_hz, ac.max_step_s))
            self._report_plant()
            self.mocap.publish(self.fp)
        fp = self.fp
        gyro, acc = fp.rates, fp.accel_body
        if self.noise is not None:
            (sg, sa), n = self.noise, self._normals
            zg, za = n.three(), n.three()
            gyro = (gyro[0] + sg[0] * zg[0], gyro[1] + sg[1] * zg[1], gyro[2] + sg[2] * zg[2])
            acc = (acc[0] + sa[0] * za[0], acc[1] + sa[1] * za[1], acc[2] + sa[2] * za[2])
        try:
            return encode_state(fp.t, gyro, acc, fp.p_Q, fp.v_Q, fp.att)
        except ValueError as exc:
            self.bad_state += 1
            self._event(f"state not sent: {exc}")
            return None

    def _report_plant(self) -> None:
        fp = self.fp
        if not fp.held and not self._released_reported:
            self._released_reported = True
            self._event(f"lifted off the stand at t={fp.t:.2f} s")
        if fp.floor_events > self._floor_reported:
            self._floor_reported = fp.floor_events
            self._event(f"floor contact at t={fp.t:.2f} s")

    # -- reporting -------------------------------------------------------------------------------
    def _event(self, text: str) -> None:
        if self._out is not None:
            self._out(f"[physics] {text}")

    def stats(self) -> dict[str, Any]:
        fp = self.fp
        return {
            "t": fp.t,
            "packets": self.packets,
            "replies": self.replies,
            "steps": self.lock.steps,
            "repeats": self.lock.repeats,
            "resets": self.lock.resets,
            "skipped_frames": self.lock.skipped,
            "bad_packets": dict(self.bad_packets),
            "on_stand": fp.held,
            "floor_events": fp.floor_events,
            "mocap": self.mocap.emitter.stats(),
            "companion_acks": self.mocap.sync.acks,
            "companion_timeouts": self.mocap.sync.timeouts,
        }

    def summary(self) -> str:
        s = self.stats()
        t = s["t"]
        return (
            f"physics: t={t:.1f} s packets={s['packets']} steps={s['steps']} "
            f"repeats={s['repeats']} resets={s['resets']} "
            f"bad={sum(s['bad_packets'].values())} floor_events={s['floor_events']} "
            f"mocap frames={s['mocap']['frames_sent']}"
            + ("" if math.isfinite(t) else " (non-finite state)")
        )
