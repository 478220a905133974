"""Style and fixed layout shared by the scene figures (:mod:`vctg_sim.scene.figures`,
:mod:`vctg_sim.scene.figures_mechanics`, :mod:`vctg_sim.scene.figures_shear`).

Every panel sits at a position computed in inches (:class:`Sheet`), not by a layout engine:
a layout engine measures every text of a 60-panel figure several times before it draws it
once, which is most of the time such a figure takes.  The margins leave room for tick labels
of up to about seven characters at :data:`FONT` sizes (all >= 8 pt at the saved size).

Colour: a colour-mapped quantity whose plotted values are all >= 0 gets the sequential map
:data:`SEQUENTIAL` from 0 to its maximum; a signed one the diverging :data:`DIVERGING`
with symmetric limits (:func:`colour_scale`).  Lines use the Okabe-Ito palette.
"""

from __future__ import annotations

import contextlib
import gc
import textwrap
from dataclasses import dataclass

import numpy as np

from vctg_theory.fileio import atomic_write

__all__ = [
    "FONT",
    "DPI",
    "OKABE_ITO",
    "DIVERGING",
    "SEQUENTIAL",
    "NO_DATA",
    "pyplot",
    "drawing",
    "warm_up",
    "ColourScale",
    "colour_scale",
    "Sheet",
    "caption_height",
    "map_grid",
    "line_grid",
    "style_axes",
    "panel_title",
    "attach_colourbar",
    "zero_panel",
    "legend_below",
    "save",
]

#: font sizes (pt) at the saved size: ticks, axis labels, panel titles, captions
FONT = {"tick": 8.0, "label": 8.5, "title": 9.0, "header": 9.5, "caption": 9.5}
#: resolution of the saved PNGs (dots per inch)
DPI = 120
#: colour-blind-safe qualitative palette (Okabe & Ito 2008), black first
OKABE_ITO = ("#000000", "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442")
#: signed quantities: symmetric limits, white at zero
DIVERGING = "RdBu_r"
#: non-negative quantities: white at zero to dark red at the maximum
SEQUENTIAL = "Reds"
#: grey of the cells without data (q = 0, ``|q| > q_max``); outside both colour maps
NO_DATA = "0.72"
#: text height per line of a caption or legend row (inches per pt of font size)
_LINE = 1.32 / 72


def pyplot():
    """``matplotlib.pyplot`` on the off-screen Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


@contextlib.contextmanager
def drawing():
    """Within the block the cyclic garbage collector is off: drawing a figure allocates
    some 10^5 linked objects, and each collection pass would walk the whole heap (numpy,
    sympy, every kernel) again -- about a fifth of the drawing time.  The figures' garbage
    waits for the first collection after the block."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def warm_up() -> None:
    """Load the fonts and build the mathtext parser once (a tiny figure drawn off screen),
    so that worker processes forked afterwards start with them."""
    plt = pyplot()
    fig = plt.figure(figsize=(1, 1), dpi=DPI)
    ax = fig.add_axes([0.3, 0.3, 0.6, 0.6])
    ax.set_xlabel(r"$q_x$ ($2\pi/L$) −", fontsize=FONT["label"])
    ax.set_title("0", fontsize=FONT["title"])
    fig.canvas.draw()
    plt.close(fig)


@dataclass(frozen=True)
class ColourScale:
    """A colour map and its limits: ``kind`` is ``"sequential"`` (``vmin = 0``) or
    ``"diverging"`` (``vmin = -vmax``); ``extend`` the colour-bar arrows (``"neither"``,
    ``"max"``, ``"both"``) when values lie beyond the limits."""

    kind: str
    vmin: float
    vmax: float
    extend: str = "neither"

    @property
    def cmap(self):
        cm = pyplot().get_cmap(SEQUENTIAL if self.kind == "sequential" else DIVERGING)
        return cm.with_extremes(bad=NO_DATA)

    def kwargs(self) -> dict:
        """``cmap``, ``vmin``, ``vmax`` for ``imshow``/``scatter``."""
        return {"cmap": self.cmap, "vmin": self.vmin, "vmax": self.vmax}


def _finite(arrays, mask=None):
    """Every finite value of ``arrays`` (flat); ``mask`` (broadcast to each): left out."""
    parts = []
    for a in arrays:
        a = np.asarray(a, float)
        if mask is not None:
            a = a[~np.broadcast_to(mask, a.shape)]
        parts.append(a[np.isfinite(a)].ravel())
    return np.concatenate(parts) if parts else np.zeros(0)


