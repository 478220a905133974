"""Quasi-static deformation (vctg_sim.mechanics.quasistatic): identities and an independent
second route.

* a zero-strain step reproduces the packing bit for bit (no iteration);
* the small-strain shear modulus d tau / d gamma of the protocol (FIRE in a sheared cell,
  cell neighbour lists) equals the Newton route of vctg_sim.mechanics.strained_cell (fixed pair
  network, symmetric strain) plus the rotation term (sigma_yy - sigma_xx) / 2;
* across the Lees-Edwards remap (tilt 0.5 -> -0.5) energy and stress are continuous:
  the remapped and the un-remapped cell give the same state;
* a uniaxial step F = I + E (E symmetric) is the Newton strained cell's own deformation:
  the two relaxed stresses agree at finite strain;
* fabric and stress of a compressed hexagonal crystal in a rectangular cell: R = I/2,
  isotropic stress with the closed-form pressure 3 N r f / (2 V).
"""

import dataclasses

import numpy as np
import pytest

from vctg_sim.mechanics.fabric import (
    anisotropy,
    cell_stress,
    deviator,
    fabric_tensor,
    principal_angle,
)
from vctg_sim.mechanics.quasistatic import shear_step, simple_shear, uniaxial_compression
from vctg_sim.mechanics.strained_cell import StrainedCell
from vctg_sim.packing.cell import Cell
from vctg_sim.packing.jammed import Packing, jam, relax


@pytest.fixture(scope="module")
def p2d():
    return jam(2, 256, phi=0.88, seed=2)


def test_zero_strain_step_reproduces_the_packing(p2d):
    q, remapped = shear_step(p2d, 0.0)
    assert not remapped and q.n_iter == 0
    for k in ("positions", "positions_lo", "contacts", "contact_forces", "grain_stress"):
        assert np.array_equal(getattr(q, k), getattr(p2d, k)), k
    # the energy sums pairs in Verlet-list order: a fresh list (as any relax builds) can
    # change its last bit, so the reference is today's cube relax of the same packing
    assert np.array_equal(q.cell, np.eye(2)) and q.energy == relax(p2d, method="fire").energy
    c = simple_shear(p2d, 0.0, 0.01)
    assert c.strain.tolist() == [0.0] and c.shear_stress[0] == -cell_stress(p2d)[0, 1]


def test_small_strain_modulus_agrees_with_the_newton_strained_cell(p2d):
    h = 1e-6
    up, down = simple_shear(p2d, h, h), simple_shear(p2d, -h, -h)
    assert up.converged.all() and down.converged.all()
    assert up.contacts_made[1] == up.contacts_broken[1] == down.contacts_made[1] == 0
    G = (up.shear_stress[1] - down.shear_stress[1]) / (2 * h)
    cell = StrainedCell(p2d)
    E = np.array([[0.0, 0.5], [0.5, 0.0]])  # symmetric part of simple shear
    s0, sp, sm = cell.relax(0 * E), cell.relax(h * E), cell.relax(-h * E)
    assert np.allclose(s0.stress, -cell_stress(p2d), rtol=0, atol=1e-12)  # tension vs compression
    rotation = 0.5 * (s0.stress[1, 1] - s0.stress[0, 0])
    G_newton = (sp.stress - sm.stress)[0, 1] / (2 * h) + rotation
    assert G > 0
    assert abs(G - G_newton) < 1e-6 * G, (G, G_newton)
    assert abs(rotation) > 1e-4 * G  # the rotation term is resolved, not negligible
    # linear response: two successive small steps give the same increment
    two = simple_shear(p2d, 2 * h, h)
    inc = np.diff(two.shear_stress)
    assert abs(inc[1] - inc[0]) < 1e-4 * abs(inc[0])


