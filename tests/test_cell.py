"""General periodic cell (vctg_sim.packing.cell): geometry, pair search, packings, correlations.

Identities: the reduced minimum image is the nearest image below the validity bound;
h = I reproduces the cube code bit for bit; a cell-vector remap h -> h M (M unimodular)
and a rigid rotation (x, h) -> (R x, R h) leave the physics invariant (energy, contacts)
or covariant (stress R sigma R^T, fields R sigma(q) R^T at R q) to rounding.
"""

import dataclasses

import numpy as np
import pytest

from vctg_sim.observables.stress_correlation import (
    RealSpaceCorrelation,
    StressCorrelation,
    gauss_residual,
    q_lattice,
)
from vctg_sim.packing.cell import Cell, as_cell, simple_shear_cell
from vctg_sim.packing.compiled_fire import BACKEND_ENV
from vctg_sim.packing.jammed import Packing, bidisperse_radii, jam, relax
from vctg_sim.packing.neighbors import find_pairs, find_pairs_in_cell
from vctg_sim.packing.pair_potential import SoftSpheres
from vctg_theory.voigt import stress_to_voigt, voigt_to_stress

PHI = {2: 0.88, 3: 0.69}
N = {2: 256, 3: 216}


def triclinic(dim):
    """A sheared, stretched cell of volume ~1 (2D: tilt 0.3; 3D: three tilts)."""
    if dim == 2:
        return Cell([[1.1, 0.33], [0.0, 0.9]])
    return Cell([[1.05, 0.2, -0.15], [0.0, 0.95, 0.25], [0.0, 0.0, 1.0]])


def rotation(dim, angle=0.37):
    c, s = np.cos(angle), np.sin(angle)
    if dim == 2:
        return np.array([[c, -s], [s, c]])
    axis = np.array([1.0, -2.0, 0.5]) / np.sqrt(5.25)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


@pytest.fixture(scope="module", params=[2, 3])
def sheared(request):
    d = request.param
    return jam(d, N[d], phi=PHI[d], seed=1, cell=triclinic(d))


@pytest.fixture(scope="module", params=[2, 3])
def pair_of(request):
    """The same (dim, n, phi, seed) jammed in the default cube and in a sheared cell."""
    d = request.param
    return (
        jam(d, N[d], phi=PHI[d], seed=4),
        jam(d, N[d], phi=PHI[d], seed=4, cell=simple_shear_cell(d, 0.4)),
    )


def evaluate(packing, positions, lo, cell):
    """The packing's state at given positions in a given cell, without moving grains
    (a relaxation whose start already meets the loose tolerance)."""
    p = dataclasses.replace(packing, positions=positions, positions_lo=lo, cell=cell.h)
    out = relax(p, ftol=1e-6)
    assert out.n_iter == 0
    return out


