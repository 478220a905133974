"""Symmetry classes in fit coordinates for :mod:`vctg_theory.fit`: pure numpy model functions.

* conversions between the isotropic ``(lam, mu)`` and the fit coordinates ``(K, nu)``
  (``K = K_2D`` or ``K_3D``, ``nu = lam / (2 (lam + mu))`` bounded to ``(-1, 1/2]``);
* rotations of the symmetry axes (2D ``theta0``; 3D z-y-z Euler angles) and the transverse
  basis ``{q_i sigma_ij = 0}``;
* :class:`ClassSpec`: parameters, bounds and the model correlator / Green function.
"""
from __future__ import annotations

import math

import numpy as np
import lmfit

from .moduli import moduli
from .voigt import check_dim, stress_to_voigt, voigt_size, voigt_to_stress

__all__ = ["ClassSpec", "iso_from_K_nu", "K_nu_from_iso", "transverse_basis", "NU_MIN", "NU_MAX"]

NU_MIN, NU_MAX = -0.999, 0.5
_NU_EVAL_MAX = 0.5 - 1e-9          # nu = 1/2 exactly is lam = inf; evaluate just below


# ============================================================================ conversions
def iso_from_K_nu(K, nu, dim):
    """``(lam, mu)`` from ``K`` (``K_2D`` or ``K_3D``) and the paper's ``nu``."""
    nu = np.minimum(nu, _NU_EVAL_MAX)
    mu = 2 * (1 - nu) * K if dim == 2 else 9 * K * (1 - nu) / (4 * (1 + nu))
    return 2 * nu * mu / (1 - 2 * nu), mu


def K_nu_from_iso(lam, mu, dim):
    """``(K, nu)``: ``K_2D = mu(lam+mu)/(lam+2mu)``, ``K_3D = (4mu/9)(3lam+2mu)/(lam+2mu)``."""
    K = mu * (lam + mu) / (lam + 2 * mu) if dim == 2 else (4 * mu / 9) * (3 * lam + 2 * mu) / (lam + 2 * mu)
    return K, lam / (2 * (lam + mu))


def _voigt_rotation(Q):
    """``Rv [n, n]`` with ``voigt(Q s Q^T) = Rv voigt(s)``."""
    d = Q.shape[0]
    n = voigt_size(d)
    return np.stack([stress_to_voigt(Q @ voigt_to_stress(e) @ Q.T) for e in np.eye(n)], 1)


def _rot2(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s], [s, c]])


def _euler_zyz(a, b, g):
    def rz(t):
        c, s = math.cos(t), math.sin(t)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    c, s = math.cos(b), math.sin(b)
    ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return rz(a) @ ry @ rz(g)


def transverse_basis(q) -> np.ndarray:
    """Orthonormal basis ``E [nq, n, n-d]`` of ``{s : q_i s_ij = 0}`` (Voigt, tensor comps)."""
    from .sampler import divergence_matrix_numeric
    T = divergence_matrix_numeric(q)
    _, _, Vh = np.linalg.svd(T)
    d = T.shape[-2]
    return np.swapaxes(Vh[:, d:, :], -1, -2)


