"""Small float64 vector helpers of the simulator's hot loops: BLAS-free contractions and
compensated (TwoSum) addition.

Shapes: ``[n, dim]`` arrays of positions, forces or displacements (any units; the
helpers are unit-agnostic).  numpy only.
"""
from __future__ import annotations

import numpy as np

__all__ = ["dot", "rownorm2", "two_sum_add", "csr_matvec"]


def _c_kernels():
    """numpy's ``einsum`` and scipy's CSR mat-vec C loops, called without their Python
    dispatch (~3 us and ~5 us per call: a sixth of a FIRE iteration at N = 1024).  Each is
    checked once against the public route on a small problem (same bits); if a private
    name is missing or disagrees, the public route is used instead."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((7, 3)), rng.standard_normal((7, 3))
    einsum = np.einsum
    try:
        from numpy._core._multiarray_umath import c_einsum
        if c_einsum("ij,ij->", a, b) == np.einsum("ij,ij->", a, b):
            einsum = c_einsum
    except Exception:          # noqa: BLE001 -- any failure means: use the public route
        pass
    import scipy.sparse as sparse

    def matvec_public(A, x):
        return A @ x
    matvec = matvec_public
    try:
        from scipy.sparse._sparsetools import csr_matvec as c_matvec

        def matvec_c(A, x):
            y = np.zeros(A.shape[0])
            c_matvec(A.shape[0], A.shape[1], A.indptr, A.indices, A.data, x, y)
            return y
        A = sparse.random(9, 5, density=0.5, format="csr", random_state=1)
        xv = rng.standard_normal(5)
        if np.array_equal(matvec_c(A, xv), A @ xv):
            matvec = matvec_c
    except Exception:          # noqa: BLE001
        pass
    return einsum, matvec


_einsum, _csr_matvec = _c_kernels()


def dot(a: np.ndarray, b: np.ndarray) -> float:
    """Full contraction ``sum_ik a_ik b_ik`` of two ``[n, dim]`` arrays -> float.

    einsum (the bits of ``np.einsum``), not BLAS: a BLAS dot threads badly when the machine
    is oversubscribed (measured 100x slower at n ~ 1e4)."""
    return float(_einsum("ij,ij->", a, b))


def csr_matvec(A, x: np.ndarray) -> np.ndarray:
    """``A @ x`` ``[A.shape[0]]`` (the same bits) for a scipy CSR matrix ``A`` with float64
    data and a C-contiguous float64 ``x`` of exactly ``A.shape[1]`` entries.  The caller
    guarantees the length: scipy's C loop does not check it."""
    return _csr_matvec(A, x)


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
