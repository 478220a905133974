"""Benchmark: packing generation, vctg_sim.jam against jax-md (FIRE, CPU), by a fair protocol.

    python benchmarks/bench_jam.py             # rows 2D N=1024 (5 seeds), 8192 (5), 32768 (1)
                                               # at phi=0.88; 3D N=4096 (6), 27000 (1) at 0.69
    python benchmarks/bench_jam.py --quick     # 2D N=1024 (3), 4096 (2); 3D N=1024 (2)
    python benchmarks/bench_jam.py --rows 2:1024:0.88:5,3:4096:0.69:2
    python benchmarks/bench_jam.py --readme    # README block from the saved JSON
    python benchmarks/bench_jam.py --validate  # 2D N=8192 at the paper's A_G vs its table

The protocol:

* **The peer as its documentation runs it** (the jax-md section below): float64, the soft-sphere
  neighbour-list energy, ``minimize.fire_descent`` with its own FIRE parameters, the
  neighbour list allocated outside the timed loop, a jitted ``lax.fori_loop`` chunk.
* **Same start, same stop**: both start from ``default_rng(seed).random((n, d))`` with the
  same radii and stop at the same relative residual ``max_g |F_g| / mean contact force <=
  ftol`` = 1e-10, which float64 jax-md reaches (at 1e-12 it can stall on the float64 force
  floor; vctg's compensated positions reach it -- reported as a capability, not a ratio).
* **Fresh processes, interleaved**: every run is its own ``python`` process; per seed the
  order alternates (vctg first on even seeds); the load average is recorded around each run.
* **Times apart**: vctg's number is the whole ``jam()`` call (minimisation *and* its
  analysis: rattlers, contact forces, grain stresses -- work jax-md does not do). jax-md's
  ``run`` is its chunks only; import, neighbour allocation + FIRE init (``setup``), jit
  compile, and the host-side residual check are reported separately.  Ratios are of CPU
  seconds (``time.process_time``, all threads) and of wall seconds.
* **Ensemble**: 20 packings of 2D N = 1024 in one process per code; jax-md compiles once and
  reuses a template neighbour list; its total includes compile and setup.

Without jax-md installed (``pip install jax-md``) the peer is skipped, and said so.

Results: benchmarks/results/bench_jam[_quick].json and .png; ``--readme`` copies the table
into README.md (``--readme-file``) between ``<!-- bench_jam:begin -->`` and
``<!-- bench_jam:end -->``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import platform
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import (
    benchmark_parser,
    replace_block,
    save_figure,
    write_result,
)
from vctg_sim.packing.compiled_fire import BACKEND_ENV, resolve_backend, warm_up
from vctg_sim.packing.jammed import bidisperse_radii, jam
from vctg_sim.packing.pair_potential import SoftSpheres

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = Path(HERE) / "results"
README = Path(HERE).parent / "README.md"

FTOL = 1e-10
ROWS_FULL = "2:1024:0.88:5,2:8192:0.88:5,2:32768:0.88:1,3:4096:0.69:6,3:27000:0.69:1"
ROWS_QUICK = "2:1024:0.88:3,2:4096:0.88:2,3:1024:0.69:2"
ROWS_SMOKE = "2:128:0.88:1,3:128:0.69:1"
#: vctg's two FIRE paths: the default (the compiled loop when numba imports) and the numpy
#: reference (the simulator without the compiled path), each run in its own process
VCTG_CODES = ("vctg", "vctg-numpy")
ENSEMBLE = (2, 1024, 0.88, 20)
ENSEMBLE_SMOKE = (2, 128, 0.88, 2)
FIRE_PARAMETERS = {
    "vctg": "FIRE 2.0 (minimize.fire): dt0 0.05 tau, dt_max 0.5 tau, dt_min 0.001 tau, n_delay 5, "
    "f_inc 1.1, f_dec 0.5, alpha0 0.1, f_alpha 0.99, half step back on P <= 0, step cap 0.5 a_min; "
    "below residual 1e-5 a Newton polish (sparse Newton steps on the contact Hessian, "
    "vctg_sim.packing.newton; its solves are in jam()'s time, not in the iteration count)",
    "jax-md": "FIRE (minimize.fire_descent): dt_start 0.1 tau, dt_max 0.4 tau, n_min 5, f_inc 1.1, "
    "f_dec 0.5, alpha_start 0.1, f_alpha 0.99, no step back or step cap",
}


# ------------------------------------------------------------------- one run (child process)
def _vctg_backend(code) -> dict:
    """Select the FIRE path of ``code`` for this process (``vctg``: the default, compiled when
    numba imports; ``vctg-numpy``: the numpy reference, i.e. the simulator before the compiled
    path) and load the compiled kernels outside the clock: their compile (or cache load)
    time, like jax's jit, is reported apart."""
    os.environ[BACKEND_ENV] = "numpy" if code == "vctg-numpy" else "auto"
    radii = bidisperse_radii(2, 64, 0.85)
    backend = resolve_backend("auto", SoftSpheres(radii))
    t = (time.perf_counter(), time.process_time())
    if backend == "compiled":
        warm_up()
    out = {
        "backend": backend,
        "compile_s": time.perf_counter() - t[0],
        "compile_cpu_s": time.process_time() - t[1],
    }
    if backend == "compiled":
        import numba

        out["numba_version"] = numba.__version__
    return out


