"""Gaussian stress-field sampler: exact theory correlations, Gauss's law, real fields,
consistency with the measurement code, bad inputs."""

import numpy as np
import pytest

from vctg_theory import correlator, moduli
from vctg_theory.fit import (
    ClassSpec,
    PointForceProtocol,
    fit_correlations,
    model_correlation_data,
    synthetic_correlation_data,
    synthetic_response_data,
)
from vctg_theory.fit.data import half_space
from vctg_theory.sampler import StressFieldSampler, lattice, sample_stress_fields
from vctg_theory.stable import divergence_operator

ISO2 = dict(lam=1.0, mu=1.0)
RECT2 = dict(L11=3.0, L12=1.0, L22=2.0, L33=2.0)
CUB3 = dict(L11=4.0, L12=1.5, L44=1.0)


def test_hermitian_real_and_zero_mode():
    smp = StressFieldSampler(moduli("rectangular", 2), RECT2, (8, 10), box=(1.0, 1.3))
    r, s = smp.real(seed=1, return_fourier=True)
    assert r.shape == (8, 10, 3) and np.isrealobj(r)
    conj = s[smp._conj]
    assert np.allclose(s, np.conj(conj), atol=1e-14)  # sigma(-q) = sigma(q)^*
    assert np.all(s[0, 0] == 0)
    # round trip: the lattice sum of the real field is the Fourier field
    back = np.fft.ifftn(r, axes=(0, 1)) * np.prod(smp.shape) * smp.cell
    assert np.allclose(back, s, atol=1e-12 * np.abs(s).max())


@pytest.mark.parametrize(
    "name,vals,grid",
    [
        ("isotropic", ISO2, 12),
        ("rectangular", RECT2, 12),
        ("isotropic", dict(lam=2.0, mu=1.0), (6, 6, 6)),
        ("cubic", CUB3, (6, 6, 6)),
    ],
)
def test_gauss_law_exact(name, vals, grid):
    m = moduli(name, 2 if np.ndim(grid) == 0 else 3)
    smp = StressFieldSampler(m, vals, grid)
    s = smp.fourier(seed=3)
    div = np.einsum("...ja,...a->...j", divergence_operator(smp.q), s)
    assert np.abs(div).max() < 1e-12 * np.abs(s).max() * np.abs(smp.q).max()


def test_covariance_is_the_kernel():
    """<sigma(q) sigma(q)^H> = C(q): 4000 draws on an 6x6 grid, every q, every component,
    within 5 standard errors (the estimator's own error, from the Gaussian moments)."""
    m = moduli("rectangular", 2)
    smp = StressFieldSampler(m, RECT2, 6)
    S = smp.fourier(seed=0, n_samples=4000).reshape(4000, -1, 3)
    est = np.einsum("pqa,pqb->qab", S, np.conj(S)) / S.shape[0]
    C = smp.C_theory.reshape(-1, 3, 3)
    d = np.diagonal(C, axis1=1, axis2=2)
    se = np.sqrt((d[:, :, None] * d[:, None, :] + C**2) / 2 / S.shape[0]) + 1e-12
    nz = np.any(smp.q.reshape(-1, 2) != 0, axis=1) & ~smp.nyquist.ravel()
    assert np.all(S.reshape(4000, 6, 6, 3)[:, smp.nyquist] == 0)
    z = np.abs(est.real - C)[nz] / se[nz]
    assert z.max() < 5.5
    # relative Frobenius error per q at the 1/sqrt(n) level (and not much better: random)
    rel = np.linalg.norm(est.real - C, axis=(1, 2))[nz] / np.linalg.norm(C, axis=(1, 2))[nz]
    assert 0.2 / np.sqrt(4000) < np.median(rel) < 3 / np.sqrt(4000)
    assert np.allclose(C[nz], correlator(m)(smp.q.reshape(-1, 2)[nz], **RECT2))


def test_matches_measurement_code():
    """Feeding sampled cells to vctg_sim's StressCorrelation (grain force moments = cell
    volume x stress) reproduces the sampler's own Fourier data exactly."""
    sc_mod = pytest.importorskip("vctg_sim.observables.stress_correlation")
    m = moduli("isotropic", 2)
    smp = StressFieldSampler(m, ISO2, 16)
    r, s = smp.real(seed=5, return_fourier=True)
    field = sc_mod.StressField(smp.positions(), smp.cell * r.reshape(-1, 3), box=1.0)
    sc = sc_mod.StressCorrelation(q_max=2 * np.pi * 5, dim=2).compute(field)
    idx = tuple((sc.n_vectors % 16).T)
    assert np.allclose(sc.last_field, s[idx], atol=1e-10 * np.abs(s).max())


def test_synthetic_data_structure_and_determinism():
    d1 = synthetic_correlation_data(
        moduli("isotropic", 2), ISO2, 16, 5, q_max=2 * np.pi * 4, seed=7
    )
    d2 = synthetic_correlation_data(
        moduli("isotropic", 2), ISO2, 16, 5, q_max=2 * np.pi * 4, seed=7
    )
    assert np.array_equal(d1.C, d2.C)
    qn = np.linalg.norm(d1.q, axis=1)
    assert qn.max() <= 2 * np.pi * 4 * (1 + 1e-12) and qn.min() > 0
    assert d1.samples.shape == (5,) + d1.C.shape and d1.n_packings == 5
    assert np.allclose(d1.C, d1.samples.mean(0))
    assert np.all(d1.C_err.real >= 0)
    # per-packing C is Hermitian PSD of rank 1 (2D)
    ev = np.linalg.eigvalsh(d1.samples[0])
    assert np.all(ev[:, :2] < 1e-10 * ev[:, 2:])


