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

import torch
from torch import Tensor

from uavlink.env.vector_env import DroneConnectVectorEnv

from .actor import build_actor
from .checkpoint import CheckpointError, config_of, load_checkpoint, save_checkpoint
from .config import TrainConfig
from .critic import build_critic
from .interrupt import StopRequest
from .ppo_math import (  # noqa: F401  (re-exported: policy.ppo is where callers find them)
    LOG_2PI,
    ValueNorm,
    action_logp,
    compute_gae,
    gaussian_entropy,
    gaussian_logp,
    sample_action,
    value_targets,
)
from .ppo_update import explained_variance, ppo_update
from .rollout import Rollout, batched_critic, collect_rollout  # noqa: F401  (batched_critic: re-exported)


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
    "global_step",
    "update",
    "time_s",
    "charts/sps",
    "charts/coverage",
    "charts/episode_coverage",
    "charts/reward",
    "charts/episode_return",
    "charts/overlap_rate",
    "charts/lr",
    "charts/action_std",
    "losses/policy",
    "losses/value",
    "losses/entropy",
    "losses/approx_kl",
    "losses/clipfrac",
    "losses/explained_variance",
    "losses/actor_grad_norm",
    "losses/critic_grad_norm",
    "time/rollout_s",
    "time/update_s",
    "time/process_cpu_s",
)


def checkpoint_payload(
    cfg: TrainConfig,
    world,
    actor,
    critic,
    value_norm,
    opt_a,
    opt_c,
    gen: torch.Generator,
    *,
    global_step: int,
    update: int,
) -> dict:
    """Everything ``train(cfg, resume=...)`` needs to continue a run exactly where it stopped."""
    return {
        "config": cfg.to_dict(),
        "world": world.to_dict(),
        "actor": actor.state_dict(),
        "critic": critic.state_dict(),
        "value_norm": value_norm.state_dict(),
        "optim_actor": opt_a.state_dict(),
        "optim_critic": opt_c.state_dict(),
        "generator": gen.get_state(),
        "global_step": global_step,
        "update": update,
    }


def save_checkpoints(run_dir: Path, payload: dict) -> Path:
    """Write ``payload`` as this step's checkpoint and as ``latest.pt`` -> the path of ``latest.pt``."""
    save_checkpoint(run_dir / "checkpoints" / f"step_{payload['global_step']:09d}.pt", payload)
    return save_checkpoint(run_dir / "checkpoints" / "latest.pt", payload)


def resumed_config(cfg: TrainConfig, ckpt: dict, resume: str | None = None) -> TrainConfig:
    """The stored run's config with the new step budget, progress bar and thread count.

    A checkpoint under a run folder's ``checkpoints/`` continues in that folder, wherever it now is:
    a run folder copied or moved elsewhere resumes there, not where it was first trained."""
    cfg_stored, _ = config_of(ckpt)
    where = {}
    if resume is not None and Path(resume).parent.name == "checkpoints":
        run_dir = Path(resume).parent.parent
        where = dict(out_dir=str(run_dir.parent), run_name=run_dir.name)
    cfg = cfg_stored.replace(
        total_steps=max(cfg.total_steps, cfg_stored.total_steps),
        progress=cfg.progress,
        torch_threads=cfg.torch_threads,
        **where,
    )
    if cfg.anneal_lr and cfg.num_updates > cfg_stored.num_updates:
        # the linear schedule is stretched over the new total, so the lr steps up here; say so
        done = int(ckpt.get("update", 0))
        before = cfg.lr * (1.0 - done / cfg_stored.num_updates)
        print(
            f"resume: {cfg.total_steps} steps is more than this run's {cfg_stored.total_steps}: the annealed lr "
            f"goes on from {cfg.lr * (1.0 - done / cfg.num_updates):.3g}, not {before:.3g}",
            file=sys.stderr,
        )
    return cfg


