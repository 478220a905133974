"""Point-force response model and the joint correlation + response fit of :mod:`vctg_theory.fit`."""
from __future__ import annotations

import numpy as np
from scipy import special

from .fitdata import CorrelationData, ResponseData
from .fitmodels import _as_spec
from .fitobjectives import _guess_K, _prep_corr, _Problem
from .fitresult import FitResult, _bootstrap, _finish, _run
from .voigt import voigt_size

__all__ = ["fit_joint"]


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
