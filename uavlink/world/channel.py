"""The 60 GHz UAV-to-UAV channel (paper eqs. snr_polese .. shadow_polese, design.md#channel).

Pure functions over arrays with leading batch dimensions. The shadowing
draw of a pair (i, j) at a step is a counter-based function of
(scenario key, step, min(i, j), max(i, j)), so it is symmetric and every
consumer (env, radio, trace checker) sees the same value.

The link quantities are computed once per unordered pair ("pair space",
a trailing axis of M(M-1)/2 pairs (i < j) in row-major order) and spread
to the symmetric [..., M, M] matrices by one gather.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import gather, rng
from .params import ChannelParams
from .rng import STREAM_SHADOW, combine, hash_keys, normal_from_hash
from .xp import backend, device, float_to_bool, ge_float, is_torch, namespace


def path_loss_db(distance_m: Any, ch: ChannelParams, shadow_db: Any = 0.0) -> Any:
    """PL = PL_FS,d0 + 10 n_CI log10(d / d0) + X (d clamped to >= d0)."""
    xp = namespace(distance_m)
    d = xp.clip(distance_m, min=ch.ref_distance_m)
    return ch.fspl_ref_db + 10.0 * ch.n_ci * xp.log10(d / ch.ref_distance_m) + shadow_db


def snr_db(distance_m: Any, ch: ChannelParams, shadow_db: Any = 0.0) -> Any:
    """SNR = P_t G_t G_r g / P_n in dB, with g = 10^(-PL/10)."""
    return ch.tx_power_dbm + ch.tx_gain_dbi + ch.rx_gain_dbi - path_loss_db(distance_m, ch, shadow_db) - ch.noise_dbm


def _snr_db_fast(distance_m: Any, ch: ChannelParams, shadow_db: Any) -> Any:
    """``snr_db`` with the same float operations in the same order, on the raw backend."""
    xp = backend(distance_m)
    d = distance_m.clamp_min(ch.ref_distance_m) if is_torch(distance_m) else np.maximum(distance_m, ch.ref_distance_m)
    pl = ch.fspl_ref_db + 10.0 * ch.n_ci * xp.log10(d / ch.ref_distance_m) + shadow_db
    return ch.tx_power_dbm + ch.tx_gain_dbi + ch.rx_gain_dbi - pl - ch.noise_dbm


def shadowing_db(key: Any, step: Any, i: Any, j: Any, ch: ChannelParams, dtype: Any = None) -> Any:
    """X_ij ~ N(0, sigma^2) for the unordered pair {i, j} at ``step`` of scenario ``key``.

    All arguments broadcast; ``key`` and ``step`` are int64 arrays (or ints).
    """
    xp = namespace(key) if not isinstance(key, int) else namespace(i)
    lo = xp.minimum(i, j)
    hi = xp.maximum(i, j)
    h = hash_keys(key, STREAM_SHADOW, step, lo, hi)
    return ch.shadow_sigma_db * normal_from_hash(h, dtype)


# ---------------------------------------------------------------------------
# Pair space.

_PAIR_CACHE: dict[int, tuple[list[int], list[int], list[int]]] = {}


def _pairs(m: int) -> tuple[list[int], list[int], list[int]]:
    if m not in _PAIR_CACHE:
        iu, ju, slot = [], [], [0] * (m * m)
        for i in range(m):
            for j in range(i + 1, m):
                iu.append(i)
                ju.append(j)
                slot[i * m + j] = slot[j * m + i] = len(iu)
        _PAIR_CACHE[m] = (iu, ju, slot)
    return _PAIR_CACHE[m]


def _upper_pairs(m: int) -> tuple[list[int], list[int]]:
    iu, ju, _ = _pairs(m)
    return iu, ju


def _pair_slot(m: int) -> list[int]:
    return _pairs(m)[2]


_INDEX_CACHE: dict[tuple, Any] = {}


def _cached_index(kind: str, m: int, like: Any) -> Any:
    """The pair index arrays of ``_pairs`` on ``like``'s backend/device (cached)."""
    dev = like.device if is_torch(like) else None
    ck = (kind, m, is_torch(like), str(dev))
    out = _INDEX_CACHE.get(ck)
    if out is None:
        iu, ju, slot = _pairs(m)
        if kind == "u32":  # (lo + GOLDEN, hi + GOLDEN) as uint32, for combine_u32
            out = (
                np.array([rng.key_u32(i) for i in iu], dtype=np.uint32),
                np.array([rng.key_u32(j) for j in ju], dtype=np.uint32),
            )
        else:
            vals = {"iu": iu, "ju": ju, "slot": slot}[kind]
            if is_torch(like):
                import torch

                out = torch.as_tensor(vals, dtype=torch.int64, device=dev)
            else:
                out = np.asarray(vals, dtype=np.int64)
        _INDEX_CACHE[ck] = out
    return out


