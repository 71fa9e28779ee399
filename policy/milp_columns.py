"""Column reduction for the coverage MILPs: merge sites that cover the same node set, drop empty and
dominated ones, and turn chosen column classes back into one position per UAV (see ``policy.milp``'s
docstring for why each reduction is exact).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from .milp_problem import Placement, Reduction, coverage_matrix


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
            re-planner's site: the centroid rule of design.md#milp-reference).
    """

    cover: NDArray[np.bool_]
    site_ids: NDArray[np.int64]
    class_of_site: NDArray[np.int64]
    num_before: int
    centroid_xy: NDArray[np.float64] | None = None

    @property
    def num_after(self) -> int:
        return int(self.cover.shape[0])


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


def place_classes(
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
    set covered longest while the nodes move (design.md#milp-reference).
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


def per_uav_candidates(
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
