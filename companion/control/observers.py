"""Multivariable finite-time disturbance observers (paper (16)-(18), (25), (38); spec "Finite-time
disturbance observers").

Super-twisting form for ``x_dot = f + d``::

    x_hat_dot = f + d_hat - K_d1 e/|e|^(1/2),   d_hat_dot = -K_d2 e/|e|,   e = x_hat - x

with ``e/|e|^(1/2)`` and ``e/|e|`` set to 0 below a tiny threshold. The ``boundary-layer`` variant
replaces ``|e|`` by ``max(|e|, phi)`` so that inside a band of width ``phi`` the observer is a linear
second-order one: it stops chattering at the sampling rate (``K_d2 h`` per step) and turns
measurement noise into a bounded error instead of a random walk. An optional first-order output
filter smooths the estimate that is fed back. The estimate is clamped (anti-windup).
"""

from __future__ import annotations

import math

from companion.config.core import ObserverConfig
from companion.types import Vec3

_TINY = 1e-9


class FiniteTimeObserver:
    """One 3-vector observer; ``update`` integrates one sample of length ``h`` (explicit Euler)."""

    __slots__ = ("k1", "k2", "phi", "bl", "clamp", "alpha", "x_hat", "d_hat", "d_out")

    def __init__(self, cfg: ObserverConfig, clamp: float) -> None:
        self.k1 = cfg.k_d1
        self.k2 = cfg.k_d2
        self.bl = cfg.variant == "boundary-layer"
        self.phi = cfg.boundary_layer
        self.clamp = clamp
        self.alpha = 0.0 if cfg.output_filter_hz <= 0 else 2.0 * math.pi * cfg.output_filter_hz
        self.x_hat: Vec3 = (0.0, 0.0, 0.0)
        self.d_hat: Vec3 = (0.0, 0.0, 0.0)
        self.d_out: Vec3 = (0.0, 0.0, 0.0)

    def reset(self, x: Vec3, d: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self.x_hat = x
        self.d_hat = d
        self.d_out = d

    def shift(self, a: Vec3) -> None:
        """Take ``a`` out of the estimate (and its filtered output): a model term of the same
        size has just been added to ``f`` (e.g. a thrust-gain estimate taking over its share)."""
        dh, do = self.d_hat, self.d_out
        self.d_hat = (dh[0] - a[0], dh[1] - a[1], dh[2] - a[2])
        self.d_out = (do[0] - a[0], do[1] - a[1], do[2] - a[2])

    def update(self, x: Vec3, f: Vec3, h: float, hold: bool = False) -> Vec3:
        """Advance with measurement ``x`` and known part ``f`` of ``x_dot``; returns the estimate.

        ``hold`` freezes the disturbance integrator (``d_hat_dot = 0``, conditional-integration
        anti-windup) while the state estimate keeps tracking."""
        xh, dh = self.x_hat, self.d_hat
        ex, ey, ez = xh[0] - x[0], xh[1] - x[1], xh[2] - x[2]
        n = math.sqrt(ex * ex + ey * ey + ez * ez)
        if self.bl:
            n = max(n, self.phi)
        if n > _TINY:
            s1 = self.k1 / math.sqrt(n)
            s2 = self.k2 / n
        else:
            s1 = s2 = 0.0
        self.x_hat = (
            xh[0] + h * (f[0] + dh[0] - s1 * ex),
            xh[1] + h * (f[1] + dh[1] - s1 * ey),
            xh[2] + h * (f[2] + dh[2] - s1 * ez),
        )
        if hold:
            return self.d_out
        dx, dy, dz = dh[0] - h * s2 * ex, dh[1] - h * s2 * ey, dh[2] - h * s2 * ez
        m = math.sqrt(dx * dx + dy * dy + dz * dz)
        if m > self.clamp:
            k = self.clamp / m
            dx, dy, dz = dx * k, dy * k, dz * k
        self.d_hat = (dx, dy, dz)
        if self.alpha > 0.0:
            a = 1.0 - math.exp(-self.alpha * h)
            o = self.d_out
            self.d_out = (o[0] + a * (dx - o[0]), o[1] + a * (dy - o[1]), o[2] + a * (dz - o[2]))
        else:
            self.d_out = self.d_hat
        return self.d_out
