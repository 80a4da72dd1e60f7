"""MAVSDK 4.x (mavsdk.asyncio) as an independent client of `companion vehicle` (a real subprocess).

If MAVSDK can discover, read, arm and fly offboard attitude on the simulated vehicle, its wire
behaviour is close enough to PX4's for third-party tools.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, TypeVar

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
T = TypeVar("T")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def first(gen: AsyncIterator[T], timeout: float = 3.0) -> T:
    return await asyncio.wait_for(gen.__anext__(), timeout)


async def first_where(gen: AsyncIterator[Any], pred: Any, timeout: float = 3.0) -> Any:
    async def scan() -> Any:
        async for x in gen:
            if pred(x):
                return x
        return None

    return await asyncio.wait_for(scan(), timeout)


def roll_deg(q: Any) -> float:
    return math.degrees(math.atan2(2 * (q.w * q.x + q.y * q.z), 1 - 2 * (q.x * q.x + q.y * q.y)))


def test_mavsdk_flies_the_simulated_vehicle() -> None:
    port = free_udp_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "companion.cli",
            "vehicle",
            "--mavlink",
            f"udpout:127.0.0.1:{port}",
            "--mocap-to",
            f"127.0.0.1:{free_udp_port()}",
            "--autopilot",
            "px4",
        ],  # fmt: skip
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )

    async def fly() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=8.0)
            assert system is not None
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            q = await first(tel.subscribe_attitude_quaternion())
            assert abs(roll_deg(q)) < 3.0
            pv = await first(tel.subscribe_position_velocity_ned())
            assert pv.position.down_m == pytest.approx(-1.5, abs=0.3)
            await act.arm()
            assert await first(tel.subscribe_armed())
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
            # MAVSDK streams the set point at 20 Hz; PX4 rules want > 1 s of it first.
            await asyncio.sleep(1.3)
            await off.start()
            mode = await first_where(
                tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD
            )
            assert mode == FlightMode.OFFBOARD
            await off.set_attitude(Attitude(10.0, 0.0, 0.0, 0.52))
            q = await first_where(
                tel.subscribe_attitude_quaternion(), lambda q: abs(roll_deg(q) - 10.0) < 1.0
            )
            assert q is not None
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.5))
            await off.stop()

    try:
        asyncio.run(asyncio.wait_for(fly(), 18.0))
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert proc.returncode == 0, out
    assert "mode: posctl -> offboard" in out
    summary = [line for line in out.splitlines() if line.startswith("vehicle: t=")]
    assert summary and "overruns=" in summary[0] and "floor_events=" in summary[0]
