"""Benchmarks (never timed tests).

(a) Real time: N vehicles at speed-up 1 with PX4's default stream rates
    (~200 msg/s each, sent over UDP loopback to the client ports, where
    nothing listens), for ``--seconds`` of wall time. By default every
    vehicle is flying: armed and hovering at MIS_TAKEOFF_ALT after a
    NAV_TAKEOFF (handled through the vehicle's MAVLink receiver), so the
    position controller, battery and geofence run every tick;
    ``--on-ground`` leaves them disarmed on the ground. Each count runs in
    a fresh child process, so memory and CPU are that count's alone.
    Reports tick overruns (a 10 ms physics tick processed more than one
    tick late), p99 and max tick lateness, CPU milliseconds per wall
    second per vehicle, resident memory per vehicle, and the 1-minute load
    average before and after the run. "Real time" = overruns < 1 % of
    ticks.
(b) Lockstep: 5 vehicles; a fake in-process client sends one
    SET_POSITION_TARGET_LOCAL_NED per vehicle per control period over UDP
    (from a period listener); reports sim seconds per wall second.

Ports: the real-time runs send to P + i and listen on P + 1000 + i, the
lockstep run sends to P + 2000 + i and listens on P + 3000 + i
(``--port-base P``, default 47000). A taken port is named, with the
option that moves them, and the exit code is 2.

``--processes K`` splits each count over K concurrent processes (vehicle i keeps its ports and id), as
``uavlink launch --sim-processes K`` does, and reports the whole swarm's figures.

Usage: ``autopilot-sim bench [--counts 100,200,254] [--seconds 5] [--processes K] [--json]``
(or ``python -m autopilot_sim.bench ...``).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time

from pymavlink.dialects.v20 import common as mavlink

from .params import SimConfig, shard_ranges
from .server import AutopilotSim

__all__ = ["bench_realtime", "bench_lockstep", "main", "BenchPortError"]

DEFAULT_PORT_BASE = 47000
MAX_COUNT = 1000


class BenchPortError(RuntimeError):
    """A benchmark port is taken (the message names it and the option that moves every port)."""


def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


def _load_1m() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _open(sim: AutopilotSim, port_base: int) -> None:
    try:
        sim.open()
    except OSError as e:
        raise BenchPortError(
            f"{e.strerror or e}; pass --port-base P to move every benchmark port "
            f"(it uses P..P+{3000 + MAX_COUNT - 1}; now P = {port_base})"
        ) from None


def _take_off_all(sim: AutopilotSim) -> None:
    """Arm every vehicle and send NAV_TAKEOFF (MIS_TAKEOFF_ALT), through the vehicles' MAVLink receivers."""
    enc = mavlink.MAVLink(None, 245, 190)
    nan = float("nan")
    for v in sim.vehicles:
        v.handle(enc.command_long_encode(v.sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), 0.0)
        v.handle(
            enc.command_long_encode(v.sysid, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, nan, 0, 0, nan, nan, nan, nan), 0.0
        )
        if not v.armed:
            raise RuntimeError(f"bench: vehicle {v.index} did not arm")
        v.take_output()


def bench_realtime(
    count: int, seconds: float = 5.0, port_base: int = DEFAULT_PORT_BASE, flying: bool = True, first_index: int = 0
) -> dict:
    """One real-time run of ``count`` vehicles in this process (see the module docstring); ``first_index``:
    this process holds vehicles first_index .. first_index + count - 1 of a larger swarm."""
    cfg = SimConfig(count=count, first_index=first_index, listen_base_port=port_base + 1000, remote_base_port=port_base)
    load0 = _load_1m()
    rss0 = _rss_bytes()
    sim = AutopilotSim(cfg)
    _open(sim, port_base)
    if flying:
        _take_off_all(sim)
    cpu0, w0 = time.process_time(), time.monotonic()
    sim.start()
    time.sleep(seconds)
    sim.stop()
    cpu1, w1 = time.process_time(), time.monotonic()
    rss1 = _rss_bytes()
    if sim.error is not None:
        raise RuntimeError(f"bench: the sim loop failed: {sim.error!r}")
    st = sim.stats
    tx = sum(v.counters.tx_messages for v in sim.vehicles)
    airborne = sum(1 for v in sim.vehicles if v.armed and not v.state.on_ground)
    return {
        "vehicles": count,
        "flying": airborne,
        "wall_s": round(w1 - w0, 3),
        "sim_s": round(sim.sim_time_s, 3),
        "ticks": st.ticks,
        "overruns": st.overruns,
        "overrun_pct": round(100.0 * st.overruns / max(1, st.ticks), 2),
        "p99_lateness_ms": round(st.percentile_lateness_s(0.99) * 1e3, 2),
        "max_lateness_ms": round(st.max_lateness_s * 1e3, 2),
        "cpu_s_per_wall_s": round((cpu1 - cpu0) / (w1 - w0), 3),
        "cpu_ms_per_vehicle_per_s": round((cpu1 - cpu0) / (w1 - w0) / count * 1e3, 3),
        "rss_kib_per_vehicle": round((rss1 - rss0) / 1024 / count, 1),
        "msgs_per_s": round(tx / (w1 - w0)),
        "load_1m_before": load0,
        "load_1m_after": _load_1m(),
        "real_time": st.overruns < 0.01 * max(1, st.ticks),
    }


