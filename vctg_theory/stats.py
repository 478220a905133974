"""Ensemble statistics: mean and standard error over packings -- the one home of that rule.

numpy only (no scipy.stats): the prediction layer and the simulator both use it."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["mean_sem", "mean_sem_scalar"]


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
