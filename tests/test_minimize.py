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


class _Grains:
    """The members the convergence monitor reads of a force model."""

    radii = np.ones(10)
    eps = 1.0


def _drive(monitor, residual, energy_of_iter, last=5000):
    """Feed ``monitor`` a constant ``residual`` every 10 iterations; returns (reason, iteration,
    energy evaluations)."""
    calls = []

    def energy():
        calls.append(it)
        return energy_of_iter(it)

    for it in range(0, last, 10):
        reason = monitor.status(it, residual, energy)
        if reason is not None:
            return reason, it, len(calls)
    return None, it, len(calls)


def test_stall_rule_tells_a_relaxing_run_from_a_stalled_one():
    from vctg_sim.packing.minimizers import ConvergenceMonitor

    window = 1000
    # the residual never halves, the energy falls steadily: windows are renewed, no stall
    mon = ConvergenceMonitor(_Grains(), 1e-12, window, 50)
    reason, _, calls = _drive(mon, 0.1, lambda it: 1.0 - 1e-6 * it)
    # two evaluations per renewed window (its middle and its end), one for the fifth's middle
    assert reason is None and mon.energy_renewals == 4 and calls == 9
    # a constant energy: stalled where the residual-only rule stops (first check > window)
    mon = ConvergenceMonitor(_Grains(), 1e-12, window, 50)
    assert _drive(mon, 0.1, lambda it: 1.0)[:2] == ("stalled", window + 10)
    bare = ConvergenceMonitor(_Grains(), 1e-12, window, 50)
    assert next(r for r in ((bare.status(i, 0.1), i) for i in range(0, 5000, 10)) if r[0]) == (
        "stalled",
        window + 10,
    )
    # an energy falling by less than its float64 rounding (relative 1e-12): stalled
    mon = ConvergenceMonitor(_Grains(), 1e-12, window, 50)
    assert _drive(mon, 0.1, lambda it: 1.0 - 1e-15 * it)[0] == "stalled"
    # the vanishing energy of an unjamming state is no progress (absolute floor)
    mon = ConvergenceMonitor(_Grains(), 1e-12, window, 50)
    assert _drive(mon, 0.1, lambda it: 1e-19 * np.exp(-it / 100.0))[0] == "stalled"
    # near the float64 floor the residual alone decides and the energy is never evaluated
    mon = ConvergenceMonitor(_Grains(), 1e-12, window, 50)
    assert _drive(mon, 1e-10, lambda it: 1.0 - 1e-6 * it) == ("stalled", window + 10, 0)


@pytest.mark.slow
def test_a_slowly_relaxing_3d_state_converges_instead_of_stalling(monkeypatch):
    """3D N = 512 one step above its jamming point (a state of bench_stability.py's 3D map):
    its residual does not halve for 20 000 iterations while it relaxes.  The residual-only
    stall rule gives up there; with the energy test FIRE goes on to a true minimum."""
    from vctg_sim.packing import minimizers
    from vctg_sim.packing.compiled_fire import BACKEND_ENV
    from vctg_sim.packing.jammed import jam

    # the reference trajectory of this start (the compiled path takes another, equally valid)
    monkeypatch.setenv(BACKEND_ENV, "numpy")
    case = dict(dim=3, n=512, phi=0.6438417968750001, seed=204, ftol=1e-12)
    p = jam(**case)
    assert p.converged and p.jammed and p.force_residual <= 1e-12
    assert p.n_iter > 20_000 + 5_000

    residual_only = minimizers.ConvergenceMonitor.status
    monkeypatch.setattr(
        minimizers.ConvergenceMonitor,
        "status",
        lambda self, it, res, energy=None: residual_only(self, it, res),
    )
    q = jam(**case)
    assert not q.converged and q.reason == "stalled" and q.force_residual > 1e-4
    assert q.n_iter < p.n_iter
