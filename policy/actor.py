"""The decentralized actors (paper section III) and the joint actor of the 'central' baseline.

``DualAttentionActor`` is the paper's actor, written as the parts that one
UAV runs by itself (A is any number of UAVs handled at once; the flight
stack uses A = 1):

    h0 = encode(self_feat [A,4], node_feat [A,N,5], node_mask [A,N], uav_feat [A,M,5], uav_mask [A,M]) -> [A,d]
        h^a_i = f_a(S_i), e_il = f_e(x_il), e_ik = f_u(y_ik)   (one-hidden-layer ReLU MLPs, width d/2)
        the sensed nodes and, under the 'sensed' profile (``obs_profile``), the sensed other UAVs
        form one entity set (design.md#observation-and-messages):
        q = W_q h^a, k = W_k e, v = W_v e; alpha = softmax_l(q.k / sqrt(d_k)) over sensed l
        E^agg = sum_l alpha_l v_l   (a UAV that senses nothing gets E^agg = 0, never NaN)
        h0 = [h^a; E^agg]
    h_k = aggregate(k, h_{k-1} [A,d], neigh_h [A,J,d], neigh_mask [A,J], pos [A,2], neigh_pos [A,J,2]) -> [A,d]
        neighbour self-attention over the received messages (the senders' h_{k-1} and, with
        ``message_pos``, their positions) plus the self-loop, with per-round W_q^c, W_k^c, W_v^c,
        then h_k = f_upd(h_{k-1}, m_k) (f_upd a GRUCell, or an MLP). With ``message_pos`` the edge
        feature e_ij = [p_j - p_i, |p_j - p_i|] / r_s enters keys and values through a small MLP g:
        k_j = W_k^c h_j + g_k(e_ij), v_j = W_v^c h_j + g_v(e_ij) (e_ii = 0 for the self-loop).
        J may be 0: the UAV then attends to itself only.
    force = head(h0, h_K) -> [A,2]
        mean of the Gaussian policy over [o_i embedding h0; h_K], in newtons:
        F_max * tanh(MLP([h0; h_K])), so it lies in [-F_max, F_max] (and is clamped to it).

The policy's std is state independent: ``action_log_std()``, which with ``bounded_std`` is squeezed
into [log_std_min, log_std_max] by a sigmoid, so an entropy bonus on the unsquashed Gaussian cannot
widen it without bound (it did: 0.61 -> 1.35 in the first version). ``forward_pre`` gives the
Gaussian's mean mu before the squash; with ``action_dist='tanh'`` (default)
training samples u ~ N(mu, exp(log_std)) and flies F_max tanh(u), with
'clip' it samples N(F_max tanh(mu), F_max exp(log_std)) and the env clips
(policy.ppo.sample_action). Evaluation and the flight stack use the
deterministic action F_max tanh(mu) = ``forward`` = ``head``. ``forward`` is the batched training path
over the env's observation dict ([B, M, ...] entries, ``uavlink.world.Observation.as_dict``); it runs
exactly the same parts (a test holds it equal to the per-UAV path).

``MLPActor`` (preset 'mappo') has the same three parts with no messages
(num_rounds = 0). ``JointActor`` (preset 'central') maps the joint
observation of all M UAVs to the joint action, so it has no per-UAV parts.
Both are in ``policy.actor_mlp``; the shared building blocks in ``policy.actor_layers``.
``policy.export`` writes a per-UAV actor's weights and config, and the flight stack rebuilds it from
this module (``policy.actor_file``). The modules stay TorchScript-compatible: actor files of earlier
versions are TorchScript exports of them.
"""

import math

import torch
from torch import Tensor, nn

from uavlink.world import NODE_DIM, SELF_DIM, UAV_DIM

# The shared building blocks and the actors without messages live in their own modules; they are
# re-exported here, where checkpoints, the actor file and the flight stack look them up.
from .actor_layers import (  # noqa: F401 - re-exported (comment above)
    _MASKED_SCORE,
    MLP1,
    checked_profile,
    init_linear,
    masked_attention,
    raw_log_std,
    squash_force,
    squeeze_log_std,
)
from .actor_mlp import JointActor, MLPActor, padded_obs, padded_obs_dim  # noqa: F401
from .actor_updates import GRUUpdate, MLPUpdate, ResidualLNUpdate, ResidualUpdate, make_update  # noqa: F401

