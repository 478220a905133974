"""Screened vector-charge theory: the Debye-Hueckel equation derived, its Green's functions.

The supplement's appendix "Screening in Vector Charge Theory" starts from an "electrolyte"
of mobile vector charges answering a test charge.  Each step is derived here from the
appendix's field equations; ``derivations/derive_screening.py`` compares the printed lines.

1. Potential and Gauss's law (appendix): ``E_ij = -1/2 (d_i phi_j + d_j phi_i)``,
   ``d_i E_ij = rho_j``.
2. Energy of a charge in a potential.  Per Fourier mode ``E_ij E_ij^* = Re(phi^* . rho)``
   (:func:`debye_huckel`, ``energy_residual`` = 0), so the field energy is
   ``1/2 int E_ij E_ij = 1/2 int phi . rho`` and a test charge ``Q`` at potential ``phi``
   has energy ``+Q . phi``.
3. Boltzmann: carriers of vector charge ``Q`` and mean charge density ``<rho>``
   (neutralised by a fixed background) sit at density ``exp(-beta Q.phi)`` times the mean:
   ``rho_j = <rho_j> (exp(-beta Q.phi) - 1) ~ -beta <rho_j> Q_k phi_k``.
4. Gauss's law with 1.: ``d_i[d_i phi_j + d_j phi_i] = -2 rho_j`` (plus ``-2 Q^t_j delta``
   at a test charge); linearised and Fourier transformed (``d <-> -i q``)::

       [q^2 delta_jk + q_j q_k + kappa_jk] phi_k = 2 Q^t_j,   kappa_jk = 2 beta <rho_j> Q_k.

   ``j`` is the induced-charge (equation) index, ``k`` the potential index; the dyad is
   symmetric when ``<rho> || Q`` (one carrier species, ``<rho> = n Q``), and several
   species give ``kappa = 2 beta sum_s n_s Q^s Q^s^T`` (symmetric, positive semidefinite).
   Everything below takes any real ``kappa`` ``[d, d]``, symmetric or not.
5. Green's functions.  Potential: ``G^phi(q) = 2 [q^2 + q q + kappa]^{-1}`` (``[d, d]``;
   ``phi_j = G^phi_jk Q^t_k``); at ``kappa = 0`` it is the appendix's unscreened
   ``2/q^2 delta - q q/q^4``.  In a dielectric of any class the operator ``q^2 + q q`` is
   ``2 K(q)`` with ``K = T W T^T`` (vacuum ``W = R^{-1}``), the stress is
   ``Sigma = i W T^T phi`` (:mod:`vctg_theory.greens`, route 1) and::

       G^phi = 2 (2 K + kappa)^{-1},    G^sigma = i W T^T G^phi    ([n, d]),
       -i q_i G^sigma_ijk = delta_jk - kappa_jl G^phi_lk / 2     (test + induced charge).

   ``kappa -> 0`` (or ``|q|^2 >> |kappa|``) gives :func:`vctg_theory.green`.

Real space, isotropic ``kappa = k delta`` (closed form, :func:`isotropic_screened_potential`):
``G^phi/2 = delta Y_k + (1/k) d_i d_j (Y_{k/2} - Y_k)`` with ``Y_m`` the inverse transform of
``1/(q^2 + m)`` (3D ``exp(-sqrt(m) r)/(4 pi r)``, 2D ``K0(sqrt(m) r)/(2 pi)``; for ``m < 0``
the principal value ``cos(sqrt(-m) r)/(4 pi r)``, ``-Y0(sqrt(-m) r)/4``).  Any other
``kappa``: ``vctg_theory.screening_realspace`` (numerically exact angular integral).

A grain-scale length in the correlations (:func:`gradient_action_correlator`): the lowest
order local term ``ell^2 d_k Sigma^T M d_k Sigma`` gives ``C(q; Lambda^-1, ell) =
C(q; Lambda^-1) / (1 + ell^2 q^2)`` for every class and leaves the mean response unchanged;
:class:`GradientCorrelator` is its numpy model.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import numpy as np
import sympy as sp

from .codegen import cached_kernel, generate_source
from .correlators import projector_route
from .greens import laplace_kernels, vacuum_compliance
from .kernels import WARN_ERROR, AccuracyWarning, correlator
from .moduli import ModulusClass, moduli
from .potentials import position_symbols, q_symbols
from .stable import divergence_operator
from .voigt import R_weights, check_dim, divergence_matrix, voigt_pairs, voigt_size

__all__ = [
    "kappa_symbols",
    "screened_operator",
    "screened_potential_symbolic",
    "screened_green_symbolic",
    "DebyeHuckel",
    "debye_huckel",
    "yukawa",
    "isotropic_radial",
    "isotropic_screened_potential",
    "isotropic_screened_stress",
    "real_space_operator",
    "check_kappa",
    "ScreenedKernel",
    "screened_potential_green",
    "screened_green",
    "gradient_action_correlator",
    "GradientCorrelator",
    "gradient_correlator",
]

AXES = "xyz"
POLE_TOL = 1e-13  # |det kappa| / ||kappa||^d below this: kappa is singular
STABLE_SWITCH = 1e-10  # estimated error of the generated adjugate form above which LU takes over


# --------------------------------------------------------------------------------------
# q space, symbolic
# --------------------------------------------------------------------------------------
def kappa_symbols(dim: int) -> sp.Matrix:
    """A general (non-symmetric) screening tensor of real symbols ``kap_xx, kap_xy, ...``
    ``[d, d]``, row = equation (induced charge) index, column = potential index."""
    dim = check_dim(dim)
    return sp.Matrix(dim, dim, lambda j, k: sp.Symbol(f"kap_{AXES[j]}{AXES[k]}", real=True))


def screened_operator(W: sp.Matrix, dim: int, kappa: sp.Matrix | None = None, q=None) -> sp.Matrix:
    """``L(q) = 2 T W T^T + kappa`` ``[d, d]`` (vacuum: ``q^2 delta + q q + kappa``)."""
    q = q_symbols(dim) if q is None else q
    kappa = kappa_symbols(dim) if kappa is None else sp.Matrix(kappa)
    T = divergence_matrix(q)
    return (2 * T * W * T.T + kappa).applyfunc(sp.expand)


def screened_potential_symbolic(
    W: sp.Matrix, dim: int, kappa: sp.Matrix | None = None
) -> sp.Matrix:
    """``G^phi(q) = 2 L(q)^{-1}`` ``[d, d]`` as adjugate over determinant (uncancelled)."""
    L = screened_operator(W, dim, kappa)
    return 2 * L.adjugate() / L.det(method="berkowitz")


def screened_green_symbolic(W: sp.Matrix, dim: int, kappa: sp.Matrix | None = None) -> sp.Matrix:
    """``G^sigma(q) = i W T^T G^phi(q)`` ``[n, d]`` (uncancelled)."""
    T = divergence_matrix(q_symbols(dim))
    return sp.I * W * T.T * screened_potential_symbolic(W, dim, kappa)


# --------------------------------------------------------------------------------------
# the linearised Debye-Hueckel equation, derived
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DebyeHuckel:
    """Steps 1-4 of the module docstring as sympy objects (``d`` = dimension).

    ``phi`` potential functions of ``x``; ``E`` ``[d, d]``; ``energy_residual`` (must be 0:
    ``E_ij E_ij^* - Re(phi^* . rho)`` per Fourier mode); ``divergence`` the left side
    ``d_i[d_i phi_j + d_j phi_i]`` ``[d]``; ``gauss_factor`` ``c`` in that side ``= -c rho_j``
    (derived 2); ``rho_induced`` ``[d]`` (nonlinear Boltzmann); ``rhs_linear`` ``[d]`` the
    right side to first order in ``phi``; ``fourier_operator`` ``[d, d]`` (acting on plane-wave
    amplitudes, the equation reads ``fourier_operator c = 0`` away from the test charge);
    ``kappa`` ``[d, d]``; symbols ``beta``, ``Q`` and ``rho_bar`` (``<rho>``).
    """

    dim: int
    x: tuple
    phi: tuple
    E: sp.Matrix
    energy_residual: sp.Expr
    divergence: sp.Matrix
    gauss_factor: sp.Expr
    rho_induced: sp.Matrix
    rhs_nonlinear: sp.Matrix
    rhs_linear: sp.Matrix
    fourier_operator: sp.Matrix
    kappa: sp.Matrix
    beta: sp.Symbol
    Q: sp.Matrix
    rho_bar: sp.Matrix


def debye_huckel(dim: int) -> DebyeHuckel:
    """Derive the vector-charge Debye-Hueckel equation (module docstring, steps 1-4)."""
    dim = check_dim(dim)
    x = position_symbols(dim)
    phi = tuple(sp.Function(f"phi_{AXES[j]}")(*x) for j in range(dim))
    E = sp.Matrix(dim, dim, lambda i, j: -(sp.diff(phi[j], x[i]) + sp.diff(phi[i], x[j])) / 2)
    gauss = sp.Matrix(
        [sum(sp.diff(E[i, j], x[i]) for i in range(dim)) for j in range(dim)]
    )  # = rho_j
    divergence = sp.Matrix(
        [
            sum(sp.diff(sp.diff(phi[j], x[i]) + sp.diff(phi[i], x[j]), x[i]) for i in range(dim))
            for j in range(dim)
        ]
    )
    gauss_factor = sp.cancel(-(divergence[0] / gauss[0]))

    # energy: one Fourier mode phi = (a + i b) e^{-i q.x}, d <-> -i q
    q = q_symbols(dim)
    a = sp.symbols(f"a_0:{dim}", real=True)
    b = sp.symbols(f"b_0:{dim}", real=True)
    c = [a[j] + sp.I * b[j] for j in range(dim)]
    Eq = sp.Matrix(dim, dim, lambda i, j: sp.I / 2 * (q[i] * c[j] + q[j] * c[i]))
    rho_q = [sum(-sp.I * q[i] * Eq[i, j] for i in range(dim)) for j in range(dim)]
    e2 = sum(Eq[i, j] * sp.conjugate(Eq[i, j]) for i in range(dim) for j in range(dim))
    coupling = sp.re(sum(sp.conjugate(c[j]) * rho_q[j] for j in range(dim)))
    energy_residual = sp.expand(sp.expand(e2) - sp.expand(coupling))

    beta = sp.Symbol("beta", positive=True)
    Q = sp.Matrix([sp.Symbol(f"Q_{AXES[j]}", real=True) for j in range(dim)])
    rho_bar = sp.Matrix([sp.Symbol(f"rhobar_{AXES[j]}", real=True) for j in range(dim)])
    energy = sum(Q[k] * phi[k] for k in range(dim))  # +Q.phi (step 2)
    rho_induced = rho_bar * (sp.exp(-beta * energy) - 1)
    rhs_nonlinear = -gauss_factor * rho_induced
    eps = sp.Symbol("epsilon")
    # first order in phi: f(0) + f'(0) along phi -> eps phi (a Taylor step, not a series call)
    rhs_linear = rhs_nonlinear.applyfunc(
        lambda e: sp.expand(
            sum(sp.diff(e.subs({p: eps * p for p in phi}), eps, n).subs(eps, 0) for n in (0, 1))
        )
    )

    # plane wave phi_k = c_k exp(-i q.x): each d_a -> -i q_a, so (divergence - rhs) = -(O c) e^{..}
    cs = sp.symbols(f"c_0:{dim}")
    resid = [_plane_wave(divergence[j] - rhs_linear[j], phi, cs, x, q) for j in range(dim)]
    O = sp.Matrix(dim, dim, lambda j, k: sp.expand(-resid[j]).coeff(cs[k]))
    q2 = sum(v**2 for v in q)
    kappa = (O - (q2 * sp.eye(dim) + sp.Matrix(q) * sp.Matrix(q).T)).applyfunc(sp.expand)
    return DebyeHuckel(
        dim,
        x,
        phi,
        E,
        energy_residual,
        divergence,
        gauss_factor,
        rho_induced,
        rhs_nonlinear,
        rhs_linear,
        O,
        kappa,
        beta,
        Q,
        rho_bar,
    )


def _plane_wave(expr: sp.Expr, phi, cs, x, q) -> sp.Expr:
    """``expr`` (linear in ``phi`` and its derivatives) on ``phi_k = c_k exp(-i q.x)``,
    divided by the exponential: ``d_a -> -i q_a``."""
    sub = {}
    for der in expr.atoms(sp.Derivative):
        k = phi.index(der.expr)
        factor = sp.Mul(*[(-sp.I * q[x.index(v)]) ** n for v, n in der.variable_count])
        sub[der] = factor * cs[k]
    out = sp.expand(expr.subs(sub).subs({phi[k]: cs[k] for k in range(len(phi))}))
    if out.free_symbols & set(x):
        raise RuntimeError(
            "plane-wave substitution left position dependence: not constant-coefficient"
        )
    return out


# --------------------------------------------------------------------------------------
# real space, isotropic kappa: closed forms
# --------------------------------------------------------------------------------------
def yukawa(dim: int, m, r: sp.Symbol) -> sp.Expr:
    """Inverse transform of ``1/(q^2 + m)`` as a function of ``r`` (``m`` a sympy number or
    expression of known sign): ``-lap Y + m Y = delta``.  ``m < 0``: the principal value
    (real standing wave); ``m = 0``: the harmonic kernel of
    :func:`~vctg_theory.greens.laplace_kernels`."""
    dim = check_dim(dim)
    m = sp.sympify(m)
    if m.is_zero:
        r0, g2, _ = laplace_kernels(dim)
        return g2.subs(r0, r)
    if m.is_positive:
        k = sp.sqrt(m)
        return sp.exp(-k * r) / (4 * sp.pi * r) if dim == 3 else sp.besselk(0, k * r) / (2 * sp.pi)
    if m.is_negative:
        k = sp.sqrt(-m)
        return sp.cos(k * r) / (4 * sp.pi * r) if dim == 3 else -sp.bessely(0, k * r) / 4
    raise ValueError(f"m must have a known sign, got {m!r}")


def _isotropic_symbol(dim: int, kap: sp.Expr):
    """``(a(p), b(p))`` with ``[q^2 + q q + kap delta]^{-1} = a delta + b q q``, ``p = q^2``,
    read off the symbolic inverse (and checked to have that form)."""
    q = q_symbols(dim)
    p = sp.Symbol("p", positive=True)
    Linv = screened_operator(vacuum_compliance(dim), dim, kap * sp.eye(dim)).inv()
    b = sp.cancel(Linv[0, 1] / (q[0] * q[1]))
    a = sp.cancel(Linv[0, 0] - b * q[0] ** 2)
    qq = sp.Matrix(q) * sp.Matrix(q).T
    if (Linv - a * sp.eye(dim) - b * qq).applyfunc(sp.cancel) != sp.zeros(dim, dim):
        raise RuntimeError("isotropic inverse is not of the form a delta + b q q")
    q2 = sum(v**2 for v in q)
    to_p = lambda e: sp.cancel(e.subs(q[0], sp.sqrt(p - q2 + q[0] ** 2)))
    return p, to_p(a), to_p(b)


def _transform_partial_fractions(dim: int, f: sp.Expr, p: sp.Symbol, r: sp.Symbol) -> sp.Expr:
    """Inverse transform of a rational ``f(p = q^2)`` with simple poles, term by term."""
    out = 0
    for term in sp.Add.make_args(sp.apart(sp.together(f), p)):
        num, den = sp.fraction(sp.factor(term))
        poly = sp.Poly(den, p)
        if poly.degree() != 1:
            raise RuntimeError(f"unexpected partial fraction {term}")
        c1, c0 = poly.all_coeffs()
        out += (num / c1) * yukawa(dim, sp.simplify(c0 / c1), r)
    return out


@functools.cache
def isotropic_radial(dim: int, sign: int = 1):
    """``(A, B, r, kappa0)``: for ``kappa = sign * kappa0 * delta`` (``kappa0 > 0``),
    ``[q^2 + q q + kappa]^{-1} <-> delta_jk A(r) - d_j d_k B(r)``, derived from the symbolic
    inverse by partial fractions in ``q^2`` (``q_j q_k <-> -d_j d_k``); ``sign = -1`` is the
    principal value."""
    dim = check_dim(dim)
    if sign not in (1, -1):
        raise ValueError(f"sign must be +1 or -1, got {sign!r}")
    k0 = sp.Symbol("kappa0", positive=True)
    p, a, b = _isotropic_symbol(dim, sign * k0)
    r = sp.Symbol("r", positive=True)
    return (
        _transform_partial_fractions(dim, a, p, r),
        _transform_partial_fractions(dim, b, p, r),
        r,
        k0,
    )


def isotropic_screened_potential(dim: int, sign: int = 1):
    """Closed-form ``G^phi_jk(x) = 2 (delta_jk A - d_j d_k B)`` ``[d, d]`` for
    ``kappa = sign * kappa0 * delta`` (:func:`isotropic_radial`); returns ``(G, x, kappa0)``."""
    A, B, r, k0 = isotropic_radial(dim, sign)
    x = position_symbols(dim)
    rr = sp.sqrt(sum(v**2 for v in x))
    A, B = A.subs(r, rr), B.subs(r, rr)
    G = sp.Matrix(dim, dim, lambda j, k: 2 * ((A if j == k else 0) - sp.diff(B, x[j], x[k])))
    return G, x, k0


def isotropic_screened_stress(dim: int, sign: int = 1):
    """Closed-form stress response ``[n, d]``: ``sigma_ij = -1/2 (d_i G^phi_jk + d_j G^phi_ik)``
    (vacuum), with ``(G, x, kappa0)`` as in :func:`isotropic_screened_potential`."""
    G, x, k0 = isotropic_screened_potential(dim, sign)
    pairs = voigt_pairs(dim)
    S = sp.Matrix(
        len(pairs),
        dim,
        lambda a, k: (
            -(
                sp.diff(G[pairs[a][1], k], x[pairs[a][0]])
                + sp.diff(G[pairs[a][0], k], x[pairs[a][1]])
            )
            / 2
        ),
    )
    return S, x, k0


def real_space_operator(G: sp.Matrix, kappa: sp.Matrix, x) -> sp.Matrix:
    """``(-lap delta_jl - d_j d_l + kappa_jl) G_lk / 2`` ``[d, d]``: zero away from the origin
    for the potential Green's function (whose source is ``delta_jk delta(x)``)."""
    d = len(x)
    lap = lambda e: sum(sp.diff(e, v, 2) for v in x)
    return sp.Matrix(
        d,
        d,
        lambda j, k: (
            (
                -lap(G[j, k])
                - sum(sp.diff(G[l, k], x[j], x[l]) for l in range(d))
                + sum(kappa[j, l] * G[l, k] for l in range(d))
            )
            / 2
        ),
    )


