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

The per-period work (one setpoint per tick, the policy step) is :class:`~uavlink.flight.agent.period.PeriodLoop`.

Input: every datagram on the mesh socket is a control message
(``protocol/control.py``) or a radio delivery (``protocol/mesh.py``), each authenticated under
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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.flight.agent.batching import ActorBatcher
from uavlink.flight.agent.decision import Actor
from uavlink.flight.agent.link import MAV, LinkLost, MavLink
from uavlink.flight.agent.period import STREAM_RATES_HZ, PeriodLoop, ReceivedTick
from uavlink.flight.mission.model import Mission
from uavlink.flight.protocol.control import (
    CONTROL_MAGIC,
    ControlError,
    ControlMessage,
    ControlReceiver,
    End,
    Eor,
    Kill,
    Tick,
)
from uavlink.flight.protocol.keys import AgentKeys
from uavlink.flight.protocol.mesh import MeshError, MeshReceiver, mission_id_of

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


class Agent(PeriodLoop):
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
        self.v_ref: np.ndarray | None = None  # the reference setpoint rule's velocity reference (env frame)
        self.p_ref: np.ndarray | None = None  # the trajectory setpoint rule's position reference (env frame)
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
        self._init_link_state(mission)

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

    async def _wait(
        self,
        pred: Callable[[], bool],
        timeout_s: float,
        what: str,
        measure: Callable[[], Any] = lambda: None,
        wall_guard_s: float = 60.0,
    ) -> None:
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
        if self.lossy_link:  # a command or its ack lost now and then: resend more often (resends are idempotent)
            tries *= 3
        acks = self.link.telemetry.acks
        for attempt in range(tries):
            n0 = acks.get(cmd, (None, 0))[1]
            self.link.command(cmd, *params, confirmation=attempt)
            try:
                await self._wait(lambda n0=n0: acks.get(cmd, (None, 0))[1] > n0, timeout_s, f"COMMAND_ACK of {what}")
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
        elif isinstance(msg, End):  # the host is shutting down: the flight is over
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
            lambda: _MeshProto(self._on_mesh), local_addr=(self.cfg.bind_host, self.cfg.mesh_port)
        )
        ticks = asyncio.create_task(self._tick_loop())
        seq = asyncio.create_task(self._sequence())
        try:
            while not ticks.done():
                done, _ = await asyncio.wait(
                    {ticks, seq} - {t for t in (seq,) if t.done()}, return_when=asyncio.FIRST_COMPLETED
                )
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
        res = {
            "uav": self.i,
            "finished": self.finished,
            "killed": self.killed,
            "interrupted": self.interrupted,
            "error": self.error,
            "setpoints_sent": self.setpoints_sent,
            "steps": self.steps_done,
            "overruns": self.overruns,
            "mesh": self.rx.counters.as_dict(),
            "control": self.ctl.counters.as_dict(),
            "latency_ms": _pcts(self.latency_ms),
            "jitter_ms": _pcts(self.jitter_ms),
            "telemetry_age_ms": _pcts(self.telemetry_age_ms),
            "stale_steps": self.stale_steps,
            "link": self.link.telemetry.link_stats(),
            "phase": self.phase,
        }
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
            if self.link.peer is not None:  # (lockstep: the sim starts once it has heard every client)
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
            await self._command(
                "SET_MESSAGE_INTERVAL", MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1.0 if hz is None else 1e6 / hz
            )
        alt = self.p.altitude_m
        for _ in range(15 if self.lossy_link else 5):
            tel.params.pop("MIS_TAKEOFF_ALT", None)
            self.link.param_set("MIS_TAKEOFF_ALT", alt)
            try:
                await self._wait(
                    lambda: abs(tel.params.get("MIS_TAKEOFF_ALT", -1) - alt) < 1e-3, 0.5, "PARAM_VALUE MIS_TAKEOFF_ALT"
                )
                break
            except AgentTimeout:
                continue
        else:
            raise AgentTimeout("PARAM_VALUE MIS_TAKEOFF_ALT", tel.params.get("MIS_TAKEOFF_ALT"), 2.5)
        self.phase = "arm"
        self._arm_sent = True
        await self._command("arm", MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        hb_s = 3.0 if self.lossy_link else 0.0  # 1 Hz heartbeats, some lost: give a few more
        await self._wait(lambda: tel.armed, 2.0 + hb_s, "armed in HEARTBEAT", lambda: tel.armed)
        self.phase = "takeoff"
        nan = math.nan
        self._took_off = True  # from now on a landing must be a LAND (the climb may have begun), not a disarm
        await self._command("takeoff", MAV.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        await self._wait(
            lambda: tel.altitude_m >= alt - 0.3, 120.0, f"altitude {alt} m", lambda: f"{tel.altitude_m:.2f} m"
        )
        self.phase = "stream"
        self.offboard_hold = True
        t0 = self.now_ms
        await self._wait(lambda: self.now_ms - t0 >= 1200, 5.0, "1.2 s of setpoints")
        self.phase = "offboard"
        await self._command("offboard", MAV.MAV_CMD_DO_SET_MODE, MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
        await self._wait(lambda: tel.mode == "OFFBOARD", 3.0 + hb_s, "OFFBOARD in HEARTBEAT", lambda: tel.mode)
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
                if not self._took_off:  # stopped before the takeoff: disarm on the ground
                    await self._command("disarm", MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0)
                else:
                    await self._command("land", MAV.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            except AgentError as exc:
                self.error = f"land: {exc}"
            n0 = tel.heartbeats
            await self._wait(
                lambda: tel.heartbeats > n0 and not tel.armed,
                120.0,
                "disarm after landing",
                lambda: f"{tel.altitude_m:.2f} m",
            )
        self.phase = "landed"
        self.finished = True
        self._ticks.put_nowait(None)


def _pcts(xs: list[float]) -> dict[str, float]:
    if not xs:
        return {}
    a = np.asarray(xs)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "n": int(a.size),
    }


class _MeshProto(asyncio.DatagramProtocol):
    def __init__(self, cb: Callable[[bytes, Any], None]) -> None:
        self.cb = cb

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.cb(data, addr)

    def error_received(self, exc: Exception) -> None:
        pass
