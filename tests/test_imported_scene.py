"""Packings made elsewhere through the one pipeline: a native ensemble exported to LAMMPS,
GSD, extended XYZ and npz files, read back by a scene's [ensemble] table (and by
``vctg measure``), gives the native data.npz and fit; bad files fail in one line and leave
nothing behind; the user's files are never written."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from vctg_sim.ensemble.jammed_ensemble import load_ensemble
from vctg_sim.formats import write_lammps_dump
from vctg_sim.scene import load_scene, parse_scene, run_scene

NATIVE = """
dim = 2
n = 64
phi = 0.88
packings = 4
q_max = 20.0
classes = ["isotropic", "square"]
"""

#: data.npz arrays that describe the packings' physics (the same on both routes)
SAME = (
    "packing_phi",
    "packing_z_minus_ziso",
    "packing_pressure",
    "packing_stress",
    "packing_fabric",
    "q",
    "C",
    "C_err",
    "fields",
    "ang",
    "rs_map",
    "pressure_corr_mean",
)


@pytest.fixture(scope="module")
def native(tmp_path_factory):
    root = tmp_path_factory.mktemp("native")
    (root / "native.toml").write_text(NATIVE)
    res = run_scene(load_scene(root / "native.toml"), root / "out", progress=False, figures=False)
    packings = list(load_ensemble(root / "out" / "ensemble"))
    return root, res, packings, np.load(root / "out" / "data.npz")


def _exported(root, packings, fmt):
    d = root / fmt
    d.mkdir(exist_ok=True)
    if fmt == "lammps-dump":
        for k, p in enumerate(packings):
            write_lammps_dump(d / f"p{k}.dump", [p])
        return "*.dump"
    if fmt == "multi-frame-dump":
        write_lammps_dump(d / "all.dump", packings)
        return "all.dump"
    if fmt == "gsd":
        from vctg_sim.formats import write_gsd

        write_gsd(d / "all.gsd", packings, precision="double")
        return "all.gsd"
    if fmt == "extxyz":
        from vctg_sim.formats import write_extxyz

        write_extxyz(d / "all.xyz", packings)
        return "all.xyz"
    for k, p in enumerate(packings):
        np.savez(d / f"p{k}.npz", positions=p.positions, radii=p.radii, box=p.box)
    return "*.npz"


def _scene(root, fmt, pattern):
    return f"""
dim = 2
n = 64
packings = 4
q_max = 20.0
classes = ["isotropic", "square"]
[ensemble]
files = ["{fmt}/{pattern}"]
"""


@pytest.mark.parametrize("fmt", ["lammps-dump", "multi-frame-dump", "gsd", "extxyz", "npz"])
def test_imported_ensemble_gives_the_native_data_and_fit(native, fmt):
    if fmt == "gsd":
        pytest.importorskip("gsd")
    if fmt == "extxyz":
        pytest.importorskip("ase")
    root, res, packings, data = native
    pattern = _exported(root, packings, fmt)
    sources = sorted(p.stat().st_mtime_ns for p in (root / fmt).iterdir())
    (root / f"{fmt}.toml").write_text(_scene(root, fmt, pattern))
    out = root / f"out-{fmt}"
    got = run_scene(load_scene(root / f"{fmt}.toml"), out, progress=False, figures=False)
    imp = np.load(out / "data.npz")
    for k in SAME:
        # relative to the array's scale (entries that vanish by symmetry are ~1e-19)
        a, b = imp[k], data[k]
        assert np.array_equal(np.isnan(a), np.isnan(b)), k  # empty angular bins are NaN
        assert np.nanmax(np.abs(a - b)) <= 1e-12 * np.nanmax(np.abs(b)), k
    a, b = res["fit"], got["fit"]
    assert a["selected"] == b["selected"]
    for name, fa in a["fits"].items():
        for par, pa in fa["params"].items():
            pb = b["fits"][name]["params"][par]
            assert pb["value"] == pytest.approx(pa["value"], rel=1e-8), (name, par)
    # the user's files were only read
    assert sorted(p.stat().st_mtime_ns for p in (root / fmt).iterdir()) == sources
    # a rerun reuses the imported packings and writes the same fit.json
    before = (out / "fit.json").read_bytes()
    run_scene(load_scene(root / f"{fmt}.toml"), out, progress=False, figures=False)
    assert (out / "fit.json").read_bytes() == before


def test_bad_file_fails_in_one_line_and_leaves_nothing(native, tmp_path):
    root, _, packings, _ = native
    d = tmp_path / "bad"
    d.mkdir()
    write_lammps_dump(d / "a.dump", [packings[0]])
    text = (d / "a.dump").read_text().splitlines()
    (d / "b.dump").write_text("\n".join(text[: len(text) // 2]) + "\n")  # truncated
    (tmp_path / "s.toml").write_text(_scene(tmp_path, "bad", "*.dump"))
    with pytest.raises(ValueError, match="b.dump"):
        run_scene(load_scene(tmp_path / "s.toml"), tmp_path / "out", progress=False, figures=False)
    assert not (tmp_path / "out" / "ensemble" / "manifest.json").exists()


def test_an_imported_scene_refuses_phi_and_a_jammed_folder(native, tmp_path):
    root, _, packings, _ = native
    with pytest.raises(ValueError, match="'phi' is not used with \\[ensemble\\]"):
        parse_scene({"dim": 2, "n": 64, "packings": 4, "phi": 0.88, "ensemble": {"files": ["x"]}})
    pattern = _exported(root, packings, "npz")
    (root / "into-native.toml").write_text(_scene(root, "npz", pattern))
    with pytest.raises(ValueError, match="holds another ensemble"):
        run_scene(load_scene(root / "into-native.toml"), root / "out", progress=False)


def test_vctg_measure_cli(native, tmp_path):
    root, res, packings, data = native
    pattern = _exported(root, packings, "lammps-dump")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vctg_sim.cli",
            "measure",
            str(root / "lammps-dump" / pattern),
            "--out",
            str(tmp_path / "m"),
            "--classes",
            "isotropic,square",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode in (0, 1), r.stderr
    fit = json.loads((tmp_path / "m" / "fit.json").read_text())
    assert fit["fit"]["selected"] == res["fit"]["selected"]
    r = subprocess.run(
        [sys.executable, "-m", "vctg_sim.cli", "measure", str(tmp_path / "nothing*.dump")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "matches no file" in r.stderr
