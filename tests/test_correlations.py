"""Fourier-space and real-space stress correlations (vctg_sim.observables.stress_correlation)."""

import numpy as np
import pytest

from vctg_sim.observables.stress_correlation import (
    RealSpaceCorrelation,
    StressCorrelation,
    StressField,
    coarse_grain,
    divergence,
    fourier_sum,
    fourier_sum_direct,
    hammer,
    q_lattice,
)


def _random_field(dim, n, seed=0, box=1.0):
    rng = np.random.default_rng(seed)
    nv = dim * (dim + 1) // 2
    return StressField(rng.random((n, dim)) * box, rng.normal(size=(n, nv)) + 3.0, box)


@pytest.fixture(scope="module")
def packings2d():
    from vctg_sim.packing.jammed import jam

    ps = [jam(2, 512, phi=0.88, seed=s) for s in range(3)]
    assert all(p.converged for p in ps)
    return ps


@pytest.fixture(scope="module")
def packings3d():
    from vctg_sim.packing.jammed import jam

    ps = [jam(3, 512, phi=0.69, seed=s) for s in range(2)]
    assert all(p.converged for p in ps)
    return ps


@pytest.mark.parametrize(
    "dim,q_max,box",
    [(2, 60.0, 1.0), (3, 30.0, 1.0), (2, 40.0, (1.0, 1.5)), (3, 25.0, (1.0, 0.8, 1.2))],
)
def test_fast_estimator_equals_direct_sum(dim, q_max, box):
    L = np.broadcast_to(np.asarray(box, float), (dim,))
    f = _random_field(dim, 300, seed=dim)
    r = f.positions * L
    q, nv = q_lattice(q_max, L, dim)
    assert np.allclose(q, nv * 2 * np.pi / L)
    assert np.all(np.linalg.norm(q, axis=1) <= q_max) and np.all(np.any(nv != 0, axis=1))
    fast = fourier_sum(r, f.stresses, L, nv)
    direct = fourier_sum_direct(r, f.stresses, q)
    assert np.max(np.abs(fast - direct)) <= 1e-10 * np.max(np.abs(direct))
    # complex weights take the full-cube path
    w = f.stresses + 1j * f.stresses[::-1]
    assert (
        np.max(np.abs(fourier_sum(r, w, L, nv) - fourier_sum_direct(r, w, q)))
        <= 1e-10 * np.abs(w).sum()
    )
    # small chunks give the same answer
    assert np.allclose(
        fourier_sum(r, f.stresses, L, nv, max_bytes=1e4),
        fast,
        rtol=0,
        atol=1e-10 * np.abs(fast).max(),
    )


def test_q_lattice_symmetric_and_complete():
    q, nv = q_lattice(3 * 2 * np.pi + 1e-9, 1.0, 2)
    s = {tuple(v) for v in nv}
    assert all(tuple(-v) in s for v in nv)
    assert len(s) == sum(1 for i in range(-3, 4) for j in range(-3, 4) if 0 < i * i + j * j <= 9)


@pytest.mark.parametrize("dim", [2, 3])
def test_C_hermitian_psd_and_accumulator_equals_stacked_mean(dim):
    fields = [_random_field(dim, 200, seed=s) for s in range(5)]
    sc = StressCorrelation(20.0, dim)
    stack = []
    for f in fields:
        sc.compute(f)
        F = sc.last_field
        stack.append(F[:, :, None] * np.conj(F[:, None, :]))
    stack = np.array(stack)
    C = sc.C
    assert sc.n_packings == 5
    assert np.allclose(C, stack.mean(0), rtol=1e-12, atol=1e-12 * np.abs(C).max())
    se = stack.real.std(0, ddof=1) / np.sqrt(5) + 1j * stack.imag.std(0, ddof=1) / np.sqrt(5)
    assert np.allclose(sc.C_err, se, rtol=1e-9, atol=1e-12 * np.abs(C).max())
    assert np.allclose(C, np.conj(np.swapaxes(C, 1, 2)), atol=1e-12 * np.abs(C).max())
    ev = np.linalg.eigvalsh(C)
    assert ev.min() >= -1e-10 * ev.max()
    # C(-q) = conj C(q) for real stress fields
    nv = sc.n_vectors
    lookup = {tuple(v): i for i, v in enumerate(nv)}
    minus = np.array([lookup[tuple(-v)] for v in nv])
    assert np.allclose(C[minus], np.conj(C), atol=1e-10 * np.abs(C).max())
    # the pressure correlation is the trace block / d^2
    PP, _ = sc.pressure_correlation()
    assert np.allclose(PP, C[:, :dim, :dim].sum((1, 2)).real / dim**2, rtol=1e-10)
    # reset
    sc.compute(fields[0], reset=True)
    assert sc.n_packings == 1 and np.all(np.isnan(sc.C_err.real))