def _np_float(dtype: Any) -> Any:
    """numpy dtype of a torch or numpy float dtype."""
    if isinstance(dtype, np.dtype) or dtype in (np.float32, np.float64):
        return np.dtype(dtype)
    import torch

    return {
        torch.float32: np.dtype(np.float32),
        torch.float64: np.dtype(np.float64),
        torch.float16: np.dtype(np.float16),
    }[dtype]


def pair_shadowing_db_pairs(key: Any, step: Any, num_uavs: int, ch: ChannelParams, like: Any) -> Any:
    """X of each unordered pair, [..., M(M-1)/2], for per-env ``key`` and ``step`` of shape [...].

    The value equals ``shadowing_db(key, step, i, j)``; ``like`` gives the
    float dtype, backend and device of the result.
    """
    m = num_uavs
    if is_torch(key) and key.device.type != "cpu":
        # Accelerator: the int64 hash on the device.
        lo = _cached_index("iu", m, key)
        hi = _cached_index("ju", m, key)
        prefix = hash_keys(key, STREAM_SHADOW, step)[..., None]
        h = combine(combine(prefix, lo), hi)
        return ch.shadow_sigma_db * normal_from_hash(h, like.dtype)
    if not is_torch(key) and not is_torch(like):
        block = _one_env_block(key, step)
        if block is not None:
            return (
                _shadow_block(block[0], block[1], m, ch, np.dtype(like.dtype))[block[2]]
                .reshape(block[3] + (-1,))
                .copy()
            )
    return _pair_shadowing_u32(key, step, m, ch, like)


def _pair_shadowing_u32(key: Any, step: Any, m: int, ch: ChannelParams, like: Any) -> Any:
    """``pair_shadowing_db_pairs`` on numpy and CPU torch: the same bits from the uint32 hash."""
    lo_k, hi_k = _cached_index("u32", m, key)
    prefix = rng.hash_keys_u32(key, STREAM_SHADOW, step)
    h = rng.combine_u32(prefix[..., None], lo_k)
    h = rng.combine_u32(h, hi_k)
    u: Any = rng.normal_uniforms_u32(h, _np_float(like.dtype))  # numpy, or torch for a torch ``like``
    if is_torch(like):
        import torch

        u = torch.from_numpy(u)
    return ch.shadow_sigma_db * rng.box_muller(u[0], u[1])


SHADOW_BLOCK_STEPS = 256
"""Steps of one episode's shadowing that the single-env path draws at once (0: draw every step)."""

_SHADOW_BLOCKS: dict[tuple, np.ndarray] = {}


def _one_env_block(key: Any, step: Any) -> tuple[int, int, int, tuple[int, ...]] | None:
    """(key, first step of the block, row in it, result's leading shape) for one numpy env, else None."""
    ks, ts = np.shape(key), np.shape(step)
    if SHADOW_BLOCK_STEPS <= 0 or ks not in ((), (1,)) or ts not in ((), (1,)):
        return None
    k, t = int(key[0] if ks else key), int(step[0] if ts else step)
    if t < 0:
        return None
    return k, t - t % SHADOW_BLOCK_STEPS, t % SHADOW_BLOCK_STEPS, (1,) if ks or ts else ()


