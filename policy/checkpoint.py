"""Checkpoints: plain dicts of tensors and JSON-able values.

Written with ``torch.save`` and read with ``torch.load(weights_only=True)``,
so loading never runs pickled code. Layout (``FORMAT`` / ``VERSION``)::

    format        "uavlink-policy"
    version       1
    config        TrainConfig.to_dict()       (JSON-able; rebuilds actor and critic)
    world         WorldParams.to_dict()       (the training world)
    actor         actor state_dict
    critic        critic state_dict
    value_norm    {"mean", "mean_sq", "debias"} tensors
    optim_actor / optim_critic                 Adam state_dicts
    generator     torch.Generator state (ByteTensor)
    global_step, update                        ints

Any problem (not a file, not a torch file, unsafe pickle, a missing key, a
wrong format, a state dict that does not fit the config) raises
``CheckpointError`` naming it.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from uavlink.filekind import TRAINING, wrong_kind_hint
from uavlink.world import WorldParams

from .actor import build_actor
from .config import ConfigError, TrainConfig, stored_world
from .critic import build_critic

FORMAT = "uavlink-policy"
VERSION = 1
REQUIRED = ("format", "version", "config", "world", "actor", "critic", "value_norm", "global_step", "update")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, or does not hold a valid uavlink policy."""

    def __init__(self, path: Any, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"bad checkpoint {self.path}: {problem}")


def save_checkpoint(path: str | os.PathLike, payload: Mapping[str, Any]) -> Path:
    """Write atomically (temp file + rename), so a crash never leaves a half checkpoint."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": FORMAT, "version": VERSION, **payload}
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(data, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a checkpoint; returns the raw dict (config still a dict)."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(p, "no such file")
    if not zipfile.is_zipfile(p):
        raise CheckpointError(p, "not a torch checkpoint (not a torch.save zip archive)")
    hint = wrong_kind_hint(p, TRAINING)
    if hint:  # the exported actor: say which command takes it instead of quoting torch.load's advice
        raise CheckpointError(p, hint)
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(p, f"not loadable with weights_only=True ({str(exc).splitlines()[0]})") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise CheckpointError(p, f"not a torch checkpoint ({type(exc).__name__}: {first})") from None
    if not isinstance(data, dict):
        raise CheckpointError(p, f"top level is a {type(data).__name__}, expected a dict")
    if data.get("format") != FORMAT:
        raise CheckpointError(p, f"format is {data.get('format')!r}, expected {FORMAT!r}")
    if data.get("version") != VERSION:
        raise CheckpointError(p, f"version {data.get('version')!r} is not supported (expected {VERSION})")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(p, f"missing key(s) {missing}")
    for k in ("actor", "critic"):
        if not isinstance(data[k], dict) or not all(isinstance(v, torch.Tensor) for v in data[k].values()):
            raise CheckpointError(p, f"'{k}' is not a state dict of tensors")
    try:
        config_of(data)
    except (ConfigError, ValueError, TypeError) as exc:
        raise CheckpointError(p, f"bad config: {exc}") from None
    return data


def config_of(data: Mapping[str, Any]) -> tuple[TrainConfig, WorldParams]:
    """The stored TrainConfig and training world (``policy.config.stored_world``: one obs_profile)."""
    cfg = TrainConfig.from_dict(data["config"])
    return cfg, stored_world(cfg, data["world"])


def _load_state(module: nn.Module, state: Mapping[str, Any], what: str, path: Any) -> None:
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()
        raise CheckpointError(path, f"{what} weights do not fit the stored config: {' '.join(first[:3])}") from None


def load_actor(path_or_data: Any) -> tuple[nn.Module, TrainConfig, WorldParams]:
    """The trained actor (eval mode) with its TrainConfig and training WorldParams."""
    data = path_or_data if isinstance(path_or_data, dict) else load_checkpoint(path_or_data)
    src = "<dict>" if isinstance(path_or_data, dict) else path_or_data
    cfg, world = config_of(data)
    actor = build_actor(cfg, world.max_force_n, sensing_radius_m=world.sensing_radius_m)
    _load_state(actor, data["actor"], "actor", src)
    return actor.eval(), cfg, world


def load_critic(data: Mapping[str, Any], src: Any = "<dict>") -> nn.Module:
    cfg, world = config_of(data)
    critic = build_critic(cfg, None, world.coverage_radius_m, world.area_m)
    _load_state(critic, data["critic"], "critic", src)
    return critic