def restore_run(
    resume: str, ckpt: dict, actor, critic, value_norm, opt_a, opt_c, gen: torch.Generator
) -> tuple[int, int]:
    """Load the checkpoint's state into the freshly built run -> (global_step, first update to run)."""
    if "optim_actor" not in ckpt:
        raise CheckpointError(
            resume,
            "has no optimizer state (a copy for scoring, as `uavlink reproduce` writes); "
            "resume from the run's own checkpoints/latest.pt",
        )
    try:
        actor.load_state_dict(ckpt["actor"])
        critic.load_state_dict(ckpt["critic"])
        value_norm.load_state_dict(ckpt["value_norm"])
        opt_a.load_state_dict(ckpt["optim_actor"])
        opt_c.load_state_dict(ckpt["optim_critic"])
        gen.set_state(ckpt["generator"])
    except (KeyError, RuntimeError, ValueError) as exc:
        raise CheckpointError(resume, f"cannot resume from it ({type(exc).__name__}: {exc})") from None
    return int(ckpt["global_step"]), int(ckpt["update"]) + 1


class RunLog:
    """The run folder's config.json, TensorBoard events and progress.csv."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, resumed: bool) -> None:
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(cfg.to_json() + "\n")
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(run_dir / "tb"))
        self.writer.add_text("config", "\n".join(f"|{k}|{v}|" for k, v in cfg.to_dict().items()))
        csv_path = run_dir / "progress.csv"
        # a resumed run appends (plots keep the later of repeated steps); a fresh one starts a new CSV
        # rather than appending a second run to an old one in the same folder
        new_csv = not resumed or not csv_path.exists()
        self.csv_file = open(csv_path, "a" if resumed else "w", newline="")
        self.csv_out = csv.DictWriter(self.csv_file, fieldnames=CSV_FIELDS)
        if new_csv:
            self.csv_out.writeheader()

    def write(self, row: dict, global_step: int) -> None:
        for k, v in row.items():
            if "/" in k and not (isinstance(v, float) and math.isnan(v)):
                self.writer.add_scalar(k, v, global_step)
        self.csv_out.writerow(row)
        self.csv_file.flush()

    def close(self) -> None:
        self.writer.close()
        self.csv_file.close()


def set_learning_rates(cfg: TrainConfig, opt_a, opt_c, update: int) -> float:
    """Linear annealing (when enabled) of both learning rates -> the actor's lr."""
    frac = 1.0 - (update - 1.0) / cfg.num_updates
    lr_a = cfg.lr * frac if cfg.anneal_lr else cfg.lr
    lr_c = cfg.critic_lr * frac if cfg.anneal_lr else cfg.critic_lr
    for g in opt_a.param_groups:
        g["lr"] = lr_a
    for g in opt_c.param_groups:
        g["lr"] = lr_c
    return lr_a


def start_envs(cfg: TrainConfig, world, start_update: int, gen: torch.Generator):
    """The training envs, reset (and staggered when configured) -> (envs, first observation)."""
    envs = DroneConnectVectorEnv(cfg.num_envs, params=world, difference_rewards=cfg.reward_mode == "difference")
    # a resumed run starts fresh episodes on seeds no earlier update used
    obs, _ = envs.reset(seed=cfg.train_seed + cfg.num_envs * (start_update - 1))
    if cfg.stagger_episodes:
        obs = stagger_episodes(envs, world.episode_steps, gen)
    return envs, obs


def setup_run(cfg: TrainConfig, resume: str | None):
    """The run's config, generator and built parts (``build_run``), restored from ``resume`` when given
    -> (cfg, gen, parts, global_step, first update to run)."""
    ckpt = load_checkpoint(resume) if resume is not None else None
    if ckpt is not None:
        cfg = resumed_config(cfg, ckpt, resume)
    torch.set_num_threads(cfg.torch_threads)
    gen = torch.Generator().manual_seed(cfg.seed)
    parts = build_run(cfg, gen)
    global_step, start_update = 0, 1
    if ckpt is not None:
        global_step, start_update = restore_run(resume, ckpt, *parts[1:], gen)
    return cfg, gen, parts, global_step, start_update


def progress_bar(cfg: TrainConfig, global_step: int):
    """The tqdm bar over the run's env steps (disabled unless ``cfg.progress``)."""
    from tqdm import tqdm

    return tqdm(
        total=cfg.num_updates * cfg.batch_size,
        initial=global_step,
        unit="step",
        dynamic_ncols=True,
        disable=not cfg.progress,
        desc=cfg.run_name,
    )


