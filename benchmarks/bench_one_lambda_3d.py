"""Calibration of the 3D one-Lambda test of the response cross-check.

    python benchmarks/bench_one_lambda_3d.py [--replicates 40] [--rotated 8] [--quick]
    python benchmarks/bench_one_lambda_3d.py --replot

The result files were made by (each run resumable; the last one only summarises):

    python benchmarks/bench_one_lambda_3d.py --replicates 100 --rotated 0
    python benchmarks/bench_one_lambda_3d.py --replicates 6 --rotated 4 --kinds known,estimated
    python benchmarks/bench_one_lambda_3d.py --replicates 6 --rotated 16 --kinds wild
    python benchmarks/bench_one_lambda_3d.py --replicates 100 --rotated 16 --cached-only
    python benchmarks/bench_one_lambda_3d.py --gamma 0.2 --rotated 12 --kinds wild
    python benchmarks/bench_one_lambda_3d.py --leave-one-out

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
    sectors and components and the real tails; errors estimated;
  - ``correlated``: Gaussian, full rank, each datum's s.d. the real one and the components of
    a sector correlated as the real data's pooled correlation (the normal components at
    +0.41); errors estimated.

``--gls``: the cross-check's response chi^2 with that pooled correlation
(:meth:`vctg_theory.fit.ResponseData.from_packings`) instead of independent errors -- the
real statistic and the replicates alike (results ``..._gls``).

Each replicate runs :func:`vctg_theory.fit.one_lambda_test` as the cross-check of
``bench_selection_shear3d.py`` runs it on the real data (the same pool: :data:`POOLS` is that
benchmark's ``CONFIG``, a test checks it).  Per
test (the isotropic class's one-Lambda test, 1 df, and the rotated hexagonal class's, with
its response-alone test isotropic vs rotated hexagonal) and noise model: the mean statistic
/ df, the rate of p < alpha with its Wilson interval, the empirical 1 - alpha quantile, and
the real statistic's bootstrap p-value ``(1 + #{replicates >= real}) / (1 + R)``.

Results: benchmarks/results/bench_one_lambda_3d[_quick].{json,png}.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats
from tqdm import tqdm

from vctg_sim.benchmarking import benchmark_parser, save_figure, write_result
from vctg_sim.ensemble.sheared_pool import load_pool, pool_responses, selection_key
from vctg_sim.observables.point_force_response import PointForceResponse
from vctg_sim.storage.jsoncache import cached_json
from vctg_theory.defaults import SIGNIFICANCE
from vctg_theory.fit import (
    ClassSpec,
    CorrelationData,
    FitError,
    ResponseData,
    ResponseTerm,
    fit_joint,
    model_correlation_data,
    one_lambda_test,
    synthetic_correlation_data,
)
from vctg_theory.fit.spec import iso_from_K_nu
from vctg_theory.moduli import moduli
from vctg_theory.stats import wilson_interval

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
WORK = HERE / "work"
#: the sheared 3D pool of bench_selection_shear3d.py (its CONFIG, checked equal by a test) and
#: its selection's candidates
POOLS = {
    "full": dict(
        dim=3,
        n=512,
        phi=0.69,
        pool=32,
        extra=64,
        gammas=(0.0, 0.05, 0.1, 0.2),
        d_gamma=0.01,
        packings=(8, 16, 32),
        response_packings=8,
        centres=2,
        response_gammas=(0.2, 0.0),
    ),
    "quick": dict(
        dim=3,
        n=256,
        phi=0.69,
        pool=4,
        extra=4,
        gammas=(0.0, 0.1),
        d_gamma=0.05,
        packings=(4,),
        response_packings=3,
        centres=1,
        response_gammas=(0.1,),
    ),
    "smoke": dict(
        dim=3,
        n=64,
        phi=0.69,
        pool=3,
        extra=3,
        gammas=(0.0, 0.05),
        d_gamma=0.05,
        packings=(3,),
        response_packings=3,
        centres=1,
        response_gammas=(0.05,),
    ),
}
CONFIG = POOLS
CLASSES = ("isotropic", "cubic", "hexagonal")
ROTATED = ("hexagonal",)
AXIAL = ClassSpec("hexagonal", 3, rotated=True)
cached = cached_json
skey = selection_key
wilson = wilson_interval


def prepare(cfg, tag: str, classes, rotated):
    """The pool of ``cfg`` under ``WORK`` and its fields (made or reused)."""
    return load_pool(cfg, WORK, tag, classes, rotated, SIGNIFICANCE)


def measured_response(st, cfg, g) -> tuple:
    """``(per [P, n_theta, n], unconverged relaxations)``: the pool's cached responses."""
    per, recs = pool_responses(st, g, cfg["response_packings"], cfg["centres"])
    return per, sum(r["unconverged"] for r in recs)


