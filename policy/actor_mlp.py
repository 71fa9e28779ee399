"""The actors without messages: ``MLPActor`` (preset 'mappo', an MLP over one UAV's padded local
observation) and ``JointActor`` (preset 'central', the joint observation of all M UAVs -> the joint
action). ``policy.actor`` re-exports them.
"""

import math

import torch
from torch import Tensor, nn

from uavlink.world import NODE_DIM, SELF_DIM, UAV_DIM

from .actor_layers import checked_profile, init_linear, raw_log_std, squash_force, squeeze_log_std


def _mlp_stack(d_in: int, hidden: int, layers: int, generator: torch.Generator | None) -> nn.Sequential:
    mods: list[nn.Module] = []
    for i in range(layers):
        mods += [init_linear(nn.Linear(d_in if i == 0 else hidden, hidden), math.sqrt(2.0), generator), nn.ReLU()]
    return nn.Sequential(*mods)


def padded_obs_dim(num_uavs: int, num_nodes: int, with_uavs: bool) -> int:
    """Size of one UAV's padded local observation [S_i; x_i1..x_iN; node mask; (y_i1..y_iM; UAV mask)]
    (the UAV part ``with_uavs``: the 'sensed' profile)."""
    return SELF_DIM + num_nodes * (NODE_DIM + 1) + (num_uavs * (UAV_DIM + 1) if with_uavs else 0)


def padded_obs(
    self_feat: Tensor, node_feat: Tensor, node_mask: Tensor, uav_feat: Tensor, uav_mask: Tensor, with_uavs: bool
) -> Tensor:
    """The padded local observation over the leading dims (MAPPO's flat input)."""
    parts = [self_feat, node_feat.flatten(-2), node_mask.to(self_feat.dtype)]
    if with_uavs:
        parts += [uav_feat.flatten(-2), uav_mask.to(self_feat.dtype)]
    return torch.cat(parts, dim=-1)


class MLPActor(nn.Module):
    """MAPPO's actor: an MLP over the padded local observation [S_i; x_i1..x_iN; mask; (y_i1..y_iM; mask)],
    no messages."""

    num_rounds: int
    message_dim: int
    max_force_n: float
    num_nodes: int
    num_uavs: int
    obs_profile: str
    senses_uavs: bool
    message_pos: bool
    bounded_std: bool
    log_std_min: float
    log_std_max: float
    actor_api: int
    config_json: str

    def __init__(
        self,
        num_nodes: int,
        hidden: int = 64,
        layers: int = 2,
        feature_norm: bool = True,
        max_force_n: float = 5.0,
        init_log_std: float = -0.5,
        head_gain: float = 0.01,
        generator: torch.Generator | None = None,
        config_json: str = "{}",
        num_uavs: int = 1,
        obs_profile: str = "paper",
        bounded_std: bool = False,
        log_std_min: float = -3.0,
        log_std_max: float = -0.25,
    ) -> None:
        super().__init__()
        d_in = padded_obs_dim(num_uavs, num_nodes, obs_profile == "sensed")
        self.num_rounds = 0
        self.message_dim = int(hidden)
        self.max_force_n = float(max_force_n)
        self.num_nodes = int(num_nodes)
        self.num_uavs = int(num_uavs)
        self.obs_profile = checked_profile(obs_profile)
        self.senses_uavs = self.obs_profile == "sensed"
        """Whether encode reads the UAV entities (the 'sensed' profile)."""
        self.message_pos = False
        self.bounded_std = bool(bounded_std)
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        self.actor_api = 2
        self.config_json = config_json
        self.norm = nn.LayerNorm(d_in) if feature_norm else nn.Identity()
        self.body = _mlp_stack(d_in, hidden, layers, generator)
        self.pi = init_linear(nn.Linear(hidden, 2), head_gain, generator)
        raw = raw_log_std(init_log_std, bounded_std, log_std_min, log_std_max)
        self.log_std = nn.Parameter(torch.full((2,), raw))

    @torch.jit.export
    def action_log_std(self) -> Tensor:
        return squeeze_log_std(self.log_std, self.bounded_std, self.log_std_min, self.log_std_max)

    @torch.jit.export
    def encode(
        self, self_feat: Tensor, node_feat: Tensor, node_mask: Tensor, uav_feat: Tensor, uav_mask: Tensor
    ) -> Tensor:
        if node_feat.shape[-2] != self.num_nodes:
            raise RuntimeError("MLPActor: the padded observation has a fixed number of nodes")
        if self.senses_uavs and uav_feat.shape[-2] != self.num_uavs:
            raise RuntimeError("MLPActor: the padded observation has a fixed number of UAVs")
        x = padded_obs(self_feat, node_feat, node_mask, uav_feat, uav_mask, self.senses_uavs)
        return self.body(self.norm(x))

    @torch.jit.export
    def aggregate(
        self, k: int, h_self: Tensor, h_neigh: Tensor, neigh_mask: Tensor, pos: Tensor, neigh_pos: Tensor
    ) -> Tensor:
        raise RuntimeError("MLPActor has no message rounds (num_rounds = 0)")

    @torch.jit.export
    def head_pre(self, h0: Tensor, hk: Tensor) -> Tensor:
        return self.pi(h0)

    @torch.jit.export
    def head(self, h0: Tensor, hk: Tensor) -> Tensor:
        return squash_force(self.head_pre(h0, hk), self.max_force_n)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        return squash_force(self.forward_pre(obs), self.max_force_n)

    @torch.jit.export
    def forward_pre(self, obs: dict[str, Tensor]) -> Tensor:
        h0 = self.encode(obs["self"], obs["nodes"], obs["node_mask"], obs["uavs"], obs["uav_mask"])
        return self.head_pre(h0, h0)


