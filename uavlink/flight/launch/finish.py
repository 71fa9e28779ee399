"""The third step of ``uavlink launch``: check what the processes left, summarise, set the exit code.

Exit codes (the module docstring of :mod:`uavlink.flight.launch.launch` states them all): 130 when the
run was interrupted, whatever else happened; 4 when an agent failed (a non-zero exit, no result, or a
kill the mission did not script); 5 when the host failed; on the vehicle side of a split launch 3 or
4 when the host gave up on its agents.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from uavlink.flight.agent.decision import Actor
from uavlink.flight.mission.model import Mission
from uavlink.flight.runs.summary import build_summary, drop_event_parts, merge_events, plot_summary

EXIT_INTERRUPTED = 130


def finish(out: Path, role: str, mission: Mission, actor: Actor, rc: int, interrupted: bool, err: Any) -> int:
    """Summarise the run directory; the launch's exit code."""
    if interrupted:
        rc = EXIT_INTERRUPTED
    if role == "agents":
        return _finish_agents_side(out, mission, rc, interrupted, err)
    if not (out / "host.json").exists():
        print(f"uavlink launch: no host.json in {out}: nothing to summarise", file=err)
        return rc or 5
    if role == "vehicles":
        rc = _check_vehicle_side(out, rc, interrupted, err)
    elif not interrupted:
        rc = _check_agent_results(out, mission, err) or rc
    s = build_summary(out, mission, actor, interrupted)
    drop_event_parts(out)
    try:
        plot_summary(out, mission)
    except Exception as exc:  # noqa: BLE001 - the PNG is a convenience; the JSON is the record
        print(f"uavlink launch: summary.png not written: {exc}", file=err)
    ref = s.get("env_reference", {}).get("coverage_mean")
    print(
        f"uavlink launch: {mission.name}: {s['steps']} steps, coverage {s['coverage_mean']:.3f}"
        + (f" (env reference {ref:.3f})" if ref is not None else "")
        + f", mesh delivered {s['mesh']['delivered']} / dropped_snr {s['mesh']['dropped_snr']}"
        + f", interrupted {s['interrupted']}; wrote {out}",
        file=err,
    )
    if role == "vehicles" and s["steps"]:
        print(
            f"uavlink launch: the agents' traces are on their side; `uavlink merge {out} AGENTS_DIR --out RUN_DIR` "
            f"joins the two into one run directory",
            file=err,
        )
    return rc


SPLIT_ENDINGS = {"no_agents": 3, "agents_lost": 4, "agents_left": 4}
"""host.json "ended" of a vehicle side that gave up on its agents, and the launcher's exit code for it."""


def _check_vehicle_side(out: Path, rc: int, interrupted: bool, err: Any) -> int:
    """The vehicle side's exit code: the host's own failures as usual (5), but a host that gave up on its
    agents (liveness.VehicleWatch) is 3 (they never came) or 4 (they were lost or left), with its reason."""
    ended = json.loads((out / "host.json").read_text()).get("ended")
    if ended in SPLIT_ENDINGS and not interrupted:
        print(f"uavlink launch: the vehicle side ended without its agents ({ended}); host.log says why", file=err)
        return SPLIT_ENDINGS[ended]
    return rc


def _finish_agents_side(out: Path, mission: Mission, rc: int, interrupted: bool, err: Any) -> int:
    """The agents side writes what it has (logs/agent-<i>.json, events.jsonl); the summary needs the vehicle
    side's traces too (``uavlink merge``)."""
    if not interrupted:
        scripted = {e.uav for e in mission.events if e.action in ("kill_agent", "kill_vehicle")}
        rc = _check_agent_results(out, mission, err, scripted, remote_host=True) or rc
    decisions = len([e for e in merge_events(out) if "step" in e])
    print(
        f"uavlink launch: agents side of {mission.name}: {decisions} decisions, interrupted {interrupted}; "
        f"wrote {out}"
        + (
            f". `uavlink merge VEHICLES_DIR {out} --out RUN_DIR` joins it with the vehicle side's "
            f"traces and builds the summary"
            if decisions
            else ""
        ),
        file=err,
    )
    return rc


def _check_agent_results(
    out: Path, mission: Mission, err: Any, scripted: set[int] | None = None, remote_host: bool = False
) -> int:
    """An agent that stopped without the mission saying so is a failure, even when its process exited 0
    (e.g. it obeyed a kill the mission did not script). Returns 4 when one did, else 0. ``scripted``: the
    agents the mission kills (default: host.json's record of them)."""
    if scripted is None:
        host = json.loads((out / "host.json").read_text())
        scripted = set(host.get("scripted_kills", []))
    bad = []
    for i in range(mission.num_uavs):
        f = out / "logs" / f"agent-{i}.json"
        if not f.exists():
            bad.append(f"agent {i} wrote no result")
            continue
        res = json.loads(f.read_text())
        if res.get("killed") and i not in scripted:
            bad.append(f"agent {i} stopped on a kill the mission did not script")
        elif not res.get("killed") and not res.get("finished"):
            why = res.get("error")
            if why is None and remote_host:
                why = "none here: the vehicle side ended the flight before this agent landed (see its host.log)"
            bad.append(f"agent {i} did not finish (phase {res.get('phase')}, error {why})")
    for b in bad:
        print(f"uavlink launch: {b}", file=err)
    return 4 if bad else 0
