"""Each child process of a launch as an object (PX4 mavsdk_tests process_helper style).

A :class:`Runner` owns its command and its log file in RUN_DIR/logs/, starts in its own process group (so a
terminal Ctrl-C reaches only the launcher, which then lands the vehicles in order), gets its keys on
an inherited pipe (``--key-fd``), and is terminated, waited for and killed at exit.
"""

from __future__ import annotations

import atexit
import os
import signal
import subprocess
from collections.abc import Sequence
from pathlib import Path

from uavlink.flight.protocol.keys import key_pipe

AGENT_SIGNALS = (signal.SIGINT, signal.SIGTERM)
HOST_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1)
"""What each child blocks until its handlers are set (it unblocks them itself; see Runner.defer_signals)."""


class LaunchError(RuntimeError):
    """A component failed; ``component`` names it."""

    def __init__(self, component: str, message: str) -> None:
        self.component = component
        super().__init__(f"{component}: {message}")


class Runner:
    """One child process with its log file."""

    def __init__(
        self,
        name: str,
        cmd: Sequence[str],
        log_path: Path,
        env: dict[str, str] | None = None,
        pipe_stdout: bool = False,
        key_payload: bytes | None = None,
        defer_signals: tuple[int, ...] = (),
    ) -> None:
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

    def start(self) -> Runner:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "w")
        cmd, fds = self.cmd, ()
        if self.key_payload is not None:
            fd = key_pipe(self.key_payload)
            cmd, fds = cmd + ["--key-fd", str(fd)], (fd,)
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, self.defer_signals) if self.defer_signals else None
        try:  # (the child inherits this thread's signal mask across fork and exec)
            self.proc = subprocess.Popen(
                cmd,
                stdout=subprocess.PIPE if self.pipe_stdout else self._log,
                stderr=self._log,
                env=self.env,
                start_new_session=True,
                text=True,
                pass_fds=fds,
            )
        finally:
            if mask is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            for fd in fds:
                os.close(fd)  # the child has its copy; ours would keep the pipe alive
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
