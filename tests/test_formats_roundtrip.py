"""vctg_sim.formats: native packings exported to every format (with the format's own
library where there is one: gsd, ASE) and read back give the same packing -- positions,
radii, cell, contacts, rattlers, grain stresses, pressure -- to 1e-12 relative."""

import functools

import numpy as np
import pytest

from vctg_sim.formats import (
    ForceNetwork,
    cell_matrix,
    packing_from_arrays,
    packing_from_jax_md,
    read_csv,
    read_lammps_data,
    read_lammps_dump,
    read_npz,
    write_lammps_data,
    write_lammps_dump,
)
from vctg_sim.formats.validate import UnbalancedInputWarning
from vctg_sim.packing import Cell, jam, simple_shear_cell

gsd_files = pytest.importorskip("vctg_sim.formats.gsd_files")
extxyz = pytest.importorskip("vctg_sim.formats.extxyz")
gsd_hoomd = pytest.importorskip("gsd.hoomd")
ase_io = pytest.importorskip("ase.io")

RTOL = 1e-12


def num(v) -> str:
    """Text that reads back as the same float64."""
    return repr(float(v))


@functools.cache
def native(kind):
    """Small jammed packings (each ~0.05 s): 2D / 3D cubes, a sheared 2D cell, a
    triclinic 3D cell, a 2D packing with a rattler."""
    if kind == "2d":
        return jam(2, 64, phi=0.88, seed=1)
    if kind == "3d":
        return jam(3, 64, phi=0.70, seed=1)
    if kind == "2d-shear":
        return jam(2, 64, phi=0.88, seed=2, cell=simple_shear_cell(2, 0.3))
    if kind == "3d-triclinic":
        return jam(
            3,
            64,
            phi=0.70,
            seed=2,
            cell=Cell([[1.0, 0.2, 0.1], [0.0, 1.0, -0.15], [0.0, 0.0, 1.0]]),
        )
    if kind == "2d-rattler":
        return jam(2, 64, phi=0.86, seed=3)
    raise KeyError(kind)


KINDS = ("2d", "3d", "2d-shear", "3d-triclinic")


def agreement(p, q):
    """Relative differences of q from p (the numbers the report quotes)."""
    scale = np.abs(p.grain_stress).max()
    return dict(
        positions=float(np.abs(q.positions - p.positions).max()),
        stress=float(np.abs(q.grain_stress - p.grain_stress).max() / scale),
        pressure=abs(q.pressure / p.pressure - 1.0),
        forces=float(
            np.abs(q.contact_forces - p.contact_forces).max() / np.abs(p.contact_forces).max()
        ),
    )


def assert_same_packing(p, q, rtol=RTOL, exact_positions=True):
    assert q.dim == p.dim and q.n == p.n
    if exact_positions:
        np.testing.assert_array_equal(q.positions, p.positions)
        np.testing.assert_array_equal(q.radii, p.radii)
    else:
        np.testing.assert_allclose(q.positions, p.positions, rtol=0, atol=rtol * p.box)
        np.testing.assert_allclose(q.radii, p.radii, rtol=rtol)
    np.testing.assert_allclose(cell_matrix(q), cell_matrix(p), rtol=0, atol=1e-15 * p.box)
    assert (q.cell is None) == (p.cell is None)
    np.testing.assert_array_equal(q.rattler, p.rattler)
    np.testing.assert_array_equal(q.contacts, p.contacts)
    a = agreement(p, q)
    assert a["stress"] <= rtol and a["pressure"] <= rtol and a["forces"] <= rtol, a
    assert q.jammed and q.converged and q.force_residual <= q.ftol


# ----------------------------------------------------------------------------- arrays
@pytest.mark.parametrize("kind", KINDS)
def test_arrays_evaluate_without_moving(kind):
    p = native(kind)
    q = packing_from_arrays(p.positions, p.radii, cell_matrix(p))
    assert_same_packing(p, q)
    assert q.method == "evaluated" and q.n_iter == 0 and q.seed is None
    assert q.backend == ""  # no minimiser ran here


