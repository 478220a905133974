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
"""
from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import lmfit
from scipy import special

from .moduli import moduli
from .voigt import check_dim, stress_to_voigt, voigt_labels, voigt_size, voigt_to_stress

__all__ = ["CorrelationData", "AngularProfileData", "ResponseData", "ClassSpec", "FitResult",
           "fit_correlations", "fit_profile", "fit_joint", "iso_from_K_nu", "K_nu_from_iso",
           "make_lmfit_model", "transverse_basis"]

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


# ============================================================================ data
def _upper(n):
    return np.triu_indices(n)


def _half_space(q):
    """Mask keeping one of each ``+-q`` pair (first non-zero component positive)."""
    q = np.asarray(q, float)
    tol = 1e-12 * np.linalg.norm(q, axis=1, keepdims=True)
    nz = np.abs(q) > tol
    first = np.argmax(nz, axis=1)
    return q[np.arange(q.shape[0]), first] > 0


@dataclass
class CorrelationData:
    """Measured correlator on lattice ``q``.

    ``q [nq, d]``; ``C [nq, n, n]`` complex mean over packings of
    ``Delta sigma(q) Delta sigma(q)^H`` (DESIGN section 5 normalisation: the kernel's);
    ``C_err`` complex standard error (real part: s.e. of Re C); ``n_packings``; optional
    ``samples [P, nq, n, n]`` per-packing ``C`` (for the bootstrap and sandwich errors).
    """
    q: np.ndarray
    C: np.ndarray
    C_err: np.ndarray | None
    n_packings: int
    samples: np.ndarray | None = None
    box: object = 1.0

    def __post_init__(self):
        self.q = np.asarray(self.q, float)
        self.C = np.asarray(self.C)
        if self.q.ndim != 2 or self.q.shape[1] not in (2, 3):
            raise ValueError(f"q must have shape (nq, 2) or (nq, 3), got {self.q.shape}")
        d = self.q.shape[1]
        n = voigt_size(d)
        if self.C.shape != (self.q.shape[0], n, n):
            raise ValueError(f"C must have shape ({self.q.shape[0]}, {n}, {n}) for q of shape "
                             f"{self.q.shape}; got {self.C.shape}")
        if self.C_err is not None:
            self.C_err = np.asarray(self.C_err)
            if self.C_err.shape != self.C.shape:
                raise ValueError(f"C_err shape {self.C_err.shape} != C shape {self.C.shape}")
        if self.samples is not None:
            self.samples = np.asarray(self.samples)
            if self.samples.ndim != 4 or self.samples.shape[1:] != self.C.shape:
                raise ValueError(f"samples must have shape (P,) + {self.C.shape}, got {self.samples.shape}")
            self.n_packings = self.samples.shape[0]
        if int(self.n_packings) != self.n_packings or self.n_packings < 1:
            raise ValueError(f"n_packings must be a positive integer, got {self.n_packings!r}")
        self.n_packings = int(self.n_packings)
        if not np.all(np.isfinite(self.C)):
            raise ValueError("C contains non-finite values")

    @property
    def dim(self):
        return self.q.shape[1]

    @property
    def n(self):
        return voigt_size(self.dim)

    @classmethod
    def from_samples(cls, q, samples, box=1.0, keep_samples=True):
        """From per-packing correlators ``samples [P, nq, n, n]``."""
        s = np.asarray(samples)
        if s.ndim != 4:
            raise ValueError(f"samples must have shape (P, nq, n, n), got {s.shape}")
        P = s.shape[0]
        mean = s.mean(0)
        if P > 1:
            err = (s.real.std(0, ddof=1) + 1j * s.imag.std(0, ddof=1)) / math.sqrt(P)
        else:
            err = np.full(mean.shape, np.nan + 1j * np.nan)
        return cls(q, mean, err, P, s if keep_samples else None, box)

    @classmethod
    def from_fields(cls, q, fields, box=1.0, keep_samples=True):
        """From per-packing Fourier fields ``fields [P, nq, n]`` (``Delta sigma^p(q)``)."""
        f = np.asarray(fields)
        return cls.from_samples(q, f[..., :, None] * np.conj(f[..., None, :]), box, keep_samples)

    @classmethod
    def from_measurement(cls, sc, samples=None):
        """Adapter for ``vctg_sim.correlations.StressCorrelation`` (duck-typed: ``q``, ``C``,
        ``C_err``, ``n_packings``, ``L``).  ``samples`` (per-packing C) is optional."""
        if samples is not None:
            return cls.from_samples(sc.q, samples, box=getattr(sc, "L", 1.0))
        return cls(sc.q, sc.C, sc.C_err, sc.n_packings, None, getattr(sc, "L", 1.0))

    def select(self, q_max=None, half=True) -> "CorrelationData":
        """Points with ``|q| <= q_max`` (and one of each ``+-q`` pair if ``half``)."""
        qn = np.linalg.norm(self.q, axis=1)
        keep = qn > 0
        if q_max is not None:
            q_max = float(q_max)
            if not np.isfinite(q_max) or q_max <= 0:
                raise ValueError(f"q_max must be finite and > 0, got {q_max}")
            keep &= qn <= q_max * (1 + 1e-12)
        if half:
            keep &= _half_space(self.q)
        if not np.any(keep):
            raise ValueError(f"no data points with 0 < |q| <= q_max = {q_max}")
        return CorrelationData(self.q[keep], self.C[keep],
                               None if self.C_err is None else self.C_err[keep], self.n_packings,
                               None if self.samples is None else self.samples[:, keep], self.box)

    def resample(self, idx) -> "CorrelationData":
        """Bootstrap replicate: the packings ``idx`` (needs ``samples``)."""
        if self.samples is None:
            raise ValueError("bootstrap needs per-packing samples (CorrelationData.samples)")
        return CorrelationData.from_samples(self.q, self.samples[np.asarray(idx)], self.box)


@dataclass
class AngularProfileData:
    """Angular profile ``value [nb, n, n]`` (``err`` same shape) at bin-centre directions.

    2D: ``theta [nb]`` (``q = (cos, sin)``); 3D: ``theta [nt]``, ``phi [np]`` (polar angle of
    ``q`` from z, azimuth) with ``value [nt, np, n, n]``.  ``kind='mean'`` (plain lattice
    mean in the bin, model ``C(theta)``) or ``'integral'`` (``int q^{d-1} dq C``: model
    ``C(theta) q_max^d / d``).  Antipodal bins duplicate each other; only half are used.
    """
    theta: np.ndarray
    value: np.ndarray
    err: np.ndarray
    n_packings: int
    kind: str = "mean"
    q_max: float | None = None
    phi: np.ndarray | None = None

    @classmethod
    def from_measurement(cls, sc, kind="mean"):
        """Adapter for ``StressCorrelation.angular_profile(kind)`` (duck-typed)."""
        out = sc.angular_profile(kind)
        if len(out) == 3:
            return cls(out[0], out[1], out[2], sc.n_packings, kind, sc.q_max)
        return cls(out[0], out[2], out[3], sc.n_packings, kind, sc.q_max, phi=out[1])

    def directions(self):
        """``(q_hat [m, d], value [m, n, n], err [m, n, n])`` of the bins used."""
        t = np.asarray(self.theta, float)
        v, e = np.asarray(self.value), np.asarray(self.err)
        if self.kind not in ("mean", "integral"):
            raise ValueError(f"kind must be 'mean' or 'integral', got {self.kind!r}")
        if self.kind == "integral" and not self.q_max:
            raise ValueError("kind='integral' needs q_max")
        if self.phi is None:
            qh = np.stack([np.cos(t), np.sin(t)], -1)
            keep = (t >= -np.pi / 2 - 1e-12) & (t < np.pi / 2 - 1e-12)
            if v.shape[:1] != t.shape:
                raise ValueError(f"value must have shape ({t.size}, n, n), got {v.shape}")
        else:
            p = np.asarray(self.phi, float)
            T, Pp = np.meshgrid(t, p, indexing="ij")
            qh = np.stack([np.sin(T) * np.cos(Pp), np.sin(T) * np.sin(Pp), np.cos(T)], -1).reshape(-1, 3)
            keep = (T < np.pi / 2).ravel()
            v, e = v.reshape((-1,) + v.shape[-2:]), e.reshape((-1,) + e.shape[-2:])
        keep &= np.all(np.isfinite(v.real), axis=(-1, -2))
        return qh[keep], v[keep], e[keep]


@dataclass
class ResponseData:
    """Angular point-force response on the annulus (``vctg_sim.response`` protocol).

    ``theta [nt]`` sector centres (2D: ``atan2(y, x)``; 3D: polar angle from ``+y``),
    ``value [nt, n]``, ``err [nt, n]`` (response for total force ``F``: a force ``-F y_hat``
    on the disc of radius ``r0`` at the origin, ``+F y_hat`` on the line/plane ``y = -a``),
    ``annulus (r1, r2)``, ``box`` side ``L``, ``n_packings``.
    """
    theta: np.ndarray
    value: np.ndarray
    err: np.ndarray
    F: float
    r0: float = 0.05
    a: float = 0.45
    annulus: tuple = (0.075, 0.3)
    box: float = 1.0
    n_packings: int = 1

    def __post_init__(self):
        self.theta = np.asarray(self.theta, float)
        self.value = np.asarray(self.value, float)
        self.err = np.asarray(self.err, float)
        if self.value.ndim != 2 or self.value.shape[0] != self.theta.size or self.value.shape[1] not in (3, 6):
            raise ValueError(f"value must have shape ({self.theta.size}, 3 or 6), got {self.value.shape}")
        if self.err.shape != self.value.shape:
            raise ValueError(f"err shape {self.err.shape} != value shape {self.value.shape}")
        if not (np.isfinite(self.F) and self.F != 0):
            raise ValueError(f"F must be finite and non-zero, got {self.F!r}")

    @property
    def dim(self):
        return 2 if self.value.shape[1] == 3 else 3

    @classmethod
    def from_measurement(cls, resp):
        """Adapter for ``vctg_sim.response.PointForceResponse`` (duck-typed)."""
        th, v, e = resp.angular()
        return cls(th, v, e, resp.F, resp.r0, resp.a, tuple(resp.annulus),
                   float(getattr(resp, "_L", 1.0)), resp.n_packings)


# ============================================================================ class specs
class ClassSpec:
    """A symmetry class in fit coordinates (see module docstring).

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


class _RespTerm:
    """Angular response model: ``sigma(r) = (1/V) sum_q G(q) f(q) exp(-i q.r)`` averaged over
    the annulus sectors of the measurement.  ``f(q)``: ``-F y_hat`` times the disc (ball)
    form factor plus ``+F y_hat exp(-i q_y a)`` on the ``q_perp = 0`` line.  ``n_max``:
    lattice modes per axis (default 64 in 2D, 14 in 3D; 2D: 32 -> 64 -> 96 changes the
    model by 2e-3, 1e-3 relative); the ``q = 0`` (uniform) part is zero unless
    ``fit_offset=True`` (one constant per component, profiled out analytically)."""

    def __init__(self, resp: ResponseData, n_max=None, fit_offset=False):
        self.resp = resp
        d = self.dim = resp.dim
        n = voigt_size(d)
        L = float(resp.box)
        n_max = int(n_max or (64 if d == 2 else 14))
        ax = np.arange(-n_max, n_max + 1)
        nv = np.stack(np.meshgrid(*([ax] * d), indexing="ij"), -1).reshape(-1, d)
        nz = np.any(nv != 0, axis=1)
        k = 2 * np.pi / L
        q = nv[nz] * k
        qn = np.linalg.norm(q, axis=1)
        x = qn * resp.r0
        ff = 2 * special.j1(x) / x if d == 2 else 3 * (np.sin(x) - x * np.cos(x)) / x ** 3
        f = np.zeros(q.shape, complex)
        f[:, 1] = -resp.F * ff
        line = np.all(np.delete(nv[nz], 1, axis=1) == 0, axis=1)
        f[line, 1] += resp.F * np.exp(-1j * q[line, 1] * resp.a)
        self.q, self.f, self.V = q, f, L ** d
        self.S = self._sector_phases(ax * k, resp, d)[:, nz]
        self.y = resp.value.ravel()
        e = np.where(np.isfinite(resp.err), resp.err, np.inf).ravel()
        self.err = np.maximum(e, 1e-8 * np.nanmax(e[np.isfinite(e)]))
        self.fit_offset = fit_offset
        self.ndata = self.y.size
        self.n = n

    @staticmethod
    def _sector_phases(k1, resp, d, nr=10, nt=8, nphi=16):
        """Sector averages of ``exp(-i q.r)`` on the product lattice ``k1^d`` -> ``[nb, nq]``
        (separable per axis: only ``npts x len(k1)`` exponentials per sector)."""
        r1, r2 = resp.annulus
        nb = resp.theta.size
        xr, wr = np.polynomial.legendre.leggauss(nr)
        r = 0.5 * (r2 - r1) * xr + 0.5 * (r2 + r1)
        wr = wr * r ** (d - 1)
        edges = np.linspace(-np.pi, np.pi, nb + 1) if d == 2 else np.linspace(0, np.pi, nb + 1)
        m = k1.size
        S = np.empty((nb, m ** d), complex)
        for s in range(nb):
            if d == 2:
                th = edges[s] + (np.arange(nt) + 0.5) / nt * (edges[s + 1] - edges[s])
                R, T = np.meshgrid(r, th, indexing="ij")
                W = np.broadcast_to(wr[:, None], R.shape)
                pts = np.stack([R * np.cos(T), R * np.sin(T)], -1).reshape(-1, 2)
            else:   # polar angle from +y, uniform in cos within the cone bin
                c = np.cos(edges[s]) + (np.arange(nt) + 0.5) / nt * (np.cos(edges[s + 1]) - np.cos(edges[s]))
                ph = (np.arange(nphi) + 0.5) / nphi * 2 * np.pi
                R, Cc, Ph = np.meshgrid(r, c, ph, indexing="ij")
                W = np.broadcast_to(wr[:, None, None], R.shape)
                sn = np.sqrt(1 - Cc ** 2)
                pts = np.stack([R * sn * np.cos(Ph), R * Cc, R * sn * np.sin(Ph)], -1).reshape(-1, 3)
            w = W.ravel() / W.sum()
            e = [np.exp(-1j * pts[:, i:i + 1] * k1[None, :]) for i in range(d)]   # [npts, m]
            A = (e[0] * w[:, None])[:, :, None] * e[1][:, None, :]                 # [npts, m, m]
            if d == 2:
                S[s] = A.sum(0).ravel()
            else:
                S[s] = (A.reshape(A.shape[0], -1).T @ e[2]).ravel()
        return S

    def model(self, spec, p):
        G = spec.green(self.q, p)                                   # [nq, n, d]
        sq = np.einsum("qad,qd->qa", G, self.f)                      # sigma(q)
        return (self.S @ sq).real / self.V                           # [nb, n]

    def offsets(self, spec, p):
        """Best uniform offsets per component (weighted mean of data - model), profiled out
        analytically when ``fit_offset`` (a uniform stress change the theory's ``q = 0``
        mode cannot fix); zeros otherwise."""
        if not self.fit_offset:
            return np.zeros(self.n)
        w = 1.0 / self.err.reshape(-1, self.n) ** 2
        d = self.y.reshape(-1, self.n) - self.model(spec, p)
        return (w * d).sum(0) / w.sum(0)

    def residual(self, spec, p):
        m = self.model(spec, p)
        if self.fit_offset:
            w = 1.0 / self.err.reshape(-1, self.n) ** 2
            m = m + ((w * (self.y.reshape(-1, self.n) - m)).sum(0) / w.sum(0))[None, :]
        return (self.y - m.ravel()) / self.err


# ============================================================================ the fit engine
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


@dataclass
class FitResult:
    """Result of one fit.  ``params``: best-fit fit coordinates; ``values``: class values
    (``lam, mu`` or ``Lab``); ``stderr``/``covar`` (lmfit), ``stderr_sandwich`` (per-packing
    score covariance: honest when the components are correlated or non-Gaussian),
    ``bootstrap`` (dict, if run), ``intervals`` (68 % intervals per parameter: profile
    likelihood for ``nu``, else ``value +- stderr`` of the preferred method), ``derived``
    (``lam, mu, K, nu`` with propagated errors for isotropic classes), ``deviance``
    (``-2 log L`` up to a constant, or chi^2), ``ndata``, ``nfree``, ``aic``, ``bic``."""
    spec: ClassSpec
    objective: str
    params: dict
    vary: dict
    stderr: dict
    covar: np.ndarray | None
    covar_names: list
    deviance: float
    ndata: int
    nfree: int
    success: bool
    message: str
    n_packings: int
    q_max: float | None
    problem: object = field(repr=False, default=None)
    stderr_sandwich: dict | None = None
    covar_sandwich: np.ndarray | None = None
    bootstrap: dict | None = None
    intervals: dict = field(default_factory=dict)
    derived: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)
    deviance_parts: dict = field(default_factory=dict)
    bartlett: float = 1.0

    @property
    def deviance_corrected(self):
        """Deviance with the correlation part divided by the Bartlett factor (used by
        model selection; equals ``deviance`` for large ``n_packings``)."""
        parts = self.deviance_parts or {"correlation": self.deviance}
        return sum(v / (self.bartlett if k == "correlation" else 1.0) for k, v in parts.items())

    @property
    def name(self):
        return self.spec.label

    @property
    def values(self):
        return self.spec.values(self.params)

    @property
    def voigt_matrix(self):
        return self.spec.voigt_matrix(self.params)

    @property
    def aic(self):
        return self.deviance + 2 * self.nfree

    @property
    def bic(self):
        return self.deviance + self.nfree * math.log(self.ndata)

    def error(self, name, method="auto"):
        """1-sigma error of a fit parameter: ``'lmfit'``, ``'sandwich'``, ``'bootstrap'`` or
        ``'auto'`` (sandwich if available, else lmfit)."""
        if method == "auto":
            method = "sandwich" if (self.stderr_sandwich and self.n_packings >= 10) else "lmfit"
        src = {"lmfit": self.stderr, "sandwich": self.stderr_sandwich or {},
               "bootstrap": (self.bootstrap or {}).get("stderr", {})}[method]
        return src.get(name)

    def summary(self) -> dict:
        """JSON-serialisable dict of everything reported."""
        def f(x):
            if x is None:
                return None
            x = float(x)
            return x if math.isfinite(x) else None
        par = {}
        for nm, v in self.params.items():
            par[nm] = {"value": f(v), "vary": bool(self.vary[nm]),
                       "stderr_lmfit": f(self.stderr.get(nm)),
                       "stderr_sandwich": f((self.stderr_sandwich or {}).get(nm)),
                       "stderr_bootstrap": f(((self.bootstrap or {}).get("stderr") or {}).get(nm)),
                       "ci68": [f(c) for c in self.intervals[nm]["ci68"]] if nm in self.intervals else None,
                       "ci68_method": self.intervals.get(nm, {}).get("method"),
                       "at_bound": self.intervals.get(nm, {}).get("at_bound", False),
                       "identified": bool(self.vary[nm])}
        out = {"class": self.name, "dim": self.spec.dim, "objective": self.objective,
               "params": par, "class_values": {k: f(v) for k, v in self.values.items()},
               "lambda_inv_voigt": np.asarray(self.voigt_matrix).tolist(),
               "derived": {k: {kk: f(vv) if not isinstance(vv, (list, str, bool)) else vv
                               for kk, vv in d.items()} for k, d in self.derived.items()},
               "deviance": f(self.deviance), "deviance_parts": {k: f(v) for k, v in self.deviance_parts.items()},
               "bartlett": f(self.bartlett), "deviance_corrected": f(self.deviance_corrected), "ndata": int(self.ndata), "nfree": int(self.nfree),
               "aic": f(self.aic), "bic": f(self.bic), "success": bool(self.success),
               "message": str(self.message), "n_packings": int(self.n_packings),
               "q_max": f(self.q_max), "notes": list(self.notes),
               "timing_s": {k: f(v) for k, v in self.timing.items()}}
        if getattr(self, "derived_offsets", None) is not None:
            out["response_offsets"] = [f(x) for x in self.derived_offsets]
        if self.bootstrap:
            out["bootstrap"] = {"n": self.bootstrap["n"], "n_failed": self.bootstrap["n_failed"],
                                "ci68": {k: [f(a), f(b)] for k, (a, b) in self.bootstrap["ci68"].items()}}
        json.dumps(out)
        return out

    def report(self) -> str:
        s = self.summary()
        lines = [f"Fit: class {s['class']} ({s['dim']}D), objective {s['objective']}, "
                 f"{s['n_packings']} packings, q_max = {s['q_max']}",
                 f"  deviance {s['deviance']:.4g} on {s['ndata']} data, {s['nfree']} free "
                 f"(AIC {s['aic']:.4g}, BIC {s['bic']:.4g}); {'converged' if s['success'] else 'NOT CONVERGED'}"]
        fmt = lambda x: "—" if x is None else f"{x:.4g}"
        lines.append(f"  {'param':8s} {'value':>11s} {'err(model)':>11s} {'err(sandw)':>11s} "
                     f"{'err(boot)':>11s}  68% interval")
        for nm, p in s["params"].items():
            ci = "" if p["ci68"] is None else f"[{fmt(p['ci68'][0])}, {fmt(p['ci68'][1])}] ({p['ci68_method']})"
            if p["at_bound"]:
                ci += " one-sided: at bound"
            if not p["vary"]:
                ci = "held fixed: not identified by these data"
            lines.append(f"  {nm:8s} {fmt(p['value']):>11s} {fmt(p['stderr_lmfit']):>11s} "
                         f"{fmt(p['stderr_sandwich']):>11s} {fmt(p['stderr_bootstrap']):>11s}  {ci}")
        for nm, d in s["derived"].items():
            lines.append(f"  {nm:8s} {fmt(d.get('value')):>11s} ± {fmt(d.get('stderr'))}"
                         + ("" if d.get("identified", True) else "  (not identified)"))
        for n_ in s["notes"]:
            lines.append(f"  note: {n_}")
        return "\n".join(lines)


