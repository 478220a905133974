"""Voigt order, the weight matrix R, and tensor <-> Voigt conversions.

Conventions (docs/conventions.md), tensor components without engineering factors:

* 2D: ``(xx, yy, xy)``; 3D: ``(xx, yy, zz, xy, xz, yz)`` (the paper's order, *not*
  the crystallographers' ``yz, xz, xy``).
* ``R = diag(1, ..., 1, 2, ..., 2)``: ``d`` ones then ``d(d-1)/2`` twos, so that
  ``sigma_ij E_ij = <Sigma| R |E>``.
* A Voigt matrix ``L`` of a rank-4 tensor ``T`` (``sigma_ij = T_ijkl E_kl``) is
  ``L[a, b] = T[i, j, k, l] * R[b]`` with ``a = (ij)``, ``b = (kl)``.  The paper's isotropic
  ``Lambda^{-1}`` (shear diagonal ``2 mu``) is of this form.
"""
from __future__ import annotations

import numpy as np
import sympy as sp

__all__ = [
    "voigt_pairs", "voigt_labels", "voigt_size", "R_weights", "R_matrix",
    "check_dim", "tensor_to_voigt_matrix", "voigt_matrix_to_tensor",
    "stress_to_voigt", "voigt_to_stress", "divergence_matrix",
]

_PAIRS = {
    2: ((0, 0), (1, 1), (0, 1)),
    3: ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)),
}
_AXES = "xyz"


def check_dim(dim) -> int:
    """Return ``dim`` as int, or raise ``ValueError`` unless it is 2 or 3."""
    if dim not in (2, 3) or isinstance(dim, bool):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    return int(dim)


def voigt_pairs(dim: int) -> tuple[tuple[int, int], ...]:
    """Tensor index pairs ``(i, j)`` (``i <= j``) in Voigt order."""
    return _PAIRS[check_dim(dim)]


def voigt_size(dim: int) -> int:
    """``n = d(d+1)/2``."""
    return len(voigt_pairs(dim))


def voigt_labels(dim: int) -> tuple[str, ...]:
    """``('xx', 'yy', 'xy')`` in 2D, ``('xx', 'yy', 'zz', 'xy', 'xz', 'yz')`` in 3D."""
    return tuple(_AXES[i] + _AXES[j] for i, j in voigt_pairs(dim))


def R_weights(dim: int) -> np.ndarray:
    """Diagonal of ``R``: shape ``[n]``, ones for normal, twos for shear components."""
    return np.array([1.0 if i == j else 2.0 for i, j in voigt_pairs(dim)])


def R_matrix(dim: int) -> sp.Matrix:
    """``R`` as an exact sympy diagonal matrix ``[n, n]``."""
    return sp.diag(*[sp.Integer(1 if i == j else 2) for i, j in voigt_pairs(dim)])


def _index_of(dim: int) -> np.ndarray:
    """``[d, d]`` array mapping tensor indices (i, j) to the Voigt index."""
    idx = np.empty((dim, dim), dtype=int)
    for a, (i, j) in enumerate(voigt_pairs(dim)):
        idx[i, j] = idx[j, i] = a
    return idx


def voigt_matrix_to_tensor(L, dim: int):
    """Voigt matrix ``[n, n]`` -> rank-4 tensor ``[d, d, d, d]`` with ``T = L[a, b] / R[b]``.

    Works for numpy arrays and sympy matrices (returns a nested sympy Array then).
    """
    dim = check_dim(dim)
    idx = _index_of(dim)
    w = R_weights(dim)
    if isinstance(L, sp.MatrixBase):
        return sp.MutableDenseNDimArray(
            [[[[L[idx[i, j], idx[k, l]] / sp.Integer(int(w[idx[k, l]]))
                for l in range(dim)] for k in range(dim)] for j in range(dim)]
             for i in range(dim)])
    L = np.asarray(L, dtype=float)
    return L[np.ix_(idx.ravel(), idx.ravel())].reshape(dim, dim, dim, dim) / w[idx][None, None]


def tensor_to_voigt_matrix(T, dim: int):
    """Rank-4 tensor ``[d, d, d, d]`` -> Voigt matrix ``L[a, b] = T[i, j, k, l] R[b]``.

    ``T`` must have the minor symmetries (``ij`` and ``kl``) for the round trip to hold.
    """
    dim = check_dim(dim)
    pairs = voigt_pairs(dim)
    if isinstance(T, (sp.NDimArray, sp.MatrixBase)) or (
            not isinstance(T, np.ndarray) and any(isinstance(x, sp.Basic) for x in np.ravel(np.array(T, dtype=object)))):
        return sp.Matrix(len(pairs), len(pairs),
                         lambda a, b: T[pairs[a][0], pairs[a][1], pairs[b][0], pairs[b][1]]
                         * (1 if pairs[b][0] == pairs[b][1] else 2))
    T = np.asarray(T, dtype=float)
    w = R_weights(dim)
    return np.array([[T[i, j, k, l] for (k, l) in pairs] for (i, j) in pairs]) * w[None, :]


def stress_to_voigt(sigma: np.ndarray) -> np.ndarray:
    """Symmetric tensors ``[..., d, d]`` -> Voigt vectors ``[..., n]`` (tensor components)."""
    sigma = np.asarray(sigma)
    dim = check_dim(sigma.shape[-1])
    if sigma.shape[-2] != dim:
        raise ValueError(f"sigma must have shape (..., d, d), got {sigma.shape}")
    return np.stack([sigma[..., i, j] for i, j in voigt_pairs(dim)], axis=-1)


def voigt_to_stress(v: np.ndarray) -> np.ndarray:
    """Voigt vectors ``[..., n]`` -> symmetric tensors ``[..., d, d]``."""
    v = np.asarray(v)
    n = v.shape[-1]
    dim = {3: 2, 6: 3}.get(n)
    if dim is None:
        raise ValueError(f"Voigt vectors must have 3 (2D) or 6 (3D) components, got {n}")
    out = np.empty(v.shape[:-1] + (dim, dim), dtype=v.dtype)
    for a, (i, j) in enumerate(voigt_pairs(dim)):
        out[..., i, j] = v[..., a]
        out[..., j, i] = v[..., a]
    return out


def divergence_matrix(q) -> sp.Matrix:
    """``T(q)`` ``[d, n]`` with ``(T Sigma)_j = q_i sigma_ij`` (Voigt, tensor components).

    ``q`` is a sequence of ``d`` sympy expressions; Gauss's law in Fourier space reads
    ``-i T(q) Sigma(q) = f(q)``.
    """
    dim = check_dim(len(q))
    pairs = voigt_pairs(dim)
    T = sp.zeros(dim, len(pairs))
    for a, (i, j) in enumerate(pairs):
        T[j, a] += q[i]
        if i != j:
            T[i, a] += q[j]
    return T