def test_rattlers_removed_by_the_native_rule():
    p = native("2d-rattler")
    assert p.rattler.sum() >= 1
    q = packing_from_arrays(p.positions, p.radii, p.box)
    np.testing.assert_array_equal(q.rattler, p.rattler)
    assert np.all(q.grain_stress[q.rattler] == 0)


def test_relax_re_minimises_a_perturbed_packing():
    p = native("2d")
    rng = np.random.default_rng(0)
    x = p.positions + 1e-6 * rng.standard_normal(p.positions.shape)
    with pytest.warns(UnbalancedInputWarning, match="force residual"):
        q = packing_from_arrays(x, p.radii, 1.0)
    assert not q.converged and q.force_residual > 1e-6
    r = packing_from_arrays(x, p.radii, 1.0, relax=True)
    assert r.converged and r.jammed and r.force_residual <= 1e-12
    assert r.method == "cg" and r.n_iter > 0 and r.backend == "numpy"


# ----------------------------------------------------------------------------- LAMMPS
@pytest.mark.parametrize("kind", KINDS)
def test_lammps_dump_round_trip(tmp_path, kind):
    p = native(kind)
    path = tmp_path / "p.dump"
    write_lammps_dump(path, p)
    (q,) = read_lammps_dump(path)
    assert_same_packing(p, q)


@pytest.mark.parametrize("kind", KINDS)
def test_lammps_data_round_trip(tmp_path, kind):
    p = native(kind)
    path = tmp_path / "p.data"
    write_lammps_data(path, p)
    (q,) = read_lammps_data(path)
    assert_same_packing(p, q)


def test_lammps_dump_multiframe_and_selection(tmp_path):
    ps = [native("2d"), native("2d-shear"), native("2d-rattler")]
    path = tmp_path / "traj.dump"
    write_lammps_dump(path, ps, timesteps=[0, 100, 200])
    qs = read_lammps_dump(path)
    assert len(qs) == 3
    for p, q in zip(ps, qs):
        assert_same_packing(p, q)
    (last,) = read_lammps_dump(path, frames=-1)
    assert_same_packing(ps[2], last)


def _hand_written_dump(p, path, gamma_lines):
    """A dump as LAMMPS writes one: rows shuffled, columns in another order, scaled
    coordinates, per-type sizes by type only for some checks."""
    h = cell_matrix(p)
    s = Cell(h).reduced(p.positions)
    rng = np.random.default_rng(5)
    order = rng.permutation(p.n)
    cols = ["radius", "zs", "type", "ys", "id", "xs", "vx"]
    lines = ["ITEM: UNITS", "lj", "ITEM: TIMESTEP", "42", "ITEM: NUMBER OF ATOMS", str(p.n)]
    lines += gamma_lines(h)
    lines.append("ITEM: ATOMS " + " ".join(cols))
    types = np.where(p.radii > p.radii.min(), 2, 1)
    for g in order:
        vals = {
            "radius": repr(float(p.radii[g])),
            "zs": repr(float(s[g, 2])),
            "type": str(types[g]),
            "ys": repr(float(s[g, 1])),
            "id": str(g + 1),
            "xs": repr(float(s[g, 0])),
            "vx": "0.5",
        }
        lines.append(" ".join(vals[c] for c in cols))
    path.write_text("\n".join(lines) + "\n")


