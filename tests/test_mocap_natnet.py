"""NatNet 3.0-4.x parsing (spec mocap.md "OptiTrack NatNet 3.0-4.x (rigid bodies)")."""

from __future__ import annotations

import math
import struct

import pytest
from mocap_packets import (
    natnet_command,
    natnet_frame,
    natnet_modeldef,
    natnet_rigid_body,
    natnet_server_info,
)

from companion.mocap import MocapParseError, NatNetParser
from companion.mocap.frames import FrameTransform
from companion.mocap.natnet import parse_version

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]
S = math.sqrt(0.5)


def busy_frame(ver, frame_no=100, precision=None, **kw):
    """A frame with every section populated so the parser must walk all of them."""
    rbs = [
        natnet_rigid_body(1, (0.5, 1.2, -0.25), (0.0, S, 0.0, S)),  # 90 deg about Y-up
        natnet_rigid_body(2, (0.5, 0.6, -0.25), (0.0, 0.0, 0.0, 1.0), valid=False),
    ]
    return natnet_frame(
        ver,
        frame_no,
        rbs,
        marker_sets=[("vehicle", [(0.1, 0.2, 0.3)] * 3), ("all", [(0.0, 0.0, 0.0)])],
        unlabeled=[(1.0, 1.0, 1.0)] * 2,
        skeletons=[(7, [natnet_rigid_body(70, (0, 0, 0))])],
        assets_raw=(1, struct.pack("<ii", 9, 0) + b"\0" * 10),
        labeled=3,
        force_plates=[(1, [[1.0, 2.0], [3.0]])],
        devices=[(2, [[0.5]])],
        precision=precision,
        **kw,
    )


def parse(data, ver, axes="y-up"):
    return NatNetParser(version=ver, transform=FrameTransform(axes), fixed_version=True)(data)


@pytest.mark.parametrize("ver", VERSIONS)
def test_rigid_bodies_all_versions(ver):
    f = parse(busy_frame(ver), ver)
    assert f.seq == 100 and f.t_sender == pytest.approx(12.5)
    a, b = f.bodies
    assert a.body_id == 1 and a.valid and not b.valid
    # Y-up (x, y, z) -> NED (x, z, -y): 1.2 m above the floor is z_ned = -1.2.
    assert a.p == pytest.approx((0.5, -0.25, -1.2), abs=1e-6)
    # qx,qy,qz,qw order; +90 deg about up (CCW from above) is NED yaw -90 deg.
    assert a.quat == pytest.approx((S, 0.0, 0.0, -S), abs=1e-6)
    assert a.error == pytest.approx(0.001)


def test_4_0_with_and_without_precision_timestamp():
    for precision in (False, True):
        assert len(parse(busy_frame((4, 0), precision=precision), (4, 0)).bodies) == 2


@pytest.mark.parametrize("ver", VERSIONS)
def test_truncations_rejected(ver):
    data = busy_frame(ver)
    for cut in range(4, len(data)):
        d = data[:cut]
        d = struct.pack("<HH", 7, len(d) - 4) + d[4:]  # consistent header, short payload
        with pytest.raises(MocapParseError) as ei:
            parse(d, ver)
        assert ei.value.reason in {"truncated", "count", "length", "version"}


@pytest.mark.parametrize("ver", VERSIONS)
def test_oversized_rejected(ver):
    data = busy_frame(ver) + b"\0" * 12
    data = struct.pack("<HH", 7, len(data) - 4) + data[4:]
    with pytest.raises(MocapParseError) as ei:
        parse(data, ver)
    assert ei.value.reason == "length"


def test_header_length_mismatch():
    with pytest.raises(MocapParseError) as ei:
        parse(busy_frame((4, 1), header_len_delta=1), (4, 1))
    assert ei.value.reason == "length"


