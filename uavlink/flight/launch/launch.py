"""``uavlink launch``: the host (vehicles + world + radio) and the agents as process objects.

Each process is a :class:`Runner` (PX4 mavsdk_tests process_helper style):
it owns its command and its log file in DIR/logs/, starts in its own
session (so a terminal Ctrl-C reaches only the launcher, which then lands
the vehicles in order), and is terminated, waited for and killed at exit.

Keys: a fresh random master key per run, handed to each child through an
inherited pipe (``--key-fd``), never on argv, in the environment or on disk
(see ``keys.py`` and SECURITY.md).

Across machines (README "Flying across machines"): ``--vehicles-only`` runs the host alone, bound to
``--bind``, sending to the agents at ``--agents-at``, and writes the run's key to a 0600 key file;
``--agents-only --vehicles-at HOST --mesh-key-file FILE`` runs the agents alone against it. Each side
writes its own traces (``uavlink merge`` joins them) and gives up on a silent peer with a message
(``watchdog.py``).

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

import atexit
import json
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

from uavlink.flight.mission.catalog import MissionNotFound, find_mission
from uavlink.flight.protocol.ports import LAYOUT_TEXT, check_port_base, port_layout
from uavlink.flight.protocol.keys import agent_payload, host_payload, key_id, key_pipe, new_master_key
from uavlink.flight.protocol.mesh import mission_id_of
from uavlink.flight.mission.model import DEFAULT_MISSION, Mission, MissionError, load_mission
from uavlink.flight.launch.progress import ProgressLine

EXIT_INTERRUPTED = 130
AGENT_SIGNALS = (signal.SIGINT, signal.SIGTERM)
HOST_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)
"""What each child blocks until its handlers are set (it unblocks them itself; see Runner.defer_signals)."""
LANDING_NOTICE = "landing (Ctrl-C again to stop now)"


class LaunchError(RuntimeError):
    """A component failed; ``component`` names it."""

    def __init__(self, component: str, message: str) -> None:
        self.component = component
        super().__init__(f"{component}: {message}")


class Runner:
    """One child process with its log file."""

    def __init__(self, name: str, cmd: Sequence[str], log_path: Path, env: dict[str, str] | None = None,
                 pipe_stdout: bool = False, key_payload: bytes | None = None,
                 defer_signals: tuple[int, ...] = ()) -> None:
        self.name, self.cmd, self.log_path = name, list(cmd), log_path
        self.env = env
        self.pipe_stdout = pipe_stdout
        self.key_payload = key_payload
        """Secret bytes for the child: passed in an inherited pipe as ``--key-fd N`` (not argv, env or disk)."""
        self.defer_signals = defer_signals
        """Signals the child starts with blocked (pending, not lost) until it has its handlers and unblocks
        them: a Ctrl-C during its interpreter start-up is then handled, not a KeyboardInterrupt traceback."""
        self.proc: subprocess.Popen | None = None
        self.stopped_by_us = False
        """True once the launcher sent it SIGTERM/SIGKILL: its exit code then says nothing about a failure."""
        self.reported = False
        self._log = None

    def start(self) -> "Runner":
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "w")
        cmd, fds = self.cmd, ()
        if self.key_payload is not None:
            fd = key_pipe(self.key_payload)
            cmd, fds = cmd + ["--key-fd", str(fd)], (fd,)
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, self.defer_signals) if self.defer_signals else None
        try:      # (the child inherits this thread's signal mask across fork and exec)
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE if self.pipe_stdout else self._log,
                                         stderr=self._log, env=self.env, start_new_session=True, text=True,
                                         pass_fds=fds)
        finally:
            if mask is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            for fd in fds:
                os.close(fd)   # the child has its copy; ours would keep the pipe alive
        atexit.register(self.stop)
        return self

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def signal(self, sig: int) -> None:
        if sig in (signal.SIGTERM, signal.SIGKILL):
            self.stopped_by_us = True
        if self.proc is not None and self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout_s: float) -> int | None:
        if self.proc is None:
            return None
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """terminate, wait, kill."""
        if self.proc is not None and self.proc.poll() is None:
            self.stopped_by_us = True
            self.proc.terminate()
            if self.wait(timeout_s) is None:
                self.proc.kill()
                self.wait(timeout_s)
        if self._log is not None and not self._log.closed:
            self._log.close()
        return None if self.proc is None else self.proc.returncode

    def log_tail(self, n: int = 8) -> str:
        try:
            return "\n".join(self.log_path.read_text().splitlines()[-n:])
        except OSError:
            return ""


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


def check_args(duration_s: float | None, speedup: float, agents_per_process: int | str, port_base: int | None,
               peer_timeout_s: float = 1.0, connect_timeout_s: float = 1.0, sim_processes: int = 0) -> str | None:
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


RUN_FILES = ("summary.json", "host.json", "events.jsonl", "world.jsonl", "deliveries.jsonl")


def existing_run(out: Path) -> str | None:
    """The non-empty trace file that shows ``out`` already holds a flight, or None. A launch that
    never flew (a port clash, say) leaves only run.json and logs/, and may be retried in place."""
    if not out.is_dir():
        return None
    for f in [out / n for n in RUN_FILES] + sorted(out.glob("vehicle-*.tlog")):
        if f.is_file() and f.stat().st_size > 0:
            return f.name
    return None


_BIND = (re.compile(r"cannot bind UDP ([\d.]+):(\d+)"), re.compile(r"bind on address \('([\d.]+)', (\d+)\)"))


def port_clash(log_text: str) -> str | None:
    """A one-line explanation when a child's log shows a UDP port already taken, or None."""
    if "in use" not in log_text.lower():
        return None
    for rx in _BIND:
        m = rx.search(log_text)
        if m:
            return (f"UDP port {m.group(2)} on {m.group(1)} is already in use (another uavlink launch, "
                    f"autopilot-sim or PX4 SITL?); pass --port-base P to move every port of this launch "
                    f"({LAYOUT_TEXT})")
    return None


