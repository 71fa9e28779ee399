"""The ``uavlink`` command line (design.md#command-line).

Each subcommand lives in the module that owns the work and registers
itself through a ``register(subparsers)`` function; this file only wires
them together, so no placeholder command is ever shipped.

Start-up time: importing every subcommand's module costs seconds (torch,
scipy, matplotlib, the flight stack), and ``uavlink --help`` or a one-line
error should answer at once. So ``COMMANDS`` names, for each command, the
modules that register it and its one-line help: ``uavlink --help`` is built
from that table alone, and ``uavlink COMMAND ...`` imports only COMMAND's
modules. ``build_parser()`` with no command imports all of them (the full
parser, for the docs and the tests); ``tests/test_cli_start.py`` checks that
the table says what the modules register.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import Any

# Modules that contribute subcommands, in help order. A module that is not
# importable (an optional part not installed) is skipped, not faked.
SUBCOMMAND_MODULES = (
    "uavlink.bench",
    "policy.bench",
    "uavlink.clibench",
    "uavlink.animate",
    "policy.cli",
    "policy.sweep",
    "policy.reproduce",
    "uavlink.flight.cli",
)

# command -> (the modules whose register() adds it or its sub-commands, its help line), in help order.
COMMANDS: dict[str, tuple[tuple[str, ...], str]] = {
    "bench": (
        ("uavlink.bench", "policy.bench", "uavlink.clibench", "uavlink.flight.cli"),
        "benchmarks (design.md#targets): env, train, flight",
    ),
    "animate": (
        ("uavlink.animate",),
        "a GIF of a trained checkpoint in the env, of a flown run (RUN_DIR), or of a built-in policy",
    ),
    "train": (("policy.cli",), "train a policy with CTDE PPO"),
    "eval": (("policy.cli",), "evaluate a checkpoint (or a reference controller) on fixed seeds, with the MILP ratio"),
    "milp": (("policy.cli",), "MILP / greedy coverage bound on the evaluation episodes"),
    "plot-curves": (("policy.cli",), "learning curves (PNG) from progress CSVs"),
    "table": (("policy.cli",), "results table (mean +- std over training seeds) from eval JSONs"),
    "export": (
        ("policy.cli",),
        "write the decentralized actor as a weights-only file (data, no code) for the flight stack",
    ),
    "sweep": (("policy.sweep",), "a grid of train + eval trials (Ray when installed, else in-process)"),
    "reproduce": (("policy.reproduce",), "the paper's table, zero-shot study and figures -> results/paper/"),
    "launch": (("uavlink.flight.cli",), "fly a mission: autopilot_sim vehicles, world, radio and N agents"),
    "missions": (("uavlink.flight.cli",), "list the bundled missions, a line each (launch takes a name or a path)"),
    "replay": (("uavlink.flight.cli",), "re-run the agents' decisions from a run's traces and compare"),
    "merge": (("uavlink.flight.cli",), "join the two run directories of a launch split across machines"),
    "fuzz": (("uavlink.flight.cli",), "hostile inputs to vehicles, mesh and radio during a lockstep flight"),
    "fidelity": (
        ("uavlink.flight.cli",),
        "flight vs env: coverage gap, position RMS and velocity response, per vehicle profile and setpoint rule",
    ),
}


def _top_parser() -> tuple[argparse.ArgumentParser, Any]:
    parser = argparse.ArgumentParser(
        prog="uavlink", description="Communication-aware multi-UAV relay deployment: env, training and MAVLink flight."
    )
    parser.add_argument("--version", action="version", version=f"uavlink {__import__('uavlink').__version__}")
    return parser, parser.add_subparsers(dest="command", metavar="COMMAND")


def _register(sub: Any, modules: Sequence[str]) -> None:
    for name in modules:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue
            raise
        module.register(sub)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser (every module imported), or with ``command`` only that command's modules imported
    and every other command listed by its help line (enough for ``--help`` and for parsing COMMAND)."""
    parser, sub = _top_parser()
    if command is None:
        _register(sub, SUBCOMMAND_MODULES)
        return parser
    if command in COMMANDS:
        _register(sub, [m for m in SUBCOMMAND_MODULES if m in COMMANDS[command][0]])
    for name, (_, help_line) in COMMANDS.items():
        if name not in sub.choices:
            # A listing only: parsing never reaches it, since the command typed is the one registered.
            sub.add_parser(name, help=help_line, add_help=False)
    return parser


def _command(argv: Sequence[str]) -> str:
    """The command word: the first argument that is not an option (the top level's only options, -h and
    --version, take no value)."""
    return next((a for a in argv if not a.startswith("-")), "")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command(argv))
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
