"""``uavlink bench train``: training env-steps/s at the default torch threads, against 1 and 2 threads.

On a 2-core machine that other work shares, 2 torch threads made 108-251
env-steps/s against 5,300-6,700 with one thread: the OpenMP
workers spin for a core that is not free. This measures it where you are.

Each case is its own ``uavlink train`` process (preset ours, 5x10 RC+PO,
--steps S, a scratch run folder), so it starts fresh thread pools exactly
as a user's command does. The ``default`` case passes no --threads; the
others pass --threads T for each T of --threads (default 1,2). The figure
is the trainer's own env-steps/s (charts/sps of the last progress.csv row:
env steps over the training time after the warm-up), read from the run
folder, so a case stopped at --timeout-s still reports what it reached.

With ``--compare REV`` the cases are this checkout against another git
revision, side by side in one run: REV is checked out into a scratch
``git worktree`` (removed afterwards), and its cases run ``uavlink train``
from there with PYTHONPATH at that tree, so they import REV's ``uavlink``
and ``policy`` (checked before timing) with this checkout's Python and
packages. For each thread count T of --threads (default 1 then) it runs
``this threads=T`` and ``REV threads=T``, interleaved over --repeats, and
reports this / REV: a speed claim checked on a noisy machine, where only a
ratio of runs made at the same time means anything.

With ``--variant LABEL:FIELD=VALUE[,FIELD=VALUE...]`` (repeatable) the cases
are the preset and each variant (the preset with those ``--set`` values),
at each thread count of --threads (default 1 then), interleaved over
--repeats, and each variant is reported against the preset: the cost of
a hyperparameter (fewer epochs, fewer minibatches) measured side by side.
``--set FIELD=VALUE`` (repeatable) applies to every case.

The acceptance: the default runs at least 0.8 x as fast as one
thread, also with both cores busy. Every case carries the 1-minute load
average before and after it. Output: a table on stdout, or one JSON object
with --json (progress on stderr).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TARGET_RATIO = 0.8
"""default threads / one thread, at least."""


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _last_row(csv_path: Path) -> dict[str, str] | None:
    try:
        with open(csv_path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError:
        return None
    return rows[-1] if rows else None


def _child_env(tree: Path | None) -> dict[str, str] | None:
    """The environment of a case's process: this one's, or with ``tree``'s packages first on the path."""
    if tree is None:
        return None
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tree)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def run_case(
    label: str,
    threads: int | None,
    steps: int,
    scratch: Path,
    timeout_s: float,
    extra: list[str],
    tree: Path | None = None,
) -> dict[str, Any]:
    """One ``uavlink train`` process; its env-steps/s from the run folder's progress.csv.

    With ``tree`` (a checkout of another revision) the process runs there, importing that tree's packages."""
    run = "bench-" + "".join(ch if ch.isalnum() or ch in "-_=." else "_" for ch in label)
    scratch.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "train",
        "--steps",
        str(steps),
        "--no-progress",
        "--out",
        str(scratch),
        "--run-name",
        run,
        *extra,
    ] + ([] if threads is None else ["--threads", str(threads)])
    load0 = _loadavg()
    t0 = time.perf_counter()
    timed_out = False
    with open(scratch / f"{run}.log", "w") as log:
        proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=log, cwd=None if tree is None else str(tree), env=_child_env(tree)
        )
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
            proc.kill()
            proc.wait()
    wall = time.perf_counter() - t0
    row = _last_row(scratch / run / "progress.csv")
    cfg_path = scratch / run / "config.json"
    cfg = json.loads(cfg_path.read_text()) if cfg_path.is_file() else {}
    used = cfg.get("torch_threads", threads)
    # the run's own values of the fields that --set overrode (read back: what the case really trained with)
    fields = [extra[i + 1].partition("=")[0] for i, a in enumerate(extra[:-1]) if a == "--set"]
    out: dict[str, Any] = {
        "case": label,
        "threads_arg": threads,
        "torch_threads": used,
        "steps_asked": steps,
        "steps_done": int(row["global_step"]) if row else 0,
        "env_steps_per_s": float(row["charts/sps"]) if row else None,
        "process_cpu_s": float(row["time/process_cpu_s"]) if row else None,
        "wall_s": round(wall, 2),
        "timed_out": timed_out,
        "rc": proc.returncode,
        "loadavg_before": load0,
        "loadavg_after": _loadavg(),
    }
    if fields:
        out["set"] = {f: cfg.get(f) for f in fields}
    if proc.returncode != 0 and not timed_out:
        out["error"] = (scratch / f"{run}.log").read_text()[-500:]
    return out


