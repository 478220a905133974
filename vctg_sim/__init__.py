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
* :mod:`vctg_sim.cli` -- the ``vctg`` command (entry point :mod:`vctg_sim.launch`).
"""

import importlib

__all__ = ["Cell", "Packing", "jam", "relax"]

#: where each public name lives; imported on first use (PEP 562), so that ``import
#: vctg_sim.cli`` -- which imports this package first -- loads no numerical stack
_LAZY = {
    "Cell": "vctg_sim.packing",
    "Packing": "vctg_sim.packing",
    "jam": "vctg_sim.packing",
    "relax": "vctg_sim.packing",
}
_SUBPACKAGES = ("storage", "packing", "observables", "mechanics", "ensemble", "scene", "cli")


def __getattr__(name):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later lookups skip this function
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f"vctg_sim.{name}")
    raise AttributeError(f"module 'vctg_sim' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__) | set(_SUBPACKAGES))
