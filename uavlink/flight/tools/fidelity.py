"""``uavlink fidelity [MISSION]``: how closely a MAVLink flight follows the env, per vehicle profile.

For each flight seed, each vehicle profile (``ideal``, ``px4``, ``ardupilot``) and each setpoint rule (``rebase``,
``reference``, ``trajectory``; ``--profiles`` and ``--rules`` pick fewer) the mission's actor flies in lockstep (``uavlink launch --lockstep``, a run directory
each under ``--out``), and the flight is compared with the env reference of the same actor, scenario
and seed (:func:`uavlink.flight.runs.reference.reference_rollout`, the paper's point mass):

* coverage: the flight's mean coverage, the env's, and their difference (flight - env);
* position RMS: the distance between the env's and the flown (true) UAV positions at every mission
  step, root mean square over the steps and UAVs;
* prediction RMS: from the flown (true) state at each step, the env's point mass flies the forces the
  agents decided for the next second; the distance between where it ends and where the vehicles
  went, root mean square. Unlike the position RMS it does not count the policy's own divergence (a
  centimetre that flips a later decision parts the trajectories for good), only how far the vehicle
  strays from what the env would do with the same commands;
* velocity response: the 90 % rise time and the overshoot of each profile's response to a velocity
  step of 1 and 5 m/s, flown through MAVLink with no socket (:mod:`.step_response`).

Output: a table on stdout, or one JSON object with ``--json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

PROFILES = ("ideal", "px4", "ardupilot")
PREDICTION_HORIZON_S = 1.0
"""How far ahead the prediction RMS lets the env's point mass fly the decided forces from the flown state."""
RULES = ("rebase", "reference", "trajectory")
STEPS_M_S = (1.0, 5.0)


class FidelityError(RuntimeError):
    """A flight of the comparison failed (its launch's stderr tail says why)."""


def flight_positions(run_dir: Path, steps: int) -> np.ndarray:
    """[steps, M, 2] true env-frame UAV positions at the mission steps 0 .. steps-1 (world.jsonl)."""
    return flight_states(run_dir, steps)[0]