def cross_check_3d(corr, per_packing, cell, q_max, cls, sem=None, correlated=False) -> dict:
    """The one-Lambda test of ``bench_selection_shear3d.py``'s cross-check."""
    return one_lambda_test(
        corr,
        per_packing,
        PointForceResponse().protocol,
        cls,
        q_max=q_max,
        h=cell,
        correlated=correlated,
        sem=sem,
    )


ISO = ClassSpec("isotropic", 3)
NOISE = ("known", "estimated", "wild", "correlated")
SEED0 = 7100


def real_data(cfg, gamma: float = 0.0, correlated: bool = False) -> dict:
    """The real correlations and per-packing response at strain ``gamma``, and the null's
    truth with a sampler of synthetic correlations: at gamma = 0 the joint isotropic fit, the
    grid sampler's fields (its 12^3 lattice checked to be the real one); at gamma > 0 the joint
    rotated hexagonal fit of the real cross-check, fields on the sheared cell's own lattice
    (:func:`vctg_theory.fit.model_correlation_data`)."""
    st = prepare(cfg, "one-lambda calibration", CLASSES, ROTATED)
    per, bad = measured_response(st, cfg, gamma)
    q, F = st.fields[gamma]
    corr = CorrelationData.from_fields(q, F)
    pk = st.states[gamma][0]
    cell = pk.space if pk.cell is not None else np.eye(3)
    protocol = PointForceResponse().protocol
    resp = ResponseData.from_packings(per, 1.0, protocol, h=cell, correlated=correlated)
    gls = "gls_" if correlated else ""
    out = {
        "st": st,
        "correlated": correlated,
        "gamma": gamma,
        "per": per,
        "unconverged": bad,
        "corr": corr,
        "resp": resp,
        "cell": cell,
    }
    if gamma == 0.0:
        synth = synthetic_correlation_data(
            moduli("isotropic", 3),
            {"lam": 1.0, "mu": 1.0},
            grid=12,
            n_samples=1,
            q_max=st.q_max,
            seed=0,
        ).select(st.q_max)
        real_q = corr.select(st.q_max).q

        def rows(a):
            return a[np.lexsort(np.round(a, 9).T)]

        if real_q.shape != synth.q.shape or not np.allclose(rows(real_q), rows(synth.q), atol=1e-9):
            raise RuntimeError(
                "the synthetic lattice (grid 12, box 1) is not the real data's q lattice "
                f"({synth.q.shape[0]} vs {real_q.shape[0]} points)"
            )
        truth = fit_joint(corr, resp, ISO, q_max=st.q_max, profile=False)
        lam, mu = iso_from_K_nu(truth.params["K"], truth.params["nu"], 3)
        values = {"lam": float(lam), "mu": float(mu)}
        out.update(
            truth_spec=ISO,
            truth=values,
            truth_params={k: float(truth.params[k]) for k in ("K", "nu")},
            key=skey(st.q_max, per.shape[0], cfg["centres"], values, SEED0),
            prefix=gls,
            draw_corr=lambda seed: synthetic_correlation_data(
                moduli("isotropic", 3),
                values,
                grid=12,
                n_samples=corr.n_packings,
                q_max=st.q_max,
                seed=seed,
                keep_samples=False,
            ),
        )
    else:
        base = skey(st.q_max, per.shape[0], cfg["centres"], gamma, SEED0)
        xc = cached(
            st.work / "one_lambda" / f"real_{gls}g{gamma:.4f}_{AXIAL.label}_{base}.json",
            lambda: cross_check_3d(corr, per, cell, st.q_max, AXIAL, correlated=correlated),
        )
        tp = {k: float(v) for k, v in xc["params_joint"].items()}
        q_sel = corr.select(st.q_max).q
        out.update(
            truth_spec=AXIAL,
            truth=tp,
            truth_params=tp,
            real_xcheck=xc,
            key=skey(base, tp),
            prefix=f"{gls}g{gamma:.4f}_",
            draw_corr=lambda seed: model_correlation_data(
                AXIAL, tp, q_sel, corr.n_packings, seed, keep_samples=False
            ),
        )
    return out


