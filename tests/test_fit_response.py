"""Response-only fits (fit_response): the stress response does not see the scale of
Lambda^-1, so one scale parameter is held; the rest is recovered from synthetic responses."""

import dataclasses
import warnings

import numpy as np
import pytest

from vctg_theory import moduli
from vctg_theory.fit import (
    ClassSpec,
    K_nu_from_iso,
    PointForceProtocol,
    ResponseData,
    ResponseTerm,
    fit_response,
    response_scale_param,
    synthetic_correlation_data,
    synthetic_response_data,
)
from vctg_theory.fit.result import FitResult
from vctg_theory.moduli import NotPositiveDefinite
from vctg_theory.stats import mean_sem

ISO2 = dict(lam=3.0, mu=1.0)
ISO3 = dict(lam=2.0, mu=1.0)
RECT2 = dict(L11=3.0, L12=1.0, L22=2.0, L33=2.0)


def test_response_is_blind_to_the_scale_of_lambda():
    """sigma = G f with G the same for Lambda^-1 and c Lambda^-1 (any class): the reason the
    scale is held."""
    rd = synthetic_response_data(moduli("rectangular", 2), RECT2, rel_noise=0.0, n_max=16)
    spec, term = ClassSpec("rectangular", 2), ResponseTerm(rd, n_max=16)
    a = term.model(spec, RECT2)
    b = term.model(spec, {k: 3.7 * v for k, v in RECT2.items()})
    c = term.model(spec, {**RECT2, "L22": 2.5})
    assert np.allclose(a, b, rtol=1e-10, atol=1e-12 * np.abs(a).max())
    assert np.abs(a - c).max() > 1e-2 * np.abs(a).max()  # the ratios are seen


@pytest.mark.parametrize("dim, vals, n_max, seed", [(2, ISO2, 24, 0), (3, ISO3, 6, 1)])
def test_fit_response_recovers_nu(dim, vals, n_max, seed):
    nu0 = K_nu_from_iso(**vals, dim=dim)[1]
    rd = synthetic_response_data(
        moduli("isotropic", dim), vals, rel_noise=0.02, seed=seed, n_max=n_max
    )
    r = fit_response(rd, n_max=n_max, profile=False)
    assert r.success and r.vary == {"K": False, "nu": True}
    assert abs(r.params["nu"] - nu0) < 3 * r.stderr["nu"] and r.stderr["nu"] < 0.02
    d = r.derived
    assert not d["K"]["identified"] and d["K"]["stderr"] is None
    assert not d["lam"]["identified"] and not d["mu"]["identified"] and d["mu"]["stderr"] is None
    # lam/mu = 2 nu / (1 - 2 nu) depends on nu only: its delta-method error from nu's
    nu = r.params["nu"]
    assert d["lam_over_mu"]["stderr"] == pytest.approx(
        2 / (1 - 2 * nu) ** 2 * r.stderr["nu"], rel=1e-5
    )
    assert any("K held" in n for n in r.notes)


def test_fit_response_held_scale_sets_the_scale_only():
    """Rectangular 2D: L11 held; the other parameters follow it in proportion (only ratios
    are measured) and are recovered at the true L11."""
    assert response_scale_param(ClassSpec("rectangular", 2)) == "L11"
    assert response_scale_param(ClassSpec("isotropic", 3)) == "K"
    rd = synthetic_response_data(moduli("rectangular", 2), RECT2, rel_noise=0.02, seed=15, n_max=24)
    r1 = fit_response(rd, "rectangular", init=dict(RECT2), n_max=24)
    r2 = fit_response(rd, "rectangular", init={k: 2 * v for k, v in RECT2.items()}, n_max=24)
    assert not r1.vary["L11"] and r1.params["L11"] == 3.0
    for k in ("L12", "L22", "L33"):
        assert abs(r1.params[k] - RECT2[k]) < 3.5 * r1.stderr[k], k
        assert r2.params[k] == pytest.approx(2 * r1.params[k], rel=1e-4), k


def test_fit_response_bad_input():
    d = synthetic_correlation_data(moduli("isotropic", 2), ISO2, 8, 4, seed=0)
    with pytest.raises(ValueError, match="response must be a ResponseData"):
        fit_response(d)
    rd = synthetic_response_data(moduli("isotropic", 2), ISO2, rel_noise=0.02, seed=0, n_max=8)
    with pytest.raises(ValueError, match="screening length"):
        fit_response(rd, ClassSpec("isotropic", 2, screened=True), n_max=8)
    with pytest.raises(ValueError, match="is 3D but the data are 2D"):
        fit_response(rd, ClassSpec("isotropic", 3), n_max=8)


def test_an_optimum_on_the_positive_definite_boundary_gets_a_note_not_a_crash():
    """A response fit can end where Lambda^-1 is barely positive definite (a 2D sheared
    packing's rectangular fit ended at L33 = 0.027 beside L11 ~ 1e5); the Fisher covariance's
    central difference then steps outside, which raised from deep in the Green's function.
    Now: no Fisher covariance, a note that says why, and the deviance kept."""
    rd = synthetic_response_data(moduli("rectangular", 2), RECT2, rel_noise=0.02, seed=3, n_max=16)
    r = fit_response(rd, "rectangular", init=dict(RECT2), n_max=16, profile=False)
    edge = dict(r.optimum.params, L33=0.4e-9)  # step 1e-6 x 1e-3: the lower point has L33 < 0
    spec = r.optimum.spec
    spec.m.effective_compliance(**spec.values(edge))  # the point itself is feasible
    with pytest.raises(NotPositiveDefinite):
        spec.m.effective_compliance(**spec.values(dict(edge, L33=-0.6e-9)))
    res = FitResult.from_optimum(dataclasses.replace(r.optimum, params=edge), profile=False)
    assert res.covar_model_method != "fisher"
    assert any("no Fisher covariance" in n and "boundary" in n for n in res.notes)
    assert res.deviance == r.optimum.deviance
    assert isinstance(NotPositiveDefinite("x"), ValueError)  # callers catching ValueError still do


