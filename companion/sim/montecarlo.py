"""Monte Carlo robustness runs (issue 6, item 4): model errors and noise/gust seeds, in parallel.

Each run draws independent uniform factors in ``[1 - spread, 1 + spread]`` (default +-30 %) on the
truth plant's ``load_mass``, ``cable_length``, ``quad_mass`` and ``thrust_scale`` (the controller
keeps its nominal model, ``vehicle``), and its own seed, which drives the measurement noise and the
Dryden-like turbulence of ``plant.gust`` (companion.sim.offline.simulate). ``plant.delays`` is
drawn too (``DELAY_FACTORS``): each latency uniform in [0, 2] x its nominal (``latency_range``),
the IMU and attitude-estimate noise levels in [1 - spread, 1 + spread] x theirs. A run fails when it
diverged, its steady RMSE (``t >= scenario.steady_after``) exceeds ``fail_rmse`` (0.2 m), the
cable went slack, or ``companion run`` would have handed it back (``would_abort``: the runtime
supervisor's abort checks, companion.sim.abort_checks; the batched engine re-runs the runs its
screen flags on the scalar engine, so the verdicts are the scalar ones).

Parallel over processes with ``concurrent.futures`` and the ``spawn`` start method (safe on every
platform, no fork of a threaded parent); the work item is a plain dict so pickling is cheap. With
``scheduler`` the same items run on a Dask distributed cluster instead (companion.sim.cluster):
each carries its seed and factors, so the results are the local ones.

Engines: ``scalar`` runs companion.sim.offline.simulate once per sample (the reference);
``batched`` (companion/sim/batched.py) steps a chunk of samples at once on numpy arrays, one chunk
per worker process, and gives the scalar engine's per-run results (to rounding; tests/
test_sim_batched.py). It covers the reduced plant with the controllers proposed / no-do / quad,
the prefilter and the thrust-gain ``calibrate`` (the shipped profiles), and the rigid body behind
the PX4 / ArduPilot inner loop on the ideal loop (companion/sim/batched_rigid.py). A rigid-body
config it cannot run (``plant.delays``, mocap measurement, the observer thrust gain, the
reference preview or jerk / drag feed-forwards: the designed profiles) goes to the lock-step
engine (companion/sim/batched_lockstep.py, :func:`run_lockstep`: the scalar 100 Hz code per run,
the airframes stepped together by the compiled kernel; the same records bit for bit), the rest
to ``scalar`` (``choose_engine`` says why); a run whose cable would go slack is re-run with
``scalar``.
Measured in tools/bench.py ``--montecarlo`` (robust profile, 1000 x 15 s circle-noise runs,
2 workers on a shared 2-CPU machine): batched 10.4-14.4 s, scalar pool 237-318 s (22x), per-run
steady RMSE equal to 2e-16 m, the same failures.
"""

from __future__ import annotations

import copy
import logging
import math
import multiprocessing as mp
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import Config

log = logging.getLogger(__name__)

FACTORS = ("load_mass", "cable_length", "quad_mass", "thrust_scale")
# Factors on plant.delays (companion.model.sensing.scaled): the latencies uniform in
# LATENCY_RANGE x nominal, the IMU noise levels (gyro and accel together; the attitude estimate's)
# in [1 - spread, 1 + spread]. A nominal of zero stays zero.
DELAY_FACTORS = (
    "mocap_latency",
    "attitude_delay",
    "setpoint_delay",
    "gyro_noise",
    "attitude_noise",
)
LATENCY_RANGE = (0.0, 2.0)
FAIL_RMSE_M = 0.2


@dataclass(frozen=True)
class Sample:
    """One Monte Carlo draw: its index, seed and the multiplicative plant errors."""

    index: int
    seed: int
    load_mass: float
    cable_length: float
    quad_mass: float
    thrust_scale: float
    mocap_latency: float = 1.0
    attitude_delay: float = 1.0
    setpoint_delay: float = 1.0
    gyro_noise: float = 1.0
    attitude_noise: float = 1.0


