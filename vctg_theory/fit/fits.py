"""Fits: :func:`fit` (a class spec and a list of terms -> :class:`FitResult`) and the four
conveniences built on it -- :func:`fit_correlations`, :func:`fit_profile`, :func:`fit_joint`,
:func:`fit_response` (the response alone, its scale held) -- plus :func:`make_lmfit_model` (a
plain :class:`lmfit.Model` of the correlator).

Start points: ``init`` (one fit-coordinate dict, or a list of them) or, by default, an
isotropic guess from the data's amplitude at ``nu_ref``; each is combined with the
``starts`` overrides (default: a grid of orientations for rotated classes,
:func:`rotation_starts`; three ``nu`` for isotropic joint fits); repeats of one model are
dropped.  A rotated class without ``init`` starts from the general class's fit projected on it
over all orientations, its three best orientations (:func:`general_starts`).
Identification: in 2D every class's ``C(q)`` depends on the action only through one quartic
form, so correlation-only 2D fits hold the gauge parameter (``nu`` isotropic, ``L12`` otherwise) at
its start value; :func:`fit_joint` frees it.

Screened classes (``screened=True``, fit coordinate ``ell2 = ell^2``): a start at the bound
``ell2 = 0`` could not leave it (lmfit's bound transform has zero slope there), so a start
without a positive ``ell2`` is tried at each ``(ell q_max)^2`` of :data:`ELL_STARTS` (unless
``ell2`` is held fixed).  The
length is seen only through ``|q|``: angular profiles cannot fit it (ValueError).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Literal

import lmfit
import numpy as np

from ..array_types import FloatArray
from ..defaults import NU_REF
from ..voigt import voigt_size
from .data import AngularProfileData, CorrelationData, ResponseData
from .engine import DEFAULT_TOLERANCES, Tolerances, minimize
from .result import FitResult
from .spec import ELL2, ClassSpec, as_spec
from .terms import CorrelationTerm, ProfileTerm, ResponseTerm, Term

__all__ = [
    "fit",
    "fit_correlations",
    "fit_profile",
    "fit_joint",
    "fit_response",
    "response_scale_param",
    "make_lmfit_model",
    "ROTATION_STARTS",
    "AXIS_STARTS_3D",
    "TWIST_STARTS_3D",
    "rotation_starts",
    "general_starts",
    "JOINT_NU_STARTS",
    "ELL_STARTS",
]

ROTATION_STARTS = (0.0, math.pi / 4, -math.pi / 4, math.pi / 2)  # 2D theta0: the circle mod pi
AXIS_STARTS_3D = 6  # 3D: axis directions spread over the half sphere (axial classes)
TWIST_STARTS_3D = (0.0, math.pi / 4)  # 3D non-axial classes: gamma at each axis


def rotation_starts(spec: ClassSpec) -> list[dict[str, float]]:
    """Angle overrides spreading a rotated class's start orientations over all rotations.

    2D: ``theta0`` at :data:`ROTATION_STARTS`.  3D: the axis ``Q e_z`` at
    :data:`AXIS_STARTS_3D` directions of a Fibonacci half sphere (``alpha`` the azimuth,
    ``beta`` the polar angle; a half sphere because ``-n`` is the same axis for every class
    with a two-fold axis normal to z, all but monoclinic), and for a class that is not axial
    ``gamma`` at each of :data:`TWIST_STARTS_3D`.  Why a grid: on sheared 3D packings the
    rotated hexagonal correlation fit has an optimum per principal stress direction
    (deviance 138.0 and 143.4 on 32 packings), and the old starts -- all three angles at 0
    and +-0.4, axes within 23 degrees of z -- ended at 173.9.  A grid alone does not find the
    optimum from the isotropic guess (:func:`general_starts` does)."""
    if spec.dim == 2:
        return [{"theta0": v} for v in ROTATION_STARTS]
    out = []
    n = AXIS_STARTS_3D
    for k in range(n):
        beta = math.acos(1 - (k + 0.5) / n)
        alpha = (k * math.pi * (3 - math.sqrt(5))) % (2 * math.pi) - math.pi
        for g in (0.0,) if spec.axial else TWIST_STARTS_3D:
            out.append({"alpha": alpha, "beta": beta} | ({} if spec.axial else {"gamma": g}))
    return out


JOINT_NU_STARTS = (None, 0.0, 0.45)  # None: nu_ref
ELL_STARTS = (0.1, 1.0)  # (ell q_max)^2 of the screening-length starts


def _bases(
    spec: ClassSpec,
    terms: Sequence[Term],
    init: Mapping[str, float] | Sequence[Mapping[str, float]] | None,
    nu_ref: float,
    fixed: Iterable[str] = (),
) -> list[dict[str, float]]:
    if init is None:
        K = next((t.amplitude_guess() for t in terms if t.name in ("correlation", "profile")), 1.0)
        bases = [spec.initial(K, nu_ref)]
    else:
        bases = [init] if isinstance(init, dict) else list(init)
        if not bases:
            raise ValueError("init: an empty list of start points")
    bases = [dict(b) for b in bases]
    return _screening_starts(terms, bases) if spec.screened and ELL2 not in fixed else bases


def _screening_starts(
    terms: Sequence[Term], bases: Sequence[Mapping[str, float]]
) -> list[dict[str, float]]:
    """Each base without ``ell2`` or at ``ell2 = 0`` -> one start per :data:`ELL_STARTS` value
    (a negative one is left for :meth:`ClassSpec.parameters` to refuse)."""
    qs = [float(np.linalg.norm(t.data.q, axis=1).max()) for t in terms if t.name == "correlation"]
    q_max = max(qs) if qs else 1.0
    out = []
    for b in bases:
        if float(b.get(ELL2, 0.0)) != 0:
            out.append(b)
        else:
            out.extend({**b, ELL2: x / q_max**2} for x in ELL_STARTS)
    return out


def _default_overrides(
    spec: ClassSpec, terms: Sequence[Term], nu_ref: float
) -> list[dict[str, float]] | None:
    if spec.rotated:
        return rotation_starts(spec)
    if spec.iso and any(t.name == "response" for t in terms):
        return [{"nu": nu_ref if v is None else v} for v in JOINT_NU_STARTS]
    return [{}]


def general_starts(
    spec: ClassSpec,
    terms: Sequence[Term],
    fixed: Iterable[str] = (),
    nu_ref: float = NU_REF,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
    general: FitResult | None = None,
    k: int = 3,
) -> list[dict[str, float]]:
    """Starts for the rotated class ``spec``: the fit of the general class (of the same
    dimension and screening; ``general`` if already fitted) projected on ``spec`` over all
    orientations, its ``k`` best distinct orientations (:meth:`ClassSpec.projections_rotated`),
    each made feasible by :meth:`ClassSpec.interior` when it is not."""
    if general is None:
        gspec = ClassSpec("general", spec.dim, False, spec.screened)
        general = fit(
            gspec,
            terms,
            None,
            None,
            set(fixed) - set(spec.angles) - set(spec.class_names),
            False,
            0,
            0,
            nu_ref,
            tolerances,
        )
    out = []
    for p in spec.projections_rotated(general.voigt_matrix, k=k):
        if spec.screened and ELL2 in general.params:
            p[ELL2] = general.params[ELL2]
        if not spec.feasible(p):
            q = spec.interior(
                spec.m.numeric(**spec.values(p))
            )  # in p's class frame: keep its angles
            p = {**q, **{a: p[a] for a in spec.angles}} | ({ELL2: p[ELL2]} if spec.screened else {})
        out.append(p)
    return out


def _distinct(spec: ClassSpec, pts: Iterable[Mapping[str, float]]) -> list[dict[str, float]]:
    """``pts`` without repeats of the same model: a rotation-invariant (isotropic) base under
    every orientation override is one start, not one per orientation."""
    if not spec.rotated or len(pts) < 2:
        return pts
    out, seen = [], []
    for p in pts:
        try:
            key = np.concatenate(
                [
                    spec.voigt_matrix(p).ravel(),
                    [p[k] for k in p if k not in spec.angles and k not in spec.class_names],
                ]
            )
        except (KeyError, ValueError):
            out.append(p)
            continue
        if not any(
            key.shape == k.shape and np.allclose(key, k, rtol=1e-12, atol=1e-14) for k in seen
        ):
            seen.append(key)
            out.append(p)
    return out


def fit(
    spec: ClassSpec,
    terms: Sequence[Term],
    init: Mapping[str, float] | Sequence[Mapping[str, float]] | None = None,
    starts: Sequence[Mapping[str, float]] | None = None,
    fixed: Iterable[str] = (),
    profile: Literal["auto"] | bool = "auto",
    bootstrap: int = 0,
    seed: int | None = 0,
    nu_ref: float = NU_REF,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
) -> FitResult:
    """Fit ``spec`` to ``terms`` (see the module docstring for start points) and attach the
    uncertainties (:meth:`FitResult.from_optimum`: ``profile``, ``bootstrap``, ``seed``).
    ``fixed``: parameters held at their start values.  2D correlation/profile-only fits hold
    the gauge parameter as well."""
    terms = list(terms)
    if spec.screened and not any(t.name == "correlation" for t in terms):
        raise ValueError(
            f"class {spec.label}: the screening length is seen only in the |q| "
            "dependence of lattice correlations; these terms have none (fit it "
            "unscreened, screened=False)"
        )
    fx = set(fixed)
    if spec.dim == 2 and not any(t.name == "response" for t in terms):
        fx.add(spec.gauge_param())
    over = _default_overrides(spec, terms, nu_ref) if starts is None else list(starts)
    if (
        spec.rotated
        and init is None
        and starts is None
        and not set(spec.angles) & fx
        and any(t.name == "correlation" for t in terms)
    ):
        # the isotropic guess is rotation invariant (every orientation starts at one point, where
        # the angles have zero gradient), and on a grid of orientations the axis has many local
        # optima (3D synthetic hexagonal: 6 axes missed one at 48 degrees); the general class
        # needs no angles, and its Lambda^-1 projected on the rotated class lands within ~5 degrees
        # (its three best distinct orientations: on sheared 3D packings the best projection
        # alone found the optimum about the other principal stress axis, 143.2 against 138.0)
        init = general_starts(spec, terms, fx, nu_ref, tolerances)
        over = [{}]
    pts = _distinct(
        spec, [{**b, **o} for b in _bases(spec, terms, init, nu_ref, fx) for o in (over or [{}])]
    )
    opt = minimize(spec, terms, pts, fx, tolerances=tolerances)
    return FitResult.from_optimum(opt, profile=profile, bootstrap=bootstrap, seed=seed)


def fit_correlations(
    data: CorrelationData,
    cls: str | ClassSpec = "isotropic",
    q_max: float | None = None,
    objective: Literal["whittle", "wls"] = "whittle",
    weights: Literal["model", "data"] = "model",
    rotated: bool = False,
    init: Mapping[str, float] | Sequence[Mapping[str, float]] | None = None,
    nu_ref: float = NU_REF,
    fixed: Iterable[str] = (),
    bootstrap: int = 0,
    seed: int | None = 0,
    profile: Literal["auto"] | bool = "auto",
    starts: Sequence[Mapping[str, float]] | None = None,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
    screened: bool = False,
) -> FitResult:
    """Fit class ``cls`` (name or :class:`ClassSpec`) to lattice correlations at
    ``0 < |q| <= q_max``.  ``objective``: ``'whittle'`` (default) or ``'wls'``
    (``weights='model'|'data'``); ``rotated``: fit the class in rotated axes; ``screened``:
    with the screening length (fit coordinate ``ell2``); ``bootstrap``: resamples over
    packings (needs ``data.samples``)."""
    if not isinstance(data, CorrelationData):
        raise ValueError(f"data must be a CorrelationData, got {type(data).__name__}")
    spec = as_spec(cls, data.dim, rotated, screened)
    term = CorrelationTerm(data, q_max, objective, weights)
    return fit(spec, [term], init, starts, fixed, profile, bootstrap, seed, nu_ref, tolerances)


def fit_profile(
    prof: AngularProfileData,
    cls: str | ClassSpec = "isotropic",
    rotated: bool = False,
    init: Mapping[str, float] | Sequence[Mapping[str, float]] | None = None,
    nu_ref: float = NU_REF,
    fixed: Iterable[str] = (),
    tolerances: Tolerances = DEFAULT_TOLERANCES,
) -> FitResult:
    """WLS fit of an angular profile (bin-centre model; the components are correlated, so
    the errors are indicative only)."""
    term = ProfileTerm(prof)
    spec = as_spec(cls, term.dim, rotated)
    return fit(spec, [term], init, None, fixed, False, 0, 0, nu_ref, tolerances)


def fit_joint(
    data: CorrelationData,
    response: ResponseData,
    cls: str | ClassSpec = "isotropic",
    q_max: float | None = None,
    objective: Literal["whittle", "wls"] = "whittle",
    weights: Literal["model", "data"] = "model",
    rotated: bool = False,
    init: Mapping[str, float] | Sequence[Mapping[str, float]] | None = None,
    nu_ref: float = NU_REF,
    fixed: Iterable[str] = (),
    n_max: int | None = None,
    fit_offset: bool = False,
    bootstrap: int = 0,
    seed: int | None = 0,
    profile: Literal["auto"] | bool = "auto",
    starts: Sequence[Mapping[str, float]] | None = None,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
    screened: bool = False,
) -> FitResult:
    """Joint fit of correlations (fix the scale ``K``) and the angular point-force response
    (fixes the ratios, ``nu``; all parameters free in 2D as well): correlation deviance +
    response chi^2.  ``n_max``: response lattice modes per axis; ``fit_offset``: profile out
    a uniform stress offset per component (counted in ``nfree``); ``screened``: with the
    screening length (seen by the correlations only)."""
    if not isinstance(data, CorrelationData):
        raise ValueError(f"data must be a CorrelationData, got {type(data).__name__}")
    if not isinstance(response, ResponseData):
        raise ValueError(f"response must be a ResponseData, got {type(response).__name__}")
    if response.dim != data.dim:
        raise ValueError(f"response is {response.dim}D but correlations are {data.dim}D")
    spec = as_spec(cls, data.dim, rotated, screened)
    terms = [
        CorrelationTerm(data, q_max, objective, weights),
        ResponseTerm(response, n_max, fit_offset),
    ]
    return fit(spec, terms, init, starts, fixed, profile, bootstrap, seed, nu_ref, tolerances)


def response_scale_param(spec: ClassSpec) -> str:
    """The parameter a response-only fit holds: the stress response to a given force is the
    same for ``Lambda^-1`` and ``c Lambda^-1`` (equilibrium and compatibility fix the stress;
    the compliance scale drops out), so one scale must be held -- ``K`` (isotropic), else the
    class's first parameter."""
    return "K" if spec.iso else spec.class_names[0]


