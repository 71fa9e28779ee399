"""missions/relay_5x10_lossy.toml in lockstep: the committed actor flies over MAVLink links that drop 20 %
each way and delay 100 +- 30 ms. The flight completes at 10 Hz, the fault model's counters are in the
summary, no failsafe fires, and two flights of the seed are equal (the faults are drawn on sim time)."""

import json
import os
import subprocess
import sys

import pytest

from uavlink.flight.mission.model import MISSIONS_DIR, Event, load_mission
from uavlink.flight.mission.writer import write_mission

pytestmark = pytest.mark.slow
MISSION = MISSIONS_DIR / "relay_5x10_lossy.toml"
_BASE = 36000 + (os.getpid() % 40) * 100
STEPS = 40


def _fly(out, mission=MISSION, steps=STEPS):
    cmd = [sys.executable, "-m", "uavlink", "launch", str(mission), "--lockstep", "--duration", str(steps / 10)]
    cmd += ["--out", str(out), "--port-base", str(_BASE), "--agents-per-process", "5", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def test_relay_over_a_lossy_link_flies_counts_its_faults_and_fires_no_failsafe(tmp_path):
    m = load_mission(MISSION)
    assert m.link.loss == 0.2 and m.link.latency_ms == 100.0 and m.link.jitter_ms == 30.0
    s = _fly(tmp_path / "a")
    assert s["steps"] == STEPS and s["interrupted"] is False
    assert all(a["finished"] and a["error"] is None for a in s["agents"])
    assert s["setpoints_policy"] == 5 * STEPS  # one setpoint per period: the agents kept 10 Hz
    # the fault model's counts: about 20 % of each direction's datagrams dropped, the rest delayed
    link = s["link"]
    assert link["active"] and len(link["per_vehicle"]) == 5
    for row in link["per_vehicle"]:
        for d in ("up", "down"):
            c = row[d]
            assert c["datagrams"] > 0 and 0.08 < c["dropped"] / c["datagrams"] < 0.35, (row["uav"], d, c)
            assert c["delayed"] == c["datagrams"] - c["dropped"]
    assert s["setpoints_accepted_by_vehicles"] < s["setpoints_sent"]  # lost setpoints never reached a vehicle
    # the agents saw it: sequence gaps, samples about a period old, never stale
    for a in link["agents"]:
        assert a["telemetry"]["lost"] > 0 and a["stale_steps"] == 0
        assert 70 <= a["telemetry_age_ms"]["p50"] <= 200
    assert s["failsafes"] == [] and s["offboard_losses"] == 0 and s["failsafes_not_from_link"] == 0
    # lockstep over a faulted link stays deterministic: the same samples used, the same setpoints sent
    # (the counters run on after the mission, while the host shuts down on the wall clock: not compared)
    s2 = _fly(tmp_path / "b")
    assert s2["coverage_per_step"] == s["coverage_per_step"]
    assert _decisions(tmp_path / "a") == _decisions(tmp_path / "b")


def _decisions(out):
    recs = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    return sorted((e["uav"], e["step"], e["telemetry_ms"], e["setpoint"]) for e in recs if "step" in e)


def test_a_link_dark_for_longer_than_com_of_loss_t_earns_one_failsafe(tmp_path):
    """Vehicle 0's link drops everything from 1 s to 3 s of the mission (its agent keeps sending): the vehicle
    fails safe to Hold after COM_OF_LOSS_T, and the trace says the link earned it; nobody else fails safe."""
    m = load_mission(MISSION)
    dark = (Event(t_s=1.0, action="set_link_loss", uav=0, p=1.0), Event(t_s=3.0, action="set_link_loss", uav=0, p=0.2))
    path = tmp_path / "dark.toml"
    write_mission(m.replace(name="relay_dark", checkpoint=str(m.checkpoint_path()), events=dark), path)
    s = _fly(tmp_path / "run", path, steps=50)
    assert s["interrupted"] is False and all(a["error"] is None for a in s["agents"])
    assert [(f["uav"], f["reason"], f["link_earned"]) for f in s["failsafes"]] == [(0, "offboard_loss", True)]
    f = s["failsafes"][0]
    assert 1.9 <= 0.1 * f["step"] <= 2.5, f  # COM_OF_LOSS_T (1 s) after the link went dark at 1 s
    assert s["failsafes_not_from_link"] == 0 and s["offboard_losses"] == 1
    assert s["link"]["per_vehicle"][0]["up"]["dropped"] > s["link"]["per_vehicle"][1]["up"]["dropped"]