def bench_lockstep(count: int = 5, sim_seconds: float = 30.0, port_base: int = DEFAULT_PORT_BASE) -> dict:
    cfg = SimConfig(
        count=count,
        lockstep=True,
        listen_base_port=port_base + 3000,
        remote_base_port=port_base + 2000,
        lockstep_guard_s=2.0,
        epoch_unix_s=1.7e9,
    )
    sim = AutopilotSim(cfg)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    encs = [mavlink.MAVLink(None, 245, 190) for _ in range(count)]
    frames: list[bytes] = []
    for i, e in enumerate(encs):
        frames.append(
            e.set_position_target_local_ned_encode(0, i + 1, 1, 1, 0x9C7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0).pack(e)
        )

    def send_setpoints() -> None:
        for i in range(count):
            tx.sendto(frames[i], (cfg.bind_host, cfg.listen_base_port + i))

    def listener(t, _vehicles) -> None:
        if t < sim_seconds:
            send_setpoints()
        else:
            sim.request_stop()

    sim.add_period_listener(listener)
    _open(sim, port_base)
    sim.start()
    w0 = time.monotonic()
    send_setpoints()
    sim.wait_sim_time(sim_seconds, timeout_s=600)
    w1 = time.monotonic()
    sim.stop()
    tx.close()
    return {
        "vehicles": count,
        "sim_s": round(sim.sim_time_s, 3),
        "wall_s": round(w1 - w0, 3),
        "sim_s_per_wall_s": round(sim.sim_time_s / (w1 - w0), 2),
        "guard_expiries": sim.stats.lockstep_guard_expiries,
    }


def _child_cmd(count: int, seconds: float, port_base: int, flying: bool, first: int = 0) -> list[str]:
    return [
        sys.executable,
        "-m",
        "autopilot_sim.bench",
        "--one",
        str(count),
        "--first",
        str(first),
        "--seconds",
        str(seconds),
        "--port-base",
        str(port_base),
    ] + ([] if flying else ["--on-ground"])


def _child_result(count: int, returncode: int, stdout: str, stderr: str) -> dict:
    if returncode == 2:
        raise BenchPortError(stderr.strip().splitlines()[-1] if stderr.strip() else "port taken")
    if returncode != 0:
        raise RuntimeError(f"bench child for {count} vehicles failed (exit {returncode}):\n{stderr[-2000:]}")
    return json.loads(stdout)


def _run_child(count: int, seconds: float, port_base: int, flying: bool) -> dict:
    r = subprocess.run(
        _child_cmd(count, seconds, port_base, flying), capture_output=True, text=True, timeout=120 + 4 * seconds
    )
    return _child_result(count, r.returncode, r.stdout, r.stderr)


