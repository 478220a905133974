"""Periodic space (minimum image, wrapping) and the vector helpers of the hot loops."""

from fractions import Fraction as Fr

import numpy as np
import pytest

from vctg_sim.packing.space import displacement, image_shift, minimum_image, wrap, wrap_compensated
from vctg_sim.packing.vecops import dot, rownorm2, two_sum_add


@pytest.mark.parametrize("box", [1.0, 0.37, np.array([1.0, 2.5, 0.7])])
def test_minimum_image_is_the_nearest_image(box):
    rng = np.random.default_rng(0)
    dr = rng.uniform(-3.0, 3.0, (500, 3)) * box
    m = minimum_image(dr, box)
    # each component in [-L/2, L/2] and differs from dr by an integer multiple of L
    assert np.all(np.abs(m) <= 0.5 * np.broadcast_to(box, m.shape) * (1 + 1e-15))
    k = (dr - m) / box
    assert np.allclose(k, np.round(k), rtol=0, atol=1e-12)
    # no other image is shorter (brute force over the 27 neighbouring images)
    shifts = np.stack(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij"), -1).reshape(-1, 3) * box
    best = np.min(np.linalg.norm(m[:, None, :] + shifts[None], axis=2), axis=1)
    assert np.allclose(np.linalg.norm(m, axis=1), best, rtol=1e-14, atol=0)
    assert np.array_equal(image_shift(dr, box), dr - m)


def test_displacement_antisymmetric_and_periodic():
    rng = np.random.default_rng(1)
    a, b = rng.random((50, 2)), rng.random((50, 2))
    d = displacement(a, b)
    assert np.allclose(displacement(b, a), -d, atol=1e-15)
    assert np.allclose(displacement(a + 3.0, b - 2.0), d, atol=1e-14)
    # one point against many (broadcast), as the response protocol uses it
    assert np.allclose(displacement(a, b[0]), minimum_image(a - b[0]), atol=0)


def test_wrap_into_half_open_box():
    x = np.array([[-1e-18, 1.0], [2.5, -3.25], [0.999999999999, -0.0]])
    w = wrap(x, 1.0)
    assert np.all((w >= 0) & (w < 1))
    assert np.allclose(np.mod(w - x + 0.5, 1.0) - 0.5, 0.0, atol=1e-15)
    wb = wrap(x, np.array([2.0, 0.5]))
    assert np.all((wb >= 0) & (wb < [2.0, 0.5]))


def test_compensated_positions():
    hi = np.full((4, 2), 0.7)
    lo = np.zeros((4, 2))
    plain = hi.copy()
    for _ in range(1000):
        two_sum_add(hi, lo, np.full((4, 2), 1e-17))
        plain += 1e-17
    assert np.all(plain == 0.7)  # float64 loses every step
    assert np.allclose((hi - 0.7) + lo, 1e-14, rtol=1e-12, atol=0)
    # wrapping compensated positions is exact
    x = np.array([[-0.3, 1.2], [0.5, -1e-18]])
    l0 = np.array([[1e-18, -2e-18], [3e-18, 0.0]])
    w, lw = wrap_compensated(x, l0, 1.0)
    assert np.all((w >= 0) & (w < 1))
    for idx in np.ndindex(x.shape):  # w + lw == x + l0 + integer, to ~1e-32
        d = Fr(w[idx]) + Fr(lw[idx]) - Fr(x[idx]) - Fr(l0[idx])
        assert abs(d - round(d)) < Fr(1, 10**30)
    # plain positions already inside the box stay plain (no low part is invented)
    inside = np.array([[0.1, 0.2]])
    w, lw = wrap_compensated(inside, None, 1.0)
    assert lw is None and np.array_equal(w, inside) and w is not inside


def test_vector_helpers_match_numpy():
    rng = np.random.default_rng(2)
    for dim in (2, 3):
        a, b = rng.normal(size=(37, dim)), rng.normal(size=(37, dim))
        assert dot(a, b) == pytest.approx(float(np.sum(a * b)), rel=1e-14)
        assert np.allclose(rownorm2(a), np.sum(a * a, axis=1), rtol=1e-15, atol=0)


def test_direct_c_kernels_give_the_public_routes_bits():
    # vecops calls numpy's einsum and scipy's CSR mat-vec C loops directly (no Python
    # dispatch); they must be the public routes bit for bit
    import scipy.sparse as sparse

    from vctg_sim.packing.vecops import csr_matvec

    rng = np.random.default_rng(5)
    for dim in (2, 3):
        a, b = rng.normal(size=(1001, dim)), rng.normal(size=(1001, dim))
        assert dot(a, b) == float(np.einsum("ij,ij->", a, b))
    A = sparse.random(300, 200, density=0.05, format="csr", random_state=3)
    x = rng.normal(size=200)
    assert np.array_equal(csr_matvec(A, x), A @ x)
    # the pair incidence, its transpose by scipy's C loop and by the numpy fallback
    from vctg_sim.packing.vecops import SignedIncidence, _transpose_by_sort

    I, J = rng.integers(0, 50, size=(2, 400))
    J[J == I] = (J[J == I] + 1) % 50
    G = SignedIncidence.pairs(I, J, 50, transpose=True)
    S = G.T
    ref = G.tosparse().T.tocsr()
    ref.sort_indices()
    for got in (
        S,
        SignedIncidence(*_transpose_by_sort(400, 50, G.indptr, G.indices, G.data), (50, 400)),
    ):
        assert np.array_equal(got.indptr, ref.indptr)
        assert np.array_equal(got.indices, ref.indices) and np.array_equal(got.data, ref.data)
    y = rng.normal(size=50)
    assert np.array_equal(G @ y, y[I] - y[J])
