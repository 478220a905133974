"""Scene outputs: ``data.npz``, ``fit.json`` and ``report.md`` (all written atomically with
:func:`vctg_theory.fileio.atomic_write`), and the ensemble summary they report."""

from __future__ import annotations

import copy
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vctg_sim.scene.crystal import crystal_report_lines
from vctg_sim.scene.mechanics import report_lines as mechanics_report_lines
from vctg_sim.scene.schema import Scene
from vctg_sim.storage.npzfile import write_npz
from vctg_theory.fileio import atomic_write_text, to_jsonable
from vctg_theory.fit import GOF_NULL, screening_line
from vctg_theory.stats import mean_sem_scalar

__all__ = [
    "ensemble_summary",
    "write_report",
    "write_data",
    "write_fit_json",
    "definitions",
    "adequacy_notes",
    "fmt_value",
    "plain_notes",
    "null_unidentified",
]


_atomic_write_text = atomic_write_text
_jsonable = to_jsonable  # benchmarks/reproduce_paper.py imports this name (until reworked)


def write_data(path, data: dict) -> None:
    """All measured arrays -> ``path`` (compressed npz, byte-reproducible:
    :func:`vctg_sim.storage.npzfile.write_npz`)."""
    write_npz(path, {k: np.asarray(v) for k, v in data.items()}, compress=True)


def write_fit_json(path, result: dict) -> None:
    """``result`` -> ``path`` as JSON, atomically, with every unidentified quantity as
    ``null`` (:func:`null_unidentified`)."""
    _atomic_write_text(
        Path(path), json.dumps(_jsonable(null_unidentified(result)), indent=2) + "\n"
    )


def null_unidentified(result: dict) -> dict:
    """A copy of a ``fit.json`` dict in which every quantity the data do not identify is
    ``null`` instead of the value it was held at: parameters with ``identified: false``
    (their ``value``, errors and interval; the value a fit held them at, which evaluates
    the model but is no result, stays as ``held_at``), derived quantities with
    ``identified: false``, those entries of ``class_values``, the Λ⁻¹ matrix built with
    a held parameter, and the emergent ``nu`` / ``G_over_B`` of the ``mechanics`` entry."""
    out = copy.deepcopy(result)
    blank = ("value", "stderr", "stderr_model", "stderr_sandwich", "stderr_bootstrap", "ci68")
    fits = (out.get("fit") or {}).get("fits") or {}
    for f in fits.values():
        held = [k for k, p in (f.get("params") or {}).items() if p.get("identified") is False]
        for k in held:
            p = f["params"][k]
            p["held_at"] = p.get("value")
            for key in blank:
                if key in p:
                    p[key] = None
        for d in (f.get("derived") or {}).values():
            if isinstance(d, dict) and d.get("identified") is False:
                for key in blank:
                    if key in d:
                        d[key] = None
        unknown = set(held) | {
            k
            for k, d in (f.get("derived") or {}).items()
            if isinstance(d, dict) and d.get("identified") is False
        }
        cv = f.get("class_values")
        if isinstance(cv, dict):
            for k in unknown & set(cv):
                cv[k] = None
        if held and "lambda_inv_voigt" in f:
            f["lambda_inv_voigt"] = None
    em = (out.get("mechanics") or {}).get("emergent") or {}
    for key in ("nu", "G_over_B"):
        d = em.get(key)
        if isinstance(d, dict) and d.get("identified") is False:
            for k in ("value", "stderr", "ci68"):
                d[k] = None
    return out


def fmt_value(v, e=None, nd=4):
    """``value ± error`` for reports (``n/a`` for None; no error when it is None or non-finite)."""
    if v is None:
        return "n/a"
    if e is None or not np.isfinite(e):
        return f"{v:.{nd}g}"
    return f"{v:.{nd}g} ± {e:.2g}"


def ensemble_summary(data: dict, dim: int) -> dict:
    out = {}
    for k, key in (
        ("phi", "packing_phi"),
        ("z_minus_ziso", "packing_z_minus_ziso"),
        ("pressure", "packing_pressure"),
        ("rattler_fraction", "packing_rattler_fraction"),
        ("mean_contact_force", "packing_mean_contact_force"),
    ):
        m, e = mean_sem_scalar(data[key])
        out[k] = {"mean": m, "sem": e}
    return out


