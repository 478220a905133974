"""The compiled FIRE path against the numpy reference: the same forces bit for bit, the same
iterations to rounding, a deterministic run, a pair set that never goes stale, and the
automatic fallback when numba is missing."""

from __future__ import annotations

import copy
import warnings
from fractions import Fraction

import numpy as np
import pytest

from vctg_sim.packing import compiled_fire, minimizers
from vctg_sim.packing.cell import simple_shear_cell
from vctg_sim.packing.jammed import bidisperse_radii
from vctg_sim.packing.minimizers import fire, force_residual
from vctg_sim.packing.pair_potential import SoftSpheres

needs_numba = pytest.mark.skipif(
    not compiled_fire.compiled_available(), reason="numba is not installed"
)


def _model_and_start(dim, n, phi, seed, box=1.0, contact_skin=None):
    radii = bidisperse_radii(dim, n, phi)
    rng = np.random.default_rng(seed)
    # unwrapped positions: image shifts of every size reach the kernels
    x = rng.random((n, dim)) + rng.integers(-2, 3, size=(n, dim))
    if not isinstance(box, float):
        x = x @ box.h.T
    return SoftSpheres(radii, box=box, contact_skin=contact_skin), x


@needs_numba
@pytest.mark.parametrize("dim,phi", [(2, 0.9), (3, 0.72)])
@pytest.mark.parametrize("contact_skin", [None, 0.0])
@pytest.mark.parametrize("sheared", [False, True])
def test_compiled_forces_are_the_reference_bits(dim, phi, contact_skin, sheared):
    box = simple_shear_cell(dim, 0.3) if sheared else 1.0
    model, x = _model_and_start(dim, 200, phi, 3, box, contact_skin)
    rng = np.random.default_rng(4)
    lo = 1e-17 * rng.standard_normal(x.shape)
    f_ext = 1e-3 * rng.standard_normal(x.shape)
    for lo_, fe in [(None, None), (lo, None), (None, f_ext), (lo, f_ext)]:
        F = model.forces(x, lo_)
        if fe is not None:
            F = F + fe
        ps = model.evaluated_pair_set
        assert ps.bpos.size > 0  # boundary pairs (the TwoSum branch) are among them
        G = compiled_fire.pair_forces(ps, x, lo_, fe)
        assert np.array_equal(F, G)


@needs_numba
@pytest.mark.parametrize("dim,phi", [(2, 0.9), (3, 0.72)])
@pytest.mark.parametrize("sheared", [False, True])
def test_compiled_evaluation_is_the_numpy_evaluation(dim, phi, sheared):
    # along one trajectory (Verlet rebuilds and contact-subset retakes on the way) a model
    # evaluating with the kernels takes the same pair sets and returns the same bits (n below
    # the cell list's minimum: both build their lists by the same all-pairs search)
    box = simple_shear_cell(dim, 0.3) if sheared else 1.0
    ref, x = _model_and_start(dim, 300, phi, 6, box)
    x = fire(copy.deepcopy(ref), x, max_iter=30, backend="numpy").x
    fast = copy.deepcopy(ref)
    rng = np.random.default_rng(7)
    lo = 1e-17 * rng.standard_normal(x.shape)
    builds, subsets = ref.nl.n_builds, ref.n_subset_builds
    with fast.compiled_evaluation():
        assert fast._compiled
        for step in range(40):
            x = x + 1e-2 * ref.radii.min() * rng.standard_normal(x.shape)
            lo_ = lo if step % 2 else None
            assert np.array_equal(fast.forces(x, lo_), ref.forces(x, lo_))
            a, b = fast.evaluated_pair_set, ref.evaluated_pair_set
            assert np.array_equal(a.i, b.i) and np.array_equal(a.j, b.j)
            assert fast.contact_stats(x, lo_) == ref.contact_stats(x, lo_)
            assert fast.energy(x, lo_) == ref.energy(x, lo_)
            for u, v in zip(fast.contacts(x, lo_), ref.contacts(x, lo_)):
                assert np.array_equal(u, v)
    assert fast.nl.n_builds == ref.nl.n_builds > builds
    assert fast.n_subset_builds == ref.n_subset_builds > subsets + 2
    assert not fast._compiled  # the model is left as it was


