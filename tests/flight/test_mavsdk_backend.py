"""The optional MAVSDK backend of the agent: a short real-time flight (2 vehicles, 3 s of mission at 5 m),
then the same checks on its traces as for the pymavlink backend where they apply."""

import json
import os
import subprocess
import sys

import pytest

from uavlink.flight.launch.launch import launch
from uavlink.flight.runs.traces import read_tlog

pytest.importorskip("mavsdk")
pytestmark = pytest.mark.slow
_BASE = 35000 + (os.getpid() % 40) * 100

MISSION = """
name = "mavsdk_smoke"
num_uavs = 2
num_nodes = 4
comm = "rc"
obs = "po"
seed = 3
altitude_m = 5.0
duration_s = 3.0
checkpoint = "{actor}"
"""


def test_mavsdk_backend_flies_a_real_time_mission(tmp_path, standin_actor):
    (tmp_path / "m.toml").write_text(MISSION.format(actor=standin_actor))
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "launch",
        str(tmp_path / "m.toml"),
        "--speedup",
        "1",
        "--backend",
        "mavsdk",
        "--out",
        str(out),
        "--port-base",
        str(_BASE),
        "--quiet",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=150)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 30 and s["setpoints_policy"] == 2 * 30 and s["failsafes"] == [] and not s["interrupted"]
    assert all(a["finished"] and a["error"] is None for a in s["agents"])
    for i in range(2):
        tr = read_tlog(out / f"vehicle-{i}.tlog", 1 + i)
        assert any(mode == "OFFBOARD" and armed for _, mode, armed in tr.heartbeats)
        assert not tr.heartbeats[-1][2]  # landed and disarmed
        assert tr.types.get("SET_POSITION_TARGET_LOCAL_NED", 0) >= 30  # MAVSDK's offboard stream reached it


def test_mavsdk_backend_refuses_lockstep(tmp_path, capsys, standin_actor):
    (tmp_path / "m.toml").write_text(MISSION.format(actor=standin_actor))
    assert launch(tmp_path / "m.toml", lockstep=True, backend="mavsdk", out=tmp_path / "run") == 2
    assert "real time only" in capsys.readouterr().err
