"""MAVLink link faults: loss, latency with jitter, duplicates and reordering of UDP datagrams.

Pure logic, no socket and no clock: a :class:`FaultyPipe` is one direction of one vehicle's link.
The run loop pushes every datagram into it with the sim time it was sent, and takes out the ones
that are due at the current sim time (:meth:`FaultyPipe.pop_due`). Because the times are sim times,
a lockstep run stays deterministic and its latency is measured on the simulated clock.

Directions: ``up`` is client -> vehicle (commands, setpoints), ``down`` is vehicle -> client
(telemetry, acks).

The fate of each datagram
-------------------------
Each datagram gets four uniform draws u1..u4 from a keyed hash of (seed, vehicle, direction, the
datagram's key, how often that key was seen before). The key is the sim time it was sent and, per
MAVLink frame, the sender and the message id: what a lockstep run does at the same sim time in
every run. So the same datagram gets the same fate in every run of a seed, whatever wall-clock-paced
traffic (a client's hello heartbeats, the discovery telemetry before the first advance) came before
it. Sequence numbers, checksums, signatures and payloads stay out: they depend on what the sender
sent earlier, or (SYSTEM_TIME, HOME_POSITION) on the wall clock at start.

* **loss**: dropped when u1 < loss.
* **latency**: delay = latency + jitter * (2 u2 - 1), at least 0. The link is first in, first out
  (a serial radio link): a datagram is never delivered before one sent earlier, so jitter alone does
  not reorder.
* **reorder**: when u3 < reorder, the datagram is held back ``reorder_ms`` longer and leaves the FIFO
  order: datagrams sent after it may overtake it.
* **duplicate**: when u4 < duplicate, a second copy is delivered right after the first.

Counted per pipe (:class:`LinkCounters`): datagrams in, dropped, delayed (delivered with a delay
> 0), duplicated (extra copies), reordered (delivered after a datagram sent later) and delivered.
"""

from __future__ import annotations

import hashlib
import heapq
import math
import struct
from collections import OrderedDict
from dataclasses import dataclass, fields
from typing import Any

__all__ = [
    "LinkFaults",
    "LinkCounters",
    "FaultyPipe",
    "fate_key",
    "frame_msgids",
    "DIRECTIONS",
]

DIRECTIONS = ("up", "down")
_OCCURRENCE_MEMORY = 1024
"""Distinct keys whose occurrence count is kept (datagrams of one key, e.g. a client's heartbeats at one
sim time, are told apart by it); older keys are forgotten."""


def _check_fraction(name: str, v: float) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 1.0):
        raise ValueError(f"{name}: must be a fraction in [0, 1], got {v!r}")


def _check_ms(name: str, v: float, hi: float = 60_000.0) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not (0.0 <= v <= hi):
        raise ValueError(f"{name}: must be a number of milliseconds in [0, {hi:g}], got {v!r}")


