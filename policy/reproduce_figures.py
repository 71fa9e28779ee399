"""`uavlink reproduce`'s studies beyond the table: the zero-shot team sizes, the coverage per timestep
(the paper's coverage figure, FO+UC) and the snapshots of the division of RC coverage tasks.

Each takes the checkpoints of the learned rows it needs (``{row name: [checkpoint, ...]}``), writes its
JSON and figure into the out dir, and returns the JSON's content. A study whose actors were not
trained (rows not selected, or failed) is skipped with a note, never faked. All drawing of a scene is
``uavlink.env.render.plot_snapshot``.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .evaluate import TEST_SEED_BASE, checkpoint_policy, evaluate, evaluate_reference, rollout

#: The zero-shot actors: the ours row of the paper's hardest setting, RC+PO, at both trained sizes.
ZERO_SHOT_ROWS = ("ours_5x10_rc_po", "ours_3x6_rc_po")
#: The sizes of the paper's two figures.
FIGURE_SIZES = ((3, 6), (3, 10), (4, 8), (5, 10))
#: (trained rows, the world the figure shows): FO+UC for the coverage figure, RC+PO for the snapshots.
#: A size with no row of its own is flown zero-shot by the 5x10 actor.
COVERAGE_ROWS = {(3, 6): "ours_3x6_uc_fo", (5, 10): "ours_5x10_uc_fo"}
COVERAGE_FALLBACK = "ours_5x10_uc_fo"
SNAPSHOT_ROWS = {(3, 6): "ours_3x6_rc_po", (5, 10): "ours_5x10_rc_po"}
SNAPSHOT_FALLBACK = "ours_5x10_rc_po"


def _note(msg: str) -> None:
    print(f"uavlink reproduce: {msg}", file=sys.stderr)


def _figure(w: float, h: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def zero_shot_sizes(ms: Sequence[int]) -> list[tuple[int, int]]:
    """M = each of ``ms`` with N = 2M, then with N = 10 (the sizes both series hold once)."""
    out = [(m, 2 * m) for m in ms] + [(m, 10) for m in ms]
    return list(dict.fromkeys(out))


def zero_shot(
    ckpts: Mapping[str, Sequence[str]],
    trained_here: Mapping[tuple[int, int], float],
    ms: Sequence[int],
    episodes: int,
    out_dir: Path,
    progress: bool = True,
) -> dict[str, Any] | None:
    """Each zero-shot actor's seeds at every size, beside the greedy heuristic and the re-planner of
    the same world and episodes, and the coverage of the row trained at that size where there is one
    (``trained_here``, keyed (M, N), for the actor's comm/obs) -> zero_shot.json, zero_shot.png."""
    from tqdm import tqdm

    actors = [r for r in ZERO_SHOT_ROWS if ckpts.get(r)]
    if not actors:
        _note(f"zero-shot study skipped: none of {ZERO_SHOT_ROWS} was trained")
        return None
    sizes = zero_shot_sizes(ms)
    refs: dict[tuple, dict[str, float]] = {}
    rows = []
    bar = tqdm(total=len(actors) * len(sizes), desc="zero-shot", unit="size", file=sys.stderr, disable=not progress)
    for name in actors:
        _, train_world = checkpoint_policy(ckpts[name][0])
        for m, n in sizes:
            world = train_world.replace(num_uavs=m, num_nodes=n)
            covs = [
                evaluate(c, episodes=episodes, num_uavs=m, num_nodes=n, seed_base=TEST_SEED_BASE, milp=False)[
                    "coverage_mean"
                ]
                for c in ckpts[name]
            ]
            key = (m, n, world.comm, world.obs)
            if key not in refs:
                refs[key] = {
                    ref: evaluate_reference(ref, world, episodes=episodes, seed_base=TEST_SEED_BASE, milp=False)[
                        "coverage_mean"
                    ]
                    for ref in ("greedy", "replanner")
                }
            rows.append(
                {
                    "train": name,
                    "train_size": [train_world.num_uavs, train_world.num_nodes],
                    "num_uavs": m,
                    "num_nodes": n,
                    "comm": world.comm,
                    "obs": world.obs,
                    "coverage": covs,
                    "coverage_mean": float(np.mean(covs)),
                    **refs[key],
                    "trained_here": trained_here.get((m, n)),
                }
            )
            bar.update(1)
    bar.close()
    out = {"episodes": episodes, "seed_base": TEST_SEED_BASE, "episode_set": "test", "rows": rows}
    (out_dir / "zero_shot.json").write_text(json.dumps(out, indent=2) + "\n")
    _plot_zero_shot(out, out_dir / "zero_shot.png")
    return out


def _plot_zero_shot(data: Mapping[str, Any], path: Path) -> None:
    rows = data["rows"]
    fig = _figure(10.0, 4.0)
    for k, (title, pick) in enumerate(
        (("N = 2M", lambda r: r["num_nodes"] == 2 * r["num_uavs"]), ("N = 10", lambda r: r["num_nodes"] == 10))
    ):
        ax = fig.add_subplot(1, 2, k + 1)
        for i, name in enumerate(dict.fromkeys(r["train"] for r in rows)):
            mine = sorted((r for r in rows if r["train"] == name and pick(r)), key=lambda r: r["num_uavs"])
            ms = [r["num_uavs"] for r in mine]
            ax.plot(ms, [r["coverage_mean"] for r in mine], "o-", color=f"C{i}", label=f"{name} (zero-shot)")
            here = [(r["num_uavs"], r["trained_here"]) for r in mine if r["trained_here"] is not None]
            if here:
                ax.plot(*zip(*here), "*", ms=12, color=f"C{i}", label=f"trained at that size ({name[5:]})")
        ref = sorted({(r["num_uavs"], r["greedy"], r["replanner"]) for r in rows if pick(r)})
        if ref:
            ax.plot([x[0] for x in ref], [x[1] for x in ref], "s--", color="gray", label="greedy heuristic")
            ax.plot([x[0] for x in ref], [x[2] for x in ref], "^--", color="black", label="re-planner (full info)")
        ax.set_xlabel("M (UAVs)")
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.set_ylabel("coverage (test episodes)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def _actor_for(size: tuple[int, int], own: Mapping[tuple[int, int], str], fallback: str) -> tuple[str, bool]:
    """(the row whose actor shows ``size``, whether that is zero-shot)."""
    return (own[size], False) if size in own else (fallback, True)


def coverage_per_step(
    ckpts: Mapping[str, Sequence[str]], episodes: int, out_dir: Path, progress: bool = True
) -> dict[str, Any] | None:
    """The paper's coverage figure: mean coverage per timestep at each of FIGURE_SIZES under FO+UC, over
    the seeds of the row that flies it and ``episodes`` test episodes -> coverage_per_step.{json,png}."""
    curves, missing = [], []
    for size in FIGURE_SIZES:
        row, zs = _actor_for(size, COVERAGE_ROWS, COVERAGE_FALLBACK)
        if not ckpts.get(row):
            missing.append(f"M={size[0]}, N={size[1]} ({row} was not trained)")
            continue
        per_seed = []
        for c in ckpts[row]:
            policy, world = checkpoint_policy(c)
            w = world.replace(num_uavs=size[0], num_nodes=size[1])
            per_seed.append(rollout(policy, w, episodes, TEST_SEED_BASE, progress=progress)["coverage"].mean(0))
        curve = np.mean(per_seed, axis=0)
        curves.append(
            {
                "num_uavs": size[0],
                "num_nodes": size[1],
                "actor": row,
                "zero_shot": zs,
                "coverage_mean": float(curve.mean()),
                "dt_s": w.dt_s,
                "coverage_per_step": [round(float(x), 5) for x in curve],
            }
        )
    if missing:
        _note("coverage figure: left out " + "; ".join(missing))
    if not curves:
        return None
    out = {"episodes": episodes, "seed_base": TEST_SEED_BASE, "comm": "uc", "obs": "fo", "curves": curves}
    (out_dir / "coverage_per_step.json").write_text(json.dumps(out, indent=2) + "\n")
    fig = _figure(6.4, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    for c in curves:
        label = f"M={c['num_uavs']}, N={c['num_nodes']}" + (f" ({c['actor']}, zero-shot)" if c["zero_shot"] else "")
        ax.plot(np.arange(1, len(c["coverage_per_step"]) + 1) * c["dt_s"], c["coverage_per_step"], label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("coverage (mean over seeds and test episodes)")
    ax.set_title("Average coverage per timestep, FO+UC")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(out_dir / "coverage_per_step.png")
    return out


def _episode_end(policy: Any, world: Any) -> tuple[dict[str, np.ndarray], np.ndarray, float]:
    """(plot_snapshot arrays at the last step, UAV trails [T+1, M, 2], mean coverage) of test episode 0."""
    import torch

    from uavlink.env.render import snapshot_arrays
    from uavlink.env.vector_env import DroneConnectVectorEnv

    # one step more than is played, so the env never autoresets and its state is the last step's
    env = DroneConnectVectorEnv(1, params=world.replace(episode_steps=world.episode_steps + 1))
    obs, _ = env.reset(seed=TEST_SEED_BASE)
    trail, cov = [env.state.uav_pos_m[0].clone()], []
    with torch.inference_mode():
        for _ in range(world.episode_steps):
            obs, _, _, _, info = env.step(policy(obs))
            trail.append(env.state.uav_pos_m[0].clone())
            cov.append(float(info["coverage"][0]))
    arrays = snapshot_arrays(env.state, world)
    env.close()
    return arrays, torch.stack(trail).numpy(), float(np.mean(cov))


def snapshots(ckpts: Mapping[str, Sequence[str]], out_dir: Path) -> dict[str, Any] | None:
    """The paper's snapshot figure (division of RC coverage tasks): the last step of test episode 0 at
    each of FIGURE_SIZES under RC+PO, with trajectories and links -> snapshots.{json,png}."""
    from uavlink.env.render import plot_snapshot

    panels = [(s, *_actor_for(s, SNAPSHOT_ROWS, SNAPSHOT_FALLBACK)) for s in FIGURE_SIZES]
    panels = [p for p in panels if ckpts.get(p[1])]
    if not panels:
        _note(f"snapshot figure skipped: none of {sorted(set(SNAPSHOT_ROWS.values()))} was trained")
        return None
    fig = _figure(11.0, 11.5)
    shown = []
    for k, (size, row, zs) in enumerate(panels):
        policy, world = checkpoint_policy(ckpts[row][0])
        w = world.replace(num_uavs=size[0], num_nodes=size[1])
        arrays, trail, cov = _episode_end(policy, w)
        ax = fig.add_subplot(2, 2, k + 1)
        title = (
            f"M={size[0]}, N={size[1]}: {row} seed {policy.config.seed}"
            + (" (zero-shot)" if zs else "")
            + f", coverage {cov:.2f}"
        )
        plot_snapshot(ax, **arrays, params=w, trails=trail, title=title, legend=k == len(panels) - 1)
        shown.append({"num_uavs": size[0], "num_nodes": size[1], "actor": row, "zero_shot": zs, "coverage_mean": cov})
    fig.tight_layout()
    fig.savefig(out_dir / "snapshots.png")
    out = {"seed": TEST_SEED_BASE, "comm": "rc", "obs": "po", "panels": shown}
    (out_dir / "snapshots.json").write_text(json.dumps(out, indent=2) + "\n")
    return out
