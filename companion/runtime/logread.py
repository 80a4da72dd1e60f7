"""Reading a flight log (``companion.runtime.flightlog`` CSV) back for ``companion plot`` and
``companion replay``.

The reader goes by the header, not by column position: it needs ``t`` and ``phase`` and takes
every other column it knows when present, so logs from older or newer runtimes with fewer or extra
columns still load. Empty cells are NaN (numbers) or '' (text), as the writer means them.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TEXT_COLUMNS = ("phase", "supervisor", "mode", "flags")
REQUIRED = ("t", "phase")
# Flight-log flags written by the SIGHUP reload (companion.runtime.sdnotify).
RELOAD_FLAGS = ("reload", "reload-noop", "reload-rejected")


class LogFormatError(ValueError):
    """The file is not a flight log; ``str()`` is one line ``file:line: what``."""


@dataclass
class FlightLogData:
    """Columns of one flight log: numbers as float arrays, text as lists of str."""

    path: Path
    num: dict[str, np.ndarray]
    text: dict[str, list[str]]
    header: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.num["t"])

    @property
    def t(self) -> np.ndarray:
        return self.num["t"]

    def has(self, name: str) -> bool:
        return name in self.num or f"{name}_x" in self.num

    def col(self, name: str) -> np.ndarray:
        """A numeric column, all-NaN when the log does not have it."""
        c = self.num.get(name)
        return c if c is not None else np.full(self.n, np.nan)

    def vec(self, name: str, axes: str = "xyz") -> np.ndarray:
        """``name_x, name_y, name_z`` (or the given axes) as an (n, k) array (NaN if absent)."""
        return np.column_stack([self.col(f"{name}_{a}") for a in axes])

    def flags(self, i: int) -> list[str]:
        f = self.text.get("flags")
        return [x for x in f[i].split("|") if x] if f else []

    def events(self, limit: int = 60) -> list[tuple[float, str]]:
        """Phase changes, supervisor level changes, autopilot mode changes and gain reloads, in
        time order, as (t, label) for plot markers (at most ``limit``, the first ones)."""
        out: list[tuple[float, str]] = []
        t = self.t
        for name, prefix in (("phase", ""), ("supervisor", "sup "), ("mode", "mode ")):
            col = self.text.get(name)
            if not col:
                continue
            prev = col[0]
            for i in range(1, self.n):
                if col[i] != prev and col[i]:
                    out.append((float(t[i]), f"{prefix}{col[i]}"))
                prev = col[i]
        for i in range(self.n):
            for fl in self.flags(i):
                if fl in RELOAD_FLAGS:
                    out.append((float(t[i]), fl))
        out.sort(key=lambda e: e[0])
        return out[:limit]


def _num(cell: str) -> float:
    if cell == "":
        return math.nan
    return float(cell)


def read_flightlog(path: str | Path) -> FlightLogData:
    """Load a flight log; :class:`LogFormatError` names the file and line of the first problem."""
    p = Path(path)
    try:
        fh = open(p, newline="")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise LogFormatError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise LogFormatError(f"{p}:1: empty file, not a flight log") from None
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise LogFormatError(
                f"{p}:1: not a flight log (no {', '.join(missing)} column in the header)"
            )
        text_idx = {c: header.index(c) for c in TEXT_COLUMNS if c in header}
        num_idx = {c: i for i, c in enumerate(header) if c not in text_idx}
        num: dict[str, list[float]] = {c: [] for c in num_idx}
        text: dict[str, list[str]] = {c: [] for c in text_idx}
        width = len(header)
        for line, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != width:
                # A run killed mid-write leaves a partial last row: stop there, keep the rest.
                if line > 2 and fh.read(1) == "":
                    break
                raise LogFormatError(f"{p}:{line}: {len(row)} cells, the header has {width}")
            try:
                for c, i in num_idx.items():
                    num[c].append(_num(row[i]))
            except ValueError as exc:
                raise LogFormatError(f"{p}:{line}: {c}: not a number ({row[i]!r})") from exc
            for c, i in text_idx.items():
                text[c].append(row[i])
    arrays = {c: np.asarray(v, dtype=float) for c, v in num.items()}
    n = len(arrays["t"])
    for c in list(arrays):  # a column cut short by the partial-row stop
        arrays[c] = arrays[c][:n]
    return FlightLogData(p, arrays, text, header)


def series_from_log(data: FlightLogData, title: str | None = None):  # noqa: ANN201 - plots.Series
    """The log as a :class:`companion.plots.Series` (same figures as ``sim --plot``); no
    disturbance truth exists in flight, so only the estimates are drawn."""
    from companion.plots import Series

    return Series(
        title=title or data.path.stem,
        t=data.t,
        p_L=data.vec("p_L"),
        p_d=data.vec("p_ref"),
        v_L=data.vec("v_L"),
        v_d=data.vec("v_ref"),
        p_Q=data.vec("p_Q") if data.has("p_Q") else None,
        F=data.vec("F"),
        thrust=data.col("sp_thrust_n"),
        dist_F_hat=data.vec("dist_F") if data.has("dist_F") else None,
        dist_M_hat=data.vec("dist_M") if data.has("dist_M") else None,
        events=data.events(),
    )