def _prep_corr(data, q_max, objective, weights):
    if not isinstance(data, CorrelationData):
        raise ValueError(f"data must be a CorrelationData, got {type(data).__name__}")
    sel = data.select(q_max)
    return _CorrTerm(sel, objective, weights)


def _as_spec(cls, dim, rotated=False):
    if isinstance(cls, ClassSpec):
        return cls
    return ClassSpec(cls, dim, rotated)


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


def _run(problem, init, fixed, scale_covar, n_packings, q_max, objective, starts=None):
    spec = problem.spec
    t0 = time.perf_counter()
    best = None
    for st in (starts or [{}]):
        ini = dict(init)
        ini.update(st)
        params = spec.parameters(ini, fixed)
        if problem.corr is not None and problem.corr.objective == "wls":
            problem.corr.err = None
            problem.corr.set_weights(problem.corr.model(spec, params.valuesdict())) \
                if problem.corr.weights == "model" else problem.corr.set_weights(None)
        mini, res = _minimize(problem, params, scale_covar)
        if problem.corr is not None and problem.corr.objective == "wls" and problem.corr.weights == "model":
            for _ in range(3):       # IRLS: re-weight with the fitted model, refit
                problem.corr.set_weights(problem.corr.model(spec, res.params.valuesdict()))
                mini, res = _minimize(problem, res.params, scale_covar)
        if best is None or res.chisqr < best[1].chisqr:
            best = (mini, res)
    mini, res = best
    p = res.params.valuesdict()
    vary = {nm: bool(res.params[nm].vary) for nm in spec.fit_names}
    free = [nm for nm in spec.fit_names if vary[nm]]
    stderr = {nm: (res.params[nm].stderr if res.params[nm].stderr is not None else float("nan"))
              for nm in free}
    cov = getattr(res, "covar", None)
    out = FitResult(spec, objective, {k: float(v) for k, v in p.items()}, vary, stderr, cov,
                    list(res.var_names), float(res.chisqr), problem.ndata, len(free),
                    bool(res.success) and cov is not None, str(res.message), n_packings, q_max,
                    problem)
    for nm_, term in (("correlation", problem.corr), ("profile", problem.prof), ("response", problem.resp)):
        if term is not None:
            r_ = term.residual(spec, p)
            out.deviance_parts[nm_] = float(r_ @ r_)
    if problem.corr is not None:
        out.bartlett = float(problem.corr.bartlett)
    if cov is None:
        out.notes.append("lmfit could not estimate the covariance (singular Jacobian or a "
                         "parameter at its bound)")
    out.timing["fit"] = time.perf_counter() - t0
    return out