def child_vctg(dim, n, phi, seed, ftol) -> dict:
    t = (time.perf_counter(), time.process_time())
    p = jam(dim, n, phi=phi, seed=seed, ftol=ftol)
    wall, cpu = time.perf_counter() - t[0], time.process_time() - t[1]
    s = SoftSpheres(p.radii)
    s.forces(p.positions)
    return {
        "run_s": wall,
        "run_cpu_s": cpu,
        "n_iter": p.n_iter,
        "converged": p.converged,
        "reason": p.reason,
        "residual": p.force_residual,
        "z_minus_ziso": p.z_minus_ziso,
        "n_pairs": int(s.nl.i.size),
        "newton": getattr(p, "newton", "not tried"),
    }


def child_vctg_ensemble(dim, n, phi, seeds, ftol) -> dict:
    t = (time.perf_counter(), time.process_time())
    recs = [child_vctg(dim, n, phi, s, ftol) for s in seeds]
    return {
        "packings": recs,
        "total_s": time.perf_counter() - t[0],
        "total_cpu_s": time.process_time() - t[1],
    }


def child(argv) -> int:
    code, what, dim, n, phi, seeds, ftol = argv
    dim, n, phi, ftol = int(dim), int(n), float(phi), float(ftol)
    seeds = [int(s) for s in seeds.split(",")]
    if code in VCTG_CODES:
        setup = _vctg_backend(code)
        out = (
            child_vctg(dim, n, phi, seeds[0], ftol)
            if what == "one"
            else child_vctg_ensemble(dim, n, phi, seeds, ftol)
        )
        out.update(setup)
    else:
        out = (
            run_one(dim, n, phi, seeds[0], ftol)
            if what == "one"
            else run_ensemble(dim, n, phi, seeds, ftol)
        )
        out["versions"] = _peer_versions()
        if what == "ensemble":
            out["total_s"] = sum(out[f"{k}_s"] for k in ("setup", "compile", "run", "check"))
            out["total_cpu_s"] = sum(
                out[f"{k}_cpu_s"] for k in ("setup", "compile", "run", "check")
            )
    print("RESULT " + json.dumps(out, default=float), flush=True)
    return 0


