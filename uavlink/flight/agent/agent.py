"""The companion-computer agent: one per vehicle, many may share a process
(asyncio), each with its own MAVLink socket and its own mesh socket.

Startup (all waits in sim time, read from the vehicle's time_boot_ms):
heartbeat -> stream rates (LOCAL_POSITION_NED 50 Hz, so a sample lands on
every 0.1 s period boundary) -> MIS_TAKEOFF_ALT -> arm -> takeoff ->
setpoints for > 1 s -> OFFBOARD (PX4 main mode 6) -> fly to the env's
start position. Then the world's tick for mission step k drives the 10 Hz
loop: own telemetry + sensed nodes -> observation (shared encoding) ->
encode -> K mesh rounds -> head -> force -> velocity_setpoint (shared
dynamics) -> SET_POSITION_TARGET_LOCAL_NED.

Exactly one setpoint is sent per world tick (one per control period),
also during startup and landing: the lockstep sim waits for it.

Lockstep: outside the mission the startup and landing sequence acts only at
period boundaries, with that boundary's telemetry in, and its commands go
out before the period's setpoint, so a command always takes effect at the
same sim time and two flights of one seed are equal (``uavlink fuzz``
compares them).

Safety: no message heard -> self-loop only; telemetry older than 1 s ->
zero velocity; SIGINT/SIGTERM or the world's "done" -> AUTO.LAND (or a
disarm, before the takeoff), wait for the disarm, exit. A "kill" from the
host (scripted agent failure) stops the agent at once, as a dead companion
computer would.

Input: every datagram on the mesh socket is a control message
(:mod:`control`) or a radio delivery (:mod:`mesh`), each authenticated under
this agent's downlink key; anything else is counted and dropped.

Exceptions::

    AgentError
    +-- AgentTimeout      a wait ran out of sim time (quotes what, measured, limit)
    +-- CommandFailed     the vehicle refused a command (quotes the MAV_RESULT)
    +-- link.LinkError    transport problems (BadUrl, LinkLost)
"""
from __future__ import annotations

import asyncio
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from uavlink.world.frames import ned_to_env, ned_vel_to_env

from uavlink.flight.agent.link import MAV, LinkLost, MavLink, Sample
from uavlink.flight.protocol.control import CONTROL_MAGIC, ControlError, ControlMessage, ControlReceiver, End, Eor, Kill, Tick
from uavlink.flight.protocol.keys import AgentKeys
from uavlink.flight.protocol.mesh import MeshError, MeshReceiver, encode_message, mission_id_of
from uavlink.flight.mission.model import Mission
from uavlink.flight.agent.batching import ActorBatcher
from uavlink.flight.agent.decision import (Actor, AgentDecision, StepInputs, altitude_hold_vd, b64_f32, emb_digest, neighbour_slots,
                     observation)

