"""The scene schema: every key of a scene file in one table, ``KEYS``.

A scene is a small TOML file: top-level keys, and the optional tables ``[correlations]``,
``[response]`` and ``[shear]``.  Each row of ``KEYS`` (a :class:`Key`) gives a key's
table, name, type, default (a value, or a :class:`Rule` of ``dim`` / ``n`` stated as text
and computed by a function), bounds, allowed values and one line of help.  Everything else
is generated from that table:

* :func:`parse_scene` / :func:`load_scene` -- validation (unknown keys rejected with a
  "did you mean" suggestion, one-line :class:`SceneError` naming the file and the key) and
  the defaults it fills in;
* the :class:`Scene` dataclass defaults;
* :func:`scene_reference_markdown` -- the Markdown reference table of the keys;
* :func:`scene_template` -- a commented TOML scene with every key at its default
  (``vctg scene --template [--dim 2|3]``), which parses back to the same :class:`Scene`.

Rules across keys (checked after each key's own type and bounds): exactly one of ``phi``
and ``A_G``; the nominal packing fraction ``phi`` or ``n A_G`` at or above the jamming
threshold (:func:`vctg_sim.packing.jammed.check_jammable`: a scene measures jammed solids)
and the jamming arguments as :func:`vctg_sim.packing.jammed.jam` checks them; ``measure``
includes ``"correlations"`` (the fit needs them); ``classes`` are classes the fitter
supports (:func:`vctg_theory.fit.check_classes`, sorted by size); ``correlations.leak``
only with ``correlations.estimator = "paper"``; ``correlations.n_phi`` only in 3D;
``response.n_grid`` and ``response.n_theta`` even, ``response.a > response.r0``;
``[shear]`` needs ``gamma`` and a ``d_gamma`` that divides it into steps
(:func:`vctg_sim.mechanics.quasistatic.strain_steps`).

Renamed keys: ``correlations.protocol`` is the old name of ``correlations.estimator``
(accepted; the scene records a note in ``Scene.notes`` and a :class:`FutureWarning` is
issued).  ``correlations.subtract_mean`` was replaced earlier and is refused with the
replacement named.
"""

from __future__ import annotations

import difflib
import math
import textwrap
import tomllib
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vctg_sim.formats.dispatch import FORMATS
from vctg_sim.mechanics.quasistatic import strain_steps
from vctg_sim.packing.cell import Cell, aspect_cell
from vctg_sim.packing.crystal import LATTICES, check_crystal_args, crystal_sites, random_rotation
from vctg_sim.packing.jammed import PHI_J, check_jam_args, check_jammable
from vctg_sim.packing.minimizers import METHODS
from vctg_sim.scene.budget import SYSTEMATICS
from vctg_theory.defaults import POINT_FORCE, default_q_max
from vctg_theory.fit import SCREENING_MODES, check_classes, fitter_classes
from vctg_theory.moduli import NESTED_CLASSES
from vctg_theory.pointforce import PointForceProtocol

__all__ = [
    "KEYS",
    "TABLES",
    "Key",
    "Rule",
    "REQUIRED",
    "Scene",
    "SceneError",
    "parse_scene",
    "load_scene",
    "key_default",
    "scene_reference_markdown",
    "scene_template",
    "MEASUREMENTS",
    "ESTIMATORS",
    "LEAK_MODES",
    "RENAMED_KEYS",
    "PROTOCOL_TABLES",
]

