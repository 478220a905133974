"""Reports say what the results mean: one AIC/BIC definition (the selection table and each
fit's entry agree), a goodness of fit per class, unidentified quantities as null in
fit.json, optimiser messages translated, sections only for what was measured, and one
sentence on whether emergent and mechanical moduli agree."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

from vctg_sim.scene.mechanics import AGREE_SIGMA, agreement, agreement_sentence
from vctg_sim.scene.report import null_unidentified, plain_notes
from vctg_sim.scene.run import parse_scene, run_scene
from vctg_theory import moduli
from vctg_theory.fit import select_class, synthetic_correlation_data

BASE = {"dim": 2, "n": 64, "phi": 0.88, "packings": 3, "q_max": 20.0, "seed": 3}


@pytest.fixture(scope="module")
def corr_run(tmp_path_factory):
    """A tiny 2D scene measuring correlations only (2D correlations fix K, not nu)."""
    out = tmp_path_factory.mktemp("corr_scene")
    scene = parse_scene({**BASE, "measure": ["correlations"], "classes": ["isotropic", "square"]})
    run_scene(scene, out, progress=False, figures=False)
    return out, json.loads((out / "fit.json").read_text()), (out / "report.md").read_text()


def test_one_aic_bic_definition_table_and_fit_entry_agree(corr_run):
    _, fj, text = corr_run
    fit = fj["fit"]
    for row in fit["table"]:
        f = fit["fits"][row["class"]]
        assert row["aic"] == pytest.approx(f["aic"], rel=1e-12)
        assert row["bic"] == pytest.approx(f["bic"], rel=1e-12)
        # the definition, recomputed from the entry's own deviance and counts
        assert f["aic"] == pytest.approx(f["deviance_corrected"] + 2 * f["nfree"], rel=1e-12)
        assert f["bic"] == pytest.approx(
            f["deviance_corrected"] + f["nfree"] * math.log(f["ndata"]), rel=1e-12
        )
    assert "AIC = corrected deviance + 2k" in text


def test_goodness_of_fit_per_class_in_table_entry_and_report(corr_run):
    _, fj, text = corr_run
    for row in fj["fit"]["table"]:
        g = fj["fit"]["fits"][row["class"]]["goodness_of_fit"]
        dof = g["ndata"] - row["nfree"]
        assert g["dof"] == row["dof"] == dof > 0 and g["ndata"] == row["ndata"]
        assert g["deviance_per_dof"] == pytest.approx(row["deviance_corrected"] / dof)
        assert g["p_value"] == pytest.approx(stats.chi2.sf(row["deviance_corrected"], dof))
        assert row["gof_p_value"] == pytest.approx(g["p_value"])
        assert "chi2 with ndata - nfree dof" in g["null"] and "valid for many packings" in g["null"]
    assert "| n data | dev/dof | GoF p |" in text and "P(χ² ≥ corrected deviance)" in text


def test_goodness_of_fit_is_calibrated_on_data_drawn_from_the_model():
    """Correlations sampled from the isotropic theory, fitted by the isotropic class: the
    corrected deviance per dof is 1 within its spread sqrt(2/dof), and the GoF p-values
    over 8 seeds are not piled up near 0 (they are uniform under the model)."""
    ps = []
    for s in range(8):
        d = synthetic_correlation_data(
            moduli("isotropic", 2), {"lam": 1.0, "mu": 1.0}, 16, 12, q_max=2 * np.pi * 6, seed=s
        )
        f = select_class(d, classes=["isotropic"]).fits["isotropic"]
        assert abs(f.deviance_corrected / f.dof - 1) < 4 * math.sqrt(2 / f.dof)
        ps.append(f.gof_p_value)
    assert min(ps) > 1e-3 and stats.kstest(ps, "uniform").pvalue > 1e-3


def test_unidentified_parameters_are_null_in_fit_json(corr_run):
    _, fj, text = corr_run
    iso = fj["fit"]["fits"]["isotropic"]
    nu = iso["params"]["nu"]
    assert nu["identified"] is False and nu["value"] is None and nu["stderr"] is None
    assert isinstance(nu["held_at"], float)  # what the fit evaluated the model at
    assert iso["params"]["K"]["value"] is not None  # identified: kept
    for k, d in iso["derived"].items():
        if d.get("identified") is False:
            assert d["value"] is None, k
    assert iso["class_values"] == {"lam": None, "mu": None} and iso["lambda_inv_voigt"] is None
    # the report prints no placeholder as a result either
    assert "| nu | — (not identified by these data; held at 0.25" in text
    assert "| lam (derived) | — (not identified) |" in text


def test_null_unidentified_blanks_the_emergent_moduli_beside_the_mechanical_ones():
    res = {
        "mechanics": {
            "emergent": {
                "nu": {"value": 0.25, "stderr": 0.1, "ci68": [0.1, 0.4], "identified": False},
                "G_over_B": {"value": 0.5, "stderr": None, "ci68": None, "identified": False},
                "K": {"value": 1.0, "stderr": 0.1},
            }
        }
    }
    out = null_unidentified(res)["mechanics"]["emergent"]
    assert out["nu"]["value"] is None and out["G_over_B"]["value"] is None
    assert out["K"]["value"] == 1.0 and res["mechanics"]["emergent"]["nu"]["value"] == 0.25


def test_sections_only_for_what_was_measured(corr_run):
    _, _, text = corr_run
    assert "Response:" not in text and "response" not in text.lower().split("## files")[1]
    assert "C(q) on the lattice" in text


def test_optimiser_messages_are_translated():
    raw = [
        "start 1: Tolerance seems to be too small. Could not estimate error-bars. after 40 "
        "evaluations (ended at an infeasible point)",
        "start 2: Tolerance seems to be too small. Could not estimate error-bars. after 12 "
        "evaluations",
        "2 of 4 starts stalled far above the best deviance 159.4: start 1 at inf, start 3 at 201.7",
        "lmfit could not estimate the covariance (singular Jacobian or a parameter at its bound)",
        "no Fisher covariance: a finite-difference step from the optimum leaves the region of "
        "positive-definite Lambda (the optimum is on its boundary): not positive definite",
        "7 infeasible trial points were rejected as steps",
        "nu: the 68 % profile interval reaches the bound 1/2 (incompressible limit): the data "
        "give a lower bound only",
    ]
    out = plain_notes(raw)
    text = " ".join(out)
    for word in ("Tolerance", "error-bars", "at inf", "lmfit", "Fisher"):
        assert word not in text, word
    assert out[0].startswith("2 start point(s) did not converge; 1 start(s) ended where Λ⁻¹")
    assert "1 of 4 start points converged to a worse local optimum" in text
    assert "errors not estimated: the fit ended at the positive-definite boundary" in text
    assert "7 steps rejected there" in text
    assert out[-1] == raw[-1]  # a note already about the result passes unchanged
    assert plain_notes([]) == []


def _mech(nu_e, snu_e, nu_m, snu_m, gb_e=0.05, sgb_e=0.02, gb_m=0.18, sgb_m=0.01, ident=True):
    sr = {"nu_paper": {"mean": nu_m, "sem": snu_m}, "shear_over_bulk": {"mean": gb_m, "sem": sgb_m}}
    return {
        "emergent": {
            "nu": {"value": nu_e, "stderr": snu_e, "identified": ident},
            "G_over_B": {"value": gb_e, "stderr": sgb_e, "identified": ident},
        },
        "included": {"stress_response": sr, "energy": sr},
    }


def test_emergent_and_mechanical_moduli_agreement_sentence():
    # the shipped 3D scene's numbers: nu 0.474 vs 0.413 and G/B 0.052 vs 0.184
    z = agreement(0.474, 0.02, 0.413, 0.01)
    assert z == pytest.approx(0.061 / math.sqrt(0.02**2 + 0.01**2))
    s = agreement_sentence(_mech(0.474, 0.02, 0.413, 0.01, 0.052, 0.02, 0.184, 0.01))
    assert "do not agree within errors" in s and f"differ by {z:.1f}σ" in s
    ok = agreement_sentence(_mech(0.42, 0.02, 0.413, 0.01, 0.17, 0.02, 0.18, 0.01))
    assert "agree within errors" in ok and ok.count(f"agree within {AGREE_SIGMA:g}σ") == 2
    none = agreement_sentence(_mech(0.25, 0.1, 0.41, 0.01, ident=False))
    assert "cannot be compared" in none and "not identified" in none
    assert agreement(1.0, None, 1.0, 0.1) is None