ROLES = ("both", "vehicles", "agents")
"""``both``: this machine runs everything. ``vehicles`` (``--vehicles-only``): the host (vehicles, world,
radio) only. ``agents`` (``--agents-only``): the agents only, against the vehicle side at ``--vehicles-at``."""
SPLIT_MISMATCH_HINT = {"mission": "the same mission", "seed": "the same mission", "num_uavs": "the same mission",
                       "lockstep": "--lockstep on both sides or neither", "speedup": "the same --speedup",
                       "duration_s": "the same --duration", "port_base": "the same --port-base"}


def check_split(role: str, bind: str | None, agents_at: str | None, vehicles_at: str | None,
                mesh_key_file: str | None, backend: str) -> str | None:
    """The options of a split launch (README "Flying across machines"): the problem in one line, or None."""
    if role not in ROLES:
        return f"unknown role {role!r}"
    if role == "both":
        for name, v in (("--bind", bind), ("--agents-at", agents_at), ("--vehicles-at", vehicles_at),
                        ("--mesh-key-file", mesh_key_file)):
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
            return ("--agents-only needs --mesh-key-file FILE: the mesh.key that the vehicle side wrote "
                    "(there is no default key)")
        if backend != "pymavlink":
            return "--agents-only flies the pymavlink backend only"
    import socket

    for name, v in (("--bind", bind), ("--agents-at", agents_at), ("--vehicles-at", vehicles_at)):
        if v is not None:
            try:
                socket.gethostbyname(v)
            except OSError as exc:
                return f"{name} {v}: {exc.strerror or exc}"
    return None


