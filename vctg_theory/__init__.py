"""vctg_theory: symbolic derivations and generated numpy kernels for the vector charge
theory of granular mechanics (VCTG).  Never imports ``vctg_sim``; the inference layer
:mod:`vctg_theory.fit` is a subpackage that nothing here imports (``import vctg_theory`` loads
no lmfit).

Public API::

    m = moduli("isotropic", 3)          # symmetry class of Lambda^{-1}
    C = correlator(m)                   # C(q, **values) -> (..., n, n)
    G = green(m)                        # G(q, **values) -> complex (..., n, d)
    pressure_correlation(m)             # sympy expression (K_2D, K_3D for isotropic)
"""

from .kernels import correlator, green, pressure_correlation
from .moduli import NESTED_CLASSES, ModulusClass, class_names, from_matrix, moduli

__all__ = [
    "ModulusClass",
    "class_names",
    "from_matrix",
    "moduli",
    "NESTED_CLASSES",
    "correlator",
    "green",
    "pressure_correlation",
]