def test_stress_and_energy_continuous_across_the_lees_edwards_remap():
    p = jam(2, 96, phi=0.9, seed=5)
    c = simple_shear(p, 0.5, 0.1, method="cg", keep_packings=True)
    assert c.converged.all() and not c.remapped.any()
    at_half = c.packings[-1]
    assert np.isclose(at_half.cell[0, 1], 0.5, rtol=0, atol=1e-12)
    a, ra = shear_step(at_half, 0.05, method="cg")  # tilt 0.55 -> -0.45
    b, rb = shear_step(at_half, 0.05, method="cg", remap=False)  # tilt 0.55 kept
    assert ra and not rb
    assert np.isclose(a.cell[0, 1], -0.45, rtol=0, atol=1e-12) and np.isclose(b.cell[0, 1], 0.55)
    assert a.converged and b.converged
    assert np.isclose(a.energy, b.energy, rtol=1e-9)
    sa, sb = cell_stress(a), cell_stress(b)
    assert np.allclose(sa, sb, rtol=0, atol=1e-9 * np.abs(sb).max())
    # the record: contact changes account for the contact number; energy grows under load
    assert c.strain[-1] == pytest.approx(0.5) and c.n_contacts.size == 6
    assert np.array_equal(np.diff(c.n_contacts), (c.contacts_made - c.contacts_broken)[1:])
    assert np.array_equal(c.plastic_events, np.flatnonzero(np.diff(c.energy) < 0) + 1)


def test_bad_arguments_name_themselves(p2d):
    with pytest.raises(ValueError, match="d_gamma must be nonzero"):
        simple_shear(p2d, 0.1, 0.0)
    with pytest.raises(ValueError, match="same sign"):
        simple_shear(p2d, 0.1, -0.01)
    with pytest.raises(ValueError, match="gamma_max must be a finite number"):
        simple_shear(p2d, float("nan"), 0.01)
    with pytest.raises(ValueError, match="packing must be a Packing"):
        simple_shear("p", 0.1, 0.01)


def test_3d_small_strain_modulus_agrees_with_the_newton_strained_cell():
    p = jam(3, 64, phi=0.68, seed=0)
    assert p.jammed
    h = 1e-6
    up, down = simple_shear(p, h, h), simple_shear(p, -h, -h)
    assert up.converged.all() and down.converged.all() and up.contacts_made[1] == 0
    G = (up.shear_stress[1] - down.shear_stress[1]) / (2 * h)
    cell = StrainedCell(p)
    E = np.zeros((3, 3))
    E[0, 1] = E[1, 0] = 0.5
    s0, sp, sm = cell.relax(0 * E), cell.relax(h * E), cell.relax(-h * E)
    G_newton = (sp.stress - sm.stress)[0, 1] / (2 * h) + 0.5 * (s0.stress[1, 1] - s0.stress[0, 0])
    assert G > 0 and abs(G - G_newton) < 1e-5 * G, (G, G_newton)


def test_uniaxial_step_equals_the_newton_strained_cell_at_finite_strain(p2d):
    eps = 2e-4
    c = uniaxial_compression(p2d, eps, eps, axis=1, keep_packings=True)
    assert c.converged.all() and c.contacts_made[1] == c.contacts_broken[1] == 0
    assert np.allclose(c.cells[1], np.diag([1.0, 1.0 - eps]), rtol=0, atol=1e-16)
    s = StrainedCell(p2d).relax(np.diag([0.0, -eps]))
    assert s.converged
    ref = -s.stress  # tension positive -> compressive positive
    assert np.abs(c.stress[1] - ref).max() < 1e-8 * np.abs(ref).max()
    # compression along y: pressure up, sigma_yy grows more than sigma_xx
    dsig = c.stress[1] - c.stress[0]
    assert c.pressure[1] > c.pressure[0] and dsig[1, 1] > dsig[0, 0] > 0
    assert c.deviatoric_ratio[1] > c.deviatoric_ratio[0]
    assert np.isclose(c.strain[1], eps, rtol=1e-12)