def _shadow_block(key: int, first_step: int, m: int, ch: ChannelParams, dtype: np.dtype) -> np.ndarray:
    """X of every pair at steps first_step .. first_step + SHADOW_BLOCK_STEPS - 1 of ``key``, [steps, P].

    A single env draws the shadowing of a whole block of steps in one vectorised hash
    (elementwise, so each value is the per-step draw's) instead of a dozen small numpy calls
    every step. The block is read-only; the caller gets a fresh array."""
    ck = (key, first_step, m, ch.shadow_sigma_db, dtype)
    tab = _SHADOW_BLOCKS.get(ck)
    if tab is None:
        if len(_SHADOW_BLOCKS) >= 64:
            _SHADOW_BLOCKS.clear()
        n = SHADOW_BLOCK_STEPS
        steps = np.arange(first_step, first_step + n, dtype=np.int64)
        tab = _pair_shadowing_u32(np.full(n, key, dtype=np.int64), steps, m, ch, np.empty(0, dtype))
        tab.flags.writeable = False
        _SHADOW_BLOCKS[ck] = tab
    return tab


def pair_offset_xy(pos_m: Any) -> tuple[Any, Any]:
    """[..., M, 2] vectors a -> (x, y) components of a_i - a_j for each unordered pair i < j, [..., M(M-1)/2]."""
    m = pos_m.shape[-2]
    if pos_m.ndim == 3 and gather.enabled(pos_m, pos_m.shape[0] * m * m):
        iu, ju, _ = _pairs(m)
        return gather.pair_diff_xy(pos_m, iu, ju)
    iu = _cached_index("iu", m, pos_m)
    ju = _cached_index("ju", m, pos_m)
    pos_x, pos_y = pos_m[..., 0], pos_m[..., 1]
    dx = _take_last(pos_x, iu) - _take_last(pos_x, ju)
    dy = _take_last(pos_y, iu) - _take_last(pos_y, ju)
    return dx, dy


def pair_distance_m(pos_m: Any, offset_xy: Any = None) -> Any:
    """[..., M, 2] positions -> [..., M(M-1)/2] distance of each unordered pair.

    ``offset_xy`` is ``pair_offset_xy(pos_m)`` when the caller has it already."""
    dx, dy = pair_offset_xy(pos_m) if offset_xy is None else offset_xy
    return backend(dx).sqrt(dx * dx + dy * dy)


def _take_last(x: Any, idx: Any) -> Any:
    """x[..., idx] (torch: index_select, several times faster than advanced indexing)."""
    if is_torch(x):
        import torch

        return torch.index_select(x, x.ndim - 1, idx)
    return x[..., idx]


def pair_snr_db(pos_m: Any, key: Any, step: Any, ch: ChannelParams, dist_m: Any = None) -> Any:
    """[..., M(M-1)/2] SNR (dB) of each unordered pair of UAVs ([..., M, 2] positions).

    ``dist_m`` is ``pair_distance_m(pos_m)`` when the caller has it already
    (the observation shares it with the UAV entity encoding)."""
    dist = pair_distance_m(pos_m) if dist_m is None else dist_m
    shadow = pair_shadowing_db_pairs(key, step, pos_m.shape[-2], ch, dist)
    return _snr_db_fast(dist, ch, shadow)


def pairs_to_matrix(pairs: Any, diagonal: Any, num_uavs: int) -> Any:
    """Spread [..., P] pair values to a symmetric [..., M, M] matrix with ``diagonal`` (a scalar)."""
    xp = backend(pairs)
    lead = tuple(pairs.shape[:-1])
    if is_torch(pairs):
        diag = pairs.new_full(lead + (1,), diagonal)
    else:
        diag = np.full(lead + (1,), diagonal, dtype=pairs.dtype)
    flat = xp.concat([diag, pairs], -1)  # slot 0 is the diagonal
    out = _take_last(flat, _cached_index("slot", num_uavs, pairs))
    return out.reshape(lead + (num_uavs, num_uavs))


_DIAG_CACHE: dict[tuple, Any] = {}


