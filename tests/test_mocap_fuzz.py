"""Property tests: arbitrary bytes, truncations and bit flips never raise anything but
MocapParseError and never yield non-finite or non-unit values."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mocap_packets import (
    natnet_frame,
    natnet_modeldef,
    natnet_rigid_body,
    natnet_server_info,
    qslm_body,
    qslm_packet,
    vicon_object,
    vicon_packet,
)

from companion.mocap import MocapFrame, MocapParseError, NatNetParser, parse_qslm, parse_vicon
from companion.mocap.frames import FrameTransform

TF = FrameTransform("y-up", 12.0)
Z3 = (0.0, 0.0, 0.0)
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _natnet(ver):
    return NatNetParser(version=ver, transform=TF, fixed_version=True)


PARSERS = {
    "qslm": lambda d: parse_qslm(d, TF),
    "vicon": lambda d: parse_vicon(d, TF),
    "natnet30": _natnet((3, 0)),
    "natnet40": _natnet((4, 0)),
    "natnet41": _natnet((4, 1)),
    "natnet_auto": NatNetParser(transform=TF),
}

SEEDS = [
    qslm_packet(
        3, 10, [qslm_body(1, (1, 2, -1), v=(0.1, 0, 0), err=0.001), qslm_body(2, valid=False)]
    ),
    vicon_packet(
        9, [vicon_object("quad", (1, 2, 3), (0.1, 0.2, 0.3)), vicon_object("l", (0,) * 3, (0,) * 3)]
    ),
    natnet_frame((3, 0), 5, [natnet_rigid_body(1, (1, 2, 3))], unlabeled=[(0, 0, 0)], labeled=1),
    natnet_frame((4, 0), 5, [natnet_rigid_body(1, (1, 2, 3))], marker_sets=[("a", [(0, 0, 0)])]),
    natnet_frame((4, 1), 5, [natnet_rigid_body(1), natnet_rigid_body(2)], labeled=2),
    natnet_server_info((4, 1, 0, 0)),
    natnet_modeldef((4, 1), [("quad", 1)]),
    natnet_modeldef((3, 0), [("quad", 1)]),
]


def check(parser, data: bytes) -> None:
    try:
        out = parser(data)
    except MocapParseError as e:
        assert isinstance(e.reason, str) and e.reason
        return
    if out is None:
        return
    assert isinstance(out, MocapFrame)
    if out.t_sender is not None:
        assert math.isfinite(out.t_sender)
    for b in out.bodies:
        vals = [*b.p, *b.quat, *(b.vel or ()), *((b.error,) if b.error is not None else ())]
        assert all(math.isfinite(v) for v in vals), b
        assert abs(sum(c * c for c in b.quat) - 1.0) < 1e-9


@FUZZ
@given(st.sampled_from(sorted(PARSERS)), st.binary(max_size=600))
def test_random_bytes(name, data):
    check(PARSERS[name], data)


@FUZZ
@given(st.sampled_from(sorted(PARSERS)), st.sampled_from(range(len(SEEDS))), st.data())
def test_truncations_and_extensions(name, seed, data):
    raw = SEEDS[seed]
    cut = data.draw(st.integers(0, len(raw)))
    check(PARSERS[name], raw[:cut])
    check(PARSERS[name], raw + data.draw(st.binary(max_size=64)))


@FUZZ
@given(
    st.sampled_from(sorted(PARSERS)),
    st.sampled_from(range(len(SEEDS))),
    st.lists(st.integers(0, 10_000), min_size=1, max_size=8),
)
def test_bit_flips(name, seed, positions):
    raw = bytearray(SEEDS[seed])
    for pos in positions:
        bit = pos % 8
        raw[(pos // 8) % len(raw)] ^= 1 << bit
    check(PARSERS[name], bytes(raw))


def test_seeds_parse_cleanly():
    assert parse_qslm(SEEDS[0]).seq == 3
    assert parse_vicon(SEEDS[1]).seq == 9
    for seed, ver in ((SEEDS[2], (3, 0)), (SEEDS[3], (4, 0)), (SEEDS[4], (4, 1))):
        assert NatNetParser(version=ver, fixed_version=True)(seed).seq == 5
