"""pymavlink-only clients over real UDP: modes, PARAM protocol, message intervals, signing, Hold timing,
tlogs, lockstep."""

import math
import os
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from autopilot_sim import AutopilotSim, SimConfig, VehicleConfig

KEY = bytes(range(32))


def connect(remote, key=None):
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{remote}", source_system=245, source_component=190)
    if key is not None:
        m.setup_signing(key, sign_outgoing=True)
    hb = m.wait_heartbeat(timeout=5)
    assert hb is not None, "no heartbeat"
    m.target_system, m.target_component = 1, 1
    return m


def drain(m):
    """Read what is queued: a socket left unread (e.g. across a sleep) fills up with telemetry,
    and the kernel then drops the reply the test is about to wait for."""
    while m.recv_match(blocking=False) is not None:
        pass


def cmd(m, command, *p):
    p = list(p) + [0.0] * (7 - len(p))
    drain(m)
    m.mav.command_long_send(1, 1, command, 0, *p)
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
    assert ack is not None and ack.command == command, ack
    return ack.result


def wait_msg(m, type_, cond, timeout):
    end = time.time() + timeout
    while time.time() < end:
        x = m.recv_match(type=type_, blocking=True, timeout=0.5)
        if x is not None and cond(x):
            return x
    raise AssertionError(f"no {type_} matching within {timeout} s")


@pytest.fixture
def sim_and_link(port_base, tmp_path):
    listen, remote = port_base
    sim = AutopilotSim(SimConfig(count=1, listen_base_port=listen, remote_base_port=remote, tlog_dir=str(tmp_path)))
    sim.start()
    m = connect(remote)
    yield sim, m, tmp_path
    m.close()
    sim.stop()


def test_modes_params_intervals_and_tlog(sim_and_link):
    sim, m, tlog_dir = sim_and_link
    # mode changes (PX4 custom mode) seen in the heartbeat
    assert cmd(m, 400, 1) == 0
    assert cmd(m, 22, *([math.nan] * 7)) == 0
    wait_msg(m, "HEARTBEAT", lambda h: h.custom_mode == (4 << 16 | 2 << 24) and h.base_mode & 128, 2)
    wait_msg(m, "HEARTBEAT", lambda h: h.custom_mode == (4 << 16 | 3 << 24), 6)
    assert cmd(m, 176, 129, 4, 6) == 0  # AUTO.LAND
    wait_msg(m, "HEARTBEAT", lambda h: h.custom_mode == (4 << 16 | 6 << 24), 2)
    assert cmd(m, 176, 129, 3, 0) == 2  # POSCTL denied (no RC)
    wait_msg(m, "STATUSTEXT", lambda s: "POSCTL denied" in s.text, 2)

    # PARAM protocol
    m.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    pv = wait_msg(m, "PARAM_VALUE", lambda p: p.param_id == "MIS_TAKEOFF_ALT", 2)
    assert pv.param_value == pytest.approx(2.5)
    m.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.5, 9)
    pv = wait_msg(m, "PARAM_VALUE", lambda p: p.param_id == "COM_OF_LOSS_T", 2)
    assert pv.param_value == pytest.approx(0.5) and sim.vehicles[0].params["COM_OF_LOSS_T"] == 0.5
    m.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", float("nan"), 9)
    pv = wait_msg(m, "PARAM_VALUE", lambda p: p.param_id == "COM_OF_LOSS_T", 2)
    assert pv.param_value == pytest.approx(0.5)  # rejected: unchanged
    m.mav.param_request_list_send(1, 1)
    names = set()
    end = time.time() + 3
    while time.time() < end and (not names or len(names) < pv.param_count):
        p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if p is not None:
            names.add(p.param_id)
    assert {"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_DISARM_LAND"} <= names and len(names) == pv.param_count

    # message interval: ATTITUDE 100 Hz -> 10 Hz, measured
    def rate(type_, secs=1.0):
        m.recv_match(type=type_, blocking=True, timeout=1)
        n, t0 = 0, time.time()
        while time.time() - t0 < secs:
            if m.recv_match(type=type_, blocking=True, timeout=0.2) is not None:
                n += 1
        return n / secs

    r0 = rate("ATTITUDE")
    assert cmd(m, 511, 30, 100000) == 0
    time.sleep(0.2)
    r1 = rate("ATTITUDE")
    assert 80 <= r0 <= 110 and 7 <= r1 <= 13, (r0, r1)
    assert cmd(m, 511, 30, -1) == 0
    time.sleep(0.3)
    while m.recv_match(type="ATTITUDE", blocking=False) is not None:
        pass
    assert rate("ATTITUDE", 0.5) == 0
    # PING
    m.mav.ping_send(123456, 7, 0, 0)
    p = wait_msg(m, "PING", lambda x: x.seq == 7, 2)
    assert p.target_system == 245 and p.time_usec == 123456

    # tlog: both directions, readable by mavlogdump.py
    sim.stop()
    path = os.path.join(tlog_dir, "vehicle-0.tlog")
    dump = os.path.join(os.path.dirname(sys.executable), "mavlogdump.py")
    out = subprocess.run([sys.executable, dump, "--show-source", path], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert any("srcSystem=245" in ln and "COMMAND_LONG" in ln for ln in lines)
    assert any("srcSystem=1" in ln and "COMMAND_ACK" in ln for ln in lines)
    assert sum("HEARTBEAT" in ln for ln in lines) >= 3
    c = mavutil.mavlink_connection(path)
    srcs = set()
    while True:
        x = c.recv_match()
        if x is None:
            break
        srcs.add(x.get_srcSystem())
    assert srcs == {1, 245}


@pytest.mark.parametrize("profile", ["ideal", "px4", "ardupilot"])
def test_stopping_setpoints_gives_hold_within_loss_timeout_plus_one_heartbeat(port_base, profile):
    listen, remote = port_base
    vehicle = VehicleConfig(vehicle_profile=profile)
    with AutopilotSim(SimConfig(count=1, listen_base_port=listen, remote_base_port=remote, vehicle=vehicle)) as sim:
        m = connect(remote)
        assert cmd(m, 400, 1) == 0
        assert cmd(m, 22, *([math.nan] * 7)) == 0
        time.sleep(3.0)

        def sp():
            m.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x9C7, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0)

        sp()
        assert cmd(m, 176, 129, 6, 0) == 0
        t_end = time.time() + 1.6
        while time.time() < t_end:
            sp()
            time.sleep(0.05)
        wait_msg(m, "HEARTBEAT", lambda h: h.custom_mode == 6 << 16, 1.5)
        t_stop = time.time()
        hb = wait_msg(m, "HEARTBEAT", lambda h: h.custom_mode == (4 << 16 | 3 << 24), 4)
        dt = time.time() - t_stop
        limit = sim.vehicles[0].params["COM_OF_LOSS_T"] + 1.0
        assert hb.base_mode & 128
        assert dt <= limit + 0.15, f"Hold after {dt:.2f} s, limit {limit:.2f} s"
        assert dt >= 0.9
        m.close()


