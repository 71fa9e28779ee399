"""The agent's telemetry over a faulted link: duplicates, reordered and late frames (no socket)."""

from pymavlink.dialects.v20 import common as mavlink

from uavlink.flight.agent.link import SeqTracker, Telemetry

MAV = mavlink


class _Vehicle:
    """Encodes and parses vehicle messages as the agent receives them."""

    def __init__(self, sysid=1):
        self.enc = MAV.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.dec = MAV.MAVLink(None, srcSystem=255, srcComponent=191)

    def frame(self, msg):
        buf = bytes(msg.pack(self.enc))
        self.enc.seq = (self.enc.seq + 1) & 0xFF
        return buf

    def parse(self, buf):
        return self.dec.parse_buffer(buf)[0]

    def heartbeat(self, custom_mode, armed=True):
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return self.frame(self.enc.heartbeat_encode(2, 12, base, custom_mode, 4))

    def position(self, t_ms, north_m):
        return self.frame(self.enc.local_position_ned_encode(t_ms, north_m, 0.0, -20.0, 1.0, 0.0, 0.0))


def test_a_reordered_older_sample_does_not_overwrite_a_newer_one():
    v, tel = _Vehicle(), Telemetry()
    a, b, c = v.position(100, 1.0), v.position(120, 2.0), v.position(140, 3.0)
    for buf in (a, c, b):  # b arrives late
        tel.handle(v.parse(buf))
    assert tel.latest.time_ms == 140 and tel.latest.pos_ned_m[0] == 3.0
    assert [s.time_ms for s in tel.samples] == [100, 120, 140]
    assert tel.late_samples == 1 and tel.seq.late == 1 and tel.seq.lost == 0
    assert tel.sample_at(120).pos_ned_m[0] == 2.0


def test_duplicated_frames_are_dropped_by_sequence_number():
    v, tel = _Vehicle(), Telemetry()
    hb = v.heartbeat(6 << 16)
    ack = v.frame(v.enc.command_ack_encode(400, 0, 0, 0, 255, 191))
    for buf in (hb, ack, ack, hb):
        tel.handle(v.parse(buf))
    assert tel.heartbeats == 1 and tel.acks[400] == (0, 1)  # one ack counted, not two
    assert tel.seq.duplicates == 2


def test_a_late_heartbeat_does_not_bring_back_an_old_mode():
    v, tel = _Vehicle(), Telemetry()
    tel.handle(v.parse(v.heartbeat(6 << 16)))  # OFFBOARD
    old = v.heartbeat(6 << 16)
    new = v.heartbeat((4 << 16) | (3 << 24))  # AUTO.LOITER (a failsafe's Hold)
    tel.handle(v.parse(new))
    tel.handle(v.parse(old))  # the older one overtaken on the link
    assert tel.mode == "AUTO.LOITER" and tel.stale_state == 1


def test_gaps_count_as_lost_and_a_late_frame_fills_its_gap():
    seq = SeqTracker()
    src = (1, 1)
    verdicts = [seq.classify(src, s) for s in (10, 11, 14, 12, 15, 12)]
    assert verdicts == ["new", "new", "new", "late", "new", "duplicate"]
    assert seq.lost == 1 and seq.late == 1 and seq.duplicates == 1  # 13 never came


def test_sequence_numbers_wrap_and_a_restart_resyncs():
    seq = SeqTracker()
    src = (1, 1)
    got = [seq.classify(src, s & 0xFF) for s in range(250, 262)]
    assert got == ["new"] * 12 and seq.lost == 0
    # a sender that restarts from 0 far behind the window: taken as the new sequence, not as duplicates
    assert seq.classify(src, 200) == "new" and seq.resyncs == 1
    assert seq.classify(src, 201) == "new" and seq.duplicates == 0


def test_other_senders_are_tracked_apart():
    seq = SeqTracker()
    assert seq.classify((1, 1), 5) == "new"
    assert seq.classify((2, 1), 5) == "new"
    assert seq.classify((1, 1), 5) == "duplicate"
