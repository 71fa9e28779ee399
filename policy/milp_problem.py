"""The static max-coverage instance, validated once, and its geometry (the candidate grid and the
site-by-node coverage matrix). Pure: numpy in, frozen dataclasses out.

Conventions: area ``[0, area_m]^2``, x east, y north, origin at the south-west corner (design.md#world).
A node is covered iff its Euclidean distance to a UAV is ``<= r_cov_m`` (a 1e-9 m^2 slack absorbs float
noise for nodes exactly on the circle).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Reduction = Literal["none", "dedup", "dominance"]
Placement = Literal["nearest", "centroid"]

#: Squared-distance slack so that a node exactly on the coverage circle counts
#: as covered regardless of float rounding.
_COVER_EPS_M2 = 1e-9
#: Tolerance for "inside the area" checks on input coordinates.
_AREA_TOL_M = 1e-6


@dataclass(frozen=True)
class MilpResult:
    """Outcome of one static max-coverage solve.

    Attributes:
        covered: bool [N], node j covered by the returned placement.
        num_covered: number of covered nodes (unweighted count).
        coverage: covered weight / total weight (= num_covered / N when
            unweighted). This is the quantity the design doc's tables report.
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
class CoverageProblem:
    """One static max-coverage instance, checked once for every solver (``CoverageProblem.build``).

    Attributes:
        nodes: float [N, 2] node positions (m) inside ``[0, area_m]^2``.
        num_uavs: M >= 1.
        r_cov_m: coverage radius (m), > 0.
        spacing_m: candidate grid spacing (m), > 0 (see ``candidate_grid``).
        area_m: side of the square area (m), > 0.
        alpha: relocation penalty per metre, in node weight (>= 0; 0 is the teleport bound).
        uav_xy0: float [M, 2] start positions, or None (needed when alpha > 0).
        weights: float [N] node weights, non-negative with a positive sum (ones by default).
    """

    nodes: NDArray[np.float64]
    num_uavs: int
    r_cov_m: float
    spacing_m: float
    area_m: float
    alpha: float
    uav_xy0: NDArray[np.float64] | None
    weights: NDArray[np.float64]

    @classmethod
    def build(
        cls,
        nodes_xy: ArrayLike,
        num_uavs: int,
        r_cov_m: float = 12.0,
        *,
        spacing_m: float = 2.0,
        area_m: float = 100.0,
        alpha: float = 0.0,
        uav_xy0: ArrayLike | None = None,
        weights: ArrayLike | None = None,
    ) -> CoverageProblem:
        """Check every argument and raise ``ValueError`` naming the first bad one.

        Bad: wrong shapes, NaN/inf, points outside the area, M < 1, a non-positive radius, spacing
        or area, a negative alpha or weight, alpha > 0 without ``uav_xy0``.
        """
        m = _check_num_uavs(num_uavs)
        r_cov = _check_positive("r_cov_m", r_cov_m)
        area = _check_positive("area_m", area_m)
        spacing = _check_positive("spacing_m", spacing_m)
        a = _check_alpha(alpha)
        nodes = _check_points("nodes_xy", nodes_xy, area)
        w = _check_weights(weights, nodes.shape[0])
        xy0 = None if uav_xy0 is None else _check_points("uav_xy0", uav_xy0, area, rows=m)
        if a > 0 and xy0 is None:
            raise ValueError("alpha > 0 needs uav_xy0 (the relocation penalty is measured from it)")
        return cls(
            nodes=nodes, num_uavs=m, r_cov_m=r_cov, spacing_m=spacing, area_m=area, alpha=a, uav_xy0=xy0, weights=w
        )

    @property
    def grid(self) -> NDArray[np.float64]:
        """The read-only [K, 2] candidate sites."""
        return candidate_grid(self.area_m, self.spacing_m)

    def cover(self) -> NDArray[np.bool_]:
        """Bool [K, N]: grid site k covers node j."""
        return coverage_matrix(self.nodes, self.grid, self.r_cov_m)


def finish(
    problem: CoverageProblem,
    sites_xy: NDArray[np.float64],
    *,
    alpha: float,
    uav_xy0: NDArray[np.float64] | None,
    status: str,
    t0: float,
    before: int,
    after: int,
    upper_bound: float | None,
) -> MilpResult:
    """Evaluate a placement from scratch so every field is self-consistent."""
    w = problem.weights
    covered = coverage_matrix(problem.nodes, sites_xy, problem.r_cov_m).any(axis=0)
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
        raise ValueError(f"{name} lies outside the area [0, {area_m}]^2 (origin is the south-west corner)")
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


def check_reduction(reduction: str) -> Reduction:
    if reduction not in ("none", "dedup", "dominance"):
        raise ValueError(f"reduction must be 'none', 'dedup' or 'dominance', got {reduction!r}")
    return reduction  # type: ignore[return-value]


# --------------------------------------------------------------------------
# Grid and coverage matrix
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


def coverage_matrix(nodes_xy: NDArray[np.float64], sites_xy: NDArray[np.float64], r_cov_m: float) -> NDArray[np.bool_]:
    """Bool [K, N]: site k covers node j iff ``||s_k - u_j|| <= r_cov_m``."""
    # Per-axis broadcasting avoids a [K, N, 2] temporary and a slow reduction
    # over a length-2 axis; this is a large share of a reduced solve's time.
    dx = sites_xy[:, 0:1] - nodes_xy[None, :, 0]
    dy = sites_xy[:, 1:2] - nodes_xy[None, :, 1]
    return dx * dx + dy * dy <= r_cov_m * r_cov_m + _COVER_EPS_M2
