"""A launch split across machines (README "Flying across machines"), on one machine: two launchers on
loopback, `uavlink launch --vehicles-only` and `uavlink launch --agents-only --vehicles-at 127.0.0.1`,
then assertions on both sides' traces, on the merged run, and on what each side says when the other
is missing, wrong or lost."""

import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from launchproc import LaunchProcess

from uavlink.flight.launch.finish import EXIT_INTERRUPTED
from uavlink.flight.launch.plan import auto_agents_per_process
from uavlink.flight.mission.model import MISSIONS_DIR
from uavlink.flight.protocol.keys import read_key_file, write_key_file
from uavlink.flight.protocol.liveness import AgentWatch
from uavlink.flight.runs.traces import read_tlog

_BASE = 56000 + (os.getpid() % 20) * 200
MISSION = str(MISSIONS_DIR / "relay_3x6.toml")


class Side(LaunchProcess):
    """One launcher of a split launch."""

    def __init__(self, role_args, out, actor, slot, duration, extra=()):
        super().__init__(
            [
                MISSION,
                "--lockstep",
                "--duration",
                duration,
                "--out",
                out,
                "--checkpoint",
                actor,
                "--port-base",
                _BASE + 10 * slot,
                *role_args,
                *extra,
            ]
        )


def vehicles(out, actor, slot, duration=5.0, extra=()):
    return Side(["--vehicles-only"], out, actor, slot, duration, extra)


def agents(out, actor, slot, key, duration=5.0, extra=()):
    return Side(
        ["--agents-only", "--vehicles-at", "127.0.0.1", "--mesh-key-file", str(key)], out, actor, slot, duration, extra
    )


def _no_tracebacks(*dirs_and_texts):
    for x in dirs_and_texts:
        if isinstance(x, Path):
            for f in (x / "logs").glob("*.log"):
                assert "Traceback" not in f.read_text(), (f, f.read_text()[-2000:])
        else:
            assert "Traceback" not in x, x[-3000:]


@pytest.fixture(scope="module")
def split_run(tmp_path_factory, standin_actor):
    root = tmp_path_factory.mktemp("split")
    vdir, adir = root / "vehicles", root / "agents"
    v = vehicles(vdir, standin_actor, 0)
    v.wait_for("vehicle side ready")
    key = vdir / "mesh.key"
    key_mode = stat.S_IMODE(key.stat().st_mode)
    a = agents(adir, standin_actor, 0, key)
    rc_a, err_a = a.finish()
    rc_v, err_v = v.finish()
    return {
        "vehicles": vdir,
        "agents": adir,
        "rc": (rc_v, rc_a),
        "stderr": (err_v, err_a),
        "key_mode": key_mode,
        "key_left": key.exists(),
        "root": root,
    }


@pytest.mark.slow
def test_split_flight_both_sides_exit_0_without_tracebacks(split_run):
    err_v, err_a = split_run["stderr"]
    assert split_run["rc"] == (0, 0), (err_v[-3000:], err_a[-3000:])
    _no_tracebacks(split_run["vehicles"], split_run["agents"], err_v, err_a)
    assert "exited with" not in err_v + err_a


@pytest.mark.slow
def test_split_mesh_key_is_private_and_removed_after_the_run(split_run):
    assert split_run["key_mode"] == 0o600
    assert not split_run["key_left"]
    assert "master" not in split_run["stderr"][0]
    v = json.loads((split_run["vehicles"] / "run.json").read_text())
    a = json.loads((split_run["agents"] / "run.json").read_text())
    assert v["role"] == "vehicles" and a["role"] == "agents" and v["key_id"] == a["key_id"]


