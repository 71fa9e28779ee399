"""Learning curves from the trainer's progress CSVs (``uavlink plot-curves``)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path


def read_progress(path: str | Path) -> dict[str, list[float]]:
    """A progress.csv as columns of floats (empty cells are NaN).

    ``uavlink train --resume`` appends to the CSV from the checkpoint's step, so a run stopped after
    its last checkpoint logs some steps twice. The later rows win: they are the updates that the
    final checkpoint comes from; the earlier ones were discarded with the stopped process."""
    rows: list[dict[str, float]] = []
    with open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row = {}
            for k, v in raw.items():
                try:
                    row[k] = float(v) if v not in ("", None) else math.nan
                except ValueError:
                    row[k] = math.nan
            step = row.get("global_step", math.nan)
            while rows and not math.isnan(step) and rows[-1].get("global_step", -math.inf) >= step:
                rows.pop()
            rows.append(row)
    if not rows:
        raise ValueError(f"{path}: no rows")
    return {k: [r.get(k, math.nan) for r in rows] for k in rows[0]}


def smooth(y: Sequence[float], window: int) -> list[float]:
    """Trailing moving average over the last ``window`` finite values."""
    out, buf = [], []
    for v in y:
        if not math.isnan(v):
            buf.append(v)
            buf = buf[-window:]
        out.append(sum(buf) / len(buf) if buf else math.nan)
    return out


def group_runs(
    csvs: Sequence[str | Path], labels: Sequence[str], metric: str, window: int
) -> list[tuple[str, list[float], list[list[float]]]]:
    """(label, x in millions of env steps, smoothed y of each run) per label, in first-seen order.
    CSVs that share a label (seeds of one setting) are cut to the steps they all reached."""
    groups: dict[str, list[tuple[list[float], list[float]]]] = {}
    for path, label in zip(csvs, labels):
        cols = read_progress(path)
        if metric not in cols:
            raise ValueError(f"{path}: no column {metric!r} (has {sorted(cols)})")
        groups.setdefault(label, []).append((cols["global_step"], smooth(cols[metric], window)))
    out = []
    for label, runs in groups.items():
        steps = runs[0][0]
        if any(r[0][: len(steps)] != steps[: len(r[0])] for r in runs[1:]):
            raise ValueError(f"the runs labelled {label!r} log at different env steps (different batch sizes?)")
        n = min(len(r[0]) for r in runs)
        out.append((label, [x / 1e6 for x in steps[:n]], [r[1][:n] for r in runs]))
    return out


def plot_curves(
    csvs: Sequence[str | Path],
    labels: Sequence[str] | None,
    out: str | Path,
    metric: str = "charts/episode_coverage",
    window: int = 5,
    hlines: Sequence[tuple[str, float]] = (),
    title: str = "",
) -> Path:
    """One line per label of ``metric`` against env steps (smoothed over ``window`` updates), plus
    labelled horizontal reference lines (e.g. the MILP bound), written as a PNG to ``out``.

    CSVs given the same label are seeds of one setting: they are drawn as their mean, with a band
    from the lowest to the highest seed, and the label gets "(n seeds)"."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(labels) if labels else [Path(c).stem for c in csvs]
    if len(labels) != len(csvs):
        raise ValueError(f"{len(csvs)} CSVs but {len(labels)} labels")
    groups = group_runs(csvs, labels, metric, window)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for label, x, ys in groups:
        if len(ys) == 1:
            ax.plot(x, ys[0], label=label, lw=1.8)
            continue
        mean = [sum(col) / len(col) for col in zip(*ys)]
        (line,) = ax.plot(x, mean, label=f"{label} ({len(ys)} seeds)", lw=1.8)
        ax.fill_between(
            x, [min(c) for c in zip(*ys)], [max(c) for c in zip(*ys)], color=line.get_color(), alpha=0.2, lw=0
        )
    for i, (label, value) in enumerate(hlines):
        ax.axhline(value, ls="--", lw=1.0, color=f"C{len(groups) + i}", label=label)
    ax.set_xlabel("env steps (millions)")
    ax.set_ylabel(metric.split("/")[-1].replace("_", " ") + " (stochastic policy, training envs)")
    ax.set_title(title or "5x10 RC+PO learning curves")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
