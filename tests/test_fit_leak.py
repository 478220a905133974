"""The paper protocol's mean-subtraction leak, modelled in the fit: Gaussian theory fields R
(known moduli) turned into the paper's field F = R - sigma_bar rho(q) with a real point set's
density rho and per-packing mean stresses sigma_bar.  Fitting F as if it were R biases the
moduli; adding the leak measured from the same "packings" (vctg_sim.observables.stress_correlation.
mean_subtraction_leak) recovers them, in agreement with the fit of R."""

import numpy as np
import pytest
from conftest import theory_fields_with_density

from vctg_sim.observables.stress_correlation import mean_subtraction_leak
from vctg_theory.fit import CorrelationData, fit_correlations
from vctg_theory.fit.spec import K_nu_from_iso


def paper_fields(dim, grid, P, seed):
    """(q, R, F = R - sigma_bar rho, the per-packing leak of F, (K, nu) of the theory)."""
    q, R, rho, sb = theory_fields_with_density(dim, grid, P, seed)
    F = R - sb[:, None, :] * rho[:, :, None]
    return q, R, F, mean_subtraction_leak(F, rho, sb), K_nu_from_iso(1.0, 0.5, dim)


@pytest.mark.parametrize("dim,grid,P", [(2, 32, 16), (3, 12, 12)])
def test_modelled_leak_recovers_the_force_balanced_moduli(dim, grid, P):
    q, R, F, leak, (K, nu) = paper_fields(dim, grid, P, seed=dim)
    raw = fit_correlations(CorrelationData.from_fields(q, R))
    paper = fit_correlations(CorrelationData.from_fields(q, F))
    corrected = fit_correlations(CorrelationData.from_fields(q, F, leak_samples=leak))
    for r in (raw, corrected):
        assert abs(r.params["K"] - K) < 3.5 * r.error("K"), (dim, r.params, r.error("K"))
    # the two routes agree with each other within their combined errors
    assert abs(raw.params["K"] - corrected.params["K"]) < 3 * np.hypot(
        raw.error("K"), corrected.error("K")
    )
    # ignoring the leak is a many-sigma bias (2D measured +13 sigma)
    assert abs(paper.params["K"] - K) > 5 * paper.error("K"), (dim, paper.params)


def test_leak_data_validated_and_carried_through_select_and_resample():
    q, R, F, leak, _ = paper_fields(2, 16, 4, seed=0)
    d = CorrelationData.from_fields(q, F, leak_samples=leak)
    assert np.allclose(d.leak, leak.mean(0))
    s = d.select(q_max=20.0)
    assert s.leak.shape == s.C.shape and s.leak_samples.shape == s.samples.shape
    b = d.resample([0, 0, 1, 3])
    assert np.allclose(b.leak, leak[[0, 0, 1, 3]].mean(0))
    with pytest.raises(ValueError, match="leak_samples must have shape"):
        CorrelationData.from_fields(q, F, leak_samples=leak[:, :5])
    with pytest.raises(ValueError, match="leak must be finite"):
        CorrelationData(q, d.C, d.C_err, 4, leak=np.full(d.C.shape, np.nan))
