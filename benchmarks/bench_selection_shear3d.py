"""Symmetry-class selection on 3D packings: unsheared vs quasi-statically sheared.

    python benchmarks/bench_selection_shear3d.py [--quick]
    python benchmarks/bench_selection_shear3d.py --synthetic 20   # the isotropic theory's fields
    python benchmarks/bench_selection_shear3d.py --linearity      # is the response linear in F?

Ensembles (made or reused under ``benchmarks/work/selection_shear-3d-...``, resumable as the
2D benchmark's, :mod:`vctg_sim.ensemble.sheared_pool`): 3D N = 512 at phi = 0.69; the first
``pool`` jammed packings are sheared in the xy plane
(:func:`vctg_sim.mechanics.quasistatic.simple_shear`,
``x += d_gamma y`` per step) and their states kept at every strain of ``gammas``; the rest
stay unsheared.

Selection: :func:`vctg_theory.fit.select_class` (Whittle likelihood, Bartlett-corrected
likelihood-ratio tests at ``alpha = SIGNIFICANCE``, Bonferroni over a class's tests, the
scene's ``q_max`` rule), candidates isotropic, cubic and hexagonal plus the rotated
hexagonal class (a transversely isotropic ``Lambda^-1`` whose axis is free: three Euler
angles).  "Detected" = anything but isotropic chosen.

a. False positives: disjoint ensembles of ``P`` unsheared packings, binomial and Wilson
   68 % errors, ``P(>= k | rate alpha)``.
b. Power: the detection rate vs gamma and P over disjoint ensembles of the sheared pool.
c. On the whole pool at each gamma: the isotropic class's smallest p-value, the chosen
   class, the rotated hexagonal fit's axis ``n = Q e_z`` against the principal axes of the
   mean cell stress (the angle to the nearest one, its error from the fit's covariance of
   the Euler angles by the delta method), ``|dev sigma| / P`` and the fabric anisotropy
   (jackknife errors over packings).
d. Response cross-check at ``response_gammas``: the point-force response of
   ``response_packings`` of the same packings (``centres`` force centres each, force images
   on the cell's lattice); the rotated hexagonal class (with ``--monoclinic`` also the
   monoclinic class, two-fold axis z: the symmetry simple shear in xy keeps) fitted to the
   correlations, the response and both; the one-Lambda likelihood-ratio test per class.  The
   protocol's cones about the
   force axis y average the xy-plane mirror asymmetry of simple shear away: there is no 3D
   asymmetry comparison.  Its chi^2 p-value assumes independent response errors of known
   size; ``bench_one_lambda_3d.py`` measures the test's null distribution by a parametric
   bootstrap and gives the bootstrap p-value of the real statistic (the README quotes both).

Results: benchmarks/results/bench_selection_shear_3d[_quick].{json,png}.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from scipy import stats

from vctg_sim.benchmarking import (
    benchmark_parser,
    bullet,
    replace_block,
    save_figure,
    write_result,
)
from vctg_sim.ensemble.sheared_pool import load_pool, pool_responses, selection_key, state_dir
from vctg_sim.mechanics.fabric import tensor_summary
from vctg_sim.observables.point_force_response import PointForceResponse, nominal_centres
from vctg_sim.packing.jammed import Packing
from vctg_sim.storage.jsoncache import cached_json
from vctg_theory.defaults import POINT_FORCE, SIGNIFICANCE
from vctg_theory.fit import (
    ClassSpec,
    CorrelationData,
    detection_rate,
    one_lambda_test,
    select_class,
    selection_record,
    synthetic_correlation_data,
)
from vctg_theory.fit.spec import iso_from_K_nu
from vctg_theory.moduli import moduli
from vctg_theory.stats import disjoint_chunks, wilson_interval

HERE = Path(__file__).resolve().parent
WORK = HERE / "work"
README = HERE.parent / "README.md"
OUT = HERE / "results"
CLASSES = ("isotropic", "cubic", "hexagonal")
ROTATED = ("hexagonal",)
AXIAL = ClassSpec("hexagonal", 3, rotated=True)
# the response cross-check's classes: the rotated hexagonal one of the selection, and the
# monoclinic class with its two-fold axis along z -- exactly the symmetry simple shear in the
# xy plane keeps (13 parameters, no angles)
XCHECK_CLASSES = (AXIAL,)
MONOCLINIC = ClassSpec("monoclinic", 3)  # --monoclinic: also this class (~15 min per strain)
CONFIG = {
    "full": dict(
        dim=3,
        n=512,
        phi=0.69,
        pool=32,
        extra=64,
        gammas=(0.0, 0.05, 0.1, 0.2),
        d_gamma=0.01,
        packings=(8, 16, 32),
        response_packings=8,
        centres=2,
        response_gammas=(0.2, 0.0),
    ),
    "quick": dict(
        dim=3,
        n=256,
        phi=0.69,
        pool=4,
        extra=4,
        gammas=(0.0, 0.1),
        d_gamma=0.05,
        packings=(4,),
        response_packings=3,
        centres=1,
        response_gammas=(0.1,),
    ),
    "smoke": dict(
        dim=3,
        n=64,
        phi=0.69,
        pool=3,
        extra=3,
        gammas=(0.0, 0.05),
        d_gamma=0.05,
        packings=(3,),
        response_packings=3,
        centres=1,
        response_gammas=(0.05,),
    ),
}


cached = cached_json
skey = selection_key
disjoint = disjoint_chunks
rate = detection_rate


def prepare(cfg, tag: str, classes, rotated):
    """The pool of ``cfg`` under ``WORK`` and its fields
    (:func:`vctg_sim.ensemble.sheared_pool.load_pool`)."""
    st = load_pool(cfg, WORK, tag, classes, rotated, SIGNIFICANCE)
    info = st.info
    print(
        f"[{tag}] packings: {info['pool']} sheared + {info['extra']} unsheared "
        f"(jam {info['jam_s']:.0f} s, shear {info['shear_s']:.0f} s)",
        flush=True,
    )
    return st


def select_record(data: CorrelationData, q_max, classes, rotated) -> dict:
    return selection_record(data, q_max, classes, rotated, SIGNIFICANCE)


def whole_pool(data: CorrelationData, q_max) -> dict:
    """Selection on all packings plus the rotated hexagonal fit's symmetry axis (lab frame)."""
    sel = select_class(
        data, classes=list(CLASSES), q_max=q_max, rotated=ROTATED, alpha=SIGNIFICANCE
    )
    rec = {
        "chosen": sel.chosen,
        "chosen_by": dict(sel.chosen_by),
        "lrt": sel.lrt,
        "p_iso_min": min(t["p_value"] for t in sel.lrt if t["small"] == "isotropic"),
        "p_iso_threshold": next(r["p_threshold"] for r in sel.table if r["class"] == "isotropic"),
    }
    f = sel.fits[AXIAL.label]
    rec["axis"] = AXIAL.Q(f.params)[:, 2].tolist()
    rec["axial_params"] = {k: float(v) for k, v in f.params.items()}
    # the axis n = Rz(alpha) Ry(beta) e_z depends on (alpha, beta) only: their covariance
    names = list(f.covar_names or [])
    if f.covar is not None and "alpha" in names and "beta" in names:
        k = [names.index("alpha"), names.index("beta")]
        rec["axial_angle_covar"] = np.asarray(f.covar)[np.ix_(k, k)].tolist()
    rec["delta_deviance_iso_axial"] = float(
        sel.fits["isotropic"].deviance_corrected - f.deviance_corrected
    )
    return rec


