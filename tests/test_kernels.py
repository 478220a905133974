"""Generated numpy kernels: generated == symbolic (mpmath) for every class, accuracy on
and near the coordinate planes/axes, the failure of a numerically inverted gauge-fixed
B(q), input validation, batching, rotation covariance, caching.

What the kernels do (vctg_theory/kernels.py): in 2D the Airy closed form
``det(W) A A^T / (A^T adj(W) A)`` (positive-definite denominator, monomial numerators);
in 3D the cancelled closed form for classes with <= 3 parameters, otherwise the
structured gauge-free projector ``W - W T^T adj(K) T W / det K`` with ``K = T W T^T``.
Neither inverts the gauge-fixed ``B(q) = A^T M A``, which is singular on the coordinate
planes (Morera/Maxwell A(q) lose rank) and ill-conditioned near them.
"""

import functools
import time

import mpmath
import numpy as np
import pytest
import sympy as sp
from conftest import ALL_CLASSES, random_values

import vctg_theory as vt
from vctg_theory.kernels import Kernel, symbolic_correlator, symbolic_green
from vctg_theory.potentials import potential_map, q_symbols
from vctg_theory.voigt import R_weights, divergence_matrix

SYM_CLASSES = [(d, n) for d, n in ALL_CLASSES if n != "general_nonsymmetric"]
# the mpmath reference of a 3D class with 2..9 parameters costs 1-5 s to lambdify: the
# quick tier checks the 3D classes whose reference is formed as mpmath matrices
QUICK_3D = ("monoclinic", "general", "general_nonsymmetric")
GEN_CASES = [
    (d, n) if d == 2 or n in QUICK_3D else pytest.param(d, n, marks=pytest.mark.slow)
    for d, n in ALL_CLASSES
]


@functools.cache
def _mp_fn(m, what, form):
    expr = symbolic_correlator(m, form) if what == "correlator" else symbolic_green(m, form)
    return sp.lambdify(tuple(q_symbols(m.dim)) + tuple(m.symbols), expr, "mpmath")


def _mp_eval(fn, q, args, dps):
    with mpmath.workdps(dps):
        out = fn(*[mpmath.mpf(float(x)) for x in q], *[mpmath.mpf(float(a)) for a in args])
        return np.array(out.tolist(), dtype=complex)


def _mp_W(m, values):
    """W = sym(R Lambda)^-1 in mpmath from the exact binary parameter values (no numpy)."""
    L = mpmath.matrix(
        sp.lambdify(m.symbols, m.matrix, "mpmath")(*[mpmath.mpf(values[p]) for p in m.params])
    )
    n = L.rows
    w = [1] * m.dim + [2] * (n - m.dim)
    RL = mpmath.diag(w) * L**-1
    return ((RL + RL.T) / 2) ** -1


def _mp_projector(m, values, q, what, dps):
    """The gauge-free projector (symbolic_correlator(m, 'projector') / symbolic_green(m,
    'projector')) evaluated as mpmath matrices: C = W - W T^T K^-1 T W, G = i W T^T K^-1."""
    with mpmath.workdps(dps):
        W = _mp_W(m, values)
        qq = [mpmath.mpf(float(x)) for x in q]
        T = mpmath.matrix(divergence_matrix(qq).tolist())
        Ki = (T * W * T.T) ** -1
        out = W - W * T.T * Ki * T * W if what == "correlator" else mpmath.mpc(0, 1) * W * T.T * Ki
        return np.array(out.tolist(), dtype=complex)


def _general_values(dim, W):
    w = R_weights(dim)
    n = len(w)
    return {f"L{a + 1}{b + 1}": W[a, b] * w[b] for a in range(n) for b in range(a, n)}


