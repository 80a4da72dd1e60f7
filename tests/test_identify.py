"""Issue 16, item 3: the identified inner loop (plant.inner_loop: identified), the identification
doublets, and ``companion identify`` recovering the known parameters of simulated flights."""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.config import ConfigError, load_config
from companion.config.core import AxisResponse, IdentifiedInnerLoop, IdentifyExcitation
from companion.control.excitation import Doublets
from companion.control.setpoint import Setpoint
from companion.geometry import body_z_of, euler_from_quat, quat_from_euler, tilt_of
from companion.model.airframe import Airframe
from companion.model.inner_loop.base import AttitudeTarget
from companion.model.inner_loop.identified import IdentifiedInnerLoopModel
from companion.runtime.flightlog import FlightLog
from companion.runtime.logread import read_flightlog
from companion.runtime.supervisor import Supervisor
from companion.sim.identify import IdentifyError, identify_flight
from companion.sim.offline import simulate
from companion.sim.scenarios import with_scenario

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

# The known vehicle: px4-sih's airframe behind an identified inner loop with these responses, a
# 0.55 m cable and 22 N of full thrust (true hover throttle 10.30 N / 22 N = 0.468, while the
# companion's thrust model says 0.515: the hold's integrator finds the true one).
KNOWN = {
    "roll": (7.0, 0.030),
    "pitch": (9.0, 0.020),
    "yaw": (3.0, 0.015),
    "thrust": (15.0, 0.010),
}
CABLE = 0.55
FULL_THRUST = 22.0
M_A = 1.05
TRUE_HOVER = M_A * 9.81 / FULL_THRUST


# plant.delays of the known flights: a 10 ms mocap latency (one frame per control cycle), an
# ideal telemetry and set-point path, no IMU noise (the presets' defaults are overridden).
MOCAP_LATENCY = 0.010
IDEAL = [
    "plant.delays.mocap_latency_s=0", "plant.delays.mocap_rate_hz=null",
    "plant.delays.attitude_delay_s=0", "plant.delays.attitude_rate_hz=null",
    "plant.delays.setpoint_delay_s=0", "plant.delays.attitude_noise_deg=0",
    "plant.delays.gyro_noise=[0,0,0]", "plant.delays.accel_noise=[0,0,0]",
]  # fmt: skip


def _known_sets() -> list[str]:
    out = ["controller.type=quad", "plant.inner_loop=identified", *IDEAL]
    out.append(f"plant.delays.mocap_latency_s={MOCAP_LATENCY}")
    for ax, (bw, d) in KNOWN.items():
        out += [f"plant.identified.{ax}.bandwidth_rad_s={bw}", f"plant.identified.{ax}.delay_s={d}"]
    return out + [
        f"plant.cable_length={CABLE}",
        f"vehicle.cable_length={CABLE}",
        f"plant.rigid_body.motor_thrust_max={FULL_THRUST / 4}",
    ]


def _fly(tmp: Path, name: str, config: str, preset: str, sets: list[str], scen: str) -> Path:
    cfg = load_config(config, [x for x in sets if not x.startswith("scenario.")],
                      vehicle_preset=preset).config  # fmt: skip
    cfg = with_scenario(cfg, scen, [x for x in sets if x.startswith("scenario.")])
    path = tmp / f"{name}.csv"
    log = FlightLog(path)
    try:
        res = simulate(cfg, flightlog=log)
    finally:
        log.close()
    assert not res.diverged, res.notes
    return path


@pytest.fixture(scope="module")
def known_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _fly(
        tmp_path_factory.mktemp("ident"), "known", "px4_mocap", "px4-sih", _known_sets(), "identify"
    )


# ----------------------------------------------------------------------- the model itself
@pytest.mark.parametrize("axis", ["roll", "pitch", "yaw", "thrust"])
def test_identified_model_step_has_the_configured_time_constant_and_delay(axis: str) -> None:
    bw, d = 6.0, 0.037
    cfg = IdentifiedInnerLoop(**{axis: AxisResponse(bandwidth_rad_s=bw, delay_s=d)})
    m = IdentifiedInnerLoopModel(cfg)
    m.reset((1.0, 0.0, 0.0, 0.0), 0.5)
    step = 0.1
    r, p, y = (step if axis == a else 0.0 for a in ("roll", "pitch", "yaw"))
    m.command(AttitudeTarget(quat_from_euler(r, p, y), 0.5 + (step if axis == "thrust" else 0.0)))
    h = 1e-4
    i = ("roll", "pitch", "yaw", "thrust").index(axis)
    t_move = t_63 = None
    for k in range(int(1.0 / h)):
        q, u, _ = m.step(h)
        x = (*euler_from_quat(q), u - 0.5)[i]
        if t_move is None and abs(x) > 1e-9:
            t_move = k * h
        if x >= (1 - math.exp(-1)) * step:
            t_63 = (k + 1) * h
            break
    assert t_move == pytest.approx(d, abs=2 * h)
    assert t_63 - d == pytest.approx(1.0 / bw, rel=0.01)
    # the other axes did not move
    for j in range(4):
        if j != i:
            assert abs((*euler_from_quat(q), u - 0.5)[j]) < 1e-12


