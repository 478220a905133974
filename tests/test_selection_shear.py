"""Rotated symmetry classes on rotated and sheared data.

* a packing rigidly rotated together with its cell gives the rotated correlations (two
  routes: measuring the rotated packing, rotating the measured data), its likelihood is
  that of the original at the rotated class parameters, and the rotated class recovers the
  rotation angle;
* on data drawn from a rotated anisotropic class the fit recovers the known angle and
  anisotropy within errors;
* the 2D gauge direction (invisible to correlations) changes the response only.
"""

import dataclasses

import numpy as np
import pytest
from scipy import special

from vctg_sim.mechanics.quasistatic import shear_step
from vctg_sim.observables.point_force_response import PointForceResponse, mirror_signs
from vctg_sim.observables.stress_correlation import StressCorrelation
from vctg_sim.packing.cell import simple_shear_cell
from vctg_sim.packing.jammed import jam, relax
from vctg_sim.scene.fit import fit_scene, rotated_candidates
from vctg_sim.scene.run import parse_scene
from vctg_theory.defaults import SIGNIFICANCE, default_q_max
from vctg_theory.fit import (
    ClassSpec,
    CorrelationData,
    CorrelationTerm,
    ResponseData,
    ResponseTerm,
    fit_correlations,
    select_class,
    synthetic_correlation_data,
)
from vctg_theory.fit.anisotropy import (
    compliance_harmonics,
    fit_rotated,
    gauge_shift,
    harmonics_with_errors,
    rotate_correlation_data,
    wrap_axis,
)
from vctg_theory.fit.result import FitResult
from vctg_theory.fit.spec import iso_from_K_nu, transverse_basis
from vctg_theory.moduli import moduli
from vctg_theory.pointforce import PointForceModel, PointForceProtocol
from vctg_theory.stable import divergence_operator

RECT_ROT = ClassSpec("rectangular", 2, rotated=True)
#: an anisotropic rectangular Lambda^-1 (stiffer along x): a2 = 12/37, theta_stiff = 0
RECT = {"L11": 3.0, "L12": 1.0, "L22": 1.5, "L33": 1.0}


def rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


def axis_diff(a, b):
    return float(wrap_axis(a - b))


def test_harmonics_of_known_classes():
    """Isotropic: no anisotropy; rectangular with L11 > L22: stiff along x, and the class
    rotated by theta0 has its stiff axis at theta0 with the same a2; square: only a4."""
    iso = compliance_harmonics(ClassSpec("isotropic", 2), {"K": 1.0, "nu": 0.3})
    assert iso["a2"] < 1e-12 and iso["a4"] < 1e-12
    h0 = compliance_harmonics(RECT_ROT, {**RECT, "theta0": 0.0})
    assert np.isclose(h0["a2"], 12 / 37, rtol=1e-12) and abs(h0["theta_stiff"]) < 1e-12
    for th in (0.3, -1.1):
        h = compliance_harmonics(RECT_ROT, {**RECT, "theta0": th})
        assert (
            np.isclose(h["a2"], h0["a2"], rtol=1e-12)
            and abs(axis_diff(h["theta_stiff"], th)) < 1e-12
        )
    sq = compliance_harmonics(ClassSpec("square", 2), {"L11": 3.0, "L12": 1.0, "L33": 0.6})
    assert sq["a2"] < 1e-12 and sq["a4"] > 0.1


def test_gauge_shift_is_invisible_to_correlations_but_not_to_the_response():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(40, 2))
    p = {**RECT, "theta0": 0.4}
    C0, G0 = RECT_ROT.correlator(q, p), RECT_ROT.green(q, p)
    for t in (0.07, -0.12):
        pt = gauge_shift(RECT_ROT, p, t)
        assert RECT_ROT.feasible(pt)
        assert np.abs(RECT_ROT.correlator(q, pt) - C0).max() < 1e-13 * np.abs(C0).max()
        assert np.abs(RECT_ROT.green(q, pt) - G0).max() > 1e-3 * np.abs(G0).max()
        assert np.isclose(
            compliance_harmonics(RECT_ROT, pt)["a2"], compliance_harmonics(RECT_ROT, p)["a2"]
        )


@pytest.fixture(scope="module")
def packings():
    return [jam(2, 128, phi=0.88, seed=s) for s in range(4)]


