"""Array-namespace helpers so one implementation of the world maths serves
numpy (single env, flight stack: low per-call overhead) and torch (batched
training, CPU or GPU).

``namespace`` is the portable array-API namespace (array-api-compat). The
hot paths use ``backend`` instead: the raw ``numpy`` or ``torch`` module,
whose functions they call with positional arguments only (``sum(x, -1)``,
``concat(xs, -1)``, ``where(c, x, 0.0)``), which both libraries spell the
same. The few spellings that differ are the helpers below. The raw
modules skip the compat wrappers, which cost more than the maths on the
small arrays of a single env.
"""

from __future__ import annotations

import sys
from typing import Any

import array_api_compat
import numpy as np


# torch is imported lazily: importing it costs seconds, and ``uavlink --help``, the one-line errors and
# numpy-only users (the single env, the flight stack's maths) never need it. A torch tensor can only
# exist once some module has imported torch, so until then no array is a tensor; the first type check
# that finds torch loaded binds the real module and class here, and from then on every check is the
# plain ``isinstance(x, torch.Tensor)``.
class _TensorProbe(type):
    def __instancecheck__(cls, x: Any) -> bool:
        torch = sys.modules.get("torch")
        if torch is None or not hasattr(torch, "Tensor"):  # not imported, or half way through its import
            return False
        _bind_torch(torch)
        return isinstance(x, torch.Tensor)


class _TensorUntilTorchLoads(metaclass=_TensorProbe):
    """Stands in for ``torch.Tensor`` until torch is imported (see ``_TensorProbe``)."""


_torch: Any = None
_Tensor: Any = _TensorUntilTorchLoads


def _bind_torch(torch: Any) -> None:
    global _torch, _Tensor
    _torch, _Tensor = torch, torch.Tensor


if "torch" in sys.modules and hasattr(sys.modules["torch"], "Tensor"):
    _bind_torch(sys.modules["torch"])


def namespace(*arrays: Any):
    """The array-API namespace shared by ``arrays`` (numpy or torch)."""
    return array_api_compat.array_namespace(*arrays)


def device(x: Any):
    return array_api_compat.device(x)


def is_torch(x: Any) -> bool:
    return isinstance(x, _Tensor)


def backend(x: Any):
    """The raw module (``numpy`` or ``torch``) of array ``x``."""
    return _torch if isinstance(x, _Tensor) else np


def astype(x: Any, dtype: Any) -> Any:
    return x.to(dtype) if isinstance(x, _Tensor) else x.astype(dtype, copy=False)


def clip_min(x: Any, low: float) -> Any:
    """max(x, low) elementwise (NaN kept)."""
    return x.clamp_min(low) if isinstance(x, _Tensor) else np.maximum(x, low)


def empty(like: Any, shape: tuple[int, ...], dtype: Any = None) -> Any:
    """An uninitialised array on ``like``'s backend and device."""
    if isinstance(like, _Tensor):
        return _torch.empty(shape, dtype=dtype if dtype is not None else like.dtype, device=like.device)
    return np.empty(shape, dtype=dtype if dtype is not None else like.dtype)


def asarray_like(like: Any, values: Any, dtype: Any) -> Any:
    """``values`` (a python/numpy constant) as an array on ``like``'s backend and device."""
    if isinstance(like, _Tensor):
        return _torch.as_tensor(values, dtype=dtype, device=like.device)
    return np.asarray(values, dtype=dtype)


def is_cpu_torch(x: Any) -> bool:
    return isinstance(x, _Tensor) and x.device.type == "cpu"


def exact_cpu_matmul() -> bool:
    """True when float32 CPU matmuls are plain IEEE (no TF32/bf16 shortcut), so
    that a product with a 0/+-1 matrix is an exact gather."""
    torch = sys.modules.get("torch")
    if torch is None or torch.get_float32_matmul_precision() != "highest":
        return False
    if getattr(torch.backends, "fp32_precision", "none") not in ("none", "ieee"):
        return False
    mk = getattr(getattr(torch.backends, "mkldnn", None), "matmul", None)
    return getattr(mk, "fp32_precision", "none") in ("none", "ieee")


