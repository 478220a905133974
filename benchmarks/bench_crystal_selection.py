"""Class selection with a known answer: near-crystals, the crossover to amorphous, and the
emergent against the mechanical anisotropy of the same packings.

    python benchmarks/bench_crystal_selection.py [--quick] [--replot]

Packings: :func:`vctg_sim.packing.crystal.jam_crystal` -- 2D ``triangular`` (expected class
isotropic) and ``square_binary`` (square), 3D ``fcc`` and ``bcc`` (cubic) -- at a fixed
compression, with size polydispersity ``delta`` (the relative standard deviation of the
radii) from a near-perfect crystal towards the amorphous regime.  For every lattice and
``delta``, ``ensembles`` disjoint ensembles of ``packings`` packings (packing ``k`` of the
point: seed ``packing_seed(SEED, k)``); fits and records are cached per ensemble under
``benchmarks/work/crystal_selection/`` (a rerun fits nothing it has).

Per ensemble:

a. **Selection** (:func:`vctg_theory.fit.selection_record`, the scene's ``q_max`` rule and
   significance): 2D candidates isotropic, square, rectangular and the rotated square and
   rectangular classes; 3D isotropic, cubic, tetragonal, hexagonal (no rotated class: the
   lattice axes are the cell's).  The selection is *correct* when it returns the lattice's
   class; a *false class* is any other.  Rates over ensembles with Wilson 68 % intervals.
b. **Evidence against isotropic**: the likelihood-ratio test of isotropic against the
   square (2D) / cubic (3D) class (its deviance difference and p-value), and the
   goodness of fit (deviance per degree of freedom, p-value) of that class and of the
   isotropic one.
c. **Anisotropy, emergent and mechanical, in one measure per dimension**:

   * 2D: the four-fold harmonic of the uniaxial compliance ``S(psi) = (m m) : Lambda :
     (m m)`` of the fitted square class (:func:`vctg_theory.fit.anisotropy.
     compliance_harmonics`: gauge invariant, what 2D correlations determine), signed
     along the lattice axes: ``a4c = a4 cos 4 psi4`` (the ``cos 4 psi`` coefficient of
     ``S / S_0``; > 0: compliant along the axes); beside it the same coefficient of
     ``S_mech(psi) = (m m) : C^-1 : (m m)``.  Isotropic: 0.
   * 3D: the Zener ratio ``A = 2 T_xyxy / (T_xxxx - T_xxyy)`` (cubic averages over the
     three axes) of the fitted cubic ``Lambda^-1`` (modulus-like; 3D correlations fix all
     of it) and of ``C``.  Isotropic: ``A = 1``.

   ``C`` is the ``stress_response`` tensor of :class:`vctg_sim.mechanics.ElasticModuli`
   (``d tau_ij / d eps_kl`` of the Cauchy stress after re-minimisation, the convention of
   the stress-response moduli), its Mandel form symmetrised, averaged over the packings of
   an ensemble (the emergent tensor is one per ensemble too; the mean of per-packing
   ratios is kept beside it).  Errors: the standard error over ensembles, for both.
d. **Emergent against mechanical, isotropic parts**: the isotropic fit's ``K`` over the
   squared mean pressure ``K / P^2`` (dimensionless), its ``nu`` (3D; in 2D correlations
   do not identify ``nu``), against the isotropic projection of ``C`` (bulk ``B``, shear
   ``G``, ``G / B`` and the paper's ``nu`` of the mechanical Lame constants).
e. **Orientation** (2D ``square_binary`` at the ``rotated_deltas``): each ensemble's
   lattice and cell rotated by an angle drawn from the ensemble's seed (uniform on
   ``[0, pi/2)``, the square lattice's period); the rotated square class's fitted
   ``theta0`` against the true angle modulo ``pi/4`` (a 2D square tensor turned by
   ``pi/4`` is again a square tensor, its two shear stiffnesses exchanged, so the class's
   axes are defined modulo ``pi/4``), in units of its fit error; and the axis ``psi4`` of
   the emergent compliance's four-fold harmonic (defined modulo ``pi/2``) against that of
   the Hessian tensor of the same rotated packings.

Every ``delta`` of a lattice uses the same packing seeds, so the same random numbers: at
small ``delta`` (linear response of the crystal to its size disorder) the stress
fluctuations are proportional to ``delta`` and two such points give the same normalised
fits, ``K`` scaling as ``delta^2``.

   3D (``fcc``, ``bcc`` at the same ``rotated_deltas``): lattice and cell rotated by a
   rotation drawn uniformly on SO(3) per ensemble; the rotated cubic class's fitted
   orientation against it by the misorientation angle modulo the 24 rotations of the cube
   (:func:`vctg_sim.scene.crystal.orientation_difference`), against the fit's rotation
   error (the Euler angles' covariance carried to the small rotation vector by the delta
   method; rms rotation angle), once from the fit layer's own starts
   (:func:`vctg_theory.fit.anisotropy.fit_rotated`), once from ``MULTI_STARTS``
   orientations drawn uniformly on SO(3), and the lower deviance of the two.
f. **Amorphous at matched pressure**: bidisperse amorphous packings
   (:func:`vctg_sim.packing.jammed.jam`, the same ``N`` as the matched crystal) at the
   packing fraction whose pressure matches the mean pressure of a crystal point (2D:
   ``square_binary``, 3D: ``fcc``, at ``delta = 0.05``; the fraction found by secant steps
   on one packing, ``P ~ phi - phi_J``), through the same selection and measures: the
   amorphous side of emergent against mechanical.

The stress correlations of the same crystals at linear order in their disorder (the
disorder-perturbation expansion, :func:`vctg_sim.mechanics.linear_disorder_response`)
against the measured ones: ``bench_crystal_linear.py``.

Writes ``benchmarks/results/bench_crystal_selection[_quick].json``, ``.png`` and ``.md``
(the tables of the results page).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from vctg_sim.benchmarking import benchmark_parser, read_result, save_figure, write_result
from vctg_sim.ensemble.jammed_ensemble import packing_seed
from vctg_sim.ensemble.sheared_pool import fields_of
from vctg_sim.mechanics.elastic_moduli import ElasticModuli, mandel_matrix
from vctg_sim.packing.crystal import LATTICES, jam_crystal, random_rotation
from vctg_sim.packing.jammed import PHI_J, jam
from vctg_sim.scene.crystal import orientation_difference
from vctg_sim.scene.schema import default_q_max
from vctg_sim.storage.jsoncache import cached_json, jsonable
from vctg_theory.defaults import SIGNIFICANCE
from vctg_theory.fileio import atomic_write_text
from vctg_theory.fit import (
    ClassSpec,
    CorrelationData,
    FitError,
    fit_correlations,
    selection_record,
)
from vctg_theory.fit.anisotropy import compliance_harmonics, fit_rotated, harmonics_with_errors
from vctg_theory.stats import binomial_rate, mean_sem_scalar

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
WORK = HERE / "work" / "crystal_selection"
SEED = 0
#: the class whose fit measures the anisotropy (and is tested against isotropic) per dim: the
#: smallest class with the lattices' four-fold (2D) / cubic (3D) symmetry
ANISOTROPY_CLASS = {2: "square", 3: "cubic"}
CANDIDATES = {
    2: (("isotropic", "square", "rectangular"), ("square", "rectangular")),
    3: (("isotropic", "cubic", "tetragonal", "hexagonal"), ()),
}
#: the compression of every lattice (well above contact closing: rigid at every delta)
LATTICE_SETUP = {
    "triangular": dict(cells=(16, 9), phi=0.95),
    "square_binary": dict(cells=16, phi=0.96),
    "fcc": dict(cells=5, phi=0.78),
    "bcc": dict(cells=6, phi=0.77),
}
CONFIG = {
    "full": dict(
        lattices=("triangular", "square_binary", "fcc", "bcc"),
        deltas=(0.005, 0.01, 0.02, 0.05, 0.1, 0.15, 0.2),
        ensembles={2: 12, 3: 8},
        packings={2: 8, 3: 6},
        rotated_deltas=(0.01, 0.05),
        rotated_ensembles=8,
        amorphous={2: ("square_binary", 0.05), 3: ("fcc", 0.05)},
        setup=LATTICE_SETUP,
    ),
    "quick": dict(
        lattices=("triangular", "square_binary", "fcc", "bcc"),
        deltas=(0.01, 0.05, 0.2),
        ensembles={2: 4, 3: 3},
        packings={2: 6, 3: 4},
        rotated_deltas=(0.05,),
        rotated_ensembles=3,
        amorphous={2: ("square_binary", 0.05), 3: ("fcc", 0.05)},
        setup=LATTICE_SETUP,
    ),
    "smoke": dict(
        lattices=("square_binary", "fcc"),
        deltas=(0.05,),
        ensembles={2: 2, 3: 2},
        packings={2: 3, 3: 3},
        rotated_deltas=(0.05,),
        rotated_ensembles=1,
        amorphous={3: ("fcc", 0.05)},
        setup={
            "square_binary": dict(cells=8, phi=0.96),
            "fcc": dict(cells=3, phi=0.78),
        },
    ),
}


# --------------------------------------------------------------------- tensor measures
def mechanical_a4(T: np.ndarray) -> dict:
    """``{a4, psi4}`` of ``S(psi) = (m m) : C^-1 : (m m)`` for a 2D elastic tensor
    ``T [2, 2, 2, 2]`` (its Mandel form symmetrised), by the harmonics of
    :func:`vctg_theory.fit.anisotropy.compliance_harmonics`."""
    M = mandel_matrix(T)
    Minv = np.linalg.inv(0.5 * (M + M.T))
    psi = np.arange(256) * (np.pi / 256)
    c, s = np.cos(psi), np.sin(psi)
    v = np.stack([c * c, s * s, math.sqrt(2.0) * c * s], -1)  # Mandel vector of m m
    S = np.einsum("pa,ab,pb->p", v, Minv, v)
    h = np.fft.rfft(S) / S.size
    return {
        "a4": float(2 * abs(h[2]) / h[0].real),
        "a4c": float(2 * h[2].real / h[0].real),
        "psi4": float(np.mod(-np.angle(h[2]) / 4 + np.pi / 4, np.pi / 2) - np.pi / 4),
    }


def zener_ratio(T: np.ndarray) -> float:
    """``2 T_xyxy / (T_xxxx - T_xxyy)`` of a 3D rank-4 tensor, each averaged over the
    three cubic axes (1 for an isotropic tensor)."""
    shear = np.mean([T[0, 1, 0, 1], T[0, 2, 0, 2], T[1, 2, 1, 2]])
    normal = np.mean([T[0, 0, 0, 0], T[1, 1, 1, 1], T[2, 2, 2, 2]])
    off = np.mean([T[0, 0, 1, 1], T[0, 0, 2, 2], T[1, 1, 2, 2]])
    return float(2.0 * shear / (normal - off))


def voigt_to_tensor(L: np.ndarray) -> np.ndarray:
    """Rank-4 tensor ``[d, d, d, d]`` of a Voigt matrix ``L_ab = T_ijkl R_b`` (the
    conventions page: tensor components, no engineering factor; ``R_b = 2`` for shear)."""
    n = L.shape[0]
    d = 2 if n == 3 else 3
    pairs = [(0, 0), (1, 1), (0, 1)] if d == 2 else [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
    R = np.array([1.0 if i == j else 2.0 for i, j in pairs])
    T = np.zeros((d,) * 4)
    for a, (i, j) in enumerate(pairs):
        for b, (k, l) in enumerate(pairs):
            v = L[a, b] / R[b]
            for ii, jj in {(i, j), (j, i)}:
                for kk, ll in {(k, l), (l, k)}:
                    T[ii, jj, kk, ll] = v
    return T


# ----------------------------------------------------------------------------- records
def ensemble_packings(lattice: str, setup: dict, delta: float, seeds, rotation=None):
    return [
        jam_crystal(lattice, setup["cells"], setup["phi"], delta=delta, seed=s, rotation=rotation)
        for s in seeds
    ]


def mechanical_record(packings) -> dict:
    """Per-packing mechanical numbers (Hessian ``stress_response`` tensor) and their means."""
    rows, tensors = [], []
    for p in packings:
        em = ElasticModuli().compute(p)
        T = em.stress_response
        tensors.append(T)
        iso = em.isotropic("stress_response")
        row = {
            "pressure": float(p.pressure),
            "B": float(iso.bulk),
            "G": float(iso.shear),
            "G_over_B": float(iso.shear_over_bulk),
            "nu": float(iso.nu_paper),
            "cell_stable": bool(np.all(em.cell_eigenvalues > 0)),
            "z": float(p.z),
        }
        if p.dim == 2:
            row.update(mechanical_a4(T))
        else:
            row["zener"] = zener_ratio(T)
        rows.append(row)
    out = {"rows": rows}
    for k in rows[0]:
        if k != "cell_stable":
            out[k], out[f"{k}_sem"] = mean_sem_scalar([r[k] for r in rows])
    out["cell_stable_fraction"] = float(np.mean([r["cell_stable"] for r in rows]))
    T_mean = np.mean(tensors, axis=0)
    if packings[0].dim == 2:
        out["mean_tensor"] = mechanical_a4(T_mean)
    else:
        out["mean_tensor"] = {"zener": zener_ratio(T_mean)}
    return out


def emergent_record(data: CorrelationData, q_max: float, expected: str, dim: int) -> dict:
    """Selection, evidence against isotropic, anisotropy of the lattice's class, and the
    isotropic fit of one ensemble's correlations."""
    classes, rotated = CANDIDATES[dim]
    aniso = ANISOTROPY_CLASS[dim]
    sel = selection_record(data, q_max, classes, rotated, SIGNIFICANCE)
    test = next((t for t in sel["lrt"] if t["small"] == "isotropic" and t["large"] == aniso), None)
    fit = fit_correlations(data, aniso, q_max=q_max)
    iso = fit_correlations(data, "isotropic", q_max=q_max)

    def gof(f):
        return {
            "deviance_per_dof": f.deviance_corrected / f.dof if f.dof > 0 else None,
            "dof": f.dof,
            "p_value": f.gof_p_value,
        }

    rec = {
        "chosen": sel["chosen"],
        "expected": expected,
        "chosen_by": sel["chosen_by"],
        "p_iso_vs_aniso": None if test is None else test["p_value"],
        "delta_deviance_iso_vs_aniso": None if test is None else test["delta_deviance"],
        "gof_aniso": gof(fit),
        "gof_iso": gof(iso),
        "fit_success": bool(fit.success),
        "K_iso": float(iso.params["K"]),
        "nu_iso": float(iso.params["nu"]) if dim == 3 else None,
        "n_q": int(data.q.shape[0]),
        "select_s": sel["time_s"],
    }
    if dim == 2:
        h = harmonics_with_errors(fit)
        rec.update(a4=h["a4"], a4_err=h["a4_err"], psi4=h["psi4"], psi4_err=h["psi4_err"])
        rec["a4c"] = h["a4"] * math.cos(4 * h["psi4"])
    else:
        rec["zener"] = zener_ratio(voigt_to_tensor(fit.spec.voigt_matrix(dict(fit.params))))
    return rec


