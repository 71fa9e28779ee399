"""The 'trajectory' setpoint rule, with no socket: its position reference is the env's point mass
(the same numbers as ``uav_step`` for the same forces, walls included), re-based on the measurement
beyond its bound, sent as a position + velocity + acceleration setpoint and recorded for replay."""

import json

import numpy as np

from uavlink.flight.agent.decision import Actor, AgentDecision, StepInputs
from uavlink.flight.mission.model import mission_from_dict
from uavlink.world.dynamics import TRAJECTORY_RESYNC_M, clip_force, reference_trajectory, uav_step
from uavlink.world.frames import env_to_ned
from uavlink.world.params import WorldParams

P = WorldParams()
F32 = np.float32


def test_the_reference_is_the_envs_point_mass_for_the_same_forces():
    rng = np.random.default_rng(3)
    pos = np.asarray([[97.0, 2.0]], F32)  # near two walls: the clamp and the zeroed velocity count too
    vel = np.asarray([[4.0, -3.0]], F32)
    pref, vref = pos.copy(), vel.copy()
    walls = 0
    for _ in range(60):
        f = clip_force(rng.uniform(-2.0, 2.0, (1, 2)).astype(F32), P)
        pos, vel = uav_step(pos, vel, f, P)
        # the vehicle is on the reference (measured = reference): it is never re-based
        pref, vref, _, _ = reference_trajectory(pref, vref, pref, vref, f, P)
        assert np.array_equal(pref, pos) and np.array_equal(vref, vel)
        walls += int(pos[0, 0] in (0.0, P.area_m) or pos[0, 1] in (0.0, P.area_m))
    assert walls > 0


def test_the_reference_is_rebased_on_the_measurement_beyond_its_bounds():
    f = np.asarray([[1.0, 0.0]], F32)
    pref, vref = np.asarray([[50.0, 50.0]], F32), np.asarray([[1.0, 0.0]], F32)
    near = np.asarray([[50.0 + 0.5 * TRAJECTORY_RESYNC_M, 50.0]], F32)
    p, _, v_sp, ff = reference_trajectory(pref, vref, near, vref, f, P)
    assert np.array_equal(p, uav_step(pref, vref, f, P)[0])  # within the bound: the reference kept
    far = np.asarray([[50.0 + 1.5 * TRAJECTORY_RESYNC_M, 50.0]], F32)
    p, _, _, _ = reference_trajectory(pref, vref, far, vref, f, P)
    assert np.array_equal(p, uav_step(far, vref, f, P)[0])  # beyond it: moved on from the measurement
    np.testing.assert_allclose(ff, f / P.uav_mass_kg, atol=1e-5)


def decide(actor, pos, vel, pref, vref, force=(2.0, -1.0)):
    inp = StepInputs(
        0,
        np.asarray(pos, F32),
        np.asarray(vel, F32),
        P.altitude_m,
        np.zeros(0, np.int64),
        np.zeros((0, 2), F32),
        np.zeros((0, 2), F32),
        vref_xy_m_s=np.asarray(vref, F32),
        pref_xy_m=np.asarray(pref, F32),
    )
    d = AgentDecision(actor, P, 0, inp)
    for _ in range(actor.num_rounds):
        d.message()
        d.receive(
            np.zeros((1, P.num_uavs - 1, actor.message_dim), F32),
            np.zeros((1, P.num_uavs - 1), bool),
            np.zeros((1, P.num_uavs - 1, 2), F32),
        )
    return inp, d.finish(force=np.asarray([force], F32))


def test_the_decision_sends_the_next_reference_position_with_velocity_and_feedforward(standin_actor):
    actor = Actor(standin_actor)
    _, d = decide(actor, (50.2, 49.9), (0.8, 0.5), (50.0, 50.0), (1.0, 0.5))
    want_p, want_v = uav_step(
        np.asarray([[50.0, 50.0]], F32), np.asarray([[1.0, 0.5]], F32), np.asarray([[2.0, -1.0]], F32), P
    )
    assert np.array_equal(d.pos_sp_xy_m, want_p[0]) and np.array_equal(d.vref_next_xy_m_s, want_v[0])
    assert np.array_equal(d.pos_sp_ned_m, env_to_ned(want_p, F32(P.altitude_m), P.area_m)[0].astype(F32))
    np.testing.assert_allclose(d.v_sp_xy_m_s, want_v[0], atol=1e-6)
    np.testing.assert_allclose(d.accel_ned_m_s2, [-1.0, 2.0, 0.0], atol=1e-5)  # F/m, NED
    assert d.v_sp_ned_m_s[2] == 0.0  # the altitude is the position setpoint's, held by the vehicle


def test_the_position_reference_is_a_recorded_input():
    inp = StepInputs(
        3,
        np.zeros(2, F32),
        np.zeros(2, F32),
        20.0,
        np.zeros(0, np.int64),
        np.zeros((0, 2), F32),
        np.zeros((0, 2), F32),
        vref_xy_m_s=np.asarray([1.5, -2.0], F32),
        pref_xy_m=np.asarray([10.25, 60.5], F32),
    )
    back = StepInputs.from_json(json.loads(json.dumps(inp.to_json())))
    assert back.pref_xy_m.tolist() == [10.25, 60.5] and back.vref_xy_m_s.tolist() == [1.5, -2.0]
    plain = StepInputs.from_json({k: v for k, v in inp.to_json().items() if k != "pref_xy_m"})
    assert plain.pref_xy_m is None and "pref_xy_m" not in plain.to_json()


def test_the_rule_is_a_mission_key():
    base = {"name": "m", "checkpoint": "a.pt"}
    m = mission_from_dict({**base, "vehicle": {"vehicle_profile": "px4"}, "agent": {"setpoint_rule": "trajectory"}})
    assert m.setpoint_rule == "trajectory"
    assert mission_from_dict(base).setpoint_rule == "rebase"  # ideal vehicles: unchanged
