#!/usr/bin/env python3
"""The design grid of issue 16 (docs/design.md): for every cable x load ratio x vehicle preset x
inner loop, design a profile with ``companion design``'s code (companion/design/), then fly hover
and the ``mission-circle`` scenario (0.8 m at 1 m/s) in the offline simulator, engaged over 3 s as
``companion run`` engages, with the ``quad`` baseline (controller.type=quad) on the same designed
file in the same run. Cable and load are set on both ``vehicle.*`` and ``plant.*``; the mocap
latency (``plant.delays.mocap_latency_s``) is 10 ms unless ``--latency``.

Pass: hover <= 0.05 m and within 0.01 m of the baseline or better; circle <= 0.10 m and better
than the baseline; never diverged. Steady RMSE over t >= 5 s. The baseline judged against flies
without the reference preview and the drag feed-forward (the paper's); the circle also shows it
with the designed file's ``controller.reference_preview_s`` and ``drag_ff`` ("quad+preview").

    nice -n 10 python tools/design_grid.py [--jobs 2] [--json OUT.json] [--md OUT.md]
        [--vehicles px4-sih,...] [--inner px4,ardupilot] [--cables 0.3,0.6,1.0,1.5]
        [--ratios 0.05,0.15,0.3] [--latency 0.01] [--scenarios hover,mission-circle]

    python tools/design_grid.py --delay-sweep [--latencies 0,0.01,0.02,0.03,0.04] ...
        [--design-latency 0.01]
        (flies the circle only, each point designed for the latency it flies, or for
        --design-latency)
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

VEHICLES = ("px4-sih", "ardupilot-quad", "x500-px4", "x500-ardupilot")
INNER = ("px4", "ardupilot")
CABLES = (0.3, 0.6, 1.0, 1.5)
RATIOS = (0.05, 0.15, 0.3)


def point_sets(preset: str, inner: str, cable: float, ratio: float, latency: float) -> list[str]:
    from companion.config.presets import PRESETS

    m_q = PRESETS[preset]["vehicle"]["quad_mass"]
    m_l = round(ratio * m_q, 4)
    return [
        f"vehicle.cable_length={cable}",
        f"plant.cable_length={cable}",
        f"vehicle.load_mass={m_l}",
        f"plant.load_mass={m_l}",
        f"plant.inner_loop={inner}",
        f"plant.delays.mocap_latency_s={latency}",
    ]


def run_point(job: tuple) -> dict[str, Any]:
    """Design and fly one grid point (in a worker process)."""
    preset, inner, cable, ratio, latency, scenarios, design_latency = job
    from companion.commands.design import default_base, profile_data
    from companion.config import load_config
    from companion.design.check import fly, quad_baseline
    from companion.design.profile import DesignError, design_profile

    d_lat = latency if design_latency is None else design_latency
    sets = point_sets(preset, inner, cable, ratio, d_lat)
    base = default_base(preset)
    out: dict[str, Any] = {
        "preset": preset,
        "inner": inner,
        "cable": cable,
        "ratio": ratio,
        "latency": latency,
        "design_latency": d_lat,
    }
    t0 = time.perf_counter()
    try:
        loaded = load_config(base, sets, vehicle_preset=preset)
        r = design_profile(loaded.config)
    except DesignError as exc:
        out["error"] = str(exc)
        return out
    # Through a file, as companion design writes it and companion sim loads it (the preset layer
    # is applied by load_config, not by validation alone).
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "designed.yaml"
        data = profile_data(base, preset, None, sets, r.sections)
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        cfg = load_config(path).config
    cfg.plant.delays.mocap_latency_s = latency  # flown at this latency, designed for d_lat
    out["design_s"] = time.perf_counter() - t0
    out["gains"] = r.sections["controller"]["gains"]
    out["lead"] = r.sections["controller"]["attitude_lead"]
    out["predicted_circle_m"] = float(0.8 * r.design.circle_error_per_m)
    out["preview_s"] = r.preview_s
    out["drag_ff"] = r.sections["controller"]["drag_ff"]
    out["predicted_circle_preview_m"] = float(0.8 * r.circle_error_preview_per_m)
    out["meets_margins"] = r.design.meets
    out["sigma_nominal"] = float(r.design.sigma_nominal)
    out["sigma_robust"] = float(r.design.sigma_robust)
    out["sigma_box"] = float(min(r.design.sigma_corners, r.design.sigma_corners_2x))
    for sc in scenarios:
        # The design's own hover check flew this very profile (in memory, same config) at the
        # design latency: reused when the point flies at that latency.
        ours = (
            r.hover_check
            if sc == "hover" and r.hover_check is not None and latency == d_lat
            else fly(cfg, sc)
        )
        # The quad baseline as the paper flies it (no preview, no drag feed-forward), judged
        # against; and with the designed file's reference preview and drag_ff, shown.
        out[sc] = {"proposed": ours, "quad": fly(quad_baseline(cfg), sc)}
        if sc != "hover" and (cfg.controller.reference_preview_s > 0.0 or cfg.controller.drag_ff):
            out[sc]["quad_preview"] = fly(cfg, sc, controller="quad")
    out["wall_s"] = time.perf_counter() - t0
    out["pass"] = judge(out)
    return out


def judge(r: dict[str, Any]) -> dict[str, bool]:
    """Pass/fail of each criterion of the issue for one point."""
    res = {}
    if "hover" in r:
        o, q = r["hover"]["proposed"], r["hover"]["quad"]
        res["hover"] = bool(
            not o["diverged"]
            and o["rmse_steady_m"] <= 0.05
            and o["rmse_steady_m"] <= q["rmse_steady_m"] + 0.01
        )
    if "mission-circle" in r:
        o, q = r["mission-circle"]["proposed"], r["mission-circle"]["quad"]
        res["circle"] = bool(
            not o["diverged"]
            and o["rmse_steady_m"] <= 0.10
            and o["rmse_steady_m"] < q["rmse_steady_m"]
        )
    return res


def _cell(r: dict[str, Any], sc: str) -> str:
    if sc not in r:
        return "-"
    o, q = r[sc]["proposed"], r[sc]["quad"]
    d = " **div**" if o["diverged"] else ""
    qd = " div" if q["diverged"] else ""
    cell = f"{o['rmse_steady_m']:.3f}{d} / {q['rmse_steady_m']:.3f}{qd}"
    qp = r[sc].get("quad_preview")
    if sc != "hover":
        cell += " / " + (
            "-" if qp is None else f"{qp['rmse_steady_m']:.3f}{' div' if qp['diverged'] else ''}"
        )
    return cell


def markdown(rows: list[dict[str, Any]], scenarios: list[str]) -> str:
    sweep = len({r["latency"] for r in rows}) > 1
    lat = "mocap latency ms (designed for) | " if sweep else ""
    head = f"| {lat}vehicle | inner loop | cable m | m_L/m_Q | " + " | ".join(
        f"{s} (designed / quad{'' if s == 'hover' else ' / quad+preview'}) m" for s in scenarios
    )
    head += (
        " | preview s | predicted circle m (margins' model / performance plant) | pass |\n|"
        + "---|" * (7 + sweep + len(scenarios))
        + "\n"
    )
    lines = []
    for r in rows:
        pre = f"{r['latency'] * 1e3:g} ({r['design_latency'] * 1e3:g}) | " if sweep else ""
        if "error" in r:
            lines.append(
                f"| {pre}{r['preset']} | {r['inner']} | {r['cable']} | {r['ratio']} | "
                + " | ".join("-" for _ in scenarios)
                + f" | - | - | error: {r['error']} |"
            )
            continue
        ok = r["pass"]
        verdict = (
            "yes"
            if all(ok.values())
            else "NO (" + ", ".join(k for k, v in ok.items() if not v) + ")"
        )
        lines.append(
            f"| {pre}{r['preset']} | {r['inner']} | {r['cable']} | {r['ratio']} | "
            + " | ".join(_cell(r, s) for s in scenarios)
            + f" | {r.get('preview_s', 0.0):.3f} | {r['predicted_circle_m']:.3f} / "
            f"{r.get('predicted_circle_preview_m', r['predicted_circle_m']):.3f} | {verdict} |"
        )
    n = sum(1 for r in rows if "pass" in r and all(r["pass"].values()))
    return head + "\n".join(lines) + f"\n\n{n} of {len(rows)} points pass every criterion.\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--vehicles", default=",".join(VEHICLES))
    ap.add_argument("--inner", default=",".join(INNER))
    ap.add_argument("--cables", default=",".join(map(str, CABLES)))
    ap.add_argument("--ratios", default=",".join(map(str, RATIOS)))
    ap.add_argument("--latency", type=float, default=0.01)
    ap.add_argument("--scenarios", default="hover,mission-circle")
    ap.add_argument("--delay-sweep", action="store_true")
    ap.add_argument("--latencies", default="0,0.01,0.02,0.03,0.04")
    ap.add_argument(
        "--design-latency",
        type=float,
        default=None,
        help="design every point for this mocap latency and fly it at --latency/--latencies "
        "(default: designed for the latency it flies)",
    )
    ap.add_argument("--json", help="write every point's numbers here")
    ap.add_argument("--md", help="write the markdown table here")
    a = ap.parse_args()
    scen = a.scenarios.split(",")
    lats = [float(x) for x in a.latencies.split(",")] if a.delay_sweep else [a.latency]
    if a.delay_sweep and a.scenarios == "hover,mission-circle":
        scen = ["mission-circle"]
    jobs = [
        (v, i, float(c), float(r), lat, scen, a.design_latency)
        for lat in lats
        for v in a.vehicles.split(",")
        for i in a.inner.split(",")
        for c in a.cables.split(",")
        for r in a.ratios.split(",")
    ]
    t0 = time.perf_counter()
    rows = []
    with mp.get_context("fork").Pool(a.jobs) as pool:
        for r in pool.imap(run_point, jobs):
            rows.append(r)
            brief = {k: r[k] for k in ("preset", "inner", "cable", "ratio", "latency")}
            cells = {s: _cell(r, s) for s in scen} if "error" not in r else r["error"]
            print(json.dumps({**brief, "cells": cells, "pass": r.get("pass")}), flush=True)
    text = markdown(rows, scen)
    print(text)
    print(f"wall {time.perf_counter() - t0:.0f} s, {len(rows)} points", file=sys.stderr)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    if a.md:
        with open(a.md, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
