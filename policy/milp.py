"""Static maximum-coverage reference (paper section IV.A, SPEC section 5).

The paper's "optimization-based static view" places M UAVs so that as much
node weight as possible lies within ``r_cov`` of some UAV, optionally minus a
relocation penalty ``alpha * sum_i ||p_i - p_i^0||`` (paper eq. ``mclp_obj``).
Candidate UAV positions are discretised on a grid (2 m by default, borders
included) and the problem is solved exactly as a MILP with HiGHS
(``scipy.optimize.milp``).

Why the column reduction matters: on the default grid there are 2601 sites,
but for N = 10 nodes only a few dozen distinct node sets can be covered by a
single site. A MILP over 2601 binaries spends its time in symmetric branching
between sites that are interchangeable, so we

1. drop *empty* columns (a site that covers no node can never help),
2. merge *duplicate* columns (sites covering exactly the same node set), and
3. for ``alpha = 0`` drop *dominated* columns (node set a strict subset of
   another column's set). This is exact because the cardinality constraint is
   ``sum x <= M`` and weights are non-negative: swapping a dominated column
   for its superset never lowers the objective.

With ``alpha > 0`` duplicates differ in relocation distance, so a merged
column class keeps, per UAV, the minimum distance from that UAV's start to
any site of the class (and the argmin site, for reporting). Each UAV also
gets its own start position as an extra candidate, so "stay put" (zero
penalty) is always available; that option makes empty columns dominated, and
per UAV we drop every candidate whose node set is a subset of another
candidate's set that is not farther away. Again exact: replacing the
dominated choice covers at least as much and pays at most as much.

All functions here are pure: numpy arrays in, a frozen dataclass out. The
environment, episodes and CLI live elsewhere.

Conventions: area ``[0, area_m]^2``, x east, y north, origin at the
south-west corner (SPEC section 1). A node is covered iff its Euclidean
distance to a UAV is ``<= r_cov_m`` (a 1e-9 m^2 slack absorbs float noise for
nodes exactly on the circle).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import Bounds, LinearConstraint, linear_sum_assignment, milp

__all__ = [
    "MilpResult",
    "ReducedColumns",
    "SnapshotBound",
    "brute_force_max_coverage",
    "candidate_grid",
    "coverage_bound_over_snapshots",
    "coverage_matrix",
    "greedy_max_coverage",
    "reduce_columns",
    "solve_max_coverage",
]

Reduction = Literal["none", "dedup", "dominance"]
Placement = Literal["nearest", "centroid"]

#: Squared-distance slack so that a node exactly on the coverage circle counts
#: as covered regardless of float rounding.
_COVER_EPS_M2 = 1e-9
#: Tolerance for "inside the area" checks on input coordinates.
_AREA_TOL_M = 1e-6

# HiGHS status codes as returned by scipy.optimize.milp.
_STATUS_NAMES = {
    0: "optimal",
    1: "time_limit",
    2: "infeasible",
    3: "unbounded",
    4: "error",
}


# --------------------------------------------------------------------------
# Result types
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class MilpResult:
    """Outcome of one static max-coverage solve.

    Attributes:
        covered: bool [N], node j covered by the returned placement.
        num_covered: number of covered nodes (unweighted count).
        coverage: covered weight / total weight (= num_covered / N when
            unweighted). This is the quantity the SPEC's tables report.
        objective: ``sum_j w_j z_j - alpha * sum_i ||p_i - p_i^0||`` of the
            returned placement (the penalty term is 0 when alpha == 0).
        sites_xy: float [M, 2], position per UAV. With alpha == 0 the
            assignment of UAVs to chosen sites is arbitrary unless
            ``uav_xy0`` was given, in which case it minimises total distance
            (Hungarian method) and UAVs without a useful site stay put.
        status: "optimal", "time_limit" (feasible, not proven optimal),
            "greedy", "brute_force", or a HiGHS failure name.
        solve_time_s: wall time of the whole call (build + reduce + solve).
        num_columns_before: candidate columns before reduction (alpha == 0:
            grid sites K; alpha > 0: UAV-candidate pairs M * (K + 1)).
        num_columns_after: columns/binaries actually searched.
        upper_bound: proven upper bound on the objective (equals objective
            when optimal; HiGHS's dual bound on time-out; nan for greedy).
        relocation_m: sum_i ||p_i - p_i^0|| of the placement, nan when no
            start positions were given.
    """

    covered: NDArray[np.bool_]
    num_covered: int
    coverage: float
    objective: float
    sites_xy: NDArray[np.float64]
    status: str
    solve_time_s: float
    num_columns_before: int
    num_columns_after: int
    upper_bound: float
    relocation_m: float

    @property
    def optimal(self) -> bool:
        """True when the objective is proven optimal on the grid."""
        return self.status in ("optimal", "brute_force")


@dataclass(frozen=True)
class ReducedColumns:
    """Coverage columns after merging duplicates (and optionally dominance).

    Attributes:
        cover: bool [U, N], node set of each kept column class.
        site_ids: int [U], a representative grid-site index per class (the
            site nearest the class's centroid, so it sits mid-region and is
            robust to small node motion).
        class_of_site: int [K], class index per grid site, -1 for sites whose
            class was dropped (empty or dominated).
        num_before: K, the number of grid sites.
        centroid_xy: float [U, 2], the centroid of each class's grid sites (the
            re-planner's site: SPEC section 5's centroid rule).
    """

    cover: NDArray[np.bool_]
    site_ids: NDArray[np.int64]
    class_of_site: NDArray[np.int64]
    num_before: int
    centroid_xy: NDArray[np.float64] | None = None

    @property
    def num_after(self) -> int:
        return int(self.cover.shape[0])


@dataclass(frozen=True)
class SnapshotBound:
    """Mean optimal coverage over many node snapshots.

    Attributes:
        mean_coverage: mean of ``per_snapshot`` (the SPEC's bound number).
        per_snapshot: optimal coverage per snapshot, shape [T] or [E, T]
            matching the leading dims of the input.
        all_optimal: False if any solve hit the time limit (then that
            snapshot's value is a feasible, not an optimal, coverage).
        num_solves: number of snapshots solved.
        total_time_s: wall time for all solves.
        ms_per_solve: ``1000 * total_time_s / num_solves``.
    """

    mean_coverage: float
    per_snapshot: NDArray[np.float64]
    all_optimal: bool
    num_solves: int
    total_time_s: float
    ms_per_solve: float


# --------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------


def _check_positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _check_num_uavs(num_uavs: int) -> int:
    if isinstance(num_uavs, bool) or not isinstance(num_uavs, (int, np.integer)):
        raise ValueError(f"num_uavs must be an integer >= 1, got {num_uavs!r}")
    if int(num_uavs) < 1:
        raise ValueError(f"num_uavs must be >= 1, got {num_uavs}")
    return int(num_uavs)


def _check_points(name: str, xy: ArrayLike, area_m: float, rows: int | None = None) -> NDArray[np.float64]:
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape [n, 2], got {arr.shape}")
    if arr.shape[0] < 1:
        raise ValueError(f"{name} must contain at least one point")
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f"{name} must have shape [{rows}, 2], got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    # Points outside the area usually mean a wrong coordinate convention
    # (e.g. centred origin); fail loudly instead of returning a bogus bound.
    if arr.min() < -_AREA_TOL_M or arr.max() > area_m + _AREA_TOL_M:
        raise ValueError(
            f"{name} lies outside the area [0, {area_m}]^2 (origin is the south-west corner)"
        )
    return arr


def _check_weights(weights: ArrayLike | None, n: int) -> NDArray[np.float64]:
    if weights is None:
        return np.ones(n, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"weights must have shape [{n}], got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("weights contain NaN or infinite values")
    if np.any(w < 0):
        # Dominance pruning and the z_j <= ... linearisation assume w >= 0.
        raise ValueError("weights must be non-negative")
    if w.sum() <= 0:
        raise ValueError("weights must have a positive sum")
    return w


def _check_alpha(alpha: float) -> float:
    try:
        a = float(alpha)
    except (TypeError, ValueError):
        raise ValueError(f"alpha must be a number, got {alpha!r}") from None
    if not math.isfinite(a) or a < 0.0:
        raise ValueError(f"alpha must be a non-negative finite number, got {alpha!r}")
    return a


def _check_reduction(reduction: str) -> Reduction:
    if reduction not in ("none", "dedup", "dominance"):
        raise ValueError(f"reduction must be 'none', 'dedup' or 'dominance', got {reduction!r}")
    return reduction  # type: ignore[return-value]


# --------------------------------------------------------------------------
# Grid, coverage matrix, reduction
# --------------------------------------------------------------------------


@lru_cache(maxsize=16)
def _grid_cached(area_m: float, spacing_m: float) -> NDArray[np.float64]:
    n = int(math.ceil(area_m / spacing_m - 1e-9)) + 1
    axis = np.linspace(0.0, area_m, n)
    xx, yy = np.meshgrid(axis, axis, indexing="xy")
    grid = np.stack([xx.ravel(), yy.ravel()], axis=1)
    grid.setflags(write=False)
    return grid


def candidate_grid(area_m: float = 100.0, spacing_m: float = 2.0) -> NDArray[np.float64]:
    """Candidate UAV sites on a square grid over ``[0, area_m]^2``.

    Both borders are always included: when ``area_m`` is not a multiple of
    ``spacing_m`` the effective spacing is ``area_m / ceil(area_m /
    spacing_m)`` (slightly finer), so the grid never misses the edges where
    corner nodes can only be reached. The default gives 51 x 51 = 2601 sites.
    Row-major with x varying fastest. Returns a read-only [K, 2] array.
    """
    area = _check_positive("area_m", area_m)
    spacing = _check_positive("spacing_m", spacing_m)
    return _grid_cached(area, spacing)


def coverage_matrix(
    nodes_xy: NDArray[np.float64], sites_xy: NDArray[np.float64], r_cov_m: float
) -> NDArray[np.bool_]:
    """Bool [K, N]: site k covers node j iff ``||s_k - u_j|| <= r_cov_m``."""
    # Per-axis broadcasting avoids a [K, N, 2] temporary and a slow reduction
    # over a length-2 axis; this is a large share of a reduced solve's time.
    dx = sites_xy[:, 0:1] - nodes_xy[None, :, 0]
    dy = sites_xy[:, 1:2] - nodes_xy[None, :, 1]
    return dx * dx + dy * dy <= r_cov_m * r_cov_m + _COVER_EPS_M2


def _column_codes(cover: NDArray[np.bool_]) -> NDArray:
    """Hashable per-row code of a bool [K, N] matrix, for fast np.unique."""
    n = cover.shape[1]
    if n <= 63:
        bits = np.left_shift(np.uint64(1), np.arange(n, dtype=np.uint64))
        return (cover.astype(np.uint64) * bits).sum(axis=1, dtype=np.uint64)
    packed = np.packbits(cover, axis=1)
    return np.ascontiguousarray(packed).view(np.dtype((np.void, packed.shape[1]))).ravel()


def _strictly_dominated(cover: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """bool [U]: set a is a strict subset of some other set (rows unique).

    |a ∩ b| == |a| means a ⊆ b; with unique rows, ⊆ and |b| > |a| is strict.
    One BLAS product does the U^2 subset tests at once.
    """
    c = cover.astype(np.float32)
    size = c.sum(axis=1)
    inter = c @ c.T
    subset = np.abs(inter - size[:, None]) < 0.5
    return np.any(subset & (size[None, :] > size[:, None]), axis=1)


def reduce_columns(
    cover: NDArray[np.bool_],
    sites_xy: NDArray[np.float64],
    reduction: Reduction = "dedup",
) -> ReducedColumns:
    """Merge duplicate coverage columns and drop empty (and dominated) ones.

    Args:
        cover: bool [K, N] site-by-node coverage.
        sites_xy: [K, 2] site positions (used to pick a central representative).
        reduction: "none" keeps every site as its own column (for testing the
            reduction itself), "dedup" removes empty and duplicate columns,
            "dominance" additionally removes strict-subset columns (exact for
            alpha == 0 only).
    """
    k = cover.shape[0]
    if reduction == "none":
        return ReducedColumns(
            cover=cover.copy(),
            site_ids=np.arange(k, dtype=np.int64),
            class_of_site=np.arange(k, dtype=np.int64),
            num_before=k,
            centroid_xy=np.asarray(sites_xy, dtype=np.float64).copy(),
        )
    codes = _column_codes(cover)
    _, first, inverse = np.unique(codes, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    classes_cover = cover[first]
    keep = classes_cover.any(axis=1)
    if reduction == "dominance" and keep.any():
        idx = np.flatnonzero(keep)
        keep[idx[_strictly_dominated(classes_cover[idx])]] = False
    new_id = np.full(first.shape[0], -1, dtype=np.int64)
    new_id[keep] = np.arange(int(keep.sum()))
    class_of_site = new_id[inverse]
    u = int(keep.sum())
    # Representative: the site nearest to its class's centroid.
    valid = class_of_site >= 0
    cls = class_of_site[valid]
    pos = sites_xy[valid]
    cnt = np.bincount(cls, minlength=u).astype(np.float64)
    cx = np.bincount(cls, weights=pos[:, 0], minlength=u) / np.maximum(cnt, 1)
    cy = np.bincount(cls, weights=pos[:, 1], minlength=u) / np.maximum(cnt, 1)
    d2 = (pos[:, 0] - cx[cls]) ** 2 + (pos[:, 1] - cy[cls]) ** 2
    order = np.lexsort((d2, cls))
    starts = np.searchsorted(cls[order], np.arange(u))
    site_ids = np.flatnonzero(valid)[order[starts]].astype(np.int64)
    return ReducedColumns(
        cover=classes_cover[keep],
        site_ids=site_ids,
        class_of_site=class_of_site,
        num_before=k,
        centroid_xy=np.stack([cx, cy], axis=1),
    )


def _class_min_distance(
    uav_xy0: NDArray[np.float64], sites_xy: NDArray[np.float64], class_of_site: NDArray[np.int64], u: int
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Per UAV and class, the nearest site of the class: (dist [M, U], site [M, U])."""
    valid = np.flatnonzero(class_of_site >= 0)
    cls = class_of_site[valid]
    m = uav_xy0.shape[0]
    dist = np.empty((m, u), dtype=np.float64)
    arg = np.empty((m, u), dtype=np.int64)
    for i in range(m):
        d = np.hypot(sites_xy[valid, 0] - uav_xy0[i, 0], sites_xy[valid, 1] - uav_xy0[i, 1])
        order = np.lexsort((d, cls))
        starts = np.searchsorted(cls[order], np.arange(u))
        dist[i] = d[order[starts]]
        arg[i] = valid[order[starts]]
    return dist, arg


# --------------------------------------------------------------------------
# Solvers
# --------------------------------------------------------------------------


def _finish(
    *,
    nodes: NDArray[np.float64],
    sites_xy: NDArray[np.float64],
    r_cov: float,
    w: NDArray[np.float64],
    alpha: float,
    uav_xy0: NDArray[np.float64] | None,
    status: str,
    t0: float,
    before: int,
    after: int,
    upper_bound: float | None,
) -> MilpResult:
    """Evaluate a placement from scratch so every field is self-consistent."""
    covered = coverage_matrix(nodes, sites_xy, r_cov).any(axis=0)
    gain = float(w[covered].sum())
    reloc = float(np.hypot(*(sites_xy - uav_xy0).T).sum()) if uav_xy0 is not None else math.nan
    objective = gain - (alpha * reloc if alpha > 0 else 0.0)
    return MilpResult(
        covered=covered,
        num_covered=int(covered.sum()),
        coverage=gain / float(w.sum()),
        objective=objective,
        sites_xy=sites_xy,
        status=status,
        solve_time_s=time.perf_counter() - t0,
        num_columns_before=before,
        num_columns_after=after,
        upper_bound=objective if upper_bound is None else float(upper_bound),
        relocation_m=reloc,
    )


def _place_classes(
    chosen: list[int],
    red: ReducedColumns,
    grid: NDArray[np.float64],
    m: int,
    uav_xy0: NDArray[np.float64] | None,
    placement: Placement = "nearest",
) -> NDArray[np.float64]:
    """Turn chosen column classes into one position per UAV (alpha == 0).

    Without start positions: representatives in order, surplus UAVs double
    up on the first chosen site (or the area centre if nothing is useful).
    With start positions: Hungarian assignment on per-class nearest-site
    distance; UAVs left without a class stay where they are. With
    ``placement="centroid"`` each chosen class is placed at the centroid of
    its grid sites instead (assigned by distance to the centroids): many
    cells share a column, and the middle of their region keeps the covered
    set covered longest while the nodes move (SPEC section 5).
    """
    if placement == "centroid" and uav_xy0 is not None:
        out = uav_xy0.copy()
        if not chosen:
            return out
        cent = red.centroid_xy[np.asarray(chosen)]
        dist = np.hypot(uav_xy0[:, None, 0] - cent[None, :, 0], uav_xy0[:, None, 1] - cent[None, :, 1])
        rows, cols = linear_sum_assignment(dist)
        out[rows] = cent[cols]
        return out
    if uav_xy0 is None:
        if not chosen:
            centre = grid.max(axis=0) / 2.0
            return np.tile(centre, (m, 1))
        pts = [grid[red.site_ids[c]] for c in chosen]
        while len(pts) < m:
            pts.append(pts[0])
        return np.asarray(pts, dtype=np.float64)
    out = uav_xy0.copy()
    if not chosen:
        return out
    dist, arg = _class_min_distance(uav_xy0, grid, red.class_of_site, red.num_after)
    cols = np.asarray(chosen)
    rows, cidx = linear_sum_assignment(dist[:, cols])
    for r, c in zip(rows, cidx):
        out[r] = grid[arg[r, cols[c]]]
    return out


def _milp_options(time_limit_s: float) -> dict:
    # mip_rel_gap=0: this is a reference bound, so we want true optimality,
    # not HiGHS's default 1e-4 relative gap (matters for alpha > 0).
    return {"time_limit": float(time_limit_s), "disp": False, "mip_rel_gap": 0.0}


def _dual_bound(res) -> float:
    """Upper bound on the (maximised) objective from HiGHS; inf if unknown."""
    bound = getattr(res, "mip_dual_bound", None)
    if bound is None or not np.isfinite(bound):
        return math.inf
    return -float(bound)  # we minimise the negated objective


def _no_incumbent(status: str, res) -> str:
    """Status for a solve that ended without any feasible point.

    Only a time-out is tolerated (the caller falls back to a heuristic
    placement and flags it); anything else means the model is broken.
    """
    if status != "time_limit":
        raise RuntimeError(f"HiGHS returned no solution ({status}): {res.message}")
    return "time_limit_no_incumbent"


def _greedy_classes(cover: NDArray[np.bool_], w: NDArray[np.float64], m: int) -> list[int]:
    """Greedy pick of up to M column classes (fallback after a time-out)."""
    c = cover.astype(np.float64)
    uncovered = np.ones(cover.shape[1], dtype=bool)
    picks: list[int] = []
    for _ in range(min(m, cover.shape[0])):
        gain = c @ (w * uncovered)
        k = int(np.argmax(gain))
        if gain[k] <= 0:
            break
        picks.append(k)
        uncovered &= ~cover[k]
    return picks


def _solve_alpha0(
    red: ReducedColumns, w: NDArray[np.float64], m: int, time_limit_s: float
) -> tuple[list[int] | None, str, float | None]:
    """max sum w_j z_j  s.t.  z_j <= sum_{k covers j} x_k,  sum x_k <= M."""
    u, n = red.cover.shape
    if u <= m:
        # Enough UAVs for every maximal column: the optimum is their union.
        return list(range(u)), "optimal", None
    # Dense is cheaper than scipy.sparse assembly at these sizes (building
    # sparse blocks cost more than the HiGHS solve itself); milp converts.
    a = np.zeros((n + 1, u + n))
    a[:n, :u] = -red.cover.T.astype(np.float64)
    a[np.arange(n), u + np.arange(n)] = 1.0
    a[n, :u] = 1.0
    ub = np.concatenate([np.zeros(n), [float(m)]])
    c = np.concatenate([np.zeros(u), -w])
    integrality = np.concatenate([np.ones(u), np.zeros(n)])  # z_j integral at optimum anyway
    res = milp(
        c,
        constraints=LinearConstraint(a, -np.inf, ub),
        integrality=integrality,
        bounds=Bounds(0.0, 1.0),
        options=_milp_options(time_limit_s),
    )
    status = _STATUS_NAMES.get(res.status, f"status_{res.status}")
    if res.x is None:
        return None, _no_incumbent(status, res), _dual_bound(res)
    chosen = [int(k) for k in np.flatnonzero(res.x[:u] > 0.5)]
    return chosen, status, (None if status == "optimal" else _dual_bound(res))


def _per_uav_candidates(
    red: ReducedColumns,
    grid: NDArray[np.float64],
    nodes: NDArray[np.float64],
    uav_xy0: NDArray[np.float64],
    r_cov: float,
    prune: bool,
) -> list[tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]]:
    """Per UAV: (cover [C_i, N], dist [C_i], site_xy [C_i, 2]) candidate lists.

    Candidate 0 is always "stay at p_i^0" (distance 0). With ``prune`` a
    candidate is dropped when another candidate covers a superset and is no
    farther (ties keep the lower index, so "stay" wins ties).
    """
    m = uav_xy0.shape[0]
    u = red.num_after
    if u:
        dist, arg = _class_min_distance(uav_xy0, grid, red.class_of_site, u)
    else:
        dist = np.zeros((m, 0))
        arg = np.zeros((m, 0), dtype=np.int64)
    stay_cover = coverage_matrix(nodes, uav_xy0, r_cov)  # [M, N]
    out = []
    for i in range(m):
        cov = np.vstack([stay_cover[i : i + 1], red.cover])
        d = np.concatenate([[0.0], dist[i]])
        xy = np.vstack([uav_xy0[i : i + 1], grid[arg[i]]])
        if prune and cov.shape[0] > 1:
            c = cov.astype(np.float32)
            size = c.sum(axis=1)
            subset = np.abs(c @ c.T - size[:, None]) < 0.5  # subset[a, b]: S_a ⊆ S_b
            idx = np.arange(cov.shape[0])
            better = (size[None, :] > size[:, None]) | (d[None, :] < d[:, None]) | (idx[None, :] < idx[:, None])
            dominated = np.any(subset & (d[None, :] <= d[:, None]) & better & (idx[None, :] != idx[:, None]), axis=1)
            keep = ~dominated
            cov, d, xy = cov[keep], d[keep], xy[keep]
        out.append((cov, d, xy))
    return out


def _solve_alpha_pos(
    cands: list[tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]],
    w: NDArray[np.float64],
    alpha: float,
    time_limit_s: float,
) -> tuple[NDArray[np.float64] | None, str, float | None, int]:
    """max sum w_j z_j - alpha sum_ik d_ik y_ik  s.t.  sum_k y_ik = 1,
    z_j <= sum_i sum_{k covers j} y_ik."""
    m = len(cands)
    n = w.shape[0]
    sizes = [c[0].shape[0] for c in cands]
    ny = int(sum(sizes))
    cover_all = np.vstack([c[0] for c in cands])  # [ny, N]
    d_all = np.concatenate([c[1] for c in cands])
    xy_all = np.vstack([c[2] for c in cands])
    owner = np.repeat(np.arange(m), sizes)
    a = np.zeros((n + m, ny + n))
    a[:n, :ny] = -cover_all.T.astype(np.float64)
    a[np.arange(n), ny + np.arange(n)] = 1.0
    a[n + owner, np.arange(ny)] = 1.0
    lb = np.concatenate([np.full(n, -np.inf), np.ones(m)])
    ub = np.concatenate([np.zeros(n), np.ones(m)])
    c = np.concatenate([alpha * d_all, -w])
    integrality = np.concatenate([np.ones(ny), np.zeros(n)])
    res = milp(
        c,
        constraints=LinearConstraint(a, lb, ub),
        integrality=integrality,
        bounds=Bounds(0.0, 1.0),
        options=_milp_options(time_limit_s),
    )
    status = _STATUS_NAMES.get(res.status, f"status_{res.status}")
    if res.x is None:
        return None, _no_incumbent(status, res), _dual_bound(res), ny
    y = res.x[:ny] > 0.5
    sites = np.empty((m, 2))
    for i in range(m):
        sel = np.flatnonzero(y & (owner == i))
        sites[i] = xy_all[sel[0]]
    return sites, status, (None if status == "optimal" else _dual_bound(res)), ny