# ---------------------------------------------------------------------------
# Fast spellings of a few operations. torch's CPU kernels for bool results,
# ``where`` and reductions over a short non-last axis are several times
# slower than float arithmetic, so the hot paths compare into float 0/1
# masks and reduce short axes by chains of binary operations. Every helper
# returns the same values as the plain form it replaces.


def le_float(x: Any, c: float, out: Any = None) -> Any:
    """(x <= c) as 0.0/1.0 in x's dtype (into ``out`` when given, torch only)."""
    if isinstance(x, _Tensor):
        return _torch.le(x, c, out=_torch.empty_like(x) if out is None else out)
    return (x <= c).astype(x.dtype)


def gt_float(x: Any, c: float, out: Any = None) -> Any:
    """(x > c) as 0.0/1.0 in x's dtype (into ``out`` when given, torch only)."""
    if isinstance(x, _Tensor):
        return _torch.gt(x, c, out=_torch.empty_like(x) if out is None else out)
    return (x > c).astype(x.dtype)


def ge_float(x: Any, c: float, out: Any = None) -> Any:
    """(x >= c) as 0.0/1.0 in x's dtype (into ``out`` when given, torch only)."""
    if isinstance(x, _Tensor):
        return _torch.ge(x, c, out=_torch.empty_like(x) if out is None else out)
    return (x >= c).astype(x.dtype)


def numel(x: Any) -> int:
    return x.numel() if isinstance(x, _Tensor) else x.size


def mean_last(x: Any) -> Any:
    """Mean over the last axis, as each library computes it (numpy: sum / n, the same
    bits as ``np.mean`` without its per-call overhead; torch: ``torch.mean``)."""
    if isinstance(x, _Tensor):
        return _torch.mean(x, -1)
    return np.add.reduce(x, -1) / x.shape[-1]


def lt_float(x: Any, c: float, out: Any = None) -> Any:
    """(x < c) as 0.0/1.0 in x's dtype (into ``out`` when given, torch only)."""
    if isinstance(x, _Tensor):
        return _torch.lt(x, c, out=_torch.empty_like(x) if out is None else out)
    return (x < c).astype(x.dtype)


def float_to_bool(x: Any) -> Any:
    """A 0.0/1.0 mask as bool."""
    return x.to(_torch.bool) if isinstance(x, _Tensor) else x.astype(bool)


def bool_to_float(m: Any, dtype: Any) -> Any:
    """A bool mask as 0.0/1.0 of ``dtype`` (torch: through uint8, several times faster)."""
    if isinstance(m, _Tensor):
        return m.view(_torch.uint8).to(dtype)
    return m.astype(dtype)


def min_axis(x: Any, axis: int) -> Any:
    """Minimum over a (short) axis; exact, so any order gives the same values."""
    if isinstance(x, _Tensor) and x.shape[axis] <= 16:
        parts = x.unbind(axis)
        out = parts[0]
        for q in parts[1:]:
            out = _torch.minimum(out, q)
        return out if len(parts) > 1 else out.clone()
    # numpy: the ufunc's reduce, which np.min calls, without np.min's per-call wrapper
    return x.amin(axis) if isinstance(x, _Tensor) else np.minimum.reduce(x, axis)


def count_axis(x01: Any, axis: int) -> Any:
    """Sum of a 0/1 float mask over a (short) axis (exact: small integers)."""
    if isinstance(x01, _Tensor) and x01.shape[axis] <= 16:
        parts = x01.unbind(axis)
        out = parts[0].clone()
        for q in parts[1:]:
            out += q
        return out
    return x01.sum(axis) if isinstance(x01, _Tensor) else np.add.reduce(x01, axis)


def sum_axis(x: Any, axis: int) -> Any:
    """Sum over ``axis`` (numpy: np.sum's ufunc reduce, without its per-call wrapper)."""
    if isinstance(x, _Tensor):
        return _torch.sum(x, axis)
    return np.add.reduce(x, axis)
