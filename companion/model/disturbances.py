"""Disturbance models of the truth simulator: the paper's Section 4 forces plus wind gusts.

- ``Delta_q(t) = const + amp * sin(freq t + phase)`` on the quadrotor (paper: 0.2 + 0.3 sin 0.5t,
  0.2 + 0.3 cos 0.25t, 0 N);
- ``Delta_l = -c [v_x|v_x|, v_y|v_y|, 0]``, the load's drag;
- gusts on the quadrotor: a 1-cos step and first-order (Dryden-like) coloured noise, the latter
  pre-sampled from a seed so a run is reproducible and the integrator sees a smooth signal.
"""

from __future__ import annotations

import math
import random

from companion.config.core import PlantConfig
from companion.types import Vec3


def delta_q(
    t: float, c: Vec3, a: Vec3, w: Vec3, ph: Vec3, step: Vec3, t_step: float, ramp: float
) -> Vec3:
    """The force on the quadrotor at ``t`` without the turbulence: ``c + a sin(w t + ph)`` plus
    the 1-cos gust step ``step`` from ``t_step`` over ``ramp`` (plain floats: the batched
    rigid-body kernel compiles this function too)."""
    fx = c[0] + a[0] * math.sin(w[0] * t + ph[0])
    fy = c[1] + a[1] * math.sin(w[1] * t + ph[1])
    fz = c[2] + a[2] * math.sin(w[2] * t + ph[2])
    if t > t_step:
        r = min(1.0, (t - t_step) / ramp)
        k = 0.5 - 0.5 * math.cos(math.pi * r)
        fx += k * step[0]
        fy += k * step[1]
        fz += k * step[2]
    return (fx, fy, fz)


class QuadForce:
    """Force on the quadrotor as a function of time: Delta_q plus gusts (N, NED)."""

    def __init__(self, cfg: PlantConfig, enabled: bool = True, seed: int = 0) -> None:
        d = cfg.quad_disturbance
        self.enabled = enabled
        self._c, self._a, self._w, self._ph = d.const, d.amp, d.freq, d.phase
        g = cfg.gust
        self._step, self._t_step, self._ramp = g.step_force, g.step_time, g.ramp_time
        self._sigma, self._tau = g.turbulence_sigma, g.turbulence_tau
        self._knots: list[Vec3] = []
        self._knot_dt = 0.05
        if self._sigma > 0:
            rng = random.Random(seed * 7919 + 17)
            # Exact discretisation of an Ornstein-Uhlenbeck process at the knot spacing.
            a = math.exp(-self._knot_dt / self._tau)
            s = self._sigma * math.sqrt(1.0 - a * a)
            x = (rng.gauss(0, self._sigma), rng.gauss(0, self._sigma), 0.0)
            self._knots.append(x)
            for _ in range(int(600 / self._knot_dt)):  # 10 minutes, then it repeats
                x = (a * x[0] + s * rng.gauss(0, 1), a * x[1] + s * rng.gauss(0, 1), 0.0)
                self._knots.append(x)

    def __call__(self, t: float) -> Vec3:
        if not self.enabled:
            return (0.0, 0.0, 0.0)
        fx, fy, fz = delta_q(
            t, self._c, self._a, self._w, self._ph, self._step, self._t_step, self._ramp
        )
        if self._knots:
            u = (t / self._knot_dt) % (len(self._knots) - 1)
            i = int(u)
            f = u - i
            k0, k1 = self._knots[i], self._knots[i + 1]
            fx += k0[0] + f * (k1[0] - k0[0])
            fy += k0[1] + f * (k1[1] - k0[1])
        return (fx, fy, fz)


def load_drag(c: float, v: Vec3) -> Vec3:
    """Delta_l = -c [v_x|v_x|, v_y|v_y|, 0] (paper Section 4)."""
    return (-c * v[0] * abs(v[0]), -c * v[1] * abs(v[1]), 0.0)
