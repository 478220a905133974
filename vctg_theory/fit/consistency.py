"""Does one ``Lambda`` describe both the stress correlations and the point-force response of
the same packings?  The likelihood-ratio test ``dev_joint - dev_corr - dev_resp`` and its
calibration by a parametric bootstrap.

Why a bootstrap: the chi^2 p-value assumes response errors that are independent between
sectors and components and of known size.  On 3D N = 512 packings (8 packings, 24 cones x
6 components) neither holds: under Gaussian errors of the measured sizes the rotated
hexagonal class's test is calibrated or conservative (mean statistic / df 0.5-0.8), but
with the real per-packing residuals -- which share structure across the whole response -- its
mean statistic / df is 2.8 and it rejects an isotropic truth at alpha = 0.01 in 13 of 32
replicates (``benchmarks/bench_one_lambda_3d.py``).  The bootstrap keeps that structure: a replicate
is the joint fit's correlations (Gaussian fields on the
data's own lattice, :func:`~vctg_theory.fit.synthetic.model_correlation_data`) and its
response plus the measured per-packing residuals with random signs (a Rademacher wild
bootstrap), refitted exactly as the data were.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from scipy import stats

from ..array_types import ArrayLike
from .data import CorrelationData, PointForceProtocol, ResponseData
from .engine import FitError
from .fits import fit_correlations, fit_joint, fit_response
from .spec import ClassSpec, as_spec
from .synthetic import model_correlation_data
from .terms import ResponseTerm

__all__ = ["one_lambda_test", "one_lambda_fits", "one_lambda_record", "wild_response"]


def one_lambda_fits(
    corr: CorrelationData, resp: ResponseData, cls: ClassSpec, q_max=None, n_max=None
) -> dict:
    """The separate and joint fits of ``cls`` and the one-Lambda statistic.

    The correlation fit uses the fit layer's default starts (a rotated class: the general
    class projected over all orientations); the response and joint fits start from it and
    from each other's optimum, and the separate fits are refitted from the joint optimum (a
    separate fit must not end above what the joint optimum offers it)."""
    kw = dict(profile=False)
    rc = fit_correlations(corr, cls, q_max=q_max, **kw)
    rr = fit_response(resp, cls, init=dict(rc.params), starts=[{}], n_max=n_max, **kw)
    ri = fit_response(resp, "isotropic", n_max=n_max, **kw)
    joints = [
        fit_joint(corr, resp, cls, q_max=q_max, init=dict(f.params), starts=[{}], n_max=n_max, **kw)
        for f in (rc, rr)
    ]
    rj = min(joints, key=lambda f: f.deviance)
    rr = min(
        (rr, fit_response(resp, cls, init=dict(rj.params), starts=[{}], n_max=n_max, **kw)),
        key=lambda f: f.deviance,
    )
    rc = min(
        (rc, fit_correlations(corr, cls, q_max=q_max, init=dict(rj.params), starts=[{}], **kw)),
        key=lambda f: f.deviance,
    )
    dd = rj.deviance - rc.deviance - rr.deviance
    df = rc.nfree + rr.nfree - rj.nfree
    return {
        "corr": rc,
        "resp": rr,
        "joint": rj,
        "resp_isotropic": ri,
        "joint_starts": joints,
        "delta_deviance": float(dd),
        "df": int(df),
        "p_chi2": float(stats.chi2.sf(max(dd, 0.0), df)),
    }


def one_lambda_record(f: dict) -> dict:
    """The JSON-ready record of :func:`one_lambda_fits`' result ``f``: ``consistency_lrt``
    (statistic, df, chi^2 p-value, the three deviances and the joint fit's start deviances),
    ``response_iso_vs_class`` (the response alone, isotropic vs the class), the Voigt
    matrices and the fits' parameters (``params_corr``, ``params_resp``, ``params_joint``)."""
    rc, rr, rj, ri = f["corr"], f["resp"], f["joint"], f["resp_isotropic"]
    return {
        "consistency_lrt": {
            "delta_deviance": f["delta_deviance"],
            "df": f["df"],
            "p_value": f["p_chi2"],
            "dev_corr": rc.deviance,
            "dev_resp": rr.deviance,
            "dev_joint": rj.deviance,
            "dev_joint_starts": [j.deviance for j in f["joint_starts"]],
        },
        "response_iso_vs_class": {
            "chi2_iso": ri.deviance,
            "chi2_class": rr.deviance,
            "p_value": float(
                stats.chi2.sf(max(ri.deviance - rr.deviance, 0.0), rr.nfree - ri.nfree)
            ),
        },
        "L_corr": rc.voigt_matrix.tolist(),
        "L_resp": rr.voigt_matrix.tolist(),
        "L_joint": rj.voigt_matrix.tolist(),
        "params_joint": {k: float(v) for k, v in rj.params.items()},
        "params_corr": {k: float(v) for k, v in rc.params.items()},
        "params_resp": {k: float(v) for k, v in rr.params.items()},
    }


def wild_response(
    model: np.ndarray, per_packing: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Per-packing responses ``[P, n_theta, n]``: ``model [n_theta, n]`` plus the measured
    residuals ``per_packing - mean`` with one random sign per packing, times ``sqrt(P / (P -
    1))`` (so the mean's covariance is the measured one over ``P``)."""
    per = np.asarray(per_packing, float)
    P = per.shape[0]
    signs = rng.choice((-1.0, 1.0), size=(P,) + (1,) * (per.ndim - 1))
    return model[None] + math.sqrt(P / (P - 1)) * signs * (per - per.mean(0, keepdims=True))


def one_lambda_test(
    corr: CorrelationData,
    per_packing: ArrayLike,
    protocol: PointForceProtocol,
    cls: str | ClassSpec = "isotropic",
    q_max: float | None = None,
    h: ArrayLike | None = None,
    F: float = 1.0,
    n_boot: int = 0,
    seed: int | None = 0,
    correlated: bool = False,
    n_max: int | None = None,
    progress: Callable[[int, int], object] | None = None,
    sem: ArrayLike | None = None,
) -> dict:
    """One ``Lambda`` of class ``cls`` for the correlations ``corr`` and the per-packing
    point-force responses ``per_packing [P, n_theta, n]`` (each to the total force ``F``,
    the protocol ``protocol``, the cell ``h``; :meth:`ResponseData.from_packings`, with the
    pooled component correlation if ``correlated``).  ``sem [n_theta, n]``: the response's
    standard errors when they are known (a calibration's control), floored as the data's
    would be; default their estimate over the packings.

    Returns the statistic, its chi^2 p-value, the response alone's test isotropic vs
    ``cls``, the fitted Voigt matrices and, with ``n_boot`` > 0, the statistic's bootstrap
    null distribution (``n_boot`` replicates under the joint fit, seeded by ``seed``) and
    the bootstrap p-value ``(1 + #{replicates >= real}) / (1 + B)`` over the ``B`` replicates
    whose fits succeeded (a replicate whose minimiser fails is counted in ``n_failed`` with its
    error, not dropped silently).  ``progress``: an optional callable ``progress(i, n_boot)``
    after each replicate."""
    if not isinstance(corr, CorrelationData):
        raise ValueError(f"corr must be a CorrelationData, got {type(corr).__name__}")
    spec = as_spec(cls, corr.dim)
    if isinstance(n_boot, bool) or int(n_boot) != n_boot or n_boot < 0:
        raise ValueError(f"n_boot must be a non-negative integer, got {n_boot!r}")
    per = np.asarray(per_packing, float)
    t0 = time.perf_counter()
    resp = ResponseData.from_packings(per, F, protocol, h=h, correlated=correlated)
    if sem is not None:
        resp = ResponseData(
            resp.theta,
            resp.value,
            np.asarray(sem, float),
            resp.F,
            protocol,
            resp.n_packings,
            resp.h,
            resp.component_corr,
        ).floored()
    if resp.dim != corr.dim:
        raise ValueError(f"per_packing is {resp.dim}D but corr is {corr.dim}D")
    f = one_lambda_fits(corr, resp, spec, q_max, n_max)
    out = {
        "class": spec.label,
        "n_response_packings": int(per.shape[0]),
        "n_data": int(resp.value.size),
        "response_errors": "within-sector correlation pooled" if correlated else "independent",
        "component_corr": None if resp.component_corr is None else resp.component_corr.tolist(),
        **one_lambda_record(f),
    }
    if n_boot:
        truth = dict(f["joint"].params)
        model = ResponseTerm(resp, n_max).model(spec, truth)
        dd = out["consistency_lrt"]["delta_deviance"]
        q = corr.select(q_max).q
        ss = np.random.SeedSequence(seed)
        null, failures = [], []
        for i, child in enumerate(ss.spawn(int(n_boot))):
            c_seed, r_seed = child.spawn(2)
            c_star = model_correlation_data(
                spec,
                truth,
                q,
                corr.n_packings,
                np.random.default_rng(c_seed),
                box=corr.box,
                keep_samples=False,
            )
            r_star = ResponseData.from_packings(
                wild_response(model, per, np.random.default_rng(r_seed)),
                F,
                protocol,
                h=h,
                correlated=correlated,
            )
            try:
                null.append(one_lambda_fits(c_star, r_star, spec, q_max, n_max)["delta_deviance"])
            except FitError as e:  # counted and said; the p-value is over the others
                failures.append({"replicate": i, "error": str(e)})
            if progress is not None:
                progress(i + 1, int(n_boot))
        null = np.array(null)
        if null.size == 0:
            raise FitError(
                f"every one of the {n_boot} bootstrap replicates failed: {failures[0]['error']}"
            )
        out["bootstrap"] = {
            "n_boot": int(n_boot),
            "seed": seed,
            "null": null.tolist(),
            "n_failed": len(failures),
            "failures": failures,
            "p_value": float((1 + np.sum(null >= dd - 1e-9)) / (1 + null.size)),
            "mean_over_df": float(null.mean() / max(out["consistency_lrt"]["df"], 1)),
            "quantile_99": float(np.quantile(null, 0.99)),
        }
    out["time_s"] = time.perf_counter() - t0
    return out
