"""The DroneConnect core: ``reset`` / ``step`` / ``observe`` over batched arrays.

State arrays have leading batch dimensions ``[B, ...]`` and live in numpy
or torch (CPU or GPU); the functions are pure and read their randomness
from the counter-based keys in the state, never from a global RNG. The
gymnasium, vector and PettingZoo envs are thin adapters over this module,
and the flight stack's world uses the same node mobility, channel and
coverage functions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import rng
from .channel import (
    adjacency,
    complete_graph,
    link_snr_db,
    pair_adjacency,
    pair_distance_m,
    pair_offset_xy,
    pair_snr_db,
)
from .dynamics import node_move, node_velocity, uav_response_step, uav_step
from .metrics import CoverageStats, coverage_from_distance, uav_node_geometry
from .observation import Observation, encode_global, encode_nodes_xy, encode_self, encode_uavs
from .params import WorldParams
from .xp import backend, device, is_torch, namespace


@dataclass(frozen=True)
class WorldState:
    uav_pos_m: Any  # [B, M, 2] env frame (x east, y north)
    uav_vel_m_s: Any  # [B, M, 2]
    node_pos_m: Any  # [B, N, 2]
    node_wp_m: Any  # [B, N, 2] current waypoint
    node_speed_m_s: Any  # [B, N] speed of the current leg
    key: Any  # [B] int64 scenario key (see rng.scenario_key)
    step: Any  # [B] int64 steps since reset
    uav_vref_m_s: Any = None  # [B, M, 2] velocity reference, with a vehicle response (WorldParams.has_response)
    response_gain_1_s: Any = None  # [B, 1, 1] 1 / tau of each episode's vehicle response

    def replace(self, **kw: Any) -> WorldState:
        return dataclasses.replace(self, **kw)

    @property
    def node_vel_m_s(self) -> Any:
        return node_velocity(self.node_pos_m, self.node_wp_m, self.node_speed_m_s)


def _draw(key: Any, stream: int, step: Any, *index: Any, dtype: Any) -> Any:
    """Uniform draws keyed on (key, stream, step, *index); index arrays broadcast
    against the trailing dimensions, key/step are [B]."""
    h = rng.hash_keys(key, stream, step)
    extra = max((getattr(i, "ndim", 0) for i in index), default=0)
    h = h.reshape(tuple(h.shape) + (1,) * extra)
    for i in index:
        h = rng.combine(h, i)
    return rng.uniform(h, dtype)


def _index(xp: Any, n: int, dev: Any, ndim: int, axis: int) -> Any:
    shape = [1] * ndim
    shape[axis] = n
    return xp.reshape(xp.arange(n, dtype=xp.int64, device=dev), tuple(shape))


def initial_state(key: Any, p: WorldParams, dtype: Any = None) -> WorldState:
    """The start state of each episode keyed by ``key`` ([B] int64): UAVs and
    nodes uniform in the area, UAVs at rest, nodes on their first leg."""
    xp = namespace(key)
    dev = device(key)
    dtype = dtype if dtype is not None else xp.float32
    m, n = p.num_uavs, p.num_nodes
    zero = xp.zeros_like(key)
    ui, ua = _index(xp, m, dev, 2, 0), _index(xp, 2, dev, 2, 1)
    ni, na = _index(xp, n, dev, 2, 0), _index(xp, 2, dev, 2, 1)
    uav = _draw(key, rng.STREAM_UAV_INIT, zero, ui, ua, dtype=dtype) * p.area_m
    node = _draw(key, rng.STREAM_NODE_INIT, zero, ni, na, dtype=dtype) * p.area_m
    wp = _draw(key, rng.STREAM_NODE_WAYPOINT, zero, ni, na, dtype=dtype) * p.area_m
    speed = _node_speed(_draw(key, rng.STREAM_NODE_SPEED, zero, _index(xp, n, dev, 1, 0), dtype=dtype), p)
    if not p.has_response:
        return WorldState(uav, xp.zeros_like(uav), node, wp, speed, key, zero)
    tau = p.response_tau_s + xp.zeros_like(uav[..., 0, 0])
    if p.response_tau_max_s > p.response_tau_s:
        tau = tau + (p.response_tau_max_s - p.response_tau_s) * _draw(key, rng.STREAM_RESPONSE_TAU, zero, dtype=dtype)
    gain = xp.reshape(1.0 / tau, tuple(tau.shape) + (1, 1))
    return WorldState(uav, xp.zeros_like(uav), node, wp, speed, key, zero, xp.zeros_like(uav), gain)


def _node_speed(u: Any, p: WorldParams) -> Any:
    return p.node_speed_min_m_s + (p.node_speed_max_m_s - p.node_speed_min_m_s) * u


def step_nodes(
    node_pos_m: Any, node_wp_m: Any, node_speed_m_s: Any, key: Any, next_step: Any, p: WorldParams
) -> tuple[Any, Any, Any]:
    """Random-waypoint update of the nodes from ``next_step - 1`` to ``next_step``.

    A node that arrives takes the waypoint and speed drawn from keys
    (key, stream, next_step, node), so the flight-stack world reproduces
    them. Only arriving nodes are drawn (legs last hundreds of steps).
    """
    # Same result as dynamics.node_step, whose select over every node is replaced
    # by writing the (few) arrived nodes onto their waypoints.
    pos, dist, travel = node_move(node_pos_m, node_wp_m, node_speed_m_s, p)
    if is_torch(pos) and pos.device.type != "cpu":
        return _arrivals_device(pos, dist <= travel, node_wp_m, node_speed_m_s, key, next_step, p)
    # numpy, and CPU torch through zero-copy numpy views: the arrival search,
    # the gathers and scatters of a few nodes and the uint32 hash are all
    # much cheaper there than in torch's CPU kernels.
    n = pos.shape[-2]
    arrived = _host(dist) <= _host(travel)
    flat = np.flatnonzero(arrived)
    if flat.shape[0] == 0:
        return pos, node_wp_m, node_speed_m_s
    b_idx, n_idx = np.divmod(flat, n) if arrived.ndim == 2 else (None, flat)
    wp = _copy(node_wp_m)
    speed = _copy(node_speed_m_s)
    pos_h, wp_h, speed_h = _host(pos), _host(wp), _host(speed)
    k, t = _host(key), _host(next_step)
    if arrived.ndim == 2:
        k, t = k[b_idx], t[b_idx]
        where: tuple[Any, ...] = (b_idx, n_idx)
    else:  # unbatched [N] arrays with scalar key and step
        k, t = np.broadcast_to(k, n_idx.shape), np.broadcast_to(t, n_idx.shape)
        where = (n_idx,)
    pos_h[where] = wp_h[where]
    n_k = rng.to_u32(n_idx) + np.uint32(rng._GOLDEN)
    hw = rng.combine_u32(rng.hash_keys_u32(k, rng.STREAM_NODE_WAYPOINT, t), n_k)
    axis_k = np.array([rng.key_u32(0), rng.key_u32(1)], dtype=np.uint32)
    hw = rng.combine_u32(hw[:, None], axis_k[None, :])
    hs = rng.combine_u32(rng.hash_keys_u32(k, rng.STREAM_NODE_SPEED, t), n_k)
    wp_h[where] = rng.uniform_u32(hw, wp_h.dtype) * wp_h.dtype.type(p.area_m)
    speed_h[where] = _node_speed(rng.uniform_u32(hs, speed_h.dtype), p)
    return pos, wp, speed


def _host(x: Any) -> np.ndarray:
    """A numpy view of a numpy array or CPU tensor (no copy)."""
    return x.numpy() if is_torch(x) else np.asarray(x)


def _arrivals_device(
    pos: Any, arrived: Any, wp: Any, speed: Any, key: Any, next_step: Any, p: WorldParams
) -> tuple[Any, Any, Any]:
    """``step_nodes``' arrivals on an accelerator: the int64 hash in torch."""
    b_idx, n_idx = arrived.nonzero(as_tuple=True)
    if b_idx.shape[0] == 0:
        return pos, wp, speed
    pos[b_idx, n_idx] = wp[b_idx, n_idx]
    k = key[b_idx]
    t = next_step[b_idx]
    xp = namespace(pos)
    axis = xp.asarray([0, 1], dtype=xp.int64, device=device(pos))
    hw = rng.combine(rng.combine(rng.hash_keys(k, rng.STREAM_NODE_WAYPOINT, t), n_idx)[:, None], axis[None, :])
    hs = rng.combine(rng.hash_keys(k, rng.STREAM_NODE_SPEED, t), n_idx)
    wp = _copy(wp)
    speed = _copy(speed)
    wp[b_idx, n_idx] = rng.uniform(hw, wp.dtype) * p.area_m
    speed[b_idx, n_idx] = _node_speed(rng.uniform(hs, speed.dtype), p)
    return pos, wp, speed


