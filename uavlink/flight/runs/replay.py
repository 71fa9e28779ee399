"""``uavlink replay DIR``: re-run every agent decision of a run from its traces.

For each line of DIR/events.jsonl the recorded inputs (own telemetry, sensed
nodes, the neighbour embeddings received in each round) go through the same
decision code as the live agent, with the run's checkpoint; the force and
the setpoint must come out bit for bit. The inputs are cross-checked
against the tlogs (the LOCAL_POSITION_NED the agent used, the
SET_POSITION_TARGET_LOCAL_NED it sent) and the received embeddings against
their senders' own digests.
"""

from __future__ import annotations

import bisect
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.flight.agent.decision import (
    Actor,
    ActorLoadError,
    AgentDecision,
    StepInputs,
    emb_digest,
    f32_b64,
    neighbour_slots,
)
from uavlink.flight.mission.model import MissionError, load_mission, with_actor_profile
from uavlink.flight.runs.summary import read_jsonl
from uavlink.flight.runs.traces import read_tlog, sample_near


class ReplayError(RuntimeError):
    """The run cannot be replayed as asked (e.g. its actor file has changed since it flew)."""


def check_run_dir(out: Path) -> None:
    """Raise ReplayError (one line) unless ``out`` holds what replay reads: the run's mission.toml and a
    non-empty events.jsonl (written when the launch summarises, so a run cut short may lack it)."""
    if not out.is_dir():
        raise ReplayError(f"no such run directory: {out}")
    missing = [n for n in ("mission.toml", "events.jsonl") if not (out / n).is_file()]
    if missing:
        partial = (
            " (its agents' logs/events-*.jsonl are there: the launch ended before it summarised)"
            if list((out / "logs").glob("events-*.jsonl"))
            else ""
        )
        raise ReplayError(
            f"{out} is not a complete run directory: no {' or '.join(missing)}{partial}; "
            f"replay takes the --out DIR of a finished `uavlink launch`"
        )
    if not read_jsonl(out / "events.jsonl"):
        raise ReplayError(f"{out}/events.jsonl holds no agent decision to replay")


def load_run(out: Path, checkpoint: str | None) -> tuple[Any, Actor]:
    """The run's mission and the actor to replay it with; ReplayError unless that actor is the one it flew."""
    check_run_dir(out)
    try:
        mission = load_mission(out / "mission.toml")
    except MissionError as exc:
        raise ReplayError(f"{out}/mission.toml: {exc}") from None
    try:
        actor = Actor(checkpoint or mission.checkpoint_path())
    except ActorLoadError as exc:
        raise ReplayError(f"{exc} (pass the actor the run flew with --checkpoint)") from None
    try:
        mission = with_actor_profile(mission, actor.obs_profile, str(actor.path))
    except MissionError as exc:
        raise ReplayError(f"{out}/mission.toml: {exc}") from None
    run_json = out / "run.json"
    flown = json.loads(run_json.read_text()).get("actor_digest") if run_json.exists() else None
    # A different actor would "mismatch" every decision; say why instead of reporting 0 reproduced.
    if flown is not None and flown != actor.digest:
        raise ReplayError(
            f"{actor.path} (digest {actor.digest}) is not the actor this run flew (digest {flown}, "
            f"recorded in {run_json}); the file has changed since the run. Pass the original "
            f"export with --checkpoint."
        )
    return mission, actor


def setpoint_index(traces: dict[int, Any]) -> dict[int, tuple[list[int], list]]:
    """Per vehicle: its SET_POSITION_TARGET_LOCAL_NED messages sorted by stamp, and the stamps (for bisect)."""
    sp_index: dict[int, tuple[list[int], list]] = {}
    for i, tr in traces.items():
        sps = sorted(tr.setpoints, key=lambda m: int(m.time_boot_ms))
        sp_index[i] = ([int(m.time_boot_ms) for m in sps], sps)
    return sp_index


