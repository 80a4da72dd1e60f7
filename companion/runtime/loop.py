"""The flight runtime: one asyncio :class:`Runtime` that wires mocap, estimator, controller, set-point
converter, supervisor, state machine, MAVLink link and flight log together.

Each control cycle (clock tick at ``runtime.rate_hz`` with absolute deadlines, or one per mocap
frame when ``runtime.trigger == "mocap"``, or with ``runtime.lockstep`` one per control period of
the simulation time carried by the mocap frames, each frame acknowledged to its sender):

    estimate -> supervisor.assess -> state machine -> reference -> controller -> set point
    -> supervisor.gate -> send -> flight-log row -> on_cycle hooks

The control math lives in the pure modules; this module only moves data and keeps time.

Before anything is streamed, :meth:`Runtime._preflight` checks the autopilot's set-up: it requests
``mavlink.message_rates`` on the link (MAV_CMD_SET_MESSAGE_INTERVAL), reads the parameters the
thrust model and the hand-over depend on (:data:`~companion.runtime.preflight.PREFLIGHT_PARAMS`,
and :data:`~companion.runtime.preflight.FORWARD_PARAMS` with mocap forwarding on), and applies the
rules of companion.runtime.preflight to them (one ``error:`` line naming the parameter and the
value to set, exit 2, on a refusal); it refuses as well when ATTITUDE_QUATERNION does not arrive at
``mavlink.attitude_min_rate_hz``. With forwarding on, an ArduPilot without GPS gets its EKF
origin and home from companion.runtime.forwarding.set_origin, and each new mocap frame goes to
the estimator through its Forwarder.
Afterwards a missing or stale measured attitude keeps the flight from engaging (state machine
health "wait" with the reason).
Extension points (watchdog pings, gain reload, telemetry): ``on_cycle`` / ``on_transition`` hook
lists, and every component is an attribute built by a ``_make_*`` method, so a later feature can
rebuild one without touching the loop.
"""

from __future__ import annotations

import asyncio
import logging
import math
import signal
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.config import Config
from companion.control.base import Controller
from companion.control.excitation import make_doublets
from companion.control.factory import make_controller
from companion.control.setpoint import SetpointConverter
from companion.mocap.lockstep import SimClock, encode_ack
from companion.reference import (
    Blended,
    Offset,
    Reference,
    engage_start,
    make_reference,
    previewed,
)
from companion.types import ControlCommand, Quat, RefPoint, SlungState, Vec3

from .estimation import Estimate, Estimator, cable_tension, thrust_dir_of
from .flightlog import CycleRecord, FlightLog, summary_line
from .forwarding import Forwarder, set_origin
from .preflight import FORWARD_PARAMS, PREFLIGHT_PARAMS, attitude_hint, check_setup
from .statemachine import (
    CONTROL,
    HOLD,
    HOVER,
    NONE,
    FlightStateMachine,
    Inputs,
    Phase,
    Transition,
)
from .supervisor import SafeSetpoint, Supervisor
from .telemetry import LiveView, make_liveview

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_CONFIG = 2  # bad config / environment / autopilot set-up: nothing was flown
EXIT_ABORT = 3  # the flight ended in an abort (handed back)

# An over-long gap between control steps (e.g. after a stall) is not integrated as one step.
MAX_DT_PERIODS = 3.0
# The clock loop's final stretch before a deadline is slept without the event loop (see below).
SPIN_S = 0.0011
DRY_RUN_HOVER_THROTTLE = 0.5  # a dry run without thrust_model.hover_throttle logs against it


class StartupError(Exception):
    """A problem found before anything was sent; ``str()`` is one line naming it."""


class PreflightRefusal(Exception):
    """The autopilot is not set up for the companion (e.g. ArduPilot GUID_OPTIONS)."""


@dataclass
class RunResult:
    exit_code: int
    summary: dict[str, Any]
    transitions: list[Transition] = field(default_factory=list)


def _udpin_address(url: str) -> tuple[str, int] | None:
    for prefix in ("udpin:", "udp:"):
        if url.startswith(prefix):
            host, _, port = url[len(prefix) :].rpartition(":")
            try:
                return host or "0.0.0.0", int(port)
            except ValueError:
                return None
    return None


