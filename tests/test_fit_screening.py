"""The screening length ell as a nested fit parameter: the model is the theory layer's
gradient-term correlator, ell = 0 is exactly the unscreened fit, a known ell and the moduli
are recovered from sampled fields, the boundary likelihood-ratio test keeps ell when it is
there and drops it (at the nominal rate) when it is not; summary, report line, scene key."""

import json

import numpy as np
import pytest
from scipy import stats

from vctg_sim.scene.fit import fit_scene
from vctg_sim.scene.report import write_report
from vctg_sim.scene.run import SceneError, parse_scene
from vctg_theory import moduli
from vctg_theory.defaults import SIGNIFICANCE
from vctg_theory.fit import (
    ELL2,
    AngularProfileData,
    ClassSpec,
    K_nu_from_iso,
    fit_correlations,
    fit_joint,
    fit_profile,
    lrt_p_value,
    screening_test,
    select_class,
    synthetic_correlation_data,
    synthetic_response_data,
)
from vctg_theory.fit.spec import screening_envelope
from vctg_theory.sampler import StressFieldSampler
from vctg_theory.screening import gradient_correlator

TWO_PI = 2 * np.pi
ISO2 = dict(lam=1.0, mu=1.0)
ISO3 = dict(lam=2.0, mu=1.0)


# P = 8 < SANDWICH_MIN_PACKINGS: the reported errors are the exact (Fisher) ones; a sandwich
# over 12 packings scatters by ~40 % and would make 3-sigma checks flaky
def data2(ell, seed, grid=16, P=8, nq=7):
    return synthetic_correlation_data(
        moduli("isotropic", 2), ISO2, grid, P, q_max=TWO_PI * nq, seed=seed, ell=ell
    )


def data3(ell, seed, grid=8, P=8, nq=3):
    return synthetic_correlation_data(
        moduli("isotropic", 3), ISO3, grid, P, q_max=TWO_PI * nq, seed=seed, ell=ell
    )


# ----------------------------------------------------------------------------- the model
# (3D cubic kernels cost 12-100 s of sympy: conftest SLOW_CLASSES; the rotation is checked in 2D)
@pytest.mark.parametrize(
    "dim,name,rotated",
    [
        (2, "isotropic", False),
        (2, "rectangular", True),
        (2, "square", False),
        (3, "isotropic", False),
    ],
)
def test_screened_model_is_the_gradient_term_correlator(dim, name, rotated, rng):
    """The fit layer's screened correlator equals the theory layer's (derived from the action)
    and is exactly the unscreened one at ell2 = 0; the Green's function does not see ell."""
    plain, scr = ClassSpec(name, dim, rotated), ClassSpec(name, dim, rotated, screened=True)
    q = rng.normal(size=(20, dim)) * 15
    p = plain.isotropic_start(0.8, 0.3) if not plain.iso else {"K": 0.8, "nu": 0.3}
    if rotated:
        p.update({a: 0.3 + 0.2 * i for i, a in enumerate(plain.angles)})
    assert np.array_equal(scr.correlator(q, {**p, ELL2: 0.0}), plain.correlator(q, p))
    ell = 0.07
    got = scr.correlator(q, {**p, ELL2: ell**2})
    if not rotated:
        ref = gradient_correlator(plain.m, form="projector")(q, ell, **plain.values(p))
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    # the envelope: C (1 + ell^2 q^2) is the unscreened correlator at every q
    np.testing.assert_allclose(
        got * (1 + ell**2 * (q * q).sum(1))[:, None, None],
        plain.correlator(q, p),
        rtol=1e-12,
        atol=1e-14 * np.abs(got).max(),
    )
    assert np.array_equal(scr.green(q, {**p, ELL2: ell**2}), plain.green(q, p))
    assert scr.contains(plain) and not plain.contains(scr) and scr.label.endswith("_screened")


def test_envelope_extends_smoothly_below_zero_and_refuses_past_the_pole():
    q = np.array([[3.0, 4.0]])
    assert screening_envelope(q, 0.0)[0] == 1.0
    assert np.isclose(screening_envelope(q, -1e-3)[0], 1 / (1 - 25e-3))
    with pytest.raises(ValueError, match="ell2"):
        screening_envelope(q, -0.05)


def test_synthetic_fields_carry_the_envelope():
    """Fields drawn with ell have correlator C_0 / (1 + ell^2 q^2): the mean over many fields,
    times the inverse envelope, is the ell = 0 correlator within sampling error."""
    m = moduli("isotropic", 2)
    d0 = synthetic_correlation_data(m, ISO2, 16, 64, q_max=TWO_PI * 6, seed=5)
    d1 = synthetic_correlation_data(m, ISO2, 16, 64, q_max=TWO_PI * 6, seed=5, ell=0.04)
    env = 1 / (1 + 0.04**2 * (d1.q**2).sum(1))
    np.testing.assert_allclose(
        d1.C, d0.C * env[:, None, None], rtol=1e-12, atol=1e-14
    )  # same draws
    with pytest.raises(ValueError, match="ell"):
        synthetic_correlation_data(m, ISO2, 8, 2, ell=-0.1)


