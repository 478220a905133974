"""Double-double contact forces: error-free transformations, agreement with float64 and with
an independent 50-digit evaluation, and what they buy near jamming (no float64 floor)."""

from __future__ import annotations

from fractions import Fraction

import mpmath
import numpy as np
import pytest

from vctg_sim.packing import SoftSpheres, bidisperse_radii, jam, simple_shear_cell
from vctg_sim.packing.accurate_forces import accurate_net_forces
from vctg_sim.packing.compiled_fire import BACKEND_ENV
from vctg_sim.packing.minimizers import (
    accurate_force_residual,
    fire,
    force_residual,
    near_float64_floor,
)
from vctg_sim.packing.vecops import two_product, two_sum


def test_two_sum_and_two_product_are_error_free():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=200) * 10.0 ** rng.integers(-8, 8, 200), rng.normal(size=200)
    s, e = two_sum(a, b)
    p, f = two_product(a, b)
    for k in range(200):
        A, B = Fraction(float(a[k])), Fraction(float(b[k]))
        assert Fraction(float(s[k])) + Fraction(float(e[k])) == A + B
        assert Fraction(float(p[k])) + Fraction(float(f[k])) == A * B


def _mp_forces(model, x, lo, box):
    """Net forces at 50 digits from the exact compensated positions (an independent route)."""
    mpmath.mp.dps = 50
    contacts, _, dr_float, a = model.contacts(x, lo)
    n, dim = x.shape
    F = [[mpmath.mpf(0)] * dim for _ in range(n)]
    for (i, j), d, aa in zip(contacts, dr_float, a):
        raw = [
            mpmath.mpf(x[i, k]) + mpmath.mpf(lo[i, k]) - mpmath.mpf(x[j, k]) - mpmath.mpf(lo[j, k])
            for k in range(dim)
        ]
        shift = box @ np.rint(np.linalg.solve(box, d - np.array([float(v) for v in raw])))
        dd = [raw[k] + mpmath.mpf(shift[k]) for k in range(dim)]
        r = mpmath.sqrt(sum(v * v for v in dd))
        A = mpmath.mpf(aa)
        fmag = model.eps * (A - r) / (A * A)
        for k in range(dim):
            F[i][k] += fmag * dd[k] / r
            F[j][k] -= fmag * dd[k] / r
    return np.array([[float(v) for v in row] for row in F])


@pytest.mark.parametrize("dim, phi, sheared", [(2, 0.86, False), (3, 0.66, False), (2, 0.86, True)])
def test_double_double_forces_match_fifty_digits_where_float64_does_not(dim, phi, sheared):
    n = 64
    cell = simple_shear_cell(dim, 0.1) if sheared else None
    p = jam(dim, n, phi=phi, seed=2, cell=cell)
    model = SoftSpheres(p.radii, p.space)
    lo = np.zeros_like(p.positions) if p.positions_lo is None else p.positions_lo
    model.nl.build(p.positions)
    exact = _mp_forces(model, p.positions, lo, np.eye(dim) if cell is None else cell.h)
    F, fmag, _ = accurate_net_forces(model, p.positions, lo)
    scale = fmag.mean()
    err_dd = np.abs(F - exact).max() / scale
    err_64 = np.abs(model.forces(p.positions, lo) - exact).max() / scale
    assert err_dd < 1e-14
    # near a minimum the float64 net force is rounding: the double-double one resolves it
    assert err_dd < err_64


def test_near_jamming_3d_state_converges_below_the_float64_floor(monkeypatch):
    """phi - phi_J ~ 2e-3 in 3D: float64 cannot certify ftol = 1e-12 (its residual is set by
    rounding, ~1e-16 / overlap), the double-double residual can, and the state is balanced.
    The state is the numpy reference FIRE's from this start (the compiled path's rounding
    takes another route; at this distance from jamming some routes end in a stalled,
    hypostatic state -- 3 of 12 seeds one way, 2 of 11 the other)."""
    monkeypatch.setenv(BACKEND_ENV, "numpy")
    p = jam(3, 512, phi=0.642, seed=0, ftol=1e-12)
    assert p.converged and p.jammed and p.force_residual <= 1e-12
    model = SoftSpheres(p.radii, p.space)
    model.nl.build(p.positions)
    lo = p.positions_lo
    assert accurate_force_residual(model, p.positions, None, lo) <= 1e-12
    assert force_residual(model, p.positions, None, lo) > 1e-12  # the float64 floor


def test_floor_polish_is_not_used_far_from_the_floor():
    """A run stopped far above ftol (max_iter) is reported as such, never polished."""
    radii = bidisperse_radii(3, 64, 0.69)
    r = fire(SoftSpheres(radii), np.random.default_rng(0).random((64, 3)), max_iter=50)
    assert not r.converged and r.reason == "max_iter" and r.residual_kind == "float64"


@pytest.mark.parametrize("ftol", [1e-2, 1e-4])
def test_loose_tolerance_3d_run_is_never_taken_for_a_float64_floor(ftol):
    """A loose ftol is far above the float64 floor: FIRE runs on to it, with neither the
    floor polish (a conjugate-gradient Newton step from a random start) nor the short
    stall window of a run held at the floor."""
    radii = bidisperse_radii(3, 512, 0.69)
    x0 = np.random.default_rng(0).random((512, 3))
    r = fire(SoftSpheres(radii), x0, ftol=ftol)
    assert r.converged and r.residual <= ftol and r.newton == "not tried"
    assert near_float64_floor(1e-12, 1e-12) and not near_float64_floor(ftol, ftol)
