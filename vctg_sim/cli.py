"""``vctg`` command line: ``vctg jam``, ``vctg demo``, ``vctg run``, ``vctg derive``.

``jam`` is implemented here (``vctg_sim.ensemble.make_ensemble``); ``demo``/``run`` are
``vctg_sim.scene.demo_main``/``run_main`` and ``derive`` is
``vctg_theory.derive_cli.derive_main``, each receiving the parsed ``argparse.Namespace``.
For ``derive``, ``--class`` is stored as ``args.cls`` (``class`` is a Python keyword).
"""
from __future__ import annotations

import argparse
import sys

from vctg_theory.derive_cli import derive_main
from vctg_sim.ensemble import make_ensemble
from vctg_sim.scene import demo_main, run_main

__all__ = ["main", "build_parser"]


def _positive_int(s: str) -> int:
    v = int(s)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {s}")
    return v


def _jam_main(args) -> int:
    if (args.phi is None) == (args.A_G is None):
        print("vctg jam: give exactly one of --phi and --A-G", file=sys.stderr)
        return 2
    try:
        res = make_ensemble(args.dim, args.n, phi=args.phi, A_G=args.A_G,
                            n_packings=args.packings, base_seed=args.seed, out_dir=args.out,
                            ftol=args.ftol, workers=args.workers, method=args.method,
                            progress=not args.quiet)
    except ValueError as exc:
        print(f"vctg jam: {exc}", file=sys.stderr)
        return 2
    print(f"{args.out}: {len(res.paths)} packings ({len(res.computed)} new, "
          f"{len(res.skipped)} already there, {len(res.not_converged)} not converged)")
    for k in res.computed:
        s = res.summaries[k]
        print(f"  k={k:5d} seed={s['seed']} converged={s['converged']} z={s['z']:.4f} "
              f"P={s['pressure']:.6g} phi={s['phi']:.4f}")
    return 1 if res.not_converged else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vctg", description="Vector charge theory of granular "
                                "mechanics: packings, stress correlations, response, derivations.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    j = sub.add_parser("jam", help="jam an ensemble of packings (resumable)")
    j.add_argument("--dim", type=int, choices=(2, 3), required=True)
    j.add_argument("--n", type=_positive_int, required=True, help="grains per packing")
    j.add_argument("--phi", type=float, default=None, help="nominal packing fraction N*A_G")
    j.add_argument("--A-G", dest="A_G", type=float, default=None, help="mean grain area/volume")
    j.add_argument("--packings", type=_positive_int, default=4)
    j.add_argument("--seed", type=int, default=0, help="base seed (packing k: packing_seed(seed, k))")
    j.add_argument("--out", required=True, help="output folder (resumes if it exists)")
    j.add_argument("--workers", type=_positive_int, default=2)
    j.add_argument("--ftol", type=float, default=1e-12)
    j.add_argument("--method", default="fire", help="minimiser (passed to jam)")
    j.add_argument("--quiet", action="store_true", help="no progress bar")
    j.set_defaults(func=_jam_main)

    d = sub.add_parser("demo", help="run the demonstration scene")
    d.add_argument("--out", default="vctg-out")
    d.set_defaults(func=demo_main)

    r = sub.add_parser("run", help="run a scene file")
    r.add_argument("scene", nargs="?", default=None, help="scene file")
    r.add_argument("--out", default="vctg-out")
    r.set_defaults(func=run_main)

    v = sub.add_parser("derive", help="print closed forms (correlator, Green's function, pressure)")
    v.add_argument("--dim", type=int, choices=(2, 3), default=2)
    v.add_argument("--class", dest="cls", default="isotropic", help="symmetry class of Lambda^-1")
    v.add_argument("--what", choices=("correlator", "green", "pressure"), default="correlator")
    v.add_argument("--format", choices=("markdown", "latex"), default="markdown")
    v.add_argument("--write-kernel", dest="write_kernel", default=None, metavar="PATH")
    v.set_defaults(func=derive_main)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    rc = args.func(args)
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
