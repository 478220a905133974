"""Fits of emergent moduli on sampled Gaussian fields: recovery, interval coverage,
model selection rates, nu -> 1/2, response, bootstrap, adapters, bad input."""

import json

import numpy as np
import pytest

from vctg_theory import moduli
from vctg_theory.fit import (
    AngularProfileData,
    ClassSpec,
    CorrelationData,
    K_nu_from_iso,
    PointForceProtocol,
    ResponseData,
    fit_correlations,
    fit_joint,
    fit_profile,
    iso_from_K_nu,
    make_lmfit_model,
    select_class,
    synthetic_correlation_data,
    synthetic_response_data,
)

TWO_PI = 2 * np.pi
ISO2 = dict(lam=1.0, mu=1.0)
RECT2 = dict(L11=3.0, L12=1.0, L22=2.0, L33=2.0)
ISO3 = dict(lam=2.0, mu=1.0)
CUB3 = dict(L11=4.0, L12=1.5, L44=1.0)


def data2(name, vals, seed, grid=16, P=12, nq=6, rotation=None):
    return synthetic_correlation_data(
        moduli(name, 2, rotation=rotation), vals, grid, P, q_max=TWO_PI * nq, seed=seed
    )


def data3(name, vals, seed, grid=8, P=8, nq=3):
    return synthetic_correlation_data(moduli(name, 3), vals, grid, P, q_max=TWO_PI * nq, seed=seed)


# ----------------------------------------------------------------------------- conversions
def test_K_nu_round_trip():
    for dim in (2, 3):
        for lam, mu in ((1.0, 1.0), (3.0, 0.5), (-0.3, 1.0), (1e6, 1.0)):
            K, nu = K_nu_from_iso(lam, mu, dim)
            l2, m2 = iso_from_K_nu(K, nu, dim)
            assert np.isclose(m2, mu, rtol=1e-8) and np.isclose(l2, lam, rtol=1e-6)
    assert np.isclose(K_nu_from_iso(1.0, 1.0, 2)[0], 1 / (2 * (1 - 0.25)))  # K_2D = mu/(2(1-nu))


# ----------------------------------------------------------------------------- recovery
def test_recover_K_2d_isotropic():
    d = data2("isotropic", ISO2, seed=11, grid=32, P=16, nq=8)
    r = fit_correlations(d, "isotropic")
    K0 = K_nu_from_iso(**ISO2, dim=2)[0]
    assert r.success and not r.vary["nu"]
    assert abs(r.params["K"] - K0) < 3 * r.stderr["K"] and abs(r.params["K"] / K0 - 1) < 0.05
    assert r.derived["lam"]["identified"] is False  # lam, mu not identified in 2D
    assert r.error("K", "model") / K0 == pytest.approx(
        1 / np.sqrt(d.select().q.shape[0] * 16), rel=0.15
    )


def test_recover_2d_rectangular_in_the_true_gauge():
    d = data2("rectangular", RECT2, seed=5, grid=32, P=16, nq=8)
    r = fit_correlations(d, "rectangular", init=dict(RECT2))  # gauge L12 held at the truth
    assert not r.vary["L12"] and r.params["L12"] == 1.0
    for k in ("L11", "L22", "L33"):
        assert abs(r.params[k] - RECT2[k]) < 3.5 * r.stderr[k], k


def test_2d_gauge_direction_is_invisible():
    """Two rectangular fits in different gauges give the same correlator and deviance."""
    d = data2("rectangular", RECT2, seed=6)
    a = fit_correlations(d, "rectangular", init=dict(RECT2))
    b = fit_correlations(d, "rectangular", init=dict(RECT2, L12=0.4))
    assert a.deviance == pytest.approx(b.deviance, rel=1e-6, abs=1e-6)
    q = d.q[:20]
    assert np.allclose(
        a.spec.correlator(q, a.params), b.spec.correlator(q, b.params), rtol=1e-5, atol=1e-8
    )


def test_recover_3d_isotropic_lam_mu():
    d = data3("isotropic", ISO3, seed=2, grid=12, P=8, nq=5)
    r = fit_correlations(d, "isotropic")
    lam, mu = r.derived["lam"], r.derived["mu"]
    assert abs(lam["value"] - 2.0) < 3 * lam["stderr"] and abs(mu["value"] - 1.0) < 3 * mu["stderr"]
    assert abs(lam["value"] / 2 - 1) < 0.2 and abs(mu["value"] - 1) < 0.05
    lo, hi = r.intervals["nu"]["ci68"]
    assert lo < r.params["nu"] < hi


