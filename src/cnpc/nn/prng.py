"""JAX's default random numbers (``jax.random`` with Threefry-2x32) in NumPy, for the networks' initial weights.

The networks start from uniform weights drawn by `jax.random` (`cnpc.nn.elman.init_params`,
`cnpc.nn.mlp.init_mlp`, `cnpc.identify.model.initial_model`).  Drawn by JAX, each draw is a program
XLA compiles: the identifier's initial weights took 1.1 s to compile and the feedforward network's
0.4 s, in a cold run whose whole compile was 13 s, for a few hundred numbers (XLA's CPU lowering
of the hash is a loop of many small kernels).  These functions give the same numbers, bit for bit,
from NumPy.

A key is JAX's raw key, ``uint32[2]`` (``np.asarray(jax.random.PRNGKey(seed))`` is ``key(seed)``).
The hash is Threefry-2x32 with 20 rounds (Salmon et al., "Parallel random numbers: as easy as
1, 2, 3", SC 2011), counters laid out as JAX lays them out by default (``jax_threefry_partitionable``):

- ``key(seed)``: ``(seed >> 32, seed & 0xFFFFFFFF)`` of the 64-bit seed;
- ``split(k, n)``: the hash of the counters ``(0, i)``, i < n, each pair of outputs a key;
- ``fold_in(k, d)``: the hash of the one counter pair ``(d >> 32, d & 0xFFFFFFFF)``;
- ``uniform(k, shape, lo, hi)``: 64 bits a number (the pair ``(hi32, lo32)`` of the hash of the
  counters ``(i >> 32, i & 0xFFFFFFFF)`` of the flat index i), the top 52 the mantissa of a
  number u in [1, 2), and ``max(lo, (u − 1)·(hi − lo) + lo)``.

The last product and sum are one rounding, as XLA's CPU backend compiles them (a fused
multiply-add): `_fma` computes them exactly in rationals and rounds once.  `tests/test_identify.py`
checks every function against `jax.random`.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = np.uint32(0x1BD11BDA)
_LOW = np.uint64(0xFFFFFFFF)


def _threefry(k: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Threefry-2x32 (20 rounds) of the counter pairs ``(x0, x1)`` (uint32 arrays of one shape) under key ``k``."""
    ks = (k[0], k[1], k[0] ^ k[1] ^ _PARITY)
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = x0 ^ ((x1 << np.uint32(r)) | (x1 >> np.uint32(32 - r)))
        x0, x1 = x0 + ks[(i + 1) % 3], x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def _counters(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The 64-bit counters 0 … n − 1 as (high, low) uint32 halves."""
    i = np.arange(n, dtype=np.uint64)
    return (i >> np.uint64(32)).astype(np.uint32), (i & _LOW).astype(np.uint32)


def key(seed: int) -> np.ndarray:
    """``jax.random.PRNGKey(seed)``'s data: ``uint32[2]``."""
    s = np.int64(seed).view(np.uint64)
    return np.array([s >> np.uint64(32), s & _LOW], dtype=np.uint32)


def split(k: np.ndarray, n: int) -> np.ndarray:
    """``jax.random.split(k, n)``: ``(n, 2)`` uint32, a key a row."""
    with np.errstate(over="ignore"):
        return np.stack(_threefry(np.asarray(k, np.uint32), *_counters(n)), axis=1)


def fold_in(k: np.ndarray, data: int) -> np.ndarray:
    """``jax.random.fold_in(k, data)``."""
    d = key(data)
    with np.errstate(over="ignore"):
        x0, x1 = _threefry(np.asarray(k, np.uint32), d[:1], d[1:])
    return np.concatenate([x0, x1])


def _fma(a: np.ndarray, b: float, c: float) -> np.ndarray:
    """``a·b + c`` rounded once (float64), element by element."""
    fb, fc = Fraction(b), Fraction(c)
    return np.array([float(Fraction(x) * fb + fc) for x in a.ravel().tolist()]).reshape(a.shape)


def uniform(k: np.ndarray, shape: tuple[int, ...], lo: float, hi: float) -> np.ndarray:
    """``jax.random.uniform(k, shape, float64, lo, hi)``.

    Examples
    --------
    >>> uniform(key(0), (3,), -1.0, 1.0).round(6).tolist()
    [-0.163086, -0.567409, 0.930643]
    """
    n = int(np.prod(shape))
    with np.errstate(over="ignore"):
        hi32, lo32 = _threefry(np.asarray(k, np.uint32), *_counters(n))
    bits = (hi32.astype(np.uint64) << np.uint64(32)) | lo32.astype(np.uint64)
    one = np.array(1.0).view(np.uint64)
    u = ((bits >> np.uint64(12)) | one).view(np.float64) - 1.0  # [0, 1), 52 random mantissa bits
    lo, hi = float(lo), float(hi)
    return np.maximum(lo, _fma(u, float(np.float64(hi) - np.float64(lo)), lo)).reshape(shape)
