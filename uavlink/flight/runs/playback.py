"""A flown run read back as per-step scenes, for ``uavlink animate RUN_DIR``.

Everything comes from the run directory's files, never from the processes that wrote them:

* positions, modes and coverage from ``world.jsonl`` (the host's truth: one record per sim period,
  the vehicles' positions as their LOCAL_POSITION_NED reports them, converted to the env frame);
* the links from ``deliveries.jsonl``: a pair is drawn at step k when a mesh message between the two
  was delivered in either direction at that step (the SNR is the radio's, from the same record),
  so the picture shows what the agents actually heard, not what the channel model would allow;
* the world parameters from the run's ``mission.toml``; failsafes from ``summary.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uavlink.flight.mission.model import Mission, MissionError, load_mission
from uavlink.flight.runs.summary import read_jsonl
from uavlink.world import WorldParams


class PlaybackError(ValueError):
    """The directory is not a run that can be played back; the message says what is missing."""


@dataclass
class Scene:
    step: int
    t_s: float
    uav_xy: np.ndarray  # [M, 2] m, env frame
    node_xy: np.ndarray  # [N, 2] m
    covered: np.ndarray  # [N] bool
    coverage: float
    snr_db: np.ndarray  # [M, M], NaN where no message was delivered
    adjacency: np.ndarray  # [M, M] bool, delivered in either direction
    modes: list[str]
    alive: list[bool]


@dataclass
class RunPlayback:
    mission: Mission
    params: WorldParams
    scenes: list[Scene]
    failsafes: list[dict[str, Any]] = field(default_factory=list)

    @property
    def trails(self) -> np.ndarray:
        return np.stack([s.uav_xy for s in self.scenes])


def _links(deliveries: list[dict[str, Any]], m: int) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for rec in deliveries:
        k, i = int(rec["step"]), int(rec["sender"])
        if k not in out:
            out[k] = (np.full((m, m), np.nan), np.zeros((m, m), bool))
        snr, adj = out[k]
        for j, s, o in zip(rec["receivers"], rec["snr_db"], rec["outcome"]):
            if o == "delivered" and 0 <= j < m:
                adj[i, j] = adj[j, i] = True
                snr[i, j] = snr[j, i] = s
    return out


def load_playback(run_dir: str | Path) -> RunPlayback:
    out = Path(run_dir)
    if not out.is_dir():
        raise PlaybackError(f"no such run directory: {out}")
    if not (out / "mission.toml").is_file() or not (out / "world.jsonl").is_file():
        raise PlaybackError(f"{out} is not a run directory of `uavlink launch` (no mission.toml or world.jsonl)")
    try:
        mission = load_mission(out / "mission.toml")
    except MissionError as exc:
        raise PlaybackError(f"{out}/mission.toml: {exc}") from None
    p = mission.world
    m = p.num_uavs
    links = _links(read_jsonl(out / "deliveries.jsonl"), m)
    by_step: dict[int, dict[str, Any]] = {}
    for r in read_jsonl(out / "world.jsonl"):
        if r.get("phase") == "mission" and "coverage" in r and r.get("step", -1) >= 0:
            by_step[int(r["step"])] = r  # the last record of a step wins
    if not by_step:
        raise PlaybackError(f"{out}/world.jsonl holds no mission step (the run ended before its mission began)")
    scenes = []
    for k in sorted(by_step):
        r = by_step[k]
        snr, adj = links.get(k, (np.full((m, m), np.nan), np.zeros((m, m), bool)))
        scenes.append(
            Scene(
                step=k,
                t_s=float(r["t"]),
                uav_xy=np.asarray(r["uav_xy"], np.float64),
                node_xy=np.asarray(r["node_xy"], np.float64),
                covered=np.asarray(r["covered"], bool),
                coverage=float(r["coverage"]),
                snr_db=snr,
                adjacency=adj,
                modes=list(r["modes"]),
                alive=list(r.get("alive", [True] * m)),
            )
        )
    failsafes = []
    if (out / "summary.json").is_file():
        import json

        try:
            failsafes = json.loads((out / "summary.json").read_text()).get("failsafes", [])
        except ValueError:
            failsafes = []
    return RunPlayback(mission, p, scenes, failsafes)