def launch(mission_path: str | Path | None = None, *, lockstep: bool = False, speedup: float = 1.0,
           duration_s: float | None = None, out: str | Path | None = None, port_base: int | None = None,
           agents_per_process: int | str = "auto", checkpoint: str | None = None, max_wall_s: float | None = None,
           quiet: bool = False, backend: str = "pymavlink", force: bool = False, role: str = "both",
           bind: str | None = None, agents_at: str | None = None, vehicles_at: str | None = None,
           mesh_key_file: str | None = None, peer_timeout_s: float = 15.0, connect_timeout_s: float = 120.0,
           sim_processes: int = 0) -> int:
    err = sys.stderr
    agents_per_process = parse_agents_per_process(agents_per_process)
    problem = (check_args(duration_s, speedup, agents_per_process, port_base, peer_timeout_s, connect_timeout_s,
                          sim_processes)
               or check_split(role, bind, agents_at, vehicles_at, mesh_key_file, backend))
    if not problem and role == "agents" and sim_processes:
        problem = "--sim-processes belongs to the vehicle side (--vehicles-only, or a launch of both)"
    if problem:
        print(f"uavlink launch: {problem}", file=err)
        return 2
    split = role != "both"
    bind = bind or "127.0.0.1"
    try:
        mission_path = find_mission(mission_path) if mission_path else DEFAULT_MISSION
    except MissionNotFound as exc:
        print(f"uavlink launch: {exc}", file=err)
        return 2
    if backend == "mavsdk" and (lockstep or speedup != 1.0):
        print("uavlink launch: --backend mavsdk runs in real time only (--speedup 1, no --lockstep): "
              "MAVSDK's timers are wall-clock", file=err)
        return 2
    try:
        mission = load_mission(mission_path)
    except (MissionError, OSError) as exc:
        print(f"uavlink launch: mission {mission_path}: {exc}", file=err)
        return 2
    if duration_s is not None:
        mission = mission.replace(duration_s=float(duration_s))
    this_run = {"mission": mission.name, "seed": mission.seed, "num_uavs": mission.num_uavs, "lockstep": lockstep,
                "speedup": None if lockstep else speedup, "duration_s": mission.duration_s, "port_base": port_base}
    master = None
    if role == "agents":   # the key first: a wrong or missing key file is the likeliest mistake of this side
        from uavlink.flight.protocol.keys import MissingKey, read_key_file

        try:
            master, theirs = read_key_file(mesh_key_file)
        except MissingKey as exc:
            print(f"uavlink launch: {exc}", file=err)
            return 2
        for k, v in this_run.items():
            if theirs.get(k) != v:
                print(f"uavlink launch: the vehicle side's run (--mesh-key-file {mesh_key_file}) has {k} = "
                      f"{theirs.get(k)!r}, this side {v!r}: launch both sides with {SPLIT_MISMATCH_HINT[k]}",
                      file=err)
                return 2
    if agents_per_process == "auto":
        agents_per_process = auto_agents_per_process(mission.num_uavs, usable_cpus(), host_here=role != "agents")
    out = Path(out) if out else Path("runs") / f"{mission.name}{'' if not split else '-' + role}-" \
                                               f"{time.strftime('%Y%m%d-%H%M%S')}"
    held = existing_run(out)
    if held and not force:
        print(f"uavlink launch: {out} already holds a run ({held}); pass --force to overwrite it, "
              f"or choose another --out", file=err)
        return 2
    ckpt = Path(checkpoint) if checkpoint else mission.checkpoint_path()
    from uavlink.flight.agent.decision import Actor, ActorLoadError

    try:
        actor = Actor(ckpt)
    except ActorLoadError as exc:
        where = ("--checkpoint" if checkpoint else
                 f"mission key 'checkpoint' = {mission.checkpoint!r} in {mission_path} (relative to the mission file)")
        from policy.filekind import EXPORTED, wrong_kind_hint

        kind = wrong_kind_hint(ckpt, EXPORTED)
        if kind:  # a training checkpoint: say how to export it rather than "likely corrupted"
            print(f"uavlink launch: {ckpt} (from {where}): {kind}", file=err)
            return 2
        hint = "" if ckpt.exists() else (
            "; export a trained actor there with `uavlink export CHECKPOINT --out "
            f"{ckpt}`, or pass --checkpoint ACTOR.pt")
        print(f"uavlink launch: {exc} (from {where}){hint}", file=err)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    stale = list(out.glob("vehicle-*.tlog")) + list((out / "logs").glob("*"))
    for f in stale + [out / n for n in ("events.jsonl", "summary.json", "summary.png", "host.json")]:
        if f.is_file():
            f.unlink()
    ports = port_layout(port_base)
    # The mission file the children read (with the resolved checkpoint and duration), kept with the run.
    run_mission = out / "mission.toml"
    src = Path(mission_path).read_text()
    lines = [ln for ln in src.splitlines() if not ln.strip().startswith(("checkpoint", "duration_s"))]
    head = [f'checkpoint = "{ckpt.resolve()}"', f"duration_s = {mission.duration_s}"]
    # top-level keys must precede the first table
    first_table = next((k for k, ln in enumerate(lines) if ln.strip().startswith("[")), len(lines))
    run_mission.write_text("\n".join(lines[:first_table] + head + lines[first_table:]) + "\n")
    mode_args = ["--lockstep"] if lockstep else ["--speedup", str(speedup)]
    py = sys.executable
    env = dict(os.environ)
    env.pop("UAVLINK_MESH_KEY", None)      # the children get this run's key on their pipe, nothing else
    env.setdefault("OMP_NUM_THREADS", "1")
    if master is None:
        master = new_master_key()
    key_file = None
    if role == "vehicles":
        from uavlink.flight.protocol.keys import write_key_file

        key_file = Path(mesh_key_file) if mesh_key_file else out / "mesh.key"
        try:
            write_key_file(key_file, master, this_run)
        except OSError as exc:
            print(f"uavlink launch: --mesh-key-file {key_file}: {exc.strerror or exc}", file=err)
            return 2
    mission_id = mission_id_of(mission.name, mission.seed)
    (out / "run.json").write_text(json.dumps({
        "mission": mission.to_dict(), "mission_file": str(mission_path), "checkpoint": str(ckpt),
        "actor_digest": actor.digest, "lockstep": lockstep, "speedup": speedup, "port_base": port_base,
        "agents_per_process": agents_per_process, "backend": backend, "started_unix_s": time.time(),
        "role": role, "sim_processes": sim_processes, **({"key_id": key_id(master)} if split else {}),
        **({"bind": bind, "agents_at": agents_at or "127.0.0.1"} if role == "vehicles" else {}),
        **({"bind": bind, "vehicles_at": vehicles_at} if role == "agents" else {})}, default=str))

    host = None
    if role != "agents":
        split_args = []
        if role == "vehicles":
            split_args = ["--bind", bind, "--agents-at", agents_at or "127.0.0.1",
                          "--connect-timeout-s", str(connect_timeout_s), "--peer-timeout-s", str(peer_timeout_s)]
        host = Runner("host (vehicles, world, radio)",
                      [py, "-m", "uavlink.flight.host", "--mission", str(run_mission), "--out", str(out), *mode_args]
                      + (["--port-base", str(port_base)] if port_base is not None else [])
                      + (["--max-wall-s", str(max_wall_s)] if max_wall_s else []) + split_args
                      + (["--sim-processes", str(sim_processes)] if sim_processes else []),
                      out / "logs" / "host.log", env, pipe_stdout=True, key_payload=host_payload(master),
                      defer_signals=HOST_SIGNALS)
    if role == "agents":
        import socket

        veh_ip = socket.gethostbyname(vehicles_at)
        agent_net = ["--url", f"udpout:{veh_ip}:{{port}}", "--mav-base-port", str(ports.mav_listen),
                     "--mesh-base-port", str(ports.mesh), "--host-port", str(ports.host), "--host-addr", veh_ip,
                     "--bind", bind, "--connect-timeout-s", str(connect_timeout_s),
                     "--peer-timeout-s", str(peer_timeout_s)]
    else:
        agent_net = ["--mav-base-port", str(ports.mav_remote), "--mesh-base-port", str(ports.mesh), "--host-port", str(ports.host)]
    runners: list[Runner] = []
    agents: list[Runner] = []
    signals: list[int] = []
    handled = 0
    rc = 0

    def on_signal(signum: int, _frame: Any) -> None:
        signals.append(signum)

    # Ctrl-C and SIGTERM are counted here and acted on in the loops below, never raised mid-step
    # (a KeyboardInterrupt inside Popen or a queue wait would leave children and tracebacks behind).
    old_handlers = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}

    def interrupts() -> int:
        """Act on the Ctrl-Cs that arrived since the last call: 1st lands, 2nd stops now."""
        nonlocal handled
        while handled < len(signals):
            handled += 1
            if handled == 1:
                print(f"\nuavlink launch: interrupted: {LANDING_NOTICE}", file=err, flush=True)
                if host is not None:
                    host.signal(signal.SIGUSR1)
                for a in agents:
                    a.signal(signal.SIGINT)
            elif handled == 2:
                print("uavlink launch: interrupted again: stopping now", file=err, flush=True)
                for r in runners:
                    r.signal(signal.SIGTERM)
        return handled

    def fail(component: str, message: str) -> int:
        print(f"uavlink launch: {component} failed: {message}", file=err)
        for r in runners:
            r.stop(2.0)
        return 3

    lines_q: queue.Queue = queue.Queue()
    try:
        if host is not None:
            host.start()
            runners.append(host)

            def reader() -> None:
                for line in host.proc.stdout:
                    lines_q.put(line)
                lines_q.put(None)

            threading.Thread(target=reader, daemon=True).start()
            t0 = time.monotonic()
            while True:
                if interrupts():
                    break     # nothing flies yet: stop the host, summarise nothing
                try:
                    line = lines_q.get(timeout=0.2)
                except queue.Empty:
                    line = ""
                if line is None or host.poll() is not None and lines_q.empty() and line == "":
                    code = host.wait(5.0)   # its stdout closed first: wait for the exit code, not None
                    tail = host.log_tail()
                    return fail(host.name, port_clash(tail) or f"exited with {code} before it was ready\n{tail}")
                if line and json.loads(line).get("type") == "ready":
                    break
                if time.monotonic() - t0 > 30:
                    return fail(host.name, "not ready after 30 s")
        if role == "vehicles" and not signals:
            print(f"uavlink launch: vehicle side ready: {mission.num_uavs} vehicles listening on "
                  f"{bind}:{ports.mav_listen}.., radio on {bind}:{ports.host}, agents expected at "
                  f"{agents_at or '127.0.0.1'}; the mesh key is in {key_file} (copy it to the agents' machine "
                  f"for --mesh-key-file; it is removed when this run ends)", file=err, flush=True)
        if role != "vehicles" and not signals:
            m = mission.num_uavs
            groups = [list(range(k, min(k + agents_per_process, m))) for k in range(0, m, agents_per_process)]
            for g in groups:
                name = "agent " + ",".join(map(str, g))
                r = Runner(name, [py, "-m", "uavlink.flight.agent", "--mission", str(run_mission), "--uav",
                                  ",".join(map(str, g)), "--out", str(out), *agent_net, *mode_args,
                                  "--backend", backend],
                           out / "logs" / (f"agent-{g[0]}.log" if len(g) == 1 else f"agent-{g[0]}-{g[-1]}.log"), env,
                           key_payload=agent_payload(master, mission_id, g), defer_signals=AGENT_SIGNALS)
                r.start()
                runners.append(r)
                agents.append(r)
            if not quiet:
                print(f"uavlink launch: started {len(agents)} agent process(es)"
                      + (f" against the vehicle side at {vehicles_at}" if role == "agents" else ""),
                      file=err, flush=True)
        elif host is not None and signals:
            host.signal(signal.SIGTERM)
        del master
        tty = err.isatty()
        progress = ProgressLine(mission.steps)
        host_stopped = False
        stage = ""
        agents_gone = 0.0
        last_print = 0.0
        while True:
            interrupts()
            if host is None:   # the agents side: no status lines, the agents' exits end the run
                if all(a.poll() is not None for a in agents):
                    break
                time.sleep(0.2)
                line = ""
            else:
                try:
                    line = lines_q.get(timeout=0.2)
                except queue.Empty:
                    line = ""
                if line is None:
                    break
            if line:
                try:
                    st = json.loads(line)
                except ValueError:
                    continue
                if st.get("type") == "status" and not quiet and st.get("stage", stage) != stage:
                    stage = st["stage"]   # each stage change on a line of its own (tests wait for them)
                    print(("\n" if tty else "") + f"uavlink launch: stage {stage}", file=err, flush=True)
                if st.get("type") == "status" and not quiet:
                    now = time.monotonic()
                    if tty or now - last_print > 2.0:
                        text = progress.line(st)
                        print(("\r" + text[:200] + "\033[K") if tty else text, file=err, end="" if tty else "\n",
                              flush=True)
                        last_print = now
            for a in agents:
                code = a.poll()
                if code not in (None, 0) and not a.reported and not a.stopped_by_us:
                    a.reported = True
                    print(f"\nuavlink launch: {a.name} exited with {code}\n{a.log_tail()}", file=err)
                    rc = rc or 4
            if host is None:
                continue
            if host.poll() is not None and lines_q.empty():
                break
            if agents and all(a.poll() is not None for a in agents) and host.poll() is None and not host_stopped:
                # Every agent is gone. After a normal landing the host ends by itself; if an agent failed
                # (or the host does not end), nothing else will end the flight: stop the host.
                agents_gone = agents_gone or time.monotonic()
                if any(a.poll() != 0 for a in agents) or time.monotonic() - agents_gone > 15.0:
                    host_stopped = True
                    print("uavlink launch: every agent has exited; stopping the host", file=err)
                    host.signal(signal.SIGTERM)
        if tty and not quiet:
            print("", file=err)
        deadline = time.monotonic() + 10.0
        while host is not None and host.wait(0.2) is None and time.monotonic() < deadline:
            interrupts()
        for a in agents:
            deadline = time.monotonic() + 10.0
            while a.wait(0.2) is None and time.monotonic() < deadline:
                interrupts()
            if a.poll() is None:
                a.stop(2.0)
            if a.proc.returncode not in (0, None) and not a.reported and not a.stopped_by_us:
                a.reported = True
                print(f"uavlink launch: {a.name} exited with {a.proc.returncode}\n{a.log_tail()}", file=err)
                rc = rc or 4
        if host is not None:
            host.wait(5.0)
            if host.proc.returncode not in (0, None) and not host.stopped_by_us:
                print(f"uavlink launch: {host.name} exited with {host.proc.returncode}\n{host.log_tail()}",
                      file=err)
                rc = rc or 5
    finally:
        for r in runners:
            r.stop(3.0)
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
        if key_file is not None:
            try:
                key_file.unlink()   # the key lives as long as the run
            except OSError:
                pass
    interrupted = bool(signals)
    if interrupted:
        rc = EXIT_INTERRUPTED
    if role == "agents":
        return _finish_agents_side(out, mission, rc, interrupted, err)
    from uavlink.flight.runs.summary import build_summary, plot_summary

    if not (out / "host.json").exists():
        print(f"uavlink launch: no host.json in {out}: nothing to summarise", file=err)
        return rc or 5
    if role == "vehicles":
        rc = _check_vehicle_side(out, rc, interrupted, err)
    elif not interrupted:
        rc = _check_agent_results(out, mission, err) or rc
    s = build_summary(out, mission, actor, interrupted)
    try:
        plot_summary(out, mission)
    except Exception as exc:  # noqa: BLE001 - the PNG is a convenience; the JSON is the record
        print(f"uavlink launch: summary.png not written: {exc}", file=err)
    ref = s.get("env_reference", {}).get("coverage_mean")
    print(f"uavlink launch: {mission.name}: {s['steps']} steps, coverage {s['coverage_mean']:.3f}"
          + (f" (env reference {ref:.3f})" if ref is not None else "")
          + f", mesh delivered {s['mesh']['delivered']} / dropped_snr {s['mesh']['dropped_snr']}"
          + f", interrupted {s['interrupted']}; wrote {out}", file=err)
    if role == "vehicles" and s["steps"]:
        print(f"uavlink launch: the agents' traces are on their side; `uavlink merge {out} AGENTS_DIR --out RUN_DIR` "
              f"joins the two into one run directory", file=err)
    return rc