#: what a scene can measure, in the order it is measured
MEASUREMENTS = ("correlations", "response", "hessian")
#: the correlation estimators: the raw lattice sum, or each packing's mean stress subtracted
ESTIMATORS = ("force_balanced", "paper")
LEAK_MODES = ("model", "ignore")
#: the optional tables of a scene, with one line each
TABLES = {
    "correlations": "stress correlations C(q) (measured always: the fit needs them)",
    "response": 'point-force response (used when measure has "response")',
    "shear": "quasi-static simple shear of every jammed packing before measuring",
    "ensemble": "packings made elsewhere: files to read instead of jamming (then no phi/A_G)",
    "crystal": "near-crystalline packings (vctg_sim.packing.crystal) instead of amorphous ones",
}
#: the tables that replace the amorphous jamming protocol (a template shows them commented out)
PROTOCOL_TABLES = ("ensemble", "crystal")
#: the formats ``ensemble.format`` takes
ENSEMBLE_FORMATS = ("auto", *FORMATS)
#: old key -> (new key, what the note says); accepted, with a note in Scene.notes
RENAMED_KEYS = {
    ("correlations", "protocol"): "estimator",
}
#: keys that are refused with the replacement named (the old meaning cannot be mapped)
_REPLACED_KEYS = {
    ("correlations", "subtract_mean"): (
        f"was replaced by 'correlations.estimator' (one of {list(ESTIMATORS)}; true was \"paper\")"
    ),
}


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file and the key."""


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: the default of a key that must be given (in its table, when the table is there)
REQUIRED = _Required()


@dataclass(frozen=True)
class Rule:
    """A default that depends on other values: ``text`` says it, ``fn(ctx)`` computes it from
    ``ctx`` (the values parsed so far: ``dim``, ``n``, ``name`` -- the file stem -- and the
    keys of the same table).  ``needs``: the names it reads (a template states a rule of
    anything but ``dim`` as a comment, so that it follows an edited ``n``)."""

    text: str
    fn: Callable[[dict], Any]
    needs: tuple = ("dim",)


@dataclass(frozen=True)
class Key:
    """One scene key.  ``table``: ``""`` for the top level, else the TOML table; ``kind``:
    ``int``, ``float``, ``str``, ``bool``, ``list`` (of strings; a single string is taken as
    a one-entry list), ``pair`` (two numbers); ``default``: a value, a :class:`Rule`,
    :data:`REQUIRED`, or None (unset: the key is absent unless given); ``lo``/``hi``
    bounds (``lo_open``: ``> lo``); ``choices``: the allowed values (of each entry, for a
    list); ``dims``: the dimensions the key applies to; ``field``: the :class:`Scene`
    attribute (default: the name; ``response.*`` keys live in ``Scene.response``)."""

    table: str
    name: str
    kind: str
    default: Any
    help: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    dims: tuple = (2, 3)
    field: str | None = None
    #: an extra sentence for the reference (units, rules across keys)
    note: str = ""
    #: how the lower bound reads in the documents (default: the number)
    lo_text: str | None = None

    @property
    def path(self) -> str:
        """The dotted name, ``table.key`` (or ``key`` at the top level)."""
        return f"{self.table}.{self.name}" if self.table else self.name

    @property
    def attr(self) -> str:
        return self.field or self.name

    def default_for(self, ctx: dict):
        """The default for the context ``ctx`` (None for REQUIRED and unset keys)."""
        d = self.default
        if isinstance(d, Rule):
            return d.fn(ctx)
        if d is REQUIRED:
            return None
        return list(d) if isinstance(d, (list, tuple)) else d


_TWO_PI = 2.0 * math.pi
_PF = POINT_FORCE

#: the scene keys, in the order they are read (a rule reads only keys above it)
KEYS: tuple[Key, ...] = (
    # ------------------------------------------------------------------ top level
    Key(
        "",
        "name",
        "str",
        Rule(
            'the file stem ("scene" for a table not read from a file)',
            lambda c: c.get("name") or "scene",
            needs=("name",),
        ),
        "scene name, used in report.md",
    ),
    Key(
        "",
        "description",
        "str",
        None,
        "one line: what the scene is for ('vctg scenes' lists it; unset: the file's leading "
        "comment)",
    ),
    Key("", "dim", "int", REQUIRED, "dimension", choices=(2, 3)),
    Key(
        "",
        "n",
        "int",
        REQUIRED,
        "grains per packing",
        lo=16,
        note="with [crystal]: follows from crystal.lattice, crystal.cells and "
        "crystal.vacancies (give it only with that value)",
    ),
    Key(
        "",
        "phi",
        "float",
        None,
        "nominal packing fraction N A_G / L^d (exactly one of phi and A_G)",
        lo=0.0,
        lo_open=True,
        hi=1.5,
        note=f"at or above the jamming threshold phi_J ~ {PHI_J[2]} (2D), {PHI_J[3]} (3D); "
        "with [crystal] required and above the crystal's contact packing fraction ("
        + ", ".join(f"{k} {v.phi_contact:.4f}" for k, v in LATTICES.items())
        + ")",
    ),
    Key(
        "",
        "A_G",
        "float",
        None,
        "mean grain area (2D) / volume (3D) in units of L^d (exactly one of phi and A_G)",
        lo=0.0,
        lo_open=True,
        note="n A_G <= 1.5 and at or above phi_J",
    ),
    Key(
        "",
        "packings",
        "int",
        REQUIRED,
        "packings in the ensemble (error bars are standard errors over packings)",
        lo=2,
    ),
    Key("", "seed", "int", 0, "base seed of the ensemble (packing k: packing_seed(seed, k))", lo=0),
    Key(
        "",
        "measure",
        "list",
        ("correlations",),
        'what to measure; must include "correlations" (the fit needs them); "hessian": '
        "mechanical moduli of each packing's cell",
        choices=MEASUREMENTS,
    ),
    Key(
        "",
        "q_max",
        "float",
        Rule(
            "default_q_max(n, dim) = 2 pi clip(round(n^(1/d) / 4), 2, 8)",
            lambda c: default_q_max(c["n"], c["dim"]),
            needs=("n", "dim"),
        ),
        "|q| cutoff of correlations and fits (1/L); keep it below the grain scale",
        lo=_TWO_PI,
        lo_text="2 pi (one lattice spacing)",
    ),
    Key(
        "",
        "classes",
        "list",
        Rule(
            '["isotropic"] (the smallest nested class)',
            lambda c: list(NESTED_CLASSES[c["dim"]][:1]),
        ),
        "candidate symmetry classes of Lambda^-1 (any order: sorted by size)",
        note=f"2D: {', '.join(fitter_classes(2))}; 3D: {', '.join(fitter_classes(3))}",
    ),
    Key(
        "",
        "ftol",
        "float",
        1e-12,
        "jamming force tolerance: max |net force| / mean contact force",
        lo=0.0,
        lo_open=True,
    ),
    Key("", "workers", "int", 2, "worker processes", lo=1),
    Key("", "method", "str", "fire", "jamming minimiser", choices=METHODS),
    Key(
        "",
        "aspect",
        "float",
        None,
        "jam in a rectangular cell of unit volume whose x side is aspect x the others "
        "(unset: the unit cube)",
        lo=0.2,
        hi=5.0,
    ),
    Key(
        "", "bootstrap", "int", 0, "bootstrap resamples over packings for the selected class", lo=0
    ),
    Key(
        "",
        "systematics",
        "list",
        (),
        'error budget of the selected class: "q_max" refits at 0.7 and 0.85 q_max, '
        '"protocol" refits on the other correlation estimator of the same packings '
        "(distinct entries)",
        choices=SYSTEMATICS,
    ),
    Key(
        "",
        "screening",
        "str",
        "off",
        'grain-scale length ell in C = C_0 / (1 + ell^2 q^2): "on" for every class, "auto" '
        "kept only when the likelihood-ratio test asks for it",
        choices=SCREENING_MODES,
    ),
    # ------------------------------------------------------------------ [correlations]
    Key(
        "correlations",
        "n_theta",
        "int",
        Rule(
            "36 in 2D (theta over (-pi, pi]), 18 in 3D (polar angle over [0, pi])",
            lambda c: 36 if c["dim"] == 2 else 18,
        ),
        "angular bins of the profiles",
        lo=4,
    ),
    Key(
        "correlations",
        "n_phi",
        "int",
        Rule("36 (3D only)", lambda c: None if c["dim"] == 2 else 36),
        "azimuthal bins of the 3D profiles",
        lo=4,
        dims=(3,),
    ),
    Key(
        "correlations",
        "estimator",
        "str",
        "force_balanced",
        'the correlation estimator: "force_balanced" the raw lattice sum (divergence free up '
        'to grain-scale terms, what the theory describes); "paper" each packing\'s mean grain '
        "stress subtracted, which adds -sigma_bar rho(q), not divergence free",
        choices=ESTIMATORS,
        note="old name: correlations.protocol (accepted, with a note)",
    ),
    Key(
        "correlations",
        "leak",
        "str",
        "model",
        'estimator "paper" only: "model" adds the leak measured from the same packings to the '
        'fitted model; "ignore" fits as the paper did',
        choices=LEAK_MODES,
    ),
    # ------------------------------------------------------------------ [response]
    Key(
        "response",
        "force",
        "float",
        _PF["force"],
        "F in units of the packing's mean contact force (linear regime)",
        lo=0.0,
        lo_open=True,
    ),
    Key(
        "response",
        "max_centres",
        "int",
        _PF["max_centres"],
        "force centres per packing (the grains closest to the box centre)",
        lo=1,
    ),
    Key("response", "n_grid", "int", _PF["n_grid"], "map cells per axis (even)", lo=4),
    Key(
        "response", "n_theta", "int", _PF["n_theta"], "angular sectors on the annulus (even)", lo=4
    ),
    Key("response", "symmetrize", "bool", _PF["symmetrize"], "mirror-average about the y axis"),
    Key(
        "response",
        "r0",
        "float",
        _PF["r0"],
        "radius of the disc (ball) the force is spread over (L)",
        lo=0.0,
        lo_open=True,
    ),
    Key(
        "response",
        "a",
        "float",
        _PF["a"],
        "distance of the balancing line (plane) y = -a (L; > r0)",
        lo=0.0,
        lo_open=True,
    ),
    Key(
        "response",
        "annulus",
        "pair",
        tuple(_PF["annulus"]),
        "[r_in, r_out] of the annulus the angular response averages (L)",
        note="0 <= r_in < r_out <= 0.5",
    ),
    # ------------------------------------------------------------------ [shear]
    Key(
        "shear",
        "gamma",
        "float",
        REQUIRED,
        "quasi-static simple shear (x along y) of every jammed packing to this strain",
        lo=0.0,
        lo_open=True,
        hi=10.0,
    ),
    Key(
        "shear",
        "d_gamma",
        "float",
        Rule("min(0.005, gamma)", lambda c: min(0.005, c["gamma"]), needs=("gamma",)),
        "strain step, re-minimised at each (DIR/sheared, resumable)",
        lo=0.0,
        lo_open=True,
    ),
    # ------------------------------------------------------------------ [ensemble]
    Key(
        "ensemble",
        "files",
        "list",
        REQUIRED,
        "globs of the files to read (relative to the scene file's folder); every frame is "
        "one packing, in file order",
    ),
    Key(
        "ensemble",
        "format",
        "str",
        "auto",
        "file format ('auto': from the file name)",
        choices=ENSEMBLE_FORMATS,
    ),
    Key(
        "ensemble",
        "relax",
        "bool",
        False,
        "re-minimise each packing under the harmonic law before measuring (else as given)",
    ),
    Key(
        "ensemble",
        "max_residual",
        "float",
        1e-6,
        "largest force-balance residual (relative to the mean contact force) a packing may "
        "have to be measured; the others are listed and left out",
        lo=0.0,
        lo_open=True,
    ),
    Key(
        "ensemble",
        "length_scale",
        "float",
        1.0,
        "multiplies every length read (file units -> the scene's units)",
        lo=0.0,
        lo_open=True,
    ),
    Key(
        "ensemble",
        "unit_box",
        "bool",
        False,
        "rescale each packing so that its cell has volume 1 (the native normalisation)",
    ),
    Key(
        "ensemble",
        "type_diameters",
        "list",
        None,
        'grain diameters per particle type, as "TYPE=DIAMETER" entries, for files that '
        "carry types but no sizes",
    ),
    # ------------------------------------------------------------------ [crystal]
    Key(
        "crystal",
        "lattice",
        "str",
        REQUIRED,
        "the crystal (its dimension must be dim; expected class: triangular isotropic, "
        "square_binary square, fcc and bcc cubic)",
        choices=tuple(LATTICES),
        note=", ".join(f"{k}: {v.dim}D" for k, v in LATTICES.items()),
    ),
    Key(
        "crystal",
        "cells",
        "ints",
        REQUIRED,
        "unit cells per axis: one integer, or one per axis (n = sites per cell x cells)",
        lo=1,
    ),
    Key(
        "crystal",
        "delta",
        "float",
        0.0,
        "size polydispersity: relative standard deviation of the radii (uniform "
        "distribution), 0 = one size per site",
        lo=0.0,
        hi=0.5,
    ),
    Key(
        "crystal",
        "rotation",
        "rotation",
        "none",
        'orientation of lattice and cell: "none"; an angle in radians (2D, counter-clockwise, '
        "the theta0 of the rotated classes); z-y-z Euler angles [alpha, beta, gamma] (3D); or "
        '"random": one orientation uniform on SO(d) from the scene seed, shared by every '
        "packing (the correlations are pooled on one q lattice)",
    ),
    Key(
        "crystal",
        "vacancies",
        "float",
        0.0,
        "fraction of the sites left empty, drawn per packing",
        lo=0.0,
        note="< 1",
    ),
    Key(
        "crystal",
        "displacement",
        "float",
        0.0,
        "random displacement of each site before minimisation: standard deviation per "
        "component in units of the nearest-neighbour distance",
        lo=0.0,
        hi=0.5,
    ),
)

_BY_TABLE: dict[str, dict[str, Key]] = {}
for _k in KEYS:
    _BY_TABLE.setdefault(_k.table, {})[_k.name] = _k


def key_default(path: str, dim: int, n: int = 1024, name: str | None = None):
    """The default of the key ``path`` (``"q_max"``, ``"correlations.n_theta"``, ...) for a
    scene of ``dim`` and ``n`` (None for required and unset keys)."""
    table, _, name_ = path.rpartition(".")
    return _BY_TABLE[table][name_].default_for({"dim": dim, "n": n, "name": name})


# ============================================================================ Scene
def _default(path: str):
    """The :class:`Scene` field default of a key: its value, or None for a rule (filled in
    by ``Scene.__post_init__`` from the rule)."""
    table, _, name_ = path.rpartition(".")
    d = _BY_TABLE[table][name_].default
    if isinstance(d, Rule) or d is REQUIRED:
        return None
    return tuple(d) if isinstance(d, (list, tuple)) else d


def _response_defaults() -> dict:
    return {k.name: k.default_for({}) for k in KEYS if k.table == "response"}


@dataclass(frozen=True)
class Scene:
    """A validated scene (the keys: ``KEYS``; ``vctg scene --template``).

    Field defaults come from the schema; a default that is a rule of ``dim`` / ``n``
    (``q_max``, ``classes``, ``n_theta``, ``n_phi``) is None here and filled in from the
    rule.  ``source``: the file it was read from; ``notes``: what the parser noted (renamed
    keys); neither is compared nor part of :meth:`to_dict` (what the scene *is*)."""

    name: str
    dim: int
    n: int
    phi: float | None
    A_G: float | None
    packings: int
    seed: int = _default("seed")
    measure: tuple = _default("measure")
    q_max: float | None = _default("q_max")
    classes: tuple | None = _default("classes")
    ftol: float = _default("ftol")
    workers: int = _default("workers")
    method: str = _default("method")
    bootstrap: int = _default("bootstrap")
    systematics: tuple = _default("systematics")
    n_theta: int | None = _default("correlations.n_theta")
    n_phi: int | None = _default("correlations.n_phi")
    estimator: str = _default("correlations.estimator")
    leak: str = _default("correlations.leak")
    response: dict = field(default_factory=_response_defaults)
    #: ``[ensemble]``: the files an imported ensemble is read from (empty: jam one)
    ensemble: dict = field(default_factory=dict)
    #: ``[crystal]``: the crystal the packings are (empty: amorphous packings)
    crystal: dict = field(default_factory=dict)
    screening: str = _default("screening")
    shear: dict = field(default_factory=dict)
    aspect: float | None = _default("aspect")
    description: str | None = _default("description")
    source: str | None = field(default=None, compare=False)
    notes: tuple = field(default=(), compare=False)

    def __post_init__(self):
        for attr, path in (
            ("q_max", "q_max"),
            ("classes", "classes"),
            ("n_theta", "correlations.n_theta"),
        ):
            if getattr(self, attr) is None:
                v = key_default(path, self.dim, self.n)
                object.__setattr__(self, attr, tuple(v) if isinstance(v, list) else v)
        if self.n_phi is None and self.dim == 3:
            object.__setattr__(self, "n_phi", key_default("correlations.n_phi", 3, self.n))

    @property
    def protocol(self) -> PointForceProtocol:
        """The point-force protocol of ``[response]`` (geometry only; lengths in units of L)."""
        r = self.response
        return PointForceProtocol(
            r0=r["r0"], a=r["a"], annulus=tuple(r["annulus"]), n_theta=r["n_theta"]
        )

    @property
    def subtract_mean(self) -> bool:
        """Whether the correlations subtract each packing's mean grain stress (estimator
        ``'paper'``)."""
        return self.estimator == "paper"

    @property
    def correlation_protocol(self) -> str:
        """Deprecated name of ``estimator``."""
        warnings.warn(
            "Scene.correlation_protocol is now Scene.estimator", DeprecationWarning, stacklevel=2
        )
        return self.estimator

    @property
    def models_leak(self) -> bool:
        """Whether the fit adds the measured mean-subtraction leak to the model."""
        return self.subtract_mean and self.leak == "model"

    @property
    def phi_nominal(self) -> float:
        return self.phi if self.phi is not None else self.n * self.A_G

    def to_dict(self) -> dict:
        """What the scene is (``fit.json``'s ``scene``): every field but ``source`` (where it
        was read from) and ``notes`` (what the parser noted), so that one scene gives one
        record however its path was typed."""
        d = asdict(self)
        del d["source"], d["notes"]
        d["measure"], d["classes"] = list(self.measure), list(self.classes)
        for k in ("shear", "aspect", "description", "ensemble", "crystal"):  # unset: as before
            if not d[k]:
                del d[k]
        return d

    @property
    def cell(self) -> Cell | None:
        """The periodic cell the packings are jammed in: None (the unit cube) or the
        :func:`~vctg_sim.packing.cell.aspect_cell` of ``aspect`` (a crystal scene's cell
        follows from its lattice: :func:`vctg_sim.packing.crystal.crystal_start`)."""
        return None if self.aspect is None else aspect_cell(self.dim, self.aspect)

    def crystal_protocol(self) -> dict | None:
        """A crystal scene's ``crystal`` argument of
        :func:`vctg_sim.ensemble.jammed_ensemble.make_ensemble` (None for other scenes):
        the ``[crystal]`` keys with ``rotation`` resolved -- ``"none"`` None, ``"random"``
        one rotation matrix drawn from ``numpy.random.default_rng(seed)`` with
        :func:`~vctg_sim.packing.crystal.random_rotation`, shared by every packing."""
        if not self.crystal:
            return None
        c = dict(self.crystal)
        rot = c["rotation"]
        if rot == "none":
            c["rotation"] = None
        elif rot == "random":
            c["rotation"] = random_rotation(self.dim, np.random.default_rng(self.seed)).tolist()
        return c

    @property
    def expected_class(self) -> str | None:
        """A crystal scene's expected symmetry class (``Lattice.expected_class``), else None."""
        return LATTICES[self.crystal["lattice"]].expected_class if self.crystal else None


