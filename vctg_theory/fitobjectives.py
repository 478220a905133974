"""Objectives of :mod:`vctg_theory.fit` (``-2 log L`` up to a constant) and their minimiser.

``_CorrTerm`` (Whittle likelihood or WLS on lattice correlations, with the per-packing
scores for the sandwich errors), ``_ProfileTerm`` (WLS on angular-profile bins),
``_Problem`` (the residual vector of several terms: the lmfit ``Minimizer`` target) and
``_minimize``.  The response term is in :mod:`vctg_theory.response_fit`.
"""
from __future__ import annotations

import warnings

import numpy as np
import lmfit
from scipy import special

from .fitdata import AngularProfileData, CorrelationData
from .fitmodels import ClassSpec, transverse_basis
from .voigt import voigt_size


def _upper(n):
    return np.triu_indices(n)

# ============================================================================ objectives
class _CorrTerm:
    """Correlation part of an objective on selected lattice data."""

    def __init__(self, data: CorrelationData, objective="whittle", weights="model"):
        self.data, self.objective, self.weights = data, objective, weights
        self.P = data.n_packings
        n, d = data.n, data.dim
        if objective == "whittle":
            self.E = transverse_basis(data.q)
            self.k = self.E.shape[-1]
            if self.P < self.k:
                raise ValueError(f"objective='whittle' needs n_packings >= {self.k} in {d}D "
                                 f"(got {self.P}); use objective='wls'")
            ch = np.einsum("qak,qab,qbl->qkl", self.E, data.C, self.E)
            self.chat = 0.5 * (ch + np.conj(np.swapaxes(ch, -1, -2)))
            self.ndata = self.chat.shape[0] * self.k * self.k     # real dof of a k x k Hermitian
            # Bartlett factor: E[deviance_q] / k^2 at the truth for a complex Wishart with
            # P degrees of freedom (1 + O(1/P); 3D, P = 8: 1.14).  Selection divides
            # correlation deviances by it so that likelihood-ratio statistics are chi^2.
            P, k = self.P, self.k
            self.bartlett = float(2 * P * (k * np.log(P) - sum(special.digamma(P - i) for i in range(k))) / k ** 2)
        elif objective == "wls":
            iu = _upper(n)
            self.iu = iu
            self.y = data.C.real[:, iu[0], iu[1]].ravel()
            if data.C_err is None and weights == "data":
                raise ValueError("weights='data' needs C_err")
            e = (data.C_err.real[:, iu[0], iu[1]].ravel() if data.C_err is not None
                 else np.full(self.y.shape, np.nan))
            self.err_data = e
            self.err = None
            self.ndata = self.y.size
            self.bartlett = 1.0
        else:
            raise ValueError(f"objective must be 'whittle' or 'wls', got {objective!r}")

    def set_weights(self, model_C):
        """Fix WLS errors (``'data'`` or Gaussian-field model variances at ``model_C``)."""
        if self.objective != "wls":
            return
        if self.weights == "data":
            e = self.err_data.copy()
        elif self.weights == "model":
            Cd = np.diagonal(model_C, axis1=-2, axis2=-1)
            i, j = self.iu
            var = (Cd[:, i] * Cd[:, j] + model_C[:, i, j] ** 2) / (2 * self.P)
            e = np.sqrt(var).ravel()
            # Where the transverse model predicts ~0 variance but the measurement carries
            # power (grain-scale, mean-subtraction terms: ~9 % of the stress power on
            # packings) model weights alone blow up and bias K 4-6x; floor them at the
            # measured standard error.
            if np.any(np.isfinite(self.err_data)):
                e = np.fmax(e, self.err_data)
        else:
            raise ValueError(f"weights must be 'data' or 'model', got {self.weights!r}")
        scale = np.nanmax(np.abs(e)) if np.any(np.isfinite(e)) else 1.0
        e = np.where(np.isfinite(e), e, np.inf)
        self.err = np.maximum(e, 1e-8 * scale)

    def model(self, spec, p):
        return spec.correlator(self.data.q, p)

    def residual(self, spec, p, Cm=None):
        Cm = self.model(spec, p) if Cm is None else Cm
        if self.objective == "wls":
            if self.err is None:
                self.set_weights(Cm)
            return (self.y - Cm[:, self.iu[0], self.iu[1]].ravel()) / self.err
        M = np.einsum("qak,qab,qbl->qkl", self.E, Cm, self.E)
        M = 0.5 * (M + np.swapaxes(M, -1, -2))
        if self.k == 1:
            lam = (self.chat[:, 0, 0].real / M[:, 0, 0])[:, None]
            if np.any(M[:, 0, 0] <= 0):
                raise np.linalg.LinAlgError("model correlator not positive")
        else:
            Lc = np.linalg.cholesky(M)
            X = np.linalg.solve(Lc, self.chat)
            A = np.linalg.solve(Lc, np.conj(np.swapaxes(X, -1, -2)))
            lam = np.linalg.eigvalsh(0.5 * (A + np.conj(np.swapaxes(A, -1, -2))))
        lam = np.maximum(lam, 1e-300)
        dev = 2 * self.P * (lam - 1 - np.log(lam))
        return (np.sign(lam - 1) * np.sqrt(np.maximum(dev, 0))).ravel()

    # per-packing score contributions (linear in the per-packing data) for the sandwich
    def score_terms(self, spec, p, names, h=1e-6):
        """``(g [P, k] per-packing scores of the objective, H [k, k] Gauss-Newton Hessian)``."""
        S = self.data.samples
        base = dict(p)

        def at(nm, step):
            pp = dict(base)
            pp[nm] = base[nm] + step
            return self.model(spec, pp)

        steps = [h * max(abs(base[nm]), 1e-3) for nm in names]
        dC = [(at(nm, s) - at(nm, -s)) / (2 * s) for nm, s in zip(names, steps)]
        C0 = self.model(spec, base)
        P = 0 if S is None else S.shape[0]
        if self.objective == "wls":
            if S is None:
                return None, None
            y_p = S.real[:, :, self.iu[0], self.iu[1]].reshape(P, -1)
            m0 = C0[:, self.iu[0], self.iu[1]].ravel()
            J = np.stack([d[:, self.iu[0], self.iu[1]].ravel() for d in dC], 1)
            w = 1.0 / self.err ** 2
            g = -2 * ((y_p - m0) * w) @ J
            H = 2 * J.T @ (J * w[:, None])
            return g, H
        E = self.E
        M0 = np.einsum("qak,qab,qbl->qkl", E, C0, E)
        Mi = np.linalg.inv(M0)
        sp_ = None if S is None else np.einsum("qak,pqab,qbl->pqkl", E, S, E)
        g = None if S is None else np.empty((P, len(names)))
        H = np.empty((len(names), len(names)))
        Dm = []
        for j, d in enumerate(dC):
            dM = np.einsum("qak,qab,qbl->qkl", E, d, E)
            dMi = -Mi @ dM @ Mi
            dlog = np.trace(Mi @ dM, axis1=-2, axis2=-1).sum()
            if g is not None:
                g[:, j] = 2 * self.P * (np.einsum("qkl,pqlk->p", dMi, sp_).real + dlog)
            Dm.append(dM)
        for i in range(len(names)):
            for j in range(len(names)):
                H[i, j] = 2 * self.P * np.trace(Mi @ Dm[i] @ Mi @ Dm[j], axis1=-2, axis2=-1).sum()
        return g, H


