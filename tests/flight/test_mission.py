"""The mission schema: every shipped mission loads; every bad key is named in the error."""

import copy

import pytest
import tomllib

from uavlink.flight.launch.launch import launch
from uavlink.flight.mission.model import MISSIONS_DIR, MissionError, load_mission, mission_from_dict, shipped_missions

BASE = {"name": "t", "num_uavs": 3, "num_nodes": 6, "checkpoint": "actor.pt"}


@pytest.mark.parametrize("path", shipped_missions(), ids=lambda p: p.stem)
def test_shipped_missions_load(path):
    m = load_mission(path)
    assert m.name == path.stem
    assert m.world.num_uavs == m.num_uavs and m.steps == round(m.duration_s / 0.1)
    # every shipped mission flies the committed exported actor, wherever it is run from
    assert m.checkpoint_path().resolve() == (MISSIONS_DIR.parent / "results" / "ours_5x10_rc_po_actor.pt").resolve()


def test_required_missions_are_shipped():
    names = {p.stem for p in shipped_missions()}
    assert {"relay_3x6", "relay_5x10", "relay_5x10_uc_fo", "agent_failure", "radio_blackout"} <= names
    af = load_mission(next(p for p in shipped_missions() if p.stem == "agent_failure"))
    assert [(e.action, e.t_s) for e in af.events] == [("kill_agent", 8.0)]
    rb = load_mission(next(p for p in shipped_missions() if p.stem == "radio_blackout"))
    assert [(e.action, e.p) for e in rb.events] == [("set_extra_loss", 1.0), ("set_extra_loss", 0.0)]
    assert rb.events[1].t_s - rb.events[0].t_s == 5.0


def _with(path, value):
    d = copy.deepcopy(BASE)
    cur = d
    keys = path.split(".")
    for k in keys[:-1]:
        if k.startswith("events["):
            cur = cur.setdefault("events", [{}])[0]
        else:
            cur = cur.setdefault(k, {})
    cur[keys[-1]] = value
    return d


BAD = [
    ("num_uavs", 0, "num_uavs"),
    ("num_uavs", 2.5, "num_uavs"),
    ("comm", "wifi", "comm"),
    ("obs", "xx", "obs"),
    ("seed", -1, "seed"),
    ("altitude_m", "high", "altitude_m"),
    ("duration_s", 1e9, "duration_s"),
    ("bogus", 1, "bogus"),
    ("channel.tau_db", "ten", "channel.tau_db"),
    ("channel.n_ci", -2.0, "channel.n_ci"),
    ("channel.nope", 1.0, "channel.nope"),
    ("mesh.extra_loss", 1.5, "mesh.extra_loss"),
    ("mesh.lossy", 0.1, "mesh.lossy"),
    ("vehicle.tau_v_s", 0.0, "vehicle.tau_v_s"),
    ("vehicle.flavour", "ardupilot", "vehicle.flavour"),
    ("vehicle.wings", 2, "vehicle.wings"),
    ("world.coverage_radius_m", -1.0, "world.coverage_radius_m"),
    ("world.num_uavs", 3, "world.num_uavs"),
    ("stream_rates", 10, "stream_rates"),
    ("stream_rates.ATTITUDE_QUATERNION", 10, "stream_rates.ATTITUDE_QUATERNION"),
    ("stream_rates.HEARTBEAT", 2, "stream_rates.HEARTBEAT"),
    ("stream_rates.ATTITUDE", -1, "stream_rates.ATTITUDE"),
    ("stream_rates.ATTITUDE", 1000.5, "stream_rates.ATTITUDE"),
    ("stream_rates.ATTITUDE", "fast", "stream_rates.ATTITUDE"),
    ("stream_rates.ATTITUDE", True, "stream_rates.ATTITUDE"),
]


@pytest.mark.parametrize("key,value,named", BAD, ids=[b[0] + "=" + repr(b[1]) for b in BAD])
def test_bad_key_is_named(key, value, named):
    with pytest.raises(MissionError) as ei:
        mission_from_dict(_with(key, value))
    assert ei.value.key == named
    assert f"'{named}'" in str(ei.value)


BAD_EVENTS = [
    ({"t_s": 1.0, "action": "explode"}, "events[0].action"),
    ({"t_s": 1.0, "action": "kill_agent"}, "events[0].uav"),
    ({"t_s": 1.0, "action": "kill_agent", "uav": 3}, "events[0].uav"),
    ({"t_s": 1.0, "action": "kill_agent", "uav": 0, "p": 0.5}, "events[0].p"),
    ({"t_s": -1.0, "action": "set_extra_loss", "p": 0.5}, "events[0].t_s"),
    ({"t_s": 99.0, "action": "set_extra_loss", "p": 0.5}, "events[0].t_s"),
    ({"t_s": 1.0, "action": "set_extra_loss", "p": 2.0}, "events[0].p"),
    ({"t_s": 1.0, "action": "move_nodes", "nodes": [0], "to_xy_m": [[1.0, 200.0]]}, "events[0].to_xy_m[0]"),
    ({"t_s": 1.0, "action": "move_nodes", "nodes": [9], "to_xy_m": [[1.0, 2.0]]}, "events[0].nodes[0]"),
]