# ============================================================================ parsing
def _suggest(key, known):
    m = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.5)
    if not m:
        m = [k for k in known if k.lower() == key.lower()]
    return f" (did you mean {m[0]!r}?)" if m else ""


def _check_keys(tbl, known, where, src):
    for k in tbl:
        if k not in known:
            raise SceneError(
                f"{src}: unknown key '{where}{k}'{_suggest(k, known)}; "
                f"known keys: {', '.join(sorted(known))}"
            )


#: keys whose allowed values :func:`check_jam_args` checks (worded as ``jam`` words them)
_CHOICES_CHECKED_BY_JAM = {"method"}


def _one_of(choices) -> str:
    if all(isinstance(c, int) for c in choices):
        return " or ".join(map(str, choices))
    return f"one of {list(choices)}"


def _typed(key: Key, v, src):
    """``v`` checked against the key's type, bounds and choices (SceneError naming it)."""
    name = key.path
    kind = key.kind
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise SceneError(f"{src}: key {name!r} must be an integer, got {v!r}")
    elif kind == "float":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SceneError(f"{src}: key {name!r} must be a finite number, got {v!r}")
        v = float(v)
    elif kind == "str":
        if not isinstance(v, str) or not v:
            raise SceneError(f"{src}: key {name!r} must be a non-empty string, got {v!r}")
    elif kind == "bool":
        if not isinstance(v, bool):
            raise SceneError(f"{src}: key {name!r} must be true or false, got {v!r}")
    elif kind == "list":
        v = [v] if isinstance(v, str) and name != "systematics" else v
        return v  # entries are checked by the key's own rule (_LIST_CHECKS)
    elif kind in ("pair", "ints", "rotation"):
        return v  # checked with the table (crystal: check_crystal_args)
    if key.choices is not None and v not in key.choices and name not in _CHOICES_CHECKED_BY_JAM:
        raise SceneError(f"{src}: key {name!r} must be {_one_of(key.choices)}, got {v!r}")
    lo, hi = key.lo, key.hi
    if lo is not None and (v <= lo if key.lo_open else v < lo):
        raise SceneError(
            f"{src}: key {name!r} must be {'>' if key.lo_open else '>='} {lo}, got {v!r}"
        )
    if hi is not None and v > hi:
        raise SceneError(f"{src}: key {name!r} must be <= {hi}, got {v!r}")
    return v


