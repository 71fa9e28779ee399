"""CTDE PPO for DroneConnect (MAPPO style), in one function that reads top to bottom.

``train(cfg)`` does, per update (CleanRL's ``ppo_continuous_action.py`` order):

1. **Rollout** ``num_steps`` steps of ``num_envs`` DroneConnectVectorEnv envs
   with the decentralized actor (batched path, inference mode), sampling one
   action per UAV (``sample_action``: a tanh-squashed Gaussian by default);
   after the rollout the critic scores all T x B global states in a few
   large batches. Truncated episodes (200 steps, same-step autoreset) are
   bootstrapped: r_t += gamma * V(final_global_state).
2. **GAE** on the team reward (one value per env), lambda-returns as targets; with
   ``reward_mode = 'difference'``, on each UAV's difference reward with the critic's per-UAV value.
3. **Update** for ``update_epochs`` epochs of ``num_minibatches`` minibatches:
   clipped surrogate with one importance ratio per agent and the shared team
   advantage (joint ratio for 'central'; each UAV's own advantage under 'difference'), value loss on normalized targets
   (running mean/std, PopArt-lite), entropy bonus, grad-norm clipping,
   linear lr annealing.
4. **Log** (tqdm, TensorBoard ``charts/`` and ``losses/``, CSV) and
   **checkpoint** every ``checkpoint_every`` updates and at the end.

All randomness comes from one local ``torch.Generator`` seeded with
``cfg.seed`` (parameter init, action noise, minibatch order) and from the
env's seeds; no global RNG is reseeded. ``train(cfg, resume=path)`` picks a
run up from a checkpoint (weights, optimizers, value norm, generator, step).
"""
from __future__ import annotations

import csv
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from uavlink.env.vector_env import DroneConnectVectorEnv

from .actor import build_actor
from .checkpoint import CheckpointError, config_of, load_checkpoint, save_checkpoint
from .config import TrainConfig
from .critic import build_critic
from .interrupt import StopRequest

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


def sample_action(mu: Tensor, log_std: Tensor, std: Tensor, f_max: float, squash: bool,
                  gen: torch.Generator) -> tuple[Tensor, Tensor]:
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


def stagger_episodes(envs: DroneConnectVectorEnv, episode_steps: int, gen: torch.Generator) -> dict[str, Tensor]:
    """Spread the envs' episode phases uniformly: afterwards env i is c_i ~ U{0..L-1} steps into an
    episode. All envs start together, so without this every rollout shorter than an episode would
    hold one phase only (e.g. only the first 50 steps, when the UAVs are far from the nodes), and
    consecutive updates would see different data distributions.

    Done before training with zero force (L - 1 steps of each env, not counted as training steps):
    env i is restarted (its next episode) after warm-up step L - 2 - c_i, or at the end for c_i = 0.
    """
    B, L = envs.num_envs, episode_steps
    phase = torch.randint(0, L, (B,), generator=gen)
    zero = torch.zeros(envs.action_space.shape)
    obs = None
    with torch.inference_mode():
        for s in range(L - 1):
            restart = phase == (L - 1 - s)
            if s > 0 and bool(restart.any()):
                obs, _ = envs.reset(options={"reset_mask": restart})
            obs, _, _, _, _ = envs.step(zero)
        # phase 0 restarts after the last warm-up step (without this it stayed at L - 1, drawn twice as often)
        fresh = phase == 0
        if obs is None or bool(fresh.any()):
            obs, _ = envs.reset(options={"reset_mask": fresh})
    return obs


def compute_gae(rewards: Tensor, values: Tensor, dones: Tensor, next_value: Tensor, gamma: float,
                lam: float) -> Tensor:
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


