"""The host process: the simulated vehicles (autopilot_sim), the world and the radio.

The world runs on the sim's period listener (sim thread, at every 0.1 s
boundary; with ``--sim-processes K`` the vehicles run in K processes of
their own and the listener runs when all of them reported the period, see
shards.py); the radio runs in its own thread on one UDP socket that the
agents send their round messages to. Both share :class:`Host`'s lock.

Output (in the run directory): vehicle-<i>.tlog (by the sim), world.jsonl
(a line per period), deliveries.jsonl (a line per mesh message: its fate at every receiver, see
radio.iter_deliveries),
host.json (counters at the end). Status lines go to stdout as JSON (the
launcher shows them); errors go to stderr.

Signals: SIGUSR1 ends the mission now (the world goes to "done", the agents
land: the launcher's Ctrl-C), SIGTERM/SIGINT stop the host at once (exit 0:
a stop that was asked for is not a failure).

Configuration: the launcher's run plan (``--plan RUN_DIR/run.json``, see ``protocol/plan.py``).

Keys: the master key comes from the launcher's pipe (``--key-fd``) or
``UAVLINK_MESH_KEY``; without one the host refuses to start (exit 2). Every
datagram to an agent is authenticated under that agent's downlink key: mesh
deliveries are re-tagged by the radio, control messages are sealed by
:class:`control.ControlSender`.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import selectors
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

from uavlink.flight.host.radio import RadioCore, Send
from uavlink.flight.host.sim_setup import ground_start_ned, sim_config
from uavlink.flight.host.world_feed import Truth, WorldCore
from uavlink.flight.mission.model import Mission
from uavlink.flight.protocol.control import ControlMessage, ControlSender, End, Eor, Kill
from uavlink.flight.protocol.keys import LinkKeys, MissingKey, load_host_master
from uavlink.flight.protocol.mesh import mission_id_of
from uavlink.flight.protocol.plan import HostPlan, PlanError, RunPlan, read_run
from uavlink.flight.protocol.ports import Ports

_CAUSES = ("offboard_loss", "geofence", "battery")
"""The failsafes a vehicle counts (Counters: offboard_losses, geofence_breaches, battery_warnings)."""


def _cause_counts(v: Any) -> tuple[int, ...]:
    """The failsafe counters of a vehicle (a shard's vehicle view has them only at the end: zeros)."""
    c = v.counters
    return tuple(int(getattr(c, k, 0)) for k in ("offboard_losses", "geofence_breaches", "battery_warnings"))


class Host:
    def __init__(
        self,
        mission: Mission,
        out: Path,
        lockstep: bool,
        speedup: float,
        ports: Ports,
        master_key: bytes,
        status_every: int = 5,
        start_on_ground_at_start: bool = True,
        bind_host: str = "127.0.0.1",
        agents_host: str = "127.0.0.1",
        lockstep_startup_timeout_s: float | None = None,
        sim_processes: int = 0,
    ) -> None:
        self.sim_processes = sim_processes
        """0: the vehicles run in this process (a thread); K >= 1: in K processes of their own (shards.py)."""
        self.mission, self.out, self.lockstep, self.speedup, self.ports = mission, out, lockstep, speedup, ports
        self.bind_host = bind_host
        """Where the vehicles' MAVLink ports and the radio listen (loopback unless the agents run elsewhere)."""
        self.agents_ip = socket.gethostbyname(agents_host)
        """Where the agents' mesh sockets are: the radio and the control messages go there, and only datagrams
        from there count as an agent's (``uavlink launch --vehicles-only --agents-at``)."""
        self.p = mission.world
        self.world = WorldCore(mission)
        self.mission_id = mission_id_of(mission.name, mission.seed)
        self.keys = LinkKeys.derive(master_key, self.mission_id, self.p.num_uavs)
        self.control = ControlSender(self.keys.down, self.mission_id)
        self.radio = RadioCore(
            self.p, self.world.key, mission.mesh, 0, lockstep=lockstep, keys=self.keys, mission_id=self.mission_id
        )
        initial = ground_start_ned(self.world, self.p.area_m) if start_on_ground_at_start else None
        self.sim_config = sim_config(
            mission, out, lockstep, speedup, ports, initial, bind_host, lockstep_startup_timeout_s
        )
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.finished = threading.Event()
        self.interrupted = False
        self.status_every = status_every
        self.exit_at_done = False
        self.ended = "running"
        """How the host's run ended (host.json "ended"): finished (every vehicle down after "done"), signal,
        interrupted_on_ground, sim_error, sim_time_limit or wall_time_limit; in a split launch also no_agents,
        agents_lost or agents_left (see protocol.liveness.VehicleWatch)."""
        """End right after the mission's last step, without waiting for the landings (benchmarks)."""
        self.sock: socket.socket | None = None
        self._delayed: list = []
        out.mkdir(parents=True, exist_ok=True)
        self._world_log = open(out / "world.jsonl", "w", buffering=1 << 16)
        self._deliveries = open(out / "deliveries.jsonl", "w", buffering=1 << 16)
        self.sim = None
        self.failsafes: list[dict[str, Any]] = []
        self._prev_modes: list[str] = []
        self._prev_causes: list[tuple[int, ...]] = []
        self.wall_start = time.monotonic()
        self._stage = ""

    # ---------------------------------------------------------------- sockets
    def _addr(self, i: int) -> tuple[str, int]:
        return (self.agents_ip, self.ports.agent_mesh(i))

    def _sender_of(self, addr: Any) -> int | None:
        i = addr[1] - self.ports.mesh
        return i if addr[0] == self.agents_ip and 0 <= i < self.p.num_uavs else None

    def _control(self, obj: ControlMessage, i: int) -> None:
        """Seal a control message for agent i and send it (call holding the lock: sequence order)."""
        self._sendto(self.control.seal(i, obj), i)

    def _emit(self, sends: list[Send]) -> None:
        for s in sends:
            if s.data is None:
                payload = self.control.seal(s.receiver, Eor(s.step, s.round))
            else:
                payload = s.data
            if s.delay_s > 0:
                heapq.heappush(self._delayed, (time.monotonic() + s.delay_s / self.speedup, id(s), s.receiver, payload))
            else:
                self._sendto(payload, s.receiver)

    def _sendto(self, payload: bytes, i: int) -> None:
        try:
            self.sock.sendto(payload, self._addr(i))
        except OSError:
            pass

    def _flush_deliveries(self) -> None:
        for rec in self.radio.take_log():
            self._deliveries.write(json.dumps(rec, separators=(",", ":")) + "\n")

    def _radio_loop(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.sock, selectors.EVENT_READ)
        while not self.stop_event.is_set():
            timeout = 0.05
            if self._delayed:
                timeout = max(0.0, min(timeout, self._delayed[0][0] - time.monotonic()))
            sel.select(timeout)
            while True:
                try:
                    data, addr = self.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                with self.lock:  # every datagram is counted by the radio, garbage included
                    self._emit(self.radio.submit(self._sender_of(addr), data, time.monotonic()))
                    self._flush_deliveries()
            with self.lock:
                self._emit(self.radio.poll(time.monotonic()))
                self._flush_deliveries()
                now = time.monotonic()
                while self._delayed and self._delayed[0][0] <= now:
                    _, _, i, payload = heapq.heappop(self._delayed)
                    self._sendto(payload, i)
        sel.close()

    # ---------------------------------------------------------------- the world, every period
    def _on_period(self, sim_time_s: float, vehicles: list[Any]) -> None:
        wall_unix = time.time()
        truths = [
            Truth(tuple(v.pos_ned_m), tuple(v.vel_ned_m_s), v.mode_name, bool(v.armed), bool(v.alive)) for v in vehicles
        ]
        with self.lock:
            if self.interrupted:
                self.world.end_now()
            out = self.world.on_period(sim_time_s, truths)
            step = self.world.step
            for act, arg in out.actions:
                if act in ("kill_agent", "kill_vehicle"):
                    self._control(Kill(), arg)
                    self._emit(self.radio.kill(arg))
                    if act == "kill_vehicle":
                        self.sim.kill_vehicle(arg)
                elif act == "extra_loss":
                    self.radio.extra_loss = float(arg)
                elif act == "link_loss":
                    set_loss = getattr(self.sim, "set_link_loss", None)  # the vehicles in this process only
                    if set_loss is None:
                        act = "link_loss_unsupported"  # vehicle shards (--sim-processes): recorded, not applied
                    else:
                        set_loss(arg[0], arg[1])
                out.record.setdefault("events", []).append([act, arg])
            # the ticks first: the agents compute while the host scores the step (the radio thread waits
            # for this lock, so it sees the step's positions before any of its messages)
            for i, tick in out.ticks.items():
                self._control(tick, i)
            if out.positions_ned is not None:
                self.radio.set_step_positions(step, out.positions_ned)
            out.score()
            # Lockstep barrier: a vehicle whose agent is gone (killed, or landed and exited) gets no more
            # setpoints; exempt it so the others keep their pace (its failsafes still run on sim time).
            for i, v in enumerate(vehicles):
                if i in self.world.dead_agents or (self.world.phase == "done" and not v.armed):
                    self.sim.set_lockstep_exempt(i)
            modes = [t.mode for t in truths]
            causes = [_cause_counts(v) for v in vehicles]
            if self._prev_modes:
                for i, (a, b) in enumerate(zip(self._prev_modes, modes)):
                    if a == "OFFBOARD" and b != "OFFBOARD" and self.world.phase == "mission":
                        rec = {"uav": i, "t": sim_time_s, "step": self.world.step, "mode": b}
                        rec.update(self._failsafe_cause(i, sim_time_s, causes[i]))
                        self.failsafes.append(rec)
            self._prev_modes = modes
            self._prev_causes = causes
            out.record["wall_unix"] = wall_unix  # when the sim reached this boundary (benchmarks)
            self._world_log.write(json.dumps(out.record, separators=(",", ":")) + "\n")
            self._flush_deliveries()
            stage = _stage(self.world.phase, [t.armed for t in truths])
            if self.world.period % self.status_every == 0 or stage != self._stage:
                self._stage = stage
                self._status(out.record, stage)
            # Done when every vehicle is on the ground and disarmed, or has no agent left to land it (a
            # scripted agent failure: its vehicle holds until its failsafes, nobody will land it here).
            if self.world.phase == "done" and (
                self.exit_at_done
                or all((not t.armed) or not t.alive or i in self.world.dead_agents for i, t in enumerate(truths))
            ):
                self.finished.set()

    def _failsafe_cause(self, i: int, sim_time_s: float, counts: tuple[int, ...]) -> dict[str, Any]:
        """Why vehicle i left OFFBOARD: the vehicle counter that moved in this period, and whether the link
        earned it (the agent still sent setpoints, the faulted link delivered none for COM_OF_LOSS_T)."""
        prev = self._prev_causes[i] if i < len(self._prev_causes) else counts
        moved = [name for name, a, b in zip(_CAUSES, prev, counts) if b > a]
        reason = moved[0] if moved else "mode_change"
        sent_s = getattr(self.sim, "setpoint_submitted_s", lambda _i: None)(i)
        limit_s = self.mission.vehicle.com_of_loss_t_s + self.p.dt_s
        earned = reason == "offboard_loss" and sent_s is not None and sim_time_s - sent_s <= limit_s
        return {"reason": reason, "link_earned": bool(earned)}

    def _status(self, rec: dict[str, Any], stage: str) -> None:
        st = {
            "type": "status",
            "t": rec["t"],
            "phase": rec["phase"],
            "stage": stage,
            "step": rec["step"],
            "coverage": rec.get("coverage"),
            "links": rec.get("links"),
            "modes": rec["modes"],
            "alt": [round(a, 1) for a in rec["uav_alt"]],
            "wall": round(time.monotonic() - self.wall_start, 2),
        }
        sys.stdout.write(json.dumps(st) + "\n")
        sys.stdout.flush()

    # ---------------------------------------------------------------- run
    def start(self) -> None:
        from autopilot_sim.server import AutopilotSim

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        try:
            self.sock.bind((self.bind_host, self.ports.host))
        except OSError as exc:
            raise OSError(
                exc.errno, f"radio: cannot bind UDP {self.bind_host}:{self.ports.host}: {exc.strerror}"
            ) from exc
        self.sock.setblocking(False)
        if self.sim_processes:
            from uavlink.flight.host.shards import ShardedSim

            self.sim = ShardedSim(self.sim_config, self.sim_processes)
        else:
            self.sim = AutopilotSim(self.sim_config)
        self.sim.open()
        self.sim.add_period_listener(self._on_period)
        self._radio_thread = threading.Thread(target=self._radio_loop, name="radio", daemon=True)
        self._radio_thread.start()
        self._sim_thread = threading.Thread(target=self.sim.run, name="autopilot-sim", daemon=True)
        self._sim_thread.start()

    def stop(self) -> dict[str, Any]:
        with self.lock:
            for i in range(self.p.num_uavs):
                v = self.sim.vehicles[i] if self.sim is not None and i < len(self.sim.vehicles) else None
                self._control(End(bool(v.armed) if v is not None else None), i)
        time.sleep(0.2)
        self.stop_event.set()
        if self.sim is not None:
            self.sim.stop()
        self._sim_thread.join(5.0)
        self._radio_thread.join(2.0)
        with self.lock:
            self._flush_deliveries()
            self._world_log.close()
            self._deliveries.close()
        if self.sock is not None:
            self.sock.close()
        vehicles = [
            {"counters": v.counters.as_dict(), "mode": v.mode_name, "armed": v.armed, "alive": v.alive}
            for v in self.sim.vehicles
        ]
        res = {
            "world": self.world.summary(),
            "radio": self.radio.counters.as_dict(),
            "radio_guard_expiries": self.radio.guard_expiries,
            "radio_dropped_silent": self.radio.dropped_silent,
            "edges_per_step": self.radio.edges_per_step,
            "sim_stats": self.sim.stats.as_dict(),
            "epoch_unix_s": self.sim.epoch_unix_s,
            "vehicles": vehicles,
            "failsafes": self.failsafes,
            "interrupted": self.interrupted,
            "scripted_kills": sorted(self.world.dead_agents),
            "radio_unknown_source": self.radio.unknown_source,
            "start_xy": self.world.start_xy.tolist(),
            "sim_time_s": self.sim.sim_time_s,
            "wall_s": time.monotonic() - self.wall_start,
            "cpu_s": time.process_time(),
            "sim_error": repr(self.sim.error) if self.sim.error else None,
            "lockstep": self.lockstep,
            "speedup": self.speedup,
            "ended": self.ended,
        }
        (self.out / "host.json").write_text(json.dumps(res))
        return res


def _stage(phase: str, armed: list[bool]) -> str:
    """What the flight is doing, for the launcher's progress: ground, takeoff, mission or landing."""
    if phase == "startup":
        return "takeoff" if any(armed) else "ground"
    return "mission" if phase == "mission" else "landing"


def _args(argv: list[str] | None) -> Any:
    ap = argparse.ArgumentParser(
        prog="python -m uavlink.flight.host", description="the host process of a run: reads the launcher's plan"
    )
    ap.add_argument("--plan", required=True, help="the run's run.json (written by uavlink launch)")
    ap.add_argument(
        "--key-fd",
        type=int,
        default=None,
        help="read the mesh master key from this inherited pipe (the launcher's way; else UAVLINK_MESH_KEY)",
    )
    ap.add_argument(
        "--max-sim-s",
        type=float,
        default=None,
        help="end (exit 5) past this sim time (default: the mission's duration + 180 s)",
    )
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    # The sim thread and the radio thread share the GIL: hand it over within 1 ms (CPython's default 5 ms
    # would let a busy sim tick delay a mesh round by up to that much).
    sys.setswitchinterval(0.001)
    try:
        plan, mission = read_run(a.plan)
    except PlanError as exc:
        print(f"host: {exc}", file=sys.stderr)
        return 2
    hp = plan.host or HostPlan()
    try:
        master = load_host_master(a.key_fd)
    except MissingKey as exc:
        print(f"host: {exc}", file=sys.stderr)
        return 2
    try:
        host = Host(
            mission,
            Path(plan.out),
            plan.lockstep,
            plan.speedup,
            plan.ports,
            master,
            bind_host=hp.bind,
            agents_host=hp.agents_at,
            lockstep_startup_timeout_s=(None if plan.connect_timeout_s is None else plan.connect_timeout_s + 5.0),
            sim_processes=hp.sim_processes,
        )
    except OSError as exc:  # --agents-at does not resolve
        print(f"host: --agents-at {hp.agents_at}: {exc}", file=sys.stderr)
        return 3
    host.exit_at_done = hp.exit_at_done
    try:
        host.start()
    except OSError as exc:
        print(f"host: {exc}", file=sys.stderr)
        return 3
    ports, m = plan.ports, mission.num_uavs
    print(
        f"host: {mission.name}, {m} vehicles ({'lockstep' if plan.lockstep else f'speed-up {plan.speedup:g}'}): "
        f"MAVLink on {hp.bind}:{ports.vehicle_in(0)}..{ports.vehicle_in(m - 1)}, radio on {hp.bind}:{ports.host}, "
        f"agents at {hp.agents_at}:{ports.agent_mesh(0)}..{ports.agent_mesh(m - 1)}",
        file=sys.stderr,
        flush=True,
    )

    def on_usr1(*_: Any) -> None:
        host.interrupted = True

    stop = threading.Event()
    signal.signal(signal.SIGUSR1, on_usr1)
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    # The launcher starts the host with these blocked (see launch.runner.Runner.defer_signals): handled from here on.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1))
    sys.stdout.write(json.dumps({"type": "ready", "pid": os.getpid()}) + "\n")
    sys.stdout.flush()
    max_sim = a.max_sim_s if a.max_sim_s is not None else 180.0 + mission.duration_s
    rc, ended = _run_until_end(host, stop, plan, max_sim, hp.max_wall_s)
    if ended == "signal" and host.finished.is_set():
        ended = "finished"
    host.ended = ended
    res = host.stop()
    sys.stdout.write(json.dumps({"type": "done", "rc": rc, "interrupted": res["interrupted"]}) + "\n")
    sys.stdout.flush()
    return rc


def _run_until_end(
    host: Host, stop: threading.Event, plan: RunPlan, max_sim: float, max_wall_s: float | None
) -> tuple[int, str]:
    """Wait until the flight ends, one way or another: (exit code, host.json "ended")."""
    t0 = time.monotonic()
    watch = None
    if plan.connect_timeout_s is not None or plan.peer_timeout_s is not None:
        from uavlink.flight.protocol.liveness import VehicleWatch

        watch = VehicleWatch(plan.connect_timeout_s or float("inf"), plan.peer_timeout_s or float("inf"), t0)
    while not stop.is_set():
        if host.finished.is_set():
            return 0, "finished"
        stop.wait(0.1)
        if host.interrupted and not any(v.armed for v in host.sim.vehicles):
            return 0, "interrupted_on_ground"  # interrupted before anything armed: no period will come
        if host.sim.error is not None:
            print(f"host: autopilot_sim failed: {host.sim.error!r}", file=sys.stderr)
            return 4, "sim_error"
        if host.sim.sim_time_s > max_sim:
            print(
                f"host: sim time {host.sim.sim_time_s:.1f} s exceeded the limit {max_sim:.1f} s "
                f"(phase {host.world.phase})",
                file=sys.stderr,
            )
            return 5, "sim_time_limit"
        lost = watch.check(time.monotonic(), host.sim.vehicles) if watch is not None else None
        if lost is not None and not host.finished.is_set():
            ended, rc, why = lost
            print(f"host: {why}", file=sys.stderr)
            return rc, ended
        if max_wall_s is not None and time.monotonic() - t0 > max_wall_s:
            print(f"host: wall time limit {max_wall_s} s exceeded (phase {host.world.phase})", file=sys.stderr)
            return 5, "wall_time_limit"
    return 0, "signal"


if __name__ == "__main__":
    sys.exit(main())