def test_hand_written_dump_shuffled_scaled_triclinic(tmp_path):
    p = native("3d-triclinic")

    def box(h):
        xy, xz, yz = h[0, 1], h[0, 2], h[1, 2]
        return [
            "ITEM: BOX BOUNDS xy xz yz pp pp pp",
            f"{num(min(0, xy, xz, xy + xz))} {num(h[0, 0] + max(0, xy, xz, xy + xz))} {num(xy)}",
            f"{num(min(0, yz))} {num(h[1, 1] + max(0, yz))} {num(xz)}",
            f"0.0 {num(h[2, 2])} {num(yz)}",
        ]

    path = tmp_path / "hand.dump"
    _hand_written_dump(p, path, box)
    (q,) = read_lammps_dump(path)
    # h s rounds once: positions equal to rounding, the packing the same to 1e-12
    assert_same_packing(p, q, exact_positions=False)
    # per-type sizes instead of the radius column
    small, large = float(p.radii.min()), float(p.radii.max())
    (t,) = read_lammps_dump(path, radii_by_type={1: small, "2": large})
    assert_same_packing(p, t, exact_positions=False)


def test_lammps_dump_orthogonal_origin_and_unwrapped(tmp_path):
    """A box that does not start at 0 and unwrapped coordinates (grains images away)."""
    p = native("3d")
    shift = np.array([-3.0, 2.0, 0.5])
    rng = np.random.default_rng(1)
    images = rng.integers(-2, 3, size=p.positions.shape)
    xu = p.positions + shift + images
    lines = ["ITEM: TIMESTEP", "0", "ITEM: NUMBER OF ATOMS", str(p.n), "ITEM: BOX BOUNDS pp pp pp"]
    lines += [f"{num(lo)} {num(lo + 1.0)}" for lo in shift]
    lines.append("ITEM: ATOMS id type xu yu zu diameter")
    for g in range(p.n):
        lines.append(
            f"{g + 1} 1 {num(xu[g, 0])} {num(xu[g, 1])} {num(xu[g, 2])} {num(2 * p.radii[g])}"
        )
    path = tmp_path / "u.dump"
    path.write_text("\n".join(lines) + "\n")
    (q,) = read_lammps_dump(path)
    assert_same_packing(p, q, exact_positions=False)


def test_lammps_data_atomic_style_with_type_map(tmp_path):
    p = native("2d")
    types = np.where(p.radii > p.radii.min(), 2, 1)
    lines = [
        "LAMMPS data",
        "",
        f"{p.n} atoms",
        "2 atom types",
        "",
        "0 1 xlo xhi",
        "0 1 ylo yhi",
        "-0.5 0.5 zlo zhi",
        "",
        "Masses",
        "",
        "1 1.0",
        "2 1.96",
        "",
        "Atoms # atomic",
        "",
    ]
    for g in range(p.n):
        lines.append(
            f"{g + 1} {types[g]} {num(p.positions[g, 0])} {num(p.positions[g, 1])} 0.0 0 0 0"
        )
    path = tmp_path / "atomic.data"
    path.write_text("\n".join(lines) + "\n")
    (q,) = read_lammps_data(path, diameters_by_type={1: 2 * p.radii.min(), 2: 2 * p.radii.max()})
    assert_same_packing(p, q)


# ----------------------------------------------------------------------------- GSD
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("precision", ["single", "double"])
def test_gsd_round_trip(tmp_path, kind, precision):
    p = native(kind)
    path = tmp_path / "p.gsd"
    gsd_files.write_gsd(path, [p, p], precision=precision)
    qs = gsd_files.read_gsd(path)
    assert len(qs) == 2
    for q in qs:
        assert_same_packing(p, q)
    with gsd_hoomd.open(str(path)) as traj:  # what HOOMD / OVITO see
        f = traj[1]
        assert f.configuration.dimensions == p.dim
        np.testing.assert_allclose(f.particles.diameter, 2 * p.radii, rtol=1e-7)
        np.testing.assert_array_equal(f.log["particles/vctg/rattler"], p.rattler)
        assert f.log["particles/vctg/grain_stress"].shape == (p.n, 3 if p.dim == 2 else 6)


