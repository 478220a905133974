"""Does the corrected paper protocol give the force-balanced moduli?

    python benchmarks/bench_estimator.py [--quick] [--workers 1] [--from-json]

Ensembles (``vctg_sim.ensemble.jammed_ensemble.make_ensemble``, cached and resumable under
``benchmarks/work/estimator-*``): 2D N = 1024 x 12 packings at phi = 0.88 and 3D N = 2048 x 8
at phi = 0.69 (N = 2048 rather than 1024 in 3D: at N = 1024, L / d_small = 11 and
q_max d_small = 0.5 holds no lattice vector).  ``--quick``: 2D N = 256 x 6, 3D N = 256 x 4.
The bench_screening ensembles are not reused: none is at phi = 0.88 in 2D, and its 3D
N = 1024 set has too few lattice shells at small q_max.

Each packing's Fourier field is measured once up to q_max d_small = 2 with
:class:`vctg_sim.observables.stress_correlation.StressCorrelation` in both protocols:
``'force_balanced'``
(the raw lattice sum) and ``'paper'`` (each packing's mean grain stress subtracted; its
density ``rho(q)`` and mean stress give the per-packing leak,
:func:`vctg_sim.observables.stress_correlation.mean_subtraction_leak`).  The isotropic class is
fitted by the
Whittle likelihood (:func:`vctg_theory.fit.fit_correlations`) with three estimators:

* (a) ``force_balanced`` -- the raw field;
* (b) ``paper_leak_ignored`` -- the paper's field fitted as if it were the theory's;
* (c) ``paper_leak_modelled`` -- the paper's field, the measured mean leak added to the
  model (``CorrelationData.from_fields(..., leak_samples=...)``).

at q_max d_small = 0.5, 1, 1.5, 2 (a value with no lattice vector is skipped and listed).
Differences (c) - (a) and (b) - (a) are given in units of the combined error
``hypot(err_a, err_x)`` (as if independent) and of the paired jackknife error over packings
(the estimators share the packings, so the paired error is the one that tests them).  The
Gauss residual ``|q . sigma(q)| / (|q| |sigma(q)|)`` of fields (a) and (b) per |q| shell
(:func:`vctg_sim.scene.measure.gauss_check`) and the leak-to-signal ratio on the transverse
subspace (what the Whittle likelihood sees) are recorded; fit wall times per estimator are
in the JSON.

Writes ``benchmarks/results/bench_estimator[_quick].json``, ``.png`` and ``.md`` (verdict);
``--packings-3d N`` (a power check: more 3D packings from the same cached folder, the first
N) writes them with the suffix ``_p3d<N>``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, repo_path, save_figure, write_result
from vctg_sim.ensemble.jammed_ensemble import cached_ensemble
from vctg_sim.observables.stress_correlation import StressCorrelation, mean_subtraction_leak
from vctg_sim.packing.jammed import PHI_J
from vctg_sim.scene.measure import gauss_check
from vctg_theory.defaults import SANDWICH_MIN_PACKINGS
from vctg_theory.fileio import atomic_write_text
from vctg_theory.fit import NU_MAX, CorrelationData, fit_correlations, transverse_basis
from vctg_theory.stats import jackknife_se, mean_sem_scalar
from vctg_theory.warnlog import WarningLog

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
WORK = HERE / "work"
QD = (0.5, 1.0, 1.5, 2.0)  # q_max * d_small
ESTIMATORS = {
    "force_balanced": "(a) force-balanced field",
    "paper_leak_ignored": "(b) paper protocol, leak ignored",
    "paper_leak_modelled": "(c) paper protocol, leak modelled",
}
REF = "force_balanced"
AGREE_SIGMA = 2.0  # |difference| below this many errors: agree
CONFIG = {
    "full": {
        2: {"n": 1024, "packings": 12, "phi": 0.88},
        3: {"n": 2048, "packings": 8, "phi": 0.69},
    },
    "quick": {2: {"n": 256, "packings": 6, "phi": 0.88}, 3: {"n": 256, "packings": 4, "phi": 0.69}},
    "smoke": {2: {"n": 64, "packings": 4, "phi": 0.88}, 3: {"n": 64, "packings": 5, "phi": 0.69}},
}


# ----------------------------------------------------------------------------- ensembles and fields
def ensemble(dim, n, phi, packings, workers, progress):
    """Jammed, converged packings of one state (made or reused under benchmarks/work)."""
    out = WORK / f"estimator-{dim}d-n{n}-phi{phi:.4f}"
    used, info = cached_ensemble(out, dim, n, phi, packings, workers, progress)
    info["dir"] = repo_path(out)
    return [p for p, _ in used], info


def measure(packings, dim, q_top):
    """Fields of both protocols and the paper protocol's per-packing leak.

    Returns ``(q [nq, d], {estimator: CorrelationData}, info)``; ``info`` has the wall times,
    the identity check ``max |C_paper - leak - C_fb| / max |C_fb|`` and the per-shell
    diagnostics."""
    t = time.perf_counter()
    fb = StressCorrelation(q_top, dim)
    Fa = np.array([fb.field(p) for p in packings])  # [P, nq, n]
    t_fb = time.perf_counter() - t
    t = time.perf_counter()
    pp = StressCorrelation(q_top, dim, protocol="paper")
    Fb, rho, sbar = [], [], []
    for p in packings:
        Fb.append(pp.field(p))
        rho.append(pp.last_density)
        sbar.append(pp.last_mean_stress)
    Fb = np.array(Fb)
    leak = mean_subtraction_leak(Fb, np.array(rho), np.array(sbar))  # [P, nq, n, n]
    t_pp = time.perf_counter() - t
    q = fb.q
    data = {
        "force_balanced": CorrelationData.from_fields(q, Fa),
        "paper_leak_ignored": CorrelationData.from_fields(q, Fb),
        "paper_leak_modelled": CorrelationData.from_fields(q, Fb, leak_samples=leak),
    }
    Ca = data["force_balanced"].C
    ident = float(
        np.abs(data["paper_leak_ignored"].C - data["paper_leak_modelled"].leak - Ca).max()
        / np.abs(Ca).max()
    )
    ga, gb = gauss_check(q, Fa), gauss_check(q, Fb)
    # what the Whittle likelihood sees: the leak against the signal on {q_i sigma_ij = 0}
    E = transverse_basis(q)

    def proj(C):
        return np.einsum("qak,qab,qak->q", E, C.real, E)  # trace on the subspace

    ratio = proj(data["paper_leak_modelled"].leak) / proj(Ca)
    shell = np.rint(np.linalg.norm(q, axis=1) / (2 * np.pi)).astype(int)
    info = {
        "time_s_force_balanced": t_fb,
        "time_s_paper_with_leak": t_pp,
        "identity_rel_err": ident,
        "gauss_q": ga["gauss_q"],
        "gauss_force_balanced": ga["gauss_residual"],
        "gauss_paper": gb["gauss_residual"],
        "leak_to_signal": [float(np.median(ratio[shell == k])) for k in np.unique(shell)],
    }
    return q, data, info


# ----------------------------------------------------------------------------- fits
def fit_one(data, q_max, dim, profile="auto"):
    """One Whittle fit of the isotropic class -> record (values, errors, time, warnings)."""
    log = WarningLog()
    t = time.perf_counter()
    with log:
        try:
            r = fit_correlations(data, "isotropic", q_max=q_max, profile=profile)
        except (np.linalg.LinAlgError, ValueError, RuntimeError) as e:
            return {
                "failed": f"{type(e).__name__}: {e}",
                "fit_time_s": time.perf_counter() - t,
                "warnings": log.lines,
            }
    rec = {
        "K": r.params["K"],
        "K_err": r.error("K"),
        "success": bool(r.success),
        "error_method": r.error_method,
        "fit_time_s": time.perf_counter() - t,
        "timing_breakdown_s": dict(r.timing),
        "warnings": log.lines + list(r.warnings.lines),
        "notes": list(r.notes),
    }
    if dim == 3:
        rec.update(
            nu=r.params["nu"], nu_err=r.error("nu"), nu_ci68=r.intervals.get("nu", {}).get("ci68")
        )
    return rec


def jackknife(data, q_max, dim):
    """Leave-one-packing-out estimates ``{estimator: {name: [P]}}`` (no profile intervals)."""
    P = data[REF].n_packings
    names = ("K", "nu") if dim == 3 else ("K",)
    out = {e: {nm: [] for nm in names} for e in data}
    for j in range(P):
        keep = [i for i in range(P) if i != j]
        for e, d in data.items():
            r = fit_correlations(d.resample(keep), "isotropic", q_max=q_max, profile=False)
            for nm in names:
                out[e][nm].append(r.params[nm])
    return {e: {nm: np.array(v) for nm, v in x.items()} for e, x in out.items()}


def differences(est, jk, dim):
    """(x) - (a) for x in (b), (c): value, combined error, paired jackknife error, sigmas."""
    out = {}
    a = est[REF]
    for x in ("paper_leak_ignored", "paper_leak_modelled"):
        b = est[x]
        if "failed" in a or "failed" in b:
            out[x] = {"failed": a.get("failed") or b.get("failed")}
            continue
        out[x] = {}
        for nm in ("K", "nu") if dim == 3 else ("K",):
            v = b[nm] - a[nm]
            comb = float(np.hypot(a[f"{nm}_err"], b[f"{nm}_err"]))
            paired = jackknife_se(jk[x][nm] - jk[REF][nm])
            out[x][nm] = {
                "value": v,
                "relative": v / a[nm] if nm == "K" else None,
                "combined_err": comb,
                "sigma_combined": v / comb if comb > 0 else None,
                "paired_jk_err": paired,
                "sigma_paired": v / paired if paired > 0 else None,
            }
        kd = out[x]["K"]
        if x == "paper_leak_modelled" and "K" in out.get("paper_leak_ignored", {}):
            # only where the paper protocol's bias is resolved (beyond the agreement threshold,
            # paired)
            bias = out["paper_leak_ignored"]["K"]
            kd["bias_removed"] = (
                1 - kd["value"] / bias["value"]
                if abs(bias["sigma_paired"] or 0) >= AGREE_SIGMA
                else None
            )
    for e in est:
        if "failed" not in est[e]:
            est[e]["K_jk_err"] = jackknife_se(jk[e]["K"])
            if dim == 3:
                est[e]["nu_jk_err"] = jackknife_se(jk[e]["nu"])
    return out


def state(dim, n, phi, packings, workers, progress):
    t0 = time.perf_counter()
    used, ens = ensemble(dim, n, phi, packings, workers, progress)
    if len(used) < (3 if dim == 3 else 2):
        return {
            "dim": dim,
            "n": n,
            "phi_nominal": phi,
            "ensemble": ens,
            "skipped": f"only {len(used)} jammed packings",
        }
    d_small = 2 * float(np.min(used[0].radii))
    P = {
        k: mean_sem_scalar(np.array([getattr(p, k) for p in used]))
        for k in ("pressure", "phi", "z_minus_ziso")
    }
    log = WarningLog()
    with log:
        q, data, info = measure(used, dim, QD[-1] / d_small * (1 + 1e-9))
    qn = np.linalg.norm(q, axis=1)
    fit_one(
        data[REF], QD[-1] / d_small, dim
    )  # warm-up (kernel caches): fit times compare like with like
    rows, skipped = [], []
    for x in QD:
        q_max = x / d_small
        inside = qn <= q_max * (1 + 1e-12)
        if not np.any(inside):
            skipped.append(
                {"qd": x, "q_max": q_max, "reason": "no lattice vector (2 pi / L > q_max)"}
            )
            continue
        est = {e: fit_one(d, q_max, dim) for e, d in data.items()}
        with log:
            jk = (
                jackknife(data, q_max, dim)
                if not any("failed" in v for v in est.values())
                else None
            )
        diff = differences(est, jk, dim) if jk is not None else {}
        rows.append(
            {
                "qd": x,
                "q_max": q_max,
                "n_q": int(inside.sum()),
                "n_shells": int(np.unique(np.round(qn[inside], 9)).size),
                "estimators": est,
                "differences": diff,
            }
        )
    return {
        "dim": dim,
        "n": n,
        "phi_nominal": phi,
        "phi_minus_phiJ": phi - PHI_J[dim],
        "n_packings": len(used),
        "d_small": d_small,
        "pressure": {"mean": P["pressure"][0], "sem": P["pressure"][1]},
        "phi": {"mean": P["phi"][0], "sem": P["phi"][1]},
        "z_minus_ziso": {"mean": P["z_minus_ziso"][0], "sem": P["z_minus_ziso"][1]},
        "error_rule": (
            f"sandwich errors from {SANDWICH_MIN_PACKINGS} packings on, model (Fisher) errors below"
        ),
        "ensemble": ens,
        "measure": info,
        "rows": rows,
        "skipped_q_max": skipped,
        "warnings": log.lines,
        "time_s": time.perf_counter() - t0,
    }


# ----------------------------------------------------------------------------- verdict
def verdict(res) -> dict:
    v = {"agree_sigma": AGREE_SIGMA}
    for s in res["states"]:
        if "skipped" in s:
            continue
        names = ("K", "nu") if s["dim"] == 3 else ("K",)
        e = {"n_q_max": len(s["rows"]), "qd": [r["qd"] for r in s["rows"]]}
        for x in ("paper_leak_ignored", "paper_leak_modelled"):
            for nm in names:
                ds = [r["differences"].get(x, {}).get(nm) for r in s["rows"]]
                ds = [d for d in ds if d]
                e[f"{x}_{nm}_sigma_combined"] = [d["sigma_combined"] for d in ds]
                e[f"{x}_{nm}_sigma_paired"] = [d["sigma_paired"] for d in ds]
                e[f"{x}_{nm}_within_combined"] = sum(
                    abs(d["sigma_combined"] or 0) < AGREE_SIGMA for d in ds
                )
                e[f"{x}_{nm}_within_paired"] = sum(
                    abs(d["sigma_paired"] or 0) < AGREE_SIGMA for d in ds
                )
            e[f"{x}_K_relative_pct"] = [
                100 * r["differences"][x]["K"]["relative"]
                for r in s["rows"]
                if "K" in r["differences"].get(x, {})
            ]
        e["bias_removed_pct"] = [
            100 * r["differences"]["paper_leak_modelled"]["K"]["bias_removed"]
            for r in s["rows"]
            if (r["differences"].get("paper_leak_modelled", {}).get("K") or {}).get("bias_removed")
            is not None
        ]
        e["gauss_first_shell"] = {
            "force_balanced": s["measure"]["gauss_force_balanced"][0],
            "paper": s["measure"]["gauss_paper"][0],
        }
        e["gauss_max"] = {
            "force_balanced": float(np.max(s["measure"]["gauss_force_balanced"])),
            "paper": float(np.max(s["measure"]["gauss_paper"])),
        }
        e["leak_to_signal_range"] = [
            float(np.min(s["measure"]["leak_to_signal"])),
            float(np.max(s["measure"]["leak_to_signal"])),
        ]
        if s["dim"] == 3:
            e["nu"] = {x: [r["estimators"][x].get("nu") for r in s["rows"]] for x in ESTIMATORS}
        # reported error against the scatter over packings (nu pinned at 1/2: no scatter, left out)
        e["jk_over_reported"] = {
            f"{x}_{nm}": [
                r["estimators"][x][f"{nm}_jk_err"] / r["estimators"][x][f"{nm}_err"]
                for r in s["rows"]
                if "failed" not in r["estimators"][x]
                and not (nm == "nu" and r["estimators"][x]["nu"] >= NU_MAX - 1e-6)
            ]
            for x in ESTIMATORS
            for nm in names
        }
        top = s["rows"][-1]["differences"].get("paper_leak_modelled", {}).get("K")
        e["paired_resolution_K_pct_top"] = (
            None
            if not top
            else 100 * AGREE_SIGMA * top["paired_jk_err"] / s["rows"][-1]["estimators"][REF]["K"]
        )
        e["fit_time_s"] = {
            x: sum(r["estimators"][x]["fit_time_s"] for r in s["rows"]) for x in ESTIMATORS
        }
        v[f"{s['dim']}D"] = e
    return v


def sig_list(xs):
    return ", ".join("—" if x is None else f"{x:+.1f}" for x in xs)


def verdict_text(res) -> list:
    """Plain statements, every number from ``res['verdict']`` and the states."""
    v = res["verdict"]
    out = []
    for s in res["states"]:
        e = v.get(f"{s['dim']}D")
        if not e:
            continue
        m = e["n_q_max"]
        qd = ", ".join(f"{x:g}" for x in e["qd"])
        head = (
            f"**{s['dim']}D** (N = {s['n']} × {s['n_packings']} packings, φ = {s['phi_nominal']}, "
            f"q_max d_small = {qd}): "
        )
        c, b = "paper_leak_modelled", "paper_leak_ignored"
        txt = (
            head + f"(c) − (a) in K: {sig_list(e[f'{c}_K_sigma_combined'])} combined σ "
            f"({e[f'{c}_K_within_combined']} of {m} within {AGREE_SIGMA:g} σ), "
            f"{sig_list(e[f'{c}_K_sigma_paired'])} paired σ ({e[f'{c}_K_within_paired']} of {m} "
            "within); "
            f"relative {', '.join(f'{x:+.1f}' for x in e[f'{c}_K_relative_pct'])} %. "
            f"(b) − (a) in K: {sig_list(e[f'{b}_K_sigma_combined'])} combined σ, "
            f"{sig_list(e[f'{b}_K_sigma_paired'])} paired σ; relative "
            f"{', '.join(f'{x:+.1f}' for x in e[f'{b}_K_relative_pct'])} %. Where that bias is "
            "resolved "
            f"(≥ {AGREE_SIGMA:g} paired σ, {len(e['bias_removed_pct'])} of {m} q_max) the leak "
            "model removes "
            f"{', '.join(f'{x:.0f}' for x in e['bias_removed_pct']) or '—'} % of it."
        )
        if s["dim"] == 3:

            def nus(x, e=e):
                return ", ".join("—" if y is None else f"{y:.3f}" for y in e["nu"][x])

            txt += (
                f" ν: (a) {nus(REF)}; (b) {nus(b)}; (c) {nus(c)}; (c) − (a) "
                f"{sig_list(e[f'{c}_nu_sigma_combined'])} combined σ, "
                f"{sig_list(e[f'{c}_nu_sigma_paired'])} "
                f"paired σ."
            )
        jr = e["jk_over_reported"]

        def rng(xs):
            return "—" if not xs else f"{min(xs):.2g}–{max(xs):.2g}"

        txt += (
            f" Jackknife s.e. / reported s.e. of K: (a) {rng(jr[f'{REF}_K'])}, (b) "
            f"{rng(jr[f'{b}_K'])}, "
            f"(c) {rng(jr[f'{c}_K'])}."
        )
        txt += (
            " Gauss residual at the first shell: (a) "
            f"{e['gauss_first_shell']['force_balanced']:.3g}, "
            f"(b) {e['gauss_first_shell']['paper']:.3g} (largest over shells ≤ q_max d_small = 2: "
            f"{e['gauss_max']['force_balanced']:.3g} / {e['gauss_max']['paper']:.3g}); leak / "
            "signal "
            "on the transverse subspace "
            f"{e['leak_to_signal_range'][0]:.2g}–{e['leak_to_signal_range'][1]:.2g}."
        )
        out.append(txt)
    return out


def agreement_summary(res) -> str:
    """One sentence: do (c) and (a) agree within errors, per dimension?"""
    v = res["verdict"]
    parts = []
    for dim in (2, 3):
        e = v.get(f"{dim}D")
        if not e:
            continue
        c = "paper_leak_modelled"
        names = ("K", "nu") if dim == 3 else ("K",)
        m = e["n_q_max"]
        comb = all(e[f"{c}_{nm}_within_combined"] == m for nm in names)
        pair = all(e[f"{c}_{nm}_within_paired"] == m for nm in names)
        what = " and ".join(names).replace("nu", "ν")
        if comb and pair:
            parts.append(
                f"{dim}D: (c) and (a) agree in {what} within {AGREE_SIGMA:g} σ at every q_max, "
                "combined "
                "and paired errors alike"
            )
        elif comb:
            parts.append(
                f"{dim}D: (c) and (a) agree in {what} within the combined errors at every q_max, "
                "but "
                f"the paired jackknife test (same packings) resolves a difference beyond "
                f"{AGREE_SIGMA:g} σ at some q_max — the leak model does not reproduce the "
                "force-balanced estimate exactly"
            )
        elif pair:
            parts.append(
                f"{dim}D: (c) and (a) differ in {what} beyond {AGREE_SIGMA:g} combined σ at some "
                "q_max but "
                f"lie within {AGREE_SIGMA:g} paired σ at every q_max — not resolved at this "
                "ensemble size"
            )
        else:
            parts.append(
                f"{dim}D: (c) and (a) differ in {what} beyond {AGREE_SIGMA:g} σ at some q_max, "
                "combined "
                "and paired — a finding: the modelled leak does not recover the force-balanced "
                "moduli there"
            )
        jr = e["jk_over_reported"][f"{c}_K"]
        res_pct = e["paired_resolution_K_pct_top"]
        if jr and max(jr) > 1.5:
            parts[-1] += (
                f" (caveat: the scatter of (c)'s K over packings is up to {max(jr):.1f}× its "
                "reported "
                f"error, so the combined-σ test flatters it; the paired test at this ensemble size "
                f"resolves only |ΔK| ≳ {res_pct:.0f} % at the largest q_max)"
            )
        elif res_pct is not None:
            parts[-1] += f" (the paired test resolves |ΔK| ≳ {res_pct:.1f} % at the largest q_max)"
    return "; ".join(parts) + "."


# ----------------------------------------------------------------------------- output
def fmt(v, e=None, nd=4):
    if v is None:
        return "—"
    return f"{v:.{nd}g}" + ("" if e is None else f" ± {e:.2g}")


def write_markdown(res, path):
    sizes = ", ".join(
        f"{s['dim']}D N = {s['n']} × {s.get('n_packings', '—')}" for s in res["states"]
    )
    L = [
        f"# Estimator check: force-balanced field vs the paper protocol with and without its leak "
        f"({sizes})\n",
        "Every number below is in `"
        + res["files"]["json"]
        + "` (`"
        + res["command"]
        + "`). Isotropic class, Whittle likelihood of the lattice "
        "correlations, the same packings for all three estimators: (a) the force-balanced field, "
        "(b) the "
        "paper's mean-subtracted field fitted as is, (c) the paper's field with its measured mean "
        "leak "
        "added to the model. Errors: the fit's reported errors (" + res["error_rule"] + "); "
        "'combined σ' divides a difference by hypot(err_a, err_x), as if the fits were "
        "independent; "
        "'paired σ' by the jackknife error of the difference over packings (the fits share the "
        "packings, "
        "so this is the test); '(jk …)' beside an estimate is its own jackknife error. Agreement "
        f"threshold {AGREE_SIGMA:g} σ. 2D correlations fix K_2D only (ν "
        "is a gauge); 3D fixes K and ν. K in ε²-units of the kernel normalisation "
        "(docs/conventions.md: "
        "measurements).\n",
        "## Verdict\n",
        agreement_summary(res) + "\n",
    ]
    L += [t + "\n" for t in verdict_text(res)]
    for s in res["states"]:
        if "skipped" in s:
            L.append(f"## {s['dim']}D: skipped ({s['skipped']})\n")
            continue
        dim = s["dim"]
        L.append(
            f"## {dim}D, N = {s['n']}, φ_nom = {s['phi_nominal']} ({s['n_packings']} packings)\n"
        )
        L.append(
            f"φ − φ_J = {s['phi_minus_phiJ']:.3g}, z − z_iso = "
            f"{fmt(s['z_minus_ziso']['mean'], s['z_minus_ziso']['sem'], 3)}, "
            f"P = {fmt(s['pressure']['mean'], s['pressure']['sem'], 3)} ε/L^{dim}, d_small = "
            f"{s['d_small']:.4g} L. "
            f"Identity C_paper − leak = C_force-balanced: max relative deviation "
            f"{s['measure']['identity_rel_err']:.1e}. Field measurement "
            f"{s['measure']['time_s_force_balanced']:.2f} s "
            f"(force-balanced) / {s['measure']['time_s_paper_with_leak']:.2f} s (paper + leak)."
            + (
                f" Skipped q_max d_small: {', '.join(str(x['qd']) for x in s['skipped_q_max'])} "
                "(no lattice vector)."
                if s["skipped_q_max"]
                else ""
            )
            + "\n"
        )
        hdr = (
            "| q_max d_small | shells | "
            + " | ".join(f"{k[:3]} K" + (" , ν" if dim == 3 else "") for k in ("(a)", "(b)", "(c)"))
            + " | (c)−(a) K σ comb / paired | (b)−(a) K σ comb / paired |"
            + (" (c)−(a) ν σ comb / paired |" if dim == 3 else "")
            + " fit time a / b / c (s) |"
        )
        L.append(hdr)
        L.append("|" + "---|" * (hdr.count("|") - 1))
        for r in s["rows"]:
            cells = []
            for x in ESTIMATORS:
                e = r["estimators"][x]
                if "failed" in e:
                    cells.append(f"failed: {e['failed']}")
                    continue
                c = fmt(e["K"], e["K_err"]) + f" (jk {e['K_jk_err']:.2g})"
                if dim == 3:
                    c += f", {fmt(e['nu'], e['nu_err'], 3)} (jk {e['nu_jk_err']:.2g})"
                    if e["nu_ci68"]:
                        c += f" [{e['nu_ci68'][0]:.3f}, {e['nu_ci68'][1]:.3f}]"
                cells.append(c)
            d = r["differences"]

            def sc(x, nm, d=d):
                return (
                    "—"
                    if nm not in d.get(x, {})
                    else f"{fmt_s(d[x][nm]['sigma_combined'])} / {fmt_s(d[x][nm]['sigma_paired'])}"
                )

            row = (
                f"| {r['qd']:g} | {r['n_shells']} | "
                + " | ".join(cells)
                + f" | {sc('paper_leak_modelled', 'K')} | {sc('paper_leak_ignored', 'K')} |"
            )
            if dim == 3:
                row += f" {sc('paper_leak_modelled', 'nu')} |"
            row += (
                " "
                + " / ".join(f"{r['estimators'][x]['fit_time_s']:.2f}" for x in ESTIMATORS)
                + " |"
            )
            L.append(row)
        L.append("")
        m = s["measure"]
        L.append(
            "Gauss residual per |q| shell (median over packings and lattice points), (a) / (b), "
            "and the "
            "leak-to-signal ratio on the transverse subspace:\n"
        )
        L.append("| |q| d_small | (a) force-balanced | (b) paper | leak / signal |")
        L.append("|---|---|---|---|")
        for qv, ga, gb, ls in zip(
            m["gauss_q"],
            m["gauss_force_balanced"],
            m["gauss_paper"],
            m["leak_to_signal"],
            strict=False,
        ):
            L.append(f"| {qv * s['d_small']:.3g} | {ga:.3g} | {gb:.3g} | {ls:.3g} |")
        L.append("")
        if s["warnings"]:
            L.append("Warnings recorded: " + "; ".join(s["warnings"]) + "\n")
    L.append(
        f"Wall time {res['time_s']:.0f} s; load average {res['machine']['loadavg']} → "
        f"{res['machine']['loadavg_end']}.\n"
    )
    atomic_write_text(path, "\n".join(L) + "\n")


def fmt_s(x):
    return "—" if x is None else f"{x:+.1f}"


COLOURS = {
    "force_balanced": "#0072B2",
    "paper_leak_ignored": "#D55E00",
    "paper_leak_modelled": "#009E73",
}
OFFSET = {"force_balanced": -0.02, "paper_leak_ignored": 0.0, "paper_leak_modelled": 0.02}


def _estimate_panel(ax, s, nm):
    """``nm`` (K or nu) against q_max for the three estimators, reported 1-sigma / 68 % bars."""
    rows = s["rows"]
    for e, label in ESTIMATORS.items():
        ok = [r for r in rows if "failed" not in r["estimators"][e]]
        xs = np.array([r["qd"] for r in ok]) + OFFSET[e]
        y = np.array([r["estimators"][e][nm] for r in ok])
        err = np.array(
            [
                np.nan
                if r["estimators"][e][f"{nm}_err"] is None
                else r["estimators"][e][f"{nm}_err"]
                for r in ok
            ]
        )
        if nm == "nu":  # the 68 % profile interval where there is one (one-sided at 1/2)
            ci = [
                r["estimators"][e]["nu_ci68"] or [y_ - e_, y_ + e_]
                for r, y_, e_ in zip(ok, y, err, strict=False)
            ]
            yerr = np.array(
                [
                    [y_ - c[0] for y_, c in zip(y, ci, strict=False)],
                    [c[1] - y_ for y_, c in zip(y, ci, strict=False)],
                ]
            )
        else:
            yerr = err
        ax.errorbar(xs, y, yerr, color=COLOURS[e], marker="o", ms=4, capsize=3, label=label)
    if nm == "nu":
        ax.axhline(0.5, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("q_max · d_small")
    ax.set_ylabel("K (ε², kernel normalisation)" if nm == "K" else "ν (68 % interval)")
    ax.set_title(
        f"{s['dim']}D N = {s['n']} × {s['n_packings']}, φ = {s['phi_nominal']}: "
        f"{'K' if nm == 'K' else 'ν'} vs q_max"
    )
    ax.legend(fontsize=7, loc="best")


def _difference_panel(ax, s):
    rows, dim = s["rows"], s["dim"]
    for x_est, mk in (("paper_leak_modelled", "o"), ("paper_leak_ignored", "s")):
        for nm, ls in zip(("K", "nu") if dim == 3 else ("K",), ("-", "--"), strict=False):
            for kind, fill in (("sigma_paired", True), ("sigma_combined", False)):
                ok = [r for r in rows if nm in r["differences"].get(x_est, {})]
                y = [
                    np.nan
                    if r["differences"][x_est][nm][kind] is None
                    else r["differences"][x_est][nm][kind]
                    for r in ok
                ]
                ax.plot(
                    [r["qd"] for r in ok],
                    y,
                    marker=mk,
                    ls=ls,
                    color=COLOURS[x_est],
                    mfc=COLOURS[x_est] if fill else "white",
                    label=f"{ESTIMATORS[x_est][:3]} − (a), {'ν' if nm == 'nu' else 'K'}, "
                    f"{'paired' if fill else 'combined'} σ",
                )
    ax.axhspan(-AGREE_SIGMA, AGREE_SIGMA, color="grey", alpha=0.15, lw=0)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xlabel("q_max · d_small")
    ax.set_ylabel("difference / error (σ)")
    ax.set_title(f"{dim}D: (x) − (a) in errors (band ±{AGREE_SIGMA:g} σ; filled: paired jackknife)")
    ax.legend(fontsize=6, ncol=2)


def _gauss_panel(ax, s):
    m = s["measure"]
    qd = np.array(m["gauss_q"]) * s["d_small"]
    ax.semilogy(
        qd,
        m["gauss_force_balanced"],
        "o-",
        color=COLOURS["force_balanced"],
        label="Gauss residual, (a) force-balanced field",
    )
    ax.semilogy(
        qd,
        m["gauss_paper"],
        "s-",
        color=COLOURS["paper_leak_ignored"],
        label="Gauss residual, (b) paper field",
    )
    ax.semilogy(
        qd,
        np.abs(m["leak_to_signal"]),
        "^--",
        color=COLOURS["paper_leak_modelled"],
        label="|leak| / signal on the transverse subspace",
    )
    ax.set_xlabel("|q| · d_small (shell centre)")
    ax.set_ylabel("|q·σ(q)| / (|q| |σ(q)|), ratio (dimensionless)")
    ax.set_title(f"{s['dim']}D: Gauss-law residual per |q| shell")
    ax.legend(fontsize=7)


def chart(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    states = {s["dim"]: s for s in res["states"] if "skipped" not in s}
    fig, axs = plt.subplots(3, 3, figsize=(17, 14), layout="constrained")
    for i, dim in enumerate((2, 3)):
        if dim not in states:
            for ax in axs[i]:
                ax.axis("off")
            continue
        _estimate_panel(axs[i, 0], states[dim], "K")
        _difference_panel(axs[i, 1], states[dim])
        _gauss_panel(axs[i, 2], states[dim])
    if 3 in states:
        _estimate_panel(axs[2, 0], states[3], "nu")
    else:
        axs[2, 0].axis("off")
    ax = axs[2, 1]  # are the reported errors the scatter over packings?
    for dim, ls in ((2, "-"), (3, "--")):
        if dim not in states:
            continue
        for e in ESTIMATORS:
            for nm, mk in zip(("K", "nu") if dim == 3 else ("K",), ("o", "^"), strict=False):
                # a nu pinned at the bound 1/2 has no jackknife scatter: not an error estimate
                ok = [
                    r
                    for r in states[dim]["rows"]
                    if r["estimators"][e].get(f"{nm}_jk_err") is not None
                    and not (nm == "nu" and r["estimators"][e]["nu"] >= NU_MAX - 1e-6)
                ]
                ax.plot(
                    [r["qd"] for r in ok],
                    [
                        r["estimators"][e][f"{nm}_jk_err"] / r["estimators"][e][f"{nm}_err"]
                        for r in ok
                    ],
                    marker=mk,
                    ls=ls,
                    color=COLOURS[e],
                    label=f"{dim}D {'ν' if nm == 'nu' else 'K'} {ESTIMATORS[e][:3]}",
                )
    ax.axhline(1, color="grey", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("q_max · d_small")
    ax.set_ylabel("jackknife s.e. / reported s.e. (ν at the bound ½ left out)")
    methods = ", ".join(
        f"{d}D: {states[d]['rows'][0]['estimators'][REF].get('error_method', '?')}"
        for d in sorted(states)
        if states[d]["rows"]
    )
    ax.set_title(f"Reported errors against the scatter over packings ({methods})")
    ax.legend(fontsize=6, ncol=2)
    ax = axs[2, 2]  # fit wall time (speed beside accuracy)
    for dim, ls in ((2, "-"), (3, "--")):
        if dim not in states:
            continue
        for e in ESTIMATORS:
            rows = states[dim]["rows"]
            ax.plot(
                [r["qd"] for r in rows],
                [r["estimators"][e]["fit_time_s"] for r in rows],
                marker="o",
                ls=ls,
                color=COLOURS[e],
                label=f"{dim}D {ESTIMATORS[e][:3]}",
            )
    ax.set_yscale("log")
    ax.set_xlabel("q_max · d_small")
    ax.set_ylabel("fit wall time (s, incl. profile intervals)")
    ax.set_title("Fit wall time per estimator (shared 2-core machine)")
    ax.legend(fontsize=7, ncol=2)
    fig.suptitle(
        "Corrected paper protocol vs force-balanced field: isotropic Whittle fits on the same "
        "packings "
        "(error bars: reported 1σ / 68 %)"
    )
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def print_state(s):
    if "skipped" in s:
        print(f"  skipped: {s['skipped']}")
        return
    m = s["measure"]
    print(
        f"  Gauss residual first shell (a) {m['gauss_force_balanced'][0]:.3g}  (b) "
        f"{m['gauss_paper'][0]:.3g}; "
        f"identity {m['identity_rel_err']:.1e}"
    )
    for r in s["rows"]:
        line = f"  q_max d_small = {r['qd']:g} ({r['n_shells']} shells):"
        for e in ESTIMATORS:
            x = r["estimators"][e]
            if "failed" in x:
                line += f"  {e} failed ({x['failed']})"
                continue
            line += f"  {ESTIMATORS[e][:3]} K = {fmt(x['K'], x['K_err'])}"
            if s["dim"] == 3:
                line += f", nu = {fmt(x['nu'], x['nu_err'], 3)}"
        d = r["differences"]
        for xe in ("paper_leak_modelled", "paper_leak_ignored"):
            if "K" in d.get(xe, {}):
                line += (
                    f" | {ESTIMATORS[xe][:3]}-(a) K {fmt_s(d[xe]['K']['sigma_combined'])} comb / "
                    f"{fmt_s(d[xe]['K']['sigma_paired'])} paired sigma"
                )
        print(line, flush=True)
    print(f"  ({s['time_s']:.0f} s)", flush=True)


def main(argv=None):
    global OUT, WORK
    ap = benchmark_parser(__doc__, OUT, WORK, quick="small ensembles (about a minute)")
    ap.add_argument(
        "--workers", type=int, default=1, help="jamming processes (default 1: shared cores)"
    )
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--from-json", action="store_true", help="the same as --replot")
    ap.add_argument(
        "--packings-3d",
        type=int,
        default=None,
        help="3D packings instead of the configured number (a power check; output tag _p3d<N>)",
    )
    a = ap.parse_args(argv)
    OUT, WORK = a.out, a.work
    a.from_json = a.from_json or a.replot
    size = ("smoke" if a.smoke else "quick") if a.quick else "full"
    cfg = {d: dict(v) for d, v in CONFIG[size].items()}
    if a.packings_3d is not None:
        if a.packings_3d < 3:
            raise SystemExit(f"--packings-3d must be >= 3 (Whittle in 3D), got {a.packings_3d}")
        cfg[3]["packings"] = a.packings_3d
    tag = (
        "bench_estimator"
        + ("_quick" if a.quick else "")
        + (f"_p3d{a.packings_3d}" if a.packings_3d is not None else "")
    )
    OUT.mkdir(parents=True, exist_ok=True)
    WORK.mkdir(parents=True, exist_ok=True)
    files = {k: repo_path(OUT / f"{tag}.{k}") for k in ("json", "png", "md")}
    command = (
        "python benchmarks/bench_estimator.py"
        + (" --quick" if a.quick else "")
        + (f" --packings-3d {a.packings_3d}" if a.packings_3d is not None else "")
    )
    if a.from_json:
        res = json.loads((OUT / f"{tag}.json").read_text())
        res["command"] = command
    else:
        t0 = time.perf_counter()
        res = {
            "machine": {
                "platform": platform.platform(),
                "cpus": os.cpu_count(),
                "loadavg": [round(x, 2) for x in os.getloadavg()],
            },
            "quick": a.quick,
            "config": {str(k): dict(v) for k, v in cfg.items()},
            "qd_grid": list(QD),
            "estimators": ESTIMATORS,
            "reference": REF,
            "agree_sigma": AGREE_SIGMA,
            "error_rule": (
                f"sandwich from {SANDWICH_MIN_PACKINGS} packings on, model (Fisher) below"
            ),
            "files": files,
            "command": command,
            "states": [],
        }
        for dim in (2, 3):
            c = cfg[dim]
            print(
                f"{dim}D N={c['n']} x {c['packings']} phi={c['phi']}: ensemble, fields, fits ...",
                flush=True,
            )
            s = state(dim, c["n"], c["phi"], c["packings"], a.workers, not a.no_progress)
            res["states"].append(s)
            print_state(s)
        res["time_s"] = time.perf_counter() - t0
        res["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
        res["verdict"] = verdict(res)
        write_result(OUT / f"{tag}.json", res, __file__, a)
    write_markdown(res, OUT / f"{tag}.md")
    chart(res, OUT / f"{tag}.png")
    print(agreement_summary(res))
    for t in verdict_text(res):
        print(t)
    print(f"wrote {files['json']}, {files['png']}, {files['md']}")


if __name__ == "__main__":
    main()
