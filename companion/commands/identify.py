"""``companion identify LOG --out VEHICLE.yaml``: the vehicle's inner loop, hover throttle, delays,
cable length and body drag fitted from a flight log (companion/sim/identify.py), written as a
vehicle file that ``sim``, ``montecarlo``, ``tune``, ``vehicle``, ``demo`` (``--vehicle FILE``) and
``design`` load. Fly the identification mission first (``mission.identify`` / ``--scenario identify``;
docs/identify.md).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import sys
from pathlib import Path
from typing import Any

HELP = (
    "fit the inner loop (bandwidth, delay per axis), hover throttle, delays, cable length and "
    "body drag from a flight log and write a vehicle file"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", help="flight log CSV (companion run, or sim --flight-log)")
    p.add_argument(
        "--autopilot-log",
        default=None,
        metavar="FILE",
        help="the autopilot's own log (PX4 .ulg, ArduPilot .bin): the inner loop from its set "
        "point and attitude on one clock, which splits the telemetry and mocap delays",
    )
    p.add_argument(
        "--config",
        default=None,
        help="the deployment the flight used (its vehicle masses scale the thrust fit)",
    )
    p.add_argument("--vehicle-preset", default=None, help="vehicle preset of that deployment")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--order",
        type=int,
        choices=(1, 2),
        default=2,
        help="roll/pitch model: 2 = second order + delay (default), 1 = first order + delay "
        "(the files of earlier releases); both are fitted and reported",
    )
    p.add_argument("--out", required=True, metavar="VEHICLE.yaml", help="vehicle file to write")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _r(x: float, digits: int = 4) -> float:
    """``x`` to ``digits`` significant digits (a readable file)."""
    if x == 0 or not math.isfinite(x):
        return float(x)
    return float(f"{x:.{digits}g}")


def vehicle_document(res: Any, cfg: Any, log: str, ap_log: str | None) -> dict[str, Any]:
    """The vehicle file's mapping: configuration sections and the ``identify`` block."""
    v = cfg.vehicle
    m_A = v.quad_mass + v.load_mass
    u_h = res.hover_throttle
    full = m_A * v.gravity / u_h  # newtons at throttle 1, linear through the hover point
    identified = {
        a: {
            "bandwidth_rad_s": _r(bw),
            "delay_s": _r(d, 3) if d > 1e-5 else 0.0,
            **({"damping": _r(res.damping[a], 3)} if a in res.damping else {}),
        }
        for a, (bw, d) in res.inner.items()
    }
    fits = {
        f"{f.source} {f.axis}": {
            "bandwidth_rad_s": _r(f.bandwidth_rad_s),
            "delay_s": _r(f.delay_s, 3),
            "gain": _r(f.gain),
            "r2": _r(f.r2),
            "residual_rms": _r(f.residual_rms),
            "unit": f.unit,
            "samples": f.samples,
            "excitation_std": _r(f.excitation),
        }
        for f in [*res.attitude.values(), *res.via_mocap.values(), res.thrust]
        if f is not None
    }
    for name, f in res.second.items():
        fits[f"{name}, 2nd order"] = {
            "bandwidth_rad_s": _r(f.bandwidth_rad_s),
            "damping": _r(f.damping, 3) if f.damping is not None else None,
            "delay_s": _r(f.delay_s, 3),
            "held": f.held or None,
            "sigma": {k: _r(v, 2) for k, v in f.sigma.items()},
            "gain": _r(f.gain),
            "r2": _r(f.r2),
            "residual_rms": _r(f.residual_rms),
            "unit": f.unit,
            "samples": f.samples,
        }
    for f in res.mocap.values():
        fits[f"mocap lag {f.axis}"] = {
            "lag_s": _r(f.lag_s, 3),
            "gain": _r(f.gain),
            "r2": _r(f.r2),
            "residual_rms": _r(f.residual_rms),
            "unit": f.unit,
            "samples": f.samples,
        }
    return {
        "vehicle": {
            "quad_mass": v.quad_mass,
            "load_mass": v.load_mass,
            "cable_length": _r(res.cable_length_m),
        },
        "plant": {
            "model": "rigid-body",
            "inner_loop": "identified",
            "quad_mass": v.quad_mass,
            "load_mass": v.load_mass,
            "cable_length": _r(res.cable_length_m),
            "thrust_max": _r(full),
            "rigid_body": {
                "motor_thrust_max": _r(full / 4.0),
                # The fitted drag (design's controller.drag_ff reads it), when determined.
                **(
                    {"body_drag": _r(max(res.drag.drag_n_per_ms, 0.0), 3)}
                    if res.drag is not None and res.body_drag_written
                    else {}
                ),
            },
            "identified": identified,
            "delays": {
                "mocap_latency_s": _r(res.mocap_latency_s, 3)
                if res.mocap_latency_s > 1e-4
                else 0.0,
                **(
                    {
                        "attitude_delay_s": _r(res.attitude_delay_s, 3)
                        if res.attitude_delay_s > 1e-4
                        else 0.0
                    }
                    if res.attitude_delay_written
                    else {}
                ),
                "setpoint_delay_s": 0.0,
                **(
                    {}
                    if res.attitude_noise_deg is None
                    else {"attitude_noise_deg": _r(min(res.attitude_noise_deg, 20.0), 3)}
                ),
            },
        },
        "thrust_model": {"kind": "linear", "hover_throttle": _r(u_h)},
        "sim_vehicle": {"hover_throttle": _r(u_h)},
        "identify": {
            "log": str(log),
            "autopilot_log": ap_log,
            "written": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "sample_s": _r(res.sample_s),
            "duration_s": _r(res.duration_s),
            "fits": fits,
            "hover": {
                "throttle": _r(u_h),
                "samples": res.hover_samples,
                "slope_ratio": None
                if res.thrust_slope_ratio is None
                else _r(res.thrust_slope_ratio),
            },
            "cable": {
                "length_m": _r(res.cable_length_m),
                "spread_m": _r(res.cable_spread_m),
                "samples": res.cable_samples,
            },
            "delays": res.delay_note,
            "body_drag": None
            if res.drag is None
            else {
                "n_per_ms": _r(res.drag.drag_n_per_ms, 3),
                "sigma": _r(res.drag.sigma, 2),
                "r2": _r(res.drag.r2),
                "residual_rms_n": _r(res.drag.residual_rms),
                "speed_std_m_s": _r(res.drag.speed_std),
                "speed_max_m_s": _r(res.drag.speed_max),
                "samples": res.drag.samples,
                "written": res.body_drag_written,
            },
            "attitude_delay": {
                "s": _r(res.attitude_delay_s, 3),
                "written": res.attitude_delay_written,
            },
            # 1-sigma of each written parameter (fit Jacobian x residual correlation time).
            "sigma": {k: _r(v, 2) for k, v in res.sigma.items()},
            "notes": list(res.notes),
        },
    }