def test_gsd_standard_chunks_of_a_cube_double_precision(tmp_path):
    """Without vctg's log chunks: HOOMD's centred box and positions alone, float64."""
    p = native("3d")
    path = tmp_path / "p.gsd"
    gsd_files.write_gsd(path, p, precision="double")
    (q,) = gsd_files.read_gsd(path, exact=False)
    assert_same_packing(p, q, exact_positions=False)


@pytest.mark.parametrize("kind", ["2d", "3d-triclinic"])
def test_gsd_written_by_gsd_alone(tmp_path, kind):
    """A file as HOOMD writes it (float32, typeid + per-type sizes, no diameter chunk):
    positions to float32 precision, the residual reported, relax=True re-balances."""
    p = native(kind)
    R = cell_matrix(p)
    f = gsd_hoomd.Frame()
    f.configuration.dimensions = p.dim
    if p.dim == 2:
        f.configuration.box = [R[0, 0], R[1, 1], 0.0, R[0, 1] / R[1, 1], 0.0, 0.0]
    else:
        f.configuration.box = [
            R[0, 0],
            R[1, 1],
            R[2, 2],
            R[0, 1] / R[1, 1],
            R[0, 2] / R[2, 2],
            R[1, 2] / R[2, 2],
        ]
    centred = p.positions - 0.5 * R.sum(axis=1)
    f.particles.N = p.n
    f.particles.position = np.column_stack([centred, np.zeros(p.n)]) if p.dim == 2 else centred
    f.particles.types = ["small", "large"]
    f.particles.typeid = (p.radii > p.radii.min()).astype(np.uint32)
    path = tmp_path / "hoomd.gsd"
    with gsd_hoomd.open(str(path), "w") as traj:
        traj.append(f)
    sizes = {"small": float(p.radii.min()), 1: float(p.radii.max())}  # by name or type id
    with pytest.warns(UnbalancedInputWarning):
        (q,) = gsd_files.read_gsd(path, radii_by_type=sizes)
    assert q.dim == p.dim
    np.testing.assert_allclose(q.positions, p.positions, atol=1e-6)
    assert 1e-9 < q.force_residual < 1e-2
    (r,) = gsd_files.read_gsd(path, radii_by_type=sizes, relax=True)
    assert r.converged and r.jammed and r.force_residual <= 1e-12
    np.testing.assert_allclose(r.positions, p.positions, atol=1e-5)


# ----------------------------------------------------------------------------- extxyz
@pytest.mark.parametrize("kind", KINDS)
def test_extxyz_round_trip(tmp_path, kind):
    p = native(kind)
    path = tmp_path / "p.xyz"
    extxyz.write_extxyz(path, [p, native("2d-rattler") if p.dim == 2 else p])
    qs = extxyz.read_extxyz(path)
    assert len(qs) == 2
    assert_same_packing(p, qs[0])
    atoms = ase_io.read(str(path), index=0)  # ASE parses what the writer wrote
    np.testing.assert_array_equal(atoms.arrays["radius"], p.radii)
    np.testing.assert_array_equal(atoms.arrays["grain_stress"].shape, (p.n, 3 if p.dim == 2 else 6))


@pytest.mark.parametrize("kind", ["2d", "3d-triclinic"])
def test_extxyz_written_by_ase(tmp_path, kind):
    """ASE's own writer (8 decimals): read back to that precision, per-species sizes,
    relax=True re-balances."""
    from ase import Atoms

    p = native(kind)
    h = np.zeros((3, 3))
    h[: p.dim, : p.dim] = cell_matrix(p)
    x = np.column_stack([p.positions, np.zeros(p.n)]) if p.dim == 2 else p.positions
    symbols = np.where(p.radii > p.radii.min(), "Cu", "Ni")
    atoms = Atoms(symbols=list(symbols), positions=x, cell=h.T, pbc=[True, True, p.dim == 3])
    path = tmp_path / "ase.xyz"
    ase_io.write(str(path), [atoms, atoms], format="extxyz")
    sizes = {"Ni": float(p.radii.min()), 29: float(p.radii.max())}  # symbol or number
    with pytest.warns(UnbalancedInputWarning):
        qs = extxyz.read_extxyz(path, radii_by_type=sizes)
    assert len(qs) == 2 and qs[0].dim == p.dim
    np.testing.assert_allclose(qs[0].positions, p.positions, atol=1e-8)
    (r,) = extxyz.read_extxyz(path, frames=0, radii_by_type=sizes, relax=True)
    assert r.converged and r.force_residual <= 1e-12


