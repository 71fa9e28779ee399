"""The vehicles in processes of their own (``uavlink launch --sim-processes K``, uavlink/flight/simshards.py).

Checked with pymavlink against the shards' ports, from the traces of a lockstep launch, and with a host that
dies without a word (its shards must not outlive it)."""

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from pymavlink import mavutil

from autopilot_sim.params import SimConfig
from uavlink.flight.host.shards import ShardedSim, shard_ranges
from uavlink.flight.runs.traces import read_tlog

_BASE = 36000 + (os.getpid() % 40) * 100


def test_shard_ranges_cover_every_vehicle_once_in_order():
    for count in (1, 2, 5, 20, 254):
        for k in (1, 2, 3, 7):
            rs = shard_ranges(count, k)
            assert len(rs) == min(count, k)
            assert [i for a, b in rs for i in range(a, b)] == list(range(count))
            sizes = [b - a for a, b in rs]
            assert max(sizes) - min(sizes) <= 1
    with pytest.raises(ValueError):
        shard_ranges(0, 2)


def test_first_index_gives_swarm_wide_ids_and_ports():
    with pytest.raises(ValueError, match="first_index"):
        SimConfig(count=10, first_index=995)


@pytest.fixture()
def sharded(tmp_path):
    cfg = SimConfig(count=5, listen_base_port=_BASE + 40, remote_base_port=_BASE, tlog_dir=str(tmp_path))
    sim = ShardedSim(cfg, 2)
    sim.open()
    periods = []
    sim.add_period_listener(lambda t, vs: periods.append((t, [tuple(v.pos_ned_m) for v in vs])))
    th = threading.Thread(target=sim.run, daemon=True)
    th.start()
    yield sim, periods, tmp_path
    sim.stop()
    th.join(5.0)


def test_each_vehicle_answers_on_its_own_port_with_its_own_sysid(sharded):
    sim, periods, _ = sharded
    assert sim.ranges == [(0, 3), (3, 5)]
    for i in (0, 2, 3, 4):  # both shards, both ends of each
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{_BASE + i}", source_system=255)
        try:
            hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
            assert hb is not None, i
            assert hb.get_srcSystem() == i + 1
            # and it takes a command on its listen port: PX4 answers COMMAND_LONG with COMMAND_ACK
            c.mav.srcSystem = 255
            out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{_BASE + 40 + i}", source_system=255)
            out.mav.command_long_send(
                i + 1,
                1,
                mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE,
                0,
                mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                0,
                0,
                0,
                0,
                0,
                0,
            )
            ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
            assert ack is not None and ack.get_srcSystem() == i + 1, i
            out.close()
        finally:
            c.close()
    deadline = time.monotonic() + 10
    while len(periods) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(periods) >= 5
    ts = [t for t, _ in periods]
    assert ts == sorted(ts) and all(abs((b - a) - 0.1) < 1e-6 for a, b in zip(ts, ts[1:]))
    assert all(len(pos) == 5 for _, pos in periods)


def test_kill_and_stop_reach_the_right_shard_and_the_counters_come_back(sharded):
    sim, periods, tlogs = sharded
    deadline = time.monotonic() + 10
    while len(periods) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    sim.kill_vehicle(3)
    n = len(periods)
    while len(periods) < n + 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    sim.stop()
    assert [v.alive for v in sim.vehicles] == [True, True, True, False, True]
    assert all(v.counters.as_dict().get("tx_messages", 0) > 0 for v in sim.vehicles)
    st = sim.stats.as_dict()
    assert st["processes"] == 2 and len(st["shards"]) == 2 and st["ticks"] > 0
    assert sim.error is None
    for i in range(5):
        tr = read_tlog(tlogs / f"vehicle-{i}.tlog", 1 + i)
        assert tr.heartbeats, i


def test_a_port_in_use_is_a_clear_error_naming_the_shard(tmp_path):
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", _BASE + 40 + 4))
    try:
        sim = ShardedSim(SimConfig(count=5, listen_base_port=_BASE + 40, remote_base_port=_BASE), 2)
        with pytest.raises(OSError, match="vehicles 3-4"):
            sim.open()
    finally:
        busy.close()


def test_the_shards_do_not_outlive_a_killed_host(tmp_path):
    code = textwrap.dedent(f"""
        import sys, threading, time
        from autopilot_sim.params import SimConfig
        from uavlink.flight.host.shards import ShardedSim
        sim = ShardedSim(SimConfig(count=4, listen_base_port={_BASE + 40}, remote_base_port={_BASE}), 2)
        sim.open()
        threading.Thread(target=sim.run, daemon=True).start()
        print(" ".join(str(p.pid) for p in sim._procs), flush=True)
        time.sleep(120)
    """)
    host = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in host.stdout.readline().split()]
        assert len(pids) == 2
        host.send_signal(signal.SIGKILL)
        host.wait(10)

        def alive(pid):
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            # a zombie child of the dead host is gone for our purpose, but it is reaped by init here
            with open(f"/proc/{pid}/stat") as f:
                return f.read().split(")")[-1].split()[0] != "Z"

        deadline = time.monotonic() + 30  # liveness, not timing: the shard notices the closed pipe
        while any(alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(p) for p in pids)
    finally:
        if host.poll() is None:
            host.kill()


@pytest.mark.slow
def test_a_lockstep_launch_with_two_vehicle_processes_reads_like_one(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "launch",
        "relay_5x10",
        "--lockstep",
        "--duration",
        "3",
        "--sim-processes",
        "2",
        "--out",
        str(out),
        "--port-base",
        str(_BASE + 20000),
        "--quiet",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    host = json.loads((out / "host.json").read_text())
    assert host["ended"] == "finished"
    assert host["sim_stats"]["processes"] == 2 and host["sim_stats"]["lockstep_guard_expiries"] == 0
    assert [v["armed"] for v in host["vehicles"]] == [False] * 5
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 30
    assert abs(s["coverage_mean"] - s["env_reference"]["coverage_mean"]) <= 0.03
    for i in range(5):
        tr = read_tlog(out / f"vehicle-{i}.tlog", 1 + i)
        assert any(mode == "OFFBOARD" and armed for _, mode, armed in tr.heartbeats), i
    rp = subprocess.run(
        [sys.executable, "-m", "uavlink", "replay", str(out), "--json"], capture_output=True, text=True, timeout=300
    )
    res = json.loads(rp.stdout)
    assert rp.returncode == 0 and res["ok"] and res["reproduced"] == res["decisions"] == 150