def _peer_versions() -> dict:
    """The peer's package versions (jax, jaxlib, jax-md), as installed in this process."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("jax", "jaxlib", "jax-md"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def spawn(code, what, dim, n, phi, seeds, ftol, timeout) -> dict:
    """Run one child in a fresh process; its record plus the load around it."""
    la0 = os.getloadavg()[0]
    cmd = [
        sys.executable,
        os.path.abspath(__file__),
        "--child",
        code,
        what,
        str(dim),
        str(n),
        str(phi),
        ",".join(map(str, seeds)),
        repr(ftol),
    ]
    t = time.perf_counter()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=HERE)
    except subprocess.TimeoutExpired:
        return {
            "code": code,
            "error": f"timeout after {timeout} s",
            "dim": dim,
            "n": n,
            "seeds": seeds,
        }
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    rec = {
        "code": code,
        "what": what,
        "dim": dim,
        "n": n,
        "phi": phi,
        "seeds": seeds,
        "ftol": ftol,
        "process_wall_s": time.perf_counter() - t,
        "load_before": la0,
        "load_after": os.getloadavg()[0],
    }
    if p.returncode != 0 or not line:
        rec["error"] = (p.stderr.strip().splitlines() or ["no output"])[-1]
        return rec
    rec.update(json.loads(line[-1][7:]))
    return rec


# ------------------------------------------------------------------- the protocol (parent)
def _commit() -> str:
    """The vctg commit this invocation measures (rows kept by --merge may be older)."""
    try:
        return subprocess.run(
            ["git", "-C", HERE, "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def parse_rows(text):
    rows = []
    for item in text.split(","):
        try:
            d, n, phi, k = item.split(":")
            rows.append((int(d), int(n), float(phi), int(k)))
        except ValueError:
            raise SystemExit(
                f"bench_jam: --rows item {item!r} is not dim:n:phi:seeds (e.g. 2:1024:0.88:5)"
            ) from None
    return rows


def memory_bandwidth_gbs(mb=256, reps=5) -> float:
    """Streaming copy bandwidth (read + write bytes / s) of this machine, measured now."""
    a = np.ones(mb * 2**20 // 8)
    b = np.empty_like(a)
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        np.copyto(b, a)
        best = min(best, time.perf_counter() - t)
    return 2 * a.nbytes / best / 1e9


def floor_us(dim, n, n_pairs, bw_gbs) -> float:
    """Bytes a fused FIRE iteration must stream at least -- positions, radii, forces and
    velocities (read + write, 8 d + 1 doubles per grain) and the pair list (two int32 per
    pair) -- over the measured bandwidth."""
    return 1e6 * (8 * n * (8 * dim + 1) + 8 * n_pairs) / (bw_gbs * 1e9)


def summarise(rows) -> list:
    out = []
    for d, n, phi, recs in rows:
        v = [r for r in recs if r["code"] == "vctg" and "error" not in r]
        vn = [r for r in recs if r["code"] == "vctg-numpy" and "error" not in r]
        j = [r for r in recs if r["code"] == "jax-md" and "error" not in r]
        s = {
            "dim": d,
            "n": n,
            "phi": phi,
            "seeds": len({r["seeds"][0] for r in recs}),
            "errors": [r["error"] for r in recs if "error" in r],
        }
        same = [(a, b) for a in v for b in vn if a["seeds"] == b["seeds"]]
        if same:
            # the compiled path against the reference, seed by seed (CPU s)
            sp = [b["run_cpu_s"] / a["run_cpu_s"] for a, b in same]
            s["speedup_over_numpy"] = [float(np.median(sp)), min(sp), max(sp)]
            # a quench is chaotic: the two paths end in different minima after different
            # iteration counts, so the ratio of the mean CPU per packing is the fair one
            cpu_v = sum(a["run_cpu_s"] for a, _ in same)
            cpu_n = sum(b["run_cpu_s"] for _, b in same)
            it_v = sum(a["n_iter"] for a, _ in same)
            it_n = sum(b["n_iter"] for _, b in same)
            s["speedup_over_numpy_of_means"] = cpu_n / cpu_v
            s["speedup_over_numpy_per_iteration"] = (cpu_n / it_n) / (cpu_v / it_v)
            s["iterations_compiled_over_numpy"] = it_v / it_n
        peer = [(a, b) for a in vn for b in j if a["seeds"] == b["seeds"]]
        if peer:
            cpu = [b["run_cpu_s"] / a["run_cpu_s"] for a, b in peer]
            s["cpu_ratio_numpy"] = [float(np.median(cpu)), min(cpu), max(cpu)]
        pairs = [(a, b) for a in v for b in j if a["seeds"] == b["seeds"]]
        if pairs:
            cpu = [b["run_cpu_s"] / a["run_cpu_s"] for a, b in pairs]
            wall = [b["run_s"] / a["run_s"] for a, b in pairs]
            it = [b["n_iter"] / a["n_iter"] for a, b in pairs]
            s.update(
                {
                    "cpu_ratio": [float(np.median(cpu)), min(cpu), max(cpu)],
                    "wall_ratio": [float(np.median(wall)), min(wall), max(wall)],
                    "iter_ratio_jax_over_vctg": [float(np.median(it)), min(it), max(it)],
                }
            )
        for name, rs in (("vctg", v), ("vctg-numpy", vn), ("jax-md", j)):
            if rs:
                s[name] = {
                    "run_cpu_s": float(np.median([r["run_cpu_s"] for r in rs])),
                    "run_s": float(np.median([r["run_s"] for r in rs])),
                    "n_iter": float(np.median([r["n_iter"] for r in rs])),
                    "us_per_iter": float(np.median([1e6 * r["run_s"] / r["n_iter"] for r in rs])),
                    "all_converged": all(r["converged"] for r in rs),
                    "residual_max": max(r["residual"] for r in rs),
                }
                if name == "jax-md":
                    s[name].update(
                        {
                            k: float(np.median([r[k] for r in rs]))
                            for k in (
                                "import_s",
                                "setup_s",
                                "setup_cpu_s",
                                "compile_s",
                                "compile_cpu_s",
                                "check_s",
                            )
                        }
                    )
                else:
                    s[name]["n_pairs"] = int(np.median([r["n_pairs"] for r in rs]))
                    s[name]["backend"] = sorted({r.get("backend", "numpy") for r in rs})
                    s[name]["compile_cpu_s"] = float(
                        np.median([r.get("compile_cpu_s", 0.0) for r in rs])
                    )
        out.append(s)
    return out


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--child"]:
        return child(argv[1:])
    ap = benchmark_parser(__doc__, OUT, readme=README)
    ap.add_argument("--rows", default=None, help="dim:n:phi:seeds,... (default: the issue's rows)")
    ap.add_argument("--no-jax", action="store_true", help="vctg only")
    ap.add_argument("--no-ensemble", action="store_true")
    ap.add_argument("--no-capability", action="store_true", help="skip the 1e-12 capability line")
    ap.add_argument(
        "--merge",
        action="store_true",
        help="keep the saved JSON's other rows, ensemble and capability (rows run apart)",
    )
    ap.add_argument("--ftol", type=float, default=FTOL)
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per child process")
    ap.add_argument(
        "--validate",
        action="store_true",
        help="2D N=8192 packings at the paper's A_G vs the paper's table "
        "(vctg_sim/scenes/paper/paper_table.json)",
    )
    args = ap.parse_args(argv)
    stem = os.path.join(args.out, "bench_jam" + ("_quick" if args.quick else ""))
    if args.validate:
        validate(os.path.join(args.out, "bench_jam_validation.json"), 0, args)
        return 0
    if args.readme:
        with open(stem + ".json") as fh:
            readme_block(json.load(fh), args.readme_file)
        return 0
    if args.replot:
        with open(stem + ".json") as fh:
            plot(json.load(fh), stem + ".png")
        return 0
    smoke = args.quick and args.smoke
    rows = parse_rows(
        args.rows or (ROWS_SMOKE if smoke else ROWS_QUICK if args.quick else ROWS_FULL)
    )
    use_jax = not args.no_jax
    if use_jax and not all(importlib.util.find_spec(m) for m in ("jax", "jax_md")):
        print("jax-md is not installed: the peer is skipped (pip install jax-md to compare)")
        use_jax = False
    old = {}
    if args.merge and os.path.exists(stem + ".json"):
        with open(stem + ".json") as fh:
            old = json.load(fh)
    out = {
        "protocol": __doc__.split("The protocol:", 1)[1].split("Results:")[0].strip(),
        "fire_parameters": FIRE_PARAMETERS,
        "ftol": args.ftol,
        "machine": {
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "cpus": os.cpu_count(),
            "loadavg_start": os.getloadavg(),
        },
        "bandwidth_gbs": memory_bandwidth_gbs(16 if smoke else 256),
        "runs": [],
        "rows": [],
    }
    # rows run in another invocation (with its own load record per run) are kept
    new_rows = {(d, n) for d, n, _, _ in rows}
    kept = [r for r in old.get("runs", []) if (r["dim"], r["n"]) not in new_rows]
    # rows rerun here are superseded in the earlier invocations' records (all of them: dropped)
    out["invocations"] = [
        dict(i, rows=[r for r in i["rows"] if (r[0], r[1]) not in new_rows])
        for i in old.get("invocations", [])
        if not {(r[0], r[1]) for r in i["rows"]} <= new_rows
    ] + [
        {
            "rows": [list(r) for r in rows],
            "loadavg_start": out["machine"]["loadavg_start"],
            "bandwidth_gbs": out["bandwidth_gbs"],
            "commit": _commit(),
        }
    ]
    t0 = time.perf_counter()
    done = []
    for d, n, phi, k in rows:
        recs = []
        for seed in range(k):
            # the three codes in a rotating order: each goes first, second and last in turn
            codes = ["vctg", "vctg-numpy", "jax-md"]
            order = codes[seed % 3 :] + codes[: seed % 3]
            for code in order:
                if code == "jax-md" and not use_jax:
                    continue
                r = spawn(code, "one", d, n, phi, [seed], args.ftol, args.timeout)
                print(
                    json.dumps(
                        {
                            k2: r.get(k2)
                            for k2 in (
                                "code",
                                "dim",
                                "n",
                                "seeds",
                                "run_cpu_s",
                                "run_s",
                                "n_iter",
                                "reason",
                                "residual",
                                "compile_s",
                                "error",
                            )
                        },
                        default=float,
                    ),
                    flush=True,
                )
                recs.append(r)
        out["runs"] += recs
        done.append((d, n, phi, recs))
    for key in dict.fromkeys((r["dim"], r["n"], r["phi"]) for r in kept):
        done.append((*key, [r for r in kept if (r["dim"], r["n"], r["phi"]) == key]))
    done.sort(key=lambda t: (t[0], t[1]))
    out["runs"] = kept + out["runs"]
    out["rows"] = summarise(done)
    for s in out["rows"]:
        if "vctg" in s:
            # the least loaded bandwidth measurement of all invocations: the floor is a bound
            bw = max(i["bandwidth_gbs"] for i in out["invocations"])
            s["floor_us"] = floor_us(s["dim"], s["n"], s["vctg"]["n_pairs"], bw)
    for key in ("ensemble", "ensemble_cpu_ratio", "ensemble_wall_ratio", "capability_1e-12"):
        if key in old:
            out[key] = old[key]
    if not args.no_ensemble:
        d, n, phi, k = ENSEMBLE_SMOKE if smoke else ENSEMBLE
        ens = {
            c: spawn(c, "ensemble", d, n, phi, list(range(k)), args.ftol, args.timeout)
            for c in (["vctg", "jax-md"] if use_jax else ["vctg"])
        }
        out["ensemble"] = ens
        if use_jax and all("error" not in e for e in ens.values()):
            out["ensemble_cpu_ratio"] = ens["jax-md"]["total_cpu_s"] / ens["vctg"]["total_cpu_s"]
            out["ensemble_wall_ratio"] = ens["jax-md"]["total_s"] / ens["vctg"]["total_s"]
    if not args.no_capability:
        capability = (2, 256 if smoke else 4096 if args.quick else 8192, 0.88)
        out["capability_1e-12"] = {
            c: spawn(c, "one", *capability, [0], 1e-12, args.timeout)
            for c in (["vctg", "jax-md"] if use_jax else ["vctg"])
        }
    out["wall_s_total"] = time.perf_counter() - t0
    out["machine"]["loadavg_end"] = os.getloadavg()
    out["invocations"][-1]["loadavg_end"] = out["machine"]["loadavg_end"]
    write_result(stem + ".json", out, __file__, args)
    plot(out, stem + ".png")
    for line in table_lines(out):
        print(line)
    print("wrote", stem + ".json", stem + ".png")
    return 0


# ------------------------------------------------------------------- text and figure
def _rng(x, nd=2):
    return f"{x[0]:.{nd}f}× ({x[1]:.{nd}f}–{x[2]:.{nd}f})" if x[1] != x[2] else f"{x[0]:.{nd}f}×"


def table_lines(out) -> list:
    L = [
        "| row | seeds | vctg CPU s (jam): numpy / compiled | jax-md CPU s (run) | "
        "jax-md compile / setup CPU s | CPU ratio jax/vctg: numpy / compiled | compiled / numpy "
        "speed-up: per seed · of the mean CPU · per iteration | iterations jax/vctg | "
        "µs/iter vctg numpy / compiled / jax / floor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def f(rec, key, fmt="{:.3g}"):
        return fmt.format(rec[key]) if rec and key in rec else "—"

    for s in out["rows"]:
        v, vn, j = s.get("vctg"), s.get("vctg-numpy"), s.get("jax-md")
        if not v:
            continue
        peer = j and "cpu_ratio" in s
        L.append(
            f"| {s['dim']}D N={s['n']} φ={s['phi']} | {s['seeds']} | "
            f"{f(vn, 'run_cpu_s')} / {v['run_cpu_s']:.3g} | {f(j, 'run_cpu_s')} | "
            + (f"{j['compile_cpu_s']:.3g} / {j['setup_cpu_s']:.3g} | " if peer else "— | ")
            + (
                f"{_rng(s['cpu_ratio_numpy']) if 'cpu_ratio_numpy' in s else '—'} / "
                f"{_rng(s['cpu_ratio']) if 'cpu_ratio' in s else '—'} | "
            )
            + (
                f"{_rng(s['speedup_over_numpy'])} · {s['speedup_over_numpy_of_means']:.2f}× · "
                f"{s['speedup_over_numpy_per_iteration']:.2f}× | "
                if "speedup_over_numpy_of_means" in s
                else "— | "
            )
            + f"{_rng(s['iter_ratio_jax_over_vctg']) if peer else '—'} | "
            + f"{f(vn, 'us_per_iter', '{:.0f}')} / {v['us_per_iter']:.0f} / "
            f"{f(j, 'us_per_iter', '{:.0f}')} / {s['floor_us']:.0f} |"
        )
    backends = sorted({b for s in out["rows"] for b in s.get("vctg", {}).get("backend", [])})
    L.append(
        f"\nvctg's default FIRE path in these runs: {', '.join(backends) or 'numpy'} "
        "(compile or cache load timed apart, as jax's jit); `vctg-numpy` is the numpy reference."
    )
    if "ensemble_cpu_ratio" in out:
        e = out["ensemble"]
        L.append(
            f"\nEnsemble ({e['vctg']['dim']}D N={e['vctg']['n']}, "
            f"{len(e['vctg']['packings'])} packings, one process each): "
            "vctg "
            f"{e['vctg']['total_cpu_s']:.1f} CPU s, jax-md {e['jax-md']['total_cpu_s']:.1f} CPU s "
            "including "
            f"compile {e['jax-md']['compile_cpu_s']:.1f} and setup "
            f"{e['jax-md']['setup_cpu_s']:.1f}: ratio "
            f"{out['ensemble_cpu_ratio']:.2f}× CPU, {out['ensemble_wall_ratio']:.2f}× wall."
        )
    cap = out.get("capability_1e-12", {})
    if cap:
        L.append(
            "\nAt ftol = 1e-12 (2D N="
            + str(next(iter(cap.values()))["n"])
            + "): "
            + "; ".join(
                f"{c} {'reached' if r.get('converged') else 'did not reach'} it "
                f"({r.get('reason', r.get('error'))}, "
                f"residual {r.get('residual', float('nan')):.2g})"
                for c, r in cap.items()
            )
            + "."
        )
    runs = out.get("invocations") or [
        {
            "rows": "all",
            "loadavg_start": out["machine"]["loadavg_start"],
            "loadavg_end": out["machine"]["loadavg_end"],
            "bandwidth_gbs": out["bandwidth_gbs"],
        }
    ]
    L.append(
        "\n"
        + "; ".join(
            "rows "
            f"{', '.join(f'{r[0]}D N={r[1]}' for r in i['rows']) if i['rows'] != 'all' else 'all'}"
            f" (vctg {i.get('commit', 'c1929e7')}): load average "
            f"{i['loadavg_start'][0]:.2f} → {i.get('loadavg_end', [float('nan')])[0]:.2f}, memory "
            "bandwidth "
            f"{i['bandwidth_gbs']:.1f} GB/s (copy, measured in the run)"
            for i in runs
        )
        + "."
    )
    return L


def readme_block(out, path) -> None:
    text = (
        "\n"
        + "\n".join(table_lines(out))
        + "\n\n(From `benchmarks/results/bench_jam.json`, written by "
        "`python benchmarks/bench_jam.py`; protocol in its docstring.)\n"
    )
    replace_block(path, "<!-- bench_jam:begin -->", "<!-- bench_jam:end -->", text)
    print(f"{path}: bench_jam block")


def plot(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [s for s in out["rows"] if "vctg" in s]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.5, 4.2))
    xx = np.arange(len(rows))
    vr = [s["vctg-numpy"]["run_cpu_s"] if "vctg-numpy" in s else np.nan for s in rows]
    a1.bar(xx - 0.27, vr, 0.27, label="vctg jam(), numpy FIRE", color="C2")
    a1.bar(xx, [s["vctg"]["run_cpu_s"] for s in rows], 0.27, label="vctg jam(), default FIRE")
    jr = [s["jax-md"]["run_cpu_s"] if "jax-md" in s else np.nan for s in rows]
    jc = [s["jax-md"]["compile_cpu_s"] if "jax-md" in s else np.nan for s in rows]
    a1.bar(xx + 0.27, jr, 0.27, label="jax-md run", color="C1")
    a1.bar(xx + 0.27, jc, 0.27, bottom=jr, label="jax-md compile", alpha=0.5, color="C1")
    a1.set_xticks(xx, [f"{s['dim']}D N={s['n']}" for s in rows], fontsize=8)
    a1.set_yscale("log")
    # log bars start at 0: without an explicit floor the smallest bar can fall below the axis
    low = np.nanmin([s["vctg"]["run_cpu_s"] for s in rows] + jr + vr)
    a1.set_ylim(bottom=0.5 * low)
    a1.set_ylabel("CPU s per packing (median over seeds)")
    a1.set_title(f"jam to ftol = {out['ftol']:g}, same start, fresh processes", fontsize=9)
    a1.legend(fontsize=8)
    for d, mk in ((2, "o"), (3, "s")):
        rd = [s for s in rows if s["dim"] == d]
        if not rd:
            continue
        n = [s["n"] for s in rd]
        a2.loglog(
            n, [s["vctg"]["us_per_iter"] for s in rd], mk + "-", color="C0", label=f"vctg {d}D"
        )
        nn = [(s["n"], s["vctg-numpy"]["us_per_iter"]) for s in rd if "vctg-numpy" in s]
        if nn:
            a2.loglog(*zip(*nn, strict=False), mk + "--", color="C2", label=f"vctg numpy {d}D")
        jj = [(s["n"], s["jax-md"]["us_per_iter"]) for s in rd if "jax-md" in s]
        if jj:
            a2.loglog(*zip(*jj, strict=False), mk + "-", color="C1", label=f"jax-md {d}D")
        a2.loglog(
            n, [s["floor_us"] for s in rd], mk + ":", color="gray", label=f"streaming floor {d}D"
        )
    a2.set_xlabel("N")
    a2.set_ylabel("µs per FIRE iteration (wall)")
    a2.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


PAPER_TABLE = os.path.join(os.path.dirname(HERE), "vctg_sim", "scenes", "paper", "paper_table.json")


def validate(path, seed, args, n2d=8192):
    """Packing characteristics at the paper's 2D A_G values (N = 8192, one packing each)."""
    with open(PAPER_TABLE) as fh:
        rows = [r for r in json.load(fh)["rows"] if r["dim"] == 2]
    out = []
    for row in rows:
        t = (time.perf_counter(), time.process_time())
        p = jam(2, n2d, A_G=row["A_G"], seed=seed)
        wall, cpu = time.perf_counter() - t[0], time.process_time() - t[1]
        rec = dict(
            A_G=row["A_G"],
            n=n2d,
            seed=seed,
            phi_nominal=p.phi_nominal,
            converged=p.converged,
            reason=p.reason,
            residual=p.force_residual,
            z_minus_ziso=p.z_minus_ziso,
            pressure=p.pressure,
            phi=p.phi,
            mean_contact_force=float(np.linalg.norm(p.contact_forces, axis=1).mean()),
            rattler_fraction=float(p.rattler.mean()),
            n_iter=p.n_iter,
            wall_s=wall,
            cpu_s=cpu,
            paper=dict(z_minus_ziso=row["z_minus_ziso"], P_G=row["P_G"], phi=row["phi"]),
        )
        print(json.dumps(rec), flush=True)
        out.append(rec)
    write_result(
        path,
        dict(
            note="one packing per A_G (vctg jam, FIRE, ftol 1e-12); the paper averages 239 "
            "packings at N=8192",
            rows=out,
        ),
        __file__,
        args,
    )
    print("wrote", path)


