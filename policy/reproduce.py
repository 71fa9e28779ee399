"""`uavlink reproduce`: the paper's table, its zero-shot claim and its two figures, from committed
row files (``policy.reproduce_rows``), into one folder (default ``results/paper/``)::

    OUT/table.json                 every row: method, profile, world, per-seed coverage, mean, std,
                                   overlap, ratio to the MILP bound, bytes/step, the paper's value
    OUT/table.md                   generated from table.json only (policy.reproduce_report)
    OUT/rows/ROW/TRIAL.pt          each training run's checkpoint without optimizer state
                                   (what `uavlink eval` takes)
    OUT/rows/ROW/TRIAL_eval.json   its evaluation on the test episodes, which table.json is made from
    OUT/rows/greedy_WORLD/, replanner_WORLD/, milp_MxN/   the reference rows' JSON
    OUT/zero_shot.json, zero_shot.png          the zero-shot team sizes
    OUT/coverage_per_step.{json,png}           the paper's coverage figure (FO+UC)
    OUT/snapshots.{json,png}                   the paper's snapshot figure (RC coverage tasks)
    OUT/work/ROW/                  the training runs themselves (full checkpoints, progress CSVs)

Every learned row is scored on the test episodes (``policy.evaluate.TEST_SEED_BASE``), never on the
validation episodes the screens chose their settings on. Training reuses ``policy.sweep.run_trials``:
on Ray when it is installed (``--address`` for a cluster), in this process otherwise, and a run that
was stopped continues from its checkpoint; a finished one is not run again.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .reproduce_rows import (
    FULL,
    QUICK,
    SWEEPS_DIR,
    Budget,
    ReproduceError,
    RowSpec,
    budgeted,
    load_rows,
    paper_value,
    profile_of,
    select,
    world_name,
)

DEFAULT_OUT = Path("results/paper")
QUICK_OUT = Path("runs/reproduce-quick")


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=float) + "\n")
    tmp.replace(path)


def slim_checkpoint(src: Path, dst: Path) -> Path:
    """``src`` without the optimizer and generator state (what resuming needs, not what scoring does):
    a checkpoint `uavlink eval` and `uavlink export` take, about a third of the size."""
    from .checkpoint import load_checkpoint, save_checkpoint

    data = load_checkpoint(src)
    keep = {k: v for k, v in data.items() if k not in ("optim_actor", "optim_critic", "generator", "format", "version")}
    return save_checkpoint(dst, keep)


# ------------------------------------------------------------------------------ learned rows
def train_rows(rows: Sequence[RowSpec], budget: Budget, out: Path, args: argparse.Namespace) -> dict[str, list]:
    """Train (or resume) and evaluate every trial of ``rows`` -> {row name: [(trial, its root, its result)]}."""
    from .evaluate import TEST_SEED_BASE
    from .sweep import SweepError, run_trials

    jobs, owner = [], []
    for row in rows:
        spec = budgeted(row, budget, out / "work")
        for t in spec.trials():
            jobs.append((t, str(spec.root)))
            owner.append(row.name)
    try:
        results = run_trials(
            jobs,
            episodes=budget.episodes,
            engine=args.engine,
            address=args.address,
            max_concurrent=args.max_concurrent,
            force=args.force,
            progress=not args.no_progress,
            seed_base=TEST_SEED_BASE,
            desc=f"reproduce: train + eval ({len(rows)} rows)",
        )
    except SweepError as exc:
        raise ReproduceError(str(exc)) from None
    by_row: dict[str, list] = {r.name: [] for r in rows}
    for name, (t, root), res in zip(owner, jobs, results):
        by_row[name].append((t, Path(root), res))
    return by_row


def collect_row(row: RowSpec, trials: list, out: Path) -> dict[str, Any] | None:
    """Copy each finished trial's eval JSON and slim checkpoint to OUT/rows/ROW/ -> its table row."""
    from .reproduce_report import table_row

    evals, eval_paths, ckpts = [], [], []
    for t, root, res in trials:
        if not res.get("ok"):
            continue
        rel = Path("rows") / row.name
        ckpt = slim_checkpoint(root / "runs" / t.name / "checkpoints" / "latest.pt", out / rel / f"{t.name}.pt")
        ev = json.loads((root / "evals" / f"{t.name}_eval.json").read_text())
        ev["checkpoint"] = (rel / ckpt.name).as_posix()  # the slim copy beside it: same actor weights
        _write_json(out / rel / f"{t.name}_eval.json", ev)
        evals.append(ev)
        eval_paths.append((rel / f"{t.name}_eval.json").as_posix())
        ckpts.append(ev["checkpoint"])
    if not evals:
        return None
    profile = profile_of(evals[0]["trained"]["config"])
    w = row.world
    return table_row(
        name=row.name,
        method=row.method,
        profile=profile,
        variant=row.variant(profile),
        world=w,
        evals=evals,
        eval_paths=eval_paths,
        checkpoints=ckpts,
        paper=paper_value(row.method, w["num_uavs"], w["num_nodes"], w["comm"], w["obs"]),
    )


