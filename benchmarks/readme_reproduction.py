"""The README's "Reproduction" section (issue 9 part 5), generated: the paper's table against
ours at the printed and at the matched state, the computed normalisation verdicts, the errata
the derivations found, and the estimator's verdict on 3D nu -- every number copied from
``benchmarks/results/`` and ``derivations/paper_forms.md`` (written by their scripts).

    python benchmarks/readme_reproduction.py [--tag n4096-n2048]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from readme_block import replace_block
from reproduce_analysis import verdict_lines
from reproduce_paper import fmt_value

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
FORMS = HERE.parent / "derivations" / "paper_forms.md"
SCREEN = HERE.parent / "derivations" / "screening_forms.md"
START, END = "<!-- reproduction:begin -->", "<!-- reproduction:end -->"
AFTER = None  # the markers sit at the end of README.md


def errata(path: Path = FORMS) -> tuple[list, list]:
    """``(errata, screening)``: the 'Disagreements' bullets of the generated comparison, split
    into the body/supplement errata and the screening appendix's."""
    text = path.read_text()
    block = text.split("Disagreements:", 1)[1].split("\n| section |", 1)[0]
    items = [m.group(1).strip() for m in re.finditer(r"^- (.+)$", block, flags=re.M)]
    screening = [i for i in items if "(Screening" in i]
    return [i for i in items if i not in screening], screening


def _ratio(r):
    x = r.get("ratios", {}).get("K")
    return "1 (ref)" if x is None else f"{x['ours']:.3f} ± {x['err']:.2g}"


def table(res: dict) -> list:
    rows = {(r["dim"], r["A_G_paper"]): {"printed": r} for r in res["printed"]}
    for r in res["matched"]:
        rows[(r["dim"], r["A_G_paper"])]["matched"] = r
    L = [
        "| dim | A_G | paper: z − z_iso / P_G / K / K÷K_ref / ν | ours at printed A_G: z − z_iso / P_G / K / K÷K_ref "
        "| ours at matched z − z_iso: φ_nom / z − z_iso / P_G / K / K÷K_ref | ν ours (matched): paper protocol / force-balanced |",
        "|---|---|---|---|---|---|",
    ]
    for (d, ag), st in sorted(rows.items()):
        p = st["printed"]["paper"]
        pk = st["printed"].get("ratios", {}).get("K", {}).get("paper", 1.0)
        pnu = (
            "—"
            if p["nu"] is None
            else (f"{p['nu'][0]}–{p['nu'][1]}" if isinstance(p["nu"], list) else f"{p['nu']}")
        )
        cells = [
            f"{d}",
            f"{ag:.3g}",
            f"{p['z_minus_ziso']:.3g} / {p['P_G']:.3g} / {p['K']:.3g} / {pk:.3f} / {pnu}",
        ]
        for state in ("printed", "matched"):
            r = st.get(state)
            if r is None:
                cells.append("not run")
                continue
            s = r["scale_to_paper_N"]
            c = (
                f"{fmt_value(r['z_minus_ziso']['mean'], r['z_minus_ziso']['sem'])} / {r['P_G']['mean'] * s:.3g} / "
                f"{fmt_value(r['K']['value'] * s, r['K']['stderr'] * s)} / {_ratio(r)}"
            )
            cells.append((f"{r['phi_nominal']:.4f} / " if state == "matched" else "") + c)
        m = st.get("matched")
        if m:
            nu, fb = m["nu"], m["force_balanced"].get("nu", {})
            nus = fmt_value(nu["value"], nu.get("stderr")) if nu["identified"] else "not identified"
            fbs = (
                fmt_value(fb.get("value"), fb.get("stderr")) if fb.get("value") is not None else "—"
            )
            cells.append(f"{nus} / {fbs}")
        else:
            cells.append("—")
        L.append("| " + " | ".join(cells) + " |")
    return L


