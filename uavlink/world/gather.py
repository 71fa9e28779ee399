"""Exact matmul gathers: the CPU-torch fast path for short fixed axes.

torch's CPU kernels are slow whenever an operand broadcasts along, or is
strided over, a short trailing axis (a trailing 2 of x/y, the N = 10
nodes): the inner loop is a few elements long. A product with a constant
matrix whose every column holds one +-1 (a gather), two +-1 (a sum or
difference of two values) or one scale factor (a diagonal) does the same
rearrangement in one well-vectorised BLAS call, and it is exact: each
output is one exactly rounded product, sum or difference, and the other
terms are exact zeros (so any summation order gives the same bits, except
that a -0.0 may come out as +0.0). The results equal the broadcast forms.

This is only used where it is exact and pays: float CPU tensors, float32
matmul precision "highest" (no TF32/bf16), and enough rows. ``enabled``
says when; the callers keep the plain broadcast form for everything else
(numpy, GPU, small batches).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import Any

from .xp import exact_cpu_matmul, is_cpu_torch

# Below this many output elements the plain broadcast is as fast.
MIN_ELEMENTS = 8192

_CACHE: dict[tuple, Any] = {}


def enabled(x: Any, elements: int) -> bool:
    return is_cpu_torch(x) and elements >= MIN_ELEMENTS and x.dtype.is_floating_point and exact_cpu_matmul()


def _inference() -> bool:
    """Whether torch's inference mode is on. A tensor made under it is an inference tensor, which
    may not be written in place outside it (nor saved for backward), so each pool keeps its
    buffers apart by the mode they were made in."""
    import torch

    return torch.is_inference_mode_enabled()


def _matrix(
    name: str,
    shape: tuple[int, int],
    entries: Callable[[], Iterable[tuple[int, int, float]]],
    like: Any,
    key: tuple = (),
) -> Any:
    ck = (name, shape, key, like.dtype, str(like.device), _inference())
    w = _CACHE.get(ck)
    if w is None:
        import torch

        w = torch.zeros(shape, dtype=like.dtype, device=like.device)
        for r, c, v in entries():
            w[r, c] = v
        _CACHE[ck] = w
    return w


_SCRATCH = threading.local()
REUSE_SCRATCH = True


def scratch(name: str, shape: tuple[int, ...], like: Any) -> Any:
    """A per-thread reusable buffer ``name`` for an intermediate that never leaves the caller.

    Reusing it spares the allocator a fresh multi-MB block (and its page
    faults) every step; results handed to the user are always fresh.
    """
    import torch

    if not REUSE_SCRATCH:
        return torch.empty(shape, dtype=like.dtype, device=like.device)
    pool = getattr(_SCRATCH, "pool", None)
    if pool is None:
        pool = _SCRATCH.pool = {}
    ck = (name, shape, like.dtype, str(like.device), _inference())
    buf = pool.get(ck)
    if buf is None:
        if len(pool) > 16:
            pool.clear()
        buf = pool[ck] = torch.empty(shape, dtype=like.dtype, device=like.device)
    return buf


RESULT_POOL = 3  # result buffers kept per name and shape (0: always allocate)


def _use_count(t: Any) -> int:
    """How many tensors share ``t``'s storage (torch's own count; a large number where torch lacks it)."""
    import torch

    count = getattr(torch._C, "_storage_Use_Count", None)
    return count(t.untyped_storage()._cdata) if count is not None else 1 << 30


def result(name: str, shape: tuple[int, ...], like: Any, dtype: Any = None) -> Any:
    """A buffer for a result that is handed to the caller: one that no live tensor shares, else a new one.

    A result is as fresh as ``torch.empty``: a pooled buffer is reused only
    when nothing but the pool refers to its storage (no tensor, view or
    numpy array of it is alive anywhere) and the storage was never moved to
    shared memory, so no value the caller can still see is ever overwritten.
    Reuse spares the allocator a fresh multi-MB block, and its page faults,
    every step. ``dtype`` defaults to ``like``'s.
    """
    import torch

    dtype = like.dtype if dtype is None else dtype
    if RESULT_POOL <= 0:
        return torch.empty(shape, dtype=dtype, device=like.device)
    pools = getattr(_SCRATCH, "results", None)
    if pools is None:
        pools = _SCRATCH.results = {}
    ck = (name, shape, dtype, str(like.device), _inference())
    if ck not in pools and len(pools) >= 16:  # many shapes (tests, changing batch sizes): start afresh
        pools.clear()
    pool = pools.setdefault(ck, [])
    for buf in pool:
        # The caller only ever gets views (their own TensorImpl), so the storage's use count is
        # 2 (the pool's tensor and the temporary storage object of this check) once all are gone.
        if _use_count(buf) <= 2 and not buf.untyped_storage().is_shared():
            return buf.view(shape)
    buf = torch.empty(shape, dtype=dtype, device=like.device)
    if len(pool) < RESULT_POOL:
        pool.append(buf)
        return buf.view(shape)
    return buf


def _mm(x: Any, w: Any, out: Any = None) -> Any:
    import torch

    if out is None:
        return torch.mm(x, w)
    return torch.mm(x, w, out=out)


def norm_xy(v: Any) -> Any:
    """[..., K, 2] -> [..., K]: sqrt(x*x + y*y), the sum of squares by a matmul."""
    k = v.shape[-2]
    w = _matrix("sum2", (2 * k, k), lambda: [(2 * i + a, i, 1.0) for i in range(k) for a in (0, 1)], v)
    sq = v * v
    return _mm(sq.reshape(-1, 2 * k), w).reshape(tuple(v.shape[:-1])).sqrt_()


def repeat_xy(s: Any) -> Any:
    """[..., K] -> [..., K, 2] with both components equal to s (for scaling x/y vectors)."""
    k = s.shape[-1]
    w = _matrix("rep2", (k, 2 * k), lambda: [(i, 2 * i + a, 1.0) for i in range(k) for a in (0, 1)], s)
    return _mm(s.reshape(-1, k), w).reshape(tuple(s.shape) + (2,))


def outer_xy(uav_pos_m: Any, node_pos_m: Any, out: Any) -> None:
    """Write u_l - p_i into ``out`` [2, B, M, N]: out[0] the x, out[1] the y components."""
    m, n = uav_pos_m.shape[-2], node_pos_m.shape[-2]
    import torch

    x = torch.cat([uav_pos_m.reshape(-1, 2 * m), node_pos_m.reshape(-1, 2 * n)], -1)  # [B, 2(M+N)]
    for a in (0, 1):
        w = _matrix(
            "outer",
            (2 * (m + n), m * n),
            lambda a=a: [
                e
                for i in range(m)
                for l in range(n)
                for e in ((2 * i + a, i * n + l, -1.0), (2 * (m + l) + a, i * n + l, 1.0))
            ],
            uav_pos_m,
            key=(a,),
        )
        _mm(x, w, out=out[a].view(-1, m * n))


def tile_xy(v: Any, num_uavs: int, out: Any) -> None:
    """Write the node vectors v [B, N, 2] repeated per UAV into ``out`` [2, B, M, N]."""
    n = v.shape[-2]
    m = num_uavs
    vv = v.reshape(-1, 2 * n)
    for a in (0, 1):
        w = _matrix(
            "tile",
            (2 * n, m * n),
            lambda a=a: [(2 * l + a, i * n + l, 1.0) for i in range(m) for l in range(n)],
            v,
            key=(a, m),
        )
        _mm(vv, w, out=out[a].view(-1, m * n))


def count_over_uavs(x01: Any) -> Any:
    """[B, M, N] 0/1 floats (contiguous) -> [B, N] sums over the UAV axis (small integers: exact)."""
    m, n = x01.shape[-2], x01.shape[-1]
    w = _matrix("count", (m * n, n), lambda: [(i * n + l, l, 1.0) for i in range(m) for l in range(n)], x01)
    return _mm(x01.reshape(-1, m * n), w).reshape(tuple(x01.shape[:-2]) + (n,))


def pair_diff_xy(pos_m: Any, iu: list[int], ju: list[int]) -> tuple[Any, Any]:
    """[B, M, 2] -> (x_i - x_j, y_i - y_j) for the pairs (iu, ju), each [B, P] contiguous."""
    m = pos_m.shape[-2]
    p = len(iu)
    flat = pos_m.reshape(-1, 2 * m)
    res = []
    for a in (0, 1):
        w = _matrix(
            "pairs",
            (2 * m, p),
            lambda a=a: [
                e for q, (i, j) in enumerate(zip(iu, ju)) for e in ((2 * i + a, q, 1.0), (2 * j + a, q, -1.0))
            ],
            pos_m,
            key=(a, m),
        )
        res.append(_mm(flat, w).reshape(tuple(pos_m.shape[:-2]) + (p,)))
    return res[0], res[1]


def spread_pairs(x: Any, slot: list[int], num_uavs: int, antisymmetric: bool, out: Any) -> None:
    """[R, P] pair values (pair (i, j), i < j, holds a_i - a_j or a symmetric value) -> ``out`` [R, M*M].

    ``slot`` is the pair slot table of ``channel`` (slot 0 the diagonal). Slot
    (i, k) gets the value of the pair {i, k}: negated above the diagonal
    when ``antisymmetric`` (so slot (i, k) holds a_k - a_i), and 0 on the diagonal.
    """
    m = num_uavs

    def entries():
        for c, s in enumerate(slot):
            if s > 0:
                i, k = divmod(c, m)
                yield s - 1, c, (-1.0 if (antisymmetric and i < k) else 1.0)

    w = _matrix("spread_sign" if antisymmetric else "spread", (x.shape[-1], m * m), entries, x, key=(m,))
    _mm(x, w, out=out)


def pairs_to_matrix(x: Any, slot: list[int], num_uavs: int) -> Any:
    """[B, P] pair values -> [B, M, M] symmetric, 0 on the diagonal (slot 0 is the diagonal)."""
    p = x.shape[-1]
    m = num_uavs
    w = _matrix("spread", (p, m * m), lambda: [(s - 1, c, 1.0) for c, s in enumerate(slot) if s > 0], x, key=(m,))
    return _mm(x.reshape(-1, p), w).reshape(tuple(x.shape[:-1]) + (m, m))


def interleave(planes: Any, scale: tuple[float, ...], name: str | None = None) -> Any:
    """[C, *shape] contiguous planes -> [*shape, C] with feature c multiplied by scale[c].

    One elementwise product that reads the planes in order and writes through the result's
    channel-first view: each value is one exactly rounded product, as in the broadcast form
    (a masked -0.0 stays -0.0). A product with the diagonal scale matrix gave the same values,
    but BLAS runs a [rows, C] x [C, C] product with C = 5 about 3x slower than this at 4096 envs.

    With ``name`` the result lives in a ``result`` buffer of that name."""
    import torch

    c = planes.shape[0]
    shape = tuple(planes.shape[1:])
    w = _matrix("scale", (c, 1), lambda: [(i, 0, s) for i, s in enumerate(scale)], planes, key=tuple(scale))
    out = (
        torch.empty(shape + (c,), dtype=planes.dtype, device=planes.device)
        if name is None
        else result(name, shape + (c,), planes)
    )
    torch.mul(planes, w.view((c,) + (1,) * len(shape)), out=out.movedim(-1, 0))
    return out


def interleave_pair(a: Any, b: Any) -> Any:
    """[B, M, 2] and [B, M, 2] -> [B, M, 4] = cat([a, b], -1), as two gathers."""
    m = a.shape[-2]
    import torch

    wa = _matrix("cat_a", (2 * m, 4 * m), lambda: [(2 * i + k, 4 * i + k, 1.0) for i in range(m) for k in (0, 1)], a)
    wb = _matrix(
        "cat_b", (2 * m, 4 * m), lambda: [(2 * i + k, 4 * i + 2 + k, 1.0) for i in range(m) for k in (0, 1)], a
    )
    out = torch.mm(a.reshape(-1, 2 * m), wa)
    out.addmm_(b.reshape(-1, 2 * m), wb)
    return out.reshape(tuple(a.shape[:-1]) + (4,))
