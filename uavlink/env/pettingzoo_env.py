"""DroneConnect as a PettingZoo ``ParallelEnv``: one agent per UAV, ``uav_0`` .. ``uav_{M-1}``."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from uavlink.world import WorldParams

from . import spaces as dc_spaces
from .gym_env import DroneConnectEnv


class DroneConnectParallelEnv(ParallelEnv):
    """The per-agent view of :class:`uavlink.env.gym_env.DroneConnectEnv`.

    Agent ``uav_i`` observes row ``i`` of the team observation:

    | key         | shape  | dtype   | content |
    |-------------|--------|---------|---------|
    | "self"      | (4,)   | float32 | S_i, scaled own position and velocity |
    | "nodes"     | (N, 5) | float32 | x_il for every node l (zero where not sensed) |
    | "node_mask" | (N,)   | int8    | 1 where node l is sensed |
    | "uavs"      | (M, 5) | float32 | y_ik for every UAV k (zero where not sensed, and for k = i) |
    | "uav_mask"  | (M,)   | int8    | 1 where UAV k != i is sensed (never under obs_profile "paper", the default) |
    | "comm_mask" | (M,)   | int8    | 1 where UAV j is a communication neighbour (0 for j = i) |
    | "pos"       | (2,)   | float32 | own position in m (what the agent's messages carry) |

    Its action is a ``Box(-F_max, F_max, (2,))`` force in N (x east, y
    north), clipped to the box; a non-finite force raises ``ValueError``
    naming the agent, and every live agent must act each step. The team
    reward is given to every agent. No agent terminates; all are truncated
    together after ``episode_steps`` and then leave ``agents``.
    ``state()`` is the flattened centralized-critic state
    (M*4 UAV features, then N*4 node features). Keyword arguments are the
    ``WorldParams`` fields, as for the gymnasium env.
    """

    metadata = {"name": "droneconnect_v0", "render_modes": ["rgb_array"], "is_parallelizable": True, "render_fps": 10}

    def __init__(self, params: WorldParams | None = None, render_mode: str | None = None, **world_kwargs: Any) -> None:
        self._env = DroneConnectEnv(params, render_mode=render_mode, **world_kwargs)
        self.params = self._env.params
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=self._env.metadata["render_fps"])
        self.possible_agents = [f"uav_{i}" for i in range(self.params.num_uavs)]
        self.agents: list[str] = []
        self._obs_space = dc_spaces.agent_observation_space(self.params)
        self._act_space = dc_spaces.agent_action_space(self.params)
        self.state_space = dc_spaces.global_state_space(self.params)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._force = np.zeros((self.params.num_uavs, 2), dtype=np.float32)

    @functools.cache
    def observation_space(self, agent: str) -> spaces.Space:
        self._check_agent(agent)
        return self._obs_space

    @functools.cache
    def action_space(self, agent: str) -> spaces.Space:
        self._check_agent(agent)
        return self._act_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self._env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return self._split(obs), {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, Any]):
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        for agent, force in actions.items():
            i = self._index.get(agent)
            if i is None or agent not in self.agents:
                raise ValueError(f"action for an agent that is not live: {agent!r}")
            f = np.asarray(force, dtype=np.float32)
            if f.shape != (2,):
                raise ValueError(f"action of {agent} must have shape (2,), got {f.shape}")
            if not np.isfinite(f).all():
                raise ValueError(f"non-finite action for agent {i} ({agent}): {f.tolist()}")
            self._force[i] = f
        obs, reward, terminated, truncated, info = self._env.step(self._force)
        agents = self.agents
        out = (
            self._split(obs),
            {a: reward for a in agents},
            {a: terminated for a in agents},
            {a: truncated for a in agents},
            {a: dict(info) for a in agents},
        )
        if terminated or truncated:
            self.agents = []
        return out

    def state(self) -> np.ndarray:
        uav, nodes = self._env.global_state()
        return np.concatenate([uav.reshape(-1), nodes.reshape(-1)])

    def render(self):
        return self._env.render()

    def close(self) -> None:
        self._env.close()

    @property
    def team_env(self) -> DroneConnectEnv:
        """The underlying team-view gymnasium env."""
        return self._env

    def _check_agent(self, agent: str) -> None:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def _split(self, obs: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        return {a: {k: v[i] for k, v in obs.items()} for a, i in ((a, self._index[a]) for a in self.possible_agents)}