@pytest.mark.parametrize("event,named", BAD_EVENTS, ids=[b[1] + ":" + str(i) for i, b in enumerate(BAD_EVENTS)])
def test_bad_event_is_named(event, named):
    d = dict(BASE, events=[event])
    with pytest.raises(MissionError) as ei:
        mission_from_dict(d)
    assert ei.value.key == named


def test_missing_checkpoint_and_name():
    with pytest.raises(MissionError) as ei:
        mission_from_dict({"name": "x"})
    assert ei.value.key == "checkpoint"
    with pytest.raises(MissionError) as ei:
        mission_from_dict({"checkpoint": "a.pt"})
    assert ei.value.key == "name"


def test_good_overrides_apply(tmp_path):
    text = """
name = "x"
checkpoint = "a.pt"
comm = "uc"
[channel]
tau_db = 5.0
[world]
coverage_radius_m = 15.0
[mesh]
extra_loss = 0.25
[[events]]
t_s = 1.0
action = "move_nodes"
nodes = [0, 1]
to_xy_m = [[10.0, 10.0], [20.0, 30.0]]
"""
    f = tmp_path / "x.toml"
    f.write_text(text)
    m = load_mission(f)
    assert m.world.channel.tau_db == 5.0 and m.world.coverage_radius_m == 15.0 and m.world.comm == "uc"
    assert m.mesh.extra_loss == 0.25
    assert m.events[0].to_xy_m == ((10.0, 10.0), (20.0, 30.0))
    assert m.checkpoint_path() == tmp_path / "a.pt"
    assert tomllib.loads(text)["name"] == "x"


def test_toml_syntax_error(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("name = \n")
    with pytest.raises(MissionError):
        load_mission(f)


def test_launch_names_a_missing_checkpoint(tmp_path, capsys):
    text = (MISSIONS_DIR / "relay_5x10.toml").read_text().replace("ours_5x10_rc_po_actor.pt", "no_such_actor.pt")
    (tmp_path / "m.toml").write_text(text)
    assert launch(tmp_path / "m.toml", lockstep=True, out=tmp_path / "run") == 2
    err = capsys.readouterr().err
    assert "checkpoint not found" in err and str(tmp_path.parent / "results" / "no_such_actor.pt") in err
    assert "mission key 'checkpoint'" in err and not (tmp_path / "run").exists()


def test_stream_rates_reach_the_vehicles(tmp_path):
    """A mission's stream_rates become the simulated vehicles' boot rates (the host's sim config)."""
    from uavlink.flight.host.process import Host
    from uavlink.flight.protocol.ports import port_layout

    f = tmp_path / "m.toml"
    f.write_text(
        'name = "sr"\nnum_uavs = 2\nnum_nodes = 3\ncheckpoint = "a.pt"\n'
        "stream_rates = { LOCAL_POSITION_NED = 10, ATTITUDE = 0, SYS_STATUS = 2.5 }\n"
    )
    m = load_mission(f)
    assert m.stream_rates == {"LOCAL_POSITION_NED": 10.0, "ATTITUDE": 0.0, "SYS_STATUS": 2.5}
    assert m.to_dict()["stream_rates"] == m.stream_rates
    assert mission_from_dict(BASE).stream_rates == {}
    host = Host(m, tmp_path, lockstep=True, speedup=1.0, ports=port_layout(30000), master_key=bytes(32))
    assert dict(host.sim_config.vehicle.stream_rates_hz) == m.stream_rates
    msg = str(pytest.raises(MissionError, mission_from_dict, _with("stream_rates.ATTITUDE", -1)).value)
    assert "0 < hz <= 1000, or 0 to turn the stream off" in msg


@pytest.mark.parametrize("path", shipped_missions(), ids=lambda p: p.stem)
def test_a_mission_written_from_its_dataclass_loads_back_to_itself(path, tmp_path):
    """The launcher writes the run's mission.toml from the Mission (checkpoint resolved, duration set)."""
    from uavlink.flight.mission.writer import write_mission

    m = load_mission(path)
    m = m.replace(checkpoint=str(m.checkpoint_path()), duration_s=m.duration_s + 0.5)
    write_mission(m, tmp_path / "mission.toml")
    back = load_mission(tmp_path / "mission.toml")
    assert back == m.replace(source=str(tmp_path / "mission.toml"))
