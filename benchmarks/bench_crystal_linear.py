"""Near-crystals at linear order in their disorder: the exact small-disorder stress
correlations against the measured ones, and why the stress-only theory misfits 3D crystals.

    python benchmarks/bench_crystal_linear.py [--quick] [--replot]

Size disorder ``a_i -> a_i (1 + delta u_i)`` (``u_i`` independent, mean 0, variance 1: the
uniform draw of :func:`vctg_sim.packing.crystal.crystal_start`) perturbs a compressed
crystal's contact forces at fixed positions by ``F1 = dF/du . u``; force balance moves the
grains by ``H u_x = F1`` (``H`` the contact Hessian of the perfect crystal), and the grain
stresses change by ``delta T u`` to first order.  In a periodic crystal the response to
site ``i`` is the response to the reference site of its sublattice ``s`` translated by a
lattice vector, so in Fourier space ``sigma(q) = delta sum_i u_i e^{-i q x_i} T_s(q)`` and

    C_lin(q) = delta^2 sum_s N_s T_s(q) T_s(q)^H        (no free parameter),

the disorder-perturbation expansion of athermal crystals at linear order, evaluated
exactly on the finite periodic crystal.  ``T_s(q)`` and ``C_lin`` come from
:func:`vctg_sim.mechanics.linear_disorder_response` (one Hessian solve per site type, the
field by a central difference through the measurement's own stress field); its agreement
with fully minimised near-crystals for the same draw is in ``tests/test_disorder_expansion.py``.

Two consequences are measured on jammed near-crystals (:func:`vctg_sim.packing.crystal.
jam_crystal`, the compressions of ``bench_crystal_selection.py``, ``packings`` per point,
``delta`` from 0.005 to 0.2):

a. **Amplitude and shape**: per ``q`` the measured ``C(q)`` (mean over packings) against
   ``C_lin(q)``: the ratio of their transverse powers ``tr(E^H C E)`` (``E`` the basis of
   stresses with ``sigma . q = 0``), median over ``q`` with its scatter, and the relative
   Frobenius difference of the transverse blocks.  At small ``delta`` the ratio is 1 within
   the sampling error; its departure from 1 as ``delta`` grows marks the end of the linear
   regime.
b. **Rank** (3D): ``C_lin(q)`` has rank at most the number of sublattices not related by a
   lattice translation, on the three-dimensional transverse subspace where a Gaussian
   stress field of the stress-only theory has rank 3; its numerical rank (``linear_rank``,
   computed, not assumed) is reported.  The measured share of the transverse power in the
   largest ``rank`` eigenvalues, median over ``q``, against that of amorphous
   packings at the same pressure (``bench_crystal_selection.py``'s matched fraction) and of
   Wishart samples of the same size from an isotropic full-rank covariance: the rank
   deficit is what the cubic fits' deviance per degree of freedom of 15-20 at
   ``delta <= 0.01`` (``bench_crystal_selection.md``) measures.  In 2D the transverse
   subspace is one-dimensional and there is no rank to lose.

Writes ``benchmarks/results/bench_crystal_linear[_quick].json``, ``.png`` and ``.md``.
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
from vctg_sim.ensemble.jammed_ensemble import packing_seed
from vctg_sim.mechanics.disorder_expansion import linear_disorder_response
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing.crystal import LATTICES, jam_crystal
from vctg_sim.packing.jammed import jam
from vctg_sim.scene.schema import default_q_max
from vctg_theory.fileio import atomic_write_text
from vctg_theory.fit.spec import transverse_basis

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
SEED = 0
SETUP = {
    "triangular": dict(cells=(16, 9), phi=0.95),
    "square_binary": dict(cells=16, phi=0.96),
    "fcc": dict(cells=5, phi=0.78),
    "bcc": dict(cells=6, phi=0.77),
}
#: amorphous packings at the crystals' pressure (bench_crystal_selection.md)
AMORPHOUS = {2: dict(n=512, phi=0.9142), 3: dict(n=500, phi=0.7532)}
CONFIG = {
    "full": dict(
        lattices=("triangular", "square_binary", "fcc", "bcc"),
        deltas=(0.005, 0.01, 0.02, 0.05, 0.1, 0.2),
        packings={2: 48, 3: 32},
        setup=SETUP,
        amorphous=AMORPHOUS,
        wishart_draws=200,
    ),
    "quick": dict(
        lattices=("square_binary", "fcc", "bcc"),
        deltas=(0.005, 0.05),
        packings={2: 12, 3: 8},
        setup=SETUP,
        amorphous=AMORPHOUS,
        wishart_draws=50,
    ),
    "smoke": dict(
        lattices=("fcc",),
        deltas=(0.005,),
        packings={2: 3, 3: 3},
        setup={"fcc": dict(cells=3, phi=0.78)},
        amorphous={3: dict(n=108, phi=0.7545)},
        wishart_draws=10,
    ),
}


# ----------------------------------------------------------------------- analysis
def _outer(f: np.ndarray) -> np.ndarray:
    """``[nq, n, n]`` mean over packings of ``f f^H`` for fields ``f [P, nq, n]``."""
    return np.einsum("pqa,pqb->qab", f, np.conj(f)) / f.shape[0]


def transverse_blocks(q: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``E^H C E [nq, k, k]`` Hermitian, ``E`` the transverse basis of each ``q``."""
    E = transverse_basis(q)
    M = np.einsum("qak,qab,qbl->qkl", E, C, E)
    return 0.5 * (M + np.conj(np.swapaxes(M, -1, -2)))


