"""``companion plot LOG --autopilot-log FILE``: a PX4 ULog or ArduPilot DataFlash log overlaid on
the companion's flight log, aligned on the autopilot's boot clock.

The autopilot logs are written here byte by byte from the formats' specifications (pyulog has no
writer): ULog per the PX4 dev guide "ULog File Format" (header, flag bits 'B', formats 'F',
subscriptions 'A', data 'D'), DataFlash as ArduPilot writes it (0xA3 0x95, message type, payload;
FMT 128 describing itself and ATT "QccccCCCC" TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,
ErrRP,ErrYaw of libraries/AP_Logger/LogStructure.h). The companion's log is written by its own
FlightLog. The autopilot's boot clock is OFFSET_S ahead of the flight log's ``t``.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main as cli_main
from companion.runtime.aplog import AutopilotLogError, align, read_autopilot_log
from companion.runtime.flightlog import CycleRecord, FlightLog
from companion.runtime.logread import read_flightlog

ROOT = Path(__file__).resolve().parent.parent
OFFSET_S = 123.4567  # autopilot boot time at the flight log's t = 0
SP_LEAD_S = 0.15  # the companion's set point leads the attitude that follows it


def roll_pitch(t: np.ndarray | float) -> tuple:
    """A multi-sine attitude (deg): no period inside the test's span, so one correlation peak."""
    roll = 4.0 * np.sin(1.3 * t) + 2.0 * np.sin(3.7 * t + 0.4) + 1.0 * np.sin(0.31 * t)
    pitch = 3.0 * np.sin(0.9 * t + 1.0) + 1.5 * np.sin(5.1 * t)
    return roll, pitch