# --------------------------------------------------------------------------------------
# generated kernels
# --------------------------------------------------------------------------------------
def check_kappa(kappa, dim: int) -> np.ndarray:
    """``kappa`` as a float64 ``[d, d]`` array, or ``ValueError`` naming it."""
    dim = check_dim(dim)
    arr = np.asarray(kappa)
    if arr.shape != (dim, dim):
        raise ValueError(
            f"kappa must be a real [{dim}, {dim}] matrix in {dim}D (isotropic: "
            f"k * np.eye({dim})), got shape {arr.shape}"
        )
    if np.iscomplexobj(arr) or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"kappa must be real, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"kappa must be finite, got {arr.tolist()}")
    return arr


def _structured(W: sp.Matrix, dim: int, kappa: sp.Matrix, what: str):
    """``(stages, matrix)``: ``l = 2 T W T^T + kappa``, its adjugate and determinant, then
    ``g = 2 adj/det`` (potential) or ``(W T^T) g`` (stress / i)."""
    T = divergence_matrix(q_symbols(dim))
    Lx = (2 * T * W * T.T + kappa).applyfunc(sp.expand)
    stages = []
    l = sp.Matrix(dim, dim, lambda j, k: sp.Symbol(f"l{j}{k}"))
    stages += [(l[j, k], Lx[j, k]) for j in range(dim) for k in range(dim)]
    adj = l.adjugate()
    a = sp.Matrix(dim, dim, lambda j, k: sp.Symbol(f"a{j}{k}"))
    stages += [(a[j, k], sp.expand(adj[j, k])) for j in range(dim) for k in range(dim)]
    det, inv_det = sp.Symbol("det"), sp.Symbol("inv_det")
    stages += [(det, sp.expand(sum(l[0, k] * a[k, 0] for k in range(dim)))), (inv_det, 1 / det)]
    g = sp.Matrix(dim, dim, lambda j, k: sp.Symbol(f"g{j}{k}"))
    stages += [(g[j, k], 2 * a[j, k] * inv_det) for j in range(dim) for k in range(dim)]
    if what == "potential":
        return stages, g
    V = (W * T.T).applyfunc(sp.expand)
    return stages, (V * g).applyfunc(sp.expand)


