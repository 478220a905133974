"""The K ∝ N test of ``benchmarks/reproduce_paper.py matched --extrapolated-from``: rows that
grow exactly like N give ratio 1, a row that does not is pulled away by its own size, and
rows are paired by (dim, A_G, state), never by position."""

from pathlib import Path

import pytest
from conftest import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "reproduce_paper.py"


@pytest.fixture(scope="module")
def repro():
    return load_script(SCRIPT, "_reproduce_paper")


def _row(dim, a_g, n, k, k_err, p, p_err):
    return {
        "dim": dim,
        "A_G_paper": a_g,
        "N": n,
        "K": {"value": k, "stderr": k_err},
        "P_G": {"mean": p, "sem": p_err},
    }


def test_rows_growing_like_n_give_one_and_a_deviation_is_seen(repro):
    small = {
        "printed": [
            _row(2, 1.04e-4, 4096, 0.02, 0.001, 15.0, 0.3),
            _row(2, 1.05e-4, 4096, 0.07, 0.003, 29.0, 0.5),
        ],
        "matched": [_row(2, 1.04e-4, 4096, 0.015, 0.001, 12.0, 0.3)],
    }
    # the large run lists its rows in another order; K and P_G exactly x2 at twice the N
    big = {
        "printed": [
            _row(2, 1.05e-4, 8192, 0.14, 0.005, 58.0, 0.6),
            _row(2, 1.04e-4, 8192, 0.04, 0.002, 30.0, 0.4),
        ],
        # a matched K that grew by x3: 50 % above the K ∝ N line
        "matched": [_row(2, 1.04e-4, 8192, 0.045, 0.0015, 24.0, 0.3)],
    }
    t = repro.extrapolation_test(big, small, "smaller.json")
    by = {(r["state"], r["A_G"]): r for r in t["rows"]}
    assert len(by) == 3 and all(r["N"] == [4096, 8192] for r in t["rows"])
    for a_g in (1.04e-4, 1.05e-4):
        assert by[("printed", a_g)]["K"]["ratio"] == pytest.approx(1.0)
        assert by[("printed", a_g)]["P_G"]["ratio"] == pytest.approx(1.0)
    s = t["summary"]
    assert (
        s["printed K"]["mean"] == pytest.approx(1.0) and abs(s["printed K"]["pull_from_1"]) < 1e-9
    )
    m = by[("matched", 1.04e-4)]["K"]
    assert m["ratio"] == pytest.approx(1.5)
    # quadrature of the two relative errors (1/30 and 1/15)
    assert m["err"] == pytest.approx(1.5 * (1 / 30**2 + 1 / 15**2) ** 0.5)
    assert s["matched K"]["pull_from_1"] == pytest.approx(0.5 / m["err"])
    lines = repro.extrapolation_lines(t)
    assert any("smaller.json" in line for line in lines)


def test_rows_without_a_partner_or_a_fit_are_left_out(repro):
    small = {"printed": [_row(3, 2.44e-5, 2048, 0.09, 0.004, 20.0, 0.5)], "matched": []}
    big = {
        "printed": [
            _row(3, 2.56e-5, 27000, 1.0, 0.05, 250.0, 3.0),  # no partner at the smaller N
            {**_row(3, 2.44e-5, 27000, 0.0, 0.0, 260.0, 3.0), "K": {"error": "fit failed"}},
        ],
        "matched": [],
    }
    t = repro.extrapolation_test(big, small, "smaller.json")
    assert t["rows"] == [] and t["summary"] == {} and repro.extrapolation_lines(t) == []