# ----------------------------------------------------------------------------- npz, csv, jax-md
@pytest.mark.parametrize("kind", KINDS)
def test_npz_round_trip_multiframe(tmp_path, kind):
    p = native(kind)
    path = tmp_path / "p.npz"
    np.savez(
        path, positions=np.stack([p.positions, p.positions]), radii=p.radii, cell=cell_matrix(p)
    )
    qs = read_npz(path)
    assert len(qs) == 2
    for q in qs:
        assert_same_packing(p, q)


def test_npz_of_a_saved_packing_loads_it(tmp_path):
    p = native("2d")
    p.save(tmp_path / "native.npz")
    (q,) = read_npz(tmp_path / "native.npz")
    np.testing.assert_array_equal(q.grain_stress, p.grain_stress)


def test_csv_round_trip(tmp_path):
    p = native("2d-shear")
    h = cell_matrix(p)
    rows = [f"{num(x)},{num(y)},{num(2 * r)}" for (x, y), r in zip(p.positions, p.radii)]
    cell_line = "# cell: " + " ".join(repr(float(v)) for v in h.reshape(-1))
    (tmp_path / "p.csv").write_text(
        "\n".join(["# photoelastic run 3", cell_line, "x,y,diameter"] + rows) + "\n"
    )
    (q,) = read_csv(tmp_path / "p.csv")
    assert_same_packing(p, q)


def test_jax_md_arrays_periodic_general_fractional():
    p = native("3d-triclinic")
    h = cell_matrix(p)
    s = Cell(h).reduced(p.positions)
    species = (p.radii > p.radii.min()).astype(np.int32)
    d = np.array([2 * p.radii.min(), 2 * p.radii.max()])
    sigma = 0.5 * (d[:, None] + d[None, :])  # jax-md's additive pair sigma
    q = packing_from_jax_md(s, h, species=species, sigma=sigma, fractional_coordinates=True)
    assert_same_packing(p, q, exact_positions=False)
    r = packing_from_jax_md(p.positions, h, species=species, diameters=d)
    assert_same_packing(p, r)


def test_jax_md_periodic_box_size_scalar_diameter():
    p = native("2d")
    q = packing_from_jax_md(p.positions, 1.0, diameter=2 * p.radii)
    assert_same_packing(p, q)


# ----------------------------------------------------------------------------- units, 2D as 3D
@pytest.mark.parametrize("kind", ["2d", "3d-triclinic"])
def test_box_side_not_one_and_length_scale(tmp_path, kind):
    """Lengths x 2.5: force moments unchanged, forces / 2.5, pressure / 2.5^d; reading with
    length_scale = 1/2.5 or unit_box=True gives the native packing back."""
    p = native(kind)
    s = 2.5
    big = packing_from_arrays(p.positions * s, p.radii * s, cell_matrix(p) * s)
    assert big.box == pytest.approx(s * p.box, rel=1e-15)
    np.testing.assert_allclose(
        big.grain_stress, p.grain_stress, rtol=0, atol=RTOL * np.abs(p.grain_stress).max()
    )
    assert big.pressure == pytest.approx(p.pressure / s**p.dim, rel=RTOL)
    np.testing.assert_allclose(
        big.contact_forces, p.contact_forces / s, rtol=0, atol=RTOL * np.abs(p.contact_forces).max()
    )
    path = tmp_path / "big.dump"
    write_lammps_dump(path, big)
    (back,) = read_lammps_dump(path, length_scale=1 / s)
    assert_same_packing(p, back, exact_positions=False)
    (unit,) = read_lammps_dump(path, unit_box=True)
    assert_same_packing(p, unit, exact_positions=False)


