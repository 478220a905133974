"""The transverse projection of the Whittle likelihood uses the tensor (Frobenius) metric."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vctg_theory.fit import transverse_basis
from vctg_theory.fit.spec import voigt_rotation
from vctg_theory.stable import divergence_operator
from vctg_theory.voigt import R_weights, stress_to_voigt, voigt_to_stress


def _rotation(dim, rng):
    if dim == 2:
        t = rng.uniform(-np.pi, np.pi)
        return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()


@pytest.mark.parametrize("dim", [2, 3])
def test_projection_is_frobenius_orthogonal_and_rotation_invariant(dim):
    rng = np.random.default_rng(dim)
    q = rng.normal(size=(40, dim))
    E = transverse_basis(q)
    n, k = E.shape[1], E.shape[2]
    assert k == n - dim
    w = R_weights(dim)
    s = rng.normal(size=(40, n))  # generic, not transverse
    c = np.einsum("qak,qa->qk", E, s)
    # the residual s - P s is Frobenius-orthogonal to every transverse stress
    T = divergence_operator(q)
    _, _, Vh = np.linalg.svd(T)
    V = np.swapaxes(Vh[:, dim:, :], -1, -2)  # a (non-orthonormal in W) transverse basis
    G = np.einsum("qak,a,qal->qkl", E / w[:, None], w, E / w[:, None])
    assert np.allclose(G, np.eye(k))  # E W^-1 is W-orthonormal ...
    Ps = np.einsum("qak,qk->qa", E / w[:, None], c)  # ... and spans the transverse subspace
    assert np.allclose(np.einsum("qia,qa->qi", T, Ps), 0, atol=1e-12)
    assert np.allclose(np.einsum("qak,qa,a->qk", V, s - Ps, w), 0, atol=1e-12)
    # a rigid rotation of q and s changes the coordinates by an orthogonal matrix per q
    Q = _rotation(dim, rng)
    Rv = voigt_rotation(Q)
    c2 = np.einsum("qak,qa->qk", transverse_basis(q @ Q.T), s @ Rv.T)
    assert np.allclose(np.linalg.norm(c2, axis=1), np.linalg.norm(c, axis=1), rtol=1e-12)
    # on a transverse stress the coordinates carry its full tensor norm s_ij s_ij
    t = Ps[0]
    assert np.isclose(np.sum(c[0] ** 2), np.sum(voigt_to_stress(t) ** 2))
    assert np.allclose(stress_to_voigt(voigt_to_stress(t)), t)