def _fastest(
    plan: list[tuple[str, int | None, list[str]]],
    steps: int,
    timeout_s: float,
    extra: list[str],
    repeats: int,
    note: Any,
    prefix: str,
) -> list[dict[str, Any]]:
    """Every case of ``plan`` (label, threads, its own extra arguments) ``repeats`` times, the cases
    interleaved (so a change of load hits all of them) -> each case's fastest run."""
    best: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        for r in range(repeats):
            for label, t, own in plan:
                if note:
                    note(f"bench train: {label}, {steps} steps (round {r + 1} of {repeats})")
                c = run_case(label, t, steps, Path(tmp) / f"r{r}", timeout_s, extra + own)
                old = best.get(label)
                if old is None or (c["env_steps_per_s"] or 0) > (old["env_steps_per_s"] or 0):
                    best[label] = c
    return list(best.values())


def variant_sets(text: str) -> tuple[str, list[str]]:
    """``LABEL:FIELD=VALUE[,FIELD=VALUE...]`` -> (LABEL, the ``--set`` arguments of ``uavlink train``).

    The values are checked as ``uavlink train --set`` checks them, so a typo fails before any run."""
    from .cli_args import parse_sets
    from .config import ConfigError

    label, sep, body = text.partition(":")
    items = [i.strip() for i in body.split(",") if i.strip()]
    if not sep or not label or not items or not all(ch.isalnum() or ch in "-_." for ch in label):
        raise argparse.ArgumentTypeError(
            f"expected LABEL:FIELD=VALUE[,FIELD=VALUE...] with LABEL of letters, digits, '-', '_' or '.', got {text!r}"
        )
    try:
        parse_sets(items)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return label, [a for i in items for a in ("--set", i)]


def bench_variants(
    variants: list[tuple[str, list[str]]],
    steps: int,
    threads: list[int],
    timeout_s: float,
    extra: list[str] | None = None,
    repeats: int = 1,
    note: Any = None,
) -> dict[str, Any]:
    """The preset and each variant (label, ``--set`` arguments) at each thread count, interleaved;
    each variant's fastest run against the preset's."""
    labels = [label for label, _ in variants]
    if "preset" in labels or len(set(labels)) != len(labels):
        raise ValueError(f"variant labels must be distinct and not 'preset', got {labels}")
    plan: list[tuple[str, int | None, list[str]]] = []
    for t in threads:
        plan += [(f"preset threads={t}", t, [])] + [(f"{label} threads={t}", t, own) for label, own in variants]
    cases = _fastest(plan, steps, timeout_s, list(extra or []), repeats, note, "uavlink-bench-variants-")
    by = {c["case"]: c["env_steps_per_s"] for c in cases}
    ratios: dict[str, dict[str, float | None]] = {}
    for label, _ in variants:
        ratios[label] = {}
        for t in threads:
            a, b = by.get(f"{label} threads={t}"), by.get(f"preset threads={t}")
            ratios[label][str(t)] = None if a is None or not b else a / b
    for c in cases:  # each case against the preset at its thread count (the preset's own row: 1)
        ref = by.get(f"preset threads={c['threads_arg']}")
        c["vs_preset"] = None if c["env_steps_per_s"] is None or not ref else c["env_steps_per_s"] / ref
    return {
        "bench": "train-variants",
        "steps": steps,
        "timeout_s": timeout_s,
        "repeats": repeats,
        "variants": {label: own[1::2] for label, own in variants},
        "cases": cases,
        "ratio_variant_vs_preset": ratios,
        "cpu_count": os.cpu_count(),
        "omp_num_threads_env": os.environ.get("OMP_NUM_THREADS"),
    }


