"""Benchmark: what the general periodic cell costs (issue 10).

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

Same-process check (``--same-process``, default on): the baseline package is also
imported in this process under another name (``vctg_sim_baseline``: its modules import
each other relatively) and ``jam`` of both codes alternates seed by seed, timed with
``time.process_time`` -- no process start-up, the same interpreter and caches, so the
ratio is far less noisy than across processes.

Results: benchmarks/results/bench_cell[_quick].json and .png
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from vctg_theory.fileio import atomic_write_text  # noqa: E402

CHILD = r"""
import hashlib, json, sys, time
import numpy as np
from vctg_sim.packing.jammed import jam
dim, n, phi, seed, kind = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
kw = {}
if kind != "cube":                       # the baseline tree has no vctg_sim.packing.cell
    from vctg_sim.packing.cell import simple_shear_cell
    kw = {"cell": np.eye(dim) if kind == "identity" else simple_shear_cell(dim, 0.1)}
t, c = time.perf_counter(), time.process_time()
p = jam(dim, n, phi=phi, seed=seed, **kw)
wall, cpu = time.perf_counter() - t, time.process_time() - c
print(json.dumps(dict(wall_s=wall, cpu_s=cpu, n_iter=p.n_iter, jammed=p.jammed, residual=p.force_residual,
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


def same_process(base_tree, dim, n, phi, seeds):
    """Alternate ``jam`` of the baseline (imported as ``vctg_sim_baseline``) and of the
    current code in this process; returns rows with CPU seconds and position hashes."""
    import hashlib
    import importlib
    import shutil
    import time

    alias = os.path.join(base_tree, "_alias")
    if not os.path.isdir(os.path.join(alias, "vctg_sim_baseline")):
        shutil.copytree(
            os.path.join(base_tree, "vctg_sim"), os.path.join(alias, "vctg_sim_baseline")
        )
    sys.path.insert(0, alias)
    base = importlib.import_module("vctg_sim_baseline.packing")
    from vctg_sim.packing.jammed import jam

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
                f"same process  seed {seed}  {label:9s} {r['cpu_s']:6.2f} s cpu  {r['n_iter']} it  {r['sha']}"
            )
    sys.path.remove(alias)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--baseline-rev", default="main", help="git revision of the baseline code")
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3, help="seeds 0..repeats-1")
    ap.add_argument("--quick", action="store_true", help="N = 256, one repeat")
    ap.add_argument("--replot", action="store_true")
    ap.add_argument("--no-subprocess", action="store_true", help="only the same-process check")
    a = ap.parse_args(argv)
    stem = os.path.join(HERE, "results", "bench_cell" + ("_quick" if a.quick else ""))
    if a.replot:
        with open(stem + ".json") as f:
            plot(json.load(f), stem + ".png")
        return
    n, repeats = (256, 1) if a.quick else (a.n, a.repeats)
    dim, phi = 2, 0.88
    rows = []
    with tempfile.TemporaryDirectory() as base:
        export_tree(a.baseline_rev, base)
        same = same_process(base, dim, n, phi, range(repeats))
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
                    f"seed {seed}  {label:10s} {r['wall_s']:7.2f} s wall {r['cpu_s']:7.2f} s cpu  {r['n_iter']:6d} it  "
                    f"{1e6 * r['wall_s'] / r['n_iter']:6.1f} us/it  jammed={r['jammed']}  {r['sha']}"
                )
    out = dict(
        dim=dim, n=n, phi=phi, baseline_rev=a.baseline_rev, rows=rows, same_process_rows=same
    )
    sb = [r for r in same if r["label"] == "baseline"]
    sc = [r for r in same if r["label"] == "current"]
    sr = np.array([c["cpu_s"] / b["cpu_s"] for b, c in zip(sb, sc)])
    out["same_process_current_over_baseline_cpu"] = dict(
        per_run=sr.tolist(), median=float(np.median(sr)), mean=float(sr.mean())
    )
    out["same_process_identical_packings"] = all(b["sha"] == c["sha"] for b, c in zip(sb, sc))
    print(
        f"same process: current / baseline CPU per run {np.round(sr, 3).tolist()} (median "
        f"{np.median(sr):.3f}); identical packings: {out['same_process_identical_packings']}"
    )
    if not rows:
        os.makedirs(os.path.dirname(stem), exist_ok=True)
        atomic_write_text(stem + "_same_process.json", json.dumps(out, indent=1, default=float))
        return
    by = {
        lab: [r for r in rows if r["label"] == lab]
        for lab in ("baseline", "current", "cell = I", "shear 0.1")
    }
    out["identical_default_packings"] = all(
        b["sha"] == c["sha"] and b["n_iter"] == c["n_iter"]
        for b, c in zip(by["baseline"], by["current"])
    )
    out["identity_cell_identical"] = all(
        b["sha"] == c["sha"] for b, c in zip(by["current"], by["cell = I"])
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
                    for b, c in zip(by["baseline"], by[lab])
                ]
            )
            out[f"{lab} / baseline, {key} per iteration"] = dict(
                per_seed=ratio.tolist(), median=float(np.median(ratio))
            )
    ratio = np.array(out["current / baseline, cpu_s per iteration"]["per_seed"])
    print(
        f"current / baseline CPU time per seed {np.round(ratio, 3).tolist()} (median {np.median(ratio):.3f}); "
        f"identical packings: {out['identical_default_packings']}; cell = I identical: "
        f"{out['identity_cell_identical']}"
    )
    os.makedirs(os.path.dirname(stem), exist_ok=True)
    atomic_write_text(stem + ".json", json.dumps(out, indent=1, default=float))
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
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
