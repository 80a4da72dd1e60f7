#!/usr/bin/env python3
"""The Monte Carlo of issue 16 (docs/design.md): on each vehicle preset, the profile that
``companion design`` makes for the preset's own vehicle and cable (mocap latency 10 ms), flown
``--runs`` times on ``mission-circle`` (0.8 m at 1 m/s, engaged over 3 s) with the Monte Carlo's
draws (+-30 % on load, cable, vehicle mass and thrust, and what else companion.sim.montecarlo
draws), through companion.sim.montecarlo.run_montecarlo (what ``companion montecarlo`` runs).

Each draw is classed before it is judged: **infeasible** when the drawn vehicle needs more than
companion.runtime.preflight.HOVER_SHARE_MAX (1/1.15 = 87 %) of ``limits.thrust_max`` to hover
(true weight / drawn thrust scale: companion.sim.montecarlo.draw_hover_share), a vehicle the
preflight refuses from its learned hover throttle (preflight.hover_share). Infeasible draws are
flown and judged all the same and reported apart: the failures that count against the controller
are those among the feasible draws.

    nice -n 10 python tools/design_montecarlo.py [--runs 200] [--workers 2]
        [--presets px4-sih,ardupilot-quad,x500-px4,x500-ardupilot] [--engine batched|scalar]
        [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from typing import Any

PRESETS = ("px4-sih", "ardupilot-quad", "x500-px4", "x500-ardupilot")


def study(
    preset: str,
    runs: int,
    workers: int,
    scenario: str,
    latency: float,
    engine: str = "batched",
    baseline: bool = False,
) -> dict[str, Any]:
    from companion.commands.design import default_base
    from companion.config import load_config
    from companion.design.check import ENGAGE_BLEND_S, quad_baseline
    from companion.design.profile import apply_sections, design_profile
    from companion.sim.montecarlo import run_montecarlo, summarize
    from companion.sim.scenarios import with_scenario

    base = default_base(preset)
    cfg = load_config(
        base, [f"plant.delays.mocap_latency_s={latency}"], vehicle_preset=preset
    ).config
    r = design_profile(cfg)
    designed = with_scenario(apply_sections(cfg, r.sections), scenario)
    designed.sim.engage_blend_s = ENGAGE_BLEND_S

    def cpu() -> float:  # CPU seconds of this process and its finished workers
        a, b = (
            resource.getrusage(resource.RUSAGE_SELF),
            resource.getrusage(resource.RUSAGE_CHILDREN),
        )
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), cpu()
    stats: dict[str, Any] = {}
    res = run_montecarlo(
        designed, runs, workers=workers, progress=False, engine=engine, stats=stats
    )
    wall, cpu_s = time.perf_counter() - t0, cpu() - c0
    s = summarize(res)
    fs = (
        summarize([x for x in res if not x["infeasible"]])
        if any(not x["infeasible"] for x in res)
        else {}
    )
    shares = [x["hover_share"] for x in res]
    base_out: dict[str, Any] | None = None
    if baseline:
        # The same seed, hence the same draws, flown by the baseline.
        bres = run_montecarlo(
            quad_baseline(designed), runs, workers=workers, progress=False, engine=engine
        )
        feas = [x for x in bres if not x["infeasible"]]
        base_out = {"summary": summarize(bres), "feasible_summary": summarize(feas) if feas else {}}
    return {
        "baseline": base_out,
        "preset": preset,
        "gains": r.sections["controller"]["gains"],
        "lead": r.sections["controller"]["attitude_lead"],
        "runs": runs,
        "summary": s,
        "feasible_summary": fs,
        "failures": [x for x in res if x["failed"]],
        "max_feasible_share": max(
            (x["hover_share"] for x in res if not x["infeasible"]), default=None
        ),
        "min_infeasible_share": min(
            (x["hover_share"] for x in res if x["infeasible"]), default=None
        ),
        "max_share": max(shares) if shares else None,
        "wall_s": wall,
        "cpu_s": cpu_s,
        "load_average_1min": [load0, os.getloadavg()[0]],
        "engine": stats.get("engine"),
        "scalar_reruns": stats.get("scalar_reruns", 0),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--scenario", default="mission-circle")
    ap.add_argument("--latency", type=float, default=0.01)
    ap.add_argument(
        "--engine",
        choices=("batched", "scalar"),
        default="batched",
        help="batched (default): the lock-step engine for these rigid-body configs, the same "
        "results per run; scalar: one simulation per run (the reference)",
    )
    ap.add_argument(
        "--baseline",
        action="store_true",
        help="also fly the same draws with the quad baseline (controller.type quad, no preview, "
        "no drag feed-forward) and print its row",
    )
    ap.add_argument("--json")
    a = ap.parse_args()
    out = []
    print(
        "| preset | runs | infeasible (preflight refuses) | failures, feasible | failures, "
        "infeasible | median m (feasible) | p95 m (feasible) | max m (feasible) |\n"
        "|---|---|---|---|---|---|---|---|"
    )
    for p in a.presets.split(","):
        r = study(p, a.runs, a.workers, a.scenario, a.latency, a.engine, a.baseline)
        out.append(r)
        s = r["summary"]
        fs = r["feasible_summary"]

        def f(x: Any) -> str:
            return "-" if x is None or not math.isfinite(x) else f"{x:.3f}"

        print(
            f"| {p} | {r['runs']} | {s['infeasible']} | {s['feasible_failures']} | "
            f"{s['infeasible_failures']} | {f(fs.get('median_rmse_steady_m'))} | "
            f"{f(fs.get('p95_rmse_steady_m'))} | {f(fs.get('max_rmse_steady_m'))} |",
            flush=True,
        )
        if r["baseline"] is not None:
            bs, bf = r["baseline"]["summary"], r["baseline"]["feasible_summary"]
            print(
                f"| {p}, quad baseline, same draws | {r['runs']} | {bs['infeasible']} | "
                f"{bs['feasible_failures']} | {bs['infeasible_failures']} | "
                f"{f(bf.get('median_rmse_steady_m'))} | {f(bf.get('p95_rmse_steady_m'))} | "
                f"{f(bf.get('max_rmse_steady_m'))} |",
                flush=True,
            )
        print(
            f"  {p}: {r['engine']} engine, wall {r['wall_s']:.1f} s, CPU {r['cpu_s']:.1f} s, "
            f"load average {r['load_average_1min'][0]:.1f} -> {r['load_average_1min'][1]:.1f}, "
            f"{r['scalar_reruns']} scalar re-runs",
            file=sys.stderr,
        )
        for x in r["failures"]:
            print(
                "  failed: "
                + ", ".join(
                    f"{k} {x[k]:.3f}" if isinstance(x[k], float) else f"{k} {x[k]}"
                    for k in x
                    if k not in ("index", "seed", "wall_time_s", "rmse_m", "would_abort")
                ),
                file=sys.stderr,
            )
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
