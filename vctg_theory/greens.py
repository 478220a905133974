"""Point-force Green's functions G_ijk(q) for any class, and vacuum real-space forms.

Mean response to an external force density (docs/conventions.md, Fourier transform):
``sigma(q) = G(q) f(q)`` with ``-i q_i G_ijk(q) = delta_jk``.

Route 1, gauge free (Lagrange multiplier phi, the supplement's route): the mean of the
Gaussian ``exp(-Sigma^T M Sigma)`` on the affine set ``-i T Sigma = f`` is its
minimiser, ``Sigma = i W T^T (T W T^T)^{-1} f``:  ``G = i W T^T K^{-1}``, ``K = T W T^T``.

Route 2, potentials: any particular solution ``G_p = i T^T (T T^T)^{-1}`` plus the
homogeneous part that minimises the action, ``G = (1 - C M) G_p`` with ``C`` the
correlator of :mod:`vctg_theory.correlators`.

Vacuum (``Lambda^{-1} = 1``, ``W = R^{-1}``) in real space:
``G_ijk(r) = -delta_jk d_i g2 - delta_ik d_j g2 - d_i d_j d_k g4`` where
``-lap g2 = delta`` and ``-lap g4 = g2`` (Fourier symbols ``1/q^2`` and ``1/q^4``).
"""
from __future__ import annotations

import sympy as sp

from .correlators import projector_route
from .potentials import position_symbols, q_symbols
from .voigt import R_matrix, check_dim, divergence_matrix, voigt_pairs

__all__ = ["green_projector", "green_psi_route", "vacuum_compliance", "voigt_to_tensor3",
           "laplace_kernels", "vacuum_green_real"]


def green_projector(W: sp.Matrix, dim: int, q=None, simplify: bool = True) -> sp.Matrix:
    """Route 1: ``G = i W T^T (T W T^T)^{-1}`` ``[n, d]`` (sympy)."""
    q = q_symbols(dim) if q is None else q
    T = divergence_matrix(q)
    K = (T * W * T.T).applyfunc(sp.expand)
    det = K.det(method="berkowitz")
    G = sp.I * W * T.T * K.adjugate()
    if not simplify:
        return G / det
    gens = tuple(q) + tuple(sorted(W.free_symbols - set(q), key=lambda s: s.name))
    det = sp.factor(det)
    try:
        return G.applyfunc(lambda e: _divide_out(e, det, gens))
    except sp.PolynomialError:  # non-polynomial parameters (e.g. a symbolic rotation angle)
        return G.applyfunc(lambda e: sp.factor(sp.cancel(sp.expand(e) / det)))


def _divide_out(num: sp.Expr, det: sp.Expr, gens) -> sp.Expr:
    """``num / det`` with common factors removed by exact polynomial division of ``num`` by
    the irreducible factors of ``det`` (same result as ``cancel``, without its multivariate
    gcd: 3D cubic closed G in ~2 s instead of minutes)."""
    coeff, facs = sp.factor_list(det, *gens)
    p = sp.Poly(sp.expand(num), *gens)
    den = []
    for f, k in facs:
        fp = sp.Poly(f, *gens)
        for _ in range(k):
            quo, rem = sp.div(p, fp)
            if rem.is_zero:
                p = quo
            else:
                den.append(f)
    return sp.factor(p.as_expr()) / (coeff * sp.Mul(*den))


def green_psi_route(W: sp.Matrix, dim: int, q=None) -> sp.Matrix:
    """Route 2: ``G = (1 - C M) G_p`` with ``G_p = i T^T (T T^T)^{-1}`` (sympy, cancelled)."""
    q = q_symbols(dim) if q is None else q
    T = divergence_matrix(q)
    Gp = sp.I * T.T * (T * T.T).inv()
    C = projector_route(W, dim, q)
    M = W.inv()
    n = W.shape[0]
    return ((sp.eye(n) - C * M) * Gp).applyfunc(lambda e: sp.factor(sp.cancel(e)))


def vacuum_compliance(dim: int) -> sp.Matrix:
    """``W`` of the vacuum, ``Lambda^{-1} = 1``: ``W = R^{-1}``."""
    return R_matrix(check_dim(dim)).inv()


def voigt_to_tensor3(G: sp.Matrix, dim: int):
    """``G[a, k]`` (Voigt a = (ij)) -> ``G[i][j][k]`` nested lists, symmetric in ij."""
    out = [[[None] * dim for _ in range(dim)] for _ in range(dim)]
    for a, (i, j) in enumerate(voigt_pairs(dim)):
        for k in range(dim):
            out[i][j][k] = out[j][i][k] = G[a, k]
    return out


def laplace_kernels(dim: int):
    """``(g2, g4)`` as functions of ``r``: ``-lap g2 = delta``, ``-lap g4 = g2``
    (harmonic terms dropped); checked symbolically in the tests."""
    r = sp.Symbol("r", positive=True)
    if check_dim(dim) == 3:
        return r, 1 / (4 * sp.pi * r), -r / (8 * sp.pi)
    return r, -sp.log(r) / (2 * sp.pi), r ** 2 * (sp.log(r) - 1) / (8 * sp.pi)


def vacuum_green_real(dim: int):
    """Vacuum ``G_ijk(r)`` ``[d][d][d]`` (nested lists of sympy in ``x, y[, z]``),
    from the Fourier symbol ``G(q) = (i/q^2)[q_i d_jk + q_j d_ik - q_i q_j q_k / q^2]``
    with ``i q_a -> -d_a`` (``d_a <-> -i q_a``)."""
    dim = check_dim(dim)
    x = position_symbols(dim)
    r_sym, g2, g4 = laplace_kernels(dim)
    rr = sp.sqrt(sum(c ** 2 for c in x))
    g2 = g2.subs(r_sym, rr)
    g4 = g4.subs(r_sym, rr)
    d = lambda e, a: sp.diff(e, x[a])
    G = [[[None] * dim for _ in range(dim)] for _ in range(dim)]
    for i in range(dim):
        for j in range(dim):
            for k in range(dim):
                e = -d(d(d(g4, i), j), k)
                if j == k:
                    e += -d(g2, i)
                if i == k:
                    e += -d(g2, j)
                G[i][j][k] = sp.simplify(e)
    return G
