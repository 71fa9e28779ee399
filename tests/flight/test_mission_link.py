"""The mission's [link] section: keys, per-direction overrides, errors that name the key, the writer's
round trip, and what the vehicles' sim configuration gets from it."""

import pytest

from autopilot_sim.link_faults import LinkFaults
from uavlink.flight.mission.model import LinkSettings, MissionError, mission_from_dict
from uavlink.flight.mission.writer import dumps, mission_data

BASE = {"name": "t", "num_uavs": 3, "num_nodes": 6, "checkpoint": "actor.pt", "seed": 4}


def test_one_loss_each_way_with_a_per_direction_override():
    m = mission_from_dict({**BASE, "link": {"loss": 0.2, "loss_down": 0.5, "latency_ms": 100, "jitter_ms": 30}})
    f = m.link.faults(m.seed)
    assert (f.loss_up, f.loss_down, f.latency_ms, f.jitter_ms, f.seed) == (0.2, 0.5, 100.0, 30.0, 4)
    assert f.active
    assert not LinkSettings().faults(0).active  # no [link]: a perfect link


def test_link_seed_defaults_to_the_mission_seed_and_can_be_set():
    assert mission_from_dict({**BASE, "link": {"loss": 0.1}}).link.faults(4).seed == 4
    assert mission_from_dict({**BASE, "link": {"loss": 0.1, "seed": 9}}).link.faults(4).seed == 9


@pytest.mark.parametrize(
    "link, key",
    [
        ({"loss": 1.2}, "link.loss"),
        ({"loss_up": -0.1}, "link.loss_up"),
        ({"latency_ms": "100"}, "link.latency_ms"),
        ({"jitter_ms": -5}, "link.jitter_ms"),
        ({"duplicate": 2}, "link.duplicate"),
        ({"seed": 1.5}, "link.seed"),
        ({"lose": 0.2}, "link.lose"),
        ("lossy", "link"),
    ],
)
def test_bad_link_keys_are_named(link, key):
    with pytest.raises(MissionError) as e:
        mission_from_dict({**BASE, "link": link})
    assert e.value.key == key


def test_the_writer_round_trips_the_link_section():
    import tomllib

    m = mission_from_dict({**BASE, "link": {"loss": 0.2, "loss_up": 0.1, "latency_ms": 100.0, "reorder": 0.01}})
    d = mission_data(m)
    assert d["link"] == {"loss": 0.2, "loss_up": 0.1, "latency_ms": 100.0, "reorder": 0.01}
    assert mission_from_dict(tomllib.loads(dumps(d))).link == m.link
    assert "link" not in mission_data(mission_from_dict(BASE))


def test_set_link_loss_events_need_a_vehicle_and_a_fraction():
    ev = {"t_s": 1.0, "action": "set_link_loss", "uav": 2, "p": 1.0}
    m = mission_from_dict({**BASE, "duration_s": 5.0, "events": [ev]})
    assert [(e.action, e.uav, e.p) for e in m.events] == [("set_link_loss", 2, 1.0)]
    with pytest.raises(MissionError) as e:
        mission_from_dict({**BASE, "events": [{"t_s": 1.0, "action": "set_link_loss", "p": 1.0}]})
    assert e.value.key == "events[0].uav"


def test_the_sim_configuration_gets_the_link_faults(tmp_path):
    from uavlink.flight.host.sim_setup import sim_config
    from uavlink.flight.protocol.ports import port_layout

    m = mission_from_dict({**BASE, "link": {"loss": 0.2, "latency_ms": 100.0}})
    cfg = sim_config(m, tmp_path, True, 1.0, port_layout(31000), None, "127.0.0.1", None)
    assert cfg.link == LinkFaults(loss_up=0.2, loss_down=0.2, latency_ms=100.0, seed=4)
    clean = sim_config(mission_from_dict(BASE), tmp_path, True, 1.0, port_layout(31000), None, "127.0.0.1", None)
    assert clean.link is None
