"""One-sided harmonic pair law for soft frictionless grains (docs/conventions.md: packings).

    V(r) = (eps/2) (1 - r/a_ij)^2   for r < a_ij,   0 otherwise,

with ``a_ij = a_i + a_j`` the sum of the radii, periodic minimum image in a cubic box of
side ``L`` (default 1). Units: lengths in box units, energies in ``eps``; forces in
``eps / L``.

Everything works on a *pair list*: integer arrays ``i, j`` of shape ``[m]`` (``i != j``,
each unordered pair once) and, optionally, fixed periodic image shifts ``shift`` of
shape ``[m, dim]`` such that the separation vector is ``x[i] - x[j] + shift``. The
neighbour list (:mod:`vctg_sim.packing.neighbors`) produces such shifts once per rebuild so
the hot loop needs no ``rint``; the functions here also accept ``shift=None`` and then
apply the minimum image convention (:func:`vctg_sim.packing.space.minimum_image`).

Sign convention: ``pair_force_vectors`` returns ``f_ij``, the force ON grain ``i`` FROM
grain ``j`` (repulsive, parallel to ``x_i - x_j``); grain ``j`` receives ``-f_ij``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import cast

import numpy as np

from vctg_sim.packing.cell import Cell
from vctg_sim.packing.compiled_fire import (
    compiled_available,
    kernel_separations,
    near_pairs,
    pair_forces,
)
from vctg_sim.packing.neighbors import NeighborList
from vctg_sim.packing.space import minimum_image
from vctg_sim.packing.vecops import SignedIncidence, csr_matvec, rownorm2
from vctg_theory.array_types import ArrayLike, FloatArray, IntArray

__all__ = [
    "pair_separations",
    "pair_energy_terms",
    "pair_force_vectors",
    "accumulate_pair_forces",
    "energy_and_forces",
    "SoftSpheres",
    "OVERLAP_NOISE",
    "CONTACT_SKIN",
    "PairSet",
    "flat_separations",
    "force_over_distance",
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


def pair_force_vectors(
    positions, radii, i, j, shift=None, box: float = 1.0, eps: float = 1.0
) -> np.ndarray:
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
        out[:, k] = np.bincount(i, weights=f_ij[:, k], minlength=n) - np.bincount(
            j, weights=f_ij[:, k], minlength=n
        )
    return out


def energy_and_forces(positions, radii, i, j, shift=None, box: float = 1.0, eps: float = 1.0):
    """``(energy, forces [n, dim])`` for the listed pairs."""
    x = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    dr = pair_separations(x, i, j, shift, box)
    _, ov, fr = pair_energy_terms(dr, radii[i] + radii[j], eps)
    f = accumulate_pair_forces(dr * fr[:, None], i, j, x.shape[0])
    return 0.5 * eps * float(np.einsum("i,i->", ov, ov)), f


#: relative overlaps below this are float64 round-off (positions carry ~1e-16 error)
OVERLAP_NOISE = 1e-13

#: default contact-subset margin of :class:`SoftSpheres`, in units of the Verlet skin
CONTACT_SKIN = 0.25


#: a contact subset that expires within this many evaluations widens its margin x1.5
SUBSET_MIN_LIFE = 20


class PairSet:
    """The evaluated pairs ``i, j [m]`` (shifts ``[m, dim]``, contact distances ``a [m]``)
    with what one force evaluation needs: component-major flat gather indices ``I, J
    [dim m]`` into ``x.reshape(-1)`` (``x [n, dim]`` in C order), the boundary pairs' flat
    positions, indices and shifts, ``1/a``, ``eps/a``, ``eps/a^2``, and the signed
    incidence matrix ``B [n dim, dim m]`` (+1 at ``(i, k)``, -1 at ``(j, k)`` for pair
    component ``k m + p``) in the two forms one evaluation uses: the gather ``G = B^T``
    (CSR; ``G x = x[I] - x[J]`` in one C loop, the same bits as two gathers and a
    subtraction) and the scatter ``S = B`` (CSR, columns sorted: row sums in pair order,
    the same bits as accumulating +f / -f pair by pair)."""

    def __init__(self, i, j, shift, a, n, eps):
        self.i, self.j, self.a = i, j, a
        self.shift = shift
        self.inv_a = 1.0 / a
        self.zeros = np.zeros(i.size)  # max(., 0) against an array is faster than a scalar
        self.eps_inv_a = eps * self.inv_a
        self.eps_inv_a2 = self.eps_inv_a * self.inv_a
        self._n_rows = n * shift.shape[1]
        self._flat: tuple | None = None
        self._G: SignedIncidence | None = None
        self._S: SignedIncidence | None = None
        # eps/(a r) is finite for every r above this (no overflow; r = 0 is coincident centres)
        self.r_finite = float(self.eps_inv_a.max(initial=0.0)) * 1e-300

    def _flat_indices(self) -> tuple:
        """``(I, J, bpos, bshift, bI, bJ, bIJ)``, built on first use (a compiled force loop
        reads the pair arrays instead)."""
        if self._flat is None:
            dim = self.shift.shape[1]
            comp = np.arange(dim)[:, None]
            I = (self.i[None, :] * dim + comp).reshape(-1)
            J = (self.j[None, :] * dim + comp).reshape(-1)
            # only pairs across the periodic boundary need an image shift
            shift_flat = np.ascontiguousarray(self.shift.T).reshape(-1)
            bpos = np.flatnonzero(shift_flat != 0.0)  # faster than on the floats
            # the boundary pairs' flat indices [bI, bJ]: both endpoints in one gather
            bIJ = np.concatenate([I[bpos], J[bpos]])
            nb = bpos.size
            self._flat = (I, J, bpos, shift_flat[bpos], bIJ[:nb], bIJ[nb:], bIJ)
        return self._flat

    @property
    def I(self) -> IntArray:  # noqa: E743 -- the incidence's row index, as in the docstring
        """Flat gather indices of the ``i`` ends ``[dim m]`` (component-major)."""
        return self._flat_indices()[0]

    @property
    def J(self) -> IntArray:
        """Flat gather indices of the ``j`` ends ``[dim m]`` (component-major)."""
        return self._flat_indices()[1]

    @property
    def bpos(self) -> IntArray:
        """Flat positions ``[b]`` of the boundary pairs' shifted components."""
        return self._flat_indices()[2]

    @property
    def bshift(self) -> FloatArray:
        """Their shifts ``[b]`` (box units)."""
        return self._flat_indices()[3]

    @property
    def bI(self) -> IntArray:
        """Their flat ``i``-end indices ``[b]``."""
        return self._flat_indices()[4]

    @property
    def bJ(self) -> IntArray:
        """Their flat ``j``-end indices ``[b]``."""
        return self._flat_indices()[5]

    @property
    def bIJ(self) -> IntArray:
        """``[bI, bJ]`` ``[2 b]``: both endpoints in one gather."""
        return self._flat_indices()[6]

    @property
    def G(self) -> SignedIncidence:
        """The gather ``G = B^T`` ``[dim m, n dim]`` (built on first use: a compiled force
        loop reads the pair arrays instead)."""
        if self._G is None:
            self._G = SignedIncidence.pairs(self.I, self.J, self._n_rows, transpose=True)
        return self._G

    @property
    def S(self) -> SignedIncidence:
        """The scatter ``S = B`` ``[n dim, dim m]`` (CSR, columns sorted; built on first
        use)."""
        if self._S is None:
            self._S = self.G.T
        return self._S

    def subset(self, keep) -> PairSet:
        """The pair set of the pairs ``keep`` (ascending indices ``[k]`` into this set): the
        same arrays as ``PairSet(i[keep], j[keep], shift[keep], a[keep], n, eps)``, the
        per-pair ones gathered from this set's instead of recomputed (a contact subset is
        retaken every ~50 evaluations; the flat indices are built on first use, as for any
        set; ``r_finite`` stays this set's, a valid bound for any subset)."""
        keep = np.asarray(keep, dtype=np.int64)
        sub = PairSet.__new__(PairSet)
        sub.i, sub.j, sub.a = self.i[keep], self.j[keep], self.a[keep]
        sub.shift = self.shift[keep]
        sub.inv_a, sub.zeros = self.inv_a[keep], np.zeros(keep.size)
        sub.eps_inv_a, sub.eps_inv_a2 = self.eps_inv_a[keep], self.eps_inv_a2[keep]
        sub._n_rows, sub._flat, sub._G, sub._S = self._n_rows, None, None, None
        sub.r_finite = self.r_finite
        return sub