def value_targets(value_norm: Optional["ValueNorm"], returns: Tensor, old_values: Tensor) -> tuple[Tensor, Tensor]:
    """(targets, old predictions) for the value loss, both on the critic's output scale.

    With value normalization both use the statistics just updated with ``returns``: the old
    predictions are re-normalized from their denormalized values (comparing the critic to old
    outputs on the previous update's scale would clip it towards stale values).
    """
    if value_norm is None:
        return returns, old_values
    return value_norm.normalize(returns), value_norm.normalize(old_values)


def batched_critic(critic: nn.Module, uav: Tensor, nodes: Tensor, chunk: int = 4096) -> Tensor:
    """critic(uav, nodes) over a large batch in chunks (bounded memory) -> [B] (or [B, M] per agent)."""
    if uav.shape[0] <= chunk:
        return critic(uav, nodes)
    return torch.cat([critic(uav[i:i + chunk], nodes[i:i + chunk]) for i in range(0, uav.shape[0], chunk)])


@dataclass
class TrainResult:
    run_dir: Path
    checkpoint: Path
    global_step: int
    final_coverage: float
    """Mean per-step coverage of the last rollout."""
    steps_per_s: float
    interrupted: bool = False
    """Ctrl-C stopped the run after a whole update; ``checkpoint`` holds that update."""


def build_run(cfg: TrainConfig, generator: torch.Generator):
    world = cfg.world_params()
    actor = build_actor(cfg, world.max_force_n, generator, world.sensing_radius_m)
    critic = build_critic(cfg, generator, world.coverage_radius_m, world.area_m)
    value_norm = ValueNorm(cfg.value_norm_beta)
    opt_a = torch.optim.Adam(actor.parameters(), lr=cfg.lr, eps=cfg.adam_eps)
    opt_c = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr, eps=cfg.adam_eps)
    return world, actor, critic, value_norm, opt_a, opt_c


CSV_FIELDS = (
    "global_step", "update", "time_s", "charts/sps", "charts/coverage", "charts/episode_coverage",
    "charts/reward", "charts/episode_return", "charts/overlap_rate", "charts/lr", "charts/action_std",
    "losses/policy", "losses/value", "losses/entropy", "losses/approx_kl", "losses/clipfrac",
    "losses/explained_variance", "losses/actor_grad_norm", "losses/critic_grad_norm",
    "time/rollout_s", "time/update_s", "time/process_cpu_s",
)


def checkpoint_payload(cfg: TrainConfig, world, actor, critic, value_norm, opt_a, opt_c,
                       gen: torch.Generator, *, global_step: int, update: int) -> dict:
    """Everything ``train(cfg, resume=...)`` needs to continue a run exactly where it stopped."""
    return {
        "config": cfg.to_dict(), "world": world.to_dict(), "actor": actor.state_dict(),
        "critic": critic.state_dict(), "value_norm": value_norm.state_dict(),
        "optim_actor": opt_a.state_dict(), "optim_critic": opt_c.state_dict(),
        "generator": gen.get_state(), "global_step": global_step, "update": update,
    }


