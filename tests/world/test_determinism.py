"""Determinism of the core, and numpy/torch agreement on a rollout."""

import numpy as np
import pytest
import torch

from uavlink.world import WorldParams, comm_graph, initial_state, observe, scenario_key, step

P = WorldParams(num_uavs=4, num_nodes=8)


def _rollout(keys, backend, dtype, steps=60):
    if backend == "torch":
        k = torch.tensor(keys, dtype=torch.int64)
    else:
        k = np.asarray(keys, dtype=np.int64)
    s = initial_state(k, P, dtype)
    rng = np.random.default_rng(1)  # the same action sequence for every rollout
    out = []
    for _ in range(steps):
        a = rng.uniform(-6, 6, (len(keys), P.num_uavs, 2))
        a = torch.tensor(a, dtype=dtype) if backend == "torch" else a.astype(dtype)
        s, stats, geom = step(s, a, P)
        o = observe(s, P, geom)
        snr, _ = comm_graph(s, P)
        to_np = (lambda x: x.numpy()) if backend == "torch" else np.asarray
        out.append(
            {
                "uav": to_np(s.uav_pos_m),
                "node": to_np(s.node_pos_m),
                "reward": to_np(stats.reward),
                "nodes": to_np(o.node_feat),
                "node_mask": to_np(o.node_mask),
                "comm_mask": to_np(o.comm_mask),
                "snr": to_np(snr),
            }
        )
    return out


KEYS = [scenario_key(s) for s in (0, 1, 2)]


def test_same_seed_same_rollout_different_seed_different():
    a = _rollout(KEYS, "numpy", np.float32)
    b = _rollout(KEYS, "numpy", np.float32)
    for x, y in zip(a, b):
        for name in x:
            assert np.array_equal(x[name], y[name]), name
    c = _rollout([scenario_key(s) for s in (3, 4, 5)], "numpy", np.float32)
    assert not np.allclose(a[-1]["uav"], c[-1]["uav"])
    assert not np.allclose(a[0]["node"], c[0]["node"])


def test_scenario_keys_differ_across_seeds_and_episodes():
    keys = {scenario_key(s, e) for s in range(50) for e in range(20)}
    assert len(keys) == 1000
    assert scenario_key(2**40 + 1) != scenario_key(1)


@pytest.mark.parametrize("dtype, atol", [("float64", 1e-9), ("float32", 2e-4)])
def test_numpy_and_torch_agree_on_a_rollout(dtype, atol):
    # Not bitwise: log/cos/sqrt in the shadowing and distances may round differently by an ulp.
    a = _rollout(KEYS, "numpy", getattr(np, dtype))
    b = _rollout(KEYS, "torch", getattr(torch, dtype))
    for t, (x, y) in enumerate(zip(a, b)):
        for name in ("uav", "node", "reward", "nodes", "snr"):
            np.testing.assert_allclose(
                x[name], y[name], rtol=0, atol=atol * (100 if name == "snr" else 1), err_msg=f"{name} at step {t}"
            )
        for name in ("node_mask", "comm_mask"):
            assert np.array_equal(x[name], y[name]), f"{name} at step {t}"
