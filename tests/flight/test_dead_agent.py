"""An agent process that dies of an error in lockstep (not a scripted kill): the vehicles' barrier and the
radio stop waiting for it after a few guards (autopilot_sim ``lockstep_drop_after``, mesh
``drop_after_guards``), so the rest of the swarm flies on at lockstep pace instead of waiting out a guard
every period. Checked on the traces: the number of guard expiries, not the wall time."""

import json
import os
import signal
from pathlib import Path

import pytest
from launchproc import LaunchProcess

from uavlink.flight.mission.model import MISSIONS_DIR

pytestmark = pytest.mark.slow
_BASE = 30000 + (os.getpid() % 20) * 300


def _agent_pid(uav: int, out: Path) -> int | None:
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if (
            b"uavlink.flight.agent" in argv
            and b"--uav" in argv
            and argv[argv.index(b"--uav") + 1] == str(uav).encode()
            and str(out / "run.json").encode() in argv
        ):
            return int(d.name)
    return None


def test_the_swarm_flies_on_when_an_agent_process_dies(tmp_path, standin_actor):
    out = tmp_path / "run"
    launch = LaunchProcess(
        [
            MISSIONS_DIR / "relay_3x6.toml",
            "--lockstep",
            "--duration",
            "8",
            "--out",
            out,
            "--checkpoint",
            standin_actor,
            "--port-base",
            _BASE,
            "--agents-per-process",
            "1",
        ]
    )
    launch.wait_for("stage mission")
    pid = _agent_pid(2, out)
    assert pid is not None, "".join(launch.lines)
    os.kill(pid, signal.SIGKILL)  # a crash: no landing, no goodbye
    rc, err = launch.finish(300)
    assert rc == 4, err[-3000:]  # the launch says an agent failed
    assert "agent 2 exited with -9" in err
    host = json.loads((out / "host.json").read_text())
    assert host["ended"] == "finished"
    st = host["sim_stats"]
    # Without the rule every period after the crash waits out the 2 s guard: about 80 expiries here (the
    # crash comes at the mission's start). With it: the 3 before the drop, and maybe one or two more: the
    # radio's own 3 guards hold the other agents' setpoints, and they can lag the barrier's by a period.
    assert st["lockstep_dropped"] == 1 and st["lockstep_guard_expiries"] <= 10, st
    assert host["radio_guard_expiries"] <= 10 and host["radio_dropped_silent"] <= 1
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 80
    assert [a["finished"] for a in s["agents"] if a["uav"] != 2] == [True, True]
