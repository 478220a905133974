"""The theory's central claim, tested: Lambda from the stress correlations alone against
Lambda from the point-force response alone, on the same packings.

    python benchmarks/bench_corr_vs_response.py [--quick] [--workers 2] [--replot]

States (ensembles made or reused under ``benchmarks/work``; a folder of another benchmark
with the same jamming parameters and seeds is used in place -- make_ensemble jams nothing
that is there): 3D N = 2048 at phi = 0.69 and 0.66, 8 packings each; 2D N = 1024 at
phi = 0.88 (12 packings) and 0.85 (8).  ``--quick``: 3D N = 256 x 4 at 0.69, 2D N = 256 at
0.88 (6) and 0.86 (4), 4 centres per packing.

Measured on each packing: the force-balanced Fourier field up to the default ``q_max``
(:func:`vctg_theory.defaults.default_q_max`, the scene rule) and the point-force response
(:class:`vctg_sim.observables.point_force_response.PointForceResponse`, F = 1e-3 x the packing's
mean contact force,
the scene default) at ``centres`` force centres per packing.  The centres are the grains
nearest ``centres`` nominal points spread over the box (a grid of spacing L/m, m^d >= centres)
rather than the scene's grains inside one disc at the box centre: in 3D at N = 2048 the ball
of radius r0 = 0.05 L holds about one grain, so the scene rule gives one centre per packing;
spread centres also sample independent local structure.  Per packing the responses are
averaged over its centres, then mean and s.e. over packings (errors floored as the scenes
do, ``ResponseData.floored``).  A linearity check (F and 2F at one centre of the first
packing) is recorded per state.

Fits (isotropic class, :mod:`vctg_theory.fit`, defaults throughout, decided before any of
these data were seen): correlations alone (``fit_correlations``, Whittle), response alone
(``fit_response``: the response does not see the scale of Lambda, K is held), joint
(``fit_joint``).  What each term identifies is computed, not assumed: the Fisher information
of each term in (K, nu) at the joint optimum (3D: correlations K and nu, response nu only;
2D: correlations K only, response nu only -- so in 2D the joint fit is the two separate fits
side by side and there is no shared parameter to test).  Differences in units of the
combined error ``hypot(err_1, err_2)`` (an end of a 68 % profile interval on the side facing
the other value where one exists, else the reported s.e.) and of the paired jackknife over
packings (the two fits share the packings).  Agreement: below 2 sigma.  Pre-declared
sensitivity rows (not selections): correlations at q_max -+ 2 pi / L, the response with a
profiled uniform offset per component.  Evidence: the response data against the model at
nu_resp and at nu_corr, and the normalised residuals at both (figure, chi^2 in the JSON).

Writes ``benchmarks/results/bench_corr_vs_response[_quick].{json,png,md}``.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, repo_path, save_figure, write_result
from vctg_sim.ensemble.jammed_ensemble import cached_ensemble
from vctg_sim.ensemble.workers import WorkerPool
from vctg_sim.observables.point_force_response import (
    PointForceResponse,
    centred_responses,
    nominal_centres,
)
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing.jammed import PHI_J, Packing
from vctg_theory.defaults import POINT_FORCE, default_q_max
from vctg_theory.fileio import atomic_write_text, write_json
from vctg_theory.fit import (
    NU_MAX,
    ClassSpec,
    CorrelationData,
    CorrelationTerm,
    ResponseData,
    ResponseTerm,
    fit_correlations,
    fit_joint,
    fit_response,
)
from vctg_theory.stats import jackknife_se, mean_sem
from vctg_theory.warnlog import WarningLog

HERE = Path(__file__).resolve().parent

OUT = HERE / "results"
WORK = HERE / "work"
AGREE_SIGMA = 2.0
FORCE = POINT_FORCE["force"]  # F / mean contact force (scene default, linear regime)
CONFIG = {
    "full": {
        "centres": 8,
        "states": [(3, 2048, 0.69, 8), (3, 2048, 0.66, 8), (2, 1024, 0.88, 12), (2, 1024, 0.85, 8)],
    },
    "quick": {"centres": 4, "states": [(3, 256, 0.69, 4), (2, 256, 0.88, 6), (2, 256, 0.86, 4)]},
    "smoke": {"centres": 1, "states": [(3, 128, 0.69, 4), (2, 128, 0.88, 4)]},
}


# ----------------------------------------------------------------------------- ensembles
def ensemble_dir(dim, n, phi, packings) -> Path:
    """A cached folder with these jamming parameters (seed 0, defaults) and enough packings,
    else this benchmark's own."""
    want = {"A_G": None, "dim": dim, "ftol": 1e-12, "method": "fire", "n": n, "phi": phi}
    for man in sorted(WORK.glob("*/manifest.json")):
        m = json.loads(man.read_text())
        if (
            m.get("jam_params") == want
            and m.get("base_seed") == 0
            and m.get("n_packings", 0) >= packings
        ):
            return man.parent
    return WORK / f"corr_vs_response-{dim}d-n{n}-phi{phi:.4f}"


