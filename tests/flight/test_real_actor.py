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


def test_px4_vehicles_with_the_reference_rule_track_the_env(tmp_path):
    """missions/relay_5x10_px4.toml: PX4's velocity loop and a noisy estimate, flown with the reference
    setpoint rule; the coverage stays within the PX4-like target of 0.02 and every decision replays."""
    out = tmp_path / "px4"
    cmd = [sys.executable, "-m", "uavlink", "launch", "relay_5x10_px4", "--lockstep", "--duration", "8"]
    cmd += ["--out", str(out), "--port-base", str(_BASE + 50), "--agents-per-process", "5", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 80 and s["failsafes"] == []
    ref = s["env_reference"]["coverage_mean"]
    assert abs(s["coverage_mean"] - ref) <= 0.02, (s["coverage_mean"], ref)
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    assert all("accel_ff" in e and "vref_xy_m_s" in e["inputs"] for e in events if "step" in e)
    rep = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(out), "--json"], capture_output=True, text=True, timeout=300
    )
    assert rep.returncode == 0, rep.stderr[-2000:]
    assert json.loads(rep.stdout)["reproduced"] == 5 * 80


def test_px4_vehicles_with_the_trajectory_rule_replay_exactly(tmp_path):
    """relay_5x10_px4 flown with the trajectory setpoint rule (position + velocity + acceleration):
    every decision carries its position reference, sends that position, and replays bit for bit,
    the position found in the vehicle's tlog."""
    from uavlink.flight.mission.catalog import find_mission

    src = find_mission("relay_5x10_px4")
    text = src.read_text().replace('setpoint_rule = "reference"', 'setpoint_rule = "trajectory"')
    text = text.replace('checkpoint = "../results/', f'checkpoint = "{ACTOR.parent}/')
    assert 'setpoint_rule = "trajectory"' in text
    mission = tmp_path / "traj.toml"
    mission.write_text(text)
    out = tmp_path / "traj"
    cmd = [sys.executable, "-m", "uavlink", "launch", str(mission), "--lockstep", "--duration", "5"]
    cmd += ["--out", str(out), "--port-base", str(_BASE + 60), "--agents-per-process", "5", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 50 and s["failsafes"] == []
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    steps = [e for e in events if "step" in e]
    assert steps and all("pos_sp" in e and "pref_xy_m" in e["inputs"] for e in steps)
    rep = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(out), "--json"], capture_output=True, text=True, timeout=300
    )
    assert rep.returncode == 0, rep.stderr[-2000:]
    res = json.loads(rep.stdout)
    assert res["reproduced"] == 5 * 50 and res["tlog_setpoints_checked"] == 5 * 50
    assert res["tlog_setpoint_mismatches"] == []
