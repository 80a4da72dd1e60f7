"""Hostile input on the companion's MAVLink receive path (MavEndpoint.feed -> MavLink handlers).

Real MAVLink 2 bytes from a test-side pymavlink encoder, fed datagram by datagram into a link that
is really open on 127.0.0.1 (so the parser is the one ``MavEndpoint.open`` configures). Properties:

* nothing raises, whatever the bytes;
* nothing invalid is stored as usable state (``link.attitude`` finite and unit, ``link.position``
  finite, parameters finite, mode/liveness only from the target autopilot);
* every datagram is accounted for: parsed, or counted by the endpoint (``bad_packets``,
  ``truncated``, ``unknown_ids``, ``signing_rejections``) or the link (``rejected`` by reason);
* a bad datagram never costs the next good one.

Bounded: hypothesis with ``max_examples`` <= 200 and no deadline; the whole file runs in seconds.
"""

from __future__ import annotations

import asyncio
import hashlib
import math
import random
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav2

from companion.config.runtime import MavlinkConfig
from companion.mavlink import MavLink

PROPS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
OFFBOARD = 6 << 16
POSCTL = 3 << 16
KEY = hashlib.sha256(b"hostile-test-key").digest()
SIGN_EPOCH = 1420070400


# -- helpers -------------------------------------------------------------------------------------
class OpenLink:
    """A MavLink opened (udpin on an ephemeral 127.0.0.1 port) in its own event loop; bytes are
    fed synchronously with :meth:`feed`, exactly as the reader callback does per datagram."""

    def __init__(self, link: MavLink, loop: asyncio.AbstractEventLoop) -> None:
        self.link, self.loop = link, loop
        self.ep = link.endpoint

    def feed(self, data: bytes) -> None:
        self.ep.feed(data)

    def accounted(self) -> int:
        """Everything the receive path has counted so far (parsed or rejected)."""
        s = self.ep
        return (
            sum(s.received.values())
            + s.bad_packets
            + s.unknown_ids
            + sum(self.link.rejected.values())
        )


@contextmanager
def open_link(key_file: Path | None = None, **cfg: Any) -> Iterator[OpenLink]:
    loop = asyncio.new_event_loop()
    mc = MavlinkConfig(
        url="udpin:127.0.0.1:0",
        signing_key_file=str(key_file) if key_file is not None else None,
        **cfg,
    )
    link = MavLink(mc)
    loop.run_until_complete(link.start())
    try:
        yield OpenLink(link, loop)
    finally:
        link.close()
        loop.run_until_complete(asyncio.sleep(0))
        loop.close()


def sender(sysid: int = 1, compid: int = 1, key: bytes | None = None, ts: int | None = None) -> Any:
    """A test-side pymavlink encoder (no connection: ``msg.pack(mav)`` gives the frame bytes)."""
    m = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = 3
        m.signing.timestamp = ts if ts is not None else int((time.time() - SIGN_EPOCH) * 100_000)
    return m


def frame(m: Any, msg: Any) -> bytes:
    return bytes(msg.pack(m))


AP = sender()


def hb(cm: int = OFFBOARD, m: Any = AP, autopilot: int = 12, base: int = 129) -> bytes:
    return frame(m, m.heartbeat_encode(2, autopilot, base, cm, 4))


def att(q: tuple[float, ...], rates: tuple[float, ...] = (0.0, 0.0, 0.0), m: Any = AP) -> bytes:
    return frame(m, m.attitude_quaternion_encode(1234, *q, *rates))


def lpos(p: tuple[float, ...], v: tuple[float, ...] = (0.0, 0.0, 0.0), m: Any = AP) -> bytes:
    return frame(m, m.local_position_ned_encode(1234, *p, *v))


def valid_frames() -> list[bytes]:
    return [
        hb(),
        att((1.0, 0.0, 0.0, 0.0)),
        att((0.9238795, 0.3826834, 0.0, 0.0), (0.1, -0.2, 0.3)),
        lpos((1.0, 2.0, -1.5), (0.1, 0.0, 0.0)),
        frame(AP, AP.command_ack_encode(176, 0)),
        frame(AP, AP.extended_sys_state_encode(0, 2)),
        frame(AP, AP.statustext_encode(4, b"hostile")),
        frame(AP, AP.param_value_encode(b"GUID_OPTIONS", 8.0, 6, 1, 0)),
        frame(AP, AP.timesync_encode(0, 42)),
    ]