def test_recover_3d_cubic():
    d = data3("cubic", CUB3, seed=4, grid=12, P=8, nq=5)
    r = fit_correlations(d, "cubic")
    for k, v in CUB3.items():
        assert abs(r.params[k] - v) < 3.5 * r.stderr[k], k


def test_rotated_axes_recovered():
    d = data2("rectangular", RECT2, seed=8, grid=32, P=16, nq=8, rotation=0.3)
    r = fit_correlations(d, "rectangular", rotated=True, init=dict(RECT2, theta0=0.0))
    assert abs(r.params["theta0"] - 0.3) < 3 * r.stderr["theta0"]
    unrot = fit_correlations(d, "rectangular", init=dict(RECT2))
    assert r.deviance < unrot.deviance - 20


# ----------------------------------------------------------------------------- coverage
@pytest.mark.slow
def test_coverage_2d_K():
    """68 % intervals (model Fisher errors) cover the truth 68 +- 5 % of 200 seeds."""
    K0 = K_nu_from_iso(**ISO2, dim=2)[0]
    hit = hit_s = 0
    for s in range(200):
        r = fit_correlations(data2("isotropic", ISO2, seed=1000 + s), "isotropic", profile=False)
        hit += abs(r.params["K"] - K0) < r.error("K", "model")
        hit_s += abs(r.params["K"] - K0) < r.error("K", "sandwich")
    print(f"coverage 2D K: model {hit / 200:.3f}, sandwich {hit_s / 200:.3f}")
    assert 0.63 <= hit / 200 <= 0.73
    assert 0.60 <= hit_s / 200 <= 0.76  # sandwich from 12 packings is itself noisy


@pytest.mark.slow
def test_coverage_3d_K_nu():
    K0, nu0 = K_nu_from_iso(**ISO3, dim=3)
    n, hK, hn = 100, 0, 0
    for s in range(n):
        r = fit_correlations(
            data3("isotropic", ISO3, seed=2000 + s, grid=8, P=6, nq=3), "isotropic", profile=False
        )
        hK += abs(r.params["K"] - K0) < r.stderr["K"]
        hn += abs(r.params["nu"] - nu0) < r.stderr["nu"]
    rate = (hK + hn) / (2 * n)
    print(f"coverage 3D: K {hK / n:.2f}, nu {hn / n:.2f}, pooled {rate:.3f}")
    assert 0.63 <= rate <= 0.73


# ----------------------------------------------------------------------------- selection
@pytest.mark.slow
def test_selection_2d_rates():
    iso = [select_class(data2("isotropic", ISO2, seed=3000 + s)).chosen for s in range(20)]
    rect = [
        select_class(data2("rectangular", RECT2, seed=3100 + s, grid=24, P=16, nq=8)).chosen
        for s in range(20)
    ]
    r_iso, r_rect = iso.count("isotropic") / 20, rect.count("rectangular") / 20
    print(
        f"selection 2D: isotropic true -> isotropic {r_iso:.2f}; rectangular true -> rectangular "
        f"{r_rect:.2f}"
    )
    assert r_iso >= 0.9 and r_rect >= 0.9
    assert "general" not in iso


@pytest.mark.slow
def test_selection_3d_rates():
    cl = ("isotropic", "cubic", "tetragonal")
    iso = [
        select_class(data3("isotropic", ISO3, seed=4000 + s), classes=cl).chosen for s in range(10)
    ]
    cub = [select_class(data3("cubic", CUB3, seed=4100 + s), classes=cl).chosen for s in range(10)]
    print(
        f"selection 3D: iso -> iso {iso.count('isotropic') / 10:.1f}, cubic -> cubic "
        f"{cub.count('cubic') / 10:.1f}"
    )
    assert iso.count("isotropic") >= 9 and cub.count("cubic") >= 9


def test_selection_rotated_and_evidence_table():
    d = data2("rectangular", RECT2, seed=9, grid=32, P=16, nq=8, rotation=0.35)
    s = select_class(d, rotated=["rectangular"])
    assert s.chosen == "rectangular_rotated"
    assert [r["class"] for r in s.table][:3] == ["isotropic", "square", "rectangular"]
    assert {r["class"] for r in s.table} == {
        "isotropic",
        "square",
        "rectangular",
        "rectangular_rotated",
        "general",
    }
    js = json.loads(json.dumps(s.summary()))
    assert js["selected"] == "rectangular_rotated" and "lrt" in js and len(js["table"]) == 5
    assert js["fits"]["rectangular_rotated"] == s.best.summary()  # one schema
    assert "chosen rectangular_rotated" in s.report()


