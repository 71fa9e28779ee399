"""Does the deterministic action (F_max tanh(mu), what eval and flight use) lose coverage against the
Gaussian that training sampled? The committed checkpoint on the 50 evaluation episodes, with the mean
action and with sampled actions at 0.5x and 1x the trained std. Run from the repository root:
    python experiments/sampled_actions.py [CHECKPOINT]
"""

import sys

import torch

from policy.evaluate import checkpoint_policy, rollout

torch.set_num_threads(1)


def main() -> None:
    pol, p = checkpoint_policy(sys.argv[1] if len(sys.argv) > 1 else "results/ours_team_5x10_rc_po.pt")
    actor = pol.actor
    g = torch.Generator().manual_seed(0)

    def sampled(scale: float):
        def policy(obs):
            mu = actor.forward_pre(obs)
            u = mu + scale * actor.action_log_std().exp() * torch.randn(mu.shape, generator=g)
            return p.max_force_n * torch.tanh(u)

        return policy

    for name, policy in (("mean action", pol), ("sampled, std x0.5", sampled(0.5)), ("sampled, std x1", sampled(1.0))):
        r = rollout(policy, p, 50)
        print(f"{name:18s} coverage {r['coverage'].mean():.3f} overlap {r['overlap'].mean():.3f}")


if __name__ == "__main__":
    with torch.no_grad():
        main()
