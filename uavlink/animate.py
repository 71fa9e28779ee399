"""``uavlink animate [CHECKPOINT | RUN_DIR]``: a GIF (and a snapshot PNG) of a trained policy in the env,
of a flown run from its traces, or of a built-in policy.

An app: the checkpoint's actions come only from ``policy.evaluate.checkpoint_policy`` (the one
obs-to-actor call), a run is read by ``uavlink.flight.runs.playback``, a built-in policy is played by
``uavlink.env.animate``; all drawing is ``uavlink.env.render``. Heavy modules are imported by the
handler that needs them, so ``uavlink animate --help`` and its one-line errors answer at once.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.env.animate import POLICIES, animate_fresh
from uavlink.env.animate import fail as _fail
from uavlink.env.animate import frame_size as _size
from uavlink.env.animate import world_kwargs as _world_kwargs
from uavlink.env.animate import write_gif as _write_gif


def register(sub: Any) -> None:
    """Add the ``animate`` subcommand to the ``uavlink`` CLI subparsers."""
    parser = sub.add_parser(
        "animate",
        help="a GIF of a trained checkpoint in the env, of a flown run (RUN_DIR), or of a built-in policy",
        description=(
            "Write an animated GIF with trails, coverage discs, node coverage and links shaded by SNR. "
            "SOURCE picks what is played: a training checkpoint (uavlink train's latest.pt, "
            "results/ours_5x10_rc_po.pt) plays its deterministic policy for one env episode; a run "
            "directory (uavlink launch --out DIR) plays the flight from its traces (positions from "
            "world.jsonl, links from the messages delivered in deliveries.jsonl); no SOURCE plays a "
            "built-in policy: 'greedy' (default) steers each UAV to the centroid of the sensed nodes nearest "
            "to it (a Lloyd-style heuristic), 'random' draws uniform forces. An env episode is "
            "scenario_key(seed, 0), the same as gymnasium's reset(seed=SEED)."
        ),
    )
    parser.add_argument(
        "source",
        nargs="?",
        default=None,
        metavar="CHECKPOINT | RUN_DIR",
        help="a training checkpoint or a flight's run directory (default: a built-in policy)",
    )
    parser.add_argument(
        "--num-uavs", type=int, default=None, help="M (default 5, or the checkpoint's training M); not for a RUN_DIR"
    )
    parser.add_argument(
        "--num-nodes", type=int, default=None, help="N (default 10, or the checkpoint's training N); not for a RUN_DIR"
    )
    parser.add_argument(
        "--comm", choices=("uc", "rc"), default=None, help="communication setting (default rc, or the checkpoint's)"
    )
    parser.add_argument(
        "--obs", choices=("fo", "po"), default=None, help="observation setting (default po, or the checkpoint's)"
    )
    parser.add_argument("--seed", type=int, default=0, help="scenario seed of an env episode (default 0)")
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="episode length in steps of 0.1 s (default: the env's 200, or the whole run)",
    )
    parser.add_argument(
        "--policy", choices=POLICIES, default="greedy", help="built-in policy when no SOURCE is given (default greedy)"
    )
    parser.add_argument("--stride", type=int, default=2, help="draw every STRIDE-th step (default 2)")
    parser.add_argument("--fps", type=float, default=None, help="GIF frame rate (default: real time)")
    parser.add_argument("--width", type=int, default=480, help="frame width in pixels (default 480)")
    parser.add_argument("--out", type=Path, required=True, help="output GIF path (.gif)")
    parser.add_argument(
        "--snapshot", type=Path, default=None, help="also write the last frame, with the full trails, as a PNG"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.set_defaults(func=run_animate)


def run_animate(args: argparse.Namespace) -> int:
    if args.out.suffix.lower() != ".gif":
        return _fail(f"--out must end in .gif, got {args.out}")
    if args.stride < 1:
        return _fail(f"--stride must be >= 1, got {args.stride}")
    if args.width < 160:
        return _fail(f"--width must be >= 160 pixels, got {args.width}")
    if args.source is not None:
        src = Path(args.source)
        if src.is_dir():
            return animate_run(args)
        if src.is_file():
            return animate_checkpoint(args)
        return _fail(f"{src}: no such checkpoint file or run directory")
    return animate_fresh(args)


def animate_checkpoint(args: argparse.Namespace) -> int:
    """One env episode of a training checkpoint's deterministic policy (policy.evaluate.checkpoint_policy)."""
    import torch
    from tqdm import tqdm

    from policy.checkpoint import CheckpointError
    from policy.evaluate import checkpoint_policy
    from uavlink.env.render import render_rgb_array, save_snapshot_png, snapshot_arrays
    from uavlink.env.vector_env import DroneConnectVectorEnv

    try:
        policy, world = checkpoint_policy(args.source)
        changes = _world_kwargs(args)
        if args.steps is not None:
            changes["episode_steps"] = args.steps
        p = world.replace(**changes)
    except (CheckpointError, ValueError) as exc:
        return _fail(str(exc))
    torch.set_num_threads(1)
    # One step more than is played, so the env never autoresets inside the loop: after the last
    # played step env.state is still this episode's (the snapshot and the last frame draw it).
    env = DroneConnectVectorEnv(1, params=p.replace(episode_steps=p.episode_steps + 1))
    obs, _ = env.reset(seed=args.seed)
    name = Path(args.source).name
    trail = [env.state.uav_pos_m[0].clone()]
    coverage: list[float] = []

    def frame(t: int, cov: float) -> np.ndarray:
        return render_rgb_array(
            **snapshot_arrays(env.state, p),
            params=p,
            trails=torch.stack(trail),
            size_px=_size(args),
            title=f"{name}: {p.comm.upper()}+{p.obs.upper()} M={p.num_uavs} N={p.num_nodes} "
            f"seed {args.seed}\nt={t * p.dt_s:.1f} s  coverage {cov:.2f}",
        )

    frames = [frame(0, 0.0)]
    with torch.no_grad():
        for t in tqdm(
            range(1, p.episode_steps + 1), desc="animate", unit="step", file=sys.stderr, disable=args.no_progress
        ):
            obs, _, _, truncated, info = env.step(policy(obs))
            coverage.append(float(info["coverage"][0]))
            trail.append(env.state.uav_pos_m[0].clone())
            if t % args.stride == 0:
                frames.append(frame(t, coverage[-1]))
    _write_gif(args.out, frames, args.fps or 1.0 / (p.dt_s * args.stride))
    if args.snapshot is not None:
        args.snapshot.parent.mkdir(parents=True, exist_ok=True)
        save_snapshot_png(
            args.snapshot,
            **snapshot_arrays(env.state, p),
            params=p,
            trails=torch.stack(trail),
            title=f"{name}, seed {args.seed}, mean coverage {np.mean(coverage):.3f}",
        )
    env.close()
    print(
        f"wrote {args.out} ({len(frames)} frames, checkpoint {args.source}): mean coverage "
        f"{np.mean(coverage):.3f} over {len(coverage)} steps"
    )
    return 0


