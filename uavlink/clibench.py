"""``uavlink bench cli``: how fast the command line answers, each case in a fresh interpreter.

The cases are ``uavlink --help`` and one-line errors (a missing checkpoint, a missing animation
source, a missing mission), which should answer in at most ``TARGET_S`` on a quiet machine: no
command may import torch, scipy or matplotlib before it has work to do. Each case runs ``--repeat``
times as ``python -m uavlink ...``; the table gives the median wall time and the median CPU time of
the child (user + system; on a busy machine the CPU time is the closer estimate of a quiet one's
wall time). A benchmark, never a timed test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

TARGET_S = 0.5


def cases(tmp: Path) -> dict[str, list[str]]:
    """Name -> argv after ``uavlink``; every error case names a path that does not exist."""
    missing = tmp / "missing"
    return {
        "--help": ["--help"],
        "eval (no such checkpoint)": ["eval", str(missing / "latest.pt"), "--no-progress"],
        "animate (no such source)": ["animate", str(missing / "run"), "--out", str(tmp / "a.gif")],
        "launch (no such mission)": ["launch", str(missing / "mission.toml")],
    }


def time_once(argv: list[str]) -> tuple[float, float, int]:
    """(wall s, child CPU s, exit code) of one ``python -m uavlink ARGV`` in a fresh interpreter."""
    before = os.times()
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "uavlink", *argv], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False
    )
    wall = time.perf_counter() - t0
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return wall, cpu, proc.returncode


def run_bench(repeat: int) -> dict[str, Any]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="uavlink-bench-cli-") as tmp:
        for name, argv in cases(Path(tmp)).items():
            runs = [time_once(argv) for _ in range(repeat)]
            wall = statistics.median(r[0] for r in runs)
            cpu = statistics.median(r[1] for r in runs)
            rows.append(
                {
                    "case": name,
                    "argv": ["uavlink", *argv],
                    "exit_codes": sorted({r[2] for r in runs}),
                    "median_wall_s": wall,
                    "median_cpu_s": cpu,
                    "within_target": wall <= TARGET_S,
                }
            )
    return {"target_s": TARGET_S, "repeat": repeat, "python": sys.executable, "cases": rows}


def cmd_bench_cli(args: argparse.Namespace) -> int:
    if args.repeat < 1:
        print(f"uavlink bench cli: --repeat must be >= 1, got {args.repeat}", file=sys.stderr)
        return 2
    out = run_bench(args.repeat)
    if args.json:
        sys.stdout.write(json.dumps(out, sort_keys=True) + "\n")
        return 0
    print(f"{'case':<28} {'wall s':>8} {'cpu s':>8}  exit  <= {TARGET_S} s")
    for r in out["cases"]:
        print(
            f"{r['case']:<28} {r['median_wall_s']:>8.3f} {r['median_cpu_s']:>8.3f}  "
            f"{','.join(map(str, r['exit_codes'])):>4}  {'yes' if r['within_target'] else 'no'}"
        )
    print(f"(median of {args.repeat} fresh interpreters each)")
    return 0


def register(sub: Any) -> None:
    from uavlink.bench import bench_subparsers

    p = bench_subparsers(sub).add_parser(
        "cli",
        help="start-up time of uavlink --help and of one-line errors (fresh interpreters)",
        description=__doc__.split("\n\n", 1)[1].replace("``", ""),
    )
    p.add_argument("--repeat", type=int, default=5, help="fresh interpreters per case; the median is shown")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_bench_cli)
