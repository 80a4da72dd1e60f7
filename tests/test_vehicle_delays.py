"""plant.delays on the simulated MAVLink vehicle (issue 16 item 1), over real UDP with pymavlink:
the attitude telemetry is its estimate as it was ``attitude_delay_s`` ago, a set point acts
``setpoint_delay_s`` after it arrives, the mocap emitter's latency comes from plant.delays (the
old sim_vehicle.mocap.latency_s adds to it, with a warning)."""

from __future__ import annotations

import asyncio
import math

import pytest
from test_vehicle_sim import Streamer, run_pair, until

from companion.config import load_config
from companion.geometry import euler_from_quat, quat_from_euler
from companion.mavlink import MavLink
from companion.vehicle import SimVehicle
from companion.vehicle.emitter import emitter_config


def _roll_step_response(overrides: list[str]) -> float:
    """Vehicle-clock time from a 20 deg roll set point to the first ATTITUDE_QUATERNION that
    reports more than 10 deg, in OFFBOARD with ATTITUDE_QUATERNION at 200 Hz."""
    out: dict[str, float] = {}

    async def body(v: SimVehicle, link: MavLink) -> None:
        res = await link.command_long(511, (31.0, 5000.0), timeout=1.0)
        assert res is not None and res.result == 0
        s = Streamer(link, 200.0, thrust=v.sv.hover_throttle)
        s.start()
        await asyncio.sleep(1.2)
        assert await link.set_mode("offboard")
        await asyncio.sleep(0.4)
        t0 = v.t
        s.q = quat_from_euler(math.radians(20.0), 0.0, 0.0)

        def crossed() -> bool:
            a = link.attitude
            return a is not None and math.degrees(euler_from_quat(a.q)[0]) > 10.0

        assert await until(crossed, 2.0)
        out["dt"] = link.attitude.time_boot_ms / 1000.0 - t0  # type: ignore[union-attr]
        s.stop()

    run_pair(body, overrides=overrides)
    return out["dt"]


def test_telemetry_and_setpoint_delays_on_the_wire() -> None:
    base = _roll_step_response([])
    att = _roll_step_response(["plant.delays.attitude_delay_s=0.1"])
    sp = _roll_step_response(["plant.delays.setpoint_delay_s=0.1"])
    # The response itself (paper lag 1/15 s to half of the step) plus the stream's 5 ms grid and
    # the 200 Hz set point stream's phase: each delay adds its 100 ms on top.
    assert 0.0 < base < 0.12, base
    assert att - base == pytest.approx(0.1, abs=0.03), (base, att)
    assert sp - base == pytest.approx(0.1, abs=0.03), (base, sp)


def test_attitude_estimate_noise_reaches_the_telemetry() -> None:
    async def body(v: SimVehicle, link: MavLink) -> None:
        assert await until(lambda: link.attitude is not None)
        err = []
        for _ in range(100):
            await asyncio.sleep(0.02)
            reported = euler_from_quat(link.attitude.q)  # type: ignore[union-attr]
            true = euler_from_quat(v.attitude())
            err.append(math.degrees(reported[0] - true[0]))
        rms = math.sqrt(sum(e * e for e in err) / len(err))
        assert 1.5 < rms < 5.0, rms  # the 3 deg rms estimate error (plus <= 20 ms of motion)

    run_pair(
        body,
        overrides=["plant.delays.attitude_noise_deg=3.0", "plant.delays.attitude_noise_tau_s=0.05"],
    )


def test_emitter_latency_is_plant_delays_and_the_old_key_adds_with_a_warning() -> None:
    cfg = load_config(None, ["plant.delays.mocap_latency_s=0.01"]).config
    mc, note = emitter_config(cfg)
    assert mc.latency_s == pytest.approx(0.01) and note is None
    assert mc.rate_hz == cfg.sim_vehicle.mocap.rate_hz
    cfg = load_config(
        None,
        [
            "plant.delays.mocap_latency_s=0.01",
            "plant.delays.mocap_rate_hz=240",
            "sim_vehicle.mocap.latency_s=0.02",
        ],
    ).config
    mc, note = emitter_config(cfg)
    assert mc.latency_s == pytest.approx(0.03) and mc.rate_hz == 240.0
    assert note is not None and "plant.delays.mocap_latency_s" in note and "deprecated" in note
    said: list[str] = []
    SimVehicle(cfg, out=said.append)
    assert any("deprecated" in x for x in said)


def test_physics_servers_take_the_imu_noise_and_mocap_latency_of_plant_delays() -> None:
    import random
    import socket
    import threading

    from test_firmware_json import FakeSitl, servo

    from companion.vehicle.firmware_json import ArduPilotJsonServer
    from companion.vehicle.firmware_px4 import PX4SimServer
    from companion.vehicle.sitl_hil import Truth, hil_sensor_fields

    sets = [
        "plant.delays.gyro_noise=[0.05,0.02,0.0]",
        "plant.delays.accel_noise=[0.3,0.0,0.1]",
        "plant.delays.mocap_latency_s=0.012",
        "sim_vehicle.disturbances=false",
    ]
    # PX4 simulator_mavlink server: HIL_SENSOR's IMU carries plant.delays' noise per axis.
    cfg = load_config(None, sets).config
    px4 = PX4SimServer(cfg, out=None, port=0)
    assert px4.mocap.emitter.cfg.latency_s == pytest.approx(0.012)
    truth = Truth(
        0.0, (0.0, 0.0, -1.0), (0.0,) * 3, (1.0, 0.0, 0.0, 0.0), (0.0,) * 3, (0.0, 0.0, -9.81)
    )
    rng = random.Random(2)
    rows = [hil_sensor_fields(truth, px4.model, rng, False, False) for _ in range(4000)]

    def std(key: str) -> float:
        xs = [r[key] for r in rows]
        m = sum(xs) / len(xs)
        return math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))

    assert std("xgyro") == pytest.approx(0.05, rel=0.06)
    assert std("ygyro") == pytest.approx(0.02, rel=0.06) and std("zgyro") == 0.0
    assert std("xacc") == pytest.approx(0.3, rel=0.06) and std("yacc") == 0.0
    # Without plant.delays noise the server keeps its own defaults.
    quiet = PX4SimServer(load_config(None, []).config, out=None, port=0)
    assert quiet.model.gyro_noise == cfg.sim_vehicle.firmware.px4.gyro_noise
    # ArduPilot JSON server, over UDP: the JSON imu carries it.
    mocap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mocap.bind(("127.0.0.1", 0))
    cfg = load_config(
        None, [*sets, f"sim_vehicle.mocap.to=127.0.0.1:{mocap.getsockname()[1]}"]
    ).config
    server = ArduPilotJsonServer(cfg, out=None, listen="127.0.0.1:0")
    assert server.mocap.emitter.cfg.latency_s == pytest.approx(0.012)
    server.open()
    th = threading.Thread(target=server.serve, daemon=True)
    th.start()
    sitl = FakeSitl(server.addr)
    try:
        replies = [sitl.exchange(servo(k, 1100)) for k in range(1500)]  # on the stand: rates 0
    finally:
        server.stop()
        th.join(timeout=2.0)
        sitl.close()
        mocap.close()
    gx = [r["gyro"][0] for r in replies]
    gz = [r["gyro"][2] for r in replies]
    ax = [r["accel_body"][0] for r in replies]
    assert math.sqrt(sum(x * x for x in gx) / len(gx)) == pytest.approx(0.05, rel=0.1)
    assert gz == [0.0] * len(gz)
    assert math.sqrt(sum(x * x for x in ax) / len(ax)) == pytest.approx(0.3, rel=0.1)