SPLIT_ENDINGS = {"no_agents": 3, "agents_lost": 4, "agents_left": 4}
"""host.json "ended" of a vehicle side that gave up on its agents, and the launcher's exit code for it."""


def _check_vehicle_side(out: Path, rc: int, interrupted: bool, err: Any) -> int:
    """The vehicle side's exit code: the host's own failures as usual (5), but a host that gave up on its
    agents (watchdog.VehicleWatch) is 3 (they never came) or 4 (they were lost or left), with its reason."""
    ended = json.loads((out / "host.json").read_text()).get("ended")
    if ended in SPLIT_ENDINGS and not interrupted:
        print(f"uavlink launch: the vehicle side ended without its agents ({ended}); host.log says why", file=err)
        return SPLIT_ENDINGS[ended]
    return rc


def _finish_agents_side(out: Path, mission: Mission, rc: int, interrupted: bool, err: Any) -> int:
    """The agents side writes what it has (logs/agent-<i>.json, events.jsonl); the summary needs the vehicle
    side's traces too (``uavlink merge``)."""
    from uavlink.flight.runs.summary import merge_events

    if not interrupted:
        scripted = {e.uav for e in mission.events if e.action in ("kill_agent", "kill_vehicle")}
        rc = _check_agent_results(out, mission, err, scripted, remote_host=True) or rc
    decisions = len([e for e in merge_events(out) if "step" in e])
    print(f"uavlink launch: agents side of {mission.name}: {decisions} decisions, interrupted {interrupted}; "
          f"wrote {out}" + (f". `uavlink merge VEHICLES_DIR {out} --out RUN_DIR` joins it with the vehicle side's "
                            f"traces and builds the summary" if decisions else ""), file=err)
    return rc


