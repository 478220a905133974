"""Generated kernel source under diff: a handful of kernels regenerated from the symbolic
layer (bypassing the cache) must equal the committed files in ``tests/golden/`` byte for
byte, except for the sympy version named in the header's first line.  A change to the
symbolic layer or the generator that alters a kernel therefore shows up as a reviewable
diff; accept it with ``python -m pytest tests/test_golden_kernels.py --update-golden``.

The committed files are also checked to be correct code: compiled, each equals the
symbolic expression it was generated from at random wave vectors.
"""
from __future__ import annotations

import difflib
import re
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import vctg_theory as vt
from vctg_theory.codegen import compile_source
from vctg_theory.kernels import Kernel, symbolic_correlator, symbolic_green
from vctg_theory.potentials import q_symbols

from conftest import random_values

GOLDEN_DIR = Path(__file__).with_name("golden")
# first-line header "... with sympy 1.14.0." -> version-free; nothing else is normalised
SYMPY_VERSION = re.compile(r"with sympy \S+\.$")

CASES = [
    ("correlator", 2, "isotropic"),
    ("correlator", 2, "general"),
    ("correlator", 3, "isotropic"),
    ("green", 2, "isotropic"),
    # symbolic cubic routes: ~18 s (C) and ~10 s (G) of sympy on an idle core
    pytest.param("correlator", 3, "cubic", marks=pytest.mark.slow),
    pytest.param("green", 3, "cubic", marks=pytest.mark.slow),
]


def golden_path(what: str, dim: int, name: str) -> Path:
    return GOLDEN_DIR / f"{what}_{dim}d_{name}.py"


def normalised(source: str) -> list[str]:
    lines = source.splitlines(keepends=True)
    if lines:
        lines[0] = SYMPY_VERSION.sub("with sympy <version>.", lines[0].rstrip("\n")) + "\n"
    return lines


@pytest.mark.parametrize("what,dim,name", CASES)
def test_generated_kernel_matches_golden(what, dim, name, request):
    path = golden_path(what, dim, name)
    source = Kernel(vt.moduli(name, dim), what).regenerate()
    old = path.read_text() if path.exists() else ""
    if normalised(source) == normalised(old):
        return
    if request.config.getoption("update_golden"):
        GOLDEN_DIR.mkdir(exist_ok=True)
        path.write_text(source)
        pytest.skip(f"rewrote {path.name}")
    diff = "".join(difflib.unified_diff(normalised(old), normalised(source),
                                        f"golden/{path.name}", "regenerated"))
    pytest.fail(f"generated {what} kernel of {dim}D {name} differs from {path}"
                f"{'' if old else ' (missing)'}:\n{diff}\n"
                "accept with: python -m pytest tests/test_golden_kernels.py --update-golden",
                pytrace=False)


@pytest.mark.parametrize("what,dim,name", CASES)
def test_golden_kernel_equals_symbolic(what, dim, name, rng):
    """The committed source, compiled, equals the symbolic closed form (lambdified) at random
    q: 1e-12 relative (max norm per q)."""
    path = golden_path(what, dim, name)
    if not path.exists():
        pytest.fail(f"{path} missing: run python -m pytest tests/test_golden_kernels.py --update-golden")
    m = vt.moduli(name, dim)
    fn = compile_source(path.read_text(), "kernel")
    v = random_values(m, rng)
    q = rng.normal(size=(8, dim))
    got = fn(q, *[v[p] for p in m.params])
    expr = symbolic_correlator(m, "closed") if what == "correlator" else symbolic_green(m, "closed") / sp.I
    ref_fn = sp.lambdify(tuple(q_symbols(dim)) + tuple(m.symbols), expr, "numpy")
    for qq, g in zip(q, got):
        ref = np.array(ref_fn(*qq, *[v[p] for p in m.params]), dtype=complex)
        assert np.abs(ref.imag).max() <= 1e-14 * np.abs(ref).max()
        assert np.abs(g - ref.real).max() <= 1e-12 * np.abs(ref).max()
