"""The 60 GHz channel (design.md#channel) against values worked out by hand."""

import math

import numpy as np
import pytest
import torch

from uavlink.world import ChannelParams, WorldParams, channel, comm_graph, initial_state
from uavlink.world.channel import adjacency, pair_shadowing_db, pair_shadowing_db_pairs, shadowing_db, snr_db

# The design constants, written out again here so the test does not trust params.py.
F_C_HZ = 60.48e9
C_M_S = 299_792_458.0
N_CI = 2.25
P_T_DBM, G_T_DBI, G_R_DBI = 20.0, 10.0, 10.0
TAU_DB = 10.0
# P_n = -174 + 10 log10(2.16e9) + 10 = -174 + 93.345 + 10 = -70.655 dBm
P_N_DBM = -174.0 + 10.0 * math.log10(2.16e9) + 10.0
# PL_FS(1 m) = 20 log10(4 pi 60.48e9 / c) = 20 log10(2535.1) = 68.080 dB
FSPL_1M_DB = 20.0 * math.log10(4.0 * math.pi * F_C_HZ / C_M_S)


def hand_snr_db(d_m: float) -> float:
    return P_T_DBM + G_T_DBI + G_R_DBI - (FSPL_1M_DB + 10.0 * N_CI * math.log10(max(d_m, 1.0))) - P_N_DBM


NO_SHADOW = ChannelParams(shadow_sigma_db=0.0)

# SNR(1 m) = 40 - 68.080 + 70.655 = 42.575 dB; each decade costs 22.5 dB; a doubling 22.5*0.30103 = 6.773 dB.
HAND_VALUES = [
    (0.5, 42.575),  # clamped to d_0 = 1 m
    (1.0, 42.575),
    (2.0, 35.802),
    (10.0, 20.075),
    (28.04, 10.000),  # the link range: 10^((42.575 - 10) / 22.5) = 10^1.4478 = 28.04 m
    (100.0, -2.425),
]


def test_spec_constants():
    assert P_N_DBM == pytest.approx(-70.66, abs=0.005)
    assert FSPL_1M_DB == pytest.approx(68.08, abs=0.005)
    assert NO_SHADOW.noise_dbm == pytest.approx(P_N_DBM, abs=1e-9)
    assert NO_SHADOW.fspl_ref_db == pytest.approx(FSPL_1M_DB, abs=1e-9)


@pytest.mark.parametrize("d_m, expected_db", HAND_VALUES)
def test_snr_at_distances(d_m, expected_db):
    assert hand_snr_db(d_m) == pytest.approx(expected_db, abs=1e-3)
    got = float(snr_db(np.array([d_m]), NO_SHADOW)[0])
    assert got == pytest.approx(expected_db, abs=1e-3)
    got_t = float(snr_db(torch.tensor([d_m], dtype=torch.float64), NO_SHADOW)[0])
    assert got_t == pytest.approx(expected_db, abs=1e-3)


def test_link_range_is_28_m():
    assert NO_SHADOW.nominal_range_m == pytest.approx(28.04, abs=0.01)
    assert 10 ** ((hand_snr_db(1.0) - TAU_DB) / (10 * N_CI)) == pytest.approx(28.04, abs=0.01)


def _state_with_uavs(xy, p, key=7, step=0):
    s = initial_state(np.array([key], dtype=np.int64), p, np.float64)
    return s.replace(uav_pos_m=np.asarray(xy, dtype=np.float64)[None], step=np.array([step], dtype=np.int64))


def test_rc_adjacency_thresholds_at_link_range():
    p = WorldParams(num_uavs=3, channel=NO_SHADOW)
    # UAV 0 at the origin of a line; UAV 1 at 27.9 m (in range), UAV 2 at 28.2 m (out of range of 0),
    # and 1 and 2 are 0.3 m apart.
    snr, adj = comm_graph(_state_with_uavs([[10, 50], [37.9, 50], [38.2, 50]], p), p)
    assert snr[0, 0, 1] == pytest.approx(hand_snr_db(27.9), abs=1e-6)
    assert snr[0, 0, 2] == pytest.approx(hand_snr_db(28.2), abs=1e-6)
    assert adj[0].tolist() == [[False, True, False], [True, False, True], [False, True, False]]
    uc = p.replace(comm="uc")
    _, adj_uc = comm_graph(_state_with_uavs([[0, 0], [100, 100], [0, 100]], uc), uc)
    assert adj_uc[0].tolist() == [[False, True, True], [True, False, True], [True, True, False]]


def test_adjacency_is_snr_at_least_tau():
    ch = ChannelParams()
    snr = np.array([[[0.0, 10.0, 9.999], [10.0, 0.0, 30.0], [9.999, 30.0, 0.0]]])
    assert adjacency(snr, ch, "rc")[0].tolist() == [[False, True, False], [True, False, True], [False, True, False]]