VALID = valid_frames()


def assert_state_usable(ol: OpenLink) -> None:
    """Whatever the link holds as state is finite and, for the attitude, unit length."""
    link = ol.link
    a = link.attitude
    if a is not None:
        assert all(math.isfinite(c) for c in (*a.q, *a.rates)), a
        assert abs(math.sqrt(sum(c * c for c in a.q)) - 1.0) < 1e-9, a
    p = link.position
    if p is not None:
        assert all(math.isfinite(c) for c in (*p.p, *p.v)), p
    assert all(math.isfinite(v) for v in link.params.values()), link.params


def assert_next_good_frame_parses(ol: OpenLink) -> None:
    before = ol.ep.received["HEARTBEAT"]
    t_before = ol.link.status.t_heartbeat
    ol.feed(hb())
    assert ol.ep.received["HEARTBEAT"] == before + 1
    assert ol.link.status.t_heartbeat is not None and ol.link.status.t_heartbeat != t_before


# -- random bytes, truncations, bit flips --------------------------------------------------------
@PROPS
@given(data=st.binary(min_size=1, max_size=600))
def test_random_bytes_never_crash_are_counted_and_cost_no_good_frame(data: bytes) -> None:
    with open_link() as ol:
        n0 = ol.accounted()
        ol.feed(data)
        assert ol.accounted() > n0, ol.ep.stats()  # every datagram leaves a trace
        assert_state_usable(ol)
        assert_next_good_frame_parses(ol)
        assert len(ol.ep.received) <= 40  # no key per garbage message id


@PROPS
@given(
    prefix=st.binary(max_size=40),
    which=st.integers(0, len(VALID) - 1),
    mark=st.sampled_from([b"\xfd", b"\xfe"]),
)
def test_garbage_around_valid_frames_in_one_datagram(prefix: bytes, which: int, mark: bytes):
    """Junk (or a stray start marker) before a valid frame in the same datagram."""
    with open_link() as ol:
        ol.feed(prefix + mark + prefix[:5] + VALID[which])
        assert_state_usable(ol)
        assert_next_good_frame_parses(ol)


def test_every_truncation_of_every_frame_is_counted_and_harmless() -> None:
    with open_link() as ol:
        for f in VALID:
            for cut in range(1, len(f)):
                ol.ep.received.clear()
                tr0, bad0 = ol.ep.truncated, ol.ep.bad_packets
                ol.feed(f[:cut])
                assert not ol.ep.received, (f[:cut], ol.ep.received)  # nothing half-parsed
                assert ol.ep.bad_packets == bad0 + 1 and ol.ep.truncated == tr0 + 1
                # The next datagram is whole: it must parse (the partial frame was dropped).
                ol.feed(f)
                assert sum(ol.ep.received.values()) == 1, (cut, ol.ep.received)
        assert_state_usable(ol)


@PROPS
@given(which=st.integers(0, len(VALID) - 1), bit=st.integers(0, 10_000))
def test_single_bit_flips_never_become_state(which: int, bit: int) -> None:
    f = bytearray(VALID[which])
    i = bit % (len(f) * 8)
    f[i // 8] ^= 1 << (i % 8)
    with open_link() as ol:
        n0 = ol.accounted()
        ol.feed(bytes(f))
        # CRC-16 catches any single-bit error of a known message; a flip in the message id that
        # leaves the dialect is counted as unknown; one in the length is truncated or bad.
        assert not ol.ep.received, (i, ol.ep.received)
        assert ol.accounted() > n0
        assert ol.link.attitude is None and ol.link.position is None
        assert ol.link.status.t_heartbeat is None
        assert_next_good_frame_parses(ol)


def test_seeded_flood_of_mangled_frames_counts_every_datagram() -> None:
    """2000 datagrams, each a valid frame, a truncation, a multi-bit corruption or random bytes:
    the valid ones are all parsed, the rest all counted; the state stays usable throughout."""
    rng = random.Random(20240613)
    with open_link() as ol:
        good = 0
        for _ in range(2000):
            f = bytearray(rng.choice(VALID))
            kind = rng.randrange(4)
            if kind == 0:
                good += 1
            elif kind == 1:
                f = f[: rng.randrange(1, len(f))]
            elif kind == 2:
                for _ in range(rng.randrange(1, 6)):
                    f[rng.randrange(len(f))] = rng.randrange(256)
            else:
                f = bytearray(rng.randbytes(rng.randrange(1, 300)))
            n0 = ol.accounted()
            ol.feed(bytes(f))
            assert ol.accounted() > n0
        assert_state_usable(ol)
        parsed = sum(ol.ep.received.values())
        # Corruption can (rarely) hit only bytes that do not matter, e.g. a random byte equal to
        # the one it replaced: those are valid frames too. Everything valid was parsed.
        assert parsed >= good
        s = ol.ep.stats()
        print(f"\nflood: {good} valid sent, {parsed} parsed, {s}")


# -- valid frames, hostile numbers -----------------------------------------------------------------
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=32)


