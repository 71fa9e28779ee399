"""The pieces every flight process shares: the port layout, the replay window, the fate counters, the
typed control messages and the run plan. Pure logic: no sockets, no processes."""

import random

import numpy as np
import pytest

from uavlink.flight.protocol import auth
from uavlink.flight.protocol.control import (
    ControlCounters,
    ControlReceiver,
    ControlSender,
    End,
    Eor,
    Kill,
    Tick,
    encode_tick,
)
from uavlink.flight.protocol.mesh import MeshCounters
from uavlink.flight.protocol.plan import AGENT_MODULE, AgentsPlan, HostPlan, PlanError, ProcessPlan, RunPlan, read_plan
from uavlink.flight.protocol.ports import PORT_BASE_MAX, check_port_base, port_layout

MID = 0x0BADCAFE
KEYS = tuple(bytes([i + 1]) * 32 for i in range(3))


def test_the_port_layout_is_px4_sitl_by_default_and_moves_as_one():
    d = port_layout()
    assert (d.vehicle_out(0), d.vehicle_in(0), d.host, d.agent_mesh(0)) == (14540, 14580, 15000, 15100)
    p = port_layout(30000)
    assert (p.vehicle_out(3), p.vehicle_in(3), p.host, p.agent_mesh(3)) == (30003, 31003, 32000, 32103)
    assert p.highest(50) == 32149
    assert check_port_base(PORT_BASE_MAX) is None and port_layout(PORT_BASE_MAX).highest(300) <= 65535
    assert "--port-base" in check_port_base(PORT_BASE_MAX + 1) and "--port-base" in check_port_base(1023)


class _NeverForgets:
    """The replay window's rules with unbounded memory: what pruning must never change."""

    def __init__(self, span, follow_newest):
        self.span, self.follow, self.newest, self.seen = span, follow_newest, -1, set()

    def admit(self, ident, pos, ref):
        at = max(self.newest, ref) if self.follow else ref
        if pos < at - self.span:
            return auth.FATE_STALE
        if ident in self.seen:
            return auth.FATE_REPLAY
        self.seen.add(ident)
        self.newest = max(self.newest, pos)
        return None


@pytest.mark.parametrize("follow_newest", [True, False])
def test_forgetting_old_identifiers_never_changes_an_answer(follow_newest):
    rng = random.Random(3)
    w, ref_w = auth.ReplayWindow(5, 8, follow_newest=follow_newest), _NeverForgets(5, follow_newest)
    current = 0
    for _ in range(3000):
        current += rng.random() < 0.2  # the caller's reference (a current step) never falls
        pos = max(0, current + rng.randint(-9, 2))
        ident = (rng.randrange(3), pos)
        assert w.admit(ident, pos, current) == ref_w.admit(ident, pos, current)
    assert len(w._seen) < 40  # and memory stayed bounded


def test_one_fate_map_counts_the_mesh_and_the_control_plane():
    m, c = MeshCounters(), ControlCounters()
    for fate in (auth.FATE_AUTH, auth.FATE_MISSION, auth.FATE_STALE):
        auth.count_rejection(m, fate)
    auth.count_rejection(c, auth.FATE_AUTH)
    auth.count_rejection(c, auth.FATE_REPLAY)
    assert (m.rejected, m.rejected_auth, m.rejected_mission, m.rejected_stale) == (3, 1, 1, 1)
    assert c.as_dict()["rejected"] == 2 and (c.rejected_auth, c.rejected_replay) == (1, 1)
    total = MeshCounters()
    total.add(m)
    total.add(m)
    assert total.rejected == 6
    with pytest.raises(TypeError):
        total.add(c)


def test_typed_messages_travel_as_themselves():
    tx, rx = ControlSender(KEYS, MID), ControlReceiver(KEYS[1], MID, 1)
    tick = Tick(
        5000,
        50,
        "mission",
        3,
        20.0,
        node_idx=[4, 9],
        node_pos=[[1.0, 2.0], [3.0, 4.0]],
        node_vel=[[0.5, 0.0], [0.0, -0.5]],
        uav_idx=[0],
        uav_pos=[[7.0, 8.0]],
        uav_vel=[[0.1, 0.2]],
    )
    got = rx.receive(tx.seal(1, tick))
    assert isinstance(got, Tick) and (got.t_ms, got.period, got.phase, got.step) == (5000, 50, "mission", 3)
    for name in ("node_idx", "node_pos", "node_vel", "uav_idx", "uav_pos", "uav_vel"):
        a, b = getattr(got, name), getattr(tick, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    # the typed tick and its JSON form make the same binary body
    assert encode_tick(tick.to_dict()) == tick.encode()
    start = rx.receive(tx.seal(1, Tick(100, 1, "startup", -1, 20.0, start_xy=(1.25, 2.5))))
    assert start.start_xy == (1.25, 2.5) and start.node_idx.size == 0
    assert rx.receive(tx.seal(1, Eor(7, 1))) == Eor(7, 1)
    assert rx.receive(tx.seal(1, Kill())) == Kill()
    assert rx.receive(tx.seal(1, End(False))) == End(False)
    assert rx.counters.accepted == 5 and rx.counters.rejected == 0
    with pytest.raises(ValueError):
        Tick(0, phase="cruise")


def test_the_run_plan_round_trips_through_run_json(tmp_path):
    plan = RunPlan(
        str(tmp_path / "mission.toml"),
        str(tmp_path),
        "both",
        True,
        1.0,
        31000,
        host=HostPlan(),
        agents=AgentsPlan(batch=False),
        processes=(ProcessPlan("agent 0,1", AGENT_MODULE, (0, 1), "logs/a.log"),),
    )
    (tmp_path / "run.json").write_text(__import__("json").dumps({"mission": {}, "plan": plan.to_dict()}))
    assert read_plan(tmp_path / "run.json") == plan
    assert plan.argv(plan.processes[0], tmp_path / "run.json")[-4:] == [
        "--plan",
        str(tmp_path / "run.json"),
        "--uav",
        "0,1",
    ]
    (tmp_path / "old.json").write_text("{}")
    with pytest.raises(PlanError, match="no readable run plan"):
        read_plan(tmp_path / "old.json")
