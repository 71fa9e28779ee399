"""The vehicles in processes of their own: ``uavlink launch --sim-processes K``.

Why: profiling the host at 60 vehicles in real time put the sim thread at
two thirds of the host's CPU, and the sim, the world and the radio shared
one interpreter (one GIL). With K >= 1 the host spawns K *shard* processes.
Shard k runs an :class:`autopilot_sim.AutopilotSim` over a contiguous
range of vehicles; each vehicle keeps its swarm-wide system id, its PX4
ports and its tlog name (``SimConfig.first_index``). The host keeps the
world and the radio.

At every control-period boundary a shard sends the truth of its vehicles
to the host over a pipe. The host's world runs once every shard has
reported that period, on the same truths an in-process sim would have
given it, so the traces read the same. Commands go the other way (kill a
vehicle, exempt it from the lockstep barrier, stop). In real time the
shards share one tick grid (``AutopilotSim.run(start_monotonic_s=...)``;
CLOCK_MONOTONIC is one clock for every process of a machine). In
lockstep every shard keeps its own barrier; they cannot drift apart,
because an agent's next setpoint waits for the world's tick, and the
world waits for every shard.

A shard ignores Ctrl-C (the host lands the vehicles first, then stops the
shards), flushes its tlogs on SIGTERM, and stops by itself when the pipe
to the host closes (a killed host leaves no orphan).

:class:`ShardedSim` is the host's side. It has the part of
``AutopilotSim``'s interface that :class:`uavlink.flight.host.process.Host` uses,
so the host runs the same code with either.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection, wait
from typing import Any

from autopilot_sim.params import shard_ranges

__all__ = ["ShardedSim", "shard_ranges", "shard_main"]

#: Shard -> host messages (pickled tuples, multiprocessing.connection framing over a socketpair):
#: ("ready", epoch_unix_s) | ("period", n, sim_time_s, rows) | ("error", text) | ("final", summary).
#: Host -> shard: ("go", start_monotonic_s) | ("kill", local_i) | ("exempt", local_i) | ("stop",).
_STARTUP_TIMEOUT_S = 60.0


def _row(v: Any) -> tuple:
    """What the host reads of one vehicle at a period boundary."""
    return (
        tuple(v.pos_ned_m),
        tuple(v.vel_ned_m_s),
        v.mode_name,
        bool(v.armed),
        bool(v.alive),
        bool(v.heard_client),
        int(v.counters.rx_messages),
    )


def _vehicle_final(v: Any) -> dict[str, Any]:
    return {"counters": v.counters.as_dict(), "mode": v.mode_name, "armed": bool(v.armed), "alive": bool(v.alive)}


# ---------------------------------------------------------------------------------------------- the shard
def shard_main(cfg: Any, conn: Connection) -> None:
    """The shard process: one AutopilotSim over ``cfg`` (a SimConfig with its ``first_index``)."""
    from autopilot_sim.server import AutopilotSim

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the host decides when the vehicles stop
    signal.signal(signal.SIGUSR1, signal.SIG_IGN)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    send_lock = threading.Lock()

    def send(msg: tuple) -> None:
        with send_lock:
            try:
                conn.send(msg)
            except (OSError, EOFError, BrokenPipeError):
                stop.set()

    sim = AutopilotSim(cfg)
    try:
        sim.open()
    except BaseException as exc:  # noqa: BLE001 - a port in use, a bad tlog dir: the host reports it
        send(("error", f"{type(exc).__name__}: {exc}"))
        return
    sim.add_period_listener(lambda t, vehicles: send(("period", sim.stats.periods, t, [_row(v) for v in vehicles])))
    send(("ready", sim.epoch_unix_s))
    start: float | None = None
    while not stop.is_set():  # wait for "go"
        if conn.poll(0.1):
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                stop.set()
                break
            if msg[0] == "go":
                start = msg[1]
                break
            if msg[0] == "stop":
                stop.set()

    def run() -> None:
        try:
            sim.run(start_monotonic_s=start)
        except BaseException as exc:  # noqa: BLE001 - AutopilotSim keeps it in sim.error as well
            send(("error", f"{type(exc).__name__}: {exc}"))
            stop.set()

    thread = None
    if not stop.is_set():
        thread = threading.Thread(target=run, name="autopilot-sim", daemon=True)
        thread.start()
    while not stop.is_set():
        try:
            ready = conn.poll(0.2)
            msg = conn.recv() if ready else None
        except (EOFError, OSError):  # the host is gone: stop, flush the tlogs
            break
        if msg is None:
            continue
        if msg[0] == "kill":
            sim.kill_vehicle(msg[1])
        elif msg[0] == "exempt":
            sim.set_lockstep_exempt(msg[1])
        elif msg[0] == "stop":
            break
    sim.stop()
    if thread is not None:
        thread.join(5.0)
    send(
        (
            "final",
            {
                "vehicles": [_vehicle_final(v) for v in sim.vehicles],
                "stats": sim.stats.as_dict(),
                "sim_time_s": sim.sim_time_s,
                "error": repr(sim.error) if sim.error else None,
            },
        )
    )
    conn.close()


# ---------------------------------------------------------------------------------------------- the host side
class CountersView:
    """A vehicle's counters as last reported (``rx_messages`` every period, everything at the end)."""

    def __init__(self) -> None:
        self.values: dict[str, Any] = {}
        self.rx_messages = 0

    def as_dict(self) -> dict[str, Any]:
        return dict(self.values) if self.values else {"rx_messages": self.rx_messages}


