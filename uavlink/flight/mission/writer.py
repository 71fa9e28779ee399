"""A mission written back to TOML from its dataclass: what the launcher hands its children.

``load_mission(write)`` gives the mission back (``source`` aside): :func:`mission_data` is the mapping
that :func:`~uavlink.flight.mission.model.mission_from_dict` reads, and :func:`dumps` writes the small
subset of TOML a mission uses (scalars, arrays, tables, arrays of tables).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from uavlink.flight.mission.model import Event, Mission

_TOP_SCALARS = (
    "name",
    "description",
    "num_uavs",
    "num_nodes",
    "comm",
    "obs",
    "seed",
    "altitude_m",
    "duration_s",
    "checkpoint",
)
_EVENT_KEYS = {
    "kill_agent": ("uav",),
    "kill_vehicle": ("uav",),
    "set_extra_loss": ("p",),
    "set_link_loss": ("uav", "p"),
    "move_nodes": ("nodes", "to_xy_m"),
}


def _changed(obj: Any) -> dict[str, Any]:
    """The fields of a settings dataclass that differ from its defaults (what a mission file states)."""
    default = type(obj)()
    return {
        f.name: getattr(obj, f.name)
        for f in dataclasses.fields(obj)
        if getattr(obj, f.name) != getattr(default, f.name)
    }


def _event(e: Event) -> dict[str, Any]:
    d: dict[str, Any] = {"t_s": e.t_s, "action": e.action}
    for k in _EVENT_KEYS[e.action]:
        v = getattr(e, k)
        d[k] = [list(xy) for xy in v] if k == "to_xy_m" else list(v) if k == "nodes" else v
    return d


def mission_data(m: Mission) -> dict[str, Any]:
    """The mission file's mapping of ``m`` (sections that hold only defaults are left out)."""
    d: dict[str, Any] = {k: getattr(m, k) for k in _TOP_SCALARS}
    if m.obs_profile:  # empty: the actor's (the key is left out)
        d["obs_profile"] = m.obs_profile
    for name in ("channel", "vehicle", "agent", "mesh", "link"):
        changed = _changed(getattr(m, name))
        if changed:
            d[name] = changed
    if m.world_overrides:
        d["world"] = dict(m.world_overrides)
    if m.stream_rates:
        d["stream_rates"] = dict(m.stream_rates)
    if m.events:
        d["events"] = [_event(e) for e in m.events]
    return d


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__} {v!r}")


def dumps(data: Mapping[str, Any]) -> str:
    """TOML text of a mapping of scalars, arrays, tables (one level) and arrays of tables."""
    head, tables = [], []
    for k, v in data.items():
        if isinstance(v, Mapping):
            tables.append(f"\n[{k}]\n" + "".join(f"{kk} = {_value(vv)}\n" for kk, vv in v.items()))
        elif isinstance(v, list) and v and all(isinstance(x, Mapping) for x in v):
            tables.extend(f"\n[[{k}]]\n" + "".join(f"{kk} = {_value(vv)}\n" for kk, vv in x.items()) for x in v)
        else:
            head.append(f"{k} = {_value(v)}\n")
    return "".join(head) + "".join(tables)


def write_mission(m: Mission, path: Path) -> None:
    """Write ``m`` as a mission file that loads back to ``m``."""
    path.write_text(dumps(mission_data(m)))