# ---------------------------------------------------------------- geometry
@pytest.mark.parametrize("dim", [2, 3])
def test_reduced_minimum_image_is_the_nearest_image_below_the_bound(dim):
    rng = np.random.default_rng(dim)
    cell = triclinic(dim)
    # random separations below the bound, displaced by random lattice vectors
    v = rng.normal(size=(2000, dim))
    v *= (cell.max_cutoff * rng.random(2000) ** (1 / dim) / np.linalg.norm(v, axis=1))[:, None]
    n = rng.integers(-3, 4, size=(2000, dim))
    dr = v + cell.lab(n)
    m = cell.minimum_image(dr)
    assert np.allclose(m, v, rtol=0, atol=1e-14)
    assert np.all(np.abs(cell.reduced(m)) <= 0.5 + 1e-15)
    # beyond the bound it may not be the nearest image, but always a lattice translate
    far = rng.uniform(-2, 2, size=(500, dim))
    k = cell.reduced(far - cell.minimum_image(far))
    assert np.allclose(k, np.rint(k), rtol=0, atol=1e-12)
    # simple shear: the bound is L / (2 sqrt(1 + gamma^2))
    assert np.isclose(simple_shear_cell(dim, 0.4).max_cutoff, 0.5 / np.sqrt(1.16), rtol=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
def test_wrap_into_cell_and_compensated_wrap_moves_by_lattice_vectors(dim):
    rng = np.random.default_rng(10 + dim)
    cell = triclinic(dim)
    x = rng.uniform(-3, 3, size=(300, dim))
    w = cell.wrap(x)
    s = cell.reduced(w)
    assert np.all((s >= -1e-15) & (s < 1 + 1e-15))
    k = cell.reduced(x - w)
    assert np.allclose(k, np.rint(k), rtol=0, atol=1e-12)
    lo = rng.normal(size=x.shape) * 1e-17
    wc, lc = cell.wrap_compensated(x, lo)
    assert np.all(cell.reduced(wc + lc) >= -1e-15)
    k = cell.reduced((x - wc) + (lo - lc))
    assert np.allclose(k, np.rint(k), rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_q_lattice_is_reciprocal_and_reduces_to_the_cube(dim):
    cell = triclinic(dim)
    q, nvec = cell.q_lattice(20.0)
    # exp(i q . h m) = 1 for every lattice translation: q . c_k = 2 pi n_k
    assert np.allclose(q @ cell.h / (2 * np.pi), nvec, rtol=0, atol=1e-12)
    assert np.all(np.linalg.norm(q, axis=1) <= 20.0 * (1 + 1e-12))
    # complete: brute-force count over a generous integer box
    g = np.arange(-8, 9)
    alln = np.stack(np.meshgrid(*[g] * dim, indexing="ij"), -1).reshape(-1, dim)
    qn = np.linalg.norm(2 * np.pi * alln @ cell.h_inv, axis=1)
    assert nvec.shape[0] == int(np.sum((qn > 0) & (qn <= 20.0)))
    q0, n0 = q_lattice(20.0, 1.0, dim)
    q1, n1 = q_lattice(20.0, Cell(np.eye(dim)), dim)
    assert np.array_equal(q0, q1) and np.array_equal(n0, n1)


def test_remap_is_lees_edwards_and_unimodular():
    c, M = simple_shear_cell(2, 0.7).remapped()
    assert np.array_equal(M, [[1, -1], [0, 1]])
    assert np.isclose(c.h[0, 1], -0.3, rtol=0, atol=1e-15) and c.h[1, 1] == 1.0
    for dim in (2, 3):
        skew = Cell(np.triu(np.ones((dim, dim))) * 1.3 + np.eye(dim))
        r, M = skew.remapped()
        assert round(abs(np.linalg.det(M))) == 1 and np.isclose(r.volume, skew.volume)
        assert r.max_cutoff > skew.max_cutoff
        same, M0 = r.remapped()
        assert same is r and np.array_equal(M0, np.eye(dim))


def test_bad_cells_are_rejected_with_the_argument_named():
    with pytest.raises(ValueError, match="det h > 0"):
        Cell([[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(ValueError, match="shape"):
        Cell(np.eye(4))
    with pytest.raises(ValueError, match="cell is a 3D cell but dim = 2"):
        as_cell(np.eye(3), 2)
    with pytest.raises(ValueError, match="minimum-image bound"):
        SoftSpheres(bidisperse_radii(2, 16, 0.85), simple_shear_cell(2, 3.0))
    with pytest.raises(ValueError, match="cell"):
        jam(2, 64, phi=0.85, cell=[[1.0, 0.2]])


# ---------------------------------------------------------------- pair search
@pytest.mark.parametrize("dim", [2, 3])
def test_cell_pair_search_kdtree_equals_brute_force(dim):
    rng = np.random.default_rng(20 + dim)
    n = 900
    cell = triclinic(dim)
    radii = bidisperse_radii(dim, n, PHI[dim], cell.side)
    x = cell.lab(rng.random((n, dim))) + rng.normal(size=(n, dim)) * 0.3  # unwrapped
    skin = 0.4 * radii.min()
    res = [find_pairs_in_cell(x, radii, skin, cell, m) for m in ("brute", "kdtree")]
    keys = [np.lexsort((i, j)) for i, j, _ in res]
    (ib, jb, db), (ik, jk, dk) = [(i[k], j[k], d[k]) for (i, j, d), k in zip(res, keys)]
    assert ib.size > 2 * n and np.array_equal(ib, ik) and np.array_equal(jb, jk)
    assert np.allclose(db, dk, rtol=0, atol=1e-14)
    # identity cell: bit for bit the cube search, both methods
    xi = rng.random((n, dim))
    for m in ("brute", "kdtree"):
        a, b = (
            find_pairs(xi, radii, skin, 1.0, m),
            find_pairs_in_cell(xi, radii, skin, Cell(np.eye(dim)), m),
        )
        assert all(np.array_equal(u, v) for u, v in zip(a, b))


# ---------------------------------------------------------------- packings
@pytest.mark.parametrize("dim,n", [(2, 512), (3, 128)])
def test_identity_cell_reproduces_the_cube_bit_for_bit(dim, n, monkeypatch):
    """n = 512 in 2D runs the kd-tree pair search, 3D n = 128 the brute-force one.  The
    numpy reference FIRE: the compiled one builds a cube's lists with its cell list (the same
    pairs in another order, so the same packing only to rounding)."""
    monkeypatch.setenv(BACKEND_ENV, "numpy")
    p0 = jam(dim, n, phi=PHI[dim], seed=3)
    p1 = jam(dim, n, phi=PHI[dim], seed=3, cell=np.eye(dim))
    assert p0.jammed and p0.cell is None and np.array_equal(p1.cell, np.eye(dim))
    for k in ("positions", "positions_lo", "contacts", "contact_forces", "grain_stress", "rattler"):
        assert np.array_equal(getattr(p0, k), getattr(p1, k)), k
    assert (p0.pressure, p0.energy, p0.n_iter, p0.force_residual) == (
        p1.pressure,
        p1.energy,
        p1.n_iter,
        p1.force_residual,
    )
    s0 = StressCorrelation(4 * np.pi, dim).compute(p0)
    s1 = StressCorrelation(4 * np.pi, dim, box=p1.space).compute(p1)
    assert np.array_equal(s0.q, s1.q) and np.array_equal(s0.C, s1.C)
    assert all(
        np.array_equal(a, b, equal_nan=True)
        for a, b in zip(s0.angular_profile(), s1.angular_profile())
    )


def test_sheared_packing_is_force_balanced_at_the_minimiser_tolerance(sheared):
    p = sheared
    assert p.jammed and p.converged and p.force_residual <= p.ftol
    # independent check from the stored contact forces (non-rattlers only)
    net = np.zeros((p.n, p.dim))
    np.add.at(net, p.contacts[:, 0], p.contact_forces)
    np.add.at(net, p.contacts[:, 1], -p.contact_forces)
    fmean = np.linalg.norm(p.contact_forces, axis=1).mean()
    assert np.abs(net).max() / fmean < 1e-11
    # contact vectors are true minimum images: shorter than the contact distance
    x = p.positions + p.positions_lo
    dr = p.space.displacement(x[p.contacts[:, 0]], x[p.contacts[:, 1]])
    assert np.all(np.linalg.norm(dr, axis=1) < p.radii[p.contacts].sum(axis=1))
    # the cell stress (virial over det h) is symmetric; pressure its trace / d
    sigma = p.grain_stress.sum(axis=0) / p.space.volume
    assert np.allclose(sigma, sigma.T, rtol=0, atol=1e-12 * np.abs(sigma).max())
    assert np.isclose(np.trace(sigma) / p.dim, p.pressure, rtol=1e-13)


def test_gauss_residual_in_a_sheared_cell_is_as_small_as_in_the_cube(pair_of):
    cube, shear = pair_of
    assert cube.jammed and shear.jammed
    res = []
    for p in (cube, shear):
        sc = StressCorrelation(2 * np.pi * 1.5, p.dim, box=p.space).compute(p)
        res.append(np.median(gauss_residual(sc.q, sc.last_field)))
    a = cube.radii.mean()
    assert res[1] < (2 * np.pi * a) ** 2, res
    assert 0.33 < res[1] / res[0] < 3.0, res


def test_energy_and_stress_are_continuous_across_a_cell_remap(sheared):
    p = sheared
    d = p.dim
    M = np.eye(d, dtype=int)
    M[0, 1] = -1  # c_1 -> c_1 - c_0 (a Lees-Edwards-like remap)
    if d == 3:
        M[1, 2] = 1
    h2 = Cell(p.space.h @ M)
    x2, lo2 = h2.wrap_compensated(p.positions, p.positions_lo)
    moved = np.any(x2 != p.positions, axis=1)
    assert moved.sum() > 10  # the new cell folds grains differently
    q = evaluate(p, x2, lo2, h2)
    assert np.isclose(q.energy, p.energy, rtol=1e-13)
    assert np.allclose(
        q.grain_stress, p.grain_stress, rtol=0, atol=1e-13 * np.abs(p.grain_stress).max()
    )
    assert np.array_equal(q.contacts, p.contacts) and q.pressure == pytest.approx(
        p.pressure, rel=1e-13
    )
    # the Fourier lattice is the same set of q, relabelled n' = M^T n
    sa = StressCorrelation(4 * np.pi, d, box=p.space).compute(p)
    sb = StressCorrelation(4 * np.pi, d, box=q.space).compute(q)
    key = {tuple(n): k for k, n in enumerate(sb.n_vectors)}
    idx = np.array([key[tuple(M.T @ n)] for n in sa.n_vectors])
    assert idx.size == sb.n_vectors.shape[0]
    assert np.allclose(sb.q[idx], sa.q, rtol=0, atol=1e-12)
    assert np.allclose(sb.C[idx], sa.C, rtol=0, atol=1e-13 * np.abs(sa.C).max())  # 8e-15 measured


def test_rigid_rotation_of_packing_and_cell_rotates_stress_and_fields(sheared):
    p = sheared
    d = p.dim
    R = rotation(d)
    x, lo = p.positions @ R.T, p.positions_lo @ R.T
    q = evaluate(p, x, lo, p.space.rotated(R))
    assert np.array_equal(q.contacts, p.contacts)
    assert np.isclose(q.energy, p.energy, rtol=1e-12)
    scale = np.abs(p.grain_stress).max()
    assert np.allclose(
        q.grain_stress, R @ p.grain_stress @ R.T, rtol=0, atol=1e-13 * scale
    )  # 4e-14
    sa = StressCorrelation(4 * np.pi, d, box=p.space).compute(p)
    sb = StressCorrelation(4 * np.pi, d, box=q.space).compute(q)
    assert np.array_equal(sa.n_vectors, sb.n_vectors)
    assert np.allclose(sb.q, sa.q @ R.T, rtol=0, atol=1e-12)  # q' = R q
    Fa, Fb = voigt_to_stress(sa.last_field), voigt_to_stress(sb.last_field)
    fscale = np.abs(Fa).max()
    assert np.allclose(Fb, R @ Fa @ R.T, rtol=0, atol=1e-12 * fscale)  # sigma'(Rq) = R sigma(q) R^T
    # C(q) = sigma(q) sigma(q)^H: rotation invariants (tr sigma tr sigma^*) agree at R q
    ta, tb = np.trace(Fa, axis1=1, axis2=2), np.trace(Fb, axis1=1, axis2=2)
    assert np.allclose(np.abs(tb) ** 2, np.abs(ta) ** 2, rtol=1e-10, atol=1e-12 * fscale**2)


def test_accumulator_refuses_a_packing_from_another_cell(sheared):
    p = sheared
    with pytest.raises(ValueError, match="box=packing.space"):
        StressCorrelation(4 * np.pi, p.dim).compute(p)
    with pytest.raises(ValueError, match="differs from the accumulator's cell"):
        StressCorrelation(4 * np.pi, p.dim, box=Cell(np.eye(p.dim))).compute(p)
    with pytest.raises(ValueError, match="box=packing.space"):
        RealSpaceCorrelation(8, p.dim).compute(p)


def test_real_space_maps_in_a_cell_identity_total_and_rotation(sheared):
    """h = I: the cube's maps bit for bit; the reduced grid tiles the cell (the volume-
    normalised field integrates to the total force moment); a rigid rotation of packing
    and cell rotates the field cell by cell, sigma' = R sigma R^T."""
    p = sheared
    d = p.dim
    cube = jam(d, 64, phi=PHI[d], seed=0)
    eye = dataclasses.replace(cube, cell=np.eye(d))
    a, b = (
        RealSpaceCorrelation(8, d).compute(cube),
        RealSpaceCorrelation(8, d, box=eye.space).compute(eye),
    )
    assert np.array_equal(a.map, b.map) and np.array_equal(a.last_field, b.last_field)
    sa = StressCorrelation(4 * np.pi, d).compute(cube)
    sb = StressCorrelation(4 * np.pi, d, box=eye.space).compute(eye)
    assert all(np.array_equal(u, v) for u, v in zip(sa.real_space()[0], sb.real_space()[0]))
    assert np.array_equal(sa.real_space()[1], sb.real_space()[1])
    ng = 6
    rs = RealSpaceCorrelation(ng, d, box=p.space).compute(p)
    total = rs.last_field.reshape(-1, rs.n).sum(axis=0) * p.space.volume / ng**d
    live = ~p.rattler
    assert np.allclose(total, stress_to_voigt(p.grain_stress[live].sum(axis=0)), rtol=1e-13)
    R = rotation(d)
    q = evaluate(p, p.positions @ R.T, p.positions_lo @ R.T, p.space.rotated(R))
    rq = RealSpaceCorrelation(ng, d, box=q.space).compute(q)
    fa, fb = voigt_to_stress(rs.last_field), voigt_to_stress(rq.last_field)
    assert np.allclose(fb, R @ fa @ R.T, rtol=0, atol=1e-12 * np.abs(fa).max())
    # the Fourier route's real-space map in the cell: C(s = 0) = (1/V) sum_q C(q)
    sc = StressCorrelation(4 * np.pi, d, box=p.space).compute(p)
    coords, val = sc.real_space()
    centre = tuple(len(c) // 2 for c in coords)
    assert np.allclose(val[centre], sc.C.sum(axis=0).real / p.space.volume, rtol=1e-12)


def test_hessian_moduli_in_a_sheared_cell_match_its_finite_differences():
    """The contact network and the strained-cell relaxation both take the general cell:
    the Hessian-route tensors of a sheared packing equal its quasi-static differences."""
    from vctg_sim.mechanics.elastic_moduli import ElasticModuli
    from vctg_sim.mechanics.strained_cell import finite_difference_moduli

    p = jam(2, 64, phi=0.86, seed=1, cell=triclinic(2))
    assert p.jammed
    m = ElasticModuli().compute(p)
    fd = finite_difference_moduli(p, step=1e-6)
    assert fd.all_converged and not fd.contacts_changed
    for name in ("stress_response", "energy"):
        ref = getattr(m, name)
        assert np.abs(getattr(fd, name) - ref).max() < 1e-4 * np.abs(ref).max(), name


def test_point_force_response_in_a_cell_identity_and_remap_invariance():
    """h = I gives the cube's response bit for bit; the same sheared packing represented in
    the remapped cell h M gives the same response (disc, line, relaxation, maps)."""
    from vctg_sim.observables.point_force_response import PointForceResponse

    cube = jam(2, 256, phi=0.88, seed=6)
    kw = dict(F=0.05, max_centres=1, extent=0.25, n_grid=8)
    r0 = PointForceResponse(**kw).compute(cube)
    r1 = PointForceResponse(**kw).compute(dataclasses.replace(cube, cell=np.eye(2)))
    assert np.array_equal(r0.map, r1.map) and np.array_equal(r0.angular()[1], r1.angular()[1])
    p = jam(2, 256, phi=0.88, seed=6, cell=simple_shear_cell(2, 0.3))
    assert p.jammed
    h2 = Cell(p.space.h @ np.array([[1, -1], [0, 1]]))  # tilt 0.3 -> -0.7
    x2, lo2 = h2.wrap_compensated(p.positions, p.positions_lo)
    p2 = evaluate(p, x2, lo2, h2)
    # the nominal centre h (1/2, 1/2) depends on the cell representation: give it explicitly
    c = p.space.lab([0.5, 0.5])
    ra = PointForceResponse(centre=c, **kw).compute(p)
    rb = PointForceResponse(centre=c, **kw).compute(p2)
    assert ra.records[0]["centre_grain"] == rb.records[0]["centre_grain"]
    assert ra.records[0]["n_disc"] == rb.records[0]["n_disc"] and ra.records[0]["converged"]
    scale = np.abs(ra.map).max()
    assert scale > 0 and np.abs(rb.map - ra.map).max() < 1e-6 * scale
    # the centre sits at h (1/2, 1/2); the map must fit the minimum-image domain
    with pytest.raises(ValueError, match="largest map half-width"):
        PointForceResponse(F=0.05, extent=0.45).compute(p2)
    with pytest.raises(ValueError, match="lattice planes y = const"):
        PointForceResponse(F=0.05).compute(dataclasses.replace(p, cell=p.cell.T.copy()))


def test_cell_packing_round_trips_through_its_file(sheared, tmp_path):
    p = sheared
    path = tmp_path / "p.npz"
    p.save(path)
    q = type(p).load(path)
    assert np.array_equal(q.cell, p.cell) and q.space.same_as(p.space)
    for k in ("positions", "positions_lo", "contacts", "contact_forces", "grain_stress"):
        assert np.array_equal(getattr(q, k), getattr(p, k)), k
    # a cube packing's file has no cell entry (its bytes are today's)
    cube = jam(p.dim, 32 if p.dim == 2 else 64, phi=PHI[p.dim], seed=0)
    cube.save(tmp_path / "c.npz")
    with np.load(tmp_path / "c.npz") as z:
        assert "cell" not in z.files
    assert type(p).load(tmp_path / "c.npz").cell is None


def test_ensemble_in_a_cell_records_it_and_resumes(tmp_path):
    from vctg_sim.ensemble.jammed_ensemble import make_ensemble

    h = simple_shear_cell(2, 0.25).h
    kw = dict(phi=0.88, n_packings=2, base_seed=3, out_dir=tmp_path, progress=False, workers=1)
    r = make_ensemble(2, 64, cell=h, **kw)
    ps = [Packing.load(path) for path in r.paths]
    assert all(np.array_equal(p.cell, h) and p.converged for p in ps)
    direct = jam(2, 64, phi=0.88, seed=ps[0].seed, cell=h)
    assert np.array_equal(direct.positions, ps[0].positions)
    assert make_ensemble(2, 64, cell=h, **kw).skipped == [0, 1]
    with pytest.raises(ValueError, match="different parameters"):
        make_ensemble(2, 64, cell=simple_shear_cell(2, 0.3).h, **kw)
    with pytest.raises(ValueError, match="cell"):
        make_ensemble(2, 64, cell=np.eye(3), **dict(kw, out_dir=tmp_path / "bad"))


def test_default_skin_is_capped_by_the_cell_bound_and_search_stays_exact():
    """A few large grains in a strongly sheared cell: the default skin would reach past the
    minimum-image bound, so it is capped there; every contact is still found (brute force
    over all 5^d images)."""
    from vctg_sim.packing.neighbors import NeighborList

    cell = simple_shear_cell(2, 0.5)
    radii = np.full(12, 0.2)  # 2 a = 0.4 < bound 0.447; skin 0.08 would not fit
    nl = NeighborList(radii, cell)
    assert 0 < nl.skin <= nl.max_skin < 0.2 * 2 * 0.2
    rng = np.random.default_rng(0)
    x = cell.lab(rng.random((12, 2)))
    nl.build(x)
    found = {(int(i), int(j)) for i, j in zip(nl.i, nl.j)}
    g = np.arange(-2, 3)
    images = cell.lab(np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2))
    for i in range(12):
        for j in range(i + 1, 12):
            dmin = np.linalg.norm(x[i] - x[j] + images, axis=1).min()
            assert ((i, j) in found) == (dmin < 0.4 + nl.skin), (i, j, dmin)