def bench_train(
    steps: int, threads: list[int], timeout_s: float, extra: list[str] | None = None, repeats: int = 1, note: Any = None
) -> dict[str, Any]:
    """Every case ``repeats`` times, the cases interleaved (so a change of load hits all of them);
    each case reports its fastest run."""
    plan: list[tuple[str, int | None, list[str]]] = [("default", None, [])] + [(f"threads={t}", t, []) for t in threads]
    cases = _fastest(plan, steps, timeout_s, list(extra or []), repeats, note, "uavlink-bench-train-")
    by = {c["case"]: c for c in cases}
    one = by.get("threads=1", {}).get("env_steps_per_s")

    def ratio(label: str) -> float | None:
        v = by.get(label, {}).get("env_steps_per_s")
        return None if v is None or not one else v / one

    r_default = ratio("default")
    return {
        "bench": "train",
        "steps": steps,
        "timeout_s": timeout_s,
        "repeats": repeats,
        "cases": cases,
        "ratio_default_vs_1": r_default,
        "ratio_2_vs_1": ratio("threads=2"),
        "target_ratio": TARGET_RATIO,
        "met": None if r_default is None else r_default >= TARGET_RATIO,
        "cpu_count": os.cpu_count(),
        "omp_num_threads_env": os.environ.get("OMP_NUM_THREADS"),
    }


class CompareError(RuntimeError):
    """The revision to compare against cannot be checked out or imported."""


def _git(root: Path, *args: str) -> str:
    try:
        res = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise CompareError(f"git {' '.join(args)}: {exc}") from None
    if res.returncode != 0:
        msg = (res.stderr.strip().splitlines() or [f"exit status {res.returncode}"])[-1]
        raise CompareError(f"git {' '.join(args)}: {msg}")
    return res.stdout.strip()


def checkout_root() -> Path:
    """The git checkout this package runs from (where ``--compare`` resolves its revision)."""
    here = Path(__file__).resolve().parent
    try:
        return Path(_git(here, "rev-parse", "--show-toplevel"))
    except CompareError:
        raise CompareError(f"--compare needs a git checkout; {here} is not in one") from None


def resolve_revision(root: Path, rev: str) -> str:
    """The commit hash that ``rev`` names in ``root``, or CompareError."""
    if not rev or rev.startswith("-"):
        raise CompareError(f"not a git revision: {rev!r}")
    try:
        return _git(root, "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    except CompareError:
        raise CompareError(f"{rev!r} is not a commit of {root}") from None


def imported_roots(tree: Path) -> dict[str, str]:
    """Where a process started as the cases are (cwd and PYTHONPATH at ``tree``) imports uavlink and policy from."""
    code = "import json, uavlink, policy; print(json.dumps([uavlink.__file__, policy.__file__]))"
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=str(tree), env=_child_env(tree), timeout=120
    )
    if res.returncode != 0:
        tail = (res.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise CompareError(f"the revision's packages do not import: {tail}")
    u, p = json.loads(res.stdout.strip().splitlines()[-1])
    out = {"uavlink": str(Path(u).resolve().parent), "policy": str(Path(p).resolve().parent)}
    for name, where in out.items():
        if Path(tree).resolve() not in Path(where).parents:
            raise CompareError(f"the revision's {name} did not take precedence: it was imported from {where}")
    return out


class ScratchWorktree:
    """``git worktree add --detach`` of a commit into ``path``, removed (and pruned) on exit."""

    def __init__(self, root: Path, commit: str, path: Path) -> None:
        self.root, self.commit, self.path = root, commit, path

    def __enter__(self) -> Path:
        _git(self.root, "worktree", "add", "--detach", "--quiet", str(self.path), self.commit)
        return self.path

    def __exit__(self, *exc: Any) -> None:
        try:
            _git(self.root, "worktree", "remove", "--force", str(self.path))
        except CompareError:
            pass  # the folder goes with the temporary directory; prune drops its record
        try:
            _git(self.root, "worktree", "prune")
        except CompareError:
            pass


def bench_compare(
    rev: str,
    steps: int,
    threads: list[int],
    timeout_s: float,
    extra: list[str] | None = None,
    repeats: int = 1,
    note: Any = None,
) -> dict[str, Any]:
    """This checkout against revision ``rev``, for each thread count, interleaved; the fastest run of each case."""
    root = checkout_root()
    commit = resolve_revision(root, rev)
    best: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="uavlink-bench-compare-") as tmp:
        with ScratchWorktree(root, commit, Path(tmp) / "ref") as tree:
            roots = imported_roots(tree)
            for r in range(repeats):
                for t in threads:
                    for side, where in (("this", None), (rev, tree)):
                        label = f"{side} threads={t}"
                        if note:
                            note(f"bench train: {label}, {steps} steps (round {r + 1} of {repeats})")
                        c = run_case(label, t, steps, Path(tmp) / f"r{r}", timeout_s, list(extra or []), where)
                        c["side"] = "this" if where is None else "ref"
                        old = best.get(label)
                        if old is None or (c["env_steps_per_s"] or 0) > (old["env_steps_per_s"] or 0):
                            best[label] = c
    cases = list(best.values())
    ratios: dict[str, float | None] = {}
    for t in threads:
        a = best[f"this threads={t}"]["env_steps_per_s"]
        b = best[f"{rev} threads={t}"]["env_steps_per_s"]
        ratios[str(t)] = None if a is None or not b else a / b
    return {
        "bench": "train-compare",
        "steps": steps,
        "timeout_s": timeout_s,
        "repeats": repeats,
        "cases": cases,
        "ref": rev,
        "ref_commit": commit,
        "ref_imports": roots,
        "this_root": str(root),
        "ratio_this_vs_ref": ratios,
        "cpu_count": os.cpu_count(),
        "omp_num_threads_env": os.environ.get("OMP_NUM_THREADS"),
    }


