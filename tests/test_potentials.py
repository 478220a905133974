"""Stress potentials: gauge invariance (real space and Fourier), Airy freedom, the
paper's A(q) (transcribed here only as the thing checked), Gauss's law of A(q)."""

import sympy as sp

from vctg_theory.potentials import (
    gauge_map,
    position_symbols,
    potential_map,
    q_symbols,
    stress_from_potential,
)
from vctg_theory.voigt import divergence_matrix


def _real_d(dim):
    x = position_symbols(dim)
    return x, (lambda e, a: sp.diff(e, x[a]))


def test_gauge_invariance_real_space_3d():
    """sigma[psi + d l + d l] == sigma[psi] for arbitrary functions psi_ab(x), l_a(x)."""
    x, d = _real_d(3)
    psi = [sp.Function(f"psi{k}")(*x) for k in range(6)]
    lam = [sp.Function(f"l{k}")(*x) for k in range(3)]
    from vctg_theory.voigt import voigt_pairs

    shifted = [
        psi[a] + sp.diff(lam[j], x[i]) + sp.diff(lam[i], x[j])
        for a, (i, j) in enumerate(voigt_pairs(3))
    ]
    s0 = stress_from_potential(3, psi, d)
    s1 = stress_from_potential(3, shifted, d)
    assert all(sp.expand(a - b) == 0 for a, b in zip(s0, s1))
    # and the stress is divergence free for any psi (Gauss's law without body force)
    S = {}
    for a, (i, j) in enumerate(voigt_pairs(3)):
        S[i, j] = S[j, i] = s0[a]
    for j in range(3):
        assert sp.expand(sum(sp.diff(S[i, j], x[i]) for i in range(3))) == 0
    # but the stress is not trivially zero
    assert any(sp.expand(s) != 0 for s in s0)


def test_gauge_invariance_fourier_3d():
    A = potential_map(3, "full")
    assert (A * gauge_map()).applyfunc(sp.expand) == sp.zeros(6, 3)
    q = q_symbols(3)
    # gauge_map is the Fourier image of psi -> psi + d l + d l
    lam = sp.symbols("l0:3")
    from vctg_theory.voigt import voigt_pairs

    dpsi = gauge_map() * sp.Matrix(lam)
    for a, (i, j) in enumerate(voigt_pairs(3)):
        assert sp.expand(dpsi[a] - (-sp.I * q[i] * lam[j] - sp.I * q[j] * lam[i])) == 0


def test_airy_freedom_2d():
    """psi -> psi + a + b.r leaves sigma unchanged; a quadratic does not."""
    x, d = _real_d(2)
    psi = sp.Function("psi")(*x)
    a, b0, b1 = sp.symbols("a b0 b1")
    s0 = stress_from_potential(2, psi, d)
    s1 = stress_from_potential(2, psi + a + b0 * x[0] + b1 * x[1], d)
    assert all(sp.expand(u - v) == 0 for u, v in zip(s0, s1))
    s2 = stress_from_potential(2, psi + x[0] ** 2, d)
    assert any(sp.expand(u - v) != 0 for u, v in zip(s0, s2))
    # explicit Airy form: sigma_xx = d_yy psi, sigma_yy = d_xx psi, sigma_xy = -d_xy psi
    assert sp.expand(s0[0] - sp.diff(psi, x[1], 2)) == 0
    assert sp.expand(s0[1] - sp.diff(psi, x[0], 2)) == 0
    assert sp.expand(s0[2] + sp.diff(psi, x[0], x[1])) == 0


def test_fourier_map_is_symbol_of_real_operator():
    """A(q) equals the real-space operator applied to a plane wave exp(-i q.r)."""
    for dim, gauge in ((2, "airy"), (3, "full")):
        x = position_symbols(dim)
        q = q_symbols(dim)
        wave = sp.exp(-sp.I * sum(qi * xi for qi, xi in zip(q, x)))
        d = lambda e, a: sp.diff(e, x[a])
        A = potential_map(dim, gauge)
        if dim == 2:
            s = stress_from_potential(2, wave, d)
            assert all(sp.simplify(s[a] / wave - A[a, 0]) == 0 for a in range(3))
        else:
            for k in range(6):
                comps = [wave if c == k else 0 for c in range(6)]
                s = stress_from_potential(3, comps, d)
                assert all(sp.simplify(s[a] / wave - A[a, k]) == 0 for a in range(6))


def test_paper_A_up_to_sign():
    """The paper's printed A(q) (transcribed: eq. D_psi_relation_2d and eq. matrixA_definition)
    equals the derived one up to the overall sign (-i)^2 = -1 of two derivatives."""
    qx, qy = q_symbols(2)
    paper2 = sp.Matrix([qy**2, qx**2, -qx * qy])
    assert (potential_map(2) + paper2).applyfunc(sp.expand) == sp.zeros(3, 1)
    qx, qy, qz = q_symbols(3)
    paper3 = sp.Matrix(
        [
            [0, 0, -2 * qy * qz],
            [0, -2 * qx * qz, 0],
            [-2 * qx * qy, 0, 0],
            [-(qz**2), qy * qz, qx * qz],
            [qy * qz, -(qy**2), qx * qy],
            [qx * qz, qx * qy, -(qx**2)],
        ]
    )
    assert (potential_map(3, "morera") + paper3).applyfunc(sp.expand) == sp.zeros(6, 3)


def test_gauss_law_of_potential_maps():
    for dim, gauges in ((2, ("airy",)), (3, ("morera", "maxwell", "full"))):
        T = divergence_matrix(q_symbols(dim))
        for g in gauges:
            A = potential_map(dim, g)
            assert (T * A).applyfunc(sp.expand) == sp.zeros(dim, A.shape[1])


def test_gauge_fixings_degenerate_on_planes():
    """Morera and Maxwell A(q) have full rank 3 at generic q, and lose rank on coordinate
    planes/axes -- the reason the kernels use the gauge-free projector."""
    q = q_symbols(3)
    generic = dict(zip(q, (sp.Rational(1, 3), sp.Rational(2, 5), sp.Rational(3, 7))))
    for g in ("morera", "maxwell"):
        A = potential_map(3, g)
        assert A.subs(generic).rank() == 3
        # on an axis: q = (0, 0, 1)
        assert A.subs(dict(zip(q, (0, 0, 1)))).rank() < 3
    # full psi always spans the 3-dimensional divergence-free space (rank 3 = 6 - 3 gauge)
    Af = potential_map(3, "full")
    for pt in ((0, 0, 1), (1, 1, 0), (1, 2, 3)):
        assert Af.subs(dict(zip(q, pt))).rank() == 3
    # Morera loses rank on a coordinate plane too
    assert potential_map(3, "morera").subs(dict(zip(q, (1, 2, 0)))).rank() < 3


def test_bad_gauge():
    import pytest

    with pytest.raises(ValueError, match="gauge"):
        potential_map(2, "morera")
    with pytest.raises(ValueError, match="gauge"):
        potential_map(3, "airy")
