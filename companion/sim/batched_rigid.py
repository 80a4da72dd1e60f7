"""Batched closed loop on the rigid body behind the PX4 or ArduPilot inner loop (issue 17): N
runs of companion.sim.offline.simulate with ``plant.model: rigid-body``, ``plant.inner_loop:
px4`` or ``ardupilot``.

The 1 kHz part (inner loop + rigid body, ~95 % of a scalar run's time) is
companion/sim/rigid_kernel.py compiled by numba over the N runs: the scalar equations, bit for
bit. The 100 Hz part is batched.py's array controllers (``proposed`` / ``no-do`` / ``quad``,
bit-identical to the scalar ones) and :func:`_setpoints`, SetpointConverter.convert on arrays
(attitude lead, ArduPilot's angle-boost compensation). The quadrotor disturbance Delta_q per
truth sub-step comes from batched.py's ``_Plant.quad_force`` (the scalar draws). Run parameters
are read from one scalar :class:`~companion.model.airframe.Airframe` per run
(:func:`rigid_kernel.pack_run`). The runtime supervisor's verdict on the runs the screen flags
is made from the batch's own recorded steps (:func:`_replay_verdict`,
``AbortMonitor.replay``), so no run is flown twice for it.

``unsupported_rigid(cfg)`` names what is not covered; with it empty the per-run results equal the
scalar engine's (tests/test_sim_batched_rigid.py). Pure: no I/O.
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion.config import Config
from companion.control.setpoint import ANGLE_BOOST_COS_MIN, SetpointConverter
from companion.geometry import body_z_of, cross, force_to_attitude, quat_mul
from companion.model.airframe import Airframe
from companion.reference import engaged, make_reference
from companion.runtime.estimation import Estimate
from companion.types import ControlCommand, SlungState

from . import rigid_kernel as rk
from .abort_checks import AbortMonitor, Screen, verdict_dict
from .batched import (
    BatchResult,
    _Plant,
    _Proposed,
    _Quad,
    batch_inputs,
    diverging,
    draw_noise,
    error_stats,
    noisy_measurement,
    unsupported_controller,
)

_ZERO3 = (0.0, 0.0, 0.0)
_Q1 = (1.0, 0.0, 0.0, 0.0)


def unsupported_rigid(cfg: Config) -> list[str]:
    """Why ``cfg`` (a rigid-body config) cannot run on the batched rigid-body engine."""
    from companion.model.sensing import delays_active, noise_active

    why = []
    pc, c = cfg.plant, cfg.controller
    why += rk.unsupported_kernel(cfg)
    if cfg.sim.measurement != "truth":
        why.append(f"sim.measurement {cfg.sim.measurement} (only 'truth')")
    why += unsupported_controller(c)
    if delays_active(pc.delays) or noise_active(pc.delays):
        why.append("plant.delays (no delay lines or IMU noise on this engine yet)")
    if pc.thrust_sag.fraction > 0.0:
        why.append("plant.thrust_sag")
    if pc.payload_change.time is not None:
        why.append("plant.payload_change")
    if c.rate_ff_hz > 0.0:
        why.append("controller.rate_ff_hz > 0 (set-point body rates)")
    return why


def _force_to_attitude(F, yaw: float):  # noqa: ANN001, ANN202 - arrays
    """geometry.force_to_attitude on (N,) arrays (attitude_from_b3, rot_to_quat and
    quat_normalize's branches as selections; the same operations in the same order)."""
    T = np.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
    b3 = (-F[0] / T, -F[1] / T, -F[2] / T)
    b2 = cross(b3, (math.cos(yaw), math.sin(yaw), 0.0))
    n2 = np.sqrt(b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2])
    alt = n2 < 1e-6
    if alt.any():
        b2a = cross(b3, (-math.sin(yaw), math.cos(yaw), 0.0))
        b2 = tuple(np.where(alt, b2a[i], b2[i]) for i in range(3))
        n2a = np.sqrt(b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2])
        n2 = np.where(alt, n2a, n2)
    b2 = (b2[0] / n2, b2[1] / n2, b2[2] / n2)
    b1 = cross(b2, b3)
    r00, r01, r02 = b1[0], b2[0], b3[0]
    r10, r11, r12 = b1[1], b2[1], b3[1]
    r20, r21, r22 = b1[2], b2[2], b3[2]
    tr = r00 + r11 + r22
    c0 = tr > 0.0
    c1 = ~c0 & (r00 > r11) & (r00 > r22)
    c2 = ~c0 & ~c1 & (r11 > r22)
    s0 = 2.0 * np.sqrt(tr + 1.0)
    s1 = 2.0 * np.sqrt(1.0 + r00 - r11 - r22)
    s2 = 2.0 * np.sqrt(1.0 + r11 - r00 - r22)
    s3 = 2.0 * np.sqrt(1.0 + r22 - r00 - r11)
    cands = (
        (0.25 * s0, (r21 - r12) / s0, (r02 - r20) / s0, (r10 - r01) / s0),
        ((r21 - r12) / s1, 0.25 * s1, (r01 + r10) / s1, (r02 + r20) / s1),
        ((r02 - r20) / s2, (r01 + r10) / s2, 0.25 * s2, (r12 + r21) / s2),
        ((r10 - r01) / s3, (r02 + r20) / s3, (r12 + r21) / s3, 0.25 * s3),
    )
    q = tuple(
        np.where(c0, cands[0][j], np.where(c1, cands[1][j], np.where(c2, cands[2][j], cands[3][j])))
        for j in range(4)
    )
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sg = np.where(q[0] >= 0.0, 1.0 / n, -1.0 / n)
    return (q[0] * sg, q[1] * sg, q[2] * sg, q[3] * sg), T


