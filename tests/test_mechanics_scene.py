"""The scene key ``measure = [..., "hessian"]``: mechanical moduli computed only when asked,
written to data.npz / fit.json / report.md, and equal to MechanicalEnsemble on the same
packings (scene route with a worker pool vs the direct in-process route)."""

import json

import numpy as np
import pytest

import vctg_sim.scene.measure as measure_mod
from vctg_sim.ensemble.jammed_ensemble import load_ensemble
from vctg_sim.mechanics.elastic_moduli import IsotropicModuli
from vctg_sim.mechanics.moduli_ensemble import INCLUSION_RULE, MechanicalEnsemble
from vctg_sim.scene.figures_mechanics import fig_mechanics
from vctg_sim.scene.mechanics import emergent_moduli, shear_over_bulk_from_nu
from vctg_sim.scene.run import SceneError, parse_scene, run_scene

BASE = {"dim": 2, "n": 64, "phi": 0.88, "packings": 3, "q_max": 20.0, "seed": 3}


@pytest.fixture(scope="module")
def hessian_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("hessian_scene")
    scene = parse_scene({**BASE, "measure": ["correlations", "hessian"], "workers": 2})
    res = run_scene(scene, out, progress=False, figures=False)
    return scene, out, res


def test_hessian_scene_writes_arrays_and_report_and_matches_the_direct_route(hessian_run):
    scene, out, res = hessian_run
    with np.load(out / "data.npz") as d:
        data = {k: d[k] for k in d.files}
    P = len(data["packing_seed"])
    assert data["hessian_stress_response_voigt"].shape == (P, 3, 3)
    assert data["hessian_included"].shape == (P,)
    # the other route: MechanicalEnsemble in this process on the scene's own packings
    packs = [p for p in load_ensemble(out / "ensemble") if p.converged and p.jammed][:P]
    assert [p.seed for p in packs] == list(data["packing_seed"])
    ens = MechanicalEnsemble().compute(packs)
    np.testing.assert_allclose(
        data["hessian_stress_response_K_paper"],
        [r["stress_response_K_paper"] for r in ens.records],
        rtol=1e-10,
    )
    mech = json.loads((out / "fit.json").read_text())["mechanics"]
    assert mech["n_included"] == int(ens.included.sum())
    assert mech["excluded"] == ens.excluded and mech["rule"] == INCLUSION_RULE == ens.rule
    if ens.included.any():
        for q in ("K_paper", "nu_paper", "shear_over_bulk"):
            got = mech["included"]["stress_response"][q]["mean"]
            assert got == pytest.approx(ens.summary[f"stress_response_{q}"]["mean"], rel=1e-10), q
    for q in ("K_paper", "nu_paper"):  # rule 3 not applied: every solved packing
        got = mech["all_solved"]["stress_response"][q]["mean"]
        assert got == pytest.approx(
            ens.summary_all_solved[f"stress_response_{q}"]["mean"], rel=1e-10
        )
    report = (out / "report.md").read_text()
    sec = report.split("## Mechanical moduli", 1)[1].split("\n## ", 1)[0]
    assert "stress-response moduli" in sec and INCLUSION_RULE in sec
    assert f"{mech['n_included']} of {P} included" in sec
    # 2D correlations alone fix K only: the emergent nu must not be presented as a value
    assert mech["emergent"]["nu"]["identified"] is False and "not identified" in sec
    assert f"{mech['emergent']['K']['value']:.4g}" in sec