def rotated_packing(p, R):
    """``p`` rigidly rotated by ``R`` with its cell (no grain moves relative to the others:
    the relaxation starts converged)."""
    h = np.eye(2) * p.box if p.cell is None else p.cell
    out = relax(
        dataclasses.replace(
            p,
            positions=p.positions @ R.T,
            positions_lo=None if p.positions_lo is None else p.positions_lo @ R.T,
            cell=R @ h,
        ),
        ftol=1e-6,
    )
    assert out.n_iter == 0
    return out


def transverse_deviance(data, spec, p, q_max, metric):
    """2D Whittle deviance on the transverse component, projected with the tensor
    (Frobenius) metric (:func:`~vctg_theory.fit.spec.transverse_basis`, what
    :class:`CorrelationTerm` does) or the plain Voigt metric (shear counted once; before)."""
    d = data.select(q_max)
    if metric == "tensor":
        E = transverse_basis(d.q)[:, :, 0]
    else:
        _, _, Vh = np.linalg.svd(divergence_operator(d.q))
        E = Vh[:, 2, :]
    lam = np.einsum("qa,qab,qb->q", E, d.C, E).real / np.einsum(
        "qa,qab,qb->q", E, spec.correlator(d.q, p).real, E
    )
    return float(np.sum(2 * d.n_packings * (lam - 1 - np.log(lam))))


@pytest.fixture(scope="module")
def rotated_pair(packings):
    alpha = 0.61
    R = rot(alpha)
    q_max = 6 * np.pi
    sc = StressCorrelation(q_max, 2)
    data = CorrelationData.from_fields(sc.q, np.array([sc.field(p) for p in packings]))
    rp = [rotated_packing(p, R) for p in packings]
    sr = StressCorrelation(q_max, 2, box=rp[0].space)
    measured = CorrelationData.from_fields(sr.q, np.array([sr.field(p) for p in rp]))
    return alpha, q_max, data, measured


def test_rigidly_rotated_packings_give_the_rotated_correlations(rotated_pair):
    """Two routes to the data of the rotated packings: measured on the rotated packings in
    their rotated cell, and the measured data rotated (q' = R q, C' = Rv C Rv^T)."""
    alpha, q_max, data, measured = rotated_pair
    rotated = rotate_correlation_data(data, rot(alpha))
    assert np.allclose(measured.q, rotated.q, rtol=0, atol=1e-12)
    assert np.allclose(measured.C, rotated.C, rtol=0, atol=1e-11 * np.abs(data.C).max())
    assert np.allclose(measured.samples, rotated.samples, rtol=0, atol=1e-11 * np.abs(data.C).max())


def test_tensor_metric_transverse_likelihood_is_rotation_invariant_on_real_packings(rotated_pair):
    """Projected with the tensor metric the transverse likelihood of the rotated packings at
    theta0 + alpha is that of the original at theta0, to rounding."""
    alpha, q_max, data, measured = rotated_pair
    p = {**RECT, "theta0": 0.2}
    a = transverse_deviance(data, RECT_ROT, p, q_max, "tensor")
    b = transverse_deviance(measured, RECT_ROT, {**p, "theta0": 0.2 + alpha}, q_max, "tensor")
    assert np.isclose(a, b, rtol=1e-10)
    # the plain Voigt metric projects the non-transverse part frame-dependently
    a = transverse_deviance(data, RECT_ROT, p, q_max, "voigt")
    b = transverse_deviance(measured, RECT_ROT, {**p, "theta0": 0.2 + alpha}, q_max, "voigt")
    assert not np.isclose(a, b, rtol=1e-4)


def test_whittle_deviance_is_rotation_invariant_on_real_packings(rotated_pair):
    """The fit layer's own likelihood (transverse projection in the tensor metric, see
    vctg_theory.fit.spec.transverse_basis) is rotation invariant on real packings, whose
    fields have a non-transverse part; in the plain Voigt metric it moved by ~2 %."""
    alpha, q_max, data, measured = rotated_pair
    p = {**RECT, "theta0": 0.2}
    r0 = CorrelationTerm(data, q_max).residual(RECT_ROT, p)
    r1 = CorrelationTerm(measured, q_max).residual(RECT_ROT, {**p, "theta0": 0.2 + alpha})
    assert np.isclose(r1 @ r1, r0 @ r0, rtol=1e-9)


