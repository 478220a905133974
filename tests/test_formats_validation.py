"""vctg_sim.formats: every bad input gives a one-line message naming the file (and frame)
or argument and what to do, or a recorded warning."""

import functools

import numpy as np
import pytest

from vctg_sim.formats import (
    cell_matrix,
    packing_from_arrays,
    packing_from_jax_md,
    read_csv,
    read_lammps_data,
    read_lammps_dump,
    read_npz,
    write_lammps_dump,
)
from vctg_sim.formats.validate import UnbalancedInputWarning
from vctg_sim.packing import ImplausibleInputWarning, jam

gsd_files = pytest.importorskip("vctg_sim.formats.gsd_files")
extxyz = pytest.importorskip("vctg_sim.formats.extxyz")


@functools.cache
def native(dim):
    return jam(2, 64, phi=0.88, seed=1) if dim == 2 else jam(3, 64, phi=0.70, seed=1)


def one_line(excinfo, *names):
    """The message is one line and names ``names`` (file, frame, argument)."""
    msg = str(excinfo.value)
    assert "\n" not in msg, msg
    for name in names:
        assert str(name) in msg, (name, msg)
    return msg


def dump_of(p, tmp_path, name="p.dump"):
    path = tmp_path / name
    write_lammps_dump(path, p)
    return path


# ----------------------------------------------------------------------------- array checks
@pytest.mark.parametrize(
    "bad, match",
    [
        ("nan_position", "positions contain NaN or inf"),
        ("inf_radius", "radii must be finite and > 0"),
        ("zero_radius", "radii must be finite and > 0"),
        ("negative_radius", "radii must be finite and > 0"),
        ("short_radii", "radii must have shape"),
        ("one_column", "positions must have shape"),
    ],
)
def test_array_values(bad, match):
    p = native(2)
    x, r = p.positions.copy(), p.radii.copy()
    if bad == "nan_position":
        x[7, 1] = np.nan
    elif bad == "inf_radius":
        r[3] = np.inf
    elif bad == "zero_radius":
        r[3] = 0.0
    elif bad == "negative_radius":
        r[3] = -0.01
    elif bad == "short_radii":
        r = r[:-1]
    elif bad == "one_column":
        x = x[:, :1]
    with pytest.raises(ValueError, match=match) as e:
        packing_from_arrays(x, r, 1.0, source="input.npz frame 3")
    one_line(e, "input.npz frame 3")


@pytest.mark.parametrize(
    "cell, match",
    [
        (None, "no periodic cell given"),
        ([[1.0, 0.0], [0.0, -1.0]], "det h"),
        ([[1.0, np.nan], [0.0, 1.0]], "NaN or inf"),
        (np.ones((2, 3)), "cell must be a side L"),
        (np.eye(3), "positions are 2D but the cell is 3D"),
    ],
)
def test_cell_checks(cell, match):
    p = native(2)
    with pytest.raises(ValueError, match=match) as e:
        packing_from_arrays(p.positions, p.radii, cell, source="cellcheck")
    one_line(e, "cellcheck")


def test_dimension_mismatches():
    p3, p2 = native(3), native(2)
    with pytest.raises(ValueError, match="positions are 3D") as e:
        packing_from_arrays(p3.positions, p3.radii, [1.0, 1.0], source="a")
    one_line(e, "a")
    with pytest.raises(ValueError, match="dim=2 requested but the third coordinate varies") as e:
        packing_from_arrays(p3.positions, p3.radii, 1.0, dim=2, source="b")
    one_line(e, "b")
    with pytest.raises(ValueError, match="dim=3 requested") as e:
        packing_from_arrays(p2.positions, p2.radii, 1.0, dim=3, source="c")
    one_line(e, "c")
    flat = np.column_stack([p2.positions, np.zeros(p2.n)])
    h = np.eye(3)
    h[2, 0] = 0.1  # the first cell vector leaves the plane of the layer
    with pytest.raises(ValueError, match="leave the xy plane") as e:
        packing_from_arrays(flat, p2.radii, h, source="d")
    one_line(e, "d")


