"""Coverage, nearest-UAV distance, the reward (paper eq. 1_reward) and the overlap rate."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import gather
from .params import WorldParams
from .xp import (
    astype,
    backend,
    clip_min,
    count_axis,
    float_to_bool,
    gt_float,
    le_float,
    mean_last,
    min_axis,
    numel,
    sum_axis,
)


def uav_node_offset_m(uav_pos_m: Any, node_pos_m: Any) -> Any:
    """[..., M, 2] and [..., N, 2] -> [..., M, N, 2] offsets u_l - p_i."""
    return node_pos_m[..., None, :, :] - uav_pos_m[..., :, None, :]


def norm2(v: Any) -> Any:
    """Euclidean norm over a last axis of size 2 (two multiplies beat a reduction here)."""
    x, y = v[..., 0], v[..., 1]
    return backend(v).sqrt(x * x + y * y)


def uav_node_distance_m(uav_pos_m: Any, node_pos_m: Any) -> Any:
    """[..., M, 2] and [..., N, 2] -> [..., M, N] distances."""
    return uav_node_geometry(uav_pos_m, node_pos_m)[2]


def hypot_xy(dx: Any, dy: Any, out: Any = None) -> Any:
    """sqrt(dx*dx + dy*dy) (this rounding, not hypot's), with in-place temporaries."""
    xp = backend(dx)
    if out is None:
        d = dx * dx
        d += dy * dy
    else:
        d = xp.multiply(dx, dx, out=out) if xp is np else xp.mul(dx, dx, out=out)
        d += xp.multiply(dy, dy, out=_scratch_like("dy2", dy)) if xp is not np else dy * dy
    if xp is np:
        return np.sqrt(d, out=d)
    return d.sqrt_()


def _scratch_like(name: str, x: Any) -> Any:
    """A reusable buffer shaped like ``x`` on the fast path, else None (a fresh result)."""
    if x.ndim == 3 and gather.enabled(x, numel(x)):
        return gather.scratch(name, tuple(x.shape), x)
    return None


def outer_diff(a: Any, b: Any) -> Any:
    """[..., M] and [..., N] -> [..., M, N] with out[..., i, l] = b[..., l] - a[..., i]."""
    return b[..., None, :] - a[..., :, None]


def uav_node_geometry(uav_pos_m: Any, node_pos_m: Any) -> tuple[Any, Any, Any]:
    """The offset components u_l - p_i (x, y) and the distances, each [..., M, N] contiguous.

    On CPU torch with many pairs the three live in one [3, ..., M, N] buffer
    and the offsets come from an exact matmul gather (``gather.outer_xy``).
    """
    m, n = uav_pos_m.shape[-2], node_pos_m.shape[-2]
    lead = tuple(uav_pos_m.shape[:-2])
    count = m * n
    for d in lead:
        count *= d
    if gather.enabled(uav_pos_m, count) and uav_pos_m.dtype == node_pos_m.dtype and len(lead) == 1:
        g = gather.result("geometry", (3,) + lead + (m, n), uav_pos_m)
        gather.outer_xy(uav_pos_m, node_pos_m, out=g[:2])
        hypot_xy(g[0], g[1], out=g[2])
        return g[0], g[1], g[2]
    dx = outer_diff(uav_pos_m[..., 0], node_pos_m[..., 0])
    dy = outer_diff(uav_pos_m[..., 1], node_pos_m[..., 1])
    return dx, dy, hypot_xy(dx, dy)


def uav_node_offset_xy(uav_pos_m: Any, node_pos_m: Any) -> tuple[Any, Any]:
    """The (x, y) components of ``uav_node_offset_m``, each [..., M, N]."""
    dx, dy, _ = uav_node_geometry(uav_pos_m, node_pos_m)
    return dx, dy


def count_over_uavs(x01: Any) -> Any:
    """[..., M, N] 0/1 floats -> [..., N] how many are 1 (exact: small integers)."""
    if gather.enabled(x01, numel(x01)) and x01.ndim == 3 and x01.is_contiguous():
        return gather.count_over_uavs(x01)
    return count_axis(x01, -2)


@dataclass(frozen=True)
class CoverageStats:
    nearest_m: Any
    """d_j: distance of node j to its nearest UAV, [..., N]."""
    covered: Any
    """c_j = 1[d_j <= r_cov], bool [..., N]."""
    covering_uavs: Any
    """How many UAVs are within r_cov of node j, int [..., N]."""
    coverage: Any
    """Covered fraction of the nodes, [...]."""
    overlap_rate: Any
    """Covered nodes seen by more than one UAV / covered nodes (0 when none), [...]."""
    reward: Any
    """lambda_cov mean_j c_j - lambda_dist mean_j d_j / r_cov, [...]."""


def coverage_stats(uav_pos_m: Any, node_pos_m: Any, p: WorldParams, dist_m: Any = None) -> CoverageStats:
    """Coverage statistics from the UAV-node distances [..., M, N] (computed when not given)."""
    if dist_m is None:
        dist_m = uav_node_distance_m(uav_pos_m, node_pos_m)
    return coverage_from_distance(dist_m, p)


def coverage_from_distance(dist_m: Any, p: WorldParams) -> CoverageStats:
    """``coverage_stats`` from the distances [..., M, N].

    Masks are float 0/1 and the short UAV axis is reduced by chains of
    binary ops or a matmul (exact: min, and sums of small integers); the
    overlap rate n_overlap / max(n_cov, 1) needs no select, as n_overlap = 0
    when n_cov = 0.
    """
    xp = backend(dist_m)
    rc = p.coverage_radius_m
    count_f = count_over_uavs(le_float(dist_m, rc, out=_scratch_like("cover_f", dist_m)))
    nearest = min_axis(dist_m, -2)
    cov_f = le_float(nearest, rc)
    n_cov = sum_axis(cov_f, -1)
    coverage = mean_last(cov_f)
    n_overlap = sum_axis(gt_float(count_f, 1.0), -1)
    overlap = n_overlap / clip_min(n_cov, 1.0)
    reward = p.lambda_cov * coverage - p.lambda_dist * mean_last(nearest) / rc
    return CoverageStats(nearest, float_to_bool(cov_f), astype(count_f, xp.int64), coverage, overlap, reward)


def difference_rewards(dist_m: Any, p: WorldParams) -> Any:
    """Each UAV's difference reward D_i = R(all UAVs) - R(all UAVs but i), [..., M].

    R is the team reward of ``coverage_from_distance`` (eq. 1_reward). Removing UAV i changes
    R only at the nodes where i is the nearest UAV: the coverage term loses node j when i is its only
    UAV within r_cov, and the distance term sees d_j grow to the second-nearest distance. So
    D_i = lambda_cov mean_j 1[d_ij <= r_cov, no other UAV within r_cov]
        + lambda_dist mean_j 1[i nearest to j] (second_j - nearest_j) / r_cov.
    A tie for the nearest gives second_j = nearest_j, so neither tied UAV is credited.

    Why: the team reward is shared by all M UAVs, so one UAV's action moves it by a fraction that its
    advantage estimate hardly sees (results/README.md, "The critic hardly sees one UAV's action").
    D_i holds only what UAV i changes now, and its gradient in UAV i's action is the team reward's:
    R(all but i) does not depend on it (Wolpert and Tumer's difference rewards). With one UAV, R of
    no UAVs is taken as 0, so D_0 = R: any constant gives the same gradient.
    """
    m = dist_m.shape[-2]
    if m < 2:
        return coverage_from_distance(dist_m, p).reward[..., None]
    xp = backend(dist_m)
    rc = p.coverage_radius_m
    srt = np.sort(dist_m, axis=-2) if xp is np else xp.sort(dist_m, dim=-2).values
    nearest, second = srt[..., 0, :], srt[..., 1, :]  # [..., N]
    within = le_float(dist_m, rc)  # [..., M, N] 0/1
    alone = le_float(count_over_uavs(within), 1.0)  # [..., N] at most one UAV covers j
    is_nearest = astype(dist_m == nearest[..., None, :], dist_m.dtype)  # [..., M, N]
    cov = mean_last(within * alone[..., None, :])
    gap = mean_last(is_nearest * (second - nearest)[..., None, :])
    return p.lambda_cov * cov + p.lambda_dist * gap / rc
