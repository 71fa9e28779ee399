"""Observation and action spaces of DroneConnect, built once from a WorldParams.

The observation features are the ones ``uavlink.world.observation`` encodes
(design.md#observation-and-messages). The Box bounds are the exact bounds of those features
widened by a relative margin of ``BOUND_MARGIN`` so that float32 rounding
(for example a velocity clipped to exactly v_max) can never leave the box.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

from uavlink.world import NODE_DIM, SELF_DIM, UAV_DIM, WorldParams

BOUND_MARGIN = 1e-5
"""Relative widening of every Box bound (float32 has about 1.2e-7 resolution)."""


def _widen(x: np.ndarray) -> np.ndarray:
    return (x * (1.0 + BOUND_MARGIN)).astype(np.float32)


def self_bounds() -> np.ndarray:
    """|feature| bounds of S_i = [(p - A/2)/(A/2), v / v_max]: all 1."""
    return _widen(np.ones(SELF_DIM, dtype=np.float64))


def node_bounds(p: WorldParams) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of x_il = [dx/r_s, dy/r_s, v_x/v_node_max, v_y/v_node_max, |d|/r_s]."""
    reach = p.area_m if p.obs == "fo" else min(p.area_m, p.sensing_radius_m)
    rel = reach / p.sensing_radius_m
    dist = p.area_m * math.sqrt(2.0) if p.obs == "fo" else min(p.area_m * math.sqrt(2.0), p.sensing_radius_m)
    dist /= p.sensing_radius_m
    high = np.array([rel, rel, 1.0, 1.0, dist], dtype=np.float64)
    low = np.array([-rel, -rel, -1.0, -1.0, 0.0], dtype=np.float64)
    return _widen(low), _widen(high)


def uav_bounds(p: WorldParams) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of y_ik = [dx/r_s, dy/r_s, dv_x/(2 v_max), dv_y/(2 v_max), |d|/r_s]: the node
    feature's ranges (offsets and distance in r_s units, velocities scaled into [-1, 1])."""
    return node_bounds(p)


def _pos_box(shape: tuple[int, ...], p: WorldParams) -> spaces.Box:
    return spaces.Box(np.float32(0.0), _widen(np.float64(p.area_m)), shape=shape + (2,), dtype=np.float32)


def observation_space(p: WorldParams) -> spaces.Dict:
    """The team observation: a leading agent axis of size M on every entry."""
    m, n = p.num_uavs, p.num_nodes
    s = self_bounds()
    lo, hi = node_bounds(p)
    ulo, uhi = uav_bounds(p)
    return spaces.Dict(
        {
            "self": spaces.Box(np.broadcast_to(-s, (m, SELF_DIM)), np.broadcast_to(s, (m, SELF_DIM)), dtype=np.float32),
            "nodes": spaces.Box(
                np.broadcast_to(lo, (m, n, NODE_DIM)), np.broadcast_to(hi, (m, n, NODE_DIM)), dtype=np.float32
            ),
            "node_mask": spaces.MultiBinary([m, n]),
            "uavs": spaces.Box(
                np.broadcast_to(ulo, (m, m, UAV_DIM)), np.broadcast_to(uhi, (m, m, UAV_DIM)), dtype=np.float32
            ),
            "uav_mask": spaces.MultiBinary([m, m]),
            "comm_mask": spaces.MultiBinary([m, m]),
            "pos": _pos_box((m,), p),
        }
    )


def agent_observation_space(p: WorldParams) -> spaces.Dict:
    """One UAV's observation (the PettingZoo per-agent view)."""
    m, n = p.num_uavs, p.num_nodes
    s = self_bounds()
    lo, hi = node_bounds(p)
    ulo, uhi = uav_bounds(p)
    return spaces.Dict(
        {
            "self": spaces.Box(-s, s, dtype=np.float32),
            "nodes": spaces.Box(
                np.broadcast_to(lo, (n, NODE_DIM)), np.broadcast_to(hi, (n, NODE_DIM)), dtype=np.float32
            ),
            "node_mask": spaces.MultiBinary(n),
            "uavs": spaces.Box(
                np.broadcast_to(ulo, (m, UAV_DIM)), np.broadcast_to(uhi, (m, UAV_DIM)), dtype=np.float32
            ),
            "uav_mask": spaces.MultiBinary(m),
            "comm_mask": spaces.MultiBinary(m),
            "pos": _pos_box((), p),
        }
    )


def action_space(p: WorldParams) -> spaces.Box:
    """Forces in newtons, [-F_max, F_max] per axis (x east, y north), one row per UAV."""
    f = np.float32(p.max_force_n)
    return spaces.Box(-f, f, shape=(p.num_uavs, 2), dtype=np.float32)


def agent_action_space(p: WorldParams) -> spaces.Box:
    f = np.float32(p.max_force_n)
    return spaces.Box(-f, f, shape=(2,), dtype=np.float32)


def global_state_space(p: WorldParams) -> spaces.Box:
    """The flattened centralized-critic state: M*4 UAV features then N*4 node features."""
    size = 4 * (p.num_uavs + p.num_nodes)
    b = np.float32(1.0 + BOUND_MARGIN)
    return spaces.Box(-b, b, shape=(size,), dtype=np.float32)
