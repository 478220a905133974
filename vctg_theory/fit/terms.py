"""Terms of a fit objective: each one is ``-2 log L`` (up to a constant) of one kind of data.

Every term implements the :class:`Term` protocol, so the engine treats them alike and a
joint fit is a list of terms:

* :class:`CorrelationTerm` -- lattice correlations: the Whittle (projected Gaussian-field)
  likelihood, or weighted least squares (``'wls'``, data or model weights, re-weighted);
* :class:`ProfileTerm` -- WLS on angular-profile bins;
* :class:`ResponseTerm` -- chi^2 of the angular point-force response.

Whittle: ``P * E^T C_hat E`` is complex Wishart with ``P`` packings on the transverse
subspace ``{q_i sigma_ij = 0}`` (rank 1 in 2D, 3 in 3D; basis ``E``); the deviance is
``2 P sum_q sum_k (l_k - 1 - log l_k)`` over the eigenvalues ``l_k`` of
``M^{-1} E^T C_hat E`` and the residuals are the signed deviance residuals (``k`` per ``q``).
Only one of each ``+-q`` pair is used (``C(-q) = conj C(q)`` per packing).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Literal, Protocol

import numpy as np
from scipy import special

from ..array_types import ArrayLike, FloatArray
from ..pointforce import PointForceModel
from ..voigt import voigt_size
from .data import AngularProfileData, CorrelationData, ResponseData
from .spec import ClassSpec, transverse_basis

__all__ = ["Term", "CorrelationTerm", "ProfileTerm", "ResponseTerm", "OBJECTIVES", "WEIGHTS"]

OBJECTIVES = ("whittle", "wls")
WEIGHTS = ("model", "data")
_FD_STEP = 1e-6


class Term(Protocol):
    """What the engine needs of one term of the objective."""

    name: str  #: "correlation", "profile" or "response"
    ndata: int  #: real data degrees of freedom (BIC)
    n_residuals: int  #: length of :meth:`residual` (constant: lmfit needs a fixed size)
    n_packings: int
    bartlett: float  #: E[deviance]/dof at the truth (selection divides by it); 1 if exact
    reweights: bool  #: :meth:`prepare` changes the weights (iteratively re-weighted)
    fisher_exact: bool  #: 2 H^-1 is the exact covariance (likelihood terms)
    extra_dof: int  #: parameters profiled out inside the term (counted in nfree)

    def prepare(self, spec: ClassSpec, p: Mapping[str, float]) -> None:
        """Called before each fit iteration at ``p`` (a re-weighting term updates its weights)."""

    def residual(self, spec: ClassSpec, p: Mapping[str, float]) -> FloatArray:
        """The term's residual vector at ``p`` (length ``n_residuals``)."""

    def information(
        self, spec: ClassSpec, p: Mapping[str, float], names: Sequence[str]
    ) -> tuple[FloatArray, FloatArray | None]:
        """``(H [k, k], Cg [k, k] or None)`` in ``names``: the Hessian of the term's deviance
        and the covariance of its gradient (None: not estimated)."""
        ...

    def resample(self, idx: ArrayLike) -> Term:
        """The term on the bootstrap replicate of packings ``idx`` (itself when fixed)."""
        ...


def _finite_difference(
    fn: Callable[[dict[str, float]], FloatArray], p: Mapping[str, float], names: Sequence[str]
) -> list[FloatArray]:
    """Central differences of ``fn(p)`` in each of ``names`` -> list of arrays."""
    out = []
    for nm in names:
        s = _FD_STEP * max(abs(p[nm]), 1e-3)
        a, b = dict(p), dict(p)
        a[nm] += s
        b[nm] -= s
        out.append((fn(a) - fn(b)) / (2 * s))
    return out


def _error_vector(e: ArrayLike) -> FloatArray:
    """Errors with non-finite -> inf (zero weight) and a floor at 1e-8 x the largest."""
    e = np.asarray(e, float)
    fin = np.isfinite(e)
    if not np.any(fin):
        raise ValueError("every standard error is non-finite")
    e = np.where(fin, e, np.inf)
    return np.maximum(e, 1e-8 * np.max(np.abs(e[fin])))