def _measure(v, ctx, src):
    if not isinstance(v, list) or not v or any(m not in MEASUREMENTS for m in v):
        raise SceneError(
            f"{src}: key 'measure' must be a non-empty list of {list(MEASUREMENTS)}, got {v!r}"
        )
    out = tuple(m for m in MEASUREMENTS if m in v)
    if "correlations" not in out:
        raise SceneError(
            f"{src}: key 'measure' must include 'correlations' (the fit of the "
            f"moduli needs them), got {list(out)!r}"
        )
    return out


def _classes(v, ctx, src):
    if not isinstance(v, list) or not v or not all(isinstance(c, str) for c in v):
        raise SceneError(f"{src}: key 'classes' must be a non-empty list of class names, got {v!r}")
    try:  # the classes the fitter supports, checked before anything is jammed
        return tuple(check_classes(v, ctx["dim"]))
    except ValueError as exc:
        raise SceneError(f"{src}: key 'classes': {exc}") from None


def _systematics(v, ctx, src):
    if not isinstance(v, list) or any(x not in SYSTEMATICS for x in v) or len(set(v)) != len(v):
        raise SceneError(
            f"{src}: key 'systematics' must be a list of distinct values from "
            f"{list(SYSTEMATICS)}, got {v!r}"
        )
    return tuple(x for x in SYSTEMATICS if x in v)