def test_whittle_deviance_is_rotation_invariant_on_transverse_data():
    """Exactly transverse fields (the theory's): the fit layer's likelihood of the rotated
    data at theta0 + alpha equals the original's at theta0, and a free fit of the rotated
    data turns the fitted stiff axis by alpha."""
    alpha, q_max = 0.61, 8 * np.pi
    data = synthetic_correlation_data(
        moduli("rectangular", 2), RECT, grid=16, n_samples=8, q_max=q_max, seed=5
    )
    rotated = rotate_correlation_data(data, rot(alpha))
    f0 = fit_rotated(data, q_max=q_max)
    p1 = {**f0.params, "theta0": f0.params["theta0"] + alpha}
    r0 = CorrelationTerm(data, q_max).residual(RECT_ROT, f0.params)
    r1 = CorrelationTerm(rotated, q_max).residual(RECT_ROT, p1)
    assert np.isclose(r1 @ r1, r0 @ r0, rtol=1e-10)
    f1 = fit_rotated(rotated, q_max=q_max)
    assert np.isclose(f1.deviance, f0.deviance, rtol=1e-6)
    h0, h1 = compliance_harmonics(RECT_ROT, f0.params), compliance_harmonics(RECT_ROT, f1.params)
    assert np.isclose(h1["a2"], h0["a2"], rtol=1e-4)
    assert abs(axis_diff(h1["theta_stiff"], h0["theta_stiff"] + alpha)) < 1e-4


@pytest.mark.parametrize("alpha", [0.0, 0.5, -1.2])
def test_rotated_class_recovers_a_known_angle_on_synthetic_data(alpha):
    """Gaussian fields of the rectangular class (stiff axis x), rotated by alpha: the
    fitted stiff axis is alpha and a2 is the true 12/37, each within 3 errors, and the
    errors are small enough for that to mean something (< 0.1 rad, < 0.05)."""
    data = synthetic_correlation_data(
        moduli("rectangular", 2), RECT, grid=32, n_samples=16, q_max=16 * np.pi, seed=11
    )
    f = fit_rotated(rotate_correlation_data(data, rot(alpha)), q_max=16 * np.pi)
    h = harmonics_with_errors(f)
    assert h["theta_stiff_err"] < 0.1 and h["a2_err"] < 0.05
    assert abs(axis_diff(h["theta_stiff"], alpha)) < 3 * h["theta_stiff_err"]
    assert abs(h["a2"] - 12 / 37) < 3 * h["a2_err"]


def test_harmonic_errors_at_the_positive_definite_boundary_are_none_and_said():
    """A fit whose optimum lies within a finite-difference step of the boundary of
    positive-definite Lambda (the 2D selection benchmark's gamma = 0.2 response fit ended at
    L33 = 0.027 beside L11 ~ 1e5): the harmonics are reported, their errors are None and
    ``error_method`` says why -- the delta method used to raise from the kernel."""
    data = synthetic_correlation_data(
        moduli("rectangular", 2), RECT, grid=16, n_samples=8, q_max=8 * np.pi, seed=5
    )
    f = fit_rotated(data, q_max=8 * np.pi, profile=False)
    assert harmonics_with_errors(f)["a2_err"] is not None
    edge = FitResult.from_optimum(
        dataclasses.replace(f.optimum, params=dict(f.params, L33=0.4e-9)), profile=False
    )
    assert edge.covar is not None  # lmfit's covariance is still there to propagate
    h = harmonics_with_errors(edge)
    assert np.isfinite(h["a2"]) and h["a2_err"] is None and h["theta_stiff_err"] is None
    assert "boundary" in h["error_method"]


def test_fit_rotated_beats_the_isotropic_start():
    """The rotated fit from the unrotated optimum and an angle grid, and the fit layer's
    default start (the general class's fit projected on the rotated class), reach the same
    optimum; the old default -- the isotropic guess under theta0 = 0, +-0.4 -- stops in a poorer
    one on this sample (a2 biased low)."""
    q_max = 16 * np.pi
    data = rotate_correlation_data(
        synthetic_correlation_data(
            moduli("rectangular", 2), RECT, grid=32, n_samples=16, q_max=q_max, seed=0
        ),
        rot(-np.pi / 4),
    )
    default = fit_correlations(data, RECT_ROT, q_max=q_max)
    old = fit_correlations(
        data, RECT_ROT, q_max=q_max, starts=[{"theta0": v} for v in (0.0, 0.4, -0.4)]
    )
    f = fit_rotated(data, q_max=q_max)
    assert f.deviance < old.deviance - 5
    assert abs(default.deviance - f.deviance) < 1e-6 * f.deviance
    h = harmonics_with_errors(f)
    assert (
        abs(h["a2"] - 12 / 37) < 3 * h["a2_err"]
        and abs(axis_diff(h["theta_stiff"], -np.pi / 4)) < 3 * h["theta_stiff_err"]
    )