class JointActor(nn.Module):
    """Single-agent baseline ('central'): the joint observation of all M UAVs -> the joint action [M,2]."""

    num_uavs: int
    num_nodes: int
    max_force_n: float
    obs_profile: str
    senses_uavs: bool
    bounded_std: bool
    log_std_min: float
    log_std_max: float

    def __init__(
        self,
        num_uavs: int,
        num_nodes: int,
        hidden: int = 256,
        layers: int = 2,
        feature_norm: bool = False,
        max_force_n: float = 5.0,
        init_log_std: float = -0.5,
        head_gain: float = 0.01,
        generator: torch.Generator | None = None,
        obs_profile: str = "paper",
        bounded_std: bool = False,
        log_std_min: float = -3.0,
        log_std_max: float = -0.25,
    ) -> None:
        super().__init__()
        d_in = num_uavs * padded_obs_dim(num_uavs, num_nodes, obs_profile == "sensed")
        self.num_uavs = int(num_uavs)
        self.num_nodes = int(num_nodes)
        self.max_force_n = float(max_force_n)
        self.obs_profile = checked_profile(obs_profile)
        self.senses_uavs = self.obs_profile == "sensed"
        """Whether encode reads the UAV entities (the 'sensed' profile)."""
        self.bounded_std = bool(bounded_std)
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        self.norm = nn.LayerNorm(d_in) if feature_norm else nn.Identity()
        self.body = _mlp_stack(d_in, hidden, layers, generator)
        self.pi = init_linear(nn.Linear(hidden, 2 * num_uavs), head_gain, generator)
        raw = raw_log_std(init_log_std, bounded_std, log_std_min, log_std_max)
        self.log_std = nn.Parameter(torch.full((2,), raw))

    def action_log_std(self) -> Tensor:
        return squeeze_log_std(self.log_std, self.bounded_std, self.log_std_min, self.log_std_max)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        return squash_force(self.forward_pre(obs), self.max_force_n)

    def forward_pre(self, obs: dict[str, Tensor]) -> Tensor:
        self_feat, node_feat = obs["self"], obs["nodes"]
        b, m = self_feat.shape[0], self_feat.shape[1]
        if m != self.num_uavs or node_feat.shape[2] != self.num_nodes:
            raise ValueError(
                f"JointActor was built for M={self.num_uavs}, N={self.num_nodes}; got M={m}, N={node_feat.shape[2]}"
            )
        x = padded_obs(self_feat, node_feat, obs["node_mask"], obs["uavs"], obs["uav_mask"], self.senses_uavs).reshape(
            b, -1
        )
        return self.pi(self.body(self.norm(x))).reshape(b, m, 2)
