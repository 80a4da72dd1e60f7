"""Choose the batched rigid-body engine by measuring (issue 17 item 2): numba on the scalar kernel
(companion/sim/rigid_kernel.py: rigid body + PX4 inner loop, one 10 ms control step = 10 truth
sub-steps) against numpy over (N,) arrays (the rigid-body sub-step alone, batched.py's style: a
lower bound for a numpy engine, which would add the PX4 loop on top) and the scalar
``Airframe.step``. Prints us per 1 ms sub-step per run for each N, and the JIT warm-up (compile
with an empty cache, load from numba's cache).

    python tools/rigid_kernel_bench.py [--n 1 100 1000] [--steps 100]

The warm-up numbers need a process with nothing compiled yet: run it twice (first with
``--clear-cache``) to see both.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from companion.config import load_config
from companion.geometry import attitude_from_b3
from companion.model.airframe import Airframe
from companion.model.inner_loop.base import AttitudeTarget
from companion.sim import rigid_kernel as rk


def _airframes(n: int) -> list[Airframe]:
    base = load_config(
        "px4_mocap", vehicle_preset="px4-sih", overrides=["plant.model=rigid-body"]
    ).config
    base.plant.delays = type(base.plant.delays)()
    out = []
    for i in range(n):
        c = base.model_copy(deep=True)
        c.plant.load_mass *= 1.0 + 0.3 * math.sin(i)
        af = Airframe(c, personality="px4", disturbances=False, seed=i)
        af.reset((0.0, 0.0, -2.0))
        out.append(af)
    return out


def _target(t: float) -> tuple[tuple[float, ...], float]:
    tilt = 0.15 * math.sin(2.0 * t)
    b3 = (math.sin(tilt), 0.0, math.cos(tilt))
    return attitude_from_b3(b3, 0.0), 0.45 + 0.05 * math.sin(3.0 * t)


def bench_kernel(n: int, steps: int, compiled: bool) -> float:
    afs = _airframes(n)
    rows = [rk.pack_run(af) for af in afs]
    S = np.array([r[0] for r in rows])
    P = np.array([r[1] for r in rows])
    DQ = np.zeros((n, 10, 3))
    TQ = np.zeros((n, 10, 5))
    NZ, REC = np.zeros((n, 1, 6)), np.zeros((n, 0, rk.R_SIZE))
    step = rk.kernel(compiled)
    t0 = time.perf_counter()
    for k in range(steps):
        q, thr = _target(k * 0.01)
        TQ[:, :, :4] = q
        TQ[:, :, 4] = thr
        step(S, P, TQ, DQ, 0.01, 10, NZ, REC)
    return (time.perf_counter() - t0) / (steps * 10 * n) * 1e6


def bench_scalar(steps: int) -> float:
    (af,) = _airframes(1)
    t0 = time.perf_counter()
    for k in range(steps):
        q, thr = _target(k * 0.01)
        af.step(AttitudeTarget(q, thr), 0.01)
    return (time.perf_counter() - t0) / (steps * 10) * 1e6


def bench_numpy_plant(n: int, steps: int) -> float:
    """RigidBodyPlant._rigid_substep on (N,) arrays (motor commands held), in batched.py's style."""
    (af,) = _airframes(1)
    pl = af.plant
    m_Q, l, g, kd = pl.m_Q, pl.l, pl.g, pl.body_drag
    m_L = np.full(n, pl.m_L)
    Jx, Jy, Jz = pl.J
    cw, tmax, h = pl.angular_drag, pl.t_max, 0.001
    a_m = 1.0 - math.exp(-h / pl.rb.motor_tau)
    arms = np.array(pl._arms)  # (4, 3)
    ns = np.full((4, n), pl.motor_speed[0])
    cmd = ns * np.array([[1.01], [0.99], [1.0], [1.0]])
    att = np.tile(np.array(pl.att)[:, None], (1, n))
    rates = np.zeros((3, n))
    x = np.tile(np.array(pl.x)[:, None], (1, n))

    def trans(v, q, w, f):  # noqa: ANN001, ANN202
        cr = np.stack(
            (w[1] * q[2] - w[2] * q[1], w[2] * q[0] - w[0] * q[2], w[0] * q[1] - w[1] * q[0])
        )
        F = f - kd * (v - l * cr)
        L = np.stack((-0.0 * v[0] * np.abs(v[0]), -0.0 * v[1] * np.abs(v[1]), np.zeros(n)))
        a = L / m_L - F / m_Q
        w2 = (w * w).sum(axis=0)
        rr = m_Q / m_L
        radial = (q * F).sum(axis=0) - m_Q * l * w2 - rr * (q[0] * L[0] + q[1] * L[1])
        acc_v = (radial * q + (1.0 + rr) * L) / (m_Q + m_L)
        acc_v[2] += g
        acc_w = (
            np.stack(
                (q[1] * a[2] - q[2] * a[1], q[2] * a[0] - q[0] * a[2], q[0] * a[1] - q[1] * a[0])
            )
            / l
        )
        tl = (l * w2 + (q * a).sum(axis=0)) / (1.0 / m_L + 1.0 / m_Q)
        return acc_v, acc_w, tl

    t0 = time.perf_counter()
    for _ in range(steps * 10):
        ns += (cmd - ns) * a_m
        Ti = tmax * ns * ns
        T = Ti.sum(axis=0)
        tau = arms.T @ Ti
        p, q_, r = rates
        p = p + h * (tau[0] - (Jz - Jy) * q_ * r - cw * p) / Jx
        q_ = q_ + h * (tau[1] - (Jx - Jz) * r * p - cw * q_) / Jy
        r = r + h * (tau[2] - (Jy - Jx) * p * q_ - cw * r) / Jz
        rates = np.stack((p, q_, r))
        ang = np.sqrt((rates * rates).sum(axis=0)) * h
        c, sa = np.cos(0.5 * ang), np.sin(0.5 * ang) / np.maximum(ang, 1e-300) * h
        d = rates * sa
        w, xx, y, z = att
        att = np.stack(
            (
                w * c - xx * d[0] - y * d[1] - z * d[2],
                w * d[0] + xx * c + y * d[2] - z * d[1],
                w * d[1] - xx * d[2] + y * c + z * d[0],
                w * d[2] + xx * d[1] - y * d[0] + z * c,
            )
        )
        att /= np.sqrt((att * att).sum(axis=0))
        w, xx, y, z = att
        b3 = np.stack((2 * (xx * z + w * y), 2 * (y * z - w * xx), 1 - 2 * (xx * xx + y * y)))
        f = -T * b3
        v, q, om = x[3:6], x[6:9], x[9:12]
        a1v, a1w, _ = trans(v, q, om, f)
        mv, mw = v + 0.5 * h * a1v, om + 0.5 * h * a1w
        mq = q + 0.5 * h * np.cross(om, q, axis=0)
        a2v, a2w, tl = trans(mv, mq, mw, f)
        x[0:3] += h * mv
        q = q + h * np.cross(mw, mq, axis=0)
        q /= np.sqrt((q * q).sum(axis=0))
        om = om + h * a2w
        om -= (om * q).sum(axis=0) * q
        x[3:6] = v + h * a2v
        x[6:9], x[9:12], x[12:15] = q, om, -b3
    return (time.perf_counter() - t0) / (steps * 10 * n) * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1, 100, 1000])
    ap.add_argument("--steps", type=int, default=100, help="10 ms control steps per measurement")
    ap.add_argument("--clear-cache", action="store_true", help="delete numba's cache first")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out: dict = {}
    if rk.numba_available():
        cache = Path(rk.__file__).parent / "__pycache__"
        if a.clear_cache:
            for f in cache.glob("rigid_kernel.*.nb*"):
                f.unlink()
        cached = any(cache.glob("rigid_kernel.step_batch-*.nbc"))
        t0 = time.perf_counter()
        bench_kernel(1, 1, True)
        out["numba_warmup_s"] = time.perf_counter() - t0
        out["numba_cache_was_present"] = cached
        out["numba_cache_dir"] = str(cache)
    out["scalar_airframe_us"] = bench_scalar(a.steps)
    out["kernel_as_python_us"] = bench_kernel(1, max(1, a.steps // 10), False)
    for n in a.n:
        if rk.numba_available():
            out[f"numba_full_step_N{n}_us"] = bench_kernel(n, a.steps, True)
        out[f"numpy_plant_only_N{n}_us"] = bench_numpy_plant(n, a.steps)
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(f"{k:32s} {v:.3f}" if isinstance(v, float) else f"{k:32s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
