"""The agent process: ``python -m uavlink.flight.agent`` runs one or more agents (asyncio).

It lives apart from :mod:`~uavlink.flight.agent.agent` so that the two vehicle backends (``agent.py``,
pymavlink, and ``mavsdk_backend.py``, which subclasses it) are chosen here, and neither module imports the other's
user.

Configuration: the launcher's run plan (``--plan RUN_DIR/run.json``, see ``protocol/plan.py``) and the
agents this process runs (``--uav 0,1``). Keys: ``--key-fd N`` (the launcher's pipe, see ``keys.py``) or
``UAVLINK_MESH_KEY``; with neither it exits 2 with an error that says so (there is no default key).

Signals: SIGINT and SIGTERM mean "land and exit" at any time, a second one "stop now" (no landing:
the vehicle fails safe on its own, as with a dead companion computer). While the actor is still loading
they are only noted (no traceback); the process then writes each agent's
``logs/agent-<i>.json`` with ``"interrupted": true`` and exits 0, since a stop that was asked for is
not a failure (the launcher owns the exit code of the run).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

# Only light imports here: torch (through .agent and .policy) loads after the signal handlers are set.


def _args(argv: list[str] | None) -> Any:
    ap = argparse.ArgumentParser(
        prog="python -m uavlink.flight.agent", description="companion agents of a run: reads the launcher's plan"
    )
    ap.add_argument("--plan", required=True, help="the run's run.json (written by uavlink launch)")
    ap.add_argument("--uav", required=True, help="comma-separated agent indices run by this process")
    ap.add_argument(
        "--key-fd",
        type=int,
        default=None,
        help="read this process' mesh keys from this inherited pipe (the launcher's way; else UAVLINK_MESH_KEY)",
    )
    a = ap.parse_args(argv)
    try:
        a.uavs = [int(x) for x in a.uav.split(",")]
    except ValueError:
        ap.error(f"--uav must be comma-separated agent indices, got {a.uav!r}")
    return a


def main(argv: list[str] | None = None) -> int:
    stop_asked: list[int] = []
    # Before anything slow (torch, the actor): a signal now must not become a KeyboardInterrupt traceback.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop_asked.append(signum))
    # The launcher starts us with these blocked (a signal during the interpreter's start-up stays pending):
    # with the handlers set, let them in.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))
    a = _args(argv)
    from uavlink.flight.protocol.keys import MissingKey, load_agent_keys
    from uavlink.flight.protocol.mesh import mission_id_of
    from uavlink.flight.protocol.plan import AgentsPlan, PlanError, read_run

    try:
        plan, mission = read_run(a.plan)
    except PlanError as exc:
        print(f"uavlink agent: {exc}", file=sys.stderr)
        return 2
    ap = plan.agents or AgentsPlan()
    if ap.backend == "mavsdk" and (plan.lockstep or plan.speedup != 1.0):
        print(
            "uavlink agent: the mavsdk backend runs in real time only (speed-up 1, no lockstep): "
            "MAVSDK's timers are wall-clock",
            file=sys.stderr,
        )
        return 2
    idx, out = a.uavs, Path(plan.out)
    try:
        keys = load_agent_keys(a.key_fd, mission_id_of(mission.name, mission.seed), idx)
    except MissingKey as exc:
        print(f"uavlink agent: {exc}", file=sys.stderr)
        return 2
    from uavlink.flight.agent.batching import ActorBatcher
    from uavlink.flight.agent.decision import Actor
    from uavlink.flight.mission.model import MissionError, with_actor_profile

    actor = Actor(ap.checkpoint or mission.checkpoint_path())
    try:
        mission = with_actor_profile(mission, actor.obs_profile, str(actor.path))
    except MissionError as exc:
        print(f"uavlink agent: {exc}", file=sys.stderr)
        return 2
    actor.warmup(mission.world, batch_sizes=(1, len(idx)))
    if stop_asked:
        for i in idx:
            write_unstarted_result(out, i, "interrupted while the actor loaded")
        return 0
    batcher = ActorBatcher(actor, enabled=ap.batch)
    print(
        f"agents {a.uav} of {mission.name}: actor {actor.digest[:12]}, {ap.backend} backend, vehicle link "
        f"{ap.mav_url.format(i=idx[0], port=ap.mav_base_port + idx[0])}.., mesh port {plan.ports.agent_mesh(idx[0])}..",
        file=sys.stderr,
        flush=True,
    )
    rss_base = _proc_memory_kib()
    cpu0, wall0 = time.process_time(), time.monotonic()
    rc = asyncio.run(_run_agents(plan, mission, idx, keys, actor, batcher, stop_asked))
    stats = {
        "uavs": idx,
        "vmrss_kib_before_agents": rss_base.get("vmrss_kib"),
        **_proc_memory_kib(),
        "cpu_s": time.process_time() - cpu0,
        "wall_s": time.monotonic() - wall0,
        "pid": os.getpid(),
        "batching": batcher.stats(),
    }
    try:
        (out / "logs" / f"proc-agents-{idx[0]}.json").write_text(json.dumps(stats))
    except OSError:
        pass
    return rc


async def _run_agents(
    plan: Any, mission: Any, idx: list[int], keys: Any, actor: Any, batcher: Any, stop_asked: list[int]
) -> int:
    """Fly this process' agents to the end; the process' exit code."""
    from uavlink.flight.agent.agent import Agent, AgentConfig

    ap = plan.agents
    if ap.backend == "mavsdk":
        from uavlink.flight.agent.mavsdk_backend import MavsdkAgent as AgentClass
    else:
        AgentClass = Agent
    ports, out = plan.ports, Path(plan.out)
    agents = []
    for i in idx:
        url = ap.mav_url.format(i=i, port=ap.mav_base_port + i)
        cfg = AgentConfig(
            i,
            url,
            ports.agent_mesh(i),
            (ap.host_addr, ports.host),
            plan.lockstep,
            plan.speedup,
            out,
            keys[i],
            bind_host=ap.bind,
        )
        agents.append(AgentClass(cfg, mission, actor, batcher))
    signals_seen = [0]

    def land_all() -> None:
        """First signal: land. A second: stop now (the launcher's second Ctrl-C), like a dead companion."""
        signals_seen[0] += 1
        for ag in agents:
            ag.interrupted = True
            if signals_seen[0] >= 2:
                ag.kill()
            else:
                ag.request_land()

    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, land_all)
    if stop_asked:  # a signal between the actor load and the loop
        land_all()
    lost: dict[int, str] = {}
    watch = None
    if plan.connect_timeout_s is not None or plan.peer_timeout_s is not None:
        from uavlink.flight.protocol.liveness import watch_agents

        watch = asyncio.create_task(
            watch_agents(agents, (ap.host_addr, ports.host), plan.connect_timeout_s, plan.peer_timeout_s, lost)
        )
    results = await asyncio.gather(*(ag.run() for ag in agents), return_exceptions=True)
    if watch is not None:
        watch.cancel()
    return _report(agents, results, lost)


