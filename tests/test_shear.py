"""Quasi-static simple shear (vctg_sim.shear): identities and an independent second route.

* a zero-strain step reproduces the packing bit for bit (no iteration);
* the small-strain shear modulus d tau / d gamma of the protocol (FIRE in a sheared cell,
  cell neighbour lists) equals the Newton route of vctg_sim.strained_cell (fixed pair
  network, symmetric strain) plus the rotation term (sigma_yy - sigma_xx) / 2;
* across the Lees-Edwards remap (tilt 0.5 -> -0.5) energy and stress are continuous:
  the remapped and the un-remapped cell give the same state.
"""
import numpy as np
import pytest

from vctg_sim.packing import jam, relax
from vctg_sim.shear import cell_stress, shear_step, simple_shear
from vctg_sim.strained_cell import StrainedCell


@pytest.fixture(scope="module")
def p2d():
    return jam(2, 256, phi=0.88, seed=1)


def test_zero_strain_step_reproduces_the_packing(p2d):
    q, remapped = shear_step(p2d, 0.0)
    assert not remapped and q.n_iter == 0
    for k in ("positions", "positions_lo", "contacts", "contact_forces", "grain_stress"):
        assert np.array_equal(getattr(q, k), getattr(p2d, k)), k
    # the energy sums pairs in Verlet-list order: a fresh list (as any relax builds) can
    # change its last bit, so the reference is today's cube relax of the same packing
    assert np.array_equal(q.cell, np.eye(2)) and q.energy == relax(p2d, method="fire").energy
    c = simple_shear(p2d, 0.0, 0.01)
    assert c.gamma.tolist() == [0.0] and c.shear_stress[0] == -cell_stress(p2d)[0, 1]


def test_small_strain_modulus_agrees_with_the_newton_strained_cell(p2d):
    h = 1e-6
    up, down = simple_shear(p2d, h, h), simple_shear(p2d, -h, -h)
    assert up.converged.all() and down.converged.all()
    assert up.contacts_made[1] == up.contacts_broken[1] == down.contacts_made[1] == 0
    G = (up.shear_stress[1] - down.shear_stress[1]) / (2 * h)
    cell = StrainedCell(p2d)
    E = np.array([[0.0, 0.5], [0.5, 0.0]])            # symmetric part of simple shear
    s0, sp, sm = cell.relax(0 * E), cell.relax(h * E), cell.relax(-h * E)
    assert np.allclose(s0.stress, -cell_stress(p2d), rtol=0, atol=1e-12)   # tension vs compression
    rotation = 0.5 * (s0.stress[1, 1] - s0.stress[0, 0])
    G_newton = (sp.stress - sm.stress)[0, 1] / (2 * h) + rotation
    assert G > 0
    assert abs(G - G_newton) < 1e-6 * G, (G, G_newton)
    assert abs(rotation) > 1e-4 * G           # the rotation term is resolved, not negligible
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
    a, ra = shear_step(at_half, 0.05, method="cg")                    # tilt 0.55 -> -0.45
    b, rb = shear_step(at_half, 0.05, method="cg", remap=False)       # tilt 0.55 kept
    assert ra and not rb
    assert np.isclose(a.cell[0, 1], -0.45, rtol=0, atol=1e-12) and np.isclose(b.cell[0, 1], 0.55)
    assert a.converged and b.converged
    assert np.isclose(a.energy, b.energy, rtol=1e-9)
    sa, sb = cell_stress(a), cell_stress(b)
    assert np.allclose(sa, sb, rtol=0, atol=1e-9 * np.abs(sb).max())
    # the record: contact changes account for the contact number; energy grows under load
    assert c.gamma[-1] == pytest.approx(0.5) and c.n_contacts.size == 6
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
