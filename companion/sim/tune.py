"""Gain tuning over Monte Carlo batches (issue 11, item 2): search space, objective, tuned YAML.

The pure parts of ``companion tune`` (the Optuna driver is companion/commands/tune.py):

* :func:`search_space`: the parameters a profile exposes, with bounds. The backstepping gains'
  lower bounds sit 10 % above the proof's sufficient conditions (Theorem 1: K_p > 0.5, K_v > 2,
  K_q > 2, K_omega > 1.5), so that the search stays inside the region the stability argument
  covers and a tuned file never carries ``check-config``'s warning for them; ``K_fgamma`` stops at
  30, above which check-config warns that it oscillates against the attitude lag. Upper bounds are
  2-4x the largest values the shipped profiles use. The robust profile's prefilter noise figures
  (``accel_noise``, ``dist_noise``) join when the prefilter is on, the observer gains for
  ``proposed``, the attitude lead on the rigid-body plant, the estimator cutoffs when the
  simulator feeds the runtime estimator (``sim.measurement: mocap``). Everything is searched on a
  log scale except the lead (which may be 0).
* :func:`score`: the objective of one scenario's batch: its Monte Carlo p95 steady RMSE
  (companion.sim.montecarlo.summarize: finite runs; 10 m when none is), capped at ``fail_rmse``
  (beyond it a run has failed and its RMSE says nothing more), plus :func:`failure_cost` per failed
  run: ``FAILURE_PENALTY_M`` (1 m), or the cap if that is larger in the objective's units, so
  that one more failure always outweighs any p95 gain (uncapped, a search traded 6 failures of 16
  at p95 0.91 m for 8 at 0.35 m). A run fails when montecarlo says so (diverged, steady RMSE over
  ``fail_rmse``, slack cable) or when its tilt reached ``supervisor.tilt_abort_deg`` (the runtime
  supervisor would have handed back). One failure outweighs any RMSE gain. Over several scenarios
  the objective is the worst scenario's.
* :class:`Targets`: with a p95 target and nominal-run targets (``--target-p95``, ``--nominal``)
  every term is divided by its target, so an objective <= 1 means every target is met (plus the
  failure penalty, 1 per failed run, as before). A nominal run is the scenario flown once with
  the plant as configured (no model error) and the scenario's own noise (none for ``circle``:
  paper case 2).
* :func:`evaluate_many`: candidates on the same ``runs`` samples (same seed) for every trial:
  common random numbers, so trials are compared on identical model errors and noise. On the
  batched engine all candidates of a call, and the nominal runs of scenarios that differ from a
  Monte Carlo scenario only in their noise, share one batch per scenario (per-run controller
  values, companion.sim.batched.TUNABLE): a batch's cost is mostly per step, not per run, so
  eight candidates cost about twice one. :func:`evaluate` is one candidate.
* :func:`tuned_yaml`: the input file's text with the tuned values put in place (comments and
  layout kept) under a provenance header.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from companion.config import Config, apply_overrides
from companion.sim.montecarlo import (
    FAIL_RMSE_M,
    Job,
    Sample,
    choose_engine,
    draw_samples,
    run_jobs,
    summarize,
)

FAILURE_PENALTY_M = 1.0
NO_FINITE_RUN_M = 10.0


@dataclass(frozen=True)
class Param:
    """One searched value: its short name (the Optuna parameter), dotted config key and bounds."""

    name: str
    key: str
    low: float
    high: float
    log: bool = True


GAINS = (
    Param("k_p", "controller.gains.k_p", 0.55, 5.0),
    Param("k_v", "controller.gains.k_v", 2.2, 15.0),
    Param("k_q", "controller.gains.k_q", 2.2, 15.0),
    Param("k_omega", "controller.gains.k_omega", 1.65, 30.0),
    Param("k_f", "controller.gains.k_f", 2.0, 30.0),
    Param("k_fgamma", "controller.gains.k_fgamma", 2.0, 30.0),
)
OBSERVER = (
    Param("k_d1", "controller.observer.k_d1", 1.0, 40.0),
    Param("k_d2", "controller.observer.k_d2", 1.0, 80.0),
)
PREFILTER = (
    Param("accel_noise", "controller.prefilter.accel_noise", 0.005, 2.0),
    Param("dist_noise", "controller.prefilter.dist_noise", 0.2, 10.0),
)
LEAD = (Param("attitude_lead", "controller.attitude_lead", 0.0, 3.0, log=False),)
ESTIMATOR = (
    Param("velocity_cutoff_hz", "estimator.velocity_cutoff_hz", 1.0, 40.0),
    Param("cable_rate_cutoff_hz", "estimator.cable_rate_cutoff_hz", 1.0, 40.0),
)


def search_space(cfg: Config, only: Iterable[str] | None = None) -> list[Param]:
    """The parameters of ``cfg``'s profile (see the module docstring); ``only`` keeps those names
    (an unknown or inapplicable name is a ValueError)."""
    c = cfg.controller
    if c.type == "quad":
        raise ValueError("tune searches the backstepping gains: controller.type proposed or no-do")
    space = list(GAINS)
    if c.type == "proposed" and c.observer.enabled:
        space += OBSERVER
    if c.prefilter.enabled:
        space += PREFILTER
    if cfg.plant.model == "rigid-body":
        space += LEAD
    if cfg.sim.measurement == "mocap":
        space += ESTIMATOR
    if only is None:
        return space
    wanted = list(only)
    names = {p.name for p in space}
    bad = [n for n in wanted if n not in names]
    if bad:
        raise ValueError(
            f"--params {','.join(bad)}: not searched for this profile (has: "
            f"{', '.join(p.name for p in space)})"
        )
    return [p for p in space if p.name in wanted]


def _get(data: dict[str, Any], key: str) -> Any:
    node: Any = data
    for part in key.split("."):
        node = node[part]
    return node


def current_values(cfg: Config, space: list[Param]) -> dict[str, float]:
    """The profile's own values of the searched parameters."""
    data = cfg.model_dump()
    return {p.name: float(_get(data, p.key)) for p in space}