# ------------------------------------------------------------------------------ reference rows
def _done(path: Path, episodes: int, seed_base: int) -> dict[str, Any] | None:
    """A reference JSON already written on these episodes (a rerun does not score it again)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if data.get("episodes") == episodes and (data.get("seeds") or [None])[0] == seed_base else None


def reference_rows(
    rows: Sequence[RowSpec], budget: Budget, out: Path, progress: bool, force: bool = False
) -> list[dict[str, Any]]:
    """For every (M, N) of ``rows``: the static MILP bound and the full-information re-planner (neither
    depends on comm or obs); for every (M, N, obs): the greedy heuristic (it reads the sensed nodes, and
    no message). One already written on these episodes is kept, unless ``force``."""
    from tqdm import tqdm

    from .evaluate import TEST_SEED_BASE, evaluate_reference, milp_report
    from .presets import make_config
    from .reproduce_report import milp_row, table_row

    sizes = list(dict.fromkeys(r.world_key()[:2] for r in rows))
    sensing = list(dict.fromkeys((m, n, obs) for m, n, _, obs in (r.world_key() for r in rows)))
    table, eps = [], budget.episodes
    bar = tqdm(total=2 * len(sizes) + len(sensing), desc="reproduce: references", unit="row", disable=not progress)
    for m, n in sizes:
        name = f"milp_{world_name(m, n)}"
        path = out / "rows" / name / "milp.json"
        report = None if force else _done(path, eps, TEST_SEED_BASE)
        if report is None:
            p = make_config("ours", num_uavs=m, num_nodes=n).world_params()
            report = milp_report(p, episodes=eps, seed_base=TEST_SEED_BASE, progress=progress)
            _write_json(path, report)
        table.append(milp_row(name, report, f"rows/{name}/milp.json", paper_value("milp", m, n, None, None)))
        bar.update(1)
    jobs = [("replanner", m, n, None) for m, n in sizes] + [("greedy", m, n, obs) for m, n, obs in sensing]
    for ref, m, n, obs in jobs:
        name = f"{ref}_{world_name(m, n)}" + (f"_{obs}" if obs else "")
        path = out / "rows" / name / f"{ref}_eval.json"
        ev = None if force else _done(path, eps, TEST_SEED_BASE)
        if ev is None:
            p = make_config("ours", num_uavs=m, num_nodes=n, obs=obs or "fo").world_params()
            ev = evaluate_reference(ref, p, episodes=eps, seed_base=TEST_SEED_BASE, progress=progress)
            _write_json(path, ev)
        rel = f"rows/{name}/{ref}_eval.json"
        world = {"num_uavs": m, "num_nodes": n, "comm": None, "obs": obs}
        kw = dict(name=name, method=ref, profile=None, variant=None, world=world, checkpoints=[], paper=None)
        table.append(table_row(**kw, evals=[ev], eval_paths=[rel]))
        bar.update(1)
    bar.close()
    return table


# ------------------------------------------------------------------------------ the whole pipeline
def _steps(rows: Sequence[RowSpec], budget: Budget) -> int | list[int]:
    steps = sorted({budget.steps or r.spec.steps for r in rows})
    return steps[0] if len(steps) == 1 else steps


def command(a: argparse.Namespace) -> str:
    """The command line that asked for this run (table.json's ``command``)."""
    words = ["uavlink", "reproduce"] + (["--quick"] if a.quick else [])
    words += ["--rows", *a.rows] if a.rows else []
    for flag, value in (("--out", a.out), ("--address", a.address), ("--max-concurrent", a.max_concurrent)):
        words += [flag, str(value)] if value is not None else []
    return shlex.join(words)


def reproduce(
    rows: Sequence[RowSpec],
    budget: Budget,
    out: Path,
    args: argparse.Namespace,
    not_run: Sequence[str] = (),
) -> dict[str, Any]:
    """Train, evaluate and report ``rows``; write every file of the module docstring; -> table.json.
    ``not_run`` names the committed rows left out of this run, which table.md lists, so a table of
    some rows never reads as the whole."""
    from . import reproduce_figures as figs
    from .evaluate import TEST_SEED_BASE
    from .reproduce_report import table_markdown

    t0 = time.perf_counter()
    stage_s: dict[str, float] = {}

    def lap(stage: str) -> None:
        stage_s[stage] = round(time.perf_counter() - t0 - sum(stage_s.values()), 1)

    out.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    trained = train_rows(rows, budget, out, args)
    learned, failed = [], []
    for row in rows:
        failed += [f"{row.name}/{t.name}: {res['error']}" for t, _, res in trained[row.name] if not res.get("ok")]
        r = collect_row(row, trained[row.name], out)
        if r is not None:
            learned.append(r)
    lap("train_eval")
    refs = reference_rows(rows, budget, out, progress, args.force)
    lap("references")
    ckpts = {r["name"]: [str(out / c) for c in r["checkpoints"]] for r in learned}
    here = {
        (r["num_uavs"], r["num_nodes"]): r["coverage_mean"]
        for r in learned
        if r["method"] == "ours" and r["variant"] is None and (r["comm"], r["obs"]) == ("rc", "po")
    }
    studies = {"zero_shot": figs.zero_shot(ckpts, here, budget.zero_shot_sizes, budget.episodes, out, progress)}
    lap("zero_shot")
    studies["coverage_per_step"] = figs.coverage_per_step(ckpts, budget.figure_episodes, out, progress)
    studies["snapshots"] = figs.snapshots(ckpts, out)
    lap("figures")
    table = {
        "command": command(args),
        "quick": budget.quick,
        "episode_set": "test",
        "seed_base": TEST_SEED_BASE,
        "episodes": budget.episodes,
        "steps": _steps(rows, budget),
        "seeds": sorted({s for r in rows for s in budget.seeds or r.spec.seeds}),
        "rows": learned + refs,
        "not_run": sorted(not_run),
        "failed": failed,
        "studies": {k: (f"{k}.json" if v is not None else None) for k, v in studies.items()},
        "wall_s": round(time.perf_counter() - t0, 1),
        "stage_s": stage_s,
    }
    _write_json(out / "table.json", table)
    (out / "table.md").write_text(table_markdown(table))
    return table


def register(sub: Any) -> None:
    p = sub.add_parser(
        "reproduce",
        help="the paper's table, zero-shot study and figures -> results/paper/",
        description="Train (or resume) and evaluate every row of the paper's table from the committed row "
        "files in results/paper/sweeps/, on the test episodes; write table.json, table.md, the zero-shot study, the "
        "paper's two figures and each run's checkpoint (policy/reproduce.py lists the files). The MILP, greedy "
        "and re-planner rows follow from the worlds of the selected rows; the zero-shot study and the figures "
        "from the ours rows they fly.",
    )
    p.add_argument("--quick", action="store_true", help=f"a toy budget, every stage (default --out {QUICK_OUT})")
    p.add_argument(
        "--rows",
        nargs="+",
        metavar="ROW",
        default=None,
        help="only these rows (names or shell globs; default all): "
        + ", ".join(r.stem for r in sorted(SWEEPS_DIR.glob("*.toml"))),
    )
    p.add_argument("--out", type=Path, default=None, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--address", default=None, help="a Ray cluster address (default: a local Ray, if installed)")
    p.add_argument(
        "--engine", choices=("auto", "ray", "inprocess"), default="auto", help="auto: Ray when installed (default)"
    )
    p.add_argument(
        "--max-concurrent", type=int, default=None, metavar="K", help="local Ray: trials at once (default: CPU count)"
    )
    p.add_argument(
        "--force", action="store_true", help="train every run again from scratch, and score the references again"
    )
    p.add_argument("--rows-dir", type=Path, default=SWEEPS_DIR, help="the row files (default results/paper/sweeps)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    if a.max_concurrent is not None and a.max_concurrent < 1:
        print(f"uavlink reproduce: --max-concurrent must be >= 1, got {a.max_concurrent}", file=sys.stderr)
        return 2
    budget = QUICK if a.quick else FULL
    out = a.out or (QUICK_OUT if a.quick else DEFAULT_OUT)
    try:
        every = load_rows(a.rows_dir)
        rows = select(every, a.rows)
        picked = {r.name for r in rows}
        table = reproduce(rows, budget, out, a, not_run=[r.name for r in every if r.name not in picked])
    except ReproduceError as exc:
        print(f"uavlink reproduce: {exc}", file=sys.stderr)
        return 2
    print((out / "table.md").read_text(), end="")
    print(f"uavlink reproduce: wrote {out}/table.json, table.md and {len(table['rows'])} rows", file=sys.stderr)
    for f in table["failed"]:
        print(f"uavlink reproduce: failed: {f}", file=sys.stderr)
    return 1 if table["failed"] else 0
