"""The paper's composite backstepping controller (Section 3, spec "Controller"), four loops with
two command filters and two multivariable finite-time disturbance observers.

Loop 1 (20)-(22): ``e_p = p_L - p_Ld``, ``v_Lt = -K_p e_p + p_Ld_dot``.
Loop 2 (23)-(30): ``e_v = v_L - v_Lt``, ``v_Lt_dot = K_p^2 e_p - K_p e_v + p_Ld_ddot``,
``F_t = m_A0 (-K_v e_v - g e3 + v_Lt_dot) - dist_F_hat``, ``F_t,z <= eps_t`` (29),
``q_t = -F_t/|F_t|`` (27); command filter on the sphere (28) ``omega_d = K_f q_d x q_t``,
``q_d_dot = omega_d x q_d``; parallel thrust (31) ``P_q(F) = (q.F_t) q + m_Q l |omega|^2 q``.
Loop 3 (32)-(35): ``gamma_e = q_d x q``, ``omega_Lt = omega_d - K_q gamma_e``,
``omega_Ld_dot = -K_fgamma (omega_Ld - omega_Lt)``.
Loop 4 (36)-(41): ``omega_e = omega - omega_Ld``,
``F_sq = m_Q l (-K_omega omega_e + omega_Ld_dot - dist_M_hat)``, ``Pi_q(F) = q x F_sq``,
``F = P_q(F) + Pi_q(F)``.
Observers (25), (38) on ``v_L`` and ``omega`` with the force actually applied, ``F_o``.

Option ``controller.reference_jerk_ff`` (not the paper's): ``omega_d += q_t x q_t_dot`` of the
reference part of ``F_t`` (``m_A0 j_d``), so the filter (28) passes a moving reference's cable
direction without its ``1/K_f`` lag.

Option ``controller.reference_preview_s`` = tau (not the paper's): the reference acceleration of
loop 2 and the jerk above are the reference's ``tau`` s ahead (``RefPoint.a_ff``), the errors
``e_p``, ``e_v`` stay against the reference now: a feed-forward ahead of the inner loop's lag and
the loop's delays, which leaves the closed loop (hence its margins) as it is. Option
``controller.drag_ff`` = c (not the paper's): ``F += c v_d`` (the vehicle's body drag at the
reference velocity, ``tau`` ahead), and the observers' known force has that drag ``-c v_d``, so
they learn only its error ``c (v_d - v_Q)`` (a function of the reference only: the loop is as it
was). The drag is a force and the command is in nominal newtons: it is fed forward as
``c v_d / k_T``, with ``k_T`` taken as ``b_hat ** s`` of the thrust-gain estimate (which is
``k_T m_A0 / m_A`` and cannot tell a thrust error from a mass error), ``s`` =
``controller.drag_ff_thrust_share`` (1: ``b_hat`` all thrust, the old law); the observers' known
drag is ``b_hat`` x that.

``no-do`` is the same with ``dist_F_hat = dist_M_hat = 0``. The arithmetic is written on floats
(about 10x faster than numpy on 3-vectors; see tools/bench.py).
"""

from __future__ import annotations

import math

from companion.config import Config
from companion.geometry import force_to_attitude
from companion.types import ControlCommand, RefPoint, SlungState, Vec3

from .base import saturate_force
from .observers import FiniteTimeObserver
from .prefilter import LoadStateFilter
from .thrust_gain import ThrustGainObserver, ThrustGainRLS


def _rotate(v: Vec3, w: Vec3, h: float) -> Vec3:
    """v rotated by the rotation vector w h (Rodrigues): keeps a unit vector unit."""
    wx, wy, wz = w[0] * h, w[1] * h, w[2] * h
    a = math.sqrt(wx * wx + wy * wy + wz * wz)
    if a < 1e-12:
        return v
    kx, ky, kz = wx / a, wy / a, wz / a
    c, s = math.cos(a), math.sin(a)
    kv = kx * v[0] + ky * v[1] + kz * v[2]
    cx, cy, cz = ky * v[2] - kz * v[1], kz * v[0] - kx * v[2], kx * v[1] - ky * v[0]
    return (
        v[0] * c + cx * s + kx * kv * (1 - c),
        v[1] * c + cy * s + ky * kv * (1 - c),
        v[2] * c + cz * s + kz * kv * (1 - c),
    )


