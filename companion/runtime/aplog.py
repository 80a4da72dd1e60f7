"""The autopilot's own log beside the companion's: read a PX4 ULog or an ArduPilot DataFlash
``.bin``, align it with a flight log on the autopilot's boot clock, overlay set point and attitude.

- ULog (PX4 dev guide "ULog File Format"; read with pyulog, the optional extra ``[logs]``):
  ``vehicle_attitude.q`` (the EKF's attitude) and ``vehicle_attitude_setpoint.q_d`` /
  ``thrust_body[2]`` (what the attitude controller was asked for, i.e. the companion's
  SET_ATTITUDE_TARGET as PX4's mavlink_receiver published it), timestamps in us since boot.
- DataFlash (read with pymavlink's ``DFReader``): ``ATT`` (``TimeUS``, ``DesRoll``/``Roll``,
  ``DesPitch``/``Pitch``, ``DesYaw``/``Yaw`` in degrees; AP_AHRS's Write_Attitude,
  libraries/AP_AHRS/AP_AHRS_Logging.cpp), TimeUS in us since boot (AP_HAL::micros64); the
  yaw is logged 0..360 (wrap_360) and is wrapped to (-180, 180] here, as the companion's is. Copter's
  ``CTUN`` (``ThI`` the throttle the attitude controller was given, i.e. the companion's thrust;
  ``ThO`` the motors' throttle after the angle boost ``ABst``; ArduCopter/Log.cpp
  Log_Write_Control_Tuning) gives the thrust panel.

Both autopilots stamp their MAVLink ``time_boot_ms`` from the same boot clock, so the flight log's
``ap_boot_ms`` (the autopilot boot time of each row, estimated by the link from
ATTITUDE_QUATERNION) places every row on the log's time axis. A flight log without it (older
versions) is aligned by cross-correlating the roll and pitch the companion received with the
log's; with it, the cross-correlation is a check of the boot-clock alignment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .logread import FlightLogData

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"


class AutopilotLogError(ValueError):
    """The file cannot be read as an autopilot log; ``str()`` is one line."""


@dataclass
class AutopilotLog:
    """Attitude estimate and attitude set point of an autopilot log (boot clock, s; degrees)."""

    path: Path
    kind: str  # "ulog" | "dataflash"
    t_att: np.ndarray
    att_deg: np.ndarray  # (n, 3) roll, pitch, yaw
    t_sp: np.ndarray
    sp_deg: np.ndarray  # (m, 3)
    thrust: np.ndarray | None = None  # normalised thrust set point, on t_thrust
    t_thrust: np.ndarray | None = None  # None: on t_sp
    thrust_out: np.ndarray | None = None  # DataFlash CTUN.ThO: the motors' throttle, boosted
    thrust_label: str = "autopilot thrust set point"


@dataclass
class Alignment:
    """Flight-log time ``t`` -> autopilot boot time ``t + offset_s``."""

    offset_s: float
    method: str  # "boot-clock" (flight log ap_boot_ms) | "attitude cross-correlation"
    xcorr_offset_s: float | None  # the cross-correlation's own offset (a check), None if no overlap
    att_rms_deg: float | None  # roll/pitch RMS, companion-received vs log estimate, aligned
    sp_rms_deg: float | None  # roll/pitch RMS, companion's set point vs log's set point
    overlap_s: float
    notes: list[str] = field(default_factory=list)
    yaw_rms_deg: float | None = None  # yaw, companion-received vs log estimate (wrapped difference)
    thrust_rms: float | None = None  # companion's sent thrust vs the log's thrust set point (0-1)


def wrap180(deg: np.ndarray) -> np.ndarray:
    """Angles in degrees wrapped to [-180, 180) (ArduPilot logs yaw 0..360)."""
    return (np.asarray(deg, dtype=float) + 180.0) % 360.0 - 180.0


def _break_wraps(y: np.ndarray) -> np.ndarray:
    """``y`` (deg) with NaN where it wraps by more than 180 deg between samples, so a plotted
    line does not cross the axis at each +-180 wrap."""
    out = np.asarray(y, dtype=float).copy()
    jump = np.abs(np.diff(out)) > 180.0
    out[1:][jump] = np.nan
    return out


def euler_deg(q: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (w, x, y, z) -> (n, 3) roll, pitch, yaw in degrees (ZYX)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(np.column_stack([roll, pitch, yaw]))


def _quat_cols(data: FlightLogData, name: str) -> np.ndarray:
    """The flight log's quaternion columns ``{name}w`` ... ``{name}z`` as (n, 4)."""
    return np.column_stack([data.col(f"{name}{a}") for a in "wxyz"])


