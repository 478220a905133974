"""The documentation follows the code: the generated scene-key table and CLI reference list
every field and every option with its default, every test the conventions page names
exists, every results page names its sources and command and captions its figures, and
(when Sphinx is installed, the ``docs`` extra) the site builds with zero warnings."""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _load_generate():
    spec = importlib.util.spec_from_file_location("vctg_docs_generate", DOCS / "generate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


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


def test_scene_reference_lists_every_field_with_its_default(generated):
    from vctg_sim.scene import Scene

    rows = _table_rows((generated / "scene_keys.md").read_text())
    for f in dataclasses.fields(Scene):
        assert f.name in rows, f"Scene field {f.name!r} missing from the scene reference"
        if f.default is not dataclasses.MISSING:
            want = repr(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            want = repr(f.default_factory())
        else:
            want = "required"
        assert rows[f.name][2] == want, (f.name, rows[f.name], want)
    assert len(rows) - 1 == len(dataclasses.fields(Scene))  # the header row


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
    pages = list(DOCS.glob("**/*.md")) + list(generated.glob("**/*.md"))
    pages = [p for p in pages if "_build" not in p.parts]
    assert pages
    for p in pages:
        text = p.read_text()
        for bad in (
            r"(?<![\w.])/(?:work|home|tmp|root)/",
            r"shared/paper",
            r"\bDESIGN\b",
            r"\.\./shared",
        ):
            m = re.search(bad, text)
            assert m is None, (
                f"{p} points outside the repository: "
                f"{text[max(0, m.start() - 40) : m.end() + 40]!r}"
            )


@pytest.mark.slow
def test_sphinx_build_has_no_warnings(tmp_path):
    """The documented build command, with a fresh environment (6-16 s: slow tier)."""
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_nb")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-W",
            "--keep-going",
            "-q",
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
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert "WARNING" not in r.stderr, r.stderr[-4000:]
    assert (tmp_path / "html" / "conventions.html").exists()