def _setpoints(conv: SetpointConverter, F, T, att, yaw: float):  # noqa: ANN001, ANN202
    """SetpointConverter.convert (no angle boost, no rate feed-forward) of the runs' forces on
    (N,) arrays: (q_sp, normalised thrust). ``att`` the measured attitude or None."""
    q_sp, _ = _force_to_attitude(F, yaw)
    if att is not None:
        b3 = body_z_of(att)
        T = np.maximum(-(F[0] * b3[0] + F[1] * b3[1] + F[2] * b3[2]), 0.0)
        if conv.lead > 0.0:
            c = body_z_of(q_sp)
            k = conv.lead
            d = (c[0] + k * (c[0] - b3[0]), c[1] + k * (c[1] - b3[1]), c[2] + k * (c[2] - b3[2]))
            n = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            # _tilt_limited
            x, y, z = d[0] / n, d[1] / n, d[2] / n
            ct = conv.cos_tilt
            lim = z < ct
            h = np.sqrt(x * x + y * y)
            st = math.sqrt(1.0 - ct**2)
            hz = h > 1e-12
            x, y, z = (
                np.where(lim, np.where(hz, x / h * st, 0.0), x),
                np.where(lim, np.where(hz, y / h * st, 0.0), y),
                np.where(lim, np.where(hz, ct, 1.0), z),
            )
            # _swing(c, (x, y, z))
            cc = c[0] * x + c[1] * y + c[2] * z
            sx, sy, sz = c[1] * z - c[2] * y, c[2] * x - c[0] * z, c[0] * y - c[1] * x
            w = 1.0 + cc
            ns = np.sqrt(w * w + sx * sx + sy * sy + sz * sz)
            opp = w < 1e-9
            sw = (
                np.where(opp, 1.0, w / ns),
                np.where(opp, 0.0, sx / ns),
                np.where(opp, 0.0, sy / ns),
                np.where(opp, 0.0, sz / ns),
            )
            led = quat_mul(sw, q_sp)
            use = n > 1e-9
            q_sp = tuple(np.where(use, led[j], q_sp[j]) for j in range(4))
    lim = conv.limits
    Tc = np.minimum(np.maximum(T, lim.thrust_min), lim.thrust_max)
    m = conv.map
    if m.kind == "linear":
        u = m.hover_throttle * Tc / m.hover_thrust
    else:
        u = np.sqrt(np.maximum(Tc, 0.0) / m.max_thrust)
    u = np.minimum(np.maximum(u, m.lo), m.hi)
    if conv.angle_boost:  # boost_compensation: the measured tilt (the set point's without one)
        cz = body_z_of(att if att is not None else q_sp)[2]
        u = u * np.minimum(np.maximum(cz, ANGLE_BOOST_COS_MIN), 1.0)
    return q_sp, u


