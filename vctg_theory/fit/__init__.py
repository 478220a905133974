"""Inference: fits of emergent moduli to measured stress correlations and point-force
responses, their uncertainties, and the choice of the smallest adequate symmetry class.

Layers (each module imports only those above it in this list)::

    data         CorrelationData, AngularProfileData, ResponseData (+ PointForceProtocol)
    spec         ClassSpec: fit coordinates (K, nu), rotations, containment, start points
    terms        Term protocol: CorrelationTerm (Whittle / WLS), ProfileTerm, ResponseTerm
    engine       minimize(spec, terms, starts): multi-start, IRLS, lmfit, Tolerances
    uncertainty  Fisher / sandwich covariances, profile likelihood, bootstrap, derived moduli
    result       FitResult -- summary() is the fit.json schema
    fits         fit(spec, terms), fit_correlations, fit_profile, fit_joint, fit_response,
                 make_lmfit_model
    selection    select_class, SelectionResult, check_classes, screening_test (ell = 0 LRT)
    synthetic    synthetic_correlation_data, model_correlation_data (any lattice),
                 synthetic_response_data (data + kernels only)
    consistency  one_lambda_test: one Lambda for correlations and response? (bootstrap-calibrated)
    anisotropy   gauge-invariant anisotropy of a fitted 2D Lambda^-1, rotated fits, rotated data

The prediction layer (:mod:`vctg_theory` outside this package) never imports it.
"""

from .consistency import one_lambda_test
from .data import AngularProfileData, CorrelationData, PointForceProtocol, ResponseData
from .engine import DEFAULT_TOLERANCES, FitError, Optimum, Tolerances, minimize
from .fits import (
    fit,
    fit_correlations,
    fit_joint,
    fit_profile,
    fit_response,
    make_lmfit_model,
    response_scale_param,
)
from .result import GOF_NULL, FitResult
from .selection import (
    SCREENING_MODES,
    SelectionResult,
    check_classes,
    detection_rate,
    lrt_p_value,
    screening_line,
    screening_test,
    select_class,
    selection_record,
)
from .spec import (
    ELL2,
    NU_MAX,
    NU_MIN,
    ClassSpec,
    K_nu_from_iso,
    fitter_classes,
    iso_from_K_nu,
    screening_envelope,
    transverse_basis,
)
from .synthetic import model_correlation_data, synthetic_correlation_data, synthetic_response_data
from .terms import CorrelationTerm, ProfileTerm, ResponseTerm, Term

__all__ = [
    "selection_record",
    "detection_rate",
    "AngularProfileData",
    "CorrelationData",
    "PointForceProtocol",
    "ResponseData",
    "DEFAULT_TOLERANCES",
    "FitError",
    "Optimum",
    "Tolerances",
    "minimize",
    "fit",
    "fit_correlations",
    "fit_joint",
    "fit_profile",
    "fit_response",
    "response_scale_param",
    "make_lmfit_model",
    "FitResult",
    "SelectionResult",
    "check_classes",
    "select_class",
    "SCREENING_MODES",
    "lrt_p_value",
    "screening_line",
    "GOF_NULL",
    "screening_test",
    "ELL2",
    "NU_MAX",
    "NU_MIN",
    "ClassSpec",
    "K_nu_from_iso",
    "fitter_classes",
    "iso_from_K_nu",
    "screening_envelope",
    "transverse_basis",
    "synthetic_correlation_data",
    "model_correlation_data",
    "synthetic_response_data",
    "one_lambda_test",
    "CorrelationTerm",
    "ProfileTerm",
    "ResponseTerm",
    "Term",
]
