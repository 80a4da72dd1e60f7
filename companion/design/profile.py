"""``companion design``'s computation: from a resolved config (the vehicle ``sim`` would fly) to the
sections of a designed profile and the text of its header (issue 16, item 2).

Inputs read: ``vehicle.*`` (the nominal masses and cable), ``limits.thrust_max``/``thrust_min``/
``tilt_max_deg`` (what the vehicle may be asked for), ``plant.rigid_body`` (the rotors' full
thrust and lag, the firmware model's attitude response: design/inner.py) or ``plant.identified``,
``plant.delays`` and ``runtime.rate_hz`` (the loop's delays), ``estimator.*`` (its cutoffs),
``thrust_model`` (kept, its hover throttle recomputed for the designed mass on a rigid-body plant).
Gains: design/optimize.py on the linear model of design/linear.py.

Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from companion.config import Config

from .inner import Response, attitude_response, thrust_response
from .linear import Gains, Plant
from .optimize import (
    NOISE_WEIGHT,
    OMEGA_PERF,
    PREVIEW_MAX_S,
    PROOF_BOUNDS,
    Design,
    Margins,
    choose_preview,
    design_gains,
    loop_lag,
)

THRUST_HEADROOM = 1.15  # limits.thrust_max must exceed the weight by this much
TILT_THRUST = 1.1  # at full tilt, thrust_max must still give this much of the weight upwards
TILT_CAP_DEG = 35.0


class DesignError(ValueError):
    """Bad input for a design: the message starts with the key to fix."""


@dataclass
class Designed:
    """The profile's designed sections and the header's lines."""

    sections: dict[str, Any]
    design: Design
    attitude: Response
    thrust: Response
    nominal: Plant
    required: Margins = field(default_factory=Margins)
    header: list[str] = field(default_factory=list)
    hover_check: dict[str, Any] | None = None  # design/check.fly of the kept design
    # controller.reference_preview_s chosen: optimize.choose_preview (linear), then with the
    # offline check design/check.py preview_on_circle
    preview_s: float = 0.0
    circle_error_preview_per_m: float = 0.0  # on the performance plant, with that preview
    preview_linear_s: float = 0.0  # the linear model's choice (optimize.choose_preview)
    # (preview, offline mission-circle steady RMSE) as check.preview_on_circle flew them
    preview_flown: list[tuple[float, float]] = field(default_factory=list)
    # design_profile's delay check: {"latency_s", "circle_m"[, "designed_latency_s"]}
    delay_check: dict[str, float] | None = None


def check_inputs(cfg: Config) -> None:
    """DesignError naming the key when the vehicle cannot be designed for."""
    v, lim = cfg.vehicle, cfg.limits
    if not 0.05 <= v.cable_length <= 5.0:
        raise DesignError(
            f"vehicle.cable_length: {v.cable_length} m is outside the 0.05-5 m a design covers"
        )
    ratio = v.load_mass / v.quad_mass
    if ratio > 1.0:
        raise DesignError(
            f"vehicle.load_mass: {v.load_mass} kg is heavier than the vehicle "
            f"(vehicle.quad_mass {v.quad_mass} kg): the hover linearisation does not hold"
        )
    weight = (v.quad_mass + v.load_mass) * v.gravity
    if lim.thrust_max < THRUST_HEADROOM * weight:
        raise DesignError(
            f"vehicle.load_mass: {v.load_mass} kg is more than the thrust allows: the weight with "
            f"it is {weight:.2f} N and limits.thrust_max {lim.thrust_max} N leaves less than "
            f"{THRUST_HEADROOM - 1:.0%} above it (at most "
            f"{lim.thrust_max / THRUST_HEADROOM / v.gravity - v.quad_mass:.3f} kg of load)"
        )
    if cfg.plant.model == "rigid-body":
        full = 4.0 * cfg.plant.rigid_body.motor_thrust_max
        if full < THRUST_HEADROOM * weight:
            raise DesignError(
                f"plant.rigid_body.motor_thrust_max: 4 x {cfg.plant.rigid_body.motor_thrust_max} "
                f"N cannot lift {weight:.2f} N (vehicle.quad_mass + vehicle.load_mass) with "
                f"{THRUST_HEADROOM - 1:.0%} to spare"
            )


def nominal_plant(cfg: Config, att: Response, thr: Response) -> Plant:
    """The linear model's nominal point for ``cfg``."""
    v, dl = cfg.vehicle, cfg.plant.delays
    h = 1.0 / cfg.runtime.rate_hz
    half_frame = 0.5 / dl.mocap_rate_hz if dl.mocap_rate_hz else 0.0
    half_att = 0.5 / dl.attitude_rate_hz if dl.attitude_rate_hz else 0.0
    return Plant(
        m_Q=v.quad_mass,
        m_L=v.load_mass,
        l=v.cable_length,
        m_Q0=v.quad_mass,
        m_L0=v.load_mass,
        b=1.0,
        w_att=att.bandwidth_rad_s,
        d_att=att.delay_s,
        z_att=att.zeta,
        w_thr=thr.bandwidth_rad_s,
        d_thr=thr.delay_s,
        # One control period: the zero-order hold's half plus the sample's age.
        d_meas=dl.mocap_latency_s + half_frame + h,
        d_tel=dl.attitude_delay_s + half_att + h,
        d_sp=dl.setpoint_delay_s,
        w_v=2.0 * math.pi * cfg.estimator.velocity_cutoff_hz,
        w_c=2.0 * math.pi * cfg.estimator.cable_rate_cutoff_hz,
        jerk_ff=True,  # the profile turns controller.reference_jerk_ff on
    )


