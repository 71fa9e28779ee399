"""The single gymnasium env: checker, registration, actions, seeding, truncation, info, render."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uavlink  # noqa: F401  (registers the ids)
from uavlink.env.gym_env import DroneConnectEnv
from uavlink.world import coverage_stats, scenario_key

SETTINGS = [("rc", "po"), ("rc", "fo"), ("uc", "po"), ("uc", "fo")]


@pytest.mark.parametrize("comm, obs", SETTINGS)
def test_check_env_passes_without_warnings(comm, obs):
    env = DroneConnectEnv(num_uavs=3, num_nodes=6, comm=comm, obs=obs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


def test_check_env_with_render():
    env = gymnasium.make("DroneConnect-v0", num_uavs=2, num_nodes=3, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)


@pytest.mark.parametrize("env_id", ["DroneConnect-v0", "uavlink/DroneConnect-v0"])
def test_gymnasium_make(env_id):
    env = gymnasium.make(env_id, num_uavs=4, num_nodes=7, comm="rc", obs="po")
    obs, _ = env.reset(seed=0)
    assert obs["self"].shape == (4, 4) and obs["nodes"].shape == (4, 7, 5)
    assert obs["node_mask"].shape == (4, 7) and obs["comm_mask"].shape == (4, 4)
    assert env.action_space.shape == (4, 2) and env.action_space.dtype == np.float32
    assert env.action_space.high.tolist() == [[5.0, 5.0]] * 4
    assert env.unwrapped.params.num_nodes == 7


def test_make_vec_uses_the_native_vector_env():
    from uavlink.env.vector_env import DroneConnectVectorEnv

    envs = gymnasium.make_vec("DroneConnect-v0", num_envs=3, vectorization_mode="vector_entry_point", num_uavs=2)
    assert isinstance(envs, DroneConnectVectorEnv) and envs.params.num_uavs == 2


def _rollout(env, seed, steps, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for t in range(steps):
        obs, r, term, trunc, info = env.step(actions[t])
        out.append((obs, r, info["coverage"]))
    return out


def _same(a, b):
    if isinstance(a, dict):
        return all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return all(_same(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


def test_same_seed_same_rollout_different_seed_different():
    actions = np.random.default_rng(0).uniform(-5, 5, (30, 5, 2)).astype(np.float32)
    a = _rollout(DroneConnectEnv(), 7, 30, actions)
    b = _rollout(DroneConnectEnv(), 7, 30, actions)
    c = _rollout(DroneConnectEnv(), 8, 30, actions)
    assert all(_same(x, y) for x, y in zip(a, b))
    assert not _same(a[0], c[0])
    assert not _same(a[-1], c[-1])


def test_later_resets_run_the_next_episodes_of_the_seed():
    env = DroneConnectEnv()
    first, info0 = env.reset(seed=5)
    second, info1 = env.reset()
    third, info2 = env.reset()
    assert (info0["episode"], info1["episode"], info2["episode"]) == (0, 1, 2)
    assert info2["scenario_key"] == scenario_key(5, 2) and info2["seed"] == 5
    assert not np.array_equal(first["self"], second["self"])
    assert np.array_equal(env.reset(seed=5)[0]["self"], first["self"])
    np.testing.assert_array_equal(env.state.key, [scenario_key(5, 0)])


def test_unseeded_reset_uses_np_random_not_global_rngs():
    import torch

    np_state, torch_state = np.random.get_state()[1].copy(), torch.random.get_rng_state().clone()
    a, b = DroneConnectEnv(), DroneConnectEnv()
    a.reset(), b.reset()
    assert a.seed_episode[0] != b.seed_episode[0]
    assert np.array_equal(np.random.get_state()[1], np_state)
    assert torch.equal(torch.random.get_rng_state(), torch_state)
    # Seeding the env's np_random through gymnasium's seeding makes the drawn seed reproducible.
    c, d = DroneConnectEnv(), DroneConnectEnv()
    c.reset(seed=3), d.reset(seed=3)
    assert c.seed_episode == d.seed_episode == (3, 0)


def test_actions_outside_the_box_are_clipped():
    a, b = DroneConnectEnv(num_uavs=2), DroneConnectEnv(num_uavs=2)
    a.reset(seed=1), b.reset(seed=1)
    big = np.array([[100.0, -100.0], [7.0, 0.5]], dtype=np.float32)
    clipped = np.array([[5.0, -5.0], [5.0, 0.5]], dtype=np.float32)
    oa, ra, *_ = a.step(big)
    ob, rb, *_ = b.step(clipped)
    assert ra == rb and _same(oa, ob)
    # From rest, a 5 N force for 0.1 s on 1 kg gives 0.5 m/s: self velocity feature 0.05.
    np.testing.assert_allclose(oa["self"][:, 2:], [[0.05, -0.05], [0.05, 0.005]], atol=1e-6)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_names_the_agent(bad):
    env = DroneConnectEnv(num_uavs=4)
    env.reset(seed=0)
    action = np.zeros((4, 2), dtype=np.float32)
    action[2, 1] = bad
    with pytest.raises(ValueError, match="agent 2"):
        env.step(action)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 2)))


def test_truncation_reward_and_info():
    env = DroneConnectEnv(num_uavs=3, num_nodes=5, episode_steps=12)
    obs, info = env.reset(seed=2)
    assert set(info) >= {"coverage", "overlap_rate", "seed", "episode"}
    space = env.observation_space
    for t in range(1, 13):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert space.contains(obs)
        assert term is False and trunc is (t == 12)
        stats = coverage_stats(env.state.uav_pos_m, env.state.node_pos_m, env.params)
        assert isinstance(r, float) and r == pytest.approx(float(stats.reward[0]), abs=1e-6)
        assert info["coverage"] == pytest.approx(float(stats.coverage[0]))
        assert info["overlap_rate"] == pytest.approx(float(stats.overlap_rate[0]))
        assert info["step"] == t
        directed = int(obs["comm_mask"].sum())
        assert info["bytes_per_step"] == 256 * directed and info["num_links"] * 2 == directed
    assert obs["node_mask"].dtype == np.int8 and obs["self"].dtype == np.float32


def test_observations_stay_in_space_over_full_episodes_with_extreme_actions():
    # Bang-bang forces drive UAVs into walls and to v_max, where float rounding could leave the box.
    for obs_mode in ("po", "fo"):
        env = DroneConnectEnv(obs=obs_mode)
        env.reset(seed=11)
        rng = np.random.default_rng(0)
        trunc = False
        while not trunc:
            obs, _, _, trunc, _ = env.step(rng.choice([-5.0, 5.0], size=(5, 2)).astype(np.float32))
            assert env.observation_space.contains(obs)


def test_render_rgb_array_shape():
    env = DroneConnectEnv(num_uavs=3, num_nodes=4, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 100
    assert img.std() > 10  # not a blank canvas
    env.close()
    with pytest.warns(UserWarning, match="render_mode"):
        assert DroneConnectEnv().render() is None