def definitions(dim: int, response: bool = True) -> list:
    """Markdown lines defining every quantity the report prints (conventions and units);
    ``response``: the response was measured (else it is not described)."""
    K = r"K_2D = μ(λ+μ)/(λ+2μ)" if dim == 2 else r"K_3D = (4μ/9)(3λ+2μ)/(λ+2μ)"
    L = [
        "## Quantities and conventions\n",
        "Units: box side L = 1, energy ε = 1 (harmonic contact stiffness); forces in ε/L.",
        "",
        "- **φ**: packing fraction of the non-rattlers (the nominal φ = N·A_G counts every grain); "
        f"**z − z_iso**: contacts per non-rattler minus z_iso = 2d = {2 * dim}; **P**: virial "
        "pressure "
        f"Σ_g tr σ_g / (d L^d), in ε/L^{dim}.",
        "- **C_ab(q)** = ⟨δΣ_a(q) δΣ_b(−q)⟩ over packings, δΣ(q) = Σ_g (σ_g − σ̄) e^{i q·r_g} "
        "summed over "
        "the non-rattlers without a 1/N (σ_g: grain force moment, ε); Voigt order "
        + ("xx, yy, xy" if dim == 2 else "xx, yy, zz, xy, xz, yz")
        + "; C in ε². In this normalisation "
        "C and every modulus below grow with N at fixed φ, so compare system sizes through ratios "
        "(ν, λ/μ) "
        "or per grain.",
        "- **Λ⁻¹**: the emergent modulus tensor of the stress-only theory, C = W − W Tᵀ(T W Tᵀ)⁻¹ "
        "T W with "
        "W = Λ⁻¹R⁻¹ (T(q): divergence, R: Voigt weights); its entries **L_ab** (1-based Voigt "
        "indices) are "
        "the parameters of the anisotropic classes, in ε².",
        "- Isotropic class: Λ⁻¹ has Voigt entries λ + 2μ (normal diagonal), λ (between normal "
        "components) "
        "and 2μ (shear diagonal), i.e. the tensor λ δ_ij δ_kl + μ (δ_ik δ_jl + δ_il δ_jk) (**λ, "
        "μ** in ε²). The fit uses "
        f"**K** and **ν**: **{K}** = ⟨ΔP ΔP⟩, the direction-independent pressure correlation (ε²), "
        "and "
        "**ν = λ / (2(λ+μ))** in (−1, 1/2], the Poisson-like ratio of Λ⁻¹ (the 3D Poisson formula, "
        "used in 2D too; it is *not* the 2D Poisson ratio λ/(λ+2μ)). ν = 1/2 is λ/μ → ∞.",
    ]
    if response:
        L.append(
            "- Response: stress change per unit applied force, σ/F (1/L^{d−1}), averaged over "
            "sectors of the annulus around the force."
        )
    return L + [""]