# ------------------------------------------------------------------- the jax-md peer
# The jax-md peer of ``bench_jam.py``, run as jax-md's own notebooks run FIRE: float64, a
# soft-sphere neighbour-list energy, ``minimize.fire_descent``, the neighbour list allocated
# once outside the timed loop and updated inside a jitted ``lax.fori_loop`` chunk.
#
# Timed apart (seconds, wall and CPU): ``import_s`` (jax, jax_md), ``setup_s`` (allocate the
# neighbour list, ``init`` the FIRE state), ``compile_s`` (``jit(...).lower().compile()``,
# plus recompiles after a neighbour-buffer overflow), ``run_s`` (the chunks only) and
# ``check_s`` (the host-side residual test between chunks, the same numpy code as vctg's
# criterion -- excluded from ``run_s``, reported so that it can be added back).
#
# The residual is vctg's: ``max_g |F_g| / mean contact force`` (``SoftSpheres.contact_stats``
# on the peer's positions) every ``check_every`` = 100 steps; a run stops at ``ftol``, at
# ``max_steps``, or when ``stall_checks`` = 200 checks (20000 steps, vctg's ``stall_window``) pass
# without halving the best residual.


class Clock:
    """Accumulated wall and CPU seconds of named phases (``with clock.phase(name): ...``)."""

    def __init__(self):
        self.wall, self.cpu = {}, {}

    @contextmanager
    def phase(self, name):
        t, c = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - t
            self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c