def _annulus(v, ctx, src):
    if (
        not isinstance(v, list)
        or len(v) != 2
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        or not 0 <= v[0] < v[1] <= 0.5
    ):
        raise SceneError(
            f"{src}: key 'response.annulus' must be [r_in, r_out] with "
            f"0 <= r_in < r_out <= 0.5, got {v!r}"
        )
    return [float(v[0]), float(v[1])]


#: keys whose value needs more than a type and bounds: (value, ctx, src) -> value
_CHECKS = {
    "measure": _measure,
    "classes": _classes,
    "systematics": _systematics,
    "response.annulus": _annulus,
}


def _read_table(tbl: dict, table: str, ctx: dict, src: str) -> dict:
    """Every key of ``table`` (given or default) into ``ctx`` (keyed by name); returns the
    values keyed by name."""
    out = {}
    for key in _BY_TABLE[table].values():
        if key.name in tbl:
            v = _typed(key, tbl[key.name], src)
            if key.path in _CHECKS:
                v = _CHECKS[key.path](v, ctx, src)
        elif key.default is REQUIRED:
            raise SceneError(f"{src}: missing required key {key.path!r}")
        else:
            v = key.default_for(ctx)
            if key.path in _CHECKS and v is not None:
                v = _CHECKS[key.path](v, ctx, src)
        out[key.name] = ctx[key.name] = v
    return out


def _sub_table(data: dict, table: str, src: str) -> dict:
    tbl = data.get(table, {})
    if not isinstance(tbl, dict):
        raise SceneError(f"{src}: '{table}' must be a table")
    return tbl