def axis_vs_stress(rec, sigma) -> dict:
    """Angles (rad) between the fitted axis ``rec['axis']`` and the principal axes of
    ``sigma [3, 3]`` (eigenvalues ascending: the most compressive last), the nearest axis,
    and the angle's error from the fit's (alpha, beta) covariance (delta method; the stress
    axes' own error is left out)."""
    w, v = np.linalg.eigh(sigma)

    def angle(n, k):
        return float(np.arccos(min(1.0, abs(float(np.dot(n, v[:, k]))))))

    axis = np.array(rec["axis"])
    ang = [angle(axis, k) for k in range(3)]
    k = int(np.argmin(ang))
    err = None
    if rec.get("axial_angle_covar") is not None:
        p, h = dict(rec["axial_params"]), 1e-6
        grad = []
        for name in ("alpha", "beta"):
            up, dn = dict(p, **{name: p[name] + h}), dict(p, **{name: p[name] - h})
            grad.append((angle(AXIAL.Q(up)[:, 2], k) - angle(AXIAL.Q(dn)[:, 2], k)) / (2 * h))
        g = np.array(grad)
        err = float(np.sqrt(max(g @ np.array(rec["axial_angle_covar"]) @ g, 0.0)))
    return {
        "eigenvalues": w.tolist(),
        "eigenvectors": v.T.tolist(),
        "angles": ang,
        "nearest": k,
        "angle_to_nearest": ang[k],
        "angle_to_nearest_err": err,
    }


