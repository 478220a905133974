"""Copy the demo's measured result and wall time into the README (never typed by hand).

    python benchmarks/readme_demo.py RUN_DIR [--note "fresh clone, load 2-4"]

``RUN_DIR`` is the output folder of a ``vctg demo`` run (``vctg-out``).  Its ``fit.json``
(selected class, moduli) and ``run_log.json`` (wall times) are condensed into
``benchmarks/results/demo.json`` (atomic write) and the README sentence between
``<!-- demo:begin -->`` and ``<!-- demo:end -->`` is regenerated from that file.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from readme_block import replace_block

from vctg_sim.scene.report import fmt_value
from vctg_theory.fileio import write_json

HERE = Path(__file__).resolve().parent
RESULT = HERE / "results" / "demo.json"
README = HERE.parent / "README.md"
MARK_START, MARK_END = "<!-- demo:begin -->", "<!-- demo:end -->"


def condense(run_dir: Path, note: str) -> dict:
    """The demo's numbers from ``run_dir/fit.json`` and ``run_dir/run_log.json``."""
    try:
        fit = json.loads((run_dir / "fit.json").read_text())
        log = json.loads((run_dir / "run_log.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"readme_demo: cannot read {run_dir}/fit.json and run_log.json: {exc}")
    sel = fit["fit"]["selected"]
    params = fit["fit"]["fits"][sel]["params"]
    ens = fit["ensemble"]
    return {
        "scene": fit["scene"]["name"],
        "selected": sel,
        "n_packings": fit["n_packings"],
        "protocol": fit["scene"]["correlation_protocol"],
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
    moduli = ", ".join(
        f"{k} = {fmt_value(p['value'], p['stderr'])}" for k, p in r["params"].items()
    )
    return (
        f"Measured ({r['load_note']}): {r['wall_s']:.0f} s wall; {r['n_packings']} packings at "
        f"φ = {r['phi']:.4f}, z − z_iso = {r['z_minus_ziso']:.3f}; correlations protocol "
        f"`{r['protocol']}`; selected class **{r['selected']}** ({moduli}). "
        f"(From `benchmarks/results/demo.json`, written by `benchmarks/readme_demo.py`.)"
    )


def update_readme(text: str) -> None:
    replace_block(MARK_START, MARK_END, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--note", default="this machine", help="where/under what load it was measured")
    a = ap.parse_args(argv)
    r = condense(a.run_dir, a.note)
    write_json(RESULT, r)
    update_readme(sentence(r))
    print(sentence(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
