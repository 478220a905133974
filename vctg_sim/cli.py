"""``vctg`` command line: ``vctg jam``, ``vctg demo``, ``vctg run``, ``vctg derive``.

``jam`` is implemented here (``vctg_sim.ensemble.jammed_ensemble.make_ensemble``); ``demo``/``run`` are
``vctg_sim.scene.run.demo_main``/``run_main`` and ``derive`` is
``vctg_theory.derive_cli.derive_main``, each receiving the parsed ``argparse.Namespace``.
For ``derive``, ``--class`` is stored as ``args.cls`` (``class`` is a Python keyword).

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
message once.  Pool workers never outlive the command (:mod:`vctg_sim.ensemble.workers`).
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

from vctg_sim.ensemble.jammed_ensemble import make_ensemble, saved_count
from vctg_sim.ensemble.workers import (
    Terminated,
    call_interruptibly,
    exit_status,
    release_held_signals,
    signal_name,
    signals_as_exceptions,
)
from vctg_sim.packing.jammed import jamming_note
from vctg_sim.scene.run import ENSEMBLE_SUBDIR, SceneError, demo_main, run_main
from vctg_sim.storage.dirlock import DirectoryBusy, check_output_dir
from vctg_theory.derive_cli import DERIVE_FORMS, derive_main
from vctg_theory.moduli import class_names

__all__ = ["main", "build_parser", "package_version", "EXIT_OK", "EXIT_INCOMPLETE", "EXIT_USAGE"]

EXIT_OK, EXIT_INCOMPLETE, EXIT_USAGE = 0, 1, 2
#: errors that mean "refused before any work" (exit 2); anything else is exit 1
_USAGE_ERRORS = (
    ValueError,
    SceneError,
    DirectoryBusy,
    FileNotFoundError,
    NotADirectoryError,
    PermissionError,
    IsADirectoryError,
)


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
    if (args.phi is None) == (args.A_G is None):
        raise ValueError("give exactly one of --phi and --A-G")
    check_output_dir(args.out, "--out")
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
    if args.command == "jam":
        folder = Path(args.out)
    elif args.command in ("run", "demo"):
        folder = Path(args.out) / ENSEMBLE_SUBDIR
    else:
        return "nothing was written"
    saved, total = saved_count(folder)
    if total == 0:
        return f"no packings saved in {folder}"
    return f"saved {saved} of {total} packings in {folder}; rerun the same command to resume"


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
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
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
    j.add_argument(
        "--ftol",
        type=_finite_float,
        default=1e-12,
        help=_d("force tolerance: max |net force| / mean contact force"),
    )
    j.add_argument(
        "--method", default="fire", choices=("fire", "cg", "lbfgs"), help=_d("minimiser")
    )
    j.add_argument("--quiet", action="store_true", help="no progress bar")
    j.set_defaults(func=_jam_main)

    d = sub.add_parser(
        "demo", help="run the demonstration scene", parents=[common], formatter_class=fmt
    )
    d.add_argument("--out", default="vctg-out", help=_d("output folder"))
    d.set_defaults(func=demo_main)

    r = sub.add_parser("run", help="run a scene file", parents=[common], formatter_class=fmt)
    r.add_argument(
        "scene",
        nargs="?",
        default=None,
        help="scene TOML file (default: the built-in default scene)",
    )
    r.add_argument("--out", default="vctg-out", help=_d("output folder"))
    r.set_defaults(func=run_main)

    names = "; ".join(f"{dd}D: {', '.join(class_names(dd))}" for dd in (2, 3))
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
    v.set_defaults(func=derive_main)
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


def main(argv=None) -> int:
    """Run one command; returns its exit status (also for usage errors, --help, --version)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: usage error (2), --help / --version (0)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    prog = f"vctg {args.command}"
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
            usage = isinstance(exc, _USAGE_ERRORS)
            kind = (
                "error"
                if usage or isinstance(exc, RuntimeError)
                else f"internal error ({type(exc).__name__}; --debug shows the traceback)"
            )
            print(f"{prog}: {kind}: {_one_line(exc)}", file=sys.stderr, flush=True)
            return EXIT_USAGE if usage else EXIT_INCOMPLETE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
