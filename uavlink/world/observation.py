"""Observation encoding (design.md#observation-and-messages), written once for the env and the flight stack.

Per UAV i:
  self features  S_i  = [p_x, p_y, v_x, v_y], scaled to about [-1, 1]
  node features  x_il = [u_x - p_x, u_y - p_y, v_lx, v_ly, |u_l - p_i|], scaled
  node mask      1 where node l is sensed (always under FO, within r_s under PO)
  UAV features   y_ik = [p_kx - p_ix, p_ky - p_iy, v_kx - v_ix, v_ky - v_iy, |p_k - p_i|], scaled,
                 one slot per UAV k (the own slot i is always masked)
  UAV mask       1 where UAV k != i is sensed (every other UAV under FO, within r_s under PO);
                 under the 'paper' profile (the default) no UAV is sensed: these slots are all zero
                 and the other UAVs reach UAV i only through messages (WorldParams.obs_profile)
  comm mask      the channel adjacency (no self-loop; the policy adds it)
  position       the UAV's own position in env metres (what it puts in its messages, design.md#observation-and-messages)
Masked node and UAV slots are zeroed, so padding never leaks information.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import gather
from .channel import _pair_slot, pair_distance_m, pair_offset_xy
from .metrics import hypot_xy, uav_node_geometry, uav_node_offset_xy
from .params import WorldParams
from .xp import astype, backend, float_to_bool, is_cpu_torch, le_float, numel

SELF_DIM = 4
NODE_DIM = 5
UAV_DIM = 5
GLOBAL_UAV_DIM = 4
GLOBAL_NODE_DIM = 4


@dataclass(frozen=True)
class Observation:
    self_feat: Any
    """[..., M, 4] scaled own state."""
    node_feat: Any
    """[..., M, N, 5] scaled node features, zero where not sensed."""
    node_mask: Any
    """[..., M, N] bool, True where sensed."""
    comm_mask: Any
    """[..., M, M] bool adjacency, False on the diagonal."""
    uav_feat: Any = None
    """[..., M, M, 5] scaled features of the other UAVs, zero where not sensed (and on the diagonal)."""
    uav_mask: Any = None
    """[..., M, M] bool, True where UAV k != i is sensed."""
    pos_m: Any = None
    """[..., M, 2] own positions in env metres (carried by the messages)."""

    def as_dict(self) -> dict[str, Any]:
        """The env's observation dict (the keys every env adapter and the actor's batched path use)."""
        return {
            "self": self.self_feat,
            "nodes": self.node_feat,
            "node_mask": self.node_mask,
            "uavs": self.uav_feat,
            "uav_mask": self.uav_mask,
            "comm_mask": self.comm_mask,
            "pos": self.pos_m,
        }


def encode_self(uav_pos_m: Any, uav_vel_m_s: Any, p: WorldParams) -> Any:
    xp = backend(uav_pos_m)
    half = 0.5 * p.area_m
    pos = (uav_pos_m - half) / half
    vel = uav_vel_m_s / p.max_speed_m_s
    if pos.ndim == 3 and gather.enabled(pos, 2 * numel(pos)):
        return gather.interleave_pair(pos, vel)
    return xp.concat([pos, vel], -1)


def sensing_mask(dist_m: Any, p: WorldParams) -> Any:
    """[..., M, N] bool: which nodes each UAV senses."""
    xp = backend(dist_m)
    if p.obs == "fo":
        if xp is np:
            return np.ones(dist_m.shape, dtype=bool)
        return xp.ones(dist_m.shape, dtype=xp.bool, device=dist_m.device)
    return dist_m <= p.sensing_radius_m


def encode_nodes(
    uav_pos_m: Any, node_pos_m: Any, node_vel_m_s: Any, p: WorldParams, offset_m: Any = None, dist_m: Any = None
) -> tuple[Any, Any]:
    """Node features [..., M, N, 5] and sensing mask [..., M, N] for every (UAV, node) pair.

    ``offset_m`` (u_l - p_i) and ``dist_m`` may be passed in when the caller
    has them already; this is the hot path of the batched env.
    """
    if offset_m is None:
        dx, dy = uav_node_offset_xy(uav_pos_m, node_pos_m)
    else:
        dx, dy = offset_m[..., 0], offset_m[..., 1]
    if dist_m is None:
        dist_m = hypot_xy(dx, dy)
    return encode_nodes_xy(dx, dy, dist_m, node_vel_m_s, p)


def _scratch_like(name: str, x: Any) -> Any:
    """A reusable buffer shaped like ``x`` on the fast path, else None (a fresh result)."""
    if x.ndim == 3 and gather.enabled(x, numel(x)):
        return gather.scratch(name, tuple(x.shape), x)
    return None


def encode_nodes_xy(dx: Any, dy: Any, dist_m: Any, node_vel_m_s: Any, p: WorldParams) -> tuple[Any, Any]:
    """``encode_nodes`` from the offset components dx, dy and distances ([..., M, N])
    and the node velocities [..., N, 2]."""
    xp = backend(dx)
    po = p.obs == "po"
    if po:
        mf = le_float(dist_m, p.sensing_radius_m, out=_scratch_like("sense_f", dist_m))
        mask = float_to_bool(mf)
    else:
        mask = sensing_mask(dist_m, p)
    inv = 1.0 / p.sensing_radius_m
    inv_v = 1.0 / p.node_speed_max_m_s
    shape = tuple(dx.shape)
    rows = 1
    for s in shape:
        rows *= s
    if len(shape) == 3 and gather.enabled(dx, 5 * rows):
        # Each feature is written straight into its channel of the [..., 5] result
        # (a strided view): x * (mask / r) is x / r or a signed zero, one rounding,
        # so the values equal the per-feature products (x / r) * mask.
        import torch

        out = gather.result("node_feat", shape + (5,), dx)
        chan = out.movedim(-1, 0)  # [5, B, M, N] view
        vel = gather.scratch("node_vel_tiled", (2,) + shape, dx)
        gather.tile_xy(node_vel_m_s, shape[-2], out=vel)
        s_pos: Any = inv  # a tensor of per-pair scales under PO, the plain scale under FO
        s_vel: Any = inv_v
        if po:
            s_pos = torch.mul(mf, inv, out=gather.scratch("sense_inv", shape, dx))
            s_vel = torch.mul(mf, inv_v, out=gather.scratch("sense_inv_v", shape, dx))
        torch.mul(dx, s_pos, out=chan[0])
        torch.mul(dy, s_pos, out=chan[1])
        torch.mul(vel, s_vel, out=chan[2:4])
        torch.mul(dist_m, s_pos, out=chan[4])
        return out, mask
    node_vx, node_vy = node_vel_m_s[..., 0], node_vel_m_s[..., 1]
    feat = (
        xp.empty(shape + (5,), dtype=dx.dtype) if xp is np else xp.empty(shape + (5,), dtype=dx.dtype, device=dx.device)
    )
    if po:
        feat[..., 0] = (dx * inv) * mf
        feat[..., 1] = (dy * inv) * mf
        feat[..., 2] = (node_vx * inv_v)[..., None, :] * mf
        feat[..., 3] = (node_vy * inv_v)[..., None, :] * mf
        feat[..., 4] = (dist_m * inv) * mf
    else:
        feat[..., 0] = dx * inv
        feat[..., 1] = dy * inv
        feat[..., 2] = (node_vx * inv_v)[..., None, :]
        feat[..., 3] = (node_vy * inv_v)[..., None, :]
        feat[..., 4] = dist_m * inv
    return feat, mask


def encode_uav_pairs(pos_m: Any, vel_m_s: Any, other_pos_m: Any, other_vel_m_s: Any, p: WorldParams) -> tuple[Any, Any]:
    """Raw (unmasked) UAV entity features of every (observer, other) pair and their distances.

    pos_m, vel_m_s [..., A, 2] of the observers; other_* [..., K, 2] -> ([..., A, K, 5], [..., A, K]).
    The env passes the team twice (A = K = M); a flight agent passes itself (A = 1) and the other UAVs.
    """
    xp = backend(pos_m)
    dx, dy, dist = uav_node_geometry(pos_m, other_pos_m)
    inv = 1.0 / p.sensing_radius_m
    inv_v = 1.0 / (2.0 * p.max_speed_m_s)  # relative speeds lie in [-2 v_max, 2 v_max]
    dvx = other_vel_m_s[..., None, :, 0] - vel_m_s[..., :, None, 0]
    dvy = other_vel_m_s[..., None, :, 1] - vel_m_s[..., :, None, 1]
    feat = xp.stack([dx * inv, dy * inv, dvx * inv_v, dvy * inv_v, dist * inv], -1)
    return feat, dist


def uav_sensing_mask(dist_m: Any, p: WorldParams) -> Any:
    """[..., M, K] bool from the UAV-UAV distances: which other UAVs each UAV senses (never itself;
    none under the 'paper' profile)."""
    xp = backend(dist_m)
    if not p.senses_uavs:
        if xp is np:
            return np.zeros(dist_m.shape, dtype=bool)
        return xp.zeros(dist_m.shape, dtype=xp.bool, device=dist_m.device)
    m = dist_m.shape[-1]
    eye = np.eye(m, dtype=bool) if xp is np else xp.eye(m, dtype=xp.bool, device=dist_m.device)
    return sensing_mask(dist_m, p) & ~eye


def encode_uavs(
    uav_pos_m: Any, uav_vel_m_s: Any, p: WorldParams, pair_offset_xy: Any = None, pair_dist_m: Any = None
) -> tuple[Any, Any]:
    """The team's UAV entity features [..., M, M, 5] (zero where not sensed) and mask [..., M, M].

    ``pair_offset_xy`` and ``pair_dist_m`` are ``channel.pair_offset_xy`` /
    ``channel.pair_distance_m`` of ``uav_pos_m`` when the caller has them
    (``observe`` shares them with the channel); only the batched CPU path uses them.
    Under the 'paper' profile no UAV is sensed: zero features, an all-False mask.
    """
    m = uav_pos_m.shape[-2]
    shape = tuple(uav_pos_m.shape[:-1]) + (m,)
    if not p.senses_uavs:
        return _no_uavs(uav_pos_m, shape)
    rows = numel(uav_pos_m) // 2 * m
    if len(shape) == 3 and gather.enabled(uav_pos_m, 5 * rows):
        return _encode_uavs_pairs(uav_pos_m, uav_vel_m_s, p, pair_offset_xy, pair_dist_m)
    feat, dist = encode_uav_pairs(uav_pos_m, uav_vel_m_s, uav_pos_m, uav_vel_m_s, p)
    mask = uav_sensing_mask(dist, p)
    return feat * astype(mask, feat.dtype)[..., None], mask


def _no_uavs(uav_pos_m: Any, shape: tuple[int, ...]) -> tuple[Any, Any]:
    """Zero UAV features [..., M, M, 5] and an all-False mask [..., M, M], in the positions' backend."""
    xp = backend(uav_pos_m)
    if xp is np:
        return np.zeros(shape + (UAV_DIM,), uav_pos_m.dtype), np.zeros(shape, dtype=bool)
    dev = uav_pos_m.device
    if len(shape) == 3 and is_cpu_torch(uav_pos_m) and numel(uav_pos_m) * shape[-1] >= gather.MIN_ELEMENTS:
        # Zeroing a pooled result buffer (gather.result: one that nothing else refers to) spares the
        # fresh multi-MB allocation's page faults, most of what torch.zeros costs at large batches;
        # it is refilled every step, so what a caller wrote into an earlier result never shows.
        feat = gather.result("uav_feat_zero", shape + (UAV_DIM,), uav_pos_m).fill_(0.0)
        return feat, gather.result("uav_mask_zero", shape, uav_pos_m, xp.bool).fill_(False)
    return (
        xp.zeros(shape + (UAV_DIM,), dtype=uav_pos_m.dtype, device=dev),
        xp.zeros(shape, dtype=xp.bool, device=dev),
    )


