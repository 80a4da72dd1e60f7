"""Continuous thrust-gain estimate: recursive instrumental-variable least squares with
exponential forgetting and a bounded covariance (``controller.thrust_gain.method: rls``).

Model: the vertical load dynamics (9) with the thrust gain ``b = k_T m_A0 / m_A`` (the vehicle's
acceleration per commanded newton over the nominal model's) and a vertical disturbance ``d_z``::

    v_z_dot = u_z + b r_z + d_z,    r = (q.F_o) q / m_A0,   u = -m_Q l |omega|^2 q / m_A0 + g e3

with ``F_o`` the applied force, held over the sample interval (optionally through a first-order
lag ``thrust_lag``, the rotors' spin-up). One interval gives ``y_k = (v_k - v_{k-1}) / h -
u_{k-1} = b r_{k-1} + d_z``.

Identifiability. At constant thrust ``r_z`` is constant and only ``b r_z + d_z`` is seen: a
payload pick-up and a steady downdraft look alike, at hover and on a level circle. The thrust does
vary in flight, but mostly as the loops' answer to the disturbance itself (the controller cancels
``d_z`` through the prefilter, so ``r_z`` follows ``-d_z / b``), and least squares on those
variations is biased toward ``b = 0``: on the robust profile (true ``b`` 1.154) plain LS of ``y``
on ``[r_z, 1]`` gave 0.21 on the circle, 0.78 at hover, 0.70 on circle-noise, and 0.46-1.57 after a
band-pass. So the estimator brings its own excitation, a small thrust dither
``T (1 + dither sin(2 pi dither_hz t))`` (proposed.py), and takes the dither's share of ``r_z``,
``z = dither r_slow sin(2 pi dither_hz t)`` (``r_slow`` the low-passed thrust level), as the
instrument: ``z`` is uncorrelated with the disturbance, the measurement noise and what the loops
do, so only the part of ``y`` that answers the dither counts. ``y`` and ``r_z`` pass through the
same band-pass (two ``filter_tau`` low-pass stages minus a ``highpass_tau`` low-pass) around the
dither frequency, which removes ``d_z`` (constant or slow): ``b`` is the only parameter.

Estimate (exponentially weighted IV normal equations, the information form of recursive IV;
Ljung & Soderstrom, *Theory and Practice of Recursive Identification*, 1983, ch. 2-3)::

    S_zx = f S_zx + z x,   S_zy = f S_zy + z y,   S_zz = f S_zz + z^2,   b = S_zy / S_zx

(``x``, ``y`` the band-passed ``r_z``, ``y``), forgetting factor ``f = lambda =
exp(-h / forget_time)``. The variance of ``b`` is about ``P = e2 S_zz / S_zx^2`` (``e2`` a robust
running mean square of the residual ``y - b x``). Covariance bound: a step forgets only as far as
keeps ``P <= b_std^2`` (the prior: the sums start at one sample's weight with ``P = b_std^2`` at
``b0``). Without excitation (``dither`` 0, gated samples) nothing is learnt and nothing forgotten,
so ``P`` cannot wind up and ``b`` holds; the vertical disturbance, constant or slow, stays the
prefilter's ``d_z``, which is a disturbance state here and takes over every change of ``b``
(prefilter.py ``set_gain``).

Gates: no sample while ``|r_z| < min_accel g`` (free fall) or the cable is beyond
``max_tilt_deg`` (the filters restart after one); samples whose residual exceeds ``gate`` times its
running rms are dropped (a slack cable, where the load stops answering the thrust; a gust's edge).
``b`` is clamped to ``[b_min, b_max]`` and its rate to ``rls_max_rate``. The implied total mass is
``m_A0 / b`` with the thrust scale taken as known (``b`` cannot tell a lighter vehicle from
stronger rotors). Pure, plain floats, about 50 flops per sample.

Measured (docs/robust_results.md): on the robust profile the position error equals the 3 s
calibration's within 0.003 m; ``b_hat`` tracks a payload change or battery sag noise-free within
about 6 %, but with case 3's 0.1 m/s velocity noise it wanders by about 18 % rms (the
differentiated noise at 2 Hz is larger than the 3 % dither's answer).
"""

from __future__ import annotations

import math

from companion.config.core import ThrustGainConfig
from companion.types import Vec3


class _BandPass:
    """Second-order low-pass (two first-order stages, ``filter_tau`` each) minus its first-order
    low-pass (``highpass_tau``): a band-pass, exact for a held input. The same filter on every
    signal, so linear relations between them hold; two low-pass stages because ``y`` is a
    differentiated measurement (white velocity noise differentiated and filtered once would have
    a variance growing with the sample rate)."""

    __slots__ = ("a", "f", "s")

    def __init__(self) -> None:
        self.a: float | None = None
        self.f = 0.0
        self.s = 0.0

    def __call__(self, x: float, af: float, as_: float) -> float:
        if self.a is None:
            self.a = self.f = self.s = x
            return 0.0
        self.a += af * (x - self.a)
        self.f += af * (self.a - self.f)
        self.s += as_ * (self.f - self.s)
        return self.f - self.s


