"""An env episode as a GIF (and a snapshot PNG): a built-in policy (the greedy heuristic or random
forces) played in the single env, and the GIF writer that ``uavlink animate`` uses for every source.

The command itself (a training checkpoint, a flown run directory or a built-in policy) is the app
module ``uavlink.animate``; this module stays on the env floor and imports nothing of ``policy`` or
``uavlink.flight``. All drawing is ``uavlink.env.render``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

POLICIES = ("greedy", "random")


def frame_size(args: argparse.Namespace) -> tuple[int, int]:
    return int(args.width), int(round(args.width * 520 / 480))


def write_gif(path: Path, frames: list[np.ndarray], fps: float) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=max(20, round(1000.0 / fps)), loop=0, optimize=False
    )


def fail(msg: str) -> int:
    print(f"uavlink animate: {msg}", file=sys.stderr)
    return 2


def world_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    return {
        k: v
        for k, v in dict(num_uavs=args.num_uavs, num_nodes=args.num_nodes, comm=args.comm, obs=args.obs).items()
        if v is not None
    }


def animate_fresh(args: argparse.Namespace) -> int:
    """One env episode of a built-in policy (greedy heuristic or random forces)."""
    from tqdm import tqdm

    from .gym_env import DroneConnectEnv
    from .heuristics import greedy_forces, random_forces
    from .render import render_rgb_array, save_snapshot_png, snapshot_arrays

    kwargs: dict[str, Any] = dict(num_uavs=5, num_nodes=10, comm="rc", obs="po")
    kwargs.update(world_kwargs(args))
    if args.steps is not None:
        kwargs["episode_steps"] = args.steps
    try:
        env = DroneConnectEnv(**kwargs)
    except ValueError as exc:
        print(f"uavlink animate: {exc}", file=sys.stderr)
        return 2
    p = env.params
    env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    trail = [env.state.uav_pos_m[0].copy()]
    frames: list[np.ndarray] = []

    def frame(t: int, coverage: float) -> np.ndarray:
        return render_rgb_array(
            **snapshot_arrays(env.state, p),
            params=p,
            trails=np.stack(trail),
            size_px=frame_size(args),
            title=f"{p.comm.upper()}+{p.obs.upper()} M={p.num_uavs} N={p.num_nodes} "
            f"seed {args.seed}\nt={t * p.dt_s:.1f} s  coverage {coverage:.2f}",
        )

    coverage: list[float] = []
    overlap: list[float] = []
    frames.append(frame(0, 0.0))
    for t in tqdm(
        range(1, p.episode_steps + 1), desc="animate", unit="step", file=sys.stderr, disable=args.no_progress
    ):
        force = greedy_forces(env.state, p)[0] if args.policy == "greedy" else random_forces(rng, p)[0]
        _, _, _, truncated, info = env.step(force)
        trail.append(env.state.uav_pos_m[0].copy())
        coverage.append(info["coverage"])
        overlap.append(info["overlap_rate"])
        if t % args.stride == 0 or truncated:
            frames.append(frame(t, info["coverage"]))
        if truncated:
            break
    write_gif(args.out, frames, args.fps if args.fps else 1.0 / (p.dt_s * args.stride))
    if args.snapshot is not None:
        args.snapshot.parent.mkdir(parents=True, exist_ok=True)
        save_snapshot_png(
            args.snapshot,
            **snapshot_arrays(env.state, p),
            params=p,
            trails=np.stack(trail),
            title=f"{p.comm.upper()}+{p.obs.upper()} M={p.num_uavs} N={p.num_nodes} seed {args.seed}, "
            f"{args.policy} policy, mean coverage {np.mean(coverage):.3f}",
        )
    env.close()
    print(
        f"wrote {args.out} ({len(frames)} frames, {args.policy} policy): mean coverage {np.mean(coverage):.3f}, "
        f"mean overlap rate {np.mean(overlap):.3f}" + (f"; snapshot {args.snapshot}" if args.snapshot else "")
    )
    return 0
