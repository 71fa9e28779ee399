"""The agents' setpoint rules, with no socket: 'rebase' builds on the measured velocity, 'reference'
integrates its own reference and sends the feedforward; the mission keys that choose them; and the
comparison maths of ``uavlink fidelity``."""

import json

import numpy as np
import pytest

from uavlink.flight.agent.decision import Actor, AgentDecision, StepInputs
from uavlink.flight.mission.model import MissionError, load_mission, mission_from_dict
from uavlink.flight.tools.fidelity import flight_positions, position_rms_m
from uavlink.world.dynamics import velocity_setpoint
from uavlink.world.params import WorldParams

P = WorldParams()
F32 = np.float32


def decide(actor, vel, vref, pos=(50.0, 50.0)):
    inp = StepInputs(
        0,
        np.asarray(pos, F32),
        np.asarray(vel, F32),
        P.altitude_m,
        np.zeros(0, np.int64),
        np.zeros((0, 2), F32),
        np.zeros((0, 2), F32),
        vref_xy_m_s=None if vref is None else np.asarray(vref, F32),
    )
    d = AgentDecision(actor, P, 0, inp)
    for _ in range(actor.num_rounds):
        d.message()
        d.receive(
            np.zeros((1, P.num_uavs - 1, actor.message_dim), F32),
            np.zeros((1, P.num_uavs - 1), bool),
            np.zeros((1, P.num_uavs - 1, 2), F32),
        )
    return inp, d.finish(force=np.asarray([[2.0, -1.0]], F32))


def test_rebase_rule_is_the_envs_setpoint_and_sends_no_feedforward(standin_actor):
    actor = Actor(standin_actor)
    _, d = decide(actor, (1.0, 0.5), None)
    want = velocity_setpoint(np.asarray([[1.0, 0.5]], F32), np.asarray([[2.0, -1.0]], F32), P)[0]
    assert np.array_equal(d.v_sp_xy_m_s, want) and d.accel_ned_m_s2 is None


def test_reference_rule_integrates_its_reference_and_sends_f_over_m(standin_actor):
    actor = Actor(standin_actor)
    _, d = decide(actor, (0.5, 0.5), (1.0, 0.5))  # the vehicle lags 0.5 m/s: within the bound, kept
    np.testing.assert_allclose(d.v_sp_xy_m_s, [1.0 + 0.2, 0.5 - 0.1], atol=1e-6)
    np.testing.assert_allclose(d.accel_ned_m_s2, [-1.0, 2.0, 0.0], atol=1e-5)  # NED: north = y, east = x
    _, d = decide(actor, (0.0, 0.0), (5.0, 0.0))  # 5 m/s apart: re-based on the measurement
    np.testing.assert_allclose(d.v_sp_xy_m_s, [0.2, -0.1], atol=1e-6)


def test_reference_rule_near_a_wall_cuts_the_setpoint_and_its_feedforward(standin_actor):
    actor = Actor(standin_actor)
    _, d = decide(actor, (5.0, 0.0), (5.0, 0.0), pos=(99.8, 50.0))
    assert d.v_sp_xy_m_s[0] == pytest.approx(2.0, abs=1e-4)  # stops at the wall within this step
    assert np.hypot(*d.accel_ned_m_s2[:2]) <= P.response_accel_max_m_s2 + 1e-4


def test_the_reference_is_a_recorded_input():
    inp = StepInputs(
        3,
        np.zeros(2, F32),
        np.zeros(2, F32),
        20.0,
        np.zeros(0, np.int64),
        np.zeros((0, 2), F32),
        np.zeros((0, 2), F32),
        vref_xy_m_s=np.asarray([1.5, -2.0], F32),
    )
    back = StepInputs.from_json(json.loads(json.dumps(inp.to_json())))
    assert back.vref_xy_m_s.tolist() == [1.5, -2.0]
    plain = StepInputs.from_json({k: v for k, v in inp.to_json().items() if k != "vref_xy_m_s"})
    assert plain.vref_xy_m_s is None and "vref_xy_m_s" not in plain.to_json()


