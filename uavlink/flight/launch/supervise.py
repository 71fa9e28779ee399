"""The second step of ``uavlink launch``: start the planned processes and follow them to the end.

:class:`Supervisor` starts the host (when this side runs it) and waits for its ``ready`` line, starts
the agent processes, shows the host's status lines as a progress line, notices agents that fail, and
acts on Ctrl-C: the first lands every vehicle (``LANDING_NOTICE``), the second stops every process
now. Its result is the exit code so far and whether the run was interrupted; the summary is the
third step's (:mod:`uavlink.flight.launch.finish`).
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from uavlink.flight.launch.plan import Planned
from uavlink.flight.launch.progress import ProgressLine
from uavlink.flight.launch.runner import AGENT_SIGNALS, HOST_SIGNALS, Runner
from uavlink.flight.mission.model import Mission
from uavlink.flight.protocol.keys import agent_payload, host_payload
from uavlink.flight.protocol.mesh import mission_id_of
from uavlink.flight.protocol.plan import HOST_MODULE, ProcessPlan, RunPlan
from uavlink.flight.protocol.ports import LAYOUT_TEXT

LANDING_NOTICE = "landing (Ctrl-C again to stop now)"
READY_TIMEOUT_S = 30.0
AGENTS_GONE_GRACE_S = 15.0
"""After a normal landing the host ends by itself within this long once every agent has exited."""

_BIND = (re.compile(r"cannot bind UDP ([\d.]+):(\d+)"), re.compile(r"bind on address \('([\d.]+)', (\d+)\)"))


def port_clash(log_text: str) -> str | None:
    """A one-line explanation when a child's log shows a UDP port already taken, or None."""
    if "in use" not in log_text.lower():
        return None
    for rx in _BIND:
        m = rx.search(log_text)
        if m:
            return (
                f"UDP port {m.group(2)} on {m.group(1)} is already in use (another uavlink launch, "
                f"autopilot-sim or PX4 SITL?); pass --port-base P to move every port of this launch "
                f"({LAYOUT_TEXT})"
            )
    return None


def status_of(line: str) -> dict[str, Any] | None:
    """One of the host's stdout lines as its JSON object, or None when it is not one (a stray print)."""
    try:
        st = json.loads(line)
    except ValueError:
        return None
    return st if isinstance(st, dict) else None


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("UAVLINK_MESH_KEY", None)  # the children get this run's key on their pipe, nothing else
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