class _ProfileTerm:
    """WLS on angular-profile bins (bin-centre model, ``n_sub`` sub-directions per bin in 2D)."""

    def __init__(self, prof: AngularProfileData):
        self.qh, v, e = prof.directions()
        self.dim = self.qh.shape[1]
        n = voigt_size(self.dim)
        self.iu = _upper(n)
        self.y = v.real[:, self.iu[0], self.iu[1]].ravel()
        er = e.real[:, self.iu[0], self.iu[1]].ravel()
        er = np.where(np.isfinite(er), er, np.inf)
        self.err = np.maximum(er, 1e-8 * np.nanmax(er[np.isfinite(er)]))
        self.factor = 1.0 if prof.kind == "mean" else prof.q_max ** self.dim / self.dim
        self.ndata = self.y.size

    def residual(self, spec, p):
        Cm = spec.correlator(self.qh, p) * self.factor
        return (self.y - Cm[:, self.iu[0], self.iu[1]].ravel()) / self.err


# ============================================================================ the problem
_PENALTY = 1e8


class _Problem:
    """Residual vector of one or more terms for a class spec (lmfit ``Minimizer`` target)."""

    def __init__(self, spec: ClassSpec, corr=None, prof=None, resp=None):
        self.spec, self.corr, self.prof, self.resp = spec, corr, prof, resp
        self.terms = [t for t in (corr, prof, resp) if t is not None]
        if not self.terms:
            raise ValueError("nothing to fit: no data")
        self.ndata = sum(t.ndata for t in self.terms)
        self._nres = None

    def residual_dict(self, p):
        out = []
        if self.corr is not None:
            out.append(self.corr.residual(self.spec, p))
        if self.prof is not None:
            out.append(self.prof.residual(self.spec, p))
        if self.resp is not None:
            out.append(self.resp.residual(self.spec, p))
        return np.concatenate(out)

    def __call__(self, params):
        p = params.valuesdict()
        try:
            r = self.residual_dict(p)
            if not np.all(np.isfinite(r)):
                raise ValueError("non-finite residual")
            self._nres = r.size
            return r
        except (ValueError, np.linalg.LinAlgError):
            return np.full(self._nres or self.ndata, _PENALTY)

    def deviance(self, p):
        r = self.residual_dict(p)
        return float(r @ r)


def _minimize(problem, params, scale_covar):
    mini = lmfit.Minimizer(problem, params, scale_covar=scale_covar, nan_policy="raise")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = mini.minimize(method="leastsq", xtol=1e-10, ftol=1e-12, max_nfev=4000)
    return mini, res


def _prep_corr(data, q_max, objective, weights):
    if not isinstance(data, CorrelationData):
        raise ValueError(f"data must be a CorrelationData, got {type(data).__name__}")
    sel = data.select(q_max)
    return _CorrTerm(sel, objective, weights)


def _guess_K(problem_spec, corr=None, prof=None):
    """Crude amplitude guess: ratio of data to a unit-K isotropic model."""
    dim = problem_spec.dim
    iso = ClassSpec("isotropic", dim)
    p = {"K": 1.0, "nu": 0.25}
    if corr is not None:
        Cm = iso.correlator(corr.data.q, p)
        num = np.sum(np.abs(corr.data.C.real)); den = np.sum(np.abs(Cm))
    elif prof is not None:
        Cm = iso.correlator(prof.qh, p) * prof.factor
        num = np.sum(np.abs(prof.y)); den = np.sum(np.abs(Cm[:, prof.iu[0], prof.iu[1]]))
    else:
        return 1.0
    return float(num / den) if den > 0 else 1.0
