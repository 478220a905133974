"""Benchmark: what the general periodic cell costs.

    python benchmarks/bench_cell.py --baseline-rev a6cc564   # the default-path check
    python benchmarks/bench_cell.py --quick                  # N = 256, one repeat
    python benchmarks/bench_cell.py --replot

Default path: a 2D jam (phi = 0.88, N = 1024, scalar box) with the code of
``--baseline-rev`` (exported by ``git archive`` into a temporary tree) against the
current tree, in alternating subprocesses (baseline, current, baseline, ...), same seeds,
so the load of a shared machine falls on both alike.  Each subprocess times ``jam``
alone (imports excluded) and reports a hash of the positions: the two codes must produce
identical packings.  Cell path (current tree only, same process order): ``cell = I``
(the general code with the identity cell) and a simple shear ``gamma = 0.1``.

Same-process check (default on): the baseline package is also imported in this process
(:func:`load_baseline`: under its own name ``vctg_sim`` while it loads, the current modules
set aside and put back after, so its absolute imports find its own files) and ``jam`` of
both codes alternates seed by seed, timed with ``time.process_time`` -- no process
start-up, the same interpreter and caches, so the ratio is far less noisy than across
processes.  A baseline import made lazily inside a function at call time would find the
current code; the result says whether the baseline's ``jam`` came from its own tree
(``same_process_baseline_distinct``).

Results: benchmarks/results/bench_cell[_quick].json and .png
"""

from __future__ import annotations

import importlib
import importlib.util
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, save_figure, write_result

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OUT = Path(HERE) / "results"

CHILD = r"""
import hashlib, json, sys, time
import numpy as np
from vctg_sim.packing.jammed import jam
dim, n, phi, seed = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
kind = sys.argv[5]
kw = {}
if kind != "cube":                       # the baseline tree has no vctg_sim.packing.cell
    from vctg_sim.packing.cell import simple_shear_cell
    kw = {"cell": np.eye(dim) if kind == "identity" else simple_shear_cell(dim, 0.1)}
t, c = time.perf_counter(), time.process_time()
p = jam(dim, n, phi=phi, seed=seed, **kw)
wall, cpu = time.perf_counter() - t, time.process_time() - c
print(json.dumps(dict(wall_s=wall, cpu_s=cpu, n_iter=p.n_iter, jammed=p.jammed,
                      residual=p.force_residual,
                      sha=hashlib.sha256(p.positions.tobytes()).hexdigest()[:16])))
"""


def export_tree(rev: str, dest: str) -> None:
    """``git archive rev vctg_sim vctg_theory`` unpacked into ``dest``."""
    blob = subprocess.run(
        ["git", "-C", ROOT, "archive", rev, "vctg_sim", "vctg_theory"],
        check=True,
        capture_output=True,
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(blob)) as tf:
        tf.extractall(dest)


