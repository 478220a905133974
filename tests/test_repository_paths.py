"""No file of the repository depends on, or points at, anything outside it: no tracked text
file (code, docs, committed results) holds a path into this machine's folders, the shared
folder beside the repository, or the name of the external design file.  The benchmarks
record their paths through :func:`vctg_sim.benchmarking.repo_path` (relative to the
repository, else the name only); this test holds the committed files to it.

The patterns are defined here, and this file -- which must spell them out, with the
examples that check them -- is the one file exempt from them.  The docs test applies the
same patterns to the generated pages (:func:`outside_references`)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: what no file of the repository may hold, with why
OUTSIDE_REPOSITORY = {
    r"(?<![\w.])/(?:work|home|tmp|root)/": "an absolute path into this machine's folders",
    r"\.\./shared": "the shared folder beside the repository",
    r"shared/paper": "the paper's files in the shared folder",
    r"\bDESIGN\b": "the external design file (DESIGN.md)",
}
#: tracked files allowed to hold the patterns: this one, which defines and checks them
EXEMPT = frozenset({"tests/test_repository_paths.py"})
_OUTSIDE = re.compile("|".join(f"(?:{p})" for p in OUTSIDE_REPOSITORY))


def outside_references(text: str) -> list[str]:
    """Every place of ``text`` that points outside the repository, with 40 characters of
    context either side (empty if none)."""
    return [
        text[max(0, m.start() - 40) : m.end() + 40].replace("\n", " ")
        for m in _OUTSIDE.finditer(text)
    ]


def _git(*args) -> bytes | None:
    try:
        r = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True)
    except OSError:  # no git
        return None
    return r.stdout if r.returncode == 0 else None


def _tracked_files() -> list[str]:
    top = _git("rev-parse", "--show-toplevel")
    if top is None or Path(top.decode().strip()).resolve() != ROOT:
        # an sdist or an export (perhaps inside another repository): no list of its files
        pytest.skip(f"{ROOT} is not the top of a git work tree: no list of tracked files")
    out = _git("ls-files", "-z") or b""
    return [f for f in out.decode("utf-8", "surrogateescape").split("\0") if f]


def _text(path: Path) -> str | None:
    """The file's text, None for a binary file (a NUL byte: .png, .npz, ...)."""
    data = path.read_bytes()
    return None if b"\0" in data else data.decode("utf-8", errors="replace")


def test_the_patterns_flag_machine_paths_and_pass_repository_paths():
    flagged = [
        '"out": "/work/main/benchmarks/results"',
        "saved 3 of 8 packings in /tmp/vctg-run/chain001/ensemble",
        "/home/someone/vctg/fit.json",
        "cd /root/x",
        "see ../shared/reference/table.json",
        "the table in shared/paper/",
        "as DESIGN §5 says",
        "(DESIGN.md)",
    ]
    for text in flagged:
        assert outside_references(text), text
    passed = [
        '"work": "benchmarks/work/budget/2d-n512.toml"',
        "/benchmarks/work/",
        "vctg_sim/scenes/paper/paper_table.json",
        "docs/conventions.md, Normalisation",
        "the design of the estimator",
        "./tmp/x and x_/work/",
    ]
    for text in passed:
        assert outside_references(text) == [], text


def test_no_tracked_file_points_outside_the_repository():
    files = _tracked_files()
    assert "README.md" in files
    scanned, found = 0, []
    for rel in files:
        path = ROOT / rel
        if rel in EXEMPT or not path.is_file():  # a file deleted in the work tree: not here
            continue
        text = _text(path)
        if text is None:
            continue
        scanned += 1
        found += [f"{rel}: {ctx!r}" for ctx in outside_references(text)]
    assert scanned > 100, f"only {scanned} text files scanned"
    assert not found, (
        f"{len(found)} places point outside the repository (record paths with "
        "vctg_sim.benchmarking.repo_path):\n" + "\n".join(found[:20])
    )
