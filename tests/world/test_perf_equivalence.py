"""The optimised world core equals a straightforward reference.

The reference below recomputes every quantity of a state with plain
python/numpy loops over envs, UAVs and nodes (the world, channel and observation of docs/explanation/design.md), so a
fast-path trick (uint32 hashing, matmul gathers, float masks, pair-space
channel) that changed a value shows up here. Also: numpy == torch, the
fast torch path == the plain broadcast path, and the benchmark's JSON.
"""

from __future__ import annotations

import io
import json
import math
from contextlib import redirect_stdout

import numpy as np
import pytest
import torch

from uavlink.world import WorldParams, comm_graph, gather, initial_state, observe, rng, step
from uavlink.world import xp as world_xp
from uavlink.world.channel import link_snr_db, pair_shadowing_db

# ---------------------------------------------------------------------------
# Reference: python loops, float64.


def _ref_hash(*keys: int) -> int:
    m32 = 0xFFFFFFFF

    def mix(x: int) -> int:
        x &= m32
        x ^= x >> 16
        x = (x * 0x21F0AAAD) & m32
        x ^= x >> 15
        x = (x * 0x735A2D97) & m32
        x ^= x >> 15
        return x

    h = mix(keys[0] + 0x9E3779B9)
    for k in keys[1:]:
        h = mix(h ^ ((k + 0x9E3779B9) & m32))
    return h


def _ref_uniform(h: int) -> float:
    return ((h >> 8) + 0.5) / 16777216.0


def _ref_shadow_db(key: int, t: int, i: int, j: int, p: WorldParams) -> float:
    h = _ref_hash(key, rng.STREAM_SHADOW, t, min(i, j), max(i, j))
    u1 = _ref_uniform(_ref_hash_fold(h, 0x51ED))
    u2 = _ref_uniform(_ref_hash_fold(h, 0xA5A5))
    return p.channel.shadow_sigma_db * math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def _ref_hash_fold(h: int, k: int) -> int:
    m32 = 0xFFFFFFFF
    x = h ^ ((k + 0x9E3779B9) & m32)
    x ^= x >> 16
    x = (x * 0x21F0AAAD) & m32
    x ^= x >> 15
    x = (x * 0x735A2D97) & m32
    x ^= x >> 15
    return x


def _ref_snr_db(d: float, shadow: float, p: WorldParams) -> float:
    ch = p.channel
    d = max(d, ch.ref_distance_m)
    pl = ch.fspl_ref_db + 10.0 * ch.n_ci * math.log10(d / ch.ref_distance_m) + shadow
    return ch.tx_power_dbm + ch.tx_gain_dbi + ch.rx_gain_dbi - pl - ch.noise_dbm


def _np(x):
    return x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _reference(state, p: WorldParams) -> dict[str, np.ndarray]:
    uav = _np(state.uav_pos_m).astype(np.float64)
    vel = _np(state.uav_vel_m_s).astype(np.float64)
    node = _np(state.node_pos_m).astype(np.float64)
    wp = _np(state.node_wp_m).astype(np.float64)
    speed = _np(state.node_speed_m_s).astype(np.float64)
    keys, steps = _np(state.key), _np(state.step)
    b_, m_, n_ = uav.shape[0], uav.shape[1], node.shape[1]
    out = {
        k: np.zeros(s)
        for k, s in [
            ("self", (b_, m_, 4)),
            ("feat", (b_, m_, n_, 5)),
            ("mask", (b_, m_, n_)),
            ("dist", (b_, m_, n_)),
            ("nearest", (b_, n_)),
            ("count", (b_, n_)),
            ("coverage", (b_,)),
            ("overlap", (b_,)),
            ("reward", (b_,)),
            ("snr", (b_, m_, m_)),
            ("node_vel", (b_, n_, 2)),
        ]
    }
    half = p.area_m / 2
    for b in range(b_):
        for j in range(n_):
            d = wp[b, j] - node[b, j]
            norm = math.hypot(*d)
            out["node_vel"][b, j] = d / norm * speed[b, j] if norm > 1e-9 else 0.0
        for i in range(m_):
            out["self"][b, i] = [
                (uav[b, i, 0] - half) / half,
                (uav[b, i, 1] - half) / half,
                vel[b, i, 0] / p.max_speed_m_s,
                vel[b, i, 1] / p.max_speed_m_s,
            ]
            for j in range(n_):
                off = node[b, j] - uav[b, i]
                dist = math.hypot(*off)
                out["dist"][b, i, j] = dist
                sensed = p.obs == "fo" or dist <= p.sensing_radius_m
                out["mask"][b, i, j] = sensed
                if sensed:
                    v = out["node_vel"][b, j]
                    out["feat"][b, i, j] = [
                        off[0] / p.sensing_radius_m,
                        off[1] / p.sensing_radius_m,
                        v[0] / p.node_speed_max_m_s,
                        v[1] / p.node_speed_max_m_s,
                        dist / p.sensing_radius_m,
                    ]
            for j in range(m_):
                if i == j:
                    out["snr"][b, i, j] = _ref_snr_db(0.0, 0.0, p)
                    continue
                d = math.hypot(*(uav[b, i] - uav[b, j]))
                out["snr"][b, i, j] = _ref_snr_db(d, _ref_shadow_db(int(keys[b]), int(steps[b]), i, j, p), p)
        covered = 0
        overlap = 0
        for j in range(n_):
            ds = out["dist"][b, :, j]
            out["nearest"][b, j] = ds.min()
            out["count"][b, j] = int((ds <= p.coverage_radius_m).sum())
            covered += ds.min() <= p.coverage_radius_m
            overlap += out["count"][b, j] > 1
        out["coverage"][b] = covered / n_
        out["overlap"][b] = overlap / covered if covered else 0.0
        out["reward"][b] = p.lambda_cov * covered / n_ - p.lambda_dist * out["nearest"][b].mean() / p.coverage_radius_m
    return out


