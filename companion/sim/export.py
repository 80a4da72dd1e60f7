"""Write a simulation record as CSV (same column names as the flight log where they overlap)."""

from __future__ import annotations

import csv
from pathlib import Path

from .offline import SimResult

_VEC = (
    "p_L",
    "p_d",
    "v_L",
    "v_d",
    "p_Q",
    "F",
    "dist_F_hat",
    "dist_F_true",
    "dist_M_hat",
    "dist_M_true",
    "q",
    "q_d",
)


def write_csv(res: SimResult, path: str | Path) -> Path:
    r = res.record
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    header = ["t"] + [f"{n}_{a}" for n in _VEC for a in "xyz"] + ["thrust", "tilt_deg", "tension"]
    with p.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for i in range(r.t.size):
            row = [r.t[i]]
            for n in _VEC:
                row.extend(getattr(r, n)[i])
            row.extend((r.thrust[i], r.tilt_deg[i], r.tension[i]))
            w.writerow([f"{x:.6g}" for x in row])
    return p
