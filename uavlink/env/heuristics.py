"""Built-in demo policies for DroneConnect (no learning involved).

``greedy_forces`` is a decentralized Lloyd-style coverage controller: each
UAV steers toward the centroid of the nodes it senses (its observation's
node mask) that are nearer to it than to any other UAV, with a damped
proportional force; a UAV with no such node heads for the area centre.
"Nearer than any other UAV" uses the other UAVs' positions, which the
policy's observation does not hold, so this is a demo baseline, not a
policy under the paper's information constraints.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavlink.world import WorldParams, uav_node_distance_m
from uavlink.world.observation import sensing_mask

KP_PER_S2 = 1.0
"""Proportional gain: force per metre of error, per kg."""
KD_PER_S = 2.0
"""Damping gain (critical for KP = 1): force per m/s of velocity, per kg."""


def greedy_forces(state: Any, p: WorldParams) -> np.ndarray:
    """[B, M, 2] forces (N) for a numpy WorldState of batch B."""
    uav = np.asarray(state.uav_pos_m, dtype=np.float64)
    vel = np.asarray(state.uav_vel_m_s, dtype=np.float64)
    node = np.asarray(state.node_pos_m, dtype=np.float64)
    dist = uav_node_distance_m(uav, node)  # [B, M, N]
    sensed = sensing_mask(dist, p)
    nearest = dist == dist.min(axis=-2, keepdims=True)  # node l is "mine" if I am its nearest UAV
    mine = (sensed & nearest).astype(np.float64)
    count = mine.sum(axis=-1, keepdims=True)  # [B, M, 1]
    centroid = (mine @ node) / np.maximum(count, 1.0)  # [B, M, 2]
    return steer(centroid, count, uav, vel, p)


def steer(target: np.ndarray, count: np.ndarray, uav: np.ndarray, vel: np.ndarray, p: WorldParams) -> np.ndarray:
    """[B, M, 2] damped proportional forces toward ``target`` [B, M, 2]; a UAV whose ``count`` [B, M, 1]
    of assigned nodes is 0 heads for the area centre instead. Shared with the diagnostics in results/diag."""
    target = np.where(count > 0, target, np.full_like(target, 0.5 * p.area_m))
    force = p.uav_mass_kg * (KP_PER_S2 * (target - uav) - KD_PER_S * vel)
    return np.clip(force, -p.max_force_n, p.max_force_n).astype(np.float32)


def random_forces(rng: np.random.Generator, p: WorldParams, batch: int = 1) -> np.ndarray:
    """[B, M, 2] forces uniform in the action box."""
    return rng.uniform(-p.max_force_n, p.max_force_n, size=(batch, p.num_uavs, 2)).astype(np.float32)