def ensemble_record(pk: list, used: list, seeds: list, t_jam: float, expected: str, dim: int):
    """One ensemble's record: :func:`emergent_record` of the correlations of the packings
    ``used`` (of the jammed ``pk``) and their :func:`mechanical_record`, with the ensemble's
    bookkeeping (seeds, the packings not converged or unjammed, jamming time, iterations)."""
    q_max = default_q_max(pk[0].n, dim)
    q, fields = fields_of(used, q_max)
    rec = emergent_record(CorrelationData.from_fields(q, fields), q_max, expected, dim)
    rec.update(
        n=pk[0].n,
        seeds=seeds,
        q_max=q_max,
        not_converged_or_unjammed=[p.seed for p in pk if not (p.converged and p.jammed)],
        jam_s=t_jam,
        n_iter_mean=float(np.mean([p.n_iter for p in pk])),
        mechanical=mechanical_record(used),
    )
    return rec


def point_record(cfg: dict, lattice: str, delta: float, work: Path) -> dict:
    """Every ensemble of one (lattice, delta) point, cached per ensemble."""
    lat = LATTICES[lattice]
    dim, setup = lat.dim, cfg["setup"][lattice]
    m, P = cfg["ensembles"][dim], cfg["packings"][dim]
    recs = []
    for e in range(m):
        seeds = [packing_seed(SEED, e * P + k) for k in range(P)]
        path = (
            work / f"{lattice}_c{_cells_tag(setup)}_phi{setup['phi']:g}_d{delta:g}_e{e}_P{P}.json"
        )

        def compute(seeds=seeds):
            t = time.perf_counter()
            pk = ensemble_packings(lattice, setup, delta, seeds)
            t_jam = time.perf_counter() - t
            return ensemble_record(pk, pk, seeds, t_jam, lat.expected_class, dim)

        recs.append(cached_json(path, compute))
        print(
            f"  {lattice:13s} delta {delta:<6g} ensemble {e + 1}/{m}: {recs[-1]['chosen']}",
            file=sys.stderr,
            flush=True,
        )
    return summarise_point(recs, lat.expected_class, dim)


