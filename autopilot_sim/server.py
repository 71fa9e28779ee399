"""The run loop: N vehicles, their UDP endpoints and tlogs, one thread.

Usage::

    from autopilot_sim import AutopilotSim, SimConfig
    with AutopilotSim(SimConfig(count=5)) as sim:       # start() ... stop()
        sim.wait_sim_time(10.0)
        print(sim.truth(0).pos_ned_m, sim.counters(0))

Ports (design.md#mavlink-and-processes): vehicle i (sysid 1 + i) listens on
``bind_host:(listen_base_port + i)`` and sends to
``remote_host:(remote_base_port + i)``; with ``reply_to_sender`` it also
answers the source of the last datagram that held a valid frame for it
(signed with the key when signing is on), never the source of garbage.

Clock modes
-----------
* **speed-up X** (default X = 1): physics tick k (sim time k * dt, dt =
  1 / physics_rate_hz) is processed at wall time t0 + k dt / X. Packets are
  handled on receipt at the sim time of the last tick. A tick processed
  more than one tick period late is an *overrun* (``stats.overruns``).
* **lockstep**: before the first advance the loop waits (up to
  ``lockstep_startup_timeout_s`` wall) until every vehicle has heard from a
  client, repeating each vehicle's t = 0 telemetry once per wall second so
  clients can discover it. Then it advances one control period
  (``control_period_s``, a whole number of physics ticks) only when every
  live vehicle (except those exempted with :meth:`AutopilotSim.set_lockstep_exempt`)
  has received at least one SET_POSITION_TARGET_LOCAL_NED
  since the previous advance, or when ``lockstep_guard_s`` of wall time has
  passed (counted in ``stats.lockstep_guard_expiries``). A vehicle that
  misses ``lockstep_drop_after`` guards in a row is no longer waited for
  (its client died) until its next setpoint (``stats.lockstep_dropped``). The telemetry due
  during the period is sent at the end of the advance. Commands are handled
  on receipt, at the current sim time.

Link faults
-----------
With ``SimConfig.link`` (:mod:`autopilot_sim.link_faults`) every datagram in either direction goes
through the vehicle's fault pipe, on sim time: a received datagram reaches the vehicle at the first
physics tick at or after its due time (at once when it is due at once), and a sent one leaves at the
first flush at or after its due time; in lockstep the telemetry of each tick enters the pipe at that
tick's time and what is due leaves at the end of the advance. The lockstep barrier counts a setpoint
when its datagram reaches the transport, lost or late (the client did its part of the period); a
late setpoint then acts inside the next period, as it would on a real link. The discovery telemetry
repeated before the first advance is not faulted: sim time stands still there, so a delayed copy
would never leave.

Period listeners ``cb(sim_time_s, vehicles)`` run in the sim thread at
every control-period boundary (after each lockstep advance), holding the
sim lock; ``vehicles`` is the list of :class:`Vehicle` objects (call
``v.truth()``). Keep them short.
"""

from __future__ import annotations

import os
import selectors
import threading
from collections.abc import Callable

from .clock import TickStats, wall_monotonic_s, wall_unix_s
from .link_faults import FaultyPipe, LinkFaults, frame_msgids
from .params import SimConfig
from .tlog import TlogWriter
from .udp import UdpEndpoint, pack_datagrams
from .vehicle import Vehicle, VehicleTruth

__all__ = ["AutopilotSim", "PeriodListener"]

PeriodListener = Callable[[float, list[Vehicle]], None]
_SETPOINT_ID = 84
"""SET_POSITION_TARGET_LOCAL_NED, the message the lockstep barrier waits for."""