def test_sample_stress_fields_shapes():
    r = sample_stress_fields(moduli("cubic", 3), CUB3, (4, 5, 6), n_samples=2, seed=1)
    assert r.shape == (2, 4, 5, 6, 6)
    f = sample_stress_fields(moduli("isotropic", 2), ISO2, 8, space="fourier", seed=1)
    assert f.shape == (1, 8, 8, 3) and np.iscomplexobj(f)
    q, n = lattice((4, 6))
    assert q.shape == (4, 6, 2) and np.allclose(q, 2 * np.pi * n)


def test_synthetic_response_shape():
    rd = synthetic_response_data(
        moduli("isotropic", 2),
        ISO2,
        rel_noise=0.0,
        n_max=16,
        protocol=PointForceProtocol(n_theta=12),
    )
    assert rd.value.shape == (12, 3) and rd.dim == 2
    # force -F y_hat at the origin: sigma_yy is compressive-positive below/above? it is
    # mirror symmetric in x: theta -> pi - theta leaves xx, yy and flips xy
    j = (6 - 1 - np.arange(12)) % 12
    assert np.allclose(rd.value[j, :2], rd.value[:, :2], atol=1e-8 * np.abs(rd.value).max())
    assert np.allclose(rd.value[j, 2], -rd.value[:, 2], atol=1e-8 * np.abs(rd.value).max())


def test_bad_inputs():
    m = moduli("isotropic", 2)
    with pytest.raises(ValueError):
        StressFieldSampler(m, ISO2, (8, 8, 8))  # 3D grid for a 2D class
    with pytest.raises(ValueError):
        StressFieldSampler(m, ISO2, 8, box=-1.0)
    with pytest.raises(ValueError):
        StressFieldSampler(m, dict(lam=1.0), 8)  # missing parameter
    with pytest.raises(ValueError):
        StressFieldSampler(m, dict(lam=1.0, mu=-1.0), 8)  # not positive definite
    with pytest.raises(ValueError):
        synthetic_correlation_data(m, ISO2, 8, 2, q_max=0.0)
    with pytest.raises(ValueError):
        synthetic_correlation_data(m, ISO2, 8, 0)
    with pytest.raises(ValueError):
        synthetic_correlation_data(m, ISO2, 8, 2, q_max=1.0)  # below 2 pi / L
    with pytest.raises(ValueError):
        sample_stress_fields(m, ISO2, 8, space="nope")


@pytest.mark.parametrize("dim, grid", [(2, 8), (3, 6)])
def test_synthetic_default_q_max_keeps_no_nyquist_sample(dim, grid):
    """A Nyquist sample (a component of q at +-pi grid / L) is real, not complex Gaussian,
    and after a rotation the half-space rule keeps both members of its pair (a Whittle
    deviance of ~3e4 each): the default q_max stops strictly inside; the points inside stay."""
    vals = ISO2 if dim == 2 else {"lam": 2.0, "mu": 1.0}
    d = synthetic_correlation_data(moduli("isotropic", dim), vals, grid, 2, seed=0)
    nyq = np.pi * grid
    assert not np.any(np.isclose(np.abs(d.q), nyq, rtol=1e-9))
    inside = synthetic_correlation_data(
        moduli("isotropic", dim), vals, grid, 2, seed=0, q_max=nyq * (1 - 1e-6)
    )
    assert d.q.shape == inside.q.shape


def test_model_correlation_data_has_the_model_covariance_on_a_sheared_lattice():
    """Fields drawn on a sheared cell's lattice q = 2 pi h^-T n (which the grid sampler cannot
    give): the mean of sigma sigma^H over many samples is the class's C(q) (to its s.e.), the
    stress is transverse (q . sigma = 0), and an isotropic fit recovers K, nu."""
    spec = ClassSpec("isotropic", 3)
    p = {"K": 1.3, "nu": 0.3}
    h = np.array([[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    n = np.stack(np.meshgrid(*[np.arange(-2, 3)] * 3, indexing="ij"), -1).reshape(-1, 3)
    q = 2 * np.pi * n @ np.linalg.inv(h)  # rows: (h^-T n)^T
    q = q[(np.linalg.norm(q, axis=1) > 0) & half_space(q)]
    d = model_correlation_data(spec, p, q, n_samples=4000, seed=1)
    C = spec.correlator(q, p)
    z = np.abs(d.C - C).real / np.maximum(d.C_err.real, 1e-300)
    assert np.median(z[np.abs(C) > 1e-9 * np.abs(C).max()]) < 1.5
    S = model_correlation_data(spec, p, q, n_samples=2, seed=1).samples  # [P, nq, n, n]
    D = divergence_operator(q)  # [nq, d, n]
    div = np.einsum("qan,pqnm,qbm->pqab", D, S, np.conj(D))  # E|q . sigma|^2
    assert np.abs(div).max() < 1e-10 * np.abs(S).max()
    fit = fit_correlations(
        model_correlation_data(spec, p, q, n_samples=16, seed=2), spec, profile=False
    )
    for k in ("K", "nu"):
        assert abs(fit.params[k] - p[k]) < 3 * fit.stderr[k]


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((1, 3)), "non-zero"),
        (np.array([[1.0, 0, 0], [-1.0, 0, 0]]), "one member"),
        (np.ones((2, 2)), "shape"),
    ],
)
def test_model_correlation_data_rejects_bad_lattices(bad, match):
    with pytest.raises(ValueError, match=match):
        model_correlation_data(ClassSpec("isotropic", 3), {"K": 1.0, "nu": 0.3}, bad)
