"""The scene schema (vctg_sim.scene.schema): one table of keys from which the parser, the
Scene defaults, the reference and the template are all generated -- and the shipped scenes
parse to exactly what the parser before the table gave."""

from __future__ import annotations

import math
import tomllib
import warnings
from pathlib import Path

import pytest

from vctg_sim.scene.run import shipped_scenes
from vctg_sim.scene.schema import (
    KEYS,
    RENAMED_KEYS,
    REQUIRED,
    Rule,
    Scene,
    SceneError,
    key_default,
    load_scene,
    parse_scene,
    scene_reference_markdown,
    scene_template,
)

#: ``Scene.to_dict()`` (without ``source``) of every shipped scene and of a minimal scene per
#: dim, as the hand-written parser that preceded the schema table returned them (captured
#: from it on the scene files as they were then, ``correlations.protocol`` included);
#: ``correlation_protocol`` is the old name of ``estimator``
FROZEN = {
    "3d_classes": {
        "name": "3d-classes",
        "dim": 3,
        "n": 1024,
        "phi": 0.69,
        "A_G": None,
        "packings": 6,
        "seed": 0,
        "measure": ["correlations", "hessian"],
        "q_max": 18.84955592153876,
        "classes": ["isotropic", "cubic", "hexagonal", "tetragonal"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 18,
        "n_phi": 36,
        "correlation_protocol": "force_balanced",
        "leak": "model",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    "default": {
        "name": "default",
        "dim": 2,
        "n": 1024,
        "phi": 0.88,
        "A_G": None,
        "packings": 16,
        "seed": 0,
        "measure": ["correlations", "response"],
        "q_max": 50.0,
        "classes": ["isotropic", "square", "rectangular"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 36,
        "n_phi": None,
        "correlation_protocol": "force_balanced",
        "leak": "model",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    "paper/2d_AG1.04e-4": {
        "name": "paper-2d-AG1.04e-4",
        "dim": 2,
        "n": 8192,
        "phi": None,
        "A_G": 0.000104,
        "packings": 10,
        "seed": 0,
        "measure": ["correlations"],
        "q_max": 50.26548245743669,
        "classes": ["isotropic"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 36,
        "n_phi": None,
        "correlation_protocol": "paper",
        "leak": "ignore",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    "paper/2d_AG1.05e-4": {
        "name": "paper-2d-AG1.05e-4",
        "dim": 2,
        "n": 8192,
        "phi": None,
        "A_G": 0.000105,
        "packings": 10,
        "seed": 0,
        "measure": ["correlations", "response"],
        "q_max": 50.26548245743669,
        "classes": ["isotropic"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 36,
        "n_phi": None,
        "correlation_protocol": "paper",
        "leak": "ignore",
        "response": {
            "force": 0.001,
            "max_centres": 4,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    "paper/2d_AG1.06e-4": {
        "name": "paper-2d-AG1.06e-4",
        "dim": 2,
        "n": 8192,
        "phi": None,
        "A_G": 0.000106,
        "packings": 10,
        "seed": 0,
        "measure": ["correlations"],
        "q_max": 50.26548245743669,
        "classes": ["isotropic"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 36,
        "n_phi": None,
        "correlation_protocol": "paper",
        "leak": "ignore",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    "paper/2d_AG1.07e-4": {
        "name": "paper-2d-AG1.07e-4",
        "dim": 2,
        "n": 8192,
        "phi": None,
        "A_G": 0.000107,
        "packings": 10,
        "seed": 0,
        "measure": ["correlations", "response"],
        "q_max": 50.26548245743669,
        "classes": ["isotropic"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 36,
        "n_phi": None,
        "correlation_protocol": "paper",
        "leak": "ignore",
        "response": {
            "force": 0.001,
            "max_centres": 4,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    "paper/3d_AG2.44e-5": {
        "name": "paper-3d-AG2.44e-5",
        "dim": 3,
        "n": 8192,
        "phi": 0.6588,
        "A_G": None,
        "packings": 6,
        "seed": 0,
        "measure": ["correlations"],
        "q_max": 31.41592653589793,
        "classes": ["isotropic"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 18,
        "n_phi": 36,
        "correlation_protocol": "paper",
        "leak": "ignore",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    "paper/3d_AG2.56e-5": {
        "name": "paper-3d-AG2.56e-5",
        "dim": 3,
        "n": 8192,
        "phi": 0.6912,
        "A_G": None,
        "packings": 6,
        "seed": 0,
        "measure": ["correlations"],
        "q_max": 31.41592653589793,
        "classes": ["isotropic"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 18,
        "n_phi": 36,
        "correlation_protocol": "paper",
        "leak": "ignore",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    # crystal scenes ([crystal]): n follows from the lattice
    "crystal_bcc": {
        "name": "crystal_bcc",
        "dim": 3,
        "n": 686,
        "phi": 0.77,
        "A_G": None,
        "packings": 12,
        "seed": 0,
        "measure": ["correlations", "hessian"],
        "q_max": 12.566370614359172,
        "classes": ["isotropic", "cubic", "tetragonal"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 18,
        "n_phi": 36,
        "estimator": "force_balanced",
        "leak": "model",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "crystal": {
            "lattice": "bcc",
            "cells": [7, 7, 7],
            "delta": 0.03,
            "rotation": "none",
            "vacancies": 0.0,
            "displacement": 0.0,
        },
        "screening": "off",
    },
    "crystal_fcc": {
        "name": "crystal_fcc",
        "dim": 3,
        "n": 864,
        "phi": 0.78,
        "A_G": None,
        "packings": 12,
        "seed": 0,
        "measure": ["correlations", "hessian"],
        "q_max": 12.566370614359172,
        "classes": ["isotropic", "cubic", "tetragonal"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 18,
        "n_phi": 36,
        "estimator": "force_balanced",
        "leak": "model",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "crystal": {
            "lattice": "fcc",
            "cells": [6, 6, 6],
            "delta": 0.03,
            "rotation": "none",
            "vacancies": 0.0,
            "displacement": 0.0,
        },
        "screening": "off",
    },
    "crystal_square": {
        "name": "crystal_square",
        "dim": 2,
        "n": 648,
        "phi": 0.96,
        "A_G": None,
        "packings": 24,
        "seed": 0,
        "measure": ["correlations", "hessian"],
        "q_max": 37.69911184307752,
        "classes": ["isotropic", "square", "rectangular"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 36,
        "n_phi": None,
        "estimator": "force_balanced",
        "leak": "model",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "crystal": {
            "lattice": "square_binary",
            "cells": [18, 18],
            "delta": 0.03,
            "rotation": 0.3,
            "vacancies": 0.0,
            "displacement": 0.0,
        },
        "screening": "off",
    },
    "crystal_triangular": {
        "name": "crystal_triangular",
        "dim": 2,
        "n": 672,
        "phi": 0.95,
        "A_G": None,
        "packings": 24,
        "seed": 0,
        "measure": ["correlations", "hessian"],
        "q_max": 37.69911184307752,
        "classes": ["isotropic", "square", "rectangular"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 36,
        "n_phi": None,
        "estimator": "force_balanced",
        "leak": "model",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "crystal": {
            "lattice": "triangular",
            "cells": [24, 14],
            "delta": 0.03,
            "rotation": "random",
            "vacancies": 0.0,
            "displacement": 0.0,
        },
        "screening": "off",
    },
    "<minimal 2D n=128>": {
        "name": "minimal",
        "dim": 2,
        "n": 128,
        "phi": 0.88,
        "A_G": None,
        "packings": 2,
        "seed": 0,
        "measure": ["correlations"],
        "q_max": 18.84955592153876,
        "classes": ["isotropic"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 36,
        "n_phi": None,
        "correlation_protocol": "force_balanced",
        "leak": "model",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
    "<minimal 3D n=128>": {
        "name": "minimal",
        "dim": 3,
        "n": 128,
        "phi": 0.69,
        "A_G": None,
        "packings": 2,
        "seed": 0,
        "measure": ["correlations"],
        "q_max": 12.566370614359172,
        "classes": ["isotropic"],
        "ftol": 1e-12,
        "workers": 2,
        "method": "fire",
        "bootstrap": 0,
        "systematics": [],
        "n_theta": 18,
        "n_phi": 36,
        "correlation_protocol": "force_balanced",
        "leak": "model",
        "response": {
            "force": 0.001,
            "max_centres": 8,
            "n_grid": 32,
            "n_theta": 24,
            "symmetrize": False,
            "r0": 0.05,
            "a": 0.45,
            "annulus": [0.075, 0.3],
        },
        "screening": "off",
    },
}
_RENAMED_FIELDS = {"correlation_protocol": "estimator"}


def _frozen(name):
    return {_RENAMED_FIELDS.get(k, k): v for k, v in FROZEN[name].items()}


def _record(scene) -> dict:
    """``to_dict`` as JSON sees it (tuples are lists)."""
    d = scene.to_dict()
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def test_shipped_scenes_parse_to_what_the_old_parser_gave():
    shipped = shipped_scenes()
    assert set(shipped) == {k for k in FROZEN if not k.startswith("<")}
    for name, path in shipped.items():
        assert _record(load_scene(path)) == _frozen(name), name


def test_minimal_scenes_parse_to_what_the_old_parser_gave():
    for dim, phi in ((2, 0.88), (3, 0.69)):
        s = parse_scene({"dim": dim, "n": 128, "phi": phi, "packings": 2}, name="minimal")
        assert _record(s) == _frozen(f"<minimal {dim}D n=128>")


def _field(scene, key):
    if key.table == "response":
        return scene.response[key.name]
    if key.table == "shear":
        return scene.shear[key.name]
    if key.table == "ensemble":
        return scene.ensemble[key.name]
    if key.table == "crystal":
        return scene.crystal[key.name]
    return getattr(scene, key.attr)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n", [64, 1024, 8192])
def test_documented_defaults_are_the_ones_the_parser_applies(dim, n):
    """Every key not given takes the table's default (a value or its rule of dim / n), in
    2D and 3D; the shear table's defaults once the table is there."""
    phi = 0.9 if dim == 2 else 0.7
    given = {"dim": dim, "n": n, "phi": phi, "packings": 2}
    s = parse_scene(dict(given), name="stem")
    sh = parse_scene(dict(given, shear={"gamma": 0.003}), name="stem")
    imported = {"dim": dim, "n": n, "packings": 2, "ensemble": {"files": ["p/*.gsd"]}}
    en = parse_scene(imported, name="stem")
    lattice = {2: ("triangular", 0.95), 3: ("fcc", 0.78)}[dim]
    crystal = {"dim": dim, "phi": lattice[1], "packings": 2}
    cr = parse_scene(dict(crystal, crystal={"lattice": lattice[0], "cells": 6}), name="stem")
    ctx = {"dim": dim, "n": n, "name": "stem", "gamma": 0.003}
    required = ("shear.gamma", "ensemble.files", "crystal.lattice", "crystal.cells")
    checked = 0
    for key in KEYS:
        if key.path in given or key.path in required:
            assert key.default is REQUIRED or key.path == "phi", key.path
            continue
        assert key.default is not REQUIRED, key.path
        scene = {"shear": sh, "ensemble": en, "crystal": cr}.get(key.table, s)
        want = key.default_for(ctx)
        got = _field(scene, key)
        if (key.kind == "list" or key.kind == "pair") and want is not None:
            got, want = list(got), list(want)
        if dim not in key.dims:
            want = None
        assert got == want and type(got) is type(want), (key.path, got, want)
        checked += 1
    assert checked == len(KEYS) - len(given) - len(required)
    # the rules say what they compute: q_max 2 pi M, M = clip(round(n^(1/d)/4), 2, 8)
    m = max(2, min(8, round(n ** (1 / dim) / 4)))
    assert s.q_max == key_default("q_max", dim, n) == 2 * math.pi * m
    assert s.n_theta == (36 if dim == 2 else 18) and sh.shear["d_gamma"] == 0.003


@pytest.mark.parametrize("dim", [2, 3])
def test_scene_dataclass_defaults_are_the_table_defaults(dim):
    """A Scene built directly with only the required fields is the parsed minimal scene."""
    phi = 0.9 if dim == 2 else 0.7
    direct = Scene(name="s", dim=dim, n=512, phi=phi, A_G=None, packings=3)
    parsed = parse_scene({"dim": dim, "n": 512, "phi": phi, "packings": 3}, name="s")
    assert _record(direct) == _record(parsed)


@pytest.mark.parametrize("dim", [2, 3])
def test_template_parses_back_to_the_default_scene(dim, tmp_path):
    text = scene_template(dim)
    data = tomllib.loads(text)
    s = parse_scene(data, name="t")
    req = {k: data[k] for k in ("dim", "n", "phi", "packings")}
    assert s == parse_scene(req, name="t") and s.dim == dim
    # every key of the dim appears (set or commented out), each with its help
    for key in KEYS:
        if dim in key.dims:
            assert f"{key.name} = " in text, key.path
            assert key.help.split()[0] in text, key.path
    # a file made from it runs under its own name
    f = tmp_path / "mine.toml"
    f.write_text(text)
    assert load_scene(f).name == "mine"


def test_reference_has_one_row_per_key_with_its_default_text():
    md = scene_reference_markdown()
    rows = [ln for ln in md.splitlines() if ln.startswith("| `")]
    assert [r.split("`")[1] for r in rows] == [k.path for k in KEYS]
    for key, row in zip(KEYS, rows, strict=True):
        cells = [c.strip() for c in row.replace("\\|", "¦").split("|")[1:-1]]
        assert len(cells) == 5, row
        if isinstance(key.default, Rule):
            assert cells[2] == key.default.text
        elif key.default is REQUIRED:
            assert cells[2].startswith("required")
    assert "default_q_max(n, dim)" in md and "correlations.protocol" in md


def test_old_estimator_key_runs_the_same_scene_with_a_note(tmp_path):
    """``correlations.protocol`` (old name) parses to the same Scene as
    ``correlations.estimator``; the note is recorded and warned once."""
    assert RENAMED_KEYS == {("correlations", "protocol"): "estimator"}
    old, new = tmp_path / "s.toml", tmp_path / "sub" / "s.toml"
    new.parent.mkdir()
    body = "dim = 2\nn = 128\nphi = 0.88\npackings = 2\n[correlations]\n"
    old.write_text(body + 'protocol = "paper"\nleak = "ignore"\n')
    new.write_text(body + 'estimator = "paper"\nleak = "ignore"\n')
    with pytest.warns(FutureWarning, match=r"'correlations.protocol' is the old name"):
        s_old = load_scene(old)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s_new = load_scene(new)
    assert s_old == s_new and s_old.to_dict() == s_new.to_dict()
    assert s_old.estimator == "paper" and not s_old.models_leak
    assert s_new.notes == () and len(s_old.notes) == 1 and str(old) in s_old.notes[0]
    with pytest.warns(DeprecationWarning):
        assert s_old.correlation_protocol == "paper"


def test_schema_errors_name_the_key_and_suggest():
    base = {"dim": 2, "n": 128, "phi": 0.88, "packings": 2}
    for extra, msg in (
        ({"correlations": {"estimatr": "paper"}}, r"'correlations.estimatr'.*did you mean"),
        ({"q_max": 1.0}, r"'q_max' must be >= 6.28"),
        ({"correlations": {"n_phi": 12}}, r"only used in 3D"),
        ({"description": ""}, r"'description' must be a non-empty string"),
        ({"shear": 1}, r"'shear' must be a table"),
    ):
        with pytest.raises(SceneError, match=msg):
            parse_scene({**base, **extra}, source="t.toml")


def test_description_key_is_recorded_only_when_given():
    base = {"dim": 2, "n": 128, "phi": 0.88, "packings": 2}
    assert "description" not in parse_scene(dict(base)).to_dict()
    s = parse_scene(dict(base, description="a tiny test"))
    assert s.description == "a tiny test" and s.to_dict()["description"] == "a tiny test"


def test_shipped_scene_files_use_no_renamed_key():
    for name, path in shipped_scenes().items():
        data = tomllib.loads(Path(path).read_text())
        for table, old in RENAMED_KEYS:
            assert old not in data.get(table, {}), name