class ThrustGainRLS:
    """IV least-squares estimate of the thrust gain ``b`` (module docstring). Per control sample:
    ``update(v_z, r, u_z, phase, h)`` with the measured vertical load velocity now and the ``r``,
    ``u_z`` and dither phase (rad) applied over the interval just ended; ``b`` is the estimate,
    ``variance`` its approximate variance."""

    __slots__ = (
        "cfg",
        "b",
        "s_zx",
        "s_zy",
        "s_zz",
        "v_prev",
        "r_lag",
        "r_slow",
        "bp_y",
        "bp_r",
        "run",
        "e2",
        "cos2",
        "lim",
    )

    def __init__(self, cfg: ThrustGainConfig, b0: float = 1.0) -> None:
        self.cfg = cfg
        c = math.cos(math.radians(cfg.max_tilt_deg))
        self.cos2 = c * c
        self.lim = cfg.min_accel * 9.81
        self.reset(b0)

    def reset(self, b0: float = 1.0) -> None:
        cfg = self.cfg
        self.e2 = cfg.noise * cfg.noise  # running mean square of the residual
        self.seed(b0)
        self.v_prev: float | None = None
        self.r_lag: float | None = None
        self.r_slow: float | None = None
        self._restart()

    def seed(self, b0: float) -> None:
        """Restart the estimate from ``b0`` with the prior's weight (a calibrated start): sums of
        one sample's weight that give ``variance = b_std^2``; the filters run on."""
        c = self.cfg
        self.b = b0
        self.s_zz = 1.0
        self.s_zx = c.noise / c.b_std
        self.s_zy = b0 * self.s_zx

    def _restart(self) -> None:
        self.bp_y, self.bp_r = _BandPass(), _BandPass()
        self.run = 0

    @property
    def variance(self) -> float:
        """Approximate variance of ``b``: ``e2 S_zz / S_zx^2``."""
        return _variance(self.e2, self.s_zz, self.s_zx)

    def update(self, v_z: float, r: Vec3, u_z: float, phase: float, h: float) -> float:
        """One sample; returns ``b_hat``. ``r`` (m/s^2) the nominal thrust acceleration and ``u_z``
        the known rest of ``v_z_dot``, both held since the last sample; ``phase`` the dither's
        phase over the same interval (rad)."""
        c = self.cfg
        vp, self.v_prev = self.v_prev, v_z
        if vp is None or h <= 0.0:
            return self.b
        rz = r[2]
        if c.thrust_lag > 0.0:  # the thrust that acted lags the command
            rl = self.r_lag
            rl = rz if rl is None else rl + (1.0 - math.exp(-h / c.thrust_lag)) * (rz - rl)
            self.r_lag = rl
        else:
            rl = rz
        if abs(rz) < self.lim or rz * rz < self.cos2 * (r[0] * r[0] + r[1] * r[1] + rz * rz):
            self._restart()  # the model does not hold: no sample, nothing forgotten
            return self.b
        af = 1.0 - math.exp(-h / c.filter_tau)
        as_ = 1.0 - math.exp(-h / c.highpass_tau)
        y = self.bp_y((v_z - vp) / h - u_z, af, as_)
        x = self.bp_r(rl, af, as_)
        # The instrument: the dither's share of r_z from the slow thrust level. It carries none
        # of the noise and transients that the loops put into r_z, nor the disturbance.
        rs = self.r_slow
        self.r_slow = rs = rl if rs is None else rs + as_ * (rl - rs)
        z = c.dither * rs * math.sin(phase)
        self.run += 1
        if self.run * h < 3.0 * c.highpass_tau or z == 0.0:  # start-up, or nothing to learn
            return self.b
        e = y - self.b * x
        # Outliers (slack cable, a gust's edge) are dropped against a robust running scale of
        # the residual (its square clipped at the gate, so an outlier burst cannot inflate it).
        g2 = c.gate * c.gate * self.e2
        self.e2 += (1.0 - math.exp(-h / c.forget_time)) * (min(e * e, g2) - self.e2)
        if e * e > g2:
            return self.b
        f = math.exp(-h / c.forget_time)
        zx, zy, zz = f * self.s_zx + z * x, f * self.s_zy + z * y, f * self.s_zz + z * z
        if _variance(self.e2, zz, zx) > c.b_std * c.b_std:
            # Forgetting would leave b less certain than the bound: keep the old information.
            zx, zy, zz = self.s_zx + z * x, self.s_zy + z * y, self.s_zz + z * z
        self.s_zx, self.s_zy, self.s_zz = zx, zy, zz
        if _variance(self.e2, zz, zx) > 4.0 * c.b_std * c.b_std:
            return self.b  # too little correlated excitation for a ratio (or a transient)
        bt = zy / zx
        lim = c.rls_max_rate * h
        db = bt - self.b
        db = lim if db > lim else (-lim if db < -lim else db)
        bn = self.b + db
        self.b = c.b_min if bn < c.b_min else (c.b_max if bn > c.b_max else bn)
        return self.b


