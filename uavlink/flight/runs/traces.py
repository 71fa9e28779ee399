"""Reading a run's traces back (tlogs through pymavlink, JSON lines), for replay and the trace tests.

Everything here recomputes from the files: it never asks the processes
that wrote them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.flight.agent.link import AGENT_SYSID, LEGACY_AGENT_SYSIDS, px4_mode_name
from uavlink.flight.runs.summary import read_jsonl


@dataclass
class VehicleTrace:
    sysid: int
    local_position: dict[int, Any]  # time_boot_ms -> LOCAL_POSITION_NED (from the vehicle)
    setpoints: list[Any]  # SET_POSITION_TARGET_LOCAL_NED (from the agent), in order
    heartbeats: list[tuple[float, str, bool]]  # (tlog time s, mode, armed) from the vehicle
    from_vehicle: int
    from_agent: int
    types: dict[str, int]


def read_tlog(path: Path, sysid: int) -> VehicleTrace:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common", notimestamps=False)
    lp: dict[int, Any] = {}
    sps: list[Any] = []
    hbs: list[tuple[float, str, bool]] = []
    nv = na = 0
    types: dict[str, int] = {}
    while True:
        m = conn.recv_msg()
        if m is None:
            break
        t = m.get_type()
        if t == "BAD_DATA":
            continue
        types[t] = types.get(t, 0) + 1
        src = m.get_srcSystem()
        if src == sysid:
            nv += 1
            if t == "LOCAL_POSITION_NED":
                lp.setdefault(int(m.time_boot_ms), m)
            elif t == "HEARTBEAT":
                hbs.append((float(m._timestamp), px4_mode_name(m.custom_mode), bool(m.base_mode & 128)))
        elif src == AGENT_SYSID or src in LEGACY_AGENT_SYSIDS:
            na += 1
            if t == "SET_POSITION_TARGET_LOCAL_NED":
                sps.append(m)
    conn.close()
    return VehicleTrace(sysid, lp, sps, hbs, nv, na, types)


def read_run(out: Path) -> dict[str, Any]:
    host = json.loads((out / "host.json").read_text())
    return {
        "host": host,
        "world": read_jsonl(out / "world.jsonl"),
        "events": read_jsonl(out / "events.jsonl"),
        "deliveries": read_jsonl(out / "deliveries.jsonl"),
        "summary": json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {},
    }


def step_times_ms(world: list[dict[str, Any]]) -> dict[int, int]:
    """Mission step -> sim time [ms] of its period boundary."""
    return {r["step"]: int(round(r["t"] * 1000)) for r in world if r.get("step", -1) >= 0}


def sample_near(lp: dict[int, Any], t_ms: int, tol_ms: int = 1) -> Any:
    for dt in range(0, tol_ms + 1):
        for t in (t_ms - dt, t_ms + dt):
            if t in lp:
                return lp[t]
    return None


def positions_from_tlogs(traces: list[VehicleTrace], t_ms: int) -> np.ndarray | None:
    """[M, 3] NED positions at ``t_ms`` from each vehicle's own LOCAL_POSITION_NED."""
    rows = []
    for tr in traces:
        m = sample_near(tr.local_position, t_ms)
        if m is None:
            return None
        rows.append((m.x, m.y, m.z))
    return np.asarray(rows, np.float64)


RUN_FILES = ("summary.json", "host.json", "events.jsonl", "world.jsonl", "deliveries.jsonl")


def existing_run(out: Path) -> str | None:
    """The non-empty trace file that shows ``out`` already holds a flight, or None. A launch that
    never flew (a port clash, say) leaves only run.json and logs/, and may be retried in place."""
    if not out.is_dir():
        return None
    for f in [out / n for n in RUN_FILES] + sorted(out.glob("vehicle-*.tlog")):
        if f.is_file() and f.stat().st_size > 0:
            return f.name
    return None
