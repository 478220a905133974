"""Numerically stable evaluation from the action matrix M (for nu -> 1/2).

The gauge-free projector ``W - W T^T (T W T^T)^{-1} T W`` subtracts two matrices of the
size of ``W``.  When ``W`` has a huge eigenvalue (the bulk mode as ``lambda/mu -> inf``,
``nu -> 1/2``) the result is much smaller than either term and the subtraction loses
about ``log10 cond(W)`` digits.  The same constrained Gaussian written with the action
matrix ``M = W^{-1}`` and the Euclidean projector ``Q(q)`` onto divergence-free stresses,

    C = Q (Q M Q + s P)^{-1} Q,      P = 1 - Q = T^T (T T^T)^{-1} T,

has no such subtraction (``Q P = 0`` makes it exact for any ``s > 0``; ``s = tr(M)/n``
balances the two blocks), and ``Q`` depends on the direction of ``q`` only, with
condition number bounded for every ``q != 0`` (no gauge degenerates).  The response is
the potential route ``G = (1 - C M) G_p`` with ``G_p = i T^T (T T^T)^{-1}``.

Cost: one batched ``n x n`` solve per q-point (slower than the generated kernels).
"""

from __future__ import annotations

import numpy as np

from .voigt import voigt_pairs

__all__ = ["divergence_operator", "stable_correlator", "stable_green"]

_BLOCK = 8192


def divergence_operator(q: np.ndarray) -> np.ndarray:
    """``T(q)`` ``[..., d, n]`` with ``(T Sigma)_j = q_i sigma_ij`` (Voigt, tensor comps)."""
    q = np.asarray(q, dtype=float)
    dim = q.shape[-1]
    pairs = voigt_pairs(dim)
    T = np.zeros(q.shape[:-1] + (dim, len(pairs)))
    for a, (i, j) in enumerate(pairs):
        T[..., j, a] += q[..., i]
        if i != j:
            T[..., i, a] += q[..., j]
    return T


def _blocks(q, fn, out_shape_tail, dtype=float):
    flat = q.reshape(-1, q.shape[-1])
    out = np.empty((flat.shape[0],) + out_shape_tail, dtype=dtype)
    for s in range(0, flat.shape[0], _BLOCK):
        out[s : s + _BLOCK] = fn(flat[s : s + _BLOCK])
    return out.reshape(q.shape[:-1] + out_shape_tail)


def _projectors(q):
    T = divergence_operator(q)  # [m, d, n]
    TTt = np.einsum("mja,mka->mjk", T, T)
    X = np.linalg.solve(TTt, T)  # (T T^T)^-1 T  [m, d, n]
    P = np.einsum("mja,mjb->mab", T, X)
    Q = np.eye(T.shape[-1])[None] - P
    return T, X, P, Q


def _constrained(qb, M):
    """``((T T^T)^{-1} T, C)`` on a block: ``C = Q (Q M Q + s P)^{-1} Q``, ``s = tr M / n``."""
    _, X, P, Q = _projectors(qb)
    Y = np.einsum("mab,bc,mcd->mad", Q, M, Q) + (np.trace(M) / M.shape[0]) * P
    return X, np.einsum("mab,mbc->mac", Q, np.linalg.solve(Y, Q))


def stable_correlator(q: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``C(q)`` ``[..., n, n]`` from the action matrix ``M = sym(R Lambda)`` ``[n, n]``."""
    M = np.asarray(M, dtype=float)
    return _blocks(np.asarray(q, dtype=float), lambda qb: _constrained(qb, M)[1], (M.shape[0],) * 2)


def stable_green(q: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``G(q)`` complex ``[..., n, d]`` from ``M``: ``(1 - C M) i T^T (T T^T)^{-1}``."""
    M = np.asarray(M, dtype=float)

    def block(qb):
        X, C = _constrained(qb, M)
        Gp = np.swapaxes(X, 1, 2)  # T^T (T T^T)^-1  [m, n, d]
        return 1j * (Gp - np.einsum("mab,bc,mcd->mad", C, M, Gp))

    q = np.asarray(q, dtype=float)
    return _blocks(q, block, (M.shape[0], q.shape[-1]), dtype=complex)
