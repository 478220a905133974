"""Public numeric API: correlator(m), green(m), pressure_correlation(m).

Which symbolic form a kernel is generated from (``form``):

* ``'closed'`` — the fully cancelled rational closed form.  In 2D this is the Airy form
  ``C = det(W) A A^T / (A^T adj(W) A)`` (a positive-definite quadratic form in the
  denominator, monomials in the numerator: no cancellation anywhere, so it is accurate
  entry by entry).  In 3D it is the cancelled projector, affordable for small classes.
* ``'projector'`` — the structured gauge-free expression
  ``W - W T^T adj(K) T W / det K`` with ``K = T W T^T``, evaluated block by block on
  stacked arrays (:func:`vctg_theory.codegen.generate_projector_source`).
  ``K/|q|^2`` has a condition number bounded by that of ``W`` for every direction, so
  the matrix is accurate to ~1e-15 relative to its norm everywhere, including on and
  near the coordinate planes where the Morera and Maxwell gauges degenerate (the
  numerically inverted gauge-fixed ``B(q)`` loses all digits there; see the tests).
* ``'auto'`` — closed in 2D and for the 3D isotropic class, else projector (always
  projector for classes with non-polynomial entries, e.g. a rotation angle).

Near incompressibility (``nu -> 1/2``) ``W`` has a huge eigenvalue and the projector's
subtraction loses ``~cond(W)^2 eps``: a call then switches to the stable action-matrix
route of :mod:`vctg_theory.stable` (``~cond(W) eps``, the conditioning of the problem
itself) and records ``last_method`` / ``last_error_bound``; an estimated error above
``WARN_ERROR`` raises an :class:`AccuracyWarning` — never a silent loss of digits.

Kernels are generated only when first asked for, then cached (memory and disk).
"""

from __future__ import annotations

import warnings

import numpy as np
import sympy as sp

from .codegen import cached_kernel, generate_projector_source, generate_source
from .correlators import pressure_correlation as _pressure_sym
from .correlators import projector_route
from .greens import green_projector
from .moduli import ModulusClass, moduli
from .potentials import potential_map, q_symbols
from .stable import stable_correlator, stable_green
from .voigt import R_weights, divergence_matrix, voigt_size

__all__ = [
    "correlator",
    "green",
    "pressure_correlation",
    "Kernel",
    "symbolic_correlator",
    "symbolic_green",
    "AccuracyWarning",
]

FORMS = ("auto", "closed", "projector")
COND_SWITCH = 100.0  # above this cond(W) the projector kernel hands over to the stable route
WARN_ERROR = 1e-8  # estimated relative error above which a call warns


class AccuracyWarning(RuntimeWarning):
    """The moduli are so ill-conditioned that the result has lost many digits."""


def _resolve_form(m: ModulusClass, form: str) -> str:
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    if form != "auto":
        return form
    if not all(e.is_polynomial(*m.symbols) for e in m.matrix):
        # e.g. a rotation angle parameter: cancelling trigonometric rational forms is
        # slow and buys nothing; the structured projector is exact in the angle
        return "projector"
    # 3D: only the isotropic closed form is cheap (~4 s of sympy); the cubic one costs
    # 12-140 s (PYTHONHASHSEED dependent) and is no more accurate than the projector,
    # which hands over to the stable route above cond(W) = 100 (same 10 cond eps bound)
    return "closed" if (m.dim == 2 or m.name == "isotropic") else "projector"


def symbolic_correlator(m: ModulusClass, form: str = "closed") -> sp.Matrix:
    """Symbolic ``C(q)`` ``[n, n]`` of a major-symmetric class (``q_symbols`` and the
    class's parameter symbols)."""
    W = m.compliance
    if form == "projector":
        return projector_route(W, m.dim, simplify=False)
    if m.dim == 2:
        A = potential_map(2)
        denom = sp.expand((A.T * W.adjugate() * A)[0, 0])
        detW = sp.factor(W.det())
        return (A * A.T).applyfunc(lambda e: sp.factor(sp.cancel(e * detW / denom)))
    return projector_route(W, m.dim, simplify=True)


def symbolic_green(m: ModulusClass, form: str = "closed") -> sp.Matrix:
    """Symbolic ``G(q)`` ``[n, d]`` (complex, ``i`` times a real rational matrix)."""
    return green_projector(m.compliance, m.dim, simplify=(form != "projector"))