def initial_positions(dim, n, seed):
    """The start both codes use: ``default_rng(seed).random((n, dim))`` (vctg's ``jam``)."""
    return np.random.default_rng(seed).random((n, dim))


def build(dim, n, phi, clock, check_every):
    """jax-md pieces for one (dim, n, phi): ``(jnp, nbr_fn, init_fn, chunk_fn, radii)``."""
    with clock.phase("import"):
        import jax

        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp
        from jax_md import energy, minimize, partition, space
    radii = bidisperse_radii(dim, n, phi)
    a_s, a_l = radii.min(), radii.max()
    species = jnp.asarray((radii > a_s * 1.2).astype(np.int32))
    sigma = jnp.array([[2 * a_s, a_s + a_l], [a_s + a_l, 2 * a_l]])
    tau = 2 * a_s
    disp, shift = space.periodic(1.0)
    nbr_fn, e_fn = energy.soft_sphere_neighbor_list(
        disp,
        1.0,
        species=species,
        sigma=sigma,
        epsilon=1.0,
        alpha=2.0,
        dr_threshold=0.2 * 2 * a_s,
        format=partition.OrderedSparse,
    )
    init_fn, apply_fn = minimize.fire_descent(e_fn, shift, dt_start=0.1 * tau, dt_max=0.4 * tau)

    def chunk(state, nbrs):
        def body(_, c):
            st, nb = c
            nb = nb.update(st.position)
            return apply_fn(st, neighbor=nb), nb

        return jax.lax.fori_loop(0, check_every, body, (state, nbrs))

    return jnp, nbr_fn, jax.jit(init_fn), jax.jit(chunk), radii


