"""System identification from a flight log (``companion identify``): the inner loop per axis, the
hover throttle and thrust slope, the mocap and telemetry delays, the cable length, the body drag.

Models and methods (pure numpy, no I/O):

- **Attitude / thrust response**: first order after a pure delay, ``x_dot = w (u(t - d) - x)``,
  the model of ``plant.inner_loop: identified``. With the set point held over each log sample of
  period ``h`` and ``d = (n + f) h``, its exact discretisation is

      x[k+1] = a x[k] + a^(1-f) (1 - a^f) u[k-n-1] + (1 - a^(1-f)) u[k-n],   a = exp(-w h).

  A least-squares fit of that ARX form for each whole delay ``n`` gives a start (``w`` from
  ``a``, ``f`` from the coefficient of ``u[k-n]``), then a grid of output-error simulations around
  it (``y = K x(u; w, d) + c``, with gain ``K`` and offset ``c`` solved in closed form per grid
  point) picks the best ``w`` and ``d``. Output error is unbiased by measurement noise on ``y``.
- **Two views of the attitude**: the set point against the attitude the autopilot reports
  (``att_q``) gives the loop as the companion sees it: inner loop + set-point transport +
  telemetry delay. The tilt of the thrust that mocap shows (the thrust vector is
  ``m_Q a_Q + m_L a_L - m_A g e3`` of both bodies' accelerations, the cable being internal)
  against that reported attitude gives ``mocap_latency - attitude_delay``, a pure lag (fitted
  on a 0.5 ms grid; about +-2 ms at 0.5 mm of mocap noise, so below 3 ms it is taken as 0).
  The inner loop cannot be split from the telemetry delay without a shared clock, which only
  the autopilot's own log gives (its set point and attitude on one clock: the inner loop
  alone; the set-point transport delay is then taken as 0). Without it, the later path holds
  the difference and the inner loop the rest: the companion sees the same loop either way.
- **Thrust**: ``T = (m_A g - m_Q a_Qz - m_L a_Lz) / cos(tilt)``, NED; the hover throttle is the
  mean throttle over the mean thrust times the weight (linear through zero, as both firmwares
  scale); the doublets' local slope against that line measures the curvature.
- **Cable length**: the median of ``|p_L - p_Q|`` from mocap, with its spread.
- **Body drag** (:func:`fit_body_drag`): the horizontal force balance ``F_h + T b3_h = -c v_Q,h``
  of the rigid body's linear drag (companion/model/rigid_body.py), from the mission's legs;
  every other fit sees only the hold before them.

Every fit reports R^2, the residual rms, the number of samples and the excitation it saw (the
input's standard deviation). The second differences of mocap positions are noisy: the input and
output of the mocap-based fits pass through the same low-pass, which leaves an LTI relation
between them unchanged.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from companion.model.inner_loop.identified import second_order_hold

if TYPE_CHECKING:  # containers only: this module reads no file
    from companion.runtime.aplog import AutopilotLog
    from companion.runtime.logread import FlightLogData

G_DEFAULT = 9.81
MAX_DELAY_S = 0.25
MAX_LAG_S = 0.1
GRID = 13  # points per parameter of each output-error grid (refined 4x per round)
MIN_EXCITATION_DEG = 0.5  # std of the set point's angle over the window
MIN_EXCITATION_THRUST = 0.005  # std of the normalised thrust
MIN_HOVER_S = 2.0
WARMUP_S = 1.5
# The mocap path splits the delays only when it is this clear.
MIN_R2_DELAY_SPLIT = 0.95
MAX_DELAY_SPLIT_SPREAD_S = 0.005
# The mocap lag's accuracy at 0.5 mm mocap noise and 4 deg doublets (+-2 ms measured).
LAG_RESOLUTION_S = 0.003
MIN_DRAG_DEG_PER_MS = 2.5  # deg of tilt per m/s: a 1 kg vehicle with 0.4 N/(m/s) of drag
RP = ("roll", "pitch")
MIN_R2_WRITE = 0.9  # a fit below this is reported, not written
MAX_DAMPING_SECOND = 2.5  # above: the fit is a first order in disguise (poles 10x apart)
# The second order is written only if it leaves less than this fraction of the first order's
# unexplained variance (PX4's loop, clean: 23 %; with SIH's noise: 75 %; a first order: ~100 %).
MIN_SECOND_GAIN = 0.85
MIN_R2_CLEAN = 0.99  # a telemetry fit this good gives the loop's shape (else the mocap tilt)
MAX_BANDWIDTH = 200.0  # plant.identified's bound
MOCAP_LOWPASS_HZ = 2.5
MOCAP_HIGHPASS_HZ = 0.3
THRUST_LOWPASS_HZ = 5.0
# Body drag (fit_body_drag): the force balance on a low-pass this slow (the drag is the slow
# band's physics; the doublets' fast band would only add the attitude paths' misalignment) and a
# high-pass below the legs' band (slow external forces, e.g. the paper's 0.25-0.5 rad/s Delta_q,
# are not drag: without it px4-sih's 0.5 N/(m/s) came out 0.50 +- 0.21, with it 0.49 +- 0.05),
# written only when the horizontal speed peaked at this much (m/s, 1 Hz low-pass: the mission's
# legs reach ~1.3, the doublets' drift ~0.2) and with a 1-sigma within this fraction of the value
# (or this absolute floor, N/(m/s)).
DRAG_LOWPASS_HZ = 1.0
DRAG_HIGHPASS_HZ = 0.1
MIN_DRAG_SPEED = 0.8
MAX_DRAG_REL_SIGMA = 0.2
MAX_DRAG_ABS_SIGMA = 0.03
# The legs: from the first sample faster than LEG_SPEED (m/s, horizontal, 1 Hz low-pass), less
# LEG_MARGIN_S, when at least MIN_FIT_S of flight comes before them.
LEG_SPEED = 0.4
LEG_MARGIN_S = 1.0
MIN_FIT_S = 10.0
# The telemetry delay is written only this well determined (1-sigma, s); worse is reported and
# left to the configuration below the vehicle file (the estimator's error, when the autopilot
# controls its own estimate, biases it: px4-sih 34 +- 21 ms for a true 4 ms).
MAX_TELEMETRY_DELAY_SIGMA_S = 0.01


class IdentifyError(ValueError):
    """The log cannot give a fit; ``str()`` is one line naming what is missing."""


@dataclass
class AxisFit:
    """One first-order (``damping`` None) or second-order + delay fit and its quality; ``sigma``:
    the 1-sigma uncertainty of each fitted parameter (bandwidth_rad_s, damping, delay_s; from
    the fit's Jacobian, the residual's correlation time counted), empty when not computed."""

    axis: str
    source: str  # what the output was: "telemetry", "mocap", "autopilot log"
    bandwidth_rad_s: float
    delay_s: float
    gain: float
    r2: float
    residual_rms: float
    samples: int
    excitation: float  # std of the input (deg for angles, normalised for thrust)
    unit: str
    damping: float | None = None
    sigma: dict[str, float] = field(default_factory=dict)
    held: str = ""  # what was held rather than fitted (e.g. "bandwidth, damping from mocap")

    def line(self) -> str:
        sg = self.sigma

        def pm(key: str, k: float = 1.0, fmt: str = ".2f") -> str:
            return f" +-{k * sg[key]:{fmt}}" if key in sg else ""

        order = "1st" if self.damping is None else "2nd"
        zeta = "" if self.damping is None else f", damping {self.damping:.2f}{pm('damping')}"
        held = f" [{self.held} held]" if self.held else ""
        return (
            f"{self.axis:6s} ({self.source}, {order} order){held}: bandwidth "
            f"{self.bandwidth_rad_s:6.2f}{pm('bandwidth_rad_s')} rad/s{zeta}, delay "
            f"{1e3 * self.delay_s:5.1f}{pm('delay_s', 1e3, '.1f')} ms, gain {self.gain:.3f}; "
            f"R^2 {self.r2:.4f}, residual {self.residual_rms:.3g} {self.unit} rms, "
            f"{self.samples} samples, excitation {self.excitation:.3g} {self.unit} std"
        )


@dataclass
class LagFit:
    """``y(t) = K x(t - lag) + c``: one measurement of a signal against another."""

    axis: str
    lag_s: float
    gain: float
    r2: float
    residual_rms: float
    samples: int
    unit: str
    extra_coef: float = 0.0  # the nuisance regressor's coefficient (x scale), 0 without one
    drag: bool = False  # fitted with the body drag's velocity

    def line(self) -> str:
        drag = f", drag {self.extra_coef:+.2f} {self.unit}/(m/s) fitted" if self.drag else ""
        return (
            f"{self.axis:6s} (mocap tilt vs telemetry): lag {1e3 * self.lag_s:+5.1f} ms, gain "
            f"{self.gain:.3f}{drag}; R^2 {self.r2:.4f}, residual {self.residual_rms:.3g} "
            f"{self.unit} rms, {self.samples} samples"
        )


def fit_lag(
    x: np.ndarray,
    y: np.ndarray,
    h: float,
    axis: str,
    extra: np.ndarray | None = None,
    scale: float = 1.0,
    max_lag: float = MAX_LAG_S,
    unit: str = "deg",
) -> LagFit:
    """The lag (s, either sign, 0.5 ms grid then a parabola) of ``y`` behind ``x``, with gain,
    offset and an optional nuisance regressor ``extra``; ``x`` interpolated linearly."""
    t = np.arange(x.size) * h
    k0, k1 = int(WARMUP_S / h), x.size - int(max_lag / h) - 2
    if k1 - k0 < 100:
        raise IdentifyError("too few samples for the mocap lag")
    yy = y[k0:k1] - y[k0:k1].mean()
    sst = float(yy @ yy)
    e = None if extra is None else extra[k0:k1] - extra[k0:k1].mean()
    taus = np.arange(-max_lag, max_lag + 1e-12, 0.0005)
    ssr = np.empty(taus.size)
    gains = np.empty(taus.size)
    coefs = np.zeros(taus.size)
    for j, tau in enumerate(taus):
        xs = np.interp(t[k0:k1] - tau, t, x)
        xs = xs - xs.mean()
        A = xs[:, None] if e is None else np.column_stack([xs, e])
        coef, *_ = np.linalg.lstsq(A, yy, rcond=None)
        r = yy - A @ coef
        ssr[j], gains[j] = float(r @ r), float(coef[0])
        if e is not None:
            coefs[j] = float(coef[1])
    i = int(np.argmin(ssr))
    lag = float(taus[i])
    if 0 < i < taus.size - 1:  # parabola through the three best
        a, b, c = ssr[i - 1], ssr[i], ssr[i + 1]
        den = a - 2 * b + c
        if den > 0:
            lag += 0.5 * (a - c) / den * (taus[1] - taus[0])
    n = k1 - k0
    return LagFit(
        axis,
        lag,
        gains[i],
        1.0 - ssr[i] / sst if sst > 0 else 0.0,
        math.sqrt(ssr[i] / n) * scale,
        n,
        unit,
        coefs[i] * scale,
        e is not None,
    )


@dataclass
class DragFit:
    """``F_h + T b3_h(att) = -c v_h + tau d(T b3_h)/dt + bias``: the vehicle's linear body drag
    ``c`` (N/(m/s)) from the horizontal force balance (mocap force against the thrust along the
    reported attitude); ``tau_s``: the attitude's misalignment against the positions."""

    drag_n_per_ms: float
    sigma: float  # 1-sigma, N/(m/s)
    r2: float  # of the drag term in the balance's residual
    residual_rms: float  # N
    speed_std: float  # horizontal speed's rms over the window (before the filters), m/s
    speed_max: float  # m/s
    samples: int
    tau_s: float = 0.0  # the attitude's alignment used (fit_body_drag's lag_s)

    def line(self) -> str:
        return (
            f"body drag {self.drag_n_per_ms:.3f} +-{self.sigma:.3f} N/(m/s) (horizontal force "
            f"balance: R^2 {self.r2:.3f}, residual {self.residual_rms:.3g} N rms, speed "
            f"rms {self.speed_std:.2f} m/s, max {self.speed_max:.2f} m/s, attitude aligned by "
            f"{1e3 * self.tau_s:+.1f} ms, {self.samples} samples)"
        )


