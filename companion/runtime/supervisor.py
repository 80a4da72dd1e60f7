"""Safety supervisor: the pure gate between the controller and the autopilot link.

Two questions per control cycle:

* :meth:`Supervisor.assess` - is the flight healthy? ``ok``; ``hold`` (mocap briefly stale or the
  estimate briefly unusable: keep sending the last safe set point); ``stop`` (autopilot heartbeat
  lost: send nothing, wait); ``abort`` (mocap lost past the timeout, geofence, slack cable,
  implausible state, or a divergence: hand back to the autopilot). Abort latches while engaged.
* :meth:`Supervisor.gate` - is this set point safe to send? Non-finite values never pass; the
  quaternion is renormalised, the tilt is clamped to ``limits.tilt_max_deg`` (keeping the heading)
  and the normalised thrust to the thrust model's throttle range.

Divergence checks hand back *before* a crash rather than at the floor (real firmware let the
vehicle reach the ground inside a geofence whose bottom was the floor):

* floor margin: each body's height above ``floor_z`` once the autopilot has stopped a descent at
  ``v``, ``h - v t_react - d_stop(v)``, below its margin; ``d_stop`` is the autopilots'
  stopping-point rule (ArduPilot ``AC_PosControl::get_stopping_point_z_cm`` with
  ``stopping_distance`` of AP_Math control.cpp): ``v/P`` below ``v = a/P``, else
  ``a/(2 P^2) + v^2/(2 a)``;
* cable swing: ``acos(q . e3)`` above ``swing_max_deg`` for ``swing_hold_s``;
* vertical speed: ``|v_z|`` of the vehicle or the load above its limit for ``vz_hold_s``;
* saturation (engaged): the share of commands clipped (the controller's own thrust/tilt limits,
  ``ControlCommand.saturated``, or the gate's clamp) over a sliding window;
* tracking error (engaged): ``|e_p|`` above a bound for a hold time, or its envelope (maximum per
  block) rising block after block for ``track_growth_s`` to above a floor value and by a ratio.
  The engagement's transient is not growth: for ``track_growth_grace`` x ``mission.blend_s``
  after :meth:`Supervisor.engage` the growth check only records the error's peak, and after
  that a growing envelope counts only once it passes that peak (a normal engagement's error
  decays from it; a divergence grows past it). The other checks stay armed throughout.

The estimate-based ones also read ``wait`` before engagement (do not engage near the floor, with
the load swinging or the vehicle still climbing); the command-based ones are fed by
:meth:`Supervisor.record_command` once per controller step and restart at :meth:`Supervisor.engage`.
Each abort names its check (:attr:`Supervisor.abort_check`) and says why in its reason.

Every change of health is recorded as a :class:`SupervisorEvent` with its reason and logged.
Pure: the caller passes the time, no I/O beyond Python logging.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

from companion.config import Config
from companion.geometry import attitude_from_b3
from companion.types import ControlCommand, Quat, SlungState, Vec3

from .estimation import Estimate

log = logging.getLogger(__name__)

OK, HOLD, STOP, ABORT = "ok", "hold", "stop", "abort"
# Largest body-rate feed-forward passed to the autopilot, rad/s (a set point's own rate).
MAX_FF_RATE = 3.0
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
    body_rates: Vec3 | None = None  # feed-forward (ArduPilot), None: not sent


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
    check: str = ""


# Short names of the checks, as in SupervisorEvent.check and the run summary's abort_check.
CHECK_LINK, CHECK_MOCAP, CHECK_GEOFENCE, CHECK_ATTITUDE = "link", "mocap", "geofence", "attitude"
CHECK_SLACK, CHECK_CONTROLLER = "slack", "controller"
CHECK_FLOOR, CHECK_SWING, CHECK_VZ = "floor_margin", "swing", "vertical_speed"
CHECK_SATURATION, CHECK_TRACKING, CHECK_GROWTH = "saturation", "tracking_error", "tracking_growth"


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
        self.floor_z = s.floor_z
        self.floor_margin = (s.floor_margin_m.vehicle, s.floor_margin_m.load)
        self.floor_decel = s.floor_decel_m_s2
        self.floor_p = s.floor_stop_p
        self.floor_reaction = s.floor_reaction_s
        self.swing_max = None if s.swing_max_deg is None else math.radians(s.swing_max_deg)
        self.swing_hold = s.swing_hold_s
        self.vz_max = (s.vz_max_m_s.vehicle, s.vz_max_m_s.load)
        self.vz_hold = s.vz_hold_s
        self.sat_fraction = s.saturation_fraction
        self.sat_window = s.saturation_window_s
        self.err_max = s.track_err_max_m
        self.err_hold = s.track_err_hold_s
        self.growth_block = s.track_growth_block_s
        self.growth_blocks = (
            None
            if s.track_growth_s is None
            else max(1, round(s.track_growth_s / s.track_growth_block_s))
        )
        self.growth_floor = s.track_growth_floor_m
        self.growth_ratio = s.track_growth_ratio
        # Engagement: for track_growth_grace x mission.blend_s the growth check only records the
        # error's peak; after it, growth counts only once the envelope passes that peak.
        self.growth_grace = s.track_growth_grace * cfg.mission.blend_s
        self.level = OK
        self.reason = ""
        self.check = ""
        self.abort_check: str | None = None  # the check of the first abort while engaged
        self.events: list[SupervisorEvent] = []
        self.last_safe: SafeSetpoint | None = None
        self.t_last_valid: float | None = None
        self._t_slack: float | None = None
        self._link_seen = False
        self.counts = {"hold": 0, "abort": 0, "stop": 0, "wait": 0, "rejected": 0, "clamped": 0}
        # Start times of conditions that must persist (swing, vertical speed, tracking error).
        self._since: dict[str, float] = {}
        self._clear_windows(None)

    def _clear_windows(self, now: float | None) -> None:
        self._t_engaged = now
        self._sat: deque[tuple[float, bool]] = deque()
        self._n_sat = 0
        self._err = math.nan  # |e_p| of the newest command
        self._t_cmd = math.nan
        self._t_err_high: float | None = None  # first command of the current run above err_max
        self._block_t0: float | None = None
        self._block_max = 0.0
        self._blocks: deque[float] = deque(maxlen=(self.growth_blocks or 0) + 1)
        self._engage_peak = 0.0  # max |e_p| over the engagement's grace period

    # -- health ----------------------------------------------------------------------------------
    def _set(self, now: float, level: str, reason: str, check: str = "") -> Health:
        if level != self.level:
            ev = SupervisorEvent(now, self.level, level, reason, check)
            self.events.append(ev)
            lvl = logging.WARNING if level in (ABORT, STOP) else logging.INFO
            log.log(lvl, "supervisor %s -> %s: %s", self.level, level, reason or "healthy")
            if level in self.counts:
                self.counts[level] += 1
            if level == ABORT and self.abort_check is None:
                self.abort_check = check
        self.level, self.reason, self.check = level, reason, check
        return Health(level, reason)

    def force_abort(self, now: float, reason: str, check: str = CHECK_CONTROLLER) -> None:
        """Abort from outside the checks (e.g. the controller failed on this state)."""
        self._set(now, ABORT, reason, check)

    def reset(self, now: float) -> None:
        """Forget a (pre-engagement) abort: a new attempt starts healthy."""
        self._t_slack = None
        self._since.clear()
        self._clear_windows(None)
        if self.level != OK:
            self._set(now, OK, "reset")

    def engage(self, now: float) -> None:
        """The controller starts flying at ``now``: the command windows start empty."""
        self._clear_windows(now)

    def record_command(self, now: float, cmd: ControlCommand, clamped: bool = False) -> None:
        """One controller step: whether it was clipped (its own limits, or ``clamped`` by the
        gate) and its tracking error, for the saturation and tracking-error checks."""
        if self._t_engaged is None:
            self._t_engaged = now
        sat = bool(cmd.saturated) or clamped
        self._sat.append((now, sat))
        self._n_sat += sat
        self._prune_sat(now)
        e = cmd.e_p
        err = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        if not math.isfinite(err):
            return
        self._err, self._t_cmd = err, now
        if self.err_max is not None:
            if err <= self.err_max:
                self._t_err_high = None
            elif self._t_err_high is None:
                self._t_err_high = now
        if self.growth_blocks is None:
            return
        if now - self._t_engaged < self.growth_grace:
            if err > self._engage_peak:
                self._engage_peak = err
            return
        if self._block_t0 is None:
            self._block_t0, self._block_max = now, err
        elif now - self._block_t0 >= self.growth_block:
            self._blocks.append(self._block_max)
            self._block_t0, self._block_max = now, err
        elif err > self._block_max:
            self._block_max = err

    def _prune_sat(self, now: float) -> None:
        w, t0 = self._sat, now - self.sat_window
        while w and w[0][0] <= t0:
            self._n_sat -= w.popleft()[1]

    def _held(self, key: str, cond: bool, now: float, hold: float) -> float | None:
        """How long ``cond`` has held when that is at least ``hold`` s, else None."""
        if not cond:
            self._since.pop(key, None)
            return None
        t0 = self._since.setdefault(key, now)
        return now - t0 if now - t0 >= hold else None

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
        level, reason, check = self._evaluate(now, est, link_alive, engaged, tension)
        if level == ABORT and not engaged:
            level = WAIT
        return self._set(now, level, reason, check)

    def _evaluate(
        self,
        now: float,
        est: Estimate | None,
        link_alive: bool,
        engaged: bool,
        tension: float | None,
    ) -> tuple[str, str, str]:
        if not link_alive:
            why = "autopilot heartbeat lost" if self.t_last_valid else "no autopilot heartbeat"
            return (STOP, why, CHECK_LINK)
        if est is not None and est.valid:
            self.t_last_valid = est.t
        age = math.inf if self.t_last_valid is None else now - self.t_last_valid
        if age > self.timeout_s:
            if self.t_last_valid is None:
                why = "no valid mocap yet" if est is None else _why_invalid(est, now)
                return (ABORT, why, CHECK_MOCAP)
            why = f"{_why_invalid(est, now)} for {age:.2f} s > {self.timeout_s} s"
            return (ABORT, why, CHECK_MOCAP)
        st = est.state if est is not None else None
        if st is not None and est is not None and est.tracked:
            for name, p in (("vehicle", st.p_Q), ("load", st.p_L)):
                for i in range(3):
                    if not (self.fence_min[i] <= p[i] <= self.fence_max[i]):
                        return (
                            ABORT,
                            f"geofence: {name} at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) outside "
                            f"{tuple(self.fence_min)}..{tuple(self.fence_max)}",
                            CHECK_GEOFENCE,
                        )
            td = st.thrust_dir
            if td is not None:
                tilt = math.acos(max(-1.0, min(1.0, -td[2])))
                if tilt > self.tilt_abort:
                    why = f"implausible attitude: tilt {math.degrees(tilt):.0f} deg"
                    return (ABORT, why, CHECK_ATTITUDE)
            bad = self._divergence(now, st)
            if bad is not None:
                return (ABORT, bad[0], bad[1])
        else:
            # Persistence is measured on tracked estimates only.
            self._since.clear()
        if engaged:
            bad = self._command_checks(now)
            if bad is not None:
                return (ABORT, bad[0], bad[1])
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
                return (ABORT, f"slack cable: {slack_why}", CHECK_SLACK)
            return (HOLD, f"slack? {slack_why}", CHECK_SLACK)
        self._t_slack = None
        if age > self.hold_s:
            return (HOLD, f"{_why_invalid(est, now)} for {age * 1e3:.0f} ms", CHECK_MOCAP)
        if est is None or not est.valid:
            # The newest frame is unusable but the last valid one is recent: hold.
            return (HOLD, _why_invalid(est, now), CHECK_MOCAP)
        return (OK, "", "")

    def _divergence(self, now: float, st: SlungState) -> tuple[str, str] | None:
        """The estimate-based divergence checks: (reason, check) of the first that fails."""
        bodies = (("vehicle", st.p_Q, st.v_Q), ("load", st.p_L, st.v_L))
        for i, (name, p, v) in enumerate(bodies):
            margin = self.floor_margin[i]
            if margin is None:
                continue
            # Height above the floor now and once the autopilot has stopped the descent.
            h, vd = self.floor_z - p[2], max(v[2], 0.0)
            h_stop = (
                h - vd * self.floor_reaction - stopping_distance(vd, self.floor_p, self.floor_decel)
            )
            if h_stop < margin:
                how = f", descending {vd:.2f} m/s: {h_stop:.2f} m once stopped" if vd > 0 else ""
                return (
                    f"floor margin: {name} {h:.2f} m above the floor{how} < {margin} m",
                    CHECK_FLOOR,
                )
        for i, (name, _p, v) in enumerate(bodies):
            lim = self.vz_max[i]
            if lim is None:
                continue
            dur = self._held(f"vz_{name}", abs(v[2]) > lim, now, self.vz_hold)
            if dur is not None:
                way = "down" if v[2] > 0.0 else "up"
                return (
                    f"vertical speed: {name} {abs(v[2]):.2f} m/s {way} > {lim} m/s for {dur:.2f} s",
                    CHECK_VZ,
                )
        if self.swing_max is not None:
            q = st.q
            n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
            ang = math.acos(max(-1.0, min(1.0, q[2] / n))) if n > 0.0 else 0.0
            dur = self._held("swing", ang > self.swing_max, now, self.swing_hold)
            if dur is not None:
                return (
                    f"cable swing {math.degrees(ang):.0f} deg > "
                    f"{math.degrees(self.swing_max):.0f} deg for {dur:.2f} s",
                    CHECK_SWING,
                )
        return None

    def _command_checks(self, now: float) -> tuple[str, str] | None:
        """Saturation and tracking error over the commands since :meth:`engage`."""
        t_eng = self._t_engaged
        if self.sat_fraction is not None and t_eng is not None:
            self._prune_sat(now)
            w = self._sat
            n = len(w)
            # A full window since engagement, with commands over at least half of it (not the
            # last few before a pause in the commands).
            if n and now - t_eng >= self.sat_window and w[-1][0] - w[0][0] >= 0.5 * self.sat_window:
                frac = self._n_sat / n
                if frac >= self.sat_fraction:
                    return (
                        f"saturation: {frac:.0%} of the commands over {self.sat_window:g} s "
                        f"clipped at the thrust/tilt limits (>= {self.sat_fraction:.0%})",
                        CHECK_SATURATION,
                    )
        t_high = self._t_err_high
        if t_high is not None and self._t_cmd - t_high >= self.err_hold:
            return (
                f"tracking error {self._err:.2f} m > {self.err_max} m for "
                f"{self._t_cmd - t_high:.2f} s",
                CHECK_TRACKING,
            )
        b = self._blocks
        if self.growth_blocks is not None and len(b) == b.maxlen:
            rising = all(b[k + 1] > b[k] for k in range(len(b) - 1))
            top = max(self.growth_floor, self._engage_peak)
            if rising and b[-1] > top and b[-1] >= self.growth_ratio * b[0]:
                span = self.growth_blocks * self.growth_block
                return (
                    f"tracking error growing: envelope {b[0]:.2f} -> {b[-1]:.2f} m over {span:g} s",
                    CHECK_GROWTH,
                )
        return None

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
        rates = getattr(sp, "body_rates", None)
        if rates is not None:
            if not all(math.isfinite(r) for r in rates):
                rates = None  # a broken feed-forward is dropped, the attitude still flies
                modified = True
            elif max(abs(r) for r in rates) > MAX_FF_RATE:
                k = MAX_FF_RATE / max(abs(r) for r in rates)
                rates = (rates[0] * k, rates[1] * k, rates[2] * k)
                modified = True
        out = SafeSetpoint(
            q, thr, min(sp.thrust_n, self.thrust_max_n), math.degrees(tilt), modified, rates
        )
        self.last_safe = out
        return out


def stopping_distance(v: float, p: float, a: float) -> float:
    """Distance to stop from speed ``v`` >= 0 under a square-root position controller of gain
    ``p`` (1/s) and deceleration limit ``a``: linear (``v/p``) below ``v = a/p``, constant
    deceleration above."""
    if v <= 0.0:
        return 0.0
    if v < a / p:
        return v / p
    return a / (2.0 * p * p) + v * v / (2.0 * a)


def _why_invalid(est: Estimate | None, now: float) -> str:
    if est is None:
        return "no mocap"
    f = est.flags()
    if not f:
        return "mocap stale"
    return f"estimate invalid ({f})"
