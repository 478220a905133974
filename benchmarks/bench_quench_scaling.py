"""How many FIRE iterations a packing quenched from a random start needs, against N.

    python benchmarks/bench_quench_scaling.py             # 3D phi = 0.6588, N = 512 ... 27000
    python benchmarks/bench_quench_scaling.py --quick     # N = 256 ... 1000, 2 seeds
    python benchmarks/bench_quench_scaling.py --dim 2     # 2D phi = 0.852, N = 256 ... 32768
    python benchmarks/bench_quench_scaling.py --replot

The question is the cost of the paper's scale.  Each run is the default ``jam`` path
(uniform random positions from ``default_rng(seed)``, bidisperse radii at the nominal
packing fraction, :func:`vctg_sim.packing.minimizers.fire` to ``ftol = 1e-12``, the
default ``max_iter`` raised to ``--max-iter``), at the nominal packing fraction of the
paper's densest-but-one row (3D ``A_G = 2.44e-5`` at ``N = 27000``: ``phi = 0.6588``;
2D ``A_G = 1.04e-4`` at ``N = 8192``: ``phi = 0.852``), several seeds per ``N``.

Per run: iterations, converged or why not, CPU seconds, and ``energy_renewals`` -- the
stall windows FIRE renewed because the energy still fell while the residual did not halve
(:class:`~vctg_sim.packing.minimizers.ConvergenceMonitor`).  A run with renewals is one the
residual-only stall rule would have stopped, as ``stalled``, at its first renewal.

Summary per ``N``: the median and range of the iterations, the converged fraction, the
fraction the residual-only rule would have stopped, and the growth exponent ``b`` of
``iterations ~ N^b`` (least squares on ``log iterations`` of every converged run; its
error from the scatter about the line) -- a quench from a random start coarsens, and the
iterations grow faster than the slowest elastic mode's ``N^(1/d)``.

Each run is cached in ``--work/quench_scaling/`` (one JSON per run): an interrupted
benchmark resumes where it stopped.  Results: ``benchmarks/results/bench_quench_scaling
[_2d][_quick].{json,md,png}``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, read_result, save_figure, write_result
from vctg_theory.fileio import atomic_write_text, write_json

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"

#: nominal packing fraction per dimension (the paper's rows, N A_G)
PHI = {3: 0.6588, 2: 0.852}
FTOL = 1e-12

CONFIG = {
    3: {
        "full": {"n": [512, 1000, 2048, 4096, 8000, 27000], "seeds": {27000: 2}, "default": 4},
        "quick": {"n": [256, 512, 1000], "seeds": {}, "default": 2},
        "smoke": {"n": [64, 128], "seeds": {}, "default": 1},
    },
    2: {
        "full": {"n": [256, 1024, 4096, 8192, 32768], "seeds": {32768: 2}, "default": 4},
        "quick": {"n": [256, 512, 1024], "seeds": {}, "default": 2},
        "smoke": {"n": [64, 128], "seeds": {}, "default": 1},
    },
}


def one_run(dim: int, n: int, seed: int, max_iter: int) -> dict:
    """One quench: ``jam``'s default path with the minimiser's own record."""
    from vctg_sim.packing.jammed import bidisperse_radii
    from vctg_sim.packing.minimizers import fire
    from vctg_sim.packing.pair_potential import SoftSpheres

    radii = bidisperse_radii(dim, n, PHI[dim])
    x0 = np.random.default_rng(seed).random((n, dim))
    model = SoftSpheres(radii)
    t, c = time.perf_counter(), time.process_time()
    r = fire(model, x0, ftol=FTOL, max_iter=max_iter)
    cpu, wall = time.process_time() - c, time.perf_counter() - t
    return {
        "dim": dim,
        "n": n,
        "seed": seed,
        "converged": bool(r.converged),
        "reason": r.reason,
        "n_iter": int(r.n_iter),
        "residual": float(r.residual),
        "energy_renewals": int(r.energy_renewals),
        "cpu_s": cpu,
        "wall_s": wall,
        "us_per_iter": 1e6 * cpu / max(r.n_iter, 1),
        "load": os.getloadavg()[0],
    }


def growth_exponent(runs: list) -> dict:
    """``b`` of ``iterations ~ N^b`` over the converged runs (least squares in logs)."""
    ok = [r for r in runs if r["converged"]]
    ns = sorted({r["n"] for r in ok})
    if len(ns) < 2:
        return {"b": None, "err": None, "runs": len(ok)}
    x = np.log([r["n"] for r in ok])
    y = np.log([r["n_iter"] for r in ok])
    A = np.stack([np.ones_like(x), x], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - A @ coef
    # the error from the scatter about the line: undefined for two runs
    err = None
    if len(ok) > 2:
        cov = np.linalg.inv(A.T @ A) * float(resid @ resid) / (len(ok) - 2)
        err = float(math.sqrt(cov[1, 1]))
    return {
        "b": float(coef[1]),
        "err": err,
        "log_prefactor": float(coef[0]),
        "runs": len(ok),
        "n_range": [ns[0], ns[-1]],
    }


def summarise(runs: list) -> list:
    rows = []
    for n in sorted({r["n"] for r in runs}):
        rs = [r for r in runs if r["n"] == n]
        its = [r["n_iter"] for r in rs]
        rows.append(
            {
                "n": n,
                "runs": len(rs),
                "converged": sum(r["converged"] for r in rs),
                "stopped_by_residual_only_rule": sum(r["energy_renewals"] > 0 for r in rs),
                "n_iter_median": float(np.median(its)),
                "n_iter_min": int(min(its)),
                "n_iter_max": int(max(its)),
                "cpu_s_median": float(np.median([r["cpu_s"] for r in rs])),
                "us_per_iter_median": float(np.median([r["us_per_iter"] for r in rs])),
                "reasons": sorted({r["reason"] for r in rs}),
            }
        )
    return rows


def markdown(res: dict) -> str:
    g = res["growth"]
    lines = [
        f"# FIRE iterations from a random start against N ({res['dim']}D, φ = {res['phi']})",
        "",
        f"`python benchmarks/bench_quench_scaling.py{' --dim 2' if res['dim'] == 2 else ''}"
        f"{' --quick' if res['mode'] != 'full' else ''}` — ftol {FTOL:g}, "
        f"max_iter {res['max_iter']}, CPU s in one process (load average "
        f"{res['machine']['loadavg_start'][0]:.2f} at the start).",
        "",
        "| N | runs | converged | stopped by the residual-only rule | iterations median "
        "(min – max) | CPU s median | µs / iteration |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        lines.append(
            f"| {r['n']} | {r['runs']} | {r['converged']} | "
            f"{r['stopped_by_residual_only_rule']} | {r['n_iter_median']:.0f} "
            f"({r['n_iter_min']} – {r['n_iter_max']}) | {r['cpu_s_median']:.3g} | "
            f"{r['us_per_iter_median']:.0f} |"
        )
    lines.append("")
    if g["b"] is not None:
        lines.append(
            f"Iterations grow like N^b with b = {g['b']:.2f}"
            + (f" ± {g['err']:.2f} " if g["err"] is not None else " ")
            + f"({g['runs']} converged runs, N = {g['n_range'][0]} … {g['n_range'][1]}); "
            f"the slowest elastic mode alone would give b = {1 / res['dim']:.2f}."
        )
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10.5, 4.2))
    runs = res["runs"]
    for done, face, label in ((True, "C0", "converged"), (False, "none", "not converged")):
        rs = [r for r in runs if r["converged"] == done]
        if rs:
            a1.loglog([r["n"] for r in rs], [r["n_iter"] for r in rs], "o", mfc=face,
                      mec="C0", label=label)  # fmt: skip
    old = [r for r in runs if r["energy_renewals"] > 0]
    if old:
        a1.loglog([r["n"] for r in old], [r["n_iter"] for r in old], "x", color="C3", ms=9,
                  label="stopped by a residual-only stall rule")  # fmt: skip
    g = res["growth"]
    if g["b"] is not None:
        nn = np.geomspace(min(r["n"] for r in runs), max(r["n"] for r in runs), 50)
        label = f"fit: N^{g['b']:.2f}" + (f" ± {g['err']:.2f}" if g["err"] else "")
        a1.loglog(nn, np.exp(g["log_prefactor"]) * nn ** g["b"], "-", color="0.4", label=label)
    a1.set_xlabel("N (grains)")
    a1.set_ylabel("FIRE iterations to ftol = 1e-12")
    a1.set_title(f"{res['dim']}D, φ = {res['phi']}: iterations per quench", fontsize=10)
    a1.legend(fontsize=8)
    a1.grid(True, which="major", alpha=0.3)
    a2.loglog([r["n"] for r in runs], [r["cpu_s"] for r in runs], "o", color="C1")
    a2.set_xlabel("N (grains)")
    a2.set_ylabel("CPU s per packing (one process)")
    a2.set_title("cost per packing", fontsize=10)
    a2.grid(True, which="major", alpha=0.3)
    fig.text(
        0.01,
        0.01,
        "Each point one seed: uniform random start, FIRE to the tolerance (open: did not "
        "converge within max_iter). Crosses: runs whose residual did not halve for a whole "
        "stall window while their energy fell.",
        fontsize=8,
        wrap=True,
    )
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    save_figure(fig, path)
    plt.close(fig)


def write_outputs(res: dict, out_dir: Path, stem: str) -> None:
    atomic_write_text(out_dir / f"{stem}.md", markdown(res))
    plot(res, out_dir / f"{stem}.png")


def main(argv=None) -> int:
    ap = benchmark_parser(__doc__, OUT)
    ap.add_argument("--dim", type=int, choices=(2, 3), default=3)
    ap.add_argument("--max-iter", type=int, default=400_000, help="iteration cap per run")
    ap.add_argument("--n", default=None, help="comma-separated N (default: the mode's list)")
    a = ap.parse_args(argv)
    mode = "smoke" if (a.quick and a.smoke) else "quick" if a.quick else "full"
    stem = (
        "bench_quench_scaling"
        + ("_2d" if a.dim == 2 else "")
        + ("" if mode == "full" else "_quick")
    )
    out_dir = Path(a.out)
    if a.replot:
        res = read_result(out_dir / f"{stem}.json", __file__)
        if res is None:
            return 2
        write_outputs(res, out_dir, stem)
        return 0
    if a.max_iter < 1:
        print(f"bench_quench_scaling: --max-iter must be >= 1, got {a.max_iter}", file=sys.stderr)
        return 2
    cfg = CONFIG[a.dim][mode]
    try:
        ns = cfg["n"] if a.n is None else [int(v) for v in a.n.split(",")]
    except ValueError:
        print(f"bench_quench_scaling: --n must be comma-separated integers, got {a.n!r}",
              file=sys.stderr)  # fmt: skip
        return 2
    cache = Path(a.work) / "quench_scaling"
    cache.mkdir(parents=True, exist_ok=True)
    t0, load0 = time.perf_counter(), os.getloadavg()
    runs = []
    todo = [(n, s) for n in ns for s in range(cfg["seeds"].get(n, cfg["default"]))]
    for k, (n, seed) in enumerate(todo):
        f = cache / f"{a.dim}d_n{n}_phi{PHI[a.dim]}_seed{seed}_max{a.max_iter}.json"
        if f.exists():
            r = json.loads(f.read_text())
        else:
            r = one_run(a.dim, n, seed, a.max_iter)
            write_json(f, r)
        runs.append(r)
        print(f"[{k + 1}/{len(todo)}] N={n} seed={seed}: {r['reason']} after {r['n_iter']} "
              f"iterations, {r['cpu_s']:.1f} CPU s, renewals {r['energy_renewals']}",
              flush=True)  # fmt: skip
    res = {
        "dim": a.dim,
        "phi": PHI[a.dim],
        "ftol": FTOL,
        "mode": mode,
        "max_iter": a.max_iter,
        "runs": runs,
        "rows": summarise(runs),
        "growth": growth_exponent(runs),
        "machine": {"loadavg_start": load0, "loadavg_end": os.getloadavg()},
        "wall_s": time.perf_counter() - t0,
    }
    write_result(out_dir / f"{stem}.json", res, __file__, a)
    write_outputs(res, out_dir, stem)
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
