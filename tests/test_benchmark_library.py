"""The library pieces the benchmarks are thin clients of: jackknife and Wilson intervals
(vctg_theory.stats), force centres (observables), ensemble tensors (mechanics.fabric), the
JSON cache (storage), the decompression levels (mechanics.moduli_ensemble) and the
benchmark harness (vctg_sim.benchmarking: provenance, stale results, marked blocks)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from vctg_sim.benchmarking import (
    PROVENANCE_KEY,
    benchmark_parser,
    replace_block,
    repo_path,
    repo_root,
    stale_results,
    write_result,
)
from vctg_sim.mechanics.fabric import (
    anisotropy,
    cell_stress,
    fabric_tensor,
    principal_angle,
    tensor_summary,
)
from vctg_sim.mechanics.moduli_ensemble import decompression_history, level_table
from vctg_sim.observables.point_force_response import nominal_centres
from vctg_sim.packing.cell import Cell
from vctg_sim.packing.jammed import jam
from vctg_sim.storage.jsoncache import cache_key, cached_json
from vctg_theory.stats import (
    binomial_rate,
    disjoint_chunks,
    jackknife_se,
    leave_one_out,
    wilson_interval,
)


# ------------------------------------------------------------------------ statistics
def test_jackknife_of_the_mean_is_the_standard_error():
    x = np.random.default_rng(3).normal(size=17)
    loo = leave_one_out(np.mean, x)
    assert loo.shape == (17,)
    assert jackknife_se(loo) == pytest.approx(x.std(ddof=1) / math.sqrt(x.size), rel=1e-12)
    assert math.isnan(jackknife_se([1.0]))


def test_wilson_interval_known_values_and_symmetry():
    # k = 0, m = 10, z = 1: centre (1/20) / 1.1, half-width (1/20) / 1.1
    lo, hi = wilson_interval(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-15) and hi == pytest.approx(0.1 / 1.1, rel=1e-12)
    # k -> m - k mirrors the interval about 1/2
    a, b = wilson_interval(3, 20, z=1.96)
    c, d = wilson_interval(17, 20, z=1.96)
    assert (a, b) == pytest.approx((1 - d, 1 - c), rel=1e-12)
    assert a < 3 / 20 < b
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


@pytest.mark.parametrize("z, nominal", [(1.0, 0.6827), (1.96, 0.95)])
def test_wilson_interval_coverage(z, nominal):
    """Exact coverage over the binomial distribution (m = 50), averaged over the true rate
    in [0.1, 0.9]: the nominal level (the coverage of one rate oscillates with it)."""
    m = 50
    k = np.arange(m + 1)
    iv = np.array([wilson_interval(j, m, z) for j in k])
    cover = []
    for p in np.linspace(0.1, 0.9, 81):
        inside = (iv[:, 0] <= p) & (p <= iv[:, 1])
        cover.append(stats.binom.pmf(k, m, p)[inside].sum())
    assert abs(np.mean(cover) - nominal) < 0.01


def test_binomial_rate_and_chunks():
    r = binomial_rate(3, 12)
    assert r["rate"] == 0.25 and r["binomial_err"] == pytest.approx(math.sqrt(0.25 * 0.75 / 12))
    assert r["wilson68"] == wilson_interval(3, 12)
    assert disjoint_chunks(10, 4) == [[0, 1, 2, 3], [4, 5, 6, 7]]
    with pytest.raises(ValueError):
        disjoint_chunks(3, 0)


# --------------------------------------------------------------------------- centres
def test_nominal_centres_cube_and_sheared_cell():
    c = nominal_centres(1.0, 4, dim=2)
    assert c.shape == (4, 2)
    assert np.allclose(c[0], [0.5, 0.5])
    # the cube's side and the identity cell give the same points; distinct points
    assert np.array_equal(c, nominal_centres(Cell(np.eye(2)), 4))
    assert len({tuple(np.round(x, 12)) for x in c}) == 4
    h = np.array([[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    c3 = nominal_centres(Cell(h), 5)
    s = np.linalg.solve(h, c3.T).T  # reduced coordinates: inside the cell, the centre first
    assert c3.shape == (5, 3) and np.all((s >= 0) & (s < 1)) and np.allclose(s[0], 0.5)
    with pytest.raises(ValueError):
        nominal_centres(1.0, 2)


# --------------------------------------------------------------------------- tensors
@pytest.fixture(scope="module")
def packings_2d():
    return [jam(2, 48, 0.88, seed=s) for s in range(3)]


def test_tensor_summary_is_the_mean_tensors_measures(packings_2d):
    t = tensor_summary(packings_2d)
    S = np.mean([cell_stress(p) for p in packings_2d], 0)
    R = np.mean([fabric_tensor(p) for p in packings_2d], 0)
    assert t["stress_deviatoric_ratio"]["value"] == pytest.approx(float(anisotropy(S)))
    assert t["fabric_anisotropy"]["value"] == pytest.approx(float(anisotropy(R)))
    assert t["stress_angle"]["value"] == pytest.approx(float(principal_angle(S)))
    assert t["stress_ratio"]["value"] == pytest.approx(-S[0, 1] / (np.trace(S) / 2))
    assert np.allclose(t["mean_stress"], S)
    assert all(t[k]["err"] > 0 for k in ("stress_deviatoric_ratio", "fabric_anisotropy"))
    # copies of one packing: no scatter, so every jackknife error vanishes
    same = tensor_summary([packings_2d[0]] * 3)
    for k in ("stress_angle", "fabric_angle", "stress_deviatoric_ratio", "stress_ratio"):
        assert same[k]["err"] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError):
        tensor_summary(packings_2d[:1])


def test_tensor_summary_3d_has_no_angles():
    t = tensor_summary([jam(3, 48, 0.7, seed=s) for s in range(2)])
    assert "stress_angle" not in t and np.asarray(t["mean_stress"]).shape == (3, 3)


# ------------------------------------------------------------------------ JSON cache
def test_cached_json_computes_once(tmp_path):
    calls = []

    def fn():
        calls.append(1)
        return {"a": np.arange(3), "b": np.float64(0.5)}

    first = cached_json(tmp_path / "sub" / "r.json", fn)
    again = cached_json(tmp_path / "sub" / "r.json", fn)
    assert len(calls) == 1 and first == again == {"a": [0, 1, 2], "b": 0.5}
    assert cache_key({"x": 1, "y": 2}, 3) == cache_key({"y": 2, "x": 1}, 3)
    assert cache_key(1, 2) != cache_key(2, 1)


# ------------------------------------------------------------- decompression levels
def test_decompression_states_sit_in_their_targets_column():
    """A history whose first target lies above its start skips it: its first state belongs
    in column 1, not 0 (by index it would mix a dphi ~ 0.04 state into the 0.08 column)."""
    deltas = [0.08, 0.04, 0.02]
    hist = []
    for start in (None, 0.91):
        pk, levels, phi_J = decompression_history(2, 32, 0, deltas, phi_start=start)
        recs = [
            {"ok": True, "level": k, "dphi": p.phi_nominal - phi_J}
            for p, k in zip(pk, levels, strict=True)
        ]
        hist.append({"records": recs})
    assert [r["level"] for r in hist[1]["records"]][0] > 0, "the start skips no target"
    x = level_table(hist, len(deltas), "dphi")
    assert x.shape == (2, 3) and np.isnan(x[1, 0])
    finite = np.isfinite(x)
    # every state's dphi within a factor 1.5 of its column's target
    ratio = x[finite] / np.broadcast_to(np.asarray(deltas), x.shape)[finite]
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), x


# ------------------------------------------------------------------------- harness
def _git(root, *args):
    return subprocess.run(
        ["git", "-C", str(root), *args], check=True, capture_output=True, text=True
    ).stdout.strip()


@pytest.fixture
def repo(tmp_path):
    root = tmp_path / "repo"
    root.mkdir()
    _git(root, "init", "-q")
    _git(root, "config", "user.email", "t@t")
    _git(root, "config", "user.name", "t")
    (root / "bench.py").write_text("X = 1\n")
    (root / "other.py").write_text("Y = 1\n")
    _git(root, "add", ".")
    _git(root, "commit", "-qm", "one")
    return root


def test_result_records_provenance_and_goes_stale(repo):
    res = repo / "results"
    rec = write_result(res / "a.json", {"value": 1.5}, repo / "bench.py", {"n": 4})
    prov = rec[PROVENANCE_KEY]
    assert prov["commit"] == _git(repo, "rev-parse", "HEAD")
    assert prov["sources"] == ["bench.py"] and prov["params"] == {"n": 4}
    assert prov["dirty"] == [] and prov["version"]
    assert json.loads((res / "a.json").read_text())["value"] == 1.5
    (res / "legacy.json").write_text(json.dumps({"value": 2}))
    (res / "bogus.json").write_text(json.dumps({PROVENANCE_KEY: {"commit": "0" * 40}}))
    status = {r["file"]: r["status"] for r in stale_results(res)}
    assert status == {
        "a.json": "fresh",
        "legacy.json": "unknown provenance",
        "bogus.json": "unknown commit",
    }
    # a commit touching another file leaves it fresh; one touching its source makes it stale
    (repo / "other.py").write_text("Y = 2\n")
    _git(repo, "commit", "-qam", "other")
    assert stale_results(res)[0]["status"] == "fresh"
    (repo / "bench.py").write_text("X = 2\n")
    _git(repo, "commit", "-qam", "two")
    row = next(r for r in stale_results(res) if r["file"] == "a.json")
    assert row["status"] == "stale" and row["changed"] == ["bench.py"]
    # a new run from an uncommitted source: said so (the process's first look at the tree)
    (repo / "bench.py").write_text("X = 3\n")
    code = "import sys; from vctg_sim.benchmarking import write_result; "
    code += "write_result(sys.argv[1], {}, sys.argv[2])"
    subprocess.run(
        [sys.executable, "-c", code, str(res / "b.json"), str(repo / "bench.py")], check=True
    )
    row = next(r for r in stale_results(res) if r["file"] == "b.json")
    assert row["status"] == "uncommitted sources" and row["changed"] == ["bench.py"]
    cli = [sys.executable, "-m", "vctg_sim.benchmarking", "--check-stale", str(res)]
    r = subprocess.run(cli, capture_output=True, text=True)
    assert r.returncode == 1 and "unknown provenance" in r.stdout and "stale" in r.stdout
    r = subprocess.run(cli[:-1] + [str(res / "none")], capture_output=True, text=True)
    assert r.returncode == 2 and "--check-stale" in r.stderr


def test_repo_path_is_relative_inside_a_work_tree_else_the_name(repo, tmp_path, monkeypatch):
    if repo_root(tmp_path) is not None:
        pytest.skip(f"the temporary folder {tmp_path} is inside a git work tree")
    assert repo_path(repo / "bench.py") == "bench.py"
    assert repo_path(repo) == "."
    # a folder not made yet (a run's work folder) is still the repository's
    assert repo_path(repo / "benchmarks" / "work" / "run_seed0") == "benchmarks/work/run_seed0"
    assert repo_path(str(repo / "results" / ".." / "bench.py")) == "bench.py"
    monkeypatch.chdir(repo)
    assert repo_path(Path("results") / "a.json") == "results/a.json"
    # another worktree of the repository: relative to its own top, as from a clone
    _git(repo, "worktree", "add", "-q", str(tmp_path / "wt-other"))
    assert repo_path(tmp_path / "wt-other" / "benchmarks" / "results") == "benchmarks/results"
    # outside every work tree: the name only, not this machine's folders above it
    assert repo_path(tmp_path / "scratch" / "demo-run") == "demo-run"
    assert repo_path(str(tmp_path / "table.json")) == "table.json"


def test_result_records_path_parameters_without_the_machines_folders(repo, tmp_path, monkeypatch):
    if repo_root(tmp_path) is not None:
        pytest.skip(f"the temporary folder {tmp_path} is inside a git work tree")
    monkeypatch.chdir(repo)
    ap = benchmark_parser(None, repo / "benchmarks" / "results", readme=repo / "README.md")
    ap.add_argument("--more", type=Path, nargs="*", default=[])
    scratch = tmp_path / "scratch" / "w1"
    a = ap.parse_args(["--work", str(scratch), "--more", str(repo / "x.toml"), "n.toml"])
    write_result(repo / "benchmarks" / "results" / "r.json", {}, repo / "bench.py", a)
    text = (repo / "benchmarks" / "results" / "r.json").read_text()
    params = json.loads(text)[PROVENANCE_KEY]["params"]
    assert params["out"] == "benchmarks/results" and params["readme_file"] == "README.md"
    assert params["work"] == "w1" and params["more"] == ["x.toml", "n.toml"]
    assert str(tmp_path) not in text
    # a parameter that is not a path is recorded as parsed
    assert params["quick"] is False and params["replot"] is False
    assert isinstance(a.work, Path)  # the script itself keeps the path it was given


def test_replace_block(tmp_path):
    f = tmp_path / "results.md"
    replace_block(f, "<!-- a -->", "<!-- /a -->", "one")
    replace_block(f, "<!-- b -->", "<!-- /b -->", "two", after="<!-- /a -->")
    replace_block(f, "<!-- a -->", "<!-- /a -->", "three")
    assert f.read_text() == "<!-- a -->three<!-- /a -->\n<!-- b -->two<!-- /b -->\n"
    with pytest.raises(SystemExit, match="results.md"):
        replace_block(f, "<!-- c -->", "<!-- /c -->", "x")
