"""``pneumatic``: the project's command line (``pneumatic --help``).

Each subcommand lives in a module with ``register(subparsers)``; that function adds its parser and
``set_defaults(func=handler)``. A handler returns the exit status. Usage errors (unknown name,
out-of-range value) raise :class:`~pneumatic_control.errors.UsageError` and exit with status 2 and
one line on stderr, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from pneumatic_control.errors import PneumaticError, report

#: Modules that contribute subcommands, in ``--help`` order.
SUBCOMMAND_MODULES = (
    "pneumatic_control.cli.sim",  # simulate, compare, tune
    "pneumatic_control.cli.robustness",  # robustness (mismatch study)
    "pneumatic_control.cli.run",  # run (headless ROS graph)
    "pneumatic_control.cli.bag",  # record, replay, analyze, recover
    "pneumatic_control.cli.identify",  # identify
    "pneumatic_control.cli.twin",  # twin modbus, twin serial (hardware twins)
    "pneumatic_control.cli.io",  # io check, io jog, io home (bring-up of a bench)
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pneumatic",
        description="ESO + backstepping sliding-mode control of a pneumatic cylinder (ROS 2 Jazzy).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PneumaticError as exc:
        return report(f"pneumatic {args.command}", exc)
    except KeyboardInterrupt:
        print(f"pneumatic {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
