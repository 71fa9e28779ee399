"""The native batched DroneConnect env: B worlds stepped as one torch computation."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from uavlink.world import WorldParams, comm_graph, coverage_stats, global_state, initial_state, observe, rng
from uavlink.world import metrics as world_metrics
from uavlink.world import step as world_step
from uavlink.world.core import WorldState

from . import spaces as dc_spaces
from .gym_env import params_from_kwargs

_MAX_SEED = 2**63 - 1


def scenario_keys(seeds: torch.Tensor, episodes: torch.Tensor) -> torch.Tensor:
    """``rng.scenario_key`` over int64 tensors: [B] seeds (>= 0) and episodes -> [B] keys."""
    h = rng.hash_keys(seeds & 0xFFFFFFFF)
    h = rng.combine(h, (seeds >> 32) & 0xFFFFFFFF)
    return rng.combine(h, episodes & 0xFFFFFFFF)


class DroneConnectVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` DroneConnect worlds batched over torch tensors (CPU or GPU).

    The world, spaces, reward and episode length are those of
    :class:`uavlink.env.gym_env.DroneConnectEnv`; see its docstring for the
    tables. Each call runs the core once on ``[B, ...]`` tensors: there is
    no per-env Python loop.

    Like VMAS, this env takes and returns **torch tensors** on ``device``
    (not numpy arrays):

    | output               | shape        | dtype   |
    |----------------------|--------------|---------|
    | obs["self"]          | [B, M, 4]    | float32 |
    | obs["nodes"]         | [B, M, N, 5] | float32 |
    | obs["node_mask"]     | [B, M, N]    | bool    |
    | obs["uavs"]          | [B, M, M, 5] | float32 |
    | obs["uav_mask"]      | [B, M, M]    | bool    |
    | obs["comm_mask"]     | [B, M, M]    | bool    |
    | obs["pos"]           | [B, M, 2]    | float32 |
    | reward (team)        | [B]          | float32 |
    | terminated/truncated | [B]          | bool    |

    Actions are a [B, M, 2] force tensor (or anything ``torch.as_tensor``
    takes), clipped to [-F_max, F_max]; a non-finite action raises
    ``ValueError`` naming the env index and the agent. (The spaces are the
    gymnasium numpy spaces, for shapes and bounds: the masks are
    ``MultiBinary`` there, bool tensors here.)

    Seeding: ``reset(seed=s)`` gives env ``i`` the seed ``s + i`` (or pass a
    list of B seeds) and episode 0; env ``i`` then runs the scenario
    ``scenario_key(seed_i, episode_i)``, so it equals a single
    ``DroneConnectEnv`` reset with seed ``s + i``. ``reset()`` with no seed
    draws ``s`` from ``self.np_random``. ``reset(options={"reset_mask": mask})``
    resets only the masked envs (gymnasium's convention).

    Autoreset is ``SAME_STEP``: when env ``i`` is truncated, the obs returned
    for it is the first obs of its next episode (its episode counter is
    incremented and its key recomputed), and ``info`` holds

    * ``"final_obs"``: the obs dict of the states that ended the step
      (rows where ``info["_final"]`` is False are the returned obs),
    * ``"final_global_state"``: ``(uav [B, M, 4], nodes [B, N, 4])`` of those states,
    * ``"_final"`` / ``"_final_obs"``: the [B] bool mask of envs that ended.

    ``final_obs`` and ``final_global_state`` are present only on steps where
    some env ended; ``"_final"`` is always present. ``info`` always has
    ``"coverage"`` [B] and ``"overlap_rate"`` [B] of the state after the step
    (before any autoreset, so they belong to the reward's transition). Built with
    ``difference_rewards=True``, ``info["difference_reward"]`` [B, M] holds each UAV's difference
    reward of the transition (``uavlink.world.metrics.difference_rewards``).

    For a centralized critic, ``global_state()`` returns the current
    ``(uav [B, M, 4], nodes [B, N, 4])``; ``comm_graph()`` returns
    ``(snr_db [B, M, M], adjacency [B, M, M])``; ``state`` is the current
    :class:`~uavlink.world.core.WorldState` (read-only).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        params: WorldParams | None = None,
        device: Any = "cpu",
        difference_rewards: bool = False,
        **world_kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.params = params_from_kwargs(params, **world_kwargs)
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.dtype = torch.float32
        self.render_mode = None
        self.single_observation_space = dc_spaces.observation_space(self.params)
        self.single_action_space = dc_spaces.action_space(self.params)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._m = self.params.num_uavs
        self._difference_rewards = bool(difference_rewards)
        self._seeds = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self._episodes = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        # Step counts mirrored on the host, so that truncation needs no device sync.
        self._steps_host = np.zeros(num_envs, dtype=np.int64)
        self._state: WorldState | None = None

    # -- gymnasium API ---------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        """Reset every env, or with ``options={"reset_mask": mask}`` only the envs where the [B] bool
        mask is True (the others keep their state). A masked env given no seed starts its next
        episode; given a seed, env ``i`` restarts at episode 0 of seed ``seed + i``."""
        b = self.num_envs
        mask = None if not options else options.get("reset_mask")
        if seed is None:
            seeds = None
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(b)]
        else:
            seeds = [int(s) for s in seed]
            if len(seeds) != b:
                raise ValueError(f"reset(seed=list) needs {b} seeds, got {len(seeds)}")
        if seeds is not None and (min(seeds) < 0 or max(seeds) > _MAX_SEED):
            raise ValueError(f"seeds must be in [0, 2**63), got {min(seeds)}..{max(seeds)}")
        if isinstance(seed, (int, np.integer)):
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(int(seed))
        p = self.params
        if mask is None or self._state is None:
            if seeds is None:
                base = int(self.np_random.integers(0, _MAX_SEED - b))
                seeds = [base + i for i in range(b)]
            self._seeds = torch.tensor(seeds, dtype=torch.int64, device=self.device)
            self._episodes = torch.zeros(b, dtype=torch.int64, device=self.device)
            self._steps_host[:] = 0
            self._state = initial_state(scenario_keys(self._seeds, self._episodes), p, self.dtype)
        else:
            mask_host = np.asarray(mask.detach().cpu() if isinstance(mask, torch.Tensor) else mask, dtype=bool)
            if mask_host.shape != (b,):
                raise ValueError(f"options['reset_mask'] must have shape ({b},), got {mask_host.shape}")
            if seeds is not None:
                new = torch.tensor(seeds, dtype=torch.int64, device=self.device)
                m = torch.as_tensor(mask_host, device=self.device)
                self._seeds = torch.where(m, new, self._seeds)
                self._episodes = torch.where(m, torch.zeros_like(self._episodes), self._episodes)
                self._steps_host[mask_host] = 0
                self._state = self._restart(self._state, mask_host)
            else:
                self._state = self._next_episode(self._state, mask_host)
        stats = coverage_stats(self._state.uav_pos_m, self._state.node_pos_m, p)
        obs = self._obs(observe(self._state, p))
        return obs, {"coverage": stats.coverage, "overlap_rate": stats.overlap_rate}

    def step(self, actions: Any):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        force = torch.as_tensor(actions, dtype=self.dtype, device=self.device)
        if tuple(force.shape) != (self.num_envs, self._m, 2):
            raise ValueError(f"actions must have shape {(self.num_envs, self._m, 2)}, got {tuple(force.shape)}")
        if not bool(torch.isfinite(force).all()):
            bad = torch.nonzero(~torch.isfinite(force).all(dim=-1))[0].tolist()
            raise ValueError(
                f"non-finite action for env {bad[0]}, agent {bad[1]} (uav_{bad[1]}): {force[bad[0], bad[1]].tolist()}"
            )
        p = self.params
        state, stats, geometry = world_step(self._state, force, p)
        obs = self._obs(observe(state, p, geometry))
        self._steps_host += 1
        done_host = self._steps_host >= p.episode_steps
        truncated = torch.as_tensor(done_host, device=self.device)
        terminated = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        info: dict[str, Any] = {"coverage": stats.coverage, "overlap_rate": stats.overlap_rate, "_final": truncated}
        if self._difference_rewards:
            info["difference_reward"] = world_metrics.difference_rewards(geometry.dist, p)
        if done_host.any():
            info["final_obs"] = obs
            info["final_global_state"] = global_state(state, p)
            info["_final_obs"] = truncated
            state = self._next_episode(state, done_host)
            obs = self._obs(observe(state, p))
        self._state = state
        return obs, stats.reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        self._state = None

    # -- extras ----------------------------------------------------------------
    @property
    def state(self) -> WorldState:
        """The current batched WorldState (torch, on ``device``); do not mutate it."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state

    @property
    def seeds(self) -> torch.Tensor:
        """[B] int64 seed of each env (a copy)."""
        return self._seeds.clone()

    @property
    def episodes(self) -> torch.Tensor:
        """[B] int64 episode counter of each env (a copy); env i runs scenario_key(seeds[i], episodes[i])."""
        return self._episodes.clone()

    def global_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The centralized critic's input: (uav [B, M, 4], nodes [B, N, 4])."""
        return global_state(self.state, self.params)

    def comm_graph(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(SNR dB [B, M, M], adjacency bool [B, M, M]) at the current step."""
        return comm_graph(self.state, self.params)

    # -- helpers ---------------------------------------------------------------
    def _next_episode(self, state: WorldState, mask_host: np.ndarray) -> WorldState:
        """Start the next episode of the envs in ``mask_host``."""
        self._episodes = self._episodes + torch.as_tensor(mask_host, device=self.device).to(torch.int64)
        self._steps_host[mask_host] = 0
        return self._restart(state, mask_host)

    def _restart(self, state: WorldState, mask_host: np.ndarray) -> WorldState:
        """Replace the rows in ``mask_host`` by the initial state of their (seed, episode)."""
        if mask_host.all():
            return initial_state(scenario_keys(self._seeds, self._episodes), self.params, self.dtype)
        if not mask_host.any():
            return state
        idx = torch.as_tensor(np.flatnonzero(mask_host), device=self.device)
        fresh = initial_state(scenario_keys(self._seeds[idx], self._episodes[idx]), self.params, self.dtype)
        fields = {}
        for name in ("uav_pos_m", "uav_vel_m_s", "node_pos_m", "node_wp_m", "node_speed_m_s", "key", "step") + (
            ("uav_vref_m_s", "response_gain_1_s") if self.params.has_response else ()
        ):
            x = getattr(state, name).clone()
            x[idx] = getattr(fresh, name)
            fields[name] = x
        return WorldState(**fields)

    @staticmethod
    def _obs(obs) -> dict[str, torch.Tensor]:
        return obs.as_dict()
