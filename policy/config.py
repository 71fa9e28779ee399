"""Every hyperparameter of a training run, in one typed, frozen dataclass.

``TrainConfig`` follows CleanRL's ``Args``: one field per knob, each with a
docstring; the derived quantities (batch sizes, number of updates, the run
name) are computed in ``__post_init__`` and nowhere else. The whole config
is stored, as plain JSON-able data, in every checkpoint (``to_dict`` /
``from_dict``), so a checkpoint alone rebuilds its actor, critic and world.

Presets (``policy.presets``) are just different field values on this class.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from uavlink.world import OBS_PROFILES, WorldParams

PRESETS = ("ours", "nocomm", "meanpool", "mappo", "central")
ACTOR_KINDS = ("attention", "mlp", "joint")
ENTITY_AGGS = ("attention", "mean")
UPDATE_FNS = ("gru", "mlp", "residual", "residual_ln")
VALUE_LOSSES = ("mse", "huber")
ACTION_DISTS = ("tanh", "clip")
REWARD_MODES = ("team", "difference")

#: Fields added after the first checkpoints were written, with the value that reproduces those
#: checkpoints when a stored config lacks them (a missing field otherwise takes today's default).
LEGACY_DEFAULTS: dict[str, Any] = {
    "obs_profile": "paper",
    "message_pos": False,
    "bounded_std": False,
    "reward_mode": "team",
}

#: The boolean that ``obs_profile`` replaced: a stored config with ``uav_entities`` True ran under the
#: 'sensed' profile, with False under 'paper' (the node-only encoding), bit for bit.
LEGACY_UAV_ENTITIES = {True: "sensed", False: "paper"}


def upgrade_stored(data: Mapping[str, Any]) -> dict[str, Any]:
    """A stored config in today's field names: ``uav_entities`` becomes ``obs_profile``, and a field
    added after the config was written takes its ``LEGACY_DEFAULTS`` value."""
    out = dict(data)
    if "uav_entities" in out:
        flag = out.pop("uav_entities")
        if not isinstance(flag, bool):
            raise ConfigError(f"TrainConfig: stored uav_entities must be true or false, got {flag!r}")
        profile = LEGACY_UAV_ENTITIES[flag]
        if out.setdefault("obs_profile", profile) != profile:
            raise ConfigError(f"TrainConfig: stored uav_entities={flag} contradicts obs_profile={out['obs_profile']!r}")
    for k, v in LEGACY_DEFAULTS.items():
        out.setdefault(k, v)
    return out


#: Seeds of the training envs: env i of a run with seed K resets with
#: ``TRAIN_SEED_BASE + K * 2**32 + i`` (plus num_envs * update on resume), far
#: from the validation seeds ``policy.evaluate.EVAL_SEED_BASE + k`` (10_000 .. 10_049) and the
#: held-out test seeds ``policy.evaluate.TEST_SEED_BASE + k`` (20_000 ..).
TRAIN_SEED_BASE = 1_000_000


class ConfigError(ValueError):
    """A TrainConfig field has a bad value, or a stored config has unknown/missing fields."""


@dataclass(frozen=True)
class TrainConfig:
    # --- what is trained, on what -------------------------------------------------
    preset: str = "ours"
    """Name of the preset these values came from (ours, nocomm, meanpool, mappo, central); informational."""
    num_uavs: int = 5
    """M, the number of UAVs in the training world."""
    num_nodes: int = 10
    """N, the number of ground nodes in the training world."""
    comm: str = "rc"
    """'uc' (complete communication graph) or 'rc' (SNR-threshold graph), design.md#channel."""
    obs: str = "po"
    """'fo' (every node sensed) or 'po' (nodes within r_s), design.md#observation-and-messages."""
    seed: int = 1
    """Seed of the run: parameter init, action sampling, minibatch order and the training envs' seeds."""

    # --- budget and rollout -------------------------------------------------------
    total_steps: int = 2_000_000
    """Total environment steps (one step of one env = one env step, whatever M is)."""
    num_envs: int = 64
    """Parallel envs in the batched DroneConnectVectorEnv."""
    num_steps: int = 50
    """Rollout length per env per update (an episode is 200 steps; with ``stagger_episodes`` every batch
    still spans all episode phases). Truncation is bootstrapped from V(final state)."""

    stagger_episodes: bool = True
    """Before training, spread the envs' episode phases uniformly (policy.ppo.stagger_episodes), so that
    every rollout, however short, holds all phases of an episode."""

    # --- PPO ------------------------------------------------------------------------
    lr: float = 2e-3
    """Adam learning rate of the actor."""
    critic_lr: float = 2e-3
    """Adam learning rate of the critic."""
    adam_eps: float = 1e-5
    """Adam epsilon (MAPPO and CleanRL use 1e-5)."""
    anneal_lr: bool = True
    """Anneal both learning rates linearly to 0 over the run."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    update_epochs: int = 2
    """PPO epochs over each rollout."""
    num_minibatches: int = 8
    """Minibatches per epoch (split over envs x time; all M agents of an env-step stay together)."""
    norm_adv: bool = True
    """Normalize the team advantage over each minibatch."""
    clip_coef: float = 0.2
    """PPO ratio clip epsilon."""
    clip_vloss: bool = True
    """Clip the (normalized) value prediction around the old one, as MAPPO and CleanRL do."""
    value_loss: str = "mse"
    """'mse' or 'huber' on the normalized value targets."""
    huber_delta: float = 10.0
    """Huber delta when value_loss == 'huber' (MAPPO: 10)."""
    ent_coef: float = 0.01
    """Entropy bonus coefficient (per action dimension, averaged over agents). 0.01 beat 0.003 by about
    0.04 coverage on two seeds at 2e6 steps with the first version (results/v1/README.md); 0.03 let the
    pre-tanh std run away (now bounded: ``bounded_std``)."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip, applied to the actor and the critic separately."""
    value_norm: bool = True
    """Normalize value targets by a running mean/std (PopArt-lite: stats only, no weight rescale)."""
    value_norm_beta: float = 0.99
    """Exponential decay of the running mean/std of the value targets (per update)."""
    reward_mode: str = "team"
    """'team': every UAV is trained on the shared team reward (eq. 1_reward, the paper). 'difference':
    UAV i is trained on its difference reward R(all) - R(all but i) (``uavlink.world.metrics.
    difference_rewards``), with a per-UAV value head on the centralized critic and per-UAV GAE; a
    credit-assignment option, not the paper's method (the 'ours' preset uses it). Needs one ratio per UAV
    (no ``joint_ratio``)."""
    joint_ratio: bool = False
    """One importance ratio for the joint action (single-agent PPO, preset 'central') instead of one per agent."""

    # --- actor ----------------------------------------------------------------------
    actor: str = "attention"
    """'attention' (the paper's dual-attention actor), 'mlp' (MAPPO: MLP over the padded local obs) or 'joint' (a joint MLP over all M observations; --set actor=joint with preset 'central')."""
    d_model: int = 64
    """d: the size of h^(k) and so of each message; h^a and E^agg have d/2 each, so h^(0) = [h^a; E^agg] has d."""
    entity_agg: str = "attention"
    """'attention' (agent-entity scaled dot-product attention) or 'mean' (mean pooling, preset 'meanpool')."""
    num_rounds: int = 1
    """K, rounds of neighbour self-attention; 0 means no messages (preset 'nocomm')."""
    entity_layers: int = 0
    """Layers of self-attention among each UAV's sensed entities before the agent-entity attention
    (policy.actor.EntitySelfAttention); 0 is the paper's actor. Attention actors only."""
    update_fn: str = "gru"
    """f_upd: 'gru' (a GRUCell), 'mlp' (one-hidden-layer ReLU MLP over [h; m]) or 'residual' (h + that MLP,
    its output layer at zero, so the actor starts as nocomm and the round adds only what it learns) or
    'residual_ln' (the same with a LayerNorm and tanh units, which cannot die as the ReLUs of 'residual' did)."""
    mlp_hidden: int = 64
    """Hidden width of the 'mlp' and 'joint' actors (MAPPO: 64)."""
    mlp_layers: int = 2
    """Hidden layers of the 'mlp' and 'joint' actors (MAPPO's layer_N = 1 gives 2 hidden layers)."""
    feature_norm: bool = False
    """LayerNorm on the 'mlp'/'joint' actor input (MAPPO's use_feature_normalization)."""
    action_dist: str = "tanh"
    """'tanh': u ~ N(mu, exp(log_std)), force = F_max tanh(u) (a squashed Gaussian, always inside the box;
    the ratio is taken on u). 'clip': force ~ N(F_max tanh(mu), F_max exp(log_std)), clipped by the env.
    Either way the deterministic (evaluation, flight) action is F_max tanh(mu)."""
    init_log_std: float = -0.5
    """Initial log of the state-independent std: of u for 'tanh', in units of F_max for 'clip'."""
    head_gain: float = 0.01
    """Orthogonal-init gain of the action head's last layer (MAPPO/CleanRL: 0.01)."""
    bounded_std: bool = True
    """Squeeze the log std into [log_std_min, log_std_max] by a sigmoid of its raw parameter, so that the
    entropy bonus (on the unsquashed Gaussian) cannot widen the exploration noise without bound. Off (the
    first version), the std grew from 0.61 to 1.35 during a 2e6-step run."""
    log_std_min: float = -3.0
    """Lower bound of the log std with ``bounded_std`` (std 0.05)."""
    log_std_max: float = -0.25
    """Upper bound of the log std with ``bounded_std`` (std 0.78: about where the entropy of the
    tanh-squashed action peaks, so more noise would only push actions to the box edges)."""

    # --- observation and messages (design.md#observation-and-messages) --------------------------------------------
    obs_profile: str = "paper"
    """What the actor observes besides itself (``WorldParams.obs_profile``, design.md#observation-and-messages):
    'paper', the sensed nodes only (the other UAVs reach a UAV only through messages; the paper's
    implementation); 'sensed', the nodes and the other UAVs within r_s (all under FO). The training
    world is built with it, and the actor reads the UAV entities only under 'sensed'."""
    message_pos: bool = True
    """Messages carry the sender's position; the receiver uses the relative offset as an edge feature
    of the neighbour attention (design.md#observation-and-messages). Off: the paper's position-free message."""

    # --- vehicle response (design.md#vehicle-response) -------------------------------
    response_tau_s: float = 0.0
    """0: the paper's point mass. Above 0 the training world's UAVs follow an integrated velocity
    reference through a first-order response with this time constant and the feedforward F/m
    (WorldParams.response_tau_s; what the flight stack's px4 vehicle profile and reference setpoint
    rule fly). A policy trained with it flies a lagging vehicle the way it learned."""
    response_tau_max_s: float = 0.0
    """Above ``response_tau_s``: each episode draws its time constant uniformly in [response_tau_s,
    response_tau_max_s] (e.g. 0.3 and 0.7 around PX4's 1 / MPC_XY_VEL_P_ACC = 0.56 s)."""

    # --- critic ---------------------------------------------------------------------
    critic_hidden: int = 32
    """Width of the centralized critic's entity and pair embeddings."""

    # --- machinery --------------------------------------------------------------------
    torch_threads: int = 1
    """torch.set_num_threads for the run. 1: on a 2-core machine that other work shares, 2 threads spin
    and collapsed to 2-5 % of the one-thread speed (`uavlink bench train` measures it)."""
    checkpoint_every: int = 20
    """Write a checkpoint every this many updates (and always at the end)."""
    out_dir: str = "runs"
    """Parent folder of the run folder (checkpoints, TensorBoard events, CSV)."""
    run_name: str = ""
    """Run folder name; derived as {preset}_M{M}_N{N}_{comm}_{obs}_s{seed}_{unix time} when empty."""
    progress: bool = True
    """Show a tqdm progress bar on stderr."""

    # --- derived (computed in __post_init__, never passed) -----------------------------
    batch_size: int = field(init=False, default=0)
    """num_envs * num_steps env steps per update."""
    minibatch_size: int = field(init=False, default=0)
    """batch_size // num_minibatches env steps per minibatch."""
    num_updates: int = field(init=False, default=0)
    """total_steps // batch_size (at least 1)."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"TrainConfig.{name} {why}, got {getattr(self, name)!r}")

        if self.preset not in PRESETS:
            raise bad("preset", f"must be one of {PRESETS}")
        for name in ("response_tau_s", "response_tau_max_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise bad(name, "must be a finite number >= 0")
        if self.response_tau_max_s and not 0 < self.response_tau_s <= self.response_tau_max_s:
            raise bad("response_tau_max_s", "must be 0, or >= response_tau_s > 0 (the range's ends)")
        for name, choices in (
            ("actor", ACTOR_KINDS),
            ("entity_agg", ENTITY_AGGS),
            ("update_fn", UPDATE_FNS),
            ("value_loss", VALUE_LOSSES),
            ("action_dist", ACTION_DISTS),
            ("reward_mode", REWARD_MODES),
            ("comm", ("uc", "rc")),
            ("obs", ("fo", "po")),
            ("obs_profile", OBS_PROFILES),
        ):
            if getattr(self, name) not in choices:
                raise bad(name, f"must be one of {choices}")
        for name in (
            "num_uavs",
            "num_nodes",
            "total_steps",
            "num_envs",
            "num_steps",
            "update_epochs",
            "num_minibatches",
            "d_model",
            "mlp_hidden",
            "mlp_layers",
            "critic_hidden",
            "torch_threads",
            "checkpoint_every",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise bad(name, "must be an integer >= 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise bad("seed", "must be an integer >= 0")
        for name in ("num_rounds", "entity_layers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise bad(name, "must be an integer >= 0")
        if self.entity_layers and self.actor != "attention":
            raise bad(
                "entity_layers", f"needs actor = 'attention' (the {self.actor!r} actor has no entity set to relate)"
            )
        if self.reward_mode == "difference" and self.joint_ratio:
            raise bad("reward_mode", "'difference' needs joint_ratio off (one ratio and one advantage per UAV)")
        if self.d_model % 2:
            raise bad("d_model", "must be even (h^a and E^agg take d/2 each)")
        if self.bounded_std and not self.log_std_min < self.log_std_max:
            raise ConfigError(
                f"TrainConfig.log_std_min must be < log_std_max, got {self.log_std_min!r} and {self.log_std_max!r}"
            )
        if self.bounded_std and not self.log_std_min < self.init_log_std < self.log_std_max:
            raise bad(
                "init_log_std", f"must lie inside (log_std_min, log_std_max) = ({self.log_std_min}, {self.log_std_max})"
            )
        for name in ("lr", "critic_lr", "adam_eps", "clip_coef", "max_grad_norm", "huber_delta"):
            if not float(getattr(self, name)) > 0:
                raise bad(name, "must be > 0")
        for name in ("gamma", "gae_lambda", "value_norm_beta"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise bad(name, "must be in [0, 1]")
        if self.ent_coef < 0 or self.vf_coef < 0:
            raise ConfigError("TrainConfig.ent_coef and vf_coef must be >= 0")
        batch = self.num_envs * self.num_steps
        if batch % self.num_minibatches:
            raise bad("num_minibatches", f"must divide num_envs * num_steps = {batch}")
        object.__setattr__(self, "batch_size", batch)
        object.__setattr__(self, "minibatch_size", batch // self.num_minibatches)
        object.__setattr__(self, "num_updates", max(1, self.total_steps // batch))
        if not self.run_name:
            name = (
                f"{self.preset}_M{self.num_uavs}_N{self.num_nodes}_{self.comm}_{self.obs}"
                f"_s{self.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
            )  # local date and time, readable
            object.__setattr__(self, "run_name", name)

    # ---------------------------------------------------------------------------------
    @property
    def decentralized(self) -> bool:
        """True when the actor runs per UAV (exportable to the flight stack)."""
        return self.actor != "joint"

    @property
    def train_seed(self) -> int:
        """Seed passed to the training env's reset (env i gets train_seed + i)."""
        return TRAIN_SEED_BASE + self.seed * 2**32

    def world_params(self, **changes: Any) -> WorldParams:
        """The training world (design defaults for everything but M, N, comm, obs and the profile)."""
        base = dict(
            num_uavs=self.num_uavs,
            num_nodes=self.num_nodes,
            comm=self.comm,
            obs=self.obs,
            obs_profile=self.obs_profile,
            message_dim=self.d_model,
            response_tau_s=self.response_tau_s,
            response_tau_max_s=self.response_tau_max_s,
        )
        base.update(changes)
        return WorldParams(**base)

    def replace(self, **changes: Any) -> TrainConfig:
        kept = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}
        kept.update(changes)
        return TrainConfig(**kept)

    def to_dict(self) -> dict[str, Any]:
        """All fields (derived ones included), JSON-able; the vehicle-response fields only when set, so
        the stored config of a point-mass run (a checkpoint, an actor file and its digest) is what it
        was before they existed (``from_dict`` fills their defaults back in)."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if not (f.name in ("response_tau_s", "response_tau_max_s") and getattr(self, f.name) == 0.0)
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Rebuild from ``to_dict`` output (older names upgraded by ``upgrade_stored``). Unknown fields
        are an error; derived fields are recomputed and must agree with the stored ones."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"a TrainConfig must be stored as a mapping, got {type(data).__name__}")
        data = upgrade_stored(data)
        init = {f.name for f in dataclasses.fields(cls) if f.init}
        derived = {f.name for f in dataclasses.fields(cls) if not f.init}
        unknown = sorted(set(data) - init - derived)
        if unknown:
            raise ConfigError(f"TrainConfig: unknown field(s) {unknown}")
        cfg = cls(**{k: v for k, v in data.items() if k in init})
        for k in derived & set(data):
            if data[k] != getattr(cfg, k):
                raise ConfigError(
                    f"TrainConfig: stored derived field {k}={data[k]!r} disagrees with {getattr(cfg, k)!r}"
                )
        return cfg


def stored_world(cfg: TrainConfig, world: Mapping[str, Any]) -> WorldParams:
    """The training world stored beside ``cfg`` (a checkpoint's or an actor file's ``world``). A world
    written before ``obs_profile`` existed ran under its config's profile; a disagreement is an error."""
    w = dict(world)
    w.setdefault("obs_profile", cfg.obs_profile)
    wp = WorldParams.from_dict(w)
    if wp.obs_profile != cfg.obs_profile:
        raise ConfigError(
            f"the stored world's obs_profile {wp.obs_profile!r} disagrees with its config's {cfg.obs_profile!r}"
        )
    return wp


#: The message for a caller that still names the field ``obs_profile`` replaced.
UAV_ENTITIES_GONE = (
    "uav_entities is replaced by obs_profile: uav_entities=false is obs_profile=paper, "
    "uav_entities=true is obs_profile=sensed (--obs-profile or --set obs_profile=...)"
)
