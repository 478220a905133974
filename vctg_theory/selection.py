"""Model selection over nested symmetry classes: "model no more than a scene needs".

:func:`select_class` fits a nested chain of classes (default ``NESTED_CLASSES[dim]``,
isotropic first), each initialised at the previous class's best fit (so the deviance can
only go down along the chain), optionally plus classes in rotated axes (sheared
packings), and compares them by

* likelihood-ratio tests (``scipy.stats.chi2``; deviances are ``-2 log L`` of the Whittle
  objective, plus the response chi^2 for joint fits) of every candidate against every
  larger candidate containing it,
* AIC and BIC,

all on Bartlett-corrected deviances (correlation deviance / ``E[dev]/dof`` of the complex
Wishart at the packing count: 2D ~1 + 1/(6P), 3D P = 8: 1.14), without which small
ensembles over-reject the smaller class.

``criterion='lrt'`` (default) returns the smallest candidate that no containing candidate
beats at level ``alpha``; ``'aic'``/``'bic'`` the minimiser.  The evidence table has one
row per candidate.  Rotated classes: ``X ⊂ X_rotated ⊂ general``.
"""
from __future__ import annotations

import json
import math

import numpy as np
from scipy import stats

from .fit import ClassSpec, CorrelationData, ResponseData, fit_correlations, fit_joint
from .moduli import NESTED_CLASSES
from .voigt import check_dim

__all__ = ["select_class", "SelectionResult"]


def _contains(big, small, chain):
    """True when candidate ``big`` (name, rotated) contains ``small``."""
    (bn, br), (sn, sr) = big, small
    if big == small:
        return False
    if bn == "general":
        return True
    ib, is_ = chain.index(bn), chain.index(sn)
    return ib >= is_ and (br or not sr)


class SelectionResult:
    """``chosen`` (label), ``fits`` {label: FitResult}, ``table`` (list of row dicts),
    ``lrt`` (list of pairwise tests), ``criterion``, ``alpha``; ``summary()``, ``report()``."""

    def __init__(self, fits, order, chain, criterion, alpha):
        self.fits, self.order, self.criterion, self.alpha = fits, order, criterion, alpha
        self.lrt = []
        for i, s in enumerate(order):
            for b in order:
                if _contains(b, s, chain):
                    fs, fb = fits[_label(s)], fits[_label(b)]
                    dd = fs.deviance_corrected - fb.deviance_corrected
                    df = fb.nfree - fs.nfree
                    p = float(stats.chi2.sf(max(dd, 0.0), df)) if df > 0 else float("nan")
                    self.lrt.append({"small": _label(s), "large": _label(b), "delta_deviance": float(dd),
                                     "df": int(df), "p_value": p})
        labels = [_label(c) for c in order]
        aic = {l: fits[l].deviance_corrected + 2 * fits[l].nfree for l in labels}
        bic = {l: fits[l].deviance_corrected + fits[l].nfree * math.log(fits[l].ndata) for l in labels}
        self.chosen_by = {"aic": min(labels, key=lambda l: (aic[l], fits[l].nfree)),
                          "bic": min(labels, key=lambda l: (bic[l], fits[l].nfree))}
        ok = []
        for l in labels:
            tests = [t for t in self.lrt if t["small"] == l and t["df"] > 0]
            if all(t["p_value"] >= alpha for t in tests):
                ok.append(l)
        self.chosen_by["lrt"] = min(ok, key=lambda l: (fits[l].nfree, labels.index(l))) if ok else labels[-1]
        self.chosen = self.chosen_by[criterion]
        self.table = []
        for l in labels:
            f = fits[l]
            nxt = [t for t in self.lrt if t["small"] == l]
            self.table.append({"class": l, "nfree": int(f.nfree), "deviance": float(f.deviance),
                               "deviance_corrected": float(f.deviance_corrected),
                               "aic": float(aic[l]), "bic": float(bic[l]),
                               "delta_aic": float(aic[l] - min(aic.values())),
                               "delta_bic": float(bic[l] - min(bic.values())),
                               "min_p_vs_larger": float(min((t["p_value"] for t in nxt), default=float("nan"))),
                               "success": bool(f.success)})

    @property
    def best(self):
        return self.fits[self.chosen]

    def summary(self) -> dict:
        def clean(x):
            if isinstance(x, float) and not math.isfinite(x):
                return None
            return x
        out = {"chosen": self.chosen, "criterion": self.criterion, "alpha": self.alpha,
               "chosen_by": dict(self.chosen_by),
               "table": [{k: clean(v) for k, v in r.items()} for r in self.table],
               "lrt": [{k: clean(v) for k, v in t.items()} for t in self.lrt],
               "best_fit": self.best.summary()}
        json.dumps(out)
        return out

    def report(self) -> str:
        lines = [f"Model selection ({self.criterion}, alpha = {self.alpha}): chosen {self.chosen}  "
                 f"[AIC: {self.chosen_by['aic']}, BIC: {self.chosen_by['bic']}, LRT: {self.chosen_by['lrt']}]",
                 f"  {'class':24s} {'k':>3s} {'deviance':>11s} {'dAIC':>8s} {'dBIC':>8s} {'min p (vs larger)':>18s}"]
        for r in self.table:
            p = r["min_p_vs_larger"]
            lines.append(f"  {r['class']:24s} {r['nfree']:3d} {r['deviance']:11.4g} {r['delta_aic']:8.3g} "
                         f"{r['delta_bic']:8.3g} {('—' if not math.isfinite(p) else f'{p:.3g}'):>18s}")
        lines.append("")
        lines.append(self.best.report())
        return "\n".join(lines)


