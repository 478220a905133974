"""Symmetry-class selection where it matters: unsheared vs quasi-statically sheared 2D
packings (issue 10, part 3).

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

import argparse
import hashlib
import json
import math
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy import optimize, stats

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from bench_selection_shear_plot import plot  # noqa: E402
from benchcommon import jackknife_se  # noqa: E402

from vctg_sim.ensemble.jammed_ensemble import make_ensemble  # noqa: E402
from vctg_sim.mechanics.fabric import anisotropy, cell_stress, fabric_tensor, principal_angle  # noqa: E402
from vctg_sim.mechanics.quasistatic import simple_shear  # noqa: E402
from vctg_sim.observables.point_force_response import PointForceResponse, mirror_signs  # noqa: E402
from vctg_sim.observables.stress_correlation import StressCorrelation  # noqa: E402
from vctg_sim.packing.jammed import Packing  # noqa: E402
from vctg_sim.storage.npzfile import write_npz  # noqa: E402
from vctg_theory.defaults import POINT_FORCE, SIGNIFICANCE, default_q_max  # noqa: E402
from vctg_theory.fileio import atomic_write_text, write_json  # noqa: E402
from vctg_theory.fit import (
    ClassSpec,
    CorrelationData,
    ResponseData,
    ResponseTerm,  # noqa: E402
    fit_correlations,
    fit_joint,
    fit_response,
    select_class,
    synthetic_correlation_data,
)
from vctg_theory.fit.anisotropy import (
    ANGLE_STARTS,
    fit_rotated,
    gauge_shift,
    harmonics_with_errors,
    wrap_axis,
)  # noqa: E402
from vctg_theory.fit.spec import NU_MAX, iso_from_K_nu  # noqa: E402
from vctg_theory.moduli import NESTED_CLASSES, moduli  # noqa: E402
from vctg_theory.pointforce import PointForceModel  # noqa: E402
from vctg_theory.stats import mean_sem  # noqa: E402
from vctg_theory.warnlog import WarningLog  # noqa: E402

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
def wilson(k: int, m: int, z: float = 1.0):
    """Wilson score interval (68 % for z = 1) of a binomial rate k / m."""
    if m == 0:
        return [float("nan"), float("nan")]
    r = k / m
    den = 1 + z * z / m
    c = (r + z * z / (2 * m)) / den
    h = z * math.sqrt(r * (1 - r) / m + z * z / (4 * m * m)) / den
    return [c - h, c + h]


def rate(chosen: list) -> dict:
    k, m = sum(c != "isotropic" for c in chosen), len(chosen)
    r = k / m if m else float("nan")
    return {
        "detected": k,
        "ensembles": m,
        "rate": r,
        "binomial_err": math.sqrt(r * (1 - r) / m) if m else float("nan"),
        "wilson68": wilson(k, m),
        "chosen": {c: chosen.count(c) for c in sorted(set(chosen))},
    }


def cached(path: Path, fn):
    """JSON cache: the stored result, or ``fn()`` written atomically."""
    if path.exists():
        return json.loads(path.read_text())
    out = json.loads(json.dumps(fn(), default=_jsonable))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, out)
    return out


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    raise TypeError(type(x))


#: changes of the fit layer that change cached fits (not the packings): part of every fit key
FIT_LAYER = "transverse projection: tensor metric"


def key(*parts) -> str:
    return hashlib.sha1(
        json.dumps((FIT_LAYER,) + parts, sort_keys=True, default=str).encode()
    ).hexdigest()[:12]


#: the selection rule (select_class's multiplicity): part of the key of every selection record
SELECTION_RULE = "multiplicity: bonferroni"


def skey(*parts) -> str:
    return key(SELECTION_RULE, *parts)


# ----------------------------------------------------------------------------- packings
def state_dir(work: Path, gamma: float) -> Path:
    return work / "sheared" / f"g{gamma:.4f}"


def make_states(cfg, work: Path, log: WarningLog) -> dict:
    """Jam ``pool + extra`` packings (``cfg['dim']``, default 2); shear the first ``pool``
    jammed ones, keeping the state at every strain of ``gammas``; returns timings and counts."""
    t = time.perf_counter()
    er = make_ensemble(
        cfg.get("dim", 2),
        cfg["n"],
        phi=cfg["phi"],
        n_packings=cfg["pool"] + cfg["extra"] + 4,
        base_seed=0,
        out_dir=work / "ensemble",
        workers=1,
        progress=False,
    )
    t_jam = time.perf_counter() - t
    jammed = [p for p in er.paths if Packing.load(p).jammed]
    pool, extra = jammed[: cfg["pool"]], jammed[cfg["pool"] : cfg["pool"] + cfg["extra"]]
    gmax, dg = max(cfg["gammas"]), cfg["d_gamma"]
    steps = {g: int(round(g / dg)) for g in cfg["gammas"]}
    t = time.perf_counter()
    n_sheared, unconverged = 0, 0
    for k, path in enumerate(pool):
        outs = [state_dir(work, g) / f"packing_{k:05d}.npz" for g in cfg["gammas"]]
        curve = work / "sheared" / f"curve_{k:05d}.npz"
        if all(o.exists() for o in outs) and curve.exists():
            continue
        with log:
            c = simple_shear(Packing.load(path), gmax, dg, keep_packings=True)
        for g, o in zip(cfg["gammas"], outs):
            o.parent.mkdir(parents=True, exist_ok=True)
            c.packings[steps[g]].save(o)
        write_npz(
            curve,
            {
                "strain": c.strain,
                "stress_ratio": c.stress_ratio,
                "energy": c.energy,
                "converged": c.converged,
            },
        )
        n_sheared += 1
        unconverged += int(not c.converged.all())
    return {
        "jam_s": t_jam,
        "jammed_now": len(er.computed),
        "shear_s": time.perf_counter() - t,
        "sheared_now": n_sheared,
        "sheared_unconverged": unconverged,
        "pool": len(pool),
        "extra": len(extra),
        "extra_paths": [str(p) for p in extra],
    }


def fields_of(packings, q_max):
    """``(q [nq, d], fields [P, nq, d(d+1)/2])`` of packings sharing one periodic geometry."""
    sc = StressCorrelation(q_max, packings[0].dim, box=packings[0].space)
    return sc.q, np.array([sc.field(p) for p in packings])


def tensors(packings) -> dict:
    """Mean cell stress and fabric over the packings: principal angles, ``|dev sigma|/P``
    and fabric anisotropy, with jackknife errors over packings."""
    S = np.array([cell_stress(p) for p in packings])
    R = np.array([fabric_tensor(p) for p in packings])
    P = len(packings)
    out = {}
    for name, T, fn in (
        ("stress_angle", S, principal_angle),
        ("fabric_angle", R, principal_angle),
        ("stress_deviatoric_ratio", S, anisotropy),
        ("fabric_anisotropy", R, anisotropy),
    ):
        full = float(fn(T.mean(0)))
        loo = np.array([fn(np.delete(T, j, 0).mean(0)) for j in range(P)], float)
        if "angle" in name:
            loo = full + (loo - full + np.pi / 2) % np.pi - np.pi / 2
        out[name] = {"value": full, "err": jackknife_se(loo)}
    m, e = mean_sem(np.array([anisotropy(r) for r in R]))
    out["fabric_anisotropy_per_packing"] = {"value": float(m), "err": float(e)}
    m, e = mean_sem(np.array([-s[0, 1] / (np.trace(s) / 2) for s in S]))
    out["stress_ratio"] = {"value": float(m), "err": float(e)}
    return out


# ----------------------------------------------------------------------------- fits
def select_record(data: CorrelationData, q_max, classes=CLASSES, rotated=ROTATED) -> dict:
    sel = select_class(
        data, classes=list(classes), q_max=q_max, rotated=rotated, alpha=SIGNIFICANCE
    )
    p_iso = min((t["p_value"] for t in sel.lrt if t["small"] == "isotropic"), default=float("nan"))
    p_rect = next(
        (
            t["p_value"]
            for t in sel.lrt
            if t["small"] == "isotropic" and t["large"] == "rectangular_rotated"
        ),
        None,
    )
    thr = next(r["p_threshold"] for r in sel.table if r["class"] == "isotropic")
    return {
        "chosen": sel.chosen,
        "chosen_by": dict(sel.chosen_by),
        "p_iso_min": p_iso,
        "p_iso_vs_rect_rot": p_rect,
        "p_iso_threshold": thr,
        "multiplicity": sel.multiplicity,
        "lrt": sel.lrt,
        "time_s": sel.timing["fits"],
    }


def disjoint(n: int, size: int) -> list:
    return [list(range(i, i + size)) for i in range(0, n - size + 1, size)]


def aniso_fit(data: CorrelationData, q_max) -> dict:
    f = fit_rotated(data, q_max=q_max)
    h = harmonics_with_errors(f)
    h.update(params=dict(f.params), deviance=f.deviance, success=bool(f.success))
    return h


# ----------------------------------------------------------------------------- response
def nominal_centres(cell, k: int) -> np.ndarray:
    """``k`` lab points ``h (1/2 + j/m)`` (grid in reduced coordinates, ``m^d >= k``)."""
    d = cell.h.shape[0]
    m = math.ceil(k ** (1.0 / d) - 1e-9)
    g = np.stack(np.meshgrid(*[np.arange(m)] * d, indexing="ij"), -1).reshape(-1, d)[:k]
    return np.mod(0.5 + g / m, 1.0) @ cell.h.T


def response_of(path: Path, centres: int) -> dict:
    """Per unit force, mean over ``centres`` centres: ``ang [n_theta, n]``, records."""
    p = Packing.load(path)
    F = POINT_FORCE["force"] * float(np.linalg.norm(p.contact_forces, axis=1).mean())
    angs, recs = [], []
    with WarningLog() as log:
        for c in nominal_centres(p.space, centres):
            r = PointForceResponse(F=F, centre=c, max_centres=1).compute(p)
            recs.extend(r.records)
            if r.n_packings:
                angs.append(r.angular()[1] / F)
    return {
        "ang": np.mean(angs, 0) if angs else None,
        "n_ok": len(angs),
        "unconverged": sum(not x["converged"] for x in recs),
        "contacts_broken": int(sum(x["contacts_broken"] for x in recs)),
        "warnings": log.lines,
    }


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
    grid = [{"theta0": float(v)} for v in ANGLE_STARTS]
    t0 = time.perf_counter()
    log = WarningLog()
    with log:
        rc = fit_rotated(corr, q_max=q_max)
        prof = profiled_gauge_chi2(resp, dict(rc.params))
        rri = fit_response(resp, "isotropic", n_max=N_MAX)
        # rotated fits: from the correlation optimum (its gauge profiled on the response) at
        # every axis start, and from the default start; the best deviance wins
        rr = min(
            (
                fit_response(resp, ANISO, init=dict(prof["params"]), starts=[{}], n_max=N_MAX),
                fit_response(resp, ANISO, n_max=N_MAX),
            ),
            key=lambda f: f.deviance,
        )
        rj = min(
            (
                fit_joint(
                    corr,
                    resp,
                    ANISO,
                    q_max=q_max,
                    init=dict(prof["params"]),
                    starts=[{}],
                    n_max=N_MAX,
                ),
                fit_joint(
                    corr, resp, ANISO, q_max=q_max, init=dict(rr.params), starts=[{}], n_max=N_MAX
                ),
                fit_joint(
                    corr,
                    resp,
                    ANISO,
                    q_max=q_max,
                    init=dict(rc.params),
                    starts=grid[::2],
                    n_max=N_MAX,
                ),
            ),
            key=lambda f: f.deviance,
        )
        # the separate fits must not end above what the joint optimum offers them
        rr = min(
            (rr, fit_response(resp, ANISO, init=dict(rj.params), starts=[{}], n_max=N_MAX)),
            key=lambda f: f.deviance,
        )
        rc = min(
            (rc, fit_correlations(corr, ANISO, q_max=q_max, init=dict(rj.params), starts=[{}])),
            key=lambda f: f.deviance,
        )
        hc, hr, hj = harmonics_with_errors(rc), harmonics_with_errors(rr), harmonics_with_errors(rj)
    out = {
        "n_response_packings": int(per_packing.shape[0]),
        "fit_warnings": log.lines,
        "fit_time_s": time.perf_counter() - t0,
        "response_n_max": N_MAX,
    }
    dev_c, dev_r, dev_j = rc.deviance, rr.deviance, rj.deviance
    df = rc.nfree + rr.nfree - rj.nfree
    dd = dev_j - dev_c - dev_r
    out["consistency_lrt"] = {
        "delta_deviance": dd,
        "df": int(df),
        "p_value": float(stats.chi2.sf(max(dd, 0), df)),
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
    """Make or reuse the packings of ``cfg`` (``cfg['dim']``, default 2) and measure their
    fields: a namespace with ``work, fits_dir, q_max, log, t0, states {gamma: [Packing]}``
    (the pool's packings jammed at every strain; ``ok``: which of the pool are), ``fields
    {gamma: (q, F)}``, ``qx`` (the lattice), ``unsheared [P, nq, n]`` (the pool at gamma = 0
    and the extra packings) and the result dict ``out`` begun."""
    dim = cfg.get("dim", 2)
    work = WORK / f"selection_shear-{dim}d-n{cfg['n']}-phi{cfg['phi']:.4f}-dg{cfg['d_gamma']:.4f}"
    q_max = default_q_max(cfg["n"], dim)
    log = WarningLog()
    t0 = time.perf_counter()
    info = make_states(cfg, work, log)
    print(
        f"[{tag}] packings: {info['pool']} sheared + {info['extra']} unsheared "
        f"(jam {info['jam_s']:.0f} s, shear {info['shear_s']:.0f} s)",
        flush=True,
    )
    states = {
        g: [Packing.load(p) for p in sorted(state_dir(work, g).glob("packing_*.npz"))][
            : info["pool"]
        ]
        for g in cfg["gammas"]
    }
    ok = [all(states[g][k].jammed for g in cfg["gammas"]) for k in range(info["pool"])]
    states = {g: [p for p, o in zip(v, ok) if o] for g, v in states.items()}
    extra = [Packing.load(p) for p in info.pop("extra_paths")]
    out = {
        "tag": tag,
        "config": cfg,
        "q_max": q_max,
        "alpha": SIGNIFICANCE,
        "classes": classes,
        "rotated": rotated,
        "packings_info": info,
        "pool_used": int(sum(ok)),
    }
    fields = {g: fields_of(v, q_max) for g, v in states.items()}
    qx, fx = fields_of(extra, q_max)
    if not np.allclose(qx, fields[0.0][0], rtol=0, atol=1e-12):
        raise RuntimeError("the unsheared cube's q lattice differs from the h = I cell's")
    unsheared = np.concatenate([fields[0.0][1], fx])
    out["n_unsheared"] = int(unsheared.shape[0])
    out["n_q_half"] = int(CorrelationData.from_fields(qx, fx[:2]).select(q_max).q.shape[0])
    return SimpleNamespace(
        work=work,
        fits_dir=work / "fits",
        q_max=q_max,
        log=log,
        t0=t0,
        states=states,
        ok=ok,
        fields=fields,
        qx=qx,
        unsheared=unsheared,
        out=out,
    )


def run(cfg, tag: str) -> dict:
    st = prepare(cfg, tag, CLASSES, ROTATED)
    work, fits_dir, q_max, log, t0, states = (
        st.work,
        st.fits_dir,
        st.q_max,
        st.log,
        st.t0,
        st.states,
    )
    fields, qx, unsheared, out, ok = st.fields, st.qx, st.unsheared, st.out, st.ok
    info = out["packings_info"]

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
        f"{fp['synthetic']['rate']:.3f} +- {fp['synthetic']['binomial_err']:.3f} {fp['synthetic']['chosen']}",
        flush=True,
    )
    real = [fp[f"real_P{P}"] for P in cfg["packings"]]
    k_all, m_all = sum(v["detected"] for v in real), sum(v["ensembles"] for v in real)
    fp_all = {
        "detected": k_all,
        "ensembles": m_all,
        "rate": k_all / m_all,
        "binomial_err": math.sqrt(k_all / m_all * (1 - k_all / m_all) / m_all),
        "wilson68": wilson(k_all, m_all),
        "p_at_least_this_many_if_rate_alpha": float(stats.binom.sf(k_all - 1, m_all, SIGNIFICANCE)),
    }
    for k, v in fp.items():
        v["p_at_least_this_many_if_rate_alpha"] = float(
            stats.binom.sf(v["detected"] - 1, v["ensembles"], SIGNIFICANCE)
        )
    for k, v in fp.items():
        pv = np.array(v["p_iso_vs_rect_rot"])
        v["p_iso_vs_rect_rot_below_alpha"] = float(np.mean(pv < SIGNIFICANCE))
        v["p_iso_vs_rect_rot_ks_uniform_p"] = (
            float(stats.kstest(pv, "uniform").pvalue) if pv.size > 2 else None
        )
    out["false_positive"] = fp
    out["false_positive_real_all_P"] = fp_all
    print(
        f"  FP real, all P: {k_all}/{m_all} = {fp_all['rate']:.3f} +- {fp_all['binomial_err']:.3f}; "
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
                    lambda c=chunk: select_record(CorrelationData.from_fields(q, F[c]), q_max),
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
            lambda: aniso_fit(CorrelationData.from_fields(q, F), q_max),
        )
        Pc = cfg["chunk_packings"]
        chunks = [
            cached(
                fits_dir / f"aniso2_g{gk}_P{Pc}_{i}_{key(q_max, c)}.json",
                lambda c=c: aniso_fit(CorrelationData.from_fields(q, F[c]), q_max),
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
            lambda: select_record(CorrelationData.from_fields(q, F), q_max),
        )
        aniso[gk]["selected_all_packings"] = full_sel["chosen"]
        scene_sel = cached(
            fits_dir / f"select_scene_classes_g{gk}_{skey(q_max, F.shape[0])}.json",
            lambda: select_record(CorrelationData.from_fields(q, F), q_max, SCENE_CLASSES, ()),
        )
        aniso[gk]["selected_all_packings_scene_default_classes"] = scene_sel["chosen"]
        aniso[gk]["p_iso_min_all_packings"] = full_sel["p_iso_min"]
        tens[gk] = tensors(states[g])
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
            + f"; all {F.shape[0]}: {full_sel['chosen']} (scene classes: {scene_sel['chosen']}); a2 = {a['a2']:.3f} +- {a['a2_err'] or float('nan'):.3f}, "
            f"theta_stiff = {a['theta_stiff']:.3f} +- {a['theta_stiff_err'] or float('nan'):.3f}; stress angle "
            f"{tens[gk]['stress_angle']['value']:.3f} +- {tens[gk]['stress_angle']['err']:.3f}, fabric aniso "
            f"{tens[gk]['fabric_anisotropy']['value']:.4f}",
            flush=True,
        )
    out.update(power=power, anisotropy=aniso, tensors=tens, power_time_s=time.perf_counter() - t)

    # c. response cross-check at the largest strain and at gamma = 0
    t = time.perf_counter()
    out["response"] = {}
    for g in cfg["response_gammas"]:
        gk = f"{g:.4f}"
        paths = sorted(state_dir(work, g).glob("packing_*.npz"))[: info["pool"]]
        paths = [p for p, o in zip(paths, ok) if o][: cfg["response_packings"]]
        rdir = work / "response" / f"g{gk}-c{cfg['centres']}"
        rdir.mkdir(parents=True, exist_ok=True)
        res = []
        for pth in paths:
            f = rdir / (pth.stem + ".npz")
            if not f.exists():
                r = response_of(pth, cfg["centres"])
                if r["ang"] is None:
                    continue
                write_npz(
                    f,
                    {
                        "ang": r["ang"],
                        "n_ok": r["n_ok"],
                        "unconverged": r["unconverged"],
                        "contacts_broken": r["contacts_broken"],
                    },
                )
            with np.load(f) as z:
                res.append({k: np.array(z[k]) for k in z.files})
        per = np.array([r["ang"] for r in res])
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
            f"  response gamma={g:.3f} ({per.shape[0]} packings): one-Lambda LRT dd = {lrt['delta_deviance']:.2f} "
            f"on {lrt['df']} df, p = {lrt['p_value']:.3g}; a2 corr {cc['harmonics']['corr']['a2']:.3f} vs resp "
            f"{cc['harmonics']['resp']['a2']:.3f} ({cc['difference']['a2']['sigma']}); chi2 resp: free "
            f"{rc2['free_rect_rot']['chi2']:.1f}, corr-Lambda {rc2['corr_lambda_gauge_profiled']['chi2']:.1f}, iso "
            f"{rc2['isotropic']['chi2']:.1f} on {rc2['n_data']}; asym chi2 vs 0 {cc['asymmetry']['chi2_vs_zero']:.1f}, "
            f"vs corr pred {cc['asymmetry']['chi2_vs_corr_prediction']:.1f}, vs iso+cell images "
            f"{cc['asymmetry']['chi2_vs_images_isotropic']:.1f}, vs corr+cell images {cc['asymmetry']['chi2_vs_images_corr']:.1f} "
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
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--n1024", action="store_true", help="the N = 1024 ensembles (more q per packing)"
    )
    ap.add_argument("--replot", action="store_true")
    a = ap.parse_args(argv)
    name = "quick" if a.quick else "n1024" if a.n1024 else "full"
    stem = OUT / ("bench_selection_shear" + ("" if name == "full" else f"_{name}"))
    if a.replot:
        plot(json.loads(stem.with_suffix(".json").read_text()), stem.with_suffix(".png"))
        return
    out = run(CONFIG[name], name)
    OUT.mkdir(exist_ok=True)
    atomic_write_text(stem.with_suffix(".json"), json.dumps(out, indent=1, default=_jsonable))
    plot(out, stem.with_suffix(".png"))
    print(f"wrote {stem}.json/.png in {out['wall_s_total']:.0f} s")


if __name__ == "__main__":
    main()
