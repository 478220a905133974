"""Benchmark: the compiled FIRE path against the numpy reference -- the same ensemble of
packings, at what cost, and how often each stalls near jamming.

    python benchmarks/bench_fire_backends.py            # 2D N=1024 phi 0.88, 3D N=512 phi
                                                        # 0.69 and 0.642 (near jamming), 24
                                                        # seeds each
    python benchmarks/bench_fire_backends.py --quick    # 2D and 3D N=256, 8 seeds
    python benchmarks/bench_fire_backends.py --replot   # figure and table from the saved JSON

Per case and seed, :func:`vctg_sim.packing.jammed.jam` from the same start
(``default_rng(seed).random((n, d))``) to ``ftol = 1e-12``, once with the numpy FIRE
(``VCTG_SIM_BACKEND=numpy``) and once with the compiled one (``compiled``), the order
alternating with the seed, in this one process (the compiled kernels loaded first, outside
the clock).  Recorded per packing: converged, jammed, the minimiser's reason and iterations,
CPU seconds (``time.process_time``), z - z_iso, the pressure, the non-rattler packing fraction
and, for jammed packings, the Hessian moduli (:class:`~vctg_sim.mechanics.ElasticModuli`,
isotropic part of the stress response: bulk B, shear G and the paper's K).

The two paths do the same arithmetic but for the order of three sums, so from one start
they end in different minima of one energy landscape: the comparison is of ensembles.  Per
case and quantity the jammed packings' means are compared by Welch's t (|t| < 2 is "the
same ensemble" at the 5 % level for one quantity; with 7 quantities and 3 cases one |t|
between 2 and 3 is expected by chance), the stall counts side by side.  CPU time is per
packing, the ratio numpy / compiled of the medians.

Results: ``benchmarks/results/bench_fire_backends[_quick].json`` (every packing) and
``.png`` (the ensembles side by side, the time per packing).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, save_figure, write_result
from vctg_sim.mechanics import ElasticModuli
from vctg_sim.packing.compiled_fire import BACKEND_ENV, compiled_available, warm_up
from vctg_sim.packing.jammed import jam

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = Path(HERE) / "results"
FTOL = 1e-12
BACKENDS = ("numpy", "compiled")
CASES_FULL = [(2, 1024, 0.88, 24), (3, 512, 0.69, 24), (3, 512, 0.642, 24)]
CASES_QUICK = [(2, 256, 0.88, 8), (3, 256, 0.69, 8)]
CASES_SMOKE = [(2, 128, 0.88, 3), (3, 128, 0.69, 3)]
#: the compared quantities (jammed packings only)
QUANTITIES = ("z_minus_ziso", "pressure", "phi", "bulk", "shear", "K_paper", "n_iter")


def one_packing(backend: str, dim: int, n: int, phi: float, seed: int) -> dict:
    """One ``jam`` with the given FIRE path; its record (module docstring)."""
    os.environ[BACKEND_ENV] = backend
    t = time.process_time()
    p = jam(dim, n, phi=phi, seed=seed, ftol=FTOL)
    cpu = time.process_time() - t
    rec = {
        "backend": backend,
        "dim": dim,
        "n": n,
        "phi_nominal": phi,
        "seed": seed,
        "converged": bool(p.converged),
        "jammed": bool(p.jammed),
        "reason": p.reason,
        "n_iter": int(p.n_iter),
        "cpu_s": cpu,
        "z_minus_ziso": float(p.z_minus_ziso),
        "pressure": float(p.pressure),
        "phi": float(p.phi),
    }
    if p.jammed:
        iso = ElasticModuli().compute(p).isotropic("stress_response")
        rec.update(bulk=float(iso.bulk), shear=float(iso.shear), K_paper=float(iso.K_paper))
    return rec


def welch(a, b) -> dict:
    """Means with standard errors and Welch's t of two samples."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size < 2 or b.size < 2:
        return {"numpy": None, "compiled": None, "t": None, "packings": [a.size, b.size]}
    se = np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
    return {
        "numpy": [float(a.mean()), float(a.std(ddof=1) / np.sqrt(a.size))],
        "compiled": [float(b.mean()), float(b.std(ddof=1) / np.sqrt(b.size))],
        "t": float((a.mean() - b.mean()) / se) if se > 0 else 0.0,
        "packings": [int(a.size), int(b.size)],
    }