# The observers a designed profile writes (controller.observer): k_d1, k_d2, boundary layer.
OBSERVER = (6.0, 8.0, 0.02)


def body_drag(cfg: Config) -> float:
    """The vehicle's linear body drag, N/(m/s): ``plant.rigid_body.body_drag`` on a rigid-body
    plant (px4-sih: SIH_KDV), else 0 (not known)."""
    return cfg.plant.rigid_body.body_drag if cfg.plant.model == "rigid-body" else 0.0


def performance_plant(cfg: Config, nominal: Plant) -> Plant:
    """The nominal point as the circle sees it, for the preview only: with the vehicle's body
    drag (:func:`body_drag`, which the margins' model leaves out) and the profile's drag
    feed-forward (``controller.drag_ff``, the same coefficient). On px4-sih it predicted the
    offline circle at previews 0 / 0.1 / 0.2 s as 0.110 / 0.079 / 0.050 m (flown 0.116 / 0.085 /
    0.058 m) at 1.0 m / 0.15, 0.108 / 0.085 / 0.071 m (flown 0.124 / 0.110 / 0.105 m) at 0.3 m /
    0.05 (docs/preview.md)."""
    from dataclasses import replace

    c = body_drag(cfg)
    return replace(nominal, drag=c, drag_ff=c)


def autopilot_of(cfg: Config) -> str:
    """The firmware behind the inner loop: ``plant.inner_loop`` when it names one, else the
    MAVLink link's ``mavlink.autopilot`` (an identified loop)."""
    il = cfg.plant.inner_loop
    return il if il in ("px4", "ardupilot") else cfg.mavlink.autopilot


# Behind PX4 (thrust_gain_section): b_hat's floor at the hover share the preflight still accepts
# (THRUST_HEADROOM, companion.runtime.preflight.HOVER_SHARE_MAX), and its learning gate that far
# above it again less PX4_GATE_HEADROOM: a vehicle hovering at the floor flies the circle
# 1-5 % above its hover thrust, and learns there.
PX4_OBSERVER_HEADROOM = THRUST_HEADROOM - 1.0
PX4_GATE_HEADROOM = 0.05


