"""Stress-stress correlators C(q) and the pressure correlator, two independent ways.

Normalisation (the paper's): the action is ``S = sum_q Sigma(q)^T M Sigma(-q)`` with
``M = sym(R Lambda) = W^{-1}`` and the Gaussian average is taken as
``<psi psi> = B^{-1}`` (no factor 1/2), so that the 2D isotropic ``C_xxxx = 4 K_2D sin^4``.

Route 1, potentials (gauge fixed):  ``C = A B^{-1} A^T``, ``B = A^T M A``
(Airy in 2D; Morera or Maxwell in 3D).  ``B`` is singular where the gauge fixing
degenerates (3D: q on a coordinate plane/axis), so this route is used symbolically
(where the common factor cancels) or numerically away from those planes.

Route 2, gauge free (Lagrange multiplier / constrained Gaussian): the Gaussian
``exp(-Sigma^T M Sigma)`` restricted to ``T(q) Sigma = 0`` (Gauss's law) has covariance
``C = W - W T^T (T W T^T)^{-1} T W``.  ``T W T^T`` (``[d, d]``) is positive definite for
every ``q != 0``, so this route never degenerates.
"""

from __future__ import annotations

import sympy as sp

from .moduli import ModulusClass
from .potentials import potential_map, q_symbols
from .voigt import divergence_matrix, voigt_size

__all__ = [
    "action_matrix",
    "B_matrix",
    "B_inverse",
    "psi_route",
    "projector_route",
    "pressure_vector",
    "pressure_correlation",
    "symmetric_symbol_matrix",
]


def symmetric_symbol_matrix(n: int, prefix: str = "w") -> sp.Matrix:
    """A generic symmetric ``[n, n]`` matrix of real symbols ``w11, w12, ...``."""
    return sp.Matrix(
        n, n, lambda a, b: sp.Symbol(f"{prefix}{min(a, b) + 1}{max(a, b) + 1}", real=True)
    )


def action_matrix(m: ModulusClass) -> sp.Matrix:
    """``M = sym(R Lambda) = W^{-1}`` ``[n, n]`` (symbolic; major-symmetric classes)."""
    W = m.compliance
    return sp.Matrix(W.inv(method="LU")).applyfunc(sp.cancel)


def B_matrix(m: ModulusClass, gauge: str | None = None, M: sp.Matrix | None = None) -> sp.Matrix:
    """``B(q) = A^T M A`` for the gauge-fixed potential (``[1,1]`` 2D, ``[3,3]`` 3D)."""
    A = potential_map(m.dim, gauge)
    M = action_matrix(m) if M is None else M
    return (A.T * M * A).applyfunc(sp.expand)


def B_inverse(B: sp.Matrix) -> sp.Matrix:
    """Exact symbolic ``B^{-1}`` as adjugate / determinant (cancelled)."""
    det = sp.factor(B.det(method="berkowitz"))
    return (B.adjugate() / det).applyfunc(sp.cancel)


def psi_route(
    m: ModulusClass, gauge: str | None = None, M: sp.Matrix | None = None, simplify: bool = True
) -> sp.Matrix:
    """Route 1: ``C = A B^{-1} A^T`` ``[n, n]`` (sympy, functions of ``q_symbols``).

    ``M`` may be given (e.g. a generic symmetric symbol matrix) instead of the class's.
    """
    A = potential_map(m.dim, gauge)
    B = B_matrix(m, gauge, M)
    det = B.det(method="berkowitz")
    C = A * B.adjugate() * A.T
    if not simplify:
        return C / det
    det = sp.factor(det)
    return C.applyfunc(lambda e: sp.factor(sp.cancel(sp.expand(e) / det)))


def projector_route(W: sp.Matrix, dim: int, q=None, simplify: bool = True) -> sp.Matrix:
    """Route 2: ``C = W - W T^T (T W T^T)^{-1} T W`` for a symmetric compliance ``W``.

    With ``simplify`` each entry is brought to a single cancelled fraction ``P/Q``.
    """
    q = q_symbols(dim) if q is None else q
    T = divergence_matrix(q)
    K = (T * W * T.T).applyfunc(sp.expand)
    det = sp.expand(K.det(method="berkowitz"))
    WT = W * T.T
    num = W * det - WT * K.adjugate() * WT.T
    if not simplify:
        return num / det
    det_f = sp.factor(det)
    return num.applyfunc(lambda e: sp.factor(sp.cancel(sp.expand(e) / det_f)))


def pressure_vector(dim: int) -> sp.Matrix:
    """``p`` ``[n]`` with ``P = p . Sigma = tr(sigma)/d``."""
    n = voigt_size(dim)
    return sp.Matrix([sp.Rational(1, dim) if a < dim else 0 for a in range(n)])


def pressure_correlation(m: ModulusClass, C: sp.Matrix | None = None) -> sp.Expr:
    """``<dP(q) dP(-q)> = p^T C p`` (sympy; direction-independent for isotropic classes:
    ``K_2D`` in 2D, ``K_3D`` in 3D).

    Without ``C`` it is formed directly from the gauge-free route as one scalar,
    ``p^T W p - (T W p)^T adj(K) (T W p) / det K``, which stays affordable for the
    21-parameter class where the full cancelled ``C`` would not be.
    """
    p = pressure_vector(m.dim)
    if C is not None:
        return sp.factor(sp.cancel((p.T * C * p)[0, 0]))
    W = m.compliance
    T = divergence_matrix(q_symbols(m.dim))
    K = (T * W * T.T).applyfunc(sp.expand)
    u = (T * W * p).applyfunc(sp.expand)
    det = sp.expand(K.det(method="berkowitz"))
    num = sp.expand((p.T * W * p)[0, 0] * det - (u.T * K.adjugate() * u)[0, 0])
    return sp.factor(sp.cancel(num / det))