def ensemble(dim, n, phi, packings, workers):
    out = ensemble_dir(dim, n, phi, packings)
    used, info = cached_ensemble(out, dim, n, phi, packings, workers)
    info["dir"] = repo_path(out)
    return used, info


# ----------------------------------------------------------------------------- measurements
def response_task(path, k, force):
    """Worker: the response of one packing at ``k`` centres (one grain each) -> per unit
    force ``ang [k, n_theta, n]``, records, wall time, warnings
    (:func:`vctg_sim.observables.point_force_response.centred_responses`)."""
    return centred_responses(Packing.load(path), k, force)


def linearity(path, force):
    """Response per unit force at F and 2F, one centre: max relative difference."""
    p = Packing.load(path)
    F = force * float(np.linalg.norm(p.contact_forces, axis=1).mean())
    c = nominal_centres(p.space, 1, p.dim)[0]
    a = [
        PointForceResponse(F=f, centre=c, max_centres=1).compute(p).angular()[1] / f
        for f in (F, 2 * F)
    ]
    return float(np.abs(a[1] - a[0]).max() / np.abs(a[0]).max())


def measure(used, dim, n, centres, workers):
    q_max = default_q_max(n, dim)
    t = time.perf_counter()
    sc = StressCorrelation(q_max + 2 * np.pi, dim)  # one shell more: the q_max variants
    fields = np.array([sc.field(p) for p, _ in used])
    corr = CorrelationData.from_fields(sc.q, fields)
    t_corr = time.perf_counter() - t
    t = time.perf_counter()
    paths = [pth for _, pth in used]
    with WorkerPool(workers) as pool:
        res = list(
            pool.executor.map(response_task, paths, [centres] * len(paths), [FORCE] * len(paths))
        )
        lin = pool.executor.submit(linearity, paths[0], FORCE).result()
    log = WarningLog()
    for r in res:
        log.update(r["warnings"])
    ok = [r for r in res if len(r["ang"])]
    per_packing = np.array([r["ang"].mean(0) for r in ok])  # [P, n_theta, n]
    recs = [x for r in res for x in r["records"]]
    info = {
        "q_max": q_max,
        "corr_time_s": t_corr,
        "resp_wall_s": time.perf_counter() - t,
        "resp_cpu_s_per_relaxation": float(sum(r["time_s"] for r in res) / max(len(recs), 1)),
        "relaxations": len(recs),
        "unconverged": sum(not x["converged"] for x in recs),
        "contacts_broken": sum(x["contacts_broken"] for x in recs),
        "disc_grains_mean": float(np.mean([x["n_disc"] for x in recs])),
        "centres_per_packing": [len(r["ang"]) for r in res],
        "packings_with_response": len(ok),
        "linearity_F_2F_rel": lin,
        "warnings": log.lines,
    }
    return corr, (ok[0]["theta"], per_packing, ok[0]["protocol"]), info


def response_data(theta, per_packing, protocol) -> ResponseData:
    m, s = mean_sem(per_packing)
    return ResponseData(
        theta, m, s, F=1.0, protocol=protocol, n_packings=per_packing.shape[0]
    ).floored()


# ----------------------------------------------------------------------------- fits
def side_error(est: dict, other: float) -> float:
    """The 68 % interval's half on the side facing ``other`` (else the s.e.)."""
    ci = est.get("ci68")
    if ci:
        return (est["value"] - ci[0]) if other < est["value"] else (ci[1] - est["value"])
    return est["stderr"]


