"""The flight runtime of ``companion run``: mocap -> estimate -> controller -> set point -> safety
gate -> MAVLink, with a flight state machine and a per-cycle flight log.

Pure modules (no I/O): :mod:`.estimation`, :mod:`.supervisor`, :mod:`.statemachine`,
:mod:`.flightlog` (file writes only). The asyncio wiring is :mod:`.loop` (:class:`Runtime`).
"""

from .estimation import Estimate, Estimator, KinematicFilter3, cable_tension, thrust_dir_of
from .flightlog import COLUMNS, CycleRecord, FlightLog, summary_line
from .statemachine import FlightStateMachine, Inputs, Phase, Transition
from .supervisor import Health, SafeSetpoint, Supervisor, SupervisorEvent

__all__ = [
    "COLUMNS",
    "CycleRecord",
    "Estimate",
    "Estimator",
    "FlightLog",
    "FlightStateMachine",
    "Health",
    "Inputs",
    "KinematicFilter3",
    "Phase",
    "SafeSetpoint",
    "Supervisor",
    "SupervisorEvent",
    "Transition",
    "cable_tension",
    "summary_line",
    "thrust_dir_of",
]


def __getattr__(name: str) -> object:
    # The asyncio wiring pulls in the controller, pymavlink and the mocap receiver: import it only
    # when asked, so the pure modules stay cheap to import (tests, replay tools).
    if name in ("Runtime", "RunResult", "StartupError", "EXIT_OK", "EXIT_CONFIG", "EXIT_ABORT"):
        from . import loop

        return getattr(loop, name)
    raise AttributeError(name)
