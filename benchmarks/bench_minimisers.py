"""Benchmark: which of vctg's minimisers reaches the tolerance in the fewest force
evaluations from a random start, and whether they make the same packings.

    python benchmarks/bench_minimisers.py            # 2D N=1024 phi 0.88, 3D N=512 phi 0.69,
                                                     # 24 seeds, ftol 1e-4 and 1e-10
    python benchmarks/bench_minimisers.py --quick    # 2D and 3D N=256, 8 seeds
    python benchmarks/bench_minimisers.py --replot   # table and figure from the saved JSON

Per case, seed, tolerance and method, :func:`vctg_sim.packing.jammed.jam`'s own start
(``default_rng(seed).random((n, d))``, bidisperse radii, a default ``SoftSpheres``)
minimised by :func:`vctg_sim.packing.minimizers.minimize` with

* ``fire``: FIRE 2.0 as ``jam`` runs it (the Newton polish in 2D, the compiled iterations
  when numba imports);
* ``cg``: Polak-Ribiere conjugate gradient with its secant line search;
* ``lbfgs``: scipy's L-BFGS-B on the energy (20 corrections); it stops at a gradient
  tolerance set from its start's force scale, so where it stops short of ``ftol`` it is
  run again from its end point (up to 5 times, while that halves the residual), its
  evaluations counted over all runs;
* ``lbfgs+fire``: that L-BFGS to a residual of 1e-4 (the end of the coarsening), then FIRE
  from there to ``ftol`` (only for ``ftol`` below 1e-4): L-BFGS alone stops at the float64
  resolution of the energy, above 1e-10.

Recorded per run: converged or why not, iterations, force evaluations (the model's own
count: every pass over the pairs that returns forces), the final residual, CPU seconds,
and of the packing (:func:`~vctg_sim.packing.jammed.build_packing`): energy per grain,
z - z_iso, pressure, the non-rattler packing fraction, jammed, and for jammed packings the
paper's K from the Hessian moduli (:class:`~vctg_sim.mechanics.ElasticModuli`, isotropic
part of the stress response).  For FIRE also the iterations it spent above a residual of
1e-2 -- the quench's coarsening, which no finishing method shortens.

The counts are deterministic (the same on a loaded machine); CPU seconds are indicative.
A minimiser picks which minimum a start falls into, so the packings are compared as
ensembles: per case and tolerance, the jammed packings' means of energy, z - z_iso,
pressure, phi and K against FIRE's by Welch's t.

Results: ``benchmarks/results/bench_minimisers[_quick].{json,md,png}``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, read_result, save_figure, write_result
from vctg_sim.mechanics import ElasticModuli
from vctg_sim.packing.compiled_fire import compiled_available
from vctg_sim.packing.jammed import _jam_start, build_packing, check_jam_args
from vctg_sim.packing.minimizers import minimize
from vctg_theory.fileio import atomic_write_text

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
METHODS = ("fire", "cg", "lbfgs", "lbfgs+fire")
#: the residual at which ``lbfgs+fire`` hands over from L-BFGS to FIRE
HANDOVER = 1e-4
FTOLS = (1e-4, 1e-10)
#: (dim, N, phi, seeds)
CASES = {
    "full": [(2, 1024, 0.88, 24), (3, 512, 0.69, 24)],
    "quick": [(2, 256, 0.88, 8), (3, 256, 0.69, 8)],
    "smoke": [(2, 64, 0.88, 2), (3, 64, 0.69, 2)],
}
#: the compared quantities (jammed packings)
QUANTITIES = ("energy_per_grain", "z_minus_ziso", "pressure", "phi", "K_paper")
COARSENING_RESIDUAL = 1e-2
#: L-BFGS runs again from where it stopped at most this often (module docstring)
MAX_RESTARTS = 5


def one_run(method: str, dim: int, n: int, phi: float, seed: int, ftol: float) -> dict:
    """One minimisation from ``jam``'s start; its record (module docstring)."""
    first = "lbfgs" if method == "lbfgs+fire" else method
    last = "fire" if method == "lbfgs+fire" else method
    a = check_jam_args(dim, n, phi, seed=seed, ftol=ftol, method=first)
    space, radii, x0, model = _jam_start(a, seed)
    c = time.process_time()
    first_ftol = max(ftol, HANDOVER) if method == "lbfgs+fire" else ftol
    res = minimize(model, x0, method=first, ftol=first_ftol)
    iters, restarts = res.n_iter, 0
    # L-BFGS-B's gradient tolerance is set from the force scale of its start, which a
    # random start overstates: run it again from where it stopped, as a user would, while
    # that still halves the residual
    while first == "lbfgs" and not res.converged and restarts < MAX_RESTARTS:
        again = minimize(model, res.x, method="lbfgs", ftol=first_ftol)
        restarts += 1
        iters += again.n_iter
        better = again.residual < 0.5 * res.residual
        res = again
        if not better:
            break
    if method == "lbfgs+fire":
        res = minimize(model, res.x, method="fire", ftol=ftol)
        iters += res.n_iter
    t = time.perf_counter()
    p = build_packing(model, res.x, radii, space, dim, res, None, phi_nominal=a["phi"],
                      A_G=a["A_G"], ftol=ftol, seed=seed, method=last,
                      wall_time=time.perf_counter() - t)  # fmt: skip
    cpu = time.process_time() - c
    above = [it for it, r in res.history if r < COARSENING_RESIDUAL]
    return {
        "method": method,
        "dim": dim,
        "n": n,
        "phi_nominal": phi,
        "seed": seed,
        "ftol": ftol,
        "converged": bool(res.converged),
        "reason": res.reason,
        "n_iter": int(iters),
        # the model's own count, over every call on it
        "n_force_evals": int(res.n_force_evals),
        "restarts": restarts,
        "residual": float(res.residual),
        "cpu_s": cpu,
        "iterations_above_1e-2": int(above[0]) if (method == "fire" and above) else None,
        "jammed": bool(p.jammed),
        "energy_per_grain": float(p.energy) / n,
        "z_minus_ziso": float(p.z_minus_ziso),
        "pressure": float(p.pressure),
        "phi": float(p.phi),
        "K_paper": (
            float(ElasticModuli().compute(p).isotropic("stress_response").K_paper)
            if p.jammed
            else None
        ),
    }