@needs_numba
def test_coincident_centres_get_no_force_in_both_paths():
    model, x = _model_and_start(2, 64, 0.85, 0)
    x[1] = x[0]
    F = model.forces(x)
    G = compiled_fire.pair_forces(model.evaluated_pair_set, x)
    assert np.all(np.isfinite(G)) and np.array_equal(F, G)


@needs_numba
@pytest.mark.parametrize("dim,phi", [(2, 0.88), (3, 0.69)])
def test_compiled_iterations_follow_the_reference(dim, phi):
    # one iteration is the reference's bits; longer runs differ only by the order of three
    # sums (F.v, |v|, |F|), i.e. by rounding that FIRE's mixing carries on
    model, x0 = _model_and_start(dim, 256, phi, 1)
    ref = {k: fire(copy.deepcopy(model), x0, max_iter=k, backend="numpy") for k in (1, 50, 200)}
    for k, r in ref.items():
        c = fire(copy.deepcopy(model), x0, max_iter=k, backend="compiled")
        assert c.backend == "compiled" and r.backend == "numpy"
        assert (c.n_iter, c.reason) == (r.n_iter, r.reason) == (k, "max_iter")
        drift = np.abs(c.x - r.x).max()
        if k == 1:
            assert drift == 0.0
        else:
            assert drift < 1e-11


@needs_numba
def test_compiled_compensated_steps_follow_the_reference():
    # the compensated (x + lo) steps and forces: FIRE carrying lo from its first iteration
    model, x0 = _model_and_start(2, 128, 0.9, 2)
    x1 = fire(copy.deepcopy(model), x0, ftol=1e-6, backend="numpy").x
    kw = dict(max_iter=40, compensate_below=np.inf, x0_lo=np.zeros_like(x1))
    r = fire(copy.deepcopy(model), x1, backend="numpy", **kw)
    c = fire(copy.deepcopy(model), x1, backend="compiled", **kw)
    assert r.x_lo is not None and c.x_lo is not None and np.any(c.x_lo != 0.0)
    assert np.abs((c.x - r.x) + (c.x_lo - r.x_lo)).max() < 1e-13


@needs_numba
@pytest.mark.parametrize("dim,n,phi", [(2, 256, 0.88), (3, 256, 0.69)])
def test_compiled_run_is_deterministic_and_reaches_a_true_minimum(dim, n, phi):
    model, x0 = _model_and_start(dim, n, phi, 5)
    a = fire(copy.deepcopy(model), x0, ftol=1e-12, backend="compiled")
    b = fire(copy.deepcopy(model), x0, ftol=1e-12, backend="compiled")
    assert a.converged and a.backend == "compiled"
    assert np.array_equal(a.x, b.x) and (a.n_iter, a.energy) == (b.n_iter, b.energy)
    # judged by the reference's own residual on a fresh model (a fresh Verlet list)
    fresh = SoftSpheres(model.radii)
    assert force_residual(fresh, a.x, None, a.x_lo) <= 1e-12 * 1.01
    r = fire(copy.deepcopy(model), x0, ftol=1e-12, backend="numpy")
    # both stop at a minimum of the same energy landscape, at a similar cost
    assert r.converged
    assert 0.5 < a.n_iter / r.n_iter < 2.0


