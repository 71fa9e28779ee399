"""The centralized critic V(s) of CTDE (paper section III.C), used only in training.

It reads the global state s = {S_i} U {u_j} as ``(uav [B,M,4], nodes [B,N,4])``
(``DroneConnectVectorEnv.global_state()``: scaled positions and velocities)
and returns one value per env (the team reward is shared), or with ``per_agent`` one value per
UAV [B, M] (``reward_mode = 'difference'``: each UAV has its own reward).

Coverage depends on UAV-node distances, so besides per-entity embeddings
the critic builds a feature for every (UAV, node) pair from both embeddings
and their offset/distance (in units of r_cov), pools it over UAVs (max and
mean: "is node j near some UAV / how many") and over nodes, and then
pools those over nodes and UAVs (mean and max). Every pooling is a
symmetric function, so V is invariant to permuting UAVs or nodes (the per-agent
values permute with the UAVs), and it accepts any M >= 1 and N >= 1.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from uavlink.world import GLOBAL_NODE_DIM, GLOBAL_UAV_DIM

from .actor import MLP1, init_linear


class SetCritic(nn.Module):
    def __init__(
        self,
        hidden: int = 64,
        pos_scale: float = 50.0 / 12.0,
        generator: torch.Generator | None = None,
        per_agent: bool = False,
    ) -> None:
        """``pos_scale`` turns a difference of scaled positions into units of r_cov
        (half the area / r_cov with the design defaults)."""
        super().__init__()
        h = hidden
        self.pos_scale = float(pos_scale)
        self.uav_enc = MLP1(GLOBAL_UAV_DIM, h, h, generator)
        self.node_enc = MLP1(GLOBAL_NODE_DIM, h, h, generator)
        # pair layer: W [e_i; e_j; geo_ij] + b, written as three linears so no [B,M,N,2h+3] concat is built
        self.pair_u = init_linear(nn.Linear(h, h), math.sqrt(2.0), generator)
        self.pair_n = init_linear(nn.Linear(h, h, bias=False), math.sqrt(2.0), generator)
        self.pair_g = init_linear(nn.Linear(3, h, bias=False), math.sqrt(2.0), generator)
        self.per_agent = bool(per_agent)
        # per agent: the pooled team features beside UAV i's own (mean and max over its pairs)
        self.out = MLP1(8 * h if per_agent else 6 * h, 2 * h, 1, generator)

    def forward(self, uav: Tensor, nodes: Tensor) -> Tensor:
        """uav [B,M,4], nodes [B,N,4] -> V [B], or [B,M] per agent (in the normalized value scale when
        value norm is on).

        The pair layer is relu(W_u e_i + W_n e_j + W_g [off_ij; dist_ij] + b). The offset part of W_g is
        linear in the positions (off_ij = s (x_j - p_i)), so it is folded into the per-UAV and per-node
        terms and only the distance term is formed per pair: the same function as building
        [B,M,N,3] geometry and multiplying it by W_g (``forward_reference``), several times cheaper.
        """
        s = self.pos_scale
        wg = self.pair_g.weight  # [h, 3]: (off_x, off_y, dist)
        w_off = wg[:, :2].t() * s  # [2, h]
        au = self.pair_u(self.uav_enc(uav)) - torch.matmul(uav[..., :2], w_off)  # [B,M,h]
        an = self.pair_n(self.node_enc(nodes)) + torch.matmul(nodes[..., :2], w_off)  # [B,N,h]
        dist = torch.cdist(uav[..., :2].contiguous(), nodes[..., :2].contiguous()) * s  # [B,M,N]
        pair = torch.addcmul(au[:, :, None] + an[:, None], dist[..., None], wg[:, 2])  # [B,M,N,h]
        return self._pool(F.relu(pair))

    def forward_reference(self, uav: Tensor, nodes: Tensor) -> Tensor:
        """The pair layer written out literally (tests hold ``forward`` equal to it)."""
        eu = self.uav_enc(uav)  # [B,M,h]
        en = self.node_enc(nodes)  # [B,N,h]
        off = (nodes[:, None, :, :2] - uav[:, :, None, :2]) * self.pos_scale  # [B,M,N,2]
        dist = off.norm(dim=-1, keepdim=True)
        geo = torch.cat([off, dist], dim=-1)
        pair = F.relu(self.pair_u(eu)[:, :, None] + self.pair_n(en)[:, None] + self.pair_g(geo))  # [B,M,N,h]
        return self._pool(pair, literal=True)

    def _pool(self, pair: Tensor, literal: bool = False) -> Tensor:
        per_node = torch.cat([pair.amax(dim=1), pair.mean(dim=1)], dim=-1)  # [B,N,2h]
        per_uav = pair.mean(dim=2)  # [B,M,h]
        pooled = torch.cat([per_node.mean(1), per_node.amax(1), per_uav.mean(1), per_uav.amax(1)], dim=-1)
        if not self.per_agent:
            return self.out(pooled).squeeze(-1)
        own_max = pair.amax(dim=2)  # [B,M,h]
        if literal:
            m = pair.shape[1]
            own = torch.cat([pooled[:, None].expand(-1, m, -1), per_uav, own_max], dim=-1)  # [B,M,8h]
            return self.out(own).squeeze(-1)
        # The first layer on [pooled; per_uav; own_max] split by columns: the pooled part is the same for
        # every UAV, so it is multiplied once per env instead of once per UAV and no [B,M,8h] copy is
        # built (the critic's update ran about 1.7x the team critic's cost with the concat).
        fc1 = self.out.fc1
        k, h = pooled.shape[-1], per_uav.shape[-1]
        w = fc1.weight
        hid = (
            F.linear(pooled, w[:, :k], fc1.bias)[:, None]
            + F.linear(per_uav, w[:, k : k + h])
            + F.linear(own_max, w[:, k + h :])
        )
        return self.out.fc2(F.relu(hid)).squeeze(-1)


def build_critic(
    cfg, generator: torch.Generator | None = None, coverage_radius_m: float = 12.0, area_m: float = 100.0
) -> SetCritic:
    return SetCritic(
        cfg.critic_hidden, 0.5 * area_m / coverage_radius_m, generator, per_agent=cfg.reward_mode == "difference"
    )
