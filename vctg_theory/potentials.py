"""Stress potentials and the maps A(q) from potentials to Voigt stress.

Fourier convention (docs/conventions.md, Fourier transform): ``d_j <-> -i q_j``.

* 2D, Airy:  ``sigma_ij = eps_ia eps_jb d_a d_b psi``  ->  ``Sigma(q) = A(q) psi(q)``,
  ``A`` of shape ``[3, 1]``.
* 3D, Beltrami/Kroener: ``sigma_ij = eps_iab eps_jcd d_a d_c psi_bd`` with a symmetric
  ``psi_bd`` (6 Voigt components) -> ``A_full(q)`` ``[6, 6]``.  Gauge freedom
  ``psi_ab -> psi_ab + d_a l_b + d_b l_a`` (``l`` a vector field).  Gauge fixings:
  *Morera* keeps the off-diagonal ``(psi_xy, psi_xz, psi_yz)`` (the paper's ``A(q)``),
  *Maxwell* keeps the diagonal ``(psi_xx, psi_yy, psi_zz)``.  Each ``A`` is ``[6, 3]``.

Everything here is derived from the Levi-Civita expressions, not transcribed; the
paper's printed ``A(q)`` is a check (tests), equal up to the overall sign that the
``-q q`` of two derivatives produces (the sign of psi is a convention).
"""
from __future__ import annotations

import itertools

import sympy as sp

from .voigt import check_dim, voigt_pairs

__all__ = ["q_symbols", "position_symbols", "stress_from_potential", "potential_map",
           "gauge_map", "GAUGES"]

GAUGES = {2: ("airy",), 3: ("morera", "maxwell", "full")}


def q_symbols(dim: int) -> tuple[sp.Symbol, ...]:
    """Real wave-vector symbols ``(qx, qy[, qz])``."""
    return sp.symbols("qx qy qz", real=True)[: check_dim(dim)]


def position_symbols(dim: int) -> tuple[sp.Symbol, ...]:
    return sp.symbols("x y z", real=True)[: check_dim(dim)]


def _potential_tensor(dim: int, psi_voigt):
    """Symmetric ``[d, d]`` potential from its Voigt components (3D) or scalar (2D)."""
    if dim == 2:
        return psi_voigt
    P = [[None] * 3 for _ in range(3)]
    for a, (i, j) in enumerate(voigt_pairs(3)):
        P[i][j] = P[j][i] = psi_voigt[a]
    return P


def stress_from_potential(dim: int, psi, derivative) -> list[sp.Expr]:
    """Voigt stress ``[n]`` from potential(s) using ``derivative(expr, a)`` for ``d_a``.

    ``psi`` is a scalar (2D) or a sequence of 6 Voigt components (3D).  Passing
    ``derivative=lambda e, a: sp.diff(e, x[a])`` gives the real-space operator; passing
    multiplication by ``-i q_a`` gives its Fourier symbol.
    """
    dim = check_dim(dim)
    out = []
    for i, j in voigt_pairs(dim):
        s = 0
        if dim == 2:
            for a, b in itertools.product(range(2), repeat=2):
                e = sp.LeviCivita(i, a) * sp.LeviCivita(j, b)
                if e != 0:
                    s += e * derivative(derivative(psi, a), b)
        else:
            P = _potential_tensor(3, psi)
            for a, b, c, d in itertools.product(range(3), repeat=4):
                e = sp.LeviCivita(i, a, b) * sp.LeviCivita(j, c, d)
                if e != 0:
                    s += e * derivative(derivative(P[b][d], a), c)
        out.append(sp.expand(s))
    return out


def _fourier_derivative(q):
    return lambda expr, a: -sp.I * q[a] * expr


def potential_map(dim: int, gauge: str | None = None, q=None) -> sp.Matrix:
    """``A(q)``: Voigt stress from the (gauge-fixed) potential components.

    2D: gauge ``'airy'`` (default) -> ``[3, 1]``.  3D: ``'morera'`` (default, columns
    ``psi_xy, psi_xz, psi_yz``), ``'maxwell'`` (``psi_xx, psi_yy, psi_zz``) -> ``[6, 3]``;
    ``'full'`` -> ``[6, 6]`` on all six Voigt components of ``psi``.
    """
    dim = check_dim(dim)
    gauge = gauge or ("airy" if dim == 2 else "morera")
    if gauge not in GAUGES[dim]:
        raise ValueError(f"gauge must be one of {GAUGES[dim]} in {dim}D, got {gauge!r}")
    q = q_symbols(dim) if q is None else q
    deriv = _fourier_derivative(q)
    if dim == 2:
        psi = sp.Symbol("psi")
        col = stress_from_potential(2, psi, deriv)
        return sp.Matrix([sp.expand(c.coeff(psi)) for c in col])
    comps = sp.symbols("psi_xx psi_yy psi_zz psi_xy psi_xz psi_yz")
    sigma = stress_from_potential(3, comps, deriv)
    full = sp.Matrix(6, 6, lambda a, b: sp.expand(sigma[a]).coeff(comps[b]))
    cols = {"full": range(6), "morera": (3, 4, 5), "maxwell": (0, 1, 2)}[gauge]
    return full[:, list(cols)]


def gauge_map(q=None) -> sp.Matrix:
    """3D gauge transformation in Fourier space: ``delta psi = Gmap(q) l``, ``[6, 3]``,
    from ``psi_ab -> psi_ab + d_a l_b + d_b l_a`` with ``d_a -> -i q_a``."""
    q = q_symbols(3) if q is None else q
    G = sp.zeros(6, 3)
    for a, (i, j) in enumerate(voigt_pairs(3)):
        G[a, j] += -sp.I * q[i]
        G[a, i] += -sp.I * q[j]
    return G
