"""The running-mean accumulator base and the recorded-warnings log."""

import warnings

import numpy as np
import pytest

from vctg_sim.observables.accumulate import RunningMean
from vctg_theory.stats import mean_sem
from vctg_theory.warnlog import WarningLog


class _Stack(RunningMean):
    def compute(self, x, reset=False):
        if reset:
            self.reset()
        self._add(x=x, s=np.array(np.sum(x)))
        return self

    @property
    def x(self):
        return self._mean("x"), self._sem("x")


@pytest.mark.parametrize("complex_", [False, True])
def test_running_mean_equals_batch_mean_and_sem(complex_):
    rng = np.random.default_rng(0)
    data = rng.normal(size=(7, 5, 3)) + (1j * rng.normal(size=(7, 5, 3)) if complex_ else 0)
    acc = _Stack()
    for d in data:
        assert acc.compute(d) is acc
    m, s = mean_sem(data)
    assert acc.n_packings == 7
    assert np.allclose(acc.x[0], m, rtol=1e-13, atol=1e-15)
    assert np.allclose(acc.x[1], s, rtol=1e-12, atol=1e-15)
    # reset=True starts again from this packing
    acc.compute(data[0], reset=True)
    assert acc.n_packings == 1 and np.array_equal(acc.x[0], data[0])
    assert np.all(np.isnan(acc.x[1].real)) and (not complex_ or np.all(np.isnan(acc.x[1].imag)))


def test_running_mean_requires_packings():
    acc = _Stack()
    with pytest.raises(ValueError, match="compute"):
        _ = acc.x
    acc.compute(np.ones(2))
    with pytest.raises(ValueError, match="at least 3 packings, have 1"):
        acc._require(3)


def test_warning_log_records_counts_and_merges():
    with WarningLog() as log:
        for _ in range(3):
            warnings.warn("digits lost", RuntimeWarning)
        warnings.warn("once")
        np.log(np.zeros(1))  # numpy's own RuntimeWarning
    assert log.lines[0] == "RuntimeWarning: digits lost (x3)"
    assert log.lines[1] == "UserWarning: once"
    assert any(line.startswith("RuntimeWarning: divide by zero") for line in log.lines)
    # nothing escaped to the outer handlers, and the outer filters are restored
    with warnings.catch_warnings(record=True) as outer:
        warnings.simplefilter("always")
        with log:
            warnings.warn("once")
        warnings.warn("after")
    assert [str(w.message) for w in outer] == ["after"]
    assert log.counts["UserWarning: once"] == 2
    # lines round-trip through update (as records from worker processes do)
    merged = WarningLog()
    merged.update(log.lines)
    merged.update(log)
    assert merged.counts == {k: 2 * v for k, v in log.counts.items()}
