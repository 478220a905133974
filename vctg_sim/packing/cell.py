"""General periodic cell (rectangular, sheared, triclinic) in d = 2 and d = 3.

A :class:`Cell` is the cell matrix ``h [d, d]`` whose *columns* are the cell vectors (box
units); a lab-frame point ``r [d]`` has reduced coordinates ``s = h^-1 r`` and the cell
is ``0 <= s_k < 1``.  Lattice translations are ``h n`` (``n`` integer).  The simulator
keeps lab-frame positions ``x [n, d]`` (what forces, stresses and contact vectors need)
and goes through reduced coordinates for everything periodic:

* :meth:`Cell.image_shift` / :meth:`Cell.minimum_image` -- ``h rint(h^-1 dr)``: the
  reduced-coordinate minimum image.  **Validity bound**: it returns the shortest image
  of every separation shorter than :attr:`Cell.max_cutoff` = half the smallest distance
  between lattice planes, ``w_min / 2`` with ``w_k = 1 / |row k of h^-1|`` (such a
  vector has ``|s_k| < 1/2`` for every k).  Pair cutoffs (contact distance + skin) must
  stay below it.  For simple shear ``h = [[L, gamma L], [0, L]]`` the bound is
  ``L / (2 sqrt(1 + gamma^2))``; once ``|gamma| > 1/2`` :meth:`Cell.remapped` replaces
  the tilt by ``gamma - rint(gamma)`` (the Lees-Edwards-equivalent cell ``h M``, ``M``
  unimodular integer), so the bound never drops below ``L / sqrt(5)``.
* :meth:`Cell.wrap` / :meth:`Cell.wrap_compensated` -- positions into the cell.
* :meth:`Cell.q_lattice` -- the Fourier lattice ``q = 2 pi h^-T n``; ``q . r = 2 pi n . s``,
  so a lattice sum over grains is the unit-cube sum of the reduced coordinates.
* :meth:`Cell.deformed` (``F h``, an affine strain of the cell), :meth:`Cell.rotated`.

The unit cube is ``Cell(np.eye(d))``; the simulator's default path (a scalar ``box``)
does not construct a Cell at all, and ``Cell(np.eye(d))`` reproduces it bit for bit
(``h^-1 = I`` exactly, products with 0/1 are exact).
"""

from __future__ import annotations

import numpy as np

from vctg_sim.packing.space import wrap
from vctg_sim.packing.vecops import two_sum_add
from vctg_theory.array_types import ArrayLike, FloatArray, IntArray

__all__ = ["Cell", "as_cell", "simple_shear_cell", "aspect_cell", "fold_reduced"]

_TWO_PI = 2.0 * np.pi