def _diagonal_snr_db(ch: ChannelParams, like: Any) -> float:
    """The SNR that ``snr_db`` gives at distance 0 with no shadowing, in ``like``'s dtype and backend."""
    ck = (ch, is_torch(like), str(like.dtype))
    if ck not in _DIAG_CACHE:
        z = like.new_zeros((1,)).cpu() if is_torch(like) else np.zeros((1,), dtype=like.dtype)
        _DIAG_CACHE[ck] = float(_snr_db_fast(z, ch, z)[0])
    return _DIAG_CACHE[ck]


def pair_shadowing_db(key: Any, step: Any, num_uavs: int, ch: ChannelParams, dtype: Any = None) -> Any:
    """Symmetric [..., M, M] shadowing matrix (zero diagonal) for per-env ``key`` and ``step`` of shape [...].

    Only the M(M-1)/2 unordered pairs are drawn, then scattered to both halves.
    """
    like: Any
    if is_torch(key):
        import torch

        like = torch.empty((0,), dtype=dtype if dtype is not None else torch.float64, device=key.device)
    else:
        like = np.empty((0,), dtype=dtype if dtype is not None else np.float64)
    x = pair_shadowing_db_pairs(key, step, num_uavs, ch, like)
    return pairs_to_matrix(x, 0.0, num_uavs)


def pairwise_distance_m(pos: Any) -> Any:
    """[..., M, D] positions -> [..., M, M] Euclidean distances (2-D or 3-D)."""
    xp = namespace(pos)
    diff = pos[..., :, None, :] - pos[..., None, :, :]
    return xp.sqrt(xp.sum(diff * diff, axis=-1))


def link_snr_db(pos: Any, key: Any, step: Any, ch: ChannelParams) -> Any:
    """[..., M, M] SNR in dB between every pair of UAVs (diagonal: distance 0, no shadowing)."""
    m = pos.shape[-2]
    if pos.shape[-1] != 2:  # 3-D positions: the general path
        dist = pairwise_distance_m(pos)
        shadow = pair_shadowing_db(key, step, m, ch, dtype=pos.dtype)
        return snr_db(dist, ch, shadow)
    snr = pair_snr_db(pos, key, step, ch)
    return pairs_to_matrix(snr, _diagonal_snr_db(ch, snr), m)


def pair_adjacency(pair_snr: Any, ch: ChannelParams, comm: str, num_uavs: int) -> Any:
    """The [..., M, M] adjacency (False on the diagonal) from pair SNRs ([..., P], unused under 'uc')."""
    if comm == "rc":
        if pair_snr.ndim == 2 and gather.enabled(pair_snr, pair_snr.shape[0] * num_uavs * num_uavs):
            return float_to_bool(gather.pairs_to_matrix(ge_float(pair_snr, ch.tau_db), _pair_slot(num_uavs), num_uavs))
        return pairs_to_matrix(pair_snr >= ch.tau_db, False, num_uavs)
    if comm == "uc":
        return complete_graph(pair_snr, num_uavs)
    raise ValueError(f"comm must be 'uc' or 'rc', got {comm!r}")


def complete_graph(like: Any, num_uavs: int) -> Any:
    """The 'uc' adjacency: every pair connected, no self-loop, [..., M, M] for ``like`` of shape [..., *]."""
    lead = tuple(like.shape[:-1])
    m = num_uavs
    if is_torch(like):
        import torch

        eye = torch.eye(m, dtype=torch.bool, device=like.device)
        return (~eye).expand(lead + (m, m)).clone()
    return np.broadcast_to(~np.eye(m, dtype=bool), lead + (m, m)).copy()


def adjacency(snr: Any, ch: ChannelParams, comm: str) -> Any:
    """A_ij = 1[SNR_ij >= tau] under 'rc'; the complete graph under 'uc'. The diagonal is False."""
    xp = namespace(snr)
    m = snr.shape[-1]
    eye = xp.eye(m, dtype=xp.bool, device=device(snr))
    if comm == "uc":
        a = xp.ones(snr.shape, dtype=xp.bool, device=device(snr))
    elif comm == "rc":
        a = snr >= ch.tau_db
    else:
        raise ValueError(f"comm must be 'uc' or 'rc', got {comm!r}")
    return a & ~eye
