"""The maths of PPO that needs no env or network: the policy's action distribution, GAE and the
running value normalization. ``policy.ppo`` uses these and re-exports them.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

LOG_2PI = math.log(2.0 * math.pi)


class ValueNorm(nn.Module):
    """Running mean/std of the value targets (debiased EMA, as MAPPO's ValueNorm).

    The critic predicts normalized values; ``denormalize`` maps them back for GAE.
    """

    def __init__(self, beta: float = 0.99, eps: float = 1e-5) -> None:
        super().__init__()
        self.beta, self.eps = beta, eps
        self.register_buffer("mean", torch.zeros(()))
        self.register_buffer("mean_sq", torch.zeros(()))
        self.register_buffer("debias", torch.zeros(()))

    def stats(self) -> tuple[Tensor, Tensor]:
        d = self.debias.clamp(min=self.eps)
        mean = self.mean / d
        var = (self.mean_sq / d - mean * mean).clamp(min=1e-2)
        return mean, var.sqrt()

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        b = self.beta
        self.mean.mul_(b).add_((1 - b) * x.mean())
        self.mean_sq.mul_(b).add_((1 - b) * (x * x).mean())
        self.debias.mul_(b).add_(1 - b)

    def normalize(self, x: Tensor) -> Tensor:
        mean, std = self.stats()
        return (x - mean) / std

    def denormalize(self, x: Tensor) -> Tensor:
        mean, std = self.stats()
        return x * std + mean


def gaussian_logp(action: Tensor, mean: Tensor, log_std_n: Tensor) -> Tensor:
    """log N(action | mean, exp(log_std_n)) summed over the 2 force axes -> [..., M]."""
    z = (action - mean) * torch.exp(-log_std_n)
    return (-0.5 * z * z - log_std_n - 0.5 * LOG_2PI).sum(-1)


def sample_action(
    mu: Tensor, log_std: Tensor, std: Tensor, f_max: float, squash: bool, gen: torch.Generator
) -> tuple[Tensor, Tensor]:
    """Draw one action per UAV from the policy whose pre-squash mean is ``mu`` [..., 2].

    Returns (the sample that is stored and scored, the force sent to the env):

    * ``squash`` (action_dist 'tanh'): u ~ N(mu, std), force = F_max tanh(u), always inside the box.
      The stored sample is u.
    * else ('clip'): force ~ N(F_max tanh(mu), F_max std), which the env clips to the box.
    """
    eps = torch.randn(mu.shape, generator=gen)
    if squash:
        u = mu + std * eps
        return u, torch.tanh(u) * f_max
    a = torch.tanh(mu) * f_max + (std * f_max) * eps
    return a, a


def action_logp(sample: Tensor, mu: Tensor, log_std: Tensor, f_max: float, squash: bool) -> Tensor:
    """log-probability of a stored ``sample`` (see ``sample_action``) -> [..., M].

    For 'tanh' this is the density of u; the density of the force adds
    -sum log(F_max (1 - tanh(u)^2)), which does not depend on the parameters and so cancels in every
    PPO ratio; it is left out.
    """
    if squash:
        return gaussian_logp(sample, mu, log_std)
    return gaussian_logp(sample, torch.tanh(mu) * f_max, log_std + math.log(f_max))


def gaussian_entropy(log_std: Tensor, f_max: float, squash: bool) -> Tensor:
    """Entropy of one UAV's Gaussian (pre-squash for 'tanh', in newtons for 'clip'), summed over the 2 axes."""
    ls = log_std if squash else log_std + math.log(f_max)
    return (ls + 0.5 + 0.5 * LOG_2PI).sum()


def compute_gae(rewards: Tensor, values: Tensor, dones: Tensor, next_value: Tensor, gamma: float, lam: float) -> Tensor:
    """GAE advantages [T, B].

    ``rewards[t]`` is the reward of step t with any truncation bootstrap already added
    (r_t + gamma V(final state)); ``values[t]`` = V(s_t), where s_t is the state acted on at t (after a
    same-step autoreset, the first state of the next episode); ``dones[t]`` = 1 where the episode ended
    at step t, which cuts both the bootstrap from values[t + 1] and the trace; ``next_value`` = V of the
    state after the last step.
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(T)):
        nxt = next_value if t == T - 1 else values[t + 1]
        nonterm = 1.0 - dones[t]
        delta = rewards[t] + gamma * nxt * nonterm - values[t]
        last = delta + gamma * lam * nonterm * last
        adv[t] = last
    return adv


def value_targets(value_norm: ValueNorm | None, returns: Tensor, old_values: Tensor) -> tuple[Tensor, Tensor]:
    """(targets, old predictions) for the value loss, both on the critic's output scale.

    With value normalization both use the statistics just updated with ``returns``: the old
    predictions are re-normalized from their denormalized values (comparing the critic to old
    outputs on the previous update's scale would clip it towards stale values).
    """
    if value_norm is None:
        return returns, old_values
    return value_norm.normalize(returns), value_norm.normalize(old_values)