def start_point(cfg: Config, space: list[Param]) -> dict[str, float]:
    """The profile's values clipped into the bounds: the first trial of a new study."""
    cur = current_values(cfg, space)
    return {p.name: min(max(cur[p.name], p.low), p.high) for p in space}


def round_value(x: float) -> float:
    """4 significant digits: what the tuned YAML carries, so it is what the search evaluated."""
    return float(f"{x:.4g}")


def overrides(params: dict[str, float], space: list[Param]) -> list[str]:
    """``--set`` items of a candidate."""
    return [f"{p.key}={params[p.name]!r}" for p in space if p.name in params]


def apply_params(cfg: Config, params: dict[str, float], space: list[Param]) -> Config:
    """A copy of ``cfg`` carrying the candidate's values (validated)."""
    return Config.model_validate(apply_overrides(cfg.model_dump(), overrides(params, space)))


@dataclass(frozen=True)
class Targets:
    """What the objective is measured against (module docstring): ``p95`` (m) divides every
    Monte Carlo scenario's p95, ``nominal`` maps scenario names to the steady RMSE (m) their
    nominal run must reach. Empty: the objective is in metres, as without targets."""

    p95: float | None = None
    nominal: tuple[tuple[str, float], ...] = ()


def failure_cost(fail_rmse: float = FAIL_RMSE_M, target: float | None = None) -> float:
    """What one failed run adds to an objective (module docstring): at least the largest p95
    term, ``fail_rmse`` over ``target``."""
    return max(FAILURE_PENALTY_M, fail_rmse / (target or 1.0))


def score(
    results: list[dict[str, Any]],
    cfg: Config,
    fail_rmse: float = FAIL_RMSE_M,
    target: float | None = None,
) -> dict[str, Any]:
    """Objective of one batch (module docstring) with its parts; ``target`` divides the p95."""
    s = summarize(results, fail_rmse)
    abort = cfg.supervisor.tilt_abort_deg
    tilt = [r.get("max_tilt_deg", math.nan) for r in results]
    aborts = [math.isfinite(t) and t >= abort for t in tilt]
    failed = sum(1 for r, a in zip(results, aborts) if r["failed"] or a)
    p95 = s["p95_rmse_steady_m"]
    p95v = min(NO_FINITE_RUN_M if p95 is None else p95, fail_rmse)
    reasons = dict(s["failure_reasons"], abort=sum(aborts))
    return {
        "objective": p95v / (target or 1.0) + failure_cost(fail_rmse, target) * failed,
        "p95_rmse_steady_m": p95,
        "median_rmse_steady_m": s["median_rmse_steady_m"],
        "failures": failed,
        "failure_reasons": reasons,
        "runs": len(results),
    }


def nominal_score(
    result: dict[str, Any], cfg: Config, target: float | None, fail_rmse: float = FAIL_RMSE_M
) -> dict[str, Any]:
    """The nominal run's term: its steady RMSE over ``target`` (10 m when not finite) plus the
    failure penalty when it failed: as :func:`score` judges a run, except that a slack cable is
    not a failure here. A nominal scenario may be built to slacken it (slack-gust's downburst);
    what it asks is that the loop recovers, which the steady RMSE measures."""
    rmse = result["rmse_steady_m"]
    tilt = result.get("max_tilt_deg", math.nan)
    reasons = [r for r in result.get("reasons", []) if r != "slack"]
    failed = bool(reasons) or (math.isfinite(tilt) and tilt >= cfg.supervisor.tilt_abort_deg)
    v = rmse if isinstance(rmse, float) and math.isfinite(rmse) else NO_FINITE_RUN_M
    return {
        "objective": v / (target or 1.0) + failure_cost(fail_rmse, target) * failed,
        "rmse_steady_m": rmse,
        "target_m": target,
        "failed": failed,
        "reasons": result.get("reasons", []),
    }


