"""The scene figure of a sheared scene (``stress_strain.png``, only with a ``[shear]``
table): per packing, the quasi-static stress-strain curve ``tau / P`` against ``gamma``
with its plastic events (energy drops) marked, and the contacts changed per step.

Reads the curve files of :mod:`vctg_sim.ensemble.sheared_ensemble`.  Units: dimensionless.
Colours: Okabe-Ito (as :mod:`vctg_sim.scene.figures`); layout and text sizes as
:mod:`vctg_sim.scene.figure_style`.
"""

from __future__ import annotations

import numpy as np

from vctg_sim.ensemble.sheared_ensemble import load_curve
from vctg_sim.scene.figure_style import (
    drawing,
    legend_below,
    line_grid,
    panel_title,
    save,
    style_axes,
)

__all__ = ["fig_stress_strain"]

_COLOURS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "0.45")


def fig_stress_strain(curve_paths, path):
    """Write the figure for the curves in ``curve_paths`` to ``path``; returns ``path``
    (``path`` None: the open figure)."""
    curves = [load_curve(cp) for cp in curve_paths]
    caption = (
        f"Quasi-static simple shear of {len(curves)} packings (one colour each): shear stress "
        "over pressure, τ/P with τ = −σ_xy, and the contacts made + broken in each strain "
        "step; ▽: steps whose energy drops (plastic events)"
    )
    with drawing():
        sheet, axs = line_grid(1, 2, 3.4, 2.4, caption, legend_rows=1)
        ax, bx = axs[0]
        for k, c in enumerate(curves):
            col = _COLOURS[k % len(_COLOURS)]
            g = c["strain"]
            ratio = c["shear_stress"] / c["pressure"]
            ax.plot(g, ratio, color=col, lw=1)
            drops = np.flatnonzero(np.diff(c["energy"]) < 0) + 1
            ax.plot(g[drops], ratio[drops], "v", color=col, ms=3, mfc="none")
            bx.plot(g[1:], (c["contacts_made"] + c["contacts_broken"])[1:], color=col, lw=1)
        ax.set_xlabel(r"strain $\gamma$")
        ax.set_ylabel(r"$\tau / P$  ($\tau = -\sigma_{xy}$)")
        panel_title(ax, "stress-strain")
        bx.set_xlabel(r"strain $\gamma$")
        bx.set_ylabel("contacts made + broken per step")
        panel_title(bx, "contact changes")
        for a in (ax, bx):
            style_axes(a)
        (h,) = ax.plot([], [], "v", color="0.3", ms=4, mfc="none")
        (line,) = ax.plot([], [], color="0.3", lw=1)
        legend_below(sheet, [line, h], ["one packing", "energy drop (plastic event)"], ncol=2)
        return save(sheet.fig, path)
