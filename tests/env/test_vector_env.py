"""The native torch vector env equals B single numpy envs with seeds s + i, including autoreset.

Not bitwise: the single env computes in numpy and the vector env in torch, and
transcendental functions (log/cos in the shadowing draw, sqrt in distances) may
round differently by an ulp; features are compared to 1e-5 and masks exactly.
"""

import gc

import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

from uavlink.env.gym_env import DroneConnectEnv
from uavlink.env.vector_env import DroneConnectVectorEnv, scenario_keys
from uavlink.world import scenario_key
from uavlink.world.params import WorldParams

ATOL = 1e-5
KW = dict(num_uavs=3, num_nodes=6, episode_steps=7)


def _cmp_obs(vobs, i, sobs, where=""):
    for k in ("self", "nodes"):
        np.testing.assert_allclose(vobs[k][i].numpy(), sobs[k], rtol=0, atol=ATOL, err_msg=f"{k} {where}")
    for k in ("node_mask", "comm_mask"):
        assert np.array_equal(vobs[k][i].numpy(), sobs[k].astype(bool)), f"{k} {where}"


@pytest.mark.parametrize("comm, obs", [("rc", "po"), ("uc", "fo")])
def test_batched_env_equals_single_envs_through_autoresets(comm, obs):
    b, seed = 4, 10
    venv = DroneConnectVectorEnv(b, comm=comm, obs=obs, **KW)
    envs = [DroneConnectEnv(comm=comm, obs=obs, **KW) for _ in range(b)]
    vobs, vinfo = venv.reset(seed=seed)
    for i, e in enumerate(envs):
        sobs, sinfo = e.reset(seed=seed + i)
        _cmp_obs(vobs, i, sobs, "reset")
        assert float(vinfo["coverage"][i]) == pytest.approx(sinfo["coverage"], abs=ATOL)
    rng = np.random.default_rng(0)
    finals = 0
    for t in range(17):  # truncates at steps 7 and 14
        a = rng.uniform(-6, 6, (b, 3, 2)).astype(np.float32)
        vobs, vr, vterm, vtrunc, vinfo = venv.step(torch.from_numpy(a))
        assert vr.dtype == torch.float32 and vr.shape == (b,)
        assert vtrunc.dtype == torch.bool and vterm.dtype == torch.bool and not vterm.any()
        for i, e in enumerate(envs):
            sobs, sr, sterm, strunc, sinfo = e.step(a[i])
            assert bool(vtrunc[i]) == strunc and bool(vinfo["_final"][i]) == strunc
            assert float(vr[i]) == pytest.approx(sr, abs=ATOL)
            assert float(vinfo["coverage"][i]) == pytest.approx(sinfo["coverage"], abs=ATOL)
            assert float(vinfo["overlap_rate"][i]) == pytest.approx(sinfo["overlap_rate"], abs=ATOL)
            if strunc:
                finals += 1
                _cmp_obs(vinfo["final_obs"], i, sobs, f"final t={t}")
                uav, nodes = e.global_state()
                np.testing.assert_allclose(vinfo["final_global_state"][0][i].numpy(), uav, atol=ATOL)
                np.testing.assert_allclose(vinfo["final_global_state"][1][i].numpy(), nodes, atol=ATOL)
                sobs, _ = e.reset()
            _cmp_obs(vobs, i, sobs, f"t={t}")
        if not vtrunc.any():
            assert "final_obs" not in vinfo and "final_global_state" not in vinfo
    assert finals == 2 * b
    assert venv.episodes.tolist() == [2] * b
    assert venv.state.step.tolist() == [3] * b
    np.testing.assert_array_equal(venv.state.key.numpy(), [scenario_key(seed + i, 2) for i in range(b)])


