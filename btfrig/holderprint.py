"""``btfrig holder print``: the holder's plate drawn at scale, to print and build (SVG or PDF).

The drawing is a list of primitives in millimetres on a page whose origin is its top-left
corner (+x right, +y down, as SVG): the grey plate, the sample opening to cut out (dashed),
every marker with its white quiet zone and its black modules straight from OpenCV's
dictionary (:func:`btfrig.holder.marker_bits`), a 50 mm scale bar and a text label (holder
name, dictionary, sizes, "print at 100 %"). The frontal view's +y is up on the page, so
marker 0 is top-left as in :mod:`btfrig.holder`'s drawing.

Below that, the three calibration inserts that take the sample's place in the opening, each
an outline of the opening's size at scale with a label: the white reference (plain), the
colour chart (its 24 patch outlines at :func:`btfrig.holder.chart_patch_centres`, numbered
1-24 in ColorChecker order) and the chessboard (its squares filled, top-left black, at the
positions :func:`btfrig.holder.chessboard_corners` assumes: print it and glue it on its insert).
Every insert's outline, patch and board rectangle carries an ``id`` (``insert-white``,
``insert-chart``, ``insert-chessboard``, ``chart-patch-K``, ``chessboard``) in the SVG.

SVG: ``width``/``height`` in mm and a ``viewBox`` in mm, so 1 user unit = 1 mm. PDF:
matplotlib's PDF backend on a figure of the page's size in inches (vector output; PDF
points are 1/72 inch). Either file is written atomically (:func:`btfrig.fileio.atomic_write`).

Layer: bottom (imports :mod:`btfrig.holder`, :mod:`btfrig.fileio`, :mod:`btfrig.errors`).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from btfrig.errors import ConfigError
from btfrig.fileio import atomic_write
from btfrig.holder import HolderLayout, marker_bits

__all__ = ["Rect", "Text", "holder_drawing", "holder_figure", "page_size_mm", "plate_origin_mm", "svg_text",
           "pdf_bytes", "print_holder", "insert_origin_mm", "MARGIN_MM", "FOOTER_MM", "SCALE_BAR_MM",
           "INSERT_LABEL_MM", "INSERT_GAP_MM", "INSERTS"]

#: White border around the plate on the page, mm.
MARGIN_MM = 10.0
#: Room below the plate for the scale bar and the label, mm.
FOOTER_MM = 24.0
#: Length of the scale bar, mm.
SCALE_BAR_MM = 50.0
#: Room above each insert for its label, and between inserts, mm.
INSERT_LABEL_MM = 8.0
INSERT_GAP_MM = 10.0
#: The inserts in page order (left to right): the ``id`` suffix and the target's name.
INSERTS = ("white", "chart", "chessboard")


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle, mm, page frame (top-left ``x, y``); ``fill``/``stroke`` are '#rrggbb' or None."""

    x: float
    y: float
    w: float
    h: float
    fill: str | None = "#000000"
    stroke: str | None = None
    stroke_mm: float = 0.0
    dash_mm: float = 0.0
    id: str | None = None  # the SVG element's id (the inserts and their parts)


@dataclass(frozen=True)
class Text:
    """A line of text: baseline at ``y``, starting at ``x`` (mm), ``size_mm`` tall."""

    x: float
    y: float
    text: str
    size_mm: float = 3.5


def page_size_mm(layout: HolderLayout) -> tuple[float, float]:
    """Page (width, height), mm: the plate, a margin around it, the footer and the row of inserts."""
    p, o = layout.plate_size * 1e3, layout.opening_size * 1e3
    row = len(INSERTS) * o + (len(INSERTS) - 1) * INSERT_GAP_MM
    return max(p, row) + 2 * MARGIN_MM, p + 2 * MARGIN_MM + FOOTER_MM + INSERT_LABEL_MM + o


def insert_origin_mm(layout: HolderLayout, name: str) -> tuple[float, float]:
    """Page position (mm) of insert ``name``'s (one of :data:`INSERTS`) top-left corner; the insert is the
    opening's square, its centre the sample-local origin of a target in the opening."""
    p, o = layout.plate_size * 1e3, layout.opening_size * 1e3
    k = INSERTS.index(name)
    return MARGIN_MM + k * (o + INSERT_GAP_MM), MARGIN_MM + p + FOOTER_MM + INSERT_LABEL_MM


def plate_origin_mm(layout: HolderLayout) -> tuple[float, float]:
    """Page position (mm) of the plate's top-left corner; the sample-local origin is at ``+ plate / 2``."""
    return MARGIN_MM, MARGIN_MM