def test_pair_matrix_equals_pair_draws_and_is_symmetric():
    ch = ChannelParams()
    m = 6
    keys = np.array([11, 12345, 2**31 + 5], dtype=np.int64)
    steps = np.array([0, 17, 199], dtype=np.int64)
    mat = pair_shadowing_db(keys, steps, m, ch, dtype=np.float64)
    assert mat.shape == (3, m, m)
    for b in range(3):
        for i in range(m):
            assert mat[b, i, i] == 0.0
            for j in range(m):
                if i != j:
                    # An independent computation of the same pair, in either order, gives the same value.
                    x_ij = float(
                        shadowing_db(np.int64(keys[b]), np.int64(steps[b]), np.int64(i), np.int64(j), ch, np.float64)
                    )
                    x_ji = float(
                        shadowing_db(np.int64(keys[b]), np.int64(steps[b]), np.int64(j), np.int64(i), ch, np.float64)
                    )
                    assert mat[b, i, j] == pytest.approx(x_ij, abs=1e-12)
                    assert x_ij == x_ji
    assert np.array_equal(mat, np.swapaxes(mat, -1, -2))
    # The torch backend computes the same draws (same integer hash; the float maths may differ by an ulp).
    mat_t = pair_shadowing_db(torch.tensor(keys), torch.tensor(steps), m, ch, dtype=torch.float64)
    np.testing.assert_allclose(mat_t.numpy(), mat, rtol=0, atol=1e-9)
    # Different steps give different draws.
    assert not np.allclose(pair_shadowing_db(keys, steps + 1, m, ch, dtype=np.float64), mat)


def test_comm_graph_uses_the_shared_shadowing():
    p = WorldParams(num_uavs=4)
    s = _state_with_uavs([[10, 10], [20, 15], [30, 10], [15, 30]], p, key=99, step=42)
    snr, _ = comm_graph(s, p)
    for i in range(4):
        for j in range(4):
            if i != j:
                d = math.dist(s.uav_pos_m[0, i], s.uav_pos_m[0, j])
                x = float(shadowing_db(np.int64(99), np.int64(42), np.int64(i), np.int64(j), p.channel, np.float64))
                assert snr[0, i, j] == pytest.approx(hand_snr_db(d) - x, abs=1e-9)


def test_shadowing_statistics():
    ch = ChannelParams()
    n = 40_000
    keys = np.arange(n, dtype=np.int64) * 7919 + 3
    x01 = shadowing_db(keys, np.int64(5), np.int64(0), np.int64(1), ch, np.float64)
    x02 = shadowing_db(keys, np.int64(5), np.int64(0), np.int64(2), ch, np.float64)
    x01_next = shadowing_db(keys, np.int64(6), np.int64(0), np.int64(1), ch, np.float64)
    # Standard errors: mean 3.56/sqrt(n) = 0.018 dB, std 3.56/sqrt(2n) = 0.013 dB.
    assert abs(float(x01.mean())) < 0.08
    assert float(x01.std()) == pytest.approx(3.56, abs=0.06)
    # Independent across pairs and across steps (|corr| standard error 1/sqrt(n) = 0.005).
    assert abs(float(np.corrcoef(x01, x02)[0, 1])) < 0.03
    assert abs(float(np.corrcoef(x01, x01_next)[0, 1])) < 0.03
    # Roughly Gaussian tails: P(|X| > 2 sigma) = 0.0455.
    assert float(np.mean(np.abs(x01) > 2 * 3.56)) == pytest.approx(0.0455, abs=0.006)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_one_env_shadow_blocks_equal_the_per_step_draw(dtype, monkeypatch: pytest.MonkeyPatch) -> None:
    """One numpy env draws its shadowing a block of steps at a time: each step's values are the
    per-step draw's bit for bit, across block edges, keys and shapes ((1,), and scalar arrays)."""
    ch = ChannelParams()
    steps = list(range(0, 5)) + list(range(250, 262)) + [511, 512, 1000, 70_000]
    cases = [(np.array([k], dtype=np.int64), np.array([t], dtype=np.int64)) for k in (0, 7, 2**31 + 5) for t in steps]
    cases += [(np.int64(123), np.int64(t)) for t in (0, 255, 256)]
    blocked = [pair_shadowing_db_pairs(k, t, 5, ch, np.empty(0, dtype)) for k, t in cases]
    monkeypatch.setattr(channel, "SHADOW_BLOCK_STEPS", 0)
    for (k, t), got in zip(cases, blocked):
        want = pair_shadowing_db_pairs(k, t, 5, ch, np.empty(0, dtype))
        assert got.dtype == want.dtype and got.shape == want.shape and got.flags.writeable, (k, t)
        assert np.array_equal(got, want), (k, t)
