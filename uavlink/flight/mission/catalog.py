"""The bundled missions by name: ``uavlink missions`` lists them, ``uavlink launch NAME`` finds one.

A launch argument is a mission file when that path exists; otherwise a bundled mission's name
(``agent_failure``, or ``agent_failure.toml``), so ``uavlink launch agent_failure`` works from any
folder, in a checkout or an installed package.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from uavlink.flight.mission.model import MISSIONS_DIR, MissionError, load_mission, shipped_missions


class MissionNotFound(LookupError):
    """Neither a mission file nor the name of a bundled mission."""


def bundled_names() -> list[str]:
    return [p.stem for p in shipped_missions()]


def find_mission(arg: str | Path) -> Path:
    path = Path(arg)
    if path.is_file():
        return path
    name = path.name[:-5] if path.name.endswith(".toml") else path.name
    bundled = MISSIONS_DIR / f"{name}.toml"
    if path.parent == Path(".") and bundled.is_file():
        return bundled
    raise MissionNotFound(
        f"no mission file {arg} and no bundled mission named {name!r} "
        f"(bundled: {', '.join(bundled_names())}; `uavlink missions` describes them)"
    )


def describe(path: Path) -> dict[str, Any]:
    try:
        m = load_mission(path)
    except (MissionError, OSError) as exc:
        return {"name": path.stem, "file": str(path), "error": str(exc)}
    return {
        "name": m.name,
        "file": str(path),
        "num_uavs": m.num_uavs,
        "num_nodes": m.num_nodes,
        "comm": m.comm,
        "obs": m.obs,
        "seed": m.seed,
        "duration_s": m.duration_s,
        "events": len(m.events),
        "description": m.description,
        "checkpoint": str(m.checkpoint_path()),
        "checkpoint_exists": m.checkpoint_path().is_file(),
    }


def run(args: Any) -> int:
    rows = [describe(p) for p in shipped_missions()]
    if args.json:
        print(json.dumps({"missions_dir": str(MISSIONS_DIR), "missions": rows}))
        return 0
    print(f"bundled missions ({MISSIONS_DIR}); fly one with `uavlink launch NAME`:")
    for r in rows:
        if "error" in r:
            print(f"  {r['name']:<18} (invalid: {r['error']})")
            continue
        print(
            f"  {r['name']:<18} {r['num_uavs']}x{r['num_nodes']} {r['comm'].upper()}+{r['obs'].upper()}, "
            f"{r['duration_s']:g} s, seed {r['seed']}, {r['events']} event(s): {r['description']}"
            + ("" if r["checkpoint_exists"] else f"  [actor missing: {r['checkpoint']}]")
        )
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser(
        "missions",
        help="list the bundled missions, a line each (launch takes a name or a path)",
        description="List the bundled missions. `uavlink launch NAME` flies one by name; a path "
        "to any mission TOML works too (README: Missions and run directories).",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)
