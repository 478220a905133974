"""The documentation follows the code: the generated scene-key table and CLI reference list
every field and every option with its default, every test the conventions page names
exists, every results page names its sources and command and captions its figures, and
(when Sphinx is installed, the ``docs`` extra) the site builds with zero warnings."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_script
from test_repository_paths import outside_references

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _load_generate():
    return load_script(DOCS / "generate.py", "vctg_docs_generate")


@pytest.fixture(scope="module")
def gen():
    return _load_generate()


@pytest.fixture(scope="module")
def generated(gen, tmp_path_factory):
    out = tmp_path_factory.mktemp("generated")
    gen.generate(out)
    return out


def _table_rows(md: str) -> dict:
    """``{first cell: [cells]}`` of every Markdown table row (code ticks and escapes removed)."""
    rows = {}
    for line in md.splitlines():
        if not line.startswith("| ") or set(line) <= set("|- "):
            continue
        cells = [
            c.strip().strip("`").strip().replace(r"\|", "|")
            for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]
        ]
        rows[cells[0]] = cells
    return rows


def test_scene_reference_is_the_schema_table(generated):
    """The docs' key reference is the schema's own table: every key, in order, with its
    default as the schema states it."""
    from vctg_sim.scene.schema import KEYS, scene_reference_markdown

    text = (generated / "scene_keys.md").read_text()
    assert scene_reference_markdown() in text
    for key in KEYS:
        assert f"`{key.path}`" in text or f"`{key.name}`" in text, key.path


def test_scenes_page_includes_the_generated_reference():
    assert "{include} _generated/scene_keys.md" in (DOCS / "scenes.md").read_text()
    assert "{include} _generated/cli.md" in (DOCS / "cli.md").read_text()


def test_cli_reference_lists_every_subcommand_option_and_default(generated):
    import argparse

    from vctg_sim.cli import build_parser

    text = (generated / "cli.md").read_text()
    parser = build_parser()
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert subs and subs[0].choices
    sections = re.split(r"^## ", text, flags=re.M)
    for name, sub in subs[0].choices.items():
        body = [s for s in sections if s.startswith(f"`vctg {name}`")]
        assert len(body) == 1, f"no section for `vctg {name}`"
        rows = _table_rows(body[0])
        for a in sub._actions:
            key = (
                next(
                    (
                        r
                        for r in rows
                        if any(
                            o in r.split(", ") or r.startswith(o + " ") for o in a.option_strings
                        )
                    ),
                    None,
                )
                if a.option_strings
                else next((r for r in rows if r == (a.metavar or a.dest)), None)
            )
            assert key is not None, f"vctg {name}: argument {a.option_strings or a.dest} missing"
            shown = rows[key][1]
            if a.option_strings and a.required:
                assert shown == "required", (name, key, shown)
            elif a.default not in (None, argparse.SUPPRESS) and a.nargs != 0:
                assert shown == str(a.default), (name, key, shown, a.default)
            if a.choices:
                assert all(str(c) in key or str(c) in rows[key][2] for c in a.choices), (name, key)
    top = _table_rows(sections[0])
    for a in parser._actions:
        for o in a.option_strings:
            assert any(o in r.split(", ") or r.startswith(o + " ") for r in top), o


def test_every_test_the_conventions_page_names_exists():
    text = (DOCS / "conventions.md").read_text()
    named = set(re.findall(r"`(test_\w+\.py)::(test_\w+)`", text))
    assert len(named) >= 30
    for file, func in sorted(named):
        path = ROOT / "tests" / file
        assert path.exists(), f"conventions.md names {file}, which does not exist"
        tree = ast.parse(path.read_text())
        funcs = {
            n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
        }
        assert func in funcs, f"conventions.md names {file}::{func}, which does not exist"


def test_results_pages_name_sources_command_and_caption_figures(gen, generated):
    for page in gen.RESULT_PAGES:
        for src in page.sources:
            assert list(ROOT.glob(src)), f"results page {page.slug}: source {src} missing"
        text = (generated / "results" / f"{page.slug}.md").read_text()
        assert f"Regenerate the numbers with `{page.command}`" in text
        for fig in page.figures:
            assert (generated / "results" / "figures" / fig.png).read_bytes() == (
                ROOT / "benchmarks" / "results" / fig.png
            ).read_bytes()
            block = text.split(f":::{{figure}} figures/{fig.png}", 1)[1].split(":::", 1)[0]
            assert fig.caption in block and "Data: `" in block and "regenerated by `" in block
    index = (DOCS / "results" / "index.md").read_text()
    assert {f"/_generated/results/{p.slug}" for p in gen.RESULT_PAGES} <= set(index.split())


def test_generated_numbers_are_the_result_files(gen, generated):
    """A number in a result file reaches its page unchanged (spot check: the demo-free
    performance table and the errata summary)."""
    import json

    jam = json.loads((ROOT / "benchmarks" / "results" / "bench_jam.json").read_text())
    perf = (generated / "results" / "performance.md").read_text()
    row = next(s for s in jam["rows"] if "vctg" in s)
    assert f"{row['vctg']['run_cpu_s']:.3g}" in perf
    forms = (ROOT / "derivations" / "paper_forms.md").read_text()
    summary = re.search(r"\d+ comparisons, \d+ agree, \d+ disagree\.", forms).group(0)
    assert summary in (generated / "results" / "errata.md").read_text()


def test_pages_point_only_inside_the_repository(generated):
    """The generated pages as well: the tracked ones are checked with every tracked file
    by test_repository_paths.py, which holds the patterns."""
    pages = list(DOCS.glob("**/*.md")) + list(generated.glob("**/*.md"))
    pages = [p for p in pages if "_build" not in p.parts]
    assert pages
    for p in pages:
        found = outside_references(p.read_text())
        assert not found, f"{p} points outside the repository: {found[:5]!r}"


# ----------------------------------------------------------------------------- API pages
def test_every_face_lists_its_all_and_points_at_the_defining_module(gen):
    """The generated public-name list of each package face is its ``__all__``, in order, and
    each target is the object the face exports (so the link lands on its definition)."""
    import importlib

    for face in gen.API_FACES:
        package = importlib.import_module(face)
        rows = gen.face_names(face)
        assert [r[0] for r in rows] == list(package.__all__), face
        for name, role, target, _ in rows:
            module, attr = target.rsplit(".", 1)
            assert attr == name and module.startswith(face + ".")
            assert getattr(importlib.import_module(module), name) is getattr(package, name)
            assert role in ("class", "func", "data")
        page = (DOCS / "api" / f"{face}.md").read_text()
        assert f"{{include}} ../_generated/api_{face}.md" in page, face
        assert f".. automodule:: {face}\n   :no-members:" in page, face
        text = gen.face_page(face)
        for name, role, target, documented in rows:
            assert (f"{{{role}}}`~{target}`" in text) == documented, (face, name)


def _informal_fields():
    return load_script(DOCS / "informal_fields.py", "vctg_docs_fields").informal_fields


def _documented_callables():
    """Every function and class (and its methods) of vctg_sim and vctg_theory whose
    docstring has a numpy ``Parameters`` section, with its signature's parameter names."""
    import importlib
    import inspect
    import pkgutil

    import vctg_sim
    import vctg_theory

    seen = {}
    for root in (vctg_sim, vctg_theory):
        for info in pkgutil.walk_packages(root.__path__, root.__name__ + "."):
            module = importlib.import_module(info.name)
            for obj in vars(module).values():
                if getattr(obj, "__module__", None) != info.name:
                    continue
                members = [obj]
                if inspect.isclass(obj):
                    members += [m for m in vars(obj).values() if inspect.isfunction(m)]
                for m in members:
                    doc = inspect.getdoc(m) or ""
                    if re.search(r"^Parameters\n-{3,}$", doc, re.M) and callable(m):
                        target = m.__init__ if inspect.isclass(m) else m
                        names = set(inspect.signature(target).parameters) - {"self"}
                        seen[f"{info.name}.{m.__qualname__}"] = (doc, names)
    return seen


