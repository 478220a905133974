"""A scene's error budget: the statistical error of every fitted modulus of the selected
class, and the systematic spreads the scene asks for (``systematics``), kept apart.

* ``"q_max"`` -- the selected class refitted with the correlations cut at
  ``Q_MAX_FACTORS x q_max`` (the measurement ends at ``q_max``, so only smaller cut-offs
  exist); the spread is the largest shift from the reported value.  The continuum theory
  has no grain scale: a modulus that moves with ``q_max`` carries that dependence here.
* ``"protocol"`` -- the selected class refitted on the other correlation estimator of the
  same packings (the systematic keeps its name; the scene's estimator is
  ``correlations.estimator``): the force-balanced field and the paper's mean-subtracted field with
  its
  measured leak modelled (which should agree; the spread says how well they do).  Needs the
  packings' density fields and mean stresses, which the measurement keeps when asked.

Each refit starts from the reported optimum; its failure is recorded in the budget, never
dropped.  The total systematic error is the quadrature sum of the spreads (stated as such;
the spreads are not independent Gaussian errors, so it is a scale, not a confidence
interval).  Statistical errors are the fit's (``FitResult.error``).
"""

from __future__ import annotations

import numpy as np

from vctg_sim.observables.stress_correlation import mean_subtraction_leak
from vctg_theory.fit import CorrelationData, CorrelationTerm, ResponseTerm, fit

__all__ = ["SYSTEMATICS", "Q_MAX_FACTORS", "error_budget", "alternate_protocol_data"]

SYSTEMATICS = ("q_max", "protocol")
Q_MAX_FACTORS = (0.7, 0.85)


def alternate_protocol_data(scene, data: dict) -> tuple[str, CorrelationData]:
    """``(label, CorrelationData)`` of the estimator the scene did *not* use, from the same
    packings' fields [P, nq, n], density fields [P, nq] and mean stresses [P, n]."""
    F, rho, sb = data["fields"], data["density_fields"], data["mean_stress"]
    if scene.subtract_mean:  # measured: the paper's F = R - sigma_bar rho
        return "force_balanced", CorrelationData.from_fields(
            data["q"], F + sb[:, None, :] * rho[:, :, None]
        )
    paper = F - sb[:, None, :] * rho[:, :, None]
    return "paper+leak", CorrelationData.from_fields(
        data["q"], paper, leak_samples=mean_subtraction_leak(paper, rho, sb)
    )


def _refit(best, corr, q_max, resp, objective):
    terms = [CorrelationTerm(corr, q_max, objective)]
    if resp is not None:
        terms.append(ResponseTerm(resp))
    return fit(best.spec, terms, init=dict(best.params), starts=[{}], profile=False)


def error_budget(scene, data: dict, corr: CorrelationData, resp, best, objective: str) -> dict:
    """The budget of the selected fit ``best`` (a ``FitResult``) as a JSON-ready dict:
    ``{"class", "params": {name: {value, stat, syst: {source: spread}, syst_total}},
    "variants": [{source, label, q_max, values | error}], "rule"}``."""
    names = [k for k, v in best.vary.items() if v]
    variants = []
    if "q_max" in scene.systematics:
        for f in Q_MAX_FACTORS:
            variants.append(("q_max", f"q_max x {f:g}", corr, f * scene.q_max))
    if "protocol" in scene.systematics:
        label, alt = alternate_protocol_data(scene, data)
        variants.append(("protocol", label, alt, scene.q_max))
    # None: no refit of that source succeeded -- unavailable, never reported as 0
    rows: list[dict] = []
    shifts: dict[str, dict[str, float | None]] = {
        s: {n: None for n in names} for s in scene.systematics
    }
    for source, label, c, qm in variants:
        row = {"source": source, "label": label, "q_max": qm}
        try:
            r = _refit(best, c, qm, resp, objective)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError, RuntimeError) as exc:
            row["error"] = f"{type(exc).__name__}: {exc}"
            rows.append(row)
            continue
        row["values"] = {n: r.params[n] for n in names}
        row["stat"] = {n: r.error(n) for n in names}
        row["success"] = bool(r.success)
        for n in names:
            shifts[source][n] = max(shifts[source][n] or 0.0, abs(r.params[n] - best.params[n]))
        rows.append(row)
    params = {}
    for n in names:
        syst = {s: shifts[s][n] for s in scene.systematics}
        params[n] = {
            "value": best.params[n],
            "stat": best.error(n),
            "syst": syst,
            "syst_total": float(np.sqrt(sum(v**2 for v in syst.values() if v is not None))),
        }
    unavailable = [s for s in scene.systematics if all(shifts[s][n] is None for n in names)]
    return {
        "class": best.name,
        "params": params,
        "variants": rows,
        "failed": [r["label"] for r in rows if "error" in r],
        "unavailable": unavailable,
        "rule": (
            "stat: the fit's standard error over packings; syst per source: the largest "
            "|shift| of the refitted value from the reported one (null: every refit of "
            "that source failed); syst_total: the quadrature sum of the available ones "
            "(a scale, not a confidence interval)"
        ),
    }