def cross_check_3d(
    corr: CorrelationData,
    per_packing,
    cell,
    q_max,
    cls: ClassSpec,
    sem=None,
    correlated: bool = False,
) -> dict:
    """``Lambda`` of class ``cls`` from the correlations against the response of the same
    packings (force images on the cell's lattice): separate and joint fits, the one-Lambda
    likelihood-ratio test ``dev_joint - dev_corr - dev_resp``, and the response's own test
    isotropic vs ``cls``.  The correlation fit uses the fit layer's default starts (for a
    rotated class the general class's fit projected over all orientations); the response and
    joint fits start from it and from each other's optimum, and the separate fits are refitted
    from the joint optimum (they must not end above what it offers them).  The cones about y
    average the xy-plane mirror asymmetry of simple shear away, so no asymmetry is compared.
    ``sem [n_theta, n]``: the response's standard errors when they are known (a calibration's
    control, ``bench_one_lambda_3d.py``); default their estimate over the packings.
    ``correlated``: the response chi^2 with the components' correlation within a sector
    pooled over sectors (:meth:`ResponseData.from_packings`; ``bench_one_lambda_3d.py``
    measured what treating them as independent does to the test)."""
    out = one_lambda_test(
        corr,
        per_packing,
        PointForceResponse().protocol,
        cls,
        q_max=q_max,
        h=cell,
        correlated=correlated,
        sem=sem,
    )
    if cls.rotated:
        out.update(
            axis_corr=cls.Q(out["params_corr"])[:, 2].tolist(),
            axis_resp=cls.Q(out["params_resp"])[:, 2].tolist(),
            axis_joint=cls.Q(out["params_joint"])[:, 2].tolist(),
        )
    return out


def measured_response(st, cfg, g) -> tuple:
    """The point-force response per unit force of the first ``cfg['response_packings']``
    jammed packings of the pool at strain ``g`` (``cfg['centres']`` centres each, their mean;
    :func:`vctg_sim.ensemble.sheared_pool.pool_responses`): ``(per [P, n_theta, n],
    unconverged relaxations)``."""
    per, recs = pool_responses(st, g, cfg["response_packings"], cfg["centres"])
    return per, sum(r["unconverged"] for r in recs)