def record(r, names):
    out = {}
    for nm in names:
        iv = r.intervals.get(nm, {})
        out[nm] = {
            "value": float(r.params[nm]),
            "stderr": r.error(nm) if r.vary[nm] else None,
            "ci68": iv.get("ci68") if iv.get("method") == "profile likelihood" else None,
            "at_bound": bool(iv.get("at_bound", False)),
            "identified": bool(r.vary[nm]),
        }
    out["error_method"] = r.error_method
    out["deviance_parts"] = dict(r.deviance_parts)
    out["ndata"], out["nfree"], out["success"] = r.ndata, r.nfree, bool(r.success)
    out["notes"], out["warnings"] = list(r.notes), r.warnings.lines
    return out


def identification(corr, resp, q_max, p) -> dict:
    """Per term: Fisher information in (K, nu), scaled by K (K^2 H_KK, K H_Knu, H_nunu), at
    ``p`` (nu capped at 0.45: finite differences need room below the bound)."""
    spec = ClassSpec("isotropic", corr.dim)
    p = {"K": p["K"], "nu": min(p["nu"], 0.45)}
    out = {}
    for name, term in (
        ("correlations", CorrelationTerm(corr, q_max)),
        ("response", ResponseTerm(resp)),
    ):
        H, _ = term.information(spec, p, ["K", "nu"])
        D = np.diag([p["K"], 1.0])
        Hs = D @ H @ D
        ev = np.linalg.eigvalsh(Hs)
        top = float(max(abs(Hs[0, 0]), abs(Hs[1, 1]), 1e-300))
        out[name] = {
            "H_scaled": Hs,
            "at": p,
            "identifies_K": bool(Hs[0, 0] > 1e-9 * top),
            "identifies_nu": bool(Hs[1, 1] > 1e-9 * top),
            "identifies_both": bool(ev[0] > 1e-9 * ev[1]),
        }
    return out


def response_chi2(resp, nu, K=1.0) -> dict:
    """chi^2 of the response at (K, nu) (K does not matter) and the model / residuals."""
    spec, term = ClassSpec("isotropic", resp.dim), ResponseTerm(resp)
    p = {"K": K, "nu": min(nu, NU_MAX)}
    res = term.residual(spec, p)
    return {
        "chi2": float(res @ res),
        "model": term.model(spec, p),
        "residual": res.reshape(resp.value.shape),
    }


def difference(a: dict, b: dict, jk_a, jk_b) -> dict:
    """a - b: value, combined error (sided), sigma; paired jackknife error and sigma."""
    v = a["value"] - b["value"]
    ea, eb = side_error(a, b["value"]), side_error(b, a["value"])
    comb = math.hypot(ea, eb) if ea is not None and eb is not None else None
    out = {
        "value": v,
        "err_a": ea,
        "err_b": eb,
        "combined_err": comb,
        "sigma_combined": v / comb if comb else None,
    }
    if jk_a is not None and jk_b is not None:
        pe = jackknife_se(np.asarray(jk_a) - np.asarray(jk_b))
        out.update(paired_jk_err=pe, sigma_paired=v / pe if pe > 0 else None)
    return out


