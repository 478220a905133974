"""Rotated symmetry classes (symmetry axes not along the box axes)."""
import numpy as np
import pytest

from vctg_theory import correlator, green, moduli


def _voigt_rotation_2d(th):
    """Sigma'(Voigt) = K Sigma for sigma' = Q sigma Q^T (tensor components)."""
    c, s = np.cos(th), np.sin(th)
    return np.array([[c * c, s * s, -2 * c * s], [s * s, c * c, 2 * c * s], [c * s, -c * s, c * c - s * s]])


def test_symbolic_angle_rotation_equals_rotated_fields():
    """C of the class rotated by theta0 is the rotated C of the unrotated class:
    C'(q) = K C(Q^T q) K^T, and likewise G'(q) = K G(Q^T q) Q^T."""
    m = moduli("rectangular", 2, rotation="theta0")
    assert m.params[-1] == "theta0"
    vals = dict(L11=3.0, L12=1.0, L22=2.0, L33=1.0)
    th = 0.3
    Q = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    K = _voigt_rotation_2d(th)
    q = np.random.default_rng(0).normal(size=(16, 2))
    C = correlator(m)(q, theta0=th, **vals)
    C0 = correlator(moduli("rectangular", 2))(q @ Q, **vals)
    np.testing.assert_allclose(C, np.einsum("ab,nbc,dc->nad", K, C0, K), atol=1e-13)
    G = green(m)(q, theta0=th, **vals)
    G0 = green(moduli("rectangular", 2))(q @ Q, **vals)
    np.testing.assert_allclose(G, np.einsum("ab,nbk,lk->nal", K, G0, Q), atol=1e-13)


@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_rotating_isotropic_changes_nothing(dim):
    rng = np.random.default_rng(1)
    Q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    m = moduli("isotropic", dim, rotation=Q)
    np.testing.assert_allclose(m.numeric(lam=2.0, mu=1.0), moduli("isotropic", dim).numeric(lam=2.0, mu=1.0), atol=1e-12)


def test_non_orthogonal_rotation_is_rejected():
    with pytest.raises(ValueError, match="orthogonal"):
        moduli("cubic", 3, rotation=np.diag([1.0, 2.0, 1.0]))
