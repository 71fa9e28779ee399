"""An EKF2-like local-position estimate: the true state some ticks ago plus slowly varying errors.

Each of the six errors (north, east, down position; the three velocities) is a first-order
Gauss-Markov process, x <- phi x + sigma sqrt(1 - phi^2) w with phi = exp(-dt / corr) and w a
standard normal, drawn from a ``random.Random`` seeded by (seed, system id), so a lockstep run is
the same run every time. The estimate is what LOCAL_POSITION_NED and GLOBAL_POSITION_INT report and
what the px4 profile's velocity loop feeds back.
"""

from __future__ import annotations

import math
import random
from collections import deque

from .model import PointMassState
from .profiles import EstimatorNoise

__all__ = ["Estimator", "Estimate"]


class Estimate:
    """The estimated position and velocity (NED), with the attributes the streams read."""

    __slots__ = ("n_m", "e_m", "d_m", "vn_m_s", "ve_m_s", "vd_m_s")

    def __init__(self, n=0.0, e=0.0, d=0.0, vn=0.0, ve=0.0, vd=0.0) -> None:
        self.n_m, self.e_m, self.d_m = n, e, d
        self.vn_m_s, self.ve_m_s, self.vd_m_s = vn, ve, vd

    @property
    def pos_ned_m(self) -> tuple[float, float, float]:
        return (self.n_m, self.e_m, self.d_m)

    @property
    def vel_ned_m_s(self) -> tuple[float, float, float]:
        return (self.vn_m_s, self.ve_m_s, self.vd_m_s)


class Estimator:
    def __init__(self, noise: EstimatorNoise, seed: int, sysid: int, dt_s: float) -> None:
        self.noise = noise
        self._rng = random.Random((int(seed) & 0xFFFFFFFF) * 1000 + int(sysid))
        self._err = [0.0] * 6
        self._dt = dt_s
        self._delay = max(0, int(round(noise.latency_s / dt_s)))
        self._past: deque[Estimate] = deque(maxlen=self._delay + 1)
        self.current = Estimate()

    def reset(self, s: PointMassState) -> None:
        """Start from the true state (boot, a teleport): no error, no history."""
        self._past.clear()
        self.current = Estimate(s.n_m, s.e_m, s.d_m, s.vn_m_s, s.ve_m_s, s.vd_m_s)
        self._past.append(self.current)

    def update(self, s: PointMassState, dt_s: float) -> Estimate:
        """Advance the errors by ``dt_s`` and return the estimate of the true state ``latency`` ago."""
        nz = self.noise
        err = self._err
        for k, (sigma, corr) in enumerate(
            ((nz.pos_sigma_m, nz.pos_corr_s),) * 3 + ((nz.vel_sigma_m_s, nz.vel_corr_s),) * 3
        ):
            if sigma <= 0:
                continue
            phi = math.exp(-dt_s / corr)
            err[k] = phi * err[k] + sigma * math.sqrt(1.0 - phi * phi) * self._rng.gauss(0.0, 1.0)
        self._past.append(
            Estimate(
                s.n_m + err[0],
                s.e_m + err[1],
                s.d_m + err[2],
                s.vn_m_s + err[3],
                s.ve_m_s + err[4],
                s.vd_m_s + err[5],
            )
        )
        self.current = self._past[0]
        return self.current