def solve_max_coverage(
    nodes_xy: ArrayLike,
    num_uavs: int,
    r_cov_m: float = 12.0,
    *,
    spacing_m: float = 2.0,
    area_m: float = 100.0,
    alpha: float = 0.0,
    uav_xy0: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    time_limit_s: float = 30.0,
    reduction: Reduction = "dominance",
    placement: Placement = "nearest",
) -> MilpResult:
    """Optimal (on the grid) static placement of ``num_uavs`` UAVs.

    ``placement`` (alpha == 0 with ``uav_xy0``): "nearest" puts each UAV on the
    chosen class's grid site nearest to it; "centroid" on the centroid of the
    class's grid sites (the re-planner's rule, SPEC section 5).

    alpha == 0 is the pure teleport bound of SPEC section 5: binary x_k per
    reduced column, ``sum x_k <= M``. alpha > 0 is the paper's eq.
    ``mclp_obj``: binary y_ik (UAV i at candidate k, including its own start),
    objective ``sum_j w_j z_j - alpha * sum_i ||p_i - p_i^0||``, with the
    penalty in units of node weight per metre. ``reduction`` selects how
    aggressively columns are reduced; every setting gives the same optimum
    ("dominance" is the fast default; the others exist to test that claim).
    For alpha > 0 "dominance" means per-UAV dominance (subset and not
    farther), which is exact there too.

    Raises:
        ValueError: bad shapes, NaN/inf, points outside the area, M < 1,
            non-positive radius/spacing/area, negative alpha or weights,
            alpha > 0 without ``uav_xy0``.
        RuntimeError: HiGHS failed for a reason other than the time limit.

    If the time limit is hit before HiGHS has any incumbent, the result is a
    heuristic placement (greedy for alpha == 0, "stay put" for alpha > 0)
    with status "time_limit_no_incumbent" and ``upper_bound`` from HiGHS's
    dual bound (inf if none), so callers can tell it is not a bound.
    """
    t0 = time.perf_counter()
    m = _check_num_uavs(num_uavs)
    r_cov = _check_positive("r_cov_m", r_cov_m)
    area = _check_positive("area_m", area_m)
    spacing = _check_positive("spacing_m", spacing_m)
    tl = _check_positive("time_limit_s", time_limit_s)
    a = _check_alpha(alpha)
    reduction = _check_reduction(reduction)
    if placement not in ("nearest", "centroid"):
        raise ValueError(f"placement must be 'nearest' or 'centroid', got {placement!r}")
    nodes = _check_points("nodes_xy", nodes_xy, area)
    w = _check_weights(weights, nodes.shape[0])
    xy0 = None if uav_xy0 is None else _check_points("uav_xy0", uav_xy0, area, rows=m)
    if a > 0 and xy0 is None:
        raise ValueError("alpha > 0 needs uav_xy0 (the relocation penalty is measured from it)")

    grid = candidate_grid(area, spacing)
    cover = coverage_matrix(nodes, grid, r_cov)
    if a == 0:
        red = reduce_columns(cover, grid, reduction)
        chosen, status, bound = _solve_alpha0(red, w, m, tl)
        if chosen is None:  # timed out before any incumbent: greedy placement
            chosen = _greedy_classes(red.cover, w, m)
        sites = _place_classes(chosen, red, grid, m, xy0, placement)
        return _finish(
            nodes=nodes, sites_xy=sites, r_cov=r_cov, w=w, alpha=0.0, uav_xy0=xy0, status=status,
            t0=t0, before=grid.shape[0], after=red.num_after, upper_bound=bound,
        )
    # alpha > 0: subset dominance across *classes* is not exact (a subset
    # column can be closer), so reduce to dedup here and prune per UAV.
    red = reduce_columns(cover, grid, "none" if reduction == "none" else "dedup")
    cands = _per_uav_candidates(red, grid, nodes, xy0, r_cov, prune=(reduction == "dominance"))
    sites, status, bound, ny = _solve_alpha_pos(cands, w, a, tl)
    if sites is None:  # timed out before any incumbent: everyone stays put
        sites = xy0.copy()
    return _finish(
        nodes=nodes, sites_xy=sites, r_cov=r_cov, w=w, alpha=a, uav_xy0=xy0, status=status,
        t0=t0, before=m * (grid.shape[0] + 1), after=ny, upper_bound=bound,
    )


