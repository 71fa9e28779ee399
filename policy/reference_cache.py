"""A disk cache of reference-controller rollouts (the MILP re-planner's), under ``runs/cache``.

The re-planner solves a MILP at every step of every episode: at M = 10 that is minutes per
evaluation, and `uavlink reproduce` asks for it again at every size of the zero-shot study, on every
run. Its rollout is a pure function of the world, the episodes and the planner's settings, so it is
stored once as the per-step arrays the eval report is made from (``.npz``), under a key that hashes
all of them. A broken or foreign entry is recomputed, never trusted.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

VERSION = 1
"""Bumped when the stored arrays or the controller change meaning, so old entries are not read."""


def cache_key(fields: Mapping[str, Any]) -> str:
    blob = json.dumps({**fields, "v": VERSION}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cached_arrays(
    kind: str, fields: Mapping[str, Any], compute: Callable[[], dict[str, np.ndarray]], cache_dir: Path | None
) -> tuple[dict[str, np.ndarray], bool]:
    """(``compute()``'s arrays, whether they came from the cache). ``fields`` names everything the
    arrays depend on; with ``cache_dir`` None nothing is read or written."""
    if cache_dir is None:
        return compute(), False
    path = Path(cache_dir) / f"{kind}_{cache_key(fields)}.npz"
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["__fields__"]) == json.dumps(dict(fields), sort_keys=True, default=str):
                    return {k: z[k] for k in z.files if k != "__fields__"}, True
        except (OSError, ValueError, KeyError):
            pass  # a broken entry is recomputed
    arrays = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, __fields__=np.asarray(json.dumps(dict(fields), sort_keys=True, default=str)), **arrays)
    os.replace(tmp, path)
    return arrays, False