def _sandwich(res: FitResult):
    """Model (Fisher) covariance and sandwich ``H^-1 Cov(g) H^-1`` from per-packing score
    contributions.  For the Whittle objective the reported ``stderr``/``covar`` are replaced
    by the exact Fisher information ``2 H^-1`` (the Gauss-Newton ``J^T J`` of eigenvalue
    residuals omits the off-diagonal terms in 3D and over-estimates errors)."""
    pr = res.problem
    if pr.corr is None:
        return
    names = [nm for nm in res.spec.fit_names if res.vary[nm]]
    g, H = pr.corr.score_terms(res.spec, res.params, names)
    if H is None:
        return
    Cg = None
    if g is not None and g.shape[0] >= 3:
        Cg = np.cov(g, rowvar=False).reshape(len(names), len(names)) / g.shape[0]
    if pr.resp is not None:
        rt = pr.resp
        steps = [1e-6 * max(abs(res.params[nm]), 1e-3) for nm in names]
        J = []
        for nm, s in zip(names, steps):
            a, b = dict(res.params), dict(res.params)
            a[nm] += s; b[nm] -= s
            J.append((rt.residual(res.spec, a) - rt.residual(res.spec, b)) / (2 * s))
        J = np.stack(J, 1)
        H = H + 2 * J.T @ J
        if Cg is not None:
            Cg = Cg + 4 * J.T @ J            # chi^2 score variance with correct errors
    try:
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return
    if pr.corr.objective == "whittle":
        cov = 2 * Hi
        res.covar, res.covar_names = cov, names
        res.stderr = {nm: float(math.sqrt(max(cov[i, i], 0))) for i, nm in enumerate(names)}
        res.success = bool(res.success or np.all(np.isfinite(cov)))
        res.notes = [n for n in res.notes if not n.startswith("lmfit could not")]
    if Cg is None:
        return
    cov = Hi @ Cg @ Hi
    res.covar_sandwich = cov
    res.stderr_sandwich = {nm: float(math.sqrt(max(cov[i, i], 0))) for i, nm in enumerate(names)}


