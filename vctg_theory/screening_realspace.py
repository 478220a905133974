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
up to a constant).  Gradients differentiate under the integral (``d/ds``).  The integrals are
Gauss-Legendre panels in ``|s|/r`` (graded towards ``s = 0`` in 2D) times the trapezoid rule
in the azimuth (3D), each done at two resolutions: ``error_estimate`` is their difference.
"""
from __future__ import annotations

from functools import cache

import numpy as np
import scipy.special as sc
import sympy as sp

from .greens import laplace_kernels
from .potentials import position_symbols
from .screening import check_kappa
from .voigt import check_dim, voigt_pairs

__all__ = ["ScreenedGreenRealSpace", "radial_pole_2d", "unscreened_potential_real"]

EULER = float(np.euler_gamma)
C0_2D = (6 * np.log(2) - 6 * EULER - 1) / (16 * np.pi)   # see module docstring
ZERO_MODE = 1e-12      # |mu| below this times ||kappa||: an exact zero mode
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
    rr = sp.sqrt(sum(v ** 2 for v in x))
    g2, g4 = g2.subs(r_sym, rr), g4.subs(r_sym, rr)
    # [q^2 + q q]^{-1} = delta/q^2 - q q/(2 q^4),  q q/q^4 <-> -d d g4
    G = sp.Matrix(dim, dim, lambda j, k: (g2 if j == k else 0) + sp.diff(g4, x[j], x[k]) / 2)
    if dim == 2:   # the constant of the angular representation (module docstring)
        G += sp.eye(2) * (sp.Rational(3, 8) / sp.pi * (sp.log(2) - sp.EulerGamma))
    grad = [G.diff(x[a]) for a in range(dim)]
    return (sp.lambdify(x, G, "numpy"), sp.lambdify(x, sp.Array([list(g.tolist()) for g in grad]), "numpy"))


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
def _poles(u: np.ndarray, kappa: np.ndarray, symmetric: bool):
    """``(mu [N, d], left [N, d, d], right [N, d, d])`` with
    ``(q^2 A + kappa)^{-1} = left diag(1/(q^2 + mu)) right`` at unit vectors ``u`` ``[N, d]``."""
    dim = u.shape[-1]
    uu = u[:, :, None] * u[:, None, :]
    eye = np.eye(dim)
    if symmetric:
        Ah = eye + (1 / np.sqrt(2) - 1) * uu                    # A^{-1/2}
        mu, U = np.linalg.eigh(Ah @ kappa @ Ah)
        left = Ah @ U
        return mu.astype(complex), left.astype(complex), np.swapaxes(left, -1, -2).astype(complex)
    Ainv = eye - 0.5 * uu
    mu, V = np.linalg.eig(Ainv @ kappa)
    cond = np.linalg.cond(V)
    if not np.all(cond < 1e10):
        raise ValueError("kappa: A(u)^-1 kappa is not diagonalisable in some direction u "
                         f"(eigenvector condition number {np.max(cond):.2e}); the pole "
                         "decomposition needs a diagonalisable kappa")
    return mu, V, np.linalg.inv(V) @ Ainv


def _frame(rhat: np.ndarray) -> np.ndarray:
    """Orthonormal ``[d, d]`` with first row ``rhat``."""
    dim = rhat.size
    if dim == 2:
        return np.array([rhat, [-rhat[1], rhat[0]]])
    a = np.eye(3)[np.argmin(np.abs(rhat))]
    e1 = np.cross(rhat, a)
    e1 /= np.linalg.norm(e1)
    return np.array([rhat, e1, np.cross(rhat, e1)])


def _panels(edges: np.ndarray):
    """Gauss-Legendre nodes and weights on consecutive intervals ``edges``."""
    x, w = _GL
    a, b = edges[:-1, None], edges[1:, None]
    return ((a + b) / 2 + (b - a) / 2 * x).ravel(), ((b - a) / 2 * w).ravel()


class ScreenedGreenRealSpace:
    """Screened Green's functions in real space (vacuum) for any real ``kappa`` ``[d, d]``.

    ``ScreenedGreenRealSpace(kappa, dim).compute(r)`` with ``r`` ``[m, d]`` (``r != 0``, unit
    length L; ``kappa`` in 1/L^2).  Results (float64):

    * ``potential`` ``[m, d, d]``: ``G^phi_jk(r)``, ``phi_j = G^phi_jk Q_k``;
    * ``potential_gradient`` ``[m, d, d, d]``: ``d_a G^phi_jk`` at index ``[m, a, j, k]``;
    * ``stress`` ``[m, n, d]``: ``sigma_a = G^sigma_ak F_k`` for a point force ``F`` at the
      origin, ``sigma_ij = -1/2 (d_i G^phi_jk + d_j G^phi_ik)`` (Voigt rows);
    * ``error_estimate``: max over points of |fine - coarse rule| / max |fine| (potential
      and gradient), the checked-quadrature bound.

    ``resolution`` scales the node counts (1: ~1e-12 relative for ``|kappa| r^2 <~ 10^3``).
    """

    def __init__(self, kappa, dim: int, resolution: float = 1.0):
        self.dim = check_dim(dim)
        self.kappa = check_kappa(kappa, self.dim)
        if not (np.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a positive number, got {resolution!r}")
        self.resolution = float(resolution)
        self.symmetric = bool(np.allclose(self.kappa, self.kappa.T, rtol=0, atol=1e-14 * (1 + np.abs(self.kappa).max())))
        self._scale = float(np.sqrt(np.linalg.norm(self.kappa, 2)))
        self._potential = self._gradient = None
        self._error = None

    # -- quadrature ---------------------------------------------------------------------
    def _nodes(self, r: float, refine: float):
        """Directions ``u`` ``[N, d]``, weights ``[N]`` (half sphere/circle, ``s = r u.rhat >= 0``)
        and ``t = u.rhat`` in the frame where ``rhat`` is the first axis."""
        rs = r * self._scale
        h = min(0.25, 1.0 / max(rs, 1e-300)) / (refine * self.resolution)   # panel width in |s|/r
        if self.dim == 3:
            edges = np.linspace(0.0, 1.0, int(np.ceil(1.0 / h)) + 1)
            t, wt = _panels(edges)
            nphi = 2 * int(np.ceil((16 + 2 * rs) * refine * self.resolution))
            ph = 2 * np.pi * np.arange(nphi) / nphi
            T, P = np.meshgrid(t, ph, indexing="ij")
            st = np.sqrt(1 - T ** 2)
            u = np.stack([T, st * np.cos(P), st * np.sin(P)], axis=-1).reshape(-1, 3)
            w = (wt[:, None] * np.full(nphi, 2 * np.pi / nphi)[None, :]).ravel()
            return u, w, T.ravel()
        # 2D: gamma in [-pi/2, pi/2]; graded towards both ends (s = 0, log-type terms)
        hw = h * np.pi / 2
        grade = hw * 2.0 ** -np.arange(16, -1, -1)
        inner = np.linspace(hw, np.pi / 2, max(int(np.ceil((np.pi / 2 - hw) / hw)), 1) + 1)
        dist = np.concatenate([[0.0], grade[:-1], inner])          # distance from the end
        g, wg = _panels(dist)
        gam = np.concatenate([np.pi / 2 - g, -(np.pi / 2 - g)])
        w = np.concatenate([wg, wg])
        u = np.stack([np.cos(gam), np.sin(gam)], axis=-1)
        return u, w, np.cos(gam)

    def _integrals(self, p: np.ndarray, refine: float):
        r = float(np.linalg.norm(p))
        F = _frame(p / r)
        u_loc, w, t = self._nodes(r, refine)
        u = u_loc @ F                                             # global components
        mu, left, right = _poles(u, self.kappa, self.symmetric)
        zero = np.abs(mu) <= ZERO_MODE * max(self._scale ** 2, np.finfo(float).tiny)
        s = r * t
        if self.dim == 3:
            b = np.sqrt(mu)
            e = np.exp(-b * s[:, None])
            f_pot, f_grad = b * e, mu * e
        else:
            f_pot, f_grad = radial_pole_2d(np.where(zero, 1.0, mu), s[:, None])
        f_pot = np.where(zero, 0, f_pot)
        f_grad = np.where(zero, 0, f_grad)
        # sum_n w_n left_n diag(f_n) right_n as one product over the (node, pole) pairs
        lt = np.swapaxes(left, 1, 2).reshape(-1, self.dim)           # [(n, m), j]
        rt = right.reshape(-1, self.dim)                             # [(n, m), k]
        prod = lambda c: (lt * c.reshape(-1, 1)).T @ rt
        pot = prod(w[:, None] * f_pot).real
        grad = np.array([prod((w * u[:, a])[:, None] * f_grad).real for a in range(self.dim)])
        # both halves (u and -u) are equal: factor 2; prefactors of the module docstring
        if self.dim == 3:
            return -2 * pot / (16 * np.pi ** 2), 2 * grad / (16 * np.pi ** 2)
        return 2 * pot / (4 * np.pi ** 2), 2 * grad / (4 * np.pi ** 2)

    def compute(self, r) -> "ScreenedGreenRealSpace":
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
            pc, gc = self._integrals(p, 1.0)
            pf, gf = self._integrals(p, 1.5)
            pot[i], grad[i] = pf, gf
            scale = max(np.abs(G0[i] + pf).max(), np.abs(dG0[i] + gf).max() * np.linalg.norm(p))
            err = max(err, np.abs(pf - pc).max() / scale, np.abs(gf - gc).max() * np.linalg.norm(p) / scale)
        self._potential = 2 * (G0 + pot)
        self._gradient = 2 * (dG0 + grad)
        self._error = float(err)
        return self

    def _need(self):
        if self._potential is None:
            raise RuntimeError("call compute(r) first")

    @property
    def potential(self) -> np.ndarray:
        self._need()
        return self._potential

    @property
    def potential_gradient(self) -> np.ndarray:
        self._need()
        return self._gradient

    @property
    def stress(self) -> np.ndarray:
        self._need()
        g = self._gradient
        return np.stack([-(g[:, i, j, :] + g[:, j, i, :]) / 2 for i, j in voigt_pairs(self.dim)], axis=1)

    @property
    def error_estimate(self) -> float:
        self._need()
        return self._error