def _report(agents: list[Any], results: list[Any], lost: dict[int, str]) -> int:
    """Write the result of each agent that failed (lost by the watchdog, or raised); 1 if one did."""
    rc = 0
    for ag in agents:
        if ag.i in lost:  # stopped by the watchdog: a failure with its reason, not a kill
            print(lost[ag.i], file=sys.stderr)
            ag.killed, ag.error = False, lost[ag.i]
            ag._write_result()
            rc = 1
    for ag, r in zip(agents, results):
        if isinstance(r, BaseException) and not ag.killed and ag.i not in lost:
            print(f"agent {ag.i}: {type(r).__name__}: {r}", file=sys.stderr)
            ag.error = f"{type(r).__name__}: {r}"
            ag._write_result()
            rc = 1
    return rc


def write_unstarted_result(out: Path, i: int, why: str) -> None:
    """agent-<i>.json of an agent that never started flying (stopped while loading)."""
    from uavlink.flight.protocol.control import ControlCounters
    from uavlink.flight.protocol.mesh import MeshCounters

    res: dict[str, Any] = {
        "uav": i,
        "finished": False,
        "killed": False,
        "interrupted": True,
        "error": None,
        "note": why,
        "setpoints_sent": 0,
        "steps": 0,
        "overruns": 0,
        "mesh": MeshCounters().as_dict(),
        "control": ControlCounters().as_dict(),
        "latency_ms": {},
        "jitter_ms": {},
        "phase": "load",
    }
    try:
        (out / "logs").mkdir(parents=True, exist_ok=True)
        (out / "logs" / f"agent-{i}.json").write_text(json.dumps(res))
    except OSError:
        pass


def _proc_memory_kib() -> dict[str, int]:
    """This process' resident (VmRSS), peak (VmHWM) and proportional (Pss: shared pages split among their
    users, e.g. torch's libraries between agent processes) memory, in KiB (Linux /proc; {} elsewhere)."""
    out: dict[str, int] = {}
    for path, keys in (("/proc/self/status", ("VmRSS", "VmHWM")), ("/proc/self/smaps_rollup", ("Pss",))):
        try:
            with open(path) as f:
                for line in f:
                    k = line.split(":", 1)[0]
                    if k in keys:
                        out[k.lower() + "_kib"] = int(line.split()[1])
        except (OSError, ValueError, IndexError):
            pass
    return out


if __name__ == "__main__":
    sys.exit(main())
