"""The plant / inner-loop / vehicle-preset / vehicle-file flags shared by ``sim``, ``vehicle``,
``demo``, ``montecarlo``, ``tune`` and ``design``."""

from __future__ import annotations

import argparse

from companion.config.presets import PRESETS


def add_airframe_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plant",
        choices=("rigid-body", "paper"),
        default=None,
        help="simulated plant (plant.model): 6-DoF rigid body with rotors, or the paper's model",
    )
    p.add_argument(
        "--inner-loop",
        choices=("px4", "ardupilot", "paper", "identified"),
        default=None,
        help="autopilot inner loop in front of the rigid body (plant.inner_loop; default: the "
        "autopilot personality)",
    )
    p.add_argument(
        "--vehicle-preset",
        choices=tuple(PRESETS),
        default=None,
        help="set the plant's and the controller's vehicle values together (vehicle_preset)",
    )
    p.add_argument(
        "--vehicle",
        metavar="FILE",
        default=None,
        help="a vehicle file (companion identify's output, or by hand): its vehicle, plant, "
        "thrust_model, limits and sim_vehicle sections go over the config and the preset",
    )


def airframe_overrides(args: argparse.Namespace) -> list[str]:
    """``--set`` items for the plant flags (the preset goes to load_config separately)."""
    out = []
    if getattr(args, "plant", None):
        out.append(f"plant.model={args.plant}")
    if getattr(args, "inner_loop", None):
        out.append(f"plant.inner_loop={args.inner_loop}")
    return out


def airframe_argv(args: argparse.Namespace) -> list[str]:
    """The same flags as a command line, for a child process."""
    out = []
    for flag, value in (
        ("--plant", getattr(args, "plant", None)),
        ("--inner-loop", getattr(args, "inner_loop", None)),
        ("--vehicle-preset", getattr(args, "vehicle_preset", None)),
        ("--vehicle", getattr(args, "vehicle", None)),
    ):
        if value:
            out += [flag, value]
    return out
