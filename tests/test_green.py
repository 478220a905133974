"""Green's functions: Gauss's law, compatibility of the response's E field, two routes,
and the real-space vacuum Green's functions (divergence, unit flux, Laplace kernels)."""

import itertools

import numpy as np
import pytest
import sympy as sp
from conftest import CLASS_CASES, random_values
from scipy import integrate

import vctg_theory as vt
from vctg_theory.greens import (
    green_projector,
    green_psi_route,
    laplace_kernels,
    vacuum_compliance,
    vacuum_green_real,
)
from vctg_theory.potentials import position_symbols, q_symbols
from vctg_theory.voigt import R_weights, divergence_matrix, voigt_to_stress


def _T(q):
    return np.array(divergence_matrix(list(q)).tolist(), dtype=float)


@pytest.mark.parametrize("dim,name", CLASS_CASES)
def test_gauss_law_green_every_class(dim, name, rng):
    """-i q_i G_ijk(q) = delta_jk to 1e-12 (docs/conventions.md: Fourier sign)."""
    m = vt.moduli(name, dim)
    v = random_values(m, rng)
    q = rng.normal(size=(40, dim))
    G = vt.green(m)(q, **v)
    assert G.shape == (40, dim * (dim + 1) // 2, dim) and np.iscomplexobj(G)
    lhs = np.einsum("pjn,pnk->pjk", np.stack([_T(x) for x in q]), G) * (-1j)
    assert np.abs(lhs - np.eye(dim)).max() <= 1e-12
    # G is i times a real matrix, homogeneous of degree -1
    assert np.abs(G.real).max() <= 1e-15 * np.abs(G).max()
    assert np.allclose(vt.green(m)(2.5 * q, **v), G / 2.5, rtol=1e-12, atol=1e-15)


def _incompatibility(E, q):
    """3D: eps_iab eps_jcd q_a q_c E_bd; 2D: eps_ia eps_jb q_i q_j E_ab."""
    d = len(q)
    if d == 2:
        eps = np.array([[0, 1], [-1, 0]])
        return np.einsum("ia,jb,i,j,ab->", eps, eps, q, q, E)
    eps = np.zeros((3, 3, 3))
    for i, j, k in itertools.permutations(range(3)):
        eps[i, j, k] = np.linalg.det(np.eye(3)[[i, j, k]])
    return np.einsum("iab,jcd,a,c,bd->ij", eps, eps, q, q, E)


@pytest.mark.parametrize("dim,name", CLASS_CASES)
def test_response_E_field_is_compatible(dim, name, rng):
    """The mean response sigma = G f has an E field that is a symmetric gradient: its double
    curl vanishes.  Voigt |E> = Lambda |Sigma> with tensor components (|Sigma> = L |E>,
    L = Lambda^-1, voigt.py); for a class without major symmetry only sym(R Lambda) enters,
    and the compatible field is E = R^-1 sym(R Lambda) Sigma."""
    m = vt.moduli(name, dim)
    v = random_values(m, rng)
    L = m.numeric(**v)
    Lam = np.linalg.inv(L)
    w = R_weights(dim)
    RL = w[:, None] * Lam
    Esym = (0.5 * (RL + RL.T)) / w[:, None]
    if m.major_symmetric:
        assert np.allclose(Esym, Lam, rtol=1e-12, atol=1e-13)
    G = vt.green(m)
    for _ in range(5):
        q = rng.normal(size=dim)
        f = rng.normal(size=dim)
        Sigma = G(q, **v) @ f
        E = voigt_to_stress(Esym @ Sigma)
        inc = _incompatibility(E, q)
        assert np.abs(inc).max() <= 1e-12 * np.abs(E).max() * q @ q
        # a generic (non-gradient) symmetric tensor is not compatible: the check has teeth
        assert (
            np.abs(_incompatibility(voigt_to_stress(rng.normal(size=len(Sigma))), q)).max() > 1e-3
        )


@pytest.mark.slow
@pytest.mark.parametrize("dim,name", [(2, "isotropic"), (2, "square")])
def test_two_routes_symbolic(dim, name):
    """Lagrange-multiplier G = i W T^T (T W T^T)^-1 == potential route (1 - C M) G_p."""
    m = vt.moduli(name, dim)
    G1 = green_projector(m.compliance, dim)
    G2 = green_psi_route(m.compliance, dim)
    assert (G1 - G2).applyfunc(sp.cancel) == sp.zeros(*G1.shape)


@pytest.mark.parametrize("dim,name", CLASS_CASES)
def test_two_routes_numeric(dim, name, rng):
    """G == (1 - C M) G_p with C the correlator kernel: particular solution plus the
    action-minimising homogeneous part."""
    m = vt.moduli(name, dim)
    v = random_values(m, rng)
    M = np.linalg.inv(m.effective_compliance(**v))
    n = dim * (dim + 1) // 2
    for q in rng.normal(size=(4, dim)):
        T = _T(q)
        Gp = 1j * T.T @ np.linalg.inv(T @ T.T)
        C = vt.correlator(m)(q, **v)
        G = vt.green(m)(q, **v)
        assert np.abs((np.eye(n) - C @ M) @ Gp - G).max() <= 1e-11 * np.abs(G).max()


def test_vacuum_green_q_space():
    """Lambda^-1 = 1: G(q) = (i/q^2)[q_i d_jk + q_j d_ik - q_i q_j q_k/q^2]."""
    for dim in (2, 3):
        q = q_symbols(dim)
        q2 = sum(x**2 for x in q)
        G = green_projector(vacuum_compliance(dim), dim)
        from vctg_theory.voigt import voigt_pairs

        for a, (i, j) in enumerate(voigt_pairs(dim)):
            for k in range(dim):
                want = (
                    sp.I / q2 * (q[i] * int(j == k) + q[j] * int(i == k) - q[i] * q[j] * q[k] / q2)
                )
                assert sp.cancel(G[a, k] - want) == 0


def test_laplace_kernels():
    """-lap g2 = 0 away from 0 with unit flux (-oint n.grad g2 = 1), -lap g4 = g2."""
    for dim in (2, 3):
        r, g2, g4 = laplace_kernels(dim)
        lap = lambda f: sp.diff(f, r, 2) + (dim - 1) / r * sp.diff(f, r)
        assert sp.simplify(lap(g2)) == 0
        assert sp.simplify(-lap(g4) - g2) == 0
        area = 2 * sp.pi * r if dim == 2 else 4 * sp.pi * r**2
        assert sp.simplify(-sp.diff(g2, r) * area) == 1


@pytest.fixture(scope="module")
def real_greens():
    return {d: vacuum_green_real(d) for d in (2, 3)}


@pytest.mark.slow
@pytest.mark.parametrize("dim", (2, 3))
def test_vacuum_green_real_divergence_free(dim, real_greens):
    G = real_greens[dim]
    x = position_symbols(dim)
    for j, k in itertools.product(range(dim), repeat=2):
        assert sp.simplify(sum(sp.diff(G[i][j][k], x[i]) for i in range(dim))) == 0
        for i in range(dim):
            assert sp.simplify(G[i][j][k] - G[j][i][k]) == 0
    # homogeneous of degree 1 - d (a point-force field)
    s = sp.Symbol("s", positive=True)
    e = G[0][0][0]
    assert sp.simplify(e.subs({c: s * c for c in x}, simultaneous=True) - s ** (1 - dim) * e) == 0


@pytest.mark.slow
@pytest.mark.parametrize("dim", (2, 3))
def test_vacuum_green_real_unit_flux(dim, real_greens):
    """oint n_i G_ijk dS = delta_jk through circles / spheres of two radii (quadrature)."""
    x = position_symbols(dim)
    f = sp.lambdify(x, sp.Array(real_greens[dim]), "numpy")
    for rad in (0.3, 2.0):
        for j, k in itertools.product(range(dim), repeat=2):
            if dim == 2:

                def integrand(t):
                    n = np.array([np.cos(t), np.sin(t)])
                    g = np.array(f(*(rad * n)), dtype=float)
                    return n @ g[:, j, k] * rad

                val = integrate.quad(integrand, 0, 2 * np.pi, epsabs=1e-13, epsrel=1e-13)[0]
            else:

                def integrand(p, t):
                    n = np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
                    g = np.array(f(*(rad * n)), dtype=float)
                    return n @ g[:, j, k] * rad**2 * np.sin(t)

                val = integrate.dblquad(
                    integrand, 0, np.pi, 0, 2 * np.pi, epsabs=1e-11, epsrel=1e-11
                )[0]
            assert abs(val - (1.0 if j == k else 0.0)) < 1e-9


def test_green_errors_and_pinch_point():
    m = vt.moduli("isotropic", 2)
    G = vt.green(m)
    out = G(np.array([[0.0, 0.0], [1.0, 0.0]]), lam=1.0, mu=1.0)
    assert np.all(np.isnan(out[0])) and np.all(np.isfinite(out[1]))
    with pytest.raises(ValueError, match="shape"):
        G(np.ones((4, 3)), lam=1.0, mu=1.0)
    with pytest.raises(ValueError, match="positive definite"):
        G(np.ones((4, 2)), lam=1.0, mu=-1.0)
    with pytest.raises(ValueError, match="what"):
        from vctg_theory.kernels import Kernel

        Kernel(m, "response")
