"""Correlators: Airy / Morera / Maxwell / gauge-free equivalence, Gauss's law, the paper's
K_2D, K_3D relations, positivity and rank."""

import numpy as np
import pytest
import sympy as sp
from conftest import CLASS_CASES, generic_q, random_values

import vctg_theory as vt
from vctg_theory.correlators import projector_route, psi_route
from vctg_theory.greens import vacuum_compliance
from vctg_theory.kernels import symbolic_correlator
from vctg_theory.potentials import potential_map, q_symbols
from vctg_theory.voigt import R_weights, divergence_matrix


def _zero(M):
    return M.applyfunc(sp.cancel) == sp.zeros(*M.shape)


@pytest.fixture(scope="module")
def cubic_routes():
    m = vt.moduli("cubic", 3)
    return m, {
        "projector": projector_route(m.compliance, 3),
        "morera": psi_route(m, "morera"),
        "maxwell": psi_route(m, "maxwell"),
    }


@pytest.mark.slow
def test_routes_identical_cubic_symbolic(cubic_routes):
    m, C = cubic_routes
    assert _zero(C["projector"] - C["morera"])
    assert _zero(C["projector"] - C["maxwell"])


@pytest.mark.slow
def test_routes_identical_isotropic_3d_symbolic(cubic_routes):
    """Isotropic = cubic with L11 = lam + 2 mu, L12 = lam, L44 = 2 mu: the Morera and Maxwell
    results of the cubic class specialise to the isotropic projector (computed afresh)."""
    mc, C = cubic_routes
    m = vt.moduli("isotropic", 3)
    lam, mu = m.symbols
    L11, L12, L44 = mc.symbols
    sub = {L11: lam + 2 * mu, L12: lam, L44: 2 * mu}
    Ciso = symbolic_correlator(m, "closed")
    for route in ("morera", "maxwell"):
        for a in range(6):
            for b in range(a, 6):
                assert sp.cancel(C[route][a, b].subs(sub) - Ciso[a, b]) == 0


def test_routes_identical_isotropic_2d_symbolic():
    m = vt.moduli("isotropic", 2)
    assert _zero(psi_route(m, "airy") - projector_route(m.compliance, 2))
    assert _zero(symbolic_correlator(m, "closed") - projector_route(m.compliance, 2))


@pytest.mark.slow
def test_routes_identical_square_2d_symbolic():
    m = vt.moduli("square", 2)
    assert _zero(psi_route(m, "airy") - projector_route(m.compliance, 2))


def _numeric_psi_route(dim, gauge, M, q):
    A = np.array(potential_map(dim, gauge).subs(dict(zip(q_symbols(dim), q))), dtype=complex)
    B = A.T @ M @ A
    return (A @ np.linalg.inv(B) @ A.T).real


@pytest.mark.parametrize("dim,name", CLASS_CASES)
def test_routes_agree_numerically_every_class(dim, name, rng):
    """psi route(s) with the numeric action M = sym(R Lambda) at generic q == the kernel."""
    m = vt.moduli(name, dim)
    v = random_values(m, rng)
    W = m.effective_compliance(**v)
    M = np.linalg.inv(W)
    C = vt.correlator(m)
    gauges = ("airy",) if dim == 2 else ("morera", "maxwell")
    for q in generic_q(rng, dim, 4):
        Ck = C(q, **v)
        for g in gauges:
            Cp = _numeric_psi_route(dim, g, M, q)
            assert np.abs(Cp - Ck).max() <= 1e-9 * np.abs(Ck).max()


@pytest.mark.parametrize("dim,name", CLASS_CASES)
def test_gauss_law_every_class(dim, name, rng):
    """q_i C_ij,kl = 0 to 1e-12 relative, and C is symmetric."""
    m = vt.moduli(name, dim)
    v = random_values(m, rng)
    q = rng.normal(size=(50, dim))
    C = vt.correlator(m)(q, **v)
    T = np.stack([np.array(divergence_matrix(list(qq)).tolist(), dtype=float) for qq in q])
    resid = np.einsum("pjn,pnm->pjm", T, C)
    scale = np.abs(C).max(axis=(1, 2)) * np.linalg.norm(q, axis=1)
    assert np.all(np.abs(resid).max(axis=(1, 2)) <= 1e-12 * scale)
    assert np.allclose(C, np.swapaxes(C, -1, -2), rtol=0, atol=1e-13 * np.abs(C).max())


@pytest.mark.parametrize("dim,name", CLASS_CASES)
def test_psd_and_rank(dim, name, rng):
    """C(q) is positive semi-definite with rank n - d (d Gauss constraints) for valid Lambda^-1,
    and C(q) is homogeneous of degree 0 in q (pinch point)."""
    m = vt.moduli(name, dim)
    for _ in range(3):
        v = random_values(m, rng, spread=0.8)
        q = rng.normal(size=(20, dim))
        K = vt.correlator(m)
        C = K(q, **v)
        ev = np.linalg.eigvalsh(C)
        top = ev[:, -1:]
        assert np.all(ev >= -1e-12 * top)
        assert np.all(ev[:, :dim] <= 1e-12 * top)  # d zero modes
        assert np.all(ev[:, dim:] > 1e-6 * top)  # n - d positive
        assert np.allclose(K(3.7 * q, **v), C, rtol=1e-12, atol=1e-14 * np.abs(C).max())


