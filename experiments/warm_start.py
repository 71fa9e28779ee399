"""Write an "update 0" training checkpoint whose actor is an imitation-trained one (imitation.py), so
that `uavlink train --resume` fine-tunes it with the unchanged PPO trainer. The critic, the value
normalizer and both Adam states are fresh, exactly as a new run builds them; only the actor's weights
differ. This asks whether PPO keeps, loses or improves on what imitation found, without touching the
trainer. Run from the repository root:

    python experiments/warm_start.py runs/diag/imitation_entattn.pt runs/diag/warm/ours_entattn_bc_s1.pt \
        --seed 1 --steps 998400 --set entity_layers=1 --set lr=1e-3
    uavlink train --resume runs/diag/warm/ours_entattn_bc_s1.pt
    uavlink eval runs/diag/<run name>/checkpoints/latest.pt --out runs/diag/<run name>_eval.json

The run's name, folder and every hyperparameter come from this checkpoint's config.
"""

import argparse

import torch

from policy.checkpoint import save_checkpoint
from policy.cli import parse_sets
from policy.ppo import build_run, checkpoint_payload
from policy.presets import make_config


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("actor_state", help="a state_dict written by imitation.py")
    ap.add_argument("out", help="the checkpoint to write")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--steps", type=int, default=998_400)
    ap.add_argument("--run-name", default="")
    ap.add_argument("--out-dir", default="runs/diag")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    a = ap.parse_args()
    name = a.run_name or a.out.rsplit("/", 1)[-1].removesuffix(".pt")
    cfg = make_config("ours", seed=a.seed, total_steps=a.steps, out_dir=a.out_dir, run_name=name, **parse_sets(a.set))
    gen = torch.Generator().manual_seed(cfg.seed)
    world, actor, critic, value_norm, opt_a, opt_c = build_run(cfg, gen)
    actor.load_state_dict(torch.load(a.actor_state, weights_only=True))  # raises if it does not fit cfg
    save_checkpoint(
        a.out, checkpoint_payload(cfg, world, actor, critic, value_norm, opt_a, opt_c, gen, global_step=0, update=0)
    )
    print(f"wrote {a.out}: run {cfg.run_name} in {cfg.out_dir}, {cfg.total_steps} steps, lr {cfg.lr}")


if __name__ == "__main__":
    main()
