"""Tests for policy.milp, the static max-coverage reference (design.md#milp-reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from policy.milp import (
    MilpResult,
    brute_force_max_coverage,
    candidate_grid,
    coverage_bound_over_snapshots,
    coverage_matrix,
    greedy_max_coverage,
    reduce_columns,
    solve_max_coverage,
)

COARSE = 10.0  # 11 x 11 = 121 sites: small enough to enumerate raw sites


def _nodes(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.0, 100.0, size=(n, 2))


def _recheck(res: MilpResult, nodes: np.ndarray, r_cov: float) -> None:
    """The reported placement really achieves the reported coverage."""
    assert res.sites_xy.shape[1] == 2
    d = np.linalg.norm(nodes[:, None, :] - res.sites_xy[None, :, :], axis=2)
    covered = (d <= r_cov + 1e-9).any(axis=1)
    np.testing.assert_array_equal(covered, res.covered)
    assert res.num_covered == int(covered.sum())


# --------------------------------------------------------------------------
# Grid and columns
# --------------------------------------------------------------------------


def test_candidate_grid_default_includes_borders() -> None:
    g = candidate_grid()
    assert g.shape == (51 * 51, 2)
    assert g.min() == 0.0 and g.max() == 100.0
    xs = np.unique(g[:, 0])
    np.testing.assert_allclose(np.diff(xs), 2.0)
    for corner in ([0, 0], [100, 0], [0, 100], [100, 100]):
        assert np.any(np.all(g == corner, axis=1))


def test_candidate_grid_non_multiple_spacing_still_reaches_border() -> None:
    g = candidate_grid(100.0, 3.0)
    xs = np.unique(g[:, 0])
    assert xs[0] == 0.0 and xs[-1] == 100.0
    assert np.all(np.diff(xs) <= 3.0 + 1e-12)


def test_reduce_columns_merges_duplicates_and_drops_empty() -> None:
    rng = np.random.default_rng(3)
    nodes = _nodes(rng, 10)
    grid = candidate_grid()
    cover = coverage_matrix(nodes, grid, 12.0)
    red = reduce_columns(cover, grid, "dedup")
    # No empty column, no duplicate column.
    assert red.cover.any(axis=1).all()
    assert np.unique(red.cover, axis=0).shape[0] == red.num_after
    # Every non-empty site maps to a class with exactly its node set;
    # every empty site is dropped.
    empty = ~cover.any(axis=1)
    assert np.all(red.class_of_site[empty] == -1)
    ne = np.flatnonzero(~empty)
    np.testing.assert_array_equal(red.cover[red.class_of_site[ne]], cover[ne])
    # Representatives belong to their own class.
    np.testing.assert_array_equal(red.class_of_site[red.site_ids], np.arange(red.num_after))
    # The whole point: thousands of sites collapse to a few dozen columns.
    assert red.num_before == 2601
    assert red.num_after < 200


def test_reduce_columns_dominance_keeps_only_maximal_sets() -> None:
    rng = np.random.default_rng(4)
    nodes = _nodes(rng, 10)
    grid = candidate_grid()
    cover = coverage_matrix(nodes, grid, 12.0)
    full = reduce_columns(cover, grid, "dedup")
    red = reduce_columns(cover, grid, "dominance")
    assert red.num_after <= full.num_after
    c = red.cover
    for a in range(c.shape[0]):
        for b in range(c.shape[0]):
            if a != b:
                assert not (np.all(c[a] <= c[b]) and c[a].sum() < c[b].sum())
    # Every dedup column is contained in some kept maximal column.
    for row in full.cover:
        assert np.any(np.all(row <= c, axis=1))


# --------------------------------------------------------------------------
# Exactness: MILP == brute force, reduction preserves the optimum
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(12))
def test_milp_matches_brute_force_on_raw_sites(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 7))
    m = int(rng.integers(1, 3))
    r = float(rng.choice([10.0, 12.0, 15.0]))
    nodes = _nodes(rng, n)
    w = rng.uniform(0.1, 2.0, size=n) if seed % 2 else None
    milp_res = solve_max_coverage(nodes, m, r, spacing_m=COARSE, weights=w)
    # Brute force over the raw 121 sites: independent of the reduction code.
    bf = brute_force_max_coverage(nodes, m, r, spacing_m=COARSE, weights=w, reduction="none")
    assert milp_res.status == "optimal"
    assert milp_res.objective == pytest.approx(bf.objective, abs=1e-9)
    assert milp_res.coverage == pytest.approx(bf.coverage, abs=1e-9)
    _recheck(milp_res, nodes, r)
    assert milp_res.sites_xy.shape == (m, 2)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    pts=st.lists(
        st.tuples(st.floats(0, 100, allow_nan=False), st.floats(0, 100, allow_nan=False)),
        min_size=1,
        max_size=6,
    ),
    m=st.integers(1, 2),
    r=st.sampled_from([8.0, 12.0, 20.0]),
)
def test_milp_matches_brute_force_hypothesis(pts: list[tuple[float, float]], m: int, r: float) -> None:
    nodes = np.asarray(pts, dtype=np.float64)
    milp_res = solve_max_coverage(nodes, m, r, spacing_m=COARSE)
    bf = brute_force_max_coverage(nodes, m, r, spacing_m=COARSE, reduction="none")
    assert milp_res.num_covered == bf.num_covered
    _recheck(milp_res, nodes, r)


@pytest.mark.parametrize("seed", range(8))
def test_milp_alpha_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 6))
    m = int(rng.integers(1, 3))
    alpha = float(rng.choice([0.005, 0.02, 0.05]))
    nodes = _nodes(rng, n)
    xy0 = _nodes(rng, m)
    w = rng.uniform(0.5, 2.0, size=n)
    res = solve_max_coverage(nodes, m, 12.0, spacing_m=COARSE, alpha=alpha, uav_xy0=xy0, weights=w)
    bf = brute_force_max_coverage(
        nodes, m, 12.0, spacing_m=COARSE, alpha=alpha, uav_xy0=xy0, weights=w, reduction="none"
    )
    assert res.status == "optimal"
    assert res.objective == pytest.approx(bf.objective, abs=1e-7)
    # The reported objective is consistent with the reported placement.
    reloc = np.linalg.norm(res.sites_xy - xy0, axis=1).sum()
    assert res.relocation_m == pytest.approx(reloc)
    assert res.objective == pytest.approx(w[res.covered].sum() - alpha * reloc)


@pytest.mark.parametrize("seed", range(4))
def test_column_reduction_preserves_optimum_alpha0(seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    m, n = [(3, 6), (5, 10), (2, 8), (4, 12)][seed]
    nodes = _nodes(rng, n)
    results = {red: solve_max_coverage(nodes, m, 12.0, reduction=red) for red in ("none", "dedup", "dominance")}
    objs = {k: v.objective for k, v in results.items()}
    assert len(set(objs.values())) == 1, objs
    assert results["none"].num_columns_after == 2601
    assert results["dominance"].num_columns_after <= results["dedup"].num_columns_after < 2601


@pytest.mark.parametrize("seed", range(3))
def test_column_reduction_preserves_optimum_alpha_positive(seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    m, n = 3, 6
    nodes = _nodes(rng, n)
    xy0 = _nodes(rng, m)
    objs = {
        red: solve_max_coverage(nodes, m, 12.0, spacing_m=5.0, alpha=0.02, uav_xy0=xy0, reduction=red)
        for red in ("none", "dedup", "dominance")
    }
    vals = [r.objective for r in objs.values()]
    assert max(vals) - min(vals) < 1e-7, vals
    assert objs["dominance"].num_columns_after < objs["none"].num_columns_after


# --------------------------------------------------------------------------
# Greedy
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(15))
def test_greedy_never_beats_milp(seed: int) -> None:
    rng = np.random.default_rng(400 + seed)
    m = int(rng.integers(1, 6))
    n = int(rng.integers(1, 13))
    nodes = _nodes(rng, n)
    w = rng.uniform(0.0, 1.0, size=n) + 0.01
    g = greedy_max_coverage(nodes, m, 12.0, weights=w)
    opt = solve_max_coverage(nodes, m, 12.0, weights=w)
    assert g.objective <= opt.objective + 1e-9
    assert g.sites_xy.shape == (m, 2)
    _recheck(g, nodes, 12.0)


def test_greedy_is_strictly_worse_on_the_classic_trap() -> None:
    # A middle site covers the 4 central nodes; greedy takes it and then can
    # add only one outer node. Two flanking sites cover all 6.
    nodes = np.array([[24, 50], [44, 49], [44, 51], [56, 49], [56, 51], [76, 50]], dtype=float)
    g = greedy_max_coverage(nodes, 2, 12.0)
    opt = solve_max_coverage(nodes, 2, 12.0)
    assert g.num_covered == 5
    assert opt.num_covered == 6
    assert opt.coverage == 1.0


# --------------------------------------------------------------------------
# Relocation penalty
# --------------------------------------------------------------------------


def test_alpha_uav_stays_when_gain_below_penalty() -> None:
    # One node at (50, 50); UAV at (10, 50). The nearest covering grid site
    # is (38, 50), 28 m away, so moving pays iff w > 28 * alpha.
    nodes = np.array([[50.0, 50.0]])
    xy0 = np.array([[10.0, 50.0]])
    stay = solve_max_coverage(nodes, 1, 12.0, alpha=0.05, uav_xy0=xy0)  # 1.4 > 1
    np.testing.assert_allclose(stay.sites_xy, xy0)
    assert stay.num_covered == 0
    assert stay.objective == pytest.approx(0.0)
    assert stay.relocation_m == pytest.approx(0.0)


def test_alpha_uav_moves_when_gain_above_penalty() -> None:
    nodes = np.array([[50.0, 50.0]])
    xy0 = np.array([[10.0, 50.0]])
    move = solve_max_coverage(nodes, 1, 12.0, alpha=0.02, uav_xy0=xy0)  # 0.56 < 1
    np.testing.assert_allclose(move.sites_xy, [[38.0, 50.0]])
    assert move.num_covered == 1
    assert move.relocation_m == pytest.approx(28.0)
    assert move.objective == pytest.approx(1.0 - 0.02 * 28.0)
    # A heavier node flips the "stay" case: 3 > 28 * 0.05.
    heavy = solve_max_coverage(nodes, 1, 12.0, alpha=0.05, uav_xy0=xy0, weights=[3.0])
    assert heavy.num_covered == 1
    assert heavy.objective == pytest.approx(3.0 - 0.05 * 28.0)


def test_alpha_the_nearer_uav_moves() -> None:
    nodes = np.array([[50.0, 50.0]])
    xy0 = np.array([[90.0, 50.0], [20.0, 50.0]])  # UAV 1 is 18 m from a site, UAV 0 is 28 m
    res = solve_max_coverage(nodes, 2, 12.0, alpha=0.02, uav_xy0=xy0)
    np.testing.assert_allclose(res.sites_xy[0], xy0[0])
    np.testing.assert_allclose(res.sites_xy[1], [38.0, 50.0])
    assert res.relocation_m == pytest.approx(18.0)


def test_alpha_zero_with_starts_assigns_by_distance() -> None:
    # One cluster; UAV 1 already sits on a covering grid site. With alpha = 0
    # and starts given, the Hungarian assignment keeps it there and leaves
    # the useless extra UAV where it is.
    rng = np.random.default_rng(9)
    nodes = np.array([30.0, 70.0]) + rng.uniform(-3, 3, size=(5, 2))
    xy0 = np.array([[90.0, 10.0], [30.0, 70.0]])
    res = solve_max_coverage(nodes, 2, 12.0, uav_xy0=xy0)
    assert res.coverage == 1.0
    assert res.relocation_m == pytest.approx(0.0)
    np.testing.assert_allclose(res.sites_xy, xy0)


# --------------------------------------------------------------------------
# Degenerate and bad inputs
# --------------------------------------------------------------------------


def test_single_cluster_is_fully_covered_by_one_uav() -> None:
    rng = np.random.default_rng(11)
    nodes = np.array([62.0, 17.0]) + rng.uniform(-5, 5, size=(20, 2))
    for fn in (solve_max_coverage, greedy_max_coverage):
        res = fn(nodes, 1, 12.0)
        assert res.coverage == 1.0
        assert res.covered.all()
        _recheck(res, nodes, 12.0)


def test_corner_nodes_are_reachable() -> None:
    nodes = np.array([[0.0, 0.0], [100.0, 100.0], [0.0, 100.0], [100.0, 0.0]])
    assert solve_max_coverage(nodes, 4, 12.0).coverage == 1.0


def test_more_uavs_than_useful_sites() -> None:
    nodes = np.array([[50.0, 50.0], [51.0, 50.0]])
    res = solve_max_coverage(nodes, 5, 12.0)
    assert res.coverage == 1.0
    assert res.sites_xy.shape == (5, 2)


_GOOD = np.array([[10.0, 10.0], [20.0, 20.0]])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(nodes_xy=np.zeros((3, 3)), num_uavs=1), "nodes_xy"),
        (dict(nodes_xy=np.zeros((0, 2)), num_uavs=1), "nodes_xy"),
        (dict(nodes_xy=np.array([[np.nan, 1.0]]), num_uavs=1), "NaN"),
        (dict(nodes_xy=np.array([[-50.0, 1.0]]), num_uavs=1), "outside the area"),
        (dict(nodes_xy=_GOOD, num_uavs=0), "num_uavs"),
        (dict(nodes_xy=_GOOD, num_uavs=1.5), "num_uavs"),
        (dict(nodes_xy=_GOOD, num_uavs=1, r_cov_m=-1.0), "r_cov_m"),
        (dict(nodes_xy=_GOOD, num_uavs=1, r_cov_m=float("nan")), "r_cov_m"),
        (dict(nodes_xy=_GOOD, num_uavs=1, spacing_m=0.0), "spacing_m"),
        (dict(nodes_xy=_GOOD, num_uavs=1, alpha=-0.1), "alpha"),
        (dict(nodes_xy=_GOOD, num_uavs=1, alpha=0.1), "uav_xy0"),
        (dict(nodes_xy=_GOOD, num_uavs=2, alpha=0.1, uav_xy0=np.zeros((1, 2))), "uav_xy0"),
        (dict(nodes_xy=_GOOD, num_uavs=1, weights=[1.0]), "weights"),
        (dict(nodes_xy=_GOOD, num_uavs=1, weights=[1.0, -1.0]), "weights"),
        (dict(nodes_xy=_GOOD, num_uavs=1, weights=[0.0, 0.0]), "weights"),
        (dict(nodes_xy=_GOOD, num_uavs=1, reduction="fancy"), "reduction"),
        (dict(nodes_xy=_GOOD, num_uavs=1, time_limit_s=0), "time_limit_s"),
    ],
)
def test_bad_inputs_raise_value_error(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        solve_max_coverage(**kwargs)


def test_bad_inputs_other_entry_points() -> None:
    with pytest.raises(ValueError, match="num_uavs"):
        greedy_max_coverage(_GOOD, 0)
    with pytest.raises(ValueError, match="r_cov_m"):
        brute_force_max_coverage(_GOOD, 1, -2.0)
    with pytest.raises(ValueError, match="combinations"):
        brute_force_max_coverage(_nodes(np.random.default_rng(0), 6), 3, 12.0, reduction="none")
    with pytest.raises(ValueError, match="node_snapshots"):
        coverage_bound_over_snapshots(np.zeros((4, 2)), 1)
    with pytest.raises(ValueError, match="uav_xy0"):
        coverage_bound_over_snapshots(np.full((2, 3, 2), 5.0), 2, alpha=0.1, uav_xy0=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="spacing_m"):
        candidate_grid(100.0, -1.0)


# --------------------------------------------------------------------------
# Snapshot bound and design.md#milp-reference: table
# --------------------------------------------------------------------------


def test_snapshot_bound_shapes_progress_and_consistency() -> None:
    rng = np.random.default_rng(21)
    snaps = rng.uniform(0, 100, size=(2, 3, 6, 2))  # [E, T, N, 2]
    calls: list[tuple[int, int]] = []
    b = coverage_bound_over_snapshots(snaps, 3, 12.0, progress=lambda d, t: calls.append((d, t)))
    assert b.per_snapshot.shape == (2, 3)
    assert calls == [(i, 6) for i in range(1, 7)]
    assert b.num_solves == 6 and b.all_optimal
    direct = [solve_max_coverage(snaps[e, t], 3, 12.0).coverage for e in range(2) for t in range(3)]
    np.testing.assert_allclose(b.per_snapshot.ravel(), direct)
    assert b.mean_coverage == pytest.approx(float(np.mean(direct)))
    assert b.ms_per_solve > 0


def test_snapshot_bound_alpha_with_per_snapshot_starts() -> None:
    rng = np.random.default_rng(22)
    snaps = rng.uniform(0, 100, size=(4, 5, 2))
    xy0 = rng.uniform(0, 100, size=(4, 2, 2))
    b0 = coverage_bound_over_snapshots(snaps, 2, 12.0)
    b = coverage_bound_over_snapshots(snaps, 2, 12.0, alpha=0.01, uav_xy0=xy0)
    assert b.per_snapshot.shape == (4,)
    # The penalty can only reduce the coverage that is worth buying.
    assert np.all(b.per_snapshot <= b0.per_snapshot + 1e-12)


# design.md#milp-reference: uniform static nodes, optimal coverage on a 2 m grid.
_SPEC_TABLE = {
    (3, 6, 10.0): 0.69,
    (3, 6, 12.0): 0.75,
    (3, 6, 15.0): 0.83,
    (5, 10, 10.0): 0.81,
    (5, 10, 12.0): 0.87,
    (5, 10, 15.0): 0.95,
}


@pytest.mark.slow
@pytest.mark.parametrize(("m", "n", "r"), [(3, 6, 12.0), (5, 10, 12.0)])
def test_spec_table_default_radius(m: int, n: int, r: float) -> None:
    rng = np.random.default_rng(2024 + m)
    snaps = rng.uniform(0, 100, size=(200, n, 2))
    b = coverage_bound_over_snapshots(snaps, m, r)
    assert b.all_optimal
    assert b.mean_coverage == pytest.approx(_SPEC_TABLE[(m, n, r)], abs=0.03)
    print(f"M={m} N={n} r={r}: {b.mean_coverage:.3f} ({b.ms_per_solve:.1f} ms/solve)")


@pytest.mark.slow
@pytest.mark.parametrize(("m", "n", "r"), [(3, 6, 10.0), (3, 6, 15.0), (5, 10, 10.0), (5, 10, 15.0)])
def test_spec_table_other_radii(m: int, n: int, r: float) -> None:
    rng = np.random.default_rng(7 * m + int(r))
    snaps = rng.uniform(0, 100, size=(200, n, 2))
    b = coverage_bound_over_snapshots(snaps, m, r)
    assert b.mean_coverage == pytest.approx(_SPEC_TABLE[(m, n, r)], abs=0.03)


def test_reduced_solve_is_fast_enough_to_be_milliseconds() -> None:
    # Not a benchmark: a deterministic proxy. The SPEC's seconds-to-ms claim
    # rests on the column count collapsing; check that it does.
    rng = np.random.default_rng(5)
    res = solve_max_coverage(_nodes(rng, 10), 5, 12.0)
    assert res.num_columns_before == 2601
    assert res.num_columns_after <= 60
    assert math.isfinite(res.solve_time_s)


def test_time_limit_is_reported_not_hidden() -> None:
    # 2601 unreduced binaries cannot be solved in 0.1 ms: the result must be
    # a valid placement flagged as not optimal, never a silent "optimal".
    rng = np.random.default_rng(6)
    nodes = _nodes(rng, 30)
    res = solve_max_coverage(nodes, 8, 12.0, reduction="none", time_limit_s=1e-4)
    assert res.status in ("time_limit", "time_limit_no_incumbent")
    assert not res.optimal
    assert res.sites_xy.shape == (8, 2)
    assert res.upper_bound >= res.objective
    _recheck(res, nodes, 12.0)
    xy0 = _nodes(rng, 8)
    res_a = solve_max_coverage(nodes, 8, 12.0, alpha=0.01, uav_xy0=xy0, reduction="none", time_limit_s=1e-4)
    assert not res_a.optimal
    assert res_a.sites_xy.shape == (8, 2)