class ScreenedKernel:
    """Generated kernel of the screened potential (``what='potential'``, ``[..., d, d]`` real)
    or stress response (``'stress'``, complex ``[..., n, d]``, ``sigma_a = G_ak f_k``).

    ``K(q, kappa, **values)``: ``q`` ``[..., d]`` (1/L), ``kappa`` ``[d, d]`` (1/L^2), class
    parameters by name.  ``q = 0`` is defined when ``kappa`` is invertible (``G^phi = 2
    kappa^{-1}``, ``G^sigma = 0``); there with a singular ``kappa``, and on a real pole of an
    indefinite ``kappa``, the call raises ``ValueError`` naming ``q``.  Points where the
    generated adjugate form would lose digits are evaluated by an LU solve instead;
    ``last_method`` (``'generated'``, ``'stable'``, ``'mixed'``) and ``last_error_bound``
    record what a call did, and an estimated error above ``kernels.WARN_ERROR`` warns
    (:class:`~vctg_theory.kernels.AccuracyWarning`).
    """

    def __init__(self, m: ModulusClass, what: str):
        if what not in ("potential", "stress"):
            raise ValueError(f"what must be 'potential' or 'stress', got {what!r}")
        self.m, self.what = m, what
        # no major symmetry: evaluate the general symmetric class at the numeric W
        self._via_w = not m.major_symmetric
        self._target = moduli("general", m.dim) if self._via_w else m
        self._fn = None
        self.source = None

    def _build(self):
        t = self._target
        kap = kappa_symbols(t.dim)
        params = tuple(t.symbols) + tuple(kap)
        form = (
            "2 (2 T W T^T + kappa)^-1"
            if self.what == "potential"
            else "W T^T 2 (2 T W T^T + kappa)^-1 (times i)"
        )
        desc = (
            f"screened {self.what} Green's function of class {t.name!r} ({t.dim}D): {form}"
            f", W = Lambda^-1 R^-1, Lambda^-1 = {list(t.matrix)}, kappa = {list(kap)}"
        )

        def builder():
            stages, expr = _structured(t.compliance, t.dim, kap, self.what)
            return generate_source(expr, q_symbols(t.dim), params, "kernel", desc, stages)

        key = f"screened|{self.what}|{t.dim}|{sp.srepr(t.matrix)}|{t.params}"
        self._fn, self.source = cached_kernel(key, builder)

    def _args(self, values: dict):
        W = self.m.effective_compliance(**values)
        if self._via_w:
            w = R_weights(self.m.dim)
            n = voigt_size(self.m.dim)
            return [W[a, b] * w[b] for a in range(n) for b in range(a, n)], W
        return [float(values[p]) for p in self.m.params], W

    def __call__(self, q, kappa, **values):
        dim = self.m.dim
        q = np.asarray(q, dtype=float)
        if q.ndim < 1 or q.shape[-1] != dim:
            raise ValueError(f"q must have shape (..., {dim}) for a {dim}D class, got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q must be finite")
        kap = check_kappa(kappa, dim)
        args, W = self._args(values)
        T = divergence_operator(q)
        L = 2 * np.einsum("...ja,ab,...kb->...jk", T, W, T) + kap
        det = np.linalg.det(L)
        kap_singular = abs(np.linalg.det(kap)) <= POLE_TOL * np.linalg.norm(kap) ** dim
        bad = (det == 0) | ~np.isfinite(det) | (kap_singular & ~np.any(q != 0, axis=-1))
        if np.any(bad):
            q0 = q[bad][0]
            why = (
                "q = 0 with a singular kappa (no screening of some charge component)"
                if not np.any(q0)
                else "a real pole (kappa is not positive definite)"
            )
            raise ValueError(
                f"q: the screened Green's function is undefined at {int(bad.sum())} "
                f"point(s), first q = {q0.tolist()}: det(2 T W T^T + kappa) = 0, {why}"
            )
        if self._fn is None:
            self._build()
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            out = self._fn(q, *args, *kap.ravel())
        # The adjugate expansion loses ~eps ||L||^d / |det L| (a singular kappa at small q:
        # det ~ q^4 in 3D): hand those points to an LU solve (~eps cond(L)), as kernels.py
        # hands the projector over to the stable route.
        eps = np.finfo(float).eps
        adj_err = 10 * eps * np.linalg.norm(L, axis=(-2, -1)) ** dim / np.abs(det)
        hand = adj_err > STABLE_SWITCH
        bound = float(adj_err[~hand].max()) if np.any(~hand) else 0.0
        if np.any(hand):
            Gp = 2 * np.linalg.solve(L[hand], np.broadcast_to(np.eye(dim), L[hand].shape))
            out[hand] = (
                Gp if self.what == "potential" else np.einsum("ab,nkb,nkl->nal", W, T[hand], Gp)
            )
            bound = max(bound, float((10 * eps * np.linalg.cond(L[hand])).max()))
        self.last_method = (
            "generated" if not np.any(hand) else ("stable" if np.all(hand) else "mixed")
        )
        self.last_error_bound = bound
        if bound > WARN_ERROR:
            warnings.warn(
                f"{self!r}: estimated relative error {bound:.1e} (L = 2 T W T^T + kappa "
                "nearly singular: q far below the screening scale of a singular kappa, "
                "or next to a real pole)",
                AccuracyWarning,
                stacklevel=2,
            )
        return out if self.what == "potential" else 1j * out

    def __repr__(self):
        return f"ScreenedKernel({self.what}, {self.m!r})"


