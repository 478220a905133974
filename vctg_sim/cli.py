"""``vctg`` command line: ``vctg jam``, ``vctg demo``, ``vctg run``, ``vctg scenes``,
``vctg scene``, ``vctg derive``.

``jam`` is implemented here (``vctg_sim.ensemble.jammed_ensemble.make_ensemble``);
``demo``/``run``/``scenes``/``scene`` are ``vctg_sim.scene.run.demo_main``/``run_main``/
``scenes_main``/``scene_main`` and ``derive`` is ``vctg_theory.derive_cli.derive_main``,
each receiving the parsed ``argparse.Namespace``.  For ``derive``, ``--class`` is stored as
``args.cls`` (``class`` is a Python keyword).

This module imports only the standard library: the numerical stack (numpy, scipy, sympy,
matplotlib) is imported by the handler of the command that needs it, so ``vctg --help``
and ``vctg --version`` answer at once.  The few names the parser shows (minimisers,
derivable classes, derivation forms) are spelled here; a test checks them against their
homes.

How a command ends (:func:`main`'s return value is the exit status):

====  ==========================================================================
0     done, and the result is what was asked for
1     ran, but the result is incomplete: packings not jammed / not converged, a
      scene with fewer jammed packings than it needs, a failed fit, an internal error
2     refused before any work and before any file was written: bad arguments, an
      unusable ``--out``, a directory locked by another run, a bad scene file
130   interrupted by Ctrl-C (SIGINT); 143: terminated (SIGTERM).  One line says how
      many packings are saved; rerunning the same command resumes
====  ==========================================================================

Every error is one line on stderr (``vctg CMD: error: ...``); ``--debug`` adds the
traceback.  Warnings are one line each (``vctg CMD: warning: ...``), each distinct
message once.  Pool workers never outlive the command (:mod:`vctg_sim.ensemble.workers`);
with ``--scheduler`` the tasks run on a dask cluster's workers instead, which the command
leaves running (:mod:`vctg_sim.ensemble.cluster`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import re
import sys
import traceback
import warnings
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import cast

__all__ = [
    "main",
    "build_parser",
    "package_version",
    "EXIT_OK",
    "EXIT_INCOMPLETE",
    "EXIT_USAGE",
    "JAM_METHODS",
    "DERIVE_CLASSES",
    "DERIVE_FORMS",
]

EXIT_OK, EXIT_INCOMPLETE, EXIT_USAGE = 0, 1, 2
#: errors that mean "refused before any work" (exit 2; with SceneError, a ValueError, and
#: DirectoryBusy, checked by name in :func:`_is_usage_error`); anything else is exit 1
_USAGE_ERRORS = (
    ValueError,
    FileNotFoundError,
    NotADirectoryError,
    PermissionError,
    IsADirectoryError,
)
#: ``vctg jam --method`` (:data:`vctg_sim.packing.minimizers.METHODS`)
JAM_METHODS = ("fire", "cg", "lbfgs")
#: ``vctg derive --class`` (``vctg_theory.derive_cli.derivable_classes``)
DERIVE_CLASSES = {
    2: ("isotropic", "square", "rectangular", "general"),
    3: ("isotropic", "cubic", "hexagonal", "tetragonal", "orthorhombic", "monoclinic", "general"),
}
#: ``vctg derive --form`` (``vctg_theory.derive_cli.DERIVE_FORMS``)
DERIVE_FORMS = ("auto", "closed", "structured")


def package_version() -> str:
    try:
        return version("vctg")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _int_at_least(lo: int, what: str):
    """argparse type: an integer ``>= lo`` (``what`` names the range in the error)."""

    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a {what} integer, got {s!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be a {what} integer, got {s}")
        return v

    return parse


_positive_int = _int_at_least(1, "positive")
_non_negative_int = _int_at_least(0, "non-negative")


def _finite_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {s}")
    return v


def _jam_main(args) -> int:
    from vctg_sim.ensemble.cluster import scheduler_executor
    from vctg_sim.ensemble.jammed_ensemble import make_ensemble
    from vctg_sim.packing.jammed import check_jam_args, check_jammable, jamming_note
    from vctg_sim.storage.dirlock import check_output_dir

    if (args.phi is None) == (args.A_G is None):
        raise ValueError("give exactly one of --phi and --A-G")
    # refused as a scene with this phi is refused, before anything is jammed or written
    norm = check_jam_args(
        args.dim, args.n, args.phi, args.A_G, seed=args.seed, ftol=args.ftol, method=args.method
    )
    try:
        check_jammable(args.dim, norm["phi"])
    except ValueError as exc:
        raise ValueError(f"{'--phi' if args.phi is not None else '--A-G'}: {exc}") from None
    check_output_dir(args.out, "--out")
    cluster = (
        contextlib.nullcontext() if args.scheduler is None else scheduler_executor(args.scheduler)
    )
    with cluster as executor:
        res = make_ensemble(
            args.dim,
            args.n,
            phi=args.phi,
            A_G=args.A_G,
            n_packings=args.packings,
            base_seed=args.seed,
            out_dir=args.out,
            ftol=args.ftol,
            workers=args.workers,
            method=args.method,
            progress=not args.quiet,
            executor=executor,
        )
    print(
        f"{args.out}: {len(res.paths)} packings ({len(res.computed)} new, "
        f"{len(res.skipped)} already there, {len(res.not_converged)} not converged, "
        f"{len(res.jammed)} jammed)"
    )
    for k in res.computed:
        s = res.summaries[k]
        print(
            f"  k={k:5d} seed={s['seed']} converged={s['converged']} jammed={s['jammed']} "
            f"z={s['z']:.4f} P={s['pressure']:.6g} phi={s['phi']:.4f}"
        )
    for w in res.warnings:
        warnings.warn(w, RuntimeWarning, stacklevel=1)
    phi = args.phi if args.phi is not None else args.n * args.A_G
    if res.unjammed:
        print(
            f"vctg jam: {len(res.unjammed)} of {len(res.paths)} packings are not jammed "
            f"(k = {res.unjammed[:8]}{' ...' if len(res.unjammed) > 8 else ''}): "
            f"{jamming_note(args.dim, phi)}",
            file=sys.stderr,
        )
        return EXIT_INCOMPLETE
    if res.not_converged:
        print(
            f"vctg jam: {len(res.not_converged)} packings did not converge to --ftol "
            f"{args.ftol:g} (k = {res.not_converged[:8]})",
            file=sys.stderr,
        )
        return EXIT_INCOMPLETE
    return EXIT_OK


def _interrupt_note(args) -> str:
    """What an interrupted command leaves behind, in one clause."""
    from vctg_sim.ensemble.jammed_ensemble import saved_count

    if args.command == "jam":
        folder = Path(args.out)
    elif args.command in ("run", "demo"):
        from vctg_sim.scene.run import ENSEMBLE_SUBDIR

        folder = Path(args.out) / ENSEMBLE_SUBDIR
    else:
        return "nothing was written"
    saved, total = saved_count(folder)
    if total == 0:
        return f"no packings saved in {folder}"
    return f"saved {saved} of {total} packings in {folder}; rerun the same command to resume"


def _handler(module: str, name: str):
    """A command handler imported when the command runs (``module.name(args)``)."""

    def run(args):
        import importlib

        return getattr(importlib.import_module(module), name)(args)

    run.__qualname__ = f"{module}.{name}"
    return run


def _d(text: str) -> str:
    """Help text with the argument's default."""
    return text + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (``PROG: error: ...; see PROG --help``)."""

    def error(self, message):
        self.exit(
            EXIT_USAGE,
            f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n",
        )


def _add_scheduler(parser) -> None:
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the per-packing tasks on the workers of the dask scheduler at ADDRESS "
        "(e.g. tcp://10.0.0.5:8786; needs the dask extra and vctg on the workers); this "
        "process writes every file (default: local worker processes)",
    )


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.HelpFormatter
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--debug", action="store_true", help="on an error, show the Python traceback too"
    )
    p = _Parser(
        prog="vctg",
        formatter_class=fmt,
        parents=[common],
        description="Vector charge theory of granular mechanics: "
        "packings, stress correlations, response, derivations.",
        epilog="exit status: 0 done; 1 incomplete result (not jammed, "
        "not converged, fit failed); 2 refused (bad input, nothing "
        "written); 130/143 interrupted (rerun resumes)",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    # typeshed ties add_parser(parents=...) to the subparsers' class (_Parser); argparse
    # copies the actions of any ArgumentParser, as the plain ``common`` here
    sub = cast(
        "argparse._SubParsersAction[argparse.ArgumentParser]",
        p.add_subparsers(dest="command", metavar="COMMAND"),
    )
    sub.required = True

    j = sub.add_parser(
        "jam", help="jam an ensemble of packings (resumable)", parents=[common], formatter_class=fmt
    )
    j.add_argument("--dim", type=int, choices=(2, 3), required=True, help="dimension")
    j.add_argument("--n", type=_positive_int, required=True, help="grains per packing")
    j.add_argument(
        "--phi",
        type=_finite_float,
        default=None,
        help="nominal packing fraction N A_G / L^d (jams above phi_J ~ 0.84 in 2D, 0.64 in 3D)",
    )
    j.add_argument(
        "--A-G",
        dest="A_G",
        type=_finite_float,
        default=None,
        help="mean grain area/volume in box units (instead of --phi)",
    )
    j.add_argument("--packings", type=_positive_int, default=4, help=_d("packings in the ensemble"))
    j.add_argument(
        "--seed",
        type=_non_negative_int,
        default=0,
        help=_d("base seed (packing k: packing_seed(seed, k))"),
    )
    j.add_argument("--out", required=True, help="output folder (resumes if it exists)")
    j.add_argument("--workers", type=_positive_int, default=2, help=_d("worker processes"))
    _add_scheduler(j)
    j.add_argument(
        "--ftol",
        type=_finite_float,
        default=1e-12,
        help=_d("force tolerance: max |net force| / mean contact force"),
    )
    j.add_argument("--method", default="fire", choices=JAM_METHODS, help=_d("minimiser"))
    j.add_argument("--quiet", action="store_true", help="no progress bar")
    j.set_defaults(func=_jam_main)

    d = sub.add_parser(
        "demo", help="run the demonstration scene", parents=[common], formatter_class=fmt
    )
    d.add_argument("--out", default="vctg-out", help=_d("output folder"))
    d.set_defaults(func=_handler("vctg_sim.scene.run", "demo_main"))

    r = sub.add_parser(
        "run", help="run a scene file or a shipped scene", parents=[common], formatter_class=fmt
    )
    r.add_argument(
        "scene",
        nargs="?",
        default=None,
        help="scene TOML file, or the name of a shipped scene such as 3d_classes or "
        "paper/2d_AG1.04e-4 ('vctg scenes' lists them; default: the built-in default scene)",
    )
    r.add_argument("--out", default="vctg-out", help=_d("output folder"))
    _add_scheduler(r)
    r.set_defaults(func=_handler("vctg_sim.scene.run", "run_main"))

    m = sub.add_parser(
        "measure",
        help="measure, fit and report packings made elsewhere (LAMMPS, HOOMD, ASE, npz, CSV)",
        parents=[common],
        formatter_class=fmt,
    )
    m.add_argument("files", nargs="+", help="packing files or globs (every frame one packing)")
    m.add_argument(
        "--format",
        default="auto",
        choices=("auto", "npz", "csv", "lammps-dump", "lammps-data", "gsd", "extxyz"),
        help=_d("file format ('auto': from the file names)"),
    )
    m.add_argument("--out", default="vctg-out", help=_d("output folder"))
    m.add_argument(
        "--classes",
        default=None,
        help="candidate classes, comma-separated (default: the scene default, isotropic)",
    )
    m.add_argument(
        "--measure",
        default="correlations",
        help=_d("what to measure, comma-separated: correlations, response, hessian"),
    )
    m.add_argument("--relax", action="store_true", help="re-minimise each packing first")
    m.add_argument(
        "--max-residual",
        type=float,
        default=1e-6,
        help=_d("largest force-balance residual of a packing that is measured"),
    )
    m.add_argument(
        "--type-diameters",
        default=None,
        help="grain diameters per type for files without sizes, e.g. 1=1.0,2=1.4",
    )
    m.set_defaults(func=_handler("vctg_sim.scene.run", "measure_main"))

    ls = sub.add_parser(
        "scenes",
        help="list the shipped scenes (run one with vctg run NAME)",
        parents=[common],
        formatter_class=fmt,
    )
    ls.set_defaults(func=_handler("vctg_sim.scene.run", "scenes_main"))

    sc = sub.add_parser(
        "scene",
        help="print a scene template or the key reference, or check a scene file",
        parents=[common],
        formatter_class=fmt,
    )
    sc.add_argument(
        "scene", nargs="?", default=None, help="scene TOML file or shipped scene name to check"
    )
    sc.add_argument(
        "--template",
        action="store_true",
        help="print a commented scene with every key at its default",
    )
    sc.add_argument(
        "--dim", type=int, choices=(2, 3), default=2, help=_d("dimension of the --template")
    )
    sc.add_argument(
        "--reference", action="store_true", help="print the Markdown table of the scene keys"
    )
    sc.set_defaults(func=_handler("vctg_sim.scene.run", "scene_main"))

    names = "; ".join(f"{dd}D: {', '.join(DERIVE_CLASSES[dd])}" for dd in (2, 3))
    v = sub.add_parser(
        "derive",
        parents=[common],
        formatter_class=fmt,
        help="print closed forms (correlator, Green's function, pressure)",
    )
    v.add_argument("--dim", type=int, choices=(2, 3), default=2, help=_d("dimension"))
    v.add_argument(
        "--class",
        dest="cls",
        default="isotropic",
        metavar="CLASS",
        help=_d(f"symmetry class of Lambda^-1 ({names})"),
    )
    v.add_argument(
        "--what",
        choices=("correlator", "green", "pressure"),
        default="correlator",
        help=_d("which quantity"),
    )
    v.add_argument(
        "--format", choices=("markdown", "latex"), default="markdown", help=_d("output format")
    )
    v.add_argument(
        "--form",
        choices=DERIVE_FORMS,
        default="auto",
        help=_d(
            "auto: the cancelled closed form where it is cheap (2D, 3D isotropic), "
            "else the structured exact form; closed: force the cancelled form (3D "
            "classes beyond isotropic: minutes or more); structured: named intermediates"
        ),
    )
    v.add_argument(
        "--write-kernel",
        dest="write_kernel",
        default=None,
        metavar="PATH",
        help="also write the generated numpy kernel source to PATH",
    )
    v.set_defaults(func=_handler("vctg_theory.derive_cli", "derive_main"))
    return p


_RECORDED = re.compile(r"(?:\w+Warning: )?(.*?)(?: \(x\d+\))?")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


@contextlib.contextmanager
def _one_line_warnings(prog: str):
    """Show each distinct warning once, as ``prog: warning: message`` on stderr."""
    seen = set()

    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        # a worker's recorded copy ("Category: message (xN)") of one already shown counts once
        key = _RECORDED.fullmatch(text)
        key = key.group(1) if key else text
        if key not in seen:
            seen.add(key)
            print(f"{prog}: warning: {text}", file=sys.stderr, flush=True)

    with warnings.catch_warnings():  # restores the filters and showwarning after
        warnings.simplefilter("always")
        warnings.showwarning = show
        yield


def _is_usage_error(exc: BaseException) -> bool:
    """Whether ``exc`` means "refused before any work" (exit 2)."""
    if isinstance(exc, _USAGE_ERRORS):
        return True
    from vctg_sim.storage.dirlock import DirectoryBusy

    return isinstance(exc, DirectoryBusy)


def main(argv=None) -> int:
    """Run one command; returns its exit status (also for usage errors, --help, --version)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: usage error (2), --help / --version (0)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    prog = f"vctg {args.command}"
    from vctg_sim.ensemble.workers import (
        Terminated,
        call_interruptibly,
        exit_status,
        release_held_signals,
        signal_name,
        signals_as_exceptions,
    )

    with signals_as_exceptions(), _one_line_warnings(prog):
        try:
            release_held_signals()  # a signal held at start-up (vctg_sim.launch) lands here
            # an error that follows a Ctrl-C / SIGTERM is that interrupt (call_interruptibly)
            return int(call_interruptibly(args.func, args) or 0)
        except (KeyboardInterrupt, Terminated) as exc:
            print(
                f"\n{prog}: interrupted by {signal_name(exc)}: {_interrupt_note(args)}",
                file=sys.stderr,
                flush=True,
            )
            return exit_status(exc)
        except Exception as exc:  # noqa: BLE001 - the CLI's one place that reports errors
            if args.debug:
                traceback.print_exc()
            usage = _is_usage_error(exc)
            kind = (
                "error"
                if usage or isinstance(exc, RuntimeError)
                else f"internal error ({type(exc).__name__}; --debug shows the traceback)"
            )
            print(f"{prog}: {kind}: {_one_line(exc)}", file=sys.stderr, flush=True)
            return EXIT_USAGE if usage else EXIT_INCOMPLETE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
