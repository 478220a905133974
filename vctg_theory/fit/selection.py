"""Model selection over symmetry classes: "model no more than a scene needs".

:func:`select_class` fits every candidate class, smallest first; each class starts from the
best fit of the candidates it contains (their ``Lambda^{-1}`` projected on it, an interior
point near it, and an isotropic point -- so a bound-hugging smaller fit never starts the
larger one on the edge of the feasible region).  Containment is a partial order derived
from the classes' parameter spans (:meth:`ClassSpec.contains`): in 3D isotropic is in
cubic and hexagonal, both are in tetragonal, and cubic and hexagonal are not comparable.

Candidates are compared by

* likelihood-ratio tests (``scipy.stats.chi2``) of every candidate against every candidate
  containing it, on Bartlett-corrected deviances (correlation deviance / ``E[dev]/dof`` of
  the complex Wishart at the packing count; without it small ensembles over-reject);
* AIC and BIC.

``criterion='lrt'`` (default) returns the smallest *adequate* candidate: no containing
candidate beats it at level ``alpha`` (it ``passes``), and it beats, at their levels, every
contained candidate that does not pass (it ``accounts`` for the evidence against them --
otherwise a candidate nothing contains, such as 3D cubic beside the rotated hexagonal class,
would pass vacuously and be chosen while fitting no better than the rejected isotropic class
inside it); ``'aic'``/``'bic'`` the minimiser.  A candidate is tested against
every candidate containing it (in 2D with the rotated square and rectangular classes: five
tests of the isotropic class), so ``multiplicity='bonferroni'`` (default) runs each of a
candidate's ``k`` tests at ``alpha / k``: the probability of leaving a true class, the
selection's false-positive rate, is then at most ``alpha`` (Bonferroni; the nested tests
are positively correlated, so it is below).  ``'none'`` tests each at ``alpha``; its
false-positive rate is up to ``k alpha`` (``benchmarks/bench_selection_shear.py`` measures
both on unsheared packings).  :meth:`SelectionResult.summary`
is the ``fit`` entry of ``fit.json``.

The screening length (``screening='auto'``): every class is a candidate with and without
``ell2 = ell^2`` (:class:`ClassSpec` ``screened``), and a screened class contains its
unscreened twin, so the same rule keeps ``ell`` only when the likelihood-ratio test asks for
it.  A test whose larger model adds ``ell2`` has ``ell2 = 0`` on the boundary of its range
under the null: its statistic is ``1/2 chi^2_{df-1} + 1/2 chi^2_df`` (Self & Liang 1987;
``chi^2_0`` a point mass at 0), not ``chi^2_df`` (:func:`lrt_p_value`).  At equal parameter
counts the unscreened candidate counts as the smaller.  ``'on'``: only screened candidates;
``'off'`` (default): none.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Literal

from scipy import stats

from ..defaults import NU_REF, SIGNIFICANCE
from ..fileio import to_jsonable
from ..moduli import NESTED_CLASSES
from ..stats import binomial_rate
from ..voigt import check_dim
from .data import CorrelationData, ResponseData
from .engine import DEFAULT_TOLERANCES, Tolerances
from .fits import fit, general_starts
from .result import PROFILE_RULES, SCHEMA, FitResult, gof_p_value
from .result import aic as aic_of
from .result import bic as bic_of
from .spec import ELL2, ClassSpec, fitter_classes
from .terms import OBJECTIVES, CorrelationTerm, ResponseTerm

__all__ = [
    "select_class",
    "SelectionResult",
    "check_classes",
    "lrt_p_value",
    "screening_test",
    "screening_line",
    "CRITERIA",
    "SCREENING_MODES",
    "MULTIPLICITY",
    "selection_record",
    "detection_rate",
]

CRITERIA = ("lrt", "aic", "bic")
MULTIPLICITY = ("bonferroni", "none")
SCREENING_MODES = ("off", "on", "auto")


def lrt_p_value(delta_deviance: float, df: int, boundary: bool = False) -> float:
    """p-value of a likelihood-ratio statistic ``delta_deviance`` with ``df`` extra parameters;
    ``boundary``: one of them (``ell2``) sits on the boundary of its range under the null ->
    ``1/2 P(chi^2_{df-1} >= x) + 1/2 P(chi^2_df >= x)`` (``chi^2_0``: a point mass at 0)."""
    x = max(float(delta_deviance), 0.0)
    if df <= 0:
        return float("nan")
    if not boundary:
        return float(stats.chi2.sf(x, df))
    low = (1.0 if x <= 0 else 0.0) if df == 1 else float(stats.chi2.sf(x, df - 1))
    return 0.5 * low + 0.5 * float(stats.chi2.sf(x, df))


def screening_test(unscreened: FitResult, screened: FitResult) -> dict:
    """The likelihood-ratio test of ``ell = 0`` for one class: ``{class, screened_class,
    delta_deviance, df, p_value, null, ell}`` on Bartlett-corrected deviances."""
    if not screened.spec.screened or unscreened.spec.label != screened.spec.unscreened().label:
        raise ValueError(
            f"screening_test: {screened.name} is not the screened twin of {unscreened.name}"
        )
    dd = unscreened.deviance_corrected - screened.deviance_corrected
    df = screened.nfree - unscreened.nfree
    return {
        "class": unscreened.name,
        "screened_class": screened.name,
        "delta_deviance": float(dd),
        "df": int(df),
        "p_value": lrt_p_value(dd, df, boundary=True),
        "null": "1/2 chi2_0 + 1/2 chi2_1",
        "ell": screened.ell,
    }


def check_classes(classes: Sequence[str], dim: int) -> list[str]:
    """Validate candidate class names for ``dim`` D against the classes the fitter supports;
    returns the canonical names sorted by size (number of parameters).  Raises ValueError
    naming the offending entry."""
    dim = check_dim(dim)
    supported = fitter_classes(dim)
    if isinstance(classes, str) or not classes:
        raise ValueError(f"classes must be a non-empty list of class names, got {classes!r}")
    out = []
    for c in classes:
        if not isinstance(c, str):
            raise ValueError(f"classes: entries must be class names (str), got {c!r}")
        if c not in supported:
            raise ValueError(
                f"classes: {c!r} is not a class the {dim}D fitter supports; "
                f"supported: {list(supported)}"
            )
        if c in out:
            raise ValueError(f"classes: {c!r} is listed twice")
        out.append(c)
    return sorted(out, key=lambda c: (len(ClassSpec(c, dim).fit_names), supported.index(c)))


class SelectionResult:
    """``chosen`` (label), ``fits`` {label: :class:`FitResult`}, ``table`` (one row per
    candidate), ``lrt`` (pairwise tests), ``chosen_by`` (per criterion), ``criterion``,
    ``alpha``, ``multiplicity`` (``'bonferroni'``: a candidate's ``k`` tests each at
    ``alpha / k``; ``'none'``: at ``alpha``), ``screening`` (mode), ``screening_tests``
    (:func:`screening_test` per class fitted both ways); ``summary()`` (the ``fit.json``
    schema), ``report()``."""

    def __init__(
        self,
        fits: dict[str, FitResult],
        specs: list[ClassSpec],
        criterion: str,
        alpha: float,
        timing: Mapping[str, float] | None = None,
        screening: str = "off",
        multiplicity: str = "bonferroni",
    ):
        if multiplicity not in MULTIPLICITY:
            raise ValueError(f"multiplicity must be one of {MULTIPLICITY}, got {multiplicity!r}")
        self.fits, self.specs, self.criterion, self.alpha = fits, specs, criterion, alpha
        self.screening, self.multiplicity = screening, multiplicity
        self.timing = dict(timing or {})
        labels = [s.label for s in specs]
        self.lrt = []
        for small in specs:
            for big in specs:
                if big.contains(small):
                    fs, fb = fits[small.label], fits[big.label]
                    dd = fs.deviance_corrected - fb.deviance_corrected
                    df = fb.nfree - fs.nfree
                    boundary = big.screened and not small.screened
                    self.lrt.append(
                        {
                            "small": small.label,
                            "large": big.label,
                            "delta_deviance": float(dd),
                            "df": int(df),
                            "p_value": lrt_p_value(dd, df, boundary),
                            "null": (
                                f"1/2 chi2_{df - 1} + 1/2 chi2_{df}" if boundary else f"chi2_{df}"
                            ),
                        }
                    )
        self.screening_tests = [
            screening_test(fits[s.unscreened().label], fits[s.label])
            for s in specs
            if s.screened and s.unscreened().label in fits
        ]
        # the one definition of result.py (also each fit entry's aic / bic)
        aic = {lb: aic_of(fits[lb].deviance_corrected, fits[lb].nfree) for lb in labels}
        bic = {
            lb: bic_of(fits[lb].deviance_corrected, fits[lb].nfree, fits[lb].ndata) for lb in labels
        }
        size = lambda lb: (fits[lb].nfree, labels.index(lb))
        self.chosen_by = {
            "aic": min(labels, key=lambda lb: (aic[lb],) + size(lb)),
            "bic": min(labels, key=lambda lb: (bic[lb],) + size(lb)),
        }
        n_tests = {
            lb: sum(1 for t in self.lrt if t["small"] == lb and t["df"] > 0) for lb in labels
        }
        # each of a candidate's tests at alpha / k: its family-wise error (leaving it when true) <=
        # alpha
        self.p_threshold = {
            lb: alpha / max(n_tests[lb], 1) if multiplicity == "bonferroni" else alpha
            for lb in labels
        }
        passes = {
            lb: all(
                t["p_value"] >= self.p_threshold[lb]
                for t in self.lrt
                if t["small"] == lb and t["df"] > 0
            )
            for lb in labels
        }
        # a class must also account for the evidence against every class it contains: a
        # candidate that nothing contains (3D cubic beside rotated hexagonal) passes no test
        # vacuously, and without this it would be chosen while fitting no better than the
        # rejected isotropic class inside it
        accounts = {
            lb: all(
                t["p_value"] < self.p_threshold[t["small"]]
                for t in self.lrt
                if t["large"] == lb and t["df"] > 0 and not passes[t["small"]]
            )
            for lb in labels
        }
        adequate = {lb: passes[lb] and accounts[lb] for lb in labels}
        ok = [lb for lb in labels if adequate[lb]]
        self.chosen_by["lrt"] = min(ok, key=size) if ok else max(labels, key=size)
        self.chosen = self.chosen_by[criterion]
        self.table = []
        for lb in labels:
            f = fits[lb]
            dof = f.ndata - f.nfree
            tests = [t for t in self.lrt if t["small"] == lb]
            self.table.append(
                {
                    "class": lb,
                    "nfree": int(f.nfree),
                    "deviance": float(f.deviance),
                    "deviance_corrected": float(f.deviance_corrected),
                    "ndata": int(f.ndata),
                    "dof": int(dof),
                    "deviance_per_dof": float(f.deviance_corrected / dof) if dof > 0 else None,
                    "gof_p_value": gof_p_value(f.deviance_corrected, f.ndata, f.nfree),
                    "aic": float(aic[lb]),
                    "bic": float(bic[lb]),
                    "delta_aic": float(aic[lb] - min(aic.values())),
                    "delta_bic": float(bic[lb] - min(bic.values())),
                    "min_p_vs_larger": float(
                        min((t["p_value"] for t in tests), default=float("nan"))
                    ),
                    "tests": int(n_tests[lb]),
                    "p_threshold": float(self.p_threshold[lb]),
                    "passes": bool(passes[lb]),
                    "accounts": bool(accounts[lb]),
                    "adequate": bool(adequate[lb]),
                    "success": bool(f.success),
                }
            )

    @property
    def best(self) -> FitResult:
        return self.fits[self.chosen]

    @property
    def screening_summary(self) -> dict:
        """``{mode, kept, ell, tests}``: whether the selected class carries ``ell`` and its
        value (units L), and the ``ell = 0`` test of every class fitted both ways."""
        best = self.best
        return {
            "mode": self.screening,
            "kept": bool(best.spec.screened),
            "ell": best.ell,
            "tests": self.screening_tests,
        }

    @property
    def rule(self) -> str:
        if self.criterion == "lrt":
            level = (
                f"p < {self.alpha} / k (Bonferroni over a class's k tests: false-positive rate "
                f"<= {self.alpha})"
                if self.multiplicity == "bonferroni"
                else f"p < {self.alpha} per test"
            )
            return (
                f"smallest class that no containing candidate beats in a likelihood-ratio test at "
                f"{level} and that beats every rejected class it contains "
                f"(Bartlett-corrected deviance = -2 log L)"
            )
        return f"minimum {self.criterion.upper()} (Bartlett-corrected deviance)"

    def summary(self) -> dict:
        """The ``fit`` entry of ``fit.json``: selection, evidence and every class fit's
        :meth:`FitResult.summary`."""
        fits = {lb: f.summary() for lb, f in self.fits.items()}
        for t in self.screening_tests:
            fits[t["screened_class"]]["ell_lrt"] = {
                k: t[k] for k in ("class", "delta_deviance", "df", "p_value", "null")
            }
        return to_jsonable(
            {
                "schema": SCHEMA,
                "selected": self.chosen,
                "criterion": self.criterion,
                "alpha": self.alpha,
                "multiplicity": self.multiplicity,
                "rule": self.rule,
                "chosen_by": dict(self.chosen_by),
                "candidates": [s.label for s in self.specs],
                "table": self.table,
                "lrt": self.lrt,
                "screening": self.screening_summary,
                "fits": fits,
                "timing_s": self.timing,
            }
        )

    def screening_line(self) -> str:
        """One line on the screening length (:func:`screening_line` of the summary)."""
        return screening_line(to_jsonable(self.screening_summary), self.chosen)

    def report(self) -> str:
        lines = [
            f"Model selection ({self.criterion}, alpha = {self.alpha}, {self.multiplicity}): "
            f"chosen {self.chosen}  "
            f"[AIC: {self.chosen_by['aic']}, BIC: {self.chosen_by['bic']}, LRT: "
            f"{self.chosen_by['lrt']}]",
            f"  {'class':24s} {'k':>3s} {'deviance':>11s} {'dAIC':>8s} {'dBIC':>8s} "
            f"{'min p (vs larger)':>18s}"
            f" {'p threshold':>12s}",
        ]
        for r in self.table:
            p = r["min_p_vs_larger"]
            thr = f"{r['p_threshold']:.3g}" if r["tests"] else "—"
            lines.append(
                f"  {r['class']:24s} {r['nfree']:3d} {r['deviance']:11.4g} {r['delta_aic']:8.3g} "
                f"{r['delta_bic']:8.3g} {('—' if not math.isfinite(p) else f'{p:.3g}'):>18s} "
                f"{thr:>12s}"
            )
        if self.screening != "off":
            lines.append(self.screening_line())
        lines += ["", self.best.report()]
        return "\n".join(lines)


def screening_line(screening: dict, selected: str) -> str:
    """One line on the screening length from the summary's ``screening`` block and the
    selected label: mode, kept or dropped, ``ell`` (units L) and the ``ell = 0`` test's p."""
    mode = screening["mode"]
    if mode == "off":
        return "Screening length ell: not fitted (screening = off)."
    t = next((u for u in screening["tests"] if selected in (u["class"], u["screened_class"])), None)
    e = screening["ell"] if screening["kept"] else (t["ell"] if t else None)
    end = lambda x: (
        "unbounded" if x is None or not math.isfinite(x) else f"{x:.3g}"
    )  # JSON: inf -> null
    val = (
        "—"
        if e is None
        else (
            f"{e['value']:.4g}"
            + (f" ± {e['stderr']:.2g}" if e["stderr"] else "")
            + (f" (68 %: {end(e['ci68'][0])} to {end(e['ci68'][1])})" if e["ci68"] else "")
        )
    )
    verdict = "kept" if screening["kept"] else "dropped"
    p = (
        ""
        if t is None
        else f"; likelihood-ratio test of ell = 0: p = {t['p_value']:.3g} (null {t['null']})"
    )
    return f"Screening length ell (screening = {mode}): {verdict} for {selected}; ell = {val} L{p}."


