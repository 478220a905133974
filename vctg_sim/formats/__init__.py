"""Packings made elsewhere, in and out: readers that bring packings from LAMMPS,
HOOMD-blue, jax-md, ASE workflows and experiments into the toolkit's
:class:`~vctg_sim.packing.Packing`, with validation, and writers that open in OVITO/VMD.

Every reader returns a list of Packing (one per frame) built by
:func:`~vctg_sim.formats.arrays.packing_from_arrays`: contacts, forces, grain force
moments and rattlers under the toolkit's one-sided harmonic potential (``eps = 1``) at
the positions as given, the force-balance residual reported (``relax=True``
re-minimises).  Measured contact forces (no potential) give a
:class:`~vctg_sim.formats.contact_network.ForceNetwork`, a Packing the correlation
measurements accept.

=====================  ====================================================
reader                 file
=====================  ====================================================
``read_npz``           ``.npz`` arrays (also jax-md's names), Packing.save files
``read_csv``           CSV / whitespace table with a header
``read_lammps_dump``   LAMMPS ``dump custom`` / ``dump atom`` text
``read_lammps_data``   LAMMPS data file (``atom_style sphere``, ...)
``read_gsd``           HOOMD-blue GSD (needs ``gsd``: ``pip install "vctg[io]"``)
``read_extxyz``        extended XYZ through ASE (needs ``ase``)
=====================  ====================================================

Writers: :func:`write_lammps_dump`, :func:`write_lammps_data`, :func:`write_gsd`,
:func:`write_extxyz` (per-grain stresses as extra columns / log chunks).  The GSD and
extended XYZ modules load their optional package only when first used.
"""

from __future__ import annotations

import importlib

from vctg_sim.formats.arrays import (
    cell_matrix,
    grain_radii,
    packing_from_arrays,
    packing_from_jax_md,
    read_csv,
    read_npz,
)
from vctg_sim.formats.contact_network import ForceNetwork, force_network
from vctg_sim.formats.lammps import (
    read_lammps_data,
    read_lammps_dump,
    write_lammps_data,
    write_lammps_dump,
)
from vctg_sim.formats.validate import MAX_CONTACT_OVERLAP, MAX_MEAN_OVERLAP, UnbalancedInputWarning

#: names served by the modules of optional packages, imported on first use
_LAZY = {
    "read_gsd": "gsd_files",
    "write_gsd": "gsd_files",
    "read_extxyz": "extxyz",
    "write_extxyz": "extxyz",
}

__all__ = [
    "packing_from_arrays",
    "packing_from_jax_md",
    "grain_radii",
    "cell_matrix",
    "read_npz",
    "read_csv",
    "read_lammps_dump",
    "read_lammps_data",
    "write_lammps_dump",
    "write_lammps_data",
    "read_gsd",
    "write_gsd",
    "read_extxyz",
    "write_extxyz",
    "ForceNetwork",
    "force_network",
    "UnbalancedInputWarning",
    "MAX_MEAN_OVERLAP",
    "MAX_CONTACT_OVERLAP",
]


def __getattr__(name):
    if name in _LAZY:
        module = importlib.import_module(f"vctg_sim.formats.{_LAZY[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'vctg_sim.formats' has no attribute {name!r}")