def draw_sample(
    index: int,
    seed: int = 0,
    spread: float = 0.3,
    latency_range: tuple[float, float] = LATENCY_RANGE,
) -> Sample:
    """Run ``index``'s draw: its own generator, seeded by (``seed``, ``index``) alone, gives its
    uniform factors in [1 - spread, 1 + spread], its noise seed, then the plant.delays factors
    (DELAY_FACTORS: latencies uniform in ``latency_range``, noise levels in [1 - spread,
    1 + spread]). So run i is the same in a study of any size (a study can be extended, a run
    replayed alone: ``montecarlo --run-index``)."""
    if not 0.0 <= spread < 1.0:
        raise ValueError(f"spread must be in [0, 1), got {spread}")
    if seed < 0 or index < 0:
        raise ValueError(f"seed and run index must be >= 0, got {seed}, {index}")
    lo, hi = latency_range
    if not (0.0 <= lo <= hi and math.isfinite(hi)):
        raise ValueError(f"latency_range must be 0 <= low <= high, got {latency_range}")
    rng = np.random.default_rng([seed, index])
    f = rng.uniform(1.0 - spread, 1.0 + spread, size=len(FACTORS))
    run_seed = int(rng.integers(0, 2**31 - 1))
    lat = rng.uniform(lo, hi, size=3)
    noise = rng.uniform(1.0 - spread, 1.0 + spread, size=2)
    return Sample(
        index,
        run_seed,
        *(float(x) for x in f),
        *(float(x) for x in lat),
        *(float(x) for x in noise),
    )


def draw_samples(
    n: int,
    seed: int = 0,
    spread: float = 0.3,
    latency_range: tuple[float, float] = LATENCY_RANGE,
) -> list[Sample]:
    """Runs 0 .. ``n - 1`` (:func:`draw_sample`): reproducible, each independent of ``n``."""
    return [draw_sample(i, seed, spread, latency_range) for i in range(n)]


def draw_hover_share(cfg: Config, s: Sample) -> float:
    """The share of ``limits.thrust_max`` the drawn vehicle needs to hover: its true weight
    (``plant.*`` masses x the sample's factors) over its true thrust per commanded newton
    (``plant.thrust_scale`` x the factor), over the limit. What the preflight computes from a
    learned hover throttle (companion.runtime.preflight.hover_share); a draw above
    companion.runtime.preflight.HOVER_SHARE_MAX is one the preflight refuses (``infeasible``)."""
    p = cfg.plant
    w = (p.quad_mass * s.quad_mass + p.load_mass * s.load_mass) * cfg.vehicle.gravity
    return w / (p.thrust_scale * s.thrust_scale * cfg.limits.thrust_max)


def apply_sample(cfg: Config, s: Sample) -> Config:
    """A copy of ``cfg`` whose truth plant carries the sample's model errors."""
    data = cfg.model_dump()
    p = data["plant"]
    p["load_mass"] *= s.load_mass
    p["cable_length"] *= s.cable_length
    p["quad_mass"] *= s.quad_mass
    p["thrust_scale"] *= s.thrust_scale
    d = p["delays"]
    # Held inside the schema's bounds (0.5 s, 20 deg): a draw past them is that bound.
    for key, fac in (
        ("mocap_latency_s", s.mocap_latency),
        ("attitude_delay_s", s.attitude_delay),
        ("setpoint_delay_s", s.setpoint_delay),
    ):
        d[key] = min(d[key] * fac, 0.5)
    d["gyro_noise"] = [x * s.gyro_noise for x in d["gyro_noise"]]
    d["accel_noise"] = [x * s.gyro_noise for x in d["accel_noise"]]
    d["attitude_noise_deg"] = min(d["attitude_noise_deg"] * s.attitude_noise, 20.0)
    return Config.model_validate(data)


@dataclass(frozen=True)
class Job:
    """One run of a batch: a sample, the controller values it flies (keys of
    companion.sim.batched.TUNABLE; empty = the config's) and a scale on the scenario's noise
    (0 = noise-free). A tuner's candidates and a scenario's nominal run share one batch so."""

    sample: Sample
    params: tuple[tuple[str, float], ...] = ()
    noise_scale: float = 1.0