@needs_numba
@pytest.mark.parametrize("dim,phi,sheared", [(2, 0.88, False), (3, 0.69, False), (2, 0.9, True)])
def test_compiled_pair_set_never_goes_stale(dim, phi, sheared, monkeypatch):
    # after every compiled segment the forces it left equal the forces of a fresh model
    # (a new Verlet list, no subset) at the same positions, to the rounding of another
    # summation order: no contact was missed however far the grains moved
    box = simple_shear_cell(dim, 0.2) if sheared else 1.0
    model, x0 = _model_and_start(dim, 128, phi, 7, box)
    fresh = SoftSpheres(model.radii, box=box, contact_skin=0.0)
    seen = {"segments": 0, "pending": 0, "worst": 0.0}
    segment = compiled_fire.fire_segment

    def checked(x, v, F, lo, f_ext, ps, st, n_max, budget, fn_stop, consts):
        stop = segment(x, v, F, lo, f_ext, ps, st, n_max, budget, fn_stop, consts)
        seen["segments"] += 1
        if stop == compiled_fire.STOP_PENDING:
            seen["pending"] += 1
        else:
            ref = fresh.forces(x, lo)
            scale = max(float(np.abs(ref).max()), 1e-300)
            seen["worst"] = max(seen["worst"], float(np.abs(F - ref).max()) / scale)
        return stop

    monkeypatch.setattr(minimizers, "fire_segment", checked)
    res = fire(model, x0, ftol=1e-10, max_iter=3000, backend="compiled")
    assert res.n_iter > 300 and seen["segments"] > 30 and seen["pending"] > 0
    assert seen["worst"] < 1e-12


def test_backend_resolution_and_fallback(monkeypatch):
    model = SoftSpheres(bidisperse_radii(2, 16, 0.8))
    monkeypatch.delenv(compiled_fire.BACKEND_ENV, raising=False)
    assert compiled_fire.resolve_backend("numpy", model) == "numpy"
    # without numba 'auto' is the reference, and asking for the compiled path says what to do
    monkeypatch.setattr(compiled_fire, "compiled_available", lambda: False)
    assert compiled_fire.resolve_backend("auto", model) == "numpy"
    with pytest.raises(ValueError, match="pip install numba"):
        compiled_fire.resolve_backend("compiled", model)
    x0 = np.random.default_rng(0).random((16, 2))
    assert fire(model, x0, max_iter=5).backend == "numpy"
    monkeypatch.setattr(compiled_fire, "compiled_available", lambda: True)
    assert compiled_fire.resolve_backend("auto", model) == "compiled"
    # a model that is not the SoftSpheres pair law stays on numpy
    assert compiled_fire.resolve_backend("auto", object()) == "numpy"
    with pytest.raises(ValueError, match="SoftSpheres"):
        compiled_fire.resolve_backend("compiled", object())
    monkeypatch.setenv(compiled_fire.BACKEND_ENV, "numpy")
    assert compiled_fire.resolve_backend("auto", model) == "numpy"
    monkeypatch.setenv(compiled_fire.BACKEND_ENV, "fortran")
    with pytest.raises(ValueError, match=compiled_fire.BACKEND_ENV):
        compiled_fire.resolve_backend("auto", model)
    with pytest.raises(ValueError, match="backend must be one of"):
        compiled_fire.resolve_backend("gpu", model)


@needs_numba
def test_a_numba_that_cannot_compile_the_kernels_leaves_numpy_in_charge(monkeypatch):
    def fails():
        raise RuntimeError("no kernels here")

    compiled_fire.compile_status.cache_clear()
    monkeypatch.setattr(compiled_fire, "warm_up", fails)
    monkeypatch.setattr(compiled_fire, "_warned_compile_failure", False)
    monkeypatch.delenv(compiled_fire.BACKEND_ENV, raising=False)
    try:
        with pytest.warns(RuntimeWarning, match="no kernels here.*numpy reference runs"):
            assert compiled_fire.compiled_available() is False
        # once: under -W error the first call raises and later calls answer
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert compiled_fire.compiled_available() is False
        model, x0 = _model_and_start(2, 64, 0.85, 0)
        assert fire(model, x0, max_iter=20).backend == "numpy"
        # numba is installed: asking for the compiled path says why it cannot run, not
        # to install numba
        with pytest.raises(ValueError, match="cannot run here: numba .*no kernels here"):
            fire(model, x0, max_iter=20, backend="compiled")
        monkeypatch.setenv(compiled_fire.BACKEND_ENV, "compiled")
        with pytest.raises(ValueError, match="BACKEND=compiled cannot run here"):
            compiled_fire.resolve_backend("auto", model)
    finally:
        monkeypatch.undo()
        compiled_fire.compile_status.cache_clear()
    assert compiled_fire.compiled_available() is True


