"""The batched CPU fast paths (env throughput) against the plain paths.

``test_perf_equivalence.py`` checks the core against a loop reference and
the matmul gathers against plain broadcasting for the node features; this
file covers what the later fast paths added: the UAV entities in pair space
(sharing the channel's pair distances), the pooled result buffers, and the
numpy spellings of the small per-UAV and per-node updates.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uavlink.world import WorldParams, comm_graph, gather, initial_state, observe, rng, step

FIELDS = ("self_feat", "node_feat", "node_mask", "comm_mask", "uav_feat", "uav_mask", "pos_m")
STATE = ("uav_pos_m", "uav_vel_m_s", "node_pos_m", "node_wp_m", "node_speed_m_s", "key", "step")
STATS = ("nearest_m", "covered", "covering_uavs", "coverage", "overlap_rate", "reward")


def _rollout(p: WorldParams, batch: int, steps: int, seed: int = 0):
    keys = torch.tensor([rng.scenario_key(seed + b, 1) for b in range(batch)], dtype=torch.int64)
    g = torch.Generator().manual_seed(seed)
    s = initial_state(keys, p)
    out = []
    for _ in range(steps):
        a = (torch.rand((batch, p.num_uavs, 2), generator=g) * 2 - 1) * (1.5 * p.max_force_n)
        s, stats, geo = step(s, a, p)
        out.append((s, stats, geo, observe(s, p, geo)))
    return out


def _equal(a, b) -> bool:
    """Same values (a -0.0 may come out as +0.0 on the matmul paths), same dtype and shape."""
    return a.dtype == b.dtype and a.shape == b.shape and bool(torch.equal(a, b))


SENSED = dict(obs_profile="sensed")  # the UAV entities are computed (under 'paper' they are all zero)
CONFIGS = [
    WorldParams(**SENSED),
    WorldParams(obs="fo", **SENSED),
    WorldParams(comm="uc", **SENSED),
    WorldParams(num_uavs=3, num_nodes=6, **SENSED),
    WorldParams(num_uavs=4, num_nodes=7, area_m=25.0, sensing_radius_m=9.0, coverage_radius_m=6.0, **SENSED),
    WorldParams(),
]


@pytest.mark.parametrize(
    "p", CONFIGS, ids=lambda p: f"M{p.num_uavs}N{p.num_nodes}-{p.comm}-{p.obs}-A{p.area_m:g}-{p.obs_profile}"
)
def test_fast_path_equals_plain_path_everywhere(p: WorldParams, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every state, statistic, geometry and observation field (UAV entities included) of the
    batched CPU fast path equals the plain broadcast path, step by step."""
    batch = 1024
    fast = _rollout(p, batch, 25)
    monkeypatch.setattr(gather, "exact_cpu_matmul", lambda: False)
    plain = _rollout(p, batch, 25)
    for t, ((s1, st1, g1, o1), (s2, st2, g2, o2)) in enumerate(zip(fast, plain)):
        for f in STATE:
            assert _equal(getattr(s1, f), getattr(s2, f)), (t, f)
        for f in STATS:
            assert _equal(getattr(st1, f), getattr(st2, f)), (t, f)
        assert _equal(g1[0], g2[0]) and _equal(g1[1], g2[1]), t
        for f in FIELDS:
            assert _equal(getattr(o1, f), getattr(o2, f)), (t, f)
        assert o1.uav_feat.is_contiguous() and o1.node_feat.is_contiguous()
    # the rollout exercised what it should: sensed and unsensed UAVs, links up and down
    o = fast[-1][3]
    if not p.senses_uavs:  # the paper's profile: no UAV is an entity
        assert not o.uav_mask.any() and not o.uav_feat.any()
    elif p.obs == "po":
        assert 0.0 < o.uav_mask.float().mean() < 0.8
    if p.comm == "rc":
        assert 0.0 < o.comm_mask.float().mean() < 0.8


def test_uav_entities_share_the_channel_distances() -> None:
    """observe computes the UAV pair distances once: the channel's SNR and the UAV entities' distance
    feature come from the same numbers."""
    p = WorldParams(obs="fo", **SENSED)
    s, _, geo, o = _rollout(p, 1024, 5)[-1]
    snr, _ = comm_graph(s, p)
    dist = o.uav_feat[..., 4] * p.sensing_radius_m
    m = p.num_uavs
    off = ~torch.eye(m, dtype=torch.bool)
    # SNR is monotone in distance under the same shadowing: recompute it from the feature's distance
    from uavlink.world.channel import pair_shadowing_db, snr_db

    shadow = pair_shadowing_db(s.key, s.step, m, p.channel, dtype=torch.float32)
    again = snr_db(dist, p.channel, shadow)
    assert torch.allclose(again[:, off], snr[:, off], atol=1e-3)


