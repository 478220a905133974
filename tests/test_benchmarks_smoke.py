"""Every benchmark script runs: its ``--quick --smoke`` mode (the quick code paths at the
smallest sizes) in a subprocess, writing into a temporary folder -- never into
``benchmarks/results/`` -- and its result records where it came from (the harness's
provenance: commit, parameters, sources).  Also: no benchmark imports another or edits
``sys.path``, and the scripts that share an ensemble agree on its configuration."""

import ast
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_script
from test_repository_paths import outside_references

from vctg_sim.benchmarking import PROVENANCE_KEY

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
RESULTS = BENCH / "results"
SCRIPTS = sorted(p.stem for p in BENCH.glob("*.py"))
HAS_JAX_MD = all(importlib.util.find_spec(m) for m in ("jax", "jax_md"))
HAS_NUMBA = importlib.util.find_spec("numba") is not None
PAPER_TABLE = Path(
    os.environ.get("VCTG_PAPER_TABLE", ROOT / "vctg_sim" / "scenes" / "paper" / "paper_table.json")
)

#: script -> (extra arguments, the result file it writes under --out, runs --replot)
RUNS = {
    "bench_budget": ([], "bench_budget_quick.json", True),
    "bench_cell": ([], "bench_cell_quick.json", True),
    "bench_corr_vs_response": ([], "bench_corr_vs_response_quick.json", True),
    "bench_crystal_linear": ([], "bench_crystal_linear_quick.json", True),
    "bench_crystal_selection": ([], "bench_crystal_selection_quick.json", True),
    "bench_estimator": (["--no-progress"], "bench_estimator_quick.json", True),
    "bench_fire_backends": ([], "bench_fire_backends_quick.json", True),
    "bench_fire_variants": ([], "bench_fire_variants_quick.json", True),
    "bench_fit": ([], "bench_fit_quick.json", True),
    "bench_floor": ([], "bench_floor_quick.json", True),
    "bench_figures": ([], "bench_figures_quick.json", False),
    "bench_interrupts": ([], "bench_interrupts_quick.json", False),
    "bench_jam": ([], "bench_jam_quick.json", True),
    "bench_jam_versions": ([], "bench_jam_versions_quick.json", False),
    "bench_mechanical_vs_emergent": (
        ["--no-progress"],
        "mechanical_vs_emergent_quick.json",
        True,
    ),
    "bench_mechanics": ([], "bench_mechanics_quick.json", True),
    "bench_minimisers": ([], "bench_minimisers_quick.json", True),
    "bench_one_lambda_3d": ([], "bench_one_lambda_3d_quick.json", True),
    "bench_quench_scaling": ([], "bench_quench_scaling_quick.json", True),
    "bench_screening": (["--no-progress"], "bench_screening_quick.json", True),
    "bench_selection_shear": ([], "bench_selection_shear_quick.json", True),
    "bench_selection_shear3d": ([], "bench_selection_shear_3d_quick.json", True),
    "bench_shear": ([], "bench_shear_quick.json", True),
    "bench_simulator": ([], "bench_simulator_quick.json", True),
    "bench_stability": ([], "bench_stability_quick.json", True),
    "bench_stability --dim=3": ([], "bench_stability_3d_quick.json", True),
    "bench_theory": ([], "bench_theory_quick.json", True),
    "readme_demo": ([], "demo_quick.json", False),
    "reproduce_paper": (["--only", "2d", "--no-progress"], "quick.json", True),
    "reproduce_paper matched": (["--only", "3d", "--no-progress"], "matched_quick.json", True),
}
NEEDS_PAPER_TABLE = ("reproduce_paper", "reproduce_paper matched")

# in the default run; minutes, so out of the quick tier (-m "not slow")
pytestmark = [pytest.mark.bench_smoke, pytest.mark.slow]


def _results_state():
    return {p: p.stat().st_mtime_ns for p in RESULTS.rglob("*") if p.is_file()}


def _run(args, cwd, timeout=900):
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_every_script_has_a_smoke_run():
    covered = {k.split()[0] for k in RUNS}
    assert covered == set(SCRIPTS), f"scripts without a smoke run: {set(SCRIPTS) - covered}"


#: smoke runs whose fits (3D rotated classes, the paper's matched rows) take minutes even at
#: n = 64: outside the default run, run by ``python -m pytest -m bench_heavy``
HEAVY = ("bench_one_lambda_3d", "bench_selection_shear3d", "reproduce_paper matched")


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.bench_heavy) if n in HEAVY else n for n in sorted(RUNS)],
)
def test_benchmark_quick_mode_runs(name, tmp_path):
    if name in NEEDS_PAPER_TABLE and not PAPER_TABLE.is_file():
        pytest.skip(f"the paper's table {PAPER_TABLE} is not here (VCTG_PAPER_TABLE)")
    script, *command = name.split()
    extra, result, replot = RUNS[name]
    out, work = tmp_path / "out", tmp_path / "work"
    args = [str(BENCH / f"{script}.py"), *command, "--quick", "--smoke"]
    args += ["--out", str(out), "--work", str(work), *extra]
    before = _results_state()
    r = _run(args, tmp_path)
    assert r.returncode == 0, f"{name} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    if script == "bench_jam" or script == "bench_mechanics":
        # the jax-md peer is optional: without it the part is skipped and said so
        assert HAS_JAX_MD or "jax-md" in r.stdout and "skip" in r.stdout
    if script == "bench_floor":
        # numba (the compiled reference loop) is optional too
        assert HAS_NUMBA or "numba" in r.stdout and "skip" in r.stdout
    text = (out / result).read_text()
    rec = json.loads(text)
    # its paths as repo_path records them: a temporary folder (outside the repository) by
    # its last part only, never by this machine's folders
    assert str(tmp_path) not in text, f"{name} recorded the path of its --out or --work"
    assert not outside_references(text), f"{name}: {outside_references(text)[:3]}"
    prov = rec[PROVENANCE_KEY]
    assert prov["script"] == f"benchmarks/{script}.py"
    assert f"benchmarks/{script}.py" in prov["sources"]
    assert any(s.startswith(("vctg_sim/", "vctg_theory/")) for s in prov["sources"])
    assert prov["params"]["quick"] is True and prov["params"]["smoke"] is True
    if replot:
        r = _run([*args, "--replot"], tmp_path)
        assert r.returncode == 0, f"{name} --replot failed:\n{r.stderr[-3000:]}"
    assert _results_state() == before, "a smoke run wrote into benchmarks/results/"


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            yield node.module.split(".")[0]


@pytest.mark.parametrize("script", SCRIPTS)
def test_no_benchmark_imports_another_or_edits_sys_path(script):
    path = BENCH / f"{script}.py"
    peers = set(SCRIPTS) & set(_imports(path))
    assert not peers, f"{script} imports the benchmarks {peers}"
    assert "sys.path" not in path.read_text(), f"{script} edits sys.path"


def _load(script):
    return load_script(BENCH / f"{script}.py", f"_bench_{script}")


def test_calibration_runs_on_the_cross_checks_pool():
    """bench_one_lambda_3d calibrates the test bench_selection_shear3d runs: same pool."""
    cal, xc = _load("bench_one_lambda_3d"), _load("bench_selection_shear3d")
    assert cal.POOLS == xc.CONFIG
    assert (cal.CLASSES, cal.ROTATED, cal.AXIAL.label) == (xc.CLASSES, xc.ROTATED, xc.AXIAL.label)
