"""Argument types of the ``uavlink train | eval | milp`` options, and ``--set FIELD=VALUE`` parsing."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from typing import Any


def int_at_least(lo: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= ``lo``, with a one-line error otherwise."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    return parse


def parse_sets(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` overrides of TrainConfig fields, VALUE parsed as the field's type."""
    from .config import UAV_ENTITIES_GONE, ConfigError, TrainConfig

    types = {f.name: f.type for f in dataclasses.fields(TrainConfig) if f.init}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if key == "uav_entities":
            raise ConfigError(f"--set {item!r}: {UAV_ENTITIES_GONE}")
        if not sep or key not in types:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE with FIELD a TrainConfig field")
        kind = types[key] if isinstance(types[key], str) else getattr(types[key], "__name__", "str")
        try:
            if kind == "bool":
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                out[key] = text.lower() in ("true", "1")
            elif kind == "int":
                out[key] = int(text)
            elif kind == "float":
                out[key] = float(text)
            else:
                out[key] = text
        except ValueError:
            raise ConfigError(f"--set {item!r}: {text!r} is not a valid {kind}") from None
    return out