@pytest.mark.parametrize("what", ("correlator", "green"))
@pytest.mark.parametrize("dim,name", GEN_CASES)
def test_generated_equals_symbolic(dim, name, what, rng):
    """Kernel == lambdify(mpmath, 30 digits) of the unsimplified gauge-free projector,
    at random q (any direction), 1e-12 relative (max norm per q)."""
    m = vt.moduli(name, dim)
    v = random_values(m, rng)
    K = Kernel(m, what)
    q = rng.normal(size=(6, dim))
    out = K(q, **v)
    if m.major_symmetric and len(m.params) <= 9:
        fn = _mp_fn(m, what, "projector")
        refs = [_mp_eval(fn, qq, [v[p] for p in m.params], 30) for qq in q]
    else:
        # 13/21/36 parameters: lambdify of the unsimplified projector takes 10 s to
        # ~1 min in mpmath; evaluate the same expression as mpmath matrices instead.  For the
        # non-symmetric class W = sym(R Lambda)^-1 is formed in mpmath here.
        refs = [_mp_projector(m, v, qq, what, 30) for qq in q]
    for o, ref in zip(out, refs):
        assert np.abs(o - ref).max() <= 1e-12 * np.abs(ref).max()


def _near_plane_points(dim):
    pts = []
    if dim == 2:
        for e in (0.0, 1e-8, 1e-10, 1e-12):
            pts += [(1.0, e), (e, 1.0), (-0.7, e), (e, -2.0)]
        return np.array(pts)
    for e in (0.0, 1e-8, 1e-10, 1e-12):
        pts += [
            (0.6, 0.8, e),
            (0.6, e, -0.8),
            (e, 0.5, 0.9),  # planes
            (1.0, e, e),
            (e, 1.0, 0.0),
            (e, e, -1.0),
            (1.0, e, 0.0),  # axes
            (0.6, 0.8, e * 0.37),
            (2.0, -e, 3.0 * e),
        ]
    return np.array(pts)


ACCURACY_CASES = [
    (2, "isotropic"),
    (2, "general"),
    (3, "isotropic"),
    pytest.param(3, "cubic", marks=pytest.mark.slow),
    (3, "general"),
]


@pytest.mark.parametrize("what", ("correlator", "green"))
@pytest.mark.parametrize("dim,name", ACCURACY_CASES)
def test_accuracy_on_and_near_coordinate_planes(dim, name, what, rng):
    """Relative error (max norm of the difference / max norm of the exact value, per q)
    <= 1e-12 against mpmath at 40 digits, on and within 1e-8 ... 1e-12 of the coordinate
    planes and axes, where the Morera and Maxwell gauges degenerate."""
    m = vt.moduli(name, dim)
    v = random_values(m, rng)
    pts = _near_plane_points(dim)
    out = Kernel(m, what)(pts, **v)
    for qq, o in zip(pts, out):
        ref = _mp_projector(m, v, qq, what, 40)
        assert np.abs(o - ref).max() <= 1e-12 * np.abs(ref).max(), qq


@pytest.mark.parametrize("dim", (2, pytest.param(3, marks=pytest.mark.slow)))
def test_closed_isotropic_form_is_accurate_entry_by_entry(dim, rng):
    """The 2D Airy closed form and the 3D isotropic closed form are accurate entry by entry
    (relative to each entry, exact zeros reproduced exactly) near planes and axes."""
    m = vt.moduli("isotropic", dim)
    v = dict(lam=1.7, mu=0.45)
    fn = _mp_fn(m, "correlator", "closed")
    pts = _near_plane_points(dim)
    out = vt.correlator(m)(pts, **v)
    for qq, o in zip(pts, out):
        ref = _mp_eval(fn, qq, [v["lam"], v["mu"]], 40).real
        zero = ref == 0
        assert np.all(o[zero] == 0)
        assert np.all(np.abs(o - ref)[~zero] <= 1e-12 * np.abs(ref[~zero])), qq


