"""Simulated MAVLink vehicle (PX4 or ArduPilot personality) with a mocap emitter."""

from __future__ import annotations

from .emitter import BodySample, MocapEmitter, encode_qslm
from .hold import PositionHold
from .sim_vehicle import SimVehicle

__all__ = ["BodySample", "MocapEmitter", "PositionHold", "SimVehicle", "encode_qslm"]
