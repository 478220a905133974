"""Where theory kernels could fail: q -> 0, grain-scale q, nu -> 1/2, near loss of
positive definiteness, and the degenerate gauges.  Each failure is detected and reported
(NaN or a clear ValueError), never a silent finite number."""

import mpmath as mp
import numpy as np
import pytest

from vctg_theory import correlator, green, moduli

ISO2, ISO3 = moduli("isotropic", 2), moduli("isotropic", 3)


def _mp_projector(q, W, dps=50):
    """Reference: C = W - W T^T (T W T^T)^-1 T W in mpmath."""
    mp.mp.dps = dps
    dim = len(q)
    pairs = (
        ((0, 0), (1, 1), (0, 1)) if dim == 2 else ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
    )
    T = mp.zeros(dim, len(pairs))
    for a, (i, j) in enumerate(pairs):
        T[j, a] += mp.mpf(q[i])
        if i != j:
            T[i, a] += mp.mpf(q[j])
    Wm = mp.matrix(W.tolist())
    V = Wm * T.T
    return np.array((Wm - V * mp.inverse(T * V) * V.T).tolist(), dtype=float)


@pytest.mark.parametrize("m,vals", [(ISO2, dict(lam=1.0, mu=1.0)), (ISO3, dict(lam=1.0, mu=1.0))])
def test_pinch_point_is_nan_not_finite(m, vals):
    q = np.zeros((4, m.dim))
    q[1, 0] = 1.0
    C = correlator(m)(q, **vals)
    G = green(m)(q, **vals)
    assert np.all(np.isnan(C[[0, 2, 3]])) and np.all(np.isnan(G[[0, 2, 3]]))
    assert np.all(np.isfinite(C[1])) and np.all(np.isfinite(G[1]))


@pytest.mark.parametrize(
    "m,vals",
    [
        (ISO2, dict(lam=2.0, mu=1.0)),
        (ISO3, dict(lam=2.0, mu=1.0)),
        pytest.param(moduli("cubic", 3), dict(L11=3.0, L12=1.0, L44=1.2), marks=pytest.mark.slow),
    ],
)
def test_scale_invariance_from_tiny_to_grain_scale_q(m, vals):
    """C depends on the direction only and G ~ 1/|q|: exact over 24 decades of |q|."""
    rng = np.random.default_rng(1)
    qhat = rng.normal(size=(20, m.dim))
    qhat /= np.linalg.norm(qhat, axis=1, keepdims=True)
    C1, G1 = correlator(m)(qhat, **vals), green(m)(qhat, **vals)
    for s in (1e-12, 1e-6, 2 * np.pi * 64, 1e12):
        np.testing.assert_allclose(
            correlator(m)(s * qhat, **vals), C1, rtol=1e-12, atol=1e-14 * np.abs(C1).max()
        )
        np.testing.assert_allclose(
            s * green(m)(s * qhat, **vals), G1, rtol=1e-12, atol=1e-14 * np.abs(G1).max()
        )


@pytest.mark.parametrize("ratio", [1e3, 1e6, 1e9])
def test_nu_to_half_3d_kernel_matches_high_precision(ratio):
    """lambda/mu -> infinity (nu -> 1/2): W is ill-conditioned, the kernel stays accurate."""
    vals = dict(lam=ratio, mu=1.0)
    W = ISO3.effective_compliance(**vals)
    rng = np.random.default_rng(2)
    q = rng.normal(size=(10, 3))
    C = correlator(ISO3)(q, **vals)
    Cp = correlator(ISO3, form="projector")(q, **vals)
    for k in range(len(q)):
        ref = _mp_projector(q[k], W)
        scale = np.abs(ref).max()
        assert np.abs(C[k] - ref).max() <= 1e-12 * scale
        # the structured projector would lose ~cond(W)^2 eps; the call hands over to the
        # stable route (~cond(W) eps) and says so
        assert np.abs(Cp[k] - ref).max() <= max(1e-12, 1e-14 * ratio) * scale


def test_nu_to_half_general_class_switches_method_and_reports():
    """A 21-parameter class near incompressibility: the projector kernel switches to the
    stable route, the estimated error is reported, and a warning fires when it is large."""
    from vctg_theory.kernels import AccuracyWarning
    from vctg_theory.voigt import R_weights

    gen = moduli("general", 3)
    rng = np.random.default_rng(4)
    q = rng.normal(size=(6, 3))
    for ratio, expect_warning in ((1e3, False), (1e9, True)):
        W = ISO3.effective_compliance(lam=ratio, mu=1.0) + 0.01 * np.eye(6)
        vals = {
            f"L{a + 1}{b + 1}": W[a, b] * R_weights(3)[b] for a in range(6) for b in range(a, 6)
        }
        K = correlator(gen)
        if expect_warning:
            with pytest.warns(AccuracyWarning, match="estimated relative error"):
                C = K(q, **vals)
        else:
            C = K(q, **vals)
        assert K.last_method == "stable" and K.last_error_bound < 1e-5
        for k in range(len(q)):
            ref = _mp_projector(q[k], W)
            assert np.abs(C[k] - ref).max() <= 10 * K.last_error_bound * np.abs(ref).max()
    # well-conditioned moduli keep the fast generated kernel
    W = ISO3.effective_compliance(lam=2.0, mu=1.0)
    vals = {f"L{a + 1}{b + 1}": W[a, b] * R_weights(3)[b] for a in range(6) for b in range(a, 6)}
    K = correlator(gen)
    K(q, **vals)
    assert K.last_method == "projector" and K.last_error_bound < 1e-12