def colour_scale(*arrays, percentile=None, exclude=None) -> ColourScale:
    """One scale spanning every finite value of ``arrays`` (any shapes).

    All values >= 0: sequential from 0; otherwise diverging, symmetric.  ``percentile``
    (e.g. 99): the limit is that percentile of ``|v|`` instead of the maximum, and the colour
    bar gets arrows where values lie beyond it; ``exclude`` (a boolean mask broadcast to every
    array, True = left out of the limit, e.g. the cells of the forced grains) removes values
    from the limit only -- they are still drawn (and counted for the arrows)."""
    every = _finite(arrays)
    used = every if exclude is None else _finite(arrays, exclude)
    if used.size == 0:
        used = every
    kind = "sequential" if every.size and every.min() >= 0 else "diverging"
    mag = np.abs(used)
    if mag.size == 0:
        lim = 0.0
    elif percentile is None:
        lim = float(mag.max())
    else:
        lim = float(np.percentile(mag, percentile))
    lim = lim if lim > 0 else (float(np.abs(every).max()) if every.size else 0.0) or 1.0
    over = bool(every.size and every.max() > lim * (1 + 1e-12))
    under = bool(kind == "diverging" and every.size and every.min() < -lim * (1 + 1e-12))
    if kind == "sequential":
        return ColourScale(kind, 0.0, lim, "max" if over else "neither")
    extend = {(True, True): "both", (True, False): "max", (False, True): "min"}
    return ColourScale(kind, -lim, lim, extend.get((over, under), "neither"))


def caption_height(text: str, width_in: float, fontsize: float = FONT["caption"]):
    """``(wrapped text, height in inches)`` of a caption across ``width_in``."""
    chars = max(40, int(width_in * 72 / (0.52 * fontsize)))
    wrapped = textwrap.fill(text, chars)
    return wrapped, (wrapped.count("\n") + 1) * fontsize * _LINE + 0.12


class Sheet:
    """A figure of fixed size whose axes are placed in inches from its top-left corner."""

    def __init__(self, width: float, height: float):
        # at the saved resolution from the start: text is laid out (and mathtext parsed) once
        self.fig = pyplot().figure(figsize=(width, height), dpi=DPI)
        self.width, self.height = width, height

    def axes(self, left: float, top: float, w: float, h: float, **kw):
        """An axes ``w`` x ``h`` inches whose top-left corner is ``(left, top)`` inches
        from the figure's top-left corner."""
        W, H = self.width, self.height
        return self.fig.add_axes([left / W, 1 - (top + h) / H, w / W, h / H], **kw)

    def text(self, left: float, top: float, s: str, **kw):
        """Figure text anchored at ``(left, top)`` inches from the top-left corner."""
        return self.fig.text(left / self.width, 1 - top / self.height, s, **kw)

    def caption(self, wrapped: str):
        """The caption (from :func:`caption_height`) centred at the top."""
        return self.text(
            self.width / 2, 0.06, wrapped, ha="center", va="top", fontsize=FONT["caption"]
        )


# horizontal room of a map panel's y tick labels and label, of a colour bar with its tick
# labels and label, and vertical room of a row's titles and x tick labels (inches)
_Y_ROOM, _CB_PAD, _CB_W, _CB_ROOM = 0.68, 0.06, 0.11, 0.72
_HEAD, _TITLE_ROOM, _X_ROOM, _ROW_GAP, _EDGE = 0.2, 0.22, 0.44, 0.12, 0.12


def map_grid(n_cells, per_row, panel_w, panel_h, caption, panels=2, ticks=True, key=None):
    """A grid of ``n_cells`` cells, ``per_row`` in a row; a cell is ``panels`` map panels
    side by side (the later ones drawn without y ticks: they have the first one's y axis) and
    a colour bar right of the last (``panels`` a tuple: the count per cell column).

    ``ticks`` False: panels without axes (sky maps): no room for ticks, and instead of one
    axes per panel a single axes-free canvas over the whole figure (``sheet.canvas``, data
    coordinates in inches from the top-left corner, y downwards) on which every panel is
    drawn -- one artist list instead of forty axes.  ``key = (w, h)``: a ``w`` x ``h`` inch
    space left of the caption (``sheet.key``: its ``(left, top, w, h)``), the caption
    left-aligned beside it.

    Returns ``(sheet, cells)``, ``cells[k] = {"axes": [ax, ...], "rects": [(left, top, w,
    h), ...], "cax": ax, "header": (x, y)}`` (``axes`` empty on a canvas) with ``header`` the
    point (inches from the top left) where a cell title can be centred above the panel
    titles."""
    counts = tuple(panels) if isinstance(panels, (tuple, list)) else (panels,) * per_row
    y_room = _Y_ROOM if ticks else 0.1
    gap = 0.1 if ticks else 0.12

    def cell_w(m):
        return y_room + m * panel_w + (m - 1) * gap + _CB_PAD + _CB_W + _CB_ROOM

    row_h = _HEAD + _TITLE_ROOM + panel_h + (_X_ROOM if ticks else 0.06) + _ROW_GAP
    width = sum(cell_w(m) for m in counts) + _EDGE
    key_w, key_h = key if key else (0.0, 0.0)
    text, cap_h = caption_height(caption, width - key_w - 0.4)
    band = max(cap_h, key_h + 0.12)
    nrow = int(np.ceil(n_cells / per_row))
    sheet = Sheet(width, band + nrow * row_h + 0.06)
    if not ticks:
        sheet.canvas = sheet.axes(0, 0, sheet.width, sheet.height)
        sheet.canvas.set_axis_off()
        sheet.canvas.set_xlim(0, sheet.width)
        sheet.canvas.set_ylim(sheet.height, 0)
    if key:
        sheet.key = (0.25, 0.08, key_w, key_h)
        sheet.text(key_w + 0.45, 0.06, text, ha="left", va="top", fontsize=FONT["caption"])
    else:
        sheet.caption(text)
    cells = []
    for k in range(n_cells):
        r, c = divmod(k, per_row)
        m = counts[c]
        x0 = _EDGE / 2 + sum(cell_w(j) for j in counts[:c]) + y_room
        top = band + r * row_h + _HEAD + _TITLE_ROOM
        rects = [(x0 + j * (panel_w + gap), top, panel_w, panel_h) for j in range(m)]
        axs = [sheet.axes(*r) for r in rects] if ticks else []
        right = x0 + m * panel_w + (m - 1) * gap
        cax = sheet.axes(right + _CB_PAD, top, _CB_W, panel_h)
        hx = x0 + (m * panel_w + (m - 1) * gap) / 2
        cells.append(
            {"axes": axs, "rects": rects, "cax": cax, "header": (hx, top - _TITLE_ROOM - 0.02)}
        )
    return sheet, cells