@dataclass
class VehicleView:
    """The host's copy of a vehicle in a shard: what ``Host`` and the watchdog read of a Vehicle."""

    index: int
    pos_ned_m: tuple = (0.0, 0.0, 0.0)
    vel_ned_m_s: tuple = (0.0, 0.0, 0.0)
    mode_name: str = ""
    armed: bool = False
    alive: bool = True
    heard_client: bool = False
    counters: CountersView = field(default_factory=CountersView)

    def update(self, row: tuple) -> None:
        self.pos_ned_m, self.vel_ned_m_s, self.mode_name, self.armed, alive, self.heard_client, rx = row
        self.alive = self.alive and alive
        self.counters.rx_messages = rx


class ShardStats:
    """The shards' TickStats, merged for host.json ``sim_stats`` (each shard's also under ``shards``)."""

    def __init__(self, sim: ShardedSim) -> None:
        self._sim = sim

    def as_dict(self) -> dict[str, Any]:
        per = [f.get("stats", {}) for f in self._sim.finals if f]
        out: dict[str, Any] = {
            "processes": len(self._sim.ranges),
            "periods": self._sim.periods_fired,
            "ticks": max((s.get("ticks", 0) for s in per), default=0),
        }
        for k in ("overruns", "lockstep_guard_expiries", "lockstep_startup_timeouts", "lockstep_dropped"):
            out[k] = sum(s.get(k, 0) for s in per)
        # Overruns are counted per shard tick: the fraction of all ticks, as one sim would count it.
        out["overrun_ticks_all_shards"] = sum(s.get("ticks", 0) for s in per)
        if out["overrun_ticks_all_shards"]:
            out["overruns"] = round(out["overruns"] * out["ticks"] / out["overrun_ticks_all_shards"])
        for k in ("max_lateness_s", "p99_lateness_s"):
            out[k] = max((s.get(k, 0.0) for s in per), default=0.0)
        out["shards"] = per
        return out