def _case_lines(cases: list[dict[str, Any]], width: int) -> list[str]:
    """The header and one line per case of a side-by-side table (``width``: the case column)."""
    la = lambda v: "-" if not v else f"{v[0]:.2f}"  # noqa: E731
    lines = [f"{'case':<{width}} {'env-steps/s':>12} {'steps done':>10} {'wall s':>7} {'load avg before/after':>22}"]
    for c in cases:
        sps = c["env_steps_per_s"]
        flag = " (timed out)" if c["timed_out"] else (" (failed)" if c["rc"] else "")
        lines.append(
            f"{c['case']:<{width}} {'-' if sps is None else f'{sps:,.0f}':>12} {c['steps_done']:>10,} "
            f"{c['wall_s']:>7.1f} {la(c['loadavg_before']) + ' / ' + la(c['loadavg_after']):>22}{flag}"
        )
    return lines


def compare_table(res: dict[str, Any]) -> str:
    lines = [
        f"uavlink bench train --compare {res['ref']} ({res['ref_commit'][:10]}): preset ours 5x10 RC+PO, "
        f"{res['steps']:,} env steps per case (each a `uavlink train` process, best of {res['repeats']}), "
        f"{res['cpu_count']} CPUs",
        *_case_lines(res["cases"], 28),
    ]
    for t, r in res["ratio_this_vs_ref"].items():
        lines.append(f"this / {res['ref']} at {t} thread(s): {'-' if r is None else f'{r:.2f}x'}")
    return "\n".join(lines)


def variants_table(res: dict[str, Any]) -> str:
    lines = [
        f"uavlink bench train --variant: preset ours 5x10 RC+PO, {res['steps']:,} env steps per case "
        f"(each a `uavlink train` process, best of {res['repeats']}), {res['cpu_count']} CPUs",
        *_case_lines(res["cases"], 34),
    ]
    for label, by_t in res["ratio_variant_vs_preset"].items():
        sets = " ".join(res["variants"][label])
        for t, r in by_t.items():
            lines.append(f"{label} ({sets}) / preset at {t} thread(s): {'-' if r is None else f'{r:.2f}x'}")
    return "\n".join(lines)


def table(res: dict[str, Any]) -> str:
    lines = [
        f"uavlink bench train: preset ours 5x10 RC+PO, {res['steps']:,} env steps per case "
        f"(each a `uavlink train` process, best of {res['repeats']}), {res['cpu_count']} CPUs",
        f"{'case':<12} {'threads':>7} {'env-steps/s':>12} {'vs 1 thread':>11} {'steps done':>10} "
        f"{'wall s':>7} {'load avg before/after (1 min)':>30}",
    ]
    one = next((c["env_steps_per_s"] for c in res["cases"] if c["case"] == "threads=1"), None)
    for c in res["cases"]:
        sps = c["env_steps_per_s"]
        rel = f"{sps / one:.2f}x" if sps is not None and one else "-"
        la = lambda v: "-" if not v else f"{v[0]:.2f}"
        flag = " (timed out)" if c["timed_out"] else (" (failed)" if c["rc"] else "")
        lines.append(
            f"{c['case']:<12} {c['torch_threads'] if c['torch_threads'] is not None else '-':>7} "
            f"{'-' if sps is None else f'{sps:,.0f}':>12} {rel:>11} {c['steps_done']:>10,} "
            f"{c['wall_s']:>7.1f} {la(c['loadavg_before']) + ' / ' + la(c['loadavg_after']):>30}{flag}"
        )
    r = res["ratio_default_vs_1"]
    lines.append(
        f"default / 1 thread: {'-' if r is None else f'{r:.2f}'} (target >= {res['target_ratio']}: "
        f"{'met' if res['met'] else 'not met' if res['met'] is False else 'not measured'})"
    )
    return "\n".join(lines)


