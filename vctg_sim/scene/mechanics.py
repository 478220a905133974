"""A scene's mechanical moduli (``measure = [..., "hessian"]``) beside its emergent moduli.

Only a scene whose ``measure`` lists ``"hessian"`` computes anything here:

* :func:`measure_mechanics` -- :class:`~vctg_sim.mechanics.moduli_ensemble.MechanicalEnsemble` over
  the scene's packings (a :class:`~vctg_sim.ensemble.workers.WorkerPool` when ``workers > 1``,
  or the run's executor);
  its :meth:`~vctg_sim.mechanics.moduli_ensemble.MechanicalEnsemble.as_arrays` with the prefix
  :data:`PREFIX` go into ``data.npz`` (per-packing scalars ``[P]``, Voigt matrices
  ``[P, n, n]``, ``hessian_included [P]``, exclusion counts), its warnings into the scene's.
* :func:`mechanics_summary` -- the ``mechanics`` entry of ``fit.json``: means and standard
  errors over the *included* packings (the stated rule,
  :data:`~vctg_sim.mechanics.moduli_ensemble.INCLUSION_RULE`) and over all solved packings, the
  exclusion counts, and the emergent ``K, nu`` of the fit beside them.
* :func:`report_lines` -- the "Mechanical moduli" section of ``report.md``.

Which moduli: the comparison uses the **stress-response** moduli (strain the cell,
re-minimise, measure the Cauchy stress: ``B = -V dP/dV``; O'Hern et al. 2003), the
**energy** moduli (second strain derivative of the relaxed energy, jax-md's tensor) are
reported beside them; under pressure they differ by terms of order ``P``
(:mod:`vctg_sim.mechanics.elastic_moduli`).  ``K`` and ``nu`` of a mechanical tensor are the paper's
variables evaluated on its Lame constants (:func:`vctg_sim.mechanics.elastic_moduli.paper_K_nu`):
``nu = lam/(2(lam + mu))`` -- in 2D *not* the 2D Poisson ratio ``lam/(lam + 2 mu)``, which
is reported as ``poisson_standard``.  The emergent ``K`` is a stress-fluctuation amplitude
(``eps^2``), the mechanical ``K`` a stiffness (``eps/L^d``): only the dimensionless
``nu``, ``G/B`` and the trends of ``K/P`` (mechanical) and ``K N / P^2`` (emergent, as
``benchmarks/reproduce_paper.py``) compare.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np

from vctg_sim.ensemble.workers import WorkerPool
from vctg_sim.mechanics.moduli_ensemble import INCLUSION_RULE, TENSORS, MechanicalEnsemble
from vctg_theory.stats import mean_sem

__all__ = [
    "PREFIX",
    "COMPARED_TENSOR",
    "QUANTITIES",
    "measure_mechanics",
    "mechanics_summary",
    "emergent_moduli",
    "shear_over_bulk_from_nu",
    "report_lines",
    "agreement",
    "agreement_sentence",
    "AGREE_SIGMA",
]

#: emergent and mechanical values closer than this many combined standard errors agree
AGREE_SIGMA = 2.0

PREFIX = "hessian_"
#: the mechanical tensor set beside the emergent moduli
COMPARED_TENSOR = "stress_response"
#: per-tensor quantities summarised (suffixes of ``hessian_<tensor>_<q>``), with labels
QUANTITIES = (
    ("nu_paper", "ν = λ/(2(λ+μ))"),
    ("shear_over_bulk", "G/B"),
    ("poisson_standard", "Poisson ratio (2D λ/(λ+2μ), 3D λ/(2(λ+μ)))"),
    ("K_paper", "K (paper's formula in λ, μ)"),
    ("bulk", "bulk modulus B"),
    ("shear", "shear modulus G (orientation average)"),
    ("anisotropy", "anisotropy ‖C − C_iso‖/‖C‖"),
)


def measure_mechanics(
    packings: list, workers: int = 1, progress: bool = True, executor=None
) -> MechanicalEnsemble:
    """The computed :class:`MechanicalEnsemble` of ``packings`` (``workers`` local processes,
    or the tasks on ``executor`` if given, e.g. a dask cluster's); ``.as_arrays(PREFIX)``
    goes into ``data.npz``, ``.warnings`` into the scene's log."""
    if executor is not None:
        return MechanicalEnsemble(executor=executor, progress=progress).compute(packings)
    with WorkerPool(workers) if workers > 1 else contextlib.nullcontext() as pool:
        return MechanicalEnsemble(
            executor=pool.executor if pool else None, progress=progress
        ).compute(packings)


def _stats(values) -> dict | None:
    v = np.asarray(values, float)
    if v.size == 0:
        return None
    m, s = mean_sem(v)
    return {"mean": float(m), "sem": float(s)}


def _tensor_stats(data: dict, rows: np.ndarray) -> dict:
    P = np.asarray(data[f"{PREFIX}pressure"], float)[rows]
    out = {}
    for t in TENSORS:
        q = {k: _stats(np.asarray(data[f"{PREFIX}{t}_{k}"], float)[rows]) for k, _ in QUANTITIES}
        q["K_over_P"] = _stats(np.asarray(data[f"{PREFIX}{t}_K_paper"], float)[rows] / P)
        out[t] = q
    return out


def shear_over_bulk_from_nu(nu, dim: int):
    """``G/B = mu / (lam + 2 mu / d)`` of an isotropic tensor with the paper's ``nu``
    (``lam/mu = 2 nu/(1 - 2 nu)``), written so that ``nu = 1/2`` gives 0."""
    nu = np.asarray(nu, float)
    return (1 - 2 * nu) / (2 * nu + (2.0 / dim) * (1 - 2 * nu))


def emergent_moduli(fitres: dict, dim: int, n: int, pressure: float) -> dict | None:
    """The emergent ``K, nu`` of the scene's fit: the selected class if it is isotropic,
    else the isotropic fit (``source`` says which); ``None`` if there is neither (failed
    fit, no isotropic candidate).  Adds ``G_over_B`` from ``nu`` (error by the delta
    method, interval from ``nu``'s) and the dimensionless ``K_N_over_P2``."""
    fits = fitres.get("fits") or {}
    sel = fitres.get("selected")
    if sel in fits and fits[sel]["derived"]:
        cls, source = sel, "selected class"
    elif "isotropic" in fits and fits["isotropic"]["derived"]:
        cls, source = "isotropic", f"isotropic fit (the selected class {sel} has no K, ν)"
    else:
        return None
    der = fits[cls]["derived"]
    K, nu = der["K"], der["nu"]
    gb = float(shear_over_bulk_from_nu(nu["value"], dim))
    h = 1e-6
    slope = float(
        (
            shear_over_bulk_from_nu(nu["value"] + h, dim)
            - shear_over_bulk_from_nu(nu["value"] - h, dim)
        )
        / (2 * h)
    )
    gb_err = abs(slope) * nu["stderr"] if nu.get("stderr") is not None else None
    ci = nu.get("ci68")
    gb_ci = sorted(float(shear_over_bulk_from_nu(x, dim)) for x in ci) if ci else None
    return {
        "class": cls,
        "source": source,
        "K": {"value": K["value"], "stderr": K.get("stderr")},
        "nu": {
            "value": nu["value"],
            "stderr": nu.get("stderr"),
            "ci68": ci,
            "identified": bool(nu.get("identified", False)),
        },
        "G_over_B": {
            "value": gb,
            "stderr": gb_err,
            "ci68": gb_ci,
            "identified": bool(nu.get("identified", False)),
        },
        "K_N_over_P2": K["value"] * n / pressure**2,
    }


def mechanics_summary(data: dict, fitres: dict, dim: int, n: int) -> dict:
    """The ``mechanics`` entry of ``fit.json`` from the ``hessian_*`` arrays of ``data``
    and the fit summary ``fitres`` (see the module docstring)."""
    inc = np.asarray(data[f"{PREFIX}included"], bool)
    ok = np.asarray(data[f"{PREFIX}ok"], bool)
    excluded = {
        k: int(data[f"{PREFIX}excluded_{k}"])
        for k in ("not_jammed", "solve_failed", "cell_unstable")
    }
    ens_P = float(np.mean(data["packing_pressure"]))
    return {
        "compared_tensor": COMPARED_TENSOR,
        "rule": INCLUSION_RULE,
        "n_packings": int(inc.size),
        "n_included": int(inc.sum()),
        "excluded": excluded,
        "pressure": _stats(np.asarray(data[f"{PREFIX}pressure"], float)[inc]),
        "included": _tensor_stats(data, inc) if inc.any() else None,
        "all_solved": _tensor_stats(data, ok) if ok.any() else None,
        "emergent": emergent_moduli(fitres, dim, n, ens_P),
    }


def _fmt(st, nd=4) -> str:
    if st is None or st["mean"] is None or not math.isfinite(st["mean"]):
        return "—"
    if st["sem"] is None or not math.isfinite(st["sem"]):
        return f"{st['mean']:.{nd}g}"
    return f"{st['mean']:.{nd}g} ± {st['sem']:.2g}"


def _fmt_emergent(e, dim: int) -> str:
    if e is None:
        return "—"
    if not e.get("identified", True):
        return "not identified" + (
            ' (2D correlations fix K only: measure "response" too)' if dim == 2 else ""
        )
    v = 0.0 if abs(e["value"]) < 1e-9 else e["value"]  # G/B at nu = 1/2 (clipped)
    txt = f"{v:.4g}" + (f" ± {e['stderr']:.2g}" if e.get("stderr") is not None else "")
    if e.get("ci68"):
        a, b = e["ci68"]
        txt += f" [{a:.3g}, {b:.3g}]"
    return txt


def agreement(a, sa, b, sb) -> float | None:
    """``|a - b| / sqrt(sa^2 + sb^2)``: the difference in units of the combined standard
    error (independent errors); None without finite values and errors."""
    vals = (a, sa, b, sb)
    if any(v is None or not math.isfinite(v) for v in vals) or sa**2 + sb**2 <= 0:
        return None
    return abs(a - b) / math.sqrt(sa**2 + sb**2)


def agreement_sentence(summary: dict) -> str | None:
    """One sentence: whether the emergent ``nu`` and ``G/B`` agree with the mechanical
    (stress-response, included packings) ones within :data:`AGREE_SIGMA` combined standard
    errors, or by how many they differ; None without both sides."""
    e, inc = summary.get("emergent"), summary.get("included")
    if e is None or inc is None:
        return None
    sr = inc["stress_response"]
    parts, verdicts = [], []
    for key, label, mech in (("nu", "ν", "nu_paper"), ("G_over_B", "G/B", "shear_over_bulk")):
        em, me = e[key], sr.get(mech)
        if me is None:
            continue
        if not em.get("identified", True) or em.get("value") is None:
            parts.append(f"{label}: emergent not identified, no comparison")
            continue
        z = agreement(em["value"], em.get("stderr"), me["mean"], me["sem"])
        if z is None:
            parts.append(f"{label}: no error on one side, no comparison")
            continue
        verdicts.append(z <= AGREE_SIGMA)
        word = f"agree within {AGREE_SIGMA:g}σ" if z <= AGREE_SIGMA else f"differ by {z:.1f}σ"
        parts.append(
            f"{label} {em['value']:.3g} ± {em['stderr']:.2g} (emergent) vs {me['mean']:.3g} ± "
            f"{me['sem']:.2g} (mechanical): {word}"
        )
    if not parts:
        return None
    if verdicts and all(verdicts):
        head = "Emergent and mechanical moduli agree within errors"
    elif verdicts:
        head = "Emergent and mechanical moduli do not agree within errors"
    else:
        head = "Emergent and mechanical moduli cannot be compared here"
    return (
        f"**{head}** (difference over the combined standard error, √(σ_e² + σ_m²); "
        f"stress-response moduli of the included packings): {'; '.join(parts)}.\n"
    )


def report_lines(summary: dict, dim: int) -> list:
    """Markdown lines of the "Mechanical moduli" section of ``report.md``."""
    s = summary
    L = [
        "## Mechanical moduli\n",
        "Hessian elastic tensor of each packing's fixed periodic cell, C = C_aff − Ξᵀ H⁺ Ξ / V "
        "(`vctg_sim.mechanics.elastic_moduli`; per-packing arrays `hessian_*` in `data.npz`). The "
        "comparison uses the "
        "**stress-response moduli** (strain the cell, re-minimise, measure the stress: B = −V "
        "dP/dV, G the "
        "orientation-averaged simple-shear modulus); the **energy moduli** (second strain "
        "derivative of the "
        "relaxed energy, jax-md's tensor) differ from them by O(P): B_sr = B_en + P(d−1)/d, "
        "G_sr = G_en − P/2 under hydrostatic P. Mechanical K and ν are the paper's variables on "
        "the "
        "mechanical Lamé constants (ν = λ/(2(λ+μ)); in 2D the ordinary Poisson ratio is the "
        "separate row).\n",
        f"Packings: {s['n_included']} of {s['n_packings']} included; excluded: "
        f"{s['excluded']['not_jammed']} not jammed, {s['excluded']['solve_failed']} with a failed "
        f"non-affine solve, {s['excluded']['cell_unstable']} with a fixed cell unstable to "
        "homogeneous "
        f"strain. Rule: {s['rule']}.\n",
    ]
    e = s["emergent"]
    head = "emergent (fit)" if e is None else f"emergent ({e['class']}: {e['source']})"
    L.append(
        f"| quantity | mechanical, stress response | mechanical, energy | {head} "
        "|\n|---|---|---|---|"
    )
    inc = s["included"] or {t: {} for t in TENSORS}
    sr, en = inc["stress_response"], inc["energy"]
    units = f"ε/L^{dim}"
    for key, label in QUANTITIES:
        em = "—"
        if e is not None and key == "nu_paper":
            em = _fmt_emergent(e["nu"], dim)
        elif e is not None and key == "shear_over_bulk":
            em = _fmt_emergent(e["G_over_B"], dim)
        elif e is not None and key == "K_paper":
            em = (
                _fmt_emergent({**e["K"], "identified": True}, dim) + " ε² (a fluctuation amplitude)"
            )
        unit = f" ({units})" if key in ("K_paper", "bulk", "shear") else ""
        L.append(f"| {label}{unit} | {_fmt(sr.get(key))} | {_fmt(en.get(key))} | {em} |")
    kn = "—" if e is None else f"K N/P² = {e['K_N_over_P2']:.4g}"
    L.append(
        f"| dimensionless K: K/P (mechanical), K N/P² (emergent) | {_fmt(sr.get('K_over_P'))} | "
        f"{_fmt(en.get('K_over_P'))} | {kn} |"
    )
    L.append("")
    verdict = agreement_sentence(s)
    if verdict:
        L.append(verdict)
    alls = s["all_solved"]
    if alls is not None and s["n_included"] < s["n_packings"]:
        a = alls["stress_response"]
        n_solved = s["n_packings"] - s["excluded"]["not_jammed"] - s["excluded"]["solve_failed"]
        L.append(
            f"Without the cell-stability rule (all {n_solved} solved packings): ν = "
            f"{_fmt(a['nu_paper'])}, G/B = {_fmt(a['shear_over_bulk'])}, "
            f"K/P = {_fmt(a['K_over_P'])} (stress response).\n"
        )
    L.append(
        "Units differ: the emergent K (ε²) measures stress fluctuations, the mechanical K "
        f"({units}) a stiffness; they share the formula in (λ, μ), not a scale. ν and G/B are "
        "dimensionless and compare directly; ν = 1/2 (G/B = 0) is the incompressible limit.\n"
    )
    return L