def _measured(x, L, g, with_noise, sig_p, sig_v) -> dict:  # noqa: ANN001 - arrays
    """The state the controller is given (offline.simulate's truth measurement, with the
    scenario's noise ``g`` (6, N) where ``with_noise``) from the rigid body's state rows ``x``
    (15, N): the batched engine's dict p, v, q, w, pQ, vQ, td."""
    p_L, v_L = (x[0], x[1], x[2]), (x[3], x[4], x[5])
    qx, qy, qz, wx, wy, wz = x[6], x[7], x[8], x[9], x[10], x[11]
    pq = (x[0] - L * qx, x[1] - L * qy, x[2] - L * qz)
    vq = (
        x[3] - L * (wy * qz - wz * qy),
        x[4] - L * (wz * qx - wx * qz),
        x[5] - L * (wx * qy - wy * qx),
    )
    if g is not None:
        p_m, v_m, pq, vq = noisy_measurement(p_L, v_L, pq, vq, g, with_noise, sig_p, sig_v)
    else:
        p_m, v_m = p_L, v_L
    td = (x[12].copy(), x[13].copy(), x[14].copy())  # RigidBodyPlant.thrust_dir: -b3
    return {"p": p_m, "v": v_m, "q": (qx, qy, qz), "w": (wx, wy, wz), "pQ": pq, "vQ": vq, "td": td}


def _at(a, i: int):  # noqa: ANN001, ANN202
    return a[i] if np.ndim(a) else a


def _replay_verdict(
    cfg: Config,
    x: np.ndarray,
    sat: np.ndarray,
    p_used: np.ndarray | None,
    ref_p: np.ndarray,
    h: float,
    L: float,
    g: np.ndarray | None,
    with_noise: bool,
    sig_p: float,
    sig_v: float,
    quiet_until: int = 0,
    configs: dict | None = None,
) -> dict | None:
    """The runtime supervisor's verdict on one run (abort_checks.AbortMonitor, as the scalar
    engine feeds it), from the run's recorded steps: ``x`` (n, 15) the state rows before each
    control step, ``sat`` the controller's saturation flags, ``p_used`` (n, 3) the load position
    loop 1 used (the prefilter's; None: the measured one), ``ref_p`` (n, 3) the reference
    position given, ``g`` (6, n) the run's noise."""
    n = x.shape[0]
    mon = AbortMonitor(cfg, configs=configs)
    if n == 0:
        return None
    s = _measured(x.T, L, g[:, :n] if g is not None else None, with_noise, sig_p, sig_v)
    k = ("p", "v", "q", "w", "pQ", "vQ", "td")
    cols = [c for key in k for c in s[key]]
    # abort_checks._estimate on every step at once (the same operations, elementwise).
    fin = np.isfinite(cols[0])
    for c in cols[1:9] + cols[12:18]:  # p_L, v_L, q, p_Q, v_Q
        fin &= np.isfinite(c)
    p, q = s["p"], s["pQ"]
    d = (p[0] - q[0], p[1] - q[1], p[2] - q[2])
    length = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    pu = s["p"] if p_used is None else (p_used[:, 0], p_used[:, 1], p_used[:, 2])
    e = [pu[j] - ref_p[:, j] for j in range(3)]
    rows = zip(
        *[c.tolist() for c in cols],
        *[c.tolist() for c in e],
        sat.tolist(),
        fin.tolist(),
        length.tolist(),
    )

    def steps():  # noqa: ANN202
        for j, c in enumerate(rows):
            t = j * h
            cmd = ControlCommand(_ZERO3, 0.0, _Q1, (c[21], c[22], c[23]), saturated=c[24])
            if 0 < j < quiet_until:
                yield t, None, cmd
                continue
            st = SlungState(
                t,
                (c[0], c[1], c[2]),
                (c[3], c[4], c[5]),
                (c[6], c[7], c[8]),
                (c[9], c[10], c[11]),
                (c[12], c[13], c[14]),
                (c[15], c[16], c[17]),
                (c[18], c[19], c[20]),
            )
            est = Estimate(t, j + 1, st, True, True, True, c[25], True, c[26])
            yield t, est, cmd

    mon.replay(steps(), quiet_until)
    return verdict_dict(mon)


