"""Benchmark: mechanical moduli from the Hessian (vctg_sim.mechanics.elastic_moduli) --
accuracy, speed, the G/B scaling near jamming and the mechanical side of the
mechanical-vs-emergent table.

1. Accuracy and speed on one packing per dimension: the Hessian route against finite
   differences of the quasi-static stress (strain the cell, re-minimise by Newton, the
   baseline measured in the same run) and against ``jax_md.elasticity.athermal_moduli``
   (neighbour-list energy as in jax-md's notebook; jit compile timed apart from the run).
2. Hessian spectrum: positive semi-definite, exactly d zero modes (translations), lowest
   non-trivial eigenvalues (per packing, from the series of 3).
3. G/B against phi - phi_J (O'Hern et al. 2003: exponent 1/2 for harmonic contacts):
   per seed a decompression history (``decompression_history``) with its own phi_J, each
   state in the column of the target it was jammed for (a history that skipped a target
   leaves that column empty); the exponent of mean(G/B) over seeds (bootstrap error over
   seeds: the statistical error), with all solved packings and with the inclusion rule
   (cell-unstable packings excluded); also p, G, B, z - z_iso.  Systematic errors, apart
   from the statistical ones: the spread of the exponent over the fit window (all target
   levels, without the largest, without the smallest, without both) and over the packing
   selection (all solved vs the inclusion rule), half the range of each.
4. Mechanical moduli at the paper's states (2D phi_nom = 8192 A_G for A_G = 1.05e-4,
   1.07e-4; 3D 27000 A_G for A_G = 2.44e-5, 2.56e-5), on the paper scenes' ensembles
   (same A_G rescaling to keep phi_nom, seeds ``packing_seed(0, k)``): B, G, G/B, the
   paper's K and nu from the mechanical Lame constants, unstable fraction; beside them the
   emergent K, nu from benchmarks/results/reproduce/*.json for the same N (the same
   packings). Only the dimensionless numbers compare: the emergent K is a stress-fluctuation
   amplitude (stress^2 x volume), the mechanical K a stiffness (stress).

    python benchmarks/bench_mechanics.py [--quick] [--no-jax] [--workers 2]
                                         [--only series|states|accuracy ...] [--replot]
                                         [--series-n N] [--out DIR]

Writes benchmarks/results/bench_mechanics[_quick].json and .png; ``--series-n N`` (G/B
series at N grains instead of 512, series only) writes ``bench_mechanics_series_n{N}``.
The full series: ``python benchmarks/bench_mechanics.py --only series`` (2D and 3D N = 512,
8 and 6 histories).
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib.util
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, save_figure, write_result
from vctg_sim.ensemble.jammed_ensemble import packing_seed
from vctg_sim.mechanics.elastic_moduli import ElasticModuli
from vctg_sim.mechanics.hessian import HessianModes
from vctg_sim.mechanics.moduli_ensemble import (
    INCLUSION_RULE,
    MechanicalEnsemble,
    decompression_history,
    fit_power_law,
    level_table,
    mechanical_record,
)
from vctg_sim.mechanics.strained_cell import finite_difference_moduli
from vctg_sim.packing.jammed import jam

OUT = Path(__file__).resolve().parent / "results"
REPRODUCE = os.path.join(OUT, "reproduce")
PHI_J = {2: 0.84, 3: 0.64}
PAPER_STATES = {2: [(1.05e-4, 8192), (1.07e-4, 8192)], 3: [(2.44e-5, 27000), (2.56e-5, 27000)]}


def _median_time(fn, repeats=3):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


# ------------------------------------------------------------------ 1. accuracy and speed
def jaxmd_energy_tensor(p):
    """jax-md's linear-strain energy tensor of the packing's non-rattlers:
    ``(C [d,d,d,d], converged, compile_s, run_s)``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jax_md import elasticity, energy, space

    keep = ~p.rattler
    x = p.positions[keep] + (p.positions_lo[keep] if p.positions_lo is not None else 0.0)
    radii = p.radii[keep]
    large = radii > 1.2 * radii.min()
    r_sp = np.array([radii[~large][0], radii[large][0]])
    box = jnp.eye(p.dim) * p.box
    disp, _ = space.periodic_general(box, fractional_coordinates=True)
    neighbor_fn, energy_fn = energy.soft_sphere_neighbor_list(
        disp,
        box,
        species=jnp.asarray(large.astype(np.int32)),
        sigma=jnp.asarray(r_sp[:, None] + r_sp[None, :]),
        epsilon=1.0,
        alpha=2.0,
        dr_threshold=0.2 * 2 * radii.min(),
        fractional_coordinates=True,
    )
    R = jnp.asarray(x / p.box)
    nbrs = neighbor_fn.allocate(R)
    if nbrs.did_buffer_overflow:
        raise RuntimeError("jax-md neighbour list overflowed at allocation")
    emt = jax.jit(elasticity.athermal_moduli(energy_fn, check_convergence=True))
    t = time.perf_counter()
    C, conv = emt(R, box, neighbor=nbrs)
    C.block_until_ready()
    first = time.perf_counter() - t
    run, (C, conv) = _median_time(lambda: jax.block_until_ready(emt(R, box, neighbor=nbrs)), 3)
    return np.asarray(C), bool(conv), max(first - run, 0.0), run


