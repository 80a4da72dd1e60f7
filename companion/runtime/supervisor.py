"""Safety supervisor: the pure gate between the controller and the autopilot link.

Two questions per control cycle:

* :meth:`Supervisor.assess` - is the flight healthy? ``ok``; ``hold`` (mocap briefly stale or the
  estimate briefly unusable: keep sending the last safe set point); ``stop`` (autopilot heartbeat
  lost: send nothing, wait); ``abort`` (mocap lost past the timeout, geofence, slack cable,
  implausible state: hand back to the autopilot). Abort latches while engaged.
* :meth:`Supervisor.gate` - is this set point safe to send? Non-finite values never pass; the
  quaternion is renormalised, the tilt is clamped to ``limits.tilt_max_deg`` (keeping the heading)
  and the normalised thrust to the thrust model's throttle range.

Every change of health is recorded as a :class:`SupervisorEvent` with its reason and logged.
Pure: the caller passes the time, no I/O beyond Python logging.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

from companion.config import Config
from companion.geometry import attitude_from_b3
from companion.types import Quat, Vec3

from .estimation import Estimate

log = logging.getLogger(__name__)

OK, HOLD, STOP, ABORT = "ok", "hold", "stop", "abort"
# What an abort condition is called before engagement: nothing to abort, just not ready to engage.
WAIT = "wait"


class SetpointLike(Protocol):
    q: Quat
    thrust_norm: float
    thrust_n: float


@dataclass(slots=True)
class SafeSetpoint:
    """A set point that passed the gate: unit quaternion (w >= 0), thrust in the throttle range."""

    q: Quat
    thrust: float
    thrust_n: float
    tilt_deg: float
    modified: bool = False


@dataclass(slots=True)
class Health:
    level: str
    reason: str = ""


@dataclass(slots=True)
class SupervisorEvent:
    t: float
    old: str
    new: str
    reason: str


def _finite4(q: Quat) -> bool:
    return (
        math.isfinite(q[0]) and math.isfinite(q[1]) and math.isfinite(q[2]) and math.isfinite(q[3])
    )


def _body_z(q: Quat) -> Vec3:
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def _yaw(q: Quat) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class Supervisor:
    def __init__(self, cfg: Config) -> None:
        s = cfg.supervisor
        self.hold_s = s.mocap_hold_s
        self.timeout_s = max(s.mocap_timeout_s, s.mocap_hold_s)
        self.fence_min = s.geofence_min
        self.fence_max = s.geofence_max
        self.tilt_abort = math.radians(s.tilt_abort_deg)
        self.slack_tension = s.slack_tension_n
        self.slack_hold_s = s.slack_hold_s
        self.tilt_max = math.radians(cfg.limits.tilt_max_deg)
        self.throttle_min = cfg.thrust_model.throttle_min
        self.throttle_max = cfg.thrust_model.throttle_max
        self.thrust_max_n = cfg.limits.thrust_max
        self.level = OK
        self.reason = ""
        self.events: list[SupervisorEvent] = []
        self.last_safe: SafeSetpoint | None = None
        self.t_last_valid: float | None = None
        self._t_slack: float | None = None
        self._link_seen = False
        self.counts = {"hold": 0, "abort": 0, "stop": 0, "wait": 0, "rejected": 0, "clamped": 0}

    # -- health ----------------------------------------------------------------------------------
    def _set(self, now: float, level: str, reason: str) -> Health:
        if level != self.level:
            ev = SupervisorEvent(now, self.level, level, reason)
            self.events.append(ev)
            lvl = logging.WARNING if level in (ABORT, STOP) else logging.INFO
            log.log(lvl, "supervisor %s -> %s: %s", self.level, level, reason or "healthy")
            if level in self.counts:
                self.counts[level] += 1
        self.level, self.reason = level, reason
        return Health(level, reason)

    def force_abort(self, now: float, reason: str) -> None:
        """Abort from outside the checks (e.g. the controller failed on this state)."""
        self._set(now, ABORT, reason)

    def reset(self, now: float) -> None:
        """Forget a (pre-engagement) abort: a new attempt starts healthy."""
        self._t_slack = None
        if self.level != OK:
            self._set(now, OK, "reset")

    def assess(
        self,
        now: float,
        est: Estimate | None,
        link_alive: bool,
        engaged: bool,
        tension: float | None = None,
    ) -> Health:
        """Health of the flight at ``now``. ``tension`` is the model cable-tension estimate (N).

        Before engagement an abort condition reads ``wait`` (not ready to engage) and does not
        latch; while engaged ``abort`` latches until :meth:`reset`.
        """
        if engaged and self.level == ABORT:
            return Health(ABORT, self.reason)
        level, reason = self._evaluate(now, est, link_alive, engaged, tension)
        if level == ABORT and not engaged:
            level = WAIT
        return self._set(now, level, reason)

    def _evaluate(
        self,
        now: float,
        est: Estimate | None,
        link_alive: bool,
        engaged: bool,
        tension: float | None,
    ) -> tuple[str, str]:
        if not link_alive:
            return (
                STOP,
                "autopilot heartbeat lost" if self.t_last_valid else "no autopilot heartbeat",
            )
        if est is not None and est.valid:
            self.t_last_valid = est.t
        age = math.inf if self.t_last_valid is None else now - self.t_last_valid
        if age > self.timeout_s:
            if self.t_last_valid is None:
                return (ABORT, "no valid mocap yet" if est is None else _why_invalid(est, now))
            return (ABORT, f"{_why_invalid(est, now)} for {age:.2f} s > {self.timeout_s} s")
        st = est.state if est is not None else None
        if st is not None and est is not None and est.tracked:
            for name, p in (("vehicle", st.p_Q), ("load", st.p_L)):
                for i in range(3):
                    if not (self.fence_min[i] <= p[i] <= self.fence_max[i]):
                        return (
                            ABORT,
                            f"geofence: {name} at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) outside "
                            f"{tuple(self.fence_min)}..{tuple(self.fence_max)}",
                        )
            td = st.thrust_dir
            if td is not None:
                tilt = math.acos(max(-1.0, min(1.0, -td[2])))
                if tilt > self.tilt_abort:
                    return (ABORT, f"implausible attitude: tilt {math.degrees(tilt):.0f} deg")
        # Slack: the cable's measured length off (the load is not hanging on a taut cable) or the
        # model tension too low, for longer than slack_hold_s. Only meaningful while tracked.
        slack_why = ""
        if est is not None and est.tracked:
            if not est.cable_ok:
                slack_why = f"cable length {est.cable_length:.3f} m"
            elif engaged and tension is not None and tension < self.slack_tension:
                slack_why = f"cable tension {tension:.3f} N < {self.slack_tension} N"
        if slack_why:
            if self._t_slack is None:
                self._t_slack = now
            if now - self._t_slack >= self.slack_hold_s:
                return (ABORT, f"slack cable: {slack_why}")
            return (HOLD, f"slack? {slack_why}")
        self._t_slack = None
        if age > self.hold_s:
            return (HOLD, f"{_why_invalid(est, now)} for {age * 1e3:.0f} ms")
        if est is None or not est.valid:
            # The newest frame is unusable but the last valid one is recent: hold.
            return (HOLD, _why_invalid(est, now))
        return (OK, "")

    # -- set point gate --------------------------------------------------------------------------
    def gate(self, sp: SetpointLike) -> SafeSetpoint | None:
        """The set point made safe, or None (never send it) when it has non-finite numbers."""
        q, thr = sp.q, sp.thrust_norm
        if not (_finite4(q) and math.isfinite(thr) and math.isfinite(sp.thrust_n)):
            self.counts["rejected"] += 1
            return None
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if n < 0.5:
            self.counts["rejected"] += 1
            return None
        modified = False
        s = 1.0 / n if q[0] >= 0.0 else -1.0 / n
        q = (q[0] * s, q[1] * s, q[2] * s, q[3] * s)
        modified = modified or abs(n - 1.0) > 1e-6
        b3 = _body_z(q)
        tilt = math.acos(max(-1.0, min(1.0, b3[2])))
        if tilt > self.tilt_max:
            # Rotate the body z axis towards down until the tilt limit, keeping its heading.
            h = math.hypot(b3[0], b3[1])
            if h < 1e-9:  # upside down: no heading to keep, and nothing sane to send
                self.counts["rejected"] += 1
                return None
            st, ct = math.sin(self.tilt_max), math.cos(self.tilt_max)
            nb3 = (st * b3[0] / h, st * b3[1] / h, ct)
            q = attitude_from_b3(nb3, _yaw(q))
            tilt = self.tilt_max
            modified = True
        if thr < self.throttle_min or thr > self.throttle_max:
            thr = min(self.throttle_max, max(self.throttle_min, thr))
            modified = True
        if modified:
            self.counts["clamped"] += 1
        out = SafeSetpoint(
            q, thr, min(sp.thrust_n, self.thrust_max_n), math.degrees(tilt), modified
        )
        self.last_safe = out
        return out


def _why_invalid(est: Estimate | None, now: float) -> str:
    if est is None:
        return "no mocap"
    f = est.flags()
    if not f:
        return "mocap stale"
    return f"estimate invalid ({f})"