def report_lines(res: Any) -> list[str]:
    out = [f"{res.duration_s:.1f} s of engaged flight at {1e3 * res.sample_s:.1f} ms"]
    out += [f.line() for f in res.attitude.values()]
    out += [f.line() for f in res.mocap.values()]
    out += [f.line() for f in res.via_mocap.values()]
    out += [f"{f.line()}  <- {name}" for name, f in res.second.items()]
    if res.thrust is not None:
        out.append(res.thrust.line())
    if res.drag is not None:
        written = "written" if res.body_drag_written else "not written"
        out.append(f"{res.drag.line()}: {written} (plant.rigid_body.body_drag)")
    slope = (
        "" if res.thrust_slope_ratio is None else f", slope {res.thrust_slope_ratio:.3f} x linear"
    )
    out.append(f"hover throttle {res.hover_throttle:.4f} ({res.hover_samples} samples{slope})")
    out.append(
        f"cable length {res.cable_length_m:.4f} m (+-{res.cable_spread_m:.4f} m, 5-95 %, "
        f"{res.cable_samples} samples)"
    )
    out.append(
        f"delays: mocap {1e3 * res.mocap_latency_s:.1f} ms, attitude telemetry "
        f"{1e3 * res.attitude_delay_s:.1f} ms; {res.delay_note}"
    )
    sg = res.sigma

    def pm(key: str, k: float = 1.0, fmt: str = ".2f") -> str:
        return f" +-{k * sg[key]:{fmt}}" if key in sg else ""

    for a, (bw, d) in res.inner.items():
        z = res.damping.get(a)
        zs = "" if z is None else f", damping {z:.2f}{pm(a + '.damping')}"
        out.append(
            f"plant.identified.{a}: bandwidth {bw:.2f}{pm(a + '.bandwidth_rad_s')} rad/s{zs}, "
            f"delay {1e3 * d:.1f}{pm(a + '.delay_s', 1e3, '.1f')} ms"
        )
    return out


def main(args: argparse.Namespace) -> int:
    import yaml

    from companion.config import ConfigError, load_config
    from companion.runtime.logread import LogFormatError, read_flightlog
    from companion.sim.identify import IdentifyError, identify_flight

    try:
        cfg = load_config(args.config, list(args.set), vehicle_preset=args.vehicle_preset).config
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.config is None and args.vehicle_preset is None:
        v0 = cfg.vehicle
        print(
            f"warning: no --config or --vehicle-preset: the thrust fit and the file use the "
            f"default masses (vehicle.quad_mass {v0.quad_mass:g} kg, load_mass {v0.load_mass:g} "
            "kg); give the deployment the flight used",
            file=sys.stderr,
        )
    try:
        data = read_flightlog(args.log)
    except LogFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    autopilot = None
    if args.autopilot_log is not None:
        from companion.runtime.aplog import AutopilotLogError, align, read_autopilot_log

        try:
            ap = read_autopilot_log(args.autopilot_log)
            autopilot = (ap, align(data, ap).offset_s)
        except AutopilotLogError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    v = cfg.vehicle
    try:
        res = identify_flight(
            data,
            v.quad_mass,
            v.load_mass,
            v.gravity,
            autopilot=autopilot,
            where=str(args.log),
            order=args.order,
        )
    except IdentifyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    doc = vehicle_document(res, cfg, args.log, args.autopilot_log)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"# Vehicle file written by companion identify {args.log}"
        f"{' --autopilot-log ' + args.autopilot_log if args.autopilot_log else ''}.\n"
        "# Load it with --vehicle FILE (sim, montecarlo, tune, vehicle, demo, design).\n"
        "# Masses are the deployment's (identify cannot weigh); the identify block is the fit's\n"
        "# provenance and quality, not configuration.\n"
    )
    out.write_text(header + yaml.safe_dump(doc, sort_keys=False))
    # The file must load as a layer over the deployment it came from.
    try:
        load_config(
            args.config, list(args.set), vehicle_preset=args.vehicle_preset, vehicle_file=out
        )
    except (ConfigError, ValueError) as exc:
        print(f"error: {out}: the written vehicle file does not load: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"vehicle_file": str(out), **doc}))
    else:
        for line in report_lines(res):
            print(line)
        for n in res.notes:
            print(f"note: {n}")
        print(f"vehicle file: {out}")
    return 0