def accuracy_and_speed(dim, n, phi, seed, use_jax):
    p = jam(dim, n, phi, seed=seed)
    if not p.jammed:
        raise RuntimeError(f"{dim}D N={n} phi={phi} seed={seed} did not jam")
    t_ours, m = _median_time(lambda: ElasticModuli().compute(p), 5)
    # a contact that opens or closes within the step makes the difference non-linear
    # (flagged); retry with a smaller step, keep every attempt in the record
    fd_attempts = []
    for step in (1e-6, 1e-7, 1e-8):
        t_fd, fd = _median_time(
            lambda step=step: finite_difference_moduli(p, step=step, energy=True), 1
        )
        fd_attempts.append(
            dict(
                step=step,
                contacts_changed=fd.contacts_changed,
                wall_s=t_fd,
                err_stress_response=float(
                    np.abs(fd.stress_response - m.stress_response).max()
                    / np.abs(m.stress_response).max()
                ),
                err_energy=float(np.abs(fd.energy - m.energy).max() / np.abs(m.energy).max()),
            )
        )
        if not fd.contacts_changed:
            break
    t_fd_stress, _ = _median_time(lambda: finite_difference_moduli(p, step=1e-6, energy=False), 1)
    t_modes, hm = _median_time(lambda: HessianModes(n_modes=8).compute(p), 1)
    row = dict(
        dim=dim,
        n=n,
        phi=phi,
        seed=seed,
        n_nonrattlers=p.n_nonrattlers,
        pressure=p.pressure,
        cell_stable=m.cell_stable,
        hessian_s=t_ours,
        fd_s=t_fd,
        fd_stress_only_s=t_fd_stress,
        modes_s=t_modes,
        speedup_vs_fd=t_fd / t_ours,
        speedup_vs_fd_stress_only=t_fd_stress / t_ours,
        fd_step=fd.step,
        fd_attempts=fd_attempts,
        fd_contacts_changed=fd.contacts_changed,
        fd_max_residual=fd.max_residual,
        err_stress_response_vs_fd=float(
            np.abs(fd.stress_response - m.stress_response).max() / np.abs(m.stress_response).max()
        ),
        err_energy_vs_fd=float(np.abs(fd.energy - m.energy).max() / np.abs(m.energy).max()),
        solve_residual=m.solve_residual,
        force_residual=m.force_residual,
        hessian_n_zero=hm.n_zero,
        hessian_n_negative=hm.n_negative,
        hessian_psd=hm.positive_semidefinite,
        hessian_rigid_spectrum=hm.rigid_spectrum,
        hessian_lowest=hm.eigenvalues,
        hessian_k_med=hm.k_med,
    )
    if use_jax:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            C, conv, compile_s, run_s = jaxmd_energy_tensor(p)
        row.update(
            jaxmd_warnings=sorted({f"{w.category.__name__}: {w.message}" for w in caught}),
            jaxmd_converged=conv,
            jaxmd_compile_s=compile_s,
            jaxmd_run_s=run_s,
            speedup_vs_jaxmd=run_s / t_ours,
            err_energy_vs_jaxmd=float(np.abs(C - m.energy).max() / np.abs(m.energy).max()),
        )
    print(
        f"[accuracy] {dim}D N={n}: Hessian {t_ours * 1e3:.1f} ms; FD (step {fd.step:.0e}, "
        f"contacts changed: {fd.contacts_changed}) {t_fd:.2f} s "
        f"(x{row['speedup_vs_fd']:.0f}); |B - B_fd|/|B| {row['err_stress_response_vs_fd']:.2e}, "
        f"|C - C_fd|/|C| {row['err_energy_vs_fd']:.2e}"
        + (
            f"; jax-md run {row['jaxmd_run_s']:.3f} s (x{row['speedup_vs_jaxmd']:.1f}), compile "
            f"{row['jaxmd_compile_s']:.1f} s, |C - C_jaxmd|/|C| {row['err_energy_vs_jaxmd']:.2e}"
            if use_jax
            else ""
        )
        + f"; Hessian zero modes {hm.n_zero}, lowest non-trivial {hm.lowest_nontrivial[0]:.3g}"
        f" (k_med {hm.k_med:.3g})",
        flush=True,
    )
    return row