def test_parameter_sections_become_fields_naming_real_parameters():
    """The docs' rewrite of ``name : description`` sections (docs/informal_fields.py) turns
    every numpy Parameters section of the code base into ``:param name:`` fields, each
    naming a parameter of the signature, with no section header left for napoleon to
    read the descriptions as types."""
    informal_fields = _informal_fields()
    documented = _documented_callables()
    assert len(documented) >= 8
    for qualname, (doc, names) in documented.items():
        lines = doc.splitlines()
        informal_fields(None, "function", qualname, None, {}, lines)
        params = re.findall(r"^:param (\w+):", "\n".join(lines), re.M)
        assert params, qualname
        assert set(params) <= names, (qualname, set(params) - names)
        # one parameter per entry: no "x : ... . y : ..." with y hidden in x's description
        merged = re.search(r"^:param \w+: [^\n]*\.\s+(\w+) : ", "\n".join(lines), re.M)
        assert merged is None, (qualname, merged and merged[1])
        assert not re.search(r"^Parameters$", "\n".join(lines), re.M), qualname


def test_returns_section_and_closing_paragraph():
    """A Returns list becomes one :returns: field with a bullet per value, and the paragraph
    after a section stays a paragraph (not a field)."""
    informal_fields = _informal_fields()
    lines = [
        "Summary.",
        "",
        "Parameters",
        "----------",
        "dr : ``[m, dim]`` separations.",
        "a_ij, b : contact distances,",
        "    continued.",
        "",
        "Returns",
        "-------",
        "r : ``[m]`` distances.",
        "overlap : ``[m]`` overlaps.",
        "",
        "Returns a :class:`Packing`; see :func:`f`.",
    ]
    informal_fields(None, "function", "f", None, {}, lines)
    text = "\n".join(lines)
    assert ":param dr: ``[m, dim]`` separations." in text
    assert ":param a_ij: contact distances,\n    continued." in text
    assert ":param b: contact distances," in text
    assert ":returns:\n    * **r** -- ``[m]`` distances.\n    * **overlap** --" in text
    assert lines[-1] == "Returns a :class:`Packing`; see :func:`f`." and lines[-2] == ""