def run(cfg, tag: str) -> dict:
    st = prepare(cfg, tag, CLASSES, ROTATED)
    fits_dir, q_max, log, t0, states = st.fits_dir, st.q_max, st.log, st.t0, st.states
    fields, qx, unsheared, out = st.fields, st.qx, st.unsheared, st.out

    def sel(q, F):
        return select_record(CorrelationData.from_fields(q, F), q_max, CLASSES, ROTATED)

    t = time.perf_counter()
    fp = {}
    for P in cfg["packings"]:
        recs = [
            cached(
                fits_dir / f"fp_real_P{P}_{i}_{skey(q_max, chunk)}.json",
                lambda c=chunk: sel(qx, unsheared[c]),
            )
            for i, chunk in enumerate(disjoint(unsheared.shape[0], P))
        ]
        fp[str(P)] = {
            **rate([r["chosen"] for r in recs]),
            "P": P,
            "p_iso_min": [r["p_iso_min"] for r in recs],
            "select_time_s_mean": float(np.mean([r["time_s"] for r in recs])),
        }
        print(
            f"  FP P={P}: {fp[str(P)]['detected']}/{fp[str(P)]['ensembles']} "
            f"{fp[str(P)]['chosen']}",
            flush=True,
        )
    k_all = sum(v["detected"] for v in fp.values())
    m_all = sum(v["ensembles"] for v in fp.values())
    out["false_positive"] = fp
    out["false_positive_all_P"] = {
        "detected": k_all,
        "ensembles": m_all,
        "rate": k_all / max(m_all, 1),
        "wilson68": wilson_interval(k_all, m_all),
        "p_at_least_this_many_if_rate_alpha": float(stats.binom.sf(k_all - 1, m_all, SIGNIFICANCE)),
    }
    out["false_positive_time_s"] = time.perf_counter() - t

    t = time.perf_counter()
    power, pool = {}, {}
    for g in cfg["gammas"]:
        q, F = fields[g]
        gk = f"{g:.4f}"
        power[gk] = {}
        for P in cfg["packings"]:
            recs = [
                cached(
                    fits_dir / f"power_g{gk}_P{P}_{i}_{skey(q_max, chunk)}.json",
                    lambda c=chunk, q=q, F=F: sel(q, F[c]),
                )
                for i, chunk in enumerate(disjoint(F.shape[0], P))
            ]
            power[gk][str(P)] = {
                **rate([r["chosen"] for r in recs]),
                "P": P,
                "p_iso_min": [r["p_iso_min"] for r in recs],
            }
        rec = cached(
            fits_dir / f"pool_g{gk}_{skey(q_max, F.shape[0], 'axis covariance')}.json",
            lambda q=q, F=F: whole_pool(CorrelationData.from_fields(q, F), q_max),
        )
        tens = tensor_summary(states[g])
        pool[gk] = {
            **rec,
            "tensors": tens,
            "axis_vs_stress": axis_vs_stress(rec, np.array(tens["mean_stress"])),
        }
        a = pool[gk]
        print(
            f"  gamma {g}: power "
            + ", ".join(
                f"P={P} {power[gk][str(P)]['detected']}/{power[gk][str(P)]['ensembles']}"
                for P in cfg["packings"]
            )
            + f"; all {F.shape[0]}: {a['chosen']} (p_iso {a['p_iso_min']:.3g}, threshold "
            f"{a['p_iso_threshold']:.3g}); "
            f"|dev s|/P {tens['stress_deviatoric_ratio']['value']:.3f}; axis "
            f"{np.round(a['axis'], 3).tolist()}, "
            f"{_deg(a['axis_vs_stress'])} from the {AXIS_NAMES[a['axis_vs_stress']['nearest']]} "
            "stress axis",
            flush=True,
        )
    out["power"], out["pool"] = power, pool
    out["power_time_s"] = time.perf_counter() - t

    t = time.perf_counter()
    out["response"] = {}
    for g in cfg["response_gammas"]:
        gk = f"{g:.4f}"
        per, bad = measured_response(st, cfg, g)
        q, F = fields[g]
        cell = states[g][0].space if states[g][0].cell is not None else np.eye(3)
        out["response"][gk] = {}
        for cls in XCHECK_CLASSES + ((MONOCLINIC,) if cfg.get("monoclinic") else ()):
            with log:
                cc = cached(
                    fits_dir
                    / f"xcheck_{cls.label}_g{gk}_{skey(q_max, len(per), cfg['centres'])}.json",
                    lambda cls=cls, q=q, F=F, per=per, cell=cell: cross_check_3d(
                        CorrelationData.from_fields(q, F), per, cell, q_max, cls
                    ),
                )
            cc["unconverged_relaxations"] = bad
            out["response"][gk][cls.label] = cc
            lrt, ric = cc["consistency_lrt"], cc["response_iso_vs_class"]
            print(
                f"  response gamma {g} ({cc['n_response_packings']} packings), {cls.label}: "
                "one-Lambda LRT dd = "
                f"{lrt['delta_deviance']:.2f} on {lrt['df']} df, p = {lrt['p_value']:.3g}; "
                "response alone iso vs "
                f"{cls.label} p = {ric['p_value']:.3g} ({cc['time_s']:.0f} s)",
                flush=True,
            )
    out["response_time_s"] = time.perf_counter() - t
    out["warnings"] = log.lines
    out["wall_s_total"] = time.perf_counter() - t0
    return out