def rank_share(M: np.ndarray, top: int) -> np.ndarray:
    """Share of ``tr M`` in the ``top`` largest eigenvalues, per ``q`` ``[nq]``."""
    lam = np.linalg.eigvalsh(M)[:, ::-1]
    return lam[:, :top].sum(axis=1) / lam.sum(axis=1)


def wishart_share(k: int, P: int, top: int, draws: int, nq: int, seed: int) -> dict:
    """The ``rank_share`` statistic of ``P`` complex Gaussian samples of an isotropic
    ``k x k`` covariance (full rank), median over ``nq`` draws, repeated ``draws`` times."""
    rng = np.random.default_rng(seed)
    med = []
    for _ in range(draws):
        z = (rng.standard_normal((nq, P, k)) + 1j * rng.standard_normal((nq, P, k))) / math.sqrt(2)
        M = np.einsum("qpa,qpb->qab", z, np.conj(z)) / P
        med.append(float(np.median(rank_share(M, top))))
    return {"median": float(np.median(med)), "p95": float(np.quantile(med, 0.95))}


# ------------------------------------------------------------------------- measurement
def measured_fields(lattice: str, setup: dict, delta: float, P: int, q_max: float, box):
    """Fields ``[P, nq, n]`` of ``P`` jammed near-crystals (seeds ``packing_seed(SEED, k)``)
    on the q lattice of the linear theory."""
    sc = StressCorrelation(q_max, LATTICES[lattice].dim, box=box)
    out, bad = [], 0
    for k in range(P):
        p = jam_crystal(
            lattice, setup["cells"], setup["phi"], delta=delta, seed=packing_seed(SEED, k)
        )
        bad += not (p.converged and p.jammed)
        out.append(sc.field(p))
    return np.array(out), bad


def linear_rank(q, C_lin) -> int:
    """The rank of the linear theory's transverse covariance: eigenvalues above 1e-8 of the
    largest, the median over ``q`` (the sites of a Bravais lattice's conventional cell are
    translates of one another, so fcc has rank 1 though its cell has 4 sites)."""
    lam = np.linalg.eigvalsh(transverse_blocks(q, C_lin))
    return int(np.median(np.sum(lam > 1e-8 * lam.max(axis=1, keepdims=True), axis=1)))


def compare(q, C_meas, C_lin, dim: int, sublattices: int) -> dict:
    Mm, Ml = transverse_blocks(q, C_meas), transverse_blocks(q, C_lin)
    tm = np.trace(Mm, axis1=1, axis2=2).real
    tl = np.trace(Ml, axis1=1, axis2=2).real
    ratio = tm / tl
    frob = np.linalg.norm(Mm - Ml, axis=(1, 2)) / np.linalg.norm(Ml, axis=(1, 2))
    out = {
        "power_ratio_median": float(np.median(ratio)),
        "power_ratio_iqr": [float(np.quantile(ratio, 0.25)), float(np.quantile(ratio, 0.75))],
        "frobenius_rel_median": float(np.median(frob)),
        "nq": int(q.shape[0]),
    }
    if dim == 3:
        out["rank_share_measured_median"] = float(np.median(rank_share(Mm, sublattices)))
        out["rank_share_linear_median"] = float(np.median(rank_share(Ml, sublattices)))
    return out


