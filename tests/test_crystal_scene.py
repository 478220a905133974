"""Crystal scenes ([crystal]): the parser's rules, the crystal ensemble (per packing seed,
resumable) and one tiny crystal scene end to end through run_scene."""

import json

import numpy as np
import pytest

from vctg_sim.ensemble.jammed_ensemble import load_ensemble, make_ensemble, packing_seed
from vctg_sim.packing import LATTICES, jam_crystal, rotation_matrix
from vctg_sim.scene.run import run_scene
from vctg_sim.scene.schema import SceneError, parse_scene

BASE = {"dim": 2, "phi": 0.95, "packings": 3}
TRI = {"lattice": "triangular", "cells": [8, 5]}


def _scene(crystal=None, **top):
    return parse_scene({**BASE, **top, "crystal": {**TRI, **(crystal or {})}}, name="c")


def test_n_follows_from_the_crystal():
    s = _scene({"vacancies": 0.05})
    assert s.n == 80 - round(0.05 * 80) and s.crystal["cells"] == [8, 5]
    assert _scene(n=80, crystal={}).n == 80
    assert s.expected_class == "isotropic"
    assert _scene({"cells": 6}).crystal["cells"] == [6, 6]
    assert "crystal" not in parse_scene({**BASE, "n": 64}, name="c").to_dict()


@pytest.mark.parametrize(
    "top,crystal,key",
    [
        ({"n": 81}, {}, "'n'"),
        ({"dim": 3, "phi": 0.78}, {}, "'crystal.lattice'"),
        ({}, {"lattice": "hcp"}, "'crystal.lattice'"),
        ({"A_G": 0.01}, {}, "'A_G'"),
        ({"phi": 0.9}, {}, "'phi'"),  # below the triangular contact fraction 0.907
        ({}, {"cells": 0}, "'crystal.cells'"),
        ({}, {"cells": [8, 5, 2]}, "'crystal.cells'"),
        ({}, {"delta": 0.6}, "'crystal.delta'"),
        ({}, {"vacancies": 1.0}, "'crystal.vacancies'"),
        ({}, {"rotation": "sideways"}, "'crystal.rotation'"),
        ({}, {"rotation": [0.1, 0.2, 0.3]}, "'crystal.rotation'"),
        ({}, {"latice": "fcc"}, "'crystal.latice'"),
        ({"shear": {"gamma": 0.01}}, {}, "[shear]"),
        ({"aspect": 1.2}, {}, "'aspect'"),
    ],
)
def test_crystal_scene_errors_name_the_key(top, crystal, key):
    with pytest.raises(SceneError) as exc:
        _scene(crystal, **top)
    msg = str(exc.value)
    assert key in msg and "\n" not in msg, msg


def test_missing_phi_and_ensemble_with_crystal_are_refused():
    with pytest.raises(SceneError, match="'phi'"):
        parse_scene({"dim": 2, "packings": 3, "crystal": TRI})
    with pytest.raises(SceneError, match=r"\[ensemble\]"):
        parse_scene({**BASE, "crystal": TRI, "ensemble": {"files": ["x/*.gsd"]}})


def test_random_scene_rotation_is_one_draw_of_the_seed():
    a = _scene({"rotation": "random"}, seed=4).crystal_protocol()["rotation"]
    b = _scene({"rotation": "random"}, seed=4).crystal_protocol()["rotation"]
    c = _scene({"rotation": "random"}, seed=5).crystal_protocol()["rotation"]
    R = np.array(a)
    assert a == b and a != c
    np.testing.assert_allclose(R @ R.T, np.eye(2), atol=1e-15)
    assert _scene({"rotation": 0.2}).crystal_protocol()["rotation"] == 0.2
    assert _scene().crystal_protocol()["rotation"] is None