def _check_low_part(x, lo):
    if lo is not None and np.shape(lo) != x.shape:
        raise ValueError(
            f"lo (the compensated low part) must have the positions' shape {x.shape},"
            f" got {np.shape(lo)}"
        )


def flat_separations(ps, x, lo=None):
    """Separations ``dr [dim, m]`` (component-major) and distances ``r [m]`` of the pairs of
    ``ps`` (a :class:`PairSet`, or any object with its fields ``G, bpos, bIJ, bshift``)
    at positions ``x [n, dim]`` (C order, box units, ``n dim = G.shape[1]``) plus the
    optional compensated low part ``lo [n, dim]`` (same shape)."""
    dim = x.shape[1]
    xf = x.reshape(-1)
    dr = csr_matvec(ps.G, xf)  # x[I] - x[J]
    if ps.bpos.size:
        # Pairs across the boundary: x_i - x_j ~ +-L rounds at ulp(L) ~ 1e-16, which
        # the stiffness eps/a^2 turns into a 1e-12 force error. Recover the exact
        # rounding error (TwoSum), add the shift exactly (Sterbenz), then it.
        nb = ps.bpos.size
        ab = xf[ps.bIJ]
        a, b = ab[:nb], ab[nb:]
        d = dr[ps.bpos]  # = a - b
        bb = d - a
        e = (a - (d - bb)) - (b + bb)
        d += ps.bshift
        d += e
        dr[ps.bpos] = d
    if lo is not None:
        dr += csr_matvec(ps.G, np.ascontiguousarray(lo, dtype=np.float64).reshape(-1))
    dr = dr.reshape(dim, -1)
    sq = dr * dr
    r2 = sq[0] + sq[1]
    for k in range(2, dim):
        r2 += sq[k]
    return dr, np.sqrt(r2, out=r2)


