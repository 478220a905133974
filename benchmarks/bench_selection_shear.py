"""Symmetry-class selection where it matters: unsheared vs quasi-statically sheared 2D
packings.

    python benchmarks/bench_selection_shear.py [--quick | --n1024] [--replot]

Ensembles (made or reused under ``benchmarks/work/selection_shear-...``, resumable: a rerun
jams, shears, measures and fits nothing that is cached there): 2D N = 256 at phi = 0.88;
the first ``pool`` jammed packings are sheared (:func:`vctg_sim.mechanics.quasistatic.simple_shear`,
steps ``d_gamma``) and their states kept at every strain of ``gammas``; the rest stay
unsheared (false-positive ensembles only).  ``--quick``: N = 128, fewer packings, strains
and fits (writes ``*_quick`` files); ``--n1024``: N = 1024 (four times the lattice points
per packing under the same q_max rule), 20 + 20 packings (``*_n1024`` files).

Selection: :func:`vctg_theory.fit.select_class` as the scene calls it (Whittle likelihood,
likelihood-ratio tests at ``alpha = SIGNIFICANCE`` on Bartlett-corrected deviances, the
scene's default ``q_max`` rule), candidates ``NESTED_CLASSES[2]`` plus the rotated square
and rectangular classes (principal axes free).  "Detected" = anything but isotropic chosen.

a. False-positive rate: disjoint ensembles of ``P`` unsheared packings (different seeds),
   and ensembles of the isotropic theory's Gaussian fields on the same q lattice
   (:func:`vctg_theory.fit.synthetic_correlation_data`: the test's calibration without
   model misspecification), with the binomial error ``sqrt(r (1 - r) / M)`` and the Wilson
   68 % interval.
b. Power: the detection rate vs gamma and P over disjoint ensembles of the sheared pool;
   the fitted anisotropy of ``Lambda^-1`` on the whole pool at each gamma (rectangular,
   rotated: the gauge-invariant harmonics ``a2``, stiff axis ``theta_stiff`` of the uniaxial
   compliance, :mod:`vctg_theory.fit.anisotropy`, delta-method errors) against the major
   principal axis of the mean cell stress, ``|dev sigma| / P`` and the fabric anisotropy
   (:mod:`vctg_sim.mechanics.fabric`; jackknife errors over packings).
c. Response cross-check, at the largest strain and at gamma = 0 (control; ``--quick``: the
   largest strain only): the point-force
   response of ``response_packings`` of the same packings (F = 1e-3 x mean contact force,
   ``centres`` force centres per packing spread over the cell).  Fits of the rotated
   rectangular class to the correlations alone, the response alone and jointly; the
   consistency test "one Lambda for both" is the likelihood ratio ``dev_joint - dev_corr -
   dev_resp`` on ``df = nfree_corr + nfree_resp - nfree_joint`` (chi^2); ``a2`` and
   ``theta_stiff`` of the two separate fits are compared in sigma; the response chi^2 of
   the correlation-fitted Lambda with only the gauge (the one direction correlations cannot
   see, ``Lambda -> Lambda + t det``) profiled, against the free response fit; the
   response's mirror asymmetry ``x -> -x`` measured and predicted.

Results: benchmarks/results/bench_selection_shear[_quick|_n1024].{json,png}
(and ``_3d_synthetic.json``).

Measured: ``benchmarks/results/bench_selection_shear[_n1024].json`` and the README block
generated from them by ``bench_selection_shear3d.py --readme`` (no numbers are kept here by
hand).  The N = 256 ensemble was regenerated on 2026-12-22 by the current jamming code (the
earlier packings predated its FIRE and Newton changes).  The N = 1024 ensemble, made by the
same code on another machine, reproduced to 1e-9 up to gamma = 0.05; at gamma = 0.1 the two
machines' quasi-static shear paths part (a plastic event amplifies last-bit differences of
the linear algebra): a2 0.181 -> 0.169, one-Lambda p 0.17 -> 0.19.

3D: ``bench_selection_shear3d.py`` (real sheared 3D packings, and ``--synthetic M``: the
isotropic theory's 3D fields).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from scipy import optimize, stats

from vctg_sim.benchmarking import benchmark_parser, write_result
from vctg_sim.ensemble.sheared_pool import (
    fit_key,
    load_pool,
    pool_responses,
    selection_key,
)
from vctg_sim.mechanics.fabric import tensor_summary
from vctg_sim.observables.point_force_response import PointForceResponse, mirror_signs
from vctg_sim.storage.jsoncache import cached_json, jsonable
from vctg_theory.defaults import SIGNIFICANCE
from vctg_theory.fit import (
    ClassSpec,
    CorrelationData,
    ResponseData,
    ResponseTerm,
    detection_rate,
    fit_correlations,
    selection_record,
    synthetic_correlation_data,
)
from vctg_theory.fit.anisotropy import (
    fit_rotated,
    gauge_shift,
    harmonics_with_errors,
    wrap_axis,
)
from vctg_theory.fit.consistency import one_lambda_fits
from vctg_theory.fit.spec import NU_MAX, iso_from_K_nu
from vctg_theory.moduli import NESTED_CLASSES, moduli
from vctg_theory.pointforce import PointForceModel
from vctg_theory.stats import binomial_rate, disjoint_chunks, mean_sem
from vctg_theory.warnlog import WarningLog

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
WORK = HERE / "work"
CLASSES = tuple(NESTED_CLASSES[2])
ROTATED = ("square", "rectangular")
#: the candidates of the packaged scenes (no rotated class: the scene has no key for them)
SCENE_CLASSES = ("isotropic", "square", "rectangular")
ANISO = ClassSpec("rectangular", 2, rotated=True)
#: lattice modes per axis of the response model (PointForceModel: 32 -> 64 changes it by 2e-3
#: relative, far below these responses' errors; 3x faster)
N_MAX = 32
CONFIG = {
    "full": dict(
        n=256,
        phi=0.88,
        pool=40,
        extra=96,
        gammas=(0.0, 0.01, 0.02, 0.05, 0.1, 0.2),
        d_gamma=0.01,
        chunk_packings=8,
        packings=(4, 8, 16, 32),
        synthetic=100,
        synthetic_packings=8,
        response_packings=16,
        centres=4,
        response_gammas=(0.2, 0.0),
    ),
    "n1024": dict(
        n=1024,
        phi=0.88,
        pool=20,
        extra=20,
        gammas=(0.0, 0.02, 0.05, 0.1),
        d_gamma=0.01,
        chunk_packings=8,
        packings=(4, 8, 16),
        synthetic=30,
        synthetic_packings=8,
        response_packings=8,
        centres=2,
        response_gammas=(0.1,),
    ),
    "smoke": dict(
        n=128,
        phi=0.88,
        pool=4,
        extra=4,
        gammas=(0.0, 0.1),
        d_gamma=0.05,
        chunk_packings=4,
        packings=(4,),
        synthetic=2,
        synthetic_packings=4,
        response_packings=3,
        centres=1,
        response_gammas=(0.1,),
    ),
    "quick": dict(
        n=128,
        phi=0.88,
        pool=8,
        extra=8,
        gammas=(0.0, 0.05, 0.1),
        d_gamma=0.025,
        chunk_packings=4,
        packings=(4,),
        synthetic=8,
        synthetic_packings=4,
        response_packings=3,
        centres=2,
        response_gammas=(0.1,),
    ),
}


# ----------------------------------------------------------------------------- helpers
def rate(chosen: list) -> dict:
    """Detections (anything but isotropic chosen) over ensembles, binomial and Wilson 68 %."""
    return detection_rate(chosen)


cached = cached_json
key = fit_key
skey = selection_key
disjoint = disjoint_chunks


# ----------------------------------------------------------------------------- fits
def select_record(data: CorrelationData, q_max, classes=CLASSES, rotated=ROTATED) -> dict:
    return selection_record(data, q_max, classes, rotated, SIGNIFICANCE)


def aniso_fit(data: CorrelationData, q_max) -> dict:
    f = fit_rotated(data, q_max=q_max)
    h = harmonics_with_errors(f)
    h.update(params=dict(f.params), deviance=f.deviance, success=bool(f.success))
    return h


# ----------------------------------------------------------------------------- response
def profiled_gauge_chi2(resp: ResponseData, p_corr: dict) -> dict:
    """Response chi^2 of the correlation-fitted Lambda with only the gauge ``t`` free."""
    term = ResponseTerm(resp, N_MAX)

    def chi2(t):
        try:
            q = gauge_shift(ANISO, p_corr, t)
        except np.linalg.LinAlgError:
            return 1e30
        if not ANISO.feasible(q):
            return 1e30
        r = term.residual(ANISO, q)
        return float(r @ r)

    L = ANISO.m.numeric(**ANISO.values(p_corr))
    scale = float(np.abs(np.linalg.inv(L)).max())
    mag = np.logspace(-3, 3, 61)
    ts = np.concatenate([-mag[::-1], [0.0], mag]) * scale  # feasible t: a bounded interval
    vals = [chi2(t) for t in ts]
    i = int(np.argmin(vals))
    lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, ts.size - 1)]
    r = optimize.minimize_scalar(
        chi2, bounds=(lo, hi), method="bounded", options={"xatol": 1e-6 * scale}
    )
    q = gauge_shift(ANISO, p_corr, r.x)
    feasible = ts[np.array(vals) < 1e30]
    return {
        "chi2": float(r.fun),
        "t": float(r.x),
        "t_feasible": [float(feasible.min()), float(feasible.max())],
        "t_at_edge": bool(
            i in (0, ts.size - 1)
            or vals[max(i - 1, 0)] >= 1e30
            or vals[min(i + 1, ts.size - 1)] >= 1e30
        ),
        "params": q,
        "model": term.model(ANISO, q),
    }


def mirror_pairs(theta):
    """Index ``j`` of the sector at ``pi - theta_i`` for every sector ``i``."""
    t = np.asarray(theta)
    target = np.angle(np.exp(1j * (np.pi - t)))
    return np.array([int(np.argmin(np.abs(np.angle(np.exp(1j * (t - x)))))) for x in target])


def asymmetry(ang, theta):
    """Mirror asymmetry ``r(theta) - s r(pi - theta)`` ``[..., n_theta, 3]``, ``s`` the Voigt
    signs of ``x -> -x``."""
    return ang - mirror_signs(2) * ang[..., mirror_pairs(theta), :]


def cross_check(
    corr: CorrelationData, per_packing: np.ndarray, theta, protocol, q_max, cell
) -> dict:
    m, s = mean_sem(per_packing)
    # the model's force images on the packings' own lattice (a sheared cell's, shifted by gamma L)
    resp = ResponseData(
        theta, m, s, F=1.0, protocol=protocol, n_packings=per_packing.shape[0], h=cell
    ).floored()
    t0 = time.perf_counter()
    log = WarningLog()
    with log:
        # the separate and joint fits and the one-Lambda statistic, as the library defines
        # them (starts included); then the correlation optimum's gauge profiled on the response
        f = one_lambda_fits(corr, resp, ANISO, q_max, N_MAX)
        rc, rr, rj, rri = f["corr"], f["resp"], f["joint"], f["resp_isotropic"]
        prof = profiled_gauge_chi2(resp, dict(rc.params))
        hc, hr, hj = harmonics_with_errors(rc), harmonics_with_errors(rr), harmonics_with_errors(rj)
    out = {
        "n_response_packings": int(per_packing.shape[0]),
        "fit_warnings": log.lines,
        "fit_time_s": time.perf_counter() - t0,
        "response_n_max": N_MAX,
    }
    dev_c, dev_r, dev_j = rc.deviance, rr.deviance, rj.deviance
    out["consistency_lrt"] = {
        "delta_deviance": f["delta_deviance"],
        "df": f["df"],
        "p_value": f["p_chi2"],
        "dev_corr": dev_c,
        "dev_resp": dev_r,
        "dev_joint": dev_j,
        "joint_parts": dict(rj.deviance_parts),
    }
    out["harmonics"] = {"corr": hc, "resp": hr, "joint": hj}
    diff = {}
    for k, per in (("a2", None), ("theta_stiff", np.pi)):
        d = hc[k] - hr[k] if per is None else (hc[k] - hr[k] + per / 2) % per - per / 2
        e = math.hypot(hc[f"{k}_err"] or 0, hr[f"{k}_err"] or 0)
        diff[k] = {"corr_minus_resp": d, "err": e, "sigma": d / e if e > 0 else None}
    out["difference"] = diff
    rdof = resp.value.size
    out["response_chi2"] = {
        "n_data": rdof,
        "free_rect_rot": {"chi2": dev_r, "nfree": rr.nfree},
        "isotropic": {"chi2": rri.deviance, "nfree": rri.nfree, "nu": rri.params["nu"]},
        "corr_lambda_gauge_profiled": {
            "chi2": prof["chi2"],
            "nfree": 1,
            "t": prof["t"],
            "t_feasible": prof["t_feasible"],
            "t_at_feasibility_edge": prof["t_at_edge"],
        },
        "p_corr_vs_free": float(stats.chi2.sf(max(prof["chi2"] - dev_r, 0), rr.nfree - 1)),
        "p_iso_vs_free": float(stats.chi2.sf(max(rri.deviance - dev_r, 0), rr.nfree - rri.nfree)),
    }
    asym = asymmetry(per_packing, theta)
    am, ae = mean_sem(asym)
    pred = asymmetry(prof["model"], theta)
    pred_free = asymmetry(rr.optimum.objective.terms[0].model(ANISO, dict(rr.params)), theta)
    # the same with the images of the cell's lattice (sheared: shifted by gamma L along x)
    images = PointForceModel(protocol, 2, N_MAX, h=cell)
    iso = ClassSpec("isotropic", 2)
    p_iso = {"K": 1.0, "nu": min(rri.params["nu"], NU_MAX - 1e-6)}
    pred_images_iso = asymmetry(images.response(lambda qq: iso.green(qq, p_iso)), theta)
    pred_images_corr = asymmetry(images.response(lambda qq: ANISO.green(qq, prof["params"])), theta)
    half = np.cos(np.asarray(theta)) > 0  # each mirror pair once
    z0 = (am / ae)[half]
    zp = ((am - pred) / ae)[half]
    out["asymmetry"] = {
        "theta": np.asarray(theta),
        "measured": am,
        "measured_err": ae,
        "predicted_corr": pred,
        "predicted_resp_fit": pred_free,
        "chi2_vs_zero": float(np.sum(z0**2)),
        "chi2_vs_corr_prediction": float(np.sum(zp**2)),
        "chi2_vs_response_fit": float(np.sum((((am - pred_free) / ae)[half]) ** 2)),
        "predicted_images_isotropic": pred_images_iso,
        "predicted_images_corr": pred_images_corr,
        "chi2_vs_images_isotropic": float(np.sum((((am - pred_images_iso) / ae)[half]) ** 2)),
        "chi2_vs_images_corr": float(np.sum((((am - pred_images_corr) / ae)[half]) ** 2)),
        "n": int(z0.size),
    }
    return out


# ----------------------------------------------------------------------------- main
def prepare(cfg, tag: str, classes, rotated):
    """The pool of ``cfg`` made or reused under ``WORK`` and its fields
    (:func:`vctg_sim.ensemble.sheared_pool.load_pool`)."""
    st = load_pool(cfg, WORK, tag, classes, rotated, SIGNIFICANCE)
    info = st.info
    print(
        f"[{tag}] packings: {info['pool']} sheared + {info['extra']} unsheared "
        f"(jam {info['jam_s']:.0f} s, shear {info['shear_s']:.0f} s)",
        flush=True,
    )
    return st


def run(cfg, tag: str) -> dict:
    st = prepare(cfg, tag, CLASSES, ROTATED)
    fits_dir, q_max, log, t0, states = st.fits_dir, st.q_max, st.log, st.t0, st.states
    fields, qx, unsheared, out = st.fields, st.qx, st.unsheared, st.out

    # a. false positives: real unsheared ensembles and the isotropic theory's fields
    t = time.perf_counter()
    fp = {}
    for P in cfg["packings"]:
        recs = [
            cached(
                fits_dir / f"fp_real_P{P}_{i}_{skey(q_max, chunk)}.json",
                lambda c=chunk: select_record(CorrelationData.from_fields(qx, unsheared[c]), q_max),
            )
            for i, chunk in enumerate(disjoint(unsheared.shape[0], P))
        ]
        fp[f"real_P{P}"] = {
            **rate([r["chosen"] for r in recs]),
            "P": P,
            "p_iso_vs_rect_rot": [r["p_iso_vs_rect_rot"] for r in recs],
            "lrt_aic_bic": {
                c: rate([r["chosen_by"][c] for r in recs]) for c in ("lrt", "aic", "bic")
            },
            "select_time_s_mean": float(np.mean([r["time_s"] for r in recs])),
        }
        print(
            f"  FP real P={P}: {fp[f'real_P{P}']['detected']}/{fp[f'real_P{P}']['ensembles']} "
            f"= {fp[f'real_P{P}']['rate']:.3f} +- {fp[f'real_P{P}']['binomial_err']:.3f} "
            f"(alpha {SIGNIFICANCE}) {fp[f'real_P{P}']['chosen']}",
            flush=True,
        )
    K0 = aniso_fit_iso_K(unsheared, qx, q_max)
    lam, mu = iso_from_K_nu(K0, 0.3, 2)
    Ps = cfg["synthetic_packings"]
    grid = int(2 * math.ceil(q_max / (2 * math.pi)) + 2) * 2
    recs = [
        cached(
            fits_dir / f"fp_synth_P{Ps}_{s}_{skey(q_max, K0, grid)}.json",
            lambda s=s: select_record(
                synthetic_correlation_data(
                    moduli("isotropic", 2),
                    {"lam": lam, "mu": mu},
                    grid=grid,
                    n_samples=Ps,
                    q_max=q_max,
                    seed=1000 + s,
                ),
                q_max,
            ),
        )
        for s in range(cfg["synthetic"])
    ]
    fp["synthetic"] = {
        **rate([r["chosen"] for r in recs]),
        "P": Ps,
        "K": K0,
        "grid": grid,
        "p_iso_vs_rect_rot": [r["p_iso_vs_rect_rot"] for r in recs],
        "lrt_aic_bic": {c: rate([r["chosen_by"][c] for r in recs]) for c in ("lrt", "aic", "bic")},
    }
    print(
        f"  FP synthetic P={Ps}: {fp['synthetic']['detected']}/{fp['synthetic']['ensembles']} = "
        f"{fp['synthetic']['rate']:.3f} +- {fp['synthetic']['binomial_err']:.3f} "
        f"{fp['synthetic']['chosen']}",
        flush=True,
    )
    real = [fp[f"real_P{P}"] for P in cfg["packings"]]
    k_all, m_all = sum(v["detected"] for v in real), sum(v["ensembles"] for v in real)
    fp_all = {
        "detected": k_all,
        "ensembles": m_all,
        **binomial_rate(k_all, m_all),
        "p_at_least_this_many_if_rate_alpha": float(stats.binom.sf(k_all - 1, m_all, SIGNIFICANCE)),
    }
    for _k, v in fp.items():
        v["p_at_least_this_many_if_rate_alpha"] = float(
            stats.binom.sf(v["detected"] - 1, v["ensembles"], SIGNIFICANCE)
        )
    for _k, v in fp.items():
        pv = np.array(v["p_iso_vs_rect_rot"])
        v["p_iso_vs_rect_rot_below_alpha"] = float(np.mean(pv < SIGNIFICANCE))
        v["p_iso_vs_rect_rot_ks_uniform_p"] = (
            float(stats.kstest(pv, "uniform").pvalue) if pv.size > 2 else None
        )
    out["false_positive"] = fp
    out["false_positive_real_all_P"] = fp_all
    print(
        f"  FP real, all P: {k_all}/{m_all} = {fp_all['rate']:.3f} +- "
        f"{fp_all['binomial_err']:.3f}; "
        f"P(>= {k_all} | rate = alpha) = {fp_all['p_at_least_this_many_if_rate_alpha']:.3g}",
        flush=True,
    )
    out["false_positive_time_s"] = time.perf_counter() - t

    # b. power and fitted anisotropy vs gamma
    t = time.perf_counter()
    power, aniso, tens = {}, {}, {}
    for g in cfg["gammas"]:
        q, F = fields[g]
        gk = f"{g:.4f}"
        power[gk] = {}
        for P in cfg["packings"]:
            recs = [
                cached(
                    fits_dir / f"power_g{gk}_P{P}_{i}_{skey(q_max, chunk)}.json",
                    lambda c=chunk, q=q, F=F: select_record(
                        CorrelationData.from_fields(q, F[c]), q_max
                    ),
                )
                for i, chunk in enumerate(disjoint(F.shape[0], P))
            ]
            power[gk][str(P)] = {
                **rate([r["chosen"] for r in recs]),
                "P": P,
                "aic": rate([r["chosen_by"]["aic"] for r in recs]),
                "bic": rate([r["chosen_by"]["bic"] for r in recs]),
            }
        aniso[gk] = cached(
            fits_dir / f"aniso2_g{gk}_{key(q_max, F.shape[0])}.json",
            lambda q=q, F=F: aniso_fit(CorrelationData.from_fields(q, F), q_max),
        )
        Pc = cfg["chunk_packings"]
        chunks = [
            cached(
                fits_dir / f"aniso2_g{gk}_P{Pc}_{i}_{key(q_max, c)}.json",
                lambda c=c, q=q, F=F: aniso_fit(CorrelationData.from_fields(q, F[c]), q_max),
            )
            for i, c in enumerate(disjoint(F.shape[0], Pc))
        ]
        a2 = np.array([c["a2"] for c in chunks])
        th = np.array([c["theta_stiff"] for c in chunks])
        aniso[gk]["chunks"] = {
            "P": Pc,
            "a2": a2,
            "theta_stiff": th,
            "a2_mean": float(a2.mean()),
            "a2_sem": float(a2.std(ddof=1) / math.sqrt(a2.size)) if a2.size > 1 else None,
        }
        full_sel = cached(
            fits_dir / f"select_all_g{gk}_{skey(q_max, F.shape[0])}.json",
            lambda q=q, F=F: select_record(CorrelationData.from_fields(q, F), q_max),
        )
        aniso[gk]["selected_all_packings"] = full_sel["chosen"]
        scene_sel = cached(
            fits_dir / f"select_scene_classes_g{gk}_{skey(q_max, F.shape[0])}.json",
            lambda q=q, F=F: select_record(
                CorrelationData.from_fields(q, F), q_max, SCENE_CLASSES, ()
            ),
        )
        aniso[gk]["selected_all_packings_scene_default_classes"] = scene_sel["chosen"]
        aniso[gk]["p_iso_min_all_packings"] = full_sel["p_iso_min"]
        tens[gk] = tensor_summary(states[g])
        a = aniso[gk]
        for other in ("stress_angle", "fabric_angle"):
            d = float(wrap_axis(a["theta_stiff"] - tens[gk][other]["value"]))
            e = math.hypot(a["theta_stiff_err"] or 0, tens[gk][other]["err"])
            a[f"theta_stiff_minus_{other}"] = {
                "value": d,
                "err": e,
                "sigma": d / e if e > 0 else None,
                "a2_significant": bool(a["a2"] > 2 * (a["a2_err"] or np.inf)),
            }
        a["a2_over_fabric_anisotropy"] = a["a2"] / tens[gk]["fabric_anisotropy"]["value"]
        a["a2_over_deviatoric_stress_ratio"] = (
            a["a2"] / tens[gk]["stress_deviatoric_ratio"]["value"]
        )
        print(
            f"  gamma={g:.3f}: detection "
            + ", ".join(
                f"P={P}: {power[gk][str(P)]['detected']}/{power[gk][str(P)]['ensembles']}"
                for P in cfg["packings"]
            )
            + f"; all {F.shape[0]}: {full_sel['chosen']} (scene classes: {scene_sel['chosen']}); "
            f"a2 = {a['a2']:.3f} +- {a['a2_err'] or float('nan'):.3f}, "
            f"theta_stiff = {a['theta_stiff']:.3f} +- {a['theta_stiff_err'] or float('nan'):.3f}; "
            "stress angle "
            f"{tens[gk]['stress_angle']['value']:.3f} +- {tens[gk]['stress_angle']['err']:.3f}, "
            "fabric aniso "
            f"{tens[gk]['fabric_anisotropy']['value']:.4f}",
            flush=True,
        )
    out.update(power=power, anisotropy=aniso, tensors=tens, power_time_s=time.perf_counter() - t)

    # c. response cross-check at the largest strain and at gamma = 0
    t = time.perf_counter()
    out["response"] = {}
    for g in cfg["response_gammas"]:
        gk = f"{g:.4f}"
        per, res = pool_responses(st, g, cfg["response_packings"], cfg["centres"])
        protocol = PointForceResponse().protocol
        theta = protocol.sector_centres(2)
        q, F = fields[g]
        cc = cross_check(
            CorrelationData.from_fields(q, F),
            per,
            theta,
            protocol,
            q_max,
            states[g][0].space if states[g][0].cell is not None else np.eye(2),
        )
        cc.update(
            unconverged=int(sum(r["unconverged"] for r in res)),
            contacts_broken=int(sum(r["contacts_broken"] for r in res)),
        )
        out["response"][gk] = cc
        lrt, rc2 = cc["consistency_lrt"], cc["response_chi2"]
        print(
            f"  response gamma={g:.3f} ({per.shape[0]} packings): one-Lambda LRT dd = "
            f"{lrt['delta_deviance']:.2f} "
            f"on {lrt['df']} df, p = {lrt['p_value']:.3g}; a2 corr "
            f"{cc['harmonics']['corr']['a2']:.3f} vs resp "
            f"{cc['harmonics']['resp']['a2']:.3f} ({cc['difference']['a2']['sigma']}); chi2 resp: "
            "free "
            f"{rc2['free_rect_rot']['chi2']:.1f}, corr-Lambda "
            f"{rc2['corr_lambda_gauge_profiled']['chi2']:.1f}, iso "
            f"{rc2['isotropic']['chi2']:.1f} on {rc2['n_data']}; asym chi2 vs 0 "
            f"{cc['asymmetry']['chi2_vs_zero']:.1f}, "
            f"vs corr pred {cc['asymmetry']['chi2_vs_corr_prediction']:.1f}, vs iso+cell images "
            f"{cc['asymmetry']['chi2_vs_images_isotropic']:.1f}, vs corr+cell images "
            f"{cc['asymmetry']['chi2_vs_images_corr']:.1f} "
            f"(n {cc['asymmetry']['n']})",
            flush=True,
        )
    out["response_time_s"] = time.perf_counter() - t
    out["warnings"] = log.lines
    out["wall_s_total"] = time.perf_counter() - t0
    return out


def aniso_fit_iso_K(fields, q, q_max) -> float:
    return float(
        fit_correlations(
            CorrelationData.from_fields(q, fields), "isotropic", q_max=q_max, profile=False
        ).params["K"]
    )


def main(argv=None):
    global OUT, WORK
    ap = benchmark_parser(__doc__, OUT, WORK)
    ap.add_argument(
        "--n1024", action="store_true", help="the N = 1024 ensembles (more q per packing)"
    )
    a = ap.parse_args(argv)
    OUT, WORK = a.out, a.work
    name = "quick" if a.quick else "n1024" if a.n1024 else "full"
    stem = OUT / ("bench_selection_shear" + ("" if name == "full" else f"_{name}"))
    if a.replot:
        plot(json.loads(stem.with_suffix(".json").read_text()), stem.with_suffix(".png"))
        return
    out = run(CONFIG["smoke" if a.quick and a.smoke else name], name)
    write_result(
        stem.with_suffix(".json"), json.loads(json.dumps(out, default=jsonable)), __file__, a
    )
    plot(json.loads(stem.with_suffix(".json").read_text()), stem.with_suffix(".png"))
    print(f"wrote {stem}.json/.png in {out['wall_s_total']:.0f} s")


# ----------------------------------------------------------------------------- figures
def werr(r) -> list:
    """Asymmetric error bars ``[[below], [above]]`` of the Wilson 68 % intervals of rates ``r``."""
    return [[x["rate"] - x["wilson68"][0] for x in r], [x["wilson68"][1] - x["rate"] for x in r]]


def plot(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = out["config"]
    gk = sorted(out["power"], key=float)
    g = np.array([float(x) for x in gk])
    fig, ax = plt.subplots(2, 3, figsize=(13, 7.5))
    a = ax[0, 0]
    for P in cfg["packings"]:
        r = [out["power"][k][str(P)] for k in gk]
        a.errorbar(
            g,
            [x["rate"] for x in r],
            yerr=werr(r),
            marker="o",
            capsize=3,
            label=f"P = {P} ({r[0]['ensembles']} ens. at gamma=0)",
        )
    a.axhline(out["alpha"], color="k", ls=":", lw=1, label=f"alpha = {out['alpha']}")
    a.set_xscale("symlog", linthresh=0.01)
    a.set_xlabel(r"shear strain $\gamma$")
    a.set_ylabel("P(select anisotropic)  (Wilson 68 % bars)")
    a.set_title("power curve (LRT selection, rotated classes)", fontsize=9)
    a.legend(fontsize=7)
    a = ax[0, 1]
    Ps = np.array(cfg["packings"])
    for k in gk:
        r = [out["power"][k][str(P)] for P in Ps]
        a.errorbar(
            Ps,
            [x["rate"] for x in r],
            yerr=werr(r),
            marker="s",
            capsize=3,
            label=rf"$\gamma$ = {float(k):g}",
        )
    a.axhline(out["alpha"], color="k", ls=":", lw=1)
    a.set_xscale("log", base=2)
    a.set_xlabel("packings per ensemble P")
    a.set_ylabel("P(select anisotropic)")
    a.set_title("power vs ensemble size", fontsize=9)
    a.legend(fontsize=7)
    a = ax[0, 2]
    fp = out["false_positive"]
    names = list(fp)
    a.errorbar(
        range(len(names)),
        [fp[n]["rate"] for n in names],
        yerr=werr([fp[n] for n in names]),
        fmt="o",
        capsize=4,
    )
    a.axhline(out["alpha"], color="k", ls=":", lw=1, label="alpha")
    a.set_xticks(range(len(names)))
    a.set_xticklabels([f"{n}\n({fp[n]['ensembles']} ens.)" for n in names], fontsize=7)
    a.set_ylabel("false-positive rate")
    a.set_title("unsheared: anything but isotropic chosen", fontsize=9)
    a.legend(fontsize=7)
    a = ax[1, 0]
    an, te = out["anisotropy"], out["tensors"]
    a.errorbar(
        g,
        [an[k]["a2"] for k in gk],
        yerr=[an[k]["a2_err"] or 0 for k in gk],
        marker="o",
        capsize=3,
        label=r"$a_2$ of $\Lambda^{-1}$ (all packings)",
    )
    a.errorbar(
        g,
        [an[k]["chunks"]["a2_mean"] for k in gk],
        yerr=[an[k]["chunks"]["a2_sem"] or 0 for k in gk],
        marker="x",
        capsize=3,
        ls="--",
        label=rf"$a_2$ mean over P={an[gk[0]]['chunks']['P']} ensembles",
    )
    a.errorbar(
        g,
        [te[k]["fabric_anisotropy"]["value"] for k in gk],
        yerr=[te[k]["fabric_anisotropy"]["err"] for k in gk],
        marker="^",
        capsize=3,
        label="fabric anisotropy (mean fabric)",
    )
    a.errorbar(
        g,
        [te[k]["stress_deviatoric_ratio"]["value"] for k in gk],
        yerr=[te[k]["stress_deviatoric_ratio"]["err"] for k in gk],
        marker="v",
        capsize=3,
        label=r"$|{\rm dev}\,\sigma|/P$ (mean stress)",
    )
    a.set_xlabel(r"$\gamma$")
    a.set_ylabel("anisotropy")
    a.set_title(r"$\Lambda$ anisotropy vs fabric and stress", fontsize=9)
    a.legend(fontsize=7)
    a = ax[1, 1]
    sig = np.array([an[k]["a2"] > 2 * (an[k]["a2_err"] or np.inf) for k in gk])
    th, the = (
        np.array([an[k]["theta_stiff"] for k in gk]),
        np.array([an[k]["theta_stiff_err"] or 0 for k in gk]),
    )
    a.errorbar(
        g[sig],
        th[sig],
        yerr=the[sig],
        marker="o",
        capsize=3,
        ls="none",
        color="C0",
        label=r"stiff axis of $\Lambda^{-1}$ (correlations; $a_2 > 2\sigma$)",
    )
    a.errorbar(
        g[~sig],
        th[~sig],
        yerr=the[~sig],
        marker="o",
        mfc="none",
        capsize=3,
        ls="none",
        color="C0",
        label=r"same, $a_2 < 2\sigma$ (axis undefined)",
    )
    a.errorbar(
        g,
        [te[k]["stress_angle"]["value"] for k in gk],
        yerr=[te[k]["stress_angle"]["err"] for k in gk],
        marker="v",
        capsize=3,
        label="major principal axis of stress",
    )
    a.errorbar(
        g,
        [te[k]["fabric_angle"]["value"] for k in gk],
        yerr=[te[k]["fabric_angle"]["err"] for k in gk],
        marker="^",
        capsize=3,
        label="major axis of fabric",
    )
    a.axhline(-np.pi / 4, color="k", ls=":", lw=1, label=r"$-\pi/4$")
    a.set_ylim(-np.pi / 2, np.pi / 2)
    a.set_xlabel(r"$\gamma$")
    a.set_ylabel("angle (rad)")
    a.set_title("principal axes", fontsize=9)
    a.legend(fontsize=7)
    a = ax[1, 2]
    rk = sorted(out["response"], key=float)[-1]
    asy = out["response"][rk]["asymmetry"]
    th = np.array(asy["theta"])
    for comp, col in zip(range(3), ("C0", "C1", "C2"), strict=False):
        a.errorbar(
            th,
            np.array(asy["measured"])[:, comp],
            yerr=np.array(asy["measured_err"])[:, comp],
            fmt="o",
            ms=3,
            color=col,
            label=f"measured {['xx', 'yy', 'xy'][comp]}",
        )
        a.plot(th, np.array(asy["predicted_images_corr"])[:, comp], color=col, lw=1.2)
        a.plot(th, np.array(asy["predicted_images_isotropic"])[:, comp], color=col, lw=0.8, ls=":")
    a.axhline(0, color="k", lw=0.5)
    a.set_xlabel(r"$\theta$ (sector)")
    a.set_ylabel(r"$r(\theta) - s\, r(\pi - \theta)$ per unit force")
    a.set_title(
        rf"response mirror asymmetry, $\gamma$ = {float(rk):g}"
        "\n(solid: corr. $\\Lambda$, dotted: isotropic; cell images)",
        fontsize=9,
    )
    a.legend(fontsize=6)
    fig.suptitle(
        f"selection on sheared packings: 2D N = {cfg['n']}, phi = {cfg['phi']}, q_max = "
        f"{out['q_max']:.3g}, "
        f"d_gamma = {cfg['d_gamma']}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