def replay_decision(e: dict[str, Any], actor: Actor, p: Any, sent: dict, res: dict[str, Any]) -> None:
    """Redo one recorded decision and count it in ``res``; check its received embeddings against the
    digests their senders logged."""
    f32 = np.float32
    i, k = e["uav"], e["step"]
    inp = StepInputs.from_json(e["inputs"])
    dec = AgentDecision(actor, p, i, inp)
    for r, rec in enumerate(e["received"]):
        emb = {int(s): f32_b64(b) for s, b in rec.items()}
        for s, h in emb.items():
            res["neighbour_checked"] += 1
            want = sent.get((s, k))
            if want is None or r >= len(want) or emb_digest(h) != want[r]:
                res["neighbour_mismatches"].append({"uav": i, "step": k, "round": r, "sender": s})
        dec.message()
        dec.receive(*neighbour_slots(emb, i, p.num_uavs, actor))
    d = dec.finish()
    sp = np.zeros(3, f32) if e["stale"] else d.v_sp_ned_m_s
    acc = None if e["stale"] or d.accel_ned_m_s2 is None else d.accel_ned_m_s2.astype(f32)
    want_acc = e.get("accel_ff")
    pos = None if e["stale"] or d.pos_sp_ned_m is None else d.pos_sp_ned_m.astype(f32)
    want_pos = e.get("pos_sp")
    ok = (
        dec.digest == e["obs_digest"]
        and np.array_equal(d.force_n.astype(f32), np.asarray(e["action"], f32))
        and np.array_equal(sp.astype(f32), np.asarray(e["setpoint"], f32))
        and (acc is None) == (want_acc is None)
        and (acc is None or np.array_equal(acc, np.asarray(want_acc, f32)))
        and (pos is None) == (want_pos is None)
        and (pos is None or np.array_equal(pos, np.asarray(want_pos, f32)))
        and [emb_digest(h) for h in d.h_sent] == e["sent_digest"]
    )
    if ok:
        res["reproduced"] += 1
    elif len(res["mismatches"]) < 20:
        res["mismatches"].append({"uav": i, "step": k, "recorded": e["action"], "replayed": d.force_n.tolist()})


def check_tlog(e: dict[str, Any], tr: Any, sp_index: tuple[list[int], list], period_ms: int, res: dict) -> None:
    """Cross-check one decision against its vehicle's tlog: the telemetry it used, the setpoint it sent."""
    f32 = np.float32
    i, k = e["uav"], e["step"]
    m = sample_near(tr.local_position, e["telemetry_ms"], 0)
    res["tlog_inputs_checked"] += 1
    if (
        m is None
        or [f32(v) for v in (m.x, m.y, m.z)] != [f32(v) for v in e["pos_ned"]]
        or [f32(v) for v in (m.vx, m.vy, m.vz)] != [f32(v) for v in e["vel_ned"]]
    ):
        res["tlog_input_mismatches"].append({"uav": i, "step": k, "telemetry_ms": e["telemetry_ms"]})
    res["tlog_setpoints_checked"] += 1
    stamps, sps = sp_index
    t0 = int(e["t_ms"])
    cands = sps[bisect.bisect_left(stamps, t0) : bisect.bisect_left(stamps, t0 + period_ms)]
    acc = [f32(v) for v in e.get("accel_ff", (0.0, 0.0, 0.0))]  # what the setpoint carried (0: none)
    pos = [f32(v) for v in e.get("pos_sp", (0.0, 0.0, 0.0))]
    if not any(
        [f32(c.vx), f32(c.vy), f32(c.vz)] == [f32(v) for v in e["setpoint"]]
        and [f32(c.afx), f32(c.afy), f32(c.afz)] == acc
        and [f32(c.x), f32(c.y), f32(c.z)] == pos
        for c in cands
    ):
        res["tlog_setpoint_mismatches"].append({"uav": i, "step": k})


