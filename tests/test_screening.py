"""Screened vector-charge theory: derivation, generated kernels, real-space representation.

Each test checks a property that can fail: the Debye-Hueckel derivation against plane
waves, kernels against an independent numpy solve and against today's unscreened kernels
(kappa -> 0, |q|^2 >> |kappa|), q -> 0 limits (perfect screening, Sherman-Morrison for the
rank-one dyad), Gauss's law with the induced charge, the real-space representation against
the isotropic closed forms, the PDE residual, the delta-function weight (flux), the large-r
behaviour and an FFT inverse transform.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import sympy as sp

import vctg_theory as vt
from vctg_theory import screening as S
from vctg_theory.greens import vacuum_green_real
from vctg_theory.potentials import position_symbols
from vctg_theory.screening_realspace import (
    C0_2D,
    EULER,
    ScreenedGreenRealSpace,
    _poles,
    _semisimple_eigenvectors,
    radial_pole_2d,
    unscreened_potential_real,
)
from vctg_theory.stable import divergence_operator
from vctg_theory.voigt import voigt_pairs


def dyad_at_angle(u, v, cos):
    """``u w^T`` with ``w`` in the plane of ``u, v`` at angle ``arccos(cos)`` to ``u``."""
    e = u / np.linalg.norm(u)
    p = v - (v @ e) * e
    p /= np.linalg.norm(p)
    return np.outer(u, np.linalg.norm(u) * (cos * e + np.sqrt(1 - cos**2) * p))


def kappas(rng, dim):
    """Named screening tensors: symmetric positive definite, non-symmetric (positive
    symmetric part), rank-one symmetric and non-symmetric dyads, indefinite.  The
    non-symmetric dyad ``a b^T`` is at cos(a, b) = 0.7: ``A(u)^-1 a b^T`` has the one non-zero
    eigenvalue ``a.b - (a.u)(b.u)/2``, which vanishes (a nilpotent, non-diagonalisable
    matrix) in some direction iff |cos(a, b)| < 1/3, and the test is about the PDE, not that
    edge (test_a_dyad_turns_defective_exactly_where_the_criterion_says is).  Its double zero
    eigenvalue is what one machine's LAPACK returned with parallel eigenvectors (condition
    number inf): ``_poles`` rebuilds such an eigenspace from the null space."""
    A = rng.normal(size=(dim, dim))
    pd = A @ A.T + 0.5 * np.eye(dim)
    u, v = rng.normal(size=dim), rng.normal(size=dim)
    B = rng.normal(size=(dim, dim))
    return {
        "sym": pd,
        "nonsym": pd + 0.3 * rng.normal(size=(dim, dim)),
        "rank1": 1.3 * np.outer(u, u),
        "rank1_nonsym": dyad_at_angle(u, v, 0.7),
        "indefinite": (B + B.T) / 2 + 0.2 * np.diag([1.0, -1.0, 0.5][:dim]),
    }


def direct(m, values, q, kap):
    """Independent numpy route: G^phi = 2 (2 T W T^T + kappa)^-1, G^sigma = i W T^T G^phi."""
    W = m.effective_compliance(**values)
    T = divergence_operator(q)
    Gp = 2 * np.linalg.inv(2 * np.einsum("...ja,ab,...kb->...jk", T, W, T) + kap)
    return Gp, 1j * np.einsum("ab,...kb,...kl->...al", W, T, Gp)


CLASSES = [
    (2, "isotropic", {"lam": 0.7, "mu": 1.1}),
    (3, "isotropic", {"lam": 0.4, "mu": 0.9}),
    (2, "general_nonsymmetric", None),
    (3, "general", None),
]


def class_values(dim, name, values, rng):
    m = vt.moduli(name, dim)
    if values is None:
        from conftest import random_values

        values = random_values(m, rng)
    return m, values


# --------------------------------------------------------------------------------------
# derivation
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
def test_debye_huckel_derivation(dim):
    dh = S.debye_huckel(dim)
    assert dh.energy_residual == 0  # field energy = 1/2 phi . rho
    assert dh.gauss_factor == 2  # d_i[d_i phi_j + d_j phi_i] = -2 rho_j
    expect = 2 * dh.beta * dh.rho_bar * dh.Q.T  # kappa_jk = 2 beta <rho_j> Q_k
    assert (dh.kappa - expect).applyfunc(sp.expand) == sp.zeros(dim, dim)
    # the operator acting on a plane wave reproduces the real-space linearised equation
    q = vt.potentials.q_symbols(dim)
    q2 = sum(v**2 for v in q)
    L = q2 * sp.eye(dim) + sp.Matrix(q) * sp.Matrix(q).T + dh.kappa
    assert (dh.fourier_operator - L).applyfunc(sp.expand) == sp.zeros(dim, dim)
    # the induced charge to second order: Boltzmann factor exp(-beta Q.phi), not exp(+...)
    eps = sp.Symbol("eps")
    x = sum(dh.Q[k] * dh.phi[k] for k in range(dim)) * dh.beta
    second = sp.diff(dh.rho_induced[0].subs({p: eps * p for p in dh.phi}), eps, 2).subs(eps, 0) / 2
    assert sp.expand(second - dh.rho_bar[0] * x**2 / 2) == 0


@pytest.mark.parametrize("dim", [2, 3])
def test_screened_operator_vacuum_is_paper_operator(dim):
    q = vt.potentials.q_symbols(dim)
    kap = S.kappa_symbols(dim)
    L = S.screened_operator(vt.greens.vacuum_compliance(dim), dim, kap)
    q2 = sum(v**2 for v in q)
    assert (L - q2 * sp.eye(dim) - sp.Matrix(q) * sp.Matrix(q).T - kap).applyfunc(
        sp.expand
    ) == sp.zeros(dim, dim)


# --------------------------------------------------------------------------------------
# generated kernels
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("dim,name,values", CLASSES)
def test_kernels_match_direct_solve(dim, name, values, rng):
    m, values = class_values(dim, name, values, rng)
    q = rng.normal(size=(7, dim))
    for kap in kappas(rng, dim).values():
        Gp, Gs = direct(m, values, q, kap)
        assert np.allclose(
            S.screened_potential_green(m)(q, kap, **values),
            Gp,
            rtol=1e-12,
            atol=1e-12 * np.abs(Gp).max(),
        )
        assert np.allclose(
            S.screened_green(m)(q, kap, **values), Gs, rtol=1e-12, atol=1e-12 * np.abs(Gs).max()
        )


@pytest.mark.parametrize("dim,name,values", CLASSES)
def test_kappa_zero_and_large_q_reduce_to_unscreened(dim, name, values, rng):
    m, values = class_values(dim, name, values, rng)
    q = rng.normal(size=(6, dim))
    G0 = vt.green(m, form="projector")(q, **values)
    Gs = S.screened_green(m)
    assert np.allclose(Gs(q, np.zeros((dim, dim)), **values), G0, rtol=1e-11, atol=1e-12)
    # |q|^2 >> |kappa|: relative deviation ~ |kappa|/q^2 (x10 in q -> /100)
    kap = kappas(rng, dim)["nonsym"]
    dev = [
        np.abs(Gs(s * q, kap, **values) - vt.green(m, form="projector")(s * q, **values)).max()
        / np.abs(vt.green(m, form="projector")(s * q, **values)).max()
        for s in (10.0, 100.0)
    ]
    assert dev[0] < 0.1 and 80 < dev[0] / dev[1] < 120


@pytest.mark.parametrize("dim", [2, 3])
def test_vacuum_potential_at_kappa_zero_is_unscreened(dim, rng):
    """2 (q^2 + q q)^-1 = 2/q^2 delta - q q/q^4 (the appendix's eq. potgreenexp in q space)."""
    m = vt.moduli("isotropic", dim)
    q = rng.normal(size=(5, dim))
    q2 = (q * q).sum(-1)[:, None, None]
    ref = 2 * np.eye(dim) / q2 - q[:, :, None] * q[:, None, :] / q2**2
    # vacuum Lambda^-1 = 1: lam = 0, 2 mu = 1
    got = S.screened_potential_green(m)(q, np.zeros((dim, dim)), lam=0.0, mu=0.5)
    assert np.allclose(got, ref, rtol=1e-13, atol=0)


@pytest.mark.parametrize("dim,name,values", CLASSES[:2])
def test_gauss_law_and_perfect_screening(dim, name, values, rng):
    """-i q_i G_ijk = delta_jk - kappa G^phi/2 (test + induced charge); q -> 0 with an
    invertible kappa: G^phi -> 2 kappa^-1 and the total charge (and G^sigma) -> 0."""
    m, values = class_values(dim, name, values, rng)
    q = rng.normal(size=(6, dim))
    T = divergence_operator(q)
    for kap in kappas(rng, dim).values():
        Gp = S.screened_potential_green(m)(q, kap, **values)
        Gs = S.screened_green(m)(q, kap, **values)
        lhs = -1j * np.einsum("...ja,...ak->...jk", T, Gs)
        assert np.allclose(lhs, np.eye(dim) - kap @ Gp / 2, atol=1e-12)
    kap = kappas(rng, dim)["nonsym"]
    q0 = np.zeros((1, dim))
    assert np.allclose(
        S.screened_potential_green(m)(q0, kap, **values)[0], 2 * np.linalg.inv(kap), rtol=1e-13
    )
    assert np.all(S.screened_green(m)(q0, kap, **values) == 0)
    small = 1e-4 * q
    ratio = (
        np.abs(S.screened_green(m)(small, kap, **values)).max()
        / np.abs(S.screened_green(m)(1e-3 * q, kap, **values)).max()
    )
    assert 0.09 < ratio < 0.11  # linear in q


@pytest.mark.parametrize("dim", [2, 3])
def test_rank_one_q_to_zero_is_sherman_morrison(dim, rng):
    """kappa = a b^T: q^2 G^phi(q u) -> 2 [A^-1 - A^-1 a b^T A^-1 / (b^T A^-1 a)], A = 2K/q^2:
    only the charge component along a is screened; the rest stays long-ranged."""
    m = vt.moduli("isotropic", dim)
    values = {"lam": 0.6, "mu": 0.8}
    a, b = rng.normal(size=dim), rng.normal(size=dim)
    u = rng.normal(size=(4, dim))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    W = m.effective_compliance(**values)
    T = divergence_operator(u)
    Ainv = np.linalg.inv(2 * np.einsum("...ja,ab,...kb->...jk", T, W, T))
    Aa, bA = Ainv @ a, b @ Ainv
    P = Ainv - Aa[:, :, None] * bA[:, None, :] / np.einsum("k,nk->n", b, Aa)[:, None, None]
    G = S.screened_potential_green(m)
    err = [
        np.abs(qs**2 * G(qs * u, np.outer(a, b), **values) - 2 * P).max() / np.abs(P).max()
        for qs in (1e-2, 2e-3)
    ]
    assert err[1] < 1e-3 and 20 < err[0] / err[1] < 30  # -> P, corrections O(q^2)
    # far below the screening scale the adjugate form hands over to LU (3D: det ~ q^4); the
    # reported bound covers the actual error and is warned about when above WARN_ERROR
    qs = 1e-5
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        got = G(qs * u, np.outer(a, b), **values)
    assert G.last_method == "stable"
    actual = np.abs(qs**2 * got - 2 * P).max() / np.abs(P).max()
    assert actual < G.last_error_bound + err[1] * 1e-4
    warned = [w for w in rec if issubclass(w.category, vt.kernels.AccuracyWarning)]
    assert bool(warned) == (G.last_error_bound > vt.kernels.WARN_ERROR)


@pytest.mark.parametrize("dim", [2, 3])
def test_kernel_bad_input(dim):
    m = vt.moduli("isotropic", dim)
    v = {"lam": 0.5, "mu": 1.0}
    G = S.screened_green(m)
    q = np.ones((2, dim))
    with pytest.raises(ValueError, match="kappa"):
        G(q, np.eye(dim + 1), **v)
    with pytest.raises(ValueError, match="kappa"):
        G(q, np.full((dim, dim), np.nan), **v)
    with pytest.raises(ValueError, match="kappa"):
        G(q, 1j * np.eye(dim), **v)
    with pytest.raises(ValueError, match="kappa"):
        G(q, 2.0, **v)
    with pytest.raises(ValueError, match="q must have shape"):
        G(np.ones((2, dim + 1)), np.eye(dim), **v)
    with pytest.raises(ValueError, match="q: .*q = 0 with a singular kappa"):
        G(np.zeros((1, dim)), np.zeros((dim, dim)), **v)
    with pytest.raises(ValueError, match="q: .*q = 0 with a singular kappa"):
        S.screened_potential_green(m)(
            np.zeros((3, dim)), np.outer(np.ones(dim), np.arange(dim)), **v
        )
    # vacuum, kappa = -k: pole at |q|^2 = k (transverse modes)
    vac = {"lam": 0.0, "mu": 0.5}
    with pytest.raises(ValueError, match="q: .*real pole"):
        G(np.eye(dim)[:1] * 2.0, -4.0 * np.eye(dim), **vac)
    with pytest.raises(ValueError, match="missing"):
        G(q, np.eye(dim), lam=1.0)


# --------------------------------------------------------------------------------------
# real space
# --------------------------------------------------------------------------------------
def closed_form(dim, sign, k0):
    G, x, kap0 = S.isotropic_screened_potential(dim, sign)
    f = sp.lambdify(x, G.subs(kap0, k0), ["scipy", "numpy"])
    return lambda pts: np.array([np.array(f(*p), dtype=float) for p in pts])


@pytest.mark.parametrize(
    "dim,sign",
    [
        (2, 1),
        pytest.param(2, -1, marks=pytest.mark.slow),
        pytest.param(3, 1, marks=pytest.mark.slow),
        pytest.param(3, -1, marks=pytest.mark.slow),
    ],
)
def test_realspace_matches_isotropic_closed_form(dim, sign, rng):
    k0 = 1.7
    pts = rng.normal(size=(3, dim)) * 1.5
    R = ScreenedGreenRealSpace(sign * k0 * np.eye(dim), dim).compute(pts)
    ref = closed_form(dim, sign, k0)(pts)
    assert np.abs(R.potential - ref).max() < 1e-12 * np.abs(ref).max()
    assert R.error_estimate < 1e-12
    St, x, kap0 = S.isotropic_screened_stress(dim, sign)
    fs = sp.lambdify(x, St.subs(kap0, k0), ["scipy", "numpy"])
    ref_s = np.array([np.array(fs(*p), dtype=float) for p in pts])
    assert np.abs(R.stress - ref_s).max() < 1e-12 * np.abs(ref_s).max()


def second_derivatives(R_cls, p, h):
    """Potential, gradient, finite-difference gradient and d_a d_b G (4th-order differences
    of the exact gradient), and the quadrature error estimate."""
    dim = p.size
    pts = [p] + [p + s * h * np.eye(dim)[a] for a in range(dim) for s in (-2, -1, 1, 2)]
    R = R_cls.compute(np.array(pts))
    g = R.potential_gradient
    H = np.array(
        [
            (g[1 + 4 * a] - 8 * g[2 + 4 * a] + 8 * g[3 + 4 * a] - g[4 + 4 * a]) / (12 * h)
            for a in range(dim)
        ]
    )
    dG = np.array(
        [
            (
                R.potential[1 + 4 * a]
                - 8 * R.potential[2 + 4 * a]
                + 8 * R.potential[3 + 4 * a]
                - R.potential[4 + 4 * a]
            )
            / (12 * h)
            for a in range(dim)
        ]
    )
    return R.potential[0], g[0], dG, H, R.error_estimate  # H[a, b, j, k] = d_a d_b G_jk


SLOW3 = pytest.mark.slow


def test_a_dyad_turns_defective_exactly_where_the_criterion_says(rng):
    """kappa = a b^T (unit a, b, c = a.b): in the a-b plane n = cos t e1 + sin t e2 (e1, e2
    along a + b, a - b) gives (a.n)(b.n) = (c + cos 2t) / 2, so A(n)^-1 kappa is nilpotent
    (defective) at cos 2t = 3c, which exists iff |c| <= 1/3.  There the pole decomposition
    either refuses (condition number over 1e10) or reports a condition number of at least
    1e6 (rounding leaves a defective matrix's eigenvectors ~sqrt(eps) apart); at c = 0.7 no
    direction comes near (condition numbers below 1e3 over 2000 random directions)."""
    u, v = rng.normal(size=3), rng.normal(size=3)
    kap = dyad_at_angle(u, v, 0.2)
    a, b = kap[:, 0] / np.linalg.norm(kap[:, 0]), kap[0] / np.linalg.norm(kap[0])
    c = a @ b
    e1, e2 = (a + b) / np.linalg.norm(a + b), (a - b) / np.linalg.norm(a - b)
    t = np.arccos(3 * c) / 2
    n = (np.cos(t) * e1 + np.sin(t) * e2)[None]
    assert abs((n[0] @ a) * (n[0] @ b) - 2 * c) < 1e-12
    M = (np.eye(3) - 0.5 * n.T @ n) @ np.outer(a, b)
    assert (
        abs(np.trace(M)) < 1e-12 and np.linalg.matrix_rank(M) == 1
    )  # rank one, trace 0: nilpotent
    try:
        cond = _poles(n, np.outer(a, b), False)[3][0]
        assert cond >= 1e6
    except ValueError as e:
        assert "not diagonalisable" in str(e)
    ok = dyad_at_angle(u, v, 0.7)
    dirs = rng.normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    assert np.all(_poles(dirs, ok, False)[3] < 1e3)


PDE_CASES = (
    [(2, k) for k in ("sym", "nonsym", "rank1", "rank1_nonsym", "indefinite")]
    + [(3, "nonsym")]
    + [pytest.param(3, k, marks=SLOW3) for k in ("sym", "rank1", "rank1_nonsym", "indefinite")]
)


@pytest.mark.parametrize("dim,name", PDE_CASES)
def test_realspace_pde_residual_and_gradient(dim, name, rng):
    """(-lap - d d^T + kappa) G^phi = 0 away from the origin for every kind of kappa, and the
    exact gradient equals the finite-difference one (to the differences' truncation plus the
    reported quadrature error amplified by 1/h)."""
    kap = kappas(rng, dim)[name]
    p = rng.normal(size=dim)
    p *= 1.2 / np.linalg.norm(p)
    h = 1e-3
    G, g, dG, H, err = second_derivatives(ScreenedGreenRealSpace(kap, dim), p, h)
    lap = np.einsum("aajk->jk", H)
    dd = np.array([sum(H[j, l, l, :] for l in range(dim)) for j in range(dim)])
    res = -lap - dd + kap @ G
    noise = 20 * err * np.abs(G).max() / h
    assert np.abs(res).max() < 1e-9 * (np.abs(lap).max() + np.abs(kap @ G).max()) + noise / h
    assert np.abs(dG - g).max() < 1e-9 * np.abs(g).max() + noise


def flux(kap, dim, eps, nodes=24):
    """oint n_i sigma_ij^(k) dS over a circle/sphere of radius eps, [d(j), d(k)]."""
    if dim == 2:
        th = 2 * np.pi * np.arange(nodes) / nodes
        n = np.stack([np.cos(th), np.sin(th)], -1)
        w = np.full(nodes, 2 * np.pi / nodes * eps)
    else:
        # exact for the unscreened flux (cubic in n); the screened part is O(eps^2) smaller
        t, wt = np.polynomial.legendre.leggauss(4)
        ph = 2 * np.pi * np.arange(8) / 8
        T, P = np.meshgrid(t, ph, indexing="ij")
        st = np.sqrt(1 - T**2)
        n = np.stack([st * np.cos(P), st * np.sin(P), T], -1).reshape(-1, 3)
        w = (wt[:, None] * np.full(8, 2 * np.pi / 8)).ravel() * eps**2
    sv = ScreenedGreenRealSpace(kap, dim).compute(eps * n).stress
    sig = np.zeros((len(n), dim, dim, dim))
    for a, (i, j) in enumerate(voigt_pairs(dim)):
        sig[:, i, j] = sig[:, j, i] = sv[:, a]
    return np.einsum("p,pi,pijk->jk", w, n, sig)


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_realspace_delta_weight(dim, rng):
    """Flux through a small circle/sphere = delta_jk - kappa int_ball G^L (Gauss's law with the
    induced charge): the delta weight is exactly 1.  The ball integral is the unscreened one
    (2D: eps^2[-3/8 (ln eps - 1/2) + 1/16 + pi c0] delta; 3D: 5/12 eps^2 delta) plus the
    ball volume times the (smooth) screening correction G^L - G^L_0 near the origin."""
    kap = kappas(rng, dim)["nonsym"]
    eps = 0.02
    F = flux(kap, dim, eps)
    I = (
        eps**2 * (-3 / 8 * (np.log(eps) - 0.5) + 1 / 16 + np.pi * C0_2D)
        if dim == 2
        else 5 / 12 * eps**2
    )
    p = np.full((1, dim), eps / 2 / np.sqrt(dim))
    corr = (
        ScreenedGreenRealSpace(kap, dim).compute(p).potential[0] / 2
        - unscreened_potential_real(p)[0][0]
    )
    vol = np.pi * eps**2 if dim == 2 else 4 / 3 * np.pi * eps**3
    expect = np.eye(dim) - kap @ (I * np.eye(dim) + vol * corr)
    assert np.abs(F - np.eye(dim)).max() < 10 * I * np.abs(kap).max()  # -> delta
    assert np.abs(F - expect).max() < 2e-3 * np.abs(F - np.eye(dim)).max()


def test_realspace_total_screening_2d(rng):
    """Positive definite kappa: the induced cloud neutralises the test charge, the flux through
    a large circle vanishes (it is delta_jk at small radius, previous test)."""
    kap = kappas(rng, 2)["sym"]
    m = np.sqrt(np.linalg.eigvalsh(kap).min() / 2)  # slowest screening mass (bound)
    f2, f4 = (np.abs(flux(kap, 2, R / m, nodes=16)).max() for R in (2.0, 4.0))
    assert f2 < 0.3 and f4 < 0.2 * f2  # measured 0.20, 0.028


@pytest.mark.slow
def test_realspace_rank_one_large_r_3d(rng):
    """kappa = c a a^T: r G^phi(r) -> (1/(4 pi^2)) oint_{u . rhat = 0} P(u) with P the
    Sherman-Morrison limit (unscreened in the components orthogonal to a); error ~ 1/r^2."""
    a = rng.normal(size=3)
    kap = 2.0 * np.outer(a, a)
    rhat = rng.normal(size=3)
    rhat /= np.linalg.norm(rhat)
    e1 = np.cross(rhat, [1.0, 0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(rhat, e1)
    ph = 2 * np.pi * np.arange(256) / 256
    u = np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2
    Ainv = np.eye(3) - 0.5 * u[:, :, None] * u[:, None, :]
    Aa = Ainv @ a
    P = Ainv - Aa[:, :, None] * Aa[:, None, :] / (Aa @ a)[:, None, None]
    limit = 2 * P.mean(0) * 2 * np.pi / (8 * np.pi**2)  # r G^phi, G^phi = 2 G^L
    errs = []
    for r in (4.0, 8.0, 16.0):
        R = ScreenedGreenRealSpace(kap, 3).compute((r * rhat)[None])
        errs.append(np.abs(r * R.potential[0] - limit).max())
    assert errs[2] < 0.02 * np.abs(limit).max()
    assert 2.5 < errs[0] / errs[1] < 6 and 2.5 < errs[1] / errs[2] < 6


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_realspace_pd_kappa_decays_exponentially(dim, rng):
    kap = kappas(rng, dim)["sym"]
    rhat = rng.normal(size=dim)
    rhat /= np.linalg.norm(rhat)
    mmin = np.sqrt(np.linalg.eigvalsh(kap).min() / 2)  # slowest mass >= sqrt(min eig/2)
    rs = np.array([6.0, 9.0]) / mmin
    R = ScreenedGreenRealSpace(kap, dim).compute(rs[:, None] * rhat)
    G0, _ = unscreened_potential_real(rs[:, None] * rhat)
    g = np.abs(R.potential).max(axis=(1, 2))
    assert g[0] < 1e-2 * np.abs(2 * G0[0]).max()
    assert g[1] < g[0] * np.exp(-2.0)  # faster than e^{-mmin r} at least


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_realspace_kappa_to_zero_is_unscreened(dim, rng):
    """Stress response at tiny kappa equals the vacuum G_ijk(r) of greens.vacuum_green_real."""
    x = position_symbols(dim)
    Gv = sp.lambdify(x, sp.Array(vacuum_green_real(dim)), "numpy")
    pts = rng.normal(size=(3, dim))
    kap = 1e-10 * kappas(rng, dim)["nonsym"]
    S_ = ScreenedGreenRealSpace(kap, dim).compute(pts).stress
    for p, s in zip(pts, S_):
        ref = np.array(Gv(*p), dtype=float)
        want = np.array([ref[i, j] for i, j in voigt_pairs(dim)])
        assert np.abs(s - want).max() < 1e-7 * np.abs(want).max()


def test_unscreened_2d_constant_is_the_angular_average(rng):
    """(1/4 pi^2) int A^-1(u) (-gamma - ln|r u.rhat|) dtheta = G^L_0 with c0 of the docstring."""
    from scipy import integrate

    p = rng.normal(size=2)
    r = np.linalg.norm(p)
    rhat = p / r
    out = np.zeros((2, 2))
    for j in range(2):
        for k in range(2):

            def f(th):
                u = np.array([np.cos(th), np.sin(th)])
                return ((j == k) - u[j] * u[k] / 2) * (-EULER - np.log(r * abs(u @ rhat)))

            t0 = np.arctan2(rhat[1], rhat[0]) + np.pi / 2  # where u . rhat = 0
            out[j, k] = sum(
                integrate.quad(f, t0 + s * np.pi, t0 + (s + 1) * np.pi, limit=200, epsabs=1e-13)[0]
                for s in (0, 1)
            ) / (4 * np.pi**2)
    G0, _ = unscreened_potential_real(p[None])
    assert np.abs(out - G0[0]).max() < 1e-10


@pytest.mark.parametrize("mu", [1.3, 0.2 + 0.7j, -2.0, 40.0])
def test_radial_pole_2d_against_quadrature(mu):
    """D(mu, s) + ln-subtraction against direct Fourier quadrature (weight='cos'); negative mu
    against the principal value; the three regimes join smoothly."""
    from scipy import integrate

    for s in (0.05, 0.8, 3.0, 9.0):
        D, dD = radial_pole_2d(mu, s)
        if np.isreal(mu) and mu < 0:
            k = np.sqrt(-mu)
            # PV: q/(q^2 - k^2) = [1/(q - k) + 1/(q + k)]/2, Cauchy weight on [0, Q], regular tail
            Q = 60.0
            f = lambda q: 0.5 * np.cos(q * s)
            ref = (
                integrate.quad(lambda q: f(q) / (q + k), 0, Q, limit=500)[0]
                + integrate.quad(f, 0, Q, weight="cauchy", wvar=k, limit=500)[0]
                + integrate.quad(
                    lambda q: q / (q * q - k * k), Q, np.inf, weight="cos", wvar=s, limit=500
                )[0]
            )
            got = D.real - EULER - np.log(s)
            assert abs(got - ref) < 1e-7
            continue
        fr = lambda q: (q / (q * q + mu)).real
        fi = lambda q: (q / (q * q + mu)).imag
        ref = complex(
            integrate.quad(fr, 0, np.inf, weight="cos", wvar=s, limit=500)[0],
            integrate.quad(fi, 0, np.inf, weight="cos", wvar=s, limit=500)[0],
        )
        assert abs(D - EULER - np.log(s) - ref) < 1e-7
        h = 1e-5 * s
        fd = (radial_pole_2d(mu, s + h)[0] - radial_pole_2d(mu, s - h)[0]) / (2 * h)
        assert abs(fd - dD) < 1e-6 * (1 + abs(dD))
    # regime boundaries |z| = 2 and 40: continuous to rounding
    b = np.sqrt(complex(mu))
    for zb in (2.0, 40.0):
        s0 = zb / abs(b)
        lo, hi = radial_pole_2d(mu, s0 * (1 - 1e-12)), radial_pole_2d(mu, s0 * (1 + 1e-12))
        assert abs(lo[0] - hi[0]) < 1e-9 * (1 + abs(lo[0])) and abs(lo[1] - hi[1]) < 1e-9 * (
            1 + abs(lo[1])
        )


def fft_potential(kap, c, dim, N, Lb):
    """2 FT^-1[(q^2+qq+kappa)^-1 - (q^2+qq+c)^-1] on a periodic grid (decays fast)."""
    n = np.fft.fftfreq(N, d=1.0 / N)
    q = np.stack(np.meshgrid(*([2 * np.pi * n / Lb] * dim), indexing="ij"), -1)
    q2 = (q * q).sum(-1)[..., None, None]
    base = q2 * np.eye(dim) + q[..., :, None] * q[..., None, :]
    F = 2 * (np.linalg.inv(base + kap) - np.linalg.inv(base + c * np.eye(dim)))
    return np.fft.fftn(F, axes=tuple(range(dim))).real / Lb**dim, Lb / N


@pytest.mark.parametrize(
    "dim,N,Lb,tol", [(2, 256, 24.0, 1e-5), pytest.param(3, 64, 16.0, 1e-3, marks=pytest.mark.slow)]
)
def test_realspace_agrees_with_fft(dim, N, Lb, tol, rng):
    kap = kappas(rng, dim)["nonsym"] + 0.5 * np.eye(dim)
    c = 1.5
    Gf, h = fft_potential(kap, c, dim, N, Lb)
    idx = [(12, 5, -3)[:dim], (-20, 9, 6)[:dim]] if dim == 2 else [(4, 2, -1), (-6, 3, 2)]
    pts = np.array(idx, dtype=float) * h
    R = ScreenedGreenRealSpace(kap, dim).compute(pts)
    ref = closed_form(dim, 1, c)(pts)
    for k, i in enumerate(idx):
        assert (
            np.abs(Gf[tuple(i)] + ref[k] - R.potential[k]).max()
            < tol * np.abs(R.potential[k]).max()
        )


def test_realspace_bad_input():
    with pytest.raises(ValueError, match="kappa"):
        ScreenedGreenRealSpace(np.eye(3), 2)
    with pytest.raises(ValueError, match="kappa"):
        ScreenedGreenRealSpace([[np.inf, 0], [0, 1]], 2)
    R = ScreenedGreenRealSpace(np.eye(2), 2)
    with pytest.raises(ValueError, match="r must have shape"):
        R.compute(np.ones((2, 3)))
    with pytest.raises(ValueError, match="r: .*r = 0"):
        R.compute(np.zeros((1, 2)))
    with pytest.raises(RuntimeError, match="compute"):
        _ = ScreenedGreenRealSpace(np.eye(2), 2).potential


# --------------------------------------------------------------------------------------
# the grain-scale length in the correlations (gradient term)
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "dim,name",
    [(2, "isotropic"), (2, "general"), pytest.param(3, "isotropic", marks=pytest.mark.slow)],
)
def test_gradient_action_scales_correlator_and_keeps_response(dim, name):
    """Derived from the action: the constrained covariance with M (1 + ell^2 q^2) is C_0/(1 +
    ell^2 q^2) exactly, and the mean response (Lagrange-multiplier route) is unchanged."""
    m = vt.moduli(name, dim)
    vals = {
        sym: sp.Rational(3 + i, 7)
        if sym.name in ("lam", "mu") or sym.name[1] == sym.name[2]
        else sp.Rational(1, 9 + i)
        for i, sym in enumerate(m.symbols)
    }
    W = m.compliance.subs(vals)  # exact rational moduli: the identity is for any W
    q = vt.potentials.q_symbols(dim)
    ell = sp.Symbol("ell", positive=True)
    s = 1 + ell**2 * sum(v**2 for v in q)
    Cl = S.gradient_action_correlator(W, dim, ell)
    C0 = vt.correlators.projector_route(W, dim, simplify=False)
    subs = {**{v: sp.Rational(2 + i, 5) for i, v in enumerate(q)}, ell: sp.Rational(3, 4)}
    assert (Cl - C0 / s).subs(subs).applyfunc(sp.nsimplify) == sp.zeros(m.n, m.n)
    G0 = vt.greens.green_projector(W, dim, simplify=False)
    Gl = vt.greens.green_projector(W / s, dim, simplify=False)
    assert (Gl - G0).subs(subs).applyfunc(sp.nsimplify) == sp.zeros(m.n, dim)


@pytest.mark.parametrize("dim", [2, 3])
def test_gradient_correlator_numeric(dim, rng):
    m = vt.moduli("isotropic", dim)
    v = {"lam": 0.6, "mu": 0.9}
    q = rng.normal(size=(5, dim))
    C = S.gradient_correlator(m, form="projector")
    C0 = vt.correlator(m, form="projector")(q, **v)
    assert np.array_equal(C(q, 0.0, **v), C0)  # ell = 0: today's correlator
    Cl = C(q, 0.3, **v)
    T = divergence_operator(q)
    assert np.abs(np.einsum("...ja,...ab->...jb", T, Cl)).max() < 1e-12 * np.abs(Cl).max()  # Gauss
    # the envelope: at fixed direction, C (1 + ell^2 q^2) does not depend on |q|
    assert np.allclose(
        C(3 * q, 0.3, **v) * (1 + 0.09 * 9 * (q * q).sum(-1))[:, None, None],
        Cl * (1 + 0.09 * (q * q).sum(-1))[:, None, None],
        rtol=1e-12,
    )
    for bad in (-0.1, np.nan, [0.1, 0.2], 1j):
        with pytest.raises(ValueError, match="ell"):
            C(q, bad, **v)


def test_a_repeated_eigenvalue_gets_a_whole_eigenspace(rng):
    """A rank-one non-symmetric kappa: A(u)^-1 kappa has 0 twice (a whole 2D eigenspace).
    Whatever basis LAPACK returns, the rebuilt one spans it: M V = V diag(mu) and V is well
    conditioned, in every direction sampled."""
    u, v = rng.normal(size=3), rng.normal(size=3)
    kap = dyad_at_angle(u, v, 0.7)
    dirs = rng.normal(size=(50, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    for n in dirs:
        M = (np.eye(3) - 0.5 * np.outer(n, n)) @ kap
        mu = np.linalg.eigvals(M)
        V = _semisimple_eigenvectors(M, mu)
        assert V is not None and np.linalg.cond(V) < 1e3
        assert np.allclose(M @ V, V * mu[None, :], atol=1e-9 * np.abs(M).max())
