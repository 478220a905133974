"""Analysis of ``reproduce_matched.py`` from its rows only (no simulation here): the state
matching in z - z_iso, the normalisation-free ratios, the candidate normalisations tested by
computation, and the Markdown table and figure.  Every number comes from the run's JSON.

Each table row (``reproduce_paper.row_result``) carries ``paper`` (the printed row),
``z_minus_ziso``/``P_G``/``phi`` as ``{mean, sem}`` over packings, ``K`` (the paper's
protocol, as the paper fitted) and ``force_balanced`` (the same packings refitted with the
force-balanced field), and ``scale_to_paper_N`` (K and P_G grow like N at fixed phi).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from reproduce_paper import fmt_value
from scipy import stats

from vctg_theory.fileio import atomic_write_text

HERE = Path(__file__).resolve().parent
BUDGET = HERE / "results" / "bench_budget.json"
REF_A_G = {2: 1.07e-4, 3: 2.56e-5}
CANDIDATE_FACTORS = (1.0, 2.0, 4.0)  # same convention; +-q counted twice; P = tr sigma (d^2 in 2D)
PULL_OK = 2.0
P_CONSTANT = 0.01


def key(r) -> str:
    return f"{r['dim']}d-{r['A_G_paper']:.3g}"


# -- matching -------------------------------------------------------------------------------


def fit_sqrt_law(phi, z, z_err):
    """Weighted fit of ``z^2 = A phi + B`` (i.e. ``z = a (phi - phi_c)^(1/2)``, ``a^2 = A``,
    ``phi_c = -B/A``) to points ``phi [k]``, ``z [k] +- z_err [k]``; returns
    ``(A, B, cov [2, 2], chi2, dof)`` with ``cov`` scaled by chi2/dof when that exceeds 1."""
    phi, z, e = (np.asarray(v, float) for v in (phi, z, z_err))
    y, sy = z**2, 2 * z * e
    X = np.stack([phi, np.ones_like(phi)], axis=1)
    W = 1 / sy**2
    cov = np.linalg.inv(X.T @ (W[:, None] * X))
    A, B = cov @ (X.T @ (W * y))
    chi2 = float(np.sum(W * (y - X @ [A, B]) ** 2))
    dof = len(phi) - 2
    if dof > 0 and chi2 / dof > 1:
        cov = cov * chi2 / dof
    return float(A), float(B), cov, chi2, dof


def match_states(rows: list) -> dict:
    """Per dimension, the square-root law through the printed states, and per row the
    ``phi_nom`` at which it reaches the paper's z - z_iso (with its error from the law's
    covariance; ``extrapolated`` when the target is outside the fitted z range)."""
    out = {"dims": {}, "rows": {}}
    for d in (2, 3):
        rs = [r for r in rows if r["dim"] == d]
        if len(rs) < 2:
            continue
        phi = [r["phi_nominal"] for r in rs]
        z = [r["z_minus_ziso"]["mean"] for r in rs]
        ze = [r["z_minus_ziso"]["sem"] or 1e-3 for r in rs]
        A, B, cov, chi2, dof = fit_sqrt_law(phi, z, ze)
        if A <= 0:
            out["dims"][str(d)] = {"error": f"z - z_iso does not grow with phi_nom (A = {A:.3g})"}
            continue
        out["dims"][str(d)] = {
            "a": math.sqrt(A),
            "phi_c": -B / A,
            "A": A,
            "B": B,
            "cov": cov.tolist(),
            "chi2": chi2,
            "dof": dof,
        }
        for r in rs:
            zt = r["paper"]["z_minus_ziso"]
            pm = (zt**2 - B) / A
            jac = np.array([-(zt**2 - B) / A**2, -1 / A])
            out["rows"][key(r)] = {
                "z_target": zt,
                "phi_match": pm,
                "phi_match_err": float(np.sqrt(jac @ cov @ jac)),
                "phi_printed": r["phi_nominal"],
                "extrapolated": not (min(z) <= zt <= max(z)),
            }
    return out


# -- ratios ---------------------------------------------------------------------------------


def _rel(v, e):
    return (e or 0.0) / v if v else float("nan")


def ratio(a, ea, b, eb):
    """``a/b`` and its error for independent ``a +- ea``, ``b +- eb``."""
    r = a / b
    return r, abs(r) * math.hypot(_rel(a, ea), _rel(b, eb))


def add_ratios(res: dict, max_err: float) -> None:
    """In place, per state: K, K (force-balanced) and P_G relative to the dimension's
    reference row (2D A_G = 1.07e-4, 3D 2.56e-5), ours with errors and the paper's; a ratio
    whose relative error exceeds ``max_err`` gets ``ok = False`` and ``packings_needed``."""
    for state in ("printed", "matched"):
        rows = res.get(state, [])
        for d, ag in REF_A_G.items():
            ref = [r for r in rows if r["dim"] == d and math.isclose(r["A_G_paper"], ag)]
            if not ref:
                continue
            f = ref[0]
            for r in rows:
                if r["dim"] != d or r is f:
                    continue
                out = {}
                for name, get in (
                    ("K", lambda x: (x["K"]["value"], x["K"]["stderr"], x["paper"]["K"])),
                    ("P_G", lambda x: (x["P_G"]["mean"], x["P_G"]["sem"], x["paper"]["P_G"])),
                    (
                        "K_force_balanced",
                        lambda x: (
                            x["force_balanced"]["K"]["value"],
                            x["force_balanced"]["K"]["stderr"],
                            x["paper"]["K"],
                        ),
                    ),
                ):
                    try:
                        (a, ea, pa), (b, eb, pb) = get(r), get(f)
                    except (KeyError, TypeError):
                        continue
                    v, e = ratio(a, ea, b, eb)
                    rel = e / abs(v)
                    out[name] = {
                        "ours": v,
                        "err": e,
                        "rel_err": rel,
                        "paper": pa / pb,
                        "pull": (v - pa / pb) / e if e else None,
                        "ok": rel <= max_err,
                        "packings_needed": int(
                            math.ceil(r["packings"] * max(1.0, (rel / max_err) ** 2))
                        ),
                    }
                r["ratios"] = out


# -- normalisation tests -------------------------------------------------------------------


def weighted_constant(v, e) -> dict:
    """Weighted mean of ``v +- e``, its error (scaled by sqrt(chi2/dof) when > 1), chi2, dof
    and the p-value of 'all equal'."""
    v, e = np.asarray(v, float), np.asarray(e, float)
    w = 1 / e**2
    m = float(np.sum(w * v) / np.sum(w))
    chi2 = float(np.sum(w * (v - m) ** 2))
    dof = v.size - 1
    s = float(1 / math.sqrt(np.sum(w)) * (math.sqrt(chi2 / dof) if dof and chi2 > dof else 1.0))
    return {
        "mean": m,
        "err": s,
        "chi2": chi2,
        "dof": dof,
        "p_constant": float(stats.chi2.sf(chi2, dof)) if dof else None,
        "values": v.tolist(),
        "errs": e.tolist(),
    }


def finite_size_factors() -> dict:
    """``K N / P_G^2`` at the paper's N over its value at our N, from the finite-size series of
    ``bench_budget.json`` (``a + b/N``); ``{}`` where that file or dimension is missing."""
    try:
        budgets = json.loads(BUDGET.read_text())["budgets"]
    except (OSError, ValueError, KeyError):
        return {}
    out = {}
    for b in budgets:
        ex = b.get("extrapolation", {}).get("k")
        if ex and str(b["dim"]) not in out:
            out[str(b["dim"])] = {
                "a": ex["value"],
                "b": ex["slope"],
                "b_err": ex["slope_err"],
                "series": b.get("series"),
                "source": str(BUDGET.relative_to(HERE.parent)),
            }
    return out


def _fs(fs, d, n, n_paper):
    """Finite-size factor f(N_paper)/f(N) and its error (slope error only)."""
    if str(d) not in fs:
        return 1.0, None
    a, b, be = fs[str(d)]["a"], fs[str(d)]["b"], fs[str(d)]["b_err"]
    f = (a + b / n_paper) / (a + b / n)
    df = abs((1 / n_paper - 1 / n) / (a + b / n)) * be
    return f, df


def normalisation_tests(res: dict) -> dict:
    """The candidate normalisations of issue 9 part 4, each a computed verdict:

    * ``factor_2d``: K_paper / K_ours (ours at the paper's N) per 2D row -- constant (p >
      0.01)?  Which of ``CANDIDATE_FACTORS`` lies within 2 sigma of the mean?  Also for the
      dimensionless K N / P_G^2, which removes any difference in P_G.
    * ``gap_3d``: K_ours / K_paper per 3D row: direction, size, and whether one factor fits
      both rows.
    * ``pressure``: P_G,paper / P_G,ours per row against the hypotheses 1 and 1/phi (phi the
      paper's column) -- the '3D P_G is virial / phi' observation.
    * ``k_column_3d``: the exponent alpha of K ∝ P_G^alpha between the two 3D rows, paper
      vs ours, and the 2D exponents of both, to test the internal consistency of the
      table's 3D K column.
    """
    fs = finite_size_factors()
    out = {
        "finite_size": fs,
        "rules": {
            "pull_ok": PULL_OK,
            "p_constant": P_CONSTANT,
            "candidate_factors": list(CANDIDATE_FACTORS),
        },
    }
    for state in ("printed", "matched"):
        rows = res.get(state, [])
        t = {}
        r2 = [r for r in rows if r["dim"] == 2]
        if r2:
            c = [r["paper"]["K"] / (r["K"]["value"] * r["scale_to_paper_N"]) for r in r2]
            ce = [ci * _rel(r["K"]["value"], r["K"]["stderr"]) for ci, r in zip(c, r2)]
            dl = [r["K_N_over_P2_paper"] / r["K_N_over_P2"] for r in r2]
            de = [
                di
                * math.hypot(
                    _rel(r["K"]["value"], r["K"]["stderr"]),
                    2 * _rel(r["P_G"]["mean"], r["P_G"]["sem"]),
                )
                for di, r in zip(dl, r2)
            ]
            fsf, fse = _fs(fs, 2, r2[0]["N"], 8192)
            tk, td = weighted_constant(c, ce), weighted_constant(dl, de)
            for tt in (tk, td):
                tt["constant"] = tt["p_constant"] is not None and tt["p_constant"] > P_CONSTANT
                tt["pulls"] = {f"{f:g}": (tt["mean"] - f) / tt["err"] for f in CANDIDATE_FACTORS}
                # a factor can explain the rows only if one factor fits them all
                tt["consistent_factors"] = [
                    f
                    for f in CANDIDATE_FACTORS
                    if tt["constant"] and abs(tt["mean"] - f) / tt["err"] < PULL_OK
                ]
            t["factor_2d"] = {
                "K": tk,
                "K_N_over_P2": td,
                "rows": [key(r) for r in r2],
                "finite_size_factor": [fsf, fse],
            }
        r3 = sorted([r for r in rows if r["dim"] == 3], key=lambda r: r["A_G_paper"])
        if r3:
            g = [r["K"]["value"] * r["scale_to_paper_N"] / r["paper"]["K"] for r in r3]
            ge = [gi * _rel(r["K"]["value"], r["K"]["stderr"]) for gi, r in zip(g, r3)]
            t["gap_3d"] = {
                "rows": [key(r) for r in r3],
                "ours_over_paper": g,
                "err": ge,
                "direction": ["ours larger" if x > 1 else "ours smaller" for x in g],
                "one_factor": weighted_constant(g, ge) if len(g) > 1 else None,
                "finite_size_factor": list(_fs(fs, 3, r3[0]["N"], 27000)),
            }
            if len(g) > 1:
                t["gap_3d"]["one_factor"]["constant"] = (
                    t["gap_3d"]["one_factor"]["p_constant"] > P_CONSTANT
                )
        pr = {}
        for d in (2, 3):
            rd = [r for r in rows if r["dim"] == d]
            if not rd:
                continue
            rp = [r["paper"]["P_G"] / (r["P_G"]["mean"] * r["scale_to_paper_N"]) for r in rd]
            rpe = [x * _rel(r["P_G"]["mean"], r["P_G"]["sem"]) for x, r in zip(rp, rd)]
            inv_phi = [1 / r["paper"]["phi"] for r in rd]
            pr[str(d)] = {
                "rows": [key(r) for r in rd],
                "paper_over_ours": rp,
                "err": rpe,
                "pull_same": [(x - 1) / e for x, e in zip(rp, rpe)],
                "pull_over_phi": [(x - ip) / e for x, e, ip in zip(rp, rpe, inv_phi)],
                "one_over_phi": inv_phi,
            }
            for h in ("same", "over_phi"):
                pr[str(d)][f"holds_{h}"] = all(abs(p) < PULL_OK for p in pr[str(d)][f"pull_{h}"])
        t["pressure"] = pr
        if len(r3) == 2:
            a, b = r3
            lp = math.log(b["P_G"]["mean"] / a["P_G"]["mean"])
            al = math.log(b["K"]["value"] / a["K"]["value"]) / lp
            ale = math.hypot(
                _rel(a["K"]["value"], a["K"]["stderr"]), _rel(b["K"]["value"], b["K"]["stderr"])
            ) / abs(lp)
            alp = math.log(b["paper"]["K"] / a["paper"]["K"]) / math.log(
                b["paper"]["P_G"] / a["paper"]["P_G"]
            )
            col = {
                "alpha_ours": al,
                "alpha_ours_err": ale,
                "alpha_paper": alp,
                "pull_paper_vs_ours": (alp - al) / ale,
                "K_N_over_P2_paper": [r["K_N_over_P2_paper"] for r in r3],
                "K_N_over_P2_ours": [r["K_N_over_P2"] for r in r3],
            }
            if len(r2) >= 2:
                lx = np.log([r["paper"]["P_G"] for r in r2])
                col["alpha_paper_2d"] = float(
                    np.polyfit(lx, np.log([r["paper"]["K"] for r in r2]), 1)[0]
                )
                lo = np.log([r["P_G"]["mean"] for r in r2])
                w = 1 / np.array([_rel(r["K"]["value"], r["K"]["stderr"]) for r in r2])
                col["alpha_ours_2d"] = float(
                    np.polyfit(lo, np.log([r["K"]["value"] for r in r2]), 1, w=w)[0]
                )
            col["consistent"] = abs(col["pull_paper_vs_ours"]) < PULL_OK
            t["k_column_3d"] = col
        out[state] = t
    return out


# -- text and figure -------------------------------------------------------------------------


def _nu(r):
    nu = r["nu"]
    if not nu["identified"]:
        return "not identified"
    ci = nu.get("ci68")
    if nu.get("stderr") is None and ci and None not in ci:
        return f"{nu['value']:.3g} [{ci[0]:.3g}, {ci[1]:.3g}]"
    return fmt_value(nu["value"], nu["stderr"])


def row_line(r, match) -> str:
    p, s = r["paper"], r["scale_to_paper_N"]
    z = r["z_minus_ziso"]
    zpull = (z["mean"] - p["z_minus_ziso"]) / z["sem"] if z["sem"] else float("nan")
    fb = r["force_balanced"]
    kfb = fmt_value(fb["K"]["value"] * s, (fb["K"]["stderr"] or 0) * s) if "K" in fb else "—"
    rk = r.get("ratios", {}).get("K")
    rat = (
        (
            f"{rk['paper']:.3f} / {rk['ours']:.3f} ± {rk['err']:.2g}"
            + ("" if rk["ok"] else " (> 5 %)")
        )
        if rk
        else "ref"
    )
    pnu = (
        "—"
        if p["nu"] is None
        else (f"{p['nu'][0]}–{p['nu'][1]}" if isinstance(p["nu"], list) else f"{p['nu']}")
    )
    return (
        f"| {r['dim']} | {p['A_G']:.3g} | {r['state']} | {r['phi_nominal']:.4f} | {r['N']} × {r['packings']} | "
        f"{p['z_minus_ziso']:.3g} / {fmt_value(z['mean'], z['sem'])} ({zpull:+.1f}σ) | {p['phi']:.3f} / "
        f"{fmt_value(r['phi']['mean'], r['phi']['sem'], 4)} | {p['P_G']:.3g} / {fmt_value(r['P_G']['mean'] * s, (r['P_G']['sem'] or 0) * s)} | "
        f"{p['K']:.3g} / {fmt_value(r['K']['value'] * s, (r['K']['stderr'] or 0) * s)} | {kfb} | {rat} | {pnu} / {_nu(r)} |"
    )


def _fs_text(fs, n_paper) -> str:
    f, e = fs
    if e is None:
        return ""
    return (
        f" Finite size (bench_budget's K N/P_G² = a + b/N series) moves K from our N to N = {n_paper} "
        f"by a factor {f:.3f} ± {e:.2g}."
    )


def verdict_lines(res) -> list:
    L = []
    for state in ("printed", "matched"):
        t = res["normalisation"].get(state, {})
        if "factor_2d" in t:
            fk, fd = t["factor_2d"]["K"], t["factor_2d"]["K_N_over_P2"]
            L.append(
                f"- **2D factor ({state}):** K_paper/K_ours = {fk['mean']:.3g} ± {fk['err']:.2g} "
                f"(per row {', '.join(f'{v:.3g}' for v in fk['values'])}; constant: "
                f"{'yes' if fk['constant'] else 'no'}, p = {fk['p_constant']:.2g}); on K N/P_G² "
                f"{fd['mean']:.3g} ± {fd['err']:.2g} (p = {fd['p_constant']:.2g}). Candidate factors "
                f"within {PULL_OK:g}σ: K {fk['consistent_factors'] or 'none'}, K N/P_G² {fd['consistent_factors'] or 'none'} "
                f"(pulls of K: {', '.join(f'{c} {p:+.1f}σ' for c, p in fk['pulls'].items())}; statistical errors only)."
                + _fs_text(t["factor_2d"]["finite_size_factor"], 8192)
            )
        if "gap_3d" in t:
            g = t["gap_3d"]
            of = g["one_factor"]
            L.append(
                f"- **3D gap ({state}):** K_ours/K_paper = "
                + ", ".join(
                    f"{v:.3g} ± {e:.2g} ({k})"
                    for v, e, k in zip(g["ours_over_paper"], g["err"], g["rows"])
                )
                + (
                    f"; one factor for both rows: {'yes' if of['constant'] else 'no'} (χ² = {of['chi2']:.3g}, "
                    f"p = {of['p_constant']:.2g})"
                    if of
                    else ""
                )
                + "."
                + _fs_text(g["finite_size_factor"], 27000)
            )
        for d, pr in t.get("pressure", {}).items():
            L.append(
                f"- **P_G normalisation {d}D ({state}):** P_paper/P_ours = "
                + ", ".join(f"{v:.3f} ± {e:.2g}" for v, e in zip(pr["paper_over_ours"], pr["err"]))
                + f" against 1 (pulls {', '.join(f'{p:+.1f}' for p in pr['pull_same'])}) and 1/φ_paper "
                f"(pulls {', '.join(f'{p:+.1f}' for p in pr['pull_over_phi'])}): P_paper = P_virial "
                f"{'holds' if pr['holds_same'] else 'fails'}, P_paper = P_virial/φ "
                f"{'holds' if pr['holds_over_phi'] else 'fails'}."
            )
        if "k_column_3d" in t:
            c = t["k_column_3d"]
            L.append(
                f"- **3D K column ({state}):** K ∝ P_G^α between the two 3D rows: paper α = {c['alpha_paper']:.3g}, "
                f"ours {c['alpha_ours']:.3g} ± {c['alpha_ours_err']:.2g} ({c['pull_paper_vs_ours']:+.1f}σ); 2D rows: "
                f"paper {c.get('alpha_paper_2d', float('nan')):.3g}, ours {c.get('alpha_ours_2d', float('nan')):.3g}. "
                f"The table's 3D K column is {'consistent' if c['consistent'] else 'not consistent'} with the "
                f"K–P_G scaling of the same states."
            )
    return L


def write_markdown(path: Path, res: dict) -> None:
    cfg = res["config"]
    L = [
        f"# The paper's table at printed and at matched state (`{res['tag']}`)\n",
        f"`benchmarks/reproduce_matched.py {' '.join(res['argv'])}`. Matching variable: **z − z_iso** "
        f"(law {cfg['match_law']}, fitted to the printed states per dimension). P_G and K at the paper's N "
        "(× N_paper/N). Each cell paper / ours (± s.e. over packings); the z cell gives ours − paper in σ. "
        "K: the paper's protocol (mean subtracted, leak not modelled); K_fb: the same packings, force-balanced field.\n",
        "| dim | A_G | state | φ_nom | N × packings | z − z_iso | φ | P_G | K | K_fb | K/K(ref) paper / ours | ν |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["printed"] + res["matched"]:
        L.append(row_line(r, res["matching"]))
    L += ["", "## State matching", ""]
    for d, m in res["matching"]["dims"].items():
        if "error" in m:
            L.append(f"- {d}D: {m['error']}")
            continue
        L.append(
            f"- {d}D: a = {m['a']:.4g}, φ_c = {m['phi_c']:.5f} (χ²/dof = {m['chi2']:.3g}/{m['dof']})."
        )
    if "frozen_from" in res["matching"]:
        L.append(
            f"- The matched runs use the φ_nom of `{res['matching']['frozen_from']['file']}` (the first pass; "
            "this pass added packings to the same ensembles), so the φ_nom below can differ from the ones run "
            "in the 4th decimal."
        )
    for k, m in res["matching"]["rows"].items():
        L.append(
            f"- {k}: target z − z_iso = {m['z_target']:.3g}: φ_nom {m['phi_printed']:.4f} → "
            f"{m['phi_match']:.4f} ± {m['phi_match_err']:.2g}"
            + (" (extrapolated)" if m["extrapolated"] else "")
        )
    L += ["", "## Normalisation tests (computed)", ""] + verdict_lines(res)
    fs = res["normalisation"].get("finite_size", {})
    for d, f in fs.items():
        L.append(
            f"- Finite size ({d}D, {f['source']}): K N/P_G² = {f['a']:.3g} + ({f['b']:.3g} ± {f['b_err']:.2g})/N; "
            "the factor to the paper's N is given per test (`finite_size_factor`)."
        )
    bad = [
        (s, k, r)
        for s in ("printed", "matched")
        for r in res.get(s, [])
        for k, v in r.get("ratios", {}).items()
        if k == "K" and not v["ok"]
    ]
    L += [
        "",
        "Ratio errors above the target: "
        + (
            ", ".join(
                f"{k} {r['dim']}D A_G {r['A_G_paper']:.3g} ({s}): {100 * r['ratios'][k]['rel_err']:.1f} %, needs "
                f"{r['ratios'][k]['packings_needed']} packings"
                for s, k, r in bad
            )
            if bad
            else "none"
        )
        + ".",
        "",
        f"Wall time {res['wall_s_total']:.0f} s; load average {res['machine']['loadavg_start']} → "
        f"{res['machine']['loadavg_end']}.",
        "",
    ]
    atomic_write_text(path, "\n".join(L) + "\n")


def summary_lines(res) -> list:
    return verdict_lines(res)


def make_figure(path: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(13.5, 3.8))
    for d, mk in ((2, "o"), (3, "s")):
        m = res["matching"]["dims"].get(str(d))
        for state, fill in (("printed", "none"), ("matched", None)):
            rs = [r for r in res.get(state, []) if r["dim"] == d]
            if rs:
                axs[0].errorbar(
                    [r["phi_nominal"] for r in rs],
                    [r["z_minus_ziso"]["mean"] for r in rs],
                    yerr=[r["z_minus_ziso"]["sem"] or 0 for r in rs],
                    fmt=mk,
                    mfc=fill,
                    capsize=2,
                    label=f"{d}D {state}",
                )
        if m and "error" not in m:
            x = np.linspace(
                m["phi_c"] + 1e-5,
                max(r["phi_nominal"] for r in res["printed"] + res["matched"] if r["dim"] == d)
                + 0.003,
                200,
            )
            axs[0].plot(x, m["a"] * np.sqrt(x - m["phi_c"]), "k-", lw=0.7)
        for r in [r for r in res["printed"] if r["dim"] == d]:
            axs[0].axhline(r["paper"]["z_minus_ziso"], color="C3", lw=0.5, ls=":")
    axs[0].set_xlabel("φ_nom")
    axs[0].set_ylabel("z − z_iso (dotted: paper's rows)")
    axs[0].legend(fontsize=7)
    r2p = sorted([r for r in res["printed"] if r["dim"] == 2], key=lambda r: r["A_G_paper"])
    if r2p:
        A = [r["A_G_paper"] for r in r2p]
        axs[1].plot(
            A,
            [r["ratios"]["K"]["paper"] if "ratios" in r else 1.0 for r in r2p],
            "k*-",
            label="paper",
        )
        for state, mk in (("printed", "o"), ("matched", "D")):
            rs = sorted(
                [r for r in res.get(state, []) if r["dim"] == 2], key=lambda r: r["A_G_paper"]
            )
            axs[1].errorbar(
                [r["A_G_paper"] for r in rs],
                [r["ratios"]["K"]["ours"] if "ratios" in r else 1.0 for r in rs],
                yerr=[r["ratios"]["K"]["err"] if "ratios" in r else 0 for r in rs],
                fmt=mk + "-",
                capsize=2,
                label=f"ours, {state}",
            )
        axs[1].set_yscale("log")
        axs[1].set_xticks(A, [f"{a * 1e4:.2f}" for a in A])
        axs[1].set_xlabel("row A_G (2D, units 1e-4)")
        axs[1].set_ylabel("K / K(A_G = 1.07e-4)")
        axs[1].legend(fontsize=7)
    for i, (state, mk) in enumerate((("printed", "o"), ("matched", "D"))):
        rs = res.get(state, [])
        x = np.arange(len(rs)) + 0.15 * i
        c = [r["paper"]["K"] / (r["K"]["value"] * r["scale_to_paper_N"]) for r in rs]
        ce = [ci * _rel(r["K"]["value"], r["K"]["stderr"]) for ci, r in zip(c, rs)]
        axs[2].errorbar(x, c, yerr=ce, fmt=mk, capsize=2, label=state)
        if i == 0:
            axs[2].set_xticks(
                np.arange(len(rs)),
                [f"{r['dim']}D {r['A_G_paper']:.3g}" for r in rs],
                rotation=30,
                fontsize=7,
            )
    for f in CANDIDATE_FACTORS:
        axs[2].axhline(f, color="gray", lw=0.5, ls="--")
    axs[2].set_yscale("log")
    axs[2].set_ylabel("K_paper / K_ours (paper's N)")
    axs[2].legend(fontsize=7)
    fig.suptitle(f"Paper table at printed and matched z − z_iso ({res['tag']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
