"""vctg_sim: jammed packings of soft frictionless bidisperse discs and spheres, and what is
measured on them.

Subpackages, from the bottom up:

* :mod:`vctg_sim.storage` -- atomic ``.npz`` files and the output-directory lock;
* :mod:`vctg_sim.packing` -- cell, pair law, neighbour lists, minimisers,
  :class:`~vctg_sim.packing.jammed.Packing`, :func:`~vctg_sim.packing.jammed.jam`;
* :mod:`vctg_sim.observables` -- grain stresses, stress correlations, point-force response;
* :mod:`vctg_sim.mechanics` -- contact Hessian, elastic tensors, quasi-static shear, fabric;
* :mod:`vctg_sim.ensemble` -- ensembles of packings on any executor, the worker pool;
* :mod:`vctg_sim.scene` -- the scene file and its pipeline (measure, fit, report, figures);
* :mod:`vctg_sim.cli` -- the ``vctg`` command.
"""

from vctg_sim.packing import Cell, Packing, jam, relax

__all__ = ["Cell", "Packing", "jam", "relax"]
