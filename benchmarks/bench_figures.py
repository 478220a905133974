"""Figure time of a scene run, before and after the fixed-layout figures, on the same data.

    python benchmarks/bench_figures.py [--quick] [--repeats 3] [--before REV]

1. Runs the demo scene (``vctg_sim/scenes/default.toml``: 2D, N = 1024, correlations and
   response) and the shipped 3D scene (``vctg_sim/scenes/3d_classes.toml``: N = 1024,
   correlations and Hessian) without figures into ``benchmarks/work/figures/<scene>/``, or
   reuses that run when its ``fit.json`` holds the same scene.  ``--quick``: a small 2D
   (N = 256, 4 packings) and 3D (N = 256, 3 packings) scene instead.
2. Times :func:`vctg_sim.scene.figures.scene_figures` on the saved ``data.npz`` /
   ``fit.json``, each timing in a fresh Python process (as a run pays it: the matplotlib
   import and the first draw included; numpy and the package already imported):

   * ``before``: the figure modules as of commit ``--before`` (read with ``git show``, run
     beside the current package);
   * ``after``: the current figures with the scene's ``workers`` (the default of a run);
   * ``after_serial``: the current figures in one process (``workers = 1``), with the time
     of every figure.

   Each variant ``--repeats`` times (quick: once, and ``before`` only for the 2D scene);
   wall time (min and median) and CPU time of the process and its workers.

Writes ``benchmarks/results/bench_figures[_quick].json`` (the machine's load average before
and after: the machine is shared, so wall times rise with the load) and its chart
``bench_figures[_quick].png`` (wall time per variant and scene against the targets, each
serial variant split by figure; ``--replot`` redraws it from the saved result), and leaves
the last figures of every variant in ``benchmarks/work/figures/<scene>/figures_<variant>/``.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from vctg_sim.benchmarking import benchmark_parser, read_result, save_figure, write_result
from vctg_sim.scene.run import load_scene, parse_scene, run_scene

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

OUT = HERE / "results"
WORK = HERE / "work" / "figures"
#: the last commit before the fixed-layout figures
BEFORE = "1e01127"
SCENES = {
    "full": {
        "demo": ROOT / "vctg_sim" / "scenes" / "default.toml",
        "3d": ROOT / "vctg_sim" / "scenes" / "3d_classes.toml",
    },
    "quick": {
        "demo": {
            "name": "bench-figures-2d",
            "dim": 2,
            "n": 256,
            "phi": 0.88,
            "packings": 4,
            "seed": 0,
            "measure": ["correlations", "response"],
            "classes": ["isotropic", "square"],
            "response": {"max_centres": 2},
        },
        "3d": {
            "name": "bench-figures-3d",
            "dim": 3,
            "n": 256,
            "phi": 0.7,
            "packings": 3,
            "seed": 0,
            "measure": ["correlations", "hessian"],
            "classes": ["isotropic", "cubic"],
        },
    },
}
MODULES = ("figures", "figures_mechanics")
#: wall-time targets of all figures of a scene on a 2-core machine (s)
TARGETS = {"demo": 3.0, "3d": 5.0}
VARIANT_LABELS = {
    "before": "before",
    "after": "after (scene workers)",
    "after_serial": "after, serial",
}


def scene_of(spec):
    return load_scene(spec) if isinstance(spec, Path) else parse_scene(spec, source="bench")


def ensure_run(tag, scene, out: Path) -> dict:
    """Run ``scene`` without figures into ``out`` unless ``out/fit.json`` holds it already."""
    fit = out / "fit.json"
    if fit.is_file():
        try:
            if json.loads(fit.read_text())["scene"] == json.loads(json.dumps(scene.to_dict())):
                return {"scene": tag, "reused": True, "run_s": None}
        except (ValueError, KeyError):
            pass
    t = time.perf_counter()
    run_scene(scene, out, progress=False, figures=False)
    return {"scene": tag, "reused": False, "run_s": time.perf_counter() - t}


def before_package(rev: str) -> Path:
    """A folder with the figure modules of ``rev`` as ``before_figures*.py`` (their
    imports of each other renamed), importable beside the current package."""
    d = WORK / f"before_{rev}"
    d.mkdir(parents=True, exist_ok=True)
    for m in MODULES:
        src = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{rev}:vctg_sim/scene/{m}.py"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        for o in MODULES:
            src = src.replace(f"vctg_sim.scene.{o} import", f"before_{o} import")
        (d / f"before_{m}.py").write_text(src)
    return d


def time_once(variant, scene_spec, run_dir: Path, fig_dir: Path, before_dir) -> dict:
    """One timing in a fresh interpreter (this script with ``--child``)."""
    cmd = [sys.executable, __file__, "--child", variant, str(run_dir), str(fig_dir)]
    cmd += [json.dumps(scene_spec) if isinstance(scene_spec, dict) else str(scene_spec)]
    env = dict(os.environ, MPLBACKEND="Agg")
    if before_dir is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(before_dir), env.get("PYTHONPATH", "")])
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    if r.returncode:
        raise RuntimeError(f"{variant} timing failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def child(variant, run_dir, fig_dir, scene_arg) -> None:
    """Time ``scene_figures`` of ``variant`` once on the saved run; prints one JSON line."""
    import numpy as np

    spec = json.loads(scene_arg) if scene_arg.startswith("{") else Path(scene_arg)
    scene = scene_of(spec)
    with np.load(Path(run_dir) / "data.npz", allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    fitres = json.loads((Path(run_dir) / "fit.json").read_text())["fit"]
    if variant == "before":
        import before_figures as mod
    else:
        from vctg_sim.scene import figures as mod
    kw = {} if variant == "before" else {"workers": 1 if variant == "after_serial" else None}
    marks = []
    c0 = time.process_time()
    t0 = time.perf_counter()
    paths = mod.scene_figures(
        scene,
        data,
        fitres,
        fig_dir,
        progress=lambda n: marks.append((n, time.perf_counter())),
        **kw,
    )
    wall = time.perf_counter() - t0
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = time.process_time() - c0 + kids.ru_utime + kids.ru_stime
    per = {}
    if variant != "after":  # one process: the figures follow one another
        ends = [t for _, t in marks[1:]] + [t0 + wall]
        per = {n: round(e - t, 3) for (n, t), e in zip(marks, ends)}
    out = {"wall_s": wall, "cpu_s": cpu, "figures": [Path(p).name for p in paths], "per": per}
    print(json.dumps(out))


def summary(rows) -> dict:
    walls = [r["wall_s"] for r in rows]
    return {
        "wall_s_min": min(walls),
        "wall_s_median": statistics.median(walls),
        "cpu_s_median": statistics.median(r["cpu_s"] for r in rows),
        "runs": len(rows),
        "figures": rows[-1]["figures"],
        "per_figure_s": rows[-1]["per"],
    }


def plot(result: dict, path: Path) -> None:
    """Bar chart of ``result``: wall time (min over repeats) per scene and variant, the
    serial variants stacked by figure (each figure's share of the median run), the target
    of each scene dashed, the load average in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(result["scenes"])
    fig, axes = plt.subplots(1, len(scenes), figsize=(3.4 * len(scenes), 3.4), squeeze=False)
    names = sorted(
        {
            f
            for e in result["scenes"].values()
            for r in e.values()
            if isinstance(r, dict)
            for f in r.get("per_figure_s", {})
        }
    )
    colours = {f: plt.cm.tab10(i % 10) for i, f in enumerate(names)}
    drawn = set()
    for ax, tag in zip(axes[0], scenes):
        entry = result["scenes"][tag]
        variants = [v for v in VARIANT_LABELS if v in entry]
        for i, v in enumerate(variants):
            row = entry[v]
            per = row.get("per_figure_s") or {}
            total = sum(per.values())
            if per and total > 0:
                # each figure's share of the measured wall time
                bottom = 0.0
                for f in names:
                    if f not in per:
                        continue
                    h = row["wall_s_min"] * per[f] / total
                    label = f if f not in drawn else None
                    drawn.add(f)
                    ax.bar(i, h, bottom=bottom, color=colours[f], width=0.7, label=label)
                    bottom += h
            else:
                ax.bar(i, row["wall_s_min"], color="0.6", width=0.7)
            ax.text(
                i,
                row["wall_s_min"],
                f"{row['wall_s_min']:.2f} s",
                ha="center",
                va="bottom",
                fontsize=8,
            )
        if tag in TARGETS:
            ax.axhline(TARGETS[tag], color="k", ls="--", lw=1)
            ax.text(
                len(variants) - 0.5,
                TARGETS[tag],
                f"target {TARGETS[tag]:.0f} s",
                ha="right",
                va="bottom",
                fontsize=8,
            )
        top = max([entry[v]["wall_s_min"] for v in variants] + [TARGETS.get(tag, 0.0)])
        ax.set_ylim(0, 1.18 * top)  # room for the value labels under the title
        ax.set_xticks(range(len(variants)))
        ax.set_xticklabels([VARIANT_LABELS[v] for v in variants], fontsize=8, rotation=15)
        ax.set_ylabel("wall time of all figures (s)", fontsize=9)
        ax.set_title(
            f"{tag}: {entry['dim']}D, N = {entry['n']}, {entry['packings']} packings", fontsize=9
        )
        ax.tick_params(labelsize=8)
    load = result["machine"].get("loadavg_start", [float("nan")])[0]
    fig.suptitle(f"scene figures, min of repeats (load average {load:.1f} at start)", fontsize=9)
    if drawn:
        fig.legend(loc="lower center", ncol=min(len(drawn), 4), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.1, 1, 1))
    else:
        fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    global OUT, WORK
    ap = benchmark_parser(__doc__, OUT, WORK, quick="small scenes, one timing each")
    ap.add_argument("--repeats", type=int, default=None, help="timings per variant (3)")
    ap.add_argument("--before", default=BEFORE, help=f"commit of 'before' (default {BEFORE})")
    ap.add_argument(
        "--child", nargs=4, metavar=("VARIANT", "RUN", "FIGS", "SCENE"), help="(internal)"
    )
    a = ap.parse_args(argv)
    OUT, WORK = Path(a.out), Path(a.work)
    if a.child:
        child(*a.child)
        return 0
    stem = "bench_figures_quick" if a.quick else "bench_figures"
    if a.replot:
        saved = OUT / f"{stem}.json"
        result = read_result(saved, __file__)
        if result is None:
            return 2
        plot(result, OUT / f"{stem}.png")
        return 0
    mode = "quick" if a.quick else "full"
    repeats = a.repeats or (1 if a.quick else 3)
    if repeats < 1:
        print("bench_figures.py: --repeats must be >= 1", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    load0 = os.getloadavg()
    try:
        # the smoke run times the current figures only (no git history needed)
        before_dir = None if a.smoke else before_package(a.before)
    except (subprocess.CalledProcessError, OSError) as e:
        print(
            f"bench_figures.py: --before {a.before}: cannot read the figure modules of that "
            f"commit with git ({e}); give a commit of this repository",
            file=sys.stderr,
        )
        return 2
    result = {
        "mode": mode,
        "before_commit": a.before,
        "head_commit": subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
        ).stdout.strip(),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "loadavg_start": load0,
        },
        "runs": [],
        "scenes": {},
    }
    for tag, spec in SCENES[mode].items():
        scene = scene_of(spec)
        run_dir = WORK / (tag if mode == "full" else f"{tag}_quick")
        result["runs"].append(ensure_run(tag, scene, run_dir))
        variants = ["before", "after", "after_serial"]
        if mode == "quick":
            variants = ["before", "after"] if tag == "demo" and not a.smoke else ["after"]
        rows = {}
        for v in variants:
            fig_dir = run_dir / f"figures_{v}"
            bdir = before_dir if v == "before" else None
            rows[v] = summary([time_once(v, spec, run_dir, fig_dir, bdir) for _ in range(repeats)])
            print(
                f"{tag:5s} {v:13s} wall {rows[v]['wall_s_min']:6.2f} s (min of {repeats}), "
                f"cpu {rows[v]['cpu_s_median']:6.2f} s",
                file=sys.stderr,
                flush=True,
            )
        entry = {
            "dim": scene.dim,
            "n": scene.n,
            "packings": scene.packings,
            "workers": scene.workers,
            **rows,
        }
        if "before" in rows:
            entry["speedup_wall"] = rows["before"]["wall_s_min"] / rows["after"]["wall_s_min"]
        result["scenes"][tag] = entry
    result["machine"]["loadavg_end"] = os.getloadavg()
    result["bench_wall_s"] = time.perf_counter() - t_start
    out = OUT / f"{stem}.json"
    write_result(out, result, __file__, a)
    plot(result, OUT / f"{stem}.png")
    print(f"wrote {out} in {result['bench_wall_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