def fit_body_drag(
    pQ: np.ndarray,
    pL: np.ndarray,
    att_euler: np.ndarray,
    h: float,
    quad_mass: float,
    load_mass: float,
    gravity: float,
    lag_s: float = 0.0,
) -> DragFit:
    """The linear body drag ``c`` of ``F = -T b3 - c v_Q`` (NED; the rigid body's model,
    companion/model/rigid_body.py): ``F = m_Q a_Q + m_L a_L - m_A g e3`` from both bodies' mocap
    positions (the cable internal), ``b3`` the body z axis of the reported attitude, ``T = |F|``,
    the attitude taken ``-lag_s`` later (``lag_s``: the mocap tilt's lag behind the telemetry,
    :func:`fit_lag`; a misalignment ``tau`` leaves ``tau d(T b3)/dt`` in the balance, which over
    a leg correlates with the velocity by ``-integral a^2``: ardupilot-quad's 0.8 N/(m/s) came out
    0.92 unaligned, 3 kg x 14 ms x 2.8 1/s^2).
    The horizontal residual ``F_h + T b3_h`` regressed on ``v_Q,h`` (both axes, an offset each:
    the estimate's bias), everything through the same low-pass. The thrust direction is the
    attitude itself, so no inner-loop model enters; the estimate's error is noise here (it does
    not follow the velocity), and the mission's legs give the speed. The load's own drag
    (``plant.load_drag``, quadratic, ~1 % of the vehicle's on the presets) is left in."""
    lp = DRAG_LOWPASS_HZ
    pQ_f = _lowpass(pQ, h, lp)
    pL_f = _lowpass(pL, h, lp)
    aQ = np.gradient(np.gradient(pQ_f, h, axis=0), h, axis=0)
    aL = np.gradient(np.gradient(pL_f, h, axis=0), h, axis=0)
    F = quad_mass * aQ + load_mass * aL
    F[:, 2] -= (quad_mass + load_mass) * gravity
    T = np.linalg.norm(F, axis=1)
    if lag_s != 0.0:  # the attitude of the positions' instant: ``lag_s`` later in the log
        t = np.arange(att_euler.shape[0]) * h
        att_euler = np.column_stack(
            [np.interp(t - lag_s, t, att_euler[:, j]) for j in range(att_euler.shape[1])]
        )
    r_, p_, y_ = att_euler[:, 0], att_euler[:, 1], att_euler[:, 2]
    b3 = np.column_stack(
        [
            np.cos(y_) * np.sin(p_) * np.cos(r_) + np.sin(y_) * np.sin(r_),
            np.sin(y_) * np.sin(p_) * np.cos(r_) - np.cos(y_) * np.sin(r_),
        ]
    )
    Tb = _lowpass(T[:, None] * b3, h, lp)
    v = np.gradient(pQ_f, h, axis=0)[:, :2]
    rr = F[:, :2] + Tb
    v_raw = v
    if DRAG_HIGHPASS_HZ > 0.0:
        rr, v = _highpass(rr, h, DRAG_HIGHPASS_HZ), _highpass(v, h, DRAG_HIGHPASS_HZ)
    k0 = int(2.0 * WARMUP_S / h)
    k1 = pQ.shape[0] - 2
    if k1 - k0 < 100:
        raise IdentifyError("too few samples for the body drag")
    r = rr[k0:k1] - rr[k0:k1].mean(axis=0)
    vv = v[k0:k1] - v[k0:k1].mean(axis=0)
    num, den = float(np.sum(r * vv)), float(np.sum(vv * vv))
    c = -num / den if den > 0 else 0.0
    res = r + c * vv
    ssr, sst = float(np.sum(res * res)), float(np.sum(r * r))
    n = res.shape[0]
    ct = 0.5 * (_corr_time(res[:, 0]) + _corr_time(res[:, 1]))
    sig = math.sqrt(ssr / max(2 * n - 3, 1) * ct / den) if den > 0 else math.inf
    speed = np.linalg.norm(v_raw[k0:k1], axis=1)
    return DragFit(
        drag_n_per_ms=c,
        sigma=sig,
        r2=1.0 - ssr / sst if sst > 0 else 0.0,
        residual_rms=math.sqrt(ssr / (2 * n)),
        speed_std=float(np.sqrt(np.mean(np.sum(v_raw[k0:k1] ** 2, axis=1)))),
        speed_max=float(speed.max()),
        samples=int(n),
        tau_s=lag_s,
    )