class CorrelationTerm:
    """Correlation data at ``0 < |q| <= q_max`` (one of each ``+-q``).

    ``objective``: ``'whittle'`` (default) or ``'wls'`` (all ``n(n+1)/2`` real components
    weighted by ``weights='data'`` (measured ``C_err``) or ``'model'`` (Gaussian-field variance
    ``(C_aa C_bb + C_ab^2)/2P`` of the model, re-weighted; floored at the measured s.e.)).
    """

    name = "correlation"
    extra_dof = 0

    def __init__(
        self,
        data: CorrelationData,
        q_max: float | None = None,
        objective: Literal["whittle", "wls"] = "whittle",
        weights: Literal["model", "data"] = "model",
    ):
        if not isinstance(data, CorrelationData):
            raise ValueError(f"data must be a CorrelationData, got {type(data).__name__}")
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
        if weights not in WEIGHTS:
            raise ValueError(f"weights must be one of {WEIGHTS}, got {weights!r}")
        self.source, self.q_max = data, q_max
        self.data = data = data.select(q_max)
        self.objective, self.weights = objective, weights
        self.P = self.n_packings = data.n_packings
        self.dim = data.dim
        n = data.n
        self.fisher_exact = objective == "whittle"
        self.reweights = objective == "wls" and weights == "model"
        if objective == "whittle":
            self.E = transverse_basis(data.q)
            self.k = self.E.shape[-1]
            if self.P < self.k:
                raise ValueError(
                    f"objective='whittle' needs n_packings >= {self.k} in {self.dim}D "
                    f"(got {self.P}); use objective='wls'"
                )
            ch = np.einsum("qak,qab,qbl->qkl", self.E, data.C, self.E)
            self.chat = 0.5 * (ch + np.conj(np.swapaxes(ch, -1, -2)))
            self.ndata = self.chat.shape[0] * self.k * self.k  # real dof of a k x k Hermitian
            self.n_residuals = self.chat.shape[0] * self.k  # one per eigenvalue
            # Bartlett factor: E[deviance_q] / k^2 at the truth for a complex Wishart with
            # P degrees of freedom (1 + O(1/P); 3D, P = 8: 1.14); selection divides by it so
            # that likelihood-ratio statistics are chi^2.
            P, k = self.P, self.k
            self.bartlett = float(
                2 * P * (k * np.log(P) - sum(special.digamma(P - i) for i in range(k))) / k**2
            )
        else:
            self.iu = np.triu_indices(n)
            self.y = data.C.real[:, self.iu[0], self.iu[1]].ravel()
            if data.C_err is None and weights == "data":
                raise ValueError("weights='data' needs C_err")
            self.err_data = (
                data.C_err.real[:, self.iu[0], self.iu[1]].ravel()
                if data.C_err is not None
                else np.full(self.y.shape, np.nan)
            )
            self.err = None
            self.ndata = self.n_residuals = self.y.size
            self.bartlett = 1.0

    def model(self, spec: ClassSpec, p: Mapping[str, float]) -> FloatArray:
        C = spec.correlator(self.data.q, p)
        # the ensemble-mean leak is real (the ensemble is parity symmetric, like the model);
        # its measured imaginary part is noise, as the data's is
        return C if self.data.leak is None else C + self.data.leak.real

    def amplitude_guess(self) -> float:
        """``K`` of the unit isotropic model scaled to the data's amplitude (a start value)."""
        iso = ClassSpec("isotropic", self.dim)
        Cm = iso.correlator(self.data.q, {"K": 1.0, "nu": 0.25})
        den = np.sum(np.abs(Cm))
        C = self.data.C if self.data.leak is None else self.data.C - self.data.leak
        return float(np.sum(np.abs(C.real)) / den) if den > 0 else 1.0

    def prepare(self, spec: ClassSpec, p: Mapping[str, float]) -> None:
        """WLS: fix the errors (``'data'``, or the model variances at ``p``)."""
        if self.objective != "wls":
            return
        if self.weights == "data":
            self.err = _error_vector(self.err_data)
            return
        Cm = self.model(spec, p)
        Cd = np.diagonal(Cm, axis1=-2, axis2=-1)
        i, j = self.iu
        e = np.sqrt((Cd[:, i] * Cd[:, j] + Cm[:, i, j] ** 2) / (2 * self.P)).ravel()
        # Where the transverse model predicts ~0 variance but the measurement carries power
        # (grain-scale and mean-subtraction terms) model weights alone blow up and bias K 4-6x.
        if np.any(np.isfinite(self.err_data)):
            e = np.fmax(e, self.err_data)
        self.err = _error_vector(e)

    def residual(self, spec: ClassSpec, p: Mapping[str, float]) -> FloatArray:
        Cm = self.model(spec, p)
        if self.objective == "wls":
            if self.err is None:
                self.prepare(spec, p)
            return (self.y - Cm[:, self.iu[0], self.iu[1]].ravel()) / self.err
        M = np.einsum("qak,qab,qbl->qkl", self.E, Cm, self.E)
        M = 0.5 * (M + np.swapaxes(M, -1, -2))
        if self.k == 1:
            if np.any(M[:, 0, 0] <= 0):
                raise np.linalg.LinAlgError(
                    "model correlator not positive on the transverse subspace"
                )
            lam = (self.chat[:, 0, 0].real / M[:, 0, 0])[:, None]
        else:
            Lc = np.linalg.cholesky(M)
            X = np.linalg.solve(Lc, self.chat)
            A = np.linalg.solve(Lc, np.conj(np.swapaxes(X, -1, -2)))
            lam = np.linalg.eigvalsh(0.5 * (A + np.conj(np.swapaxes(A, -1, -2))))
        lam = np.maximum(lam, 1e-300)
        dev = 2 * self.P * (lam - 1 - np.log(lam))
        return (np.sign(lam - 1) * np.sqrt(np.maximum(dev, 0))).ravel()

    def information(
        self, spec: ClassSpec, p: Mapping[str, float], names: Sequence[str]
    ) -> tuple[FloatArray, FloatArray | None]:
        """``(H [k, k], Cg [k, k] or None)``: Gauss-Newton Hessian of the deviance and the
        covariance of its gradient estimated from the per-packing scores (None without
        per-packing samples or with fewer than 3 packings)."""
        S = self.data.samples
        dC = _finite_difference(lambda pp: self.model(spec, pp), p, names)
        C0 = self.model(spec, p)
        P = 0 if S is None else S.shape[0]
        k = len(names)
        if self.objective == "wls":
            if self.err is None:
                self.prepare(spec, p)
            m0 = C0[:, self.iu[0], self.iu[1]].ravel()
            J = np.stack([d[:, self.iu[0], self.iu[1]].ravel() for d in dC], 1)
            w = 1.0 / self.err**2
            H = 2 * J.T @ (J * w[:, None])
            g = None
            if S is not None:
                y_p = S.real[:, :, self.iu[0], self.iu[1]].reshape(P, -1)
                g = -2 * ((y_p - m0) * w) @ J
        else:
            E = self.E
            Mi = np.linalg.inv(np.einsum("qak,qab,qbl->qkl", E, C0, E))
            Sp = None if S is None else np.einsum("qak,pqab,qbl->pqkl", E, S, E)
            g = None if S is None else np.empty((P, k))
            Dm = []
            for j, d in enumerate(dC):
                dM = np.einsum("qak,qab,qbl->qkl", E, d, E)
                if g is not None:
                    dMi = -Mi @ dM @ Mi
                    dlog = np.trace(Mi @ dM, axis1=-2, axis2=-1).sum()
                    g[:, j] = 2 * self.P * (np.einsum("qkl,pqlk->p", dMi, Sp).real + dlog)
                Dm.append(dM)
            H = np.empty((k, k))
            for i in range(k):
                for j in range(k):
                    H[i, j] = (
                        2
                        * self.P
                        * np.trace(Mi @ Dm[i] @ Mi @ Dm[j], axis1=-2, axis2=-1).sum().real
                    )
        Cg = (
            np.cov(g, rowvar=False).reshape(k, k) / g.shape[0]
            if g is not None and g.shape[0] >= 3
            else None
        )
        return H, Cg

    def resample(self, idx: ArrayLike) -> CorrelationTerm:
        return CorrelationTerm(self.source.resample(idx), self.q_max, self.objective, self.weights)