def fit_response(
    response: ResponseData,
    cls: str | ClassSpec = "isotropic",
    rotated: bool = False,
    init: Mapping[str, float] | Sequence[Mapping[str, float]] | None = None,
    nu_ref: float = NU_REF,
    fixed: Iterable[str] = (),
    n_max: int | None = None,
    fit_offset: bool = False,
    profile: Literal["auto"] | bool = "auto",
    starts: Sequence[Mapping[str, float]] | None = None,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
) -> FitResult:
    """Fit class ``cls`` to the angular point-force response alone (its chi^2).

    The response fixes ``Lambda^-1`` up to its scale (:func:`response_scale_param` is held
    at its start value: ``K = 1`` by default, or ``init``'s), so an isotropic fit gives ``nu``
    only -- in 2D and 3D alike; ``K`` (and ``lam``, ``mu``) are reported as not identified.
    ``n_max``, ``fit_offset`` as in :func:`fit_joint`; starts: three ``nu`` (isotropic)."""
    if not isinstance(response, ResponseData):
        raise ValueError(f"response must be a ResponseData, got {type(response).__name__}")
    spec = as_spec(cls, response.dim, rotated)
    if spec.screened:
        raise ValueError(
            f"class {spec.label}: the response does not depend on the screening "
            "length; fit it unscreened (screened=False)"
        )
    scale = response_scale_param(spec)
    res = fit(
        spec,
        [ResponseTerm(response, n_max, fit_offset)],
        init,
        starts,
        set(fixed) | {scale},
        profile,
        0,
        0,
        nu_ref,
        tolerances,
    )
    res.notes.append(
        f"response only: the scale of Lambda^-1 is not seen; {scale} held at "
        f"{res.params[scale]:.4g}"
    )
    return res


def make_lmfit_model(
    cls: str | ClassSpec, dim: int, rotated: bool = False, screened: bool = False
) -> tuple[lmfit.Model, ClassSpec]:
    """``(model, spec)``: a plain :class:`lmfit.Model` of the flattened upper-triangle real
    correlator, ``model.fit(y, params, q=q, weights=1/err)`` with ``y = Re C[:, iu].ravel()``
    (the fits above use the engine, which also supports the likelihood)."""
    spec = as_spec(cls, dim, rotated, screened)
    iu = np.triu_indices(voigt_size(spec.dim))
    names = spec.fit_names

    def func(q: FloatArray, **p: float) -> FloatArray:
        return spec.correlator(q, p)[:, iu[0], iu[1]].ravel()

    func.__signature__ = inspect.Signature(
        [inspect.Parameter("q", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
        + [inspect.Parameter(nm, inspect.Parameter.KEYWORD_ONLY, default=1.0) for nm in names]
    )
    return lmfit.Model(func, independent_vars=["q"], param_names=names), spec
