"""The compiled reference loop of ``benchmarks/bench_floor.py`` computes what vctg computes:
its pair forces are ``SoftSpheres.forces`` to rounding (in fact bit for bit) on a 2D and a 3D
state, and a few FIRE iterations of it follow ``fire``'s trajectory from the same state.
Skipped without numba (it is not a dependency; the ``bench`` extra brings it)."""

from pathlib import Path

import numpy as np
import pytest
from conftest import load_script

pytest.importorskip("numba")

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_floor.py"


@pytest.fixture(scope="module")
def floor():
    return load_script(BENCH, "_bench_floor")


def _state(floor, dim, n=256, warmup=150):
    """A state past the random-overlap blow-up: many contacts, pairs across the boundary."""
    radii, model, x, _, _ = floor._start(dim, n, seed=3, warmup=warmup)
    return radii, model, x


@pytest.mark.parametrize("dim", [2, 3])
def test_reference_forces_are_vctgs(floor, dim):
    radii, model, x = _state(floor, dim)
    pairs = floor.verlet_pairs(model)
    assert np.any(pairs[2] != 0.0), "the state should have pairs across the periodic boundary"
    ref = model.forces(x)
    F = floor.reference_forces(x, radii, pairs)
    assert np.abs(F - ref).max() <= 1e-12 * np.abs(ref).max()
    # a perturbed state: not the one the list was built at, still within half the skin
    y = x + np.random.default_rng(1).uniform(-1, 1, x.shape) * 0.1 * model.nl.skin
    ref = model.forces(y)
    assert model.nl.max_displacement(y) < 0.5 * model.nl.skin
    F = floor.reference_forces(y, radii, floor.verlet_pairs(model))
    assert np.abs(F - ref).max() <= 1e-12 * np.abs(ref).max()


def test_reference_forces_see_the_pair_list(floor):
    """The comparison above can fail: without one contact the forces differ."""
    radii, model, x = _state(floor, 2)
    i, j, shift = floor.verlet_pairs(model)
    dr = x[i] - x[j] + shift
    contact = int(np.flatnonzero(np.sqrt((dr * dr).sum(axis=1)) < 0.99 * model.nl.a_ij)[0])
    keep = np.arange(i.size) != contact
    F = floor.reference_forces(x, radii, (i[keep], j[keep], shift[keep]))
    assert np.abs(F - model.forces(x)).max() > 1e-6 * np.abs(F).max()


@pytest.mark.parametrize("dim", [2, 3])
def test_reference_fire_follows_vctgs_trajectory(floor, dim):
    radii, model, x = _state(floor, dim)
    a_min = float(radii.min())
    moved = None
    for steps in (1, 10, 60):
        xv = floor._timed_fire(model, x, steps)[2].x
        xn = floor.reference_fire(model, x, steps)
        assert np.abs(xv - xn).max() <= 1e-10 * a_min, steps
        moved = np.abs(xv - x).max()
    assert moved > 1e-3 * a_min  # the trajectories went somewhere


def test_fire_constants_are_fires_defaults(floor):
    radii = np.array([0.01, 0.014])
    c = floor.fire_constants(radii)
    tau = 2 * 0.01  # 2 a_min sqrt(m / eps), eps = m = 1
    assert c["dt0"] == pytest.approx(0.05 * tau)
    assert c["dt_max"] == pytest.approx(10 * c["dt0"])
    assert c["max_step"] == pytest.approx(0.005)
    assert (c["n_delay"], c["alpha0"], c["f_alpha"]) == (5, 0.1, 0.99)
