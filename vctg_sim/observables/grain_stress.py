"""Stress data as the correlation accumulators take it: a :class:`StressField` (raw positions
and per-grain stresses, e.g. experimental data) or a :class:`~vctg_sim.packing.jammed.Packing`
(non-rattlers), reduced to positions ``[M, d]`` and Voigt stresses ``[M, n]``
(:func:`extract_stress_grains`), and the frame an accumulator sums them in
(:func:`accumulator_frame`: the lab frame of an orthogonal box, or the reduced coordinates
of a general :class:`~vctg_sim.packing.cell.Cell`).  Units: box units, force moments."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vctg_sim.packing.cell import Cell
from vctg_sim.packing.jammed import Packing
from vctg_theory.array_types import ArrayLike, FloatArray
from vctg_theory.voigt import stress_to_voigt, voigt_size

__all__ = ["StressField", "box_lengths", "as_voigt", "extract_stress_grains", "accumulator_frame"]


def box_lengths(box: ArrayLike, dim: int) -> FloatArray:
    """Box side lengths ``[d]`` from a scalar ``L``, a ``[d]`` vector or a diagonal ``[d, d]``."""
    if isinstance(box, Cell):
        raise ValueError(
            "box: a general Cell has no side lengths; this operation needs an "
            "orthogonal box (a scalar or [d] side lengths)"
        )
    b = np.asarray(box, dtype=float)
    if b.ndim == 0:
        b = np.full(dim, float(b))
    elif b.shape == (dim, dim):
        if np.any(b - np.diag(np.diag(b))):
            raise ValueError("box: only orthorhombic (diagonal) boxes are supported")
        b = np.diag(b).copy()
    elif b.shape != (dim,):
        raise ValueError(f"box must be a scalar, shape ({dim},) or ({dim},{dim}); got {b.shape}")
    if not np.all(np.isfinite(b)) or np.any(b <= 0):
        raise ValueError(f"box lengths must be finite and > 0, got {b}")
    return b


def as_voigt(stresses: ArrayLike, dim: int, n_grains: int) -> FloatArray:
    """Per-grain stresses ``[N, d, d]`` or Voigt ``[N, n]`` -> Voigt ``[N, n]`` float64."""
    s = np.asarray(stresses, dtype=float)
    n = voigt_size(dim)
    if s.ndim == 3 and s.shape[1:] == (dim, dim):
        s = stress_to_voigt(s)
    elif not (s.ndim == 2 and s.shape[1] == n):
        raise ValueError(f"stresses must have shape (N, {dim}, {dim}) or (N, {n}); got {s.shape}")
    if s.shape[0] != n_grains:
        raise ValueError(f"stresses has {s.shape[0]} grains but positions has {n_grains}")
    if not np.all(np.isfinite(s)):
        raise ValueError("stresses contain non-finite values")
    return s


@dataclass(frozen=True)
class StressField:
    """Raw stress data: ``positions [N, d]`` (box units), ``stresses [N, d, d]`` or Voigt
    ``[N, n]`` (force moments), ``box`` (scalar, ``[d]`` or a general
    :class:`~vctg_sim.packing.cell.Cell`), optional boolean ``mask [N]``
    of grains to use (e.g. non-rattlers).  Use it for experimental data."""

    positions: np.ndarray
    stresses: np.ndarray
    box: object = 1.0
    mask: np.ndarray | None = None


def extract_stress_grains(
    obj: Packing | StressField, dim: int | None = None
) -> tuple[FloatArray, FloatArray, FloatArray | Cell, int]:
    """-> (positions [M, d], Voigt stresses [M, n], box lengths [d] or a Cell, dim) of the
    grains that carry stress (non-rattlers of a Packing, ``mask`` of a StressField)."""
    if isinstance(obj, Packing):
        pos, sig, box = obj.positions, obj.grain_stress, obj.space
        mask = ~np.asarray(obj.rattler, dtype=bool)
    elif isinstance(obj, StressField):
        pos, sig, box, mask = obj.positions, obj.stresses, obj.box, obj.mask
    else:
        raise ValueError(f"packing must be a Packing or a StressField; got {type(obj).__name__}")
    pos = np.asarray(pos, dtype=float)
    if pos.ndim != 2 or pos.shape[1] not in (2, 3):
        raise ValueError(f"positions must have shape (N, 2) or (N, 3); got {pos.shape}")
    d = pos.shape[1]
    if dim is not None and d != dim:
        raise ValueError(f"packing has dim {d} but the accumulator was built for dim {dim}")
    sv = as_voigt(sig, d, pos.shape[0])
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (pos.shape[0],):
            raise ValueError(f"mask/rattler must have shape ({pos.shape[0]},); got {mask.shape}")
        pos, sv = pos[mask], sv[mask]
    if pos.shape[0] == 0:
        raise ValueError("packing has no stress-carrying grains")
    if isinstance(box, Cell):
        if box.dim != d:
            raise ValueError(f"packing has dim {d} but its cell is {box.dim}D")
        return pos, sv, box, d
    return pos, sv, box_lengths(box, d), d


def accumulator_frame(
    pos: FloatArray, space: FloatArray | Cell, cell: Cell | None, L: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """A packing's positions ``[N, d]`` and side lengths ``[d]`` in an accumulator's frame:
    the lab frame of its orthogonal box ``L`` (``cell`` None), else the reduced coordinates
    (unit cube) of its general ``cell`` -- ``q . r = 2 pi n . s`` makes the lattice sum a
    unit-cube sum, and a reduced grid tiles the cell.  ``space``: the packing's box lengths
    or Cell (from :func:`extract_stress_grains`); ValueError if it is not the accumulator's."""
    if cell is None:
        if isinstance(space, Cell):
            raise ValueError(
                f"packing lives in the general cell {space!r}; build the "
                "accumulator with box=packing.space"
            )
        if not np.allclose(space, L, rtol=1e-12, atol=0):
            raise ValueError(f"packing box {space} differs from the accumulator's box {L}")
        return pos, space
    if not cell.same_as(space):
        raise ValueError(f"packing cell {space!r} differs from the accumulator's cell {cell!r}")
    return cell.reduced(pos), np.ones(cell.dim)
