"""`uavlink train | eval | milp | export` (design.md#command-line).

``register(subparsers)`` is called by ``uavlink.cli``. Each handler returns
an exit code: 0 on success, 2 for a bad argument or an unusable file (with
one clear line on stderr). With ``--json`` exactly one JSON object goes to
stdout and nothing else does (progress and notes go to stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from uavlink.world.params import OBS_PROFILES

from .cli_args import int_at_least, parse_sets
from .config import PRESETS

EPISODE_SET_CHOICES = ("validation", "test")
"""``--episode-set``: the evaluation episodes (seeds 10000..), where choices are made, or the held-out
test episodes (seeds 20000..), which no choice may use (``policy.evaluate.EPISODE_SETS``)."""
EPISODE_SET_HELP = (
    "episodes to run: validation (seeds 10000.., where screens pick winners) or test (seeds 20000.., "
    "held out: report there, never choose there)"
)


def _print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, sort_keys=True, default=float) + "\n")
    sys.stdout.flush()


def _fail(msg: str) -> int:
    print(f"uavlink: error: {msg}", file=sys.stderr)
    return 2


_positive_int = int_at_least(1)
_nonneg_int = int_at_least(0)


def cmd_train(args: argparse.Namespace) -> int:
    from .checkpoint import CheckpointError
    from .config import ConfigError
    from .ppo import train
    from .presets import make_config

    overrides = dict(
        num_uavs=args.num_uavs,
        num_nodes=args.num_nodes,
        comm=args.comm,
        obs=args.obs,
        obs_profile=args.obs_profile,
        total_steps=args.steps,
        seed=args.seed,
        out_dir=args.out,
        num_envs=args.num_envs,
        num_steps=args.num_steps,
        torch_threads=args.threads,
        run_name=args.run_name,
        progress=not args.no_progress,
    )
    try:
        overrides.update(parse_sets(args.set or []))
        cfg = make_config(args.preset, **overrides)
        cfg = _whole_updates(cfg, asked=args.steps is not None)
        result = train(cfg, resume=args.resume)
    except (ConfigError, CheckpointError) as exc:
        return _fail(str(exc))
    summary = {
        "run_dir": str(result.run_dir),
        "checkpoint": str(result.checkpoint),
        "global_step": result.global_step,
        "final_rollout_coverage": result.final_coverage,
        "steps_per_s": result.steps_per_s,
        "interrupted": result.interrupted,
    }
    if result.interrupted:
        print(
            f"uavlink train: interrupted after {result.global_step} steps; saved {result.checkpoint} "
            f"(continue with: uavlink train --resume {result.checkpoint})",
            file=sys.stderr,
        )
    if args.json:
        _print_json(summary)
    elif not result.interrupted:
        print(
            f"checkpoint: {result.checkpoint}  ({result.global_step} steps, {result.steps_per_s:.0f} steps/s)",
            file=sys.stderr,
        )
    return 130 if result.interrupted else 0


def _whole_updates(cfg: Any, asked: bool) -> Any:
    """PPO runs whole updates of num_envs x num_steps env steps: round ``total_steps`` up to a multiple
    (never silently down), and say so when the user's --steps changed."""
    updates = -(-cfg.total_steps // cfg.batch_size)
    steps = updates * cfg.batch_size
    if steps == cfg.total_steps:
        return cfg
    print(
        f"uavlink train: {'--steps' if asked else 'total_steps'} {cfg.total_steps} rounded up to {steps} "
        f"({updates} whole updates of {cfg.num_envs} envs x {cfg.num_steps} steps = {cfg.batch_size})",
        file=sys.stderr,
    )
    return cfg.replace(total_steps=steps)


def cmd_eval(args: argparse.Namespace) -> int:
    if (args.checkpoint is None) == (args.reference is None):
        return _fail("eval takes a CHECKPOINT or --reference {greedy,replanner}, not both and not neither")
    if args.checkpoint is not None and not Path(args.checkpoint).is_file():
        # Said before torch is imported (seconds), in the words of policy.checkpoint.CheckpointError.
        return _fail(f"bad checkpoint {args.checkpoint}: no such file")

    import torch

    from .checkpoint import CheckpointError
    from .evaluate import EvalError, episode_seed_base, evaluate, evaluate_reference

    torch.set_num_threads(args.threads)
    cache = None if args.no_cache else Path(args.cache_dir)
    try:
        seed_base = episode_seed_base(args.episode_set)
        if args.reference:
            from uavlink.world import WorldParams

            world = WorldParams(
                **{
                    k: v
                    for k, v in dict(
                        num_uavs=args.num_uavs, num_nodes=args.num_nodes, comm=args.comm, obs=args.obs
                    ).items()
                    if v is not None
                }
            )
            out = evaluate_reference(
                args.reference,
                world,
                episodes=args.episodes,
                seed_base=seed_base,
                milp=not args.no_milp,
                cache_dir=cache,
                progress=not args.no_progress,
            )
        else:
            out = evaluate(
                args.checkpoint,
                episodes=args.episodes,
                num_uavs=args.num_uavs,
                num_nodes=args.num_nodes,
                comm=args.comm,
                obs=args.obs,
                seed_base=seed_base,
                milp=not args.no_milp,
                cache_dir=cache,
                no_messages=args.no_messages,
                progress=not args.no_progress,
            )
    except (CheckpointError, EvalError, ValueError) as exc:
        return _fail(str(exc))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    if args.json:
        _print_json(out)
    else:
        line = (
            f"{out['preset']} M={out['num_uavs']} N={out['num_nodes']} {out['comm'].upper()}+{out['obs'].upper()}: "
            f"coverage {out['coverage_mean']:.3f} +- {out['coverage_std']:.3f} over {out['episodes']} "
            f"{out['episode_set']} episodes, "
            f"overlap {out['overlap_rate']:.3f}, reward/step {out['reward_per_step']:.3f}, "
            f"comm {out['comm_bytes_per_step']:.0f} B/step"
        )
        if "milp_bound" in out:
            line += f", MILP bound {out['milp_bound']:.3f}, ratio {out['milp_ratio']:.3f}"
        print(line)
    return 0


def cmd_milp(args: argparse.Namespace) -> int:
    import torch

    from uavlink.world import WorldParams

    from .evaluate import EvalError, episode_seed_base, milp_report, planner_report

    torch.set_num_threads(args.threads)
    try:
        seed_base = episode_seed_base(args.episode_set)
        p = WorldParams(
            num_uavs=args.num_uavs,
            num_nodes=args.num_nodes,
            **({"coverage_radius_m": args.r_cov} if args.r_cov is not None else {}),
        )
        cache = None if args.no_cache else Path(args.cache_dir)
        out = milp_report(
            p,
            episodes=args.episodes,
            alpha=args.alpha,
            seed_base=seed_base,
            cache_dir=cache,
            progress=not args.no_progress,
        )
        if args.planner:
            out["planner"] = planner_report(
                p,
                out["alpha0"]["mean_coverage"],
                episodes=args.episodes,
                replan_every=args.replan_every,
                seed_base=seed_base,
                progress=not args.no_progress,
            )
    except (ValueError, EvalError) as exc:
        return _fail(str(exc))
    if args.json:
        _print_json(out)
    else:
        print(
            f"M={p.num_uavs} N={p.num_nodes} r_cov={p.coverage_radius_m} m, {out['episodes']} {args.episode_set} "
            f"episodes (seeds {seed_base}..), "
            f"snapshots every {out['snapshot_every']} steps:"
        )
        print(
            f"  MILP alpha=0          {out['alpha0']['mean_coverage']:.3f}  "
            f"({out['alpha0']['ms_per_solve']:.1f} ms/solve,"
            f" all optimal: {out['alpha0']['all_optimal']})"
        )
        print(f"  MILP alpha={out['alpha']:<10g} {out['alpha_pos']['mean_coverage']:.3f}")
        print(
            f"  greedy                {out['greedy']['mean_coverage']:.3f}  (greedy <= MILP: {out['greedy_le_milp']})"
        )
        if "planner" in out:
            pl = out["planner"]
            print(
                f"  re-planner (flown)    {pl['coverage_mean']:.3f} +- {pl['coverage_std']:.3f}, "
                f"ratio {pl['milp_ratio']:.3f}"
                f" (after 5 s: {pl['coverage_after_5s']:.3f}, ratio {pl['milp_ratio_after_5s']:.3f};"
                f" MILP every {pl['replan_every']} step(s), {pl['wall_s']:.0f} s)"
            )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from .checkpoint import CheckpointError
    from .export import ExportError, export_actor

    try:
        path = export_actor(args.checkpoint, args.out)
    except (CheckpointError, ExportError) as exc:
        return _fail(str(exc))
    print(f"wrote {path}", file=sys.stderr)
    return 0


def cmd_table(args: argparse.Namespace) -> int:
    import dataclasses

    from .table import TableError, aggregate, load_evals, markdown

    try:
        rows = aggregate(load_evals(args.eval_json))
    except TableError as exc:
        return _fail(str(exc))
    if args.json:
        _print_json({"rows": [dataclasses.asdict(r) for r in rows]})
    else:
        print(markdown(rows))
    return 0


def _hline(text: str) -> tuple[str, float]:
    label, sep, value = text.rpartition("=")
    try:
        return (label or "reference"), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LABEL=VALUE, got {text!r}") from None


def cmd_plot_curves(args: argparse.Namespace) -> int:
    from .plots import plot_curves

    try:
        path = plot_curves(
            args.csv,
            args.label,
            args.out,
            metric=args.metric,
            window=args.window,
            hlines=args.hline or (),
            title=args.title,
        )
    except (OSError, ValueError) as exc:
        return _fail(str(exc))
    print(f"wrote {path}", file=sys.stderr)
    return 0


THREADS_HELP = (
    "torch threads (default 1: on a busy 2-core machine 2 threads spin and ran 20-50x slower; "
    "`uavlink bench train` measures it here)"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    from uavlink.helpfmt import DefaultsHelpFormatter as d

    p = subparsers.add_parser(
        "train",
        help="train a policy with CTDE PPO",
        formatter_class=d,
        description="Train a policy with CTDE PPO. The run folder OUT/RUN_NAME gets "
        "config.json, progress.csv, tb/ and checkpoints/ (latest.pt, and one "
        "per checkpoint_every updates). Ctrl-C saves a checkpoint and says where.",
    )
    p.add_argument(
        "--preset",
        choices=PRESETS,
        default="ours",
        help="method: ours (dual attention + messages), mappo (MLP actor), "
        "central (one policy over the full state, joint PPO ratio), "
        "nocomm (no messages), meanpool (mean pooling instead of attention)",
    )
    p.add_argument("--num-uavs", type=_positive_int, default=5, metavar="M", help="number of UAVs")
    p.add_argument("--num-nodes", type=_positive_int, default=10, metavar="N", help="number of ground nodes")
    p.add_argument(
        "--comm",
        choices=("uc", "rc"),
        default="rc",
        help="communication graph: uc (every pair linked) or rc (SNR >= tau links only)",
    )
    p.add_argument(
        "--obs",
        choices=("fo", "po"),
        default="po",
        help="observation: fo (everything sensed) or po (only what is within the sensing radius)",
    )
    p.add_argument(
        "--obs-profile",
        choices=OBS_PROFILES,
        default=None,
        help="what a UAV observes: paper (the sensed nodes; other UAVs only through messages, the paper's "
        "implementation) or sensed (also the other UAVs within the sensing radius) (default: the preset's, "
        "paper; central: sensed)",
    )
    p.add_argument(
        "--steps",
        type=_positive_int,
        default=None,
        metavar="S",
        help="env steps, rounded up to whole updates of num_envs x num_steps (default: the preset's, 2e6)",
    )
    p.add_argument("--seed", type=_nonneg_int, default=None, metavar="K", help="run seed (default: the preset's, 1)")
    p.add_argument("--out", default="runs", metavar="DIR", help="parent folder of the run folder")
    p.add_argument(
        "--num-envs", type=_positive_int, default=None, help="parallel envs per rollout (default: the preset's, 64)"
    )
    p.add_argument(
        "--num-steps",
        type=_positive_int,
        default=None,
        help="rollout length per env per update (default: the preset's, 50)",
    )
    p.add_argument("--threads", type=_positive_int, default=None, help=THREADS_HELP)
    p.add_argument(
        "--run-name",
        default=None,
        help="run folder name (default: {preset}_M{M}_N{N}_{comm}_{obs}_s{seed}_{YYYYMMDD-HHMMSS})",
    )
    p.add_argument("--resume", default=None, metavar="CKPT", help="continue a run from its checkpoint")
    p.add_argument(
        "--set",
        action="append",
        default=None,
        metavar="FIELD=VALUE",
        help="override any TrainConfig field, e.g. --set lr=3e-4 (repeatable)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=cmd_train)

    p = subparsers.add_parser(
        "eval",
        help="evaluate a checkpoint (or a reference controller) on fixed seeds, with the MILP ratio",
        formatter_class=d,
        description="Evaluate a training checkpoint (runs/<run>/checkpoints/latest.pt, "
        "results/*.pt; not the exported actor, which `uavlink launch` flies) "
        "with the mean action on fixed seeds (10000.., or the held-out 20000.. with --episode-set test), "
        "and the MILP bound of "
        "the same episodes. M, N, comm and obs default to the training world. "
        "--reference scores the greedy heuristic or the re-planner instead, on "
        "the same episodes and bound.",
    )
    p.add_argument("checkpoint", nargs="?", default=None, help="training checkpoint (.pt written by uavlink train)")
    p.add_argument(
        "--reference",
        choices=("greedy", "replanner"),
        default=None,
        help="score a reference controller instead of a checkpoint: the greedy Lloyd heuristic or the "
        "full-information MILP re-planner (world from --num-uavs/--num-nodes/--comm/--obs, design doc "
        "defaults otherwise)",
    )
    p.add_argument(
        "--episodes",
        type=_positive_int,
        default=50,
        help="evaluation episodes (seeds base, base + 1, ... of --episode-set)",
    )
    p.add_argument("--episode-set", choices=EPISODE_SET_CHOICES, default="validation", help=EPISODE_SET_HELP)
    p.add_argument(
        "--num-uavs",
        type=_positive_int,
        default=None,
        metavar="M",
        help="M of the evaluation world (default: the training M)",
    )
    p.add_argument(
        "--num-nodes",
        type=_positive_int,
        default=None,
        metavar="N",
        help="N of the evaluation world (default: the training N)",
    )
    p.add_argument("--comm", choices=("uc", "rc"), default=None, help="uc or rc (default: the training setting)")
    p.add_argument("--obs", choices=("fo", "po"), default=None, help="fo or po (default: the training setting)")
    p.add_argument("--no-milp", action="store_true", help="skip the MILP bound")
    p.add_argument(
        "--no-messages",
        action="store_true",
        help="fly the trained actor with every link down (an eval-time ablation of communication)",
    )
    p.add_argument("--threads", type=_positive_int, default=1, help=THREADS_HELP)
    p.add_argument("--cache-dir", default="runs/cache", help="where MILP solves and re-planner rollouts are cached")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write that cache")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the JSON to FILE")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    p.set_defaults(func=cmd_eval)

    p = subparsers.add_parser("milp", help="MILP / greedy coverage bound on the evaluation episodes", formatter_class=d)
    p.add_argument("--num-uavs", type=_positive_int, required=True, metavar="M", help="number of UAVs")
    p.add_argument("--num-nodes", type=_positive_int, required=True, metavar="N", help="number of ground nodes")
    p.add_argument(
        "--episodes", type=_positive_int, default=50, help="episodes (seeds base, base + 1, ... of --episode-set)"
    )
    p.add_argument("--episode-set", choices=EPISODE_SET_CHOICES, default="validation", help=EPISODE_SET_HELP)
    p.add_argument("--alpha", type=float, default=0.01, help="relocation penalty (node weight per metre) for alpha > 0")
    p.add_argument("--r-cov", type=float, default=None, help="coverage radius in metres (default 12)")
    p.add_argument(
        "--planner",
        action="store_true",
        help="also fly the full-information MILP re-planner on the same episodes and report its ratio",
    )
    p.add_argument(
        "--replan-every", type=_positive_int, default=1, metavar="K", help="re-planner: steps between MILP solves"
    )
    p.add_argument("--threads", type=_positive_int, default=1, help=THREADS_HELP)
    p.add_argument("--cache-dir", default="runs/cache", help="where MILP solves are cached")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the MILP cache")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    p.set_defaults(func=cmd_milp)

    p = subparsers.add_parser("plot-curves", help="learning curves (PNG) from progress CSVs", formatter_class=d)
    p.add_argument("csv", nargs="+", help="progress.csv files")
    p.add_argument("--label", action="append", default=None, help="one label per CSV, in order")
    p.add_argument("--metric", default="charts/episode_coverage", help="CSV column")
    p.add_argument("--window", type=_positive_int, default=5, help="moving-average window in updates")
    p.add_argument(
        "--hline",
        action="append",
        type=_hline,
        default=None,
        metavar="LABEL=VALUE",
        help="a labelled horizontal reference line (repeatable)",
    )
    p.add_argument("--title", default="", help="figure title")
    p.add_argument("--out", required=True, metavar="PNG", help="output PNG")
    p.set_defaults(func=cmd_plot_curves)

    p = subparsers.add_parser("table", help="results table (mean +- std over training seeds) from eval JSONs")
    p.add_argument("eval_json", nargs="+", help="files written by `uavlink eval --out`")
    p.add_argument("--json", action="store_true", help="print the rows as one JSON object on stdout")
    p.set_defaults(func=cmd_table)

    p = subparsers.add_parser(
        "export",
        help="write the decentralized actor as a weights-only file (data, no code) for the flight stack",
        description="Write a training checkpoint's per-UAV actor as a weights-only file: a dict that "
        "torch.load(weights_only=True) reads (format 'uavlink-actor', version, JSON config, state_dict). "
        "uavlink launch rebuilds the network from the installed code and loads the weights; nothing in "
        "the file runs. Actor files of earlier versions (TorchScript) still fly, with a warning, since "
        "loading them runs code from the file.",
    )
    p.add_argument("checkpoint", help="training checkpoint (.pt written by uavlink train)")
    p.add_argument(
        "--out", required=True, metavar="FILE", help="the exported actor (what `uavlink launch --checkpoint` flies)"
    )
    p.set_defaults(func=cmd_export)
