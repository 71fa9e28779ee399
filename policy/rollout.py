"""Rollout storage and collection: ``num_steps`` steps of every env with the decentralized actor,
then the critic's values of every state visited (truncated episodes bootstrapped)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from uavlink.env.vector_env import DroneConnectVectorEnv

from .config import TrainConfig
from .ppo_math import action_logp, sample_action


def batched_critic(critic: nn.Module, uav: Tensor, nodes: Tensor, chunk: int = 4096) -> Tensor:
    """critic(uav, nodes) over a large batch in chunks (bounded memory) -> [B] (or [B, M] per agent)."""
    if uav.shape[0] <= chunk:
        return critic(uav, nodes)
    return torch.cat([critic(uav[i : i + chunk], nodes[i : i + chunk]) for i in range(0, uav.shape[0], chunk)])


@dataclass
class Rollout:
    """Rollout storage; index t holds the obs/state acted on at step t."""

    obs: dict[str, Tensor]
    guav: Tensor
    gnodes: Tensor
    action: Tensor
    logp: Tensor
    value: Tensor  # denormalized V(s_t)
    vnorm: Tensor  # critic output (normalized scale) for value clipping
    reward: Tensor  # what is trained on: the team reward, or each UAV's difference reward
    done: Tensor  # 1 where the episode ended at step t

    @classmethod
    def empty(cls, obs: dict[str, Tensor], T: int, B: int, M: int, N: int, per_agent: bool) -> Rollout:
        vshape = (T, B, M) if per_agent else (T, B)  # one value and reward per UAV under 'difference'
        return cls(
            {k: torch.zeros((T,) + tuple(v.shape), dtype=v.dtype) for k, v in obs.items()},
            torch.zeros(T, B, M, 4),
            torch.zeros(T, B, N, 4),
            torch.zeros(T, B, M, 2),
            torch.zeros(T, B, M),
            torch.zeros(vshape),
            torch.zeros(vshape),
            torch.zeros(vshape),
            torch.zeros(T, B),
        )


def score_rollout(cfg: TrainConfig, critic, value_norm, buf: Rollout, gstate, finals: list) -> Tensor:
    """Fill ``buf.vnorm`` and ``buf.value`` with the critic's values of the rollout's states and add the
    bootstrap of truncated episodes to ``buf.reward`` -> V of ``gstate`` (the state after the last step).

    ``finals`` holds (t, truncated mask [B], final global state) of each step where an episode was cut off.
    Runs under the caller's inference mode.
    """
    # The critic scores every state of the rollout in a few large batches (not T small ones).
    T, B, M, N = buf.guav.shape[0], buf.guav.shape[1], buf.guav.shape[2], buf.gnodes.shape[2]
    buf.vnorm.copy_(
        batched_critic(critic, buf.guav.reshape(T * B, M, -1), buf.gnodes.reshape(T * B, N, -1)).reshape(
            buf.vnorm.shape
        )
    )
    denorm = value_norm.denormalize if cfg.value_norm else (lambda x: x)
    buf.value.copy_(denorm(buf.vnorm))
    next_v = denorm(critic(*gstate))
    # Truncation (not termination) is bootstrapped: r_t += gamma * V(final state of that episode).
    for t, boot, fu, fn in finals:
        buf.reward[t, boot] += cfg.gamma * denorm(batched_critic(critic, fu, fn))
    return next_v


def collect_rollout(
    cfg: TrainConfig,
    envs: DroneConnectVectorEnv,
    actor,
    critic,
    value_norm,
    buf: Rollout,
    episode: tuple[Tensor, Tensor, Tensor],
    obs,
    gstate,
    f_max: float,
    gen: torch.Generator,
):
    """Fill ``buf`` with ``num_steps`` steps of every env, then score them with the critic.

    ``episode`` holds the running (coverage sum, return, length) of each env's episode and is updated
    in place. Returns (obs, global state) after the last step, V of that state and the rollout's
    chart values.
    """
    T, per_agent = buf.done.shape[0], cfg.reward_mode == "difference"
    squash = cfg.action_dist == "tanh"
    ep_cov, ep_ret, ep_len = episode
    roll_cov = torch.zeros(())
    roll_ovl = torch.zeros(())
    roll_rew = torch.zeros(())
    done_cov, done_ret = [], []
    finals = []  # (t, done mask [B], final global state) of truncated envs
    actor.eval()
    critic.eval()
    with torch.inference_mode():
        log_std = actor.action_log_std().detach().clone()
        std = torch.exp(log_std)
        for t in range(T):
            for k, v in obs.items():
                buf.obs[k][t] = v
            buf.guav[t], buf.gnodes[t] = gstate
            mu = actor.forward_pre(obs)
            sample, force = sample_action(mu, log_std, std, f_max, squash, gen)
            buf.action[t] = sample
            buf.logp[t] = action_logp(sample, mu, log_std, f_max, squash)

            obs, reward, terminated, truncated, info = envs.step(force)
            buf.reward[t] = info["difference_reward"] if per_agent else reward
            ep_cov += info["coverage"]
            ep_ret += reward
            ep_len += 1
            roll_cov += info["coverage"].mean()
            roll_ovl += info["overlap_rate"].mean()
            roll_rew += reward.mean()
            done = terminated | truncated
            boot = truncated & ~terminated
            if bool(boot.any()):
                fu, fn = info["final_global_state"]
                finals.append((t, boot.clone(), fu[boot].clone(), fn[boot].clone()))
            if bool(done.any()):
                done_cov.append((ep_cov / ep_len.clamp(min=1))[done])
                done_ret.append(ep_ret[done])
                ep_cov[done] = 0
                ep_ret[done] = 0
                ep_len[done] = 0
            buf.done[t] = done.float()
            gstate = envs.global_state()
        next_v = score_rollout(cfg, critic, value_norm, buf, gstate, finals)
    charts = {
        "charts/coverage": float(roll_cov / T),
        "charts/episode_coverage": float(torch.cat(done_cov).mean()) if done_cov else float("nan"),
        "charts/reward": float(roll_rew / T),
        "charts/episode_return": float(torch.cat(done_ret).mean()) if done_ret else float("nan"),
        "charts/overlap_rate": float(roll_ovl / T),
    }
    return obs, gstate, next_v, charts
