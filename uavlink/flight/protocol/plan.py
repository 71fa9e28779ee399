"""The run plan: what the launcher tells each child process, written once into ``run.json``.

The launcher (:mod:`uavlink.flight.launch.plan`) validates the options and builds one :class:`RunPlan`;
each child is started as ``python -m MODULE --plan RUN_DIR/run.json [--uav 0,1] --key-fd N`` and reads
the rest from the plan: the mission file (written from the mission's dataclass), the mode, the ports,
the split-launch addresses and timeouts. Keys never enter the plan: each child gets its own on an
inherited pipe (``--key-fd``, see ``keys.py``), which the plan records as ``keys = "fd"``.

``run.json`` keeps its other keys (the mission, the actor digest, ...) for the run tools; the plan is
under ``"plan"``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavlink.flight.mission.model import Mission, MissionError, load_mission
from uavlink.flight.protocol.ports import Ports, port_layout

HOST_MODULE = "uavlink.flight.host"
AGENT_MODULE = "uavlink.flight.agent"
KEYS_BY_FD = "fd"


class PlanError(ValueError):
    """A plan file that cannot be read: the message names the file and the problem."""


@dataclass(frozen=True)
class ProcessPlan:
    """One child process: its display name, module, the agents it runs (none for the host) and its log."""

    name: str
    module: str
    uavs: tuple[int, ...] = ()
    log: str = ""
    """Path of its log file, relative to the run directory."""


@dataclass(frozen=True)
class HostPlan:
    """What the host process needs beyond the common part."""

    bind: str = "127.0.0.1"
    """Where the vehicles and the radio listen."""
    agents_at: str = "127.0.0.1"
    """Where the agents' mesh sockets are."""
    max_wall_s: float | None = None
    sim_processes: int = 0
    """0: the vehicles in the host process; K >= 1: in K processes of their own."""
    exit_at_done: bool = False
    """End after the mission's last step without waiting for the landings (benchmarks)."""


@dataclass(frozen=True)
class AgentsPlan:
    """What the agent processes need beyond the common part."""

    mav_url: str = "udpin:127.0.0.1:{port}"
    """Each agent's MAVLink URL; {port} is the vehicle's port for this agent, {i} its index."""
    mav_base_port: int = 14540
    """The port of agent 0's vehicle link (agent i: + i)."""
    host_addr: str = "127.0.0.1"
    """Address of the host's radio and control port."""
    bind: str = "127.0.0.1"
    """Where the agents' mesh sockets listen."""
    backend: str = "pymavlink"
    batch: bool = True
    """One actor call per ready batch of a process' agents (False: one per agent, the reference)."""
    checkpoint: str = ""
    """The exported actor (empty: the mission's checkpoint)."""


@dataclass(frozen=True)
class RunPlan:
    mission_file: str
    """The mission the children load (the run's mission.toml)."""
    out: str
    role: str = "both"
    lockstep: bool = False
    speedup: float = 1.0
    port_base: int | None = None
    connect_timeout_s: float | None = None
    """Split launch: give up unless the other side answers within this wall time (None: not split)."""
    peer_timeout_s: float | None = None
    """Split launch: give up after this wall time without a datagram from the other side."""
    keys: str = KEYS_BY_FD
    host: HostPlan | None = None
    agents: AgentsPlan | None = None
    processes: tuple[ProcessPlan, ...] = field(default_factory=tuple)

    @property
    def ports(self) -> Ports:
        return port_layout(self.port_base)

    def argv(self, proc: ProcessPlan, plan_file: Path) -> list[str]:
        """The command of one child (the launcher appends ``--key-fd N``)."""
        uav = ["--uav", ",".join(map(str, proc.uavs))] if proc.uavs else []
        return [sys.executable, "-m", proc.module, "--plan", str(plan_file), *uav]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunPlan:
        kw = dict(d)
        kw["host"] = HostPlan(**kw["host"]) if kw.get("host") else None
        kw["agents"] = AgentsPlan(**kw["agents"]) if kw.get("agents") else None
        kw["processes"] = tuple(
            ProcessPlan(p["name"], p["module"], tuple(p["uavs"]), p["log"]) for p in kw.get("processes", ())
        )
        return cls(**kw)


def read_plan(path: str | Path) -> RunPlan:
    """The plan in a run.json; PlanError (one line) when the file has none or cannot be read."""
    try:
        data = json.loads(Path(path).read_text())
        return RunPlan.from_dict(data["plan"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PlanError(f"{path}: no readable run plan ({type(exc).__name__}: {exc})") from None


def read_run(path: str | Path) -> tuple[RunPlan, Mission]:
    """What a child starts from: the plan in a run.json and the mission it names; PlanError (one line)."""
    plan = read_plan(path)
    try:
        return plan, load_mission(plan.mission_file)
    except (MissionError, OSError) as exc:
        raise PlanError(f"{plan.mission_file}: {exc}") from None
