"""Hypothesis fuzz: thousands of malformed frames through receive_bytes (the UDP layer's path),
then the vehicle still flies."""

import struct

from apsim_helpers import NAN, Link
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from autopilot_sim import Vehicle

_proto = M.MAVLink(None, 245, 190)
GOOD_FRAMES = [
    _proto.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(_proto),
    _proto.set_position_target_local_ned_encode(0, 1, 1, 1, 0x9C7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0).pack(_proto),
    _proto.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(_proto),
    _proto.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.5, 9).pack(_proto),
]


def _mutate(frame, kind, pos, byte):
    b = bytearray(frame)
    if kind == 0:  # flip a payload/header byte (bad CRC or garbled header)
        b[1 + pos % (len(b) - 1)] ^= byte or 1
    elif kind == 1:  # truncate
        b = b[: 1 + pos % (len(b) - 1)]
    elif kind == 2:  # unknown message id with a fine CRC-less body
        b[7:10] = struct.pack("<I", 0xABCDE0 + byte)[:3]
    elif kind == 3:  # wrong length field
        b[1] = (b[1] + 1 + byte) & 0xFF
    return bytes(b)


frames = st.one_of(
    st.binary(min_size=0, max_size=300),
    st.tuples(st.sampled_from(GOOD_FRAMES), st.integers(0, 3), st.integers(0, 400), st.integers(0, 255)).map(
        lambda a: _mutate(*a)
    ),
    st.lists(st.binary(max_size=40), min_size=1, max_size=5).map(lambda xs: b"\xfd".join(xs)),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frames, min_size=50, max_size=80))
def test_malformed_frames_then_it_still_flies(batch):
    v = Vehicle(0)
    link = Link(v)
    for data in batch:
        link.send_raw(data)
    c = v.counters
    assert c.rx_datagrams == len(batch)
    # nothing moved and nothing armed (a lucky valid arm frame is rejected by the flip; see below)
    assert v.pos_ned_m == (0.0, 0.0, 0.0)
    handled = c.rx_messages
    assert c.rejected_input + handled >= 1 or all(len(d) == 0 for d in batch)
    # then it flies normally
    if v.armed:
        link.command(400, 0)
    assert link.command(400, 1).result == M.MAV_RESULT_ACCEPTED
    assert link.command(22, *([NAN] * 7)).result == M.MAV_RESULT_ACCEPTED
    link.run(4.0)
    assert abs(v.pos_ned_m[2] + 2.5) < 0.2, v.pos_ned_m


def test_fuzz_counters_are_attributed():
    v = Vehicle(0)
    link = Link(v)
    good = GOOD_FRAMES[0]
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    link.send_raw(bytes(bad_crc))
    link.send_raw(good[:-3])
    link.send_raw(b"\x00\x01\x02garbage")
    link.send_raw(_mutate(GOOD_FRAMES[2], 2, 0, 0))
    c = v.counters
    assert c.bad_crc == 1 and c.truncated == 1 and c.bad_prefix >= 1
    assert c.unknown_msgid == 1
    assert not v.armed and c.commands == 0