def nu_verdict() -> list:
    """The estimator's verdict on 3D nu from the benchmarks that measured it."""
    L = []
    est = json.loads((RESULTS / "bench_estimator_p3d24.json").read_text())
    v3, st = est["verdict"]["3D"], [s for s in est["states"] if s["dim"] == 3][0]
    nu = v3["nu"]
    L.append(
        f"- Estimator (`bench_estimator_p3d24.json`, 3D N = {st['n']} × {st['n_packings']}, φ = {st['phi_nominal']}, "
        f"q_max·d_small = {', '.join(f'{q:g}' for q in est['qd_grid'])}): ν = "
        f"{min(nu['force_balanced']):.3f}–{max(nu['force_balanced']):.3f} from the force-balanced field, "
        f"{min(nu['paper_leak_modelled']):.3f}–{max(nu['paper_leak_modelled']):.3f} from the paper's field with its leak "
        f"modelled, and {min(nu['paper_leak_ignored']):.4f}–{max(nu['paper_leak_ignored']):.4f} (the bound ½) from the "
        f"paper's field as the paper fitted it."
    )
    bud = json.loads((RESULTS / "bench_budget.json").read_text())
    for b in bud["budgets"]:
        if b["dim"] == 3 and b["estimator"] == "correlations" and "budget" in b:
            n = b["budget"]["nu"]
            L.append(
                f"- Budget (`bench_budget.json`, 3D N = {b['n_max']} × {b['packings_at_n_max']}): ν = {n['value']:.3f} "
                f"± {n['stat']:.3f} (stat) ± {n['syst_total']:.3f} (syst); N → ∞: {n['extrapolated'][0]:.3f} ± "
                f"{n['extrapolated'][1]:.3f}."
            )
    cvr = json.loads((RESULTS / "bench_corr_vs_response.json").read_text())
    for v in cvr["verdicts"]:
        m = re.match(r"- \*\*(.+?)\*\*", v)
        if m and m.group(1).startswith("3D N ="):
            L.append(
                f"- Correlations against response (`bench_corr_vs_response.json`): {m.group(1)}"
            )
    return L


def section(res: dict) -> str:
    cfg = res["config"]
    er, scr = errata()
    L = [
        "",
        "## Reproduction",
        "",
        f"`python benchmarks/reproduce_matched.py` runs every row of the paper's table twice through the scene "
        f"pipeline: at the printed A_G and at the φ_nom where our z − z_iso equals the row's (matching variable "
        f"z − z_iso, law `{cfg['match_law']}` through the printed states; normalisation-free, so P_G and K stay "
        f"free to test). 2D N = {cfg['n']['2']} × {cfg['packings']['2']} packings, 3D N = {cfg['n']['3']} × "
        f"{cfg['packings']['3']} (the paper: 8192 and 27000); P_G and K are scaled to the paper's N (both ∝ N). "
        f"K is fitted with the paper's protocol (mean subtracted, leak not modelled) as the paper did; "
        f"K÷K_ref is relative to 2D A_G = 1.07e-4 / 3D 2.56e-5. From `benchmarks/results/reproduce/"
        f"matched_{res['tag']}.json` (its last pass took {res['wall_s_total'] / 60:.0f} min; finished rows of "
        f"earlier passes are reused).",
        "",
    ]
    L += table(res)
    errs = [
        (r["state"], r["dim"], r["A_G_paper"], r["ratios"]["K"])
        for st in ("printed", "matched")
        for r in res[st]
        if "K" in r.get("ratios", {})
    ]
    bad = [e for e in errs if not e[3]["ok"]]
    L += [
        "",
        f"Statistical error of the K ratios: {min(e[3]['rel_err'] for e in errs) * 100:.1f}–"
        f"{max(e[3]['rel_err'] for e in errs) * 100:.1f} % (target {cfg['max_ratio_err'] * 100:.0f} %)"
        + (
            "; above the target: "
            + ", ".join(
                f"{d}D A_G {a:.3g} ({s}) {x['rel_err'] * 100:.1f} %, would need "
                f"{x['packings_needed']} packings"
                for s, d, a, x in bad
            )
            if bad
            else ""
        )
        + ".",
    ]
    L += [
        "",
        "Normalisations, tested by computation at the matched state (printed state in the JSON):",
        "",
    ]
    L += [v for v in verdict_lines({"normalisation": {"matched": res["normalisation"]["matched"]}})]
    L += [
        "",
        f"Errata the derivations found in the paper's body and supplement ({len(er)}; from "
        "`derivations/paper_forms.md`, generated by `derivations/derive_paper_forms.py`):",
        "",
    ]
    L += [f"- {e}" for e in er]
    L += [
        "",
        f"The screening appendix adds {len(scr)} more disagreements (`derivations/paper_forms.md`, "
        "`derivations/screening_forms.md`).",
        "",
        "The estimator's verdict on 3D ν (the paper's table says ν ≈ 0.40, its text ν ≈ ½): the ½ is what the "
        "mean-subtracted field gives; the force-balanced field gives ν < ½ with errors:",
        "",
    ]
    L += nu_verdict()
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tag", default="n4096-n2048")
    args = ap.parse_args(argv)
    path = RESULTS / "reproduce" / f"matched_{args.tag}.json"
    try:
        res = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        print(
            f"readme_reproduction: cannot read {path} ({exc}); run benchmarks/reproduce_matched.py first",
            file=sys.stderr,
        )
        return 2
    replace_block(START, END, section(res), after=AFTER)
    print(f"README.md: Reproduction section from {path.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
