"""Named presets: the same trainer (policy.ppo) with different TrainConfig values.

* ``ours``     the paper's dual-attention actor (entity attention + K=1 round of
               neighbour self-attention, GRU update), centralized critic; each UAV is
               trained on its difference reward (``reward_mode``), not the shared one.
* ``nocomm``   ablation: no message rounds (K = 0, h_K = h0), so no bytes are sent.
* ``meanpool`` ablation: mean pooling over the sensed nodes instead of entity attention.
* ``mappo``    Yu et al. 2022, "The Surprising Effectiveness of PPO in Cooperative
               Multi-Agent Games": a shared MLP actor over the padded local observation,
               no messages, a centralized critic, and MAPPO's hyperparameters.
* ``central``  one policy over the full state, trained as single-agent PPO on the
               joint action (one importance ratio); meant for UC+FO, where it sees
               everything. Its network is the attention actor without messages: each
               UAV's action comes from attention over every node and every other UAV,
               with the weights shared across UAVs, so it is permutation-equivariant.
               ``--set actor=joint`` is the first version's joint MLP over the
               concatenated observations (results/README.md: it stayed at 0.31).
"""

from __future__ import annotations

from typing import Any

from .config import PRESETS, UAV_ENTITIES_GONE, ConfigError, TrainConfig

# MAPPO (Yu et al. 2022). Values are the defaults of the authors' code
# (marlbenchmark/on-policy, onpolicy/config.py), which the paper's MPE
# hyperparameter tables use: lr = critic_lr = 5e-4, Adam eps 1e-5, ppo_epoch 15
# (the paper's Suggestion 3: "15 epochs for easy tasks, 10 or 5 for harder"),
# num_mini_batch 1 ("do not split data into mini-batches"), clip 0.2,
# entropy_coef 0.01, value_loss_coef 1, max_grad_norm 10, gamma 0.99,
# gae_lambda 0.95, Huber value loss with delta 10, clipped value loss,
# value normalization (ValueNorm), feature normalization (LayerNorm on the
# input), hidden 64 with layer_N 1 (two hidden ReLU layers), orthogonal init
# with gain 0.01 on the action layer, no lr decay. We take lr = critic_lr =
# 7e-4 from the repo's train_mpe_spread.sh, the script for simple_spread,
# which is a coverage task like DroneConnect, and ppo_epoch 5, the paper's
# Suggestion 3 for harder tasks (RC+PO is; 15 epochs over the whole batch
# would also take its 2e6-step run to about 45 min on this machine). The rollout
# (num_envs x num_steps = 64 x 50 = 3200 env steps per update, like MAPPO's
# MPE 128 threads x 25 steps), the action distribution and the critic are
# shared with 'ours'. MAPPO runs recurrent actors; the
# issue asks for an MLP actor, so there is no RNN here.
MAPPO_HPARAMS: dict[str, Any] = dict(
    actor="mlp",
    lr=7e-4,
    critic_lr=7e-4,
    adam_eps=1e-5,
    update_epochs=5,
    num_minibatches=1,
    clip_coef=0.2,
    ent_coef=0.01,
    vf_coef=1.0,
    max_grad_norm=10.0,
    gamma=0.99,
    gae_lambda=0.95,
    value_loss="huber",
    huber_delta=10.0,
    clip_vloss=True,
    value_norm=True,
    feature_norm=True,
    mlp_hidden=64,
    mlp_layers=2,
    head_gain=0.01,
    anneal_lr=False,
    num_rounds=0,
    # MAPPO's own init is log std 0 in its action units; ours are F_max tanh(u). The committed 2e6-step
    # run used -1.0 (the shared default at the time); MAPPO's entropy bonus 0.01 grows it anyway.
    init_log_std=-1.0,
)

PRESET_VALUES: dict[str, dict[str, Any]] = {
    # lr 2e-3: under the paper's observation profile (the default), 1e6-step runs of the lr found 2e-3
    # best (0.598 on 2 seeds against 0.569 at 5e-3, one seed; experiments/paper_profile/README.md).
    # 5e-3 won results/sweeps/ours_screen.toml (lr x epochs, 1e6 steps, 2 seeds) with the other UAVs
    # sensed (obs_profile='sensed'), and the committed ours runs used it. The critic keeps 2e-3.
    # Difference rewards (each UAV trains on what it adds to the team reward) beat the team reward at
    # 2e6 steps on 3 seeds (the confirm in results/sweeps/ours_difference_confirm/, tabled in
    # docs/results/policy.md); --set reward_mode=team is the paper's shared reward.
    "ours": dict(
        actor="attention", entity_agg="attention", num_rounds=1, update_fn="gru", lr=2e-3, reward_mode="difference"
    ),
    "nocomm": dict(actor="attention", entity_agg="attention", num_rounds=0),
    "meanpool": dict(actor="attention", entity_agg="mean", num_rounds=1, update_fn="gru"),
    "mappo": MAPPO_HPARAMS,
    # The attention network, not a joint MLP: a joint MLP over the 5 concatenated observations reached
    # 0.314 at 2e6 steps (UC+FO, below the greedy heuristic's 0.611), this one 0.587 at 1e6 (seed 1;
    # results/README.md). mlp_* are kept for --set actor=joint. obs_profile 'sensed': the centralized
    # baseline is the full-information one, so each UAV's attention sees every other UAV (all of them
    # under FO) as well as the nodes; under 'paper' it would see no UAV at all, having no messages.
    "central": dict(
        actor="attention",
        entity_agg="attention",
        num_rounds=0,
        joint_ratio=True,
        mlp_hidden=256,
        mlp_layers=2,
        obs_profile="sensed",
    ),
}
assert set(PRESET_VALUES) == set(PRESETS)


def make_config(preset: str, **overrides: Any) -> TrainConfig:
    """TrainConfig for ``preset``, with ``overrides`` (any TrainConfig field) applied last."""
    if preset not in PRESET_VALUES:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {PRESETS}")
    if "uav_entities" in overrides:
        raise ConfigError(UAV_ENTITIES_GONE)
    values = dict(PRESET_VALUES[preset])
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return TrainConfig(preset=preset, **values)
    except TypeError as exc:  # an unknown field name
        raise ConfigError(str(exc)) from None
