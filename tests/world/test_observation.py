"""Observation encoding (design.md#observation-and-messages): the PO mask at exactly r_s, feature values, masks."""

import numpy as np
import pytest

from uavlink.world import WorldParams, global_state, initial_state, observe
from uavlink.world.core import WorldState


def _state(uav_xy, uav_vel, node_xy, node_wp, node_speed, dtype=np.float64, key=3, step=0):
    def a(x):
        return np.asarray(x, dtype=dtype)[None]

    return WorldState(
        a(uav_xy),
        a(uav_vel),
        a(node_xy),
        a(node_wp),
        a(node_speed),
        np.array([key], dtype=np.int64),
        np.array([step], dtype=np.int64),
    )


# UAV 0 at (50, 50); r_s = 30 m.
NODES = [
    [80.0, 50.0],  # exactly r_s: sensed (d <= r_s)
    [50.0, 79.99],  # inside
    [80.01, 50.0],  # just outside
    [50.0, 20.0],
]  # exactly r_s below: sensed
WAYPOINTS = [[90.0, 50.0], [50.0, 99.0], [80.01, 10.0], [50.0, 10.0]]
SPEEDS = [1.0, 2.0, 0.5, 1.5]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_po_mask_at_sensing_radius(dtype):
    p = WorldParams(num_uavs=1, num_nodes=4, obs="po")
    s = _state([[50.0, 50.0]], [[5.0, 0.0]], NODES, WAYPOINTS, SPEEDS, dtype)
    o = observe(s, p)
    assert o.node_mask[0, 0].tolist() == [True, True, False, True]
    # Unsensed node slots are zero.
    assert np.all(o.node_feat[0, 0, 2] == 0.0)
    # Hand-computed features, scaled by r_s = 30 m and v_node_max = 2 m/s:
    # node 0: offset (30, 0) -> (1, 0); velocity 1 m/s east -> (0.5, 0); distance 30 -> 1.
    np.testing.assert_allclose(o.node_feat[0, 0, 0], [1.0, 0.0, 0.5, 0.0, 1.0], atol=1e-6)
    # node 3: offset (0, -30) -> (0, -1); velocity 1.5 m/s south -> (0, -0.75); distance 1.
    np.testing.assert_allclose(o.node_feat[0, 0, 3], [0.0, -1.0, 0.0, -0.75, 1.0], atol=1e-6)
    # Self: ((50 - 50)/50, (50 - 50)/50, 5/10, 0/10).
    np.testing.assert_allclose(o.self_feat[0, 0], [0.0, 0.0, 0.5, 0.0], atol=1e-7)


def test_fo_senses_everything_and_keeps_features():
    p = WorldParams(num_uavs=1, num_nodes=4, obs="fo")
    s = _state([[50.0, 50.0]], [[0.0, 0.0]], NODES, WAYPOINTS, SPEEDS)
    o = observe(s, p)
    assert o.node_mask[0, 0].tolist() == [True] * 4
    # node 2, 30.01 m away: offset 30.01/30 = 1.000333, velocity 0.5 m/s south -> (0, -0.25).
    np.testing.assert_allclose(o.node_feat[0, 0, 2], [30.01 / 30, 0.0, 0.0, -0.25, 30.01 / 30], atol=1e-9)


def test_comm_mask_has_no_self_loop_and_global_state_values():
    p = WorldParams(num_uavs=3, num_nodes=1, comm="uc")
    s = _state(
        [[0.0, 0.0], [100.0, 100.0], [25.0, 75.0]],
        [[10.0, 0.0], [0.0, -10.0], [0.0, 0.0]],
        [[50.0, 50.0]],
        [[50.0, 60.0]],
        [2.0],
    )
    o = observe(s, p)
    assert o.comm_mask[0].tolist() == [[False, True, True], [True, False, True], [True, True, False]]
    uav, nodes = global_state(s, p)
    np.testing.assert_allclose(uav[0], [[-1, -1, 1, 0], [1, 1, 0, -1], [-0.5, 0.5, 0, 0]], atol=1e-9)
    # node at the centre moving north at v_node_max.
    np.testing.assert_allclose(nodes[0], [[0.0, 0.0, 0.0, 1.0]], atol=1e-9)


def test_shapes_and_dtypes_of_a_batch():
    p = WorldParams(num_uavs=5, num_nodes=10)
    o = observe(initial_state(np.arange(3, dtype=np.int64), p, np.float32), p)
    assert o.self_feat.shape == (3, 5, 4) and o.self_feat.dtype == np.float32
    assert o.node_feat.shape == (3, 5, 10, 5) and o.node_feat.dtype == np.float32
    assert o.node_mask.shape == (3, 5, 10) and o.node_mask.dtype == np.bool_
    assert o.comm_mask.shape == (3, 5, 5) and o.comm_mask.dtype == np.bool_


@pytest.mark.parametrize("obs", ["po", "fo"])
def test_uav_entities_fast_path_equals_the_plain_encoding(obs):
    """The batched env's matmul path of encode_uavs against the plain numpy encoding (float64)."""
    import torch

    from uavlink.world import WorldParams
    from uavlink.world.observation import encode_uav_pairs, encode_uavs, uav_sensing_mask

    p = WorldParams(obs=obs, obs_profile="sensed")
    g = np.random.default_rng(0)
    pos = g.uniform(0, 100, (4096, 5, 2))
    vel = g.uniform(-10, 10, (4096, 5, 2))
    feat_t, mask_t = encode_uavs(torch.tensor(pos, dtype=torch.float32), torch.tensor(vel, dtype=torch.float32), p)
    raw, dist = encode_uav_pairs(pos, vel, pos, vel, p)
    mask = uav_sensing_mask(dist, p)
    assert (mask_t.numpy() == mask).mean() > 0.9999  # a pair exactly at r_s may round either way
    both = mask_t.numpy() & mask
    np.testing.assert_allclose(feat_t.numpy()[both], raw[both], atol=2e-6)
    assert (feat_t.numpy()[~mask_t.numpy()] == 0).all() and not mask_t.numpy()[:, range(5), range(5)].any()
    if obs == "po":
        assert 0.05 < mask.mean() < 0.5  # some pairs within r_s, some not
