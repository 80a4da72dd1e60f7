"""Naive baselines for tools/bench.py: the paper's controller written the obvious way, with numpy
arrays per call (np.cross, np.linalg.norm, ...). Same equations as companion.control.proposed
(observers included), so the benchmark can also check that both give the same commands."""

from __future__ import annotations

import numpy as np

from companion.config import Config

E3 = np.array([0.0, 0.0, 1.0])


def _rot(v: np.ndarray, w: np.ndarray, h: float) -> np.ndarray:
    a = np.linalg.norm(w) * h
    if a < 1e-12:
        return v
    k = w / np.linalg.norm(w)
    return v * np.cos(a) + np.cross(k, v) * np.sin(a) + k * (k @ v) * (1 - np.cos(a))


class NumpyProposed:
    def __init__(self, cfg: Config) -> None:
        v, g, o = cfg.vehicle, cfg.controller.gains, cfg.controller.observer
        self.mQ, self.l, self.g, self.m = (
            v.quad_mass,
            v.cable_length,
            v.gravity,
            v.quad_mass + v.load_mass,
        )
        self.kp, self.kv, self.kq, self.kw, self.kf, self.kfg = (
            g.k_p,
            g.k_v,
            g.k_q,
            g.k_omega,
            g.k_f,
            g.k_fgamma,
        )
        self.k1, self.k2, self.eps = o.k_d1, o.k_d2, cfg.controller.epsilon_t
        self.cF, self.cM = o.max_force, o.max_moment

    def reset(self, s, r) -> None:  # noqa: ANN001
        self.vh, self.dF = np.array(s.v_L), np.zeros(3)
        self.wh, self.dM = np.array(s.omega), np.zeros(3)
        _, _, _, qt = self._targets(s, r)
        self.qd = qt
        self.wLd = -self.kq * np.cross(qt, np.array(s.q))

    def _targets(self, s, r):  # noqa: ANN001, ANN202
        p, v = np.array(s.p_L), np.array(s.v_L)
        ep = p - np.array(r.p)
        ev = v - (-self.kp * ep + np.array(r.v))
        vdot = self.kp**2 * ep - self.kp * ev + np.array(r.a)
        Ft = self.m * (-self.kv * ev - self.g * E3 + vdot) - self.m * self.dF
        Ft[2] = min(Ft[2], self.eps)
        return ep, ev, Ft, -Ft / np.linalg.norm(Ft)

    def _st(self, x, xh, d, f, h, clamp):  # noqa: ANN001, ANN202
        e = xh - x
        n = np.linalg.norm(e)
        s1, s2 = (self.k1 / np.sqrt(n), self.k2 / n) if n > 1e-9 else (0.0, 0.0)
        xh = xh + h * (f + d - s1 * e)
        d = d - h * s2 * e
        m = np.linalg.norm(d)
        return xh, (d * clamp / m if m > clamp else d)

    def step(self, s, r, h):  # noqa: ANN001, ANN201
        q, w = np.array(s.q), np.array(s.omega)
        ep, ev, Ft, qt = self._targets(s, r)
        wd = self.kf * np.cross(self.qd, qt)
        par = q @ Ft + self.mQ * self.l * (w @ w)
        ge = np.cross(self.qd, q)
        wLt = wd - self.kq * ge
        dwLd = -self.kfg * (self.wLd - wLt)
        Fsq = self.mQ * self.l * (-self.kw * (w - self.wLd) + dwLd - self.dM)
        F = par * q + np.cross(q, Fsq)
        T = np.linalg.norm(F)
        td = np.array(s.thrust_dir) if s.thrust_dir is not None else F / T
        Fo = T * td
        rad = (q @ Fo - self.mQ * self.l * (w @ w)) / self.m
        self.vh, self.dF = self._st(
            np.array(s.v_L), self.vh, self.dF, rad * q + self.g * E3, h, self.cF / self.m
        )
        self.wh, self.dM = self._st(
            w, self.wh, self.dM, -np.cross(q, Fo) / (self.mQ * self.l), h, self.cM
        )
        self.qd = _rot(self.qd, wd, h)
        self.wLd = self.wLd + h * dwLd
        return F


class PD:
    """A simple PD + gravity controller on the load, the cheapest sensible baseline."""

    name = "pd"

    def __init__(self, cfg: Config) -> None:
        self.m = cfg.vehicle.quad_mass + cfg.vehicle.load_mass
        self.g = cfg.vehicle.gravity

    def reset(self, s, r) -> None:  # noqa: ANN001
        pass

    def step(self, s, r, h):  # noqa: ANN001, ANN201
        from companion.geometry import force_to_attitude
        from companion.types import ControlCommand

        F = tuple(
            self.m * (-1.0 * (s.p_L[i] - r.p[i]) - 1.5 * (s.v_L[i] - r.v[i])) for i in range(3)
        )
        F = (F[0], F[1], F[2] - self.m * self.g)
        att, T = force_to_attitude(F, 0.0)
        return ControlCommand(F=F, thrust=T, attitude=att)
