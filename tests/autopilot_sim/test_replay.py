"""Replay the client side (system 245) of the recorded MAVSDK 4.1 sessions into a Vehicle, no sockets.

The message timestamps are the sim clock; the vehicle is ticked at 100 Hz in between.
"""

import os

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from autopilot_sim import Vehicle

# A copy of ../shared/captures (recorded MAVSDK 4.1 sessions), kept with the tests so a clone is self-contained.
CAPTURES = os.path.join(os.path.dirname(__file__), "captures")


def _client_messages(path):
    conn = mavutil.mavlink_connection(path)
    out, t0, t_last = [], None, 0.0
    while True:
        m = conn.recv_match()
        if m is None:
            break
        if t0 is None:
            t0 = m._timestamp
        t_last = m._timestamp - t0
        if m.get_srcSystem() == 245 and m.get_type() != "BAD_DATA":
            out.append((m._timestamp - t0, m))
    return out, t_last


def _replay(path):
    """Run the vehicle until the end of the recording (the autopilot side ran on after a client died)."""
    msgs, end = _client_messages(path)
    v = Vehicle(0)
    dec = M.MAVLink(None, 245, 190)
    dec.robust_parsing = True
    replies = []  # (t, msg)
    modes = []  # (t, mode name) on change
    t = 0.0
    v.tick(0.0)

    def drain():
        for f in v.take_output():
            for r in dec.parse_buffer(f) or []:
                replies.append((t, r))

    i = 0
    while t < end:
        nxt = round(t + 0.01, 6)
        while i < len(msgs) and msgs[i][0] < nxt:
            tm = max(t, msgs[i][0])  # deliver at the recorded time, ticking up to it first
            v.tick(tm)
            drain()
            v.receive_bytes(bytes(msgs[i][1].get_msgbuf()), tm)
            i += 1
            drain()
        t = nxt
        v.tick(t)
        if not modes or modes[-1][1] != v.mode_name:
            modes.append((t, v.mode_name))
        drain()
    return v, msgs, replies, modes


def _acks(replies):
    return [(t, r.command, r.result) for t, r in replies if r.get_type() == "COMMAND_ACK"]


def test_replay_px4_flight():
    v, msgs, replies, modes = _replay(os.path.join(CAPTURES, "mavsdk-4.1-px4-flight.tlog"))
    sent_cmds = [(t, m.command) for t, m in msgs if m.get_type() == "COMMAND_LONG"]
    acks = _acks(replies)
    assert len(acks) == len(sent_cmds) == 8
    for (tc, cmd), (ta, acmd, res) in zip(sent_cmds, acks):
        assert acmd == cmd and res == M.MAV_RESULT_ACCEPTED, (cmd, res)
        assert ta - tc < 0.5
    types = {r.get_type() for _, r in replies}
    assert {"AUTOPILOT_VERSION", "HOME_POSITION", "PARAM_VALUE", "PING"} <= types
    pv = [r for _, r in replies if r.get_type() == "PARAM_VALUE"][0]
    assert pv.param_id == "MIS_TAKEOFF_ALT" and pv.param_value == 2.5
    names = [n for _, n in modes]
    # takeoff -> loiter -> offboard -> loiter (offboard.stop) -> land -> loiter after disarm
    assert names[:5] == ["AUTO.LOITER", "AUTO.TAKEOFF", "AUTO.LOITER", "OFFBOARD", "AUTO.LOITER"]
    assert "AUTO.LAND" in names
    t_offboard = [t for t, n in modes if n == "OFFBOARD"][0]
    t_start = [t for t, m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 176][0]
    assert t_offboard - t_start < 3.0, "MAVSDK gives up if offboard is not in the heartbeat within 3 s"
    assert not v.armed and v.landed_state_name == "ON_GROUND"
    assert v.counters.auto_disarms == 1
    assert v.counters.rejected_input == 0 and v.counters.bad_setpoints == 0
    assert v.counters.offboard_losses == 0


def test_replay_px4_client_dies_falls_back_to_hold_then_lands():
    v, msgs, replies, modes = _replay(os.path.join(CAPTURES, "mavsdk-4.1-px4-client-dies.tlog"))
    last_sp = max(t for t, m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    hold = [t for t, n in modes if n == "AUTO.LOITER" and t > last_sp]
    assert hold, modes
    assert hold[0] - last_sp <= v.params["COM_OF_LOSS_T"] + 0.02
    hbs = [(t, r) for t, r in replies if r.get_type() == "HEARTBEAT" and t > last_sp]
    hb_hold = [t for t, r in hbs if r.custom_mode == (4 << 16 | 3 << 24)]
    assert hb_hold[0] - last_sp <= v.params["COM_OF_LOSS_T"] + 1.0
    texts = [r.text for _, r in replies if r.get_type() == "STATUSTEXT"]
    assert any("offboard control lost" in x for x in texts)
    # escalation COM_FAIL_ACT_T later, then landed and disarmed within the recording
    land = [t for t, n in modes if n == "AUTO.LAND"]
    assert land and abs(land[0] - hold[0] - v.params["COM_FAIL_ACT_T"]) < 0.05
    assert not v.armed and v.counters.failsafe_escalations == 1
