"""The anisotropy of a fitted 2D ``Lambda^-1`` in gauge-invariant terms, with errors, and
the rigid rotation of correlation data.

In 2D the stress correlations see the action only through the quartic form of the Airy
stress function: a transverse stress ``sigma(q) = |q|^2 m m^T psi(q)`` (``m`` the unit
vector perpendicular to ``q``) has ``<|psi|^2> ~ 1 / (|q|^4 S(m))`` with ``S(m) = (m m) :
Lambda : (m m)`` the uniaxial compliance of the emergent elasticity along ``m``.  ``S`` is
what a correlation fit determines (up to its scale), whatever gauge parameter it holds, and
its angular harmonics are the natural anisotropy measures::

    S(psi) / S_0 = 1 + a2 cos 2(psi - psi2) + a4 cos 4(psi - psi4) + ...

* :func:`compliance_harmonics` -- ``a2``, the stiff axis ``theta_stiff = psi2 + pi/2`` (the
  direction of the smallest two-fold compliance, in ``(-pi/2, pi/2]``), ``a4``, ``psi4``
  of a class at given fit coordinates, from the model correlator ``C(q)`` itself:
  ``<|psi|^2> = (P : C : P) / |q|^8`` with ``P = |q|^2 m m^T`` (tensor contraction).
  Isotropic: ``a2 = a4 = 0``.  A simple shear compresses along ``-pi/4``: a stiffer
  emergent elasticity there has ``theta_stiff -> -pi/4``, the major principal axis of the
  cell stress and of the contact fabric (:func:`vctg_sim.mechanics.fabric.principal_angle`).
* :func:`harmonics_with_errors` -- the same for a :class:`~vctg_theory.fit.FitResult`, with
  1-sigma errors by the delta method from the fit's reported covariance.
* :func:`fit_rotated` -- a rotated class fitted to correlations from the unrotated class's
  optimum and a grid of axis angles.  Why not the fit layer's default start: an isotropic
  start is a fixed point of rotations (no gradient in ``theta0``), and from it the
  minimiser stopped 15-46 deviance units above the optimum in 4 of 5 anisotropic synthetic
  samples (rectangular, ``a2 = 0.32``, 16 fields, 98 ``q``), with ``a2`` low by up to 0.21.
  :func:`vctg_theory.fit.select_class` is not affected: it starts each class from the
  classes it contains.
* :func:`gauge_shift` -- the one direction of ``Lambda`` that 2D correlations cannot see,
  ``Lambda -> Lambda + t G`` with the action ``t <Sigma| R G |Sigma> = 2 t det sigma`` (zero on
  every transverse stress ``m m^T``, rotation invariant); the point-force response does
  see it.
* :func:`rotate_correlation_data` -- data of the packing rigidly rotated by ``R`` with its
  cell: ``q -> R q``, ``C -> Rv C Rv^T`` (``Rv`` the Voigt rotation).

Units: ``a2``, ``a4`` dimensionless; angles in radians from x.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from vctg_theory.fit.data import CorrelationData
from vctg_theory.fit.fits import fit_correlations
from vctg_theory.fit.result import FitResult
from vctg_theory.fit.spec import ClassSpec, voigt_rotation
from vctg_theory.moduli import NotPositiveDefinite
from vctg_theory.voigt import R_weights

__all__ = [
    "compliance_harmonics",
    "harmonics_with_errors",
    "fit_rotated",
    "gauge_shift",
    "rotate_correlation_data",
    "wrap_axis",
    "N_ANGLES",
]

#: Voigt matrix ``M`` of the action ``2 det sigma = Sigma^T M Sigma`` (2D, tensor components)
_DET_ACTION = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -2.0]])

#: axis-angle starts of :func:`fit_rotated` (radians; a rectangular class repeats after pi/2,
#: a square one after pi/4, so 8 starts over pi leave no gap wider than pi/8)
ANGLE_STARTS = tuple(np.linspace(-np.pi / 2, np.pi / 2, 8, endpoint=False))
#: directions on the half circle used for the harmonics (S is pi-periodic)
N_ANGLES = 256
_FD_STEP = 1e-6


def wrap_axis(theta) -> np.ndarray:
    """An axis angle (defined mod pi) into ``(-pi/2, pi/2]``."""
    t = np.mod(np.asarray(theta, dtype=np.float64) + np.pi / 2, np.pi) - np.pi / 2
    return np.where(t == -np.pi / 2, np.pi / 2, t)


def _compliance(spec: ClassSpec, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(psi [N_ANGLES], S(psi) [N_ANGLES])``: the uniaxial compliance along ``m`` at angle
    ``psi`` over ``[0, pi)``, up to the class's overall scale."""
    psi = np.arange(N_ANGLES) * (np.pi / N_ANGLES)
    m = np.stack([np.cos(psi), np.sin(psi)], -1)
    q = np.stack([m[:, 1], -m[:, 0]], -1)  # unit q perpendicular to m
    C = spec.correlator(q, p).real  # [nq, 3, 3]
    P = np.stack([m[:, 0] ** 2, m[:, 1] ** 2, m[:, 0] * m[:, 1]], -1) * R_weights(2)
    g = np.einsum("qa,qab,qb->q", P, C, P)  # <|psi|^2> |q|^4 at |q| = 1
    if np.any(g <= 0):
        raise ValueError(
            f"{spec.label}: the model correlator is not positive on the transverse "
            "subspace at these parameters"
        )
    return psi, 1.0 / g


