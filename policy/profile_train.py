"""Where a training run's time goes, by phase: ``python -m policy.profile_train [STEPS] [PRESET]``.

Runs ``policy.ppo.train`` (preset ours by default, 5x10 RC+PO, one torch thread, STEPS env steps,
default 9600 = 3 updates) with the functions it calls wrapped in timers: the env's world step,
observation, difference rewards and global state; the actor's and critic's forward (in the
rollout, under inference mode, and in the update); ``Tensor.backward``; gradient clipping and the
Adam steps. The remainders of the trainer's own ``time/rollout_s`` and ``time/update_s`` are the
Python around them (sampling, storage, losses, minibatch indexing). The warm-up that staggers the
episodes is not counted. Prints one JSON object of seconds per phase.

The wrappers patch classes and modules of this process only; nothing is changed on disk except the
run folder, which goes in a temporary directory.
"""

from __future__ import annotations

import collections
import csv
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch


def _timed(fn: Callable, label: Callable[[], str | None], totals: dict[str, float]) -> Callable:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        name = label()
        if name is None:
            return fn(*args, **kwargs)
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            totals[name] += time.perf_counter() - t0

    return wrapper


def profile_train(steps: int = 9600, preset: str = "ours") -> dict[str, float]:
    import policy.actor as actor_mod
    import policy.critic as critic_mod
    import policy.ppo as ppo
    import uavlink.env.vector_env as ve
    from policy.presets import make_config

    totals: dict[str, float] = collections.defaultdict(float)
    counting = [True]

    def fixed(name: str) -> Callable[[], str | None]:
        return lambda: name if counting[0] else None

    def phase(part: str) -> Callable[[], str | None]:
        return lambda: (
            (f"rollout/{part}" if torch.is_inference_mode_enabled() else f"update/{part}") if counting[0] else None
        )

    saved = [
        (ve, "world_step"),
        (ve, "observe"),
        (ve.world_metrics, "difference_rewards"),
        (ve, "global_state"),
        (actor_mod.DualAttentionActor, "forward_pre"),
        (critic_mod.SetCritic, "forward"),
        (torch.Tensor, "backward"),
        (torch.nn.utils, "clip_grad_norm_"),
        (torch.optim.Adam, "step"),
        (ppo, "stagger_episodes"),
    ]
    originals = [(o, n, getattr(o, n)) for o, n in saved]
    stagger = ppo.stagger_episodes

    def quiet_stagger(*args: Any, **kwargs: Any) -> Any:
        counting[0] = False
        try:
            return stagger(*args, **kwargs)
        finally:
            counting[0] = True

    try:
        ve.world_step = _timed(ve.world_step, fixed("rollout/env: world step"), totals)
        ve.observe = _timed(ve.observe, fixed("rollout/env: observation"), totals)
        ve.world_metrics.difference_rewards = _timed(
            ve.world_metrics.difference_rewards, fixed("rollout/env: difference rewards, global state"), totals
        )
        ve.global_state = _timed(ve.global_state, fixed("rollout/env: difference rewards, global state"), totals)
        actor_mod.DualAttentionActor.forward_pre = _timed(
            actor_mod.DualAttentionActor.forward_pre, phase("actor forward"), totals
        )
        critic_mod.SetCritic.forward = _timed(critic_mod.SetCritic.forward, phase("critic forward"), totals)
        torch.Tensor.backward = _timed(torch.Tensor.backward, fixed("update/backward"), totals)
        torch.nn.utils.clip_grad_norm_ = _timed(torch.nn.utils.clip_grad_norm_, fixed("update/grad clip"), totals)
        torch.optim.Adam.step = _timed(torch.optim.Adam.step, fixed("update/optimizer step"), totals)
        ppo.stagger_episodes = quiet_stagger
        with tempfile.TemporaryDirectory(prefix="uavlink-profile-") as tmp:
            cfg = make_config(
                preset, total_steps=steps, progress=False, out_dir=tmp, run_name="profile", torch_threads=1
            )
            t0 = time.perf_counter()
            res = ppo.train(cfg)
            wall = time.perf_counter() - t0
            with open(Path(tmp) / "profile" / "progress.csv", newline="") as f:
                rows = list(csv.DictReader(f))
    finally:
        for o, n, fn in originals:
            setattr(o, n, fn)
    return _phase_summary(rows, res, wall, totals)


def _phase_summary(rows: list[dict[str, str]], res: Any, wall: float, totals: dict[str, float]) -> dict[str, float]:
    """The printed JSON: the run's totals, each timed phase and the untimed remainders of each part."""
    roll = sum(float(r["time/rollout_s"]) for r in rows)
    upd = sum(float(r["time/update_s"]) for r in rows)
    out = {
        "steps": float(res.global_step),
        "env_steps_per_s": res.steps_per_s,
        "wall_s": wall,
        "rollout_s": roll,
        "update_s": upd,
    }
    out.update({k: round(v, 3) for k, v in sorted(totals.items())})
    out["rollout/sampling, storage, Python"] = round(
        roll - sum(v for k, v in totals.items() if k.startswith("rollout/")), 3
    )
    out["update/losses, indexing, Python"] = round(
        upd - sum(v for k, v in totals.items() if k.startswith("update/")), 3
    )
    out["setup, warm-up, logging, checkpoints"] = round(wall - roll - upd, 3)
    return out


def main(argv: list[str]) -> int:
    try:
        steps = int(argv[0]) if argv else 9600
        preset = argv[1] if len(argv) > 1 else "ours"
    except ValueError:
        print(f"usage: python -m policy.profile_train [STEPS] [PRESET]; got {argv}", file=sys.stderr)
        return 2
    if steps < 1:
        print("STEPS must be >= 1", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    print(json.dumps(profile_train(steps, preset), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
