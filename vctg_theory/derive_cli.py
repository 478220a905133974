"""``vctg derive``: print closed forms for any built-in class of Lambda^{-1}.

``derive_main(args)`` is the handler the CLI calls; ``args`` has attributes ``dim``,
``cls`` (or ``class_`` / ``class``: the class name), ``what`` (``correlator``, ``green`` or
``pressure``), ``format``
(``markdown`` or ``latex``), ``form`` (:data:`DERIVE_FORMS`) and ``write_kernel`` (a path,
or None: where to write the generated numpy kernel source).

Two exact forms, derived here from the compliance ``W`` (docs/conventions.md: Voigt order, Fourier
sign; Voigt
order and normalisation as there), never transcribed:

* ``closed`` -- every entry one cancelled, factored fraction (:func:`symbolic_correlator`
  / :func:`symbolic_green` of :mod:`vctg_theory.kernels`).  Cheap in 2D (Airy form) and
  for 3D isotropic; for larger 3D classes sympy's cancellation costs from ~30 s (cubic) to
  far beyond 5 min (hexagonal, general), and the result is tens of KB of polynomials.
* ``structured`` -- the gauge-free projector with named intermediates, every line exact
  and short: ``K = T W T^T`` (entries ``k_jl`` as polynomials in ``q``), its adjugate
  ``a_jl`` (cofactors of the ``k``) and determinant ``D = det K``, ``V = W T^T`` (entries
  ``v_bj``); then ``C = W - V a V^T / D``, ``G = i V a / D`` and
  ``<dP dP> = p^T W p - u^T a u / D`` with ``u = V^T p``.  Seconds for every class.
* ``auto`` (default) -- ``closed`` in 2D and for 3D isotropic, else ``structured``.

The output says which form it is; progress lines (one per stage, with times) go to
stderr when ``progress`` is given.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import sympy as sp

from .correlators import pressure_vector
from .kernels import Kernel, pressure_correlation, symbolic_correlator, symbolic_green
from .moduli import class_names, moduli
from .potentials import q_symbols
from .voigt import divergence_matrix, voigt_labels

__all__ = [
    "derive_main",
    "derive_text",
    "structured_form",
    "build_parser",
    "main",
    "DERIVE_FORMS",
    "resolve_form",
    "check_kernel_path",
    "derivable_classes",
    "tex_name",
]

DERIVE_FORMS = ("auto", "closed", "structured")
WHATS = ("correlator", "green", "pressure")
#: the order of magnitude of the computer algebra behind the cancelled closed form, for the
#: note printed before a slow derivation (3D; other classes take seconds)
CLOSED_FORM_COST = {
    "cubic": "~30 s to 2 min",
    "hexagonal": "more than 5 min",
    "tetragonal": "more than 5 min",
    "orthorhombic": "more than 5 min",
    "monoclinic": "more than 5 min",
    "general": "more than 5 min",
}


def resolve_form(dim: int, name: str, form: str = "auto") -> str:
    """``'closed'`` or ``'structured'`` for ``form`` in :data:`DERIVE_FORMS`."""
    if form not in DERIVE_FORMS:
        raise ValueError(f"form must be one of {', '.join(DERIVE_FORMS)}, got {form!r}")
    if form != "auto":
        return form
    return "closed" if dim == 2 or name == "isotropic" else "structured"


def _axes(dim):
    return "xyz"[:dim]


#: LaTeX names of the wave-vector symbols (sympy's ``qx`` -> ``q_x``)
_Q_NAMES = {q: f"q_{{{a}}}" for a, q in zip("xyz", q_symbols(3))}
#: LaTeX names of the modulus parameters that are not spelled as LaTeX (``lam`` is lambda)
_PARAM_TEX = {"lam": r"\lambda", "mu": r"\mu"}


def tex_name(param: str) -> str:
    """The LaTeX symbol of a modulus parameter: ``lam`` -> ``\\lambda``, ``mu`` -> ``\\mu``,
    ``L12`` -> ``L_{12}`` (Voigt indices)."""
    if param in _PARAM_TEX:
        return _PARAM_TEX[param]
    if param.startswith("L") and param[1:].isdigit():
        return f"L_{{{param[1:]}}}"
    return param


def derivable_classes(dim: int) -> tuple:
    """The classes ``vctg derive`` derives in ``dim`` D: the built-in classes with major
    symmetry (a class without it has the closed forms of ``general`` at its effective
    compliance)."""
    return tuple(c for c in class_names(dim) if moduli(c, dim).major_symmetric)


def _tex(e) -> str:
    names = dict(_Q_NAMES)
    names.update({s: tex_name(s.name) for s in e.free_symbols if s.name in _PARAM_TEX})
    return sp.latex(e, symbol_names=names)


def _sym_matrix(prefix: str, dim: int) -> sp.Matrix:
    """Symmetric ``[d, d]`` matrix of symbols ``prefix_{jl}`` (``j <= l``, axis letters)."""
    ax = _axes(dim)
    M = sp.zeros(dim, dim)
    for j in range(dim):
        for l in range(j, dim):
            M[j, l] = M[l, j] = sp.Symbol(f"{prefix}_{{{ax[j]}{ax[l]}}}")
    return M


def structured_form(m, what: str, progress=None) -> dict:
    """The structured exact form of class ``m`` (major-symmetric) for ``what``.

    Returns ``{"stages": [(title, [(symbol, expr), ...]), ...], "result": [(lhs, expr)]}``:
    each stage defines its symbols (``k``, ``a``, ``D``, ``v``; ``u`` for the pressure) in
    terms of ``q``, the parameters and earlier stages; the result entries (``lhs`` a LaTeX
    label) are written in the stage symbols.  ``progress(text)`` is called once per stage."""
    say = progress or (lambda text: None)
    dim = m.dim
    qs = q_symbols(dim)
    W = m.compliance
    T = divergence_matrix(qs)
    lab = voigt_labels(dim)
    ax = _axes(dim)

    Kx = (T * W * T.T).applyfunc(lambda e: sp.Poly(sp.expand(e), *qs).as_expr())
    k = _sym_matrix("k", dim)
    stage_k = [(k[j, l], Kx[j, l]) for j in range(dim) for l in range(j, dim)]
    say(f"K = T W T^T: {len(stage_k)} entries")

    adj = k.adjugate().applyfunc(sp.expand)
    a = _sym_matrix("a", dim)
    stage_a = [(a[j, l], adj[j, l]) for j in range(dim) for l in range(j, dim)]
    D = sp.Symbol("D")
    stage_d = [(D, sp.expand(sum(k[0, l] * a[l, 0] for l in range(dim))))]
    say("adj(K), det K: cofactors of the k")

    Vx = (W * T.T).applyfunc(sp.expand)
    V = sp.zeros(len(lab), dim)
    stage_v = []
    for b in range(len(lab)):
        for j in range(dim):
            if Vx[b, j] != 0:
                V[b, j] = sp.Symbol(f"v_{{{lab[b]},{ax[j]}}}")
                stage_v.append((V[b, j], Vx[b, j]))
    say(f"V = W T^T: {len(stage_v)} non-zero entries")

    stages = [
        (
            r"$K = T W T^{\mathsf T}$ (symmetric; $T_{j,b}$: $(T\Sigma)_j = q_i \sigma_{ij}$)",
            stage_k,
        ),
        (r"$a = \operatorname{adj} K$ (symmetric)", stage_a),
        (r"$D = \det K$", stage_d),
        (r"$V = W T^{\mathsf T}$", stage_v),
    ]
    result = []
    if what == "correlator":
        VaV = (V * a * V.T).applyfunc(sp.expand)
        for i in range(len(lab)):
            for j in range(i, len(lab)):
                result.append((f"C_{{{lab[i]}{lab[j]}}}", W[i, j] - VaV[i, j] / D))
    elif what == "green":
        Va = (V * a).applyfunc(sp.expand)
        for b in range(len(lab)):
            for j in range(dim):
                result.append((f"G_{{{lab[b]}{ax[j]}}}", sp.I * Va[b, j] / D))
    else:
        p = pressure_vector(dim)
        ux = (V.T * p).applyfunc(sp.expand)
        u = sp.Matrix([sp.Symbol(f"u_{{{ax[j]}}}") for j in range(dim)])
        stages.append(
            (
                r"$u = V^{\mathsf T} p$, $P = p\cdot\Sigma = \mathrm{tr}\,\sigma/d$",
                [(u[j], ux[j]) for j in range(dim)],
            )
        )
        wpp = sp.expand((p.T * W * p)[0, 0])
        result.append(
            (
                r"\langle \Delta P(\mathbf q)\Delta P(-\mathbf q)\rangle",
                wpp - sp.expand((u.T * a * u)[0, 0]) / D,
            )
        )
    say(f"result: {len(result)} entries")
    return {"stages": stages, "result": result}


def _closed_rows(m, what: str, progress=None) -> list:
    say = progress or (lambda text: None)
    lab = voigt_labels(m.dim)
    ax = _axes(m.dim)
    rows = []
    if what == "pressure":
        rows.append(
            (r"\langle \Delta P(\mathbf q)\Delta P(-\mathbf q)\rangle", pressure_correlation(m))
        )
    elif what == "correlator":
        C = symbolic_correlator(m, "closed")
        say("cancelled C(q)")
        n = len(lab)
        for a in range(n):
            for b in range(a, n):
                rows.append((f"C_{{{lab[a]}{lab[b]}}}", sp.factor(C[a, b])))
    else:
        G = symbolic_green(m, "closed")
        say("cancelled G(q)")
        for a in range(len(lab)):
            for k in range(m.dim):
                rows.append((f"G_{{{lab[a]}{ax[k]}}}", sp.factor(G[a, k])))
    say(f"factored {len(rows)} entries")
    return rows


def derive_text(
    dim: int,
    name: str,
    what: str = "correlator",
    fmt: str = "markdown",
    form: str = "auto",
    progress=None,
) -> str:
    """The exact forms as a Markdown (LaTeX math) or plain LaTeX document string.

    ``form``: see the module docstring; ``progress(text)`` receives one line per stage."""
    if what not in WHATS:
        raise ValueError(f"what must be correlator, green or pressure, got {what!r}")
    if fmt not in ("markdown", "latex"):
        raise ValueError(f"format must be markdown or latex, got {fmt!r}")
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    if name not in class_names(dim):
        raise ValueError(
            f"unknown symmetry class {name!r} in {dim}D; classes: "
            f"{', '.join(derivable_classes(dim))}"
        )
    m = moduli(name, dim)
    if not m.major_symmetric:
        raise ValueError(
            f"class {name!r} has no major symmetry: its closed forms are those of "
            "'general' evaluated at the effective compliance W = sym(R Lambda)^-1"
        )
    kind = resolve_form(dim, name, form)
    lab = voigt_labels(dim)
    conv = (
        "Voigt order "
        + ", ".join(lab)
        + r"; Fourier convention $\partial_j \leftrightarrow -i q_j$; "
        r"$C = \langle \delta\Sigma_a(\mathbf q)\,\delta\Sigma_b(-\mathbf q)\rangle$ in the "
        r"paper's "
        r"normalisation; $W$ is the effective compliance ($W = \Lambda^{-1} R^{-1}$ for this class)"
    )
    if fmt == "markdown":
        pars = ", ".join(f"{p} (${tex_name(p)}$)" for p in m.params)
    else:
        pars = ", ".join(f"{p} ({tex_name(p)})" for p in m.params)
    title = f"{what} of class {m.name!r} ({dim}D), parameters {pars}"
    if kind == "closed":
        note = "Form: closed -- every entry a cancelled, factored fraction."
        stages, rows = [], _closed_rows(m, what, progress)
    else:
        cost = CLOSED_FORM_COST.get(name, "a few seconds")
        note = (
            "Form: structured exact -- the gauge-free projector with named intermediates; "
            "every line is exact, and substituting them gives the cancelled closed form "
            f"(`--form closed`; for this class {cost} of computer algebra)."
        )
        sf = structured_form(m, what, progress)
        stages, rows = sf["stages"], sf["result"]
    final = {
        "correlator": r"$C = W - V a V^{\mathsf T}/D$",
        "green": r"$G = i\, V a / D$",
        "pressure": r"$\langle \Delta P \Delta P\rangle = p^{\mathsf T} W p - u^{\mathsf T} a u / "
        r"D$",
    }[what]
    out = []
    if fmt == "markdown":
        out += [
            f"# {title}",
            "",
            note,
            "",
            conv,
            "",
            r"$\Lambda^{-1} = " + _tex(m.matrix) + "$",
            "",
        ]
        if stages:
            out += [r"$W = " + _tex(m.compliance) + "$", ""]
            for head, entries in stages:
                out += [f"## {head}", ""]
                out += [f"$$ {_tex(sym)} = {_tex(e)} $$" for sym, e in entries]
                out.append("")
            out += [f"## Result: {final}", ""]
        for lhs, e in rows:
            out.append(f"$$ {lhs} = {_tex(e)} $$")
            out.append("")
    else:
        out += [
            f"% {title}",
            f"% {note}",
            f"% {conv}",
            r"\[ \Lambda^{-1} = " + _tex(m.matrix) + r" \]",
        ]
        if stages:
            out.append(r"\[ W = " + _tex(m.compliance) + r" \]")
            for head, entries in stages:
                out += [f"% {head}", r"\begin{align}"]
                out += [f"  {_tex(sym)} &= {_tex(e)} \\\\" for sym, e in entries]
                out += [r"\end{align}"]
            out.append(f"% result: {final}")
        out += [r"\begin{align}"]
        out += [f"  {lhs} &= {_tex(e)} \\\\" for lhs, e in rows]
        out += [r"\end{align}"]
    return "\n".join(out) + "\n"


def check_kernel_path(path) -> Path:
    """``path`` as a ``Path`` if a kernel source can be written there (its folder exists
    and is writable, and it is not a directory); ``ValueError`` naming
    ``--write-kernel`` otherwise.  Writes nothing."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"--write-kernel {p} is a directory; give a file path")
    parent = p.absolute().parent
    if not parent.is_dir():
        raise ValueError(
            f"--write-kernel {p}: folder {parent} does not exist; create it or give another path"
        )
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ValueError(f"--write-kernel {p} is not writable; give a path you can write to")
    return p