def _assert_same_pairs_and_separations(found, ref):
    """The cell list's ``(i, j, dr)`` hold the reference search's pairs (as i < j, in any
    order) with the same separations bit for bit."""
    assert found is not None and found[0].size == ref[0].size > 0
    assert np.all(found[0] < found[1])
    mine = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(found[0], found[1]))}
    theirs = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(ref[0], ref[1]))}
    assert mine.keys() == theirs.keys()
    for key, k in theirs.items():
        assert np.array_equal(found[2][mine[key]], ref[2][k])


@needs_numba
@pytest.mark.parametrize("dim,n,phi", [(2, 1024, 0.88), (2, 500, 0.3), (3, 1000, 0.69)])
def test_cell_list_finds_the_pairs_of_the_tree_search(dim, n, phi):
    # the same pairs, the same separations bit for bit (another order), from unwrapped
    # positions; dense and dilute states
    from vctg_sim.packing.neighbors import find_pairs
    from vctg_sim.packing.space import wrap

    radii = bidisperse_radii(dim, n, phi)
    x = np.random.default_rng(11).random((n, dim)) * 3.0 - 1.0
    skin = 0.4 * radii.min()
    found = compiled_fire.cell_list_pairs(wrap(x), radii, skin, 1.0)
    ref = find_pairs(x, radii, skin, 1.0, "kdtree")
    _assert_same_pairs_and_separations(found, ref)


@needs_numba
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("cells", [3, 4])
def test_cell_list_is_exact_in_a_box_of_three_or_four_cells(dim, cells):
    # with 3 cells per axis a cell's -1 and +1 neighbours are each other's: every pair of
    # grains must still be met exactly once
    from vctg_sim.packing.neighbors import brute_force_pairs

    n = 40 * dim
    radii = np.full(n, 0.9 / (2.4 * cells))
    skin = 0.4 * radii[0]
    x = np.random.default_rng(cells).random((n, dim))
    found = compiled_fire.cell_list_pairs(x, radii, skin, 1.0)
    ref = brute_force_pairs(x, radii, skin, 1.0)
    assert found is not None and found[0].size == ref[0].size > 0
    mine = sorted(zip(found[0].tolist(), found[1].tolist()))
    assert mine == sorted(zip(ref[0].tolist(), ref[1].tolist()))


@needs_numba
@pytest.mark.parametrize("box", [0.7, 3.0])
@pytest.mark.parametrize("dim", [2, 3])
def test_cell_list_in_a_box_of_another_side_and_on_cell_boundaries(box, dim):
    # the image by e * (1/box) where 1/box is inexact, and grains on a lattice whose planes
    # are the cells' faces: the tree search's pairs and separations bit for bit
    from vctg_sim.packing.neighbors import find_pairs

    n = 600 if dim == 2 else 1000
    radii = bidisperse_radii(dim, n, 0.8 if dim == 2 else 0.6) * box
    skin = 0.4 * radii.min()
    nc = int(np.floor(box / (2.0 * radii.max() + skin)))
    rng = np.random.default_rng(dim)
    x = rng.random((n, dim)) * box
    # a third of the grains on cell faces and corners (k box / nc, exactly representable
    # or not), the rest uniform
    on = rng.random(n) < 1.0 / 3.0
    x[on] = rng.integers(0, nc, size=(int(on.sum()), dim)) * (box / nc)
    found = compiled_fire.cell_list_pairs(x, radii, skin, box)
    ref = find_pairs(x, radii, skin, box, "kdtree")
    _assert_same_pairs_and_separations(found, ref)


@needs_numba
def test_compiled_evaluation_restores_the_model_after_an_error():
    model, x = _model_and_start(2, 64, 0.85, 0)
    with pytest.raises(RuntimeError, match="inside"):
        with model.compiled_evaluation():
            assert model._compiled and model.nl.compiled_search
            raise RuntimeError("inside")
    assert not model._compiled and not model.nl.compiled_search