class Supervisor:
    """The running launch: its processes, the Ctrl-Cs counted so far and the exit code so far."""

    def __init__(self, planned: Planned, quiet: bool = False, err: Any = None) -> None:
        self.plan: RunPlan = planned.plan
        self.mission: Mission = planned.mission
        self.out = planned.out
        self.quiet = quiet
        self.err = err if err is not None else sys.stderr
        self.key_file = planned.key_file
        self._master = planned.master
        self.env = child_env()
        self.host: Runner | None = None
        self.agents: list[Runner] = []
        self.runners: list[Runner] = []
        self.signals: list[int] = []
        self.handled = 0
        self.rc = 0
        self.lines: queue.Queue[str | None] = queue.Queue()

    # ------------------------------------------------------------------ processes
    def _runner(self, proc: ProcessPlan, key: bytes, defer: tuple[int, ...], pipe_stdout: bool = False) -> Runner:
        plan_file = Path(self.plan.out) / "run.json"
        return Runner(
            proc.name,
            self.plan.argv(proc, plan_file),
            self.out / proc.log,
            self.env,
            pipe_stdout=pipe_stdout,
            key_payload=key,
            defer_signals=defer,
        )

    def _start_host(self) -> int | None:
        """Start the host and wait for its ready line: None, or the exit code of a failed start."""
        proc = next(p for p in self.plan.processes if p.module == HOST_MODULE)
        assert self._master is not None
        self.host = self._runner(proc, host_payload(self._master), HOST_SIGNALS, pipe_stdout=True).start()
        self.runners.append(self.host)
        host = self.host

        def reader() -> None:
            assert host.proc is not None and host.proc.stdout is not None
            for line in host.proc.stdout:
                self.lines.put(line)
            self.lines.put(None)

        threading.Thread(target=reader, daemon=True).start()
        t0 = time.monotonic()
        while True:
            if self.interrupts():
                return None  # nothing flies yet: stop the host, summarise nothing
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                line = ""
            if line is None or host.poll() is not None and self.lines.empty() and line == "":
                code = host.wait(5.0)  # its stdout closed first: wait for the exit code, not None
                tail = host.log_tail()
                return self._fail(host.name, port_clash(tail) or f"exited with {code} before it was ready\n{tail}")
            st = status_of(line) if line else None
            if st is not None and st.get("type") == "ready":
                return None
            if time.monotonic() - t0 > READY_TIMEOUT_S:
                return self._fail(host.name, f"not ready after {READY_TIMEOUT_S:g} s")

    def _start_agents(self) -> None:
        assert self._master is not None
        mid = mission_id_of(self.mission.name, self.mission.seed)
        for proc in self.plan.processes:
            if proc.module == HOST_MODULE:
                continue
            r = self._runner(proc, agent_payload(self._master, mid, list(proc.uavs)), AGENT_SIGNALS).start()
            self.runners.append(r)
            self.agents.append(r)
        if not self.quiet:
            print(
                f"uavlink launch: started {len(self.agents)} agent process(es)"
                + (f" against the vehicle side at {self._vehicles_at()}" if self.plan.role == "agents" else ""),
                file=self.err,
                flush=True,
            )

    def _vehicles_at(self) -> str:
        return self.plan.agents.host_addr if self.plan.agents is not None else ""

    def _fail(self, component: str, message: str) -> int:
        print(f"uavlink launch: {component} failed: {message}", file=self.err)
        for r in self.runners:
            r.stop(2.0)
        return 3

    # ------------------------------------------------------------------ Ctrl-C
    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.signals.append(signum)

    def interrupts(self) -> int:
        """Act on the Ctrl-Cs that arrived since the last call: 1st lands, 2nd stops now."""
        while self.handled < len(self.signals):
            self.handled += 1
            if self.handled == 1:
                print(f"\nuavlink launch: interrupted: {LANDING_NOTICE}", file=self.err, flush=True)
                if self.host is not None:
                    self.host.signal(signal.SIGUSR1)
                for a in self.agents:
                    a.signal(signal.SIGINT)
            elif self.handled == 2:
                print("uavlink launch: interrupted again: stopping now", file=self.err, flush=True)
                for r in self.runners:
                    r.signal(signal.SIGTERM)
        return self.handled

    @property
    def interrupted(self) -> bool:
        return bool(self.signals)

    # ------------------------------------------------------------------ the run
    def run(self) -> int | None:
        """Start, follow and wind down every process. None when the run flew (or was interrupted), else the
        exit code of a start that failed (nothing to summarise)."""
        # Ctrl-C and SIGTERM are counted here and acted on in the loops, never raised mid-step (a
        # KeyboardInterrupt inside Popen or a queue wait would leave children and tracebacks behind).
        old = {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            if self.plan.host is not None:
                failed = self._start_host()
                if failed is not None:
                    return failed
            if self.plan.role == "vehicles" and not self.signals:
                self._say_vehicle_side_ready()
            if self.plan.agents is not None and not self.signals:
                self._start_agents()
            elif self.host is not None and self.signals:
                self.host.signal(signal.SIGTERM)
            self._master = None
            self._follow()
            self._wind_down()
        finally:
            for r in self.runners:
                r.stop(3.0)
            for sig, h in old.items():
                signal.signal(sig, h)
            if self.key_file is not None:
                try:
                    self.key_file.unlink()  # the key lives as long as the run
                except OSError:
                    pass
        return None

    def _say_vehicle_side_ready(self) -> None:
        hp, ports = self.plan.host, self.plan.ports
        assert hp is not None
        print(
            f"uavlink launch: vehicle side ready: {self.mission.num_uavs} vehicles listening on "
            f"{hp.bind}:{ports.mav_listen}.., radio on {hp.bind}:{ports.host}, agents expected at "
            f"{hp.agents_at}; the mesh key is in {self.key_file} (copy it to the agents' machine "
            f"for --mesh-key-file; it is removed when this run ends)",
            file=self.err,
            flush=True,
        )

    def _next_line(self) -> str | None:
        """The host's next stdout line ("" when none came within 0.2 s; None once its stdout closed)."""
        if self.host is None:  # the agents side: no status lines, the agents' exits end the run
            time.sleep(0.2)
            return ""
        try:
            return self.lines.get(timeout=0.2)
        except queue.Empty:
            return ""

    def _follow(self) -> None:
        """Show the host's progress and notice failed agents until the flight ends."""
        tty = self.err.isatty()
        progress = ProgressLine(self.mission.steps)
        host_stopped, stage, agents_gone, last_print = False, "", 0.0, 0.0
        while True:
            self.interrupts()
            if self.host is None and all(a.poll() is not None for a in self.agents):
                break
            line = self._next_line()
            if line is None:
                break
            st = status_of(line) if line else None
            if st is not None and st.get("type") == "status" and not self.quiet:
                if st.get("stage", stage) != stage:
                    stage = st["stage"]  # each stage change on a line of its own (tests wait for them)
                    print(("\n" if tty else "") + f"uavlink launch: stage {stage}", file=self.err, flush=True)
                now = time.monotonic()
                if tty or now - last_print > 2.0:
                    text = progress.line(st)
                    print(
                        ("\r" + text[:200] + "\033[K") if tty else text,
                        file=self.err,
                        end="" if tty else "\n",
                        flush=True,
                    )
                    last_print = now
            self._note_failed_agents(leading="\n")
            host = self.host
            if host is None:
                continue
            if host.poll() is not None and self.lines.empty():
                break
            if (
                self.agents
                and all(a.poll() is not None for a in self.agents)
                and host.poll() is None
                and not host_stopped
            ):
                # Every agent is gone. After a normal landing the host ends by itself; if an agent failed
                # (or the host does not end), nothing else will end the flight: stop the host.
                agents_gone = agents_gone or time.monotonic()
                if any(a.poll() != 0 for a in self.agents) or time.monotonic() - agents_gone > AGENTS_GONE_GRACE_S:
                    host_stopped = True
                    print("uavlink launch: every agent has exited; stopping the host", file=self.err)
                    host.signal(signal.SIGTERM)
        if tty and not self.quiet:
            print("", file=self.err)

    def _note_failed_agents(self, leading: str = "") -> None:
        for a in self.agents:
            code = a.poll()
            if code not in (None, 0) and not a.reported and not a.stopped_by_us:
                a.reported = True
                print(f"{leading}uavlink launch: {a.name} exited with {code}\n{a.log_tail()}", file=self.err)
                self.rc = self.rc or 4

    def _wait(self, r: Runner, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while r.wait(0.2) is None and time.monotonic() < deadline:
            self.interrupts()

    def _wind_down(self) -> None:
        """Give every process its time to end (acting on Ctrl-Cs meanwhile), then take their exit codes."""
        if self.host is not None:
            self._wait(self.host, 10.0)
        for a in self.agents:
            self._wait(a, 10.0)
            if a.poll() is None:
                a.stop(2.0)
        self._note_failed_agents()
        if self.host is not None:
            self.host.wait(5.0)
            code = self.host.proc.returncode if self.host.proc is not None else None
            if code not in (0, None) and not self.host.stopped_by_us:
                print(f"uavlink launch: {self.host.name} exited with {code}\n{self.host.log_tail()}", file=self.err)
                self.rc = self.rc or 5
