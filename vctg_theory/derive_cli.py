"""``vctg derive``: print closed forms for any built-in class of Lambda^{-1}.

``derive_main(args)`` is the handler the CLI calls; ``args`` has attributes ``dim``,
``class`` / ``cls`` / ``class_`` (class name), ``what`` (``correlator``, ``green`` or
``pressure``), ``format`` (``markdown`` or ``latex``) and ``write_kernel`` (a path, or
None: where to write the generated numpy kernel source).

Closed forms are the cancelled gauge-free (projector) results of
:mod:`vctg_theory.kernels` (``symbolic_correlator`` / ``symbolic_green``); Voigt order
and normalisation as in DESIGN.md sections 1-2.  Large 3D classes (more than a handful
of parameters) produce very long expressions and take minutes to cancel.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import sympy as sp

from .kernels import Kernel, pressure_correlation, symbolic_correlator, symbolic_green
from .moduli import moduli
from .voigt import voigt_labels

__all__ = ["derive_main", "derive_text", "build_parser", "main"]


def _class_name(args) -> str:
    for attr in ("class_", "cls", "class"):
        v = getattr(args, attr, None)
        if v:
            return v
    return "isotropic"


def derive_text(dim: int, name: str, what: str = "correlator", fmt: str = "markdown") -> str:
    """The closed forms as a Markdown (LaTeX math) or plain LaTeX document string."""
    if what not in ("correlator", "green", "pressure"):
        raise ValueError(f"what must be correlator, green or pressure, got {what!r}")
    if fmt not in ("markdown", "latex"):
        raise ValueError(f"format must be markdown or latex, got {fmt!r}")
    m = moduli(name, dim)
    if not m.major_symmetric:
        raise ValueError(f"class {name!r} has no major symmetry: its closed forms are those of "
                         "'general' evaluated at the effective compliance W = sym(R Lambda)^-1")
    lab = voigt_labels(dim)
    axes = "xyz"[:dim]
    rows: list[tuple[str, sp.Expr]] = []
    if what == "pressure":
        rows.append((r"\langle \Delta P(\mathbf q)\Delta P(-\mathbf q)\rangle", pressure_correlation(m)))
    elif what == "correlator":
        C = symbolic_correlator(m, "closed")
        n = len(lab)
        for a in range(n):
            for b in range(a, n):
                rows.append((f"C_{{{lab[a]}{lab[b]}}}", sp.factor(C[a, b])))
    else:
        G = symbolic_green(m, "closed")
        for a in range(len(lab)):
            for k in range(dim):
                rows.append((f"G_{{{lab[a]}{axes[k]}}}", sp.factor(G[a, k])))
    title = f"{what} of class {m.name!r} ({dim}D), parameters {', '.join(m.params)}"
    conv = ("Voigt order " + ", ".join(lab) + "; Fourier convention d_j <-> -i q_j; "
            "C = <dSigma_a(q) dSigma_b(-q)> in the paper's normalisation")
    out = []
    if fmt == "markdown":
        out += [f"# {title}", "", conv, "", r"$\Lambda^{-1} = " + sp.latex(m.matrix) + "$", ""]
        for lhs, e in rows:
            out.append(f"$$ {lhs} = {sp.latex(e)} $$")
            out.append("")
    else:
        out += [f"% {title}", f"% {conv}", r"\begin{align}"]
        out += [f"  {lhs} &= {sp.latex(e)} \\\\" for lhs, e in rows]
        out += [r"\end{align}"]
    return "\n".join(out) + "\n"


def _write_kernel(m, what: str, path: str) -> None:
    if what == "pressure":
        what = "correlator"
    Path(path).write_text(Kernel(m, what).regenerate())


def derive_main(args) -> int:
    """CLI handler: print the closed forms; optionally write the generated kernel source."""
    name = _class_name(args)
    dim = int(getattr(args, "dim", 2) or 2)
    what = getattr(args, "what", "correlator") or "correlator"
    fmt = getattr(args, "format", "markdown") or "markdown"
    try:
        text = derive_text(dim, name, what, fmt)
    except ValueError as e:
        print(f"vctg derive: {e}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    path = getattr(args, "write_kernel", None)
    if path:
        _write_kernel(moduli(name, dim), what, path)
        print(f"kernel source written to {path}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="derive_class", description=__doc__.splitlines()[0])
    p.add_argument("--dim", type=int, choices=(2, 3), default=2)
    p.add_argument("--class", dest="class_", default="isotropic")
    p.add_argument("--what", choices=("correlator", "green", "pressure"), default="correlator")
    p.add_argument("--format", choices=("markdown", "latex"), default="markdown")
    p.add_argument("--write-kernel", dest="write_kernel", default=None, metavar="PATH")
    return p


def main(argv=None) -> int:
    return derive_main(build_parser().parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
