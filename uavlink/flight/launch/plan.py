"""The first step of ``uavlink launch``: check the options, then plan the run.

:func:`plan_run` validates every option and the mission up front (a child would otherwise die on
them), loads the actor once (so a wrong file is a one-line error before anything starts), prepares
the run directory, writes the run's mission file from the mission's dataclass and ``run.json`` with
the :class:`~uavlink.flight.protocol.plan.RunPlan` the children read. Any problem is a
:class:`PlanProblem` with the one line to print (exit code 2).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavlink.filekind import EXPORTED, wrong_kind_hint
from uavlink.flight.agent.decision import Actor, ActorLoadError
from uavlink.flight.mission.catalog import MissionNotFound, find_mission
from uavlink.flight.mission.model import DEFAULT_MISSION, Mission, MissionError, load_mission, with_actor_profile
from uavlink.flight.mission.writer import write_mission
from uavlink.flight.protocol.keys import MissingKey, key_id, new_master_key, read_key_file, write_key_file
from uavlink.flight.protocol.plan import AGENT_MODULE, HOST_MODULE, AgentsPlan, HostPlan, ProcessPlan, RunPlan
from uavlink.flight.protocol.ports import check_port_base, port_layout
from uavlink.flight.runs.traces import existing_run


class PlanProblem(Exception):
    """An option, the mission or the actor is wrong: the one line to print (the launch exits 2)."""


@dataclass(frozen=True)
class LaunchOptions:
    """``uavlink launch``'s options, as the command line (or a caller of :func:`launch`) gives them."""

    mission: str | Path | None = None
    """A mission TOML or a bundled mission's name (None: the default mission)."""
    lockstep: bool = False
    speedup: float = 1.0
    duration_s: float | None = None
    out: str | Path | None = None
    port_base: int | None = None
    agents_per_process: int | str = "auto"
    checkpoint: str | None = None
    max_wall_s: float | None = None
    quiet: bool = False
    backend: str = "pymavlink"
    force: bool = False
    role: str = "both"
    """both, vehicles (``--vehicles-only``) or agents (``--agents-only``)."""
    bind: str | None = None
    agents_at: str | None = None
    vehicles_at: str | None = None
    mesh_key_file: str | None = None
    peer_timeout_s: float = 15.0
    connect_timeout_s: float = 120.0
    sim_processes: int = 0


@dataclass
class Planned:
    """What the later steps need: the plan and the run's mission and actor (and the key, until handed out)."""

    plan: RunPlan
    mission: Mission
    actor: Actor
    out: Path
    master: bytes | None
    key_file: Path | None
    """The vehicle side's key file (removed when the run ends)."""


AGENTS_PER_WORKER_MIN = 4
"""``--agents-per-process auto`` never runs fewer agents than this in one process unless there are fewer
(each agent process costs about 100 MB of torch runtime, one more agent in it about 0.4 MB)."""


def usable_cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def auto_agents_per_process(num_uavs: int, cpus: int, host_here: bool = True) -> int:
    """The rule of ``--agents-per-process auto``: as many agent processes as the cores left for them (all
    the cores less one for the host, when it runs on this machine; at least one), but no more than one per
    AGENTS_PER_WORKER_MIN agents; the agents are then spread evenly over those processes."""
    free = max(1, cpus - (1 if host_here else 0))
    procs = max(1, min(free, math.ceil(num_uavs / AGENTS_PER_WORKER_MIN)))
    return math.ceil(num_uavs / procs)


def parse_agents_per_process(text: str | int) -> int | str:
    """``auto`` or a whole number (checked by check_args)."""
    if isinstance(text, int) or str(text).strip().lower() == "auto":
        return text if isinstance(text, int) else "auto"
    try:
        return int(text)
    except ValueError:
        return str(text)