@pytest.mark.parametrize("dim", [2, 3])
def test_profiles_sum_rules(dim):
    f = _random_field(dim, 300, seed=7)
    sc = StressCorrelation(25.0, dim).compute(f)
    dV = (2 * np.pi) ** dim
    total = sc.C.sum(0) * dV
    if dim == 2:
        tc, ang, _ = sc.angular_profile("integral")
        assert np.allclose(np.nansum(ang, 0) * (2 * np.pi / sc.n_theta), total)
    else:
        tc, pc, ang, _ = sc.angular_profile("integral")
        dO = -np.diff(np.cos(sc.theta_edges))[:, None] * (2 * np.pi / sc.n_phi)
        assert np.allclose(np.nansum(ang * dO[..., None, None], (0, 1)), total)
    qc, rad, _ = sc.radial_profile("integral")
    assert np.allclose(np.nansum(rad, 0) * np.diff(sc.radial_edges)[0], total)
    _, radm, _ = sc.radial_profile("mean")
    assert np.isfinite(radm).all() and np.all(sc._rad_count > 0)


@pytest.mark.slow
def test_gauss_law_transversality(packings2d, packings3d):
    """Force balance + Newton III make q_i sigma_ij(q) = O((q a)^2 |sigma|) per grain-sum:
    the raw lattice sum is transverse up to grain-size corrections.  Measured (N = 512,
    ratio |q_i C_(ij),b| / (|q| |C|) at the smallest shell |q| = 2 pi): 2D ~ 0.003-0.004,
    3D ~ 0.015-0.02; we assert it is below (q a_mean)^2 (0.021 in 2D, 0.18 in 3D).
    Subtracting the packing's mean stress (the paper's Delta sigma) adds -sigma_bar rho(q),
    a longitudinal term P q_j rho(q): the ratio then is ~0.1-0.3 -- asserted too, so that
    nobody mistakes the mean-subtracted C for a transverse one."""
    for ps in (packings2d, packings3d):
        dim = ps[0].dim
        a = np.mean([p.radii.mean() for p in ps])
        ratios = {}
        for sub in (False, True):
            sc = StressCorrelation(
                2 * np.pi * 1.0001, dim, estimator="paper" if sub else "force_balanced"
            )
            for p in ps:
                sc.compute(p)
            qn = np.linalg.norm(sc.q, axis=1)
            D = divergence(sc.q, sc.C).reshape(len(qn), -1)
            ratios[sub] = np.max(
                np.linalg.norm(D, axis=1) / (qn * np.linalg.norm(sc.C.reshape(len(qn), -1), axis=1))
            )
        bound = (2 * np.pi * a) ** 2
        assert ratios[False] < bound, (dim, ratios, bound)
        assert ratios[True] > 3 * ratios[False], (dim, ratios)


@pytest.mark.slow
def test_pressure_and_packing_interface(packings2d):
    sc = StressCorrelation(15.0, 2)
    for p in packings2d:
        sc.compute(p)
    v, e = sc.pressure_correlation_mean()
    assert v > 0 and e > 0
    # a Packing and the equivalent StressField give the same field
    p = packings2d[0]
    f = StressField(p.positions, p.grain_stress, p.box, mask=~p.rattler)
    assert np.allclose(StressCorrelation(15.0, 2).field(f), sc.field(p))


def test_real_space_parseval_and_inverse():
    dim, n_grid = 2, 16
    fields = [_random_field(dim, 400, seed=s) for s in range(3)]
    rs = RealSpaceCorrelation(n_grid, dim)
    maps = []
    for f in fields:
        rs.compute(f)
        g = coarse_grain(f.positions, f.stresses, 1.0, n_grid)
        dg = g - g.mean((0, 1))
        maps.append(dg)
        c0 = n_grid // 2
        if rs.n_packings == 1:  # first packing: G(0) = mean_x df_a df_b (Parseval)
            assert np.allclose(rs.map[c0, c0], np.einsum("xya,xyb->ab", dg, dg) / n_grid**2)
            # explicit circular correlation at a shift
            sh = np.roll(dg, (2, -3), axis=(0, 1))  # df(x - r) with r = (2, -3)
            assert np.allclose(rs.map[c0 + 2, c0 - 3], np.einsum("xya,xyb->ab", dg, sh) / n_grid**2)
    # coarse grain conserves the total force moment
    f = fields[0]
    assert np.allclose(
        coarse_grain(f.positions, f.stresses, 1.0, n_grid).sum((0, 1)) / n_grid**2,
        f.stresses.sum(0),
    )
    # inverse lattice transform: C(r) sums back to C(q) (discrete Parseval on the grid)
    sc = StressCorrelation(2 * np.pi * 5, dim)
    for f in fields:
        sc.compute(f)
    coords, Cr = sc.real_space(32)
    assert np.allclose(
        Cr.sum((0, 1)) * (1 / 32) ** 2, 0.0, atol=1e-9 * np.abs(Cr).max()
    )  # no q = 0
    back = np.fft.ifftn(np.fft.ifftshift(Cr, axes=(0, 1)), axes=(0, 1))
    idx = tuple((sc.n_vectors % 32).T)
    assert np.allclose(back[idx], sc.C, atol=1e-9 * np.abs(sc.C).max())
    assert np.allclose(np.sum(np.abs(back) ** 2), np.sum(np.abs(sc.C) ** 2))