def test_mission_keys_choose_profile_and_rule():
    base = {"name": "m", "checkpoint": "a.pt"}
    m = mission_from_dict(base)
    assert m.vehicle.vehicle_profile == "ideal" and m.agent.setpoint_rule == "auto" and m.setpoint_rule == "rebase"
    px4 = mission_from_dict({**base, "vehicle": {"vehicle_profile": "px4"}})
    assert px4.setpoint_rule == "reference"
    ardupilot = mission_from_dict({**base, "vehicle": {"vehicle_profile": "ardupilot"}})
    assert ardupilot.setpoint_rule == "reference"
    forced = mission_from_dict({**base, "vehicle": {"vehicle_profile": "px4"}, "agent": {"setpoint_rule": "rebase"}})
    assert forced.setpoint_rule == "rebase"
    with pytest.raises(MissionError, match="agent.setpoint_rule"):
        mission_from_dict({**base, "agent": {"setpoint_rule": "bogus"}})
    with pytest.raises(MissionError, match="vehicle.vehicle_profile"):
        mission_from_dict({**base, "vehicle": {"vehicle_profile": "bogus"}})
    with pytest.raises(MissionError, match="agent.extra"):
        mission_from_dict({**base, "agent": {"extra": 1}})
    shipped = load_mission(
        __import__("uavlink.flight.mission.model", fromlist=["x"]).MISSIONS_DIR / "relay_5x10_px4.toml"
    )
    assert shipped.vehicle.vehicle_profile == "px4" and shipped.setpoint_rule == "reference"


def test_fidelity_position_rms_and_positions(tmp_path):
    env = np.zeros((3, 2, 2))
    flown = env.copy()
    flown[:, 0, 0] = 3.0  # one of two UAVs 3 m off at every step
    assert position_rms_m(flown, env) == pytest.approx(3.0 / np.sqrt(2.0))
    rows = [{"phase": "startup", "step": -1, "uav_xy": [[9, 9]]}]
    rows += [{"phase": "mission", "step": k, "uav_xy": [[k, 0.0]]} for k in range(3)]
    (tmp_path / "world.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    assert flight_positions(tmp_path, 3)[:, 0, 0].tolist() == [0.0, 1.0, 2.0]
    with pytest.raises(Exception, match="step"):
        flight_positions(tmp_path, 4)


def test_fidelity_prediction_rms_is_zero_on_the_point_mass_and_counts_only_the_vehicles_strays():
    from uavlink.flight.tools.fidelity import prediction_rms_m
    from uavlink.world.dynamics import uav_step

    rng = np.random.default_rng(3)
    steps, m = 40, 2
    force = rng.uniform(-P.max_force_n, P.max_force_n, (steps, m, 2))
    pos, vel = np.zeros((steps, m, 2)), np.zeros((steps, m, 2))
    pos[0] = [[30.0, 40.0], [60.0, 50.0]]
    for k in range(steps - 1):
        pos[k + 1], vel[k + 1] = uav_step(pos[k], vel[k], force[k], P)
    assert prediction_rms_m(pos, vel, force, P, 10) == pytest.approx(0.0, abs=1e-9)
    # one UAV's vehicle drifts 1 cm per step off the point mass: 10 cm after a 10-step horizon
    strayed = pos.copy()
    strayed[:, 0, 0] += 0.01 * np.arange(steps)
    got = prediction_rms_m(strayed, vel, force, P, 10)
    assert got == pytest.approx(0.10 / np.sqrt(2.0), rel=1e-6)
    # a window with a missing decision is left out, not counted as zero
    holes = force.copy()
    holes[5:] = np.nan
    assert np.isnan(prediction_rms_m(pos, vel, holes, P, 10))


def test_fidelity_forces_from_the_events(tmp_path):
    from uavlink.flight.tools.fidelity import flight_forces

    rows = [{"step": 0, "uav": 1, "action": [1.0, -2.0]}, {"step": 1, "uav": 0, "action": [3.0, 0.5]}]
    rows += [{"step": 1, "uav": 0, "event": "telemetry"}, {"step": 9, "uav": 0, "action": [9.0, 9.0]}]
    (tmp_path / "events.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    f = flight_forces(tmp_path, 2, 2)
    assert f[0, 1].tolist() == [1.0, -2.0] and f[1, 0].tolist() == [3.0, 0.5]
    assert np.isnan(f[0, 0]).all() and np.isnan(f[1, 1]).all()