# ------------------------------------------------------------------------- 3. G/B series
def series_task(dim, n, seed, deltas):
    """One decompression history: per-state records, each with the index ``level`` of the
    target it was jammed for (top level for process pools)."""
    t = time.perf_counter()
    pk, levels, phi_J = decompression_history(dim, n, seed, deltas)
    recs = []
    for p, level in zip(pk, levels, strict=True):
        r = mechanical_record(p, modes=True)
        r["level"] = level
        r["dphi"] = p.phi_nominal - phi_J
        r["z_minus_ziso"] = p.z - 2 * dim
        recs.append({k: v for k, v in r.items() if not k.endswith("_voigt")})
    return dict(seed=seed, phi_J=phi_J, records=recs, wall_s=time.perf_counter() - t)


def _level_arrays(histories, deltas, key):
    """``[S, K]`` array of ``key`` per history and target level (NaN where missing)."""
    return level_table(histories, len(deltas), key)


#: fit windows of the G/B exponent: slices of the levels the baseline fit uses (those with
#: at least two histories), so dropping "the largest dphi" drops a level that counted
WINDOWS = {
    "all levels": (0, None),
    "without the largest dphi": (1, None),
    "without the smallest dphi": (0, -1),
    "without both": (1, -1),
}


def _array(a) -> np.ndarray:
    """A saved ``[S, K]`` table (null for NaN) back as floats."""
    return np.array([[np.nan if v is None else v for v in row] for row in a], float)


def refit_series(s: dict) -> None:
    """The fits and systematics of a saved series ``s`` redone from its arrays, in place."""
    x, G, B = _array(s["dphi"]), _array(s["G"]), _array(s["B"])
    stable = np.array(s["cell_stable"], bool)
    s["fits"]["G_over_B_ratio_of_means_all"] = fit_power_law(x, G, denominator=B)
    s["fits"]["G_over_B_ratio_of_means_rule"] = fit_power_law(x, G, stable, denominator=B)
    s["G_over_B_exponent_errors"] = exponent_systematics(x, G, B, stable)