def read_autopilot_log(path: str | Path) -> AutopilotLog:
    """A ULog or DataFlash file by its magic bytes; :class:`AutopilotLogError` otherwise."""
    p = Path(path)
    try:
        head = p.open("rb").read(8)
    except OSError as exc:
        raise AutopilotLogError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    if head.startswith(ULOG_MAGIC):
        return _read_ulog(p)
    if head.startswith(DATAFLASH_MAGIC):
        return _read_dataflash(p)
    raise AutopilotLogError(
        f"{p}: neither a PX4 ULog (.ulg) nor an ArduPilot DataFlash log (.bin): "
        f"starts with {head[:4]!r}"
    )


def _read_ulog(p: Path) -> AutopilotLog:
    try:
        from pyulog import ULog
    except ImportError as exc:
        raise AutopilotLogError(
            "reading a PX4 ULog needs pyulog: python -m pip install 'slung-load-companion[logs]'"
            " (or pip install pyulog)"
        ) from exc
    try:
        ul = ULog(str(p), ["vehicle_attitude", "vehicle_attitude_setpoint"])
    except Exception as exc:  # pyulog raises several types on a corrupt file
        raise AutopilotLogError(f"{p}: not a readable ULog: {exc}") from exc
    topics = {d.name: d for d in ul.data_list if d.multi_id == 0}
    if "vehicle_attitude" not in topics:
        raise AutopilotLogError(f"{p}: no vehicle_attitude topic in this ULog")
    att = topics["vehicle_attitude"].data
    q = np.column_stack([att[f"q[{i}]"] for i in range(4)]).astype(float)
    t_att = att["timestamp"].astype(float) * 1e-6
    t_sp = np.zeros(0)
    sp = np.zeros((0, 3))
    thrust = None
    if "vehicle_attitude_setpoint" in topics:
        s = topics["vehicle_attitude_setpoint"].data
        t_sp = s["timestamp"].astype(float) * 1e-6
        sp = euler_deg(np.column_stack([s[f"q_d[{i}]"] for i in range(4)]).astype(float))
        if "thrust_body[2]" in s:
            thrust = -s["thrust_body[2]"].astype(float)  # FRD: thrust is along -z
    return AutopilotLog(p, "ulog", t_att, euler_deg(q), t_sp, sp, thrust)


def _read_dataflash(p: Path) -> AutopilotLog:
    from pymavlink import DFReader

    try:
        log = DFReader.DFReader_binary(str(p), zero_time_base=True)
    except Exception as exc:  # DFReader raises several types on a corrupt file
        raise AutopilotLogError(f"{p}: not a readable DataFlash log: {exc}") from exc
    rows: list[tuple[float, ...]] = []
    ctun: list[tuple[float, float, float]] = []
    while True:
        m = log.recv_match(type=["ATT", "CTUN"])
        if m is None:
            break
        if m.get_type() == "ATT":
            rows.append((m.TimeUS, m.DesRoll, m.Roll, m.DesPitch, m.Pitch, m.DesYaw, m.Yaw))
        else:
            ctun.append((m.TimeUS, m.ThI, m.ThO))
    if not rows:
        raise AutopilotLogError(f"{p}: no ATT messages in this DataFlash log")
    a = np.asarray(rows, dtype=float)
    a[:, 5:7] = wrap180(a[:, 5:7])
    t = a[:, 0] * 1e-6
    out = AutopilotLog(p, "dataflash", t, a[:, [2, 4, 6]], t.copy(), a[:, [1, 3, 5]])
    if ctun:
        c = np.asarray(ctun, dtype=float)
        out.t_thrust, out.thrust, out.thrust_out = c[:, 0] * 1e-6, c[:, 1], c[:, 2]
        out.thrust_label = "autopilot throttle in (CTUN.ThI)"
    return out