def _threads_list(text: str) -> list[int]:
    try:
        out = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if any(t < 1 for t in out):
        raise argparse.ArgumentTypeError(f"thread counts must be >= 1, got {text!r}")
    return out


def _checked_set(text: str) -> str:
    """An argparse type: one ``--set FIELD=VALUE`` checked as ``uavlink train`` checks it."""
    from .cli_args import parse_sets
    from .config import ConfigError

    try:
        parse_sets([text])
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _positive(kind: type):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
        return v

    return parse


def run(args: argparse.Namespace) -> int:
    extra = ["--num-envs", str(args.num_envs)] if args.num_envs else []
    extra += [a for item in args.set or [] for a in ("--set", item)]
    note = lambda m: print(m, file=sys.stderr, flush=True)
    if args.variant and args.compare is not None:
        print(
            "uavlink bench train: --variant and --compare do not combine; run them one after the other", file=sys.stderr
        )
        return 2
    if args.variant:
        try:
            res = bench_variants(
                args.variant, args.steps, args.threads or [1], args.timeout_s, extra, repeats=args.repeats, note=note
            )
        except ValueError as exc:
            print(f"uavlink bench train: --variant: {exc}", file=sys.stderr)
            return 2
        render = variants_table
    elif args.compare is not None:
        try:
            res = bench_compare(
                args.compare, args.steps, args.threads or [1], args.timeout_s, extra, repeats=args.repeats, note=note
            )
        except CompareError as exc:
            print(f"uavlink bench train: --compare {args.compare}: {exc}", file=sys.stderr)
            return 2
        render = compare_table
    else:
        res = bench_train(args.steps, args.threads or [1, 2], args.timeout_s, extra, repeats=args.repeats, note=note)
        render = table
    failed = [c for c in res["cases"] if c["rc"] and not c["timed_out"]]
    if args.json:
        print(json.dumps(res))
    else:
        print(render(res))
    for c in failed:
        print(
            f"uavlink bench train: case {c['case']} failed (rc {c['rc']}): {c.get('error', '').strip()}",
            file=sys.stderr,
        )
    return 1 if failed else 0


def register(sub: Any) -> None:
    from uavlink.bench import bench_subparsers, plain_help

    p = bench_subparsers(sub).add_parser(
        "train",
        help="training env-steps/s: the default torch threads against 1 and 2 threads",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--steps",
        type=_positive(int),
        default=50_000,
        help="env steps per case (rounded up to whole updates; default 50000)",
    )
    p.add_argument(
        "--threads",
        type=_threads_list,
        default=None,
        metavar="T,T",
        help="thread counts to run besides the default (default 1,2; with --compare: 1)",
    )
    p.add_argument(
        "--timeout-s",
        type=_positive(float),
        default=180.0,
        help="stop a case after this many seconds and report the steps/s it reached (default 180)",
    )
    p.add_argument(
        "--repeats",
        type=_positive(int),
        default=1,
        help="runs of each case, interleaved; the fastest is reported (default 1)",
    )
    p.add_argument("--num-envs", type=_positive(int), default=None, help="parallel envs (default: the preset's)")
    p.add_argument(
        "--compare",
        default=None,
        metavar="REV",
        help="run this checkout against git revision REV (a scratch worktree), case by case",
    )
    p.add_argument(
        "--set",
        action="append",
        type=_checked_set,
        metavar="FIELD=VALUE",
        help="a TrainConfig override for every case, as in uavlink train (repeatable)",
    )
    p.add_argument(
        "--variant",
        action="append",
        type=variant_sets,
        metavar="LABEL:FIELD=VALUE[,...]",
        help="also run the preset with these --set values, side by side with the preset, and report "
        "variant / preset (repeatable; --threads default 1 then)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")
    p.set_defaults(func=run)
