"""Static maximum-coverage reference (paper section IV.A, design.md#milp-reference).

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
environment, episodes and CLI live elsewhere. The instance is one
``CoverageProblem`` (``policy.milp_problem``: checked once, with the grid and
the coverage matrix); ``policy.milp_columns`` reduces the columns and places
chosen classes; ``policy.milp_models`` holds the two HiGHS models. This module
is the entry point: the solvers and the bound over snapshots.

Conventions: area ``[0, area_m]^2``, x east, y north, origin at the
south-west corner (design.md#world). A node is covered iff its Euclidean
distance to a UAV is ``<= r_cov_m`` (a 1e-9 m^2 slack absorbs float noise for
nodes exactly on the circle).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .milp_columns import ReducedColumns, per_uav_candidates, place_classes, reduce_columns
from .milp_models import greedy_classes, solve_alpha0, solve_alpha_pos
from .milp_problem import (
    CoverageProblem,
    MilpResult,
    Placement,
    Reduction,
    _check_num_uavs,
    _check_positive,
    candidate_grid,
    check_reduction,
    coverage_matrix,
    finish,
)

__all__ = [
    "CoverageProblem",
    "MilpResult",
    "ReducedColumns",
    "SnapshotBound",
    "brute_force_max_coverage",
    "candidate_grid",
    "coverage_bound_over_snapshots",
    "coverage_matrix",
    "greedy_max_coverage",
    "reduce_columns",
    "solve",
    "solve_max_coverage",
]

_T = TypeVar("_T")


@dataclass(frozen=True)
class SnapshotBound:
    """Mean optimal coverage over many node snapshots.

    Attributes:
        mean_coverage: mean of ``per_snapshot`` (the design doc's bound number).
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
    """Optimal (on the grid) static placement of ``num_uavs`` UAVs: ``solve`` on
    ``CoverageProblem.build(nodes_xy, num_uavs, r_cov_m, ...)``.

    Raises:
        ValueError: a bad instance (see ``CoverageProblem.build``), a
            non-positive time limit, an unknown reduction or placement.
        RuntimeError: HiGHS failed for a reason other than the time limit.
    """
    t0 = time.perf_counter()
    tl = _check_positive("time_limit_s", time_limit_s)
    reduction = check_reduction(reduction)
    if placement not in ("nearest", "centroid"):
        raise ValueError(f"placement must be 'nearest' or 'centroid', got {placement!r}")
    problem = CoverageProblem.build(
        nodes_xy, num_uavs, r_cov_m, spacing_m=spacing_m, area_m=area_m, alpha=alpha, uav_xy0=uav_xy0, weights=weights
    )
    return solve(problem, time_limit_s=tl, reduction=reduction, placement=placement, t0=t0)


def solve(
    problem: CoverageProblem,
    *,
    time_limit_s: float = 30.0,
    reduction: Reduction = "dominance",
    placement: Placement = "nearest",
    t0: float | None = None,
) -> MilpResult:
    """Optimal (on the grid) static placement for ``problem``.

    ``placement`` (alpha == 0 with ``uav_xy0``): "nearest" puts each UAV on the
    chosen class's grid site nearest to it; "centroid" on the centroid of the
    class's grid sites (the re-planner's rule, design.md#milp-reference).

    alpha == 0 is the pure teleport bound of design.md#milp-reference: binary x_k per
    reduced column, ``sum x_k <= M``. alpha > 0 is the paper's eq.
    ``mclp_obj``: binary y_ik (UAV i at candidate k, including its own start),
    objective ``sum_j w_j z_j - alpha * sum_i ||p_i - p_i^0||``, with the
    penalty in units of node weight per metre. ``reduction`` selects how
    aggressively columns are reduced; every setting gives the same optimum
    ("dominance" is the fast default; the others exist to test that claim).
    For alpha > 0 "dominance" means per-UAV dominance (subset and not
    farther), which is exact there too.

    If the time limit is hit before HiGHS has any incumbent, the result is a
    heuristic placement (greedy for alpha == 0, "stay put" for alpha > 0)
    with status "time_limit_no_incumbent" and ``upper_bound`` from HiGHS's
    dual bound (inf if none), so callers can tell it is not a bound.
    """
    t0 = time.perf_counter() if t0 is None else t0
    m, a, xy0 = problem.num_uavs, problem.alpha, problem.uav_xy0
    grid = problem.grid
    cover = problem.cover()
    if a == 0:
        red = reduce_columns(cover, grid, reduction)
        chosen, status, bound = solve_alpha0(red, problem.weights, m, time_limit_s)
        if chosen is None:  # timed out before any incumbent: greedy placement
            chosen = greedy_classes(red.cover, problem.weights, m)
        sites = place_classes(chosen, red, grid, m, xy0, placement)
        return finish(
            problem,
            sites,
            alpha=0.0,
            uav_xy0=xy0,
            status=status,
            t0=t0,
            before=grid.shape[0],
            after=red.num_after,
            upper_bound=bound,
        )
    assert xy0 is not None  # CoverageProblem.build: alpha > 0 needs uav_xy0
    # alpha > 0: subset dominance across *classes* is not exact (a subset
    # column can be closer), so reduce to dedup here and prune per UAV.
    red = reduce_columns(cover, grid, "none" if reduction == "none" else "dedup")
    cands = per_uav_candidates(red, grid, problem.nodes, xy0, problem.r_cov_m, prune=(reduction == "dominance"))
    sites_or_none, status, bound, ny = solve_alpha_pos(cands, problem.weights, a, time_limit_s)
    sites = xy0.copy() if sites_or_none is None else sites_or_none  # no incumbent: everyone stays put
    return finish(
        problem,
        sites,
        alpha=a,
        uav_xy0=xy0,
        status=status,
        t0=t0,
        before=m * (grid.shape[0] + 1),
        after=ny,
        upper_bound=bound,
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
    problem = CoverageProblem.build(nodes_xy, num_uavs, r_cov_m, spacing_m=spacing_m, area_m=area_m, weights=weights)
    w, grid = problem.weights, problem.grid
    cover = problem.cover().astype(np.float64)  # [K, N]
    uncovered = np.ones(problem.nodes.shape[0], dtype=bool)
    picks: list[int] = []
    for _ in range(problem.num_uavs):
        gain = cover @ (w * uncovered)
        k = int(np.argmax(gain))
        if gain[k] <= 0 and picks:
            picks.append(picks[0])
            continue
        picks.append(k)
        uncovered &= cover[k] == 0
    sites = grid[np.asarray(picks)].astype(np.float64)
    return finish(
        problem,
        sites,
        alpha=0.0,
        uav_xy0=None,
        status="greedy",
        t0=t0,
        before=grid.shape[0],
        after=grid.shape[0],
        upper_bound=math.nan,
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
    problem = CoverageProblem.build(
        nodes_xy, num_uavs, r_cov_m, spacing_m=spacing_m, area_m=area_m, alpha=alpha, uav_xy0=uav_xy0, weights=weights
    )
    reduction = check_reduction(reduction)
    if reduction == "dominance" and problem.alpha > 0:
        raise ValueError("brute force with alpha > 0 supports reduction 'none' or 'dedup' only")
    red = reduce_columns(problem.cover(), problem.grid, reduction)
    if problem.alpha == 0:
        return _brute_force_alpha0(problem, red, max_combinations, t0)
    return _brute_force_alpha_pos(problem, red, max_combinations, t0)


def _brute_force_alpha0(problem: CoverageProblem, red: ReducedColumns, max_combinations: int, t0: float) -> MilpResult:
    """Every combination of min(M, U) distinct column classes."""
    m, w, grid = problem.num_uavs, problem.weights, problem.grid
    best_val = -math.inf
    best: tuple[int, ...] = ()
    u = red.num_after
    r = min(m, u)
    total = math.comb(u, r)
    if total > max_combinations:
        raise ValueError(f"brute force would enumerate {total} combinations (> {max_combinations})")
    cw = red.cover.astype(np.float64)
    for chunk in _chunks(itertools.combinations(range(u), r), 50_000):
        idx = np.asarray(chunk, dtype=np.int64).reshape(len(chunk), r)
        hit = cw[idx].max(axis=1) if r else np.zeros((len(chunk), problem.nodes.shape[0]))
        vals = hit @ w
        j = int(np.argmax(vals))
        if vals[j] > best_val + 1e-12:
            best_val, best = float(vals[j]), tuple(int(v) for v in idx[j])
    sites = place_classes(list(best), red, grid, m, problem.uav_xy0)
    return finish(
        problem,
        sites,
        alpha=0.0,
        uav_xy0=problem.uav_xy0,
        status="brute_force",
        t0=t0,
        before=grid.shape[0],
        after=u,
        upper_bound=None,
    )


def _brute_force_alpha_pos(
    problem: CoverageProblem, red: ReducedColumns, max_combinations: int, t0: float
) -> MilpResult:
    """Every assignment of each UAV to one of its candidates (its start, or a class's nearest site)."""
    m, w, xy0, a = problem.num_uavs, problem.weights, problem.uav_xy0, problem.alpha
    assert xy0 is not None  # CoverageProblem.build: alpha > 0 needs uav_xy0
    cands = per_uav_candidates(red, problem.grid, problem.nodes, xy0, problem.r_cov_m, prune=False)
    sizes = [c[0].shape[0] for c in cands]
    total = math.prod(sizes)
    if total > max_combinations:
        raise ValueError(f"brute force would enumerate {total} assignments (> {max_combinations})")
    best_val = -math.inf
    best: tuple[int, ...] = ()
    for chunk in _chunks(itertools.product(*[range(s) for s in sizes]), 50_000):
        idx = np.asarray(chunk, dtype=np.int64)
        hit = np.zeros((idx.shape[0], problem.nodes.shape[0]), dtype=bool)
        pen = np.zeros(idx.shape[0])
        for i, (cov, d, _) in enumerate(cands):
            hit |= cov[idx[:, i]]
            pen += d[idx[:, i]]
        vals = hit.astype(np.float64) @ w - a * pen
        j = int(np.argmax(vals))
        if vals[j] > best_val + 1e-12:
            best_val, best = float(vals[j]), tuple(int(v) for v in idx[j])
    sites = np.vstack([cands[i][2][best[i]] for i in range(m)])
    return finish(
        problem,
        sites,
        alpha=a,
        uav_xy0=xy0,
        status="brute_force",
        t0=t0,
        before=m * (problem.grid.shape[0] + 1),
        after=int(sum(sizes)),
        upper_bound=None,
    )


def _chunks(it: Iterable[_T], size: int) -> Iterator[list[_T]]:
    buf: list[_T] = []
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
    """Mean optimal coverage over node snapshots (the bound of design.md#milp-reference).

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
            flat[s],
            m,
            r_cov_m,
            spacing_m=spacing_m,
            area_m=area_m,
            alpha=alpha,
            uav_xy0=None if xy0_flat is None else xy0_flat[s],
            weights=weights,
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
