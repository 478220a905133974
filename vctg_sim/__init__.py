"""vctg_sim: jammed packings of soft frictionless bidisperse discs and spheres, and what is
measured on them.

Subpackages, from the bottom up:

* :mod:`vctg_sim.storage` -- atomic ``.npz`` files and the output-directory lock;
* :mod:`vctg_sim.packing` -- cell, pair law, neighbour lists, minimisers, :class:`Packing`,
  :func:`jam`;
* :mod:`vctg_sim.observables` -- grain stresses, stress correlations, point-force response;
* :mod:`vctg_sim.mechanics` -- contact Hessian, elastic tensors, quasi-static shear, fabric;
* :mod:`vctg_sim.ensemble` -- ensembles of packings on any executor, the worker pool;
* :mod:`vctg_sim.scene` -- the scene file and its pipeline (measure, fit, report, figures);
* :mod:`vctg_sim.cli` -- the ``vctg`` command (entry point :mod:`vctg_sim.launch`).
"""

import importlib

__all__ = ["Cell", "Packing", "jam", "relax"]


def __getattr__(name):
    # The face loads vctg_sim.packing (numpy, scipy: slow to import) on first use, so
    # that the ``vctg`` entry point (vctg_sim.launch) holds its signals before that.
    if name in __all__:
        return getattr(importlib.import_module("vctg_sim.packing"), name)
    raise AttributeError(f"module 'vctg_sim' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