def test_scene_without_hessian_computes_and_writes_none(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("a scene without 'hessian' must not compute mechanical moduli")

    monkeypatch.setattr(measure_mod, "measure_mechanics", refuse)
    run_scene(parse_scene({**BASE, "workers": 1}), tmp_path, progress=False, figures=False)
    with np.load(tmp_path / "data.npz") as d:
        assert not [k for k in d.files if k.startswith("hessian_")]
    assert "mechanics" not in json.loads((tmp_path / "fit.json").read_text())
    assert "Mechanical moduli" not in (tmp_path / "report.md").read_text()


@pytest.mark.parametrize(
    "measure, match",
    [
        (
            ["correlations", "hesian"],
            r"key 'measure' must be a non-empty list of \['correlations', "
            r"'response', 'hessian'\], got \['correlations', 'hesian'\]",
        ),
        (["hessian"], r"key 'measure' must include 'correlations'"),
        ([], r"key 'measure' must be a non-empty list"),
        (["correlations", 3], r"key 'measure' must be a non-empty list"),
    ],
)
def test_bad_measure_values_rejected_at_parse_in_one_line(measure, match):
    with pytest.raises(SceneError, match=match) as exc:
        parse_scene({**BASE, "measure": measure}, source="t.toml")
    assert "\n" not in str(exc.value) and str(exc.value).startswith("t.toml: ")


def test_hessian_is_accepted_with_response_in_canonical_order():
    s = parse_scene({**BASE, "measure": ["hessian", "response", "correlations"]})
    assert s.measure == ("correlations", "response", "hessian")


@pytest.mark.parametrize("dim", [2, 3])
def test_emergent_shear_over_bulk_equals_the_isotropic_tensor_projection(dim):
    # G/B from nu alone vs the bulk/shear projection of lam dd + mu (dd + dd)
    e = np.eye(dim)
    for nu in (-0.3, 0.0, 0.25, 0.45, 0.499):
        mu = 1.7
        lam = 2 * nu * mu / (1 - 2 * nu)
        T = lam * np.einsum("ij,kl->ijkl", e, e) + mu * (
            np.einsum("ik,jl->ijkl", e, e) + np.einsum("il,jk->ijkl", e, e)
        )
        iso = IsotropicModuli(T)
        assert iso.nu_paper == pytest.approx(nu, abs=1e-12)
        assert shear_over_bulk_from_nu(nu, dim) == pytest.approx(iso.shear_over_bulk, rel=1e-12)
    assert shear_over_bulk_from_nu(0.5, dim) == 0.0


def test_emergent_moduli_error_and_fallback_to_the_isotropic_fit():
    iso = {
        "derived": {
            "K": {"value": 2.0, "stderr": 0.1},
            "nu": {"value": 0.4, "stderr": 0.02, "identified": True},
        }
    }
    fitres = {"selected": "square", "fits": {"isotropic": iso, "square": {"derived": {}}}}
    e = emergent_moduli(fitres, 3, 100, pressure=4.0)
    assert e["class"] == "isotropic" and "square" in e["source"]
    h = 1e-4  # delta-method error against a wider central difference
    slope = (shear_over_bulk_from_nu(0.4 + h, 3) - shear_over_bulk_from_nu(0.4 - h, 3)) / (2 * h)
    assert e["G_over_B"]["stderr"] == pytest.approx(abs(slope) * 0.02, rel=1e-6)
    assert e["K_N_over_P2"] == pytest.approx(2.0 * 100 / 16)
    assert emergent_moduli({"selected": None, "fits": {}}, 2, 64, 1.0) is None


def test_mechanics_figure_marks_the_excluded_and_the_emergent_band(hessian_run):
    scene, out, res = hessian_run
    with np.load(out / "data.npz") as d:
        data = {k: d[k] for k in d.files}
    data["hessian_included"] = data["hessian_included"].copy()
    data["hessian_included"][0] = False  # one packing excluded by hand
    fitres = json.loads((out / "fit.json").read_text())["fit"]
    fitres["fits"]["isotropic"]["derived"]["nu"].update(identified=True, stderr=0.01, value=0.45)
    fig = fig_mechanics(scene, data, fitres)
    ax_nu = fig.axes[0]
    labels = [line.get_label() for line in ax_nu.get_lines()]
    assert "excluded by the rule (cell unstable)" in labels
    emergent = [line for line in ax_nu.get_lines() if line.get_label().startswith("emergent")]
    assert len(emergent) == 1 and emergent[0].get_ydata()[0] == pytest.approx(0.45)
    x_excl = [line for line in ax_nu.get_lines() if line.get_marker() == "x"]
    n_excl = int((~data["hessian_included"]).sum())
    assert n_excl >= 1 and sum(len(line.get_xdata()) for line in x_excl) == 2 * n_excl  # per tensor
    import matplotlib.pyplot as plt

    plt.close(fig)
