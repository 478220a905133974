"""Minimiser-level tests: FIRE 2.0 / CG agree, external forces, interrupts, reasons."""

import numpy as np
import pytest

from vctg_sim.packing.jammed import bidisperse_radii
from vctg_sim.packing.minimizers import conjugate_gradient, fire, force_residual, minimize
from vctg_sim.packing.pair_potential import SoftSpheres


def _system(n=96, dim=2, phi=0.9, seed=0):
    radii = bidisperse_radii(dim, n, phi)
    x0 = np.random.default_rng(seed).random((n, dim))
    return SoftSpheres(radii), x0


@pytest.mark.parametrize("method", ["fire", "cg"])
def test_reaches_tolerance_and_reports(method):
    s, x0 = _system()
    r = minimize(s, x0, method=method, ftol=1e-12)
    assert r.converged and r.reason == "converged"
    assert r.residual <= 1e-12
    assert force_residual(s, r.x, x_lo=r.x_lo) == pytest.approx(r.residual)
    assert r.energy > 0 and r.n_iter > 0


def test_cg_from_fire_minimum_stays_put():
    s, x0 = _system(seed=3)
    a = fire(s, x0, ftol=1e-12)
    b = conjugate_gradient(s, a.x, ftol=1e-12, x0_lo=a.x_lo)
    assert b.converged and b.n_iter <= 2
    assert np.abs(b.x - a.x).max() < 1e-12


def test_external_force_balanced():
    s, x0 = _system(seed=1)
    a = fire(s, x0, ftol=1e-12)
    f = np.zeros_like(x0)
    f[0, 0], f[1, 0] = 0.01, -0.01
    for method in ("cg", "fire"):
        b = minimize(s, a.x, method=method, f_ext=f, ftol=1e-12, x0_lo=a.x_lo)
        assert b.converged, b.reason
        F = s.forces(b.x, b.x_lo) + f
        nc, fmean = s.contact_stats(b.x, b.x_lo)
        assert np.linalg.norm(F, axis=1).max() <= 1e-12 * fmean


class _Interrupting(SoftSpheres):
    def __init__(self, radii, after):
        super().__init__(radii)
        self.after = after

    def forces(self, x, lo=None):
        self.after -= 1
        if self.after < 0:
            raise KeyboardInterrupt
        return super().forces(x, lo)


@pytest.mark.parametrize("method", ["fire", "cg"])
def test_keyboard_interrupt_propagates(method):
    radii = bidisperse_radii(2, 64, 0.9)
    s = _Interrupting(radii, after=20)
    with pytest.raises(KeyboardInterrupt):
        minimize(s, np.random.default_rng(0).random((64, 2)), method=method)


@pytest.mark.slow
def test_lbfgs_optional_reports_honestly():
    s, x0 = _system(n=64, seed=2)
    r = minimize(s, x0, method="lbfgs", ftol=1e-12)
    assert r.reason in ("converged", "stalled", "max_iter")
    assert r.converged == (r.residual <= 1e-12 and r.reason == "converged")


def test_unknown_method():
    s, x0 = _system(n=16)
    with pytest.raises(ValueError, match="method"):
        minimize(s, x0, method="newton")


def test_fire_parameters_make_the_same_ensemble():
    # the FIRE parameters choose which minimum a start falls into, not the ensemble: the
    # defaults (alpha0 0.1, n_delay 5) and LAMMPS's (0.25, 20) give the same mean z - z_iso
    from vctg_sim.packing.jammed import bidisperse_radii, remove_rattlers

    radii = bidisperse_radii(2, 128, 0.88)
    dz = {}
    for name, kw in (("default", {}), ("lammps", dict(alpha0=0.25, n_delay=20))):
        z = []
        for seed in range(14):
            s = SoftSpheres(radii)
            r = fire(s, np.random.default_rng(100 + seed).random((128, 2)), ftol=1e-10, **kw)
            assert r.converged
            c = s.contacts(r.x, r.x_lo)[0]
            rat = remove_rattlers(128, c, 2)
            z.append(2.0 * (~(rat[c[:, 0]] | rat[c[:, 1]])).sum() / (~rat).sum() - 4.0)
        dz[name] = np.array(z)
    a, b = dz["default"], dz["lammps"]
    t = (a.mean() - b.mean()) / np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
    assert abs(t) < 3.5, (a.mean(), b.mean(), t)
    assert not np.array_equal(a, b)  # the paths (and minima) do differ