def relax(x0, pieces, clock, ftol, check_every, max_steps, stall_checks, nbrs=None, compiled=None):
    """FIRE from ``x0 [n, dim]`` to ``ftol``; ``nbrs``/``compiled`` from an earlier packing
    of the same shape are reused (a template list, compiled once).  Returns
    ``(record, nbrs, compiled)``."""
    jnp, nbr_fn, init_fn, chunk_fn, radii = pieces
    ref = SoftSpheres(radii)
    a_s = radii.min()
    with clock.phase("setup"):
        R = jnp.asarray(x0)
        nbrs = nbr_fn.allocate(R) if nbrs is None else nbrs.update(R)
        if bool(nbrs.did_buffer_overflow):
            nbrs, compiled = nbr_fn.allocate(R), None
    if compiled is None:  # the jitted init's first call compiles it
        with clock.phase("compile"):
            init_fn(R, neighbor=nbrs).position.block_until_ready()
    with clock.phase("setup"):
        state = init_fn(R, neighbor=nbrs)
        state.position.block_until_ready()
    steps, best, best_check, checks, reason, res, n_realloc = 0, np.inf, 0, 0, None, np.inf, 0
    while reason is None:
        if compiled is None:
            with clock.phase("compile"):
                compiled = chunk_fn.lower(state, nbrs).compile()
        with clock.phase("run"):
            new_state, new_nbrs = compiled(state, nbrs)
            new_state.position.block_until_ready()
        if bool(new_nbrs.did_buffer_overflow):
            n_realloc += 1
            with clock.phase("setup"):
                nbrs = nbr_fn.allocate(state.position)
            compiled = None  # a new capacity: the compiled shapes are stale
            continue
        state, nbrs = new_state, new_nbrs
        steps += check_every
        checks += 1
        with clock.phase("check"):
            xs, F = np.asarray(state.position), np.asarray(state.force)
            nc, fmean = ref.contact_stats(xs)
            res = float(np.sqrt((F * F).sum(1).max())) / (fmean if nc else 1.0 / (2 * a_s))
        if res <= ftol:
            reason = "converged"
        elif res < 0.5 * best:
            best, best_check = res, checks
        elif checks - best_check > stall_checks:
            reason = "stalled"
        if steps >= max_steps and reason is None:
            reason = "max_iter"
    return (
        {
            "n_iter": steps,
            "converged": reason == "converged",
            "reason": reason,
            "residual": res,
            "n_realloc": n_realloc,
        },
        nbrs,
        compiled,
    )


