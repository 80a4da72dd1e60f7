"""Flight-mode encoding of PX4 and ArduPilot Copter: HEARTBEAT ``custom_mode`` <-> mode names, and
the parameters of ``MAV_CMD_DO_SET_MODE`` (176) for each autopilot.

PX4 packs ``main_mode << 16 | sub_mode << 24`` into ``custom_mode``; ArduPilot Copter uses the plain
mode number. The app speaks a small vocabulary of names: ``"offboard"`` / ``"guided"`` (the
companion flies), ``"posctl"``, ``"hold"`` and ``"land"`` (the autopilot flies); other modes decode
to their native lower-case names so logs stay readable.
"""

from __future__ import annotations

from typing import Literal

Autopilot = Literal["px4", "ardupilot"]

# MAV_MODE_FLAG bits of HEARTBEAT.base_mode.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

# PX4 main modes (px4_custom_mode.h).
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
# PX4 AUTO sub modes.
PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

# name -> (main, sub)
PX4_MODES: dict[str, tuple[int, int]] = {
    "manual": (PX4_MAIN_MANUAL, 0),
    "altctl": (PX4_MAIN_ALTCTL, 0),
    "posctl": (PX4_MAIN_POSCTL, 0),
    "hold": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    "land": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
    "takeoff": (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF),
    "mission": (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION),
    "rtl": (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL),
    "acro": (PX4_MAIN_ACRO, 0),
    "offboard": (PX4_MAIN_OFFBOARD, 0),
    "stabilized": (PX4_MAIN_STABILIZED, 0),
}

# ArduPilot Copter mode numbers (mode.h).
ARDUPILOT_MODES: dict[str, int] = {
    "stabilize": 0,
    "acro": 1,
    "alt_hold": 2,
    "auto": 3,
    "guided": 4,
    "loiter": 5,
    "rtl": 6,
    "land": 9,
    "poshold": 16,
    "guided_nogps": 20,
}

# The app's generic names on ArduPilot: the closest Copter mode.
_ARDUPILOT_ALIASES: dict[str, str] = {
    "offboard": "guided",
    "posctl": "poshold",
    "hold": "loiter",
}
_PX4_ALIASES: dict[str, str] = {"guided": "offboard", "loiter": "hold", "poshold": "posctl"}

_ARDUPILOT_BY_NUMBER = {v: k for k, v in ARDUPILOT_MODES.items()}


def normalize_name(autopilot: Autopilot, name: str) -> str:
    """The autopilot's own name for an app-level mode name (``"offboard"`` -> ``"guided"`` ...)."""
    n = name.strip().lower()
    if autopilot == "px4":
        n = _PX4_ALIASES.get(n, n)
        if n not in PX4_MODES:
            raise ValueError(f"unknown PX4 mode {name!r} (known: {', '.join(PX4_MODES)})")
    else:
        n = _ARDUPILOT_ALIASES.get(n, n)
        if n not in ARDUPILOT_MODES:
            raise ValueError(
                f"unknown ArduPilot mode {name!r} (known: {', '.join(ARDUPILOT_MODES)})"
            )
    return n


def encode_custom_mode(autopilot: Autopilot, name: str) -> int:
    """HEARTBEAT ``custom_mode`` of a mode name."""
    n = normalize_name(autopilot, name)
    if autopilot == "px4":
        main, sub = PX4_MODES[n]
        return (main << 16) | (sub << 24)
    return ARDUPILOT_MODES[n]


def decode_custom_mode(autopilot: Autopilot, custom_mode: int) -> str:
    """Mode name of a HEARTBEAT ``custom_mode``; ``"unknown(<n>)"`` when not in the table."""
    if autopilot == "px4":
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        for name, (m, s) in PX4_MODES.items():
            # Only AUTO distinguishes sub modes; other main modes ignore whatever sub is set.
            if m == main and (s == sub or m != PX4_MAIN_AUTO):
                return name
        return f"unknown({custom_mode})"
    return _ARDUPILOT_BY_NUMBER.get(custom_mode, f"unknown({custom_mode})")


def is_companion_mode(autopilot: Autopilot, name: str) -> bool:
    """True when ``name`` is the mode in which the autopilot follows the companion's set points."""
    if autopilot == "px4":
        return name == "offboard"
    return name in ("guided", "guided_nogps")


def companion_mode(autopilot: Autopilot) -> str:
    """Name of the mode the companion flies in: ``"offboard"`` (PX4) or ``"guided"`` (ArduPilot)."""
    return "offboard" if autopilot == "px4" else "guided"


def set_mode_params(autopilot: Autopilot, name: str, armed: bool) -> tuple[float, float, float]:
    """(param1, param2, param3) of ``COMMAND_LONG MAV_CMD_DO_SET_MODE``.

    PX4: p1 = base mode (custom-mode flag, plus the armed flag when armed), p2 = main, p3 = sub.
    ArduPilot: p1 = custom-mode flag, p2 = mode number.
    """
    n = normalize_name(autopilot, name)
    if autopilot == "px4":
        main, sub = PX4_MODES[n]
        p1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return float(p1), float(main), float(sub)
    return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(ARDUPILOT_MODES[n]), 0.0


def mode_from_set_mode_params(autopilot: Autopilot, p1: float, p2: float, p3: float) -> str | None:
    """Mode name of DO_SET_MODE params (inverse of :func:`set_mode_params`); None if unknown."""
    if not int(p1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    if autopilot == "px4":
        cm = (int(p2) << 16) | (int(p3) << 24)
    else:
        cm = int(p2)
    name = decode_custom_mode(autopilot, cm)
    return None if name.startswith("unknown") else name


def autopilot_id(autopilot: Autopilot) -> int:
    """MAV_AUTOPILOT value of a personality."""
    return MAV_AUTOPILOT_PX4 if autopilot == "px4" else MAV_AUTOPILOT_ARDUPILOTMEGA


def autopilot_from_id(mav_autopilot: int) -> Autopilot | None:
    if mav_autopilot == MAV_AUTOPILOT_PX4:
        return "px4"
    if mav_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    return None
