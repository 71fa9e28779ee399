"""The real-time half of ``uavlink bench flight``: fly M vehicles and M agents at speed-up 1 and measure
control-period jitter, telemetry-to-setpoint latency, CPU per decision, missed steps and memory from
the run's traces (the measures are described in :mod:`uavlink.flight.tools.bench`).
"""

from __future__ import annotations

import json
import math
import os
import queue
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.flight.launch.runner import Runner
from uavlink.flight.launch.supervise import child_env
from uavlink.flight.mission.model import Mission, load_mission
from uavlink.flight.mission.writer import write_mission
from uavlink.flight.protocol.keys import agent_payload, host_payload, new_master_key
from uavlink.flight.protocol.mesh import mission_id_of
from uavlink.flight.protocol.plan import AGENT_MODULE, HOST_MODULE, AgentsPlan, HostPlan, ProcessPlan, RunPlan
from uavlink.flight.protocol.ports import port_layout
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


def loadavg() -> list[float]:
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
    load0 = loadavg()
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
            "loadavg_after": loadavg(),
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
