"""The PettingZoo ParallelEnv: API test and per-agent views of the team env."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from uavlink.env.gym_env import DroneConnectEnv
from uavlink.env.pettingzoo_env import DroneConnectParallelEnv


@pytest.mark.parametrize("comm, obs", [("rc", "po"), ("uc", "fo")])
def test_parallel_api_test(comm, obs):
    env = DroneConnectParallelEnv(num_uavs=3, num_nodes=4, comm=comm, obs=obs, episode_steps=30)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=40)


def test_agents_see_their_rows_of_the_team_observation():
    par = DroneConnectParallelEnv(num_uavs=3, num_nodes=5, episode_steps=4)
    team = DroneConnectEnv(num_uavs=3, num_nodes=5, episode_steps=4)
    pobs, _ = par.reset(seed=9)
    tobs, _ = team.reset(seed=9)
    assert par.agents == ["uav_0", "uav_1", "uav_2"]
    rng = np.random.default_rng(0)
    for t in range(4):
        for i, agent in enumerate(par.possible_agents):
            assert par.observation_space(agent).contains(pobs[agent])
            for k in ("self", "nodes", "node_mask", "comm_mask"):
                assert np.array_equal(pobs[agent][k], tobs[k][i]), (t, agent, k)
        a = rng.uniform(-5, 5, (3, 2)).astype(np.float32)
        pobs, prew, pterm, ptrunc, _ = par.step({f"uav_{i}": a[i] for i in range(3)})
        tobs, trew, _, ttrunc, _ = team.step(a)
        assert all(r == trew for r in prew.values()) and set(ptrunc.values()) == {ttrunc}
    assert par.agents == []
    assert par.state().shape == (4 * (3 + 5),) and par.state_space.contains(par.state())


def test_bad_actions():
    par = DroneConnectParallelEnv(num_uavs=2, num_nodes=2)
    par.reset(seed=0)
    with pytest.raises(ValueError, match="agent 1"):
        par.step({"uav_0": [0.0, 0.0], "uav_1": [np.inf, 0.0]})
    with pytest.raises(ValueError, match="uav_1"):
        par.step({"uav_0": [0.0, 0.0]})
    with pytest.raises(ValueError, match="unknown agent"):
        par.action_space("uav_9")
