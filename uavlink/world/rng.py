"""Counter-based random numbers.

Every random draw of the world is a pure function of integer keys
(scenario, stream, step, index...). So separate processes (the env, the
flight-stack world, the radio, a trace checker) compute the same value
without sharing state, a batched env equals B single envs by construction,
and no global RNG is ever touched.

Integers stay in [0, 2**32) inside int64 arrays and every multiplier is
below 2**31, so products never overflow int64 in numpy or torch.

The same hash has a second, faster implementation over numpy ``uint32``
arrays (``*_u32``), where 32-bit wrap-around replaces the masks: it gives
the same bits, and the world uses it for numpy and CPU-torch arrays (torch
has no uint32 shifts). The int64 one serves GPU tensors and python ints.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .xp import backend, is_torch, namespace, numel

_M32 = 0xFFFFFFFF
# Multipliers of a low-bias 32-bit integer hash (hash-prospector family), both < 2**31.
_C1 = 0x21F0AAAD
_C2 = 0x735A2D97
_GOLDEN = 0x9E3779B9

# Streams: one id per kind of draw, so that adding a draw never shifts another.
STREAM_UAV_INIT = 1
STREAM_NODE_INIT = 2
STREAM_NODE_WAYPOINT = 3
STREAM_NODE_SPEED = 4
STREAM_SHADOW = 5
STREAM_EXTRA_LOSS = 6
STREAM_RESPONSE_TAU = 7

# Box-Muller's two derived uniforms fold these keys into the hash.
_NORMAL_KEYS = (0x51ED, 0xA5A5)


def mix32(x: Any) -> Any:
    """Bijective avalanche mix of integers in [0, 2**32)."""
    x = x & _M32
    x = x ^ (x >> 16)
    x = (x * _C1) & _M32
    x = x ^ (x >> 15)
    x = (x * _C2) & _M32
    x = x ^ (x >> 15)
    return x


def combine(h: Any, k: Any) -> Any:
    """Fold key ``k`` into hash ``h`` (order matters)."""
    return mix32(h ^ ((k + _GOLDEN) & _M32))


def hash_keys(*keys: Any) -> Any:
    """Hash a sequence of integer keys (python ints or int64 arrays, broadcast)."""
    h = mix32(keys[0] + _GOLDEN)
    for k in keys[1:]:
        h = combine(h, k)
    return h


def scenario_key(seed: int, episode: int = 0) -> int:
    """The 32-bit key of one episode of one seed (python ints, any size >= 0)."""
    if seed < 0 or episode < 0:
        raise ValueError(f"seed and episode must be >= 0, got {seed}, {episode}")
    h = int(hash_keys(seed & _M32))
    h = int(combine(h, (seed >> 32) & _M32))
    return int(combine(h, episode & _M32))


def uniform(h: Any, dtype: Any = None) -> Any:
    """Map 32-bit hashes to floats strictly inside (0, 1) with 24-bit resolution."""
    xp = namespace(h)
    dtype = dtype if dtype is not None else xp.float64
    return (xp.astype(h >> 8, dtype) + 0.5) * (1.0 / 16777216.0)


def normal_from_hash(h: Any, dtype: Any = None) -> Any:
    """A standard normal per hash, by Box-Muller over two derived uniforms."""
    u1 = uniform(combine(h, _NORMAL_KEYS[0]), dtype)
    u2 = uniform(combine(h, _NORMAL_KEYS[1]), dtype)
    return box_muller(u1, u2)


def box_muller(u1: Any, u2: Any) -> Any:
    """sqrt(-2 ln u1) cos(2 pi u2), on the uniforms' own backend."""
    xp = backend(u1)
    return xp.sqrt(-2.0 * xp.log(u1)) * xp.cos((2.0 * math.pi) * u2)


# ---------------------------------------------------------------------------
# The same hash over numpy uint32 (identical bits, fewer and cheaper ops).

_U32 = np.uint32