def greedy_max_coverage(
    nodes_xy: ArrayLike,
    num_uavs: int,
    r_cov_m: float = 12.0,
    *,
    spacing_m: float = 2.0,
    area_m: float = 100.0,
    weights: ArrayLike | None = None,
) -> MilpResult:
    """Greedy placement (alpha = 0): add the site with the largest newly
    covered weight, M times; ties go to the lowest site index.

    The classic (1 - 1/e)-approximation; useful as a cheap baseline and as a
    sanity check (greedy <= MILP always). Once nothing more can be gained the
    remaining UAVs double up on the first chosen site.
    """
    t0 = time.perf_counter()
    m = _check_num_uavs(num_uavs)
    r_cov = _check_positive("r_cov_m", r_cov_m)
    area = _check_positive("area_m", area_m)
    spacing = _check_positive("spacing_m", spacing_m)
    nodes = _check_points("nodes_xy", nodes_xy, area)
    w = _check_weights(weights, nodes.shape[0])
    grid = candidate_grid(area, spacing)
    cover = coverage_matrix(nodes, grid, r_cov).astype(np.float64)  # [K, N]
    uncovered = np.ones(nodes.shape[0], dtype=bool)
    picks: list[int] = []
    for _ in range(m):
        gain = cover @ (w * uncovered)
        k = int(np.argmax(gain))
        if gain[k] <= 0 and picks:
            picks.append(picks[0])
            continue
        picks.append(k)
        uncovered &= cover[k] == 0
    sites = grid[np.asarray(picks)].astype(np.float64)
    return _finish(
        nodes=nodes, sites_xy=sites, r_cov=r_cov, w=w, alpha=0.0, uav_xy0=None, status="greedy",
        t0=t0, before=grid.shape[0], after=grid.shape[0], upper_bound=math.nan,
    )


