"""``companion sim``: one offline closed-loop run with a printed (or JSON) summary."""

from __future__ import annotations

import argparse
import json
import math
import sys

from companion.config import ConfigError, load_config

from .airframe_flags import add_airframe_arguments, airframe_overrides
from .argtypes import positive_float

HELP = "run the offline closed-loop simulator on a scenario and print the metrics"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="paper_sim", help="YAML file or shipped config name")
    p.add_argument("--scenario", default="circle", help="hover | circle | circle-noise | FILE")
    p.add_argument("--controller", choices=["proposed", "no-do", "quad"], default=None)
    p.add_argument("--duration", type=positive_float, default=None, help="seconds")
    p.add_argument("--seed", type=int, default=None, help="noise seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures to DIR")
    p.add_argument("--log", metavar="FILE", help="write the time series as CSV")
    p.add_argument(
        "--flight-log",
        metavar="FILE",
        help="also write the flight-log CSV of companion run (what companion identify and plot read)",
    )
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="also print the config's notes (see check-config)",
    )
    add_airframe_arguments(p)


def _clean(v: object) -> object:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def main(args: argparse.Namespace) -> int:
    from companion.sim.abort_checks import AbortMonitor, verdict_dict
    from companion.sim.metrics import compute_metrics
    from companion.sim.offline import simulate
    from companion.sim.scenarios import with_scenario

    sets = airframe_overrides(args) + list(args.set)
    if args.controller:
        sets.append(f"controller.type={args.controller}")
    try:
        loaded = load_config(
            args.config,
            [s for s in sets if not s.startswith("scenario.")],
            vehicle_preset=args.vehicle_preset,
            vehicle_file=args.vehicle,
        )
        cfg = with_scenario(loaded.config, args.scenario, sets)
        if args.duration is not None:
            cfg.scenario.duration = args.duration
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for w in loaded.offline_warnings:  # the flight-only ones are check-config's and run's
        print(f"warning: {w}", file=sys.stderr)
    for n in loaded.notes if args.verbose else ():
        print(f"note: {n}", file=sys.stderr)
    flightlog = None
    if args.flight_log:
        from companion.runtime.flightlog import FlightLog

        flightlog = FlightLog(args.flight_log)
    mon = AbortMonitor(cfg)
    try:
        res = simulate(cfg, seed=args.seed, flightlog=flightlog, monitor=mon)
    finally:
        if flightlog is not None:
            flightlog.close()
    m = compute_metrics(res, steady_after=cfg.scenario.steady_after)
    # What companion run's supervisor would have done with this run (the metrics fly it on).
    m["would_abort"] = verdict_dict(mon)
    m["notes"] = m["notes"] + mon.notes
    if args.log:
        from companion.sim.export import write_csv

        write_csv(res, args.log)
        m["log_path"] = args.log
    if args.flight_log:
        m["flight_log_path"] = args.flight_log
    if args.plot:
        from companion.plots import plot_sim

        m["plots"] = [str(p) for p in plot_sim(res, args.plot)]
    if args.json:
        print(json.dumps({k: _clean(v) for k, v in m.items()}))
    else:
        st = m["settling_time_s"]
        print(
            f"{m['scenario']} / {m['controller']}: RMSE {m['rmse_m']:.3f} m (t >= "
            f"{cfg.scenario.steady_after:g} s: {m['rmse_steady_m']:.3f} m), settling "
            f"{'never' if st is None else f'{st:.2f} s'}, peak thrust {m['peak_thrust_n']:.2f} N "
            f"({m['peak_thrust_after_0p5s_n']:.2f} N after 0.5 s), max tilt "
            f"{m['max_tilt_deg']:.1f} deg, min tension {m['min_tension_n']:.3f} N, DO error "
            f"{m['do_error_force_n']:.3f} N / {m['do_error_moment']:.3f} rad/s^2, "
            f"wall {m['wall_time_s']:.2f} s"
        )
        wa = m["would_abort"]
        if wa is not None:
            print(
                f"would_abort: companion run would hand this run back at t = {wa['t_s']:.2f} s "
                f"({wa['check']}: {wa['reason']}); the metrics above fly on"
            )
        for n in m["notes"]:
            print(f"note: {n}")
        if args.log:
            print(f"log: {args.log}")
        if args.flight_log:
            print(f"flight log: {args.flight_log}")
        for p in m.get("plots", []):
            print(f"plot: {p}")
    return 1 if m["diverged"] else 0