def _renamed(tbl: dict, table: str, src: str, notes: list) -> dict:
    """``tbl`` with renamed keys under their new names (each one noted in ``notes``)."""
    for (t, old), msg in _REPLACED_KEYS.items():
        if t == table and old in tbl:
            raise SceneError(f"{src}: key '{table}.{old}' {msg}")
    tbl = dict(tbl)
    for (t, old), new in RENAMED_KEYS.items():
        if t != table or old not in tbl:
            continue
        if new in tbl:
            raise SceneError(
                f"{src}: keys '{table}.{old}' and '{table}.{new}' are the same key "
                f"(the old and the new name); keep only '{table}.{new}'"
            )
        tbl[new] = tbl.pop(old)
        notes.append(
            f"{src}: key '{table}.{old}' is the old name of '{table}.{new}'; "
            f"rename it (the scene runs the same)"
        )
    return tbl


def _check_jamming(dim, n, phi, A_G, top, src):
    """The jamming keys, checked as :func:`~vctg_sim.packing.jam` checks them."""
    try:
        check_jammable(dim, phi if phi is not None else n * A_G)
    except ValueError as exc:
        raise SceneError(
            f"{src}: key '{'phi' if phi is not None else 'A_G'}': {exc} "
            "(a scene measures jammed solids)"
        ) from None
    try:  # the jamming arguments, checked as jam will check them (warnings pass through)
        check_jam_args(
            dim,
            n,
            phi,
            A_G,
            seed=top["seed"],
            ftol=top["ftol"],
            method=top["method"],
            cell=None if top["aspect"] is None else aspect_cell(dim, top["aspect"]),
        )
    except ValueError as exc:
        raise SceneError(f"{src}: {exc}") from None


def type_diameters(entries) -> dict | None:
    """``{type: diameter}`` from ``"TYPE=DIAMETER"`` entries (None for None); a type that
    is an integer is keyed by the integer.  ValueError for an entry that is not of that
    form with a diameter > 0."""
    if entries is None:
        return None
    out = {}
    for e in entries:
        t, eq, d = str(e).partition("=")
        t = t.strip()
        try:
            size = float(d)
        except ValueError:
            size = float("nan")
        if not (eq and t and size > 0.0):
            raise ValueError(f'entries must read "TYPE=DIAMETER" with a diameter > 0, got {e!r}')
        out[int(t) if t.lstrip("-").isdigit() else t] = size
    return out


def _type_diameters(entries, src):
    """:func:`type_diameters`' check, as a scene error naming the key."""
    try:
        type_diameters(entries)
    except ValueError as exc:
        raise SceneError(f"{src}: key 'ensemble.type_diameters' {exc}") from None


def _crystal_error(exc: ValueError, src: str) -> SceneError:
    """A :func:`~vctg_sim.packing.crystal.check_crystal_args` error as a scene error naming
    the key (its message starts with the argument's name)."""
    arg = str(exc).split(" ", 1)[0]
    key = f"crystal.{arg}" if arg in _BY_TABLE["crystal"] else arg
    return SceneError(f"{src}: key {key!r}: {exc}")


def _crystal_rotation(v, dim, src):
    """``crystal.rotation`` as :func:`~vctg_sim.packing.crystal.crystal_start` takes it."""
    if v in ("none", "random"):
        return v
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and dim == 2
    if isinstance(v, list) and dim == 3:
        flat = [x for row in v for x in (row if isinstance(row, list) else [row])]
        ok = bool(flat) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in flat
        )
    if not ok:
        what = "an angle in radians" if dim == 2 else "[alpha, beta, gamma] (z-y-z Euler angles)"
        raise SceneError(
            f'{src}: key \'crystal.rotation\' must be "none", "random" or {what} in {dim}D, '
            f"got {v!r}"
        )
    return float(v) if dim == 2 else v


def _crystal_table(data, tbl, ctx, src) -> dict:
    """The ``[crystal]`` keys (``ctx["n"]`` set from them; a given ``n`` must agree)."""
    _check_keys(tbl, set(_BY_TABLE["crystal"]), "crystal.", src)
    if "ensemble" in data:
        raise SceneError(f"{src}: [crystal] and [ensemble] exclude each other; remove one")
    c = _read_table(tbl, "crystal", {"dim": ctx["dim"]}, src)
    lat = LATTICES[c["lattice"]]
    if lat.dim != ctx["dim"]:
        raise SceneError(
            f"{src}: key 'crystal.lattice': {c['lattice']!r} is a {lat.dim}D lattice but "
            f"dim = {ctx['dim']}"
        )
    c["rotation"] = _crystal_rotation(c["rotation"], ctx["dim"], src)
    try:
        sites = crystal_sites(c["lattice"], c["cells"])
    except ValueError as exc:
        raise _crystal_error(exc, src) from None
    if not c["vacancies"] < 1.0:
        raise SceneError(f"{src}: key 'crystal.vacancies' must be < 1, got {c['vacancies']!r}")
    cells = c["cells"]
    c["cells"] = [int(cells)] * lat.dim if isinstance(cells, int) else [int(x) for x in cells]
    n = sites - int(round(c["vacancies"] * sites))
    if "n" in ctx and ctx["n"] != n:
        raise SceneError(
            f"{src}: key 'n' = {ctx['n']} contradicts [crystal]: {c['lattice']} with cells "
            f"{c['cells']} and vacancies {c['vacancies']:g} has {n} grains; remove 'n'"
        )
    ctx["n"] = n
    return c


def _check_crystal(c, top, src):
    """The crystal and minimiser keys, checked as
    :func:`~vctg_sim.packing.crystal.jam_crystal` checks them; ``phi`` must compress the
    crystal (above ``Lattice.phi_contact``: a scene measures jammed solids)."""
    lat = LATTICES[c["lattice"]]
    if not top["phi"] > lat.phi_contact:
        raise SceneError(
            f"{src}: key 'phi': phi = {top['phi']:.4g} does not compress the {c['lattice']} "
            f"crystal (its contacts close at phi = {lat.phi_contact:.4f}); raise phi"
        )
    rot = c["rotation"]
    try:
        check_crystal_args(
            c["lattice"],
            c["cells"],
            top["phi"],
            delta=c["delta"],
            rotation=None if rot == "none" else rot,
            vacancies=c["vacancies"],
            displacement=c["displacement"],
            seed=top["seed"],
            dim=lat.dim,
            ftol=top["ftol"],
            method=top["method"],
        )
    except ValueError as exc:
        raise _crystal_error(exc, src) from None


