"""The README's main job with the committed actor: ``uavlink launch`` with no mission argument flies
missions/relay_5x10.toml (results/ours_5x10_rc_po_actor.pt), in lockstep and for a short duration; the
MAVLink-in-the-loop coverage must stay within 0.03 of the env rollout of the same actor, scenario and seed."""

import json
import os
import subprocess
import sys

import pytest

from uavlink.flight.mission.model import DEFAULT_MISSION, load_mission

pytestmark = pytest.mark.slow
ACTOR = load_mission(DEFAULT_MISSION).checkpoint_path()
_BASE = 33000 + (os.getpid() % 40) * 100


def test_default_launch_flies_the_committed_actor_and_tracks_the_env(tmp_path):
    assert ACTOR.is_file(), f"the committed actor {ACTOR} is missing"
    out = tmp_path / "main"
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "launch",
        "--lockstep",
        "--duration",
        "8",
        "--out",
        str(out),
        "--port-base",
        str(_BASE),
        "--agents-per-process",
        "5",
        "--quiet",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    run = json.loads((out / "run.json").read_text())
    assert run["mission_file"].endswith("relay_5x10.toml") and run["checkpoint"] == str(ACTOR)
    s = json.loads((out / "summary.json").read_text())
    assert (out / "summary.png").stat().st_size > 0
    assert s["steps"] == 80 and s["interrupted"] is False and s["failsafes"] == []
    ref = s["env_reference"]["coverage_mean"]
    assert abs(s["coverage_mean"] - ref) <= 0.03, (s["coverage_mean"], ref)
    assert s["mesh"]["delivered"] > 0 and s["setpoints_policy"] == 5 * 80
