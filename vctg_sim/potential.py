"""One-sided harmonic pair law for soft frictionless grains (DESIGN.md section 4).

    V(r) = (eps/2) (1 - r/a_ij)^2   for r < a_ij,   0 otherwise,

with ``a_ij = a_i + a_j`` the sum of the radii, periodic minimum image in a cubic box of
side ``L`` (default 1). Units: lengths in box units, energies in ``eps``; forces in
``eps / L``.

Everything works on a *pair list*: integer arrays ``i, j`` of shape ``[m]`` (``i != j``,
each unordered pair once) and, optionally, fixed periodic image shifts ``shift`` of
shape ``[m, dim]`` such that the separation vector is ``x[i] - x[j] + shift``. The
neighbour list (:mod:`vctg_sim.neighbors`) produces such shifts once per rebuild so
the hot loop needs no ``rint``; the functions here also accept ``shift=None`` and then
apply the minimum image convention (:func:`vctg_sim.space.minimum_image`).

Sign convention: ``pair_force_vectors`` returns ``f_ij``, the force ON grain ``i`` FROM
grain ``j`` (repulsive, parallel to ``x_i - x_j``); grain ``j`` receives ``-f_ij``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as _sparse

from .cell import Cell
from .neighbors import NeighborList
from .space import minimum_image
from .vecops import rownorm2

__all__ = [
    "pair_separations",
    "pair_energy_terms",
    "pair_force_vectors",
    "accumulate_pair_forces",
    "energy_and_forces",
    "SoftSpheres",
    "OVERLAP_NOISE",
]


def pair_separations(positions, i, j, shift=None, box: float = 1.0) -> np.ndarray:
    """Separation vectors ``x[i] - x[j]`` (periodic), shape ``[m, dim]``.

    ``shift`` ``[m, dim]`` (fixed image shifts) is added if given, otherwise the minimum
    image convention is applied.
    """
    x = np.asarray(positions, dtype=np.float64)
    dr = x[i] - x[j]
    if shift is None:
        return minimum_image(dr, box)
    dr += shift
    return dr


def pair_energy_terms(dr: np.ndarray, a_ij: np.ndarray, eps: float = 1.0):
    """Per-pair quantities from separations.

    Parameters
    ----------
    dr : ``[m, dim]`` separation vectors ``x_i - x_j``.
    a_ij : ``[m]`` contact distances (sum of radii).

    Returns
    -------
    r : ``[m]`` distances.
    overlap : ``[m]`` ``max(0, 1 - r/a_ij)`` (dimensionless; > 0 means contact).
    fmag_over_r : ``[m]`` ``|f_ij| / r`` so that ``f_ij = fmag_over_r * dr``.
    """
    r = np.sqrt(rownorm2(dr))
    inv_a = 1.0 / a_ij
    overlap = np.maximum(1.0 - r * inv_a, 0.0)
    # |f| = -dV/dr = eps/a (1 - r/a); guard r == 0 (direction undefined: no force).
    with np.errstate(divide="ignore", invalid="ignore"):
        fr = np.where(r > 0.0, eps * inv_a * overlap / r, 0.0)
    return r, overlap, fr


def pair_force_vectors(positions, radii, i, j, shift=None, box: float = 1.0,
                       eps: float = 1.0) -> np.ndarray:
    """Force on ``i`` from ``j`` for every listed pair, ``[m, dim]`` (zero if apart)."""
    radii = np.asarray(radii, dtype=np.float64)
    dr = pair_separations(positions, i, j, shift, box)
    _, _, fr = pair_energy_terms(dr, radii[i] + radii[j], eps)
    return dr * fr[:, None]


def accumulate_pair_forces(f_ij: np.ndarray, i, j, n: int) -> np.ndarray:
    """Net force per grain ``[n, dim]`` from pair forces ``f_ij`` ``[m, dim]``.

    Uses ``np.bincount`` with weights (much faster than ``np.add.at``).
    """
    f_ij = np.asarray(f_ij, dtype=np.float64)
    dim = f_ij.shape[1]
    out = np.empty((n, dim))
    for k in range(dim):
        out[:, k] = (np.bincount(i, weights=f_ij[:, k], minlength=n)
                     - np.bincount(j, weights=f_ij[:, k], minlength=n))
    return out


def energy_and_forces(positions, radii, i, j, shift=None, box: float = 1.0,
                      eps: float = 1.0):
    """``(energy, forces [n, dim])`` for the listed pairs."""
    x = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    dr = pair_separations(x, i, j, shift, box)
    _, ov, fr = pair_energy_terms(dr, radii[i] + radii[j], eps)
    f = accumulate_pair_forces(dr * fr[:, None], i, j, x.shape[0])
    return 0.5 * eps * float(np.einsum("i,i->", ov, ov)), f


#: relative overlaps below this are float64 round-off (positions carry ~1e-16 error)
OVERLAP_NOISE = 1e-13


class SoftSpheres:
    """Fast force/energy evaluator for the one-sided harmonic law with a Verlet list.

    Parameters
    ----------
    radii : ``[n]`` grain radii (box units), all > 0.
    box : box side ``L``, or a general periodic :class:`~vctg_sim.cell.Cell` (sheared or
        rectangular; the neighbour list then stores lattice shifts ``h n``).
    eps : energy scale.
    skin : Verlet skin (default 0.2 small-grain diameters, as the jax-md peer).

    Calling :meth:`forces` / :meth:`energy_forces` with positions ``[n, dim]``
    (unwrapped allowed; optional compensated low part ``lo [n, dim]``) updates the
    neighbour list when needed. Per-pair arrays that only change at a rebuild
    (``1/a_ij``, boundary-pair indices and shifts) are cached, so one evaluation is
    ``2 dim`` column gathers (``np.take``), ~10 elementwise passes and ``dim``
    sparse-incidence (CSC) scatters (no BLAS, no Python loop over pairs). Pairs across the
    periodic boundary get exact separations (TwoSum), so forces are accurate to
    ~1e-14 of the mean contact force even at N ~ 3e4.
    """

    def __init__(self, radii, box: float = 1.0, eps: float = 1.0, skin: float | None = None,
                 neighbor_method: str = "auto"):
        self.radii = np.asarray(radii, dtype=np.float64)
        if self.radii.ndim != 1 or self.radii.size < 2:
            raise ValueError("radii must be a 1-d array of at least 2 grains")
        if not np.all(np.isfinite(self.radii)) or np.any(self.radii <= 0):
            raise ValueError("radii must be finite and > 0")
        self.cell = box if isinstance(box, Cell) else None
        self.box = box if self.cell is not None else float(box)
        self.eps = float(eps)
        if self.cell is None and 2.0 * self.radii.max() >= 0.5 * self.box:
            raise ValueError(
                f"largest contact distance {2 * self.radii.max():.3g} >= box/2: the minimum"
                " image convention is ill-defined (too few grains for this packing fraction)")
        if self.cell is not None and 2.0 * self.radii.max() >= self.cell.max_cutoff:
            raise ValueError(
                f"largest contact distance {2 * self.radii.max():.3g} >= the cell's minimum-image"
                f" bound {self.cell.max_cutoff:.3g} (half the smallest lattice-plane spacing):"
                " too few grains, or remap the cell (Cell.remapped)")
        self.n = self.radii.size
        self.nl = NeighborList(self.radii, self.box, skin, neighbor_method)
        self._version = -1
        self.n_evals = 0

    def _refresh(self, x):
        self.nl.update(x)
        if self._version != self.nl.n_builds:
            nl = self.nl
            self._inv_a = 1.0 / nl.a_ij
            self._eps_inv_a = self.eps * self._inv_a
            self._eps_inv_a2 = self._eps_inv_a * self._inv_a
            # only pairs across the periodic boundary need an image shift
            self._shift_idx = [np.flatnonzero(nl.shift[:, k]) for k in range(x.shape[1])]
            self._shift_val = [nl.shift[idx, k] for k, idx in enumerate(self._shift_idx)]
            # signed incidence matrix [n, m] in CSC form: B @ f_k scatters +f to i and
            # -f to j in one C loop (~1.6x faster than two weighted bincounts)
            m = nl.i.size
            ind = np.empty(2 * m, dtype=np.int64)
            ind[0::2] = nl.i
            ind[1::2] = nl.j
            data = np.empty(2 * m)
            data[0::2] = 1.0
            data[1::2] = -1.0
            self._B = _sparse.csc_matrix((data, ind, np.arange(0, 2 * m + 1, 2)),
                                         shape=(self.n, m))
            self._ib = [nl.i[idx] for idx in self._shift_idx]
            self._jb = [nl.j[idx] for idx in self._shift_idx]
            self._version = nl.n_builds

    def _separations(self, x, lo=None):
        """Pair separations ``dr [dim, m]`` (component-major) and distances ``r [m]``."""
        self._refresh(x)
        nl = self.nl
        i, j = nl.i, nl.j
        dim = x.shape[1]
        dr = np.empty((dim, i.size))
        for k in range(dim):          # np.take on a contiguous column is ~10x x[i]
            xk = np.ascontiguousarray(x[:, k])
            np.subtract(np.take(xk, i), np.take(xk, j), out=dr[k])
            lodiff = None
            if lo is not None:
                lk = np.ascontiguousarray(lo[:, k])
                lodiff = np.take(lk, i) - np.take(lk, j)
                dr[k] += lodiff
            idx = self._shift_idx[k]
            if idx.size:
                # Pairs across the boundary: x_i - x_j ~ +-L rounds at ulp(L) ~ 1e-16,
                # which the stiffness eps/a^2 turns into a 1e-12 force error. Recover the
                # exact rounding error (TwoSum), add the shift exactly (Sterbenz), then it.
                a = np.take(xk, self._ib[k])
                b = np.take(xk, self._jb[k])
                d = a - b
                bb = d - a
                e = (a - (d - bb)) - (b + bb)
                d += self._shift_val[k]
                d += e
                if lodiff is not None:
                    d += lodiff[idx]
                dr[k, idx] = d
        r2 = dr[0] * dr[0]
        for k in range(1, dim):
            r2 += dr[k] * dr[k]
        return dr, np.sqrt(r2, out=r2)

    def _pair(self, x, lo=None):
        """Per-pair ``(dr [dim, m] (component-major), r, overlap, |f|/r)``.

        ``lo`` ``[n, dim]`` (optional) is the low-order part of compensated positions
        ``x + lo`` (see :func:`vctg_sim.vecops.two_sum_add`): separations are then accurate to ~1e-18
        instead of the ~1e-16 rounding of coordinates in [0, 1).
        """
        dr, r = self._separations(x, lo)
        ov = 1.0 - r * self._inv_a
        np.maximum(ov, 0.0, out=ov)
        with np.errstate(divide="ignore", invalid="ignore"):
            fr = self._eps_inv_a * ov / r
        if not np.all(r > 0):
            fr[r == 0] = 0.0          # coincident centres: no defined direction
        return dr, r, ov, fr

    def _fr(self, x, lo=None):
        """Hot path: ``(dr [dim, m], |f|/r [m])`` with
        ``|f|/r = max(eps/(a r) - eps/a^2, 0)`` (5 array passes instead of 8)."""
        dr, r = self._separations(x, lo)
        with np.errstate(divide="ignore", invalid="ignore"):
            fr = np.divide(self._eps_inv_a, r, out=r)
        fr -= self._eps_inv_a2
        np.maximum(fr, 0.0, out=fr)
        if not fr.max(initial=0.0) < np.inf:   # coincident centres (r = 0): no direction
            fr[~np.isfinite(fr)] = 0.0
        return dr, fr

    def _scatter_forces(self, fT, n):
        """Net forces ``[n, dim]`` from pair forces ``fT [dim, m]`` (on i from j)."""
        out = np.empty((n, fT.shape[0]))
        if fT.shape[1] == 0:
            out[:] = 0.0
            return out
        for k in range(fT.shape[0]):
            out[:, k] = self._B @ fT[k]
        return out

    def forces(self, x, lo=None) -> np.ndarray:
        """Net force on every grain ``[n, dim]`` at positions ``x (+ lo)``."""
        x = np.asarray(x, dtype=np.float64)
        dr, fr = self._fr(x, lo)
        dr *= fr
        self.n_evals += 1
        return self._scatter_forces(dr, x.shape[0])

    def energy_forces(self, x, lo=None):
        """``(energy, forces [n, dim])``."""
        x = np.asarray(x, dtype=np.float64)
        dr, r, ov, fr = self._pair(x, lo)
        e = 0.5 * self.eps * float(np.einsum("i,i->", ov, ov))
        dr *= fr
        self.n_evals += 1
        return e, self._scatter_forces(dr, x.shape[0])

    def energy(self, x, lo=None) -> float:
        x = np.asarray(x, dtype=np.float64)
        _, _, ov, _ = self._pair(x, lo)
        return 0.5 * self.eps * float(np.einsum("i,i->", ov, ov))

    def contact_stats(self, x, lo=None):
        """``(number of contacts, mean contact force magnitude)`` at ``x``.

        Overlaps below ``OVERLAP_NOISE`` (relative, float64 round-off of positions) do
        not count as contacts here, so an unjammed state whose residual overlaps are
        pure round-off is recognised as force free.
        """
        x = np.asarray(x, dtype=np.float64)
        _, r, ov, fr = self._pair(x, lo)
        m = ov > OVERLAP_NOISE
        nc = int(m.sum())
        return nc, (float(np.mean(fr[m] * r[m])) if nc else 0.0)

    def contacts(self, x, lo=None):
        """Contacts (``overlap > 0``) at ``x (+ lo)`` from the current Verlet list.

        Returns ``(contacts [c, 2], f [c, dim] on contacts[:,0] from contacts[:,1],
        dr [c, dim] = x_i - x_j (periodic), a_ij [c])``.
        """
        x = np.asarray(x, dtype=np.float64)
        dr, r, ov, fr = self._pair(x, lo)
        m = ov > 0.0
        nl = self.nl
        drm = np.ascontiguousarray(dr[:, m].T)
        return (np.stack([nl.i[m], nl.j[m]], axis=1), drm * fr[m, None], drm, nl.a_ij[m])