def parse_scene(data: dict, source: str = "<scene>", name: str | None = None) -> Scene:
    """Validate a scene table (as read from TOML) against ``KEYS`` and return a
    :class:`Scene`; ``name``: the default scene name (the file stem).

    Raises :class:`SceneError` naming ``source`` and the offending key.  A renamed key is
    accepted under its new name, noted in ``Scene.notes`` and warned about
    (:class:`FutureWarning`)."""
    src = source
    if not isinstance(data, dict):
        raise SceneError(f"{src}: a scene is a TOML table, got {type(data).__name__}")
    _check_keys(data, set(_BY_TABLE[""]) | set(TABLES), "", src)
    notes: list = []
    tables = {t: _renamed(_sub_table(data, t, src), t, src, notes) for t in TABLES}
    # dim and n first: every rule and most checks read them
    ctx: dict = {"name": name}
    for k in ("dim", "n"):
        key = _BY_TABLE[""][k]
        if k not in data:
            if k == "n" and "crystal" in data:  # follows from the crystal
                continue
            raise SceneError(f"{src}: missing required key {k!r}")
        ctx[k] = _typed(key, data[k], src)
    crystal = {}
    if "crystal" in data:
        crystal = _crystal_table(data, tables["crystal"], ctx, src)
        data = {**data, "n": ctx["n"]}
    dim, n = ctx["dim"], ctx["n"]
    ens_in = tables["ensemble"]
    _check_keys(ens_in, set(_BY_TABLE["ensemble"]), "ensemble.", src)
    ensemble = _read_table(ens_in, "ensemble", dict(ctx), src) if ens_in else {}
    if ensemble:
        _type_diameters(ensemble["type_diameters"], src)
        for k in ("phi", "A_G", "aspect"):
            if k in data:
                raise SceneError(
                    f"{src}: key {k!r} is not used with [ensemble] files (the packings are "
                    "read, not jammed); remove it"
                )
    elif crystal:
        for k in ("A_G", "aspect"):
            if k in data:
                raise SceneError(
                    f"{src}: key {k!r} is not used with [crystal] (give phi; the cell "
                    "follows from the lattice); remove it"
                )
        if "phi" not in data:
            raise SceneError(f"{src}: key 'phi' is required with [crystal]")
    elif ("phi" in data) == ("A_G" in data):
        raise SceneError(f"{src}: give exactly one of the keys 'phi' and 'A_G'")
    top = _read_table(data, "", ctx, src)
    phi, A_G = top["phi"], top["A_G"]
    if A_G is not None and not n * A_G <= 1.5:
        raise SceneError(
            f"{src}: key 'A_G' gives a nominal packing fraction n*A_G = {n * A_G:.4g} > 1.5"
        )
    if crystal:
        _check_crystal(crystal, top, src)
    elif not ensemble:
        _check_jamming(dim, n, phi, A_G, top, src)

    corr_in = tables["correlations"]
    _check_keys(corr_in, set(_BY_TABLE["correlations"]), "correlations.", src)
    if dim == 2 and "n_phi" in corr_in:
        # checked before the value: the key itself is the error in 2D
        _typed(_BY_TABLE["correlations"]["n_phi"], corr_in["n_phi"], src)
        raise SceneError(f"{src}: key 'correlations.n_phi' is only used in 3D")
    corr = _read_table(corr_in, "correlations", dict(ctx), src)
    if "leak" in corr_in and corr["estimator"] != "paper":
        raise SceneError(
            f"{src}: key 'correlations.leak' is only used with correlations.estimator = \"paper\""
        )

    resp_in = tables["response"]
    _check_keys(resp_in, set(_BY_TABLE["response"]), "response.", src)
    resp = _read_table(resp_in, "response", dict(ctx), src)
    for k in ("n_grid", "n_theta"):
        if resp[k] % 2:
            raise SceneError(f"{src}: key 'response.{k}' must be even, got {resp[k]}")
    if not resp["a"] > resp["r0"]:
        raise SceneError(f"{src}: key 'response.a' must be > response.r0")

    sh = tables["shear"]
    _check_keys(sh, set(_BY_TABLE["shear"]), "shear.", src)
    shear = {}
    if sh and crystal:
        raise SceneError(f"{src}: [shear] is not supported with [crystal]; remove one of them")
    if sh:
        shear = _read_table(sh, "shear", dict(ctx), src)
        try:
            strain_steps(shear["gamma"], shear["d_gamma"], ("shear.gamma", "shear.d_gamma"))
        except ValueError as exc:
            raise SceneError(f"{src}: key {exc}") from None
    for note in notes:
        warnings.warn(note, FutureWarning, stacklevel=2)
    return Scene(
        name=top["name"],
        dim=dim,
        n=n,
        phi=phi,
        A_G=A_G,
        packings=top["packings"],
        seed=top["seed"],
        measure=top["measure"],
        q_max=top["q_max"],
        classes=top["classes"],
        ftol=top["ftol"],
        workers=top["workers"],
        method=top["method"],
        bootstrap=top["bootstrap"],
        systematics=top["systematics"],
        n_theta=corr["n_theta"],
        n_phi=corr["n_phi"],
        estimator=corr["estimator"],
        leak=corr["leak"],
        response=resp,
        screening=top["screening"],
        shear=shear,
        ensemble=ensemble,
        crystal=crystal,
        aspect=top["aspect"],
        description=top["description"],
        source=source,
        notes=tuple(notes),
    )