# ----------------------------------------------------------------------------- nu -> 1/2
def test_nu_half_3d_bound_honest():
    d = data3("isotropic", dict(lam=1e6, mu=1.0), seed=1, grid=8, P=8, nq=3)
    r = fit_correlations(d, "isotropic")
    lo, hi = r.intervals["nu"]["ci68"]
    assert r.success and r.params["nu"] > 0.45
    assert hi == 0.5 and r.intervals["nu"]["at_bound"] and lo < 0.5
    assert r.derived["lam"]["stderr"] is None  # no fake symmetric error on lam
    assert abs(r.derived["mu"]["value"] - 1.0) < 0.15
    js = r.summary()
    assert js["params"]["nu"]["at_bound"] and json.dumps(js)


def test_nu_half_2d_joint():
    m, v = moduli("isotropic", 2), dict(lam=1e6, mu=1.0)
    d = data2("isotropic", v, seed=2)
    rd = synthetic_response_data(m, v, rel_noise=0.02, seed=3, n_max=24)
    r = fit_joint(d, rd, "isotropic", n_max=24)
    lo, hi = r.intervals["nu"]["ci68"]
    assert r.params["nu"] > 0.48 and hi == 0.5 and lo < 0.5


# ----------------------------------------------------------------------------- response, joint
def test_joint_fit_2d_recovers_lam_mu():
    m, v = moduli("isotropic", 2), dict(lam=3.0, mu=1.0)
    d = data2("isotropic", v, seed=12)
    rd = synthetic_response_data(m, v, rel_noise=0.02, seed=13, n_max=24)
    r = fit_joint(d, rd, "isotropic", n_max=24)
    lam, mu = r.derived["lam"], r.derived["mu"]
    assert r.vary["nu"] and lam["identified"]
    assert abs(lam["value"] - 3) < 3 * lam["stderr"] and abs(mu["value"] - 1) < 3 * mu["stderr"]
    assert "response" in r.deviance_parts


def test_joint_fit_2d_rectangular_identifies_L12():
    m = moduli("rectangular", 2)
    d = data2("rectangular", RECT2, seed=14)
    rd = synthetic_response_data(m, RECT2, rel_noise=0.02, seed=15, n_max=24)
    r = fit_joint(d, rd, "rectangular", n_max=24)
    assert r.vary["L12"]
    for k, v in RECT2.items():
        assert abs(r.params[k] - v) < 3.5 * r.stderr[k], k


# ----------------------------------------------------------------------------- errors, bootstrap
def test_bootstrap_and_wls_errors():
    d = data2("isotropic", ISO2, seed=21, grid=32, P=16, nq=8)
    r = fit_correlations(d, "isotropic", bootstrap=40, seed=1)
    assert r.bootstrap["n"] == 40 and r.bootstrap["n_failed"] == 0
    ratio = r.bootstrap["stderr"]["K"] / r.error("K", "model")
    assert 0.6 < ratio < 1.5
    w = fit_correlations(d, "isotropic", objective="wls", weights="model")
    # the 6 components at one q are one random number (rank 1): lmfit's WLS covariance
    # counts them as independent and is too small; the sandwich is not fooled
    assert w.error("K", "sandwich") > 1.8 * w.error("K", "model")
    assert abs(w.params["K"] - r.params["K"]) < 2 * r.error("K", "model")


def test_profile_and_measurement_adapters():
    sc_mod = pytest.importorskip("vctg_sim.observables.stress_correlation")
    from vctg_theory.sampler import StressFieldSampler

    smp = StressFieldSampler(moduli("isotropic", 2), ISO2, 32)
    sc = sc_mod.StressCorrelation(q_max=TWO_PI * 8, dim=2, n_theta=24)
    fields = []
    for s in range(12):
        f = sc_mod.StressField(smp.positions(), smp.cell * smp.real(seed=s).reshape(-1, 3))
        sc.compute(f)
        fields.append(sc.last_field)
    K0 = K_nu_from_iso(**ISO2, dim=2)[0]
    d = CorrelationData.from_measurement(sc)
    assert d.samples is None and d.n_packings == 12
    r = fit_correlations(d, "isotropic")
    assert abs(r.params["K"] - K0) < 3 * r.stderr["K"]
    d2 = CorrelationData.from_fields(sc.q, np.array(fields))
    assert np.allclose(d2.C, d.C) and d2.samples.shape[0] == 12
    prof = AngularProfileData.from_measurement(sc, kind="mean")
    rp = fit_profile(prof, "isotropic")
    assert abs(rp.params["K"] / K0 - 1) < 0.1


