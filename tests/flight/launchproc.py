"""`uavlink launch ...` in a subprocess, its stderr read line by line (shared by the flight tests that
drive a launcher from outside: Ctrl-C, split launches, killed agents)."""

import queue
import subprocess
import sys
import threading
import time


class LaunchProcess:
    def __init__(self, args):
        cmd = [sys.executable, "-m", "uavlink", "launch", *map(str, args)]
        self.p = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._q: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stderr:
            self._q.put(line)
        self._q.put(None)

    def wait_for(self, text, timeout_s=120.0):
        """Read stderr until a line holds ``text``; AssertionError (with the stderr so far) if it never does."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self._q.get(timeout=0.05)
            except queue.Empty:
                if self.p.poll() is not None and self._q.empty():
                    break
                continue
            if line is None:
                break
            self.lines.append(line)
            if text in line:
                return
        raise AssertionError(f"never saw {text!r}; stderr so far:\n{''.join(self.lines)[-3000:]}")

    def finish(self, timeout_s=180.0):
        """Wait for the exit: (exit code, the whole stderr). Kills the launcher if it overstays."""
        try:
            rc = self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.p.kill()
            raise
        while True:
            line = self._q.get(timeout=5)
            if line is None:
                break
            self.lines.append(line)
        return rc, "".join(self.lines)