class AutopilotSim:
    """N simulated autopilots in one process; see the module docstring."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config = config or SimConfig()
        self.vehicles: list[Vehicle] = []
        self.stats = TickStats()
        self._listeners: list[PeriodListener] = []
        self._endpoints: list[UdpEndpoint | None] = []
        self._tlogs: list[TlogWriter | None] = []
        self._sel: selectors.BaseSelector | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.RLock()
        self._tick = 0
        self._sim_t = 0.0
        self._started = False
        self.error: BaseException | None = None
        self.epoch_unix_s: float | None = config.epoch_unix_s
        self._period_cv = threading.Condition(self._lock)
        self._lockstep_exempt: set = set()
        self._lockstep_silent: set = set()
        """Vehicles the barrier stopped waiting for after SimConfig.lockstep_drop_after guard expiries."""
        self._lockstep_misses: dict = {}
        self._pipes: list[tuple[FaultyPipe, FaultyPipe] | None] = []
        """Per vehicle (up, down) fault pipes when SimConfig.link is active."""
        self._link_submitted: set = set()
        """Lockstep with link faults: vehicles whose client sent this period's setpoint (delivered or not)."""
        self._link_heard: set = set()
        self._setpoint_submitted_s: dict = {}
        """Sim time of the last setpoint datagram that reached each vehicle's transport (link faults only)."""

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Create the vehicles, bind the sockets and open the tlogs (no thread)."""
        if self._started:
            raise RuntimeError("AutopilotSim already started")
        cfg = self.config
        if self.epoch_unix_s is None:
            self.epoch_unix_s = wall_unix_s()
        record = cfg.tlog_dir is not None
        first = cfg.first_index
        self.vehicles = [
            Vehicle(
                first + i,
                cfg.vehicle,
                cfg.signing_key,
                self.epoch_unix_s,
                record_received=record,
                spread_stream_phases=not cfg.lockstep,
            )  # see streams.py, "Phases"
            for i in range(cfg.count)
        ]
        link = cfg.link if cfg.link is not None and cfg.link.active else None
        self._pipes = [
            (link.pipe(first + i, "up"), link.pipe(first + i, "down")) if link is not None else None
            for i in range(cfg.count)
        ]
        if cfg.initial_ned_m is not None:
            for v, pos in zip(self.vehicles, cfg.initial_ned_m):
                v.state.n_m, v.state.e_m = float(pos[0]), float(pos[1])
        self._sel = selectors.DefaultSelector()
        try:
            for i in range(cfg.count):
                ep = UdpEndpoint(
                    (cfg.bind_host, cfg.listen_base_port + first + i),
                    (cfg.remote_host, cfg.remote_base_port + first + i),
                    cfg.reply_to_sender,
                )
                self._endpoints.append(ep)
                self._sel.register(ep.sock, selectors.EVENT_READ, i)
            if record:
                os.makedirs(cfg.tlog_dir, exist_ok=True)
                self._tlogs = [
                    TlogWriter(os.path.join(cfg.tlog_dir, f"vehicle-{first + i}.tlog"), self.epoch_unix_s)
                    for i in range(cfg.count)
                ]
            else:
                self._tlogs = [None] * cfg.count
        except BaseException:
            self._close_io()
            raise
        self._started = True

    def start(self) -> AutopilotSim:
        """Open everything (unless :meth:`open` was called) and run the loop in a background thread."""
        if not self._started:
            self.open()
        self._thread = threading.Thread(target=self._run_guarded, name="autopilot-sim", daemon=True)
        self._thread.start()
        return self

    def run(self, start_monotonic_s: float | None = None) -> None:
        """Run the loop in this thread until :meth:`request_stop` (opens first if needed).

        ``start_monotonic_s``: real-time mode, tick 0 at this CLOCK_MONOTONIC time (the loop sleeps until
        then), so that the sims of several processes share one tick grid; None: now."""
        if not self._started:
            self.open()
        self._run_guarded(start_monotonic_s)

    def request_stop(self) -> None:
        self._stop.set()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop, close the sockets and flush and close the tlogs."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self._thread = None
        self._close_io()

    def __enter__(self) -> AutopilotSim:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _close_io(self) -> None:
        with self._lock:
            for ep in self._endpoints:
                if ep is not None:
                    ep.close()
            self._endpoints = []
            for t in self._tlogs:
                if t is not None:
                    t.close()
            self._tlogs = []
            if self._sel is not None:
                try:
                    self._sel.close()
                except Exception:
                    pass
                self._sel = None

    # ------------------------------------------------------------------ API
    @property
    def sim_time_s(self) -> float:
        return self._sim_t

    def truth(self, i: int) -> VehicleTruth:
        with self._lock:
            return self.vehicles[i].truth()

    def truths(self) -> list[VehicleTruth]:
        with self._lock:
            return [v.truth() for v in self.vehicles]

    def counters(self, i: int) -> dict:
        with self._lock:
            self._sync_link_counters()
            return self.vehicles[i].counters.as_dict()

    def link_counters(self, i: int) -> dict | None:
        """What vehicle i's link faults did, per direction ("up", "down"); None on a perfect link."""
        with self._lock:
            pipes = self._pipes[i] if i < len(self._pipes) else None
            if pipes is None:
                return None
            return {"up": pipes[0].counters.as_dict(), "down": pipes[1].counters.as_dict()}

    def set_link_loss(self, i: int, loss: float, direction: str | None = None) -> None:
        """Change the loss of vehicle i's link (both directions, or "up" / "down") from now on; a perfect
        link gets fault pipes (no delay) first. Fault injection for tests and scripted missions."""
        if not 0 <= i < len(self._pipes):
            raise IndexError(f"vehicle index {i} out of range [0, {len(self._pipes)})")
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"link loss must be a fraction in [0, 1], got {loss!r}")
        with self._lock:
            pipes = self._pipes[i]
            if pipes is None:
                link = LinkFaults(seed=self.config.link.seed if self.config.link is not None else 0)
                idx = self.config.first_index + i
                pipes = self._pipes[i] = (link.pipe(idx, "up"), link.pipe(idx, "down"))
            for k, d in enumerate(("up", "down")):
                if direction in (None, d):
                    pipes[k].loss = float(loss)

    def setpoint_submitted_s(self, i: int) -> float | None:
        """Link faults: sim time of the last setpoint datagram that reached vehicle i's transport, delivered
        or not (a failsafe with a recent one was earned by the link, not by a silent client)."""
        with self._lock:
            return self._setpoint_submitted_s.get(i)

    def _sync_link_counters(self) -> None:
        for v, pipes in zip(self.vehicles, self._pipes):
            if pipes is not None:
                v.counters.note_link("up", pipes[0].counters)
                v.counters.note_link("down", pipes[1].counters)

    def add_period_listener(self, cb: PeriodListener) -> None:
        self._listeners.append(cb)

    def kill_vehicle(self, i: int) -> None:
        """Fault injection: vehicle i stops sending, receiving and simulating."""
        with self._lock:
            v = self.vehicles[i]
            v.alive = False
            ep = self._endpoints[i] if i < len(self._endpoints) else None
            if ep is not None:
                if self._sel is not None:
                    try:
                        self._sel.unregister(ep.sock)
                    except (KeyError, ValueError):
                        pass
                ep.close()
                self._endpoints[i] = None

    def set_lockstep_exempt(self, i: int, exempt: bool = True) -> None:
        """Lockstep: stop (or resume) waiting for vehicle i's setpoints and its first client contact.

        For a vehicle whose client is gone on purpose (a dead companion computer, or one that landed and
        exited): the others keep their pace, and the exempt vehicle still simulates, fails safe and sends
        telemetry on sim time. With every live vehicle exempt, lockstep advances without waiting."""
        if not 0 <= i < self.config.count:
            raise IndexError(f"vehicle index {i} out of range [0, {self.config.count})")
        with self._lock:
            if exempt:
                self._lockstep_exempt.add(i)
            else:
                self._lockstep_exempt.discard(i)

    def lockstep_exempt(self, i: int) -> bool:
        return i in self._lockstep_exempt

    def _waited_for(self) -> list[int]:
        """The indices of the vehicles the lockstep barrier waits for (call holding the lock)."""
        ex, silent = self._lockstep_exempt, self._lockstep_silent
        return [i for i, v in enumerate(self.vehicles) if v.alive and i not in ex and i not in silent]

    def _has_setpoint(self, i: int) -> bool:
        """Vehicle i's client sent this period's setpoint (through a faulted link: it reached the transport)."""
        return self.vehicles[i].setpoint_seen or i in self._link_submitted

    def _has_client(self, i: int) -> bool:
        return self.vehicles[i].heard_client or i in self._link_heard

    def _note_guard_expiry(self) -> None:
        """The guard expired: count a miss for each waited-for vehicle without a setpoint (holding the lock)."""
        n = self.config.lockstep_drop_after
        ex = self._lockstep_exempt
        for i, v in enumerate(self.vehicles):
            if not v.alive or i in ex or i in self._lockstep_silent:
                continue
            if self._has_setpoint(i):
                self._lockstep_misses.pop(i, None)
                continue
            self._lockstep_misses[i] = self._lockstep_misses.get(i, 0) + 1
            if n and self._lockstep_misses[i] >= n:
                self._lockstep_silent.add(i)
                self.stats.lockstep_dropped += 1

    def _note_advance(self) -> None:
        """A period is released (holding the lock): a vehicle that sent a setpoint is waited for again."""
        for i in range(len(self.vehicles)):
            if self._has_setpoint(i):
                self._lockstep_misses.pop(i, None)
                self._lockstep_silent.discard(i)

    def call_in_sim(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` holding the sim lock (e.g. to change a vehicle from a test)."""
        with self._lock:
            fn()

    def wait_sim_time(self, t_s: float, timeout_s: float = 60.0) -> bool:
        """Block until the sim time reaches ``t_s``; False on (wall) timeout or loop error."""
        deadline = wall_monotonic_s() + timeout_s
        with self._period_cv:
            while self._sim_t + 1e-9 < t_s:
                if self.error is not None:
                    return False
                left = deadline - wall_monotonic_s()
                if left <= 0:
                    return False
                self._period_cv.wait(min(left, 0.1))
        return True

    # ------------------------------------------------------------------ loop
    def _run_guarded(self, start_monotonic_s: float | None = None) -> None:
        try:
            if self.config.lockstep:
                self._run_lockstep()
            else:
                self._run_speedup(start_monotonic_s)
        except BaseException as e:  # keep it for the caller; the loop must not die silently
            self.error = e
            raise
        finally:
            with self._lock:
                self._sync_link_counters()
                for t in self._tlogs:
                    if t is not None:
                        t.flush()

    def _poll(self, timeout_s: float) -> int:
        sel = self._sel
        if sel is None:
            return 0
        try:
            events = sel.select(max(0.0, timeout_s))
        except (OSError, ValueError):
            return 0
        n = 0
        with self._lock:
            now = self._sim_t
            for key, _ in events:
                i = key.data
                ep = self._endpoints[i] if i < len(self._endpoints) else None
                v = self.vehicles[i]
                if ep is None or not v.alive:
                    continue
                pipes = self._pipes[i]
                for data, addr in ep.recv_all():
                    n += 1
                    if pipes is None:
                        if v.receive_bytes(data, now):
                            ep.note_valid_sender(addr)  # answer only a peer that sent us a valid frame
                        continue
                    self._note_submitted(i, data, now)
                    for d, a in pipes[0].take(data, now, addr):
                        if v.receive_bytes(d, now):
                            ep.note_valid_sender(a)
                self._flush_vehicle(i, now)
        return n

    def _note_submitted(self, i: int, data: bytes, now: float) -> None:
        """A datagram reached vehicle i's faulted transport: note a client and a setpoint for the barrier."""
        ids = frame_msgids(data)
        if not ids:
            return
        self._link_heard.add(i)
        if _SETPOINT_ID in ids:
            self._link_submitted.add(i)
            self._setpoint_submitted_s[i] = now

    def _deliver_up(self, i: int, now: float) -> None:
        """Hand vehicle i the received datagrams that are due at ``now`` (link faults only)."""
        pipes = self._pipes[i]
        if pipes is None or not pipes[0].queued:
            return
        ep = self._endpoints[i] if i < len(self._endpoints) else None
        v = self.vehicles[i]
        for d, a in pipes[0].pop_due(now):
            if v.receive_bytes(d, now) and ep is not None:
                ep.note_valid_sender(a)

    def _flush_vehicle(self, i: int, now: float, send: bool = True, faults: bool = True) -> None:
        """Log and send vehicle i's output. Through a faulted link the datagrams enter the down pipe at
        ``now`` and only those due leave (``send``: False holds them all, for a lockstep tick); ``faults``
        False sends around the pipe (lockstep discovery before the first advance)."""
        v = self.vehicles[i]
        tl = self._tlogs[i] if self._tlogs else None
        if tl is not None:
            rx = v.take_received()
            if rx:
                tl.write_many(rx, now)
        frames = v.take_output()
        if frames and tl is not None:
            tl.write_many(frames, now)
        ep = self._endpoints[i] if i < len(self._endpoints) else None
        pipes = self._pipes[i] if faults else None
        if pipes is None:
            if frames and ep is not None and v.alive:
                ep.send(pack_datagrams(frames))
            return
        down = pipes[1]
        if frames:
            for d in pack_datagrams(frames):
                down.push(d, now)
        if send and down.queued:
            due = [d for d, _ in down.pop_due(now)]
            if due and ep is not None and v.alive:
                ep.send(due)

    def _advance_one_tick(self, flush: bool) -> None:
        self._tick += 1
        t = self._tick / self.config.vehicle.physics_rate_hz
        self._sim_t = t
        for i, v in enumerate(self.vehicles):
            if v.alive:
                self._deliver_up(i, t)
                v.tick(t)
                if flush:
                    self._flush_vehicle(i, t)
                elif self._pipes[i] is not None:
                    self._flush_vehicle(i, t, send=False)  # into the pipe at the tick's time
        self.stats.ticks += 1

    def _period_boundary(self) -> None:
        self.stats.periods += 1
        self._sync_link_counters()
        for cb in list(self._listeners):
            cb(self._sim_t, self.vehicles)
        self._period_cv.notify_all()

    def _flush_tlogs(self) -> None:
        for t in self._tlogs:
            if t is not None:
                t.flush()

    def _run_speedup(self, start_monotonic_s: float | None = None) -> None:
        cfg = self.config
        tpp = cfg.ticks_per_period
        wall_tick = cfg.physics_dt_s / cfg.speedup
        if start_monotonic_s is not None:
            self._stop.wait(max(0.0, start_monotonic_s - wall_monotonic_s()))
        with self._lock:
            for i, v in enumerate(self.vehicles):
                v.tick(0.0)
                self._flush_vehicle(i, 0.0)
        t0 = wall_monotonic_s() if start_monotonic_s is None else start_monotonic_s
        next_flush = t0 + 1.0
        k = 0
        while not self._stop.is_set():
            deadline = t0 + (k + 1) * wall_tick
            while True:
                left = deadline - wall_monotonic_s()
                if left <= 0:
                    self._poll(0.0)
                    break
                self._poll(left)
            k += 1
            now_w = wall_monotonic_s()
            self.stats.record_lateness(now_w - deadline, wall_tick)
            with self._lock:
                self._advance_one_tick(flush=True)
                if k % tpp == 0:
                    self._period_boundary()
                if now_w >= next_flush:
                    next_flush = now_w + 1.0
                    self._flush_tlogs()

    def _run_lockstep(self) -> None:
        cfg = self.config
        tpp = cfg.ticks_per_period
        with self._lock:
            for i, v in enumerate(self.vehicles):
                v.tick(0.0)
                self._flush_vehicle(i, 0.0)
        # startup: wait until every live vehicle heard from a client
        start = wall_monotonic_s()
        next_beacon = start + 1.0
        while not self._stop.is_set():
            with self._lock:
                if all(self._has_client(i) for i in self._waited_for()):
                    break
            now = wall_monotonic_s()
            if now - start > cfg.lockstep_startup_timeout_s:
                self.stats.lockstep_startup_timeouts += 1
                break
            if now >= next_beacon:
                next_beacon = now + 1.0
                with self._lock:
                    for i, v in enumerate(self.vehicles):
                        if v.alive and not v.heard_client:
                            v.emit_all_streams(self._sim_t)
                            self._flush_vehicle(i, self._sim_t, faults=False)
            self._poll(min(0.05, max(0.0, next_beacon - now)))
        # setpoints that arrived during startup count for the first period
        next_flush = wall_monotonic_s() + 1.0
        while not self._stop.is_set():
            guard_deadline = wall_monotonic_s() + cfg.lockstep_guard_s
            while not self._stop.is_set():
                with self._lock:
                    waited = self._waited_for()
                    ready = all(self._has_setpoint(i) for i in waited)
                if ready:
                    if not waited:  # nothing to wait for: take the packets in, and give clients 1 ms
                        self._poll(0.001)  # per period so a free-running clock does not starve them
                    break
                left = guard_deadline - wall_monotonic_s()
                if left <= 0:
                    self.stats.lockstep_guard_expiries += 1
                    with self._lock:
                        self._note_guard_expiry()
                    break
                self._poll(min(left, 0.1))
            if self._stop.is_set():
                break
            with self._lock:
                self._note_advance()
                for v in self.vehicles:
                    v.setpoint_seen = False
                self._link_submitted.clear()
                for _ in range(tpp):
                    self._advance_one_tick(flush=False)
                if self._link_submitted or any(p is not None for p in self._pipes):
                    for v in self.vehicles:  # a late setpoint delivered during the ticks is last period's
                        v.setpoint_seen = False
                for i in range(len(self.vehicles)):
                    self._flush_vehicle(i, self._sim_t)
                self._period_boundary()
                now_w = wall_monotonic_s()
                if now_w >= next_flush:
                    next_flush = now_w + 1.0
                    self._flush_tlogs()
