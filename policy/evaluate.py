"""Evaluation on fixed seeds, and the MILP bound on the same episodes (design.md#milp-reference).

``evaluate(checkpoint, ...)`` runs ``episodes`` episodes (default 50) in one
batched DroneConnectVectorEnv reset with ``seed=EVAL_SEED_BASE`` (so episode
k is seed 10_000 + k, disjoint from every training seed), with the mean
action (deterministic); ``episode_set="test"`` (``seed_base=TEST_SEED_BASE``) runs the held-out
test episodes 20_000 + k instead (``EPISODE_SETS``). Any M, N, comm and obs may be given (zero-shot
transfer); actors that cannot take them (the MLP actor needs the training
N, the joint actor the training M and N) raise ``EvalError``.

Reported (one JSON-able dict):

* coverage_mean / coverage_std: over episodes, of each episode's mean
  per-step coverage (the paper's "average coverage ratio");
* overlap_rate, reward_per_step, episode_return;
* comm_bytes_per_step: 4 * message_dim * K * (directed edges used per
  step), with an edge used when it is in the comm mask the UAVs acted on
  (0 for actors with no message rounds);
* milp_bound and milp_ratio = coverage_mean / milp_bound: the bound is the
  mean alpha = 0 optimal coverage of node snapshots of the same episodes
  (every ``snapshot_every``-th step), from policy.milp. Node motion does not
  depend on the UAVs, so the snapshots are the same for every policy on the
  same seeds; the solves are cached under ``runs/cache``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavlink.env.vector_env import DroneConnectVectorEnv
from uavlink.world import WorldParams
from uavlink.world.channel import pairwise_distance_m
from uavlink.world.observation import decode_global_positions_m

from .checkpoint import load_actor, load_checkpoint
from .eval_bound import DEFAULT_CACHE, episode_set_of, eval_report, snapshot_bound

EVAL_SEED_BASE = 10_000
TEST_SEED_BASE = 20_000
DEFAULT_EPISODES = 50
SNAPSHOT_EVERY = 10

#: The episode sets an evaluation runs on, by name: ``validation`` (seeds 10_000..), where screens and
#: sweeps pick their winners, and ``test`` (seeds 20_000..), held out: no choice of method or
#: hyperparameter may look at it, so a number reported there is not tuned on its episodes.
EPISODE_SETS = {"validation": EVAL_SEED_BASE, "test": TEST_SEED_BASE}


class EvalError(ValueError):
    """The evaluation cannot run as asked (e.g. an actor that cannot take this M or N)."""


def episode_seed_base(episode_set: str) -> int:
    """The first seed of a named episode set (``EPISODE_SETS``); EvalError for another name."""
    if episode_set not in EPISODE_SETS:
        raise EvalError(f"unknown episode set {episode_set!r}; choose one of {tuple(EPISODE_SETS)}")
    return EPISODE_SETS[episode_set]


def nodes_xy_m(nodes_global: torch.Tensor, p: WorldParams) -> np.ndarray:
    """Node positions (m) from the critic's global-state node features."""
    return decode_global_positions_m(nodes_global.double().numpy(), p)


def uav_xy_m(uav_global: torch.Tensor, p: WorldParams) -> np.ndarray:
    """UAV positions (m) from the critic's global-state UAV features."""
    return decode_global_positions_m(uav_global.double().numpy(), p)


class CheckpointPolicy:
    """``policy(obs) -> force [B, M, 2]`` of a trained actor, deterministic (F_max tanh(mu)).

    The one place that turns the env's observation dict into the actor's call; `uavlink eval`,
    `uavlink animate CHECKPOINT` and anything else that plays a checkpoint go through it, so a
    change of the observation or of the actor's signature is adapted here only.
    ``no_messages`` runs the actor with every link down (each UAV attends to its own message only).
    """

    def __init__(self, actor: torch.nn.Module, config: Any, data: dict[str, Any], no_messages: bool = False) -> None:
        self.actor, self.config, self.data, self.no_messages = actor, config, data, no_messages

    def __call__(self, o: dict[str, torch.Tensor]) -> torch.Tensor:
        if self.no_messages:
            o = dict(o, comm_mask=torch.zeros_like(o["comm_mask"]))
        return self.actor(o)


def checkpoint_policy(checkpoint: Any, *, no_messages: bool = False) -> tuple[CheckpointPolicy, WorldParams]:
    """(policy_fn, training WorldParams) of a training checkpoint (a path or a loaded dict).

    ``policy_fn(obs_dict)`` returns the force tensor [B, M, 2] for a DroneConnectVectorEnv observation;
    it keeps the loaded ``actor``, its TrainConfig (``config``) and the checkpoint dict (``data``).
    Raises CheckpointError for a file that is not a training checkpoint."""
    data = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
    actor, cfg, world = load_actor(data)
    return CheckpointPolicy(actor, cfg, data, no_messages), world