# m/s^3: the default clamp of the reference jerk fed forward (controller.reference_jerk_ff_max;
# a mission's step in acceleration is one sample of Delta a / dt; 0.8 m circle at 1 m/s:
# 1.6 m/s^3). Designed profiles set 3.12 (design/profile.py JERK_FF_MAX).
JERK_FF_MAX = 20.0


class CompositeBackstepping:
    """Controller 'proposed' (observers on) or 'no-do' (observers off); see module docstring."""

    def __init__(self, cfg: Config, observers: bool = True) -> None:
        self.name = "proposed" if observers else "no-do"
        self.observers = observers and cfg.controller.observer.enabled
        self.configure(cfg)
        self.q_d: Vec3 = (0.0, 0.0, 1.0)
        self.omega_Ld: Vec3 = (0.0, 0.0, 0.0)
        self.F_prev: Vec3 = (0.0, 0.0, -self.m_A0 * self.g)
        self.F_tf: Vec3 = self.F_prev
        self.hold = False
        self.ff_f: Vec3 = (0.0, 0.0, 0.0)
        self.a_prev: Vec3 | None = None  # the reference acceleration of the previous sample
        # do_F estimates an acceleration (dist_F / m_A0): its clamp is max_force / m_A0.
        self.do_F = FiniteTimeObserver(
            cfg.controller.observer, cfg.controller.observer.max_force / self.m_A0
        )
        self.do_M = FiniteTimeObserver(cfg.controller.observer, cfg.controller.observer.max_moment)
        pf = cfg.controller.prefilter
        tg = cfg.controller.thrust_gain
        tg_obs = tg.enabled and tg.method == "observer"
        self.pf = (
            LoadStateFilter(
                pf, 1.0 / cfg.sim.control_rate, tg if self.observers and not tg_obs else None
            )
            if pf.enabled
            else None
        )
        self.pf_v = pf.use_velocity
        self.pf_d = pf.disturbance_feed and self.pf is not None
        # Thrust-gain estimate b_hat (controller.thrust_gain): lives in the prefilter, which must
        # also be the disturbance feed (its d_z is what b_hat replaces).
        self.tg = tg.enabled and self.pf_d and self.observers and not tg_obs
        # method 'observer': b_hat from the v-DO (the deployment path, no prefilter).
        self.tgo = (
            ThrustGainObserver(
                tg,
                self.g,
                self.m_A0 * self.g,
                cfg.limits.thrust_max if cfg.limits.saturate else math.inf,
            )
            if tg_obs and self.observers and not self.pf_d
            else None
        )
        self.tgo_hover = tg.engage_from_hover
        self.tgo_noboost = tg.observer_feedback == "no-boost"
        self.b_engage = 1.0
        # method 'rls': b_hat from recursive least squares (control/thrust_gain.py), fed to the
        # prefilter every sample; r and u_z of the interval that ends at the next sample.
        self.rls = ThrustGainRLS(tg) if self.tg and tg.method == "rls" else None
        self._r_prev: Vec3 = (0.0, 0.0, 0.0)
        self._u_prev = 0.0
        self._z_prev = 0.0
        self._seeded = False
        self.dither = tg.dither if self.rls is not None else 0.0
        self.w_dither = 2.0 * math.pi * tg.dither_hz

    def configure(self, cfg: Config) -> None:
        """(Re)load gains and the nominal model; the filter and observer states are kept, so a
        gain change mid-flight is bumpless up to the change in the control law itself."""
        v, c, gn = cfg.vehicle, cfg.controller, cfg.controller.gains
        self.cfg = cfg
        self.m_Q, self.l, self.g = v.quad_mass, v.cable_length, v.gravity
        self.l0 = v.cable_length
        self.a_l = 2.0 * math.pi * c.cable_length_filter_hz
        self.m_A0 = v.quad_mass + v.load_mass
        self.k_p, self.k_v, self.k_q, self.k_w = gn.k_p, gn.k_v, gn.k_q, gn.k_omega
        self.k_f, self.k_fg = gn.k_f, gn.k_fgamma
        self.eps_t = c.epsilon_t
        self.limits = cfg.limits
        self.project = c.project_thrust
        self.ff = c.rate_feedforward
        self.zero_init = c.init == "zero"
        self.a_tf = 2.0 * math.pi * c.target_filter_hz
        aw = c.anti_windup
        self.v_max = aw.max_approach_speed
        self.sat_targets = aw.saturate_targets
        self.freeze = aw.freeze_observers
        self.a_ff = 2.0 * math.pi * c.feedforward_filter_hz
        self.scale4 = c.thrust_gain.scale_loop4
        self.jff = c.reference_jerk_ff
        self.jff_max = c.reference_jerk_ff_max
        self.drag_ff = c.drag_ff
        self.drag_share = c.drag_ff_thrust_share
        if hasattr(self, "do_F"):
            for do, clamp in (
                (self.do_F, c.observer.max_force / self.m_A0),
                (self.do_M, c.observer.max_moment),
            ):
                do.k1, do.k2, do.clamp = c.observer.k_d1, c.observer.k_d2, clamp
                do.bl, do.phi = c.observer.variant == "boundary-layer", c.observer.boundary_layer

    # ------------------------------------------------------------------ loops 1-2
    def _targets(self, p: Vec3, v: Vec3, r: RefPoint) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        """e_p, e_v, F_t (after (29)) and q_t from the load position and velocity used."""
        kp, kv, m, g = self.k_p, self.k_v, self.m_A0, self.g
        if self.tg:  # loop 2 in newtons of the vehicle that gets b x the nominal acceleration
            m = m / self.pf.b  # type: ignore[union-attr]
        elif self.tgo is not None:
            m = m / self.tgo.b
        pd, vd = r.p, r.v
        ad = r.a if r.a_ff is None else r.a_ff  # the reference preview's feed-forward
        epx, epy, epz = p[0] - pd[0], p[1] - pd[1], p[2] - pd[2]
        evx = v[0] - (-kp * epx + vd[0])
        evy = v[1] - (-kp * epy + vd[1])
        evz = v[2] - (-kp * epz + vd[2])
        kp2 = kp * kp
        if not self.observers:
            dF = (0.0, 0.0, 0.0)
        elif self.pf_d:
            dF = self.pf.d  # type: ignore[union-attr]
        else:
            dF = self.do_F.d_out
        c = self.v_max
        xx, xy, xz = kp * epx, kp * epy, kp * epz
        nx = math.sqrt(xx * xx + xy * xy + xz * xz) if c > 0.0 else 0.0
        if nx > c > 0.0:
            # Loop-1 anti-windup: v_Lt = -sat_c(K_p e_p) + p_Ld_dot, so a large error asks for an
            # approach speed of at most c; v_Lt_dot is the analytic derivative of the saturated
            # term (d/dt of c x/|x| = c/|x| (x_dot - x_hat (x_hat . x_dot)), x_dot = K_p e_p_dot).
            k = c / nx
            ux, uy, uz = xx / nx, xy / nx, xz / nx
            dx_, dy_, dz_ = kp * (v[0] - vd[0]), kp * (v[1] - vd[1]), kp * (v[2] - vd[2])
            dd = ux * dx_ + uy * dy_ + uz * dz_
            evx, evy, evz = (
                v[0] - (-k * xx + vd[0]),
                v[1] - (-k * xy + vd[1]),
                v[2] - (-k * xz + vd[2]),
            )
            ax_ = -k * (dx_ - ux * dd) + ad[0]
            ay_ = -k * (dy_ - uy * dd) + ad[1]
            az_ = -k * (dz_ - uz * dd) + ad[2]
            ftx = m * (-kv * evx + ax_) - m * dF[0]
            fty = m * (-kv * evy + ay_) - m * dF[1]
            ftz = m * (-kv * evz - g + az_) - m * dF[2]
        else:
            ftx = m * (-kv * evx + kp2 * epx - kp * evx + ad[0]) - m * dF[0]
            fty = m * (-kv * evy + kp2 * epy - kp * evy + ad[1]) - m * dF[1]
            ftz = m * (-kv * evz - g + kp2 * epz - kp * evz + ad[2]) - m * dF[2]
        if self.tgo is not None and self.tgo_noboost and self.tgo.b < 1.0:
            # b_hat < 1 (weaker rotors or a heavier vehicle): gravity, feed-forward and the
            # disturbance in the vehicle's newtons (m_A0 / b_hat), the feedback at m_A0: rotors
            # that give less thrust give less torque too, the attitude loop is slower, and
            # loops 1-2 must not speed up past it. F = m_fb (a - a_ff) + m a_ff.
            k, mm = self.m_A0 / m, m - self.m_A0
            ftx = k * ftx + mm * (ad[0] - dF[0])
            fty = k * fty + mm * (ad[1] - dF[1])
            ftz = k * ftz + mm * (ad[2] - g - dF[2])
        if ftz > self.eps_t:
            ftz = self.eps_t
        if self.sat_targets:
            # Command-filter anti-windup: keep F_t (hence q_t) inside the thrust and tilt limits, so
            # the filters (28), (34) never integrate toward a direction the vehicle cannot reach.
            (ftx, fty, ftz), _ = saturate_force((ftx, fty, ftz), self.limits)
        n = math.sqrt(ftx * ftx + fty * fty + ftz * ftz)
        q_t = (-ftx / n, -fty / n, -ftz / n)
        return (epx, epy, epz), (evx, evy, evz), (ftx, fty, ftz), q_t

    def reset(self, state: SlungState, ref: RefPoint) -> None:
        """Bumpless start: q_d at q_t and omega_Ld at omega_Lt (or the paper's zero start)."""
        if self.a_l > 0.0:
            self.l = self.l0
            self._measure_length(state, 1e9)  # start at the measured length
        self.do_F.reset(state.v_L)
        self.do_M.reset(state.omega)
        if self.pf is not None:
            self.pf.reset(state.p_L, state.v_L)
        if self.rls is not None:
            self.rls.reset()
            self._r_prev, self._u_prev, self._z_prev = (0.0, 0.0, 0.0), 0.0, 0.0
            self._seeded = False
        if self.tgo is not None:
            self.tgo.reset(self.b_engage if self.tgo_hover else 1.0)
        _, _, F_t, q_t = self._targets(state.p_L, state.v_L, ref)
        self.F_tf = F_t
        self.ff_f = (0.0, 0.0, 0.0)
        self.a_prev = None
        self.hold = False
        if self.zero_init:
            self.q_d, self.omega_Ld = (0.0, 0.0, 1.0), (0.0, 0.0, 0.0)
        else:
            self.q_d = q_t
            q = state.q
            kq = self.k_q  # omega_Lt with omega_d = 0 (q_d = q_t)
            self.omega_Ld = (
                -kq * (q_t[1] * q[2] - q_t[2] * q[1]),
                -kq * (q_t[2] * q[0] - q_t[0] * q[2]),
                -kq * (q_t[0] * q[1] - q_t[1] * q[0]),
            )
        self.F_prev = (0.0, 0.0, -self.m_A0 * self.g)

    def _measure_length(self, state: SlungState, dt: float) -> None:
        """Low-passed |p_L - p_Q| as the cable length, within [0.5, 2] x the nominal one."""
        pL, pQ = state.p_L, state.p_Q
        lm = math.sqrt((pL[0] - pQ[0]) ** 2 + (pL[1] - pQ[1]) ** 2 + (pL[2] - pQ[2]) ** 2)
        if not math.isfinite(lm):
            return
        lm = min(max(lm, 0.5 * self.l0), 2.0 * self.l0)
        self.l += (1.0 - math.exp(-self.a_l * dt)) * (lm - self.l)

    def step(self, state: SlungState, ref: RefPoint, dt: float) -> ControlCommand:
        if self.a_l > 0.0:
            self._measure_length(state, dt)
        q, w = state.q, state.omega
        qx, qy, qz = q
        wx, wy, wz = w
        m_Q, l = self.m_Q, self.l
        pf = self.pf
        rls = self.rls
        if rls is not None:
            b_new = rls.update(state.v_L[2], self._r_prev, self._u_prev, self._z_prev, dt)
            t_cal = self.cfg.controller.thrust_gain.calibrate_time
            if pf.t < t_cal:  # type: ignore[union-attr]
                pass  # the prefilter calibrates b_hat; the estimator's filters settle meanwhile
            elif not self._seeded:
                rls.seed(pf.b)  # type: ignore[union-attr]
                self._seeded = True
            else:
                pf.set_gain(b_new)  # type: ignore[union-attr]
        if pf is not None:
            p, v = pf.update(state.p_L, state.v_L if self.pf_v else None, dt, self.hold)
        else:
            p, v = state.p_L, state.v_L
        tg = self.tg
        tgo = self.tgo
        b = pf.b if tg else (tgo.b if tgo is not None else 1.0)  # type: ignore[union-attr]
        mql = m_Q * l / b if (tg or tgo is not None) and self.scale4 else m_Q * l
        if tgo is not None and self.tgo_noboost and b < 1.0:
            mql = m_Q * l  # as loop 2's feedback: no faster than the weaker rotors' attitude loop
        e_p, e_v, F_t, q_t = self._targets(p, v, ref)
        if self.a_tf > 0.0:  # optional low-pass of the target force ahead of the filter (28)
            a, o = 1.0 - math.exp(-self.a_tf * dt), self.F_tf
            F_t = (
                o[0] + a * (F_t[0] - o[0]),
                o[1] + a * (F_t[1] - o[1]),
                o[2] + a * (F_t[2] - o[2]),
            )
            self.F_tf = F_t
            n = math.sqrt(F_t[0] * F_t[0] + F_t[1] * F_t[1] + F_t[2] * F_t[2])
            q_t = (-F_t[0] / n, -F_t[1] / n, -F_t[2] / n)

        # Command filter (28) on the sphere.
        qd = self.q_d
        kf = self.k_f
        wdx = kf * (qd[1] * q_t[2] - qd[2] * q_t[1])
        wdy = kf * (qd[2] * q_t[0] - qd[0] * q_t[2])
        wdz = kf * (qd[0] * q_t[1] - qd[1] * q_t[0])
        if self.jff:
            a_r, a_p = (ref.a if ref.a_ff is None else ref.a_ff), self.a_prev
            self.a_prev = a_r
            if a_p is not None and dt > 0.0:
                # q_t = -F_t/|F_t|: its reference part moves at -P(m j_d)/|F_t|, and
                # q_t x q_t_dot = -(q_t x m j_d)/|F_t| is the rate that carries q_d along.
                jx, jy, jz = (a_r[0] - a_p[0]) / dt, (a_r[1] - a_p[1]) / dt, (a_r[2] - a_p[2]) / dt
                jn = math.sqrt(jx * jx + jy * jy + jz * jz)
                jm = self.jff_max
                if jn > jm:
                    jx, jy, jz = jx * jm / jn, jy * jm / jn, jz * jm / jn
                m = self.m_A0 / b  # F_t's mass on the reference acceleration (_targets)
                nF = math.sqrt(F_t[0] * F_t[0] + F_t[1] * F_t[1] + F_t[2] * F_t[2])
                k = -m / nF
                wdx += k * (q_t[1] * jz - q_t[2] * jy)
                wdy += k * (q_t[2] * jx - q_t[0] * jz)
                wdz += k * (q_t[0] * jy - q_t[1] * jx)

        # Parallel part (31).
        w2 = wx * wx + wy * wy + wz * wz
        par = qx * F_t[0] + qy * F_t[1] + qz * F_t[2] + mql * w2

        # Loop 3: cable direction.
        gx, gy, gz = qd[1] * qz - qd[2] * qy, qd[2] * qx - qd[0] * qz, qd[0] * qy - qd[1] * qx
        kq = self.k_q
        wltx, wlty, wltz = wdx - kq * gx, wdy - kq * gy, wdz - kq * gz
        wld = self.omega_Ld
        kfg = self.k_fg
        dwx, dwy, dwz = -kfg * (wld[0] - wltx), -kfg * (wld[1] - wlty), -kfg * (wld[2] - wltz)

        # Loop 4: cable rate.
        dM = self.do_M.d_out if self.observers else (0.0, 0.0, 0.0)
        kw = self.k_w
        ff = 1.0 if self.ff else 0.0
        if self.a_ff > 0.0:  # optional low-pass of the omega_Ld_dot feed-forward
            a, o = 1.0 - math.exp(-self.a_ff * dt), self.ff_f
            o = (o[0] + a * (dwx - o[0]), o[1] + a * (dwy - o[1]), o[2] + a * (dwz - o[2]))
            self.ff_f = o
            fx_, fy_, fz_ = o
        else:
            fx_, fy_, fz_ = dwx, dwy, dwz
        sx = mql * (-kw * (wx - wld[0]) + ff * fx_ - dM[0])
        sy = mql * (-kw * (wy - wld[1]) + ff * fy_ - dM[1])
        sz = mql * (-kw * (wz - wld[2]) + ff * fz_ - dM[2])
        Fx = par * qx + (qy * sz - qz * sy)
        Fy = par * qy + (qz * sx - qx * sz)
        Fz = par * qz + (qx * sy - qy * sx)

        cdr = self.drag_ff
        vf_d = ref.v if ref.v_ff is None else ref.v_ff
        cdm = cdr  # the drag in the observers' model: its newtons are b x the commanded ones
        if cdr > 0.0:  # the body drag at the reference velocity, on the vehicle (newtons / k_T)
            vf = vf_d
            e = self.drag_share
            if e == 1.0:
                k = cdr / b  # k_T = b_hat
            else:  # k_T = b_hat ** e (controller.drag_ff_thrust_share), the rest is mass
                k = cdr / b**e
                cdm = k * b
            Fx, Fy, Fz = Fx + k * vf[0], Fy + k * vf[1], Fz + k * vf[2]
        F, sat = saturate_force((Fx, Fy, Fz), self.limits)
        if not (math.isfinite(F[0]) and math.isfinite(F[1]) and math.isfinite(F[2])):
            raise FloatingPointError(f"controller produced a non-finite force {F}")
        att, T = force_to_attitude(F, ref.yaw)
        td = state.thrust_dir
        if self.project and td is not None:
            T = max(F[0] * td[0] + F[1] * td[1] + F[2] * td[2], self.limits.thrust_min)
        zeta = 0.0
        if self.dither > 0.0:  # the thrust-gain estimator's excitation (control/thrust_gain.py)
            zeta = self.w_dither * state.t
            T = min(T * (1.0 + self.dither * math.sin(zeta)), self.limits.thrust_max)

        # Observers: the force actually applied is the magnitude along the measured thrust axis.
        if self.observers or pf is not None:
            Fo = (T * td[0], T * td[1], T * td[2]) if td is not None else F
            w2 = wx * wx + wy * wy + wz * wz
            self.hold = hold = self.freeze and sat
            # controller.drag_ff: the drag it feeds forward is in the observers' model (else they
            # would learn it too and it would be compensated twice); taken at the reference
            # velocity, not the measured one, so that at rest nothing changes and the observers
            # learn the drag's error c (v_d - v_Q).
            vq = vf_d
            fd = (-cdm * vq[0], -cdm * vq[1], -cdm * vq[2])
            dpar = (qx * fd[0] + qy * fd[1] + qz * fd[2]) / self.m_A0
            if tg:
                # v_L_dot = u + b r: r the nominal thrust acceleration, u the rest of (9).
                ft, cen = (
                    (qx * Fo[0] + qy * Fo[1] + qz * Fo[2]) / self.m_A0,
                    -m_Q * l * w2 / self.m_A0,
                )
                cen += dpar
                u = (cen * qx, cen * qy, cen * qz + self.g)
                Fb = (b * Fo[0] + fd[0], b * Fo[1] + fd[1], b * Fo[2] + fd[2])
                self._update_observers(state, v, u, Fb, dt, hold)
                pf.set_input(u, (ft * qx, ft * qy, ft * qz))  # type: ignore[union-attr]
                self._r_prev, self._u_prev, self._z_prev = (ft * qx, ft * qy, ft * qz), u[2], zeta
            elif tgo is not None:
                # v_L_dot = b r + u as above, with b_hat; then b_hat takes its share of d_z.
                ft = (qx * Fo[0] + qy * Fo[1] + qz * Fo[2]) / self.m_A0
                rad = b * ft - m_Q * l * w2 / self.m_A0 + dpar
                u = (rad * qx, rad * qy, rad * qz + self.g)
                Fb = (b * Fo[0] + fd[0], b * Fo[1] + fd[1], b * Fo[2] + fd[2])
                self._update_observers(state, v, u, Fb, dt, hold)
                if not hold:
                    r_n = (ft * qx, ft * qy, ft * qz)
                    db = tgo.transfer(self.do_F.d_out, r_n, dt, T)
                    if db != 0.0:
                        self.do_F.shift((db * r_n[0], db * r_n[1], db * r_n[2]))
                if pf is not None:
                    pf.set_input(u)
            else:
                rad = (qx * Fo[0] + qy * Fo[1] + qz * Fo[2] - m_Q * l * w2) / self.m_A0 + dpar
                u = (rad * qx, rad * qy, rad * qz + self.g)  # known part of v_L_dot (9)
                if self.observers:
                    Fd = (Fo[0] + fd[0], Fo[1] + fd[1], Fo[2] + fd[2]) if cdr > 0.0 else Fo
                    self._update_observers(state, v, u, Fd, dt, hold)
                if pf is not None:
                    pf.set_input(u)

        # Propagate the filter states to the next sample.
        self.q_d = _rotate(qd, (wdx, wdy, wdz), dt)
        self.omega_Ld = (wld[0] + dt * dwx, wld[1] + dt * dwy, wld[2] + dt * dwz)
        self.F_prev = F
        return ControlCommand(
            F=F,
            thrust=T,
            attitude=att,
            e_p=e_p,
            e_v=e_v,
            q_d=qd,
            omega_Ld=wld,
            dist_F=self.dist_F_hat(),
            dist_M=dM,
            saturated=sat,
        )

    @property
    def thrust_gain(self) -> float:
        """The thrust-gain estimate ``b_hat`` in use (1 when none is estimated)."""
        if self.tg:
            return self.pf.b  # type: ignore[union-attr]
        return self.tgo.b if self.tgo is not None else 1.0

    def set_engage_hover(self, assumed: float | None, actual: float | None) -> None:
        """The hover throttle the thrust model converts with (``assumed``) and the one the
        autopilot was holding the vehicle with before engagement (``actual``): the next
        :meth:`reset` starts ``b_hat`` at their ratio (method observer, ``engage_from_hover``),
        so the first command holds the vehicle where the autopilot did. Unknown or implausible
        (outside [b_min, b_max] after the clamp): 1."""
        b0 = 1.0
        if assumed is not None and actual is not None and actual > 0.0 and assumed > 0.0:
            r = assumed / actual
            if math.isfinite(r):
                b0 = r
        self.b_engage = b0

    def dist_F_hat(self) -> Vec3:
        d = self.pf.d if self.pf_d else self.do_F.d_out  # type: ignore[union-attr]
        m = self.m_A0
        return (m * d[0], m * d[1], m * d[2]) if self.observers else (0.0, 0.0, 0.0)

    def _update_observers(
        self, s: SlungState, v: Vec3, u: Vec3, Fo: Vec3, h: float, hold: bool = False
    ) -> None:
        """v-DO (25) on the load velocity ``v`` used by the loops with the known part ``u`` of
        v_L_dot (9); omega-DO (38) with -q x F_o / (m_Q l) (11)."""
        qx, qy, qz = s.q
        m_Q, l = self.m_Q, self.l
        if not self.pf_d:
            self.do_F.update(v, u, h, hold)
        k = -1.0 / (m_Q * l)  # omega_dot nominal = -q x F_o / (m_Q l)
        fM = (
            k * (qy * Fo[2] - qz * Fo[1]),
            k * (qz * Fo[0] - qx * Fo[2]),
            k * (qx * Fo[1] - qy * Fo[0]),
        )
        self.do_M.update(s.omega, fM, h, hold)