class ProfileTerm:
    """WLS on angular-profile bins (bin-centre model); the components are correlated, so
    its errors are indicative only."""

    name = "profile"
    bartlett = 1.0
    reweights = False
    fisher_exact = False
    extra_dof = 0

    def __init__(self, prof: AngularProfileData):
        if not isinstance(prof, AngularProfileData):
            raise ValueError(f"prof must be an AngularProfileData, got {type(prof).__name__}")
        self.prof = prof
        self.qh, v, e = prof.directions()
        self.dim = self.qh.shape[1]
        self.iu = np.triu_indices(voigt_size(self.dim))
        self.y = v.real[:, self.iu[0], self.iu[1]].ravel()
        self.err = _error_vector(e.real[:, self.iu[0], self.iu[1]].ravel())
        self.factor = 1.0 if prof.kind == "mean" else prof.q_max**self.dim / self.dim
        self.ndata = self.n_residuals = self.y.size
        self.n_packings = prof.n_packings

    def amplitude_guess(self) -> float:
        iso = ClassSpec("isotropic", self.dim)
        Cm = iso.correlator(self.qh, {"K": 1.0, "nu": 0.25}) * self.factor
        den = np.sum(np.abs(Cm[:, self.iu[0], self.iu[1]]))
        return float(np.sum(np.abs(self.y)) / den) if den > 0 else 1.0

    def prepare(self, spec: ClassSpec, p: Mapping[str, float]) -> None:
        return None

    def model(self, spec: ClassSpec, p: Mapping[str, float]) -> FloatArray:
        return spec.correlator(self.qh, p) * self.factor

    def residual(self, spec: ClassSpec, p: Mapping[str, float]) -> FloatArray:
        Cm = self.model(spec, p)
        return (self.y - Cm[:, self.iu[0], self.iu[1]].ravel()) / self.err

    def information(
        self, spec: ClassSpec, p: Mapping[str, float], names: Sequence[str]
    ) -> tuple[FloatArray, FloatArray | None]:
        J = np.stack(_finite_difference(lambda pp: self.residual(spec, pp), p, names), 1)
        return 2 * J.T @ J, None

    def resample(self, idx: ArrayLike) -> ProfileTerm:
        return self


