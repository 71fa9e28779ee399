"""The verdict of ``uavlink fuzz``: every hostile input counted where it should be, nothing changed.

:func:`judge` compares the fuzzed flight with the clean one: each malformed frame and datagram must move
exactly the counters its kind names (``fuzz_inputs.RADIO_KINDS``, ``AGENT_KINDS``), no decision or vehicle
state may differ, and the fuzzed run must replay exactly. :func:`format_table` prints it.
"""

from __future__ import annotations

import collections
import json
from pathlib import Path
from typing import Any

from uavlink.flight.runs.summary import read_jsonl
from uavlink.flight.tools.fuzz_inputs import AGENT_KINDS, RADIO_KINDS, REJECT_COUNTERS


def _agent_results(out: Path, m: int) -> list[dict[str, Any]]:
    return [json.loads((out / "logs" / f"agent-{i}.json").read_text()) for i in range(m)]


def _agent_counter(results: list[dict[str, Any]], name: str) -> int:
    part, key = name.split(".")
    return sum(r.get(part, {}).get(key, 0) for r in results)


def _compare_flights(clean: Path, fuzzed: Path) -> dict[str, Any]:
    def events(d: Path) -> dict:
        return {
            (e["uav"], e["step"]): (e["obs_digest"], e["action"], e["setpoint"], e["sent_digest"], e["neighbours"])
            for e in read_jsonl(d / "events.jsonl")
            if "step" in e
        }

    def world(d: Path) -> list:
        return [
            (r["period"], r["phase"], r["uav_xy"], r["uav_alt"], r["modes"], r["armed"])
            for r in read_jsonl(d / "world.jsonl")
        ]

    ea, eb = events(clean), events(fuzzed)
    same = sum(1 for k, v in ea.items() if eb.get(k) == v)
    wa, wb = world(clean), world(fuzzed)
    # up to the period at which every vehicle of the clean run had landed and disarmed (after it the
    # sim free-runs until the host stops, a wall-clock matter)
    end = next((n for n, r in enumerate(wa) if r[1] == "done" and not any(r[5])), len(wa) - 1) + 1
    periods = sum(1 for a, b in zip(wa[:end], wb[:end]) if a == b)
    return {
        "decisions": len(ea),
        "decisions_equal": same,
        "decisions_extra": len(set(eb) - set(ea)),
        "periods": end,
        "periods_equal": periods,
    }


def _vehicle_rows(
    fz: Any, hc: dict[str, Any], hf: dict[str, Any], m: int, rows: list[dict[str, Any]]
) -> tuple[bool, dict[str, int]]:
    """Every counter each malformed frame had to move at the vehicles, against the fuzzed minus the clean
    run: (all matched, how much the vehicles' actions moved)."""
    sent_v = fz.vehicle_sent
    expected: dict[str, int] = collections.Counter()
    for _i, _k, _d, delta in fz.frames.datagrams[:sent_v]:
        expected.update(delta)
    observed = {
        c: sum(hf["vehicles"][i]["counters"][c] - hc["vehicles"][i]["counters"][c] for i in range(m))
        for c in REJECT_COUNTERS
    }
    per_kind_sent = collections.Counter(k for _i, k, _d, _x in fz.frames.datagrams[:sent_v])
    for kind, n in per_kind_sent.items():
        rows.append({"target": "vehicles", "kind": kind, "sent": n})
    v_ok = all(observed[c] == expected.get(c, 0) for c in REJECT_COUNTERS)
    rows.append(
        {
            "target": "vehicles",
            "kind": "all frames (one per datagram)",
            "sent": sent_v,
            "counted": {c: observed[c] for c in REJECT_COUNTERS if observed[c] or expected.get(c)},
            "expected": {c: n for c, n in expected.items() if n},
            "match": v_ok,
        }
    )
    moved = {
        c: sum(hf["vehicles"][i]["counters"][c] - hc["vehicles"][i]["counters"][c] for i in range(m))
        for c in ("commands", "commands_accepted", "params_set", "bad_setpoints")
    }
    # (setpoints_accepted is not compared: before the first lockstep advance an agent sends a setpoint per
    # 50 ms of wall time until it hears its vehicle, a count the wall clock decides)

    return v_ok, moved


def _group_rows(fz: Any, table: dict[str, Any], deltas: Any, rows: list[dict[str, Any]]) -> list[bool]:
    """The radio's or the agents' counters per group of kinds that share them: one check per group."""
    checks = []
    by_counters: dict[tuple, list[str]] = collections.defaultdict(list)
    for kind, (counters, _raw) in table.items():
        if kind in fz.kinds:
            by_counters[counters].append(kind)
    target = "radio" if table is RADIO_KINDS else "agents"
    for counters, kinds in by_counters.items():
        n_sent = sum(fz.sent[k] for k in kinds)
        got = {c: deltas(c) for c in counters}
        ok = sum(got.values()) == n_sent
        checks.append(ok)
        for k in kinds:
            rows.append({"target": target, "kind": k, "sent": fz.sent[k], "expect": "+".join(counters)})
        rows.append(
            {"target": target, "kind": "  = " + " + ".join(counters), "sent": n_sent, "counted": got, "match": ok}
        )
    return checks


