"""Names for the array types the public API takes and returns.

``FloatArray`` and its siblings are :class:`numpy.ndarray` of one dtype, with any shape (each
docstring states the shape and the units); ``ArrayLike`` (numpy's) is where a list, a tuple
or a scalar is converted with ``numpy.asarray`` first.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ArrayLike", "BoolArray", "ComplexArray", "FloatArray", "IntArray"]

#: an array of float64 (positions, forces, stresses, moduli, wavevectors, ...)
FloatArray: TypeAlias = NDArray[np.float64]
#: an array of complex128 (Fourier amplitudes, Green's functions)
ComplexArray: TypeAlias = NDArray[np.complex128]
#: an array of integers (indices, counts, contact pairs, lattice vectors)
IntArray: TypeAlias = NDArray[np.int_]
#: an array of booleans (masks)
BoolArray: TypeAlias = NDArray[np.bool_]
