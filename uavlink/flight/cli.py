"""Subcommands of the flight stack: ``uavlink launch``, ``uavlink missions``, ``uavlink replay``,
``uavlink merge``, ``uavlink bench flight``, ``uavlink fuzz`` and ``uavlink fidelity``."""

from __future__ import annotations

from typing import Any


def register(sub: Any) -> None:
    from uavlink.flight.launch import launch
    from uavlink.flight.mission import catalog
    from uavlink.flight.runs import merge, replay
    from uavlink.flight.tools import bench, fidelity, fuzz

    launch.register(sub)
    catalog.register(sub)
    replay.register(sub)
    merge.register(sub)
    bench.register(sub)
    fuzz.register(sub)
    fidelity.register(sub)
