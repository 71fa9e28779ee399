"""Build a run's summary.json and summary.png from its trace files (design.md#run-output)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.flight.mission.model import Mission
from uavlink.world.channel import adjacency, link_snr_db
from uavlink.world.frames import env_to_ned
from uavlink.world.rng import scenario_key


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
                pass  # a line cut by a crash
    return out


def merge_events(out: Path) -> list[dict[str, Any]]:
    """logs/events-<i>.jsonl -> events.jsonl, ordered by (step, uav). Without the per-agent files (merged
    and dropped before), events.jsonl is read as it is."""
    parts = sorted((out / "logs").glob("events-*.jsonl"))
    if not parts and (out / "events.jsonl").is_file():
        return read_jsonl(out / "events.jsonl")
    recs = []
    for p in parts:
        recs += read_jsonl(p)
    recs.sort(key=lambda r: (r.get("step", 1 << 30), r["uav"], r.get("t", 0)))
    with open(out / "events.jsonl", "w") as f:
        for r in recs:
            f.write(json.dumps(r, separators=(",", ":")) + "\n")
    return recs


def drop_event_parts(out: Path) -> None:
    """Remove logs/events-<i>.jsonl once events.jsonl holds them all (a summarised run keeps one copy). The
    agents side of a split launch keeps its parts: ``uavlink merge`` merges them with the vehicle side."""
    if (out / "events.jsonl").is_file():
        for p in (out / "logs").glob("events-*.jsonl"):
            p.unlink()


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
    # design.md#observation-and-messages: the payload size (h, plus 8 bytes of position for an actor that sends it) per delivered message
    msg_bytes = 4 * actor.payload_dim if actor is not None else p.bytes_per_message
    s: dict[str, Any] = {
        "mission": mission.name,
        "seed": mission.seed,
        "num_uavs": p.num_uavs,
        "num_nodes": p.num_nodes,
        "comm": p.comm,
        "obs": p.obs,
        "obs_profile": p.obs_profile,
        "checkpoint": str(mission.checkpoint_path()),
        "mode": "lockstep" if host.get("lockstep") else f"speedup {host.get('speedup')}",
        "steps": steps,
        "coverage_mean": float(np.mean(cov)) if cov else 0.0,
        "coverage_per_step": cov,
        "overlap_rate": world.get("overlap_rate", 0.0),
        "mesh": {
            "sent": radio.get("sent", 0),
            "delivered": delivered,
            "dropped_snr": radio.get("dropped_snr", 0),
            "dropped_loss": radio.get("dropped_loss", 0),
            "late": late,
            "rejected": rejected,
            "mean_degree": float(np.mean(deg)) if deg else 0.0,
            "bytes_per_step": msg_bytes * delivered / mission_steps,
        },
        "setpoints_sent": sum(a["setpoints_sent"] for a in agents),
        "setpoints_policy": len([e for e in events if "step" in e]),
        "setpoints_accepted_by_vehicles": sum(v["counters"]["setpoints_accepted"] for v in host.get("vehicles", [])),
        "failsafes": host.get("failsafes", []),
        "failsafes_not_from_link": sum(1 for f in host.get("failsafes", []) if not f.get("link_earned", False)),
        "offboard_losses": sum(v["counters"]["offboard_losses"] for v in host.get("vehicles", [])),
        "agents": [
            {
                "uav": a["uav"],
                "finished": a["finished"],
                "killed": a["killed"],
                "error": a["error"],
                "latency_ms": a.get("latency_ms", {}),
            }
            for a in agents
        ],
        "link": link_summary(mission, host.get("vehicles", []), agents),
        "sim_time_s": host.get("sim_time_s"),
        "wall_s": host.get("wall_s"),
        "lockstep_guard_expiries": host.get("sim_stats", {}).get("lockstep_guard_expiries"),
        "radio_guard_expiries": host.get("radio_guard_expiries"),
        "interrupted": bool(interrupted or host.get("interrupted", False)),
    }
    if actor is not None and steps:
        from uavlink.flight.runs.reference import reference_rollout

        ref = reference_rollout(actor, p, mission.seed, steps)
        s["env_reference"] = {
            "coverage_mean": ref["coverage_mean"],
            "coverage_per_step": ref["coverage_per_step"],
            "overlap_rate": ref["overlap_rate"],
        }
        s["coverage_minus_env"] = s["coverage_mean"] - ref["coverage_mean"]
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    return s


LINK_FATES = ("datagrams", "dropped", "delayed", "duplicated", "reordered")


def link_summary(mission: Mission, vehicles: list[dict[str, Any]], agents: list[dict[str, Any]]) -> dict[str, Any]:
    """What the MAVLink link faults did: the settings, per vehicle and direction the datagrams the fault model
    dropped, delayed, duplicated and reordered (the vehicles' counters), their totals, and per agent what its
    telemetry saw (sequence gaps, late and repeated samples, the age of the samples it acted on)."""
    faults = mission.link.faults(mission.seed)
    per = []
    total = {d: dict.fromkeys(LINK_FATES, 0) for d in ("up", "down")}
    for i, v in enumerate(vehicles):
        c = v.get("counters", {})
        row: dict[str, Any] = {"uav": i}
        for d in ("up", "down"):
            row[d] = {f: int(c.get(f"link_{d}_{f}", 0)) for f in LINK_FATES}
            for f in LINK_FATES:
                total[d][f] += row[d][f]
        per.append(row)
    return {
        "active": faults.active,
        "faults": dataclasses.asdict(faults),
        "total": total,
        "per_vehicle": per,
        "agents": [
            {
                "uav": a["uav"],
                "telemetry": a.get("link", {}),
                "telemetry_age_ms": a.get("telemetry_age_ms", {}),
                "stale_steps": a.get("stale_steps", 0),
            }
            for a in agents
        ],
    }


def plot_summary(out: Path, mission: Mission) -> Path | None:
    """Write summary.png (see ``summary_figure``); None when the run has no mission step."""
    fig = summary_figure(out, mission)
    if fig is None:
        return None
    path = out / "summary.png"
    fig.savefig(path, dpi=100, bbox_inches="tight")
    return path


def summary_figure(out: Path, mission: Mission) -> Any:
    """The map at the last mission step (trajectories, coverage discs, links, as the paper's Fig. 3)
    beside coverage over time, the flight against the env reference on the same scenario and seed (both
    series from summary.json), with the failsafes and the mission's scripted events marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    recs = [r for r in read_jsonl(out / "world.jsonl") if r.get("step", -1) >= 0 and "coverage" in r]
    if not recs:
        return None
    last = recs[-1]
    summ = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    flight = list(summ.get("coverage_per_step") or [r["coverage"] for r in recs[1:]])
    env_ref = summ.get("env_reference", {})
    mean = float(np.mean(flight)) if flight else float(last["coverage"])

    fig = Figure(figsize=(13.0, 6.2))
    FigureCanvasAgg(fig)
    ax, axc = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.05]})
    _plot_last_map(ax, recs, mission)
    dt = mission.world.dt_s
    ref = _plot_coverage_series(axc, flight, mean, env_ref, dt)
    _mark_failsafes_and_events(axc, summ.get("failsafes", []), mission, dt)
    axc.set_xlim(0, max(len(flight), len(ref), 1) * dt)
    axc.set_ylim(-0.02, 1.02)
    axc.set_xlabel("mission time (s)")
    axc.set_ylabel("coverage (fraction of nodes within r_cov)")
    axc.set_title("coverage over time", fontsize=10)
    axc.grid(alpha=0.3)
    axc.legend(loc="lower right", fontsize=8)
    title = f"{mission.name}: MAVLink flight, {len(flight)} steps ({len(flight) * dt:g} s), mean coverage {mean:.3f}"
    if "coverage_mean" in env_ref:
        title += f" (env reference {env_ref['coverage_mean']:.3f})"
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def _plot_last_map(ax: Any, recs: list[dict[str, Any]], mission: Mission) -> None:
    """The map at the last scored step: trajectories so far, coverage discs and the links of that step."""
    from uavlink.env.render import plot_snapshot

    p = mission.world
    last = recs[-1]
    uav = np.asarray(last["uav_xy"], np.float64)
    ned = env_to_ned(uav, np.asarray(last["uav_alt"], np.float64), p.area_m)
    key = np.asarray([scenario_key(mission.seed, 0)], np.int64)
    snr = link_snr_db(ned[None], key, np.asarray([last["step"]], np.int64), p.channel)[0]
    adj = adjacency(snr, p.channel, p.comm)
    trails = np.asarray([r["uav_xy"] for r in recs], np.float64)
    plot_snapshot(
        ax,
        uav,
        np.asarray(last["node_xy"]),
        np.asarray(last["covered"], bool),
        snr,
        adj,
        p,
        trails=trails,
        title=f"map at the last step ({last['step']}): coverage {last['coverage']:.2f}",
    )