def run(cfg: dict) -> dict:
    res = {"lattices": {}, "amorphous": {}}
    for lat in cfg["lattices"]:
        lattice, setup = LATTICES[lat], cfg["setup"][lat]
        d = lattice.dim
        t = time.perf_counter()
        n = lattice.sites * int(np.prod(np.broadcast_to(setup["cells"], (d,))))
        q_max = default_q_max(n, d)
        lin = linear_disorder_response(lat, setup["cells"], setup["phi"], q_max)
        C_unit = lin.correlation()
        S = linear_rank(lin.q, C_unit)
        rows = []
        P = cfg["packings"][d]
        for delta in cfg["deltas"]:
            f, bad = measured_fields(lat, setup, delta, P, q_max, lin.cell)
            row = compare(lin.q, _outer(f), delta**2 * C_unit, d, S)
            row.update(delta=delta, packings=P, not_converged_or_unjammed=bad)
            rows.append(row)
            print(
                f"  {lat:13s} delta {delta:<6g} power ratio {row['power_ratio_median']:.3f} "
                f"[{row['power_ratio_iqr'][0]:.3f}, {row['power_ratio_iqr'][1]:.3f}]"
                + (f", top-{S} share {row['rank_share_measured_median']:.4f}" if d == 3 else ""),
                file=sys.stderr,
                flush=True,
            )
        entry = {
            "dim": d,
            "n": int(lin.site.size),
            "site_types": len(lin.counts),
            "sublattices": S,
            "q_max": q_max,
            "solve_residual": lin.solve_residual,
            "rows": rows,
            "wall_s": time.perf_counter() - t,
        }
        if d == 3:
            k = 3
            entry["wishart_isotropic"] = wishart_share(
                k, P, S, cfg["wishart_draws"], rows[0]["nq"], seed=SEED
            )
        res["lattices"][lat] = entry
    for d, am in cfg["amorphous"].items():
        if d != 3:
            continue  # no rank to lose in 2D
        sc = None
        fields = []
        for k in range(cfg["packings"][3]):
            p = jam(3, am["n"], phi=am["phi"], seed=packing_seed(SEED + 3, k))
            if sc is None:
                sc = StressCorrelation(default_q_max(am["n"], 3), 3, box=p.space)
            fields.append(sc.field(p))
        M = transverse_blocks(sc.q, _outer(np.array(fields)))
        res["amorphous"][str(d)] = {
            **am,
            "packings": cfg["packings"][3],
            "rank_share_median": {str(top): float(np.median(rank_share(M, top))) for top in (1, 2)},
        }
    return res


