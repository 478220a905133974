"""Gaussian stress-field sampler: fields whose correlations are exactly the theory's.

The cheap "continuum scene": draw stress fields on a periodic grid whose Fourier
correlations are the kernel ``C(q)`` of :func:`vctg_theory.correlator`, with Gauss's law
``q_i sigma_ij(q) = 0`` exact at every lattice ``q``.

Fourier normalisation (the same lattice-sum convention as the measurement,
docs/conventions.md: Fourier sign, measurements; grid cell volume ``v = V / N_cells`` plays the
grain volume)::

    sigma(q) = sum_cells v sigma(r_c) exp(+i q.r_c)          q = 2 pi n / L
    sigma(r_c) = (1/V) sum_q sigma(q) exp(-i q.r_c)

and the draw is built so that ``<sigma_a(q) sigma_b(-q)> = C_ab(q)`` *exactly* (in
expectation, every lattice ``q != 0``), i.e. the same quantity ``StressCorrelation``
estimates from packings: a sampled field is a drop-in "packing" for the measurement.
``sigma(q = 0) = 0`` (mean subtracted, as the measurement does).

Construction: ``C(q) = F F^T`` with ``F = U sqrt(w)`` from the eigen-decomposition of the
real symmetric PSD kernel (rank ``d(d-1)/2``: its range is the transverse subspace, so
``T(q) F = 0``); ``sigma(q) = F (z1 + i z2)/sqrt 2`` with ``z ~ N(0, 1)``, then
Hermitian-symmetrised ``sigma(q) <- (sigma(q) + conj sigma(-q)) / sqrt 2`` (self-conjugate
Nyquist points: ``sqrt 2 Re sigma``), which keeps the covariance ``C`` (C is even in q) and
makes ``sigma(r)`` real.  Modes on the Nyquist planes (``|n_i| = N_i/2`` for even
``N_i``) are set to zero: there ``-n mod N`` is not ``-q`` and no real field is transverse at
both; the default ``q_max`` of :func:`vctg_theory.fit.synthetic.synthetic_correlation_data`
(:func:`nyquist_q_max`) stays inside them.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .kernels import correlator
from .voigt import check_dim, voigt_size

__all__ = ["StressFieldSampler", "sample_stress_fields", "lattice", "nyquist_q_max"]

_TWO_PI = 2.0 * np.pi


def _grid_spec(grid, box, dim=None):
    shape = (int(grid),) * (dim or 2) if np.ndim(grid) == 0 else tuple(int(g) for g in grid)
    if dim is not None and len(shape) != dim:
        raise ValueError(f"grid must have {dim} axes for a {dim}D class, got {shape}")
    if len(shape) not in (2, 3) or any(g < 2 for g in shape):
        raise ValueError(f"grid must be 2 or 3 integers >= 2, got {grid!r}")
    L = np.asarray(box, dtype=float)
    L = np.full(len(shape), float(L)) if L.ndim == 0 else L
    if L.shape != (len(shape),) or np.any(~np.isfinite(L)) or np.any(L <= 0):
        raise ValueError(f"box must be a positive scalar or one length per axis, got {box!r}")
    return shape, L


def lattice(grid, box=1.0):
    """FFT-ordered lattice wave vectors ``q [*grid, d]`` (``q = 2 pi n / L``, n in numpy
    ``fftfreq`` order) and the integer vectors ``n [*grid, d]``."""
    shape, L = _grid_spec(grid, box)
    ns = [np.fft.fftfreq(g, 1.0 / g).round().astype(int) for g in shape]
    nvec = np.stack(np.meshgrid(*ns, indexing="ij"), -1)
    return nvec * (_TWO_PI / L), nvec


def _conj_index(shape):
    """Index arrays of ``-n`` (mod grid) for every FFT-ordered lattice point."""
    idx = np.meshgrid(*[(-np.arange(g)) % g for g in shape], indexing="ij")
    return tuple(idx)


class StressFieldSampler:
    """Draw Gaussian stress fields with the theory's correlations on a periodic grid.

    ``StressFieldSampler(m, values, grid, box=1.0)``: ``m`` a :class:`ModulusClass` (or a
    callable kernel ``C(q, **values)`` with ``.m``), ``values`` its parameters, ``grid``
    points per axis (int or tuple), ``box`` side(s) ``L``.  The factor ``F(q)`` is computed
    once; :meth:`fourier` / :meth:`real` draw fields (``seed`` or a ``numpy`` Generator).
    """

    def __init__(self, m, values: Mapping[str, float], grid, box=1.0, kernel=None):
        self.m = m
        self.dim = check_dim(m.dim)
        self.n = voigt_size(self.dim)
        self.shape, self.L = _grid_spec(grid, box, self.dim)
        self.values = dict(values)
        m.effective_compliance(**self.values)  # names + positivity
        self.q, self.nvec = lattice(self.shape, self.L)
        self.V = float(np.prod(self.L))
        self.cell = self.V / float(np.prod(self.shape))
        K = kernel if kernel is not None else correlator(m)
        qf = self.q.reshape(-1, self.dim)
        zero = ~np.any(qf != 0, axis=1)
        C = np.zeros((qf.shape[0], self.n, self.n))
        C[~zero] = K(qf[~zero], **self.values)
        C = 0.5 * (C + np.swapaxes(C, -1, -2))
        w, U = np.linalg.eigh(C)
        w = np.clip(w, 0.0, None)
        w[:, : self.dim] = 0.0  # rank n - d: drop the d rounding-level (non-transverse) modes
        U[:, :, : self.dim] = 0.0
        self._F = (U * np.sqrt(w)[:, None, :]).reshape(self.shape + (self.n, self.n))
        self.C_theory = C.reshape(self.shape + (self.n, self.n))
        self._conj = _conj_index(self.shape)
        nv = self.nvec.reshape(-1, self.dim)
        shp = np.array(self.shape)
        #: modes on a Nyquist plane (|n_i| = N_i/2, even N_i): zeroed -- there the partner
        #: -n (mod N) is not -q, so no real field can be transverse at both
        self.nyquist = np.any((shp % 2 == 0) & (np.abs(nv) == shp // 2), axis=1).reshape(self.shape)

    @staticmethod
    def rng(seed) -> np.random.Generator:
        """``seed`` if it is a Generator, else ``numpy.random.default_rng(seed)``."""
        return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    def nyquist_q_max(self) -> float:
        """Radius of the largest sphere inside the grid's Nyquist cube (1/L)."""
        return nyquist_q_max(self.shape, self.L)

    def fourier(self, seed=None, n_samples: int | None = None) -> np.ndarray:
        """Fourier fields ``sigma(q)`` complex ``[*grid, n]`` (FFT order, lattice-sum
        normalisation of the module docstring); ``[n_samples, *grid, n]`` if given."""
        rng = self.rng(seed)
        if n_samples is not None:
            return np.stack([self.fourier(rng) for _ in range(int(n_samples))])
        z = (
            rng.standard_normal(self.shape + (self.n,))
            + 1j * rng.standard_normal(self.shape + (self.n,))
        ) / np.sqrt(2.0)
        s = np.einsum("...ab,...b->...a", self._F, z)
        s = (s + np.conj(s[self._conj])) / np.sqrt(2.0)
        s[(0,) * self.dim] = 0.0
        s[self.nyquist] = 0.0
        return s

    def real(self, seed=None, n_samples: int | None = None, return_fourier: bool = False):
        """Real-space fields ``sigma(r_c)`` ``[*grid, n]`` (Voigt, stress units: the inverse
        of the lattice sum, ``(1/V) sum_q sigma(q) exp(-i q.r_c)``) at ``r_c = L i / grid``."""
        s = self.fourier(seed, n_samples)
        axes = tuple(range(s.ndim - 1 - self.dim, s.ndim - 1))
        r = np.fft.fftn(s, axes=axes).real / self.V
        return (r, s) if return_fourier else r

    def coords(self):
        """Grid coordinates, one array per axis (``r_c = L i / N``)."""
        return [np.arange(g) * (L / g) for g, L in zip(self.shape, self.L)]

    def positions(self) -> np.ndarray:
        """Cell positions ``[N_cells, d]`` (for a ``StressField``: ``stresses = cell * sigma``)."""
        return np.stack(np.meshgrid(*self.coords(), indexing="ij"), -1).reshape(-1, self.dim)


def sample_stress_fields(m, values, grid, box=1.0, n_samples=1, seed=None, space="real"):
    """Convenience: ``space='real'`` -> ``[n_samples, *grid, n]`` real fields, ``'fourier'``
    -> complex Fourier fields (FFT order), ``'both'`` -> ``(real, fourier)``."""
    smp = StressFieldSampler(m, values, grid, box)
    if space == "fourier":
        return smp.fourier(seed, n_samples)
    if space == "real":
        return smp.real(seed, n_samples)
    if space == "both":
        return smp.real(seed, n_samples, return_fourier=True)
    raise ValueError(f"space must be 'real', 'fourier' or 'both', got {space!r}")


def nyquist_q_max(shape, L) -> float:
    """``min_i 2 pi floor(N_i / 2) / L_i``: the largest |q| sphere inside the Nyquist cube."""
    return float(np.min(_TWO_PI / np.asarray(L, float) * (np.array(shape) // 2)))