@pytest.mark.slow
def test_numerically_inverted_morera_B_fails_near_planes():
    """The gauge-fixed route with a numerical inverse, C = A (A^T M A)^-1 A^T, is singular on
    a coordinate plane / axis and loses all accuracy within 1e-8 .. 1e-12 of a plane, while
    the kernel (gauge-free form) stays at ~1e-16."""
    m = vt.moduli("isotropic", 3)
    v = dict(lam=1.3, mu=0.7)
    M = np.linalg.inv(m.effective_compliance(**v))
    fn = _mp_fn(m, "correlator", "closed")
    K = vt.correlator(m)
    A_sym = potential_map(3, "morera")
    qs = q_symbols(3)
    failures = 0
    for q in [
        (0.6, 0.8, 0.0),
        (0.6, 0.8, 1e-8),
        (0.6, 0.8, 1e-10),
        (0.6, 0.8, 1e-12),
        (1.0, 0.0, 0.0),
    ]:
        q = np.array(q)
        ref = _mp_eval(fn, q, [1.3, 0.7], 40).real
        A = np.array(A_sym.subs(dict(zip(qs, q))), dtype=complex)
        B = A.T @ M @ A
        try:
            with np.errstate(all="ignore"):
                Cb = (A @ np.linalg.inv(B) @ A.T).real
            err = np.abs(Cb - ref).max() / np.abs(ref).max()
            bad = not np.isfinite(err) or err > 1e-3
        except np.linalg.LinAlgError:  # exactly singular
            bad = True
        failures += bad
        ek = np.abs(K(q, **v) - ref).max() / np.abs(ref).max()
        assert ek <= 1e-14
    assert failures == 5
    # the same route is fine at generic q (so the failure is the degeneration, not a bug)
    q = np.array([0.3, -0.5, 0.8])
    A = np.array(A_sym.subs(dict(zip(qs, q))), dtype=complex)
    Cb = (A @ np.linalg.inv(A.T @ M @ A) @ A.T).real
    assert np.allclose(Cb, K(q, **v), rtol=1e-12, atol=1e-14)


def test_pinch_point_nan_and_shapes():
    m = vt.moduli("isotropic", 3)
    C = vt.correlator(m)
    q = np.zeros((2, 3, 3))
    q[0, 1] = (1.0, 2.0, 3.0)
    q[1, 2] = (0.0, 0.0, 1.0)
    out = C(q, lam=1.0, mu=1.0)
    assert out.shape == (2, 3, 6, 6)
    finite = np.array([[False, True, False], [False, False, True]])
    assert np.all(np.isnan(out[~finite])) and np.all(np.isfinite(out[finite]))
    assert np.allclose(out[0, 1], C(np.array([1.0, 2.0, 3.0]), lam=1.0, mu=1.0))
    assert C(np.array([1.0, 2.0, 3.0]), lam=1.0, mu=1.0).shape == (6, 6)


def test_bad_inputs():
    m = vt.moduli("isotropic", 2)
    C = vt.correlator(m)
    with pytest.raises(ValueError, match="shape"):
        C(np.ones((5, 3)), lam=1.0, mu=1.0)
    with pytest.raises(ValueError, match="shape"):
        C(np.float64(1.0), lam=1.0, mu=1.0)
    with pytest.raises(ValueError, match="missing"):
        C(np.ones((5, 2)), lam=1.0)
    with pytest.raises(ValueError, match="unexpected"):
        C(np.ones((5, 2)), lam=1.0, mu=1.0, K=2.0)
    with pytest.raises(ValueError, match="positive definite"):
        C(np.ones((5, 2)), lam=1.0, mu=-0.2)
    with pytest.raises(ValueError, match="form"):
        vt.correlator(m, form="fast")
    with pytest.raises(ValueError, match="positive definite|singular"):
        vt.correlator(vt.moduli("general_nonsymmetric", 2))(
            np.ones((1, 2)),
            **{f"L{a}{b}": (1.0 if a == b else 0.0) * (-1) for a in (1, 2, 3) for b in (1, 2, 3)},
        )