def test_identified_needs_the_rigid_body() -> None:
    with pytest.raises(ConfigError, match="inner_loop: identified needs model: rigid-body"):
        load_config(None, ["plant.model=paper", "plant.inner_loop=identified"])


def test_identified_airframe_hovers_and_flies_the_commanded_tilt() -> None:
    cfg = load_config("px4_mocap", ["plant.inner_loop=identified"], vehicle_preset="px4-sih").config
    a = Airframe(cfg, disturbances=False)
    a.reset((0.0, 0.0, -1.0))
    hov = a.hover_throttle
    for _ in range(100):
        a.step(AttitudeTarget((1.0, 0.0, 0.0, 0.0), hov), 0.01)
    assert abs(a.plant.p_Q[2] - (-1.4)) < 1e-6  # holds its height on the hover throttle
    q5 = quat_from_euler(math.radians(5.0), 0.0, 0.0)
    for _ in range(100):
        a.step(AttitudeTarget(q5, hov), 0.01)
    roll = math.degrees(euler_from_quat(a.body().q)[0])
    assert roll == pytest.approx(5.0 * (1 - math.exp(-8.0 * 1.0)), abs=0.01)
    assert a.plant.v_Q[1] > 0.3  # rolling right accelerates east (NED y)


# ------------------------------------------------------------------------------ doublets
def test_doublets_schedule_and_amplitude() -> None:
    c = IdentifyExcitation(enabled=True, axes=["roll", "thrust"], start_s=1.0, doublet_s=0.4,
                           gap_s=0.6, repeats=2, amplitude_deg=4.0, thrust_fraction=0.1)  # fmt: skip
    d = Doublets(c)
    assert d.value(0.99) == (None, 0.0)
    assert d.value(1.1) == ("roll", 1.0)
    assert d.value(1.3) == ("roll", -1.0)
    assert d.value(1.5) == ("roll", 0.0)
    assert d.value(2.1) == ("thrust", 1.0)
    assert d.value(3.1) == ("roll", 1.0)  # second round
    assert d.value(c.duration_s + 0.01) == (None, 0.0)
    sp = Setpoint((1.0, 0.0, 0.0, 0.0), 0.5, 10.0, 0.0, False)
    roll_sp = d.apply(1.1, sp)
    assert math.degrees(euler_from_quat(roll_sp.q)[0]) == pytest.approx(4.0)
    assert roll_sp.thrust_norm == sp.thrust_norm
    thr = d.apply(2.3, sp)
    assert thr.thrust_norm == pytest.approx(0.45) and thr.thrust_n == pytest.approx(9.0)


def test_doublets_go_through_the_safety_gate() -> None:
    """At the tilt limit, a doublet cannot push the set point beyond it."""
    cfg = load_config("px4_mocap", vehicle_preset="px4-sih").config
    lim = cfg.limits.tilt_max_deg
    d = Doublets(IdentifyExcitation(enabled=True, axes=["roll"], start_s=0.0, amplitude_deg=8))
    q = quat_from_euler(math.radians(lim - 1.0), 0.0, 0.0)
    out = d.apply(0.1, Setpoint(q, 0.5, 10.0, lim - 1.0, False))
    assert math.degrees(tilt_of(body_z_of(out.q))) == pytest.approx(lim + 7.0, abs=1e-6)
    safe = Supervisor(cfg).gate(out)
    assert safe is not None and safe.modified
    assert math.degrees(tilt_of(body_z_of(safe.q))) == pytest.approx(lim, abs=1e-6)


# ----------------------------------------------------------------- identify, known vehicle
def test_identify_recovers_the_known_parameters(known_log: Path) -> None:
    res = identify_flight(read_flightlog(known_log), 1.0, 0.05)
    for ax in ("roll", "pitch", "yaw"):
        bw, d = KNOWN[ax]
        got_bw, got_d = res.inner[ax]
        assert got_bw == pytest.approx(bw, rel=0.10), ax
        assert got_d == pytest.approx(d, rel=0.10), ax
        assert res.attitude[ax].r2 > 0.99
    # Thrust from mocap accelerations (0.5 mm noise, 8 % doublets): bandwidth within 10 %,
    # delay within 5 ms.
    bw_t, d_t = res.inner["thrust"]
    assert bw_t == pytest.approx(KNOWN["thrust"][0], rel=0.10)
    assert abs(d_t - KNOWN["thrust"][1]) < 0.005
    assert res.hover_throttle == pytest.approx(TRUE_HOVER, rel=0.01)
    assert res.thrust_slope_ratio == pytest.approx(1.0, abs=0.05)  # linear: no curvature
    assert res.cable_length_m == pytest.approx(CABLE, rel=0.01)
    assert res.cable_spread_m < 0.01
    # The mocap tilt lags the reported attitude by the mocap latency (+-3 ms: the lag fit's
    # accuracy at 0.5 mm of mocap noise), which goes to plant.delays, not to the inner loop.
    assert res.mocap_latency_s == pytest.approx(MOCAP_LATENCY, abs=0.003)
    assert res.attitude_delay_s == 0.0
    assert res.attitude_noise_deg is None  # a clean telemetry: nothing to say about its noise


