"""Real-space screened Green's functions for any kappa: an exact angular-integral form.

Vacuum (``Lambda^{-1} = 1``, the appendix's setting), potential normalisation of
:mod:`vctg_theory.screening`: ``G^phi = 2 G^L`` with ``G^L(q) = (q^2 + q q + kappa)^{-1}``.

Along a direction ``u = q/|q|`` the operator is ``q^2 A(u) + kappa`` with ``A = 1 + u u``,
so ``G^L(q u) = sum_n R_n(u) / (q^2 + mu_n(u))``: ``mu_n`` the eigenvalues of
``A^{-1} kappa`` and ``R_n`` its spectral projectors times ``A^{-1}`` (``sum_n R_n = A^{-1}``).
Each pole's radial integral is elementary (pairing ``u`` with ``-u``; ``s = r . u``):

* 3D: ``int_0^inf q^2 cos(q s)/(q^2 + mu) dq = pi delta(s) - (pi/2) sqrt(mu) exp(-sqrt(mu)|s|)``;
  the delta term is the unscreened ``(3 delta + rhat rhat)/(16 pi r)``, and
  ``G^L = G^L_0 - 1/(16 pi^2) int_{S^2} sum_n R_n sqrt(mu_n) exp(-sqrt(mu_n) |s|) du``.
* 2D: ``int_0^inf q cos(q s)/(q^2 + mu) dq = -1/2 [e^{-z} Ei(z) - e^{z} E1(z)]``,
  ``z = sqrt(mu)|s|``; written as ``-gamma - ln|s| + D(mu, |s|)``, the first part gives the
  unscreened ``(-3 ln r delta + rhat rhat)/(8 pi) + c0 delta`` with
  ``c0 = (6 ln 2 - 6 gamma - 1)/(16 pi)`` (the angular average of ``A^{-1} ln|cos|``), and
  ``G^L = G^L_0 + 1/(4 pi^2) int_0^{2 pi} sum_n R_n D(mu_n, |s|) dtheta``.

``sqrt`` is the principal root; a real ``mu < 0`` (``kappa`` not positive definite) puts a
pole on the real axis and the result is its principal value (the real part).  Exact zero
modes (singular ``kappa``, e.g. the rank-one dyad) stay unscreened; in 2D their logarithm
then has the unit length as its scale (the potential of an unscreened 2D charge is defined
up to a constant).  Gradients differentiate under the integral (``d/ds``).

Quadrature (checked): adaptive 10-point Gauss-Legendre panels in ``u . rhat`` (3D; the
azimuth by the trapezoid rule, checked against every other node) or in the angle (2D;
graded towards ``s = 0``, folded about principal-value crossings of a rank-one ``kappa``),
each panel bisected until it agrees with its halves to ``TOL`` of the unscreened potential.
"""

from __future__ import annotations

import warnings
from functools import cache
from typing import cast

import numpy as np
import scipy.special as sc
import sympy as sp
from scipy.optimize import brentq

from .greens import laplace_kernels
from .kernels import WARN_ERROR, AccuracyWarning
from .potentials import position_symbols
from .screening import check_kappa
from .voigt import check_dim, voigt_pairs

__all__ = ["ScreenedGreenRealSpace", "radial_pole_2d", "unscreened_potential_real"]

EULER = float(np.euler_gamma)
C0_2D = (6 * np.log(2) - 6 * EULER - 1) / (16 * np.pi)  # see module docstring
ZERO_MODE = 1e-12  # |mu| below this times ||kappa||: an exact zero mode
TOL = 1e-13  # quadrature goal relative to the unscreened potential at the point
_SERIES_Z, _ASYMP_Z, _NTERMS = 2.0, 40.0, 24
_GL = np.polynomial.legendre.leggauss(10)


# --------------------------------------------------------------------------------------
# radial pole integrals
# --------------------------------------------------------------------------------------
def _series_parts(z):
    """``S(z) = sum_{n>=1} z^n/(n n!)`` and ``S(-z)`` (entire; used for small ``|z|``)."""
    s_p = np.zeros_like(z)
    s_m = np.zeros_like(z)
    term = np.ones_like(z)
    for n in range(1, _NTERMS + 1):
        term = term * z / n
        s_p = s_p + term / n
        s_m = s_m + term * (-1) ** n / n
    return s_p, s_m


