"""The paper's results table from `uavlink eval --out` JSON files: mean +- std over seeds.

``uavlink table results/evals/*_eval.json`` groups evaluations that differ only in
the training seed (same preset, training world, evaluation world and step
budget) and prints one Markdown row per group, with the across-seed mean and
std of the per-seed coverage means (the paper's "mean +- std over 3 seeds").
Nothing is computed here but that aggregation: every number comes from an
eval JSON that `uavlink eval` wrote, so the table is as reproducible as they are.
"""

from __future__ import annotations

import glob as _glob
import json
import math
import re as _re
import shlex as _shlex
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class TableError(ValueError):
    """An input file is not an `uavlink eval` JSON."""


REQUIRED = ("preset", "trained", "num_uavs", "num_nodes", "comm", "obs", "episodes", "coverage_mean")


@dataclass(frozen=True)
class Row:
    preset: str
    num_uavs: int
    num_nodes: int
    comm: str
    obs: str
    trained: str
    """'' when trained on the evaluation world, else e.g. '5x10 RC+PO' (zero-shot transfer)."""
    steps: int
    seeds: tuple[int, ...]
    coverage: tuple[float, float]
    overlap: tuple[float, float]
    ratio: tuple[float, float] | None
    bytes_per_step: float
    reference: bool = False
    """A reference controller (`uavlink eval --reference`): not trained, no seeds or steps."""
    episode_set: str = "validation"
    """The episodes the rows were scored on (`uavlink eval --episode-set`); one table holds one set."""


def _mean_std(xs: Sequence[float]) -> tuple[float, float]:
    m = sum(xs) / len(xs)
    # population std, as numpy's default and the per-episode std of `uavlink eval`
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))


