"""The pre-built packers (autopilot_sim.frames) give pymavlink's bytes exactly, and the vehicle's
telemetry decodes as before (MAVSDK, pymavlink and MAVProxy suites exercise it end to end)."""

import math
import random

import pytest
from pymavlink.dialects.v20 import common as M

from autopilot_sim.counters import Counters
from autopilot_sim.frames import FramePacker, packer
from autopilot_sim.outbox import Outbox
from autopilot_sim.streams import ID
from autopilot_sim.vehicle import Vehicle

STREAMS = sorted(ID)


def _random_args(cls, rng):
    """Random in-range values for every field of ``cls`` (encode-argument order)."""
    fmt = cls.unpacker.format.lstrip("<")
    # map wire-order field -> struct code, using array lengths
    codes = []
    i = 0
    while i < len(fmt):
        j = i
        while fmt[j].isdigit():
            j += 1
        n = int(fmt[i:j]) if j > i else 1
        codes.append((fmt[j], n))
        i = j + 1
    by_name = {}
    for name, (code, n) in zip(cls.ordered_fieldnames, codes):
        by_name[name] = (code, n)
    lim = {
        "B": (0, 255),
        "b": (-128, 127),
        "H": (0, 65535),
        "h": (-32768, 32767),
        "I": (0, 2**32 - 1),
        "i": (-(2**31), 2**31 - 1),
        "Q": (0, 2**64 - 1),
        "q": (-(2**63), 2**63 - 1),
    }

    def one(code):
        if code in "fd":
            return rng.choice([0.0, -0.0, 1.5, rng.uniform(-1e3, 1e3), math.nan])
        lo, hi = lim[code]
        return rng.choice([0, lo, hi, rng.randint(lo, hi)])

    args = []
    for name in cls.fieldnames:
        code, n = by_name[name]
        args.append([one(code) for _ in range(n)] if n > 1 else one(code))
    return args


@pytest.mark.parametrize("name", STREAMS)
def test_packer_equals_pymavlink_bytes(name):
    pk = packer(name)
    rng = random.Random(name)
    for trial in range(300):
        args = _random_args(pk.msg_cls, rng)
        if trial == 0:  # all zeros: the MAVLink 2 truncation keeps one payload byte
            args = [[0] * len(a) if isinstance(a, list) else 0 for a in args]
        sysid, seq = rng.randint(1, 255), rng.randint(0, 255)
        mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
        mav.seq = seq
        want = getattr(mav, f"{name.lower()}_encode")(*args).pack(mav)
        assert pk.frame(seq, sysid, 1, *args) == want, (name, args)


def test_packer_rejects_text_messages():
    with pytest.raises(TypeError):
        FramePacker(M.MAVLink_statustext_message)


def test_outbox_sequence_and_counters_shared_with_pymavlink_path():
    c = Counters()
    ob = Outbox(7, 1, c, 1.0)
    ob.send(ob.mav.heartbeat_encode(2, 12, 0, 0, 0, 3))
    ob.send_packed(packer("ATTITUDE"), 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    ob.statustext(6, "hi", 0.0)
    frames = ob.take()
    dec = M.MAVLink(None)
    msgs = [dec.parse_char(f) for f in frames]
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "ATTITUDE", "STATUSTEXT"]
    assert [m.get_seq() for m in msgs] == [0, 1, 2]
    assert c.tx_messages == 3 and c.tx_bytes == sum(len(f) for f in frames)


def test_signed_vehicle_streams_fall_back_to_pymavlink_signing():
    key = bytes(range(32))
    v = Vehicle(0, signing_key=key, epoch_unix_s=1.7e9)
    v.tick(0.0)
    frames = v.take_output()
    assert frames and all(f[2] & M.MAVLINK_IFLAG_SIGNED for f in frames)
    dec = M.MAVLink(None)
    dec.signing.secret_key = key
    dec.signing.allow_unsigned_callback = lambda *_: False
    types = {dec.parse_char(f).get_type() for f in frames}
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED"} <= types