def _group_key(cfg: Config) -> str:
    """Configs with equal keys differ at most in the scenario's name and noise: one batch."""
    d = cfg.model_dump()
    d["scenario"].pop("name", None)
    d["scenario"].pop("noise", None)
    return repr(d)


def _noise_ratio(base: Config, other: Config) -> float | None:
    """The ``noise_scale`` that turns ``base``'s scenario noise into ``other``'s, if one does."""
    b, o = base.scenario.noise, other.scenario.noise
    if o.sigma_p == 0.0 and o.sigma_v == 0.0:
        return 0.0
    for bs, os_ in ((b.sigma_p, o.sigma_p), (b.sigma_v, o.sigma_v)):
        if bs == 0.0 and os_ != 0.0:
            return None
    r = [os_ / bs for bs, os_ in ((b.sigma_p, o.sigma_p), (b.sigma_v, o.sigma_v)) if bs > 0.0]
    return r[0] if all(abs(x - r[0]) <= 1e-12 * abs(r[0]) for x in r) else None


def evaluate_many(
    cfgs: dict[str, Config],
    candidates: list[dict[str, float]],
    space: list[Param],
    runs: int,
    seed: int = 0,
    spread: float = 0.3,
    fail_rmse: float = FAIL_RMSE_M,
    workers: int = 1,
    scheduler: str | None = None,
    targets: Targets = Targets(),
    nominal_cfgs: dict[str, Config] | None = None,
) -> list[dict[str, Any]]:
    """Every candidate on every Monte Carlo scenario (``{name: config with that scenario}``)
    and on the nominal run of every scenario of ``targets.nominal`` (``nominal_cfgs`` holds
    their configs); per candidate the worst term as ``objective``, each scenario's
    :func:`score` and each nominal run's :func:`nominal_score`."""
    nominal_cfgs = nominal_cfgs or {}
    nom_t = dict(targets.nominal)
    missing = [n for n in nom_t if n not in nominal_cfgs]
    if missing:
        raise ValueError(f"nominal scenario(s) without a config: {', '.join(missing)}")
    samples = draw_samples(runs, seed, spread)
    # Nominal: the plant as configured; the seed only matters for turbulence.
    nominal_sample = Sample(-1, seed, 1.0, 1.0, 1.0, 1.0)
    by_key = {p.key: p for p in space}
    cand_params = [
        tuple((p.key, float(c[p.name])) for p in space if p.name in c) for c in candidates
    ]
    # Groups of (base config, [(what, candidate, job)]); what = ("mc"|"nominal", scenario name).
    groups: list[tuple[Config, list[tuple[tuple[str, str], int, Job]]]] = []
    index: dict[str, int] = {}

    def batched_ok(cfg: Config) -> bool:
        from companion.sim.batched import TUNABLE

        used, _ = choose_engine(cfg, "batched")
        return used == "batched" and all(k in TUNABLE for k in by_key)

    def add(what: tuple[str, str], cfg: Config, sample: Sample) -> None:
        key = _group_key(cfg) if batched_ok(cfg) else f"scalar:{what}"
        gi = index.get(key)
        scale: float | None = 1.0
        if gi is not None:
            scale = _noise_ratio(groups[gi][0], cfg)
        if gi is None or scale is None:
            if scale is None:  # same plant and controller, noise not a multiple: own batch
                key = f"{key}#{what}"
            index[key] = gi = len(groups)
            groups.append((cfg, []))
            scale = 1.0
        for ci, prm in enumerate(cand_params):
            groups[gi][1].append((what, ci, Job(sample, prm, scale)))

    for name, cfg in cfgs.items():
        for smp in samples:
            add(("mc", name), cfg, smp)
    for name in nom_t:
        add(("nominal", name), nominal_cfgs[name], nominal_sample)

    per: list[dict[str, dict[str, list[dict[str, Any]]]]] = [
        {"mc": {}, "nominal": {}} for _ in candidates
    ]
    for base, entries in groups:
        res = run_jobs(
            base,
            [j for _, _, j in entries],
            workers=workers,
            fail_rmse=fail_rmse,
            scheduler=scheduler,
        )
        for (what, ci, _), r in zip(entries, res):
            per[ci][what[0]].setdefault(what[1], []).append(r)
    out = []
    for ci, c in enumerate(candidates):
        sc = {
            n: score(per[ci]["mc"][n], apply_params(cfgs[n], c, space), fail_rmse, targets.p95)
            for n in cfgs
        }
        nom = {
            n: nominal_score(
                per[ci]["nominal"][n][0],
                apply_params(nominal_cfgs[n], c, space),
                nom_t[n],
                fail_rmse,
            )
            for n in nom_t
        }
        terms = [v["objective"] for v in sc.values()] + [v["objective"] for v in nom.values()]
        out.append({"objective": max(terms), "scenarios": sc, "nominal": nom})
    return out


