#!/usr/bin/env python3
"""Reproduce the paper's Tables 1-2 (and case 3) on the offline simulator.

Runs cases 1-3 (hover, circle, circle-noise) x the three controllers (proposed, w/o DO, quad) with
configs/paper_sim.yaml, prints a table in the layout of the paper's Tables 1-2 with the paper's
values beside ours, and writes the figures. With ``--robust`` a column for the project's robust
profile (configs/robust.yaml) is added, also on the model-error scenarios.

    python tools/reproduce_paper.py [--out DIR] [--robust] [--markdown]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.config import load_config  # noqa: E402
from companion.sim.metrics import compute_metrics  # noqa: E402
from companion.sim.offline import simulate  # noqa: E402
from companion.sim.scenarios import with_scenario  # noqa: E402

# The paper's Tables 1-2 (case 3 has no table in the paper).
PAPER = {
    ("hover", "proposed"): (0.023, 2.1, 12.3),
    ("hover", "no-do"): (0.089, 3.4, 13.8),
    ("hover", "quad"): (0.157, 4.7, 15.2),
    ("circle", "proposed"): (0.035, 1.9, 14.8),
    ("circle", "no-do"): (0.132, 3.7, 16.4),
    ("circle", "quad"): (0.216, 4.8, 18.2),
}
CASES = (
    ("hover", "Case 1: hover"),
    ("circle", "Case 2: climbing circle"),
    ("circle-noise", "Case 3: circle with noise"),
)
CTRLS = (("proposed", "Proposed"), ("no-do", "w/o DO"), ("quad", "Quad"))
MODEL_ERROR = (
    ("load +30 %", ["plant.load_mass=0.065"]),
    ("load -30 %", ["plant.load_mass=0.035"]),
    ("cable +30 %", ["plant.cable_length=0.78"]),
    ("cable -30 %", ["plant.cable_length=0.42"]),
    ("quad mass +30 %", ["plant.quad_mass=0.273"]),
    ("quad mass -30 %", ["plant.quad_mass=0.147"]),
    ("thrust scale +30 %", ["plant.thrust_scale=1.3"]),
    ("thrust scale -30 %", ["plant.thrust_scale=0.7"]),
)


def run(config: str, scenario: str, sets: list[str], seed: int = 0) -> dict:
    cfg = load_config(ROOT / config, [s for s in sets if not s.startswith("scenario.")]).config
    cfg = with_scenario(cfg, scenario, sets)
    return compute_metrics(simulate(cfg, seed=seed))


def fmt(x: float | None, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "never"
    return f"{x:.{nd}f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/paper", help="figure directory")
    ap.add_argument("--robust", action="store_true", help="add the configs/robust.yaml column")
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args()

    from companion.plots import plot_sim

    robust = args.robust and (ROOT / "configs/robust.yaml").exists()
    lines = []
    for scen, title in CASES:
        res = {}
        for c, _ in CTRLS:
            cfg = load_config(ROOT / "configs/paper_sim.yaml", [f"controller.type={c}"]).config
            r = simulate(with_scenario(cfg, scen))
            res[c] = compute_metrics(r)
            if not args.no_plots:
                plot_sim(r, args.out)
        if robust:
            res["robust"] = run("configs/robust.yaml", scen, [])
        cols = [c for c, _ in CTRLS] + (["robust"] if robust else [])
        names = dict(CTRLS) | {"robust": "Robust (ours)"}
        lines.append(f"\n### {title}\n")
        lines.append(
            "| Metric | "
            + " | ".join(
                f"{names[c]} ours / paper" if (scen, c) in PAPER else names[c] for c in cols
            )
            + " |"
        )
        lines.append("|---" * (len(cols) + 1) + "|")

        def row(
            label: str, key: str, idx: int | None, nd: int = 3, res=res, cols=cols, scen=scen
        ) -> str:  # noqa: ANN001
            cells = []
            for c in cols:
                v = fmt(res[c][key], nd)
                if idx is not None and (scen, c) in PAPER:
                    v += f" / {PAPER[scen, c][idx]}"
                cells.append(v)
            return f"| {label} | " + " | ".join(cells) + " |"

        lines.append(row("RMSE full run (m)", "rmse_m", 0))
        lines.append(row("RMSE t >= 5 s (m)", "rmse_steady_m", 0))
        lines.append(row("Settling time, 0.1 m (s)", "settling_time_s", 1, 2))
        lines.append(row("Peak thrust (N)", "peak_thrust_n", 2, 2))
        lines.append(row("Peak thrust after 0.5 s (N)", "peak_thrust_after_0p5s_n", None, 2))
        lines.append(row("Max tilt (deg)", "max_tilt_deg", None, 1))
        lines.append(row("Min cable tension (N)", "min_tension_n", None, 3))
        lines.append(row("DO force error (N, RMS t >= 3 s)", "do_error_force_n", None, 3))
    if robust:
        lines.append("\n### Model error (case 2 circle, steady RMSE t >= 5 s, m)\n")
        lines.append("| Plant truth | Proposed (paper gains) | Robust (ours) |")
        lines.append("|---|---|---|")
        for label, sets in MODEL_ERROR:
            a = run("configs/paper_sim.yaml", "circle", sets)
            b = run("configs/robust.yaml", "circle", sets)
            lines.append(f"| {label} | {fmt(a['rmse_steady_m'])} | {fmt(b['rmse_steady_m'])} |")
    print("\n".join(lines))
    if not args.no_plots:
        print(f"\nfigures: {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
