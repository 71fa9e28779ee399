"""The RL pieces of the trainer in isolation: GAE with same-step autoreset, value targets under value
normalization, the action distributions, and the critic's folded pair layer."""

import pytest
import torch

from policy.critic import SetCritic
from policy.ppo import ValueNorm, action_logp, compute_gae, gaussian_entropy, sample_action, value_targets


def brute_force_gae(rewards, values, dones, next_value, gamma, lam):
    """Sum of discounted TD errors up to the end of each episode (the GAE definition), env by env."""
    T, B = rewards.shape
    out = torch.zeros(T, B)
    for b in range(B):
        for t in range(T):
            acc, w = 0.0, 1.0
            for k in range(t, T):
                nxt = next_value[b] if k == T - 1 else values[k + 1, b]
                delta = rewards[k, b] + gamma * nxt * (1 - dones[k, b]) - values[k, b]
                acc += w * delta
                if dones[k, b]:
                    break
                w *= gamma * lam
            out[t, b] = acc
    return out


def test_gae_matches_brute_force_with_episode_ends_inside_the_rollout():
    g = torch.Generator().manual_seed(0)
    T, B = 12, 3
    rewards, values = torch.randn(T, B, generator=g), torch.randn(T, B, generator=g)
    dones = torch.zeros(T, B)
    for t, b in ((4, 0), (11, 1), (0, 2), (7, 2)):
        dones[t, b] = 1
    nv = torch.randn(B, generator=g)
    got = compute_gae(rewards, values, dones, nv, 0.97, 0.9)
    assert torch.allclose(got, brute_force_gae(rewards, values, dones, nv, 0.97, 0.9), atol=1e-5)


def test_gae_truncation_bootstrap_is_the_only_link_across_an_autoreset():
    """With SAME_STEP autoreset values[t+1] belongs to the next episode: it must not leak into step t."""
    T, B = 4, 1
    rewards = torch.tensor([[1.0], [1.0], [1.0 + 0.9 * 5.0], [1.0]])  # step 2 truncated, V(final) = 5
    values = torch.zeros(T, B)
    values[3] = 100.0  # the next episode's first state
    dones = torch.tensor([[0.0], [0.0], [1.0], [0.0]])
    adv = compute_gae(rewards, values, dones, torch.zeros(B), 0.9, 1.0)
    assert adv[2, 0] == pytest.approx(5.5)  # r + gamma V(final), not V=100
    assert adv[0, 0] == pytest.approx(1 + 0.9 + 0.81 * 5.5)
    assert adv[3, 0] == pytest.approx(1.0 - 100.0)


def test_value_targets_put_old_predictions_on_the_new_scale():
    vn = ValueNorm(0.9)
    vn.update(torch.randn(1000) * 2 + 1)  # previous scale
    old_values = torch.linspace(-3, 8, 50)  # denormalized V(s_t) from the rollout
    returns = old_values + 20.0  # returns shifted far away
    vn.update(returns)
    tgt, vold = value_targets(vn, returns, old_values)
    assert torch.allclose(vn.denormalize(vold), old_values, atol=1e-4)
    assert torch.allclose(vn.denormalize(tgt), returns, atol=1e-4)
    tgt0, vold0 = value_targets(None, returns, old_values)
    assert torch.equal(tgt0, returns) and torch.equal(vold0, old_values)