def _write_kernel(m, what: str, path: Path) -> None:
    if what == "pressure":
        what = "correlator"
    path.write_text(Kernel(m, what).regenerate())


def _class_name(args) -> str:
    # argparse stores --class under a name chosen by the caller (class is a keyword)
    for attr in ("cls", "class_", "class"):
        v = getattr(args, attr, None)
        if v:
            return v
    return "isotropic"


def derive_main(args) -> int:
    """CLI handler: print the exact forms; optionally write the generated kernel source.
    A bad argument is one line on stderr and exit status 2, checked before any work."""
    try:
        return _derive(args)
    except ValueError as exc:
        print(f"vctg derive: error: {exc}", file=sys.stderr)
        return 2


def _derive(args) -> int:
    name, dim = _class_name(args), int(args.dim)
    what, fmt = args.what, args.format
    form = getattr(args, "form", None) or "auto"  # older callers' namespaces lack it
    kernel_path = check_kernel_path(args.write_kernel) if args.write_kernel else None
    if what not in WHATS:
        raise ValueError(f"what must be correlator, green or pressure, got {what!r}")
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    if name not in derivable_classes(dim):
        known = name in class_names(dim)
        raise ValueError(
            f"{'class' if known else 'unknown symmetry class'} {name!r} "
            f"{'has no major symmetry and is not derived' if known else f'in {dim}D'}; "
            f"classes: {', '.join(derivable_classes(dim))}"
        )
    kind = resolve_form(dim, name, form)
    t0 = time.perf_counter()

    def progress(text):
        print(
            f"vctg derive: [{time.perf_counter() - t0:5.1f} s] {text}", file=sys.stderr, flush=True
        )

    if kind == "closed" and dim == 3 and name in CLOSED_FORM_COST:
        progress(
            f"closed form of 3D {name}: expect {CLOSED_FORM_COST[name]} "
            "(--form structured takes seconds)"
        )
    else:
        progress(f"{what} of {dim}D {name}, {kind} form (seconds)")
    text = derive_text(dim, name, what, fmt, form, progress)
    sys.stdout.write(text)
    if kernel_path is not None:
        progress(f"generating the kernel source -> {kernel_path}")
        _write_kernel(moduli(name, dim), what, kernel_path)
        progress(f"kernel source written to {kernel_path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="derive_class",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--dim", type=int, choices=(2, 3), default=2, help="dimension")
    p.add_argument("--class", dest="cls", default="isotropic", help="class name")
    p.add_argument("--what", choices=WHATS, default="correlator", help="quantity")
    p.add_argument("--format", choices=("markdown", "latex"), default="markdown", help="output")
    p.add_argument("--form", choices=DERIVE_FORMS, default="auto", help="exact form")
    p.add_argument(
        "--write-kernel",
        dest="write_kernel",
        default=None,
        metavar="PATH",
        help="write the generated kernel source here",
    )
    return p


def main(argv=None) -> int:
    return derive_main(build_parser().parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
