"""Can the `ours` actor network represent a controller that beats the greedy heuristic?

The learned policy plateaus at the greedy heuristic's coverage (0.620 against 0.624), while a 20-line
controller with exactly the actor's information (`disk_sensed_only`, lead 1 s, in
greedy_information.py) reaches 0.691. This script separates the two possible causes: the network
(cannot represent that controller) or the learning (PPO does not find it). It trains the `ours` actor
(the preset's architecture, untouched) by supervised imitation of that controller with DAgger (Ross
et al. 2011): roll out, label every visited state with the expert's force, aggregate, refit; the
rollouts follow the expert with probability beta (1 -> 0 over the iterations), else the student.
Then it scores the student's deterministic action on the 50 evaluation episodes of `uavlink eval`.

Run from the repository root (about 20 min on one core; 2.2x that with --set entity_layers=1):
    python experiments/imitation.py [--iters 10] [--set entity_layers=1]
With --iters 1 it is plain behaviour cloning on the expert's own states, and prints the training and
held-out errors every 500 steps (the capacity test):
    python experiments/imitation.py --iters 1 --envs 256 --grad-steps 4000 [--out runs/diag/imitation_actor.pt]
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from greedy_information import disk_sensed_only

from policy.actor import build_actor
from policy.evaluate import numpy_state, rollout
from policy.presets import make_config
from uavlink.env.vector_env import DroneConnectVectorEnv
from uavlink.world import WorldParams

torch.set_num_threads(1)
KEYS = ("self", "nodes", "node_mask", "uavs", "uav_mask", "comm_mask", "pos")


def expert(env, p):
    return torch.as_tensor(disk_sensed_only(numpy_state(env.state), p, lead_s=1.0))


def collect_expert(p, envs: int, seed: int) -> dict:
    """States visited by the expert over one episode of ``envs`` envs, with its labels."""
    env = DroneConnectVectorEnv(envs, params=p)
    obs, _ = env.reset(seed=seed)
    out: dict[str, list] = {k: [] for k in KEYS + ("label",)}
    for _ in range(p.episode_steps):
        label = expert(env, p)
        for k in KEYS:
            out[k].append(obs[k].clone())
        out["label"].append(label)
        obs, *_ = env.step(label)
    env.close()
    return {k: torch.cat(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--grad-steps", type=int, default=400, help="minibatch steps (512 samples) per iteration")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="runs/diag/imitation_actor.pt")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a TrainConfig override of the actor, e.g. entity_layers=1 or actor=mlp",
    )
    a = ap.parse_args()
    p = WorldParams(num_uavs=5, num_nodes=10, comm="rc", obs="po")
    from policy.cli import parse_sets

    cfg = make_config("ours", seed=a.seed, **parse_sets(a.set))
    print(f"actor {cfg.actor}, entity_layers {cfg.entity_layers}, obs_profile {cfg.obs_profile}", flush=True)
    gen = torch.Generator().manual_seed(a.seed)
    actor = build_actor(cfg, p.max_force_n, gen, sensing_radius_m=p.sensing_radius_m)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    env = DroneConnectVectorEnv(a.envs, params=p)
    data: dict[str, list] = {k: [] for k in KEYS + ("label",)}
    held = collect_expert(p, 16, seed=3_000_000)  # held-out states, visited by the expert

    def mse(batch) -> float:
        with torch.no_grad():
            return ((actor({k: batch[k] for k in KEYS}) - batch["label"]) / p.max_force_n).pow(2).mean().item()

    t0 = time.time()
    for it in range(a.iters):
        beta = max(0.0, 1.0 - it / max(1, a.iters // 2))  # expert-led for the first half, then the student
        obs, _ = env.reset(seed=2_000_000 + it * a.envs)
        with torch.no_grad():
            for _ in range(p.episode_steps):
                label = expert(env, p)
                for k in KEYS:
                    data[k].append(obs[k].clone())
                data["label"].append(label)
                act = actor(obs)
                pick = torch.rand(a.envs, 1, 1, generator=gen) < beta
                obs, *_ = env.step(torch.where(pick, label, act))
        ds = {k: torch.cat(v) for k, v in data.items()}
        n = ds["label"].shape[0]
        losses = []
        for _ in range(a.grad_steps):
            idx = torch.randint(0, n, (512,), generator=gen)
            pred = actor({k: ds[k][idx] for k in KEYS})
            loss = ((pred - ds["label"][idx]) / p.max_force_n).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            if a.iters == 1 and len(losses) % 500 == 0:
                print(
                    f"  step {len(losses)} train mse {np.mean(losses[-50:]):.4f} held-out {mse(held):.4f}", flush=True
                )
        r = rollout(lambda o: actor(o), p, 50)
        print(
            f"iter {it + 1}/{a.iters} beta {beta:.2f} samples {n} mse {np.mean(losses[-50:]):.4f} held-out {mse(held):.4f} "
            f"eval coverage {r['coverage'].mean():.3f} overlap {r['overlap'].mean():.3f} "
            f"({time.time() - t0:.0f} s)",
            flush=True,
        )
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    torch.save(actor.state_dict(), a.out)
    ref = rollout(None, p, 50, state_policy=lambda st: disk_sensed_only(st, p, lead_s=1.0))
    print(
        f"expert (disk, sensed only, lead 1 s): coverage {ref['coverage'].mean():.3f} "
        f"overlap {ref['overlap'].mean():.3f}"
    )


if __name__ == "__main__":
    main()
