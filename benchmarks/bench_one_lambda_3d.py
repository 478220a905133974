"""Calibration of the 3D one-Lambda test of the response cross-check (issue 10, part 3).

    python benchmarks/bench_one_lambda_3d.py [--replicates 40] [--rotated 8] [--quick]
    python benchmarks/bench_one_lambda_3d.py --replot

``bench_selection_shear3d.py`` tests whether one ``Lambda`` describes both the correlations
and the point-force response of the same packings (likelihood-ratio test ``dev_joint -
dev_corr - dev_resp``).  On *unsheared* packings -- its control -- the rotated hexagonal
class's test rejected at p = 0.003.  Is the test calibrated?  A parametric bootstrap under
the null hypothesis, at the real data's sizes and noise:

* truth: the isotropic ``Lambda`` of the joint fit to the real gamma = 0 data (the
  correlations of the pool's packings, the response of its first ``response_packings``);
* correlations: fields of the truth on the same lattice, as many as the real ones
  (:func:`vctg_theory.fit.synthetic_correlation_data`; the Whittle likelihood is exact for
  them -- the 3D false-positive runs found 0/20);
* response: the truth's response (:class:`vctg_theory.fit.ResponseTerm` on the real data's
  layout) plus noise per packing, three ways:

  - ``known``: Gaussian, each datum's s.d. the real per-packing s.d.; fitted with the true
    standard errors (the test's own calibration: optimiser, truncation, non-linearity);
  - ``estimated``: the same draws, fitted with their standard errors over the packings (the
    cross-check's procedure: estimated weights);
  - ``wild``: the real residuals ``r_k`` (packing ``k`` minus the mean) with random signs
    (Rademacher wild bootstrap, times ``sqrt(P / (P - 1))``): the real covariance between
    sectors and components and the real tails; errors estimated.

Each replicate runs :func:`bench_selection_shear3d.cross_check_3d` as on the real data.  Per
test (the isotropic class's one-Lambda test, 1 df, and the rotated hexagonal class's, with
its response-alone test isotropic vs rotated hexagonal) and noise model: the mean statistic
/ df, the rate of p < alpha with its Wilson interval, the empirical 1 - alpha quantile, and
the real statistic's bootstrap p-value ``(1 + #{replicates >= real}) / (1 + R)``.

Results: benchmarks/results/bench_one_lambda_3d[_quick].{json,png}.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats
from tqdm import tqdm

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from vctg_theory.defaults import SIGNIFICANCE  # noqa: E402
from vctg_theory.fileio import write_json  # noqa: E402
from vctg_theory.fit import ClassSpec, CorrelationData, ResponseData, ResponseTerm, fit_joint  # noqa: E402
from vctg_theory.fit import synthetic_correlation_data  # noqa: E402
from vctg_theory.fit.spec import iso_from_K_nu  # noqa: E402
from vctg_theory.moduli import moduli  # noqa: E402
from vctg_theory.stats import mean_sem  # noqa: E402
from vctg_sim.response import PointForceResponse  # noqa: E402
from bench_selection_shear import cached, prepare, skey, wilson  # noqa: E402
from bench_selection_shear3d import AXIAL, CLASSES, CONFIG, ROTATED, cross_check_3d, measured_response  # noqa: E402

OUT = HERE / "results"
ISO = ClassSpec("isotropic", 3)
NOISE = ("known", "estimated", "wild")
SEED0 = 7100


def real_data(cfg) -> dict:
    """The real gamma = 0 correlations and per-packing response, the lattice check, and the
    null's truth (joint isotropic fit)."""
    st = prepare(cfg, "one-lambda calibration", CLASSES, ROTATED)
    per, bad = measured_response(st, cfg, 0.0)
    q, F = st.fields[0.0]
    corr = CorrelationData.from_fields(q, F)
    synth = synthetic_correlation_data(moduli("isotropic", 3), {"lam": 1.0, "mu": 1.0}, grid=12, n_samples=1,
                                       q_max=st.q_max, seed=0).select(st.q_max)
    real_q = corr.select(st.q_max).q

    def rows(a):
        return a[np.lexsort(np.round(a, 9).T)]
    if real_q.shape != synth.q.shape or not np.allclose(rows(real_q), rows(synth.q), atol=1e-9):
        raise RuntimeError("the synthetic lattice (grid 12, box 1) is not the real data's q lattice "
                           f"({synth.q.shape[0]} vs {real_q.shape[0]} points)")
    protocol = PointForceResponse().protocol
    m, e = mean_sem(per)
    resp = ResponseData(protocol.sector_centres(3), m, e, F=1.0, protocol=protocol, n_packings=per.shape[0],
                        h=np.eye(3)).floored()
    truth = fit_joint(corr, resp, ISO, q_max=st.q_max, profile=False)
    lam, mu = iso_from_K_nu(truth.params["K"], truth.params["nu"], 3)
    return {"st": st, "per": per, "unconverged": bad, "corr": corr, "resp": resp,
            "truth": {"lam": float(lam), "mu": float(mu)},
            "truth_params": {k: float(truth.params[k]) for k in ("K", "nu")}}


