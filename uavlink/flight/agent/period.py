"""An agent's work in each control period: one setpoint per world tick, a policy step in the mission.

:class:`PeriodLoop` is the part of :class:`~uavlink.flight.agent.agent.Agent` that acts on the ticks:
outside the mission it sends the startup or landing setpoint (prepositioning to the start position),
in the mission it runs one policy step: own telemetry + the tick's sensed nodes and UAVs ->
observation -> encode -> K mesh rounds -> head -> velocity setpoint, and logs the decision's inputs
so ``uavlink replay`` can redo it. It reads the agent's state (link, batcher, mesh receiver) and
owns no socket.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavlink.flight.agent.decision import (
    AgentDecision,
    StepInputs,
    altitude_hold_vd,
    b64_f32,
    emb_digest,
    neighbour_slots,
    observation,
)
from uavlink.flight.agent.link import MAV, Sample
from uavlink.flight.protocol.control import Tick
from uavlink.flight.protocol.mesh import encode_message
from uavlink.world.frames import ned_to_env, ned_vel_to_env

STALE_TELEMETRY_S = 1.0
STREAM_RATES_HZ = (
    (MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0),  # a sample on every 0.1 s boundary
    (MAV.MAVLINK_MSG_ID_ATTITUDE, None),  # None: off (SET_MESSAGE_INTERVAL -1), unused here
    (MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, None),
    (MAV.MAVLINK_MSG_ID_GPS_RAW_INT, None),
    (MAV.MAVLINK_MSG_ID_VFR_HUD, None),
)
"""What the agent asks of the onboard link: PX4 streams ATTITUDE at 100 Hz and GLOBAL_POSITION_INT at
50 Hz there; a companion computer turns off what it does not read (HEARTBEAT, SYS_STATUS,
EXTENDED_SYS_STATE, HOME_POSITION, BATTERY_STATUS, SYSTEM_TIME stay at their defaults)."""
PREPOSITION_GAIN_1_S = 2.0
PREPOSITION_SPEED_M_S = 5.0
PREPOSITION_BRAKE_M_S2 = 3.0


@dataclass(frozen=True)
class ReceivedTick:
    """A tick as the agent queues it: the message and when it arrived (wall clocks, for the latency split)."""

    tick: Tick
    rx_wall_s: float
    """time.monotonic() at arrival."""
    rx_unix: float


class PeriodLoop:
    """The per-period half of an agent (mixed into :class:`~uavlink.flight.agent.agent.Agent`)."""

    # the agent's state this half reads and writes (set in Agent.__init__)
    cfg: Any
    p: Any
    i: int
    link: Any
    batcher: Any
    actor: Any
    rx: Any
    mission: Any
    mission_id: int
    lossy_link: bool
    last_sp_ned: tuple[float, float, float] | None
    telemetry_age_ms: list[float]
    stale_steps: int

    def _init_link_state(self, mission: Any) -> None:
        self.lossy_link = mission.link.faults(mission.seed).active or any(
            e.action == "set_link_loss" for e in mission.events
        )
        """The mission's MAVLink link loses, delays, doubles or reorders datagrams: no sample is waited for
        (the newest one held is used, predicted forward), commands get more tries, heartbeat waits more time."""
        self.telemetry_age_ms = []
        """Per policy step: age of the LOCAL_POSITION_NED sample used (boundary - its time_boot_ms), sim ms."""
        self.stale_steps = 0
        """Policy steps whose telemetry was missing or older than STALE_TELEMETRY_S (zero-velocity setpoint)."""
        self.last_sp_ned = None
        """The last velocity setpoint sent (NED m/s): the velocity a late sample is predicted with."""

    v_ref: np.ndarray | None
    p_ref: np.ndarray | None

    def _setpoint(self, vn: float, ve: float, vd: float, accel: Any = None, pos: Any = None) -> None:
        self.link.velocity_setpoint(self.now_ms, vn, ve, vd, accel=accel, pos=pos)
        self.setpoints_sent += 1
        self.last_sp_ned = (vn, ve, vd)

    def _filler(self, tick: Tick) -> tuple[float, float, float]:
        """The setpoint of a period without a policy step (startup, landing)."""
        s = self.link.telemetry.latest
        if s is None or not self.offboard_hold or self.landing or tick.phase == "done":
            return 0.0, 0.0, 0.0
        alt = -s.pos_ned_m[2]
        vd = altitude_hold_vd(alt, self.p.altitude_m)
        if self.offboard and tick.start_xy is not None:
            xy, _ = ned_to_env(np.asarray(s.pos_ned_m, np.float64), self.p.area_m)
            err = np.asarray(tick.start_xy, np.float64) - xy
            d = float(np.hypot(*err))
            if d > 1e-6:
                sp = min(PREPOSITION_SPEED_M_S, PREPOSITION_GAIN_1_S * d, math.sqrt(2 * PREPOSITION_BRAKE_M_S2 * d))
                ve, vn = err / d * sp
                return float(vn), float(ve), vd
        return 0.0, 0.0, vd

    async def _tick_loop(self) -> None:
        while True:
            got = await self._ticks.get()
            if got is None or self.killed:
                return
            while not self.cfg.lockstep and not self._ticks.empty():  # behind (speed-up): keep the newest tick
                nxt = self._ticks.get_nowait()
                if nxt is None:
                    return
                self.overruns += 1
                got = nxt
            tick = got.tick
            self.last_tick = tick
            if tick.phase == "done" and not self.landing:
                self.request_land()
            if tick.phase == "mission" and self.offboard_hold and not self.landing:
                self.batcher.join(self.i)
                await self._control_step(got)
            else:
                self.batcher.leave(self.i)
                self.v_ref = self.p_ref = None  # out of the mission: the references start again from the measurement
                if self.cfg.lockstep:
                    await self._at_boundary(tick.t_ms)
                self._setpoint(*self._filler(tick))

    async def _at_boundary(self, t_ms: int) -> None:
        """Lockstep, outside the mission: let the startup / landing sequence react to the state at this
        boundary before this period's setpoint goes out. The sim handles a command on receipt and waits
        for every setpoint before it advances, so a command sent here always takes effect at ``t_ms``
        (sent after the setpoint, it would land in this period or the next, as the scheduler decides)."""
        guard = time.monotonic() + 2.0
        if self.lossy_link:
            await self._drain_link()
        while (
            not self.lossy_link
            and self.link.telemetry.time_ms < t_ms - 1
            and time.monotonic() < guard
            and not self.killed
        ):  # -1: time_boot_ms truncates (32.3 s is stamped 32299 ms)
            await self._park("sample", None, guard - time.monotonic())
        self._boundaries += 1
        waiters, self._boundary_waiters = self._boundary_waiters, []
        for f in waiters:
            if not f.done():
                f.set_result(None)
        for _ in range(4):  # the sequence's reaction is synchronous up to its next wait: one turn is enough
            await asyncio.sleep(0)

    async def _drain_link(self) -> None:
        """Lockstep over a faulted link: take in every datagram the vehicle released up to this boundary, and
        no sample is waited for (it may be lost or late). The sim sends them before the host sends the tick,
        so they already wait in the socket: read until it is empty (a bounded number of loop turns)."""
        for _ in range(1000):
            if self.link.pending_bytes() == 0 or self.killed:
                return
            await asyncio.sleep(0)

    async def _sample(self, t_ms: int) -> Sample | None:
        """The LOCAL_POSITION_NED sample of the period boundary ``t_ms``. Lockstep: the one stamped t_ms (the
        stream is phase-locked to the boundaries). Free clock: the stream is not phase-locked to the control
        period (as with PX4), so the newest sample of the last stream interval before t_ms also counts.
        Over a faulted link (the mission's ``[link]``): the newest sample held, whatever its age (lockstep:
        once the boundary's datagrams are in), as a companion computer does; its age is counted."""
        tel = self.link.telemetry
        if self.lossy_link:
            if self.cfg.lockstep:
                await self._drain_link()
            return tel.latest
        guard = 2.0 if self.cfg.lockstep else 0.5 * self.p.dt_s / self.cfg.speedup
        recent_ms = -1 if self.cfg.lockstep else int(1000.0 / STREAM_RATES_HZ[0][1]) + 1
        wall0 = time.monotonic()
        while True:
            s = tel.sample_at(t_ms)
            if s is None and recent_ms >= 0 and tel.latest is not None and tel.latest.time_ms >= t_ms - recent_ms:
                s = tel.latest
            if s is not None or time.monotonic() - wall0 > guard or self.killed:
                return s if s is not None else tel.latest
            await self._park("sample", None, guard - (time.monotonic() - wall0))

    async def _round_closed(self, k: tuple[int, int]) -> None:
        guard = (
            (self.mission.mesh.round_guard_wall_s + 1.0)
            if self.cfg.lockstep
            else self.mission.mesh.round_budget_s / self.cfg.speedup
        )
        if k not in self._eor and not self.killed:
            await self._park("eor", k, guard)

    async def _control_step(self, got: ReceivedTick) -> None:
        tick = got.tick
        k, t_ms = tick.step, tick.t_ms
        s = await self._sample(t_ms)
        stale = telemetry_stale(t_ms, s)
        if s is not None:
            self.telemetry_age_ms.append(float(t_ms - s.time_ms))
        self.stale_steps += int(stale)
        if s is None:
            s = Sample(0, (0.0, 0.0, -self.p.altitude_m), (0.0, 0.0, 0.0))
        # Over a faulted link the sample is about a period old: act on the state predicted to the boundary
        # from the sample's own timestamp, as a companion computer's estimator does (the raw sample is logged),
        # and on to when the setpoint lands, by a latency the agent measures, not one it is told.
        if self.lossy_link and not stale:
            s_act = predict_sample(s, t_ms, self.last_sp_ned, uplink_estimate_ms(self.telemetry_age_ms))
        else:
            s_act = s
        inp = step_inputs(tick, s_act, self.p, *self._reference_in(stale, s_act))
        c0 = dict(late=self.rx.counters.late, rejected=self.rx.counters.rejected)
        obs = observation(inp, self.p)
        dec = AgentDecision(self.actor, self.p, self.i, inp, obs=obs, h0=await self.batcher.encode(*obs.rows()))
        t_enc = time.monotonic()
        received, heard = await self._mesh_rounds(dec, k)
        if self.killed:
            return
        t_mesh = time.monotonic()
        d = dec.finish(force=await self.batcher.head(dec.h0, dec.h))
        if self.killed:
            return
        sp = np.zeros(3, np.float32) if stale else d.v_sp_ned_m_s
        acc = None if stale or d.accel_ned_m_s2 is None else d.accel_ned_m_s2
        pos = None if stale or d.pos_sp_ned_m is None else d.pos_sp_ned_m
        self._setpoint(float(sp[0]), float(sp[1]), float(sp[2]), acc, pos)
        self.v_ref = None if acc is None else d.v_sp_xy_m_s.copy()
        if pos is not None and d.pos_sp_xy_m is not None and d.vref_next_xy_m_s is not None:
            self.p_ref, self.v_ref = d.pos_sp_xy_m.copy(), d.vref_next_xy_m_s.copy()
        else:
            self.p_ref = None
        sp_mono, sp_unix = time.monotonic(), time.time()
        self.steps_done += 1
        tel_to_sp_ms = self._record_timing(k, s, sp_mono)
        split_ms = stage_split_ms(got.rx_wall_s, t_enc, t_mesh, sp_mono)
        self._prune_rounds(k)
        self._event(
            {
                "t": t_ms / 1000.0,
                "uav": self.i,
                "step": k,
                "t_ms": t_ms,
                "telemetry_ms": s.time_ms,
                "stale": stale,
                "obs_digest": d_digest(dec),
                "action": [float(v) for v in d.force_n],
                "setpoint": [float(v) for v in sp],
                **({} if acc is None else {"accel_ff": [float(v) for v in acc]}),
                **({} if pos is None else {"pos_sp": [float(v) for v in pos]}),
                "v_sp_xy": [float(v) for v in d.v_sp_xy_m_s],
                "neighbours": heard,
                "dropped": {
                    "late": self.rx.counters.late - c0["late"],
                    "rejected": self.rx.counters.rejected - c0["rejected"],
                },
                "sent_digest": [emb_digest(h) for h in d.h_sent],
                "inputs": inp.to_json(),
                "received": received,
                "pos_ned": [float(v) for v in s.pos_ned_m],
                "vel_ned": [float(v) for v in s.vel_ned_m_s],
                "wall_unix": sp_unix,
                "tel_to_sp_ms": tel_to_sp_ms,
                "split_ms": split_ms,
                "tick_rx_unix": got.rx_unix,
            },
            deferred=True,
        )

    def _reference_in(self, stale: bool, s: Sample) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The velocity and position references this step's decision starts from: None under the 'rebase'
        rule; under 'reference' (velocity) and 'trajectory' (velocity and position) the last step's
        references, or the measured state at the mission's start and after stale telemetry (the rules
        re-base them on divergence themselves)."""
        rule = self.mission.setpoint_rule
        if rule not in ("reference", "trajectory") or stale:
            return None, None
        v_ref = self.v_ref
        if v_ref is None:
            v_ref = ned_vel_to_env(np.asarray(s.vel_ned_m_s, np.float32)).astype(np.float32)
        if rule == "reference":
            return v_ref, None
        p_ref = self.p_ref
        if p_ref is None:
            p_ref = ned_to_env(np.asarray(s.pos_ned_m, np.float32), self.p.area_m)[0].astype(np.float32)
        return v_ref, p_ref

    async def _mesh_rounds(self, dec: AgentDecision, k: int) -> tuple[list[dict[str, str]], list[list[int]]]:
        """Run the K mesh rounds of step ``k``: send, wait for the round to close, aggregate what came in.

        Returns per round the received embeddings (sender -> base64) and the sorted senders heard.
        """
        received, heard = [], []
        for r in range(self.actor.num_rounds):
            h = dec.message()
            self._send_host(encode_message(self.cfg.keys.up, self.mission_id, self.i, k, r, h))
            await self._round_closed((k, r))
            self._closed.add((k, r))
            self._eor.discard((k, r))
            rec = self._inbox.pop((k, r), {})
            received.append({str(sdr): b64_f32(e) for sdr, e in sorted(rec.items())})
            heard.append(sorted(rec))
            slots = neighbour_slots(rec, self.i, self.p.num_uavs, self.actor)
            dec.receive(*slots, h=await self.batcher.aggregate(*dec.aggregate_args(*slots)))
        return received, heard

    def _record_timing(self, k: int, s: Sample, sp_mono: float) -> float | None:
        """Log telemetry-to-setpoint latency and (free-running only) setpoint jitter; return the latency."""
        tel_to_sp_ms = (sp_mono - s.rx_wall_s) * 1000.0 if s.rx_wall_s > 0 else None
        if tel_to_sp_ms is not None:
            self.latency_ms.append(tel_to_sp_ms)
        if not self.cfg.lockstep and self._last_sp is not None and self._last_sp[0] == k - 1:
            self.jitter_ms.append(abs((sp_mono - self._last_sp[1]) - self.p.dt_s / self.cfg.speedup) * 1000.0)
        self._last_sp = (k, sp_mono)
        return tel_to_sp_ms

    def _prune_rounds(self, k: int) -> None:
        # bound the per-round bookkeeping: past 256 entries keep only the last few steps
        if len(self._closed) > 256:
            self._closed = {x for x in self._closed if x[0] >= k - 4}
            self._inbox = {x: v for x, v in self._inbox.items() if x[0] >= k - 4}


def predict_sample(
    s: Sample, t_ms: int, last_sp_ned: tuple[float, float, float] | None = None, lead_ms: int = 0
) -> Sample:
    """The state a setpoint sent at ``t_ms`` will act on, predicted from a late sample: the sample moved to
    ``t_ms`` at its own velocity, then ``lead_ms`` (the link's latency: when the setpoint arrives) further at
    the last velocity setpoint, which is the velocity the vehicle then flies (it tracks a setpoint within a
    control period). Without a last setpoint, the sample's velocity stands in for it."""
    age_s = max(0, t_ms - s.time_ms) / 1000.0
    lead_s = max(0, lead_ms) / 1000.0
    vel = s.vel_ned_m_s if last_sp_ned is None else last_sp_ned
    if age_s == 0.0 and lead_s == 0.0:
        return s
    pos = [float(x + v * age_s + w * lead_s) for x, v, w in zip(s.pos_ned_m, s.vel_ned_m_s, vel)]
    v_out = (float(vel[0]), float(vel[1]), float(vel[2]))
    return Sample(t_ms + lead_ms, (pos[0], pos[1], pos[2]), v_out, s.rx_wall_s)


#: Telemetry ages the uplink estimate looks back over (policy steps): 5 s at 10 Hz.
UPLINK_WINDOW = 50


def uplink_estimate_ms(ages_ms: list[float]) -> int:
    """How late a setpoint sent now reaches the vehicle, from what the agent can measure: the median age
    of the recent telemetry samples it acted on (the downlink's delay plus the sample's phase), taking the
    link as symmetric. 0 before any sample."""
    recent = ages_ms[-UPLINK_WINDOW:]
    return int(round(float(np.median(recent)))) if recent else 0


def telemetry_stale(t_ms: int, s: Sample | None) -> bool:
    """No sample, or one older than STALE_TELEMETRY_S at the boundary ``t_ms``: the agent sends zero velocity."""
    return s is None or (t_ms - s.time_ms) / 1000.0 > STALE_TELEMETRY_S


def step_inputs(
    tick: Tick, s: Sample, p: Any, vref_xy_m_s: np.ndarray | None = None, pref_xy_m: np.ndarray | None = None
) -> StepInputs:
    """The policy step's inputs: own telemetry in env coordinates plus what the tick says was sensed
    (and the references of the 'reference' and 'trajectory' setpoint rules)."""
    xy, alt = ned_to_env(np.asarray(s.pos_ned_m, np.float32), p.area_m)
    vel = ned_vel_to_env(np.asarray(s.vel_ned_m_s, np.float32))
    return StepInputs(
        tick.step,
        xy.astype(np.float32),
        vel.astype(np.float32),
        float(alt),
        tick.node_idx,
        tick.node_pos,
        tick.node_vel,
        tick.uav_idx,
        tick.uav_pos,
        tick.uav_vel,
        vref_xy_m_s,
        pref_xy_m,
    )


def stage_split_ms(t_rx: float, t_enc: float, t_mesh: float, sp_mono: float) -> list[float]:
    """Wall time of the step's stages (tick -> encoded, mesh rounds, head -> setpoint), in ms."""
    return [
        round((t_enc - t_rx) * 1e3, 3),
        round((t_mesh - t_enc) * 1e3, 3),
        round((sp_mono - t_mesh) * 1e3, 3),
    ]


def d_digest(dec: AgentDecision) -> str:
    return dec.digest