def radial_pole_2d(mu, s):
    """``(D, dD/ds)`` for ``D(mu, s) = int_0^inf q cos(q s)/(q^2 + mu) dq + gamma + ln s``
    (complex ``mu`` with the principal root, ``s >= 0`` real; broadcast).

    Three regimes in ``z = sqrt(mu) s``: the convergent series (``|z| < 2``), the exponential
    integrals (``2 <= |z| <= 40``), the asymptotic series with its ``i pi e^{-z}`` branch
    term (``|z| > 40``).  ``mu = 0`` gives ``(0, 0)`` (the unscreened part)."""
    mu, s = np.broadcast_arrays(np.asarray(mu, dtype=complex), np.asarray(s, dtype=float))
    b = np.sqrt(mu)
    z = b * s
    D = np.zeros(z.shape, dtype=complex)
    dD = np.zeros(z.shape, dtype=complex)
    az = np.abs(z)
    zero_mu = mu == 0
    small = (az < _SERIES_Z) & ~zero_mu
    mid = (az >= _SERIES_Z) & (az <= _ASYMP_Z)
    big = az > _ASYMP_Z
    at0 = small & (z == 0)
    D[at0] = -np.log(b[at0])
    sm = small & ~at0
    if np.any(sm):
        zz, bb = z[sm], b[sm]
        sp_, sm_ = _series_parts(zz)
        lz = EULER + np.log(zz)
        D[sm] = -lz * (np.cosh(zz) - 1) - np.log(bb) - 0.5 * (np.exp(-zz) * sp_ + np.exp(zz) * sm_)
        dD[sm] = 0.5 * bb * (-2 * lz * np.sinh(zz) + np.exp(-zz) * sp_ - np.exp(zz) * sm_)
    if np.any(mid):
        zz, bb, ss = z[mid], b[mid], s[mid]
        ei = np.exp(-zz) * sc.expi(zz)
        e1 = np.exp(zz) * sc.exp1(zz)
        D[mid] = -0.5 * (ei - e1) + EULER + np.log(ss)
        dD[mid] = 0.5 * bb * (ei + e1)
    if np.any(big):
        zz, bb, ss = z[big], b[big], s[big]
        branch = 1j * np.pi * np.sign(zz.imag) * np.exp(-zz)
        odd = np.zeros_like(zz)
        even = np.zeros_like(zz)
        fact = 1.0
        for k in range(0, 21):
            if k:
                fact *= k
            t = fact / zz ** (k + 1)
            if k % 2:
                odd = odd + t
            else:
                even = even + t
        D[big] = -odd - 0.5 * branch + EULER + np.log(ss)
        dD[big] = bb * even + 0.5 * bb * branch
    return D, dD


# --------------------------------------------------------------------------------------
# unscreened part (derived from the Laplace kernels of greens.py)
# --------------------------------------------------------------------------------------
@cache
def _unscreened_functions(dim: int):
    x = position_symbols(dim)
    r_sym, g2, g4 = laplace_kernels(dim)
    rr = sp.sqrt(sum(v**2 for v in x))
    g2, g4 = g2.subs(r_sym, rr), g4.subs(r_sym, rr)
    # [q^2 + q q]^{-1} = delta/q^2 - q q/(2 q^4),  q q/q^4 <-> -d d g4
    G = sp.Matrix(dim, dim, lambda j, k: (g2 if j == k else 0) + sp.diff(g4, x[j], x[k]) / 2)
    if dim == 2:  # the constant of the angular representation (module docstring)
        G += sp.eye(2) * (sp.Rational(3, 8) / sp.pi * (sp.log(2) - sp.EulerGamma))
    grad = [G.diff(x[a]) for a in range(dim)]
    return (
        sp.lambdify(x, G, "numpy"),
        sp.lambdify(x, sp.Array([list(g.tolist()) for g in grad]), "numpy"),
    )