def test_metadata_spaces_and_types():
    venv = DroneConnectVectorEnv(5, num_uavs=2, num_nodes=3)
    single = DroneConnectEnv(num_uavs=2, num_nodes=3)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space["nodes"].shape == (5, 2, 3, 5)
    assert venv.action_space.shape == (5, 2, 2)
    obs, info = venv.reset(seed=0)
    assert {k: (tuple(v.shape), v.dtype) for k, v in obs.items()} == {
        "self": ((5, 2, 4), torch.float32),
        "nodes": ((5, 2, 3, 5), torch.float32),
        "node_mask": ((5, 2, 3), torch.bool),
        "comm_mask": ((5, 2, 2), torch.bool),
        "uavs": ((5, 2, 2, 5), torch.float32),
        "uav_mask": ((5, 2, 2), torch.bool),
        "pos": ((5, 2, 2), torch.float32),
    }
    assert info["coverage"].shape == (5,) and info["overlap_rate"].shape == (5,)
    uav, nodes = venv.global_state()
    assert uav.shape == (5, 2, 4) and nodes.shape == (5, 3, 4)
    snr, adj = venv.comm_graph()
    assert snr.shape == (5, 2, 2) and adj.dtype == torch.bool
    assert torch.equal(adj, obs["comm_mask"])
    # numpy actions are accepted too.
    _, r, _, _, info = venv.step(venv.action_space.sample())
    assert r.shape == (5,) and info["_final"].shape == (5,) and not info["_final"].any()


def test_seeding():
    venv = DroneConnectVectorEnv(3)
    venv.reset(seed=100)
    assert venv.seeds.tolist() == [100, 101, 102]
    np.testing.assert_array_equal(venv.state.key.numpy(), [scenario_key(100 + i) for i in range(3)])
    venv.reset(seed=[7, 9, 2**40])
    assert venv.seeds.tolist() == [7, 9, 2**40]
    np.testing.assert_array_equal(venv.state.key.numpy(), [scenario_key(s) for s in (7, 9, 2**40)])
    a, b = DroneConnectVectorEnv(3), DroneConnectVectorEnv(3)
    a.reset(), b.reset()
    assert a.seeds.tolist() != b.seeds.tolist()
    with pytest.raises(ValueError, match="3 seeds"):
        venv.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="seeds"):
        venv.reset(seed=-1)


def test_vector_scenario_keys_match_the_python_keys():
    seeds = [0, 1, 12345, 2**32 - 1, 2**32, 2**40 + 17, 2**62 + 5]
    episodes = [0, 3, 1, 999, 2, 0, 7]
    got = scenario_keys(torch.tensor(seeds), torch.tensor(episodes)).tolist()
    assert got == [scenario_key(s, e) for s, e in zip(seeds, episodes)]


def test_reset_mask_resets_only_masked_envs():
    venv = DroneConnectVectorEnv(3, **KW)
    venv.reset(seed=0)
    for _ in range(3):
        venv.step(torch.ones(3, 3, 2))
    before = venv.state
    obs, _ = venv.reset(options={"reset_mask": np.array([False, True, False])})
    assert venv.episodes.tolist() == [0, 1, 0]
    assert venv.state.step.tolist() == [3, 0, 3]
    assert torch.equal(venv.state.uav_pos_m[0], before.uav_pos_m[0])
    single = DroneConnectEnv(**KW)
    single.reset(seed=1)
    _cmp_obs(obs, 1, single.reset()[0], "masked reset")
    venv.reset(seed=50, options={"reset_mask": torch.tensor([True, False, False])})
    assert venv.seeds.tolist() == [50, 1, 2] and venv.episodes.tolist() == [0, 1, 0]
    # The step counters follow the reset rows: env 1 truncates 4 steps after env 0 and 2.
    for _ in range(4):
        _, _, _, trunc, _ = venv.step(torch.zeros(3, 3, 2))
    assert trunc.tolist() == [False, False, True]