@PROPS
@given(q=st.tuples(FLOATS, FLOATS, FLOATS, FLOATS), rates=st.tuples(FLOATS, FLOATS, FLOATS))
def test_attitude_with_any_numbers_is_stored_only_when_finite_and_unit(q, rates) -> None:
    with open_link() as ol:
        ol.feed(att(q, rates))
        # What the link decodes is float32: judge on the decoded values.
        ok = all(math.isfinite(c) for c in (*q, *rates))
        n = math.sqrt(sum(c * c for c in q)) if ok else math.nan
        ok = ok and abs(n - 1.0) <= 0.01
        assert_state_usable(ol)
        if ok:
            assert ol.link.attitude is not None
        else:
            assert ol.link.attitude is None
            assert sum(ol.link.rejected.values()) == 1, ol.link.rejected


def test_nan_attitude_keeps_the_last_good_sample_which_then_goes_stale() -> None:
    with open_link() as ol:
        ol.feed(att((1.0, 0.0, 0.0, 0.0)))
        good = ol.link.attitude
        assert good is not None
        for bad in [(math.nan, 0, 0, 0), (math.inf, 0, 0, 0), (2.0, 0, 0, 0), (0, 0, 0, 0)]:
            ol.feed(att(bad))
        ol.feed(att((1.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0)))
        assert ol.link.attitude is good  # same object, same (old) receive time
        assert ol.link.rejected == {"attitude_nonfinite": 3, "attitude_norm": 2}
        assert ol.link.stats()["rejected_total"] == 5


@PROPS
@given(p=st.tuples(FLOATS, FLOATS, FLOATS), v=st.tuples(FLOATS, FLOATS, FLOATS))
def test_local_position_with_any_numbers(p, v) -> None:
    with open_link() as ol:
        ol.feed(lpos(p, v))
        assert_state_usable(ol)
        finite = all(math.isfinite(c) for c in (*p, *v))
        assert (ol.link.position is not None) == finite
        assert ol.link.rejected.get("position_nonfinite", 0) == (0 if finite else 1)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_nonfinite_param_value_is_not_an_answer(value: float) -> None:
    """A NaN GUID_OPTIONS must read as 'no answer' (None), not crash the preflight's int()."""
    with open_link(autopilot="ardupilot") as ol:

        async def read() -> float | None:
            task = asyncio.ensure_future(ol.link.read_param("GUID_OPTIONS", timeout=0.3))
            await asyncio.sleep(0.01)
            ol.feed(frame(AP, AP.param_value_encode(b"GUID_OPTIONS", value, 6, 1, 0)))
            return await task

        assert ol.loop.run_until_complete(read()) is None
        assert "GUID_OPTIONS" not in ol.link.params
        assert ol.link.rejected["param_nonfinite"] == 1


@PROPS
@given(
    cm=st.integers(0, 0xFFFFFFFF),
    base=st.integers(0, 255),
    autopilot=st.sampled_from([12, 3, 0, 8, 99]),
    mav_type=st.integers(0, 255),
    which=st.sampled_from(["px4", "ardupilot"]),
)
def test_heartbeat_with_odd_modes(cm: int, base: int, autopilot: int, mav_type: int, which: str):
    with open_link(autopilot=which) as ol:
        m = AP
        ol.feed(frame(m, m.heartbeat_encode(mav_type, autopilot, base, cm, 4)))
        link = ol.link
        if mav_type == 18 or autopilot == 8:  # onboard controller / no autopilot: not a target
            assert link.status.t_heartbeat is None
            assert link.rejected["heartbeat_not_autopilot"] == 1
            return
        assert link.status.t_heartbeat is not None
        assert isinstance(link.status.mode, str) and link.status.mode
        assert link.status.armed == bool(base & 128)
        # Only the one mode the companion flies in counts as "companion mode".
        ap = link.autopilot
        if ap == "px4":
            assert link.in_companion_mode() == (((cm >> 16) & 0xFF) == 6)
        else:
            assert link.in_companion_mode() == (cm in (4, 20))