def linearity(cfg, n_packings: int = 8, scales=(1.0, 0.25, -1.0)) -> dict:
    """Is the measured response linear?  At each of ``cfg['response_gammas']``, for the first
    ``n_packings`` jammed packings (one centre each), the response per unit force at the
    standard force times each of ``scales``: the largest difference from the standard one
    relative to its largest component, the contacts broken, and the mean over sectors of
    |mean difference| / s.e. over packings (a plastic event or a broken contact would show
    as a difference comparable to the s.e.)."""
    st = prepare(cfg, "linearity", CLASSES, ROTATED)
    out = {"scales": list(scales), "n_packings": n_packings}
    for g in cfg["response_gammas"]:
        paths = [
            p
            for p, o in zip(
                sorted(state_dir(st.work, g).glob("packing_*.npz")), st.ok, strict=False
            )
            if o
        ][:n_packings]
        angs = {s: [] for s in scales}
        broken = {s: 0 for s in scales}
        for pth in paths:
            pk = Packing.load(pth)
            F0 = POINT_FORCE["force"] * float(np.linalg.norm(pk.contact_forces, axis=1).mean())
            c = nominal_centres(pk.space, 1, pk.dim)[0]
            for s in scales:
                r = PointForceResponse(F=F0 * s, centre=c, max_centres=1).compute(pk)
                angs[s].append(r.angular()[1] / (F0 * s))
                broken[s] += int(sum(x["contacts_broken"] for x in r.records))
        A = {s: np.array(v) for s, v in angs.items()}
        ref = A[scales[0]]
        sem = ref.std(0, ddof=1) / math.sqrt(ref.shape[0])
        out[f"{g:.4f}"] = {
            str(s): {
                "max_rel_diff": float(np.abs(A[s] - ref).max() / np.abs(ref).max()),
                "diff_over_sem": float(np.mean(np.abs((A[s] - ref).mean(0)) / sem)),
                "contacts_broken": broken[s],
            }
            for s in scales[1:]
        } | {"contacts_broken_standard": broken[scales[0]]}
        print(
            f"  linearity gamma {g}: "
            + ", ".join(
                f"x{s}: max rel diff {v['max_rel_diff']:.1e}, |diff|/se {v['diff_over_sem']:.1e}, "
                "broken "
                f"{v['contacts_broken']}"
                for s, v in out[f"{g:.4f}"].items()
                if isinstance(v, dict)
            ),
            flush=True,
        )
    return out


def synthetic_3d(m: int) -> dict:
    """3D false positives on the isotropic theory's fields (no misspecification): ``m``
    ensembles of 8 fields, 12^3 grid,
    q_max = 4 pi, candidates isotropic, cubic, tetragonal + cubic rotated (Euler angles)."""
    q_max = 4 * np.pi
    lam, mu = iso_from_K_nu(1.0, 0.3, 3)
    work = WORK / "selection_shear-3d-synthetic"
    recs = []
    for s in range(m):

        def one(s=s):
            d = synthetic_correlation_data(
                moduli("isotropic", 3),
                {"lam": lam, "mu": mu},
                grid=12,
                n_samples=8,
                q_max=q_max,
                seed=3000 + s,
            )
            sel = select_class(
                d,
                classes=["isotropic", "cubic", "tetragonal"],
                q_max=q_max,
                rotated=("cubic",),
                alpha=SIGNIFICANCE,
            )
            return {
                "chosen": sel.chosen,
                "chosen_by": dict(sel.chosen_by),
                "time_s": sel.timing["fits"],
            }

        recs.append(cached(work / f"fp_synth3d_{s}_{skey(q_max)}.json", one))
    out = {
        **rate([r["chosen"] for r in recs]),
        "alpha": SIGNIFICANCE,
        "P": 8,
        "grid": 12,
        "q_max": q_max,
        "aic": rate([r["chosen_by"]["aic"] for r in recs]),
        "bic": rate([r["chosen_by"]["bic"] for r in recs]),
        "select_time_s_mean": float(np.mean([r["time_s"] for r in recs])),
    }
    out["p_at_least_this_many_if_rate_alpha"] = float(
        stats.binom.sf(out["detected"] - 1, m, SIGNIFICANCE)
    )
    print(
        f"3D synthetic FP: {out['detected']}/{m} = {out['rate']:.3f} +- {out['binomial_err']:.3f} "
        f"(alpha {SIGNIFICANCE}; {out['chosen']}; {out['select_time_s_mean']:.1f} s per selection)"
    )
    return out


#: the principal axes of the cell stress by eigenvalue, ascending (compressive positive)
AXIS_NAMES = ("least compressive", "intermediate", "most compressive")