def thrust_gain_section(cfg: Config) -> dict[str, Any]:
    """``controller.thrust_gain`` of a designed profile: the observer estimate, loop 4 scaled by
    it, applied to the feedback too (``full``: the loop gain ``b m_A0 / m_A`` the gains were
    designed for is restored, the weaker rotors' slower attitude loop is the robust set's
    inner-loop bandwidth at -30 %).

    Behind PX4, whose hover throttle the companion cannot read (MPC_THR_HOVER is the user's, not
    the hover-thrust estimator's: ``b_hat`` starts at 1 and learns the whole thrust error in
    flight), ``b_hat`` may also fall to the preflight's bound (:data:`PX4_OBSERVER_HEADROOM`) and
    learns up to :data:`PX4_GATE_HEADROOM` below ``limits.thrust_max``. Measured on px4-sih's
    mission-circle draws of the Monte Carlo needing 82-87 % of the limit to hover (thrust gain
    0.70-0.74): 0.23-0.31 m with ``no-boost`` and the default headroom 0.2 (``b_hat`` held near
    1 by the gate, or the feedback at 0.7 of the designed gain), 0.07-0.08 m with these
    (docs/design.md "Monte Carlo"). The ArduPilot profiles keep the defaults (their Monte Carlo
    had no failure among feasible draws)."""
    if autopilot_of(cfg) == "ardupilot":
        return {
            "enabled": True,
            "method": "observer",
            "scale_loop4": True,
            "observer_feedback": "full",
        }
    return {
        "enabled": True,
        "method": "observer",
        "scale_loop4": True,
        "observer_feedback": "full",
        "observer_headroom": _r(PX4_OBSERVER_HEADROOM),
        "observer_gate_headroom": PX4_GATE_HEADROOM,
    }


# controller.drag_ff_thrust_share of a designed profile: the thrust-gain estimate's error split
# evenly between the rotors and the mass for the drag feed-forward (the Monte Carlo draws both
# at +-30 %, and b_hat = k_T m_A0 / m_A cannot tell them apart).
DRAG_THRUST_SHARE = 0.5


def _r(x: float, n: int = 3) -> float:
    return float(round(x, n))


# After a failed nonlinear hover check the design is redone, in turn until one passes, with
# (factor on the noise cost, factor on the observers' k_d2), then with the damping and robust
# decay asked for scaled by RETRY_SCALES; the best hover wins. A short cable's hover
# is limited by the mocap noise on its cable angle and by the observers' lag on a slowly varying
# force (px4-sih, 0.05 kg on 0.3 m: 0.052 m with the margins x1, 0.080 / 0.203 m with x2 / x4,
# 0.039 m with this; docs/design.md "Short cables: noise and observer lag").
RETRY_NOISE = ((16.0, 2.0),)
RETRY_SCALES = (2.0, 4.0)
# The delay check: the circle flown at the design's mocap latency plus DELAY_ROOM_S (a 10 ms
# design must hold 40 ms, issue 16) must stay under DELAY_OK_M (the grid's 0.10 m less margin).
# The linear margins do not see it: they leave the observers out (x500-px4, 0.08 kg on 0.8 m:
# decay 0.56 -> 0.68 1/s from +0 to +40 ms, while the circle went 0.019 -> 0.104 m).
DELAY_ROOM_S = 0.03
DELAY_OK_M = 0.08
# The check passes a hover at most HOVER_OK_M (the grid's bound 0.05 m, less 0.01 m of margin)
# and at most HOVER_VS_QUAD_M above the quad baseline's on the same file (the grid's 0.01 m, less
# half of it).
HOVER_OK_M = 0.04
HOVER_VS_QUAD_M = 0.005
# The reference jerk fed forward is clamped at this multiple of the designed circle's (0.8 m at
# OMEGA_PERF: 1.56 m/s^3), so the circle keeps all of it while an engage blend's larger jerk
# (the 3 m hover move in 3 s: 6.6 m/s^3) is not fed forward in full: in full it drove 1.5 m
# cables to the tilt limit and their hover to 0.08-0.18 m (docs/design.md "Hover at 1.5 m").
CIRCLE_RADIUS_M = 0.8
JERK_FF_ROOM = 2.0
JERK_FF_MAX = JERK_FF_ROOM * CIRCLE_RADIUS_M * OMEGA_PERF**3


def apply_sections(cfg: Config, sections: dict[str, Any]) -> Config:
    """``cfg`` with the designed ``sections`` merged over it (in memory)."""
    from companion.config import deep_merge, validate

    return validate(deep_merge(cfg.model_dump(), sections))


