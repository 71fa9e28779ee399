"""The mesh protocol (forged, replayed, truncated, foreign, stale messages) and the radio's decisions."""

import numpy as np
import pytest

from uavlink.flight.host.radio import RadioCore, iter_deliveries
from uavlink.flight.mission.model import MeshSettings
from uavlink.flight.protocol.keys import LinkKeys
from uavlink.flight.protocol.mesh import (
    BadLength,
    BadMagic,
    MeshAuthError,
    MeshReceiver,
    ReplayedMessage,
    StaleMessage,
    TruncatedMessage,
    WrongMission,
    decode_message,
    encode_message,
    mission_id_of,
)
from uavlink.world.channel import link_snr_db
from uavlink.world.params import WorldParams

KEY = bytes(range(32))
MID = mission_id_of("t", 0)
H = np.arange(64, dtype=np.float32) / 7.0
LK = LinkKeys.derive(bytes(range(100, 132)), MID, 3)


def rx():
    return MeshReceiver(KEY, MID, 64, window_steps=5)


def test_roundtrip_exact():
    m = decode_message(KEY, encode_message(KEY, MID, 3, 17, 1, H), MID, 64)
    assert (m.sender, m.step, m.round) == (3, 17, 1)
    assert m.embedding.dtype == np.float32 and np.array_equal(m.embedding, H)


def test_forged_rejected_and_counted():
    r = rx()
    other = encode_message(bytes(32), MID, 1, 0, 0, H)  # wrong key
    with pytest.raises(MeshAuthError):
        r.accept(other)
    good = bytearray(encode_message(KEY, MID, 1, 0, 0, H))
    good[30] ^= 0x01  # flipped payload bit
    with pytest.raises(MeshAuthError):
        r.accept(bytes(good))
    claimed = bytearray(encode_message(KEY, MID, 1, 0, 0, H))
    claimed[9:11] = (2).to_bytes(2, "big")  # claims another sender
    with pytest.raises(MeshAuthError):
        r.accept(bytes(claimed))
    assert r.counters.rejected == 3 and r.counters.rejected_auth == 3 and r.counters.received == 3


def test_replay_rejected_and_counted():
    r = rx()
    d = encode_message(KEY, MID, 1, 4, 0, H)
    assert r.accept(d).sender == 1
    with pytest.raises(ReplayedMessage):
        r.accept(d)
    assert r.counters.rejected_replay == 1 and r.counters.rejected == 1
    r.accept(encode_message(KEY, MID, 1, 4, 1, H))  # another round is a new message


def test_stale_rejected():
    r = rx()
    r.accept(encode_message(KEY, MID, 0, 100, 0, H))
    with pytest.raises(StaleMessage):
        r.accept(encode_message(KEY, MID, 1, 90, 0, H))
    assert r.counters.rejected_stale == 1


@pytest.mark.parametrize("cut", [0, 5, 17, 100, 200])
def test_truncated_rejected(cut):
    r = rx()
    d = encode_message(KEY, MID, 1, 0, 0, H)
    with pytest.raises(TruncatedMessage):
        r.accept(d[:cut])
    assert r.counters.rejected_decode == 1


def test_bad_magic_length_mission():
    r = rx()
    d = encode_message(KEY, MID, 1, 0, 0, H)
    with pytest.raises(BadMagic):
        r.accept(b"XXXX" + d[4:])
    with pytest.raises(BadLength):
        r.accept(d + b"\x00")
    with pytest.raises(WrongMission):
        r.accept(encode_message(KEY, MID ^ 1, 1, 0, 0, H))
    with pytest.raises(BadLength):
        MeshReceiver(KEY, MID, 32).accept(d)
    assert r.counters.rejected == 3


def _radio(comm="rc", loss=0.0, lockstep=True):
    p = WorldParams(num_uavs=3, num_nodes=2, comm=comm)
    return p, RadioCore(p, 1234, MeshSettings(extra_loss=loss), 2, lockstep=lockstep, keys=LK, mission_id=MID)


POS = np.asarray([[0.0, 0.0, -20.0], [10.0, 0.0, -20.0], [0.0, 60.0, -20.0]])  # 0-1 close, 2 far


def test_radio_lockstep_delivers_by_snr_and_marks_rounds():
    p, r = _radio()
    r.set_step_positions(7, POS)
    snr = link_snr_db(POS[None], np.asarray([1234]), np.asarray([7]), p.channel)[0]
    out = []
    for s in range(3):
        out += r.submit(s, encode_message(LK.up[s], MID, s, 7, 0, H), 0.0)
        if s < 2:
            assert out == []  # the round waits for every live sender
    fwd = [(o.receiver, o.data[9:11]) for o in out if o.data is not None]
    markers = [o.receiver for o in out if o.data is None]
    assert markers == [0, 1, 2]
    for rec in iter_deliveries(r.log):
        ok = snr[rec["sender"], rec["receiver"]] >= p.channel.tau_db
        assert (rec["outcome"] == "delivered") == ok
    assert (1, (0).to_bytes(2, "big")) in fwd and (0, (1).to_bytes(2, "big")) in fwd
    assert not any(rcv == 2 or s == (2).to_bytes(2, "big") for rcv, s in fwd)
    assert r.counters.delivered + r.counters.dropped_snr == 6 and r.counters.sent == 3