def exponent_systematics(x, G, B, stable) -> dict:
    """The G/B exponent (ratio of level means) over :data:`WINDOWS` x packing selections
    (all solved, the inclusion rule): each fit, and the systematic errors -- half the range
    of the exponent over the windows (selection: all solved), over the selections (window:
    all levels) and over every combination -- apart from the statistical (bootstrap) error
    of the baseline (all levels, all solved)."""
    K = x.shape[1]
    usable = np.flatnonzero(np.isfinite(x).sum(0) >= 2)
    fits = {}
    for sel, mask in (("all solved", np.ones_like(stable, bool)), ("rule", stable)):
        for name, (lo, hi) in WINDOWS.items():
            cols = np.zeros(K, bool)
            cols[usable[lo:hi]] = True
            f = fit_power_law(x, G, mask & cols[None, :], denominator=B)
            fits[f"{sel} / {name}"] = {
                "exponent": f["exponent"],
                "error": f["error"],
                "levels_used": f["levels_used"],
            }

    def half_range(keys):
        v = [fits[k]["exponent"] for k in keys if np.isfinite(fits[k]["exponent"])]
        return float((max(v) - min(v)) / 2) if len(v) > 1 else None

    base = fits["all solved / all levels"]
    return {
        "fits": fits,
        "levels_in_windows": usable.tolist(),
        "exponent": base["exponent"],
        "statistical": base["error"],
        "systematic_window": half_range([f"all solved / {w}" for w in WINDOWS]),
        "systematic_selection": half_range(["all solved / all levels", "rule / all levels"]),
        "systematic_all": half_range(list(fits)),
        "definition": (
            "statistical: bootstrap s.d. over histories of the baseline (all levels, all "
            "solved); systematic: half the range of the exponent over the fit windows, over "
            "the selections, over every combination"
        ),
    }


def gb_series(dim, n, seeds, deltas, executor):
    t = time.perf_counter()
    futs = [executor.submit(series_task, dim, n, s, deltas) for s in seeds]
    hist = [f.result() for f in futs]
    x = _level_arrays(hist, deltas, "dphi")
    stable = _level_arrays(hist, deltas, "cell_stable") == 1
    gb = _level_arrays(hist, deltas, "stress_response_shear_over_bulk")
    G = _level_arrays(hist, deltas, "stress_response_shear")
    B = _level_arrays(hist, deltas, "stress_response_bulk")
    p = _level_arrays(hist, deltas, "pressure")
    dz = _level_arrays(hist, deltas, "z_minus_ziso")
    lowest = _level_arrays(hist, deltas, "hessian_lowest_nontrivial")
    fits = {}
    # ratio of level means (G/B of the ensemble-averaged moduli) and mean of per-packing G/B
    fits["G_over_B_ratio_of_means_all"] = fit_power_law(x, G, denominator=B)
    fits["G_over_B_ratio_of_means_rule"] = fit_power_law(x, G, stable, denominator=B)
    fits["G_over_B_all"] = fit_power_law(x, gb)
    fits["G_over_B_rule"] = fit_power_law(x, gb, stable)
    fits["G_all"] = fit_power_law(x, G)
    fits["B_all"] = fit_power_law(x, B)
    fits["pressure_all"] = fit_power_law(x, p)
    fits["z_minus_ziso_all"] = fit_power_law(x, dz)
    syst = exponent_systematics(x, G, B, stable)
    unstable_frac = [
        float(np.mean(~stable[np.isfinite(x[:, k]), k])) if np.isfinite(x[:, k]).any() else None
        for k in range(len(deltas))
    ]
    out = dict(
        dim=dim,
        n=n,
        seeds=list(seeds),
        deltas=list(deltas),
        phi_J=[h["phi_J"] for h in hist],
        dphi=x,
        cell_stable=stable,
        G_over_B=gb,
        G=G,
        B=B,
        pressure=p,
        z_minus_ziso=dz,
        hessian_lowest_nontrivial=lowest,
        n_levels_reached=[len(h["records"]) for h in hist],
        hessian_rigid_spectrum=[
            [r.get("hessian_rigid_spectrum") for r in h["records"]] for h in hist
        ],
        unstable_fraction=unstable_frac,
        fits=fits,
        G_over_B_exponent_errors=syst,
        alignment="by target level: column k holds the state jammed for deltas[k]",
        wall_s=time.perf_counter() - t,
    )
    f_all, f_rule = fits["G_over_B_ratio_of_means_all"], fits["G_over_B_ratio_of_means_rule"]
    print(
        f"[G/B] {dim}D N={n}, {len(seeds)} histories: phi_J = {np.nanmean(out['phi_J']):.4f} "
        f"+- {np.nanstd(out['phi_J'], ddof=1) / np.sqrt(len(seeds)):.4f}; G/B exponent "
        f"{f_all['exponent']:.3f} +- {f_all['error']:.3f} (all), {f_rule['exponent']:.3f} +- "
        f"{f_rule['error']:.3f} (rule); p {fits['pressure_all']['exponent']:.3f} +- "
        f"{fits['pressure_all']['error']:.3f}; G {fits['G_all']['exponent']:.3f} +- "
        f"{fits['G_all']['error']:.3f}; B {fits['B_all']['exponent']:.3f}; z - z_iso "
        f"{fits['z_minus_ziso_all']['exponent']:.3f}; unstable fraction per level "
        f"{[None if u is None else round(u, 2) for u in unstable_frac]} ({out['wall_s']:.0f} s)",
        flush=True,
    )

    def fmt(v):
        return "n/a" if v is None else f"{v:.3f}"

    print(
        f"[G/B] {dim}D exponent {fmt(syst['exponent'])} +- {fmt(syst['statistical'])} (stat) "
        f"+- {fmt(syst['systematic_window'])} (window) +- {fmt(syst['systematic_selection'])} "
        f"(selection); all combinations: +- {fmt(syst['systematic_all'])}",
        flush=True,
    )
    return out


