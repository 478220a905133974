"""Reproduce the paper's table 'Emergent elastic moduli' (../shared/reference/paper_table2.json).

    python benchmarks/reproduce_paper.py --quick      # < 15 min on 2 cores
    python benchmarks/reproduce_paper.py              # 2D N = 8192 (paper's N), 3D N = 4096
    python benchmarks/reproduce_paper.py --summary n8192_2d n8192_3d   # combine -> summary.md

Committed results (benchmarks/results/reproduce/): ``quick`` (``--quick``, from scratch 3.8 min),
``n8192_2d`` (``--n2d 8192 --packings2d 10 --resp-packings 8 --resp-centres 4 --skip-3d``),
``n4096_3d`` (``--skip-2d --packings3d 12``), ``n8192_3d`` (``--skip-2d --n3d 8192
--packings3d 6``) and ``summary`` (``--summary n8192_2d n8192_3d``).

What is measured (DESIGN.md sections 4-5):

* 2D, the four A_G of the paper (1.04e-4 ... 1.07e-4, defined for N = 8192): the nominal
  packing fraction ``phi_nom = 8192 A_G`` is kept when a smaller N is used (A_G = phi_nom / N),
  so the packings are the paper's up to finite size.  Per ensemble: phi after rattler removal,
  z - z_iso (non-rattlers), the virial pressure P_G, and K from the Whittle fit of the
  isotropic class to the lattice correlator C(q) at 0 < |q| <= q_max
  (``vctg_theory.fit.fit_correlations``; 2D correlations fix only K, nu is a gauge).
  The q-averaged pressure correlation <dP(q) dP(-q)> is reported as a model-free check
  (for the isotropic class it *is* K).
* nu from the point-force response at A_G = 1.07e-4: a force F = ``--force`` x (mean contact
  force) -- 1e-3 by default, inside the linear regime (``vctg_sim.response`` measured linearity
  for F <~ 1e-3 fbar; the paper's F ~ 10 is ~100 fbar, where most contacts change) -- on a few
  packings x a few disc centres, fitted jointly with the correlations
  (``vctg_theory.fit.fit_joint``) -> K, nu, lam, mu.
* 3D: N grains at phi_nom = 27000 x 2.56e-5 = 0.6912; the isotropic class fitted to the
  correlations alone gives K, nu, lam, mu.

Normalisation.  Delta sigma(q) = sum_g (sigma_g - mean) e^{i q.r_g} has no 1/N; at fixed phi
the grain force moment sigma_g is N-independent (units eps), so C and K grow like N and
P_G = sum tr sigma_g / (d L^d) grows like N too.  Values measured at N != N_paper are
therefore also shown scaled by N_paper / N; the comparison that does not depend on any
normalisation is the ratio across A_G, K(A_G)/K(1.07e-4) and P_G(A_G)/P_G(1.07e-4).

Resumable: ensembles live in ``--workdir`` (default benchmarks/work/, git-ignored) and are
reused; per-packing response measurements are cached there too.  Results (JSON, Markdown,
PNG) go to ``--out`` (default benchmarks/results/reproduce/), named by ``--tag``.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import math
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from vctg_sim.report import _jsonable  # one JSON cleaner for all result files
from vctg_sim.ensemble import ensemble_paths, make_ensemble  # noqa: E402
from vctg_sim.packing import Packing  # noqa: E402
from vctg_sim.correlations import StressCorrelation  # noqa: E402
from vctg_theory.fit import (CorrelationData, ResponseData, fit_correlations,  # noqa: E402
                             fit_joint)

REF = Path(os.environ.get("VCTG_PAPER_TABLE",
                          HERE.parent.parent / "shared" / "reference" / "paper_table2.json"))
if not REF.exists():
    REF = Path("/work/shared/reference/paper_table2.json")
N_PAPER = {2: 8192, 3: 27000}
A_G_REF_2D = 1.07e-4


def _q_max(n, dim):
    """Scene default: 2 pi M, M = clip(round(N^(1/d) / 4), 2, 8) (well below the grain scale)."""
    return 2 * np.pi * max(2, min(8, int(round(n ** (1.0 / dim) / 4))))


def _mean_sem(x):
    x = np.asarray(x, float)
    return float(x.mean()), (float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else None)


def _ens_dir(work, dim, n, phi, seed):
    return Path(work) / f"{dim}d_N{n}_phi{phi:.5f}_seed{seed}"


def _ensemble(work, dim, n, phi, packings, seed, workers, progress, accept_residual=1e-11):
    """Make/reuse the ensemble; usable = jammed and converged, or stalled at the float64
    rounding floor (force residual / mean contact force <= ``accept_residual``; at
    ftol = 1e-12 FIRE often stalls at 1.4e-12 .. 2.5e-12 near jamming) -- counted apart."""
    d = _ens_dir(work, dim, n, phi, seed)
    t = time.perf_counter()
    er = make_ensemble(dim, n, phi=phi, n_packings=packings, base_seed=seed, out_dir=d,
                       workers=workers, progress=progress)
    wall = time.perf_counter() - t
    tfile = d / "reproduce_jam_timing.json"     # cumulative jam wall time over (resumed) runs
    tj = json.loads(tfile.read_text()) if tfile.exists() else {"wall_s": 0.0, "jammed": 0}
    if er.computed:
        tj = {"wall_s": tj["wall_s"] + wall, "jammed": tj["jammed"] + len(er.computed)}
        tfile.write_text(json.dumps(tj) + "\n")
    paths = [p for p in ensemble_paths(d)][:packings]
    use, bad, floor, worst = [], 0, 0, 0.0
    for pth in paths:
        p = Packing.load(pth)
        res = float(getattr(p, "force_residual", np.inf))
        # jammed requires convergence; a rigid, finite-energy state stalled at the rounding
        # floor is accepted and counted apart
        at_floor = (not p.converged) and res <= accept_residual and p.rigid and p.energy > 0
        if p.jammed or at_floor:
            use.append((p, pth))
            floor += not p.converged
            worst = max(worst, res)
        else:
            bad += 1
    return use, {"dir": str(d), "jammed_now": len(er.computed), "reused": len(er.skipped),
                 "excluded_not_converged_or_unjammed": bad, "accepted_at_rounding_floor": floor,
                 "accept_residual": accept_residual, "max_force_residual_used": worst,
                 "wall_s": wall, "jam_wall_s_cumulative": tj["wall_s"], "jammed_cumulative": tj["jammed"]}


def _scalars(packs, dim):
    out = {}
    for key, fn in (("phi", lambda p: p.phi), ("z_minus_ziso", lambda p: p.z - 2 * dim),
                    ("P_G", lambda p: p.pressure), ("rattler_fraction", lambda p: np.mean(p.rattler)),
                    ("mean_contact_force",
                     lambda p: np.linalg.norm(p.contact_forces, axis=1).mean())):
        m, s = _mean_sem([fn(p) for p in packs])
        out[key] = {"mean": m, "sem": s}
    return out


def _correlations(packs, dim, q_max, progress):
    from tqdm.auto import tqdm
    sc = StressCorrelation(q_max, dim)
    fields = []
    for p in tqdm(packs, desc=f"correlations {dim}D", unit="packing", disable=not progress):
        sc.compute(p)
        fields.append(sc.last_field)
    data = CorrelationData.from_fields(sc.q, np.array(fields))
    pm, pe = sc.pressure_correlation_mean()
    return data, {"mean": pm, "sem": pe}


def _fit_summary(res):
    s = res.summary()
    out = {"class": s["class"], "objective": s["objective"], "deviance": s["deviance"],
           "ndata": s["ndata"], "success": s["success"], "notes": s["notes"]}
    for k in ("K", "nu", "lam", "mu"):
        d = s["derived"].get(k, {})
        out[k] = {"value": d.get("value"), "stderr": d.get("stderr"),
                  "identified": d.get("identified", True)}
        if "ci68" in d:
            out[k]["ci68"] = d["ci68"]
    if "nu" in s["params"] and s["params"]["nu"]["ci68"] is not None:
        out["nu"]["ci68"] = s["params"]["nu"]["ci68"]
        out["nu"]["ci68_method"] = s["params"]["nu"]["ci68_method"]
        out["nu"]["at_bound"] = s["params"]["nu"]["at_bound"]
    return out


# ----------------------------------------------------------------------------- response
def _response_task(path, cache, params):
    """Point-force response of one packing (cached as npz), per unit force."""
    cache = Path(cache)
    if cache.exists():
        z = np.load(cache, allow_pickle=False)
        return {k: z[k] for k in z.files}
    from vctg_sim.response import PointForceResponse
    p = Packing.load(path)
    fbar = float(np.linalg.norm(p.contact_forces, axis=1).mean())
    F = params["force"] * fbar
    t0 = time.perf_counter()
    r = PointForceResponse(F=F, max_centres=params["centres"], n_grid=32, n_theta=24)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r.compute(p)
    s = r.summary()
    out = {"F": np.array(F), "fbar": np.array(fbar), "relaxations": np.array(s["relaxations"]),
           "used": np.array(s["used"]), "unconverged": np.array(s["unconverged"]),
           "contacts_broken": np.array(s["contacts_broken"]),
           "contacts_made": np.array(s["contacts_made"]),
           "wall_s": np.array(time.perf_counter() - t0)}
    if r.n_packings:
        th, ang, _ = r.angular()
        out["theta"], out["ang"] = th, ang / F
    tmp = cache.with_name(cache.stem + f".tmp{os.getpid()}.npz")
    np.savez(tmp, **out)
    os.replace(tmp, cache)
    return out


def _response(use, work_dir, force, centres, n_resp, workers, progress):
    from tqdm.auto import tqdm
    cdir = Path(work_dir) / f"response_F{force:g}_c{centres}"
    cdir.mkdir(parents=True, exist_ok=True)
    items = [(str(pth), str(cdir / f"resp_{Path(pth).stem}.npz")) for _, pth in use[:n_resp]]
    params = {"force": force, "centres": centres}
    t = time.perf_counter()
    res = []
    with cf.ProcessPoolExecutor(max_workers=max(1, min(workers, len(items)))) as ex:
        futs = [ex.submit(_response_task, a, b, params) for a, b in items]
        for f in tqdm(cf.as_completed(futs), total=len(futs), desc="response", unit="packing",
                      disable=not progress):
            res.append(f.result())
    ok = [r for r in res if "ang" in r]
    if not ok:
        raise RuntimeError("response: no relaxation converged")
    A = np.array([r["ang"] for r in ok])
    info = {k: int(sum(int(r[k]) for r in res)) for k in
            ("relaxations", "used", "unconverged", "contacts_broken", "contacts_made")}
    info.update(packings=len(ok), centres_per_packing=centres, force_over_fbar=force,
                F_mean=float(np.mean([float(r["F"]) for r in ok])), dir=str(cdir),
                relax_wall_s_cumulative=float(sum(float(r["wall_s"]) for r in res if "wall_s" in r)),
                wall_s=time.perf_counter() - t)
    rd, note = _resp_data(ok[0]["theta"], A)
    if note:
        info["note"] = note
    return rd, info, (ok[0]["theta"], A)


def _resp_data(theta, A):
    """ResponseData from per-packing angular responses ``A [P, nt, n]`` (mean, floored s.e.)."""
    note = None
    err = A.std(0, ddof=1) / np.sqrt(A.shape[0]) if A.shape[0] > 1 else np.full(A.shape[1:], np.nan)
    if A.shape[0] < 2 or not np.all(np.isfinite(err)):
        err = np.full(A.shape[1:], 0.05 * np.sqrt(np.mean(A.mean(0) ** 2)))
        note = "one packing: errors set to 5 % of the RMS response"
    else:   # floor (as the scene fit does): a handful of packings cannot give ~0 errors
        rms = np.sqrt(np.mean(A.mean(0) ** 2, axis=0, keepdims=True))
        err = np.maximum(err, 0.02 * rms)
    return ResponseData(theta, A.mean(0), err, F=1.0, n_packings=A.shape[0]), note


# ----------------------------------------------------------------------------- main pieces
def run_2d(args, ref_rows, progress):
    n, out_rows = args.n2d, []
    q_max = _q_max(n, 2)
    scale = N_PAPER[2] / n
    corr_at_ref = None
    for row in ref_rows:
        A_G = row["A_G"]
        phi = N_PAPER[2] * A_G
        t0 = time.perf_counter()
        use, ens = _ensemble(args.workdir, 2, n, phi, args.packings2d, args.seed, args.workers,
                             progress, args.accept_residual)
        packs = [u[0] for u in use]
        if len(packs) < 2:
            raise RuntimeError(f"2D A_G={A_G}: only {len(packs)} usable packings")
        sc = _scalars(packs, 2)
        t1 = time.perf_counter()
        data, pp = _correlations(packs, 2, q_max, progress)
        fit = _fit_summary(fit_correlations(data, "isotropic", q_max=q_max))
        wls = _fit_summary(fit_correlations(data, "isotropic", q_max=q_max, objective="wls"))
        r = {"A_G_paper": A_G, "K_fit_wls": wls, "phi_nominal": phi, "A_G_used": phi / n, "N": n,
             "packings": len(packs), "ensemble": ens, **sc, "K_fit": fit,
             "pressure_corr_qmean": pp, "q_max": q_max,
             "wall_s": {"ensemble": ens["wall_s"], "measure_fit": time.perf_counter() - t1,
                        "total": time.perf_counter() - t0}}
        if math.isclose(A_G, A_G_REF_2D):
            corr_at_ref = (use, data, r)
        out_rows.append(r)
        print(f"2D A_G={A_G:.3g} (phi_nom {phi:.4f}, N={n}, {len(packs)} packings): "
              f"phi={sc['phi']['mean']:.4f} z-ziso={sc['z_minus_ziso']['mean']:.3f} "
              f"P_G={sc['P_G']['mean']:.4g} (x{scale:g} = {scale * sc['P_G']['mean']:.4g}) "
              f"K={fit['K']['value']:.4g} (x{scale:g} = {scale * fit['K']['value']:.4g})", flush=True)
    resp = None
    if corr_at_ref is not None and args.resp_packings > 0:
        use, data, r = corr_at_ref
        t = time.perf_counter()
        rd, info, (th, A) = _response(use, _ens_dir(args.workdir, 2, n, N_PAPER[2] * A_G_REF_2D, args.seed),
                             args.force, args.resp_centres, args.resp_packings, args.workers, progress)
        jres = fit_joint(data, rd, "isotropic", q_max=q_max)
        jf = _fit_summary(jres)
        pr = jres.problem
        chi2_r = float(np.sum(pr.resp.residual(pr.spec, jres.params) ** 2))
        dev_c = float(np.sum(pr.corr.residual(pr.spec, jres.params) ** 2))
        jf["response_chi2"], jf["response_ndata"] = chi2_r, int(pr.resp.ndata)
        jf["correlation_deviance"], jf["correlation_ndata"] = dev_c, int(pr.corr.ndata)
        # the response s.e. over a handful of packings is not a reliable weight: report the nu
        # error inflated by sqrt(chi2_resp / n_resp) as well
        infl = math.sqrt(max(chi2_r / max(pr.resp.ndata - 1, 1), 1.0))
        jf["nu"]["stderr_scaled_by_response_chi2"] = (jf["nu"]["stderr"] * infl
                                                     if jf["nu"]["stderr"] is not None else None)
        if A.shape[0] >= 3:    # jackknife over response packings (the honest nu error here)
            from tqdm.auto import tqdm
            nus = []
            for i in tqdm(range(A.shape[0]), desc="jackknife nu", disable=not progress):
                rdi, _ = _resp_data(th, np.delete(A, i, axis=0))
                nus.append(fit_joint(data, rdi, "isotropic", q_max=q_max, profile=False).params["nu"])
            nus = np.array(nus)
            P_ = nus.size
            jf["nu"]["jackknife"] = {"stderr": float(np.sqrt((P_ - 1) / P_ * np.sum((nus - nus.mean()) ** 2))),
                                     "leave_one_out": nus.tolist()}
        info["wall_s_total"] = time.perf_counter() - t
        resp = {"A_G_paper": A_G_REF_2D, "response": info, "joint_fit": jf}
        nu = jf["nu"]
        print(f"2D response at A_G=1.07e-4: nu = {nu['value']:.4g} ± {nu.get('stderr')} "
              f"(ci68 {nu.get('ci68')}), K = {jf['K']['value']:.4g}; {info['relaxations']} relaxations, "
              f"{info['contacts_broken']} contacts broken", flush=True)
    return out_rows, resp


def run_3d(args, ref_row, progress):
    n = args.n3d
    phi = N_PAPER[3] * ref_row["A_G"]
    q_max = args.qmax3d or _q_max(n, 3)
    t0 = time.perf_counter()
    use, ens = _ensemble(args.workdir, 3, n, phi, args.packings3d, args.seed, args.workers,
                         progress, args.accept_residual)
    packs = [u[0] for u in use]
    if len(packs) < 2:
        raise RuntimeError(f"3D: only {len(packs)} usable packings")
    sc = _scalars(packs, 3)
    t1 = time.perf_counter()
    data, pp = _correlations(packs, 3, q_max, progress)
    fit = _fit_summary(fit_correlations(data, "isotropic", q_max=q_max))
    wls = _fit_summary(fit_correlations(data, "isotropic", q_max=q_max, objective="wls"))
    r = {"A_G_paper": ref_row["A_G"], "fit_wls": wls, "phi_nominal": phi, "A_G_used": phi / n, "N": n,
         "packings": len(packs), "ensemble": ens, **sc, "fit": fit,
         "pressure_corr_qmean": pp, "q_max": q_max,
         "wall_s": {"ensemble": ens["wall_s"], "measure_fit": time.perf_counter() - t1,
                    "total": time.perf_counter() - t0}}
    print(f"3D N={n} phi_nom={phi:.4f} ({len(packs)} packings): phi={sc['phi']['mean']:.4f} "
          f"z-ziso={sc['z_minus_ziso']['mean']:.3f} P_G={sc['P_G']['mean']:.4g} "
          f"K={fit['K']['value']:.4g} nu={fit['nu']['value']:.4g} lam={fit['lam']['value']:.4g} "
          f"mu={fit['mu']['value']:.4g}", flush=True)
    return r


# ----------------------------------------------------------------------------- analysis
def normalisation(rows2d, ref2d, row3d, ref3):
    """Ratios ours / paper for candidate normalisations of K (and P_G)."""
    out = {"2D": [], "note": ""}
    for r, p in zip(rows2d, ref2d):
        N = r["N"]
        K, P = r["K_fit"]["K"]["value"], r["P_G"]["mean"]
        Kp = K * N_PAPER[2] / N     # K at the paper's N (K ~ N at fixed phi)
        Pp = P * N_PAPER[2] / N
        out["2D"].append({
            "A_G": p["A_G"],
            "K_ours_at_Npaper_over_K_paper": Kp / p["K"],
            "P_ours_at_Npaper_over_P_paper": Pp / p["P_G"],
            # dimensionless: K N / P^2 = <dP dP> / (N pbar_g^2), pbar_g = P L^d / N
            "K_N_over_P2_ours": K * N / P ** 2,
            "K_N_over_P2_paper": p["K"] * N_PAPER[2] / p["P_G"] ** 2,
            "K_paper_over_PPq_ours_at_Npaper": p["K"] / (r["pressure_corr_qmean"]["mean"] * N_PAPER[2] / N),
            "K_paper_over_K_ours_at_Npaper": p["K"] / Kp,
        })
    if row3d is not None:
        N = row3d["N"]
        K, P = row3d["fit"]["K"]["value"], row3d["P_G"]["mean"]
        out["3D"] = {"K_ours_at_Npaper_over_K_paper": K * N_PAPER[3] / N / ref3["K"],
                     "P_ours_at_Npaper_over_P_paper": P * N_PAPER[3] / N / ref3["P_G"],
                     "K_N_over_P2_ours": K * N / P ** 2,
                     "K_N_over_P2_paper": ref3["K"] * N_PAPER[3] / ref3["P_G"] ** 2}
    return out


def _fmt(v, e=None, nd=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if e is None or not math.isfinite(e):
        return f"{v:.{nd}g}"
    return f"{v:.{nd}g} ± {e:.2g}"


def write_markdown(path, res):
    a = res["args"]
    L = [f"# Reproduction of the paper's table 'Emergent elastic moduli' (`{res['tag']}`)\n",
         f"Generated by `benchmarks/reproduce_paper.py {' '.join(res['argv'])}` on "
         f"{res['machine']['cpus']} CPUs; total wall time {res['wall_s_total']:.0f} s "
         f"({res['wall_s_total'] / 60:.1f} min).\n"]
    rows, ref = res["2d"], res["paper_2d"]
    if rows:
        n = rows[0]["N"]
        s = N_PAPER[2] / n
        pk = sorted({r["packings"] for r in rows})
        pks = f"{pk[0]}" if len(pk) == 1 else f"{pk[0]}–{pk[-1]}"
        L.append(f"## 2D — N = {n} ({pks} packings per A_G; paper: N = 8192, "
                 f"{res['paper_ensembles']['2D']['packings']} packings)\n")
        L.append(f"A_G is the paper's (defined at N = 8192); we keep the nominal fraction "
                 f"φ_nom = 8192·A_G{'' if n == 8192 else f' and use A_G = φ_nom/{n}'}. "
                 f"K: Whittle fit of the isotropic class to C(q), 0 < |q| ≤ q_max = "
                 f"{rows[0]['q_max']:.3g}. "
                 + ("" if n == 8192 else f"Columns '×{s:g}' scale P_G and K (both ∝ N at fixed φ) "
                    "to the paper's N = 8192.") + "\n")
        hdr = ["A_G", "φ_nom = N·A_G", "φ paper", "φ ours", "z−z_iso paper", "z−z_iso ours",
               "P_G paper", "P_G ours"] + ([] if n == 8192 else [f"P_G ours ×{s:g}"]) + \
              ["K paper", "K ours"] + ([] if n == 8192 else [f"K ours ×{s:g}"]) + \
              ["K ours (WLS)", "⟨ΔPΔP⟩_q ours", "P_G ratio paper", "P_G ratio ours", "K ratio paper", "K ratio ours"]
        L.append("| " + " | ".join(hdr) + " |")
        L.append("|" + "---|" * len(hdr))
        iref = [i for i, p in enumerate(ref) if math.isclose(p["A_G"], A_G_REF_2D)][0]
        Pr, Kr = rows[iref]["P_G"]["mean"], rows[iref]["K_fit"]["K"]["value"]
        for r, p in zip(rows, ref):
            K, Ke = r["K_fit"]["K"]["value"], r["K_fit"]["K"]["stderr"]
            P, Pe = r["P_G"]["mean"], r["P_G"]["sem"]
            c = [f"{p['A_G']:.3g}", f"{p['phi_nominal_N_times_A_G']:.4f}", f"{p['phi']:.3f}",
                 _fmt(r["phi"]["mean"], r["phi"]["sem"], 4), f"{p['z_minus_ziso']:.3f}",
                 _fmt(r["z_minus_ziso"]["mean"], r["z_minus_ziso"]["sem"]), f"{p['P_G']:.3g}",
                 _fmt(P, Pe)] + ([] if n == 8192 else [_fmt(P * s, Pe * s if Pe else None)]) + \
                [f"{p['K']:.3g}", _fmt(K, Ke)] + ([] if n == 8192 else [_fmt(K * s, Ke * s if Ke else None)]) + \
                [_fmt(r["K_fit_wls"]["K"]["value"]),
                 _fmt(r["pressure_corr_qmean"]["mean"], r["pressure_corr_qmean"]["sem"]),
                 f"{p['P_G'] / ref[iref]['P_G']:.3f}", f"{P / Pr:.3f}",
                 f"{p['K'] / ref[iref]['K']:.3f}", f"{K / Kr:.3f}"]
            L.append("| " + " | ".join(c) + " |")
        L.append("")
        L.append("'K ours (WLS)': the all-components WLS fit with model weights. On these simulated "
                 "data it is not reliable: C(q) has ≈ 9 % of its power off the transverse subspace, where "
                 "the rank-1 model variance is ≈ 0, so the model weights are huge there and the fit inflates "
                 "K (2D: 4–6× the Whittle K; on exactly transverse synthetic fields the two agree). The "
                 "Whittle K is the one compared.\n")
        rs = res.get("response_2d")
        if rs:
            jf, info = rs["joint_fit"], rs["response"]
            nu = jf["nu"]
            ci = nu.get("ci68")
            L.append(f"**ν from the point-force response (A_G = 1.07e-4)**: ν = "
                     f"{_fmt(nu['value'], nu.get('stderr'))}"
                     + (f" (68 % profile interval [{ci[0]:.3g}, {ci[1]:.3g}]"
                        f"{', at the bound 1/2' if nu.get('at_bound') else ''})" if ci else "")
                     + f"; paper: ν ∈ [0.4, 0.5]. Joint fit (correlations + response): "
                     f"K = {_fmt(jf['K']['value'], jf['K']['stderr'])}, "
                     f"λ = {_fmt(jf['lam']['value'], jf['lam']['stderr'])}, "
                     f"μ = {_fmt(jf['mu']['value'], jf['mu']['stderr'])}. "
                     f"Response χ² = {jf['response_chi2']:.0f} on {jf['response_ndata']} points "
                     f"(errors = s.e. over packings, floored at 2 % of the RMS response); ν error "
                     f"inflated by √(χ²/n): ± {_fmt(jf['nu']['stderr_scaled_by_response_chi2'])}"
                     + (f"; jackknife over response packings: ± {jf['nu']['jackknife']['stderr']:.2g} "
                        f"(the honest one: leave-one-out ν "
                        f"{min(jf['nu']['jackknife']['leave_one_out']):.3g} … "
                        f"{max(jf['nu']['jackknife']['leave_one_out']):.3g})" if "jackknife" in jf["nu"] else "")
                     + ". "
                     f"Response: {info['packings']} packings × {info['centres_per_packing']} disc "
                     f"centres ({info['relaxations']} relaxations, {info['unconverged']} unconverged, "
                     f"{info['contacts_broken']} contacts broken, {info['contacts_made']} made), "
                     f"F = {info['force_over_fbar']:g} × mean contact force (F ≈ {info['F_mean']:.2g}; "
                     f"linear regime — the paper's F ≈ 10 is ≈ 100× the mean contact force, far outside "
                     f"linear response in our measurements).\n")
    r3 = res.get("3d")
    if r3:
        p = res["paper_3d"]
        s3 = N_PAPER[3] / r3["N"]
        f = r3["fit"]
        L.append(f"## 3D — N = {r3['N']} ({r3['packings']} packings; paper: N = 27000, "
                 f"{res['paper_ensembles']['3D']['packings']} packings), φ_nom = 27000 × 2.56e-5 = "
                 f"{r3['phi_nominal']:.4f}\n")
        L.append(f"Isotropic class fitted to the correlations alone (Whittle, q_max = {r3['q_max']:.3g}; "
                 f"the last column: all 21 components by WLS, model weights, which keeps the part of C off "
                 f"the transverse subspace). '×{s3:.3g}' scales P_G and K (∝ N) to N = 27000.\n")
        w = r3["fit_wls"]
        L.append("| quantity | paper | ours | ours ×" + f"{s3:.3g} | ours (WLS) |\n|---|---|---|---|---|")
        L.append(f"| φ | {p['phi']} | {_fmt(r3['phi']['mean'], r3['phi']['sem'], 4)} | | |")
        L.append(f"| z − z_iso | {p['z_minus_ziso']} | {_fmt(r3['z_minus_ziso']['mean'], r3['z_minus_ziso']['sem'])} | | |")
        L.append(f"| P_G | {p['P_G']} | {_fmt(r3['P_G']['mean'], r3['P_G']['sem'])} | "
                 f"{_fmt(r3['P_G']['mean'] * s3)} | |")
        L.append(f"| K | {p['K']} | {_fmt(f['K']['value'], f['K']['stderr'])} | {_fmt(f['K']['value'] * s3)} | "
                 f"{_fmt(w['K']['value'])} |")
        ci = f["nu"].get("ci68")
        L.append(f"| ν | {p['nu']} | {_fmt(f['nu']['value'], f['nu']['stderr'])}"
                 + (f" (68 %: [{ci[0]:.3g}, {ci[1]:.3g}])" if ci else "") + f" | | {_fmt(w['nu']['value'])} |")
        L.append(f"| λ | — | {_fmt(f['lam']['value'], f['lam']['stderr'])} | {_fmt((f['lam']['value'] or 0) * s3)} | {_fmt(w['lam']['value'])} |")
        L.append(f"| μ | — | {_fmt(f['mu']['value'], f['mu']['stderr'])} | {_fmt((f['mu']['value'] or 0) * s3)} | {_fmt(w['mu']['value'])} |")
        L.append(f"| ⟨ΔPΔP⟩_q | — | {_fmt(r3['pressure_corr_qmean']['mean'], r3['pressure_corr_qmean']['sem'])} | | |")
        L.append("")
    nm = res["normalisation"]
    L.append("## Normalisation\n")
    L.append(res["normalisation_text"] + "\n")
    if nm["2D"]:
        L.append("| A_G | K ours(N=8192) / K paper | P_G ours(N=8192) / P_G paper | K·N/P_G² ours | "
                 "K·N/P_G² paper | K paper / ⟨ΔPΔP⟩_q ours(N=8192) |")
        L.append("|---|---|---|---|---|---|")
        for x in nm["2D"]:
            L.append(f"| {x['A_G']:.3g} | {x['K_ours_at_Npaper_over_K_paper']:.3g} | "
                     f"{x['P_ours_at_Npaper_over_P_paper']:.3g} | {x['K_N_over_P2_ours']:.3g} | "
                     f"{x['K_N_over_P2_paper']:.3g} | {x['K_paper_over_PPq_ours_at_Npaper']:.3g} |")
        L.append("")
    if "3D" in nm:
        x = nm["3D"]
        L.append(f"3D: K ours(N=27000)/K paper = {x['K_ours_at_Npaper_over_K_paper']:.3g}, "
                 f"P_G ours(N=27000)/P_G paper = {x['P_ours_at_Npaper_over_P_paper']:.3g}, "
                 f"K·N/P_G² ours {x['K_N_over_P2_ours']:.3g} vs paper {x['K_N_over_P2_paper']:.3g}.\n")
    L.append("## Wall times\n")
    for r in rows:
        L.append(f"- 2D A_G = {r['A_G_paper']:.3g}: ensemble {r['wall_s']['ensemble']:.0f} s this run "
                 f"(jamming, cumulative over runs: {r['ensemble']['jam_wall_s_cumulative']:.0f} s for "
                 f"{r['ensemble']['jammed_cumulative']} packings) "
                 f"({r['ensemble']['jammed_now']} jammed now, {r['ensemble']['reused']} reused, "
                 f"{r['ensemble']['excluded_not_converged_or_unjammed']} excluded, "
                 f"{r['ensemble']['accepted_at_rounding_floor']} used although flagged unconverged: "
                 f"stalled at residual ≤ {r['ensemble']['max_force_residual_used']:.2g} (float64 floor)), "
                 f"correlations + fit {r['wall_s']['measure_fit']:.0f} s")
    if res.get("response_2d"):
        L.append(f"- 2D response + joint fit: {res['response_2d']['response']['wall_s_total']:.0f} s this run "
                 f"(relaxations, summed over workers, when computed: "
                 f"{res['response_2d']['response']['relax_wall_s_cumulative']:.0f} s; cached per packing)")
    if r3:
        L.append(f"- 3D: ensemble {r3['wall_s']['ensemble']:.0f} s this run (jamming, cumulative over "
                 f"runs: {r3['ensemble']['jam_wall_s_cumulative']:.0f} s for {r3['ensemble']['jammed_cumulative']} "
                 f"packings; {r3['ensemble']['jammed_now']} jammed now, "
                 f"{r3['ensemble']['reused']} reused, {r3['ensemble']['excluded_not_converged_or_unjammed']} "
                 f"excluded, {r3['ensemble']['accepted_at_rounding_floor']} stalled at the float64 floor "
                 f"used), correlations + fit {r3['wall_s']['measure_fit']:.0f} s")
    L.append(f"\nFigure: `{res['tag']}.png`. Machine-readable: `{res['tag']}.json`.\n")
    Path(path).write_text("\n".join(L) + "\n")


def normalisation_text(nm, rows):
    if not nm["2D"]:
        return ""
    k = np.array([x["K_ours_at_Npaper_over_K_paper"] for x in nm["2D"]])
    p = np.array([x["P_ours_at_Npaper_over_P_paper"] for x in nm["2D"]])
    qf = [r["pressure_corr_qmean"]["mean"] / r["K_fit"]["K"]["value"] for r in rows]
    c = np.array([x["K_N_over_P2_paper"] / x["K_N_over_P2_ours"] for x in nm["2D"]])
    return (
        "Our C(q) follows DESIGN §5 (no 1/N): Δσ(q) = Σ_g (σ_g − σ̄) e^{iq·r_g} with σ_g the grain force "
        "moment, so at fixed φ C ∝ N·⟨σ_g²⟩ ∝ N and K = ⟨ΔP(q)ΔP(−q)⟩ grows like N, as does P_G. "
        f"(The model-free q-average ⟨ΔPΔP⟩_q exceeds the fitted K by a factor "
        f"{', '.join(f'{x:.3g}' for x in qf)}: it also holds the part of C off the transverse "
        "subspace q_i σ_ij = 0, which the Whittle fit projects out -- measured (2D N = 2048, "
        "φ_nom = 0.8765) ≈ 9 % of the stress power at every |q| ≤ q_max, not growing with q.) Scaled to the paper's N, our K / paper K = "
        f"{', '.join(f'{x:.3g}' for x in k)} (A_G ascending) and P_G / paper P_G = "
        f"{', '.join(f'{x:.3g}' for x in p)}. "
        "A constant K ratio would mean a pure normalisation factor; the ratio's drift with A_G is the "
        "part that a normalisation cannot explain (finite size, fewer packings, protocol). The "
        "normalisation-free comparison is the ratio table above (K/K(1.07e-4), P_G/P_G(1.07e-4)) and "
        "the dimensionless K·N/P_G² = ⟨ΔPΔP⟩/(N p̄_g²), p̄_g = P_G L^d/N the mean grain pressure; "
        f"paper / ours for it = {', '.join(f'{x:.3g}' for x in c)} (mean {c.mean():.3g}): "
        "a nearly constant factor means the paper's K carries an extra constant normalisation "
        "relative to ours on top of the same P_G² scaling. Neither has a 1/N (with one, the "
        "paper's K would be ~N times smaller); the residual factor ≈ 2 (≈ 1.6–1.8 against our "
        "q-averaged ⟨ΔPΔP⟩) is what a two-sided (±q) or real/imaginary-part convention would give, "
        "but the table alone cannot pin it down.")


def make_figure(path, res):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows, ref = res["2d"], res["paper_2d"]
    fig, ax = plt.subplots(2, 2, figsize=(10, 8))
    if rows:
        n = rows[0]["N"]
        s = N_PAPER[2] / n
        A = np.array([p["A_G"] for p in ref]) * 1e4
        lab = f"ours N={n}" + ("" if n == 8192 else f" (×{s:g})")
        P = np.array([r["P_G"]["mean"] for r in rows]) * s
        Pe = np.array([r["P_G"]["sem"] or 0 for r in rows]) * s
        K = np.array([r["K_fit"]["K"]["value"] for r in rows]) * s
        Ke = np.array([r["K_fit"]["K"]["stderr"] or 0 for r in rows]) * s
        ax[0, 0].plot(A, [p["P_G"] for p in ref], "ks--", label="paper")
        ax[0, 0].errorbar(A, P, Pe, fmt="o-", label=lab)
        ax[0, 0].set(xlabel="A_G (×1e-4)", ylabel="P_G", title="virial pressure (2D)")
        ax[0, 1].plot(A, [p["K"] for p in ref], "ks--", label="paper")
        ax[0, 1].errorbar(A, K, Ke, fmt="o-", label=lab)
        ax[0, 1].set(xlabel="A_G (×1e-4)", ylabel="K", yscale="log", title="K = ⟨ΔPΔP⟩ fit (2D)")
        i = int(np.argmin(np.abs(A - A_G_REF_2D * 1e4)))
        ax[1, 0].plot(A, [p["K"] / ref[i]["K"] for p in ref], "ks--", label="K ratio paper")
        ax[1, 0].plot(A, K / K[i], "o-", label="K ratio ours")
        ax[1, 0].plot(A, [p["P_G"] / ref[i]["P_G"] for p in ref], "k^:", label="P_G ratio paper")
        ax[1, 0].plot(A, P / P[i], "^-", label="P_G ratio ours")
        ax[1, 0].set(xlabel="A_G (×1e-4)", ylabel="X(A_G) / X(1.07e-4)", title="normalisation-free ratios (2D)")
        ph = [r["phi"]["mean"] for r in rows]
        z = [r["z_minus_ziso"]["mean"] for r in rows]
        ze = [r["z_minus_ziso"]["sem"] or 0 for r in rows]
        ax[1, 1].plot([p["phi"] for p in ref], [p["z_minus_ziso"] for p in ref], "ks--", label="paper 2D")
        ax[1, 1].errorbar(ph, z, ze, fmt="o-", label=f"ours 2D N={n}")
    r3 = res.get("3d")
    if r3:
        p3 = res["paper_3d"]
        ax[1, 1].text(0.03, 0.97, f"3D: paper φ = {p3['phi']}, z−z_iso = {p3['z_minus_ziso']}\n"
                      f"ours (N={r3['N']}): φ = {r3['phi']['mean']:.4f}, "
                      f"z−z_iso = {r3['z_minus_ziso']['mean']:.3f}", transform=ax[1, 1].transAxes,
                      va="top", fontsize=8)
    ax[1, 1].set(xlabel="φ (after rattler removal)", ylabel="z − z_iso", title="excess coordination")
    for a in ax.ravel():
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle(f"vctg vs paper ({res['tag']})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_summary(out, tag2d, tag3d):
    """Combine the 2D result ``tag2d`` and the 3D result ``tag3d`` into summary.md/.json."""
    out = Path(out)
    r2 = json.loads((out / f"{tag2d}.json").read_text())
    r3 = json.loads((out / f"{tag3d}.json").read_text())
    rows, ref = r2["2d"], r2["paper_2d"]
    iref = [i for i, p in enumerate(ref) if math.isclose(p["A_G"], A_G_REF_2D)][0]
    tab = []
    for r, p in zip(rows, ref):
        tab.append({"dim": 2, "A_G": p["A_G"], "N": r["N"], "packings": r["packings"],
                    "phi": [p["phi"], r["phi"]["mean"]],
                    "z_minus_ziso": [p["z_minus_ziso"], r["z_minus_ziso"]["mean"]],
                    "P_G": [p["P_G"], r["P_G"]["mean"] * N_PAPER[2] / r["N"]],
                    "K": [p["K"], r["K_fit"]["K"]["value"] * N_PAPER[2] / r["N"]],
                    "P_G_ratio": [p["P_G"] / ref[iref]["P_G"], r["P_G"]["mean"] / rows[iref]["P_G"]["mean"]],
                    "K_ratio": [p["K"] / ref[iref]["K"],
                                r["K_fit"]["K"]["value"] / rows[iref]["K_fit"]["K"]["value"]],
                    "nu": [p["nu"], r2["response_2d"]["joint_fit"]["nu"]["value"]
                           if (r2.get("response_2d") and math.isclose(p["A_G"], A_G_REF_2D)) else None]})
    x3, p3 = r3["3d"], r3["paper_3d"]
    s3 = N_PAPER[3] / x3["N"]
    tab.append({"dim": 3, "A_G": p3["A_G"], "N": x3["N"], "packings": x3["packings"],
                "phi": [p3["phi"], x3["phi"]["mean"]],
                "z_minus_ziso": [p3["z_minus_ziso"], x3["z_minus_ziso"]["mean"]],
                "P_G": [p3["P_G"], x3["P_G"]["mean"] * s3], "K": [p3["K"], x3["fit"]["K"]["value"] * s3],
                "nu": [p3["nu"], x3["fit"]["nu"]["value"]], "nu_wls": x3["fit_wls"]["nu"]["value"],
                "lam_mu": [x3["fit"]["lam"]["value"], x3["fit"]["mu"]["value"]]})
    L = ["# Paper vs vctg — summary\n",
         f"2D from `{tag2d}` ({rows[0]['N']} grains), 3D from `{tag3d}` ({x3['N']} grains). "
         "P_G and K are scaled to the paper's N (×N_paper/N; both ∝ N at fixed φ). Each entry: "
         "paper / ours. Details, errors, normalisation and wall times in the per-run Markdown files.\n",
         "| dim | A_G | packings | φ | z − z_iso | P_G | K | P_G/P_G(ref) | K/K(ref) | ν |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    f = lambda a, nd=3: "—" if a is None else (f"{a[0]}–{a[1]}" if isinstance(a, list) else f"{a:.{nd}g}")
    for t in tab:
        nu = t["nu"]
        nus = f"{f(nu[0])} / {f(nu[1])}" + (f" (WLS {t['nu_wls']:.3g})" if "nu_wls" in t else "")
        L.append(f"| {t['dim']} | {t['A_G']:.3g} | {t['packings']} | {t['phi'][0]:.3f} / {t['phi'][1]:.4f} | "
                 f"{t['z_minus_ziso'][0]:.3g} / {t['z_minus_ziso'][1]:.3g} | {t['P_G'][0]:.3g} / {t['P_G'][1]:.3g} | "
                 f"{t['K'][0]:.3g} / {t['K'][1]:.3g} | "
                 + (f"{t['P_G_ratio'][0]:.3f} / {t['P_G_ratio'][1]:.3f} | {t['K_ratio'][0]:.3f} / {t['K_ratio'][1]:.3f}"
                    if "K_ratio" in t else "— | —") + f" | {nus} |")
    L.append("")
    L.append("2D ν: joint correlation + point-force-response fit at A_G = 1.07e-4 (linear-regime force). "
             "3D ν: Whittle fit of the correlations alone (at the bound 1/2 when it shows 0.5); "
             f"3D λ, μ (Whittle, N = {x3['N']}): {x3['fit']['lam']['value']:.3g}, {x3['fit']['mu']['value']:.3g}.\n")
    L.append(r2["normalisation_text"] + "\n")
    (out / "summary.md").write_text("\n".join(L) + "\n")
    (out / "summary.json").write_text(json.dumps(_jsonable({"from": [tag2d, tag3d], "rows": tab}), indent=1) + "\n")
    print(f"wrote {out}/summary.md, summary.json")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="2D N=2048 x 6 packings per A_G, response on 2 packings, 3D N=4096 x 4")
    ap.add_argument("--n2d", type=int, default=None)
    ap.add_argument("--packings2d", type=int, default=None)
    ap.add_argument("--n3d", type=int, default=None)
    ap.add_argument("--packings3d", type=int, default=None)
    ap.add_argument("--resp-packings", type=int, default=None)
    ap.add_argument("--resp-centres", type=int, default=None, help="disc centres per packing")
    ap.add_argument("--force", type=float, default=1e-3, help="F / mean contact force (linear regime)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--qmax3d", type=float, default=None,
                    help="3D q_max (default 2 pi clip(round(N^(1/3)/4), 2, 8))")
    ap.add_argument("--accept-residual", type=float, default=1e-11,
                    help="also use packings whose minimiser stalled with force residual / mean "
                         "contact force below this (float64 floor; jam's ftol is 1e-12)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-2d", action="store_true")
    ap.add_argument("--skip-3d", action="store_true")
    ap.add_argument("--workdir", default=str(HERE / "work"))
    ap.add_argument("--out", default=str(HERE / "results" / "reproduce"))
    ap.add_argument("--tag", default=None, help="result file stem (default: quick / full)")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--summary", nargs=2, metavar=("TAG2D", "TAG3D"),
                    help="only combine two finished runs into summary.md/.json and exit")
    args = ap.parse_args(argv)
    if args.summary:
        write_summary(args.out, *args.summary)
        return 0
    q = args.quick
    for k, vq, vf in (("n2d", 2048, 8192), ("packings2d", 6, 16), ("n3d", 4096, 4096),
                      ("packings3d", 4, 16), ("resp_packings", 2, 4), ("resp_centres", 2, 4)):
        if getattr(args, k) is None:
            setattr(args, k, vq if q else vf)
    args.tag = args.tag or ("quick" if q else "full")
    progress = not args.no_progress
    ref = json.loads(REF.read_text())
    ref2d = sorted([r for r in ref["rows"] if r["dim"] == 2], key=lambda r: r["A_G"])
    ref3 = [r for r in ref["rows"] if r["dim"] == 3 and math.isclose(r["A_G"], 2.56e-5)][0]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    Path(args.workdir).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = {"tag": args.tag, "argv": sys.argv[1:] if argv is None else list(argv),
           "args": vars(args), "reference": str(REF),
           "machine": {"platform": platform.platform(), "python": platform.python_version(),
                       "cpus": os.cpu_count(), "loadavg_start": list(os.getloadavg())},
           "paper_2d": ref2d, "paper_3d": ref3, "paper_ensembles": ref["ensembles"],
           "2d": [], "response_2d": None, "3d": None}
    if not args.skip_2d:
        res["2d"], res["response_2d"] = run_2d(args, ref2d, progress)
    if not args.skip_3d:
        res["3d"] = run_3d(args, ref3, progress)
    res["normalisation"] = normalisation(res["2d"], ref2d, res["3d"], ref3)
    res["normalisation_text"] = normalisation_text(res["normalisation"], res["2d"])
    res["wall_s_total"] = time.perf_counter() - t0
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    (out / f"{args.tag}.json").write_text(json.dumps(_jsonable(res), indent=1) + "\n")
    write_markdown(out / f"{args.tag}.md", res)
    make_figure(out / f"{args.tag}.png", res)
    print(f"wrote {out}/{args.tag}.json, .md, .png in {res['wall_s_total']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