@pytest.mark.parametrize("third", ["zero", "unit", "tilted"])
def test_2d_stored_as_3d(third):
    p = native("2d-shear")
    h = np.zeros((3, 3))
    h[:2, :2] = cell_matrix(p)
    h[2, 2] = {"zero": 0.0, "unit": 1.0, "tilted": 1.0}[third]
    if third == "tilted":
        h[0, 2], h[1, 2] = 0.3, -0.2  # a tilted third vector does not change one layer
    x = np.column_stack([p.positions, np.full(p.n, 0.25)])
    q = packing_from_arrays(x, p.radii, h)
    assert_same_packing(p, q)


def test_force_network_of_a_read_packing_matches(tmp_path):
    """A measured network built from a packing read from a file gives its stresses."""
    p = native("3d")
    write_lammps_dump(tmp_path / "p.dump", p)
    (q,) = read_lammps_dump(tmp_path / "p.dump")
    net = ForceNetwork.from_packing(q)
    np.testing.assert_allclose(
        net.grain_stress, p.grain_stress, rtol=0, atol=RTOL * np.abs(p.grain_stress).max()
    )


def test_round_trip_agreement_numbers(tmp_path):
    """The measured agreement of each route (printed for the record with -s)."""
    rows = []
    for kind in KINDS:
        p = native(kind)
        write_lammps_dump(tmp_path / "a.dump", p)
        gsd_files.write_gsd(tmp_path / "a.gsd", p)
        extxyz.write_extxyz(tmp_path / "a.xyz", p)
        routes = {
            "lammps dump": read_lammps_dump(tmp_path / "a.dump")[0],
            "gsd": gsd_files.read_gsd(tmp_path / "a.gsd")[0],
            "extxyz": extxyz.read_extxyz(tmp_path / "a.xyz")[0],
        }
        for name, q in routes.items():
            a = agreement(p, q)
            rows.append((kind, name, a))
    for kind, name, a in rows:
        print(f"{kind:14s} {name:12s} " + " ".join(f"{k} {v:.2e}" for k, v in a.items()))
    assert max(max(a.values()) for _, _, a in rows) <= RTOL


def test_lammps_dump_general_triclinic_abc_origin(tmp_path):
    """``BOX BOUNDS abc origin`` (a rotated cell and an origin): the same packing, rotated."""
    p = native("3d-triclinic")
    c, s_ = np.cos(0.4), np.sin(0.4)
    rot = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    h = rot @ cell_matrix(p)
    origin = np.array([0.3, -1.0, 2.0])
    x = p.positions @ rot.T + origin
    lines = [
        "ITEM: TIMESTEP",
        "7",
        "ITEM: NUMBER OF ATOMS",
        str(p.n),
        "ITEM: BOX BOUNDS abc origin pp pp pp",
    ]
    lines += [" ".join(num(v) for v in list(h[:, k]) + [origin[k]]) for k in range(3)]
    lines.append("ITEM: ATOMS id x y z radius")
    lines += [
        f"{g + 1} {num(x[g, 0])} {num(x[g, 1])} {num(x[g, 2])} {num(p.radii[g])}"
        for g in range(p.n)
    ]
    path = tmp_path / "general.dump"
    path.write_text("\n".join(lines) + "\n")
    (q,) = read_lammps_dump(path)
    np.testing.assert_allclose(cell_matrix(q), h, atol=1e-15)
    np.testing.assert_array_equal(q.contacts, p.contacts)
    rotated = np.einsum("ia,gab,jb->gij", rot, p.grain_stress, rot)
    assert np.abs(q.grain_stress - rotated).max() <= RTOL * np.abs(p.grain_stress).max()
    assert q.pressure == pytest.approx(p.pressure, rel=RTOL)
