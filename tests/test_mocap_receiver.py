"""MocapReceiver over real 127.0.0.1 UDP sockets: newest-frame-wins, loss/reorder/duplicate
accounting, allowlist, malformed datagrams by reason, flood, body mapping."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time

import pytest
from mocap_packets import qslm_body, qslm_packet, vicon_object, vicon_packet

from companion.config.runtime import MocapBodies, MocapConfig
from companion.mocap import MocapReceiver, TrackedFrame

TIMEOUT = 5.0


def cfg(**kw) -> MocapConfig:
    kw.setdefault("listen", "127.0.0.1:0")
    return MocapConfig(**kw)


def frame(seq: int) -> bytes:
    return qslm_packet(
        seq, seq * 10_000, [qslm_body(1, (0, 0, -1.0)), qslm_body(2, (0, 0, -0.4), valid=False)]
    )


async def wait_for(cond, timeout: float = TIMEOUT) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting for the receiver")
        await asyncio.sleep(0.002)


@contextlib.contextmanager
def sender(bind: str = "127.0.0.1"):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((bind, 0))
        yield s
    finally:
        s.close()


async def send_all(rx: MocapReceiver, datagrams, bind: str = "127.0.0.1") -> None:
    start = rx.stats.received
    with sender(bind) as s:
        for d in datagrams:
            s.sendto(d, rx.local_address)
            # Pace so that ordering on loopback is what we sent (the receiver must see each one).
            await wait_for(lambda n=rx.stats.received: rx.stats.received > n)
    assert rx.stats.received == start + len(datagrams)


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 20.0))


def test_newest_frame_wins_and_counts():
    async def main():
        got: list[TrackedFrame] = []
        async with MocapReceiver(cfg(), on_frame=got.append) as rx:
            assert rx.rcvbuf_granted and rx.rcvbuf_granted > 0
            await send_all(rx, [frame(s) for s in (1, 2, 3, 2, 3, 6, 5)])
            st = rx.stats
            assert rx.latest is not None and rx.latest.seq == 6
            assert (st.accepted, st.reordered, st.duplicates, st.gaps) == (4, 2, 1, 2)
            assert [f.seq for f in got] == [1, 2, 3, 6]
            f = rx.latest
            assert f.vehicle is not None and f.vehicle.body_id == 1 and f.vehicle.valid
            assert f.load is not None and f.load.body_id == 2 and not f.load.valid
            assert f.t_sender == pytest.approx(0.06)
            assert st.last_rx_time is not None

    run(main())


def test_sequence_wrap_and_restart_resync():
    async def main():
        async with MocapReceiver(cfg()) as rx:
            await send_all(rx, [frame(s) for s in (0xFFFFFFFE, 0xFFFFFFFF, 1)])
            assert rx.stats.gaps == 1 and rx.stats.reordered == 0 and rx.latest.seq == 1
            await send_all(rx, [frame(s) for s in (5000, 3, 4, 5, 6)])
            # A lone late frame is never used; a run of consecutive older ones is a restart.
            assert rx.stats.reordered == 2 and rx.stats.resyncs == 1
            assert rx.latest.seq == 6

    run(main())


def test_allowlist_rejects_other_sources():
    async def main():
        try:
            with sender("127.0.0.2"):
                pass
            src, allow = "127.0.0.2", ["127.0.0.1"]
        except OSError:
            src, allow = "127.0.0.1", ["10.0.0.0/8"]
        async with MocapReceiver(cfg(allow_from=allow)) as rx:
            await send_all(rx, [frame(1), frame(2)], bind=src)
            assert rx.stats.rejected_source == 2 and rx.latest is None
        async with MocapReceiver(cfg(allow_from=[])) as rx:  # empty = allow all
            await send_all(rx, [frame(1)], bind=src)
            assert rx.stats.accepted == 1

    run(main())


def test_malformed_counted_by_reason_and_receiver_keeps_working():
    async def main():
        async with MocapReceiver(cfg()) as rx:
            bad = [
                b"",
                b"junk",
                qslm_packet(1, 0, [qslm_body(1)], magic=b"XXXX"),
                qslm_packet(1, 0, [qslm_body(1)], version=9),
                qslm_packet(1, 0, [qslm_body(1, p=(float("nan"), 0, 0))]),
                frame(2)[:-3],
            ]
            await send_all(rx, bad + [frame(7)])
            assert rx.stats.malformed == {"length": 3, "magic": 1, "version": 1, "nonfinite": 1}
            assert rx.stats.malformed_total == 6
            assert rx.latest.seq == 7 and rx.stats.accepted == 1

    run(main())


def test_flood_does_not_crash_and_newest_wins():
    async def main():
        async with MocapReceiver(cfg(rcvbuf_bytes=1 << 22)) as rx:
            with sender() as s:
                for seq in range(1, 2001):
                    s.sendto(frame(seq), rx.local_address)
                    if seq % 500 == 0:
                        await asyncio.sleep(0)  # let the loop drain a bit
            await asyncio.sleep(0.2)
            # Loopback may drop part of a burst; whatever arrived, the newest seen is latest.
            assert 1 <= rx.stats.accepted <= 2000
            await send_all(rx, [frame(2001)])
            assert rx.latest.seq == 2001
            assert rx.stats.accepted + rx.stats.gaps == 2001 - 1 + 1

    run(main())


def test_callback_errors_are_contained():
    def boom(_f):
        raise RuntimeError("consumer bug")

    async def main():
        async with MocapReceiver(cfg(), on_frame=boom) as rx:
            await send_all(rx, [frame(1), frame(2)])
            assert rx.stats.callback_errors == 2 and rx.latest.seq == 2

    run(main())


def test_vicon_mapping_by_name_and_age_with_injected_clock():
    now = [100.0]

    async def main():
        c = cfg(format="vicon", axes="z-up", bodies=MocapBodies(vehicle="quad", load="load"))
        async with MocapReceiver(c, clock=lambda: now[0]) as rx:
            assert rx.age() == float("inf")
            data = vicon_packet(
                3,
                [
                    vicon_object("load", (0, 0, 600), (0, 0, 0)),
                    vicon_object("quad", (0, 0, 1200), (0, 0, 0)),
                ],
            )
            await send_all(rx, [data])
            f = rx.latest
            assert f.vehicle.name == "quad" and f.vehicle.p == pytest.approx((0, 0, -1.2))
            assert f.load.name == "load" and f.load.p == pytest.approx((0, 0, -0.6))
            assert f.t_recv == 100.0
            now[0] = 100.25
            assert rx.age() == pytest.approx(0.25) and rx.age(101.0) == pytest.approx(1.0)

    run(main())


def test_vicon_padded_blocks_accepted_and_nonzero_tail_counted_as_malformed():
    one = [vicon_object("quad", (0, 0, 1200), (0, 0, 0))]

    def block(seq: int, tail: bytes = b"") -> bytes:
        d = vicon_packet(seq, one) + tail
        return d + b"\0" * (1024 - len(d))

    async def main():
        c = cfg(format="vicon", axes="z-up", bodies=MocapBodies(vehicle="quad", load="load"))
        async with MocapReceiver(c) as rx:
            await send_all(rx, [block(1), block(2, b"\x07"), block(3)])
            assert rx.stats.accepted == 2 and rx.latest.seq == 3
            assert rx.stats.malformed == {"trailing": 1} and rx.stats.malformed_total == 1
            assert rx.latest.vehicle.p == pytest.approx((0, 0, -1.2)) and rx.latest.load is None

    run(main())


def test_missing_body_is_none():
    async def main():
        async with MocapReceiver(cfg(bodies=MocapBodies(vehicle=1, load=9))) as rx:
            await send_all(rx, [frame(1)])
            assert rx.latest.vehicle is not None and rx.latest.load is None

    run(main())


def test_port_in_use_raises_and_close_is_idempotent():
    async def main():
        async with MocapReceiver(cfg()) as rx:
            host, port = rx.local_address
            other = MocapReceiver(cfg(listen=f"{host}:{port}"))
            with pytest.raises(OSError):
                await other.start()
            other.close()
        rx.close()

    run(main())


def test_unknown_format_and_custom_registry():
    from companion.mocap import MocapFrame

    with pytest.raises(ValueError):
        MocapReceiver(cfg(), formats={})

    async def main():
        reg = {"qslm": lambda c, tf: lambda d: MocapFrame(int(d.decode()), None, [])}
        async with MocapReceiver(cfg(), formats=reg) as rx:
            await send_all(rx, [b"41", b"42"])
            assert rx.latest.seq == 42 and rx.latest.vehicle is None

    run(main())


def test_qslm_exposure_time_with_a_shared_clock():
    """QSLM's t_us is the sender's clock: with ``sender_clock: shared`` (a sender on this host's
    CLOCK_MONOTONIC) it is the exposure time; a stamp off this clock is counted and not used;
    with the default ``own`` there is none."""
    now = [100.0]

    def pkt(seq: int, t: float) -> bytes:
        return qslm_packet(
            seq, int(round(t * 1e6)), [qslm_body(1, (0, 0, -1.0)), qslm_body(2, (0, 0, -0.6))]
        )

    async def main():
        async with MocapReceiver(cfg(sender_clock="shared"), clock=lambda: now[0]) as rx:
            await send_all(rx, [pkt(1, 99.992)])
            assert rx.latest.t_exposure == pytest.approx(99.992)
            assert rx.latest.t_recv - rx.latest.t_exposure == pytest.approx(0.008)
            await send_all(rx, [pkt(2, 5.0)])  # the sender's own epoch: not this clock
            assert rx.latest.seq == 2 and rx.latest.t_exposure is None
            assert rx.stats.exposure_clock_mismatch == 1
        async with MocapReceiver(cfg(), clock=lambda: now[0]) as rx:
            await send_all(rx, [pkt(1, 99.992)])
            assert rx.latest.t_exposure is None

    run(main())
