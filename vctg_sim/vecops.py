"""Small float64 vector helpers of the simulator's hot loops: BLAS-free contractions and
compensated (TwoSum) addition.

Shapes: ``[n, dim]`` arrays of positions, forces or displacements (any units; the
helpers are unit-agnostic).  numpy only.
"""
from __future__ import annotations

import numpy as np

__all__ = ["dot", "rownorm2", "two_sum_add"]


def dot(a: np.ndarray, b: np.ndarray) -> float:
    """Full contraction ``sum_ik a_ik b_ik`` of two ``[n, dim]`` arrays -> float.

    einsum, not BLAS: a BLAS dot threads badly when the machine is oversubscribed
    (measured 100x slower at n ~ 1e4)."""
    return float(np.einsum("ij,ij->", a, b))


def rownorm2(a: np.ndarray) -> np.ndarray:
    """Row-wise squared norms ``[n]`` of ``a [n, dim]`` (units of ``a`` squared).

    Squares in one contiguous pass, then the ``dim`` columns added in order (the same
    rounding as ``a0^2 + a1^2 (+ a2^2)``): 1.5-1.7x faster than squaring strided columns, and
    faster than ``einsum('ij,ij->i')`` (which, in 3D, also rounds differently)."""
    sq = a * a
    if a.shape[1] == 1:
        return sq[:, 0].copy()
    out = sq[:, 0] + sq[:, 1]
    for k in range(2, a.shape[1]):
        out += sq[:, k]
    return out


def two_sum_add(hi: np.ndarray, lo: np.ndarray, step) -> None:
    """In place ``hi + lo += step`` in compensated (double-double like) arithmetic.

    ``hi`` ``[n, dim]`` carries the float64 values, ``lo`` (same shape) the rounding error
    (``|lo| <= ulp(hi)/2`` after renormalisation); ``step`` broadcasts against ``hi``.
    Knuth's TwoSum, then a fast renormalisation.
    """
    s = hi + step
    bb = s - hi
    err = (hi - (s - bb)) + (step - bb)
    lo += err
    t = s + lo
    lo -= t - s
    hi[...] = t
