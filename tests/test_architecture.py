"""The package structure the design promises, checked on the source: the prediction layer
never loads inference, no import cycles, no private names across modules, the fit layers
import only downwards, imports at module top except optional dependencies."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vctg_theory", "vctg_sim")
FIT_LAYERS = [
    "data",
    "spec",
    "terms",
    "engine",
    "uncertainty",
    "result",
    "fits",
    "selection",
    "synthetic",
    "consistency",
    "anisotropy",
]
#: modules whose import inside a function is the point (optional or heavy-and-optional)
LAZY_OK = {
    "matplotlib",
    "matplotlib.pyplot",
    "dask",
    "dask.distributed",
    "distributed",
    "jax",
    "jax_md",
    # the optional compiled FIRE path: imported (and its kernels compiled) on first use only
    "numba",
    "vctg_sim.packing.fire_kernels",
    # vctg_sim.launch holds the start-up signals, then loads the command line
    "vctg_sim.cli",
}
#: modules whose imports inside functions are the point: the command line imports the
#: numerical stack only in the handler of the command that needs it (``vctg --help`` and
#: ``vctg --version`` load none of it; tests/test_cli_scenes.py checks that)
LAZY_MODULES = {"vctg_sim.cli"}


def _modules():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), path


def _resolve(mod, node, is_pkg):
    """Absolute module names imported by ``node`` (Import / ImportFrom) in module ``mod``."""
    if isinstance(node, ast.Import):
        return [(a.name, None) for a in node.names]
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    if node.level:
        base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module
    return [(target, a.name) for a in node.names]


def _imports():
    """``{module: [(target, name, top_level, lineno)]}`` over both packages."""
    out = {}
    for mod, path in _modules():
        tree = ast.parse(path.read_text())
        is_pkg = path.name == "__init__.py"
        top = {id(n) for n in tree.body}
        rows = []
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for target, name in _resolve(mod, node, is_pkg):
                    rows.append((target, name, id(node) in top, node.lineno))
        out[mod] = rows
    return out


IMPORTS = _imports()
OWN = set(IMPORTS)


def _own_target(target, name):
    """The project module an import refers to (``from pkg import module`` -> pkg.module)."""
    if target and f"{target}.{name}" in OWN:
        return f"{target}.{name}"
    return target if target in OWN else None


def test_prediction_layer_imports_no_inference():
    code = (
        "import sys, vctg_theory, vctg_theory.kernels, vctg_theory.sampler, "
        "vctg_theory.pointforce, "
        "vctg_theory.stable, vctg_theory.greens, vctg_theory.correlators, vctg_theory.derive_cli\n"
        "bad = [m for m in ('lmfit', 'scipy.stats', 'vctg_theory.fit', 'vctg_sim') if m in "
        "sys.modules]\n"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    for mod, rows in IMPORTS.items():
        if mod.startswith("vctg_theory") and not mod.startswith("vctg_theory.fit"):
            for target, name, _, line in rows:
                assert not (target or "").startswith(
                    ("vctg_theory.fit", "lmfit", "scipy.stats", "vctg_sim")
                ), f"{mod}:{line} imports {target}"
                assert not (target == "scipy" and name == "stats"), (
                    f"{mod}:{line} imports scipy.stats"
                )


def test_no_import_cycles():
    graph = {m: set() for m in OWN}
    for mod, rows in IMPORTS.items():
        for target, name, _, _ in rows:
            t = _own_target(target, name)
            if (
                t and t != mod and not mod.startswith(t + ".")
            ):  # a package's own __init__ is not an edge back
                graph[mod].add(t)
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cyc = stack[stack.index(t) :] + [t]
                pytest.fail("import cycle: " + " -> ".join(cyc))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_private_names_across_modules():
    for mod, rows in IMPORTS.items():
        for target, name, _, line in rows:
            if (
                name
                and name.startswith("_")
                and not name.startswith("__")
                and _own_target(target, None)
            ):
                pytest.fail(f"{mod}:{line} imports the private name {name} from {target}")


def test_fit_layers_import_downwards():
    for mod, rows in IMPORTS.items():
        if not mod.startswith("vctg_theory.fit."):
            continue
        me = FIT_LAYERS.index(mod.rsplit(".", 1)[1])
        for target, name, _, line in rows:
            t = _own_target(target, name)
            if t and t.startswith("vctg_theory.fit."):
                other = FIT_LAYERS.index(t.rsplit(".", 1)[1])
                ok = other < me and not (
                    mod.endswith("synthetic") and other > FIT_LAYERS.index("spec")
                )
                assert ok, f"{mod}:{line} imports {t} (layers: {FIT_LAYERS})"


def test_imports_at_module_top():
    for mod, rows in IMPORTS.items():
        if mod in LAZY_MODULES:
            continue
        for target, _name, top, line in rows:
            if not top and target not in LAZY_OK:
                # a guarded top-level block (try/if) counts as top; a function body does not
                tree = (
                    ast.parse((ROOT / (mod.replace(".", "/") + ".py")).read_text())
                    if (ROOT / (mod.replace(".", "/") + ".py")).exists()
                    else ast.parse((ROOT / mod.replace(".", "/") / "__init__.py").read_text())
                )
                in_func = any(
                    isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
                    and n.lineno <= line <= n.end_lineno
                    for n in ast.walk(tree)
                )
                assert not in_func, f"{mod}:{line} imports {target} inside a function"
