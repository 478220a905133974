"""Rotated symmetry classes (symmetry axes not along the box axes)."""

import numpy as np
import pytest

from vctg_theory import correlator, green, moduli
from vctg_theory.fit import ClassSpec
from vctg_theory.pointforce import PointForceModel, PointForceProtocol


def _voigt_rotation_2d(th):
    """Sigma'(Voigt) = K Sigma for sigma' = Q sigma Q^T (tensor components)."""
    c, s = np.cos(th), np.sin(th)
    return np.array(
        [[c * c, s * s, -2 * c * s], [s * s, c * c, 2 * c * s], [c * s, -c * s, c * c - s * s]]
    )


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
    np.testing.assert_allclose(
        m.numeric(lam=2.0, mu=1.0), moduli("isotropic", dim).numeric(lam=2.0, mu=1.0), atol=1e-12
    )


def test_non_orthogonal_rotation_is_rejected():
    with pytest.raises(ValueError, match="orthogonal"):
        moduli("cubic", 3, rotation=np.diag([1.0, 2.0, 1.0]))


@pytest.mark.parametrize("name,dim", [("hexagonal", 3), ("cubic", 3), ("rectangular", 2)])
def test_response_with_rotations_after_the_sums_equals_the_rotated_green_function(name, dim):
    """PointForceModel.response(green, rotation=(Q, Rv)) rotates the force and the sector sums
    instead of every G(q); it must equal the response of the lab-frame ClassSpec.green
    (Rv G(q Q) Q^T) at random rotated parameters, and a wrong rotation must not."""
    rng = np.random.default_rng(7)
    spec = ClassSpec(name, dim, rotated=True)
    p = spec.isotropic_start(1.0, 0.3)
    for k in spec.class_names:
        p[k] *= 1 + 0.2 * rng.uniform(-1, 1)
    p.update({a: float(rng.uniform(-1.2, 1.2)) for a in spec.angles})
    assert spec.feasible(p)
    model = PointForceModel(PointForceProtocol(), dim, 6 if dim == 3 else 16)
    lab = model.response(lambda q: spec.green(q, p))
    g, rotation = spec.green_in_frame(p)
    framed = model.response(g, 1.0, rotation)
    assert np.allclose(framed, lab, rtol=0, atol=1e-13 * np.abs(lab).max())
    wrong = model.response(g, 1.0, (rotation[0].T, rotation[1]))
    assert np.abs(wrong - lab).max() > 1e-3 * np.abs(lab).max()


def test_rotation_and_projection_inputs_are_checked():
    spec = ClassSpec("hexagonal", 3, rotated=True)
    model = PointForceModel(PointForceProtocol(), 3, 4)
    g, rotation = spec.green_in_frame({**spec.isotropic_start(1.0, 0.3), "alpha": 0.2, "beta": 0.3})
    with pytest.raises(ValueError, match="rotation must be"):
        model.response(g, 1.0, (np.eye(2), rotation[1]))
    with pytest.raises(ValueError, match="rotation must be"):
        model.response(g, 1.0, "not a pair")
    with pytest.raises(ValueError, match=r"L must be a finite \(6, 6\)"):
        spec.projections_rotated(np.eye(3))
    with pytest.raises(ValueError, match="positive integers"):
        spec.projections_rotated(np.eye(6), k=0)
    # an unrotated class: the plain projection, as a one-element list / a dict
    plain = ClassSpec("hexagonal", 3)
    L = spec.voigt_matrix({**spec.isotropic_start(1.0, 0.3), "alpha": 0.0, "beta": 0.0})
    assert plain.projections_rotated(L) == [plain.project(L)] and plain.project_rotated(
        L
    ) == plain.project(L)


def test_2d_projection_orientations_are_separated_mod_pi():
    # rectangular, rotated by 0.4: the best orientation reproduces Lambda^-1 (0.4, or 0.4 - pi/2
    # with L11 and L22 swapped -- the same tensor), and the three are at least 30 degrees apart
    # modulo pi (the old rule counted theta and theta + pi/2 as one and dropped it)
    spec = ClassSpec("rectangular", 2, rotated=True)
    p = spec.isotropic_start(1.0, 0.3)
    p["L22"] *= 2.0
    p["theta0"] = 0.4
    out = spec.projections_rotated(spec.voigt_matrix(p), k=3)
    th = [o["theta0"] for o in out]
    L = spec.voigt_matrix(p)
    assert np.allclose(spec.voigt_matrix(out[0]), L, rtol=0, atol=2e-2 * np.abs(L).max())
    assert min(abs(np.sin(t - 0.4)) for t in th) < np.sin(np.radians(2))
    for i in range(3):
        for j in range(i):
            assert np.cos(2 * (th[i] - th[j])) < np.cos(np.radians(60)) + 1e-12