def _label(c):
    return c[0] + ("_rotated" if c[1] else "")


def select_class(data: CorrelationData, classes=None, q_max=None, response: ResponseData | None = None,
                 criterion="lrt", alpha=0.01, rotated=(), objective="whittle", nu_ref=0.25,
                 profile=False, **fit_kw) -> SelectionResult:
    """Fit the nested ``classes`` (default ``NESTED_CLASSES[dim]``) and pick the smallest
    supported one.  ``rotated``: class names also fitted in rotated axes.  ``response``:
    joint correlation + response fits (2D: identifies the gauge direction).  Extra keyword
    arguments go to the fit functions."""
    if not isinstance(data, CorrelationData):
        raise ValueError(f"data must be a CorrelationData, got {type(data).__name__}")
    dim = check_dim(data.dim)
    chain = list(NESTED_CLASSES[dim])
    classes = list(classes or chain)
    for c in list(classes) + list(rotated):
        if c not in chain:
            raise ValueError(f"class {c!r} is not in the nested chain {chain} for {dim}D")
    if criterion not in ("lrt", "aic", "bic"):
        raise ValueError(f"criterion must be 'lrt', 'aic' or 'bic', got {criterion!r}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    classes.sort(key=chain.index)
    cands = [(c, False) for c in classes] + [(c, True) for c in sorted(rotated, key=chain.index)
                                             if c != "general"]
    fits = {}
    prev = None

    def run(spec, init):
        if response is None:
            return fit_correlations(data, spec, q_max=q_max, objective=objective, init=init,
                                    nu_ref=nu_ref, profile=profile, **fit_kw)
        return fit_joint(data, response, spec, q_max=q_max, objective=objective, init=init,
                         nu_ref=nu_ref, profile=profile, **fit_kw)

    for name, rot in cands:
        spec = ClassSpec(name, dim, rot)
        if rot:
            base = fits[_label((name, False))] if _label((name, False)) in fits else prev
        else:
            base = prev
        init = None if base is None else spec.initial(L=base.voigt_matrix)
        f = run(spec, init)
        if base is not None and f.deviance > base.deviance + 1e-6 * abs(base.deviance) and _contains((name, rot), (base.spec.name, base.spec.rotated), chain):
            f.notes.append(f"deviance above the contained class {base.name}: optimiser did not reach "
                           "the nested optimum")
        fits[_label((name, rot))] = f
        if not rot:
            prev = f
    return SelectionResult(fits, cands, chain, criterion, alpha)
