"""``companion check-config FILE``: validate a config and print its warnings."""

from __future__ import annotations

import argparse
import sys

from companion.config import ConfigError, load_config

HELP = "validate a YAML config; print errors (file:line: key) and warnings"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="YAML file or shipped config name")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")


def main(args: argparse.Namespace) -> int:
    try:
        loaded = load_config(args.config, args.set)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for w in loaded.warnings:
        print(f"warning: {w}")  # located: file:line: key: ...
    print(f"ok: {loaded.path} ({len(loaded.warnings)} warning(s))")
    return 0
