"""Tests for the packing half of vctg_sim: pair law, neighbour list, minimisers, jam/relax."""

import os

import numpy as np
import pytest

from vctg_sim.packing.compiled_fire import resolve_backend
from vctg_sim.packing.jammed import Packing, bidisperse_radii, jam, relax
from vctg_sim.packing.minimizers import conjugate_gradient, fire, force_residual
from vctg_sim.packing.neighbors import NeighborList, find_pairs
from vctg_sim.packing.pair_potential import SoftSpheres, energy_and_forces, pair_force_vectors


@pytest.fixture(scope="module")
def p2d():
    return jam(2, 256, phi=0.88, seed=1)


@pytest.fixture(scope="module")
def p3d():
    return jam(3, 256, phi=0.69, seed=2)


# ---------------------------------------------------------------- potential / neighbours
def test_forces_are_minus_energy_gradient():
    rng = np.random.default_rng(0)
    n, dim = 40, 2
    radii = bidisperse_radii(dim, n, 0.9)
    x = rng.random((n, dim))
    i, j = np.triu_indices(n, 1)
    e0, f = energy_and_forces(x, radii, i, j)
    h = 1e-7
    g = np.zeros_like(x)
    for a in range(n):
        for k in range(dim):
            xp = x.copy()
            xp[a, k] += h
            xm = x.copy()
            xm[a, k] -= h
            g[a, k] = (
                energy_and_forces(xp, radii, i, j)[0] - energy_and_forces(xm, radii, i, j)[0]
            ) / (2 * h)
    assert np.allclose(f, -g, atol=1e-5 * np.abs(f).max())
    # Newton's third law: net force zero
    assert np.allclose(f.sum(0), 0, atol=1e-12)
    # pair forces are repulsive along x_i - x_j
    fij = pair_force_vectors(x, radii, i, j)
    dr = x[i] - x[j]
    dr -= np.rint(dr)
    assert np.all(np.einsum("ij,ij->i", fij, dr) >= 0)


@pytest.mark.parametrize("dim,n", [(2, 3), (2, 12), (3, 9), (2, 700), (3, 600)])
def test_neighbor_list_matches_brute_force(dim, n):
    rng = np.random.default_rng(n)
    phi = 0.3 if n < 20 else 0.85
    radii = bidisperse_radii(dim, n, phi)
    x = rng.random((n, dim))
    skin = 0.3 * radii.min()
    ib, jb, _ = find_pairs(x, radii, skin, method="brute")
    want = set(zip(ib.tolist(), jb.tolist()))
    if 2 * radii.max() + skin < 0.25:
        ik, jk, _ = find_pairs(x, radii, skin, method="kdtree")
        assert set(zip(ik.tolist(), jk.tolist())) == want
    # Verlet list with unwrapped drift: energies/forces agree with a fresh search
    nl = NeighborList(radii, skin=skin)
    nl.build(x)
    y = x + rng.normal(scale=0.2 * skin / np.sqrt(dim), size=x.shape) + 3.0  # unwrapped
    e1, f1 = energy_and_forces(y, radii, nl.i, nl.j, nl.shift)
    i, j = np.triu_indices(n, 1)
    e2, f2 = energy_and_forces(y, radii, i, j)
    assert np.isclose(e1, e2, rtol=1e-12, atol=1e-300)
    assert np.allclose(f1, f2, atol=1e-12)


def test_softspheres_fast_path_matches_reference():
    rng = np.random.default_rng(3)
    n = 500
    radii = bidisperse_radii(2, n, 0.9)
    x = rng.random((n, 2))
    s = SoftSpheres(radii)
    i, j = np.triu_indices(n, 1)
    e_ref, f_ref = energy_and_forces(x, radii, i, j)
    e, f = s.energy_forces(x)
    assert np.isclose(e, e_ref, rtol=1e-12)
    assert np.allclose(f, f_ref, atol=1e-12)