def run_coverage(run_dir: Path, scenes: list[Any]) -> float:
    """The run's mean coverage: the one figure its ``summary.json`` reports (the host's score of every
    mission step, 1..T), so the animation and the summary never disagree. A run without a summary
    (interrupted before it was written) falls back to the mean over the scenes of steps >= 1."""
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        return float(summary["coverage_mean"])
    except (OSError, ValueError, KeyError, TypeError):
        return float(np.mean([s.coverage for s in scenes if s.step >= 1] or [0.0]))


def animate_run(args: argparse.Namespace) -> int:
    """A flown run from its traces (uavlink.flight.runs.playback)."""
    from tqdm import tqdm

    from uavlink.env.render import render_rgb_array, save_snapshot_png
    from uavlink.flight.runs.playback import PlaybackError, load_playback

    if _world_kwargs(args):
        return _fail("--num-uavs/--num-nodes/--comm/--obs do not apply to a run directory (its mission.toml sets them)")
    try:
        run = load_playback(args.source)
    except PlaybackError as exc:
        return _fail(str(exc))
    p, scenes = run.params, run.scenes
    if args.steps is not None:
        scenes = scenes[: args.steps + 1]
    fails = {(f.get("step"), f.get("uav")): f.get("mode") for f in run.failsafes}
    frames = []
    failed: dict[int, str] = {}
    trails = np.stack([s.uav_xy for s in scenes])
    for k, sc in enumerate(tqdm(scenes, desc="animate", unit="step", file=sys.stderr, disable=args.no_progress)):
        for i in range(p.num_uavs):
            if (sc.step, i) in fails:
                failed[i] = str(fails[(sc.step, i)]).replace("AUTO.", "")
        if k % args.stride and k != len(scenes) - 1:
            continue
        note = ("\nfailsafe: " + ", ".join(f"UAV {i} {m}" for i, m in sorted(failed.items()))) if failed else ""
        frames.append(
            render_rgb_array(
                sc.uav_xy,
                sc.node_xy,
                sc.covered,
                sc.snr_db,
                sc.adjacency,
                p,
                trails=trails[: k + 1],
                size_px=_size(args),
                title=f"{run.mission.name} flight\nstep {sc.step}/{scenes[-1].step}, coverage {sc.coverage:.2f}{note}",
            )
        )
    _write_gif(args.out, frames, args.fps or 1.0 / (p.dt_s * args.stride))
    mean = run_coverage(Path(args.source), scenes)
    if args.snapshot is not None:
        last = scenes[-1]
        args.snapshot.parent.mkdir(parents=True, exist_ok=True)
        save_snapshot_png(
            args.snapshot,
            last.uav_xy,
            last.node_xy,
            last.covered,
            last.snr_db,
            last.adjacency,
            p,
            trails=trails,
            title=f"{run.mission.name}: last step {last.step}, coverage "
            f"{last.coverage:.2f} (mean over the run {mean:.3f})",
        )
    print(
        f"wrote {args.out} ({len(frames)} frames, run {args.source}, {len(scenes)} steps): mean coverage "
        f"{mean:.3f}, links = messages delivered"
    )
    return 0
