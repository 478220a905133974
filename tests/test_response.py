"""Point-force response protocol (vctg_sim.observables.point_force_response)."""

import dataclasses

import numpy as np
import pytest

from vctg_sim.observables.point_force_response import PointForceResponse, mirror_signs, point_force
from vctg_sim.observables.stress_correlation import divergence, fourier_sum, q_lattice
from vctg_sim.packing.jammed import jam, relax
from vctg_theory.voigt import stress_to_voigt


@pytest.fixture(scope="module")
def pk2():
    p = jam(2, 256, phi=0.88, seed=2)
    assert p.converged
    return p


def _fbar(p):
    return float(np.linalg.norm(p.contact_forces, axis=1).mean())


def test_total_external_force_is_zero(pk2):
    g = PointForceResponse().centres_for(pk2)
    assert g.size >= 1 and not pk2.rattler[g].any()
    for k in g:
        c = pk2.positions[k]
        f, disc, line = point_force(pk2, c, 10.0)
        assert np.all(np.abs(f.sum(axis=0)) <= 1e-14 * 10.0)
        assert np.all(f[:, 0] == 0) and np.all(f[disc, 1] < 0) and np.all(f[line, 1] > 0)
        assert np.isclose(f[disc, 1].sum(), -10.0, rtol=1e-14)
        dy = pk2.positions[line, 1] - (c[1] - 0.45)
        assert np.all(np.abs(dy - np.round(dy)) < pk2.radii[line])
        assert not pk2.rattler[disc].any() and not pk2.rattler[line].any()
        others = np.setdiff1d(np.arange(pk2.n), np.r_[disc, line])
        assert np.all(f[others] == 0)


def test_zero_force_zero_response(pk2):
    R = PointForceResponse(F=0.0, max_centres=2, n_grid=16).compute(pk2)
    assert R.n_packings == 1 and R.n_relaxations == 2
    assert np.all(R.map == 0) and np.all(R.angular()[1] == 0)
    assert all(
        r["contacts_broken"] == 0 and r["contacts_made"] == 0 and r["converged"] for r in R.records
    )
    assert np.abs(R.background).max() > 0


@pytest.mark.slow
def test_linear_in_small_force(pk2):
    """F = 1e-3 and 2e-3 mean contact forces: no contact changes, response doubles to
    ~5e-5 (measured 4e-5 at N = 256; contacts start breaking near F ~ 1e-2 fbar at N = 512)."""
    F = 1e-3 * _fbar(pk2)
    R1 = PointForceResponse(F=F, max_centres=2, n_grid=16).compute(pk2)
    R2 = PointForceResponse(F=2 * F, max_centres=2, n_grid=16).compute(pk2)
    for R in (R1, R2):
        assert all(
            r["converged"] and r["contacts_broken"] == 0 and r["contacts_made"] == 0
            for r in R.records
        )
    m1, m2 = R1.map, R2.map
    assert np.linalg.norm(m2 - 2 * m1) < 1e-3 * np.linalg.norm(m2)
    a1, a2 = R1.angular()[1], R2.angular()[1]
    assert np.linalg.norm(a2 - 2 * a1) < 1e-3 * np.linalg.norm(a2)
    assert np.linalg.norm(m1) > 0
    # the fit reads the measurement through the one protocol type (geometry and box)
    from vctg_theory.fit import ResponseData

    rd = ResponseData.from_measurement(R1, error_floor=0.0)
    assert rd.protocol == R1.protocol and rd.protocol.box == pk2.box and rd.F == F
    assert np.array_equal(rd.value, a1) and rd.theta.size == R1.protocol.n_theta


def test_response_obeys_gauss_law(pk2):
    """-i q_i d sigma_ij(q) = f_j(q) (docs/conventions.md: Fourier sign, compressive-positive
    grain stress);
    measured relative error 4% in 2D at |q| <= 4 pi (grain-size corrections)."""
    g = PointForceResponse().centres_for(pk2)[0]
    f, _, _ = point_force(pk2, pk2.positions[g], 1e-3 * _fbar(pk2))
    new = relax(pk2, external_force=f)
    assert new.converged
    assert np.allclose(new.external_force, f)
    ds = stress_to_voigt(new.grain_stress - pk2.grain_stress)
    q, nv = q_lattice(2 * np.pi * 1.0001, 1.0, 2)
    S = fourier_sum(pk2.positions, ds, 1.0, nv)
    fq = fourier_sum(pk2.positions, f, 1.0, nv)
    err = np.linalg.norm(-1j * divergence(q, S) - fq) / np.linalg.norm(fq)
    wrong_sign = np.linalg.norm(1j * divergence(q, S) - fq) / np.linalg.norm(fq)
    assert err < 0.1 and wrong_sign > 1.5


def test_symmetrize_mirror(pk2):
    R = PointForceResponse(F=1e-3 * _fbar(pk2), max_centres=1, n_grid=16, symmetrize=True).compute(
        pk2
    )
    m = R.map
    flipped = m[::-1] * mirror_signs(2)
    assert np.allclose(m, flipped, atol=1e-12 * np.abs(m).max())
    th, ang, _ = R.angular()
    # theta -> pi - theta maps bin i to bin n - 1 - i shifted by n/2
    n = len(th)
    j = (n // 2 - 1 - np.arange(n)) % n
    assert np.allclose(np.mod(np.pi - th[j] + np.pi, 2 * np.pi) - np.pi, th)
    assert np.allclose(ang[j] * mirror_signs(2), ang, atol=1e-12 * np.abs(ang).max())


def test_unconverged_relax_recorded_and_left_out(pk2):
    def bad_relax(p, external_force=None, **kw):
        return dataclasses.replace(
            relax(p, external_force=external_force, **kw), converged=False, reason="max_iter"
        )

    R = PointForceResponse(F=1e-3, max_centres=1, n_grid=8)
    with pytest.warns(UserWarning, match="did not converge"):
        R.compute(pk2, relax_fn=bad_relax)
    assert R.n_relaxations == 1 and R.n_packings == 0
    assert R.records[0]["used"] is False and R.summary()["unconverged"] == 1


@pytest.mark.slow
def test_3d_smoke():
    p = jam(3, 256, phi=0.69, seed=2)
    R = PointForceResponse(F=1e-3 * _fbar(p), max_centres=1, n_grid=8, n_theta=6).compute(p)
    assert R.map.shape == (8, 8, 8, 6) and R.angular()[1].shape == (6, 6)
    assert R.records[0]["converged"] and np.linalg.norm(R.map) > 0


def test_bad_input(pk2):
    with pytest.raises(ValueError, match="r0"):
        PointForceResponse(r0=0)
    with pytest.raises(ValueError, match="a must be"):
        PointForceResponse(a=0.01)
    with pytest.raises(ValueError, match="n_grid"):
        PointForceResponse(n_grid=7)
    with pytest.raises(ValueError, match="annulus"):
        PointForceResponse(annulus=(0.3, 0.1))
    with pytest.raises(ValueError, match="centre"):
        point_force(pk2, [0.5, 0.5, 0.5], 1.0)
    with pytest.raises(ValueError, match="share grains"):
        point_force(pk2, pk2.positions[0], 1.0, r0=0.2, a=0.21)
    R = PointForceResponse(F=0.0, max_centres=1, n_grid=8).compute(pk2)
    p3 = jam(3, 64, phi=0.69, seed=0)
    with pytest.raises(ValueError, match="dim"):
        R.compute(p3)
    with pytest.raises(ValueError, match="compute"):
        _ = PointForceResponse().map
