"""Flight-mode tables of PX4 and ArduPilot Copter and the DO_SET_MODE parameters."""

from __future__ import annotations

import pytest

from companion.mavlink import modes


@pytest.mark.parametrize(
    ("name", "custom"),
    [("offboard", 393216), ("posctl", 196608), ("hold", 50593792), ("land", (4 << 16) | (6 << 24))],
)
def test_px4_custom_mode_roundtrip(name: str, custom: int) -> None:
    assert modes.encode_custom_mode("px4", name) == custom
    assert modes.decode_custom_mode("px4", custom) == name


def test_px4_other_main_modes() -> None:
    assert modes.decode_custom_mode("px4", 1 << 16) == "manual"
    assert modes.decode_custom_mode("px4", 2 << 16) == "altctl"
    assert modes.decode_custom_mode("px4", 7 << 16) == "stabilized"
    assert modes.decode_custom_mode("px4", 99 << 16).startswith("unknown")


@pytest.mark.parametrize(
    ("name", "number"),
    [("stabilize", 0), ("alt_hold", 2), ("auto", 3), ("guided", 4), ("loiter", 5), ("rtl", 6),
     ("land", 9), ("poshold", 16), ("guided_nogps", 20)],
)  # fmt: skip
def test_ardupilot_numbers(name: str, number: int) -> None:
    assert modes.encode_custom_mode("ardupilot", name) == number
    assert modes.decode_custom_mode("ardupilot", number) == name


def test_app_names_map_to_each_autopilot() -> None:
    assert modes.encode_custom_mode("ardupilot", "offboard") == 4  # the companion's mode
    assert modes.encode_custom_mode("ardupilot", "hold") == 5
    assert modes.encode_custom_mode("ardupilot", "posctl") == 16
    assert modes.encode_custom_mode("px4", "guided") == 393216
    assert modes.companion_mode("px4") == "offboard"
    assert modes.companion_mode("ardupilot") == "guided"
    assert modes.is_companion_mode("ardupilot", "guided_nogps")
    assert not modes.is_companion_mode("px4", "posctl")
    with pytest.raises(ValueError):
        modes.encode_custom_mode("px4", "warp")


def test_set_mode_params() -> None:
    assert modes.set_mode_params("px4", "offboard", armed=False) == (1.0, 6.0, 0.0)
    assert modes.set_mode_params("px4", "hold", armed=True) == (129.0, 4.0, 3.0)
    assert modes.set_mode_params("ardupilot", "guided", armed=True) == (1.0, 4.0, 0.0)
    for ap in ("px4", "ardupilot"):
        for name in ("offboard", "posctl", "hold", "land"):
            p = modes.set_mode_params(ap, name, armed=True)
            assert modes.mode_from_set_mode_params(ap, *p) == modes.normalize_name(ap, name)