@pytest.mark.slow
def test_split_each_side_writes_its_own_traces(split_run):
    vdir, adir = split_run["vehicles"], split_run["agents"]
    for f in ("host.json", "world.jsonl", "deliveries.jsonl", "vehicle-0.tlog", "summary.json"):
        assert (vdir / f).stat().st_size > 0, f
    assert (vdir / "logs" / "host.log").is_file()
    assert not list((vdir / "logs").glob("agent-*"))
    for i in range(3):
        res = json.loads((adir / "logs" / f"agent-{i}.json").read_text())
        assert res["finished"] and not res["killed"] and res["error"] is None, res
        assert res["control"]["accepted"] > 0 and res["control"]["rejected"] == 0
    assert not (adir / "host.json").exists() and not list(adir.glob("vehicle-*.tlog"))
    assert (adir / "events.jsonl").stat().st_size > 0


@pytest.mark.slow
def test_split_every_vehicle_reached_offboard(split_run):
    for i in range(3):
        tr = read_tlog(split_run["vehicles"] / f"vehicle-{i}.tlog", 1 + i)
        assert any(mode == "OFFBOARD" and armed for _, mode, armed in tr.heartbeats), i
        assert not tr.heartbeats[-1][2]  # landed and disarmed at the end
        assert len(tr.setpoints) > 50


@pytest.mark.slow
def test_split_coverage_tracks_the_env(split_run):
    s = json.loads((split_run["vehicles"] / "summary.json").read_text())
    assert s["steps"] == 50 and s["mode"] == "lockstep"
    assert abs(s["coverage_mean"] - s["env_reference"]["coverage_mean"]) <= 0.03
    assert s["mesh"]["delivered"] > 0


@pytest.mark.slow
def test_merge_joins_the_two_sides_into_one_run_that_replays(split_run):
    merged = split_run["root"] / "merged"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "uavlink",
            "merge",
            str(split_run["vehicles"]),
            str(split_run["agents"]),
            "--out",
            str(merged),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((merged / "summary.json").read_text())
    v = json.loads((split_run["vehicles"] / "summary.json").read_text())
    assert s["coverage_mean"] == v["coverage_mean"] and s["setpoints_policy"] == 3 * 50
    assert [a["finished"] for a in s["agents"]] == [True] * 3
    assert not (merged / "mesh.key").exists()
    r = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(merged), "--json"], capture_output=True, text=True, timeout=120
    )
    res = json.loads(r.stdout)
    assert r.returncode == 0 and res["decisions"] == 150 and res["reproduced"] == 150, res
    # the halves in the wrong order, or two halves of different flights, are refused
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "uavlink",
            "merge",
            str(split_run["agents"]),
            str(split_run["vehicles"]),
            "--out",
            str(merged / "x"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "not the vehicles side" in r.stderr


def _key(path, lockstep=True, duration_s=5.0, slot=0, mode=0o600):
    write_key_file(
        path,
        os.urandom(32),
        dict(
            mission="relay_3x6",
            seed=1,
            num_uavs=3,
            lockstep=lockstep,
            speedup=None,
            duration_s=duration_s,
            port_base=_BASE + 10 * slot,
        ),
    )
    os.chmod(path, mode)
    return path


@pytest.mark.parametrize(
    "case, needle",
    [
        ("missing", "No such file or directory"),
        ("world_readable", "readable by other users (mode 0644)"),
        ("garbage", "not a uavlink mesh key file"),
        ("other_mode", "has lockstep = False, this side True"),
        ("no_key_option", "--agents-only needs --mesh-key-file"),
    ],
)
def test_agents_side_refuses_a_bad_or_missing_key_file(tmp_path, standin_actor, case, needle):
    key = tmp_path / "mesh.key"
    if case == "world_readable":
        _key(key, mode=0o644)
    elif case == "garbage":
        key.write_text("0" * 64 + "\n")
        key.chmod(0o600)
    elif case == "other_mode":
        _key(key, lockstep=False)
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "launch",
        MISSION,
        "--lockstep",
        "--duration",
        "5",
        "--agents-only",
        "--vehicles-at",
        "127.0.0.1",
        "--out",
        str(tmp_path / "a"),
        "--checkpoint",
        str(standin_actor),
        "--port-base",
        str(_BASE),
    ] + ([] if case == "no_key_option" else ["--mesh-key-file", str(key)])
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert needle in line and "Traceback" not in line and len(line.splitlines()) == 1, line
    assert not (tmp_path / "a" / "logs").exists()  # nothing started