def brute_force_max_coverage(
    nodes_xy: ArrayLike,
    num_uavs: int,
    r_cov_m: float = 12.0,
    *,
    spacing_m: float = 2.0,
    area_m: float = 100.0,
    alpha: float = 0.0,
    uav_xy0: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    reduction: Reduction = "dedup",
    max_combinations: int = 2_000_000,
) -> MilpResult:
    """Exhaustive reference for tiny instances (tests only).

    alpha == 0: every combination of min(M, U) distinct columns.
    alpha > 0: every assignment of each UAV to one of its candidates (its
    start plus each column's nearest site), i.e. U'^M tuples.
    ``reduction="none"`` searches raw grid sites, independent of the
    reduction code. Raises ValueError if more than ``max_combinations``
    tuples would be enumerated.
    """
    t0 = time.perf_counter()
    m = _check_num_uavs(num_uavs)
    r_cov = _check_positive("r_cov_m", r_cov_m)
    area = _check_positive("area_m", area_m)
    spacing = _check_positive("spacing_m", spacing_m)
    a = _check_alpha(alpha)
    reduction = _check_reduction(reduction)
    if reduction == "dominance" and a > 0:
        raise ValueError("brute force with alpha > 0 supports reduction 'none' or 'dedup' only")
    nodes = _check_points("nodes_xy", nodes_xy, area)
    w = _check_weights(weights, nodes.shape[0])
    xy0 = None if uav_xy0 is None else _check_points("uav_xy0", uav_xy0, area, rows=m)
    if a > 0 and xy0 is None:
        raise ValueError("alpha > 0 needs uav_xy0 (the relocation penalty is measured from it)")
    grid = candidate_grid(area, spacing)
    cover = coverage_matrix(nodes, grid, r_cov)
    red = reduce_columns(cover, grid, reduction)

    best_val = -math.inf
    best: tuple[int, ...] = ()
    if a == 0:
        u = red.num_after
        r = min(m, u)
        total = math.comb(u, r)
        if total > max_combinations:
            raise ValueError(f"brute force would enumerate {total} combinations (> {max_combinations})")
        cw = red.cover.astype(np.float64)
        for chunk in _chunks(itertools.combinations(range(u), r), 50_000):
            idx = np.asarray(chunk, dtype=np.int64).reshape(len(chunk), r)
            hit = cw[idx].max(axis=1) if r else np.zeros((len(chunk), nodes.shape[0]))
            vals = hit @ w
            j = int(np.argmax(vals))
            if vals[j] > best_val + 1e-12:
                best_val, best = float(vals[j]), tuple(int(v) for v in idx[j])
        sites = _place_classes(list(best), red, grid, m, xy0)
        return _finish(
            nodes=nodes, sites_xy=sites, r_cov=r_cov, w=w, alpha=0.0, uav_xy0=xy0, status="brute_force",
            t0=t0, before=grid.shape[0], after=u, upper_bound=None,
        )
    cands = _per_uav_candidates(red, grid, nodes, xy0, r_cov, prune=False)
    sizes = [c[0].shape[0] for c in cands]
    total = math.prod(sizes)
    if total > max_combinations:
        raise ValueError(f"brute force would enumerate {total} assignments (> {max_combinations})")
    for chunk in _chunks(itertools.product(*[range(s) for s in sizes]), 50_000):
        idx = np.asarray(chunk, dtype=np.int64)
        hit = np.zeros((idx.shape[0], nodes.shape[0]), dtype=bool)
        pen = np.zeros(idx.shape[0])
        for i, (cov, d, _) in enumerate(cands):
            hit |= cov[idx[:, i]]
            pen += d[idx[:, i]]
        vals = hit.astype(np.float64) @ w - a * pen
        j = int(np.argmax(vals))
        if vals[j] > best_val + 1e-12:
            best_val, best = float(vals[j]), tuple(int(v) for v in idx[j])
    sites = np.vstack([cands[i][2][best[i]] for i in range(m)])
    return _finish(
        nodes=nodes, sites_xy=sites, r_cov=r_cov, w=w, alpha=a, uav_xy0=xy0, status="brute_force",
        t0=t0, before=m * (grid.shape[0] + 1), after=int(sum(sizes)), upper_bound=None,
    )