def select_class(
    data: CorrelationData,
    classes: Iterable[str] | None = None,
    q_max: float | None = None,
    response: ResponseData | None = None,
    criterion: Literal["lrt", "aic", "bic"] = "lrt",
    alpha: float = SIGNIFICANCE,
    rotated: Iterable[str] = (),
    objective: Literal["whittle", "wls"] = "whittle",
    weights: Literal["model", "data"] = "model",
    nu_ref: float = NU_REF,
    profile: Literal["auto"] | bool = "auto",
    n_max: int | None = None,
    fit_offset: bool = False,
    bootstrap: int = 0,
    seed: int | None = 0,
    tolerances: Tolerances = DEFAULT_TOLERANCES,
    screening: Literal["off", "on", "auto"] = "off",
    multiplicity: Literal["bonferroni", "none"] = "bonferroni",
) -> SelectionResult:
    """Fit the candidate ``classes`` (default ``NESTED_CLASSES[dim]``; any the fitter
    supports, :func:`check_classes`) and pick the smallest supported one.  ``rotated``: class
    names also fitted in rotated axes.  ``response``: joint correlation + response fits (2D:
    identifies the gauge direction).  ``bootstrap``: resamples over packings for the chosen
    class (its fit is redone with them).  ``screening``: ``'off'`` (no screening length),
    ``'on'`` (every class with ``ell``), ``'auto'`` (both; ``ell`` kept only when the
    likelihood-ratio test at ``alpha`` asks for it).  ``multiplicity``: ``'bonferroni'``
    (default; a candidate's ``k`` tests each at ``alpha / k``, so the selection's
    false-positive rate is <= ``alpha``) or ``'none'`` (each at ``alpha``)."""
    if not isinstance(data, CorrelationData):
        raise ValueError(f"data must be a CorrelationData, got {type(data).__name__}")
    if response is not None and not isinstance(response, ResponseData):
        raise ValueError(f"response must be a ResponseData or None, got {type(response).__name__}")
    dim = check_dim(data.dim)
    names = check_classes(list(classes) if classes is not None else list(NESTED_CLASSES[dim]), dim)
    rot = check_classes(list(rotated), dim) if rotated else []
    if "isotropic" in rot:
        raise ValueError("rotated: the isotropic class has no axes to rotate")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if not (isinstance(alpha, (int, float)) and 0 < alpha < 1):
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if profile not in PROFILE_RULES:
        raise ValueError(f"profile must be one of {PROFILE_RULES}, got {profile!r}")
    if screening not in SCREENING_MODES:
        raise ValueError(f"screening must be one of {SCREENING_MODES}, got {screening!r}")
    if multiplicity not in MULTIPLICITY:
        raise ValueError(f"multiplicity must be one of {MULTIPLICITY}, got {multiplicity!r}")
    t0 = time.perf_counter()
    terms = [CorrelationTerm(data, q_max, objective, weights)]
    if response is not None:
        terms.append(ResponseTerm(response, n_max, fit_offset))
    K_guess = terms[0].amplitude_guess()
    variants = {"off": (False,), "on": (True,), "auto": (False, True)}[screening]
    specs = [ClassSpec(c, dim, False, scr) for c in names for scr in variants] + [
        ClassSpec(c, dim, True, scr) for c in rot if c != "general" for scr in variants
    ]
    specs.sort(key=lambda s: (len(s.fit_names), s.rotated, s.screened))
    fits, general = {}, {}
    for spec in specs:
        inner = [fits[s.label] for s in specs if s.label in fits and spec.contains(s)]
        base = min(inner, key=lambda f: f.deviance) if inner else None
        init = None if base is None else spec.starts_from(base.voigt_matrix, K_guess, nu_ref)
        if init and base.spec.screened:  # carry the contained fit's length
            init = [{**p, ELL2: base.params[ELL2]} for p in init]
        twin = fits.get(spec.unscreened().label) if spec.screened else None
        if init and twin is not None and twin is not base:  # nested in its twin at ell = 0 too
            init.append({**twin.params, ELL2: 0.0})
        starts = None
        if spec.rotated:
            # the contained fits' Lambda in their own axes, and the general class's fit projected
            # over all orientations (:func:`general_starts`; fitted once).  A grid of orientations
            # on the contained fits as well gains little deviance on sheared 3D data at many
            # times the cost
            key = spec.screened
            if key not in general:
                general[key] = fit(
                    ClassSpec("general", dim, False, spec.screened),
                    terms,
                    profile=False,
                    nu_ref=nu_ref,
                    tolerances=tolerances,
                )
            init = list(init or [])  # starts_from's points are in their own axes (angles 0)
            init.extend(
                general_starts(
                    spec, terms, nu_ref=nu_ref, tolerances=tolerances, general=general[key]
                )
            )
            starts = [{}]
        f = fit(
            spec,
            terms,
            init=init or None,
            starts=starts,
            profile=profile,
            nu_ref=nu_ref,
            tolerances=tolerances,
        )
        if base is not None and f.deviance > base.deviance + 1e-6 * abs(base.deviance):
            f.notes.append(
                f"deviance {f.deviance:.6g} above the contained class {base.name} "
                f"({base.deviance:.6g}): the optimiser did not reach the nested optimum"
            )
        fits[spec.label] = f
    timing = {"fits": time.perf_counter() - t0}
    sel = SelectionResult(fits, specs, criterion, alpha, timing, screening, multiplicity)
    if bootstrap:
        best = sel.best
        t = time.perf_counter()
        fits[sel.chosen] = fit(
            best.spec,
            terms,
            init=dict(best.params),
            starts=[{}],
            profile=profile,
            bootstrap=bootstrap,
            seed=seed,
            nu_ref=nu_ref,
            tolerances=tolerances,
        )
        sel.timing["bootstrap"] = time.perf_counter() - t
    return sel