# ----------------------------------------------------------------------------- figures
def _fenced_blocks(text: str):
    """``(directive, argument, body)`` of every ``` / ::: fenced MyST directive."""
    pattern = re.compile(
        r"^(?P<fence>`{3,}|:{3,})\{(?P<name>[\w-]+)\}[ \t]*(?P<arg>[^\n]*)\n"
        r"(?P<body>.*?)^(?P=fence)[ \t]*$",
        re.M | re.S,
    )
    return [(m["name"], m["arg"].strip(), m["body"]) for m in pattern.finditer(text)]


def _cell_options(body: str) -> tuple[dict, str]:
    """A code cell's YAML options block (``---`` ... ``---``) and its code."""
    import yaml

    m = re.match(r"---\n(.*?)\n---\n(.*)", body, re.S)
    return (yaml.safe_load(m[1]) or {}, m[2]) if m else ({}, body)


_DRAWS = re.compile(r"\bplt\.|\.subplots\(|\.imshow\(|\.savefig\(")


def _doc_pages():
    return [
        p for p in DOCS.glob("**/*.md") if "_build" not in p.parts and "_generated" not in p.parts
    ]


def test_every_figure_in_the_pages_has_a_caption():
    """Figures are MyST ``figure`` directives with a caption, never bare images; in the
    tutorials, every code cell that draws has a ``mystnb.figure.caption`` (and every
    captioned cell draws), which names where its data came from and which code made it."""
    pytest.importorskip("yaml")
    n_figures = 0
    for page in _doc_pages():
        text = page.read_text()
        assert not re.search(r"!\[[^\]]*\]\(", text), f"{page}: a bare image has no caption"
        for name, arg, body in _fenced_blocks(text):
            assert name != "image", f"{page}: an image directive has no caption"
            if name == "figure":
                caption = "\n".join(ln for ln in body.splitlines() if not ln.startswith(":"))
                assert caption.strip(), f"{page}: figure {arg} has no caption"
                n_figures += 1
            if name == "code-cell":
                options, code = _cell_options(body)
                caption = (options.get("mystnb") or {}).get("figure", {}).get("caption", "")
                draws = bool(_DRAWS.search(code))
                assert draws == bool(caption.strip()), (
                    f"{page}: a code cell that draws needs mystnb.figure.caption (and a "
                    f"captioned cell must draw): {code[:80]!r}"
                )
                if draws:
                    assert "Made by the code cell" in caption, (page, caption)
                    n_figures += 1
    assert n_figures >= 6