def test_selection_with_rotated_candidates_keeps_isotropic_theory_data_isotropic():
    """False positives on the isotropic theory's own fields (8 per ensemble, the N = 256
    packings' lattice): the selection over the nested and rotated classes at alpha = 0.01
    picks isotropic in at least 7 of 8 ensembles (a test calibrated at alpha has P(>= 2 of
    8) = 0.003; benchmarks/bench_selection_shear measured 0 of 100)."""
    q_max = default_q_max(256, 2)
    lam, mu = iso_from_K_nu(1.0, 0.3, 2)
    chosen = [
        select_class(
            synthetic_correlation_data(
                moduli("isotropic", 2),
                {"lam": lam, "mu": mu},
                grid=20,
                n_samples=8,
                q_max=q_max,
                seed=2000 + s,
            ),
            classes=["isotropic", "square", "rectangular", "general"],
            q_max=q_max,
            rotated=("square", "rectangular"),
            alpha=SIGNIFICANCE,
        ).chosen
        for s in range(8)
    ]
    assert sum(c != "isotropic" for c in chosen) <= 1, chosen


def test_rotate_correlation_data_rejects_a_reflection():
    data = synthetic_correlation_data(
        moduli("isotropic", 2), {"lam": 1.0, "mu": 1.0}, grid=8, n_samples=2, seed=0
    )
    with pytest.raises(ValueError, match="proper"):
        rotate_correlation_data(data, np.diag([1.0, -1.0]))


