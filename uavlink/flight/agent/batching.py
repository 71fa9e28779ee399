"""One actor call for the co-hosted agents whose inputs are ready (computation sharing).

An agent process runs several agents on one asyncio loop. Each agent still decides from what it
received alone: it hands its own rows to :class:`ActorBatcher` and awaits its own result. The batcher
stacks the requests per kind of call (encode, aggregate round k, head) and runs one actor call per
kind as soon as every agent flying the mission in this process (``join``/``leave``) has asked for it,
or ``window_s`` after the first request, whichever comes first: the ticks and end-of-round datagrams
of one step reach the agents within a fraction of a millisecond of each other, but not in one turn.

No information crosses between agents: the actor is row-independent, and ``Actor``'s padding makes it
row-independent bit for bit (see ``uavlink.flight.agent.decision.ROWS_MIN``), so a batched decision equals
the decision the agent would make alone (``uavlink replay`` recomputes each one alone and compares).
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from typing import Any

import numpy as np

from uavlink.flight.agent.decision import Actor


class ActorBatcher:
    """The async face of :class:`~uavlink.flight.agent.decision.Actor` for the agents of one process.

    ``encode``/``aggregate``/``head`` take and return one agent's rows ([1, ...] arrays), like ``Actor``'s.
    With ``enabled`` False every call runs at once, alone (``--no-batch``: the per-agent reference)."""

    def __init__(self, actor: Actor, enabled: bool = True, window_s: float = 0.002) -> None:
        self.actor = actor
        self.enabled = enabled
        self.window_s = float(window_s)
        self._pending: dict[tuple, list[tuple[tuple[np.ndarray, ...], asyncio.Future]]] = {}
        self._timers: dict[tuple, asyncio.TimerHandle] = {}
        self._members: set[int] = set()
        self.flushed_full = 0
        self.flushed_window = 0
        self._cpu_first: float | None = None
        self._cpu_last = 0.0
        self.decisions = 0
        self.calls = 0
        self.rows = 0
        self.sizes: Counter[int] = Counter()
        self.cpu_s = 0.0

    # Futures, not coroutines: the request is queued when the method is called (in the running loop).
    def encode(self, *rows: np.ndarray) -> asyncio.Future[np.ndarray]:
        return self._submit(("encode",), rows)

    def aggregate(self, k: int, *rows: np.ndarray) -> asyncio.Future[np.ndarray]:
        return self._submit(("aggregate", int(k)), rows)

    def head(self, *rows: np.ndarray) -> asyncio.Future[np.ndarray]:
        return self._submit(("head",), rows)

    def _run(self, key: tuple, args: list[np.ndarray]) -> np.ndarray:
        c0 = time.process_time()
        try:
            if key[0] == "aggregate":
                return self.actor.aggregate(key[1], *args)
            return getattr(self.actor, key[0])(*args)
        finally:
            c1 = time.process_time()
            self.cpu_s += c1 - c0
            n = int(args[0].shape[0])
            self.calls += 1
            self.rows += n
            self.sizes[n] += 1
            if key[0] == "head":
                self.decisions += n
                self._cpu_last = c1

    def join(self, agent: int) -> None:
        """``agent`` flies the mission: its requests are waited for (idempotent)."""
        if self._cpu_first is None:
            self._cpu_first = time.process_time()
        self._members.add(agent)

    def leave(self, agent: int) -> None:
        """``agent`` stopped deciding (landing, killed, gone): stop waiting for it."""
        if agent in self._members:
            self._members.discard(agent)
            for key, reqs in list(self._pending.items()):
                if len(reqs) >= len(self._members):
                    self._due(key, full=True)

    def _submit(self, key: tuple, rows: tuple[np.ndarray, ...]) -> asyncio.Future[np.ndarray]:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future = loop.create_future()
        if not self.enabled:
            try:
                fut.set_result(self._run(key, list(rows)))
            except Exception as exc:  # noqa: BLE001 - the awaiting agent gets it, as from a batch
                fut.set_exception(exc)
            return fut
        reqs = self._pending.setdefault(key, [])
        reqs.append((rows, fut))
        if len(reqs) >= len(self._members):
            self._due(key, full=True)
        elif key not in self._timers:
            self._timers[key] = loop.call_later(self.window_s, self._due, key, False)
        return fut

    def _due(self, key: tuple, full: bool) -> None:
        """Run ``key``'s batch on the loop's next turn (after this turn's callbacks: no request is lost)."""
        h = self._timers.pop(key, None)
        if h is not None:
            h.cancel()
        reqs = self._pending.pop(key, None)
        if not reqs:
            return
        if full:
            self.flushed_full += 1
        else:
            self.flushed_window += 1
        asyncio.get_running_loop().call_soon(self._flush, key, reqs)

    def _flush(self, key: tuple, reqs: list) -> None:
        reqs = [(r, f) for r, f in reqs if not f.done()]  # a cancelled waiter (a killed agent)
        if not reqs:
            return
        try:
            out = self._run(key, [np.concatenate(col) for col in zip(*(r for r, _ in reqs))])
        except Exception as exc:  # noqa: BLE001 - each agent sees the failure of its own call
            for _, f in reqs:
                f.set_exception(exc)
            return
        for i, (_, f) in enumerate(reqs):
            f.set_result(out[i : i + 1])

    def stats(self) -> dict[str, Any]:
        """Calls, agent rows, mean rows per call, the rows-per-call histogram and the CPU in actor calls."""
        return {
            "enabled": self.enabled,
            "calls": self.calls,
            "rows": self.rows,
            "mean_rows_per_call": self.rows / self.calls if self.calls else 0.0,
            "rows_per_call": {str(k): v for k, v in sorted(self.sizes.items())},
            "flushed_full": self.flushed_full,
            "flushed_window": self.flushed_window,
            "window_s": self.window_s,
            "actor_cpu_s": self.cpu_s,
            "decisions": self.decisions,
            # the whole process' CPU from the first mission step to the last decision (telemetry,
            # ticks, mesh, traces and the actor): what one decision really costs, per decision
            "mission_cpu_s": (self._cpu_last - self._cpu_first) if self._cpu_first is not None else 0.0,
        }
