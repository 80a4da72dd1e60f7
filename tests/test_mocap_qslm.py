"""QSLM v1 parser and encoder (spec mocap.md 'Project format "QSLM" v1')."""

from __future__ import annotations

import math

import pytest
from mocap_packets import NAN, qslm_body, qslm_packet

from companion.mocap import BodyPose, MocapParseError, encode_qslm, parse_qslm
from companion.mocap.frames import FrameTransform


def reason(data: bytes) -> str:
    with pytest.raises(MocapParseError) as ei:
        parse_qslm(data)
    return ei.value.reason


def test_parses_two_bodies():
    data = qslm_packet(
        7,
        1_500_000,
        [
            qslm_body(1, (1.0, 2.0, -1.5), (1.0, 0.0, 0.0, 0.0), v=(0.1, 0.2, 0.3), err=0.001),
            qslm_body(2, (1.0, 2.0, -0.9), (0.0, 1.0, 0.0, 0.0), valid=False),
        ],
    )
    f = parse_qslm(data)
    assert f.seq == 7 and f.t_sender == pytest.approx(1.5)
    a, b = f.bodies
    assert a.body_id == 1 and a.valid and a.p == pytest.approx((1.0, 2.0, -1.5))
    assert a.vel == pytest.approx((0.1, 0.2, 0.3)) and a.error == pytest.approx(0.001)
    assert b.body_id == 2 and not b.valid and b.vel is None and b.error is None
    assert b.quat == pytest.approx((0.0, 1.0, 0.0, 0.0))


def test_empty_frame_and_seq_max():
    f = parse_qslm(qslm_packet(0xFFFFFFFF, 0, []))
    assert f.seq == 0xFFFFFFFF and f.bodies == []


def test_quaternion_is_normalised_and_slightly_off_accepted():
    q = (1.004, 0.0, 0.0, 0.0)
    f = parse_qslm(qslm_packet(1, 0, [qslm_body(1, q=q)]))
    assert math.isclose(sum(c * c for c in f.bodies[0].quat), 1.0, rel_tol=1e-12)


@pytest.mark.parametrize(
    "data, why",
    [
        (b"", "length"),
        (b"QSLM", "length"),
        (qslm_packet(1, 0, [qslm_body(1)])[:-1], "length"),
        (qslm_packet(1, 0, [qslm_body(1)]) + b"\0", "length"),
        (qslm_packet(1, 0, [qslm_body(1)], n=2), "length"),
        (qslm_packet(1, 0, [], n=65535), "length"),
        (qslm_packet(1, 0, [qslm_body(1)], magic=b"QSLN"), "magic"),
        (qslm_packet(1, 0, [qslm_body(1)], version=2), "version"),
        (qslm_packet(1, 0, [qslm_body(1)], frame=1), "frame"),
        (qslm_packet(1, 0, [qslm_body(1, p=(NAN, 0, 0))]), "nonfinite"),
        (qslm_packet(1, 0, [qslm_body(1, p=(0, math.inf, 0))]), "nonfinite"),
        (qslm_packet(1, 0, [qslm_body(1, q=(NAN, 0, 0, 0))]), "nonfinite"),
        (qslm_packet(1, 0, [qslm_body(1, q=(1.0, 0.2, 0, 0))]), "quaternion"),
        (qslm_packet(1, 0, [qslm_body(1, q=(0, 0, 0, 0))]), "quaternion"),
        (qslm_packet(1, 0, [qslm_body(1, v=(NAN, 0, 0))]), "nonfinite"),
        (qslm_packet(1, 0, [qslm_body(1, err=math.inf)]), "nonfinite"),
    ],
)
def test_rejections(data, why):
    assert reason(data) == why


def test_nan_velocity_allowed_when_flag_clear():
    f = parse_qslm(qslm_packet(1, 0, [qslm_body(1, flags=1)]))
    assert f.bodies[0].vel is None


def test_encoder_roundtrip_and_matches_builder():
    bodies = [
        BodyPose(1, "", True, (0.5, -0.25, -1.0), (1.0, 0.0, 0.0, 0.0), (0.5, 0.0, 0.0), 0.002),
        BodyPose(2, "", False, (0.5, -0.25, -0.4), (0.0, 0.0, 0.0, 1.0), None, None),
    ]
    data = encode_qslm(0x1_0000_0005, 42_000, bodies)
    ref = qslm_packet(
        5,
        42_000,
        [
            qslm_body(1, (0.5, -0.25, -1.0), (1, 0, 0, 0), v=(0.5, 0, 0), err=0.002),
            qslm_body(2, (0.5, -0.25, -0.4), (0, 0, 0, 1), valid=False),
        ],
    )
    assert data[:20] == ref[:20]
    f = parse_qslm(data)
    assert f.seq == 5 and f.t_sender == pytest.approx(0.042)
    assert f.bodies[0].vel == pytest.approx((0.5, 0.0, 0.0))
    assert f.bodies[1].vel is None and not f.bodies[1].valid
    assert parse_qslm(ref).bodies[0].p == f.bodies[0].p


def test_transform_is_applied_to_velocity_and_pose():
    data = qslm_packet(1, 0, [qslm_body(1, p=(1.0, 0.0, 0.0), v=(1.0, 0.0, 0.0))])
    f = parse_qslm(data, FrameTransform("ned", 90.0))
    assert f.bodies[0].p == pytest.approx((0.0, 1.0, 0.0), abs=1e-7)
    assert f.bodies[0].vel == pytest.approx((0.0, 1.0, 0.0), abs=1e-7)


def test_interop_with_simulated_vehicle_emitter():
    emitter = pytest.importorskip("companion.vehicle.emitter")
    data = emitter.encode_qslm(
        9,
        2_000_000,
        [
            emitter.BodySample(1, (0.1, 0.2, -1.0), (1.0, 0.0, 0.0, 0.0), v=(0.0, 0.5, 0.0)),
            emitter.BodySample(2, (0.1, 0.2, -0.4), (1.0, 0.0, 0.0, 0.0), valid=False),
        ],
    )
    f = parse_qslm(data)
    assert f.seq == 9 and f.t_sender == pytest.approx(2.0)
    assert f.bodies[0].vel == pytest.approx((0.0, 0.5, 0.0)) and not f.bodies[1].valid