def compliance_harmonics(spec: ClassSpec, p: dict) -> dict:
    """``{a2, theta_stiff, a4, psi4}`` of the 2D class ``spec`` at fit coordinates ``p``
    (see the module docstring; ``psi4`` in ``(-pi/4, pi/4]``)."""
    if spec.dim != 2:
        raise ValueError(
            f"compliance_harmonics is 2D only (the Airy quartic form); got a "
            f"{spec.dim}D class {spec.label}"
        )
    _, S = _compliance(spec, p)
    c = np.fft.rfft(S) / S.size  # S(psi) = sum_k c_k e^{2 i k psi}
    s0 = c[0].real
    a2, a4 = 2 * abs(c[1]) / s0, 2 * abs(c[2]) / s0
    psi2 = -np.angle(c[1]) / 2  # max of the two-fold part
    psi4 = -np.angle(c[2]) / 4
    return {
        "a2": float(a2),
        "theta_stiff": float(wrap_axis(psi2 + np.pi / 2)),
        "a4": float(a4),
        "psi4": float(np.mod(psi4 + np.pi / 4, np.pi / 2) - np.pi / 4),
    }


def _angle_diff(a, b, period):
    return (a - b + period / 2) % period - period / 2


def harmonics_with_errors(fit: FitResult) -> dict:
    """:func:`compliance_harmonics` of ``fit`` at its optimum, each with a 1-sigma error
    (``<name>_err``) by the delta method from the reported covariance ``fit.covar`` over its
    free parameters (None when the fit has no covariance); ``error_method`` says which."""
    spec, p = fit.spec, dict(fit.params)
    h = compliance_harmonics(spec, p)
    out = dict(h)
    cov, names = fit.covar, list(fit.covar_names)
    out["error_method"] = fit.error_method
    periods = {"a2": None, "theta_stiff": np.pi, "a4": None, "psi4": np.pi / 2}
    if cov is None or not names:
        out.update({f"{k}_err": None for k in h})
        return out
    J = np.empty((len(h), len(names)))
    for j, nm in enumerate(names):
        s = _FD_STEP * max(abs(p[nm]), 1e-3)
        try:
            hp = compliance_harmonics(spec, {**p, nm: p[nm] + s})
            hm = compliance_harmonics(spec, {**p, nm: p[nm] - s})
        except NotPositiveDefinite:
            # the optimum is within a step of the boundary of positive-definite Lambda: no
            # derivative there, so no error bar (said, not guessed)
            out.update({f"{k}_err": None for k in h})
            out["error_method"] = "none: the optimum is on the boundary of positive-definite Lambda"
            return out
        for i, k in enumerate(h):
            per = periods[k]
            d = hp[k] - hm[k] if per is None else _angle_diff(hp[k], hm[k], per)
            J[i, j] = d / (2 * s)
    V = J @ np.asarray(cov) @ J.T
    for i, k in enumerate(h):
        out[f"{k}_err"] = (
            float(math.sqrt(V[i, i])) if np.isfinite(V[i, i]) and V[i, i] >= 0 else None
        )
    return out