def _hexagonal_crystal(nx=8, ny=8, overlap=0.02):
    """A triangular lattice of equal grains (spacing s = 1 / nx) in the rectangular cell
    [nx s, ny s sqrt3/2], compressed by ``overlap`` of the contact distance: each grain has
    six equal contacts, an exact equilibrium."""
    s = 1.0 / nx
    cell = Cell(np.diag([nx * s, ny * s * np.sqrt(3) / 2]))
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = np.stack([(i + 0.5 * (j % 2)) * s, j * s * np.sqrt(3) / 2], -1).reshape(-1, 2)
    n = x.shape[0]
    radius = 0.5 * s / (1.0 - overlap)
    placeholder = dict(
        rattler=np.zeros(n, bool),
        contacts=np.zeros((0, 2), int),
        contact_forces=np.zeros((0, 2)),
        grain_stress=np.zeros((n, 2, 2)),
        z=0.0,
        pressure=0.0,
        phi=0.0,
        phi_nominal=0.0,
        A_G=0.0,
        energy=0.0,
        converged=False,
        reason="",
        force_residual=np.inf,
        ftol=1e-12,
        jammed=False,
        seed=None,
        n_iter=0,
        method="fire",
    )
    p = Packing(
        positions=x,
        radii=np.full(n, radius),
        box=cell.side,
        dim=2,
        cell=np.array(cell.h),
        **placeholder,
    )
    return p, s, radius


def test_hexagonal_crystal_fabric_and_stress_are_isotropic_with_closed_form_pressure():
    p0, s, radius = _hexagonal_crystal()
    p = relax(p0, method="fire", ftol=1e-10)
    assert p.converged and p.n_iter == 0 and p.contacts.shape[0] == 3 * p.n
    R = fabric_tensor(p)
    assert np.allclose(R, np.eye(2) / 2, rtol=0, atol=1e-15) and np.isclose(np.trace(R), 1.0)
    sig = cell_stress(p)
    a = 2 * radius
    f = (1.0 / a) * (1.0 - s / a)  # one-sided harmonic contact force
    P = 3 * p.n * s * f / (2 * p.space.volume)
    assert np.isclose(p.pressure, P, rtol=1e-13)
    assert np.allclose(sig, P * np.eye(2), rtol=0, atol=1e-13 * P)
    assert anisotropy(sig) < 1e-13 and anisotropy(R) < 1e-14
    # shear the crystal affinely (no relaxation): the fabric and stress axes respond
    F = np.array([[1.0, 0.01], [0.0, 1.0]])
    x, lo = p.positions @ F.T, p.positions_lo
    q = relax(dataclasses.replace(p, positions=x, positions_lo=lo, cell=F @ p.cell), ftol=1.0)
    assert q.n_iter == 0
    Rq = fabric_tensor(q)
    assert Rq[0, 1] > 0 and np.isclose(np.trace(Rq), 1.0, rtol=1e-14)
    # gamma > 0 shortens the (1, -1) diagonal: the major compressive axis is at -pi/4, and
    # contact normals turn towards the stretched (1, 1) diagonal (R_xy > 0)
    assert np.isclose(principal_angle(cell_stress(q)), -np.pi / 4, atol=0.05)
    assert np.allclose(deviator(np.eye(3)), 0.0)
    with pytest.raises(ValueError, match="2D tensors"):
        principal_angle(np.eye(3))


def test_jam_in_an_aspect_ratio_cell_uses_the_rectangular_kd_tree():
    """Anisotropic compression: a rectangular cell of aspect 1.5 (N = 512: kd-tree search);
    the packing is force balanced, its stress isotropic to finite-size noise."""
    cell = Cell(np.diag([np.sqrt(1.5), 1 / np.sqrt(1.5)]))
    p = jam(2, 512, phi=0.88, seed=2, cell=cell)
    assert p.jammed and p.force_residual <= p.ftol
    assert np.all(cell.reduced(p.positions) >= -1e-15) and np.all(
        cell.reduced(p.positions) < 1 + 1e-15
    )
    assert anisotropy(cell_stress(p)) < 0.2 and anisotropy(fabric_tensor(p)) < 0.2