def test_huge_count_is_a_parse_error():
    payload = struct.pack("<i", 1) + struct.pack("<i", 0) + struct.pack("<i", 0)  # markers
    payload += struct.pack("<i", 0x7FFFFFFF)  # rigid bodies
    with pytest.raises(MocapParseError) as ei:
        parse(natnet_command(7, payload), (4, 0))
    assert ei.value.reason == "count"
    negative = struct.pack("<ii", 1, -5)
    with pytest.raises(MocapParseError):
        parse(natnet_command(7, negative), (3, 0))


@pytest.mark.parametrize(
    "sent, parsed", [((3, 0), (4, 1)), ((4, 1), (3, 0)), ((4, 1), (4, 0)), ((4, 0), (4, 1))]
)
def test_version_mismatch_rejected(sent, parsed):
    with pytest.raises(MocapParseError):
        parse(busy_frame(sent), parsed)


def test_4_1_rigid_body_size_disagreement_is_version_error():
    data = natnet_frame((4, 1), 1, [natnet_rigid_body(1)], rb_size_override=40)
    with pytest.raises(MocapParseError) as ei:
        parse(data, (4, 1))
    assert ei.value.reason in {"version", "truncated"}


def test_nonfinite_and_bad_quaternion():
    nan = float("nan")
    with pytest.raises(MocapParseError) as ei:
        parse(natnet_frame((4, 1), 1, [natnet_rigid_body(1, (nan, 0, 0))]), (4, 1))
    assert ei.value.reason == "nonfinite"
    with pytest.raises(MocapParseError) as ei:
        parse(natnet_frame((4, 1), 1, [natnet_rigid_body(1, q_xyzw=(0, 0, 0, 0.5))]), (4, 1))
    assert ei.value.reason == "quaternion"
    # Untracked bodies arrive zero-filled: kept as invalid with an identity attitude.
    f = parse(
        natnet_frame((4, 1), 1, [natnet_rigid_body(1, q_xyzw=(0, 0, 0, 0), valid=False)]), (4, 1)
    )
    assert not f.bodies[0].valid and f.bodies[0].quat == (1.0, 0.0, 0.0, 0.0)


def test_server_info_sets_version_and_frames_need_it():
    p = NatNetParser()
    with pytest.raises(MocapParseError) as ei:
        p(busy_frame((4, 1)))
    assert ei.value.reason == "noversion"
    assert p(natnet_server_info((4, 1, 0, 0))) is None
    assert p.version == (4, 1) and p.server is not None and p.server.app_name == "Motive"
    assert len(p(busy_frame((4, 1))).bodies) == 2


def test_configured_version_wins_over_server_info():
    p = NatNetParser(version=(3, 0), fixed_version=True)
    p(natnet_server_info((4, 1, 0, 0)))
    assert p.version == (3, 0)


def test_unsupported_server_version():
    with pytest.raises(MocapParseError) as ei:
        NatNetParser()(natnet_server_info((2, 10, 0, 0)))
    assert ei.value.reason == "version"


@pytest.mark.parametrize("ver", VERSIONS)
def test_model_def_names(ver):
    p = NatNetParser(version=ver, fixed_version=True)
    assert p(natnet_modeldef(ver, [("quad", 1), ("load", 2)])) is None
    f = p(busy_frame(ver))
    assert [b.name for b in f.bodies] == ["quad", "load"]


def test_unknown_message_and_short_packets():
    with pytest.raises(MocapParseError) as ei:
        NatNetParser(version=(4, 1))(natnet_command(77))
    assert ei.value.reason == "msgid"
    with pytest.raises(MocapParseError) as ei:
        NatNetParser(version=(4, 1))(b"\x07")
    assert ei.value.reason == "length"
    assert NatNetParser(version=(4, 1))(natnet_command(10)) is None


def test_parse_version():
    assert parse_version("4.1") == (4, 1) and parse_version("3.0.0.0") == (3, 0)
    for bad in ("2.10", "5.0", "x", ""):
        with pytest.raises(ValueError):
            parse_version(bad)
