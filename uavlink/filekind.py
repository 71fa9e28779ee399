"""Which kind of policy file a path is, from its zip layout alone (no torch, nothing unpickled).

It imports nothing of the project, so every floor may use it (the policy code and the flight stack).

Two kinds of ``.pt`` file exist and the commands take different ones:

* a **training checkpoint** (``uavlink train`` writes ``runs/<run>/checkpoints/latest.pt``;
  ``results/ours_5x10_rc_po.pt``): a ``torch.save`` archive (``<name>/data.pkl`` and tensors).
  ``uavlink eval``, ``export``, ``animate`` and ``train --resume`` take it.
* an **exported actor** (``uavlink export CHECKPOINT --out actor.pt``;
  ``results/ours_5x10_rc_po_actor.pt``): a ``torch.save`` archive too, whose dict has format
  ``"uavlink-actor"`` (``policy.actor_file``), or, from earlier versions, a TorchScript archive
  (``<name>/code/``, ``constants.pkl``) or a ``torch.export`` archive (``archive_format``).
  ``uavlink launch --checkpoint`` and the missions' ``checkpoint`` key take it.

``file_kind`` tells them apart so each command can say which one it got and which command takes it.
The two ``torch.save`` kinds differ only in the dict's ``format`` value, which ``_saved_format``
reads from the pickle's opcodes (``pickletools``: decoded, never executed).
"""

from __future__ import annotations

import pickletools
import zipfile
from pathlib import Path

TRAINING = "training checkpoint"
EXPORTED = "exported actor"
MISSING = "missing"
OTHER = "not a torch file"
ACTOR_FORMAT = "uavlink-actor"
"""The ``format`` value of a weights-only exported actor (``policy.actor_file.FORMAT``)."""

TAKES = {
    TRAINING: "uavlink eval / export / animate / train --resume take it",
    EXPORTED: "uavlink launch --checkpoint (and a mission's checkpoint key) takes it",
}


def file_kind(path: str | Path) -> str:
    p = Path(path)
    if not p.is_file():
        return MISSING
    try:
        with zipfile.ZipFile(p) as z:
            names = z.namelist()
            rel = [n.split("/", 1)[1] if "/" in n else n for n in names]
            if any(
                r.startswith("code/") or r == "constants.pkl" or r == "archive_format" or r.startswith("models/")
                for r in rel
            ):
                return EXPORTED
            if "data.pkl" in rel:
                pkl = z.read(names[rel.index("data.pkl")])
                return EXPORTED if _saved_format(pkl) == ACTOR_FORMAT else TRAINING
    except (zipfile.BadZipFile, OSError):
        return OTHER
    return OTHER


def _saved_format(pkl: bytes) -> str | None:
    """The string stored under the top-level dict's first key when that key is ``"format"`` (both kinds
    of uavlink ``torch.save`` dict put it first), else None. Reads opcodes only; runs nothing."""
    strings = []
    try:
        for op, arg, _ in pickletools.genops(pkl):
            if "UNICODE" in op.name or op.name in ("BINSTRING", "SHORT_BINSTRING", "STRING"):
                strings.append(arg)
                if len(strings) == 2:
                    break
            elif op.name in ("MEMOIZE", "BINPUT", "LONG_BINPUT", "PROTO", "FRAME", "EMPTY_DICT", "MARK"):
                continue
            else:
                return None
    except (ValueError, EOFError):
        return None
    return strings[1] if len(strings) == 2 and strings[0] == "format" else None


def wrong_kind_hint(path: str | Path, wanted: str) -> str | None:
    """One sentence when ``path`` is the other kind of policy file than ``wanted`` (None otherwise)."""
    kind = file_kind(path)
    if kind == wanted or kind not in TAKES:
        return None
    if kind == EXPORTED:
        return (
            f"it is an exported actor, not a training checkpoint; {TAKES[EXPORTED]}. "
            f"This command needs the training checkpoint it was exported from "
            f"(runs/<run>/checkpoints/latest.pt, or results/ours_5x10_rc_po.pt)"
        )
    return (
        f"it is a training checkpoint, not an exported actor; {TAKES[TRAINING]}. "
        f"To fly it, export it first: uavlink export {path} --out actor.pt, then pass --checkpoint actor.pt"
    )
