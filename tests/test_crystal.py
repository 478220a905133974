"""Near-crystalline packings (vctg_sim.packing.crystal): geometry of the start, force balance
and coordination of the perfect crystal, the symmetry of its Hessian elastic tensor and how
it rotates, rigidity, reproducibility and the argument checks."""

import json
import math

import numpy as np
import pytest

from vctg_sim.mechanics import ElasticModuli
from vctg_sim.mechanics.hessian import contact_network, pair_hessian
from vctg_sim.packing import (
    LATTICES,
    Lattice,
    Packing,
    SoftSpheres,
    crystal_sites,
    crystal_start,
    grain_volume,
    jam,
    jam_crystal,
    rotation_matrix,
)
from vctg_theory.fit import ClassSpec

#: lattice -> (cells, phi): a few percent compression, small enough to be quick
CASES = {
    "triangular": ((8, 5), 0.95),
    "square_binary": ((6, 6), 0.96),
    "fcc": ((3, 3, 3), 0.78),
    "bcc": ((4, 4, 4), 0.77),
}


def _moduli(p):
    return ElasticModuli().compute(p)


@pytest.fixture(scope="module")
def perfect():
    """The perfect crystal of every lattice and its elastic moduli."""
    out = {}
    for name, (cells, phi) in CASES.items():
        p = jam_crystal(name, cells, phi)
        out[name] = (p, _moduli(p))
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_site_count_cell_volume_and_spacing(name):
    cells, phi = CASES[name]
    lat = LATTICES[name]
    st = crystal_start(name, cells, phi)
    n = lat.sites * int(np.prod(cells))
    assert st.positions.shape == (n, lat.dim) and st.radii.shape == (n,)
    assert crystal_sites(name, cells) == n
    assert st.cell.volume == pytest.approx(1.0, rel=1e-14)
    # the cell is commensurate: cells x the unit cell, whose volume is 1 / (number of cells)
    scale = (1.0 / np.prod(np.array(cells) * lat.sides)) ** (1.0 / lat.dim)
    np.testing.assert_allclose(st.cell.h, np.diag(np.array(cells) * lat.sides * scale), rtol=1e-14)
    # the closest pair of sites is the lattice's nearest-neighbour distance
    dr = st.cell.minimum_image(st.positions[:, None, :] - st.positions[None, :, :])
    r = np.linalg.norm(dr, axis=-1)[np.triu_indices(n, 1)]
    assert r.min() == pytest.approx(lat.nearest_distance * scale, rel=1e-12)
    assert np.all(np.bincount(st.site, minlength=lat.sites) == n // lat.sites)


@pytest.mark.parametrize("name", list(CASES))
def test_phi_hit_exactly(name):
    cells, phi = CASES[name]
    st = crystal_start(name, cells, phi, delta=0.1, vacancies=0.05, displacement=0.05, seed=3)
    d = LATTICES[name].dim
    assert grain_volume(st.radii, d).sum() / st.cell.volume == pytest.approx(phi, rel=1e-14)
    n_sites = crystal_sites(name, cells)
    assert st.radii.size == n_sites - round(0.05 * n_sites)


@pytest.mark.parametrize("name", list(CASES))
def test_perfect_crystal_is_balanced_with_lattice_coordination(name, perfect):
    cells, phi = CASES[name]
    lat = LATTICES[name]
    st = crystal_start(name, cells, phi)
    model = SoftSpheres(st.radii, st.cell)
    model.nl.build(st.positions)
    f = model.forces(st.positions)
    c, fc, _, _ = model.contacts(st.positions)
    fbar = np.linalg.norm(fc, axis=1).mean()
    assert np.abs(f).max() / fbar < 1e-12  # rounding level
    z = np.bincount(c.ravel(), minlength=st.radii.size)
    np.testing.assert_array_equal(z, np.array(lat.coordination)[st.site])
    p, _ = perfect[name]
    assert p.converged and p.jammed and p.n_iter == 0 and not p.rattler.any()
    assert p.z == pytest.approx(lat.mean_coordination, rel=1e-14)


def _rel(a, scale):
    return np.abs(a).max() / scale


@pytest.mark.parametrize("name", list(CASES))
def test_elastic_tensor_has_the_lattice_symmetry(name, perfect):
    _, em = perfect[name]
    L = em.voigt()  # Voigt matrix, shear diagonal 2 C66 (project convention)
    s = np.abs(L).max()
    tol = 1e-10
    if LATTICES[name].dim == 3:
        assert _rel(np.diff(np.diag(L)[:3]), s) < tol
        assert _rel(np.diff(np.diag(L)[3:]), s) < tol
        assert _rel(np.array([L[0, 1] - L[0, 2], L[0, 1] - L[1, 2]]), s) < tol
        off = L.copy()
        off[:3, :3] = 0
        off[3:, 3:] -= np.diag(np.diag(L)[3:])
        assert _rel(off, s) < tol
        # cubic, not isotropic: 2 C44 differs from C11 - C12
        assert abs(L[3, 3] - (L[0, 0] - L[0, 1])) / s > 0.1
    else:
        assert _rel(np.array([L[0, 0] - L[1, 1], L[0, 2], L[1, 2]]), s) < tol
        anis = L[2, 2] - (L[0, 0] - L[0, 1])  # 2 C66 - (C11 - C12): 0 iff isotropic
        if name == "triangular":
            assert abs(anis) / s < tol
        else:
            assert abs(anis) / s > 0.1


def _rotate4(T, R):
    return np.einsum("ia,jb,kc,ld,abcd->ijkl", R, R, R, R, T)


@pytest.mark.parametrize(
    "name,rotation", [("triangular", 0.4), ("square_binary", -1.1), ("fcc", (0.3, 1.0, -0.7))]
)
def test_elastic_tensor_rotates_with_the_lattice(name, rotation, perfect):
    cells, phi = CASES[name]
    _, em0 = perfect[name]
    p = jam_crystal(name, cells, phi, rotation=rotation)
    R = rotation_matrix(rotation, LATTICES[name].dim)
    np.testing.assert_allclose(
        p.cell, R @ crystal_start(name, cells, phi).cell.h, rtol=0, atol=1e-15
    )
    em = _moduli(p)
    want = _rotate4(em0.stress_response, R)
    assert np.abs(em.stress_response - want).max() / np.abs(want).max() < 1e-9
    assert p.crystal["rotation_matrix"] == R.tolist()


def test_rotation_convention_is_the_fitted_classes():
    """The angle of a rotated 2D lattice is the theta0 of the rotated classes; 3D Euler
    angles are their (alpha, beta, gamma)."""
    Q = ClassSpec("square", 2, rotated=True).Q({"theta0": 0.37})
    np.testing.assert_allclose(rotation_matrix(0.37, 2), Q, rtol=0, atol=1e-15)
    Q = ClassSpec("cubic", 3, rotated=True).Q({"alpha": 0.3, "beta": 1.0, "gamma": -0.7})
    np.testing.assert_allclose(rotation_matrix((0.3, 1.0, -0.7), 3), Q, rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", list(CASES))
def test_every_lattice_is_rigid(name, perfect):
    """Every elastic eigenvalue of the cell > 0 and the Hessian has only the d translations
    as zero modes (no internal instability)."""
    p, em = perfect[name]
    assert em.cell_stable and em.cell_eigenvalues.min() > 0.05 * em.cell_eigenvalues.max()
    H = pair_hessian(contact_network(p)).toarray()
    ev = np.linalg.eigvalsh(0.5 * (H + H.T))
    d = p.dim
    assert np.all(np.abs(ev[:d]) < 1e-9 * ev[-1]) and ev[d] > 1e-4 * ev[-1]


def test_monodisperse_bcc_is_not_rigid(monkeypatch):
    """Why "bcc" is the binary CsCl crystal: monodisperse bcc with nearest-neighbour
    contacts has C11 < C12 under compression (a negative cell eigenvalue)."""
    bcc = LATTICES["bcc"]
    mono = Lattice(
        "bcc_mono", 3, bcc.sides, bcc.basis, (math.sqrt(3) / 4,) * 2, (8, 8), "cubic", ""
    )
    monkeypatch.setitem(LATTICES, "bcc_mono", mono)
    em = _moduli(jam_crystal("bcc_mono", 4, 0.72))
    assert em.cell_eigenvalues.min() < 0


def test_same_seed_same_file(tmp_path):
    kw = dict(delta=0.05, rotation="random", vacancies=0.03, displacement=0.02, seed=11)
    a, b = (jam_crystal("triangular", (8, 5), 0.95, **kw) for _ in range(2))
    a.save(tmp_path / "a.npz")
    b.save(tmp_path / "b.npz")
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    c = jam_crystal("triangular", (8, 5), 0.95, **{**kw, "seed": 12})
    assert not np.array_equal(c.cell, a.cell)
    back = Packing.load(tmp_path / "a.npz")
    assert back.crystal == json.loads(json.dumps(a.crystal))
    assert back.crystal["lattice"] == "triangular" and back.crystal["rotation"] == "random"
    np.testing.assert_array_equal(back.positions, a.positions)


def test_amorphous_files_carry_no_crystal_entry(tmp_path):
    p = jam(2, 32, 0.9, seed=1)
    p.save(tmp_path / "p.npz")
    with np.load(tmp_path / "p.npz") as z:
        meta = json.loads(bytes(z["meta"]).decode())
    assert "crystal" not in meta and Packing.load(tmp_path / "p.npz").crystal is None


@pytest.mark.parametrize(
    "name,cells,phi", [("triangular", (10, 6), 0.96), ("square_binary", 6, 0.97), ("fcc", 3, 0.8)]
)
def test_polydisperse_crystal_converges_and_stays_rigid(name, cells, phi):
    p = jam_crystal(name, cells, phi, delta=0.03, displacement=0.02, seed=5)
    assert p.converged and p.jammed and p.force_residual <= p.ftol
    assert p.n_iter > 0
    assert _moduli(p).cell_stable


@pytest.mark.parametrize(
    "kw,arg",
    [
        (dict(lattice="hexagonal"), "lattice"),
        (dict(lattice="fcc", dim=2), "lattice"),
        (dict(lattice="triangular", cells=(4, 4, 4)), "cells"),
        (dict(cells=0), "cells"),
        (dict(cells=(4, 0)), "cells"),
        (dict(cells=1), "cells"),  # too few for the minimum image
        (dict(delta=-0.01), "delta"),
        (dict(vacancies=1.0), "vacancies"),
        (dict(vacancies=-0.1), "vacancies"),
        (dict(displacement=-1.0), "displacement"),
        (dict(phi=0.0), "phi"),
        (dict(rotation="sideways"), "rotation"),
        (dict(rotation=np.diag([1.0, -1.0])), "rotation"),
        (dict(seed=-1), "seed"),
    ],
)
def test_bad_input_names_the_argument(kw, arg):
    args = dict(lattice="triangular", cells=(8, 5), phi=0.95)
    args.update(kw)
    with pytest.raises(ValueError, match=arg):
        crystal_start(args.pop("lattice"), args.pop("cells"), args.pop("phi"), **args)
