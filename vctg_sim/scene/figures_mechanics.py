"""The scene figure of the mechanical moduli (``mechanics.png``, only when the scene
measures ``"hessian"``): per packing, the mechanical ``nu`` and ``G/B`` (stress-response
and energy moduli) beside the emergent values of the fit, and the fixed cell's stability.

Units: ``nu``, ``G/B`` dimensionless; the lowest Mandel eigenvalue of the stress-response
tensor (the stiffness of the softest homogeneous strain of the fixed cell) over the
packing's pressure, dimensionless.  Colours: Okabe-Ito (as :mod:`vctg_sim.scene.figures`).
"""

from __future__ import annotations

import numpy as np

from vctg_sim.scene.figure_style import legend_below, line_grid, pyplot, save, style_axes
from vctg_sim.scene.mechanics import PREFIX, mechanics_summary

__all__ = ["fig_mechanics"]

_BLUE, _ORANGE, _GREEN, _GREY = "#0072B2", "#D55E00", "#009E73", "0.45"


def _band(ax, e, label):
    """The emergent value as a line and its 68 % band (interval if given, else +- 1 s.e.)."""
    if e is None or not e["identified"]:
        return
    v = e["value"]
    lo_hi = e.get("ci68") or (
        [v - e["stderr"], v + e["stderr"]] if e.get("stderr") is not None else None
    )
    ax.axhline(v, color=_GREEN, lw=1.5, label=label)
    if lo_hi:
        ax.axhspan(lo_hi[0], lo_hi[1], color=_GREEN, alpha=0.18, lw=0)


def fig_mechanics(scene, data, fitres, path=None):
    """Write ``mechanics.png`` to ``path`` (None: return the open figure)."""
    plt = pyplot()
    summ = mechanics_summary(data, fitres, scene.dim, scene.n)
    em = summ["emergent"]
    inc = np.asarray(data[f"{PREFIX}included"], bool)
    k = np.arange(inc.size)
    any_excluded = bool((~inc).any())
    em_txt = (
        "no emergent K, ν (fit failed or no isotropic fit)"
        if em is None
        else f"emergent from the {em['source']} ({em['class']})"
        + ("" if em["nu"]["identified"] else "; ν not identified by these data (no band)")
    )
    caption = (
        f"Mechanical moduli (Hessian) vs emergent: {scene.dim}D, N = {scene.n}, nominal "
        f"φ = {scene.phi_nominal:.4g}; {summ['n_included']} of {summ['n_packings']} packings "
        f"included; {em_txt}"
    )
    sheet, grid = line_grid(1, 3, 3.1, 2.4, caption, legend_rows=2, y_room=0.95)
    axs = grid[0]
    for ax, key, lab, ekey in (
        (axs[0], "nu_paper", r"$\nu = \lambda/(2(\lambda+\mu))$", "nu"),
        (axs[1], "shear_over_bulk", r"$G/B$", "G_over_B"),
    ):
        for t, mk, c, name in (
            ("stress_response", "o", _BLUE, "mechanical, stress response"),
            ("energy", "s", _ORANGE, "mechanical, energy"),
        ):
            v = np.asarray(data[f"{PREFIX}{t}_{key}"], float)
            ax.plot(
                k[inc],
                v[inc],
                mk,
                color=c,
                ms=5,
                label=name,
                mfc=c if t == "stress_response" else "none",
            )
            if any_excluded:
                ax.plot(
                    k[~inc],
                    v[~inc],
                    "x",
                    color=_GREY,
                    ms=6,
                    label="excluded by the rule (cell unstable)" if t == "energy" else None,
                )
            if inc.any():
                ax.axhline(
                    v[inc].mean(),
                    color=c,
                    lw=1,
                    ls="--",
                    label="mean over included packings" if t == "stress_response" else None,
                )
        _band(
            ax, None if em is None else em[ekey], f"emergent ({em['class']}) ± 68 %" if em else None
        )
        if key == "nu_paper":
            ax.axhline(0.5, color="k", lw=0.8, ls=":", label=r"$\nu = 1/2$ ($G/B = 0$)")
        ax.set_ylabel(lab)
    lam = np.asarray(data[f"{PREFIX}cell_min_eigenvalue"], float)
    P = np.asarray(data[f"{PREFIX}pressure"], float)
    axs[2].plot(k[inc], (lam / P)[inc], "o", color=_BLUE, ms=5)
    if any_excluded:
        axs[2].plot(k[~inc], (lam / P)[~inc], "x", color=_GREY, ms=6)
    axs[2].axhline(0.0, color="k", lw=0.8)
    axs[2].set_ylabel("lowest Mandel eigenvalue / P\n(stress response; < 0: cell unstable)")
    for ax in axs:
        ax.set_xlabel("packing (ensemble order)")
        ax.xaxis.set_major_locator(plt.MaxNLocator(integer=True))
        style_axes(ax)
    handles, labels = [], []
    for ax in axs[:2]:
        for h, lab_ in zip(*ax.get_legend_handles_labels()):
            if lab_ not in labels:
                handles.append(h)
                labels.append(lab_)
    legend_below(sheet, handles, labels, ncol=min(len(labels), 4))
    return save(sheet.fig, path)