def check_args(
    duration_s: float | None,
    speedup: float,
    agents_per_process: int | str,
    port_base: int | None,
    peer_timeout_s: float = 1.0,
    connect_timeout_s: float = 1.0,
    sim_processes: int = 0,
) -> str | None:
    """The launch options that a child process would otherwise die on, checked up front: the problem
    in one line, or None."""
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        return f"--duration must be a positive number of seconds, got {duration_s:g}"
    if not (math.isfinite(speedup) and speedup > 0):
        return f"--speedup must be a positive number (1 = real time), got {speedup:g}"
    if isinstance(agents_per_process, str) and agents_per_process != "auto":
        return f"--agents-per-process must be 'auto' or a whole number >= 1, got {agents_per_process!r}"
    if isinstance(agents_per_process, int) and agents_per_process < 1:
        return f"--agents-per-process must be >= 1, got {agents_per_process}"
    for name, v in (("--peer-timeout", peer_timeout_s), ("--connect-timeout", connect_timeout_s)):
        if not (math.isfinite(v) and v > 0):
            return f"{name} must be a positive number of seconds, got {v:g}"
    if isinstance(sim_processes, bool) or not isinstance(sim_processes, int) or not 0 <= sim_processes <= 64:
        return f"--sim-processes must be a whole number in 0..64 (0: the vehicles in the host process), got {sim_processes!r}"
    return check_port_base(port_base)


ROLES = ("both", "vehicles", "agents")
"""``both``: this machine runs everything. ``vehicles`` (``--vehicles-only``): the host (vehicles, world,
radio) only. ``agents`` (``--agents-only``): the agents only, against the vehicle side at ``--vehicles-at``."""
SPLIT_MISMATCH_HINT = {
    "mission": "the same mission",
    "seed": "the same mission",
    "num_uavs": "the same mission",
    "lockstep": "--lockstep on both sides or neither",
    "speedup": "the same --speedup",
    "duration_s": "the same --duration",
    "port_base": "the same --port-base",
}


def check_split(
    role: str, bind: str | None, agents_at: str | None, vehicles_at: str | None, mesh_key_file: str | None, backend: str
) -> str | None:
    """The options of a split launch (README "Flying across machines"): the problem in one line, or None."""
    if role not in ROLES:
        return f"unknown role {role!r}"
    if role == "both":
        for name, v in (
            ("--bind", bind),
            ("--agents-at", agents_at),
            ("--vehicles-at", vehicles_at),
            ("--mesh-key-file", mesh_key_file),
        ):
            if v is not None:
                return f"{name} is for a launch split across machines: add --vehicles-only or --agents-only"
        return None
    if role == "vehicles" and vehicles_at is not None:
        return "--vehicles-at is for the agents side (--agents-only); the vehicle side takes --agents-at"
    if role == "agents":
        if agents_at is not None:
            return "--agents-at is for the vehicle side (--vehicles-only); the agents side takes --vehicles-at"
        if vehicles_at is None:
            return "--agents-only needs --vehicles-at HOST: the address of the machine running --vehicles-only"
        if mesh_key_file is None:
            return (
                "--agents-only needs --mesh-key-file FILE: the mesh.key that the vehicle side wrote "
                "(there is no default key)"
            )
        if backend != "pymavlink":
            return "--agents-only flies the pymavlink backend only"
    for name, v in (("--bind", bind), ("--agents-at", agents_at), ("--vehicles-at", vehicles_at)):
        if v is not None:
            try:
                socket.gethostbyname(v)
            except OSError as exc:
                return f"{name} {v}: {exc.strerror or exc}"
    return None


def check_options(o: LaunchOptions) -> str | None:
    """Every option a child would otherwise die on: the problem in one line, or None."""
    problem = check_args(
        o.duration_s,
        o.speedup,
        o.agents_per_process,
        o.port_base,
        o.peer_timeout_s,
        o.connect_timeout_s,
        o.sim_processes,
    ) or check_split(o.role, o.bind, o.agents_at, o.vehicles_at, o.mesh_key_file, o.backend)
    if not problem and o.role == "agents" and o.sim_processes:
        problem = "--sim-processes belongs to the vehicle side (--vehicles-only, or a launch of both)"
    if not problem and o.backend == "mavsdk" and (o.lockstep or o.speedup != 1.0):
        problem = "--backend mavsdk runs in real time only (--speedup 1, no --lockstep): MAVSDK's timers are wall-clock"
    return problem


