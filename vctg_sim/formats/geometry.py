"""What the writers share: a packing in the frame other codes require (first cell vector
along x, second in the xy plane -- LAMMPS's restricted triclinic and HOOMD's box), its
per-grain Voigt stresses in that frame, 3D embeddings of 2D packings and size classes.

Shapes: ``n`` grains, ``d`` = 2 or 3; cell matrices have the cell vectors as columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vctg_sim.formats.arrays import cell_matrix
from vctg_sim.packing import Packing
from vctg_theory.voigt import stress_to_voigt, voigt_labels

__all__ = [
    "ExportFrame",
    "export_frame",
    "upper_triangular",
    "size_classes",
    "embed_3d",
    "MAX_SIZE_CLASSES",
]

#: at most this many distinct radii get a type (species) each; more (polydisperse) all
#: get one type and the radius column carries the sizes
MAX_SIZE_CLASSES = 16


def upper_triangular(h: np.ndarray):
    """``(Q [d, d], R [d, d])`` with ``h = Q R``, ``Q`` a proper rotation and ``R`` upper
    triangular with a positive diagonal.  A cell already of that form gives ``Q = I``
    and ``R = h`` exactly (no rounding)."""
    h = np.asarray(h, dtype=np.float64)
    d = h.shape[0]
    if np.all(np.tril(h, -1) == 0.0) and np.all(np.diag(h) > 0):
        return np.eye(d), h.copy()
    Q, R = np.linalg.qr(h)
    s = np.sign(np.diag(R))
    return Q * s[None, :], R * s[:, None]


@dataclass
class ExportFrame:
    """A packing rotated into the writers' frame.

    ``dim``; ``h [d, d]`` upper triangular (box units of the packing); ``positions [n, d]``
    (rotated, reduced coordinates in ``[0, 1)``, lengths as in the packing); ``radii [n]``;
    ``voigt [n, n_v]`` grain force moments in the same frame (Voigt order 2D
    ``xx, yy, xy``, 3D ``xx, yy, zz, xy, xz, yz``; units eps); ``voigt_labels``;
    ``rattler [n]`` bool; ``rotation [d, d]`` (lab vector ``v`` -> ``rotation.T @ v``;
    the identity for cells already upper triangular)."""

    dim: int
    h: np.ndarray
    positions: np.ndarray
    radii: np.ndarray
    voigt: np.ndarray
    voigt_labels: tuple
    rattler: np.ndarray
    rotation: np.ndarray

    @property
    def rotated(self) -> bool:
        return not np.array_equal(self.rotation, np.eye(self.dim))


def export_frame(packing: Packing) -> ExportFrame:
    """:class:`ExportFrame` of ``packing``.  General cells are rotated rigidly (positions,
    cell and stresses alike), which changes no invariant and no correlation except by
    the same rotation."""
    if not isinstance(packing, Packing):
        raise ValueError(f"expected a Packing, got {type(packing).__name__}")
    Q, R = upper_triangular(cell_matrix(packing))
    x, sig = packing.positions, packing.grain_stress
    if not np.array_equal(Q, np.eye(packing.dim)):
        x = x @ Q
        sig = np.einsum("ai,gab,bj->gij", Q, sig, Q)
    return ExportFrame(
        dim=packing.dim,
        h=R,
        positions=np.ascontiguousarray(x),
        radii=np.asarray(packing.radii, dtype=np.float64),
        voigt=stress_to_voigt(sig),
        voigt_labels=voigt_labels(packing.dim),
        rattler=np.asarray(packing.rattler, dtype=bool),
        rotation=Q,
    )


def size_classes(radii):
    """``(class [n] int from 0, radii of the classes [k])``: grains of equal radius share a
    class, ordered by size; all in class 0 when there are more than
    :data:`MAX_SIZE_CLASSES` radii."""
    values, idx = np.unique(np.asarray(radii), return_inverse=True)
    if values.size > MAX_SIZE_CLASSES:
        return np.zeros(len(radii), dtype=np.int64), values[:0]
    return idx.astype(np.int64), values


def embed_3d(x: np.ndarray) -> np.ndarray:
    """``[n, 3]`` positions: ``x [n, 2]`` with ``z = 0``, or ``x [n, 3]`` unchanged."""
    if x.shape[1] == 3:
        return x
    return np.column_stack([x, np.zeros(x.shape[0])])
