"""Scenario files (``configs/scenarios/NAME.yaml``): the paper's cases 1-3 and user-defined ones.

A scenario file holds the ``scenario`` section (reference, initial condition, noise, duration)
and may carry ``plant:`` and ``limits:`` overlays for the world it describes (gusts, a downburst,
tight actuator limits): they are merged key by key into the config's sections, and ``--set``
still wins over both.
"""

from __future__ import annotations

from pathlib import Path

from companion.config import PACKAGE_CONFIGS, Config, ConfigError, _read_yaml, validate

SCENARIO_DIR = PACKAGE_CONFIGS / "scenarios"
PAPER_CASES = ("hover", "circle", "circle-noise")


OVERLAYS = ("plant", "limits")


def _merge(base: dict, over: object, where: str) -> None:
    if not isinstance(over, dict):
        raise ConfigError(f"{where}: expected a mapping")
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v, f"{where}.{k}")
        else:
            base[k] = v


def scenario_path(name: str) -> Path:
    p = Path(name)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    cand = SCENARIO_DIR / f"{name}.yaml"
    if cand.exists():
        return cand
    known = ", ".join(sorted(x.stem for x in SCENARIO_DIR.glob("*.yaml")))
    raise ConfigError(f"scenario {name!r}: no file {cand} (known: {known})")


def with_scenario(cfg: Config, name: str, overrides: list[str] | None = None) -> Config:
    """``cfg`` with its scenario section replaced by the named scenario file; ``overrides``
    (``scenario.*`` keys of ``--set``) are applied after, so they win."""
    from companion.config import apply_overrides

    path = scenario_path(name)
    data, lines = _read_yaml(path)
    full = cfg.model_dump()
    for section in OVERLAYS:
        if section in data:
            _merge(full[section], data.pop(section), f"{path}: {section}")
    full["scenario"] = data
    ours = [o for o in (overrides or []) if o.split(".", 1)[0] in ("scenario", *OVERLAYS)]
    full = apply_overrides(full, ours)
    where = {f"scenario.{k}": v for k, v in lines.items()}
    for item in ours:  # errors in overridden keys point at the command line
        where[item.split("=", 1)[0].strip()] = 0
    return validate(full, path, where)


def steady_window_problem(cfg: Config) -> str | None:
    """Why ``cfg.scenario`` has no steady window to score (``steady_after`` at or past the end of
    the run, e.g. after a shortened ``scenario.duration``), as one line; None when it has one."""
    sc = cfg.scenario
    if sc.steady_after < sc.duration:
        return None
    return (
        f"scenario.steady_after {sc.steady_after:g} s is not before the end of the run "
        f"(scenario.duration {sc.duration:g} s): no steady window, every run's steady RMSE "
        f"would be empty; set scenario.steady_after below {sc.duration:g}"
    )