def design_profile(cfg: Config, seed: int = 0, check: bool = True) -> Designed:
    """Design the gains and limits for the vehicle of ``cfg``; DesignError on bad input. With
    ``check``, the design is flown in the offline simulator (design/check.py):

    - its hover: above :data:`HOVER_OK_M` (or diverged) the design is redone with a heavier
      noise cost and faster observers (:data:`RETRY_NOISE`), then with stricter margins
      (:data:`RETRY_SCALES`), until one passes; the best hover is kept;
    - its circle at the mocap latency plus :data:`DELAY_ROOM_S`: above :data:`DELAY_OK_M` the
      design is redone for the latency plus half of that room, and the one whose worse circle
      (at the latency and at the latency plus the room) is smaller is kept."""
    if not check:
        return _design_once(cfg, seed, Margins())
    out = _design_checked(cfg, seed)
    return _delay_checked(cfg, seed, out)


def _design_checked(cfg: Config, seed: int) -> Designed:
    """The design with its hover check and the preview chosen on the circle."""
    from .check import fly

    best: tuple[float, Designed] | None = None
    tried: list[str] = []
    quad = math.inf
    # The noise retry first: wherever a retry ran in the grid it gave the best hover, and
    # stricter margins the worst (px4-sih 0.4 m / 0.05: x1 0.040, noise 0.030, x2 0.064, x4
    # 0.370 m), so a passing noise retry saves two designs and their hovers.
    attempts = [("margins x1", Margins(), 1.0)]
    attempts += [
        (
            f"noise cost x{w:g}, observer k_d2 x{kd:g}",
            replace(Margins(), noise_weight=NOISE_WEIGHT * w),
            kd,
        )
        for w, kd in RETRY_NOISE
    ]
    attempts += [(f"margins x{k:g}", Margins().scaled(k), 1.0) for k in RETRY_SCALES]
    for label, required, kd in attempts:
        r = _design_once(cfg, seed, required)
        if kd != 1.0:
            r.sections["controller"]["observer"]["k_d2"] = _r(OBSERVER[1] * kd)
        flown = apply_sections(cfg, r.sections)
        if best is None:
            # The baseline flies the designed file too, but none of the gains a retry changes.
            q = fly(flown, "hover", controller="quad")
            quad = math.inf if q["diverged"] else q["rmse_steady_m"]
        h = fly(flown, "hover")
        r.hover_check = h
        e = math.inf if h["diverged"] else h["rmse_steady_m"]
        tried.append(f"{label}: hover {e:.3f} m")
        if best is None or e < best[0]:
            best = (e, r)
        if e <= HOVER_OK_M and e <= quad + HOVER_VS_QUAD_M:
            break
    assert best is not None
    out = best[1]
    out.header.append(
        f"Nonlinear hover check (offline sim; pass: <= {HOVER_OK_M:g} m and <= the quad "
        f"baseline's {quad:.3f} m + {HOVER_VS_QUAD_M:g} m)"
        + (", per attempt, the best kept: " if len(tried) > 1 else ": ")
        + "; ".join(tried)
    )
    _preview_on_circle(cfg, out)
    return out


def _circle_at(cfg: Config, sections: dict[str, Any], latency: float) -> float:
    """Steady RMSE of the offline mission-circle of ``sections`` flown at mocap ``latency``."""
    from .check import fly

    c = apply_sections(cfg, sections)
    c.plant.delays.mocap_latency_s = latency
    m = fly(c, "mission-circle")
    return math.inf if m["diverged"] else float(m["rmse_steady_m"])


