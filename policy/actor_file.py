"""The exported actor file: weights and a JSON config, never code.

``save_actor_file`` writes, with ``torch.save``, one plain dict that ``torch.load(path,
weights_only=True)`` reads (nothing in it is a pickled object that could run on load)::

    format      "uavlink-actor"
    version     3
    config      the JSON meta: train_config (TrainConfig.to_dict()), world (WorldParams.to_dict()),
                global_step, num_rounds, message_dim, max_force_n, obs_profile, message_pos,
                actor_api, interface (files written before obs_profile hold uav_entities instead)
    state_dict  the actor's float32 weights

``load_actor_file`` rebuilds the network from this package's own code (``policy.actor.build_actor``,
the definition training uses), loads the weights strictly and returns the eval-mode float32 module,
whose ``encode`` / ``aggregate`` / ``head`` and attributes are what the flight stack calls.

Actor files of earlier versions are TorchScript archives (``code/``, ``constants.pkl`` in the zip):
they still load, through ``torch.jit.load``, with one ``TorchScriptActorWarning`` line, because
loading TorchScript runs code stored in the file. Any other file raises ``ActorFileError`` with a
one-line message that says what the file is.
"""

from __future__ import annotations

import json
import os
import pickle
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from uavlink.filekind import EXPORTED, TRAINING, file_kind, wrong_kind_hint
from uavlink.world import WorldParams

from .actor import build_actor
from .config import LEGACY_UAV_ENTITIES, ConfigError, TrainConfig, stored_world, upgrade_stored

FORMAT = "uavlink-actor"
VERSION = 3
REQUIRED = ("format", "version", "config", "state_dict")


class ActorFileError(ValueError):
    """A file is not an actor file this version can fly (the message is one line and names the file)."""


class TorchScriptActorWarning(UserWarning):
    """An actor file is TorchScript: loading it runs code from the file."""


def save_actor_file(path: str | os.PathLike, actor: nn.Module, config: Mapping[str, Any]) -> Path:
    """Write ``actor``'s weights and ``config`` (JSON-able) atomically (temp file + rename)."""
    json.dumps(config)  # fail here, not on the vehicle, if the config is not JSON
    state = {k: v.detach().to(torch.float32).contiguous().clone() for k, v in actor.state_dict().items()}
    data = {"format": FORMAT, "version": VERSION, "config": dict(config), "state_dict": state}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(data, tmp)
    os.replace(tmp, path)
    return path


def upgraded_meta(meta: Mapping[str, Any]) -> dict[str, Any]:
    """An actor file's config in today's names: the train config through ``upgrade_stored``, the world with
    the config's ``obs_profile``, and the boolean ``uav_entities`` attribute as ``obs_profile``. The meta of
    a file this version writes comes back unchanged."""
    out = dict(meta)
    cfg = TrainConfig.from_dict(meta["train_config"])
    out["train_config"] = {**upgrade_stored(meta["train_config"])}
    out["world"] = stored_world(cfg, meta["world"]).to_dict()
    if "uav_entities" in out:
        flag = out.pop("uav_entities")
        out.setdefault("obs_profile", LEGACY_UAV_ENTITIES.get(flag, cfg.obs_profile))
    out.setdefault("obs_profile", cfg.obs_profile)
    return out


def is_torchscript(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a TorchScript archive (from its zip layout; nothing is loaded)."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, OSError):
        return False
    rel = [n.split("/", 1)[1] if "/" in n else n for n in names]
    return any(r.startswith("code/") or r == "constants.pkl" for r in rel)


def load_actor_file(path: str | os.PathLike, extra_files: dict[str, str] | None = None) -> nn.Module:
    """The actor in ``path``, eval mode, float32, no grad. ``extra_files["config.json"]``, when given,
    is set to the stored JSON config (as ``torch.jit.load`` fills its ``_extra_files``)."""
    p = Path(path)
    kind = file_kind(p)
    if kind == TRAINING:
        raise ActorFileError(f"{p}: {wrong_kind_hint(p, EXPORTED)}")
    if kind not in (EXPORTED,):
        raise ActorFileError(
            f"{p}: no such file"
            if not p.is_file()
            else f"{p} is not an exported actor (not a torch archive uavlink wrote); "
            f"write one with `uavlink export CHECKPOINT --out {p}`"
        )
    if is_torchscript(p):
        return _load_torchscript(p, extra_files)
    data = _read(p)
    try:
        meta = upgraded_meta(data["config"])
        cfg = TrainConfig.from_dict(meta["train_config"])
        world = WorldParams.from_dict(meta["world"])
        if meta["obs_profile"] != cfg.obs_profile:
            raise ConfigError(
                f"obs_profile {meta['obs_profile']!r} disagrees with the train config's {cfg.obs_profile!r}"
            )
    except (KeyError, TypeError, ValueError, ConfigError) as exc:
        raise ActorFileError(f"{p}: bad actor config ({type(exc).__name__}: {exc})") from None
    actor = build_actor(cfg, world.max_force_n, sensing_radius_m=world.sensing_radius_m)
    try:
        actor.load_state_dict(data["state_dict"], strict=True)
    except RuntimeError as exc:
        first = " ".join(str(exc).splitlines()[:2])
        raise ActorFileError(f"{p}: the weights do not fit the stored config ({first})") from None
    text = json.dumps(meta, sort_keys=True)
    actor.config_json = text
    if extra_files is not None:
        extra_files["config.json"] = text
    return actor.float().eval().requires_grad_(False)


def _read(p: Path) -> dict[str, Any]:
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise ActorFileError(f"{p}: not loadable with weights_only=True ({str(exc).splitlines()[0]})") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        line = str(exc).splitlines()[0] if str(exc) else ""
        raise ActorFileError(f"{p}: not a readable actor file ({type(exc).__name__}: {line})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ActorFileError(f"{p}: format is {got!r}, expected {FORMAT!r}")
    if data.get("version") != VERSION:
        raise ActorFileError(
            f"{p}: actor file version {data.get('version')!r} is not supported "
            f"(expected {VERSION}); export it again with this version"
        )
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise ActorFileError(f"{p}: missing key(s) {missing}")
    if not isinstance(data["config"], dict):
        raise ActorFileError(f"{p}: 'config' is a {type(data['config']).__name__}, expected a dict")
    sd = data["state_dict"]
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise ActorFileError(f"{p}: 'state_dict' is not a state dict of tensors")
    return data


def _load_torchscript(p: Path, extra_files: dict[str, str] | None) -> nn.Module:
    # warn_explicit with the file as the location and no line: the warning prints as one line
    warnings.warn_explicit(
        "a TorchScript actor: loading it runs code stored in the file, so it must be as trusted as the "
        "source tree; export it again from its training checkpoint (uavlink export CHECKPOINT --out FILE) "
        "for a weights-only file",
        TorchScriptActorWarning,
        str(p),
        0,
        module="policy.actor_file",
    )
    extra = {"config.json": ""} if extra_files is None else extra_files
    with warnings.catch_warnings():
        # torch deprecates torch.jit.load; the warning above is the one this path needs
        warnings.filterwarnings("ignore", category=DeprecationWarning, message=r".*torch\.jit")
        m = torch.jit.load(str(p), map_location="cpu", _extra_files=extra)
    return m.eval()


__all__ = [
    "FORMAT",
    "VERSION",
    "ActorFileError",
    "TorchScriptActorWarning",
    "is_torchscript",
    "load_actor_file",
    "save_actor_file",
    "upgraded_meta",
]
