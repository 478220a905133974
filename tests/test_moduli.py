"""Symmetry classes of Lambda^-1: registry, parameters, positivity, rotation, errors."""

import numpy as np
import pytest
import sympy as sp
from conftest import ALL_CLASSES, random_values

import vctg_theory as vt
from vctg_theory.voigt import R_weights

N_PARAMS = {
    (2, "isotropic"): 2,
    (2, "square"): 3,
    (2, "rectangular"): 4,
    (2, "general"): 6,
    (2, "general_nonsymmetric"): 9,
    (3, "isotropic"): 2,
    (3, "cubic"): 3,
    (3, "hexagonal"): 5,
    (3, "tetragonal"): 6,
    (3, "orthorhombic"): 9,
    (3, "monoclinic"): 13,
    (3, "general"): 21,
    (3, "general_nonsymmetric"): 36,
}


@pytest.mark.parametrize("dim,name", ALL_CLASSES)
def test_parameter_counts_and_shapes(dim, name):
    m = vt.moduli(name, dim)
    n = dim * (dim + 1) // 2
    assert len(m.params) == N_PARAMS[(dim, name)]
    assert m.matrix.shape == (n, n)
    assert set(m.matrix.free_symbols) <= set(m.symbols)
    assert len(set(m.matrix.free_symbols)) == len(m.params)  # every parameter is used
    # entries are linear in the parameters
    for e in m.matrix:
        assert sp.Poly(e, *m.symbols).total_degree() <= 1


@pytest.mark.parametrize("dim,name", ALL_CLASSES)
def test_major_symmetry_and_compliance(dim, name, rng):
    m = vt.moduli(name, dim)
    assert m.major_symmetric == (name != "general_nonsymmetric")
    v = random_values(m, rng)
    W = m.effective_compliance(**v)
    assert np.allclose(W, W.T)
    assert np.linalg.eigvalsh(W).min() > 0
    L = m.numeric(**v)
    RL = np.diag(R_weights(dim)) @ np.linalg.inv(L)
    assert np.allclose(np.linalg.inv(W), 0.5 * (RL + RL.T))
    if m.major_symmetric:  # W = L R^-1 exactly, symbolic and numeric
        assert np.allclose(W, L / R_weights(dim)[None, :])
        Wsym = np.array(m.compliance.subs({s: v[s.name] for s in m.symbols}), dtype=float)
        assert np.allclose(Wsym, W)
    else:
        with pytest.raises(ValueError, match="major symmetry"):
            _ = m.compliance


def test_isotropic_matrix_is_papers():
    for dim in (2, 3):
        m = vt.moduli("isotropic", dim)
        lam, mu = m.symbols
        n = m.n
        for a in range(n):
            for b in range(n):
                want = (
                    (lam + 2 * mu if a == b else lam)
                    if (a < dim and b < dim)
                    else (2 * mu if a == b else 0)
                )
                assert sp.expand(m.matrix[a, b] - want) == 0


def test_aliases_and_names():
    assert vt.moduli("orthotropic", 2).name == "rectangular"
    assert vt.moduli("transversely_isotropic", 3).name == "hexagonal"
    assert vt.moduli("triclinic", 3).name == "general"
    assert "cubic" in vt.class_names(3) and "cubic" not in vt.class_names(2)


def test_errors():
    with pytest.raises(ValueError, match="unknown symmetry class"):
        vt.moduli("cubic", 2)
    with pytest.raises(ValueError, match="unknown symmetry class"):
        vt.moduli("nonsense", 3)
    with pytest.raises(ValueError, match="dim"):
        vt.moduli("isotropic", 4)
    m = vt.moduli("isotropic", 2)
    with pytest.raises(ValueError, match="missing"):
        m.numeric(lam=1.0)
    with pytest.raises(ValueError, match="unexpected"):
        m.numeric(lam=1.0, mu=1.0, nu=0.3)
    with pytest.raises(ValueError, match="unexpected"):
        m.effective_compliance(lam=1.0, shear=1.0)
    with pytest.raises(ValueError, match="finite"):
        m.numeric(lam=np.nan, mu=1.0)
    with pytest.raises(ValueError, match="positive definite"):
        m.effective_compliance(lam=1.0, mu=-0.5)
    with pytest.raises(ValueError, match="positive definite|singular"):
        vt.moduli("isotropic", 3).effective_compliance(lam=-1.0, mu=1.0)  # bulk 3lam+2mu < 0
    with pytest.raises(ValueError, match="positive definite|singular"):
        m.effective_compliance(lam=1.0, mu=0.0)
    with pytest.raises(ValueError, match="matrix must be"):
        vt.from_matrix(sp.eye(4), 2)


def test_rotated_isotropic_is_isotropic():
    m = vt.moduli("isotropic", 2)
    r = vt.moduli("isotropic", 2, rotation="t")
    assert r.params == ("lam", "mu", "t")
    assert (r.matrix - m.matrix).applyfunc(sp.simplify) == sp.zeros(3, 3)
    Q = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    r3 = vt.moduli("isotropic", 3, rotation=Q)
    v = dict(lam=1.3, mu=0.7)
    assert np.allclose(r3.numeric(**v), vt.moduli("isotropic", 3).numeric(**v), atol=1e-12)
    with pytest.raises(ValueError, match="orthogonal"):
        vt.moduli("cubic", 3, rotation=np.diag([1.0, 2.0, 1.0]))
    with pytest.raises(ValueError, match="2D"):
        vt.moduli("cubic", 3, rotation=0.3)


def test_rotated_cubic_is_not_cubic_but_keeps_invariants():
    m = vt.moduli("cubic", 3)
    Q = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0]
    r = m.rotated(Q)
    v = dict(L11=3.0, L12=0.5, L44=1.2)
    L, Lr = m.numeric(**v), r.numeric(**v)
    assert not np.allclose(L, Lr)
    # W = L R^-1 is the matrix of the rank-4 tensor on the space of symmetric tensors in an
    # orthonormal basis only after the sqrt(R) similarity; its spectrum is rotation invariant
    w = np.sqrt(R_weights(3))
    S, Sr = (w[:, None] * (L / R_weights(3)[None, :]) * w[None, :] for L in (L, Lr))
    assert np.allclose(np.linalg.eigvalsh(S), np.linalg.eigvalsh(Sr))


def test_from_matrix():
    a, b = sp.symbols("a b", real=True)
    m = vt.from_matrix(sp.Matrix([[a, b, 0], [b, a, 0], [0, 0, 2 * a]]), 2, name="mine")
    assert m.params == ("a", "b")
    assert m.major_symmetric
    assert np.allclose(m.numeric(a=2.0, b=0.5), [[2, 0.5, 0], [0.5, 2, 0], [0, 0, 4]])