BLOCK_CASES = [
    ("correlator", 3, "general", "projector"),
    ("green", 3, "general", "projector"),
    ("correlator", 2, "general", "projector"),
    ("green", 2, "isotropic", "projector"),
    ("correlator", 3, "isotropic", "closed"),
    ("green", 2, "general", "closed"),
]


@pytest.mark.parametrize("what,dim,name,form", BLOCK_CASES)
def test_blocked_equals_unblocked(what, dim, name, form, rng):
    """The generated kernel evaluates q in blocks of BLOCK points: with the default block
    (q count not a multiple of it, a pinch point on the last point of a block), with a small
    odd block and with one block holding every point the results agree to 1e-15 of the
    largest entry, and ``out=`` (a strided view) receives the same numbers."""
    from vctg_theory.codegen import BLOCK, compile_source

    m = vt.moduli(name, dim)
    K = Kernel(m, what, form)
    K._build()
    args = K._args(random_values(m, rng))[0]
    n = 2 * BLOCK + 37
    q = rng.normal(size=(n, dim))
    q[BLOCK - 1] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        outs = {}
        for block in (BLOCK, 37, n):
            fn = compile_source(K.source, "kernel")
            fn.__globals__["BLOCK"] = block
            outs[block] = fn(q, *args)
        one = outs[n]
        buf = np.zeros((n,) + one.shape[1:], dtype=complex)
        strided = K._fn(q, *args, out=buf.imag)
    finite = np.ones(n, bool)
    finite[BLOCK - 1] = False
    assert np.all(np.isfinite(one[finite])) and not np.any(np.isfinite(one[~finite]))
    scale = np.abs(one[finite]).max()
    for block, out in outs.items():
        assert out.shape == one.shape
        assert np.abs(out[finite] - one[finite]).max() <= 1e-15 * scale, block
        assert not np.any(np.isfinite(out[~finite]))
    assert np.shares_memory(strided, buf) and np.array_equal(buf.imag[finite], outs[BLOCK][finite])
    assert not np.any(buf.real)


def test_generated_kernel_checks_its_input():
    """The generated function itself names a bad ``q`` or ``out``; the pinch point q = 0 is
    NaN through the public API, alone and inside a batch."""
    m = vt.moduli("general", 3)
    v = {p: (2.5 if p[1] == p[2] else 0.1) for p in m.params}
    K = vt.correlator(m)
    K(np.ones((1, 3)), **v)
    args = K._args(v)[0]
    for bad in (np.ones((4, 2)), np.ones(4), np.float64(1.0)):
        with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 3\)"):
            K._fn(bad, *args)
    for bad_out in (
        np.empty((4, 6, 5)),
        np.empty((5, 6, 6)),
        np.empty((4, 6, 6), dtype=np.float32),
    ):
        with pytest.raises(ValueError, match="out must be float64 of shape"):
            K._fn(np.ones((4, 3)), *args, out=bad_out)
    with pytest.raises(ValueError, match="shape"):
        K(np.ones((4, 2)), **v)
    assert np.all(np.isnan(K(np.zeros(3), **v)))
    assert np.all(np.isnan(vt.green(m)(np.zeros((2, 3)), **v)))


def test_forms_agree(rng):
    """closed and projector kernels of the same class agree."""
    for dim, name in ((2, "rectangular"), (3, "isotropic")):
        m = vt.moduli(name, dim)
        v = random_values(m, rng)
        q = rng.normal(size=(10, dim))
        a = vt.correlator(m, form="closed")(q, **v)
        b = vt.correlator(m, form="projector")(q, **v)
        assert np.allclose(a, b, rtol=1e-12, atol=1e-14 * np.abs(a).max())


def _voigt_rotation(Q):
    """K [n, n] with Sigma' = K Sigma for sigma' = Q sigma Q^T (tensor-component Voigt)."""
    from vctg_theory.voigt import voigt_pairs

    d = Q.shape[0]
    P = voigt_pairs(d)
    K = np.zeros((len(P), len(P)))
    for a, (i, j) in enumerate(P):
        for b, (k, l) in enumerate(P):
            K[a, b] = Q[i, k] * Q[j, l] + (Q[i, l] * Q[j, k] if k != l else 0.0)
    return K