@dataclass
class IdentifyResult:
    """Everything ``companion identify`` found."""

    sample_s: float
    duration_s: float
    attitude: dict[str, AxisFit]  # roll, pitch, yaw against the telemetry (or autopilot log)
    mocap: dict[str, LagFit]  # roll, pitch: the mocap thrust tilt against the telemetry
    via_mocap: dict[str, AxisFit]  # roll, pitch: set point -> mocap tilt (a noisy telemetry)
    thrust: AxisFit | None
    inner: dict[str, tuple[float, float]]  # axis -> (bandwidth, delay) for plant.identified
    hover_throttle: float
    hover_samples: int
    thrust_slope_ratio: float | None  # local dT/du over T/u at hover: 1 = linear through zero
    mocap_latency_s: float
    attitude_noise_deg: float | None  # the reported attitude's error, when the mocap path fit
    attitude_delay_s: float
    delay_note: str
    cable_length_m: float
    cable_spread_m: float  # half the 5-95 % range
    cable_samples: int
    notes: list[str] = field(default_factory=list)
    # Second order (order 2): every fit by name ("telemetry roll", "mocap pitch (delay)": the
    # delay alone with the loop's shape held), the damping of each written second-order axis,
    # and the 1-sigma of each written parameter ("roll.bandwidth_rad_s", "attitude_delay_s").
    second: dict[str, AxisFit] = field(default_factory=dict)
    damping: dict[str, float] = field(default_factory=dict)
    sigma: dict[str, float] = field(default_factory=dict)
    # The vehicle's linear body drag (fit_body_drag); ``body_drag_written``: good enough for the
    # vehicle file (plant.rigid_body.body_drag). ``attitude_delay_written``: idem for the
    # telemetry delay (False: its 1-sigma exceeds MAX_TELEMETRY_DELAY_SIGMA_S).
    drag: DragFit | None = None
    body_drag_written: bool = False
    attitude_delay_written: bool = True

    def as_dict(self) -> dict:
        d = asdict(self)
        d["inner"] = {
            k: {"bandwidth_rad_s": v[0], "delay_s": v[1], "damping": self.damping.get(k)}
            for k, v in self.inner.items()
        }
        return d


# --------------------------------------------------------------------------------- the fit
def _lowpass(x: np.ndarray, h: float, hz: float, stages: int = 4) -> np.ndarray:
    """Cascaded first-order low-passes (causal, along axis 0), started at the first sample.
    Four stages fall at 80 dB/decade, faster than a second difference lifts white position
    noise (40 dB/decade), so the acceleration noise stays bounded."""
    a = 1.0 - math.exp(-2.0 * math.pi * hz * h)
    y = np.array(x, dtype=float)
    acc = y[0].copy() if y.ndim > 1 else float(y[0])
    accs = [acc] * stages if y.ndim == 1 else [y[0].copy() for _ in range(stages)]
    for i in range(y.shape[0]):
        v = y[i]
        for j in range(stages):
            accs[j] = accs[j] + a * (v - accs[j])
            v = accs[j]
        y[i] = v
    return y


def _highpass(x: np.ndarray, h: float, hz: float, stages: int = 3) -> np.ndarray:
    """``x`` minus its cascaded low-pass: removes the slow band (bias, the position loop's
    compensation of slow disturbances), along axis 0."""
    y = np.array(x, dtype=float)
    for _ in range(stages):
        y = y - _lowpass(y, h, hz, stages=1)
    return y


def _arx_start(u: np.ndarray, y: np.ndarray, h: float, n_max: int) -> tuple[float, float]:
    """(bandwidth, delay) of the best equation-error fit over whole delays 0..n_max."""
    best: tuple[float, int, np.ndarray] | None = None
    N = y.size
    for n in range(n_max + 1):
        k0 = n + 1
        if N - k0 < 20:
            break
        m = N - 1 - k0
        A = np.column_stack([y[k0 : N - 1], u[0:m], u[1 : m + 1], np.ones(m)])
        b = y[k0 + 1 : N]
        coef, *_ = np.linalg.lstsq(A, b, rcond=None)
        ssr = float(np.sum((A @ coef - b) ** 2))
        if best is None or ssr < best[0]:
            best = (ssr, n, coef)
    if best is None:
        raise IdentifyError("too few samples for a fit")
    _, n, coef = best
    a = float(min(max(coef[0], 1e-6), 1.0 - 1e-6))
    w = -math.log(a) / h
    b2 = float(coef[2])
    f = 0.0
    if 0.0 < b2 < 1.0 - a:
        f = 1.0 - math.log(1.0 - b2) / math.log(a)
    f = min(max(f, 0.0), 1.0)
    return w, (n + f) * h