@dataclass(frozen=True)
class LinkFaults:
    """The faults of every vehicle's MAVLink link (the same settings for each vehicle and both
    directions, drawn independently per vehicle and direction)."""

    loss_up: float = 0.0
    """Fraction of client -> vehicle datagrams dropped."""
    loss_down: float = 0.0
    """Fraction of vehicle -> client datagrams dropped."""
    latency_ms: float = 0.0
    """One-way delay of every datagram [ms, sim time]."""
    jitter_ms: float = 0.0
    """The delay varies uniformly in latency_ms +- jitter_ms (never below 0)."""
    duplicate: float = 0.0
    """Fraction of datagrams delivered twice."""
    reorder: float = 0.0
    """Fraction of datagrams held back ``reorder_ms`` longer, out of the link's FIFO order."""
    reorder_ms: float = 50.0
    """Extra delay of a reordered datagram [ms, sim time]."""
    seed: int = 0
    """Seed of the draws (with the vehicle index and the direction)."""

    def __post_init__(self) -> None:
        for name in ("loss_up", "loss_down", "duplicate", "reorder"):
            _check_fraction(name, getattr(self, name))
        for name in ("latency_ms", "jitter_ms", "reorder_ms"):
            _check_ms(name, getattr(self, name))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: must be an integer >= 0, got {self.seed!r}")

    @property
    def active(self) -> bool:
        """True when the link is not perfect (some datagram may be lost, late, doubled or reordered)."""
        return any((self.loss_up, self.loss_down, self.latency_ms, self.jitter_ms, self.duplicate, self.reorder))

    def loss(self, direction: str) -> float:
        return self.loss_up if direction == "up" else self.loss_down

    def pipe(self, vehicle_index: int, direction: str) -> FaultyPipe:
        """The pipe of one vehicle's link in one direction ("up" or "down")."""
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
        return FaultyPipe(
            loss=self.loss(direction),
            latency_s=self.latency_ms / 1000.0,
            jitter_s=self.jitter_ms / 1000.0,
            duplicate=self.duplicate,
            reorder=self.reorder,
            reorder_s=self.reorder_ms / 1000.0,
            key=f"{self.seed}:{vehicle_index}:{direction}".encode(),
        )


@dataclass
class LinkCounters:
    """What one direction of one link did to its datagrams."""

    datagrams: int = 0
    """Datagrams pushed in."""
    dropped: int = 0
    delayed: int = 0
    """Datagrams delivered (or still queued) with a delay > 0."""
    duplicated: int = 0
    """Extra copies made."""
    reordered: int = 0
    """Datagrams delivered after a datagram that was sent after them."""
    delivered: int = 0
    """Datagrams taken out, copies included."""
    delay_ms_max: float = 0.0
    delay_ms_sum: float = 0.0
    """Sum of the delays of the datagrams not dropped (the mean is delay_ms_sum / (datagrams - dropped))."""

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        kept = self.datagrams - self.dropped
        d["delay_ms_mean"] = self.delay_ms_sum / kept if kept > 0 else 0.0
        del d["delay_ms_sum"]
        return d


# ---------------------------------------------------------------------------------- MAVLink framing
_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01


def _frames(data: bytes):
    """Yield (start, end, version) of each whole MAVLink frame in ``data``; stop at the first byte that
    does not start a frame (the rest is not split)."""
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == _V2 and i + 10 <= n:
            end = i + 10 + data[i + 1] + 2 + (13 if data[i + 2] & _SIGNED else 0)
        elif stx == _V1 and i + 6 <= n:
            end = i + 6 + data[i + 1] + 2
        else:
            return
        if end > n:
            return
        yield i, end, stx
        i = end


def frame_msgids(data: bytes) -> list[int]:
    """The message ids of the whole MAVLink frames of a datagram (no checksum check: the vehicle's
    receiver checks them; this is a peek, for the lockstep barrier)."""
    out = []
    for s, _e, stx in _frames(data):
        if stx == _V2:
            out.append(data[s + 7] | data[s + 8] << 8 | data[s + 9] << 16)
        else:
            out.append(data[s + 5])
    return out


def fate_key(data: bytes, now_s: float) -> bytes:
    """What a datagram's fate is drawn from: its send time (whole microseconds of sim time) and, per
    frame, version, sender and message id. Bytes that are not MAVLink frames count by their length."""
    parts = [int(round(now_s * 1e6)).to_bytes(8, "little", signed=True)]
    last = 0
    for s, e, stx in _frames(data):
        if stx == _V2:
            parts.append(data[s : s + 1] + data[s + 5 : s + 10])  # stx, sysid, compid, msgid (3 bytes)
        else:
            parts.append(data[s : s + 1] + data[s + 3 : s + 6])  # stx, sysid, compid, msgid
        last = e
    parts.append(len(data[last:]).to_bytes(4, "little"))
    return b"|".join(parts)


