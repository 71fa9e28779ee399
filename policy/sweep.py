"""`uavlink sweep SWEEP.toml`: a grid of train + eval trials, on Ray or in-process.

A sweep file names the presets, the world, the step budget, the seeds and a
grid over TrainConfig fields; every preset gets the same grid, which is how
each method gets the same tuning budget::

    name = "screen_5x10_rc_po"
    presets = ["ours", "mappo"]
    steps = 1_000_000
    seeds = [1, 2]
    episodes = 50            # uavlink eval episodes per trial
    out = "runs/sweeps"      # trials go to OUT/NAME/{runs,evals,logs}

    [world]
    num_uavs = 5
    num_nodes = 10
    comm = "rc"
    obs = "po"

    [fixed]                  # TrainConfig values for every trial (optional)
    num_minibatches = 8

    [grid]                   # TrainConfig field = [values]; the trials are the product
    lr = [2e-3, 5e-3]
    update_epochs = [2, 4]

Instead of [grid], a sweep may list its points one by one, for a screen that moves one knob
at a time from a winner (the product of two one-point axes would add a point nobody asked for)::

    [[points]]
    ent_coef = 0.0
    [[points]]
    log_std_max = 0.25

A trial is one training run (``policy.ppo.train``, one torch thread) and one
``uavlink eval`` of its last checkpoint; its eval JSON lands in
OUT/NAME/evals/, the same files ``uavlink table`` reads. A trial whose eval
JSON is already there is not run again, and one stopped part-way continues from
its last checkpoint (a sweep picks up where it stopped; ``--force`` starts over).
A trial that fails is reported with its error and the others go on.

Engines: Ray (the optional extra ``pip install -e '.[sweep]'``) schedules the
trials, locally by default (one CPU per trial) or on a cluster with
``--address``. Without Ray the trials run in this process, one after the
other. There is no scheduler of our own here.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from .sweep_spec import SweepError, SweepSpec, Trial, _fmt, load_spec

ENGINES = ("auto", "ray", "inprocess")


# ------------------------------------------------------------------------------ one trial
def run_trial(
    trial: Trial, root: str, episodes: int, fresh: bool = False, seed_base: int | None = None
) -> dict[str, Any]:
    """Train and evaluate one trial in this process; never raises (a failure is returned, with its error).

    A trial whose run folder already has a checkpoint of the same settings (a sweep that was stopped)
    continues from it, unless ``fresh``. ``seed_base`` picks the evaluation episodes (default: the
    validation episodes of ``policy.evaluate``). Module-level and given plain data, so that Ray can
    ship it to a worker."""
    from .evaluate import evaluate
    from .ppo import train
    from .presets import make_config

    root_p = Path(root)
    eval_path = root_p / "evals" / f"{trial.name}_eval.json"
    t0 = time.perf_counter()
    res: dict[str, Any] = {
        "name": trial.name,
        "preset": trial.preset,
        "seed": trial.seed,
        "grid_point": trial.grid_point,
        "eval_json": str(eval_path),
    }
    try:
        cfg = make_config(
            trial.preset,
            seed=trial.seed,
            out_dir=str(root_p / "runs"),
            run_name=trial.name,
            torch_threads=1,
            progress=False,
            **trial.overrides,
        )
        latest = root_p / "runs" / trial.name / "checkpoints" / "latest.pt"
        resume = None if fresh or not latest.is_file() else _resume_point(latest, cfg)
        if resume is not None:
            res["resumed_from_step"] = resume[1]
        result = train(cfg, resume=resume[0] if resume else None)
        if result.interrupted:
            # not evaluated: an eval JSON would mark the trial done at a part of its budget
            raise RuntimeError(
                f"stopped at step {result.global_step} of {cfg.total_steps}; run the sweep again "
                f"to continue it from {result.checkpoint}"
            )
        ev = evaluate(result.checkpoint, episodes=episodes, **({} if seed_base is None else {"seed_base": seed_base}))
        eval_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = eval_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(ev, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, eval_path)
        res.update(
            ok=True,
            error=None,
            coverage_mean=ev["coverage_mean"],
            milp_ratio=ev.get("milp_ratio"),
            overlap_rate=ev["overlap_rate"],
            train_s=round(result.steps_per_s and result.global_step / result.steps_per_s, 1),
        )
    except Exception as exc:  # noqa: BLE001 - a failed trial is reported, the sweep goes on
        res.update(ok=False, error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc(limit=8))
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    return res


def _resume_point(latest: Path, cfg: Any) -> tuple[str, int]:
    """(latest, its step) when that checkpoint is this trial's run stopped part-way; a SweepError when the
    folder holds a run of other settings, which continuing would silently mix into this trial."""
    from .checkpoint import config_of, load_checkpoint

    data = load_checkpoint(latest)
    stored, _ = config_of(data)
    # how and where it runs, not what it learns (out_dir may be spelled relative or absolute)
    free = {"progress", "torch_threads", "out_dir", "run_name"}
    a = {k: v for k, v in stored.to_dict().items() if k not in free}
    b = {k: v for k, v in cfg.to_dict().items() if k not in free}
    diff = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    if diff:
        said = "; ".join(f"{k} {a.get(k)!r} there, {b.get(k)!r} here" for k in diff[:4])
        raise SweepError(
            f"{latest.parent.parent} holds a run of other settings ({said}); delete that folder, "
            f"or pass --force to start the trial over"
        )
    return str(latest), int(data.get("global_step", 0))


def _cached(trial: Trial, root: Path, seed_base: int | None = None) -> dict[str, Any] | None:
    path = root / "evals" / f"{trial.name}_eval.json"
    if not path.is_file():
        return None
    try:
        ev = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if seed_base is not None and (ev.get("seeds") or [None])[0] != seed_base:
        return None  # scored on other episodes: evaluate it again on the ones asked for
    return {
        "name": trial.name,
        "preset": trial.preset,
        "seed": trial.seed,
        "grid_point": trial.grid_point,
        "eval_json": str(path),
        "ok": True,
        "error": None,
        "cached": True,
        "coverage_mean": ev.get("coverage_mean"),
        "milp_ratio": ev.get("milp_ratio"),
        "overlap_rate": ev.get("overlap_rate"),
        "wall_s": 0.0,
    }


# ------------------------------------------------------------------------------ engines
def ray_available() -> bool:
    try:
        import ray  # noqa: F401 - imported only to learn whether Ray is installed
    except ImportError:
        return False
    return True


#: One unit of work of ``run_trials``: a trial and the folder (a sweep's root) its runs/ and evals/ go in.
Job = tuple[Trial, str]


def _failed(t: Trial, exc: Exception) -> dict[str, Any]:
    return {
        "name": t.name,
        "preset": t.preset,
        "seed": t.seed,
        "grid_point": t.grid_point,
        "ok": False,
        "error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
        "wall_s": None,
    }


def _run_inprocess(
    jobs: Sequence[tuple[int, Job]],
    episodes: int,
    done: Callable[[int, dict], None],
    fresh: bool,
    seed_base: int | None,
) -> None:
    for i, (t, root) in jobs:
        done(i, run_trial(t, root, episodes, fresh, seed_base))


def _run_ray(
    jobs: Sequence[tuple[int, Job]],
    episodes: int,
    done: Callable[[int, dict], None],
    address: str | None,
    max_concurrent: int | None,
    fresh: bool,
    seed_base: int | None,
) -> None:
    import ray

    if not ray.is_initialized():
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=max_concurrent or os.cpu_count() or 1, **kw)
    # One CPU per trial: each trial trains on one torch thread (two spinning OpenMP threads per
    # process on two cores made training 20-50x slower).
    remote = ray.remote(num_cpus=1, max_retries=0)(run_trial)
    env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
    pending = {
        remote.options(runtime_env=env).remote(t, root, episodes, fresh, seed_base): (i, t) for i, (t, root) in jobs
    }
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            i, t = pending.pop(ref)
            try:
                done(i, ray.get(ref))
            except Exception as exc:  # noqa: BLE001 - a worker that died is a failed trial, not a failed sweep
                done(i, _failed(t, exc))


def use_ray(engine: str, address: str | None) -> bool:
    """Whether ``engine`` (one of ENGINES) runs on Ray here; a SweepError when it cannot run as asked."""
    if engine not in ENGINES:
        raise SweepError(f"engine must be one of {ENGINES}, got {engine!r}")
    if engine == "ray" and not ray_available():
        raise SweepError("engine 'ray' needs Ray: pip install -e '.[sweep]'")
    ray = engine == "ray" or (engine == "auto" and ray_available())
    if address and not ray:
        raise SweepError("--address needs Ray (pip install -e '.[sweep]'); without it trials run in-process")
    return ray


def run_trials(
    jobs: Sequence[Job],
    *,
    episodes: int,
    engine: str = "auto",
    address: str | None = None,
    max_concurrent: int | None = None,
    force: bool = False,
    progress: bool = True,
    seed_base: int | None = None,
    desc: str = "trials",
) -> list[dict[str, Any]]:
    """Train and evaluate every job not yet evaluated (each in its own root), on Ray or in-process,
    with a progress bar of trials on stderr -> one result per job, in the order of ``jobs``.

    A job whose eval JSON (on the episodes of ``seed_base``) is already in its root is not run again;
    one stopped part-way continues from its checkpoint (``force``: start every job over)."""
    ray = use_ray(engine, address)
    results: dict[int, dict[str, Any]] = {}
    todo = []
    for i, (t, root) in enumerate(jobs):
        for sub in ("runs", "evals"):
            (Path(root) / sub).mkdir(parents=True, exist_ok=True)
        c = None if force else _cached(t, Path(root), seed_base)
        if c is not None:
            results[i] = c
        else:
            todo.append((i, (t, str(root))))
    from tqdm import tqdm

    bar = tqdm(
        total=len(jobs),
        initial=len(jobs) - len(todo),
        unit="trial",
        desc=desc,
        file=sys.stderr,
        disable=not progress,
        dynamic_ncols=True,
    )

    def done(i: int, r: dict[str, Any]) -> None:
        results[i] = r
        bar.update(1)
        if not r["ok"]:
            tqdm.write(f"uavlink: trial {r['name']} failed: {r['error']}", file=sys.stderr)

    if ray:
        _run_ray(todo, episodes, done, address, max_concurrent, force, seed_base)
    else:
        _run_inprocess(todo, episodes, done, force, seed_base)
    bar.close()
    return [results[i] for i in range(len(jobs))]


def run_sweep(
    spec: SweepSpec,
    *,
    engine: str = "auto",
    address: str | None = None,
    max_concurrent: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Run every trial not yet evaluated; write OUT/NAME/sweep.json; return its content."""
    ray = use_ray(engine, address)
    root = spec.root
    trials = spec.trials()
    t0 = time.perf_counter()
    ordered = run_trials(
        [(t, str(root)) for t in trials],
        episodes=spec.episodes,
        engine=engine,
        address=address,
        max_concurrent=max_concurrent,
        force=force,
        progress=progress,
        desc=f"sweep {spec.name}",
    )
    out = {
        "name": spec.name,
        "engine": "ray" if ray else "inprocess",
        "address": address,
        "trials": ordered,
        "failed": [r["name"] for r in ordered if not r["ok"]],
        "ranking": rank(ordered),
        "wall_s": round(time.perf_counter() - t0, 1),
        "spec": {
            "presets": list(spec.presets),
            "steps": spec.steps,
            "seeds": list(spec.seeds),
            "world": spec.world,
            "fixed": spec.fixed,
            "grid": {k: list(v) for k, v in spec.grid.items()},
            "points": [dict(p) for p in spec.points],
            "episodes": spec.episodes,
        },
    }
    (root / "sweep.json").write_text(json.dumps(out, indent=2, sort_keys=True, default=str) + "\n")
    return out


