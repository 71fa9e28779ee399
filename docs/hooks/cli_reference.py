"""MkDocs hook: the command-line reference, generated from the argparse parsers at build time.

A page that contains the line ``<!-- cli-reference -->`` gets, in its place, one section per command
and subcommand with the ``--help`` text that command prints. The parsers are the ones the programs
run (``uavlink.cli.build_parser``, ``autopilot_sim.cli.build_parser``; ``autopilot-sim bench`` builds
its own inside its ``main``, so its help is captured from there), so the reference cannot drift from
the code.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os

MARKER = "<!-- cli-reference -->"
WIDTH = "100"


def _subparsers(parser: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser]]:
    out = []
    for action in parser._actions:  # argparse keeps the subcommands in its _SubParsersAction
        if isinstance(action, argparse._SubParsersAction):
            out.extend(action.choices.items())
    return out


def _section(prog: str, help_text: str, level: int) -> str:
    return f"{'#' * level} `{prog}`\n\n```text\n{help_text.rstrip()}\n```\n"


def _walk(parser: argparse.ArgumentParser, level: int) -> list[str]:
    parts = [_section(parser.prog, parser.format_help(), level)]
    for _name, sub in _subparsers(parser):
        parts.extend(_walk(sub, min(level + 1, 4)))
    return parts


def _captured_help(main) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
        main(["--help"])
    return buf.getvalue()


def cli_reference() -> str:
    """Every command's ``--help``, as Markdown sections."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH  # argparse wraps at $COLUMNS; fix it so the page does not depend on a terminal
    try:
        from autopilot_sim import bench as apsim_bench
        from autopilot_sim.cli import build_parser as apsim_parser
        from uavlink.cli import build_parser as uavlink_parser

        parts = _walk(uavlink_parser(), 2)
        parts.append(_section("autopilot-sim", apsim_parser().format_help(), 2))
        parts.append(_section("autopilot-sim bench", _captured_help(apsim_bench.main), 3))
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(parts)


def on_page_markdown(markdown: str, page, config, files) -> str:  # MkDocs hook signature
    if MARKER not in markdown:
        return markdown
    return markdown.replace(MARKER, cli_reference())