# ----------------------------------------------------------------------------- fits
def test_ell_zero_reduces_exactly_to_the_unscreened_fit():
    d = data2(0.0, 1)
    plain = fit_correlations(d, "isotropic")
    held = fit_correlations(d, "isotropic", screened=True, fixed=(ELL2,))
    assert held.params == {**plain.params, ELL2: 0.0}
    assert held.deviance == plain.deviance and held.nfree == plain.nfree
    assert held.stderr == plain.stderr
    assert held.ell["value"] == 0.0 and held.ell["held"]


def test_recover_ell_and_K_in_2d_and_the_test_keeps_ell():
    ell, K_true = 0.03, K_nu_from_iso(1.0, 1.0, 2)[0]
    d = data2(ell, 3)
    sel = select_class(d, ["isotropic"], screening="auto")
    assert sel.chosen == "isotropic_screened"
    best = sel.best
    e = best.ell
    assert abs(e["value"] - ell) < 3 * e["stderr"]
    assert abs(best.params["K"] - K_true) < 3 * best.error("K")
    # the unscreened fit is biased low (the envelope reads as a smaller K)
    plain = sel.fits["isotropic"]
    assert (K_true - plain.params["K"]) > 5 * plain.error("K")
    t = sel.screening_tests[0]
    assert t["p_value"] < 1e-6 and t["df"] == 1


def test_recover_ell_K_nu_in_3d():
    ell = 0.05
    K_true, nu_true = K_nu_from_iso(ISO3["lam"], ISO3["mu"], 3)
    sel = select_class(data3(ell, 3), ["isotropic"], screening="auto")
    assert sel.chosen == "isotropic_screened"
    b = sel.best
    assert abs(b.ell["value"] - ell) < 3 * b.ell["stderr"]
    assert abs(b.params["K"] - K_true) < 3 * b.error("K")
    assert abs(b.params["nu"] - nu_true) < 3 * b.error("nu")


def test_ell_absent_is_dropped_and_bounded_above():
    sel = select_class(data2(0.0, 3), ["isotropic"], screening="auto")
    assert sel.chosen == "isotropic"
    scr = sel.fits["isotropic_screened"]
    assert scr.ell["at_bound"] and scr.ell["ci68"][0] == 0.0 and scr.ell["ci68"][1] > 0
    assert scr.intervals[ELL2]["method"] == "profile likelihood"
    assert sel.screening_summary["kept"] is False


def test_joint_fit_sees_ell_through_the_correlations_only():
    """With the response (which does not depend on ell), ell is still recovered and 2D nu
    identified; a fit of terms without correlations cannot have ell."""
    m = moduli("isotropic", 2)
    d = data2(0.03, 4)
    resp = synthetic_response_data(m, ISO2, rel_noise=0.02, seed=4, n_max=24)
    r = fit_joint(d, resp, "isotropic", screened=True, n_max=24)
    assert abs(r.ell["value"] - 0.03) < 3 * r.ell["stderr"] and r.vary["nu"]
    K_true, nu_true = K_nu_from_iso(1.0, 1.0, 2)
    assert abs(r.params["nu"] - nu_true) < 3 * r.error("nu")
    prof = AngularProfileData(
        np.linspace(-np.pi, np.pi, 9)[:-1], np.ones((8, 3, 3)), np.ones((8, 3, 3)), 4
    )
    with pytest.raises(ValueError, match="screening length"):
        fit_profile(prof, ClassSpec("isotropic", 2, screened=True))


@pytest.mark.slow
def test_boundary_lrt_has_the_nominal_size():
    """Under ell = 0 the statistic is 1/2 chi^2_0 + 1/2 chi^2_1: over 150 seeds about half the
    fits sit at ell2 = 0, and P(p < a) = a for the mixture p-values (the plain chi^2_1 p-value
    would halve the rate at a = 0.2: a 3-sigma difference here); the false-keep rate at
    SIGNIFICANCE is binomially consistent with it."""
    n = 150
    ps, at0 = [], 0
    for seed in range(n):
        d = data2(0.0, 100 + seed, grid=16, P=12, nq=6)
        t = screening_test(
            fit_correlations(d, "isotropic", profile=False),
            fit_correlations(d, "isotropic", screened=True, profile=False),
        )
        ps.append(t["p_value"])
        at0 += t["delta_deviance"] < 0.05
    ps = np.array(ps)
    assert stats.binomtest(at0, n, 0.5).pvalue > 1e-3
    for a in (0.05, 0.2):
        assert stats.binomtest(int(np.sum(ps < a)), n, a).pvalue > 1e-3, (a, np.mean(ps < a))
    assert stats.binomtest(int(np.sum(ps < SIGNIFICANCE)), n, SIGNIFICANCE).pvalue > 1e-3


def test_boundary_p_value_is_the_mixture():
    x = 3.2
    assert lrt_p_value(x, 1, boundary=True) == pytest.approx(0.5 * stats.chi2.sf(x, 1))
    assert lrt_p_value(x, 2, boundary=True) == pytest.approx(
        0.5 * (stats.chi2.sf(x, 1) + stats.chi2.sf(x, 2))
    )
    assert lrt_p_value(0.0, 1, boundary=True) == 1.0 and lrt_p_value(-1e-9, 1, boundary=True) == 1.0
    assert lrt_p_value(x, 1) == pytest.approx(stats.chi2.sf(x, 1))


