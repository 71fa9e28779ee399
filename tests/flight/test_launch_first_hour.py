"""The first hour on the flight side: one-line errors with rc 2 (no traceback), missions by name, --force,
the port clash, replay of a missing or half-written run, help text, the progress line."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from uavlink.cli import build_parser, main
from uavlink.flight.launch.progress import ProgressLine
from uavlink.flight.mission.catalog import find_mission
from uavlink.flight.mission.model import MISSIONS_DIR, shipped_missions

REPO = Path(__file__).resolve().parents[2]
TRAINING_CKPT = REPO / "results" / "ours_5x10_rc_po.pt"
_BASE = 36000 + (os.getpid() % 40) * 100


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    "args, says",
    [
        (["--duration", "-5"], "--duration must be a positive number of seconds, got -5"),
        (["--duration", "0"], "--duration must be a positive number of seconds, got 0"),
        (["--speedup", "-2"], "--speedup must be a positive number (1 = real time), got -2"),
        (["--speedup", "0"], "--speedup must be a positive number (1 = real time), got 0"),
        (["--agents-per-process", "0"], "--agents-per-process must be >= 1"),
        (["--sim-processes", "-1"], "--sim-processes must be a whole number in 0..64"),
        (
            ["--agents-only", "--vehicles-at", "127.0.0.1", "--mesh-key-file", "k", "--sim-processes", "2"],
            "--sim-processes belongs to the vehicle side",
        ),
    ],
)
def test_launch_rejects_bad_options_up_front(args, says, tmp_path, capsys):
    assert main(["launch", *args, "--out", str(tmp_path / "run")]) == 2
    assert says in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "run").exists()  # nothing started, nothing written


def test_launch_finds_a_bundled_mission_by_name(tmp_path, capsys):
    assert find_mission("agent_failure") == MISSIONS_DIR / "agent_failure.toml"
    assert find_mission("agent_failure.toml") == MISSIONS_DIR / "agent_failure.toml"
    # by name, the launch gets past the mission to the (missing) actor
    assert (
        main(["launch", "agent_failure", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "r")]) == 2
    )
    assert "(from --checkpoint)" in _one_line(capsys.readouterr().err)
    assert main(["launch", "no_such_mission"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert (
        "no bundled mission named 'no_such_mission'" in line and "agent_failure" in line and "uavlink missions" in line
    )


def test_missions_lists_every_bundled_mission_a_line_each(capsys):
    assert main(["missions"]) == 0
    out = capsys.readouterr().out.splitlines()
    names = [p.stem for p in shipped_missions()]
    assert len(out) == 1 + len(names) and "agent_failure" in names
    for name, line in zip(names, out[1:]):
        assert line.split()[0] == name and " s, seed " in line and "actor missing" not in line


def test_launch_names_a_training_checkpoint_and_the_command_for_it(tmp_path, capsys):
    assert TRAINING_CKPT.is_file()
    assert main(["launch", "--checkpoint", str(TRAINING_CKPT), "--out", str(tmp_path / "r")]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "is a training checkpoint, not an exported actor" in line and "uavlink export" in line
    assert "corrupt" not in line


def test_eval_names_the_exported_actor_and_the_command_for_it(capsys):
    actor = REPO / "results" / "ours_5x10_rc_po_actor.pt"
    assert main(["eval", str(actor), "--no-progress"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "is an exported actor" in line and "uavlink launch --checkpoint" in line and "weights_only" not in line


def test_launch_into_an_existing_run_refuses_without_force(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "world.jsonl").write_text('{"step": 0}\n')
    assert main(["launch", "--out", str(run)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"{run} already holds a run (world.jsonl)" in line and "--force" in line
    # --force gets past the check (to the missing actor here, so nothing flies)
    assert main(["launch", "--out", str(run), "--force", "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "(from --checkpoint)" in _one_line(capsys.readouterr().err)


def test_port_clash_names_the_port_and_the_port_option(tmp_path):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", _BASE + 2000))  # the host's radio port of --port-base _BASE
    try:
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "uavlink",
                "launch",
                "--lockstep",
                "--duration",
                "1",
                "--quiet",
                "--out",
                str(tmp_path / "r"),
                "--port-base",
                str(_BASE),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        busy.close()
    assert r.returncode == 3
    line = _one_line(r.stderr)
    assert f"UDP port {_BASE + 2000} on 127.0.0.1 is already in use" in line and "--port-base" in line
    assert "None" not in line


def test_replay_of_a_missing_or_half_written_run_is_one_line(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nope")]) == 2
    assert "no such run directory" in _one_line(capsys.readouterr().err)
    half = tmp_path / "half"
    (half / "logs").mkdir(parents=True)
    (half / "logs" / "events-0.jsonl").write_text("")
    (half / "mission.toml").write_text((MISSIONS_DIR / "relay_5x10.toml").read_text())
    assert main(["replay", str(half)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "not a complete run directory: no events.jsonl" in line and "before it summarised" in line


@pytest.mark.parametrize(
    "command",
    [["train"], ["eval"], ["milp"], ["launch"], ["replay"], ["missions"], ["animate"], ["bench", "train"], ["export"]],
)
def test_every_option_has_help_text(command):
    parser = build_parser()
    sub = parser
    for word in command:
        sub = next(a for a in sub._actions if a.__class__.__name__ == "_SubParsersAction").choices[word]
    missing = [a.dest for a in sub._actions if a.dest != "help" and not (a.help or "").strip()]
    assert not missing, f"{' '.join(command)}: no help for {missing}"


def _help_text(parser, *words):
    """What ``prog WORDS --help`` prints, from the parser itself (print_help writes format_help)."""
    sub = parser
    for word in words:
        sub = next(a for a in sub._actions if a.__class__.__name__ == "_SubParsersAction").choices[word]
    return sub.format_help()


def test_help_shows_defaults_and_no_markup():
    # One real `--help` through the module entry point; the rest from the same parsers in-process
    # (each subprocess pays about 4 s of imports, and they made this the slowest test of the file).
    r = subprocess.run([sys.executable, "-m", "uavlink", "train", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    train = r.stdout
    assert train == _help_text(build_parser(), "train")
    for opt in ("--num-uavs M", "--comm {uc,rc}", "--obs {fo,po}"):
        assert opt in train
    assert "(default: 5)" in train and "(default: rc)" in train and "(default: po)" in train
    assert "(default: 50)" in _help_text(build_parser(), "eval")
    launch = _help_text(build_parser(), "launch")
    assert "--quiet" in launch and "(default: auto)" in launch and "--force" in launch  # --agents-per-process
    for words in (("bench",), ("bench", "env"), ("bench", "train"), ("bench", "flight")):
        text = _help_text(build_parser(), *words)
        assert "``" not in text and "**" not in text, words
    from autopilot_sim.cli import build_parser as sim_parser

    assert "autopilot-sim bench" in sim_parser().format_help()


def test_progress_line_is_labelled_with_step_total_and_eta():
    pl = ProgressLine(total_steps=200)
    first = pl.line(
        {
            "t": 10.0,
            "phase": "mission",
            "step": 10,
            "coverage": 0.4,
            "links": 3,
            "modes": ["OFFBOARD"] * 5,
            "wall": 20.0,
        }
    )
    assert "step   10/200" in first and "ETA -" in first and "coverage now  0.40 mean  0.40" in first
    later = pl.line(
        {
            "t": 20.0,
            "phase": "mission",
            "step": 110,
            "coverage": 0.6,
            "links": 4,
            "modes": ["OFFBOARD"] * 4 + ["AUTO.LOITER"],
            "wall": 30.0,
        }
    )
    # 100 steps in 10 s of wall time: 90 steps left take 9 s
    assert "step  110/200" in later and "ETA 9s" in later and "mean  0.50" in later
    assert "linked pairs 4" in later and "OFFBOARDx4 LOITERx1" in later
