"""The emulated radio medium (runs in the host process, next to the world).

Agents send each round's message to the radio; the radio forwards sender
i's message to agent j only when SNR_ij >= tau at that step (RC; UC
forwards all), computed from the TRUE 3-D vehicle positions with the
shared channel functions and the shadowing draw of (scenario key, step)
that the world scores with. An optional extra loss (counter-based draw,
so deterministic) and latency apply on top. Every decision is logged.

Authentication (see ``keys.py``): the radio accepts a datagram only when the physical source is
agent i's address, the header claims sender i, and the tag verifies under agent i's uplink key; a
(sender, step, round) is taken once. Anything else is counted (``rejected_*``) and never opens or
closes a round, nor counts as sent or late. Each delivered copy is re-tagged with the receiver's
downlink key, which is what proves to the receiver that the radio delivered it.

:class:`RadioCore` is pure: ``submit`` / ``poll`` return what to send,
the host does the I/O.

Lockstep: a round (step, r) closes when every live agent's message has
arrived (or after a wall guard); then the messages are forwarded and each
live agent gets an end-of-round marker, so rounds close deterministically.
Speed-up: messages are forwarded on arrival; a message for a step older
than the world's current step is late; markers are still sent when a
round is complete, agents otherwise close rounds at a deadline.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavlink.flight.mission.model import MeshSettings
from uavlink.flight.protocol import auth
from uavlink.flight.protocol.keys import LinkKeys
from uavlink.flight.protocol.mesh import MeshCounters, MeshError, check_uplink, retag
from uavlink.world import rng
from uavlink.world.channel import link_snr_db
from uavlink.world.params import WorldParams

OUTCOMES = ("delivered", "dropped_snr", "dropped_loss", "late")
_DELIVERED, _DROPPED_SNR, _DROPPED_LOSS, _LATE = range(4)


def iter_deliveries(records: Any) -> Any:
    """Per-(sender, receiver) decisions from the radio's log rows (deliveries.jsonl).

    A row holds one sender's message of one (step, round) and its fate at every receiver::

        {"step": k, "round": r, "sender": i, "receivers": [j, ...], "snr_db": [...], "outcome": [...]}

    (one row per message, not per pair: at M = 50 a step has 2450 pairs). Yields
    ``{"step", "round", "sender", "receiver", "snr_db", "outcome"}`` dicts."""
    for rec in records:
        for j, snr, out in zip(rec["receivers"], rec["snr_db"], rec["outcome"]):
            yield {
                "step": rec["step"],
                "round": rec["round"],
                "sender": rec["sender"],
                "receiver": j,
                "snr_db": snr,
                "outcome": out,
            }


@dataclass
class Send:
    receiver: int
    data: bytes | None = None
    """A mesh message to forward, or None for an end-of-round marker."""
    step: int = 0
    round: int = 0
    delay_s: float = 0.0
    """Sim seconds to hold it (latency option, speed-up mode)."""


@dataclass
class RadioCore:
    params: WorldParams
    key: int
    settings: MeshSettings
    num_rounds: int
    lockstep: bool = True
    live: set = field(default_factory=set)
    extra_loss: float = 0.0
    keys: LinkKeys | None = None
    """Every agent's up/down keys; required (``__post_init__`` refuses None: no unauthenticated radio)."""
    mission_id: int = 0
    counters: MeshCounters = field(default_factory=MeshCounters)
    log: list = field(default_factory=list)
    guard_expiries: int = 0
    silent: set = field(default_factory=set)
    """Lockstep: live agents no longer waited for after settings.drop_after_guards guarded rounds without
    their message (a dead agent process); one message from an agent makes it waited for again."""
    dropped_silent: int = 0
    _misses: dict = field(default_factory=dict)  # agent -> guarded rounds in a row without its message
    unknown_source: int = 0
    _pos: dict = field(default_factory=dict)  # step -> [M, 3] NED
    _snr: dict = field(default_factory=dict)  # step -> [M, M] dB
    _pending: dict = field(default_factory=dict)  # (step, round) -> {sender: bytes}
    _opened_wall: dict = field(default_factory=dict)
    _closed: set = field(default_factory=set)
    current_step: int = -1
    edges_per_step: dict = field(default_factory=dict)  # step -> delivered messages in round 0
    _taken: auth.ReplayWindow = field(init=False)  # (sender, step, round) accepted once

    def __post_init__(self) -> None:
        if self.keys is None or len(self.keys.up) != self.params.num_uavs:
            raise ValueError("RadioCore: keys must hold every agent's up/down keys (keys.LinkKeys.derive)")
        if not self.live:
            self.live = set(range(self.params.num_uavs))
        self.extra_loss = float(self.settings.extra_loss)
        self._taken = auth.ReplayWindow(self.settings.replay_window_steps, 4096, follow_newest=False)

    # -------------------------------------------------------------- inputs from the world
    def set_step_positions(self, step: int, pos_ned_m: np.ndarray) -> None:
        pos = np.asarray(pos_ned_m, np.float64)
        self._pos[step] = pos
        self._snr[step] = link_snr_db(
            pos[None], np.asarray([self.key], np.int64), np.asarray([step], np.int64), self.params.channel
        )[0]
        self.current_step = max(self.current_step, step)
        for old in [s for s in self._pos if s < step - 50]:
            del self._pos[old]
            del self._snr[old]

    def kill(self, i: int) -> list[Send]:
        self.live.discard(i)
        return self._close_ready(None)

    def snr_db(self, step: int) -> np.ndarray | None:
        return self._snr.get(step)

    # -------------------------------------------------------------- decisions
    def _decide(self, step: int, rnd: int, sender: int, receivers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(outcome codes, SNR dB) of sender's (step, round) message at each receiver, all at once."""
        snr = self._snr[step][sender, receivers]
        if self.params.comm == "rc":
            code = np.where(snr >= self.params.channel.tau_db, _DELIVERED, _DROPPED_SNR)  # NaN SNR: dropped
        else:
            code = np.full(receivers.shape, _DELIVERED)
        if self.extra_loss > 0.0:
            h = rng.hash_keys(self.key, rng.STREAM_EXTRA_LOSS, step, rnd, sender, receivers.astype(np.int64))
            lost = np.asarray(rng.uniform(np.asarray(h, np.int64))) < self.extra_loss
            code = np.where((code == _DELIVERED) & lost, _DROPPED_LOSS, code)
        if self.lockstep and self.settings.latency_s > self.settings.round_budget_s:
            code = np.where(code == _DELIVERED, _LATE, code)
        return code, snr

    def _log_row(self, step: int, rnd: int, sender: int, receivers: list[int], snr: Any, outcome: list[str]) -> None:
        self.log.append(
            {
                "step": step,
                "round": rnd,
                "sender": sender,
                "receivers": receivers,
                "snr_db": np.round(np.asarray(snr, np.float64), 4).tolist(),
                "outcome": outcome,
            }
        )

    def _forward(self, step: int, rnd: int, sender: int, data: bytes) -> list[Send]:
        recv = [j for j in sorted(self.live) if j != sender]
        if not recv:
            return []
        code, snr = self._decide(step, rnd, sender, np.asarray(recv, np.int64))
        c = self.counters
        n = np.bincount(code, minlength=4)
        c.delivered += int(n[_DELIVERED])
        c.dropped_snr += int(n[_DROPPED_SNR])
        c.dropped_loss += int(n[_DROPPED_LOSS])
        c.late += int(n[_LATE])
        self._log_row(step, rnd, sender, recv, snr, [OUTCOMES[k] for k in code.tolist()])
        if rnd == 0 and n[_DELIVERED]:
            self.edges_per_step[step] = self.edges_per_step.get(step, 0) + int(n[_DELIVERED])
        delay = self.settings.latency_s if not self.lockstep else 0.0
        down = self.keys.down
        return [Send(j, retag(down[j], data), step, rnd, delay) for j, k in zip(recv, code.tolist()) if k == _DELIVERED]

    def submit(self, sender: int | None, data: bytes, wall_now_s: float) -> list[Send]:
        """A datagram from the agent at physical source ``sender`` (None: unknown source)."""
        c = self.counters
        if sender is None or not 0 <= sender < self.params.num_uavs:
            self.unknown_source += 1
            c.rejected += 1
            return []
        try:
            step, rnd = check_uplink(self.keys.up[sender], data, sender, self.mission_id)
        except MeshError as exc:
            auth.count_rejection(c, exc.fate)
            return []
        # older than anything still remembered (a replay cannot be told apart): stale; taken once
        fate = self._taken.admit((sender, step, rnd), step, self.current_step)
        if fate is not None:
            auth.count_rejection(c, fate)
            return []
        if sender not in self.live:
            return []
        self.silent.discard(sender)
        self._misses.pop(sender, None)
        c.sent += 1
        if step not in self._snr or (step, rnd) in self._closed or (not self.lockstep and step < self.current_step):
            # unknown step, or its round is already closed: the message missed its deadline
            recv = [j for j in sorted(self.live) if j != sender]
            if recv:
                snr = self._snr[step][sender, recv] if step in self._snr else np.full(len(recv), np.nan)
                self._log_row(step, rnd, sender, recv, snr, ["late"] * len(recv))
                c.late += len(recv)
            return []
        out: list[Send] = []
        if not self.lockstep:
            out += self._forward(step, rnd, sender, data)
        box = self._pending.setdefault((step, rnd), {})
        self._opened_wall.setdefault((step, rnd), wall_now_s)
        if sender not in box:
            box[sender] = data
        return out + self._close_ready((step, rnd))

    def _close(self, k: tuple[int, int]) -> list[Send]:
        step, rnd = k
        box = self._pending.pop(k, {})
        self._opened_wall.pop(k, None)
        self._closed.add(k)
        if len(self._closed) > 4096:
            low = self.current_step - 20
            self._closed = {x for x in self._closed if x[0] >= low}
        out: list[Send] = []
        if self.lockstep:
            for s in sorted(box):
                out += self._forward(step, rnd, s, box[s])
        out += [Send(j, None, step, rnd) for j in sorted(self.live)]
        return out

    def _close_ready(self, only: tuple[int, int] | None) -> list[Send]:
        keys = [only] if only is not None else sorted(self._pending)
        out: list[Send] = []
        for k in keys:
            box = self._pending.get(k)
            if box is not None and self.live - self.silent <= set(box):
                out += self._close(k)
        return out

    def poll(self, wall_now_s: float) -> list[Send]:
        """Close rounds whose wall guard expired (a sender is missing)."""
        out: list[Send] = []
        for k in sorted(self._pending):
            if wall_now_s - self._opened_wall.get(k, wall_now_s) >= self.settings.round_guard_wall_s:
                self.guard_expiries += 1
                self._note_missing(set(self._pending[k]))
                out += self._close(k)
        return out

    def _note_missing(self, present: set) -> None:
        n = self.settings.drop_after_guards
        for j in sorted(self.live - self.silent - present):
            self._misses[j] = self._misses.get(j, 0) + 1
            if n and self._misses[j] >= n:
                self.silent.add(j)
                self.dropped_silent += 1

    def take_log(self) -> list[dict[str, Any]]:
        log, self.log = self.log, []
        return log