def simulate_batch_rigid(
    cfg: Config,
    seeds: list[int] | np.ndarray,
    factors: dict[str, np.ndarray] | None = None,
    record: bool = False,
    params: dict[str, np.ndarray] | None = None,
    noise_scale: np.ndarray | None = None,
    scalar_setpoints: bool = False,
    verdicts: bool = True,
    quiet: bool = True,
) -> BatchResult:
    """As :func:`companion.sim.batched.simulate_batch`, for a rigid-body + PX4 config.
    ``scalar_setpoints``: convert the forces per run with the scalar SetpointConverter (slower;
    the reference for :func:`_setpoints`). ``verdicts``: the runtime supervisor's verdict on
    every run the screen flags, fed from the batch's own steps (``BatchResult.verdicts``; the
    Monte Carlo then re-flies none of them); ``quiet``: skip ``assess`` on the steps before a
    run's first flag (AbortMonitor.replay's ``quiet_until``; False feeds every step, the
    reference)."""
    from companion.sim.montecarlo import Sample, apply_sample

    why = unsupported_rigid(cfg)
    if why:
        raise ValueError("batched rigid-body engine cannot run this config: " + "; ".join(why))
    seeds, N, f, pr, sig_p, sig_v, with_noise = batch_inputs(
        cfg, seeds, factors, params, noise_scale
    )
    sc = cfg.scenario
    h = 1.0 / cfg.sim.control_rate
    n_steps = int(round(sc.duration / h))
    noisy = bool(with_noise.any())
    t0 = time.perf_counter()
    step = rk.kernel(True)
    G = None
    if noisy:
        G = np.zeros((n_steps, 6, N))
        for i in np.flatnonzero(with_noise):
            G[:, :, i] = draw_noise(int(seeds[i]), n_steps)
    ref = make_reference(sc.reference)
    ic = sc.initial
    p0 = ic.p_L if ic.p_L is not None else ref.sample(0.0).p
    # Per run: the scalar airframe (its parameters) and set-point converter, as simulate builds.
    S = np.empty((N, rk.S_SIZE))
    P = np.empty((N, rk.P_SIZE))
    convs: list[SetpointConverter] = []
    cfg_runs: list[Config] = []
    hov = cfg.sim_vehicle.hover_throttle if cfg.thrust_model.hover_throttle is None else None
    for i in range(N):
        s_i = Sample(index=i, seed=int(seeds[i]), **{k: float(f[k][i]) for k in f})
        c_i = apply_sample(cfg, s_i)
        cfg_runs.append(c_i)
        af = Airframe(
            c_i,
            personality=cfg.mavlink.autopilot,
            disturbances=sc.disturbances,
            truth_rate=cfg.sim.truth_rate,
            seed=int(seeds[i]),
        )
        af.reset(p0, ic.v_L, ic.q)
        S[i], P[i] = rk.pack_run(af)
        convs.append(SetpointConverter(c_i, hover_throttle=hov, angle_boost=af.angle_boost))
    dist = _Plant(cfg, f, seeds)  # for quad_force only: Delta_q of every run at time t
    n_sub = max(1, int(round(h * cfg.sim.truth_rate)))
    h_sub = h / n_sub
    t_plant = 0.0  # the scalar plant's clock (+= h_sub per sub-step, as RigidBodyPlant.t)
    kind = cfg.controller.type
    ctrl = _Quad(cfg, pr) if kind == "quad" else _Proposed(cfg, kind == "proposed", N, pr)
    p2 = rk.pow2()
    if p2 is not None and kind != "quad":
        ctrl.pow2 = p2
    engage = engaged(p0, ref, cfg.sim.engage_blend_s)
    project = cfg.controller.project_thrust
    TQ = np.zeros((N, n_sub, 5))
    DQ = np.zeros((N, n_sub, 3))
    NZ = np.zeros((N, 1, 6))  # no IMU noise on this engine
    REC = np.zeros((N, 0, rk.R_SIZE))

    alive = np.ones(N, dtype=bool)
    diverged = np.zeros(N, dtype=bool)
    steps = np.zeros(N, dtype=np.int64)
    err = np.full((n_steps, N), np.nan)
    sat_rec = np.zeros((n_steps, N), dtype=bool)
    tilt_max = np.full(N, -np.inf)
    pl_rec = np.full((n_steps, N, 3), np.nan) if record else None
    th_rec = np.full((n_steps, N), np.nan) if record else None
    e_max = sc.max_error_m
    L = P[:, rk.P_L]
    # Runs the runtime supervisor might hand back: the Monte Carlo re-flies them on the scalar
    # engine for the verdict, as for the reduced plant.
    screen = Screen(cfg, N, h)
    # The supervisor's inputs of every step, for the runs the screen flags (replayed at the end).
    hist = np.empty((n_steps, N, 15)) if verdicts else None
    hist_p = None
    if verdicts and kind != "quad" and ctrl.pf is not None:
        hist_p = np.empty((n_steps, N, 3))
    hist_sat = np.zeros((n_steps, N), dtype=bool)
    ref_p = np.zeros((n_steps, 3))
    fed = np.zeros(N, dtype=np.int64)
    with np.errstate(all="ignore"):
        for k in range(n_steps):
            t = k * h
            if hist is not None:
                hist[k] = S[:, rk.S_X : rk.S_X + 15]
            x = S[:, rk.S_X : rk.S_X + 15].T
            s = _measured(x, L, G[k] if noisy else None, with_noise, sig_p, sig_v)
            p_L = (x[0], x[1], x[2])
            td = s["td"]
            r_traj = ref.sample(t)
            r = engage.blend(t, r_traj) if engage is not None else r_traj
            if k == 0:
                ctrl.reset(s, r)
            tilt = np.degrees(np.arccos(np.clip(-td[2], -1.0, 1.0)))
            F, T, sat, bad = ctrl.step(s, r, h)
            screen.step(s, r.p, sat, alive & ~bad)
            if hist is not None:
                fed += alive & ~bad
                hist_sat[k] = sat
                if hist_p is not None:
                    hist_p[k] = np.stack(ctrl.p_used, axis=1)
                ref_p[k] = r.p
            tilt_max = np.where(alive & ~bad, np.maximum(tilt_max, tilt), tilt_max)
            stop = alive & bad
            diverged |= stop
            alive &= ~bad
            rp = r_traj.p
            e = np.sqrt((p_L[0] - rp[0]) ** 2 + (p_L[1] - rp[1]) ** 2 + (p_L[2] - rp[2]) ** 2)
            err[k] = np.where(alive, e, np.nan)
            sat_rec[k] = sat & alive
            steps += alive
            if record:
                for i in range(3):
                    pl_rec[k, :, i] = np.where(alive, p_L[i], np.nan)
                th_rec[k] = np.where(alive, T, np.nan)
            # Set points: offline.simulate's SetpointConverter path, on arrays (per run with
            # the scalar converter when ``scalar_setpoints``, the reference the tests compare).
            if scalar_setpoints:
                Fl = np.stack(F).T.tolist()
                Tl = np.broadcast_to(T, (N,)).tolist()
                att_all = S[:, rk.S_ATT : rk.S_ATT + 4].tolist() if project else None
                for i in np.flatnonzero(alive).tolist():
                    Fi = (Fl[i][0], Fl[i][1], Fl[i][2])
                    q_att, _ = force_to_attitude(Fi, r.yaw)
                    cmd = ControlCommand(F=Fi, thrust=Tl[i], attitude=q_att)
                    a_i = tuple(att_all[i]) if att_all is not None else None
                    sp = convs[i].convert(cmd, a_i, t)
                    TQ[i, :, 0:4] = sp.q
                    TQ[i, :, 4] = sp.thrust_norm
            else:
                att = tuple(S[:, rk.S_ATT + j] for j in range(4)) if project else None
                q_sp, u_sp = _setpoints(convs[0], F, np.broadcast_to(T, (N,)), att, r.yaw)
                for j in range(4):
                    TQ[:, :, j] = np.where(alive, q_sp[j], TQ[:, 0, j])[:, None]
                TQ[:, :, 4] = np.where(alive, u_sp, TQ[:, 0, 4])[:, None]
            if dist.on:
                for j in range(n_sub):
                    qf = dist.quad_force(t_plant + 0.5 * h_sub)
                    DQ[:, j, 0] = qf[0]
                    DQ[:, j, 1] = qf[1]
                    DQ[:, j, 2] = qf[2]
                    t_plant = t_plant + h_sub
            S[~alive, rk.S_SLACK] = np.where(
                S[~alive, rk.S_SLACK] > 0.5, S[~alive, rk.S_SLACK], 2.0
            )
            step(S, P, TQ, DQ, h, n_sub, NZ, REC)
            x = S[:, rk.S_X : rk.S_X + 3].T
            stop = diverging(x, alive, ref, t + h, e_max)
            diverged |= stop
            alive &= ~stop
            if not alive.any():
                break
    rmse, rmse_s, mx, satf = error_stats(err, sat_rec, h, sc.steady_after)
    slack = np.abs(S[:, rk.S_SLACK] - 1.0) < 0.25
    out_verdicts = None
    if hist is not None:
        out_verdicts = [None] * N
        # The supervisor reads no plant value: one validated config per set of start checks
        # left out serves every run (the runs' configs differ only in their plant errors).
        sup_configs: dict = {}
        for i in np.flatnonzero(screen.flagged & ~slack).tolist():
            g_i = G[:, :, i].T if noisy else None
            out_verdicts[i] = _replay_verdict(
                cfg_runs[i],
                hist[: fed[i], i],
                hist_sat[: fed[i], i],
                None if hist_p is None else hist_p[: fed[i], i],
                ref_p[: fed[i]],
                h,
                L[i],
                g_i,
                bool(with_noise[i]),
                _at(sig_p, i),
                _at(sig_v, i),
                int(screen.first[i]) if quiet else 0,
                sup_configs,
            )
    return BatchResult(
        rmse_m=rmse,
        rmse_steady_m=rmse_s,
        max_error_steady_m=mx,
        saturated_fraction=satf,
        max_tilt_deg=np.where(np.isfinite(tilt_max), tilt_max, np.nan),
        min_tension_n=S[:, rk.S_MINTL].copy(),
        diverged=diverged,
        needs_scalar=slack,
        steps=steps,
        wall_time_s=time.perf_counter() - t0,
        p_L=pl_rec,
        thrust=th_rec,
        maybe_abort=screen.flagged,
        verdicts=out_verdicts,
    )