def test_radio_uc_forwards_all_and_kill_closes_round():
    _, r = _radio("uc")
    r.set_step_positions(0, POS)
    r.submit(0, encode_message(LK.up[0], MID, 0, 0, 0, H), 0.0)
    out = r.submit(1, encode_message(LK.up[1], MID, 1, 0, 0, H), 0.0)
    assert out == []
    out = r.kill(2)  # agent 2 died: the round closes without it
    assert sorted(o.receiver for o in out if o.data is not None) == [0, 1]
    assert r.counters.delivered == 2


def test_radio_extra_loss_is_deterministic_and_counted():
    outs = []
    for _ in range(2):
        _, r = _radio("uc", loss=0.5)
        for k in range(20):
            r.set_step_positions(k, POS)
            for s in range(3):
                r.submit(s, encode_message(LK.up[s], MID, s, k, 0, H), 0.0)
        outs.append([x["outcome"] for x in iter_deliveries(r.log)])
        assert 0 < r.counters.dropped_loss < 120 and r.counters.dropped_loss + r.counters.delivered == 120
    assert outs[0] == outs[1]


def test_radio_guard_and_late():
    _, r = _radio("uc")
    r.set_step_positions(0, POS)
    r.submit(0, encode_message(LK.up[0], MID, 0, 0, 0, H), 0.0)
    assert r.poll(0.5) == []
    out = r.poll(10.0)  # wall guard: closes with the one message it has
    assert r.guard_expiries == 1 and len([o for o in out if o.data is not None]) == 2
    r.submit(1, encode_message(LK.up[1], MID, 1, 0, 0, H), 11.0)  # after the close: late
    assert r.counters.late == 2


def test_radio_unknown_source_rejected():
    _, r = _radio()
    r.set_step_positions(0, POS)
    assert r.submit(None, encode_message(LK.up[0], MID, 0, 0, 0, H), 0.0) == []
    assert r.submit(0, b"garbage", 0.0) == []
    assert r.counters.rejected == 2 and r.unknown_source == 1


def test_radio_extra_loss_draw_matches_the_scalar_hash():
    """The vectorised per-receiver draw is the scalar counter-based draw of (key, step, round, sender, receiver)."""
    from uavlink.world import rng

    _, r = _radio("uc", loss=0.5)
    r.set_step_positions(3, POS)
    r.submit(1, encode_message(LK.up[1], MID, 1, 3, 0, H), 0.0)
    for rec in iter_deliveries(r.log):
        h = rng.hash_keys(1234, rng.STREAM_EXTRA_LOSS, 3, 0, 1, rec["receiver"])
        lost = float(rng.uniform(np.asarray(h, np.int64))) < 0.5
        assert rec["outcome"] == ("dropped_loss" if lost else "delivered")


def test_radio_stops_waiting_for_an_agent_that_went_silent_and_waits_again_when_it_speaks():
    _, r = _radio("uc")
    assert r.settings.drop_after_guards == 3
    t = 0.0
    for k in range(3):  # agent 2 is dead: three rounds close on the guard
        r.set_step_positions(k, POS)
        for s in (0, 1):
            assert r.submit(s, encode_message(LK.up[s], MID, s, k, 0, H), t) == []
        t += 10.0
        assert r.poll(t)
    assert r.guard_expiries == 3 and r.silent == {2} and r.dropped_silent == 1
    r.set_step_positions(3, POS)  # now a round closes on the two live senders alone
    r.submit(0, encode_message(LK.up[0], MID, 0, 3, 0, H), t)
    out = r.submit(1, encode_message(LK.up[1], MID, 1, 3, 0, H), t)
    assert sorted(o.receiver for o in out if o.data is None) == [0, 1, 2] and r.guard_expiries == 3
    r.set_step_positions(4, POS)  # agent 2 is back: the next round waits for it again
    r.submit(2, encode_message(LK.up[2], MID, 2, 4, 0, H), t)
    assert r.silent == set()
    r.set_step_positions(5, POS)
    r.submit(0, encode_message(LK.up[0], MID, 0, 5, 0, H), t)
    assert r.submit(1, encode_message(LK.up[1], MID, 1, 5, 0, H), t) == []


def test_radio_drop_after_guards_zero_waits_for_ever():
    import dataclasses

    _, r = _radio("uc")
    r.settings = dataclasses.replace(r.settings, drop_after_guards=0)
    t = 0.0
    for k in range(5):
        r.set_step_positions(k, POS)
        for s in (0, 1):
            r.submit(s, encode_message(LK.up[s], MID, s, k, 0, H), t)
        t += 10.0
        r.poll(t)
    assert r.guard_expiries == 5 and r.silent == set()
