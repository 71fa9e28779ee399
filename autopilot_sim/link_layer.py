"""The vehicles' faulted links: each vehicle's pair of fault pipes, between its UDP endpoint and the
vehicle, and what the lockstep barrier reads of them. No socket and no clock: the run loop
(:mod:`autopilot_sim.server`) hands datagrams in and out with the sim time.

When: a received datagram reaches the vehicle at the first physics tick at or after its due time (at
once when it is due at once); a sent one leaves at the first flush at or after its due time. In
lockstep the telemetry of each tick enters the down pipe at that tick's time, and what is due leaves
at the end of the advance. The discovery telemetry repeated before the first advance goes around the
pipes: sim time stands still there, so a delayed copy would never leave.

The lockstep barrier counts a setpoint, and a client, when its datagram reaches the transport (lost
or late): the client did its part of the period (:attr:`FaultedLinks.submitted`,
:attr:`FaultedLinks.heard`). A late setpoint then acts inside the next period, as on a real link,
and its delivery during the advance does not count for the next barrier.
"""

from __future__ import annotations

from typing import Any

from .link_faults import FaultyPipe, LinkFaults, frame_msgids

__all__ = ["FaultedLinks", "SETPOINT_MSGID"]

SETPOINT_MSGID = 84
"""SET_POSITION_TARGET_LOCAL_NED, the message the lockstep barrier waits for."""


class FaultedLinks:
    """The (up, down) fault pipes of vehicles ``first_index .. first_index + count - 1`` (None per vehicle
    while its link is perfect)."""

    def __init__(self, link: LinkFaults | None, count: int, first_index: int = 0) -> None:
        self.link = link
        self.first_index = first_index
        active = link is not None and link.active
        self.pipes: list[tuple[FaultyPipe, FaultyPipe] | None] = [
            self._pair(link, i) if active and link is not None else None for i in range(count)
        ]
        self.submitted: set[int] = set()
        """Vehicles whose client sent this period's setpoint through a faulted link (delivered or not)."""
        self.heard: set[int] = set()
        """Vehicles whose client sent a MAVLink frame through a faulted link (delivered or not)."""
        self.setpoint_s: dict[int, float] = {}
        """Sim time of the last setpoint datagram that reached each vehicle's transport."""

    def _pair(self, link: LinkFaults, i: int) -> tuple[FaultyPipe, FaultyPipe]:
        idx = self.first_index + i
        return link.pipe(idx, "up"), link.pipe(idx, "down")

    def faulted(self, i: int) -> bool:
        return self.pipes[i] is not None

    @property
    def any(self) -> bool:
        return any(p is not None for p in self.pipes)

    def receive(self, i: int, data: bytes, addr: Any, now_s: float) -> list[tuple[bytes, Any]]:
        """A datagram for vehicle i reached its transport: note it for the barrier, return what is due now."""
        pipes = self.pipes[i]
        assert pipes is not None
        ids = frame_msgids(data)
        if ids:
            self.heard.add(i)
            if SETPOINT_MSGID in ids:
                self.submitted.add(i)
                self.setpoint_s[i] = now_s
        return pipes[0].take(data, now_s, addr)

    def due_up(self, i: int, now_s: float) -> list[tuple[bytes, Any]]:
        """The received datagrams of vehicle i due at ``now_s`` (with their senders)."""
        pipes = self.pipes[i]
        if pipes is None or not pipes[0].queued:
            return []
        return pipes[0].pop_due(now_s)

    def send(self, i: int, datagrams: list[bytes], now_s: float, release: bool = True) -> list[bytes]:
        """Vehicle i sends ``datagrams`` at ``now_s``: they enter its down pipe; returns what is due now
        (``release`` False: nothing, they wait for a later call)."""
        pipes = self.pipes[i]
        assert pipes is not None
        down = pipes[1]
        for d in datagrams:
            down.push(d, now_s)
        if not release or not down.queued:
            return []
        return [d for d, _ in down.pop_due(now_s)]

    def set_loss(self, i: int, loss: float, direction: str | None = None) -> None:
        """Vehicle i's link drops ``loss`` of its datagrams from now on, both ways or one ("up" / "down"); a
        perfect link gets pipes first (with no delay)."""
        if not 0 <= i < len(self.pipes):
            raise IndexError(f"vehicle index {i} out of range [0, {len(self.pipes)})")
        if isinstance(loss, bool) or not 0.0 <= loss <= 1.0:
            raise ValueError(f"link loss must be a fraction in [0, 1], got {loss!r}")
        if direction not in (None, "up", "down"):
            raise ValueError(f"direction must be 'up', 'down' or None, got {direction!r}")
        pipes = self.pipes[i]
        if pipes is None:
            pipes = self.pipes[i] = self._pair(LinkFaults(seed=self.link.seed if self.link is not None else 0), i)
        for k, d in enumerate(("up", "down")):
            if direction in (None, d):
                pipes[k].loss = float(loss)

    def counters(self, i: int) -> dict[str, Any] | None:
        pipes = self.pipes[i] if i < len(self.pipes) else None
        if pipes is None:
            return None
        return {"up": pipes[0].counters.as_dict(), "down": pipes[1].counters.as_dict()}

    def sync(self, vehicles: list[Any]) -> None:
        """Copy the pipes' counters into the vehicles' counters (``link_up_*``, ``link_down_*``)."""
        for v, pipes in zip(vehicles, self.pipes):
            if pipes is not None:
                v.counters.note_link("up", pipes[0].counters)
                v.counters.note_link("down", pipes[1].counters)
