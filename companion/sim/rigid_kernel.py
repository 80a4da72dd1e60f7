"""Rigid-body plant + PX4 or ArduPilot inner loop as one plain-float kernel over N runs (issue 17).

The step of :class:`companion.model.airframe.Airframe` with ``plant.model: rigid-body`` and
``plant.inner_loop: px4`` (SIH lockstep, ideal sensors): PX4InnerLoop.update
(companion/model/inner_loop/px4.py: gyro low-pass, D-term filter, rate PID with anti-windup,
normalised pseudo-inverse allocation with sequential desaturation, THR_MDL_FAC, attitude P loop),
or ``ardupilot``: ArduPilotInnerLoop.update (companion/model/inner_loop/ardupilot.py: AC_PID rate
loop, AP_MotorsMatrix mixer with slew, input shaping and the quaternion attitude loop, angle
boost, hover learning); then RigidBodyPlant.step (companion/model/rigid_body.py: rotor lag,
rotation, taut model (9)-(13) by the midpoint rule). Each run is one row of a state array and
one row of a parameter array; the same arithmetic, in the same order, as the scalar classes, so
per run the result is theirs (checked in tests/test_sim_batched_rigid.py). ArduPilot's
plain-float functions (and geometry's quaternion products) are compiled from their own source
(``register_jitable`` below); the state-keeping methods of both inner loops are copied onto the
row.

One body for both engines: every function is plain Python on floats and 1-D float arrays. With
numba installed (the ``fast`` extra) :func:`kernel` compiles them in nopython mode
(``cache=True``: the machine code is kept in numba's cache, ``__pycache__`` beside this file or
``NUMBA_CACHE_DIR``; numba keys it on this file only, so :func:`_jit_cached` also drops it when
the source of ardupilot.py or geometry.py, compiled in from there, changed) and :func:`step_batch` loops over the runs in machine code; without numba the same
functions run as Python (slow, for checking only).

The autopilot's IMU noise of ``plant.delays`` (companion/model/sensing.py ImuSensing: the
attitude-estimate error and the gyro noise) runs here too, its plain-float parts compiled from
sensing.py; the inner loop flies on the measured body (``S_MATT`` / ``S_MRATES``), the normals
come from each run's own streams (:func:`noise_normals`). The set point may change between truth
steps (``tq`` per sub-step: the set-point delay line), and the state after each truth step can be
kept (``rec``: the delay lines' captures, companion/sim/batched_lockstep.py). Delta_q without
turbulence is computed here (disturbances.delta_q, :func:`pack_quad_force`).

Not covered (the caller must use the scalar engine): the slack (two-body) phase (a run whose
tension goes negative is flagged), payload change, battery sag within a step, body-rate
feed-forward in the set point (``body_rates``), ``sih=False``, floor contact. Pure: no I/O.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion import geometry
from companion.model import disturbances as di
from companion.model import sensing as sn
from companion.model.inner_loop import ardupilot as ap

try:  # the ``fast`` extra: the same functions, also callable from compiled code
    from numba.extending import register_jitable as _jitable
except ImportError:  # pragma: no cover - without numba the bodies only run as Python

    def _jitable(f: Callable[..., Any]) -> Callable[..., Any]:
        return f


# ArduPilot's plain-float functions (companion/model/inner_loop/ardupilot.py, and the quaternion
# products of companion/geometry.py they call) are compiled from their own source, not copied.
for _f in (
    geometry.quat_mul,
    geometry.quat_conj,
    ap.wrap_pi,
    ap.sqrt_controller,
    ap.input_shaping_angle,
    ap.lowpass_alpha,
    ap.throttle_boosted,
    ap.thrust_to_actuator,
    ap._qnorm,
    ap._qrot,
    ap._q_axis_angle,
    ap._q_from_rotvec,
    ap.thrust_vector_rotation_angles,
    ap.ang_vel_limit,
    sn.gauss_markov_coeffs,
    sn.lowpass_alpha,
    sn._small_rotation,
    di.delta_q,
):
    _jitable(_f)
AP_TEA = ap.THRUST_ERROR_ANGLE
AP_HOVER_LO, AP_HOVER_HI = ap.THST_HOVER_RANGE
AP_MIX_LO, AP_MIX_HI = ap.THR_MIX_LIMIT
AP_HOVER_TC = ap.THST_HOVER_TC
AP_LEVEL = math.radians(5.0)  # _update_throttle_hover's level test, as Python computes it

FLT_EPSILON = 1.1920929e-07
I_FACTOR_RATE = math.radians(400.0)
MINIMUM_YAW_MARGIN = 0.15
STATUS_INTERVAL = 0.005
DESAT_MIN = 0.2

# ---- state row (S) ----
S_X = 0  # 15: p_L, v_L, q, omega, -b3
S_ATT = 15  # 4
S_RATES = 19  # 3
S_N = 22  # 4 motor speeds
S_T = 26  # plant time
S_TL = 27  # tension
S_MINTL = 28
S_FEXT = 29  # 3
S_ACC = 32  # 6
S_THRUST = 38  # plant thrust (N)
# PX4
S_PACC = 39
S_PT = 40
S_OUT = 41  # 4
S_RSP = 45  # 3 rates_sp
S_PTHR = 48  # px4 thrust
S_D1 = 49  # 3
S_D2 = 52
S_PREV = 55
S_ACD = 58
S_INTEG = 61
S_SATP = 64
S_SATN = 67
S_YAWTQ = 70
S_UNAL = 71  # 3
S_LPUB = 74
S_LRATE = 75
S_LATT = 76
S_LSTAT = 77
S_FIRST = 78
S_SLACK = 79  # 1: went slack (the scalar engine must take over)
S_FRESH = 80  # 1 until the first update (PX4InnerLoop's first-call branches)
# ArduPilot (ArduPilotInnerLoop, its ACPID x 3 and MotorsMatrix)
A_STARTED, A_ACC, A_OUT, A_CYC, A_HASMSG, A_LASTQ = 81, 82, 83, 87, 88, 89  # out 4, last q 4
A_ATTD, A_AVD, A_ATTT, A_AVT, A_AVB = 93, 97, 100, 104, 107  # quats 4, vectors 3
A_THANG, A_THERR, A_FFS, A_MIX = 110, 111, 112, 113
A_PID = 114  # 3 x 9: target, error, derivative, target_derivative, integrator, reset, ff, P, D
M_RIN, M_PIN, M_YIN, M_RFF, M_PFF, M_YFF = 141, 142, 143, 144, 145, 146
M_THRIN, M_THRF, M_AVGMAX, M_HOVER = 147, 148, 149, 150
M_LIM = 151  # 5: roll, pitch, yaw, throttle lower, throttle upper
M_TOUT, M_ACT, M_THROUT = 156, 160, 164  # 4, 4, 1
# What the inner loop measures of the body (the truth, or through plant.delays' IMU noise:
# companion/model/sensing.py ImuSensing.body) and the noise processes' state.
S_MATT, S_MRATES, S_AERR, S_GY = 165, 169, 172, 175  # 4, 3, 3, 3
S_SIZE = 178
# One truth step's record (step_one's ``rec``): the state rows, the attitude, the estimate error.
R_X, R_ATT, R_AERR, R_SIZE = 0, 15, 19, 22

# ---- parameter row (P) ----
P_MQ, P_ML, P_L, P_G, P_KD, P_CD = 0, 1, 2, 3, 4, 5
P_J = 6  # 3
P_TMAX = 9
P_ARMS = 10  # 4 x 3
P_CW = 22
P_MTAU = 23
P_SPMIN, P_SPMAX, P_EXPO, P_KSCALE = 24, 25, 26, 27
P_LPF = 28  # 5
P_ALPHA = 33
P_PUBI = 34
P_ATTI = 35
P_SDT = 36
P_KP, P_KI, P_KDR, P_KFF, P_LIM = 37, 40, 43, 46, 49  # 3 each
P_YAWTAU = 52
P_AGAIN = 53  # 3
P_YAWW = 56
P_RLIM = 57  # 3
P_MIX = 60  # 4 columns (roll, pitch, yaw, thrust-z) x 4 rotors
P_EFF = 76  # 3 x 4
P_SCALE = 88  # 3
P_AIRMODE = 91
P_THRFAC = 92
P_MINTL = 93  # plant.min_tension threshold of the slack switch
P_SLACKM = 94  # slack_model on
P_INNER = 95  # 0 PX4, 1 ArduPilot
# ArduPilot
Q_DT = 96
Q_PID = 97  # 3 x 10: kp, ki, kd, kff, kimax, flt_t, flt_e, flt_d, kpdmax, kdff
Q_ACCMAX, Q_RATEMAX, Q_ANGP, Q_CTRLACC = 127, 130, 133, 136  # 3 each
Q_HEMAX, Q_FFEN, Q_INTC, Q_BOOST, Q_LEARN, Q_LOOPRATE, Q_COMP = 139, 140, 141, 142, 143, 144, 145
Q_FAC = 146  # 4 x (roll, pitch, yaw)
Q_THRFILT, Q_SLEWUP, Q_SLEWDN, Q_EXPO, Q_SPMIN, Q_SPMAX = 158, 159, 160, 161, 162, 163
Q_YAWHR, Q_MIXMAX, Q_HOVEREVERY = 164, 165, 166
# plant.delays' IMU noise (ImuSensing): on, attitude-error rms (rad) and time constant, gyro
# noise on, its std per axis, its low-pass RC (< 0: unfiltered)
P_NSENS, P_ASIG, P_ATAU, P_GON, P_GSIG, P_GRC = 167, 168, 169, 170, 171, 174
# Delta_q computed in the kernel (disturbances.delta_q; 0: the caller's ``dq``): on, const,
# amp, freq, phase, step (3 each), step time, ramp
P_QF, P_QC, P_QA, P_QW, P_QPH, P_QSTEP, P_QTS, P_QRAMP = 175, 176, 179, 182, 185, 188, 191, 192
P_SIZE = 193


@_jitable
def _canonical_sign(w: float, x: float, y: float, z: float) -> float:
    if abs(w) > FLT_EPSILON:
        return 1.0 if w > 0.0 else -1.0
    if abs(x) > FLT_EPSILON:
        return 1.0 if x > 0.0 else -1.0
    if abs(y) > FLT_EPSILON:
        return 1.0 if y > 0.0 else -1.0
    if abs(z) > FLT_EPSILON:
        return 1.0 if z > 0.0 else -1.0
    return 1.0


@_jitable
def _clamp(v: float, lo: float, hi: float) -> float:
    return min(max(v, lo), hi)


@_jitable
def _att_loop(S: np.ndarray, P: np.ndarray, tq: np.ndarray) -> None:
    """px4.attitude_rate_setpoint without the yaw-rate feed-forward, into rates_sp."""
    w, x, y, z = S[S_MATT], S[S_MATT + 1], S[S_MATT + 2], S[S_MATT + 3]
    a, b, c, d = tq[0], tq[1], tq[2], tq[3]
    n = math.sqrt(a * a + b * b + c * c + d * d)
    a, b, c, d = a / n, b / n, c / n, d / n
    ex, ey, ez = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z
    fx, fy, fz = 2.0 * (b * d + a * c), 2.0 * (c * d - a * b), a * a - b * b - c * c + d * d
    cx, cy, cz = ey * fz - ez * fy, ez * fx - ex * fz, ex * fy - ey * fx
    dt = ex * fx + ey * fy + ez * fz
    if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dt < 0.0:
        ax, ay, az = abs(ex), abs(ey), abs(ez)
        if ax < ay:
            if ax < az:
                px, py, pz = 1.0, 0.0, 0.0
            else:
                px, py, pz = 0.0, 0.0, 1.0
        else:
            if ay < az:
                px, py, pz = 0.0, 1.0, 0.0
            else:
                px, py, pz = 0.0, 0.0, 1.0
        rw = 0.0
        rx, ry, rz = ey * pz - ez * py, ez * px - ex * pz, ex * py - ey * px
    else:
        rw = dt + math.sqrt((ex * ex + ey * ey + ez * ez) * (fx * fx + fy * fy + fz * fz))
        rx, ry, rz = cx, cy, cz
    n = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    rw, rx, ry, rz = rw / n, rx / n, ry / n, rz / n
    if abs(rx) > 1.0 - 1e-5 or abs(ry) > 1.0 - 1e-5:
        rw, rx, ry, rz = a, b, c, d
    else:
        rw, rx, ry, rz = (
            rw * w - rx * x - ry * y - rz * z,
            rw * x + rx * w + ry * z - rz * y,
            rw * y - rx * z + ry * w + rz * x,
            rw * z + rx * y - ry * x + rz * w,
        )
    yw_ = rw * a + rx * b + ry * c + rz * d
    yz_ = rw * d - rx * c + ry * b - rz * a
    yx_ = rw * b - rx * a - ry * d + rz * c
    yy_ = rw * c + rx * d - ry * a - rz * b
    s = _canonical_sign(yw_, yx_, yy_, yz_)
    yw_ = _clamp(yw_ * s, -1.0, 1.0)
    yz_ = _clamp(yz_ * s, -1.0, 1.0)
    yaw_w = P[P_YAWW]
    hw, hz = math.cos(yaw_w * math.acos(yw_)), math.sin(yaw_w * math.asin(yz_))
    dw = rw * hw - rz * hz
    dx = rx * hw + ry * hz
    dy = ry * hw - rx * hz
    dz = rz * hw + rw * hz
    ew = w * dw + x * dx + y * dy + z * dz
    ex_ = w * dx - x * dw - y * dz + z * dy
    ey_ = w * dy + x * dz - y * dw - z * dx
    ez_ = w * dz - x * dy + y * dx - z * dw
    s = 2.0 * _canonical_sign(ew, ex_, ey_, ez_)
    g2 = P[P_AGAIN + 2]
    ky = g2 / yaw_w if yaw_w > 1e-4 else g2
    rr, rp, ry_ = s * ex_ * P[P_AGAIN], s * ey_ * P[P_AGAIN + 1], s * ez_ * ky
    lr, lp, ly = P[P_RLIM], P[P_RLIM + 1], P[P_RLIM + 2]
    S[S_RSP] = _clamp(rr, -lr, lr)
    S[S_RSP + 1] = _clamp(rp, -lp, lp)
    S[S_RSP + 2] = _clamp(ry_, -ly, ly)
    S[S_PTHR] = tq[4]


@_jitable
def _desat_gain(P: np.ndarray, col: int, u: np.ndarray, umax: float) -> float:
    k_min = 0.0
    k_max = 0.0
    for i in range(4):
        di = P[P_MIX + 4 * col + i]
        if -DESAT_MIN < di < DESAT_MIN:
            continue
        ui = u[i]
        if ui < 0.0:
            k = -ui / di
            if k < k_min:
                k_min = k
            if k > k_max:
                k_max = k
        if ui > umax:
            k = (umax - ui) / di
            if k < k_min:
                k_min = k
            if k > k_max:
                k_max = k
    return k_min + k_max


@_jitable
def _desaturate(P: np.ndarray, col: int, u: np.ndarray, umax: float, inc_only: bool) -> None:
    g = _desat_gain(P, col, u, umax)
    if g == 0.0 or (inc_only and g < 0.0):
        return
    for i in range(4):
        u[i] += g * P[P_MIX + 4 * col + i]
    g = 0.5 * _desat_gain(P, col, u, umax)
    if g != 0.0:
        for i in range(4):
            u[i] += g * P[P_MIX + 4 * col + i]


@_jitable
def _rate_loop(S: np.ndarray, P: np.ndarray, t: float, u: np.ndarray) -> None:
    rdt = P[P_PUBI] if S[S_LRATE] < 0.0 else t - S[S_LRATE]
    rdt = _clamp(rdt, 0.000125, 0.02)
    S[S_LRATE] = t
    tor0 = 0.0
    tor1 = 0.0
    tor2 = 0.0
    for i in range(3):
        sp = S[S_RSP + i]
        e = sp - S[S_PREV + i]  # the published filtered rate
        integ = S[S_INTEG + i]
        o = P[P_KP + i] * e + integ - P[P_KDR + i] * S[S_ACD + i] + P[P_KFF + i] * sp
        if S[S_SATP + i] > 0.5 and e > 0.0:
            e = 0.0
        if S[S_SATN + i] > 0.5 and e < 0.0:
            e = 0.0
        f = e / I_FACTOR_RATE
        f = 1.0 - f * f
        if f < 0.0:
            f = 0.0
        v = integ + f * P[P_KI + i] * e * rdt
        lim = P[P_LIM + i]
        S[S_INTEG + i] = -lim if v < -lim else (lim if v > lim else v)
        if i == 0:
            tor0 = o
        elif i == 1:
            tor1 = o
        else:
            tor2 = o
    ytau = P[P_YAWTAU]
    if ytau > 0.0:
        S[S_YAWTQ] += rdt / (ytau + rdt) * (tor2 - S[S_YAWTQ])
    else:
        S[S_YAWTQ] = tor2
    ty = S[S_YAWTQ]
    thrust = _clamp(S[S_PTHR], 0.0, 1.0)
    # Allocator.allocate
    fz = -thrust
    for i in range(4):
        u[i] = P[P_MIX + i] * tor0 + P[P_MIX + 4 + i] * tor1 + P[P_MIX + 12 + i] * fz
    am = P[P_AIRMODE]
    if am == 2.0:
        for i in range(4):
            u[i] = u[i] + P[P_MIX + 8 + i] * ty
        _desaturate(P, 3, u, 1.0, False)
        _desaturate(P, 2, u, 1.0, False)
    else:
        if am == 1.0:
            _desaturate(P, 3, u, 1.0, False)
        else:
            _desaturate(P, 3, u, 1.0, True)
            _desaturate(P, 0, u, 1.0, False)
            _desaturate(P, 1, u, 1.0, False)
        for i in range(4):
            u[i] = u[i] + P[P_MIX + 8 + i] * ty
        _desaturate(P, 2, u, 1.0 + MINIMUM_YAW_MARGIN, False)
        _desaturate(P, 3, u, 1.0, True)
    for i in range(4):
        v = u[i]
        u[i] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
    ar = 0.0
    ap = 0.0
    ay = 0.0
    for i in range(4):
        ar += P[P_EFF + i] * u[i]
        ap += P[P_EFF + 4 + i] * u[i]
        ay += P[P_EFF + 8 + i] * u[i]
    S[S_UNAL] = tor0 - ar * P[P_SCALE]
    S[S_UNAL + 1] = tor1 - ap * P[P_SCALE + 1]
    S[S_UNAL + 2] = ty - ay * P[P_SCALE + 2]
    if S[S_LSTAT] < 0.0 or t - S[S_LSTAT] >= STATUS_INTERVAL - 1e-9:
        S[S_LSTAT] = t
        ur, up, uy = S[S_UNAL], S[S_UNAL + 1], S[S_UNAL + 2]
        if ur * ur + up * up + uy * uy < 1e-6:
            for i in range(3):
                S[S_SATP + i] = 0.0
                S[S_SATN + i] = 0.0
        else:
            for i in range(3):
                S[S_SATP + i] = 1.0 if S[S_UNAL + i] > FLT_EPSILON else 0.0
                S[S_SATN + i] = 1.0 if S[S_UNAL + i] < -FLT_EPSILON else 0.0
    fac = P[P_THRFAC]
    for i in range(4):
        x = u[i]
        if fac > FLT_EPSILON:
            if fac <= 1.0 and x > FLT_EPSILON:
                bb = 1.0 - fac
                x = -bb / (2.0 * fac) + math.sqrt(bb * bb / (4.0 * fac * fac) + x / fac)
        S[S_OUT + i] = x


@_jitable
def _sample(S: np.ndarray, P: np.ndarray, tq: np.ndarray, dt: float, u: np.ndarray) -> None:
    b0, b1, b2, a1, a2 = P[P_LPF], P[P_LPF + 1], P[P_LPF + 2], P[P_LPF + 3], P[P_LPF + 4]
    if S[S_FIRST] > 0.5:
        S[S_FIRST] = 0.0
        k = 1.0 + a1 + a2
        for i in range(3):
            g = S[S_MRATES + i]
            v = g / k if abs(k) > FLT_EPSILON else g
            S[S_D1 + i] = v
            S[S_D2 + i] = v
            S[S_PREV + i] = g
    inv_dt = 1.0 / dt
    al = P[P_ALPHA]
    for i in range(3):
        d1 = S[S_D1 + i]
        d2 = S[S_D2 + i]
        d0 = S[S_MRATES + i] - d1 * a1 - d2 * a2
        y = d0 * b0 + d1 * b1 + d2 * b2
        S[S_D2 + i] = d1
        S[S_D1 + i] = d0
        ac = S[S_ACD + i]
        S[S_ACD + i] = ac + al * ((y - S[S_PREV + i]) * inv_dt - ac)
        S[S_PREV + i] = y
    # S_PREV now holds the filtered rate (the published one when the rate loop runs)
    t = S[S_PT]
    pi = P[P_PUBI]
    lp = S[S_LPUB]
    if lp < 0.0 or t >= lp + pi - 1e-9:
        S[S_LPUB] = t if lp < 0.0 else min(max(lp + pi, t - pi), t)
        _rate_loop(S, P, t, u)
    la = S[S_LATT]
    if la < 0.0 or t >= la + P[P_ATTI] - 1e-9:
        S[S_LATT] = t
        _att_loop(S, P, tq)


# ------------------------------------------------------------------ ArduPilot inner loop
# ArduPilotInnerLoop's methods (ACPID.update_all, MotorsMatrix.output / output_armed_stabilizing,
# cycle, _rate_controller, _update_throttle_rpy_mix, _flight_mode, input_quaternion,
# _ang_vel_limit, attitude_controller_run_quat, set_throttle_out, _update_throttle_hover) on the
# state row: the same operations in the same order (min/max as Python's: first argument on ties).
@_jitable
def _pmin(a: float, b: float) -> float:
    return b if b < a else a


@_jitable
def _pmax(a: float, b: float) -> float:
    return b if b > a else a


@_jitable
def _pclamp(v: float, lo: float, hi: float) -> float:
    return _pmin(_pmax(v, lo), hi)


@_jitable
def _ap_pid(
    S: np.ndarray, P: np.ndarray, k: int, target: float, meas: float, dt: float, limit: bool
) -> float:
    b = A_PID + 9 * k
    c = Q_PID + 10 * k
    if S[b + 5] > 0.5:
        S[b + 5] = 0.0
        S[b] = target
        S[b + 1] = target - meas
        S[b + 2] = 0.0
        S[b + 3] = 0.0
    else:
        t_last = S[b]
        S[b] = S[b] + ap.lowpass_alpha(dt, P[c + 5]) * (target - S[b])
        e_last = S[b + 1]
        S[b + 1] = S[b + 1] + ap.lowpass_alpha(dt, P[c + 6]) * ((S[b] - meas) - S[b + 1])
        if dt > 0.0:
            d = (S[b + 1] - e_last) / dt
            S[b + 2] = S[b + 2] + ap.lowpass_alpha(dt, P[c + 7]) * (d - S[b + 2])
            S[b + 3] = (S[b] - t_last) / dt
    e = S[b + 1]
    ki = P[c + 1]
    if ki != 0.0 and dt > 0.0:
        i = S[b + 4]
        if not limit or (i > 0.0 and e < 0.0) or (i < 0.0 and e > 0.0):
            i += e * ki * dt
            S[b + 4] = _pmin(_pmax(i, -P[c + 4]), P[c + 4])
    else:
        S[b + 4] = 0.0
    pp = e * P[c]
    dd = S[b + 2] * P[c + 2]
    pdm = P[c + 8]
    if pdm > 0.0:
        sm = abs(pp + dd)
        if sm > pdm:
            pp *= pdm / sm
            dd *= pdm / sm
    S[b + 7] = pp
    S[b + 8] = dd
    S[b + 6] = S[b] * P[c + 3] + S[b + 3] * P[c + 9]
    return pp + dd + S[b + 4]


@_jitable
def _ap_stabilize(S: np.ndarray, P: np.ndarray, rp: np.ndarray, out: np.ndarray) -> None:
    g = P[Q_COMP]
    roll = (S[M_RIN] + S[M_RFF]) * g
    pitch = (S[M_PIN] + S[M_PFF]) * g
    yaw = (S[M_YIN] + S[M_YFF]) * g
    thr = _pclamp(S[M_THRF], 0.0, 1.0) * g
    avg_max = S[M_AVGMAX] * g
    thr_max = 1.0 * g
    if thr <= 0.0:
        thr = 0.0
        S[M_LIM + 3] = 1.0
    if thr >= thr_max:
        thr = thr_max
        S[M_LIM + 4] = 1.0
    avg_max = _pmin(_pmax(avg_max, thr), thr_max)
    best = _pmin(0.5, avg_max)
    for i in range(4):
        rp[i] = roll * P[Q_FAC + 3 * i] + pitch * P[Q_FAC + 3 * i + 1]
    yaw_allowed = 1.0
    for i in range(4):
        yf = P[Q_FAC + 3 * i + 2]
        if yf != 0.0:
            base = best + rp[i]
            room = 1.0 - base if yaw * yf > 0.0 else base
            yaw_allowed = _pmin(yaw_allowed, _pmax(room, 0.0) / abs(yf))
    yaw_allowed = _pmax(yaw_allowed, P[Q_YAWHR] * 0.001)
    if abs(yaw) > yaw_allowed:
        yaw = _pmin(_pmax(yaw, -yaw_allowed), yaw_allowed)
        S[M_LIM + 2] = 1.0
    for i in range(4):
        out[i] = rp[i] + yaw * P[Q_FAC + 3 * i + 2]
    lo = out[0]
    hi = out[0]
    for i in range(1, 4):
        lo = _pmin(lo, out[i])
        hi = _pmax(hi, out[i])
    rpy_low = _pmin(1.0, lo)
    rpy_high = _pmax(-1.0, hi)
    scale = 1.0
    if rpy_high - rpy_low > 1.0:
        scale = 1.0 / (rpy_high - rpy_low)
    if avg_max + rpy_low < 0.0:
        scale = _pmin(scale, -avg_max / rpy_low)
    rpy_high *= scale
    rpy_low *= scale
    best = -rpy_low
    thr_adj = thr - best
    if scale < 1.0:
        S[M_LIM] = 1.0
        S[M_LIM + 1] = 1.0
        S[M_LIM + 2] = 1.0
        if thr_adj > 0.0:
            S[M_LIM + 4] = 1.0
        thr_adj = 0.0
    elif thr_adj < 0.0:
        thr_adj = 0.0
    elif thr_adj > 1.0 - (best + rpy_high):
        thr_adj = 1.0 - (best + rpy_high)
        S[M_LIM + 4] = 1.0
    base = best + thr_adj
    for i in range(4):
        S[M_TOUT + i] = base + scale * out[i]
    S[M_THROUT] = base / g


@_jitable
def _ap_motors_output(S: np.ndarray, P: np.ndarray, rp: np.ndarray, out: np.ndarray) -> None:
    lr = P[Q_LOOPRATE]
    dt = 1.0 / lr
    S[M_THRF] = S[M_THRF] + ap.lowpass_alpha(dt, P[Q_THRFILT]) * (S[M_THRIN] - S[M_THRF])
    S[M_THRF] = _pclamp(S[M_THRF], 0.0, 1.0)
    for i in range(5):
        S[M_LIM + i] = 0.0
    _ap_stabilize(S, P, rp, out)
    up = 1.0 / (P[Q_SLEWUP] * lr) if P[Q_SLEWUP] > 0.0 else 2.0
    dn = 1.0 / (P[Q_SLEWDN] * lr) if P[Q_SLEWDN] > 0.0 else 2.0
    slew = up < 1.0 or dn < 1.0
    for i in range(4):
        a = ap.thrust_to_actuator(S[M_TOUT + i], P[Q_EXPO], P[Q_SPMIN], P[Q_SPMAX])
        if slew:
            act = S[M_ACT + i]
            lo = _pclamp(act - dn, 0.0, 1.0)
            hi = _pclamp(act + up, 0.0, 1.0)
            a = _pclamp(a, lo, hi)
        S[M_ACT + i] = a


@_jitable
def _ap_hover_clamped(S: np.ndarray) -> float:
    return _pclamp(S[M_HOVER], AP_HOVER_LO, AP_HOVER_HI)


@_jitable
def _ap_rate_controller(S: np.ndarray, P: np.ndarray) -> None:
    mix, want, dt = S[A_MIX], P[Q_MIXMAX], P[Q_DT]
    if mix < want:
        mix += _pmin(2.0 * dt, want - mix)
    elif mix > want:
        mix -= _pmin(0.5 * dt, mix - want)
        hover = _ap_hover_clamped(S)
        thr_in = _pclamp(S[M_THRF], 0.0, 1.0)
        thr_out = _pmax(S[M_THROUT], thr_in)
        if thr_out < hover:
            used = (thr_out - thr_in) / (hover - thr_in)
        else:
            used = thr_out / hover
        mix = _pmin(mix, _pmax(used, want))
    S[A_MIX] = _pclamp(mix, AP_MIX_LO, AP_MIX_HI)
    S[M_RIN] = _ap_pid(S, P, 0, S[A_AVB], S[S_MRATES], dt, S[M_LIM] > 0.5)
    S[M_RFF] = S[A_PID + 6]
    S[M_PIN] = _ap_pid(S, P, 1, S[A_AVB + 1], S[S_MRATES + 1], dt, S[M_LIM + 1] > 0.5)
    S[M_PFF] = S[A_PID + 9 + 6]
    S[M_YIN] = _ap_pid(S, P, 2, S[A_AVB + 2], S[S_MRATES + 2], dt, S[M_LIM + 2] > 0.5)
    S[M_YFF] = S[A_PID + 18 + 6] * S[A_FFS]


@_jitable
def _ap_ang_vel_limit(P: np.ndarray, x: float, y: float, z: float) -> tuple:
    return ap.ang_vel_limit(x, y, z, P[Q_RATEMAX], P[Q_RATEMAX + 1], P[Q_RATEMAX + 2])


@_jitable
def _get4(S: np.ndarray, i: int) -> tuple:
    return (S[i], S[i + 1], S[i + 2], S[i + 3])


@_jitable
def _get3(S: np.ndarray, i: int) -> tuple:
    return (S[i], S[i + 1], S[i + 2])


@_jitable
def _set4(S: np.ndarray, i: int, q: tuple) -> None:
    S[i], S[i + 1], S[i + 2], S[i + 3] = q[0], q[1], q[2], q[3]


@_jitable
def _set3(S: np.ndarray, i: int, v: tuple) -> None:
    S[i], S[i + 1], S[i + 2] = v[0], v[1], v[2]


@_jitable
def _ap_attitude_run(S: np.ndarray, P: np.ndarray) -> None:
    q_body = ap._qnorm(_get4(S, S_MATT))
    att_t = _get4(S, A_ATTT)
    corr, err, th_ang, th_err = ap.thrust_vector_rotation_angles(att_t, q_body)
    S[A_THANG] = th_ang
    S[A_THERR] = th_err
    e0, e1, e2 = err[0], err[1], err[2]
    hem = P[Q_HEMAX]
    if P[Q_ANGP + 2] != 0.0 and abs(e2) > hem:
        e2 = _pmin(_pmax(ap.wrap_pi(e2), -hem), hem)
        att_t = geometry.quat_mul(geometry.quat_mul(q_body, corr), ap._q_from_rotvec(0.0, 0.0, e2))
        _set4(S, A_ATTT, att_t)
    dt = P[Q_DT]
    rate = _ap_ang_vel_limit(
        P,
        ap.sqrt_controller(e0, P[Q_ANGP], P[Q_CTRLACC], dt),
        ap.sqrt_controller(e1, P[Q_ANGP + 1], P[Q_CTRLACC + 1], dt),
        ap.sqrt_controller(e2, P[Q_ANGP + 2], P[Q_CTRLACC + 2], dt),
    )
    ff = ap._qrot(geometry.quat_mul(geometry.quat_conj(q_body), att_t), _get3(S, A_AVT))
    te = th_err
    S[A_FFS] = 1.0
    gz = S[S_MRATES + 2]
    if te > 2.0 * AP_TEA:
        S[A_AVB], S[A_AVB + 1], S[A_AVB + 2] = rate[0], rate[1], gz
    elif te > AP_TEA:
        sc = 1.0 - (te - AP_TEA) / AP_TEA
        S[A_FFS] = sc
        rz = rate[2] + ff[2]
        S[A_AVB] = rate[0] + ff[0] * sc
        S[A_AVB + 1] = rate[1] + ff[1] * sc
        S[A_AVB + 2] = gz * (1.0 - sc) + rz * sc
    else:
        S[A_AVB] = rate[0] + ff[0]
        S[A_AVB + 1] = rate[1] + ff[1]
        S[A_AVB + 2] = rate[2] + ff[2]


@_jitable
def _ap_flight_mode(S: np.ndarray, P: np.ndarray, tq: np.ndarray) -> None:
    new = S[A_HASMSG] < 0.5
    for j in range(4):
        if tq[j] != S[A_LASTQ + j]:
            new = True
    if new:
        S[A_HASMSG] = 1.0
        for j in range(4):
            S[A_LASTQ + j] = tq[j]
        _set4(S, A_ATTD, ap._qnorm((tq[0], tq[1], tq[2], tq[3])))
        S[A_AVD] = 0.0
        S[A_AVD + 1] = 0.0
        S[A_AVD + 2] = 0.0
    # input_quaternion
    dt = P[Q_DT]
    w = _get3(S, A_AVT)
    att_t = ap._qnorm(
        geometry.quat_mul(_get4(S, A_ATTT), ap._q_from_rotvec(w[0] * dt, w[1] * dt, w[2] * dt))
    )
    avd = _get3(S, A_AVD)
    bv = _ap_ang_vel_limit(P, avd[0], avd[1], avd[2])
    att_d = _get4(S, A_ATTD)
    ff = ap._qrot(att_d, bv)
    if P[Q_FFEN] > 0.5:
        err = ap._q_axis_angle(geometry.quat_mul(geometry.quat_conj(att_t), att_d))
        tc = P[Q_INTC]
        for k in range(3):
            S[A_AVT + k] = ap.input_shaping_angle(
                ap.wrap_pi(err[k]), tc, P[Q_ACCMAX + k], w[k], ff[k], P[Q_RATEMAX + k], dt
            )
        _set4(S, A_ATTT, att_t)
    else:
        _set4(S, A_ATTT, att_d)
        _set3(S, A_AVT, ff)
    _set4(
        S,
        A_ATTD,
        ap._qnorm(geometry.quat_mul(att_d, ap._q_from_rotvec(ff[0] * dt, ff[1] * dt, ff[2] * dt))),
    )
    _ap_attitude_run(S, P)
    # set_throttle_out
    throttle = tq[4]
    boosted = ap.throttle_boosted(throttle, math.cos(S[A_THANG]), P[Q_BOOST] > 0.5)
    S[M_THRIN] = boosted
    t = _pclamp(_pmax(boosted, throttle), 0.0, 1.0)
    mix = S[A_MIX]
    S[M_AVGMAX] = _pmax(t, t * _pmax(0.0, 1.0 - mix) + _ap_hover_clamped(S) * mix)


@_jitable
def _ap_hover_learn(S: np.ndarray, P: np.ndarray) -> None:
    if P[Q_LEARN] < 0.5:
        return
    thr = _pclamp(S[M_THRF], 0.0, 1.0)
    w, x, y, z = S[S_MATT], S[S_MATT + 1], S[S_MATT + 2], S[S_MATT + 3]
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(_pmin(_pmax(2.0 * (w * y - z * x), -1.0), 1.0))
    if thr > 0.0 and abs(roll) < AP_LEVEL and abs(pitch) < AP_LEVEL:
        h = 0.01
        hv = S[M_HOVER]
        S[M_HOVER] = _pmin(_pmax(hv + h / (h + AP_HOVER_TC) * (thr - hv), AP_HOVER_LO), AP_HOVER_HI)


@_jitable
def _ap_update(
    S: np.ndarray, P: np.ndarray, tq: np.ndarray, h: float, rp: np.ndarray, out: np.ndarray
) -> None:
    """ArduPilotInnerLoop.update(target, BodyState(att, rates), h): the outputs in A_OUT."""
    dt = P[Q_DT]
    if S[A_STARTED] < 0.5:  # _start: relax to the measured attitude and rates
        S[A_STARTED] = 1.0
        S[A_ACC] = dt
        _set4(S, A_ATTT, ap._qnorm(_get4(S, S_MATT)))
        _set3(S, A_AVT, _get3(S, S_MRATES))
        _set3(S, A_AVB, _get3(S, S_MRATES))
        _ap_flight_mode(S, P, tq)
    S[A_ACC] += h
    while S[A_ACC] >= dt * (1.0 - 1e-9):
        S[A_ACC] -= dt
        _ap_rate_controller(S, P)
        _ap_motors_output(S, P, rp, out)
        for i in range(4):
            S[A_OUT + i] = S[M_ACT + i]
        _ap_flight_mode(S, P, tq)
        S[A_CYC] += 1.0
        if S[A_CYC] % P[Q_HOVEREVERY] == 0.0:
            _ap_hover_learn(S, P)


@_jitable
def _trans(
    P: np.ndarray,
    m_L: float,
    vx: float,
    vy: float,
    vz: float,
    qx: float,
    qy: float,
    qz: float,
    wx: float,
    wy: float,
    wz: float,
    fx: float,
    fy: float,
    fz: float,
    out: np.ndarray,
) -> None:
    m_Q, l = P[P_MQ], P[P_L]
    m_A = m_Q + m_L
    kd = P[P_KD]
    Fx = fx - kd * (vx - l * (wy * qz - wz * qy))
    Fy = fy - kd * (vy - l * (wz * qx - wx * qz))
    Fz = fz - kd * (vz - l * (wx * qy - wy * qx))
    cd = P[P_CD]
    lx, ly = -cd * vx * abs(vx), -cd * vy * abs(vy)
    ax, ay, az = lx / m_L - Fx / m_Q, ly / m_L - Fy / m_Q, -Fz / m_Q
    inv_l = 1.0 / l
    w2 = wx * wx + wy * wy + wz * wz
    rr = m_Q / m_L
    radial = qx * Fx + qy * Fy + qz * Fz - m_Q * l * w2 - rr * (qx * lx + qy * ly)
    inv_mA = 1.0 / m_A
    out[0] = (radial * qx + (1.0 + rr) * lx) * inv_mA
    out[1] = (radial * qy + (1.0 + rr) * ly) * inv_mA
    out[2] = radial * qz * inv_mA + P[P_G]
    out[3] = (qy * az - qz * ay) * inv_l
    out[4] = (qz * ax - qx * az) * inv_l
    out[5] = (qx * ay - qy * ax) * inv_l
    out[6] = (l * w2 + qx * ax + qy * ay + qz * az) / (1.0 / m_L + 1.0 / m_Q)
    out[7] = Fx
    out[8] = Fy
    out[9] = Fz


@_jitable
def _plant_substep(
    S: np.ndarray,
    P: np.ndarray,
    ncmd: np.ndarray,
    h: float,
    dq: np.ndarray,
    a1: np.ndarray,
    a2: np.ndarray,
) -> None:
    a_m = 1.0 - math.exp(-h / P[P_MTAU])
    t_max = P[P_TMAX]
    T = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for i in range(4):
        ni = S[S_N + i] + (ncmd[i] - S[S_N + i]) * a_m
        S[S_N + i] = ni
        Ti = t_max * ni * ni
        T += Ti
        tx += P[P_ARMS + 3 * i] * Ti
        ty += P[P_ARMS + 3 * i + 1] * Ti
        tz += P[P_ARMS + 3 * i + 2] * Ti
    Jx, Jy, Jz = P[P_J], P[P_J + 1], P[P_J + 2]
    p, q_, r = S[S_RATES], S[S_RATES + 1], S[S_RATES + 2]
    cw = P[P_CW]
    p += h * (tx - (Jz - Jy) * q_ * r - cw * p) / Jx
    q_ += h * (ty - (Jx - Jz) * r * p - cw * q_) / Jy
    r += h * (tz - (Jy - Jx) * p * q_ - cw * r) / Jz
    S[S_RATES], S[S_RATES + 1], S[S_RATES + 2] = p, q_, r
    w, x, y, z = S[S_ATT], S[S_ATT + 1], S[S_ATT + 2], S[S_ATT + 3]
    ang = math.sqrt(p * p + q_ * q_ + r * r) * h
    if ang > 1e-12:
        c, sa = math.cos(0.5 * ang), math.sin(0.5 * ang) / ang * h
        dx, dy, dz = p * sa, q_ * sa, r * sa
        w, x, y, z = (
            w * c - x * dx - y * dy - z * dz,
            w * dx + x * c + y * dz - z * dy,
            w * dy - x * dz + y * c + z * dx,
            w * dz + x * dy - y * dx + z * c,
        )
        nq = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * nq, x * nq, y * nq, z * nq
        S[S_ATT], S[S_ATT + 1], S[S_ATT + 2], S[S_ATT + 3] = w, x, y, z
    b3x, b3y, b3z = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
    S[S_THRUST] = T
    s0 = S_X
    fx, fy, fz = -T * b3x + dq[0], -T * b3y + dq[1], -T * b3z + dq[2]
    vx, vy, vz = S[s0 + 3], S[s0 + 4], S[s0 + 5]
    qx, qy, qz = S[s0 + 6], S[s0 + 7], S[s0 + 8]
    wx, wy, wz = S[s0 + 9], S[s0 + 10], S[s0 + 11]
    m_L = P[P_ML]
    _trans(P, m_L, vx, vy, vz, qx, qy, qz, wx, wy, wz, fx, fy, fz, a1)
    h2 = 0.5 * h
    mx, my, mz = vx + h2 * a1[0], vy + h2 * a1[1], vz + h2 * a1[2]
    mwx, mwy, mwz = wx + h2 * a1[3], wy + h2 * a1[4], wz + h2 * a1[5]
    mqx = qx + h2 * (wy * qz - wz * qy)
    mqy = qy + h2 * (wz * qx - wx * qz)
    mqz = qz + h2 * (wx * qy - wy * qx)
    _trans(P, m_L, mx, my, mz, mqx, mqy, mqz, mwx, mwy, mwz, fx, fy, fz, a2)
    S[s0] += h * mx
    S[s0 + 1] += h * my
    S[s0 + 2] += h * mz
    qx += h * (mwy * mqz - mwz * mqy)
    qy += h * (mwz * mqx - mwx * mqz)
    qz += h * (mwx * mqy - mwy * mqx)
    vx, vy, vz = vx + h * a2[0], vy + h * a2[1], vz + h * a2[2]
    wx, wy, wz = wx + h * a2[3], wy + h * a2[4], wz + h * a2[5]
    tl = a2[6]
    for i in range(6):
        S[S_ACC + i] = a2[i]
    S[S_FEXT] = a2[7] + tl * mqx
    S[S_FEXT + 1] = a2[8] + tl * mqy
    S[S_FEXT + 2] = a2[9] + tl * mqz
    nn = 1.0 / math.sqrt(qx * qx + qy * qy + qz * qz)
    qx, qy, qz = qx * nn, qy * nn, qz * nn
    wq = wx * qx + wy * qy + wz * qz
    S[s0 + 3], S[s0 + 4], S[s0 + 5] = vx, vy, vz
    S[s0 + 6], S[s0 + 7], S[s0 + 8] = qx, qy, qz
    S[s0 + 9], S[s0 + 10], S[s0 + 11] = wx - wq * qx, wy - wq * qy, wz - wq * qz
    S[s0 + 12], S[s0 + 13], S[s0 + 14] = -b3x, -b3y, -b3z
    S[S_T] = S[S_T] + h
    S[S_TL] = tl
    if tl < S[S_MINTL]:
        S[S_MINTL] = tl
    if tl < 0.0 and P[P_SLACKM] > 0.5:
        S[S_SLACK] = 1.0


@_jitable
def _sense(S: np.ndarray, P: np.ndarray, z: np.ndarray, h: float) -> None:
    """ImuSensing.body(att, rates, h) into S_MATT / S_MRATES: the attitude error's step
    (AttitudeError.step, normals ``z[0:3]``), the gyro noise sample (GyroNoise.sample,
    ``z[3:6]``), the estimate ``q (x) dq(x)`` and the noisy rates; the truth without noise."""
    if P[P_NSENS] < 0.5:
        for i in range(4):
            S[S_MATT + i] = S[S_ATT + i]
        for i in range(3):
            S[S_MRATES + i] = S[S_RATES + i]
        return
    sig = P[P_ASIG]
    if sig > 0.0:
        a, b = sn.gauss_markov_coeffs(h, P[P_ATAU], sig)
        for i in range(3):
            S[S_AERR + i] = a * S[S_AERR + i] + b * z[i]
    n0 = 0.0
    n1 = 0.0
    n2 = 0.0
    if P[P_GON] > 0.5:
        w0, w1, w2 = P[P_GSIG] * z[3], P[P_GSIG + 1] * z[4], P[P_GSIG + 2] * z[5]
        rc = P[P_GRC]
        if rc < 0.0:
            n0, n1, n2 = w0, w1, w2
        else:
            al = sn.lowpass_alpha(h, rc)
            y0, y1, y2 = S[S_GY], S[S_GY + 1], S[S_GY + 2]
            n0, n1, n2 = y0 + al * (w0 - y0), y1 + al * (w1 - y1), y2 + al * (w2 - y2)
        S[S_GY], S[S_GY + 1], S[S_GY + 2] = n0, n1, n2
    q = (S[S_ATT], S[S_ATT + 1], S[S_ATT + 2], S[S_ATT + 3])
    if sig > 0.0:
        q = geometry.quat_mul(q, sn._small_rotation(S[S_AERR], S[S_AERR + 1], S[S_AERR + 2]))
    for i in range(4):
        S[S_MATT + i] = q[i]
    S[S_MRATES] = S[S_RATES] + n0
    S[S_MRATES + 1] = S[S_RATES + 1] + n1
    S[S_MRATES + 2] = S[S_RATES + 2] + n2


@_jitable
def step_one(
    S: np.ndarray,
    P: np.ndarray,
    tq: np.ndarray,
    dq: np.ndarray,
    dt: float,
    n_sub: int,
    work: np.ndarray,
    nz: np.ndarray,
    rec: np.ndarray,
) -> None:
    """Airframe.step(target, dt) of one run: ``n_sub`` truth sub-steps of ``dt / n_sub``, each
    the inner loop (``update``, on what ImuSensing measures) then the plant (``step``) on the
    held actuator outputs. ``tq`` (n_sub, 5) is the set point flown in each sub-step (q_w, q_x,
    q_y, q_z, thrust), ``dq`` (n_sub, 3) the force Delta_q on the quadrotor in each sub-step
    (RigidBodyPlant's ``quad_force(t + h / 2)``), ``nz`` (n_sub, 6) the IMU noise's standard
    normals (attitude error, gyro; unread without noise), ``rec`` (n_sub, R_SIZE) or (0, ...):
    the state after each sub-step; ``work`` scratch space of 31 floats (allocated once per
    batch, not per run and step)."""
    if S[S_SLACK] > 0.5:
        return
    u = work[0:4]
    ncmd = work[4:8]
    a1 = work[8:18]
    a2 = work[18:28]
    h = dt / n_sub
    sdt = P[P_SDT]
    span = P[P_SPMAX] - P[P_SPMIN]
    e = P[P_EXPO]
    k = P[P_KSCALE]
    ardupilot = P[P_INNER] > 0.5
    o = A_OUT if ardupilot else S_OUT
    keep = rec.shape[0] > 0
    for j in range(n_sub):
        _sense(S, P, nz[min(j, nz.shape[0] - 1)], h)
        tj = tq[j]
        if ardupilot:
            _ap_update(S, P, tj, h, a1, a2)
        else:
            S[S_PACC] += h
            if S[S_FRESH] > 0.5:  # first set point: its thrust, and a gyro sample at once
                S[S_FRESH] = 0.0
                S[S_PTHR] = tj[4]
                S[S_PACC] = sdt
            while S[S_PACC] >= sdt - 1e-9:
                S[S_PACC] -= sdt
                S[S_PT] += sdt
                _sample(S, P, tj, sdt, u)
        for i in range(4):
            v = S[o + i]
            if not math.isfinite(v):
                v = 0.0
            s = min(max((v - P[P_SPMIN]) / span, 0.0), 1.0)
            ncmd[i] = math.sqrt(min(k * ((1.0 - e) * s + e * s * s), 1.0))
        if P[P_QF] > 0.5:  # RigidBodyPlant: quad_force(t + h / 2)
            f = di.delta_q(
                S[S_T] + 0.5 * h,
                (P[P_QC], P[P_QC + 1], P[P_QC + 2]),
                (P[P_QA], P[P_QA + 1], P[P_QA + 2]),
                (P[P_QW], P[P_QW + 1], P[P_QW + 2]),
                (P[P_QPH], P[P_QPH + 1], P[P_QPH + 2]),
                (P[P_QSTEP], P[P_QSTEP + 1], P[P_QSTEP + 2]),
                P[P_QTS],
                P[P_QRAMP],
            )
            dqj = work[28:31]
            dqj[0], dqj[1], dqj[2] = f[0], f[1], f[2]
        else:
            dqj = dq[j]
        _plant_substep(S, P, ncmd, h, dqj, a1, a2)
        if keep:
            r = rec[j]
            for i in range(15):
                r[R_X + i] = S[S_X + i]
            for i in range(4):
                r[R_ATT + i] = S[S_ATT + i]
            for i in range(3):
                r[R_AERR + i] = S[S_AERR + i]
        if S[S_SLACK] > 0.5:
            return


def step_batch(
    S: np.ndarray,
    P: np.ndarray,
    TQ: np.ndarray,
    DQ: np.ndarray,
    dt: float,
    n_sub: int,
    NZ: np.ndarray,
    REC: np.ndarray,
) -> None:
    """:func:`step_one` for every row: S (N, S_SIZE), P (N, P_SIZE), TQ (N, n_sub, 5), DQ
    (N, n_sub, 3), NZ (N, n_sub, 6) (or (N, 1, 6) unread: no run has IMU noise), REC
    (N, n_sub, R_SIZE) or (N, 0, R_SIZE). A row with ``S[S_SLACK]`` set (slack, or stopped by
    the caller) is left as it is."""
    work = np.empty(31)
    for i in range(S.shape[0]):
        step_one(S[i], P[i], TQ[i], DQ[i], dt, n_sub, work, NZ[i], REC[i])


def pow_batch(a: np.ndarray, e: float) -> np.ndarray:
    """``v ** e`` for every ``v`` in ``a`` through libm ``pow``, as Python floats compute it
    (numpy squares ``a ** 2`` as ``a * a``, which differs by an ulp now and then). ``e`` is an
    argument so that the compiler cannot fold ``pow(v, 2.0)`` into ``v * v``."""
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i] = math.pow(a[i], e)
    return out


def pow2(compiled: bool = True) -> Callable[[np.ndarray], np.ndarray] | None:
    """``a -> a ** 2`` elementwise as Python's ``**`` (tests/test_sim_batched_rigid.py checks
    it): :func:`pow_batch` compiled by numba, or None without numba (or not ``compiled``)."""
    if not compiled or not numba_available():
        return None
    f = _compiled_pow()
    return lambda a: f(a, 2.0)


@functools.cache
def _compiled_pow() -> Callable[..., np.ndarray]:
    return _jit_cached(pow_batch)


def _dependency_stamp() -> str:
    """A hash of the other sources compiled into the kernel (``register_jitable`` above)."""
    h = hashlib.sha256()
    for mod in (geometry, ap, sn, di):
        h.update(Path(mod.__file__).read_bytes())  # type: ignore[arg-type]
    return h.hexdigest()


def _jit_cached(f: Callable[..., Any]) -> Any:
    """``numba.njit(cache=True)(f)``, its cache flushed when the dependency stamp differs from
    the one stored beside it: numba checks only this file's stamp, so an edit to ardupilot.py
    would otherwise keep running the old machine code."""
    import numba

    disp = numba.njit(cache=True)(f)
    cache = getattr(disp, "_cache", None)
    path = getattr(cache, "_cache_path", None)
    if cache is None or path is None:  # a numba without these internals: its own checks only
        return disp
    stamp = Path(path) / f"rigid_kernel.{f.__name__}.deps"
    want = _dependency_stamp()
    try:
        have = stamp.read_text()
    except OSError:
        have = None
    if have != want:
        cache.flush()
        try:
            stamp.write_text(want)
        except OSError:
            pass  # a read-only cache: numba will not write there either
    return disp


def cache_warm() -> bool:
    """Whether numba's cache beside this file (its default place) holds this version of the
    compiled kernel, checked without importing numba. False when ``NUMBA_CACHE_DIR`` points
    elsewhere or the dependency stamp differs (:func:`_jit_cached` would flush it)."""
    import os
    import sys

    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    d = Path(__file__).parent / "__pycache__"
    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    f = step_batch  # pow_batch compiles in 0.2 s: not worth a warm-up
    index = d / f"rigid_kernel.{f.__name__}-{f.__code__.co_firstlineno}.{tag}.nbi"
    try:
        return (
            index.is_file()
            and (d / f"rigid_kernel.{f.__name__}.deps").read_text() == _dependency_stamp()
        )
    except OSError:
        return False


def unsupported_kernel(cfg: Any) -> list[str]:
    """Why the kernel cannot step ``cfg``'s inner loop (empty: it can); both batched rigid-body
    engines (batched_rigid, batched_lockstep) check this."""
    from companion.model.airframe import resolve_inner_loop

    why = []
    pc = cfg.plant
    inner = resolve_inner_loop(cfg, cfg.mavlink.autopilot)
    if inner not in ("px4", "ardupilot"):
        why.append(f"plant.inner_loop {inner} (only px4 and ardupilot)")
    elif (
        inner == "ardupilot"
        and pc.ardupilot.ATC_ANGLE_BOOST == 1
        and cfg.thrust_model.angle_boost == "refuse"
    ):
        why.append(
            "ATC_ANGLE_BOOST 1 with thrust_model.angle_boost refuse (the scalar engine says)"
        )
    if not numba_available():
        why.append("numba not installed (pip install 'slung-load-companion[fast]')")
    return why


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def kernel(compiled: bool = True) -> Callable[..., None]:
    """:func:`step_batch`, compiled with numba (nopython, ``cache=True``) when ``compiled`` and
    numba is installed, else the Python function itself (the same body)."""
    if not compiled or not numba_available():
        return step_batch
    return _compiled_step_batch()


@functools.cache
def _compiled_step_batch() -> Callable[..., None]:
    return _jit_cached(step_batch)


def pack_run(airframe: Any) -> tuple[np.ndarray, np.ndarray]:
    """(S, P) rows of one run from a reset scalar ``Airframe`` (rigid body + PX4, ``sih``): its
    parameters are read from the scalar objects, so the derivations (mix matrix, filter
    coefficients, arms) stay in one place."""
    pl, il = airframe.plant, airframe.inner
    if getattr(il, "name", "") == "ardupilot":
        S, P = _pack_ardupilot(airframe)
        _pack_sensing(airframe, S, P)
        return S, P
    if il is None or getattr(il, "name", "") != "px4" or il.sample_dt is None:
        raise ValueError(
            "rigid_kernel: only the rigid body with the PX4 (sih) or ArduPilot inner loop"
        )
    if il._fs == 0.0:
        il._set_sample_rate(il.sample_dt)
        il._fs = 0.0  # update() sets it again on its first call, as the scalar loop does
    S, P = _pack_plant(pl)
    P[P_LPF : P_LPF + 5] = il._lpf
    P[P_ALPHA], P[P_PUBI], P[P_ATTI], P[P_SDT] = (
        il._alpha_d,
        il._pub_interval,
        il._att_interval,
        il.sample_dt,
    )
    rc = il.rate_control
    P[P_KP : P_KP + 3], P[P_KI : P_KI + 3], P[P_KDR : P_KDR + 3] = rc.kp, rc.ki, rc.kd
    P[P_KFF : P_KFF + 3], P[P_LIM : P_LIM + 3] = rc.kff, rc.lim
    P[P_YAWTAU] = il.yaw_tau
    P[P_AGAIN : P_AGAIN + 3] = il.att_gain
    P[P_YAWW] = il.yaw_w
    P[P_RLIM : P_RLIM + 3] = il.rate_limit
    P[P_MIX : P_MIX + 16] = [v for col in il.alloc.mix for v in col]
    P[P_EFF : P_EFF + 12] = [v for row in il.alloc.eff for v in row]
    P[P_SCALE : P_SCALE + 3] = il.alloc.scale
    P[P_AIRMODE], P[P_THRFAC] = il.alloc.airmode, il.thr_fac
    P[P_SLACKM] = 1.0 if pl.cfg.slack_model else 0.0
    S[S_PACC], S[S_PT] = il.acc, il.t
    S[S_LPUB] = S[S_LRATE] = S[S_LATT] = S[S_LSTAT] = -1.0
    S[S_FIRST] = 1.0
    S[S_FRESH] = 1.0
    _pack_sensing(airframe, S, P)
    return S, P


def _pack_sensing(airframe: Any, S: np.ndarray, P: np.ndarray) -> None:
    """The IMU noise of ``airframe.sensing`` (ImuSensing; None: the truth) into the rows. The
    noise's normals are not in the rows: :func:`noise_normals` draws them from its streams."""
    se = airframe.sensing
    if se is None:
        return
    ae, gy = se.att_err, se.gyro
    P[P_NSENS] = 1.0
    P[P_ASIG], P[P_ATAU] = ae.sigma, ae.tau
    P[P_GON] = 1.0 if gy.on else 0.0
    P[P_GSIG : P_GSIG + 3] = gy.sigma
    P[P_GRC] = gy.rc if gy.rc is not None else -1.0
    S[S_AERR : S_AERR + 3] = ae.x
    S[S_GY : S_GY + 3] = gy.y