def welch(a, b) -> float | None:
    """Welch's t of the means of ``a`` and ``b`` (None below two values each)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size < 2 or b.size < 2:
        return None
    se = float(np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size))
    return float((a.mean() - b.mean()) / se) if se > 0 else 0.0


def summarise(runs: list) -> list:
    rows = []
    # by case, the looser tolerance first
    keys = sorted({(r["dim"], r["n"], r["phi_nominal"], r["ftol"]) for r in runs},
                  key=lambda k: (k[0], k[1], k[2], -k[3]))  # fmt: skip
    for dim, n, phi, ftol in keys:
        case = [r for r in runs if (r["dim"], r["n"], r["phi_nominal"], r["ftol"]) ==
                (dim, n, phi, ftol)]  # fmt: skip
        fire = [r for r in case if r["method"] == "fire"]
        fire_evals = float(np.mean([r["n_force_evals"] for r in fire]))
        for m in METHODS:
            rs = [r for r in case if r["method"] == m]
            if not rs:
                continue
            row = {
                "dim": dim,
                "n": n,
                "phi_nominal": phi,
                "ftol": ftol,
                "method": m,
                "runs": len(rs),
                "converged": sum(r["converged"] for r in rs),
                "jammed": sum(r["jammed"] for r in rs),
                "reasons": sorted({r["reason"] for r in rs}),
                "n_iter_mean": float(np.mean([r["n_iter"] for r in rs])),
                "n_force_evals_mean": float(np.mean([r["n_force_evals"] for r in rs])),
                "force_evals_vs_fire": fire_evals
                / float(np.mean([r["n_force_evals"] for r in rs])),
                "cpu_s_mean": float(np.mean([r["cpu_s"] for r in rs])),
            }
            if m == "fire":
                above = [r["iterations_above_1e-2"] for r in rs if r["iterations_above_1e-2"]]
                row["coarsening_fraction"] = (
                    float(np.sum(above) / np.sum([r["n_iter"] for r in rs])) if above else None
                )
            for q in QUANTITIES:
                mine = [r[q] for r in rs if r["jammed"]]
                row[q] = [float(np.mean(mine)), float(np.std(mine, ddof=1) / np.sqrt(len(mine)))
                          ] if len(mine) > 1 else None  # fmt: skip
                row[f"t_{q}"] = (
                    None if m == "fire" else welch(mine, [r[q] for r in fire if r["jammed"]])
                )
            rows.append(row)
    return rows


def markdown(res: dict) -> str:
    lines = [
        "# Minimisers from a random start: force evaluations and the packings they make",
        "",
        f"`python benchmarks/bench_minimisers.py{' --quick' if res['mode'] != 'full' else ''}`"
        " — the same starts for every method; counts are deterministic, CPU s indicative.",
        "",
        "| case | ftol | method | converged / jammed of runs | iterations | force "
        "evaluations | FIRE's evaluations / this | CPU s | Welch t vs FIRE: energy, "
        "z − z_iso, P, φ, K |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def t(v):
        return "–" if v is None else f"{v:+.2f}"

    for r in res["rows"]:
        ts = ", ".join(t(r[f"t_{q}"]) for q in QUANTITIES) if r["method"] != "fire" else "–"
        lines.append(
            f"| {r['dim']}D N={r['n']} φ={r['phi_nominal']} | {r['ftol']:g} | {r['method']} | "
            f"{r['converged']} / {r['jammed']} of {r['runs']} | {r['n_iter_mean']:.0f} | "
            f"{r['n_force_evals_mean']:.0f} | {r['force_evals_vs_fire']:.2f} | "
            f"{r['cpu_s_mean']:.3g} | {ts} |"
        )
    lines.append("")
    for r in res["rows"]:
        if r["method"] == "fire" and r.get("coarsening_fraction") is not None:
            lines.append(
                f"- {r['dim']}D N={r['n']}, ftol {r['ftol']:g}: FIRE spends "
                f"{100 * r['coarsening_fraction']:.0f} % of its iterations above a residual of "
                f"{COARSENING_RESIDUAL:g} (coarsening)."
            )
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = sorted({(r["dim"], r["n"], r["phi_nominal"]) for r in res["runs"]})
    fig, axes = plt.subplots(2, len(cases), figsize=(5.2 * len(cases), 7.6), squeeze=False)
    for k, (dim, n, phi) in enumerate(cases):
        a1, a2 = axes[0, k], axes[1, k]
        for j, ftol in enumerate(FTOLS):
            for i, m in enumerate(METHODS):
                rs = [r for r in res["runs"] if (r["dim"], r["n"], r["phi_nominal"], r["ftol"],
                      r["method"]) == (dim, n, phi, ftol, m)]  # fmt: skip
                if not rs:
                    continue
                xpos = i + 0.2 * (2 * j - 1)
                ev = [r["n_force_evals"] for r in rs]
                face = f"C{j}" if all(r["converged"] for r in rs) else "none"
                a1.plot(np.full(len(ev), xpos), ev, "o", ms=4, mec=f"C{j}", mfc=face,
                        alpha=0.6, label=f"ftol {ftol:g}" if i == 0 else None)  # fmt: skip
                e = [r["energy_per_grain"] for r in rs if r["jammed"]]
                a2.plot(np.full(len(e), xpos), e, "o", ms=4, color=f"C{j}", alpha=0.6)
                # the group's mean +- standard error beside its points
                for ax, vals in ((a1, ev), (a2, e)):
                    if len(vals) > 1:
                        ax.errorbar(xpos + 0.08, np.mean(vals),
                                    yerr=np.std(vals, ddof=1) / np.sqrt(len(vals)),
                                    fmt="_", color="k", ms=8, capsize=2, lw=1)  # fmt: skip
        for ax in (a1, a2):
            ax.set_xticks(range(len(METHODS)), METHODS)
            ax.grid(True, axis="y", alpha=0.3)
        a1.set_yscale("log")
        a1.set_ylabel("force evaluations per packing")
        a1.set_title(f"{dim}D, N = {n}, φ = {phi}", fontsize=10)
        a1.legend(fontsize=8)
        a2.set_ylabel("energy per grain of the jammed packing (ε)")
    fig.text(0.01, 0.01, "Each point one seed, the same starts for every method (open: some "
             "runs of the group did not converge); black: mean ± standard error.",
             fontsize=8)  # fmt: skip
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = benchmark_parser(__doc__, OUT)
    a = ap.parse_args(argv)
    mode = "smoke" if (a.quick and a.smoke) else "quick" if a.quick else "full"
    stem = "bench_minimisers" + ("" if mode == "full" else "_quick")
    out_dir = Path(a.out)
    if a.replot:
        res = read_result(out_dir / f"{stem}.json", __file__)
        if res is None:
            return 2
    else:
        res = run(mode)
        write_result(out_dir / f"{stem}.json", res, __file__, a)
    atomic_write_text(out_dir / f"{stem}.md", markdown(res))
    plot(res, out_dir / f"{stem}.png")
    if not a.replot:
        print(markdown(res))
    return 0


def run(mode: str) -> dict:
    """Every case, seed, tolerance and method of ``mode``, in order, with progress lines."""
    compiled_available()  # loads the compiled FIRE kernels (if any) outside the clock
    t0 = time.perf_counter()
    todo = [(dim, n, phi, seed, ftol, m) for dim, n, phi, seeds in CASES[mode]
            for seed in range(seeds) for ftol in FTOLS for m in METHODS
            if m != "lbfgs+fire" or ftol < HANDOVER]  # fmt: skip
    runs = []
    for k, (dim, n, phi, seed, ftol, m) in enumerate(todo):
        r = one_run(m, dim, n, phi, seed, ftol)
        runs.append(r)
        print(f"[{k + 1}/{len(todo)}] {dim}D N={n} seed {seed} ftol {ftol:g} {m}: {r['reason']}"
              f", {r['n_force_evals']} force evaluations", flush=True)  # fmt: skip
    return {
        "mode": mode,
        "methods": list(METHODS),
        "ftols": list(FTOLS),
        "runs": runs,
        "rows": summarise(runs),
        "wall_s": time.perf_counter() - t0,
    }


if __name__ == "__main__":
    sys.exit(main())