def _mission(o: LaunchOptions) -> tuple[Path, Mission]:
    try:
        path = find_mission(o.mission) if o.mission else DEFAULT_MISSION
    except MissionNotFound as exc:
        raise PlanProblem(str(exc)) from None
    try:
        mission = load_mission(path)
    except (MissionError, OSError) as exc:
        raise PlanProblem(f"mission {path}: {exc}") from None
    if o.duration_s is not None:
        mission = mission.replace(duration_s=float(o.duration_s))
    return Path(path), mission


def this_run(o: LaunchOptions, mission: Mission) -> dict[str, Any]:
    """What both sides of a split launch must agree on (recorded with the key file)."""
    return {
        "mission": mission.name,
        "seed": mission.seed,
        "num_uavs": mission.num_uavs,
        "lockstep": o.lockstep,
        "speedup": None if o.lockstep else o.speedup,
        "duration_s": mission.duration_s,
        "port_base": o.port_base,
    }


def _split_key(o: LaunchOptions, run: dict[str, Any]) -> bytes:
    """The agents side's key, from the vehicle side's key file (which must describe the same run)."""
    try:
        master, theirs = read_key_file(o.mesh_key_file)
    except MissingKey as exc:
        raise PlanProblem(str(exc)) from None
    for k, v in run.items():
        if theirs.get(k) != v:
            raise PlanProblem(
                f"the vehicle side's run (--mesh-key-file {o.mesh_key_file}) has {k} = "
                f"{theirs.get(k)!r}, this side {v!r}: launch both sides with {SPLIT_MISMATCH_HINT[k]}"
            )
    return master


def _actor(o: LaunchOptions, mission: Mission, mission_path: Path) -> tuple[Actor, Path]:
    ckpt = Path(o.checkpoint) if o.checkpoint else mission.checkpoint_path()
    try:
        return Actor(ckpt), ckpt
    except ActorLoadError as exc:
        where = (
            "--checkpoint"
            if o.checkpoint
            else f"mission key 'checkpoint' = {mission.checkpoint!r} in {mission_path} (relative to the mission file)"
        )
        kind = wrong_kind_hint(ckpt, EXPORTED)
        if kind:  # a training checkpoint: say how to export it rather than "likely corrupted"
            raise PlanProblem(f"{ckpt} (from {where}): {kind}") from None
        hint = (
            ""
            if ckpt.exists()
            else (
                "; export a trained actor there with `uavlink export CHECKPOINT --out "
                f"{ckpt}`, or pass --checkpoint ACTOR.pt"
            )
        )
        raise PlanProblem(f"{exc} (from {where}){hint}") from None