# ---------------------------------------------------------------- packings
def _check_packing(p):
    nr = ~p.rattler
    d = p.dim
    assert p.converged and p.reason == "converged" and p.jammed
    assert p.force_residual <= p.ftol
    # force balance on every non-rattler grain from the stored contact forces
    net = np.zeros((p.n, d))
    np.add.at(net, p.contacts[:, 0], p.contact_forces)
    np.add.at(net, p.contacts[:, 1], -p.contact_forces)
    fmean = np.linalg.norm(p.contact_forces, axis=1).mean()
    assert np.linalg.norm(net[nr], axis=1).max() <= 1e-10 * fmean
    # every non-rattler has >= d+1 contacts; rattlers carry no stress
    cnt = np.bincount(p.contacts.ravel(), minlength=p.n)
    assert np.all(cnt[nr] >= d + 1)
    assert np.all(cnt[p.rattler] == 0)
    assert np.all(p.grain_stress[p.rattler] == 0)
    # torque balance: grain stress symmetric
    s = p.grain_stress
    assert np.allclose(s, np.swapaxes(s, 1, 2), atol=1e-12 * np.abs(s).max())
    # virial pressure from pair distances, independent of the grain stresses
    dr = p.positions[p.contacts[:, 0]] - p.positions[p.contacts[:, 1]]
    dr -= np.rint(dr)
    r = np.linalg.norm(dr, axis=1)
    a = p.radii[p.contacts[:, 0]] + p.radii[p.contacts[:, 1]]
    fmag = (1 - r / a) / a
    assert np.allclose(np.linalg.norm(p.contact_forces, axis=1), fmag, rtol=1e-10)
    p_vir = np.sum(fmag * r) / (d * p.box**d)
    assert p.pressure > 0
    assert np.isclose(np.trace(s, axis1=1, axis2=2).sum() / (d * p.box**d), p_vir, rtol=1e-12)
    assert np.isclose(p.pressure, p_vir, rtol=1e-12)
    # phi after rattler removal
    vol = np.pi * p.radii**2 if d == 2 else 4 / 3 * np.pi * p.radii**3
    assert np.isclose(p.phi, vol[nr].sum()) and p.phi <= p.phi_nominal + 1e-15
    assert np.isclose(vol.sum(), p.phi_nominal)
    assert np.all((p.positions >= 0) & (p.positions < 1))
    assert np.isclose(p.z, 2 * len(p.contacts) / nr.sum())


def test_jam_2d_properties(p2d):
    _check_packing(p2d)
    assert p2d.contacts.shape[1] == 2 and p2d.contact_forces.shape[1] == 2
    assert p2d.grain_stress.shape == (256, 2, 2)
    assert 0.4 < p2d.z_minus_ziso < 1.0


def test_jam_3d_properties(p3d):
    _check_packing(p3d)
    assert p3d.grain_stress.shape == (256, 3, 3)
    assert 0.8 < p3d.z_minus_ziso < 2.5  # 3D, phi=0.69 is deep in the jammed phase


def test_cg_jams_too():
    p = jam(2, 128, phi=0.88, seed=5, method="cg")
    _check_packing(p)


@pytest.mark.slow
def test_same_seed_bit_identical_different_seed_differs(p2d):
    q = jam(2, 256, phi=0.88, seed=1)
    assert np.array_equal(q.positions, p2d.positions)
    assert np.array_equal(q.contacts, p2d.contacts)
    r = jam(2, 256, phi=0.88, seed=2)
    assert not np.allclose(r.positions, p2d.positions)


def test_A_G_equivalent_to_phi():
    p = jam(2, 64, A_G=0.88 / 64, seed=3)
    q = jam(2, 64, phi=0.88, seed=3)
    assert np.array_equal(p.positions, q.positions) and np.isclose(p.A_G, 0.88 / 64)


@pytest.mark.slow
def test_2d_n1024_contact_number_vs_paper():
    """Paper (N=8192): z - 4 = 0.705 at phi = 0.877 after rattler removal (nominal 0.8765).
    At N=1024, phi_nominal = 0.88 we measure z - 4 ~ 0.70 (seed 0), P ~ 15.7; P scales
    ~ N at fixed phi in these units (paper/jax-md 128.9 at N=8192)."""
    p = jam(2, 1024, phi=0.88, seed=0)
    assert p.converged and p.jammed
    assert 0.55 < p.z_minus_ziso < 0.85
    assert 0.87 < p.phi < 0.88
    assert 10 < p.pressure < 25


def test_below_jamming_reported_unjammed():
    p = jam(2, 256, phi=0.80, seed=0)
    assert not p.jammed
    assert p.energy / p.n < 1e-16
    q = jam(3, 128, phi=0.55, seed=0)
    assert not q.jammed


def test_max_iter_and_stall_reported():
    p = jam(2, 128, phi=0.88, seed=0, max_iter=10)
    assert not p.converged and p.reason == "max_iter" and p.force_residual > p.ftol
    p = jam(2, 128, phi=0.88, seed=0, method="cg", max_iter=3)
    assert not p.converged and p.reason == "max_iter"
    # an unreachable tolerance (below the float64 floor) must stall, not loop forever
    radii = bidisperse_radii(2, 128, 0.88)
    s = SoftSpheres(radii)
    x0 = np.random.default_rng(0).random((128, 2))
    r = fire(s, x0, ftol=1e-30, stall_window=500)
    assert not r.converged and r.reason == "stalled" and r.residual < 1e-10


