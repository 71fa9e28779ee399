"""`uavlink fuzz`: a tiny version of the hostile-input run in the default tests (the full
100,000-frame run is `uavlink fuzz`, or `pytest -m fuzz`), and its inputs checked alone."""

import os
import random

import numpy as np
import pytest

from autopilot_sim import Vehicle
from uavlink.flight.mission.model import MISSIONS_DIR
from uavlink.flight.protocol.control import CONTROL_MAGIC, ControlAuthError, ControlReceiver
from uavlink.flight.protocol.mesh import MeshAuthError, MeshReceiver, encode_message
from uavlink.flight.tools.fuzz import FuzzConfig, format_table, run_fuzz
from uavlink.flight.tools.fuzz_inputs import REJECT_COUNTERS, corrupt_tag, forged_control, garbage, vehicle_frames

_BASE = 47000 + (os.getpid() % 20) * 300


def test_every_vehicle_frame_is_dropped_and_counted_as_predicted():
    f = vehicle_frames(3000, 3, seed=5)
    assert len(f.datagrams) == 3000 and set(f.per_kind) >= {"bit flip", "foreign target", "own sysid echo"}
    fresh = [Vehicle(i) for i in range(3)]
    want = {c: 0 for c in REJECT_COUNTERS}
    for i, _kind, data, delta in f.datagrams:
        assert not fresh[i].receive_bytes(data, 0.0)
        assert sum(delta.values()) >= 1
        for c, n in delta.items():
            want[c] += n
    got = {c: sum(v.counters.as_dict()[c] for v in fresh) for c in REJECT_COUNTERS}
    assert got == want
    assert all(
        not v.armed
        and v.counters.commands == 0
        and v.counters.setpoints_accepted == 0
        and not v.take_output()
        and not v.heard_client
        for v in fresh
    )


def test_mesh_inputs_are_what_they_say():
    r = random.Random(1)
    key = bytes(range(32))
    rx = MeshReceiver(key, 7, 4)
    genuine = encode_message(key, 7, 1, 3, 0, np.ones(4, np.float32))
    with pytest.raises(MeshAuthError):
        rx.accept(corrupt_tag(r, genuine))
    assert all(garbage(r)[:4] != CONTROL_MAGIC for _ in range(500))
    ctl = ControlReceiver(key, 7, 0)
    for _ in range(20):
        how, data = forged_control(r, 7, 0)
        if how == "sealed":
            with pytest.raises(ControlAuthError):
                ctl.accept(data)
        else:
            assert data.startswith(b"{")


@pytest.mark.slow
def test_tiny_fuzz_flight_counts_everything_and_changes_nothing(tmp_path):
    # 12 s of mission: the inputs take about 0.4 s to send, but under load (pytest-xdist's other worker) the
    # capture thread notes the mission phase late; a 6 s lockstep mission then ended after 1,400 of the 3,000.
    cfg = FuzzConfig(
        mission=str(MISSIONS_DIR / "relay_3x6.toml"),
        duration_s=12.0,
        vehicle_frames=3000,
        mesh_datagrams=450,
        out=str(tmp_path),
        port_base=_BASE,
    )
    r = run_fuzz(cfg)
    table = format_table(r)
    assert r["ok"], table
    assert r["vehicle_frames_sent"] == 3000 and r["mesh_datagrams_sent"] == 450
    assert r["flights"]["decisions_equal"] == r["flights"]["decisions"] > 0
    assert "fuzz: PASS" in table


@pytest.mark.fuzz
def test_full_fuzz(tmp_path):
    r = run_fuzz(FuzzConfig(out=str(tmp_path), port_base=_BASE + 100))
    assert r["ok"], format_table(r)
