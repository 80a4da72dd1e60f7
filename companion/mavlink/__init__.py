"""MAVLink to the autopilot: flight-mode tables, an asyncio pymavlink endpoint and the link."""

from __future__ import annotations

from .endpoint import MavEndpoint, SigningKeyError, load_signing_key
from .link import (
    ATTITUDE_TARGET_MASK,
    AttitudeSample,
    AutopilotStatus,
    CommandResult,
    LocalPosition,
    MavLink,
    ModeChange,
)
from .modes import (
    companion_mode,
    decode_custom_mode,
    encode_custom_mode,
    is_companion_mode,
    set_mode_params,
)

__all__ = [
    "ATTITUDE_TARGET_MASK",
    "AttitudeSample",
    "AutopilotStatus",
    "CommandResult",
    "LocalPosition",
    "MavEndpoint",
    "MavLink",
    "ModeChange",
    "SigningKeyError",
    "companion_mode",
    "decode_custom_mode",
    "encode_custom_mode",
    "is_companion_mode",
    "load_signing_key",
    "set_mode_params",
]
