"""The one result of a fit: :class:`FitResult`, whose :meth:`~FitResult.summary` is the schema
written to ``fit.json`` (``fit.fits[label]``) -- there is no other.

Built from an :class:`~vctg_theory.fit.engine.Optimum` by :meth:`FitResult.from_optimum`,
which adds the uncertainties: model covariance (Fisher ``2 H^-1`` for likelihood terms, else
lmfit's scaled covariance), the sandwich covariance, 68 % intervals (profile likelihood for
``nu`` where the covariance interval is no confidence interval), derived isotropic moduli,
an optional bootstrap.  Reported errors follow one rule: the sandwich errors from
:data:`~vctg_theory.defaults.SANDWICH_MIN_PACKINGS` packings on, the model errors below.
Screened fits add ``ell2``'s interval (profile likelihood, lower end at 0, where the
covariance interval reaches 0) and the derived length ``ell`` (summary: ``screened``,
``ell``; absent fields of older files mean an unscreened fit).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import stats

from ..array_types import FloatArray
from ..defaults import SANDWICH_MIN_PACKINGS
from ..fileio import to_jsonable
from ..moduli import NotPositiveDefinite
from ..warnlog import WarningLog
from .engine import Optimum
from .spec import ELL2, NU_MAX, ClassSpec
from .uncertainty import bootstrap as run_bootstrap
from .uncertainty import covariances, derived_isotropic, derived_length, profile_interval

__all__ = [
    "FitResult",
    "PROFILE_RULES",
    "SCHEMA",
    "GOF_NULL",
    "aic",
    "bic",
    "gof_p_value",
    "ELL_DEGENERATE",
    "screening_notes",
]

SCHEMA = "vctg.fit/1"
#: the goodness-of-fit distribution and when it holds
GOF_NULL = (
    "chi2 with ndata - nfree dof on the Bartlett-corrected deviance (the Whittle deviance is "
    "relative to the saturated model: data = model gives 0); valid for many packings (the "
    "corrected Wishart deviance is chi2 up to O(1/P^2) in its mean), independent lattice "
    "modes, well-estimated response errors, and parameters inside their bounds"
)
PROFILE_RULES = ("auto", True, False)


#: ell * q_min above this: C ~ K / (ell^2 q^2) on every point, only K / ell^2 is determined
ELL_DEGENERATE = 3.0


def aic(deviance_corrected: float, nfree: int) -> float:
    """AIC, the one definition (fit entries and the selection table): the Bartlett-corrected
    deviance ``+ 2 nfree``."""
    return float(deviance_corrected) + 2 * int(nfree)


def bic(deviance_corrected: float, nfree: int, ndata: int) -> float:
    """BIC, the one definition: the Bartlett-corrected deviance ``+ nfree log(ndata)``."""
    return float(deviance_corrected) + int(nfree) * math.log(int(ndata))


def gof_p_value(deviance_corrected: float, ndata: int, nfree: int) -> float | None:
    """Goodness of fit ``P(chi2_dof >= deviance_corrected)``, ``dof = ndata - nfree`` (the
    distribution and when it holds: :data:`GOF_NULL`); None without residual dof."""
    dof = int(ndata) - int(nfree)
    if dof <= 0:
        return None
    return float(stats.chi2.sf(max(float(deviance_corrected), 0.0), dof))


def screening_notes(opt: Optimum) -> list:
    """Notes on how well a screened fit's data determine ``ell``: fewer than three ``|q|``
    shells (``ell`` and ``K`` then trade off along a valley), or ``ell q_min`` above
    :data:`ELL_DEGENERATE` (the envelope ``1/(ell^2 q^2)`` everywhere: only ``K/ell^2``)."""
    if not (opt.spec.screened and opt.vary[ELL2]):
        return []
    qn = np.concatenate(
        [np.linalg.norm(t.data.q, axis=1) for t in opt.terms if t.name == "correlation"]
    )
    shells = np.unique(np.round(qn / qn.max(), 9)).size
    out = []
    if shells < 3:
        out.append(
            f"ell: the correlations span only {shells} |q| shell(s); ell and the moduli are "
            "nearly degenerate (need >= 3)"
        )
    x = math.sqrt(max(opt.params[ELL2], 0.0)) * float(qn.min())
    if x > ELL_DEGENERATE:
        out.append(
            f"ell: ell * q_min = {x:.3g} > {ELL_DEGENERATE}: C ~ K / (ell q)^2 on every point, "
            "only "
            "K / ell^2 is determined (K and ell are not)"
        )
    return out


@dataclass
class FitResult:
    """Result of one fit.

    ``optimum`` (the engine's); ``params`` best-fit fit coordinates; ``values`` class values
    (``lam, mu`` or ``Lab``); ``covar_model``/``covar_sandwich`` over ``covar_names``;
    ``intervals`` (68 % per free parameter); ``derived`` (isotropic: ``K, nu, lam, mu,
    lam_over_mu`` with errors); ``bootstrap`` (dict or None); ``notes``; ``warnings``
    (recorded, deduplicated); ``timing``.  :meth:`error` gives the reported 1-sigma errors.
    """

    optimum: Optimum
    covar_model: np.ndarray | None = None
    covar_model_method: str = "lmfit"
    covar_sandwich: np.ndarray | None = None
    covar_names: list = field(default_factory=list)
    intervals: dict = field(default_factory=dict)
    derived: dict = field(default_factory=dict)
    bootstrap: dict | None = None
    notes: list = field(default_factory=list)
    warnings: WarningLog = field(default_factory=WarningLog)
    timing: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_optimum(
        cls,
        opt: Optimum,
        profile: Literal["auto"] | bool = "auto",
        bootstrap: int = 0,
        seed: int | None = 0,
    ) -> FitResult:
        """Uncertainties of ``opt``.  ``profile``: profile-likelihood intervals of ``nu``
        (isotropic, ``nu`` free) and ``ell2`` (screened): ``"auto"`` only where the covariance
        interval reaches the bound (``nu = 1/2``, ``ell2 = 0``) or is undefined, ``True``
        always, ``False`` never.  ``bootstrap``: number of
        resamples over packings (``seed``)."""
        if profile not in PROFILE_RULES:
            raise ValueError(f"profile must be one of {PROFILE_RULES}, got {profile!r}")
        res = cls(opt, notes=list(opt.notes), warnings=opt.warnings, timing=dict(opt.timing))
        with res.warnings:
            res._covariances()
            res._intervals(profile)
            res._derive()
            if bootstrap:
                res.bootstrap = run_bootstrap(opt, bootstrap, seed)
                res.timing["bootstrap"] = res.bootstrap["time_s"]
                if res.bootstrap["n_failed"]:
                    res.notes.append(
                        f"bootstrap: {res.bootstrap['n_failed']} of {int(bootstrap)} "
                        f"replicates failed ({res.bootstrap['failures']})"
                    )
        res.notes += screening_notes(opt)
        g = opt.spec.gauge_param()
        if g is not None and not opt.vary[g]:
            res.notes.append(
                f"2D correlations fix the action only up to one direction: {g} held at "
                f"{opt.params[g]:.4g} (gauge); "
                + (
                    "only K_2D is identified, lam and mu are not"
                    if opt.spec.iso
                    else "fit the response jointly (fit_joint) to identify it"
                )
            )
        return res

    def _covariances(self) -> None:
        opt = self.optimum
        try:
            fisher, sandwich, names = covariances(opt)
        except NotPositiveDefinite as e:
            # the optimum sits within a finite-difference step of the boundary of positive
            # definite Lambda: a curvature there is not an error bar
            self.notes.append(
                "no Fisher covariance: a finite-difference step from the optimum leaves the "
                f"region of positive-definite Lambda (the optimum is on its boundary): {e}"
            )
            fisher, sandwich, names = None, None, opt.free_names
        self.covar_names = names
        if all(t.fisher_exact for t in opt.terms) and fisher is not None:
            self.covar_model, self.covar_model_method = fisher, "fisher"
            self.notes = [n for n in self.notes if not n.startswith("lmfit could not")]
        elif opt.covar is not None:
            idx = [opt.covar_names.index(nm) for nm in names]
            self.covar_model, self.covar_model_method = opt.covar[np.ix_(idx, idx)], "lmfit"
        self.covar_sandwich = sandwich

    @property
    def error_method(self) -> str:
        """``"sandwich"`` from SANDWICH_MIN_PACKINGS packings on (when available), else
        ``"model"``."""
        if self.covar_sandwich is not None and self.n_packings >= SANDWICH_MIN_PACKINGS:
            return "sandwich"
        return "model"

    def _stderr(self, cov: FloatArray | None) -> dict[str, float | None]:
        if cov is None:
            return {}
        return {
            nm: float(math.sqrt(cov[i, i])) if cov[i, i] >= 0 and np.isfinite(cov[i, i]) else None
            for i, nm in enumerate(self.covar_names)
        }

    @property
    def stderr_model(self) -> dict:
        return self._stderr(self.covar_model)

    @property
    def stderr_sandwich(self) -> dict:
        return self._stderr(self.covar_sandwich)

    @property
    def stderr(self) -> dict:
        """The reported 1-sigma errors (:attr:`error_method`)."""
        return {nm: self.error(nm) for nm in self.covar_names}

    @property
    def covar(self) -> FloatArray | None:
        """The reported covariance (:attr:`error_method`)."""
        return self.covar_sandwich if self.error_method == "sandwich" else self.covar_model

    def error(
        self,
        name: str,
        method: Literal["auto", "model", "sandwich", "bootstrap"] = "auto",
    ) -> float | None:
        """1-sigma error of a free parameter: ``'model'``, ``'sandwich'``, ``'bootstrap'`` or
        ``'auto'`` (:attr:`error_method`); None where unavailable."""
        if method == "auto":
            method = self.error_method
        if method == "bootstrap":
            return ((self.bootstrap or {}).get("stderr") or {}).get(name)
        src = {"model": self.stderr_model, "sandwich": self.stderr_sandwich}
        if method not in src:
            raise ValueError(
                f"method must be 'auto', 'model', 'sandwich' or 'bootstrap', got {method!r}"
            )
        return src[method].get(name)

    def _intervals(self, profile: Literal["auto"] | bool) -> None:
        opt = self.optimum
        for nm in opt.free_names:
            e = self.error(nm)
            if e is not None and np.isfinite(e):
                self.intervals[nm] = {
                    "ci68": [opt.params[nm] - e, opt.params[nm] + e],
                    "method": self.error_method,
                    "at_bound": False,
                    "bound": None,
                }
        if opt.spec.screened and opt.vary[ELL2] and profile is not False:
            e = self.error(ELL2)
            if not (
                profile == "auto"
                and e is not None
                and np.isfinite(e)
                and opt.params[ELL2] - 2 * e > 0
            ):
                if e is None or not np.isfinite(e) or e <= 0:  # step scale: (ell q_max)^2 ~ 0.1
                    q = [t.data.q for t in opt.terms if t.name == "correlation"][0]
                    e = 0.1 / float(np.max(np.sum(q * q, axis=1)))
                t = time.perf_counter()
                self.intervals[ELL2] = profile_interval(opt, ELL2, e, lower=0.0, upper=np.inf)
                self.timing["profile_ell2"] = time.perf_counter() - t
        if not (opt.spec.iso and opt.vary["nu"]) or profile is False:
            return
        e = self.error("nu")
        if (
            profile == "auto"
            and e is not None
            and np.isfinite(e)
            and opt.params["nu"] + 2 * e < NU_MAX
        ):
            return
        t = time.perf_counter()
        self.intervals["nu"] = profile_interval(opt, "nu", e, lower=-0.999, upper=NU_MAX)
        self.timing["profile"] = time.perf_counter() - t
        if self.intervals["nu"]["bound"] == "upper":
            self.notes.append(
                "nu: the 68 % profile interval reaches the bound 1/2 (incompressible "
                "limit): the data give a lower bound only"
            )

    def _derive(self) -> None:
        opt = self.optimum
        if opt.spec.screened:
            self.derived["ell"] = self.ell
        if not opt.spec.iso:
            return
        self.derived = self.derived | derived_isotropic(
            opt.params,
            opt.spec.dim,
            self.covar,
            self.covar_names,
            opt.vary["nu"],
            self.intervals.get("nu")
            if self.intervals.get("nu", {}).get("method") == "profile likelihood"
            else None,
        )

    # ------------------------------------------------------------------ views
    @property
    def spec(self) -> ClassSpec:
        return self.optimum.spec

    @property
    def ell(self) -> dict | None:
        """The screening length ``{value, units, stderr, ci68, at_bound}`` (units L) of a
        screened fit (:func:`~vctg_theory.fit.uncertainty.derived_length`), else None."""
        opt = self.optimum
        if not opt.spec.screened:
            return None
        if not opt.vary[ELL2]:
            return {
                "value": float(np.sqrt(max(opt.params[ELL2], 0.0))),
                "units": "L",
                "stderr": None,
                "ci68": None,
                "at_bound": False,
                "held": True,
            }
        return derived_length(opt.params[ELL2], self.error(ELL2), self.intervals.get(ELL2))

    @property
    def name(self) -> str:
        return self.optimum.spec.label

    @property
    def params(self) -> dict:
        return self.optimum.params

    @property
    def vary(self) -> dict:
        return self.optimum.vary

    @property
    def values(self) -> dict:
        return self.optimum.spec.values(self.optimum.params)

    @property
    def voigt_matrix(self) -> np.ndarray:
        return self.optimum.spec.voigt_matrix(self.optimum.params)

    @property
    def deviance(self) -> float:
        return self.optimum.deviance

    @property
    def deviance_parts(self) -> dict:
        return self.optimum.deviance_parts

    @property
    def bartlett(self) -> float:
        return float(np.prod([t.bartlett for t in self.optimum.terms if t.name == "correlation"]))

    @property
    def deviance_corrected(self) -> float:
        """Deviance with the correlation part divided by its Bartlett factor (used by model
        selection; equals ``deviance`` for large ``n_packings``)."""
        return sum(
            v / (self.bartlett if k == "correlation" else 1.0)
            for k, v in self.deviance_parts.items()
        )

    @property
    def ndata(self) -> int:
        return self.optimum.ndata

    @property
    def nfree(self) -> int:
        return self.optimum.nfree

    @property
    def aic(self) -> float:
        """:func:`aic` of this fit (on the Bartlett-corrected deviance)."""
        return aic(self.deviance_corrected, self.nfree)

    @property
    def bic(self) -> float:
        """:func:`bic` of this fit (on the Bartlett-corrected deviance)."""
        return bic(self.deviance_corrected, self.nfree, self.ndata)

    @property
    def dof(self) -> int:
        """Residual degrees of freedom ``ndata - nfree``."""
        return int(self.ndata - self.nfree)

    @property
    def gof_p_value(self) -> float | None:
        """:func:`gof_p_value` of this fit."""
        return gof_p_value(self.deviance_corrected, self.ndata, self.nfree)

    @property
    def success(self) -> bool:
        """The minimiser converged and the model covariance exists."""
        return bool(self.optimum.success and self.covar_model is not None)

    @property
    def n_packings(self) -> int:
        return min(t.n_packings for t in self.optimum.terms)

    @property
    def q_max(self) -> float | None:
        qs = [t.q_max for t in self.optimum.terms if t.name == "correlation"]
        return qs[0] if qs else None

    @property
    def objective_name(self) -> str:
        parts = []
        for t in self.optimum.terms:
            parts.append(
                t.objective
                if t.name == "correlation"
                else ("wls-profile" if t.name == "profile" else "response")
            )
        return "+".join(parts)

    @property
    def response_offsets(self) -> list[float] | None:
        for t in self.optimum.terms:
            if t.name == "response" and t.fit_offset:
                return t.offsets(self.spec, self.params).tolist()
        return None

    # ------------------------------------------------------------------ schema
    def summary(self) -> dict:
        """Everything reported, JSON-ready: the ``fit.json`` schema of one class fit."""
        opt = self.optimum
        par = {}
        sm, ss = self.stderr_model, self.stderr_sandwich
        sb = (self.bootstrap or {}).get("stderr") or {}
        for nm, v in opt.params.items():
            iv = self.intervals.get(nm, {})
            par[nm] = {
                "value": v,
                "vary": opt.vary[nm],
                "identified": opt.vary[nm],
                "stderr": self.error(nm) if opt.vary[nm] else None,
                "stderr_method": self.error_method if opt.vary[nm] else None,
                "stderr_model": sm.get(nm),
                "stderr_sandwich": ss.get(nm),
                "stderr_bootstrap": sb.get(nm),
                "ci68": iv.get("ci68"),
                "ci68_method": iv.get("method"),
                "at_bound": bool(iv.get("at_bound", False)),
            }
        out = {
            "schema": SCHEMA,
            "class": self.name,
            "base_class": opt.spec.name,
            "rotated": opt.spec.rotated,
            "screened": opt.spec.screened,
            "ell": self.ell,
            "dim": opt.spec.dim,
            "objective": self.objective_name,
            "terms": [
                {"name": t.name, "ndata": t.ndata, "n_packings": t.n_packings} for t in opt.terms
            ],
            "params": par,
            "class_values": self.values,
            "lambda_inv_voigt": self.voigt_matrix,
            "derived": self.derived,
            "covariance": {
                "names": self.covar_names,
                "method": self.error_method,
                "model_method": self.covar_model_method,
                "reported": self.covar,
            },
            "deviance": self.deviance,
            "deviance_parts": self.deviance_parts,
            "bartlett": self.bartlett,
            "deviance_corrected": self.deviance_corrected,
            "ndata": self.ndata,
            "nfree": self.nfree,
            "aic": self.aic,
            "bic": self.bic,
            "goodness_of_fit": {
                "ndata": self.ndata,
                "dof": self.dof,
                "deviance_per_dof": (self.deviance_corrected / self.dof if self.dof > 0 else None),
                "p_value": self.gof_p_value,
                "null": GOF_NULL,
            },
            "success": self.success,
            "message": opt.message,
            "n_packings": self.n_packings,
            "q_max": self.q_max,
            "start": {
                "index": opt.start,
                "deviances": opt.start_deviances,
                "rejected_steps": opt.rejected_steps,
                "nfev": opt.nfev,
            },
            "response_offsets": self.response_offsets,
            "bootstrap": None
            if not self.bootstrap
            else {
                k: self.bootstrap[k]
                for k in ("n", "n_failed", "failures", "stderr", "ci68", "seed")
            },
            "notes": list(self.notes),
            "warnings": self.warnings.lines,
            "timing_s": dict(self.timing),
        }
        return to_jsonable(out)

    def report(self) -> str:
        """Readable text of :meth:`summary`."""
        s = self.summary()
        fmt = lambda x: "—" if x is None else f"{x:.4g}"
        lines = [
            f"Fit: class {s['class']} ({s['dim']}D), objective {s['objective']}, "
            f"{s['n_packings']} packings, q_max = {s['q_max']}",
            f"  deviance {fmt(s['deviance'])} on {s['ndata']} data, {s['nfree']} free "
            f"(AIC {fmt(s['aic'])}, BIC {fmt(s['bic'])}); "
            f"{'converged' if s['success'] else 'NOT CONVERGED'}; errors: "
            f"{s['covariance']['method']}",
            f"  {'param':8s} {'value':>11s} {'err(model)':>11s} {'err(sandw)':>11s} "
            f"{'err(boot)':>11s}  68% interval",
        ]
        for nm, p in s["params"].items():
            ci = (
                ""
                if p["ci68"] is None
                else f"[{fmt(p['ci68'][0])}, {fmt(p['ci68'][1])}] ({p['ci68_method']})"
            )
            if p["at_bound"]:
                ci += " one-sided: at bound"
            if not p["vary"]:
                ci = "held fixed: not identified by these data"
            lines.append(
                f"  {nm:8s} {fmt(p['value']):>11s} {fmt(p['stderr_model']):>11s} "
                f"{fmt(p['stderr_sandwich']):>11s} {fmt(p['stderr_bootstrap']):>11s}  {ci}"
            )
        for nm, d in s["derived"].items():
            lines.append(
                f"  {nm:8s} {fmt(d.get('value')):>11s} ± {fmt(d.get('stderr'))}"
                + ("" if d.get("identified", True) else "  (not identified)")
            )
        lines += [f"  note: {n_}" for n_ in s["notes"]]
        lines += [f"  warning: {w}" for w in s["warnings"]]
        return "\n".join(lines)