@pytest.mark.slow
def test_rotated_class_covariance(rng):
    """C'(q) = K C(Q^T q) K^T for the class rotated by Q (2D rectangular, 3D tetragonal)."""
    for dim, name in ((2, "rectangular"), (3, "tetragonal")):
        m = vt.moduli(name, dim)
        if dim == 2:
            t = 0.37
            Q = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
            r = m.rotated(t)
        else:
            Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            r = m.rotated(Q)
        v = random_values(m, rng)
        q = rng.normal(size=(8, dim))
        Cr = vt.correlator(r)(q, **v)
        C0 = vt.correlator(m)(q @ Q, **v)  # rows: Q^T q
        K = _voigt_rotation(Q)
        assert np.allclose(Cr, K @ C0 @ K.T, rtol=1e-10, atol=1e-12 * np.abs(Cr).max())
        assert not np.allclose(Cr, vt.correlator(m)(q, **v), atol=1e-6)
    # rotated isotropic == isotropic
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    q = rng.normal(size=(5, 3))
    iso = vt.moduli("isotropic", 3)
    assert np.allclose(
        vt.correlator(iso.rotated(Q))(q, lam=1.1, mu=0.6),
        vt.correlator(iso)(q, lam=1.1, mu=0.6),
        rtol=1e-10,
        atol=1e-13,
    )


def test_cached_second_use_is_fast():
    m = vt.moduli("general", 3)
    vt.correlator(m)(np.ones((1, 3)), **{p: (2.5 if p[1] == p[2] else 0.1) for p in m.params})
    t = time.perf_counter()
    K = vt.correlator(m)
    K(np.ones((1, 3)), **{p: (2.5 if p[1] == p[2] else 0.1) for p in m.params})
    assert time.perf_counter() - t < 1.0
    assert K.source and "sympy" in K.source.splitlines()[0] + K.source.splitlines()[1]


def test_derive_cli(tmp_path, capsys):
    """`vctg derive` handler: closed forms as Markdown/LaTeX, kernel source written."""
    import argparse

    from vctg_theory.derive_cli import derive_main

    out = tmp_path / "kernel.py"
    args = argparse.Namespace(
        dim=2, cls="isotropic", what="pressure", format="markdown", write_kernel=str(out)
    )
    setattr(args, "class", "isotropic")
    assert derive_main(args) == 0
    text = capsys.readouterr().out
    assert "\\Delta P" in text and "\\mu" in text
    src = out.read_text()
    assert src.startswith("# Generated by vctg_theory.codegen") and "def kernel" in src
    bad = argparse.Namespace(
        dim=3, class_="nonsense", what="green", format="markdown", write_kernel=None
    )
    assert derive_main(bad) == 2
    assert "unknown symmetry class" in capsys.readouterr().err


@pytest.mark.slow
def test_derive_cli_latex_3d(capsys):
    """`vctg derive` 3D isotropic correlator as LaTeX: the 21 independent entries."""
    import argparse

    from vctg_theory.derive_cli import derive_main

    args = argparse.Namespace(
        dim=3, class_="isotropic", what="correlator", format="latex", write_kernel=None
    )
    assert derive_main(args) == 0
    text = capsys.readouterr().out
    assert text.count("&=") == 21 and "C_{xxyz}" in text


def _source_copy(tmp_path, edit=None):
    """A copy of the derivation sources under ``tmp_path``; ``edit`` = (file, old, new)."""
    from vctg_theory import codegen

    tmp_path.mkdir()
    for name in codegen.DERIVATION_SOURCES:
        (tmp_path / name).write_text((codegen.SOURCE_ROOT / name).read_text())
    if edit is not None:
        name, old, new = edit
        text = (tmp_path / name).read_text()
        assert old in text
        (tmp_path / name).write_text(text.replace(old, new, 1))
    return tmp_path


