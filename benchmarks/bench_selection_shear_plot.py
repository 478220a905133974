"""Figures of ``bench_selection_shear.py`` (power curve, anisotropy vs gamma, axes, response
asymmetry) from its result dictionary; split out to keep the benchmark under 600 lines."""

from __future__ import annotations

import numpy as np


def werr(r) -> list:
    """Asymmetric error bars ``[[below], [above]]`` of the Wilson 68 % intervals of rates ``r``."""
    return [[x["rate"] - x["wilson68"][0] for x in r], [x["wilson68"][1] - x["rate"] for x in r]]


def plot(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = out["config"]
    gk = sorted(out["power"], key=float)
    g = np.array([float(x) for x in gk])
    fig, ax = plt.subplots(2, 3, figsize=(13, 7.5))
    a = ax[0, 0]
    for P in cfg["packings"]:
        r = [out["power"][k][str(P)] for k in gk]
        a.errorbar(
            g,
            [x["rate"] for x in r],
            yerr=werr(r),
            marker="o",
            capsize=3,
            label=f"P = {P} ({r[0]['ensembles']} ens. at gamma=0)",
        )
    a.axhline(out["alpha"], color="k", ls=":", lw=1, label=f"alpha = {out['alpha']}")
    a.set_xscale("symlog", linthresh=0.01)
    a.set_xlabel(r"shear strain $\gamma$")
    a.set_ylabel("P(select anisotropic)  (Wilson 68 % bars)")
    a.set_title("power curve (LRT selection, rotated classes)", fontsize=9)
    a.legend(fontsize=7)
    a = ax[0, 1]
    Ps = np.array(cfg["packings"])
    for k in gk:
        r = [out["power"][k][str(P)] for P in Ps]
        a.errorbar(
            Ps,
            [x["rate"] for x in r],
            yerr=werr(r),
            marker="s",
            capsize=3,
            label=rf"$\gamma$ = {float(k):g}",
        )
    a.axhline(out["alpha"], color="k", ls=":", lw=1)
    a.set_xscale("log", base=2)
    a.set_xlabel("packings per ensemble P")
    a.set_ylabel("P(select anisotropic)")
    a.set_title("power vs ensemble size", fontsize=9)
    a.legend(fontsize=7)
    a = ax[0, 2]
    fp = out["false_positive"]
    names = list(fp)
    a.errorbar(
        range(len(names)),
        [fp[n]["rate"] for n in names],
        yerr=werr([fp[n] for n in names]),
        fmt="o",
        capsize=4,
    )
    a.axhline(out["alpha"], color="k", ls=":", lw=1, label="alpha")
    a.set_xticks(range(len(names)))
    a.set_xticklabels([f"{n}\n({fp[n]['ensembles']} ens.)" for n in names], fontsize=7)
    a.set_ylabel("false-positive rate")
    a.set_title("unsheared: anything but isotropic chosen", fontsize=9)
    a.legend(fontsize=7)
    a = ax[1, 0]
    an, te = out["anisotropy"], out["tensors"]
    a.errorbar(
        g,
        [an[k]["a2"] for k in gk],
        yerr=[an[k]["a2_err"] or 0 for k in gk],
        marker="o",
        capsize=3,
        label=r"$a_2$ of $\Lambda^{-1}$ (all packings)",
    )
    a.errorbar(
        g,
        [an[k]["chunks"]["a2_mean"] for k in gk],
        yerr=[an[k]["chunks"]["a2_sem"] or 0 for k in gk],
        marker="x",
        capsize=3,
        ls="--",
        label=rf"$a_2$ mean over P={an[gk[0]]['chunks']['P']} ensembles",
    )
    a.errorbar(
        g,
        [te[k]["fabric_anisotropy"]["value"] for k in gk],
        yerr=[te[k]["fabric_anisotropy"]["err"] for k in gk],
        marker="^",
        capsize=3,
        label="fabric anisotropy (mean fabric)",
    )
    a.errorbar(
        g,
        [te[k]["stress_deviatoric_ratio"]["value"] for k in gk],
        yerr=[te[k]["stress_deviatoric_ratio"]["err"] for k in gk],
        marker="v",
        capsize=3,
        label=r"$|{\rm dev}\,\sigma|/P$ (mean stress)",
    )
    a.set_xlabel(r"$\gamma$")
    a.set_ylabel("anisotropy")
    a.set_title(r"$\Lambda$ anisotropy vs fabric and stress", fontsize=9)
    a.legend(fontsize=7)
    a = ax[1, 1]
    sig = np.array([an[k]["a2"] > 2 * (an[k]["a2_err"] or np.inf) for k in gk])
    th, the = (
        np.array([an[k]["theta_stiff"] for k in gk]),
        np.array([an[k]["theta_stiff_err"] or 0 for k in gk]),
    )
    a.errorbar(
        g[sig],
        th[sig],
        yerr=the[sig],
        marker="o",
        capsize=3,
        ls="none",
        color="C0",
        label=r"stiff axis of $\Lambda^{-1}$ (correlations; $a_2 > 2\sigma$)",
    )
    a.errorbar(
        g[~sig],
        th[~sig],
        yerr=the[~sig],
        marker="o",
        mfc="none",
        capsize=3,
        ls="none",
        color="C0",
        label=r"same, $a_2 < 2\sigma$ (axis undefined)",
    )
    a.errorbar(
        g,
        [te[k]["stress_angle"]["value"] for k in gk],
        yerr=[te[k]["stress_angle"]["err"] for k in gk],
        marker="v",
        capsize=3,
        label="major principal axis of stress",
    )
    a.errorbar(
        g,
        [te[k]["fabric_angle"]["value"] for k in gk],
        yerr=[te[k]["fabric_angle"]["err"] for k in gk],
        marker="^",
        capsize=3,
        label="major axis of fabric",
    )
    a.axhline(-np.pi / 4, color="k", ls=":", lw=1, label=r"$-\pi/4$")
    a.set_ylim(-np.pi / 2, np.pi / 2)
    a.set_xlabel(r"$\gamma$")
    a.set_ylabel("angle (rad)")
    a.set_title("principal axes", fontsize=9)
    a.legend(fontsize=7)
    a = ax[1, 2]
    rk = sorted(out["response"], key=float)[-1]
    asy = out["response"][rk]["asymmetry"]
    th = np.array(asy["theta"])
    for comp, col in zip(range(3), ("C0", "C1", "C2")):
        a.errorbar(
            th,
            np.array(asy["measured"])[:, comp],
            yerr=np.array(asy["measured_err"])[:, comp],
            fmt="o",
            ms=3,
            color=col,
            label=f"measured {['xx', 'yy', 'xy'][comp]}",
        )
        a.plot(th, np.array(asy["predicted_images_corr"])[:, comp], color=col, lw=1.2)
        a.plot(th, np.array(asy["predicted_images_isotropic"])[:, comp], color=col, lw=0.8, ls=":")
    a.axhline(0, color="k", lw=0.5)
    a.set_xlabel(r"$\theta$ (sector)")
    a.set_ylabel(r"$r(\theta) - s\, r(\pi - \theta)$ per unit force")
    a.set_title(
        rf"response mirror asymmetry, $\gamma$ = {float(rk):g}"
        "\n(solid: corr. $\\Lambda$, dotted: isotropic; cell images)",
        fontsize=9,
    )
    a.legend(fontsize=6)
    fig.suptitle(
        f"selection on sheared packings: 2D N = {cfg['n']}, phi = {cfg['phi']}, q_max = {out['q_max']:.3g}, "
        f"d_gamma = {cfg['d_gamma']}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