def unscreened_potential_real(r) -> tuple[np.ndarray, np.ndarray]:
    """``(G^L_0, d_a G^L_0)`` of ``(q^2 + q q)^{-1}``: ``[m, d, d]`` and ``[m, d, d, d]``
    (index ``[m, a, j, k]``) at points ``r`` ``[m, d]`` (2D constant as in the docstring)."""
    r = np.asarray(r, dtype=float)
    dim = check_dim(r.shape[-1])
    fG, fdG = _unscreened_functions(dim)
    G = np.array([np.array(fG(*p), dtype=float) for p in r])
    dG = np.array([np.array(fdG(*p), dtype=float) for p in r])
    return G, dG


# --------------------------------------------------------------------------------------
# pole decomposition along directions
# --------------------------------------------------------------------------------------
def _semisimple_eigenvectors(M: np.ndarray, mu: np.ndarray):
    """Eigenvectors ``[d, d]`` of ``M [d, d]`` (eigenvalues ``mu [d]``) with each cluster of
    equal eigenvalues spanned by the null space of ``M - lambda I`` (SVD), or None if a
    cluster's null space is smaller than its multiplicity (``M`` is defective)."""
    scale = max(float(np.abs(M).max()), 1e-300)
    tol = 1e-9 * scale
    V = np.zeros(M.shape, dtype=complex)
    done = np.zeros(len(mu), bool)
    for j in range(len(mu)):
        if done[j]:
            continue
        members = np.flatnonzero(~done & (np.abs(mu - mu[j]) <= tol))
        lam = mu[members].mean()
        _, sv, vh = np.linalg.svd(M - lam * np.eye(len(mu)))
        null = vh[sv <= 1e3 * tol].conj()
        if null.shape[0] < members.size:
            return None
        V[:, members] = null[: members.size].T
        done[members] = True
    return V


def _poles(u: np.ndarray, kappa: np.ndarray, symmetric: bool):
    """``(mu [N, d], left [N, d, d], right [N, d, d], cond [N])`` with
    ``(q^2 A + kappa)^{-1} = left diag(1/(q^2 + mu)) right`` at unit vectors ``u`` ``[N, d]``;
    ``cond`` is the eigenvector condition number (1 for a symmetric ``kappa``)."""
    dim = u.shape[-1]
    uu = u[:, :, None] * u[:, None, :]
    eye = np.eye(dim)
    if symmetric:
        Ah = eye + (1 / np.sqrt(2) - 1) * uu  # A^{-1/2}
        mu, U = np.linalg.eigh(Ah @ kappa @ Ah)
        left = Ah @ U
        return (
            mu.astype(complex),
            left.astype(complex),
            np.swapaxes(left, -1, -2).astype(complex),
            np.ones(len(u)),
        )
    Ainv = eye - 0.5 * uu
    M = Ainv @ kappa
    mu, V = np.linalg.eig(M)
    with np.errstate(all="ignore"):
        cond = np.linalg.cond(V)
    bad = np.flatnonzero(~(cond < 1e10))
    if bad.size:
        V = V.astype(complex)  # a rebuilt eigenspace comes back complex
    for i in bad:
        # a repeated eigenvalue (a rank-deficient kappa: 0 twice) can come back from LAPACK
        # with parallel eigenvectors although its eigenspace is whole; rebuild it from the
        # null space of M - lambda I, and call it defective only if that space is too small
        Vi = _semisimple_eigenvectors(M[i], mu[i])
        if Vi is not None:
            V[i] = Vi
            cond[i] = np.linalg.cond(Vi)
    if not np.all(cond < 1e10):
        raise ValueError(
            "kappa: A(u)^-1 kappa is not diagonalisable in some direction u "
            f"(eigenvector condition number {np.max(cond):.2e}); the pole "
            "decomposition needs a diagonalisable kappa"
        )
    return mu, V, np.linalg.inv(V) @ Ainv, cond