def fit_state(corr, theta, per_packing, protocol, q_max, dim):
    resp = response_data(theta, per_packing, protocol)
    t = time.perf_counter()
    rc = fit_correlations(corr, "isotropic", q_max=q_max)
    rr = fit_response(resp, "isotropic")
    rj = fit_joint(corr, resp, "isotropic", q_max=q_max)
    fit_s = time.perf_counter() - t
    out = {
        "corr": record(rc, ["K", "nu"]),
        "resp": record(rr, ["nu"]),
        "joint": record(rj, ["K", "nu"]),
        "fit_time_s": fit_s,
    }
    rdof = rr.ndata - rr.nfree
    out["resp"]["chi2_dof"] = rr.deviance_parts["response"] / rdof
    # pre-declared sensitivity rows
    out["variants"] = {
        "corr_q_max": {},
        "resp_offset": record(fit_response(resp, fit_offset=True), ["nu"]),
    }
    for dq in (-2 * np.pi, 2 * np.pi):
        try:
            out["variants"]["corr_q_max"][f"{q_max + dq:.4g}"] = record(
                fit_correlations(corr, "isotropic", q_max=q_max + dq, profile=False), ["K", "nu"]
            )
        except ValueError as e:
            out["variants"]["corr_q_max"][f"{q_max + dq:.4g}"] = {"failed": str(e)}
    # jackknife over packings (paired: both fits leave out the same packing)
    P = corr.n_packings
    t = time.perf_counter()
    jk = {"K_corr": [], "nu_corr": [], "nu_resp": []}
    for j in range(P):
        keep = [i for i in range(P) if i != j]
        c = fit_correlations(corr.resample(keep), "isotropic", q_max=q_max, profile=False)
        r = fit_response(response_data(theta, per_packing[keep], protocol), profile=False)
        jk["K_corr"].append(c.params["K"])
        jk["nu_corr"].append(c.params["nu"])
        jk["nu_resp"].append(r.params["nu"])
    out["jackknife"] = {k: np.array(v) for k, v in jk.items()}
    out["jackknife_time_s"] = time.perf_counter() - t
    out["corr"]["K"]["jk_err"] = jackknife_se(jk["K_corr"])
    out["resp"]["nu"]["jk_err"] = jackknife_se(jk["nu_resp"])
    if dim == 3:
        out["corr"]["nu"]["jk_err"] = jackknife_se(jk["nu_corr"])
        out["nu_corr_minus_resp"] = difference(
            out["corr"]["nu"], out["resp"]["nu"], jk["nu_corr"], jk["nu_resp"]
        )
    out["nu_joint_minus_resp"] = difference(out["joint"]["nu"], out["resp"]["nu"], None, None)
    out["K_joint_minus_corr"] = difference(out["joint"]["K"], out["corr"]["K"], None, None)
    if dim == 3:
        out["nu_joint_minus_corr"] = difference(out["joint"]["nu"], out["corr"]["nu"], None, None)
    out["identification"] = identification(corr, resp, q_max, rj.params)
    # the evidence: the response at nu_resp and at the other estimate of nu
    nu_other = rc.params["nu"] if dim == 3 else rj.params["nu"]
    a, b = response_chi2(resp, rr.params["nu"]), response_chi2(resp, nu_other)
    out["response_evidence"] = {
        "theta": resp.theta,
        "value": resp.value,
        "err": resp.err,
        "nu_resp": rr.params["nu"],
        "nu_other": nu_other,
        "other": "corr" if dim == 3 else "joint",
        "model_resp": a["model"],
        "model_other": b["model"],
        "residual_resp": a["residual"],
        "residual_other": b["residual"],
        "chi2_resp": a["chi2"],
        "chi2_other": b["chi2"],
        "dof": rdof,
        "labels": ["xx", "yy", "xy"] if dim == 2 else ["xx", "yy", "zz", "yz", "xz", "xy"],
    }
    return out


# ----------------------------------------------------------------------------- verdicts
def _f(x, nd=3):
    return "—" if x is None else f"{x:.{nd}g}"


def _est(e, nd=3):
    t = f"{e['value']:.{nd}g}"
    if e.get("stderr") is not None:
        t += f" ± {e['stderr']:.2g}"
    if e.get("ci68"):
        t += f" [{e['ci68'][0]:.3g}, {e['ci68'][1]:.3g}]"
    if e.get("jk_err") is not None:
        t += f" (jk {e['jk_err']:.2g})"
    return t


def _s(x) -> str:
    return "—" if x is None else f"{x:+.1f}"


def _label(sigmas) -> str:
    """'agree' / 'DISAGREE' when every available |sigma| is below / at or above the threshold,
    else 'mixed'."""
    v = [abs(x) < AGREE_SIGMA for x in sigmas if x is not None]
    return "agree" if v and all(v) else "DISAGREE" if v and not any(v) else "mixed"


def _qmax_spread(f, key, value):
    vals = [value] + [v[key]["value"] for v in f["variants"]["corr_q_max"].values() if key in v]
    return min(vals), max(vals)


