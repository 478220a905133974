"""Sphinx configuration of the vctg documentation.

Build (from the repository root, after ``pip install -e ".[docs]"``)::

    python -m sphinx -E -W --keep-going -b html docs docs/_build/html

(``-E``: every page re-read, so every docstring warning shows.)

The pages under ``docs/_generated/`` (scene keys, CLI reference, results) are written by
``docs/generate.py`` at the start of every build, from the code and from the result files in
``benchmarks/results/`` and ``derivations/``: they are never edited by hand.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

from sphinx.util.inspect import TypeAliasForwardRef

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS))

import generate  # noqa: E402  (docs/generate.py)
from informal_fields import informal_fields  # noqa: E402  (docs/informal_fields.py)

project = "vctg"
author = "the vctg developers"
copyright = "the vctg developers"
try:
    from importlib.metadata import version as _version

    release = _version("vctg")
except Exception:  # noqa: BLE001 - not installed: the build still works from the tree
    release = "unknown"
version = release

extensions = [
    "myst_nb",  # MyST markdown pages (and notebooks, for the tutorials)
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
]

# no network at build time: no intersphinx, MathJax is the only remote asset (loaded by the
# reader's browser, not by the build)
nitpicky = True
nitpick_ignore = [
    # types of other packages named in signatures and numpy-style docstrings; without
    # intersphinx they cannot resolve (listed one by one: nothing of ours is ignored)
    ("py:class", "numpy.ndarray"),
    ("py:class", "sympy.Symbol"),
    ("py:class", "sympy.Matrix"),
    ("py:class", "sympy.core.symbol.Symbol"),
    ("py:class", "sympy.core.expr.Expr"),
    ("py:class", "sympy.matrices.dense.MutableDenseMatrix"),
    ("py:class", "lmfit.Model"),
    ("py:class", "argparse.ArgumentParser"),
    ("py:class", "concurrent.futures._base.Future"),
    ("py:class", "concurrent.futures._base.BrokenExecutor"),
    ("py:class", "types.SimpleNamespace"),
    ("py:class", "collections.abc.Callable"),
    ("py:class", "collections.abc.Sequence"),
    ("py:class", "lmfit.parameter.Parameters"),
    ("py:class", "np.ndarray"),  # the annotation as written, where autodoc cannot expand it
    ("py:class", "Path"),  # likewise (pathlib.Path in a constructor's signature)
    ("py:class", "Executor"),  # likewise (concurrent.futures.Executor)
    ("py:class", "pathlib.Path"),
    ("py:class", "concurrent.futures._base.Executor"),
    ("py:class", "scipy.sparse._csr.csr_matrix"),
    ("py:class", "scipy.sparse._matrix.spmatrix"),
    ("py:class", "numpy.typing.ArrayLike"),
    ("py:class", "numpy.random._generator.Generator"),
    ("py:class", "collections.abc.Collection"),
    ("py:class", "collections.abc.Iterable"),
    ("py:class", "collections.abc.Iterator"),
    ("py:class", "collections.abc.Mapping"),
    ("py:class", "collections.abc.Sequence"),
    ("py:class", "sympy.matrices.matrixbase.MatrixBase"),
    ("py:class", "lmfit.model.Model"),
    ("py:class", "lmfit.minimizer.MinimizerResult"),
]
# TEMPORARY, one entry per broken reference in files being rewritten on other branches
# (remove each entry with the fix in its file; nothing else relies on these):
nitpick_ignore += [
    # vctg_sim/scene/run.py:23 -- split_timings is not in run.py's __all__ (undocumented)
    ("py:func", "split_timings"),
    # vctg_sim/scene/run.py:24 -- unqualified; vctg_theory.fit.SelectionResult.summary
    ("py:meth", "SelectionResult.summary"),
    # vctg_sim/scene/run.py:81 -- moved: vctg_theory.fit.select_class
    ("py:func", "vctg_theory.selection.select_class"),
    # vctg_sim/scene/mechanics.py:8 -- PREFIX has no #: comment (undocumented)
    ("py:data", "PREFIX"),
    # vctg_sim/scene/mechanics.py:69 -- unqualified; vctg_sim.mechanics.MechanicalEnsemble
    ("py:class", "MechanicalEnsemble"),
]
nitpick_ignore_regex = []

source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
# the generated fragments that pages {include} are not pages of their own
exclude_patterns = ["_build", "**/.ipynb_checkpoints", "_generated/*.md"]

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

# the tutorials (docs/tutorials/*.md, MyST-NB text notebooks) run at every build that has no
# cached result for their code (a fresh build, e.g. CI, runs them all); an error in a cell
# fails the build, and each notebook runs in a temporary folder (what it writes is not left
# in docs/).  The timeout is per cell; each tutorial also sets it in its front matter.
nb_execution_mode = "cache"
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_execution_in_temp = True
nb_execution_timeout = 60
nb_merge_streams = True

# The notebook kernels get an IPython profile of their own, made fresh for each build: no
# startup file or setting of the reader's profile changes what a tutorial prints; figures
# are the inline backend's outputs even when the environment selects another backend (an
# MPLBACKEND=Agg, as CI and the test suite set, would leave the pages without figures);
# and the kernel's start-up notice that it talks to the build over local TCP (ipykernel
# logs it as a warning on the build's stderr) is not shown.
_IPYTHONDIR = Path(tempfile.mkdtemp(prefix="vctg-docs-ipython-"))
(_IPYTHONDIR / "profile_default").mkdir()
(_IPYTHONDIR / "profile_default" / "ipython_kernel_config.py").write_text(
    'c.IPKernelApp.log_level = "ERROR"\nc.IPKernelApp.matplotlib = "inline"\n'
)
os.environ["IPYTHONDIR"] = str(_IPYTHONDIR)
atexit.register(shutil.rmtree, _IPYTHONDIR, ignore_errors=True)

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
# the array aliases of vctg_theory.array_types are shown by name (linked to their entry), not
# expanded into numpy's ndarray[tuple[Any, ...], dtype[float64]] and ArrayLike's long union
autodoc_type_aliases = {
    name: f"vctg_theory.array_types.{name}"
    for name in ("FloatArray", "ComplexArray", "IntArray", "BoolArray")
} | {"ArrayLike": "numpy.typing.ArrayLike"}
napoleon_numpy_docstring = True
napoleon_google_docstring = False
napoleon_use_rtype = False

html_theme = "alabaster"
html_title = "vctg"
html_static_path: list = []


def _generate(app) -> None:
    generate.main(["--out", str(DOCS / "_generated")])


# a package face's public name, e.g. ``vctg_sim.ensemble.make_ensemble``, is documented once,
# at the module that defines it: a reference to the face name (the import path users write)
# resolves to that definition; any other missing target still fails the build
_FACE_TARGETS = {
    f"{face}.{name}": target
    for face in generate.API_FACES
    for name, _, target, _ in generate.face_names(face)
}


def _face_reference(app, env, node, contnode):
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    module = node.get("py:module")
    # a face's own docstring names its public names unqualified
    for full in (target, f"{module}.{target}") if module else (target,):
        parts = full.split(".")
        for k in range(len(parts), 1, -1):
            canonical = _FACE_TARGETS.get(".".join(parts[:k]))
            if canonical is not None:
                new = ".".join([canonical, *parts[k:]])
                return env.get_domain("py").resolve_xref(
                    env, node["refdoc"], app.builder, node["reftype"], new, node, contnode
                )
    return None


# how autodoc shows an alias of autodoc_type_aliases depends on where it stands: alone it is
# the alias's dotted name; inside a union or a tuple (``FloatArray | None``) it is the repr of
# Sphinx's placeholder, ``TypeAliasForwardRef('vctg_theory.array_types.FloatArray')``, which
# is neither readable nor a reference target (also in a property's signature line, which no
# event reaches), so the placeholder's repr is made the short reference; where autodoc could
# not evaluate the hints (a class's constructor) it is the name as written.  All become the
# short reference ``FloatArray`` to the alias's entry.
TypeAliasForwardRef.__repr__ = lambda self: f"~{self.name}"
_ALIAS_NAME = re.compile(r"(?<![~\w.])({})(?![\w.])".format("|".join(autodoc_type_aliases)))
_ALIAS_TARGET = re.compile(
    r"(?<![~\w.])({})(?![\w.])".format(
        "|".join(re.escape(t) for t in autodoc_type_aliases.values())
    )
)


def _short(text: str) -> str:
    text = _ALIAS_NAME.sub(lambda m: autodoc_type_aliases[m.group(1)], text)
    return _ALIAS_TARGET.sub(r"~\1", text)


def _short_aliases(app, what, name, obj, options, signature, return_annotation):
    doc = getattr(app.env, "current_document", None)
    recorded = (
        doc.autodoc_annotations if doc is not None else app.env.temp_data.get("annotations", {})
    ).get(name)
    for key, text in (recorded or {}).items():
        recorded[key] = _short(text)
    return None


def setup(app):
    # after autodoc has recorded the type hints (priority 500)
    app.connect("autodoc-process-signature", _short_aliases, priority=600)
    app.connect("builder-inited", _generate)
    # before napoleon (priority 500): its numpy parser would read each description as a type
    app.connect("autodoc-process-docstring", informal_fields, priority=400)
    app.connect("missing-reference", _face_reference)
