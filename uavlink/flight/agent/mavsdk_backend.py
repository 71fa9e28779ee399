"""Optional MAVSDK backend of the companion agent: the same agent (10 Hz loop, mesh, decisions,
traces), with the vehicle side through MAVSDK-Python 4.x instead of our pymavlink link.

Real time only: MAVSDK's timers (command retries, its own setpoint resend, the 3 s offboard check)
run on the wall clock, so the sim must run at speed-up 1 (design.md#mavlink-and-processes). Each agent has its own
``Mavsdk`` instance and connection (``udpin://HOST:PORT``, the same port as the pymavlink link).

What differs from the pymavlink backend:

* MAVSDK's telemetry carries no ``time_boot_ms``: a sample is stamped with the sim time the agent
  knows when it arrives (the last world tick plus the wall time since), so ``uavlink replay`` cannot
  cross-check its inputs against the tlogs (use the pymavlink backend for replayable runs);
* MAVSDK keeps re-sending the last offboard setpoint by itself (about 20 Hz) on top of the agent's
  one setpoint per control period;
* startup uses MAVSDK's ``action`` and ``offboard`` plugins (set_takeoff_altitude, arm, takeoff,
  offboard.start after the setpoint stream, land), which translate MAVSDK's result codes into
  :class:`agent.CommandFailed`.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

from uavlink.flight.agent.agent import Agent, AgentConfig, AgentError, CommandFailed
from uavlink.flight.agent.decision import Actor
from uavlink.flight.agent.link import LinkError, Sample, Telemetry, parse_url
from uavlink.flight.mission.model import Mission
from uavlink.flight.protocol.control import ControlMessage, Tick

FLIGHT_MODES = {
    "READY": "AUTO.READY",
    "TAKEOFF": "AUTO.TAKEOFF",
    "HOLD": "AUTO.LOITER",
    "MISSION": "AUTO.MISSION",
    "RETURN_TO_LAUNCH": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "OFFBOARD": "OFFBOARD",
    "MANUAL": "MANUAL",
    "ALTCTL": "ALTCTL",
    "POSCTL": "POSCTL",
    "ACRO": "ACRO",
    "STABILIZED": "STABILIZED",
}
CONNECT_TIMEOUT_S = 20.0
POSITION_RATE_HZ = 50.0
POLL_S = 0.01
#: After MAVSDK reports the disarm, stay this long before reporting "landed". MAVSDK can learn of a disarm
#: up to a second before the vehicle's next 1 Hz HEARTBEAT carries it, and the launcher stops the
#: vehicles as soon as every agent has landed: without the wait a tlog could end on an armed HEARTBEAT
#: (seen once in CI under load). One heartbeat period plus a margin.
DISARM_SETTLE_S = 1.2


def available() -> bool:
    try:
        import mavsdk.asyncio  # noqa: F401 - imported only to learn whether mavsdk is installed
    except ImportError:
        return False
    return True


class MavsdkLink:
    """The part of :class:`link.MavLink` the agent uses, over MAVSDK (its own connection)."""

    def __init__(self, url: str, clock_ms: Callable[[], int], on_message: Callable[[Any], None]) -> None:
        kind, host, port = parse_url(url)
        self.url = url
        self.mavsdk_url = f"{kind}://{host}:{port}"
        self.clock_ms = clock_ms
        self.on_message = on_message
        self.telemetry = Telemetry()
        self.peer: Any = None
        self.sent = 0
        self.streaming = False
        self._drone: Any = None
        self.system: Any = None
        self.action: Any = None
        self.offboard: Any = None
        self.tel: Any = None
        self._poller: asyncio.Task | None = None

    async def open(self) -> None:
        try:
            from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
            from mavsdk.asyncio.plugins.action import ActionAsync
            from mavsdk.asyncio.plugins.offboard import OffboardAsync
            from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        except ImportError as exc:
            raise LinkError(f"--backend mavsdk needs MAVSDK-Python 4.x: {exc}") from exc
        self._drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await self._drone.add_any_connection(self.mavsdk_url)
        self.system = await self._drone.first_autopilot(CONNECT_TIMEOUT_S)
        if self.system is None:
            raise LinkError(f"{self.mavsdk_url}: MAVSDK found no autopilot within {CONNECT_TIMEOUT_S} s")
        self.peer = self.mavsdk_url
        self.action, self.offboard, self.tel = (
            ActionAsync(self.system),
            OffboardAsync(self.system),
            TelemetryAsync(self.system),
        )
        await self.tel.set_rate_position_velocity_ned(POSITION_RATE_HZ)
        self._poller = asyncio.create_task(self._poll())
        self.telemetry.heartbeats = 1
        self.telemetry.sysid = await self.system.get_system_id() if hasattr(self.system, "get_system_id") else None

    # ---- telemetry: MAVSDK's cached latest values, polled on the loop ---------------------------
    async def _poll(self) -> None:
        """Poll position/velocity, flight mode and armed state every POLL_S on the agent's loop: MAVSDK's
        getters return its cached latest values without blocking, and no MAVSDK thread calls into Python."""
        sync = self.tel._plugin
        last, rx = None, 0.0
        while self._drone is not None:
            try:
                d = sync.position_velocity_ned()
                armed, mode = sync.armed(), sync.flight_mode()
            except Exception:  # noqa: BLE001 - the link is closing
                return
            p, v = d.position, d.velocity
            cur = (p.north_m, p.east_m, p.down_m, v.north_m_s, v.east_m_s, v.down_m_s)
            t = self.telemetry
            changed = cur != last or bool(armed) != t.armed
            if cur != last:
                last, rx = cur, time.monotonic()
            if all(math.isfinite(x) for x in cur):  # a sample per poll (a vehicle at rest repeats itself)
                t.samples.append(Sample(self.clock_ms(), cur[:3], cur[3:], rx))
                if len(t.samples) > 64:
                    del t.samples[:32]
                t.messages += 1
            name = FLIGHT_MODES.get(getattr(mode, "name", str(mode)), str(mode))
            changed = changed or name != t.mode
            t.armed, t.mode = bool(armed), name
            if changed:
                self.on_message(d)
            await asyncio.sleep(POLL_S)

    # ---- what the agent sends ------------------------------------------------------------------
    def heartbeat(self) -> None:
        """MAVSDK sends its own heartbeats."""

    def velocity_setpoint(
        self,
        time_ms: int,
        vn: float,
        ve: float,
        vd: float,
        yaw_rad: float = 0.0,
        accel: Any = None,
        pos: Any = None,
    ) -> None:
        """MAVSDK's set_velocity_ned. Its offboard API has no velocity + acceleration setpoint (only
        position + velocity + acceleration), so a feedforward ``accel`` is not sent through it, nor a
        trajectory rule's ``pos``: this backend flies the velocity alone."""
        if self.offboard is None or not self.streaming:
            return
        from mavsdk.plugins.offboard import VelocityNedYaw

        self.offboard._plugin.set_velocity_ned(VelocityNedYaw(float(vn), float(ve), float(vd), math.degrees(yaw_rad)))
        self.sent += 1

    def close(self) -> None:
        if self._drone is not None:
            drone, self._drone = self._drone, None
            if self._poller is not None:
                self._poller.cancel()
            try:
                drone.destroy()
            except Exception:  # noqa: BLE001 - closing anyway
                pass