def job_config(cfg_data: dict[str, Any], params: dict[str, float], noise_scale: float) -> Config:
    """The config a job's run flies on the scalar engine (before the sample's plant errors)."""
    if not params and noise_scale == 1.0:
        return Config.model_validate(cfg_data)
    from companion.config import apply_overrides

    sets = [f"{k}={v!r}" for k, v in params.items()]
    if noise_scale != 1.0:
        n = cfg_data["scenario"]["noise"]
        sets += [
            f"scenario.noise.sigma_p={n['sigma_p'] * noise_scale!r}",
            f"scenario.noise.sigma_v={n['sigma_v'] * noise_scale!r}",
        ]
    return Config.model_validate(apply_overrides(cfg_data, sets))


def run_one(item: tuple[Any, ...]) -> dict[str, Any]:
    """Worker: one closed-loop run of a sample (top-level, picklable, spawn-safe); ``item`` is
    ``(cfg_data, sample_data, fail_rmse[, params, noise_scale])``."""
    from companion.sim.abort_checks import AbortMonitor, verdict_dict
    from companion.sim.metrics import compute_metrics
    from companion.sim.offline import simulate

    cfg_data, sample_data, fail_rmse = item[:3]
    params, noise_scale = (item[3], item[4]) if len(item) > 3 else ({}, 1.0)
    s = Sample(**sample_data)
    nominal = job_config(cfg_data, params, noise_scale)
    share = draw_hover_share(nominal, s)
    cfg = apply_sample(nominal, s)
    mon = AbortMonitor(cfg)
    try:
        res = simulate(cfg, seed=s.seed, monitor=mon)
        m = compute_metrics(res, steady_after=cfg.scenario.steady_after)
    except Exception as exc:  # noqa: BLE001 - a crashed run is a failed run, not a crashed tool
        m = {"rmse_steady_m": math.nan, "diverged": True, "slack": False, "notes": [repr(exc)]}
    m["would_abort"] = verdict_dict(mon)
    return _outcome(s, m, fail_rmse, share)


ENGINES = ("scalar", "batched")
MAX_CHUNK = 1000  # runs per batched chunk: bounds a worker's memory (~0.1 MB per 15 s run)
# Runs per lock-step chunk: each run keeps the scalar engine's record (~1 MB per 15 s run).
LOCKSTEP_CHUNK = 100


