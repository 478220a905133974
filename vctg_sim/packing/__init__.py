"""The packing engine: a periodic cell, the soft-sphere pair law, neighbour lists,
minimisers (FIRE, CG, L-BFGS, Newton polish, batched FIRE), the jammed
:class:`~vctg_sim.packing.jammed.Packing` and near-crystalline packings
(:mod:`vctg_sim.packing.crystal`).

Lengths in units of the box side (``L = 1`` for native packings), energies in units of the
contact energy ``epsilon = 1``; positions ``[n, dim]``, radii ``[n]``.
"""

from vctg_sim.packing.batched_fire import fire_many
from vctg_sim.packing.cell import Cell, as_cell, aspect_cell, simple_shear_cell
from vctg_sim.packing.crystal import (
    LATTICES,
    CrystalStart,
    Lattice,
    check_crystal_args,
    crystal_sites,
    crystal_start,
    jam_crystal,
    random_rotation,
    rotation_matrix,
)
from vctg_sim.packing.jammed import (
    DIAMETER_RATIO,
    MAX_OVERLAP,
    PHI_J,
    ImplausibleInputWarning,
    Packing,
    bidisperse_radii,
    check_jam_args,
    check_jammable,
    grain_stress,
    grain_volume,
    is_rigid,
    jam,
    jam_many,
    jamming_note,
    relax,
    remove_rattlers,
)
from vctg_sim.packing.minimizers import METHODS, MinimizeResult, force_residual, minimize
from vctg_sim.packing.neighbors import NeighborList
from vctg_sim.packing.pair_potential import SoftSpheres

__all__ = [
    "Packing",
    "jam",
    "jam_many",
    "relax",
    "check_jam_args",
    "check_jammable",
    "bidisperse_radii",
    "remove_rattlers",
    "grain_stress",
    "grain_volume",
    "is_rigid",
    "jamming_note",
    "ImplausibleInputWarning",
    "PHI_J",
    "DIAMETER_RATIO",
    "MAX_OVERLAP",
    "Cell",
    "as_cell",
    "simple_shear_cell",
    "aspect_cell",
    "SoftSpheres",
    "NeighborList",
    "minimize",
    "MinimizeResult",
    "force_residual",
    "METHODS",
    "fire_many",
    "LATTICES",
    "Lattice",
    "CrystalStart",
    "crystal_start",
    "jam_crystal",
    "crystal_sites",
    "check_crystal_args",
    "rotation_matrix",
    "random_rotation",
]
