"""The scene figure of a sheared scene (``stress_strain.png``, only with a ``[shear]``
table): per packing, the quasi-static stress-strain curve ``tau / P`` against ``gamma``
with its plastic events (energy drops) marked, and the contacts changed per step.

Reads the curve files of :mod:`vctg_sim.ensemble.sheared_ensemble`.  Units: dimensionless.
Colours: Okabe-Ito (as :mod:`vctg_sim.scene.figures`).
"""

from __future__ import annotations

import numpy as np

from vctg_sim.ensemble.sheared_ensemble import load_curve

__all__ = ["fig_stress_strain"]

_COLOURS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "0.45")


def fig_stress_strain(curve_paths, path):
    """Write the figure for the curves in ``curve_paths`` to ``path``; returns ``path``."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(8.4, 3.3))
    for k, cp in enumerate(curve_paths):
        c = load_curve(cp)
        col = _COLOURS[k % len(_COLOURS)]
        g = c["strain"]
        ratio = c["shear_stress"] / c["pressure"]
        ax.plot(g, ratio, color=col, lw=1)
        drops = np.flatnonzero(np.diff(c["energy"]) < 0) + 1
        ax.plot(g[drops], ratio[drops], "v", color=col, ms=3)
        bx.plot(g[1:], (c["contacts_made"] + c["contacts_broken"])[1:], color=col, lw=1)
    ax.set_xlabel(r"strain $\gamma$")
    ax.set_ylabel(r"$\tau / P$  ($\tau = -\sigma_{xy}$)")
    ax.set_title("stress-strain (v: energy drops)", fontsize=9)
    bx.set_xlabel(r"strain $\gamma$")
    bx.set_ylabel("contacts made + broken per step")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
