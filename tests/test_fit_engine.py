"""The fit engine where fits fail: infeasible points, bound-hugging start points, nested
classes that are a partial order, warnings inside the objective."""

import types
import warnings

import numpy as np
import pytest

from vctg_theory import moduli
from vctg_theory.fit import (
    ClassSpec,
    CorrelationTerm,
    FitError,
    fit,
    fit_correlations,
    minimize,
    select_class,
    synthetic_correlation_data,
)
from vctg_theory.fit.engine import PENALTY, Objective, Tolerances
from vctg_theory.fit.spec import START_MAX_COND

TWO_PI = 2 * np.pi


def _data3(name, vals, seed=1, P=8):
    return synthetic_correlation_data(moduli(name, 3), vals, 8, P, q_max=TWO_PI * 3, seed=seed)


def test_containment_is_the_partial_order_of_the_classes():
    S = {
        c: ClassSpec(c, 3)
        for c in ("isotropic", "cubic", "hexagonal", "tetragonal", "orthorhombic", "general")
    }
    assert S["cubic"].contains(S["isotropic"]) and S["hexagonal"].contains(S["isotropic"])
    assert S["tetragonal"].contains(S["cubic"]) and S["tetragonal"].contains(S["hexagonal"])
    assert not S["cubic"].contains(S["hexagonal"]) and not S["hexagonal"].contains(S["cubic"])
    assert not S["isotropic"].contains(S["cubic"]) and not S["cubic"].contains(S["cubic"])
    assert S["orthorhombic"].contains(S["tetragonal"]) and S["general"].contains(S["orthorhombic"])
    rot = ClassSpec("cubic", 3, rotated=True)
    assert rot.contains(S["cubic"]) and rot.contains(S["isotropic"]) and S["general"].contains(rot)
    assert not S["tetragonal"].contains(rot)  # a rotated class is in no fixed-axes one
    two = {c: ClassSpec(c, 2) for c in ("isotropic", "square", "rectangular", "general")}
    assert two["rectangular"].contains(two["square"]) and two["general"].contains(
        two["rectangular"]
    )


def test_infeasible_point_is_a_rejected_step_of_the_right_length():
    """The objective's length is fixed: an infeasible first evaluation must not set it."""
    d = _data3("cubic", dict(L11=4.0, L12=1.5, L44=1.0))
    spec = ClassSpec("cubic", 3)
    obj = Objective(spec, [CorrelationTerm(d)])
    bad = spec.parameters(
        {"L11": 1.0, "L12": 3.0, "L44": 1.0}
    )  # L11 - L12 < 0: not positive definite
    good = spec.parameters({"L11": 4.0, "L12": 1.5, "L44": 1.0})
    r_bad, r_good = obj(bad), obj(good)
    assert r_bad.shape == r_good.shape == (obj.n_residuals,)
    assert np.all(r_bad == PENALTY) and np.all(np.isfinite(r_good)) and obj.rejected == 1
    assert obj.n_residuals == d.select().q.shape[0] * 3  # one per transverse eigenvalue
    assert obj.ndata == d.select().q.shape[0] * 9  # real dof of a 3x3 Hermitian per q


def test_no_feasible_start_is_a_clear_error():
    d = _data3("cubic", dict(L11=4.0, L12=1.5, L44=1.0))
    spec = ClassSpec("cubic", 3)
    with pytest.raises(FitError, match="no feasible start point for class cubic"):
        minimize(spec, [CorrelationTerm(d)], [{"L11": 1.0, "L12": 3.0, "L44": 1.0}])


def test_infeasible_start_is_skipped_and_recorded():
    d = _data3("cubic", dict(L11=4.0, L12=1.5, L44=1.0))
    spec = ClassSpec("cubic", 3)
    opt = minimize(
        spec,
        [CorrelationTerm(d)],
        [{"L11": 1.0, "L12": 3.0, "L44": 1.0}, {"L11": 4.0, "L12": 1.0, "L44": 1.0}],
    )
    assert opt.start == 1 and opt.start_deviances[0] is None
    assert any("start 0" in n and "infeasible" in n for n in opt.notes)


def test_starts_from_a_bound_hugging_isotropic_fit_are_interior():
    """nu at 1/2 makes lam ~ 1e9 mu: the projected start would sit on the feasible edge."""
    iso = ClassSpec("isotropic", 3)
    L = iso.voigt_matrix({"K": 1.0, "nu": 0.5})
    for name in ("cubic", "hexagonal", "tetragonal"):
        spec = ClassSpec(name, 3)
        starts = spec.starts_from(L, K_guess=1.0)
        assert starts, name
        for st in starts:
            W = spec.m.effective_compliance(**spec.values(st))
            assert np.linalg.cond(W) <= START_MAX_COND * 1.01, (name, st)


