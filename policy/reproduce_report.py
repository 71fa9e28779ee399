"""`uavlink reproduce`'s table: ``table.json`` from the eval JSONs beside it, and ``table.md`` from
``table.json`` alone.

Both are pure functions of their inputs: ``table_row`` aggregates a row's eval JSONs (already read),
``table_markdown`` renders a table.json dict. Nothing here trains, evaluates or reads a path other
than the ones a row lists, so a test can recompute the table from the files it names.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .table import _mean_std as mean_std

#: Row labels in table.md, as the paper names its methods.
LABELS = {
    "ours": "Ours",
    "nocomm": "No comm.",
    "meanpool": "No entity attn. (mean pool)",
    "mappo": "MAPPO",
    "central": "Centralized RL",
    "milp": "Static MILP ref. (alpha = 0)",
    "greedy": "Greedy heuristic (reference)",
    "replanner": "Full-information re-planner (reference)",
}
NOT_RUN = "The paper's table has not been run yet: `uavlink reproduce` writes results/paper/table.json."


def table_row(
    *,
    name: str,
    method: str,
    profile: str | None,
    variant: str | None,
    world: Mapping[str, Any],
    evals: Sequence[Mapping[str, Any]],
    eval_paths: Sequence[str],
    checkpoints: Sequence[str],
    paper: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """One table.json row from a row's eval JSONs (one per training seed; one for a reference).

    ``coverage`` lists each eval's ``coverage_mean``; mean and std are over them (the population std,
    as `uavlink table`), std None for a row of one eval (a reference controller has no seeds)."""
    if not evals or len(evals) != len(eval_paths):
        raise ValueError(f"row {name}: {len(evals)} evals for {len(eval_paths)} paths")
    cov = [float(e["coverage_mean"]) for e in evals]
    m, s = mean_std(cov)
    ratios = [e.get("milp_ratio") for e in evals]
    seeds = [int(e["trained"]["seed"]) for e in evals if not e["trained"].get("reference")]
    return {
        "name": name,
        "method": method,
        "variant": variant,
        "profile": profile,
        "num_uavs": int(world["num_uavs"]),
        "num_nodes": int(world["num_nodes"]),
        "comm": world.get("comm"),
        "obs": world.get("obs"),
        "seeds": seeds,
        "global_step": int(evals[0]["trained"]["global_step"]),
        "coverage": cov,
        "coverage_mean": m,
        "coverage_std": s if len(cov) > 1 else None,
        "overlap_mean": mean_std([float(e["overlap_rate"]) for e in evals])[0],
        "ratio_mean": mean_std([float(r) for r in ratios])[0] if None not in ratios else None,
        "milp_bound": float(evals[0]["milp_bound"]) if "milp_bound" in evals[0] else None,
        "bytes_per_step": mean_std([float(e.get("comm_bytes_per_step", 0.0)) for e in evals])[0],
        "paper": dict(paper) if paper else None,
        "evals": list(eval_paths),
        "checkpoints": list(checkpoints),
    }


def milp_row(name: str, report: Mapping[str, Any], eval_path: str, paper: Mapping[str, Any] | None) -> dict[str, Any]:
    """The static MILP reference row from a `uavlink milp --json` report: the alpha = 0 bound on the
    node snapshots of the evaluation episodes (the ratio's denominator), and the relocation-penalised
    optimum beside it."""
    bound = float(report["alpha0"]["mean_coverage"])
    return {
        "name": name,
        "method": "milp",
        "variant": None,
        "profile": None,
        "num_uavs": int(report["num_uavs"]),
        "num_nodes": int(report["num_nodes"]),
        "comm": None,
        "obs": None,
        "seeds": [],
        "global_step": 0,
        "coverage": [bound],
        "coverage_mean": bound,
        "coverage_std": None,
        "overlap_mean": None,
        "ratio_mean": 1.0,
        "milp_bound": bound,
        "alpha_pos_coverage": float(report["alpha_pos"]["mean_coverage"]),
        "alpha": float(report["alpha"]),
        "bytes_per_step": None,
        "paper": dict(paper) if paper else None,
        "evals": [eval_path],
        "checkpoints": [],
    }


def read_evals(out_dir: Path, paths: Sequence[str]) -> list[dict[str, Any]]:
    """The JSON files a row lists, relative to the out dir."""
    return [json.loads((Path(out_dir) / p).read_text()) for p in paths]


def recompute_row(out_dir: Path, row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` rebuilt from the files it names (what the tests compare table.json with)."""
    data = read_evals(out_dir, row["evals"])
    if row["method"] == "milp":
        return milp_row(row["name"], data[0], row["evals"][0], row["paper"])
    world = {k: row[k] for k in ("num_uavs", "num_nodes", "comm", "obs")}
    keep = {k: row[k] for k in ("name", "method", "profile", "variant", "paper", "checkpoints")}
    return table_row(**keep, world=world, evals=data, eval_paths=row["evals"])


# ------------------------------------------------------------------------------ table.md
def _cell(x: float | None, std: float | None = None) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.3f}" + (f" ± {std:.3f}" if std is not None else "")