def pack_quad_force(qf: Any, P: np.ndarray) -> bool:
    """Delta_q of RigidBodyPlant ``quad_force`` (disturbances.QuadForce) computed in the kernel
    (``P[P_QF]``) when it has no turbulence knots; False: the caller passes ``dq``."""
    if not qf.enabled or qf._knots:
        return False
    P[P_QF] = 1.0
    P[P_QC : P_QC + 3], P[P_QA : P_QA + 3] = qf._c, qf._a
    P[P_QW : P_QW + 3], P[P_QPH : P_QPH + 3] = qf._w, qf._ph
    P[P_QSTEP : P_QSTEP + 3] = qf._step
    P[P_QTS], P[P_QRAMP] = qf._t_step, qf._ramp
    return True


def noise_normals(airframe: Any, n: int) -> np.ndarray:
    """(n, 6) the standard normals the next ``n`` truth steps of ``airframe``'s IMU noise draw
    (attitude error, gyro; ImuSensing.body draws each only when that noise is on), taken from
    its own streams (sensing.Normals.take), or zeros without noise."""
    out = np.zeros((n, 6))
    se = airframe.sensing
    if se is None:
        return out
    if se.att_err.sigma > 0.0:
        out[:, 0:3] = se.att_err.rng.take(n)
    if se.gyro.on:
        out[:, 3:6] = se.gyro.rng.take(n)
    return out