def screened_potential_green(m: ModulusClass) -> ScreenedKernel:
    """``G^phi(q, kappa, **values)`` ``[..., d, d]``: ``phi_j = G^phi_jk Q_k`` for a test
    charge (force) ``Q``; ``2 (q^2 + q q + kappa)^{-1}`` in vacuum."""
    return ScreenedKernel(m, "potential")


def screened_green(m: ModulusClass) -> ScreenedKernel:
    """``G^sigma(q, kappa, **values)`` complex ``[..., n, d]``: mean stress response to a
    force density in the screened medium; ``kappa = 0`` gives :func:`~vctg_theory.green`."""
    return ScreenedKernel(m, "stress")


# --------------------------------------------------------------------------------------
# a grain-scale length in the correlations
# --------------------------------------------------------------------------------------
def gradient_action_correlator(W: sp.Matrix, dim: int, ell: sp.Symbol | None = None) -> sp.Matrix:
    """Correlator of the action with the lowest-order length term, ``S = sum_q Sigma^T M
    (1 + ell^2 q^2) Sigma`` (real space ``M -> M (1 - ell^2 lap)``, i.e. ``+ ell^2
    d_k Sigma^T M d_k Sigma``), on Gauss's law: the projector route with ``W / (1 + ell^2 q^2)``
    (uncancelled ``[n, n]``).

    Why this term: a local correction is analytic in ``q``; ``O(q)`` is odd under parity (and
    not real), so ``O(q^2)`` is the lowest order.  On the constraint surface ``T Sigma = 0``
    every ``O(q^2)`` term built on the divergence vanishes; of the rest, ``ell^2 q^2 M`` is the
    one that exists for every class without a new tensor, keeps the class's symmetry and adds
    exactly one length.  Its consequences (tests): ``C = C_0(q/|q|) / (1 + ell^2 q^2)`` and an
    ``ell``-independent mean response, so ``ell`` is seen in correlations only.
    """
    q = q_symbols(dim)
    ell = sp.Symbol("ell", nonnegative=True) if ell is None else ell
    return projector_route(W / (1 + ell**2 * sum(v**2 for v in q)), dim, simplify=False)


