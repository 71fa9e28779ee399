"""The full-information MILP re-planner of design.md#milp-reference.

A centralized oracle, not a learned policy: every ``replan_every`` steps it
solves the static max-coverage MILP on the true node positions, places each
chosen coverage column at the centroid of the grid cells that share it,
assigns UAVs to those sites by the Hungarian method (inside
``solve_max_coverage`` when ``uav_xy0`` is given), and flies each UAV to its
site with a brake-limited controller. It shows what the teleport bound
costs once UAVs must actually fly there, and it is the baseline the
decentralized RC+PO policy should beat.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from uavlink.world import WorldParams, core, coverage_stats, rng

from .milp import solve_max_coverage


@dataclass(frozen=True)
class PlannerConfig:
    replan_every: int = 1
    """Steps between MILP solves (1 = every step, as in design.md#milp-reference)."""
    spacing_m: float = 2.0
    """Candidate grid spacing of the MILP."""
    brake_margin: float = 1.0
    """Fraction of the maximum deceleration the approach profile plans with."""
    alpha: float = 0.0
    """Relocation penalty (node weight per metre) of the per-step MILP; a small
    value keeps the plan from jumping between equally good site sets."""
    placement: str = "centroid"
    """Where a chosen coverage column puts its UAV: "centroid" of the grid cells that share the column
    (design.md#milp-reference), or "nearest" of those cells to the UAV (the first version)."""

    def __post_init__(self) -> None:
        if not isinstance(self.replan_every, int) or self.replan_every < 1:
            raise ValueError(f"PlannerConfig.replan_every must be an integer >= 1, got {self.replan_every!r}")
        if not 0 < self.brake_margin <= 1:
            raise ValueError(f"PlannerConfig.brake_margin must be in (0, 1], got {self.brake_margin!r}")
        if self.placement not in ("nearest", "centroid"):
            raise ValueError(f"PlannerConfig.placement must be 'nearest' or 'centroid', got {self.placement!r}")
        if self.spacing_m <= 0:
            raise ValueError(f"PlannerConfig.spacing_m must be > 0, got {self.spacing_m!r}")


def brake_limited_force(
    pos_m: np.ndarray, vel_m_s: np.ndarray, target_m: np.ndarray, p: WorldParams, brake_margin: float = 0.8
) -> np.ndarray:
    """Force that tracks v_des = min(v_max, sqrt(2 a d)) toward the target, so a
    UAV arrives without overshooting; a is the per-axis force limit over the mass."""
    d = target_m - pos_m
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    a = brake_margin * p.max_force_n / p.uav_mass_kg
    speed = np.minimum(p.max_speed_m_s, np.sqrt(2.0 * a * dist))
    v_des = np.where(dist > 1e-6, d / np.maximum(dist, 1e-9) * speed, 0.0)
    force = p.uav_mass_kg * (v_des - vel_m_s) / p.dt_s
    return np.clip(force, -p.max_force_n, p.max_force_n)


def _covered_count(nodes_xy: np.ndarray, sites_xy: np.ndarray, p: WorldParams) -> int:
    """Nodes the sites would cover, by the world's own coverage metric."""
    return int(coverage_stats(sites_xy[None], nodes_xy[None], p).covered.sum())


@dataclass(frozen=True)
class PlannerRollout:
    coverage_per_step: np.ndarray
    """[E, T] covered fraction after each step."""
    overlap_rate: np.ndarray
    """[E, T]."""
    reward: np.ndarray
    """[E, T]."""
    node_snapshots: np.ndarray
    """[E, T, N, 2] node positions after each step (for a bound on the same episodes)."""

    @property
    def coverage_per_episode(self) -> np.ndarray:
        return self.coverage_per_step.mean(axis=1)


def rollout_planner(
    p: WorldParams,
    seeds: Sequence[int],
    cfg: PlannerConfig = PlannerConfig(),
    progress: Callable[[int, int], None] | None = None,
) -> PlannerRollout:
    """Fly the planner on the first episode of each seed (key = scenario_key(seed, 0))."""
    keys = np.asarray([rng.scenario_key(int(s), 0) for s in seeds], dtype=np.int64)
    state = core.initial_state(keys, p, dtype=np.float64)
    e, t_max, m = len(seeds), p.episode_steps, p.num_uavs
    sites = state.uav_pos_m.copy()
    cov = np.zeros((e, t_max))
    ovl = np.zeros((e, t_max))
    rew = np.zeros((e, t_max))
    snaps = np.zeros((e, t_max, p.num_nodes, 2))
    for t in range(t_max):
        if t % cfg.replan_every == 0:
            for b in range(e):
                res = solve_max_coverage(
                    state.node_pos_m[b],
                    m,
                    p.coverage_radius_m,
                    spacing_m=cfg.spacing_m,
                    area_m=p.area_m,
                    uav_xy0=state.uav_pos_m[b],
                    alpha=cfg.alpha,
                    placement=cfg.placement,
                )
                # Keep the current plan while it is still optimal: the MILP optimum is rarely
                # unique, and jumping between equally good site sets wastes flight time.
                if _covered_count(state.node_pos_m[b], sites[b], p) < res.num_covered:
                    sites[b] = res.sites_xy
        force = brake_limited_force(state.uav_pos_m, state.uav_vel_m_s, sites, p, cfg.brake_margin)
        state, stats, _ = core.step(state, force, p)
        cov[:, t] = stats.coverage
        ovl[:, t] = stats.overlap_rate
        rew[:, t] = stats.reward
        snaps[:, t] = state.node_pos_m
        if progress is not None:
            progress(t + 1, t_max)
    return PlannerRollout(cov, ovl, rew, snaps)