def _delay_checked(cfg: Config, seed: int, out: Designed) -> Designed:
    """The delay check of :func:`design_profile` on ``out``: ``out``, or its redesign for a
    longer latency when that flies the circle better over both latencies."""
    from .check import fly

    lat = cfg.plant.delays.mocap_latency_s
    late = lat + DELAY_ROOM_S
    e_late = _circle_at(cfg, out.sections, late)
    out.delay_check = {"latency_s": late, "circle_m": e_late}
    line = (
        f"Delay check (offline mission-circle at the mocap latency + {DELAY_ROOM_S * 1e3:.0f} ms, "
        f"{late * 1e3:.0f} ms; pass: <= {DELAY_OK_M:g} m): {e_late:.3f} m"
    )
    if e_late <= DELAY_OK_M:
        out.header.append(line)
        return out
    mid_lat = lat + 0.5 * DELAY_ROOM_S
    mid = cfg.model_copy(deep=True)
    mid.plant.delays.mocap_latency_s = mid_lat
    alt = _design_checked(mid, seed)
    # The preview choice flew this very file at this latency (the written preview among them).
    e_now = dict(out.preview_flown).get(out.preview_s)
    if e_now is None:
        e_now = _circle_at(cfg, out.sections, lat)
    a_now, a_late = _circle_at(cfg, alt.sections, lat), _circle_at(cfg, alt.sections, late)
    h = fly(apply_sections(cfg, alt.sections), "hover")
    a_hover = math.inf if h["diverged"] else h["rmse_steady_m"]
    o_hover = out.hover_check["rmse_steady_m"] if out.hover_check else math.inf
    line += (
        f"; redesigned for {mid_lat * 1e3:.0f} ms: circle {a_now:.3f} m at {lat * 1e3:.0f} ms and "
        f"{a_late:.3f} m at {late * 1e3:.0f} ms, hover {a_hover:.3f} m (the design for "
        f"{lat * 1e3:.0f} ms: {e_now:.3f} / {e_late:.3f} m, hover {o_hover:.3f} m)"
    )
    if max(a_now, a_late) < max(e_now, e_late) and a_hover <= max(HOVER_OK_M, o_hover):
        alt.hover_check = h  # at the latency the profile is for, not the one it was designed at
        alt.delay_check = {"latency_s": late, "circle_m": a_late, "designed_latency_s": mid_lat}
        alt.header.append(line + f"; the redesign for {mid_lat * 1e3:.0f} ms is written")
        return alt
    out.header.append(line + f"; the design for {lat * 1e3:.0f} ms is kept")
    return out


def _preview_on_circle(cfg: Config, out: Designed) -> None:
    """Replace the linear model's preview of ``out`` by the one the offline circle flies best
    (design/check.py ``preview_on_circle``), re-fly the hover with it, and say so in the header."""
    from .check import fly, preview_on_circle

    tau_lin = out.preview_s
    if tau_lin <= 0.0:
        return
    tau_max = min(PREVIEW_MAX_S, loop_lag(performance_plant(cfg, out.nominal)))
    tau, flown = preview_on_circle(apply_sections(cfg, out.sections), tau_lin, tau_max, OMEGA_PERF)
    out.sections["controller"]["reference_preview_s"] = tau
    out.preview_s, out.preview_flown = tau, flown
    line = (
        "Reference preview on the offline mission-circle (the linear model leaves the observers "
        "out): " + ", ".join(f"{t:.3f} s {e:.3f} m" for t, e in flown) + f"; written: {tau:.3f} s"
    )
    if abs(tau - tau_lin) > 1e-9:
        h = fly(apply_sections(cfg, out.sections), "hover")
        out.hover_check = h
        line += f", hover with it {h['rmse_steady_m']:.3f} m" + (
            " DIVERGED" if h["diverged"] else ""
        )
    out.header.append(line)