DF_HEAD = b"\xa3\x95"


def _df_fmt(type_id: int, name: str, fmt: str, cols: str, length: int) -> bytes:
    return (
        DF_HEAD
        + bytes([128])
        + struct.pack("<BB4s16s64s", type_id, length, name.encode(), fmt.encode(), cols.encode())
    )


def _write_dataflash(path: Path, t: np.ndarray, sp_deg: np.ndarray, att_deg: np.ndarray) -> None:
    """An ArduPilot DataFlash log (FMT + ATT, centi-degrees, yaw 0..360) of the autopilot's own
    set point and attitude estimate at boot-clock times ``t`` (s)."""
    out = bytearray(_df_fmt(128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", 89))
    cols = "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw"
    out += _df_fmt(35, "ATT", "QccccCCCC", cols, 3 + struct.calcsize("<QhhhhHHHH"))
    for k in range(t.size):
        s, a = sp_deg[k], att_deg[k]
        rp = [int(round(100 * float(x))) for x in (s[0], a[0], s[1], a[1])]
        yaw = [int(round(100 * (float(x) % 360.0))) % 36000 for x in (s[2], a[2])]
        out += (
            DF_HEAD
            + bytes([35])
            + struct.pack("<QhhhhHHHH", int(round(t[k] * 1e6)), *rp, *yaw, 0, 0)
        )
    path.write_bytes(bytes(out))


def test_identify_with_the_autopilot_log_splits_the_telemetry_delay(
    known_log: Path, tmp_path: Path
) -> None:
    """The known flight with its reported attitude made 10 ms late (a telemetry delay), and the
    autopilot's own DataFlash log of set point and attitude on its boot clock: the inner loop
    comes from the autopilot's log, the 10 ms goes to the telemetry and the flight's 10 ms mocap
    latency to mocap."""
    from companion.runtime.aplog import euler_deg

    data = read_flightlog(known_log)
    t = data.t
    sp = np.column_stack([data.col(f"sp_q{a}") for a in "wxyz"])
    att = np.column_stack([data.col(f"att_q{a}") for a in "wxyz"])
    _write_dataflash(tmp_path / "ap.bin", t, euler_deg(sp), euler_deg(att))
    late = tmp_path / "late.csv"
    lines = known_log.read_text().splitlines()
    header = lines[0].split(",")
    idx = [header.index(f"att_q{a}") for a in "wxyz"]
    shifted = np.column_stack([np.interp(t - 0.010, t, att[:, j]) for j in range(4)])
    rows = [lines[0]]
    for k, line in enumerate(lines[1:]):
        cells = line.split(",")
        for j, i in enumerate(idx):
            cells[i] = f"{shifted[k, j]:.9g}"
        rows.append(",".join(cells))
    late.write_text("\n".join(rows) + "\n")
    out = tmp_path / "vehicle.yaml"
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "identify", str(late), "--autopilot-log",
         str(tmp_path / "ap.bin"), "--config", "px4_mocap", "--vehicle-preset", "px4-sih",
         "--out", str(out)],
        capture_output=True, text=True, env=ENV, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    ident, delays = doc["plant"]["identified"], doc["plant"]["delays"]
    for ax in ("roll", "pitch"):
        bw, d = KNOWN[ax]
        assert ident[ax]["bandwidth_rad_s"] == pytest.approx(bw, rel=0.10)
        assert ident[ax]["delay_s"] == pytest.approx(d, rel=0.10)
    assert delays["attitude_delay_s"] == pytest.approx(0.010, rel=0.10)
    assert delays["mocap_latency_s"] == pytest.approx(MOCAP_LATENCY, abs=0.003)
    assert doc["identify"]["autopilot_log"].endswith("ap.bin")


def test_identify_cli_writes_a_vehicle_file_that_sim_flies(known_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "vehicle.yaml"
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "identify", str(known_log), "--config",
         "px4_mocap", "--vehicle-preset", "px4-sih", "--out", str(out), "--json"],
        capture_output=True, text=True, env=ENV, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    printed = json.loads(r.stdout)
    doc = yaml.safe_load(out.read_text())
    assert printed["plant"] == doc["plant"]
    assert doc["plant"]["model"] == "rigid-body" and doc["plant"]["inner_loop"] == "identified"
    assert doc["plant"]["identified"]["roll"]["bandwidth_rad_s"] == pytest.approx(7.0, rel=0.1)
    assert doc["plant"]["identified"]["pitch"]["delay_s"] == pytest.approx(0.02, rel=0.1)
    assert doc["vehicle"]["cable_length"] == pytest.approx(CABLE, rel=0.01)
    assert doc["thrust_model"]["hover_throttle"] == pytest.approx(TRUE_HOVER, rel=0.01)
    assert doc["plant"]["rigid_body"]["motor_thrust_max"] == pytest.approx(
        FULL_THRUST / 4, rel=0.01
    )
    assert doc["identify"]["fits"]["telemetry roll"]["r2"] > 0.99
    # The file loads as a layer and the simulator flies it.
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "sim", "--config", "px4_mocap", "--vehicle",
         str(out), "--scenario", "hover", "--duration", "8", "--json"],
        capture_output=True, text=True, env=ENV, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert not m["diverged"] and m["rmse_steady_m"] < 0.1