def _profile_nu(res: FitResult, scale_covar, level=1.0, n_grid=25):
    """68 % profile-likelihood interval of ``nu``: ``{nu: dev(nu) - dev_min <= 1}`` (other
    parameters re-fitted); one-sided when it reaches the bound ``1/2`` (or ``-1``)."""
    pr, spec = res.problem, res.spec
    nu0 = res.params["nu"]
    s = res.error("nu") or res.stderr.get("nu")
    s = s if (s is not None and np.isfinite(s) and s > 0) else 0.05
    dev0 = res.deviance
    others = [nm for nm in spec.fit_names if nm != "nu" and res.vary[nm]]

    def dev_at(nu):
        init = dict(res.params); init["nu"] = nu
        P = spec.parameters(init, fixed={"nu"} | {nm for nm in spec.fit_names if not res.vary[nm]})
        if not others:
            return pr.deviance(P.valuesdict())
        _, r = _minimize(pr, P, scale_covar)
        return float(r.chisqr)

    def edge(direction):
        from scipy.optimize import brentq
        bound = NU_MAX if direction > 0 else NU_MIN
        f = lambda x: dev_at(x) - dev0 - level
        a, step = nu0, 1.3 * s
        for _ in range(n_grid):
            x = float(np.clip(nu0 + direction * step, NU_MIN, NU_MAX))
            fx = f(x)
            if fx > 0:
                break
            a = x
            if x == bound:
                return bound, True
            step *= 2
        else:
            return bound, True
        return float(brentq(f, a, x, xtol=0.01 * s, rtol=1e-6, maxiter=30)), False

    lo, lo_b = edge(-1)
    hi, hi_b = edge(+1)
    res.intervals["nu"] = {"ci68": [lo, hi], "method": "profile likelihood",
                           "at_bound": bool(hi_b and hi == NU_MAX) or bool(lo_b and lo == NU_MIN)}
    if hi_b and hi == NU_MAX:
        res.notes.append("nu: the 68 % profile interval reaches the bound 1/2 (incompressible "
                         "limit): the data give a lower bound only")


