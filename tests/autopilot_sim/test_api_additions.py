"""API additions used by the flight stack: per-vehicle start positions (SimConfig.initial_ned_m) and
exempting a vehicle from the lockstep barrier (AutopilotSim.set_lockstep_exempt)."""

import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot_sim import AutopilotSim, SimConfig


def _local_positions(frames):
    dec = mavlink.MAVLink(None)
    dec.robust_parsing = True
    out = []
    for f in frames:
        out += [m for m in dec.parse_buffer(f) or [] if m.get_type() == "LOCAL_POSITION_NED"]
    return out


def test_initial_ned_m_places_each_vehicle_on_the_ground(port_base):
    listen, remote = port_base
    start = ((10.0, -5.0), (0.0, 0.0, 0.0), (-20.5, 30.25))
    sim = AutopilotSim(SimConfig(count=3, initial_ned_m=start, listen_base_port=listen, remote_base_port=remote))
    sim.open()
    try:
        for i, p in enumerate(start):
            v = sim.vehicles[i]
            assert sim.truth(i).pos_ned_m == (p[0], p[1], 0.0)
            v.tick(0.0)
            v.tick(1.0)  # a second on the ground, disarmed: it stays put
            assert v.pos_ned_m == (p[0], p[1], 0.0) and v.state.on_ground
            lp = _local_positions(v.take_output())
            assert lp and (lp[-1].x, lp[-1].y, lp[-1].z) == pytest.approx((p[0], p[1], 0.0), abs=1e-4)
    finally:
        sim.stop()
    default = AutopilotSim(SimConfig(count=2, listen_base_port=listen, remote_base_port=remote))
    default.open()
    try:
        assert [v.pos_ned_m for v in default.vehicles] == [(0.0, 0.0, 0.0)] * 2
    finally:
        default.stop()


@pytest.mark.parametrize(
    "value,named",
    [
        (((0.0, 0.0),), "initial_ned_m"),  # one position for two vehicles
        (((0.0, 0.0), (1.0,)), "initial_ned_m[1]"),
        (((0.0, 0.0), (1.0, 2.0, -3.0)), "initial_ned_m[1]"),  # not on the ground
        (((0.0, math.nan), (1.0, 2.0)), "initial_ned_m[0]"),
        (((0.0, "x"), (1.0, 2.0)), "initial_ned_m[0]"),
        ("far away", "initial_ned_m"),
    ],
)
def test_initial_ned_m_is_validated(value, named):
    with pytest.raises(ValueError) as ei:
        SimConfig(count=2, initial_ned_m=value)
    assert str(ei.value).startswith(named + ":")


def _setpoint_frame(enc, target):
    return enc.set_position_target_local_ned_encode(0, target, 1, 1, 0x9C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc)


def test_lockstep_exempt_vehicle_does_not_hold_the_others_back(port_base):
    listen, remote = port_base
    cfg = SimConfig(
        count=2,
        lockstep=True,
        listen_base_port=listen,
        remote_base_port=remote,
        lockstep_guard_s=1.0,
        lockstep_startup_timeout_s=5.0,
        epoch_unix_s=1.7e9,
    )
    sim = AutopilotSim(cfg)
    with pytest.raises(IndexError):
        sim.set_lockstep_exempt(2)
    sim.set_lockstep_exempt(1)  # vehicle 1 has no client at all
    assert sim.lockstep_exempt(1) and not sim.lockstep_exempt(0)
    seen_1 = []
    sim.add_period_listener(lambda t, vs: seen_1.append(vs[1].time_s))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = mavlink.MAVLink(None, 245, 190)
    try:
        with sim:
            for k in range(20):  # only vehicle 0 gets setpoints
                tx.sendto(_setpoint_frame(enc, 1), ("127.0.0.1", listen))
                assert sim.wait_sim_time(round(0.1 * (k + 1), 6), timeout_s=0.8), k
            assert sim.stats.lockstep_guard_expiries == 0 and sim.stats.lockstep_startup_timeouts == 0
            assert seen_1[-1] == pytest.approx(sim.sim_time_s)  # the exempt vehicle is still simulated
            sim.set_lockstep_exempt(1, False)  # wait for it again: no setpoint from it, no advance
            tx.sendto(_setpoint_frame(enc, 1), ("127.0.0.1", listen))
            t0 = sim.sim_time_s
            time.sleep(0.3)
            assert sim.sim_time_s <= t0 + 0.1 + 1e-9  # at most the period already released
            assert sim.wait_sim_time(t0 + 0.2, timeout_s=3.0)  # only the wall guard moves it on
            assert sim.stats.lockstep_guard_expiries >= 1
    finally:
        tx.close()


