"""``companion plot LOG --out DIR``: the figures of ``companion sim --plot`` from a flight log.

3-D path, position error, velocity error, disturbance estimates and control inputs (companion.plots),
with flight phase changes, supervisor level changes, autopilot mode changes and gain reloads as
vertical markers.
"""

from __future__ import annotations

import argparse
import sys

HELP = "draw a flight log's figures (path, errors, disturbances, inputs, events) as PNG"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", help="flight log CSV written by companion run")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the PNG files")
    p.add_argument("--title", default=None, help="figure title (default: the log's name)")
    p.add_argument("--prefix", default="", help="file name prefix of the figures")


def main(args: argparse.Namespace) -> int:
    from companion.plots import plot_series
    from companion.runtime.logread import LogFormatError, read_flightlog, series_from_log

    try:
        data = read_flightlog(args.log)
    except LogFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if data.n == 0:
        print(f"error: {args.log}: no rows", file=sys.stderr)
        return 2
    s = series_from_log(data, args.title)
    paths = plot_series(s, args.out, prefix=args.prefix)
    for p in paths:
        print(p)
    print(f"plot: {data.n} rows, {len(s.events)} event markers, {len(paths)} figures in {args.out}")
    return 0