EDGE_DIM = 3
"""e_ij = [dx, dy, |d|] / r_s, the neighbour-attention edge feature."""


class NeighbourRound(nn.Module):
    """One round k of neighbour self-attention with its own W_q^c, W_k^c, W_v^c and f_upd; with ``edge``,
    the sender's relative offset enters its key and value through g (one hidden ReLU layer)."""

    edge: bool
    d: int

    def __init__(self, d: int, update_fn: str, generator: torch.Generator | None, edge: bool = False) -> None:
        super().__init__()
        self.d = int(d)
        self.edge = bool(edge)
        self.wq = init_linear(nn.Linear(d, d, bias=False), 1.0, generator)
        self.wk = init_linear(nn.Linear(d, d, bias=False), 1.0, generator)
        self.wv = init_linear(nn.Linear(d, d, bias=False), 1.0, generator)
        self.upd = make_update(update_fn, d, generator)
        # nn.Identity keeps old (edge-free) checkpoints' state dicts unchanged.
        self.g = MLP1(EDGE_DIM, d, 2 * d, generator) if edge else nn.Identity()

    def forward(self, h_self: Tensor, h_all: Tensor, mask: Tensor, e_all: Tensor) -> Tensor:
        """h_self [A,d]; h_all [A,J,d] (self-loop included); mask [A,J] bool; e_all [A,J,3] -> h_k [A,d]."""
        k, v = self.wk(h_all), self.wv(h_all)
        if self.edge:
            g = self.g(e_all)
            k = k + g[..., : self.d]
            v = v + g[..., self.d :]
        m = masked_attention(self.wq(h_self), k, v, mask)
        return self.upd(h_self, m)

    def forward_team(self, h: Tensor, mask: Tensor, e: Tensor) -> Tensor:
        """The same round for a whole team at once: h [B,M,d], mask [B,M,M] (self-loop included),
        e [B,M,M,3] (receiver i, sender j; ``edge_features`` of the offsets, so e_ii = 0).

        Identical math to ``forward`` with h_all = the team's h, but each UAV's
        key/value is computed once instead of once per receiver. With ``edge``, g and its
        terms are formed on the linked pairs only (an RC graph links a few of the M*M pairs;
        the others are masked out of the softmax and get beta = 0, so their g never counts):
        no [B,M,M,2d] tensor is built, which made the round's backward several times its forward.
        The self-loops all have e_ii = 0 and share g(0), which is computed once."""
        q, k, v = self.wq(h), self.wk(h), self.wv(h)
        scores = torch.matmul(q, k.transpose(-1, -2))
        b, n, d = h.shape[0], h.shape[1], h.shape[2]
        recv = torch.zeros(0, dtype=torch.long, device=h.device)
        bi, ri, si = recv, recv, recv
        gv = torch.zeros(0, d, dtype=h.dtype, device=h.device)
        gv_self = torch.zeros(1, d, dtype=h.dtype, device=h.device)
        if self.edge:
            # e_ii = 0, so every self-loop has the same g = g(0): computed once, added on the diagonal.
            eye = torch.eye(n, dtype=torch.bool, device=mask.device)
            nz = (mask & ~eye).nonzero()
            bi, ri, si = nz[:, 0], nz[:, 1], nz[:, 2]
            recv = bi * n + ri  # receiver row in [B*M]
            gk, gv = self.g(e[bi, ri, si]).split(self.d, dim=-1)  # [L,d] each
            zero = torch.zeros(1, 3, dtype=h.dtype, device=h.device)  # EDGE_DIM
            gk_self, gv_self = self.g(zero).split(self.d, dim=-1)  # [1,d] each
            extra = (gk * q.reshape(b * n, d)[recv]).sum(-1)  # [L]
            scores = (
                scores
                + torch.zeros_like(scores).index_put((bi, ri, si), extra)
                + torch.diag_embed((q * gk_self).sum(-1))
            )
        scores = scores * (1.0 / math.sqrt(q.shape[-1]))
        scores = scores.masked_fill(~mask, -1.0e9)  # _MASKED_SCORE (TorchScript needs the literal)
        beta = torch.softmax(scores, dim=-1) * mask.to(h.dtype)
        m = torch.matmul(beta, v)
        if self.edge:
            m = (m + beta.diagonal(dim1=-2, dim2=-1).unsqueeze(-1) * gv_self).reshape(b * n, d)
            m = m.index_add(0, recv, beta[bi, ri, si].unsqueeze(-1) * gv)
        else:
            m = m.reshape(b * n, d)
        return self.upd(h.reshape(b * n, d), m).reshape(b, n, d)

    def forward_team_reference(self, h: Tensor, mask: Tensor, e: Tensor) -> Tensor:
        """``forward_team`` with g scattered to a dense [B,M,M,2d] tensor (the first batched form; tests
        hold the two equal)."""
        q, k, v = self.wq(h), self.wk(h), self.wv(h)
        scores = torch.matmul(q, k.transpose(-1, -2))
        g = e
        if self.edge:
            nz = mask.nonzero()
            idx = (nz[:, 0], nz[:, 1], nz[:, 2])
            g = torch.zeros(e.shape[:-1] + (2 * self.d,), dtype=h.dtype, device=h.device).index_put(
                idx, self.g(e[idx[0], idx[1], idx[2]])
            )  # [B,M,M,2d]
            scores = scores + (g[..., : self.d] * q.unsqueeze(-2)).sum(-1)
        scores = scores * (1.0 / math.sqrt(q.shape[-1]))
        scores = scores.masked_fill(~mask, -1.0e9)  # _MASKED_SCORE (TorchScript needs the literal)
        beta = torch.softmax(scores, dim=-1) * mask.to(h.dtype)
        m = torch.matmul(beta, v)
        if self.edge:
            m = m + (beta.unsqueeze(-1) * g[..., self.d :]).sum(-2)
        b, n, d = h.shape[0], h.shape[1], h.shape[2]
        return self.upd(h.reshape(b * n, d), m.reshape(b * n, d)).reshape(b, n, d)