def verdicts(states) -> list:
    """One statement per state, then the overall lines, computed from the results."""
    out, ratios, nu3 = [], [], []
    for s in states:
        f, d = s["fits"], s["dim"]
        head = f"{d}D N = {s['n']} × {s['packings']}, φ = {s['phi']:.4g}"
        ide = f["identification"]
        idtxt = "; ".join(
            f"{k}: "
            + (
                "K and ν"
                if v["identifies_both"]
                else "K only"
                if v["identifies_K"]
                else "ν only"
                if v["identifies_nu"]
                else "nothing"
            )
            for k, v in ide.items()
        )
        ev = f["response_evidence"]
        P = s["packings"]
        chi_exp = (P - 1) / (P - 3) if P > 3 else None
        rn = f["resp"]["nu"]
        ratios.append(rn["jk_err"] / rn["stderr"])
        chi = (
            f"response χ²/dof {ev['chi2_resp'] / ev['dof']:.2f} at ν_resp (dof {ev['dof']}; errors "
            "estimated "
            f"from {P} packings inflate it by ≈ (P−1)/(P−3) = {_f(chi_exp, 2)} before the floor)"
        )
        if d == 3:
            x = f["nu_corr_minus_resp"]
            c, r = f["corr"]["nu"], f["resp"]["nu"]
            jk_comb = math.hypot(c["jk_err"], r["jk_err"])
            s_jk = x["value"] / jk_comb if jk_comb > 0 else None
            lab = _label([x["sigma_combined"], x.get("sigma_paired")])
            lo, hi = _qmax_spread(f, "nu", c["value"])
            nu3.append((s["phi"], x["value"], x["sigma_combined"], x.get("sigma_paired"), lab))
            xj = f["nu_joint_minus_corr"]
            out.append(
                f"- **{head}: ν_corr = {_est(c)}, ν_resp = {_est(r)}; ν_corr − ν_resp = "
                f"{x['value']:+.3f}: "
                f"{_s(x['sigma_combined'])} σ with the reported errors, "
                f"{_s(x.get('sigma_paired'))} σ paired "
                f"jackknife ({_s(s_jk)} σ with unpaired jackknife errors) → {lab}.** ν_corr over "
                "q_max ∓ 2π/L: "
                f"{lo:.3f}–{hi:.3f}. Joint ν = {_est(f['joint']['nu'])}, K = "
                f"{_est(f['joint']['K'], 4)} "
                f"(joint − corr: ν {_s(xj['sigma_combined'])} σ, K "
                f"{_s(f['K_joint_minus_corr']['sigma_combined'])} σ). "
                f"Residuals: {chi}; {ev['chi2_other'] / ev['dof']:.2f} at ν_corr (Δχ² = "
                f"{ev['chi2_other'] - ev['chi2_resp']:.1f}). Identifies: {idtxt}."
            )
        else:
            xk, xn = f["K_joint_minus_corr"], f["nu_joint_minus_resp"]
            lo, hi = _qmax_spread(f, "K", f["corr"]["K"]["value"])
            out.append(
                f"- **{head}: K_corr = {_est(f['corr']['K'], 4)}, ν_resp = {_est(rn)}; joint K = "
                f"{_est(f['joint']['K'], 4)}, ν = {_est(f['joint']['nu'])}** (joint − separate: K "
                f"{_s(xk['sigma_combined'])} σ, ν {_s(xn['sigma_combined'])} σ; K_corr over q_max "
                "∓ 2π/L: "
                f"{lo:.4g}–{hi:.4g}). Identifies: {idtxt} -- no parameter is fixed by both, so the "
                "joint fit is the "
                "two fits side by side, and 2D offers no correlation-vs-response test of a shared "
                "modulus. "
                f"Residuals: {chi}."
            )
    if nu3:
        out.append(
            "- **3D in sum:** ν_corr − ν_resp = "
            + "; ".join(
                f"{dv:+.3f} at φ = {phi:.4g} ({_s(sc)} σ reported, {_s(sp)} σ paired: {lab})"
                for phi, dv, sc, sp, lab in nu3
            )
            + (
                ". The difference changes sign between the states: no constant offset between the "
                "two routes."
                if len({np.sign(x[1]) for x in nu3}) > 1
                else "."
            )
        )
    if ratios:
        pmin, pmax = min(s["packings"] for s in states), max(s["packings"] for s in states)
        out.append(
            "- The response fit's reported ν error (χ² Fisher, sectors and components taken as "
            "independent) "
            f"is {min(ratios):.1f}–{max(ratios):.1f}× smaller than its jackknife error over "
            "packings at every "
            f"state (a jackknife over {pmin}–{pmax} packings is itself uncertain by about "
            f"{100 / math.sqrt(2 * (pmax - 1)):.0f}–{100 / math.sqrt(2 * (pmin - 1)):.0f} %): "
            "consistent with the sectors and components of one "
            "packing's response being correlated, which the χ² ignores. Differences in units of "
            "the reported "
            "errors are overstated accordingly; the paired jackknife is free of this."
        )
    return out


