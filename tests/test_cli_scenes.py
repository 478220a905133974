"""The command line that knows its scenes: shipped scenes by name, ``vctg scenes``,
``vctg scene --template``; a light ``vctg --help`` (no numerical stack imported); derive
offers only what it derives; file errors that name the file and say what to do."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from vctg_sim.cli import DERIVE_CLASSES, DERIVE_FORMS, EXIT_USAGE, JAM_METHODS, main
from vctg_sim.scene.run import resolve_scene, scene_listing, shipped_scenes
from vctg_sim.scene.schema import SceneError, load_scene, parse_scene

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "scipy", "sympy", "matplotlib", "lmfit")


def _py(code: str, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *flags, "-c", code], capture_output=True, text=True, cwd=ROOT
    )


def _cli(capsys, args):
    rc = main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --------------------------------------------------------------------------- a light CLI
def test_importing_the_cli_and_help_load_no_numerical_stack():
    code = (
        "import sys, contextlib, io\n"
        "import vctg_sim.cli as c\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    assert c.main(['--help']) == 0 and c.main(['--version']) == 0\n"
        "    assert c.main(['run', '--help']) == 0 and c.main(['derive', '--help']) == 0\n"
        f"print([m for m in {HEAVY!r} if m in sys.modules])"
    )
    r = _py(code)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_vctg_sim_face_is_lazy_and_complete():
    r = _py(
        "import sys, vctg_sim\n"
        "assert 'numpy' not in sys.modules and 'vctg_sim.packing' not in sys.modules\n"
        "from vctg_sim import Packing, jam, relax, Cell\n"
        "from vctg_sim.packing import jammed, cell\n"
        "assert Packing is jammed.Packing and jam is jammed.jam and Cell is cell.Cell\n"
        "assert vctg_sim.__all__ == ['Cell', 'Packing', 'jam', 'relax']\n"
        "assert vctg_sim.scene.__name__ == 'vctg_sim.scene'\n"
        "print(sorted(n for n in vctg_sim.__all__ if n in dir(vctg_sim)))"
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "['Cell', 'Packing', 'jam', 'relax']"
    r = _py("import vctg_sim; vctg_sim.nothing")
    assert r.returncode == 1 and "has no attribute 'nothing'" in r.stderr


def test_names_spelled_in_the_cli_match_their_homes():
    from vctg_sim.packing.minimizers import METHODS
    from vctg_theory import derive_cli

    assert JAM_METHODS == METHODS and DERIVE_FORMS == derive_cli.DERIVE_FORMS
    for dim in (2, 3):
        assert DERIVE_CLASSES[dim] == derive_cli.derivable_classes(dim)


# --------------------------------------------------------------------------- shipped scenes
def test_shipped_scenes_resolve_by_name_and_paths_still_work(tmp_path):
    shipped = shipped_scenes()
    assert {"default", "3d_classes", "paper/2d_AG1.04e-4", "paper/3d_AG2.56e-5"} <= set(shipped)
    assert resolve_scene("3d_classes") == shipped["3d_classes"]
    assert resolve_scene("paper/2d_AG1.04e-4.toml") == shipped["paper/2d_AG1.04e-4"]
    mine = tmp_path / "3d_classes"  # a file of that name wins over the shipped scene
    mine.write_text("dim = 2\n")
    assert resolve_scene(mine) == mine
    with pytest.raises(SceneError, match=r"3d_clases: no such scene.*close names: 3d_classes"):
        resolve_scene("3d_clases")


def test_vctg_scenes_lists_every_shipped_scene(capsys):
    rc, out, _ = _cli(capsys, ["scenes"])
    assert rc == 0
    rows = scene_listing()
    assert len(rows) == len(shipped_scenes()) == 12
    for name, dim, n, packings, what in rows:
        s = load_scene(shipped_scenes()[name])
        assert (dim, n, packings) == (s.dim, s.n, s.packings) and what, name
        line = next(ln for ln in out.splitlines() if ln.startswith(name + " "))
        assert f"{dim}D" in line and str(n) in line and what in line
    paper = dict((r[0], r[4]) for r in rows)["paper/2d_AG1.04e-4"]
    assert paper.startswith("The paper's table") and "\n" not in paper


def test_run_with_an_unknown_name_is_one_line_listing_close_names(tmp_path, capsys):
    rc, _, err = _cli(capsys, ["run", "paper/2d_AG1.04e-5", "--out", str(tmp_path / "o")])
    assert rc == EXIT_USAGE
    line = _one_line(err)
    assert "no such scene file" in line and "paper/2d_AG1.04e-4" in line and "vctg scenes" in line
    assert not (tmp_path / "o").exists()


def test_scene_check_and_template_commands(tmp_path, capsys):
    rc, out, _ = _cli(capsys, ["scene", "paper/3d_AG2.44e-5"])
    assert rc == 0 and "ok: scene 'paper-3d-AG2.44e-5', 3D, n = 8192" in out
    for dim in (2, 3):
        rc, out, _ = _cli(capsys, ["scene", "--template", "--dim", str(dim)])
        data = tomllib.loads(out)
        req = {k: data[k] for k in ("dim", "n", "phi", "packings")}
        assert rc == 0 and parse_scene(data) == parse_scene(req) and data["dim"] == dim
    rc, out, _ = _cli(capsys, ["scene", "--reference"])
    assert rc == 0 and out.startswith("| key | type | default |")
    rc, _, err = _cli(capsys, ["scene"])
    assert rc == EXIT_USAGE and "--template" in _one_line(err)


def test_old_scene_key_runs_with_a_one_line_note(tmp_path, capsys):
    f = tmp_path / "old.toml"
    f.write_text('dim = 2\nn = 128\nphi = 0.88\npackings = 2\n[correlations]\nprotocol = "paper"\n')
    rc, out, err = _cli(capsys, ["scene", str(f)])
    assert rc == 0 and "ok:" in out
    line = _one_line(err)
    assert "warning" in line and "'correlations.protocol' is the old name" in line


# --------------------------------------------------------------------------- derive
def test_derive_offers_only_derivable_classes_and_prints_latex_symbols(capsys):
    rc, out, _ = _cli(capsys, ["derive", "--help"])
    assert rc == 0 and "general_nonsymmetric" not in out and "monoclinic" in out
    rc, out, err = _cli(capsys, ["derive", "--class", "general_nonsymmetric"])
    assert rc == EXIT_USAGE and out == ""
    line = _one_line(err)
    assert "no major symmetry" in line and "general" in line
    rc, out, _ = _cli(capsys, ["derive", "--format", "latex", "--what", "pressure"])
    assert rc == 0 and r"\lambda" in out and r"\mu" in out
    assert "lam " not in out.replace("lam (", "") and "lam +" not in out
    rc, out, _ = _cli(capsys, ["derive", "--class", "square", "--what", "pressure"])
    assert rc == 0 and "L_{11}" in out and "L_{33}" in out


# --------------------------------------------------------------------------- file errors
def test_truncated_manifest_names_the_file_and_what_to_do(tmp_path, capsys):
    out = tmp_path / "ens"
    out.mkdir()
    (out / "manifest.json").write_text('{"dim": 2, "n": 6')
    args = ["jam", "--dim", "2", "--n", "64", "--phi", "0.88", "--packings", "1"]
    rc, _, err = _cli(capsys, args + ["--workers", "1", "--quiet", "--out", str(out)])
    assert rc == EXIT_USAGE
    line = _one_line(err)
    assert str(out / "manifest.json") in line and "not valid JSON" in line
    assert "delete it" in line and "another output folder" in line and "out_dir" not in line
    (out / "manifest.json").write_text("[1, 2]")
    rc, _, err = _cli(capsys, args + ["--workers", "1", "--quiet", "--out", str(out)])
    assert rc == EXIT_USAGE and "not an ensemble manifest" in _one_line(err)


def test_stale_lock_taken_over_with_a_one_line_note(tmp_path, capsys):
    from vctg_sim.storage.dirlock import LOCK_NAME, DirectoryLock

    info = {"pid": 2**22 + 7, "command": "vctg jam --out x", "started": "then"}
    (tmp_path / LOCK_NAME).write_text(json.dumps(info))
    lk = DirectoryLock(tmp_path).acquire()
    try:
        line = _one_line(capsys.readouterr().err)
        assert "stale lock" in line and str(tmp_path / LOCK_NAME) in line
        assert f"pid {info['pid']}" in line and lk.taken_over == info
    finally:
        lk.release()
    with DirectoryLock(tmp_path):  # a released lock is not stale: no note
        pass
    assert capsys.readouterr().err == ""


_LOAD_TRUNCATED = """
import gc, sys
from vctg_sim.ensemble.sheared_ensemble import load_curve
from vctg_sim.packing.jammed import Packing
for load, path in ((Packing.load, sys.argv[1]), (load_curve, sys.argv[1])):
    try:
        load(path)
    except ValueError as exc:
        assert "delete it" in str(exc), exc
    else:
        raise SystemExit("loaded a truncated file")
gc.collect()
print("ok")
"""


def test_loading_a_truncated_file_leaks_no_file_handle(tmp_path):
    from vctg_sim.packing.jammed import jam

    good = tmp_path / "p.npz"
    jam(2, 32, 0.9, seed=1).save(good)
    raw = good.read_bytes()
    for cut in (len(raw) // 2, len(raw) - 10):
        bad = tmp_path / f"t{cut}.npz"
        bad.write_bytes(raw[:cut])
        r = subprocess.run(
            [sys.executable, "-W", "error::ResourceWarning", "-c", _LOAD_TRUNCATED, str(bad)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            env={**os.environ, "PYTHONDEVMODE": "1"},
        )
        assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
        assert "ResourceWarning" not in r.stderr and "unclosed" not in r.stderr, r.stderr


def test_scene_file_errors_say_what_to_do(tmp_path):
    with pytest.raises(SceneError, match=r"missing.toml: cannot read scene file .*vctg scenes"):
        load_scene(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("dim = [\n")
    with pytest.raises(SceneError, match=r"bad.toml: not valid TOML .*fix the file"):
        load_scene(bad)
