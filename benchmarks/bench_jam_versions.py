"""Benchmark: jam() of this checkout against an earlier commit, same run, fresh processes.

    python benchmarks/bench_jam_versions.py                      # baseline 04fe3d9, default rows
    python benchmarks/bench_jam_versions.py --baseline COMMIT --rows 2:1024:0.88:3,3:4096:0.69:1
    python benchmarks/bench_jam_versions.py --readme             # README line from the saved JSON
    python benchmarks/bench_jam_versions.py --quick              # 2D N=256, one seed

The baseline is exported with ``git archive`` into a temporary folder; every packing is its
own ``python`` process, with the two codes alternating first; each records CPU seconds
(``time.process_time``) of ``jam(dim, n, phi, seed, ftol=1e-10)``, its FIRE iterations and a
checksum of the positions.  Reported per row: CPU ratio baseline/current, iteration ratio,
and µs per iteration ratio (which separates the cost of an iteration from the number of
iterations, e.g. after a change of FIRE parameters), with ranges over seeds, and the load
average around each run.  Results: ``benchmarks/results/bench_jam_versions.json``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, bullet, replace_block, write_result

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OUT = Path(HERE) / "results"
README = Path(ROOT) / "README.md"

ROWS = "2:1024:0.88:3,2:8192:0.88:2,3:4096:0.69:1"
ROWS_QUICK = "2:256:0.88:1"
ROWS_SMOKE = "2:64:0.88:1"
# jam's home: vctg_sim.packing.jammed since the subpackages, vctg_sim.packing before
CHILD = (
    "import time, numpy as np\n"
    "try:\n    from vctg_sim.packing.jammed import jam\n"
    "except ImportError:\n    from vctg_sim.packing import jam\n"
    "t = time.process_time(); "
    "p = jam({dim}, {n}, phi={phi}, seed={seed}, ftol=1e-10); c = time.process_time() - t; "
    "print(c, p.n_iter, int(p.converged), float(np.abs(p.positions).sum()))"
)


# the current code with its Newton polish switched off (fire's last default, newton_below):
# separates the cost of an iteration from the polish's saving of iterations
NO_POLISH = (
    "import vctg_sim.packing.minimizers as M; assert "
    "M.fire.__code__.co_varnames[M.fire.__code__.co_argcount - 1]"
    " == 'newton_below'; M.fire.__defaults__ = M.fire.__defaults__[:-1] + (None,); "
)


def run(path, dim, n, phi, seed, prefix=""):
    la = os.getloadavg()[0]
    out = subprocess.run(
        [sys.executable, "-c", prefix + CHILD.format(dim=dim, n=n, phi=phi, seed=seed)],
        capture_output=True,
        text=True,
        cwd=tempfile.gettempdir(),
        env=dict(os.environ, PYTHONPATH=path),
    )
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else "no output"}
    cpu, it, conv, chk = out.stdout.split()
    return {
        "cpu_s": float(cpu),
        "n_iter": int(it),
        "converged": bool(int(conv)),
        "checksum": float(chk),
        "load_before": la,
        "load_after": os.getloadavg()[0],
    }


def _row_text(r, tag=""):
    c, i, u = r["cpu_ratio" + tag], r["iter_ratio" + tag], r["us_per_iter_ratio" + tag]
    same = r.get("same_packings" + tag) or []
    return (
        f"CPU {c[0]:.2f}x ({c[1]:.2f}-{c[2]:.2f}), iterations {i[0]:.2f}x, us per iteration "
        f"{u[0]:.2f}x" + (", the same packings bit for bit" if same and all(same) else "")
    )


def readme_text(d, name="bench_jam_versions.json") -> str:
    rows = "; ".join(
        f"{r['dim']}D N={r['n']} ({r['seeds']} seeds): {_row_text(r)}"
        + (
            f" [without the Newton polish: {_row_text(r, '_no_polish')}]"
            if r.get("cpu_ratio_no_polish")
            else ""
        )
        for r in d["rows"]
        if r["cpu_ratio"]
    )
    loads = [
        x
        for r in d["runs"]
        for w in ("baseline", "current", "current_no_polish")
        if w in r and "load_before" in r[w]
        for x in (r[w]["load_before"], r[w]["load_after"])
    ]
    return (
        f"**Simulator against commit {d['baseline']}** (`bench_jam_versions.py`: the baseline "
        "exported "
        f"with git archive, fresh interleaved processes, jam() to {d['ftol']:g}, load "
        f"{min(loads):.1f}-"
        f"{max(loads):.1f}; ratios baseline/current, median and range over seeds): {rows}. "
        f"(From `benchmarks/results/{name}`.)"
    )


def main(argv=None):
    ap = benchmark_parser(__doc__, OUT, quick="2D N=256, one seed", readme=README)
    ap.add_argument("--baseline", default="04fe3d9")
    ap.add_argument("--rows", default=None, help=f"dim:n:phi:seeds,... (default {ROWS})")
    ap.add_argument(
        "--no-polish",
        action="store_true",
        help="also run the current code without its Newton polish",
    )
    args = ap.parse_args(argv)
    if args.replot:
        print("bench_jam_versions: no figure to redraw (the result is a table: --readme)")
        return 0
    if args.readme:
        text = ""
        for name in sorted(
            f
            for f in os.listdir(args.out)
            if f.startswith("bench_jam_versions") and f.endswith(".json")
        ):
            with open(os.path.join(args.out, name)) as fh:
                text += bullet(readme_text(json.load(fh), name))
        replace_block(
            args.readme_file,
            "<!-- bench_jam_versions:begin -->",
            "<!-- bench_jam_versions:end -->",
            text,
            after="<!-- fire_variants:end -->",
        )
        print(f"{args.readme_file}: bench_jam_versions block")
        return 0
    text = args.rows or ((ROWS_SMOKE if args.smoke else ROWS_QUICK) if args.quick else ROWS)
    rows = [
        tuple(t(v) for t, v in zip((int, int, float, int), r.split(":"), strict=True))
        for r in text.split(",")
    ]
    rev = subprocess.run(
        ["git", "-C", ROOT, "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        arch = subprocess.run(["git", "-C", ROOT, "archive", args.baseline], capture_output=True)
        if arch.returncode != 0:
            sys.exit(
                f"bench_jam_versions: cannot export --baseline {args.baseline!r}: "
                + arch.stderr.decode().strip()
            )
        subprocess.run(["tar", "-x", "-C", tmp], input=arch.stdout, check=True)
        paths = {"baseline": tmp, "current": ROOT, "current_no_polish": ROOT}
        codes = ["baseline", "current"] + (["current_no_polish"] if args.no_polish else [])
        runs, table = [], []
        for dim, n, phi, k in rows:
            recs = []
            for seed in range(k):
                order = codes if seed % 2 == 0 else codes[::-1]
                rec = {"dim": dim, "n": n, "phi": phi, "seed": seed}
                for who in order:
                    rec[who] = run(
                        paths[who],
                        dim,
                        n,
                        phi,
                        seed,
                        NO_POLISH if who == "current_no_polish" else "",
                    )
                print(json.dumps(rec), flush=True)
                recs.append(rec)
            ok = [r for r in recs if all("error" not in r[c] for c in codes)]
            row = {"dim": dim, "n": n, "phi": phi, "seeds": k, "errors": len(recs) - len(ok)}
            for cur, tag in (("current", ""), ("current_no_polish", "_no_polish")):
                if cur not in codes:
                    continue
                for name, f in (
                    ("cpu_ratio", lambda r, cur=cur: r["baseline"]["cpu_s"] / r[cur]["cpu_s"]),
                    ("iter_ratio", lambda r, cur=cur: r["baseline"]["n_iter"] / r[cur]["n_iter"]),
                    (
                        "us_per_iter_ratio",
                        lambda r, cur=cur: (
                            (r["baseline"]["cpu_s"] / r["baseline"]["n_iter"])
                            / (r[cur]["cpu_s"] / r[cur]["n_iter"])
                        ),
                    ),
                ):
                    v = [f(r) for r in ok]
                    row[name + tag] = [float(np.median(v)), min(v), max(v)] if v else None
                row["same_packings" + tag] = [
                    r["baseline"]["checksum"] == r[cur]["checksum"] for r in ok
                ]
            table.append(row)
            runs += recs
    res = {"baseline": args.baseline, "current": rev, "ftol": 1e-10, "rows": table, "runs": runs}
    path = os.path.join(
        args.out,
        "bench_jam_versions"
        + ("" if args.baseline == "04fe3d9" else "_" + args.baseline)
        + ("_quick" if args.quick else "")
        + ".json",
    )
    write_result(path, res, __file__, args)
    for r in table:
        if r["cpu_ratio"]:
            print(
                f"{r['dim']}D N={r['n']} ({r['seeds']} seeds): CPU baseline/current "
                f"{r['cpu_ratio'][0]:.2f}x ({r['cpu_ratio'][1]:.2f}-{r['cpu_ratio'][2]:.2f}), "
                "iterations "
                f"{r['iter_ratio'][0]:.2f}x, us/iteration {r['us_per_iter_ratio'][0]:.2f}x"
            )
    print("wrote", path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
