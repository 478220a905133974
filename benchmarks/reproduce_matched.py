"""The paper's table at matched state (issue 9 part 4): every row run twice -- at the printed
A_G and at the nominal packing fraction that matches the row's z - z_iso -- and the candidate
normalisations tested by computation.

    python benchmarks/reproduce_matched.py --quick        # 2D N=512, 3D N=512, 4 packings (smoke)
    python benchmarks/reproduce_matched.py                # 2D N=4096 x 6, 3D N=2048 x 10

Protocol (written here so the JSON, the Markdown and the README say the same thing):

1. **Printed state.** Each shipped paper scene (``vctg_sim/scenes/paper/``) is run through
   :func:`vctg_sim.scene.run.run_scene` at ``N`` grains with the row's nominal packing fraction
   ``phi_nom = N_paper A_G`` (so ``A_G = phi_nom / N``), the paper's correlation protocol
   (mean subtracted, leak not modelled -- as the paper fitted) and ``systematics =
   ["protocol"]``, which refits the same packings with the force-balanced field.
2. **Matching variable: z - z_iso** (contacts per non-rattler minus 2d). It is
   normalisation-free -- P_G and K are what is being tested, so matching on them would
   assume the answer.  Per dimension the printed states' z - z_iso(phi_nom) are fitted with
   ``z - z_iso = a (phi_nom - phi_c)^(1/2)`` (weighted least squares; exactly determined by
   the two 3D rows) and each row's matched ``phi_nom = phi_c + (z_paper / a)^2``.
3. **Matched state.** The same scene at that ``phi_nom`` (same seeds, N, packings); the
   achieved z - z_iso is reported against the target in units of its error.
4. **Ratios** K(A_G)/K(1.07e-4) and P_G(A_G)/P_G(1.07e-4) in 2D, K(2.44e-5)/K(2.56e-5) in 3D,
   with the quadrature error of independent ensembles (the rows share seeds, so their
   errors are positively correlated and this overstates the ratio error).  A ratio whose
   statistical error exceeds ``--max-ratio-err`` (5 %) is flagged, with the packings it
   would need.
5. **Normalisation tests** (:mod:`reproduce_analysis`): computed from the rows' JSON only.

Scene folders are resumable (``--workdir/<scene>_<tag>/``); results go to
``--out/matched_<tag>.{json,md,png}``.  2D N = 8192 (the paper's) is in reach
(``--n2d 8192``) but costs ~2.5x; 3D N = 27000 is not, so K is compared at the paper's N by
``K ∝ N`` (no 1/N in C(q)) with the finite-size slope of ``K N / P_G^2`` measured by
``bench_budget.py`` (``benchmarks/results/bench_budget.json``) quoted as the correction.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import reproduce_analysis as ana
from reproduce_paper import REF, SCENES, paper_row, resized, row_result

from vctg_sim.scene.run import load_scene, run_scene
from vctg_theory.fileio import write_json

HERE = Path(__file__).resolve().parent


def row_with_force_balanced(scene, res, data_path, ref) -> dict:
    """:func:`reproduce_paper.row_result` plus the force-balanced refit of the same packings
    (the budget's protocol variant) and the ensemble's non-rattler phi spread."""
    r = row_result(scene, res, data_path, ref)
    budget = res["fit"].get("budget") or {}
    alt = [v for v in budget.get("variants", []) if v["source"] == "protocol"]
    if alt and "values" in alt[0]:
        v, s = alt[0]["values"], alt[0]["stat"]
        r["force_balanced"] = {
            "label": alt[0]["label"],
            "K": {"value": v["K"], "stderr": s["K"]},
            "nu": {"value": v.get("nu"), "stderr": s.get("nu")},
        }
    else:
        r["force_balanced"] = {
            "error": alt[0].get("error", "no protocol variant") if alt else "no budget"
        }
    r["shortfall"] = res.get("shortfall")
    return r


def run_rows(scenes, table, args, tag, phi_match=None, progress=True) -> list:
    """Run ``scenes`` (at the printed state, or at ``phi_match[scene.name]``) and return rows."""
    rows = []
    for sc in scenes:
        n = args.n2d if sc.dim == 2 else args.n3d
        pk = args.packings_2d if sc.dim == 2 else args.packings_3d
        sc = resized(sc, n, pk, args.centres)
        ref = paper_row(sc, table)
        sc = dataclasses.replace(sc, systematics=("protocol",))
        state = "printed"
        if phi_match is not None:
            sc = dataclasses.replace(
                sc, name=f"{sc.name}-matched", phi=phi_match[ref_key(ref)], A_G=None
            )
            state = "matched"
        d = Path(args.workdir) / f"{sc.name}_{tag}"
        print(
            f"[{state}] {sc.name}: N = {sc.n}, phi_nom = {sc.phi_nominal:.5f}, {sc.packings} packings "
            f"-> {d}",
            flush=True,
        )
        t = time.perf_counter()
        res = finished_run(sc, d)
        reused = res is not None
        if not reused:
            res = run_scene(sc, d, progress=progress)
        r = row_with_force_balanced(sc, res, d / "data.npz", ref)
        r["state"], r["wall_s"], r["reused"] = state, time.perf_counter() - t, reused
        rows.append(r)
    return rows


SAME_RUN_KEYS = (
    "name",
    "dim",
    "n",
    "phi",
    "A_G",
    "packings",
    "seed",
    "measure",
    "q_max",
    "classes",
    "systematics",
    "correlation_protocol",
    "leak",
)


def finished_run(scene, d: Path):
    """The earlier result in ``d`` (fit.json + run_log.json) when it was made by the same scene
    (the keys of ``SAME_RUN_KEYS`` and the response force/centres), else None: a rerun that
    adds packings to other rows does not re-measure the finished ones."""
    try:
        res = json.loads((d / "fit.json").read_text())
        log = json.loads((d / "run_log.json").read_text())
    except (OSError, ValueError):
        return None
    old, new = res.get("scene", {}), json.loads(json.dumps(scene.to_dict()))
    same = all(old.get(k) == new.get(k) for k in SAME_RUN_KEYS) and all(
        old.get("response", {}).get(k) == new.get("response", {}).get(k)
        for k in ("force", "max_centres")
    )
    return {**res, **log} if same and not res["fit"].get("error") else None


def ref_key(ref: dict) -> str:
    return f"{ref['dim']}d-{ref['A_G']:.3g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--quick", action="store_true", help="2D and 3D at N = 512, 4 packings, 2 centres"
    )
    ap.add_argument("--n2d", type=int, default=4096)
    ap.add_argument("--n3d", type=int, default=2048)
    ap.add_argument("--packings-2d", type=int, default=6)
    ap.add_argument("--packings-3d", type=int, default=10)
    ap.add_argument("--centres", type=int, default=4, help="response disc centres per packing")
    ap.add_argument("--max-ratio-err", type=float, default=0.05)
    ap.add_argument("--only", choices=("2d", "3d"), default=None)
    ap.add_argument("--workdir", default=str(HERE / "work" / "reproduce"))
    ap.add_argument("--out", default=str(HERE / "results" / "reproduce"))
    ap.add_argument("--tag", default=None)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument(
        "--match-from",
        default=None,
        help="reuse the matched phi_nom of an earlier result JSON (so that a rerun with more "
        "packings extends the same matched ensembles)",
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.n2d, args.n3d, args.packings_2d, args.packings_3d, args.centres = 512, 512, 4, 4, 2
    tag = args.tag or ("quick" if args.quick else f"n{args.n2d}-n{args.n3d}")
    try:
        table = json.loads(REF.read_text())["rows"]
    except (OSError, ValueError, KeyError) as exc:
        print(f"reproduce_matched: cannot read the paper table {REF} ({exc})", file=sys.stderr)
        return 2
    scenes = [load_scene(p) for p in sorted(SCENES.glob("*.toml"))]
    scenes = [s for s in scenes if args.only is None or f"{s.dim}d" == args.only]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = {
        "tag": tag,
        "argv": sys.argv[1:] if argv is None else list(argv),
        "reference": str(REF),
        "config": {
            "n": {"2": args.n2d, "3": args.n3d},
            "packings": {"2": args.packings_2d, "3": args.packings_3d},
            "centres": args.centres,
            "max_ratio_err": args.max_ratio_err,
            "matching": "z_minus_ziso",
            "match_law": "z - z_iso = a (phi_nom - phi_c)^(1/2)",
        },
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "loadavg_start": [round(x, 2) for x in os.getloadavg()],
        },
    }
    progress = not args.no_progress
    printed = run_rows(scenes, table, args, tag, progress=progress)
    res["printed"] = printed
    res["matching"] = ana.match_states(printed)
    phi_match = {
        k: m["phi_match"] for k, m in res["matching"]["rows"].items() if m.get("phi_match")
    }
    if args.match_from:
        try:
            frozen = json.loads(Path(args.match_from).read_text())["matching"]["rows"]
        except (OSError, ValueError, KeyError) as exc:
            print(
                f"reproduce_matched: cannot read --match-from {args.match_from} ({exc})",
                file=sys.stderr,
            )
            return 2
        phi_match = {k: m["phi_match"] for k, m in frozen.items() if m.get("phi_match")}
        res["matching"]["frozen_from"] = {"file": str(args.match_from), "phi_match": phi_match}
    todo = [
        s
        for s in scenes
        if ref_key(paper_row(resized(s, args.n2d if s.dim == 2 else args.n3d), table)) in phi_match
    ]
    res["matched"] = run_rows(todo, table, args, tag, phi_match=phi_match, progress=progress)
    ana.add_ratios(res, args.max_ratio_err)
    res["normalisation"] = ana.normalisation_tests(res)
    res["wall_s_total"] = time.perf_counter() - t0
    res["machine"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    stem = out / f"matched_{tag}"
    write_json(stem.with_suffix(".json"), res)
    ana.write_markdown(stem.with_suffix(".md"), res)
    ana.make_figure(stem.with_suffix(".png"), res)
    print(f"wrote {stem}.json, .md, .png in {res['wall_s_total']:.0f} s")
    for line in ana.summary_lines(res):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