def judge(cfg: Any, fz: Any, out: Path, m: int, res: dict[str, Any]) -> dict[str, Any]:
    """The verdict of a fuzz run from its two flights (OUT/clean, OUT/fuzzed) and what the fuzzer sent."""
    from uavlink.flight.runs.replay import replay

    hc = json.loads((out / "clean" / "host.json").read_text())
    hf = json.loads((out / "fuzzed" / "host.json").read_text())
    ac, af = _agent_results(out / "clean", m), _agent_results(out / "fuzzed", m)
    rows: list[dict[str, Any]] = []

    v_ok, moved = _vehicle_rows(fz, hc, hf, m, rows)
    sent_v = fz.vehicle_sent

    # radio and agents: counters per kind group
    def radio_delta(name: str) -> int:
        if name == "unknown_source":
            return hf.get("radio_unknown_source", 0) - hc.get("radio_unknown_source", 0)
        return hf["radio"].get(name, 0) - hc["radio"].get(name, 0)

    checks_counted = [
        v_ok,
        *_group_rows(fz, RADIO_KINDS, radio_delta, rows),
        *_group_rows(fz, AGENT_KINDS, lambda n: _agent_counter(af, n) - _agent_counter(ac, n), rows),
    ]
    radio_flow = {c: radio_delta(c) for c in ("sent", "delivered", "dropped_snr", "dropped_loss", "late")}
    # (control.accepted is not compared: the ticks after the last landing depend on when the host stops)
    agent_flow = {c: _agent_counter(af, c) - _agent_counter(ac, c) for c in ("mesh.late",)}
    agent_flow["mesh.accepted"] = (_agent_counter(af, "mesh.received") - _agent_counter(af, "mesh.rejected")) - (
        _agent_counter(ac, "mesh.received") - _agent_counter(ac, "mesh.rejected")
    )
    cmp = _compare_flights(out / "clean", out / "fuzzed")
    rep = replay(out / "fuzzed")
    drops = sum(fz.kernel_drops.values())
    mesh_total = sum(fz.sent.values())
    res.update(
        {
            "vehicle_frames_sent": sent_v,
            "mesh_datagrams_sent": mesh_total,
            "rows": rows,
            "kernel_drops": drops,
            "telemetry_to_fuzzer": fz.telemetry_to_fuzzer,
            "vehicle_actions_delta": moved,
            "radio_flow_delta": radio_flow,
            "agent_flow_delta": agent_flow,
            "flights": cmp,
            "replay": {k: rep[k] for k in ("decisions", "reproduced", "ok")},
            "lockstep_guard_expiries": [
                hc["sim_stats"].get("lockstep_guard_expiries"),
                hf["sim_stats"].get("lockstep_guard_expiries"),
            ],
            "radio_guard_expiries": [hc.get("radio_guard_expiries"), hf.get("radio_guard_expiries")],
        }
    )
    checks = {
        "enough inputs": sent_v >= cfg.vehicle_frames and mesh_total >= cfg.mesh_datagrams,
        "every input counted": all(checks_counted) and drops == 0,
        "nothing moved a vehicle or changed a decision": (
            cmp["decisions"] > 0
            and cmp["decisions_equal"] == cmp["decisions"]
            and cmp["decisions_extra"] == 0
            and cmp["periods_equal"] == cmp["periods"]
            and not any(moved.values())
            and not any(radio_flow.values())
            and not any(agent_flow.values())
        ),
        "replay exact": bool(rep["ok"]),
        "no telemetry to the fuzzer": fz.telemetry_to_fuzzer == 0,
        "fuzzer ran": fz.error is None,
    }
    res["checks"] = checks
    res["ok"] = all(checks.values())
    return res


def format_table(r: dict[str, Any]) -> str:
    lines = [
        f"uavlink fuzz: {r['mission']} (seed {r['seed']}), lockstep, {r['duration_s']:g} s mission, "
        f"fuzz seed {r['fuzz_seed']}; raw sockets (capture, spoofing): {'yes' if r.get('raw_sockets') else 'no'}"
    ]
    if "rows" not in r:
        lines.append(
            f"a flight failed: clean rc {r.get('rc_clean')}, fuzzed rc {r.get('rc_fuzzed')}"
            f"{', fuzzer error ' + r['fuzzer_error'] if r.get('fuzzer_error') else ''}"
        )
        return "\n".join(lines)
    lines.append(f"{'target':<9}{'kind':<50}{'sent':>9}  counted as")
    for row in r["rows"]:
        counted = row.get("counted")
        if counted is None:
            how = f"-> {row['expect']}" if "expect" in row else ""
        else:
            how = ", ".join(f"{c} {n:,}" for c, n in counted.items()) + ("  ok" if row["match"] else "  MISMATCH")
            if "expected" in row and not row["match"]:
                how += f" (expected {row['expected']})"
        lines.append(f"{row['target']:<9}{row['kind']:<50}{row['sent']:>9,}  {how}")
    f = r["flights"]
    lines += [
        f"sent: {r['vehicle_frames_sent']:,} malformed frames to the vehicles, {r['mesh_datagrams_sent']:,} hostile "
        f"datagrams to the mesh and the radio, in {r['fuzz_window_wall_s']} s of the flight; kernel drops "
        f"{r['kernel_drops']}; skipped kinds: {', '.join(r['skipped_kinds']) or 'none'}",
        f"decisions equal to the clean run: {f['decisions_equal']}/{f['decisions']} (extra {f['decisions_extra']}); "
        f"vehicle states equal: {f['periods_equal']}/{f['periods']} periods; vehicle actions delta "
        f"{r['vehicle_actions_delta']}; radio flow delta {r['radio_flow_delta']}; agent flow delta {r['agent_flow_delta']}",
        f"replay of the fuzzed run: {r['replay']['reproduced']}/{r['replay']['decisions']} decisions; telemetry sent to "
        f"the fuzzer: {r['telemetry_to_fuzzer']} datagrams; lockstep guard expiries (clean, fuzzed) "
        f"{r['lockstep_guard_expiries']}, radio {r['radio_guard_expiries']}",
    ]
    lines += [f"check: {name}: {'yes' if ok else 'NO'}" for name, ok in r["checks"].items()]
    lines.append("fuzz: " + ("PASS" if r["ok"] else "FAIL"))
    return "\n".join(lines)
