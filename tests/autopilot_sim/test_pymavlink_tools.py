"""pymavlink's bundled log tools (mavlogdump.py, mavflightmodes.py, mavsummarize.py) on the simulator's
own tlogs, and the port-block allocation of conftest.py.

Each flight is flown by a pymavlink client at speed-up 10, so a ~15 s flight takes ~2 s of wall time.

Note on mavflightmodes.py: a tlog holds both directions, so the client's GCS heartbeats (sysid 255) are in
it, and mavflightmodes prints its "MAV.flightmode=..." line again at each of them (its condition is
evaluated against the GCS's state). It does the same on MAVProxy's own tlogs; the test compares the
modes with consecutive repeats collapsed.
"""

import math
import os
import re
import subprocess
import sys
import time

import conftest
import pytest
from pymavlink import mavutil

from autopilot_sim import AutopilotSim, SimConfig, VehicleConfig

SPEEDUP = 10.0
BIN = os.path.dirname(sys.executable)
ARM, TAKEOFF, SET_MODE = 400, 22, 176


def _tool(name, *args):
    path = os.path.join(BIN, name)
    if not os.path.exists(path):
        pytest.skip(f"{name} not installed next to {sys.executable}")
    r = subprocess.run([sys.executable, path, *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def _drain(m):
    """Read everything queued. At speed-up 10 the vehicle sends ~2000 messages per wall second: a client
    that stops reading fills its socket buffer and the kernel drops what comes next (an ACK, say)."""
    while m.recv_msg() is not None:
        pass


def _cmd(m, command, *p):
    p = list(p) + [0.0] * (7 - len(p))
    _drain(m)
    m.mav.command_long_send(1, 1, command, 0, *p)
    end = time.monotonic() + 3
    while time.monotonic() < end:
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == command:
            return ack.result
    raise AssertionError(f"no COMMAND_ACK for {command}")


def _wait(m, sim, pred, sim_s, what):
    """Keep reading the link until pred(truth) holds (True) or sim_s of sim time pass (False)."""
    end = sim.sim_time_s + sim_s
    while sim.sim_time_s < end:
        if pred is not None and pred(sim.truth(0)):
            return True
        m.recv_match(blocking=True, timeout=0.01)
        _drain(m)
    if pred is None:
        return False
    raise AssertionError(f"{what} not reached in {sim_s} sim s: {sim.truth(0)}")


def _fly(flavour, port_base, tlog_dir):
    """Fly takeoff, hover, land and auto-disarm; returns the sim's tlog path."""
    listen, remote = port_base
    sim = AutopilotSim(
        SimConfig(
            count=1,
            vehicle=VehicleConfig(flavour=flavour, land_speed_m_s=1.5),
            listen_base_port=listen,
            remote_base_port=remote,
            speedup=SPEEDUP,
            tlog_dir=str(tlog_dir),
        )
    )
    with sim:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{remote}", source_system=245, source_component=190)
        try:
            assert m.wait_heartbeat(timeout=5) is not None
            m.mav.heartbeat_send(6, 8, 0, 0, 0)
            _wait(m, sim, None, 2.0, "")  # some time in the boot mode
            if flavour == "ardupilot":
                assert _cmd(m, SET_MODE, 1, 4) == 0  # GUIDED
                assert _cmd(m, ARM, 1) == 0
                assert _cmd(m, TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == 0
            else:
                assert _cmd(m, ARM, 1) == 0
                assert _cmd(m, TAKEOFF, *([math.nan] * 7)) == 0  # AUTO.TAKEOFF -> AUTO.LOITER
            _wait(m, sim, lambda t: t.landed_state == "IN_AIR" and t.mode in ("GUIDED", "AUTO.LOITER"), 10, "hover")
            _wait(m, sim, None, 2.0, "")
            if flavour == "ardupilot":
                assert _cmd(m, SET_MODE, 1, 9) == 0  # LAND
            else:
                assert _cmd(m, SET_MODE, 1, 4, 6) == 0  # AUTO.LAND
            _wait(m, sim, lambda t: not t.armed, 10, "auto-disarm")
            _wait(m, sim, None, 1.5, "")
        finally:
            m.close()
    return os.path.join(str(tlog_dir), "vehicle-0.tlog")


FLIGHTS = {
    # flavour: (modes as pymavlink names them, in order; vehicle heartbeat autopilot id)
    "ardupilot": (["STABILIZE", "GUIDED", "LAND"], 3),
    "px4": (["LOITER", "TAKEOFF", "LOITER", "LAND", "LOITER"], 12),
}


@pytest.mark.timeout(60)
@pytest.mark.parametrize("flavour", sorted(FLIGHTS))
def test_pymavlink_tools_read_sim_tlog(flavour, port_base, tmp_path):
    expected_modes, autopilot = FLIGHTS[flavour]
    tlog = _fly(flavour, port_base, tmp_path)

    # mavlogdump.py --types HEARTBEAT: the vehicle's 1 Hz heartbeats (and the client's), decoded
    out = _tool("mavlogdump.py", "--types", "HEARTBEAT", tlog)
    hbs = [line for line in out.splitlines() if "HEARTBEAT {" in line]
    vehicle = [h for h in hbs if f"autopilot : {autopilot}," in h]
    gcs = [h for h in hbs if "type : 6, autopilot : 8," in h]
    assert len(vehicle) >= 10 and len(gcs) == 1, out[-2000:]
    assert all("type : 2," in h for h in vehicle)
    customs = [int(re.search(r"custom_mode : (\d+)", h).group(1)) for h in vehicle]
    armed = [int(re.search(r"base_mode : (\d+)", h).group(1)) & 128 for h in vehicle]
    assert any(armed) and not armed[0] and not armed[-1]
    if flavour == "ardupilot":
        assert [c for i, c in enumerate(customs) if i == 0 or customs[i - 1] != c] == [0, 4, 9]
    # timestamps are sim time on the epoch: heartbeats 1 s apart
    stamps = [re.match(r"\S+ (\d+):(\d+):([\d.]+)", h).groups() for h in vehicle]
    secs = [int(a) * 3600 + int(b) * 60 + float(c) for a, b, c in stamps]
    gaps = [b - a for a, b in zip(secs, secs[1:])]
    assert all(abs(g - 1.0) < 0.02 for g in gaps), gaps

    # mavflightmodes.py: the modes flown, in order, and the time in each
    out = _tool("mavflightmodes.py", tlog)
    modes = re.findall(r"MAV\.flightmode=(\S+)", out)
    collapsed = [x for i, x in enumerate(modes) if i == 0 or modes[i - 1] != x]
    assert collapsed == expected_modes, out
    per_mode = dict(re.findall(r"^(\S+)\s+\d+:\d\d:\d\d\s+([\d.]+)%$", out.split("Time per mode:")[1], re.M))
    assert set(per_mode) == set(expected_modes), out
    assert abs(sum(float(v) for v in per_mode.values()) - 100.0) < 0.1

    # mavsummarize.py: one log, its duration matches the flight's sim time
    out = _tool("mavsummarize.py", tlog)
    m = re.search(r"Total time \(mm:ss\):\s+(\d+):(\d\d)", out)
    assert m is not None, out
    assert 10 <= int(m.group(1)) * 60 + int(m.group(2)) <= 30, out
    assert "Num Flights : 1" in out


def test_port_blocks_are_exclusive_across_processes():
    """Two pytest processes never get the same block: a block is flock'ed while a test holds it, and
    ports that something else has bound are skipped."""
    import socket

    # another "pytest" process holds the blocks it allocates until told to exit
    code = (
        f"import sys; sys.path.insert(0, {os.path.dirname(conftest.__file__)!r}); import conftest\n"
        "blocks = [conftest.allocate_port_block() for _ in range(3)]\n"
        "print(' '.join(str(r) for r, _, _ in blocks), flush=True)\n"
        "sys.stdin.read()\n"
    )
    other = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        theirs = {int(x) for x in other.stdout.readline().split()}
        assert len(theirs) == 3
        # squat on one port of the next block this process would try
        squat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ours, fds = set(), []
        try:
            for _ in range(20):
                remote, listen, fd = conftest.allocate_port_block()
                fds.append(fd)
                ours.add(remote)
                if len(ours) == 1:
                    squat.bind(("127.0.0.1", remote + conftest.BLOCK + conftest.LISTEN_OFFSET + 3))
            assert not (ours & theirs), (ours, theirs)
            squatted = squat.getsockname()[1] - conftest.LISTEN_OFFSET - 3
            assert squatted not in ours, (squatted, sorted(ours))
        finally:
            squat.close()
            for fd in fds:
                conftest._release(fd)
    finally:
        other.stdin.close()
        other.wait(10)