def test_relax_with_external_force(p2d):
    nr = np.flatnonzero(~p2d.rattler)
    f = np.zeros((p2d.n, 2))
    # small push down on one grain, compensated on another: net external force zero
    f[nr[0], 1] = -0.05
    f[nr[-1], 1] = +0.05
    q = relax(p2d, external_force=f, method="cg")
    assert q.converged, q.reason
    assert q.external_force is not None and np.array_equal(q.external_force, f)
    net = np.zeros((q.n, 2))
    np.add.at(net, q.contacts[:, 0], q.contact_forces)
    np.add.at(net, q.contacts[:, 1], -q.contact_forces)
    fmean = np.linalg.norm(q.contact_forces, axis=1).mean()
    assert np.linalg.norm((net + f)[~q.rattler], axis=1).max() <= 1e-10 * fmean
    assert not np.allclose(q.positions, p2d.positions)
    # relaxing without force leaves a converged packing where it is
    q0 = relax(p2d, method="cg")
    assert q0.converged and np.abs(q0.positions - p2d.positions).max() < 1e-9


def test_save_load_roundtrip_and_errors(p2d, tmp_path):
    path = tmp_path / "p.npz"
    p2d.save(path)
    q = Packing.load(path)
    for k in ("positions", "radii", "rattler", "contacts", "contact_forces", "grain_stress"):
        assert np.array_equal(getattr(q, k), getattr(p2d, k))
    for k in ("z", "pressure", "phi", "converged", "reason", "seed", "jammed", "n_iter"):
        assert getattr(q, k) == getattr(p2d, k)
    # the FIRE path that made it is recorded and kept
    assert q.backend == p2d.backend == resolve_backend("auto", SoftSpheres(p2d.radii))
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")]
    raw = path.read_bytes()
    bad = tmp_path / "trunc.npz"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="trunc.npz"):
        Packing.load(bad)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, a=np.arange(3))
    with pytest.raises(ValueError, match="foreign.npz"):
        Packing.load(foreign)
    # external force survives the round trip
    f = np.zeros((p2d.n, 2))
    q = relax(p2d, external_force=f)
    q.save(path)
    assert np.array_equal(Packing.load(path).external_force, f)


@pytest.mark.parametrize(
    "kw,word",
    [
        (dict(dim=2, n=1, phi=0.9), "n"),
        (dict(dim=4, n=10, phi=0.9), "dim"),
        (dict(dim=2, n=10, phi=0.0), "phi"),
        (dict(dim=2, n=10, phi=-1.0), "phi"),
        (dict(dim=2, n=10, phi=3.0), "phi"),
        (dict(dim=2, n=10, phi=float("nan")), "phi"),
        (dict(dim=2, n=10), "phi"),
        (dict(dim=2, n=10, phi=0.9, A_G=0.01), "phi"),
        (dict(dim=2, n=10, A_G=-1.0), "A_G"),
        (dict(dim=2, n=2, phi=0.9), "box"),
        (
            dict(dim=2, n=10, phi=0.9, initial_positions=np.full((10, 2), np.nan)),
            "initial_positions",
        ),
        (dict(dim=2, n=10, phi=0.9, initial_positions=np.zeros((9, 2))), "initial_positions"),
    ],
)
def test_bad_inputs(kw, word):
    with pytest.raises(ValueError, match=word):
        jam(**kw)


def test_bad_radii_and_positions():
    with pytest.raises(ValueError, match="radii"):
        SoftSpheres(np.array([0.01, -0.01, 0.01]))
    s = SoftSpheres(bidisperse_radii(2, 16, 0.5))
    with pytest.raises(ValueError, match="NaN"):
        conjugate_gradient(s, np.full((16, 2), np.nan))
    x = np.random.default_rng(0).random((16, 2))
    with pytest.raises(ValueError, match="external_force"):
        fire(s, x, f_ext=np.zeros((3, 2)))
    assert force_residual(s, x) >= 0


def test_positions_lo_restart_keeps_tolerance(p2d):
    # restarting from positions + positions_lo stays converged without iterating much
    q = relax(p2d, method="fire")
    assert q.converged and q.n_iter <= 5


def test_boundary_pairs_separation_exact():
    """x_i - x_j ~ 1 across the boundary would round at 1e-16 (a 1e-12 relative force
    error at N ~ 1e4); the evaluator recovers the separation to ~ulp(dr)."""
    from fractions import Fraction as Fr

    s = SoftSpheres(np.array([0.006, 0.006]))
    x = np.array([[0.99512345678901234, 0.5], [0.00312345678901234, 0.5 + 1e-3]])
    s.forces(x)
    dr, r = s._separations(x)
    k = 0 if s.pairs[0][0] == 0 else None
    assert k == 0
    exact = Fr(x[0, 0]) - Fr(x[1, 0]) - 1
    assert abs(Fr(dr[0, 0]) - exact) <= Fr(2.0**-60)