# ============================================================================ class specs
class ClassSpec:
    """A symmetry class in fit coordinates (see :mod:`vctg_theory.fit`).

    ``ClassSpec(name, dim, rotated=False)``.  ``fit_names``: fit parameters; ``values(p)``
    -> class parameter dict; ``correlator(q, p)`` ``[nq, n, n]``; ``green(q, p)``
    ``[nq, n, d]``; ``voigt_matrix(p)`` the (rotated) ``Lambda^{-1}``.
    """

    def __init__(self, name, dim, rotated=False):
        from .kernels import correlator, green
        self.dim = check_dim(dim)
        self.m = moduli(name, self.dim)         # ValueError for unknown classes
        self.name = self.m.name
        self.iso = self.name == "isotropic"
        self.rotated = bool(rotated)
        self.angles = (["theta0"] if self.dim == 2 else ["alpha", "beta", "gamma"]) if rotated else []
        self.class_names = ["K", "nu"] if self.iso else list(self.m.params)
        self.fit_names = self.class_names + self.angles
        self._C, self._G = correlator(self.m), green(self.m)

    @property
    def label(self):
        return self.name + ("_rotated" if self.rotated else "")

    def values(self, p):
        if self.iso:
            lam, mu = iso_from_K_nu(p["K"], p["nu"], self.dim)
            return {"lam": float(lam), "mu": float(mu)}
        return {k: float(p[k]) for k in self.m.params}

    def Q(self, p):
        if not self.rotated:
            return None
        if self.dim == 2:
            return _rot2(p["theta0"])
        return _euler_zyz(p["alpha"], p["beta"], p["gamma"])

    def correlator(self, q, p):
        Q = self.Q(p)
        if Q is None:
            return self._C(q, **self.values(p))
        Rv = _voigt_rotation(Q)
        return Rv @ self._C(q @ Q, **self.values(p)) @ Rv.T

    def green(self, q, p):
        Q = self.Q(p)
        if Q is None:
            return self._G(q, **self.values(p))
        Rv = _voigt_rotation(Q)
        return Rv @ self._G(q @ Q, **self.values(p)) @ Q.T

    def voigt_matrix(self, p):
        L = self.m.numeric(**self.values(p))
        Q = self.Q(p)
        if Q is None:
            return L
        # rotate the Voigt matrix through the tensor: W -> Rv W Rv^T, L = W R
        from .voigt import R_weights
        w = R_weights(self.dim)
        W = L / w[None, :]
        Rv = _voigt_rotation(Q)
        return (Rv @ W @ Rv.T) * w[None, :]

    def initial(self, L=None, K=None, nu=0.25):
        """Initial fit values from a Voigt ``Lambda^{-1}`` (e.g. a smaller class's fit) or
        from ``K`` and ``nu`` (an isotropic guess)."""
        if L is None:
            lam, mu = iso_from_K_nu(K, nu, self.dim)
            L = moduli("isotropic", self.dim).numeric(lam=lam, mu=mu)
        L = np.asarray(L, float)
        out = {}
        if self.iso:
            from .voigt import R_weights
            d = self.dim
            lam = float(np.mean(L[:d, :d][~np.eye(d, dtype=bool)]))
            mu = float(np.mean(L[np.arange(d, L.shape[0]), np.arange(d, L.shape[0])]) / 2)
            out["K"], out["nu"] = (float(x) for x in K_nu_from_iso(lam, mu, d))
            out["nu"] = float(np.clip(out["nu"], NU_MIN + 1e-3, 0.5 - 1e-6))
        else:
            for nm in self.m.params:
                out[nm] = float(L[int(nm[1]) - 1, int(nm[2]) - 1])
        for a in self.angles:
            out[a] = 0.0
        return out

    def gauge_param(self):
        """2D correlation-only fits: the parameter held fixed (not identified)."""
        if self.dim != 2:
            return None
        return "nu" if self.iso else "L12"

    def parameters(self, init, fixed=()):
        P = lmfit.Parameters()
        for nm in self.fit_names:
            v = float(init[nm])
            if nm == "K":
                P.add(nm, value=v, min=1e-12 * abs(v) if v > 0 else 1e-300, vary=nm not in fixed)
            elif nm == "nu":
                P.add(nm, value=float(np.clip(v, NU_MIN, NU_MAX)), min=NU_MIN, max=NU_MAX, vary=nm not in fixed)
            elif nm == "theta0":
                P.add(nm, value=v, min=-np.pi / 2, max=np.pi / 2, vary=nm not in fixed)
            elif nm in ("alpha", "gamma"):
                P.add(nm, value=v, min=-np.pi, max=np.pi, vary=nm not in fixed)
            elif nm == "beta":
                P.add(nm, value=v, min=-np.pi / 2, max=np.pi / 2, vary=nm not in fixed)
            else:
                P.add(nm, value=v, vary=nm not in fixed)
        return P


def _as_spec(cls, dim, rotated=False):
    if isinstance(cls, ClassSpec):
        return cls
    return ClassSpec(cls, dim, rotated)