def _pack_plant(pl: Any) -> tuple[np.ndarray, np.ndarray]:
    """The rigid body's part of the rows, from a reset RigidBodyPlant."""
    P = np.zeros(P_SIZE)
    rb = pl.rb
    P[P_MQ], P[P_ML], P[P_L], P[P_G] = pl.m_Q, pl.m_L, pl.l, pl.g
    P[P_KD], P[P_CD] = pl.body_drag, pl.drag_c
    P[P_J : P_J + 3] = pl.J
    P[P_TMAX] = pl.t_max
    P[P_ARMS : P_ARMS + 12] = [v for arm in pl._arms for v in arm]
    P[P_CW], P[P_MTAU] = pl.angular_drag, rb.motor_tau
    P[P_SPMIN], P[P_SPMAX], P[P_EXPO] = rb.spin_min, rb.spin_max, rb.thrust_expo
    P[P_KSCALE] = pl.cfg.thrust_scale
    P[P_SLACKM] = 1.0 if pl.cfg.slack_model else 0.0
    S = np.zeros(S_SIZE)
    S[S_X : S_X + 15] = pl.x
    S[S_ATT : S_ATT + 4] = pl.att
    S[S_RATES : S_RATES + 3] = pl.rates
    S[S_N : S_N + 4] = pl.motor_speed
    S[S_T], S[S_TL], S[S_MINTL] = pl.t, pl.tension, pl.min_tension
    S[S_THRUST] = pl.thrust
    return S, P


