"""``uavlink launch``: the host (vehicles + world + radio) and the agents as process objects.

Each process is a :class:`Runner` (PX4 mavsdk_tests process_helper style):
it owns its command and its log file in DIR/logs/, starts in its own
session (so a terminal Ctrl-C reaches only the launcher, which then lands
the vehicles in order), and is terminated, waited for and killed at exit.

Keys: a fresh random master key per run, handed to each child through an
inherited pipe (``--key-fd``), never on argv, in the environment or on disk
(see ``keys.py`` and SECURITY.md).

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

from .catalog import MissionNotFound, find_mission
from .host import Ports
from .keys import agent_payload, host_payload, key_pipe, new_master_key
from .mesh import mission_id_of
from .mission import DEFAULT_MISSION, Mission, MissionError, load_mission
from .progress import ProgressLine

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


def check_args(duration_s: float | None, speedup: float, agents_per_process: int, port_base: int | None) -> str | None:
    """The launch options that a child process would otherwise die on, checked up front: the problem
    in one line, or None."""
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        return f"--duration must be a positive number of seconds, got {duration_s:g}"
    if not (math.isfinite(speedup) and speedup > 0):
        return f"--speedup must be a positive number (1 = real time), got {speedup:g}"
    if agents_per_process < 1:
        return f"--agents-per-process must be >= 1, got {agents_per_process}"
    if port_base is not None and not 1024 <= port_base <= 65535 - 2200 - 200:
        return f"--port-base must be in 1024..{65535 - 2400} (the launch uses PORT .. PORT+2100+M), got {port_base}"
    return None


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
                    f"(vehicles P.. and P+1000.., host P+2000, mesh P+2100..)")
    return None


def launch(mission_path: str | Path | None = None, *, lockstep: bool = False, speedup: float = 1.0,
           duration_s: float | None = None, out: str | Path | None = None, port_base: int | None = None,
           agents_per_process: int = 1, checkpoint: str | None = None, max_wall_s: float | None = None,
           quiet: bool = False, backend: str = "pymavlink", force: bool = False) -> int:
    err = sys.stderr
    problem = check_args(duration_s, speedup, agents_per_process, port_base)
    if problem:
        print(f"uavlink launch: {problem}", file=err)
        return 2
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
    out = Path(out) if out else Path("runs") / f"{mission.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    held = existing_run(out)
    if held and not force:
        print(f"uavlink launch: {out} already holds a run ({held}); pass --force to overwrite it, "
              f"or choose another --out", file=err)
        return 2
    ckpt = Path(checkpoint) if checkpoint else mission.checkpoint_path()
    from .policy import Actor, ActorLoadError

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
    ports = Ports(port_base)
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
    master = new_master_key()
    mission_id = mission_id_of(mission.name, mission.seed)
    (out / "run.json").write_text(json.dumps({
        "mission": mission.to_dict(), "mission_file": str(mission_path), "checkpoint": str(ckpt),
        "actor_digest": actor.digest, "lockstep": lockstep, "speedup": speedup, "port_base": port_base,
        "agents_per_process": agents_per_process, "backend": backend, "started_unix_s": time.time()}, default=str))

    host = Runner("host (vehicles, world, radio)",
                  [py, "-m", "uavlink.flight.host", "--mission", str(run_mission), "--out", str(out), *mode_args]
                  + (["--port-base", str(port_base)] if port_base is not None else [])
                  + (["--max-wall-s", str(max_wall_s)] if max_wall_s else []),
                  out / "logs" / "host.log", env, pipe_stdout=True, key_payload=host_payload(master),
                  defer_signals=HOST_SIGNALS)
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
        if not signals:
            m = mission.num_uavs
            groups = [list(range(k, min(k + agents_per_process, m))) for k in range(0, m, agents_per_process)]
            for g in groups:
                name = "agent " + ",".join(map(str, g))
                r = Runner(name, [py, "-m", "uavlink.flight.agent_process", "--mission", str(run_mission), "--uav",
                                  ",".join(map(str, g)), "--out", str(out), *ports.args(), *mode_args,
                                  "--backend", backend],
                           out / "logs" / (f"agent-{g[0]}.log" if len(g) == 1 else f"agent-{g[0]}-{g[-1]}.log"), env,
                           key_payload=agent_payload(master, mission_id, g), defer_signals=AGENT_SIGNALS)
                r.start()
                runners.append(r)
                agents.append(r)
            if not quiet:
                print(f"uavlink launch: started {len(agents)} agent process(es)", file=err, flush=True)
        else:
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
        while host.wait(0.2) is None and time.monotonic() < deadline:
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
        host.wait(5.0)
        if host.proc.returncode not in (0, None) and not host.stopped_by_us:
            print(f"uavlink launch: {host.name} exited with {host.proc.returncode}\n{host.log_tail()}", file=err)
            rc = rc or 5
    finally:
        for r in runners:
            r.stop(3.0)
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
    interrupted = bool(signals)
    if interrupted:
        rc = EXIT_INTERRUPTED
    from .summary import build_summary, plot_summary

    if not (out / "host.json").exists():
        print(f"uavlink launch: no host.json in {out}: nothing to summarise", file=err)
        return rc or 5
    if not interrupted:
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
    return rc


def _check_agent_results(out: Path, mission: Mission, err: Any) -> int:
    """An agent that stopped without the mission saying so is a failure, even when its process exited 0
    (e.g. it obeyed a kill the mission did not script). Returns 4 when one did, else 0."""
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
            bad.append(f"agent {i} did not finish (phase {res.get('phase')}, error {res.get('error')})")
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
                   help="move every UDP port: vehicles PORT.. and PORT+1000.., host PORT+2000, mesh PORT+2100.. "
                        "(default: PX4 SITL's 14540.. / 14580.., host 15000, mesh 15100..)")
    p.add_argument("--agents-per-process", type=int, default=1,
                   help="agents sharing one process (each keeps its own sockets and actor)")
    p.add_argument("--checkpoint", default=None,
                   help="exported actor to fly (default: the mission's checkpoint key)")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink",
                   help="the agents' vehicle side: pymavlink (any mode) or MAVSDK (real time only)")
    p.set_defaults(func=lambda a: launch(a.mission, lockstep=a.lockstep, speedup=1.0 if a.speedup is None else a.speedup,
                                         duration_s=a.duration, out=a.out, port_base=a.port_base,
                                         agents_per_process=a.agents_per_process, checkpoint=a.checkpoint,
                                         quiet=a.quiet, backend=a.backend, force=a.force))