@pytest.mark.slow
def test_3d_multi_class_selection_near_incompressibility():
    """Isotropic data with nu -> 1/2 and the candidates of a 3D scene: every nested fit runs
    from a feasible start, deviances never rise along containment, isotropic is chosen."""
    d = _data3("isotropic", dict(lam=1e6, mu=1.0), seed=3)
    sel = select_class(d, classes=["isotropic", "cubic", "hexagonal", "tetragonal"])
    assert set(sel.fits) == {"isotropic", "cubic", "hexagonal", "tetragonal"}
    assert sel.fits["isotropic"].params["nu"] > 0.45
    for small, big in (
        ("isotropic", "cubic"),
        ("isotropic", "hexagonal"),
        ("cubic", "tetragonal"),
        ("hexagonal", "tetragonal"),
    ):
        assert sel.fits[big].deviance <= sel.fits[small].deviance * (1 + 1e-6), (small, big)
    assert sel.chosen == "isotropic"
    assert all(f.success for f in sel.fits.values())
    assert not any(t["small"] == "cubic" and t["large"] == "hexagonal" for t in sel.lrt)


class _WarningTerm(CorrelationTerm):
    """A correlation term whose residual warns (as a kernel losing digits would)."""

    def residual(self, spec, p):
        warnings.warn("digits lost in the model", RuntimeWarning)
        return super().residual(spec, p)


def test_warnings_in_the_objective_are_recorded_not_lost():
    d = synthetic_correlation_data(
        moduli("isotropic", 2), dict(lam=1.0, mu=1.0), 16, 8, q_max=TWO_PI * 4, seed=2
    )
    with warnings.catch_warnings(record=True) as outside:
        warnings.simplefilter("always")
        r = fit(ClassSpec("isotropic", 2), [_WarningTerm(d)])
    assert not outside  # recorded inside, not leaked
    lines = r.summary()["warnings"]
    assert len(lines) == 1 and lines[0].startswith("RuntimeWarning: digits lost in the model (x")
    assert "warning: RuntimeWarning" in r.report()


def test_refit_started_on_the_nu_bound_leaves_it():
    """A refit from an optimum at nu = 1/2 (the budget's protocol refit of a mean-subtracted
    fit) used to stay there: lmfit's bound transform has zero slope on the bound.  Started on
    the bound, the fit must reach the optimum a start in the interior reaches."""
    data = _data3("isotropic", dict(lam=1.5, mu=1.0), seed=4)  # nu = 0.3
    spec = ClassSpec("isotropic", 3)
    term = CorrelationTerm(data, None, "whittle")
    inner = fit(spec, [term], init={"K": 1.0, "nu": 0.2}, starts=[{}], profile=False)
    edge = fit(spec, [term], init={"K": inner.params["K"], "nu": 0.5}, starts=[{}], profile=False)
    assert 0.2 < inner.params["nu"] < 0.4
    assert abs(edge.params["nu"] - inner.params["nu"]) < 1e-4
    held = fit(spec, [term], init={"K": 1.0, "nu": 0.5}, starts=[{}], fixed=("nu",), profile=False)
    assert held.params["nu"] == 0.5  # a held nu stays where it is put


def test_a_start_that_stalls_far_above_the_best_is_reported():
    """Best-of-starts keeps the best; a start cut off by the evaluation limit far from the
    optimum (here 8 evaluations from L44 x 100) must appear in the notes, and an ordinary
    spread of starts must not."""
    d = _data3("cubic", dict(L11=4.0, L12=1.5, L44=1.0))
    spec = ClassSpec("cubic", 3)
    truth = {"L11": 4.0, "L12": 1.5, "L44": 1.0}
    tol = Tolerances(max_nfev=8)
    opt = minimize(
        spec, [CorrelationTerm(d)], [truth, {"L11": 4.0, "L12": 1.5, "L44": 100.0}], tolerances=tol
    )
    assert opt.start == 0 and opt.start_deviances[1] > 2 * opt.deviance
    assert any("stalled far above" in n and "start 1" in n for n in opt.notes)
    near = minimize(spec, [CorrelationTerm(d)], [truth, {"L11": 4.2, "L12": 1.5, "L44": 1.05}])
    assert not any("stalled" in n for n in near.notes)


def test_a_non_dict_mapping_is_one_init_point():
    # init is typed Mapping | Sequence[Mapping]: a read-only mapping (here a FitResult's
    # params behind a MappingProxyType) is one start point, as a dict is -- it was taken for
    # a list of start points and failed on its keys
    data = synthetic_correlation_data(
        moduli("isotropic", 2), {"lam": 1.0, "mu": 1.0}, 8, 4, q_max=TWO_PI * 3, seed=3
    )
    first = fit_correlations(data, "isotropic", profile=False)
    start = dict(first.params)
    by_dict = fit_correlations(data, "isotropic", init=start, starts=[{}], profile=False)
    by_proxy = fit_correlations(
        data, "isotropic", init=types.MappingProxyType(start), starts=[{}], profile=False
    )
    assert by_proxy.params == by_dict.params