def draw_response(kind: str, model, per, rng) -> tuple:
    """Per-packing synthetic response ``[P, n_theta, n]`` and the s.e. to fit with (None:
    estimate it over the packings)."""
    P = per.shape[0]
    s = per.std(0, ddof=1)
    if kind in ("known", "estimated"):
        draws = model[None] + s[None] * rng.standard_normal(per.shape)
        return draws, (s / math.sqrt(P) if kind == "known" else None)
    if kind == "correlated":
        # Gaussian, full rank, with the real data's pooled within-sector correlation
        R = ResponseData.from_packings(per, 1.0, PointForceResponse().protocol).component_corr
        noise = rng.standard_normal(per.shape) @ np.linalg.cholesky(R).T
        return model[None] + s[None] * noise, None
    if kind == "wild":
        r = per - per.mean(0, keepdims=True)
        signs = rng.choice((-1.0, 1.0), size=(P,) + (1,) * (per.ndim - 1))
        return model[None] + math.sqrt(P / (P - 1)) * signs * r, None
    raise ValueError(f"kind must be one of {NOISE}, got {kind!r}")


def replicate(cls: ClassSpec, kind: str, s: int, rd: dict) -> dict:
    st, per = rd["st"], rd["per"]
    # the same seed for every noise model: known and estimated see the same draws
    corr = rd["draw_corr"](SEED0 + s)
    model = ResponseTerm(rd["resp"]).model(rd["truth_spec"], rd["truth_params"])
    # its own stream: the field sampler draws from default_rng(seed), and the response noise
    # must not reuse those numbers (it made the two data sets agree: one-Lambda mean 0.02)
    draws, sem = draw_response(kind, model, per, np.random.default_rng([SEED0 + s, 1]))
    try:
        cc = cross_check_3d(
            corr, draws, rd["cell"], st.q_max, cls, sem=sem, correlated=rd["correlated"]
        )
    except FitError as e:  # kept (cached) and counted in the summary, not retried
        return {"seed": SEED0 + s, "failed": str(e)}
    return {
        "seed": SEED0 + s,
        "consistency_lrt": cc["consistency_lrt"],
        "response_iso_vs_class": cc["response_iso_vs_class"],
        "time_s": cc["time_s"],
    }


def summary(stat: np.ndarray, df: int, real: float | None) -> dict:
    stat = np.asarray(stat, float)
    p = stats.chi2.sf(np.maximum(stat, 0.0), df)
    k, m = int((p < SIGNIFICANCE).sum()), int(stat.size)
    out = {
        "replicates": m,
        "df": df,
        "values": stat.tolist(),
        "mean_over_df": float(stat.mean() / df),
        "mean_over_df_err": float(stat.std(ddof=1) / math.sqrt(m) / df) if m > 1 else None,
        "rejected": k,
        "rate": k / m,
        "wilson68": wilson(k, m),
        "rate_at_0.05": float((p < 0.05).mean()),
        "quantile_1_minus_alpha": float(np.quantile(stat, 1 - SIGNIFICANCE)),
        "chi2_quantile_1_minus_alpha": float(stats.chi2.isf(SIGNIFICANCE, df)),
        "ks_p_vs_chi2": float(stats.kstest(stat, stats.chi2(df).cdf).pvalue),
    }
    if real is not None:
        out["real"] = real
        out["real_p_chi2"] = float(stats.chi2.sf(max(real, 0.0), df))
        out["real_p_bootstrap"] = float((1 + (stat >= real).sum()) / (1 + m))
    return out