def test_cache_key_hashes_derivation_sources(tmp_path, monkeypatch):
    """An edit to one symbolic module (a coefficient in moduli.py) changes the cache path of
    every kernel, and a kernel cached under the old sources is not served under the new."""
    from vctg_theory import codegen

    monkeypatch.setenv("VCTG_CACHE_DIR", str(tmp_path / "cache"))
    K = vt.correlator(vt.moduli("isotropic", 2))
    same = _source_copy(tmp_path / "a")
    edited = _source_copy(
        tmp_path / "b", ("moduli.py", "import itertools", "import itertools  # edited")
    )
    monkeypatch.setattr(codegen, "SOURCE_ROOT", same)
    path_same = codegen.cache_path(K.cache_key)
    assert path_same == codegen.cache_path(K.cache_key)  # deterministic
    # a copy of today's sources is today's sources: same key as the installed package
    monkeypatch.setattr(codegen, "SOURCE_ROOT", codegen.SOURCE_ROOT)
    assert codegen.cache_path(K.cache_key) == path_same
    monkeypatch.setattr(codegen, "SOURCE_ROOT", edited)
    assert codegen.cache_path(K.cache_key) != path_same
    monkeypatch.setattr(codegen, "SOURCE_ROOT", same)
    monkeypatch.setattr(codegen, "DERIVATION_SOURCES", codegen.DERIVATION_SOURCES[:-1])
    assert codegen.cache_path(K.cache_key) != path_same  # the list itself is hashed

    # stale entry: a kernel built under the old sources stays on disk but is not served
    monkeypatch.setattr(codegen, "DERIVATION_SOURCES", codegen.DERIVATION_SOURCES)
    stale = "import numpy as np\n\ndef kernel(q):\n    return np.full(np.shape(q)[:-1], 1.0)\n"
    fresh = "import numpy as np\n\ndef kernel(q):\n    return np.full(np.shape(q)[:-1], 2.0)\n"
    codegen.clear_memory_cache()
    fn, src = codegen.cached_kernel("probe", lambda: stale)
    assert src == stale and codegen.cache_path("probe").read_text() == stale
    codegen.clear_memory_cache()
    fn, src = codegen.cached_kernel("probe", lambda: pytest.fail("cache hit expected"))
    assert src == stale  # same sources: served from disk
    monkeypatch.setattr(codegen, "SOURCE_ROOT", edited)
    codegen.clear_memory_cache()
    fn, src = codegen.cached_kernel("probe", lambda: fresh)
    assert src == fresh and fn(np.zeros((3, 2))).tolist() == [2.0, 2.0, 2.0]
    codegen.clear_memory_cache()


def test_derivation_sources_cover_kernel_imports():
    """DERIVATION_SOURCES holds the package-internal import closure of every module that
    generates kernels through codegen (so a new symbolic module cannot be left unhashed);
    only the file writer is exempt: it cannot change a kernel's text."""
    import ast

    from vctg_theory import codegen

    root = codegen.SOURCE_ROOT

    def local_imports(name):
        tree = ast.parse((root / name).read_text())
        out = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
                out.add(node.module.split(".")[0] + ".py")
        return {n for n in out if (root / n).exists()}

    users = {p.name for p in root.glob("*.py") if "codegen.py" in local_imports(p.name)} | {
        "codegen.py"
    }
    assert "kernels.py" in users
    closure, todo = set(), list(users)
    while todo:
        n = todo.pop()
        if n not in closure:
            closure.add(n)
            todo += list(local_imports(n))
    assert closure - {"fileio.py"} <= set(codegen.DERIVATION_SOURCES), closure - set(
        codegen.DERIVATION_SOURCES
    )
    assert all((root / n).exists() for n in codegen.DERIVATION_SOURCES)