def _adaptive(g, edges: np.ndarray, atol: float, max_rounds: int = 40, max_panels: int = 20000):
    """``(int g, error estimate)`` over ``[edges[0], edges[-1]]``: 10-point Gauss-Legendre
    panels, each bisected until its value and the sum over its halves agree within ``atol``
    times its share of the length, or to rounding (``100 eps int |g|`` plus 10 times the
    integrated noise density).  ``g``: nodes ``[N]`` -> ``[N, K + 1]``, values then a
    nonnegative rounding-noise density.  Unconverged panels count in the estimate."""
    x, w = _GL
    eps = np.finfo(float).eps
    length = edges[-1] - edges[0]

    def rule(a, b):
        nodes = (a + b)[:, None] / 2 + (b - a)[:, None] / 2 * x[None, :]
        vals = g(nodes.ravel()).reshape(len(a), len(x), -1)
        wts = w[None, :] * ((b - a) / 2)[:, None]
        floor = (
            100 * eps * np.einsum("pnk,pn->p", np.abs(vals[..., :-1]), wts)
            + 10 * vals[..., -1] @ w * (b - a) / 2
        )
        return np.einsum("pnk,pn->pk", vals[..., :-1], wts), floor

    a, b = edges[:-1].astype(float), edges[1:].astype(float)
    I, _ = rule(a, b)
    total, err = 0.0, 0.0
    for _ in range(max_rounds):
        m = (a + b) / 2
        n = len(a)
        Ih, ah = rule(np.concatenate([a, m]), np.concatenate([m, b]))  # both halves, one call
        Il, Ir, al, ar = Ih[:n], Ih[n:], ah[:n], ah[n:]
        e = np.abs(I - Il - Ir).max(axis=1)
        ok = (e <= atol * (b - a) / length) | (e <= al + ar)
        total = total + (Il + Ir)[ok].sum(0)
        err += e[ok].sum()
        if np.all(ok):
            return total, err
        if 2 * np.count_nonzero(~ok) > max_panels:
            return total + (Il + Ir)[~ok].sum(0), err + e[~ok].sum()
        a, b = np.concatenate([a[~ok], m[~ok]]), np.concatenate([m[~ok], b[~ok]])
        I = np.concatenate([Il[~ok], Ir[~ok]])
        last = e[~ok].sum()
    return total + I.sum(0), err + last


def _frame(rhat: np.ndarray) -> np.ndarray:
    """Orthonormal ``[d, d]`` with first row ``rhat``."""
    dim = rhat.size
    if dim == 2:
        return np.array([rhat, [-rhat[1], rhat[0]]])
    a = np.eye(3)[np.argmin(np.abs(rhat))]
    e1 = np.cross(rhat, a)
    e1 /= np.linalg.norm(e1)
    return np.array([rhat, e1, np.cross(rhat, e1)])