def draw_response(kind: str, model, per, rng) -> tuple:
    """Per-packing synthetic response ``[P, n_theta, n]`` and the s.e. to fit with (None:
    estimate it over the packings)."""
    P = per.shape[0]
    s = per.std(0, ddof=1)
    if kind in ("known", "estimated"):
        draws = model[None] + s[None] * rng.standard_normal(per.shape)
        return draws, (s / math.sqrt(P) if kind == "known" else None)
    if kind == "wild":
        r = per - per.mean(0, keepdims=True)
        signs = rng.choice((-1.0, 1.0), size=(P,) + (1,) * (per.ndim - 1))
        return model[None] + math.sqrt(P / (P - 1)) * signs * r, None
    raise ValueError(f"kind must be one of {NOISE}, got {kind!r}")


def replicate(cls: ClassSpec, kind: str, s: int, rd: dict) -> dict:
    st, per = rd["st"], rd["per"]
    # the same seed for every noise model: known and estimated see the same draws
    corr = synthetic_correlation_data(moduli("isotropic", 3), rd["truth"], grid=12, n_samples=rd["corr"].n_packings,
                                      q_max=st.q_max, seed=SEED0 + s, keep_samples=False)
    model = ResponseTerm(rd["resp"]).model(ISO, rd["truth_params"])
    # its own stream: the field sampler draws from default_rng(seed), and the response noise
    # must not reuse those numbers (it made the two data sets agree: one-Lambda mean 0.02)
    draws, sem = draw_response(kind, model, per, np.random.default_rng([SEED0 + s, 1]))
    cc = cross_check_3d(corr, draws, np.eye(3), st.q_max, cls, sem=sem)
    return {"seed": SEED0 + s, "consistency_lrt": cc["consistency_lrt"],
            "response_iso_vs_class": cc["response_iso_vs_class"], "time_s": cc["time_s"]}


def summary(stat: np.ndarray, df: int, real: float | None) -> dict:
    stat = np.asarray(stat, float)
    p = stats.chi2.sf(np.maximum(stat, 0.0), df)
    k, m = int((p < SIGNIFICANCE).sum()), int(stat.size)
    out = {"replicates": m, "df": df, "mean_over_df": float(stat.mean() / df),
           "mean_over_df_err": float(stat.std(ddof=1) / math.sqrt(m) / df) if m > 1 else None,
           "rejected": k, "rate": k / m, "wilson68": wilson(k, m),
           "rate_at_0.05": float((p < 0.05).mean()),
           "quantile_1_minus_alpha": float(np.quantile(stat, 1 - SIGNIFICANCE)),
           "chi2_quantile_1_minus_alpha": float(stats.chi2.isf(SIGNIFICANCE, df)),
           "ks_p_vs_chi2": float(stats.kstest(stat, stats.chi2(df).cdf).pvalue)}
    if real is not None:
        out["real"] = real
        out["real_p_chi2"] = float(stats.chi2.sf(max(real, 0.0), df))
        out["real_p_bootstrap"] = float((1 + (stat >= real).sum()) / (1 + m))
    return out