# --------------------------------------------------------------------- 4. paper's states
def _jam_task(dim, n, A_G, seed):
    return jam(dim, n, A_G=A_G, seed=seed)


def _emergent(dim, A_G, n):
    """Emergent K, nu of the same state from reproduce_paper's committed results: the run
    at the same N (same scenes, seeds and protocol: the same packings) if there is one."""
    for name in sorted(os.listdir(REPRODUCE)) if os.path.isdir(REPRODUCE) else []:
        if not name.endswith(".json"):
            continue
        with open(os.path.join(REPRODUCE, name)) as fh:
            rows = json.load(fh).get("rows", [])
        for r in rows:
            if (
                r.get("dim") == dim
                and r.get("N") == n
                and r.get("A_G_paper") is not None
                and np.isclose(r["A_G_paper"], A_G, rtol=1e-3)
            ):
                return dict(
                    N=r["N"],
                    packings=r["packings"],
                    K=r["K"]["value"],
                    K_sem=r["K"]["stderr"],
                    nu=r["nu"]["value"],
                    nu_sem=r["nu"]["stderr"],
                    nu_identified=r["nu"]["identified"],
                    P_G=r["P_G"]["mean"],
                    K_N_over_P2=r.get("K_N_over_P2"),
                    objective=r.get("objective"),
                    source=f"benchmarks/results/reproduce/{name}",
                )
    return None