class ShardedSim:
    """K shard processes that together hold ``cfg.count`` vehicles; see the module docstring."""

    def __init__(self, cfg: Any, processes: int) -> None:
        from autopilot_sim.clock import wall_unix_s

        if cfg.epoch_unix_s is None:  # one epoch for every shard: tlog and signing timestamps agree
            cfg = replace(cfg, epoch_unix_s=wall_unix_s())
        self.config = cfg
        self.epoch_unix_s = cfg.epoch_unix_s
        self.ranges = shard_ranges(cfg.count, processes)
        self.vehicles = [VehicleView(i) for i in range(cfg.count)]
        self.stats = ShardStats(self)
        self.error: BaseException | None = None
        self.periods_fired = 0
        self.finals: list[dict[str, Any] | None] = [None] * len(self.ranges)
        self._listeners: list[Callable[[float, list], None]] = []
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        self._pending: dict[int, dict[int, tuple[float, list]]] = {}
        self._sim_t = 0.0
        self._exempt: set[int] = set()
        self._stop = threading.Event()
        self._stop_deadline = float("inf")
        self._running = False
        self._done = threading.Event()
        self._send_lock = threading.Lock()

    # ---------------------------------------------------------------- AutopilotSim's interface
    @property
    def sim_time_s(self) -> float:
        return self._sim_t

    def add_period_listener(self, cb: Callable[[float, list], None]) -> None:
        self._listeners.append(cb)

    def _shard_of(self, i: int) -> tuple[int, int]:
        for k, (a, b) in enumerate(self.ranges):
            if a <= i < b:
                return k, i - a
        raise IndexError(f"vehicle index {i} out of range [0, {self.config.count})")

    def _send(self, k: int, msg: tuple) -> None:
        with self._send_lock:
            try:
                self._conns[k].send(msg)
            except (OSError, EOFError, BrokenPipeError):
                pass  # the shard is gone; run() reports it

    def kill_vehicle(self, i: int) -> None:
        k, j = self._shard_of(i)
        self.vehicles[i].alive = False
        self._send(k, ("kill", j))

    def set_lockstep_exempt(self, i: int, exempt: bool = True) -> None:
        if not exempt:
            raise NotImplementedError("a sharded sim cannot take a lockstep exemption back")
        if i in self._exempt:
            return  # the host re-asks every period: one message is enough
        k, j = self._shard_of(i)
        self._exempt.add(i)
        self._send(k, ("exempt", j))

    def lockstep_exempt(self, i: int) -> bool:
        return i in self._exempt

    # ---------------------------------------------------------------- lifecycle
    def open(self) -> None:
        """Start the shards and wait until each has bound its ports (raises OSError with the shard's error).

        A shard is ``python -m uavlink.flight.host.shards --fd N`` (a plain subprocess, not multiprocessing's
        spawn, which re-imports the parent's main module); its SimConfig comes pickled over the socketpair."""
        first_ned = self.config.initial_ned_m
        for a, b in self.ranges:
            cfg = replace(
                self.config,
                count=b - a,
                first_index=a,
                initial_ned_m=None if first_ned is None else tuple(first_ned[a:b]),
            )
            parent, child = socket.socketpair()
            proc = subprocess.Popen(
                [sys.executable, "-m", "uavlink.flight.host.shards", "--fd", str(child.fileno())],
                pass_fds=[child.fileno()],
                stdin=subprocess.DEVNULL,
            )
            child.close()
            conn = Connection(parent.detach())
            conn.send(cfg)
            self._conns.append(conn)
            self._procs.append(proc)
        deadline = time.monotonic() + _STARTUP_TIMEOUT_S
        for k, conn in enumerate(self._conns):
            left = deadline - time.monotonic()
            try:
                msg = conn.recv() if conn.poll(max(0.0, left)) else ("error", "no answer in time")
            except (EOFError, OSError):
                msg = ("error", f"exited with code {self._procs[k].poll()}")
            if msg[0] != "ready":
                self._kill_all()
                raise OSError(f"autopilot_sim shard of vehicles {self._range_text(k)}: {msg[1]}")

    def run(self) -> None:
        """Start every shard on one tick grid, then collect their periods until :meth:`stop` (and, after it,
        their final counters)."""
        self._running = True
        try:
            start = time.monotonic() + 0.05
            for k in range(len(self._conns)):
                self._send(k, ("go", start))
            self._pump()
        finally:
            self._done.set()

    def _pump(self) -> None:
        live = {conn: k for k, conn in enumerate(self._conns) if self.finals[k] is None}
        while live:
            if self._stop.is_set() and time.monotonic() > self._stop_deadline:
                return
            for conn in wait(list(live), timeout=0.1):
                k = live[conn]
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    del live[conn]
                    if not self._stop.is_set() and self.error is None:
                        self.error = RuntimeError(
                            f"autopilot_sim shard of vehicles {self._range_text(k)} exited "
                            f"(code {self._procs[k].poll()})"
                        )
                    continue
                self._handle(k, msg)
                if msg[0] == "final":
                    del live[conn]

    def _range_text(self, k: int) -> str:
        a, b = self.ranges[k]
        return f"{a}-{b - 1}"

    def _handle(self, k: int, msg: tuple) -> None:
        kind = msg[0]
        if kind == "period":
            _, n, t, rows = msg
            self._pending.setdefault(n, {})[k] = (t, rows)
            self._fire_complete()
        elif kind == "error":
            if self.error is None:
                self.error = RuntimeError(f"autopilot_sim shard of vehicles {self._range_text(k)}: {msg[1]}")
        elif kind == "final":
            self.finals[k] = msg[1]

    def _fire_complete(self) -> None:
        nshards = len(self.ranges)
        while self._pending and not self._stop.is_set():  # after stop() no period reaches the world
            n = min(self._pending)
            got = self._pending[n]
            if len(got) < nshards:
                return
            del self._pending[n]
            for k, (_t, rows) in got.items():
                a = self.ranges[k][0]
                for j, row in enumerate(rows):
                    self.vehicles[a + j].update(row)
            self._sim_t = got[0][0]
            self.periods_fired += 1
            for cb in list(self._listeners):
                cb(self._sim_t, self.vehicles)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop every shard; collect its final counters (host.json) and wait for it to exit."""
        self._stop_deadline = time.monotonic() + timeout_s
        self._stop.set()
        for k in range(len(self._conns)):
            self._send(k, ("stop",))
        if self._running:
            self._done.wait(timeout_s + 0.5)
        else:
            self._pump()
        for k, f in enumerate(self.finals):
            if f is None:
                continue
            a = self.ranges[k][0]
            for j, v in enumerate(f["vehicles"]):
                view = self.vehicles[a + j]
                view.counters.values = v["counters"]
                view.mode_name, view.armed, view.alive = v["mode"], v["armed"], v["alive"]
            if f.get("error") and self.error is None:
                self.error = RuntimeError(f"autopilot_sim shard of vehicles {self._range_text(k)}: {f['error']}")
        for p in self._procs:
            try:
                p.wait(max(0.1, self._stop_deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        self._kill_all()

    def _kill_all(self) -> None:
        for p in self._procs:
            if p.poll() is None:
                p.terminate()  # SIGTERM: the shard flushes its tlogs
                try:
                    p.wait(2.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for c in self._conns:
            c.close()


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m uavlink.flight.host.shards",
        description="one autopilot_sim shard of a host (started by ShardedSim)",
    )
    ap.add_argument("--fd", type=int, required=True, help="the socketpair end to the host")
    a = ap.parse_args(argv)
    conn = Connection(a.fd)
    try:
        cfg = conn.recv()
    except (EOFError, OSError):
        return 1
    shard_main(cfg, conn)
    return 0


if __name__ == "__main__":
    sys.exit(main())
