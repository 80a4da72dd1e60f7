"""``companion montecarlo``: robustness statistics over sampled model errors and seeds.

Run i's model errors and noise seed depend on ``--seed`` and i only (companion.sim.montecarlo.
draw_sample): ``--runs-detail`` gives each run the command that flies it alone
(``--run-index I``, the scalar engine), and a study with more ``--runs`` keeps the first ones."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from typing import Any

from companion.config import ConfigError, load_config

from .airframe_flags import add_airframe_arguments, airframe_argv, airframe_overrides
from .argtypes import nonnegative_float, positive_float, positive_int

HELP = "Monte Carlo runs over +-30 % model errors and noise/gust seeds: median/p95 RMSE, failures"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="robust", help="YAML file or shipped config name")
    p.add_argument("--runs", type=positive_int, default=50, help="number of runs")
    p.add_argument("--workers", type=positive_int, default=1, help="processes")
    p.add_argument("--scenario", default="circle-noise", help="scenario name or FILE")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws")
    p.add_argument(
        "--spread", type=nonnegative_float, default=0.3, help="relative model error, uniform +-"
    )
    p.add_argument(
        "--latency-range",
        type=nonnegative_float,
        nargs=2,
        default=(0.0, 2.0),
        metavar=("LOW", "HIGH"),
        help="each plant.delays latency drawn uniform in [LOW, HIGH] x its nominal (default 0 2)",
    )
    p.add_argument(
        "--fail-rmse", type=positive_float, default=0.2, help="failure bound, m (steady RMSE)"
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--runs-detail",
        action="store_true",
        help="include every run in the JSON, each with the command that replays it alone",
    )
    p.add_argument(
        "--run-index",
        type=int,
        action="append",
        metavar="I",
        help="fly only run I of the study (repeatable; its draw depends on --seed and I only, "
        "not on --runs)",
    )
    p.add_argument("--plot", metavar="DIR", help="write the RMSE histogram PNG to DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:8786",
        help="run on this Dask distributed scheduler's workers instead of --workers processes",
    )
    p.add_argument(
        "--engine",
        choices=("scalar", "batched"),
        default="batched",
        help="batched (default): chunks of runs on numpy arrays (the reduced plant, and the "
        "rigid body on the ideal loop), else the lock-step engine (the rigid body behind "
        "px4/ardupilot with plant.delays, mocap measurement, every controller option: the "
        "scalar 100 Hz code per run, the airframes stepped together), same results per run; "
        "what neither covers falls back to scalar (with a note). scalar: one simulation per "
        "run (the reference)",
    )
    add_airframe_arguments(p)


def _clean(v: object) -> object:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def replay_command(args: argparse.Namespace, index: int) -> str:
    """The command that flies run ``index`` of this study alone (scalar engine, the reference)."""
    argv = ["companion", "montecarlo", "--config", args.config, "--scenario", args.scenario,
            "--seed", str(args.seed), "--spread", f"{args.spread:g}",
            "--fail-rmse", f"{args.fail_rmse:g}", *airframe_argv(args)]  # fmt: skip
    lo, hi = args.latency_range
    if (lo, hi) != (0.0, 2.0):
        argv += ["--latency-range", f"{lo:g}", f"{hi:g}"]
    for item in args.set:
        argv += ["--set", item]
    argv += ["--run-index", str(index), "--engine", "scalar", "--json", "--runs-detail"]
    return shlex.join(argv)


def main(args: argparse.Namespace) -> int:
    from companion.sim.montecarlo import (
        Job,
        draw_sample,
        run_jobs,
        run_montecarlo,
        timed,
    )
    from companion.sim.scenarios import steady_window_problem, with_scenario

    if args.runs < 1 or args.workers < 1:
        print("error: --runs and --workers must be >= 1", file=sys.stderr)
        return 2
    sets = airframe_overrides(args) + list(args.set)
    try:
        loaded = load_config(
            args.config,
            [s for s in sets if not s.startswith("scenario.")],
            vehicle_preset=args.vehicle_preset,
            vehicle_file=args.vehicle,
        )
        cfg = with_scenario(loaded.config, args.scenario, sets)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    why = steady_window_problem(cfg)
    if why is not None:  # every run would "fail" on an empty steady window
        print(f"error: {why}", file=sys.stderr)
        return 2
    run_stats: dict = {}
    if args.run_index is not None:
        if any(i < 0 for i in args.run_index):
            print(f"error: --run-index {args.run_index}: expected >= 0", file=sys.stderr)
            return 2
        try:
            jobs = [
                Job(draw_sample(i, args.seed, args.spread, tuple(args.latency_range)))
                for i in args.run_index
            ]
            results, wall = timed(
                run_jobs,
                cfg,
                jobs,
                workers=args.workers,
                fail_rmse=args.fail_rmse,
                progress=not args.no_progress,
                scheduler=args.scheduler,
                engine=args.engine,
                stats=run_stats,
            )
        except (ValueError, RuntimeError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return _report(args, cfg, loaded, results, wall, run_stats)
    try:
        results, wall = timed(
            run_montecarlo,
            cfg,
            args.runs,
            workers=args.workers,
            seed=args.seed,
            spread=args.spread,
            fail_rmse=args.fail_rmse,
            progress=not args.no_progress,
            scheduler=args.scheduler,
            engine=args.engine,
            stats=run_stats,
            latency_range=tuple(args.latency_range),
        )
    except (ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return _report(args, cfg, loaded, results, wall, run_stats)


def _report(
    args: argparse.Namespace,
    cfg: Any,
    loaded: Any,
    results: list[dict],
    wall: float,
    run_stats: dict,
) -> int:
    from companion.sim.montecarlo import format_table, plot_histogram, summarize

    if run_stats.get("batched_unsupported"):
        print(
            "note: batched engine cannot run this config ("
            + "; ".join(run_stats["batched_unsupported"])
            + "): used scalar",
            file=sys.stderr,
        )
    s = summarize(results, args.fail_rmse)
    s.update(run_stats)
    s.update(
        config=str(loaded.path) if loaded.path else None,
        scenario=cfg.scenario.name,
        controller=cfg.controller.type,
        seed=args.seed,
        spread=args.spread,
        latency_range=list(args.latency_range),
        workers=args.workers,
        scheduler=args.scheduler,
        wall_time_s=wall,
    )
    if args.plot:
        s["plot"] = str(plot_histogram(results, args.plot, args.fail_rmse))
    if args.runs_detail:
        s["results"] = [{**r, "replay": replay_command(args, r["index"])} for r in results]
    if args.json:
        print(json.dumps(_clean(s)))
    else:
        print(format_table(s, f"{cfg.scenario.name} / {cfg.controller.type} ({args.config})"))
        where = (
            f"the cluster at {args.scheduler}" if args.scheduler else f"{args.workers} worker(s)"
        )
        print(f"wall {wall:.1f} s on {where}, {s['engine']} engine")
        if args.plot:
            print(f"plot: {s['plot']}")
        if args.runs_detail or args.run_index is not None:
            for r in results:
                why = ", ".join(r["reasons"]) or "ok"
                print(
                    f"run {r['index']}: steady RMSE {r['rmse_steady_m']:.4g} m ({why}); seed "
                    f"{r['seed']}, load_mass x{r['load_mass']:.4f}, cable_length "
                    f"x{r['cable_length']:.4f}, quad_mass x{r['quad_mass']:.4f}, thrust_scale "
                    f"x{r['thrust_scale']:.4f}; alone: {replay_command(args, r['index'])}"
                )
    return 0
