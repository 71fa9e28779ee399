"""The two HiGHS models (``scipy.optimize.milp``) over reduced columns: alpha == 0 (binary x_k per
column class, ``sum x_k <= M``) and alpha > 0 (binary y_ik, UAV i at candidate k), plus the greedy
fallback used when a solve times out before HiGHS has any incumbent.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import Bounds, LinearConstraint, milp

from .milp_columns import ReducedColumns

# HiGHS status codes as returned by scipy.optimize.milp.
_STATUS_NAMES = {
    0: "optimal",
    1: "time_limit",
    2: "infeasible",
    3: "unbounded",
    4: "error",
}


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


def greedy_classes(cover: NDArray[np.bool_], w: NDArray[np.float64], m: int) -> list[int]:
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


def solve_alpha0(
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


def solve_alpha_pos(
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
