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
import math
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.flight.launch.runner import Runner
from uavlink.flight.launch.supervise import child_env
from uavlink.flight.mission.model import DEFAULT_MISSION, Mission, load_mission
from uavlink.flight.mission.writer import write_mission
from uavlink.flight.protocol.keys import agent_payload, host_payload, new_master_key
from uavlink.flight.protocol.mesh import mission_id_of
from uavlink.flight.protocol.plan import AGENT_MODULE, HOST_MODULE, AgentsPlan, HostPlan, ProcessPlan, RunPlan
from uavlink.flight.protocol.ports import LAYOUT_TEXT, port_layout
from uavlink.flight.runs.summary import read_jsonl

JITTER_LIMIT_MS = 20.0
MISSED_LIMIT = 0.01
OVERRUN_LIMIT = 0.01


class BenchError(RuntimeError):
    pass


def _pcts(xs: Any) -> dict[str, float]:
    a = np.asarray(list(xs), np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0}
    return {
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
        "n": int(a.size),
    }


def _loadavg() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def bench_area_m(num_uavs: int) -> float:
    """The side of the square that keeps relay_5x10's density (5 UAVs per 100 m x 100 m), at least 100 m."""
    return round(max(100.0, 100.0 * math.sqrt(num_uavs / 5.0)), 1)


def bench_mission(num_uavs: int, seconds: float, checkpoint: Path, altitude_m: float = 10.0) -> Mission:
    """The real-time benchmark's mission: M UAVs, 2M nodes at relay_5x10's densities (as the swarm
    missions), RC+PO, default channel, vehicle and mesh."""
    return Mission(
        name=f"bench_rt_{num_uavs}",
        description=f"uavlink bench flight: {num_uavs} vehicles + agents in real time",
        num_uavs=num_uavs,
        num_nodes=2 * num_uavs,
        comm="rc",
        obs="po",
        seed=0,
        altitude_m=altitude_m,
        duration_s=seconds,
        checkpoint=str(checkpoint.resolve()),
        world_overrides={"area_m": bench_area_m(num_uavs)},
    )


def _drain(proc: subprocess.Popen, q: queue.Queue) -> None:
    for line in proc.stdout:
        q.put(line)
    q.put(None)