def flight_states(run_dir: Path, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """([steps, M, 2] true positions, [steps, M, 2] true velocities) at the mission steps (world.jsonl)."""
    rows = {}
    for line in (run_dir / "world.jsonl").read_text().splitlines():
        r = json.loads(line)
        k = r.get("step", -1)
        if r.get("phase") == "mission" and 0 <= k < steps and k not in rows:
            rows[k] = r
    missing = [k for k in range(steps) if k not in rows]
    if missing:
        raise FidelityError(f"{run_dir}/world.jsonl has no mission row for step(s) {missing[:5]}")
    pos = np.asarray([rows[k]["uav_xy"] for k in range(steps)], np.float64)
    # a row without velocities (an older trace) reads as at rest
    vel = np.asarray([rows[k].get("uav_vel") or np.zeros_like(pos[k]) for k in range(steps)], np.float64)
    return pos, vel


def flight_forces(run_dir: Path, steps: int, num_uavs: int) -> np.ndarray:
    """[steps, M, 2] the force each agent decided at each mission step (events.jsonl; NaN where none)."""
    out = np.full((steps, num_uavs, 2), np.nan)
    for line in (run_dir / "events.jsonl").read_text().splitlines():
        r = json.loads(line)
        k, i, a = r.get("step"), r.get("uav"), r.get("action")
        if a is not None and isinstance(k, int) and isinstance(i, int) and 0 <= k < steps and 0 <= i < num_uavs:
            out[k, i] = a
    return out


def prediction_rms_m(pos: np.ndarray, vel: np.ndarray, force: np.ndarray, world: Any, horizon: int) -> float:
    """RMS over the steps k and UAVs of |point mass after ``horizon`` steps from the flown state at k with
    the decided forces k .. k+horizon-1  -  the flown position at k+horizon| (windows with a missing
    force are left out; NaN when none is whole)."""
    from uavlink.world.dynamics import uav_step

    steps = pos.shape[0]
    ks = [k for k in range(steps - horizon) if np.isfinite(force[k : k + horizon]).all()]
    if not ks:
        return float("nan")
    p, v = pos[ks], vel[ks]  # every window at once: [K, M, 2]
    for j in range(horizon):
        p, v = uav_step(p, v, force[[k + j for k in ks]], world)
    return position_rms_m(p, pos[[k + horizon for k in ks]])


def position_rms_m(flown: np.ndarray, env: np.ndarray) -> float:
    """RMS of the per-step, per-UAV distance between two [steps, M, 2] trajectories."""
    d = flown - env
    return float(math.sqrt(np.mean(np.sum(d * d, axis=-1))))


def variant(mission: Any, profile: str, rule: str, seed: int) -> Any:
    """The mission with one profile, rule and seed (its checkpoint made absolute, so it loads from anywhere)."""
    return mission.replace(
        seed=seed,
        checkpoint=str(mission.checkpoint_path()),
        vehicle=dataclasses.replace(mission.vehicle, vehicle_profile=profile),
        agent=dataclasses.replace(mission.agent, setpoint_rule=rule),
        source="",
    )


def fly(m: Any, run_dir: Path, duration_s: float | None, port_base: int | None) -> dict[str, Any]:
    """Launch ``m`` in lockstep into ``run_dir``; its summary."""
    from uavlink.flight.mission.writer import write_mission

    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir.parent / f"{run_dir.name}.toml"
    write_mission(m, path)
    cmd = [sys.executable, "-m", "uavlink", "launch", str(path), "--lockstep", "--out", str(run_dir), "--force"]
    cmd += ["--quiet"] + ([] if duration_s is None else ["--duration", str(duration_s)])
    cmd += [] if port_base is None else ["--port-base", str(port_base)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    summary = run_dir / "summary.json"
    if r.returncode != 0 or not summary.is_file():
        raise FidelityError(f"the flight {run_dir.name} failed (exit {r.returncode}): {r.stderr.strip()[-600:]}")
    return json.loads(summary.read_text())


def compare(
    mission: Any,
    seeds: list[int],
    out: Path,
    duration_s: float | None,
    port_base: int | None,
    profiles: tuple[str, ...] = PROFILES,
    rules: tuple[str, ...] = RULES,
) -> dict:
    from uavlink.flight.agent.decision import Actor
    from uavlink.flight.mission.model import with_actor_profile
    from uavlink.flight.runs.reference import reference_rollout

    actor = Actor(mission.checkpoint_path())
    # the env the flights are compared with observes as the actor does, as a launch's env reference
    world = with_actor_profile(mission, actor.obs_profile, f"the actor {actor.path}").world
    rows = []
    for seed in seeds:
        steps = mission.steps if duration_s is None else int(round(duration_s / world.dt_s))
        ref = reference_rollout(actor, world, seed, steps)
        env_xy = np.asarray(ref["uav_xy"][:steps], np.float64)
        for profile in profiles:
            for rule in rules:
                name = f"{profile}-{rule}-s{seed}"
                s = fly(variant(mission, profile, rule, seed), out / name, duration_s, port_base)
                flown, flown_vel = flight_states(out / name, s["steps"])
                forces = flight_forces(out / name, s["steps"], flown.shape[1])
                horizon = max(1, int(round(PREDICTION_HORIZON_S / world.dt_s)))
                rows.append(
                    {
                        "profile": profile,
                        "rule": rule,
                        "seed": seed,
                        "coverage": s["coverage_mean"],
                        "env_coverage": ref["coverage_mean"],
                        "gap": s["coverage_mean"] - ref["coverage_mean"],
                        "position_rms_m": position_rms_m(flown, env_xy[: s["steps"]]),
                        "prediction_rms_m": prediction_rms_m(flown, flown_vel, forces, world, horizon),
                        "failsafes": len(s["failsafes"]),
                        "run": str(out / name),
                    }
                )
    return {
        "mission": mission.name,
        "seeds": seeds,
        "rows": rows,
        "mean": means(rows),
        "step": step_table(mission, profiles),
    }


def means(rows: list[dict]) -> list[dict]:
    out = []
    for profile in PROFILES:
        for rule in RULES:
            rs = [r for r in rows if r["profile"] == profile and r["rule"] == rule]
            if rs:
                out.append(
                    {
                        "profile": profile,
                        "rule": rule,
                        **{k: float(np.mean([r[k] for r in rs])) for k in ("coverage", "env_coverage", "gap")},
                        "abs_gap_max": float(max(abs(r["gap"]) for r in rs)),
                        **{k: float(np.mean([r[k] for r in rs])) for k in ("position_rms_m", "prediction_rms_m")},
                    }
                )
    return out


def step_table(mission: Any, profiles: tuple[str, ...] = PROFILES) -> dict[str, list[dict]]:
    """Per profile: the rise time and overshoot of velocity steps, with the mission's vehicle settings."""
    from uavlink.flight.host.sim_setup import vehicle_config
    from uavlink.flight.tools.step_response import step_response

    out: dict[str, list[dict]] = {}
    for profile in profiles:
        cfg = vehicle_config(mission.replace(vehicle=dataclasses.replace(mission.vehicle, vehicle_profile=profile)))
        out[profile] = [{k: v for k, v in step_response(cfg, st).items() if k != "curve"} for st in STEPS_M_S]
    return out


def format_table(r: dict) -> str:
    lines = [
        f"uavlink fidelity {r['mission']}: lockstep flights vs the env reference (seeds {r['seeds']})",
        f"{'profile':<9} {'rule':<10} {'coverage':>9} {'env':>7} {'gap':>8} {'max|gap|':>9} {'pos RMS m':>10}"
        f" {'1-s pred m':>11}",
    ]
    for m in r["mean"]:
        lines.append(
            f"{m['profile']:<9} {m['rule']:<10} {m['coverage']:>9.3f} {m['env_coverage']:>7.3f} "
            f"{m['gap']:>+8.3f} {m['abs_gap_max']:>9.3f} {m['position_rms_m']:>10.2f} {m['prediction_rms_m']:>11.2f}"
        )
    lines.append("velocity step response (90 % rise time, overshoot):")
    for profile, steps in r["step"].items():
        cells = ", ".join(
            f"{s['step_m_s']:g} m/s: {s['rise_time_s'] if s['rise_time_s'] is not None else float('nan'):.2f} s"
            f" (+{s['overshoot_m_s']:.2f} m/s)"
            for s in steps
        )
        lines.append(f"  {profile:<9} {cells}")
    return "\n".join(lines)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "fidelity",
        help="flight vs env: coverage gap, position RMS and velocity response, per vehicle profile and setpoint rule",
    )
    p.add_argument("mission", nargs="?", default="relay_5x10", help="mission TOML or bundled name (default relay_5x10)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="flight seeds (default: 0)")
    p.add_argument(
        "--duration", type=float, default=None, help="mission time of each flight, s (default: the mission's)"
    )
    p.add_argument("--out", default=None, help="keep the run directories here (default: a temporary folder)")
    p.add_argument("--port-base", type=int, default=None, help="the launches' --port-base")
    p.add_argument(
        "--profiles", nargs="+", choices=PROFILES, default=list(PROFILES), help="vehicle profiles to fly (default: all)"
    )
    p.add_argument(
        "--rules", nargs="+", choices=RULES, default=list(RULES), help="setpoint rules to fly (default: all)"
    )
    p.add_argument("--json", action="store_true", help="one JSON object on stdout, nothing else")

    def run(a: Any) -> int:
        from uavlink.flight.mission.catalog import MissionNotFound, find_mission
        from uavlink.flight.mission.model import MissionError, load_mission

        try:
            mission = load_mission(find_mission(a.mission))
        except (MissionNotFound, MissionError) as exc:
            print(f"uavlink fidelity: {exc}", file=sys.stderr)
            return 2
        if a.duration is not None and not 0 < a.duration <= mission.duration_s:
            print(
                f"uavlink fidelity: --duration must be in (0, {mission.duration_s}], got {a.duration}", file=sys.stderr
            )
            return 2
        if any(s < 0 for s in a.seeds):
            print("uavlink fidelity: --seeds must be >= 0", file=sys.stderr)
            return 2
        # in the table's order, each once
        picked = tuple(p for p in PROFILES if p in a.profiles)
        rules = tuple(r for r in RULES if r in a.rules)
        try:
            if a.out is None:
                with tempfile.TemporaryDirectory(prefix="uavlink-fidelity-") as tmp:
                    r = compare(mission, a.seeds, Path(tmp), a.duration, a.port_base, picked, rules)
            else:
                r = compare(mission, a.seeds, Path(a.out), a.duration, a.port_base, picked, rules)
        except (FidelityError, MissionError) as exc:
            print(f"uavlink fidelity: {exc}", file=sys.stderr)
            return 1
        print(json.dumps(r) if a.json else format_table(r))
        return 0

    p.set_defaults(func=run)