def test_held_results_are_never_overwritten() -> None:
    """Result buffers are reused only when nothing refers to them: an observation (or a view, or a
    numpy array of it) that the caller keeps stays as it was while the env runs on."""
    p = WorldParams(**SENSED)
    keys = torch.arange(1024, dtype=torch.int64)
    s = initial_state(keys, p)
    s, _, geo = step(s, torch.zeros((1024, p.num_uavs, 2)), p)
    kept = observe(s, p, geo)
    want = {f: getattr(kept, f).clone() for f in FIELDS}
    kept_geo, geo_want = geo, (geo.dx.clone(), geo.dy.clone(), geo.dist.clone())
    view = kept.uav_feat[3]
    arr = observe(s, p, geo).node_feat.numpy()  # only a numpy array of this one survives
    arr_want = arr.copy()
    ptrs = set()
    g = torch.Generator().manual_seed(0)
    for _ in range(8):
        s, _, geo = step(s, (torch.rand((1024, p.num_uavs, 2), generator=g) * 2 - 1) * 5, p)
        o = observe(s, p, geo)
        ptrs.add(o.node_feat.data_ptr())
        assert o.node_feat.data_ptr() not in (kept.node_feat.data_ptr(), arr.ctypes.data)
        assert o.uav_feat.data_ptr() != kept.uav_feat.data_ptr()
        assert geo.dist.data_ptr() != kept_geo.dist.data_ptr()
        del o
    for f in FIELDS:
        assert torch.equal(getattr(kept, f), want[f]), f
    assert torch.equal(view, want["uav_feat"][3])
    np.testing.assert_array_equal(arr, arr_want)
    assert all(torch.equal(a, b) for a, b in zip((kept_geo.dx, kept_geo.dy, kept_geo.dist), geo_want))
    # and released results are reused (the pool works): a few buffers served 8 steps
    assert len(ptrs) <= gather.RESULT_POOL


def test_result_pool_off_allocates_fresh(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gather, "RESULT_POOL", 0)
    like = torch.empty(1)
    a = gather.result("t", (4,), like)
    ptr = a.data_ptr()
    del a
    b = gather.result("t", (4,), like)
    assert b.shape == (4,) and b.dtype == like.dtype
    assert len(getattr(gather._SCRATCH, "results", {}).get(("t", (4,), like.dtype, "cpu"), [])) == 0
    del b, ptr


def test_result_pool_skips_shared_memory() -> None:
    like = torch.empty(1)
    a = gather.result("shm", (8,), like)
    a.share_memory_()
    ptr = a.data_ptr()
    del a
    b = gather.result("shm", (8,), like)
    assert b.data_ptr() != ptr


def test_interleave_is_the_scaled_stack_bit_for_bit() -> None:
    import torch

    from uavlink.world import gather

    planes = torch.randn(5, 64, 5, 10, generator=torch.Generator().manual_seed(0))
    planes[:, 0] = -0.0  # masked slots of negative offsets: the broadcast form keeps -0.0
    scale = (1 / 30, 1 / 30, 0.25, 0.25, 1 / 30)
    want = torch.stack([planes[c] * scale[c] for c in range(5)], -1)
    for name in (None, "test_interleave"):
        got = gather.interleave(planes, scale, name=name)
        assert got.shape == (64, 5, 10, 5) and got.is_contiguous()
        assert torch.equal(got.view(torch.int32), want.view(torch.int32))


def test_paper_profile_uav_slots_are_fresh_zeros_each_step() -> None:
    """Under 'paper' the UAV slots come from pooled buffers: what a caller writes into one
    observation's slots never shows in a later observation, and a held one is never reused."""
    p = WorldParams()
    batch = 1024
    s = initial_state(torch.arange(batch, dtype=torch.int64), p)
    o = observe(s, p)
    held = o.uav_feat
    held.fill_(7.0)
    o.uav_mask.fill_(True)
    del o
    for _ in range(2 * gather.RESULT_POOL):
        o2 = observe(s, p)
        assert o2.uav_feat.shape == (batch, p.num_uavs, p.num_uavs, 5) and o2.uav_feat.dtype == torch.float32
        assert o2.uav_mask.dtype == torch.bool and o2.uav_mask.shape == (batch, p.num_uavs, p.num_uavs)
        assert not o2.uav_feat.any() and not o2.uav_mask.any()
        assert o2.uav_feat.data_ptr() != held.data_ptr()
        o2.uav_feat.fill_(3.0)
        o2.uav_mask.fill_(True)
    assert bool((held == 7.0).all())
