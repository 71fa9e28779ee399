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

Link faults (``SimConfig.link``): every datagram goes through the vehicle's fault pipes on sim time;
see :mod:`autopilot_sim.link_layer` for when it is delivered and what the lockstep barrier counts.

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
from .link_layer import FaultedLinks
from .params import SimConfig
from .tlog import TlogWriter
from .udp import UdpEndpoint, pack_datagrams
from .vehicle import Vehicle, VehicleTruth

__all__ = ["AutopilotSim", "PeriodListener"]

PeriodListener = Callable[[float, list[Vehicle]], None]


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
        self._links = FaultedLinks(None, config.count, config.first_index)
        """The vehicles' fault pipes (SimConfig.link) and what the lockstep barrier reads of them."""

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
        self._links = FaultedLinks(cfg.link, cfg.count, first)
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
            self._links.sync(self.vehicles)
            return self.vehicles[i].counters.as_dict()

    def link_counters(self, i: int) -> dict | None:
        """What vehicle i's link faults did, per direction ("up", "down"); None on a perfect link."""
        with self._lock:
            return self._links.counters(i)

    def set_link_loss(self, i: int, loss: float, direction: str | None = None) -> None:
        """Vehicle i's link drops ``loss`` of its datagrams from now on (both ways, or "up" / "down"). Fault
        injection for tests and scripted missions; a perfect link gets fault pipes (no delay) first."""
        with self._lock:
            self._links.set_loss(i, loss, direction)

    def setpoint_submitted_s(self, i: int) -> float | None:
        """Link faults: sim time of the last setpoint datagram that reached vehicle i's transport, delivered
        or not (a failsafe with a recent one was earned by the link, not by a silent client)."""
        with self._lock:
            return self._links.setpoint_s.get(i)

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
        return self.vehicles[i].setpoint_seen or i in self._links.submitted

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
                self._links.sync(self.vehicles)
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
                faulted = self._links.faulted(i)
                for data, addr in ep.recv_all():
                    n += 1
                    for d, a in self._links.receive(i, data, addr, now) if faulted else ((data, addr),):
                        if v.receive_bytes(d, now):
                            ep.note_valid_sender(a)  # answer only a peer that sent us a valid frame
                self._flush_vehicle(i, now)
        return n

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
        datagrams = pack_datagrams(frames) if frames else []
        if faults and self._links.faulted(i):
            datagrams = self._links.send(i, datagrams, now, release=send)
        if datagrams and ep is not None and v.alive:
            ep.send(datagrams)

    def _advance_one_tick(self, flush: bool) -> None:
        self._tick += 1
        t = self._tick / self.config.vehicle.physics_rate_hz
        self._sim_t = t
        for i, v in enumerate(self.vehicles):
            if v.alive:
                for d, a in self._links.due_up(i, t):  # received datagrams due now (link faults)
                    if v.receive_bytes(d, t) and self._endpoints[i] is not None:
                        self._endpoints[i].note_valid_sender(a)
                v.tick(t)
                if flush:
                    self._flush_vehicle(i, t)
                elif self._links.faulted(i):
                    self._flush_vehicle(i, t, send=False)  # into the pipe at the tick's time
        self.stats.ticks += 1

    def _period_boundary(self) -> None:
        self.stats.periods += 1
        self._links.sync(self.vehicles)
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
                if all(self.vehicles[i].heard_client or i in self._links.heard for i in self._waited_for()):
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
                self._links.submitted.clear()
                for _ in range(tpp):
                    self._advance_one_tick(flush=False)
                if self._links.any:
                    for v in self.vehicles:  # a late setpoint delivered during the ticks is last period's
                        v.setpoint_seen = False
                for i in range(len(self.vehicles)):
                    self._flush_vehicle(i, self._sim_t)
                self._period_boundary()
                now_w = wall_monotonic_s()
                if now_w >= next_flush:
                    next_flush = now_w + 1.0
                    self._flush_tlogs()