# ----------------------------------------------------------------------------- output
def write_markdown(path: Path, res: dict) -> None:
    L = (
        [
            f"# Correlations vs point-force response on the same packings (`{res['tag']}`)\n",
            f"`benchmarks/bench_corr_vs_response.py{' --quick' if res['quick'] else ''}`. "
            "Isotropic class; correlations: force-balanced field, Whittle likelihood, default "
            "q_max (scene rule); "
            f"response: F = {FORCE:g} × mean contact force, {res['centres']} centres per packing "
            "(grains nearest points "
            "spread over the box), mean over centres per packing, s.e. over packings, floored as "
            "the scenes do; "
            "response-only fit holds K (the response is blind to the scale of Λ). Errors: reported "
            "(sandwich from 10 "
            "packings on, Fisher below; response: χ² Fisher); [..] 68 % profile interval where ν "
            "nears 1/2; jk: "
            "jackknife over packings. σ combined: difference / hypot(errors), each the interval "
            "half facing the "
            "other value where an interval exists; σ paired: over the paired jackknife. Agreement "
            f"below {AGREE_SIGMA:g} σ. "
            "ν = λ/(2(λ+μ)).\n",
            "## Verdict\n",
        ]
        + res["verdicts"]
        + [""]
    )
    L += [
        "| dim | φ | N × P | q_max | z − z_iso | P | K corr | ν corr | ν resp | K joint | ν joint "
        "| "
        "resp χ²/dof | ν resp (offset) | ν corr at q_max ∓ 2π |",
        "|" + "---|" * 14,
    ]
    for s in res["states"]:
        f = s["fits"]
        qv = " / ".join(
            _f(v.get("nu", {}).get("value"))
            if s["dim"] == 3
            else _f(v.get("K", {}).get("value"), 4)
            for v in f["variants"]["corr_q_max"].values()
        )
        L.append(
            f"| {s['dim']} | {s['phi']:.4g} | {s['n']} × {s['packings']} | "
            f"{s['measure']['q_max']:.4g} | "
            f"{s['z_minus_ziso'][0]:.3f} | {s['pressure'][0]:.3g} | {_est(f['corr']['K'], 4)} | "
            f"{_est(f['corr']['nu']) if s['dim'] == 3 else 'n.i. (gauge)'} | "
            f"{_est(f['resp']['nu'])} | "
            f"{_est(f['joint']['K'], 4)} | {_est(f['joint']['nu'])} | {f['resp']['chi2_dof']:.2f} "
            "| "
            f"{_est(f['variants']['resp_offset']['nu'])} | {qv}{'' if s['dim'] == 3 else ' (K)'} |"
        )
    L += [
        "",
        "## What each term identifies (Fisher information at the joint optimum, K-scaled)\n",
        "| dim | φ | term | K² H_KK | K H_Kν | H_νν | identifies |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in res["states"]:
        for k, v in s["fits"]["identification"].items():
            H = np.asarray(v["H_scaled"])
            L.append(
                f"| {s['dim']} | {s['phi']:.4g} | {k} | {H[0, 0]:.3g} | {H[0, 1]:.3g} | "
                f"{H[1, 1]:.3g} | "
                + (
                    "K, ν"
                    if v["identifies_both"]
                    else "K"
                    if v["identifies_K"]
                    else "ν"
                    if v["identifies_nu"]
                    else "—"
                )
                + " |"
            )
    L += [
        "",
        "## Measurement\n",
        "| dim | φ | ensemble | relaxations (unconverged) | grains per force disc | "
        "contacts broken | F vs 2F (rel.) | worker wall s / relaxation | response wall s | fits + "
        "jackknife s |",
        "|" + "---|" * 10,
    ]
    for s in res["states"]:
        m = s["measure"]
        L.append(
            f"| {s['dim']} | {s['phi']:.4g} | {s['ensemble']['dir']} ({s['ensemble']['made']} "
            "jammed now) | "
            f"{m['relaxations']} ({m['unconverged']}) | {m['disc_grains_mean']:.2f} | "
            f"{m['contacts_broken']} | "
            f"{m['linearity_F_2F_rel']:.1e} | {m['resp_cpu_s_per_relaxation']:.2f} | "
            f"{m['resp_wall_s']:.0f} | "
            f"{s['fits']['fit_time_s'] + s['fits']['jackknife_time_s']:.0f} |"
        )
    warn = [
        (s, w) for s in res["states"] for w in s["measure"]["warnings"] + s["ensemble"]["warnings"]
    ]
    if warn:
        L += [
            "",
            "Warnings recorded: "
            + "; ".join(f"{s['dim']}D φ = {s['phi']:.4g}: {w}" for s, w in warn),
        ]
    jam = sum(s["ensemble"]["time_s"] for s in res["states"])
    L += [
        "",
        f"Figure: `{res['tag']}.png` (per state: the estimates; the response with the model at "
        "ν_resp "
        "(solid) and at ν_corr (3D) / ν_joint (2D) (dashed); the normalised residuals at both).",
        "",
        f"Wall time {res['wall_s_total']:.0f} s (of which making ensembles {jam:.0f} s; a rerun "
        "reuses them), "
        f"{res['workers']} workers, load average "
        f"{res['machine']['loadavg_start']} → {res['machine']['loadavg_end']}.",
        "",
    ]
    atomic_write_text(path, "\n".join(L) + "\n")


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    states = res["states"]
    fig, axs = plt.subplots(
        len(states), 3, figsize=(14, 3.6 * len(states)), squeeze=False, layout="constrained"
    )
    colors = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9"]
    for row, s in zip(axs, states, strict=False):
        f, d = s["fits"], s["dim"]
        ax = row[0]
        items = [
            ("ν corr", f["corr"]["nu"]) if d == 3 else None,
            ("ν resp", f["resp"]["nu"]),
            ("ν resp (offset)", f["variants"]["resp_offset"]["nu"]),
            ("ν joint", f["joint"]["nu"]),
        ]
        items = [x for x in items if x is not None]
        for i, (_lab, e) in enumerate(items):
            v = e["value"]
            lo, hi = (
                (v - e["ci68"][0], e["ci68"][1] - v)
                if e.get("ci68")
                else (e["stderr"] or 0, e["stderr"] or 0)
            )
            ax.errorbar([i], [v], [[lo], [hi]], fmt="o", color=colors[i], capsize=4)
            if e.get("jk_err"):
                ax.errorbar(
                    [i + 0.15],
                    [v],
                    [e["jk_err"]],
                    fmt="none",
                    ecolor=colors[i],
                    alpha=0.5,
                    capsize=2,
                )
        ax.axhline(0.5, color="k", lw=0.8, ls=":")
        ax.set_xticks(range(len(items)), [x[0] for x in items], fontsize=8)
        ax.set_ylabel("ν = λ/(2(λ+μ))")
        ax.set_title(
            f"{d}D N = {s['n']} × {s['packings']}, φ = {s['phi']:.4g} (φ_J ≈ {PHI_J[d]})",
            fontsize=9,
        )
        ev = f["response_evidence"]
        th = np.degrees(np.asarray(ev["theta"]))
        val, err = np.asarray(ev["value"]), np.asarray(ev["err"])
        for c in range(3):  # 2D: xx, yy, xy; 3D: the diagonal (cones about y average the rest to 0)
            row[1].errorbar(
                th,
                val[:, c],
                err[:, c],
                fmt="o",
                ms=3,
                color=colors[c],
                label=f"σ_{ev['labels'][c]}",
            )
            row[1].plot(th, np.asarray(ev["model_resp"])[:, c], "-", color=colors[c])
            row[1].plot(th, np.asarray(ev["model_other"])[:, c], "--", color=colors[c])
            row[2].plot(
                th, np.asarray(ev["residual_resp"])[:, c], "o-", ms=3, color=colors[c], lw=0.8
            )
            row[2].plot(
                th, np.asarray(ev["residual_other"])[:, c], "x--", ms=4, color=colors[c], lw=0.8
            )
        row[1].set_xlabel("θ (deg; 2D atan2(y, x), 3D polar angle from +y)", fontsize=8)
        row[1].set_ylabel("response per unit force (1/L^d)", fontsize=8)
        row[1].set_title(
            f"solid: ν_resp = {ev['nu_resp']:.3f}; dashed: ν_{ev['other']} = {ev['nu_other']:.3f}",
            fontsize=9,
        )
        row[1].legend(fontsize=7)
        row[2].axhline(0, color="k", lw=0.6)
        row[2].set_xlabel("θ (deg)", fontsize=8)
        row[2].set_ylabel("(data − model) / err", fontsize=8)
        row[2].set_title(
            f"χ²/dof {ev['chi2_resp'] / ev['dof']:.2f} (ν_resp, o) vs "
            f"{ev['chi2_other'] / ev['dof']:.2f} (ν_{ev['other']}, x)",
            fontsize=9,
        )
        for a in row:
            a.tick_params(labelsize=7)
    fig.suptitle(f"Correlations vs point-force response, same packings ({res['tag']})", fontsize=10)
    save_figure(fig, path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    global OUT, WORK
    ap = benchmark_parser(__doc__, OUT, WORK)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    OUT, WORK = args.out, args.work
    tag = "bench_corr_vs_response" + ("_quick" if args.quick else "")
    jpath, ppath, mpath = OUT / f"{tag}.json", OUT / f"{tag}.png", OUT / f"{tag}.md"
    if args.replot:
        res = json.loads(jpath.read_text())
        res["verdicts"] = verdicts(res["states"])
        # verdicts recomputed from the saved numbers: their provenance is kept
        write_json(jpath, res)
        plot(res, ppath)
        write_markdown(mpath, res)
        return 0
    cfg = CONFIG[("smoke" if args.smoke else "quick") if args.quick else "full"]
    t0 = time.perf_counter()
    res = {
        "tag": tag,
        "quick": args.quick,
        "workers": args.workers,
        "centres": cfg["centres"],
        "force_over_mean_contact_force": FORCE,
        "agree_sigma": AGREE_SIGMA,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_start": [round(x, 2) for x in os.getloadavg()],
        },
        "states": [],
    }
    for dim, n, phi, packings in cfg["states"]:
        t = time.perf_counter()
        used, ens = ensemble(dim, n, phi, packings, args.workers)
        used = used[:packings]
        print(
            f"{dim}D N = {n} phi = {phi}: {len(used)} packings ({ens['dir']}, {ens['made']} jammed "
            "now)",
            flush=True,
        )
        corr, (theta, per_packing, proto), minfo = measure(
            used, dim, n, cfg["centres"], args.workers
        )
        print(
            f"  measured: {minfo['relaxations']} relaxations, {minfo['resp_wall_s']:.0f} s, "
            f"F/2F {minfo['linearity_F_2F_rel']:.1e}",
            flush=True,
        )
        with WarningLog() as log:
            fits = fit_state(corr, theta, per_packing, proto, minfo["q_max"], dim)
        pk = [p for p, _ in used]
        st = {
            "dim": dim,
            "n": n,
            "phi": phi,
            "packings": per_packing.shape[0],
            "ensemble": ens,
            "measure": minfo,
            "z_minus_ziso": list(mean_sem(np.array([p.z - 2 * dim for p in pk]))),
            "pressure": list(mean_sem(np.array([p.pressure for p in pk]))),
            "fits": fits,
            "fit_warnings": log.lines,
            "wall_s": time.perf_counter() - t,
        }
        res["states"].append(st)
        print("  " + verdicts([st])[0], flush=True)
    res["wall_s_total"] = time.perf_counter() - t0
    res["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    res["verdicts"] = verdicts(res["states"])
    write_result(jpath, res, __file__, args)
    res = json.loads(jpath.read_text())
    plot(res, ppath)
    write_markdown(mpath, res)
    print(f"wrote {jpath.name}, {mpath.name}, {ppath.name} in {res['wall_s_total']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