def test_outside_the_cell_policies():
    p = native(2)
    x = p.positions.copy()
    x[5] += [1.0, -2.0]
    q = packing_from_arrays(x, p.radii, 1.0)  # wrap (default): the same packing
    np.testing.assert_array_equal(q.contacts, p.contacts)
    with pytest.warns(UserWarning, match="1 of 64 grains lie outside the cell"):
        packing_from_arrays(x, p.radii, 1.0, outside="warn", source="w")
    with pytest.raises(ValueError, match="grain 5 at reduced coordinates") as e:
        packing_from_arrays(x, p.radii, 1.0, outside="refuse", source="r")
    one_line(e, "r", "outside='wrap'")
    with pytest.raises(ValueError, match="outside must be one of") as e:
        packing_from_arrays(x, p.radii, 1.0, outside="clip", source="o")


def test_overlaps_implausible_for_the_potential():
    p = native(2)
    with pytest.raises(ValueError, match="max_overlap") as e:
        packing_from_arrays(p.positions, 2 * p.radii, 1.0, source="diameters.csv frame 0")
    one_line(e, "diameters.csv frame 0", "radii are radii")
    with pytest.warns(ImplausibleInputWarning, match="on average"):
        packing_from_arrays(
            p.positions, 1.2 * p.radii, 1.0, max_overlap=None, max_residual=1e3, source="squeezed"
        )


def test_no_contact_network_warns():
    p = native(2)
    with pytest.warns(ImplausibleInputWarning, match="all 64 grains are rattlers"):
        q = packing_from_arrays(p.positions, 0.5 * p.radii, 1.0, source="halved")
    assert q.rattler.all() and not q.jammed


def test_unbalanced_packing_warns_refuses_or_relaxes():
    p = native(3)
    x = p.positions + 1e-5 * np.random.default_rng(2).standard_normal(p.positions.shape)
    with pytest.warns(UnbalancedInputWarning, match="force residual .* > ftol") as rec:
        q = packing_from_arrays(x, p.radii, 1.0, source="md.dump frame 2")
    assert "md.dump frame 2" in str(rec[0].message) and not q.converged and not q.jammed
    with pytest.raises(ValueError, match="not mechanically balanced") as e:
        packing_from_arrays(x, p.radii, 1.0, max_residual=1e-6, source="md.dump frame 2")
    one_line(e, "md.dump frame 2", "relax=True", "worst grain")
    r = packing_from_arrays(x, p.radii, 1.0, relax=True, max_residual=1e-10)
    assert r.converged and r.jammed


def test_too_few_grains_for_the_box():
    x = np.array([[0.1, 0.1], [0.6, 0.6], [0.3, 0.8]])
    with pytest.raises(ValueError, match="tiny: .*box/2") as e:
        packing_from_arrays(x, [0.3, 0.3, 0.3], 1.0, source="tiny")
    one_line(e, "tiny")


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(length_scale=0.0), "length_scale must be a finite number > 0"),
        (dict(length_scale=2.0, unit_box=True), "not both"),
        (dict(ftol=-1.0), "ftol must be"),
        (dict(method="newton"), "method must be one of"),
        (dict(max_residual=np.nan), "max_residual must be"),
        (dict(dim=4), "dim must be None, 2 or 3"),
    ],
)
def test_bad_options(kw, match):
    p = native(2)
    with pytest.raises(ValueError, match=match) as e:
        packing_from_arrays(p.positions, p.radii, 1.0, source="opts", **kw)
    one_line(e, "opts")


def test_jax_md_size_arguments():
    p = native(2)
    with pytest.raises(ValueError, match="exactly one of diameters") as e:
        packing_from_jax_md(p.positions, 1.0)
    one_line(e, "jax-md arrays")
    with pytest.raises(ValueError, match="not additive"):
        packing_from_jax_md(
            p.positions, 1.0, species=np.zeros(p.n, int), sigma=[[1.0, 1.5], [1.5, 1.4]]
        )
    with pytest.raises(ValueError, match="species must be"):
        packing_from_jax_md(p.positions, 1.0, species=np.full(p.n, 2), diameters=[0.1, 0.14])


