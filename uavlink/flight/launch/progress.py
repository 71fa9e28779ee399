"""The launcher's progress line, from the host's status records (one every few periods).

Every column is labelled: sim time, phase, mission step out of the total, the coverage of the
current step and the mean so far (over the status samples seen, which is close to, not equal to,
summary.json's mean over every step), the UAV pairs linked, the vehicles' modes, wall time and an
ETA of the mission phase from the wall-clock rate of the steps flown so far.
"""

from __future__ import annotations

from collections import Counter
from typing import Any


class ProgressLine:
    def __init__(self, total_steps: int) -> None:
        self.total = total_steps
        self._cov_sum = 0.0
        self._cov_n = 0
        self._first: tuple[int, float] | None = None  # (step, wall s) of the first mission status

    def line(self, st: dict[str, Any]) -> str:
        step, wall, phase = int(st.get("step", 0)), float(st.get("wall", 0.0)), st.get("phase", "")
        cov = st.get("coverage")
        if cov is not None and step >= 1:
            self._cov_sum += cov
            self._cov_n += 1
        eta = "-"
        if phase == "mission":
            if self._first is None:
                self._first = (step, wall)
            s0, w0 = self._first
            if step > s0 and wall > w0:
                eta = f"{(self.total - step) * (wall - w0) / (step - s0):.0f}s"
        elif phase == "done":
            eta = "landing"
        modes = Counter(m.replace("AUTO.", "") for m in st.get("modes", []))
        mode_txt = " ".join(f"{m}x{n}" for m, n in modes.items()) or "-"
        links = st.get("links")
        now = "  -  " if cov is None else f"{cov:5.2f}"
        mean = "  -  " if not self._cov_n else f"{self._cov_sum / self._cov_n:5.2f}"
        return (
            f"sim {st.get('t', 0.0):6.1f}s | {phase:<7} | step {max(step, 0):>4}/{self.total} | "
            f"coverage now {now} mean {mean} | linked pairs {'-' if links is None else links} | "
            f"modes {mode_txt} | wall {wall:.0f}s | ETA {eta}"
        )