def to_u32(x: Any) -> np.ndarray:
    """Low 32 bits of integer keys (python int, numpy or CPU-torch int array) as numpy uint32."""
    if is_torch(x):
        x = x.numpy()
    return np.asarray(x).astype(_U32)


def key_u32(k: int) -> np.uint32:
    """The constant ``(k + GOLDEN) mod 2**32`` that ``combine`` folds in."""
    return _U32((k + _GOLDEN) & _M32)


def mix32_u32(x: np.ndarray) -> np.ndarray:
    """``mix32`` on uint32 arrays (at least 1-d, so numpy wraps without scalar-overflow warnings)."""
    return _mix32_u32_inplace(x.copy())


def _mix32_u32_inplace(x: np.ndarray) -> np.ndarray:
    """``mix32_u32`` overwriting ``x`` (a fresh temporary), with one scratch array."""
    t = np.right_shift(x, 16)
    np.bitwise_xor(x, t, out=x)
    np.multiply(x, _U32(_C1), out=x)
    np.right_shift(x, 15, out=t)
    np.bitwise_xor(x, t, out=x)
    np.multiply(x, _U32(_C2), out=x)
    np.right_shift(x, 15, out=t)
    np.bitwise_xor(x, t, out=x)
    return x


def combine_u32(h: np.ndarray, k: Any) -> np.ndarray:
    """``combine`` on uint32: ``k`` is an int, or a uint32 array already offset by ``key_u32``."""
    if isinstance(k, (int, np.integer)):
        k = key_u32(int(k))
    return _mix32_u32_inplace(np.bitwise_xor(h, k))


def hash_keys_u32(*keys: Any) -> np.ndarray:
    """``hash_keys`` as uint32 (keys: python ints or integer arrays, broadcast)."""
    arrays = [k for k in keys if not isinstance(k, (int, np.integer))]
    scalar = all(np.ndim(k) == 0 for k in arrays)
    if arrays and max(numel(k) if is_torch(k) else np.size(k) for k in arrays) <= 4:
        # A few envs (the single env, the flight stack): python ints beat numpy calls.
        cols = np.broadcast_arrays(*[np.asarray(k.numpy() if is_torch(k) else k) for k in arrays])
        shape = cols[0].shape
        flat = [c.reshape(-1).tolist() for c in cols]
        out = []
        for e in range(len(flat[0]) if flat else 1):
            it = iter(range(len(flat)))
            vals = [int(k) if isinstance(k, (int, np.integer)) else flat[next(it)][e] for k in keys]
            out.append(int(hash_keys(*vals)))
        h = np.asarray(out, dtype=_U32).reshape(shape)
        return h.reshape(()) if scalar else (h if h.ndim else h.reshape(1))
    first = keys[0]
    if isinstance(first, (int, np.integer)):
        h = np.array([(int(first) + _GOLDEN) & _M32], dtype=_U32)
    else:
        h = np.atleast_1d(to_u32(first)) + _U32(_GOLDEN)
    h = _mix32_u32_inplace(h)
    for k in keys[1:]:
        if isinstance(k, (int, np.integer)):
            h = combine_u32(h, int(k))
        else:
            h = combine_u32(h, np.atleast_1d(to_u32(k)) + _U32(_GOLDEN))
    return h.reshape(()) if scalar else h


def uniform_u32(h: np.ndarray, dtype: Any = np.float64) -> np.ndarray:
    """``uniform`` of uint32 hashes (the 24-bit mapping is exact in float32 and float64)."""
    u = (h >> 8).astype(dtype)
    u += 0.5
    u *= 1.0 / 16777216.0
    return u


def normal_uniforms_u32(h: np.ndarray, dtype: Any = np.float64) -> np.ndarray:
    """Box-Muller's two uniforms [2, *h.shape] of ``normal_from_hash(h)``."""
    ks = np.array([key_u32(k) for k in _NORMAL_KEYS], dtype=_U32).reshape((2,) + (1,) * h.ndim)
    return uniform_u32(_mix32_u32_inplace(h[None] ^ ks), dtype)
