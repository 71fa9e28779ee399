"""Sim clock helpers. The sim clock is the only clock of the vehicles; only the
run loop (server.py) looks at the wall clock, to pace the sim.

* Speed-up X: sim tick k (time k * dt) is due at wall time ``t0 + k * dt / X``.
* Lockstep: the sim advances one control period when every live vehicle has
  received a setpoint, or when the wall-clock guard expires.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

__all__ = ["TickStats", "wall_monotonic_s", "wall_unix_s"]


def wall_monotonic_s() -> float:
    return time.monotonic()


def wall_unix_s() -> float:
    return time.time()


@dataclass
class TickStats:
    """Pacing statistics of the run loop (wall-clock seconds)."""

    ticks: int = 0
    periods: int = 0
    overruns: int = 0
    """Ticks that started more than one tick period after their wall deadline (speed-up mode)."""
    max_lateness_s: float = 0.0
    lockstep_guard_expiries: int = 0
    lockstep_startup_timeouts: int = 0
    lockstep_dropped: int = 0
    """Lockstep: times the barrier stopped waiting for a silent vehicle (SimConfig.lockstep_drop_after)."""
    lateness_samples_s: list[float] = field(default_factory=list)
    """Up to the last 20 000 tick latenesses (speed-up mode), for percentiles."""

    def record_lateness(self, late_s: float, tick_wall_s: float) -> None:
        if late_s > self.max_lateness_s:
            self.max_lateness_s = late_s
        if late_s > tick_wall_s:
            self.overruns += 1
        s = self.lateness_samples_s
        s.append(late_s)
        if len(s) > 40000:
            del s[:20000]

    def percentile_lateness_s(self, q: float) -> float:
        s = sorted(self.lateness_samples_s)
        if not s:
            return 0.0
        return s[min(len(s) - 1, int(q * len(s)))]

    def as_dict(self) -> dict:
        return {
            "ticks": self.ticks,
            "periods": self.periods,
            "overruns": self.overruns,
            "max_lateness_s": self.max_lateness_s,
            "p99_lateness_s": self.percentile_lateness_s(0.99),
            "lockstep_guard_expiries": self.lockstep_guard_expiries,
            "lockstep_startup_timeouts": self.lockstep_startup_timeouts,
            "lockstep_dropped": self.lockstep_dropped,
        }
