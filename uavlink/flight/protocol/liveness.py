"""Each side of a split launch watches the other (``uavlink launch --vehicles-only`` / ``--agents-only``).

On one machine the launcher sees every process exit; across machines a side only sees the other's
datagrams. So each side counts what it receives and gives up with a message, not a hang:

* **connect**: nothing heard from the other side within ``connect_timeout_s`` (wall) of the start;
* **lost**: heard before, then nothing new for ``peer_timeout_s`` (wall).

Wall time on purpose: a silent peer stops the sim clock too (lockstep waits for setpoints), so sim time
cannot measure the silence. The logic is pure (counters and a clock in, a problem string out);
``host/process.py`` and ``agent/process.py`` feed it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class Silence:
    """How long a counter has not moved (wall seconds), and whether it ever moved."""

    t0: float
    count: int = 0
    heard: bool = False
    last_change: float = field(default=0.0)

    def __post_init__(self) -> None:
        self.last_change = self.t0

    def update(self, now: float, count: int) -> float:
        if count != self.count:
            self.count, self.heard, self.last_change = count, True, now
        return now - self.last_change


@dataclass
class AgentWatch:
    """Agents side: agent i against its vehicle (MAVLink) and the vehicle side's host (control messages)."""

    index: int
    url: str
    host_addr: tuple[str, int]
    connect_timeout_s: float
    peer_timeout_s: float
    t0: float
    mav: Silence = field(init=False)
    ctl: Silence = field(init=False)

    def __post_init__(self) -> None:
        self.mav, self.ctl = Silence(self.t0), Silence(self.t0)

    def check(
        self, now: float, mav_messages: int, ctl_received: int, ctl_accepted: int, ctl_rejected_auth: int
    ) -> str | None:
        i, host = self.index, f"{self.host_addr[0]}:{self.host_addr[1]}"
        quiet_mav = self.mav.update(now, mav_messages)
        quiet_ctl = self.ctl.update(now, ctl_received)
        if ctl_rejected_auth >= 3 and ctl_accepted == 0:
            return (
                f"agent {i}: the control messages from {host} fail authentication: the --mesh-key-file is "
                f"not the key of the vehicle side's current run (copy the one it wrote at this launch)"
            )
        if not self.mav.heard:
            if now - self.t0 > self.connect_timeout_s:
                return (
                    f"agent {i}: no MAVLink from the vehicle at {self.url} within {self.connect_timeout_s:g} s: "
                    f"is `uavlink launch MISSION --vehicles-only` running there, bound (--bind) to an address "
                    f"this machine reaches, with the same --port-base?"
                )
            return None
        if quiet_mav > self.peer_timeout_s:
            return (
                f"agent {i}: lost the vehicle: no MAVLink from {self.url} for {quiet_mav:.0f} s "
                f"(--peer-timeout {self.peer_timeout_s:g} s); the vehicle side has stopped or the network is down"
            )
        if not self.ctl.heard:
            if now - self.t0 > self.connect_timeout_s:
                return (
                    f"agent {i}: the vehicle answers on MAVLink but no control message came from {host} within "
                    f"{self.connect_timeout_s:g} s: start the vehicle side with --agents-at set to this "
                    f"machine's address (the one its datagrams come from)"
                )
            return None
        if quiet_ctl > self.peer_timeout_s:
            return (
                f"agent {i}: lost the vehicle side's host: no control message from {host} for {quiet_ctl:.0f} s "
                f"(--peer-timeout {self.peer_timeout_s:g} s)"
            )
        return None


@dataclass
class VehicleWatch:
    """Vehicle side: every vehicle against its agent (MAVLink frames accepted from a client)."""

    connect_timeout_s: float
    peer_timeout_s: float
    t0: float
    rx: Silence = field(init=False)

    def __post_init__(self) -> None:
        self.rx = Silence(self.t0)

    def check(self, now: float, vehicles: list[Any]) -> tuple[str, int, str] | None:
        """None, or (how the host ended, its exit code, the message). ``vehicles``: autopilot_sim
        Vehicle objects (``alive``, ``armed``, ``heard_client``, ``counters.rx_messages``)."""
        live = [(i, v) for i, v in enumerate(vehicles) if v.alive]
        quiet = self.rx.update(now, sum(v.counters.rx_messages for _, v in live))
        waiting = [i for i, v in live if not v.heard_client]
        if waiting and now - self.t0 > self.connect_timeout_s:
            return (
                "no_agents",
                3,
                f"no agent reached vehicle(s) {','.join(map(str, waiting))} within {self.connect_timeout_s:g} s: "
                f"start `uavlink launch MISSION --agents-only --vehicles-at ADDRESS --mesh-key-file KEY` on the "
                f"agents' machine (ADDRESS: where this side listens, --bind)",
            )
        if waiting or quiet <= self.peer_timeout_s:
            return None
        armed = [i for i, v in live if v.armed]
        if armed:
            return (
                "agents_lost",
                4,
                f"lost the agents: no MAVLink from any agent for {quiet:.0f} s (--peer-timeout "
                f"{self.peer_timeout_s:g} s), vehicle(s) {','.join(map(str, armed))} still armed",
            )
        return (
            "agents_left",
            4,
            f"the agents went quiet for {quiet:.0f} s with every vehicle on the ground, before the mission "
            f"ended: the agents side stopped (interrupted, or failed: see its log)",
        )


async def watch_agents(
    agents: list[Any],
    host_addr: tuple[str, int],
    connect_timeout_s: float | None,
    peer_timeout_s: float | None,
    lost: dict[int, str],
    every_s: float = 0.5,
) -> None:
    """Check each running agent every ``every_s``; one that lost its vehicle or the host is stopped (like a
    dead companion: no landing, nobody answers) and its reason put in ``lost``."""
    import asyncio
    import time

    t0 = time.monotonic()
    inf = float("inf")
    watches = {
        ag.i: AgentWatch(ag.i, ag.cfg.url, host_addr, connect_timeout_s or inf, peer_timeout_s or inf, t0)
        for ag in agents
    }
    while True:
        await asyncio.sleep(every_s)
        now = time.monotonic()
        for ag in agents:
            if ag.killed or ag.finished or ag.i in lost:
                continue
            c = ag.ctl.counters
            why = watches[ag.i].check(now, ag.link.telemetry.messages, c.received, c.accepted, c.rejected_auth)
            if why is not None:
                lost[ag.i] = why
                ag.kill()