def summarise(recs) -> list:
    rows = []
    for dim, n, phi in sorted({(r["dim"], r["n"], r["phi_nominal"]) for r in recs}):
        mine = [r for r in recs if (r["dim"], r["n"], r["phi_nominal"]) == (dim, n, phi)]
        by = {b: [r for r in mine if r["backend"] == b] for b in BACKENDS}
        row = {"dim": dim, "n": n, "phi_nominal": phi, "seeds": len(by["numpy"])}
        for q in QUANTITIES:
            row[q] = welch(*([r[q] for r in by[b] if r["jammed"]] for b in BACKENDS))
        for b in BACKENDS:
            row[b] = {
                "jammed": sum(r["jammed"] for r in by[b]),
                "stalled": sum(r["reason"] == "stalled" for r in by[b]),
                "not_converged": sum(not r["converged"] for r in by[b]),
                "cpu_s_median": float(np.median([r["cpu_s"] for r in by[b]])),
            }
        row["cpu_ratio_numpy_over_compiled"] = (
            row["numpy"]["cpu_s_median"] / row["compiled"]["cpu_s_median"]
        )
        rows.append(row)
    return rows


def table_lines(rows) -> list:
    L = [
        "| case | seeds | jammed / stalled: numpy, compiled | CPU s per packing: numpy / "
        "compiled (ratio) | Welch t: z − z_iso, P, φ, B, G, K, iterations |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        ts = ", ".join("—" if r[q]["t"] is None else f"{r[q]['t']:+.2f}" for q in QUANTITIES)
        L.append(
            f"| {r['dim']}D N={r['n']} φ={r['phi_nominal']} | {r['seeds']} | "
            f"{r['numpy']['jammed']} / {r['numpy']['stalled']}, "
            f"{r['compiled']['jammed']} / {r['compiled']['stalled']} | "
            f"{r['numpy']['cpu_s_median']:.3g} / {r['compiled']['cpu_s_median']:.3g} "
            f"({r['cpu_ratio_numpy_over_compiled']:.2f}×) | {ts} |"
        )
    return L


def plot(rows, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qs = ("z_minus_ziso", "pressure", "K_paper", "n_iter")
    labels = ("z − z_iso", "pressure P (ε/L^d)", "K (paper's, Hessian)", "FIRE iterations")
    fig, axes = plt.subplots(1, len(qs) + 1, figsize=(16, 3.8), layout="constrained")
    xx = np.arange(len(rows))
    for ax, q, lab in zip(axes, qs, labels):
        for k, (b, c) in enumerate(zip(BACKENDS, ("C2", "C0"))):
            m = [r[q][b][0] if r[q][b] else np.nan for r in rows]
            e = [r[q][b][1] if r[q][b] else np.nan for r in rows]
            ax.errorbar(xx + (k - 0.5) * 0.2, m, yerr=e, fmt="o", color=c, label=b, capsize=3)
        ax.set_xticks(
            xx, [f"{r['dim']}D N={r['n']}\nφ={r['phi_nominal']}" for r in rows], fontsize=7
        )
        ax.set_title(lab + " (mean ± s.e.)", fontsize=9)
        ax.set_yscale("log" if q in ("pressure", "K_paper") else "linear")
    axes[0].legend(fontsize=8)
    ax = axes[-1]
    for k, (b, c) in enumerate(zip(BACKENDS, ("C2", "C0"))):
        ax.bar(xx + (k - 0.5) * 0.4, [r[b]["cpu_s_median"] for r in rows], 0.4, color=c, label=b)
    ax.set_xticks(xx, [f"{r['dim']}D N={r['n']}\nφ={r['phi_nominal']}" for r in rows], fontsize=7)
    ax.set_yscale("log")
    ax.set_title("CPU s per packing (median)", fontsize=9)
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = benchmark_parser(__doc__, OUT)
    args = ap.parse_args(argv)
    stem = os.path.join(args.out, "bench_fire_backends" + ("_quick" if args.quick else ""))
    if args.replot:
        with open(stem + ".json") as fh:
            d = json.load(fh)
        plot(d["rows"], stem + ".png")
        print("\n".join(table_lines(d["rows"])))
        return 0
    if not compiled_available():
        print("numba is not installed: nothing to compare (pip install numba)", file=sys.stderr)
        return 2
    cases = CASES_SMOKE if args.quick and args.smoke else CASES_QUICK if args.quick else CASES_FULL
    compile_s = warm_up()
    recs = []
    t0 = time.perf_counter()
    for dim, n, phi, k in cases:
        for seed in range(k):
            order = BACKENDS if seed % 2 == 0 else BACKENDS[::-1]
            for b in order:
                r = one_packing(b, dim, n, phi, seed)
                recs.append(r)
                print(
                    f"{dim}D N={n} φ={phi} seed {seed} {b:8s} {r['reason']:9s} "
                    f"{r['n_iter']:6d} its {r['cpu_s']:.3f} CPU s",
                    flush=True,
                )
    os.environ.pop(BACKEND_ENV, None)
    rows = summarise(recs)
    write_result(
        stem + ".json",
        {
            "ftol": FTOL,
            "cases": [list(c) for c in cases],
            "compile_s": compile_s,
            "wall_s_total": time.perf_counter() - t0,
            "rows": rows,
            "packings": recs,
        },
        __file__,
        args,
    )
    plot(rows, stem + ".png")
    print("\n".join(table_lines(rows)))
    print("wrote", stem + ".json", stem + ".png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
