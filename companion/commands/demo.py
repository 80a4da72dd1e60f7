"""``companion demo``: the whole system on one machine, SITL-style.

Starts the simulated MAVLink vehicle (``companion vehicle``) and the companion (``companion run``)
as two real processes over loopback (free UDP ports picked at start), flies the paper's case-2
climbing circle from a hover hand-over, then prints a summary (RMSE over the flight and over
t >= 5 s after engagement, aborts, mocap drops, late cycles) and the paths of the flight log and of
its figures. ``--json`` prints the summary as one JSON object. After an abort the vehicle keeps
flying (its own position hold) for ``--linger`` seconds before it is stopped, so that floor
contacts after the hand-back count too.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from companion.config import ConfigError, load_config, load_for_flight

from .airframe_flags import add_airframe_arguments, airframe_argv, airframe_overrides
from .argtypes import nonnegative_float, positive_float

# The SITL vehicle each personality's demo flies (companion.config.presets), and the deployment
# whose controller it flies (configs/demo.yaml itself has none).
DEFAULT_PRESETS = {"px4": "px4-sih", "ardupilot": "ardupilot-quad"}
DEPLOYMENTS = {"px4": "px4_mocap", "ardupilot": "ardupilot_mocap"}
DEPLOYMENT_SECTIONS = ("controller", "estimator")

HELP = "fly the simulated vehicle with the companion over loopback (two processes) and summarise"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="demo", help="YAML file or shipped config (default: demo)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument(
        "--duration", type=positive_float, default=15.0, help="mission seconds (default 15)"
    )
    p.add_argument("--out", default="out/demo", help="directory for the flight log and figures")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override for both processes",
    )
    p.add_argument(
        "--linger",
        type=nonnegative_float,
        default=3.0,
        metavar="S",
        help="after an abort, keep the vehicle flying (its own position hold) S seconds so that a "
        "crash after the hand-back still counts in floor_events (default 3)",
    )
    p.add_argument("--no-plot", action="store_true", help="skip the figures")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_airframe_arguments(p)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def steady_rmse(log: Path, after: float = 5.0) -> tuple[float | None, float | None]:
    """(RMSE over the engaged flight, RMSE over t >= ``after`` s after engagement) from a log."""
    t0 = None
    se = se_s = 0.0
    n = n_s = 0
    with log.open(newline="") as fh:
        for row in csv.DictReader(fh):
            if row.get("phase") != "ENGAGED":
                continue
            try:
                t = float(row["t"])
                e2 = sum(float(row[f"e_p_{a}"]) ** 2 for a in "xyz")
            except (KeyError, ValueError):
                continue
            t0 = t if t0 is None else t0
            se, n = se + e2, n + 1
            if t - t0 >= after:
                se_s, n_s = se_s + e2, n_s + 1
    return (math.sqrt(se / n) if n else None, math.sqrt(se_s / n_s) if n_s else None)


def steady_chatter(log: Path, after: float = 5.0) -> dict[str, float]:
    """Set-point chatter (companion/sim/chatter.py) of the sent set points from ``after`` s
    after engagement on: the steady window of :func:`steady_rmse`, as ``companion sim`` takes it."""
    from companion.sim.chatter import setpoint_chatter

    ts: list[float] = []
    qs: list[tuple[float, float, float, float]] = []
    with log.open(newline="") as fh:
        for row in csv.DictReader(fh):
            if row.get("phase") != "ENGAGED" or row.get("sent") != "1":
                continue
            try:
                q = tuple(float(row[f"sp_q{a}"]) for a in "wxyz")
                ts.append(float(row["t"]))
            except (KeyError, ValueError):
                continue
            qs.append(q)  # type: ignore[arg-type]
    if not ts:
        return {"roll_deg": math.nan, "pitch_deg": math.nan, "max_deg": math.nan}
    return setpoint_chatter(ts, qs, after=ts[0] + after)


def _stop(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def deployment_sections(autopilot: str) -> list[str]:
    """``--set`` items carrying the controller and estimator of the autopilot's shipped
    deployment (the tuned profile), as one JSON mapping each. The deployment ships its vehicle
    unset: the autopilot's SITL preset fills it (only the controller and estimator are taken)."""
    dep = load_config(DEPLOYMENTS[autopilot], vehicle_preset=DEFAULT_PRESETS[autopilot]).config
    return [
        f"{name}={json.dumps(getattr(dep, name).model_dump(mode='json'))}"
        for name in DEPLOYMENT_SECTIONS
    ]