def _interp(t_new: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Linear interpolation, NaN outside ``t``'s range."""
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return np.full(len(t_new), np.nan)
    out = np.interp(t_new, t[ok], y[ok])
    out[(t_new < t[ok][0]) | (t_new > t[ok][-1])] = np.nan
    return out


def _xcorr_offset(
    t_c: np.ndarray, y_c: np.ndarray, t_a: np.ndarray, y_a: np.ndarray, dt: float = 0.01
) -> float | None:
    """The offset o maximising the correlation of companion ``y_c(t)`` with log ``y_a(t + o)``
    (columns roll, pitch), on a ``dt`` grid by FFT, refined by a parabola through the peak."""
    ok = np.all(np.isfinite(y_c), axis=1)
    if ok.sum() < 10 or len(t_a) < 10:
        return None
    t_c, y_c = t_c[ok], y_c[ok]
    gc = np.arange(t_c[0], t_c[-1], dt)
    ga = np.arange(t_a[0], t_a[-1], dt)
    if len(gc) < 10 or len(ga) < 10:
        return None
    n = len(gc) + len(ga)
    nfft = 1 << (n - 1).bit_length()
    acc = np.zeros(nfft)
    for k in range(y_c.shape[1]):
        c = np.interp(gc, t_c, y_c[:, k])
        a = np.interp(ga, t_a, y_a[:, k])
        c -= c.mean()
        a -= a.mean()
        acc += np.fft.irfft(np.fft.rfft(a, nfft) * np.conj(np.fft.rfft(c, nfft)), nfft)
    # acc[j] = sum_i a[i + j] c[i]: lag j (negative lags wrapped at the end).
    lags = np.arange(nfft)
    lags[lags > nfft // 2] -= nfft
    valid = (lags > -len(gc)) & (lags < len(ga))
    acc[~valid] = -np.inf
    j = int(np.argmax(acc))
    frac = 0.0
    jm, jp = (j - 1) % nfft, (j + 1) % nfft
    if np.isfinite(acc[jm]) and np.isfinite(acc[jp]):
        den = acc[jm] - 2 * acc[j] + acc[jp]
        if den < 0:
            frac = 0.5 * (acc[jm] - acc[jp]) / den
    coarse = float(ga[0] - gc[0] + (lags[j] + frac) * dt)
    # The raw correlation favours lags where the log's amplitude is large; the least-squares
    # difference near the peak does not: refine on it (2 ms steps, parabola through the minimum).
    steps = np.arange(-0.1, 0.1 + 1e-9, 0.002)
    sse = np.array([_sse(t_c, y_c, t_a, y_a, coarse + o) for o in steps])
    if not np.isfinite(sse).any():
        return coarse
    i = int(np.nanargmin(sse))
    best = coarse + steps[i]
    if 0 < i < len(steps) - 1 and np.isfinite(sse[i - 1]) and np.isfinite(sse[i + 1]):
        den = sse[i - 1] - 2 * sse[i] + sse[i + 1]
        if den > 0:
            best += 0.5 * (sse[i - 1] - sse[i + 1]) / den * 0.002
    return float(best)


def _sse(t_c: np.ndarray, y_c: np.ndarray, t_a: np.ndarray, y_a: np.ndarray, o: float) -> float:
    """Mean squared difference of ``y_c(t)`` and ``y_a(t + o)`` where both exist."""
    tot, n = 0.0, 0
    for k in range(y_c.shape[1]):
        e = y_c[:, k] - _interp(t_c + o, t_a, y_a[:, k])
        e = e[np.isfinite(e)]
        tot += float(np.sum(e * e))
        n += len(e)
    return tot / n if n > 0.5 * y_c.size else math.nan


def _rms_deg(t: np.ndarray, a: np.ndarray, t_ref: np.ndarray, ref: np.ndarray) -> float | None:
    """RMS over roll and pitch of ``a(t)`` minus ``ref`` interpolated at ``t``."""
    d = []
    for k in range(2):
        r = _interp(t, t_ref, ref[:, k])
        e = a[:, k] - r
        d.append(e[np.isfinite(e)])
    e = np.concatenate(d)
    return float(np.sqrt(np.mean(e * e))) if len(e) else None


def align(data: FlightLogData, ap: AutopilotLog) -> Alignment:
    """How the flight log's ``t`` maps onto the autopilot log's boot clock."""
    t = data.t
    att_c = euler_deg(_quat_cols(data, "att_q"))
    notes: list[str] = []
    xoff = _xcorr_offset(t, att_c[:, :2], ap.t_att, ap.att_deg[:, :2])
    boot = data.col("ap_boot_ms")
    ok = np.isfinite(boot)
    if ok.sum() >= 1:
        offset = float(np.median(boot[ok] * 1e-3 - t[ok]))
        method = "boot-clock"
        if xoff is not None and abs(xoff - offset) > 0.05:
            notes.append(
                f"the attitude cross-correlation puts the logs {1e3 * (xoff - offset):+.0f} ms "
                "from the boot clock (flat attitude, or the autopilot rebooted?)"
            )
    elif xoff is not None:
        offset, method = xoff, "attitude cross-correlation"
        notes.append("the flight log has no ap_boot_ms: aligned on the attitude alone")
    else:
        raise AutopilotLogError(
            "cannot align: the flight log has neither ap_boot_ms nor a measured attitude (att_q)"
        )
    tb = t + offset
    lo, hi = max(tb[0], ap.t_att[0]), min(tb[-1], ap.t_att[-1])
    overlap = max(0.0, hi - lo)
    if overlap <= 0:
        notes.append("the logs do not overlap in time")
    att_rms = _rms_deg(tb, att_c, ap.t_att, ap.att_deg)
    sp_c = euler_deg(_quat_cols(data, "sp_q"))
    sp_rms = _rms_deg(tb, sp_c, ap.t_sp, ap.sp_deg) if len(ap.t_sp) >= 2 else None
    yaw_ap = np.degrees(np.unwrap(np.radians(ap.att_deg[:, 2])))  # no interpolation across a wrap
    e = wrap180(att_c[:, 2] - _interp(tb, ap.t_att, yaw_ap))
    e = e[np.isfinite(e)]
    yaw_rms = float(np.sqrt(np.mean(e * e))) if len(e) else None
    thrust_rms = None
    if ap.thrust is not None:
        t_th = ap.t_thrust if ap.t_thrust is not None else ap.t_sp
        e = data.col("sp_thrust") - _interp(tb, t_th, ap.thrust)
        e = e[np.isfinite(e)]
        thrust_rms = float(np.sqrt(np.mean(e * e))) if len(e) else None
    return Alignment(offset, method, xoff, att_rms, sp_rms, overlap, notes, yaw_rms, thrust_rms)


def alignment_line(ap: AutopilotLog, al: Alignment) -> str:
    def f(x: float | None, unit: str, scale: float = 1.0) -> str:
        return "n/a" if x is None or not math.isfinite(x) else f"{x * scale:.3f} {unit}"

    return (
        f"autopilot log: {ap.kind} {ap.path.name}, offset {al.offset_s:.3f} s ({al.method}),"
        f" cross-correlation {f(al.xcorr_offset_s, 's')}, overlap {al.overlap_s:.1f} s;"
        f" roll/pitch RMS received vs logged {f(al.att_rms_deg, 'deg')},"
        f" set point sent vs logged {f(al.sp_rms_deg, 'deg')}; yaw RMS {f(al.yaw_rms_deg, 'deg')},"
        f" thrust sent vs logged {f(al.thrust_rms, '')}"
    )


def plot_overlay(
    data: FlightLogData, ap: AutopilotLog, al: Alignment, out_dir: str | Path, prefix: str = ""
) -> Path:
    """Roll, pitch, yaw (and thrust when the log has it): the companion's set point and the
    attitude it received, the autopilot's logged set point and estimate, on the boot clock."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tb = data.t + al.offset_s
    sp_c = euler_deg(_quat_cols(data, "sp_q"))
    att_c = euler_deg(_quat_cols(data, "att_q"))
    lo, hi = tb[0] - 1.0, tb[-1] + 1.0
    ia = (ap.t_att >= lo) & (ap.t_att <= hi)
    isp = (ap.t_sp >= lo) & (ap.t_sp <= hi)
    n = 4 if ap.thrust is not None else 3
    fig, axes = plt.subplots(n, 1, figsize=(10, 2.4 * n), sharex=True)
    for k, name in enumerate(("roll", "pitch", "yaw")):
        ax = axes[k]
        # Yaw: both sides in [-180, 180), the lines broken at the wrap.
        fix = _break_wraps if k == 2 else np.asarray
        ax.plot(
            ap.t_sp[isp], fix(ap.sp_deg[isp, k]), color="C1", lw=1.0, label="autopilot set point"
        )
        ax.plot(
            ap.t_att[ia], fix(ap.att_deg[ia, k]), color="C0", lw=1.0, label="autopilot estimate"
        )
        ax.plot(tb, fix(sp_c[:, k]), "--", color="C3", lw=0.9, label="companion set point (sent)")
        ax.plot(tb, fix(att_c[:, k]), ":", color="C2", lw=0.9, label="companion received attitude")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(True, alpha=0.3)
    if ap.thrust is not None:
        ax = axes[3]
        t_th = ap.t_thrust if ap.t_thrust is not None else ap.t_sp
        ith = (t_th >= lo) & (t_th <= hi)
        ax.plot(t_th[ith], ap.thrust[ith], color="C1", lw=1.0, label=ap.thrust_label)
        if ap.thrust_out is not None:
            ax.plot(
                t_th[ith],
                ap.thrust_out[ith],
                color="C0",
                lw=0.8,
                alpha=0.7,
                label="autopilot throttle out, angle-boosted (CTUN.ThO)",
            )
        ax.plot(tb, data.col("sp_thrust"), "--", color="C3", lw=0.9, label="companion thrust")
        ax.set_ylabel("thrust (0-1)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[0].legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1].set_xlabel("autopilot boot time (s)")
    fig.suptitle(
        f"{data.path.name} on {ap.path.name}: offset {al.offset_s:.3f} s ({al.method})", fontsize=9
    )
    fig.tight_layout()
    path = out / f"{prefix}autopilot_overlay.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