def _identify_cli(log: Path, tmp: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "companion.cli", "identify", str(log), "--config", "px4_mocap",
         "--vehicle-preset", "px4-sih", "--out", str(tmp / "v.yaml")],
        capture_output=True, text=True, env=ENV, timeout=120,
    )  # fmt: skip


def test_identify_refuses_a_log_without_the_columns(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("t,phase,p_L_x\n0.0,ENGAGED,0\n0.01,ENGAGED,0\n")
    r = _identify_cli(bad, tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "no column sp_qw" in lines[0]
    assert not (tmp_path / "v.yaml").exists()


def test_identify_refuses_a_flight_without_excitation(tmp_path: Path) -> None:
    """A calm hold (no doublets, no noise or disturbance to move the set point) does not excite
    the inner loop enough to fit it. (With 0.5 mm mocap noise the quad baseline's set point
    chatters by 1.3 deg rms, which is excitation enough.)"""
    sets = ["controller.type=quad", "scenario.identify.enabled=false", "scenario.duration=10",
            "sim.mocap_noise_m=0", "scenario.disturbances=false", *IDEAL]  # fmt: skip
    log = _fly(tmp_path, "hold", "px4_mocap", "px4-sih", sets, "identify")
    with pytest.raises(IdentifyError, match="too little excitation on roll"):
        identify_flight(read_flightlog(log), 1.0, 0.05)
    r = _identify_cli(log, tmp_path)
    assert r.returncode == 2 and "too little excitation on roll" in r.stderr
    assert r.stderr.count("\n") == 1


def test_identify_refuses_a_log_with_no_hover() -> None:
    class _Data:  # a flight-log-shaped object: a fast straight pass, excited, never at rest
        def __init__(self) -> None:
            n = 1500
            t = np.arange(n) * 0.01
            roll = np.radians(3.0) * np.sign(np.sin(3.0 * t))
            self.num = {"t": t, "sp_thrust": np.full(n, 0.5)}
            for name, r in (("sp_q", roll), ("att_q", roll)):
                q = np.array([quat_from_euler(x, x, 0.0) for x in r])
                for j, a in enumerate("wxyz"):
                    self.num[f"{name}{a}"] = q[:, j]
            for b, off in (("Q", 0.0), ("L", 0.4)):
                for a in "xyz":
                    self.num[f"p_{b}_{a}"] = (2.0 * t if a == "x" else 0.0 * t) + (
                        off if a == "z" else 0
                    )
            self.text = {}
            self.t = t

        def col(self, c: str) -> np.ndarray:
            return self.num[c]

        def vec(self, c: str) -> np.ndarray:
            return np.column_stack(
                [self.num.get(f"{c}_{a}", np.full(self.t.size, np.nan)) for a in "xyz"]
            )

    with pytest.raises(IdentifyError, match="no hover segment"):
        identify_flight(_Data(), 1.0, 0.05)


def test_identify_sees_a_curved_thrust(tmp_path: Path) -> None:
    """PX4 with a rotor curve T = 20 N (0.5 u + 0.5 u^2) and no THR_MDL_FAC: hover at 0.631,
    and the doublets' slope 1.39 x the line through zero (e = 0.5)."""
    from companion.sim.identify import thrust_expo_of

    sets = ["controller.type=quad", "plant.inner_loop=px4", "plant.rigid_body.thrust_expo=0.5",
            *IDEAL]  # fmt: skip
    log = _fly(tmp_path, "expo", "px4_mocap", "px4-sih", sets, "identify")
    res = identify_flight(read_flightlog(log), 1.0, 0.05)
    u = (-1.0 + math.sqrt(1.0 + 4.0 * 10.3005 / 10.0)) / 2.0
    assert res.hover_throttle == pytest.approx(u, rel=0.01)
    assert res.thrust_slope_ratio == pytest.approx((0.5 + u) / (0.5 + 0.5 * u), rel=0.05)
    assert thrust_expo_of(res.thrust_slope_ratio, res.hover_throttle) == pytest.approx(
        0.5, abs=0.05
    )
    assert any("not linear in the throttle" in n for n in res.notes)


def test_identify_through_the_presets_delays_and_estimator_noise(tmp_path: Path) -> None:
    """px4-sih's plant.delays as the preset sets them (mocap 8 ms at 120 Hz, telemetry 50 Hz +
    4 ms, set point 4 ms, EKF attitude error 1.5 deg rms, IMU noise) and px4_mocap's own
    set-point lead: the reported attitude is too noisy to fit against 4 deg doublets (R^2 ~0.6),
    so roll and pitch come from the mocap tilt. Bandwidths within 10 %; the delay is what the
    loop's own (the vehicle's and the 4 ms set point's: the mocap stamps split the mocap path's
    age off)."""
    sets = [x for x in _known_sets() if not x.startswith("plant.delays")]
    log = _fly(tmp_path, "preset", "px4_mocap", "px4-sih", sets, "identify")
    res = identify_flight(read_flightlog(log), 1.0, 0.05)
    assert set(res.via_mocap) == {"roll", "pitch"}
    assert any("too noisy" in n for n in res.notes)
    # what the telemetry fit leaves unexplained is the preset's 1.5 deg estimate error
    assert res.attitude_noise_deg == pytest.approx(1.5, rel=0.15)
    for ax in ("roll", "pitch"):
        bw, d = KNOWN[ax]
        assert res.via_mocap[ax].r2 > 0.95
        assert res.inner[ax][0] == pytest.approx(bw, rel=0.10), ax
        # the mocap exposure stamps take the mocap path's age out: the loop's own delay is the
        # vehicle's plus the preset's 4 ms set-point transport
        assert res.inner[ax][1] == pytest.approx(d + 0.004, rel=0.10), ax
    assert res.mocap_latency_s == pytest.approx(0.008, rel=0.10)
    assert res.hover_throttle == pytest.approx(TRUE_HOVER, rel=0.01)


# ---------------------------------------------------- the firmware models' equivalent loop
@pytest.mark.parametrize(
    ("config", "preset", "inner"),
    [("px4_mocap", "px4-sih", "px4"), ("ardupilot_mocap", "ardupilot-quad", "ardupilot")],
)
def test_identify_gives_the_firmware_models_equivalent_loop(
    tmp_path: Path, config: str, preset: str, inner: str
) -> None:
    """The PX4 and ArduPilot inner-loop models are not first order + delay: identify fits the
    second order from the flight's doublets (telemetry R^2 >= 0.99), and it agrees with
    design/inner.py's fit to the same model's 3 deg step (w and zeta within 10 %, delay within
    10 ms; px4 on px4-sih 9.9 / 0.92 / 41-46 ms against 10.4 / 1.00 / 48 ms); the first-order
    equivalent stays reported; the hover throttle is the vehicle's."""
    from companion.design.inner import attitude_response

    log = _fly(tmp_path, inner, config, preset,
               ["controller.type=quad", f"plant.inner_loop={inner}", *IDEAL], "identify")  # fmt: skip
    cfg = load_config(config, vehicle_preset=preset).config
    res = identify_flight(read_flightlog(log), cfg.vehicle.quad_mass, cfg.vehicle.load_mass)
    step = attitude_response(load_config(config, [f"plant.inner_loop={inner}"],
                                         vehicle_preset=preset).config)  # fmt: skip
    for ax in ("roll", "pitch"):
        assert res.attitude[ax].r2 >= 0.99  # the first-order equivalent, reported
        assert res.second[f"telemetry {ax}"].r2 >= 0.99
        assert res.inner[ax][0] == pytest.approx(step.bandwidth_rad_s, rel=0.10), ax
        assert res.damping[ax] == pytest.approx(step.zeta, rel=0.10), ax
        assert abs(res.inner[ax][1] - step.delay_s) < 0.010, ax
    # roll and pitch of a symmetric X frame agree
    assert res.inner["roll"][0] == pytest.approx(res.inner["pitch"][0], rel=0.05)
    a = Airframe(load_config(config, [f"plant.inner_loop={inner}"], vehicle_preset=preset).config)
    assert res.hover_throttle == pytest.approx(a.hover_throttle, rel=0.01)


# --------------------------------------------------------------------- end to end, real processes
def test_identification_mission_end_to_end(tmp_path: Path) -> None:
    """companion demo: the simulated MAVLink vehicle (identified inner loop, roll 7 rad/s 30 ms,
    pitch 9 rad/s 20 ms; px4-sih's plant.delays: mocap 8 ms at 120 Hz, ATTITUDE_QUATERNION at
    50 Hz + 4 ms, set point 4 ms; no estimator noise) and companion run flying the
    identification mission (quad baseline hold + doublets from mission.identify) as two
    processes over loopback; then identify on the flight log. The companion sees the loop
    through those delays: set point -> reported attitude is the vehicle's 30/20 ms plus
    10-30 ms (measured 16.6), of which the mocap tilt's lead splits off the telemetry's share."""
    sets = [
        "controller.type=quad", "mission.identify.enabled=true", "mission.identify.repeats=1",
        "mission.reference.kind=hover", "mission.relative=true", "mission.blend_s=1.0",
        "plant.inner_loop=identified",
        "plant.identified.roll.bandwidth_rad_s=7", "plant.identified.roll.delay_s=0.03",
        "plant.identified.pitch.bandwidth_rad_s=9", "plant.identified.pitch.delay_s=0.02",
        "plant.delays.attitude_noise_deg=0", "plant.delays.gyro_noise=[0,0,0]",
        "plant.delays.accel_noise=[0,0,0]",
    ]  # fmt: skip
    cmd = [sys.executable, "-m", "companion.cli", "demo", "--no-plot", "--duration", "16",
           "--out", str(tmp_path), "--json"]  # fmt: skip
    for s in sets:
        cmd += ["--set", s]
    r = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=90)
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["result"] == "DONE", summary.get("reason")
    assert summary["aborts"] == 0
    log = Path(summary["log_path"])
    res = identify_flight(read_flightlog(log), 1.0, 0.05)
    for ax, (bw, d) in (("roll", (7.0, 0.030)), ("pitch", (9.0, 0.020))):
        assert res.inner[ax][0] == pytest.approx(bw, rel=0.10), ax
        assert res.attitude[ax].r2 > 0.99
        # The companion's view: never earlier than the vehicle's own delay, plus transport and
        # 50 Hz sampling (16.6 ms on a quiet host; 8.6 ms seen on one clean-clone run, and a
        # loaded 2-core CI host adds its late cycles: a 100 Hz cycle is 10 ms).
        assert d <= res.attitude[ax].delay_s <= d + 0.045, ax
        assert d <= res.inner[ax][1] <= res.attitude[ax].delay_s, ax
    assert 0.0 <= res.attitude_delay_s <= 0.015
    assert res.cable_length_m == pytest.approx(0.4, rel=0.01)
    assert res.hover_throttle == pytest.approx(10.30 / 20.0, rel=0.02)


# ------------------------------------------------------------------ second order (issue 16, item 3)
def test_identified_model_second_order_step_matches_the_closed_form() -> None:
    """plant.identified.<axis>.damping makes the axis second order after its delay: the model's
    step is design/inner.py's closed-form step of the same w, zeta, d (to 1e-6)."""
    from companion.design.inner import second_order_step

    w, z, d = 10.4, 0.8, 0.048
    cfg = IdentifiedInnerLoop(roll=AxisResponse(bandwidth_rad_s=w, delay_s=d, damping=z))
    m = IdentifiedInnerLoopModel(cfg)
    m.reset((1.0, 0.0, 0.0, 0.0), 0.5)
    step = 0.05
    m.command(AttitudeTarget(quat_from_euler(step, 0.0, 0.0), 0.5))
    h = 1e-3
    t = np.arange(1, 801) * h
    y = np.array([euler_from_quat(m.step(h)[0])[0] / step for _ in t])
    assert np.max(np.abs(y - second_order_step(t, w, z, d))) < 1e-6
    assert y.max() > 1.01  # underdamped: it overshoots, a first order cannot


def test_old_vehicle_files_stay_first_order() -> None:
    assert AxisResponse().damping is None
    with pytest.raises(ConfigError, match="damping"):
        load_config(None, ["plant.identified.roll.damping=0"])


def test_design_reads_the_identified_second_order() -> None:
    from companion.design.inner import attitude_response

    sets = ["plant.inner_loop=identified", "plant.identified.roll.bandwidth_rad_s=9",
            "plant.identified.roll.damping=0.8", "plant.identified.roll.delay_s=0.05",
            "plant.identified.pitch.bandwidth_rad_s=10", "plant.identified.pitch.damping=1.0",
            "plant.identified.pitch.delay_s=0.04"]  # fmt: skip
    r = attitude_response(load_config("px4_mocap", sets, vehicle_preset="px4-sih").config)
    assert (r.bandwidth_rad_s, r.zeta, r.delay_s) == (9.0, 0.8, 0.05)
    # a file without damping (written before it existed): first order, as before
    old = [x for x in sets if "damping" not in x]
    r1 = attitude_response(load_config("px4_mocap", old, vehicle_preset="px4-sih").config)
    assert (r1.bandwidth_rad_s, r1.zeta, r1.delay_s) == (9.0, None, 0.05)


# The known second-order vehicles: each preset's airframe, delays (mocap 8 ms at 120 Hz,
# telemetry at 50 Hz + 3-4 ms, set point 3-4 ms) and IMU / estimator noise, behind an identified
# inner loop of these roll/pitch responses (w rad/s, zeta, delay s).
SECOND = {
    "px4-sih": ("px4_mocap", (10.4, 1.0, 0.048)),
    "ardupilot-quad": ("ardupilot_mocap", (13.6, 0.7, 0.017)),
    "ardupilot-quad slow": ("ardupilot_mocap", (6.0, 0.6, 0.030)),  # another bandwidth, via --set
}


def _second_sets(w: float, z: float, d: float) -> list[str]:
    out = ["controller.type=quad", "plant.inner_loop=identified"]
    for ax in ("roll", "pitch"):
        out += [f"plant.identified.{ax}.bandwidth_rad_s={w}", f"plant.identified.{ax}.damping={z}",
                f"plant.identified.{ax}.delay_s={d}"]  # fmt: skip
    return out


@pytest.mark.parametrize("name", list(SECOND))
def test_identify_recovers_a_second_order_loop_and_the_latencies(tmp_path: Path, name: str) -> None:
    """Natural frequency, damping and the loop's own delay (the vehicle's plus the set-point
    transport: both act on the set point) within 10 %; the mocap latency (from the exposure
    stamps) within 10 %; the telemetry delay within its fit's resolution (the reported attitude
    is the estimator's, noisy on px4-sih, and read at 50 Hz); hover throttle and cable within 1 %."""
    config, (w, z, d) = SECOND[name]
    preset = name.split()[0]
    log = _fly(tmp_path, "so", config, preset, _second_sets(w, z, d), "identify")
    cfg = load_config(config, vehicle_preset=preset).config
    dl = cfg.plant.delays
    res = identify_flight(read_flightlog(log), cfg.vehicle.quad_mass, cfg.vehicle.load_mass)
    for ax in ("roll", "pitch"):
        bw, dd = res.inner[ax]
        assert bw == pytest.approx(w, rel=0.10), (ax, res.inner, res.damping)
        assert res.damping[ax] == pytest.approx(z, rel=0.10), (ax, res.damping)
        assert dd == pytest.approx(d + dl.setpoint_delay_s, rel=0.10), (ax, res.inner)
        # every written parameter has its 1-sigma, and the truth is within 4 of them
        assert abs(bw - w) < 4 * res.sigma[f"{ax}.bandwidth_rad_s"] + 0.02 * w
    assert res.mocap_latency_s == pytest.approx(dl.mocap_latency_s, rel=0.10)
    assert abs(res.attitude_delay_s - dl.attitude_delay_s) < 0.012
    a = Airframe(load_config(config, _second_sets(w, z, d), vehicle_preset=preset).config)
    assert res.hover_throttle == pytest.approx(a.hover_throttle, rel=0.01)
    assert res.cable_length_m == pytest.approx(cfg.vehicle.cable_length, rel=0.01)


@pytest.mark.slow
@pytest.mark.parametrize(
    "config,preset", [("ardupilot_mocap", "ardupilot-quad"), ("px4_mocap", "px4-sih")]
)
def test_identify_design_fly_meets_the_circle_on_the_true_vehicle(
    tmp_path: Path, config: str, preset: str
) -> None:
    """Issue 16's Done-when: each preset (its delays, noise and inner-loop model), identified
    from the quad baseline's identification flight, designed from the identified vehicle file
    over the preset, flown on the TRUE vehicle: mission-circle engaged over 3 s at <= 0.10 m and
    better than quad (docs/bringup.md's table). px4-sih: the design feeds forward the identified
    drag (SIH_KDV 1.0), and the telemetry delay it cannot determine is the preset's."""
    sys.path.insert(0, str(ROOT / "tools"))
    from identify_design import run

    out = run(config, preset, [], 2, tmp_path)
    if preset == "ardupilot-quad":
        assert out["identified"]["roll"]["damping"] == pytest.approx(1.07, rel=0.10)
    else:
        assert out["body_drag"]["written"]
        assert out["drag_ff"] == pytest.approx(out["body_drag_true"], rel=0.10)
        assert "attitude_delay_s" not in out["delays"]
    c, q = out["circle_true"], out["circle_true_quad"]
    assert not c["diverged"] and c["rmse_steady_m"] <= 0.10
    assert c["rmse_steady_m"] < q["rmse_steady_m"]
    assert not out["hover_true"]["diverged"] and out["hover_true"]["rmse_steady_m"] <= 0.05


# ------------------------------------------------------------------------- the body drag
# The true drag of each flight: the preset's (px4-sih: SIH_KDV 1.0 N/(m/s)) and ones that differ
# from the preset's, so that the fit cannot be the preset read back.
DRAG = {
    "px4-sih": ("px4_mocap", "px4-sih", []),
    "px4-sih 0.5": ("px4_mocap", "px4-sih", ["plant.rigid_body.body_drag=0.5"]),
    "ardupilot-quad 1.6": ("ardupilot_mocap", "ardupilot-quad", ["plant.rigid_body.body_drag=1.6"]),
}


@pytest.mark.parametrize("name", list(DRAG))
def test_identify_recovers_the_body_drag_and_design_reads_it(tmp_path: Path, name: str) -> None:
    """The identification mission's legs (up to 1.5 m/s after the doublets) give the body drag
    within 10 % of the truth, from the horizontal force balance; identify writes it to
    plant.rigid_body.body_drag (with its 1-sigma and fit in the identify block), and a design
    from the vehicle file over the preset feeds forward the identified drag, not the preset's."""
    from companion.commands.identify import vehicle_document
    from companion.design.profile import body_drag, design_profile

    config, preset, sets = DRAG[name]
    true = load_config(config, sets, vehicle_preset=preset).config
    c_true = true.plant.rigid_body.body_drag
    log = _fly(tmp_path, "drag", config, preset, ["controller.type=quad", *sets], "identify")
    v = true.vehicle
    res = identify_flight(read_flightlog(log), v.quad_mass, v.load_mass, v.gravity)
    assert res.drag is not None and res.body_drag_written, res.notes
    print(f"{name}: true {c_true}: {res.drag.line()}")
    assert res.drag.drag_n_per_ms == pytest.approx(c_true, rel=0.10), res.drag.line()
    assert res.drag.speed_max > 1.0  # the legs, not the doublets' drift
    assert abs(res.drag.drag_n_per_ms - c_true) < 4 * res.drag.sigma + 0.02 * c_true
    doc = vehicle_document(res, true, str(log), None)
    written = doc["plant"]["rigid_body"]["body_drag"]
    assert written == pytest.approx(res.drag.drag_n_per_ms, rel=5e-3)  # 3 digits
    assert doc["identify"]["body_drag"]["written"] is True
    assert doc["identify"]["sigma"]["body_drag"] == pytest.approx(res.drag.sigma, rel=0.01)
    vfile = tmp_path / "vehicle.yaml"
    vfile.write_text(yaml.safe_dump(doc, sort_keys=False))
    id_cfg = load_config(config, [], vehicle_preset=preset, vehicle_file=vfile).config
    assert body_drag(id_cfg) == written
    if sets:  # the preset below the file says otherwise: the design must not see it
        assert abs(load_config(config, vehicle_preset=preset).config.plant.rigid_body.body_drag
                   - written) > 0.2 * c_true  # fmt: skip
    assert design_profile(id_cfg).sections["controller"]["drag_ff"] == written
    if name == "px4-sih":
        # Its own preset (PX4 model, SIH's IMU noise, EKF error 1.5 deg): the telemetry delay's
        # fit is too uncertain to write (1-sigma above 10 ms; 34 +- 23 ms for a true 4 ms):
        # reported, left out of plant.delays, so the deployment's value stands.
        assert not res.attitude_delay_written and res.sigma["attitude_delay_s"] > 0.01
        assert "attitude_delay_s" not in doc["plant"]["delays"]
        assert doc["identify"]["attitude_delay"]["written"] is False
        assert id_cfg.plant.delays.attitude_delay_s == true.plant.delays.attitude_delay_s


def test_identify_without_the_legs_does_not_write_a_drag(tmp_path: Path) -> None:
    """A hold with doublets only (no horizontal speed): the drag is reported, not written, and
    the note says to fly the legs; the other fits are unaffected."""
    from companion.commands.identify import vehicle_document

    sets = ["controller.type=quad", "scenario.reference.kind=hover",
            "scenario.reference.point=[0,0,-1]", "scenario.duration=30"]  # fmt: skip
    log = _fly(tmp_path, "hold", "ardupilot_mocap", "ardupilot-quad", sets, "identify")
    cfg = load_config("ardupilot_mocap", vehicle_preset="ardupilot-quad").config
    v = cfg.vehicle
    res = identify_flight(read_flightlog(log), v.quad_mass, v.load_mass, v.gravity)
    assert res.drag is not None and not res.body_drag_written
    assert res.drag.speed_max < 0.8
    assert any("legs" in n and "body drag" in n for n in res.notes), res.notes
    doc = vehicle_document(res, cfg, str(log), None)
    assert "body_drag" not in doc["plant"]["rigid_body"]
    assert doc["identify"]["body_drag"]["written"] is False