def _deg(a) -> str:
    e = a.get("angle_to_nearest_err")
    return f"{math.degrees(a['angle_to_nearest']):.0f}°" + (
        "" if e is None else f" ± {math.degrees(e):.0f}°"
    )


def _rate(v) -> str:
    return f"{v['detected']}/{v['ensembles']}"


def readme_text() -> str:
    """The README paragraph from the 2D (N = 256, 1024), 3D and 3D-synthetic result files."""
    r = {
        k: json.loads((OUT / f"bench_selection_shear{k}.json").read_text())
        for k in ("", "_n1024", "_3d", "_3d_synthetic")
    }
    d2, d4, d3, syn = r[""], r["_n1024"], r["_3d"], r["_3d_synthetic"]
    alpha = d2["alpha"]

    def fp2(d):
        a = d["false_positive_real_all_P"]
        return (
            f"{a['detected']}/{a['ensembles']} unsheared ensembles (P = "
            + ", ".join(
                f"{d['false_positive'][f'real_P{P}']['P']}: "
                f"{_rate(d['false_positive'][f'real_P{P}'])}"
                for P in d["config"]["packings"]
            )
            + f"; P(≥ {a['detected']} | α) = {a['p_at_least_this_many_if_rate_alpha']:.2f}), "
            "isotropic-theory "
            f"fields {_rate(d['false_positive']['synthetic'])}"
        )

    def power2(d, only_detected=False):
        rows = [
            g
            for g in d["power"]
            if float(g) > 0
            and (not only_detected or any(v["detected"] for v in d["power"][g].values()))
        ]
        if not rows:
            return "none at any strain"
        text = "; ".join(
            f"γ = {float(g):g}: "
            + ", ".join(f"{_rate(v)} (P = {P})" for P, v in d["power"][g].items())
            for g in rows
        )
        return text + (
            "; none at the other strains"
            if only_detected and len(rows) < len(d["power"]) - 1
            else ""
        )

    def aniso2(d):
        out = []
        for g, a in d["anisotropy"].items():
            t = d["tensors"][g]
            out.append(
                f"γ = {float(g):g}: a2 = {a['a2']:.3f} ± {a['a2_err']:.3f}, stiff axis "
                f"{a['theta_stiff']:.2f} ± "
                f"{a['theta_stiff_err']:.2f} rad vs stress axis {t['stress_angle']['value']:.2f} ± "
                f"{t['stress_angle']['err']:.2f} (all packings: {a['selected_all_packings']})"
            )
        return "; ".join(out)

    g4 = max(d4["response"], key=float)
    cc = d4["response"][g4]
    a3 = d3["false_positive_all_P"]
    pool = "; ".join(
        f"γ = {float(g):g}: {v['chosen']} (p = {v['p_iso_min']:.2g}, |dev σ|/P = "
        f"{v['tensors']['stress_deviatoric_ratio']['value']:.3f}, rotated-hexagonal axis "
        f"{_deg(v['axis_vs_stress'])} from the "
        f"{AXIS_NAMES[v['axis_vs_stress']['nearest']]} principal stress axis)"
        for g, v in d3["pool"].items()
    )
    text = (
        f"**Class selection on real packings** (`benchmarks/bench_selection_shear.py`, "
        f"`bench_selection_shear3d.py`; α = {alpha}, Bonferroni over a class's tests, rotated "
        "classes among "
        "the candidates; rates are detections / disjoint ensembles). False positives: 2D N = 256 "
        f"{fp2(d2)}; "
        f"2D N = 1024 {fp2(d4)}; 3D N = {d3['config']['n']} {a3['detected']}/{a3['ensembles']} "
        f"(P(≥ {a3['detected']} | α) = {a3['p_at_least_this_many_if_rate_alpha']:.2f}), 3D "
        "isotropic-theory "
        f"fields {_rate(syn)}. "
        f"Power (not isotropic) in simple shear, 2D N = 1024: {power2(d4)}; 2D N = 256: "
        f"{power2(d2, only_detected=True)}; "
        f"3D N = {d3['config']['n']}: "
        + "; ".join(
            f"γ = {float(g):g}: "
            + ", ".join(f"{_rate(v)} (P = {P})" for P, v in d3["power"][g].items())
            for g in d3["power"]
            if float(g) > 0
        )
        + f". Fitted anisotropy, 2D N = 1024: {aniso2(d4)}. 3D whole pool ({d3['pool_used']} "
        f"packings): {pool}. "
        f"Response cross-check (2D N = 1024, γ = {float(g4):g}, {cc['n_response_packings']} "
        "packings, force "
        f"images on the sheared cell's lattice): a2 {cc['harmonics']['resp']['a2']:.3f} (response) "
        "vs "
        f"{cc['harmonics']['corr']['a2']:.3f} (correlations), "
        f"{abs(cc['difference']['a2']['sigma']):.2f} σ apart; "
        f"one-Λ likelihood-ratio test p = {cc['consistency_lrt']['p_value']:.2f}."
    )
    for g, per_class in d3.get("response", {}).items():
        parts = []
        for label, c3 in per_class.items():
            lrt, ric = c3["consistency_lrt"], c3["response_iso_vs_class"]
            parts.append(
                f"{label}: one-Λ test p = {lrt['p_value']:.2g} (Δdeviance "
                f"{lrt['delta_deviance']:.1f} on "
                f"{lrt['df']} dof), the response alone isotropic vs {label} p = "
                f"{ric['p_value']:.2g}"
            )
        n = next(iter(per_class.values()))["n_response_packings"]
        text += (
            f" 3D (γ = {float(g):g}, {n} packings; the protocol's cones about y average the "
            "shear's xy "
            f"asymmetry away): " + "; ".join(parts) + "."
        )
    return text + calibration_text()


