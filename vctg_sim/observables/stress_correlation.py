"""Fourier-space and real-space stress correlations of jammed packings.

Conventions (docs/conventions.md: Voigt order, Fourier sign, measurements):

* Voigt order 2D ``(xx, yy, xy)``, 3D ``(xx, yy, zz, xy, xz, yz)``, tensor components.
* Forward transform as a lattice sum over grains, ``f(q) = sum_g f_g exp(+i q.r_g)``,
  on the box lattice ``q = 2 pi n / L`` with ``0 < |q| <= q_max`` (``n`` integer vector).
* ``Delta sigma^p(q) = sum_g sigma_g exp(+i q.r_g)`` over the non-rattlers of packing
  ``p``, no ``1/N`` factor (estimator ``'force_balanced'``, the default: force balance makes
  ``q_i sigma_ij(q)`` vanish up to grain-scale corrections, as the theory's Gauss law
  demands).  Estimator ``'paper'`` subtracts each packing's mean grain stress first, which
  adds ``-sigma_bar rho(q)`` (``rho(q) = sum_g exp(+i q.r_g)``), a term that is *not*
  divergence free; its contribution to ``C`` (the leak) is measured alongside from the same
  packings (:func:`mean_subtraction_leak`).  ``C_ab(q) = <Delta sigma_a(q)
  Delta sigma_b(-q)>_p = <Delta sigma_a(q) conj(Delta sigma_b(q))>_p`` (the fields are real).

General periodic cell: ``box`` may be a :class:`vctg_sim.packing.cell.Cell` ``h`` (sheared or
rectangular; a :class:`~vctg_sim.packing.jammed.Packing` with a ``cell`` brings its own).  The
lattice is then ``q = 2 pi h^-T n`` (lab frame; angular and radial profiles bin these lab
``q``) and the lattice sum is the unit-cube sum over the reduced coordinates
``s = h^-1 r`` (``q . r = 2 pi n . s``); real-space grids tile the cell in reduced
coordinates.

Units: grain stresses are force moments (force x length, energy scale eps = 1, L = 1);
``Delta sigma(q)`` has the same units, ``C`` their square.  ``q`` is in units of 1/L.

Main objects

* :func:`q_lattice` -- the lattice ``q`` vectors.
* :func:`fourier_sum` -- fast lattice sum (separable per-axis phase factors + BLAS),
  :func:`fourier_sum_direct` -- the O(N nq) reference.
* :class:`StressField` -- raw positions + per-grain stresses (e.g. experimental data),
  accepted everywhere a ``Packing`` is.
* :class:`StressCorrelation` -- freud-style accumulator over packings: ``C``, standard
  errors, angular profiles (2D: theta; 3D: (theta, Phi) for Hammer plots), radial
  profiles, pressure correlation, inverse transform to real space.
* :func:`coarse_grain` and :class:`RealSpaceCorrelation` -- box-averaged stress field on
  a grid and its real-space correlation map by FFT (in :mod:`vctg_sim.observables.realspace_map`;
  the input
  types in :mod:`vctg_sim.observables.grain_stress`; both re-exported here).
* :func:`hammer` -- the paper's Hammer projection, :func:`divergence` -- ``q_i C_(ij),b``
  (Gauss-law check), :func:`gauss_residual` -- ``|q . sigma(q)| / (|q| |sigma(q)|)`` of
  measured fields, :func:`mean_subtraction_leak` -- what the paper estimator adds to ``C``.
"""

from __future__ import annotations

import warnings
from typing import Literal, Self

import numpy as np
import scipy.sparse as sps

from vctg_sim.observables.accumulate import RunningMean
from vctg_sim.observables.grain_stress import (
    StressField,
    accumulator_frame,
    box_lengths,
    extract_stress_grains,
)
from vctg_sim.observables.realspace_map import RealSpaceCorrelation, coarse_grain
from vctg_sim.packing.cell import Cell
from vctg_sim.packing.jammed import Packing
from vctg_theory.array_types import ArrayLike, ComplexArray, FloatArray, IntArray
from vctg_theory.stable import divergence_operator
from vctg_theory.voigt import check_dim, voigt_labels, voigt_size