def _cells_tag(setup: dict) -> str:
    c = setup["cells"]
    return "x".join(str(v) for v in c) if isinstance(c, (tuple, list)) else str(c)


def summarise_point(recs: list, expected: str, dim: int) -> dict:
    chosen = [r["chosen"] for r in recs]
    k_ok = sum(c == expected for c in chosen)
    out = {
        "ensembles": len(recs),
        "chosen": {c: chosen.count(c) for c in sorted(set(chosen))},
        "correct": {"count": k_ok, **binomial_rate(k_ok, len(recs))},
        "false_class": {"count": len(recs) - k_ok, **binomial_rate(len(recs) - k_ok, len(recs))},
        "records": recs,
    }
    p = [r["p_iso_vs_aniso"] for r in recs if r["p_iso_vs_aniso"] is not None]
    out["log10_p_iso_median"] = float(np.median(np.log10(np.maximum(p, 1e-300)))) if p else None
    gd = [r["gof_aniso"]["deviance_per_dof"] for r in recs]
    out["aniso_deviance_per_dof_median"] = float(np.median([g for g in gd if g is not None]))
    key = "a4c" if dim == 2 else "zener"
    out[f"emergent_{key}"], out[f"emergent_{key}_sem"] = mean_sem_scalar([r[key] for r in recs])
    mech = [r["mechanical"]["mean_tensor"][key] for r in recs]
    out[f"mechanical_{key}"], out[f"mechanical_{key}_sem"] = mean_sem_scalar(mech)
    per = [r["mechanical"][key] for r in recs]
    out[f"mechanical_{key}_per_packing"], _ = mean_sem_scalar(per)
    out[f"{key}_difference_sigma"] = _difference_sigma(
        out[f"emergent_{key}"],
        out[f"emergent_{key}_sem"],
        out[f"mechanical_{key}"],
        out[f"mechanical_{key}_sem"],
    )
    if dim == 2:
        out["emergent_psi4"] = float(np.median([r["psi4"] for r in recs]))
        out["mechanical_psi4"] = float(np.median([r["mechanical"]["psi4"] for r in recs]))
    P = np.array([r["mechanical"]["pressure"] for r in recs])
    K = np.array([r["K_iso"] for r in recs])
    out["K_over_P2"], out["K_over_P2_sem"] = mean_sem_scalar(K / P**2)
    for k in ("pressure", "G_over_B", "nu", "B", "G"):
        out[f"mechanical_{k}"], out[f"mechanical_{k}_sem"] = mean_sem_scalar(
            [r["mechanical"][k] for r in recs]
        )
    if dim == 3:
        out["emergent_nu"], out["emergent_nu_sem"] = mean_sem_scalar([r["nu_iso"] for r in recs])
    out["not_converged_or_unjammed"] = sum(len(r["not_converged_or_unjammed"]) for r in recs)
    return out


