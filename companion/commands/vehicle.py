"""``companion vehicle``: run the simulated MAVLink vehicle (PX4 or ArduPilot personality), or with
``--firmware`` the physics server a real autopilot SITL binary connects to.

Simulated vehicle: listens/sends MAVLink on ``sim_vehicle.mavlink``. Physics server
(``--firmware ardupilot-json``: UDP ``sim_vehicle.firmware.ardupilot.listen`` for ``--model JSON``;
``--firmware px4-sim``: TCP ``sim_vehicle.firmware.px4`` port + instance for simulator_mavlink):
the rigid-body plant driven by the firmware's motors, no MAVLink of its own. Both stream QSLM mocap
frames to ``sim_vehicle.mocap.to``; they run until SIGINT/SIGTERM and print a summary line.

Truth mode (``--firmware-truth px4|ardupilot``): the firmware flies its own vehicle on its own
physics (PX4 SIH, ArduPilot SITL ``quad``); this reads its ground truth on a MAVLink link of its
own (``--mavlink``, default PX4's SIH display link udpin:127.0.0.1:19410, ArduPilot's
``--serial2 udpclient:127.0.0.1:14553``), hangs the ``plant.*`` load below it and streams the
two as QSLM mocap (companion/vehicle/firmware_truth.py).
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys

from companion.commands.airframe_flags import add_airframe_arguments, airframe_overrides
from companion.config import Config, ConfigError, load_config
from companion.mavlink.endpoint import SigningKeyError

from .argtypes import positive_float

HELP = "run the simulated MAVLink vehicle (PX4/ArduPilot wire behaviour, mocap emitter)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="YAML file or shipped config name")
    p.add_argument("--mavlink", default=None, metavar="URL", help="e.g. udpout:127.0.0.1:14540")
    p.add_argument("--mocap-to", default=None, metavar="HOST:PORT")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None)
    p.add_argument("--speed", type=positive_float, default=None, help="sim seconds per wall second")
    p.add_argument(
        "--firmware",
        choices=("ardupilot-json", "px4-sim"),
        default=None,
        help="serve physics to a real SITL binary instead of simulating the autopilot",
    )
    p.add_argument(
        "--firmware-truth",
        choices=("px4", "ardupilot"),
        default=None,
        help="the firmware's own physics: read its ground truth, simulate the load below it",
    )
    p.add_argument(
        "--truth-source",
        choices=("auto", "hil_state", "sim_state", "ekf"),
        default=None,
        help="with --firmware-truth: which messages carry the vehicle's motion (auto: "
        "PX4 HIL_STATE_QUATERNION, ArduPilot SIM_STATE; ekf: LOCAL_POSITION_NED)",
    )
    p.add_argument(
        "--listen",
        default=None,
        metavar="HOST:PORT",
        help="with --firmware: UDP address (ardupilot-json) or TCP base address (px4-sim)",
    )
    p.add_argument("--instance", type=int, default=None, help="px4-sim: PX4 instance (-i N)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    add_airframe_arguments(p)


def main(args: argparse.Namespace) -> int:
    overrides = airframe_overrides(args) + list(args.set)
    if args.firmware_truth is not None:
        return _truth_main(args, overrides)
    if args.truth_source is not None:
        print("error: --truth-source needs --firmware-truth", file=sys.stderr)
        return 2
    # Command-line flags are overrides too, so they are validated like the file.
    if args.mavlink:
        overrides.append(f"sim_vehicle.mavlink={args.mavlink}")
    if args.mocap_to:
        overrides.append(f"sim_vehicle.mocap.to={args.mocap_to}")
    if args.autopilot:
        overrides.append(f"sim_vehicle.autopilot={args.autopilot}")
    if args.speed is not None:
        overrides.append(f"sim_vehicle.speed={args.speed}")
    if args.firmware is None and (args.listen or args.instance is not None):
        print("error: --listen and --instance need --firmware", file=sys.stderr)
        return 2
    if args.firmware == "ardupilot-json" and args.listen:
        overrides.append(f"sim_vehicle.firmware.ardupilot.listen={args.listen}")
    if args.firmware == "px4-sim" and args.listen:
        host, _, port = args.listen.rpartition(":")
        overrides += [
            f"sim_vehicle.firmware.px4.host={host}",
            f"sim_vehicle.firmware.px4.port={port}",
        ]
    if args.instance is not None:
        overrides.append(f"sim_vehicle.firmware.px4.instance={args.instance}")
    try:
        loaded = load_config(
            args.config, overrides, vehicle_preset=args.vehicle_preset, vehicle_file=args.vehicle
        )
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.firmware is not None:
        return _firmware_main(args.firmware, loaded.config)
    from companion.vehicle import SimVehicle

    try:
        vehicle = SimVehicle(loaded.config, out=lambda s: print(s, flush=True))
    except (SigningKeyError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sv = loaded.config.sim_vehicle
    print(
        f"vehicle: {sv.autopilot} personality, system {sv.system_id}, mavlink {sv.mavlink}, "
        f"mocap QSLM -> {sv.mocap.to} at {sv.mocap.rate_hz:g} Hz, speed x{sv.speed:g}, "
        f"start {sv.start_mode} at {tuple(sv.start_position)}, plant {vehicle.airframe.model} "
        f"with the {vehicle.airframe.inner_name} inner loop"
        + (" armed" if sv.start_armed else " disarmed"),
        flush=True,
    )

    async def _run() -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, vehicle.stop)
            except (NotImplementedError, RuntimeError):
                signal.signal(sig, lambda *_: loop.call_soon_threadsafe(vehicle.stop))
        await vehicle.run()

    try:
        asyncio.run(_run())
    except OSError as exc:
        print(f"error: {sv.mavlink}: {exc}", file=sys.stderr)
        return 2
    print(vehicle.summary(), flush=True)
    return 0


def _firmware_main(kind: str, cfg: Config) -> int:
    """The physics server for a real firmware; blocking, until SIGINT/SIGTERM."""
    from companion.vehicle.firmware_json import ArduPilotJsonServer
    from companion.vehicle.firmware_px4 import PX4SimServer

    sv = cfg.sim_vehicle
    fc = sv.firmware
    server: ArduPilotJsonServer | PX4SimServer
    try:
        if kind == "ardupilot-json":
            server = ArduPilotJsonServer(cfg, out=lambda s: print(s, flush=True))
            where = f"UDP {fc.ardupilot.listen} (arducopter --model JSON:<this host>)"
        else:
            server = PX4SimServer(cfg, out=lambda s: print(s, flush=True))
            where = f"TCP {server.addr[0]}:{server.addr[1]} (PX4 instance {fc.px4.instance})"
        server.open()
    except (OSError, ValueError) as exc:
        print(f"error: {kind}: {exc}", file=sys.stderr)
        return 2
    pc = cfg.plant
    print(
        f"physics: {kind} on {where}; rigid-body quadrotor {pc.quad_mass:g} kg, load "
        f"{pc.load_mass:g} kg on {pc.cable_length:g} m, on a stand at {tuple(sv.start_position)}; "
        f"mocap QSLM -> {sv.mocap.to} at {sv.mocap.rate_hz:g} Hz"
        + (", lock-step with the companion" if fc.companion_lockstep else ""),
        flush=True,
    )
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    server.serve()
    print(server.summary(), flush=True)
    return 0


def _truth_main(args: argparse.Namespace, overrides: list[str]) -> int:
    """The truth mode (``--firmware-truth``); blocking, until SIGINT/SIGTERM."""
    if args.firmware is not None or args.listen or args.autopilot or args.speed is not None:
        print(
            "error: --firmware-truth runs on the firmware's own physics and clock: it takes "
            "none of --firmware, --listen, --autopilot, --speed",
            file=sys.stderr,
        )
        return 2
    tk = "sim_vehicle.firmware.truth"
    # The flags go first: an explicit --set of the same key wins.
    flags = [f"{tk}.firmware={args.firmware_truth}"]
    if args.mavlink:
        flags.append(f"{tk}.mavlink={args.mavlink}")
    if args.mocap_to:
        flags.append(f"sim_vehicle.mocap.to={args.mocap_to}")
    if args.instance is not None:
        flags.append(f"{tk}.instance={args.instance}")
    if args.truth_source:
        flags.append(f"{tk}.source={args.truth_source}")
    try:
        loaded = load_config(
            args.config,
            flags + overrides,
            vehicle_preset=args.vehicle_preset,
            vehicle_file=args.vehicle,
        )
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from companion.vehicle.firmware_truth import FirmwareTruthVehicle

    cfg = loaded.config
    try:
        vehicle = FirmwareTruthVehicle(cfg, out=lambda s: print(s, flush=True))
        vehicle.open()
    except (OSError, ValueError) as exc:
        print(f"error: --firmware-truth {args.firmware_truth}: {exc}", file=sys.stderr)
        return 2
    pc, sv = cfg.plant, cfg.sim_vehicle
    print(
        f"truth: {args.firmware_truth} ground truth ({vehicle.decoder.truth_type}) on "
        f"{vehicle.link.mode}:{vehicle.link.host}:{vehicle.link.port}; load {pc.load_mass:g} kg "
        f"on {pc.cable_length:g} m below the firmware's vehicle ({pc.quad_mass:g} kg); mocap "
        f"QSLM -> {sv.mocap.to} at {sv.mocap.rate_hz:g} Hz",
        flush=True,
    )
    for w in vehicle.warnings:
        print(f"warning: {w}", file=sys.stderr, flush=True)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: vehicle.stop())
    try:
        vehicle.serve()
    finally:
        vehicle.close()
    print(vehicle.summary(), flush=True)
    return 0