def _plot_coverage_series(axc: Any, flight: list, mean: float, env_ref: dict[str, Any], dt: float) -> list:
    """Coverage per step of the flight and of the env reference; returns the reference series."""
    if flight:
        axc.plot(
            (np.arange(len(flight)) + 1) * dt,
            flight,
            color="tab:blue",
            linewidth=1.4,
            label=f"MAVLink flight (mean {mean:.3f})",
        )
    ref = env_ref.get("coverage_per_step") or []
    if ref:
        axc.plot(
            (np.arange(len(ref)) + 1) * dt,
            ref,
            color="tab:orange",
            linewidth=1.2,
            linestyle="--",
            label=f"env reference, same scenario and seed (mean {env_ref.get('coverage_mean', np.mean(ref)):.3f})",
        )
    return ref


def _mark_failsafes_and_events(axc: Any, failsafes: list[dict[str, Any]], mission: Mission, dt: float) -> None:
    """Vertical marks with labels: the failsafes the run logged (red), then the scripted events (grey)."""
    for k, f in enumerate(failsafes):
        t = float(f.get("step", 0)) * dt
        axc.axvline(t, color="tab:red", linewidth=1.0, alpha=0.8, label="failsafe" if k == 0 else None)
        axc.annotate(
            f"UAV {f.get('uav')} -> {str(f.get('mode', '')).replace('AUTO.', '')}",
            (t, 1.0),
            xytext=(3, -12 - 11 * k),
            textcoords="offset points",
            fontsize=7,
            color="tab:red",
        )
    n_fail = len(failsafes)
    for k, ev in enumerate(mission.events):
        t = ev.step(dt) * dt
        what = (
            ev.action + (f" uav {ev.uav}" if ev.uav is not None else "") + (f" p={ev.p:g}" if ev.p is not None else "")
        )
        axc.axvline(t, color="gray", linewidth=1.0, linestyle=":", label="mission event" if k == 0 else None)
        axc.annotate(
            what, (t, 1.0), xytext=(3, -12 - 11 * (n_fail + k)), textcoords="offset points", fontsize=7, color="dimgray"
        )
