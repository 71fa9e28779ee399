"""The CI swarm: missions/swarm_20.toml in lockstep with the committed actor, agents several
to a process with their actor calls batched. Checked from the traces: coverage against the env
reference, offboard on every vehicle, and every batched decision equal to its per-agent replay."""

import json
import os
import subprocess
import sys

import pytest

from uavlink.flight.mission.model import load_mission
from uavlink.flight.runs.traces import read_tlog

pytestmark = pytest.mark.slow
_BASE = 47000 + (os.getpid() % 20) * 300
DURATION_S = 6.0


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    out = tmp_path_factory.mktemp("swarm_20")
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "launch",
        "swarm_20",
        "--lockstep",
        "--duration",
        str(DURATION_S),
        "--out",
        str(out),
        "--port-base",
        str(_BASE),
        "--agents-per-process",
        "10",
        "--quiet",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "exited with" not in r.stderr and "Traceback" not in r.stderr, r.stderr[-3000:]
    return out


def test_swarm_coverage_matches_the_env_reference(swarm):
    s = json.loads((swarm / "summary.json").read_text())
    assert s["steps"] == int(DURATION_S * 10)
    assert abs(s["coverage_mean"] - s["env_reference"]["coverage_mean"]) <= 0.03, (
        s["coverage_mean"],
        s["env_reference"]["coverage_mean"],
    )
    assert s["mesh"]["delivered"] > 0


def test_every_swarm_vehicle_reached_offboard(swarm):
    m = load_mission(swarm / "mission.toml")
    assert m.num_uavs == 20
    for i in range(m.num_uavs):
        tr = read_tlog(swarm / f"vehicle-{i}.tlog", 1 + i)
        assert any(mode == "OFFBOARD" and armed for _, mode, armed in tr.heartbeats), i
        assert not tr.heartbeats[-1][2], i  # landed and disarmed at the end


def test_the_batched_decisions_equal_the_replayed_per_agent_decisions(swarm):
    r = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(swarm), "--json"], capture_output=True, text=True, timeout=300
    )
    res = json.loads(r.stdout)
    assert r.returncode == 0 and res["ok"], {k: res[k] for k in ("decisions", "reproduced", "mismatches")}
    assert res["decisions"] == 20 * int(DURATION_S * 10) and res["reproduced"] == res["decisions"]
    b = res["batching"]
    # The decisions were really shared: two processes of ten agents, so the actor calls carried more
    # than one agent's rows on average (each decision is 2 + K calls' worth of rows).
    assert b["rows"] >= res["decisions"] * 3 and b["mean_rows_per_call"] > 2.0, b
