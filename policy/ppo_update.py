"""The PPO update: clipped-surrogate epochs over shuffled minibatches of one rollout."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .config import TrainConfig
from .ppo_math import action_logp, gaussian_entropy, value_targets
from .rollout import Rollout


def ppo_update(
    cfg: TrainConfig,
    actor,
    critic,
    value_norm,
    opt_a,
    opt_c,
    buf: Rollout,
    adv: Tensor,
    returns: Tensor,
    f_max: float,
    gen: torch.Generator,
) -> dict[str, float]:
    """``update_epochs`` epochs of clipped PPO over shuffled minibatches -> the ``losses/`` values."""
    T, B = buf.done.shape
    per_agent, squash = cfg.reward_mode == "difference", cfg.action_dist == "tanh"
    flat = lambda x: x.reshape(T * B, *x.shape[2:])
    b_obs = {k: flat(v) for k, v in buf.obs.items()}
    b_guav, b_gnodes, b_action, b_logp = flat(buf.guav), flat(buf.gnodes), flat(buf.action), flat(buf.logp)
    b_adv, b_ret = flat(adv), flat(returns)  # [T*B] or [T*B, M]
    # Targets and the old predictions (for value clipping) on the same, just-updated scale:
    # the old normalized outputs buf.vnorm were on the previous update's scale.
    b_target, b_vold = value_targets(value_norm if cfg.value_norm else None, b_ret, flat(buf.value))
    actor.train()
    critic.train()
    clipfracs, kls = [], []
    pg_l = v_l = ent_l = gn_a = gn_c = torch.zeros(())
    for _epoch in range(cfg.update_epochs):
        perm = torch.randperm(T * B, generator=gen)
        for start in range(0, T * B, cfg.minibatch_size):
            idx = perm[start : start + cfg.minibatch_size]
            mu = actor.forward_pre({k: v[idx] for k, v in b_obs.items()})
            log_std = actor.action_log_std()
            logp = action_logp(b_action[idx], mu, log_std, f_max, squash)  # [mb, M]
            old = b_logp[idx]
            if cfg.joint_ratio:
                logp, old = logp.sum(-1, keepdim=True), old.sum(-1, keepdim=True)
            logratio = logp - old
            ratio = logratio.exp()
            with torch.no_grad():
                kls.append(((ratio - 1) - logratio).mean())
                clipfracs.append(((ratio - 1.0).abs() > cfg.clip_coef).float().mean())
            a = b_adv[idx]
            if cfg.norm_adv:
                a = (a - a.mean()) / (a.std() + 1e-8)
            if not per_agent:
                a = a[:, None]  # shared team advantage
            pg_l = torch.max(-a * ratio, -a * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
            ent_l = gaussian_entropy(log_std, f_max, squash)  # per-agent Gaussian entropy
            v = critic(b_guav[idx], b_gnodes[idx])
            tgt = b_target[idx]
            err = v - tgt
            if cfg.clip_vloss:
                v_clip = b_vold[idx] + (v - b_vold[idx]).clamp(-cfg.clip_coef, cfg.clip_coef)
                err_c = v_clip - tgt
                err = torch.where(err.abs() > err_c.abs(), err, err_c)  # the larger of the two losses
            if cfg.value_loss == "huber":
                v_l = F.huber_loss(err, torch.zeros_like(err), delta=cfg.huber_delta)
            else:
                v_l = 0.5 * (err * err).mean()
            loss = pg_l - cfg.ent_coef * ent_l + cfg.vf_coef * v_l
            opt_a.zero_grad(set_to_none=True)
            opt_c.zero_grad(set_to_none=True)
            loss.backward()
            pg_l, v_l, ent_l = pg_l.detach(), v_l.detach(), ent_l.detach()
            gn_a = nn.utils.clip_grad_norm_(actor.parameters(), cfg.max_grad_norm)
            gn_c = nn.utils.clip_grad_norm_(critic.parameters(), cfg.max_grad_norm)
            opt_a.step()
            opt_c.step()
    return {
        "losses/policy": pg_l.item(),
        "losses/value": v_l.item(),
        "losses/entropy": ent_l.item(),
        "losses/approx_kl": float(torch.stack(kls).mean()),
        "losses/clipfrac": float(torch.stack(clipfracs).mean()),
        "losses/actor_grad_norm": float(gn_a),
        "losses/critic_grad_norm": float(gn_c),
    }


def explained_variance(returns: Tensor, values: Tensor) -> float:
    """1 - Var(returns - values) / Var(returns) over a rollout's [T, B, ...]; nan when the returns do not vary."""
    flat = lambda x: x.reshape(x.shape[0] * x.shape[1], *x.shape[2:])
    returns, values = flat(returns), flat(values)
    with torch.no_grad():
        var_y = returns.var()
        return float("nan") if var_y == 0 else float(1 - (returns - values).var() / var_y)