def _design_once(cfg: Config, seed: int, required: Margins) -> Designed:
    check_inputs(cfg)
    v, lim = cfg.vehicle, cfg.limits
    att, thr = attitude_response(cfg), thrust_response(cfg)
    nominal = nominal_plant(cfg, att, thr)
    d = design_gains(nominal, seed=seed, required=required)
    g: Gains = d.gains
    tau, err_tau = choose_preview(g, performance_plant(cfg, nominal))
    weight = (v.quad_mass + v.load_mass) * v.gravity
    cos_t = min(TILT_THRUST * weight / lim.thrust_max, 1.0)
    tilt = min(lim.tilt_max_deg, TILT_CAP_DEG, math.degrees(math.acos(cos_t)))
    tm: dict[str, Any] = {}
    if cfg.plant.model == "rigid-body" and cfg.thrust_model.hover_throttle is not None:
        # The rotors' full thrust is the throttle map's scale (both firmwares' normalised thrust
        # is linear in newtons on these plants): the hover point of the designed mass.
        tm["hover_throttle"] = _r(weight / (4.0 * cfg.plant.rigid_body.motor_thrust_max), 4)
        tm["hover_thrust"] = None
    sections: dict[str, Any] = {
        "vehicle": {
            "quad_mass": v.quad_mass,
            "load_mass": v.load_mass,
            "cable_length": v.cable_length,
            "gravity": v.gravity,
        },
        "controller": {
            "type": "proposed",
            "gains": {
                "k_p": _r(g.k_p),
                "k_v": _r(g.k_v),
                "k_q": _r(g.k_q),
                "k_omega": _r(g.k_omega),
                "k_f": _r(g.k_f),
                "k_fgamma": _r(g.k_fgamma),
            },
            "observer": {
                "enabled": True,
                "k_d1": OBSERVER[0],
                "k_d2": OBSERVER[1],
                "variant": "boundary-layer",
                "boundary_layer": OBSERVER[2],
                # The disturbance a 30 % thrust or mass error makes, with room.
                "max_force": _r(max(5.0, 0.35 * weight), 2),
            },
            "init": "input",
            "project_thrust": True,
            "attitude_lead": _r(g.lead),
            # The circle's cable direction without the command filter's 1/K_f lag: 0.22 -> 0.16 m
            # on px4-sih's mission-circle with the same gains (docs/design.md).
            "reference_jerk_ff": True,
            "reference_jerk_ff_max": _r(JERK_FF_MAX, 2),
            # The feed-forward ahead of the inner loop's lag and the delays (docs/design.md
            # "Reference preview"): chosen on the nominal circle, free w.r.t. the margins.
            "reference_preview_s": _r(tau),
            # The body drag at the reference velocity, fed forward (and known to the observers):
            # px4-sih 0.3 m / 0.05 0.227 -> 0.124 m on mission-circle (docs/preview.md).
            "drag_ff": body_drag(cfg),
            # The drag is a force: fed forward in newtons / k_T, k_T taken as b_hat ** 0.5 (b_hat
            # cannot tell a thrust error from a mass error; the even split). b_hat as all thrust
            # gave a light vehicle m_A / m_A0 of its drag: px4-sih's light draws were the Monte
            # Carlo's tail (docs/design.md "Light vehicles (run 166)").
            "drag_ff_thrust_share": DRAG_THRUST_SHARE,
            "cable_length_filter_hz": 1.0,
            # The thrust-gain observer (docs/thrust_and_engage.md): a +-30 % thrust or mass error
            # would otherwise change the designed loop gain b m_A0/m_A the margins are for.
            "thrust_gain": thrust_gain_section(cfg),
            "anti_windup": {"max_approach_speed": 1.0, "saturate_targets": True},
        },
        "limits": {
            "thrust_max": lim.thrust_max,
            "thrust_min": lim.thrust_min,
            "tilt_max_deg": _r(tilt, 1),
            "saturate": True,
        },
        "estimator": {
            "velocity_cutoff_hz": cfg.estimator.velocity_cutoff_hz,
            "cable_rate_cutoff_hz": cfg.estimator.cable_rate_cutoff_hz,
        },
    }
    if tm:
        sections["thrust_model"] = tm
    out = Designed(sections, d, att, thr, nominal, required=required)
    out.preview_s, out.circle_error_preview_per_m = _r(tau), err_tau
    out.preview_linear_s = out.preview_s
    out.header = header_lines(cfg, out)
    return out


