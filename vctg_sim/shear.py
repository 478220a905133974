"""Quasi-static simple shear of a jammed packing in a general periodic cell.

Protocol (issue 10, part 2): starting from a packing (cube or :class:`~vctg_sim.cell.Cell`),
each step applies the affine simple shear ``F = I + d_gamma e_x e_y^T`` to the cell and to
every grain (``h -> F h``, ``x -> F x``; displacement along ``x`` proportional to ``y``),
remaps the cell once its tilt exceeds one half (:meth:`Cell.remapped`, the Lees-Edwards
equivalent cell, so the minimum image stays valid) and re-minimises
(:func:`vctg_sim.packing.relax`).  The protocol is deterministic given the packing (which
carries its own seed): no random step.

Recorded per state (the start, then after every step): the strain ``gamma``, the cell's
Cauchy stress ``sigma = sum_g sigma_g / det h`` (compressive positive, as the grain
stresses, ``[d, d]``), the pressure, the shear stress ``tau = -sigma_xy`` (positive for a
resisting solid sheared by ``gamma > 0``), ``tau / P``, the energy, the contact number,
contacts made and broken relative to the previous state (pairs ``(i, j)`` among
non-rattlers), convergence, and whether the cell was remapped.  A step whose energy drops
(``U_k < U_{k-1}``) despite the work done on it is a plastic event.

Units: box units and ``eps``; stresses ``eps / L^d``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .cell import Cell
from .packing import Packing, relax
from .response import contact_set
from .vecops import two_sum_add

__all__ = ["ShearCurve", "simple_shear", "shear_step", "cell_stress"]


def cell_stress(packing: Packing) -> np.ndarray:
    """Cauchy stress of the cell ``sum_g sigma_g / V`` ``[d, d]`` (compressive positive,
    ``eps / L^d``; ``V = det h`` or ``box^d``)."""
    volume = packing.space.volume if packing.cell is not None else packing.box ** packing.dim
    return packing.grain_stress.sum(axis=0) / volume


@dataclass
class ShearCurve:
    """Quasi-static stress-strain curve, one entry per state (index 0: the start).

    ``gamma [k]``; ``stress [k, d, d]``; ``pressure [k]``; ``shear_stress [k]``
    (``-sigma_xy``); ``stress_ratio [k]`` (``tau / P``); ``energy [k]``; ``n_contacts [k]``;
    ``contacts_made [k]``, ``contacts_broken [k]`` (0 at the start); ``converged [k]`` bool;
    ``remapped [k]`` bool; ``residual [k]``; ``packings`` (every state's Packing if
    ``keep_packings``, else only the last).
    """
    gamma: np.ndarray
    stress: np.ndarray
    pressure: np.ndarray
    shear_stress: np.ndarray
    stress_ratio: np.ndarray
    energy: np.ndarray
    n_contacts: np.ndarray
    contacts_made: np.ndarray
    contacts_broken: np.ndarray
    converged: np.ndarray
    remapped: np.ndarray
    residual: np.ndarray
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


def shear_step(packing: Packing, d_gamma: float, method: str = "fire",
               ftol: float | None = None, max_iter: int | None = None, remap: bool = True):
    """One quasi-static step: affine simple shear ``d_gamma`` (x by y) of the cell and the
    grains, a remap if the tilt exceeds 1/2 (``remap=False`` keeps the sheared cell, valid
    while the cutoffs stay below its minimum-image bound), re-minimisation.

    Returns ``(Packing, remapped: bool)``; the Packing has an explicit ``cell``.
    ``d_gamma = 0`` re-minimises the packing in place (no deformation).
    """
    p = _as_cell_packing(packing)
    d = p.dim
    F = np.eye(d)
    F[0, 1] = float(d_gamma)
    cell = p.space.deformed(F)
    x = np.array(p.positions, dtype=np.float64)
    lo = (np.zeros_like(x) if p.positions_lo is None
          else np.array(p.positions_lo, dtype=np.float64))
    step = np.zeros_like(x)
    step[:, 0] = float(d_gamma) * (x[:, 1] + lo[:, 1])      # F x - x, compensated
    two_sum_add(x, lo, step)
    reduced, M = cell.remapped()
    remapped = remap and not np.array_equal(M, np.eye(d, dtype=np.int64))
    if remapped:
        cell = reduced
    x, lo = cell.wrap_compensated(x, lo)
    start = dataclasses.replace(p, positions=x, positions_lo=lo, cell=np.array(cell.h),
                                external_force=None)
    return relax(start, method=method, ftol=ftol, max_iter=max_iter), remapped


def simple_shear(packing: Packing, gamma_max: float, d_gamma: float, method: str = "fire",
                 ftol: float | None = None, max_iter: int | None = None,
                 keep_packings: bool = False) -> ShearCurve:
    """Shear ``packing`` quasi-statically to ``gamma_max`` in steps ``d_gamma``.

    ``gamma_max`` and ``d_gamma`` finite with the same sign (``gamma_max = 0``: the start
    only), ``round(gamma_max / d_gamma)`` steps (the last strain is exactly
    ``k d_gamma``).  ``method``/``ftol``/``max_iter`` go to :func:`vctg_sim.packing.relax`
    (``ftol`` None: the packing's own).  Returns a :class:`ShearCurve`; an unconverged
    step is recorded (``converged`` False), not raised.
    """
    if not isinstance(packing, Packing):
        raise ValueError(f"packing must be a Packing, got {type(packing).__name__}")
    for name, v in (("gamma_max", gamma_max), ("d_gamma", d_gamma)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    if d_gamma == 0:
        raise ValueError("d_gamma must be nonzero")
    if gamma_max != 0 and np.sign(gamma_max) != np.sign(d_gamma):
        raise ValueError(f"gamma_max ({gamma_max!r}) and d_gamma ({d_gamma!r}) must have the same sign")
    n_steps = int(round(gamma_max / d_gamma))
    if gamma_max != 0 and n_steps < 1:
        raise ValueError(f"|d_gamma| = {abs(d_gamma)!r} exceeds |gamma_max| = {abs(gamma_max)!r}")
    p = _as_cell_packing(packing)
    states, remaps = [p], [False]
    for _ in range(n_steps):
        p, remapped = shear_step(p, d_gamma, method=method, ftol=ftol, max_iter=max_iter)
        states.append(p)
        remaps.append(remapped)
    sig = np.array([cell_stress(s) for s in states])
    P = np.array([s.pressure for s in states])
    tau = -sig[:, 0, 1]
    made, broken = [0], [0]
    prev = contact_set(states[0])
    for s in states[1:]:
        cur = contact_set(s)
        made.append(len(cur - prev))
        broken.append(len(prev - cur))
        prev = cur
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = tau / P
    return ShearCurve(
        gamma=np.arange(n_steps + 1) * float(d_gamma), stress=sig, pressure=P,
        shear_stress=tau, stress_ratio=ratio, energy=np.array([s.energy for s in states]),
        n_contacts=np.array([s.contacts.shape[0] for s in states]),
        contacts_made=np.array(made), contacts_broken=np.array(broken),
        converged=np.array([s.converged for s in states]), remapped=np.array(remaps),
        residual=np.array([s.force_residual for s in states]),
        packings=states if keep_packings else [states[-1]])