class MavsdkAgent(Agent):
    """:class:`agent.Agent` with the vehicle side through MAVSDK (see the module docstring)."""

    def __init__(self, cfg: AgentConfig, mission: Mission, actor: Actor, batcher: Any = None) -> None:
        if cfg.lockstep or cfg.speedup != 1.0:
            raise AgentError(
                "the MAVSDK backend runs in real time only (speed-up 1, no lockstep): MAVSDK's timers are wall-clock"
            )
        super().__init__(cfg, mission, actor, batcher)
        self._tick_wall = time.monotonic()
        self.link = MavsdkLink(cfg.url, self._clock_ms, self._on_mav)

    def _clock_ms(self) -> int:
        """Sim time now: the last world tick plus the wall time since (speed-up 1)."""
        return int(self.tick_ms + (time.monotonic() - self._tick_wall) * 1000.0)

    def _on_control(self, msg: ControlMessage) -> None:
        if isinstance(msg, Tick):
            self._tick_wall = time.monotonic()
        super()._on_control(msg)

    async def _mavsdk(self, what: str, coro: Any) -> Any:
        """Await a MAVSDK call; its plugin errors (ActionError, OffboardError, ...) become CommandFailed."""
        try:
            return await coro
        except Exception as exc:
            if type(exc).__module__.startswith("mavsdk"):
                raise CommandFailed(f"{what} ({type(exc).__name__}: {exc})", -1) from exc
            raise

    async def _startup(self) -> None:
        link: MavsdkLink = self.link
        tel = link.telemetry
        alt = self.p.altitude_m
        # MAVSDK's telemetry carries no sim time: the waits below count on the world's ticks, so wait for one
        wall0 = time.monotonic()
        while self.tick_ms == 0:
            if time.monotonic() - wall0 > CONNECT_TIMEOUT_S:
                raise LinkError(f"agent {self.i}: no world tick within {CONNECT_TIMEOUT_S} s")
            self._check_abort()
            await asyncio.sleep(0.02)
        self.phase = "configure"
        await self._mavsdk("set_takeoff_altitude", link.action.set_takeoff_altitude(alt))
        self.phase = "arm"
        await self._mavsdk("arm", link.action.arm())
        await self._wait(lambda: tel.armed, 2.0, "armed (MAVSDK telemetry)", lambda: tel.armed)
        self.phase = "takeoff"
        await self._mavsdk("takeoff", link.action.takeoff())
        await self._wait(
            lambda: tel.altitude_m >= alt - 0.3, 120.0, f"altitude {alt} m", lambda: f"{tel.altitude_m:.2f} m"
        )
        self.phase = "stream"
        self.offboard_hold = True
        link.streaming = True
        t0 = self.now_ms
        await self._wait(lambda: self.now_ms - t0 >= 1200, 5.0, "1.2 s of setpoints")
        self.phase = "offboard"
        await self._mavsdk("offboard.start", link.offboard.start())
        await self._wait(lambda: tel.mode == "OFFBOARD", 3.0, "OFFBOARD (MAVSDK flight mode)", lambda: tel.mode)
        self.offboard = True
        self.phase = "preposition"

    async def _land(self) -> None:
        link: MavsdkLink = self.link
        tel = link.telemetry
        self.phase = "land"
        self.offboard = False
        if tel.armed:
            try:
                await self._mavsdk("land", link.action.land())
            except AgentError as exc:
                self.error = f"land: {exc}"
            link.streaming = False
            await self._wait(lambda: not tel.armed, 120.0, "disarm after landing", lambda: f"{tel.altitude_m:.2f} m")
            await asyncio.sleep(DISARM_SETTLE_S)
        self.phase = "landed"
        self.finished = True
        self._ticks.put_nowait(None)
