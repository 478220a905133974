"""Copy the demo's measured result and wall time into the README (never typed by hand).

    python benchmarks/readme_demo.py RUN_DIR [--note "fresh clone, load 2-4"]
    python benchmarks/readme_demo.py --quick    # the default scene at N = 128 x 4 packings

``RUN_DIR`` is the output folder of a ``vctg demo`` run (``vctg-out``).  Its ``fit.json``
(selected class, moduli) and ``run_log.json`` (wall times) are condensed into
``benchmarks/results/demo.json`` (atomic write) and the README sentence between
``<!-- demo:begin -->`` and ``<!-- demo:end -->`` is regenerated from that file
(``--readme-file``).  ``--quick`` runs the default scene itself, small (under ``--work``),
and writes ``demo_quick.json``: the code path, not the README's numbers.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

from vctg_sim.benchmarking import benchmark_parser, replace_block, write_result
from vctg_sim.scene.run import default_scene_path, load_scene, run_scene, summary_lines
from vctg_theory.defaults import default_q_max

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
WORK = HERE / "work"
README = HERE.parent / "README.md"
MARK_START, MARK_END = "<!-- demo:begin -->", "<!-- demo:end -->"


def condense(run_dir: Path, note: str) -> dict:
    """The demo's numbers from ``run_dir/fit.json`` and ``run_dir/run_log.json``."""
    try:
        fit = json.loads((run_dir / "fit.json").read_text())
        log = json.loads((run_dir / "run_log.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(
            f"readme_demo: cannot read {run_dir}/fit.json and run_log.json: {exc}"
        ) from None
    sel = fit["fit"]["selected"]
    params = fit["fit"]["fits"][sel]["params"]
    ens = fit["ensemble"]
    return {
        "scene": fit["scene"]["name"],
        "selected": sel,
        "n_packings": fit["n_packings"],
        "estimator": fit["scene"]["estimator"],
        "printed": summary_lines(fit, "vctg-out"),
        "params": {
            k: {"value": v["value"], "stderr": v["stderr"]} for k, v in params.items() if v["vary"]
        },
        "phi": ens["phi"]["mean"],
        "z_minus_ziso": ens["z_minus_ziso"]["mean"],
        "wall_s": log["timings_s"]["total"],
        "timings_s": log["timings_s"],
        "cpu_count": os.cpu_count(),
        "load_note": note,
    }


def sentence(r: dict) -> str:
    """The README's block: the lines the demo printed (no timings: those stay in the JSON)."""
    return "\n```text\n" + "\n".join(r["printed"]) + "\n```\n"


def update_readme(text: str, path) -> None:
    replace_block(path, MARK_START, MARK_END, text)


def quick_run(work: Path, n: int = 128, packings: int = 4) -> Path:
    """The default scene at ``n`` grains (same nominal phi, the q_max rule) and ``packings``
    packings, run into ``work / 'demo_quick'``: its folder."""
    sc = load_scene(default_scene_path())
    sc = dataclasses.replace(sc, n=n, packings=packings, q_max=default_q_max(n, sc.dim))
    out = work / "demo_quick"
    run_scene(sc, out, progress=False, figures=False)
    return out


def main(argv=None) -> int:
    ap = benchmark_parser(__doc__, OUT, WORK, quick="run the default scene small", readme=README)
    ap.add_argument("run_dir", type=Path, nargs="?", help="the folder of a `vctg demo` run")
    ap.add_argument("--note", default="this machine", help="where/under what load it was measured")
    a = ap.parse_args(argv)
    if a.run_dir is None and not a.quick:
        ap.error("RUN_DIR: give the output folder of a `vctg demo` run (or --quick)")
    run_dir = quick_run(a.work, 64 if a.smoke else 128) if a.run_dir is None else a.run_dir
    r = condense(run_dir, a.note)
    write_result(a.out / ("demo_quick.json" if a.quick else "demo.json"), r, __file__, a)
    if a.readme or not a.quick:
        update_readme(sentence(r), a.readme_file)
    print(sentence(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
