"""``companion tune``: Optuna search of a profile's gains on Monte Carlo batches (issue 11, item 2).

Search space, objective and the tuned YAML: companion.sim.tune. The study lives in Optuna's
storage (``--storage sqlite:///FILE``, ``--study NAME``): running the command again with the same
study adds ``--trials`` trials to it and keeps its best (the setup, i.e. config, scenarios, runs,
seeds and plant flags, is stored with the study and must match). Without ``--storage`` the study
lives in ``out/tune/tune.db``; without ``--study`` it is named from the config and the scenarios
(``robust-circle-noise``); without ``--out`` the tuned YAML is ``out/tune/STUDY.yaml``. The
command prints where the study is, so the same command resumes it. The first trial of a new study
is the input profile itself (clipped into the bounds), so the tuned file is never worse than the
input on the search's own objective. Inspect a study with ``optuna-dashboard sqlite:///FILE``.

Optuna is an optional extra: ``pip install 'slung-load-companion[tune]'``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import re
import shlex
import sys
from pathlib import Path
from typing import Any

from companion.config import ConfigError, load_config

from .airframe_flags import add_airframe_arguments, airframe_overrides

HELP = "tune a profile's gains (Optuna, resumable SQLite study) on Monte Carlo p95 steady RMSE"

DEFAULT_DIR = Path("out") / "tune"
DEFAULT_STORAGE = f"sqlite:///{DEFAULT_DIR / 'tune.db'}"


def default_study(config: str, scenarios: list[str]) -> str:
    """The study name of a config (its file stem) and scenarios: ``robust-circle-noise``."""
    parts = [Path(x).stem if x.endswith((".yaml", ".yml")) else x for x in (config, *scenarios)]
    return "-".join(re.sub(r"[^A-Za-z0-9_.-]+", "_", x) for x in parts)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="robust", help="YAML file or shipped config name")
    p.add_argument(
        "--scenario",
        action="append",
        default=None,
        help="scenario name or FILE (repeatable; "
        "objective = the worst scenario's); default circle-noise",
    )
    p.add_argument("--trials", type=int, default=50, help="trials to add to the study")
    p.add_argument(
        "--batch",
        type=int,
        default=8,
        help="trials evaluated together (one batch per scenario on the batched engine)",
    )
    p.add_argument(
        "--target-p95",
        type=float,
        metavar="M",
        help="p95 target (m): each scenario's p95 is divided by it (objective <= 1: met)",
    )
    p.add_argument(
        "--nominal",
        action="append",
        default=[],
        metavar="SCENARIO=M",
        help="also fly SCENARIO once without model error; its steady RMSE / M joins the "
        "objective (repeatable; e.g. circle=0.03 for paper case 2)",
    )
    p.add_argument(
        "--storage",
        help=f"Optuna storage, e.g. sqlite:///tune.db (default: {DEFAULT_STORAGE})",
    )
    p.add_argument(
        "--study",
        help="study name, resumed when it exists (default: the config and scenarios, "
        "e.g. robust-circle-noise)",
    )
    p.add_argument(
        "--out",
        help="tuned YAML to write, the input with the best (default: out/tune/STUDY.yaml)",
    )
    p.add_argument("--plot", metavar="PNG", help="search history (default: OUT with .png)")
    p.add_argument("--runs", type=int, default=20, help="Monte Carlo runs per scenario and trial")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws and of the sampler")
    p.add_argument("--spread", type=float, default=0.3, help="relative model error, uniform +-")
    p.add_argument("--fail-rmse", type=float, default=0.2, help="failure bound, m (steady RMSE)")
    p.add_argument("--sampler", choices=("tpe", "cmaes"), default="tpe")
    p.add_argument("--params", help="comma-separated subset of the search space (default: all)")
    p.add_argument("--workers", type=int, default=1, help="processes per Monte Carlo batch")
    p.add_argument("--scheduler", metavar="tcp://HOST:8786", help="run the batches on Dask")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_airframe_arguments(p)


def _optuna() -> Any:
    try:
        import optuna
    except ImportError as exc:
        raise RuntimeError(
            "companion tune needs optuna: pip install 'slung-load-companion[tune]'"
        ) from exc
    return optuna


def _sampler(optuna: Any, kind: str, seed: int) -> Any:
    if kind == "cmaes":
        try:
            import cmaes  # noqa: F401 - optuna's CmaEsSampler needs it
        except ImportError as exc:
            raise RuntimeError("--sampler cmaes needs cmaes: pip install cmaes") from exc
        # The input profile is the study's first (enqueued) trial; CMA-ES starts at the centre of
        # the (log) bounds (its x0 argument is deprecated in optuna 4.9).
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    import warnings

    # multivariate: the gains act together (loop 3 against loop 4, loops 1-2 against the
    # filter); constant_liar: the trials of one batch are proposed apart. Both are flagged
    # experimental by Optuna, whose warning would only repeat this.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True)


def main(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from companion.sim import tune as T
    from companion.sim.scenarios import steady_window_problem, with_scenario

    if args.trials < 0 or args.runs < 1 or args.workers < 1 or args.batch < 1:
        print("error: --trials >= 0, --runs, --workers and --batch >= 1", file=sys.stderr)
        return 2
    if args.target_p95 is not None and not args.target_p95 > 0.0:
        print(f"error: --target-p95 {args.target_p95}: expected metres > 0", file=sys.stderr)
        return 2
    nominal: dict[str, float] = {}
    for item in args.nominal:
        name, eq, val = item.partition("=")
        try:
            m = float(val)
        except ValueError:
            m = math.nan
        if not eq or not name or not m > 0.0:
            print(f"error: --nominal {item!r}: expected SCENARIO=METRES (> 0)", file=sys.stderr)
            return 2
        nominal[name] = m
    targets = T.Targets(args.target_p95, tuple(nominal.items()))
    scenarios = args.scenario or ["circle-noise"]
    sets = airframe_overrides(args) + list(args.set)
    try:
        optuna = _optuna()
        loaded = load_config(
            args.config,
            [s for s in sets if not s.startswith("scenario.")],
            vehicle_preset=args.vehicle_preset,
            vehicle_file=args.vehicle,
        )
        cfgs = {sc: with_scenario(loaded.config, sc, sets) for sc in scenarios}
        nominal_cfgs = {sc: with_scenario(loaded.config, sc, sets) for sc in nominal}
        only = [x for x in args.params.split(",") if x] if args.params else None
        space = T.search_space(loaded.config, only)
    except (ConfigError, ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for c in (*cfgs.values(), *nominal_cfgs.values()):
        why = steady_window_problem(c)
        if why is not None:  # every trial would score an empty steady window
            print(f"error: {c.scenario.name}: {why}", file=sys.stderr)
            return 2
    if loaded.path is None:
        print("error: --config must name a file", file=sys.stderr)
        return 2
    setup = {
        "config": str(loaded.path.resolve()),
        "scenarios": scenarios,
        "runs": args.runs,
        "seed": args.seed,
        "spread": args.spread,
        "fail_rmse": args.fail_rmse,
        "sets": sets,
        "vehicle_preset": args.vehicle_preset,
        "params": [p.name for p in space],
        # Run i's draw from (seed, i) alone (issue 18): a study scored on the older draws, which
        # depended on --runs, is another setup.
        "draws": "per-run",
    }
    if args.target_p95 is not None or nominal:  # older studies have neither key
        setup["targets"] = {"p95": args.target_p95, "nominal": nominal}
    if args.study is None:
        args.study = default_study(args.config, scenarios)
    if args.storage is None:
        DEFAULT_DIR.mkdir(parents=True, exist_ok=True)
        args.storage = DEFAULT_STORAGE
    if args.out is None:
        args.out = str(DEFAULT_DIR / f"{args.study}.yaml")
    print(
        f"tune: study {args.study!r} in {args.storage}, tuned YAML {args.out} "
        f"(run the same command again to resume)",
        file=sys.stderr,
    )
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    start = {k: T.round_value(v) for k, v in T.start_point(loaded.config, space).items()}
    try:
        study = optuna.load_study(study_name=args.study, storage=args.storage)
        old = study.user_attrs.get("setup")
        if old != setup:
            print(
                f"error: study {args.study!r} in {args.storage} was made with another setup "
                f"({json.dumps(old)}); use a new --study",
                file=sys.stderr,
            )
            return 2
    except KeyError:
        study = optuna.create_study(
            study_name=args.study, storage=args.storage, direction="minimize"
        )
        study.set_user_attr("setup", setup)
        study.enqueue_trial(start)
    # The sampler's seed moves on with the study's size, so a resumed search does not replay the
    # proposals of its first session.
    done_before = len(study.trials)
    # The enqueued input profile of a new study is waiting, not done: it is one of the new trials.
    waiting = optuna.trial.TrialState.WAITING
    ran_before = sum(t.state != waiting for t in study.trials)
    try:
        study.sampler = _sampler(optuna, args.sampler, args.seed + done_before)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    def propose(trial: Any) -> dict[str, float]:
        return {
            p.name: T.round_value(trial.suggest_float(p.name, p.low, p.high, log=p.log))
            for p in space
        }

    bar = tqdm(
        total=args.trials,
        desc=f"tune {args.study}",
        unit="trial",
        file=sys.stderr,
        disable=args.no_progress,
    )
    try:
        left = args.trials
        while left > 0:
            # A batch of proposals evaluated together (Optuna's ask-and-tell); TPE's constant
            # liar keeps the proposals of one batch apart.
            trials = [study.ask() for _ in range(min(args.batch, left))]
            cands = [propose(t) for t in trials]
            try:
                evs = T.evaluate_many(
                    cfgs,
                    cands,
                    space,
                    args.runs,
                    seed=args.seed,
                    spread=args.spread,
                    fail_rmse=args.fail_rmse,
                    workers=args.workers,
                    scheduler=args.scheduler,
                    targets=targets,
                    nominal_cfgs=nominal_cfgs,
                )
            except BaseException:
                for t in trials:
                    study.tell(t, state=optuna.trial.TrialState.FAIL)
                raise
            for t, c, ev in zip(trials, cands, evs):
                t.set_user_attr("params_rounded", c)
                t.set_user_attr("scenarios", ev["scenarios"])
                t.set_user_attr("nominal", ev["nominal"])
                study.tell(t, ev["objective"])
            left -= len(trials)
            bar.update(len(trials))
            bar.set_postfix(best=f"{study.best_value:.4g}")
    except (RuntimeError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
        if args.scheduler:
            from companion.sim.cluster import close_clients

            close_clients()
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        print("error: the study has no completed trial", file=sys.stderr)
        return 1
    best = study.best_trial
    best_params = best.user_attrs["params_rounded"]
    first = done[0]
    values = {p.key: best_params[p.name] for p in space}
    current = T.current_values(loaded.config, space)
    when = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    cmd = "companion " + shlex.join(getattr(args, "_argv", None) or sys.argv[1:])
    per = best.user_attrs["scenarios"]
    header = [
        f"Tuned by `companion tune` on {when}; study {args.study!r} in {args.storage}.",
        f"command: {cmd}",
        f"objective: worst over {', '.join(scenarios)} of the Monte Carlo p95 steady RMSE over "
        f"{args.runs} runs (+-{100 * args.spread:g} % model error + the scenario's noise)"
        + (f" / {args.target_p95:g} m" if args.target_p95 is not None else "")
        + "".join(f", {sc}'s nominal steady RMSE / {m:g} m" for sc, m in nominal.items())
        + f" (capped at {args.fail_rmse:g} m); + {T.failure_cost(args.fail_rmse, args.target_p95):.4g}"
        f" per failed run (diverged, RMSE > {args.fail_rmse:g} m, "
        "slack, tilt >= supervisor.tilt_abort_deg, or handed back by the runtime supervisor's "
        "checks: would_abort)"
        + ("; <= 1: every target met" if args.target_p95 is not None or nominal else ""),
        f"best: {best.value:.4g} (trial {best.number} of {len(study.trials)}, "
        f"{len(done)} complete); the input's values: {first.value:.4g} (trial {first.number})",
        *(
            f"  {sc}: p95 {v['p95_rmse_steady_m']:.4g} m, median {v['median_rmse_steady_m']:.4g}"
            f" m, failures {v['failures']}/{v['runs']}"
            for sc, v in per.items()
            if v["p95_rmse_steady_m"] is not None and v["median_rmse_steady_m"] is not None
        ),
        *(
            f"  {sc} nominal (no model error): steady RMSE {v['rmse_steady_m']:.4g} m"
            + (", failed" if v["failed"] else "")
            for sc, v in best.user_attrs.get("nominal", {}).items()
        ),
        f"seeds: Monte Carlo draws --seed {args.seed} (the same {args.runs} samples every trial), "
        f"{args.sampler} sampler seeded {args.seed} + trials already in the study",
        f"evaluated with: {' '.join(sets) or '(no overrides)'}"
        + (f", --vehicle-preset {args.vehicle_preset}" if args.vehicle_preset else ""),
        "changed: "
        + (
            ", ".join(
                f"{p.key} {current[p.name]:.4g} -> {best_params[p.name]:.4g}"
                for p in space
                if T.round_value(current[p.name]) != best_params[p.name]
            )
            or "nothing (the input was the best)"
        ),
    ]
    text = T.tuned_yaml(loaded.path.read_text(), values, header)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    try:
        # As it was searched: a deployment profile leaves vehicle.quad_mass to the vehicle, which
        # --vehicle-preset filled in for the search and fills in here.
        load_config(out, vehicle_preset=args.vehicle_preset, vehicle_file=args.vehicle)
    except ConfigError as exc:  # a bug here, not the user's: say so loudly
        print(f"error: the tuned file does not load: {exc}", file=sys.stderr)
        return 1
    values_hist = [
        t.value if t.state == optuna.trial.TrialState.COMPLETE else None for t in study.trials
    ]
    failed_hist = [
        T.trial_failed(t.user_attrs.get("scenarios", {}), t.user_attrs.get("nominal", {}))
        for t in study.trials
    ]
    plot = T.plot_history(
        values_hist,
        args.plot or out.with_suffix(".png"),
        start=first.value,
        failed=failed_hist,
        title=f"companion tune {args.study}: {', '.join(scenarios)}, {args.runs} runs",
    )
    summary = {
        "study": args.study,
        "trials": len(study.trials),
        "new_trials": len(study.trials) - ran_before,
        "best_value": best.value,
        "best_trial": best.number,
        "start_value": first.value,
        "best": best_params,
        "scenarios": per,
        "nominal": best.user_attrs.get("nominal", {}),
        "out": str(out),
        "plot": str(plot),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"study {args.study}: {len(study.trials)} trials, best {best.value:.4g} (trial "
            f"{best.number}), the input {first.value:.4g}"
        )
        print("best: " + ", ".join(f"{k} {v:g}" for k, v in best_params.items()))
        print(f"wrote {out}, plot {plot}")
    return 0