__all__ = [
    "q_lattice",
    "fourier_sum",
    "fourier_sum_direct",
    "StressField",
    "StressCorrelation",
    "coarse_grain",
    "RealSpaceCorrelation",
    "hammer",
    "divergence",
    "box_lengths",
    "gauss_residual",
    "mean_subtraction_leak",
    "ESTIMATORS",
]

#: the correlation estimators (``StressCorrelation(estimator=...)``)
ESTIMATORS = ("force_balanced", "paper")

_TWO_PI = 2.0 * np.pi


# ----------------------------------------------------------------------------- lattice
def q_lattice(
    q_max: float, box: float | ArrayLike | Cell = 1.0, dim: int = 2
) -> tuple[FloatArray, IntArray]:
    """Lattice wave vectors ``q = 2 pi n / L`` with ``0 < |q| <= q_max``.

    Returns ``(q [nq, d] float, nvec [nq, d] int)`` in lexicographic order of ``nvec``.
    ``box`` a :class:`~vctg_sim.packing.cell.Cell`: ``q = 2 pi h^-T n``
    (:meth:`~vctg_sim.packing.cell.Cell.q_lattice`).
    """
    dim = check_dim(dim)
    if isinstance(box, Cell):
        if box.dim != dim:
            raise ValueError(f"box is a {box.dim}D cell but dim = {dim}")
        return box.q_lattice(q_max)
    q_max = float(q_max)
    if not np.isfinite(q_max) or q_max <= 0:
        raise ValueError(f"q_max must be finite and > 0, got {q_max}")
    L = box_lengths(box, dim)
    M = np.floor(q_max * L / _TWO_PI * (1 + 1e-12)).astype(int)
    if np.all(M == 0) or q_max < _TWO_PI / L.max() * (1 - 1e-12):
        raise ValueError(
            f"q_max = {q_max} is below the smallest lattice wave number 2 pi / L = "
            f"{_TWO_PI / L.max():.6g}; no q vectors"
        )
    axes = [np.arange(-m, m + 1) for m in M]
    nvec = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
    q = nvec * (_TWO_PI / L)
    qn = np.linalg.norm(q, axis=1)
    keep = (qn > 0) & (qn <= q_max * (1 + 1e-12))
    return q[keep], nvec[keep]


# ----------------------------------------------------------------------------- sums
def fourier_sum_direct(
    positions: ArrayLike, weights: ArrayLike, q: ArrayLike, chunk: int = 2048
) -> ComplexArray:
    """Reference ``f(q) = sum_g w_g exp(+i q.r_g)``: ``positions [N, d]``, ``weights [N, m]``,
    ``q [nq, d]`` -> ``[nq, m]`` complex.  O(N nq) exponentials."""
    r = np.asarray(positions, dtype=float)
    w = np.asarray(weights)
    q = np.asarray(q, dtype=float)
    if w.ndim == 1:
        w = w[:, None]
    if r.ndim != 2 or q.ndim != 2 or q.shape[1] != r.shape[1] or w.shape[0] != r.shape[0]:
        raise ValueError(f"shapes positions {r.shape}, weights {w.shape}, q {q.shape} do not match")
    out = np.empty((q.shape[0], w.shape[1]), dtype=complex)
    for s in range(0, q.shape[0], chunk):
        out[s : s + chunk] = np.exp(1j * (q[s : s + chunk] @ r.T)) @ w
    return out