STALE_TELEMETRY_S = 1.0
STREAM_RATES_HZ = (
    (MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0),   # a sample on every 0.1 s boundary
    (MAV.MAVLINK_MSG_ID_ATTITUDE, None),             # None: off (SET_MESSAGE_INTERVAL -1), unused here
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


STARTUP_PHASES = ("connect", "configure", "arm", "takeoff", "stream", "offboard")


class AgentError(Exception):
    pass


class _AbortStartup(Exception):
    """A landing was asked for (Ctrl-C, the world's "done") before the startup finished: stop it and land."""


class AgentTimeout(AgentError):
    def __init__(self, what: str, measured: Any, limit_s: float) -> None:
        self.what, self.measured, self.limit_s = what, measured, limit_s
        super().__init__(f"timed out waiting for {what}: measured {measured}, limit {limit_s} s (sim)")


class CommandFailed(AgentError):
    def __init__(self, what: str, result: int) -> None:
        self.what, self.result = what, result
        super().__init__(f"{what}: vehicle answered MAV_RESULT {result}")


@dataclass(frozen=True)
class ReceivedTick:
    """A tick as the agent queues it: the message and when it arrived (wall clocks, for the latency split)."""

    tick: Tick
    rx_wall_s: float
    """time.monotonic() at arrival."""
    rx_unix: float


@dataclass(frozen=True)
class AgentConfig:
    index: int
    url: str
    mesh_port: int
    host_addr: tuple[str, int]
    lockstep: bool
    speedup: float
    out_dir: Path
    keys: AgentKeys
    """up: tags what this agent sends to the radio; down: what it accepts (radio deliveries, control)."""
    bind_host: str = "127.0.0.1"


class Agent:
    def __init__(self, cfg: AgentConfig, mission: Mission, actor: Actor, batcher: ActorBatcher | None = None) -> None:
        self.cfg, self.mission, self.actor = cfg, mission, actor
        self.batcher = batcher if batcher is not None else ActorBatcher(actor)
        """The process' shared actor calls (one per process; its own when the agent runs alone)."""
        self.p = mission.world
        self.i = cfg.index
        self.link = MavLink(cfg.url, on_message=self._on_mav)
        self.mission_id = mission_id_of(mission.name, mission.seed)
        self.rx = MeshReceiver(cfg.keys.down, self.mission_id, actor.payload_dim, mission.mesh.replay_window_steps)
        self.ctl = ControlReceiver(cfg.keys.down, self.mission_id, self.i)
        self.mesh_tr: asyncio.DatagramTransport | None = None
        self._changed = asyncio.Event()
        self._boundary_waiters: list[asyncio.Future] = []
        """Lockstep: woken at each period boundary outside the mission, once that boundary's telemetry is in."""
        self._boundaries = 0
        self._took_off = False
        self._arm_sent = False
        self._parked: tuple[str, asyncio.Future, Any] | None = None
        self._ticks: asyncio.Queue[ReceivedTick | None] = asyncio.Queue()
        """The ticks to act on, in order; None: stop."""
        self._eor: set[tuple[int, int]] = set()
        self._inbox: dict[tuple[int, int], dict[int, np.ndarray]] = {}
        self._closed: set[tuple[int, int]] = set()
        self.tick_ms = 0
        self.offboard = False
        self.offboard_hold = False
        self.landing = False
        self.killed = False
        self.interrupted = False
        """Landing because of SIGINT/SIGTERM (the launcher's Ctrl-C), not because the mission ended."""
        self.finished = False
        self.error: str | None = None
        self.setpoints_sent = 0
        self.steps_done = 0
        self.overruns = 0
        self.phase = "connect"
        self.last_tick: Tick | None = None
        self._land_requested = asyncio.Event()
        cfg.out_dir.joinpath("logs").mkdir(parents=True, exist_ok=True)
        self._events = open(cfg.out_dir / "logs" / f"events-{self.i}.jsonl", "w", buffering=1 << 16)
        self.latency_ms: list[float] = []
        """Per policy step: wall ms from the arrival of the LOCAL_POSITION_NED sample used to the setpoint sent."""
        self.jitter_ms: list[float] = []
        """Per pair of consecutive policy steps: |wall interval between their setpoints - dt| in ms."""
        self._last_sp: tuple[int, float] | None = None

    # ------------------------------------------------------------------ clocks and waits
    @property
    def now_ms(self) -> int:
        return max(self.link.telemetry.time_ms, self.tick_ms)

    def _on_mav(self, _msg: Any) -> None:
        self._changed.set()
        self._resolve("sample")

    def _resolve(self, kind: str | None, key: Any = None) -> None:
        """Wake the control step if it is parked on ``kind`` (and ``key``); None wakes whatever it waits for."""
        w = self._parked
        if w is not None and not w[1].done() and (kind is None or (w[0] == kind and w[2] == key)):
            w[1].set_result(None)

    async def _park(self, kind: str, key: Any, timeout_s: float) -> None:
        """Sleep until :meth:`_resolve` of (kind, key), or ``timeout_s`` of wall time. Only the control step
        parks (one wait at a time), so telemetry and mesh traffic wake nothing else during the mission."""
        fut = asyncio.get_running_loop().create_future()
        self._parked = (kind, fut, key)
        try:
            await asyncio.wait_for(fut, max(0.0005, timeout_s))
        except asyncio.TimeoutError:
            pass
        finally:
            self._parked = None

    async def _wait(self, pred: Callable[[], bool], timeout_s: float, what: str,
                    measure: Callable[[], Any] = lambda: None, wall_guard_s: float = 60.0) -> None:
        start = self.now_ms
        wall0 = time.monotonic()
        while not pred():
            if self.killed:
                raise asyncio.CancelledError()
            self._check_abort()
            if (self.now_ms - start) / 1000.0 > timeout_s:
                raise AgentTimeout(what, measure(), timeout_s)
            if time.monotonic() - wall0 > wall_guard_s:
                raise LinkLost(f"agent {self.i}: no progress for {wall_guard_s} s wall while waiting for {what}")
            if self.cfg.lockstep:
                # Look again only at the next period boundary, with that boundary's telemetry in (see
                # _at_boundary): what the startup does, and when, is then a function of sim time alone.
                await self._next_boundary(0.5)
                continue
            self._changed.clear()
            try:
                await asyncio.wait_for(self._changed.wait(), 0.5)
            except asyncio.TimeoutError:
                pass

    async def _next_boundary(self, timeout_s: float) -> None:
        """Lockstep: sleep until :meth:`_at_boundary` (or ``timeout_s`` of wall time). A bare future, not
        wait_for on an Event: the waiter must run within the boundary's window, one loop turn later."""
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self._boundary_waiters.append(fut)
        h = loop.call_later(timeout_s, lambda: fut.done() or fut.set_result(None))
        try:
            await fut
        finally:
            h.cancel()

    def _check_abort(self) -> None:
        if self.landing and self.phase in STARTUP_PHASES:
            raise _AbortStartup()

    async def _command(self, what: str, cmd: int, *params: float, timeout_s: float = 0.5, tries: int = 5) -> None:
        acks = self.link.telemetry.acks
        for attempt in range(tries):
            n0 = acks.get(cmd, (None, 0))[1]
            self.link.command(cmd, *params, confirmation=attempt)
            try:
                await self._wait(lambda: acks.get(cmd, (None, 0))[1] > n0, timeout_s, f"COMMAND_ACK of {what}")
            except AgentTimeout:
                continue
            result = acks[cmd][0]
            if result == MAV.MAV_RESULT_ACCEPTED:
                return
            if result in (MAV.MAV_RESULT_TEMPORARILY_REJECTED, MAV.MAV_RESULT_IN_PROGRESS):
                try:
                    await self._wait(lambda: False, 0.2, "retry delay")
                except AgentTimeout:
                    pass
                continue
            raise CommandFailed(what, result)
        raise AgentTimeout(f"an accepted COMMAND_ACK of {what}", acks.get(cmd), timeout_s * tries)

    # ------------------------------------------------------------------ mesh socket
    def _on_mesh(self, data: bytes, _addr: Any) -> None:
        """Every datagram on the mesh socket: a control message or a radio delivery, each authenticated
        under this agent's downlink key, or counted as rejected (nothing is dropped uncounted)."""
        if data[:4] == CONTROL_MAGIC:
            try:
                msg = self.ctl.receive(data)
            except ControlError:
                return
            self._on_control(msg)
            return
        try:
            m = self.rx.accept(data, self.last_tick.step if self.last_tick is not None else -1)
        except MeshError:
            return
        k = (m.step, m.round)
        if k in self._closed:
            self.rx.count_late()
            return
        self._inbox.setdefault(k, {})[m.sender] = m.embedding
        self._changed.set()

    def _on_control(self, msg: ControlMessage) -> None:
        if isinstance(msg, Tick):
            self.tick_ms = max(self.tick_ms, msg.t_ms)
            self._ticks.put_nowait(ReceivedTick(msg, time.monotonic(), time.time()))
        elif isinstance(msg, Eor):
            k = (msg.step, msg.round)
            self._eor.add(k)
            self._resolve("eor", k)
        elif isinstance(msg, Kill):
            self.kill()
        elif isinstance(msg, End):   # the host is shutting down: the flight is over
            self.finished = self.finished or self.phase in ("land", "landed")
            if self.phase == "land" and msg.armed is False:
                # down and disarmed in the host's truth: the HEARTBEAT saying so (1 Hz) may not be in yet
                self.phase = "landed"
            self._ticks.put_nowait(None)
        self._changed.set()

    def _send_host(self, payload: bytes) -> None:
        if self.mesh_tr is not None:
            self.mesh_tr.sendto(payload, self.cfg.host_addr)

    # ------------------------------------------------------------------ lifecycle
    def kill(self) -> None:
        """Die like a crashed companion computer: no landing, no more setpoints."""
        if self.killed:
            return
        self.killed = True
        self.batcher.leave(self.i)
        self._ticks.put_nowait(None)
        self._event({"t": self.now_ms / 1000.0, "uav": self.i, "killed": True})
        self.close()
        self._changed.set()
        self._resolve(None)

    def request_land(self) -> None:
        self.landing = True
        self._land_requested.set()
        self._changed.set()

    def close(self) -> None:
        self.link.close()
        if self.mesh_tr is not None:
            self.mesh_tr.close()
            self.mesh_tr = None
        if not self._events.closed:
            self._events.flush()
            self._events.close()

    def _event(self, rec: dict[str, Any], deferred: bool = False) -> None:
        """One line of events-<i>.jsonl. ``deferred``: serialise it on the loop's next turn, after the
        agents whose rounds closed with this one have sent their setpoints (lockstep waits for all)."""
        if deferred:
            asyncio.get_running_loop().call_soon(self._event, rec)
        elif not self._events.closed:
            self._events.write(json.dumps(rec, separators=(",", ":")) + "\n")

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        await self.link.open()
        self.mesh_tr, _ = await loop.create_datagram_endpoint(
            lambda: _MeshProto(self._on_mesh), local_addr=(self.cfg.bind_host, self.cfg.mesh_port))
        ticks = asyncio.create_task(self._tick_loop())
        seq = asyncio.create_task(self._sequence())
        try:
            while not ticks.done():
                done, _ = await asyncio.wait({ticks, seq} - {t for t in (seq,) if t.done()},
                                             return_when=asyncio.FIRST_COMPLETED)
                if seq in done and seq.exception() is not None and not self.killed:
                    raise seq.exception()
            if ticks.exception() is not None and not self.killed:
                raise ticks.exception()
        finally:
            self.batcher.leave(self.i)
            for t in (ticks, seq):
                t.cancel()
            self._write_result()
            self.close()

    def _write_result(self) -> None:
        res = {"uav": self.i, "finished": self.finished, "killed": self.killed, "interrupted": self.interrupted,
               "error": self.error,
               "setpoints_sent": self.setpoints_sent, "steps": self.steps_done, "overruns": self.overruns,
               "mesh": self.rx.counters.as_dict(), "control": self.ctl.counters.as_dict(),
               "latency_ms": _pcts(self.latency_ms), "jitter_ms": _pcts(self.jitter_ms),
               "phase": self.phase}
        try:
            (self.cfg.out_dir / "logs" / f"agent-{self.i}.json").write_text(json.dumps(res))
        except OSError:
            pass

    # ------------------------------------------------------------------ startup and landing
    async def _sequence(self) -> None:
        """Startup, then (when asked: Ctrl-C, the world's "done") land. A landing asked for during the
        startup cuts it short: no waiting for offboard first, the vehicle lands from where it is."""
        try:
            await self._startup()
        except _AbortStartup:
            pass
        else:
            await self._land_requested.wait()
        if not self.killed:
            await self._land()

    async def _startup(self) -> None:
        tel = self.link.telemetry
        # The vehicle answers whoever talks to it; say hello and keep the lockstep sim fed. Lockstep: until
        # the first period boundary (every client has been heard by then), and configure from there.
        # One setpoint only in lockstep: it counts for the first advance, and a later one could count for
        # the second before this agent has seen the first boundary (a wall-clock race).
        hello_sp = False
        while tel.heartbeats == 0 or (self.cfg.lockstep and self._boundaries == 0):
            if self.link.peer is not None:     # (lockstep: the sim starts once it has heard every client)
                self.link.heartbeat()
                if not (self.cfg.lockstep and hello_sp):
                    self._setpoint(0.0, 0.0, 0.0)
                    hello_sp = True
            if self.cfg.lockstep:
                await self._next_boundary(0.05)
            else:
                await asyncio.sleep(0.05)
            if self.killed:
                return
            self._check_abort()
        self.phase = "configure"
        for msg_id, hz in STREAM_RATES_HZ:
            await self._command("SET_MESSAGE_INTERVAL", MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id,
                                -1.0 if hz is None else 1e6 / hz)
        alt = self.p.altitude_m
        for _ in range(5):
            tel.params.pop("MIS_TAKEOFF_ALT", None)
            self.link.param_set("MIS_TAKEOFF_ALT", alt)
            try:
                await self._wait(lambda: abs(tel.params.get("MIS_TAKEOFF_ALT", -1) - alt) < 1e-3, 0.5,
                                 "PARAM_VALUE MIS_TAKEOFF_ALT")
                break
            except AgentTimeout:
                continue
        else:
            raise AgentTimeout("PARAM_VALUE MIS_TAKEOFF_ALT", tel.params.get("MIS_TAKEOFF_ALT"), 2.5)
        self.phase = "arm"
        self._arm_sent = True
        await self._command("arm", MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        await self._wait(lambda: tel.armed, 2.0, "armed in HEARTBEAT", lambda: tel.armed)
        self.phase = "takeoff"
        nan = math.nan
        self._took_off = True     # from now on a landing must be a LAND (the climb may have begun), not a disarm
        await self._command("takeoff", MAV.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        await self._wait(lambda: tel.altitude_m >= alt - 0.3, 120.0, f"altitude {alt} m",
                         lambda: f"{tel.altitude_m:.2f} m")
        self.phase = "stream"
        self.offboard_hold = True
        t0 = self.now_ms
        await self._wait(lambda: self.now_ms - t0 >= 1200, 5.0, "1.2 s of setpoints")
        self.phase = "offboard"
        await self._command("offboard", MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
        await self._wait(lambda: tel.mode == "OFFBOARD", 3.0, "OFFBOARD in HEARTBEAT", lambda: tel.mode)
        self.offboard = True
        self.phase = "preposition"

    async def _land(self) -> None:
        tel = self.link.telemetry
        self.phase = "land"
        self.offboard = False
        # An ARM sent but not yet seen in a HEARTBEAT (a Ctrl-C during the arm) may still take effect:
        # treat it as armed, disarm, and believe only a HEARTBEAT sent after the command.
        if tel.armed or self._arm_sent:
            try:
                if not self._took_off:   # stopped before the takeoff: disarm on the ground
                    await self._command("disarm", MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0)
                else:
                    await self._command("land", MAV.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan,
                                        math.nan)
            except AgentError as exc:
                self.error = f"land: {exc}"
            n0 = tel.heartbeats
            await self._wait(lambda: tel.heartbeats > n0 and not tel.armed, 120.0, "disarm after landing",
                             lambda: f"{tel.altitude_m:.2f} m")
        self.phase = "landed"
        self.finished = True
        self._ticks.put_nowait(None)

    # ------------------------------------------------------------------ per-period work
    def _setpoint(self, vn: float, ve: float, vd: float) -> None:
        self.link.velocity_setpoint(self.now_ms, vn, ve, vd)
        self.setpoints_sent += 1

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
            while not self.cfg.lockstep and not self._ticks.empty():   # behind (speed-up): keep the newest tick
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
                if self.cfg.lockstep:
                    await self._at_boundary(tick.t_ms)
                self._setpoint(*self._filler(tick))

    async def _at_boundary(self, t_ms: int) -> None:
        """Lockstep, outside the mission: let the startup / landing sequence react to the state at this
        boundary before this period's setpoint goes out. The sim handles a command on receipt and waits
        for every setpoint before it advances, so a command sent here always takes effect at ``t_ms``
        (sent after the setpoint, it would land in this period or the next, as the scheduler decides)."""
        guard = time.monotonic() + 2.0
        while self.link.telemetry.time_ms < t_ms - 1 and time.monotonic() < guard and not self.killed:   # -1:
            # time_boot_ms truncates (32.3 s is stamped 32299 ms)
            await self._park("sample", None, guard - time.monotonic())
        self._boundaries += 1
        waiters, self._boundary_waiters = self._boundary_waiters, []
        for f in waiters:
            if not f.done():
                f.set_result(None)
        for _ in range(4):      # the sequence's reaction is synchronous up to its next wait: one turn is enough
            await asyncio.sleep(0)

    async def _sample(self, t_ms: int) -> Sample | None:
        """The LOCAL_POSITION_NED sample of the period boundary ``t_ms``. Lockstep: the one stamped t_ms (the
        stream is phase-locked to the boundaries). Free clock: the stream is not phase-locked to the control
        period (as with PX4), so the newest sample of the last stream interval before t_ms also counts."""
        tel = self.link.telemetry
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
        guard = (self.mission.mesh.round_guard_wall_s + 1.0) if self.cfg.lockstep \
            else self.mission.mesh.round_budget_s / self.cfg.speedup
        if k not in self._eor and not self.killed:
            await self._park("eor", k, guard)

    async def _control_step(self, got: ReceivedTick) -> None:
        tick = got.tick
        k, t_ms = tick.step, tick.t_ms
        s = await self._sample(t_ms)
        stale = s is None or (t_ms - s.time_ms) / 1000.0 > STALE_TELEMETRY_S
        if s is None:
            s = Sample(0, (0.0, 0.0, -self.p.altitude_m), (0.0, 0.0, 0.0))
        xy, alt = ned_to_env(np.asarray(s.pos_ned_m, np.float32), self.p.area_m)
        vel = ned_vel_to_env(np.asarray(s.vel_ned_m_s, np.float32))
        inp = StepInputs(k, xy.astype(np.float32), vel.astype(np.float32), float(alt), tick.node_idx,
                         tick.node_pos, tick.node_vel, tick.uav_idx, tick.uav_pos, tick.uav_vel)
        c0 = dict(late=self.rx.counters.late, rejected=self.rx.counters.rejected)
        obs = observation(inp, self.p)
        dec = AgentDecision(self.actor, self.p, self.i, inp, obs=obs, h0=await self.batcher.encode(*obs.rows()))
        t_enc = time.monotonic()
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
        if self.killed:
            return
        t_mesh = time.monotonic()
        d = dec.finish(force=await self.batcher.head(dec.h0, dec.h))
        if self.killed:
            return
        sp = np.zeros(3, np.float32) if stale else d.v_sp_ned_m_s
        self._setpoint(float(sp[0]), float(sp[1]), float(sp[2]))
        sp_mono, sp_unix = time.monotonic(), time.time()
        self.steps_done += 1
        tel_to_sp_ms = (sp_mono - s.rx_wall_s) * 1000.0 if s.rx_wall_s > 0 else None
        if tel_to_sp_ms is not None:
            self.latency_ms.append(tel_to_sp_ms)
        if not self.cfg.lockstep and self._last_sp is not None and self._last_sp[0] == k - 1:
            self.jitter_ms.append(abs((sp_mono - self._last_sp[1]) - self.p.dt_s / self.cfg.speedup) * 1000.0)
        self._last_sp = (k, sp_mono)
        t_rx = got.rx_wall_s
        split_ms = [round((t_enc - t_rx) * 1e3, 3), round((t_mesh - t_enc) * 1e3, 3), round((sp_mono - t_mesh) * 1e3, 3)]
        if len(self._closed) > 256:
            self._closed = {x for x in self._closed if x[0] >= k - 4}
            self._inbox = {x: v for x, v in self._inbox.items() if x[0] >= k - 4}
        self._event({
            "t": t_ms / 1000.0, "uav": self.i, "step": k, "t_ms": t_ms, "telemetry_ms": s.time_ms, "stale": stale,
            "obs_digest": d_digest(dec), "action": [float(v) for v in d.force_n],
            "setpoint": [float(v) for v in sp], "v_sp_xy": [float(v) for v in d.v_sp_xy_m_s],
            "neighbours": heard,
            "dropped": {"late": self.rx.counters.late - c0["late"],
                        "rejected": self.rx.counters.rejected - c0["rejected"]},
            "sent_digest": [emb_digest(h) for h in d.h_sent],
            "inputs": inp.to_json(), "received": received,
            "pos_ned": [float(v) for v in s.pos_ned_m], "vel_ned": [float(v) for v in s.vel_ned_m_s],
            "wall_unix": sp_unix, "tel_to_sp_ms": tel_to_sp_ms, "split_ms": split_ms,
            "tick_rx_unix": got.rx_unix,
        }, deferred=True)


def d_digest(dec: AgentDecision) -> str:
    return dec.digest


def _pcts(xs: list[float]) -> dict[str, float]:
    if not xs:
        return {}
    a = np.asarray(xs)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "n": int(a.size)}


class _MeshProto(asyncio.DatagramProtocol):
    def __init__(self, cb: Callable[[bytes, Any], None]) -> None:
        self.cb = cb

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.cb(data, addr)

    def error_received(self, exc: Exception) -> None:
        pass
