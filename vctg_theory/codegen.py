"""sympy -> readable, vectorised numpy source, cached in memory and on disk.

A kernel is a plain Python function ``kernel(q, p1, p2, ...)``: ``q`` has shape
``[..., d]`` and the parameters are scalars; it returns a float64 array
``[..., rows, cols]``.  The source carries a header naming the expression it was
generated from and the sympy version, uses common-subexpression elimination, and is
kept under the cache directory (``$VCTG_CACHE_DIR``, default ``~/.cache/vctg``) so a
second use in a new process costs one ``exec``.  Files are written atomically.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import sympy as sp
from sympy.printing.numpy import NumPyPrinter

__all__ = ["generate_source", "compile_source", "cached_kernel", "cache_dir", "CODEGEN_VERSION"]

CODEGEN_VERSION = "4"
BLOCK = 2048  # q-points per block: temporaries stay in cache (measured: 2048 best of 512..65536)
_MEMO: dict[str, object] = {}


def cache_dir() -> Path:
    return Path(os.environ.get("VCTG_CACHE_DIR", Path.home() / ".cache" / "vctg")) / "kernels"


class _Printer(NumPyPrinter):
    """NumPy printer that writes integer powers as products (faster and exact-er than
    ``np.power`` for small exponents) and uses ``numpy`` as ``np``."""

    def __init__(self):
        super().__init__({"fully_qualified_modules": False, "inline": True})
        self.module_imports.clear()

    def _print_Pow(self, expr, rational=False):
        b, e = expr.as_base_exp()
        if e.is_Integer and 1 < int(e) <= 8:
            s = self.parenthesize(b, 100)
            return "*".join([s] * int(e))
        if e.is_Integer and -8 <= int(e) < 0:
            s = self.parenthesize(b, 100)
            return "1.0/(" + "*".join([s] * (-int(e))) + ")"
        if e == sp.Rational(1, 2):
            return f"np.sqrt({self._print(b)})"
        return super()._print_Pow(expr, rational=rational)

    def _print_Rational(self, expr):
        return f"({float(expr.p)!r}/{float(expr.q)!r})"

    def _print_Integer(self, expr):
        return f"{float(expr)!r}"


def generate_source(matrix: sp.Matrix, q_syms, params, func_name: str, description: str,
                    stages=()) -> str:
    """Source of ``func_name(q, *params)`` evaluating ``matrix`` ``[rows, cols]``.

    ``stages`` is an optional sequence of ``(symbol, expression)`` intermediate
    assignments (evaluated in order) that ``matrix`` may refer to; this keeps structured
    expressions (e.g. an adjugate over a determinant) structured instead of expanded.
    Entries identically zero are left zero.
    """
    matrix = sp.Matrix(matrix)
    rows, cols = matrix.shape
    entries = [(a, b, matrix[a, b]) for a in range(rows) for b in range(cols) if matrix[a, b] != 0]
    stages = list(stages)
    exprs = [e for _, e in stages] + [e for _, _, e in entries]
    repl, reduced_all = sp.cse(exprs, symbols=sp.numbered_symbols("x"), optimizations="basic")
    stage_lines = [(sym, red) for (sym, _), red in zip(stages, reduced_all[:len(stages)])]
    reduced = reduced_all[len(stages):]
    pr = _Printer()
    pnames = [str(p) for p in params]
    sig = ", ".join(["q"] + pnames)
    lines = [
        f"def _{func_name}_block(q, out, {', '.join(pnames)}):" if pnames else f"def _{func_name}_block(q, out):",
        f'    """Evaluate on a block: q [m, {len(q_syms)}] -> out [m, {rows}, {cols}] (pre-zeroed)."""',
    ]
    for k, s in enumerate(q_syms):
        lines.append(f"    {s} = q[:, {k}]")
    # cse may hoist subexpressions of later stages above the stage symbols they use,
    # so emit in dependency order.
    pending = [(sym, expr) for sym, expr in repl] + stage_lines
    defined = set(q_syms) | set(params)
    while pending:
        progressed = False
        for item in list(pending):
            sym, expr = item
            if expr.free_symbols <= defined:
                lines.append(f"    {sym} = {pr.doprint(expr)}")
                defined.add(sym)
                pending.remove(item)
                progressed = True
        if not progressed:
            raise RuntimeError(f"unresolvable intermediate symbols in {[s for s, _ in pending]}")
    for (a, b, _), expr in zip(entries, reduced):
        lines.append(f"    out[:, {a}, {b}] = {pr.doprint(expr)}")
    # Blocks keep every temporary in cache: numpy expression evaluation is memory bound.
    lines += [
        "",
        "",
        f"def {func_name}({sig}):",
        f'    """Generated from: {description}.',
        "",
        f"    q [..., {len(q_syms)}] (any batch shape) -> float64 [..., {rows}, {cols}].",
        '    """',
        "    q = np.asarray(q, dtype=np.float64)",
        f"    flat = q.reshape(-1, {len(q_syms)})",
        f"    out = np.zeros((flat.shape[0], {rows}, {cols}))",
        f"    for s in range(0, flat.shape[0], {BLOCK}):",
        f"        _{func_name}_block(flat[s:s + {BLOCK}], out[s:s + {BLOCK}]" + "".join(f", {p}" for p in pnames) + ")",
        f"    return out.reshape(q.shape[:-1] + ({rows}, {cols}))",
    ]
    # functions the printer used unqualified (sin, cos, sqrt, ... of rotated classes)
    extra = "".join(f"from {mod} import {', '.join(sorted(names))}\n"
                    for mod, names in sorted(pr.module_imports.items()) if names)
    header = textwrap.dedent(f'''\
        # Generated by vctg_theory.codegen (version {CODEGEN_VERSION}) with sympy {sp.__version__}.
        # Source expression: {description}
        # Do not edit: regenerate from the symbolic layer.
        import numpy as np
        ''') + extra + "\n"
    return header + "\n".join(lines) + "\n"


def compile_source(source: str, func_name: str):
    namespace: dict = {}
    exec(compile(source, f"<vctg kernel {func_name}>", "exec"), namespace)
    return namespace[func_name]


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".py")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def cached_kernel(key: str, builder, func_name: str = "kernel"):
    """Return ``(function, source)`` for ``key``; ``builder()`` -> source on a miss.

    ``key`` must identify the expression completely (class matrix, quantity, form);
    the sympy and codegen versions are added here.
    """
    full = hashlib.sha256(f"{key}|sympy={sp.__version__}|cg={CODEGEN_VERSION}".encode()).hexdigest()[:24]
    if full in _MEMO:
        return _MEMO[full]
    path = cache_dir() / f"{func_name}_{full}.py"
    source = None
    if path.exists():
        try:
            source = path.read_text()
            fn = compile_source(source, func_name)
        except (OSError, SyntaxError, KeyError):
            source = None  # a damaged cache entry is regenerated, never trusted
    if source is None:
        source = builder()
        fn = compile_source(source, func_name)
        try:
            _atomic_write(path, source)
        except OSError:
            pass  # read-only home: keep the in-memory kernel
    _MEMO[full] = (fn, source)
    return _MEMO[full]


def random_points(rng: np.random.Generator, n: int, dim: int) -> np.ndarray:
    """Random q-points ``[n, dim]`` (used by tests/benchmarks)."""
    return rng.normal(size=(n, dim))