def matched_phi(dim: int, n: int, target: float, phi0: float, work: Path) -> dict:
    """The packing fraction of ``n``-grain amorphous packings whose pressure is ``target``:
    secant steps on one packing (seed ``packing_seed(SEED + 2, 0)``) of ``P ~ phi - phi_J``,
    to 2 % of ``target``; cached."""

    def compute():
        seed = packing_seed(SEED + 2, 0)
        phi, trail = float(phi0), []
        for _ in range(6):
            pk = jam(dim, n, phi=phi, seed=seed)
            trail.append({"phi": phi, "pressure": float(pk.pressure)})
            if abs(pk.pressure / target - 1.0) < 0.02:
                break
            phi = PHI_J[dim] + (phi - PHI_J[dim]) * target / pk.pressure
        return {
            "phi": phi if abs(trail[-1]["phi"] - phi) == 0 else trail[-1]["phi"],
            "trail": trail,
            "target_pressure": target,
        }

    return cached_json(work / f"amorphous_phi_d{dim}_n{n}_P{target:.6g}.json", compute)


def amorphous_point(cfg: dict, dim: int, lattice_points: dict, work: Path) -> dict:
    """Amorphous ensembles at the pressure of the crystal point ``cfg['amorphous'][dim]``."""
    lattice, delta = cfg["amorphous"][dim]
    pt = next(p for p in lattice_points[lattice] if p["delta"] == delta)
    n = pt["records"][0]["n"]
    found = matched_phi(dim, n, pt["mechanical_pressure"], cfg["setup"][lattice]["phi"], work)
    phi = found["phi"]
    m, P = cfg["ensembles"][dim], cfg["packings"][dim]
    recs = []
    for e in range(m):
        seeds = [packing_seed(SEED + 3, e * P + k) for k in range(P)]
        path = work / f"amorphous_d{dim}_n{n}_phi{phi:.6g}_e{e}_P{P}.json"

        def compute(seeds=seeds):
            t = time.perf_counter()
            pk = [jam(dim, n, phi=phi, seed=s) for s in seeds]
            t_jam = time.perf_counter() - t
            good = [p for p in pk if p.converged and p.jammed]
            return ensemble_record(pk, good, seeds, t_jam, "isotropic", dim)

        recs.append(cached_json(path, compute))
        print(
            f"  amorphous {dim}D phi {phi:.4f} ensemble {e + 1}/{m}: {recs[-1]['chosen']}",
            file=sys.stderr,
            flush=True,
        )
    out = summarise_point(recs, "isotropic", dim)
    out.update(
        dim=dim,
        n=n,
        phi=phi,
        matched_to={"lattice": lattice, "delta": delta},
        phi_search=found["trail"],
    )
    return out


def _difference_sigma(a, sa, b, sb):
    """``(a - b) / sqrt(sa^2 + sb^2)``, None without both errors."""
    if sa is None or sb is None or not (sa > 0 or sb > 0):
        return None
    return float((a - b) / math.hypot(sa, sb))


