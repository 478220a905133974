"""Scenes: parsing errors, a tiny scene end to end (all outputs), ensemble reuse, CLI."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vctg_sim.packing.jammed import Packing
from vctg_sim.scene.run import SceneError, default_scene_path, load_scene, parse_scene, run_scene

BASE = {"dim": 2, "n": 128, "phi": 0.88, "packings": 2}


def _err(d, match):
    with pytest.raises(SceneError, match=match):
        parse_scene(d, source="t.toml")


def test_unknown_key_rejected_with_suggestion():
    _err({**BASE, "pakings": 3}, r"unknown key 'pakings'.*did you mean 'packings'")
    _err({**BASE, "N": 3}, r"unknown key 'N'.*did you mean 'n'")
    _err({**BASE, "response": {"forse": 1.0}}, r"unknown key 'response.forse'")


def test_missing_dim_and_bad_values():
    _err({k: v for k, v in BASE.items() if k != "dim"}, r"t.toml: missing required key 'dim'")
    _err({**BASE, "dim": 4}, r"'dim' must be 2 or 3")
    _err({**BASE, "phi": "0.88"}, r"'phi' must be a finite number")
    _err({**BASE, "phi": -0.1}, r"'phi' must be > 0")
    _err({**BASE, "phi": 2.0}, r"'phi' must be <= 1.5")
    _err({**BASE, "A_G": 0.007}, r"exactly one of the keys 'phi' and 'A_G'")
    _err({k: v for k, v in BASE.items() if k != "phi"}, r"exactly one of the keys 'phi' and 'A_G'")
    _err({**BASE, "packings": 1}, r"'packings' must be >= 2")
    _err({**BASE, "measure": ["stress"]}, r"'measure' must be")
    _err({**BASE, "measure": ["response"]}, r"'measure' must include 'correlations'")
    _err(
        {**BASE, "classes": ["cubic"]}, r"'classes'.*'cubic' is not a class the 2D fitter supports"
    )
    _err(
        {**BASE, "classes": ["general_nonsymmetric"]},
        r"'classes'.*not a class the 2D fitter supports",
    )
    _err(
        {**BASE, "dim": 3, "classes": ["isotropic", "hexagon"]}, r"'classes'.*'hexagon'.*supported"
    )
    _err({**BASE, "n": 12.5}, r"'n' must be an integer")


def test_load_scene_errors(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("dim = 2\nn = [\n")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(p)
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path / "missing.toml")


def test_default_scene_is_packaged_and_valid():
    s = load_scene(default_scene_path())
    assert s.dim == 2 and s.name == "default"
    assert set(s.measure) == {"correlations", "response"}
    assert s.classes[0] == "isotropic"


TINY = """
dim = 2
n = 128
phi = 0.88
packings = 2
measure = ["correlations", "response"]
q_max = 20.0
classes = ["isotropic", "square"]
[response]
max_centres = 2
"""


@pytest.mark.slow
def test_tiny_scene_end_to_end_and_reuse(tmp_path):
    scene_file = tmp_path / "tiny.toml"
    scene_file.write_text(TINY)
    out = tmp_path / "out"
    res = run_scene(load_scene(scene_file), out, progress=False)
    for f in (
        "data.npz",
        "fit.json",
        "report.md",
        "ensemble/manifest.json",
        "ensemble/packing_00000.npz",
        "ensemble/packing_00001.npz",
    ):
        assert (out / f).is_file(), f
    figs = {
        "ensemble.png",
        "pinch_points.png",
        "angular_profiles.png",
        "real_space.png",
        "response_maps.png",
        "response_angular.png",
    }
    assert figs <= {p.name for p in (out / "figures").iterdir()}
    js = json.loads((out / "fit.json").read_text())
    assert js["fit"]["selected"] in ("isotropic", "square")
    # one schema: fit.json's fit entry is the selection summary, each fit a FitResult summary
    assert js["fit"]["schema"] == "vctg.fit/1" and js["fit"]["candidates"] == [
        "isotropic",
        "square",
    ]
    assert all(
        f["schema"] == "vctg.fit/1" and f["objective"] == "whittle+response"
        for f in js["fit"]["fits"].values()
    )
    assert isinstance(js["measurement_warnings"], list) and isinstance(
        js["ensemble_warnings"], list
    )
    for cls in ("isotropic", "square"):
        params = js["fit"]["fits"][cls]["params"]
        assert params
        for name, p in params.items():
            assert p["vary"], (cls, name)
            assert math.isfinite(p["value"]), (cls, name)
    log = json.loads((out / "run_log.json").read_text())
    assert log["ensemble_jammed_now"] == [0, 1] and res["ensemble_jammed_now"] == [0, 1]
    assert "timings_s" not in js and "ensemble_jammed_now" not in js  # fit.json: results only
    assert math.isfinite(js["ensemble"]["pressure"]["mean"])
    report = (out / "report.md").read_text()
    assert "Selected class" in report and "z − z_iso" in report
    with np.load(out / "data.npz") as d:
        assert d["C"].shape[1:] == (3, 3) and d["resp_ang"].shape == (24, 3)

    # rerun through the CLI: the ensemble is reused, nothing is jammed again
    from vctg_sim.cli import main

    mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "ensemble").glob("packing_*.npz")}
    assert main(["run", str(scene_file), "--out", str(out)]) == 0
    log2 = json.loads((out / "run_log.json").read_text())
    assert log2["ensemble_jammed_now"] == [] and log2["ensemble_reused"] == [0, 1]
    assert mtimes == {
        p.name: p.stat().st_mtime_ns for p in (out / "ensemble").glob("packing_*.npz")
    }


@pytest.mark.slow
def test_tiny_3d_correlations_only(tmp_path):
    s = parse_scene(
        {
            "dim": 3,
            "n": 128,
            "phi": 0.69,
            "packings": 2,
            "q_max": 13.0,
            "classes": ["isotropic"],
            "correlations": {"n_theta": 6, "n_phi": 12},
        }
    )
    run_scene(s, tmp_path, progress=False)
    names = {p.name for p in (tmp_path / "figures").iterdir()}
    assert {"hammer.png", "pinch_points.png", "real_space.png"} <= names
    assert "response_maps.png" not in names  # a scene computes only what it reports
    with np.load(tmp_path / "data.npz") as d:
        assert "resp_map" not in d.files and d["C"].shape[1:] == (6, 6)


def test_cli_reports_scene_errors(tmp_path, capsys):
    from vctg_sim.cli import main

    p = tmp_path / "s.toml"
    p.write_text("dim = 2\nn = 128\nphi = 0.88\npackings = 2\ncolour = 1\n")
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "unknown key 'colour'" in capsys.readouterr().err


@pytest.mark.slow
def test_fit_failure_is_reported_not_substituted(tmp_path, monkeypatch, capsys):
    """A fit that raises is recorded (fit.json, report.md, stderr), nothing else is fitted
    in its place, the measurements are still written, and ``vctg run`` exits non-zero."""
    from vctg_sim.cli import main
    from vctg_sim.scene import run as scene_mod

    def boom(*args, **kwargs):
        raise FloatingPointError("synthetic fit failure")

    monkeypatch.setattr(scene_mod, "fit_scene", boom)
    p = tmp_path / "s.toml"
    p.write_text("dim = 2\nn = 128\nphi = 0.88\npackings = 2\nq_max = 20.0\nworkers = 1\n")
    out = tmp_path / "o"
    assert main(["run", str(p), "--out", str(out)]) == 1
    assert "fit failed: FloatingPointError: synthetic fit failure" in capsys.readouterr().err
    js = json.loads((out / "fit.json").read_text())
    assert js["fit"]["error"] == {"type": "FloatingPointError", "message": "synthetic fit failure"}
    assert js["fit"]["selected"] is None and js["fit"]["fits"] == {}
    assert "FloatingPointError: synthetic fit failure" in (out / "report.md").read_text()
    assert (out / "data.npz").is_file() and (out / "figures" / "ensemble.png").is_file()


def test_correlation_estimator_and_leak_keys_parsed_and_validated():
    base = {"dim": 2, "n": 128, "phi": 0.88, "packings": 2}
    s = parse_scene(dict(base), source="t.toml")
    assert s.estimator == "force_balanced" and not s.subtract_mean and not s.models_leak
    s = parse_scene(dict(base, correlations={"estimator": "paper"}), source="t.toml")
    assert s.subtract_mean and s.models_leak  # the leak modelled by default
    s = parse_scene(
        dict(base, correlations={"estimator": "paper", "leak": "ignore"}), source="t.toml"
    )
    assert s.subtract_mean and not s.models_leak
    bad = [
        ({"estimator": "mean"}, "correlations.estimator"),
        ({"estimator": 1}, "correlations.estimator"),
        ({"estimator": "paper", "leak": "fit"}, "correlations.leak"),
        ({"leak": "model"}, "only used with correlations.estimator"),
        ({"subtract_mean": True}, "replaced by 'correlations.estimator'"),
        ({"protocol": "paper", "estimator": "paper"}, "the same key"),
    ]
    for corr, msg in bad:
        with pytest.raises(SceneError, match=msg):
            parse_scene(dict(base, correlations=corr), source="t.toml")


def test_shipped_scenes_parse_and_3d_classes_are_ordered_by_size():
    from importlib import resources

    root = resources.files("vctg_sim") / "scenes"
    names = sorted(p.name for p in root.iterdir() if p.name.endswith(".toml"))
    paper = sorted(p.name for p in (root / "paper").iterdir() if p.name.endswith(".toml"))
    assert {"default.toml", "3d_classes.toml"} <= set(names) and len(paper) == 6
    for p in [root / n for n in names] + [root / "paper" / n for n in paper]:
        load_scene(Path(str(p)))
    s = parse_scene(
        {
            "dim": 3,
            "n": 1024,
            "phi": 0.69,
            "packings": 6,
            "classes": ["tetragonal", "hexagonal", "isotropic", "cubic"],
        },
        source="t.toml",
    )
    assert s.classes == ("isotropic", "cubic", "hexagonal", "tetragonal")


def test_shear_table_parsed_and_validated():
    base = {"dim": 2, "n": 64, "phi": 0.88, "packings": 2}
    s = parse_scene(dict(base), source="t.toml")
    assert s.shear == {} and "shear" not in s.to_dict()  # no shear: the record of before
    s = parse_scene(dict(base, shear={"gamma": 0.1}), source="t.toml")
    assert s.shear == {"gamma": 0.1, "d_gamma": 0.005} and s.to_dict()["shear"] == s.shear
    for bad, msg in (
        ({"gamma": -0.1}, "shear.gamma"),
        ({"d_gamma": 0.01}, "missing required key"),
        ({"gamma": 0.1, "d_gamma": 0.2}, "exceeds"),
        ({"gama": 0.1}, "did you mean"),
    ):
        with pytest.raises(SceneError, match=msg):
            parse_scene(dict(base, shear=bad), source="t.toml")


@pytest.mark.slow
def test_tiny_sheared_scene_measures_in_the_sheared_cell(tmp_path):
    s = parse_scene(
        {
            "dim": 2,
            "n": 64,
            "phi": 0.9,
            "packings": 2,
            "q_max": 13.0,
            "classes": ["isotropic"],
            "shear": {"gamma": 0.02, "d_gamma": 0.01},
        }
    )
    res = run_scene(s, tmp_path, progress=False)
    assert (
        "stress_strain.png" in res["figures"]
        and (tmp_path / "figures" / "stress_strain.png").is_file()
    )
    assert "Sheared quasi-statically" in (tmp_path / "report.md").read_text()
    sh = res["shear"]
    assert sh["gamma"] == 0.02 and sh["n_jammed"] == 2 and math.isfinite(sh["stress_ratio"]["mean"])
    assert res["sheared_now"] == [0, 1] and (tmp_path / "sheared" / "curve_00001.npz").is_file()
    with np.load(tmp_path / "data.npz") as d:
        q, qn = d["q"], d["q_n"]
        fab, sig = d["packing_fabric"], d["packing_stress"]
    assert fab.shape == sig.shape == (2, 2, 2) and np.allclose(np.trace(fab, axis1=1, axis2=2), 1.0)
    tau_over_p = -sig[:, 0, 1] / (np.trace(sig, axis1=1, axis2=2) / 2)
    assert np.isclose(tau_over_p.mean(), sh["stress_ratio"]["mean"], rtol=1e-12)
    h = Packing.load(tmp_path / "sheared" / "packing_00000.npz").cell
    assert np.isclose(h[0, 1], 0.02) and np.allclose(q @ h / (2 * np.pi), qn, atol=1e-12)
    res2 = run_scene(s, tmp_path, progress=False, figures=False)
    assert res2["sheared_now"] == [] and res2["sheared_reused"] == [0, 1]


def test_aspect_key_jams_in_a_rectangular_cell(tmp_path):
    base = {"dim": 2, "n": 64, "phi": 0.9, "packings": 2, "q_max": 13.0, "classes": ["isotropic"]}
    assert (
        parse_scene(dict(base)).cell is None and "aspect" not in parse_scene(dict(base)).to_dict()
    )
    for bad in (0.1, "wide", 7.0):
        with pytest.raises(SceneError, match="aspect"):
            parse_scene(dict(base, aspect=bad), source="t.toml")
    s = parse_scene(dict(base, aspect=1.5))
    assert np.allclose(np.diag(s.cell.h), [1.5**0.5, 1.5**-0.5]) and np.isclose(s.cell.volume, 1.0)
    run_scene(s, tmp_path, progress=False, figures=False)
    p = Packing.load(tmp_path / "ensemble" / "packing_00000.npz")
    assert np.array_equal(p.cell, s.cell.h)
    with np.load(tmp_path / "data.npz") as d:
        # the lattice of the rectangular cell: q_x = 2 pi n_x / L_x
        assert np.allclose(d["q"][:, 0], 2 * np.pi * d["q_n"][:, 0] / s.cell.h[0, 0], atol=1e-12)
