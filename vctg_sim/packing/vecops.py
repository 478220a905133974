"""Small float64 vector helpers of the simulator's hot loops: BLAS-free contractions and
compensated (TwoSum) addition.

Shapes: ``[n, dim]`` arrays of positions, forces or displacements (any units; the
helpers are unit-agnostic).  numpy only.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as _sparse

# numpy's and scipy's C loops behind einsum, CSR @ vector and CSR -> CSC (private names:
# each is checked against its public route below and replaced by it if missing or unequal)
try:
    from numpy._core._multiarray_umath import c_einsum as _c_einsum
except ImportError:
    _c_einsum = None
try:
    from scipy.sparse._sparsetools import csr_matvec as _c_csr_matvec
    from scipy.sparse._sparsetools import csr_tocsc as _c_csr_tocsc
except ImportError:
    _c_csr_matvec = _c_csr_tocsc = None

__all__ = [
    "dot",
    "rownorm2",
    "two_sum",
    "two_product",
    "two_sum_add",
    "csr_matvec",
    "SignedIncidence",
]


def _transpose_by_sort(n_row, n_col, Ap, Aj, Ax):
    """CSR arrays of the transpose of the CSR matrix ``(Ap, Aj, Ax)`` ``[n_row, n_col]``
    (the public-numpy route of scipy's ``csr_tocsc``)."""
    order = np.argsort(Aj, kind="stable")
    Bp = np.zeros(n_col + 1, dtype=Ap.dtype)
    np.cumsum(np.bincount(Aj, minlength=n_col), out=Bp[1:])
    rows = np.repeat(np.arange(n_row, dtype=Ap.dtype), np.diff(Ap))
    return Bp, rows[order], Ax[order]


def _c_kernels():
    """numpy's ``einsum`` and scipy's CSR mat-vec and CSR -> CSC C loops, called without
    their Python dispatch (~3 us and ~5 us per call: a sixth of a FIRE iteration at N =
    1024; the transpose instead of a stable argsort, 1.1 ms at 10^4 entries).  Each is
    checked once against the public route on a small problem (same bits); if a private
    name is missing or disagrees, the public route is used instead."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((7, 3)), rng.standard_normal((7, 3))
    einsum = np.einsum
    try:
        if _c_einsum is not None and _c_einsum("ij,ij->", a, b) == np.einsum("ij,ij->", a, b):
            einsum = _c_einsum
    except Exception:  # noqa: BLE001 -- any failure means: use the public route
        pass

    def matvec_public(A, x):
        return (A.tosparse() if isinstance(A, SignedIncidence) else A) @ x

    def matvec_c(A, x):
        y = np.zeros(A.shape[0])
        _c_csr_matvec(A.shape[0], A.shape[1], A.indptr, A.indices, A.data, x, y)
        return y

    def transpose_c(n_row, n_col, Ap, Aj, Ax):
        Bp = np.empty(n_col + 1, dtype=Ap.dtype)
        Bi = np.empty(Aj.size, dtype=Ap.dtype)
        Bx = np.empty(Ax.size, dtype=Ax.dtype)
        _c_csr_tocsc(n_row, n_col, Ap, Aj, Ax, Bp, Bi, Bx)
        return Bp, Bi, Bx

    matvec, transpose = matvec_public, _transpose_by_sort
    try:
        A = _sparse.random(9, 5, density=0.5, format="csr", random_state=1)
        xv = rng.standard_normal(5)
        if _c_csr_matvec is not None and np.array_equal(matvec_c(A, xv), A @ xv):
            matvec = matvec_c
        ref = _transpose_by_sort(9, 5, A.indptr, A.indices, A.data)
        if _c_csr_tocsc is not None and all(
            np.array_equal(u, v)
            for u, v in zip(ref, transpose_c(9, 5, A.indptr, A.indices, A.data))
        ):
            transpose = transpose_c
    except Exception:  # noqa: BLE001
        pass
    return einsum, matvec, transpose


_einsum, _csr_matvec, _transpose = _c_kernels()


def dot(a: np.ndarray, b: np.ndarray) -> float:
    """Full contraction ``sum_ik a_ik b_ik`` of two ``[n, dim]`` arrays -> float.

    einsum (the bits of ``np.einsum``), not BLAS: a BLAS dot threads badly when the machine
    is oversubscribed (measured 100x slower at n ~ 1e4)."""
    return float(_einsum("ij,ij->", a, b))


def csr_matvec(A, x: np.ndarray) -> np.ndarray:
    """``A @ x`` ``[A.shape[0]]`` (the same bits) for a scipy CSR matrix or a
    :class:`SignedIncidence` ``A`` with float64 data and a C-contiguous float64 ``x`` of
    exactly ``A.shape[1]`` entries.  The caller guarantees the length: scipy's C loop
    does not check it."""
    return _csr_matvec(A, x)


class SignedIncidence:
    """A CSR matrix ``[rows, cols]`` with entries +-1 given by its raw arrays (``indptr
    [rows + 1]``, column ``indices [nnz]`` and ``data [nnz]``, one integer type), without
    scipy's constructor checks (~0.2-0.6 ms each, paid at every pair-set change in a
    hot loop).  ``A @ x`` is :func:`csr_matvec`; :meth:`tosparse` gives the scipy matrix."""

    __slots__ = ("shape", "indptr", "indices", "data")

    def __init__(self, indptr, indices, data, shape):
        self.indptr, self.indices, self.data = indptr, indices, data
        self.shape = (int(shape[0]), int(shape[1]))

    @classmethod
    def pairs(cls, I, J, n_rows, transpose=False):
        """The incidence of ``m`` pairs: column ``c`` has +1 at row ``I[c]`` and -1 at row
        ``J[c]`` (``[n_rows, m]``); ``transpose=True`` gives its transpose ``[m, n_rows]``
        (row ``c`` = ``e_I - e_J``).  Within a row the columns are ascending, so a row sum is
        accumulated in pair order."""
        m = I.size
        itype = np.int32 if max(2 * m, n_rows) < 2**31 - 1 else np.int64
        ind = np.empty(2 * m, dtype=itype)
        ind[0::2] = I
        ind[1::2] = J
        sign = np.empty(2 * m)
        sign[0::2] = 1.0
        sign[1::2] = -1.0
        gather = cls(np.arange(0, 2 * m + 1, 2, dtype=itype), ind, sign, (m, n_rows))
        return gather if transpose else gather.T

    @property
    def T(self):
        """The transpose (CSR, columns ascending within a row): scipy's O(nnz) CSR -> CSC
        conversion, or a stable argsort where that is unavailable."""
        n_row, n_col = self.shape
        return SignedIncidence(
            *_transpose(n_row, n_col, self.indptr, self.indices, self.data), (n_col, n_row)
        )

    def tosparse(self):
        """The same matrix as a ``scipy.sparse.csr_matrix``."""
        return _sparse.csr_matrix((self.data, self.indices, self.indptr), shape=self.shape)

    def __matmul__(self, x):
        return csr_matvec(self, np.ascontiguousarray(x, dtype=np.float64))


def rownorm2(a: np.ndarray) -> np.ndarray:
    """Row-wise squared norms ``[n]`` of ``a [n, dim]`` (units of ``a`` squared).

    Squares in one contiguous pass, then the ``dim`` columns added in order (the same
    rounding as ``a0^2 + a1^2 (+ a2^2)``): faster than squaring strided columns, and
    faster than ``einsum('ij,ij->i')`` (which, in 3D, also rounds differently)."""
    sq = a * a
    if a.shape[1] == 1:
        return sq[:, 0].copy()
    out = sq[:, 0] + sq[:, 1]
    for k in range(2, a.shape[1]):
        out += sq[:, k]
    return out


#: Veltkamp's splitting constant for float64, ``2^27 + 1``
_SPLIT = 134217729.0


def two_sum(a, b):
    """``(s, e)`` with ``s = fl(a + b)`` and ``a + b = s + e`` exactly (Knuth), elementwise."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _split(a):
    c = _SPLIT * a
    hi = c - (c - a)
    return hi, a - hi


def two_product(a, b):
    """``(p, e)`` with ``p = fl(a b)`` and ``a b = p + e`` exactly (Dekker), elementwise."""
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def two_sum_add(hi: np.ndarray, lo: np.ndarray, step, work=None) -> None:
    """In place ``hi + lo += step`` in compensated (double-double like) arithmetic.

    ``hi`` ``[n, dim]`` carries the float64 values, ``lo`` (same shape) the rounding error
    (``|lo| <= ulp(hi)/2`` after renormalisation); ``step`` broadcasts against ``hi``.
    Knuth's TwoSum, then a fast renormalisation.  ``work``: optional three scratch arrays
    of ``hi``'s shape (a hot loop passes its own: no temporaries, the same bits).
    """
    s, bb, e = (np.empty_like(hi) for _ in range(3)) if work is None else work
    np.add(hi, step, out=s)
    np.subtract(s, hi, out=bb)
    np.subtract(s, bb, out=e)
    np.subtract(hi, e, out=e)
    np.subtract(step, bb, out=bb)
    e += bb  # the exact error of hi + step
    lo += e
    np.add(s, lo, out=hi)  # renormalise: hi = s + lo, lo = the part hi lost
    np.subtract(hi, s, out=bb)
    lo -= bb