def rank(results: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per preset, the grid points by mean MILP ratio over their seeds (best first); a point with a
    failed seed is ranked on the seeds that finished and says how many that is."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["preset"], json.dumps(r["grid_point"], sort_keys=True)), []).append(r)
    rows = []
    for (preset, point), rs in groups.items():
        ok = [r for r in rs if r["ok"] and r.get("milp_ratio") is not None]
        ratios = [float(r["milp_ratio"]) for r in ok]
        mean = sum(ratios) / len(ratios) if ratios else math.nan
        rows.append(
            {
                "preset": preset,
                "grid_point": json.loads(point),
                "seeds_ok": len(ok),
                "seeds": len(rs),
                "milp_ratio_mean": mean,
                "coverage_mean": (sum(float(r["coverage_mean"]) for r in ok) / len(ok)) if ok else math.nan,
            }
        )
    rows.sort(key=lambda r: (r["preset"], -(r["milp_ratio_mean"] if r["seeds_ok"] else -1.0)))
    return rows


def register(sub: Any) -> None:
    p = sub.add_parser(
        "sweep",
        help="a grid of train + eval trials (Ray when installed, else in-process)",
        description="Run the train + eval trials of a sweep file (see policy/sweep.py for the "
        "format). Eval JSONs land in OUT/NAME/evals/ for `uavlink table`.",
    )
    p.add_argument("spec", metavar="SWEEP.toml", help="the sweep file")
    p.add_argument("--address", default=None, help="a Ray cluster address (default: a local Ray)")
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="auto",
        help="ray, inprocess, or auto: Ray when it is installed (default auto)",
    )
    p.add_argument(
        "--max-concurrent",
        type=int,
        default=None,
        metavar="K",
        help="local Ray: trials at once (default: the CPU count; one CPU and one torch thread each)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="re-run every trial from scratch, even those with an eval JSON or a checkpoint",
    )
    p.add_argument("--json", action="store_true", help="print sweep.json's content as one JSON object")

    def run(a: Any) -> int:
        try:
            spec = load_spec(a.spec)
            out = run_sweep(
                spec,
                engine=a.engine,
                address=a.address,
                max_concurrent=a.max_concurrent,
                force=a.force,
                progress=not a.json,
            )
        except SweepError as exc:
            print(f"uavlink sweep: {exc}", file=sys.stderr)
            return 2
        if a.json:
            sys.stdout.write(json.dumps(out, sort_keys=True, default=str) + "\n")
        else:
            print(
                f"sweep {spec.name}: {len(out['trials'])} trials ({out['engine']}), "
                f"{len(out['failed'])} failed; eval JSONs in {spec.root / 'evals'}",
                file=sys.stderr,
            )
            print("| preset | grid point | seeds ok | ratio to MILP (mean) | coverage (mean) |")
            print("|---|---|---|---|---|")
            for r in out["ranking"]:
                point = ", ".join(f"{k}={_fmt(v)}" for k, v in r["grid_point"].items()) or "-"
                print(
                    f"| {r['preset']} | {point} | {r['seeds_ok']}/{r['seeds']} | {r['milp_ratio_mean']:.3f} | "
                    f"{r['coverage_mean']:.3f} |"
                )
        return 1 if out["failed"] else 0

    p.set_defaults(func=run)
