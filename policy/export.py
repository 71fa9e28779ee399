"""Export of the decentralized actor for the flight stack: a weights-only file, data and not code.

``export_actor(checkpoint, "actor.pt")`` writes the file ``policy.actor_file`` describes: one dict that
``torch.load(path, weights_only=True)`` reads, ``{"format": "uavlink-actor", "version": 3, "config":
META, "state_dict": WEIGHTS}``. META is JSON: the TrainConfig, the training WorldParams, the global
step, this interface (``INTERFACE``) and the attributes below. ``policy.actor_file.load_actor_file``
rebuilds the network from ``policy.actor`` (the definition training uses) and loads the weights
strictly; nothing in the file runs on load. Per vehicle (A = 1; float32 tensors)::

    m = load_actor_file("actor.pt")
    h0 = m.encode(self_feat [1,4], node_feat [1,N,5], node_mask [1,N] bool,
                  uav_feat [1,M,5], uav_mask [1,M] bool)                       # -> [1, d]
    h = h0
    for k in range(m.num_rounds):            # send h (m.message_dim floats) and own position to neighbours,
        h = m.aggregate(k, h, neigh_h [1,J,d], neigh_mask [1,J] bool,
                        pos [1,2], neigh_pos [1,J,2])                          # J >= 0 received messages
    force_n = m.head(h0, h)                  # -> [1, 2] newtons, in [-max_force_n, max_force_n]

Attributes: ``num_rounds`` (K; 0 = no messages), ``message_dim`` (d), ``obs_profile`` ('paper':
encode ignores the UAV entities; 'sensed': it reads them, and the flight world feeds the UAVs within
r_s; earlier files hold the boolean ``uav_entities`` instead), ``message_pos`` (whether messages carry positions), ``actor_api`` (2;
files of the first version have no such attribute and take encode(self, nodes, mask) and
aggregate(k, h, neigh_h, neigh_mask)), ``max_force_n``, ``config_json`` (META as a JSON string).
Features come from ``uavlink.world.observation`` (the same encoding as the env).

Actor files of earlier versions (1 and 2) are TorchScript archives; they still fly, with a warning,
because ``torch.jit.load`` runs code stored in the file (``policy.actor_file``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from .actor_file import VERSION, save_actor_file
from .checkpoint import CheckpointError, load_actor, load_checkpoint

INTERFACE = {
    "encode": "encode(self_feat float32 [A,4], node_feat float32 [A,N,5], node_mask bool [A,N], "
    "uav_feat float32 [A,M,5], uav_mask bool [A,M]) -> h0 float32 [A,d]",
    "aggregate": "aggregate(k int, h_self [A,d], neigh_h [A,J,d], neigh_mask bool [A,J], pos [A,2], "
    "neigh_pos [A,J,2]) -> h_k [A,d]; neigh_h are the neighbours' h_{k-1}, neigh_pos their "
    "positions (env metres); J may be 0",
    "head": "head(h0 [A,d], h_K [A,d]) -> force_n float32 [A,2], clipped to [-max_force_n, max_force_n]",
    "loop": "h = encode(...); for k in range(num_rounds): h = aggregate(k, h, neigh_h, neigh_mask); force = head(h0, h)",
    "features": "uavlink.world.observation.encode_self / encode_nodes / encode_uav_pairs (design.md#observation-and-messages)",
}


class ExportError(ValueError):
    """The checkpoint's actor cannot be exported for decentralized execution."""


def export_actor(checkpoint: Any, out: str | os.PathLike) -> Path:
    data = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
    actor, cfg, world = load_actor(data)
    if not cfg.decentralized:
        raise ExportError(f"preset {cfg.preset!r} has a joint (centralized) actor; only per-UAV actors export")
    meta = {
        "format": "uavlink-actor",
        "version": VERSION,
        "train_config": cfg.to_dict(),
        "world": world.to_dict(),
        "global_step": int(data.get("global_step", 0)),
        "num_rounds": int(actor.num_rounds),
        "message_dim": int(actor.message_dim),
        "max_force_n": float(actor.max_force_n),
        "obs_profile": str(actor.obs_profile),
        "message_pos": bool(actor.message_pos),
        "actor_api": 2,
        "interface": INTERFACE,
    }
    return save_actor_file(out, actor, meta)


__all__ = ["export_actor", "ExportError", "CheckpointError", "INTERFACE"]
