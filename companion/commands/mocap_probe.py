"""``companion mocap-probe``: listen to a mocap stream and print the decoded bodies in NED/FRD
(spec ``mocap.md``: every wire format, "Frames -> NED"), to check axes, ids and rate on site."""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import math
import sys

from companion.geometry import euler_from_quat
from companion.mocap import MocapReceiver, TrackedFrame, parse_hostport
from companion.mocap.natnet import DATA_PORT, parse_version
from companion.mocap.vicon import DEFAULT_PORT as VICON_PORT

HELP = "print decoded mocap bodies (NED/FRD) from a QSLM, NatNet or Vicon stream"

DEFAULT_LISTEN = {
    "qslm": "127.0.0.1:15005",
    "natnet": f"0.0.0.0:{DATA_PORT}",
    "vicon": f"0.0.0.0:{VICON_PORT}",
}
# The native world of each source, so that the defaults print sensible NED.
DEFAULT_AXES = {"qslm": "ned", "natnet": "y-up", "vicon": "z-up"}


def _hostport(text: str) -> str:
    try:
        parse_hostport(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _version(text: str) -> str:
    try:
        parse_version(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _positive(text: str) -> float:
    v = float(text)
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be > 0: {text}")
    return v


def _count(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1: {text}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--format", choices=sorted(DEFAULT_LISTEN), default="qslm")
    p.add_argument(
        "--listen",
        type=_hostport,
        metavar="HOST:PORT",
        help="address to bind (default: qslm 127.0.0.1:15005, natnet :1511, vicon :51001)",
    )
    p.add_argument("--natnet-version", type=_version, metavar="X.Y", help="else from the server")
    p.add_argument("--server", metavar="HOST", help="NatNet server: unicast NAT_CONNECT to it")
    p.add_argument("--command-port", type=int, default=1510, help="NatNet server command port")
    p.add_argument(
        "--axes",
        choices=["ned", "y-up", "z-up", "enu"],
        help="mocap axes (default: qslm ned, natnet y-up, vicon z-up)",
    )
    p.add_argument("--yaw-offset-deg", type=float, default=0.0, metavar="D")
    p.add_argument("--allow-from", action="append", default=[], metavar="IP[/NET]")
    p.add_argument("--count", type=_count, metavar="N", help="exit 0 after N frames")
    p.add_argument("--timeout", type=_positive, metavar="S", help="give up after S seconds")
    p.add_argument("--json", action="store_true", help="one JSON object per frame per line")


def _body_json(b) -> dict:
    return {
        "id": b.body_id,
        "name": b.name,
        "valid": b.valid,
        "position_ned": [round(v, 6) for v in b.p],
        "quaternion_wxyz": [round(v, 7) for v in b.quat],
    }


def _print_text(f: TrackedFrame, rate: float | None, gaps: int) -> None:
    rate_s = f"{rate:6.1f} Hz" if rate is not None else "   -- Hz"
    print(f"frame {f.seq}  {rate_s}  gaps {gaps}  bodies {len(f.bodies)}")
    for b in f.bodies:
        roll, pitch, yaw = (math.degrees(a) for a in euler_from_quat(b.quat))
        n, e, d = b.p
        flag = "valid" if b.valid else "LOST "
        print(
            f"  id {b.body_id:4d} {b.name[:24]!r:26} {flag} "
            f"NED {n:+8.3f} {e:+8.3f} {d:+8.3f} m  "
            f"yaw {yaw:+7.1f} pitch {pitch:+6.1f} roll {roll:+6.1f} deg"
        )
    sys.stdout.flush()


async def _run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from companion.config.runtime import MocapConfig

    fmt = args.format
    if fmt == "natnet" and args.server is None and args.natnet_version is None:
        # Multicast frames do not carry the version and nobody asked the server for it.
        print("mocap-probe: natnet needs --server or --natnet-version", file=sys.stderr)
        return 2
    queue: asyncio.Queue[TrackedFrame] = asyncio.Queue()
    try:
        cfg = MocapConfig(
            format=fmt,
            listen=args.listen or DEFAULT_LISTEN[fmt],
            allow_from=args.allow_from,
            axes=args.axes or DEFAULT_AXES[fmt],
            yaw_offset_deg=args.yaw_offset_deg,
            natnet_server=args.server,
            natnet_version=args.natnet_version,
            natnet_command_port=args.command_port,
        )
        rx = MocapReceiver(cfg, on_frame=queue.put_nowait)
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        print(f"mocap-probe: bad arguments: {where}: {err['msg']}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"mocap-probe: bad arguments: {e}", file=sys.stderr)
        return 2
    try:
        await rx.start()
    except OSError as e:
        print(f"mocap-probe: cannot listen on {cfg.listen}: {e.strerror or e}", file=sys.stderr)
        rx.close()
        return 2
    loop = asyncio.get_running_loop()
    deadline = None if args.timeout is None else loop.time() + args.timeout
    times: collections.deque[float] = collections.deque(maxlen=50)
    n = 0
    try:
        while args.count is None or n < args.count:
            wait = None if deadline is None else deadline - loop.time()
            if wait is not None and wait <= 0:
                break
            try:
                f = await asyncio.wait_for(queue.get(), wait)
            except asyncio.TimeoutError:
                break
            n += 1
            times.append(f.t_recv)
            if args.json:
                print(json.dumps({"frame": f.seq, "bodies": [_body_json(b) for b in f.bodies]}))
                sys.stdout.flush()
            else:
                span = times[-1] - times[0]
                rate = (len(times) - 1) / span if len(times) > 1 and span > 0 else None
                _print_text(f, rate, rx.stats.gaps)
    finally:
        rx.close()
    st = rx.stats
    print(
        f"mocap-probe: {n} frame(s); received {st.received}, malformed {st.malformed or 0}, "
        f"rejected source {st.rejected_source}, gaps {st.gaps}, reordered {st.reordered}, "
        f"duplicates {st.duplicates}, SO_RCVBUF {rx.rcvbuf_granted}",
        file=sys.stderr,
    )
    if n == 0:
        print(f"mocap-probe: no frames on {cfg.listen}", file=sys.stderr)
        return 1
    if args.count is not None and n < args.count:
        print(f"mocap-probe: timeout after {n} of {args.count} frames", file=sys.stderr)
        return 1
    return 0


def main(args: argparse.Namespace) -> int:
    try:
        return asyncio.run(_run(args))
    except KeyboardInterrupt:
        return 0