def run(
    cfg,
    tag: str,
    n_iso: int,
    n_rot: int,
    gamma: float = 0.0,
    kinds=NOISE,
    correlated: bool = False,
    cached_only: bool = False,
) -> dict:
    t0 = time.perf_counter()
    rd = real_data(cfg, gamma, correlated)
    st, key, pre = rd["st"], rd["key"], rd["prefix"]
    work = st.work / "one_lambda"
    real = {}
    # at gamma > 0 the isotropic class is rejected outright: only the rotated class's test
    classes = ((ISO, n_iso), (AXIAL, n_rot)) if gamma == 0.0 else ((AXIAL, n_rot),)
    for cls, _ in classes:
        real[cls.label] = (
            rd["real_xcheck"]
            if gamma != 0.0
            else cached(
                work / f"real_{pre}{cls.label}_{key}.json",
                lambda cls=cls: cross_check_3d(
                    rd["corr"], rd["per"], rd["cell"], st.q_max, cls, correlated=correlated
                ),
            )
        )
        lrt = real[cls.label]["consistency_lrt"]
        print(
            f"[{tag}] real gamma {gamma}, {cls.label}: one-Lambda dd {lrt['delta_deviance']:.2f} "
            f"on {lrt['df']} df, "
            f"p {lrt['p_value']:.3g}",
            flush=True,
        )
    jobs = [(cls, kind, s) for cls, n in classes for s in range(n) for kind in kinds]
    recs = {}
    with tqdm(jobs, desc="replicates", unit="fit", file=sys.stderr) as bar:
        for cls, kind, s in bar:
            bar.set_postfix_str(f"{cls.label} {kind} {s}")
            path = work / f"rep_{pre}{cls.label}_{kind}_{s}_{key}.json"
            if cached_only and not path.exists():
                continue
            recs.setdefault((cls.label, kind), []).append(
                cached(path, lambda cls=cls, kind=kind, s=s: replicate(cls, kind, s, rd))
            )
    out = {
        "tag": tag,
        "gamma": gamma,
        "response_errors": "within-sector correlation pooled" if correlated else "independent",
        "config": cfg,
        "alpha": SIGNIFICANCE,
        "q_max": st.q_max,
        "n_response_packings": int(rd["per"].shape[0]),
        "n_corr_packings": int(rd["corr"].n_packings),
        "truth": rd["truth"],
        "truth_K_nu": rd["truth_params"],
        "unconverged_relaxations": rd["unconverged"],
        "response_per_packing_sd_over_mean_abs": float(
            np.median(rd["per"].std(0, ddof=1) / np.abs(rd["per"]).mean(0))
        ),
        "real": {
            c: {k: v for k, v in r.items() if not k.startswith("L_")} for c, r in real.items()
        },
        "tests": {},
    }
    for (label, kind), all_rs in recs.items():
        rs = [r for r in all_rs if "failed" not in r]
        failed = [r["failed"] for r in all_rs if "failed" in r]
        lrt = [r["consistency_lrt"]["delta_deviance"] for r in rs]
        t = {
            "one_lambda": summary(
                lrt,
                rs[0]["consistency_lrt"]["df"],
                real[label]["consistency_lrt"]["delta_deviance"],
            ),
            "time_s_mean": float(np.mean([r["time_s"] for r in rs])),
            "failed": len(failed),
            "failures": failed,
        }
        if label == AXIAL.label:
            ric = [
                r["response_iso_vs_class"]["chi2_iso"] - r["response_iso_vs_class"]["chi2_class"]
                for r in rs
            ]
            rr = real[label]["response_iso_vs_class"]
            t["response_iso_vs_class"] = summary(ric, 5, rr["chi2_iso"] - rr["chi2_class"])
        out["tests"][f"{label}/{kind}"] = t
        o = t["one_lambda"]
        print(
            f"  {label:18s} {kind:9s}: one-Lambda mean/df {o['mean_over_df']:.2f}, "
            f"p<{SIGNIFICANCE} "
            f"{o['rejected']}/{o['replicates']}, 99% quantile {o['quantile_1_minus_alpha']:.1f} "
            f"(chi2 {o['chi2_quantile_1_minus_alpha']:.1f}); real {o['real']:.2f}: bootstrap p "
            f"{o['real_p_bootstrap']:.3g} (chi2 p {o['real_p_chi2']:.3g}); {t['failed']} replicate "
            "fits failed"
            + (
                "; response iso vs class mean/df "
                f"{t['response_iso_vs_class']['mean_over_df']:.2f}, "
                f"real bootstrap p {t['response_iso_vs_class']['real_p_bootstrap']:.3g}"
                if "response_iso_vs_class" in t
                else ""
            ),
            flush=True,
        )
    out["wall_s"] = time.perf_counter() - t0
    return out


