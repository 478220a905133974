"""Minimiser-level tests: FIRE 2.0 / CG agree, external forces, interrupts, reasons."""
import numpy as np
import pytest

from vctg_sim.minimize import conjugate_gradient, fire, force_residual, minimize
from vctg_sim.packing import bidisperse_radii
from vctg_sim.potential import SoftSpheres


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