def test_key_file_round_trip_and_private(tmp_path):
    master = os.urandom(32)
    write_key_file(tmp_path / "k", master, {"mission": "m", "seed": 3})
    assert stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o600
    got, run = read_key_file(tmp_path / "k")
    assert got == master and run["mission"] == "m" and run["seed"] == 3 and run["lockstep"] is None


def test_agent_watch_says_what_is_missing():
    w = AgentWatch(0, "udpout:10.0.0.1:14580", ("10.0.0.1", 15000), connect_timeout_s=10, peer_timeout_s=5, t0=0.0)
    assert w.check(5.0, 0, 0, 0, 0) is None
    assert "no MAVLink from the vehicle at udpout:10.0.0.1:14580 within 10 s" in w.check(11.0, 0, 0, 0, 0)
    w = AgentWatch(0, "u", ("10.0.0.1", 15000), 10, 5, 0.0)
    assert w.check(1.0, 10, 0, 0, 0) is None  # MAVLink, no control yet
    assert "--agents-at" in w.check(11.0, 20, 0, 0, 0)  # MAVLink but never a control message
    w = AgentWatch(0, "u", ("10.0.0.1", 15000), 10, 5, 0.0)
    assert "fail authentication" in w.check(1.0, 10, 3, 0, 3)  # the key of another run
    w = AgentWatch(0, "u", ("10.0.0.1", 15000), 10, 5, 0.0)
    for t in range(1, 8):
        assert w.check(float(t), 10 * t, t, t, 0) is None  # both flowing
    assert w.check(11.0, 70, 11, 11, 0) is None  # MAVLink quiet 4 s of 5
    assert "lost the vehicle: no MAVLink from u for 6 s" in w.check(13.0, 70, 12, 12, 0)


def test_agents_per_process_auto_rule():
    assert auto_agents_per_process(5, cpus=2) == 5  # one core left after the host: one process
    assert auto_agents_per_process(5, cpus=16) == 3  # at least 4 agents a process: 2 processes
    assert auto_agents_per_process(3, cpus=16) == 3
    assert auto_agents_per_process(254, cpus=16) == 17  # 15 processes, one per free core
    assert auto_agents_per_process(1, cpus=1) == 1
    assert auto_agents_per_process(8, cpus=2, host_here=False) == 4  # the agents side has every core


@pytest.mark.slow
def test_a_vehicle_side_without_agents_ends_with_a_message(tmp_path, standin_actor):
    v = vehicles(tmp_path / "v", standin_actor, 1, extra=["--connect-timeout", "3"])
    rc, err = v.finish(120)
    assert rc == 3, err
    assert "no agent reached vehicle(s) 0,1,2 within 3 s" in err and "--agents-only" in err
    assert json.loads((tmp_path / "v" / "host.json").read_text())["ended"] == "no_agents"
    assert not (tmp_path / "v" / "mesh.key").exists()
    _no_tracebacks(tmp_path / "v", err)


@pytest.mark.slow
def test_an_agents_side_without_vehicles_ends_with_a_message(tmp_path, standin_actor):
    a = agents(tmp_path / "a", standin_actor, 2, _key(tmp_path / "mesh.key", slot=2), extra=["--connect-timeout", "3"])
    rc, err = a.finish(120)
    assert rc == 4, err
    assert f"no MAVLink from the vehicle at udpout:127.0.0.1:{_BASE + 20 + 1000}" in err
    res = json.loads((tmp_path / "a" / "logs" / "agent-0.json").read_text())
    assert not res["finished"] and not res["killed"] and "no MAVLink" in res["error"]
    _no_tracebacks(tmp_path / "a", err)


def _children(pid):
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(x) for x in f.read().split()]


