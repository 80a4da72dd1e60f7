"""YAML configuration: typed sections, strict validation, precise errors, ``--set`` overrides.

Errors name the file, the line and the dotted key path, and say what was expected. Unknown keys
are errors. Warnings (e.g. gains outside the proof's sufficient conditions) never reject a file.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from .core import (
    ControllerConfig,
    Limits,
    PlantConfig,
    ScenarioConfig,
    SimConfig,
    Strict,
    ThrustModel,
    VehicleModel,
)
from .runtime import (
    EstimatorConfig,
    ForwardConfig,
    MavlinkConfig,
    MissionConfig,
    MocapConfig,
    RuntimeConfig,
    SupervisorConfig,
)
from .sim_vehicle import SimVehicleConfig

PACKAGE_CONFIGS = Path(__file__).resolve().parent.parent / "configs"


class Config(Strict):
    """The whole deployment: every section has safe defaults, so a file names only what it sets."""

    vehicle: VehicleModel = VehicleModel()
    controller: ControllerConfig = ControllerConfig()
    limits: Limits = Limits()
    thrust_model: ThrustModel = ThrustModel()
    plant: PlantConfig = PlantConfig()
    sim: SimConfig = SimConfig()
    scenario: ScenarioConfig = ScenarioConfig()
    mocap: MocapConfig = MocapConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    supervisor: SupervisorConfig = SupervisorConfig()
    mission: MissionConfig = MissionConfig()
    forward: ForwardConfig = ForwardConfig()
    runtime: RuntimeConfig = RuntimeConfig()
    sim_vehicle: SimVehicleConfig = SimVehicleConfig()


class ConfigError(Exception):
    """A config problem; ``str()`` is one line: ``file:line: key.path: what was expected``."""


@dataclass(frozen=True)
class Loaded:
    config: Config
    path: Path | None
    warnings: list[str]


class _LineLoader(yaml.SafeLoader):
    """SafeLoader that remembers the line of every mapping key, by dotted path."""


def _compose_lines(text: str) -> dict[str, int]:
    lines: dict[str, int] = {}

    def walk(node: yaml.Node, prefix: str) -> None:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                key = f"{prefix}.{k.value}" if prefix else str(k.value)
                lines[key] = k.start_mark.line + 1
                walk(v, key)
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                key = f"{prefix}.{i}"
                lines[key] = v.start_mark.line + 1
                walk(v, key)

    try:
        root = yaml.compose(text, Loader=_LineLoader)
    except yaml.YAMLError:
        return lines
    if root is not None:
        walk(root, "")
    return lines


def resolve_config_path(name: str | Path) -> Path:
    """A path as given, or the name of a shipped config (``paper_sim`` or ``paper_sim.yaml``)."""
    p = Path(name)
    if p.exists():
        return p
    for cand in (PACKAGE_CONFIGS / p.name, PACKAGE_CONFIGS / f"{p.name}.yaml"):
        if cand.exists():
            return cand
    raise ConfigError(
        f"{name}: no such file (nor a shipped config of that name in {PACKAGE_CONFIGS})"
    )


def _read_yaml(path: Path) -> tuple[dict[str, Any], dict[str, int]]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        raise ConfigError(f"{where}: not valid YAML: {getattr(exc, 'problem', exc)}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}:1: expected a mapping of sections at the top level")
    return data, _compose_lines(text)


def parse_override(item: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` -> (["a","b","c"], YAML-parsed value)."""
    if "=" not in item:
        raise ConfigError(f"--set {item}: expected dotted.key=value")
    key, raw = item.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"--set {item}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {item}: value is not valid YAML") from exc
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    out = copy.deepcopy(data)
    for item in overrides:
        parts, value = parse_override(item)
        node = out
        for p in parts[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = {}
                node[p] = nxt
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {item}: {p} is not a section")
            node = nxt
        node[parts[-1]] = value
    return out


def _format_error(err: dict[str, Any], path: Path | None, lines: dict[str, int]) -> str:
    loc = [str(x) for x in err.get("loc", ())]
    # Drop pydantic's union/validator tags from the path ("function-after[...]", "int", ...).
    loc = [x for x in loc if not (x.endswith("]") or x in ("int", "str", "float", "bool"))]
    key = ".".join(loc) or "(top level)"
    line = None
    for i in range(len(loc), 0, -1):
        line = lines.get(".".join(loc[:i]))
        if line is not None:
            break
    where = str(path) if path else "<config>"
    if line == 0:
        where = "--set"
    elif line:
        where += f":{line}"
    msg = err.get("msg", "invalid")
    if err.get("type") == "extra_forbidden":
        msg = "unknown key (not part of the schema)"
    elif "input" in err and err.get("type") != "missing":
        msg += f" (got {err['input']!r})"
    return f"{where}: {key}: {msg}"


def validate(
    data: dict[str, Any], path: Path | None = None, lines: dict[str, int] | None = None
) -> Config:
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        errs = [_format_error(e, path, lines or {}) for e in exc.errors()]
        raise ConfigError(
            errs[0] + (f" (and {len(errs) - 1} more)" if len(errs) > 1 else "")
        ) from exc


def load_config(path: str | Path | None, overrides: list[str] | None = None) -> Loaded:
    """Read, override and validate a config file (or the defaults when ``path`` is None)."""
    p = resolve_config_path(path) if path is not None else None
    data, lines = _read_yaml(p) if p is not None else ({}, {})
    data = apply_overrides(data, overrides or [])
    for item in overrides or []:  # errors in overridden keys point at the command line
        lines[".".join(parse_override(item)[0])] = 0
    cfg = validate(data, p, lines)
    return Loaded(cfg, p, config_warnings(cfg))


def config_warnings(cfg: Config) -> list[str]:
    """Sensible-but-not-fatal findings: the proof's sufficient conditions, limits, rates."""
    out: list[str] = []
    g = cfg.controller.gains
    conds = {
        "k_p": (g.k_p, 0.5),
        "k_v": (g.k_v, 2.0),
        "k_q": (g.k_q, 2.0),
        "k_omega": (g.k_omega, 1.5),
    }
    for name, (val, bound) in conds.items():
        if val <= bound:
            out.append(
                f"controller.gains.{name} = {val} misses the proof's sufficient condition "
                f"{name} > {bound} (Theorem 1); the loop may still be stable"
            )
    v = cfg.vehicle
    weight = (v.quad_mass + v.load_mass) * v.gravity
    if cfg.limits.thrust_max <= weight:
        out.append(
            f"limits.thrust_max = {cfg.limits.thrust_max} N cannot lift the configured mass "
            f"({weight:.2f} N = (vehicle.quad_mass + vehicle.load_mass) g)"
        )
    if cfg.mocap.format and cfg.runtime.trigger == "clock":
        pass
    if cfg.controller.gains.k_fgamma > 30:
        out.append(
            f"controller.gains.k_fgamma = {cfg.controller.gains.k_fgamma} > 30 interacts with the "
            "attitude lag and oscillates in simulation"
        )
    return out


__all__ = [
    "Config",
    "ConfigError",
    "Loaded",
    "load_config",
    "validate",
    "config_warnings",
    "resolve_config_path",
    "apply_overrides",
    "PACKAGE_CONFIGS",
]