def edge_features(offset_m: Tensor, inv_scale: float) -> Tensor:
    """[..., 2] sender-minus-receiver offsets in metres -> e = [dx, dy, |d|] * inv_scale, [..., 3]."""
    off = offset_m * inv_scale
    dist = torch.sqrt(off[..., 0:1] * off[..., 0:1] + off[..., 1:2] * off[..., 1:2])
    return torch.cat([off, dist], dim=-1)


class EntitySelfAttention(nn.Module):
    """One layer of self-attention among the entities that one UAV senses, before the agent-entity
    attention pools them (an option, ``entity_layers``; not in the paper).

    The paper's pooling scores each entity on its own features and the UAV's state, so the summary is a
    weighted mean whose weights cannot depend on where the *other* entities are. That is enough for a
    centroid, not for "the densest group of my nodes" or "the nodes no nearer UAV serves", which need
    entity-entity relations. This layer gives every entity embedding a view of the others (a residual
    attention step, then a residual ReLU MLP), as the entity encoders of Baker et al. 2020 do."""

    def __init__(self, d: int, generator: torch.Generator | None) -> None:
        super().__init__()
        self.wq = init_linear(nn.Linear(d, d, bias=False), 1.0, generator)
        self.wk = init_linear(nn.Linear(d, d, bias=False), 1.0, generator)
        self.wv = init_linear(nn.Linear(d, d, bias=False), 1.0, generator)
        self.wo = init_linear(nn.Linear(d, d), 1.0, generator)
        self.ff = MLP1(d, 2 * d, d, generator)

    def forward(self, e: Tensor, owner: Tensor, slot: Tensor, mask: Tensor) -> Tensor:
        """e [S, d]: the sensed entities' embeddings, entity s in slot slot[s] of UAV row owner[s];
        mask [A, W] bool, the sensed slots -> [S, d]. Only the attention itself runs padded (per UAV
        row); the projections and the MLP run on the S sensed entities, as f_e does."""
        d = e.shape[-1]
        qkv = torch.cat([self.wq(e), self.wk(e), self.wv(e)], dim=-1)
        pad = torch.zeros(mask.shape[0], mask.shape[1], 3 * d, dtype=e.dtype, device=e.device).index_put(
            (owner, slot), qkv
        )
        q, k, v = pad[..., :d], pad[..., d : 2 * d], pad[..., 2 * d :]
        scores = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(d))
        keys = mask.unsqueeze(-2)
        scores = scores.masked_fill(~keys, -1.0e9)  # _MASKED_SCORE (TorchScript needs the literal)
        att = torch.softmax(scores, dim=-1) * keys.to(e.dtype)
        e = e + self.wo(torch.matmul(att, v)[owner, slot])
        return e + self.ff(e)