class Kernel:
    """A generated numpy kernel for one class and one quantity.

    ``K(q, **values)``: ``q`` ``[..., d]`` (any batch shape, units 1/L), parameter values
    by name -> ``[..., rows, cols]`` float64 (complex128 for the Green's function).
    Values at ``q = 0`` (the pinch point) are NaN.
    """

    def __init__(self, m: ModulusClass, what: str, form: str = "auto"):
        if what not in ("correlator", "green"):
            raise ValueError(f"what must be 'correlator' or 'green', got {what!r}")
        self.m, self.what = m, what
        self.form = _resolve_form(m, form)
        # A class without major symmetry is evaluated through the general symmetric
        # kernel on its numerically formed effective compliance W.
        self._via_w = not m.major_symmetric
        self._target = moduli("general", m.dim) if self._via_w else m
        if self._via_w and form == "auto":
            self.form = "projector" if m.dim == 3 else "closed"
        self._fn = None
        self.source = None

    @property
    def cache_key(self) -> str:
        """What identifies the generated source (quantity, form, class matrix); the cache
        adds the sympy/codegen versions and the derivation-source hash."""
        t = self._target
        return f"{self.what}|{self.form}|{t.dim}|{sp.srepr(t.matrix)}|{t.params}"

    def regenerate(self) -> str:
        """The kernel source generated afresh from the symbolic layer (no cache read or
        written)."""
        t = self._target
        qs = q_symbols(t.dim)
        desc = (
            f"{self.what} of class {t.name!r} ({t.dim}D), form {self.form!r}, "
            f"Lambda^-1 = {list(t.matrix)}"
        )
        if self.form == "projector":
            return generate_projector_source(
                t.compliance, divergence_matrix(qs), qs, t.symbols, self.what, "kernel", desc
            )
        if self.what == "correlator":
            expr = symbolic_correlator(t, "closed")
        else:  # G = i * (real rational matrix); generate the real factor
            expr = (symbolic_green(t, "closed") / sp.I).applyfunc(sp.cancel)
        return generate_source(expr, qs, t.symbols, "kernel", desc)

    def _build(self):
        self._fn, self.source = cached_kernel(self.cache_key, self.regenerate)

    def _args(self, values: dict):
        """(kernel arguments, W) for parameter ``values`` (names and positivity checked)."""
        W = self.m.effective_compliance(**values)
        if self._via_w:
            w = R_weights(self.m.dim)
            n = voigt_size(self.m.dim)
            # general symmetric class: W = L R^{-1}  =>  L_ab = W_ab R_b  (upper triangle)
            return [W[a, b] * w[b] for a in range(n) for b in range(a, n)], W
        return [float(values[p]) for p in self.m.params], W

    def method_for(self, **values) -> tuple[str, float]:
        """``(method, estimated max relative error)`` that a call with ``values`` uses.

        The generated projector loses ~``cond(W)^2 eps``; above ``cond(W) = 100`` the
        call switches to the stable M-route (``vctg_theory.stable``, ~``cond(W) eps``).
        Isotropic closed forms cancel ``lambda`` symbolically and stay at ~``eps``.
        """
        W = self._args(values)[1]
        return self._method(W)

    def _method(self, W) -> tuple[str, float]:
        eps = np.finfo(float).eps
        cond = np.linalg.cond(W)
        if self.form == "closed":
            return "closed", (10 * eps if self.m.name == "isotropic" else 10 * cond * eps)
        if cond > COND_SWITCH:
            return "stable", 10 * cond * eps
        return "projector", 10 * cond**2 * eps

    def __call__(self, q, **values):
        q = np.asarray(q, dtype=float)
        if q.ndim < 1 or q.shape[-1] != self.m.dim:
            raise ValueError(
                f"q must have shape (..., {self.m.dim}) for a {self.m.dim}D class, got {q.shape}"
            )
        args, W = self._args(values)
        method, bound = self._method(W)
        self.last_method, self.last_error_bound = method, bound
        if bound > WARN_ERROR:
            warnings.warn(
                f"{self!r} at {values}: estimated relative error {bound:.1e} "
                f"(cond(W) = {np.linalg.cond(W):.2e}; the moduli are near incompressibility "
                "or loss of positive definiteness)",
                AccuracyWarning,
                stacklevel=2,
            )
        with np.errstate(divide="ignore", invalid="ignore"):
            if method == "stable":
                M = np.linalg.inv(W)
                M = 0.5 * (M + M.T)
                out = stable_correlator(q, M) if self.what == "correlator" else stable_green(q, M)
            else:
                if self._fn is None:
                    self._build()
                if self.what == "green":
                    # the kernel writes the real factor straight into the imaginary part
                    n = voigt_size(self.m.dim)
                    out = np.zeros(q.shape[:-1] + (n, self.m.dim), dtype=complex)
                    self._fn(q, *args, out=out.reshape(-1, n, self.m.dim).imag)
                else:
                    out = self._fn(q, *args)
        zero = ~q.any(axis=-1)
        if np.any(zero):
            out[zero] = np.nan
        return out

    def __repr__(self):
        return f"Kernel({self.what}, {self.m!r}, form={self.form!r})"


def correlator(m: ModulusClass, form: str = "auto") -> Kernel:
    """``C(q, **values)`` -> ``[..., n, n]``: Voigt ``<dSigma_a(q) dSigma_b(-q)>`` in the
    paper's normalisation (2D isotropic: ``C_xxxx = 4 K_2D sin^4 theta``)."""
    return Kernel(m, "correlator", form)


def green(m: ModulusClass, form: str = "auto") -> Kernel:
    """``G(q, **values)`` -> complex ``[..., n, d]`` with ``sigma_a(q) = G_ak(q) f_k(q)``
    and ``-i q_i G_ijk(q) = delta_jk``."""
    return Kernel(m, "green", form)


def pressure_correlation(m: ModulusClass) -> sp.Expr:
    """``<dP(q) dP(-q)>`` as a sympy expression (``K_2D``, ``K_3D`` for isotropic
    classes; direction dependent in general)."""
    if not m.major_symmetric:
        raise ValueError(
            f"class {m.name!r} has no major symmetry: its pressure correlator has no "
            "compact closed form; evaluate p^T C(q) p with correlator(m) numerically"
        )
    return _pressure_sym(m)