def _run_dir(o: LaunchOptions, mission: Mission) -> Path:
    split = o.role != "both"
    out = (
        Path(o.out)
        if o.out
        else Path("runs") / f"{mission.name}{'' if not split else '-' + o.role}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    held = existing_run(out)
    if held and not o.force:
        raise PlanProblem(f"{out} already holds a run ({held}); pass --force to overwrite it, or choose another --out")
    return out


def _clear(out: Path) -> None:
    """Remove what an earlier launch into ``out`` left that this one writes again."""
    out.mkdir(parents=True, exist_ok=True)
    stale = list(out.glob("vehicle-*.tlog")) + list((out / "logs").glob("*"))
    for f in stale + [out / n for n in ("events.jsonl", "summary.json", "summary.png", "host.json")]:
        if f.is_file():
            f.unlink()


def build_plan(o: LaunchOptions, mission: Mission, run_mission: Path, out: Path, ckpt: Path) -> RunPlan:
    """The plan the children read (pure: no file is touched)."""
    apps = agents_per_process(o, mission)
    bind = o.bind or "127.0.0.1"
    split = o.role != "both"
    procs: list[ProcessPlan] = []
    host = agents = None
    if o.role != "agents":
        host = HostPlan(bind, o.agents_at or "127.0.0.1", o.max_wall_s or None, o.sim_processes)
        procs.append(ProcessPlan("host (vehicles, world, radio)", HOST_MODULE, (), "logs/host.log"))
    if o.role != "vehicles":
        ports = port_layout(o.port_base)
        if o.role == "agents":
            ip = socket.gethostbyname(o.vehicles_at or "")
            agents = AgentsPlan(
                f"udpout:{ip}:{{port}}", ports.mav_listen, ip, bind, o.backend, True, str(ckpt.resolve())
            )
        else:
            agents = AgentsPlan(
                "udpin:127.0.0.1:{port}", ports.mav_remote, "127.0.0.1", bind, o.backend, True, str(ckpt.resolve())
            )
        m = mission.num_uavs
        for k in range(0, m, apps):
            g = tuple(range(k, min(k + apps, m)))
            log = f"logs/agent-{g[0]}.log" if len(g) == 1 else f"logs/agent-{g[0]}-{g[-1]}.log"
            procs.append(ProcessPlan("agent " + ",".join(map(str, g)), AGENT_MODULE, g, log))
    return RunPlan(
        str(run_mission.resolve()),
        str(out),
        o.role,
        o.lockstep,
        1.0 if o.lockstep else o.speedup,
        o.port_base,
        o.connect_timeout_s if split else None,
        o.peer_timeout_s if split else None,
        host=host,
        agents=agents,
        processes=tuple(procs),
    )


def plan_run(o: LaunchOptions) -> Planned:
    """Check everything, prepare the run directory, write mission.toml and run.json: the run's plan."""
    problem = check_options(o)
    if problem:
        raise PlanProblem(problem)
    mission_path, mission = _mission(o)
    master = _split_key(o, this_run(o, mission)) if o.role == "agents" else None  # the likeliest mistake first
    out = _run_dir(o, mission)
    actor, ckpt = _actor(o, mission, mission_path)
    try:  # the world feeds the agents what the actor was trained to observe
        mission = with_actor_profile(mission, actor.obs_profile, f"the actor {ckpt}")
    except MissionError as exc:
        raise PlanProblem(f"mission {mission_path}: {exc}") from None
    _clear(out)
    run_mission = out / "mission.toml"  # what the children load: the resolved checkpoint and duration
    write_mission(mission.replace(checkpoint=str(ckpt.resolve())), run_mission)
    plan = build_plan(o, mission, run_mission, out, ckpt)
    if master is None:
        master = new_master_key()
    key_file = None
    if o.role == "vehicles":
        key_file = Path(o.mesh_key_file) if o.mesh_key_file else out / "mesh.key"
        try:
            write_key_file(key_file, master, this_run(o, mission))
        except OSError as exc:
            raise PlanProblem(f"--mesh-key-file {key_file}: {exc.strerror or exc}") from None
    _write_run_json(o, plan, mission, mission_path, ckpt, actor, master)
    return Planned(plan, mission, actor, out, master, key_file)


def _write_run_json(
    o: LaunchOptions, plan: RunPlan, mission: Mission, mission_path: Path, ckpt: Path, actor: Actor, master: bytes
) -> None:
    bind = o.bind or "127.0.0.1"
    record = {
        "mission": mission.to_dict(),
        "mission_file": str(mission_path),
        "checkpoint": str(ckpt),
        "actor_digest": actor.digest,
        "lockstep": o.lockstep,
        "speedup": o.speedup,
        "port_base": o.port_base,
        "agents_per_process": agents_per_process(o, mission),
        "backend": o.backend,
        "started_unix_s": time.time(),
        "role": o.role,
        "sim_processes": o.sim_processes,
        **({"key_id": key_id(master)} if o.role != "both" else {}),
        **({"bind": bind, "agents_at": o.agents_at or "127.0.0.1"} if o.role == "vehicles" else {}),
        **({"bind": bind, "vehicles_at": o.vehicles_at} if o.role == "agents" else {}),
        "plan": plan.to_dict(),
    }
    (Path(plan.out) / "run.json").write_text(json.dumps(record, default=str))


def agents_per_process(o: LaunchOptions, mission: Mission) -> int:
    """The agents per process of this launch (``auto`` resolved for this machine)."""
    apps = o.agents_per_process
    if apps == "auto":
        return auto_agents_per_process(mission.num_uavs, usable_cpus(), host_here=o.role != "agents")
    assert isinstance(apps, int)
    return apps