# ----------------------------------------------------------------------------- schema, scene,
# report
def test_summary_fields_are_added_and_old_ones_kept():
    d = data2(0.03, 2)
    sel = select_class(d, ["isotropic"], screening="auto")
    s = json.loads(json.dumps(sel.summary()))
    old = select_class(d, ["isotropic"]).summary()
    assert s["schema"] == old["schema"] == "vctg.fit/1"
    assert set(old) <= set(s) and set(old["fits"]["isotropic"]) <= set(s["fits"]["isotropic"])
    assert old["fits"]["isotropic"]["screened"] is False and old["fits"]["isotropic"]["ell"] is None
    f = s["fits"]["isotropic_screened"]
    assert f["screened"] and ELL2 in f["params"] and f["ell"]["units"] == "L"
    assert f["ell_lrt"]["p_value"] == s["screening"]["tests"][0]["p_value"] < SIGNIFICANCE
    assert s["screening"]["kept"] and s["screening"]["ell"]["value"] == f["ell"]["value"]
    boundary = [t for t in s["lrt"] if t["large"] == "isotropic_screened"]
    assert boundary[0]["null"] == "1/2 chi2_0 + 1/2 chi2_1"
    assert "Screening length ell (screening = auto): kept" in sel.report()


def _scene_data(ell, P=8, seed=0):
    """A scene's ``data.npz`` arrays (q, per-packing Fourier fields) drawn from the theory."""
    smp = StressFieldSampler(moduli("isotropic", 2), ISO2, 16)
    qf = smp.q.reshape(-1, 2)
    keep = (np.linalg.norm(qf, axis=1) > 0) & (np.linalg.norm(qf, axis=1) <= TWO_PI * 7)
    amp = np.sqrt(screening_envelope(qf[keep], ell**2))[:, None]
    rng = np.random.default_rng(seed)
    fields = np.array([smp.fourier(rng).reshape(-1, 3)[keep] * amp for _ in range(P)])
    return {"q": qf[keep], "fields": fields}


def test_scene_key_validated_and_fit_and_report_carry_ell(tmp_path):
    base = {"dim": 2, "n": 128, "phi": 0.88, "packings": 8, "q_max": TWO_PI * 7}
    assert parse_scene(base).screening == "off"
    with pytest.raises(SceneError, match="'screening' must be one of"):
        parse_scene({**base, "screening": "maybe"})
    with pytest.raises(SceneError, match="'screening'"):
        parse_scene({**base, "screening": True})
    scene = parse_scene({**base, "screening": "auto"}, source="s.toml")
    fitres = fit_scene(scene, _scene_data(0.03))
    assert fitres["selected"] == "isotropic_screened" and fitres["screening"]["kept"]
    stat = {"mean": 1.0, "sem": 0.1}
    summary = {
        "n_packings": 8,
        "shortfall": None,
        "figures": [],
        "ensemble_warnings": [],
        "measurement_warnings": [],
        "ensemble": {
            k: stat
            for k in ("phi", "z_minus_ziso", "pressure", "rattler_fraction", "mean_contact_force")
        },
    }
    write_report(
        tmp_path / "report.md",
        scene,
        summary,
        fitres,
        {},
        {"dir": "ensemble", "not_converged": 0},
    )
    text = (tmp_path / "report.md").read_text()
    line = [ln for ln in text.splitlines() if ln.startswith("Screening length ell")]
    assert len(line) == 1 and "kept for isotropic_screened" in line[0] and "p = " in line[0]
    off = fit_scene(parse_scene(base), _scene_data(0.03))
    assert off["screening"]["mode"] == "off" and "isotropic_screened" not in off["fits"]


def test_bad_input():
    d = data2(0.0, 1)
    with pytest.raises(ValueError, match="screening must be one of"):
        select_class(d, ["isotropic"], screening="yes")
    with pytest.raises(ValueError, match="ell2 must be >= 0"):
        fit_correlations(d, "isotropic", screened=True, init={"K": 1.0, "nu": 0.25, ELL2: -1.0})
    with pytest.raises(ValueError, match="screened must be True or False"):
        ClassSpec("isotropic", 2, screened="auto")


def test_too_few_shells_is_noted_and_the_interval_is_open():
    """Two |q| shells cannot separate K from ell: the fit says so, and the 68 % interval of
    ell has no finite upper end (reported as unbounded, not as a number)."""
    d = synthetic_correlation_data(
        moduli("isotropic", 2), ISO2, 16, 8, q_max=TWO_PI * 1.5, seed=0, ell=0.05
    )
    r = fit_correlations(d, "isotropic", screened=True)
    assert any("2 |q| shell" in n for n in r.notes)
    assert r.ell["ci68"][1] == np.inf and r.summary()["ell"]["ci68"][1] is None
    assert not any(
        "shell" in n for n in fit_correlations(data2(0.05, 0), "isotropic", screened=True).notes
    )
