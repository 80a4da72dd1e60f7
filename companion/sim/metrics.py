"""Metrics of a run (issue "Core", item 6): RMSE over the full run and over the steady window,
settling time (first time after which the error stays below 0.1 m), peak thrust over the run and
after 0.5 s, max tilt, min cable tension, disturbance-estimate errors against the simulator's truth,
and the set-point chatter (rms of the sent roll / pitch above 2 Hz, companion/sim/chatter.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .chatter import setpoint_chatter
from .offline import SimResult


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def position_error(res: SimResult) -> np.ndarray:
    r = res.record
    return np.linalg.norm(r.p_L - r.p_d, axis=1)


def settling_time(t: np.ndarray, err: np.ndarray, band: float = 0.1) -> float | None:
    """First time after which ``err`` stays below ``band``; None if it never settles."""
    out = np.nonzero(err >= band)[0]
    if out.size == 0:
        return float(t[0]) if t.size else None
    last = out[-1]
    if last + 1 >= t.size:
        return None
    return float(t[last + 1])


def compute_metrics(
    res: SimResult, steady_after: float = 5.0, do_after: float = 3.0
) -> dict[str, Any]:
    r = res.record
    e = position_error(res)
    t = r.t
    steady = t >= steady_after
    peak_all = float(np.max(r.thrust)) if r.thrust.size else math.nan
    late = t >= 0.5
    do_win = t >= do_after
    dF_err = np.linalg.norm(r.dist_F_hat - r.dist_F_true, axis=1)[do_win]
    dM_err = np.linalg.norm(r.dist_M_hat - r.dist_M_true, axis=1)[do_win]
    dF_true = np.linalg.norm(r.dist_F_true, axis=1)[do_win]
    dM_true = np.linalg.norm(r.dist_M_true, axis=1)[do_win]
    dF_err, dM_err = dF_err[np.isfinite(dF_err)], dM_err[np.isfinite(dM_err)]
    rms_F, rms_M = _rms(dF_true[np.isfinite(dF_true)]), _rms(dM_true[np.isfinite(dM_true)])
    st = settling_time(t, e)
    ch = setpoint_chatter(t, r.q_sp, after=steady_after) if r.q_sp.size else {}
    return {
        "controller": res.controller,
        "scenario": res.scenario,
        "rmse_m": _rms(e),
        "rmse_steady_m": _rms(e[steady]),
        "max_error_steady_m": float(np.max(e[steady])) if steady.any() else math.nan,
        "settling_time_s": st,
        "peak_thrust_n": peak_all,
        "peak_thrust_after_0p5s_n": float(np.max(r.thrust[late])) if late.any() else math.nan,
        "max_tilt_deg": float(np.max(r.tilt_deg)) if r.tilt_deg.size else math.nan,
        "min_tension_n": float(res.min_tension_n),
        "slack": bool(res.slack_events > 0 or res.min_tension_n <= 0.0),
        "do_error_force_n": _rms(dF_err),
        "do_error_moment": _rms(dM_err),
        "do_error_force_rel": _rms(dF_err) / rms_F if rms_F > 0 else math.nan,
        "do_error_moment_rel": _rms(dM_err) / rms_M if rms_M > 0 else math.nan,
        "saturated_fraction": float(np.mean(r.saturated)) if r.saturated.size else 0.0,
        # rms of the sent roll / pitch above 2 Hz over the steady window (companion/sim/chatter.py)
        "chatter_roll_deg": ch.get("roll_deg", math.nan),
        "chatter_pitch_deg": ch.get("pitch_deg", math.nan),
        "chatter_deg": ch.get("max_deg", math.nan),
        "diverged": res.diverged,
        "duration_s": float(t[-1] + (t[1] - t[0])) if t.size > 1 else 0.0,
        "wall_time_s": res.wall_time_s,
        "notes": res.notes,
    }
