"""Periodic neighbour (Verlet) lists with a skin, d = 2 and d = 3.

A :class:`NeighborList` stores every unordered pair ``(i, j)`` whose periodic distance is
below ``a_ij + skin`` (``a_ij = a_i + a_j``) at build time, together with the fixed image
shift ``shift [m, dim]`` that makes ``x[i] - x[j] + shift`` the minimum-image separation.
Positions may be *unwrapped* (they drift out of the box during minimisation); the shifts
stay valid until a rebuild, which happens when some grain moved more than ``skin / 2``
since the last build (then no pair can have come closer than ``a_ij`` unseen).

Pair search: ``scipy.spatial.cKDTree`` with ``boxsize`` (periodic) for large systems, a
brute-force all-pairs minimum-image search for small ones or whenever the search radius
is comparable to the box (where a cell/tree search with few cells is error prone). Both
give identical lists (tested).

General periodic cell: ``box`` may be a :class:`vctg_sim.packing.cell.Cell` (sheared or
rectangular); then :func:`find_pairs_in_cell` searches in reduced coordinates (a periodic
``cKDTree`` on ``s = h^-1 x`` with the search radius scaled by ``|h^-1|_2``, then the
exact lab-frame filter) and the shifts are lattice vectors ``h n``.  The cutoff
``a_ij + skin`` must stay below the cell's :attr:`~vctg_sim.packing.cell.Cell.max_cutoff` (the
adaptive skin is capped there).  A scalar ``box`` runs the cube code unchanged.

Units: box units (box side ``box``, default 1). Shapes: positions ``[n, dim]``, radii
``[n]``, pairs ``[m]``.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from scipy.spatial import cKDTree

from vctg_sim.packing.cell import Cell, fold_reduced
from vctg_sim.packing.compiled_fire import cell_list_pairs, compiled_available
from vctg_sim.packing.space import image_shift, minimum_image, wrap
from vctg_sim.packing.vecops import rownorm2
from vctg_theory.array_types import ArrayLike, FloatArray, IntArray

__all__ = ["NeighborList", "find_pairs", "brute_force_pairs", "find_pairs_in_cell"]

#: below this many grains the all-pairs search is used (it is exact and cheap).
BRUTE_FORCE_MAX_N = 384


def brute_force_pairs(positions, radii, skin: float, box: float = 1.0):
    """All pairs with minimum-image distance ``< a_ij + skin`` (O(n^2) memory/time).

    Returns ``(i, j, dr)`` with ``i < j`` int64 ``[m]`` and minimum-image separations
    ``dr = x_i - x_j`` ``[m, dim]``.
    """
    x = np.asarray(positions, dtype=np.float64)
    n = x.shape[0]
    i, j = np.triu_indices(n, k=1)
    dr = minimum_image(x[i] - x[j], box)
    r2 = rownorm2(dr)
    cut = radii[i] + radii[j] + skin
    keep = r2 < cut * cut
    return i[keep].astype(np.int64), j[keep].astype(np.int64), dr[keep]


def find_pairs(positions, radii, skin: float, box: float = 1.0, method: str = "auto"):
    """Pairs with periodic distance ``< a_ij + skin``; see :func:`brute_force_pairs`.

    ``method``: ``'auto'`` | ``'kdtree'`` | ``'brute'``.
    """
    x = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    n = x.shape[0]
    rmax = 2.0 * float(radii.max()) + skin
    if method == "auto":
        method = "brute" if (n <= BRUTE_FORCE_MAX_N or rmax > 0.25 * box) else "kdtree"
    if method == "brute":
        return brute_force_pairs(x, radii, skin, box)
    if method != "kdtree":
        raise ValueError(f"method must be 'auto', 'kdtree' or 'brute', got {method!r}")
    if rmax >= 0.5 * box:
        raise ValueError("kdtree pair search needs a search radius < box/2; use 'brute'")
    w = wrap(x, box)
    tree = cKDTree(w, boxsize=box)
    pairs = tree.query_pairs(rmax, output_type="ndarray")
    if pairs.size == 0:
        return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, x.shape[1])))
    i = pairs[:, 0].astype(np.int64)
    j = pairs[:, 1].astype(np.int64)
    dr = minimum_image(w[i] - w[j], box)
    r2 = rownorm2(dr)
    cut = radii[i] + radii[j] + skin
    keep = r2 < cut * cut
    # query_pairs returns i < j, in tree order (spatially coherent: good locality)
    return i[keep], j[keep], dr[keep]


def find_pairs_in_cell(positions, radii, skin: float, cell: Cell, method: str = "auto"):
    """Pairs with minimum-image distance ``< a_ij + skin`` in a general periodic ``cell``
    (:class:`~vctg_sim.packing.cell.Cell`); same return as :func:`brute_force_pairs`.

    ``'kdtree'``: a periodic tree on the folded reduced coordinates, queried with the
    radius ``r_max |h^-1|_2`` (a superset of the lab-frame ball), then filtered by the
    lab-frame minimum-image distance; ``'brute'``: all pairs.  Both are exact while
    ``r_max = 2 a_max + skin < cell.max_cutoff`` (ValueError otherwise).  For
    ``h = I`` both reproduce :func:`find_pairs` bit for bit.
    """
    x = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    n = x.shape[0]
    rmax = 2.0 * float(radii.max()) + skin
    if rmax >= cell.max_cutoff:
        raise ValueError(
            f"pair search radius {rmax:.4g} >= the cell's minimum-image bound "
            f"{cell.max_cutoff:.4g} (half the smallest lattice-plane spacing); "
            "remap the cell (Cell.remapped) or use more grains"
        )
    rs = rmax * float(np.linalg.norm(cell.h_inv, 2))
    if method == "auto":
        method = "brute" if (n <= BRUTE_FORCE_MAX_N or rs > 0.25) else "kdtree"
    if method not in ("brute", "kdtree"):
        raise ValueError(f"method must be 'auto', 'kdtree' or 'brute', got {method!r}")
    if method == "kdtree" and rs >= 0.5:
        raise ValueError("kdtree pair search needs a reduced search radius < 1/2; use 'brute'")
    if method == "brute":
        i, j = np.triu_indices(n, k=1)
        dr = cell.minimum_image(x[i] - x[j])
    else:
        s = fold_reduced(cell, x)
        pairs = cKDTree(s, boxsize=1.0).query_pairs(rs, output_type="ndarray")
        if pairs.size == 0:
            return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, x.shape[1])))
        i = pairs[:, 0].astype(np.int64)
        j = pairs[:, 1].astype(np.int64)
        w = cell.lab(s)
        dr = cell.minimum_image(w[i] - w[j])
    r2 = rownorm2(dr)
    cut = radii[i] + radii[j] + skin
    keep = r2 < cut * cut
    return i[keep].astype(np.int64), j[keep].astype(np.int64), dr[keep]


class NeighborList:
    """Verlet list with skin for ``n`` grains of the given radii in a periodic box
    (side ``box``) or a general :class:`~vctg_sim.packing.cell.Cell` ``box``.

    Attributes, valid after :meth:`build`:

    * ``i, j`` -- ``[m]`` int64 pair indices (``i < j``);
    * ``shift`` -- ``[m, dim]`` image shifts: ``x[i] - x[j] + shift`` is the minimum image;
    * ``a_ij`` -- ``[m]`` contact distances;
    * ``n_builds`` -- number of (re)builds so far.
    """

    def __init__(
        self,
        radii: ArrayLike,
        box: float | Cell = 1.0,
        skin: float | None = None,
        method: str = "auto",
        adaptive: bool = True,
    ):
        self.radii = np.asarray(radii, dtype=np.float64)
        self.cell = box if isinstance(box, Cell) else None
        self.box = box if isinstance(box, Cell) else float(box)
        # the (adaptive) skin must keep the search radius inside the cell's minimum-image bound
        self.max_skin = (
            np.inf
            if self.cell is None
            else 0.999 * (self.cell.max_cutoff - 2.0 * float(self.radii.max()))
        )
        if skin is None:
            skin = 0.2 * 2.0 * float(self.radii.min())  # 0.2 small diameters
            if self.cell is not None:
                skin = min(skin, self.max_skin)
        if not skin > 0:
            raise ValueError(f"skin must be > 0, got {skin!r}")
        self.skin = float(skin)
        self.base_skin = self.skin
        self.adaptive = adaptive
        self.method = method
        #: build with the compiled cell list where it applies (a cubic box, ``method='auto'``,
        #: more grains than the all-pairs search takes, numba importable): the same pairs in
        #: another order
        self.compiled_search = False
        self._calls = 0
        self.n_builds = 0
        self.x_ref: FloatArray | None = None
        self.i: IntArray | None = None
        self.j: IntArray | None = None
        self.shift: FloatArray | None = None
        self.a_ij: FloatArray | None = None
        #: an upper bound on every grain's displacement since the build, as established by
        #: the last :meth:`update` (box units; None before the first build)
        self.displacement_bound: float | None = None

    def build(self, positions: ArrayLike) -> None:
        """(Re)build the list from ``positions [n, dim]`` (unwrapped allowed)."""
        x = np.asarray(positions, dtype=np.float64)
        found = None
        compiled = self.compiled_search and self.method == "auto" and self.cell is None
        if compiled and x.shape[0] > BRUTE_FORCE_MAX_N:
            if compiled_available():
                box = cast(float, self.box)
                found = cell_list_pairs(wrap(x, box), self.radii, self.skin, box)
        if found is not None:
            i, j, dr = found
            shift = image_shift(dr - (x[i] - x[j]), self.box)
        elif self.cell is None:
            # without a cell, box is the float side
            i, j, dr = find_pairs(x, self.radii, self.skin, cast(float, self.box), self.method)
            # fixed shifts relative to the (possibly unwrapped) positions
            shift = image_shift(dr - (x[i] - x[j]), self.box)
        else:
            i, j, dr = find_pairs_in_cell(x, self.radii, self.skin, self.cell, self.method)
            shift = self.cell.image_shift(dr - (x[i] - x[j]))
        self.i, self.j, self.shift = i, j, shift
        self.a_ij = self.radii[i] + self.radii[j]
        self.x_ref = x.copy()
        self.n_builds += 1
        self._calls = 0
        self.displacement_bound = 0.0

    def max_displacement(self, positions: ArrayLike) -> float:
        """Largest displacement of any grain since the last build."""
        d = np.asarray(positions) - self.x_ref
        return float(np.sqrt(rownorm2(d).max())) if d.size else 0.0

    def update(self, positions: ArrayLike, bound: float | None = None) -> bool:
        """Rebuild if needed (max displacement > skin/2). Returns True if rebuilt.

        ``bound``: optional upper bound on every grain's displacement since the build
        (box units), known to the caller; at or below ``skin/2`` it settles the question
        without a pass over ``positions`` (the decision is the same as without it).

        Adaptive skin (``adaptive=True``): if the list lived fewer than 16 updates the
        skin grows x1.5 (at most 4x the base skin, e.g. while random initial overlaps
        are pushed apart); if it lived more than 400 it shrinks back towards the base.
        """
        if self.x_ref is None or self.x_ref.shape != np.shape(positions):
            self.build(positions)
            return True
        self._calls += 1
        if bound is not None and bound <= 0.5 * self.skin:
            self.displacement_bound = bound
            return False
        d = np.abs(np.asarray(positions) - self.x_ref).max() if self.x_ref.size else 0.0
        # cheap bound first: |d| <= sqrt(dim) * max component
        self.displacement_bound = d * np.sqrt(self.x_ref.shape[1])
        if self.displacement_bound <= 0.5 * self.skin:
            return False
        self.displacement_bound = self.max_displacement(positions)
        if self.displacement_bound > 0.5 * self.skin:
            if self.adaptive:
                if self._calls < 16:
                    self.skin = min(1.5 * self.skin, 4.0 * self.base_skin, self.max_skin)
                elif self._calls > 400:
                    self.skin = max(self.skin / 1.5, self.base_skin)
            self.build(positions)
            return True
        return False
