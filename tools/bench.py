#!/usr/bin/env python3
"""Benchmarks (not tests): every number is reported beside a baseline measured in the same run.

1. Controller step time, median and p99 over >= 10k calls, for each controller, against the same
   proposed controller written naively with numpy arrays (tools/naive_numpy.py); the two
   implementations are also checked to give the same force.
2. Wall time of a 15 s case-2 simulation (1 kHz truth, 100 Hz control) with each controller,
   against the same simulation driven by a trivial PD controller (the plant's own cost).

3. Plant step at 1 kHz with the load: the rigid-body plant (and with each autopilot inner loop in
   front of it, on ideal sensors and, for PX4, with the px4-sih preset's IMU noise of
   plant.delays) against the reduced RK4 plant, same run (``--plants`` runs only this section).

4. ``--latency`` (alone): mocap datagram -> SET_ATTITUDE_TARGET latency of ``companion run`` at
   100 and 500 Hz beside MAVSDK's ``offboard.set_attitude``, same run (tools/bench_latency.py).

5. ``--montecarlo`` (alone): ``--mc-runs`` (1000) x 15 s case-2 runs with case 3's noise and
   +-30 % model errors (companion.sim.montecarlo) on the batched engine (companion/sim/batched.py)
   beside the scalar process pool, both on ``--mc-workers`` (2) processes, same run: wall times,
   peak worker RSS, and the agreement check (per-run steady RMSE and outcome, scalar vs batched).

6. ``--tune-batch`` (alone): what ``companion tune`` pays per trial: ``--tb-candidates`` (8)
   candidates x ``--tb-runs`` (200) circle-noise runs + each one's nominal circle in one batch
   per worker (companion.sim.tune.evaluate_many) beside the same candidates one batch each
   (``--batch 1``), same run: wall time per trial and the objectives' agreement.

    python tools/bench.py [--calls N] [--json] [--latency] [--plants]
    python tools/bench.py --tune-batch [--tb-candidates 8] [--tb-runs 200] [--mc-workers 2]
    python tools/bench.py --montecarlo [--mc-runs 1000] [--mc-scalar-runs N] [--mc-workers 2]
        [--plant rigid-body [--mc-inner px4|ardupilot] [--mc-delays]]
        [--mc-config robust]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

import numpy as np  # noqa: E402

from companion.config import load_config  # noqa: E402
from companion.control.factory import make_controller  # noqa: E402
from companion.model.plant import SlungLoadPlant  # noqa: E402
from companion.reference import make_reference  # noqa: E402
from companion.sim.scenarios import with_scenario  # noqa: E402
from companion.types import SlungState  # noqa: E402


def recorded_states(cfg, n: int) -> list[tuple[SlungState, object]]:  # noqa: ANN001
    """Realistic inputs: states of a closed-loop case-2 run (so the branches taken are real)."""
    plant = SlungLoadPlant(cfg.plant, truth_rate=1000.0)
    ref = make_reference(cfg.scenario.reference)
    plant.reset(ref.sample(0.0).p)
    ctrl = make_controller(cfg)
    out = []
    for k in range(n):
        t = (k % 1500) * 0.01
        if k % 1500 == 0:
            plant.reset(ref.sample(0.0).p)
        s = SlungState(
            t, plant.p_L, plant.v_L, plant.q, plant.omega, plant.p_Q, plant.v_Q, plant.thrust_dir
        )
        r = ref.sample(t)
        if k % 1500 == 0:
            ctrl.reset(s, r)
        cmd = ctrl.step(s, r, 0.01)
        F = cmd.F
        n_ = sum(c * c for c in F) ** 0.5
        plant.step((F[0] / n_, F[1] / n_, F[2] / n_), cmd.thrust, 0.01)
        out.append((s, r))
    return out


def time_calls(ctrl, samples, reps: int = 1) -> list[float]:  # noqa: ANN001
    ctrl.reset(*samples[0])
    ts = []
    pc = time.perf_counter_ns
    step = ctrl.step
    for _ in range(reps):
        for s, r in samples:
            t0 = pc()
            step(s, r, 0.01)
            ts.append((pc() - t0) / 1000.0)
    return ts


def stats(ts: list[float]) -> dict[str, float]:
    a = np.asarray(ts)
    return {
        "median_us": float(np.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "calls": int(a.size),
    }


def sim_wall(cfg, ctrl_factory, repeats: int = 3) -> float:  # noqa: ANN001
    from companion.sim.offline import simulate

    best = float("inf")
    for _ in range(repeats):
        ctrl = ctrl_factory(cfg)
        t0 = time.perf_counter()
        simulate(cfg, controller=ctrl)
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=12000)
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--latency", action="store_true", help="mocap -> set point latency (tools/bench_latency.py)"
    )
    ap.add_argument("--plants", action="store_true", help="only the plant step section")
    ap.add_argument("--montecarlo", action="store_true", help="only the Monte Carlo engines")
    ap.add_argument("--mc-runs", type=int, default=1000)
    ap.add_argument(
        "--mc-scalar-runs", type=int, default=None, help="scalar pool runs (default --mc-runs)"
    )
    ap.add_argument("--mc-workers", type=int, default=2)
    ap.add_argument("--mc-config", default=None, help="robust (paper plant), px4_mocap (rigid)")
    ap.add_argument(
        "--plant", choices=("paper", "rigid-body"), default="paper", help="Monte Carlo plant"
    )
    ap.add_argument(
        "--mc-inner",
        choices=("px4", "ardupilot"),
        default="px4",
        help="rigid body's inner loop (ardupilot: ardupilot_mocap on the ardupilot-quad preset)",
    )
    ap.add_argument(
        "--mc-delays",
        action="store_true",
        help="rigid body: keep the config's plant.delays and measurement (the lock-step engine)",
    )
    ap.add_argument("--tune-batch", action="store_true", help="only tune's candidate batching")
    ap.add_argument("--tb-candidates", type=int, default=8)
    ap.add_argument("--tb-runs", type=int, default=200)
    args = ap.parse_args()
    if args.tune_batch:
        rep = tune_batch_section(args.tb_candidates, args.tb_runs, args.mc_workers)
        print(json.dumps(rep, indent=1) if args.json else format_tune_batch(rep))
        return 0
    if args.montecarlo:
        rigid_default = "ardupilot_mocap" if args.mc_inner == "ardupilot" else "px4_mocap"
        mc_config = args.mc_config or (rigid_default if args.plant == "rigid-body" else "robust")
        rep = montecarlo_section(
            mc_config,
            args.mc_runs,
            args.mc_scalar_runs or args.mc_runs,
            args.mc_workers,
            plant=args.plant,
            inner=args.mc_inner,
            delays=args.mc_delays,
        )
        print(json.dumps(rep, indent=1) if args.json else format_montecarlo(rep))
        return 0
    if args.latency:
        return latency_section(args.json)
    if args.plants:
        plants = plant_section()
        print(json.dumps(plants, indent=1) if args.json else format_plants(plants))
        return 0
    from naive_numpy import PD, NumpyProposed

    base = load_config(ROOT / "configs/paper_sim.yaml", ["limits.saturate=false"]).config
    cfg = with_scenario(base, "circle")
    samples = recorded_states(cfg, args.calls)
    report: dict[str, dict] = {"controller_step": {}, "sim_15s": {}}

    # Same equations, two implementations: check they agree, one step at a time from the same
    # internal state (over many steps they drift apart: the observers' e/|e| is discontinuous).
    fast, slow = make_controller(cfg), NumpyProposed(cfg)
    fast.reset(*samples[0])
    worst = 0.0
    for s, r in samples[:1500]:
        slow.qd, slow.wLd = np.array(fast.q_d), np.array(fast.omega_Ld)
        slow.vh, slow.dF = np.array(fast.do_F.x_hat), np.array(fast.do_F.d_hat)
        slow.wh, slow.dM = np.array(fast.do_M.x_hat), np.array(fast.do_M.d_hat)
        a, b = np.array(fast.step(s, r, 0.01).F), slow.step(s, r, 0.01)
        worst = max(worst, float(np.max(np.abs(a - b))))
    report["numpy_vs_float_max_force_diff_n"] = worst

    naive = stats(time_calls(NumpyProposed(cfg), samples))
    report["controller_step"]["naive_numpy_proposed"] = naive
    variants = {
        n: ("configs/paper_sim.yaml", [f"controller.type={n}"])
        for n in ("proposed", "no-do", "quad")
    }
    variants["robust profile"] = ("configs/robust.yaml", [])
    for name, (path, sets) in variants.items():
        c = make_controller(with_scenario(load_config(ROOT / path, sets).config, "circle"))
        st = stats(time_calls(c, samples))
        st["speedup_vs_naive_median"] = naive["median_us"] / st["median_us"]
        report["controller_step"][name] = st

    full = with_scenario(load_config(ROOT / "configs/paper_sim.yaml").config, "circle")
    pd_wall = sim_wall(full, lambda c: PD(c))
    report["sim_15s"]["pd_baseline_s"] = pd_wall
    for name in ("proposed", "no-do", "quad"):
        c = with_scenario(
            load_config(ROOT / "configs/paper_sim.yaml", [f"controller.type={name}"]).config,
            "circle",
        )
        w = sim_wall(c, make_controller)
        report["sim_15s"][name] = {"wall_s": w, "ratio_vs_pd_baseline": w / pd_wall}
    npw = sim_wall(full, lambda c: _NumpyAdapter(c))
    report["sim_15s"]["naive_numpy_proposed_s"] = npw
    report["sim_15s"]["proposed"]["speedup_vs_naive_numpy"] = (
        npw / report["sim_15s"]["proposed"]["wall_s"]
    )

    report["plant_step"] = plant_section()
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(format_plants(report["plant_step"]))
    print(f"numpy vs float implementation, max |F difference| per step over 15 s: {worst:.2e} N")
    print(f"controller step ({args.calls} calls each), median / p99 us:")
    for k, v in report["controller_step"].items():
        extra = (
            f"  ({v['speedup_vs_naive_median']:.1f}x faster than naive numpy)"
            if "speedup_vs_naive_median" in v
            else ""
        )
        print(f"  {k:22s} {v['median_us']:7.2f} / {v['p99_us']:7.2f}{extra}")
    print("15 s case-2 simulation (1 kHz truth, 100 Hz control), best of 3:")
    print(f"  {'pd baseline':22s} {pd_wall:6.3f} s")
    for k in ("proposed", "no-do", "quad"):
        v = report["sim_15s"][k]
        print(f"  {k:22s} {v['wall_s']:6.3f} s  ({v['ratio_vs_pd_baseline']:.2f}x the PD baseline)")
    print(
        f"  {'naive numpy proposed':22s} {npw:6.3f} s  (proposed is {report['sim_15s']['proposed']['speedup_vs_naive_numpy']:.2f}x faster)"
    )
    _ = statistics  # keep the import for --json consumers computing their own stats
    return 0


def plant_section(steps: int = 20000) -> dict[str, dict]:
    """Median / p99 of one 1 ms step of each plant, flying a wobbling hover command."""
    import math

    from companion.model.airframe import Airframe
    from companion.model.inner_loop.base import AttitudeTarget
    from companion.model.rigid_body import RigidBodyPlant

    cfg = load_config(None, ["plant.model=rigid-body"], vehicle_preset="px4-sih").config
    out: dict[str, dict] = {}
    red = SlungLoadPlant(cfg.plant)
    red.reset((0.0, 0.0, -1.0))
    W = (cfg.plant.quad_mass + cfg.plant.load_mass) * cfg.plant.gravity
    ts = []
    for k in range(steps):
        d = (0.05 * math.sin(0.003 * k), 0.0, -1.0)
        t0 = time.perf_counter()
        red.step(d, W, 0.001)
        ts.append((time.perf_counter() - t0) * 1e6)
    out["reduced (RK4)"] = stats(ts)
    rig = RigidBodyPlant(cfg.plant)
    rig.reset((0.0, 0.0, -1.0))
    u = rig.motor_cmd[0]
    ts = []
    for k in range(steps):
        m = (u + 0.01 * math.sin(0.003 * k), u, u, u)
        t0 = time.perf_counter()
        rig.step(m, 0.001)
        ts.append((time.perf_counter() - t0) * 1e6)
    out["rigid body"] = stats(ts)
    # The inner loops on ideal sensors, then (px4) with the preset's plant.delays IMU noise
    # (companion/model/sensing.py: gyro white noise + attitude-estimate error every step).
    quiet = ["plant.delays.gyro_noise=[0,0,0]", "plant.delays.attitude_noise_deg=0"]
    for il, preset, extra, label in (
        ("px4", "px4-sih", quiet, "px4 inner loop"),
        ("ardupilot", "ardupilot-quad", quiet, "ardupilot inner loop"),
        ("px4", "px4-sih", [], "px4 + IMU noise"),
        ("identified", "px4-sih", quiet, "identified inner loop"),
    ):
        c = load_config(None, [f"plant.inner_loop={il}", *extra], vehicle_preset=preset).config
        af = Airframe(c, personality=il)
        af.reset((0.0, 0.0, -1.0))
        ts = []
        for k in range(steps):
            tgt = AttitudeTarget((1.0, 0.01 * math.sin(0.003 * k), 0.0, 0.0), af.hover_throttle)
            t0 = time.perf_counter()
            af.step(tgt, 0.001)
            ts.append((time.perf_counter() - t0) * 1e6)
        out[f"rigid body + {label}"] = stats(ts)
    base = out["reduced (RK4)"]["median_us"]
    for v in out.values():
        v["ratio_vs_reduced"] = v["median_us"] / base
    return out


def format_plants(r: dict[str, dict]) -> str:
    lines = ["plant step at 1 kHz with the load (20000 steps), median / p99 us:"]
    for k, v in r.items():
        lines.append(
            f"  {k:30s} {v['median_us']:6.2f} / {v['p99_us']:6.2f}  "
            f"({v['ratio_vs_reduced']:.2f}x the reduced RK4 plant)"
        )
    return "\n".join(lines)


def montecarlo_section(
    config: str,
    runs: int,
    scalar_runs: int,
    workers: int,
    plant: str = "paper",
    inner: str = "px4",
    delays: bool = False,
) -> dict:
    """Batched engine vs the scalar process pool on the same Monte Carlo (circle-noise, 15 s).
    ``plant`` rigid-body: the config on the px4-sih preset (``inner`` ardupilot: ardupilot-quad)
    with the rigid body behind that inner loop, the truth measurement and no plant.delays (what
    the batched rigid-body engine covers, companion/sim/batched_rigid.py); with ``delays`` the
    config's own plant.delays and measurement (the deployment's mocap path, drawn per run: the
    lock-step engine, companion/sim/batched_lockstep.py)."""
    import math
    import resource

    from companion.config.core import LoopDelays
    from companion.sim.montecarlo import run_montecarlo

    if plant == "rigid-body":
        preset = "ardupilot-quad" if inner == "ardupilot" else "px4-sih"
        over = ["plant.model=rigid-body", f"plant.inner_loop={inner}"]
        base = load_config(
            config,
            overrides=over if delays else [*over, "sim.measurement=truth"],
            vehicle_preset=preset,
        ).config
        name = "ArduPilot" if inner == "ardupilot" else "PX4"
        if delays:
            d = base.plant.delays
            config = (
                f"{config} ({preset}, rigid body + {name}, {base.sim.measurement} measurement, "
                f"plant.delays mocap {d.mocap_latency_s * 1e3:g} ms at {d.mocap_rate_hz} Hz, "
                f"attitude {d.attitude_delay_s * 1e3:g} ms at {d.attitude_rate_hz} Hz, set point "
                f"{d.setpoint_delay_s * 1e3:g} ms, gyro noise {tuple(d.gyro_noise)} rad/s, "
                f"attitude noise {d.attitude_noise_deg:g} deg)"
            )
        else:
            base.plant.delays = LoopDelays()
            config = f"{config} ({preset}, rigid body + {name}, truth measurement, no plant.delays)"
    else:
        base = load_config(config).config
    cfg = with_scenario(base, "circle-noise")
    kw = {"workers": workers, "seed": 0, "progress": False}

    def cpu() -> float:  # CPU seconds of this process and its finished workers
        a, b = (
            resource.getrusage(resource.RUSAGE_SELF),
            resource.getrusage(resource.RUSAGE_CHILDREN),
        )
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), cpu()
    res_s = run_montecarlo(cfg, scalar_runs, engine="scalar", **kw)
    wall_s, cpu_s = time.perf_counter() - t0, cpu() - c0
    rss_s = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    st: dict = {}
    t0, c0 = time.perf_counter(), cpu()
    res_b = run_montecarlo(cfg, runs, engine="batched", stats=st, **kw)
    wall_b, cpu_b = time.perf_counter() - t0, cpu() - c0
    load1 = os.getloadavg()[0]
    if st["engine"] not in ("batched", "lockstep"):
        raise SystemExit(f"{config}: not batched ({'; '.join(st['batched_unsupported'])})")
    # Run i's draw depends on the seed and i only: the first scalar_runs batched runs are the
    # scalar ones' samples.
    same = res_b[:scalar_runs]
    d_rmse, outcome_diff = 0.0, 0
    for a, b in zip(same, res_s):
        x, y = a["rmse_steady_m"], b["rmse_steady_m"]
        if math.isfinite(x) or math.isfinite(y):
            d_rmse = max(d_rmse, abs(x - y))
        outcome_diff += (a["failed"], a["reasons"]) != (b["failed"], b["reasons"])
    per_s, per_b = wall_s / scalar_runs, wall_b / runs
    return {
        "config": config,
        "scenario": "circle-noise (case 2 + case 3 noise), 15 s, +-30 % model errors",
        "workers": workers,
        "cpus": os.cpu_count(),
        "load_average_1min": [load0, load1],
        "scalar": {
            "runs": scalar_runs,
            "wall_s": wall_s,
            "cpu_s": cpu_s,
            "max_worker_rss_mb": rss_s,
        },
        "batched": {
            "engine": st["engine"],
            "runs": runs,
            "wall_s": wall_b,
            "cpu_s": cpu_b,
            "max_worker_rss_mb": st["max_worker_rss_mb"],
            "scalar_reruns": st["scalar_reruns"],
        },
        "speedup_per_run": per_s / per_b,
        "cpu_speedup_per_run": (cpu_s / scalar_runs) / (cpu_b / runs),
        "scalar_wall_for_batched_runs_s": per_s * runs,
        "agreement": {
            "runs_compared": len(res_s),
            "max_abs_diff_rmse_steady_m": d_rmse,
            "runs_with_different_outcome": outcome_diff,
            "failures_scalar": sum(r["failed"] for r in res_s),
            "failures_batched": sum(r["failed"] for r in same),
        },
    }


def tune_batch_section(candidates: int, runs: int, workers: int) -> dict:
    """companion tune's evaluation of ``candidates`` trials: one shared batch vs one each."""
    import random

    from companion.sim import tune as T

    base = load_config("robust").config
    cfgs = {"circle-noise": with_scenario(base, "circle-noise")}
    nominal = {"circle": with_scenario(base, "circle")}
    targets = T.Targets(0.1, (("circle", 0.03),))
    space = T.search_space(base)
    rng = random.Random(0)  # candidates near the profile, as a search's later trials are
    start = T.start_point(base, space)
    cands = [start] + [
        {k: T.round_value(v * rng.uniform(0.8, 1.25)) for k, v in start.items()}
        for _ in range(candidates - 1)
    ]
    kw = {"seed": 1, "workers": workers, "targets": targets, "nominal_cfgs": nominal}
    t0 = time.perf_counter()
    shared = T.evaluate_many(cfgs, cands, space, runs, **kw)
    wall_shared = time.perf_counter() - t0
    t0 = time.perf_counter()
    alone = [T.evaluate(cfgs, c, space, runs, **kw) for c in cands]
    wall_alone = time.perf_counter() - t0
    diff = max(abs(a["objective"] - b["objective"]) for a, b in zip(shared, alone))
    return {
        "candidates": candidates,
        "runs_per_candidate": runs + 1,
        "workers": workers,
        "cpus": os.cpu_count(),
        "shared_batch_s_per_trial": wall_shared / candidates,
        "one_batch_each_s_per_trial": wall_alone / candidates,
        "speedup": wall_alone / wall_shared,
        "max_abs_objective_difference": diff,
    }


