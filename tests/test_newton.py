"""The Newton polish lands on the minimum FIRE was converging to, or changes nothing."""

from __future__ import annotations

import numpy as np
import pytest

from vctg_sim.packing.jammed import bidisperse_radii
from vctg_sim.packing.minimizers import fire, force_residual
from vctg_sim.packing.newton import MARGINAL, newton_polish
from vctg_sim.packing.pair_potential import SoftSpheres


def _contacts(model, x, lo):
    pairs, gap = model.pair_gaps(x, lo)
    pairs = np.sort(pairs, axis=1)
    return {tuple(p): g for p, g in zip(pairs, gap)}


@pytest.mark.parametrize("dim,n,phi", [(2, 256, 0.88), (3, 216, 0.69)])
def test_polished_packing_is_the_fire_packing(dim, n, phi):
    # from the same start, FIRE alone and FIRE + Newton polish must end in the same
    # minimum: the same contacts except pairs at the kink (|1 - r/a| <= MARGINAL), and the
    # same positions to well below a grain's size
    radii = bidisperse_radii(dim, n, phi)
    polished = 0
    for seed in range(4):
        x0 = np.random.default_rng(seed).random((n, dim))
        ref_model, model = SoftSpheres(radii), SoftSpheres(radii)
        ref = fire(ref_model, x0, ftol=1e-12, newton_below=None)
        got = fire(model, x0, ftol=1e-12, newton_below=1e-5)  # 'auto' is off in 3D
        assert ref.converged and got.converged and ref.newton == "not tried"
        if got.newton != "converged":
            # a failed polish leaves FIRE's path: the very same packing
            assert np.array_equal(got.x, ref.x)
            continue
        polished += 1
        assert got.n_iter < ref.n_iter and got.residual <= 1e-12
        a, b = _contacts(ref_model, ref.x, ref.x_lo), _contacts(model, got.x, got.x_lo)
        in_a = {p for p, g in a.items() if g > 0}
        in_b = {p for p, g in b.items() if g > 0}
        for p in in_a ^ in_b:
            assert abs(b[p]) <= MARGINAL and abs(a.get(p, 0.0)) <= 1e-6
        d = (got.x + got.x_lo) - (ref.x + (0.0 if ref.x_lo is None else ref.x_lo))
        d -= np.round(d)  # the same grain may sit in another image
        d -= d.mean(axis=0)  # and the packing may drift as a whole
        tol = 1e-9 if in_a == in_b else 1e-3 * radii.min()
        assert np.abs(d).max() < tol
    assert polished >= 2  # the polish is the normal path, not the exception


def test_failed_polish_restores_the_positions():
    # far from a minimum (random overlaps) Newton cannot reach ftol without changing
    # contacts: the outcome says so and the positions come back bit for bit
    radii = bidisperse_radii(2, 128, 0.88)
    model = SoftSpheres(radii)
    x = np.random.default_rng(3).random((128, 2))
    lo = np.zeros_like(x)
    x0, lo0 = x.copy(), lo.copy()
    out = newton_polish(model, x, lo, lambda a, b: force_residual(model, a, None, b), 1e-12)
    assert not out.converged and out.reason in ("contacts changed", "not converged")
    assert np.array_equal(x, x0) and np.array_equal(lo, lo0)
    with pytest.raises(ValueError, match="lo"):
        newton_polish(model, x, None, lambda a, b: 0.0, 1e-12)


def test_polish_is_reported_and_can_be_switched_off():
    radii = bidisperse_radii(2, 128, 0.88)
    x0 = np.random.default_rng(1).random((128, 2))
    on = fire(SoftSpheres(radii), x0, ftol=1e-12)
    off = fire(SoftSpheres(radii), x0, ftol=1e-12, newton_below=None)
    assert on.newton in ("converged", "contacts changed", "not converged", "singular")
    assert on.newton_steps >= 1 and off.newton == "not tried" and off.newton_steps == 0


def test_auto_polish_in_3d_is_the_floor_polish():
    """3D 'auto': no float64 polish; the floor polish (double-double forces) near ftol."""
    radii = bidisperse_radii(3, 64, 0.69)
    x0 = np.random.default_rng(0).random((64, 3))
    r = fire(SoftSpheres(radii), x0, ftol=1e-10)
    assert r.converged and r.newton == "converged" and r.residual_kind == "double-double"
    off = fire(SoftSpheres(radii), x0, ftol=1e-10, newton_below=None)
    assert off.newton == "not tried" and off.residual_kind == "float64"
    # the two reach the same minimum (the polish only finishes what FIRE does)
    assert np.abs(r.x - off.x).max() < 1e-8
    with pytest.raises(ValueError, match="newton_below"):
        fire(SoftSpheres(radii), np.random.default_rng(0).random((64, 3)), newton_below="on")
