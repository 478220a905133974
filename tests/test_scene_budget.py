"""The scene's error budget (vctg_sim.scene.budget): stat and syst apart, the other protocol
of the same packings reconstructed exactly, refit failures recorded, the key validated."""

from types import SimpleNamespace

import numpy as np
import pytest
from conftest import theory_fields_with_density

from vctg_sim.scene.budget import alternate_protocol_data, error_budget
from vctg_sim.scene.report import budget_lines
from vctg_sim.scene.run import SceneError, parse_scene
from vctg_theory.fit import CorrelationData, fit_correlations


def measured(P=12, seed=1):
    """A scene's force-balanced fields with density fields and mean stresses (2D)."""
    q, R, rho, sb = theory_fields_with_density(2, 32, P, seed)
    return {"q": q, "fields": R, "density_fields": rho, "mean_stress": sb}


def test_alternate_protocol_is_exact_both_ways():
    d = measured(P=4)
    fb = SimpleNamespace(subtract_mean=False)
    label, alt = alternate_protocol_data(fb, d)
    R = d["fields"]
    assert label == "paper+leak"
    C_R = (R[..., :, None] * np.conj(R[..., None, :])).mean(0)
    assert np.abs(alt.C - alt.leak - C_R).max() <= 1e-10 * np.abs(C_R).max()
    paper = dict(d, fields=R - d["mean_stress"][:, None, :] * d["density_fields"][:, :, None])
    label, back = alternate_protocol_data(SimpleNamespace(subtract_mean=True), paper)
    assert label == "force_balanced" and np.abs(back.C - C_R).max() <= 1e-10 * np.abs(C_R).max()


def test_budget_keeps_stat_and_syst_apart_and_records_failed_refits():
    d = measured()
    corr = CorrelationData.from_fields(d["q"], d["fields"])
    q_max = 60.0
    best = fit_correlations(corr, q_max=q_max)
    scene = SimpleNamespace(systematics=("q_max", "protocol"), q_max=q_max, subtract_mean=False)
    b = error_budget(scene, d, corr, None, best, "whittle")
    K = b["params"]["K"]
    assert K["value"] == best.params["K"] and K["stat"] == best.error("K")
    shifts = [abs(v["values"]["K"] - K["value"]) for v in b["variants"] if v["source"] == "q_max"]
    assert len(shifts) == 2 and K["syst"]["q_max"] == max(shifts) > 0
    assert np.isclose(K["syst_total"], np.hypot(K["syst"]["q_max"], K["syst"]["protocol"]))
    # the two protocols of the same fields agree within the statistical error
    assert K["syst"]["protocol"] < 3 * K["stat"], b
    assert not b["failed"]
    # a cut-off below every lattice point cannot be refitted: recorded, not raised, not dropped
    tiny = SimpleNamespace(systematics=("q_max",), q_max=7.0, subtract_mean=False)
    best7 = fit_correlations(corr, q_max=7.0)
    b7 = error_budget(tiny, d, corr, None, best7, "whittle")
    assert len(b7["failed"]) == 2 and all("error" in v for v in b7["variants"])
    assert b7["params"]["K"]["syst"]["q_max"] is None and b7["unavailable"] == ["q_max"]
    assert b7["params"]["K"]["syst_total"] == 0.0
    text = "\n".join(budget_lines(b7))
    assert "n/a (refit failed)" in text and "Unavailable systematics" in text and "q_max" in text


def test_systematics_key_validated():
    base = {"dim": 2, "n": 128, "phi": 0.88, "packings": 2}
    assert parse_scene(dict(base), source="t.toml").systematics == ()
    s = parse_scene(dict(base, systematics=["protocol", "q_max"]), source="t.toml")
    assert s.systematics == ("q_max", "protocol")
    for bad in (["size"], "q_max", ["q_max", "q_max"]):
        with pytest.raises(SceneError, match="key 'systematics'"):
            parse_scene(dict(base, systematics=bad), source="t.toml")
