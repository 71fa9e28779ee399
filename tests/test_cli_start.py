"""The command line starts without the heavy imports, and its command table says what the modules register."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from uavlink import cli

HEAVY = ("torch", "scipy", "matplotlib")


def _imported_after(code: str) -> dict[str, bool]:
    probe = code + f"\nimport json, sys\nprint(json.dumps({{m: m in sys.modules for m in {HEAVY!r}}}))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_importing_the_cli_imports_no_torch() -> None:
    assert _imported_after("import uavlink.cli") == {m: False for m in HEAVY}


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["eval", "/nonexistent/latest.pt", "--no-progress"],
        ["animate", "/nonexistent/run", "--out", "/nonexistent/a.gif"],
    ],
)
def test_help_and_one_line_errors_import_nothing_heavy(argv: list[str]) -> None:
    code = (
        "import contextlib, io, uavlink.cli\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
        f"    try:\n        rc = uavlink.cli.main({argv!r})\n    except SystemExit as e:\n        rc = e.code\n"
        "assert rc in (0, 2), rc"
    )
    assert _imported_after(code) == {m: False for m in HEAVY}


def test_command_table_matches_what_the_modules_register() -> None:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    registered = [(a.dest, a.help) for a in sub._choices_actions]
    assert registered == [(name, help_line) for name, (_, help_line) in cli.COMMANDS.items()]


@pytest.mark.parametrize("command", list(cli.COMMANDS))
def test_each_command_parses_with_only_its_own_modules(command: str) -> None:
    full = cli.build_parser()
    lazy = cli.build_parser(command)
    full_sub = next(a for a in full._actions if a.dest == "command").choices[command]
    lazy_sub = next(a for a in lazy._actions if a.dest == "command").choices[command]
    assert full_sub.format_help() == lazy_sub.format_help()


def test_an_unknown_command_is_a_one_line_argparse_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice: 'no-such-command'" in capsys.readouterr().err


def test_eval_of_a_missing_checkpoint_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["eval", "/nonexistent/latest.pt"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["uavlink: error: bad checkpoint /nonexistent/latest.pt: no such file"]


def test_bench_cli_times_every_case(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "cli", "--repeat", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    codes = {r["case"]: r["exit_codes"] for r in out["cases"]}
    assert codes["--help"] == [0]
    assert all(c == [2] for name, c in codes.items() if name != "--help"), codes
    assert all(r["median_wall_s"] > 0 and r["median_cpu_s"] >= 0 for r in out["cases"])


def test_bench_cli_rejects_a_bad_repeat(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "cli", "--repeat", "0"]) == 2
    assert "--repeat must be >= 1" in capsys.readouterr().err