def _encode_uavs_pairs(pos_m: Any, vel_m_s: Any, p: WorldParams, offset_xy: Any, dist_m: Any) -> tuple[Any, Any]:
    """``encode_uavs`` on the batched env's path (CPU torch, [B, M, 2]), in pair space.

    Each unordered pair's offset, relative velocity, distance and sensing bit
    are computed once (p_i - p_j for i < j; the distance is the channel's),
    masked, and spread to both (i, k) slots by exact +-1 matmuls (slot (i, k)
    holds p_k - p_i, the negated pair value above the diagonal), then
    interleaved into [B, M, M, 5] with the feature scales as in
    ``encode_nodes_xy``. The values equal the plain encoding's.
    """
    import torch

    b, m = pos_m.shape[0], pos_m.shape[-2]
    npair = m * (m - 1) // 2
    if offset_xy is None:
        offset_xy = pair_offset_xy(pos_m)
    if dist_m is None:
        dist_m = pair_distance_m(pos_m, offset_xy)
    dvx, dvy = pair_offset_xy(vel_m_s)
    pp = gather.scratch("uav_pair_planes", (6, b, npair), pos_m)  # dx, dy, dvx, dvy, dist, sensed
    if p.obs == "po":
        mf = le_float(dist_m, p.sensing_radius_m, out=pp[5])
        for c, v in enumerate((offset_xy[0], offset_xy[1], dvx, dvy, dist_m)):
            torch.mul(v, mf, out=pp[c])
    else:
        for c, v in enumerate((offset_xy[0], offset_xy[1], dvx, dvy, dist_m)):
            pp[c].copy_(v)
        pp[5].fill_(1.0)
    planes = gather.scratch("uav_planes", (6, b, m, m), pos_m)
    slot = _pair_slot(m)
    gather.spread_pairs(pp[0:4].view(4 * b, npair), slot, m, True, out=planes[0:4].view(4 * b, m * m))
    gather.spread_pairs(pp[4:6].view(2 * b, npair), slot, m, False, out=planes[4:6].view(2 * b, m * m))
    inv, inv_v = 1.0 / p.sensing_radius_m, 1.0 / (2.0 * p.max_speed_m_s)
    return gather.interleave(planes[0:5], (inv, inv, inv_v, inv_v, inv), name="uav_feat"), float_to_bool(planes[5])


def encode_global(
    uav_pos_m: Any, uav_vel_m_s: Any, node_pos_m: Any, node_vel_m_s: Any, p: WorldParams
) -> tuple[Any, Any]:
    """The centralized critic's state s = {S_i} U {u_j}: ([..., M, 4], [..., N, 4])."""
    xp = backend(uav_pos_m)
    half = 0.5 * p.area_m
    uav = encode_self(uav_pos_m, uav_vel_m_s, p)
    nodes = xp.concat([(node_pos_m - half) / half, node_vel_m_s / p.node_speed_max_m_s], -1)
    return uav, nodes


def decode_global_positions_m(global_feat: Any, p: WorldParams) -> Any:
    """Invert the position part of ``encode_global`` / ``encode_self``:
    [..., K, 4] features -> [..., K, 2] env positions in metres, clipped to
    the area (float rounding of the scaling can step a hair outside)."""
    xp = backend(global_feat)
    half = 0.5 * p.area_m
    return xp.clip(global_feat[..., :2] * half + half, 0.0, p.area_m)
