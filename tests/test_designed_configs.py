"""The shipped designed profiles (configs/designed/): the files flown on PX4 SIH and ArduPilot
SITL in docs/firmware_sitl.md are what ``companion design`` writes for those vehicles today, and
they load by their shipped name (``designed/px4-sih_0.4m``)."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from companion.config import PACKAGE_CONFIGS, load_config, resolve_config_path

DESIGNED = sorted((PACKAGE_CONFIGS / "designed").glob("*.yaml"))


def _command(path: Path) -> list[str]:
    """The ``companion design`` command line of a designed file's header."""
    for line in path.read_text().splitlines():
        if line.startswith("#   companion design "):
            return shlex.split(line[len("#   companion design ") :])
    raise AssertionError(f"{path}: no 'companion design' line in its header")


def test_the_four_firmware_profiles_ship() -> None:
    names = [p.stem for p in DESIGNED]
    assert names == [
        "ardupilot-quad_0.4m",
        "ardupilot-quad_1.0m",
        "px4-sih_0.4m",
        "px4-sih_1.0m",
    ]


@pytest.mark.parametrize("path", DESIGNED, ids=lambda p: p.stem)
def test_designed_file_loads_by_name_for_the_vehicle_it_names(path: Path) -> None:
    assert resolve_config_path(f"designed/{path.stem}") == path
    cfg = load_config(f"designed/{path.stem}").config
    preset, cable = path.stem.split("_")
    assert cfg.vehicle_preset == preset
    assert cfg.vehicle.cable_length == cfg.plant.cable_length == float(cable.rstrip("m"))
    assert cfg.vehicle.load_mass == cfg.plant.load_mass == 0.05
    assert cfg.controller.drag_ff_thrust_share == 0.5
    args = _command(path)
    assert args[args.index("--out") + 1] == f"configs/designed/{path.name}"


def test_px4_sih_profile_is_what_design_writes_today() -> None:
    # The one of the four that takes the hover retry (its first design hovers 0.040 m): a change
    # in the design's flow shows here before it reaches a firmware flight.
    from companion.design.profile import design_profile

    path = PACKAGE_CONFIGS / "designed" / "px4-sih_0.4m.yaml"
    args = _command(path)
    sets = [args[i + 1] for i, a in enumerate(args) if a == "--set"]
    base = args[args.index("--config") + 1]
    preset = args[args.index("--vehicle-preset") + 1]
    r = design_profile(load_config(base, sets, vehicle_preset=preset).config)
    shipped = load_config(str(path)).config.controller
    c = r.sections["controller"]
    assert c["gains"] == shipped.gains.model_dump()
    assert c["observer"]["k_d2"] == shipped.observer.k_d2 == 16.0
    assert c["reference_preview_s"] == shipped.reference_preview_s
    assert c["attitude_lead"] == shipped.attitude_lead
    assert c["drag_ff"] == shipped.drag_ff
