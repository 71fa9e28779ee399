"""Trace-based integration tests: fly missions in lockstep (autopilot_sim vehicles, world, radio,
agents as separate processes), then check the files they wrote, recomputing from the tlogs."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from uavlink.flight.host.radio import iter_deliveries
from uavlink.flight.mission.model import MISSIONS_DIR, load_mission
from uavlink.flight.runs.traces import positions_from_tlogs, read_jsonl, read_tlog, step_times_ms
from uavlink.world.channel import link_snr_db
from uavlink.world.rng import scenario_key

pytestmark = pytest.mark.slow
_BASE = 31000 + (os.getpid() % 40) * 400


def _fly(tmp_path_factory, actor, mission, duration, slot):
    out = tmp_path_factory.mktemp(mission)
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "launch",
        str(MISSIONS_DIR / f"{mission}.toml"),
        "--lockstep",
        "--duration",
        str(duration),
        "--out",
        str(out),
        "--checkpoint",
        str(actor),
        "--port-base",
        str(_BASE + 100 * slot),
        "--agents-per-process",
        "5",
        "--quiet",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "exited with" not in r.stderr, r.stderr[-3000:]  # e.g. no "host ... exited with -15" after a kill
    return out


@pytest.fixture(scope="module")
def relay(tmp_path_factory, standin_actor):
    return _fly(tmp_path_factory, standin_actor, "relay_5x10", 8.0, 0)


@pytest.fixture(scope="module")
def tlogs(relay):
    m = load_mission(relay / "mission.toml")
    return [read_tlog(relay / f"vehicle-{i}.tlog", 1 + i) for i in range(m.num_uavs)]


def test_outputs_exist(relay):
    for f in ("summary.json", "summary.png", "events.jsonl", "deliveries.jsonl", "world.jsonl"):
        assert (relay / f).stat().st_size > 0, f
    s = json.loads((relay / "summary.json").read_text())
    for k in (
        "coverage_mean",
        "coverage_per_step",
        "overlap_rate",
        "mesh",
        "setpoints_sent",
        "failsafes",
        "env_reference",
        "interrupted",
    ):
        assert k in s
    for k in ("sent", "delivered", "dropped_snr", "mean_degree", "bytes_per_step"):
        assert k in s["mesh"]
    assert s["interrupted"] is False and s["steps"] == 80 and len(s["coverage_per_step"]) == 80


def test_tlogs_parse_with_both_directions(tlogs):
    for tr in tlogs:
        assert tr.from_vehicle > 100 and tr.from_agent > 100
        assert tr.types.get("HEARTBEAT", 0) > 5 and tr.types.get("COMMAND_ACK", 0) >= 5
        assert len(tr.setpoints) > 80 and len(tr.local_position) > 100


def test_every_delivery_respects_the_channel_recomputed_from_tlogs(relay, tlogs):
    m = load_mission(relay / "mission.toml")
    p = m.world
    times = step_times_ms(read_jsonl(relay / "world.jsonl"))
    key = np.asarray([scenario_key(m.seed, 0)], np.int64)
    deliveries = list(iter_deliveries(read_jsonl(relay / "deliveries.jsonl")))
    assert deliveries
    n_deliv = n_drop = 0
    cache = {}
    for d in deliveries:
        k = d["step"]
        if k not in cache:
            pos = positions_from_tlogs(tlogs, times[k])
            assert pos is not None, f"no LOCAL_POSITION_NED at step {k}"
            cache[k] = link_snr_db(pos[None], key, np.asarray([k], np.int64), p.channel)[0]
        snr = cache[k][d["sender"], d["receiver"]]
        if d["outcome"] == "delivered":
            n_deliv += 1
            assert snr >= p.channel.tau_db - 1e-3, d
        elif d["outcome"] == "dropped_snr":
            n_drop += 1
            assert snr < p.channel.tau_db + 1e-3, d
    assert n_deliv > 0 and n_drop > 0  # both cases exercised


def test_setpoints_within_v_max_and_one_per_step(relay, tlogs):
    m = load_mission(relay / "mission.toml")
    p = m.world
    times = step_times_ms(read_jsonl(relay / "world.jsonl"))
    for tr in tlogs:
        for sp in tr.setpoints:
            assert sp.type_mask == 0x9C7 and sp.coordinate_frame == 1
            assert np.hypot(sp.vx, sp.vy) <= p.max_speed_m_s + 1e-4
        at = {}
        for sp in tr.setpoints:
            at[sp.time_boot_ms] = at.get(sp.time_boot_ms, 0) + 1
        for k in range(m.steps):
            assert at.get(times[k], 0) == 1, (tr.sysid, k)
    events = [e for e in read_jsonl(relay / "events.jsonl") if "step" in e]
    per_step = {}
    for e in events:
        per_step.setdefault(e["step"], set()).add(e["uav"])
    assert all(per_step[k] == set(range(p.num_uavs)) for k in range(m.steps))


def test_every_vehicle_reached_offboard(tlogs):
    for tr in tlogs:
        assert any(mode == "OFFBOARD" and armed for _, mode, armed in tr.heartbeats), tr.sysid
        assert not tr.heartbeats[-1][2]  # landed and disarmed at the end


def test_closed_loop_coverage_tracks_the_env(relay):
    s = json.loads((relay / "summary.json").read_text())
    assert abs(s["coverage_mean"] - s["env_reference"]["coverage_mean"]) <= 0.03
    assert s["mesh"]["delivered"] > 0


def test_replay_reproduces_the_actions(relay):
    r = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(relay), "--json"], capture_output=True, text=True, timeout=120
    )
    res = json.loads(r.stdout)
    assert r.returncode == 0, res
    assert res["decisions"] == 5 * 80 and res["reproduced"] == res["decisions"]
    assert res["tlog_inputs_checked"] == res["decisions"] and res["neighbour_checked"] > 0


def test_replay_detects_a_tampered_trace(relay, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(relay, bad)
    lines = (bad / "events.jsonl").read_text().splitlines()
    for j, ln in enumerate(lines):
        e = json.loads(ln)
        if e.get("step") == 10:
            e["inputs"]["vel_xy_m_s"][0] += 0.5
            lines[j] = json.dumps(e)
            break
    (bad / "events.jsonl").write_text("\n".join(lines) + "\n")
    r = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(bad), "--json"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 1 and json.loads(r.stdout)["reproduced"] == 5 * 80 - 1


def test_replay_refuses_an_actor_the_run_did_not_fly(relay, tmp_path):
    import shutil

    bad = tmp_path / "other_actor"
    shutil.copytree(relay, bad)
    run = json.loads((bad / "run.json").read_text())
    run["actor_digest"] = "0" * 16  # as if the export had been replaced since the flight
    (bad / "run.json").write_text(json.dumps(run))
    r = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(bad), "--json"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and r.stdout == ""
    assert "is not the actor this run flew" in r.stderr and "--checkpoint" in r.stderr


def test_agent_failure_vehicle_holds(tmp_path_factory, standin_actor):
    out = _fly(tmp_path_factory, standin_actor, "agent_failure", 10.0, 1)
    m = load_mission(out / "mission.toml")
    world = read_jsonl(out / "world.jsonl")
    t0 = next(r["t"] for r in world if r["step"] == 0)
    kill_t = t0 + 8.0
    tr = read_tlog(out / "vehicle-2.tlog", 3)
    last_sp_ms = max(sp.time_boot_ms for sp in tr.setpoints)
    assert abs(last_sp_ms / 1000.0 - (kill_t - 0.1)) < 0.051  # the agent died at 8 s
    hold_t = next(r["t"] for r in world if r["t"] > last_sp_ms / 1000.0 and r["modes"][2] != "OFFBOARD")
    loss_t = m.vehicle.com_of_loss_t_s
    assert world[[r["t"] for r in world].index(hold_t)]["modes"][2] == "AUTO.LOITER"
    assert loss_t <= hold_t - last_sp_ms / 1000.0 <= loss_t + 0.1 + 1e-6
    # the client's view: heartbeats stay OFFBOARD until the failsafe, the next one shows Hold (1 Hz heartbeat)
    epoch = json.loads((out / "host.json").read_text())["epoch_unix_s"]
    hb = [(t - epoch, mode) for t, mode, _ in tr.heartbeats]
    before = [mode for t, mode in hb if last_sp_ms / 1000.0 < t < hold_t - 1e-6]
    first_hold = next(t for t, mode in hb if mode == "AUTO.LOITER" and t >= hold_t - 1e-6)
    assert all(mode == "OFFBOARD" for mode in before)
    assert first_hold - hold_t <= 1.0 + 1e-6
    s = json.loads((out / "summary.json").read_text())
    assert [f["uav"] for f in s["failsafes"]] == [2]
    ev = [e for e in read_jsonl(out / "events.jsonl") if "step" in e]
    assert max(e["step"] for e in ev if e["uav"] == 2) == 79
    assert all(max(e["step"] for e in ev if e["uav"] == i) == m.steps - 1 for i in (0, 1, 3, 4))


def test_radio_blackout(tmp_path_factory, standin_actor):
    out = _fly(tmp_path_factory, standin_actor, "radio_blackout", 12.0, 2)
    d = list(iter_deliveries(read_jsonl(out / "deliveries.jsonl")))
    inside = [x["outcome"] for x in d if 50 <= x["step"] < 100]
    assert inside and "delivered" not in inside and "dropped_loss" in inside
    assert any(x["outcome"] == "delivered" for x in d if x["step"] < 50)
    assert any(x["outcome"] == "delivered" for x in d if x["step"] >= 100)
    ev = [e for e in read_jsonl(out / "events.jsonl") if "step" in e]
    assert all(e["neighbours"] == [[], []] for e in ev if 50 <= e["step"] < 100)


def test_animate_plays_the_flown_run_and_the_summary_has_coverage_over_time(relay, tmp_path):
    from PIL import Image

    from uavlink.flight.runs.summary import summary_figure

    gif = tmp_path / "flight.gif"
    r = subprocess.run(
        [sys.executable, "-m", "uavlink", "animate", str(relay), "--out", str(gif), "--stride", "8", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    with Image.open(gif) as im:
        assert im.n_frames >= 80 // 8
    fig = summary_figure(relay, load_mission(relay / "mission.toml"))
    cov = next(a for a in fig.axes if a.get_title() == "coverage over time")
    assert [ln.get_label().split(" (")[0] for ln in cov.get_lines()][:2] == [
        "MAVLink flight",
        "env reference, same scenario and seed",
    ]