def main(args: argparse.Namespace) -> int:
    try:
        # The shipped demo flies the vehicle of the autopilot (unless --vehicle-preset names
        # another) with the tuned controller of that autopilot's deployment; any other --config
        # flies as the file says.
        shipped = args.config == "demo"
        if shipped and args.vehicle_preset is None:
            args.vehicle_preset = DEFAULT_PRESETS[args.autopilot]
        own = deployment_sections(args.autopilot) if shipped else []
        args.set = own + list(args.set)
        # Checked here as the companion will fly it, so a mistake is one line before anything
        # starts (not a failed child process).
        loaded = load_for_flight(
            args.config,
            [f"mission.duration={args.duration}", *airframe_overrides(args), *args.set],
            args.vehicle_preset,
        )
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    cfg_path = str(loaded.path)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    log = out / f"flight-{args.autopilot}-{stamp}.csv"
    mav_port, mocap_port = free_udp_port(), free_udp_port()
    common = [f"--set={s}" for s in args.set]
    py = [sys.executable, "-m", "companion.cli"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    vehicle_cmd = (
        py
        + [
            "vehicle",
            "--config",
            cfg_path,
            "--autopilot",
            args.autopilot,
            "--mavlink",
            f"udpout:127.0.0.1:{mav_port}",
            "--mocap-to",
            f"127.0.0.1:{mocap_port}",
        ]
        + airframe_argv(args)
        + common
    )
    run_cmd = (
        py
        + [
            "run",
            "--config",
            cfg_path,
            "--autopilot",
            args.autopilot,
            "--mavlink",
            f"udpin:127.0.0.1:{mav_port}",
            "--mocap-listen",
            f"127.0.0.1:{mocap_port}",
            "--duration",
            str(args.duration + 10.0),
            "--log",
            str(log),
            "--json",
            f"--set=mission.duration={args.duration}",
        ]
        + (["--vehicle-preset", args.vehicle_preset] if args.vehicle_preset else [])
        + common
    )
    if not args.json:
        print(
            f"demo: vehicle ({args.autopilot}) -> udp 127.0.0.1:{mav_port} (MAVLink), "
            f"127.0.0.1:{mocap_port} (QSLM mocap); companion flies {args.duration:g} s of "
            f"{loaded.config.mission.reference.kind}",
            flush=True,
        )
    # The companion binds first (udpin), then the vehicle starts sending to it.
    run = subprocess.Popen(
        run_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    time.sleep(0.3)
    vehicle = subprocess.Popen(
        vehicle_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    summary: dict[str, Any] = {}
    try:
        try:
            r_out, r_err = run.communicate(timeout=args.duration + 60.0)
        except subprocess.TimeoutExpired:
            run.kill()
            r_out, r_err = run.communicate()
            print("error: the companion did not finish in time", file=sys.stderr)
        try:
            summary = json.loads(r_out.strip().splitlines()[-1]) if r_out.strip() else {}
        except (json.JSONDecodeError, IndexError):
            pass
        if summary.get("result") == "ABORT" and args.linger > 0 and vehicle.poll() is None:
            time.sleep(args.linger)
    finally:
        _stop(vehicle)
    if run.returncode == 2 and not summary:
        # The companion refused to start (config, ports, set-up): its own error line(s).
        errs = [ln for ln in (r_err or "").splitlines() if ln.startswith("error:")]
        for ln in errs or ["error: the companion did not start"]:
            print(ln, file=sys.stderr)
        return 2
    v_out = vehicle.stdout.read() if vehicle.stdout else ""
    vline = next((ln for ln in reversed(v_out.splitlines()) if ln.startswith("vehicle: t=")), "")
    vstats = {k: v for k, v in re.findall(r"(\w+)=(\S+)", vline)}
    full, steady = steady_rmse(log) if log.exists() else (None, None)
    ch = steady_chatter(log) if log.exists() else {}

    def finite(x: float | None) -> float | None:
        return x if x is not None and math.isfinite(x) else None

    result: dict[str, Any] = {
        "autopilot": args.autopilot,
        "result": summary.get("result", "FAILED"),
        "reason": summary.get("reason")
        or next(iter((r_err or "").strip().splitlines()[-1:]), "no summary"),
        "rmse_m": full,
        "rmse_steady_m": steady,
        # rms of the sent roll / pitch above 2 Hz for t >= 5 s (as companion sim reports it)
        "chatter_roll_deg": finite(ch.get("roll_deg")),
        "chatter_pitch_deg": finite(ch.get("pitch_deg")),
        "chatter_deg": finite(ch.get("max_deg")),
        "aborts": summary.get("aborts"),
        "abort_check": summary.get("abort_check"),
        "mocap_drops": summary.get("mocap_drops"),
        "late_cycles": summary.get("late_cycles"),
        "setpoints_sent": summary.get("sent"),
        "latency_p50_ms": summary.get("latency_p50_ms"),
        "vehicle_overruns": int(vstats["overruns"]) if "overruns" in vstats else None,
        "floor_events": int(vstats["floor_events"]) if "floor_events" in vstats else None,
        "vehicle_mode": vstats.get("mode"),
        "vehicle_setpoints_received": int(vstats["received"]) if "received" in vstats else None,
        "transitions": summary.get("transitions", []),
        "mavlink_streams": summary.get("mavlink_streams"),
        "hover_throttle": summary.get("hover_throttle"),
        "angle_boost_compensated": summary.get("angle_boost_compensated"),
        "autopilot_fallback": summary.get("autopilot_fallback"),
        "ekf_origin": summary.get("ekf_origin"),
        "vehicle_ekf_origin": vstats.get("ekf_origin"),
        "vehicle_home": vstats.get("home"),
        "log_path": str(log) if log.exists() else None,
        "plot_dir": None,
        "companion_exit": run.returncode,
    }
    if log.exists() and not args.no_plot:
        plot_dir = out / f"plots-{args.autopilot}-{stamp}"
        p = subprocess.run(
            py + ["plot", str(log), "--out", str(plot_dir)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        if p.returncode == 0:
            result["plot_dir"] = str(plot_dir)
    ok = run.returncode == 0 and result["result"] == "DONE"
    if args.json:
        print(json.dumps(result))
    else:
        f = lambda x: "n/a" if x is None else f"{x:.3f} m"  # noqa: E731
        cr, cp = result["chatter_roll_deg"], result["chatter_pitch_deg"]
        chatter = "n/a" if cr is None or cp is None else f"{cr:.1f}/{cp:.1f} deg"
        print(
            f"demo: {result['result']} ({result['reason']}); RMSE {f(full)} over the flight, "
            f"{f(steady)} for t >= 5 s; set-point chatter (roll/pitch > 2 Hz) {chatter}; "
            f"aborts {result['aborts']}, mocap drops "
            f"{result['mocap_drops']}, late cycles {result['late_cycles']}, vehicle overruns "
            f"{result['vehicle_overruns']}, floor events {result['floor_events']}"
        )
        print(f"log: {result['log_path']}")
        print(f"plots: {result['plot_dir']}")
        if not ok:
            print(r_err.strip()[-2000:], file=sys.stderr)
    return 0 if ok else 1