# ---------------------------------------------------------------------------------- the pipe
_U64 = struct.Struct("<4Q")
_TWO64 = float(1 << 64)


class FaultyPipe:
    """One direction of one link: :meth:`push` datagrams with their send time, :meth:`pop_due` the ones
    due. ``tag`` travels with a datagram unchanged (the run loop keeps the sender's address there)."""

    def __init__(
        self,
        loss: float = 0.0,
        latency_s: float = 0.0,
        jitter_s: float = 0.0,
        duplicate: float = 0.0,
        reorder: float = 0.0,
        reorder_s: float = 0.05,
        key: bytes = b"0",
    ) -> None:
        self.loss, self.latency_s, self.jitter_s = loss, latency_s, jitter_s
        self.duplicate, self.reorder, self.reorder_s = duplicate, reorder, reorder_s
        self._key = hashlib.blake2b(key, digest_size=32).digest()
        self._seen: OrderedDict[bytes, int] = OrderedDict()
        self._queue: list[tuple[float, int, int, bytes, Any]] = []
        self._fifo_due = -math.inf
        self._pushed = 0
        self._released_max = -1
        self.counters = LinkCounters()

    def draws(self, data: bytes, now_s: float) -> tuple[float, float, float, float]:
        """Four uniforms in [0, 1) for this datagram sent at ``now_s`` (counts its key as seen once more)."""
        h = hashlib.blake2b(fate_key(data, now_s), digest_size=16).digest()
        n = self._seen.pop(h, 0)
        self._seen[h] = n + 1
        if len(self._seen) > _OCCURRENCE_MEMORY:
            self._seen.popitem(last=False)
        d = hashlib.blake2b(h + n.to_bytes(8, "little"), key=self._key, digest_size=32).digest()
        a, b, c, e = _U64.unpack(d)
        return a / _TWO64, b / _TWO64, c / _TWO64, e / _TWO64

    def push(self, data: bytes, now_s: float, tag: Any = None) -> None:
        """A datagram sent at sim time ``now_s``: drop it, or queue it (and maybe a copy) until it is due."""
        c = self.counters
        c.datagrams += 1
        u_loss, u_delay, u_reorder, u_dup = self.draws(data, now_s)
        if u_loss < self.loss:
            c.dropped += 1
            return
        delay = max(0.0, self.latency_s + self.jitter_s * (2.0 * u_delay - 1.0))
        due = now_s + delay
        if u_reorder < self.reorder:
            due += self.reorder_s  # out of the FIFO order: later datagrams may overtake it
        else:
            due = max(due, self._fifo_due)
            self._fifo_due = due
        late = due - now_s
        if late > 0.0:
            c.delayed += 1
        c.delay_ms_sum += late * 1000.0
        c.delay_ms_max = max(c.delay_ms_max, late * 1000.0)
        idx = self._pushed
        self._pushed += 1
        heapq.heappush(self._queue, (due, idx, 0, data, tag))
        if u_dup < self.duplicate:
            c.duplicated += 1
            heapq.heappush(self._queue, (due, idx, 1, data, tag))

    def pop_due(self, now_s: float) -> list[tuple[bytes, Any]]:
        """The datagrams due at sim time ``now_s``, in delivery order, with their tags."""
        q = self._queue
        out = []
        c = self.counters
        while q and q[0][0] <= now_s + 1e-9:
            _due, idx, _copy, data, tag = heapq.heappop(q)
            if idx < self._released_max:
                c.reordered += 1
            self._released_max = max(self._released_max, idx)
            c.delivered += 1
            out.append((data, tag))
        return out

    def take(self, data: bytes, now_s: float, tag: Any = None) -> list[tuple[bytes, Any]]:
        """Push one datagram and take out what is due now (a perfect link gives it straight back)."""
        self.push(data, now_s, tag)
        return self.pop_due(now_s)

    @property
    def queued(self) -> int:
        return len(self._queue)