def orientation_point(cfg: dict, delta: float, work: Path) -> dict:
    """Rotated ``square_binary`` ensembles: fitted ``theta0`` against the true angle."""
    lattice, setup = "square_binary", cfg["setup"]["square_binary"]
    P, m = cfg["packings"][2], cfg["rotated_ensembles"]
    recs = []
    for e in range(m):
        rng = np.random.default_rng(np.random.SeedSequence(SEED, spawn_key=(10_000 + e,)))
        theta = float(rng.uniform(0.0, np.pi / 2))
        seeds = [packing_seed(SEED + 1, e * P + k) for k in range(P)]
        path = work / f"rotated_{lattice}_c{_cells_tag(setup)}_d{delta:g}_e{e}_P{P}.json"

        def compute(seeds=seeds, theta=theta):
            pk = ensemble_packings(lattice, setup, delta, seeds, rotation=theta)
            q_max = default_q_max(pk[0].n, 2)
            q, fields = fields_of(pk, q_max)
            data = CorrelationData.from_fields(q, fields)
            fit = fit_rotated(data, "square", q_max=q_max)
            err = fit.stderr.get("theta0") if fit.stderr else None
            h = compliance_harmonics(fit.spec, dict(fit.params))
            mech = mechanical_record(pk)
            return {
                "theta_true": theta,
                "theta0": float(fit.params["theta0"]),
                "theta0_err": None if err is None else float(err),
                "psi4": h["psi4"],
                "mechanical_psi4": mech["psi4"],
                "seeds": seeds,
            }

        r = cached_json(path, compute)
        d = _wrap(r["theta0"] - r["theta_true"], np.pi / 4)
        r["theta_error"] = d
        r["psi4_error_vs_mechanical"] = _wrap(r["psi4"] - r["mechanical_psi4"], np.pi / 2)
        r["theta_error_sigma"] = None if not r["theta0_err"] else abs(d) / r["theta0_err"]
        recs.append(r)
        print(
            f"  rotated square_binary delta {delta:g} ensemble {e + 1}/{m}: "
            f"theta {r['theta_true']:.3f} fitted {r['theta0']:.3f} (error {d:+.3f} rad)",
            file=sys.stderr,
            flush=True,
        )
    errs = np.array([r["theta_error"] for r in recs])
    sig = [r["theta_error_sigma"] for r in recs if r["theta_error_sigma"] is not None]
    psi = np.array([r["psi4_error_vs_mechanical"] for r in recs])
    return {
        "delta": delta,
        "records": recs,
        "psi4_rms_error_vs_mechanical_rad": float(np.sqrt(np.mean(psi**2))),
        "rms_error_rad": float(np.sqrt(np.mean(errs**2))),
        "max_error_rad": float(np.abs(errs).max()),
        "within_2_sigma": int(sum(s <= 2 for s in sig)),
        "with_error": len(sig),
    }


#: extra orientations (uniform on SO(3), seeded) tried by the multi-start 3D orientation fit
MULTI_STARTS = 8


def euler_zyz(R: np.ndarray) -> dict:
    """z-y-z Euler angles ``{alpha, beta, gamma}`` of a rotation ``R = Rz(alpha) Ry(beta)
    Rz(gamma)`` (the convention of the rotated 3D classes)."""
    beta = math.acos(max(-1.0, min(1.0, R[2, 2])))
    alpha = math.atan2(R[1, 2], R[0, 2])
    gamma = math.atan2(R[2, 1], -R[2, 0])
    return {"alpha": alpha, "beta": beta, "gamma": gamma}


def fit_rotated_multistart(data: CorrelationData, q_max: float, seed: int):
    """The rotated cubic class from the unrotated optimum at ``MULTI_STARTS`` random
    orientations; the fit of least deviance among them."""
    flat = fit_correlations(data, "cubic", q_max=q_max)
    rng = np.random.default_rng(seed)
    starts = [euler_zyz(random_rotation(3, rng)) for _ in range(MULTI_STARTS)]
    return fit_correlations(
        data,
        ClassSpec("cubic", 3, rotated=True),
        q_max=q_max,
        init=dict(flat.params),
        starts=starts,
    )


def rotation_error(fit) -> float | None:
    """rms angle (radians) of the small rotation ``omega`` with ``Q(p + dp) = Q(p) (1 +
    [omega]_x)``, from the covariance of the fit's Euler angles (delta method); None
    without a covariance."""
    cov, names = fit.covar, list(fit.covar_names)
    angles = [a for a in ("alpha", "beta", "gamma") if a in names]
    if cov is None or not angles:
        return None
    p = dict(fit.params)
    Q0 = fit.spec.Q(p)
    J = np.zeros((3, len(angles)))
    for j, a in enumerate(angles):
        h = 1e-6
        dQ = (fit.spec.Q({**p, a: p[a] + h}) - fit.spec.Q({**p, a: p[a] - h})) / (2 * h)
        W = Q0.T @ dQ  # antisymmetric: [omega]_x
        J[:, j] = [W[2, 1], W[0, 2], W[1, 0]]
    idx = [names.index(a) for a in angles]
    V = J @ np.asarray(cov)[np.ix_(idx, idx)] @ J.T
    return float(math.sqrt(max(np.trace(V), 0.0)))


def orientation_3d(cfg: dict, work: Path) -> list:
    return [
        orientation_point_3d(cfg, lat, d, work)
        for lat in cfg["lattices"]
        if LATTICES[lat].dim == 3
        for d in cfg["rotated_deltas"]
    ]


def orientation_point_3d(cfg: dict, lattice: str, delta: float, work: Path) -> dict:
    """Rotated cubic crystals: fitted orientation against the true one (see e.)."""
    setup = cfg["setup"][lattice]
    P, m = cfg["packings"][3], cfg["rotated_ensembles"]
    recs = []
    for e in range(m):
        rng = np.random.default_rng(np.random.SeedSequence(SEED, spawn_key=(20_000 + e,)))
        R = random_rotation(3, rng)
        seeds = [packing_seed(SEED + 1, e * P + k) for k in range(P)]
        path = work / f"rotated_{lattice}_c{_cells_tag(setup)}_d{delta:g}_e{e}_P{P}_m.json"

        def compute(seeds=seeds, R=R, e=e):
            pk = ensemble_packings(lattice, setup, delta, seeds, rotation=R)
            q_max = default_q_max(pk[0].n, 3)
            q, fields = fields_of(pk, q_max)
            data = CorrelationData.from_fields(q, fields)
            out = {"rotation_true": R.tolist(), "seeds": seeds}
            try:
                fit = fit_rotated(data, "cubic", q_max=q_max)
            except FitError as exc:  # a failed fit is a result: counted, never dropped
                out["fit_failed"] = str(exc)
            else:
                Q = fit.spec.Q(dict(fit.params))
                out.update(
                    Q_fit=Q.tolist(),
                    misorientation_rad=orientation_difference("cubic", 3, Q, R),
                    rotation_error_rad=rotation_error(fit),
                    deviance=float(fit.deviance),
                )
            try:
                multi = fit_rotated_multistart(data, q_max, seed=30_000 + e)
            except FitError as exc:
                out["multistart"] = {"fit_failed": str(exc)}
            else:
                Q = multi.spec.Q(dict(multi.params))
                out["multistart"] = {
                    "Q_fit": Q.tolist(),
                    "misorientation_rad": orientation_difference("cubic", 3, Q, R),
                    "rotation_error_rad": rotation_error(multi),
                    "deviance": float(multi.deviance),
                }
            return out

        r = cached_json(path, compute)
        if "fit_failed" in r:
            recs.append(r)
            print(
                f"  rotated {lattice} delta {delta:g} ensemble {e + 1}/{m}: fit failed "
                f"({r['fit_failed']})",
                file=sys.stderr,
                flush=True,
            )
            continue
        err = r["rotation_error_rad"]
        r["misorientation_sigma"] = None if not err else r["misorientation_rad"] / err
        recs.append(r)
        print(
            f"  rotated {lattice} delta {delta:g} ensemble {e + 1}/{m}: misorientation "
            f"{r['misorientation_rad']:.4f} rad (fit error "
            f"{'none' if err is None else f'{err:.4f}'})",
            file=sys.stderr,
            flush=True,
        )
    for r in recs:
        cands = [c for c in (r, r["multistart"]) if "fit_failed" not in c]
        keys = ("Q_fit", "misorientation_rad", "rotation_error_rad", "deviance")
        best = min(cands, key=lambda c: c["deviance"]) if cands else None
        r["best"] = {k: best[k] for k in keys} if best else {"fit_failed": "both"}
    own = _misorientation_summary([r for r in recs if "fit_failed" not in r], len(recs))
    return {
        "lattice": lattice,
        "delta": delta,
        "records": recs,
        "fits_failed": own.pop("fits_failed"),
        "best": _misorientation_summary(
            [r["best"] for r in recs if "fit_failed" not in r["best"]], len(recs)
        ),
        "multistart": _misorientation_summary(
            [r["multistart"] for r in recs if "fit_failed" not in r["multistart"]], len(recs)
        ),
        **own,
    }