def _derived(res: FitResult):
    """(lam, mu, K, nu) with delta-method errors from the preferred covariance."""
    spec = res.spec
    if not spec.iso:
        return
    dim = spec.dim
    p = res.params
    cov_n = res.covar_sandwich if (res.covar_sandwich is not None and res.n_packings >= 10) else res.covar
    names = [nm for nm in spec.fit_names if res.vary[nm]]
    lam, mu = iso_from_K_nu(p["K"], p["nu"], dim)
    out = {"K": {"value": p["K"]}, "nu": {"value": p["nu"]}, "lam": {"value": float(lam)},
           "mu": {"value": float(mu)}, "lam_over_mu": {"value": float(lam / mu)}}
    ident = res.vary["nu"]
    if cov_n is not None:
        cov = np.zeros((2, 2))
        for i, a in enumerate(("K", "nu")):
            for j, b in enumerate(("K", "nu")):
                if a in names and b in names:
                    cov[i, j] = cov_n[names.index(a), names.index(b)]
        h = 1e-7
        def f(K, nu):
            l, m_ = iso_from_K_nu(K, nu, dim)
            return np.array([l, m_, l / m_])
        J = np.stack([(f(p["K"] * (1 + h), p["nu"]) - f(p["K"] * (1 - h), p["nu"])) / (2 * h * p["K"]),
                      (f(p["K"], p["nu"] + h) - f(p["K"], p["nu"] - h)) / (2 * h)], 1)
        cj = J @ cov @ J.T
        out["K"]["stderr"] = float(math.sqrt(cov[0, 0]))
        out["nu"]["stderr"] = float(math.sqrt(cov[1, 1])) if ident else None
        for i, k in enumerate(("lam", "mu", "lam_over_mu")):
            out[k]["stderr"] = float(math.sqrt(max(cj[i, i], 0))) if ident else None
    for k in ("nu", "lam", "mu", "lam_over_mu"):
        out[k]["identified"] = bool(ident)
    if "nu" in res.intervals and ident:
        a, b = res.intervals["nu"]["ci68"]
        ci = [iso_from_K_nu(p["K"], x, dim) for x in (a, b)]
        out["nu"]["ci68"] = [a, b]
        if res.intervals["nu"]["at_bound"] and b >= NU_MAX:
            for k in ("lam", "lam_over_mu"):
                out[k]["stderr"] = None
                out[k]["note"] = "nu at the bound 1/2: lam/mu unbounded above; lower bound only"
        out["lam_over_mu"]["ci68_from_nu_profile"] = [float(c[0] / c[1]) if x < NU_MAX else float("inf")
                                                     for c, x in zip(ci, (a, b))]
    res.derived = out


