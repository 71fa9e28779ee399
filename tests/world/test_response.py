"""The env's optional vehicle response: off by default (the paper's point mass), a first-order lag of an
integrated reference with its feedforward when on, and a per-episode randomised time constant."""

import numpy as np
import pytest
import torch

from policy.config import ConfigError, TrainConfig
from uavlink.env.vector_env import DroneConnectVectorEnv
from uavlink.world import core, dynamics
from uavlink.world.params import WorldParams


def test_default_world_is_the_point_mass():
    p = WorldParams()
    assert not p.has_response
    st = core.initial_state(np.asarray([5], np.int64), p)
    assert st.uav_vref_m_s is None and st.response_gain_1_s is None
    f = np.full((1, p.num_uavs, 2), 2.0, np.float32)
    new, _, _ = core.step(st, f, p)
    assert np.array_equal(new.uav_vel_m_s, dynamics.velocity_setpoint(st.uav_vel_m_s, f, p))


def test_response_follows_the_reference_with_its_feedforward():
    p = WorldParams(response_tau_s=0.5)
    st = core.initial_state(np.asarray([5], np.int64), p)
    f = np.full((1, p.num_uavs, 2), 2.0, np.float32)
    new, _, _ = core.step(st, f, p)
    ref = f * np.float32(p.dt_s / p.uav_mass_kg)  # from rest: v_ref = F/m dt, feedforward F/m
    want = dynamics.velocity_response(st.uav_vel_m_s, ref, f / p.uav_mass_kg, 2.0, p.response_accel_max_m_s2, p.dt_s)
    np.testing.assert_allclose(new.uav_vref_m_s, ref, rtol=1e-6)
    np.testing.assert_allclose(new.uav_vel_m_s, want, rtol=1e-6)
    # a constant force: the velocity ramps with the reference at F/m, one step's F/m dt ahead of it
    for _ in range(20):
        st, _, _ = core.step(st, f, p)
    lead = st.uav_vel_m_s - st.uav_vref_m_s
    np.testing.assert_allclose(lead[st.uav_vref_m_s > 0], 2.0 * p.dt_s, atol=0.01)


def test_reference_resyncs_when_the_vehicle_cannot_follow():
    p = WorldParams()
    vref = np.asarray([[3.0, 0.0], [1.0, 0.0]], np.float32)
    vel = np.asarray([[0.0, 0.0], [0.5, 0.0]], np.float32)
    ref, ff = dynamics.reference_velocity(vref, vel, np.zeros((2, 2), np.float32), p)
    assert ref.tolist() == [[0.0, 0.0], [1.0, 0.0]]  # 3 m/s apart: re-based; 0.5 apart: kept
    assert np.abs(ff).max() == 0.0


def test_randomised_time_constant_per_episode():
    p = WorldParams(response_tau_s=0.3, response_tau_max_s=0.7)
    keys = np.arange(64, dtype=np.int64)
    tau = 1.0 / core.initial_state(keys, p).response_gain_1_s.reshape(-1)
    assert tau.min() >= 0.3 - 1e-6 and tau.max() <= 0.7 + 1e-6 and tau.std() > 0.05
    again = 1.0 / core.initial_state(keys, p).response_gain_1_s.reshape(-1)
    assert np.array_equal(tau, again)


def test_train_config_carries_the_response_and_the_vector_env_restarts_it():
    cfg = TrainConfig(response_tau_s=0.3, response_tau_max_s=0.7, num_envs=4)
    p = cfg.world_params()
    assert (p.response_tau_s, p.response_tau_max_s) == (0.3, 0.7)
    with pytest.raises(ConfigError, match="response_tau_max_s"):
        TrainConfig(response_tau_s=0.0, response_tau_max_s=0.7)
    env = DroneConnectVectorEnv(2, params=p)
    env.reset(seed=1)
    for _ in range(p.episode_steps + 1):  # through an automatic restart
        env.step(torch.ones(2, p.num_uavs, 2))
    assert env._state.uav_vref_m_s.shape == (2, p.num_uavs, 2) and env._state.response_gain_1_s.shape == (2, 1, 1)
