"""The trainer's fast parts compute the method's reference math: same values, same gradients, same losses.

Each fast part keeps its literal form beside it (``NeighbourRound.forward_team_reference``, and the
critic's ``SetCritic.forward_reference``); a training run with the literal forms swapped in must log the
same losses, update by update, as the default one.
"""

import csv

import pytest
import torch

from policy.actor import NeighbourRound, edge_features, squash_force
from policy.critic import SetCritic
from policy.ppo import train
from policy.presets import make_config

TWO_UPDATES = dict(
    total_steps=2 * 16 * 25, num_envs=16, num_steps=25, num_minibatches=4, torch_threads=1, progress=False, seed=3
)
LOSSES = (
    "losses/policy",
    "losses/value",
    "losses/entropy",
    "losses/approx_kl",
    "losses/actor_grad_norm",
    "losses/critic_grad_norm",
    "charts/coverage",
)


def _grads(out: torch.Tensor, params: list) -> list:
    return torch.autograd.grad(
        (out * torch.linspace(-1, 1, out.numel(), dtype=out.dtype).view(out.shape)).sum(), params
    )


@pytest.mark.parametrize("edge", [True, False])
def test_sparse_neighbour_round_equals_the_dense_one(edge):
    g = torch.Generator().manual_seed(0)
    rnd = NeighbourRound(16, "gru", g, edge=edge).double()
    h = torch.randn(40, 5, 16, dtype=torch.double, generator=g, requires_grad=True)
    mask = (torch.rand(40, 5, 5, generator=g) < 0.3) | torch.eye(5, dtype=torch.bool)
    mask[0] = torch.eye(5, dtype=torch.bool)  # a team with no links at all
    pos = torch.rand(40, 5, 2, dtype=torch.double, generator=g) * 100
    e = edge_features(pos.unsqueeze(-3) - pos.unsqueeze(-2), 1 / 30)  # as forward_pre builds it: e_ii = 0
    fast, ref = rnd.forward_team(h, mask, e), rnd.forward_team_reference(h, mask, e)
    torch.testing.assert_close(fast, ref, rtol=0, atol=1e-12)
    params = [h] + list(rnd.parameters())
    for a, b in zip(_grads(fast, params), _grads(ref, params)):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-11)


def test_force_squash_is_in_the_box_and_its_clamp_changes_no_value():
    mu = torch.cat([torch.linspace(-30, 30, 10001), torch.tensor([float("inf"), -float("inf")])])
    for f_max in (5.0, 3.3, 0.7):
        out = squash_force(mu, f_max)
        assert torch.equal(out, torch.tanh(mu) * f_max)
        assert float(out.abs().max()) <= f_max


def _losses(run_dir) -> list[dict]:
    with open(run_dir / "progress.csv", newline="") as f:
        return [{k: float(r[k]) for k in LOSSES} for r in csv.DictReader(f)]


def test_first_updates_log_the_reference_losses(tmp_path, monkeypatch):
    fast = train(make_config("ours", out_dir=str(tmp_path), run_name="fast", **TWO_UPDATES))
    with monkeypatch.context() as m:
        m.setattr(NeighbourRound, "forward_team", NeighbourRound.forward_team_reference)
        m.setattr(SetCritic, "forward", SetCritic.forward_reference)
        ref = train(make_config("ours", out_dir=str(tmp_path), run_name="ref", **TWO_UPDATES))
    a, b = _losses(fast.run_dir), _losses(ref.run_dir)
    assert len(a) == len(b) == 2
    for row_a, row_b in zip(a, b):
        for k in LOSSES:
            assert row_a[k] == pytest.approx(row_b[k], rel=1e-4, abs=1e-6), k


def test_profile_train_accounts_for_the_whole_run():
    from policy.profile_train import profile_train

    out = profile_train(3200)  # one update of preset ours
    assert out["steps"] == 3200 and out["env_steps_per_s"] > 0
    parts = {k: v for k, v in out.items() if k.startswith(("rollout/", "update/"))}
    for k in (
        "rollout/env: world step",
        "rollout/env: observation",
        "rollout/actor forward",
        "rollout/critic forward",
        "update/actor forward",
        "update/critic forward",
        "update/backward",
        "update/optimizer step",
    ):
        assert parts[k] > 0, k
    assert sum(parts.values()) == pytest.approx(out["rollout_s"] + out["update_s"], abs=0.02)
    assert torch.Tensor.backward.__module__.startswith("torch")  # the timers are gone afterwards
