"""Fits of emergent moduli to measured stress correlations and point-force responses (lmfit).

Layers
------
* data containers (plain arrays; never imports :mod:`vctg_sim`):
  :class:`CorrelationData` (lattice ``q``, mean ``C``, ``C_err``, optional per-packing ``C``),
  :class:`AngularProfileData`, :class:`ResponseData` (angular response on the annulus);
  each has a duck-typed ``from_measurement`` adapter.
* :class:`ClassSpec` -- a symmetry class in *fit coordinates*: isotropic classes are fitted in
  ``(K, nu)`` (``K = K_2D`` or ``K_3D``, ``nu = lam / (2 (lam + mu))`` bounded to
  ``(-1, 1/2]``), the others in their ``Lab`` entries; optional rotation of the symmetry axes
  (2D ``theta0``; 3D z-y-z Euler angles ``alpha, beta, gamma``), applied to ``q``.
  Pure numpy model functions underneath (:meth:`ClassSpec.correlator`, :meth:`ClassSpec.green`).
* objectives (``-2 log L`` up to a constant, so deviances are comparable across classes):

  - ``'whittle'`` (default for lattice data): the exact Gaussian-field likelihood of the
    measured correlator projected on the transverse subspace ``{q_i sigma_ij = 0}`` (the
    range of every class's ``C(q)``; rank 1 in 2D, 3 in 3D).  ``P * E^T C_hat E`` is complex
    Wishart with ``P`` packings, deviance ``2 P sum_q sum_k (l_k - 1 - log l_k)`` over the
    eigenvalues ``l_k`` of ``M^{-1} E^T C_hat E``; residuals are the signed deviance
    residuals.  Needs ``n_packings >= d(d-1)/2``.  Only one of each ``+-q`` pair is used
    (``C(-q) = conj C(q)`` per packing: using both would double-count).
  - ``'wls'``: the brief's joint fit of all unique components (upper triangle of the Voigt
    matrix, real parts; 2D 6, 3D 21) weighted by standard errors, ``weights='data'`` (the
    measured ``C_err``) or ``'model'`` (Gaussian-field variance ``(C_aa C_bb + C_ab^2)/2P``
    from the model, iteratively re-weighted; avoids the downward bias of data weights).
    The components at one ``q`` are strongly correlated (rank-1 in 2D), so its lmfit
    covariance is *not* honest -- use the sandwich or bootstrap errors it reports.
  - the response adds ``chi^2 = sum ((R - R_model)/err)^2`` (a joint fit concatenates).

* fits: :func:`fit_correlations`, :func:`fit_profile`, :func:`fit_joint` (correlation +
  response), all returning :class:`FitResult` (``summary()`` JSON dict, ``report()`` text,
  lmfit covariance, sandwich covariance from per-packing data, optional bootstrap over
  packings, profile-likelihood interval for ``nu`` honest at the bound ``nu = 1/2``).
* model selection: :mod:`vctg_theory.selection`.

Identification: in 2D every class's ``C(q) = A A^T / (A^T W^{-1} A)`` depends on the
action matrix only through a quartic form -- one combination is invisible (isotropic: only
``K_2D``; in general the direction ``dW^{-1} ~ e12 + e21 - 2 e33``).  Correlation-only 2D
fits therefore hold ``nu`` (isotropic) or ``L12`` (other classes) fixed -- a gauge, reported
as ``identified: false`` -- and :func:`fit_joint` with response data frees it.

Modules
-------
Every public name of the fit modules is importable from here:

* :mod:`vctg_theory.fitdata` -- the data containers;
* :mod:`vctg_theory.fitmodels` -- :class:`ClassSpec`, ``(K, nu)`` conversions, rotations;
* :mod:`vctg_theory.fitobjectives` -- correlation and profile terms, the lmfit problem;
* :mod:`vctg_theory.response_fit` -- the response term and :func:`fit_joint`;
* :mod:`vctg_theory.fitresult` -- :class:`FitResult`, errors, intervals, derived values;
* this module -- :func:`fit_correlations`, :func:`fit_profile`, :func:`make_lmfit_model`.
"""
from __future__ import annotations

import lmfit

from .fitdata import AngularProfileData, CorrelationData, ResponseData  # noqa: F401
from .fitmodels import (NU_MAX, NU_MIN, ClassSpec, K_nu_from_iso, _as_spec,  # noqa: F401
                        iso_from_K_nu, transverse_basis)