def _rollout(p: WorldParams, batch: int, steps: int, backend: str, seed: int = 0):
    keys = np.asarray([rng.scenario_key(seed + b, 3) for b in range(batch)], dtype=np.int64)
    g = np.random.default_rng(seed)
    acts = g.uniform(-1.5 * p.max_force_n, 1.5 * p.max_force_n, (steps, batch, p.num_uavs, 2)).astype(np.float32)
    if backend == "torch":
        keys, acts = torch.from_numpy(keys), torch.from_numpy(acts)
    s = initial_state(keys, p)
    out = []
    for t in range(steps):
        s, stats, geo = step(s, acts[t], p)
        out.append((s, stats, geo))
    return out


CONFIGS = [
    WorldParams(),
    WorldParams(obs="fo"),
    WorldParams(comm="uc"),
    WorldParams(num_uavs=3, num_nodes=6),
    WorldParams(num_uavs=1, num_nodes=1),
    # Small area and sensing radius: many wall hits, waypoint arrivals and masked nodes.
    WorldParams(num_uavs=4, num_nodes=7, area_m=25.0, sensing_radius_m=9.0, coverage_radius_m=6.0),
]


@pytest.mark.parametrize("backend", ["numpy", "torch"])
@pytest.mark.parametrize("p", CONFIGS, ids=lambda p: f"M{p.num_uavs}N{p.num_nodes}-{p.comm}-{p.obs}-A{p.area_m:g}")
def test_core_matches_loop_reference(p: WorldParams, backend: str) -> None:
    for s, stats, geo in _rollout(p, batch=3, steps=40, backend=backend)[9::10]:
        ref = _reference(s, p)
        o = observe(s, p, geo)
        assert _np(o.node_mask).dtype == np.bool_ and _np(o.comm_mask).dtype == np.bool_
        np.testing.assert_allclose(_np(o.self_feat), ref["self"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(_np(o.node_feat), ref["feat"], rtol=1e-5, atol=2e-6)
        np.testing.assert_array_equal(_np(o.node_mask), ref["mask"].astype(bool))
        np.testing.assert_allclose(_np(geo[1]), ref["dist"], rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(_np(s.node_vel_m_s), ref["node_vel"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(_np(stats.nearest_m), ref["nearest"], rtol=1e-5, atol=1e-4)
        np.testing.assert_array_equal(_np(stats.covering_uavs), ref["count"])
        assert _np(stats.covering_uavs).dtype == np.int64
        np.testing.assert_array_equal(_np(stats.covered), ref["nearest"] <= p.coverage_radius_m)
        np.testing.assert_allclose(_np(stats.coverage), ref["coverage"], rtol=1e-6)
        np.testing.assert_allclose(_np(stats.overlap_rate), ref["overlap"], rtol=1e-6)
        np.testing.assert_allclose(_np(stats.reward), ref["reward"], rtol=1e-5, atol=1e-6)
        snr, adj = comm_graph(s, p)
        np.testing.assert_allclose(_np(snr), ref["snr"], rtol=1e-5, atol=1e-3)
        m = p.num_uavs
        want = (ref["snr"] >= p.channel.tau_db) if p.comm == "rc" else np.ones_like(ref["snr"], bool)
        want &= ~np.eye(m, dtype=bool)
        clear = np.abs(ref["snr"] - p.channel.tau_db) > 1e-3  # away from the threshold
        np.testing.assert_array_equal(_np(adj)[clear], want[clear])
        np.testing.assert_array_equal(_np(o.comm_mask), _np(adj))


@pytest.mark.parametrize("p", CONFIGS[:4], ids=lambda p: f"M{p.num_uavs}N{p.num_nodes}-{p.comm}-{p.obs}")
def test_numpy_equals_torch(p: WorldParams) -> None:
    """numpy and torch run the same code; only float32 sqrt/log/cos may differ in the last bit
    between the two libraries (as before the optimisation), so floats are compared to 1e-5."""
    a = _rollout(p, batch=4, steps=60, backend="numpy")
    b = _rollout(p, batch=4, steps=60, backend="torch")
    close = dict(rtol=1e-5, atol=1e-5)
    for (s1, st1, g1), (s2, st2, g2) in zip(a, b):
        for f in ("uav_pos_m", "uav_vel_m_s", "node_pos_m", "node_wp_m", "node_speed_m_s"):
            np.testing.assert_allclose(_np(getattr(s1, f)), _np(getattr(s2, f)), err_msg=f, **close)
        for f in ("key", "step"):
            np.testing.assert_array_equal(_np(getattr(s1, f)), _np(getattr(s2, f)), err_msg=f)
        for f in ("nearest_m", "coverage", "overlap_rate", "reward"):
            np.testing.assert_allclose(_np(getattr(st1, f)), _np(getattr(st2, f)), err_msg=f, **close)
        for f in ("covered", "covering_uavs"):
            np.testing.assert_array_equal(_np(getattr(st1, f)), _np(getattr(st2, f)), err_msg=f)
        o1, o2 = observe(s1, p, g1), observe(s2, p, g2)
        for f in ("self_feat", "node_feat"):
            np.testing.assert_allclose(_np(getattr(o1, f)), _np(getattr(o2, f)), err_msg=f, **close)
        np.testing.assert_array_equal(_np(o1.node_mask), _np(o2.node_mask))
        snr1, snr2 = _np(comm_graph(s1, p)[0]), _np(comm_graph(s2, p)[0])
        np.testing.assert_allclose(snr1, snr2, rtol=0, atol=1e-4)
        clear = np.abs(snr1 - p.channel.tau_db) > 1e-3
        np.testing.assert_array_equal(_np(o1.comm_mask)[clear], _np(o2.comm_mask)[clear])


def test_uint32_hash_equals_int64_hash() -> None:
    g = np.random.default_rng(5)
    k = g.integers(0, 2**32, 500, dtype=np.int64)
    t = g.integers(0, 10**6, 500, dtype=np.int64)
    ref = rng.hash_keys(k, rng.STREAM_SHADOW, t, 3)
    np.testing.assert_array_equal(rng.hash_keys_u32(k, rng.STREAM_SHADOW, t, 3).astype(np.int64), ref)
    np.testing.assert_array_equal(
        rng.hash_keys_u32(torch.from_numpy(k), rng.STREAM_SHADOW, torch.from_numpy(t), 3).astype(np.int64), ref
    )
    assert int(rng.hash_keys_u32(7, 1, 2)) == int(rng.hash_keys(7, 1, 2)) == _ref_hash(7, 1, 2)
    assert [_ref_hash(int(a), rng.STREAM_SHADOW, int(b), 3) for a, b in zip(k[:20], t[:20])] == ref[:20].tolist()
    # the int64 path on torch gives the same bits too (it is what accelerators use)
    np.testing.assert_array_equal(
        rng.hash_keys(torch.from_numpy(k), rng.STREAM_SHADOW, torch.from_numpy(t), 3).numpy(), ref
    )


def test_pair_shadowing_matches_scalar_draws() -> None:
    p = WorldParams()
    keys = np.asarray([11, 12], np.int64)
    steps = np.asarray([0, 7], np.int64)
    x = pair_shadowing_db(keys, steps, 4, p.channel, dtype=np.float64)
    xt = pair_shadowing_db(torch.from_numpy(keys), torch.from_numpy(steps), 4, p.channel, dtype=torch.float64)
    for b in range(2):
        for i in range(4):
            for j in range(4):
                want = 0.0 if i == j else _ref_shadow_db(int(keys[b]), int(steps[b]), i, j, p)
                assert x[b, i, j] == pytest.approx(want, abs=1e-9)
                assert float(xt[b, i, j]) == pytest.approx(want, abs=1e-9)


def test_link_snr_3d_positions_use_3d_distance() -> None:
    p = WorldParams()
    pos = np.asarray([[[0.0, 0.0, 0.0], [3.0, 4.0, 12.0]]])
    no_shadow = p.channel.__class__(shadow_sigma_db=0.0)
    snr = link_snr_db(pos, np.asarray([1], np.int64), np.asarray([0], np.int64), no_shadow)
    assert snr[0, 0, 1] == pytest.approx(_ref_snr_db(13.0, 0.0, p))


@pytest.mark.parametrize("obs", ["po", "fo"])
def test_fast_torch_path_equals_plain_path(obs: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The matmul gathers (CPU torch, many pairs) give the same values as plain broadcasting."""
    p = WorldParams(obs=obs)
    batch = 1024  # above the matmul thresholds for every gather
    assert batch * p.num_uavs * 2 >= gather.MIN_ELEMENTS
    calls = []
    real_mm = gather._mm
    monkeypatch.setattr(gather, "_mm", lambda *a, **k: calls.append(1) or real_mm(*a, **k))
    fast = _rollout(p, batch, 12, "torch")
    s, stats, geo = fast[-1]
    o_fast = observe(s, p, geo)
    assert calls, "the matmul gathers did not run"
    monkeypatch.setattr(gather, "exact_cpu_matmul", lambda: False)
    calls.clear()
    plain = _rollout(p, batch, 12, "torch")
    s2, stats2, geo2 = plain[-1]
    o_plain = observe(s2, p, geo2)
    assert not calls
    for f in ("uav_pos_m", "uav_vel_m_s", "node_pos_m", "node_wp_m", "node_speed_m_s"):
        assert torch.equal(getattr(s, f), getattr(s2, f)), f
    assert torch.equal(geo[0], geo2[0]) and torch.equal(geo[1], geo2[1])
    for f in ("nearest_m", "covered", "covering_uavs", "coverage", "overlap_rate", "reward"):
        assert torch.equal(getattr(stats, f), getattr(stats2, f)), f
    for f in ("self_feat", "node_feat", "node_mask", "comm_mask"):
        assert torch.equal(getattr(o_fast, f), getattr(o_plain, f)), f
    assert o_fast.node_feat.is_contiguous() and o_fast.node_feat.shape == (batch, 5, 10, 5)


def test_matmul_tricks_off_under_reduced_precision(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch, "get_float32_matmul_precision", lambda: "high")
    assert not world_xp.exact_cpu_matmul()


def test_observe_accepts_plain_geometry_pair() -> None:
    p = WorldParams()
    s, _, geo = _rollout(p, 2, 3, "torch")[-1]
    offset, dist = geo
    assert offset.shape == (2, 5, 10, 2) and dist.shape == (2, 5, 10)
    a, b = observe(s, p, (offset, dist)), observe(s, p)
    assert torch.equal(a.node_feat, b.node_feat) and torch.equal(a.comm_mask, b.comm_mask)


def test_bench_env_json() -> None:
    from uavlink.cli import main

    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["bench", "env", "--json", "--steps", "3", "--repeats", "1"])
    assert rc == 0
    out = json.loads(buf.getvalue())  # exactly one JSON object on stdout
    assert {"bench", "config", "results", "ratio_vs_vmas", "targets", "vmas_available"} <= set(out)
    rows = out["results"]
    ours = {r["batch"] for r in rows if r["impl"] == "uavlink-torch"}
    assert ours == {1, 64, 1024, 4096}
    assert any(r["impl"] == "uavlink-numpy" and r["batch"] == 1 for r in rows)
    for r in rows:
        assert r["agent_steps_per_s"] > 0 and r["ms_per_step"] > 0 and r["steps_timed"] == 3
    if out["vmas_available"]:
        assert set(out["ratio_vs_vmas"]) == {"1", "64", "1024", "4096"}
        assert {r["batch"] for r in rows if r["impl"] == "vmas-dispersion"} == {1, 64, 1024, 4096}
