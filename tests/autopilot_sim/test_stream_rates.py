"""Stream rates: PX4's defaults, a configured (mission / --stream-rate) rate, and a client's
SET_MESSAGE_INTERVAL on top of it, counted in sim time on an in-memory link (no wall clock)."""

import pytest
from apsim_helpers import Link
from pymavlink.dialects.v20 import common as M

from autopilot_sim.cli import build_parser, config_from_args
from autopilot_sim.params import PX4_STREAM_RATES_HZ, VehicleConfig
from autopilot_sim.vehicle import Vehicle

SET_INTERVAL = M.MAV_CMD_SET_MESSAGE_INTERVAL


def counts(link, t0, t1):
    """Messages of each type the client received with sim time in [t0, t1)."""
    out = {}
    for t, m in link.inbox:
        if t0 - 1e-9 <= t < t1 - 1e-9:
            out[m.get_type()] = out.get(m.get_type(), 0) + 1
    return out


def assert_rate(c, name, hz, seconds):
    got = c.get(name, 0)
    assert abs(got - hz * seconds) <= 1, f"{name}: {got} messages in {seconds} s sim, expected {hz} Hz"


@pytest.mark.parametrize("index", [0, 5])
def test_default_rates_are_px4s(index):
    link = Link(Vehicle(index))
    link.run(12.0)
    c = counts(link, 2.0, 12.0)
    for name, hz in PX4_STREAM_RATES_HZ.items():
        assert_rate(c, name, hz, 10.0)


def test_vehicles_send_everything_at_t0_then_spread_their_phases():
    links = [Link(Vehicle(i)) for i in range(4)]
    for ln in links:
        assert {"HEARTBEAT", "ATTITUDE", "HOME_POSITION"} <= set(counts(ln, 0.0, 0.005))
        ln.run(1.5)
    second = [[t for t, m in ln.inbox if m.get_type() == "SYSTEM_TIME"][1] for ln in links]
    assert second[0] == pytest.approx(1.0)
    assert len({round(t, 2) for t in second}) == 4, second  # not all in the same tick
    for ln in links:  # HEARTBEAT stays on whole sim seconds
        assert [t for t, m in ln.inbox if m.get_type() == "HEARTBEAT"] == pytest.approx([0.0, 1.0])


def test_configured_rates_replace_the_defaults():
    cfg = VehicleConfig(stream_rates_hz={"LOCAL_POSITION_NED": 10, "ATTITUDE": 0, "SYS_STATUS": 2})
    link = Link(Vehicle(3, cfg))
    link.run(11.0)
    c = counts(link, 1.0, 11.0)
    assert_rate(c, "LOCAL_POSITION_NED", 10, 10.0)
    assert_rate(c, "SYS_STATUS", 2, 10.0)
    assert link.of_type("ATTITUDE") == []  # 0 Hz: off from boot
    assert_rate(c, "GLOBAL_POSITION_INT", 50, 10.0)  # the others keep PX4's rate
    assert_rate(c, "HEARTBEAT", 1, 10.0)


def test_client_interval_wins_and_zero_restores_the_configured_rate():
    """The flight agent's startup requests (uavlink.flight.agent.agent.STREAM_RATES_HZ) on a vehicle booted with a
    mission's stream_rates: the agent's requests win for the messages it names; the rest keep the mission's
    rate; interval 0 goes back to the mission's rate, not PX4's."""
    from uavlink.flight.agent.agent import STREAM_RATES_HZ

    mission_rates = {"LOCAL_POSITION_NED": 10, "SYS_STATUS": 2, "ATTITUDE": 20}
    link = Link(Vehicle(1, VehicleConfig(stream_rates_hz=mission_rates)))
    link.run(1.0)
    for msg_id, hz in STREAM_RATES_HZ:
        ack = link.command(SET_INTERVAL, msg_id, -1.0 if hz is None else 1e6 / hz)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    t0 = link.t + 0.5
    link.run(10.5)
    c = counts(link, t0, t0 + 10.0)
    agent = {mid: hz for mid, hz in STREAM_RATES_HZ}
    assert_rate(c, "LOCAL_POSITION_NED", agent[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED], 10.0)  # agent: 50 Hz
    assert c.get("ATTITUDE", 0) == 0  # the agent turned it off
    assert_rate(c, "SYS_STATUS", 2, 10.0)  # not asked by the agent: the mission's rate
    ack = link.command(SET_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    t0 = link.t + 0.5
    link.run(10.5)
    assert_rate(counts(link, t0, t0 + 10.0), "LOCAL_POSITION_NED", 10, 10.0)


def test_cli_stream_rate_option():
    cfg = config_from_args(
        build_parser().parse_args(["--count", "2", "--stream-rate", "ATTITUDE=5", "--stream-rate", "GPS_RAW_INT=0"])
    )
    assert cfg.vehicle.stream_rates_hz == (("ATTITUDE", 5.0), ("GPS_RAW_INT", 0.0))
    assert config_from_args(build_parser().parse_args(["--count", "1"])).vehicle.stream_rates_hz == ()


@pytest.mark.parametrize(
    "arg,says",
    [
        ("ATTITUDE", "NAME=HZ"),
        ("ATTITUDE=fast", "must be a number"),
        ("NOPE=3", "unknown stream 'NOPE'"),
        ("HEARTBEAT=2", "fixed at 1 Hz"),
        ("ATTITUDE=1001", "0 < hz <= 1000"),
        ("ATTITUDE=-1", "0 < hz <= 1000"),
    ],
)
def test_cli_stream_rate_errors(arg, says, capsys):
    with pytest.raises(SystemExit) as ei:
        build_parser().parse_args(["--count", "1", "--stream-rate", arg])
    assert ei.value.code == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err


@pytest.mark.parametrize(
    "rates,named",
    [
        ({"FOO": 1}, "unknown stream"),
        ({"HEARTBEAT": 1}, "HEARTBEAT"),
        ({"ATTITUDE": 1e4}, "stream_rates_hz.ATTITUDE"),
        ({"ATTITUDE": float("nan")}, "stream_rates_hz.ATTITUDE"),
        ([("ATTITUDE", 1), ("ATTITUDE", 2)], "given twice"),
    ],
)
def test_vehicle_config_validates_stream_rates(rates, named):
    with pytest.raises(ValueError, match=named):
        VehicleConfig(stream_rates_hz=rates)


def test_lockstep_keeps_every_vehicle_on_one_phase(port_base):
    """Lockstep runs keep the timing the flight traces were recorded with (see streams.py, "Phases")."""
    from autopilot_sim import AutopilotSim, SimConfig

    listen, remote = port_base
    links = [Link(Vehicle(i, spread_stream_phases=False)) for i in range(4)]
    for ln in links:
        ln.run(1.5)
    assert [[t for t, m in ln.inbox if m.get_type() == "SYSTEM_TIME"] for ln in links] == [[0.0, 1.0]] * 4
    for lockstep, spread in ((True, False), (False, True)):
        sim = AutopilotSim(SimConfig(count=3, lockstep=lockstep, listen_base_port=listen, remote_base_port=remote))
        sim.open()
        try:
            assert [v.streams._phase > 0 for v in sim.vehicles] == [False, spread, spread]
        finally:
            sim.stop()