def load_evals(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    out = []
    for path in paths:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise TableError(f"{path}: cannot read an eval JSON ({exc})") from None
        missing = [k for k in REQUIRED if k not in data] if isinstance(data, dict) else list(REQUIRED)
        if missing:
            raise TableError(f"{path}: not an `uavlink eval` JSON (missing {', '.join(missing)})")
        tr = data["trained"]
        if not isinstance(tr, dict) or any(tr.get(k) is None for k in ("seed", "global_step", "config")):
            raise TableError(
                f"{path}: has no training seed and step count (written by an older `uavlink eval`; "
                f"re-run it on the checkpoint)"
            )
        data["_path"] = str(path)
        out.append(data)
    return out


#: TrainConfig fields that do not make a different method: the seed (pooled over), where and how the
#: run was written, and what the other key parts already hold (worlds, step budget, derived sizes).
NOT_METHOD = frozenset(
    {
        "seed",
        "run_name",
        "out_dir",
        "progress",
        "torch_threads",
        "checkpoint_every",
        "total_steps",
        "num_updates",
        "batch_size",
        "minibatch_size",
        "num_uavs",
        "num_nodes",
        "comm",
        "obs",
    }
)


#: Row labels of the reference controllers (`uavlink eval --reference`), which are not trained.
REFERENCE_LABELS = {
    "greedy": "greedy heuristic (reference)",
    "replanner": "full-information MILP re-planner (reference)",
}


def method_overrides(config: dict[str, Any]) -> dict[str, Any]:
    """The hyperparameters where a run's stored config differs from its preset's current defaults."""
    from .config import upgrade_stored
    from .presets import make_config

    base = make_config(
        config["preset"],
        num_uavs=config["num_uavs"],
        num_nodes=config["num_nodes"],
        comm=config["comm"],
        obs=config["obs"],
    ).to_dict()
    # a config stored before a field existed ran with that field's legacy value (and older names map on)
    full = upgrade_stored(config)
    return {k: v for k, v in sorted(full.items()) if k not in NOT_METHOD and base.get(k) != v}


def episode_set(e: dict[str, Any]) -> str:
    """The episode set an eval JSON was scored on: its ``episode_set``, or for a file written before that
    field existed the set its first seed starts (``policy.eval_bound.episode_set_of``)."""
    from .eval_bound import episode_set_of

    if "episode_set" in e:
        return str(e["episode_set"])
    seeds = e.get("seeds") or [None]
    return episode_set_of(seeds[0])


def check_one_episode_set(evals: Sequence[dict[str, Any]]) -> str:
    """The one episode set of ``evals``; TableError naming a file of each set when they mix (a validation
    number, on which choices were made, must never sit beside a held-out test number as its equal)."""
    by_set: dict[str, str] = {}
    for e in evals:
        by_set.setdefault(episode_set(e), e.get("_path", "<eval>"))
    if len(by_set) > 1:
        named = ", ".join(f"{k} ({v})" for k, v in sorted(by_set.items()))
        raise TableError(f"one table holds one episode set, these evals mix {named}; table each set on its own")
    return next(iter(by_set), "validation")


def aggregate(evals: Sequence[dict[str, Any]]) -> list[Row]:
    """One Row per (method, eval world, training world, step budget), in first-seen order. The method
    is the preset plus any hyperparameter that differs from the preset's defaults, so seeds of one
    configuration pool and a tuning variant gets a row (and a label) of its own. The evals must share
    one episode set (``check_one_episode_set``)."""
    eset = check_one_episode_set(evals)
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for e in evals:
        tr = e["trained"]
        over = {} if tr.get("reference") else method_overrides(tr["config"])
        key = (
            e["preset"],
            e["num_uavs"],
            e["num_nodes"],
            e["comm"],
            e["obs"],
            tr.get("num_uavs"),
            tr.get("num_nodes"),
            tr.get("comm"),
            tr.get("obs"),
            tr.get("global_step"),
            json.dumps(over, sort_keys=True),
            e["episodes"],
            tuple(e.get("seeds", ())),
            bool(e.get("no_messages", False)),
        )
        groups.setdefault(key, []).append(e)
    rows = []
    for key, es in groups.items():
        preset, m, n, comm, obs, tm, tn, tc, to, steps, over = key[:11]
        over = json.loads(over)
        if over:
            preset += " (" + ", ".join(f"{k}={v}" for k, v in over.items()) + ")"
        if key[-1]:
            preset += ", links down at eval"
        if es[0]["trained"].get("reference"):
            preset = REFERENCE_LABELS.get(preset, preset)
        seeds = [int(e["trained"]["seed"]) for e in es]
        if len(set(seeds)) != len(seeds):
            dup = sorted(e["_path"] for e in es)
            raise TableError(f"the same training seed appears twice in one group: {dup}")
        trained = "" if (tm, tn, tc, to) == (m, n, comm, obs) else f"{tm}x{tn} {str(tc).upper()}+{str(to).upper()}"
        ratios = [e["milp_ratio"] for e in es if "milp_ratio" in e]
        rows.append(
            Row(
                preset=preset,
                num_uavs=m,
                num_nodes=n,
                comm=comm,
                obs=obs,
                trained=trained,
                steps=steps,
                seeds=tuple(seeds),
                coverage=_mean_std([e["coverage_mean"] for e in es]),
                overlap=_mean_std([e.get("overlap_rate", float("nan")) for e in es]),
                ratio=_mean_std(ratios) if len(ratios) == len(es) else None,
                bytes_per_step=sum(e.get("comm_bytes_per_step", 0.0) for e in es) / len(es),
                reference=bool(es[0]["trained"].get("reference", False)),
                episode_set=eset,
            )
        )
    return rows


def markdown(rows: Sequence[Row]) -> str:
    lines = [
        "| method | M | N | comm | obs | trained on | env steps | seeds | coverage | overlap | ratio to MILP | bytes/step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        steps = f"{r.steps / 1e6:g}M" if r.steps >= 1_000_000 else f"{r.steps / 1e3:g}k"
        seeds = ",".join(map(str, r.seeds))
        if r.reference:
            steps = seeds = "-"
        pm = lambda ms, r=r: f"{ms[0]:.3f} ± {ms[1]:.3f}" if len(r.seeds) > 1 else f"{ms[0]:.3f}"
        ratio = pm(r.ratio) if r.ratio else "-"
        lines.append(
            f"| {r.preset} | {r.num_uavs} | {r.num_nodes} | {r.comm.upper()} | {r.obs.upper()} | "
            f"{r.trained or 'same'} | {steps} | {seeds} | {pm(r.coverage)} | {r.overlap[0]:.3f} | "
            f"{ratio} | {r.bytes_per_step:.0f} |"
        )
    return "\n".join(lines)


# --- Tables in Markdown files -------------------------------------------------------------------
#
# A table in the docs is a block that names the `uavlink table` command that prints it:
#
#     <!-- uavlink table results/evals/ours_diff_5x10_rc_po_s*_eval.json results/evals/greedy_5x10_rc_po_eval.json -->
#     | method | M | ... |
#     <!-- end uavlink table -->
#
# The arguments are paths or glob patterns relative to the repository root, expanded in sorted order.
# A benchmark's table is a block over the JSON the benchmark wrote (see `json_table`):
#
#     <!-- json table results/bench/flight.json realtime vehicles sim_processes:"sim processes" -->
#     <!-- end json table -->
#
# The paper's table of `uavlink reproduce` is a block over its table.json (``reproduce_report.table_markdown``):
#
#     <!-- paper table results/paper/table.json -->
#     <!-- end paper table -->
#
# ``python -m policy.table --write`` regenerates every block from the committed JSON, and ``--check``
# (which the tests run) fails when a block differs from what its command prints, so no number in a
# table is ever typed by hand.

BLOCK_START = "<!-- uavlink table "
BLOCK_END = "<!-- end uavlink table -->"
JSON_START = "<!-- json table "
JSON_END = "<!-- end json table -->"

#: The Markdown files whose table blocks are generated, relative to the repository root.
DOC_GLOBS = ("README.md", "docs/**/*.md", "results/**/*.md", "experiments/**/*.md")


def expand(patterns: Sequence[str], root: Path) -> list[Path]:
    """The eval files a block names: each pattern's matches, sorted, in the order of the patterns."""
    out: list[Path] = []
    for pat in patterns:
        hits = sorted(Path(p) for p in _glob.glob(str(root / pat), recursive=True))
        if not hits:
            raise TableError(f"{pat}: matches no file under {root}")
        out.extend(h for h in hits if h not in out)
    return out


def render_block(args: str, root: Path) -> str:
    """What ``uavlink table ARGS`` prints, run from ``root``."""
    return markdown(aggregate(load_evals(expand(_shlex.split(args), root)))) + "\n"


def _lookup(row: Any, path: str) -> Any:
    for part in path.split("."):
        if isinstance(row, dict) and part in row:
            row = row[part]
        elif isinstance(row, list) and part.isdigit() and int(part) < len(row):
            row = row[int(part)]
        else:
            raise TableError(f"no field {path!r} in a row")
    return row


def json_table(args: str, root: Path) -> str:
    """A table of rows from a committed JSON file (a benchmark's ``--json`` output).

    ``FILE ROWS COLUMN...``: ROWS is the dotted path of the list of rows in the file (``.``: the whole
    file is one row); each COLUMN is
    ``path`` or ``path:header`` or ``path:header:format``, where format is a Python format spec
    (``.1f``, ``.1%``, ``,``)."""
    parts = _shlex.split(args)
    if len(parts) < 3:
        raise TableError(f"json table {args!r}: expected FILE ROWS COLUMN...")
    path, rows_at, cols = root / parts[0], parts[1], parts[2:]
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise TableError(f"{parts[0]}: cannot read JSON ({exc})") from None
    rows = [data] if rows_at == "." else _lookup(data, rows_at)
    if not isinstance(rows, list) or not rows:
        raise TableError(f"{parts[0]}: {rows_at!r} is not a list of rows")
    specs = []
    for c in cols:
        field, header, fmt = (c.split(":", 2) + ["", ""])[:3]
        specs.append((field, header or field, fmt))
    lines = ["| " + " | ".join(h for _, h, _ in specs) + " |", "|" + "---|" * len(specs)]
    for i, row in enumerate(rows):
        cells = []
        for field, _, fmt in specs:
            try:
                v = _lookup(row, field)
            except TableError as exc:
                raise TableError(f"{parts[0]}: row {i}: {exc}") from None
            try:
                numeric = isinstance(v, (int, float)) and not isinstance(v, bool)
                cells.append(format(v, fmt) if fmt and numeric else str(v))
            except ValueError as exc:  # a bad format spec, or a header with a ':' read as one
                raise TableError(f"{parts[0]}: column {field!r}: {exc}") from None
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


PAPER_START = "<!-- paper table "
PAPER_END = "<!-- end paper table -->"


def paper_table(args: str, root: Path) -> str:
    """The table.md of `uavlink reproduce` (``args``: its table.json), or a line saying it has not been run."""
    from .reproduce_report import readme_block

    return readme_block(root / args.strip())


#: (start marker, end marker, renderer) of each kind of generated block.
KINDS = (
    (BLOCK_START, BLOCK_END, render_block),
    (JSON_START, JSON_END, json_table),
    (PAPER_START, PAPER_END, paper_table),
)


def _regenerate_kind(text: str, root: Path, where: str, start: str, end: str, render) -> str:
    pattern = _re.compile(
        "^" + _re.escape(start) + r"(?P<args>.+?) -->\n(?P<body>.*?)^" + _re.escape(end) + "$",
        _re.MULTILINE | _re.DOTALL,
    )
    starts = len(_re.findall("^" + _re.escape(start), text, _re.MULTILINE))
    ends = len(_re.findall("^" + _re.escape(end) + "$", text, _re.MULTILINE))
    blocks = list(pattern.finditer(text))
    if not (len(blocks) == starts == ends):
        raise TableError(
            f"{where or 'text'}: {starts} table block start(s), {ends} end(s), "
            f"{len(blocks)} complete block(s); each '{start}...-->' line needs its own "
            f"'{end}' line"
        )
    out, last = [], 0
    for b in blocks:
        try:
            body = render(b["args"], root)
        except TableError as exc:
            line = text.count("\n", 0, b.start()) + 1
            raise TableError(f"{where}:{line}: {exc}") from None
        out += [text[last : b.start("body")], body]
        last = b.end("body")
    out.append(text[last:])
    return "".join(out)


def regenerate(text: str, root: Path, *, where: str = "") -> str:
    """``text`` with every generated block replaced by its command's output."""
    for start, end, render in KINDS:
        text = _regenerate_kind(text, root, where, start, end, render)
    return text


def doc_files(root: Path) -> list[Path]:
    files: set[Path] = set()
    for pat in DOC_GLOBS:
        files.update(Path(p) for p in _glob.glob(str(root / pat), recursive=True))
    return sorted(f for f in files if any(start in f.read_text() for start, _, _ in KINDS))


def main(argv: Sequence[str] | None = None) -> int:
    import argparse
    import sys

    p = argparse.ArgumentParser(
        prog="python -m policy.table",
        description="Regenerate the `uavlink table` blocks of the Markdown docs from the committed eval JSON.",
    )
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", action="store_true", help="rewrite every block that differs")
    mode.add_argument("--check", action="store_true", help="exit 1 naming each block that differs")
    p.add_argument(
        "files",
        nargs="*",
        type=Path,
        help=f"Markdown files (default: every file with a block among {', '.join(DOC_GLOBS)})",
    )
    p.add_argument("--root", type=Path, default=Path("."), help="repository root the block paths are relative to")
    args = p.parse_args(argv)
    files = args.files or doc_files(args.root)
    stale = []
    try:
        for f in files:
            old = f.read_text()
            new = regenerate(old, args.root, where=str(f))
            if new != old:
                stale.append(f)
                if args.write:
                    f.write_text(new)
    except (OSError, TableError) as exc:
        print(f"policy.table: {exc}", file=sys.stderr)
        return 2
    for f in stale:
        print(f"{'rewrote' if args.write else 'out of date'}: {f}", file=sys.stderr)
    if args.check and stale:
        print("run `python -m policy.table --write` to regenerate them", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