def test_non_finite_action_names_env_and_agent():
    venv = DroneConnectVectorEnv(4, num_uavs=3)
    venv.reset(seed=0)
    a = torch.zeros(4, 3, 2)
    a[2, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="env 2, agent 1"):
        venv.step(a)
    with pytest.raises(ValueError, match="shape"):
        venv.step(torch.zeros(4, 2, 2))


def test_actions_are_clipped():
    a, b = DroneConnectVectorEnv(2, num_uavs=2), DroneConnectVectorEnv(2, num_uavs=2)
    a.reset(seed=3), b.reset(seed=3)
    oa, ra, *_ = a.step(torch.full((2, 2, 2), 50.0))
    ob, rb, *_ = b.step(torch.full((2, 2, 2), 5.0))
    assert torch.equal(ra, rb) and torch.equal(oa["self"], ob["self"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    cpu, gpu = DroneConnectVectorEnv(8, device="cpu"), DroneConnectVectorEnv(8, device="cuda")
    oc, _ = cpu.reset(seed=4)
    og, _ = gpu.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = torch.from_numpy(rng.uniform(-5, 5, (8, 5, 2)).astype(np.float32))
        oc, rc, *_ = cpu.step(a)
        og, rg, *_ = gpu.step(a.cuda())
        assert og["self"].device.type == "cuda"
        torch.testing.assert_close(og["nodes"].cpu(), oc["nodes"], rtol=0, atol=1e-4)
        torch.testing.assert_close(rg.cpu(), rc, rtol=0, atol=1e-4)
        assert torch.equal(og["node_mask"].cpu(), oc["node_mask"])


def test_difference_rewards_ride_in_info_only_when_asked():
    from uavlink.world.metrics import coverage_stats

    env = DroneConnectVectorEnv(8, difference_rewards=True, num_uavs=3, num_nodes=5)
    env.reset(seed=11)
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        _, r, _, _, info = env.step(torch.randn(8, 3, 2, generator=g) * 2)
    s = env.state
    d = info["difference_reward"]
    assert d.shape == (8, 3)
    without0 = coverage_stats(s.uav_pos_m[:, 1:], s.node_pos_m, env.params).reward
    assert torch.allclose(d[:, 0], r - without0, atol=1e-6)
    plain = DroneConnectVectorEnv(8, num_uavs=3, num_nodes=5)
    plain.reset(seed=11)
    assert "difference_reward" not in plain.step(torch.zeros(8, 3, 2))[4]
    solo = DroneConnectVectorEnv(2, difference_rewards=True, num_uavs=1, num_nodes=3)
    solo.reset(seed=1)
    _, r1, _, _, i1 = solo.step(torch.ones(2, 1, 2))
    assert torch.equal(i1["difference_reward"][:, 0], r1)  # one UAV: its difference reward is R


def test_an_env_runs_outside_inference_mode_after_one_ran_inside():
    """Step buffers first made under ``torch.inference_mode`` (an evaluation's rollout, or a pool
    refilled there after many shapes) are inference tensors; a later env of the same shape outside
    it (the next evaluation's reset, a training) must not be handed them, or its first in-place
    write fails. And the other way round."""
    # big enough for the gathered paths (gather.MIN_ELEMENTS), a shape no other test here uses
    p = WorldParams(num_uavs=10, num_nodes=20)
    with torch.inference_mode():
        env = DroneConnectVectorEnv(50, params=p)
        env.reset(seed=0)
        env.step(torch.zeros(50, p.num_uavs, 2))
    env.close()
    del env  # its buffers go back to the pools
    gc.collect()
    again = DroneConnectVectorEnv(50, params=p)
    again.reset(seed=0)
    obs, *_ = again.step(torch.zeros(50, p.num_uavs, 2))
    assert not obs["nodes"].is_inference()
    with torch.inference_mode():
        obs, *_ = again.step(torch.zeros(50, p.num_uavs, 2))
    assert obs["nodes"].is_inference() or not obs["nodes"].requires_grad