def calibration_text() -> str:
    """The sentence on the 3D one-Lambda test's calibration (``bench_one_lambda_3d.py``
    result files; empty if there are none)."""
    parts = []
    for suffix in ("", "_g0.2000"):
        f = OUT / f"bench_one_lambda_3d{suffix}.json"
        if not f.exists():
            continue
        c = json.loads(f.read_text())
        t = c["tests"]
        rot = t.get(f"{AXIAL.label}/wild")
        if rot is None:
            continue
        o = rot["one_lambda"]
        s = (
            f"γ = {c['gamma']:g}: rotated-hexagonal Δdeviance {o['real']:.1f}, χ² p = "
            f"{o['real_p_chi2']:.2g}, "
            f"bootstrap p = {o['real_p_bootstrap']:.2g} ({o['replicates']} replicates, their "
            f"{100 * (1 - c['alpha']):.0f} % quantile {o['quantile_1_minus_alpha']:.1f} against "
            "χ²'s "
            f"{o['chi2_quantile_1_minus_alpha']:.1f}, rejecting at α in "
            f"{o['rejected']}/{o['replicates']}"
            + (
                f"; {rot['failed']} more replicates' fits failed and are left out"
                if rot.get("failed")
                else ""
            )
            + ")"
        )
        known = t.get(f"{AXIAL.label}/known")
        if known is not None:
            k = known["one_lambda"]
            s += (
                "; with Gaussian errors of known size the same test rejects in "
                f"{k['rejected']}/{k['replicates']} "
                f"(mean Δ/df {k['mean_over_df']:.2f})"
            )
        iso = {
            kind: t[f"isotropic/{kind}"]["one_lambda"]
            for kind in ("known", "estimated", "wild")
            if f"isotropic/{kind}" in t
        }
        if iso:
            s += "; the isotropic class's one-Λ test (1 dof) has mean Δ/df " + ", ".join(
                f"{v['mean_over_df']:.2f} and rejects in {v['rejected']}/{v['replicates']} ({kind} "
                "errors)"
                for kind, v in iso.items()
            )
        parts.append(s)
    loo = OUT / "bench_one_lambda_3d_loo.json"
    if parts and loo.exists():
        rows = json.loads(loo.read_text())["rows"]
        dd = [r["delta_deviance"] for r in rows]
        parts[0] += (
            f"; leaving out one of the {len(rows)} response packings at a time moves the γ = 0 "
            "statistic "
            f"between {min(dd):.1f} and {max(dd):.1f}"
        )
    if not parts:
        return ""
    return (
        " Calibration of the 3D one-Λ test by a parametric bootstrap under its null "
        "(`bench_one_lambda_3d.py`: "
        "the joint fit as truth, its synthetic fields, its response plus the real per-packing "
        "residuals with "
        "random signs): " + "; ".join(parts) + "."
    )