class Cell:
    """Periodic cell ``h [d, d]`` (columns = cell vectors, box units), ``d`` = 2 or 3,
    ``det h > 0``.

    Attributes: ``h [d, d]``, ``h_inv [d, d]``, ``dim``, ``volume`` (``det h``, box units^d).
    """

    def __init__(self, h: ArrayLike):
        h = np.array(h, dtype=np.float64)
        if h.ndim != 2 or h.shape[0] != h.shape[1] or h.shape[0] not in (2, 3):
            raise ValueError(f"cell h must be a (2, 2) or (3, 3) matrix, got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError("cell h contains NaN or inf")
        det = float(np.linalg.det(h))
        if not det > 0:
            raise ValueError(
                f"cell h must have det h > 0 (right-handed cell vectors), got {det:.6g}"
            )
        h.setflags(write=False)
        self.h = h
        self.h_inv = np.linalg.inv(h)
        self.h_inv.setflags(write=False)
        self.dim = h.shape[0]
        self.volume = det

    def __repr__(self) -> str:
        return f"Cell({self.h.tolist()!r})"

    def same_as(self, other: Cell) -> bool:
        """True if ``other`` has the identical cell matrix."""
        return isinstance(other, Cell) and np.array_equal(self.h, other.h)

    # -- geometry
    @property
    def side(self) -> float:
        """Side of the cube with the same volume, ``V^(1/d)`` (box units)."""
        return float(self.volume ** (1.0 / self.dim))

    @property
    def plane_spacing(self) -> FloatArray:
        """Distances ``w [d]`` between neighbouring lattice planes ``s_k = const``."""
        return 1.0 / np.linalg.norm(self.h_inv, axis=1)

    @property
    def max_cutoff(self) -> float:
        """``w_min / 2``: every separation shorter than this gets its true minimum image
        from :meth:`minimum_image` (see the module docstring)."""
        return 0.5 * float(self.plane_spacing.min())

    @property
    def is_orthogonal(self) -> bool:
        return bool(np.all(self.h == np.diag(np.diag(self.h))))

    def reduced(self, x: ArrayLike) -> FloatArray:
        """Reduced coordinates ``s = h^-1 x`` ``[..., d]`` of lab vectors ``x [..., d]``."""
        return np.asarray(x, dtype=np.float64) @ self.h_inv.T

    def lab(self, s: ArrayLike) -> FloatArray:
        """Lab vectors ``h s`` ``[..., d]`` of reduced coordinates ``s [..., d]``."""
        return np.asarray(s, dtype=np.float64) @ self.h.T

    # -- periodicity
    def image_shift(self, v: ArrayLike) -> FloatArray:
        """Lattice translation ``h rint(h^-1 v)`` ``[..., d]`` nearest to ``v`` in reduced
        coordinates (the true nearest one for ``|v - shift| < max_cutoff``)."""
        return np.rint(self.reduced(v)) @ self.h.T

    def minimum_image(self, dr: ArrayLike) -> FloatArray:
        """``dr - image_shift(dr)`` ``[..., d]``: reduced components in ``[-1/2, 1/2]``."""
        dr = np.asarray(dr, dtype=np.float64)
        return dr - self.image_shift(dr)

    def displacement(self, a: ArrayLike, b: ArrayLike) -> FloatArray:
        """Minimum-image ``a - b`` ``[..., d]`` (lab frame, box units)."""
        return self.minimum_image(np.asarray(a, dtype=np.float64) - b)

    def wrap(self, x: ArrayLike) -> FloatArray:
        """Positions ``x [n, d]`` moved by lattice vectors into the cell (reduced
        coordinates in ``[0, 1)`` up to one rounding); a new array."""
        x = np.asarray(x, dtype=np.float64)
        return x - np.floor(self.reduced(x)) @ self.h.T

    def wrap_compensated(
        self, x: FloatArray, lo: FloatArray | None
    ) -> tuple[FloatArray, FloatArray | None]:
        """Compensated positions ``x + lo`` ``[n, d]`` moved into the cell, the lattice
        shift added with :func:`~vctg_sim.packing.vecops.two_sum_add` (the low part survives).
        ``lo`` may be None.  Returns ``(x [n, d], lo [n, d] or None)``, new arrays; the
        reduced coordinates land in ``[0, 1)`` up to one rounding (pair searches re-fold
        them, :func:`vctg_sim.packing.neighbors.find_pairs_in_cell`)."""
        s = self.reduced(x if lo is None else x + lo)
        k = np.floor(s)
        if lo is None:
            lo = np.zeros_like(x)
            if not k.any():
                return x.copy(), None
        x = x.copy()
        lo = lo.copy()
        two_sum_add(x, lo, -(k @ self.h.T))
        k = np.floor(self.reduced(x + lo))  # rounding can leave s = -tiny or s = 1
        if k.any():
            two_sum_add(x, lo, -(k @ self.h.T))
        return x, lo

    # -- reciprocal lattice
    def q_lattice(self, q_max: float) -> tuple[FloatArray, IntArray]:
        """Fourier lattice ``q = 2 pi h^-T n`` with ``0 < |q| <= q_max`` (1/box units).

        Returns ``(q [nq, d], nvec [nq, d] int)`` in lexicographic order of ``nvec``
        (the order of :func:`vctg_sim.observables.stress_correlation.q_lattice`, which it reproduces
        for
        ``h = I``).  ``|n_k| <= |c_k| q_max / 2 pi`` with ``c_k`` the k-th cell vector.
        """
        q_max = float(q_max)
        if not np.isfinite(q_max) or q_max <= 0:
            raise ValueError(f"q_max must be finite and > 0, got {q_max}")
        cols = np.linalg.norm(self.h, axis=0)
        M = np.floor(q_max * cols / _TWO_PI * (1 + 1e-12)).astype(int)
        axes = [np.arange(-m, m + 1) for m in M]
        nvec = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.dim)
        q = (nvec @ self.h_inv) * _TWO_PI
        qn = np.linalg.norm(q, axis=1)
        keep = (qn > 0) & (qn <= q_max * (1 + 1e-12))
        if not keep.any():
            raise ValueError(
                f"q_max = {q_max} is below the smallest lattice wave number of "
                f"the cell; no q vectors"
            )
        return q[keep], nvec[keep]

    # -- transformations
    def deformed(self, F: ArrayLike) -> Cell:
        """The cell ``F h`` after the affine deformation ``F [d, d]`` (lab frame)."""
        F = np.asarray(F, dtype=np.float64)
        if F.shape != (self.dim, self.dim):
            raise ValueError(f"F must have shape ({self.dim}, {self.dim}), got {F.shape}")
        return Cell(F @ self.h)

    def rotated(self, R: ArrayLike) -> Cell:
        """The cell ``R h`` rigidly rotated by the proper rotation ``R [d, d]``."""
        R = np.asarray(R, dtype=np.float64)
        if R.shape != (self.dim, self.dim) or not np.allclose(
            R @ R.T, np.eye(self.dim), atol=1e-12
        ):
            raise ValueError(f"R must be a ({self.dim}, {self.dim}) rotation matrix")
        return self.deformed(R)

    def remapped(self, max_rounds: int = 64) -> tuple[Cell, IntArray]:
        """The same lattice with the shortest, most orthogonal cell vectors the greedy
        size reduction finds: ``(Cell(h M), M)`` with ``M [d, d]`` unimodular integer.

        Each round replaces ``c_i -> c_i - rint(c_i . c_j / c_j . c_j) c_j`` for all
        ``i != j`` until nothing changes (Lagrange-Gauss reduction in 2D).  For simple
        shear it is the Lees-Edwards remap ``gamma -> gamma - rint(gamma)``.  ``M = I``
        (and the same Cell object) when the cell is already reduced.
        """
        d = self.dim
        M = np.eye(d, dtype=np.int64)
        for _ in range(max_rounds):
            changed = False
            for i in range(d):
                for j in range(d):
                    if i == j:
                        continue
                    hm = self.h @ M
                    k = int(np.rint(hm[:, i] @ hm[:, j] / (hm[:, j] @ hm[:, j])))
                    if k:
                        M[:, i] -= k * M[:, j]
                        changed = True
            if not changed:
                break
        else:
            raise RuntimeError(f"cell reduction did not settle in {max_rounds} rounds: {self!r}")
        if np.array_equal(M, np.eye(d, dtype=np.int64)):
            return self, M
        return Cell(self.h @ M), M


