"""What the screening length buys: K (and nu in 3D) against q_max with and
without ell on the same ensembles, and ell / d_small against pressure.

    python benchmarks/bench_screening.py [--quick] [--workers 1] [--readme]

Ensembles (``vctg_sim.ensemble.jammed_ensemble.make_ensemble``, cached and resumable under
``benchmarks/work/screening-*``): 2D N=1024 x 8 packings at phi = 0.85, 0.87, 0.90, 0.94 and
3D N=1024 x 6 at phi = 0.66, 0.69, 0.73 (``--quick``: 2D N=256 x 4 at 0.86, 0.92; 3D N=256
x 4 at 0.70).  Each packing's Fourier field is measured once up to q_max d_small = 2
(:class:`vctg_sim.observables.stress_correlation.StressCorrelation`) with the scene default protocol
``"force_balanced"`` (the raw lattice sum, divergence free up to grain-scale terms) and with
the paper's ``"paper"`` protocol (each packing's mean grain stress subtracted, which
adds -sigma_bar rho(q), a density leak, fitted here as measured, without the leak model).  On these
fields, for q_max d_small in
0.5 ... 2 (values with fewer than three |q| shells are skipped: with two, ell and K trade
off along a valley and the fit can run off to K, ell -> infinity), the isotropic class is fitted by
the Whittle likelihood without and with ell
(:func:`vctg_theory.fit.fit_correlations`, ``screened``); the test of ell = 0 is
:func:`vctg_theory.fit.screening_test` (1/2 chi^2_0 + 1/2 chi^2_1).  The drift of a modulus
is its change between the smallest and the largest q_max, with a jackknife error over
packings (the two fits share data, so their errors do not add).  Errors of single fits
are the reported ones (fewer than 10 packings: the model/Fisher errors).

Writes ``benchmarks/results/bench_screening[_quick].json``, ``.png`` and ``.md`` (the
verdict); ``--readme`` copies the verdict paragraph from the JSON into README.md between
the ``bench_screening`` markers.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import (
    benchmark_parser,
    bullet,
    replace_block,
    repo_path,
    save_figure,
    write_result,
)
from vctg_sim.ensemble.jammed_ensemble import cached_ensemble
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing.jammed import PHI_J
from vctg_theory.defaults import SIGNIFICANCE, default_q_max
from vctg_theory.fileio import atomic_write_text, write_json
from vctg_theory.fit import CorrelationData, fit_correlations, screening_test
from vctg_theory.stats import jackknife_se, mean_sem_scalar
from vctg_theory.warnlog import WarningLog

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
WORK = HERE / "work"
README = HERE.parent / "README.md"
QD = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)  # q_max * d_small
MIN_SHELLS = 3  # fewer |q| shells: ell and K trade off along a valley (K -> inf, ell -> inf)
PROTOCOLS = {"force_balanced": "force-balanced field", "paper": "paper protocol (mean subtracted)"}
PRIMARY, SECONDARY = "force_balanced", "paper"  # PRIMARY: the scene default
CONFIG = {
    "full": {
        2: {"n": 1024, "packings": 8, "phis": (0.85, 0.87, 0.90, 0.94)},
        3: {"n": 1024, "packings": 6, "phis": (0.66, 0.69, 0.73)},
    },
    "quick": {
        2: {"n": 256, "packings": 4, "phis": (0.86, 0.92)},
        3: {"n": 256, "packings": 4, "phis": (0.70,)},
    },
    "smoke": {
        2: {"n": 256, "packings": 3, "phis": (0.90,)},
        3: {"n": 256, "packings": 4, "phis": (0.70,)},
    },
}
MARK_START, MARK_END = "<!-- bench_screening:start -->", "<!-- bench_screening:end -->"


# ----------------------------------------------------------------------------- ensembles
def ensemble(dim, n, phi, packings, workers, progress):
    """Jammed, converged packings of one state (made or reused under benchmarks/work)."""
    out = WORK / f"screening-{dim}d-n{n}-phi{phi:.4f}"
    used, info = cached_ensemble(out, dim, n, phi, packings, workers, progress)
    info["dir"] = repo_path(out)
    return [p for p, _ in used], info


def fields(packings, dim, q_max, protocol):
    """``CorrelationData`` of the packings' Fourier fields up to ``q_max`` (``protocol`` of
    :class:`StressCorrelation`)."""
    sc = StressCorrelation(q_max, dim, protocol=protocol)
    F = np.array([sc.field(p) for p in packings])
    return CorrelationData.from_fields(sc.q, F)


def n_shells(data, q_max):
    qn = np.linalg.norm(data.q, axis=1)
    return int(np.unique(np.round(qn[qn <= q_max * (1 + 1e-12)], 9)).size)


# ----------------------------------------------------------------------------- fits
def fit_pair(data, q_max, profile="auto"):
    """Unscreened and screened isotropic fits at ``q_max`` -> (plain, screened, test)."""
    plain = fit_correlations(data, "isotropic", q_max=q_max, profile=profile)
    scr = fit_correlations(data, "isotropic", q_max=q_max, screened=True, profile=profile)
    return plain, scr, screening_test(plain, scr)


def value(r, name):
    """``(value, 1-sigma error or None, 68 % interval or None)`` of a fit parameter."""
    iv = r.intervals.get(name, {})
    return r.params[name], r.error(name), iv.get("ci68")


def row(dim, x, q_max, plain, scr, test, d_small):
    out = {
        "qd": x,
        "q_max": q_max,
        "p_value": test["p_value"],
        "delta_deviance": test["delta_deviance"],
        "ell_over_d": scr.ell["value"] / d_small,
        "ell_over_d_err": None if scr.ell["stderr"] is None else scr.ell["stderr"] / d_small,
        "ell_over_d_ci68": None
        if scr.ell["ci68"] is None
        else [c / d_small for c in scr.ell["ci68"]],
    }
    names = ("K", "nu") if dim == 3 else ("K",)
    for tag, r in (("plain", plain), ("screened", scr)):
        for nm in names:
            v, e, ci = value(r, nm)
            out[f"{nm}_{tag}"], out[f"{nm}_{tag}_err"], out[f"{nm}_{tag}_ci68"] = v, e, ci
        out[f"success_{tag}"] = bool(r.success)
    return out


def jackknife_drift(data, q_lo, q_hi, dim):
    """Drift of K (relative) and nu (3D, absolute) between ``q_lo`` and ``q_hi``: without ell
    (``plain``), with ell at both ends (``screened``), and with ell at ``q_hi`` against the
    fit without ell at ``q_lo`` (``screened_vs_low``: at q_lo d_small ~ 0.5 the envelope is
    ~1 and ell is not determined, so the fit without it is the sharper estimate of the
    long-wavelength modulus the screened fit at q_hi should reproduce).  Full-data value and
    jackknife standard error over packings."""
    P = data.n_packings
    names = ("K", "nu") if dim == 3 else ("K",)

    def drifts(d):
        out, fits = {}, {}
        for screened in (False, True):
            tag = "screened" if screened else "plain"
            fits[tag] = (
                fit_correlations(d, "isotropic", q_max=q_lo, screened=screened, profile=False),
                fit_correlations(d, "isotropic", q_max=q_hi, screened=screened, profile=False),
            )
        pairs = {
            "plain": fits["plain"],
            "screened": fits["screened"],
            "screened_vs_low": (fits["plain"][0], fits["screened"][1]),
        }
        for tag, (lo, hi) in pairs.items():
            out[f"K_{tag}"] = hi.params["K"] / lo.params["K"] - 1
            if dim == 3:
                out[f"nu_{tag}"] = hi.params["nu"] - lo.params["nu"]
        return out

    full = drifts(data)
    reps = [drifts(data.resample([i for i in range(P) if i != j])) for j in range(P)]
    res = {}
    for k, v in full.items():
        r = np.array([x[k] for x in reps])
        se = jackknife_se(r)
        res[k] = {"value": float(v), "jackknife_se": se, "sigma": float(v / se) if se > 0 else None}
    res["q_lo"], res["q_hi"], res["names"] = q_lo, q_hi, list(names)
    return res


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
        k: mean_sem_scalar(np.array([getattr(p, a) for p in used]))
        for k, a in (("pressure", "pressure"), ("phi", "phi"), ("z_minus_ziso", "z_minus_ziso"))
    }
    q_top = QD[-1] / d_small
    out = {
        "dim": dim,
        "n": n,
        "phi_nominal": phi,
        "phi_minus_phiJ": phi - PHI_J[dim],
        "n_packings": len(used),
        "d_small": d_small,
        "pressure": {"mean": P["pressure"][0], "sem": P["pressure"][1]},
        "phi": {"mean": P["phi"][0], "sem": P["phi"][1]},
        "z_minus_ziso": {"mean": P["z_minus_ziso"][0], "sem": P["z_minus_ziso"][1]},
        "default_q_max": default_q_max(n, dim),
        "ensemble": ens,
        "protocols": {},
    }
    for proto in PROTOCOLS:
        log = WarningLog()
        with log:
            data = fields(used, dim, q_top * (1 + 1e-9), proto)
            rows, skipped = [], []
            for x in QD:
                q_max = x / d_small
                if n_shells(data, q_max) < MIN_SHELLS:
                    skipped.append({"qd": x, "q_max": q_max, "shells": n_shells(data, q_max)})
                    continue
                rows.append(row(dim, x, q_max, *fit_pair(data, q_max), d_small))
            q_lo, q_hi = rows[0]["q_max"], rows[-1]["q_max"]
            drift = jackknife_drift(data, q_lo, q_hi, dim)
            qd_def = default_q_max(n, dim)
            dp, ds, dt = fit_pair(data, qd_def)
        out["protocols"][proto] = {
            "protocol": proto,
            "rows": rows,
            "skipped_q_max": skipped,
            "drift": drift,
            "at_default_q_max": {
                "q_max": qd_def,
                "qd": qd_def * d_small,
                "p_value": dt["p_value"],
                "kept": bool(dt["p_value"] < SIGNIFICANCE),
                "ell_over_d": ds.ell["value"] / d_small,
                "ell_over_d_err": None if ds.ell["stderr"] is None else ds.ell["stderr"] / d_small,
                "K_plain": dp.params["K"],
                "K_plain_err": dp.error("K"),
                "K_screened": ds.params["K"],
                "K_screened_err": ds.error("K"),
            },
            "warnings": log.lines,
        }
    out["time_s"] = time.perf_counter() - t0
    return out


# ----------------------------------------------------------------------------- output
def fmt(v, e=None, nd=3):
    if v is None:
        return "—"
    return f"{v:.{nd}g}" + ("" if e is None else f" ± {e:.2g}")


def pct(d):
    return f"{100 * d['value']:+.1f} ± {100 * d['jackknife_se']:.1f} % ({fmt_sigma(d)})"


def fmt_sigma(d):
    return "—" if d["sigma"] is None else f"{d['sigma']:+.1f} σ"


def combined(drifts) -> dict:
    """Inverse-variance weighted mean over independent states of ``{value, jackknife_se}``."""
    v = np.array([d["value"] for d in drifts])
    w = 1 / np.array([d["jackknife_se"] for d in drifts]) ** 2
    m, se = float((w * v).sum() / w.sum()), float(1 / np.sqrt(w.sum()))
    return {"value": m, "se": se, "sigma": m / se}


def verdict(res) -> dict:
    """Numbers of the verdict (from the states of the primary protocol)."""
    v = {"protocol": PRIMARY, "alpha": SIGNIFICANCE}
    for dim in (2, 3):
        ss = [s for s in res["states"] if s["dim"] == dim and "skipped" not in s]
        if not ss:
            continue
        pr = [s["protocols"][PRIMARY] for s in ss]
        before = [p["drift"]["K_plain"] for p in pr]
        after = [p["drift"]["K_screened"] for p in pr]
        vs_low = [p["drift"]["K_screened_vs_low"] for p in pr]
        e = {
            "n_states": len(ss),
            "qd_lo": min(p["rows"][0]["qd"] for p in pr),
            "qd_hi": max(p["rows"][-1]["qd"] for p in pr),
            "K_drift_before_pct": [100 * b["value"] for b in before],
            "K_drift_before_sigma": [b["sigma"] for b in before],
            "K_drift_after_pct": [100 * a["value"] for a in after],
            "K_drift_after_sigma": [a["sigma"] for a in after],
            "K_screened_vs_low_pct": [100 * a["value"] for a in vs_low],
            "K_screened_vs_low_sigma": [a["sigma"] for a in vs_low],
            "after_within_2sigma": sum(abs(a["sigma"] or 0) < 2 for a in after),
            "vs_low_within_2sigma": sum(abs(a["sigma"] or 0) < 2 for a in vs_low),
            "K_err_inflation_at_top": [
                p["rows"][-1]["K_screened_err"] / p["rows"][-1]["K_plain_err"] for p in pr
            ],
            "z_minus_ziso": [s["z_minus_ziso"]["mean"] for s in ss],
            "before_beyond_2sigma": sum(abs(b["sigma"] or 0) >= 2 for b in before),
            "ell_over_d_at_top": [p["rows"][-1]["ell_over_d"] for p in pr],
            "ell_over_d_err_at_top": [p["rows"][-1]["ell_over_d_err"] for p in pr],
            "p_at_top": [p["rows"][-1]["p_value"] for p in pr],
            "kept_at_default_q_max": sum(p["at_default_q_max"]["kept"] for p in pr),
            "pressure": [s["pressure"]["mean"] for s in ss],
            "phi_minus_phiJ": [s["phi_minus_phiJ"] for s in ss],
        }
        e["combined"] = {
            proto: {
                k: combined([s["protocols"][proto]["drift"][k] for s in ss])
                for k in ("K_plain", "K_screened", "K_screened_vs_low")
                + (("nu_plain", "nu_screened") if dim == 3 else ())
            }
            for proto in PROTOCOLS
        }
        if dim == 3:
            e["nu_drift_before"] = [p["drift"]["nu_plain"]["value"] for p in pr]
            e["nu_drift_before_sigma"] = [p["drift"]["nu_plain"]["sigma"] for p in pr]
            e["nu_drift_after"] = [p["drift"]["nu_screened"]["value"] for p in pr]
            e["nu_drift_after_sigma"] = [p["drift"]["nu_screened"]["sigma"] for p in pr]
            e["nu_at_top_plain"] = [p["rows"][-1]["nu_plain"] for p in pr]
        v[f"{dim}D"] = e
    return v


def verdict_paragraph(res) -> str:
    """The README paragraph: every number from ``res['verdict']``."""
    v = res["verdict"]
    parts = []
    for dim in (2, 3):
        e = v.get(f"{dim}D")
        if not e:
            continue

        def rng(xs, f="{:+.1f}"):
            return ", ".join(f.format(x) for x in xs)

        def sig(xs):
            return ", ".join("—" if x is None else f"{x:+.1f}" for x in xs)

        cfg = res["config"][str(dim)]
        txt = (
            f"{dim}D (N = {cfg['n']} × {cfg['packings']} packings, {e['n_states']} states, "
            f"q_max d_small {e['qd_lo']:.2g} → {e['qd_hi']:.2g}): K drifts by "
            f"{rng(e['K_drift_before_pct'])} % "
            f"without ℓ ({sig(e['K_drift_before_sigma'])} jackknife σ; {e['before_beyond_2sigma']} "
            "of "
            f"{e['n_states']} beyond 2σ); with ℓ, K at the top q_max differs from the low-q_max K "
            "by "
            f"{rng(e['K_screened_vs_low_pct'])} % ({sig(e['K_screened_vs_low_sigma'])} σ; "
            f"{e['vs_low_within_2sigma']} of {e['n_states']} within 2σ), at "
            f"{min(e['K_err_inflation_at_top']):.1f}–{max(e['K_err_inflation_at_top']):.1f}× the "
            "error"
        )
        if dim == 3:
            txt += (
                f"; ν ({min(e['nu_at_top_plain']):.3g}–{max(e['nu_at_top_plain']):.3g} at the top "
                "q_max) "
                f"moves by {rng(e['nu_drift_before'], '{:+.3f}')} without ℓ and by "
                f"{rng(e['nu_drift_after'], '{:+.3f}')} with it"
            )
        ells = ", ".join(
            fmt(a, b, 2)
            for a, b in zip(e["ell_over_d_at_top"], e["ell_over_d_err_at_top"], strict=False)
        )
        c, cr = e["combined"][PRIMARY], e["combined"][SECONDARY]

        def cm(d, f=100, nd=1):
            return f"{f * d['value']:+.{nd}f} ± {f * d['se']:.{nd}f}"

        txt += (
            f"; combined over the states (inverse-variance weights) {cm(c['K_plain'])} % without ℓ "
            "→ "
            f"{cm(c['K_screened_vs_low'])} % with ℓ (paper protocol: {cm(cr['K_plain'])} → "
            f"{cm(cr['K_screened_vs_low'])} %)"
        )
        if dim == 3:
            txt += (
                f"; ν drifts by {cm(c['nu_plain'], 1, 3)} without ℓ and "
                f"{cm(c['nu_screened'], 1, 3)} "
                f"with it"
            )
        txt += (
            f"; ℓ/d_small = {ells} at φ − φ_J = {rng(e['phi_minus_phiJ'], '{:.3g}')} "
            f"(P = {rng(e['pressure'], '{:.3g}')} ε/L^{dim}), kept by the test at the scene's "
            "default "
            f"q_max in {e['kept_at_default_q_max']} of {e['n_states']} states."
        )
        parts.append(txt)
    head = (
        "**Screening length** "
        f"(`benchmarks/bench_screening.py`{' --quick' if res['quick'] else ''}, "
        f"`{res['files']['md']}`; {PROTOCOLS[PRIMARY]}, the scene default): "
    )
    return head + " ".join(parts)


def fmt_ell(s, proto=PRIMARY):
    """``ell/d_small`` of a state at its largest q_max: ``value ± err``, or ``<= upper``
    when the 68 % interval reaches 0."""
    t = s["protocols"][proto]["rows"][-1]
    ci = t["ell_over_d_ci68"]
    if t["ell_over_d_err"] is None and ci and ci[0] == 0 and ci[1] is not None:
        return f"≤ {ci[1]:.2g}"
    return fmt(t["ell_over_d"], t["ell_over_d_err"], 2)


def readme_paragraph(res) -> str:
    """The short README verdict: combined drifts, ell/d_small at the lowest and highest
    pressure, the default-q_max test; every number from ``res``."""
    v = res["verdict"]

    def cm(d):
        return f"{100 * d['value']:+.1f} ± {100 * d['se']:.1f} % ({d['sigma']:+.1f} σ)"

    def judge(before, after):
        if abs(after["sigma"]) < 2:
            return "within 2σ of no drift" + (
                "" if abs(before["sigma"]) >= 2 else ", as it was without ℓ"
            )
        if np.sign(after["value"]) != np.sign(before["value"]):
            return "over-corrected"
        return "not removed"

    drift, ells, kept, n_states, infl, trend = [], [], 0, 0, [], []
    for dim in (2, 3):
        e = v.get(f"{dim}D")
        if not e:
            continue
        c, cr = e["combined"][PRIMARY], e["combined"][SECONDARY]
        cfg = res["config"][str(dim)]
        drift.append(
            f"{dim}D (N = {cfg['n']} × {cfg['packings']}, {e['n_states']} states, q_max d_small "
            f"{e['qd_lo']:.2g} → {e['qd_hi']:.2g}): {cm(c['K_plain'])} without ℓ, "
            f"{cm(c['K_screened_vs_low'])} "
            f"with ℓ, {judge(c['K_plain'], c['K_screened_vs_low'])} (paper protocol: "
            f"{cm(cr['K_plain'])} → {cm(cr['K_screened_vs_low'])}, "
            f"{judge(cr['K_plain'], cr['K_screened_vs_low'])})"
        )
        ss = sorted(
            (s for s in res["states"] if s["dim"] == dim and "skipped" not in s),
            key=lambda s: s["phi_minus_phiJ"],
        )
        ells.append(
            f"{fmt_ell(ss[0])} at φ − φ_J = {ss[0]['phi_minus_phiJ']:.2g} to {fmt_ell(ss[-1])} at "
            f"{ss[-1]['phi_minus_phiJ']:.2g} ({dim}D)"
        )
        y = [s["protocols"][PRIMARY]["rows"][-1]["ell_over_d"] for s in ss]
        trend.append("falls" if y[-1] < y[0] else "rises")
        kept += e["kept_at_default_q_max"]
        n_states += e["n_states"]
        infl += e["K_err_inflation_at_top"]
    nu = v.get("3D", {}).get("combined", {}).get(PRIMARY, {}).get("nu_plain")
    nu_s = v.get("3D", {}).get("combined", {}).get(PRIMARY, {}).get("nu_screened")
    nu_p = [
        s["protocols"][SECONDARY]["rows"][-1]["nu_plain"]
        for s in res["states"]
        if s["dim"] == 3 and "skipped" not in s
    ]
    same = nu is not None and abs(nu["value"] - nu_s["value"]) < nu["se"]
    nu_txt = (
        ""
        if nu is None
        else f" ν drifts by {nu['value']:+.3f} ± {nu['se']:.3f} "
        f"without ℓ and {nu_s['value']:+.3f} ± {nu_s['se']:.3f} with it"
        + (": ℓ, an isotropic envelope, leaves ν's drift as it is" if same else "")
        + (
            "."
            if not nu_p
            else f" (the paper protocol puts ν at {min(nu_p):.3g})."
            if max(nu_p) - min(nu_p) < 5e-4
            else f" (the paper protocol puts ν at {min(nu_p):.3g}–{max(nu_p):.3g})."
        )
    )
    trend_txt = (
        trend[0] if len(set(trend)) == 1 else " / ".join(trend)
    ) + " from the lowest to the highest pressure"
    return (
        "**Screening length ℓ** "
        f"(`benchmarks/bench_screening.py`{' --quick' if res['quick'] else ''}; "
        f"tables and chart: `{res['files']['md']}`, `.png`). Change of the fitted K between the "
        "smallest and "
        f"the largest q_max, combined over states with jackknife errors, in the scene-default "
        f"{PROTOCOLS[PRIMARY]}: "
        + "; ".join(drift)
        + f". With ℓ the long-wavelength K comes at {min(infl):.1f}–{max(infl):.1f}× "
        f"the statistical error.{nu_txt} ℓ/d_small {trend_txt}: "
        + "; ".join(ells)
        + f". At the default q_max the likelihood-ratio test (α = {v['alpha']}) keeps ℓ in {kept} "
        "of "
        f'{n_states} states, so scenes default to `screening = "off"`; use `"auto"` when q_max '
        "d_small "
        "approaches 2."
    )


def write_markdown(res, path):
    L = [
        f"# Screening length: K against q_max with and without ℓ, ℓ/d_small against pressure "
        f"({'quick' if res['quick'] else 'full'})\n",
        "Every number below is in `"
        + res["files"]["json"]
        + "`. Fits: isotropic class, Whittle likelihood of "
        "the lattice correlations, each packing's field measured once; ℓ enters as C = C₀/(1 + "
        "ℓ²q²) "
        "(fit coordinate ℓ², ℓ = 0 tested with the boundary null ½χ²₀ + ½χ²₁). Drift = change "
        "between the "
        "smallest and the largest q_max, K relative, ν absolute, ± jackknife s.e. over packings; "
        "'with ℓ "
        "(both ends)' fits ℓ at the smallest q_max too, where it is not determined; 'with ℓ (top) "
        "vs without "
        "(low)' compares the screened K at the largest q_max with the unscreened K at the "
        "smallest. 2D "
        "correlations fix K_2D only (ν is a gauge). Errors of single fits: model (Fisher) errors "
        "(fewer than 10 packings).\n",
        "## Verdict\n",
        readme_paragraph(res) + "\n",
        "Per state:\n",
        verdict_paragraph(res) + "\n",
    ]
    for proto in PROTOCOLS:
        L.append(
            f'## {PROTOCOLS[proto]} (`correlations.protocol = "{proto}"`)'
            + (" — the scene default" if proto == PRIMARY else "")
            + "\n"
        )
        L.append(
            "| dim | φ_nom | φ − φ_J | z − z_iso | P (ε/L^d) | d_small | q_max d_small | K drift "
            "without ℓ "
            "| K drift with ℓ (both ends) | K with ℓ (top) vs without (low) | ν drift without ℓ | "
            "ν drift with ℓ "
            "| ℓ/d_small (top q_max) | p(ℓ = 0) top | kept at default q_max |"
        )
        L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for s in res["states"]:
            if "skipped" in s:
                L.append(
                    f"| {s['dim']} | {s['phi_nominal']} | — | — | — | — | — | skipped: "
                    f"{s['skipped']} | | | | | | | |"
                )
                continue
            p = s["protocols"][proto]
            dr, top, dq = p["drift"], p["rows"][-1], p["at_default_q_max"]
            nu = (
                (
                    lambda k, dr=dr: (
                        fmt(dr[k]["value"], dr[k]["jackknife_se"], 2) + f" ({fmt_sigma(dr[k])})"
                    )
                )
                if s["dim"] == 3
                else (lambda k: "—")
            )
            ell = fmt(top["ell_over_d"], top["ell_over_d_err"], 2)
            if top["ell_over_d_ci68"]:
                ell += (
                    " ["
                    + ", ".join("∞" if c is None else f"{c:.2g}" for c in top["ell_over_d_ci68"])
                    + "]"
                )
            L.append(
                f"| {s['dim']} | {s['phi_nominal']} | {s['phi_minus_phiJ']:.3g} | "
                f"{fmt(s['z_minus_ziso']['mean'], s['z_minus_ziso']['sem'])} | "
                f"{fmt(s['pressure']['mean'], s['pressure']['sem'])} | {s['d_small']:.4g} | "
                f"{p['rows'][0]['qd']:.2g} → {top['qd']:.2g} | {pct(dr['K_plain'])} | "
                f"{pct(dr['K_screened'])} | "
                f"{pct(dr['K_screened_vs_low'])} | "
                f"{nu('nu_plain')} | {nu('nu_screened')} | {ell} | {top['p_value']:.2g} | "
                f"{'yes' if dq['kept'] else 'no'} (q_max d_small = {dq['qd']:.2g}, p = "
                f"{dq['p_value']:.2g}) |"
            )
        L.append("")
        L.append("K per q_max (without ℓ / with ℓ):\n")
        for s in res["states"]:
            if "skipped" in s:
                continue
            p = s["protocols"][proto]
            cells = "; ".join(
                f"{r['qd']:.2g}: {fmt(r['K_plain'], r['K_plain_err'])} / "
                f"{fmt(r['K_screened'], r['K_screened_err'])}"
                for r in p["rows"]
            )
            L.append(f"- {s['dim']}D φ = {s['phi_nominal']}: {cells}")
        L.append("")
    L.append(
        f"Wall time {res['time_s']:.0f} s; load average {res['machine']['loadavg']} → "
        f"{res['machine']['loadavg_end']}.\n"
    )
    atomic_write_text(path, "\n".join(L) + "\n")


def chart(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    cols = [("2D K", 2, "K"), ("3D K", 3, "K"), ("3D ν", 3, "nu")]
    fig, axs = plt.subplots(
        len(PROTOCOLS), 4, figsize=(17, 4.2 * len(PROTOCOLS)), layout="constrained", squeeze=False
    )
    colours = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00"]
    for i, proto in enumerate(PROTOCOLS):
        for j, (title, dim, nm) in enumerate(cols):
            ax = axs[i, j]
            ss = [s for s in res["states"] if s["dim"] == dim and "skipped" not in s]
            for c, s in zip(colours, ss, strict=False):
                rows = s["protocols"][proto]["rows"]
                x = np.array([r["qd"] for r in rows])
                ref = rows[0]["K_plain"] if nm == "K" else 0.0
                scale = ref if nm == "K" else 1.0
                for tag, mk, ls, dx in (("plain", "o", "--", -0.01), ("screened", "s", "-", 0.01)):
                    y = np.array([r[f"{nm}_{tag}"] for r in rows])
                    e = np.array(
                        [
                            np.nan if r[f"{nm}_{tag}_err"] is None else r[f"{nm}_{tag}_err"]
                            for r in rows
                        ]
                    )
                    # the 68 % interval where there is one (nu: profile likelihood,
                    # one-sided at 1/2)
                    ci = [
                        r[f"{nm}_{tag}_ci68"] or [y_ - e_, y_ + e_]
                        for r, y_, e_ in zip(rows, y, e, strict=False)
                    ]
                    yerr = np.array(
                        [
                            [y_ - c_[0] for y_, c_ in zip(y, ci, strict=False)],
                            [c_[1] - y_ for y_, c_ in zip(y, ci, strict=False)],
                        ]
                    )
                    ax.errorbar(
                        x + dx,
                        y / scale,
                        yerr / scale,
                        color=c,
                        marker=mk,
                        ls=ls,
                        ms=4,
                        capsize=2,
                        mfc="white" if tag == "plain" else c,
                        label=f"φ = {s['phi_nominal']} "
                        f"{'with ℓ' if tag == 'screened' else 'without ℓ'}",
                    )
            ax.set_xlabel("q_max · d_small")
            ax.set_ylabel("K / K(without ℓ, smallest q_max)" if nm == "K" else "ν")
            if nm == "nu":
                ax.axhline(0.5, color="grey", lw=0.8, ls=":")
                ax.set_ylim(0.3, 0.52)  # the same scale in both fields: 1/2 is the bound
            ax.set_title(f"{title} — {PROTOCOLS[proto]}", fontsize=9)
            ax.legend(fontsize=6, ncol=2)
        ax = axs[i, 3]
        for dim, mk in ((2, "o"), (3, "^")):
            ss = [s for s in res["states"] if s["dim"] == dim and "skipped" not in s]
            if not ss:
                continue
            Pm = np.array([s["pressure"]["mean"] * s["d_small"] ** dim for s in ss])
            top = [s["protocols"][proto]["rows"][-1] for s in ss]
            y = np.array([t["ell_over_d"] for t in top])
            # 68 % interval where it exists (one-sided at ell = 0), else +- the error
            ci = [
                t["ell_over_d_ci68"]
                or [y_ - (t["ell_over_d_err"] or 0), y_ + (t["ell_over_d_err"] or 0)]
                for y_, t in zip(y, top, strict=False)
            ]
            lo = np.array([y_ - c[0] for y_, c in zip(y, ci, strict=False)])
            hi = np.array(
                [(np.nan if c[1] is None else c[1]) - y_ for y_, c in zip(y, ci, strict=False)]
            )
            ax.errorbar(
                Pm,
                y,
                [lo, hi],
                marker=mk,
                ls="-",
                capsize=3,
                label=f"{dim}D (q_max d_small = {top[0]['qd']:.2g})",
            )
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("pressure P · d_small^d / ε (dimensionless)")
        ax.set_ylabel("ℓ / d_small")
        ax.set_ylim(bottom=0)
        ax.set_title(f"ℓ vs pressure — {PROTOCOLS[proto]}", fontsize=9)
        ax.legend(fontsize=7)
    fig.suptitle(
        "Does ℓ remove the q_max drift of the fitted moduli? (68 % intervals; open markers: "
        "without ℓ)"
    )
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def update_readme(paragraph: str, path) -> None:
    replace_block(path, MARK_START, MARK_END, bullet(paragraph))


def main(argv=None):
    global OUT, WORK
    ap = benchmark_parser(
        __doc__, OUT, WORK, quick="small ensembles (a few minutes)", readme=README
    )
    ap.add_argument(
        "--workers", type=int, default=1, help="jamming processes (default 1: shared cores)"
    )
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--from-json", action="store_true", help="the same as --replot")
    a = ap.parse_args(argv)
    OUT, WORK = a.out, a.work
    a.from_json = a.from_json or a.replot
    tag = "bench_screening" + ("_quick" if a.quick else "")
    OUT.mkdir(parents=True, exist_ok=True)
    WORK.mkdir(parents=True, exist_ok=True)
    files = {k: repo_path(OUT / f"{tag}.{k}") for k in ("json", "png", "md")}
    if a.from_json:
        res = json.loads((OUT / f"{tag}.json").read_text())
        res["verdict"] = verdict(res)
        # the verdict is recomputed from the saved numbers: their provenance is kept
        write_json(OUT / f"{tag}.json", res)
    else:
        cfg = CONFIG[("smoke" if a.smoke else "quick") if a.quick else "full"]
        t0 = time.perf_counter()
        res = {
            "machine": {
                "platform": platform.platform(),
                "cpus": os.cpu_count(),
                "loadavg": [round(x, 2) for x in os.getloadavg()],
            },
            "quick": a.quick,
            "config": {str(k): {**v, "phis": list(v["phis"])} for k, v in cfg.items()},
            "qd_grid": list(QD),
            "primary_protocol": PRIMARY,
            "significance": SIGNIFICANCE,
            "files": files,
            "states": [],
        }
        for dim in (2, 3):
            c = cfg[dim]
            for phi in c["phis"]:
                print(f"{dim}D N={c['n']} phi={phi}: ensemble, fields, fits ...", flush=True)
                s = state(dim, c["n"], phi, c["packings"], a.workers, not a.no_progress)
                res["states"].append(s)
                if "skipped" in s:
                    print(f"  skipped: {s['skipped']}")
                    continue
                for proto, p in s["protocols"].items():
                    dr = p["drift"]
                    line = (
                        f"  {proto:15s} K drift "
                        f"{p['rows'][0]['qd']:.2g}->{p['rows'][-1]['qd']:.2g}: "
                        f"without ell {pct(dr['K_plain'])}, with ell {pct(dr['K_screened'])}; "
                        "ell/d_small(top) = "
                        f"{fmt(p['rows'][-1]['ell_over_d'], p['rows'][-1]['ell_over_d_err'], 2)}, "
                        f"p = {p['rows'][-1]['p_value']:.2g}"
                    )
                    if dim == 3:
                        line += (
                            "; nu drift "
                            f"{fmt(dr['nu_plain']['value'], dr['nu_plain']['jackknife_se'], 2)} -> "
                            + fmt(dr["nu_screened"]["value"], dr["nu_screened"]["jackknife_se"], 2)
                        )
                    print(line, flush=True)
                print(f"  ({s['time_s']:.0f} s)", flush=True)
        res["time_s"] = time.perf_counter() - t0
        res["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
        res["verdict"] = verdict(res)
        write_result(OUT / f"{tag}.json", res, __file__, a)
    write_markdown(res, OUT / f"{tag}.md")
    chart(res, OUT / f"{tag}.png")
    print(verdict_paragraph(res))
    if a.readme:
        update_readme(readme_paragraph(res), a.readme_file)
    print(f"wrote {files['json']}, {files['png']}, {files['md']}")


if __name__ == "__main__":
    main()