def test_K_relations():
    """K_2D = mu(lam+mu)/(lam+2mu) = mu/(2(1-nu)); K_3D = (4mu/9)(3lam+2mu)/(lam+2mu)
    = (4mu/9)(1+nu)/(1-nu), nu = lam/(2(lam+mu)) (the paper's relations)."""
    for dim in (2, 3):
        m = vt.moduli("isotropic", dim)
        lam, mu = m.symbols
        nu = lam / (2 * (lam + mu))
        K = vt.pressure_correlation(m)
        assert not (K.free_symbols & set(q_symbols(dim)))  # q independent
        if dim == 2:
            assert sp.simplify(K - mu * (lam + mu) / (lam + 2 * mu)) == 0
            assert sp.simplify(K - mu / (2 * (1 - nu))) == 0
        else:
            assert sp.simplify(K - 4 * mu / 9 * (3 * lam + 2 * mu) / (lam + 2 * mu)) == 0
            assert sp.simplify(K - 4 * mu / 9 * (1 + nu) / (1 - nu)) == 0


def test_2d_iso_is_4K_vacuum_and_normalisation():
    """C^iso = 4 K_2D C^vac, where C^vac is the correlator of Lambda^-1 = 1 (W = R^-1, the
    paper's K = 1), and C^vac_xxxx = sin^4 theta, so C_xxxx = 4 K_2D sin^4 theta."""
    m = vt.moduli("isotropic", 2)
    C = symbolic_correlator(m, "closed")
    K = vt.pressure_correlation(m)
    Cv = projector_route(vacuum_compliance(2), 2)
    assert _zero(C - 4 * K * Cv)
    t = sp.Symbol("t", real=True)
    qx, qy = q_symbols(2)
    assert sp.simplify(Cv[0, 0].subs({qx: sp.cos(t), qy: sp.sin(t)}) - sp.sin(t) ** 4) == 0
    # 2D correlators depend on lam, mu only through K_2D
    lam, mu = m.symbols
    assert all(not (sp.cancel(e / K).free_symbols & {lam, mu}) for e in C)


def test_3d_depends_on_lam_and_mu_separately():
    """Two (lam, mu) pairs with the same K_3D give different 3D correlators (but the same
    pressure correlation), unlike 2D."""
    m = vt.moduli("isotropic", 3)
    K3 = lambda l, u: 4 * u / 9 * (3 * l + 2 * u) / (l + 2 * u)
    l1, u1, u2 = 1.0, 1.0, 0.8
    # solve K3(l2, u2) = K3(l1, u1) for l2: 4u(3l+2u) = 9K(l+2u)
    K = K3(l1, u1)
    l2 = (18 * K * u2 - 8 * u2**2) / (12 * u2 - 9 * K)
    assert l2 > 0 and abs(K3(l2, u2) - K) < 1e-14
    q = np.array([[0.3, 0.5, 0.8], [1.0, 0.2, -0.4]])
    C = vt.correlator(m)
    C1, C2 = C(q, lam=l1, mu=u1), C(q, lam=l2, mu=u2)
    assert np.abs(C1 - C2).max() > 1e-2
    p = np.array([1, 1, 1, 0, 0, 0]) / 3
    assert np.allclose(p @ C1 @ p, K) and np.allclose(p @ C2 @ p, K)
    # in 2D the same construction gives identical correlators
    m2 = vt.moduli("isotropic", 2)
    K2 = lambda l, u: u * (l + u) / (l + 2 * u)
    Kt = K2(1.0, 1.0)
    u2 = 0.9
    l2 = (Kt * 2 * u2 - u2**2) / (u2 - Kt)  # u(l+u) = K(l+2u)
    q2 = np.array([[0.3, 0.5], [1.0, -0.2]])
    C2d = vt.correlator(m2)
    assert np.allclose(C2d(q2, lam=1.0, mu=1.0), C2d(q2, lam=l2, mu=u2), rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_pressure_correlation_direction_dependent_for_cubic():
    m = vt.moduli("cubic", 3)
    P = vt.pressure_correlation(m)
    q = q_symbols(3)
    v = {s: val for s, val in zip(m.symbols, (3.0, 0.5, 1.2))}
    a = float(P.subs(v).subs(dict(zip(q, (0, 0, 1)))))
    b = float(P.subs(v).subs(dict(zip(q, (1, 1, 1)))))
    assert abs(a - b) > 1e-3
    # and it equals p^T C p of the kernel
    C = vt.correlator(m)(np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]]), L11=3.0, L12=0.5, L44=1.2)
    p = np.array([1, 1, 1, 0, 0, 0]) / 3
    assert np.allclose([p @ C[0] @ p, p @ C[1] @ p], [a, b], rtol=1e-12)


def test_correlator_uses_only_symmetric_part_of_action(rng):
    """A non-major-symmetric Lambda^-1 gives the correlator of the general class at
    W = sym(R Lambda)^-1."""
    m = vt.moduli("general_nonsymmetric", 3)
    v = random_values(m, rng)
    W = m.effective_compliance(**v)
    g = vt.moduli("general", 3)
    w = R_weights(3)
    vg = {f"L{a + 1}{b + 1}": W[a, b] * w[b] for a in range(6) for b in range(a, 6)}
    q = rng.normal(size=(5, 3))
    assert np.allclose(vt.correlator(m)(q, **v), vt.correlator(g)(q, **vg), rtol=1e-12, atol=1e-14)
