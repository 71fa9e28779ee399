"""The flight stack flies an actor of the 'paper' observation profile: the mission takes the profile
from the actor file, the world feeds the agents no UAV, the MAVLink-in-the-loop coverage tracks the env
reference of the same actor and scenario, and the replay is exact. A mission that asks for another
profile than its actor's is refused before anything starts."""

import json
import os
import subprocess
import sys

import pytest
import torch

from policy.actor import build_actor
from policy.export import export_actor
from policy.presets import make_config
from uavlink.flight.launch.plan import LaunchOptions, PlanProblem, plan_run
from uavlink.flight.mission.model import MissionError, load_mission, mission_from_dict, with_actor_profile
from uavlink.flight.mission.writer import write_mission
from uavlink.flight.runs.traces import read_jsonl

_BASE = 33000 + (os.getpid() % 40) * 100


@pytest.fixture(scope="module")
def paper_actor(tmp_path_factory):
    """A seeded, untrained 'paper' actor (head gain 0.3: it flies somewhere, not at rest)."""
    cfg = make_config("ours", num_uavs=3, num_nodes=6, obs_profile="paper", head_gain=0.3, run_name="paper")
    actor = build_actor(cfg, 5.0, torch.Generator().manual_seed(11))
    data = {"config": cfg.to_dict(), "world": cfg.world_params().to_dict(), "actor": actor.state_dict()}
    return export_actor({**data, "global_step": 0}, tmp_path_factory.mktemp("paper") / "actor.pt")


def _mission(tmp_path, actor, extra=""):
    path = tmp_path / "m.toml"
    path.write_text(
        f'name = "paper_3x6"\nnum_uavs = 3\nnum_nodes = 6\ncomm = "rc"\nobs = "po"\nseed = 2\n'
        f'duration_s = 3.0\ncheckpoint = "{actor}"\n{extra}'
    )
    return path


def test_the_mission_profile_key_is_checked_and_round_trips(tmp_path):
    with pytest.raises(MissionError, match="obs_profile"):
        mission_from_dict({"name": "x", "checkpoint": "a.pt", "obs_profile": "full"})
    m = mission_from_dict({"name": "x", "checkpoint": "a.pt"})
    assert m.obs_profile == "" and with_actor_profile(m, "sensed").world.obs_profile == "sensed"
    with pytest.raises(MissionError, match="trained under 'paper'"):
        with_actor_profile(m.replace(obs_profile="sensed"), "paper")
    write_mission(m.replace(obs_profile="paper"), tmp_path / "w.toml")
    assert load_mission(tmp_path / "w.toml").obs_profile == "paper"


def test_a_mission_that_asks_for_another_profile_is_refused(tmp_path, paper_actor):
    mission = _mission(tmp_path, paper_actor, 'obs_profile = "sensed"\n')
    with pytest.raises(PlanProblem, match="obs_profile.*'sensed'.*trained under 'paper'"):
        plan_run(LaunchOptions(mission=mission, lockstep=True, out=tmp_path / "run"))


def test_a_paper_actor_flies_tracks_the_env_and_replays_exactly(tmp_path, paper_actor):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "uavlink", "launch", str(_mission(tmp_path, paper_actor)), "--lockstep"]
    cmd += ["--out", str(out), "--port-base", str(_BASE), "--agents-per-process", "3", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    assert load_mission(out / "mission.toml").obs_profile == "paper"  # taken from the actor file
    s = json.loads((out / "summary.json").read_text())
    assert s["obs_profile"] == "paper" and s["steps"] == 30 and s["interrupted"] is False
    assert s["setpoints_policy"] == 3 * 30 and s["mesh"]["delivered"] > 0
    ref = s["env_reference"]["coverage_mean"]
    assert abs(s["coverage_mean"] - ref) <= 0.01, (s["coverage_mean"], ref)
    decisions = [e for e in read_jsonl(out / "events.jsonl") if "step" in e]
    assert len(decisions) == 3 * 30
    assert all(e["inputs"].get("uav_idx", []) == [] for e in decisions)  # the world fed no UAV
    assert any(e["inputs"]["node_idx"] for e in decisions)  # but it did feed nodes
    rep = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(out)], capture_output=True, text=True, timeout=240
    )
    assert rep.returncode == 0 and "reproduced exactly" in rep.stdout + rep.stderr, rep.stderr[-3000:]