def fit_rotated(
    data: CorrelationData,
    name: str = "rectangular",
    q_max=None,
    objective: Literal["whittle", "wls"] = "whittle",
    profile="auto",
) -> FitResult:
    """The class ``name`` in rotated axes fitted to ``data``
    (:func:`~vctg_theory.fit.fit_correlations` with ``q_max``, ``objective``, ``profile``):
    started from the optimum of the unrotated class at each angle of ``ANGLE_STARTS`` (2D;
    3D: the fit layer's Euler-angle starts), see the module docstring."""
    flat = fit_correlations(data, name, q_max=q_max, objective=objective, profile=profile)
    starts = [{"theta0": float(v)} for v in ANGLE_STARTS] if data.dim == 2 else None
    return fit_correlations(
        data,
        ClassSpec(name, data.dim, rotated=True),
        q_max=q_max,
        objective=objective,
        init=dict(flat.params),
        starts=starts,
        profile=profile,
    )


def gauge_shift(spec: ClassSpec, p: dict, t: float) -> dict:
    """Fit coordinates of ``Lambda + t G`` for a 2D rectangular class (rotated or not) at
    ``p``: ``G = R^-1 M`` with ``M`` the action of ``2 det sigma``, so ``Lambda^-1 ->
    inv(inv(Lambda^-1) + t R^-1 M)`` in the class's own frame (``M`` is rotation invariant, so
    ``theta0`` is kept, and the result is rectangular again).  The correlator is unchanged
    (to rounding), the Green's function is not.  ``t`` in units of ``Lambda`` (inverse
    moduli); raises ``numpy.linalg.LinAlgError`` where ``Lambda + t G`` is singular."""
    if spec.dim != 2 or spec.name != "rectangular" or spec.screened:
        raise ValueError(
            f"gauge_shift: needs the 2D rectangular class (rotated or not), got {spec.label}"
        )
    L = spec.m.numeric(**spec.values(p))
    Lt = np.linalg.inv(np.linalg.inv(L) + float(t) * _DET_ACTION / R_weights(2)[:, None])
    out = {
        "L11": float(Lt[0, 0]),
        "L12": float(Lt[0, 1]),
        "L22": float(Lt[1, 1]),
        "L33": float(Lt[2, 2]),
    }
    if spec.rotated:
        out["theta0"] = float(p["theta0"])
    return out


def rotate_correlation_data(data: CorrelationData, R) -> CorrelationData:
    """The correlation data of the packing rigidly rotated by ``R [d, d]`` together with its
    cell: ``q' = R q``, ``C'(q') = Rv C(q) Rv^T`` (also the errors' real and imaginary parts
    entry by entry -- exact for the per-packing samples, which are rotated as well; the
    rotated ``C_err`` is recomputed from them when present)."""
    R = np.asarray(R, dtype=np.float64)
    d = data.dim
    if (
        R.shape != (d, d)
        or not np.allclose(R @ R.T, np.eye(d), atol=1e-12)
        or np.linalg.det(R) <= 0
    ):
        raise ValueError(f"R must be a proper ({d}, {d}) rotation matrix")
    Rv = voigt_rotation(R)
    rot = lambda C: np.einsum("ab,...bc,dc->...ad", Rv, C, Rv)
    q = data.q @ R.T
    if data.samples is not None:
        leak = None if data.leak_samples is None else rot(data.leak_samples)
        return CorrelationData.from_samples(q, rot(data.samples), box=data.box, leak_samples=leak)
    if data.leak is not None:
        raise ValueError("rotate_correlation_data: leak-corrected data need per-packing samples")
    return CorrelationData(q, rot(data.C), None, data.n_packings, None, data.box)