def load_scene(path: Path | str) -> Scene:
    """Read and validate a scene TOML file (default name: the file stem)."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise SceneError(
            f"{path}: cannot read scene file ({exc.strerror or exc}); give the path of a "
            "scene TOML file or the name of a shipped scene (vctg scenes)"
        ) from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SceneError(f"{path}: not valid TOML ({exc}); fix the file") from None
    return parse_scene(data, source=str(path), name=path.stem)


# ============================================================================ documents
def _toml(v) -> str:
    """``v`` as a TOML value."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


def _default_text(key: Key) -> str:
    d = key.default
    if d is REQUIRED:
        return "required" + (f" (in [{key.table}])" if key.table else "")
    if isinstance(d, Rule):
        return d.text
    if d is None:
        return "unset"
    return _toml(d)


def _allowed_text(key: Key) -> str:
    parts = []
    if key.choices is not None:
        parts.append(
            ("each of " if key.kind == "list" else "") + ", ".join(_toml(c) for c in key.choices)
        )
    if key.lo is not None:
        parts.append(f"{'>' if key.lo_open else '>='} {key.lo_text or format(key.lo, 'g')}")
    if key.hi is not None:
        parts.append(f"<= {key.hi:g}")
    if key.dims != (2, 3):
        parts.append(f"{'/'.join(map(str, key.dims))}D only")
    if key.note:
        parts.append(key.note)
    return "; ".join(parts)


_KIND_TEXT = {
    "int": "integer",
    "float": "number",
    "str": "string",
    "bool": "boolean",
    "list": "list of strings",
    "pair": "[number, number]",
    "ints": "integer or [integer, ...]",
    "rotation": "string, number or [number, ...]",
}


def scene_reference_markdown() -> str:
    """The scene keys as a Markdown table (key, type, default, allowed values, meaning),
    generated from ``KEYS``; ends with a newline."""
    esc = lambda s: s.replace("|", "\\|")  # noqa: E731 - a cell escape, used below only
    rows = [
        "| key | type | default | allowed | meaning |",
        "|---|---|---|---|---|",
    ]
    for key in KEYS:
        rows.append(
            f"| `{key.path}` | {_KIND_TEXT[key.kind]} | {esc(_default_text(key))} | "
            f"{esc(_allowed_text(key))} | {esc(key.help)} |"
        )
    tables = "; ".join(f"`[{t}]` {what}" for t, what in TABLES.items())
    renamed = ", ".join(f"`{t}.{old}` → `{t}.{new}`" for (t, old), new in RENAMED_KEYS.items())
    return (
        "\n".join(rows)
        + f"\n\nTables (all optional): {tables}.  Unknown keys are errors.  "
        + f"Renamed keys (the old name still runs, with a note): {renamed}.\n"
    )


#: the required keys' values in a template (a working example; edit them)
_TEMPLATE_REQUIRED = {
    2: {"n": 1024, "phi": 0.88, "packings": 16},
    3: {"n": 1024, "phi": 0.69, "packings": 6},
}


def _template_key(key: Key, value, active: bool, tag: str) -> list:
    """The help of ``key`` as comment lines, then ``key = value  # tag`` (commented out
    unless ``active``)."""
    allowed = _allowed_text(key)
    text = key.help + (f" [{allowed}]" if allowed else "")
    lines = textwrap.wrap(text, 88, initial_indent="# ", subsequent_indent="#   ")
    line = f"{'' if active else '# '}{key.name} = {_toml(value)}"
    return lines + [f"{line:<36} # {tag}" if tag else line]


def scene_template(dim: int = 2) -> str:
    """A commented TOML scene for ``dim`` with every key at its default (required keys at a
    working example value), generated from ``KEYS``.  A key that is unset by default,
    or whose default is a rule of something other than ``dim``, is commented out (showing
    its rule and, where it has one, its value here), so the text parses back to the scene
    its defaults give."""
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    req = _TEMPLATE_REQUIRED[dim]
    ctx = {
        "dim": dim,
        "n": req["n"],
        "name": None,
        "gamma": 0.1,
        "files": ["packings/*.gsd"],
        "lattice": "triangular" if dim == 2 else "fcc",
        "cells": [16, 9] if dim == 2 else 6,
    }
    out = [
        f"# vctg scene, {dim}D: every key at its default (vctg scene --template --dim {dim}).",
        "# Required keys hold example values; a commented-out key is unset or follows its rule.",
        "# The reference of the keys: vctg scene --reference.",
    ]
    current = ""
    for key in KEYS:
        if dim not in key.dims:
            continue
        if key.table != current:
            current = key.table
            # a table that replaces jamming is shown commented out, whole
            hash_ = "# " if key.table in PROTOCOL_TABLES else ""
            out += ["", f"{hash_}[{key.table}]  # optional: {TABLES[key.table]}"]
        out.append("")
        d = key.default
        if key.table in PROTOCOL_TABLES:
            value = ctx[key.name] if d is REQUIRED else key.default_for(ctx)
            what = f"required in [{key.table}]" if d is REQUIRED else "default"
            out += _template_key(key, "..." if value is None else value, False, what)
        elif key.name == "dim":
            out += _template_key(key, dim, True, "required")
        elif d is REQUIRED and key.table == "":
            out += _template_key(key, req[key.name], True, "required")
        elif key.path == "phi":
            out += _template_key(key, req["phi"], True, "required unless A_G is given")
        elif d is REQUIRED:  # required in an optional table that the template leaves empty
            out += _template_key(key, ctx[key.name], False, f"required in [{key.table}]")
        elif d is None:
            example = {"A_G": req["phi"] / req["n"], "aspect": 1.5}.get(key.name, "...")
            out += _template_key(key, example, False, "unset by default")
        elif isinstance(d, Rule) and set(d.needs) - {"dim"}:
            out += _template_key(key, d.fn(ctx), False, f"default: {d.text}")
        elif key.path == "correlations.leak":  # given with the default estimator it is refused
            out += _template_key(key, key.default_for(ctx), False, 'default; with "paper" only')
        else:
            out += _template_key(key, key.default_for(ctx), True, "")
    return "\n".join(out) + "\n"
