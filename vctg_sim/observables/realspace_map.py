"""Real-space stress fields of packings: :func:`coarse_grain` (box-averaged grain stresses on a
periodic grid) and :class:`RealSpaceCorrelation` (the correlation map of that field by FFT,
accumulated over packings, freud style).  Units: box units; stresses are force moments
(``'volume'``: per unit volume)."""

from __future__ import annotations

from typing import Literal, Self

import numpy as np

from vctg_sim.observables.accumulate import RunningMean
from vctg_sim.observables.grain_stress import (
    StressField,
    accumulator_frame,
    as_voigt,
    box_lengths,
    extract_stress_grains,
)
from vctg_sim.packing.cell import Cell
from vctg_sim.packing.jammed import Packing
from vctg_sim.packing.space import wrap
from vctg_theory.array_types import ArrayLike, FloatArray
from vctg_theory.voigt import check_dim, voigt_size

__all__ = ["coarse_grain", "RealSpaceCorrelation"]


def coarse_grain(
    positions: ArrayLike,
    stresses: ArrayLike,
    box: float | ArrayLike | Cell = 1.0,
    n_grid: int = 32,
    normalize: Literal["volume", "mean"] = "volume",
) -> FloatArray:
    """Box-average per-grain stresses onto a periodic grid.

    ``positions [N, d]``, ``stresses [N, d, d]`` or Voigt ``[N, n]``, ``n_grid`` cells per
    axis.  ``normalize='volume'``: sum of grain force moments in a cell divided by the cell
    volume (a stress, force / length^{d-1}; its FFT times the cell volume approximates the
    lattice sum at small q); ``'mean'``: mean over grains in the cell (empty cells 0).
    Returns ``[n_grid]*d + [n]``.
    """
    r = np.asarray(positions, dtype=float)
    if r.ndim != 2 or r.shape[1] not in (2, 3):
        raise ValueError(f"positions must have shape (N, 2|3); got {r.shape}")
    dim = r.shape[1]
    sv = as_voigt(stresses, dim, r.shape[0])
    if int(n_grid) != n_grid or n_grid < 1:
        raise ValueError(f"n_grid must be a positive integer, got {n_grid!r}")
    if normalize not in ("volume", "mean"):
        raise ValueError(f"normalize must be 'volume' or 'mean', got {normalize!r}")
    n_grid, L = int(n_grid), box_lengths(box, dim)
    cell = np.floor(wrap(r / L, 1.0) * n_grid).astype(int) % n_grid
    flat = np.ravel_multi_index(tuple(cell.T), (n_grid,) * dim)
    nc = n_grid**dim
    out = np.stack(
        [np.bincount(flat, weights=sv[:, a], minlength=nc) for a in range(sv.shape[1])], -1
    )
    if normalize == "volume":
        out /= np.prod(L) / nc
    else:
        cnt = np.bincount(flat, minlength=nc)
        out = np.divide(out, cnt[:, None], out=np.zeros_like(out), where=cnt[:, None] > 0)
    return out.reshape((n_grid,) * dim + (sv.shape[1],))


class RealSpaceCorrelation(RunningMean):
    """Real-space correlation map of the box-averaged stress field, by FFT (freud style).

    For each packing the field ``f = coarse_grain(...)`` (non-rattlers) has its cell mean
    removed, ``Delta f``; the map is
    ``G_ab(r) = mean_x Delta f_a(x + r) Delta f_b(x) = ifft(F_a conj F_b) / N_cells``
    (circular, so ``G(0) = mean_x Delta f_a Delta f_b`` -- Parseval), averaged over packings.
    ``map`` is ``[n_grid]*d + [n, n]`` with ``r = 0`` at index ``n_grid // 2`` (fftshift);
    ``coords`` gives the cell offsets per axis; ``map_err`` the standard error.  ``box`` a
    general :class:`~vctg_sim.packing.cell.Cell`: the grid tiles the cell in reduced coordinates
    (``coords`` are reduced offsets ``s``, lab offset ``h s``; 'volume' divides by the
    grid cell's volume ``det h / n_grid^d``).
    """

    def __init__(
        self,
        n_grid: int,
        dim: int,
        box: float | ArrayLike | Cell = 1.0,
        normalize: Literal["volume", "mean"] = "volume",
    ):
        self.dim = check_dim(dim)
        if int(n_grid) != n_grid or n_grid < 2:
            raise ValueError(f"n_grid must be an integer >= 2, got {n_grid!r}")
        self.cell = box if isinstance(box, Cell) else None
        self.L = None if self.cell is not None else box_lengths(box, self.dim)
        self.n_grid, self.normalize = int(n_grid), normalize
        self.n = voigt_size(self.dim)
        self.reset()

    def reset(self) -> Self:
        """Forget all accumulated packings; returns self."""
        super().reset()
        self.last_field = self.last_density = self.last_mean_stress = None
        return self

    def compute(self, packing: Packing | StressField, reset: bool = False) -> Self:
        """Add one packing (``Packing`` or
        :class:`~vctg_sim.observables.grain_stress.StressField`); returns self."""
        if reset:
            self.reset()
        pos, sv, L, _ = extract_stress_grains(packing, self.dim)
        pos, L = accumulator_frame(pos, L, self.cell, self.L)
        f = coarse_grain(pos, sv, L, self.n_grid, self.normalize)
        if self.cell is not None and self.normalize == "volume":
            f = f / self.cell.volume  # the reduced grid cell has volume 1 / n_grid^d
        axes = tuple(range(self.dim))
        df = f - f.mean(axis=axes)
        F = np.fft.fftn(df, axes=axes)
        G = (
            np.fft.ifftn(F[..., :, None] * np.conj(F[..., None, :]), axes=axes).real
            / self.n_grid**self.dim
        )
        self._add(G=np.fft.fftshift(G, axes=axes))
        self.last_field = f
        return self

    @property
    def coords(self) -> list[FloatArray]:
        spans = self.L if self.cell is None else np.ones(self.dim)
        return [(np.arange(self.n_grid) - self.n_grid // 2) * (L / self.n_grid) for L in spans]

    @property
    def map(self) -> np.ndarray:
        return self._mean("G")

    @property
    def map_err(self) -> np.ndarray:
        return self._sem("G")
