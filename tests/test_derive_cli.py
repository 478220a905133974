"""``vctg derive``: the structured exact form agrees with the generated kernels (an
independent route: closed / projector / stable numerics), every class is printed with
progress lines, and the output says which form it is."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_values

import vctg_theory as vt
from vctg_sim.cli import main
from vctg_theory.correlators import pressure_vector
from vctg_theory.derive_cli import derive_text, resolve_form, structured_form
from vctg_theory.potentials import q_symbols
from vctg_theory.voigt import divergence_matrix


def _evaluate(sf, values: dict) -> list:
    """Numeric result entries of a structured form: stages substituted in order."""
    env = dict(values)
    for _, entries in sf["stages"]:
        for sym, e in entries:
            env[sym] = complex(e.subs(env).evalf())
    return [complex(e.subs(env).evalf()) for _, e in sf["result"]]


@pytest.mark.parametrize(
    "dim,name",
    [
        (2, "square"),
        (3, "cubic"),
        pytest.param(3, "hexagonal", marks=pytest.mark.slow),
        pytest.param(3, "general", marks=pytest.mark.slow),
    ],
)
def test_structured_form_equals_the_kernels(dim, name):
    m = vt.moduli(name, dim)
    rng = np.random.default_rng(7)
    vals = random_values(m, rng)
    q = rng.normal(size=dim)
    env = {s: vals[s.name] for s in m.symbols}
    env.update({s: float(x) for s, x in zip(q_symbols(dim), q)})
    # the projector kernels (cheap to generate for every class; the cancelled closed kernel
    # of 3D cubic costs a minute of sympy) and two identities of the exact result
    C = vt.correlator(m, form="projector")(q[None, :], **vals)[0]
    G = vt.green(m, form="projector")(q[None, :], **vals)[0]
    n = C.shape[0]
    iu = [(a, b) for a in range(n) for b in range(a, n)]
    c_struct = np.array(_evaluate(structured_form(m, "correlator"), env))
    assert np.allclose(c_struct.imag, 0, atol=1e-12)
    assert np.allclose(
        c_struct.real, [C[a, b] for a, b in iu], rtol=1e-9, atol=1e-12 * abs(C).max()
    )
    Cs = np.zeros((n, n))
    for (a, b), v in zip(iu, c_struct.real):
        Cs[a, b] = Cs[b, a] = v
    T = np.array(divergence_matrix(list(q)), dtype=float)
    assert np.abs(T @ Cs).max() < 1e-10 * np.abs(Cs).max() * np.linalg.norm(q)  # transverse
    g_struct = np.array(_evaluate(structured_form(m, "green"), env)).reshape(n, dim)
    assert np.allclose(g_struct, G, rtol=1e-9, atol=1e-12 * abs(G).max())
    assert np.allclose(-1j * T @ g_struct, np.eye(dim), atol=1e-10)  # Gauss's law
    p = np.array(pressure_vector(dim), dtype=float).ravel()
    (pp,) = _evaluate(structured_form(m, "pressure"), env)
    assert pp.real == pytest.approx(p @ C @ p, rel=1e-9)


def test_form_choice_and_labels():
    assert resolve_form(2, "general") == "closed" and resolve_form(3, "isotropic") == "closed"
    assert (
        resolve_form(3, "cubic") == "structured" and resolve_form(3, "cubic", "closed") == "closed"
    )
    with pytest.raises(ValueError, match="form must be one of"):
        resolve_form(3, "cubic", "expanded")
    text = derive_text(3, "hexagonal", "correlator", "markdown")
    assert "Form: structured exact" in text and r"D = \det K" in text and "q_{x}" in text
    assert text.count("$$ C_{") == 21 and len(text) < 20_000
    latex = derive_text(3, "cubic", "green", "latex")
    assert latex.count(r"\begin{align}") == 5 and "% Form: structured exact" in latex
    assert "Form: closed" in derive_text(2, "isotropic", "pressure")


def test_cli_derive_3d_general_prints_progress_and_the_form(capsys):
    assert main(["derive", "--dim", "3", "--class", "general", "--what", "pressure"]) == 0
    cap = capsys.readouterr()
    stages = [ln for ln in cap.err.splitlines() if ln.startswith("vctg derive: [")]
    assert len(stages) >= 5 and any("K = T W T^T" in ln for ln in stages)
    assert "structured form" in stages[0]
    assert "Form: structured exact" in cap.out and r"\langle \Delta P" in cap.out
