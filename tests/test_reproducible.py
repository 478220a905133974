"""Reproducible files: identical inputs give byte-identical packings, data.npz and fit.json;
files get the user's umask; a rerun removes the figures it no longer makes."""

from __future__ import annotations

import hashlib
import json
import os
import zipfile

import numpy as np
import pytest

from vctg_sim.ensemble.jammed_ensemble import MANIFEST_NAME, TIMINGS_NAME, make_ensemble
from vctg_sim.packing.compiled_fire import BACKEND_ENV, compiled_available
from vctg_sim.packing.jammed import Packing
from vctg_sim.scene.figures import FIGURE_NAMES, remove_stale_figures
from vctg_sim.scene.report import write_data, write_fit_json
from vctg_sim.scene.run import RUN_LOG_NAME, parse_scene, run_scene
from vctg_sim.storage.npzfile import ZIP_EPOCH, write_npz

PARAMS = dict(dim=2, n=64, phi=0.88, n_packings=2, base_seed=5, workers=1, progress=False)


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_npz_members_have_fixed_timestamps_and_load_back(tmp_path):
    arrays = {
        "x": np.arange(6.0).reshape(2, 3),
        "c": np.array([1 + 2j]),
        "s": np.array(["a", "bc"]),
    }
    for compress in (False, True):
        f = tmp_path / f"a{int(compress)}.npz"
        write_npz(f, arrays, compress=compress)
        with zipfile.ZipFile(f) as z:
            assert [i.date_time for i in z.infolist()] == [ZIP_EPOCH] * 3
        with np.load(f) as d:
            assert all(np.array_equal(d[k], v) for k, v in arrays.items())
    with pytest.raises(ValueError, match="array names"):
        write_npz(tmp_path / "b.npz", {"a/b": np.zeros(1)})


def test_two_identical_ensembles_are_byte_identical_timings_apart(tmp_path):
    """The wall time (different in every run) lives in timings.json, not in the packings."""
    a, b = tmp_path / "a", tmp_path / "b"
    ra = make_ensemble(out_dir=a, **PARAMS)
    rb = make_ensemble(out_dir=b, **PARAMS)
    for pa, pb in zip(ra.paths, rb.paths):
        assert _sha(pa) == _sha(pb), pa.name
    assert _sha(a / MANIFEST_NAME) == _sha(b / MANIFEST_NAME)
    t = json.loads((a / TIMINGS_NAME).read_text())
    assert sorted(t) == [p.name for p in ra.paths]
    assert all(v["wall_time_s"] > 0 for v in t.values())
    p = Packing.load(ra.paths[0])
    assert p.wall_time == 0.0  # not stored in the file


def test_scene_writers_respect_the_umask(tmp_path, umask_022):
    write_data(tmp_path / "data.npz", {"x": np.zeros(3), "warnings": []})
    write_fit_json(tmp_path / "fit.json", {"a": 1.0})
    for f in ("data.npz", "fit.json"):
        assert (tmp_path / f).stat().st_mode & 0o777 == 0o644, f


def test_remove_stale_figures_only_touches_scene_figures(tmp_path):
    for name in ("response_maps.png", "response_angular.png", "pinch_points.png", "mine.png"):
        (tmp_path / name).write_bytes(b"png")
    removed = remove_stale_figures(tmp_path, [tmp_path / "pinch_points.png"])
    assert sorted(removed) == ["response_angular.png", "response_maps.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.png", "pinch_points.png"]
    assert set(removed) <= set(FIGURE_NAMES)


@pytest.mark.slow
def test_two_runs_of_a_scene_write_identical_files(tmp_path, umask_022):
    """Byte-identical data.npz, fit.json and packings from two runs into two folders; every
    output 0644 under umask 022; a stale response figure is removed by the rerun."""
    scene = parse_scene(
        {
            "dim": 2,
            "n": 64,
            "phi": 0.88,
            "packings": 2,
            "q_max": 13.0,
            "workers": 1,
            "classes": ["isotropic"],
        },
        source="repro.toml",
    )
    a, b = tmp_path / "a", tmp_path / "b"
    (b / "figures").mkdir(parents=True)
    (b / "figures" / "response_maps.png").write_bytes(b"from an earlier run")
    (b / "figures" / "notes.png").write_bytes(b"the user's own file")
    run_scene(scene, a, progress=False)
    run_scene(scene, b, progress=False)
    for rel in ("data.npz", "fit.json", "ensemble/packing_00000.npz", "ensemble/packing_00001.npz"):
        assert _sha(a / rel) == _sha(b / rel), rel
    names = {p.name for p in (b / "figures").iterdir()}
    assert "response_maps.png" not in names and "notes.png" in names
    outputs = [
        "data.npz",
        "fit.json",
        "report.md",
        RUN_LOG_NAME,
        "ensemble/packing_00000.npz",
        f"ensemble/{MANIFEST_NAME}",
        f"ensemble/{TIMINGS_NAME}",
        "figures/pinch_points.png",
    ]
    for rel in outputs:
        assert (a / rel).stat().st_mode & 0o777 == 0o644, rel
    log = json.loads((a / RUN_LOG_NAME).read_text())
    assert log["timings_s"]["total"] > 0 and log["ensemble_jammed_now"] == [0, 1]
    # what the packings depend on beyond the scene: the packages and the FIRE path
    env = log["environment"]
    assert env["numpy"] == np.__version__ and env["vctg"]
    assert ("numba" in env) and (env["numba"] is None) == (not compiled_available())
    assert env[BACKEND_ENV] == os.environ.get(BACKEND_ENV)


def test_report_fit_and_data_identical_however_the_scene_path_is_typed(tmp_path, monkeypatch):
    """One scene run by its absolute path into one folder and by a relative path into
    another: report.md, fit.json and data.npz are byte-identical; the paths, wall times and
    the reuse record are in run_log.json only."""
    from vctg_sim.scene.run import load_scene

    (tmp_path / "scenes").mkdir()
    scene_file = tmp_path / "scenes" / "tiny.toml"
    scene_file.write_text(
        "dim = 2\nn = 64\nphi = 0.88\npackings = 2\nq_max = 13.0\nworkers = 1\nseed = 3\n"
        'classes = ["isotropic"]\nmeasure = ["correlations"]\n'
    )
    a = tmp_path / "runs" / "a"
    run_scene(load_scene(scene_file.absolute()), a, progress=False, figures=False)
    monkeypatch.chdir(tmp_path / "scenes")
    run_scene(load_scene("tiny.toml"), "../elsewhere/b", progress=False, figures=False)
    b = tmp_path / "elsewhere" / "b"
    for rel in ("report.md", "fit.json", "data.npz"):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    text = (a / "report.md").read_text() + (a / "fit.json").read_text()
    assert str(tmp_path) not in text and "tiny.toml" not in text and "## Wall time" not in text
    log_a = json.loads((a / RUN_LOG_NAME).read_text())
    log_b = json.loads((b / RUN_LOG_NAME).read_text())
    assert log_a["scene_file"] == log_b["scene_file"] == str(scene_file)
    assert log_a["out_dir"] == str(a) and log_b["out_dir"] == str(b.absolute())
    assert log_a["ensemble_jammed_now"] == [0, 1] and log_a["timings_s"]["total"] > 0
    # a rerun that reuses every packing writes the same report again
    run_scene(load_scene(scene_file), a, progress=False, figures=False)
    assert (a / "report.md").read_bytes() == (b / "report.md").read_bytes()
    assert json.loads((a / RUN_LOG_NAME).read_text())["ensemble_reused"] == [0, 1]