def paper_states(dim, n, packings, executor):
    rows = []
    for A_G, n_paper in PAPER_STATES[dim]:
        phi = n_paper * A_G
        t = time.perf_counter()
        # the paper scenes' ensembles: A_G rescaled to keep phi_nom, seeds packing_seed(0, k)
        futs = [
            executor.submit(_jam_task, dim, n, n_paper * A_G / n, packing_seed(0, k))
            for k in range(packings)
        ]
        pk = [f.result() for f in futs]
        ens = MechanicalEnsemble(modes=False).compute(pk)
        s, sa = ens.summary, ens.summary_all_solved

        def g(summ, k):
            return (summ[k]["mean"], summ[k]["sem"]) if k in summ else (None, None)

        row = dict(
            dim=dim,
            n=n,
            A_G_paper=A_G,
            phi_nominal=phi,
            packings=packings,
            excluded=ens.excluded,
            rule=INCLUSION_RULE,
            mean_rule={
                k: g(s, k)
                for k in (
                    "phi",
                    "z",
                    "pressure",
                    "stress_response_bulk",
                    "stress_response_shear",
                    "stress_response_shear_over_bulk",
                    "stress_response_K_paper",
                    "stress_response_nu_paper",
                    "stress_response_poisson_standard",
                    "energy_shear_over_bulk",
                    "energy_nu_paper",
                    "stress_response_anisotropy",
                )
            },
            mean_all_solved={
                k: g(sa, k)
                for k in (
                    "stress_response_shear_over_bulk",
                    "stress_response_nu_paper",
                    "stress_response_K_paper",
                    "pressure",
                )
            },
            seeds=[p.seed for p in pk],
            emergent=_emergent(dim, A_G, n),
            wall_s=time.perf_counter() - t,
        )
        if s["n"]:
            # dimensionless: K_mech / P and the emergent K N / P^2 (K is a stress-fluctuation
            # amplitude, units stress^2 x volume: not a modulus)
            row["K_mech_over_P"] = s["stress_response_K_paper"]["mean"] / s["pressure"]["mean"]
        e = row["emergent"]
        mr = row["mean_rule"]
        print(
            f"[states] {dim}D N={n} phi_nom={phi:.4f}: {s['n']}/{packings} included "
            f"(excluded {ens.excluded}); G/B = {mr['stress_response_shear_over_bulk'][0]:.4f}"
            f" +- {mr['stress_response_shear_over_bulk'][1]:.4f}, nu_paper = "
            f"{mr['stress_response_nu_paper'][0]:.4f} +- {mr['stress_response_nu_paper'][1]:.4f},"
            f" K_mech = {mr['stress_response_K_paper'][0]:.4g}, P = {mr['pressure'][0]:.4g}"
            + (
                f"; emergent (N={e['N']}, {e['objective']}): K = {e['K']:.4g}, nu = "
                f"{e['nu']:.3f} +- {e['nu_sem'] if e['nu_sem'] is None else round(e['nu_sem'], 3)}"
                f" (identified: {e['nu_identified']}), P_G = {e['P_G']:.4g}"
                if e
                else ""
            ),
            flush=True,
        )
        rows.append(row)
    return rows


