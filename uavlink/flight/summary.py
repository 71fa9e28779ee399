"""Build a run's summary.json and summary.png from its trace files (SPEC section 7)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.world.channel import adjacency, link_snr_db
from uavlink.world.frames import env_to_ned
from uavlink.world.rng import scenario_key

from .mission import Mission


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                out.append(json.loads(line))
            except ValueError:
                pass   # a line cut by a crash
    return out


def merge_events(out: Path) -> list[dict[str, Any]]:
    """logs/events-<i>.jsonl -> events.jsonl, ordered by (step, uav)."""
    recs = []
    for p in sorted((out / "logs").glob("events-*.jsonl")):
        recs += read_jsonl(p)
    recs.sort(key=lambda r: (r.get("step", 1 << 30), r["uav"], r.get("t", 0)))
    with open(out / "events.jsonl", "w") as f:
        for r in recs:
            f.write(json.dumps(r, separators=(",", ":")) + "\n")
    return recs


def build_summary(out: Path, mission: Mission, actor: Any = None, interrupted: bool = False) -> dict[str, Any]:
    host = json.loads((out / "host.json").read_text()) if (out / "host.json").exists() else {}
    events = merge_events(out)
    p = mission.world
    world = host.get("world", {})
    cov = world.get("coverage_per_step", [])
    steps = len(cov)
    radio = host.get("radio", {})
    agents = [json.loads(q.read_text()) for q in sorted((out / "logs").glob("agent-*.json"))]
    late = radio.get("late", 0) + sum(a["mesh"]["late"] for a in agents)
    rejected = radio.get("rejected", 0) + sum(a["mesh"]["rejected"] for a in agents)
    edges = host.get("edges_per_step", {})
    deg = [edges.get(str(k), 0) / p.num_uavs for k in range(steps)] if steps else []
    delivered = radio.get("delivered", 0)
    mission_steps = max(world.get("steps", 0), 1)
    # SPEC 3: the payload size (h, plus 8 bytes of position for an actor that sends it) per delivered message
    msg_bytes = 4 * actor.payload_dim if actor is not None else p.bytes_per_message
    s: dict[str, Any] = {
        "mission": mission.name, "seed": mission.seed, "num_uavs": p.num_uavs, "num_nodes": p.num_nodes,
        "comm": p.comm, "obs": p.obs, "checkpoint": str(mission.checkpoint_path()),
        "mode": "lockstep" if host.get("lockstep") else f"speedup {host.get('speedup')}",
        "steps": steps, "coverage_mean": float(np.mean(cov)) if cov else 0.0, "coverage_per_step": cov,
        "overlap_rate": world.get("overlap_rate", 0.0),
        "mesh": {"sent": radio.get("sent", 0), "delivered": delivered, "dropped_snr": radio.get("dropped_snr", 0),
                 "dropped_loss": radio.get("dropped_loss", 0), "late": late, "rejected": rejected,
                 "mean_degree": float(np.mean(deg)) if deg else 0.0,
                 "bytes_per_step": msg_bytes * delivered / mission_steps},
        "setpoints_sent": sum(a["setpoints_sent"] for a in agents),
        "setpoints_policy": len([e for e in events if "step" in e]),
        "setpoints_accepted_by_vehicles": sum(v["counters"]["setpoints_accepted"] for v in host.get("vehicles", [])),
        "failsafes": host.get("failsafes", []),
        "offboard_losses": sum(v["counters"]["offboard_losses"] for v in host.get("vehicles", [])),
        "agents": [{"uav": a["uav"], "finished": a["finished"], "killed": a["killed"], "error": a["error"],
                    "latency_ms": a.get("latency_ms", {})} for a in agents],
        "sim_time_s": host.get("sim_time_s"), "wall_s": host.get("wall_s"),
        "lockstep_guard_expiries": host.get("sim_stats", {}).get("lockstep_guard_expiries"),
        "radio_guard_expiries": host.get("radio_guard_expiries"),
        "interrupted": bool(interrupted or host.get("interrupted", False)),
    }
    if actor is not None and steps:
        from .reference import reference_rollout

        ref = reference_rollout(actor, p, mission.seed, steps)
        s["env_reference"] = {"coverage_mean": ref["coverage_mean"], "coverage_per_step": ref["coverage_per_step"],
                              "overlap_rate": ref["overlap_rate"]}
        s["coverage_minus_env"] = s["coverage_mean"] - ref["coverage_mean"]
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    return s


def plot_summary(out: Path, mission: Mission) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavlink.env.render import plot_snapshot

    recs = [r for r in read_jsonl(out / "world.jsonl") if r.get("step", -1) >= 0 and "coverage" in r]
    if not recs:
        return None
    p = mission.world
    last = recs[-1]
    uav = np.asarray(last["uav_xy"], np.float64)
    ned = env_to_ned(uav, np.asarray(last["uav_alt"], np.float64), p.area_m)
    key = np.asarray([scenario_key(mission.seed, 0)], np.int64)
    snr = link_snr_db(ned[None], key, np.asarray([last["step"]], np.int64), p.channel)[0]
    adj = adjacency(snr, p.channel, p.comm)
    trails = np.asarray([r["uav_xy"] for r in recs], np.float64)
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    cov = float(np.mean([r["coverage"] for r in recs[1:]])) if len(recs) > 1 else last["coverage"]
    plot_snapshot(ax, uav, np.asarray(last["node_xy"]), np.asarray(last["covered"], bool), snr, adj, p,
                  trails=trails, title=f"{mission.name}: MAVLink flight, step {last['step']}, coverage {cov:.2f}")
    path = out / "summary.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