def test_lmfit_model_wrapper():
    model, spec = make_lmfit_model("isotropic", 2)
    q = np.array([[1.0, 2.0], [0.5, -1.0]])
    y = model.eval(model.make_params(K=0.5, nu=0.25), q=q)
    assert np.allclose(
        y,
        spec.correlator(q, {"K": 0.5, "nu": 0.25})[
            :, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]
        ].ravel(),
    )


def test_summary_json_and_report():
    r = fit_correlations(data2("isotropic", ISO2, seed=1), "isotropic")
    s = json.loads(json.dumps(r.summary()))
    assert s["class"] == "isotropic" and s["params"]["nu"]["identified"] is False
    assert "not identified" in r.report()


def test_bad_input():
    d = data2("isotropic", ISO2, seed=1)
    with pytest.raises(ValueError):
        CorrelationData(d.q, d.C[:-1], None, 3)  # mismatched shapes
    with pytest.raises(ValueError):
        CorrelationData(d.q[:, :1], d.C, None, 3)
    with pytest.raises(ValueError):
        CorrelationData(d.q, d.C, d.C_err[:, :2], 3)
    with pytest.raises(ValueError):
        fit_correlations(d, "isotropic", q_max=0.0)
    with pytest.raises(ValueError):
        fit_correlations(d, "isotropic", q_max=-1.0)
    with pytest.raises(ValueError):
        fit_correlations(d, "hexagonal")  # unknown in 2D
    with pytest.raises(ValueError):
        fit_correlations(d, "cubic")
    with pytest.raises(ValueError):
        fit_correlations(d, "isotropic", objective="nope")
    with pytest.raises(ValueError):
        fit_correlations(d, ClassSpec("isotropic", 3))  # dimension mismatch
    with pytest.raises(ValueError):
        select_class(d, classes=("isotropic", "cubic"))
    with pytest.raises(ValueError):
        select_class(d, criterion="nope")
    d3 = data3("isotropic", ISO3, seed=1, P=2)
    with pytest.raises(ValueError):
        fit_correlations(d3, "isotropic")  # Whittle needs P >= 3 in 3D
    nos = CorrelationData(d.q, d.C, d.C_err, d.n_packings)
    with pytest.raises(ValueError):
        fit_correlations(nos, "isotropic", bootstrap=5)  # bootstrap needs per-packing data
    with pytest.raises(ValueError):
        ResponseData(np.zeros(4), np.zeros((4, 3)), np.ones((3, 3)), F=1.0)
    with pytest.raises(ValueError):
        fit_joint(
            d,
            synthetic_response_data(
                moduli("isotropic", 3), ISO3, protocol=PointForceProtocol(n_theta=4), n_max=4
            ),
            "isotropic",
        )


def test_joint_fit_offsets_profiled():
    m, v = moduli("isotropic", 2), dict(lam=3.0, mu=1.0)
    d = data2("isotropic", v, seed=12)
    rd = synthetic_response_data(m, v, rel_noise=0.02, seed=13, n_max=24)
    shifted = ResponseData(
        rd.theta, rd.value + np.array([0.5, -1.0, 0.0]), rd.err, rd.F, rd.protocol
    )
    r0 = fit_joint(d, rd, "isotropic", n_max=24, profile=False)
    r = fit_joint(d, shifted, "isotropic", n_max=24, fit_offset=True, profile=False)
    assert r.nfree == r0.nfree + 3
    assert np.allclose(r.response_offsets, [0.5, -1.0, 0.0], atol=0.2)  # noise 0.24 per sector
    assert abs(r.params["nu"] - r0.params["nu"]) < r0.stderr["nu"]


