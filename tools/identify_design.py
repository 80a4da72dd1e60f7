"""identify -> design -> fly (issue 16, item 3's Done-when): fly the identification mission on a
simulated vehicle with known parameters, identify it from the flight log, design a profile from
the identified vehicle file, and fly that profile's gains on the TRUE vehicle (the preset, its
delays and noise) on ``mission-circle`` engaged over 3 s, with the quad baseline in the same run.

    nice -n 19 python tools/identify_design.py --config ardupilot_mocap --preset ardupilot-quad
    nice -n 19 python tools/identify_design.py --config px4_mocap --preset x500-px4 --order 1

Prints one JSON object: the identified parameters, the design's predicted circle, and the flown
steady RMSE (designed on the identified model, flown on the true vehicle; quad baseline).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run(config: str, preset: str, sets: list[str], order: int, tmp: Path) -> dict:
    import yaml

    from companion.commands.identify import vehicle_document
    from companion.config import load_config
    from companion.design.check import fly
    from companion.design.profile import apply_sections, design_profile
    from companion.runtime.flightlog import FlightLog
    from companion.runtime.logread import read_flightlog
    from companion.sim.identify import identify_flight
    from companion.sim.offline import simulate
    from companion.sim.scenarios import with_scenario

    true_cfg = load_config(config, sets, vehicle_preset=preset).config
    # 1. The identification mission on the true vehicle (quad baseline hold + doublets).
    c = with_scenario(load_config(config, [*sets, "controller.type=quad"], vehicle_preset=preset)
                      .config, "identify", [])  # fmt: skip
    path = tmp / "ident.csv"
    log = FlightLog(path)
    try:
        res = simulate(c, flightlog=log)
    finally:
        log.close()
    if res.diverged:
        raise SystemExit(f"identification flight diverged: {res.notes}")
    v = true_cfg.vehicle
    ident = identify_flight(read_flightlog(path), v.quad_mass, v.load_mass, v.gravity, order=order)
    doc = vehicle_document(ident, true_cfg, str(path), None)
    vfile = tmp / "vehicle.yaml"
    vfile.write_text(yaml.safe_dump(doc, sort_keys=False))
    # 2. Design on the identified vehicle: the vehicle file over the deployment and its preset
    # (what identify does not fit, limits and rates, is the deployment's).
    id_cfg = load_config(config, [], vehicle_preset=preset, vehicle_file=vfile).config
    d = design_profile(id_cfg)
    # 3. Fly the designed sections on the true vehicle, and on the identified one.
    flown = apply_sections(true_cfg, d.sections)
    out = {
        "config": config,
        "preset": preset,
        "sets": sets,
        "order": order,
        "identified": doc["plant"]["identified"],
        "delays": doc["plant"]["delays"],
        "hover_throttle": doc["thrust_model"]["hover_throttle"],
        "cable_length": doc["vehicle"]["cable_length"],
        "sigma": doc["identify"]["sigma"],
        "body_drag": doc["identify"]["body_drag"],
        "body_drag_true": true_cfg.plant.rigid_body.body_drag,
        "body_drag_design": id_cfg.plant.rigid_body.body_drag,
        "drag_ff": d.sections["controller"]["drag_ff"],
        "delays_true": {
            k: getattr(true_cfg.plant.delays, k)
            for k in ("mocap_latency_s", "attitude_delay_s", "setpoint_delay_s")
        },
        "delays_design": {
            k: getattr(id_cfg.plant.delays, k)
            for k in ("mocap_latency_s", "attitude_delay_s", "setpoint_delay_s")
        },
        "notes": doc["identify"]["notes"],
        "attitude_response": {
            "w": d.attitude.bandwidth_rad_s,
            "zeta": d.attitude.zeta,
            "delay_s": d.attitude.delay_s,
        },  # fmt: skip
        "predicted_circle_m": 0.8 * d.design.circle_error_per_m,
        "design_hover_check": d.hover_check,
    }
    for name, cfg in (("true", flown), ("identified", apply_sections(id_cfg, d.sections))):
        out[f"circle_{name}"] = fly(cfg, "mission-circle")
        out[f"circle_{name}_quad"] = fly(cfg, "mission-circle", controller="quad")
    out["hover_true"] = fly(flown, "hover")
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="px4_mocap")
    p.add_argument("--preset", default="px4-sih")
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--order", type=int, choices=(1, 2), default=2)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = run(a.config, a.preset, a.set, a.order, Path(tmp))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