from .fitobjectives import _guess_K, _prep_corr, _Problem, _ProfileTerm, _upper
from .fitresult import FitResult, _bootstrap, _finish, _run
from .response_fit import _RespTerm, fit_joint  # noqa: F401  (re-exported)
from .voigt import voigt_size

__all__ = ["CorrelationData", "AngularProfileData", "ResponseData", "ClassSpec", "FitResult",
           "fit_correlations", "fit_profile", "fit_joint", "iso_from_K_nu", "K_nu_from_iso",
           "make_lmfit_model", "transverse_basis"]


# ============================================================================ public fits
def fit_correlations(data: CorrelationData, cls="isotropic", q_max=None, objective="whittle",
                     weights="model", rotated=False, init=None, nu_ref=0.25, fixed=(),
                     bootstrap=0, seed=0, profile=True, starts=None) -> FitResult:
    """Fit class ``cls`` to lattice correlation data restricted to ``0 < |q| <= q_max``.

    ``objective``: ``'whittle'`` (projected Gaussian likelihood, default) or ``'wls'`` (all
    ``n(n+1)/2`` real components weighted by s.e.; ``weights='data'|'model'``).
    ``rotated``: fit the class in rotated axes (2D ``theta0``).  ``init``: fit-coordinate
    initial values (default: an isotropic guess from the data's amplitude at ``nu_ref``).
    2D: the gauge parameter (``nu`` / ``L12``) is held fixed (not identified).
    ``bootstrap``: number of resamples over packings (needs ``data.samples``).
    """
    spec = _as_spec(cls, data.dim, rotated)
    if spec.dim != data.dim:
        raise ValueError(f"class is {spec.dim}D but the data are {data.dim}D")
    corr = _prep_corr(data, q_max, objective, weights)
    pr = _Problem(spec, corr=corr)
    if init is None:
        init = spec.initial(K=_guess_K(spec, corr=corr), nu=nu_ref)
    fx, starts = _correlation_only_setup(spec, fixed, starts)
    sc = objective == "wls"
    res = _run(pr, init, fx, sc, data.n_packings, q_max, objective, starts)
    _finish(res, sc, profile)
    if bootstrap:
        fitter = lambda d, ini: _run(_Problem(spec, corr=_prep_corr(d, q_max, objective, weights)),
                                     ini, fx, sc, d.n_packings, q_max, objective)
        _bootstrap(res, fitter, bootstrap, seed)
    return res


def _correlation_only_setup(spec, fixed, starts):
    """Fixed parameters and multi-starts for a fit to correlations alone: in 2D the gauge
    parameter (``nu`` / ``L12``) is not identified and is held; rotated classes start from
    three angles unless ``starts`` are given."""
    fx = set(fixed)
    if spec.dim == 2:
        fx.add(spec.gauge_param())
    if starts is None and spec.rotated:
        starts = [{a: v for a in spec.angles} for v in (0.0, 0.4, -0.4)]
    return fx, starts


def fit_profile(prof: AngularProfileData, cls="isotropic", rotated=False, init=None,
                nu_ref=0.25, fixed=()) -> FitResult:
    """WLS fit of an angular profile (bin-centre model; errors from ``prof.err``; the
    components are correlated, so the lmfit errors are indicative only)."""
    term = _ProfileTerm(prof)
    spec = _as_spec(cls, term.dim, rotated)
    pr = _Problem(spec, prof=term)
    if init is None:
        init = spec.initial(K=_guess_K(spec, prof=term), nu=nu_ref)
    fx, starts = _correlation_only_setup(spec, fixed, None)
    res = _run(pr, init, fx, True, prof.n_packings, prof.q_max, "wls-profile", starts)
    return _finish(res, True, profile=False)


def make_lmfit_model(cls, dim, rotated=False):
    """A plain :class:`lmfit.Model` of the flattened upper-triangle real correlator:
    ``model.fit(y, params, q=q, weights=1/err)`` with ``y = Re C[:, iu].ravel()``.
    (The fits above use :class:`lmfit.Minimizer` directly to support the likelihood.)"""
    spec = _as_spec(cls, dim, rotated)
    iu = _upper(voigt_size(spec.dim))
    names = spec.fit_names

    def func(q, **p):
        return spec.correlator(q, p)[:, iu[0], iu[1]].ravel()

    import inspect
    func.__signature__ = inspect.Signature(
        [inspect.Parameter("q", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
        + [inspect.Parameter(nm, inspect.Parameter.KEYWORD_ONLY, default=1.0) for nm in names])
    model = lmfit.Model(func, independent_vars=["q"], param_names=names)
    return model, spec