def train(cfg: TrainConfig, resume: Optional[str] = None) -> TrainResult:
    # ---- setup -------------------------------------------------------------------------
    if resume is not None:
        ckpt = load_checkpoint(resume)
        cfg_stored, _ = config_of(ckpt)
        cfg = cfg_stored.replace(total_steps=max(cfg.total_steps, cfg_stored.total_steps), progress=cfg.progress,
                                 torch_threads=cfg.torch_threads)
        if cfg.anneal_lr and cfg.num_updates > cfg_stored.num_updates:
            # the linear schedule is stretched over the new total, so the lr steps up here; say so
            done = int(ckpt.get("update", 0))
            before = cfg.lr * (1.0 - done / cfg_stored.num_updates)
            print(f"resume: {cfg.total_steps} steps is more than this run's {cfg_stored.total_steps}: the annealed lr "
                  f"goes on from {cfg.lr * (1.0 - done / cfg.num_updates):.3g}, not {before:.3g}", file=sys.stderr)
    torch.set_num_threads(cfg.torch_threads)
    gen = torch.Generator().manual_seed(cfg.seed)
    world, actor, critic, value_norm, opt_a, opt_c = build_run(cfg, gen)
    global_step, start_update = 0, 1
    if resume is not None:
        try:
            actor.load_state_dict(ckpt["actor"])
            critic.load_state_dict(ckpt["critic"])
            value_norm.load_state_dict(ckpt["value_norm"])
            opt_a.load_state_dict(ckpt["optim_actor"])
            opt_c.load_state_dict(ckpt["optim_critic"])
            gen.set_state(ckpt["generator"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise CheckpointError(resume, f"cannot resume from it ({type(exc).__name__}: {exc})") from None
        global_step, start_update = int(ckpt["global_step"]), int(ckpt["update"]) + 1

    run_dir = Path(cfg.out_dir) / cfg.run_name
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(cfg.to_json() + "\n")
    from torch.utils.tensorboard import SummaryWriter
    writer = SummaryWriter(str(run_dir / "tb"))
    writer.add_text("config", "\n".join(f"|{k}|{v}|" for k, v in cfg.to_dict().items()))
    csv_path = run_dir / "progress.csv"
    # a resumed run appends (plots keep the later of repeated steps); a fresh one starts a new CSV
    # rather than appending a second run to an old one in the same folder
    new_csv = resume is None or not csv_path.exists()
    csv_file = open(csv_path, "a" if resume is not None else "w", newline="")
    csv_out = csv.DictWriter(csv_file, fieldnames=CSV_FIELDS)
    if new_csv:
        csv_out.writeheader()

    per_agent = cfg.reward_mode == "difference"
    envs = DroneConnectVectorEnv(cfg.num_envs, params=world, difference_rewards=per_agent)
    B, T, M, N = cfg.num_envs, cfg.num_steps, world.num_uavs, world.num_nodes
    # a resumed run starts fresh episodes on seeds no earlier update used
    obs, info = envs.reset(seed=cfg.train_seed + B * (start_update - 1))
    if cfg.stagger_episodes:
        obs = stagger_episodes(envs, world.episode_steps, gen)
    gstate = envs.global_state()
    f_max = world.max_force_n
    squash = cfg.action_dist == "tanh"

    # rollout storage; index t holds the obs/state acted on at step t
    s_obs = {k: torch.zeros((T,) + tuple(v.shape), dtype=v.dtype) for k, v in obs.items()}
    s_guav = torch.zeros(T, B, M, 4)
    s_gnodes = torch.zeros(T, B, N, 4)
    s_action = torch.zeros(T, B, M, 2)
    s_logp = torch.zeros(T, B, M)
    vshape = (T, B, M) if per_agent else (T, B)   # one value and reward per UAV under 'difference'
    s_value = torch.zeros(vshape)    # denormalized V(s_t)
    s_vnorm = torch.zeros(vshape)    # critic output (normalized scale) for value clipping
    s_reward = torch.zeros(vshape)   # what is trained on: the team reward, or each UAV's difference reward
    s_done = torch.zeros(T, B)       # 1 where the episode ended at step t

    ep_cov = torch.zeros(B)
    ep_ret = torch.zeros(B)
    ep_len = torch.zeros(B)
    from tqdm import tqdm
    bar = tqdm(total=cfg.num_updates * cfg.batch_size, initial=global_step, unit="step", dynamic_ncols=True,
               disable=not cfg.progress, desc=cfg.run_name)
    t_start = time.perf_counter()
    steps_at_start = global_step
    ckpt_path = run_dir / "checkpoints" / "latest.pt"
    last_cov = float("nan")
    stop = StopRequest().install()

    for update in range(start_update, cfg.num_updates + 1):
        frac = 1.0 - (update - 1.0) / cfg.num_updates
        lr_a = cfg.lr * frac if cfg.anneal_lr else cfg.lr
        lr_c = cfg.critic_lr * frac if cfg.anneal_lr else cfg.critic_lr
        for g in opt_a.param_groups:
            g["lr"] = lr_a
        for g in opt_c.param_groups:
            g["lr"] = lr_c

        # ---- 1. rollout ------------------------------------------------------------------
        t_roll = time.perf_counter()
        roll_cov = torch.zeros(()); roll_ovl = torch.zeros(()); roll_rew = torch.zeros(())
        done_cov, done_ret = [], []
        finals = []                      # (t, done mask [B], final global state) of truncated envs
        actor.eval(); critic.eval()
        with torch.inference_mode():
            log_std = actor.action_log_std().detach().clone()
            std = torch.exp(log_std)
            for t in range(T):
                for k, v in obs.items():
                    s_obs[k][t] = v
                s_guav[t], s_gnodes[t] = gstate
                mu = actor.forward_pre(obs)
                sample, force = sample_action(mu, log_std, std, f_max, squash, gen)
                s_action[t] = sample
                s_logp[t] = action_logp(sample, mu, log_std, f_max, squash)

                obs, reward, terminated, truncated, info = envs.step(force)
                s_reward[t] = info["difference_reward"] if per_agent else reward
                ep_cov += info["coverage"]; ep_ret += reward; ep_len += 1
                roll_cov += info["coverage"].mean(); roll_ovl += info["overlap_rate"].mean(); roll_rew += reward.mean()
                done = terminated | truncated
                boot = truncated & ~terminated
                if bool(boot.any()):
                    fu, fn = info["final_global_state"]
                    finals.append((t, boot.clone(), fu[boot].clone(), fn[boot].clone()))
                if bool(done.any()):
                    done_cov.append((ep_cov / ep_len.clamp(min=1))[done])
                    done_ret.append(ep_ret[done])
                    ep_cov[done] = 0; ep_ret[done] = 0; ep_len[done] = 0
                s_done[t] = done.float()
                gstate = envs.global_state()
            # The critic scores every state of the rollout in a few large batches (not T small ones).
            s_vnorm.copy_(batched_critic(critic, s_guav.reshape(T * B, M, -1), s_gnodes.reshape(T * B, N, -1))
                          .reshape(vshape))
            denorm = value_norm.denormalize if cfg.value_norm else (lambda x: x)
            s_value.copy_(denorm(s_vnorm))
            next_v = denorm(critic(*gstate))
            # Truncation (not termination) is bootstrapped: r_t += gamma * V(final state of that episode).
            for t, boot, fu, fn in finals:
                s_reward[t, boot] += cfg.gamma * denorm(batched_critic(critic, fu, fn))
        global_step += B * T
        t_upd = time.perf_counter()
        t_roll = t_upd - t_roll

        # ---- 2. GAE on the team reward ----------------------------------------------------
        adv = compute_gae(s_reward, s_value, s_done[..., None] if per_agent else s_done, next_v, cfg.gamma,
                          cfg.gae_lambda)
        returns = adv + s_value
        if cfg.value_norm:
            value_norm.update(returns)

        # ---- 3. PPO update ------------------------------------------------------------------
        flat = lambda x: x.reshape(T * B, *x.shape[2:])
        b_obs = {k: flat(v) for k, v in s_obs.items()}
        b_guav, b_gnodes, b_action, b_logp = flat(s_guav), flat(s_gnodes), flat(s_action), flat(s_logp)
        b_adv, b_ret = flat(adv), flat(returns)                              # [T*B] or [T*B, M]
        # Targets and the old predictions (for value clipping) on the same, just-updated scale:
        # the old normalized outputs s_vnorm were on the previous update's scale.
        b_target, b_vold = value_targets(value_norm if cfg.value_norm else None, b_ret, flat(s_value))
        actor.train(); critic.train()
        clipfracs, kls = [], []
        pg_l = v_l = ent_l = gn_a = gn_c = torch.zeros(())
        for epoch in range(cfg.update_epochs):
            perm = torch.randperm(T * B, generator=gen)
            for start in range(0, T * B, cfg.minibatch_size):
                idx = perm[start:start + cfg.minibatch_size]
                mu = actor.forward_pre({k: v[idx] for k, v in b_obs.items()})
                log_std = actor.action_log_std()
                logp = action_logp(b_action[idx], mu, log_std, f_max, squash)     # [mb, M]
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
                    a = a[:, None]                                             # shared team advantage
                pg_l = torch.max(-a * ratio, -a * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
                ent_l = gaussian_entropy(log_std, f_max, squash)               # per-agent Gaussian entropy
                v = critic(b_guav[idx], b_gnodes[idx])
                tgt = b_target[idx]
                err = v - tgt
                if cfg.clip_vloss:
                    v_clip = b_vold[idx] + (v - b_vold[idx]).clamp(-cfg.clip_coef, cfg.clip_coef)
                    err_c = v_clip - tgt
                    err = torch.where(err.abs() > err_c.abs(), err, err_c)     # the larger of the two losses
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

        # ---- 4. log and checkpoint -----------------------------------------------------------
        t_upd = time.perf_counter() - t_upd
        with torch.no_grad():
            var_y = b_ret.var()
            ev = float("nan") if var_y == 0 else float(1 - (b_ret - flat(s_value)).var() / var_y)
        elapsed = time.perf_counter() - t_start
        sps = (global_step - steps_at_start) / max(elapsed, 1e-9)
        last_cov = float(roll_cov / T)
        row = {
            "global_step": global_step, "update": update, "time_s": round(elapsed, 3), "charts/sps": sps,
            "charts/coverage": last_cov,
            "charts/episode_coverage": float(torch.cat(done_cov).mean()) if done_cov else float("nan"),
            "charts/reward": float(roll_rew / T),
            "charts/episode_return": float(torch.cat(done_ret).mean()) if done_ret else float("nan"),
            "charts/overlap_rate": float(roll_ovl / T), "charts/lr": lr_a,
            "charts/action_std": float(torch.exp(actor.action_log_std().detach()).mean()),
            "losses/policy": pg_l.item(), "losses/value": v_l.item(), "losses/entropy": ent_l.item(),
            "losses/approx_kl": float(torch.stack(kls).mean()), "losses/clipfrac": float(torch.stack(clipfracs).mean()),
            "losses/explained_variance": ev, "losses/actor_grad_norm": float(gn_a),
            "losses/critic_grad_norm": float(gn_c),
            "time/rollout_s": round(t_roll, 4), "time/update_s": round(t_upd, 4),
            "time/process_cpu_s": round(time.process_time(), 2),
        }
        for k, v in row.items():
            if "/" in k and not (isinstance(v, float) and math.isnan(v)):
                writer.add_scalar(k, v, global_step)
        csv_out.writerow(row)
        csv_file.flush()
        bar.update(B * T)
        bar.set_postfix(sps=f"{sps:.0f}", cov=f"{last_cov:.3f}", rew=f"{row['charts/reward']:.3f}")
        if update % cfg.checkpoint_every == 0 or update == cfg.num_updates or stop.requested:
            payload = checkpoint_payload(cfg, world, actor, critic, value_norm, opt_a, opt_c, gen,
                                         global_step=global_step, update=update)
            save_checkpoint(run_dir / "checkpoints" / f"step_{global_step:09d}.pt", payload)
            ckpt_path = save_checkpoint(run_dir / "checkpoints" / "latest.pt", payload)
        if stop.requested:
            break

    stop.restore()
    bar.close()
    writer.close()
    csv_file.close()
    envs.close()
    elapsed = time.perf_counter() - t_start
    return TrainResult(run_dir, ckpt_path, global_step, last_cov,
                       (global_step - steps_at_start) / max(elapsed, 1e-9), interrupted=stop.requested)
