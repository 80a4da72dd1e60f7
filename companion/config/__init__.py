"""YAML configuration: typed sections, strict validation, precise errors, ``--set`` overrides.

Errors name the file, the line and the dotted key path, and say what was expected. Unknown keys
are errors. Warnings (e.g. gains outside the proof's sufficient conditions) never reject a file.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from .checks import Finding, config_findings, config_warnings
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
    TelemetryConfig,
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
    telemetry: TelemetryConfig = TelemetryConfig()
    runtime: RuntimeConfig = RuntimeConfig()
    sim_vehicle: SimVehicleConfig = SimVehicleConfig()
    # A vehicle preset (companion.config.presets) that the file's own values override.
    vehicle_preset: str | None = None


class ConfigError(Exception):
    """A config problem; ``str()`` is one line: ``file:line: key.path: what was expected``.

    ``errors`` holds every problem found, one line each (``check-config`` prints them all)."""

    def __init__(
        self, message: str, errors: list[str] | None = None, unset: list[str] | None = None
    ) -> None:
        super().__init__(message)
        self.errors = errors if errors is not None else [message]
        self.unset = unset or []  # keys left null (placeholders), reported in errors[0]


# Values a flight needs from the deployment file (or --set, or a vehicle preset), never from the
# simulator defaults: flying a real vehicle with the paper's 0.21 kg default mass would be
# dangerous. The hover throttle may be left out: it is then read from the autopilot
# (MPC_THR_HOVER / MOT_THST_HOVER) at start, and the flight is refused when neither gives one.
REQUIRED_FOR_FLIGHT = (
    "vehicle.quad_mass",
    "vehicle.load_mass",
    "vehicle.cable_length",
)


def unset_message(path: Path | None, keys: list[str], lines: dict[str, int]) -> str:
    """One line naming every key that must be set: ``file: not set: a.b (line 3), c.d: ...``."""
    where = str(path) if path is not None else "<config>"
    named = []
    for k in keys:
        line = lines.get(k)
        named.append(f"{k} (--set)" if line == 0 else f"{k} (line {line})" if line else k)
    from .presets import PRESETS

    it = "them" if len(keys) > 1 else "it"
    return (
        f"{where}: not set: {', '.join(named)}: measure {it} for YOUR vehicle (a simulated one: "
        f"--vehicle-preset {'|'.join(PRESETS)})"
    )


@dataclass(frozen=True)
class Loaded:
    """A validated config. ``warnings``: findings the user can act on (``check-config`` and
    ``run`` print them all); ``flight_only``: those of them that concern a flight only (the
    supervisor, MAVLink, forwarding, the runtime's rates), which the offline tools do not print;
    ``notes``: facts about deliberate settings (the paper's gains against the proof's sufficient
    conditions), printed with ``--verbose`` only."""

    config: Config
    path: Path | None
    warnings: list[str]
    notes: list[str] = field(default_factory=list)
    flight_only: list[str] = field(default_factory=list)

    @property
    def offline_warnings(self) -> list[str]:
        """The warnings an offline run (sim, Monte Carlo) prints."""
        return [w for w in self.warnings if w not in self.flight_only]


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
    # A shipped name may have its folder: ``designed/px4-sih_0.4m``.
    for cand in (
        PACKAGE_CONFIGS / p,
        PACKAGE_CONFIGS / f"{p}.yaml",
        PACKAGE_CONFIGS / p.name,
        PACKAGE_CONFIGS / f"{p.name}.yaml",
    ):
        if cand.exists():
            return cand
    raise ConfigError(
        f"{name}: no such file (nor a shipped config of that name in {PACKAGE_CONFIGS})"
    )


def _yaml_error_line(exc: yaml.YAMLError, text: str) -> tuple[int | None, str]:
    """(1-based line of the mistake, what is wrong) of a PyYAML error.

    PyYAML marks where it gave up, often the line after the mistake: an unclosed quote or bracket
    or a key without ':' is reported where the next token starts, so the line of the construct it
    was reading (its context mark) is the one to fix; a key line that follows a line without ':'
    ("mapping values are not allowed here") means that previous line lacks its ':'.
    """
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    pm, cm = getattr(exc, "problem_mark", None), getattr(exc, "context_mark", None)
    context = getattr(exc, "context", None) or ""
    if cm is not None and context.startswith(("while scanning a", "while parsing a flow")):
        kind = context.split(" a ", 1)[1] if " a " in context else context
        return cm.line + 1, f"{problem} (in the {kind} that starts on this line)"
    if pm is None:
        return None, problem
    if problem == "mapping values are not allowed here":
        lines = text.splitlines()
        for i in range(pm.line - 1, -1, -1):
            prev = lines[i].split("#", 1)[0].strip() if i < len(lines) else ""
            if not prev:
                continue
            if ":" not in prev and not prev.startswith("-"):
                return i + 1, f"{prev!r} is not 'key: value' (missing ':'?)"
            break
    if problem.startswith("expected <block end>"):
        problem = "indentation does not match the lines above"
    return pm.line + 1, problem


def _read_yaml(path: Path) -> tuple[dict[str, Any], dict[str, int]]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        line, what = _yaml_error_line(exc, text)
        where = f"{path}:{line}" if line else str(path)
        raise ConfigError(f"{where}: not valid YAML: {what}") from exc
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
        lines = lines or {}
        # A key left null (a placeholder the user must fill in) is "not set", all in one line.
        unset = [
            ".".join(str(x) for x in e["loc"])
            for e in exc.errors()
            if e.get("input", ...) is None and e.get("type") != "missing"
        ]
        errs = [
            _format_error(e, path, lines)
            for e in exc.errors()
            if not (e.get("input", ...) is None and e.get("type") != "missing")
        ]
        unset = list(dict.fromkeys(unset))
        if unset:
            errs.insert(0, unset_message(path, unset, lines))
        raise ConfigError(
            errs[0] + (f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""), errs, unset
        ) from exc


def load_for_flight(
    path: str | Path, overrides: list[str] | None = None, vehicle_preset: str | None = None
) -> Loaded:
    """:func:`load_config` as ``companion run`` flies it (and ``check-config`` checks it): also
    every :data:`REQUIRED_FOR_FLIGHT` value must be set. The ConfigError lists every unset key
    (absent or null) in one line, then the other problems."""
    missing, p, lines = missing_for_flight(path, overrides, vehicle_preset)
    try:
        loaded = load_config(path, overrides, vehicle_preset=vehicle_preset)
    except ConfigError as exc:
        if not missing:
            raise
        unset = list(dict.fromkeys([*missing, *exc.unset]))
        errs = [unset_message(p, unset, lines), *exc.errors[1 if exc.unset else 0 :]]
        raise ConfigError(
            errs[0] + (f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""), errs, unset
        ) from exc
    if missing:
        raise ConfigError(unset_message(p, missing, lines), unset=missing)
    return loaded


def missing_for_flight(
    path: str | Path | None, overrides: list[str] | None = None, vehicle_preset: str | None = None
) -> tuple[list[str], Path | None, dict[str, int]]:
    """The :data:`REQUIRED_FOR_FLIGHT` keys that the file, the vehicle preset (the command line's,
    else the file's) and ``overrides`` leave unset; with the file's path and key lines."""
    p = resolve_config_path(path) if path is not None else None
    data, lines = _read_yaml(p) if p is not None else ({}, {})
    name = vehicle_preset or data.get("vehicle_preset")
    if name is not None:
        data = deep_merge(_preset_layer(name, "--vehicle-preset"), data)
        if vehicle_preset is not None:
            data = deep_merge(data, _preset_layer(vehicle_preset, "--vehicle-preset"))
    data = apply_overrides(data, overrides or [])
    for item in overrides or []:
        lines[".".join(parse_override(item)[0])] = 0
    missing = []
    for key in REQUIRED_FOR_FLIGHT:
        node: Any = data
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is None:
            missing.append(key)
    return missing, p, lines


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` onto ``base``, mapping by mapping; anything else in ``over`` replaces."""
    out = dict(base)
    for k, v in over.items():
        b = out.get(k)
        out[k] = deep_merge(b, v) if isinstance(b, dict) and isinstance(v, dict) else v
    return out


def _preset_layer(name: object, where: str) -> dict[str, Any]:
    from .presets import preset

    if not isinstance(name, str):
        raise ConfigError(f"{where}: vehicle_preset: expected a preset name (got {name!r})")
    try:
        return copy.deepcopy(preset(name))
    except ValueError as exc:
        raise ConfigError(f"{where}: vehicle_preset: {exc}") from exc


# Top-level sections a vehicle file (``--vehicle FILE``, written by ``companion identify`` or by
# hand) may set; ``identify`` holds the fit's provenance and quality and is not configuration.
VEHICLE_FILE_SECTIONS = ("vehicle", "plant", "thrust_model", "limits", "sim_vehicle")
VEHICLE_FILE_META = ("identify",)


def vehicle_file_layer(path: str | Path) -> dict[str, Any]:
    """The config layer of a vehicle file: its :data:`VEHICLE_FILE_SECTIONS` (``identify`` and
    other :data:`VEHICLE_FILE_META` keys dropped). ConfigError names the file and the key."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--vehicle {p}: no such file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"--vehicle {p}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"--vehicle {p}: expected a mapping of sections at the top level")
    out: dict[str, Any] = {}
    for k, v in data.items():
        if k in VEHICLE_FILE_META:
            continue
        if k not in VEHICLE_FILE_SECTIONS:
            raise ConfigError(
                f"--vehicle {p}: {k}: not a vehicle section (expected one of "
                f"{', '.join(VEHICLE_FILE_SECTIONS + VEHICLE_FILE_META)})"
            )
        if not isinstance(v, dict):
            raise ConfigError(f"--vehicle {p}: {k}: expected a mapping")
        out[k] = v
    return out


def load_config(
    path: str | Path | None,
    overrides: list[str] | None = None,
    vehicle_preset: str | None = None,
    vehicle_file: str | Path | None = None,
) -> Loaded:
    """Read, override and validate a config file (or the defaults when ``path`` is None).

    Layers, lowest first: defaults, the file's ``vehicle_preset``, the file, ``vehicle_preset``
    given here (the command line's ``--vehicle-preset``), ``vehicle_file`` (``--vehicle FILE``,
    :func:`vehicle_file_layer`), then ``overrides``.
    """
    p = resolve_config_path(path) if path is not None else None
    data, lines = _read_yaml(p) if p is not None else ({}, {})
    # Onto the full defaults, so that a partial nested section (in the file or a --set such as
    # mission.reference.climb_rate=0.1) changes only the keys it names: validated alone it would
    # rebuild that sub-model from its class defaults (mission.reference.kind -> 'hover').
    base = Config().model_dump()
    if data.get("vehicle_preset") is not None:
        line = lines.get("vehicle_preset")
        base = deep_merge(base, _preset_layer(data["vehicle_preset"], f"{p}:{line}"))
    data = deep_merge(base, data)
    if vehicle_preset is not None:
        data = deep_merge(data, _preset_layer(vehicle_preset, "--vehicle-preset"))
        data["vehicle_preset"] = vehicle_preset
    if vehicle_file is not None:
        data = deep_merge(data, vehicle_file_layer(vehicle_file))
    data = apply_overrides(data, overrides or [])
    for item in overrides or []:  # errors in overridden keys point at the command line
        lines[".".join(parse_override(item)[0])] = 0
    cfg = validate(data, p, lines)
    found = config_findings(cfg, p, lines)
    return Loaded(
        cfg,
        p,
        [f.text for f in found if f.kind == "warning"],
        [f.text for f in found if f.kind == "note"],
        [f.text for f in found if f.kind == "warning" and f.flight_only],
    )


def flown_config_path(log_path: str | Path) -> Path:
    """Where ``companion run`` records the config a flight log was flown with: ``LOG.config.yaml``
    next to the log (read by ``companion replay LOG``)."""
    p = Path(log_path)
    return p.with_name(p.name + ".config.yaml")


def write_flown_config(
    log_path: str | Path, cfg: Config, source: Path | None, flags: list[str]
) -> Path:
    """Write the resolved ``cfg`` (every key, file + preset + ``--set`` applied) as a config file
    next to the flight log, with where it came from (file, command-line ``flags``) in comments."""
    out = flown_config_path(log_path)
    head = [
        f"# The config {Path(log_path).name} was flown with, resolved: every key, with the vehicle",
        "# preset and the command line applied. Replay the flight with the same config:",
        f"#   companion replay {log_path}",
        f"# Source: {source if source is not None else '(defaults)'}",
        *(f"#   {f}" for f in flags),
    ]
    body = yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)
    out.write_text("\n".join(head) + "\n" + body)
    return out


__all__ = [
    "REQUIRED_FOR_FLIGHT",
    "missing_for_flight",
    "load_for_flight",
    "flown_config_path",
    "write_flown_config",
    "Config",
    "ConfigError",
    "Loaded",
    "load_config",
    "validate",
    "config_warnings",
    "config_findings",
    "Finding",
    "resolve_config_path",
    "apply_overrides",
    "deep_merge",
    "PACKAGE_CONFIGS",
]