def _paper_cell(p: Mapping[str, Any] | None) -> str:
    if not p:
        return "-"
    return f"{p['mean']:.2f}" + (f" ± {p['std']:.2f}" if p.get("std") is not None else "")


def _setting(r: Mapping[str, Any]) -> tuple[str, str]:
    return (str(r["comm"]).upper() if r["comm"] else "-", str(r["obs"]).upper() if r["obs"] else "-")


def _refs_of(rows: Sequence[Mapping[str, Any]], r: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """The reference rows of r's world: the re-planner of its (M, N), greedy of its (M, N, obs)."""
    out = {}
    for x in rows:
        same = (x["num_uavs"], x["num_nodes"]) == (r["num_uavs"], r["num_nodes"])
        if same and (x["method"] == "replanner" or x["method"] == "greedy" and x["obs"] == r["obs"]):
            out[x["method"]] = x
    return out


def table_markdown(table: Mapping[str, Any]) -> str:
    """table.md: the learned and MILP rows with the paper's value beside each and the reference
    controllers of the same world, then the reference rows themselves. A function of table.json only."""
    rows = table["rows"]
    head = (
        f"{table['episodes']} {table['episode_set']} episodes (seeds {table['seed_base']}.."
        f"{table['seed_base'] + table['episodes'] - 1}), {table['steps']:,} env steps per training run"
        + (" (--quick: a toy budget; these numbers say nothing about the method)" if table["quick"] else "")
        + ". Coverage: mean ± std over training seeds of each run's mean coverage; ratio: coverage / the "
        "MILP bound on the same episodes; greedy and re-planner: the reference controllers on the same world "
        "and episodes."
    )
    not_run = table.get("not_run") or []
    if not_run:
        head += (
            f" This run has {len(not_run)} of the committed rows fewer; not run: {', '.join(not_run)} "
            "(`uavlink reproduce` with no --rows runs them all)."
        )
    lines = [
        head,
        "",
        "| method | variant | profile | M | N | comm | obs | seeds | coverage | paper | ratio to MILP | overlap "
        "| bytes/step | greedy | re-planner |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["method"] in ("greedy", "replanner"):
            continue
        comm, obs = _setting(r)
        ref = _refs_of(rows, r) if r["method"] != "milp" else {}
        lines.append(
            f"| {LABELS[r['method']]} | {r['variant'] or '-'} | {r['profile'] or '-'} | {r['num_uavs']} | "
            f"{r['num_nodes']} | {comm} | {obs} | {','.join(map(str, r['seeds'])) or '-'} | "
            f"{_cell(r['coverage_mean'], r['coverage_std'])} | {_paper_cell(r['paper'])} | "
            f"{_cell(r['ratio_mean'])} | {_cell(r['overlap_mean'])} | "
            f"{'-' if r['bytes_per_step'] is None else format(r['bytes_per_step'], '.0f')} | "
            f"{_cell(ref['greedy']['coverage_mean']) if 'greedy' in ref else '-'} | "
            f"{_cell(ref['replanner']['coverage_mean']) if 'replanner' in ref else '-'} |"
        )
    lines += [
        "",
        "Reference controllers (no training; one evaluation each). The re-planner reads the true state, so "
        "it is one row per (M, N); greedy reads the sensed nodes (PO or FO) and sends no message:",
        "",
    ]
    lines += [
        "| method | M | N | comm | obs | coverage | ratio to MILP | overlap |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["method"] in ("greedy", "replanner"):
            comm, obs = _setting(r)
            lines.append(
                f"| {LABELS[r['method']]} | {r['num_uavs']} | {r['num_nodes']} | {comm} | {obs} | "
                f"{_cell(r['coverage_mean'])} | {_cell(r['ratio_mean'])} | {_cell(r['overlap_mean'])} |"
            )
    return "\n".join(lines) + "\n"


def readme_block(path: Path) -> str:
    """The README's generated block: table.md of ``path`` (a table.json), or that it has not been run."""
    if not Path(path).is_file():
        return NOT_RUN + "\n"
    return table_markdown(json.loads(Path(path).read_text()))