def test_signing(port_base):
    listen, remote = port_base
    with AutopilotSim(SimConfig(count=1, listen_base_port=listen, remote_base_port=remote, signing_key=KEY)) as sim:
        m = connect(remote, key=KEY)
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb._signed, "vehicle output must be signed"
        assert cmd(m, 400, 1) == 0
        assert sim.vehicles[0].armed
        assert cmd(m, 400, 0) == 0
        # unsigned client: its commands are ignored and counted
        u = mavutil.mavlink_connection(f"udpout:127.0.0.1:{listen}", source_system=246, source_component=190)
        u.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        u.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x9C7, 0, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0)
        # wrongly signed client
        w = mavutil.mavlink_connection(f"udpout:127.0.0.1:{listen}", source_system=247, source_component=190)
        w.setup_signing(b"\x01" * 32, sign_outgoing=True)
        w.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        time.sleep(0.5)
        c = sim.counters(0)
        assert c["unsigned_rejected"] == 2 and c["bad_signature"] == 1, c
        assert not sim.vehicles[0].armed and c["setpoints_accepted"] == 0
        u.close()
        w.close()
        m.close()


def test_lockstep_advances_on_setpoints_and_is_deterministic(port_base):
    listen, remote = port_base
    results = []
    for rep in range(2):
        cfg = SimConfig(
            count=2,
            lockstep=True,
            listen_base_port=listen + 3 * rep,
            remote_base_port=remote + 3 * rep,
            lockstep_guard_s=1.0,
            epoch_unix_s=1.7e9,
        )
        sim = AutopilotSim(cfg)
        periods = []
        sim.add_period_listener(lambda t, vs, periods=periods: periods.append((round(t, 6), vs[0].truth().pos_ned_m)))
        with sim:
            links = [connect(remote + 3 * rep + i) for i in range(2)]
            for i, lk in enumerate(links):
                lk.target_system = i + 1
                lk.mav.command_long_send(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                lk.mav.command_long_send(i + 1, 1, 22, 0, *([math.nan] * 7))
            for k in range(30):  # 30 periods of 0.1 s, one setpoint per vehicle per period
                for i, lk in enumerate(links):
                    lk.mav.set_position_target_local_ned_send(0, i + 1, 1, 1, 0x9C7, 0, 0, 0, 0, 0, -1, 0, 0, 0, 0, 0)
                assert sim.wait_sim_time(round(0.1 * (k + 1), 6), timeout_s=3)
            assert sim.stats.lockstep_guard_expiries == 0
            t_before = sim.sim_time_s
            time.sleep(0.3)
            assert sim.sim_time_s == t_before  # no setpoints, no advance
            assert sim.wait_sim_time(t_before + 0.1, timeout_s=2)  # the guard advances it
            assert sim.stats.lockstep_guard_expiries == 1
            for lk in links:
                lk.close()
        results.append(periods[:30])
    assert len(results[0]) == 30 and results[0] == results[1]
    assert results[0][-1][1][2] < -2.0  # it took off
