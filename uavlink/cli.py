"""The ``uavlink`` command line (SPEC section 6).

Each subcommand lives in the module that owns the work and registers
itself through a ``register(subparsers)`` function; this file only wires
them together, so no placeholder command is ever shipped.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

# Modules that contribute subcommands, in help order. A module that is not
# importable (an optional part not installed) is skipped, not faked.
SUBCOMMAND_MODULES = (
    "uavlink.bench",
    "policy.bench",
    "uavlink.env.animate",
    "policy.cli",
    "policy.sweep",
    "uavlink.flight.cli",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uavlink",
        description="Communication-aware multi-UAV relay deployment: env, training and MAVLink flight.")
    parser.add_argument("--version", action="version", version=f"uavlink {__import__('uavlink').__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