@needs_numba
@pytest.mark.parametrize("dim,n,phi", [(2, 1024, 0.88), (3, 1000, 0.69)])
def test_compiled_evaluation_with_the_cell_list_agrees_to_rounding(dim, n, phi):
    # above the all-pairs size the compiled model's lists come from the cell list (another
    # pair order, so sums in another order): the same pairs, values to rounding
    ref, x = _model_and_start(dim, n, phi, 8)
    x = fire(copy.deepcopy(ref), x, max_iter=200, backend="numpy").x
    fast = copy.deepcopy(ref)
    fast.nl.x_ref = None  # both build their lists afresh at x
    ref.nl.x_ref = None
    with fast.compiled_evaluation():
        F = fast.forces(x)
        e, Fe = fast.energy_forces(x)
        pairs, gap = fast.pair_gaps(x)
        stats = fast.contact_stats(x)
    Fr = ref.forces(x)
    er, Fer = ref.energy_forces(x)
    pairs_r, gap_r = ref.pair_gaps(x)
    scale = np.abs(Fr).max()
    assert np.abs(F - Fr).max() <= 1e-12 * scale and np.abs(Fe - Fer).max() <= 1e-12 * scale
    assert e == pytest.approx(er, rel=1e-12)
    order = np.lexsort(pairs.T[::-1])
    order_r = np.lexsort(pairs_r.T[::-1])
    assert np.array_equal(pairs[order], pairs_r[order_r])
    assert np.array_equal(gap[order], gap_r[order_r])  # per pair: the same arithmetic
    assert stats[0] == ref.contact_stats(x)[0]
    assert stats[1] == pytest.approx(ref.contact_stats(x)[1], rel=1e-13)


@needs_numba
def test_cell_list_declines_a_box_of_few_cells():
    radii = np.full(50, 0.2)
    assert (
        compiled_fire.cell_list_pairs(np.random.default_rng(0).random((50, 2)), radii, 0.05, 1.0)
        is None
    )


@needs_numba
def test_compiled_fire_builds_its_lists_with_the_cell_list_and_restores_the_model():
    model, x0 = _model_and_start(2, 1024, 0.88, 3)
    calls = []
    real = compiled_fire.cell_list_pairs

    def counted(*args):
        calls.append(1)
        return real(*args)

    import vctg_sim.packing.neighbors as neighbors

    mp = pytest.MonkeyPatch()
    mp.setattr(neighbors, "cell_list_pairs", counted)
    try:
        res = fire(model, x0, max_iter=400, backend="compiled")
        assert calls and model.nl.n_builds >= len(calls)
        assert model.nl.compiled_search is False  # the model is left as it was
        n_before = len(calls)
        fire(model, res.x, max_iter=50, backend="numpy")
        assert len(calls) == n_before  # the reference path keeps the tree search
    finally:
        mp.undo()


def test_a_bad_backend_variable_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    from vctg_sim.cli import main
    from vctg_sim.packing.jammed import check_jam_args

    # the variable's valid values pass (the model is not known yet)
    for value in ("numpy", "auto", "") + (
        ("compiled",) if compiled_fire.compiled_available() else ()
    ):
        monkeypatch.setenv(compiled_fire.BACKEND_ENV, value)
        assert check_jam_args(2, 64, 0.88)["n"] == 64
    monkeypatch.setenv(compiled_fire.BACKEND_ENV, "fortran")
    with pytest.raises(ValueError, match=compiled_fire.BACKEND_ENV):
        check_jam_args(2, 64, 0.88)
    out = tmp_path / "out"
    argv = ["jam", "--dim", "2", "--n", "64", "--phi", "0.88", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and compiled_fire.BACKEND_ENV in err[0], err
    assert not out.exists()  # refused before the ensemble folder was made


@pytest.mark.parametrize("n_cells", [3, 11, 17, 41])
def test_cells_are_never_narrower_than_the_cut(n_cells):
    # fl(1 / n) is a hair above 1 / n for these n, and 1 / fl(1 / n) rounds back to n
    for width in (1.0 / n_cells, float(np.nextafter(1.0 / n_cells, 1.0))):
        nc = compiled_fire.cells_per_axis(1.0, width)
        assert Fraction(nc) * Fraction(width) <= 1
        assert nc >= n_cells - 1