def evaluate(
    cfgs: dict[str, Config],
    params: dict[str, float],
    space: list[Param],
    runs: int,
    seed: int = 0,
    spread: float = 0.3,
    fail_rmse: float = FAIL_RMSE_M,
    workers: int = 1,
    scheduler: str | None = None,
    targets: Targets = Targets(),
    nominal_cfgs: dict[str, Config] | None = None,
) -> dict[str, Any]:
    """One candidate: :func:`evaluate_many` of ``[params]``."""
    return evaluate_many(
        cfgs,
        [params],
        space,
        runs,
        seed=seed,
        spread=spread,
        fail_rmse=fail_rmse,
        workers=workers,
        scheduler=scheduler,
        targets=targets,
        nominal_cfgs=nominal_cfgs,
    )[0]


def _fmt(x: float) -> str:
    return repr(round_value(x))


def _scalar_nodes(text: str) -> dict[str, yaml.ScalarNode]:
    nodes: dict[str, yaml.ScalarNode] = {}

    def walk(node: yaml.Node, prefix: str) -> None:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                key = f"{prefix}.{k.value}" if prefix else str(k.value)
                if isinstance(v, yaml.ScalarNode):
                    nodes[key] = v
                walk(v, key)

    root = yaml.compose(text)
    if root is not None:
        walk(root, "")
    return nodes


def tuned_yaml(source_text: str, values: dict[str, float], header: list[str]) -> str:
    """``source_text`` with each dotted key of ``values`` set, under ``header`` comment lines.

    Keys the file sets are replaced in place (comments, flow mappings and order kept). When the
    file lacks one (it took the default), the file's data with all values is written out by
    yaml.safe_dump instead and the header says that its comments were dropped.
    """
    nodes = _scalar_nodes(source_text)
    head = "".join(f"# {h}\n" if h else "#\n" for h in header)
    if all(k in nodes for k in values):
        spans = sorted(
            (
                (nodes[k].start_mark.index, nodes[k].end_mark.index, _fmt(v))
                for k, v in values.items()
            ),
            reverse=True,
        )
        text = source_text
        for a, b, new in spans:
            text = text[:a] + new + text[b:]
        return head + "#\n" + text
    data = yaml.safe_load(source_text) or {}
    data = apply_overrides(data, [f"{k}={_fmt(v)}" for k, v in values.items()])
    note = "# (the input file leaves some tuned keys at their defaults: rewritten, its comments dropped)\n"
    return head + note + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def trial_failed(scenarios: dict[str, Any], nominal: dict[str, Any]) -> bool:
    """Whether a trial's evaluation (:func:`evaluate_many`'s parts) had any failed run."""
    return any(v["failures"] for v in scenarios.values()) or any(
        v["failed"] for v in nominal.values()
    )


def plot_history(
    values: list[float | None],
    path: str | Path,
    start: float | None = None,
    title: str = "",
    failed: list[bool] | None = None,
) -> Path:
    """PNG of the search: every trial's objective, the best so far, the start (log scale);
    ``failed`` marks the trials with failed runs (default: objective >= 1 m, no targets)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 3.8))
    xs = [i for i, v in enumerate(values) if v is not None]
    ys = [v for v in values if v is not None]
    bad_at = {
        i for i, v in enumerate(values) if v is not None and (failed[i] if failed else v >= 1.0)
    }
    ok = [(x, y) for x, y in zip(xs, ys) if x not in bad_at]
    bad = [(x, y) for x, y in zip(xs, ys) if x in bad_at]
    if ok:
        ax.scatter(*zip(*ok), s=12, color="tab:blue", label="trial")
    if bad:
        ax.scatter(*zip(*bad), s=12, color="tab:red", marker="x", label="trial with failures")
    best, run = [], math.inf
    for y in ys:
        run = min(run, y)
        best.append(run)
    if ys:
        ax.step(xs, best, where="post", color="k", label=f"best so far ({best[-1]:.4g})")
    if start is not None:
        ax.axhline(start, color="tab:orange", ls="--", label=f"start ({start:.4g})")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective (p95 RMSE / target + per failure)")
    ax.set_title(title or f"companion tune, {len(ys)} trials")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p
