"""``uavlink launch``: the host (vehicles + world + radio) and the agents as process objects.

Three steps, one module each:

1. **plan** (:mod:`~uavlink.flight.launch.plan`): check the options, the mission and the actor, write the
   run's mission.toml (from the mission's dataclass) and run.json with the run plan the children read;
2. **supervise** (:mod:`~uavlink.flight.launch.supervise`): start each process as a
   :class:`~uavlink.flight.launch.runner.Runner` (its command, its log file in DIR/logs/, its own process group,
   so a terminal Ctrl-C reaches only the launcher, which then lands the vehicles in order), follow them;
3. **finish** (:mod:`~uavlink.flight.launch.finish`): check what they left, summarise, set the exit code.

Keys: a fresh random master key per run, handed to each child through an
inherited pipe (``--key-fd``), never on argv, in the environment or on disk
(see ``protocol/keys.py`` and SECURITY.md).

Across machines (README "Flying across machines"): ``--vehicles-only`` runs the host alone, bound to
``--bind``, sending to the agents at ``--agents-at``, and writes the run's key to a 0600 key file;
``--agents-only --vehicles-at HOST --mesh-key-file FILE`` runs the agents alone against it. Each side
writes its own traces (``uavlink merge`` joins them) and gives up on a silent peer with a message
(``protocol/liveness.py``).

Interrupts and exit codes (the README states the same rules; the tests check them):

* The first Ctrl-C (SIGINT) or SIGTERM, at any phase, prints
  ``landing (Ctrl-C again to stop now)``: the host ends the mission (or the
  startup), every agent lands its vehicle (one that has not taken off yet
  disarms), and the run is summarised.
* A second one stops every process now (SIGTERM, then SIGKILL after 3 s)
  and summarises what was written.
* Exit code: 130 whenever the run was interrupted, whatever else happened;
  otherwise 0 for a clean flight, 2 for bad arguments or mission, 3 when a
  component could not start, 4 when an agent failed (a non-zero exit, no
  result, or a kill the mission did not script), 5 when the host failed.
  A process the launcher stopped itself is not reported as failed.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any

from uavlink.flight.launch.finish import finish
from uavlink.flight.launch.plan import LaunchOptions, PlanProblem, parse_agents_per_process, plan_run
from uavlink.flight.launch.supervise import Supervisor
from uavlink.flight.mission.model import DEFAULT_MISSION
from uavlink.flight.protocol.ports import LAYOUT_TEXT


def launch(mission_path: Any = None, **options: Any) -> int:
    """Fly a mission (``uavlink launch``'s options as keywords, see :class:`LaunchOptions`); the exit code."""
    return run_launch(LaunchOptions(mission_path, **options))


def run_launch(o: LaunchOptions, err: Any = None) -> int:
    """Plan, supervise, finish."""
    err = err if err is not None else sys.stderr
    o = dataclasses.replace(o, agents_per_process=parse_agents_per_process(o.agents_per_process))
    try:
        planned = plan_run(o)
    except PlanProblem as exc:
        print(f"uavlink launch: {exc}", file=err)
        return 2
    sup = Supervisor(planned, quiet=o.quiet, err=err)
    failed = sup.run()
    if failed is not None:
        return failed
    return finish(planned.out, o.role, planned.mission, planned.actor, sup.rc, sup.interrupted, err)


def register(sub: Any) -> None:
    from uavlink.helpfmt import DefaultsHelpFormatter as d

    p = sub.add_parser(
        "launch",
        help="fly a mission: autopilot_sim vehicles, world, radio and N agents",
        formatter_class=d,
        description="Fly a mission through MAVLink: the host process (autopilot_sim vehicles, "
        "the world, the radio) and the companion agents. Writes the run directory "
        "(README: Missions and run directories).",
    )
    p.add_argument(
        "mission",
        nargs="?",
        default=None,
        help=f"a mission TOML, or the name of a bundled one (`uavlink missions`; default {DEFAULT_MISSION.stem})",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speedup", type=float, default=None, help="free-running sim at X times real time (default 1)")
    g.add_argument("--lockstep", action="store_true", help="deterministic lockstep (the trace tests use it)")
    p.add_argument(
        "--duration", type=float, default=None, help="mission time in seconds (default: the mission file's duration_s)"
    )
    p.add_argument("--out", default=None, help="run directory (default runs/<mission>-<time>)")
    p.add_argument("--force", action="store_true", help="overwrite --out when it already holds a run")
    p.add_argument(
        "--port-base",
        type=int,
        default=None,
        help=f"move every UDP port P: {LAYOUT_TEXT} (default: PX4 SITL's 14540.. / 14580.., host 15000, mesh 15100..)",
    )
    p.add_argument(
        "--agents-per-process",
        default="auto",
        help="agents sharing one process (each keeps its own sockets and actor); auto: one process per "
        "core left after the host, but at least 4 agents per process when there are that many",
    )
    p.add_argument(
        "--sim-processes",
        type=int,
        default=0,
        help="run the vehicles in this many processes of their own (0: in the host process, beside the "
        "world and the radio; README: Vehicles in their own processes)",
    )
    p.add_argument("--checkpoint", default=None, help="exported actor to fly (default: the mission's checkpoint key)")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.add_argument(
        "--backend",
        choices=("pymavlink", "mavsdk"),
        default="pymavlink",
        help="the agents' vehicle side: pymavlink (any mode) or MAVSDK (real time only)",
    )
    s = p.add_argument_group("flying across machines (README: Flying across machines)")
    r = s.add_mutually_exclusive_group()
    r.add_argument(
        "--vehicles-only",
        action="store_true",
        help="this machine runs the vehicles, the world and the radio; the agents run elsewhere "
        "(--agents-only); writes the run's mesh key to --mesh-key-file",
    )
    r.add_argument(
        "--agents-only",
        action="store_true",
        help="this machine runs the agents only, against the vehicle side at --vehicles-at",
    )
    s.add_argument(
        "--vehicles-at",
        metavar="HOST",
        default=None,
        help="--agents-only: the address of the machine running --vehicles-only",
    )
    s.add_argument(
        "--agents-at",
        metavar="HOST",
        default=None,
        help="--vehicles-only: the address the agents' datagrams come from (default 127.0.0.1)",
    )
    s.add_argument(
        "--bind",
        metavar="ADDR",
        default=None,
        help="the address this side listens on: 0.0.0.0 for another machine to reach it (default 127.0.0.1)",
    )
    s.add_argument(
        "--mesh-key-file",
        metavar="FILE",
        default=None,
        help="--vehicles-only: where to write this run's key (default OUT/mesh.key, mode 0600); "
        "--agents-only: that file, copied here (required: there is no default key)",
    )
    s.add_argument(
        "--peer-timeout",
        type=float,
        default=15.0,
        help="split launch: wall seconds without a datagram from the other side before this side "
        "gives up with an error",
    )
    s.add_argument(
        "--connect-timeout",
        type=float,
        default=120.0,
        help="split launch: wall seconds for the other side to answer at the start",
    )
    p.set_defaults(func=lambda a: run_launch(options_of(a)))


def options_of(a: Any) -> LaunchOptions:
    """The options of a parsed ``uavlink launch`` command line."""
    return LaunchOptions(
        a.mission,
        lockstep=a.lockstep,
        speedup=1.0 if a.speedup is None else a.speedup,
        duration_s=a.duration,
        out=a.out,
        port_base=a.port_base,
        agents_per_process=a.agents_per_process,
        checkpoint=a.checkpoint,
        quiet=a.quiet,
        backend=a.backend,
        force=a.force,
        role="vehicles" if a.vehicles_only else "agents" if a.agents_only else "both",
        bind=a.bind,
        agents_at=a.agents_at,
        vehicles_at=a.vehicles_at,
        mesh_key_file=a.mesh_key_file,
        peer_timeout_s=a.peer_timeout,
        connect_timeout_s=a.connect_timeout,
        sim_processes=a.sim_processes,
    )