# ------------------------------------------------------------------------ outputs
def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9.5, 3.8))
    for i, (lat, e) in enumerate(res["lattices"].items()):
        c = f"C{i}"
        d = [r["delta"] for r in e["rows"]]
        med = np.array([r["power_ratio_median"] for r in e["rows"]])
        lo = np.array([r["power_ratio_iqr"][0] for r in e["rows"]])
        hi = np.array([r["power_ratio_iqr"][1] for r in e["rows"]])
        ax[0].errorbar(
            d,
            med,
            yerr=[med - lo, hi - med],
            fmt="o-",
            color=c,
            capsize=2,
            label=f"{lat} ({e['dim']}D)",
        )
        if e["dim"] == 3:
            S = e["sublattices"]
            ax[1].plot(
                d,
                [r["rank_share_measured_median"] for r in e["rows"]],
                "o-",
                color=c,
                label=f"{lat}: measured, top {S} of 3",
            )
            ax[1].axhline(
                e["wishart_isotropic"]["p95"],
                color=c,
                ls=":",
                lw=1,
                label=f"full rank (Wishart, P = {e['rows'][0]['packings']}), 95 %",
            )
    for a in res.get("amorphous", {}).values():
        ax[1].axhline(
            a["rank_share_median"]["1"],
            color="k",
            ls="--",
            lw=1,
            label="amorphous, matched P: top 1",
        )
    ax[0].axhline(1.0, color="0.4", ls=":", lw=1)
    ax[0].set_xscale("log")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("size polydispersity delta", fontsize=9)
    ax[0].set_ylabel("transverse power: measured / linear order", fontsize=9)
    ax[0].set_title("small-disorder theory, no free parameter (bars: quartiles over q)", fontsize=9)
    ax[1].set_xscale("log")
    ax[1].set_xlabel("size polydispersity delta", fontsize=9)
    ax[1].set_ylabel("share of the transverse power in the top eigenvalue(s)", fontsize=9)
    ax[1].set_title("3D: rank of the stress covariance per q", fontsize=9)
    for a in ax:
        a.tick_params(labelsize=8)
        a.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def markdown(res: dict) -> str:
    L = [
        "# Near-crystals at linear order in their disorder",
        "",
        "Measured `C(q)` (mean over packings) against the parameter-free linear-order "
        "prediction `delta^2 sum_s N_s T_s T_s^H`: the ratio of transverse powers (median and "
        "quartiles over q), the relative Frobenius difference of the transverse blocks, and "
        "(3D) the share of the transverse power in the largest `S` eigenvalues (`S` the "
        "linear theory's numerical rank on the transverse subspace).",
        "",
        "| lattice | N | rank S (linear) | δ | packings | power ratio | quartiles "
        "| rel. difference | top-S share measured | top-S share linear |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for lat, e in res["lattices"].items():
        for r in e["rows"]:
            L.append(
                f"| {lat} | {e['n']} | {e['sublattices']} | {r['delta']:g} | {r['packings']} "
                f"| {r['power_ratio_median']:.3f} | [{r['power_ratio_iqr'][0]:.3f}, "
                f"{r['power_ratio_iqr'][1]:.3f}] | {r['frobenius_rel_median']:.3f} | "
                + (
                    f"{r['rank_share_measured_median']:.4f} | {r['rank_share_linear_median']:.4f} |"
                    if e["dim"] == 3
                    else "– | – |"
                )
            )
    L.append("")
    w = [
        (lat, e["wishart_isotropic"], e["sublattices"], e["rows"][0]["packings"])
        for lat, e in res["lattices"].items()
        if e["dim"] == 3
    ]
    if w or res.get("amorphous"):
        L += ["Full-rank references for the top-S share (3D):", ""]
        for lat, ws, S, P in w:
            L.append(
                f"- isotropic complex Wishart, P = {P}, top {S} of 3: median {ws['median']:.4f}, "
                f"95 % {ws['p95']:.4f} (the {lat} rows)"
            )
        for a in res.get("amorphous", {}).values():
            L.append(
                f"- amorphous N = {a['n']} at φ = {a['phi']} (the crystals' pressure), "
                f"{a['packings']} packings: top 1 {a['rank_share_median']['1']:.4f}, top 2 "
                f"{a['rank_share_median']['2']:.4f}"
            )
        L.append("")
    return "\n".join(L)


def write_outputs(res: dict, out_dir: Path, stem: str) -> None:
    res = json.loads(json.dumps(res))
    plot(res, out_dir / f"{stem}.png")
    atomic_write_text(out_dir / f"{stem}.md", markdown(res))


def main(argv=None) -> int:
    ap = benchmark_parser(__doc__, OUT)
    a = ap.parse_args(argv)
    mode = "smoke" if (a.quick and a.smoke) else "quick" if a.quick else "full"
    stem = "bench_crystal_linear" + ("" if mode == "full" else "_quick")
    out_dir = Path(a.out)
    if a.replot:
        saved = out_dir / f"{stem}.json"
        res = read_result(saved, __file__)
        if res is None:
            return 2
        write_outputs(res, out_dir, stem)
        return 0
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    cfg = CONFIG[mode]
    res = run(cfg)
    res.update(
        mode=mode,
        config={k: v for k, v in cfg.items() if k not in ("setup", "amorphous")},
        setup=cfg["setup"],
        machine={"loadavg_start": load0, "loadavg_end": os.getloadavg()},
        wall_s=time.perf_counter() - t0,
    )
    write_result(out_dir / f"{stem}.json", res, __file__, a)
    write_outputs(res, out_dir, stem)
    print(markdown(json.loads(json.dumps(res))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