class DualAttentionActor(nn.Module):
    """The paper's actor; also the 'nocomm' (num_rounds = 0) and 'meanpool' (mean over sensed entities) variants."""

    num_rounds: int
    message_dim: int
    max_force_n: float
    mean_pool: bool
    obs_profile: str
    senses_uavs: bool
    message_pos: bool
    bounded_std: bool
    log_std_min: float
    log_std_max: float
    edge_scale: float
    actor_api: int
    config_json: str

    def __init__(
        self,
        d_model: int = 64,
        num_rounds: int = 1,
        update_fn: str = "gru",
        entity_agg: str = "attention",
        max_force_n: float = 5.0,
        init_log_std: float = -0.5,
        head_gain: float = 0.01,
        generator: torch.Generator | None = None,
        config_json: str = "{}",
        obs_profile: str = "paper",
        message_pos: bool = False,
        bounded_std: bool = False,
        log_std_min: float = -3.0,
        log_std_max: float = -0.25,
        sensing_radius_m: float = 30.0,
        entity_layers: int = 0,
    ) -> None:
        super().__init__()
        if d_model % 2:
            raise ValueError(f"d_model must be even, got {d_model}")
        half = d_model // 2
        self.num_rounds = int(num_rounds)
        self.message_dim = int(d_model)
        self.max_force_n = float(max_force_n)
        self.mean_pool = entity_agg == "mean"
        self.obs_profile = checked_profile(obs_profile)
        self.senses_uavs = self.obs_profile == "sensed"
        """Whether encode reads the UAV entities (the 'sensed' profile)."""
        self.message_pos = bool(message_pos) and self.num_rounds > 0
        self.bounded_std = bool(bounded_std)
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        self.edge_scale = 1.0 / float(sensing_radius_m)
        self.actor_api = 2
        """2: encode takes the UAV entities and aggregate the positions (1: the node-only first version)."""
        self.config_json = config_json
        self.f_a = MLP1(SELF_DIM, half, half, generator)
        self.f_e = MLP1(NODE_DIM, half, half, generator)
        self.w_q = init_linear(nn.Linear(half, half, bias=False), 1.0, generator)
        self.w_k = init_linear(nn.Linear(half, half, bias=False), 1.0, generator)
        self.w_v = init_linear(nn.Linear(half, half, bias=False), 1.0, generator)
        self.rounds = nn.ModuleList(
            [NeighbourRound(d_model, update_fn, generator, self.message_pos) for _ in range(self.num_rounds)]
        )
        self.pi = MLP1(2 * d_model, d_model, 2, generator, out_gain=head_gain)
        raw = raw_log_std(init_log_std, bounded_std, log_std_min, log_std_max)
        self.log_std = nn.Parameter(torch.full((2,), raw))
        # Created last, so that a node-only actor draws exactly the first version's initial weights.
        self.f_u = MLP1(UAV_DIM, half, half, generator) if self.senses_uavs else nn.Identity()
        # After f_u for the same reason: with entity_layers = 0 nothing is drawn and the state dict is unchanged.
        self.entity_attn = nn.ModuleList([EntitySelfAttention(half, generator) for _ in range(int(entity_layers))])

    @torch.jit.export
    def action_log_std(self) -> Tensor:
        """The Gaussian's log std (pre-squash), [2]."""
        return squeeze_log_std(self.log_std, self.bounded_std, self.log_std_min, self.log_std_max)

    # --- the per-UAV parts ---------------------------------------------------------------
    @torch.jit.export
    def encode(
        self, self_feat: Tensor, node_feat: Tensor, node_mask: Tensor, uav_feat: Tensor, uav_mask: Tensor
    ) -> Tensor:
        """h0 = [h^a; E^agg] for [..., 4], [..., N, 5], [..., N] bool, [..., K, 5], [..., K] bool -> [..., d].

        f_e / f_u, W_k and W_v run on the sensed entities only (gathered), which is exactly
        the paper's sum over l in N_s(i) and several times cheaper under PO. A node-only actor
        (the 'paper' profile) ignores uav_feat and uav_mask.
        """
        lead = self_feat.shape[:-1]
        n = node_feat.shape[-2]
        ha = self.f_a(self_feat.reshape(-1, self_feat.shape[-1]))  # [A, d/2]
        mask = node_mask.reshape(-1, n).to(torch.bool)  # [A, N]
        idx = mask.nonzero()  # [S, 2] (row-major, like boolean indexing)
        owner, slot = idx[:, 0], idx[:, 1]
        e = self.f_e(node_feat.reshape(-1, n, node_feat.shape[-1])[owner, slot])  # [S, d/2], sensed nodes only
        width = n
        if self.senses_uavs:
            k = uav_feat.shape[-2]
            umask = uav_mask.reshape(-1, k).to(torch.bool)
            uidx = umask.nonzero()
            eu = self.f_u(uav_feat.reshape(-1, k, uav_feat.shape[-1])[uidx[:, 0], uidx[:, 1]])
            e = torch.cat([e, eu], dim=0)
            owner = torch.cat([owner, uidx[:, 0]])
            slot = torch.cat([slot, uidx[:, 1] + n])
            mask = torch.cat([mask, umask], dim=-1)
            width = n + k
        a = ha.shape[0]
        for layer in self.entity_attn:
            e = layer(e, owner, slot, mask)
        v = self.w_v(e)
        if self.mean_pool:
            count = mask.sum(-1, keepdim=True).clamp(min=1).to(v.dtype)
            agg = torch.zeros(a, v.shape[-1], dtype=v.dtype, device=v.device).index_add(0, owner, v) / count
        else:
            q = self.w_q(ha)
            score = (self.w_k(e) * q[owner]).sum(-1) * (1.0 / math.sqrt(q.shape[-1]))  # [S]
            scores = torch.full((a, width), -1.0e9, dtype=v.dtype, device=v.device).index_put((owner, slot), score)
            w = torch.softmax(scores, dim=-1) * mask.to(v.dtype)  # all-masked rows -> exactly 0
            agg = torch.zeros(a, v.shape[-1], dtype=v.dtype, device=v.device).index_add(
                0, owner, w[owner, slot].unsqueeze(-1) * v
            )
        h0 = torch.cat([ha, agg], dim=-1)
        return h0.reshape(lead + (h0.shape[-1],))

    @torch.jit.export
    def aggregate(
        self, k: int, h_self: Tensor, h_neigh: Tensor, neigh_mask: Tensor, pos: Tensor, neigh_pos: Tensor
    ) -> Tensor:
        """Round k (0-based) at one UAV: h_self [A,d] is its h_{k-1}, h_neigh [A,J,d] the received
        h_{k-1} of its neighbours, neigh_mask [A,J] bool which of those slots are real, pos [A,2] its own
        position and neigh_pos [A,J,2] the senders' (env metres; unused without ``message_pos``). -> h_k [A,d]."""
        if k < 0 or k >= self.num_rounds:
            raise RuntimeError("aggregate: round index out of range")
        h_all = torch.cat([h_self.unsqueeze(-2), h_neigh.to(h_self.dtype)], dim=-2)
        ones = torch.ones(neigh_mask.shape[:-1] + (1,), dtype=torch.bool, device=neigh_mask.device)
        mask = torch.cat([ones, neigh_mask.to(torch.bool)], dim=-1)
        p_all = torch.cat([pos.unsqueeze(-2), neigh_pos.to(pos.dtype)], dim=-2)
        e_all = edge_features(p_all - pos.unsqueeze(-2), self.edge_scale)
        out = h_self
        for i, rnd in enumerate(self.rounds):
            if i == k:
                out = rnd(h_self, h_all, mask, e_all)
        return out

    @torch.jit.export
    def head_pre(self, h0: Tensor, hk: Tensor) -> Tensor:
        """The Gaussian's mean mu before the squash (dimensionless) from [h0; h_K]."""
        return self.pi(torch.cat([h0, hk], dim=-1))

    @torch.jit.export
    def head(self, h0: Tensor, hk: Tensor) -> Tensor:
        """Mean action (a force in newtons, in [-F_max, F_max]) from [h0; h_K]: F_max * tanh(mu)."""
        return squash_force(self.head_pre(h0, hk), self.max_force_n)

    # --- the batched training path ---------------------------------------------------------
    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        """The env's observation dict ([B,M,...] entries) -> mean force [B,M,2]."""
        return squash_force(self.forward_pre(obs), self.max_force_n)

    @torch.jit.export
    def forward_pre(self, obs: dict[str, Tensor]) -> Tensor:
        """The batched path up to the squash: mu [B,M,2] (``forward`` = F_max * tanh(mu))."""
        self_feat, node_feat, node_mask = obs["self"], obs["nodes"], obs["node_mask"]
        b, m = self_feat.shape[0], self_feat.shape[1]
        if self.senses_uavs:
            uav_feat, uav_mask = obs["uavs"].reshape(b * m, m, -1), obs["uav_mask"].reshape(b * m, m)
        else:
            uav_feat = torch.zeros(
                b * m, 0, 5, dtype=self_feat.dtype, device=self_feat.device
            )  # UAV_DIM (TorchScript needs the literal)
            uav_mask = torch.zeros(b * m, 0, dtype=torch.bool, device=self_feat.device)
        h0 = self.encode(
            self_feat.reshape(b * m, self_feat.shape[-1]),
            node_feat.reshape(b * m, node_feat.shape[2], node_feat.shape[-1]),
            node_mask.reshape(b * m, node_mask.shape[2]),
            uav_feat,
            uav_mask,
        )
        h = h0.reshape(b, m, h0.shape[-1])
        if self.num_rounds > 0:
            comm_mask = obs["comm_mask"]
            eye = torch.eye(m, dtype=torch.bool, device=comm_mask.device)
            mask = comm_mask.to(torch.bool) | eye
            if self.message_pos:
                pos = obs["pos"]
                e = edge_features(pos.unsqueeze(-3) - pos.unsqueeze(-2), self.edge_scale)  # [B,M(recv),M(send),3]
            else:
                e = torch.zeros(b, m, m, 3, dtype=h.dtype, device=h.device)  # EDGE_DIM
            for rnd in self.rounds:
                h = rnd.forward_team(h, mask, e)
        return self.head_pre(h0, h.reshape(b * m, h.shape[-1])).reshape(b, m, 2)


