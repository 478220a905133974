"""The one-Lambda test (vctg_theory.fit.consistency): correlations and the point-force
response of the same packings, one Lambda or two?  Its statistic, its bootstrap null
distribution and its errors, on synthetic 3D data of known truth."""

import numpy as np
import pytest

import vctg_theory.fit.consistency as C
from vctg_theory import moduli
from vctg_theory.fit import (
    ClassSpec,
    PointForceProtocol,
    one_lambda_test,
    synthetic_correlation_data,
    synthetic_response_data,
)
from vctg_theory.fit.consistency import wild_response
from vctg_theory.fit.spec import iso_from_K_nu

N_MAX = 4
Q_MAX = 2 * np.pi * 2


def _data(nu_corr, nu_resp, seed=0, P=8):
    """Correlations of the isotropic class at nu_corr (8 fields, grid 8) and P per-packing
    responses at nu_resp with Gaussian noise of 3 % of the largest component."""
    lam, mu = iso_from_K_nu(1.0, nu_corr, 3)
    corr = synthetic_correlation_data(
        moduli("isotropic", 3), {"lam": lam, "mu": mu}, 8, 8, q_max=Q_MAX, seed=seed
    )
    lam, mu = iso_from_K_nu(1.0, nu_resp, 3)
    clean = synthetic_response_data(
        moduli("isotropic", 3), {"lam": lam, "mu": mu}, F=1.0, rel_noise=0.0, n_max=N_MAX
    )
    rng = np.random.default_rng(seed + 100)
    per = clean.value[None] + 0.03 * np.abs(clean.value).max() * rng.standard_normal(
        (P,) + clean.value.shape
    )
    return corr, per, clean.protocol


@pytest.mark.slow
def test_one_lambda_test_accepts_one_lambda_and_rejects_two():
    """The same nu for both: the statistic is >= 0 (the joint fit cannot beat the separate
    ones) on 1 df and the bootstrap p-value is not small; nu 0.4 vs 0.1: chi^2 p < 1e-4 and
    every bootstrap replicate under the joint fit lies below the statistic (p = 1 / (1 + B))."""
    corr, per, protocol = _data(0.3, 0.3)
    ok = one_lambda_test(
        corr, per, protocol, "isotropic", q_max=Q_MAX, n_boot=4, seed=1, n_max=N_MAX
    )
    lrt = ok["consistency_lrt"]
    assert lrt["df"] == 1 and lrt["delta_deviance"] > -1e-6
    assert ok["bootstrap"]["p_value"] > 0.2 and len(ok["bootstrap"]["null"]) == 4
    bad = one_lambda_test(
        *_data(0.4, 0.1)[:2], protocol, "isotropic", q_max=Q_MAX, n_boot=4, seed=1, n_max=N_MAX
    )
    assert bad["consistency_lrt"]["p_value"] < 1e-4
    assert bad["bootstrap"]["p_value"] == pytest.approx(1 / 5)
    assert max(bad["bootstrap"]["null"]) < bad["consistency_lrt"]["delta_deviance"]


def test_one_lambda_bootstrap_is_reproducible_and_its_replicates_keep_the_measured_scatter():
    """The same seed gives the same null distribution; a wild replicate's per-packing spread
    is the measured one (|r_k| kept, signs drawn) and its mean is centred on the model."""
    corr, per, protocol = _data(0.3, 0.3, seed=2)
    a = one_lambda_test(
        corr, per, protocol, "isotropic", q_max=Q_MAX, n_boot=2, seed=7, n_max=N_MAX
    )
    b = one_lambda_test(
        corr, per, protocol, "isotropic", q_max=Q_MAX, n_boot=2, seed=7, n_max=N_MAX
    )
    assert a["bootstrap"]["null"] == b["bootstrap"]["null"]
    model = np.zeros(per.shape[1:])
    draws = np.array([wild_response(model, per, np.random.default_rng(s)) for s in range(400)])
    r = per - per.mean(0)
    assert np.allclose(np.abs(draws[0]), np.sqrt(8 / 7) * np.abs(r))
    sem_boot = draws.mean(1).std(0)
    assert np.allclose(np.median(sem_boot / (per.std(0, ddof=1) / np.sqrt(8))), 1.0, atol=0.1)


def test_one_lambda_test_refuses_bad_input():
    corr, per, protocol = _data(0.3, 0.3)
    with pytest.raises(ValueError, match="n_boot"):
        one_lambda_test(corr, per, protocol, n_boot=-1)
    with pytest.raises(ValueError, match="corr must be a CorrelationData"):
        one_lambda_test(per, per, protocol)
    with pytest.raises(ValueError, match="per_packing"):
        one_lambda_test(corr, per[:2], protocol)
    with pytest.raises(ValueError, match="2D"):
        one_lambda_test(corr, per[..., :3], PointForceProtocol(), n_max=N_MAX)
    assert ClassSpec("isotropic", 3).dim == 3


def test_a_failing_bootstrap_replicate_is_counted_not_fatal(monkeypatch):
    """A replicate whose minimiser fails (a FitError from the fits) is counted in n_failed
    with its message and left out of the p-value; only if every replicate fails is it an
    error."""
    corr, per, protocol = _data(0.3, 0.3, seed=3)
    real = C.one_lambda_fits
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:  # the first replicate (call 1 is the real data)
            raise C.FitError("class isotropic: the minimiser ended at an infeasible point")
        return real(*args, **kwargs)

    monkeypatch.setattr(C, "one_lambda_fits", flaky)
    out = C.one_lambda_test(
        corr, per, protocol, "isotropic", q_max=Q_MAX, n_boot=2, seed=1, n_max=N_MAX
    )
    b = out["bootstrap"]
    assert b["n_failed"] == 1 and "infeasible" in b["failures"][0]["error"] and len(b["null"]) == 1
    assert b["p_value"] in (0.5, 1.0)
    calls["n"] = 0

    def real_then_failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 1:
            raise C.FitError("x")
        return real(*args, **kwargs)

    monkeypatch.setattr(C, "one_lambda_fits", real_then_failing)
    with pytest.raises(C.FitError, match="every one of the 2 bootstrap replicates failed"):
        C.one_lambda_test(
            corr, per, protocol, "isotropic", q_max=Q_MAX, n_boot=2, seed=1, n_max=N_MAX
        )


@pytest.mark.slow
def test_known_standard_errors_replace_the_estimated_ones():
    """``sem`` equal to the estimate over the packings gives the same statistic; a sem
    twice as large halves every response chi^2 term, so the response deviances shrink."""
    corr, per, protocol = _data(0.3, 0.3, P=6)
    kw = dict(cls="isotropic", q_max=Q_MAX, n_max=N_MAX)
    base = one_lambda_test(corr, per, protocol, **kw)
    sem = per.std(0, ddof=1) / np.sqrt(per.shape[0])
    same = one_lambda_test(corr, per, protocol, sem=sem, **kw)
    assert same["consistency_lrt"]["delta_deviance"] == pytest.approx(
        base["consistency_lrt"]["delta_deviance"], rel=1e-6, abs=1e-9
    )
    wide = one_lambda_test(corr, per, protocol, sem=2 * sem, **kw)
    assert wide["consistency_lrt"]["dev_resp"] < base["consistency_lrt"]["dev_resp"]
    assert set(base["params_corr"]) == set(base["params_resp"]) == {"K", "nu"}
