"""Mechanical moduli over ensembles: per-packing records, the inclusion rule, averages,
a decompression series towards jamming and the power-law fit of ``G/B`` in ``phi - phi_J``.

Inclusion rule (:data:`INCLUSION_RULE`, applied by :func:`included` and
:class:`MechanicalEnsemble`): a packing enters the averages if and only if

1. ``Packing.jammed`` (converged and rigid),
2. the non-affine solve succeeded (rigid Hessian, relative residual <= ``solve_rtol``),
3. its fixed cell is stable to homogeneous strain: every eigenvalue of the Mandel form of
   the stress-response tensor is > 0
   (``cell_stable`` of :class:`~vctg_sim.mechanics.elastic_moduli.ElasticModuli`).

Excluded packings are counted per reason and stay in ``records`` with their values; the
summary also reports the averages over all packings that passed 1 and 2, so the effect of
rule 3 is visible.

Units as in :mod:`vctg_sim.mechanics.elastic_moduli` (``eps/L^d``; at fixed ``phi`` moduli and
pressure
grow like ``N`` because ``L = 1``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from concurrent.futures import Executor

import numpy as np
from tqdm.auto import tqdm

from vctg_sim.mechanics.elastic_moduli import ElasticModuli
from vctg_sim.mechanics.hessian import HessianModes
from vctg_sim.packing.jammed import Packing, jam
from vctg_theory.array_types import ArrayLike, FloatArray
from vctg_theory.stats import mean_sem
from vctg_theory.warnlog import WarningLog

__all__ = [
    "decompression_history",
    "level_table",
    "INCLUSION_RULE",
    "SCALARS",
    "mechanical_record",
    "logged_record",
    "included",
    "MechanicalEnsemble",
    "decompression_series",
    "fit_power_law",
]

#: which packings enter the ensemble averages (stored with every summary)
INCLUSION_RULE = (
    "a packing enters averages iff it is jammed (converged, rigid), its "
    "non-affine solve succeeded, and all Mandel eigenvalues of its "
    "stress-response tensor are > 0 (fixed cell stable to homogeneous strain)"
)

#: per-tensor isotropic quantities recorded as ``<tensor>_<name>``
ISO_KEYS = (
    "bulk",
    "shear",
    "lam",
    "shear_over_bulk",
    "K_paper",
    "nu_paper",
    "poisson_standard",
    "anisotropy",
)
TENSORS = ("stress_response", "energy")
#: the per-packing scalars a record holds and a summary averages
SCALARS = ("pressure", "phi", "phi_nominal", "z", "cell_min_eigenvalue") + tuple(
    f"{t}_{k}" for t in TENSORS for k in ISO_KEYS
)


def mechanical_record(packing: Packing, modes: bool = False, solve_rtol: float = 1e-8) -> dict:
    """Flat record of one packing's mechanical moduli (JSON/npz friendly).

    Keys: ``ok`` (moduli computed), ``reason`` (``''`` or why not), ``jammed``,
    ``cell_stable``, ``pressure``, ``phi``, ``phi_nominal``, ``z``, ``seed``,
    ``solve_residual``, ``force_residual``, ``cell_eigenvalues [n]``,
    ``cell_min_eigenvalue``, ``<tensor>_voigt [n, n]`` and ``<tensor>_<iso>`` for
    ``tensor`` in ``stress_response``, ``energy`` and ``iso`` in ``ISO_KEYS``; with
    ``modes=True`` also ``hessian_n_zero``, ``hessian_n_negative``,
    ``hessian_lowest_nontrivial``, ``hessian_rigid_spectrum``
    (:class:`~vctg_sim.mechanics.hessian.HessianModes`).
    """
    rec = {
        "ok": False,
        "reason": "",
        "jammed": bool(packing.jammed),
        "cell_stable": False,
        "pressure": float(packing.pressure),
        "phi": float(packing.phi),
        "phi_nominal": float(packing.phi_nominal),
        "z": float(packing.z),
        "seed": packing.seed,
    }
    if not packing.jammed:
        rec["reason"] = "not jammed"
        return rec
    try:
        m = ElasticModuli(solve_rtol=solve_rtol).compute(packing)
    except ValueError as e:
        rec["reason"] = f"solve failed: {e}"
        return rec
    rec.update(
        ok=True,
        cell_stable=m.cell_stable,
        solve_residual=m.solve_residual,
        force_residual=m.force_residual,
        cell_eigenvalues=m.cell_eigenvalues,
        cell_min_eigenvalue=float(m.cell_eigenvalues[0]),
    )
    for t in TENSORS:
        rec[f"{t}_voigt"] = m.voigt(t)
        rec.update({f"{t}_{k}": v for k, v in m.isotropic(t).as_dict().items()})
    if modes:
        hm = HessianModes().compute(m.network)
        rec.update(
            hessian_n_zero=hm.n_zero,
            hessian_n_negative=hm.n_negative,
            hessian_lowest_nontrivial=float(hm.lowest_nontrivial[0]),
            hessian_rigid_spectrum=hm.rigid_spectrum,
        )
    return rec


def logged_record(
    packing: Packing, modes: bool = False, solve_rtol: float = 1e-8
) -> tuple[dict, dict[str, int]]:
    """:func:`mechanical_record` with its warnings recorded (top level, so that it pickles
    for process pools, whose workers' warnings would otherwise be lost):
    ``(record, {"Category: message": count})``."""
    with WarningLog() as log:
        rec = mechanical_record(packing, modes, solve_rtol)
    return rec, log.counts


def included(rec: dict) -> bool:
    """:data:`INCLUSION_RULE` for one :func:`mechanical_record`."""
    return bool(rec["ok"] and rec["jammed"] and rec["cell_stable"])


def _summary(recs: list) -> dict:
    out = {"n": len(recs)}
    if not recs:
        return out
    for k in SCALARS:
        m, s = mean_sem(np.array([r[k] for r in recs], dtype=float))
        out[k] = {"mean": float(m), "sem": float(s)}
    for t in TENSORS:
        m, s = mean_sem(np.stack([r[f"{t}_voigt"] for r in recs]))
        out[f"{t}_voigt"] = {"mean": m, "sem": s}
    return out


class MechanicalEnsemble:
    """Mechanical moduli of a list of packings with the stated inclusion rule.

    Parameters: ``modes`` (also the Hessian's lowest eigenvalues, dense below 2000 degrees
    of freedom), ``solve_rtol``, ``executor`` (any ``concurrent.futures.Executor``; None
    runs in this process), ``progress`` (a tqdm bar over packings).

    :meth:`compute` ``(packings)`` returns self. Results: ``records`` (one
    :func:`mechanical_record` per packing, in order), ``included [P]`` bool,
    ``excluded`` (counts ``not_jammed``, ``solve_failed``, ``cell_unstable``), ``summary``
    (mean and s.e. over included packings of :data:`SCALARS` and of the Voigt matrices),
    ``summary_all_solved`` (the same over every packing that passed rules 1-2),
    ``rule`` (:data:`INCLUSION_RULE`), ``warnings`` (a
    :class:`~vctg_theory.warnlog.WarningLog` of everything
    the per-packing computations warned, in this process or the executor's).
    """

    def __init__(
        self,
        modes: bool = False,
        solve_rtol: float = 1e-8,
        executor: Executor | None = None,
        progress: bool = False,
    ):
        self.modes = bool(modes)
        self.solve_rtol = float(solve_rtol)
        self.executor = executor
        self.progress = bool(progress)

    def compute(self, packings: Iterable[Packing]) -> MechanicalEnsemble:
        """Compute the records and summaries of ``packings`` (see the class docstring);
        returns ``self``."""
        packings = list(packings)
        if not packings or not all(isinstance(p, Packing) for p in packings):
            raise ValueError("packings must be a non-empty sequence of Packing")
        bar = dict(total=len(packings), desc="hessian", unit="packing", disable=not self.progress)
        if self.executor is None:
            out = [logged_record(p, self.modes, self.solve_rtol) for p in tqdm(packings, **bar)]
        else:
            out = self._on_executor(packings, bar)
        recs = [r for r, _ in out]
        self.warnings = WarningLog()
        for _, counts in out:
            self.warnings.update(counts)
        self.records = recs
        self.included = np.array([included(r) for r in recs])
        self.excluded = {
            "not_jammed": sum(not r["jammed"] for r in recs),
            "solve_failed": sum(r["jammed"] and not r["ok"] for r in recs),
            "cell_unstable": sum(r["ok"] and not r["cell_stable"] for r in recs),
        }
        self.rule = INCLUSION_RULE
        self.summary = _summary([r for r, k in zip(recs, self.included) if k])
        self.summary_all_solved = _summary([r for r in recs if r["ok"]])
        return self

    def _on_executor(self, packings: list, bar: dict) -> list:
        """``logged_record`` of every packing on ``self.executor``, in order.  Any exception
        or interrupt here cancels the pending futures (a cluster's would run on otherwise);
        a task that raised (e.g. its worker died for good) is waited out with the others,
        then one ``RuntimeError`` names every failed packing (index and seed)."""
        futs = [
            self.executor.submit(logged_record, p, self.modes, self.solve_rtol) for p in packings
        ]
        out, errors = [], {}
        try:
            for i, f in enumerate(tqdm(futs, **bar)):
                try:
                    out.append(f.result())
                except Exception as exc:  # noqa: BLE001 - named once the others are in
                    errors[i] = exc
        except BaseException:
            for f in futs:
                f.cancel()
            raise
        if errors:
            bad = sorted(errors)
            names = ", ".join(f"{i} (seed {packings[i].seed})" for i in bad)
            raise RuntimeError(
                f"hessian: {len(bad)} of {len(futs)} packings failed (packings {names}); "
                f"first error: {type(errors[bad[0]]).__name__}: {errors[bad[0]]}"
            ) from errors[bad[0]]
        return out

    def as_arrays(self, prefix: str = "hessian_") -> dict:
        """Flat dict of arrays for a scene's ``data.npz``: ``<prefix><scalar> [P]`` (NaN
        where not computed) for :data:`SCALARS`, ``<prefix><tensor>_voigt [P, n, n]``,
        ``<prefix>ok``, ``<prefix>cell_stable``, ``<prefix>included [P]``,
        ``<prefix>excluded_<reason>`` counts, and ``<prefix>mean_<scalar>`` /
        ``<prefix>sem_<scalar>`` over the included packings."""
        recs = self.records
        out = {
            f"{prefix}{k}": np.array([r.get(k, np.nan) for r in recs], dtype=float) for k in SCALARS
        }
        nv = next((r["stress_response_voigt"].shape[0] for r in recs if r["ok"]), None)
        if nv is not None:
            for t in TENSORS:
                out[f"{prefix}{t}_voigt"] = np.stack(
                    [r[f"{t}_voigt"] if r["ok"] else np.full((nv, nv), np.nan) for r in recs]
                )
        out[f"{prefix}ok"] = np.array([r["ok"] for r in recs])
        out[f"{prefix}cell_stable"] = np.array([r["cell_stable"] for r in recs])
        out[f"{prefix}included"] = self.included.copy()
        out.update({f"{prefix}excluded_{k}": v for k, v in self.excluded.items()})
        for k in SCALARS:
            if k in self.summary:
                out[f"{prefix}mean_{k}"] = self.summary[k]["mean"]
                out[f"{prefix}sem_{k}"] = self.summary[k]["sem"]
        return out


def decompression_series(
    dim: int,
    n: int,
    seed: int,
    deltas: Sequence[float],
    phi_start: float | None = None,
    ftol: float = 1e-12,
    method: str = "fire",
) -> tuple[list[Packing], float]:
    """Follow one packing from ``phi_start`` towards jamming.

    Jam at ``phi_start`` (default ``phi_J + 0.1`` with the O'Hern estimates 0.84 / 0.64),
    then for each target ``delta`` (decreasing) re-jam at ``phi_J_est + delta`` from the
    previous positions (:func:`vctg_sim.packing.jammed.jam` with ``initial_positions``), where
    ``phi_J_est = phi - p phi / (B - p)`` extrapolates the current state along its own
    compression curve (harmonic ``p`` linear in ``phi - phi_J``). ``B`` is the
    stress-response bulk modulus ``-V dP/dV``; in the simulator's fixed unit box, where
    ``phi`` changes the grain size, ``phi dp/dphi = B - p`` (shrinking the grains is an
    isotropic expansion followed by a rescaling of lengths, which multiplies ``p`` by
    ``phi_new / phi``). A target at or above the current ``phi`` is skipped; stops at the
    first state that is not jammed.

    Returns ``(packings, phi_J)``: the jammed states in order and this packing's ``phi_J``
    extrapolated from the last of them (``nan`` if none).  The target each state was jammed
    for is in :func:`decompression_history` (skipped targets make the ``k``-th state not
    the ``k``-th target's).
    """
    packings, _, phi_J = decompression_history(dim, n, seed, deltas, phi_start, ftol, method)
    return packings, phi_J


def decompression_history(
    dim: int,
    n: int,
    seed: int,
    deltas: Sequence[float],
    phi_start: float | None = None,
    ftol: float = 1e-12,
    method: str = "fire",
) -> tuple[list[Packing], list[int], float]:
    """:func:`decompression_series` with the target of each state: ``(packings, levels,
    phi_J)``, ``levels[i]`` the index into ``deltas`` of the target ``packings[i]`` was
    jammed for (increasing; a skipped target has no state)."""
    deltas = np.asarray(deltas, dtype=float)
    if deltas.ndim != 1 or deltas.size == 0 or np.any(deltas <= 0) or np.any(np.diff(deltas) >= 0):
        raise ValueError("deltas must be a non-empty, strictly decreasing 1-d array of values > 0")
    phi0 = {2: 0.84, 3: 0.64}[dim] + 0.1 if phi_start is None else float(phi_start)
    p = jam(dim, n, phi0, seed=seed, ftol=ftol, method=method)
    out, levels = [], []
    phi_J = math.nan

    def estimate(pk: Packing) -> float:
        bulk = ElasticModuli().compute(pk).isotropic("stress_response").bulk
        return pk.phi_nominal * (1.0 - pk.pressure / (bulk - pk.pressure))

    if not p.jammed:
        return out, levels, phi_J
    phi_J = estimate(p)
    for k, delta in enumerate(deltas):
        target = phi_J + delta
        if target >= p.phi_nominal:
            continue
        q = jam(dim, n, target, seed=seed, ftol=ftol, method=method, initial_positions=p.positions)
        if not q.jammed:
            break
        p = q
        out.append(p)
        levels.append(k)
        try:
            phi_J = estimate(p)
        except ValueError:
            break
    return out, levels, phi_J


def level_table(histories: Sequence[dict], n_levels: int, key: str) -> FloatArray:
    """``[S, K]`` table of ``record[key]`` per history (row) and target level (column):
    ``histories[s]["records"]`` are one history's per-state records, each with its target
    index ``"level"`` (:func:`decompression_history`) and ``"ok"``; NaN where a history has
    no (ok) state at a level.  Columns are targets, not positions in the history: a history
    that skipped its first target has NaN in column 0."""
    out = np.full((len(histories), int(n_levels)), np.nan)
    for s, h in enumerate(histories):
        for r in h["records"]:
            if r["ok"]:
                out[s, r["level"]] = r[key]
    return out


def fit_power_law(
    x: ArrayLike,
    y: ArrayLike,
    mask: ArrayLike | None = None,
    denominator: ArrayLike | None = None,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict:
    """Exponent of ``Y = A X^b`` over levels, with the ensemble as rows.

    ``x, y [S, K]``: per sample (row, e.g. a packing history) and level (column, e.g. a
    target ``phi - phi_J``); ``mask [S, K]`` marks the entries used (default: finite).
    At each level ``X`` is the mean of ``x`` and ``Y`` the mean of ``y`` over the used
    rows -- or, with ``denominator [S, K]``, the ratio of means ``mean(y) / mean(den)``
    (e.g. ``G/B`` of the ensemble-averaged moduli); ``b`` is the least-squares slope of
    ``log Y`` on ``log X`` over the levels with ``X, Y > 0`` and at least two rows. Error:
    the standard deviation of ``b`` over ``n_boot`` bootstrap resamples of the rows
    (``numpy.random.default_rng(seed)``).

    Returns ``{"exponent", "error", "prefactor", "levels_used", "X", "Y", "n_rows"}``.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    den = np.ones_like(y) if denominator is None else np.asarray(denominator, dtype=float)
    if x.shape != y.shape or x.ndim != 2 or den.shape != y.shape:
        raise ValueError(
            "x, y (and denominator) must be 2-d arrays of the same shape, got "
            f"{x.shape}, {y.shape}, {den.shape}"
        )
    finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(den)
    mask = finite if mask is None else np.asarray(mask, bool) & finite

    def slope(rows):
        m = mask[rows]
        cnt = m.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            X = np.where(m, x[rows], 0).sum(axis=0) / cnt
            Y = np.where(m, y[rows], 0).sum(axis=0) / np.where(m, den[rows], 0).sum(axis=0)
        use = (cnt >= 2) & (X > 0) & (Y > 0)
        if use.sum() < 2:
            return math.nan, math.nan, use, X, Y
        b, a = np.polyfit(np.log(X[use]), np.log(Y[use]), 1)
        return b, a, use, X, Y

    b, a, use, X, Y = slope(np.arange(x.shape[0]))
    rng = np.random.default_rng(seed)
    boots = [slope(rng.integers(0, x.shape[0], x.shape[0]))[0] for _ in range(n_boot)]
    boots = np.array([v for v in boots if np.isfinite(v)])
    return {
        "exponent": float(b),
        "error": float(boots.std(ddof=1)) if boots.size > 1 else math.nan,
        "prefactor": float(math.exp(a)) if np.isfinite(a) else math.nan,
        "levels_used": use,
        "X": X,
        "Y": Y,
        "n_rows": int(x.shape[0]),
    }
