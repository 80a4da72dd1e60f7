"""Flight state machine of ``companion run``: pure, event-driven, no sockets, no clock.

    WAIT_LINK -> WAIT_MOCAP -> PRESTREAM -> REQUEST_MODE -> ENGAGED -> HANDBACK -> DONE
                                                                    \\-> ABORT

* WAIT_LINK: no autopilot heartbeat. WAIT_MOCAP: no valid estimate (or the vehicle is disarmed
  and ``arm`` is off: the pilot arms and takes off).
* PRESTREAM: hover set points (current attitude, hover thrust) for ``mission.prestream_s`` (>= 1 s)
  so PX4 sees an established offboard stream before the switch, and then until the vehicle's
  measured speed is below ``mission.engage_max_speed`` (DONE without engaging after
  ``mission.engage_settle_timeout_s``).
  With ``mission.engage: pilot`` it stays here, streaming, until the pilot selects the mode.
* REQUEST_MODE: one DO_SET_MODE to OFFBOARD (px4) / GUIDED (ardupilot), optionally one arm
  request; keep pre-streaming until the HEARTBEAT shows the mode.
* ENGAGED: the controller flies (reset bumplessly on entry: ``Actions.engage``).
* HANDBACK: one DO_SET_MODE to ``mavlink.handback_mode``; keep streaming until the autopilot shows
  another mode or ``HANDBACK_TIMEOUT_S`` passes.
* DONE / ABORT: terminal; nothing is sent.

The pilot (or the autopilot's failsafe) leaving the mode while ENGAGED or REQUEST_MODE-confirmed
stops the stream in the same step and ends the flight: the mode is never requested again.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import Enum

from companion.config import Config

log = logging.getLogger(__name__)

MODE_TIMEOUT_S = 3.0  # the autopilot must show the requested mode within this time
HANDBACK_TIMEOUT_S = 2.0  # stop streaming after this even if the hand-back is not confirmed


class Phase(str, Enum):
    WAIT_LINK = "WAIT_LINK"
    WAIT_MOCAP = "WAIT_MOCAP"
    PRESTREAM = "PRESTREAM"
    REQUEST_MODE = "REQUEST_MODE"
    ENGAGED = "ENGAGED"
    HANDBACK = "HANDBACK"
    LINK_LOST = "LINK_LOST"
    DONE = "DONE"
    ABORT = "ABORT"


# What to stream this cycle.
NONE, HOVER, CONTROL, HOLD = "none", "hover", "control", "hold"


@dataclass(slots=True)
class Inputs:
    """What the state machine sees each cycle (the runtime fills it from the link and supervisor).

    ``in_mode``: the autopilot's HEARTBEAT shows OFFBOARD/GUIDED. ``health``: the supervisor's
    level (ok/hold/stop/wait/abort) with ``reason``.
    """

    now: float
    link_alive: bool
    in_mode: bool
    armed: bool
    health: str
    reason: str = ""
    mode: str = ""
    speed: float | None = None  # m/s, the vehicle's measured speed (None: no estimate)


@dataclass(slots=True)
class Actions:
    stream: str = NONE
    request_mode: str | None = None
    arm: bool = False
    engage: bool = False
    handback: str | None = None
    finished: bool = False


@dataclass(slots=True)
class Transition:
    t: float
    old: Phase
    new: Phase
    reason: str


@dataclass
class _Flags:
    mode_requested: bool = False
    mode_refused: bool = False
    arm_requested: bool = False
    handback_requested: bool = False
    handback_stream: str = CONTROL
    abort_reason: str = ""


@dataclass
class FlightStateMachine:
    cfg: Config
    dry_run: bool = False
    phase: Phase = Phase.WAIT_LINK
    t_phase: float = 0.0
    t_engaged: float | None = None
    transitions: list[Transition] = field(default_factory=list)
    aborts: int = 0
    final_reason: str = ""
    _f: _Flags = field(default_factory=_Flags)
    _end_request: str | None = None

    @property
    def target_mode(self) -> str:
        return "offboard" if self.cfg.mavlink.autopilot == "px4" else "guided"

    @property
    def terminal(self) -> bool:
        return self.phase in (Phase.DONE, Phase.ABORT)

    @property
    def engaged(self) -> bool:
        return self.phase in (Phase.ENGAGED, Phase.HANDBACK)

    def mission_time(self, now: float) -> float:
        return 0.0 if self.t_engaged is None else now - self.t_engaged

    def _go(self, now: float, new: Phase, reason: str) -> None:
        if new == self.phase:
            return
        self.transitions.append(Transition(now, self.phase, new, reason))
        lvl = logging.WARNING if new == Phase.ABORT else logging.INFO
        log.log(lvl, "flight %s -> %s: %s", self.phase.value, new.value, reason)
        self.phase, self.t_phase = new, now
        if new in (Phase.DONE, Phase.ABORT):
            self.final_reason = reason
            if new == Phase.ABORT:
                self.aborts += 1

    # -- events from the runtime -----------------------------------------------------------------
    def on_mode_result(self, now: float, ok: bool) -> None:
        """Result (ACK) of the OFFBOARD/GUIDED request."""
        if not ok and self.phase == Phase.REQUEST_MODE:
            self._f.mode_refused = True

    @property
    def end_requested(self) -> bool:
        return self._end_request is not None

    def abort_now(self, now: float, reason: str) -> None:
        """End in ABORT at once, streaming nothing (e.g. the autopilot's set-up was refused)."""
        if not self.terminal:
            self._go(now, Phase.ABORT, reason)

    def stop_now(self, now: float, reason: str) -> None:
        """End in DONE at once, streaming nothing (second operator stop)."""
        if not self.terminal:
            self._go(now, Phase.DONE, reason)

    def request_end(self, reason: str) -> None:
        """Operator stop (SIGINT/SIGTERM) or --duration: hand back if flying, else finish."""
        if self._end_request is None:
            self._end_request = reason

    def _start_handback(self, now: float, reason: str, stream: str, abort: bool) -> Actions:
        self._f.handback_stream = stream
        self._f.abort_reason = reason if abort else ""
        self._go(now, Phase.HANDBACK, reason)
        if self.dry_run:
            return self._finish(now)
        self._f.handback_requested = True
        return Actions(stream=stream, handback=self.cfg.mavlink.handback_mode)

    def _finish(self, now: float) -> Actions:
        if self._f.abort_reason:
            self._go(now, Phase.ABORT, self._f.abort_reason)
        else:
            self._go(now, Phase.DONE, self.transitions[-1].reason if self.transitions else "")
        return Actions(finished=True)

    # -- the step --------------------------------------------------------------------------------
    def step(self, inp: Inputs) -> Actions:
        now, ph = inp.now, self.phase
        if self.terminal:
            return Actions(finished=True)
        link = inp.link_alive or self.dry_run
        in_mode = inp.in_mode or (self.dry_run and ph == Phase.ENGAGED)
        end = self._end_request

        if ph == Phase.ENGAGED:
            if not in_mode:
                # The pilot or a failsafe took over: stop now, never fight, never re-request.
                self._go(now, Phase.DONE, f"autopilot left {self.target_mode} (now {inp.mode})")
                return Actions(finished=True)
            if not link:
                self._go(now, Phase.LINK_LOST, "autopilot heartbeat lost: stopped streaming")
                return Actions()
            if inp.health == "abort":
                return self._start_handback(now, f"abort: {inp.reason}", HOLD, abort=True)
            if end is not None:
                return self._start_handback(now, end, CONTROL, abort=False)
            if self.mission_time(now) >= self.cfg.mission.duration:
                return self._start_handback(now, "mission complete", CONTROL, abort=False)
            return Actions(stream=HOLD if inp.health == "hold" else CONTROL)

        if ph == Phase.HANDBACK:
            if not in_mode and not self.dry_run:
                return self._finish(now)
            if not link or now - self.t_phase >= HANDBACK_TIMEOUT_S:
                # Stop streaming: PX4 falls back after COM_OF_LOSS_T, ArduPilot after GUID_TIMEOUT.
                why = "hand-back not confirmed" if link else "heartbeat lost in hand-back"
                log.warning("%s; stopping the stream", why)
                return self._finish(now)
            stream = self._f.handback_stream
            if stream == CONTROL and inp.health not in ("ok",):
                stream = HOLD
            return Actions(stream=stream)

        if ph == Phase.LINK_LOST:
            if end is not None:
                self._go(now, Phase.DONE, end)
                return Actions(finished=True)
            if link:
                if in_mode:
                    # Back, still in our mode, but the controller's picture is stale: hand back.
                    return self._start_handback(now, "link back after loss", HOVER, abort=True)
                self._go(now, Phase.ABORT, "autopilot link lost while engaged")
                return Actions(finished=True)
            return Actions()

        # Not engaged yet.
        if end is not None:
            if ph == Phase.REQUEST_MODE and in_mode:
                return self._start_handback(now, end, HOVER, abort=False)
            self._go(now, Phase.DONE, end)
            return Actions(finished=True)
        if not link:
            self._go(now, Phase.WAIT_LINK, "no autopilot heartbeat")
            return Actions()
        ready = inp.health in ("ok", "hold") and (inp.armed or self.cfg.mavlink.arm or self.dry_run)

        if ph == Phase.WAIT_LINK:
            why = "dry run: no autopilot link" if self.dry_run else "autopilot heartbeat"
            self._go(now, Phase.WAIT_MOCAP, why)
            ph = self.phase
        if ph == Phase.WAIT_MOCAP:
            if inp.health == "ok" and ready:
                self._go(now, Phase.PRESTREAM, "valid mocap and estimate")
                return Actions(stream=HOVER)
            return Actions()
        if ph == Phase.PRESTREAM:
            if not ready:
                why = inp.reason or "vehicle disarmed"
                if in_mode and inp.armed and not self.dry_run:
                    # The autopilot is already in our mode (the pilot switched early) and flies
                    # these set points: never go silent on it (ArduPilot would fly the last one
                    # until GUID_TIMEOUT), hand back.
                    return self._start_handback(
                        now, f"not ready while in {inp.mode}: {why}", HOVER, abort=True
                    )
                self._go(now, Phase.WAIT_MOCAP, f"not ready: {why}")
                return Actions()
            streamed = now - self.t_phase >= self.cfg.mission.prestream_s
            if self.cfg.mission.engage == "pilot" and not self.dry_run:
                # Wait for the pilot's switch; the autopilot ignores these until then.
                if in_mode and inp.armed and inp.health == "ok" and streamed:
                    return self._engage(now, f"pilot selected {inp.mode}")
                return Actions(stream=HOVER)
            if inp.health == "ok" and streamed:
                m = self.cfg.mission
                if m.engage_max_speed is not None and not (
                    inp.speed is not None and inp.speed <= m.engage_max_speed
                ):
                    waited = now - self.t_phase - m.prestream_s
                    if waited >= m.engage_settle_timeout_s:
                        speed = "unknown" if inp.speed is None else f"{inp.speed:.2f} m/s"
                        self._go(
                            now,
                            Phase.DONE,
                            f"vehicle did not settle below mission.engage_max_speed "
                            f"{m.engage_max_speed} m/s within {m.engage_settle_timeout_s} s "
                            f"(now {speed}): not engaging",
                        )
                        return Actions(finished=True)
                    return Actions(stream=HOVER)
                if self.dry_run:
                    return self._engage(now, "dry run: engaging without a mode switch")
                self._go(now, Phase.REQUEST_MODE, f"pre-streamed {now - self.t_phase:.2f} s")
                self._f.mode_requested = True
                return Actions(stream=HOVER, request_mode=self.target_mode)
            return Actions(stream=HOVER)
        if ph == Phase.REQUEST_MODE:
            if self._f.mode_refused:
                self._go(now, Phase.ABORT, f"autopilot refused {self.target_mode}")
                return Actions(finished=True)
            if inp.health not in ("ok", "hold"):
                why = f"lost readiness while requesting {self.target_mode}: {inp.reason}"
                if in_mode:
                    return self._start_handback(now, why, HOVER, abort=True)
                self._go(now, Phase.ABORT, why)
                return Actions(finished=True)
            if in_mode and (inp.armed or self.dry_run):
                return self._engage(now, f"autopilot in {inp.mode}")
            if now - self.t_phase >= MODE_TIMEOUT_S + (2.0 if self.cfg.mavlink.arm else 0.0):
                why = f"autopilot did not enter {self.target_mode} within {MODE_TIMEOUT_S} s"
                self._go(now, Phase.ABORT, why)
                return Actions(finished=True)
            act = Actions(stream=HOVER)
            if in_mode and not inp.armed and self.cfg.mavlink.arm and not self._f.arm_requested:
                self._f.arm_requested = True
                act.arm = True
            return act
        return Actions()

    def _engage(self, now: float, reason: str) -> Actions:
        self._go(now, Phase.ENGAGED, reason)
        self.t_engaged = now
        return Actions(stream=CONTROL, engage=True)
