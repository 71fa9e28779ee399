"""The single DroneConnect env: a thin gymnasium adapter over ``uavlink.world.core``."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from uavlink.world import WorldParams, comm_graph, coverage_stats, global_state, initial_state, observe, scenario_key
from uavlink.world import step as world_step
from uavlink.world.core import WorldState
from uavlink.world.xp import mean_last

from . import spaces as dc_spaces

_MAX_SEED = 2**63 - 1


def params_from_kwargs(params: WorldParams | None = None, **world_kwargs: Any) -> WorldParams:
    """A WorldParams from an optional base and keyword overrides.

    Unknown keywords raise ``ValueError`` naming them (``WorldParams.from_dict``);
    a bad value raises ``ValueError`` naming the field.
    """
    if params is None:
        return WorldParams.from_dict(world_kwargs)
    if not isinstance(params, WorldParams):
        raise ValueError(f"params must be a WorldParams, got {type(params).__name__}")
    if not world_kwargs:
        return params
    base = params.to_dict()
    if "channel" in world_kwargs and isinstance(world_kwargs["channel"], dict):
        world_kwargs = dict(world_kwargs, channel={**base["channel"], **world_kwargs["channel"]})
    base.update(world_kwargs)
    return WorldParams.from_dict(base)


def check_finite_action(force: np.ndarray) -> None:
    """Raise ``ValueError`` naming the first agent whose [M, 2] force is not finite."""
    bad = ~np.isfinite(force).all(axis=-1)
    agent = int(np.flatnonzero(bad)[0])
    raise ValueError(f"non-finite action for agent {agent} (uav_{agent}): {force[agent].tolist()}")


class DroneConnectEnv(gymnasium.Env):
    """DroneConnect: M UAV relays reposition to cover N mobile ground nodes.

    The world of the DroneConnect paper (section V) with the values of
    docs/explanation/design.md (world, channel, observation): a 100 m x 100 m area (x east, y north, origin at the
    south-west corner), point-mass UAVs driven by forces, random-waypoint
    ground nodes, and a 60 GHz UAV-to-UAV channel whose SNR-threshold
    graph is the communication mask under restricted communication (RC).
    All agents act at once; the env is the team view, with a leading agent
    axis on every observation entry and on the action.

    ## Action Space

    ``Box(-F_max, F_max, (M, 2), float32)``: the force on each UAV.

    | index  | action          | unit | range              |
    |--------|-----------------|------|--------------------|
    | [i, 0] | F_x (east) of i | N    | [-F_max, F_max] (5) |
    | [i, 1] | F_y (north) of i| N    | [-F_max, F_max] (5) |

    Actions outside the box are clipped to it. A non-finite action raises
    ``ValueError`` naming the agent.

    ## Observation Space

    A ``Dict``; UAV ``i`` reads row ``i`` of each entry.

    | key         | shape       | dtype   | content |
    |-------------|-------------|---------|---------|
    | "self"      | (M, 4)      | float32 | S_i = [(p_x - A/2)/(A/2), (p_y - A/2)/(A/2), v_x / v_max, v_y / v_max] |
    | "nodes"     | (M, N, 5)   | float32 | x_il = [(u_x - p_x)/r_s, (u_y - p_y)/r_s, v_lx / v_node_max, v_ly / v_node_max, abs(u_l - p_i)/r_s] |
    | "node_mask" | (M, N)      | int8    | 1 where UAV i senses node l: always under FO, abs(u_l - p_i) <= r_s under PO |
    | "uavs"      | (M, M, 5)   | float32 | y_ik = [(p_kx - p_ix)/r_s, (p_ky - p_iy)/r_s, (v_kx - v_ix)/(2 v_max), (v_ky - v_iy)/(2 v_max), abs(p_k - p_i)/r_s] |
    | "uav_mask"  | (M, M)      | int8    | 1 where UAV i senses UAV k != i (obs_profile "sensed"): every other UAV under FO, abs(p_k - p_i) <= r_s under PO; all 0 under "paper", the default |
    | "comm_mask" | (M, M)      | int8    | 1 where i and j can exchange messages: SNR_ij >= tau under RC, every pair under UC; 0 on the diagonal |
    | "pos"       | (M, 2)      | float32 | p_i in m (x east, y north): what UAV i puts in its messages (design.md#observation-and-messages) |

    Positions p, u are in m, velocities in m/s; A = area (100 m), v_max =
    10 m/s, v_node_max = 2 m/s, r_s = sensing radius (30 m). Under PO the
    features of unsensed nodes and UAVs are zero. ``obs_profile`` (a WorldParams
    field) says whether the other UAVs are sensed at all: "paper" (the default,
    the paper's implementation) senses none, so "uavs" and "uav_mask" are all
    zero and the other UAVs reach a UAV only through messages; "sensed" senses
    them as above. The Box bounds are the exact
    feature bounds widened by 1e-5 (relative) for float32 rounding.

    ## Rewards

    One team reward per step, computed on the state after the step:

        r = lambda_cov * (1/N) sum_j c_j - lambda_dist * (1/N) sum_j d_j / r_cov

    with d_j the distance from node j to its nearest UAV, c_j = 1[d_j <= r_cov],
    r_cov = 12 m, lambda_cov = 1.0 and lambda_dist = 0.1 (paper eq. 1).

    ## Starting State

    UAVs uniform in the area and at rest; nodes uniform in the area, each on
    a first leg toward a uniform waypoint at a speed uniform in
    [0.5, 2.0] m/s. Every draw is counter-based on the scenario key
    ``uavlink.world.scenario_key(seed, episode)``: ``reset(seed=s)`` starts
    episode 0 of seed s, and each later ``reset()`` without a seed the next
    episode of the same seed. ``reset()`` with no seed ever given draws the
    seed from ``self.np_random``.

    ## Episode End

    Never terminated. Truncated after ``episode_steps`` steps (200, 20 s).

    ## Info

    ``reset`` and ``step`` return: ``coverage`` (covered fraction), ``overlap_rate``
    (covered nodes within r_cov of more than one UAV / covered nodes),
    ``mean_distance_m`` (mean_j d_j), ``covered`` (bool [N]),
    ``num_links`` (undirected edges of the comm graph), ``bytes_per_step``
    (4 * message_dim * directed edges, design.md#observation-and-messages), ``step``, ``seed``,
    ``episode`` and ``scenario_key``.

    ## Arguments

    Every field of :class:`uavlink.world.WorldParams` is a keyword argument
    (``num_uavs``, ``num_nodes``, ``comm`` in {"uc", "rc"}, ``obs`` in
    {"fo", "po"}, ``episode_steps``, ...), or pass ``params=WorldParams(...)``.
    An unknown keyword or a bad value raises ``ValueError`` naming it.

        >>> import gymnasium, uavlink
        >>> env = gymnasium.make("DroneConnect-v0", num_uavs=5, num_nodes=10, comm="rc", obs="po")

    ``render_mode="rgb_array"`` draws the paper's Fig. 1 style snapshot with
    the UAV trails of the episode.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, params: WorldParams | None = None, render_mode: str | None = None, **world_kwargs: Any) -> None:
        self.params = params_from_kwargs(params, **world_kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=round(1.0 / self.params.dt_s))
        self.observation_space = dc_spaces.observation_space(self.params)
        self.action_space = dc_spaces.action_space(self.params)
        self._seed: int | None = None
        self._episode = 0
        self._key = 0
        self._state: WorldState | None = None
        self._trail: list[np.ndarray] = []
        self._covered: np.ndarray | None = None
        self._m = self.params.num_uavs
        self._bytes_per_directed_edge = self.params.bytes_per_message

    # -- gymnasium API ---------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            if not 0 <= int(seed) <= _MAX_SEED:
                raise ValueError(f"seed must be in [0, 2**63), got {seed}")
            self._seed, self._episode = int(seed), 0
        elif self._seed is None:
            self._seed, self._episode = int(self.np_random.integers(0, _MAX_SEED)), 0
        else:
            self._episode += 1
        self._key = scenario_key(self._seed, self._episode)
        p = self.params
        self._state = initial_state(np.array([self._key], dtype=np.int64), p, np.float32)
        stats = coverage_stats(self._state.uav_pos_m, self._state.node_pos_m, p)
        obs = observe(self._state, p)
        if self.render_mode is not None:
            self._trail = [self._state.uav_pos_m[0].copy()]
        self._covered = stats.covered[0]
        return self._obs(obs), self._info(stats, obs)

    def step(self, action: Any):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        force = np.asarray(action, dtype=np.float32)
        if force.shape != (self._m, 2):
            raise ValueError(f"action must have shape {(self._m, 2)}, got {force.shape}")
        if not np.isfinite(force).all():
            check_finite_action(force)
        p = self.params
        self._state, stats, geometry = world_step(self._state, force[None], p)
        obs = observe(self._state, p, geometry)
        if self.render_mode is not None:
            self._trail.append(self._state.uav_pos_m[0].copy())
        self._covered = stats.covered[0]
        truncated = int(self._state.step[0]) >= p.episode_steps
        return self._obs(obs), float(stats.reward[0]), False, truncated, self._info(stats, obs)

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        from .render import render_rgb_array, snapshot_arrays

        arrays = snapshot_arrays(self._state, self.params)
        return render_rgb_array(
            **arrays,
            params=self.params,
            trails=np.stack(self._trail),
            title=f"seed {self._seed} episode {self._episode} step {int(self._state.step[0])}",
        )

    def close(self) -> None:
        from . import render

        render.close_cached_figures()

    # -- extras ----------------------------------------------------------------
    @property
    def state(self) -> WorldState:
        """The world state (numpy, batch of 1); read it, do not mutate it."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state

    @property
    def seed_episode(self) -> tuple[int | None, int]:
        """(seed, episode) of the current episode; its key is scenario_key(seed, episode)."""
        return self._seed, self._episode

    def global_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The centralized critic's input: (uav [M, 4], nodes [N, 4])."""
        uav, nodes = global_state(self.state, self.params)
        return uav[0], nodes[0]

    def comm_graph(self) -> tuple[np.ndarray, np.ndarray]:
        """(SNR dB [M, M], adjacency bool [M, M]) at the current step."""
        snr, adj = comm_graph(self.state, self.params)
        return snr[0], adj[0]

    # -- helpers ---------------------------------------------------------------
    @staticmethod
    def _obs(obs) -> dict[str, np.ndarray]:
        out = {k: v[0] for k, v in obs.as_dict().items()}
        for k in ("node_mask", "uav_mask", "comm_mask"):
            out[k] = out[k].view(np.int8)
        return out

    def _info(self, stats, obs) -> dict[str, Any]:
        directed = int(np.count_nonzero(obs.comm_mask))
        return {
            "coverage": float(stats.coverage[0]),
            "overlap_rate": float(stats.overlap_rate[0]),
            "mean_distance_m": float(mean_last(stats.nearest_m[0])),  # np.mean's bits, without its overhead
            "covered": stats.covered[0],
            "num_links": directed // 2,
            "bytes_per_step": self._bytes_per_directed_edge * directed,
            "step": int(self._state.step[0]),
            "seed": self._seed,
            "episode": self._episode,
            "scenario_key": self._key,
        }