def selection_record(
    data: CorrelationData,
    q_max: float | None,
    classes: Iterable[str],
    rotated: Iterable[str] = (),
    alpha: float = SIGNIFICANCE,
) -> dict:
    """:func:`select_class` on ``data`` (``classes``, ``rotated``, ``q_max``, ``alpha``) as a
    JSON-ready record: ``chosen``, ``chosen_by`` (per criterion), ``p_iso_min`` (the
    isotropic class's smallest test p-value), ``p_iso_vs_rect_rot`` (its test against the
    rotated rectangular class, None without it), ``p_iso_threshold`` (its Bonferroni
    threshold), ``multiplicity``, ``lrt`` (every test) and ``time_s`` (the fits' wall time)."""
    sel = select_class(data, classes=list(classes), q_max=q_max, rotated=rotated, alpha=alpha)
    p_iso = min((t["p_value"] for t in sel.lrt if t["small"] == "isotropic"), default=math.nan)
    p_rect = next(
        (
            t["p_value"]
            for t in sel.lrt
            if t["small"] == "isotropic" and t["large"] == "rectangular_rotated"
        ),
        None,
    )
    thr = next(r["p_threshold"] for r in sel.table if r["class"] == "isotropic")
    return {
        "chosen": sel.chosen,
        "chosen_by": dict(sel.chosen_by),
        "p_iso_min": p_iso,
        "p_iso_vs_rect_rot": p_rect,
        "p_iso_threshold": thr,
        "multiplicity": sel.multiplicity,
        "lrt": sel.lrt,
        "time_s": sel.timing["fits"],
    }


def detection_rate(chosen: list, null: str = "isotropic") -> dict:
    """How often a selection chose anything but ``null`` over ensembles: ``detected``,
    ``ensembles``, ``rate`` with its binomial error and Wilson 68 % interval
    (:func:`vctg_theory.stats.binomial_rate`), and the count of each class ``chosen``."""
    k, m = sum(c != null for c in chosen), len(chosen)
    return {
        "detected": k,
        "ensembles": m,
        **binomial_rate(k, m),
        "chosen": {c: chosen.count(c) for c in sorted(set(chosen))},
    }