class ScreenedGreenRealSpace:
    """Screened Green's functions in real space (vacuum) for any real ``kappa`` ``[d, d]``.

    ``ScreenedGreenRealSpace(kappa, dim).compute(r)`` with ``r`` ``[m, d]`` (``r != 0``, unit
    length L; ``kappa`` in 1/L^2).  Results (float64):

    * ``potential`` ``[m, d, d]``: ``G^phi_jk(r)``, ``phi_j = G^phi_jk Q_k``;
    * ``potential_gradient`` ``[m, d, d, d]``: ``d_a G^phi_jk`` at index ``[m, a, j, k]``;
    * ``stress`` ``[m, n, d]``: ``sigma_a = G^sigma_ak F_k`` for a point force ``F`` at the
      origin, ``sigma_ij = -1/2 (d_i G^phi_jk + d_j G^phi_ik)`` (Voigt rows);
    * ``error_estimate``: max over points of the summed panel and azimuth error estimates,
      relative to the unscreened potential (and ``r`` times its gradient) at the point; an
      estimate above ``kernels.WARN_ERROR`` warns (:class:`kernels.AccuracyWarning`).

    ``resolution`` scales the starting panel and azimuth counts (the adaptive refinement
    does the rest).
    """

    def __init__(self, kappa, dim: int, resolution: float = 1.0):
        self.dim = check_dim(dim)
        self.kappa = check_kappa(kappa, self.dim)
        if not (np.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a positive number, got {resolution!r}")
        self.resolution = float(resolution)
        self.symmetric = bool(
            np.allclose(
                self.kappa, self.kappa.T, rtol=0, atol=1e-14 * (1 + np.abs(self.kappa).max())
            )
        )
        self._scale = float(np.sqrt(np.linalg.norm(self.kappa, 2)))
        # set by compute(); the properties check (_need) first
        self._potential: np.ndarray | None = None
        self._gradient: np.ndarray | None = None
        self._error: float | None = None

    # -- quadrature ---------------------------------------------------------------------
    def _values(self, u: np.ndarray, s: np.ndarray, r: float) -> np.ndarray:
        """Integrand per direction ``u`` ``[N, d]`` (``s = r u.rhat``): the potential part
        ``[N, d*d]`` and ``r u_a`` times the gradient part ``[N, d*d*d]``, prefactors included
        (module docstring; the factor 2 counts ``u`` and ``-u``)."""
        mu, left, right, cond = _poles(u, self.kappa, self.symmetric)
        zero = np.abs(mu) <= ZERO_MODE * max(self._scale**2, np.finfo(float).tiny)
        if self.dim == 3:
            b = np.sqrt(mu)
            e = np.exp(-b * s[:, None])
            f_pot, f_grad = b * e, mu * e
            c_pot, c_grad = -2 / (16 * np.pi**2), 2 / (16 * np.pi**2)
        else:
            f_pot, f_grad = radial_pole_2d(np.where(zero, 1.0, mu), s[:, None])
            c_pot = c_grad = 2 / (4 * np.pi**2)
        f_pot = np.where(zero, 0, f_pot)
        f_grad = np.where(zero, 0, f_grad)
        Cp = ((left * f_pot[:, None, :]) @ right).real
        Cg = ((left * f_grad[:, None, :]) @ right).real
        n = len(u)
        grad = (r * u)[:, :, None, None] * Cg[:, None]
        # rounding of the decomposition: eps cond(V) times the size of the pole terms
        size = np.linalg.norm(left, axis=1) * np.linalg.norm(right, axis=2)  # [N, d]
        noise = (
            10
            * np.finfo(float).eps
            * cond
            * ((np.abs(f_pot) * abs(c_pot) + r * np.abs(f_grad) * abs(c_grad)) * size).sum(1)
        )
        return np.concatenate(
            [c_pot * Cp.reshape(n, -1), c_grad * grad.reshape(n, -1), noise[:, None]], axis=1
        )

    def _crossings_2d(self, F: np.ndarray) -> list[float]:
        """Angles ``gamma`` (``u = cos(gamma) rhat + sin(gamma) e1``) where the screened pole of a
        rank-one ``kappa`` passes through zero (``tr(A^-1 kappa) = 0``; impossible for an
        invertible ``kappa``, whose ``det(A^-1 kappa)`` never vanishes): the integrand has a
        principal-value singularity there and is folded about it."""
        sv = np.linalg.svd(self.kappa, compute_uv=False)
        if not (sv[0] > 0 and sv[1] <= ZERO_MODE * sv[0]):
            return []

        def f(g):
            u = np.array([np.cos(g), np.sin(g)]) @ F
            return float(np.trace((np.eye(2) - 0.5 * np.outer(u, u)) @ self.kappa))

        grid = np.linspace(-np.pi / 2, np.pi / 2, 361)
        vals = np.array([f(g) for g in grid])
        return [
            brentq(f, grid[i], grid[i + 1], xtol=1e-15)
            for i in np.nonzero(vals[:-1] * vals[1:] < 0)[0]
        ]

    def _integrals(self, p: np.ndarray, atol: float):
        """``(potential correction [d, d], gradient correction [d, d, d], error estimate)``."""
        d = self.dim
        r = float(np.linalg.norm(p))
        F = _frame(p / r)
        rs = r * self._scale
        h = min(0.25, 1.0 / max(rs, 1e-300)) / self.resolution  # panel width in |s|/r
        if d == 3:
            total, err = self._integrals_3d(F, r, rs, h, atol)
        else:
            total, err = self._integrals_2d(F, r, h, atol)
        return total[: d * d].reshape(d, d), total[d * d :].reshape(d, d, d) / r, err

    def _integrals_3d(self, F, r, rs, h, atol):
        edges = np.linspace(0.0, 1.0, int(np.ceil(1.0 / h)) + 1)
        nphi = 2 * int(np.ceil((16 + 2 * rs) * self.resolution))
        while True:
            ph = 2 * np.pi * np.arange(nphi) / nphi

            def g(t, ph=ph, nphi=nphi):  # azimuthal trapezoid, full and every other node
                T, P = np.meshgrid(t, ph, indexing="ij")
                st = np.sqrt(1 - T**2)
                u = np.stack([T, st * np.cos(P), st * np.sin(P)], axis=-1).reshape(-1, 3) @ F
                v = self._values(u, r * T.ravel(), r).reshape(len(t), nphi, -1)
                return (
                    np.concatenate(
                        [v[..., :-1].mean(1), v[:, ::2, :-1].mean(1), v[..., -1:].mean(1)], axis=1
                    )
                    * 2
                    * np.pi
                )

            both, err = _adaptive(g, edges, atol)
            k = both.size // 2
            err_phi = np.abs(both[:k] - both[k:]).max()
            if (
                err_phi <= max(atol, 100 * np.finfo(float).eps * np.abs(both[:k]).max())
                or nphi >= 4096
            ):
                return both[:k], err + err_phi
            nphi *= 2

    def _integrals_2d(self, F, r, h, atol):
        def g(gam):
            u = np.stack([np.cos(gam), np.sin(gam)], axis=-1) @ F
            return self._values(u, r * np.cos(gam), r)

        hw = h * np.pi / 2
        ends = hw * 2.0 ** -np.arange(20, 0, -1)  # graded towards s = 0
        crossings = self._crossings_2d(F)
        pts = sorted([-np.pi / 2, np.pi / 2] + crossings)
        total, err = 0.0, 0.0
        # fold a window about each crossing (principal value: g(g0 + x) + g(g0 - x))
        half = [min(hw, 0.5 * min(abs(c - q) for q in pts if q != c)) for c in crossings]
        for c, w in zip(crossings, half):
            fold_edges = np.concatenate([[0.0], w * 2.0 ** -np.arange(16, -1, -1)])
            v, e = _adaptive(lambda x, c=c: g(c + x) + g(c - x), fold_edges, atol)
            total, err = total + v, err + e
        cuts = sorted([(-np.pi / 2, 0.0), (np.pi / 2, 0.0)] + list(zip(crossings, half)))
        for (a, wa), (b, wb) in zip(cuts[:-1], cuts[1:]):
            lo, hi = a + wa, b - wb
            n = max(int(np.ceil((hi - lo) / hw)), 2)
            edges = np.unique(np.concatenate([lo + ends, np.linspace(lo, hi, n + 1), hi - ends]))
            v, e = _adaptive(g, edges[(edges >= lo) & (edges <= hi)], atol)
            total, err = total + v, err + e
        return total, err

    def compute(self, r) -> ScreenedGreenRealSpace:
        r = np.asarray(r, dtype=float)
        if r.ndim != 2 or r.shape[1] != self.dim:
            raise ValueError(f"r must have shape (m, {self.dim}), got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError("r must be finite")
        if np.any(np.linalg.norm(r, axis=1) == 0):
            raise ValueError("r: the Green's function is singular at r = 0; pass points r != 0")
        G0, dG0 = unscreened_potential_real(r)
        pot = np.empty_like(G0)
        grad = np.empty_like(dG0)
        err = 0.0
        for i, p in enumerate(r):
            # accuracy goal relative to the unscreened potential at the same point
            scale = max(np.abs(G0[i]).max(), np.abs(dG0[i]).max() * np.linalg.norm(p))
            pot[i], grad[i], e = self._integrals(p, TOL * scale)
            err = max(err, e / scale)
        self._potential = 2 * (G0 + pot)
        self._gradient = 2 * (dG0 + grad)
        self._error = float(err)
        if err > WARN_ERROR:
            warnings.warn(
                f"ScreenedGreenRealSpace: quadrature error estimate {err:.1e} relative to the "
                "unscreened potential (raise resolution)",
                AccuracyWarning,
                stacklevel=2,
            )
        return self

    def _need(self):
        if self._potential is None:
            raise RuntimeError("call compute(r) first")

    @property
    def potential(self) -> np.ndarray:
        self._need()
        return cast(np.ndarray, self._potential)

    @property
    def potential_gradient(self) -> np.ndarray:
        self._need()
        return cast(np.ndarray, self._gradient)

    @property
    def stress(self) -> np.ndarray:
        self._need()
        g = cast(np.ndarray, self._gradient)
        return np.stack(
            [-(g[:, i, j, :] + g[:, j, i, :]) / 2 for i, j in voigt_pairs(self.dim)], axis=1
        )

    @property
    def error_estimate(self) -> float:
        self._need()
        return cast(float, self._error)