def run_child(tree, dim, n, phi, seed, kind):
    env = dict(os.environ, PYTHONPATH=tree, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    r = subprocess.run(
        [sys.executable, "-c", CHILD, str(dim), str(n), str(phi), str(seed), kind],
        capture_output=True,
        text=True,
        env=env,
        cwd=tree,
    )
    if r.returncode:
        raise RuntimeError(f"benchmark child ({tree}, {kind}, seed {seed}) failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def load_baseline(pkg_dir):
    """The ``vctg_sim.packing`` module of the tree at ``pkg_dir`` (a ``vctg_sim`` folder),
    imported in this process: the current ``vctg_sim`` modules are set aside while it loads
    (its absolute imports then resolve in its own folder) and restored after; the baseline's
    modules keep their references to each other.  ``_jam_file``: where its ``jam`` lives."""
    mine = {k: m for k, m in sys.modules.items() if k == "vctg_sim" or k.startswith("vctg_sim.")}
    for k in mine:
        del sys.modules[k]
    try:
        spec = importlib.util.spec_from_file_location(
            "vctg_sim", os.path.join(pkg_dir, "__init__.py"), submodule_search_locations=[pkg_dir]
        )
        pkg = importlib.util.module_from_spec(spec)
        sys.modules["vctg_sim"] = pkg
        spec.loader.exec_module(pkg)
        packing = importlib.import_module("vctg_sim.packing")
        packing._jam_file = sys.modules[packing.jam.__module__].__file__
    finally:
        for k in [k for k in sys.modules if k == "vctg_sim" or k.startswith("vctg_sim.")]:
            del sys.modules[k]
        sys.modules.update(mine)
    return packing


def same_process(base_tree, dim, n, phi, seeds):
    """Alternate ``jam`` of the baseline (:func:`load_baseline`) and of the current code in
    this process; returns ``(rows with CPU seconds and position hashes, whether the
    baseline's jam came from its own tree)``."""
    import hashlib
    import time

    base = load_baseline(os.path.join(base_tree, "vctg_sim"))
    from vctg_sim.packing.jammed import jam

    jam_file = base._jam_file
    distinct = os.path.realpath(jam_file).startswith(os.path.realpath(base_tree))
    if not distinct:
        print(f"same process: the baseline's jam is the current code ({jam_file})")

    rows = []
    for seed in seeds:
        for label, fn in (
            ("baseline", base.jam),
            ("current", jam),
            ("baseline", base.jam),
            ("current", jam),
        ):
            t = time.process_time()
            p = fn(dim, n, phi=phi, seed=seed)
            rows.append(
                dict(
                    label=label,
                    seed=seed,
                    cpu_s=time.process_time() - t,
                    n_iter=p.n_iter,
                    sha=hashlib.sha256(p.positions.tobytes()).hexdigest()[:16],
                )
            )
            r = rows[-1]
            print(
                f"same process  seed {seed}  {label:9s} {r['cpu_s']:6.2f} s cpu  {r['n_iter']} it  "
                f"{r['sha']}"
            )
    return rows, distinct


def main(argv=None):
    ap = benchmark_parser(__doc__, OUT, quick="N = 256, one repeat")
    ap.add_argument("--baseline-rev", default="main", help="git revision of the baseline code")
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3, help="seeds 0..repeats-1")
    ap.add_argument("--no-subprocess", action="store_true", help="only the same-process check")
    a = ap.parse_args(argv)
    stem = os.path.join(a.out, "bench_cell" + ("_quick" if a.quick else ""))
    if a.replot:
        with open(stem + ".json") as f:
            plot(json.load(f), stem + ".png")
        return
    n, repeats = (256, 1) if a.quick else (a.n, a.repeats)
    if a.quick and a.smoke:
        n = 64
    if subprocess.run(
        ["git", "-C", ROOT, "rev-parse", "--verify", "-q", a.baseline_rev], capture_output=True
    ).returncode:
        print(f"--baseline-rev: {a.baseline_rev!r} is not a revision of {ROOT}", file=sys.stderr)
        return 2
    dim, phi = 2, 0.88
    rows = []
    with tempfile.TemporaryDirectory() as base:
        export_tree(a.baseline_rev, base)
        same, distinct = same_process(base, dim, n, phi, range(repeats))
        for seed in range(0) if a.no_subprocess else range(repeats):
            for tree, kind, label in (
                (base, "cube", "baseline"),
                (ROOT, "cube", "current"),
                (ROOT, "identity", "cell = I"),
                (ROOT, "shear", "shear 0.1"),
            ):
                r = run_child(tree, dim, n, phi, seed, kind)
                r.update(label=label, seed=seed)
                rows.append(r)
                print(
                    f"seed {seed}  {label:10s} {r['wall_s']:7.2f} s wall {r['cpu_s']:7.2f} s cpu  "
                    f"{r['n_iter']:6d} it  "
                    f"{1e6 * r['wall_s'] / r['n_iter']:6.1f} us/it  jammed={r['jammed']}  "
                    f"{r['sha']}"
                )
    out = dict(
        dim=dim,
        n=n,
        phi=phi,
        baseline_rev=a.baseline_rev,
        rows=rows,
        same_process_rows=same,
        same_process_baseline_distinct=distinct,
    )
    sb = [r for r in same if r["label"] == "baseline"]
    sc = [r for r in same if r["label"] == "current"]
    sr = np.array([c["cpu_s"] / b["cpu_s"] for b, c in zip(sb, sc, strict=False)])
    out["same_process_current_over_baseline_cpu"] = dict(
        per_run=sr.tolist(), median=float(np.median(sr)), mean=float(sr.mean())
    )
    out["same_process_identical_packings"] = all(
        b["sha"] == c["sha"] for b, c in zip(sb, sc, strict=False)
    )
    print(
        f"same process: current / baseline CPU per run {np.round(sr, 3).tolist()} (median "
        f"{np.median(sr):.3f}); identical packings: {out['same_process_identical_packings']}"
    )
    if not rows:
        write_result(stem + "_same_process.json", out, __file__, a)
        return
    by = {
        lab: [r for r in rows if r["label"] == lab]
        for lab in ("baseline", "current", "cell = I", "shear 0.1")
    }
    out["identical_default_packings"] = all(
        b["sha"] == c["sha"] and b["n_iter"] == c["n_iter"]
        for b, c in zip(by["baseline"], by["current"], strict=False)
    )
    out["identity_cell_identical"] = all(
        b["sha"] == c["sha"] for b, c in zip(by["current"], by["cell = I"], strict=False)
    )
    for lab, rs in by.items():
        t = np.array([r["wall_s"] for r in rs])
        us = np.array([1e6 * r["cpu_s"] / r["n_iter"] for r in rs])
        out[lab] = dict(
            wall_s=t.tolist(),
            cpu_s=[r["cpu_s"] for r in rs],
            cpu_us_per_iter_median=float(np.median(us)),
        )
    # the median of per-seed ratios resists the bursts of a shared machine's load
    for key in ("wall_s", "cpu_s"):
        for lab in ("current", "cell = I", "shear 0.1"):
            ratio = np.array(
                [
                    c[key] / b[key] / (c["n_iter"] / b["n_iter"])
                    for b, c in zip(by["baseline"], by[lab], strict=False)
                ]
            )
            out[f"{lab} / baseline, {key} per iteration"] = dict(
                per_seed=ratio.tolist(), median=float(np.median(ratio))
            )
    ratio = np.array(out["current / baseline, cpu_s per iteration"]["per_seed"])
    print(
        f"current / baseline CPU time per seed {np.round(ratio, 3).tolist()} (median "
        f"{np.median(ratio):.3f}); "
        f"identical packings: {out['identical_default_packings']}; cell = I identical: "
        f"{out['identity_cell_identical']}"
    )
    write_result(stem + ".json", out, __file__, a)
    plot(out, stem + ".png")


def plot(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = ["baseline", "current", "cell = I", "shear 0.1"]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for k, lab in enumerate(labels):
        us = [1e6 * r["cpu_s"] / r["n_iter"] for r in out["rows"] if r["label"] == lab]
        ax.plot(np.full(len(us), k), us, "o", alpha=0.7)
        ax.bar(k, np.mean(us), alpha=0.3)
    ax.set_xticks(range(len(labels)), labels)
    ax.set_ylabel("FIRE CPU time per iteration (us)")
    ax.set_title(f"{out['dim']}D jam N={out['n']}, phi={out['phi']}")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
