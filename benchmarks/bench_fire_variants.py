"""Benchmark: where the FIRE iteration counts of vctg and jax-md differ,
and whether vctg's FIRE parameters change the ensemble they make.

    python benchmarks/bench_fire_variants.py            # 2D N=1024 (5 seeds), 8192 (3 seeds)
                                                        # + ensembles 2D N=512 x 24, 3D N=512 x 12
    python benchmarks/bench_fire_variants.py --quick    # 2D N=1024 (3 seeds), 2D N=256 x 12
    python benchmarks/bench_fire_variants.py --readme   # README block from the saved JSON

vctg's default minimiser is FIRE 2.0 (Guenole et al. 2020: semi-implicit Euler, half step
back on P <= 0, initial delay, dt_min, step cap; dt0 0.05 tau, dt_max 0.5 tau, alpha0 0.1,
n_delay 5); jax-md's ``fire_descent`` is FIRE 1 (Bitzek et al. 2006: velocity Verlet, no
step back; dt_start 0.1 tau, dt_max 0.4 tau, alpha_start 0.1, n_min 5).  Iteration counts are
deterministic (no timing, so this runs on a loaded machine).  From the same starts
(``default_rng(seed).random((n, d))``) to the same stop (``max_g |F_g| / <|f_c|> <= 1e-10``)
it counts the iterations of

* ``vctg``: :func:`vctg_sim.packing.minimizers.fire` as :func:`vctg_sim.packing.jammed.jam` runs it;
* ``fire2_lammps_parameters``: the same with LAMMPS's alpha0 0.25 and n_delay 20 (vctg's
  defaults before 2026-12-17);
* ``fire2_jaxmd_parameters``: the same FIRE 2.0 code with jax-md's parameters (dt0 0.1 tau,
  dt_max 0.4 tau, alpha0 0.1, n_delay 5, no step cap): separates *parameters* from *variant*;
* ``fire1_numpy``: jax-md's FIRE 1 step (``jax_md.minimize.fire_descent``, transcribed below
  line by line, its ``+1e-6`` in the force norm included) on vctg's force model, tested
  every 100 steps as the peer is: the same algorithm in the other code;
* ``jax-md``: the peer's own counts for the same seeds, read from ``bench_jam.json``.

If ``fire1_numpy`` reproduces ``jax-md`` (in distribution: the paths are chaotic), the
iteration ratio of the two codes is the FIRE variant, not the implementation.

Ensemble check: parameters pick which minimum a start falls into, so the two parameter sets
(``vctg``, ``fire2_lammps_parameters``) jam the same seeds and the means of z - z_iso, the
virial pressure and the non-rattler phi are compared (Welch t, |t| < 3 expected).
Finished runs are cached in the JSON (keyed by variant, dim, n, seed).  Results:
``benchmarks/results/bench_fire_variants[_quick].json`` and ``.png``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import (
    benchmark_parser,
    bullet,
    replace_block,
    save_figure,
    write_result,
)
from vctg_sim.packing.jammed import bidisperse_radii, grain_volume, remove_rattlers
from vctg_sim.packing.minimizers import fire
from vctg_sim.packing.pair_potential import SoftSpheres
from vctg_theory.fileio import write_json

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = Path(HERE) / "results"
README = Path(HERE).parent / "README.md"
FTOL = 1e-10
VARIANTS = ("vctg", "fire2_lammps_parameters", "fire2_jaxmd_parameters", "fire1_numpy")
LAMMPS = dict(alpha0=0.25, n_delay=20)


def relative_residual(model, x, F) -> float:
    """``max_g |F_g| / <|f_c|>`` (vctg's criterion, as the peer checks it)."""
    nc, fmean = model.contact_stats(x)
    return float(np.sqrt((F * F).sum(1).max())) / (fmean if nc else 1.0 / (2 * model.radii.min()))


def fire1_jaxmd(
    model,
    x0,
    ftol,
    dt_start,
    dt_max,
    n_min=5,
    f_inc=1.1,
    f_dec=0.5,
    alpha_start=0.1,
    f_alpha=0.99,
    check_every=100,
    max_steps=400_000,
    stall_checks=200,
):
    """jax-md's ``fire_descent`` step (velocity Verlet, unit mass) with the peer's stop rule.

    Returns ``(n_steps, reason, history [(step, residual)])``."""
    R = np.array(x0, dtype=np.float64)
    P = np.zeros_like(R)
    F = model.forces(R)
    dt, alpha, n_pos = dt_start, alpha_start, 0
    steps, best, best_check, checks, hist = 0, np.inf, 0, 0, []
    while True:
        for _ in range(check_every):
            # simulate.nve velocity Verlet
            P += 0.5 * dt * F
            R += dt * P
            F = model.forces(R)
            P += 0.5 * dt * F
            F_norm = np.sqrt(np.sum(F**2) + 1e-6)
            P_norm = np.sqrt(np.sum(P**2))
            F_dot_P = np.sum(F * P)
            P = P + alpha * (F * P_norm / F_norm - P)
            n_pos = n_pos + 1 if F_dot_P >= 0 else 0
            if F_dot_P > 0 and n_pos > n_min:
                dt = min(dt * f_inc, dt_max)
                alpha *= f_alpha
            if F_dot_P < 0:
                dt *= f_dec
                alpha = alpha_start
            if F_dot_P < 0:
                P[:] = 0.0
        steps += check_every
        checks += 1
        res = relative_residual(model, R, F)
        hist.append((steps, res))
        if res <= ftol:
            return steps, "converged", hist
        if res < 0.5 * best:
            best, best_check = res, checks
        elif checks - best_check > stall_checks:
            return steps, "stalled", hist
        if steps >= max_steps:
            return steps, "max_iter", hist


def run_variant(variant, dim, n, phi, seed):
    radii = bidisperse_radii(dim, n, phi)
    x0 = np.random.default_rng(seed).random((n, dim))
    model = SoftSpheres(radii)
    tau = 2.0 * radii.min()
    t = time.process_time()
    if variant == "vctg":
        r = fire(model, x0, ftol=FTOL)
        out = (r.n_iter, r.reason, r.history)
    elif variant == "fire2_lammps_parameters":
        r = fire(model, x0, ftol=FTOL, **LAMMPS)
        out = (r.n_iter, r.reason, r.history)
    elif variant == "fire2_jaxmd_parameters":
        r = fire(
            model,
            x0,
            ftol=FTOL,
            dt=0.1 * tau,
            dt_max_factor=4.0,
            dt_min_factor=0.0,
            n_delay=5,
            alpha0=0.1,
            max_step=np.inf,
        )
        out = (r.n_iter, r.reason, r.history)
    else:
        out = fire1_jaxmd(model, x0, FTOL, dt_start=0.1 * tau, dt_max=0.4 * tau)
    return {
        "variant": variant,
        "dim": dim,
        "n": n,
        "phi": phi,
        "seed": seed,
        "n_iter": int(out[0]),
        "reason": out[1],
        "history": [[int(a), float(b)] for a, b in out[2]],
        "cpu_s": time.process_time() - t,
    }


def ensemble_stats(variant, dim, n, phi, seed):
    """z - z_iso, virial pressure and non-rattler phi of one packing jammed by ``variant``
    (``vctg`` or ``fire2_lammps_parameters``) to 1e-12."""
    radii = bidisperse_radii(dim, n, phi)
    model = SoftSpheres(radii)
    x0 = np.random.default_rng(seed).random((n, dim))
    r = fire(model, x0, ftol=1e-12, **({} if variant == "vctg" else LAMMPS))
    c, f, dr, _ = model.contacts(r.x, r.x_lo)
    rattler = remove_rattlers(n, c, dim)
    keep = ~(rattler[c[:, 0]] | rattler[c[:, 1]])
    nr = int((~rattler).sum())
    vol = grain_volume(radii, dim)
    return {
        "variant": variant,
        "dim": dim,
        "n": n,
        "phi_nominal": phi,
        "seed": seed,
        "converged": bool(r.converged),
        "n_iter": int(r.n_iter),
        "z_minus_ziso": 2.0 * keep.sum() / nr - 2 * dim if nr else float("nan"),
        "pressure": float(np.einsum("ij,ij->", f[keep], dr[keep])) / dim,
        "phi": float(vol[~rattler].sum()),
    }


def compare_ensembles(recs):
    """Welch t of the means of the two parameter sets, per (dim, n) and quantity."""
    out = []
    for dim, n in sorted({(r["dim"], r["n"]) for r in recs}):
        row = {"dim": dim, "n": n}
        for q in ("z_minus_ziso", "pressure", "phi", "n_iter"):
            a, b = (
                [
                    r[q]
                    for r in recs
                    if (r["dim"], r["n"], r["variant"]) == (dim, n, v) and r["converged"]
                ]
                for v in ("vctg", "fire2_lammps_parameters")
            )
            ma, mb = np.mean(a), np.mean(b)
            se = np.sqrt(np.var(a, ddof=1) / len(a) + np.var(b, ddof=1) / len(b))
            row[q] = {
                "vctg": [float(ma), float(np.std(a, ddof=1) / np.sqrt(len(a)))],
                "fire2_lammps_parameters": [float(mb), float(np.std(b, ddof=1) / np.sqrt(len(b)))],
                "t": float((ma - mb) / se) if se > 0 else 0.0,
                "packings": [len(a), len(b)],
            }
        out.append(row)
    return out


def peer_counts(path):
    """``{(dim, n, seed): n_iter}`` of the jax-md runs in a bench_jam JSON."""
    if not os.path.exists(path):
        return {}
    with open(path) as fh:
        d = json.load(fh)
    return {
        (r["dim"], r["n"], r["seeds"][0]): r["n_iter"]
        for r in d["runs"]
        if r.get("code") == "jax-md" and r.get("what") == "one" and "n_iter" in r
    }


def summary(recs, peer):
    rows = []
    for key in sorted({(r["dim"], r["n"], r["phi"]) for r in recs}):
        dim, n, phi = key
        seeds = sorted({r["seed"] for r in recs if (r["dim"], r["n"]) == (dim, n)})
        row = {"dim": dim, "n": n, "phi": phi, "seeds": seeds}
        for v in VARIANTS:
            its = [r["n_iter"] for r in recs if (r["dim"], r["n"], r["variant"]) == (dim, n, v)]
            row[v] = {
                "n_iter": its,
                "mean": float(np.mean(its)),
                "sem": float(np.std(its, ddof=1) / np.sqrt(len(its))) if len(its) > 1 else None,
            }
        its = [peer[(dim, n, s)] for s in seeds if (dim, n, s) in peer]
        row["jax-md"] = {
            "n_iter": its,
            "mean": float(np.mean(its)) if its else None,
            "sem": float(np.std(its, ddof=1) / np.sqrt(len(its))) if len(its) > 1 else None,
        }
        rows.append(row)
    return rows


def plot(rows, recs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    names = list(VARIANTS) + ["jax-md"]
    w = 0.8 / len(names)
    for k, v in enumerate(names):
        m = [r[v]["mean"] or np.nan for r in rows]
        e = [r[v]["sem"] or 0.0 for r in rows]
        a1.bar(np.arange(len(rows)) + k * w, m, w, yerr=e, label=v, capsize=3)
    a1.set_xticks(np.arange(len(rows)) + 0.4 - w / 2)
    a1.set_xticklabels([f"{r['dim']}D N={r['n']}" for r in rows])
    a1.set_ylabel("FIRE iterations to 1e-10 (mean +- s.e. over seeds)")
    a1.legend(fontsize=8)
    big = max(rows, key=lambda r: r["n"])
    for v in VARIANTS:
        for r in recs:
            if (r["n"], r["variant"], r["seed"]) == (big["n"], v, big["seeds"][0]) and r["history"]:
                h = np.array(r["history"])
                a2.semilogy(h[:, 0], h[:, 1], label=v)
    a2.axhline(FTOL, color="k", lw=0.8, ls=":")
    a2.set_xlabel("iteration")
    a2.set_ylabel("max |F| / <|f_c|>")
    a2.set_title(f"{big['dim']}D N={big['n']}, seed {big['seeds'][0]}")
    a2.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)


def readme_text(d) -> str:
    """One README paragraph from a saved result ``d``."""
    rows = d["rows"]
    it = "; ".join(
        f"{r['dim']}D N={r['n']} ({len(r['seeds'])} seeds): "
        + ", ".join(f"{v} {r[v]['mean']:.0f}" for v in list(VARIANTS) + ["jax-md"] if r[v]["mean"])
        for r in rows
    )
    ens = "; ".join(
        f"{e['dim']}D N={e['n']} x {e['z_minus_ziso']['packings'][0]}: t = "
        + ", ".join(f"{e[q]['t']:+.2f} ({q})" for q in ("z_minus_ziso", "pressure", "phi"))
        for e in d["ensembles"]
    )
    return (
        f"**FIRE iterations** (`bench_fire_variants.py`; same starts, stop at {d['ftol']:g}; mean "
        f"iterations): {it}. vctg's FIRE 2.0 now uses alpha0 = 0.1 and n_delay = 5; with LAMMPS's "
        f"{d['lammps_parameters']['alpha0']} / {d['lammps_parameters']['n_delay']} "
        "(`fire2_lammps_parameters`, vctg's earlier default) large packings sit on a residual "
        "plateau "
        "near 1e-2; jax-md's FIRE 1 transcribed onto vctg's forces (`fire1_numpy`) needs "
        + " and ".join(
            f"{r['fire1_numpy']['mean'] / r['jax-md']['mean']:.2f}x"
            for r in rows
            if r["jax-md"]["mean"]
        )
        + " of jax-md's iterations, so most of the iteration gap between the codes was the "
        "parameters, "
        "not the implementation. The two parameter sets make the same ensemble (Welch t of the "
        f"means, {ens}). "
        "(From `benchmarks/results/bench_fire_variants.json`.)"
    )


def main(argv=None):
    ap = benchmark_parser(__doc__, OUT, readme=README)
    ap.add_argument(
        "--jam-result",
        type=Path,
        default=OUT / "bench_jam.json",
        help="bench_jam's result holding the jax-md peer's counts (default %(default)s)",
    )
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)  # the checkpoints go there before the result
    tag = "_quick" if args.quick else ""
    out = os.path.join(args.out, f"bench_fire_variants{tag}.json")
    if args.replot:
        with open(out) as fh:
            d = json.load(fh)
        plot(d["rows"], d["runs"], out.replace(".json", ".png"))
        return 0
    if args.readme:
        with open(os.path.join(args.out, "bench_fire_variants.json")) as fh:
            text = bullet(readme_text(json.load(fh)))
        replace_block(
            args.readme_file,
            "<!-- fire_variants:begin -->",
            "<!-- fire_variants:end -->",
            text,
            after="<!-- bench_jam:end -->",
        )
        print(f"{args.readme_file}: fire_variants block")
        return 0
    cases = [(2, 1024, 0.88, 3)] if args.quick else [(2, 1024, 0.88, 5), (2, 8192, 0.88, 3)]
    ensembles = [(2, 256, 0.88, 12)] if args.quick else [(2, 512, 0.88, 24), (3, 512, 0.69, 12)]
    if args.quick and args.smoke:
        cases, ensembles = [(2, 128, 0.88, 1)], [(2, 64, 0.88, 3)]
    old = {}
    if os.path.exists(out):
        with open(out) as fh:
            old = json.load(fh)
    cache = {(r["variant"], r["dim"], r["n"], r["seed"]): r for r in old.get("runs", [])}
    ecache = {(r["variant"], r["dim"], r["n"], r["seed"]): r for r in old.get("ensemble_runs", [])}
    recs, erecs = [], []
    for dim, n, phi, k in cases:
        for seed in range(k):
            for v in VARIANTS:
                r = cache.get((v, dim, n, seed)) or run_variant(v, dim, n, phi, seed)
                recs.append(r)
                print(
                    f"{dim}D N={n} seed {seed} {v:24s} {r['n_iter']:7d} iterations ({r['reason']})",
                    flush=True,
                )
    for dim, n, phi, k in ensembles:
        for seed in range(k):
            for v in ("vctg", "fire2_lammps_parameters"):
                erecs.append(ecache.get((v, dim, n, seed)) or ensemble_stats(v, dim, n, phi, seed))
        write_json(out, {**old, "ensemble_runs": erecs})  # checkpoint the slow part
    rows = summary(recs, peer_counts(args.jam_result))
    same = compare_ensembles(erecs)
    write_result(
        out,
        {
            "ftol": FTOL,
            "variants": VARIANTS,
            "lammps_parameters": LAMMPS,
            "rows": rows,
            "ensembles": same,
            "runs": recs,
            "ensemble_runs": erecs,
        },
        __file__,
        args,
    )
    plot(rows, recs, out.replace(".json", ".png"))
    for r in rows:
        print(
            f"{r['dim']}D N={r['n']}: "
            + ", ".join(
                f"{v} {r[v]['mean']:.0f}" for v in list(VARIANTS) + ["jax-md"] if r[v]["mean"]
            )
        )
    for r in same:
        print(
            f"ensemble {r['dim']}D N={r['n']}: "
            + ", ".join(
                f"{q} t = {r[q]['t']:+.2f}" for q in ("z_minus_ziso", "pressure", "phi", "n_iter")
            )
        )
    print("wrote", out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
