"""The linear-order disorder expansion of a crystal against fully minimised near-crystals:
for the same disorder draw, the predicted stress field equals the jammed packing's to
O(delta), and its correlation has the rank the site types allow."""

import numpy as np
import pytest

from vctg_sim.mechanics.disorder_expansion import crystal_stress_field, linear_disorder_response
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing.crystal import crystal_start, jam_crystal
from vctg_theory.fit.spec import transverse_basis

CASES = [("square_binary", 6, 0.96), ("triangular", (6, 3), 0.95), ("fcc", 3, 0.78)]


@pytest.mark.parametrize("lattice, cells, phi", CASES)
def test_crystal_stress_field_is_the_packings(lattice, cells, phi):
    p = jam_crystal(lattice, cells, phi, delta=0.03, seed=2)
    sc = StressCorrelation(4 * np.pi, p.dim, box=p.space)
    direct = sc.field(p)
    via = sc.field(crystal_stress_field(p.positions, p.radii, p.space))
    assert np.abs(via - direct).max() <= 1e-12 * np.abs(direct).max()


@pytest.mark.parametrize("lattice, cells, phi", CASES)
def test_linear_field_matches_minimised_packing(lattice, cells, phi):
    """Two independent routes: FIRE on the disordered crystal, and one Hessian solve per
    site type on the perfect one; they agree to the size of the next order."""
    lin = linear_disorder_response(lattice, cells, phi, q_max=4 * np.pi)
    perfect = crystal_start(lattice, cells, phi)
    rel = {}
    for delta in (1e-5, 1e-3):
        p = jam_crystal(lattice, cells, phi, delta=delta, seed=5)
        # the draw u of this packing (the uniform rescale to phi changes only q = 0)
        u = (p.radii / perfect.radii - 1.0) / delta
        sc = StressCorrelation(4 * np.pi, p.dim, box=p.space)
        assert np.allclose(sc.q, lin.q)
        measured, predicted = sc.field(p), lin.field(u, delta)
        rel[delta] = np.linalg.norm(measured - predicted) / np.linalg.norm(predicted)
    assert rel[1e-5] < 1e-4, rel
    # the remainder is the next order: it grows as delta (x 100 here), not as rounding
    assert 30 < rel[1e-3] / rel[1e-5] < 300, rel
    assert lin.solve_residual < 1e-8


def test_fcc_linear_correlation_is_rank_one_on_the_transverse_subspace():
    """One site type (the conventional cell's four sites are lattice translates): the
    transverse covariance has rank 1 of 3 at every q, where a Gaussian stress field of the
    stress-only theory has rank 3."""
    lin = linear_disorder_response("fcc", 3, 0.78, q_max=4 * np.pi)
    E = transverse_basis(lin.q)
    M = np.einsum("qak,qab,qbl->qkl", E, lin.correlation(), E)
    lam = np.linalg.eigvalsh(0.5 * (M + np.conj(np.swapaxes(M, -1, -2))))
    assert np.all(lam[:, -2] <= 1e-10 * lam[:, -1])
    assert np.all(lam[:, -1] > 0)
