"""Ctrl-C rules of `uavlink launch` (README "Interrupts and exit codes"): SIGINT to a launched
lockstep flight at each stage; the exit code is 130 whenever the interrupt lands."""

import json
import os
import signal
import time

import pytest
from launchproc import LaunchProcess

from uavlink.flight.launch.finish import EXIT_INTERRUPTED
from uavlink.flight.launch.supervise import LANDING_NOTICE
from uavlink.flight.mission.model import MISSIONS_DIR

pytestmark = pytest.mark.slow
_BASE = 43000 + (os.getpid() % 20) * 400


class Launch(LaunchProcess):
    """`uavlink launch --lockstep` of relay_3x6."""

    def __init__(self, out, actor, slot, duration=30.0):
        super().__init__(
            [
                MISSIONS_DIR / "relay_3x6.toml",
                "--lockstep",
                "--duration",
                duration,
                "--out",
                out,
                "--checkpoint",
                actor,
                "--port-base",
                _BASE + 100 * slot,
                "--agents-per-process",
                "3",
            ]
        )


def _no_noise(out, err):
    logs = err + "".join(p.read_text() for p in (out / "logs").glob("*.log"))
    assert "Traceback" not in logs and "KeyboardInterrupt" not in logs, logs[-3000:]
    assert "exited with -15" not in err and "exited with" not in err, err[-2000:]


def _results(out):
    return [json.loads((out / "logs" / f"agent-{i}.json").read_text()) for i in range(3)]


def test_ctrl_c_in_the_mission_lands_visibly_and_exits_130(tmp_path, standin_actor):
    out = tmp_path / "run"
    lc = Launch(out, standin_actor, 0)
    lc.wait_for("stage mission")
    time.sleep(0.5)  # a few mission steps
    lc.p.send_signal(signal.SIGINT)
    lc.wait_for(LANDING_NOTICE, 10)
    rc, err = lc.finish()
    assert rc == EXIT_INTERRUPTED, err[-2000:]
    _no_noise(out, err)
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and 0 < s["steps"] < 300
    assert all(r["finished"] and r["phase"] == "landed" for r in _results(out))
    assert not any(v["armed"] for v in json.loads((out / "host.json").read_text())["vehicles"])


def test_second_ctrl_c_stops_now(tmp_path, standin_actor):
    out = tmp_path / "run"
    lc = Launch(out, standin_actor, 1)
    lc.wait_for("stage mission")
    lc.p.send_signal(signal.SIGINT)
    lc.wait_for(LANDING_NOTICE, 10)
    lc.p.send_signal(signal.SIGINT)
    rc, err = lc.finish()
    assert rc == EXIT_INTERRUPTED and "stopping now" in err, err[-2000:]
    _no_noise(out, err)
    assert json.loads((out / "summary.json").read_text())["interrupted"] is True
    # stopped by the signal, not by a landing that ran to the end
    assert json.loads((out / "host.json").read_text())["ended"] == "signal", err[-2000:]


def test_ctrl_c_during_takeoff_ends_fast(tmp_path, standin_actor):
    out = tmp_path / "run"
    lc = Launch(out, standin_actor, 2)
    lc.wait_for("stage takeoff")
    lc.p.send_signal(signal.SIGINT)
    lc.wait_for(LANDING_NOTICE, 10)
    rc, err = lc.finish()
    assert rc == EXIT_INTERRUPTED, err[-2000:]
    _no_noise(out, err)
    host = json.loads((out / "host.json").read_text())
    # The fast way out, read from the traces rather than a stopwatch: the host ended by itself once every
    # vehicle was down, not by the launcher's stop after its 15 s grace (which once made this 50 s).
    assert host["ended"] in ("finished", "interrupted_on_ground"), (host["ended"], err[-2000:])
    assert "stopping the host" not in err, err[-2000:]
    assert host["world"]["steps"] == 0 and not any(v["armed"] for v in host["vehicles"])
    assert all(r["interrupted"] and r["finished"] for r in _results(out))


def test_ctrl_c_while_the_agents_load_writes_results_without_tracebacks(tmp_path, standin_actor):
    out = tmp_path / "run"
    lc = Launch(out, standin_actor, 3)
    lc.wait_for("agent process(es)")
    lc.p.send_signal(signal.SIGINT)  # the agent process is still importing torch and loading the actor
    rc, err = lc.finish()
    assert rc == EXIT_INTERRUPTED, err[-2000:]
    _no_noise(out, err)
    res = _results(out)
    assert all(r["interrupted"] and r["steps"] == 0 for r in res), res
