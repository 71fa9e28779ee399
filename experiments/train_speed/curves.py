"""The training curves of runs side by side, as a Markdown table: per progress CSV, the mean of a few
columns over windows of updates, and the last row's env-steps/s and training time. Run from the
repository root:
    python experiments/train_speed/curves.py CSV [CSV ...] [--windows 101-200,264-313]
"""

import argparse
import csv
from pathlib import Path

COLUMNS = {
    "charts/episode_coverage": ("episode coverage", 3),
    "charts/action_std": ("action std", 3),
    "losses/entropy": ("entropy", 3),
    "losses/approx_kl": ("approx KL", 4),
    "losses/clipfrac": ("clip frac", 3),
    "losses/explained_variance": ("expl. var.", 2),
}


def windows(text: str) -> list[tuple[int, int]]:
    """'1-50,100-200' -> [(1, 50), (100, 200)] (updates, inclusive)."""
    out = []
    for part in text.split(","):
        lo, sep, hi = part.partition("-")
        if not sep or not lo.isdigit() or not hi.isdigit() or int(lo) > int(hi):
            raise argparse.ArgumentTypeError(f"expected windows like 1-50,100-200, got {text!r}")
        out.append((int(lo), int(hi)))
    return out


def window_mean(rows: list[dict[str, str]], column: str, lo: int, hi: int) -> float | None:
    xs = [float(r[column]) for r in rows if lo <= int(r["update"]) <= hi and r[column] not in ("", "nan")]
    return sum(xs) / len(xs) if xs else None


def table(paths: list[Path], wins: list[tuple[int, int]]) -> str:
    head = ["run", "updates", "sps (last row)", "train s"]
    head += [f"{name} {lo}-{hi}" for name, _ in COLUMNS.values() for lo, hi in wins]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for path in paths:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            raise SystemExit(f"{path}: no rows")
        last = rows[-1]
        cells = [path.name.removesuffix("_progress.csv"), last["update"], f"{float(last['charts/sps']):,.0f}"]
        cells.append(f"{float(last['time_s']):.0f}")
        for column, (_, digits) in COLUMNS.items():
            for lo, hi in wins:
                v = window_mean(rows, column, lo, hi)
                cells.append("-" if v is None else f"{v:.{digits}f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csvs", nargs="+", type=Path, help="progress.csv files")
    ap.add_argument("--windows", type=windows, default=windows("101-200,264-313"), help="update windows")
    args = ap.parse_args()
    print(table(args.csvs, args.windows))


if __name__ == "__main__":
    main()