def plot(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = [float(k) for k in out["power"]]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for P in out["config"]["packings"]:
        r = [out["power"][k][str(P)] for k in out["power"]]
        rate_ = [v["rate"] for v in r]
        lo = [v["rate"] - v["wilson68"][0] for v in r]
        hi = [v["wilson68"][1] - v["rate"] for v in r]
        a1.errorbar(g, rate_, yerr=[lo, hi], marker="o", capsize=3, label=f"P = {P} packings")
    a1.axhline(out["alpha"], color="k", ls=":", lw=1, label=f"alpha = {out['alpha']}")
    a1.set_xlabel("shear strain gamma")
    a1.set_ylabel("detection rate (not isotropic)")
    a1.set_ylim(-0.05, 1.05)
    a1.legend(fontsize=8)
    a1.set_title(f"3D N = {out['config']['n']}: power (Wilson 68 %)")
    p = [max(out["pool"][k]["p_iso_min"], 1e-300) for k in out["pool"]]
    a2.semilogy(g, p, "o-", label="isotropic: smallest p (all packings)")
    a2.semilogy(
        g,
        [out["pool"][k]["p_iso_threshold"] for k in out["pool"]],
        "k:",
        label="Bonferroni threshold",
    )
    a2.set_xlabel("shear strain gamma")
    a2.set_ylabel("p")
    ax = a2.twinx()
    ax.errorbar(
        g,
        [out["pool"][k]["tensors"]["stress_deviatoric_ratio"]["value"] for k in out["pool"]],
        yerr=[out["pool"][k]["tensors"]["stress_deviatoric_ratio"]["err"] for k in out["pool"]],
        color="C3",
        marker="s",
        capsize=3,
        label="|dev sigma| / P",
    )
    ax.set_ylabel("|dev sigma| / P", color="C3")
    a2.legend(fontsize=8, loc="upper left")
    a2.set_title(f"whole pool ({out['pool_used']} packings)")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None):
    global OUT, WORK
    ap = benchmark_parser(__doc__, OUT, WORK, readme=README)
    ap.add_argument(
        "--synthetic",
        type=int,
        metavar="M",
        default=0,
        help="only the false-positive rate on M ensembles of the isotropic theory's 3D fields",
    )
    ap.add_argument(
        "--linearity",
        action="store_true",
        help="only the response's linearity in the force (F x 1, 1/4, -1) on the response packings",
    )
    ap.add_argument(
        "--no-response",
        action="store_true",
        help="skip the response cross-check (selection, power and pool only)",
    )
    ap.add_argument(
        "--monoclinic",
        action="store_true",
        help="the response cross-check in the monoclinic class (axis z) as well (slow)",
    )
    args = ap.parse_args(argv)
    OUT, WORK = args.out, args.work
    stem = OUT / ("bench_selection_shear_3d" + ("_quick" if args.quick else ""))
    if args.readme:
        replace_block(
            args.readme_file,
            "<!-- selection_shear:begin -->",
            "<!-- selection_shear:end -->",
            bullet(readme_text()),
            after="<!-- bench_screening:end -->",
        )
        print(f"{args.readme_file}: selection_shear block")
        return 0
    if args.replot:
        plot(json.loads(stem.with_suffix(".json").read_text()), stem.with_suffix(".png"))
        return 0
    if args.linearity:
        lin = linearity(CONFIG["full"])
        write_result(OUT / "bench_selection_shear_3d_linearity.json", lin, __file__, args)
        return 0
    if args.synthetic:
        syn = synthetic_3d(args.synthetic)
        write_result(OUT / "bench_selection_shear_3d_synthetic.json", syn, __file__, args)
        return 0
    tag = "quick" if args.quick else "full"
    cfg = {**CONFIG["smoke" if args.quick and args.smoke else tag], "monoclinic": args.monoclinic}
    if args.no_response:
        cfg["response_gammas"] = ()
    out = run(cfg, tag)
    write_result(stem.with_suffix(".json"), out, __file__, args)
    plot(json.loads(stem.with_suffix(".json").read_text()), stem.with_suffix(".png"))
    print("wrote", stem.with_suffix(".json"), stem.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