def as_cell(cell: Cell | ArrayLike, dim: int | None = None, name: str = "cell") -> Cell:
    """A :class:`Cell` from a Cell or a ``[d, d]`` matrix; ValueError naming ``name``."""
    if not isinstance(cell, Cell):
        try:
            cell = Cell(cell)
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None
    if dim is not None and cell.dim != dim:
        raise ValueError(f"{name} is a {cell.dim}D cell but dim = {dim}")
    return cell


def simple_shear_cell(dim: int, gamma: float, side: float = 1.0) -> Cell:
    """Cube of side ``side`` sheared by ``gamma`` in the x-y plane: ``h = side (I +
    gamma e_x e_y^T)`` (displacement along x proportional to y)."""
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    h = np.eye(dim) * float(side)
    h[0, 1] = float(gamma) * float(side)
    return Cell(h)


def aspect_cell(dim: int, aspect: float) -> Cell:
    """Rectangular cell of unit volume whose x side is ``aspect`` times each other side:
    ``h = diag(a, 1, ..) a^(-1/d)`` (an anisotropically compressed box)."""
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    if (
        isinstance(aspect, bool)
        or not isinstance(aspect, (int, float, np.integer, np.floating))
        or not np.isfinite(aspect)
        or not aspect > 0
    ):
        raise ValueError(f"aspect must be a finite number > 0, got {aspect!r}")
    sides = np.ones(dim)
    sides[0] = float(aspect)
    return Cell(np.diag(sides * float(aspect) ** (-1.0 / dim)))


def fold_reduced(cell: Cell, x: ArrayLike) -> FloatArray:
    """Reduced coordinates of ``x [n, d]`` folded into ``[0, 1)`` exactly (as
    ``scipy.spatial.cKDTree(boxsize=1)`` requires) -> ``[n, d]``."""
    return wrap(cell.reduced(x), 1.0)
