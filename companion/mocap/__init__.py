"""Motion-capture input (spec ``mocap.md``): wire-format parsers (QSLM v1, NatNet 3.0-4.x, Vicon
Tracker UDP), the axis conversion to NED/FRD and the asyncio UDP receiver."""

from .base import BodyPose, MocapFrame, MocapParseError, Parser
from .frames import FrameTransform, euler_xyz_to_quat, to_ned_position, to_ned_quaternion
from .natnet import NatNetParser, ServerInfo, parse_frame_of_data, parse_server_info
from .qslm import encode_qslm, parse_qslm
from .receiver import (
    FORMATS,
    MocapReceiver,
    ParserFactory,
    ReceiverStats,
    TrackedFrame,
    parse_hostport,
)
from .vicon import parse_vicon

__all__ = [
    "FORMATS",
    "BodyPose",
    "FrameTransform",
    "MocapFrame",
    "MocapParseError",
    "MocapReceiver",
    "NatNetParser",
    "Parser",
    "ParserFactory",
    "ReceiverStats",
    "ServerInfo",
    "TrackedFrame",
    "encode_qslm",
    "euler_xyz_to_quat",
    "parse_frame_of_data",
    "parse_hostport",
    "parse_qslm",
    "parse_server_info",
    "parse_vicon",
    "to_ned_position",
    "to_ned_quaternion",
]
