"""The config's cross-field checks: sensible-but-not-fatal findings over a validated
:class:`~companion.config.Config`, each ``file:line: key: what and why`` (``companion
check-config`` prints them, ``companion run`` logs them, the simulators print the offline ones).

What is checked: the proof's sufficient gain conditions (Theorem 1), thrust limits against the
configured mass, the thrust model against the mass, tilt limits against the supervisor and the
thrust budget, control and forwarding rates against the mocap rate, the autopilot's estimator
rules, and the supervisor's divergence limits against the mission. A finding never rejects a
file: errors are the schema's (companion.config.core, companion.config.runtime).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from . import Config


def _locate(key: str, path: Path | None, lines: dict[str, int] | None) -> str:
    """``file:line: key`` for a warning, like the errors: the line of the key, or of its nearest
    parent that the file sets; ``(default)`` when the value does not come from the file."""
    where = str(path) if path is not None else "<config>"
    parts = key.split(".")
    for i in range(len(parts), 0, -1):
        line = (lines or {}).get(".".join(parts[:i]))
        if line is None:
            continue
        if line == 0:
            return f"--set: {key}"
        return f"{where}:{line}: {key}" + ("" if i == len(parts) else " (default)")
    return f"{where}: {key} (default)"


@dataclass(frozen=True)
class Finding:
    """One ``file:line: key: what and why``; ``kind`` "note" for a deliberate setting's known
    property (not a mistake), ``flight_only`` when it matters for ``companion run`` only."""

    text: str
    kind: str = "warning"
    flight_only: bool = False


def config_warnings(
    cfg: Config, path: Path | None = None, lines: dict[str, int] | None = None
) -> list[str]:
    """The warnings of :func:`config_findings` (notes left out), as text."""
    return [f.text for f in config_findings(cfg, path, lines) if f.kind == "warning"]


def config_findings(
    cfg: Config, path: Path | None = None, lines: dict[str, int] | None = None
) -> list[Finding]:
    """Sensible-but-not-fatal findings, each ``file:line: key: what and why``.

    Checks: the proof's sufficient gain conditions, thrust limits against the configured mass,
    the thrust model against the mass, tilt limits against the supervisor and the thrust budget,
    control and forwarding rates against the mocap rate, the autopilot's estimator rules, and the
    supervisor's divergence limits against the mission.
    """
    out: list[Finding] = []

    def warn(key: str, msg: str, kind: str = "warning", flight_only: bool = False) -> None:
        out.append(Finding(f"{_locate(key, path, lines)}: {msg}", kind, flight_only))

    g = cfg.controller.gains
    conds = {
        "k_p": (g.k_p, 0.5),
        "k_v": (g.k_v, 2.0),
        "k_q": (g.k_q, 2.0),
        "k_omega": (g.k_omega, 1.5),
    }
    if cfg.controller.type != "quad":
        for name, (val, bound) in conds.items():
            if val <= bound:
                warn(
                    f"controller.gains.{name}",
                    f"{val} misses the proof's sufficient condition {name} > {bound} "
                    "(Theorem 1); the loop may still be stable",
                    kind="note",  # the paper's own gains do: a fact, not a mistake
                )
        if g.k_fgamma > 30:
            warn(
                "controller.gains.k_fgamma",
                f"{g.k_fgamma} > 30 interacts with the attitude lag and oscillates in simulation",
            )

    v, lim, tm = cfg.vehicle, cfg.limits, cfg.thrust_model
    weight = (v.quad_mass + v.load_mass) * v.gravity
    if lim.thrust_max <= weight:
        warn(
            "limits.thrust_max",
            f"{lim.thrust_max} N cannot lift the configured mass ({weight:.2f} N = "
            "(vehicle.quad_mass + vehicle.load_mass) g)",
        )
    elif lim.thrust_max < 1.2 * weight:
        warn(
            "limits.thrust_max",
            f"{lim.thrust_max} N leaves less than 20 % above the weight ({weight:.2f} N): "
            "no authority left to climb or to reject a gust",
        )
    if lim.thrust_min >= weight:
        warn(
            "limits.thrust_min",
            f"{lim.thrust_min} N is not below the weight ({weight:.2f} N): the vehicle cannot "
            "descend or hover",
        )
    # Thrust model: the hover point must be the weight, or every set point is off by the ratio.
    if tm.hover_thrust is not None and abs(tm.hover_thrust - weight) > 0.1 * weight:
        warn(
            "thrust_model.hover_thrust",
            f"{tm.hover_thrust} N differs from the configured weight {weight:.2f} N by "
            f"{100 * (tm.hover_thrust / weight - 1):+.0f} %: the throttle at hover would not be "
            "thrust_model.hover_throttle",
            # Set by a vehicle preset it is that vehicle's throttle map point on purpose
            # (ArduPilot's thrust-linearised throttle), not a mistake in this file.
            kind="warning" if "thrust_model.hover_thrust" in (lines or {}) else "note",
        )
    hover_n = tm.hover_thrust or weight
    # hover_throttle None: taken from the autopilot at start, so only the throttle range is known.
    hov = tm.hover_throttle
    top: float | None = None
    if tm.kind == "quadratic":
        if hov is not None:
            at_hover = tm.max_thrust * hov**2
            if abs(at_hover - weight) > 0.15 * weight:
                warn(
                    "thrust_model.max_thrust",
                    f"{tm.max_thrust} N x hover_throttle^2 ({hov}) = {at_hover:.2f} N, not the "
                    f"weight {weight:.2f} N: the quadratic model is inconsistent with the mass",
                )
        top = tm.max_thrust * tm.throttle_max**2
    elif hov is not None:
        top = tm.throttle_max / hov * hover_n
    if hov is not None and not tm.throttle_min < hov < tm.throttle_max:
        warn(
            "thrust_model.hover_throttle",
            f"{hov} is outside [throttle_min {tm.throttle_min}, throttle_max "
            f"{tm.throttle_max}]: hover thrust cannot be commanded",
        )
    if top is not None and top < 0.98 * lim.thrust_max:
        warn(
            "limits.thrust_max",
            f"{lim.thrust_max} N cannot be reached: thrust_model.throttle_max {tm.throttle_max} "
            f"maps to {top:.2f} N, so thrust above that is clipped silently",
        )
    # Telemetry: without a measured attitude companion run refuses to engage.
    ml = cfg.mavlink
    att_rate = ml.message_rates.get("ATTITUDE_QUATERNION")
    if att_rate is None and ml.autopilot == "ardupilot":
        warn(
            "mavlink.message_rates",
            "does not request ATTITUDE_QUATERNION: ArduPilot streams it only when asked "
            "(MAV_CMD_SET_MESSAGE_INTERVAL), so companion run will refuse to engage",
            flight_only=True,
        )
    elif att_rate is not None and att_rate < ml.attitude_min_rate_hz:
        warn(
            "mavlink.message_rates.ATTITUDE_QUATERNION",
            f"{att_rate:g} Hz is below mavlink.attitude_min_rate_hz ({ml.attitude_min_rate_hz:g}"
            " Hz): companion run will refuse to engage",
            flight_only=True,
        )
    # Tilt: beyond the abort threshold a legal command would abort the flight itself.
    sup = cfg.supervisor
    if lim.tilt_max_deg >= sup.tilt_abort_deg:
        warn(
            "limits.tilt_max_deg",
            f"{lim.tilt_max_deg} deg is not below supervisor.tilt_abort_deg "
            f"({sup.tilt_abort_deg} deg): a saturated command would trigger an abort",
            flight_only=True,
        )
    cos_t = math.cos(math.radians(lim.tilt_max_deg))
    if lim.thrust_max * cos_t < weight < lim.thrust_max:
        warn(
            "limits.tilt_max_deg",
            f"{lim.tilt_max_deg} deg: at full tilt thrust_max gives {lim.thrust_max * cos_t:.2f} N "
            f"upwards, less than the weight {weight:.2f} N (the saturation keeps altitude and "
            "gives up tilt first)",
        )

    # Rates: a clock-triggered loop faster than the mocap reuses frames (and the controller then
    # integrates the same measurement several times).
    mc, rt = cfg.mocap, cfg.runtime
    if rt.trigger == "clock" and rt.rate_hz > mc.expected_rate_hz * 1.01:
        warn(
            "runtime.rate_hz",
            f"{rt.rate_hz:g} Hz is above mocap.expected_rate_hz ({mc.expected_rate_hz:g} Hz): "
            f"{rt.rate_hz / mc.expected_rate_hz:.1f} cycles per frame, cycles will reuse frames "
            "(use runtime.trigger: mocap or a lower rate)",
            flight_only=True,
        )
    if sup.mocap_hold_s < 2.0 / mc.expected_rate_hz:
        warn(
            "supervisor.mocap_hold_s",
            f"{sup.mocap_hold_s} s is under two mocap periods at {mc.expected_rate_hz:g} Hz: "
            "every late frame puts the supervisor into hold",
            flight_only=True,
        )
    # Divergence checks against the mission itself: a planned climb at the vertical speed limit
    # would hand back on its own.
    ref, vz = cfg.mission.reference, sup.vz_max_m_s
    if ref.kind == "circle" and ref.climb_rate != 0.0:
        for body in ("vehicle", "load"):
            lim = getattr(vz, body)
            if lim is not None and abs(ref.climb_rate) >= 0.8 * lim:
                warn(
                    f"supervisor.vz_max_m_s.{body}",
                    f"{lim} m/s is within 20 % of the mission's climb rate ({ref.climb_rate} "
                    "m/s): the flight itself would trip the vertical speed check",
                    flight_only=True,
                )
    if sup.saturation_fraction is not None and not cfg.limits.saturate:
        warn(
            "supervisor.saturation_fraction",
            "limits.saturate is false: the controller reports no saturation, only the set-point "
            "gate's clamp counts",
            flight_only=True,
        )
    fw = cfg.forward
    if fw.enabled:
        if fw.rate_hz > mc.expected_rate_hz * 1.01:
            warn(
                "forward.rate_hz",
                f"{fw.rate_hz:g} Hz is above mocap.expected_rate_hz ({mc.expected_rate_hz:g} Hz): "
                "poses are forwarded once per new frame, so the rate will be the mocap rate",
                flight_only=True,
            )
        if cfg.mavlink.autopilot == "px4" and not 30.0 <= fw.rate_hz <= 50.0:
            warn(
                "forward.rate_hz",
                f"{fw.rate_hz:g} Hz: PX4 EKF2 expects external vision at 30-50 Hz",
                flight_only=True,
            )
        if (
            cfg.mavlink.autopilot == "ardupilot"
            and fw.message == "odometry"
            and fw.frame == "local_ned"
        ):
            warn(
                "forward.frame",
                "ArduPilot takes ODOMETRY only with frame LOCAL_FRD / child BODY_FRD: "
                "local_frd will be sent instead of local_ned",
                flight_only=True,
            )
        if rt.dry_run:
            warn(
                "forward.enabled",
                "true, but runtime.dry_run opens no MAVLink: nothing is sent",
                flight_only=True,
            )
    return out
