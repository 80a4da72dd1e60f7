"""YAML configuration: typed sections, strict validation, precise errors, ``--set`` overrides.

Errors name the file, the line and the dotted key path, and say what was expected. Unknown keys
are errors. Warnings (e.g. gains outside the proof's sufficient conditions) never reject a file.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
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
    for cand in (PACKAGE_CONFIGS / p.name, PACKAGE_CONFIGS / f"{p.name}.yaml"):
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


def _locate(key: str, path: Path | None, lines: dict[str, int] | None) -> str:
    """``file:line: key`` for a warning, like the errors: the line of the key, or of its nearest
    parent that the file sets; ``(default)`` when the value does not come from the file."""
    where = str(path) if path is not None else "<config>"
    parts = key.split(".")
    for i in range(len(parts), 0, -1):
        line = (lines or {}).get(".".join(parts[:i]))
        if line is None:
            continue
        if line == 0:
            return f"--set: {key}"
        return f"{where}:{line}: {key}" + ("" if i == len(parts) else " (default)")
    return f"{where}: {key} (default)"


@dataclass(frozen=True)
class Finding:
    """One ``file:line: key: what and why``; ``kind`` "note" for a deliberate setting's known
    property (not a mistake), ``flight_only`` when it matters for ``companion run`` only."""

    text: str
    kind: str = "warning"
    flight_only: bool = False


def config_warnings(
    cfg: Config, path: Path | None = None, lines: dict[str, int] | None = None
) -> list[str]:
    """The warnings of :func:`config_findings` (notes left out), as text."""
    return [f.text for f in config_findings(cfg, path, lines) if f.kind == "warning"]


def config_findings(
    cfg: Config, path: Path | None = None, lines: dict[str, int] | None = None
) -> list[Finding]:
    """Sensible-but-not-fatal findings, each ``file:line: key: what and why``.

    Checks: the proof's sufficient gain conditions, thrust limits against the configured mass,
    the thrust model against the mass, tilt limits against the supervisor and the thrust budget,
    control and forwarding rates against the mocap rate, the autopilot's estimator rules, and the
    supervisor's divergence limits against the mission.
    """
    out: list[Finding] = []

    def warn(key: str, msg: str, kind: str = "warning", flight_only: bool = False) -> None:
        out.append(Finding(f"{_locate(key, path, lines)}: {msg}", kind, flight_only))

    g = cfg.controller.gains
    conds = {
        "k_p": (g.k_p, 0.5),
        "k_v": (g.k_v, 2.0),
        "k_q": (g.k_q, 2.0),
        "k_omega": (g.k_omega, 1.5),
    }
    if cfg.controller.type != "quad":
        for name, (val, bound) in conds.items():
            if val <= bound:
                warn(
                    f"controller.gains.{name}",
                    f"{val} misses the proof's sufficient condition {name} > {bound} "
                    "(Theorem 1); the loop may still be stable",
                    kind="note",  # the paper's own gains do: a fact, not a mistake
                )
        if g.k_fgamma > 30:
            warn(
                "controller.gains.k_fgamma",
                f"{g.k_fgamma} > 30 interacts with the attitude lag and oscillates in simulation",
            )

    v, lim, tm = cfg.vehicle, cfg.limits, cfg.thrust_model
    weight = (v.quad_mass + v.load_mass) * v.gravity
    if lim.thrust_max <= weight:
        warn(
            "limits.thrust_max",
            f"{lim.thrust_max} N cannot lift the configured mass ({weight:.2f} N = "
            "(vehicle.quad_mass + vehicle.load_mass) g)",
        )
    elif lim.thrust_max < 1.2 * weight:
        warn(
            "limits.thrust_max",
            f"{lim.thrust_max} N leaves less than 20 % above the weight ({weight:.2f} N): "
            "no authority left to climb or to reject a gust",
        )
    if lim.thrust_min >= weight:
        warn(
            "limits.thrust_min",
            f"{lim.thrust_min} N is not below the weight ({weight:.2f} N): the vehicle cannot "
            "descend or hover",
        )
    # Thrust model: the hover point must be the weight, or every set point is off by the ratio.
    if tm.hover_thrust is not None and abs(tm.hover_thrust - weight) > 0.1 * weight:
        warn(
            "thrust_model.hover_thrust",
            f"{tm.hover_thrust} N differs from the configured weight {weight:.2f} N by "
            f"{100 * (tm.hover_thrust / weight - 1):+.0f} %: the throttle at hover would not be "
            "thrust_model.hover_throttle",
            # Set by a vehicle preset it is that vehicle's throttle map point on purpose
            # (ArduPilot's thrust-linearised throttle), not a mistake in this file.
            kind="warning" if "thrust_model.hover_thrust" in (lines or {}) else "note",
        )
    hover_n = tm.hover_thrust or weight
    # hover_throttle None: taken from the autopilot at start, so only the throttle range is known.
    hov = tm.hover_throttle
    top: float | None = None
    if tm.kind == "quadratic":
        if hov is not None:
            at_hover = tm.max_thrust * hov**2
            if abs(at_hover - weight) > 0.15 * weight:
                warn(
                    "thrust_model.max_thrust",
                    f"{tm.max_thrust} N x hover_throttle^2 ({hov}) = {at_hover:.2f} N, not the "
                    f"weight {weight:.2f} N: the quadratic model is inconsistent with the mass",
                )
        top = tm.max_thrust * tm.throttle_max**2
    elif hov is not None:
        top = tm.throttle_max / hov * hover_n
    if hov is not None and not tm.throttle_min < hov < tm.throttle_max:
        warn(
            "thrust_model.hover_throttle",
            f"{hov} is outside [throttle_min {tm.throttle_min}, throttle_max "
            f"{tm.throttle_max}]: hover thrust cannot be commanded",
        )
    if top is not None and top < 0.98 * lim.thrust_max:
        warn(
            "limits.thrust_max",
            f"{lim.thrust_max} N cannot be reached: thrust_model.throttle_max {tm.throttle_max} "
            f"maps to {top:.2f} N, so thrust above that is clipped silently",
        )
    # Telemetry: without a measured attitude companion run refuses to engage.
    ml = cfg.mavlink
    att_rate = ml.message_rates.get("ATTITUDE_QUATERNION")
    if att_rate is None and ml.autopilot == "ardupilot":
        warn(
            "mavlink.message_rates",
            "does not request ATTITUDE_QUATERNION: ArduPilot streams it only when asked "
            "(MAV_CMD_SET_MESSAGE_INTERVAL), so companion run will refuse to engage",
            flight_only=True,
        )
    elif att_rate is not None and att_rate < ml.attitude_min_rate_hz:
        warn(
            "mavlink.message_rates.ATTITUDE_QUATERNION",
            f"{att_rate:g} Hz is below mavlink.attitude_min_rate_hz ({ml.attitude_min_rate_hz:g}"
            " Hz): companion run will refuse to engage",
            flight_only=True,
        )
    # Tilt: beyond the abort threshold a legal command would abort the flight itself.
    sup = cfg.supervisor
    if lim.tilt_max_deg >= sup.tilt_abort_deg:
        warn(
            "limits.tilt_max_deg",
            f"{lim.tilt_max_deg} deg is not below supervisor.tilt_abort_deg "
            f"({sup.tilt_abort_deg} deg): a saturated command would trigger an abort",
            flight_only=True,
        )
    cos_t = math.cos(math.radians(lim.tilt_max_deg))
    if lim.thrust_max * cos_t < weight < lim.thrust_max:
        warn(
            "limits.tilt_max_deg",
            f"{lim.tilt_max_deg} deg: at full tilt thrust_max gives {lim.thrust_max * cos_t:.2f} N "
            f"upwards, less than the weight {weight:.2f} N (the saturation keeps altitude and "
            "gives up tilt first)",
        )

    # Rates: a clock-triggered loop faster than the mocap reuses frames (and the controller then
    # integrates the same measurement several times).
    mc, rt = cfg.mocap, cfg.runtime
    if rt.trigger == "clock" and rt.rate_hz > mc.expected_rate_hz * 1.01:
        warn(
            "runtime.rate_hz",
            f"{rt.rate_hz:g} Hz is above mocap.expected_rate_hz ({mc.expected_rate_hz:g} Hz): "
            f"{rt.rate_hz / mc.expected_rate_hz:.1f} cycles per frame, cycles will reuse frames "
            "(use runtime.trigger: mocap or a lower rate)",
            flight_only=True,
        )
    if sup.mocap_hold_s < 2.0 / mc.expected_rate_hz:
        warn(
            "supervisor.mocap_hold_s",
            f"{sup.mocap_hold_s} s is under two mocap periods at {mc.expected_rate_hz:g} Hz: "
            "every late frame puts the supervisor into hold",
            flight_only=True,
        )
    # Divergence checks against the mission itself: a planned climb at the vertical speed limit
    # would hand back on its own.
    ref, vz = cfg.mission.reference, sup.vz_max_m_s
    if ref.kind == "circle" and ref.climb_rate != 0.0:
        for body in ("vehicle", "load"):
            lim = getattr(vz, body)
            if lim is not None and abs(ref.climb_rate) >= 0.8 * lim:
                warn(
                    f"supervisor.vz_max_m_s.{body}",
                    f"{lim} m/s is within 20 % of the mission's climb rate ({ref.climb_rate} "
                    "m/s): the flight itself would trip the vertical speed check",
                    flight_only=True,
                )
    if sup.saturation_fraction is not None and not cfg.limits.saturate:
        warn(
            "supervisor.saturation_fraction",
            "limits.saturate is false: the controller reports no saturation, only the set-point "
            "gate's clamp counts",
            flight_only=True,
        )
    fw = cfg.forward
    if fw.enabled:
        if fw.rate_hz > mc.expected_rate_hz * 1.01:
            warn(
                "forward.rate_hz",
                f"{fw.rate_hz:g} Hz is above mocap.expected_rate_hz ({mc.expected_rate_hz:g} Hz): "
                "poses are forwarded once per new frame, so the rate will be the mocap rate",
                flight_only=True,
            )
        if cfg.mavlink.autopilot == "px4" and not 30.0 <= fw.rate_hz <= 50.0:
            warn(
                "forward.rate_hz",
                f"{fw.rate_hz:g} Hz: PX4 EKF2 expects external vision at 30-50 Hz",
                flight_only=True,
            )
        if (
            cfg.mavlink.autopilot == "ardupilot"
            and fw.message == "odometry"
            and fw.frame == "local_ned"
        ):
            warn(
                "forward.frame",
                "ArduPilot takes ODOMETRY only with frame LOCAL_FRD / child BODY_FRD: "
                "local_frd will be sent instead of local_ned",
                flight_only=True,
            )
        if rt.dry_run:
            warn(
                "forward.enabled",
                "true, but runtime.dry_run opens no MAVLink: nothing is sent",
                flight_only=True,
            )
    return out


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