def _finish(res, scale_covar, profile=True):
    _sandwich(res)
    for nm in res.spec.fit_names:
        if not res.vary[nm]:
            continue
        e = res.error(nm)
        if nm == "nu" and profile:
            continue
        if e is not None and np.isfinite(e):
            res.intervals[nm] = {"ci68": [res.params[nm] - e, res.params[nm] + e],
                                 "method": "sandwich" if (res.stderr_sandwich and res.n_packings >= 10) else "model",
                                 "at_bound": False}
    if res.spec.iso and res.vary.get("nu") and profile:
        t = time.perf_counter()
        _profile_nu(res, scale_covar)
        res.timing["profile"] = time.perf_counter() - t
    _derived(res)
    if res.spec.dim == 2 and not res.vary.get(res.spec.gauge_param() or "", True):
        g = res.spec.gauge_param()
        res.notes.append(f"2D correlations fix the action only up to one direction: {g} held at "
                         f"{res.params[g]:.4g} (gauge); "
                         + ("only K_2D is identified, lam and mu are not" if res.spec.iso else
                            "fit the response jointly (fit_joint) to identify it"))
    return res


def _bootstrap(res: FitResult, fitter, n_boot, seed):
    """Refit ``n_boot`` resamples of the packings; std and 16/84 percentiles."""
    data = res.problem.corr.data if res.problem.corr is not None else None
    if data is None or data.samples is None:
        raise ValueError("bootstrap needs per-packing samples")
    rng = np.random.default_rng(seed)
    P = data.samples.shape[0]
    vals, fails = [], 0
    t = time.perf_counter()
    for _ in range(int(n_boot)):
        idx = rng.integers(0, P, P)
        try:
            r = fitter(data.resample(idx), dict(res.params))
            vals.append([r.params[nm] for nm in res.spec.fit_names])
        except Exception:           # a failed replicate is counted, never hidden
            fails += 1
    v = np.array(vals)
    names = res.spec.fit_names
    res.bootstrap = {"n": len(vals), "n_failed": fails,
                     "stderr": {nm: float(v[:, i].std(ddof=1)) for i, nm in enumerate(names) if res.vary[nm]},
                     "ci68": {nm: (float(np.percentile(v[:, i], 16)), float(np.percentile(v[:, i], 84)))
                              for i, nm in enumerate(names) if res.vary[nm]},
                     "samples": v}
    res.timing["bootstrap"] = time.perf_counter() - t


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
    fx = set(fixed)
    if spec.dim == 2:
        fx.add(spec.gauge_param())
    if starts is None and spec.rotated:
        starts = [{a: v for a in spec.angles} for v in (0.0, 0.4, -0.4)]
    sc = objective == "wls"
    res = _run(pr, init, fx, sc, data.n_packings, q_max, objective, starts)
    _finish(res, sc, profile)
    if bootstrap:
        fitter = lambda d, ini: _run(_Problem(spec, corr=_prep_corr(d, q_max, objective, weights)),
                                     ini, fx, sc, d.n_packings, q_max, objective)
        _bootstrap(res, fitter, bootstrap, seed)
    return res


