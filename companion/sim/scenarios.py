"""Scenario files (``configs/scenarios/NAME.yaml``): the paper's cases 1-3 and user-defined ones.

A scenario file holds the ``scenario`` section (reference, initial condition, noise, duration).
"""

from __future__ import annotations

from pathlib import Path

from companion.config import PACKAGE_CONFIGS, Config, ConfigError, _read_yaml, validate

SCENARIO_DIR = PACKAGE_CONFIGS / "scenarios"
PAPER_CASES = ("hover", "circle", "circle-noise")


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
    full["scenario"] = data
    full = apply_overrides(full, [o for o in (overrides or []) if o.startswith("scenario.")])
    return validate(full, path, {f"scenario.{k}": v for k, v in lines.items()})
