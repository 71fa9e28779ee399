"""The deterministic coverage of a run's intermediate checkpoints on the 50 validation episodes: is the
policy still learning when the budget ends, or has it stopped? Run from the repository root:
    python experiments/checkpoint_curve.py RUN_DIR [RUN_DIR ...] [--every 2]
It scores every ``--every``-th ``RUN_DIR/checkpoints/step_*.pt`` (one torch thread) and prints one line
per run: the list of (env steps, coverage).
"""

import argparse
from pathlib import Path

import torch

from policy.evaluate import checkpoint_policy, rollout

torch.set_num_threads(1)


def curve(run: Path, every: int, episodes: int) -> list[tuple[int, float]]:
    points = []
    for ck in sorted(run.glob("checkpoints/step_*.pt"))[every - 1 :: every]:
        policy, params = checkpoint_policy(str(ck))
        r = rollout(policy, params, episodes)
        points.append((int(ck.stem.split("_")[-1]), round(float(r["coverage"].mean()), 3)))
    return points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (each with checkpoints/step_*.pt)")
    ap.add_argument("--every", type=int, default=2, help="score every K-th checkpoint (default 2)")
    ap.add_argument("--episodes", type=int, default=50, help="validation episodes (default 50)")
    args = ap.parse_args()
    for run in args.runs:
        print(run, curve(run, max(1, args.every), args.episodes), flush=True)


if __name__ == "__main__":
    main()