def _variance(e2: float, s_zz: float, s_zx: float) -> float:
    return e2 * s_zz / (s_zx * s_zx) if s_zx > 0.0 else math.inf


class ThrustGainObserver:
    """``controller.thrust_gain.method: observer``: ``b_hat`` from the v-DO (25), for the
    deployment path (no prefilter, mocap measurement).

    With the DO fed ``b_hat F_o``, its vertical estimate is ``d_z = (b - b_hat) r_z + d_z,true``
    (``r`` the nominal thrust acceleration ``(q.F_o) q / m_A0``). Each sample moves the share
    ``h / observer_tau`` of it into the gain, ``db = (h / tau) d_z / r_z``, rate-limited to
    ``observer_max_rate`` and with ``b_hat`` clamped to ``[b_min, b_max]``, and takes the same
    acceleration ``db r`` out of the DO's state (:meth:`transfer`), so the modelled
    ``b_hat r + d`` is continuous: no transient at a transfer, and at rest ``d_z -> 0``. The DO's
    clamp (``observer.max_force``) then bounds only the residual, not the whole thrust error (on
    the 3 kg ArduPilot preset a 30 % thrust error is 9 N against a 5 N clamp).

    What ``b_hat`` cannot tell apart at constant thrust: a steady vertical force (it is taken as
    a gain, as the calibrate method does). Gated: no update while ``|r_z| < min_accel g``, beyond
    ``max_tilt_deg``, while the DO is held (saturation) or while the thrust command is above
    ``thrust_max / (1 + observer_gate_headroom)`` (``observer_headroom`` when that is null).
    Pure, plain floats.
    """

    __slots__ = ("b", "k", "rate", "lo", "hi", "lim", "cos2", "t_gate")

    def __init__(
        self,
        cfg: ThrustGainConfig,
        g: float = 9.81,
        hover_thrust: float = 0.0,
        thrust_max: float = math.inf,
    ) -> None:
        self.k = 1.0 / cfg.observer_tau
        self.rate = cfg.observer_max_rate
        # b_hat never asks for a hover thrust (the nominal m_A0 g / b_hat) above thrust_max /
        # (1 + observer_headroom): a vehicle that cannot hover within the limits is left to the
        # DO's clamp, instead of b_hat chasing the actuators into saturation.
        b_lo = hover_thrust * (1.0 + cfg.observer_headroom) / thrust_max
        self.lo, self.hi = max(cfg.b_min, b_lo), cfg.b_max
        # Nor does it learn while the thrust command is in the top band (observer_gate_headroom,
        # default observer_headroom): near full throttle the autopilot's mixer gives up
        # collective for attitude (a thrust deficit that is not a gain).
        gate = (
            cfg.observer_headroom
            if cfg.observer_gate_headroom is None
            else (cfg.observer_gate_headroom)
        )
        self.t_gate = thrust_max / (1.0 + gate)
        self.lim = cfg.min_accel * g
        c = math.cos(math.radians(cfg.max_tilt_deg))
        self.cos2 = c * c
        self.b = 1.0

    def reset(self, b0: float = 1.0) -> None:
        """Start at ``b0`` (clamped; 1 when not finite)."""
        b0 = b0 if math.isfinite(b0) else 1.0
        self.b = min(max(b0, self.lo), self.hi)

    def transfer(self, d: Vec3, r: Vec3, h: float, thrust: float = 0.0) -> float:
        """One sample: ``d`` the DO's estimate (m/s^2) after its update, ``r`` the nominal thrust
        acceleration it was fed with (before ``b_hat``), ``thrust`` the command (N). Returns
        ``db`` (the caller subtracts ``db r`` from the DO's state); ``b`` is the new estimate."""
        if thrust > self.t_gate:
            return 0.0
        rz = r[2]
        if abs(rz) < self.lim or rz * rz < self.cos2 * (r[0] * r[0] + r[1] * r[1] + rz * rz):
            return 0.0
        db = self.k * h * d[2] / rz
        if not math.isfinite(db):
            return 0.0
        lim = self.rate * h
        db = lim if db > lim else (-lim if db < -lim else db)
        bn = min(max(self.b + db, self.lo), self.hi)
        db, self.b = bn - self.b, bn
        return db