# -------------------------------------------------------------------------------- figure
def plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def level_mean(a):
        a = np.asarray(a, float)
        cnt = np.isfinite(a).sum(0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(cnt > 0, np.nansum(a, 0) / cnt, np.nan)

    fig, ax = plt.subplots(2, 2, figsize=(11, 8.5))
    colors = {2: "C0", 3: "C3"}
    for s in res["series"]:
        d, c = s["dim"], colors[s["dim"]]
        x = np.asarray(s["dphi"], float)
        G, B = np.asarray(s["G"], float), np.asarray(s["B"], float)
        st = np.asarray(s["cell_stable"], bool)
        ax[0, 0].scatter(x[st], (G / B)[st], s=9, color=c, alpha=0.35)
        ax[0, 0].scatter(x[~st], (G / B)[~st], s=9, color=c, marker="x", alpha=0.35)
        f = s["fits"]["G_over_B_ratio_of_means_all"]
        X, Y = np.asarray(f["X"], float), np.asarray(f["Y"], float)
        ax[0, 0].plot(
            X,
            Y,
            "o-",
            color=c,
            label=f"{d}D N={s['n']}: mean G / mean B, slope {f['exponent']:.2f} ± {f['error']:.2f}",
        )
        ax[0, 1].plot(
            X,
            level_mean(s["pressure"]),
            "s-",
            color=c,
            label=f"{d}D p (slope {s['fits']['pressure_all']['exponent']:.2f})",
        )
        ax[0, 1].plot(
            X,
            level_mean(G),
            "^-",
            color=c,
            alpha=0.7,
            label=f"{d}D G (slope {s['fits']['G_all']['exponent']:.2f})",
        )
        ax[0, 1].plot(X, level_mean(B), "v--", color=c, alpha=0.7, label=f"{d}D B")
        uf = [np.nan if u is None else u for u in s["unstable_fraction"]]
        ax[1, 0].plot(level_mean(x), uf, "o-", color=c, label=f"{d}D N={s['n']}")
    xx = np.geomspace(1e-3, 1e-1, 10)
    ax[0, 0].plot(xx, 0.8 * xx**0.5, "k:", label="slope 1/2")
    for a in (ax[0, 0], ax[0, 1]):
        a.set_xscale("log")
        a.set_yscale("log")
        a.set_xlabel(r"$\phi - \phi_J$")
        a.legend(fontsize=7)
    ax[0, 0].set_ylabel("G / B (stress response; x = cell-unstable)")
    ax[0, 1].set_ylabel(r"moduli, pressure ($\epsilon/L^d$)")
    ax[1, 0].set_xscale("log")
    ax[1, 0].set_xlabel(r"$\phi - \phi_J$")
    ax[1, 0].set_ylabel("fraction with a negative Mandel eigenvalue")
    ax[1, 0].legend(fontsize=8)
    labels, ours, fd, jx = [], [], [], []
    for r in res.get("accuracy", []):
        labels.append(f"{r['dim']}D N={r['n']}")
        ours.append(r["hessian_s"])
        fd.append(r["fd_s"])
        jx.append(r.get("jaxmd_run_s", np.nan))
    xi = np.arange(len(labels))
    ax[1, 1].bar(xi - 0.27, ours, 0.27, label="vctg Hessian route")
    ax[1, 1].bar(xi, jx, 0.27, label="jax-md athermal_moduli (run, jit apart)")
    ax[1, 1].bar(xi + 0.27, fd, 0.27, label="finite differences (Newton re-minimisation)")
    ax[1, 1].set_xticks(xi, labels)
    ax[1, 1].set_yscale("log")
    ax[1, 1].set_ylabel("wall time per packing (s)")
    ax[1, 1].legend(fontsize=7)
    fig.suptitle("Mechanical moduli from the Hessian: G/B scaling, cell stability, speed")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = benchmark_parser(__doc__, OUT)
    ap.add_argument("--no-jax", action="store_true", help="skip the jax-md peer")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--only",
        nargs="+",
        choices=("series", "states", "accuracy"),
        help="recompute only these sections; the others are kept from the JSON",
    )
    ap.add_argument(
        "--refit",
        action="store_true",
        help="redo the series' power-law fits and systematics from the saved arrays (no "
        "simulation); the result keeps the provenance of the run that made them",
    )
    ap.add_argument(
        "--series-n",
        type=int,
        default=None,
        help="the G/B series at N grains (series only; own result file)",
    )
    args = ap.parse_args(argv)
    out_dir = args.out
    tag = "_quick" if args.quick else ""
    if args.series_n is not None:
        if args.quick or (args.only and args.only != ["series"]):
            ap.error("--series-n: the G/B series only (no --quick, --only series)")
        args.only = ["series"]
        tag = f"_series_n{args.series_n}"
    jpath = os.path.join(out_dir, f"bench_mechanics{tag}.json")
    ppath = os.path.join(out_dir, f"bench_mechanics{tag}.png")
    if args.replot:
        with open(jpath) as fh:
            plot(json.load(fh), ppath)
        return
    if args.refit:
        with open(jpath) as fh:
            res = json.load(fh)
        for s in res["series"]:
            refit_series(s)
        made = res.pop("provenance", None)
        res["refit_of"] = {"provenance": made, "sections": res.get("recomputed_sections")}
        write_result(jpath, res, __file__, args)
        with open(jpath) as fh:
            plot(json.load(fh), ppath)
        print(f"refitted {jpath} from its saved arrays")
        return
    use_jax = not args.no_jax
    if use_jax and (
        importlib.util.find_spec("jax") is None or importlib.util.find_spec("jax_md") is None
    ):
        print("jax-md unavailable; skipping the peer (pip install jax-md to compare)")
        use_jax = False
    if args.quick and args.smoke:
        acc = [(2, 64, 0.86, 1), (3, 64, 0.68, 1)]
        ser = [(2, 64, range(2)), (3, 64, range(2))]
        deltas = list(np.geomspace(0.05, 0.01, 3))
        states = {2: (64, 3), 3: (64, 3)}
    elif args.quick:
        acc = [(2, 128, 0.86, 1), (3, 128, 0.68, 1)]
        ser = [(2, 128, range(4)), (3, 128, range(3))]
        deltas = list(np.geomspace(0.05, 0.005, 3))
        states = {2: (256, 4), 3: (256, 3)}
    else:
        acc = [(2, 256, 0.86, 1), (2, 1024, 0.86, 1), (3, 256, 0.68, 1), (3, 1024, 0.68, 1)]
        n_ser = args.series_n or 512
        ser = [(2, n_ser, range(8)), (3, n_ser, range(6))]
        deltas = list(np.geomspace(0.08, 0.001, 8))
        states = {2: (1024, 6), 3: (1024, 6)}
    t0 = time.perf_counter()
    sections = set(args.only or ("series", "states", "accuracy"))
    old = {}
    if args.only and args.series_n is None:
        with open(jpath) as fh:
            old = json.load(fh)
    res = dict(
        host=platform.node(),
        python=platform.python_version(),
        quick=args.quick,
        workers=args.workers,
        rule=INCLUSION_RULE,
        definitions=(
            "stress_response = d tau/d eps after re-minimisation (Cauchy, "
            "tension positive); energy = (1/V) d2U/d eps2 of the relaxed "
            "energy (jax-md's tensor); bulk = T_iijj/d^2, shear = "
            "(T_ijij - T_iijj/d)/((d-1)(d+2)); G/B, nu, K use stress_response"
        ),
    )
    if args.series_n is not None:
        res["note"] = (
            f"the G/B series alone at N = {args.series_n} (the full series is N = 512: "
            "python benchmarks/bench_mechanics.py --only series)"
        )
    # the process pool forks: run it before jax (multithreaded) is imported
    with cf.ProcessPoolExecutor(max_workers=args.workers) as ex:
        t = time.perf_counter()
        res["series"] = (
            [gb_series(d, n, list(seeds), deltas, ex) for d, n, seeds in ser]
            if "series" in sections
            else old["series"]
        )
        res["series_wall_s"] = (
            time.perf_counter() - t if "series" in sections else old.get("series_wall_s")
        )
        if args.series_n is None:
            t = time.perf_counter()
            res["states"] = (
                [row for d in (2, 3) for row in paper_states(d, *states[d], ex)]
                if "states" in sections
                else old["states"]
            )
            res["states_wall_s"] = (
                time.perf_counter() - t if "states" in sections else old.get("states_wall_s")
            )
    if args.series_n is None:
        t = time.perf_counter()
        res["accuracy"] = (
            [accuracy_and_speed(d, n, phi, s, use_jax) for d, n, phi, s in acc]
            if "accuracy" in sections
            else old["accuracy"]
        )
        res["accuracy_wall_s"] = (
            time.perf_counter() - t if "accuracy" in sections else old.get("accuracy_wall_s")
        )
    res["recomputed_sections"] = sorted(sections)
    res["total_wall_s"] = time.perf_counter() - t0
    write_result(jpath, res, __file__, args)
    with open(jpath) as fh:
        plot(json.load(fh), ppath)
    print(f"wrote {jpath} and {ppath} ({res['total_wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