def force_over_distance(ps, r):
    """``|f|/r = max(eps/(a r) - eps/a^2, 0)`` ``[m]`` from distances ``r [m]`` (overwritten)
    and the fields ``eps_inv_a, eps_inv_a2, zeros, r_finite`` of ``ps``; coincident centres get
    no force."""
    if r.min(initial=np.inf) > ps.r_finite:
        # the common case, without an errstate context (which costs as much as a pass)
        fr = np.divide(ps.eps_inv_a, r, out=r)
        fr -= ps.eps_inv_a2
        return np.maximum(fr, ps.zeros, out=fr)
    with np.errstate(divide="ignore", invalid="ignore"):
        fr = np.divide(ps.eps_inv_a, r, out=r)
    fr -= ps.eps_inv_a2
    np.maximum(fr, ps.zeros, out=fr)
    if not fr.max(initial=0.0) < np.inf:  # coincident centres (r = 0): no direction
        fr[~np.isfinite(fr)] = 0.0
    return fr


class SoftSpheres:
    """Fast force/energy evaluator for the one-sided harmonic law with a Verlet list.

    Parameters
    ----------
    radii : ``[n]`` grain radii (box units), all > 0.
    box : box side ``L``, or a general periodic :class:`~vctg_sim.packing.cell.Cell` (sheared or
        rectangular; the neighbour list then stores lattice shifts ``h n``).
    eps : energy scale.
    skin : Verlet skin (default 0.2 small-grain diameters, as the jax-md peer).
    contact_skin : margin of the *contact subset* (box units; default ``CONTACT_SKIN``
        times the skin; ``0`` evaluates the whole Verlet list, as before): the pairs of
        the Verlet list closer than ``a_ij + contact_skin``.  While no grain has moved
        more than ``contact_skin / 2`` since the subset was taken, no pair outside it can
        touch, so its force is exactly zero and leaving it out changes no bit of the net
        forces (the subset keeps the list's pair order, and adding ``+-0.0`` to a sum is
        exact).  The margin adapts (x1.5 when a subset expires within
        ``SUBSET_MIN_LIFE`` evaluations, shrunk back at each Verlet rebuild); at or above the
        current skin the whole list is used.  Measured over a 2D N = 1024 jam: 0.77 of the
        Verlet list early (when the adaptive skin is large), 0.89 at the end; 3D N = 1000:
        0.84 at the end; a subset is retaken every ~50 iterations.

    Calling :meth:`forces` / :meth:`energy_forces` with positions ``[n, dim]``
    (unwrapped allowed; optional compensated low part ``lo [n, dim]``) updates the
    neighbour list and the subset when needed.  Per-pair arrays that only change at a
    rebuild (``1/a_ij``, flat gather indices, boundary-pair indices and shifts, the signed
    incidence matrix) are cached, so one evaluation is two flat gathers, ~9 elementwise
    passes and one sparse-incidence (CSC) scatter for all components (no BLAS, no Python
    loop over pairs or components).  Pairs across the periodic boundary get exact
    separations (TwoSum), so forces are accurate to ~1e-14 of the mean contact force even
    at N ~ 3e4.
    """

    def __init__(
        self,
        radii: ArrayLike,
        box: float | Cell = 1.0,
        eps: float = 1.0,
        skin: float | None = None,
        neighbor_method: str = "auto",
        contact_skin: float | None = None,
    ):
        self.radii = np.asarray(radii, dtype=np.float64)
        if self.radii.ndim != 1 or self.radii.size < 2:
            raise ValueError("radii must be a 1-d array of at least 2 grains")
        if not np.all(np.isfinite(self.radii)) or np.any(self.radii <= 0):
            raise ValueError("radii must be finite and > 0")
        self.cell = box if isinstance(box, Cell) else None
        self.box = box if isinstance(box, Cell) else float(box)
        self.eps = float(eps)
        # without a cell, box is the float side
        if self.cell is None and 2.0 * self.radii.max() >= 0.5 * cast(float, self.box):
            raise ValueError(
                f"largest contact distance {2 * self.radii.max():.3g} >= box/2: the minimum"
                " image convention is ill-defined (too few grains for this packing fraction)"
            )
        if self.cell is not None and 2.0 * self.radii.max() >= self.cell.max_cutoff:
            raise ValueError(
                f"largest contact distance {2 * self.radii.max():.3g} >= the cell's minimum-image"
                f" bound {self.cell.max_cutoff:.3g} (half the smallest lattice-plane spacing):"
                " too few grains, or remap the cell (Cell.remapped)"
            )
        self.n = self.radii.size
        self.nl = NeighborList(self.radii, self.box, skin, neighbor_method)
        if contact_skin is None:
            contact_skin = CONTACT_SKIN * self.nl.base_skin
        if not (np.isfinite(contact_skin) and contact_skin >= 0):
            raise ValueError(
                f"contact_skin must be finite and >= 0 (box units), got {contact_skin!r}"
            )
        self.contact_skin = float(contact_skin)
        self._skin_c = self.contact_skin  # current (adaptive) subset margin
        self._version = -1
        self._compiled = False  # evaluate with the compiled kernels (compiled_evaluation)
        # PairSet of the Verlet list / the evaluated pairs (set by the first evaluation)
        self._full: PairSet | None = None
        self._act: PairSet | None = None
        self._subset_ref = None  # positions [n, dim] where the subset was taken
        self.n_evals = 0
        self.n_subset_builds = 0
        self._hint: float | None = None
        self._since_subset: float | None = None
        self._length = (
            float(np.abs(self.cell.h).sum(axis=0).max()) if self.cell is not None else self.box
        )

    # ----------------------------------------------------------------- pair bookkeeping
    def displacement_hint(self, bound: float) -> None:
        """Tell the model that no grain will have moved more than ``bound`` (box units,
        Euclidean) between its previous evaluation and the next one (a minimiser knows
        this from its step).  Accumulated, such hints settle the contact-subset and
        Verlet-list displacement tests without a pass over the positions while they stay
        below the thresholds; beyond them the exact tests run, so every decision (and
        every bit of the forces) is the same as without hints.  One hint covers one
        evaluation."""
        self._hint = float(bound)

    def free_displacement(self) -> float:
        """How far (box units, a bound on every grain's Euclidean displacement summed over
        steps) the grains may move from where the model was last evaluated while the current
        pair set certainly still gives exact forces, by the running bounds alone: the contact
        subset's half margin and the Verlet list's half skin, less the displacement since
        each was taken.  0 before the first evaluation."""
        nl = self.nl
        if self._act is None or nl.displacement_bound is None or self._version != nl.n_builds:
            return 0.0
        half_skin = 0.5 * nl.skin / (1.0 + 1e-12)
        if self._act is not self._full:
            if self._since_subset is None:
                return 0.0
            room = min(
                0.5 * self._skin_c - self._since_subset,
                half_skin - self._moved_at_subset - self._since_subset,
            )
        else:
            room = half_skin - nl.displacement_bound
        # the rounding of the bounds themselves, with room to spare
        return max(0.0, (room - 2e-13 * self.box_length) * (1.0 - 1e-11))

    def displacement_limits(self, x: FloatArray) -> tuple:
        """What a compiled loop needs to evaluate the current pair set itself from positions
        ``x [n, dim]`` (where the model was last evaluated) on: ``(budget, subset_ref,
        subset_half, list_ref, list_half)`` -- :meth:`free_displacement`, then the reference
        positions ``[n, dim]`` and half margins (box units) of the exact tests that keep the
        set valid beyond it, made by the loop when the budget is used up (the contact
        subset's, ``[0, dim]`` and inf without a subset, and the Verlet list's).  The pair set
        holds while every grain stays within both half margins of both references."""
        budget = self.free_displacement()
        nl = self.nl
        if self._act is not self._full and self._subset_ref is not None:
            ref_s, half_s = self._subset_ref, 0.5 * self._skin_c
        else:
            ref_s, half_s = np.zeros((0, x.shape[1])), np.inf
        return budget, ref_s, half_s, cast(FloatArray, nl.x_ref), 0.5 * nl.skin

    def account_steps(self, x: FloatArray, steps: int, evaluations: int) -> PairSet:
        """Bookkeeping after ``steps`` position updates made outside the model (a compiled
        loop within :meth:`displacement_limits`), ``evaluations`` of them followed by a force
        evaluation on the current pair set: counts them as the model's own calls would be
        counted (the adaptive skin and the subset margin depend on it), then refreshes for
        positions ``x [n, dim]`` with the exact displacement tests and returns the pair set
        to evaluate next (the current one unless the subset or the list expired)."""
        extra = max(int(steps) - 1, 0)
        self.nl._calls += extra
        if self._act is not self._full and self._version == self.nl.n_builds:
            self._subset_calls += extra
        self.n_evals += int(evaluations)
        self._hint = None
        self._refresh(x)
        return cast(PairSet, self._act)

    def _refresh(self, x):
        nl = self.nl
        hint, self._hint = self._hint, None
        if hint is not None:
            # rounding of x += step (|x| up to ~100 L): far below any skin
            hint = hint * (1.0 + 1e-12) + 1e-13 * self._length
        subset = self._act is not None and self._act is not self._full
        moved = None
        if subset and self._version == nl.n_builds:
            moved = (
                self._since_subset + hint
                if hint is not None and self._since_subset is not None
                else None
            )
            if moved is None or moved > 0.5 * self._skin_c:
                moved = self._subset_bound(x)  # exact; None once the subset expired
            self._since_subset = moved
        if moved is not None:
            # while the subset holds, (its bound + the displacement at which it was taken)
            # bounds the Verlet-list displacement: the list skips its own pass over x
            self._subset_calls += 1
            nl.update(x, (moved + self._moved_at_subset) * (1.0 + 1e-12))
        else:
            nl.update(
                x,
                None
                if hint is None or nl.displacement_bound is None
                else nl.displacement_bound + hint,
            )
        if self._version != nl.n_builds:
            self._version = nl.n_builds
            self._full = PairSet(nl.i, nl.j, nl.shift, nl.a_ij, self.n, self.eps)
            self._act = self._full
            # a new Verlet list: try the subset again, with a margin shrunk towards the base
            self._skin_c = max(self._skin_c / 1.5, self.contact_skin)
            if self._skin_c < nl.skin:
                self._take_subset(x)
        elif subset and moved is None:
            # the subset expired: a short-lived one widens the margin (as the Verlet skin)
            if self._subset_calls < SUBSET_MIN_LIFE:
                self._skin_c *= 1.5
            if self._skin_c < nl.skin:
                self._take_subset(x)
            else:
                self._act = self._full

    def _take_subset(self, x):
        """Evaluate only the Verlet pairs closer than ``a_ij + margin``."""
        full = cast(PairSet, self._full)
        if self._compiled:
            keep = near_pairs(full, x, self._skin_c)  # the same pairs from the same distances
        else:
            self._act = full
            _, r = self._separations_active(x, None)
            keep = np.flatnonzero(r < full.a + self._skin_c)
        self._act = full.subset(keep)
        self._subset_ref = x.copy()
        self._subset_calls = 0
        self._since_subset = 0.0
        # displacement since the Verlet build, to bound it later without a pass over x
        self._moved_at_subset = self.nl.max_displacement(x)
        self.n_subset_builds += 1

    def _subset_bound(self, x):
        """An upper bound on any grain's displacement since the subset was taken, or None
        when it may exceed half the margin (the subset must be retaken)."""
        if self._subset_ref.shape != x.shape:
            return None
        half = 0.5 * self._skin_c
        d = np.abs(x - self._subset_ref).max() * np.sqrt(x.shape[1])  # >= the Euclidean max
        if d > half:
            d = float(np.sqrt(rownorm2(x - self._subset_ref).max()))
            if d > half:
                return None
        return d

    def pair_set(self, x: ArrayLike) -> PairSet:
        """Update the Verlet list and the contact subset for positions ``x [n, dim]`` and
        return the evaluated :class:`PairSet` (a new object whenever the set changed)."""
        self._refresh(self._positions(x))
        return cast(PairSet, self._act)  # set by _refresh

    def supports_compiled_fire(self) -> bool:
        """Whether :mod:`vctg_sim.packing.compiled_fire` computes this model's forces: true for
        SoftSpheres, false for a subclass that overrides :meth:`forces`."""
        return type(self).forces is SoftSpheres.forces

    @contextmanager
    def compiled_evaluation(self) -> Iterator[SoftSpheres]:
        """Within this context the model evaluates with the compiled kernels of
        :mod:`~vctg_sim.packing.compiled_fire` (numba): its forces, separations and contact
        subsets are the numpy evaluation's bits, and a cubic box's Verlet lists come from the
        compiled cell list (:func:`~vctg_sim.packing.compiled_fire.cell_list_pairs`: the same
        pairs, in cell order).  The compiled FIRE loop runs in it; without numba it changes
        nothing."""
        old = self.nl.compiled_search, self._compiled
        on = compiled_available()
        self.nl.compiled_search, self._compiled = on, on
        try:
            yield self
        finally:
            self.nl.compiled_search, self._compiled = old

    @property
    def box_length(self) -> float:
        """The cell's largest extent along a coordinate axis (box units): the scale of the
        positions' rounding."""
        return float(cast(float, self._length))

    @property
    def evaluated_pair_set(self) -> PairSet:
        """The :class:`PairSet` the last evaluation used (no refresh; set by the first)."""
        return cast(PairSet, self._act)

    @property
    def pairs(self) -> tuple[IntArray, IntArray]:
        """The evaluated pairs ``(i [m], j [m])`` (the contact subset, or the whole Verlet
        list with ``contact_skin=0``), in Verlet-list order."""
        ps = cast(PairSet, self._act)  # set by the first evaluation
        return ps.i, ps.j

    def _separations(
        self, x: FloatArray, lo: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Pair separations ``dr [dim, m]`` (component-major) and distances ``r [m]``."""
        _check_low_part(x, lo)
        self._refresh(x)
        return self._separations_active(x, lo)

    def _separations_active(self, x, lo):
        if self._compiled:
            return kernel_separations(self._act, x, lo)
        return flat_separations(self._act, x, lo)

    def _pair(self, x, lo=None):
        """Per-pair ``(dr [dim, m] (component-major), r, overlap, |f|/r)`` on :attr:`pairs`.

        ``lo`` ``[n, dim]`` (optional) is the low-order part of compensated positions
        ``x + lo`` (see :func:`vctg_sim.packing.vecops.two_sum_add`): separations are then accurate
        to ~1e-18
        instead of the ~1e-16 rounding of coordinates in [0, 1).
        """
        dr, r = self._separations(x, lo)
        ov = 1.0 - r * self._act.inv_a
        np.maximum(ov, 0.0, out=ov)
        with np.errstate(divide="ignore", invalid="ignore"):
            fr = self._act.eps_inv_a * ov / r
        if not np.all(r > 0):
            fr[r == 0] = 0.0  # coincident centres: no defined direction
        return dr, r, ov, fr

    def _fr(self, x, lo=None):
        """Hot path: ``(dr [dim, m], |f|/r [m])`` with
        ``|f|/r = max(eps/(a r) - eps/a^2, 0)`` (4 array passes instead of 8)."""
        dr, r = self._separations(x, lo)
        return dr, force_over_distance(self._act, r)

    def _scatter_forces(self, f, n):
        """Net forces ``[n, dim]`` from pair forces ``f [dim, m]`` (on i from j)."""
        if f.shape[1] == 0:
            return np.zeros((n, f.shape[0]))
        return csr_matvec(self._act.S, f.reshape(-1)).reshape(n, f.shape[0])

    def _positions(self, x: ArrayLike) -> FloatArray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] != self.n or x.shape[1] not in (2, 3):
            raise ValueError(
                f"positions must have shape [{self.n}, 2] or [{self.n}, 3]"
                f" (one row per grain), got {x.shape}"
            )
        return x if x.flags.c_contiguous else np.ascontiguousarray(x)

    def forces(self, x: ArrayLike, lo: FloatArray | None = None) -> FloatArray:
        """Net force on every grain ``[n, dim]`` at positions ``x (+ lo)``."""
        x = self._positions(x)
        if self._compiled:
            _check_low_part(x, lo)
            self._refresh(x)
            self.n_evals += 1
            return pair_forces(self._act, x, lo)
        dr, fr = self._fr(x, lo)
        dr *= fr
        self.n_evals += 1
        return self._scatter_forces(dr, x.shape[0])

    def energy_forces(self, x: ArrayLike, lo: FloatArray | None = None) -> tuple[float, FloatArray]:
        """``(energy, forces [n, dim])``."""
        x = self._positions(x)
        dr, r, ov, fr = self._pair(x, lo)
        e = 0.5 * self.eps * float(np.einsum("i,i->", ov, ov))
        dr *= fr
        self.n_evals += 1
        return e, self._scatter_forces(dr, x.shape[0])

    def energy(self, x: ArrayLike, lo: FloatArray | None = None) -> float:
        x = self._positions(x)
        _, _, ov, _ = self._pair(x, lo)
        return 0.5 * self.eps * float(np.einsum("i,i->", ov, ov))

    def contact_stats(self, x: ArrayLike, lo: FloatArray | None = None) -> tuple[int, float]:
        """``(number of contacts, mean contact force magnitude)`` at ``x``.

        Overlaps below ``OVERLAP_NOISE`` (relative, float64 round-off of positions) do
        not count as contacts here, so an unjammed state whose residual overlaps are
        pure round-off is recognised as force free.
        """
        x = self._positions(x)
        _, r, ov, fr = self._pair(x, lo)
        m = ov > OVERLAP_NOISE
        nc = int(m.sum())
        return nc, (float(np.mean(fr[m] * r[m])) if nc else 0.0)

    def pair_gaps(self, x: ArrayLike, lo: FloatArray | None = None) -> tuple[IntArray, FloatArray]:
        """``(pairs [m, 2] (i < j), 1 - r/a [m])`` for the evaluated pairs at ``x (+ lo)``:
        positive for overlapping pairs, negative for gaps (relative to ``a_ij``)."""
        x = self._positions(x)
        _, r = self._separations(x, lo)
        ps = cast(PairSet, self._act)  # set by _separations
        return np.stack([ps.i, ps.j], axis=1), 1.0 - r * ps.inv_a

    def contacts(
        self, x: ArrayLike, lo: FloatArray | None = None
    ) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
        """Contacts (``overlap > 0``) at ``x (+ lo)`` from the current Verlet list.

        Returns ``(contacts [c, 2], f [c, dim] on contacts[:,0] from contacts[:,1],
        dr [c, dim] = x_i - x_j (periodic), a_ij [c])``.
        """
        x = self._positions(x)
        dr, r, ov, fr = self._pair(x, lo)
        m = ov > 0.0
        drm = np.ascontiguousarray(dr[:, m].T)
        ps = cast(PairSet, self._act)  # set by _pair
        return (np.stack([ps.i[m], ps.j[m]], axis=1), drm * fr[m, None], drm, ps.a[m])