class GradientCorrelator:
    """``C(q, ell, **values)`` ``[..., n, n]``: :func:`~vctg_theory.correlator` times
    ``1 / (1 + ell^2 |q|^2)`` (:func:`gradient_action_correlator`; ``ell`` in units of L,
    ``ell = 0`` is today's correlator exactly).  A pure numpy model for the fit layer."""

    def __init__(self, m: ModulusClass, form: str = "auto"):
        self.m = m
        self._C = correlator(m, form)

    def __call__(self, q, ell, **values):
        ell_arr = np.asarray(ell)
        if (
            ell_arr.ndim != 0
            or not np.isfinite(ell_arr)
            or np.iscomplexobj(ell_arr)
            or float(ell_arr) < 0
        ):
            raise ValueError(
                f"ell must be a finite real scalar >= 0 (a length, units of L), got {ell!r}"
            )
        q = np.asarray(q, dtype=float)
        C = self._C(q, **values)
        return C / (1 + float(ell_arr) ** 2 * (q * q).sum(-1))[..., None, None]

    def __repr__(self):
        return f"GradientCorrelator({self.m!r})"


def gradient_correlator(m: ModulusClass, form: str = "auto") -> GradientCorrelator:
    """``C(q; Lambda^-1, ell)`` for class ``m`` (see :class:`GradientCorrelator`)."""
    return GradientCorrelator(m, form)