def _check_agent_results(out: Path, mission: Mission, err: Any, scripted: set[int] | None = None,
                         remote_host: bool = False) -> int:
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


def register(sub: Any) -> None:
    from uavlink.helpfmt import DefaultsHelpFormatter as d

    p = sub.add_parser("launch", help="fly a mission: autopilot_sim vehicles, world, radio and N agents",
                       formatter_class=d,
                       description="Fly a mission through MAVLink: the host process (autopilot_sim vehicles, "
                                   "the world, the radio) and the companion agents. Writes the run directory "
                                   "(README: Missions and run directories).")
    p.add_argument("mission", nargs="?", default=None,
                   help=f"a mission TOML, or the name of a bundled one (`uavlink missions`; "
                        f"default {DEFAULT_MISSION.stem})")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speedup", type=float, default=None, help="free-running sim at X times real time (default 1)")
    g.add_argument("--lockstep", action="store_true", help="deterministic lockstep (the trace tests use it)")
    p.add_argument("--duration", type=float, default=None,
                   help="mission time in seconds (default: the mission file's duration_s)")
    p.add_argument("--out", default=None, help="run directory (default runs/<mission>-<time>)")
    p.add_argument("--force", action="store_true", help="overwrite --out when it already holds a run")
    p.add_argument("--port-base", type=int, default=None,
                   help=f"move every UDP port P: {LAYOUT_TEXT} "
                        "(default: PX4 SITL's 14540.. / 14580.., host 15000, mesh 15100..)")
    p.add_argument("--agents-per-process", default="auto",
                   help="agents sharing one process (each keeps its own sockets and actor); auto: one process per "
                        "core left after the host, but at least 4 agents per process when there are that many")
    p.add_argument("--sim-processes", type=int, default=0,
                   help="run the vehicles in this many processes of their own (0: in the host process, beside the "
                        "world and the radio; README: Vehicles in their own processes)")
    p.add_argument("--checkpoint", default=None,
                   help="exported actor to fly (default: the mission's checkpoint key)")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink",
                   help="the agents' vehicle side: pymavlink (any mode) or MAVSDK (real time only)")
    s = p.add_argument_group("flying across machines (README: Flying across machines)")
    r = s.add_mutually_exclusive_group()
    r.add_argument("--vehicles-only", action="store_true",
                   help="this machine runs the vehicles, the world and the radio; the agents run elsewhere "
                        "(--agents-only); writes the run's mesh key to --mesh-key-file")
    r.add_argument("--agents-only", action="store_true",
                   help="this machine runs the agents only, against the vehicle side at --vehicles-at")
    s.add_argument("--vehicles-at", metavar="HOST", default=None,
                   help="--agents-only: the address of the machine running --vehicles-only")
    s.add_argument("--agents-at", metavar="HOST", default=None,
                   help="--vehicles-only: the address the agents' datagrams come from (default 127.0.0.1)")
    s.add_argument("--bind", metavar="ADDR", default=None,
                   help="the address this side listens on: 0.0.0.0 for another machine to reach it "
                        "(default 127.0.0.1)")
    s.add_argument("--mesh-key-file", metavar="FILE", default=None,
                   help="--vehicles-only: where to write this run's key (default OUT/mesh.key, mode 0600); "
                        "--agents-only: that file, copied here (required: there is no default key)")
    s.add_argument("--peer-timeout", type=float, default=15.0,
                   help="split launch: wall seconds without a datagram from the other side before this side "
                        "gives up with an error")
    s.add_argument("--connect-timeout", type=float, default=120.0,
                   help="split launch: wall seconds for the other side to answer at the start")
    p.set_defaults(func=lambda a: launch(a.mission, lockstep=a.lockstep, speedup=1.0 if a.speedup is None else a.speedup,
                                         duration_s=a.duration, out=a.out, port_base=a.port_base,
                                         agents_per_process=a.agents_per_process, checkpoint=a.checkpoint,
                                         quiet=a.quiet, backend=a.backend, force=a.force,
                                         role="vehicles" if a.vehicles_only else "agents" if a.agents_only else "both",
                                         bind=a.bind, agents_at=a.agents_at, vehicles_at=a.vehicles_at,
                                         mesh_key_file=a.mesh_key_file, peer_timeout_s=a.peer_timeout,
                                         connect_timeout_s=a.connect_timeout, sim_processes=a.sim_processes))