def fourier_sum(
    positions: ArrayLike,
    weights: ArrayLike,
    box: float | ArrayLike,
    nvec: ArrayLike,
    max_bytes: float = 64e6,
) -> ComplexArray:
    """Fast lattice sum ``f(q_n) = sum_g w_g exp(+i 2 pi n.r_g / L)`` for integer ``nvec``.

    ``positions [N, d]``, ``weights [N, m]`` (real or complex), ``nvec [nq, d]`` int ->
    ``[nq, m]`` complex.  The phase factor is separable, ``e^{i q.r} = prod_k e^{i q_k r_k}``;
    per-axis tables ``E_k [N, 2M_k + 1]`` are built by broadcasting and the sum over grains
    of their outer product is a complex matrix product (BLAS), done for the whole
    ``(2M+1)^d`` cube in chunks of grains.  For real weights only ``n_last >= 0`` is
    computed and ``f(-q) = conj f(q)`` fills the rest.  Agrees with
    :func:`fourier_sum_direct` to rounding (tested to 1e-10 relative).
    """
    r = np.asarray(positions, dtype=float)
    w = np.asarray(weights)
    nvec = np.asarray(nvec)
    if w.ndim == 1:
        w = w[:, None]
    if r.ndim != 2 or r.shape[1] not in (2, 3):
        raise ValueError(f"positions must have shape (N, 2|3); got {r.shape}")
    dim = r.shape[1]
    if w.shape[0] != r.shape[0] or w.ndim != 2:
        raise ValueError(f"weights must have shape ({r.shape[0]}, m); got {w.shape}")
    if nvec.ndim != 2 or nvec.shape[1] != dim:
        raise ValueError(f"nvec must have shape (nq, {dim}); got {nvec.shape}")
    L = box_lengths(box, dim)
    real = not np.iscomplexobj(w)
    m = w.shape[1]
    M = np.abs(nvec).max(axis=0).astype(int)
    lo = -M.copy()
    if real:
        lo[-1] = 0  # last axis: n >= 0 only
    sizes = M - lo + 1
    theta = _TWO_PI * r / L  # [N, d]
    cube = np.zeros((m,) + tuple(sizes), dtype=complex)
    per_grain = 16.0 * m * int(np.prod(sizes[:-1])) * 2
    chunk = max(1, int(max_bytes // max(per_grain, 1)))
    for s in range(0, r.shape[0], chunk):
        th = theta[s : s + chunk]
        E = [np.exp(1j * np.outer(th[:, k], np.arange(lo[k], M[k] + 1))) for k in range(dim)]
        A = w[s : s + chunk].astype(complex)[:, :, None] * E[0][:, None, :]  # [c, m, X]
        if dim == 3:
            A = A[:, :, :, None] * E[1][:, None, None, :]  # [c, m, X, Y]
        A = A.reshape(A.shape[0], -1)
        cube += (A.T @ E[-1]).reshape(cube.shape)
    idx = nvec - lo
    if real:
        neg = nvec[:, -1] < 0
        idx = np.where(neg[:, None], -nvec - lo, idx)
    out = cube[(slice(None),) + tuple(idx.T)].T  # [nq, m]
    if real:
        out[neg] = np.conj(out[neg])
    return np.ascontiguousarray(out)


# ----------------------------------------------------------------------------- helpers
def hammer(
    theta: float | FloatArray, phi: float | FloatArray
) -> tuple[float | FloatArray, float | FloatArray]:
    """Hammer equal-area projection as in the paper's supplement.

    ``theta`` polar angle in ``[0, pi]``, ``phi`` azimuth in ``(-pi, pi]`` (radians, any
    broadcastable shapes).  With latitude ``alpha = theta - pi/2`` and longitude
    ``beta = phi``: ``H_x = 2 sqrt2 cos(alpha) sin(beta/2) / sqrt(1 + cos(alpha) cos(beta/2))``,
    ``H_y = sqrt2 sin(alpha) / sqrt(1 + cos(alpha) cos(beta/2))``.  Returns ``(H_x, H_y)``.
    """
    alpha = np.asarray(theta, dtype=float) - np.pi / 2
    beta = np.asarray(phi, dtype=float)
    den = np.sqrt(1.0 + np.cos(alpha) * np.cos(beta / 2))
    return 2 * np.sqrt(2) * np.cos(alpha) * np.sin(beta / 2) / den, np.sqrt(2) * np.sin(alpha) / den


def divergence(q: ArrayLike, C: ArrayLike) -> ComplexArray:
    """``D[q, j, b] = q_i C_(ij),b`` for Voigt matrices ``C [nq, n, m]`` (first Voigt index
    contracted with q, tensor components) -> ``[nq, d, m]``; a Voigt field ``[nq, n]`` gives
    ``q_i sigma_ij(q)`` ``[nq, d]``.  ``D = T(q) C`` with the divergence operator ``T(q)``
    of ``vctg_theory.stable.divergence_operator``.  For the raw (not mean-subtracted)
    lattice sum force balance makes this vanish up to grain-size corrections relative to
    ``|q| |C|``; under an external force ``-i q_i sigma_ij(q) = f_j(q)`` (Gauss's law,
    docs/conventions.md: Fourier sign)."""
    q = np.asarray(q, dtype=float)
    C = np.asarray(C)
    if C.ndim == 2:
        return divergence(q, C[:, :, None])[:, :, 0]
    n = voigt_size(q.shape[1])
    if C.ndim != 3 or C.shape[1] != n or C.shape[0] != q.shape[0]:
        raise ValueError(f"C must have shape ({q.shape[0]}, {n}[, m]); got {C.shape}")
    return np.einsum("qja,qab->qjb", divergence_operator(q), C)


def gauss_residual(q: ArrayLike, fields: ArrayLike) -> FloatArray:
    """Gauss-law residual ``|q_i sigma_ij(q)| / (|q| |sigma(q)|)`` of measured Fourier
    fields: ``q [nq, d]``, ``fields [..., nq, n]`` complex Voigt -> ``[..., nq]``
    (dimensionless; ``|sigma|`` the tensor norm, off-diagonals counted twice).  Zero for a
    divergence-free field; of order ``|q| a`` for the force-balanced lattice sum of a
    packing (grain size ``a``), of order one for the mean-subtracted field."""
    q = np.asarray(q, dtype=float)
    f = np.asarray(fields)
    d = q.shape[1]
    n = voigt_size(d)
    if f.shape[-2:] != (q.shape[0], n):
        raise ValueError(
            f"fields must have shape (..., {q.shape[0]}, {n}) for q of shape {q.shape}; "
            f"got {f.shape}"
        )
    div = np.einsum("qja,...qa->...qj", divergence_operator(q), f)
    w = np.r_[np.ones(d), np.full(n - d, 2.0)]
    norm_f = np.sqrt(np.einsum("a,...a->...", w, np.abs(f) ** 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.linalg.norm(div, axis=-1) / (np.linalg.norm(q, axis=1) * norm_f)


def mean_subtraction_leak(
    fields: ArrayLike, density: ArrayLike, mean_stress: ArrayLike
) -> ComplexArray:
    """What subtracting each packing's mean stress adds to its ``C``: with the paper's field
    ``F = R - sigma_bar rho`` (``R`` the force-balanced field), ``F F^H - R R^H =
    -(sigma_bar rho F^H + F rho^* sigma_bar^T + |rho|^2 sigma_bar sigma_bar^T)``.

    ``fields [P, nq, n]`` (the paper's ``F``), ``density [P, nq]`` (``rho(q)`` of the same
    grains), ``mean_stress [P, n]`` -> ``[P, nq, n, n]`` complex, Hermitian per q.
    """
    F, rho, sb = np.asarray(fields), np.asarray(density), np.asarray(mean_stress, dtype=float)
    if F.ndim != 3 or rho.shape != F.shape[:2] or sb.shape != (F.shape[0], F.shape[2]):
        raise ValueError(
            f"fields [P, nq, n], density [P, nq], mean_stress [P, n] expected; got "
            f"{F.shape}, {rho.shape}, {sb.shape}"
        )
    a = (rho[:, :, None] * sb[:, None, :])[..., :, None] * np.conj(F)[..., None, :]
    return -(
        a
        + np.conj(np.swapaxes(a, -1, -2))
        + (np.abs(rho) ** 2)[:, :, None, None] * (sb[:, :, None] * sb[:, None, :])[:, None]
    )


def _bin_matrix(idx, n_bins) -> sps.csr_matrix:
    """Sparse ``[n_bins, nq]`` 0/1 matrix summing lattice points into bins (idx < 0: dropped)."""
    ok = idx >= 0
    cols = np.nonzero(ok)[0]
    return sps.csr_matrix((np.ones(cols.size), (idx[ok], cols)), shape=(n_bins, idx.size))


# ----------------------------------------------------------------------------- Fourier accumulator
class StressCorrelation(RunningMean):
    """Accumulate ``C_ab(q) = <Delta sigma_a(q) Delta sigma_b(-q)>`` over packings (freud style).

    Parameters (constructor): ``q_max`` (> 0, units 1/L), ``dim``, ``box`` (default 1),
    ``estimator`` (``'force_balanced'``, default: the raw lattice sum, divergence free up to
    grain-scale terms; ``'paper'``: each packing's mean grain stress subtracted, docs/conventions.md
    section 5, the leak it adds measured as ``C_leak``), angular bins ``n_theta`` (2D: bins of
    ``theta = atan2(q_y, q_x)`` over
    ``(-pi, pi]``, default 36; 3D: bins of the polar angle over ``[0, pi]``, default 18)
    and ``n_phi`` (3D azimuth bins over ``(-pi, pi]``, default 36), ``n_radial`` (``|q|`` bins
    over ``[pi / L, q_max]``, default width about the lattice spacing ``2 pi / L``).

    Data (``compute``): a ``Packing`` (non-rattlers used) or :class:`StressField`.

    Results: ``q [nq, d]``, ``C [nq, n, n]`` complex mean over packings, ``C_err`` complex
    standard error (real part = s.e. of Re C, imaginary part = s.e. of Im C; NaN for one
    packing), ``n_packings``, :meth:`angular_profile`, :meth:`radial_profile`,
    :meth:`pressure_correlation`, :meth:`real_space`.
    """

    def __init__(
        self,
        q_max: float,
        dim: int,
        box: float | ArrayLike | Cell = 1.0,
        estimator: str = "force_balanced",
        n_theta: int | None = None,
        n_phi: int | None = None,
        n_radial: int | None = None,
        *,
        protocol: str | None = None,
    ):
        self.dim = check_dim(dim)
        #: the general cell (None: the orthogonal box of side lengths ``L``)
        self.cell = box if isinstance(box, Cell) else None
        self.L = None if self.cell is not None else box_lengths(box, self.dim)
        self.q_max = float(q_max)
        self._q, self._nvec = q_lattice(
            q_max, self.L if self.cell is None else self.cell, self.dim
        )  # validates q_max
        if protocol is not None:  # the old name of the estimator argument
            warnings.warn(
                "StressCorrelation(protocol=...) is now StressCorrelation(estimator=...)",
                DeprecationWarning,
                stacklevel=2,
            )
            estimator = protocol
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
        self.estimator = estimator
        self.subtract_mean = estimator == "paper"
        #: also record each packing's density field and mean stress with the force-balanced
        #: estimator (the other estimator's field is then known exactly; error budgets use it)
        self.keep_density = False
        self.n = voigt_size(self.dim)
        q, qn = self._q, np.linalg.norm(self._q, axis=1)
        if self.cell is None:
            self._dV = float(np.prod(_TWO_PI / self.L))  # q-space cell volume
            spans = self.L
        else:
            self._dV = float(np.prod(np.full(self.dim, _TWO_PI))) / self.cell.volume
            spans = self.cell.plane_spacing  # |reciprocal vector k| = 2 pi / w_k
        for name, v in (("n_theta", n_theta), ("n_phi", n_phi), ("n_radial", n_radial)):
            if v is not None and (int(v) != v or v < 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.dim == 3 and n_phi is None:
            n_phi = 36
        if self.dim == 2 and n_phi is not None:
            raise ValueError("n_phi is only used in 3D")
        self.n_theta = int(n_theta or (36 if self.dim == 2 else 18))
        self.n_phi = None if n_phi is None else int(n_phi)
        q_lo = np.pi / spans.max()  # half the smallest lattice wave number
        self.n_radial = int(
            n_radial or max(1, round((self.q_max - q_lo) / (_TWO_PI / spans.min())))
        )
        phi = np.arctan2(q[:, 1], q[:, 0])
        if self.dim == 2:
            self.theta_edges = np.linspace(-np.pi, np.pi, self.n_theta + 1)
            it = np.clip(
                np.searchsorted(self.theta_edges, phi, side="left") - 1, 0, self.n_theta - 1
            )
            ang_idx, n_ang = it, self.n_theta
            self._dOmega = np.full(n_ang, _TWO_PI / self.n_theta)
        else:
            theta = np.arccos(np.clip(q[:, 2] / qn, -1, 1))
            self.theta_edges = np.linspace(0, np.pi, self.n_theta + 1)
            self.phi_edges = np.linspace(-np.pi, np.pi, self.n_phi + 1)
            it = np.clip(
                np.searchsorted(self.theta_edges, theta, side="right") - 1, 0, self.n_theta - 1
            )
            ip = np.clip(np.searchsorted(self.phi_edges, phi, side="left") - 1, 0, self.n_phi - 1)
            ang_idx, n_ang = it * self.n_phi + ip, self.n_theta * self.n_phi
            dcos = -np.diff(np.cos(self.theta_edges))
            self._dOmega = (dcos[:, None] * np.full(self.n_phi, _TWO_PI / self.n_phi)).ravel()
        self.radial_edges = np.linspace(q_lo, self.q_max, self.n_radial + 1)
        ir = np.clip(np.searchsorted(self.radial_edges, qn, side="left") - 1, 0, self.n_radial - 1)
        self._Bang, self._Brad = _bin_matrix(ang_idx, n_ang), _bin_matrix(ir, self.n_radial)
        self._ang_count = np.asarray(self._Bang.sum(axis=1)).ravel()
        self._rad_count = np.asarray(self._Brad.sum(axis=1)).ravel()
        self.reset()

    # -- accumulation
    def reset(self) -> Self:
        """Forget all accumulated packings; returns self."""
        super().reset()
        self.last_field = self.last_density = self.last_mean_stress = None
        return self

    def field(self, packing: Packing | StressField) -> ComplexArray:
        """``Delta sigma(q) [nq, n]`` complex of one packing (no accumulation)."""
        pos, sv, L, _ = extract_stress_grains(packing, self.dim)
        pos, L = accumulator_frame(pos, L, self.cell, self.L)
        if self.subtract_mean or self.keep_density:
            self.last_mean_stress = sv.mean(axis=0)
            self.last_density = fourier_sum(pos, np.ones((pos.shape[0], 1)), L, self._nvec)[:, 0]
        if self.subtract_mean:
            sv = sv - self.last_mean_stress
        return fourier_sum(pos, sv, L, self._nvec)

    def compute(self, packing: Packing | StressField, reset: bool = False) -> Self:
        """Add one packing (``Packing`` or :class:`StressField`); returns self."""
        if reset:
            self.reset()
        F = self.field(packing)
        Cp = F[:, :, None] * np.conj(F[:, None, :])  # [nq, n, n]
        flat = Cp.reshape(Cp.shape[0], -1)
        dP = F[:, : self.dim].sum(axis=1) / self.dim
        PP = np.abs(dP) ** 2
        extra = {}
        if self.subtract_mean:
            extra["leak"] = mean_subtraction_leak(
                F[None], self.last_density[None], self.last_mean_stress[None]
            )[0]
        self._add(
            C=Cp,
            **extra,
            ang=(self._Bang @ flat).reshape(-1, self.n, self.n),
            rad=(self._Brad @ flat).reshape(-1, self.n, self.n),
            PP=PP,
            PPm=np.array(PP.mean()),
        )
        self.last_field = F
        return self

    # -- results
    @property
    def q(self) -> np.ndarray:
        """Lattice wave vectors ``[nq, d]`` (1/L)."""
        return self._q

    @property
    def n_vectors(self) -> np.ndarray:
        """Integer lattice vectors ``[nq, d]`` with ``q = 2 pi n / L`` (``2 pi h^-T n``)."""
        return self._nvec

    @property
    def labels(self) -> tuple[str, ...]:
        return voigt_labels(self.dim)

    @property
    def C(self) -> np.ndarray:
        return self._mean("C")

    @property
    def C_err(self) -> np.ndarray:
        return self._sem("C")

    @property
    def C_leak(self) -> np.ndarray | None:
        """Protocol ``'paper'``: the mean over packings of what the mean subtraction added to
        ``C`` ``[nq, n, n]`` complex (``C - C_leak`` is the force-balanced field's ``C``);
        ``None`` for ``'force_balanced'``."""
        return self._mean("leak") if self.subtract_mean else None

    def _profile(self, key, count, measure, kind):
        self._require()
        if kind not in ("integral", "mean"):
            raise ValueError(f"kind must be 'integral' or 'mean', got {kind!r}")
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = (self._dV / measure) if kind == "integral" else 1.0 / count
            scale = np.where(count > 0, scale, np.nan)[:, None, None]
        return self._mean(key) * scale, self._sem(key) * scale

    def angular_profile(
        self, kind: Literal["integral", "mean"] = "integral"
    ) -> tuple[FloatArray, ...]:
        """Angular profile integrated over ``|q| <= q_max`` at fixed direction.

        ``kind='integral'``: 2D ``int_0^qmax q dq C(q, theta)``, 3D ``int q^2 dq C``, as the
        lattice sum over the bin times the q-cell volume divided by the bin's angle/solid
        angle; ``kind='mean'``: plain mean over lattice points in the bin.
        Returns 2D ``(theta_centres [nt], value [nt, n, n], err)``; 3D
        ``(theta_centres [nt], phi_centres [np], value [nt, np, n, n], err)``.  Empty
        bins are NaN (3D near the poles at small q_max -- as in the paper).
        """
        v, e = self._profile("ang", self._ang_count, self._dOmega, kind)
        tc = 0.5 * (self.theta_edges[1:] + self.theta_edges[:-1])
        if self.dim == 2:
            return tc, v, e
        pc = 0.5 * (self.phi_edges[1:] + self.phi_edges[:-1])
        sh = (self.n_theta, self.n_phi, self.n, self.n)
        return tc, pc, v.reshape(sh), e.reshape(sh)

    def radial_profile(
        self, kind: Literal["integral", "mean"] = "integral"
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Profile in ``|q|``: ``kind='integral'`` gives ``int dOmega q^{d-1} C(q, Omega)``
        (the paper's ``C^rad``; a ``C`` independent of ``|q|`` makes it ``~ q^{d-1}``),
        ``'mean'`` the shell mean.  Returns ``(q_centres [nr], value [nr, n, n], err)``."""
        dq = np.diff(self.radial_edges)
        v, e = self._profile("rad", self._rad_count, dq, kind)
        return 0.5 * (self.radial_edges[1:] + self.radial_edges[:-1]), v, e

    def pressure_correlation(self) -> tuple[FloatArray, FloatArray]:
        """``<Delta P(q) Delta P(-q)>`` with ``P = tr sigma / d``: ``(value [nq], err [nq])``
        real, plus nothing else; see :meth:`pressure_correlation_mean` for the q-average."""
        return self._mean("PP"), self._sem("PP")

    def pressure_correlation_mean(self) -> tuple[float, float]:
        """Mean of ``<Delta P Delta P>`` over all lattice q with ``|q| <= q_max``:
        ``(value, standard error over packings)`` floats."""
        return float(self._mean("PPm")), float(self._sem("PPm"))

    def real_space(self, n_grid: int | None = None) -> tuple[list[FloatArray], FloatArray]:
        """Inverse lattice transform of the accumulated ``C`` (restricted to ``|q| <= q_max``,
        i.e. coarse-grained on the scale ``2 pi / q_max``):
        ``C(r) = (1/V) sum_q C(q) exp(-i q.r)`` on a periodic grid of ``n_grid`` points per
        axis (default the smallest power of two >= 2 M + 1).  Returns ``(coords [n_grid]`` per
        axis, centred on 0, as a list, ``value [n_grid]*d + [n, n]`` real)``.  General cell:
        the grid and ``coords`` are reduced offsets ``s`` (lab offset ``h s``)."""
        self._require()
        M = np.abs(self._nvec).max(axis=0)
        if n_grid is None:
            n_grid = int(2 ** np.ceil(np.log2(2 * M.max() + 1)))
        if int(n_grid) != n_grid or n_grid < 2 * M.max() + 1:
            raise ValueError(
                f"n_grid must be an integer >= 2 M + 1 = {2 * M.max() + 1}, got {n_grid}"
            )
        n_grid = int(n_grid)
        A = np.zeros((n_grid,) * self.dim + (self.n, self.n), dtype=complex)
        A[tuple((self._nvec % n_grid).T)] = self.C
        axes = tuple(range(self.dim))
        vol = np.prod(self.L) if self.cell is None else self.cell.volume
        val = np.fft.fftshift(np.fft.fftn(A, axes=axes), axes=axes).real / vol
        spans = self.L if self.cell is None else np.ones(self.dim)
        coords = [(np.arange(n_grid) - n_grid // 2) * (L / n_grid) for L in spans]
        return coords, val