def quat_deg(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    r, p, y = (math.radians(a) / 2 for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def write_flight_log(path: Path, boot_clock: bool, t_end: float = 8.0, yaw: float = 30.0) -> None:
    fl = FlightLog(path)
    for k in range(int(t_end * 100)):
        t = k * 0.01
        r, p = roll_pitch(t)
        rs, ps = roll_pitch(t + SP_LEAD_S)
        rec = CycleRecord(t, "ENGAGED", "ok", "OFFBOARD", True, sent=True)
        rec.att_q = quat_deg(float(r), float(p), yaw)
        rec.sp_q = quat_deg(float(rs), float(ps), yaw)
        rec.sp_thrust = 0.5 + 0.01 * math.sin(t)
        if boot_clock:
            rec.ap_boot_ms = (t + OFFSET_S) * 1e3
        fl.write(rec)
    fl.close()


# -- ULog ----------------------------------------------------------------------------------------
def _ulog_msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def write_ulog(path: Path, t0: float, t1: float) -> None:
    """vehicle_attitude at 250 Hz, vehicle_attitude_setpoint at 100 Hz, boot clock [t0, t1] s."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", int(t0 * 1e6)))
    out += _ulog_msg("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    out += _ulog_msg("F", b"vehicle_attitude:uint64_t timestamp;float[4] q;")
    out += _ulog_msg(
        "F", b"vehicle_attitude_setpoint:uint64_t timestamp;float[4] q_d;float[3] thrust_body;"
    )
    out += _ulog_msg("I", bytes([len(b"char[5] sys_name")]) + b"char[5] sys_nameSIMUL")
    out += _ulog_msg("A", struct.pack("<BH", 0, 0) + b"vehicle_attitude")
    out += _ulog_msg("A", struct.pack("<BH", 0, 1) + b"vehicle_attitude_setpoint")
    events = [(t, 0) for t in np.arange(t0, t1, 0.004)] + [(t, 1) for t in np.arange(t0, t1, 0.01)]
    for tb, mid in sorted(events):
        tc = tb - OFFSET_S  # the flight log's time of this sample
        if mid == 0:
            r, p = roll_pitch(tc)
            q = quat_deg(float(r), float(p), 30.0)
            body = struct.pack("<Q4f", int(round(tb * 1e6)), *q)
        else:
            r, p = roll_pitch(tc + SP_LEAD_S)
            q = quat_deg(float(r), float(p), 30.0)
            thrust = 0.5 + 0.01 * math.sin(tc)
            body = struct.pack("<Q4f3f", int(round(tb * 1e6)), *q, 0.0, 0.0, -thrust)
        out += _ulog_msg("D", struct.pack("<H", mid) + body)
    path.write_bytes(bytes(out))


# -- DataFlash -----------------------------------------------------------------------------------
DF_HEAD = b"\xa3\x95"


def _df_fmt(type_id: int, name: str, fmt: str, cols: str, length: int) -> bytes:
    return (
        DF_HEAD
        + bytes([128])
        + struct.pack("<BB4s16s64s", type_id, length, name.encode(), fmt.encode(), cols.encode())
    )


CTUN_COLS = "TimeUS,ThI,ABst,ThO,ThH,DAlt,Alt,BAlt,DSAlt,SAlt,TAlt,DCRt,CRt"


def write_dataflash(
    path: Path, t0: float, t1: float, yaw_cd: int = 3000, ctun: bool = False
) -> None:
    """FMT, then ATT at 100 Hz (centi-degrees, yaw 0..360 as ArduPilot logs it: ``yaw_cd``) over
    the boot clock [t0, t1] s; with ``ctun`` also Copter's CTUN at 25 Hz ("Qffffffefffhh",
    ArduCopter/Log.cpp): ThI the flight log's thrust, ThO boosted by ABst = 1.02."""
    out = bytearray(_df_fmt(128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", 89))
    att_cols = "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw"
    out += _df_fmt(35, "ATT", "QccccCCCC", att_cols, 3 + struct.calcsize("<QhhhhHHHH"))
    if ctun:
        out += _df_fmt(36, "CTUN", "Qffffffefffhh", CTUN_COLS, 3 + struct.calcsize("<Q6fi3f2h"))
    for k, tb in enumerate(np.arange(t0, t1, 0.01)):
        tc = tb - OFFSET_S
        r, p = roll_pitch(tc)
        rs, ps = roll_pitch(tc + SP_LEAD_S)
        cd = [int(round(100 * float(a))) for a in (rs, r, ps, p)]
        us = int(round(tb * 1e6))
        out += DF_HEAD + bytes([35])
        out += struct.pack("<QhhhhHHHH", us, *cd, yaw_cd, yaw_cd, 1, 2)
        if ctun and k % 4 == 0:
            thi = 0.5 + 0.01 * math.sin(tc)
            body = struct.pack(
                "<Q6fi3f2h", us, thi, 1.02, thi * 1.02, 0.5, 1, 1, 100, 1, 1, 1, 0, 0
            )
            out += DF_HEAD + bytes([36]) + body
    path.write_bytes(bytes(out))


def _png_size(png: Path) -> tuple[int, int]:
    w, h = struct.unpack(">II", png.read_bytes()[16:24])  # the IHDR chunk
    return w, h


# -- tests ---------------------------------------------------------------------------------------
@pytest.fixture
def flight_log(tmp_path: Path) -> Path:
    p = tmp_path / "flight.csv"
    write_flight_log(p, boot_clock=True)
    return p


def test_ulog_boot_clock_alignment(flight_log: Path, tmp_path: Path) -> None:
    pytest.importorskip("pyulog")
    ul = tmp_path / "px4.ulg"
    write_ulog(ul, 110.0, 140.0)
    ap = read_autopilot_log(ul)
    assert ap.kind == "ulog" and len(ap.t_att) == 7500 and len(ap.t_sp) == 3000
    al = align(read_flightlog(flight_log), ap)
    assert al.method == "boot-clock"
    assert al.offset_s == pytest.approx(OFFSET_S, abs=1e-3)
    # The attitude alone finds the same offset (a check), to a fraction of the 10 ms grid.
    assert al.xcorr_offset_s == pytest.approx(OFFSET_S, abs=3e-3)
    assert al.att_rms_deg < 0.05 and al.sp_rms_deg < 0.05
    assert al.overlap_s == pytest.approx(7.99, abs=0.02)
    assert not al.notes


def test_alignment_without_boot_clock_column(tmp_path: Path) -> None:
    """An older flight log (no ap_boot_ms): the roll/pitch cross-correlation aligns it."""
    fl = tmp_path / "old.csv"
    write_flight_log(fl, boot_clock=False)
    df = tmp_path / "ap.bin"
    write_dataflash(df, 100.0, 150.0)
    al = align(read_flightlog(fl), read_autopilot_log(df))
    assert al.method == "attitude cross-correlation"
    assert al.offset_s == pytest.approx(OFFSET_S, abs=3e-3)
    assert al.att_rms_deg < 0.05  # centi-degree quantisation of ATT


def test_wrong_boot_clock_is_reported(tmp_path: Path) -> None:
    """A boot clock 0.5 s off (e.g. the autopilot rebooted) disagrees with the attitude: noted."""
    fl = tmp_path / "f.csv"
    write_flight_log(fl, boot_clock=True)
    data = read_flightlog(fl)
    data.num["ap_boot_ms"] = data.num["ap_boot_ms"] + 500.0
    df = tmp_path / "ap.bin"
    write_dataflash(df, 100.0, 150.0)
    al = align(data, read_autopilot_log(df))
    assert al.offset_s == pytest.approx(OFFSET_S + 0.5, abs=1e-3)
    assert al.xcorr_offset_s == pytest.approx(OFFSET_S, abs=3e-3)
    assert al.att_rms_deg > 1.0
    assert any("-500 ms" in n for n in al.notes)


def test_cli_plot_dataflash_overlay(
    flight_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    df = tmp_path / "00000042.BIN"
    write_dataflash(df, 100.0, 150.0)
    out = tmp_path / "fig"
    rc = cli_main(["plot", str(flight_log), "--out", str(out), "--autopilot-log", str(df)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "autopilot log: dataflash 00000042.BIN, offset 123.457 s (boot-clock)" in text
    png = out / "autopilot_overlay.png"
    assert png.exists() and png.stat().st_size > 20_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_plot_ulog_overlay_subprocess(flight_log: Path, tmp_path: Path) -> None:
    """The command as a user types it."""
    pytest.importorskip("pyulog")
    ul = tmp_path / "log_1.ulg"
    write_ulog(ul, 110.0, 140.0)
    out = tmp_path / "fig"
    res = subprocess.run(
        [sys.executable, "-m", "companion.cli", "plot", str(flight_log), "--out", str(out),
         "--autopilot-log", str(ul)],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "offset 123.457 s (boot-clock), cross-correlation 123.45" in res.stdout
    assert (out / "autopilot_overlay.png").stat().st_size > 20_000


def test_errors_are_one_line(
    flight_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    junk = tmp_path / "x.bin"
    junk.write_bytes(b"not a log at all")
    rc = cli_main(["plot", str(flight_log), "--out", str(tmp_path), "--autopilot-log", str(junk)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "neither a PX4 ULog" in err
    # Without pyulog a ULog is refused with the install hint (pyulog is an optional extra).
    ul = tmp_path / "a.ulg"
    write_ulog(ul, 110.0, 111.0)
    monkeypatch.setitem(sys.modules, "pyulog", None)
    with pytest.raises(AutopilotLogError, match=r"\[logs\]"):
        read_autopilot_log(ul)


def test_dataflash_yaw_wraps_as_the_companion_s_and_ctun_gives_the_thrust_panel(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """ArduPilot logs yaw 0..360 (330 deg here) where the companion has +-180 (-30 deg): both are
    wrapped alike, so they agree; CTUN's ThI is the companion's thrust, on its own clock."""
    fl = tmp_path / "f.csv"
    write_flight_log(fl, boot_clock=True, yaw=-30.0)
    df = tmp_path / "00000003.BIN"
    write_dataflash(df, 100.0, 150.0, yaw_cd=33000, ctun=True)
    ap = read_autopilot_log(df)
    assert ap.att_deg[:, 2] == pytest.approx(-30.0) and ap.sp_deg[:, 2] == pytest.approx(-30.0)
    assert ap.thrust is not None and ap.t_thrust is not None and ap.thrust_out is not None
    assert len(ap.t_thrust) == pytest.approx(len(ap.t_att) / 4, abs=1)
    assert ap.thrust_out == pytest.approx(1.02 * ap.thrust, rel=1e-6)
    al = align(read_flightlog(fl), ap)
    assert al.yaw_rms_deg is not None and al.yaw_rms_deg < 0.01
    assert al.thrust_rms is not None and al.thrust_rms < 1e-3
    out = tmp_path / "fig"
    assert cli_main(["plot", str(fl), "--out", str(out), "--autopilot-log", str(df)]) == 0
    text = capsys.readouterr().out
    assert "yaw RMS 0.000 deg" in text and "thrust sent vs logged 0.000" in text
    # Four panels (roll, pitch, yaw, thrust), as on a ULog; without CTUN three.
    w, h4 = _png_size(out / "autopilot_overlay.png")
    write_dataflash(df, 100.0, 150.0, yaw_cd=33000)
    assert read_autopilot_log(df).thrust is None
    assert cli_main(["plot", str(fl), "--out", str(out), "--autopilot-log", str(df)]) == 0
    w3, h3 = _png_size(out / "autopilot_overlay.png")
    assert w3 == w and h4 == pytest.approx(h3 * 4 / 3, rel=0.02)


def test_yaw_wrap_helpers() -> None:
    from companion.runtime.aplog import _break_wraps, wrap180

    assert wrap180(np.array([0.0, 179.0, 181.0, 330.0, 360.0, -190.0])) == pytest.approx(
        [0.0, 179.0, -179.0, -30.0, 0.0, 170.0]
    )
    y = _break_wraps(np.array([170.0, 179.0, -179.0, -170.0]))
    assert np.isnan(y[2]) and y[1] == 179.0 and y[3] == -170.0
