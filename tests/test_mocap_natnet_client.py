"""NatNet unicast client against a test-side fake Motive on 127.0.0.1: NAT_CONNECT is answered
with NAT_SERVERINFO (version learnt), frames stream to the client's address, keep-alives arrive."""

from __future__ import annotations

import asyncio
import struct
import time

from mocap_packets import (
    natnet_frame,
    natnet_modeldef,
    natnet_rigid_body,
    natnet_server_info,
)

from companion.config.runtime import MocapBodies, MocapConfig
from companion.mocap import MocapReceiver


class FakeMotive(asyncio.DatagramProtocol):
    def __init__(self, version=(4, 1)) -> None:
        self.version = version
        self.transport: asyncio.DatagramTransport | None = None
        self.received: list[tuple[int, tuple]] = []
        self.clients: set[tuple] = set()

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        msg_id, n = struct.unpack_from("<HH", data)
        assert n == len(data) - 4
        self.received.append((msg_id, addr))
        if msg_id == 0:  # NAT_CONNECT
            self.clients.add(addr)
            self.transport.sendto(natnet_server_info((*self.version, 0, 0)), addr)
        elif msg_id == 4:  # NAT_REQUEST_MODELDEF
            self.transport.sendto(natnet_modeldef(self.version, [("quad", 11), ("load", 12)]), addr)

    def count(self, msg_id: int) -> int:
        return sum(1 for m, _ in self.received if m == msg_id)


async def _wait(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.005)


def test_unicast_connect_serverinfo_frames_keepalive():
    async def main():
        loop = asyncio.get_running_loop()
        cmd_t, motive = await loop.create_datagram_endpoint(FakeMotive, local_addr=("127.0.0.1", 0))
        data_t, _ = await loop.create_datagram_endpoint(
            asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0)
        )
        cfg = MocapConfig(
            format="natnet",
            listen="127.0.0.1:0",
            axes="y-up",
            natnet_server="127.0.0.1",
            natnet_command_port=cmd_t.get_extra_info("sockname")[1],
            natnet_keepalive_s=0.05,
            bodies=MocapBodies(vehicle="quad", load="load"),
        )
        rx = MocapReceiver(cfg)
        try:
            await rx.start()
            await _wait(lambda: rx.parser.version == (4, 1))
            (client,) = motive.clients
            assert client == ("127.0.0.1", rx.local_address[1])  # from the data socket
            await _wait(lambda: rx.parser.names == {11: "quad", 12: "load"})
            for seq in range(1, 6):
                rbs = [
                    natnet_rigid_body(11, (0.1, 1.2, 0.0)),
                    natnet_rigid_body(12, (0.1, 0.6, 0.0), valid=False),
                ]
                data_t.sendto(natnet_frame((4, 1), seq, rbs), client)
                await asyncio.sleep(0.01)
            await _wait(lambda: rx.latest is not None and rx.latest.seq == 5)
            f = rx.latest
            assert f.vehicle.body_id == 11 and abs(f.vehicle.p[2] + 1.2) < 1e-6
            assert f.load.body_id == 12 and not f.load.valid
            await _wait(lambda: motive.count(10) >= 3)  # NAT_KEEPALIVE
            assert all(addr == client for _, addr in motive.received)
            assert rx.stats.control >= 2 and rx.stats.malformed == {}
        finally:
            rx.close()
            await asyncio.sleep(0.05)
            assert motive.count(9) == 1  # NAT_DISCONNECT on close
            cmd_t.close()
            data_t.close()

    asyncio.run(asyncio.wait_for(main(), 20.0))


def test_connect_is_retried_until_server_answers():
    async def main():
        loop = asyncio.get_running_loop()
        # Reserve a port with no server behind it, then bring the server up late.
        probe_t, _ = await loop.create_datagram_endpoint(
            asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0)
        )
        port = probe_t.get_extra_info("sockname")[1]
        probe_t.close()
        cfg = MocapConfig(
            format="natnet",
            listen="127.0.0.1:0",
            natnet_server="127.0.0.1",
            natnet_command_port=port,
            natnet_keepalive_s=0.03,
        )
        async with MocapReceiver(cfg) as rx:
            await asyncio.sleep(0.1)
            cmd_t, motive = await loop.create_datagram_endpoint(
                lambda: FakeMotive((3, 0)), local_addr=("127.0.0.1", port)
            )
            try:
                await _wait(lambda: rx.parser.version == (3, 0))
                assert motive.count(0) >= 1
            finally:
                cmd_t.close()

    asyncio.run(asyncio.wait_for(main(), 20.0))


class StampingMotive(FakeMotive):
    """FakeMotive whose server info carries a 1 MHz high-resolution clock."""

    def datagram_received(self, data: bytes, addr) -> None:
        msg_id, _ = struct.unpack_from("<HH", data)
        if msg_id == 0:
            self.received.append((msg_id, addr))
            self.clients.add(addr)
            self.transport.sendto(
                natnet_server_info((*self.version, 0, 0), clock_hz=1_000_000), addr
            )
            return
        super().datagram_received(data, addr)


def test_frame_exposure_time_from_the_servers_stamps():
    """The real receiver over 127.0.0.1: a frame whose transmit stamp is 6.5 ms after its
    mid-exposure (1 MHz server clock) was exposed 6.5 ms before it was received; without the
    clock's frequency (a configured version, no server info) it has no exposure time."""

    async def main():
        loop = asyncio.get_running_loop()
        cmd_t, motive = await loop.create_datagram_endpoint(
            StampingMotive, local_addr=("127.0.0.1", 0)
        )
        data_t, _ = await loop.create_datagram_endpoint(
            asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0)
        )
        cfg = MocapConfig(
            format="natnet",
            listen="127.0.0.1:0",
            natnet_server="127.0.0.1",
            natnet_command_port=cmd_t.get_extra_info("sockname")[1],
            bodies=MocapBodies(vehicle=11, load=12),
        )
        rx = MocapReceiver(cfg)
        try:
            await rx.start()
            await _wait(lambda: rx.parser.server is not None)
            assert rx.parser.server.clock_hz == 1_000_000
            (client,) = motive.clients
            rbs = [natnet_rigid_body(11, (0, 0, -1.0)), natnet_rigid_body(12, (0, 0, -0.6))]
            mid = 5_000_000
            data_t.sendto(natnet_frame((4, 1), 1, rbs, ticks=(mid, mid + 2000, mid + 6500)), client)
            await _wait(lambda: rx.latest is not None and rx.latest.seq == 1)
            f = rx.latest
            assert f.t_exposure is not None
            assert abs((f.t_recv - f.t_exposure) - 0.0065) < 1e-9
            # A transmit stamp before the exposure is not a latency: no exposure time.
            data_t.sendto(natnet_frame((4, 1), 2, rbs, ticks=(mid, mid, mid - 10)), client)
            await _wait(lambda: rx.latest.seq == 2)
            assert rx.latest.t_exposure is None
        finally:
            rx.close()
            await asyncio.sleep(0.05)
            cmd_t.close()
            data_t.close()

    asyncio.run(asyncio.wait_for(main(), 20.0))
