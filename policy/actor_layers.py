"""Building blocks shared by the actors and the critic: initialization, the one-hidden-layer MLP,
masked attention, the force squash and the action log-std parametrization. ``policy.actor``
re-exports them.
"""

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from uavlink.world import OBS_PROFILES

#: Added to masked attention scores. Finite (not -inf), so an all-masked row
#: gives a finite softmax, which the mask then zeroes: no NaN values or gradients.
_MASKED_SCORE = -1e9


def checked_profile(obs_profile: str) -> str:
    """``obs_profile`` when it is one of ``uavlink.world.OBS_PROFILES``, else ValueError naming it."""
    if obs_profile not in OBS_PROFILES:
        raise ValueError(f"obs_profile must be one of {OBS_PROFILES}, got {obs_profile!r}")
    return obs_profile


def init_linear(layer: nn.Linear, gain: float, generator: torch.Generator | None) -> nn.Linear:
    """Orthogonal weights, zero bias (CleanRL / MAPPO), from an explicit generator."""
    nn.init.orthogonal_(layer.weight, gain=gain, generator=generator)
    if layer.bias is not None:
        nn.init.zeros_(layer.bias)
    return layer


class MLP1(nn.Module):
    """One-hidden-layer ReLU MLP: Linear -> ReLU -> Linear."""

    def __init__(
        self, d_in: int, d_hidden: int, d_out: int, generator: torch.Generator | None = None, out_gain: float = 1.0
    ) -> None:
        super().__init__()
        self.fc1 = init_linear(nn.Linear(d_in, d_hidden), math.sqrt(2.0), generator)
        self.fc2 = init_linear(nn.Linear(d_hidden, d_out), out_gain, generator)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.relu(self.fc1(x)))


def masked_attention(q: Tensor, k: Tensor, v: Tensor, mask: Tensor) -> Tensor:
    """Scaled dot-product attention of one query per row over a masked set.

    q [..., d_k], k [..., L, d_k], v [..., L, d_v], mask [..., L] bool -> [..., d_v].
    Rows whose mask is all False give exactly 0 (with finite gradients).
    """
    scores = (k * q.unsqueeze(-2)).sum(-1) * (1.0 / math.sqrt(q.shape[-1]))
    scores = scores.masked_fill(~mask, -1.0e9)  # _MASKED_SCORE (TorchScript needs the literal)
    w = torch.softmax(scores, dim=-1) * mask.to(q.dtype)
    return (w.unsqueeze(-1) * v).sum(-2)


def squash_force(mu: Tensor, max_force_n: float) -> Tensor:
    """The deterministic action of every actor: F_max tanh(mu), in newtons, clamped to [-F_max, F_max].

    The clamp never moves a value: |tanh| <= 1 in floating point and rounding is monotonic, so
    F_max tanh(mu) already lies in the box. It states the contract, which the env and the flight
    stack rely on."""
    return (torch.tanh(mu) * max_force_n).clamp(-max_force_n, max_force_n)


def squeeze_log_std(raw: Tensor, bounded: bool, lo: float, hi: float) -> Tensor:
    """The action log std from its raw parameter: itself, or with ``bounded`` lo + (hi - lo) sigmoid(raw)."""
    if bounded:
        return lo + (hi - lo) * torch.sigmoid(raw)
    return raw


def raw_log_std(init_log_std: float, bounded: bool, lo: float, hi: float) -> float:
    """The raw parameter whose ``squeeze_log_std`` is ``init_log_std``."""
    if not bounded:
        return float(init_log_std)
    frac = min(max((init_log_std - lo) / (hi - lo), 1e-3), 1.0 - 1e-3)
    return math.log(frac / (1.0 - frac))