def _misorientation_summary(fits: list, n_records: int) -> dict:
    """Of ``n_records`` orientation fits, the ``fits`` that did not fail: their rms and largest
    misorientation and how many lie within two of their own rotation errors.  The
    misorientation is >= 0, a chi-like variable with 3 degrees of freedom whose rms is the
    rotation error: within 2 rms errors is the comparison stated."""
    mis = np.array([f["misorientation_rad"] for f in fits]) if fits else np.full(1, np.nan)
    sig = [
        f["misorientation_rad"] / f["rotation_error_rad"] for f in fits if f["rotation_error_rad"]
    ]
    return {
        "fits_failed": n_records - len(fits),
        "rms_misorientation_rad": float(np.sqrt(np.mean(mis**2))),
        "max_misorientation_rad": float(mis.max()),
        "within_2_errors": int(sum(v <= 2 for v in sig)),
        "with_error": len(sig),
    }


def _wrap(x: float, period: float) -> float:
    return float((x + period / 2) % period - period / 2)


# ------------------------------------------------------------------------------ figure
def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    lattices = res["config"]["lattices"]
    fig, ax = plt.subplots(2, 2, figsize=(9.5, 7.2))
    colours = {lat: f"C{i}" for i, lat in enumerate(lattices)}
    for lat in lattices:
        pts = res["points"][lat]
        d = np.array([p["delta"] for p in pts])
        c = colours[lat]
        exp = LATTICES[lat].expected_class
        rate = np.array([p["correct"]["rate"] for p in pts])
        lo = np.array([p["correct"]["wilson68"][0] for p in pts])
        hi = np.array([p["correct"]["wilson68"][1] for p in pts])
        ax[0, 0].errorbar(
            d,
            rate,
            yerr=[rate - lo, hi - rate],
            fmt="o-",
            color=c,
            capsize=2,
            label=f"{lat} ({exp})",
        )
        lp = [p["log10_p_iso_median"] for p in pts]
        ax[0, 1].plot(d, [-v if v is not None else np.nan for v in lp], "o-", color=c, label=lat)
        dim = LATTICES[lat].dim
        key = "a4c" if dim == 2 else "zener"
        axis = ax[1, 0] if dim == 2 else ax[1, 1]
        em = np.array([p[f"emergent_{key}"] for p in pts])
        ems = np.array([p[f"emergent_{key}_sem"] or 0.0 for p in pts])
        me = np.array([p[f"mechanical_{key}"] for p in pts])
        mes = np.array([p[f"mechanical_{key}_sem"] or 0.0 for p in pts])
        axis.errorbar(d, em, yerr=ems, fmt="o-", color=c, capsize=2, label=f"{lat}: emergent")
        axis.errorbar(
            d, me, yerr=mes, fmt="s--", color=c, mfc="none", capsize=2, label=f"{lat}: mechanical"
        )
    for a in res.get("amorphous", {}).values():
        key = "a4c" if a["dim"] == 2 else "zener"
        axis = ax[1, 0] if a["dim"] == 2 else ax[1, 1]
        x = 1.5 * max(res["config"]["deltas"])
        axis.errorbar(
            [x],
            [a[f"emergent_{key}"]],
            yerr=[a[f"emergent_{key}_sem"] or 0.0],
            fmt="*",
            color="k",
            ms=9,
            capsize=2,
            label="amorphous, matched P: emergent",
        )
        axis.errorbar(
            [x],
            [a[f"mechanical_{key}"]],
            yerr=[a[f"mechanical_{key}_sem"] or 0.0],
            fmt="*",
            color="k",
            mfc="none",
            ms=9,
            capsize=2,
            label="amorphous, matched P: mechanical",
        )
    thr = -math.log10(SIGNIFICANCE)
    ax[0, 1].axhline(thr, color="0.4", ls=":", lw=1)
    ax[0, 1].text(
        ax[0, 1].get_xlim()[0],
        thr,
        f" alpha = {SIGNIFICANCE:g}",
        va="bottom",
        fontsize=8,
        color="0.3",
    )
    ax[1, 1].axhline(1.0, color="0.4", ls=":", lw=1)
    for a in ax.ravel():
        a.set_xscale("log")
        a.set_xlabel("size polydispersity delta (relative s.d. of radii)", fontsize=9)
        a.tick_params(labelsize=8)
        a.legend(fontsize=7, frameon=False)
    ax[0, 0].set_ylabel("fraction of ensembles selecting the lattice's class", fontsize=9)
    ax[0, 0].set_ylim(-0.05, 1.05)
    ax[0, 0].set_title("selection with a known answer (Wilson 68 %)", fontsize=9)
    ax[0, 1].set_yscale("log")
    ax[0, 1].yaxis.set_major_formatter(ScalarFormatter())
    ax[0, 1].yaxis.set_minor_formatter(NullFormatter())
    ax[0, 1].set_ylabel("-log10 p (isotropic vs square / cubic), median", fontsize=9)
    ax[0, 1].set_title("evidence against isotropic", fontsize=9)
    ax[1, 0].set_ylabel("cos 4 psi coefficient of S(psi) / S_0", fontsize=9)
    ax[1, 0].axhline(0.0, color="0.4", ls=":", lw=1)
    ax[1, 0].set_title("2D anisotropy: Lambda (filled) vs Hessian C (open)", fontsize=9)
    ax[1, 1].set_ylabel("Zener ratio 2 T_xyxy / (T_xxxx - T_xxyy)", fontsize=9)
    ax[1, 1].set_title("3D anisotropy: Lambda^-1 (filled) vs Hessian C (open)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def report(res: dict) -> None:
    print(
        f"{'lattice':13s} {'delta':>6s} {'correct':>9s} {'chosen':30s} {'-log10p':>8s} "
        f"{'aniso em':>14s} {'aniso mech':>14s} {'K/P^2':>10s} {'dev/dof':>6s}"
    )
    for lat, pts in res["points"].items():
        key = "a4c" if LATTICES[lat].dim == 2 else "zener"
        for p in pts:
            lp = p["log10_p_iso_median"]
            print(
                f"{lat:13s} {p['delta']:6g} {p['correct']['count']:>3d}/{p['ensembles']:<5d} "
                f"{str(p['chosen']):30s} {(-lp if lp is not None else float('nan')):8.2f} "
                f"{p[f'emergent_{key}']:7.3f}+-{p[f'emergent_{key}_sem'] or 0:.3f} "
                f"{p[f'mechanical_{key}']:7.3f}+-{p[f'mechanical_{key}_sem'] or 0:.3f} "
                f"{p['K_over_P2']:10.3g} {p['aniso_deviance_per_dof_median']:6.2f}"
            )
    for o in res.get("orientation", []):
        print(
            f"rotated square_binary delta {o['delta']:g}: rms theta error {o['rms_error_rad']:.4f}"
            f" rad (mod pi/4), max {o['max_error_rad']:.4f}, within 2 sigma "
            f"{o['within_2_sigma']}/{o['with_error']}; psi4 emergent - mechanical rms "
            f"{o['psi4_rms_error_vs_mechanical_rad']:.4f} rad"
        )


def _pm(v, e, fmt=".3f") -> str:
    if v is None:
        return "–"
    return f"{v:{fmt}}" if e is None else f"{v:{fmt}} ± {e:{fmt}}"


def markdown(res: dict) -> str:
    """The tables of ``res`` as Markdown."""
    cfg = res["config"]
    L = [
        "# Near-crystals: class selection with a known answer",
        "",
        f"Significance {res['significance']:g}; ensembles of "
        f"{cfg['packings']['2']} (2D) / {cfg['packings']['3']} (3D) packings, "
        f"{cfg['ensembles']['2']} (2D) / {cfg['ensembles']['3']} (3D) disjoint ensembles per "
        "point; errors are standard errors over ensembles, rates carry Wilson 68 % intervals. "
        "Anisotropy: 2D the `cos 4 psi` coefficient `a4c` of the uniaxial compliance "
        "`S(psi) / S_0` (0 isotropic), 3D the Zener ratio (1 isotropic); emergent from the "
        "square / cubic fit of the correlations, mechanical from the ensemble-mean Hessian "
        "`stress_response` tensor of the same packings; Δ/σ their difference over the "
        "combined error.",
        "",
    ]
    for lat, pts in res["points"].items():
        lattice = LATTICES[lat]
        key = "a4c" if lattice.dim == 2 else "zener"
        setup = res["setup"][lat]
        L += [
            f"## {lat} ({lattice.dim}D, expected {lattice.expected_class})",
            "",
            f"cells {setup['cells']}, φ = {setup['phi']}, N = {pts[0]['records'][0]['n']}.",
            "",
            "| δ | lattice's class selected | chosen | −log10 p (iso) | emergent | mechanical "
            "| Δ/σ | dev/dof (aniso fit) | K/P² | G/B (mech.) |"
            + (" ν emergent | ν mech. |" if lattice.dim == 3 else ""),
            "|---" * (10 + (2 if lattice.dim == 3 else 0)) + "|",
        ]
        for p in pts:
            c = p["correct"]
            lp = p["log10_p_iso_median"]
            ds = p[f"{key}_difference_sigma"]
            row = (
                f"| {p['delta']:g} | {c['count']}/{p['ensembles']} "
                f"[{c['wilson68'][0]:.2f}, {c['wilson68'][1]:.2f}] | "
                + ", ".join(f"{k} {v}" for k, v in p["chosen"].items())
                + f" | {(-lp if lp is not None else float('nan')):.1f} | "
                f"{_pm(p[f'emergent_{key}'], p[f'emergent_{key}_sem'])} | "
                f"{_pm(p[f'mechanical_{key}'], p[f'mechanical_{key}_sem'])} | "
                f"{'–' if ds is None else f'{ds:+.1f}'} | "
                f"{p['aniso_deviance_per_dof_median']:.2f} | "
                f"{_pm(p['K_over_P2'], p['K_over_P2_sem'], '.3g')} | "
                f"{_pm(p['mechanical_G_over_B'], p['mechanical_G_over_B_sem'])} |"
            )
            if lattice.dim == 3:
                row += (
                    f" {_pm(p.get('emergent_nu'), p.get('emergent_nu_sem'))} | "
                    f"{_pm(p['mechanical_nu'], p['mechanical_nu_sem'])} |"
                )
            L.append(row)
        L.append("")
    if res.get("amorphous"):
        L += [
            "## Amorphous packings at the crystals' pressure",
            "",
            "| dim | N | φ | matched to | P (amorphous / crystal) | isotropic selected | "
            "−log10 p (iso) | emergent | mechanical | Δ/σ | K/P² | G/B (mech.) | ν emergent "
            "| ν mech. |",
            "|---" * 14 + "|",
        ]
        for a in res["amorphous"].values():
            key = "a4c" if a["dim"] == 2 else "zener"
            m = a["matched_to"]
            crystal = next(p for p in res["points"][m["lattice"]] if p["delta"] == m["delta"])
            lp = a["log10_p_iso_median"]
            ds = a[f"{key}_difference_sigma"]
            c = a["correct"]
            L.append(
                f"| {a['dim']}D | {a['n']} | {a['phi']:.4f} | {m['lattice']} δ = {m['delta']:g} "
                f"| {a['mechanical_pressure']:.3g} / {crystal['mechanical_pressure']:.3g} | "
                f"{c['count']}/{a['ensembles']} [{c['wilson68'][0]:.2f}, {c['wilson68'][1]:.2f}]"
                f" | {(-lp if lp is not None else float('nan')):.1f} | "
                f"{_pm(a[f'emergent_{key}'], a[f'emergent_{key}_sem'])} | "
                f"{_pm(a[f'mechanical_{key}'], a[f'mechanical_{key}_sem'])} | "
                f"{'–' if ds is None else f'{ds:+.1f}'} | "
                f"{_pm(a['K_over_P2'], a['K_over_P2_sem'], '.3g')} | "
                f"{_pm(a['mechanical_G_over_B'], a['mechanical_G_over_B_sem'])} | "
                f"{_pm(a.get('emergent_nu'), a.get('emergent_nu_sem'))} | "
                f"{_pm(a['mechanical_nu'], a['mechanical_nu_sem'])} |"
            )
        L.append("")
    if res.get("orientation_3d"):
        L += [
            "## Orientation of rotated cubic crystals (3D)",
            "",
            "| lattice | δ | starts | ensembles | fits failed | rms misorientation (mod the "
            "cube's rotations) | max | within 2 fit errors |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for o in res["orientation_3d"]:
            rows = (
                ("fit layer's", o),
                (f"{MULTI_STARTS} random", o["multistart"]),
                ("lower deviance", o["best"]),
            )
            for label, r in rows:
                L.append(
                    f"| {o['lattice']} | {o['delta']:g} | {label} | {len(o['records'])} | "
                    f"{r['fits_failed']} | {r['rms_misorientation_rad']:.4f} rad | "
                    f"{r['max_misorientation_rad']:.4f} rad | "
                    f"{r['within_2_errors']}/{r['with_error']} |"
                )
        L.append("")
    if res.get("orientation"):
        L += [
            "## Orientation of rotated square crystals",
            "",
            "| δ | ensembles | rms θ0 error (mod π/4) | max | within 2σ | rms ψ4 emergent − "
            "mechanical |",
            "|---|---|---|---|---|---|",
        ]
        for o in res["orientation"]:
            L.append(
                f"| {o['delta']:g} | {len(o['records'])} | {o['rms_error_rad']:.4f} rad | "
                f"{o['max_error_rad']:.4f} rad | {o['within_2_sigma']}/{o['with_error']} | "
                f"{o['psi4_rms_error_vs_mechanical_rad']:.4f} rad |"
            )
        L.append("")
    return "\n".join(L)


def write_outputs(res: dict, out_dir: Path, stem: str) -> None:
    # the saved form (string keys, as --replot reads it), so a run and its replot draw alike
    res = json.loads(json.dumps(res, default=jsonable))
    plot(res, out_dir / f"{stem}.png")
    atomic_write_text(out_dir / f"{stem}.md", markdown(res))


def main(argv=None) -> int:
    ap = benchmark_parser(__doc__, OUT, WORK)
    ap.add_argument(
        "--only",
        choices=("amorphous", "orientation3d"),
        help="compute only this part; the rest is kept from the saved result",
    )
    a = ap.parse_args(argv)
    mode = "smoke" if (a.quick and a.smoke) else "quick" if a.quick else "full"
    stem = "bench_crystal_selection" + ("" if mode == "full" else "_quick")
    out_dir, work = Path(a.out), Path(a.work) / mode
    if a.replot:
        saved = out_dir / f"{stem}.json"
        res = read_result(saved, __file__)
        if res is None:
            return 2
        report(res)
        write_outputs(res, out_dir, stem)
        return 0
    cfg = CONFIG[mode]
    work.mkdir(parents=True, exist_ok=True)
    if a.only is not None:
        saved = out_dir / f"{stem}.json"
        res = read_result(saved, __file__, "--only")
        if res is None:
            return 2
        res["points_provenance"] = res.pop("provenance", None)
        t0 = time.perf_counter()
        if a.only == "amorphous":
            res["config"]["amorphous"] = cfg["amorphous"]
            res["amorphous"] = {
                str(dim): amorphous_point(cfg, dim, res["points"], work) for dim in cfg["amorphous"]
            }
        else:
            res["orientation_3d"] = orientation_3d(cfg, work)
        res[f"{a.only}_wall_s"] = time.perf_counter() - t0
        report(res)
        write_result(saved, res, __file__, a)
        write_outputs(res, out_dir, stem)
        return 0
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    res = {
        "mode": mode,
        "config": {k: v for k, v in cfg.items() if k != "setup"},
        "setup": cfg["setup"],
        "significance": SIGNIFICANCE,
        "points": {},
    }
    for lat in cfg["lattices"]:
        res["points"][lat] = []
        for delta in cfg["deltas"]:
            pt = point_record(cfg, lat, delta, work)
            pt["delta"] = delta
            res["points"][lat].append(pt)
    res["orientation"] = [orientation_point(cfg, d, work) for d in cfg["rotated_deltas"]]
    res["orientation_3d"] = orientation_3d(cfg, work)
    res["amorphous"] = {
        str(dim): amorphous_point(cfg, dim, res["points"], work) for dim in cfg["amorphous"]
    }
    res["machine"] = {
        "loadavg_start": load0,
        "loadavg_end": os.getloadavg(),
        "cpu_count": os.cpu_count(),
    }
    res["wall_s"] = time.perf_counter() - t0
    report(res)
    write_result(out_dir / f"{stem}.json", res, __file__, a)
    write_outputs(res, out_dir, stem)
    print(f"wrote {out_dir / stem}.json in {res['wall_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