def rollout(
    policy,
    p: WorldParams,
    episodes: int,
    seed_base: int = EVAL_SEED_BASE,
    snapshot_every: int = SNAPSHOT_EVERY,
    state_policy=None,
    progress: bool = False,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy(obs) -> force [E,M,2]`` (None = zero force), or of
    ``state_policy(numpy WorldState) -> force`` (a reference controller that reads the true state).
    ``progress`` shows a tqdm bar (one tick per step of all episodes) on stderr.

    Returns per-step arrays [E, T] of coverage, overlap and reward, the
    directed comm edges per step [E, T] and their summed length [E, T] (m), node snapshots [E, S, N, 2] (m) of the
    states after steps snapshot_every, 2*snapshot_every, ... and the UAV
    positions [E, S, M, 2] at those snapshots and at the start [E, M, 2].
    """
    from tqdm import tqdm

    env = DroneConnectVectorEnv(episodes, params=p)
    obs, _ = env.reset(seed=seed_base)
    uav0 = uav_xy_m(env.global_state()[0], p)
    T = p.episode_steps
    cov = np.zeros((episodes, T))
    ovl = np.zeros((episodes, T))
    rew = np.zeros((episodes, T))
    edges = np.zeros((episodes, T))
    link_m = np.zeros((episodes, T))
    snaps, snap_uav = [], []
    with torch.inference_mode():  # no autograd bookkeeping at all (the env state never needs it)
        for t in tqdm(
            range(T),
            desc=f"rollout ({episodes} episodes)",
            unit="step",
            file=sys.stderr,
            disable=not progress,
            dynamic_ncols=True,
            leave=False,
        ):
            edges[:, t] = obs["comm_mask"].sum(dim=(1, 2)).numpy()
            pos = obs["pos"]
            link_m[:, t] = (obs["comm_mask"].to(pos.dtype) * pairwise_distance_m(pos)).sum(dim=(1, 2)).numpy()
            if state_policy is not None:
                force = torch.as_tensor(state_policy(numpy_state(env.state)))
            else:
                force = torch.zeros(episodes, p.num_uavs, 2) if policy is None else policy(obs)
            obs, reward, _, truncated, info = env.step(force)
            cov[:, t] = info["coverage"].numpy()
            ovl[:, t] = info["overlap_rate"].numpy()
            rew[:, t] = reward.numpy()
            if (t + 1) % snapshot_every == 0:
                g = info["final_global_state"] if t == T - 1 else env.global_state()
                snaps.append(nodes_xy_m(g[1], p))
                snap_uav.append(uav_xy_m(g[0], p))
    env.close()
    return {
        "coverage": cov,
        "overlap": ovl,
        "reward": rew,
        "edges": edges,
        "link_m": link_m,
        "snapshots": np.stack(snaps, 1),
        "snapshot_uav": np.stack(snap_uav, 1),
        "uav0": uav0,
    }


def numpy_state(state):
    """The world state with its torch arrays as numpy ones: what the numpy controllers (heuristics,
    planner) take."""
    return state.replace(
        **{
            k: getattr(state, k).numpy()
            for k in ("uav_pos_m", "uav_vel_m_s", "node_pos_m", "node_wp_m", "node_speed_m_s", "key", "step")
        }
    )


def _check_transfer(cfg, train_world: WorldParams, world: WorldParams) -> None:
    if cfg.actor == "mlp" and world.num_nodes != train_world.num_nodes:
        raise EvalError(
            f"the MLP (mappo) actor reads a padded observation of N={train_world.num_nodes} nodes; "
            f"it cannot run with N={world.num_nodes}"
        )
    if cfg.actor == "joint" and (world.num_uavs, world.num_nodes) != (train_world.num_uavs, train_world.num_nodes):
        raise EvalError(
            f"the central (joint) actor is fixed to M={train_world.num_uavs}, N={train_world.num_nodes}; "
            f"got M={world.num_uavs}, N={world.num_nodes}"
        )


def evaluate(
    checkpoint: Any,
    *,
    episodes: int = DEFAULT_EPISODES,
    num_uavs: int | None = None,
    num_nodes: int | None = None,
    comm: str | None = None,
    obs: str | None = None,
    seed_base: int = EVAL_SEED_BASE,
    milp: bool = True,
    snapshot_every: int = SNAPSHOT_EVERY,
    cache_dir: Path | None = DEFAULT_CACHE,
    no_messages: bool = False,
    progress: bool = False,
) -> dict[str, Any]:
    """Evaluate a checkpoint (path or loaded dict); see the module docstring for the fields.

    ``no_messages`` runs the trained actor with every link down (each UAV attends to its own
    message only): how much the policy leans on communication, without retraining.
    ``progress`` shows tqdm bars (rollout, MILP solves) on stderr."""
    if episodes < 1:
        raise EvalError(f"episodes must be >= 1, got {episodes}")
    policy, train_world = checkpoint_policy(checkpoint, no_messages=no_messages)
    actor, cfg, data = policy.actor, policy.config, policy.data
    changes = {
        k: v for k, v in dict(num_uavs=num_uavs, num_nodes=num_nodes, comm=comm, obs=obs).items() if v is not None
    }
    try:
        world = train_world.replace(**changes)
    except ValueError as exc:
        raise EvalError(str(exc)) from None
    _check_transfer(cfg, train_world, world)
    rounds = int(getattr(actor, "num_rounds", 0)) if cfg.decentralized else 0
    msg_dim = int(getattr(actor, "message_dim", 0)) + (2 if getattr(actor, "message_pos", False) else 0)

    t0 = time.perf_counter()
    r = rollout(policy, world, episodes, seed_base, snapshot_every, progress=progress)
    trained = {
        "num_uavs": train_world.num_uavs,
        "num_nodes": train_world.num_nodes,
        "comm": train_world.comm,
        "obs": train_world.obs,
        "obs_profile": train_world.obs_profile,
        "seed": cfg.seed,
        "global_step": int(data.get("global_step", 0)),
        "config": cfg.to_dict(),
    }
    out = eval_report(
        cfg.preset,
        trained,
        r,
        world,
        episodes,
        seed_base,
        snapshot_every,
        time.perf_counter() - t0,
        milp,
        cache_dir,
        progress,
    )
    out["no_messages"] = no_messages
    out["comm_bytes_per_step"] = 0.0 if no_messages else float(4 * msg_dim * rounds * r["edges"].mean())
    if not isinstance(checkpoint, dict):
        out["checkpoint"] = str(checkpoint)
    return out


def _fly_planner(p: WorldParams, seeds: list[int], cfg: Any, progress: bool) -> Any:
    """``policy.planner.rollout_planner`` with a tqdm bar of its steps on stderr when ``progress``."""
    from tqdm import tqdm

    from .planner import rollout_planner

    with tqdm(
        total=p.episode_steps, unit="step", desc="re-planner", file=sys.stderr, dynamic_ncols=True, disable=not progress
    ) as bar:
        return rollout_planner(p, seeds, cfg, progress=lambda _t, _total: bar.update(1))


#: The reference controllers that `uavlink eval --reference` scores like a policy (design.md#milp-reference).
REFERENCES = ("greedy", "replanner")


def evaluate_reference(
    name: str,
    world: WorldParams,
    *,
    episodes: int = DEFAULT_EPISODES,
    seed_base: int = EVAL_SEED_BASE,
    milp: bool = True,
    snapshot_every: int = SNAPSHOT_EVERY,
    cache_dir: Path | None = DEFAULT_CACHE,
    progress: bool = False,
) -> dict[str, Any]:
    """A reference controller on the evaluation episodes, as an eval JSON (same fields, same bound):

    * ``greedy``: ``uavlink.env.heuristics.greedy_forces``, the Lloyd-style heuristic (sensed nodes under
      PO, and the other UAVs' true positions);
    * ``replanner``: the full-information MILP re-planner (``policy.planner``, centroid sites).
    """
    if episodes < 1:
        raise EvalError(f"episodes must be >= 1, got {episodes}")
    if name not in REFERENCES:
        raise EvalError(f"unknown reference {name!r}; choose one of {REFERENCES}")
    t0 = time.perf_counter()
    if name == "greedy":
        from uavlink.env.heuristics import greedy_forces

        r = rollout(
            None,
            world,
            episodes,
            seed_base,
            snapshot_every,
            state_policy=lambda st: greedy_forces(st, world),
            progress=progress,
        )
        cfg: dict[str, Any] = {"controller": "uavlink.env.heuristics.greedy_forces"}
    else:
        from .planner import PlannerConfig
        from .reference_cache import cached_arrays

        pc = PlannerConfig()
        cfg = {
            "controller": "policy.planner.rollout_planner",
            **{k: getattr(pc, k) for k in ("replan_every", "spacing_m", "brake_margin", "alpha", "placement")},
        }

        def fly() -> dict[str, np.ndarray]:
            pr = _fly_planner(world, list(range(seed_base, seed_base + episodes)), pc, progress)
            idx = np.arange(snapshot_every - 1, world.episode_steps, snapshot_every)
            return {
                "coverage": pr.coverage_per_step,
                "overlap": pr.overlap_rate,
                "reward": pr.reward,
                "snapshots": pr.node_snapshots[:, idx],
            }

        key = {"world": world.to_dict(), "episodes": episodes, "seed_base": seed_base, "every": snapshot_every, **cfg}
        r, _ = cached_arrays("replanner", key, fly, cache_dir)
    trained = {
        "reference": True,
        "num_uavs": world.num_uavs,
        "num_nodes": world.num_nodes,
        "comm": world.comm,
        "obs": world.obs,
        "seed": 0,
        "global_step": 0,
        "config": cfg,
    }
    return eval_report(
        name,
        trained,
        r,
        world,
        episodes,
        seed_base,
        snapshot_every,
        time.perf_counter() - t0,
        milp,
        cache_dir,
        progress,
    )


def milp_report(
    p: WorldParams,
    *,
    episodes: int = DEFAULT_EPISODES,
    alpha: float = 0.01,
    seed_base: int = EVAL_SEED_BASE,
    snapshot_every: int = SNAPSHOT_EVERY,
    cache_dir: Path | None = DEFAULT_CACHE,
    progress: bool = False,
) -> dict[str, Any]:
    """`uavlink milp`: alpha = 0 (teleport bound), alpha > 0 (relocation-penalised, from the UAV start
    positions of each episode) and greedy, on the node snapshots of the evaluation episodes.
    ``progress`` shows tqdm bars of the MILP solves on stderr."""
    if episodes < 1:
        raise EvalError(f"episodes must be >= 1, got {episodes}")
    r = rollout(None, p, episodes, seed_base, snapshot_every)
    tag = (episodes, seed_base, snapshot_every)
    a0 = snapshot_bound(r["snapshots"], p, cache_dir=cache_dir, cache_tag=tag, progress=progress)
    uav0 = np.broadcast_to(r["uav0"][:, None], r["snapshots"].shape[:2] + r["uav0"].shape[1:])
    ap = snapshot_bound(
        r["snapshots"],
        p,
        alpha=alpha,
        uav_xy0=np.ascontiguousarray(uav0),
        cache_dir=cache_dir,
        cache_tag=tag,
        progress=progress,
    )
    gr = snapshot_bound(r["snapshots"], p, kind="greedy", cache_dir=cache_dir, cache_tag=tag)
    strip = lambda d: {k: v for k, v in d.items() if k != "per_snapshot"}
    return {
        "num_uavs": p.num_uavs,
        "num_nodes": p.num_nodes,
        "coverage_radius_m": p.coverage_radius_m,
        "episodes": episodes,
        "episode_set": episode_set_of(seed_base),
        "seed_base": seed_base,
        "seeds": [seed_base, seed_base + episodes - 1],
        "snapshot_every": snapshot_every,
        "alpha0": strip(a0),
        "alpha": alpha,
        "alpha_pos": strip(ap),
        "greedy": strip(gr),
        "greedy_le_milp": bool(np.all(gr["per_snapshot"] <= a0["per_snapshot"] + 1e-9)),
        "static_uav_coverage": float(r["coverage"].mean()),
    }


def planner_report(
    p: WorldParams,
    bound: float,
    *,
    episodes: int = DEFAULT_EPISODES,
    replan_every: int = 1,
    seed_base: int = EVAL_SEED_BASE,
    progress: bool = False,
) -> dict[str, Any]:
    """`uavlink milp --planner`: the full-information MILP re-planner (policy.planner) flown on the
    evaluation episodes, with its ratio to ``bound``, the alpha = 0 bound of the same episodes
    (``milp_report(...)["alpha0"]["mean_coverage"]``, the bound an `uavlink eval` of a policy divides
    by, so the two ratios compare directly)."""
    from .planner import PlannerConfig

    if episodes < 1:
        raise EvalError(f"episodes must be >= 1, got {episodes}")
    cfg = PlannerConfig(replan_every=replan_every)
    seeds = list(range(seed_base, seed_base + episodes))
    t0 = time.perf_counter()
    out = _fly_planner(p, seeds, cfg, progress)
    wall = time.perf_counter() - t0
    per_ep = out.coverage_per_episode
    late = int(round(5.0 / p.dt_s))  # "after the first 5 s": the transit from the random start is over
    cov, cov_late = float(per_ep.mean()), float(out.coverage_per_step[:, late:].mean())
    return {
        "replan_every": replan_every,
        "episodes": episodes,
        "episode_set": episode_set_of(seed_base),
        "seed_base": seed_base,
        "seeds": [seed_base, seed_base + episodes - 1],
        "coverage_mean": cov,
        "coverage_std": float(per_ep.std()),
        "coverage_after_5s": cov_late,
        "overlap_rate": float(out.overlap_rate.mean()),
        "reward_per_step": float(out.reward.mean()),
        "milp_bound": bound,
        "milp_ratio": cov / max(bound, 1e-12),
        "milp_ratio_after_5s": cov_late / max(bound, 1e-12),
        "wall_s": round(wall, 2),
    }
