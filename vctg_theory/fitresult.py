"""Fit results of :mod:`vctg_theory.fit`: :class:`FitResult` and how it is built and completed.

``_run`` (multi-start minimisation, IRLS for WLS, into a :class:`FitResult`), then
``_finish``: sandwich covariance from per-packing scores, profile-likelihood interval for
``nu`` (honest at the bound ``1/2``), derived ``(lam, mu, K, nu)`` with delta-method errors;
``_bootstrap`` over packings; ``summary()`` (JSON dict) and ``report()`` (text).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .fitmodels import NU_MAX, NU_MIN, ClassSpec, iso_from_K_nu
from .fitobjectives import _minimize

__all__ = ["FitResult"]


@dataclass
class FitResult:
    """Result of one fit.  ``params``: best-fit fit coordinates; ``values``: class values
    (``lam, mu`` or ``Lab``); ``stderr``/``covar`` (lmfit), ``stderr_sandwich`` (per-packing
    score covariance: honest when the components are correlated or non-Gaussian),
    ``bootstrap`` (dict, if run), ``intervals`` (68 % intervals per parameter: profile
    likelihood for ``nu``, else ``value +- stderr`` of the preferred method), ``derived``
    (``lam, mu, K, nu`` with propagated errors for isotropic classes), ``deviance``
    (``-2 log L`` up to a constant, or chi^2), ``ndata``, ``nfree``, ``aic``, ``bic``."""
    spec: ClassSpec
    objective: str
    params: dict
    vary: dict
    stderr: dict
    covar: np.ndarray | None
    covar_names: list
    deviance: float
    ndata: int
    nfree: int
    success: bool
    message: str
    n_packings: int
    q_max: float | None
    problem: object = field(repr=False, default=None)
    stderr_sandwich: dict | None = None
    covar_sandwich: np.ndarray | None = None
    bootstrap: dict | None = None
    intervals: dict = field(default_factory=dict)
    derived: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    deviance_parts: dict = field(default_factory=dict)
    bartlett: float = 1.0

    @property
    def deviance_corrected(self):
        """Deviance with the correlation part divided by the Bartlett factor (used by
        model selection; equals ``deviance`` for large ``n_packings``)."""
        parts = self.deviance_parts or {"correlation": self.deviance}
        return sum(v / (self.bartlett if k == "correlation" else 1.0) for k, v in parts.items())

    @property
    def name(self):
        return self.spec.label

    @property
    def values(self):
        return self.spec.values(self.params)

    @property
    def voigt_matrix(self):
        return self.spec.voigt_matrix(self.params)

    @property
    def aic(self):
        return self.deviance + 2 * self.nfree

    @property
    def bic(self):
        return self.deviance + self.nfree * math.log(self.ndata)

    def error(self, name, method="auto"):
        """1-sigma error of a fit parameter: ``'lmfit'``, ``'sandwich'``, ``'bootstrap'`` or
        ``'auto'`` (sandwich if available, else lmfit)."""
        if method == "auto":
            method = "sandwich" if (self.stderr_sandwich and self.n_packings >= 10) else "lmfit"
        src = {"lmfit": self.stderr, "sandwich": self.stderr_sandwich or {},
               "bootstrap": (self.bootstrap or {}).get("stderr", {})}[method]
        return src.get(name)

    def summary(self) -> dict:
        """JSON-serialisable dict of everything reported."""
        def f(x):
            if x is None:
                return None
            x = float(x)
            return x if math.isfinite(x) else None
        par = {}
        for nm, v in self.params.items():
            par[nm] = {"value": f(v), "vary": bool(self.vary[nm]),
                       "stderr_lmfit": f(self.stderr.get(nm)),
                       "stderr_sandwich": f((self.stderr_sandwich or {}).get(nm)),
                       "stderr_bootstrap": f(((self.bootstrap or {}).get("stderr") or {}).get(nm)),
                       "ci68": [f(c) for c in self.intervals[nm]["ci68"]] if nm in self.intervals else None,
                       "ci68_method": self.intervals.get(nm, {}).get("method"),
                       "at_bound": self.intervals.get(nm, {}).get("at_bound", False),
                       "identified": bool(self.vary[nm])}
        out = {"class": self.name, "dim": self.spec.dim, "objective": self.objective,
               "params": par, "class_values": {k: f(v) for k, v in self.values.items()},
               "lambda_inv_voigt": np.asarray(self.voigt_matrix).tolist(),
               "derived": {k: {kk: f(vv) if not isinstance(vv, (list, str, bool)) else vv
                               for kk, vv in d.items()} for k, d in self.derived.items()},
               "deviance": f(self.deviance), "deviance_parts": {k: f(v) for k, v in self.deviance_parts.items()},
               "bartlett": f(self.bartlett), "deviance_corrected": f(self.deviance_corrected), "ndata": int(self.ndata), "nfree": int(self.nfree),
               "aic": f(self.aic), "bic": f(self.bic), "success": bool(self.success),
               "message": str(self.message), "n_packings": int(self.n_packings),
               "q_max": f(self.q_max), "notes": list(self.notes),
               "timing_s": {k: f(v) for k, v in self.timing.items()}}
        if getattr(self, "derived_offsets", None) is not None:
            out["response_offsets"] = [f(x) for x in self.derived_offsets]
        if self.bootstrap:
            out["bootstrap"] = {"n": self.bootstrap["n"], "n_failed": self.bootstrap["n_failed"],
                                "ci68": {k: [f(a), f(b)] for k, (a, b) in self.bootstrap["ci68"].items()}}
        json.dumps(out)
        return out

    def report(self) -> str:
        s = self.summary()
        lines = [f"Fit: class {s['class']} ({s['dim']}D), objective {s['objective']}, "
                 f"{s['n_packings']} packings, q_max = {s['q_max']}",
                 f"  deviance {s['deviance']:.4g} on {s['ndata']} data, {s['nfree']} free "
                 f"(AIC {s['aic']:.4g}, BIC {s['bic']:.4g}); {'converged' if s['success'] else 'NOT CONVERGED'}"]
        fmt = lambda x: "—" if x is None else f"{x:.4g}"
        lines.append(f"  {'param':8s} {'value':>11s} {'err(model)':>11s} {'err(sandw)':>11s} "
                     f"{'err(boot)':>11s}  68% interval")
        for nm, p in s["params"].items():
            ci = "" if p["ci68"] is None else f"[{fmt(p['ci68'][0])}, {fmt(p['ci68'][1])}] ({p['ci68_method']})"
            if p["at_bound"]:
                ci += " one-sided: at bound"
            if not p["vary"]:
                ci = "held fixed: not identified by these data"
            lines.append(f"  {nm:8s} {fmt(p['value']):>11s} {fmt(p['stderr_lmfit']):>11s} "
                         f"{fmt(p['stderr_sandwich']):>11s} {fmt(p['stderr_bootstrap']):>11s}  {ci}")
        for nm, d in s["derived"].items():
            lines.append(f"  {nm:8s} {fmt(d.get('value')):>11s} ± {fmt(d.get('stderr'))}"
                         + ("" if d.get("identified", True) else "  (not identified)"))
        for n_ in s["notes"]:
            lines.append(f"  note: {n_}")
        return "\n".join(lines)


def _run(problem, init, fixed, scale_covar, n_packings, q_max, objective, starts=None):
    spec = problem.spec
    t0 = time.perf_counter()
    best = None
    for st in (starts or [{}]):
        ini = dict(init)
        ini.update(st)
        params = spec.parameters(ini, fixed)
        if problem.corr is not None and problem.corr.objective == "wls":
            problem.corr.err = None
            problem.corr.set_weights(problem.corr.model(spec, params.valuesdict())) \
                if problem.corr.weights == "model" else problem.corr.set_weights(None)
        mini, res = _minimize(problem, params, scale_covar)
        if problem.corr is not None and problem.corr.objective == "wls" and problem.corr.weights == "model":
            for _ in range(3):       # IRLS: re-weight with the fitted model, refit
                problem.corr.set_weights(problem.corr.model(spec, res.params.valuesdict()))
                mini, res = _minimize(problem, res.params, scale_covar)
        if best is None or res.chisqr < best[1].chisqr:
            best = (mini, res)
    mini, res = best
    p = res.params.valuesdict()
    vary = {nm: bool(res.params[nm].vary) for nm in spec.fit_names}
    free = [nm for nm in spec.fit_names if vary[nm]]
    stderr = {nm: (res.params[nm].stderr if res.params[nm].stderr is not None else float("nan"))
              for nm in free}
    cov = getattr(res, "covar", None)
    out = FitResult(spec, objective, {k: float(v) for k, v in p.items()}, vary, stderr, cov,
                    list(res.var_names), float(res.chisqr), problem.ndata, len(free),
                    bool(res.success) and cov is not None, str(res.message), n_packings, q_max,
                    problem)
    for nm_, term in (("correlation", problem.corr), ("profile", problem.prof), ("response", problem.resp)):
        if term is not None:
            r_ = term.residual(spec, p)
            out.deviance_parts[nm_] = float(r_ @ r_)
    if problem.corr is not None:
        out.bartlett = float(problem.corr.bartlett)
    if cov is None:
        out.notes.append("lmfit could not estimate the covariance (singular Jacobian or a "
                         "parameter at its bound)")
    out.timing["fit"] = time.perf_counter() - t0
    return out


def _sandwich(res: FitResult):
    """Model (Fisher) covariance and sandwich ``H^-1 Cov(g) H^-1`` from per-packing score
    contributions.  For the Whittle objective the reported ``stderr``/``covar`` are replaced
    by the exact Fisher information ``2 H^-1`` (the Gauss-Newton ``J^T J`` of eigenvalue
    residuals omits the off-diagonal terms in 3D and over-estimates errors)."""
    pr = res.problem
    if pr.corr is None:
        return
    names = [nm for nm in res.spec.fit_names if res.vary[nm]]
    g, H = pr.corr.score_terms(res.spec, res.params, names)
    if H is None:
        return
    Cg = None
    if g is not None and g.shape[0] >= 3:
        Cg = np.cov(g, rowvar=False).reshape(len(names), len(names)) / g.shape[0]
    if pr.resp is not None:
        rt = pr.resp
        steps = [1e-6 * max(abs(res.params[nm]), 1e-3) for nm in names]
        J = []
        for nm, s in zip(names, steps):
            a, b = dict(res.params), dict(res.params)
            a[nm] += s; b[nm] -= s
            J.append((rt.residual(res.spec, a) - rt.residual(res.spec, b)) / (2 * s))
        J = np.stack(J, 1)
        H = H + 2 * J.T @ J
        if Cg is not None:
            Cg = Cg + 4 * J.T @ J            # chi^2 score variance with correct errors
    try:
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return
    if pr.corr.objective == "whittle":
        cov = 2 * Hi
        res.covar, res.covar_names = cov, names
        res.stderr = {nm: float(math.sqrt(max(cov[i, i], 0))) for i, nm in enumerate(names)}
        res.success = bool(res.success or np.all(np.isfinite(cov)))
        res.notes = [n for n in res.notes if not n.startswith("lmfit could not")]
    if Cg is None:
        return
    cov = Hi @ Cg @ Hi
    res.covar_sandwich = cov
    res.stderr_sandwich = {nm: float(math.sqrt(max(cov[i, i], 0))) for i, nm in enumerate(names)}


def _profile_nu(res: FitResult, scale_covar, level=1.0, n_grid=25):
    """68 % profile-likelihood interval of ``nu``: ``{nu: dev(nu) - dev_min <= 1}`` (other
    parameters re-fitted); one-sided when it reaches the bound ``1/2`` (or ``-1``)."""
    pr, spec = res.problem, res.spec
    nu0 = res.params["nu"]
    s = res.error("nu") or res.stderr.get("nu")
    s = s if (s is not None and np.isfinite(s) and s > 0) else 0.05
    dev0 = res.deviance
    others = [nm for nm in spec.fit_names if nm != "nu" and res.vary[nm]]

    def dev_at(nu):
        init = dict(res.params); init["nu"] = nu
        P = spec.parameters(init, fixed={"nu"} | {nm for nm in spec.fit_names if not res.vary[nm]})
        if not others:
            return pr.deviance(P.valuesdict())
        _, r = _minimize(pr, P, scale_covar)
        return float(r.chisqr)

    def edge(direction):
        from scipy.optimize import brentq
        bound = NU_MAX if direction > 0 else NU_MIN
        f = lambda x: dev_at(x) - dev0 - level
        a, step = nu0, 1.3 * s
        for _ in range(n_grid):
            x = float(np.clip(nu0 + direction * step, NU_MIN, NU_MAX))
            fx = f(x)
            if fx > 0:
                break
            a = x
            if x == bound:
                return bound, True
            step *= 2
        else:
            return bound, True
        return float(brentq(f, a, x, xtol=0.01 * s, rtol=1e-6, maxiter=30)), False

    lo, lo_b = edge(-1)
    hi, hi_b = edge(+1)
    res.intervals["nu"] = {"ci68": [lo, hi], "method": "profile likelihood",
                           "at_bound": bool(hi_b and hi == NU_MAX) or bool(lo_b and lo == NU_MIN)}
    if hi_b and hi == NU_MAX:
        res.notes.append("nu: the 68 % profile interval reaches the bound 1/2 (incompressible "
                         "limit): the data give a lower bound only")


def _derived(res: FitResult):
    """(lam, mu, K, nu) with delta-method errors from the preferred covariance."""
    spec = res.spec
    if not spec.iso:
        return
    dim = spec.dim
    p = res.params
    cov_n = res.covar_sandwich if (res.covar_sandwich is not None and res.n_packings >= 10) else res.covar
    names = [nm for nm in spec.fit_names if res.vary[nm]]
    lam, mu = iso_from_K_nu(p["K"], p["nu"], dim)
    out = {"K": {"value": p["K"]}, "nu": {"value": p["nu"]}, "lam": {"value": float(lam)},
           "mu": {"value": float(mu)}, "lam_over_mu": {"value": float(lam / mu)}}
    ident = res.vary["nu"]
    if cov_n is not None:
        cov = np.zeros((2, 2))
        for i, a in enumerate(("K", "nu")):
            for j, b in enumerate(("K", "nu")):
                if a in names and b in names:
                    cov[i, j] = cov_n[names.index(a), names.index(b)]
        h = 1e-7
        def f(K, nu):
            l, m_ = iso_from_K_nu(K, nu, dim)
            return np.array([l, m_, l / m_])
        J = np.stack([(f(p["K"] * (1 + h), p["nu"]) - f(p["K"] * (1 - h), p["nu"])) / (2 * h * p["K"]),
                      (f(p["K"], p["nu"] + h) - f(p["K"], p["nu"] - h)) / (2 * h)], 1)
        cj = J @ cov @ J.T
        out["K"]["stderr"] = float(math.sqrt(cov[0, 0]))
        out["nu"]["stderr"] = float(math.sqrt(cov[1, 1])) if ident else None
        for i, k in enumerate(("lam", "mu", "lam_over_mu")):
            out[k]["stderr"] = float(math.sqrt(max(cj[i, i], 0))) if ident else None
    for k in ("nu", "lam", "mu", "lam_over_mu"):
        out[k]["identified"] = bool(ident)
    if "nu" in res.intervals and ident:
        a, b = res.intervals["nu"]["ci68"]
        ci = [iso_from_K_nu(p["K"], x, dim) for x in (a, b)]
        out["nu"]["ci68"] = [a, b]
        if res.intervals["nu"]["at_bound"] and b >= NU_MAX:
            for k in ("lam", "lam_over_mu"):
                out[k]["stderr"] = None
                out[k]["note"] = "nu at the bound 1/2: lam/mu unbounded above; lower bound only"
        out["lam_over_mu"]["ci68_from_nu_profile"] = [float(c[0] / c[1]) if x < NU_MAX else float("inf")
                                                     for c, x in zip(ci, (a, b))]
    res.derived = out


def _finish(res, scale_covar, profile=True):
    _sandwich(res)
    for nm in res.spec.fit_names:
        if not res.vary[nm]:
            continue
        e = res.error(nm)
        if nm == "nu" and profile:
            continue
        if e is not None and np.isfinite(e):
            res.intervals[nm] = {"ci68": [res.params[nm] - e, res.params[nm] + e],
                                 "method": "sandwich" if (res.stderr_sandwich and res.n_packings >= 10) else "model",
                                 "at_bound": False}
    if res.spec.iso and res.vary.get("nu") and profile:
        t = time.perf_counter()
        _profile_nu(res, scale_covar)
        res.timing["profile"] = time.perf_counter() - t
    _derived(res)
    if res.spec.dim == 2 and not res.vary.get(res.spec.gauge_param() or "", True):
        g = res.spec.gauge_param()
        res.notes.append(f"2D correlations fix the action only up to one direction: {g} held at "
                         f"{res.params[g]:.4g} (gauge); "
                         + ("only K_2D is identified, lam and mu are not" if res.spec.iso else
                            "fit the response jointly (fit_joint) to identify it"))
    return res


def _bootstrap(res: FitResult, fitter, n_boot, seed):
    """Refit ``n_boot`` resamples of the packings; std and 16/84 percentiles."""
    data = res.problem.corr.data if res.problem.corr is not None else None
    if data is None or data.samples is None:
        raise ValueError("bootstrap needs per-packing samples")
    rng = np.random.default_rng(seed)
    P = data.samples.shape[0]
    vals, fails = [], 0
    t = time.perf_counter()
    for _ in range(int(n_boot)):
        idx = rng.integers(0, P, P)
        try:
            r = fitter(data.resample(idx), dict(res.params))
            vals.append([r.params[nm] for nm in res.spec.fit_names])
        except Exception:           # a failed replicate is counted, never hidden
            fails += 1
    v = np.array(vals)
    names = res.spec.fit_names
    res.bootstrap = {"n": len(vals), "n_failed": fails,
                     "stderr": {nm: float(v[:, i].std(ddof=1)) for i, nm in enumerate(names) if res.vary[nm]},
                     "ci68": {nm: (float(np.percentile(v[:, i], 16)), float(np.percentile(v[:, i], 84)))
                              for i, nm in enumerate(names) if res.vary[nm]},
                     "samples": v}
    res.timing["bootstrap"] = time.perf_counter() - t