def update_charts(actor, lr_a: float, losses: dict[str, float], returns: Tensor, values: Tensor) -> dict[str, float]:
    """The progress row's values of one update, in CSV order: lr, action std, losses, explained variance."""
    return {
        "charts/lr": lr_a,
        "charts/action_std": float(torch.exp(actor.action_log_std().detach()).mean()),
        **losses,
        "losses/explained_variance": explained_variance(returns, values),
    }


def train(cfg: TrainConfig, resume: str | None = None) -> TrainResult:
    # ---- setup -------------------------------------------------------------------------
    cfg, gen, (world, actor, critic, value_norm, opt_a, opt_c), global_step, start_update = setup_run(cfg, resume)
    run_dir = Path(cfg.out_dir) / cfg.run_name
    log = RunLog(cfg, run_dir, resumed=resume is not None)

    per_agent = cfg.reward_mode == "difference"
    B, T, M, N = cfg.num_envs, cfg.num_steps, world.num_uavs, world.num_nodes
    envs, obs = start_envs(cfg, world, start_update, gen)
    gstate = envs.global_state()
    buf = Rollout.empty(obs, T, B, M, N, per_agent)
    episode = (torch.zeros(B), torch.zeros(B), torch.zeros(B))  # running coverage sum, return, length
    bar = progress_bar(cfg, global_step)
    t_start = time.perf_counter()
    steps_at_start = global_step
    ckpt_path = run_dir / "checkpoints" / "latest.pt"
    last_cov = float("nan")
    stop = StopRequest().install()

    for update in range(start_update, cfg.num_updates + 1):
        lr_a = set_learning_rates(cfg, opt_a, opt_c, update)

        # ---- 1. rollout ------------------------------------------------------------------
        t_roll = time.perf_counter()
        obs, gstate, next_v, charts = collect_rollout(
            cfg, envs, actor, critic, value_norm, buf, episode, obs, gstate, world.max_force_n, gen
        )
        global_step += B * T
        t_upd = time.perf_counter()
        t_roll = t_upd - t_roll

        # ---- 2. GAE on the team reward ----------------------------------------------------
        adv = compute_gae(
            buf.reward, buf.value, buf.done[..., None] if per_agent else buf.done, next_v, cfg.gamma, cfg.gae_lambda
        )
        returns = adv + buf.value
        if cfg.value_norm:
            value_norm.update(returns)

        # ---- 3. PPO update ------------------------------------------------------------------
        losses = ppo_update(cfg, actor, critic, value_norm, opt_a, opt_c, buf, adv, returns, world.max_force_n, gen)

        # ---- 4. log and checkpoint -----------------------------------------------------------
        t_upd = time.perf_counter() - t_upd
        elapsed = time.perf_counter() - t_start
        sps = (global_step - steps_at_start) / max(elapsed, 1e-9)
        last_cov = charts["charts/coverage"]
        row = {
            "global_step": global_step,
            "update": update,
            "time_s": round(elapsed, 3),
            "charts/sps": sps,
            **charts,
            **update_charts(actor, lr_a, losses, returns, buf.value),
            "time/rollout_s": round(t_roll, 4),
            "time/update_s": round(t_upd, 4),
            "time/process_cpu_s": round(time.process_time(), 2),
        }
        log.write(row, global_step)
        bar.update(B * T)
        bar.set_postfix(sps=f"{sps:.0f}", cov=f"{last_cov:.3f}", rew=f"{row['charts/reward']:.3f}")
        if update % cfg.checkpoint_every == 0 or update == cfg.num_updates or stop.requested:
            ckpt_path = save_checkpoints(
                run_dir,
                checkpoint_payload(
                    cfg, world, actor, critic, value_norm, opt_a, opt_c, gen, global_step=global_step, update=update
                ),
            )
        if stop.requested:
            break

    stop.restore()
    bar.close()
    log.close()
    envs.close()
    sps = (global_step - steps_at_start) / max(time.perf_counter() - t_start, 1e-9)
    return TrainResult(run_dir, ckpt_path, global_step, last_cov, sps, interrupted=stop.requested)