def run_one(dim, n, phi, seed, ftol, check_every=100, max_steps=400_000, stall_checks=200) -> dict:
    """One packing in this (fresh) process; times by phase (see the module docstring)."""
    clock = Clock()
    pieces = build(dim, n, phi, clock, check_every)
    rec, _, _ = relax(
        initial_positions(dim, n, seed), pieces, clock, ftol, check_every, max_steps, stall_checks
    )
    return {**rec, **_times(clock)}


def run_ensemble(
    dim, n, phi, seeds, ftol, check_every=100, max_steps=400_000, stall_checks=200
) -> dict:
    """``len(seeds)`` packings in one process: the neighbour list is allocated once (a
    template, updated for each new start) and the chunk compiled once per shape."""
    clock = Clock()
    pieces = build(dim, n, phi, clock, check_every)
    nbrs = compiled = None
    recs = []
    for s in seeds:
        rec, nbrs, compiled = relax(
            initial_positions(dim, n, s),
            pieces,
            clock,
            ftol,
            check_every,
            max_steps,
            stall_checks,
            nbrs,
            compiled,
        )
        recs.append(rec)
    return {"packings": recs, **_times(clock)}


def _times(clock) -> dict:
    out = {}
    for k in ("import", "setup", "compile", "run", "check"):
        out[f"{k}_s"] = clock.wall.get(k, 0.0)
        out[f"{k}_cpu_s"] = clock.cpu.get(k, 0.0)
    return out


if __name__ == "__main__":
    sys.exit(main())