def _wait_ready(host: Runner, q: queue.Queue, timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            line = q.get(timeout=0.5)
        except queue.Empty:
            if host.poll() is not None:
                break
            continue
        if line is None:
            break
        try:
            if json.loads(line).get("type") == "ready":
                return
        except ValueError:
            pass
    raise BenchError(f"{host.name} not ready (exit {host.poll()}):\n{host.log_tail()}")


def run_realtime(
    num_uavs: int,
    seconds: float,
    checkpoint: Path,
    out: Path,
    port_base: int,
    agents_per_process: int | None = None,
    altitude_m: float = 10.0,
    wall_limit_s: float | None = None,
    batching: bool = True,
    sim_processes: int = 0,
) -> dict[str, Any]:
    """Fly one real-time benchmark mission and analyse its traces (see the module docstring)."""
    out.mkdir(parents=True, exist_ok=True)
    mission_path = out / "mission.toml"
    write_mission(bench_mission(num_uavs, seconds, checkpoint, altitude_m), mission_path)
    mission = load_mission(mission_path)
    app = agents_per_process or max(1, math.ceil(num_uavs / 2))
    limit = wall_limit_s or (120.0 + 4.0 * seconds)
    plan = _realtime_plan(num_uavs, mission_path, out, port_base, app, limit, batching, sim_processes)
    plan_file = out / "run.json"
    plan_file.write_text(json.dumps({"plan": plan.to_dict()}))
    load0 = _loadavg()
    t0 = time.monotonic()
    n_runners = _fly(plan, plan_file, out, mission_id_of(mission.name, mission.seed), limit)
    res = analyse_realtime(out, mission)
    res.update(
        {
            "batching": batching,
            "sim_processes": sim_processes,
            "agents_per_process": app,
            "agent_processes": n_runners - 1,
            "loadavg_before": load0,
            "loadavg_after": _loadavg(),
            "bench_wall_s": round(time.monotonic() - t0, 1),
        }
    )
    return res


def _realtime_plan(
    num_uavs: int,
    mission_path: Path,
    out: Path,
    port_base: int,
    app: int,
    limit: float,
    batching: bool,
    sim_processes: int,
) -> RunPlan:
    """The run plan of a real-time benchmark: one host, the agents in groups of ``app`` per process."""
    groups = [tuple(range(k, min(k + app, num_uavs))) for k in range(0, num_uavs, app)]
    return RunPlan(
        str(mission_path.resolve()),
        str(out),
        speedup=1.0,
        port_base=port_base,
        host=HostPlan(max_wall_s=limit, sim_processes=sim_processes, exit_at_done=True),
        agents=AgentsPlan(mav_base_port=port_layout(port_base).mav_remote, batch=batching),
        processes=(
            ProcessPlan(f"host ({num_uavs} vehicles, world, radio)", HOST_MODULE, (), "logs/host.log"),
            *(
                ProcessPlan(f"agents {g[0]}..{g[-1]}", AGENT_MODULE, g, f"logs/agent-{g[0]}-{g[-1]}.log")
                for g in groups
            ),
        ),
    )


def _fly(plan: RunPlan, plan_file: Path, out: Path, mission_id: Any, limit: float) -> int:
    """Start the host, then the agents once it is ready; wait for the host to end the mission and stop
    everything. Returns how many processes were started; BenchError if the host fails or overruns."""
    env = child_env()
    master = new_master_key()
    hp = plan.processes[0]
    host = Runner(
        hp.name, plan.argv(hp, plan_file), out / hp.log, env, pipe_stdout=True, key_payload=host_payload(master)
    )
    runners = [host]
    try:
        host.start()
        q: queue.Queue = queue.Queue()
        threading.Thread(target=_drain, args=(host.proc, q), daemon=True).start()
        _wait_ready(host, q)
        for ap in plan.processes[1:]:
            r = Runner(
                ap.name,
                plan.argv(ap, plan_file),
                out / ap.log,
                env,
                key_payload=agent_payload(master, mission_id, list(ap.uavs)),
            )
            runners.append(r.start())
        if host.wait(limit + 10.0) is None:
            raise BenchError(f"{host.name} still running after {limit + 10.0:.0f} s:\n{host.log_tail()}")
        for r in runners[1:]:
            if r.wait(20.0) is None:
                r.stop(2.0)
        if host.proc.returncode != 0:
            raise BenchError(f"{host.name} exited with {host.proc.returncode}:\n{host.log_tail()}")
    finally:
        for r in runners:
            r.stop(3.0)
    return len(runners)


def analyse_realtime(out: Path, mission: Any) -> dict[str, Any]:
    host = json.loads((out / "host.json").read_text())
    world = [r for r in read_jsonl(out / "world.jsonl") if r.get("phase") == "mission" and r["step"] >= 0]
    boundary = {r["step"]: r["wall_unix"] for r in world}  # policy steps 0 .. T-1
    n_steps = host["world"]["steps"]  # policy steps 0 .. T-1 were commanded
    m = mission.num_uavs
    per_uav = _events_per_uav(out, m)
    jitter, tel_lat, bnd_lat, done = _step_timing(per_uav, boundary, n_steps, mission.world.dt_s)
    walls = [boundary[k] for k in sorted(boundary)]
    sim_period_jitter = [abs(b - a - mission.world.dt_s) * 1000.0 for a, b in zip(walls, walls[1:])]
    expected = m * n_steps
    missed = expected - done
    stats = host.get("sim_stats", {})
    overrun_frac = stats.get("overruns", 0) / max(1, stats.get("ticks", 1))
    agents = [json.loads(p.read_text()) for p in sorted((out / "logs").glob("agent-*.json"))]
    procs = [json.loads(p.read_text()) for p in sorted((out / "logs").glob("proc-agents-*.json"))]
    late = host["radio"].get("late", 0) + sum(a["mesh"]["late"] for a in agents)
    delivered = host["radio"].get("delivered", 0)
    jit = _pcts(jitter)
    res = {
        "vehicles": m,
        "agents": m,
        "nodes": mission.num_nodes,
        "mission_steps": n_steps,
        "jitter_ms": jit,
        "sim_period_jitter_ms": _pcts(sim_period_jitter),
        "latency_telemetry_rx_to_setpoint_ms": _pcts(tel_lat),
        "latency_boundary_to_setpoint_ms": _pcts(bnd_lat),
        "steps_expected": expected,
        "steps_missed": missed,
        "missed_fraction": round(missed / max(1, expected), 4),
        "agent_overruns": sum(a.get("overruns", 0) for a in agents),
        "sim_ticks": stats.get("ticks"),
        "sim_overruns": stats.get("overruns"),
        "sim_overrun_fraction": round(overrun_frac, 4),
        "sim_p99_tick_lateness_ms": round(1000.0 * stats.get("p99_lateness_s", 0.0), 3),
        "mesh": {
            "sent": host["radio"].get("sent", 0),
            "delivered": delivered,
            "late": late,
            "dropped_snr": host["radio"].get("dropped_snr", 0),
            "late_fraction": round(late / max(1, late + delivered), 4),
        },
        "memory": _memory(procs, m),
        "cpu_s": {
            "host": round(host.get("cpu_s", 0.0), 2),
            "agents": round(sum(p["cpu_s"] for p in procs), 2),
            "wall_s": round(host.get("wall_s", 0.0), 2),
        },
        "coverage_mean": host["world"].get("coverage_mean"),
        "area_m": mission.world.area_m,
    }
    res["decision_cpu_ms"] = _decision_cpu_ms(procs)
    res["real_time"] = bool(
        jit.get("n", 0) > 0
        and jit["p99"] <= JITTER_LIMIT_MS
        and res["missed_fraction"] <= MISSED_LIMIT
        and overrun_frac <= OVERRUN_LIMIT
    )
    return res


def _events_per_uav(out: Path, m: int) -> dict[int, list[dict[str, Any]]]:
    """The agents' policy-step events (the ones stamped with a wall time), per UAV."""
    per_uav: dict[int, list[dict[str, Any]]] = {i: [] for i in range(m)}
    for path in sorted((out / "logs").glob("events-*.jsonl")):
        for e in read_jsonl(path):
            if "step" in e and "wall_unix" in e:
                per_uav[e["uav"]].append(e)
    return per_uav


def _step_timing(
    per_uav: dict[int, list[dict[str, Any]]], boundary: dict[int, float], n_steps: int, dt_s: float
) -> tuple[list[float], list[float], list[float], int]:
    """Setpoint jitter between consecutive steps, telemetry-to-setpoint and boundary-to-setpoint latency
    (all ms), and how many commanded steps the agents did. Sorts each UAV's events by step."""
    jitter, tel_lat, bnd_lat = [], [], []
    done = 0
    for evs in per_uav.values():
        evs.sort(key=lambda e: e["step"])
        done += len({e["step"] for e in evs if e["step"] < n_steps})
        for a, b in zip(evs, evs[1:]):
            if b["step"] == a["step"] + 1:
                jitter.append(abs(b["wall_unix"] - a["wall_unix"] - dt_s) * 1000.0)
        for e in evs:
            if e.get("tel_to_sp_ms") is not None:
                tel_lat.append(e["tel_to_sp_ms"])
            if e["step"] in boundary:
                bnd_lat.append((e["wall_unix"] - boundary[e["step"]]) * 1000.0)
    return jitter, tel_lat, bnd_lat, done


def _memory(procs: list[dict[str, Any]], m: int) -> dict[str, Any]:
    """The agent processes' memory: RSS per process, PSS per agent, RSS the agents added per agent."""
    marginal = [
        (p["vmrss_kib"] - p["vmrss_kib_before_agents"]) / len(p["uavs"])
        for p in procs
        if p.get("vmrss_kib") and p.get("vmrss_kib_before_agents")
    ]
    return {
        "agent_processes": len(procs),
        "vmrss_mib_per_process": [round(p.get("vmrss_kib", 0) / 1024, 1) for p in procs],
        "pss_mib_per_agent": round(sum(p.get("pss_kib", 0) for p in procs) / 1024 / max(1, m), 2),
        "marginal_rss_kib_per_agent": round(float(np.mean(marginal)), 1) if marginal else None,
    }


def _decision_cpu_ms(procs: list[dict[str, Any]]) -> dict[str, Any]:
    """CPU per decision from the agent processes' batching counters."""
    bat = [p.get("batching") or {} for p in procs]
    decisions = sum(b.get("decisions", 0) for b in bat)
    calls = sum(b.get("calls", 0) for b in bat)
    return {
        # every agent process' CPU over the mission, per decision (telemetry, ticks, mesh, traces, actor)
        "all": round(1000.0 * sum(b.get("mission_cpu_s", 0.0) for b in bat) / decisions, 3) if decisions else None,
        "actor": round(1000.0 * sum(b.get("actor_cpu_s", 0.0) for b in bat) / decisions, 3) if decisions else None,
        "mean_rows_per_call": round(sum(b.get("rows", 0) for b in bat) / calls, 2) if calls else None,
    }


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
    load0 = _loadavg()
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
        "loadavg_after": _loadavg(),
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