def format_tune_batch(r: dict) -> str:
    return "\n".join(
        [
            f"companion tune, {r['candidates']} robust-profile candidates x "
            f"{r['runs_per_candidate']} runs (circle-noise Monte Carlo + nominal circle), "
            f"{r['workers']} workers ({r['cpus']} CPUs):",
            f"  one shared batch   {r['shared_batch_s_per_trial']:6.2f} s per trial",
            f"  one batch each     {r['one_batch_each_s_per_trial']:6.2f} s per trial",
            f"  speed-up {r['speedup']:.1f}x, max |objective difference| "
            f"{r['max_abs_objective_difference']:.1e}",
        ]
    )


def format_montecarlo(r: dict) -> str:
    s, b, a = r["scalar"], r["batched"], r["agreement"]
    return "\n".join(
        [
            f"Monte Carlo, {r['config']} on {r['scenario']}, {r['workers']} worker processes "
            f"({r['cpus']} CPUs):",
            f"  scalar pool   {s['runs']:5d} runs  {s['wall_s']:7.1f} s  "
            f"(CPU {s['cpu_s']:.1f} s)  peak worker RSS {s['max_worker_rss_mb']:.0f} MB",
            f"  {b['engine']:13s} {b['runs']:5d} runs  {b['wall_s']:7.1f} s  "
            f"(CPU {b['cpu_s']:.1f} s)  peak worker RSS {b['max_worker_rss_mb']:.0f} MB  "
            f"({b['scalar_reruns']} runs re-run scalar)",
            f"  speed-up per run {r['speedup_per_run']:.1f}x wall, "
            f"{r['cpu_speedup_per_run']:.1f}x CPU (scalar pool for {b['runs']} runs: "
            f"{r['scalar_wall_for_batched_runs_s']:.1f} s)",
            f"  load average (1 min) {r['load_average_1min'][0]:.1f} at the start, "
            f"{r['load_average_1min'][1]:.1f} at the end",
            f"  agreement over {a['runs_compared']} runs: max |steady RMSE difference| "
            f"{a['max_abs_diff_rmse_steady_m']:.1e} m, {a['runs_with_different_outcome']} outcomes "
            f"differ (failures scalar {a['failures_scalar']}, batched {a['failures_batched']})",
        ]
    )


def latency_section(as_json: bool) -> int:
    """End-to-end mocap datagram -> SET_ATTITUDE_TARGET latency at 100 and 500 Hz beside MAVSDK's
    offboard.set_attitude, measured in the same run (tools/bench_latency.py)."""
    import bench_latency

    rep = bench_latency.run_all(5.0, [100.0, 500.0], mavsdk=True)
    if as_json:
        print(json.dumps(rep, indent=1))
    else:
        bench_latency.print_report(rep)
    return 0


class _NumpyAdapter:
    """The numpy controller behind the ControlCommand interface, for the simulation timing."""

    name = "naive-numpy"

    def __init__(self, cfg) -> None:  # noqa: ANN001
        from naive_numpy import NumpyProposed

        self.c = NumpyProposed(cfg)

    def reset(self, s, r) -> None:  # noqa: ANN001
        self.c.reset(s, r)

    def step(self, s, r, h):  # noqa: ANN001, ANN201
        from companion.geometry import force_to_attitude
        from companion.types import ControlCommand

        F = tuple(float(x) for x in self.c.step(s, r, h))
        att, T = force_to_attitude(F, 0.0)
        return ControlCommand(F=F, thrust=T, attitude=att)


if __name__ == "__main__":
    sys.exit(main())
