"""The inverse of the global-state position encoding lives beside the encoding."""

import numpy as np
import torch

from uavlink.world import WorldParams
from uavlink.world.observation import decode_global_positions_m, encode_global


def test_decode_inverts_encode_global_numpy_and_torch():
    p = WorldParams(area_m=80.0)
    rng = np.random.default_rng(3)
    uav = rng.uniform(0, 80, (4, 5, 2))
    nodes = rng.uniform(0, 80, (4, 7, 2))
    u, n = encode_global(uav, np.zeros_like(uav), nodes, np.ones_like(nodes), p)
    np.testing.assert_allclose(decode_global_positions_m(u, p), uav, atol=1e-9)
    np.testing.assert_allclose(decode_global_positions_m(n, p), nodes, atol=1e-9)
    ut, _ = encode_global(
        torch.tensor(uav),
        torch.zeros(4, 5, 2, dtype=torch.float64),
        torch.tensor(nodes),
        torch.zeros(4, 7, 2, dtype=torch.float64),
        p,
    )
    np.testing.assert_allclose(decode_global_positions_m(ut, p).numpy(), uav, atol=1e-9)


def test_decode_clips_to_the_area():
    p = WorldParams()
    feat = np.array([[1.0000001, -1.0000001, 0.0, 0.0]])
    xy = decode_global_positions_m(feat, p)
    assert xy[0, 0] == 100.0 and xy[0, 1] == 0.0
