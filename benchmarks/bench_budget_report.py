"""Text, chart and README paragraph of ``benchmarks/bench_budget.py`` (the error budget of K
and nu, issue 9 part 3), from its JSON only: every number printed here is copied from
``benchmarks/results/bench_budget[_quick].json``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from readme_block import bullet, replace_block

from vctg_theory.fileio import atomic_write, atomic_write_text

README = Path(__file__).resolve().parent.parent / "README.md"
MARK_START, MARK_END = "<!-- budget:begin -->", "<!-- budget:end -->"
SCREEN_END = "<!-- bench_screening:end -->"  # the budget paragraph goes after this block
MODULI = ("K", "nu")
SOURCES = ("q_max", "protocol", "N", "force", "centres")


def fmt(v, e=None, nd=3):
    if v is None:
        return "—"
    return f"{v:.{nd}g}" + ("" if e is None else f" ± {e:.2g}")


def size(b, m, x) -> str:
    """An error of modulus ``m``: K in % of K, nu absolute; tiny values as a bound."""
    if m == "K":
        x = 100 * x / b["value"]
        return "< 0.01 %" if x < 0.01 else f"{x:.2g} %"
    return "< 1e-4" if x < 1e-4 else f"{x:.2g}"


def src_cell(b, m, s) -> str:
    x = b["syst"][s]
    if x is not None:
        return size(b, m, x) + ("" if b["status"][s] in ("ok",) or s == "N" else " (partial)")
    st = b["status"][s]
    return (
        "n/a"
        if st.startswith("n/a")
        else "not run"
        if st.startswith("not run")
        else st.split(":")[0]
    )


def largest(b) -> str:
    s = max((s for s in SOURCES if b["syst"][s] is not None), key=lambda s: b["syst"][s])
    return s


def modulus_text(b, m) -> str:
    sym = "K" if m == "K" else "ν"
    big = largest(b)
    return (
        f"{sym} = {b['value']:.3g} ± {size(b, m, b['stat'])} (stat) ± {size(b, m, b['syst_total'])} "
        f"(syst; largest {big} {size(b, m, b['syst'][big])}; syst/stat = {b['syst_total'] / b['stat']:.1f})"
    )


def readme_paragraph(res) -> str:
    cfg = res["config"]
    parts = []
    for e in res["budgets"]:
        if "error" in e:
            parts.append(f"{e['label']}: no budget ({e['error']})")
            continue
        ek, en = e["budget"]["K"], e["budget"]["nu"]
        parts.append(
            f"{e['label']} (φ = {cfg[str(e['dim'])]['phi']}, N = {e['n_max']} × {e['packings_at_n_max']}): "
            f"{modulus_text(ek, 'K')}, {modulus_text(en, 'nu')}; 1/N → 0: K·N/P² = "
            f"{fmt(*ek['extrapolated_k'])} (at N = {e['n_max']}: {fmt(*ek['k_at_N_max'])}), "
            f"ν = {fmt(*en['extrapolated'])}"
        )
    sizes = sorted({int(n) for d in ("2", "3") for n in cfg[d]["sizes"]})
    return (
        f"**Error budget** (`benchmarks/bench_budget.py`{' --quick' if res['quick'] else ''}; chart and "
        f"tables `{res['files']['md']}`, `.png`). Stat: the fit's error over packings. Syst, each the "
        "largest |shift| of the value: q_max (refits at 0.7, 0.85 q_max), protocol (the paper's "
        "mean-subtracted field with its leak modelled), N (largest N against the linear 1/N extrapolation of "
        f"a series N = {sizes[0]}–{sizes[-1]} at fixed q_max·d_small), response force "
        f"({min(cfg['forces']):g}–{max(cfg['forces']):g} × mean contact force) and centres "
        f"({cfg['centres'][0]} vs {cfg['centres'][1]}) at N = {cfg['n_ref']}; total in quadrature, a scale "
        "rather than an interval. K errors in % of K, ν absolute. "
        + "; ".join(parts)
        + "."
        + "".join(excess_scatter(e) for e in res["budgets"] if "error" not in e)
    )


def excess_scatter(e) -> str:
    """A sentence when a modulus scatters over the N series beyond its statistical errors."""
    out = ""
    for key, sym in (("k", "K·N/P²"), ("nu", "ν")):
        x = e["extrapolation"][key]
        if x["dof"] > 0 and x["chi2"] / x["dof"] > 3:
            out += (
                f" {e['label']}: {sym} over N scatters beyond its statistical errors (χ²/dof = "
                f"{x['chi2']:.2g}/{x['dof']} about a + b/N; the extrapolation's error is scaled by "
                f"{x['err_scale']:.1f}), so either its stat error is too small by about that factor or {sym} "
                "depends on N in a way a + b/N does not follow."
            )
    return out


def verdict(res) -> str:
    """Which source dominates, per estimator and modulus (computed from the budgets)."""
    out = []
    for e in res["budgets"]:
        if "error" in e:
            continue
        for m in MODULI:
            b = e["budget"][m]
            big = largest(b)
            out.append(
                f"{e['label']} {'K' if m == 'K' else 'ν'}: largest systematic {big} "
                f"({b['syst'][big] / b['stat']:.1f}× stat), syst total / stat = "
                f"{b['syst_total'] / b['stat']:.1f}"
            )
    return "Dominant sources: " + "; ".join(out) + "."


def write_markdown(res, path):
    L = [
        f"# Error budget of K and ν ({'quick' if res['quick'] else 'full'})\n",
        f"Every number is in `{res['files']['json']}`. " + readme_paragraph(res) + "\n",
        res["verdict"] + "\n",
        "Rules: " + "; ".join(res["rules"]) + ".\n",
    ]
    for e in res["budgets"]:
        L.append(f"## {e['label']}\n")
        if "error" in e:
            L.append(f"No budget: {e['error']}.\n")
            continue
        L += [
            f"At N = {e['n_max']} × {e['packings_at_n_max']} packings, q_max d_small = {e['qd']:.3g}. "
            "K columns in % of K, ν absolute.\n",
            "| modulus | value | stat | " + " | ".join(SOURCES) + " | syst total | 1/N → 0 |",
            "|---" * (len(SOURCES) + 5) + "|",
        ]
        for m in MODULI:
            b = e["budget"][m]
            stat, tot = size(b, m, b["stat"]), size(b, m, b["syst_total"])
            ex = (
                f"K·N/P² = {fmt(*b['extrapolated_k'])} (N_max: {fmt(*b['k_at_N_max'])})"
                if m == "K"
                else fmt(*b["extrapolated"])
            )
            L.append(
                f"| {'K' if m == 'K' else 'ν'} | {b['value']:.4g} | {stat} | "
                + " | ".join(src_cell(b, m, s) for s in SOURCES)
                + f" | {tot} | {ex} |"
            )
        notes = [
            f"{s_}: {b['status'][s_]}"
            for s_ in SOURCES
            if b["status"][s_] not in ("ok",) and s_ != "N"
        ]
        if e["dim"] == 2:
            bn, bk = e["budget"]["nu"]["syst"], e["budget"]["K"]["syst"]
            nu_z = max(bn["q_max"] or 0, bn["protocol"] or 0)
            k_z = max(bk["force"] or 0, bk["centres"] or 0) / e["budget"]["K"]["value"]
            L += [
                "",
                f"In 2D the correlations fix K_2D alone and the response ν alone, so ν does not move with "
                f"q_max or the protocol (largest shift {nu_z:.1g}) and K not with the response force or centres "
                f"(largest relative shift {k_z:.1g}): zero up to the optimiser's tolerance.",
            ]
        if notes:
            L += ["", "Sources not (fully) measured: " + "; ".join(notes) + "."]
        L += [
            "",
            "Finite-size series (shifts: q_max / protocol, K in %):\n",
            "| N × packings | q_max (1/L) | q_max d_small | P (ε/L^d) | z − z_iso | K | K shifts | K·N/P² | ν | "
            "ν shifts | refits failed | response: relaxations, centres/packing, unconverged, contacts broken | wall s |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        byname = {r["name"]: r for r in res["rows"]}
        for nm in e["series"]:
            r = byname[nm]
            p = r["params"]

            def shifts(m):
                return " / ".join(
                    "failed" if p[m]["syst"][s_] is None else size(p[m], m, p[m]["syst"][s_])
                    for s_ in ("q_max", "protocol")
                )

            rs = r.get("response")
            resp = (
                "—"
                if rs is None
                else (
                    f"{rs['relaxations']}, {np.mean(rs['centres_per_packing']):.2g}, "
                    f"{rs['unconverged']}, {rs['contacts_broken']}"
                )
            )
            L.append(
                f"| {r['n']} × {r['packings']} | {r['q_max']:.4g} | {r['qd']:.3g} | {fmt(*r['pressure'], 4)} | "
                f"{fmt(*r['z_minus_ziso'])} | {fmt(p['K']['value'], p['K']['stat'])} | {shifts('K')} | "
                f"{fmt(*r['k'])} | {fmt(p['nu']['value'], p['nu']['stat'])} | {shifts('nu')} | "
                f"{', '.join(r['budget_failed']) or '—'} | {resp} | {r['wall_s']:.0f} |"
            )
        x = e["extrapolation"]
        L += [
            "",
            f"Extrapolation (weighted least squares in 1/N): K·N/P² → {fmt(x['k']['value'], x['k']['err'])} "
            f"(χ²/dof = {x['k']['chi2']:.2g}/{x['k']['dof']}), ν → {fmt(x['nu']['value'], x['nu']['err'])} "
            f"(χ²/dof = {x['nu']['chi2']:.2g}/{x['nu']['dof']}).\n",
        ]
        for src in ("force", "centres"):
            for v in e["variants"][src]:
                L.append(
                    f"- {src} variant at N = {e['n_ref']} (F = {v['force']:g} f̄, {v['centres']} centres): "
                    f"K {100 * v['K_rel_shift']:+.2g} %, ν {v['nu_shift']:+.2g}"
                )
        for c in e["centres_not_run"]:
            L.append(f"- centres variant not run at N = {c['n']}: {c['reason']}")
        L.append("")
    if res["failed"]:
        L += (
            ["## Scenes that failed\n"]
            + [f"- {f['name']}: {f['error']}" for f in res["failed"]]
            + [""]
        )
    L.append(
        f"Wall time {res['time_s']:.0f} s ({res['workers']} workers); load average "
        f"{res['machine']['loadavg']} → {res['machine']['loadavg_end']}."
    )
    atomic_write_text(path, "\n".join(L) + "\n")


# ----------------------------------------------------------------------------- chart
def chart(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    es = [e for e in res["budgets"] if "error" not in e]
    fig, axs = plt.subplots(
        len(es), 4, figsize=(17, 3.6 * len(es)), squeeze=False, layout="constrained"
    )
    cols = {
        "stat": "#000000",
        "q_max": "#0072B2",
        "protocol": "#D55E00",
        "N": "#009E73",
        "force": "#CC79A7",
        "centres": "#E69F00",
        "syst total": "#777777",
    }
    byname = {r["name"]: r for r in res["rows"]}
    for row, e in zip(axs, es):
        for ax, m in zip(row[:2], MODULI):
            b = e["budget"][m]
            scale = 100 / b["value"] if m == "K" else 1.0
            names = ["stat"] + list(SOURCES) + ["syst total"]
            vals = [b["stat"]] + [b["syst"][s] for s in SOURCES] + [b["syst_total"]]
            for i, (nm, v) in enumerate(zip(names, vals)):
                if v is None:
                    ax.text(
                        i,
                        0,
                        src_cell(b, m, nm),
                        ha="center",
                        va="bottom",
                        fontsize=7,
                        color="0.4",
                        rotation=90,
                    )
                    continue
                ax.bar(i, v * scale, color=cols[nm], hatch="//" if nm == "syst total" else None)
                ax.text(
                    i,
                    v * scale,
                    size(b, m, v).replace(" %", ""),
                    ha="center",
                    va="bottom",
                    fontsize=6,
                )
            ax.set_xticks(range(len(names)), names, rotation=30, fontsize=8)
            ax.set_ylabel("% of K" if m == "K" else "absolute (ν)")
            ax.set_title(
                f"{e['label']}: {'K' if m == 'K' else 'ν'} = {b['value']:.4g} (N = {e['n_max']})",
                fontsize=8,
            )
        for ax, key in ((row[2], "k"), (row[3], "nu")):
            rs = [byname[nm] for nm in e["series"]]
            x = np.array([1 / r["n"] for r in rs])
            if key == "k":
                y, s = np.array([r["k"][0] for r in rs]), np.array([r["k"][1] for r in rs])
            else:
                y = np.array([r["params"]["nu"]["value"] for r in rs])
                s = np.array([r["params"]["nu"]["stat"] for r in rs])
            ex = e["extrapolation"][key]
            ax.errorbar(x, y, s, fmt="o", color="#0072B2", capsize=3, label="measured (± stat)")
            xx = np.linspace(0, x.max() * 1.05, 50)
            ax.plot(xx, ex["value"] + ex["slope"] * xx, "--", color="0.4", label="a + b/N")
            ax.errorbar(
                [0],
                [ex["value"]],
                [ex["err"]],
                fmt="s",
                color="#D55E00",
                capsize=3,
                label=f"1/N → 0: {ex['value']:.3g} ± {ex['err']:.2g}"
                + (
                    f" (error × {ex['err_scale']:.1f}: χ²/dof = {ex['chi2']:.2g}/{ex['dof']})"
                    if ex["err_scale"] > 1
                    else ""
                ),
            )
            for r, xi, yi in zip(rs, x, y):
                ax.annotate(
                    str(r["n"]), (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=7
                )
            ax.set_xlabel("1/N")
            ax.set_ylabel("K·N/P²" if key == "k" else "ν")
            ax.set_xlim(left=-0.03 * x.max())
            ax.set_title(
                f"{e['label']}: {'K·N/P²' if key == 'k' else 'ν'} vs 1/N (q_max d_small = {e['qd']:.2g})",
                fontsize=8,
            )
            ax.legend(fontsize=7)
    fig.suptitle(
        f"Error budget at φ = {res['config']['2']['phi']} (2D) and {res['config']['3']['phi']} (3D): "
        "stat vs each systematic; 1/N extrapolation",
        fontsize=10,
    )
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)


def update_readme(paragraph: str) -> None:
    replace_block(MARK_START, MARK_END, bullet(paragraph), after=SCREEN_END)