@pytest.mark.slow
def test_agents_lose_a_vehicle_side_that_dies_mid_flight(tmp_path, standin_actor):
    """The vehicle side's host is killed (no goodbye): the agents side notices the silence and ends with
    "lost the vehicle", exit 4; it does not hang."""
    v = vehicles(tmp_path / "v", standin_actor, 3, duration=30.0)
    v.wait_for("vehicle side ready")
    a = agents(
        tmp_path / "a", standin_actor, 3, tmp_path / "v" / "mesh.key", duration=30.0, extra=["--peer-timeout", "3"]
    )
    v.wait_for("stage mission")
    hosts = _children(v.p.pid)
    assert len(hosts) == 1
    os.kill(hosts[0], signal.SIGKILL)
    rc_a, err_a = a.finish(120)
    rc_v, err_v = v.finish(60)
    assert rc_a == 4 and "lost the vehicle" in err_a, err_a[-3000:]
    assert rc_v == 5, err_v[-3000:]  # the host failed (the launcher's rule)
    _no_tracebacks(tmp_path / "a", err_a)


@pytest.mark.slow
def test_ctrl_c_on_the_agents_side_lands_and_the_vehicle_side_ends(tmp_path, standin_actor):
    """Ctrl-C on the agents side: its agents land their vehicles and it exits 130; the vehicle side sees
    them go quiet with every vehicle down and ends (exit 4, the agents left), without a hang."""
    v = vehicles(tmp_path / "v", standin_actor, 4, duration=30.0, extra=["--peer-timeout", "3"])
    v.wait_for("vehicle side ready")
    a = agents(tmp_path / "a", standin_actor, 4, tmp_path / "v" / "mesh.key", duration=30.0)
    v.wait_for("stage mission")
    a.p.send_signal(signal.SIGINT)
    rc_a, err_a = a.finish(120)
    rc_v, err_v = v.finish(120)
    assert rc_a == EXIT_INTERRUPTED and "interrupted: landing" in err_a, err_a[-3000:]
    for i in range(3):
        res = json.loads((tmp_path / "a" / "logs" / f"agent-{i}.json").read_text())
        assert res["interrupted"] and res["finished"], res
    assert rc_v == 4 and "the agents went quiet" in err_v, err_v[-3000:]
    host = json.loads((tmp_path / "v" / "host.json").read_text())
    assert host["ended"] == "agents_left" and not any(x["armed"] for x in host["vehicles"])
    _no_tracebacks(tmp_path / "a", tmp_path / "v", err_a, err_v)


@pytest.mark.slow
def test_ctrl_c_on_the_vehicle_side_lands_both_sides(tmp_path, standin_actor):
    """Ctrl-C on the vehicle side ends the mission for both: the agents land and exit 0, it exits 130."""
    v = vehicles(tmp_path / "v", standin_actor, 5, duration=30.0)
    v.wait_for("vehicle side ready")
    a = agents(tmp_path / "a", standin_actor, 5, tmp_path / "v" / "mesh.key", duration=30.0)
    v.wait_for("stage mission")
    v.p.send_signal(signal.SIGINT)
    rc_v, err_v = v.finish(120)
    rc_a, err_a = a.finish(120)
    assert rc_v == EXIT_INTERRUPTED and "interrupted: landing" in err_v, err_v[-3000:]
    assert rc_a == 0, err_a[-3000:]
    s = json.loads((tmp_path / "v" / "summary.json").read_text())
    # "stage mission" is printed as the mission phase begins: a Ctrl-C right then can end it at step 0
    assert s["interrupted"] and s["steps"] < 300
    host = json.loads((tmp_path / "v" / "host.json").read_text())
    assert host["ended"] in ("finished", "interrupted_on_ground") and not any(x["armed"] for x in host["vehicles"])
    for i in range(3):
        assert json.loads((tmp_path / "a" / "logs" / f"agent-{i}.json").read_text())["finished"]
    _no_tracebacks(tmp_path / "a", tmp_path / "v", err_a, err_v)