def _packings_with_correlated_components(rng, P=8, rho=0.6, dim=3, n_max=6):
    """Per-packing responses: the isotropic theory's plus Gaussian noise whose normal
    components correlate at ``rho`` within a sector (s.d. 0.5 x the median |response|)."""
    rd = synthetic_response_data(
        moduli("isotropic", dim), ISO3 if dim == 3 else ISO2, rel_noise=0.0, n_max=n_max
    )
    n = rd.value.shape[1]
    R = np.eye(n)
    k = dim  # the normal components come first (Voigt)
    R[:k, :k] = rho + (1 - rho) * np.eye(k)
    s = 0.5 * np.median(np.abs(rd.value))
    noise = s * rng.standard_normal((P,) + rd.value.shape) @ np.linalg.cholesky(R).T
    return rd, rd.value[None] + noise, R


def test_response_from_packings_pools_the_component_correlation():
    """from_packings: without ``correlated`` it is the mean, the s.e. over packings and the
    floor (the old route, exactly); with it the pooled correlation recovers the true one
    (40 packings x 24 sectors: 936 dof, s.e. ~0.03) and has a unit diagonal."""
    rng = np.random.default_rng(4)
    rd, per, R = _packings_with_correlated_components(rng, P=40)
    plain = ResponseData.from_packings(per, 10.0, rd.protocol, correlated=False)
    m, e = mean_sem(per)
    old = ResponseData(rd.theta, m, e, 10.0, rd.protocol, 40).floored()
    assert plain.component_corr is None
    assert np.array_equal(plain.value, old.value) and np.array_equal(plain.err, old.err)
    corr = ResponseData.from_packings(per, 10.0, rd.protocol)
    assert np.allclose(np.diag(corr.component_corr), 1.0)
    assert np.abs(corr.component_corr - R).max() < 0.12
    with pytest.raises(ValueError, match="per_packing"):
        ResponseData.from_packings(per[:2], 10.0, rd.protocol)
    with pytest.raises(ValueError, match="correlation matrix"):
        ResponseData(rd.theta, m, e, 10.0, rd.protocol, 40, component_corr=2 * np.eye(6))


def test_correlated_response_chi2_is_the_block_covariance_quadratic_form():
    """Two routes: the term's whitened residual's norm equals r^T C^-1 r with C the
    block-diagonal covariance (sector blocks D R D) built in full; with R = 1 the term is the
    independent one."""
    rng = np.random.default_rng(5)
    rd, per, _ = _packings_with_correlated_components(rng)
    data = ResponseData.from_packings(per, 10.0, rd.protocol)
    spec, p = ClassSpec("isotropic", 3), {"K": 1.0, "nu": 0.27}
    t = ResponseTerm(data, n_max=6)
    r = (data.value - t.model(spec, p)).ravel()
    D = data.err.ravel()
    C = np.zeros((r.size, r.size))
    n = data.value.shape[1]
    for i in range(data.value.shape[0]):
        sl = slice(i * n, (i + 1) * n)
        C[sl, sl] = D[sl, None] * data.component_corr * D[None, sl]
    assert np.isclose(np.sum(t.residual(spec, p) ** 2), r @ np.linalg.solve(C, r), rtol=1e-10)
    ident = ResponseData(
        data.theta, data.value, data.err, 10.0, data.protocol, 8, component_corr=np.eye(n)
    )
    plain = ResponseData(data.theta, data.value, data.err, 10.0, data.protocol, 8)
    assert np.allclose(
        ResponseTerm(ident, n_max=6).residual(spec, p),
        ResponseTerm(plain, n_max=6).residual(spec, p),
        rtol=1e-12,
        atol=0,
    )


def test_floor_follows_the_median_rule_and_leaves_a_component_without_errors_alone():
    """floored(): max(err, 0.5 x the component's median over finite errors); a component
    with no finite error (a single packing has no s.e.) stays NaN without an All-NaN warning."""
    pr = PointForceProtocol()
    rng = np.random.default_rng(0)
    e = rng.random((pr.n_theta, 3))
    e[3, 1] = np.nan
    e[:, 2] = np.nan
    f = ResponseData(pr.sector_centres(2), np.zeros((pr.n_theta, 3)), e, 1.0, pr).floored(0.5)
    for j in (0, 1):
        col = e[:, j]
        ok = np.isfinite(col)
        assert np.allclose(f.err[ok, j], np.maximum(col[ok], 0.5 * np.median(col[ok])))
    assert np.isnan(f.err[3, 1]) and np.all(np.isnan(f.err[:, 2]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ResponseData(
            pr.sector_centres(2),
            np.zeros((pr.n_theta, 3)),
            np.full((pr.n_theta, 3), np.nan),
            1.0,
            pr,
        ).floored()
