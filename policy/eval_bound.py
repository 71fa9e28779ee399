"""The MILP bound over the node snapshots of evaluation episodes (cached under ``runs/cache``) and the
eval JSON report built from a rollout's arrays and that bound (design.md#milp-reference)."""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.world import WorldParams

DEFAULT_CACHE = Path("runs") / "cache"


def _cache_key(p: WorldParams, episodes: int, seed_base: int, snapshot_every: int, kind: str, alpha: float) -> str:
    world = p.to_dict()
    for k in ("comm", "obs", "obs_profile", "channel", "sensing_radius_m", "message_dim", "lambda_cov", "lambda_dist"):
        world.pop(k, None)  # these do not change the node snapshots or the bound
    for k in ("response_tau_s", "response_tau_max_s", "response_accel_max_m_s2", "reference_resync_m_s"):
        world.pop(k, None)  # nor does the UAVs' response (a bound places the UAVs freely)
    blob = json.dumps(
        {
            "world": world,
            "episodes": episodes,
            "seed_base": seed_base,
            "every": snapshot_every,
            "kind": kind,
            "alpha": alpha,
            "v": 1,
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def snapshot_bound(
    snapshots: np.ndarray,
    p: WorldParams,
    *,
    kind: str = "milp",
    alpha: float = 0.0,
    uav_xy0: np.ndarray | None = None,
    cache_dir: Path | None = DEFAULT_CACHE,
    cache_tag: tuple | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Mean optimal (kind='milp') or greedy coverage over node snapshots [E, S, N, 2], optionally cached.

    ``cache_tag`` = (episodes, seed_base, snapshot_every) names the snapshots for the cache key.
    ``progress`` shows a tqdm bar of the MILP solves on stderr (a cached bound needs none)."""
    from . import milp as milp_mod

    path = None
    if cache_dir is not None and cache_tag is not None:
        path = Path(cache_dir) / f"{kind}_{_cache_key(p, *cache_tag, kind, alpha)}.json"
        if path.is_file():
            try:
                data = json.loads(path.read_text())
                data["per_snapshot"] = np.asarray(data["per_snapshot"])
                if data["per_snapshot"].shape == snapshots.shape[:2]:
                    data["cached"] = True
                    return data
            except (ValueError, KeyError):
                pass  # a broken cache entry is recomputed
    t0 = time.perf_counter()
    if kind == "milp":
        from tqdm import tqdm

        with tqdm(
            total=int(np.prod(snapshots.shape[:2])),
            desc=f"MILP bound (alpha={alpha:g})",
            unit="solve",
            file=sys.stderr,
            disable=not progress,
            dynamic_ncols=True,
            leave=False,
        ) as bar:
            res = milp_mod.coverage_bound_over_snapshots(
                snapshots,
                p.num_uavs,
                p.coverage_radius_m,
                area_m=p.area_m,
                alpha=alpha,
                uav_xy0=uav_xy0,
                progress=lambda done, _total: bar.update(done - bar.n),
            )
        per, all_opt = np.asarray(res.per_snapshot), bool(res.all_optimal)
    elif kind == "greedy":
        flat = snapshots.reshape(-1, *snapshots.shape[2:])
        per = np.array(
            [milp_mod.greedy_max_coverage(s, p.num_uavs, p.coverage_radius_m, area_m=p.area_m).coverage for s in flat]
        ).reshape(snapshots.shape[:2])
        all_opt = False
    else:
        raise ValueError(f"kind must be 'milp' or 'greedy', got {kind!r}")
    elapsed = time.perf_counter() - t0
    out = {
        "mean_coverage": float(per.mean()),
        "per_snapshot": per,
        "all_optimal": all_opt,
        "num_solves": int(per.size),
        "ms_per_solve": 1000.0 * elapsed / max(per.size, 1),
        "cached": False,
    }
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({**out, "per_snapshot": per.tolist()}))
    return out


def episode_set_of(seed_base: int) -> str:
    """The name of the episode set that starts at ``seed_base`` (``policy.evaluate.EPISODE_SETS``), or
    'custom' for any other first seed."""
    from .evaluate import EPISODE_SETS

    return next((name for name, base in EPISODE_SETS.items() if base == seed_base), "custom")


def eval_report(
    preset: str,
    trained: dict[str, Any],
    r: dict[str, Any],
    world: WorldParams,
    episodes: int,
    seed_base: int,
    snapshot_every: int,
    rollout_s: float,
    milp: bool,
    cache_dir: Path | None,
    progress: bool = False,
) -> dict[str, Any]:
    """The eval JSON of a rollout (``rollout``'s arrays; ``snapshots`` are needed for the bound)."""
    ep_cov = r["coverage"].mean(1)
    out: dict[str, Any] = {
        "preset": preset,
        "trained": trained,
        "num_uavs": world.num_uavs,
        "num_nodes": world.num_nodes,
        "comm": world.comm,
        "obs": world.obs,
        "obs_profile": world.obs_profile,
        "episodes": episodes,
        "episode_set": episode_set_of(seed_base),
        "seed_base": seed_base,
        "seeds": [seed_base, seed_base + episodes - 1],
        "coverage_mean": float(ep_cov.mean()),
        "coverage_std": float(ep_cov.std()),
        "coverage_last_5s_mean": float(r["coverage"][:, -int(round(5.0 / world.dt_s)) :].mean()),
        "overlap_rate": float(r["overlap"].mean()),
        "reward_per_step": float(r["reward"].mean()),
        "episode_return": float(r["reward"].sum(1).mean()),
        "no_messages": False,
        "comm_bytes_per_step": 0.0,
        "mean_degree": float(r["edges"].mean() / world.num_uavs) if "edges" in r else 0.0,
        # how far a message travels: a link much shorter than r_s tells little that sensing does not
        "mean_link_m": float(r["link_m"].sum() / max(r["edges"].sum(), 1.0)) if "link_m" in r else 0.0,
        "rollout_s": round(rollout_s, 3),
    }
    if milp:
        b = snapshot_bound(
            r["snapshots"],
            world,
            cache_dir=cache_dir,
            cache_tag=(episodes, seed_base, snapshot_every),
            progress=progress,
        )
        idx = np.arange(snapshot_every - 1, world.episode_steps, snapshot_every)
        out.update(
            {
                "milp_bound": b["mean_coverage"],
                "milp_ratio": out["coverage_mean"] / max(b["mean_coverage"], 1e-12),
                "milp_ratio_at_snapshots": float(r["coverage"][:, idx].mean() / max(b["mean_coverage"], 1e-12)),
                "milp_all_optimal": b["all_optimal"],
                "milp_snapshots": b["num_solves"],
                "milp_snapshot_every": snapshot_every,
                "milp_cached": b["cached"],
            }
        )
    return out