def leave_one_out(cfg, gamma: float = 0.0) -> dict:
    """The real one-Lambda test of the rotated hexagonal class with each response packing
    left out in turn (the correlations keep every packing), beside each packing's share of
    the response's residual energy ``sum_i z_ki^2`` (``z`` its deviation from the mean over
    the s.d. over packings; ``1 / P`` each if no packing stands out)."""
    rd = real_data(cfg, gamma)
    st, per = rd["st"], rd["per"]
    z = ((per - per.mean(0)) / per.std(0, ddof=1)).reshape(per.shape[0], -1)
    share = (z**2).sum(1) / (z**2).sum()
    key = skey(st.q_max, per.shape[0], cfg["centres"], gamma, "loo")
    rows = []
    for k in tqdm(range(per.shape[0]), desc="leave one out", unit="fit", file=sys.stderr):
        keep = np.delete(np.arange(per.shape[0]), k)
        cc = cached(
            st.work / "one_lambda" / f"loo_g{gamma:.4f}_{k}_{key}.json",
            lambda keep=keep: cross_check_3d(rd["corr"], per[keep], rd["cell"], st.q_max, AXIAL),
        )
        lrt = cc["consistency_lrt"]
        rows.append(
            {
                "left_out": k,
                "energy_share": float(share[k]),
                "delta_deviance": lrt["delta_deviance"],
                "df": lrt["df"],
                "p_value": lrt["p_value"],
                "response_iso_vs_class_p": cc["response_iso_vs_class"]["p_value"],
                "time_s": cc["time_s"],
            }
        )
        print(
            f"  gamma {gamma}: without packing {k} (energy share {share[k]:.3f}): one-Lambda dd "
            f"{lrt['delta_deviance']:.2f}, p {lrt['p_value']:.3g}",
            flush=True,
        )
    return {"gamma": gamma, "n_response_packings": int(per.shape[0]), "rows": rows}