def test_multiplicity_bonferroni_runs_each_of_k_tests_at_alpha_over_k():
    # the selection leaves a class if any of its k tests rejects; run at alpha each, that
    # happens up to k alpha of the time under the class (the 2D N = 256 false-positive
    # excess); Bonferroni runs each at alpha / k.  Deviances are set so that isotropic's
    # tests (vs square, rectangular, general) have p = p_sq, 0.5, 0.5 and nothing else is
    # significant.
    from types import SimpleNamespace

    from scipy import stats

    from vctg_theory.fit import SelectionResult

    names = ["isotropic", "square", "rectangular", "general"]
    specs = [ClassSpec(c, 2) for c in names]
    k = {c: len(s.fit_names) for c, s in zip(names, specs)}

    def result(p_sq, multiplicity):
        dev = {"general": 100.0}
        dev["rectangular"] = dev["general"] + stats.chi2.isf(0.9, k["general"] - k["rectangular"])
        dev["square"] = dev["rectangular"] + stats.chi2.isf(0.9, k["rectangular"] - k["square"])
        dev["isotropic"] = dev["square"] + stats.chi2.isf(p_sq, k["square"] - k["isotropic"])
        fits = {
            c: SimpleNamespace(
                deviance=dev[c], deviance_corrected=dev[c], nfree=k[c], ndata=500, success=True
            )
            for c in names
        }
        return SelectionResult(fits, specs, "lrt", 0.01, multiplicity=multiplicity)

    p_iso = {
        t["large"]: t["p_value"] for t in result(0.005, "none").lrt if t["small"] == "isotropic"
    }
    assert (
        p_iso["square"] == pytest.approx(0.005)
        and min(p_iso["rectangular"], p_iso["general"]) > 0.01
    )
    # between alpha / 3 and alpha: only the uncorrected rule leaves isotropic
    assert result(0.005, "none").chosen == "square"
    sel = result(0.005, "bonferroni")
    assert sel.chosen == "isotropic"
    row = next(r for r in sel.table if r["class"] == "isotropic")
    assert row["tests"] == 3 and row["p_threshold"] == pytest.approx(0.01 / 3)
    assert sel.multiplicity == "bonferroni" and "Bonferroni" in sel.rule
    # below alpha / 3 both leave it
    assert result(0.001, "none").chosen == result(0.001, "bonferroni").chosen == "square"
    with pytest.raises(ValueError, match="multiplicity"):
        result(0.005, "holm")


def test_a_class_nothing_contains_is_adequate_only_if_it_beats_the_rejected_classes_inside_it():
    # 3D candidates isotropic, cubic, hexagonal and rotated hexagonal: nothing contains cubic, so
    # it passes no test vacuously.  With isotropic beaten only by the rotated hexagonal class
    # and cubic fitting exactly as badly as isotropic, the old rule chose cubic; the adequate
    # class is the rotated hexagonal one.  When cubic does beat isotropic, cubic is chosen.
    from types import SimpleNamespace

    from scipy import stats

    from vctg_theory.fit import SelectionResult

    specs = [
        ClassSpec("isotropic", 3),
        ClassSpec("cubic", 3),
        ClassSpec("hexagonal", 3),
        ClassSpec("hexagonal", 3, rotated=True),
    ]
    k = {s.label: len(s.fit_names) for s in specs}
    assert k["hexagonal_rotated"] == k["hexagonal"] + 2  # the axis only (axial class)

    def result(dev_cubic):
        dev = {"hexagonal_rotated": 100.0, "hexagonal": 100.0 + stats.chi2.isf(1e-5, 2)}
        dev["isotropic"] = dev["hexagonal"] + 0.5
        dev["cubic"] = dev_cubic(dev["isotropic"])
        fits = {
            lb: SimpleNamespace(
                deviance=d, deviance_corrected=d, nfree=k[lb], ndata=500, success=True
            )
            for lb, d in dev.items()
        }
        return SelectionResult(fits, specs, "lrt", 0.01)

    sel = result(lambda d_iso: d_iso - 1e-3)
    rows = {r["class"]: r for r in sel.table}
    assert rows["cubic"]["tests"] == 0 and rows["cubic"]["passes"] and not rows["cubic"]["accounts"]
    assert not rows["isotropic"]["passes"] and not rows["hexagonal"]["passes"]
    assert sel.chosen == "hexagonal_rotated" and rows["hexagonal_rotated"]["adequate"]
    assert "beats every rejected class it contains" in sel.rule
    # cubic explains the evidence against isotropic (p = 1e-6 on 1 dof): the smallest adequate
    assert result(lambda d_iso: d_iso - stats.chi2.isf(1e-6, 1)).chosen == "cubic"


