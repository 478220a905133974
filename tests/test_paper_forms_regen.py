"""derivations/paper_forms.md is generated, not written: regenerating it from the symbolic
layer (derivations/derive_paper_forms.py, into a temporary path) reproduces the committed
file exactly, so the record of agreements and disagreements with the paper cannot drift
from the code.  Slow: every comparison runs (sympy simplification of the 3D forms, flux
quadratures), about 1-2 minutes.
"""

from __future__ import annotations

import difflib
from pathlib import Path

import pytest
from conftest import load_script

DERIVATIONS = Path(__file__).resolve().parents[1] / "derivations"


def load_generator():
    return load_script(DERIVATIONS / "derive_paper_forms.py", "_derive_paper_forms")


@pytest.mark.slow
def test_paper_forms_regenerates_identically(tmp_path):
    gen = load_generator()
    out = tmp_path / "paper_forms.md"
    gen.generate(out)
    committed = (DERIVATIONS / "paper_forms.md").read_text()
    fresh = out.read_text()
    if fresh != committed:
        diff = "".join(
            difflib.unified_diff(
                committed.splitlines(keepends=True),
                fresh.splitlines(keepends=True),
                "derivations/paper_forms.md",
                "regenerated",
            )
        )
        pytest.fail(
            "derivations/paper_forms.md is out of date; regenerate with "
            f"`python derivations/derive_paper_forms.py`:\n{diff}",
            pytrace=False,
        )