# ----------------------------------------------------------------------------- LAMMPS files
def test_dump_truncated(tmp_path):
    path = dump_of(native(2), tmp_path)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-3]) + "\n")
    with pytest.raises(ValueError, match="fewer rows than NUMBER OF ATOMS") as e:
        read_lammps_dump(path)
    one_line(e, path)


def test_dump_not_a_dump(tmp_path):
    path = tmp_path / "x.dump"
    path.write_text("hello\nworld\n")
    with pytest.raises(ValueError, match="expected an 'ITEM:' line") as e:
        read_lammps_dump(path)
    one_line(e, path, "line 1")


def test_dump_without_sizes_and_unknown_type(tmp_path):
    p = native(2)
    path = dump_of(p, tmp_path)
    text = path.read_text().replace(" radius ", " c_r ")
    path.write_text(text)
    with pytest.raises(ValueError, match="no grain sizes") as e:
        read_lammps_dump(path)
    one_line(e, path, "frame 0", "radii_by_type")
    with pytest.raises(ValueError, match="type '2' has no size") as e:
        read_lammps_dump(path, radii_by_type={1: 0.05})
    one_line(e, path, "frame 0")


def test_dump_non_periodic_boundary(tmp_path):
    path = dump_of(native(3), tmp_path)
    path.write_text(path.read_text().replace("BOX BOUNDS pp pp pp", "BOX BOUNDS pp pp fm"))
    with pytest.raises(ValueError, match="not periodic along z") as e:
        read_lammps_dump(path)
    one_line(e, path, "frame 0")
    # a 2D dump's z flags do not matter
    path2 = dump_of(native(2), tmp_path, "p2.dump")
    path2.write_text(path2.read_text().replace("BOX BOUNDS pp pp pp", "BOX BOUNDS pp pp ff"))
    (q,) = read_lammps_dump(path2)
    assert q.dim == 2


def test_dump_without_coordinates_and_duplicate_ids(tmp_path):
    path = dump_of(native(2), tmp_path)
    text = path.read_text()
    path.write_text(text.replace("id type x y z", "id type a b c"))
    with pytest.raises(ValueError, match="no coordinate columns") as e:
        read_lammps_dump(path)
    one_line(e, path)
    lines = text.splitlines()
    lines[-1] = "1" + lines[-1][lines[-1].index(" ") :]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="duplicate atom ids") as e:
        read_lammps_dump(path)
    one_line(e, path)


def test_dump_frame_selection_out_of_range(tmp_path):
    path = dump_of(native(2), tmp_path)
    with pytest.raises(ValueError, match="does not select") as e:
        read_lammps_dump(path, frames=3)
    one_line(e, path)


def test_data_file_errors(tmp_path):
    path = tmp_path / "bad.data"
    path.write_text("title\n\n2 atoms\n0 1 xlo xhi\n0 1 ylo yhi\n")
    with pytest.raises(ValueError, match="no Atoms section") as e:
        read_lammps_data(path)
    one_line(e, path)
    path.write_text(
        "title\n\n3 atoms\n0 1 xlo xhi\n0 1 ylo yhi\n-0.5 0.5 zlo zhi\n\n"
        "Atoms # sphere\n\n1 1 0.1 1 0.1 0.1 0\n2 1 0.1 1 0.5 0.5 0\n"
    )
    with pytest.raises(ValueError, match="has 2 rows but the header says 3") as e:
        read_lammps_data(path)
    one_line(e, path)
    path.write_text(
        "title\n\n2 atoms\n0 1 xlo xhi\n0 1 ylo yhi\n-0.5 0.5 zlo zhi\n\n"
        "Atoms # ellipsoid\n\n1 1 1 1 0.1 0.1 0\n2 1 1 1 0.5 0.5 0\n"
    )
    with pytest.raises(ValueError, match="atom style 'ellipsoid' is not supported") as e:
        read_lammps_data(path)
    one_line(e, path)
    path.write_text(
        "title\n\n2 atoms\n0 1 xlo xhi\n0 1 ylo yhi\n-0.5 0.5 zlo zhi\n\n"
        "Atoms # sphere\n\n1 1 0.0 1 0.1 0.1 0\n2 1 0.2 1 0.5 0.5 0\n"
    )
    with pytest.raises(ValueError, match="point particle") as e:
        read_lammps_data(path)
    one_line(e, path, "frame 0")