def _run_sharded(count: int, processes: int, seconds: float, port_base: int, flying: bool) -> dict:
    """``count`` vehicles split over ``processes`` concurrent processes, as ``uavlink launch
    --sim-processes`` splits them; the figures are the whole swarm's (overruns over every process' ticks,
    the worst p99, the summed CPU)."""
    ranges = [(a, end - a) for a, end in shard_ranges(count, processes)]
    procs = [
        subprocess.Popen(
            _child_cmd(n, seconds, port_base, flying, a), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for a, n in ranges
    ]
    parts = []
    for (_, n), pr in zip(ranges, procs):
        out, err = pr.communicate(timeout=120 + 4 * seconds)
        parts.append(_child_result(n, pr.returncode, out, err))
    ticks, over = sum(r["ticks"] for r in parts), sum(r["overruns"] for r in parts)
    cpu = sum(r["cpu_s_per_wall_s"] for r in parts)
    return {
        "vehicles": count,
        "processes": len(parts),
        "flying": sum(r["flying"] for r in parts),
        "wall_s": max(r["wall_s"] for r in parts),
        "sim_s": min(r["sim_s"] for r in parts),
        "ticks": ticks,
        "overruns": over,
        "overrun_pct": round(100.0 * over / max(1, ticks), 2),
        "p99_lateness_ms": max(r["p99_lateness_ms"] for r in parts),
        "max_lateness_ms": max(r["max_lateness_ms"] for r in parts),
        "cpu_s_per_wall_s": round(cpu, 3),
        "cpu_ms_per_vehicle_per_s": round(cpu / count * 1e3, 3),
        "rss_kib_per_vehicle": round(sum(r["rss_kib_per_vehicle"] * r["vehicles"] for r in parts) / count, 1),
        "msgs_per_s": sum(r["msgs_per_s"] for r in parts),
        "load_1m_before": parts[0]["load_1m_before"],
        "load_1m_after": _load_1m(),
        "real_time": over < 0.01 * max(1, ticks),
        "per_process": parts,
    }


def _table(rt: list[dict]) -> str:
    rows = [
        "| vehicles | physics ticks overrun | p99 tick lateness | CPU per vehicle | memory per vehicle "
        "| load (1 min) | real time? |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rt:
        procs = r.get("processes", 1)
        what = f"{r['vehicles']}" + (f" in {procs} processes" if procs > 1 else "")
        rows.append(
            f"| {what} | {r['overrun_pct']:g} % | {r['p99_lateness_ms']:g} ms "
            f"| {r['cpu_ms_per_vehicle_per_s']:.2f} ms/s | {r['rss_kib_per_vehicle']:g} KiB "
            f"| {r['load_1m_before']} -> {r['load_1m_after']} | {'yes' if r['real_time'] else 'no'} |"
        )
    return "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="autopilot-sim bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--counts", default="50,100,200,254", help="vehicle counts to try (comma separated)")
    p.add_argument("--seconds", type=float, default=5.0, help="wall seconds per real-time run")
    p.add_argument("--lockstep-sim-seconds", type=float, default=30.0)
    p.add_argument(
        "--on-ground",
        action="store_true",
        help="leave the vehicles disarmed on the ground (default: all armed and hovering)",
    )
    p.add_argument(
        "--port-base",
        type=int,
        default=DEFAULT_PORT_BASE,
        help=f"benchmark ports P..P+{3000 + MAX_COUNT - 1} (default {DEFAULT_PORT_BASE})",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument(
        "--processes",
        type=int,
        default=1,
        help="split each count over this many processes (as `uavlink launch --sim-processes` does)",
    )
    p.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # child: one count, JSON out
    p.add_argument("--first", type=int, default=0, help=argparse.SUPPRESS)  # child: its first vehicle index
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    if not 1024 <= a.port_base <= 65535 - 3000 - MAX_COUNT:
        p.error(f"--port-base must be in 1024..{65535 - 3000 - MAX_COUNT}, got {a.port_base}")
    if not (a.seconds > 0):
        p.error("--seconds must be > 0")
    if not 1 <= a.processes <= 64:
        p.error(f"--processes must be in 1..64, got {a.processes}")
    try:
        if a.one is not None:
            print(
                json.dumps(bench_realtime(a.one, a.seconds, a.port_base, flying=not a.on_ground, first_index=a.first))
            )
            return 0
        try:
            counts = [int(x) for x in a.counts.split(",") if x.strip()]
        except ValueError:
            p.error(f"--counts must be comma-separated integers, got {a.counts!r}")
        if not counts or min(counts) < 1 or max(counts) > MAX_COUNT:
            p.error(f"--counts needs integers in 1..{MAX_COUNT}")
        out = {
            "cpu_count": os.cpu_count(),
            "load_1m_start": _load_1m(),
            "flying": not a.on_ground,
            "seconds": a.seconds,
            "processes": a.processes,
        }
        rt = []
        for n in counts:
            r = (
                _run_child(n, a.seconds, a.port_base, not a.on_ground)
                if a.processes == 1
                else _run_sharded(n, a.processes, a.seconds, a.port_base, not a.on_ground)
            )
            rt.append(r)
            if not a.json:
                print(json.dumps(r), file=sys.stderr)
        ls = bench_lockstep(5, a.lockstep_sim_seconds, a.port_base)
    except BenchPortError as e:
        print(f"autopilot-sim bench: {e}", file=sys.stderr)
        return 2
    ok = [r["vehicles"] for r in rt if r["real_time"]]
    out.update(
        {
            "realtime": rt,
            "max_real_time_vehicles_tried": max(ok) if ok else 0,
            "lockstep": ls,
            "load_1m_end": _load_1m(),
        }
    )
    if a.json:
        print(json.dumps(out))
    else:
        print(_table(rt))
        print(
            f"largest real-time count tried: {out['max_real_time_vehicles_tried']}; "
            f"lockstep 5 vehicles: {ls['sim_s_per_wall_s']} sim s per wall s; "
            f"load average {out['load_1m_start']} -> {out['load_1m_end']} on {out['cpu_count']} cores"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