def run(cfg, tag: str, n_iso: int, n_rot: int) -> dict:
    t0 = time.perf_counter()
    rd = real_data(cfg)
    st = rd["st"]
    work = st.work / "one_lambda"
    key = skey(st.q_max, rd["per"].shape[0], cfg["centres"], rd["truth"], SEED0)
    real = {}
    for cls in (ISO, AXIAL):
        real[cls.label] = cached(work / f"real_{cls.label}_{key}.json",
                                 lambda cls=cls: cross_check_3d(rd["corr"], rd["per"], np.eye(3), st.q_max, cls))
        lrt = real[cls.label]["consistency_lrt"]
        print(f"[{tag}] real gamma 0, {cls.label}: one-Lambda dd {lrt['delta_deviance']:.2f} on {lrt['df']} df, "
              f"p {lrt['p_value']:.3g}", flush=True)
    jobs = [(cls, kind, s) for cls, n in ((ISO, n_iso), (AXIAL, n_rot)) for s in range(n) for kind in NOISE]
    recs = {}
    with tqdm(jobs, desc="replicates", unit="fit", file=sys.stderr) as bar:
        for cls, kind, s in bar:
            bar.set_postfix_str(f"{cls.label} {kind} {s}")
            recs.setdefault((cls.label, kind), []).append(cached(
                work / f"rep_{cls.label}_{kind}_{s}_{key}.json", lambda: replicate(cls, kind, s, rd)))
    out = {"tag": tag, "config": cfg, "alpha": SIGNIFICANCE, "q_max": st.q_max,
           "n_response_packings": int(rd["per"].shape[0]), "n_corr_packings": int(rd["corr"].n_packings),
           "truth": rd["truth"], "truth_K_nu": rd["truth_params"], "unconverged_relaxations": rd["unconverged"],
           "response_per_packing_sd_over_mean_abs": float(np.median(rd["per"].std(0, ddof=1) / np.abs(rd["per"]).mean(0))),
           "real": {c: {k: v for k, v in r.items() if not k.startswith("L_")} for c, r in real.items()},
           "tests": {}}
    for (label, kind), rs in recs.items():
        lrt = [r["consistency_lrt"]["delta_deviance"] for r in rs]
        t = {"one_lambda": summary(lrt, rs[0]["consistency_lrt"]["df"],
                                   real[label]["consistency_lrt"]["delta_deviance"]),
             "time_s_mean": float(np.mean([r["time_s"] for r in rs]))}
        if label == AXIAL.label:
            ric = [r["response_iso_vs_class"]["chi2_iso"] - r["response_iso_vs_class"]["chi2_class"] for r in rs]
            rr = real[label]["response_iso_vs_class"]
            t["response_iso_vs_class"] = summary(ric, 5, rr["chi2_iso"] - rr["chi2_class"])
        out["tests"][f"{label}/{kind}"] = t
        o = t["one_lambda"]
        print(f"  {label:18s} {kind:9s}: one-Lambda mean/df {o['mean_over_df']:.2f}, p<{SIGNIFICANCE} "
              f"{o['rejected']}/{o['replicates']}, 99% quantile {o['quantile_1_minus_alpha']:.1f} "
              f"(chi2 {o['chi2_quantile_1_minus_alpha']:.1f}); real {o['real']:.2f}: bootstrap p "
              f"{o['real_p_bootstrap']:.3g} (chi2 p {o['real_p_chi2']:.3g})"
              + (f"; response iso vs class mean/df {t['response_iso_vs_class']['mean_over_df']:.2f}, "
                 f"real bootstrap p {t['response_iso_vs_class']['real_p_bootstrap']:.3g}"
                 if "response_iso_vs_class" in t else ""), flush=True)
    out["wall_s"] = time.perf_counter() - t0
    return out


def plot(out, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    labels = sorted({k.split("/")[0] for k in out["tests"]})
    fig, axes = plt.subplots(1, len(labels), figsize=(5.2 * len(labels), 4.2), squeeze=False)
    for ax, label in zip(axes[0], labels):
        for kind, c in zip(NOISE, ("C0", "C1", "C2")):
            t = out["tests"].get(f"{label}/{kind}")
            if t is None:
                continue
            o = t["one_lambda"]
            ax.axhline(o["quantile_1_minus_alpha"], color=c, ls=":", lw=1)
            ax.bar(NOISE.index(kind), o["mean_over_df"] * o["df"], color=c, alpha=0.6,
                   label=f"{kind}: mean {o['mean_over_df'] * o['df']:.1f}, p<{out['alpha']} "
                         f"{o['rejected']}/{o['replicates']}")
        o = next(iter(out["tests"][k]["one_lambda"] for k in out["tests"] if k.startswith(label + "/")))
        ax.axhline(o["df"], color="k", lw=1, label=f"df = {o['df']}")
        ax.axhline(o["chi2_quantile_1_minus_alpha"], color="k", ls="--", lw=1, label="chi2 99% quantile")
        ax.axhline(o["real"], color="C3", lw=2, label=f"real gamma 0: {o['real']:.1f}")
        ax.set_xticks(range(len(NOISE)), NOISE)
        ax.set_title(f"one-Lambda LRT, {label} (dotted: replicates' 99% quantile)", fontsize=9)
        ax.set_ylabel("delta deviance")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--replicates", type=int, default=40, help="replicates per noise model, isotropic test")
    ap.add_argument("--rotated", type=int, default=8, help="replicates per noise model, rotated hexagonal test")
    ap.add_argument("--replot", action="store_true")
    a = ap.parse_args(argv)
    if a.replicates < 2 or a.rotated < 0:
        ap.error("--replicates must be >= 2 and --rotated >= 0")
    name = "quick" if a.quick else "full"
    stem = OUT / ("bench_one_lambda_3d" + ("_quick" if a.quick else ""))
    if a.replot:
        plot(json.loads(stem.with_suffix(".json").read_text()), stem.with_suffix(".png"))
        return
    out = run(CONFIG[name], name, a.replicates, a.rotated)
    OUT.mkdir(exist_ok=True)
    write_json(stem.with_suffix(".json"), out)
    plot(out, stem.with_suffix(".png"))
    print(f"wrote {stem}.json/.png ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        print("interrupted: finished replicates are kept; rerun to resume", file=sys.stderr)
        sys.exit(130)
