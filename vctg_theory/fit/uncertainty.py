"""Uncertainties of an :class:`~vctg_theory.fit.engine.Optimum`.

* :func:`covariances` -- the model (Fisher) covariance ``2 H^-1`` of ``-2 log L`` and the
  sandwich ``H^-1 Cov(g) H^-1`` from per-packing score contributions (honest when the
  components are correlated or non-Gaussian);
* :func:`profile_interval` -- the 68 % profile-likelihood interval of one parameter
  (``{x: dev(x) - dev_min <= 1}``, others re-fitted), one-sided when it reaches a bound
  (``nu = 1/2``: the incompressible limit);
* :func:`bootstrap` -- refits on resampled packings (terms without per-packing data are held);
* :func:`derived_isotropic` -- ``(lam, mu, K, nu, lam/mu)`` with delta-method errors;
* :func:`derived_length` -- the screening length ``ell = sqrt(ell2)`` with its error and
  interval (one-sided when the ``ell2`` interval reaches 0).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, cast

import numpy as np
from scipy.optimize import brentq

from .engine import FitError, Optimum, minimize, refit
from .spec import ELL2, NU_MAX, NU_MIN, iso_from_K_nu

if TYPE_CHECKING:
    from .terms import CorrelationTerm

__all__ = ["covariances", "profile_interval", "bootstrap", "derived_isotropic", "derived_length"]


def covariances(opt: Optimum):
    """``(fisher [k, k] or None, sandwich [k, k] or None, names)`` over the free parameters.

    Fisher: ``2 H^-1`` with ``H`` the summed Gauss-Newton Hessians of the terms' deviances
    (for the Whittle likelihood this is the exact Fisher information; lmfit's ``J^T J`` of
    eigenvalue residuals omits the off-diagonal terms in 3D).  Sandwich: needs every term's
    gradient covariance (per-packing samples)."""
    names = opt.free_names
    if not names:
        return None, None, names
    H = np.zeros((len(names), len(names)))
    Cg = np.zeros_like(H)
    have_cg = True
    for t in opt.terms:
        Ht, Ct = t.information(opt.spec, opt.params, names)
        H += Ht
        if Ct is None:
            have_cg = False
        else:
            Cg += Ct
    try:
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return None, None, names
    if not np.all(np.isfinite(Hi)):
        return None, None, names
    fisher = 2 * Hi
    sandwich = Hi @ Cg @ Hi if have_cg else None
    return fisher, sandwich, names


def profile_interval(
    opt: Optimum,
    name: str,
    scale: float | None,
    level: float = 1.0,
    n_grid: int = 25,
    lower=NU_MIN,
    upper=NU_MAX,
) -> dict:
    """68 % profile-likelihood interval of ``name``: ``{x: dev(x) - dev_min <= level}`` with
    the other free parameters re-fitted at each ``x``; ``scale`` is the step scale (a standard
    error).  Returns ``{"ci68": [lo, hi], "method", "at_bound", "bound"}`` where ``bound`` names
    an end that reached ``lower``/``upper`` (a one-sided interval)."""
    obj, spec = opt.objective, opt.spec
    x0, dev0 = opt.params[name], opt.deviance
    s = scale if (scale is not None and np.isfinite(scale) and scale > 0) else 0.05
    others = [nm for nm in opt.free_names if nm != name]
    held = {name} | {nm for nm in spec.fit_names if not opt.vary[nm]}

    def dev_at(x):
        init = dict(opt.params)
        init[name] = x
        if not others:
            return obj.deviance(init)
        r = refit(obj, init, held, opt.scale_covar, opt.tolerances)
        return obj.deviance(r.params.valuesdict())

    def edge(direction):
        bound = upper if direction > 0 else lower
        f = lambda x: dev_at(x) - dev0 - level
        a, step = x0, 1.3 * s
        for _ in range(n_grid):
            x = float(np.clip(x0 + direction * step, lower, upper))
            fx = f(x)
            if fx > 0:
                break
            a = x
            if x == bound:
                return bound, True
            step *= 2
        else:
            return bound, True
        if not np.isfinite(fx):  # infeasible beyond: the feasible edge bounds the interval
            return x, False
        return float(brentq(f, a, x, xtol=0.01 * s, rtol=1e-6, maxiter=30)), False

    lo, lo_b = edge(-1)
    hi, hi_b = edge(+1)
    bound = "upper" if hi_b else ("lower" if lo_b else None)
    return {
        "ci68": [lo, hi],
        "method": "profile likelihood",
        "at_bound": bool(hi_b or lo_b),
        "bound": bound,
    }


def bootstrap(opt: Optimum, n_boot: int, seed) -> dict:
    """Refit ``n_boot`` resamples of the packings from the optimum; std and 16/84 percentiles
    of every free parameter.  A failed replicate is counted (``n_failed``), never hidden."""
    if isinstance(n_boot, bool) or int(n_boot) != n_boot or n_boot < 1:
        raise ValueError(f"n_boot must be a positive integer, got {n_boot!r}")
    # a term named "correlation" is a CorrelationTerm
    corr = [cast("CorrelationTerm", t) for t in opt.terms if t.name == "correlation"]
    if not corr or corr[0].data.samples is None:
        raise ValueError("bootstrap needs per-packing samples (CorrelationData.samples)")
    rng = np.random.default_rng(seed)
    P = corr[0].data.samples.shape[0]
    names = opt.free_names
    vals: list = []
    failures: dict[str, int] = {}
    t = time.perf_counter()
    starts = [dict(opt.params)]
    if opt.spec.screened and opt.vary[ELL2] and opt.params[ELL2] <= 0:
        # a start on the bound ell2 = 0 cannot leave it (zero slope of lmfit's bound transform)
        q_max = float(np.linalg.norm(corr[0].data.q, axis=1).max())
        starts.append({**opt.params, ELL2: 0.1 / q_max**2})
    for _ in range(int(n_boot)):
        idx = rng.integers(0, P, P)
        try:
            r = minimize(
                opt.spec,
                [tm.resample(idx) for tm in opt.terms],
                starts,
                opt.fixed,
                opt.scale_covar,
                opt.tolerances,
            )
            vals.append([r.params[nm] for nm in names])
        except (FitError, ValueError, np.linalg.LinAlgError) as exc:
            key = f"{type(exc).__name__}: {exc}"
            failures[key] = failures.get(key, 0) + 1
    v = np.array(vals).reshape(len(vals), len(names))
    ok = v.shape[0] >= 2
    return {
        "n": int(v.shape[0]),
        "n_failed": int(sum(failures.values())),
        "failures": failures,
        "seed": seed if isinstance(seed, (int, type(None))) else None,
        "stderr": {nm: (float(v[:, i].std(ddof=1)) if ok else None) for i, nm in enumerate(names)},
        "ci68": {
            nm: (
                [float(np.percentile(v[:, i], 16)), float(np.percentile(v[:, i], 84))]
                if ok
                else None
            )
            for i, nm in enumerate(names)
        },
        "time_s": time.perf_counter() - t,
    }


def derived_isotropic(
    params: dict, dim: int, cov, names, nu_identified: bool, nu_interval=None
) -> dict:
    """``K, nu, lam, mu, lam_over_mu`` of an isotropic fit with delta-method errors from
    ``cov`` over ``names``; ``nu_interval``: a profile interval dict of ``nu`` (its end at
    1/2 makes ``lam``, ``lam/mu`` one-sided).  ``K`` held (not in ``names``: a response-only
    fit) -> ``K``, ``lam``, ``mu`` not identified, without errors."""
    K, nu = params["K"], params["nu"]
    K_free = "K" in names
    lam, mu = iso_from_K_nu(K, nu, dim)
    out = {
        "K": {"value": K},
        "nu": {"value": nu},
        "lam": {"value": float(lam)},
        "mu": {"value": float(mu)},
        "lam_over_mu": {"value": float(lam / mu)},
    }
    if cov is not None:
        c = np.zeros((2, 2))
        for i, a in enumerate(("K", "nu")):
            for j, b in enumerate(("K", "nu")):
                if a in names and b in names:
                    c[i, j] = cov[names.index(a), names.index(b)]
        h = 1e-7

        def f(K_, nu_):
            l, m_ = iso_from_K_nu(K_, nu_, dim)
            return np.array([l, m_, l / m_])

        J = np.stack(
            [
                (f(K * (1 + h), nu) - f(K * (1 - h), nu)) / (2 * h * K),
                (f(K, nu + h) - f(K, nu - h)) / (2 * h),
            ],
            1,
        )
        cj = J @ c @ J.T
        out["K"]["stderr"] = float(math.sqrt(max(c[0, 0], 0))) if K_free else None
        out["nu"]["stderr"] = float(math.sqrt(max(c[1, 1], 0))) if nu_identified else None
        for i, k in enumerate(("lam", "mu", "lam_over_mu")):
            ok = nu_identified and (K_free or k == "lam_over_mu")
            out[k]["stderr"] = float(math.sqrt(max(cj[i, i], 0))) if ok else None
    for k in ("nu", "lam_over_mu"):
        out[k]["identified"] = bool(nu_identified)
    for k in ("lam", "mu"):
        out[k]["identified"] = bool(nu_identified and K_free)
    out["K"]["identified"] = K_free
    if nu_interval is not None and nu_identified:
        a, b = nu_interval["ci68"]
        out["nu"]["ci68"] = [a, b]
        ends = [iso_from_K_nu(K, x, dim) for x in (a, b)]
        out["lam_over_mu"]["ci68"] = [
            float(e[0] / e[1]) if x < NU_MAX else None for e, x in zip(ends, (a, b))
        ]
        if nu_interval["bound"] == "upper":
            for k in ("lam", "lam_over_mu"):
                out[k]["stderr"] = None
                out[k]["note"] = "nu at the bound 1/2: lam/mu unbounded above; lower bound only"
    return out


def derived_length(ell2: float, stderr, interval=None) -> dict:
    """The screening length ``ell = sqrt(ell2)`` (units L) from the fit coordinate ``ell2``.

    ``stderr`` of ``ell2`` (or None) -> delta-method ``stderr = stderr_ell2 / (2 ell)`` where
    ``ell > stderr_ell2 / ell`` (else None: near 0 the map is not linear, use the interval);
    ``interval`` a 68 % interval dict of ``ell2`` (covariance or profile) -> ``ci68 =
    [sqrt(max(lo, 0)), sqrt(hi)]``, ``at_bound`` when it reaches ``ell2 = 0`` (the data give an
    upper bound only)."""
    ell = math.sqrt(max(float(ell2), 0.0))
    out = {"value": ell, "units": "L", "stderr": None, "ci68": None, "at_bound": False}
    if stderr is not None and np.isfinite(stderr) and ell > 0 and ell * ell > stderr:
        out["stderr"] = float(stderr / (2 * ell))
    if interval is not None and interval.get("ci68") is not None:
        lo, hi = interval["ci68"]
        out["ci68"] = [math.sqrt(max(lo, 0.0)), math.sqrt(max(hi, 0.0))]
        out["at_bound"] = bool(lo <= 0 or interval.get("bound") == "lower")
        out["ci68_method"] = interval.get("method")
    return out
