"""The flight-stack world: ground nodes, the sensing feed and the per-step score.

Pure: fed with the vehicles' true states at every control-period boundary
(``on_period``), it returns what to send to whom and what to log. It uses
the env's own code: node mobility (``core.initial_state`` /
``core.step_nodes`` on key = scenario_key(seed, 0), numpy, B = 1), the
sensing rule (``sensing_mask``) and the metric (``coverage_stats``).

Phases:
  startup   vehicles take off, enter offboard and fly to the env's start
            positions; the nodes are frozen at their initial state.
  mission   step k = 0 .. T: step 0 is the first period boundary at which
            every live vehicle is in OFFBOARD, at altitude, on its start
            position and at rest. Nodes move one env step per period.
  done      after step T: the agents land.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavlink.flight.mission.model import Event, Mission
from uavlink.flight.protocol.control import Tick
from uavlink.world import core
from uavlink.world.channel import adjacency, link_snr_db
from uavlink.world.dynamics import node_velocity
from uavlink.world.frames import ned_to_env, ned_vel_to_env
from uavlink.world.metrics import coverage_stats, uav_node_distance_m
from uavlink.world.observation import sensing_mask, uav_sensing_mask
from uavlink.world.rng import scenario_key

START_POS_TOL_M = 0.1
START_ALT_TOL_M = 0.2
START_SPEED_TOL_M_S = 0.1
START_HOLD_S = 1.5
"""The start conditions must hold this long (sim) before step 0: the agents learn the OFFBOARD mode from
the 1 Hz heartbeat, so every agent knows it is in control when the mission begins."""


@dataclass(frozen=True)
class Truth:
    """The part of a vehicle's true state the world reads (NED, home = area centre)."""

    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    mode: str
    armed: bool
    alive: bool = True


@dataclass
class PeriodOutput:
    ticks: dict[int, Tick]
    """agent index -> its tick."""
    record: dict[str, Any]
    """one line of world.jsonl."""
    actions: list[tuple[str, Any]] = field(default_factory=list)
    """host actions from scripted events: ("kill_agent", i), ("kill_vehicle", i), ("extra_loss", p), ("link_loss", (i, p))."""
    positions_ned: np.ndarray | None = None
    """[M, 3] true positions for the radio, at mission steps only."""
    score: Any = None
    """Call it once, after sending the ticks: adds the step's coverage, overlap and links to ``record``
    (kept off the control path: the agents start their step while the host scores it)."""