def test_crystal_ensemble_per_packing_seed_and_resumable(tmp_path):
    crystal = {**TRI, "delta": 0.03, "rotation": "random"}
    kw = dict(n_packings=3, base_seed=2, out_dir=tmp_path, workers=1, progress=False)
    er = make_ensemble(2, 80, phi=0.95, crystal=crystal, **kw)
    assert er.computed == [0, 1, 2] and er.jammed == [0, 1, 2]
    pk = list(load_ensemble(tmp_path))
    for k, p in enumerate(pk):  # each packing is jam_crystal of its own seed
        ref = jam_crystal(
            "triangular", (8, 5), 0.95, delta=0.03, rotation="random", seed=packing_seed(2, k)
        )
        np.testing.assert_array_equal(p.positions, ref.positions)
        np.testing.assert_array_equal(p.cell, ref.cell)
        assert p.crystal == json.loads(json.dumps(ref.crystal))
    assert not np.array_equal(pk[0].cell, pk[1].cell)  # "random": one orientation per packing
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["jam_params"]["crystal"]["lattice"] == "triangular"
    again = make_ensemble(2, 80, phi=0.95, crystal=crystal, **kw)
    assert again.skipped == [0, 1, 2] and again.computed == []
    with pytest.raises(ValueError, match="different parameters"):
        make_ensemble(2, 80, phi=0.95, crystal={**crystal, "delta": 0.04}, **kw)


@pytest.mark.parametrize(
    "kw,arg",
    [
        (dict(n=81), "n = 81"),
        (dict(A_G=0.01, phi=None), "phi"),
        (dict(crystal={"lattice": "triangular"}), "crystal"),
        (dict(crystal={**TRI, "colour": 1}), "unknown"),
        (dict(crystal={**TRI, "delta": -1}), "delta"),
    ],
)
def test_crystal_ensemble_bad_arguments(tmp_path, kw, arg):
    args = dict(dim=2, n=80, phi=0.95, crystal=TRI)
    args.update(kw)
    with pytest.raises(ValueError, match=arg):
        make_ensemble(out_dir=tmp_path, progress=False, workers=1, **args)
    assert not (tmp_path / "manifest.json").exists()


def test_tiny_crystal_scene_end_to_end(tmp_path):
    scene = parse_scene(
        {
            "dim": 2,
            "phi": 0.96,
            "packings": 4,
            "workers": 1,
            "measure": ["correlations", "hessian"],
            "classes": ["isotropic", "square"],
            "crystal": {"lattice": "square_binary", "cells": 8, "delta": 0.03, "rotation": 0.3},
        },
        name="tiny",
    )
    res = run_scene(scene, tmp_path / "out", progress=False, figures=False)
    c = res["crystal"]
    assert c["expected_class"] == "square" and c["n"] == 128 and c["lattice"] == "square_binary"
    assert c["selected"] == res["fit"]["selected"]
    R = rotation_matrix(0.3, 2)
    np.testing.assert_allclose(c["rotation_matrix"], R, rtol=0, atol=0)
    # the rotated square class was fitted and its orientation compared with the crystal's
    assert [o["class"] for o in c["orientation"]] == ["square_rotated"]
    assert 0.0 <= c["orientation"][0]["difference"] <= np.pi / 8
    # the mechanical tensor turned back into the crystal frame has the square form
    M = np.array(c["mechanical_voigt"]["crystal_frame"])
    assert abs(M[0, 0] - M[1, 1]) < 0.1 * M[0, 0] and abs(M[0, 2]) < 0.1 * M[0, 0]
    pk = list(load_ensemble(tmp_path / "out" / "ensemble"))
    h0 = np.diag([8.0, 8.0]) / 8.0
    for p in pk:
        np.testing.assert_allclose(p.cell, R @ h0, rtol=0, atol=1e-15)
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Crystal" in report and "Expected class **square**" in report
    assert "orientation of square_rotated" in report
    fit_json = (tmp_path / "out" / "fit.json").read_bytes()
    again = run_scene(scene, tmp_path / "out", progress=False, figures=False)
    assert again["ensemble_jammed_now"] == [] and len(again["ensemble_reused"]) == 4
    assert (tmp_path / "out" / "fit.json").read_bytes() == fit_json
    assert LATTICES["square_binary"].expected_class == "square"