def _copy(x: Any) -> Any:
    return x.clone() if is_torch(x) else x.copy()


class Geometry(Sequence):
    """The UAV-node geometry of a state, which ``step`` returns and ``observe`` reuses.

    It reads as the pair (offsets [B, M, N, 2], distances [B, M, N]); the
    offsets are kept as their two components and stacked only on access.
    """

    __slots__ = ("dx", "dy", "dist", "_offset")

    def __init__(self, dx: Any, dy: Any, dist: Any) -> None:
        self.dx, self.dy, self.dist = dx, dy, dist
        self._offset = None

    @property
    def offset(self) -> Any:
        if self._offset is None:
            self._offset = backend(self.dx).stack([self.dx, self.dy], -1)
        return self._offset

    def __len__(self) -> int:
        return 2

    def __getitem__(self, i: Any) -> Any:
        return (self.offset, self.dist)[i]

    def __iter__(self):
        yield self.offset
        yield self.dist


def _geometry(uav_pos_m: Any, node_pos_m: Any) -> Geometry:
    return Geometry(*uav_node_geometry(uav_pos_m, node_pos_m))


def step(state: WorldState, force_n: Any, p: WorldParams) -> tuple[WorldState, CoverageStats, Any]:
    """Advance one dt under the forces ``force_n`` [B, M, 2] (clipped to the box).

    Returns the new state, the coverage statistics of the new state (whose
    ``reward`` is the team reward of this transition) and the UAV-node
    geometry, which ``observe`` reuses: a ``Geometry``, which also reads as
    the pair (offsets [B, M, N, 2], distances [B, M, N]).
    """
    vref = None
    if p.has_response:
        uav, vel, vref = uav_response_step(
            state.uav_pos_m, state.uav_vel_m_s, state.uav_vref_m_s, force_n, state.response_gain_1_s, p
        )
    else:
        uav, vel = uav_step(state.uav_pos_m, state.uav_vel_m_s, force_n, p)
    nxt = state.step + 1
    node, wp, speed = step_nodes(state.node_pos_m, state.node_wp_m, state.node_speed_m_s, state.key, nxt, p)
    new = WorldState(uav, vel, node, wp, speed, state.key, nxt, vref, state.response_gain_1_s)
    geo = _geometry(uav, node)
    return new, coverage_from_distance(geo.dist, p), geo