@pytest.mark.parametrize("squash", [True, False])
def test_action_distributions(squash):
    f_max = 5.0
    g = torch.Generator().manual_seed(1)
    mu = torch.randn(4000, 3, 2, generator=g) * 2
    log_std = torch.tensor([-0.3, 0.2])
    sample, force = sample_action(mu, log_std, log_std.exp(), f_max, squash, g)
    lp = action_logp(sample, mu, log_std, f_max, squash)
    assert lp.shape == (4000, 3)
    if squash:
        assert force.abs().max() <= f_max and torch.allclose(force, f_max * torch.tanh(sample))
        ref = torch.distributions.Normal(mu, log_std.exp()).log_prob(sample).sum(-1)
        ent = torch.distributions.Normal(0.0, log_std.exp()).entropy().sum()
    else:
        assert torch.equal(force, sample)  # the env clips
        mean_n = f_max * torch.tanh(mu)
        ref = torch.distributions.Normal(mean_n, f_max * log_std.exp()).log_prob(sample).sum(-1)
        ent = torch.distributions.Normal(0.0, f_max * log_std.exp()).entropy().sum()
        z = (sample - mean_n) / (f_max * log_std.exp())
        assert z.mean().abs() < 0.05 and (z.std() - 1).abs() < 0.05
    assert torch.allclose(lp, ref, atol=1e-4)
    assert float(gaussian_entropy(log_std, f_max, squash)) == pytest.approx(float(ent), abs=1e-5)


def test_critic_folded_pair_layer_equals_the_literal_one():
    c = SetCritic(16, 50.0 / 12.0, torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(2)
    for m, n in ((5, 10), (1, 1), (3, 7)):
        u, x = torch.rand(6, m, 4, generator=g) * 2 - 1, torch.rand(6, n, 4, generator=g) * 2 - 1
        assert torch.allclose(c(u, x), c.forward_reference(u, x), atol=1e-4)


def test_per_agent_critic_values_permute_with_the_uavs():
    c = SetCritic(16, 50.0 / 12.0, torch.Generator().manual_seed(0), per_agent=True).double()
    g = torch.Generator().manual_seed(3)
    u = torch.rand(4, 5, 4, generator=g, dtype=torch.float64) * 2 - 1
    x = torch.rand(4, 9, 4, generator=g, dtype=torch.float64) * 2 - 1
    v = c(u, x)
    assert v.shape == (4, 5)
    perm = torch.tensor([3, 0, 4, 1, 2])
    assert torch.allclose(c(u[:, perm], x), v[:, perm], atol=1e-10)
    assert torch.allclose(c(u, x[:, torch.randperm(9, generator=g)]), v, atol=1e-10)
    assert torch.allclose(c.forward_reference(u, x), v, atol=1e-10)
    assert not torch.allclose(v[:, 0], v[:, 1])  # each UAV gets its own value


def test_stagger_episodes_spreads_the_phases():
    from policy.ppo import stagger_episodes
    from uavlink.env.vector_env import DroneConnectVectorEnv

    env = DroneConnectVectorEnv(32, num_uavs=2, num_nodes=3)
    env.reset(seed=0)
    g = torch.Generator().manual_seed(0)
    obs = stagger_episodes(env, env.params.episode_steps, g)
    phase = torch.randint(0, env.params.episode_steps, (32,), generator=torch.Generator().manual_seed(0))
    steps = torch.as_tensor(env._steps_host)
    assert torch.equal(steps, phase)  # env i is phase_i steps into an episode
    assert len(set(steps.tolist())) > 16  # spread, not synchronized
    assert obs["self"].shape == (32, 2, 4)
    # every phase, 0 and L - 1 included, once per L on average (phase 0 once landed on L - 1)
    env = DroneConnectVectorEnv(400, num_uavs=2, num_nodes=3, episode_steps=4)
    env.reset(seed=0)
    obs = stagger_episodes(env, 4, torch.Generator().manual_seed(1))
    phase = torch.randint(0, 4, (400,), generator=torch.Generator().manual_seed(1))
    steps = torch.as_tensor(env._steps_host)
    assert torch.equal(steps, phase) and set(steps.tolist()) == {0, 1, 2, 3}
    assert torch.equal(torch.as_tensor(env.state.step), steps)
    one = DroneConnectVectorEnv(8, num_uavs=2, num_nodes=3, episode_steps=1)
    one.reset(seed=0)
    assert stagger_episodes(one, 1, torch.Generator().manual_seed(1))["self"].shape == (8, 2, 4)