def _grey(reflectance: float) -> str:
    # sRGB encoding of the plate's reflectance, so the print looks like the plate it stands for
    v = float(np.clip(reflectance, 0.0, 1.0))
    s = 12.92 * v if v <= 0.0031308 else 1.055 * v ** (1 / 2.4) - 0.055
    k = int(round(255 * s))
    return f"#{k:02x}{k:02x}{k:02x}"


def holder_drawing(layout: HolderLayout) -> list:
    """The primitives (:class:`Rect`, :class:`Text`) of the holder's page, in drawing order."""
    mm = 1e3
    P = layout.plate_size * mm
    x0, y0 = plate_origin_mm(layout)
    cx0, cy0 = x0 + P / 2, y0 + P / 2  # page position of the sample-local origin

    def page(x, y):  # sample-local mm -> page mm
        return cx0 + x, cy0 - y

    out: list = [Rect(x0, y0, P, P, fill=_grey(layout.plate_reflectance), stroke="#000000", stroke_mm=0.2)]
    o = layout.opening_size * mm
    ox, oy = page(-o / 2, o / 2)
    out.append(Rect(ox, oy, o, o, fill="#ffffff", stroke="#000000", stroke_mm=0.3, dash_mm=2.0))
    out.append(Text(ox + 3, oy + 6, f"opening {o:g} x {o:g} mm: cut out", 3.0))
    s, q = layout.marker_size * mm, layout.marker_margin * mm
    n = layout.marker_modules
    module = s / n
    for i, (cx, cy) in enumerate(layout.marker_centres * mm):
        zx, zy = page(cx - s / 2 - q, cy + s / 2 + q)
        out.append(Rect(zx, zy, s + 2 * q, s + 2 * q, fill="#ffffff"))
        bits = marker_bits(i, layout)  # True = white, row 0 at +y (the top on the page)
        mx, my = page(cx - s / 2, cy + s / 2)
        for r in range(n):
            c = 0
            while c < n:  # one rectangle per run of black modules in a row
                if bits[r, c]:
                    c += 1
                    continue
                c1 = c
                while c1 < n and not bits[r, c1]:
                    c1 += 1
                out.append(Rect(mx + c * module, my + r * module, (c1 - c) * module, module))
                c = c1
    # scale bar: a bar of SCALE_BAR_MM with 10 mm ticks, then the label
    by = y0 + P + 8.0
    out.append(Rect(x0, by, SCALE_BAR_MM, 1.0))
    for k in range(int(SCALE_BAR_MM // 10) + 1):
        out.append(Rect(x0 + 10 * k - 0.15, by - 2.0, 0.3, 2.0))
    out.append(Text(x0 + SCALE_BAR_MM + 3, by + 1.0, f"{SCALE_BAR_MM:g} mm", 3.0))
    out.append(Text(x0, by + 7.5, f"{layout.name}: plate {P:g} x {P:g} mm, {layout.n_markers} markers "
                                  f"{layout.aruco_dict} ids 0-{layout.n_markers - 1}, {s:g} mm "
                                  f"({n} x {module:g} mm modules), quiet zone {q:g} mm", 3.0))
    out.append(Text(x0, by + 12.5, "print at 100 % (no fit-to-page); check the scale bar; +y (top) is up; "
                                   "marker i has id i", 3.0))
    out += _inserts(layout)
    return out


def _inserts(layout: HolderLayout) -> list:
    """The calibration inserts' primitives (module docstring), each in the opening's square."""
    from btfrig.holder import WHITE_REFLECTANCE, chart_patch_centres

    mm = 1e3
    o = layout.opening_size * mm
    out: list = []
    labels = {
        "white": f"white reference insert: {o:g} x {o:g} mm, diffuse, reflectance {WHITE_REFLECTANCE:g}",
        "chart": (f"colour chart insert: 6 x 4 ColorChecker patches of {layout.chart_patch * mm:g} mm, "
                  f"pitch {layout.chart_pitch * mm:g} mm"),
        "chessboard": (f"chessboard insert: {layout.board_squares} x {layout.board_squares} squares of "
                       f"{layout.board_square * mm:g} mm, top-left black"),
    }
    for name in INSERTS:
        ix, iy = insert_origin_mm(layout, name)
        cx, cy = ix + o / 2, iy + o / 2  # the insert's centre: the sample-local origin

        def page(x, y):
            return cx + x, cy - y

        out.append(Rect(ix, iy, o, o, fill="#ffffff", stroke="#000000", stroke_mm=0.3, id=f"insert-{name}"))
        out.append(Text(ix, iy - 2.0, labels[name], 2.2))
        if name == "chart":
            a = layout.chart_patch * mm
            for k, (px, py) in enumerate(chart_patch_centres(layout) * mm):
                x, y = page(px - a / 2, py + a / 2)
                out.append(Rect(x, y, a, a, fill=None, stroke="#000000", stroke_mm=0.2, id=f"chart-patch-{k}"))
                out.append(Text(x + 1.0, y + 3.5, str(k + 1), 2.5))
        elif name == "chessboard":
            n, q = layout.board_squares, layout.board_square * mm
            bx, by = page(-n * q / 2, n * q / 2)
            out.append(Rect(bx, by, n * q, n * q, fill=None, stroke="#000000", stroke_mm=0.1, id="chessboard"))
            for r in range(n):
                for c in range(n):
                    if (r + c) % 2 == 0:  # top-left black (btfrig.holder.chessboard_corners)
                        out.append(Rect(bx + c * q, by + r * q, q, q))
    return out


def _f(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".")


def svg_text(layout: HolderLayout) -> str:
    """The holder page as SVG text, 1 user unit = 1 mm."""
    w, h = page_size_mm(layout)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<svg xmlns="http://www.w3.org/2000/svg" width="{_f(w)}mm" height="{_f(h)}mm" '
             f'viewBox="0 0 {_f(w)} {_f(h)}">',
             f'<title>{escape(layout.name)} (btfrig holder, 1 unit = 1 mm)</title>',
             f'<rect x="0" y="0" width="{_f(w)}" height="{_f(h)}" fill="#ffffff"/>']
    for p in holder_drawing(layout):
        if isinstance(p, Rect):
            attrs = ([f'id="{p.id}"'] if p.id else []) + [
                f'x="{_f(p.x)}" y="{_f(p.y)}" width="{_f(p.w)}" height="{_f(p.h)}"', f'fill="{p.fill or "none"}"']
            if p.stroke:
                attrs.append(f'stroke="{p.stroke}" stroke-width="{_f(p.stroke_mm)}"')
                if p.dash_mm:
                    attrs.append(f'stroke-dasharray="{_f(p.dash_mm)} {_f(p.dash_mm)}"')
            else:
                attrs.append('shape-rendering="crispEdges"')
            lines.append(f'<rect {" ".join(attrs)}/>')
        else:
            lines.append(f'<text x="{_f(p.x)}" y="{_f(p.y)}" font-family="sans-serif" '
                         f'font-size="{_f(p.size_mm)}">{escape(p.text)}</text>')
    lines.append("</svg>")
    return "\n".join(lines) + "\n"


def holder_figure(layout: HolderLayout):
    """The holder page as a matplotlib Figure of the page's size (inches = mm / 25.4), axes in page mm.

    :func:`pdf_bytes` saves it as PDF; saved with Agg at a dpi it is a raster of the same drawing.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    w, h = page_size_mm(layout)
    fig = Figure(figsize=(w / 25.4, h / 25.4))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)  # page frame: y down
    ax.set_axis_off()
    pt_per_mm = 72 / 25.4
    for p in holder_drawing(layout):
        if isinstance(p, Rect):
            ax.add_patch(Rectangle((p.x, p.y), p.w, p.h, facecolor=p.fill or "none",
                                   edgecolor=p.stroke or "none", linewidth=p.stroke_mm * pt_per_mm,
                                   linestyle=(0, (p.dash_mm, p.dash_mm)) if p.dash_mm else "solid",
                                   antialiased=bool(p.stroke)))
        else:
            ax.text(p.x, p.y, p.text, fontsize=p.size_mm * pt_per_mm, family="sans-serif", va="baseline")
    return fig


def pdf_bytes(layout: HolderLayout) -> bytes:
    """The holder page as a one-page vector PDF of the page's size (matplotlib's PDF backend)."""
    from matplotlib.backends.backend_pdf import FigureCanvasPdf

    fig = holder_figure(layout)
    FigureCanvasPdf(fig)
    buf = io.BytesIO()
    # no bbox_inches="tight": the page must keep its size for the print to be at scale
    fig.savefig(buf, format="pdf", metadata={"Title": f"{layout.name} (btfrig holder)", "Creator": "btfrig"})
    return buf.getvalue()


def print_holder(layout: HolderLayout, out) -> Path:
    """Write the holder page to ``out`` (``.svg`` or ``.pdf``, by the suffix); returns the path.

    Raises
    ------
    ConfigError
        For another suffix (one line naming it).
    """
    out = Path(out)
    kind = out.suffix.lower()
    if kind == ".svg":
        data = svg_text(layout).encode("utf-8")
    elif kind == ".pdf":
        data = pdf_bytes(layout)
    else:
        raise ConfigError(f"{out}: -o must end in .svg or .pdf, not {kind or '(no suffix)'!r}")
    with atomic_write(out, "wb") as f:
        f.write(data)
    return out
