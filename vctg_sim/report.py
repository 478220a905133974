"""Scene outputs: ``data.npz``, ``fit.json`` and ``report.md`` (all written atomically with
:func:`vctg_theory.fileio.atomic_write`), and the ensemble summary they report."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vctg_theory.stats import mean_sem_scalar
from vctg_theory.fileio import atomic_write_text, to_jsonable

from .npzfile import write_npz

__all__ = ["ensemble_summary", "write_report", "write_data", "write_fit_json"]


_atomic_write_text = atomic_write_text
_jsonable = to_jsonable  # benchmarks/reproduce_paper.py imports this name (until reworked)


def write_data(path, data: dict) -> None:
    """All measured arrays -> ``path`` (compressed npz, byte-reproducible:
    :func:`vctg_sim.npzfile.write_npz`)."""
    write_npz(path, {k: np.asarray(v) for k, v in data.items()}, compress=True)


def write_fit_json(path, result: dict) -> None:
    _atomic_write_text(Path(path), json.dumps(_jsonable(result), indent=2) + "\n")


def fmt_value(v, e=None, nd=4):
    """``value ± error`` for reports (``n/a`` for None; no error when it is None or non-finite)."""
    if v is None:
        return "n/a"
    if e is None or not np.isfinite(e):
        return f"{v:.{nd}g}"
    return f"{v:.{nd}g} ± {e:.2g}"


def ensemble_summary(data: dict, dim: int) -> dict:
    out = {}
    for k, key in (("phi", "packing_phi"), ("z_minus_ziso", "packing_z_minus_ziso"),
                   ("pressure", "packing_pressure"), ("rattler_fraction", "packing_rattler_fraction"),
                   ("mean_contact_force", "packing_mean_contact_force")):
        m, e = mean_sem_scalar(data[key])
        out[k] = {"mean": m, "sem": e}
    return out


def _fit_lines(L, scene, fitres):
    """The "Fits" section of report.md (appended to ``L``), from the fit schema
    (:meth:`vctg_theory.fit.SelectionResult.summary`)."""
    L.append(f"Backend: `{fitres['backend']}`. Candidate classes: {', '.join(fitres['candidates'])}.\n")
    if fitres.get("objective_note"):
        L.append(f"Objective: {fitres['objective_note']}.\n")
    L.append("| class | k | deviance | ΔAIC | ΔBIC | min p vs larger | adequate |\n|---|---|---|---|---|---|---|")
    for row in fitres["table"]:
        p = row["min_p_vs_larger"]
        L.append(f"| {row['class']} | {row['nfree']} | {row['deviance']:.2f} | {row['delta_aic']:.2f} | "
                 f"{row['delta_bic']:.2f} | {'—' if p is None else f'{p:.3g}'} | "
                 f"{'yes' if row['adequate'] else 'no'} |")
    L.append("")
    sel = fitres["selected"]
    L.append(f"**Selected class: {sel}** — {fitres['rule']}. Lowest BIC: {fitres['chosen_by']['bic']}.\n")
    for t in fitres["lrt"]:
        p = "n/a" if t["p_value"] is None else f"{t['p_value']:.3g}"
        L.append(f"- {t['small']} vs {t['large']}: Δdeviance = {t['delta_deviance']:.2f} on "
                 f"{t['df']} dof, p = {p}")
    L.append("")
    for cls, f in fitres["fits"].items():
        L.append(f"### {cls}{' (selected)' if cls == sel else ''}\n")
        L.append("| parameter | value ± 1σ | 68 % interval |\n|---|---|---|")
        for k, p in f["params"].items():
            if not p["vary"]:
                L.append(f"| {k} | {fmt_value(p['value'])} (held fixed: not identified by these data) | — |")
                continue
            meth = f" ({p['stderr_method']})" if p["stderr_method"] else ""
            ci = p["ci68"]
            cis = "—" if not ci or None in ci else f"[{ci[0]:.4g}, {ci[1]:.4g}] ({p['ci68_method']})"
            if p["at_bound"]:
                cis += " — at its bound: one-sided"
            L.append(f"| {k} | {fmt_value(p['value'], p['stderr'])}{meth} | {cis} |")
        for k, p in f["derived"].items():
            if k in f["params"]:
                continue
            ident = "" if p.get("identified", True) else " (not identified)"
            L.append(f"| {k} (derived) | {fmt_value(p.get('value'), p.get('stderr'))}{ident} | |")
        L.append("")
        for n_ in f["notes"]:
            L.append(f"- {n_}")
        for w in f["warnings"]:
            L.append(f"- warning: {w}")
        if f["notes"] or f["warnings"]:
            L.append("")
        b = f["bootstrap"]
        if b:
            L.append(f"Bootstrap over packings: {b['n']} resamples ({b['n_failed']} failed); the response "
                     "data are held fixed.\n")
            L.append("| parameter | bootstrap std | 16–84 % |\n|---|---|---|")
            for k, st in b["stderr"].items():
                ci = b["ci68"][k] or [None, None]
                L.append(f"| {k} | {fmt_value(st)} | {fmt_value(ci[0])} – {fmt_value(ci[1])} |")
            L.append("")


def write_report(path, scene, summary, fitres, data, timings, ens_info):
    L = []
    L.append(f"# vctg scene `{scene.name}`\n")
    L.append(f"{scene.dim}D, N = {scene.n}, nominal φ = N·A_G = {scene.phi_nominal:.4g} "
             f"(A_G = {scene.phi_nominal / scene.n:.4g}), {summary['n_packings']} packings "
             f"(seed {scene.seed}); measured: {', '.join(scene.measure)}; "
             f"q_max = {scene.q_max:.4g} (1/L).\n")
    L.append("## Ensemble\n")
    s = summary["ensemble"]
    L.append("| quantity | mean ± s.e. |\n|---|---|")
    L.append(f"| φ (after rattler removal) | {fmt_value(s['phi']['mean'], s['phi']['sem'])} |")
    L.append(f"| z − z_iso | {fmt_value(s['z_minus_ziso']['mean'], s['z_minus_ziso']['sem'])} |")
    L.append(f"| pressure P (virial, ε/L^{scene.dim}) | {fmt_value(s['pressure']['mean'], s['pressure']['sem'])} |")
    L.append(f"| rattler fraction | {fmt_value(s['rattler_fraction']['mean'], s['rattler_fraction']['sem'])} |")
    L.append(f"| mean contact force | {fmt_value(s['mean_contact_force']['mean'], s['mean_contact_force']['sem'])} |")
    L.append("")
    L.append(f"Ensemble folder `{ens_info['dir']}`: {ens_info['jammed_now']} packings jammed now, "
             f"{ens_info['reused']} reused; {ens_info['not_converged']} not converged (excluded).\n")
    if "response" in scene.measure:
        L.append(f"Response: F = {scene.response['force']:g} × mean contact force, "
                 f"{int(data['resp_relaxations'])} relaxations ({int(data['resp_unconverged'])} unconverged, "
                 f"{int(data['resp_contacts_broken'])} contacts broken), "
                 f"{int(data['resp_packings_used'])} packings used.\n")
    L.append("## Fits\n")
    if "error" in fitres:
        e = fitres["error"]
        L.append(f"**The fit failed** (`{fitres['backend']}`): `{e['type']}: {e['message']}`. "
                 "No class is selected and no substitute fit was made; the measurements are in "
                 "`data.npz`.\n")
    else:
        _fit_lines(L, scene, fitres)
    warned = [("jamming", w) for w in summary["ensemble_warnings"]] + \
        [("measurement", w) for w in summary["measurement_warnings"]]
    if warned:
        L.append("## Warnings\n")
        L.append("Recorded, not silenced (fit warnings are listed with each fit above).\n")
        L += [f"- {where}: {w}" for where, w in warned]
        L.append("")
    L.append("## Files\n")
    L.append("- `data.npz` — measured arrays (per-packing scalars, C(q) on the lattice, angular "
             "profiles, real-space maps, response maps and angular response).")
    L.append("- `fit.json` — scene, ensemble summary, fits of every class, selection evidence.")
    L.append("- `figures/` — " + ", ".join(f"`{f}`" for f in summary.get("figures", [])))
    L.append("")
    L.append("## Wall time\n")
    L.append(" · ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    L.append("")
    _atomic_write_text(Path(path), "\n".join(L) + "\n")