def fit_profile(prof: AngularProfileData, cls="isotropic", rotated=False, init=None,
                nu_ref=0.25, fixed=()) -> FitResult:
    """WLS fit of an angular profile (bin-centre model; errors from ``prof.err``; the
    components are correlated, so the lmfit errors are indicative only)."""
    term = _ProfileTerm(prof)
    spec = _as_spec(cls, term.dim, rotated)
    pr = _Problem(spec, prof=term)
    if init is None:
        init = spec.initial(K=_guess_K(spec, prof=term), nu=nu_ref)
    fx = set(fixed)
    if spec.dim == 2:
        fx.add(spec.gauge_param())
    starts = [{a: v for a in spec.angles} for v in (0.0, 0.4, -0.4)] if spec.rotated else None
    res = _run(pr, init, fx, True, prof.n_packings, prof.q_max, "wls-profile", starts)
    return _finish(res, True, profile=False)


def fit_joint(data: CorrelationData, response: ResponseData, cls="isotropic", q_max=None,
              objective="whittle", weights="model", rotated=False, init=None, nu_ref=0.25,
              fixed=(), n_max=None, fit_offset=False, bootstrap=0, seed=0,
              profile=True, starts=None) -> FitResult:
    """Joint fit of correlations (fix the scale: ``K``) and the angular point-force response
    (fixes the ratios: ``nu``), all parameters free in 2D as well.  Objective: correlation
    deviance + response chi^2 (both ``-2 log L``).  ``n_max``: response lattice modes per
    axis; ``fit_offset``: profile out a uniform stress offset per component (counted in
    ``nfree``)."""
    spec = _as_spec(cls, data.dim, rotated)
    if response.dim != data.dim:
        raise ValueError(f"response is {response.dim}D but correlations are {data.dim}D")
    corr = _prep_corr(data, q_max, objective, weights)
    rt = _RespTerm(response, n_max, fit_offset)
    pr = _Problem(spec, corr=corr, resp=rt)
    if init is None:
        init = spec.initial(K=_guess_K(spec, corr=corr), nu=nu_ref)
    if starts is None and spec.iso:
        starts = [{"nu": v} for v in (nu_ref, 0.0, 0.45)]
    sc = objective == "wls"
    res = _run(pr, init, set(fixed), sc, data.n_packings, q_max, objective + "+response", starts)
    if fit_offset:
        res.nfree += rt.n
        res.derived_offsets = rt.offsets(spec, res.params).tolist()
        res.notes.append(f"response: uniform offsets per component profiled out "
                         f"({np.array2string(np.asarray(res.derived_offsets), precision=4)})")
    _finish(res, sc, profile)
    if bootstrap:
        fitter = lambda d, ini: _run(_Problem(spec, corr=_prep_corr(d, q_max, objective, weights), resp=rt),
                                     ini, set(fixed), sc, d.n_packings, q_max, objective)
        _bootstrap(res, fitter, bootstrap, seed)
    return res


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