# ------------------------------------------------------------------------- GSD, extxyz, npz, csv
def test_gsd_without_diameter_chunk(tmp_path):
    import gsd.hoomd

    p = native(2)
    f = gsd.hoomd.Frame()
    f.configuration.box = [1, 1, 0, 0, 0, 0]
    f.configuration.dimensions = 2
    f.particles.N = p.n
    f.particles.position = np.column_stack([p.positions - 0.5, np.zeros(p.n)])
    path = tmp_path / "nod.gsd"
    with gsd.hoomd.open(str(path), "w") as t:
        t.append(f)
    with pytest.raises(ValueError, match="no grain sizes") as e:
        gsd_files.read_gsd(path)
    one_line(e, path, "frame 0")


def test_gsd_not_a_gsd_file(tmp_path):
    path = tmp_path / "x.gsd"
    path.write_text("not gsd")
    with pytest.raises(ValueError, match="not a readable HOOMD GSD file") as e:
        gsd_files.read_gsd(path)
    one_line(e, path)


def test_extxyz_without_lattice(tmp_path):
    path = tmp_path / "nolat.xyz"
    path.write_text("2\nProperties=species:S:1:pos:R:3:radius:R:1\nH 0 0 0 0.1\nH 0.5 0.5 0 0.1\n")
    with pytest.raises(ValueError, match="no Lattice") as e:
        extxyz.read_extxyz(path)
    one_line(e, path, "frame 0")


def test_extxyz_non_periodic_axis(tmp_path):
    p = native(3)
    path = tmp_path / "p.xyz"
    extxyz.write_extxyz(path, p)
    path.write_text(path.read_text().replace('pbc="T T T"', 'pbc="T F T"'))
    with pytest.raises(ValueError, match="not periodic along y") as e:
        extxyz.read_extxyz(path)
    one_line(e, path, "frame 0")


def test_npz_missing_keys(tmp_path):
    path = tmp_path / "x.npz"
    np.savez(path, coords=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="needs positions") as e:
        read_npz(path)
    one_line(e, path)


def test_csv_errors(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("a,b,radius\n0.1,0.2,0.05\n")
    with pytest.raises(ValueError, match="the header must name the columns x, y") as e:
        read_csv(path, cell=1.0)
    one_line(e, path, "line 1")
    path.write_text("x,y,radius\n0.1,0.2,0.05\n0.4,0.5\n")
    with pytest.raises(ValueError, match="2 values but the header has 3") as e:
        read_csv(path, cell=1.0)
    one_line(e, path, "line 3")
    path.write_text("x,y,radius\n0.1,0.2,0.05\n0.6,0.7,0.05\n")
    with pytest.raises(ValueError, match="no periodic cell given") as e:
        read_csv(path)
    one_line(e, path)


def test_missing_optional_package_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setattr(gsd_files, "gsd_hoomd", None)
    monkeypatch.setattr(extxyz, "ase_io", None)
    for call in (
        lambda: gsd_files.read_gsd(tmp_path / "a.gsd"),
        lambda: gsd_files.write_gsd(tmp_path / "a.gsd", native(2)),
        lambda: extxyz.read_extxyz(tmp_path / "a.xyz"),
    ):
        with pytest.raises(ImportError, match=r'pip install "vctg\[io\]"') as e:
            call()
        one_line(e)


def test_cell_matrix_and_source_default():
    p = native(2)
    np.testing.assert_array_equal(cell_matrix(p), np.eye(2))
    with pytest.raises(ValueError, match="^arrays: "):
        packing_from_arrays(p.positions, -p.radii, 1.0)
