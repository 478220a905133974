"""Running means over packings: the one accumulator base of the simulator's measurements.

:class:`RunningMean` keeps Welford's running mean and sum of squared deviations of named
arrays, one sample per packing, and gives the standard error of the mean over packings.
The measurement classes (:class:`vctg_sim.observables.stress_correlation.StressCorrelation`,
:class:`vctg_sim.observables.stress_correlation.RealSpaceCorrelation`,
:class:`vctg_sim.observables.point_force_response.PointForceResponse`) build on it, freud style:
parameters in
the constructor, ``compute(data, reset=False)`` adds one packing and returns ``self``
(``reset=True`` forgets the earlier ones first), results as properties.

Complex arrays: real and imaginary parts are accumulated separately, so the "standard
error" of a complex mean is ``s.e.(Re) + 1j s.e.(Im)`` (as ``vctg_theory.stats.mean_sem``).
"""

from __future__ import annotations

from typing import Self

import numpy as np

__all__ = ["RunningMean"]


class RunningMean:
    """Welford running mean / variance of named arrays over packings (base class).

    Subclasses call ``_add`` once per packing with the arrays of that packing (any
    shapes, the same per name every time), read ``_mean`` / ``_sem``, and guard
    their result properties with ``_require``.  A subclass that keeps more state
    overrides :meth:`reset` and calls ``super().reset()``.
    """

    def __init__(self):
        self.reset()

    def reset(self) -> Self:
        """Forget all accumulated packings; returns self."""
        self._n = 0
        self._means: dict = {}
        self._m2: dict = {}
        return self

    @property
    def n_packings(self) -> int:
        """Number of packings accumulated since the last reset."""
        return self._n

    def _require(self, k: int = 1) -> None:
        """ValueError unless at least ``k`` packings have been accumulated."""
        if self._n < k:
            if self._n == 0:
                raise ValueError("no packings accumulated yet; call compute() first")
            raise ValueError(f"need at least {k} packings, have {self._n}")

    def _add(self, **arrays) -> None:
        """One packing's sample of every named array (float or complex)."""
        self._n += 1
        for k, x in arrays.items():
            x = np.asarray(x)
            if self._n == 1:
                self._means[k] = x.astype(np.result_type(x, float)).copy()
                self._m2[k] = np.zeros_like(self._means[k])
            else:
                d = x - self._means[k]
                self._means[k] = self._means[k] + d / self._n
                d2 = x - self._means[k]
                self._m2[k] = self._m2[k] + (
                    d.real * d2.real + 1j * d.imag * d2.imag if np.iscomplexobj(d) else d * d2
                )

    def _mean(self, key: str) -> np.ndarray:
        """Mean over packings of array ``key`` (same shape as one sample)."""
        self._require()
        return self._means[key]

    def _sem(self, key: str) -> np.ndarray:
        """Standard error of the mean of ``key`` over packings (``ddof = 1``); NaN for one
        packing (never 0)."""
        self._require()
        m2 = self._m2[key]
        if self._n < 2:
            return np.full_like(m2, np.nan + (1j * np.nan if np.iscomplexobj(m2) else 0))
        f = 1.0 / (self._n * (self._n - 1))
        if np.iscomplexobj(m2):
            return np.sqrt(m2.real * f) + 1j * np.sqrt(m2.imag * f)
        return np.sqrt(m2 * f)
