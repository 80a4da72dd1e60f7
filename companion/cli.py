"""``companion`` command line: one subcommand per module in ``companion.commands``.

Each command module defines ``HELP``, ``add_arguments(parser)`` and ``main(args) -> int``; they are
imported lazily so that ``companion run`` does not pay for matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import NoReturn

COMMANDS: dict[str, str] = {
    "sim": "sim",
    "check-config": "check_config",
    "run": "run",
    "vehicle": "vehicle",
    "demo": "demo",
    "plot": "plot",
    "replay": "replay",
    "mocap-probe": "mocap_probe",
    "montecarlo": "montecarlo",
    "tune": "tune",
    "identify": "identify",
}


class _Parser(argparse.ArgumentParser):
    """Command-line mistakes as one line (``companion CMD: error: ...``, exit 2), not the usage
    block: the same shape as every other ``error:`` the commands print."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _load(name: str):  # noqa: ANN202 - returns a module
    return importlib.import_module(f"companion.commands.{COMMANDS[name]}")


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = _Parser(
        prog="companion",
        description="Fly a quadrotor with a cable-slung load: mocap in, the composite backstepping "
        "controller, MAVLink attitude set points out; with a simulated vehicle and tools.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if a in COMMANDS), None)
    for name in COMMANDS:
        if wanted is not None and name != wanted:
            sub.add_parser(name)
            continue
        try:
            mod = _load(name)
        except ModuleNotFoundError:
            continue
        text = getattr(mod, "HELP", None)
        help_ = text.replace("%", "%%") if text else None  # argparse %-formats help strings
        p = sub.add_parser(name, help=help_, description=text)  # descriptions are not formatted
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "_main", None):
        parser.print_help()
        return 2
    args._argv = list(argv)  # the command line, for provenance (companion tune)
    from companion.config import ConfigError

    try:
        return int(args._main(args) or 0)
    except ConfigError as exc:  # a command that did not catch its own config error
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