def choose_engine(cfg: Config, engine: str) -> tuple[str, list[str]]:
    """The engine ``run_montecarlo`` uses for ``cfg`` when asked for ``engine``, and why the
    batched one was not used (empty when it was, or when ``scalar`` was asked). ``batched``
    is the array engine (companion/sim/batched.py, batched_rigid.py) where it covers the config,
    else the lock-step engine (companion/sim/batched_lockstep.py: the scalar 100 Hz code per
    run, the rigid bodies and inner loops stepped together), else ``scalar``."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r} (one of {', '.join(ENGINES)})")
    if engine == "scalar":
        return "scalar", []
    from companion.sim.batched import unsupported

    why = unsupported(cfg)
    if not why:
        return "batched", []
    if cfg.plant.model == "rigid-body":
        from companion.sim.batched_lockstep import unsupported_lockstep

        why_ls = unsupported_lockstep(cfg)
        if not why_ls:
            return "lockstep", []
        return "scalar", why_ls
    return "scalar", why


def _outcome(
    s: Sample, m: dict[str, Any], fail_rmse: float, hover_share: float = math.nan
) -> dict[str, Any]:
    """One run's verdict. ``infeasible``: the drawn vehicle needs more than
    preflight.HOVER_SHARE_MAX of the thrust limit to hover (``hover_share``), a vehicle the
    preflight refuses; its run is flown and judged all the same, and summarize counts it apart."""
    from companion.runtime.preflight import HOVER_SHARE_MAX

    rmse = m["rmse_steady_m"]
    reasons = []
    if m["diverged"]:
        reasons.append("diverged")
    if not (isinstance(rmse, float) and math.isfinite(rmse)) or rmse > fail_rmse:
        reasons.append("rmse")
    if m["slack"]:
        reasons.append("slack")
    if m.get("would_abort"):
        reasons.append("would_abort")
    return {
        **asdict(s),
        "rmse_steady_m": rmse,
        "rmse_m": m.get("rmse_m", math.nan),
        "max_error_steady_m": m.get("max_error_steady_m", math.nan),
        "saturated_fraction": m.get("saturated_fraction", math.nan),
        "max_tilt_deg": m.get("max_tilt_deg", math.nan),
        "min_tension_n": m.get("min_tension_n", math.nan),
        "slack": bool(m["slack"]),
        "diverged": bool(m["diverged"]),
        "failed": bool(reasons),
        "reasons": reasons,
        "hover_share": hover_share,
        "infeasible": bool(hover_share > HOVER_SHARE_MAX),
        "would_abort": m.get("would_abort"),
        "wall_time_s": m.get("wall_time_s", math.nan),
    }


def run_batch(item: tuple[Any, ...]) -> dict[str, Any]:
    """Worker: a chunk of samples on the batched engine (top-level, picklable, spawn-safe);
    runs it cannot finish (slack cable) are re-run here with ``run_one``. ``item`` is
    ``(cfg_data, sample_data, fail_rmse[, params, noise_scales])`` with ``params`` a dict per
    sample. Returns ``{"results": [...], "max_rss_kb": peak RSS of this process,
    "scalar_reruns": n}``."""
    import resource

    from companion.sim.batched import simulate_batch

    cfg_data, sample_data, fail_rmse = item[:3]
    n = len(sample_data)
    per_params = item[3] if len(item) > 3 else [{}] * n
    scales = item[4] if len(item) > 4 else [1.0] * n
    cfg = Config.model_validate(cfg_data)
    ss = [Sample(**d) for d in sample_data]
    fac = {k: np.array([getattr(s, k) for s in ss]) for k in FACTORS}
    keys = sorted({k for d in per_params for k in d})
    cur = cfg.model_dump()

    def own(key: str) -> float:
        node: Any = cur
        for part in key.split("."):
            node = node[part]
        return float(node)

    arrays = {k: np.array([d.get(k, own(k)) for d in per_params]) for k in keys}

    def scalar(i: int) -> dict[str, Any]:
        return run_one((cfg_data, sample_data[i], fail_rmse, per_params[i], scales[i]))

    try:
        b = simulate_batch(
            cfg, [s.seed for s in ss], fac, params=arrays, noise_scale=np.array(scales)
        )
    except Exception:  # noqa: BLE001 - the chunk falls back to the reference engine
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        out = [scalar(i) for i in range(n)]
        return {"results": out, "max_rss_kb": int(rss), "scalar_reruns": len(out)}
    wall = b.wall_time_s / max(len(ss), 1)
    out, reruns = [], 0
    for i, s in enumerate(ss):
        # A slack cable, or a run the supervisor's screen flags: the scalar engine's verdict.
        flagged = b.maybe_abort is not None and b.maybe_abort[i]
        if b.needs_scalar[i] or (flagged and b.verdicts is None):
            out.append(scalar(i))
            reruns += 1
            continue
        mt = float(b.min_tension_n[i])
        m = {
            "rmse_steady_m": float(b.rmse_steady_m[i]),
            "rmse_m": float(b.rmse_m[i]),
            "max_error_steady_m": float(b.max_error_steady_m[i]),
            "saturated_fraction": float(b.saturated_fraction[i]),
            "max_tilt_deg": float(b.max_tilt_deg[i]),
            "min_tension_n": mt,
            "slack": mt <= 0.0,
            "diverged": bool(b.diverged[i]),
            "wall_time_s": wall,
        }
        if b.verdicts is not None:
            m["would_abort"] = b.verdicts[i]
        out.append(_outcome(s, m, fail_rmse, draw_hover_share(cfg, s)))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"results": out, "max_rss_kb": int(rss), "scalar_reruns": reruns}


def run_lockstep(item: tuple[Any, ...]) -> dict[str, Any]:
    """Worker: a chunk of samples on the lock-step engine (as :func:`run_batch`; ``item`` as
    there): per run :func:`run_one`'s result, from companion.sim.batched_lockstep's runs; a run
    whose cable went slack or whose scalar code raised is re-flown here with ``run_one``."""
    import resource

    from companion.sim.abort_checks import AbortMonitor, verdict_dict
    from companion.sim.batched_lockstep import simulate_lockstep
    from companion.sim.metrics import compute_metrics

    cfg_data, sample_data, fail_rmse = item[:3]
    n = len(sample_data)
    per_params = item[3] if len(item) > 3 else [{}] * n
    scales = item[4] if len(item) > 4 else [1.0] * n
    ss = [Sample(**d) for d in sample_data]
    cfgs, shares, mons = [], [], []
    for i, s in enumerate(ss):
        nominal = job_config(cfg_data, per_params[i], scales[i])
        shares.append(draw_hover_share(nominal, s))
        c = apply_sample(nominal, s)
        cfgs.append(c)
        mons.append(AbortMonitor(c))
    try:
        res: list[Any] = simulate_lockstep(cfgs, [s.seed for s in ss], mons)
    except Exception:  # noqa: BLE001 - the chunk falls back to the reference engine
        res = [None] * n
    out, reruns = [], 0
    for i, s in enumerate(ss):
        r = res[i]
        if r is None or isinstance(r, BaseException):
            out.append(run_one((cfg_data, sample_data[i], fail_rmse, per_params[i], scales[i])))
            reruns += 1
            continue
        m = compute_metrics(r, steady_after=cfgs[i].scenario.steady_after)
        m["would_abort"] = verdict_dict(mons[i])
        out.append(_outcome(s, m, fail_rmse, shares[i]))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"results": out, "max_rss_kb": int(rss), "scalar_reruns": reruns}


WARM_UP_S = 0.05  # s of simulated flight: enough to compile every specialisation of the kernel


def _warm_kernel(worker: Callable[[Any], Any], one: tuple[Any, ...]) -> None:
    """Compile the numba kernel once here before the worker processes start, when its cache is
    cold (a fresh install, or a changed kernel): otherwise every worker compiles it at once
    (~15 s of CPU each; 1000 PX4 runs on 2 workers took 50.9 s cold against 11.4 s warm). A
    0.05 s flight of the first sample, results discarded; best effort."""
    from companion.sim import rigid_kernel as rk

    if not rk.numba_available() or rk.cache_warm():
        return
    data = copy.deepcopy(one[0])
    data["scenario"]["duration"] = WARM_UP_S
    data["scenario"]["steady_after"] = 0.0
    try:
        worker((data, *one[1:]))
    except Exception as exc:  # noqa: BLE001 - the workers compile it themselves then
        log.debug("kernel warm-up failed: %s", exc)


def run_montecarlo(
    cfg: Config,
    runs: int,
    workers: int = 1,
    seed: int = 0,
    spread: float = 0.3,
    fail_rmse: float = FAIL_RMSE_M,
    progress: bool = True,
    scheduler: str | None = None,
    engine: str = "batched",
    stats: dict[str, Any] | None = None,
    latency_range: tuple[float, float] = LATENCY_RANGE,
) -> list[dict[str, Any]]:
    """Run ``runs`` samples of ``cfg`` (its scenario) over ``workers`` processes, or on the Dask
    cluster at ``scheduler`` (``tcp://HOST:PORT``, companion.sim.cluster; ``workers`` is then
    ignored); results in sample order. A tqdm bar goes to stderr when ``progress``. ``engine``
    as ``choose_engine``; ``stats`` (if given) receives the engine used, why not batched, and for
    batched the peak worker RSS and the scalar re-runs."""
    jobs = [Job(s) for s in draw_samples(runs, seed, spread, latency_range)]
    return run_jobs(cfg, jobs, workers, fail_rmse, progress, scheduler, engine, stats)


def run_jobs(
    cfg: Config,
    jobs: list[Job],
    workers: int = 1,
    fail_rmse: float = FAIL_RMSE_M,
    progress: bool = False,
    scheduler: str | None = None,
    engine: str = "batched",
    stats: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """``run_montecarlo`` on explicit jobs (samples with their own controller values and noise
    scale); results in job order."""
    from tqdm import tqdm

    used, why = choose_engine(cfg, engine)
    if stats is not None:
        stats.update(engine=used, batched_unsupported=why)
    data = cfg.model_dump()
    runs = len(jobs)
    out: list[dict[str, Any] | None] = [None] * runs
    bar = tqdm(total=runs, desc="montecarlo", unit="run", file=sys.stderr, disable=not progress)
    plain = all(not j.params and j.noise_scale == 1.0 for j in jobs)
    if used in ("batched", "lockstep"):
        worker = run_batch if used == "batched" else run_lockstep
        if scheduler:  # every worker of the cluster gets chunks
            from companion.sim.cluster import n_workers

            workers = n_workers(scheduler)
        n_chunks = max(
            workers, math.ceil(runs / (MAX_CHUNK if used == "batched" else LOCKSTEP_CHUNK))
        )
        bounds = np.linspace(0, runs, min(n_chunks, runs) + 1).round().astype(int)
        chunks = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

        def item(a: int, b: int) -> tuple[Any, ...]:
            ss = [asdict(j.sample) for j in jobs[a:b]]
            if plain:
                return (data, ss, fail_rmse)
            return (
                data,
                ss,
                fail_rmse,
                [dict(j.params) for j in jobs[a:b]],
                [j.noise_scale for j in jobs[a:b]],
            )

        items = [item(a, b) for a, b in chunks]
        if not scheduler and workers > 1 and len(items) > 1:
            _warm_kernel(worker, item(0, 1))
        rss, reruns = 0, 0

        def take(j: int, r: dict[str, Any]) -> None:
            nonlocal rss, reruns
            a = chunks[j][0]
            for i, x in enumerate(r["results"]):
                out[a + i] = x
            rss, reruns = max(rss, r["max_rss_kb"]), reruns + r["scalar_reruns"]
            bar.update(len(r["results"]))

        try:
            if scheduler:
                from companion.sim.cluster import map_unordered

                for j, r in map_unordered(worker, items, scheduler):
                    take(j, r)
            elif workers <= 1 or len(items) == 1:
                for j, it in enumerate(items):
                    take(j, worker(it))
            else:
                ctx = mp.get_context("spawn")
                with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
                    futs = {ex.submit(worker, it): j for j, it in enumerate(items)}
                    for f in as_completed(futs):
                        take(futs[f], f.result())
        finally:
            bar.close()
        if stats is not None:
            stats.update(max_worker_rss_mb=rss / 1024.0, scalar_reruns=reruns)
        return [r for r in out if r is not None]
    items1 = [
        (data, asdict(j.sample), fail_rmse)
        if plain
        else (data, asdict(j.sample), fail_rmse, dict(j.params), j.noise_scale)
        for j in jobs
    ]
    try:
        if scheduler:
            from companion.sim.cluster import map_unordered

            for i, r in map_unordered(run_one, items1, scheduler):
                out[i] = r
                bar.update(1)
        elif workers <= 1:
            for i, it in enumerate(items1):
                out[i] = run_one(it)
                bar.update(1)
        else:
            ctx = mp.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
                futs = {ex.submit(run_one, it): i for i, it in enumerate(items1)}
                for f in as_completed(futs):
                    out[futs[f]] = f.result()
                    bar.update(1)
    finally:
        bar.close()
    return [r for r in out if r is not None]


def summarize(results: list[dict[str, Any]], fail_rmse: float = FAIL_RMSE_M) -> dict[str, Any]:
    """Median / p95 / max steady RMSE (finite runs), failures and their reasons."""
    e = np.array([r["rmse_steady_m"] for r in results], dtype=float)
    fin = e[np.isfinite(e)]

    def q(p: float) -> float | None:
        return float(np.percentile(fin, p)) if fin.size else None

    reasons: dict[str, int] = {"diverged": 0, "rmse": 0, "slack": 0, "would_abort": 0}
    checks: dict[str, int] = {}
    for r in results:
        for k in r["reasons"]:
            reasons[k] = reasons.get(k, 0) + 1
        wa = r.get("would_abort")
        if wa:
            checks[wa["check"]] = checks.get(wa["check"], 0) + 1
    infeasible = [r for r in results if r.get("infeasible")]
    return {
        "runs": len(results),
        # Draws the preflight refuses (preflight.HOVER_SHARE_MAX of the thrust limit to hover),
        # and the failures among the others: the controller's.
        "infeasible": len(infeasible),
        "infeasible_failures": int(sum(r["failed"] for r in infeasible)),
        "feasible_failures": int(sum(r["failed"] for r in results if not r.get("infeasible"))),
        "median_rmse_steady_m": q(50),
        "p95_rmse_steady_m": q(95),
        "max_rmse_steady_m": float(fin.max()) if fin.size else None,
        "failures": int(sum(r["failed"] for r in results)),
        "failure_reasons": reasons,
        "would_abort_checks": checks,
        "fail_rmse_m": fail_rmse,
        "slack_runs": int(sum(r["slack"] for r in results)),
        "mean_saturated_fraction": float(np.nanmean([r["saturated_fraction"] for r in results]))
        if results
        else None,
    }


def format_table(summary: dict[str, Any], label: str = "") -> str:
    """The summary as a small fixed-width table."""

    def f(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.3f}"

    rs = summary["failure_reasons"]
    rows = [
        ("runs", str(summary["runs"])),
        ("median steady RMSE (m)", f(summary["median_rmse_steady_m"])),
        ("p95 steady RMSE (m)", f(summary["p95_rmse_steady_m"])),
        ("max steady RMSE (m)", f(summary["max_rmse_steady_m"])),
        (
            "failures",
            f"{summary['failures']} (diverged {rs.get('diverged', 0)}, RMSE > "
            f"{summary['fail_rmse_m']:g} m {rs.get('rmse', 0)}, slack {rs.get('slack', 0)}, "
            f"companion run would hand back {rs.get('would_abort', 0)})",
        ),
        ("mean saturated fraction", f(summary["mean_saturated_fraction"])),
    ]
    if summary.get("infeasible"):
        rows.insert(
            5,
            (
                "infeasible draws",
                f"{summary['infeasible']} need more than the preflight allows of limits.thrust_max "
                f"to hover ({summary['infeasible_failures']} of them failed); failures among the "
                f"feasible: {summary['feasible_failures']}",
            ),
        )
    if summary.get("would_abort_checks"):
        rows.append(
            (
                "would hand back on",
                ", ".join(f"{k} {v}" for k, v in sorted(summary["would_abort_checks"].items())),
            )
        )
    w = max(len(k) for k, _ in rows)
    head = [f"Monte Carlo {label}".rstrip()] if label else []
    return "\n".join(head + [f"{k:<{w}}  {v}" for k, v in rows])


def plot_histogram(
    results: list[dict[str, Any]], out_dir: str | Path, fail_rmse: float = FAIL_RMSE_M
) -> Path:
    """PNG histogram of the steady RMSE (matplotlib, Agg backend); returns the file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    e = np.array([r["rmse_steady_m"] for r in results], dtype=float)
    e = e[np.isfinite(e)]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if e.size:
        ax.hist(np.minimum(e, 4 * fail_rmse), bins=30, color="tab:blue", alpha=0.8)
        ax.axvline(np.median(e), color="k", ls="--", label=f"median {np.median(e):.3f} m")
        ax.axvline(np.percentile(e, 95), color="tab:orange", ls="--", label="p95")
    ax.axvline(fail_rmse, color="tab:red", label=f"failure > {fail_rmse:g} m")
    ax.set_xlabel("steady RMSE of the load position (m), clipped at 4x the failure bound")
    ax.set_ylabel("runs")
    ax.set_title(f"Monte Carlo, {len(results)} runs")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = d / "montecarlo_rmse_hist.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def timed(fn: Any, *a: Any, **k: Any) -> tuple[Any, float]:
    """``(fn(*a, **k), wall seconds)``."""
    t0 = time.perf_counter()
    return fn(*a, **k), time.perf_counter() - t0