@pytest.mark.parametrize(
    ("sysid", "compid", "reason"), [(7, 1, "other_system"), (1, 100, "other_component")]
)
def test_state_from_other_system_or_component_is_ignored_and_counted(sysid, compid, reason):
    m = sender(sysid, compid)
    with open_link() as ol:
        ol.feed(hb(m=m))
        ol.feed(att((1.0, 0.0, 0.0, 0.0), m=m))
        ol.feed(lpos((0.0, 0.0, -1.0), m=m))
        ol.feed(frame(m, m.extended_sys_state_encode(0, 2)))
        link = ol.link
        assert link.status.t_heartbeat is None and link.attitude is None
        assert link.position is None and link.landed_state is None
        assert link.rejected[reason] == 4, link.rejected
        assert not link.autopilot_alive()


# -- signing -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def key_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("signing") / "k.key"
    p.write_bytes(KEY)
    return p


def test_signed_replays_of_old_frames_are_rejected_and_counted(key_file: Path) -> None:
    ap = sender(key=KEY)
    recorded = [hb(m=ap) for _ in range(5)] + [att((1.0, 0.0, 0.0, 0.0), m=ap) for _ in range(5)]
    with open_link(key_file) as ol:
        for f in recorded:
            ol.feed(f)
        assert ol.ep.received["HEARTBEAT"] == 5 and ol.ep.received["ATTITUDE_QUATERNION"] == 5
        t_att = ol.link.attitude.t_recv
        rej0 = ol.ep.signing_rejections
        # Replay everything: in order, reversed, shuffled.
        replay = recorded + recorded[::-1] + random.Random(3).sample(recorded, len(recorded))
        for f in replay:
            ol.feed(f)
        assert ol.ep.signing_rejections == rej0 + len(replay)
        assert ol.ep.received["HEARTBEAT"] == 5 and ol.ep.received["ATTITUDE_QUATERNION"] == 5
        assert ol.link.attitude.t_recv == t_att  # a replay never refreshes the attitude
        # The live stream goes on.
        ol.feed(hb(m=ap))
        assert ol.ep.received["HEARTBEAT"] == 6


def test_signed_frames_older_than_a_minute_on_a_new_stream_are_rejected(key_file: Path) -> None:
    old = sender(key=KEY, ts=int((time.time() - SIGN_EPOCH - 120) * 100_000))
    with open_link(key_file) as ol:
        ol.feed(hb(m=old))
        assert ol.ep.received["HEARTBEAT"] == 0 and ol.ep.signing_rejections == 1


def test_forged_future_timestamp_cannot_lock_out_the_autopilot(key_file: Path) -> None:
    """A frame with the autopilot's ids and stream but a wrong key and a timestamp near 2**48:
    pymavlink's own check recorded that timestamp before verifying the signature, after which
    every genuine frame of the stream was 'old'. The endpoint's check verifies first."""
    ap = sender(key=KEY)
    forger = sender(key=hashlib.sha256(b"not the key").digest(), ts=(1 << 48) - 100)
    forger.signing.link_id = ap.signing.link_id
    with open_link(key_file) as ol:
        ol.feed(hb(m=ap))
        for _ in range(3):
            ol.feed(hb(m=forger))
            ol.feed(att((1.0, 0.0, 0.0, 0.0), m=forger))
        assert ol.ep.signing_rejections == 6
        for _ in range(5):
            ol.feed(hb(m=ap))
        assert ol.ep.received["HEARTBEAT"] == 6
        assert ol.link.attitude is None


@PROPS
@given(bit=st.integers(0, 10_000))
def test_bit_flipped_signed_frames_never_pass(key_file: Path, bit: int) -> None:
    f = bytearray(att((1.0, 0.0, 0.0, 0.0), m=sender(key=KEY)))
    i = bit % (len(f) * 8)
    f[i // 8] ^= 1 << (i % 8)
    with open_link(key_file) as ol:
        n0 = ol.accounted()
        ol.feed(bytes(f))
        assert ol.link.attitude is None and not ol.ep.received
        assert ol.accounted() > n0