def test_nu_to_half_2d_depends_on_K_only():
    """2D: at lambda/mu = 1e8 the correlator is 4 K_2D times the vacuum one, K_2D -> mu."""
    lam, mu = 1e8, 1.0
    K = mu * (lam + mu) / (lam + 2 * mu)
    q = np.random.default_rng(3).normal(size=(50, 2))
    C = correlator(ISO2)(q, lam=lam, mu=mu)
    Cv = correlator(moduli("square", 2))(q, L11=1.0, L12=0.0, L33=1.0)  # Lambda^-1 = 1
    np.testing.assert_allclose(C, 4 * K * Cv, rtol=1e-12, atol=1e-15)


def test_near_loss_of_positive_definiteness():
    """Valid but nearly singular moduli work; crossing the boundary is a clear error."""
    # 2D isotropic: the action is positive definite iff mu > 0 and lam + mu > 0
    for eps in (1e-3, 1e-6):
        C = correlator(ISO2)(np.array([[0.3, 0.7]]), lam=-1.0 + eps, mu=1.0)
        K = 1.0 * eps / (1.0 + eps)
        np.testing.assert_allclose(
            np.trace(C[0][:2, :2]) / 1.0, 4 * K * (0.3**4 + 0.7**4) / 0.58**2, rtol=1e-9
        )
    for bad in (
        dict(lam=-1.0, mu=1.0),
        dict(lam=-2.0, mu=1.0),
        dict(lam=1.0, mu=0.0),
        dict(lam=1.0, mu=-1.0),
    ):
        with pytest.raises(ValueError, match="positive definite|singular"):
            correlator(ISO2)(np.array([[1.0, 0.0]]), **bad)


def test_on_coordinate_planes_kernel_exact_numeric_gauge_fails():
    """On a coordinate plane the Morera B(q) is singular; the kernel is still exact."""
    import sympy as sp

    from vctg_theory.potentials import potential_map, q_symbols

    m, vals = moduli("cubic", 3), dict(L11=3.0, L12=1.0, L44=1.2)
    W = m.effective_compliance(**vals)
    q = np.array([0.6, 0.8, 0.0])
    ref = _mp_projector(q, W)
    C = correlator(m)(q[None], **vals)[0]
    assert np.abs(C - ref).max() <= 1e-14 * np.abs(ref).max()
    A = np.array(sp.lambdify([q_symbols(3)], potential_map(3, "morera"))(tuple(q)), dtype=float)
    B = A.T @ np.linalg.inv(W) @ A
    assert np.linalg.matrix_rank(A) == 2  # the gauge-fixed map loses rank ...
    assert np.linalg.cond(B) > 1e15  # ... and B(q) cannot be inverted


@pytest.mark.parametrize("bad_q", [np.ones(3), np.ones((4, 3)), np.ones((2, 2, 1))])
def test_wrong_q_shape_is_a_clear_error(bad_q):
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2\)"):
        correlator(ISO2)(bad_q, lam=1.0, mu=1.0)


@pytest.mark.parametrize("ratio", [1e4, 1e8])
def test_nu_to_half_green_general_class_matches_isotropic_closed_form(ratio):
    """Two independent routes near incompressibility: the 21-parameter Green's function
    (handed over to the stable M-route) equals the isotropic closed form."""
    from vctg_theory.voigt import R_weights

    W = ISO3.effective_compliance(lam=ratio, mu=1.0)
    vals = {f"L{a + 1}{b + 1}": W[a, b] * R_weights(3)[b] for a in range(6) for b in range(a, 6)}
    q = np.random.default_rng(6).normal(size=(20, 3))
    Gg = green(moduli("general", 3))
    G = Gg(q, **vals)
    ref = green(ISO3)(q, lam=ratio, mu=1.0)
    assert Gg.last_method == "stable"
    assert np.abs(G - ref).max() <= max(1e-13, 100 * Gg.last_error_bound) * np.abs(ref).max()
    # Gauss's law survives: -i q_i G_ijk = delta_jk
    row_x = -1j * (q[:, :1] * G[:, 0] + q[:, 1:2] * G[:, 3] + q[:, 2:] * G[:, 4])  # j = x
    np.testing.assert_allclose(row_x, np.broadcast_to([1.0, 0.0, 0.0], (20, 3)), atol=1e-9)
