"""Ensemble statistics: mean and standard error over packings, the jackknife over packings,
binomial rates with their Wilson intervals -- the one home of these rules.

numpy only (no scipy.stats): the prediction layer and the simulator both use it."""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "mean_sem",
    "mean_sem_scalar",
    "jackknife_se",
    "leave_one_out",
    "wilson_interval",
    "binomial_rate",
    "disjoint_chunks",
]


def mean_sem(stack, axis: int = 0):
    """Mean and standard error of the mean along ``axis`` (``ddof = 1``).

    ``stack`` [P, ...] real or complex; the error of a complex array is
    ``s.e.(Re) + i s.e.(Im)``.  With a single sample the error is NaN (never 0)."""
    a = np.asarray(stack)
    n = a.shape[axis]
    m = a.mean(axis=axis)
    if n < 2:
        return m, np.full(m.shape, np.nan) if np.ndim(m) else np.nan
    if np.iscomplexobj(a):
        s = (a.real.std(axis=axis, ddof=1) + 1j * a.imag.std(axis=axis, ddof=1)) / math.sqrt(n)
    else:
        s = a.std(axis=axis, ddof=1) / math.sqrt(n)
    return m, s


def mean_sem_scalar(values):
    """Mean and s.e. of a 1-d sample as Python floats; the s.e. is ``None`` for one value."""
    v = np.asarray(values, float).ravel()
    if v.size == 0:
        raise ValueError("values: need at least one sample, got an empty array")
    return float(v.mean()), (float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else None)


def jackknife_se(loo) -> float:
    """Jackknife standard error from the ``P`` leave-one-out estimates ``loo [P]``:
    ``sqrt((P - 1) / P * sum((loo - mean(loo))^2))`` (for the mean of a sample it is the
    s.e. of the mean, ``std(ddof=1) / sqrt(P)``).  NaN for fewer than two estimates."""
    x = np.asarray(loo, float).ravel()
    if x.size < 2:
        return float("nan")
    return float(np.sqrt((x.size - 1) / x.size * np.sum((x - x.mean()) ** 2)))


def leave_one_out(stat, samples) -> np.ndarray:
    """``stat`` of ``samples [P, ...]`` with each sample left out in turn: ``[P, ...]``
    (``stat`` maps a ``[P - 1, ...]`` stack to a scalar or an array)."""
    a = np.asarray(samples)
    return np.array([stat(np.delete(a, j, axis=0)) for j in range(a.shape[0])], float)


def wilson_interval(k: int, m: int, z: float = 1.0) -> list:
    """Wilson score interval ``[lo, hi]`` of a binomial rate ``k / m`` (``z = 1``: 68 %;
    ``z = 1.96``: 95 %): ``(r + z^2/2m +- z sqrt(r (1 - r) / m + z^2 / 4m^2)) / (1 + z^2/m)``
    with ``r = k / m``.  ``[nan, nan]`` for ``m = 0``."""
    if m == 0:
        return [float("nan"), float("nan")]
    if not 0 <= k <= m:
        raise ValueError(f"need 0 <= k <= m, got k = {k}, m = {m}")
    r = k / m
    den = 1 + z * z / m
    c = (r + z * z / (2 * m)) / den
    h = z * math.sqrt(r * (1 - r) / m + z * z / (4 * m * m)) / den
    return [c - h, c + h]


def binomial_rate(k: int, m: int, z: float = 1.0) -> dict:
    """``{"rate", "binomial_err", "wilson68"}`` of ``k`` events in ``m`` trials: the rate,
    its binomial error ``sqrt(r (1 - r) / m)`` and :func:`wilson_interval` at ``z`` (NaN
    for ``m = 0``)."""
    r = k / m if m else float("nan")
    return {
        "rate": r,
        "binomial_err": math.sqrt(r * (1 - r) / m) if m else float("nan"),
        "wilson68": wilson_interval(k, m, z),
    }


def disjoint_chunks(n: int, size: int) -> list:
    """Consecutive disjoint index lists ``[[0..size-1], [size..2 size-1], ...]`` covering
    ``range(n)`` (a remainder shorter than ``size`` is left out)."""
    if size < 1:
        raise ValueError(f"size must be >= 1, got {size}")
    return [list(range(i, i + size)) for i in range(0, n - size + 1, size)]
