"""``uavlink merge VEHICLES_DIR AGENTS_DIR --out RUN_DIR``: the two halves of a split launch as one run.

A launch split across machines (README "Flying across machines") leaves two run directories: the
vehicle side's (tlogs, world.jsonl, deliveries.jsonl, host.json, logs/host.log, and a summary.json
without the agents' counters) and the agents side's (logs/agent-<i>.json, logs/events-<i>.jsonl,
events.jsonl). Copy one to the other's machine, then merge: RUN_DIR is then an ordinary run directory
(summary.json and summary.png built from both halves) that ``replay``, ``animate`` and the trace checks
read. The two must be one flight: their run.json files carry the same ``key_id`` (a public name of the
run's mesh key), or the merge refuses.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any


class MergeError(Exception):
    """The two directories are not the two halves of one split flight (one line, for stderr)."""


def _run_json(d: Path, role: str) -> dict[str, Any]:
    f = d / "run.json"
    try:
        run = json.loads(f.read_text())
    except (OSError, ValueError):
        raise MergeError(f"{d}: no readable run.json (not a `uavlink launch` run directory)") from None
    if run.get("role") != role:
        flag = "--vehicles-only" if role == "vehicles" else "--agents-only"
        raise MergeError(
            f"{d}: not the {role} side of a split launch (run.json role {run.get('role')!r}; "
            f"expected a `uavlink launch {flag}` run)"
        )
    return run


def merge_runs(
    vehicles: Path, agents: Path, out: Path, force: bool = False, checkpoint: str | None = None
) -> dict[str, Any]:
    from uavlink.flight.agent.decision import Actor
    from uavlink.flight.mission.model import MissionError, load_mission, with_actor_profile
    from uavlink.flight.runs.summary import build_summary, drop_event_parts, plot_summary
    from uavlink.flight.runs.traces import existing_run

    vrun, arun = _run_json(vehicles, "vehicles"), _run_json(agents, "agents")
    if not vrun.get("key_id") or vrun.get("key_id") != arun.get("key_id"):
        raise MergeError(
            f"{vehicles} and {agents} are not one flight: their run.json key_id differ "
            f"({vrun.get('key_id')} / {arun.get('key_id')})"
        )
    if not (vehicles / "host.json").is_file():
        raise MergeError(f"{vehicles}: no host.json (the vehicle side did not finish writing its traces)")
    if not list((agents / "logs").glob("agent-*.json")):
        raise MergeError(f"{agents}: no logs/agent-<i>.json (the agents side wrote no results)")
    out = Path(out)
    if out.resolve() in (vehicles.resolve(), agents.resolve()):
        raise MergeError("--out must be a new directory, not one of the two halves")
    held = existing_run(out)
    if held and not force:
        raise MergeError(f"{out} already holds a run ({held}); pass --force to overwrite it")
    mission = load_mission(agents / "mission.toml")
    ckpt = Path(checkpoint) if checkpoint else mission.checkpoint_path()
    actor = Actor(ckpt)
    if actor.digest != arun.get("actor_digest"):
        raise MergeError(
            f"{ckpt} is not the actor the agents flew (digest {actor.digest[:12]}, run.json "
            f"{str(arun.get('actor_digest'))[:12]}); pass --checkpoint with the original"
        )
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    for f in vehicles.iterdir():
        if f.is_file() and f.name not in ("mesh.key", "run.json", "events.jsonl", "summary.json", "summary.png"):
            shutil.copy2(f, out / f.name)
    for f in (vehicles / "logs").glob("*"):
        shutil.copy2(f, out / "logs" / f.name)
    for f in (agents / "logs").glob("*"):
        shutil.copy2(f, out / "logs" / f.name)
    # the mission as the agents flew it: its checkpoint is the actor that made the decisions
    shutil.copy2(agents / "mission.toml", out / "mission.toml")
    (out / "run.json").write_text(
        json.dumps(
            {**arun, "role": "merged", "vehicles_run": vrun, "merged_from": [str(vehicles), str(agents)]}, default=str
        )
    )
    try:
        mission = with_actor_profile(load_mission(out / "mission.toml"), actor.obs_profile, str(ckpt))
    except MissionError as exc:
        raise MergeError(f"{out}/mission.toml: {exc}") from None
    host = json.loads((out / "host.json").read_text())
    s = build_summary(out, mission, actor, bool(host.get("interrupted")))
    drop_event_parts(out)
    try:
        plot_summary(out, mission)
    except Exception as exc:  # noqa: BLE001 - the PNG is a convenience; the JSON is the record
        print(f"uavlink merge: summary.png not written: {exc}", file=sys.stderr)
    return s


def _cmd(a: Any) -> int:
    from uavlink.flight.agent.decision import ActorLoadError

    try:
        s = merge_runs(Path(a.vehicles_dir), Path(a.agents_dir), Path(a.out), a.force, a.checkpoint)
    except (MergeError, ActorLoadError, OSError) as exc:
        print(f"uavlink merge: {exc}", file=sys.stderr)
        return 2
    ref = s.get("env_reference", {}).get("coverage_mean")
    print(
        f"uavlink merge: {s['mission']}: {s['steps']} steps, coverage {s['coverage_mean']:.3f}"
        + (f" (env reference {ref:.3f})" if ref is not None else "")
        + f", {s['setpoints_policy']} policy setpoints; wrote {a.out}",
        file=sys.stderr,
    )
    return 0


def register(sub: Any) -> None:
    from uavlink.helpfmt import DefaultsHelpFormatter as d

    p = sub.add_parser(
        "merge",
        help="join the two run directories of a launch split across machines",
        formatter_class=d,
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument("vehicles_dir", help="the run directory of `uavlink launch --vehicles-only`")
    p.add_argument("agents_dir", help="the run directory of `uavlink launch --agents-only`")
    p.add_argument("--out", required=True, help="the merged run directory (new)")
    p.add_argument("--force", action="store_true", help="overwrite --out when it already holds a run")
    p.add_argument(
        "--checkpoint",
        default=None,
        help="the actor the agents flew, when its path in the agents' mission.toml is not on this machine",
    )
    p.set_defaults(func=_cmd)
