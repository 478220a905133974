"""The README keeps its promises: the two commands are the ones CI runs, its Python example
runs and recovers the class it was drawn from, and it stays short."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, re.S)


def test_readme_is_short_and_has_no_run_diary():
    assert len(README.splitlines()) <= 150
    # no commit hashes of particular runs, no timings of particular runs
    assert not re.search(r"\b[0-9a-f]{7,40}\b", README)
    assert not re.search(r"\d+(\.\d+)? ?(s|min) (wall|of tests|on)", README)


def test_the_two_commands_are_the_ones_ci_runs():
    install, tests = _blocks("bash")[0].strip().splitlines()
    ci = (ROOT / ".ci" / "run").read_text()
    assert install in ci and tests in ci


@pytest.mark.slow
def test_python_example_selects_the_class_it_was_drawn_from():
    scope: dict = {"print": lambda *a, **k: None}
    exec(_blocks("python")[0], scope)
    assert scope["sel"].chosen == "cubic"


def test_scene_example_parses():
    import tomllib

    from vctg_sim.scene import parse_scene

    s = parse_scene(tomllib.loads(_blocks("toml")[0]), source="README.md")
    assert (s.dim, s.n, s.packings) == (2, 1024, 16)
