"""Clean against lossy MAVLink links: ``python experiments/lossy_link/run.py [--seeds 0 1 2] [--port-base P]``.

Flies ``relay_5x10`` and ``relay_5x10_lossy`` (20 % datagram loss each way, 100 +- 30 ms latency) in
lockstep for each flight seed, and writes ``experiments/lossy_link/lossy_link.json``: per seed the two
flights' coverage, the loss against the clean flight, the failsafes (all, and those the link did not
earn), and the datagrams the link dropped each way; then the means over the seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def fly(name: str, seed: int, run_dir: Path, port_base: int) -> dict:
    """A lockstep flight of the bundled mission ``name`` with its flight seed set to ``seed``: its summary."""
    from uavlink.flight.mission.catalog import find_mission
    from uavlink.flight.mission.model import load_mission
    from uavlink.flight.tools.fidelity import fly as fly_lockstep

    m = load_mission(find_mission(name))
    m = m.replace(seed=seed, checkpoint=str(m.checkpoint_path()), source="")
    return fly_lockstep(m, run_dir, None, port_base)


def row(seed: int, clean: dict, lossy: dict) -> dict:
    total = lossy["link"]["total"]
    return {
        "seed": seed,
        "clean_coverage": clean["coverage_mean"],
        "lossy_coverage": lossy["coverage_mean"],
        "coverage_loss": clean["coverage_mean"] - lossy["coverage_mean"],
        "failsafes": len(lossy["failsafes"]),
        "failsafes_not_from_link": lossy["failsafes_not_from_link"],
        "up_dropped_frac": total["up"]["dropped"] / max(total["up"]["datagrams"], 1),
        "down_dropped_frac": total["down"]["dropped"] / max(total["down"]["datagrams"], 1),
        "up_dropped": total["up"]["dropped"],
        "down_dropped": total["down"]["dropped"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--port-base", type=int, default=54000)
    ap.add_argument("--out", default=str(HERE / "lossy_link.json"))
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="uavlink-lossy-") as tmp:
        for seed in a.seeds:
            clean = fly("relay_5x10", seed, Path(tmp) / f"clean-s{seed}", a.port_base)
            lossy = fly("relay_5x10_lossy", seed, Path(tmp) / f"lossy-s{seed}", a.port_base)
            rows.append(row(seed, clean, lossy))
            print(json.dumps(rows[-1]), file=sys.stderr)
    keys = [k for k in rows[0] if k != "seed"]
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in keys}
    mean["coverage_loss_max"] = max(r["coverage_loss"] for r in rows)
    mean["failsafes_not_from_link_total"] = sum(r["failsafes_not_from_link"] for r in rows)
    Path(a.out).write_text(json.dumps({"seeds": a.seeds, "rows": rows, "mean": mean}, indent=2) + "\n")


if __name__ == "__main__":
    main()