def _check_udp_free(addr: tuple[str, int], what: str) -> None:
    """pymavlink binds udpin with SO_REUSEADDR, which silently shares a busy port: check first."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(addr)
    except OSError as exc:
        raise StartupError(
            f"{what} {addr[0]}:{addr[1]}: cannot bind: {exc.strerror or exc}"
        ) from exc
    finally:
        s.close()


class Runtime:
    """``await Runtime(cfg).run()`` flies one flight and returns a :class:`RunResult`."""

    def __init__(
        self,
        cfg: Config,
        *,
        log_path: str | Path | None = None,
        duration: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        report: Callable[[str], None] = print,
    ) -> None:
        self.cfg = cfg
        self.dry_run = cfg.runtime.dry_run
        self.duration = duration
        # Lock-step: every timer of the runtime, the link and the receiver runs on simulation time.
        self.simclock: SimClock | None = SimClock() if cfg.runtime.lockstep else None
        self.clock = self.simclock if self.simclock is not None else clock
        self.report = report
        self.log_path = Path(log_path) if log_path is not None else self._default_log_path()
        self.on_cycle: list[Callable[[CycleRecord], None]] = []
        self.on_transition: list[Callable[[Transition], None]] = []
        # Called once the loop is about to run (after open() and the start-up report) and once it
        # has ended: service integration (sd_notify, SIGHUP reload, mocap forwarding) attaches here.
        self.on_start: list[Callable[[Runtime], None]] = []
        self.on_stop: list[Callable[[Runtime], None]] = []
        self.liveview: LiveView | None = None  # telemetry: an on_cycle hook, after the send
        # Short codes added to the next flight-log row's flags (e.g. "reload"), then cleared.
        self.pending_flags: list[str] = []
        self.period = 1.0 / cfg.runtime.rate_hz
        self.estimator = Estimator(cfg)
        self.supervisor = Supervisor(cfg)
        self.sm = FlightStateMachine(cfg, dry_run=self.dry_run)
        self.controller: Controller = make_controller(cfg)
        # Identification doublets (mission.identify), added after the controller, before the gate.
        self.doublets = make_doublets(cfg.mission.identify)
        # What the autopilot says (filled by the preflight): hover throttle, angle boost.
        self.autopilot_params: dict[str, float | None] = {}
        self.ap_hover_throttle: float | None = None
        # The autopilot's own hover parameter as read, override or not (thrust_gain observer:
        # b_hat starts at thrust model's hover throttle / this one at engagement).
        self.ap_hover_param: float | None = None
        self.angle_boost_active = False
        self.autopilot_fallback: str | None = None
        self.handback_fallback_used: str | None = None
        self.ekf_origin: dict[str, Any] | None = None  # what the preflight did about the origin
        # None until a hover throttle is known (config or autopilot): nothing can be streamed.
        self.converter: SetpointConverter | None = None
        if cfg.thrust_model.hover_throttle is not None or cfg.thrust_model.kind != "linear":
            self.converter = self.make_converter(cfg)
        self.attitude_stale_cycles = 0
        self.mission: Reference | None = None
        self.mocap: Any = None
        self.link: Any = None
        self.flightlog: FlightLog | None = None
        self._t_exposure: float | None = None  # exposure time of the frame the estimate uses
        self.preflight_ok = self.dry_run
        self.refusal: str | None = None
        self.late_cycles = 0
        self.skipped_ticks = 0
        self.cycles = 0
        self._t_start = 0.0
        self._t_last_step: float | None = None
        self._last_frame: Any = None
        self._F_applied: Vec3 | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._frame_event: asyncio.Event | None = None
        self._stop_hard = False
        self._n_transitions = 0
        self._preflight_started = False
        fwd = cfg.forward
        self._forward_period = 1.0 / fwd.rate_hz if fwd.enabled and not self.dry_run else None
        self.forwarder = Forwarder(cfg) if self._forward_period is not None else None

    # -- construction ----------------------------------------------------------------------------
    def _default_log_path(self) -> Path:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        return Path(self.cfg.runtime.log_dir) / f"flight-{stamp}.csv"

    def _make_mocap(self) -> Any:
        from companion.mocap import MocapReceiver

        advance = self.simclock.advance if self.simclock is not None else None
        return MocapReceiver(
            self.cfg.mocap, self.clock, on_frame=self._on_frame, sender_clock=advance
        )

    def _make_link(self) -> Any:
        from companion.mavlink import MavLink, SigningKeyError

        try:
            return MavLink(self.cfg.mavlink, self.clock)
        except SigningKeyError as exc:
            raise StartupError(f"mavlink.signing_key_file: {exc}") from exc

    def make_converter(self, cfg: Config) -> SetpointConverter:
        """The set-point converter of ``cfg`` with what the autopilot reported (hover throttle
        when the config has none, angle-boost compensation); also used by a SIGHUP reload."""
        return SetpointConverter(
            cfg, hover_throttle=self.ap_hover_throttle, angle_boost=self.angle_boost_active
        )

    def _make_mission(self, st: SlungState) -> Reference:
        """Blend from the engage point (``mission.engage_from``: the load, or its hanging point
        below the vehicle moving with it) into the configured trajectory (offset to start there
        when ``mission.relative``), so engaging never steps the reference."""
        m = self.cfg.mission
        start, v0 = engage_start(m.engage_from, st.p_L, st.p_Q, st.v_Q)
        target: Reference = make_reference(m.reference)
        if m.relative:
            p0 = target.sample(0.0).p
            target = Offset(target, (start[0] - p0[0], start[1] - p0[1], start[2] - p0[2]))
        return Blended(start, target, m.blend_s, v0, m.engage_coast_s)

    def reference_at(self, t: float) -> RefPoint:
        """The mission's reference at mission time ``t`` for the controller: its feed-forward
        parts ``controller.reference_preview_s`` ahead (the engage blend sampled ahead too, so it
        stays bounded); with 0 the sample at ``t`` itself."""
        assert self.mission is not None
        return previewed(self.mission, t, self.cfg.controller.reference_preview_s)

    async def open(self) -> None:
        """Bind the sockets and open the link; :class:`StartupError` (nothing sent) on failure."""
        cfg = self.cfg
        if self.dry_run and self.converter is None:
            # Nothing is sent and no autopilot is asked: log throttles against a placeholder.
            log.warning(
                "dry run: thrust_model.hover_throttle not set (a flight reads it from the "
                "autopilot); the logged throttle assumes %g",
                DRY_RUN_HOVER_THROTTLE,
            )
            self.ap_hover_throttle = DRY_RUN_HOVER_THROTTLE
            self.converter = self.make_converter(cfg)
        if self.simclock is not None and cfg.mocap.format != "qslm":
            raise StartupError(
                f"runtime.lockstep: needs mocap.format qslm (the simulator's), not {cfg.mocap.format}"
            )
        if not self.dry_run:
            link = self._make_link()  # reads the signing key: fails before any socket exists
            addr = _udpin_address(cfg.mavlink.url)
            if addr is not None:
                _check_udp_free(addr, "mavlink.url")
        self.mocap = self._make_mocap()
        try:
            await self.mocap.start()
        except (OSError, ValueError) as exc:
            self.mocap.close()
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise StartupError(f"mocap.listen {cfg.mocap.listen}: cannot bind: {why}") from exc
        if not self.dry_run:
            try:
                await link.start()
            except (OSError, ValueError) as exc:
                self.mocap.close()
                link.close()
                raise StartupError(f"mavlink.url {cfg.mavlink.url}: cannot open: {exc}") from exc
            self.link = link
            self.link.add_mode_listener(self._on_mode_change)
        try:
            self.flightlog = FlightLog(self.log_path)
        except OSError as exc:
            self.close()
            raise StartupError(f"runtime.log_dir: cannot write {self.log_path}: {exc}") from exc

    def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        if self.liveview is not None:
            self.liveview.close()
        if self.link is not None:
            self.link.close()
        if self.mocap is not None:
            self.mocap.close()
        if self.flightlog is not None:
            self.flightlog.close()

    def startup_report(self) -> list[str]:
        c = self.cfg
        lines = [
            f"companion run: {c.mavlink.autopilot} via {c.mavlink.url}"
            + (" (signed)" if c.mavlink.signing_key_file else "")
            + (" [DRY RUN: MAVLink not opened, nothing is sent]" if self.dry_run else ""),
            f"  mocap: {c.mocap.format} on {c.mocap.listen} from {', '.join(c.mocap.allow_from)}"
            f" (vehicle {c.mocap.bodies.vehicle}, load {c.mocap.bodies.load})",
            f"  control: {c.controller.type} at {c.runtime.rate_hz:g} Hz"
            f" ({self._trigger_text()}),"
            f" mission {c.mission.reference.kind} {c.mission.duration:g} s,"
            f" hand back to {c.mavlink.handback_mode}",
            f"  estimator feed: {c.forward.message} at {c.forward.rate_hz:g} Hz ({c.forward.frame})"
            if self._forward_period is not None
            else "  estimator feed: off (forward.enabled false)",
            f"  vehicle: m_Q {c.vehicle.quad_mass} kg, m_L {c.vehicle.load_mass} kg,"
            f" l {c.vehicle.cable_length} m; log {self.log_path}",
        ]
        tel = c.telemetry
        if tel.plotjuggler is not None or tel.autopilot_debug:
            sinks = []
            if tel.plotjuggler is not None:
                sinks.append(f"PlotJuggler UDP JSON to {tel.plotjuggler} at {tel.rate_hz:g} Hz")
            if tel.autopilot_debug:
                sinks.append(
                    f"debug messages to the autopilot at {tel.autopilot_rate_hz:g} sets/s"
                    + (" (dry run: not sent)" if self.dry_run else "")
                )
            lines.append("  live view: " + "; ".join(sinks))
        return lines

    def _trigger_text(self) -> str:
        if self.simclock is not None:
            return "lock-step on the simulator's mocap time"
        return "per mocap frame" if self.cfg.runtime.trigger == "mocap" else "clock"

    # -- callbacks from the I/O modules ----------------------------------------------------------
    def _on_frame(self, frame: Any) -> None:
        if self._frame_event is not None:
            self._frame_event.set()

    def _on_mode_change(self, ev: Any) -> None:
        log.info(
            "autopilot mode %s -> %s (%s)",
            ev.old_mode,
            ev.new_mode,
            "armed" if ev.armed else "disarmed",
        )

    def request_stop(self, reason: str) -> None:
        """Operator stop: hand back if flying; a second request stops streaming at once."""
        if self.sm.end_requested:
            log.warning("second stop request: stopping now")
            self._stop_hard = True
        self.sm.request_end(reason)
        if self._frame_event is not None:
            self._frame_event.set()

    def _spawn(self, coro: Any, name: str) -> None:
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _request_mode(self, name: str) -> None:
        ok = await self.link.set_mode(name)
        self.sm.on_mode_result(self.clock(), ok)
        if not ok:
            log.error("autopilot refused mode %s", name)

    async def _handback(self, name: str) -> None:
        ok = await self.link.set_mode(name)
        if ok:
            return
        for other in (m for m in self.cfg.mavlink.handback_fallback if m != name):
            log.error("hand-back to %s refused or not acknowledged: asking for %s", name, other)
            if await self.link.set_mode(other):
                self.handback_fallback_used = other
                return
            name = other
        log.error("hand-back to %s not acknowledged; the stream stops anyway", name)

    async def _arm(self) -> None:
        if not await self.link.arm(True):
            log.error("arming refused")

    async def _preflight(self) -> None:
        """Ask for the telemetry, read the autopilot's set-up, refuse a mis-set autopilot."""
        link, cfg = self.link, self.cfg
        ap = link.autopilot
        link.start_streams()
        t0 = self.clock()
        names = PREFLIGHT_PARAMS[ap]
        fwd = cfg.forward
        if self._forward_period is not None:
            names += FORWARD_PARAMS[ap]
            if ap == "ardupilot" and fwd.set_origin == "auto":
                names += ("GPS1_TYPE",)
        values = await asyncio.gather(*(link.read_param(n) for n in names))
        self.autopilot_params = dict(zip(names, values, strict=True))
        if "GPS1_TYPE" in names and self.autopilot_params["GPS1_TYPE"] is None:
            # ArduPilot before 4.6 names the first receiver's type GPS_TYPE.
            self.autopilot_params["GPS_TYPE"] = await link.read_param("GPS_TYPE")
        log.info(
            "autopilot parameters: %s",
            " ".join(
                f"{k}={'?' if v is None else f'{v:g}'}" for k, v in self.autopilot_params.items()
            ),
        )
        setup = check_setup(ap, self.autopilot_params, cfg, self._forward_period is not None)
        self.angle_boost_active = setup.angle_boost_active
        self.ap_hover_throttle = setup.ap_hover_throttle
        hov = self.autopilot_params.get(PREFLIGHT_PARAMS[ap][0])
        self.ap_hover_param = hov if hov is not None and 0.0 < hov < 1.0 else None
        self.autopilot_fallback = setup.autopilot_fallback
        if setup.refusal is not None:
            self.refusal = setup.refusal
            return
        # The measured attitude must arrive, at the configured minimum rate.
        deadline = t0 + cfg.mavlink.stream_timeout_s
        while True:
            reason = self._attitude_problem(self.clock())
            if reason is None:
                break
            if self.clock() >= deadline:
                self.refusal = f"{reason}; {attitude_hint(ap)}. Refusing to engage"
                return
            await asyncio.sleep(0.05)
        if self._forward_period is not None and ap == "ardupilot":
            self.ekf_origin = await set_origin(fwd, link, self.autopilot_params)
        for name, st in link.stream_stats().items():
            if st["requested_hz"] is not None or st["received"]:
                log.info(
                    "%s: requested %s Hz, measured %.1f Hz (%s)",
                    name,
                    "-" if st["requested_hz"] is None else f"{st['requested_hz']:g}",
                    st["measured_hz"],
                    st["ack"] or "not requested",
                )
        self.converter = self.make_converter(cfg)
        self.preflight_ok = True

    def _attitude_problem(self, now: float) -> str | None:
        """Why the measured attitude is missing or stale (None: arriving fast enough)."""
        link, ml = self.link, self.cfg.mavlink
        if link is None:
            return None
        min_rate = ml.attitude_min_rate_hz
        head = f"ATTITUDE_QUATERNION not received at >= {min_rate:g} Hz"
        meter = link.meters["ATTITUDE_QUATERNION"]
        age = meter.age(now)
        if age is None:
            req = link.streams.get("ATTITUDE_QUATERNION")
            if req is None:
                return f"{head}: none received, and mavlink.message_rates does not request it"
            return (
                f"{head}: none received after {req.requests} MAV_CMD_SET_MESSAGE_INTERVAL "
                f"request(s) (message 31, {req.interval_us:.0f} us; {req.result_name()})"
            )
        stale_s = max(self.cfg.runtime.attitude_fresh_s, 3.0 / min_rate)
        if age > stale_s:
            return f"{head}: the last one is {age * 1e3:.0f} ms old"
        rate = meter.rate(now)
        if rate < min_rate:
            return f"{head}: measured {rate:.1f} Hz"
        return None

    # -- the cycle ---------------------------------------------------------------------------------
    def _fresh_attitude(self, now: float) -> Quat | None:
        att = self.link.attitude if self.link is not None else None
        if att is None or now - att.t_recv > self.cfg.runtime.attitude_fresh_s:
            return None
        return att.q

    def cycle(self, now: float, late: bool = False) -> CycleRecord:
        """One control cycle at monotonic time ``now``; sends at most one set point."""
        cfg, sm, sup = self.cfg, self.sm, self.supervisor
        link = self.link
        link_alive = self.dry_run or link.autopilot_alive(now)
        mode = link.status.mode if link is not None else "dry-run"
        in_mode = link.in_companion_mode() if link is not None else False
        armed = link.status.armed if link is not None else True
        att = self._fresh_attitude(now)
        tdir = thrust_dir_of(att) if att is not None else None

        frame = self.mocap.latest
        new_frame = frame is not None and frame is not self._last_frame
        est: Estimate | None
        if new_frame:
            est = self.estimator.update(frame, tdir)
            self._last_frame = frame
        else:
            est = self.estimator.last
            if est is not None and est.state is not None:
                est.state.thrust_dir = tdir
        st = est.state if est is not None else None
        tension = None
        if st is not None and self._F_applied is not None:
            v = cfg.vehicle
            tension = cable_tension(st, self._F_applied, v.quad_mass, v.load_mass, v.cable_length)

        health = sup.assess(now, est, link_alive, sm.engaged, tension)
        if self.refusal is not None:
            sm.abort_now(now, self.refusal)
        if not self.preflight_ok and not self._preflight_started and link_alive and link:
            self._preflight_started = True
            self._spawn(self._preflight(), "preflight")
        level, reason = health.level, health.reason
        if not self.preflight_ok and sm.phase in (Phase.WAIT_LINK, Phase.WAIT_MOCAP):
            level = "wait"  # no pre-stream before the autopilot's set-up is known to be right
        elif link is not None and level in ("ok", "hold"):
            att_problem = self._attitude_problem(now)
            if att_problem is not None:
                if sm.engaged:
                    self.attitude_stale_cycles += 1
                else:
                    # Never engage without the measured attitude (projection, boost, tilt).
                    level, reason = "wait", att_problem
        if self._stop_hard:
            sm.stop_now(now, "stopped by operator")
        speed = None if st is None else math.sqrt(sum(c * c for c in st.v_Q))
        act = sm.step(Inputs(now, link_alive, in_mode, armed, level, reason, mode, speed))
        if act.request_mode and link is not None:
            self._spawn(self._request_mode(act.request_mode), "set_mode")
        if act.arm and link is not None:
            self._spawn(self._arm(), "arm")
        if act.handback and link is not None:
            self._spawn(self._handback(act.handback), "handback")

        rec = CycleRecord(now - self._t_start, sm.phase.value, health.level, mode, armed, late=late)
        ref: RefPoint | None = None
        cmd: ControlCommand | None = None
        safe: SafeSetpoint | None = None
        stream = act.stream
        conv = self.converter
        if conv is None:
            stream = NONE  # no thrust model yet: the preflight gates this, never stream blind
        if act.engage and st is not None:
            self.mission = self._make_mission(st)
            engage_hover = getattr(self.controller, "set_engage_hover", None)
            if engage_hover is not None and conv is not None:
                engage_hover(conv.map.hover_throttle, self.ap_hover_param)
            self.controller.reset(st, self.reference_at(0.0))
            sup.engage(now)
            self._t_last_step = None
            log.info(
                "engaged at load (%.2f, %.2f, %.2f); controller reset from the current state",
                *st.p_L,
            )
        if stream == CONTROL and (st is None or self.mission is None or health.level != "ok"):
            stream = HOLD
        if stream == CONTROL:
            assert st is not None and self.mission is not None
            ref = self.reference_at(sm.mission_time(now))
            dt = self.period if self._t_last_step is None else now - self._t_last_step
            dt = min(max(dt, 1e-4), MAX_DT_PERIODS * self.period)
            self._t_last_step = now
            try:
                cmd = self.controller.step(st, ref, dt)
                # Thrust projected on the measured body axis whenever the attitude is fresh.
                sp = conv.convert(cmd, att, now)
                if self.doublets is not None:
                    sp = self.doublets.apply(sm.mission_time(now), sp)
                safe = sup.gate(sp)
                if safe is None:
                    raise FloatingPointError(f"non-finite set point {sp}")
                sup.record_command(now, cmd, safe.modified)
            except (FloatingPointError, ValueError, ZeroDivisionError) as exc:
                log.error("controller failure: %s", exc)
                sup.force_abort(now, f"implausible state: {exc}")
                safe = sup.last_safe
        elif stream == HOLD:
            safe = sup.last_safe
        elif stream == HOVER:
            q_hover = att
            if q_hover is None and frame is not None and frame.vehicle is not None:
                q_hover = frame.vehicle.quat
            mis = self.cfg.mission
            level = mis.prestream_attitude == "level"
            v = st.v_Q if st is not None and health.level == "ok" else None
            sp = conv.hover(q_hover or (1.0, 0.0, 0.0, 0.0), level, v, mis.prestream_damping_s)
            safe = sup.gate(sp)
        else:
            safe = None

        sent = False
        if safe is not None and not self.dry_run and link is not None:
            try:
                # Body-rate feed-forward only to ArduPilot: PX4 flies roll/pitch rates given
                # with an attitude as a rate set point until its next attitude-loop output.
                ff = safe.body_rates if self.cfg.mavlink.autopilot == "ardupilot" else None
                link.send_attitude_target(link.time_boot_ms(), safe.q, safe.thrust, ff)
                sent = True
            except ValueError as exc:  # the link's own last check: never send a bad set point
                log.error("set point not sent: %s", exc)
        t_sent = self.clock()
        if safe is not None:
            # The force actually applied, for the tension estimate: the magnitude along the
            # measured thrust axis when known, else the command.
            if tdir is not None:
                T = safe.thrust_n
                self._F_applied = (tdir[0] * T, tdir[1] * T, tdir[2] * T)
            elif cmd is not None:
                self._F_applied = cmd.F
            else:
                self._F_applied = (0.0, 0.0, -safe.thrust_n)

        # Everything below is bookkeeping, after the set point has left.
        if new_frame and est is not None and est.seq == frame.seq:
            self._t_exposure = getattr(frame, "t_exposure", None)
        if est is not None:
            rec.seq = est.seq
            rec.mocap_age = now - est.t
            if self._t_exposure is not None:  # the stream stamps its exposures (identify)
                rec.mocap_exposure_age = now - self._t_exposure
            rec.cable_len = est.cable_length
            rec.flags = est.flags()
        if st is not None:
            rec.p_L, rec.v_L, rec.q, rec.omega = st.p_L, st.v_L, st.q, st.omega
            rec.p_Q, rec.v_Q = st.p_Q, st.v_Q
        rec.tension = tension
        rec.att_q = att
        if ref is not None:
            rec.p_ref, rec.v_ref = ref.p, ref.v
        if cmd is not None:
            rec.e_p, rec.e_v, rec.F = cmd.e_p, cmd.e_v, cmd.F
            rec.dist_F, rec.dist_M = cmd.dist_F, cmd.dist_M
            rec.ctrl_sat = cmd.saturated
        if safe is not None:
            rec.sp_q, rec.sp_thrust, rec.sp_thrust_n = safe.q, safe.thrust, safe.thrust_n
            rec.sp_tilt_deg, rec.sp_clamped = safe.tilt_deg, safe.modified
        rec.sent = sent
        if sent and new_frame:
            rec.latency_ms = (t_sent - frame.t_recv) * 1e3
        rec.cycle_ms = (t_sent - now) * 1e3
        if link is not None:
            rec.ap_boot_ms = link.autopilot_boot_ms(now)
        if new_frame and self.forwarder is not None:
            self.forwarder.send(link, now, frame, st)
        if self.pending_flags:
            rec.flags = "|".join(f for f in (rec.flags, *self.pending_flags) if f)
            self.pending_flags.clear()
        if self.flightlog is not None:
            self.flightlog.write(rec)
        self.cycles += 1
        while self._n_transitions < len(sm.transitions):
            tr = sm.transitions[self._n_transitions]
            self._n_transitions += 1
            for cb in self.on_transition:
                cb(tr)
        for cb in self.on_cycle:
            cb(rec)
        return rec

    # -- loops -----------------------------------------------------------------------------------
    async def _clock_loop(self) -> None:
        """Absolute deadlines on the monotonic clock; missed ticks are skipped, never bunched."""
        period = self.period
        deadline = self.clock() + period
        while not self.sm.terminal:
            delay = deadline - self.clock()
            if delay > SPIN_S:
                await asyncio.sleep(delay - SPIN_S)
                delay = deadline - self.clock()
            if delay > 0:
                # epoll's timeout has 1 ms resolution (rounded up): at 500 Hz that alone makes
                # cycles half a period late. The last <= SPIN_S is a precise blocking sleep.
                time.sleep(delay)
            now = self.clock()
            lateness = now - deadline
            late = lateness > 0.5 * period
            if late:
                self.late_cycles += 1
            if lateness >= period:
                missed = int(lateness / period)
                self.skipped_ticks += missed
                deadline += missed * period
            self.cycle(now, late)
            deadline += period

    async def _mocap_loop(self) -> None:
        """One cycle per new mocap frame; without frames a cycle every mocap_hold_s / 2 so the
        supervisor still notices the loss."""
        ev = self._frame_event
        assert ev is not None
        idle = max(self.period, 0.5 * self.cfg.supervisor.mocap_hold_s)
        # Never faster than the highest configured rate on average, but a frame is not delayed
        # for jitter: a cycle may come up to one period before its slot (virtual scheduling).
        # A fixed minimum gap delayed about half the frames of a 500 Hz stream by up to a period.
        min_gap = 1.0 / 500.0
        slot = -math.inf  # earliest time of the next cycle at exactly the maximum rate
        while not self.sm.terminal:
            try:
                await asyncio.wait_for(ev.wait(), idle)
            except asyncio.TimeoutError:
                pass
            ev.clear()
            now = self.clock()
            early = slot - min_gap - now
            if early > 0:
                await asyncio.sleep(early)
                now = self.clock()
            slot = max(slot, now) + min_gap
            self.cycle(now)

    async def _lockstep_loop(self) -> None:
        """Lock-step: a cycle whenever the simulation time of the frames passes the next deadline
        (missed deadlines skipped, as in the clock loop), then the newest frame is acknowledged so
        the simulator may go on. Without frames simulation time stands still, and so does this
        (an operator stop still ends it)."""
        ev = self._frame_event
        assert ev is not None and self.mocap is not None
        period = self.period
        deadline: float | None = None
        acked: int | None = None
        while not self.sm.terminal:
            try:
                await asyncio.wait_for(ev.wait(), 0.1)
            except asyncio.TimeoutError:
                if not self.sm.end_requested:
                    continue
            ev.clear()
            now = self.clock()
            if deadline is None or now < deadline - period:
                deadline = now  # first frame, or the simulator restarted
            if now + 1e-9 >= deadline:
                # Deadlines on the grid k * period of simulation time: a cycle at the first frame
                # at or after each (one missed by a slow frame rate is skipped).
                k = math.floor(now / period + 1e-6) + 1
                self.skipped_ticks += max(0, int(round((now - deadline) / period - 0.5)))
                deadline = k * period
                self.cycle(now)
            elif self.sm.end_requested:
                # An operator stop must end the run even if the simulator has stopped too.
                self.cycle(now)
            frame = self.mocap.latest
            if frame is not None and frame.seq != acked and frame.t_sender is not None:
                acked = frame.seq
                self.mocap.reply(encode_ack(frame.seq, int(round(frame.t_sender * 1e6))))

    async def _duration_guard(self, seconds: float) -> None:
        await asyncio.sleep(seconds)
        self.request_stop(f"--duration {seconds:g} s reached")

    async def run(self, install_signals: bool = True) -> RunResult:
        """Open, fly until the state machine ends (or the operator stops it), close, summarise."""
        loop = asyncio.get_running_loop()
        self._frame_event = asyncio.Event()
        await self.open()
        for line in self.startup_report():
            self.report(line)
        installed: list[int] = []
        if install_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    loop.add_signal_handler(sig, self.request_stop, f"{sig.name} received")
                    installed.append(sig)
                except (NotImplementedError, RuntimeError):
                    pass
        self._t_start = self.clock()
        if self.duration is not None:
            self._spawn(self._duration_guard(self.duration), "duration")
        try:
            self.liveview = make_liveview(self.cfg.telemetry, self.link, self.cfg.mavlink.autopilot)
            if self.liveview is not None:
                self.on_cycle.append(self.liveview)
            for cb in self.on_start:
                cb(self)
            if self.simclock is not None:
                await self._lockstep_loop()
            elif self.cfg.runtime.trigger == "mocap":
                await self._mocap_loop()
            else:
                await self._clock_loop()
            # Let an in-flight hand-back request finish (bounded) before the link closes.
            pending = [t for t in self._tasks if t.get_name() in ("handback", "set_mode")]
            if pending:
                await asyncio.wait(pending, timeout=1.0)
        finally:
            for sig in installed:
                loop.remove_signal_handler(sig)
            for cb in self.on_stop:
                cb(self)
            summary = self.summary()
            self.close()
        self.report(summary_line(summary))
        code = EXIT_OK
        if self.refusal is not None:
            code = EXIT_CONFIG
        elif self.sm.phase == Phase.ABORT:
            code = EXIT_ABORT
        summary["exit_code"] = code
        return RunResult(code, summary, list(self.sm.transitions))

    def summary(self) -> dict[str, Any]:
        ms = self.mocap.stats if self.mocap is not None else None
        extra: dict[str, Any] = {
            "result": self.sm.phase.value,
            "reason": self.sm.final_reason,
            "aborts": self.sm.aborts,
            # Which supervisor check handed back (floor_margin, swing, saturation, ...), if any.
            "abort_check": self.supervisor.abort_check if self.sm.phase == Phase.ABORT else None,
            "holds": self.supervisor.counts["hold"],
            "skipped_ticks": self.skipped_ticks,
            "estimator_stale_frames": self.estimator.stale_frames,
            "estimator_clock_jumps": self.estimator.clock_jumps,
            "rate_hz": self.cfg.runtime.rate_hz,
            "transitions": [
                {
                    "t": round(t.t - self._t_start, 3),
                    "from": t.old.value,
                    "to": t.new.value,
                    "why": t.reason,
                }
                for t in self.sm.transitions
            ],
            "supervisor_events": [
                {"t": round(e.t - self._t_start, 3), "to": e.new, "why": e.reason, "check": e.check}
                for e in self.supervisor.events[-50:]
            ],
        }
        if ms is not None:
            extra.update(
                {
                    "mocap_received": ms.received,
                    "mocap_accepted": ms.accepted,
                    "mocap_malformed": dict(ms.malformed),
                    "mocap_rejected_source": ms.rejected_source,
                    "mocap_drops": ms.gaps,
                    "mocap_reordered": ms.reordered,
                    "mocap_duplicates": ms.duplicates,
                }
            )
        if self.liveview is not None:
            extra["liveview"] = self.liveview.stats()
        if self.link is not None:
            ls = self.link.stats()
            extra["mavlink_sent"] = ls.get("sent", {})
            extra["mavlink_bad_packets"] = ls.get("bad_packets", 0)
            extra["mavlink_rejected"] = ls.get("rejected", {})
            extra["mavlink_streams"] = self.link.stream_stats()
            extra["mavlink_duplicate_acks"] = ls.get("duplicate_acks", 0)
            extra["autopilot_events"] = ls.get("events", 0)
            extra["autopilot_mode"] = self.link.status.mode
            extra["autopilot_params"] = self.autopilot_params
            extra["autopilot_fallback"] = self.autopilot_fallback
            extra["ekf_origin"] = self.ekf_origin
            extra["attitude_stale_cycles"] = self.attitude_stale_cycles
        extra["handback_fallback_used"] = self.handback_fallback_used
        tm = self.cfg.thrust_model
        conv = self.converter
        extra["hover_throttle"] = {
            "value": conv.map.hover_throttle if conv is not None else None,
            "source": "thrust_model.hover_throttle"
            if tm.hover_throttle is not None
            else ("dry-run placeholder" if self.dry_run else "autopilot")
            if self.ap_hover_throttle is not None
            else None,
        }
        extra["angle_boost_compensated"] = self.angle_boost_active
        assert self.flightlog is not None
        return self.flightlog.summary(**extra)