def build_actor(
    cfg, max_force_n: float, generator: torch.Generator | None = None, sensing_radius_m: float = 30.0
) -> nn.Module:
    """The actor a TrainConfig describes (``cfg`` is a policy.config.TrainConfig)."""
    std = dict(bounded_std=cfg.bounded_std, log_std_min=cfg.log_std_min, log_std_max=cfg.log_std_max)
    if cfg.actor == "attention":
        return DualAttentionActor(
            cfg.d_model,
            cfg.num_rounds,
            cfg.update_fn,
            cfg.entity_agg,
            max_force_n,
            cfg.init_log_std,
            cfg.head_gain,
            generator,
            cfg.to_json(),
            obs_profile=cfg.obs_profile,
            message_pos=cfg.message_pos,
            sensing_radius_m=sensing_radius_m,
            entity_layers=cfg.entity_layers,
            **std,
        )
    if cfg.actor == "mlp":
        return MLPActor(
            cfg.num_nodes,
            cfg.mlp_hidden,
            cfg.mlp_layers,
            cfg.feature_norm,
            max_force_n,
            cfg.init_log_std,
            cfg.head_gain,
            generator,
            cfg.to_json(),
            num_uavs=cfg.num_uavs,
            obs_profile=cfg.obs_profile,
            **std,
        )
    if cfg.actor == "joint":
        return JointActor(
            cfg.num_uavs,
            cfg.num_nodes,
            cfg.mlp_hidden,
            cfg.mlp_layers,
            cfg.feature_norm,
            max_force_n,
            cfg.init_log_std,
            cfg.head_gain,
            generator,
            obs_profile=cfg.obs_profile,
            **std,
        )
    raise ValueError(f"unknown actor kind {cfg.actor!r}")
