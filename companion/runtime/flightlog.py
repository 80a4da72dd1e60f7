"""Flight log: one CSV row per control cycle, plus the run's summary.

CSV with a header row and flat numeric columns (vectors split into ``_x/_y/_z``) so pandas
(``pd.read_csv``) and PlotJuggler's CSV loader take it as is; ``t`` (s since the start, monotonic)
is the time axis. Empty cells mean "not available" (NaN for pandas). Rows go through a large
write buffer: nothing is flushed per row on the hot path, only when the buffer fills and at close.
The summary includes the set-point chatter while engaged (rms of the sent roll / pitch above 2 Hz,
companion/sim/chatter.py: the same measure as ``companion sim`` and ``companion demo``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from companion.sim.chatter import ChatterMeter
from companion.types import Quat, Vec3

V3 = ("x", "y", "z")
Q4 = ("w", "x", "y", "z")


def _v(name: str) -> list[str]:
    return [f"{name}_{a}" for a in V3]


COLUMNS: list[str] = [
    "t",
    "phase",
    "supervisor",
    "mode",
    "armed",
    "seq",
    "mocap_age_ms",
    *_v("p_L"),
    *_v("v_L"),
    *_v("q"),
    *_v("omega"),
    *_v("p_Q"),
    *_v("v_Q"),
    "cable_len",
    "tension",
    *_v("p_ref"),
    *_v("v_ref"),
    *_v("e_p"),
    *_v("e_v"),
    *_v("F"),
    *[f"att_q{a}" for a in Q4],
    *[f"sp_q{a}" for a in Q4],
    "sp_thrust",
    "sp_thrust_n",
    "sp_tilt_deg",
    "sp_clamped",
    "ctrl_sat",
    *_v("dist_F"),
    *_v("dist_M"),
    "sent",
    "late",
    "cycle_ms",
    "latency_ms",
    "flags",
    "ap_boot_ms",
    "mocap_exposure_age_ms",
]


@dataclass(slots=True)
class CycleRecord:
    """Everything one control cycle produced (None = not available this cycle)."""

    t: float
    phase: str
    supervisor: str
    mode: str
    armed: bool
    seq: int | None = None
    mocap_age: float | None = None
    p_L: Vec3 | None = None
    v_L: Vec3 | None = None
    q: Vec3 | None = None
    omega: Vec3 | None = None
    p_Q: Vec3 | None = None
    v_Q: Vec3 | None = None
    cable_len: float | None = None
    tension: float | None = None
    p_ref: Vec3 | None = None
    v_ref: Vec3 | None = None
    e_p: Vec3 | None = None
    e_v: Vec3 | None = None
    F: Vec3 | None = None
    att_q: Quat | None = None  # measured attitude used this cycle (fresh ATTITUDE_QUATERNION)
    sp_q: Quat | None = None
    sp_thrust: float | None = None
    sp_thrust_n: float | None = None
    sp_tilt_deg: float | None = None
    sp_clamped: bool = False
    ctrl_sat: bool | None = None  # the controller clipped its force at the thrust/tilt limits
    dist_F: Vec3 | None = None
    dist_M: Vec3 | None = None
    sent: bool = False
    late: bool = False
    cycle_ms: float | None = None
    latency_ms: float | None = None
    flags: str = ""
    # The autopilot's boot clock at this row (ms; its time_boot_ms / log timestamps), estimated
    # from its ATTITUDE_QUATERNION: aligns the autopilot's own log with this one.
    ap_boot_ms: float | None = None
    # How old the newest mocap frame's exposure was at this row (s), on this row's clock: the
    # simulators know it (companion identify splits the mocap latency from the inner loop's delay
    # with it); a flight has it where the stream stamps its exposures (NatNet's mid-exposure and
    # transmit ticks; QSLM with mocap.sender_clock: shared), else it is empty.
    mocap_exposure_age: float | None = None


def _f(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return ""
    # 7 digits: 1 um at 1 m, so second differences of mocap positions (companion identify) are
    # not quantisation (6 digits gave 0.1 N steps in a 1 kg vehicle's thrust at 100 Hz).
    return f"{x:.7g}"


def _vec(v: tuple[float, ...] | None, n: int) -> list[str]:
    if v is None:
        return [""] * n
    return [_f(x) for x in v]


def format_row(r: CycleRecord) -> str:
    cells = [
        f"{r.t:.6f}",
        r.phase,
        r.supervisor,
        r.mode,
        "1" if r.armed else "0",
        "" if r.seq is None else str(r.seq),
        _f(None if r.mocap_age is None else r.mocap_age * 1e3),
        *_vec(r.p_L, 3),
        *_vec(r.v_L, 3),
        *_vec(r.q, 3),
        *_vec(r.omega, 3),
        *_vec(r.p_Q, 3),
        *_vec(r.v_Q, 3),
        _f(r.cable_len),
        _f(r.tension),
        *_vec(r.p_ref, 3),
        *_vec(r.v_ref, 3),
        *_vec(r.e_p, 3),
        *_vec(r.e_v, 3),
        *_vec(r.F, 3),
        *_vec(r.att_q, 4),
        *_vec(r.sp_q, 4),
        _f(r.sp_thrust),
        _f(r.sp_thrust_n),
        _f(r.sp_tilt_deg),
        "1" if r.sp_clamped else "0",
        "" if r.ctrl_sat is None else ("1" if r.ctrl_sat else "0"),
        *_vec(r.dist_F, 3),
        *_vec(r.dist_M, 3),
        "1" if r.sent else "0",
        "1" if r.late else "0",
        _f(r.cycle_ms),
        _f(r.latency_ms),
        # Free text must not break the CSV: flags are short codes joined by '|'.
        r.flags.replace(",", ";"),
        "" if r.ap_boot_ms is None else f"{r.ap_boot_ms:.1f}",
        _f(None if r.mocap_exposure_age is None else r.mocap_exposure_age * 1e3),
    ]
    return ",".join(cells) + "\n"


class LatencyHistogram:
    """Fixed-memory latency percentiles: 10 us bins up to 50 ms, one overflow bin.

    A flight of hours at 500 Hz must not grow the process (a list of samples did, ~0.2 MB/min);
    the bin width bounds the percentile error at 0.01 ms.
    """

    BIN_MS = 0.01
    N_BINS = 5000

    def __init__(self) -> None:
        self.counts = [0] * (self.N_BINS + 1)
        self.n = 0

    def add(self, ms: float) -> None:
        if not ms >= 0.0:  # NaN or negative: not a latency
            return
        self.counts[min(int(ms / self.BIN_MS), self.N_BINS)] += 1
        self.n += 1

    def percentile(self, p: float) -> float:
        """Upper edge of the bin holding the p-th percentile (inf if in the overflow bin)."""
        if self.n == 0:
            return math.nan
        rank = max(1, math.ceil(p / 100.0 * self.n))
        acc = 0
        for i, c in enumerate(self.counts):
            acc += c
            if acc >= rank:
                return math.inf if i == self.N_BINS else (i + 1) * self.BIN_MS
        return math.inf


class FlightLog:
    """Writes cycle rows to ``path`` (None: keep statistics only) and accumulates the summary."""

    def __init__(self, path: str | Path | None, buffer_bytes: int = 1 << 20) -> None:
        self.path = Path(path) if path is not None else None
        self._fh: IO[str] | None = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "w", buffering=buffer_bytes, newline="")  # noqa: SIM115
            self._fh.write(",".join(COLUMNS) + "\n")
        self.rows = 0
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.sent = 0
        self.late = 0
        self.engaged_rows = 0
        self._se = 0.0
        self._err_n = 0
        self._err_max = 0.0
        self._latency = LatencyHistogram()
        # rms of the sent roll / pitch above 2 Hz while engaged (companion/sim/chatter.py).
        self._chatter = ChatterMeter()

    def write(self, r: CycleRecord) -> None:
        if self.t_first is None:
            self.t_first = r.t
        self.t_last = r.t
        self.rows += 1
        self.sent += r.sent
        self.late += r.late
        if r.phase == "ENGAGED":
            self.engaged_rows += 1
            if r.sent and r.sp_q is not None:
                self._chatter.add(r.t, r.sp_q)
            if r.e_p is not None:
                e2 = r.e_p[0] ** 2 + r.e_p[1] ** 2 + r.e_p[2] ** 2
                if math.isfinite(e2):
                    self._se += e2
                    self._err_n += 1
                    self._err_max = max(self._err_max, math.sqrt(e2))
        if r.latency_ms is not None and r.sent:
            self._latency.add(r.latency_ms)
        if self._fh is not None:
            self._fh.write(format_row(r))

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            self._fh.close()
            self._fh = None

    def summary(self, **extra: Any) -> dict[str, Any]:
        """Run statistics; ``extra`` (drops, aborts, final state, ...) is merged in."""
        dur = 0.0 if self.t_first is None or self.t_last is None else self.t_last - self.t_first
        rmse = math.sqrt(self._se / self._err_n) if self._err_n else math.nan
        ch = self._chatter.rms_deg()
        out: dict[str, Any] = {
            "duration_s": round(dur, 3),
            "cycles": self.rows,
            "sent": self.sent,
            "late_cycles": self.late,
            "engaged_cycles": self.engaged_rows,
            "rmse_m": None if math.isnan(rmse) else round(rmse, 4),
            "max_err_m": round(self._err_max, 4) if self._err_n else None,
            "latency_p50_ms": _round(self._latency.percentile(50)),
            "latency_p99_ms": _round(self._latency.percentile(99)),
            "chatter_roll_deg": _round(ch[0]),
            "chatter_pitch_deg": _round(ch[1]),
            "chatter_deg": _round(max(ch)) if self._chatter.n else None,
            "log": str(self.path) if self.path is not None else None,
        }
        out.update(extra)
        return out


def _round(x: float) -> float | None:
    return None if not math.isfinite(x) else round(x, 4)


def summary_line(s: dict[str, Any]) -> str:
    """The one-line summary printed at exit."""
    rmse = "n/a" if s.get("rmse_m") is None else f"{s['rmse_m']:.3f} m"
    ch = s.get("chatter_deg")
    chatter = (
        "n/a" if ch is None else f"{s['chatter_roll_deg']:.1f}/{s['chatter_pitch_deg']:.1f} deg"
    )
    return (
        f"summary: {s.get('result', '?')} after {s['duration_s']:.1f} s"
        f" ({s.get('reason', '')}); cycles {s['cycles']}, sent {s['sent']},"
        f" late {s['late_cycles']}, rmse {rmse}, set-point chatter (roll/pitch > 2 Hz)"
        f" {chatter}, mocap drops {s.get('mocap_drops', 0)},"
        f" holds {s.get('holds', 0)}, aborts {s.get('aborts', 0)}; log {s.get('log')}"
    )
