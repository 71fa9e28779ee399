"""Coverage, reward and overlap (paper eq. 1 and design.md#world) on hand-built states."""

import math

import numpy as np
import pytest
import torch

from uavlink.world import WorldParams, coverage_stats, initial_state, step

P = WorldParams(num_uavs=2, num_nodes=4)  # r_cov = 12 m, lambda_cov = 1, lambda_dist = 0.1

UAVS = [[10.0, 10.0], [30.0, 10.0]]
NODES = [
    [10.0, 15.0],  # 5 m from UAV 0, 20.6 m from UAV 1: covered by one
    [20.0, 10.0],  # 10 m from both: covered by two (overlap)
    [60.0, 60.0],  # nearest is UAV 1 at sqrt(30^2 + 50^2) = 58.3095 m: uncovered
    [30.0, 22.0],  # exactly 12 m = r_cov from UAV 1: covered (d <= r_cov), 23.3 m from UAV 0
]
# coverage = 3/4 = 0.75; overlap = 1 overlapped / 3 covered = 0.3333
# mean d_j = (5 + 10 + 58.3095 + 12) / 4 = 21.32738 m
# reward = 1.0 * 0.75 - 0.1 * 21.32738 / 12 = 0.75 - 0.177728 = 0.572272
EXPECTED = dict(
    coverage=0.75,
    overlap_rate=1 / 3,
    mean_d=21.32738,
    reward=0.572272,
    nearest=[5.0, 10.0, 58.30952, 12.0],
    covered=[True, True, False, True],
    count=[1, 2, 0, 1],
)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_hand_built_coverage(backend):
    if backend == "numpy":
        uav, node = np.array([UAVS]), np.array([NODES])
    else:
        uav, node = torch.tensor([UAVS], dtype=torch.float64), torch.tensor([NODES], dtype=torch.float64)
    s = coverage_stats(uav, node, P)
    assert float(s.coverage[0]) == pytest.approx(EXPECTED["coverage"])
    assert float(s.overlap_rate[0]) == pytest.approx(EXPECTED["overlap_rate"])
    assert float(s.reward[0]) == pytest.approx(EXPECTED["reward"], abs=1e-6)
    assert np.asarray(s.nearest_m[0]).tolist() == pytest.approx(EXPECTED["nearest"], abs=1e-5)
    assert np.asarray(s.covered[0]).tolist() == EXPECTED["covered"]
    assert np.asarray(s.covering_uavs[0]).tolist() == EXPECTED["count"]


def test_reward_weights_follow_params():
    p = P.replace(lambda_cov=2.0, lambda_dist=0.5)
    s = coverage_stats(np.array([UAVS]), np.array([NODES]), p)
    # 2 * 0.75 - 0.5 * 21.32738 / 12 = 1.5 - 0.888641 = 0.611359
    assert float(s.reward[0]) == pytest.approx(0.611359, abs=1e-5)


def test_no_node_covered_gives_zero_overlap():
    # One UAV in a corner, two nodes far away: coverage 0, overlap 0 (not 0/0),
    # reward = -0.1 * mean(d)/12 with d = 100 m and sqrt(100^2 + 100^2) = 141.42 m.
    p = WorldParams(num_uavs=1, num_nodes=2)
    s = coverage_stats(np.array([[[0.0, 0.0]]]), np.array([[[100.0, 0.0], [100.0, 100.0]]]), p)
    assert float(s.coverage[0]) == 0.0
    assert float(s.overlap_rate[0]) == 0.0
    assert float(s.reward[0]) == pytest.approx(-0.1 * (100.0 + math.sqrt(2) * 100.0) / 2 / 12.0, abs=1e-9)


def test_all_covered_by_all():
    # Three UAVs at one point over two nodes 1 m away: coverage 1, overlap 1, reward 1 - 0.1/12.
    p = WorldParams(num_uavs=3, num_nodes=2)
    s = coverage_stats(np.full((1, 3, 2), 50.0), np.array([[[51.0, 50.0], [50.0, 49.0]]]), p)
    assert float(s.coverage[0]) == 1.0
    assert float(s.overlap_rate[0]) == 1.0
    assert float(s.reward[0]) == pytest.approx(1.0 - 0.1 / 12.0)


def test_step_reward_is_coverage_of_the_new_state():
    p = WorldParams()
    s0 = initial_state(np.arange(4, dtype=np.int64), p, np.float64)
    force = np.full((4, p.num_uavs, 2), 3.0)
    s1, stats, _ = step(s0, force, p)
    again = coverage_stats(s1.uav_pos_m, s1.node_pos_m, p)
    np.testing.assert_allclose(stats.reward, again.reward, atol=1e-12)
    np.testing.assert_allclose(stats.coverage, again.coverage, atol=1e-12)
    before = coverage_stats(s0.uav_pos_m, s0.node_pos_m, p)
    assert not np.allclose(stats.reward, before.reward)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_difference_reward_is_the_team_reward_lost_without_each_uav(backend):
    """D_i against R(all) - R(all but i) recomputed by coverage_stats, on random states with
    ties and nodes exactly at r_cov, and on the hand-built one."""
    from uavlink.world.metrics import difference_rewards, uav_node_distance_m

    p = WorldParams(num_uavs=4, num_nodes=7)
    rng = np.random.default_rng(5)
    uav = rng.uniform(0, 100, (64, 4, 2))
    node = rng.uniform(0, 100, (64, 7, 2))
    uav[0, 1] = uav[0, 0]  # two UAVs on one spot: a tie for every node
    node[1, 0] = uav[1, 2] + [12.0, 0.0]  # a node at exactly r_cov
    uav[2, :2] = [[50.0, 50.0], [53.0, 50.0]]
    node[2, :] = [[51.5, 50.0]] * 7  # equidistant from two UAVs: each is not needed
    if backend == "torch":
        uav, node = torch.tensor(uav), torch.tensor(node)
    d = difference_rewards(uav_node_distance_m(uav, node), p)
    full = np.asarray(coverage_stats(uav, node, p).reward)
    for i in range(4):
        keep = [k for k in range(4) if k != i]
        without = np.asarray(coverage_stats(uav[:, keep], node, p).reward)
        assert np.allclose(np.asarray(d)[:, i], full - without, atol=1e-9)
    assert np.allclose(np.asarray(d)[2, :2], 0.0)  # neither of two equal UAVs is needed
    assert np.asarray(d).min() >= -1e-12  # removing a UAV never raises the reward

    # hand-built: UAV 0 alone covers node 0 (5 m; next 20.6 m), UAV 1 alone node 3 and is nearest to node 2
    h = P
    dh = np.asarray(difference_rewards(uav_node_distance_m(np.array([UAVS]), np.array([NODES])), h))[0]
    d0 = 0.25 + 0.1 * ((math.hypot(20, 5) - 5) / 4 + 0.0) / 12  # node 1 is a tie (10 m from both)
    d1 = 0.25 + 0.1 * ((math.hypot(20, 12) - 12) + (math.hypot(50, 50) - math.hypot(30, 50))) / 4 / 12
    assert dh.tolist() == pytest.approx([d0, d1], abs=1e-6)
    one = WorldParams(num_uavs=1, num_nodes=3)
    d1 = np.array([[[3.0, 20.0, 11.0]]])
    assert np.allclose(difference_rewards(d1, one)[..., 0], coverage_stats(None, None, one, dist_m=d1).reward)
