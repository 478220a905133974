"""report.md defines what it prints and states the selection rule so that its table cannot
read as contradictory."""

from __future__ import annotations

import numpy as np

from vctg_sim.scene.report import adequacy_notes, definitions, write_report
from vctg_sim.scene.run import parse_scene


def _param(v, e=None):
    return {
        "value": v,
        "stderr": e,
        "vary": True,
        "stderr_method": "model",
        "ci68": None,
        "ci68_method": None,
        "at_bound": False,
    }


def _fit(name, k):
    return {
        "params": {f"p{i}": _param(1.0 + i, 0.1) for i in range(k)},
        "derived": {},
        "notes": [],
        "warnings": [],
        "bootstrap": None,
    }


def _fitres():
    table = [
        {
            "class": c,
            "nfree": k,
            "deviance": d,
            "deviance_corrected": d - 1,
            "delta_aic": 0.0,
            "delta_bic": 0.0,
            "min_p_vs_larger": p,
            "adequate": a,
        }
        for c, k, d, p, a in (
            ("isotropic", 2, 110.0, 0.02, True),
            ("square", 3, 108.0, 0.004, False),
            ("rectangular", 4, 100.0, None, True),
        )
    ]
    lrt = [
        {"small": "isotropic", "large": "square", "delta_deviance": 2.0, "df": 1, "p_value": 0.16},
        {
            "small": "isotropic",
            "large": "rectangular",
            "delta_deviance": 10.0,
            "df": 2,
            "p_value": 0.02,
        },
        {
            "small": "square",
            "large": "rectangular",
            "delta_deviance": 8.0,
            "df": 1,
            "p_value": 0.004,
        },
    ]
    return {
        "backend": "test",
        "candidates": ["isotropic", "square", "rectangular"],
        "alpha": 0.01,
        "table": table,
        "lrt": lrt,
        "rule": "smallest adequate class",
        "selected": "isotropic",
        "chosen_by": {"aic": "rectangular", "bic": "isotropic"},
        "fits": {c: _fit(c, k) for c, k in (("isotropic", 2), ("square", 3), ("rectangular", 4))},
    }


def test_definitions_state_K_nu_conventions_and_units():
    two = "\n".join(definitions(2))
    assert "K_2D = μ(λ+μ)/(λ+2μ)" in two and "ν = λ / (2(λ+μ))" in two
    assert "not* the 2D Poisson ratio" in two and "ε²" in two and "grow with N" in two
    assert "K_3D = (4μ/9)(3λ+2μ)/(λ+2μ)" in "\n".join(definitions(3))


def test_nested_adequate_inside_inadequate_is_explained():
    notes = adequacy_notes(_fitres())
    assert len(notes) == 2 and "isotropic is adequate although square" in notes[0]
    assert "rectangular (p = 0.004)" in notes[0]
    ok = _fitres()
    ok["table"][1]["adequate"] = True
    assert adequacy_notes(ok) == []


def test_report_has_rule_selected_column_definitions_and_shortfall(tmp_path):
    scene = parse_scene({"dim": 2, "n": 128, "phi": 0.88, "packings": 4}, source="r.toml")
    stat = {"mean": 1.0, "sem": 0.1}
    summary = {
        "n_packings": 3,
        "shortfall": "only 3 of the scene's 4 packings are jammed",
        "ensemble": {
            k: stat
            for k in ("phi", "z_minus_ziso", "pressure", "rattler_fraction", "mean_contact_force")
        },
        "ensemble_warnings": [],
        "measurement_warnings": [],
        "figures": [],
    }
    write_report(
        tmp_path / "report.md",
        scene,
        summary,
        _fitres(),
        {"x": np.zeros(1)},
        {"dir": "ensemble", "not_converged": 1},
    )
    text = (tmp_path / "report.md").read_text()
    assert "## Quantities and conventions" in text and "How to read the table" in text
    assert "min p ≥ threshold" in text and "α = 0.01 per test" in text and "| selected |" in text
    fitres = dict(_fitres(), multiplicity="bonferroni")
    write_report(
        tmp_path / "report_b.md",
        scene,
        summary,
        fitres,
        {"x": np.zeros(1)},
        {"dir": "ensemble", "not_converged": 1},
    )
    assert (
        "Bonferroni, so a true class is left with probability ≤ α"
        in (tmp_path / "report_b.md").read_text()
    )
    assert "| isotropic | 2 | 110.00 | 109.00 |" in text and "**yes** |" in text
    assert "Incomplete ensemble:** only 3 of the scene's 4" in text
    assert "isotropic is adequate although square" in text