def test_the_axial_class_has_no_third_euler_angle():
    # rotations about the hexagonal axis change no Lambda^-1 (transverse isotropy): the
    # rotated hexagonal class has the two axis angles only; a tetragonal one keeps gamma,
    # which does change its Lambda^-1
    from vctg_theory.fit.spec import R_weights, _euler_zyz, voigt_rotation

    w = R_weights(3)
    hexa, tet = ClassSpec("hexagonal", 3, rotated=True), ClassSpec("tetragonal", 3, rotated=True)
    assert (
        hexa.axial and hexa.angles == ["alpha", "beta"] and not tet.axial and "gamma" in tet.angles
    )
    for spec in (hexa, tet):
        p = spec.isotropic_start(1.0, 0.3)
        p.update({nm: 0.1 * (i + 1) for i, nm in enumerate(spec.class_names)})
        p.update(alpha=0.7, beta=-0.4)
        L = spec.m.numeric(**spec.values(p))
        lab = []
        for g in (0.0, 1.1):
            Rv = voigt_rotation(_euler_zyz(0.7, -0.4, g))
            lab.append((Rv @ (L / w[None, :]) @ Rv.T) * w[None, :])
        if spec.axial:
            assert np.allclose(lab[0], lab[1], rtol=0, atol=1e-12)
            assert np.allclose(spec.voigt_matrix(p), lab[1], rtol=0, atol=1e-12)
            assert np.allclose(
                spec.Q(p)[:, 2],
                [np.cos(0.7) * np.sin(-0.4), np.sin(0.7) * np.sin(-0.4), np.cos(-0.4)],
            )
        else:
            assert np.abs(lab[0] - lab[1]).max() > 1e-3


def test_a_rotated_3d_fit_finds_an_axis_in_the_xy_plane_from_its_default_start():
    # synthetic hexagonal fields with the axis rotated to (alpha, beta) = (-2, 1) rad: the old
    # starts (all angles 0, +-0.4: axes within 23 degrees of z) and a 6-axis grid from the
    # isotropic guess both stopped in other optima (674 against 492); the default start -- the
    # general class's fit projected on the rotated class -- reaches the optimum the fit started
    # at the truth reaches, with the axis within 3 degrees
    from vctg_theory.fit.anisotropy import rotate_correlation_data
    from vctg_theory.fit.spec import _euler_zyz

    hexa, rot = ClassSpec("hexagonal", 3), ClassSpec("hexagonal", 3, rotated=True)
    p = hexa.isotropic_start(1.0, 0.3)
    p["L33"] *= 2.5
    p["L55"] *= 0.5
    data = synthetic_correlation_data(
        moduli("hexagonal", 3), hexa.values(p), grid=6, n_samples=8, seed=3, q_max=0.95 * np.pi * 6
    )
    R = _euler_zyz(-2.0, 1.0, 0.0)
    d = rotate_correlation_data(data, R)
    f = fit_correlations(d, rot, profile=False)
    truth = fit_correlations(
        d, rot, init={**p, "alpha": -2.0, "beta": 1.0}, starts=[{}], profile=False
    )
    old = fit_correlations(
        d, rot, starts=[{"alpha": v, "beta": v} for v in (0.0, 0.4, -0.4)], profile=False
    )
    assert f.deviance <= truth.deviance + 1e-6 * truth.deviance
    assert old.deviance > truth.deviance + 50
    assert abs(rot.Q(f.params)[:, 2] @ R[:, 2]) > np.cos(np.radians(3))


def test_projections_rotated_recovers_an_exact_rotated_lambda_and_returns_k_distinct_orientations():
    # an exact rotated hexagonal Lambda^-1: the best projection's axis is within the 400-point
    # grid's spacing (~10 degrees) of the truth and its class parameters near the truth; k = 3
    # orientations come back, pairwise at least 30 degrees apart (sign-blind axes)
    spec = ClassSpec("hexagonal", 3, rotated=True)
    p = spec.isotropic_start(1.0, 0.3)
    p["L33"] *= 2.0
    p.update(alpha=0.3, beta=1.0)
    out = spec.projections_rotated(spec.voigt_matrix(p), k=3)
    assert len(out) == 3
    axes = [spec.Q(o)[:, 2] for o in out]
    assert abs(axes[0] @ spec.Q(p)[:, 2]) > np.cos(np.radians(10))
    for i in range(3):
        for j in range(i):
            assert abs(axes[i] @ axes[j]) < np.cos(np.radians(30))
    assert abs(out[0]["L33"] - p["L33"]) < 0.1 * p["L33"]