def replay(out: Path, checkpoint: str | None = None) -> dict[str, Any]:
    out = Path(out)
    mission, actor = load_run(out, checkpoint)
    p = mission.world
    events = [e for e in read_jsonl(out / "events.jsonl") if "step" in e]
    sent = {(e["uav"], e["step"]): e["sent_digest"] for e in events}
    traces = {}
    for i in range(p.num_uavs):
        path = out / f"vehicle-{i}.tlog"
        if path.exists():
            traces[i] = read_tlog(path, 1 + i)
    # A setpoint is stamped with the agent's newest view of vehicle time when it is sent: the period's
    # t_ms in lockstep, up to a period later in real time (telemetry keeps arriving while it decides).
    period_ms = int(round(p.dt_s * 1000))
    sp_index = setpoint_index(traces)
    res = {
        "decisions": len(events),
        "reproduced": 0,
        "mismatches": [],
        "tlog_inputs_checked": 0,
        "tlog_input_mismatches": [],
        "tlog_setpoints_checked": 0,
        "tlog_setpoint_mismatches": [],
        "neighbour_checked": 0,
        "neighbour_mismatches": [],
    }
    for e in events:
        replay_decision(e, actor, p, sent, res)
        tr = traces.get(e["uav"])
        if tr is not None:
            check_tlog(e, tr, sp_index[e["uav"]], period_ms, res)
    res["batching"] = batching_of(out)
    res["ok"] = (
        res["decisions"] > 0
        and res["reproduced"] == res["decisions"]
        and not res["tlog_input_mismatches"]
        and not res["tlog_setpoint_mismatches"]
        and not res["neighbour_mismatches"]
    )
    return res


def register(sub: Any) -> None:
    p = sub.add_parser("replay", help="re-run the agents' decisions from a run's traces and compare")
    p.add_argument("dir", help="the run directory of a finished `uavlink launch --out DIR`")
    p.add_argument(
        "--checkpoint",
        default=None,
        help="the exported actor the run flew (default: the run's mission.toml checkpoint)",
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")

    def run(a: Any) -> int:
        try:
            r = replay(Path(a.dir), a.checkpoint)
        except ReplayError as exc:
            print(f"uavlink replay: {exc}", file=sys.stderr)
            return 2
        except (KeyError, ValueError, TypeError, OSError) as exc:  # a trace cut or edited by hand
            print(f"uavlink replay: {a.dir} has a damaged trace ({type(exc).__name__}: {exc})", file=sys.stderr)
            return 2
        if a.json:
            print(json.dumps(r))
        else:
            print(
                f"replay {a.dir}: {r['reproduced']}/{r['decisions']} decisions reproduced exactly; "
                f"tlog inputs {r['tlog_inputs_checked'] - len(r['tlog_input_mismatches'])}/{r['tlog_inputs_checked']}, "
                f"tlog setpoints {r['tlog_setpoints_checked'] - len(r['tlog_setpoint_mismatches'])}/"
                f"{r['tlog_setpoints_checked']}, neighbour embeddings "
                f"{r['neighbour_checked'] - len(r['neighbour_mismatches'])}/{r['neighbour_checked']} match"
            )
        return 0 if r["ok"] else 1

    p.set_defaults(func=run)


def batching_of(out: Path) -> dict[str, Any]:
    """How the run's agent processes shared their actor calls (their proc-agents-*.json): the rows (agent
    calls) and actor calls in all, so a replay that reproduces every decision alone says how many of
    them were made batched."""
    calls = rows = 0
    sizes: dict[str, int] = {}
    for f in sorted((out / "logs").glob("proc-agents-*.json")):
        try:
            b = json.loads(f.read_text()).get("batching") or {}
        except (OSError, ValueError):
            continue
        calls += int(b.get("calls", 0))
        rows += int(b.get("rows", 0))
        for k, v in (b.get("rows_per_call") or {}).items():
            sizes[k] = sizes.get(k, 0) + int(v)
    return {
        "calls": calls,
        "rows": rows,
        "mean_rows_per_call": rows / calls if calls else 0.0,
        "rows_per_call": dict(sorted(sizes.items(), key=lambda kv: int(kv[0]))),
    }