def _fit_lines(L, scene, fitres):
    """The "Fits" section of report.md (appended to ``L``), from the fit schema
    (:meth:`vctg_theory.fit.SelectionResult.summary`)."""
    L.append(
        f"Backend: `{fitres['backend']}`. Candidate classes: {', '.join(fitres['candidates'])}.\n"
    )
    if fitres.get("objective_note"):
        L.append(f"Objective: {fitres['objective_note']}.\n")
    alpha = fitres.get("alpha")
    sel = fitres["selected"]
    L.append(
        "How to read the table: *k* free parameters; *deviance* −2 log L (Whittle likelihood of "
        "the "
        "lattice correlations, plus the response χ² when measured), *corrected* its "
        "Bartlett-corrected "
        "value used by the tests; ΔAIC, ΔBIC relative to the best class; *min p vs larger*: the "
        "smallest "
        "p-value of the likelihood-ratio tests of this class against every larger candidate that "
        "contains "
        "it (Δ corrected deviance, χ² with Δk dof); *threshold*: the level each of those tests is "
        "run at "
        f"({threshold_words(fitres)}); *adequate*: min p ≥ threshold (no containing class fits "
        "significantly better) and the class beats, at their thresholds, the classes it contains "
        "that "
        f"are beaten. The selected class is the smallest adequate one. Goodness of fit of each "
        f"class on its own: *n data* the real data points, *dev/dof* the corrected deviance per "
        f"residual degree of freedom (≈ 1 for an adequate model), *GoF p* P(χ² ≥ corrected "
        f"deviance) with the distribution {GOF_NULL}; a small GoF p says that no candidate "
        f"describes the data at that level, whichever is selected. AIC = corrected deviance + 2k, "
        f"BIC = corrected deviance + k ln(n data), the same values as in each fit's entry of "
        f"`fit.json`.\n"
    )
    L.append(
        "| class | k | deviance | corrected | n data | dev/dof | GoF p | ΔAIC | ΔBIC | "
        "min p vs larger | threshold | adequate | selected |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    for row in fitres["table"]:
        p = row["min_p_vs_larger"]
        dc = row.get("deviance_corrected")
        thr = row.get("p_threshold", alpha)
        nd, dpd, gp = row.get("ndata"), row.get("deviance_per_dof"), row.get("gof_p_value")
        L.append(
            f"| {row['class']} | {row['nfree']} | {row['deviance']:.2f} | "
            f"{'—' if dc is None else f'{dc:.2f}'} | {'—' if nd is None else nd} | "
            f"{'—' if dpd is None else f'{dpd:.3g}'} | {'—' if gp is None else f'{gp:.3g}'} | "
            f"{row['delta_aic']:.2f} | "
            f"{row['delta_bic']:.2f} | {'— (largest)' if p is None else f'{p:.3g}'} | "
            f"{'—' if p is None else f'{thr:.3g}'} | "
            f"{'yes' if row['adequate'] else 'no'} | {'**yes**' if row['class'] == sel else ''} |"
        )
    L.append("")
    L.extend(adequacy_notes(fitres))
    L.append(
        f"**Selected class: {sel}** — {fitres['rule']}. Lowest AIC: {fitres['chosen_by']['aic']}; "
        f"lowest BIC: {fitres['chosen_by']['bic']}.\n"
    )
    if fitres.get("screening") and fitres["screening"]["mode"] != "off":
        L.append(screening_line(fitres["screening"], sel) + "\n")
    for t in fitres["lrt"]:
        p = "n/a" if t["p_value"] is None else f"{t['p_value']:.3g}"
        L.append(
            f"- {t['small']} vs {t['large']}: Δdeviance = {t['delta_deviance']:.2f} on "
            f"{t['df']} dof, p = {p}"
        )
    L.append("")
    for cls, f in fitres["fits"].items():
        L.append(f"### {cls}{' (selected)' if cls == sel else ''}\n")
        L.append("| parameter | value ± 1σ | 68 % interval |\n|---|---|---|")
        for k, p in f["params"].items():
            if not p["vary"]:
                L.append(
                    f"| {k} | — (not identified by these data; held at {fmt_value(p['value'])}, "
                    "which does not change the fitted model) | — |"
                )
                continue
            meth = f" ({p['stderr_method']})" if p["stderr_method"] else ""
            ci = p["ci68"]
            cis = (
                "—" if not ci or None in ci else f"[{ci[0]:.4g}, {ci[1]:.4g}] ({p['ci68_method']})"
            )
            if p["at_bound"]:
                cis += " — at its bound: one-sided"
            L.append(f"| {k} | {fmt_value(p['value'], p['stderr'])}{meth} | {cis} |")
        for k, p in f["derived"].items():
            if k in f["params"]:
                continue
            if not p.get("identified", True):
                L.append(f"| {k} (derived) | — (not identified) | |")
                continue
            L.append(f"| {k} (derived) | {fmt_value(p.get('value'), p.get('stderr'))} | |")
        L.append("")
        notes = plain_notes(f["notes"])
        for n_ in notes:
            L.append(f"- {n_}")
        for w in f["warnings"]:
            L.append(f"- warning: {w}")
        if notes or f["warnings"]:
            L.append("")
        b = f["bootstrap"]
        if b:
            L.append(
                f"Bootstrap over packings: {b['n']} resamples ({b['n_failed']} failed); the "
                "response "
                "data are held fixed.\n"
            )
            L.append("| parameter | bootstrap std | 16–84 % |\n|---|---|---|")
            for k, st in b["stderr"].items():
                ci = b["ci68"][k] or [None, None]
                L.append(f"| {k} | {fmt_value(st)} | {fmt_value(ci[0])} – {fmt_value(ci[1])} |")
            L.append("")


_START_FAILED = re.compile(
    r"start (\d+): (?P<msg>.*) after \d+ evaluations(?P<inf> \(ended at an infeasible point\))?$"
)
_STALLED = re.compile(r"(\d+) of (\d+) starts stalled far above the best deviance ([^:]+): (.*)$")


def plain_notes(notes) -> list:
    """A fit's notes as what they mean for the result, without the optimiser's own words
    (those stay in ``fit.json``): starts that did not converge or ended at an infeasible
    point become one sentence, a start "at inf" is one that ended infeasible, lmfit's and
    the covariance's failures say which errors are missing and why; other notes pass."""
    out, failed, infeasible, n_starts = [], 0, set(), None
    for n_ in notes:
        m = _START_FAILED.match(n_)
        if m:
            failed += 1
            if m.group("inf"):
                infeasible.add(m.group(1))
            continue
        m = _STALLED.match(n_)
        if m:
            n_starts = int(m.group(2))
            stalled = re.findall(r"start (\d+) at (\S+?)(?:,|$)", m.group(4))
            finite = [i for i, d in stalled if d not in ("inf", "nan")]
            infeasible.update(i for i, d in stalled if d in ("inf", "nan"))
            if finite:
                out.append(
                    f"{len(finite)} of {n_starts} start points converged to a worse local "
                    f"optimum (deviance far above the best, {m.group(3)}); the best one is "
                    "reported"
                )
            continue
        if n_.startswith("lmfit could not estimate the covariance"):
            out.append(
                "errors not estimated by the optimiser: its Jacobian is singular at the "
                "optimum or a parameter sits at its bound"
            )
        elif n_.startswith("no Fisher covariance"):
            out.append(
                "errors not estimated: the fit ended at the positive-definite boundary of "
                "Λ⁻¹ (a curvature there is no error bar)"
            )
        elif re.match(r"\d+ infeasible trial points were rejected as steps$", n_):
            out.append(
                f"the optimiser's path reached the positive-definite boundary of Λ⁻¹ "
                f"({n_.split()[0]} steps rejected there); the optimum itself is inside"
            )
        else:
            out.append(n_)
    if failed or infeasible:
        k = len(infeasible)
        head = f"{failed} start point(s) did not converge" if failed else ""
        bad = "ended where Λ⁻¹ is not positive definite (no valid model)"
        tail = f"{k} start(s) {bad}" if k else ""
        out.insert(
            0,
            "; ".join(x for x in (head, tail) if x)
            + "; the reported fit is the start with the lowest deviance (the optimiser's "
            "messages are in fit.json)",
        )
    return out


def threshold_words(fitres) -> str:
    """How the selection's per-test level follows from α (the summary's ``multiplicity``)."""
    alpha = fitres.get("alpha")
    if fitres.get("multiplicity", "none") == "bonferroni":
        return (
            f"α / (number of tests of the class), α = {alpha}: Bonferroni, so a true class is left "
            f"with probability ≤ α"
        )
    return f"α = {alpha} per test, no multiplicity correction"


def adequacy_notes(fitres) -> list:
    """Explain rows that look contradictory: a class not adequate while a class nested in it
    is (possible: the test against the largest class spends more dof on the small one)."""
    rows = {r["class"]: r for r in fitres["table"]}
    out = []
    for r in fitres["table"]:
        if r.get("passes") and not r.get("accounts", True):
            lost = [
                t
                for t in fitres["lrt"]
                if t["large"] == r["class"]
                and not rows[t["small"]].get("passes", True)
                and t["p_value"] is not None
                and t["p_value"] >= rows[t["small"]].get("p_threshold", fitres["alpha"])
            ]
            why = ", ".join(f"{t['small']} (p = {t['p_value']:.3g})" for t in lost)
            out.append(
                f"- {r['class']} is not adequate although no containing candidate beats it: it "
                "does not "
                f"beat {why}, which a larger class does beat, so it does not account for that "
                "evidence."
            )
    for t in fitres["lrt"]:
        small, large = rows.get(t["small"]), rows.get(t["large"])
        if (
            small
            and large
            and small["adequate"]
            and not large["adequate"]
            and not large.get("passes", False)
        ):
            level = large.get("p_threshold", fitres["alpha"])
            beaten = [
                u
                for u in fitres["lrt"]
                if u["small"] == large["class"]
                and u["p_value"] is not None
                and u["p_value"] < level
            ]
            by = (
                ", ".join(f"{u['large']} (p = {u['p_value']:.3g})" for u in beaten)
                or "a larger class"
            )
            out.append(
                f"- {small['class']} is adequate although {large['class']}, which contains it, is "
                "not: "
                f"{large['class']} is beaten by {by}, while the same larger class does not beat "
                f"{small['class']} at α — its gain over {small['class']} is spread over more "
                "degrees of freedom. Not a contradiction: each row is its own test."
            )
    if out:
        out.append("")
    return out


def budget_lines(b: dict) -> list:
    """The error budget of the selected class: statistical and systematic errors apart."""
    sources = list(next(iter(b["params"].values()))["syst"]) if b["params"] else []
    L = [
        f"## Error budget ({b['class']})\n",
        f"Statistical and systematic errors are reported apart. {b['rule']}.\n",
        "| parameter | value | stat | "
        + " | ".join(f"syst ({s})" for s in sources)
        + " | syst total |",
        "|---|---|---|" + "---|" * len(sources) + "---|",
    ]
    for n, r in b["params"].items():
        L.append(
            f"| {n} | {r['value']:.5g} | {r['stat']:.2g} | "
            + " | ".join(
                "n/a (refit failed)" if r["syst"][s] is None else f"{r['syst'][s]:.2g}"
                for s in sources
            )
            + f" | {r['syst_total']:.2g} |"
        )
    L.append("")
    if b.get("unavailable"):
        L.append(
            f"**Unavailable systematics** (every refit failed; not included in the total): "
            f"{', '.join(b['unavailable'])}.\n"
        )
    for v in b["variants"]:
        if "error" in v:
            L.append(f"- {v['label']} (q_max = {v['q_max']:.4g}): **refit failed** — {v['error']}")
        else:
            vals = ", ".join(f"{n} = {fmt_value(x, v['stat'][n])}" for n, x in v["values"].items())
            L.append(f"- {v['label']} (q_max = {v['q_max']:.4g}): {vals}")
    L.append("")
    return L


def correlation_estimator_lines(scene, data) -> list:
    """The correlation estimator and the Gauss-law residual of the measured fields."""
    if "gauss_residual" not in data:
        return []
    g, qg = np.asarray(data["gauss_residual"]), np.asarray(data["gauss_q"])
    if scene.subtract_mean:
        what = (
            "the paper's (each packing's mean grain stress subtracted, which adds −σ̄ ρ(q), not "
            "divergence free); "
            + (
                "the leak measured from the same packings is added to the fitted model"
                if scene.models_leak
                else "the leak is not modelled (as in the paper)"
            )
        )
    else:
        what = "force balanced (the raw lattice sum of grain stresses)"
    return [
        f"Correlations: estimator {what}. Gauss-law residual |q·σ(q)| / (|q| |σ(q)|) of the "
        "measured "
        f"fields (median per |q| shell): {g[0]:.3g} at |q| = {qg[0]:.3g}/L, {g[-1]:.3g} at "
        f"{qg[-1]:.3g}/L (0 for a divergence-free field; O((q a)²) from the grain scale).\n"
    ]


def write_report(
    path: Path | str,
    scene: Scene,
    summary: Mapping[str, Any],
    fitres: Mapping[str, Any],
    data: Mapping[str, Any],
    ens_info: Mapping[str, Any],
) -> None:
    """``report.md``: what the scene measured and fitted.  It depends only on the scene and
    the results -- no paths, wall times or which packings this run reused (those are in
    ``run_log.json``) -- so identical scenes give byte-identical reports.  ``ens_info``:
    ``dir`` (the ensemble folder, relative to the output folder) and ``not_converged``."""
    L = []
    L.append(f"# vctg scene `{scene.name}`\n")
    L.append(
        f"{scene.dim}D, N = {scene.n}, nominal φ = N·A_G = {scene.phi_nominal:.4g} "
        f"(A_G = {scene.phi_nominal / scene.n:.4g} L^{scene.dim}), {summary['n_packings']} "
        "packings "
        f"(seed {scene.seed}); measured: {', '.join(scene.measure)}; "
        f"q_max = {scene.q_max:.4g}/L = {scene.q_max / (2 * np.pi):.3g} × 2π/L.\n"
    )
    if summary.get("shortfall"):
        L.append(
            f"**Incomplete ensemble:** {summary['shortfall']}; the results below use "
            f"{summary['n_packings']} packings.\n"
        )
    if "crystal" in summary:
        L.extend(crystal_report_lines(summary["crystal"]))
    L.extend(definitions(scene.dim, response="response" in scene.measure))
    L.append("## Ensemble\n")
    s = summary["ensemble"]
    L.append("| quantity | mean ± s.e. |\n|---|---|")
    L.append(f"| φ (after rattler removal) | {fmt_value(s['phi']['mean'], s['phi']['sem'])} |")
    L.append(f"| z − z_iso | {fmt_value(s['z_minus_ziso']['mean'], s['z_minus_ziso']['sem'])} |")
    L.append(
        f"| pressure P (virial, ε/L^{scene.dim}) | "
        f"{fmt_value(s['pressure']['mean'], s['pressure']['sem'])} |"
    )
    L.append(
        "| rattler fraction | "
        f"{fmt_value(s['rattler_fraction']['mean'], s['rattler_fraction']['sem'])} |"
    )
    L.append(
        "| mean contact force (ε/L) | "
        f"{fmt_value(s['mean_contact_force']['mean'], s['mean_contact_force']['sem'])} |"
    )
    L.append("")
    L.append(
        f"Ensemble folder `{ens_info['dir']}`: {ens_info['not_converged']} packings not "
        "converged (excluded); which packings this run jammed or reused: `run_log.json`.\n"
    )
    if "shear" in summary:
        sh = summary["shear"]
        L.append(
            f"Sheared quasi-statically (simple shear, x along y) to γ = {sh['gamma']:g} in steps "
            f"{sh['d_gamma']:g} (folder `{sh['dir']}`; {sh['n_jammed']} jammed after the shear, "
            f"{len(sh['not_converged'])} with an unconverged step); measured in the sheared cell: "
            f"τ/P = {fmt_value(sh['stress_ratio']['mean'], sh['stress_ratio']['sem'])}, "
            "|dev σ|/P = "
            f"{fmt_value(sh['deviatoric_ratio']['mean'], sh['deviatoric_ratio']['sem'])}, "
            "fabric anisotropy = "
            f"{fmt_value(sh['fabric_anisotropy']['mean'], sh['fabric_anisotropy']['sem'])}.\n"
        )
    L.extend(correlation_estimator_lines(scene, data))
    if "response" in scene.measure:
        L.append(
            f"Response: F = {scene.response['force']:g} × mean contact force, "
            f"{int(data['resp_relaxations'])} relaxations ({int(data['resp_unconverged'])} "
            "unconverged, "
            f"{int(data['resp_contacts_broken'])} contacts broken), "
            f"{int(data['resp_packings_used'])} packings used.\n"
        )
    L.append("## Fits\n")
    if "error" in fitres:
        e = fitres["error"]
        L.append(
            f"**The fit failed** (`{fitres['backend']}`): `{e['type']}: {e['message']}`. "
            "No class is selected and no substitute fit was made; the measurements are in "
            "`data.npz`.\n"
        )
    else:
        _fit_lines(L, scene, fitres)
        if "budget" in fitres:
            L.extend(budget_lines(fitres["budget"]))
    if "mechanics" in summary:
        L.extend(mechanics_report_lines(summary["mechanics"], scene.dim))
    warned = [("jamming", w) for w in summary["ensemble_warnings"]] + [
        ("measurement", w) for w in summary["measurement_warnings"]
    ]
    if warned:
        L.append("## Warnings\n")
        L.append("Recorded, not silenced (fit warnings are listed with each fit above).\n")
        L += [f"- {where}: {w}" for where, w in warned]
        L.append("")
    L.append("## Files\n")
    measured = ["per-packing scalars"]
    if "correlations" in scene.measure:
        measured.append("C(q) on the lattice, angular profiles, real-space maps")
    if "response" in scene.measure:
        measured.append("response maps and angular response")
    if "hessian" in scene.measure:
        measured.append("per-packing mechanical moduli `hessian_*`")
    L.append(f"- `data.npz` — measured arrays ({'; '.join(measured)}).")
    L.append(
        "- `fit.json` — scene, ensemble summary, fits of every class, selection evidence "
        "(byte-identical for identical inputs)."
    )
    L.append(
        "- `run_log.json` — this run's wall times, which packings it jammed or reused, the "
        "scene file and the output folder."
    )
    L.append("- `figures/` — " + ", ".join(f"`{f}`" for f in summary.get("figures", [])))
    L.append("")
    _atomic_write_text(Path(path), "\n".join(L) + "\n")