def line_grid(nrow, ncol, panel_w, panel_h, caption, legend_rows=0, y_room=0.78):
    """``(sheet, axes [nrow][ncol])``: line-plot panels with room for titles, tick labels and
    axis labels, and ``legend_rows`` rows of a legend below them (:func:`legend_below`)."""
    width = ncol * (y_room + panel_w) + 0.25
    text, cap_h = caption_height(caption, width - 0.3)
    row_h = _TITLE_ROOM + panel_h + _X_ROOM + 0.06 + _ROW_GAP
    leg_h = legend_rows * FONT["label"] * _LINE * 1.3 + (0.1 if legend_rows else 0.0)
    sheet = Sheet(width, cap_h + nrow * row_h + leg_h - _ROW_GAP + 0.08)
    sheet.caption(text)
    sheet.legend_top = cap_h + nrow * row_h - _ROW_GAP
    axs = [
        [
            sheet.axes(
                c * (y_room + panel_w) + y_room, cap_h + r * row_h + _TITLE_ROOM, panel_w, panel_h
            )
            for c in range(ncol)
        ]
        for r in range(nrow)
    ]
    return sheet, axs


def panel_title(ax, text, **kw):
    """A panel title at a fixed height (an automatic one measures the axes' tick labels)."""
    return ax.set_title(text, fontsize=FONT["title"], y=1.0, pad=4.0, **kw)


def style_axes(ax) -> None:
    ax.tick_params(labelsize=FONT["tick"])
    ax.xaxis.label.set_fontsize(FONT["label"])
    ax.yaxis.label.set_fontsize(FONT["label"])


def attach_colourbar(sheet, mappable, cax, label, extend="neither"):
    """The colour bar of ``mappable`` in ``cax`` (right of its panel, the panel's height)."""
    plt = pyplot()
    cb = sheet.fig.colorbar(mappable, cax=cax, extend=extend, extendfrac=0.06)
    cb.locator = plt.MaxNLocator(4)
    fmt = plt.ScalarFormatter()
    fmt.set_powerlimits((-3, 4))
    cb.formatter = fmt
    cb.update_ticks()
    cb.set_label(label, fontsize=FONT["label"])
    cb.ax.tick_params(labelsize=FONT["tick"])
    cb.ax.yaxis.get_offset_text().set_fontsize(FONT["tick"])
    return cb


def zero_panel(ax, note):
    """A panel whose quantity vanishes identically: no colour map, the ``note`` instead."""
    ax.set_facecolor("white")
    ax.text(
        0.5,
        0.5,
        note,
        transform=ax.transAxes,
        ha="center",
        va="center",
        fontsize=FONT["label"],
        color="0.25",
        wrap=False,
    )


def legend_below(sheet, handles, labels, ncol):
    """A legend centred below the panels (in the room :func:`line_grid` left for it)."""
    return sheet.fig.legend(
        handles,
        labels,
        loc="upper center",
        bbox_to_anchor=(0.5, 1 - (sheet.legend_top + 0.02) / sheet.height),
        ncol=ncol,
        fontsize=FONT["label"],
        frameon=False,
        handlelength=2.4,
        columnspacing=1.4,
    )


def save(fig, path, dpi=DPI):
    """Write ``fig`` to ``path`` as PNG, atomically (a reader never sees half a figure),
    and close it; with ``path`` None return the open figure instead (tests)."""
    if path is None:
        return fig
    atomic_write(path, lambda fh: fig.savefig(fh, dpi=dpi, format="png"))
    pyplot().close(fig)
    return str(path)
