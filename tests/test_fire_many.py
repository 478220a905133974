"""The batched FIRE loop and the contact subset change no bit of a packing."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from vctg_sim.packing.batched_fire import BatchForces, fire_many
from vctg_sim.packing.compiled_fire import BACKEND_ENV
from vctg_sim.packing.jammed import bidisperse_radii, jam, jam_many
from vctg_sim.packing.minimizers import fire
from vctg_sim.packing.pair_potential import SoftSpheres


@pytest.fixture(autouse=True)
def _reference_fire(monkeypatch):
    # the batched loop reproduces the numpy reference FIRE bit for bit (the compiled path
    # sums three reductions in another order)
    monkeypatch.setenv(BACKEND_ENV, "numpy")


@pytest.mark.parametrize(
    "dim,n,phi,seeds", [(2, 128, 0.88, [0, 1, 2]), (3, 128, 0.70, [3, 4]), (2, 64, 0.80, [0, 1, 5])]
)
def test_jam_many_equals_one_at_a_time(dim, n, phi, seeds):
    # a loop that steps every packing with its own FIRE state must give the packings of
    # separate runs bit for bit (positions, compensated low parts, iteration counts)
    single = [jam(dim, n, phi=phi, seed=s, ftol=1e-12) for s in seeds]
    batch = jam_many(dim, n, phi=phi, seeds=seeds, ftol=1e-12)
    for p, q in zip(single, batch):
        assert p.converged and q.converged
        assert np.array_equal(p.positions, q.positions)
        assert (p.positions_lo is None) == (q.positions_lo is None)
        if p.positions_lo is not None:
            assert np.array_equal(p.positions_lo, q.positions_lo)
        assert (p.n_iter, p.reason, p.energy) == (q.n_iter, q.reason, q.energy)
        assert np.array_equal(p.contacts, q.contacts)


def test_fire_many_stops_each_packing_on_its_own():
    # packings that stop at different iterations (one hits max_iter) are each reported as
    # their single run reports them
    radii = bidisperse_radii(2, 96, 0.86)
    x0s = [np.random.default_rng(s).random((96, 2)) for s in range(3)]
    single = [fire(SoftSpheres(radii), x, ftol=1e-11, max_iter=900) for x in x0s]
    batch = fire_many([SoftSpheres(radii) for _ in x0s], x0s, ftol=1e-11, max_iter=900)
    assert len({r.n_iter for r in single}) > 1 or any(r.reason == "max_iter" for r in single)
    for a, b in zip(single, batch):
        assert (a.reason, a.n_iter, a.n_force_evals) == (b.reason, b.n_iter, b.n_force_evals)
        assert np.array_equal(a.x, b.x) and a.residual == b.residual


def test_fire_many_defaults_are_fire_defaults():
    f, g = inspect.signature(fire).parameters, inspect.signature(fire_many).parameters
    for name, par in g.items():
        if name in f and par.default is not inspect.Parameter.empty:
            assert f[name].default == par.default, name


def test_batch_forces_equal_single_forces_and_reference():
    rng = np.random.default_rng(7)
    models, xs = [], []
    for n in (50, 80):
        radii = bidisperse_radii(3, n, 0.75)
        models.append(SoftSpheres(radii))
        xs.append(rng.random((n, 3)) + rng.integers(-2, 3, size=(n, 3)))  # unwrapped
    X = np.concatenate(xs)
    F = BatchForces(models).forces(X)
    o = [0, 50, 130]
    for p, (radii_model, x) in enumerate(zip(models, xs)):
        ref = SoftSpheres(radii_model.radii, contact_skin=0.0).forces(x)
        assert np.array_equal(F[o[p] : o[p + 1]], ref)


def test_contact_subset_changes_no_bit_of_the_forces():
    # the subset drops only pairs that cannot touch; their force is exactly zero
    rng = np.random.default_rng(11)
    radii = bidisperse_radii(2, 400, 0.9)
    x = rng.random((400, 2))
    full, sub = SoftSpheres(radii, contact_skin=0.0), SoftSpheres(radii)
    for _ in range(30):
        f1, f2 = full.forces(x), sub.forces(x)
        assert np.array_equal(f1, f2)
        assert sub.pairs[0].size < sub.nl.i.size  # a strict subset of its Verlet list
        x = x + rng.normal(scale=1e-2 * radii.min(), size=x.shape)
    assert sub.n_subset_builds > 1


def test_pair_set_gather_and_scatter_are_the_pairwise_loops():
    # G x = x[I] - x[J] and S f = sum_p +-f_p in pair order: the sparse forms must be the
    # plain gathers and the plain accumulation bit for bit
    from vctg_sim.packing.pair_potential import flat_separations

    rng = np.random.default_rng(4)
    for dim, n, phi in ((2, 300, 0.9), (3, 200, 0.7)):
        radii = bidisperse_radii(dim, n, phi)
        model = SoftSpheres(radii)
        x = rng.random((n, dim)) + rng.integers(-1, 2, size=(n, dim))  # unwrapped
        lo = rng.normal(scale=1e-17, size=x.shape)
        ps = model.pair_set(x)
        xf, lf = x.reshape(-1), lo.reshape(-1)
        ref = (xf[ps.I] - xf[ps.J]) + (lf[ps.I] - lf[ps.J])
        a, b = xf[ps.bI], xf[ps.bJ]
        d = a - b
        bb = d - a
        e = (a - (d - bb)) - (b + bb)  # TwoSum error of the boundary pairs
        ref[ps.bpos] = ((d + ps.bshift) + e) + (lf[ps.bI] - lf[ps.bJ])
        dr, r = flat_separations(ps, x, lo)
        assert ps.bpos.size > 0 and np.array_equal(dr.reshape(-1), ref)
        f = rng.normal(size=dr.size)
        acc = np.zeros(n * dim)
        for p in range(f.size):  # pair by pair, as the incidence matrix reads
            acc[ps.I[p]] += f[p]
            acc[ps.J[p]] -= f[p]
        assert np.array_equal(ps.S @ f, acc)


def test_pair_subset_is_the_pair_set_of_the_kept_pairs():
    # PairSet.subset selects a contact subset's arrays from the Verlet list's; they must be
    # the arrays PairSet builds from the kept pairs, array for array
    from vctg_sim.packing.pair_potential import PairSet

    rng = np.random.default_rng(5)
    for dim, n, phi in ((2, 300, 0.9), (3, 200, 0.7)):
        model = SoftSpheres(bidisperse_radii(dim, n, phi))
        x = rng.random((n, dim)) + rng.integers(-1, 2, size=(n, dim))
        model.pair_set(x)
        nl = model.nl
        full = PairSet(nl.i, nl.j, nl.shift, nl.a_ij, n, model.eps)
        for keep in (
            np.flatnonzero(rng.random(full.i.size) < 0.7),
            np.arange(full.i.size),
            np.zeros(0, dtype=np.int64),
        ):
            sub = full.subset(keep)
            ref = PairSet(nl.i[keep], nl.j[keep], nl.shift[keep], nl.a_ij[keep], n, model.eps)
            for name in (
                "i",
                "j",
                "a",
                "I",
                "J",
                "inv_a",
                "zeros",
                "eps_inv_a",
                "eps_inv_a2",
                "bpos",
                "bshift",
                "bI",
                "bJ",
                "bIJ",
            ):
                assert np.array_equal(getattr(sub, name), getattr(ref, name)), name
            for name in ("G", "S"):
                A, B = getattr(sub, name), getattr(ref, name)
                assert A.shape == B.shape
                assert all(
                    np.array_equal(getattr(A, f), getattr(B, f))
                    for f in ("indptr", "indices", "data")
                ), name
            assert sub.r_finite >= ref.r_finite
        assert full.bpos.size > 0


def test_forces_reject_positions_of_the_wrong_shape():
    model = SoftSpheres(bidisperse_radii(2, 16, 0.5))
    with pytest.raises(ValueError, match="positions must have shape"):
        model.forces(np.zeros((15, 2)))
    with pytest.raises(ValueError, match="lo"):
        model.forces(np.random.default_rng(0).random((16, 2)), np.zeros((16, 3)))


def test_bad_batch_inputs():
    radii = bidisperse_radii(2, 16, 0.5)
    with pytest.raises(ValueError, match="x0s"):
        fire_many([SoftSpheres(radii)], [np.zeros((15, 2))])
    with pytest.raises(ValueError, match="seeds"):
        jam_many(2, 16, phi=0.5, seeds=[])
    with pytest.raises(ValueError, match="contact_skin"):
        SoftSpheres(radii, contact_skin=-1.0)