def _simulate(u: np.ndarray, h: float, w: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Responses (C, N) of the first order + delay to ``u`` for C candidates, from rest."""
    N = u.size
    a = np.exp(-w * h)
    n = np.floor(d / h + 1e-9).astype(int)
    f = d / h - n
    a1f = a ** (1.0 - f)
    b1 = a1f - a
    b2 = 1.0 - a1f
    # Time-major (N, C): each step of the recursion reads and writes one contiguous row.
    idx = np.arange(N)[:, None] - n[None, :]
    u0 = np.where(idx >= 0, u[np.clip(idx, 0, N - 1)], 0.0)
    u1 = np.where(idx >= 1, u[np.clip(idx - 1, 0, N - 1)], 0.0)
    v = u1 * b1[None, :] + u0 * b2[None, :]
    x = np.zeros(w.size)
    out = np.empty((N, w.size))
    for k in range(N):
        out[k] = x
        x = a * x + v[k]
    return out.T


def fit_first_order_delay(
    u: np.ndarray,
    y: np.ndarray,
    h: float,
    axis: str,
    source: str,
    unit: str,
    scale: float = 1.0,
    max_delay: float = MAX_DELAY_S,
    extra: np.ndarray | None = None,
    bandwidth: float | None = None,
) -> AxisFit:
    """Fit ``y = K x + c``, ``x`` the first order + delay response to ``u`` (sampled every ``h``
    s; the input held over each sample). ``scale`` converts the units for the report;
    ``extra`` (n, m): nuisance regressors fitted alongside (e.g. the body drag's velocity);
    ``bandwidth``: held at this value, only the delay (and gain, offset) fitted."""
    u = np.asarray(u, float) - float(np.mean(u[:10]))
    y_all = np.asarray(y, float)
    w0, d0 = _arx_start(u, y_all - float(np.mean(y_all[:10])), h, int(max_delay / h))
    # The simulation starts from rest, the vehicle did not: the first WARMUP_S are not scored.
    k0 = min(int(WARMUP_S / h), y_all.size // 4)
    y = y_all[k0:]
    E = None
    if extra is not None:
        E = np.asarray(extra, float).reshape(y_all.size, -1)[k0:]
        E = E - E.mean(axis=0)
    w0 = min(max(w0, 0.3), 300.0)
    if bandwidth is not None:
        w0 = bandwidth
        d0 = 0.5 * max_delay
    sst = float(np.sum((y - y.mean()) ** 2))
    span_w, span_d = 0.5, 4.0 * h
    nw = GRID
    if bandwidth is not None:
        span_w, span_d, nw = 0.0, 0.5 * max_delay, 1
    best = None
    for _ in range(8):
        ws = w0 * np.exp(np.linspace(-span_w, span_w, nw))
        ds = np.clip(d0 + np.linspace(-span_d, span_d, GRID), 0.0, max_delay)
        W, D = np.meshgrid(ws, ds, indexing="ij")
        X = _simulate(u, h, W.ravel(), D.ravel())[:, k0:]
        Xc = X - X.mean(axis=1, keepdims=True)
        yc = y - y.mean()
        if E is None:
            sxx = np.sum(Xc * Xc, axis=1)
            sxy = Xc @ yc
            K = np.where(sxx > 0, sxy / np.maximum(sxx, 1e-300), 0.0)
            ssr = sst - K * sxy
        else:
            # y = K x + E beta + c per candidate: normal equations of [x, E] (centred).
            m = E.shape[1]
            A = np.empty((Xc.shape[0], m + 1, m + 1))
            A[:, 0, 0] = np.sum(Xc * Xc, axis=1)
            A[:, 0, 1:] = A[:, 1:, 0] = Xc @ E
            A[:, 1:, 1:] = E.T @ E
            bvec = np.empty((Xc.shape[0], m + 1))
            bvec[:, 0] = Xc @ yc
            bvec[:, 1:] = E.T @ yc
            sol = np.linalg.solve(A + 1e-12 * np.eye(m + 1), bvec[:, :, None])[:, :, 0]
            K = sol[:, 0]
            ssr = sst - np.sum(sol * bvec, axis=1)
        i = int(np.argmin(ssr))
        best = (float(ssr[i]), float(W.ravel()[i]), float(D.ravel()[i]), float(K[i]))
        iw, idd = divmod(i, ds.size)
        at_edge = (ws.size > 1 and iw in (0, ws.size - 1)) or (
            idd in (0, ds.size - 1) and 0.0 < ds[idd] < max_delay
        )
        w0, d0 = best[1], best[2]
        if not at_edge:
            span_w, span_d = span_w / 4.0, span_d / 4.0
            if span_d < 2e-5:
                break
    assert best is not None
    ssr, w, d, K = best
    r2 = 1.0 - ssr / sst if sst > 0 else 0.0
    return AxisFit(
        axis,
        source,
        w,
        d,
        K,
        r2,
        math.sqrt(max(ssr, 0.0) / y.size) * scale,
        int(y.size),
        float(np.std(u[k0:])) * scale,
        unit,
    )


def second_order_filter(w: float, zeta: float, d: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of ``scipy.signal.lfilter`` for the second order ``w^2 / (s^2 + 2 zeta w s + w^2)``
    after the delay ``d = (n + f) h``, exact for an input held over each sample (the model of
    companion/model/inner_loop/identified.py): ``x[k+1] = Phi x[k] + G0 u[k-n] + G1 u[k-n-1]``,
    ``G0 = Gamma((1-f) h)``, ``G1 = exp(A (1-f) h) Gamma(f h)``, ``y[k] = x1[k]``."""
    n = int(math.floor(d / h + 1e-9))
    f = d / h - n
    phi, _ = second_order_hold(w, zeta, h)
    ea, g0 = second_order_hold(w, zeta, (1.0 - f) * h)
    _, gf = second_order_hold(w, zeta, f * h)
    g1 = ea @ gf
    p11, p12, p22 = phi[0, 0], phi[0, 1], phi[1, 1]
    b = np.zeros(n + 4)
    b[n + 1] = g0[0]
    b[n + 2] = g1[0] - p22 * g0[0] + p12 * g0[1]
    b[n + 3] = -p22 * g1[0] + p12 * g1[1]
    a = np.array([1.0, -(phi[0, 0] + phi[1, 1]), phi[0, 0] * phi[1, 1] - phi[0, 1] * phi[1, 0]])
    del p11
    return b, a


def _corr_time(r: np.ndarray) -> float:
    """Integrated correlation time (samples) of the residual ``r``: 1 + 2 sum of its
    autocorrelation up to where it first falls below 0.05 (white noise: 1)."""
    r = r - r.mean()
    n = r.size
    spec = np.fft.rfft(r, 2 * n)
    ac = np.fft.irfft(spec * np.conj(spec))[:n]
    if ac[0] <= 0:
        return 1.0
    ac = ac / ac[0]
    below = np.flatnonzero(ac < 0.05)
    m = int(below[0]) if below.size else n
    return float(max(1.0, 1.0 + 2.0 * np.sum(ac[1:m])))


def fit_second_order_delay(
    u: np.ndarray,
    y: np.ndarray,
    h: float,
    axis: str,
    source: str,
    unit: str,
    scale: float = 1.0,
    max_delay: float = MAX_DELAY_S,
    start: AxisFit | None = None,
    hold: tuple[float, float] | None = None,
    extra: np.ndarray | None = None,
) -> AxisFit:
    """Fit ``y = K x + c``, ``x`` the second order + delay response to ``u`` (sampled every ``h``
    s, held over each sample): natural frequency, damping and delay by least squares (output
    error, ``K`` and ``c`` solved in closed form inside), from starts derived from the first-order
    fit ``start`` (the same starts idea as design/inner.py's step fit). ``hold`` = (w, zeta):
    only the delay (and ``K``, ``c``) is fitted, the same attitude through another path."""
    from scipy.optimize import least_squares
    from scipy.signal import lfilter

    u = np.asarray(u, float) - float(np.mean(u[:10]))
    y_all = np.asarray(y, float)
    k0 = min(int(WARMUP_S / h), y_all.size // 4)
    yv = y_all[k0:]
    yc = yv - yv.mean()
    sst = float(yc @ yc)

    def sim(w: float, z: float, d: float) -> np.ndarray:
        b, a = second_order_filter(w, z, d, h)
        x = lfilter(b, a, u)[k0:]
        return x - x.mean()

    E = None
    if extra is not None:  # nuisance regressors (the body drag's velocity), fitted alongside
        E = np.asarray(extra, float).reshape(y_all.size, -1)[k0:]
        E = E - E.mean(axis=0)

    def res_of(x: np.ndarray) -> tuple[np.ndarray, float]:
        if E is None:
            sxx = float(x @ x)
            K = float(x @ yc) / sxx if sxx > 0 else 0.0
            return yc - K * x, K
        A = np.column_stack([x, E])
        coef, *_ = np.linalg.lstsq(A, yc, rcond=None)
        return yc - A @ coef, float(coef[0])

    if hold is not None:
        w_h, z_h = hold

        def r1(p: np.ndarray) -> np.ndarray:
            return res_of(sim(w_h, z_h, float(p[0])))[0]

        best = None
        for d0 in np.linspace(0.0, max_delay, 11):
            r = least_squares(r1, [d0], bounds=([0.0], [max_delay]), x_scale=[0.01])
            if best is None or r.cost < best.cost:
                best = r
        assert best is not None
        w, z, d = w_h, z_h, float(best.x[0])
        names = ("delay_s",)
        jac = best.jac
    else:
        if start is None:
            start = fit_first_order_delay(u, y_all, h, axis, source, unit, scale, max_delay)
        w1, d1 = start.bandwidth_rad_s, start.delay_s
        lo = [math.log(0.3), 0.05, 0.0]
        hi = [math.log(MAX_BANDWIDTH * 1.5), 5.0, max_delay]

        def r3(p: np.ndarray) -> np.ndarray:
            return res_of(sim(math.exp(p[0]), float(p[1]), float(p[2])))[0]

        best = None
        for kw, z0, kd in ((2.0, 1.0, 0.5), (1.5, 0.6, 0.3), (3.0, 1.5, 0.7), (1.2, 0.4, 0.1)):
            p0 = [math.log(min(max(kw * w1, 0.5), MAX_BANDWIDTH)), z0, max(0.0, d1 - kd / w1)]
            p0 = [min(max(p0[i], lo[i] + 1e-6), hi[i] - 1e-6) for i in range(3)]
            r = least_squares(r3, p0, bounds=(lo, hi), x_scale=[0.1, 0.1, 0.01])
            if best is None or r.cost < best.cost:
                best = r
        assert best is not None
        w, z, d = math.exp(best.x[0]), float(best.x[1]), float(best.x[2])
        names = ("bandwidth_rad_s", "damping", "delay_s")
        jac = best.jac.copy()
        jac[:, 0] /= w  # d/d(log w) -> d/dw
    resid, K = res_of(sim(w, z, d))
    ssr = float(resid @ resid)
    n = yv.size
    sigma: dict[str, float] = {}
    try:
        cov = np.linalg.inv(jac.T @ jac) * ssr / max(n - len(names) - 2, 1) * _corr_time(resid)
        sigma = {k: float(math.sqrt(max(cov[i, i], 0.0))) for i, k in enumerate(names)}
    except np.linalg.LinAlgError:
        pass
    return AxisFit(
        axis,
        source,
        w,
        d,
        K,
        1.0 - ssr / sst if sst > 0 else 0.0,
        math.sqrt(ssr / n) * scale,
        int(n),
        float(np.std(u[k0:])) * scale,
        unit,
        damping=z,
        sigma=sigma,
        held="bandwidth, damping" if hold is not None else "",
    )


# ------------------------------------------------------------------------- the flight log
REQUIRED_COLUMNS = (
    "t",
    *[f"sp_q{a}" for a in "wxyz"],
    "sp_thrust",
    *[f"att_q{a}" for a in "wxyz"],
    *[f"p_{b}_{a}" for b in ("L", "Q") for a in "xyz"],
)


def _euler(q: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (w, x, y, z) -> (n, 3) roll, pitch, yaw (rad, ZYX), yaw unwrapped."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return np.column_stack([roll, pitch, yaw])


def _resample(t: np.ndarray, x: np.ndarray, tg: np.ndarray, hold: bool) -> np.ndarray:
    """Columns of ``x`` on the uniform grid ``tg``: held (a set point) or interpolated."""
    if hold:
        i = np.clip(np.searchsorted(t, tg + 1e-9, side="right") - 1, 0, t.size - 1)
        return x[i]
    return np.column_stack([np.interp(tg, t, x[:, j]) for j in range(x.shape[1])])


def _mocap_tilt(
    pQ: np.ndarray, pL: np.ndarray, yaw: np.ndarray, h: float, m_Q: float, m_L: float, g: float
) -> tuple[np.ndarray, np.ndarray]:
    """Roll, pitch of the thrust direction (rad) and the thrust (N) from both bodies' mocap
    positions: the thrust vector is m_Q a_Q + m_L a_L - m_A g e3 (NED, cable internal)."""
    aQ = np.zeros_like(pQ)
    aL = np.zeros_like(pL)
    aQ[1:-1] = (pQ[2:] - 2 * pQ[1:-1] + pQ[:-2]) / (h * h)
    aL[1:-1] = (pL[2:] - 2 * pL[1:-1] + pL[:-2]) / (h * h)
    aQ[0], aQ[-1], aL[0], aL[-1] = aQ[1], aQ[-2], aL[1], aL[-2]
    f = m_Q * aQ + m_L * aL
    f[:, 2] -= (m_Q + m_L) * g
    b3 = -f / np.linalg.norm(f, axis=1, keepdims=True)  # body z axis (down through the belly)
    c, s = np.cos(yaw), np.sin(yaw)
    bx = c * b3[:, 0] + s * b3[:, 1]
    by = -s * b3[:, 0] + c * b3[:, 1]
    roll = np.arctan2(-by, np.hypot(bx, b3[:, 2]))
    pitch = np.arctan2(bx, b3[:, 2])
    return np.column_stack([roll, pitch]), np.linalg.norm(f, axis=1)


@dataclass
class LogSeries:
    """The engaged part of a flight log on a uniform grid."""

    t: np.ndarray
    h: float
    sp_euler: np.ndarray  # (n, 3) rad
    sp_thrust: np.ndarray
    att_euler: np.ndarray  # (n, 3) rad
    p_Q: np.ndarray
    p_L: np.ndarray
    # How old the mocap frame in use was (s, per row; None: the log has no exposure stamps).
    exposure_age: np.ndarray | None = None
    att_period: float = 0.0  # the reported attitude's update period (s), from its changes


def log_series(data: FlightLogData, where: str = "flight log") -> LogSeries:
    """The rows where a set point was sent and the attitude and both bodies were measured,
    engaged, resampled on the median period. IdentifyError names what is missing."""
    missing = [c for c in REQUIRED_COLUMNS if c not in data.num]
    if missing:
        raise IdentifyError(
            f"{where}: no column {', '.join(missing)} (not a companion flight log?)"
        )
    t = data.t
    sp_q = np.column_stack([data.col(f"sp_q{a}") for a in "wxyz"])
    att_q = np.column_stack([data.col(f"att_q{a}") for a in "wxyz"])
    thr = data.col("sp_thrust")
    pQ, pL = data.vec("p_Q"), data.vec("p_L")
    ok = np.isfinite(t) & np.isfinite(thr)
    for a in (sp_q, att_q, pQ, pL):
        ok &= np.all(np.isfinite(a), axis=1)
    phase = data.text.get("phase")
    if phase:
        ok &= np.array([p == "ENGAGED" for p in phase])
    idx = np.flatnonzero(ok)
    if idx.size < 100:
        raise IdentifyError(
            f"{where}: {idx.size} engaged rows with a set point, a measured attitude and both "
            "bodies' mocap positions (need >= 100)"
        )
    # The longest run of consecutive good rows: a fit across a gap would see a step that was not.
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks + 1, [idx.size]])
    j = int(np.argmax(ends - starts))
    sel = idx[starts[j] : ends[j]]
    ts = t[sel]
    dts = np.diff(ts)
    h = float(np.median(dts))
    if not h > 0:
        raise IdentifyError(f"{where}: the time column t does not increase")
    tg = np.arange(ts[0], ts[-1] + 0.5 * h, h)
    age: np.ndarray | None = None
    if "mocap_exposure_age_ms" in data.num:
        a = data.col("mocap_exposure_age_ms")[sel] * 1e-3
        if np.all(np.isfinite(a)) and np.all(a >= 0.0):
            age = _resample(ts, a[:, None], tg, hold=True)[:, 0]
    changed = np.any(np.diff(att_q[sel], axis=0) != 0.0, axis=1)
    att_period = float((ts[-1] - ts[0]) / max(int(changed.sum()), 1))
    return LogSeries(
        tg,
        h,
        _resample(ts, _euler(sp_q[sel]), tg, hold=True),
        _resample(ts, thr[sel, None], tg, hold=True)[:, 0],
        _resample(ts, _euler(att_q[sel]), tg, hold=False),
        _resample(ts, pQ[sel], tg, hold=False),
        _resample(ts, pL[sel], tg, hold=False),
        age,
        att_period,
    )


def _head(s: LogSeries, n: int) -> LogSeries:
    """The first ``n`` rows of ``s``."""
    age = None if s.exposure_age is None else s.exposure_age[:n]
    return LogSeries(
        s.t[:n], s.h, s.sp_euler[:n], s.sp_thrust[:n], s.att_euler[:n], s.p_Q[:n], s.p_L[:n],
        age, s.att_period,
    )  # fmt: skip


def identify_flight(
    data: FlightLogData,
    quad_mass: float,
    load_mass: float,
    gravity: float = G_DEFAULT,
    autopilot: tuple[AutopilotLog, float] | None = None,
    where: str = "flight log",
    order: int = 2,
) -> IdentifyResult:
    """All the fits of one flight log (see the module docstring); ``autopilot``: the autopilot's
    own log and the offset (s) of its boot clock from the flight log's ``t``."""
    s_all = log_series(data, where)
    # The mission's legs (fast horizontal flight after the doublets) are for the body drag; the
    # other fits see the flight before them, the hold with the doublets they were made for.
    s = s_all
    h = s.h
    notes: list[str] = []
    fast = np.flatnonzero(
        np.linalg.norm(np.gradient(_lowpass(s_all.p_Q, h, 1.0), h, axis=0)[:, :2], axis=1)
        > LEG_SPEED
    )
    fast = fast[fast > int(WARMUP_S / h)]
    if fast.size and fast[0] * h - LEG_MARGIN_S >= MIN_FIT_S:
        s = _head(s_all, int(fast[0] - LEG_MARGIN_S / h))
        notes.append(
            f"legs: from {s_all.t[fast[0]] - s_all.t[0]:.1f} s the vehicle flew faster than "
            f"{LEG_SPEED:g} m/s: the body drag from the whole flight, the other fits from the "
            f"first {s.t[-1] - s.t[0]:.1f} s"
        )
    deg = math.degrees(1.0)
    for i, ax in enumerate(("roll", "pitch")):
        exc = float(np.std(s.sp_euler[:, i])) * deg
        if exc < MIN_EXCITATION_DEG:
            raise IdentifyError(
                f"{where}: too little excitation on {ax}: the set point's std is {exc:.2f} deg "
                f"(need >= {MIN_EXCITATION_DEG} deg: fly the identification mission, "
                "mission.identify.enabled: true; docs/identify.md)"
            )
    # Hover: the vehicle nearly at rest.
    speed = np.linalg.norm(np.gradient(s.p_Q, h, axis=0), axis=1)
    hover = speed < 0.5
    if hover.sum() * h < MIN_HOVER_S:
        raise IdentifyError(
            f"{where}: no hover segment: the vehicle was below 0.5 m/s for {hover.sum() * h:.1f} s "
            f"of the engaged flight (need >= {MIN_HOVER_S:g} s)"
        )

    # 1. Set point -> reported attitude (roll, pitch, yaw).
    att: dict[str, AxisFit] = {}
    for i, ax in enumerate(("roll", "pitch", "yaw")):
        exc = float(np.std(s.sp_euler[:, i])) * deg
        if ax == "yaw" and exc < MIN_EXCITATION_DEG:
            notes.append(f"yaw: set point std {exc:.2f} deg, too little to fit: not identified")
            continue
        att[ax] = fit_first_order_delay(
            s.sp_euler[:, i], s.att_euler[:, i], h, ax, "telemetry", "deg", scale=deg
        )

    # 2. The tilt that mocap shows against the attitude the telemetry reports: the same
    # physical attitude through two delays; the lag between them is mocap minus telemetry.
    lp, hp = MOCAP_LOWPASS_HZ, MOCAP_HIGHPASS_HZ
    pQ_f = _lowpass(s.p_Q, h, lp)
    tilt, _ = _mocap_tilt(
        pQ_f, _lowpass(s.p_L, h, lp), s.att_euler[:, 2], h, quad_mass, load_mass, gravity
    )
    # Same band-pass on both sides: the low-pass against the acceleration noise, the high-pass
    # against the slow band where the position loop cancels disturbances (net force ~ 0).
    tilt = _highpass(tilt, h, hp)
    att_f = _highpass(_lowpass(s.att_euler[:, :2], h, lp), h, hp)
    # Body drag tilts the net force against the velocity, which looks like a lead: the lag is
    # also fitted with the velocity as a regressor, and the two must agree (below).
    vQ = np.gradient(pQ_f, h, axis=0)
    cy, sy = np.cos(s.att_euler[:, 2]), np.sin(s.att_euler[:, 2])
    v_h = (
        _highpass(cy * vQ[:, 0] + sy * vQ[:, 1], h, hp),
        _highpass(-sy * vQ[:, 0] + cy * vQ[:, 1], h, hp),
    )
    plain = {ax: fit_lag(att_f[:, i], tilt[:, i], h, ax, scale=deg) for i, ax in enumerate(RP)}
    dragf = {
        ax: fit_lag(att_f[:, i], tilt[:, i], h, ax, v_h[1 - i], scale=deg)
        for i, ax in enumerate(RP)
    }
    # The drag's coefficient is noise-biased by ~1 deg/(m/s) (the velocity and the tilt come
    # from the same positions): the drag fit is used only when the drag is clearly there.
    drag_coef = float(np.mean([abs(f.extra_coef) for f in dragf.values()]))
    mocap: dict[str, LagFit] = dragf if drag_coef > MIN_DRAG_DEG_PER_MS else plain

    # 2b. When the reported attitude is too noisy for a clean fit (an EKF's error of a degree or
    # two against 4 deg doublets), the set point against the mocap tilt (same band-pass) gives
    # the loop instead: its delay then includes the mocap latency.
    via_mocap: dict[str, AxisFit] = {}
    sp_bp = _highpass(_lowpass(s.sp_euler[:, :2], h, lp), h, hp)
    if order == 2 or any(att[a].r2 < MIN_R2_WRITE for a in RP):
        for i, ax in enumerate(RP):
            via_mocap[ax] = fit_first_order_delay(
                sp_bp[:, i], tilt[:, i], h, ax, "mocap", "deg", scale=deg
            )

    # 3. Thrust: throttle -> the thrust along the body axis (mocap accelerations).
    cos_t = np.cos(s.att_euler[:, 0]) * np.cos(s.att_euler[:, 1])
    m_A = quad_mass + load_mass
    # |m_Q a_Q + m_L a_L - m_A g e3|: the thrust's magnitude, on a wider low-pass than the tilt
    # (a thrust loop is faster than the attitude's; its excitation is larger against the noise).
    lpt = THRUST_LOWPASS_HZ
    pQ_t = _lowpass(s.p_Q, h, lpt)
    _, T = _mocap_tilt(
        pQ_t,
        _lowpass(s.p_L, h, lpt),
        s.att_euler[:, 2],
        h,
        quad_mass,
        load_mass,
        gravity,
    )
    thrust_fit: AxisFit | None = None
    slope_ratio: float | None = None
    if float(np.std(s.sp_thrust)) >= MIN_EXCITATION_THRUST:
        thrust_fit = fit_first_order_delay(
            _lowpass(s.sp_thrust, h, lpt),
            T,
            h,
            "thrust",
            "mocap",
            "N",
            extra=np.gradient(pQ_t[:, 2], h)[:, None],  # the body drag's vertical part
        )
        thrust_fit.excitation = float(np.std(s.sp_thrust))
        thrust_fit.unit = "N"
    else:
        notes.append(
            f"thrust: throttle std {np.std(s.sp_thrust):.4f}, too little for its dynamics and "
            "slope: the hover throttle alone is identified"
        )
    hv = hover & (cos_t > 0.9)
    u_mean = float(np.mean(s.sp_thrust[hv]))
    T_mean = float(np.mean(T[hv]))
    hover_throttle = u_mean * m_A * gravity / T_mean
    if thrust_fit is not None:
        slope_ratio = thrust_fit.gain * hover_throttle / (m_A * gravity)
        if abs(slope_ratio - 1.0) > 0.1:
            e = thrust_expo_of(slope_ratio, hover_throttle)
            notes.append(
                f"thrust: the slope at hover is {slope_ratio:.2f} x the line through zero: the "
                "thrust curve is not linear in the throttle (as T = T_max ((1 - e) u + e u^2): "
                f"e = {e:.2f}); the vehicle file keeps the linear model through the hover point"
            )

    # 4. Delays: mocap minus telemetry (roll and pitch agree if the model holds).
    lags = [mocap[a].lag_s for a in ("roll", "pitch")]
    lag = float(np.mean(lags))
    r2_min = min(mocap[a].r2 for a in ("roll", "pitch"))
    seen = (
        f"mocap lags the attitude telemetry by {1e3 * lag:+.1f} ms (roll {1e3 * lags[0]:+.1f}, "
        f"pitch {1e3 * lags[1]:+.1f}; R^2 >= {r2_min:.3f})"
    )
    seen += f"; body drag {drag_coef:.1f} deg/(m/s): " + (
        "fitted alongside" if mocap is dragf else "too small to fit"
    )
    clear = r2_min >= MIN_R2_DELAY_SPLIT and abs(lags[0] - lags[1]) <= MAX_DELAY_SPLIT_SPREAD_S
    if clear and abs(lag) < LAG_RESOLUTION_S:
        lag = 0.0
        seen += f": within the {1e3 * LAG_RESOLUTION_S:.0f} ms resolution, taken as 0"
    elif not clear:
        lag = 0.0
        seen += (
            f": too uncertain (need R^2 >= {MIN_R2_DELAY_SPLIT} and roll, pitch within "
            f"{1e3 * MAX_DELAY_SPLIT_SPREAD_S:.0f} ms), taken as 0"
        )
        notes.append("delays: " + seen)
    inner: dict[str, tuple[float, float]] = {}
    if autopilot is not None:
        inner_ap, note = _autopilot_inner(autopilot, h)
        notes.append(note)
        att_delay = max(
            0.0, float(np.mean([att[a].delay_s - inner_ap[a][1] for a in ("roll", "pitch")]))
        )
        mocap_latency = max(0.0, att_delay + lag)
        delay_note = (
            f"{seen}; the inner loop from the autopilot's own log (its set point and attitude on "
            "one clock), the set-point transport delay taken as 0 (it is in the telemetry delay)"
        )
        inner.update(inner_ap)
    else:
        att_delay, mocap_latency = max(0.0, -lag), max(0.0, lag)
        delay_note = (
            f"companion log only: {seen}; the later of the two paths holds the difference and the "
            "inner loop the rest (the companion sees the same loop; only a shared clock, the "
            "autopilot log, splits the inner loop from the telemetry delay)"
        )
    att_noise: float | None = None
    noisy = any(att[a].r2 < MIN_R2_WRITE for a in RP)
    if noisy and all(via_mocap[a].r2 >= MIN_R2_WRITE for a in RP) and autopilot is None:
        att_delay = mocap_latency = 0.0
        # What the telemetry fit could not explain is the estimate's error (the loop is known).
        att_noise = float(np.mean([att[a].residual_rms for a in RP]))
        for a in RP:
            inner[a] = (via_mocap[a].bandwidth_rad_s, via_mocap[a].delay_s)
        delay_note = (
            f"the reported attitude is too noisy (roll/pitch R^2 {att['roll'].r2:.2f}/"
            f"{att['pitch'].r2:.2f}, residual {att['roll'].residual_rms:.2f} deg rms): roll and "
            "pitch from the set point against the mocap tilt, whose delay holds the mocap "
            "latency and the set-point transport (written as the inner loop's, delays 0)"
        )
        notes.append("attitude: " + delay_note)
    for a in ("roll", "pitch", "yaw"):
        if a in inner or a not in att:
            continue
        f = att[a]
        if f.r2 < MIN_R2_WRITE:
            notes.append(
                f"{a}: R^2 {f.r2:.3f} < {MIN_R2_WRITE}: a first order + delay does not describe "
                "it; left out of the vehicle file (the default stays)"
            )
            continue
        inner[a] = (f.bandwidth_rad_s, max(0.0, f.delay_s - att_delay))
    if thrust_fit is not None and thrust_fit.r2 >= MIN_R2_WRITE:
        inner["thrust"] = (thrust_fit.bandwidth_rad_s, max(0.0, thrust_fit.delay_s - mocap_latency))
    elif thrust_fit is not None:
        notes.append(
            f"thrust: R^2 {thrust_fit.r2:.3f} < {MIN_R2_WRITE}: its dynamics are left out of the "
            "vehicle file (the hover throttle is kept)"
        )
    # 4b. Second order (the default): the roll/pitch loop as w, zeta and a delay, and, with the
    # mocap exposure stamps, the delays split into the mocap latency, the telemetry delay and the
    # loop's own (set point to attitude; the set-point transport is in it).
    second: dict[str, AxisFit] = {}
    damping: dict[str, float] = {}
    sigma: dict[str, float] = {}
    if order == 2 and autopilot is None:
        split = s.exposure_age is not None
        age_m = float(np.mean(s.exposure_age)) if s.exposure_age is not None else 0.0
        lat_m = float(np.percentile(s.exposure_age, 2)) if s.exposure_age is not None else 0.0
        tel_total: list[float] = []
        tel_sig: list[float] = []
        d_sig: list[float] = []
        for i, ax in enumerate(RP):
            tel2 = fit_second_order_delay(
                s.sp_euler[:, i], s.att_euler[:, i], h, ax, "telemetry", "deg", deg,
                start=att[ax],
            )  # fmt: skip
            drag_x = v_h[1 - i] if mocap is dragf else None
            moc2 = fit_second_order_delay(
                sp_bp[:, i], tilt[:, i], h, ax, "mocap", "deg", deg, start=via_mocap[ax],
                extra=drag_x,
            )  # fmt: skip
            second[f"telemetry {ax}"], second[f"mocap {ax}"] = tel2, moc2
            # The cleaner view gives the loop's shape; the other path only its delay.
            src = tel2 if tel2.r2 >= MIN_R2_CLEAN or tel2.r2 >= moc2.r2 else moc2
            first = att[ax] if src is tel2 else via_mocap[ax]
            gain_r2 = (1.0 - src.r2) / max(1.0 - first.r2, 1e-12)
            is2 = True
            if (src.damping or 0.0) > MAX_DAMPING_SECOND or gain_r2 > MIN_SECOND_GAIN:
                notes.append(
                    f"{ax}: the second order (damping {src.damping:.2f}) leaves "
                    f"{100 * gain_r2:.0f} % of the first order's unexplained variance: a first "
                    "order describes it, written as first order"
                )
                is2, src = False, first
            if src.r2 < MIN_R2_WRITE:
                notes.append(
                    f"{ax}: R^2 {src.r2:.3f} < {MIN_R2_WRITE} ({src.source}): the first-order "
                    "result is kept"
                )
                continue
            if not is2 and not split:
                continue  # the first-order result and its delay split (above) stand
            wz = (src.bandwidth_rad_s, float(src.damping or 1.0))
            paths = {
                "telemetry": (s.sp_euler[:, i], s.att_euler[:, i], None),
                "mocap": (sp_bp[:, i], tilt[:, i], drag_x),
            }
            other = "mocap" if src.source == "telemetry" else "telemetry"
            uo, yo, eo = paths[other]
            if is2:
                od = fit_second_order_delay(uo, yo, h, ax, other, "deg", deg, hold=wz, extra=eo)
            else:
                od = fit_first_order_delay(
                    uo, yo, h, ax, other, "deg", deg, extra=eo, bandwidth=wz[0]
                )
                od.held = "bandwidth"
            tel_d, moc_d = (src, od) if src.source == "telemetry" else (od, src)
            second[f"{tel_d.source} {ax} (delay)"] = tel_d
            second[f"{moc_d.source} {ax} (delay)"] = moc_d
            if is2:
                damping[ax] = wz[1]
            if split:
                if src is tel_d and clear:
                    # A clean telemetry: the mocap tilt's lag behind it (model-free, the same
                    # attitude) is the two paths' age difference, the telemetry's age follows.
                    # Below the lag's resolution (or negative: body drag's lead) it is 0.
                    age_a = age_m - mocap[ax].lag_s
                    age_a = age_a if age_a >= LAG_RESOLUTION_S else 0.0
                    d_loop = max(0.0, tel_d.delay_s - age_a)
                else:
                    d_loop = max(0.0, moc_d.delay_s - age_m)
                tel_total.append(tel_d.delay_s - d_loop)
                tel_sig.append(math.hypot(tel_d.sigma.get("delay_s", 0.0),
                                          moc_d.sigma.get("delay_s", 0.0)))  # fmt: skip
                d_sig.append(moc_d.sigma.get("delay_s", 0.0))
            else:
                d_loop = max(0.0, src.delay_s - (att_delay if src is tel_d else mocap_latency))
                d_sig.append(src.sigma.get("delay_s", 0.0))
            inner[ax] = (src.bandwidth_rad_s, d_loop)
            for k in ("bandwidth_rad_s", "damping"):
                if k in src.sigma:
                    sigma[f"{ax}.{k}"] = src.sigma[k]
            if d_sig[-1] > 0.0:  # the first order's grid fit has no Jacobian: no sigma
                sigma[f"{ax}.delay_s"] = d_sig[-1]
        if split and len(tel_total) == len(RP):
            # The telemetry's age less its own sample-and-hold (half its update period).
            age_a = float(np.mean(tel_total))
            att_delay = max(0.0, age_a - 0.5 * s.att_period)
            mocap_latency = lat_m
            sigma["attitude_delay_s"] = float(np.mean(tel_sig))
            sigma["mocap_latency_s"] = 0.0  # a measurement (the stamps), not a fit
            delay_note = (
                f"split with the mocap exposure stamps: the frames in use were {1e3 * age_m:.1f} "
                f"ms old on average, {1e3 * lat_m:.1f} ms at the freshest (the latency); the "
                f"loop's own delay (set point sent to attitude, the set-point transport in it) "
                f"is the mocap path's less that age; the telemetry was {1e3 * age_a:.1f} ms old "
                f"on average, less half its {1e3 * s.att_period:.0f} ms update period: "
                f"{1e3 * att_delay:.1f} +- {1e3 * sigma['attitude_delay_s']:.1f} ms"
            )
            att_noise = (
                float(np.mean([second[f"telemetry {a} (delay)"].residual_rms for a in RP]))
                if min(second[f"telemetry {a}"].r2 for a in RP) < MIN_R2_WRITE
                else None
            )
            # Yaw (telemetry only) and thrust (mocap accelerations) lose their path's age.
            if "yaw" in inner and "yaw" in att:
                inner["yaw"] = (att["yaw"].bandwidth_rad_s, max(0.0, att["yaw"].delay_s - age_a))
            if "thrust" in inner and thrust_fit is not None:
                inner["thrust"] = (
                    thrust_fit.bandwidth_rad_s, max(0.0, thrust_fit.delay_s - age_m)
                )  # fmt: skip
        elif not split:
            notes.append(
                "delays: the log has no mocap exposure stamps (mocap_exposure_age_ms): the loop "
                "and the latencies are split as for the first order (" + delay_note + ")"
            )
    for a, (bw, d) in list(inner.items()):
        if bw > MAX_BANDWIDTH:  # faster than the schema (and the log's rate) can tell
            notes.append(
                f"{a}: bandwidth {bw:.0f} rad/s is beyond what a {1e3 * h:.0f} ms log resolves: "
                f"written as {MAX_BANDWIDTH:g}"
            )
            inner[a] = (MAX_BANDWIDTH, d)

    # 5. Body drag: the horizontal force balance (speed from the mission's legs).
    drag: DragFit | None = None
    drag_ok = False
    try:
        # Aligned by the model-free lag where it is clear (else as logged: px4-sih's estimator
        # error biases that lag, -33 ms, while the unaligned balance came within 4 %).
        drag = fit_body_drag(
            s_all.p_Q, s_all.p_L, s_all.att_euler, h, quad_mass, load_mass, gravity,
            lag_s=float(np.mean(lags)) if clear else 0.0,
        )  # fmt: skip
    except IdentifyError as exc:
        notes.append(f"body drag: {exc}")
    if drag is not None:
        c, sg_c = drag.drag_n_per_ms, drag.sigma
        tol = max(MAX_DRAG_REL_SIGMA * abs(c), MAX_DRAG_ABS_SIGMA)
        if drag.speed_max < MIN_DRAG_SPEED:
            notes.append(
                f"body drag: the horizontal speed peaked at {drag.speed_max:.2f} m/s (need >= "
                f"{MIN_DRAG_SPEED:g}: fly the identification mission's legs, docs/identify.md): "
                f"{c:.3f} +- {sg_c:.3f} N/(m/s) reported, not written"
            )
        elif not sg_c <= tol:
            notes.append(
                f"body drag: {c:.3f} +- {sg_c:.3f} N/(m/s), 1-sigma above {tol:.3f}: reported, "
                "not written"
            )
        elif c < 0.0:
            notes.append(f"body drag: {c:.3f} N/(m/s) is negative: written as 0")
            drag_ok = True
        else:
            drag_ok = True
        if drag_ok:
            sigma["body_drag"] = sg_c
    att_sig = sigma.get("attitude_delay_s", 0.0)
    att_ok = not att_sig > MAX_TELEMETRY_DELAY_SIGMA_S
    if not att_ok:
        notes.append(
            f"delays: the attitude telemetry delay {1e3 * att_delay:.1f} +- {1e3 * att_sig:.1f} "
            f"ms is not determined (1-sigma above {1e3 * MAX_TELEMETRY_DELAY_SIGMA_S:.0f} ms: the "
            "estimator's error on the reported attitude): reported, not written (the "
            "configuration's plant.delays.attitude_delay_s stands)"
        )

    # 6. Cable length.
    L = np.linalg.norm(s.p_L - s.p_Q, axis=1)
    p5, p50, p95 = np.percentile(L, [5, 50, 95])
    return IdentifyResult(
        sample_s=h,
        duration_s=float(s.t[-1] - s.t[0]),
        attitude=att,
        mocap=mocap,
        via_mocap=via_mocap,
        thrust=thrust_fit,
        inner=inner,
        hover_throttle=hover_throttle,
        hover_samples=int(hv.sum()),
        thrust_slope_ratio=slope_ratio,
        mocap_latency_s=mocap_latency,
        attitude_noise_deg=att_noise,
        attitude_delay_s=att_delay,
        delay_note=delay_note,
        second=second,
        damping=damping,
        sigma=sigma,
        cable_length_m=float(p50),
        cable_spread_m=float(0.5 * (p95 - p5)),
        cable_samples=int(L.size),
        notes=notes,
        drag=drag,
        body_drag_written=drag_ok,
        attitude_delay_written=att_ok,
    )


def thrust_expo_of(slope_ratio: float, hover_throttle: float) -> float:
    """The curvature ``e`` of ``T = T_max ((1 - e) u + e u^2)`` whose slope at the hover throttle
    ``u`` is ``slope_ratio`` times ``T / u`` there: r (1 - e + e u) = 1 - e + 2 e u."""
    r, u = slope_ratio, hover_throttle
    return (r - 1.0) / (r - 1.0 + u * (2.0 - r))


def _autopilot_inner(
    autopilot: tuple[AutopilotLog, float], h: float
) -> tuple[dict[str, tuple[float, float]], str]:
    """Roll/pitch/yaw of the autopilot's own set point against its own attitude estimate."""
    ap, _offset = autopilot
    t0 = max(ap.t_sp[0], ap.t_att[0])
    t1 = min(ap.t_sp[-1], ap.t_att[-1])
    if t1 - t0 < 5.0:
        raise IdentifyError(
            f"{ap.path}: its set point and attitude overlap for {max(t1 - t0, 0):.1f} s (need 5)"
        )
    hh = min(h, float(np.median(np.diff(ap.t_att))))
    tg = np.arange(t0, t1, hh)
    sp = _resample(ap.t_sp, np.radians(ap.sp_deg), tg, hold=True)
    at = _resample(ap.t_att, np.radians(ap.att_deg), tg, hold=False)
    sp[:, 2], at[:, 2] = np.unwrap(sp[:, 2]), np.unwrap(at[:, 2])
    out: dict[str, tuple[float, float]] = {}
    lines = []
    for i, ax in enumerate(("roll", "pitch", "yaw")):
        if np.std(sp[:, i]) < math.radians(MIN_EXCITATION_DEG):
            continue
        f = fit_first_order_delay(
            sp[:, i], at[:, i], hh, ax, "autopilot log", "deg", math.degrees(1)
        )
        out[ax] = (f.bandwidth_rad_s, f.delay_s)
        lines.append(f.line())
    if "roll" not in out or "pitch" not in out:
        raise IdentifyError(f"{ap.path}: too little roll/pitch excitation in its set point")
    return out, "autopilot log: " + "; ".join(lines)
