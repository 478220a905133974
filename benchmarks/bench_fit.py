"""Fit benchmarks on sampled Gaussian fields (vctg_theory.sampler -> vctg_theory.fit).

1. Cost vs interval width, side by side: the lmfit fit (model/Fisher errors), the sandwich
   (per-packing scores), the nu profile likelihood, and the bootstrap over packings
   (B resamples), for 2D (K) and 3D (K, nu -> lam, mu).
2. Number of packings vs standard error of the fitted moduli: reported error (mean over
   seeds) and the actual scatter over seeds, against 1/sqrt(P).

    python benchmarks/bench_fit.py [--quick] [--replot] [--out DIR]

Writes benchmarks/results/bench_fit[_quick].json and .png.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, save_figure, write_result
from vctg_theory import moduli
from vctg_theory.fit import K_nu_from_iso, fit_correlations, synthetic_correlation_data

OUT = Path(__file__).resolve().parent / "results"
TWO_PI = 2 * np.pi


def cost_vs_width(dim, quick):
    if dim == 2:
        m, v, grid, P, nq, names = moduli("isotropic", 2), dict(lam=1.0, mu=1.0), 32, 16, 8, ["K"]
    else:
        m, v, grid, P, nq, names = (
            moduli("isotropic", 3),
            dict(lam=2.0, mu=1.0),
            12,
            8,
            5,
            ["K", "nu"],
        )
    d = synthetic_correlation_data(m, v, grid, P, q_max=TWO_PI * nq, seed=1)
    rows = []
    t = time.perf_counter()
    r = fit_correlations(d, "isotropic", profile=False)
    t_fit = time.perf_counter() - t
    for nm in names:
        rows.append(
            {
                "dim": dim,
                "param": nm,
                "method": "lmfit + Fisher",
                "time_s": t_fit,
                "width68": 2 * r.error(nm, "model"),
            }
        )
        rows.append(
            {
                "dim": dim,
                "param": nm,
                "method": "sandwich (incl. fit)",
                "time_s": t_fit,
                "width68": 2 * r.stderr_sandwich[nm],
            }
        )
    if dim == 3:
        t = time.perf_counter()
        rp = fit_correlations(d, "isotropic", profile=True)
        lo, hi = rp.intervals["nu"]["ci68"]
        rows.append(
            {
                "dim": dim,
                "param": "nu",
                "method": "profile likelihood",
                "time_s": time.perf_counter() - t,
                "width68": hi - lo,
            }
        )
    for B in (20, 50) if quick else (50, 200):
        t = time.perf_counter()
        rb = fit_correlations(d, "isotropic", profile=False, bootstrap=B, seed=2)
        tb = time.perf_counter() - t
        for nm in names:
            a, b = rb.bootstrap["ci68"][nm]
            rows.append(
                {
                    "dim": dim,
                    "param": nm,
                    "method": f"bootstrap B={B}",
                    "time_s": tb,
                    "width68": b - a,
                }
            )
    return rows, {
        "grid": grid,
        "n_packings": P,
        "q_max": TWO_PI * nq,
        "n_q_half": int(d.select().q.shape[0]),
    }


def error_vs_packings(dim, quick):
    Ps = (4, 8, 16, 32) if quick else (4, 8, 16, 32, 64)
    seeds = 6 if quick else 12
    out = []
    if dim == 2:
        m, v, grid, nq = moduli("isotropic", 2), dict(lam=1.0, mu=1.0), 32, 8
    else:
        m, v, grid, nq = moduli("isotropic", 3), dict(lam=2.0, mu=1.0), 12, 5
    K0, nu0 = K_nu_from_iso(v["lam"], v["mu"], dim)
    for P in Ps:
        if dim == 3 and P < 3:
            continue
        est, err = [], []
        for s in range(seeds):
            d = synthetic_correlation_data(m, v, grid, P, q_max=TWO_PI * nq, seed=100 * P + s)
            r = fit_correlations(d, "isotropic", profile=False)
            if dim == 2:
                est.append([r.params["K"]])
                err.append([r.stderr["K"]])
            else:
                est.append([r.params["K"], r.derived["lam"]["value"], r.derived["mu"]["value"]])
                err.append([r.stderr["K"], r.derived["lam"]["stderr"], r.derived["mu"]["stderr"]])
        est, err = np.array(est), np.array(err)
        names = ["K"] if dim == 2 else ["K", "lam", "mu"]
        truth = [K0] if dim == 2 else [K0, v["lam"], v["mu"]]
        for i, nm in enumerate(names):
            out.append(
                {
                    "dim": dim,
                    "P": P,
                    "param": nm,
                    "truth": truth[i],
                    "mean_estimate": float(est[:, i].mean()),
                    "reported_stderr": float(err[:, i].mean()),
                    "scatter_over_seeds": float(est[:, i].std(ddof=1)),
                    "rel_error_rms": float(np.sqrt(np.mean((est[:, i] / truth[i] - 1) ** 2))),
                }
            )
    return out


def main(argv=None):
    a = benchmark_parser(__doc__, OUT).parse_args(argv)
    stem = "bench_fit" + ("_quick" if a.quick else "")
    jpath, ppath = a.out / f"{stem}.json", a.out / f"{stem}.png"
    if a.replot:
        plot(json.loads(jpath.read_text()), ppath)
        return
    res = {
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "quick": a.quick,
        "cost_vs_width": [],
        "setup": {},
        "error_vs_packings": [],
    }
    for dim in (2, 3):
        rows, setup = cost_vs_width(dim, a.quick)
        res["cost_vs_width"] += rows
        res["setup"][f"{dim}D"] = setup
        res["error_vs_packings"] += error_vs_packings(dim, a.quick)
    print("cost vs 68% interval width (same data set per dimension)")
    print(f"  {'dim':3s} {'param':5s} {'method':24s} {'time [s]':>9s} {'width68':>10s}")
    for r in res["cost_vs_width"]:
        print(
            f"  {r['dim']:<3d} {r['param']:5s} {r['method']:24s} {r['time_s']:9.3f} "
            f"{r['width68']:10.4g}"
        )
    print("packings vs standard error (reported = mean Fisher error; scatter = std over seeds)")
    print(
        f"  {'dim':3s} {'param':5s} {'P':>4s} {'truth':>8s} {'mean':>8s} {'reported':>9s} "
        f"{'scatter':>9s}"
    )
    for r in res["error_vs_packings"]:
        print(
            f"  {r['dim']:<3d} {r['param']:5s} {r['P']:4d} {r['truth']:8.4g} "
            f"{r['mean_estimate']:8.4g} "
            f"{r['reported_stderr']:9.3g} {r['scatter_over_seeds']:9.3g}"
        )
    write_result(jpath, res, __file__, a)
    plot(res, ppath)


def plot(res, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(11, 4))
        for r in res["cost_vs_width"]:
            mk = {
                "lmfit + Fisher": "o",
                "sandwich (incl. fit)": "s",
                "profile likelihood": "^",
            }.get(r["method"], "x")
            ax[0].scatter(
                r["time_s"],
                r["width68"] / (1 if r["param"] != "K" else 1),
                marker=mk,
                label=f"{r['dim']}D {r['param']} {r['method']}",
            )
        ax[0].set_xscale("log")
        ax[0].set_xlabel("time [s]")
        ax[0].set_ylabel("68% interval width")
        ax[0].set_title("cost vs interval width")
        ax[0].legend(fontsize=6)
        for dim, nm in ((2, "K"), (3, "K"), (3, "mu"), (3, "lam")):
            rr = [r for r in res["error_vs_packings"] if r["dim"] == dim and r["param"] == nm]
            if not rr:
                continue
            P = np.array([r["P"] for r in rr])
            rep = np.array([r["reported_stderr"] / r["truth"] for r in rr])
            sc = np.array([r["scatter_over_seeds"] / r["truth"] for r in rr])
            (line,) = ax[1].loglog(P, rep, "o-", label=f"{dim}D {nm} reported")
            ax[1].loglog(P, sc, "x--", color=line.get_color(), label=f"{dim}D {nm} scatter")
        ax[1].loglog(P, rep[0] * np.sqrt(P[0] / P), "k:", label="1/sqrt(P)")
        ax[1].set_xlabel("packings P")
        ax[1].set_ylabel("relative standard error")
        ax[1].legend(fontsize=6)
        ax[1].set_title("packings vs standard error")
        fig.tight_layout()
        save_figure(fig, path, dpi=120)
        plt.close(fig)
    except Exception as e:  # plotting is optional
        print("plot skipped:", e)


if __name__ == "__main__":
    main()