class WorldCore:
    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self.p = p = mission.world
        self.key = scenario_key(mission.seed, 0)
        st = core.initial_state(np.asarray([self.key], np.int64), p)
        self.start_xy = st.uav_pos_m[0].copy()  # [M, 2] float32
        self.node_pos, self.node_wp, self.node_speed = st.node_pos_m, st.node_wp_m, st.node_speed_m_s
        self.phase = "startup"
        self.step = -1
        self.steps = mission.steps
        self.t0_s: float | None = None
        self._ready_since: float | None = None
        self.period = 0
        self.dead_agents: set[int] = set()
        self.dead_vehicles: set[int] = set()
        self._events: list[Event] = list(mission.events)
        self.coverage: list[float] = []
        self.overlap: list[float] = []

    # -------------------------------------------------------------- helpers
    def node_vel(self) -> np.ndarray:
        return node_velocity(self.node_pos, self.node_wp, self.node_speed)

    def _ready(self, truths: Sequence[Truth]) -> bool:
        alt = self.p.altitude_m
        for i, t in enumerate(truths):
            if not t.alive or i in self.dead_vehicles:
                continue
            n, e, d = t.pos_ned_m
            xy, _ = ned_to_env(np.asarray([n, e, d], np.float64), self.p.area_m)
            if t.mode != "OFFBOARD" or abs(-d - alt) > START_ALT_TOL_M:
                return False
            if (
                math.hypot(*(xy - self.start_xy[i])) > START_POS_TOL_M
                or math.hypot(*t.vel_ned_m_s) > START_SPEED_TOL_M_S
            ):
                return False
        return True

    # -------------------------------------------------------------- the period
    def on_period(self, sim_time_s: float, truths: Sequence[Truth]) -> PeriodOutput:
        p = self.p
        self.period += 1
        actions = self._advance(sim_time_s, truths)

        ned = np.asarray([t.pos_ned_m for t in truths], np.float64)
        vel_ned = np.asarray([t.vel_ned_m_s for t in truths], np.float64)
        xy64, alt = ned_to_env(ned, p.area_m)
        uav_xy = xy64.astype(np.float32)
        uav_vel = ned_vel_to_env(vel_ned).astype(np.float32)
        node_vel = self.node_vel()
        flying = np.asarray([t.alive and i not in self.dead_vehicles for i, t in enumerate(truths)])
        record: dict[str, Any] = {
            "t": round(sim_time_s, 6),
            "period": self.period,
            "phase": self.phase,
            "step": self.step,
            "uav_xy": uav_xy.tolist(),
            "uav_alt": alt.tolist(),
            "uav_vel": uav_vel.tolist(),
            "modes": [t.mode for t in truths],
            "armed": [bool(t.armed) for t in truths],
            "alive": flying.tolist(),
            "node_xy": self.node_pos[0].tolist(),
        }
        out_pos = ned.copy() if self.phase == "mission" and flying.any() else None
        score = self._scorer(record, out_pos, ned, uav_xy, flying)

        if self.phase == "mission" and self.step >= self.steps:
            self.phase = "done"
            record["phase"] = "done"

        ticks = self._ticks(sim_time_s, len(truths), uav_xy, uav_vel, node_vel, flying)
        return PeriodOutput(ticks, record, actions, out_pos, score)

    def _advance(self, sim_time_s: float, truths: Sequence[Truth]) -> list[tuple[str, Any]]:
        """One period of the phase machine: the startup hold, the nodes' env step, the scripted events due."""
        p = self.p
        actions: list[tuple[str, Any]] = []
        if self.phase == "startup":
            if not self._ready(truths):
                self._ready_since = None
            elif self._ready_since is None:
                self._ready_since = sim_time_s
            elif sim_time_s - self._ready_since >= START_HOLD_S - 1e-9:
                self.phase, self.step, self.t0_s = "mission", 0, sim_time_s
        elif self.phase == "mission":
            self.step += 1
            pos, wp, speed = core.step_nodes(
                self.node_pos,
                self.node_wp,
                self.node_speed,
                np.asarray([self.key], np.int64),
                np.asarray([self.step], np.int64),
                p,
            )
            self.node_pos, self.node_wp, self.node_speed = pos, wp, speed
        if self.phase == "mission" and self.step < self.steps:
            while self._events and self._events[0].step(p.dt_s) <= self.step:
                ev = self._events.pop(0)
                actions.append(self._apply(ev))
        return actions

    def _scorer(
        self,
        record: dict[str, Any],
        out_pos: np.ndarray | None,
        ned: np.ndarray,
        uav_xy: np.ndarray,
        flying: np.ndarray,
    ) -> Any:
        """The step's deferred scoring (see :attr:`PeriodOutput.score`), bound to this period's state."""
        p = self.p
        scored_step, node_pos = self.step, self.node_pos  # arrays are replaced each step, never mutated

        def score() -> None:
            if out_pos is None:
                return
            stats = coverage_stats(uav_xy[flying][None], node_pos, p)
            record["coverage"] = float(stats.coverage[0])
            record["overlap_rate"] = float(stats.overlap_rate[0])
            record["covered"] = stats.covered[0].tolist()
            if scored_step >= 1:
                self.coverage.append(record["coverage"])
                self.overlap.append(record["overlap_rate"])
            snr = link_snr_db(
                ned[None], np.asarray([self.key], np.int64), np.asarray([scored_step], np.int64), p.channel
            )[0]
            adj = adjacency(snr, p.channel, p.comm)
            adj &= flying[:, None] & flying[None, :]
            record["links"] = int(adj.sum()) // 2

        return score

    def _ticks(
        self,
        sim_time_s: float,
        count: int,
        uav_xy: np.ndarray,
        uav_vel: np.ndarray,
        node_vel: np.ndarray,
        flying: np.ndarray,
    ) -> dict[int, Tick]:
        """Each live agent's tick: the clock and phase, plus in the mission what its UAV senses."""
        p = self.p
        ticks: dict[int, Tick] = {}
        dist = uav_node_distance_m(uav_xy[None], self.node_pos)[0]
        sensed = sensing_mask(dist, p)
        # Under the 'sensed' profile other UAVs are sensed like nodes, from true positions; under 'paper'
        # none is (uav_sensing_mask; design.md#observation-and-messages). A vehicle that is down is not.
        sensed_uav = uav_sensing_mask(uav_node_distance_m(uav_xy, uav_xy), p) & flying[None, :]
        t_ms = int(round(sim_time_s * 1000))
        for i in range(count):
            if i in self.dead_agents:
                continue
            clock = dict(t_ms=t_ms, period=self.period, phase=self.phase, step=self.step, alt_m=p.altitude_m)
            if self.phase == "startup":
                tick = Tick(**clock, start_xy=(float(self.start_xy[i][0]), float(self.start_xy[i][1])))
            elif self.phase == "mission":
                idx, uidx = np.nonzero(sensed[i])[0], np.nonzero(sensed_uav[i])[0]
                tick = Tick(
                    **clock,
                    node_idx=idx,
                    node_pos=self.node_pos[0, idx],
                    node_vel=node_vel[0, idx],
                    uav_idx=uidx,
                    uav_pos=uav_xy[uidx],
                    uav_vel=uav_vel[uidx],
                )
            else:
                tick = Tick(**clock)
            ticks[i] = tick
        return ticks

    def end_now(self) -> None:
        """Interrupted (the launcher's Ctrl-C): the startup or the mission ends; the ticks say "done" from
        the next period on, so the agents land (or disarm) at once."""
        if self.phase in ("startup", "mission"):
            self.phase = "done"

    def _apply(self, ev: Event) -> tuple[str, Any]:
        if ev.action == "kill_agent":
            self.dead_agents.add(ev.uav)
            return ("kill_agent", ev.uav)
        if ev.action == "kill_vehicle":
            self.dead_vehicles.add(ev.uav)
            self.dead_agents.add(ev.uav)
            return ("kill_vehicle", ev.uav)
        if ev.action == "set_extra_loss":
            return ("extra_loss", ev.p)
        if ev.action == "set_link_loss":
            return ("link_loss", (ev.uav, ev.p))
        if ev.action == "move_nodes":
            pos = self.node_pos.copy()
            for n, xy in zip(ev.nodes, ev.to_xy_m):
                pos[0, n] = xy
            self.node_pos = pos
            return ("move_nodes", list(ev.nodes))
        raise ValueError(ev.action)

    def summary(self) -> dict[str, Any]:
        return {
            "coverage_per_step": list(self.coverage),
            "coverage_mean": float(np.mean(self.coverage)) if self.coverage else 0.0,
            "overlap_rate": float(np.mean(self.overlap)) if self.overlap else 0.0,
            "steps": max(self.step, 0),
            "t0_s": self.t0_s,
        }