def test_tutorials_are_executed_notebooks_in_the_toctree():
    """Each tutorial is a MyST-NB notebook with its own timeout, listed in the tutorials
    toctree, that states how long it runs in words (no measured time on the page)."""
    pytest.importorskip("yaml")
    import yaml

    index = (DOCS / "tutorials" / "index.md").read_text()
    toctree = next(body for name, _, body in _fenced_blocks(index) if name == "toctree")
    listed = {ln.strip() for ln in toctree.splitlines() if ln.strip() and ":" not in ln}
    pages = {p.stem for p in (DOCS / "tutorials").glob("*.md")} - {"index"}
    assert len(pages) >= 6 and listed == pages
    for stem in pages:
        text = (DOCS / "tutorials" / f"{stem}.md").read_text()
        front = yaml.safe_load(text.split("---", 2)[1])
        assert front["file_format"] == "mystnb" and front["kernelspec"]["name"] == "python3"
        assert 0 < front["mystnb"]["execution_timeout"] <= 120
        assert sum(1 for name, _, _ in _fenced_blocks(text) if name == "code-cell") >= 3
        assert re.search(r"It\s+runs\s+in\s+(a\s+few|about\s+\w+)\s+seconds", text), stem


@pytest.mark.slow
def test_sphinx_build_has_no_warnings(tmp_path):
    """The documented build command, from a fresh output folder (so every tutorial is
    executed): no warning, every tutorial's cells produced output, and every image on every
    page sits in a figure with a caption."""
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_nb")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-W",
            "--keep-going",
            "-E",
            "-b",
            "html",
            "-d",
            str(tmp_path / "doctrees"),
            str(DOCS),
            str(tmp_path / "html"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=480,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    warnings = [ln for ln in r.stderr.splitlines() if re.search(r"WARNING|ERROR|CRITICAL", ln)]
    assert not warnings, "\n".join(warnings[:40])
    html = tmp_path / "html"
    assert (html / "conventions.html").exists()
    for stem in {p.stem for p in (DOCS / "tutorials").glob("*.md")} - {"index"}:
        page = (html / "tutorials" / f"{stem}.html").read_text()
        assert page.count('class="cell_output') >= 2, stem
        assert "Traceback" not in page, stem
    n_images = 0
    for page in html.glob("**/*.html"):
        text = page.read_text()
        # the pages' figures (the theme's own icons live in _static); an attribute value
        # (a caption as alt text) may hold a ">"
        for m in re.finditer(r'<img\b(?:[^>"]|"[^"]*")*>', text):
            if not re.search(r'\bsrc="[^"]*_images/', m[0]):
                continue
            start = text.rfind("<figure", 0, m.start())
            end = text.find("</figure>", m.start())
            assert start != -1 and text.rfind("</figure>", 0, m.start()) < start, (
                f"{page}: an image outside a figure"
            )
            caption = re.search(r"<figcaption>(.*?)</figcaption>", text[start:end], re.S)
            assert caption and re.sub(r"<[^>]+>", "", caption[1]).strip(), (
                f"{page}: a figure without caption"
            )
            n_images += 1
    assert n_images >= 12