def test_lockstep_with_every_vehicle_exempt_runs_free_and_still_answers(port_base):
    listen, remote = port_base
    cfg = SimConfig(
        count=1,
        lockstep=True,
        listen_base_port=listen,
        remote_base_port=remote,
        lockstep_guard_s=5.0,
        lockstep_startup_timeout_s=5.0,
        epoch_unix_s=1.7e9,
    )
    sim = AutopilotSim(cfg)
    sim.set_lockstep_exempt(0)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", remote))
    rx.settimeout(0.2)
    enc = mavlink.MAVLink(None, 245, 190)
    try:
        with sim:
            assert sim.wait_sim_time(5.0, timeout_s=4.0)  # no client, no guard expiry: free running
            assert sim.stats.lockstep_guard_expiries == 0
            ping = enc.command_long_encode(
                1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
            ).pack(enc)
            dec = mavlink.MAVLink(None)
            dec.robust_parsing = True
            acked = False
            # The free-running sim floods telemetry, so the ack can be lost in a full socket
            # buffer: resend every 0.2 s until acked, and never read past the deadline.
            deadline = time.monotonic() + 8.0
            next_send = 0.0
            while not acked and time.monotonic() < deadline:
                if time.monotonic() >= next_send:
                    rx.sendto(ping, ("127.0.0.1", listen))
                    next_send = time.monotonic() + 0.2
                try:
                    data = rx.recv(65535)
                except TimeoutError:
                    continue
                # Parsing every telemetry datagram in Python is slower than the flood; only parse the
                # ones that can hold a COMMAND_ACK (msgid 77 in a MAVLink 2 header, little endian).
                if b"\x4d\x00\x00" not in data:
                    continue
                acked = any(m.get_type() == "COMMAND_ACK" for m in dec.parse_buffer(data) or [])
            assert acked
    finally:
        rx.close()


def test_lockstep_stops_waiting_for_a_silent_vehicle_and_waits_again_from_its_next_setpoint(port_base):
    listen, remote = port_base
    cfg = SimConfig(
        count=2,
        lockstep=True,
        listen_base_port=listen,
        remote_base_port=remote,
        lockstep_guard_s=0.3,
        lockstep_startup_timeout_s=0.5,
        lockstep_drop_after=2,
        epoch_unix_s=1.7e9,
    )
    sim = AutopilotSim(cfg)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = mavlink.MAVLink(None, 245, 190)
    try:
        with sim:
            for k in range(12):  # vehicle 1's client is dead: only vehicle 0 gets setpoints
                tx.sendto(_setpoint_frame(enc, 1), ("127.0.0.1", listen))
                assert sim.wait_sim_time(round(0.1 * (k + 1), 6), timeout_s=3.0), k
            # two guards for vehicle 1, then the barrier no longer waits for it
            assert sim.stats.lockstep_guard_expiries == 2 and sim.stats.lockstep_dropped == 1
            tx.sendto(_setpoint_frame(enc, 2), ("127.0.0.1", listen + 1))  # its client is back
            tx.sendto(_setpoint_frame(enc, 1), ("127.0.0.1", listen))
            t0 = sim.sim_time_s
            assert sim.wait_sim_time(t0 + 0.1, timeout_s=3.0)
            tx.sendto(_setpoint_frame(enc, 1), ("127.0.0.1", listen))  # vehicle 1 silent again
            assert sim.wait_sim_time(t0 + 0.2, timeout_s=3.0)
            assert sim.stats.lockstep_guard_expiries == 3  # it was waited for again
    finally:
        tx.close()