def _pack_ardupilot(airframe: Any) -> tuple[np.ndarray, np.ndarray]:
    """(S, P) rows of a reset Airframe with the ArduPilot inner loop (its derived constants read
    from the scalar ArduPilotInnerLoop and MotorsMatrix)."""
    il = airframe.inner
    S, P = _pack_plant(airframe.plant)
    p, m = il.p, il.motors
    P[P_INNER] = 1.0
    P[Q_DT] = il.dt
    for k, pid in enumerate(il.pids):
        c = Q_PID + 10 * k
        P[c : c + 10] = (
            pid.kp, pid.ki, pid.kd, pid.kff, pid.kimax,
            pid.flt_t, pid.flt_e, pid.flt_d, pid.kpdmax, pid.kdff,
        )  # fmt: skip
        S[A_PID + 9 * k + 5] = 1.0 if pid.reset_filter else 0.0
    P[Q_ACCMAX : Q_ACCMAX + 3] = il.accel_max
    P[Q_RATEMAX : Q_RATEMAX + 3] = il.rate_max
    P[Q_ANGP : Q_ANGP + 3] = il.ang_p
    P[Q_CTRLACC : Q_CTRLACC + 3] = il.ctrl_accel
    P[Q_HEMAX] = il.heading_error_max
    P[Q_FFEN] = 1.0 if p.ATC_RATE_FF_ENAB else 0.0
    P[Q_INTC] = p.ATC_INPUT_TC
    P[Q_BOOST] = 1.0 if p.ATC_ANGLE_BOOST == 1 else 0.0
    P[Q_LEARN] = 0.0 if p.MOT_HOVER_LEARN == 0 else 1.0
    P[Q_LOOPRATE] = m.loop_rate
    P[Q_COMP] = m.compensation_gain
    P[Q_FAC : Q_FAC + 12] = [v for f in m.factors for v in f]
    P[Q_THRFILT] = m.throttle_filter_hz
    P[Q_SLEWUP], P[Q_SLEWDN] = p.MOT_SLEW_UP_TIME, p.MOT_SLEW_DN_TIME
    P[Q_EXPO], P[Q_SPMIN], P[Q_SPMAX] = p.MOT_THST_EXPO, p.MOT_SPIN_MIN, p.MOT_SPIN_MAX
    P[Q_YAWHR] = p.MOT_YAW_HEADROOM
    P[Q_MIXMAX] = il.throttle_rpy_mix_desired
    P[Q_HOVEREVERY] = max(1, round(p.SCHED_LOOP_RATE / 100))
    if il._started or il._cycles:
        raise ValueError("rigid_kernel: the ArduPilot loop must be reset (not started)")
    S[A_ACC] = il._acc
    S[A_OUT : A_OUT + 4] = il._out
    _set4(S, A_ATTD, il.att_desired)
    _set3(S, A_AVD, il.ang_vel_desired)
    _set4(S, A_ATTT, il.att_target)
    _set3(S, A_AVT, il.ang_vel_target)
    _set3(S, A_AVB, il.ang_vel_body)
    S[A_THANG], S[A_THERR] = il.thrust_angle, il.thrust_error_angle
    S[A_FFS], S[A_MIX] = il.feedforward_scalar, il.throttle_rpy_mix
    S[M_THRIN], S[M_THRF], S[M_AVGMAX] = m.throttle_in, m.throttle_filter, m.throttle_avg_max
    S[M_HOVER] = m.throttle_hover
    S[M_TOUT : M_TOUT + 4] = m.thrust_out
    S[M_ACT : M_ACT + 4] = m.actuator
    S[M_THROUT] = m.throttle_out
    return S, P
