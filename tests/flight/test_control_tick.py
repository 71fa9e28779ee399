"""The binary tick of the control channel: the agent gets exactly the inputs a JSON tick
gave it, and a malformed binary tick is a counted decode error, never a crash."""

import json

import numpy as np
import pytest

from uavlink.flight.protocol.auth import tag as _tag
from uavlink.flight.protocol.control import (
    HEADER,
    TAG_SIZE,
    VERSION_TICK,
    ControlDecodeError,
    ControlReceiver,
    ControlSender,
    decode_tick,
    encode_tick,
)

MID = 0x1234ABCD
KEYS = tuple(bytes([i]) * 32 for i in range(4))


def _mission_tick(rng, n=7, u=3):
    idx = np.sort(rng.choice(600, n, replace=False))
    uidx = np.sort(rng.choice(254, u, replace=False))
    return {
        "type": "tick",
        "t_ms": 123400,
        "period": 1234,
        "phase": "mission",
        "step": 57,
        "alt_m": 20.0,
        "node_idx": idx.tolist(),
        "node_pos": (rng.uniform(0, 713, (n, 2))).tolist(),
        "node_vel": rng.normal(size=(n, 2)).tolist(),
        "uav_idx": uidx.tolist(),
        "uav_pos": rng.uniform(0, 713, (u, 2)).tolist(),
        "uav_vel": rng.normal(size=(u, 2)).tolist(),
    }


def _as_agent_reads(obj):
    """What the agent builds from a tick (agent._control_step): int64 indices, float32 [k, 2] states."""
    n, u = len(obj.get("node_idx", [])), len(obj.get("uav_idx", []))
    return (
        np.asarray(obj.get("node_idx", []), np.int64),
        np.asarray(obj.get("node_pos", []), np.float32).reshape(n, 2),
        np.asarray(obj.get("node_vel", []), np.float32).reshape(n, 2),
        np.asarray(obj.get("uav_idx", []), np.int64),
        np.asarray(obj.get("uav_pos", []), np.float32).reshape(u, 2),
        np.asarray(obj.get("uav_vel", []), np.float32).reshape(u, 2),
    )


@pytest.mark.parametrize("n,u", [(7, 3), (0, 0), (508, 253)])
def test_a_binary_tick_gives_the_agent_what_the_json_tick_gave(n, u):
    rng = np.random.default_rng(n)
    obj = _mission_tick(rng, n, u)
    tx, rx = ControlSender(KEYS, MID), ControlReceiver(KEYS[2], MID, 2)
    data = tx.seal(2, obj)
    assert data[4] == VERSION_TICK
    got = rx.accept(data)
    via_json = json.loads(json.dumps(obj))
    for a, b in zip(_as_agent_reads(got), _as_agent_reads(via_json)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    for k in ("t_ms", "period", "phase", "step", "alt_m"):
        assert got[k] == obj[k]
    assert len(data) < len(json.dumps(obj)) + HEADER.size + TAG_SIZE  # and it is smaller


def test_startup_and_done_ticks_and_other_messages():
    start = {
        "type": "tick",
        "t_ms": 100,
        "period": 1,
        "phase": "startup",
        "step": -1,
        "alt_m": 20.0,
        "start_xy": [12.345678901234, 98.7],
    }
    got = decode_tick(encode_tick(start))
    assert got["start_xy"] == start["start_xy"] and got["phase"] == "startup" and "node_idx" not in got
    done = {"type": "tick", "t_ms": 200, "period": 2, "phase": "done", "step": 200, "alt_m": 20.0}
    assert decode_tick(encode_tick(done))["phase"] == "done"
    # not a tick, or a tick with a key the binary form does not carry: JSON, as before
    assert encode_tick({"type": "eor", "step": 1, "round": 0}) is None
    assert encode_tick({**done, "extra": 1}) is None
    tx, rx = ControlSender(KEYS, MID), ControlReceiver(KEYS[1], MID, 1)
    assert rx.accept(tx.seal(1, {**done, "extra": 1}))["extra"] == 1


@pytest.mark.parametrize("cut", [1, 5, 18, 40])
def test_a_malformed_binary_tick_is_a_counted_decode_error(cut):
    """Correctly tagged (so it passes authentication) but with a body of the wrong length or phase."""
    rng = np.random.default_rng(1)
    body = encode_tick(_mission_tick(rng))[:-cut]
    rx = ControlReceiver(KEYS[0], MID, 0)
    data = HEADER.pack(b"UVLC", VERSION_TICK, MID, 0, 1) + body
    with pytest.raises(ControlDecodeError):
        rx.accept(data + _tag(KEYS[0], data))
    bad_phase = bytearray(encode_tick(_mission_tick(rng)))
    bad_phase[24] = 9
    data = HEADER.pack(b"UVLC", VERSION_TICK, MID, 0, 2) + bytes(bad_phase)
    with pytest.raises(ControlDecodeError):
        rx.accept(data + _tag(KEYS[0], data))
    assert rx.counters.rejected_decode == 2 and rx.counters.accepted == 0