def _chunks(it, size: int):
    buf = []
    for item in it:
        buf.append(item)
        if len(buf) == size:
            yield buf
            buf = []
    if buf:
        yield buf


def coverage_bound_over_snapshots(
    node_snapshots: ArrayLike,
    num_uavs: int,
    r_cov_m: float = 12.0,
    *,
    spacing_m: float = 2.0,
    area_m: float = 100.0,
    alpha: float = 0.0,
    uav_xy0: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    time_limit_s: float = 30.0,
    progress: Callable[[int, int], None] | None = None,
) -> SnapshotBound:
    """Mean optimal coverage over node snapshots (SPEC section 5's bound).

    Args:
        node_snapshots: [T, N, 2] or [E, T, N, 2] node positions.
        uav_xy0: start positions for alpha > 0, either [M, 2] (shared) or
            with the same leading dims as the snapshots, [..., M, 2].
        weights: [N] node weights shared by all snapshots.
        progress: called as ``progress(done, total)`` after each solve.

    Each snapshot is an independent static problem; ``per_snapshot`` holds
    the optimal coverage fraction (not the penalised objective).
    """
    snaps = np.asarray(node_snapshots, dtype=np.float64)
    if snaps.ndim not in (3, 4) or snaps.shape[-1] != 2:
        raise ValueError(f"node_snapshots must have shape [T, N, 2] or [E, T, N, 2], got {snaps.shape}")
    lead = snaps.shape[:-2]
    flat = snaps.reshape(-1, snaps.shape[-2], 2)
    total = flat.shape[0]
    if total < 1:
        raise ValueError("node_snapshots contains no snapshot")
    m = _check_num_uavs(num_uavs)
    xy0_flat: NDArray[np.float64] | None = None
    if uav_xy0 is not None:
        xy0 = np.asarray(uav_xy0, dtype=np.float64)
        if xy0.shape == (m, 2):
            xy0_flat = np.broadcast_to(xy0, (total, m, 2))
        elif xy0.shape == (*lead, m, 2):
            xy0_flat = xy0.reshape(total, m, 2)
        else:
            raise ValueError(f"uav_xy0 must have shape [{m}, 2] or {[*lead, m, 2]}, got {xy0.shape}")
    t0 = time.perf_counter()
    values = np.empty(total, dtype=np.float64)
    all_optimal = True
    for s in range(total):
        res = solve_max_coverage(
            flat[s], m, r_cov_m, spacing_m=spacing_m, area_m=area_m, alpha=alpha,
            uav_xy0=None if xy0_flat is None else xy0_flat[s], weights=weights,
            time_limit_s=time_limit_s,
        )
        values[s] = res.coverage
        all_optimal &= res.optimal
        if progress is not None:
            progress(s + 1, total)
    elapsed = time.perf_counter() - t0
    return SnapshotBound(
        mean_coverage=float(values.mean()),
        per_snapshot=values.reshape(lead),
        all_optimal=bool(all_optimal),
        num_solves=total,
        total_time_s=elapsed,
        ms_per_solve=1000.0 * elapsed / total,
    )