class ResponseTerm:
    """chi^2 of the angular point-force response (:class:`~vctg_theory.pointforce.PointForceModel`
    on the lattice of the data's cell ``resp.h``).

    ``n_max``: lattice modes per axis of the model; ``fit_offset``: one uniform stress
    offset per component (a uniform change the theory's ``q = 0`` mode cannot fix), profiled
    out analytically and counted in ``extra_dof``.  Held fixed under the bootstrap.  With
    ``resp.component_corr`` the chi^2 is generalised least squares within each sector
    (covariance ``D R D``); sectors stay independent of each other.
    """

    name = "response"
    bartlett = 1.0
    reweights = False
    fisher_exact = True

    def __init__(self, resp: ResponseData, n_max: int | None = None, fit_offset: bool = False):
        if not isinstance(resp, ResponseData):
            raise ValueError(f"resp must be a ResponseData, got {type(resp).__name__}")
        self.resp = resp
        self.dim = resp.dim
        self.n = voigt_size(self.dim)
        self.forward = PointForceModel(resp.protocol, self.dim, n_max, h=resp.h)
        self.y = resp.value.ravel()
        self.err = _error_vector(resp.err.ravel())
        # correlated components: whiten each sector by the inverse Cholesky factor of its
        # covariance D R D (D its errors, R the pooled component correlation)
        self.whiten = None
        if resp.component_corr is not None:
            D = resp.err[:, :, None] * resp.err[:, None, :]
            self.whiten = np.linalg.inv(
                np.linalg.cholesky(D * resp.component_corr[None])
            )  # [nt, n, n]
        self.fit_offset = bool(fit_offset)
        self.extra_dof = self.n if self.fit_offset else 0
        self.ndata = self.n_residuals = self.y.size
        self.n_packings = resp.n_packings

    def model(self, spec: ClassSpec, p: Mapping[str, float]) -> FloatArray:
        """Model response ``[n_theta, n]`` (no offsets)."""
        green, rotation = spec.green_in_frame(p)
        return self.forward.response(green, self.resp.F, rotation)

    def offsets(self, spec: ClassSpec, p: Mapping[str, float]) -> FloatArray:
        """Best uniform offsets ``[n]`` (weighted mean of data - model); zeros unless
        ``fit_offset``."""
        if not self.fit_offset:
            return np.zeros(self.n)
        d = self.y.reshape(-1, self.n) - self.model(spec, p)
        if self.whiten is not None:
            Ci = np.swapaxes(self.whiten, 1, 2) @ self.whiten  # [nt, n, n] inverse covariances
            return np.linalg.solve(Ci.sum(0), np.einsum("tij,tj->i", Ci, d))
        w = 1.0 / self.err.reshape(-1, self.n) ** 2
        return (w * d).sum(0) / w.sum(0)

    def prepare(self, spec: ClassSpec, p: Mapping[str, float]) -> None:
        return None

    def residual(self, spec: ClassSpec, p: Mapping[str, float]) -> FloatArray:
        m = self.model(spec, p) + self.offsets(spec, p)[None, :]
        if self.whiten is not None:
            d = self.y.reshape(-1, self.n) - m
            return np.einsum("tij,tj->ti", self.whiten, d).ravel()
        return (self.y - m.ravel()) / self.err

    def information(
        self, spec: ClassSpec, p: Mapping[str, float], names: Sequence[str]
    ) -> tuple[FloatArray, FloatArray | None]:
        """chi^2 with correct errors: ``H = 2 J^T J`` and gradient covariance ``4 J^T J``."""
        J = np.stack(_finite_difference(lambda pp: self.residual(spec, pp), p, names), 1)
        return 2 * J.T @ J, 4 * J.T @ J

    def resample(self, idx: ArrayLike) -> ResponseTerm:
        return self