def test_hammer_projection():
    hx, hy = hammer(np.pi / 2, 0.0)
    assert np.isclose(hx, 0) and np.isclose(hy, 0)
    hx, hy = hammer(np.pi, 0.0)  # alpha = pi/2
    assert np.isclose(hx, 0) and np.isclose(hy, np.sqrt(2))
    hx, hy = hammer(np.pi / 2, np.pi)  # equator edge: H_x = 2 sqrt 2
    assert np.isclose(hx, 2 * np.sqrt(2)) and np.isclose(hy, 0)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="q_max"):
        StressCorrelation(0.0, 2)
    with pytest.raises(ValueError, match="q_max"):
        StressCorrelation(1.0, 2)  # below 2 pi / L
    with pytest.raises(ValueError, match="dim"):
        StressCorrelation(10.0, 4)
    sc = StressCorrelation(10.0, 2)
    with pytest.raises(ValueError, match="dim"):
        sc.compute(_random_field(3, 50))
    with pytest.raises(ValueError, match="stresses"):
        sc.compute(StressField(np.zeros((5, 2)), np.zeros((4, 3))))
    with pytest.raises(ValueError, match="stresses"):
        sc.compute(StressField(np.zeros((5, 2)), np.zeros((5, 4))))
    with pytest.raises(ValueError, match="box"):
        sc.compute(_random_field(2, 50, box=2.0))
    with pytest.raises(ValueError, match="compute"):
        _ = sc.C
    with pytest.raises(ValueError, match="n_theta"):
        StressCorrelation(10.0, 2, n_theta=0)
    with pytest.raises(ValueError, match="packing"):
        sc.compute(object())


@pytest.mark.parametrize("dim", [2, 3])
def test_paper_protocol_leak_is_what_the_mean_subtraction_adds(dim):
    """C(paper) - C_leak equals C(force_balanced) of the same grains, per packing and in the
    mean (the leak is measured from the same fields, density and mean stresses)."""
    from vctg_sim.observables.stress_correlation import mean_subtraction_leak

    fields = [_random_field(dim, 150, seed=s) for s in range(4)]
    fb = StressCorrelation(18.0, dim)
    pa = StressCorrelation(18.0, dim, estimator="paper")
    for f in fields:
        fb.compute(f)
        pa.compute(f)
        one = mean_subtraction_leak(
            pa.last_field[None], pa.last_density[None], pa.last_mean_stress[None]
        )[0]
        R, F = fb.last_field, pa.last_field
        direct = F[:, :, None] * np.conj(F[:, None, :]) - R[:, :, None] * np.conj(R[:, None, :])
        assert np.abs(one - direct).max() <= 1e-10 * np.abs(direct).max()
        assert np.allclose(
            one, np.conj(np.swapaxes(one, -1, -2)), rtol=0, atol=1e-12 * np.abs(one).max()
        )
    scale = np.abs(fb.C).max()
    assert fb.C_leak is None and np.abs(pa.C_leak).max() > 0.1 * scale  # the leak is not small
    assert np.abs(pa.C - pa.C_leak - fb.C).max() <= 1e-10 * scale
    with pytest.raises(ValueError, match="estimator must be one of"):
        StressCorrelation(18.0, dim, estimator="mean_subtracted")
    # the old keyword still works, warned about
    with pytest.warns(DeprecationWarning, match="estimator"):
        old = StressCorrelation(18.0, dim, protocol="paper")
    assert old.estimator == "paper" and old.subtract_mean


@pytest.mark.parametrize("dim", [2, 3])
def test_gauss_residual_zero_for_divergence_free_fields_small_for_packings(dim):
    """A field in the null space of T(q) has residual ~1e-16; a jammed packing's force-balanced
    field ~ (q a)^2 at the smallest shell, its mean-subtracted field of order 0.1-1."""
    from vctg_sim.observables.stress_correlation import gauss_residual
    from vctg_sim.packing.jammed import jam
    from vctg_theory.stable import divergence_operator

    rng = np.random.default_rng(dim)
    q = rng.normal(size=(20, dim)) * 10
    null = np.array([np.linalg.svd(T)[2][dim:].T for T in divergence_operator(q)])  # [nq, n, n-d]
    F = np.einsum(
        "qak,qk->qa",
        null,
        rng.normal(size=(20, null.shape[2])) + 1j * rng.normal(size=(20, null.shape[2])),
    )
    assert gauss_residual(q, F).max() < 1e-14
    p = jam(dim, 256 if dim == 2 else 216, phi=0.88 if dim == 2 else 0.69, seed=1)
    assert p.converged
    a = p.radii.mean()
    res = {}
    for proto in ("force_balanced", "paper"):
        sc = StressCorrelation(2 * np.pi * 1.0001, dim, estimator=proto).compute(p)
        res[proto] = np.median(gauss_residual(sc.q, sc.last_field))
    assert res["force_balanced"] < (2 * np.pi * a) ** 2, res
    assert res["paper"] > 0.05 and res["paper"] > 5 * res["force_balanced"], res
    with pytest.raises(ValueError, match="fields must have shape"):
        gauss_residual(q, F[:, :2])
