"""How much of one UAV's one-step credit reaches PPO through the centralized critic?

For states of a trained run (the envs staggered as in training), flip the sign of one UAV's
exploration noise at step 0 and fly both branches on the same future noise (common random numbers).
Half the return difference is the true effect of that single action. Averaged over several future
draws it is the expected effect, the thing an advantage should estimate. The critic's k-step
estimate of the same effect is (sum_{j<k} gamma^j dr_j + gamma^k dV(s_k)) / 2 on those branches.
The table gives its spread and its correlation with the expected effect, measured on held-out draws.
A value near 0 at small k means the critic does not see what one action changes, and GAE's
short-horizon terms carry no credit for it.

    python experiments/critic_credit.py [CHECKPOINT] [--agent 3] [--envs 512] [--draws 8]

Takes about 2 min on one shared core. A diagnostic: it changes nothing in training.
"""

import argparse

import torch

from policy.checkpoint import load_checkpoint
from policy.config import TrainConfig
from policy.ppo import build_run, stagger_episodes
from uavlink.env.vector_env import DroneConnectVectorEnv
from uavlink.world import core


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint", nargs="?", default="results/ours_team_5x10_rc_po.pt")
    ap.add_argument("--agent", type=int, default=3, help="the UAV whose step-0 noise is flipped")
    ap.add_argument("--envs", type=int, default=512)
    ap.add_argument("--draws", type=int, default=8, help="future noise draws (even; half estimate, half truth)")
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--seed", type=int, default=3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    data = load_checkpoint(a.checkpoint)
    cfg = TrainConfig.from_dict(data["config"]).replace(num_envs=a.envs, num_steps=1, progress=False)
    if cfg.reward_mode != "team":
        raise SystemExit(
            f"{a.checkpoint}: its critic values each UAV's {cfg.reward_mode} reward; this script "
            "measures a team-reward critic (results/ours_team_5x10_rc_po.pt)"
        )
    gen = torch.Generator().manual_seed(a.seed)
    p, actor, critic, vn, _, _ = build_run(cfg, gen)
    actor.load_state_dict(data["actor"])
    critic.load_state_dict(data["critic"])
    vn.load_state_dict(data["value_norm"])
    B, M, H = a.envs, p.num_uavs, a.horizon
    envs = DroneConnectVectorEnv(B, params=p)
    envs.reset(seed=cfg.train_seed)
    stagger_episodes(envs, p.episode_steps, gen)
    s0 = envs.state
    std = actor.action_log_std().detach().exp()
    ks = [k for k in (1, 5, 10, 20, 50) if k < H] + [H]

    def value(st):
        return vn.denormalize(critic(*core.global_state(st, p)))

    def branch(noise, flip):
        """k-step returns sum_{j<k} gamma^j r_j + gamma^k V(s_k) for every k in ks: [len(ks), B]."""
        st, ret, out = s0, torch.zeros(B), []
        with torch.no_grad():
            for t in range(H):
                eps = noise[t].clone()
                if t == 0 and flip:
                    eps[:, a.agent] = -eps[:, a.agent]
                mu = actor.forward_pre(core.observe(st, p).as_dict())
                st, stats, _ = core.step(st, torch.tanh(mu + std * eps) * p.max_force_n, p)
                ret = ret + cfg.gamma**t * stats.reward
                if t + 1 in ks:
                    out.append(ret + cfg.gamma ** (t + 1) * value(st))
        return torch.stack(out)

    z0 = torch.randn(B, M, 2, generator=gen)  # the step-0 noise, the same in every draw
    diffs = []
    for _ in range(a.draws):
        noise = torch.randn(H, B, M, 2, generator=gen)
        noise[0] = z0
        diffs.append((branch(noise, False) - branch(noise, True)) / 2)
    D = torch.stack(diffs)  # [draws, len(ks), B]
    half = a.draws // 2
    truth = D[half:, -1].mean(0)  # held-out draws, longest horizon: the expected effect
    rel = torch.corrcoef(torch.stack([D[:half, -1].mean(0), truth]))[0, 1].item()
    print(
        f"{a.checkpoint}, UAV {a.agent}, {B} states: expected effect of one action on the return, "
        f"std {truth.std():.3f} (split-half reliability {rel:.2f})"
    )
    print("| critic estimate | std | corr with the held-out expected effect |")
    print("|---|---|---|")
    for j, k in enumerate(ks):
        est = D[:half, j].mean(0)
        c = torch.corrcoef(torch.stack([est, truth]))[0, 1].item()
        label = f"{k}-step (Monte Carlo to {H}, the reliability)" if k == H else f"{k}-step"
        print(f"| {label} | {est.std():.3f} | {c:.2f} |")


if __name__ == "__main__":
    main()
