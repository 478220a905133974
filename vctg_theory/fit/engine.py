"""The fit engine: one minimiser for every fit (multi-start, IRLS, lmfit, named tolerances).

:func:`minimize` takes a :class:`~vctg_theory.fit.spec.ClassSpec`, a list of terms (the
:class:`~vctg_theory.fit.terms.Term` protocol) and start points, and returns the
:class:`Optimum` -- the best of the starts.  Uncertainties and the reported result are
built on top of it (:mod:`vctg_theory.fit.uncertainty`, :mod:`vctg_theory.fit.result`).

Robustness, by construction:

* a non-finite objective or an infeasible point (the action not positive definite, a
  non-positive model correlator) is a *rejected step*: the residual is a constant penalty
  vector of the objective's fixed length (lmfit's Levenberg-Marquardt then shortens the
  step), counted in ``Optimum.rejected_steps``;
* a start point that is itself infeasible is skipped and recorded in the notes; if no start
  is feasible the engine raises :class:`FitError` naming the class;
* every warning raised during the minimisation is recorded (``Optimum.warnings``), never
  silenced.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import lmfit
import numpy as np

from ..array_types import FloatArray
from ..warnlog import WarningLog
from .spec import ClassSpec
from .terms import Term

__all__ = [
    "Tolerances",
    "DEFAULT_TOLERANCES",
    "Objective",
    "Optimum",
    "FitError",
    "minimize",
    "refit",
]

PENALTY = 1e8


#: a start whose deviance ends above the best by more than this x max(|best|, 1) is reported
#: as stalled (local optima of real data differ by ~1-5 % of the deviance; a stalled start by
#: orders of magnitude: one monoclinic joint start ended at 2.5e9 beside 335)
STALLED_START_GAP = 1.0


@dataclass(frozen=True)
class Tolerances:
    """Stopping rules of the minimiser (lmfit ``leastsq``: MINPACK's Levenberg-Marquardt).

    ``xtol``, ``ftol``: relative change of parameters / sum of squares; ``max_nfev``:
    function evaluations per minimisation (None: MINPACK's own default ``200 (k + 1)`` for
    ``k`` free parameters -- a start that crawls along a valley to infinity, e.g. a larger
    class following nu -> 1/2, stops there instead of spending 4000 evaluations; the best
    start wins and a winner that hit the limit is reported as not converged);
    ``irls_iterations``: re-weightings of terms whose weights depend on the model (WLS with
    model weights)."""

    xtol: float = 1e-10
    ftol: float = 1e-12
    max_nfev: int | None = None
    irls_iterations: int = 3

    def nfev_limit(self, n_free: int) -> int:
        return int(self.max_nfev) if self.max_nfev is not None else 200 * (n_free + 1)


DEFAULT_TOLERANCES = Tolerances()


class FitError(RuntimeError):
    """A fit that cannot be done (no feasible start point); the message names the class."""


class Objective:
    """The residual vector of ``terms`` for ``spec`` (the lmfit ``Minimizer`` target).

    Its length is fixed at construction (``n_residuals``); an infeasible point returns the
    penalty vector of that length and is counted in ``rejected``."""

    def __init__(self, spec: ClassSpec, terms: Iterable[Term]):
        self.spec = spec
        self.terms = list(terms)
        if not self.terms:
            raise ValueError("terms: nothing to fit (empty list)")
        for t in self.terms:
            if t.dim != spec.dim:
                raise ValueError(
                    f"terms: a {t.dim}D {t.name} term for the {spec.dim}D class {spec.label}"
                )
        self.n_residuals = sum(t.n_residuals for t in self.terms)
        self.ndata = sum(t.ndata for t in self.terms)
        self.rejected = 0

    def residuals(self, p: Mapping[str, float]) -> FloatArray:
        """Concatenated residuals at fit coordinates ``p`` (raises on an infeasible point)."""
        r = np.concatenate([t.residual(self.spec, p) for t in self.terms])
        if r.size != self.n_residuals:
            raise RuntimeError(
                f"residual length {r.size} != {self.n_residuals} (a term changed size)"
            )
        return r

    def deviance(self, p: Mapping[str, float]) -> float:
        """``-2 log L`` up to a constant (sum of squared residuals); inf where infeasible."""
        try:
            r = self.residuals(p)
        except (ValueError, np.linalg.LinAlgError):
            return float("inf")
        return float(r @ r) if np.all(np.isfinite(r)) else float("inf")

    def parts(self, p: Mapping[str, float]) -> dict[str, float]:
        """Deviance per term name."""
        out = {}
        for t in self.terms:
            r = t.residual(self.spec, p)
            out[t.name] = out.get(t.name, 0.0) + float(r @ r)
        return out

    def __call__(self, params: lmfit.Parameters) -> FloatArray:
        p = params.valuesdict()
        try:
            r = self.residuals(p)
            if np.all(np.isfinite(r)):
                return r
        except (ValueError, np.linalg.LinAlgError):
            pass
        self.rejected += 1
        return np.full(self.n_residuals, PENALTY)


@dataclass
class Optimum:
    """The best minimisation over the start points.

    ``params`` fit coordinates; ``vary`` which were free; ``stderr``/``covar`` lmfit's
    (``covar`` over ``covar_names``, None when lmfit could not estimate it); ``deviance``
    and ``deviance_parts``; ``ndata``; ``nfree`` (free parameters plus those profiled out in
    terms); ``success``/``message`` (lmfit's convergence); ``start`` index of the winning start and
    ``start_deviances``; ``rejected_steps``; ``nfev``; ``notes``, ``warnings``; ``timing``."""

    spec: ClassSpec
    objective: Objective
    params: dict
    vary: dict
    stderr: dict
    covar: np.ndarray | None
    covar_names: list
    deviance: float
    deviance_parts: dict
    ndata: int
    nfree: int
    success: bool
    message: str
    start: int = 0
    start_deviances: list = field(default_factory=list)
    rejected_steps: int = 0
    nfev: int = 0
    notes: list = field(default_factory=list)
    warnings: WarningLog = field(default_factory=WarningLog)
    timing: dict = field(default_factory=dict)
    fixed: frozenset = frozenset()
    scale_covar: bool = False
    tolerances: Tolerances = DEFAULT_TOLERANCES

    @property
    def terms(self) -> list[Term]:
        return self.objective.terms

    @property
    def free_names(self) -> list[str]:
        return [nm for nm in self.spec.fit_names if self.vary[nm]]


def _lmfit_minimize(
    objective: Objective, params: lmfit.Parameters, scale_covar: bool, tol: Tolerances
) -> lmfit.minimizer.MinimizerResult:
    mini = lmfit.Minimizer(objective, params, scale_covar=scale_covar, nan_policy="raise")
    n_free = sum(1 for p in params.values() if p.vary)
    return mini.minimize(
        method="leastsq", xtol=tol.xtol, ftol=tol.ftol, max_nfev=tol.nfev_limit(n_free)
    )


def refit(
    objective: Objective,
    init: Mapping[str, float],
    fixed: Iterable[str],
    scale_covar: bool,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
) -> lmfit.minimizer.MinimizerResult:
    """Minimise ``objective`` from ``init`` with ``fixed`` parameters held (no IRLS, one start);
    returns the lmfit ``MinimizerResult``.  Used by the profile likelihood."""
    return _lmfit_minimize(
        objective, objective.spec.parameters(init, fixed), scale_covar, tolerances
    )


def minimize(
    spec: ClassSpec,
    terms: Iterable[Term],
    starts: Sequence[Mapping[str, float]],
    fixed: Iterable[str] = (),
    scale_covar: bool | None = None,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
) -> Optimum:
    """Best fit of ``spec`` to ``terms`` over the start points ``starts`` (list of complete
    fit-coordinate dicts).  ``fixed``: parameters held at their start values.
    ``scale_covar``: scale lmfit's covariance by the reduced chi^2 (default: only when some
    term is not a likelihood, i.e. WLS correlations or profiles)."""
    objective = Objective(spec, terms)
    if not starts:
        raise ValueError("starts: need at least one start point")
    if scale_covar is None:
        scale_covar = not all(t.fisher_exact for t in objective.terms)
    fixed = frozenset(fixed)
    log = WarningLog()
    with log:  # every evaluation of the objective, also after the loop, is recorded
        return _minimize_recorded(
            spec, objective, starts, fixed, bool(scale_covar), tolerances, log
        )


def _minimize_recorded(
    spec: ClassSpec,
    objective: Objective,
    starts: Sequence[Mapping[str, float]],
    fixed: frozenset[str],
    scale_covar: bool,
    tolerances: Tolerances,
    log: WarningLog,
) -> Optimum:
    notes = []
    t0 = time.perf_counter()
    best, best_i, devs, nfev = None, -1, [], 0
    for i, st in enumerate(starts):
        params = spec.parameters(st, fixed)
        p0 = params.valuesdict()
        for t in objective.terms:
            if t.reweights:
                t.prepare(spec, p0)
        if not np.isfinite(objective.deviance(p0)):
            notes.append(f"start {i} ({_fmt_point(p0)}) is infeasible for {spec.label}: skipped")
            devs.append(None)
            continue
        res = _lmfit_minimize(objective, params, scale_covar, tolerances)
        nfev += res.nfev
        if any(t.reweights for t in objective.terms):
            for _ in range(tolerances.irls_iterations):  # IRLS: re-weight at the fit, refit
                for t in objective.terms:
                    if t.reweights:
                        t.prepare(spec, res.params.valuesdict())
                res = _lmfit_minimize(objective, res.params, scale_covar, tolerances)
                nfev += res.nfev
        dev = objective.deviance(res.params.valuesdict())
        devs.append(dev)
        if not res.success or not np.isfinite(dev):
            notes.append(
                f"start {i}: {res.message} after {res.nfev} evaluations"
                + ("" if np.isfinite(dev) else " (ended at an infeasible point)")
            )
        if best is None or dev < best[0]:
            best, best_i = (dev, res), i
    if best is None:
        raise FitError(
            f"no feasible start point for class {spec.label} among {len(starts)} "
            f"(the action sym(R Lambda) is not positive definite at any of them)"
        )
    dev, res = best
    # best-of-starts keeps the best; a start that stalled far above it is said, not hidden
    far = [
        (i, d)
        for i, d in enumerate(devs)
        if d is not None
        and i != best_i
        and np.isfinite(dev)
        and d > dev + STALLED_START_GAP * max(abs(dev), 1.0)
    ]
    if far:
        notes.append(
            f"{len(far)} of {len(starts)} starts stalled far above the best deviance {dev:.6g}: "
            + ", ".join(f"start {i} at {d:.4g}" for i, d in far)
        )
    if any(t.reweights for t in objective.terms):  # weights of the winning start
        for t in objective.terms:
            if t.reweights:
                t.prepare(spec, res.params.valuesdict())
        dev = objective.deviance(res.params.valuesdict())
    p = spec.wrap_angles({k: float(v) for k, v in res.params.valuesdict().items()})
    if not np.isfinite(dev):
        raise FitError(f"class {spec.label}: the minimiser ended at an infeasible point")
    vary = {nm: bool(res.params[nm].vary) for nm in spec.fit_names}
    free = [nm for nm in spec.fit_names if vary[nm]]
    cov = res.covar
    stderr = {
        nm: (float(res.params[nm].stderr) if res.params[nm].stderr is not None else float("nan"))
        for nm in free
    }
    if cov is None and free:
        notes.append(
            "lmfit could not estimate the covariance (singular Jacobian or a parameter at "
            "its bound)"
        )
    if objective.rejected:
        notes.append(f"{objective.rejected} infeasible trial points were rejected as steps")
    opt = Optimum(
        spec,
        objective,
        p,
        vary,
        stderr,
        cov,
        list(res.var_names),
        dev,
        objective.parts(p),
        objective.ndata,
        len(free) + sum(t.extra_dof for t in objective.terms),
        bool(res.success),
        str(res.message),
        best_i,
        devs,
        objective.rejected,
        nfev,
        notes,
        log,
        {"fit": time.perf_counter() - t0},
        fixed,
        scale_covar,
        tolerances,
    )
    return opt


def _fmt_point(p: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in p.items())