def comm_graph(state: WorldState, p: WorldParams) -> tuple[Any, Any]:
    """(SNR dB [B, M, M], adjacency bool [B, M, M]) at the state's step.

    UAVs fly at one altitude, so the 3-D link distance equals the 2-D one.
    """
    snr = link_snr_db(state.uav_pos_m, state.key, state.step, p.channel)
    return snr, adjacency(snr, p.channel, p.comm)


def comm_mask(state: WorldState, p: WorldParams, pair_dist_m: Any = None) -> Any:
    """The adjacency of ``comm_graph`` alone (no SNR matrix; no channel work under 'uc').

    ``pair_dist_m`` is ``channel.pair_distance_m`` of the UAV positions when the caller has it."""
    pos = state.uav_pos_m
    m = pos.shape[-2]
    if p.comm == "uc":
        return complete_graph(pos[..., 0], m)
    snr = pair_snr_db(pos, state.key, state.step, p.channel, pair_dist_m)
    return pair_adjacency(snr, p.channel, p.comm, m)


def observe(state: WorldState, p: WorldParams, geometry: Any = None) -> Observation:
    """Every UAV's local observation and the communication mask at the state's step.

    ``geometry`` is what ``step`` returns for this state (a ``Geometry`` or
    an (offsets, distances) pair); without it, it is computed here."""
    if geometry is None:
        geometry = _geometry(state.uav_pos_m, state.node_pos_m)
    if isinstance(geometry, Geometry):
        dx, dy, dist = geometry.dx, geometry.dy, geometry.dist
    else:
        offset, dist = geometry
        dx, dy = offset[..., 0], offset[..., 1]
    self_feat = encode_self(state.uav_pos_m, state.uav_vel_m_s, p)
    node_vel = node_velocity(state.node_pos_m, state.node_wp_m, state.node_speed_m_s)
    node_feat, node_mask = encode_nodes_xy(dx, dy, dist, node_vel, p)
    # The UAV pairs' offsets and distances, computed once for the UAV entities and the channel.
    pair_off = pair_dist = None
    if p.comm == "rc":
        pair_off = pair_offset_xy(state.uav_pos_m)
        pair_dist = pair_distance_m(state.uav_pos_m, pair_off)
    uav_feat, uav_mask = encode_uavs(state.uav_pos_m, state.uav_vel_m_s, p, pair_off, pair_dist)
    return Observation(
        self_feat, node_feat, node_mask, comm_mask(state, p, pair_dist), uav_feat, uav_mask, state.uav_pos_m
    )


def global_state(state: WorldState, p: WorldParams) -> tuple[Any, Any]:
    """The centralized critic's input: ([B, M, 4], [B, N, 4])."""
    return encode_global(state.uav_pos_m, state.uav_vel_m_s, state.node_pos_m, state.node_vel_m_s, p)


def keys_for(seeds: Any, episodes: Any) -> list[int]:
    """Scenario keys for python sequences of seeds and episode indices."""
    return [rng.scenario_key(int(s), int(e)) for s, e in zip(seeds, episodes)]
