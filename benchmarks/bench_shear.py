"""Benchmark: quasi-static simple shear of jammed packings.

    python benchmarks/bench_shear.py            # 2D N=256 phi=0.88, 3 packings, gamma to 0.2
    python benchmarks/bench_shear.py --quick    # N=128, 2 packings, gamma to 0.05
    python benchmarks/bench_shear.py --replot

Each packing (``jam`` seeds 0..k-1) is sheared with
:func:`vctg_sim.mechanics.quasistatic.simple_shear`
in steps ``d_gamma``; printed and saved per step: shear stress / pressure, |dev sigma| / P,
fabric anisotropy, contact changes, energy drops (plastic events), wall time per step,
and the first step's secant modulus ``(tau_1 - tau_0) / d_gamma``.

Results: benchmarks/results/bench_shear[_quick].json and .png
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, save_figure, write_result
from vctg_sim.mechanics.fabric import anisotropy
from vctg_sim.mechanics.quasistatic import simple_shear
from vctg_sim.packing.jammed import jam
from vctg_theory.stats import mean_sem

OUT = Path(__file__).resolve().parent / "results"


def main(argv=None):
    a = benchmark_parser(__doc__, OUT, quick="N=128, 2 packings, gamma to 0.05").parse_args(argv)
    stem = os.path.join(a.out, "bench_shear" + ("_quick" if a.quick else ""))
    if a.replot:
        with open(stem + ".json") as f:
            plot(json.load(f), stem + ".png")
        return
    n, k, gmax, dg = (128, 2, 0.05, 0.005) if a.quick else (256, 3, 0.2, 0.005)
    runs = []
    for seed in range(k):
        p = jam(2, n, phi=0.88, seed=seed)
        t = time.perf_counter()
        c = simple_shear(p, gmax, dg)
        wall = time.perf_counter() - t
        fab = np.array([anisotropy(f) for f in c.fabric])
        runs.append(
            dict(
                seed=seed,
                jammed=bool(p.jammed),
                wall_s=wall,
                s_per_step=wall / (c.strain.size - 1),
                strain=c.strain.tolist(),
                stress_ratio=c.stress_ratio.tolist(),
                deviatoric_ratio=c.deviatoric_ratio.tolist(),
                fabric_anisotropy=fab.tolist(),
                pressure=c.pressure.tolist(),
                contacts_made=c.contacts_made.tolist(),
                contacts_broken=c.contacts_broken.tolist(),
                plastic_events=c.plastic_events.tolist(),
                all_converged=bool(c.converged.all()),
                max_residual=float(c.residual.max()),
                G_first_step=float((c.shear_stress[1] - c.shear_stress[0]) / dg),
            )
        )
        r = runs[-1]
        print(
            f"seed {seed}: {wall:6.1f} s ({r['s_per_step']:.2f} s/step), converged "
            f"{r['all_converged']}, "
            f"tau/P at gamma={gmax}: {r['stress_ratio'][-1]:.3f}, plastic events "
            f"{len(r['plastic_events'])}, "
            f"contacts changed {sum(r['contacts_made']) + sum(r['contacts_broken'])}"
        )
    ratio = np.array([r["stress_ratio"] for r in runs])
    m, e = mean_sem(ratio, axis=0)
    out = dict(
        dim=2,
        n=n,
        phi=0.88,
        gamma_max=gmax,
        d_gamma=dg,
        runs=runs,
        mean_stress_ratio=np.asarray(m).tolist(),
        sem_stress_ratio=np.asarray(e).tolist(),
    )
    print(f"<tau/P> at gamma = {gmax}: {m[-1]:.3f} +- {e[-1]:.3f} over {k} packings")
    write_result(stem + ".json", out, __file__, a)
    plot(out, stem + ".png")


def plot(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(8, 3.2))
    for r in out["runs"]:
        ax[0].plot(r["strain"], r["stress_ratio"], lw=1, label=f"seed {r['seed']}")
        ax[1].plot(r["strain"], r["fabric_anisotropy"], lw=1)
    ax[0].set_xlabel(r"$\gamma$")
    ax[0].set_ylabel(r"$\tau / P$")
    ax[0].legend(fontsize=7)
    ax[1].set_xlabel(r"$\gamma$")
    ax[1].set_ylabel("fabric anisotropy |dev R| / (tr R / d)")
    fig.suptitle(
        f"quasi-static simple shear, 2D N={out['n']}, phi={out['phi']}, d_gamma={out['d_gamma']}"
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
