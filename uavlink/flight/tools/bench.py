"""``uavlink bench flight``: the flight stack's benchmarks (design.md#targets; never a timed test).

(a) **Real time.** For each count M in ``--counts``: one host process (M autopilot_sim vehicles at
    speed-up 1, the world and the radio) and M agents, ``--agents-per-process`` of them per process
    (default: M split over two processes, one asyncio loop each; every agent keeps its own MAVLink and
    mesh sockets; the actor calls of a process' agents are batched, ``--batching off`` makes one call
    per agent, ``on,off`` runs both). The mission is RC+PO with M UAVs and 2M nodes on a square that
    keeps relay_5x10's densities (100 m * sqrt(M / 5)), the default mesh settings and full traces (tlogs, events, deliveries),
    flown for ``--seconds`` of mission time after the startup (takeoff, offboard, start positions).
    Measured over the mission steps, from the traces:

    * control-period jitter: |interval between an agent's consecutive setpoints - 100 ms| (agent wall
      clock), pooled over all agents;
    * telemetry-to-setpoint latency at the agent: the arrival of the LOCAL_POSITION_NED sample an agent
      used to the moment its setpoint left (monotonic clock of the agent), and from the sim reaching
      the period boundary (the boundary's time_boot_ms, stamped with the host's wall clock) to the
      setpoint (the agent's wall clock);
    * CPU per decision: every agent process' CPU from its first mission step to its last decision, over
      its decisions (telemetry, ticks, mesh, traces and the actor), and the actor calls' share;
    * missed steps (a mission step with no policy setpoint from an agent), mesh late/delivered, the
      sim's own tick overruns;
    * memory: per agent process VmRSS / Pss, and the marginal resident memory of one more agent in a
      process (its RSS after the run minus before the agents were made, per agent).

    A count runs "in real time" when the p99 jitter is <= 20 ms, at most 1 % of the steps are missed and
    at most 1 % of the sim's physics ticks overran.

(b) **Lockstep.** ``uavlink launch`` of relay_5x10 in lockstep (5 vehicles, 5 agents, one process per
    agent as the launcher does by default, then all 5 agents in one process): sim seconds per wall
    second over the whole flight (first to last period boundary) and per phase (startup = takeoff to
    the start positions, the mission, the landing), from the host's per-boundary wall stamps in
    world.jsonl; and over the host's whole life, which also counts the agent processes' start (torch
    import, actor load) before the first period.

The machine's cores may be shared with other work; every figure carries the load average it ran
under. Output: a table on stderr, or one JSON object on stdout with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from uavlink.flight.mission.model import DEFAULT_MISSION, load_mission
from uavlink.flight.protocol.ports import LAYOUT_TEXT
from uavlink.flight.runs.summary import read_jsonl
from uavlink.flight.tools.bench_realtime import (
    JITTER_LIMIT_MS,
    MISSED_LIMIT,
    OVERRUN_LIMIT,
    BenchError,
    loadavg,
    run_realtime,
)


def run_lockstep(
    mission_path: Path,
    checkpoint: Path | None,
    out: Path,
    port_base: int,
    agents_per_process: int = 1,
    duration_s: float | None = None,
) -> dict[str, Any]:
    """``uavlink launch MISSION --lockstep`` and its speed-up, whole flight and per phase."""
    cmd = [
        sys.executable,
        "-m",
        "uavlink",
        "launch",
        str(mission_path),
        "--lockstep",
        "--out",
        str(out),
        "--quiet",
        "--force",
        "--port-base",
        str(port_base),
        "--agents-per-process",
        str(agents_per_process),
    ]
    if checkpoint is not None:
        cmd += ["--checkpoint", str(checkpoint)]
    if duration_s is not None:
        cmd += ["--duration", str(duration_s)]
    load0 = loadavg()
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - t0
    if r.returncode != 0:
        raise BenchError(f"lockstep launch failed ({r.returncode}):\n{r.stderr[-2000:]}")
    host = json.loads((out / "host.json").read_text())
    world = read_jsonl(out / "world.jsonl")
    phases: dict[str, dict[str, Any]] = {}
    for name in ("startup", "mission", "done"):
        rows = [w for w in world if w["phase"] == name]
        if len(rows) >= 2:
            dsim = rows[-1]["t"] - rows[0]["t"]
            dwall = rows[-1]["wall_unix"] - rows[0]["wall_unix"]
            phases["landing" if name == "done" else name] = {
                "sim_s": round(dsim, 2),
                "wall_s": round(dwall, 3),
                "speedup": round(dsim / dwall, 2) if dwall > 0 else None,
            }
    if len(world) >= 2:  # the whole flight: first to last period boundary (after every process is up)
        dsim, dwall = world[-1]["t"] - world[0]["t"], world[-1]["wall_unix"] - world[0]["wall_unix"]
        phases["flight"] = {
            "sim_s": round(dsim, 2),
            "wall_s": round(dwall, 3),
            "speedup": round(dsim / dwall, 2) if dwall > 0 else None,
        }
    summary = json.loads((out / "summary.json").read_text())
    return {
        "vehicles": summary["num_uavs"],
        "agents_per_process": agents_per_process,
        "sim_s": round(host["sim_time_s"], 2),
        "host_wall_s": round(host["wall_s"], 2),
        "speedup_incl_process_start": round(host["sim_time_s"] / host["wall_s"], 2),
        "phases": phases,
        "launch_wall_s": round(wall, 2),
        "lockstep_guard_expiries": host["sim_stats"].get("lockstep_guard_expiries"),
        "coverage_mean": summary["coverage_mean"],
        "env_reference_coverage": summary.get("env_reference", {}).get("coverage_mean"),
        "loadavg_before": load0,
        "loadavg_after": loadavg(),
    }


def _default_checkpoint() -> Path:
    return load_mission(DEFAULT_MISSION).checkpoint_path()


def run(a: argparse.Namespace) -> int:
    err = sys.stderr
    counts = _parse_counts(a.counts, err)
    if counts is None:
        return 2
    ckpt = Path(a.checkpoint) if a.checkpoint else _default_checkpoint()
    if not ckpt.is_file():
        print(f"uavlink bench flight: checkpoint not found: {ckpt} (pass --checkpoint ACTOR.pt)", file=err)
        return 2
    root = Path(a.out) if a.out else Path("runs") / f"bench-flight-{time.strftime('%Y%m%d-%H%M%S')}"
    res: dict[str, Any] = {
        "checkpoint": str(ckpt),
        "cpus": os.cpu_count(),
        "seconds": a.seconds,
        "criteria": {
            "p99_jitter_ms_max": JITTER_LIMIT_MS,
            "missed_fraction_max": MISSED_LIMIT,
            "sim_overrun_fraction_max": OVERRUN_LIMIT,
        },
        "realtime": [],
        "lockstep": [],
        "out": str(root),
    }
    modes = [m.strip() for m in a.batching.split(",") if m.strip()]
    if not modes or any(m not in ("on", "off") for m in modes):
        print(f"uavlink bench flight: --batching takes on, off or on,off; got {a.batching!r}", file=err)
        return 2
    shards = _parse_shards(a.sim_processes, err)
    if shards is None:
        return 2
    rc = _realtime_sweep(a, counts if not a.no_realtime else [], modes, shards, ckpt, root, res, err)
    ok = [r["vehicles"] for r in res["realtime"] if r.get("real_time")]
    res["max_real_time_count"] = max(ok) if ok else 0
    rc = max(rc, _lockstep_runs([] if a.no_lockstep else [1, 5], a.port_base, ckpt, root, res, err))
    if a.json:
        print(json.dumps(res))
    else:
        print(f"largest real-time count: {res['max_real_time_count']} (of {counts}); traces in {root}", file=err)
    return rc


def _parse_counts(text: str, err: Any) -> list[int] | None:
    """``--counts``: comma-separated positive integers; None (and a one-line error on ``err``) otherwise."""
    try:
        counts = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        print(f"uavlink bench flight: --counts must be comma-separated integers, got {text!r}", file=err)
        return None
    if not counts or min(counts) < 1:
        print("uavlink bench flight: --counts needs positive integers", file=err)
        return None
    return counts


def _parse_shards(text: str, err: Any) -> list[int] | None:
    """``--sim-processes``: comma-separated whole numbers >= 0; None (and a one-line error) otherwise."""
    try:
        shards = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        shards = []
    if not shards or min(shards) < 0:
        print(
            f"uavlink bench flight: --sim-processes takes whole numbers >= 0, e.g. 0,2; got {text!r}",
            file=err,
        )
        return None
    return shards


def _realtime_sweep(
    a: argparse.Namespace,
    counts: list[int],
    modes: list[str],
    shards: list[int],
    ckpt: Path,
    root: Path,
    res: dict[str, Any],
    err: Any,
) -> int:
    """One real-time flight per count x batching mode x sim processes, appended to ``res["realtime"]``;
    returns 1 if any failed, else 0."""
    rc = 0
    for n in counts:
        for mode in modes:
            for k in shards:
                print(
                    f"bench flight: real time, {n} vehicles + {n} agents, batching {mode}, sim processes {k}, "
                    f"{a.seconds} s of mission ...",
                    file=err,
                    flush=True,
                )
                try:
                    r = run_realtime(
                        n,
                        a.seconds,
                        ckpt,
                        root / f"realtime-{n}-batch-{mode}-simproc-{k}",
                        a.port_base,
                        a.agents_per_process,
                        batching=mode == "on",
                        sim_processes=k,
                    )
                except BenchError as exc:
                    print(f"bench flight: {n} vehicles failed: {exc}", file=err)
                    res["realtime"].append(
                        {"vehicles": n, "batching": mode == "on", "sim_processes": k, "error": str(exc)[:2000]}
                    )
                    rc = 1
                    continue
                res["realtime"].append(r)
                print(_rt_line(r), file=err, flush=True)
    return rc


def _lockstep_runs(apps: list[int], port_base: int, ckpt: Path, root: Path, res: dict[str, Any], err: Any) -> int:
    """The lockstep relay_5x10 flight with each agents-per-process count, appended to ``res["lockstep"]``;
    returns 1 if any failed, else 0."""
    rc = 0
    for app in apps:
        print(f"bench flight: lockstep relay_5x10, {app} agent(s) per process ...", file=err, flush=True)
        try:
            r = run_lockstep(DEFAULT_MISSION, ckpt, root / f"lockstep-app{app}", port_base + 5000, app)
        except (BenchError, subprocess.TimeoutExpired) as exc:
            print(f"bench flight: lockstep failed: {exc}", file=err)
            res["lockstep"].append({"agents_per_process": app, "error": str(exc)[:2000]})
            rc = 1
            continue
        res["lockstep"].append(r)
        ph = r["phases"]
        print(
            f"  lockstep 5 vehicles, {app}/process: "
            + ", ".join(f"{k} {v['speedup']}x" for k, v in ph.items())
            + f"; {r['speedup_incl_process_start']}x with the processes' start ({r['sim_s']} sim s in "
            f"{r['host_wall_s']} s)" + f"; load {r['loadavg_before']}",
            file=err,
            flush=True,
        )
    return rc


def _rt_line(r: dict[str, Any]) -> str:
    j, lt, lb = r["jitter_ms"], r["latency_telemetry_rx_to_setpoint_ms"], r["latency_boundary_to_setpoint_ms"]
    mem = r["memory"]
    cpu = r.get("decision_cpu_ms") or {}
    return (
        f"  {r['vehicles']:>3} vehicles (batching {'on ' if r.get('batching', True) else 'off'}, "
        f"sim processes {r.get('sim_processes', 0)}, "
        f"{cpu.get('mean_rows_per_call')} rows/call): real time {'yes' if r['real_time'] else 'NO '}  "
        f"CPU/decision {cpu.get('all')} ms (actor {cpu.get('actor')} ms)  jitter p50/p99 "
        f"{j.get('p50')}/{j.get('p99')} ms  latency rx->sp p50/p99 {lt.get('p50')}/{lt.get('p99')} ms, "
        f"boundary->sp {lb.get('p50')}/{lb.get('p99')} ms  missed {r['steps_missed']}/{r['steps_expected']}  "
        f"sim overruns {r['sim_overrun_fraction']:.3f}  mesh late {r['mesh']['late_fraction']:.3f}  "
        f"Pss/agent {mem['pss_mib_per_agent']} MiB, +{mem['marginal_rss_kib_per_agent']} KiB RSS/agent  "
        f"cpu host {r['cpu_s']['host']} s agents {r['cpu_s']['agents']} s in {r['cpu_s']['wall_s']} s  "
        f"load {r['loadavg_before']}"
    )


def register(sub: Any) -> None:
    from uavlink.bench import bench_subparsers, plain_help

    p = bench_subparsers(sub).add_parser(
        "flight",
        help="flight stack: vehicles + agents in real time, latency, memory, lockstep speed-up",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout and nothing else")
    p.add_argument("--counts", default="10,25,50", help="vehicle (= agent) counts of the real-time runs")
    p.add_argument("--seconds", type=float, default=10.0, help="mission seconds per real-time run (after startup)")
    p.add_argument(
        "--agents-per-process",
        type=int,
        default=None,
        help="agents sharing one process/asyncio loop (default: each count split over 2 processes)",
    )
    p.add_argument("--checkpoint", default=None, help="exported actor (default: the relay_5x10 mission's)")
    p.add_argument("--out", default=None, help="folder for the runs' traces (default runs/bench-flight-<time>)")
    p.add_argument("--port-base", type=int, default=42000, help=f"first UDP port P (each run uses {LAYOUT_TEXT})")
    p.add_argument(
        "--batching",
        default="on",
        help="on: each agent process shares its agents' actor calls (the default); off: one call per "
        "agent; on,off: both, side by side for each count",
    )
    p.add_argument(
        "--sim-processes",
        default="0",
        help="vehicle processes of the host for the real-time runs, one run per value (0: in the host "
        "process); e.g. 0,2 to compare",
    )
    p.add_argument("--no-realtime", action="store_true", help="skip the real-time runs")
    p.add_argument("--no-lockstep", action="store_true", help="skip the lockstep runs")
    p.set_defaults(func=run)