def header_lines(cfg: Config, r: Designed) -> list[str]:
    """The comment header: inputs, method, margins, the proof's conditions."""
    d, n, g = r.design, r.nominal, r.design.gains
    v = cfg.vehicle
    att = r.attitude
    order = (
        f"second order, natural frequency {att.bandwidth_rad_s:.2f} rad/s, damping {att.zeta:.2f}"
        if att.zeta is not None
        else f"first order, bandwidth {att.bandwidth_rad_s:.2f} rad/s"
    )
    lines = [
        "Inputs:",
        f"  vehicle: m_Q {v.quad_mass} kg, m_L {v.load_mass} kg (m_L/m_Q "
        f"{v.load_mass / v.quad_mass:.3f}), cable {v.cable_length} m",
        f"  thrust: limits.thrust_max {cfg.limits.thrust_max} N "
        f"({cfg.limits.thrust_max / ((v.quad_mass + v.load_mass) * v.gravity):.2f} x weight)",
        f"  inner loop ({cfg.plant.inner_loop}, {att.source}): {order}, delay "
        f"{att.delay_s * 1e3:.1f} ms"
        + (f" (fit rms {att.fit_rms:.3f} of the step)" if att.fit_rms else ""),
        f"  thrust response ({r.thrust.source}): {r.thrust.bandwidth_rad_s:.1f} rad/s, delay "
        f"{r.thrust.delay_s * 1e3:.1f} ms",
        f"  delays: mocap path {n.d_meas * 1e3:.1f} ms (latency + half a frame + one "
        f"{1e3 / cfg.runtime.rate_hz:.0f} ms control period), attitude telemetry "
        f"{n.d_tel * 1e3:.1f} ms, set point {n.d_sp * 1e3:.1f} ms",
        "Method (companion/design/, docs/design.md): the hover linearisation of loops 1-4 with",
        "  the estimator's filters, the attitude lead, the inner loop above and second-order Pade",
        "  delays (horizontal and vertical axes; observers not modelled); gains minimise the",
        "  predicted error on a 0.8 m circle at 1 m/s (reference jerk fed forward; clamped at "
        f"{JERK_FF_MAX:.2f} m/s^3 in flight) subject to",
        f"  margins: nominal decay >= {r.required.sigma_nominal:g} 1/s,",
        f"  damping >= {r.required.zeta_nominal:g}; each of m_Q, m_L, cable, thrust gain, "
        "inner-loop bandwidth at +-30 % alone",
        f"  and the nominal point at 2x every delay: decay >= {r.required.sigma_robust:g} 1/s, "
        f"damping >= {r.required.zeta_robust:g}.",
        f"  Predicted circle RMSE: {0.8 * d.circle_error_per_m:.3f} m; margins "
        + ("met" if d.meets else "NOT all met"),
        f"  Reference preview (controller.reference_preview_s, a feed-forward: the margins are "
        f"the same): {r.preview_s:.3f} s, the linear model's choice on the nominal circle with the body drag "
        f"({body_drag(cfg):g} N/(m/s), fed forward: controller.drag_ff) modelled: "
        f"{0.8 * r.circle_error_preview_per_m:.3f} m predicted",
        "Margins achieved (decay rate = -max Re(lambda), 1/s; damping = least zeta):",
        f"  nominal: decay {d.sigma_nominal:.3f}, damping {d.zeta_nominal:.3f}",
        f"  worst of the robust set: decay {d.sigma_robust:.3f}",
        "  (the full box, all 32 corners of the five errors at once, is reported, not required:)",
        f"  worst of the 32 corners, nominal delays: decay {d.sigma_corners:.3f}, damping "
        f"{d.zeta_corners:.3f}",
        f"  worst of the 32 corners, 2x delays: decay {d.sigma_corners_2x:.3f}, damping "
        f"{d.zeta_corners_2x:.3f}",
        f"  worst corner: {d.worst_corner}",
        f"  delay margin at the nominal point: stable up to {d.delay_margin:.2f} x every delay",
        f"  thrust gain at the nominal point: stable for {d.thrust_gain_range[0]:.2f}-"
        f"{d.thrust_gain_range[1]:.2f} x nominal",
    ]
    misses = [k for k, b in PROOF_BOUNDS.items() if getattr(g, k) <= b]
    if misses:
        lines.append(
            "Proof's sufficient conditions (k_p > 0.5, k_v > 2, k_q > 2, k_omega > 1.5): NOT met "
            f"by {', '.join(misses)}"
        )
        lines += [f"  {x}" for x in d.notes]
    else:
        lines.append(
            "Proof's sufficient conditions (k_p > 0.5, k_v > 2, k_q > 2, k_omega > 1.5): met"
        )
    if d.sigma_corners <= 0.0 or d.sigma_corners_2x <= 0.0:
        lines.append(
            "Not every corner of the full box is stable in the linear model (see above): the "
            "loop gain b m_A0/m_A spans 0.54-1.86 there"
        )
    return lines