def test_point_force_model_on_a_cell_lattice():
    """PointForceModel(h=...): the images of the force on the lattice of a general cell.
    h = I reproduces the cube model to rounding (2D and 3D); the 2D sheared-cell sum equals
    a direct evaluation of the sector averages of exp(-i q.r) on q = 2 pi h^-T n (the
    separable reduced-coordinate route is not used there); an isotropic Lambda is mirror
    symmetric in the cube but a sheared cell's images break the symmetry, growing with gamma
    (the asymmetry the cross-check must not credit to Lambda)."""
    pr = PointForceProtocol()
    for dim, nm, par in ((2, 16, {"K": 1.0, "nu": 0.3}), (3, 6, {"K": 1.0, "nu": 0.3})):
        iso = ClassSpec("isotropic", dim)
        green = lambda q, iso=iso, par=par: iso.green(q, par)
        cube = PointForceModel(pr, dim, nm).response(green)
        cell = PointForceModel(pr, dim, nm, h=np.eye(dim)).response(green)
        assert np.allclose(cell, cube, rtol=0, atol=1e-13 * np.abs(cube).max())
    iso = ClassSpec("isotropic", 2)
    green = lambda q: iso.green(q, {"K": 1.0, "nu": 0.3})
    h = simple_shear_cell(2, 0.15)
    model = PointForceModel(pr, 2, 8, h=h)
    # direct: the whole lattice q = 2 pi h^-T n, n != 0, |n_i| <= 8 (the model sums half of it
    # and doubles the real part), its force density built here from the protocol's definition,
    # and the same quadrature nodes (Gauss-Legendre in r with weight r, 8 uniform in theta)
    ax = np.arange(-8, 9)
    nv = np.stack(np.meshgrid(ax, ax, indexing="ij"), -1).reshape(-1, 2)
    nv = nv[np.any(nv != 0, axis=1)]
    q = 2 * np.pi * nv @ np.linalg.inv(h.h)
    x = np.linalg.norm(q, axis=1) * pr.r0
    f = np.zeros(q.shape, complex)
    f[:, 1] = -2 * special.j1(x) / x + np.where(nv[:, 0] == 0, np.exp(-1j * q[:, 1] * pr.a), 0)
    sigma = np.einsum("qad,qd->qa", green(q), f)
    xr, wr = np.polynomial.legendre.leggauss(10)
    r1, r2 = pr.annulus
    r = 0.5 * (r2 - r1) * xr + 0.5 * (r2 + r1)
    edges = pr.sector_edges(2)
    S = []
    for s_ in range(pr.n_theta):
        th = edges[s_] + (np.arange(8) + 0.5) / 8 * (edges[s_ + 1] - edges[s_])
        R, T = np.meshgrid(r, th, indexing="ij")
        w = np.broadcast_to((wr * r)[:, None], R.shape).ravel()
        pts = np.stack([R * np.cos(T), R * np.sin(T)], -1).reshape(-1, 2)
        S.append((w / w.sum()) @ np.exp(-1j * pts @ q.T))
    direct = (np.array(S) @ sigma).real / np.linalg.det(h.h)
    assert model.q.shape[0] == nv.shape[0] // 2
    assert np.allclose(model.response(green), direct, rtol=0, atol=1e-12 * np.abs(direct).max())
    th = pr.sector_centres(2)
    j = [int(np.argmin(np.abs(np.angle(np.exp(1j * (th - (np.pi - t))))))) for t in th]
    asym = [
        np.abs(r_ - mirror_signs(2) * r_[j]).max() / np.abs(r_).max()
        for r_ in (
            PointForceModel(pr, 2, 16, h=simple_shear_cell(2, g)).response(green)
            for g in (0.0, 0.1, 0.2)
        )
    ]
    assert asym[0] < 1e-13 and 1e-3 < asym[1] < asym[2]
    with pytest.raises(ValueError, match="lattice plane"):
        PointForceModel(pr, 2, 8, h=[[1.0, 0.0], [0.2, 1.0]])
    with pytest.raises(ValueError, match="det h > 0"):
        PointForceModel(pr, 2, 8, h=[[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(ValueError, match=r"\[2, 2\] cell matrix"):
        PointForceModel(pr, 2, 8, h=np.eye(3))


def test_response_data_carries_the_cell_into_the_fit(packings):
    """ResponseData(h=...) -> ResponseTerm's model on that cell's lattice; a sheared
    packing's PointForceResponse records its cell and from_measurement passes it on."""
    sheared, _ = shear_step(packings[0], 0.05)
    resp = PointForceResponse(F=1e-3, max_centres=1, n_theta=8).compute(sheared)
    assert resp.n_packings == 1 and np.array_equal(resp.cell, sheared.cell)
    assert np.array_equal(ResponseData.from_measurement(resp).h, sheared.cell)
    assert PointForceResponse(F=1e-3, max_centres=1, n_theta=8).compute(packings[0]).cell is None
    pr = PointForceProtocol()
    h = simple_shear_cell(2, 0.2)
    rd = ResponseData(
        pr.sector_centres(2),
        np.zeros((pr.n_theta, 3)),
        np.ones((pr.n_theta, 3)),
        F=1.0,
        protocol=pr,
        h=h,
    )
    term = ResponseTerm(rd, n_max=8)
    assert np.array_equal(term.forward.q, PointForceModel(pr, 2, 8, h=h).q)
    assert np.array_equal(rd.floored().h, h.h)
    assert (
        ResponseTerm(ResponseData(rd.theta, rd.value, rd.err, 1.0, pr), n_max=8).forward.h is None
    )
    with pytest.raises(ValueError, match="lattice plane"):
        ResponseData(rd.theta, rd.value, rd.err, 1.0, pr, h=[[1.0, 0.0], [0.2, 1.0]])


def test_sheared_scene_fits_its_anisotropic_candidates_in_rotated_axes_too(packings):
    """A scene with a [shear] table puts the rotated versions of its anisotropic candidates
    among the classes select_class compares; the same scene without shear does not."""
    base = {
        "dim": 2,
        "n": 128,
        "phi": 0.88,
        "packings": 4,
        "q_max": 6 * np.pi,
        "classes": ["isotropic", "square", "rectangular"],
    }
    sheared = parse_scene(dict(base, shear={"gamma": 0.05, "d_gamma": 0.01}), source="t.toml")
    plain = parse_scene(dict(base), source="t.toml")
    assert (
        rotated_candidates(sheared) == ("square", "rectangular") and rotated_candidates(plain) == ()
    )
    sc = StressCorrelation(6 * np.pi, 2)
    data = {"q": sc.q, "fields": np.array([sc.field(p) for p in packings])}
    with_rot, without = fit_scene(sheared, data), fit_scene(plain, data)
    assert {"square_rotated", "rectangular_rotated"} <= set(with_rot["candidates"])
    assert not any(c.endswith("_rotated") for c in without["candidates"])
    # the rotated classes contain the axis-aligned ones: never a worse optimum
    fits = with_rot["fits"]
    assert fits["rectangular_rotated"]["deviance"] <= fits["rectangular"]["deviance"] * (1 + 1e-6)
