"""Quasi-static deformation of a jammed packing in a general periodic cell: simple shear
and uniaxial compression.

Protocol: starting from a packing (cube or :class:`~vctg_sim.packing.cell.Cell`),
each step applies an affine deformation ``F`` to the cell and to every grain (``h -> F h``,
``x -> F x``), remaps the cell once it is skewed past the reduced form
(:meth:`~vctg_sim.packing.cell.Cell.remapped`: for simple shear the Lees-Edwards equivalent tilt in
``[-1/2, 1/2]``, so the minimum image stays valid) and re-minimises
(:func:`vctg_sim.packing.jammed.relax`).  :func:`simple_shear`: ``F = I + d_gamma e_x e_y^T``
(displacement along x proportional to y); :func:`uniaxial_compression`: ``F = I -
d_strain e_a e_a^T``.  Deterministic given the packing (which carries its own seed): no
random step.

Recorded per state (:class:`StrainCurve`; the start, then after every step): the strain,
the cell's Cauchy stress ``sigma = sum_g sigma_g / det h`` (compressive positive, as the
grain stresses, ``[d, d]``), the pressure, the shear stress ``tau = -sigma_xy`` (positive
for a resisting solid sheared by ``gamma > 0``), ``tau / P``, ``|dev sigma| / P``, the
contact fabric, the energy, the contact number, contacts made and broken relative to the
previous state (pairs ``(i, j)`` among non-rattlers), convergence, the cell, and whether it
was remapped.  A step whose energy drops (``U_k < U_{k-1}``) although work is done on
the cell is a plastic event.

Units: box units and ``eps``; stresses ``eps / L^d``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vctg_sim.mechanics.fabric import anisotropy, cell_stress, fabric_tensor
from vctg_sim.observables.point_force_response import contact_set
from vctg_sim.packing.jammed import Packing, relax
from vctg_sim.packing.vecops import two_sum_add
from vctg_theory.array_types import ArrayLike

__all__ = [
    "StrainCurve",
    "simple_shear",
    "uniaxial_compression",
    "shear_step",
    "affine_step",
    "strain_steps",
    "CURVE_ARRAYS",
]

#: the array fields of a :class:`StrainCurve` (what a saved curve file holds)
CURVE_ARRAYS = (
    "strain",
    "stress",
    "pressure",
    "shear_stress",
    "stress_ratio",
    "deviatoric_ratio",
    "fabric",
    "energy",
    "n_contacts",
    "contacts_made",
    "contacts_broken",
    "converged",
    "remapped",
    "residual",
    "cells",
)


@dataclass
class StrainCurve:
    """Quasi-static stress-strain curve, one entry per state (index 0: the start).

    ``strain [k]`` (simple shear: ``gamma``; uniaxial: ``1 - L/L0`` along the axis);
    ``stress [k, d, d]``; ``pressure [k]``; ``shear_stress [k]`` (``-sigma_xy``);
    ``stress_ratio [k]`` (``tau / P``); ``deviatoric_ratio [k]`` (``|dev sigma| / P``);
    ``fabric [k, d, d]`` (NaN without contacts); ``energy [k]``; ``n_contacts [k]``; ``contacts_made
    [k]``,
    ``contacts_broken [k]`` (0 at the start); ``converged [k]`` bool; ``remapped [k]`` bool;
    ``residual [k]``; ``cells [k, d, d]``; ``packings`` (every state's Packing if
    ``keep_packings``, else only the last).
    """

    strain: np.ndarray
    stress: np.ndarray
    pressure: np.ndarray
    shear_stress: np.ndarray
    stress_ratio: np.ndarray
    deviatoric_ratio: np.ndarray
    fabric: np.ndarray
    energy: np.ndarray
    n_contacts: np.ndarray
    contacts_made: np.ndarray
    contacts_broken: np.ndarray
    converged: np.ndarray
    remapped: np.ndarray
    residual: np.ndarray
    cells: np.ndarray
    packings: list = field(default_factory=list)

    @property
    def plastic_events(self) -> np.ndarray:
        """Indices ``k >= 1`` of the steps whose energy dropped (``U_k < U_{k-1}``)."""
        return np.flatnonzero(np.diff(self.energy) < 0) + 1


def _as_cell_packing(packing: Packing) -> Packing:
    """The packing with an explicit cell (the cube of side ``box`` if it had none)."""
    if packing.cell is not None:
        return packing
    return dataclasses.replace(packing, cell=np.eye(packing.dim) * float(packing.box))


def affine_step(
    packing: Packing,
    F: ArrayLike,
    method: str = "fire",
    ftol: float | None = None,
    max_iter: int | None = None,
    remap: bool = True,
) -> tuple[Packing, bool]:
    """One quasi-static step: the affine deformation ``F [d, d]`` of the cell and the
    grains, a remap to the reduced cell if it changes the cell (``remap=False`` keeps the
    deformed cell, valid while the cutoffs stay below its minimum-image bound), then
    re-minimisation.  Returns ``(Packing with an explicit cell, remapped: bool)``;
    ``F = I`` re-minimises the packing in place.
    """
    p = _as_cell_packing(packing)
    d = p.dim
    F = np.asarray(F, dtype=np.float64)
    cell = p.space.deformed(F)
    x = np.array(p.positions, dtype=np.float64)
    lo = np.zeros_like(x) if p.positions_lo is None else np.array(p.positions_lo, dtype=np.float64)
    two_sum_add(x, lo, (x + lo) @ (F - np.eye(d)).T)  # F x - x, compensated
    reduced, M = cell.remapped()
    remapped = remap and not np.array_equal(M, np.eye(d, dtype=np.int64))
    if remapped:
        cell = reduced
    x, lo = cell.wrap_compensated(x, lo)
    start = dataclasses.replace(
        p, positions=x, positions_lo=lo, cell=np.array(cell.h), external_force=None
    )
    return relax(start, method=method, ftol=ftol, max_iter=max_iter), remapped


def _simple_shear_F(dim: int, d_gamma: float) -> np.ndarray:
    F = np.eye(dim)
    F[0, 1] = float(d_gamma)
    return F


def shear_step(
    packing: Packing,
    d_gamma: float,
    method: str = "fire",
    ftol: float | None = None,
    max_iter: int | None = None,
    remap: bool = True,
):
    """:func:`affine_step` with the simple shear ``F = I + d_gamma e_x e_y^T``; once the
    tilt exceeds 1/2 the cell is remapped (Lees-Edwards)."""
    return affine_step(
        packing, _simple_shear_F(packing.dim, d_gamma), method, ftol, max_iter, remap
    )


def strain_steps(total: float, step: float, names: Sequence[str] = ("gamma_max", "d_gamma")) -> int:
    """Number of steps ``round(total / step)`` of a strain path, after checking both are
    finite numbers of the same sign, ``step != 0`` and ``|step| <= |total|`` (unless
    ``total = 0``: no step); ValueError naming ``names`` otherwise."""
    for name, v in zip(names, (total, step)):
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float, np.integer, np.floating))
            or not math.isfinite(v)
        ):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    if step == 0:
        raise ValueError(f"{names[1]} must be nonzero")
    if total != 0 and np.sign(total) != np.sign(step):
        raise ValueError(
            f"{names[0]} ({total!r}) and {names[1]} ({step!r}) must have the same sign"
        )
    n_steps = int(round(total / step))
    if total != 0 and n_steps < 1:
        raise ValueError(f"|{names[1]}| = {abs(step)!r} exceeds |{names[0]}| = {abs(total)!r}")
    return n_steps


def _check_packing(packing):
    if not isinstance(packing, Packing):
        raise ValueError(f"packing must be a Packing, got {type(packing).__name__}")


def _follow(packing, F, n_steps, strain, method, ftol, max_iter, keep_packings) -> StrainCurve:
    p = _as_cell_packing(packing)
    states, remaps = [p], [False]
    for _ in range(n_steps):
        p, remapped = affine_step(p, F, method=method, ftol=ftol, max_iter=max_iter)
        states.append(p)
        remaps.append(remapped)
    sig = np.array([cell_stress(s) for s in states])
    P = np.array([s.pressure for s in states])
    made, broken = [0], [0]
    prev = contact_set(states[0])
    for s in states[1:]:
        cur = contact_set(s)
        made.append(len(cur - prev))
        broken.append(len(prev - cur))
        prev = cur
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio, dev = -sig[:, 0, 1] / P, anisotropy(sig)
    return StrainCurve(
        strain=np.asarray(strain, dtype=np.float64),
        stress=sig,
        pressure=P,
        shear_stress=-sig[:, 0, 1],
        stress_ratio=ratio,
        deviatoric_ratio=dev,
        fabric=np.array(
            [
                fabric_tensor(s) if s.contacts.shape[0] else np.full((s.dim, s.dim), np.nan)
                for s in states
            ]
        ),
        energy=np.array([s.energy for s in states]),
        n_contacts=np.array([s.contacts.shape[0] for s in states]),
        contacts_made=np.array(made),
        contacts_broken=np.array(broken),
        converged=np.array([s.converged for s in states]),
        remapped=np.array(remaps),
        residual=np.array([s.force_residual for s in states]),
        cells=np.array([s.cell for s in states]),
        packings=states if keep_packings else [states[-1]],
    )


def simple_shear(
    packing: Packing,
    gamma_max: float,
    d_gamma: float,
    method: str = "fire",
    ftol: float | None = None,
    max_iter: int | None = None,
    keep_packings: bool = False,
) -> StrainCurve:
    """Shear ``packing`` quasi-statically (x by y) to ``gamma_max`` in steps ``d_gamma``.

    ``gamma_max`` and ``d_gamma`` finite with the same sign (``gamma_max = 0``: the start
    only), ``round(gamma_max / d_gamma)`` steps (strain ``k d_gamma``).
    ``method``/``ftol``/``max_iter`` go to :func:`vctg_sim.packing.jammed.relax` (``ftol`` None: the
    packing's own).  An unconverged step is recorded (``converged`` False), not raised.
    """
    _check_packing(packing)
    n = strain_steps(gamma_max, d_gamma, ("gamma_max", "d_gamma"))
    return _follow(
        packing,
        _simple_shear_F(packing.dim, d_gamma),
        n,
        np.arange(n + 1) * float(d_gamma),
        method,
        ftol,
        max_iter,
        keep_packings,
    )


def uniaxial_compression(
    packing: Packing,
    strain_max: float,
    d_strain: float,
    axis: int = 1,
    method: str = "fire",
    ftol: float | None = None,
    max_iter: int | None = None,
    keep_packings: bool = False,
) -> StrainCurve:
    """Compress ``packing`` quasi-statically along ``axis`` (lateral sides fixed): each step
    ``F = I - d_strain e_a e_a^T``; ``round(strain_max / d_strain)`` steps, recorded strain
    ``1 - (1 - d_strain)^k`` (``L/L0 = 1 - strain``); negative values stretch.  Arguments
    as :func:`simple_shear`.
    """
    _check_packing(packing)
    n = strain_steps(strain_max, d_strain, ("strain_max", "d_strain"))
    if not (isinstance(axis, (int, np.integer)) and 0 <= axis < packing.dim):
        raise ValueError(f"axis must be an integer in [0, {packing.dim}), got {axis!r}")
    if not d_strain < 1:
        raise ValueError(f"d_strain must be < 1 (a step may not invert the cell), got {d_strain!r}")
    F = np.eye(packing.dim)
    F[axis, axis] = 1.0 - float(d_strain)
    strain = 1.0 - (1.0 - float(d_strain)) ** np.arange(n + 1)
    return _follow(packing, F, n, strain, method, ftol, max_iter, keep_packings)