def plot(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = sorted({k.split("/")[0] for k in out["tests"]})
    fig, axes = plt.subplots(1, len(labels), figsize=(5.2 * len(labels), 4.2), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, label in zip(axes[0], labels, strict=False):
        kinds = [k for k in NOISE if f"{label}/{k}" in out["tests"]]
        for x, kind in enumerate(kinds):
            o = out["tests"][f"{label}/{kind}"]["one_lambda"]
            v = np.asarray(o["values"])
            c = f"C{NOISE.index(kind)}"
            ax.scatter(
                x + 0.15 * rng.standard_normal(v.size),
                v,
                s=10,
                color=c,
                alpha=0.6,
                label=f"{kind}: mean {v.mean():.1f}, p<{out['alpha']} "
                f"{o['rejected']}/{o['replicates']}",
            )
            ax.hlines(v.mean(), x - 0.35, x + 0.35, color=c, lw=2)
        o = out["tests"][f"{label}/{kinds[0]}"]["one_lambda"]
        ax.axhline(o["df"], color="k", lw=1, label=f"df = {o['df']}")
        ax.axhline(
            o["chi2_quantile_1_minus_alpha"],
            color="k",
            ls="--",
            lw=1,
            label=f"chi2 {100 * (1 - out['alpha']):.0f} % quantile",
        )
        ax.axhline(
            o["real"],
            color="C3",
            lw=2,
            label=f"real data, gamma {out.get('gamma', 0.0)}: {o['real']:.1f}",
        )
        ax.set_xticks(range(len(kinds)), kinds)
        ax.set_yscale("symlog", linthresh=1.0)
        top = max(
            [o["real"], o["chi2_quantile_1_minus_alpha"]]
            + [max(out["tests"][f"{label}/{k}"]["one_lambda"]["values"]) for k in kinds]
        )
        ax.set_ylim(-0.2, 1.6 * top)
        ax.set_title(f"one-Lambda LRT under its null, {label} (bar: mean)", fontsize=9)
        ax.set_ylabel("delta deviance (replicates)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None):
    global OUT, WORK
    ap = benchmark_parser(__doc__, OUT, WORK)
    ap.add_argument(
        "--replicates", type=int, default=40, help="replicates per noise model, isotropic test"
    )
    ap.add_argument(
        "--rotated", type=int, default=8, help="replicates per noise model, rotated hexagonal test"
    )
    ap.add_argument(
        "--gamma",
        type=float,
        default=0.0,
        help="strain of the real data (one of the benchmark's response_gammas); > 0: the "
        "rotated hexagonal test only, its null the joint rotated hexagonal fit",
    )
    ap.add_argument(
        "--kinds", default=",".join(NOISE), help=f"noise models, comma-separated, of {NOISE}"
    )
    ap.add_argument(
        "--gls",
        action="store_true",
        help="the response chi^2 with the pooled component correlation",
    )
    ap.add_argument(
        "--leave-one-out",
        action="store_true",
        help="the real rotated hexagonal test with each response packing left out in turn",
    )
    ap.add_argument(
        "--cached-only",
        action="store_true",
        help="summarise the replicates already computed (up to the counts given), run none",
    )
    a = ap.parse_args(argv)
    OUT, WORK = a.out, a.work
    if a.quick and a.smoke:  # every code path, the fewest fits: two replicates, one noise model
        a.replicates, a.rotated, a.kinds = 2, 2, "wild"
    kinds = tuple(k for k in a.kinds.split(",") if k)
    if a.replicates < 2 or a.rotated < 0:
        ap.error("--replicates must be >= 2 and --rotated >= 0")
    if not kinds or any(k not in NOISE for k in kinds):
        ap.error(f"--kinds must be a comma-separated subset of {NOISE}, got {a.kinds!r}")
    name = ("smoke" if a.smoke else "quick") if a.quick else "full"
    if a.gamma not in CONFIG[name]["gammas"]:
        ap.error(f"--gamma must be one of {CONFIG[name]['gammas']}, got {a.gamma}")
    if a.gamma != 0.0 and a.rotated < 2:
        ap.error("--gamma > 0 tests the rotated class only: give --rotated >= 2")
    stem = OUT / (
        "bench_one_lambda_3d"
        + ("_quick" if a.quick else "")
        + (f"_g{a.gamma:.4f}" if a.gamma else "")
        + ("_gls" if a.gls else "")
    )
    if a.leave_one_out:
        loo = leave_one_out(CONFIG[name], a.gamma)
        name_loo = stem.name.replace("bench_one_lambda_3d", "bench_one_lambda_3d_loo")
        write_result(stem.parent / (name_loo + ".json"), loo, __file__, a)
        return
    if a.replot:
        plot(json.loads(Path(f"{stem}.json").read_text()), Path(f"{stem}.png"))
        return
    out = run(CONFIG[name], name, a.replicates, a.rotated, a.gamma, kinds, a.gls, a.cached_only)
    # not with_suffix: the strain's decimal point in the name would be taken for one
    write_result(Path(f"{stem}.json"), out, __file__, a)
    plot(out, Path(f"{stem}.png"))
    print(f"wrote {stem}.json/.png ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        print("interrupted: finished replicates are kept; rerun to resume", file=sys.stderr)
        sys.exit(130)
