"""Printable boards at true scale: checkerboard sheets and hole-plate cutting templates.

A board is laid out once as a :class:`Sheet` (a page size and a list of drawing items, all
in millimetres, origin at the page's top-left corner, y down) and written by one of two
back ends: SVG (``width="..mm"`` with a viewBox in mm, so 1 user unit = 1 mm) or PDF
(matplotlib, page size exactly ``mm / 25.4 * 72`` points). Every sheet carries its spec, the
sizes that matter and a 100 mm scale bar to check the print.

Checkerboard: ``(cols + 1) x (rows + 1)`` squares; the square at the top-left of the checker
area is black (as :meth:`tofcal.board.Board.is_black`). The plate outline is drawn as a
dashed trim line when it fits on the page.

ChArUco and AprilGrid: the squares / tags and corner squares as black rectangles, every
marker cell as drawn by ``cv2.aruco.generateImageMarker`` (runs of black cells merged into
one rectangle per row), the same texture the renderer uses (:meth:`Board.is_black`); the
margin carries the spec, the dictionary, the sizes and the corner-id convention
(docs/conventions.md).

Hole plate: plate outline and holes as cut lines (red), centre crosses and hole numbers
as marking lines (black), dimension lines (plate corner to the first hole, pitch, first to
last hole, plate size) and a table of hole-centre coordinates measured from the plate's
top-left corner. Board frame and hole numbering: docs/conventions.md, docs/holeboard.md.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from .board import Board
from .errors import InputError, UsageError

ISO_A_MM = {"A4": (210.0, 297.0), "A3": (297.0, 420.0), "A2": (420.0, 594.0),
            "A1": (594.0, 841.0), "A0": (841.0, 1189.0)}
PAGES = ("auto", "fit", *ISO_A_MM)
MIN_MARGIN_MM = 8.0
CUT = "#ff0000"
INK = "#000000"
GREY = "#888888"
HAIRLINE_MM = 0.1


@dataclass
class Item:
    """One drawing primitive (mm). kind: rect | circle | line | text."""

    kind: str
    cls: str                       # role, written as the SVG class: square, hole, plate, ...
    geom: tuple[float, ...]        # rect (x, y, w, h); circle (cx, cy, r); line (x1, y1, x2, y2); text (x, y)
    fill: str = "none"
    stroke: str = "none"
    width_mm: float = 0.0
    text: str = ""
    size_mm: float = 3.0
    anchor: str = "start"          # start | middle | end
    dash: bool = False


@dataclass
class Sheet:
    """A page (width_mm, height_mm) with items; ``page`` names the paper (A3 landscape, ...)."""

    width_mm: float
    height_mm: float
    page: str
    title: str
    items: list[Item] = field(default_factory=list)
    summary: str = ""

    def count(self, cls: str) -> int:
        return sum(1 for it in self.items if it.cls == cls)


# ----------------------------------------------------------------------------------------
# layout
# ----------------------------------------------------------------------------------------
def choose_page(content_w_mm: float, content_h_mm: float, page: str = "auto",
                margin_mm: float = MIN_MARGIN_MM) -> tuple[float, float, str]:
    """(page width, height, name) holding content with ``margin_mm`` on every side.

    page: ``auto`` = the smallest ISO A sheet (either orientation) that fits, else ``fit``;
    ``fit`` = content plus margins; ``A4`` .. ``A0`` = that sheet, UsageError if it is too small.
    """
    need_w, need_h = content_w_mm + 2 * margin_mm, content_h_mm + 2 * margin_mm
    key = page.upper() if page.lower() not in ("auto", "fit") else page.lower()
    if key not in PAGES:
        raise UsageError(f"unknown page {page!r}; expected one of {', '.join(PAGES)}")
    if key == "fit":
        return need_w, need_h, f"custom {need_w:g}x{need_h:g} mm"
    names = [key] if key != "auto" else list(ISO_A_MM)
    for name in names:
        pw, ph = ISO_A_MM[name]
        orients = [(pw, ph, "portrait"), (ph, pw, "landscape")]
        if need_w > need_h:                          # the orientation of the content first
            orients.reverse()
        for w, h, orient in orients:
            if need_w <= w + 1e-9 and need_h <= h + 1e-9:
                return w, h, f"{name} {orient}"
    if key != "auto":
        raise UsageError(f"the pattern needs {need_w:g}x{need_h:g} mm and does not fit on {key}; "
                         f"use --page auto or --page fit")
    return need_w, need_h, f"custom {need_w:g}x{need_h:g} mm"


def layout(board: Board, *, page: str = "auto") -> Sheet:
    """The sheet for a board: checkerboard or hole-plate template."""
    if board.kind == "checkerboard":
        return _checkerboard_sheet(board, page)
    if board.coded:
        return _coded_sheet(board, page)
    return _holes_sheet(board, page)


def _scale_bar(items: list[Item], x: float, y: float) -> None:
    """A 100 mm bar from (x, y) to (x + 100, y) with 10 mm ticks, label above its middle."""
    items.append(Item("line", "scalebar", (x, y, x + 100.0, y), stroke=INK, width_mm=0.3))
    for k in range(11):
        tick = 2.0 if k in (0, 5, 10) else 1.0
        items.append(Item("line", "scalebar-tick", (x + 10 * k, y, x + 10 * k, y - tick), stroke=INK,
                          width_mm=0.15))
    items.append(Item("text", "scalebar-label", (x + 50.0, y - 2.6), text="100 mm (check the print)",
                      size_mm=2.2, anchor="middle", fill=INK))


def _checkerboard_sheet(board: Board, page: str) -> Sheet:
    sq = board.pitch_mm
    nx, ny = board.cols + 1, board.rows + 1
    area_w, area_h = nx * sq, ny * sq
    pw_plate, ph_plate = board.plate_mm
    w, h, name = choose_page(area_w, area_h, page)
    ox, oy = (w - area_w) / 2.0, (h - area_h) / 2.0      # page position of the checker area's corner
    items: list[Item] = []
    # the plate (trim line) when it fits on the page
    px, py = ox + (area_w - pw_plate) / 2.0, oy + (area_h - ph_plate) / 2.0
    if px >= 0 and py >= 0 and px + pw_plate <= w and py + ph_plate <= h and (pw_plate, ph_plate) != (area_w, area_h):
        items.append(Item("rect", "plate", (px, py, pw_plate, ph_plate), stroke="#999999",
                          width_mm=HAIRLINE_MM, dash=True))
    for j in range(ny):
        for i in range(nx):
            if (i + j) % 2 == 0:                            # square (-1, -1) of the board is black
                items.append(Item("rect", "square", (ox + i * sq, oy + j * sq, sq, sq), fill=INK))
    items.append(Item("rect", "checker-outline", (ox, oy, area_w, area_h), stroke="#bbbbbb",
                      width_mm=HAIRLINE_MM))
    label = (f"{board.spec}  -  {board.cols}x{board.rows} inner corners = {nx}x{ny} squares of "
             f"{sq:g} mm ({area_w:g}x{area_h:g} mm)  -  print at 100 %, no fit-to-page")
    band = min(oy, 14.0)
    y_text = oy + area_h + band * 0.55
    size = min(3.0, max(1.6, band * 0.3))
    items.append(Item("text", "label", (ox, y_text), text=label, size_mm=size, fill=INK))
    _scale_bar(items, ox + area_w - 100.0, y_text)
    summary = (f"{board.spec}: {nx}x{ny} squares of {sq:g} mm, checker area {area_w:g}x{area_h:g} mm "
               f"on {name} ({w:g}x{h:g} mm)")
    return Sheet(w, h, name, f"tofcal checkerboard {board.spec}", items, summary)


def _coded_sheet(board: Board, page: str) -> Sheet:
    from .board import marker_layout

    o = board.pattern_outline_mm()
    x_min, y_min = float(o[0, 0]), float(o[0, 1])
    area_w, area_h = float(o[1, 0] - o[0, 0]), float(o[2, 1] - o[0, 1])
    pw_plate, ph_plate = board.plate_mm
    w, h, name = choose_page(area_w, area_h + 12.0, page)
    ox, oy = (w - area_w) / 2.0, (h - area_h - 12.0) / 2.0   # page position of the pattern's corner
    items: list[Item] = []
    px, py = ox + (area_w - pw_plate) / 2.0, oy + (area_h - ph_plate) / 2.0
    if px >= 0 and py >= 0 and px + pw_plate <= w and py + ph_plate <= h:
        items.append(Item("rect", "plate", (px, py, pw_plate, ph_plate), stroke="#999999",
                          width_mm=HAIRLINE_MM, dash=True))

    def at(x: float, y: float) -> tuple[float, float]:
        return ox + x - x_min, oy + y - y_min

    ids, corners, bits = marker_layout(board)
    if board.kind == "charuco":
        sq = board.pitch_mm
        nx, ny = board.squares
        marked = {(int(np.floor(c[0, 1] / sq + 1)), int(np.floor(c[0, 0] / sq + 1))) for c in corners}
        for j in range(ny):
            for i in range(nx):
                if (j, i) not in marked:
                    items.append(Item("rect", "square", (*at((i - 1) * sq, (j - 1) * sq), sq, sq), fill=INK))
        side = board.marker_mm
        what = (f"{nx}x{ny} squares of {sq:g} mm, markers {side:g} mm, {board.dictionary}"
                + (" (legacy pattern)" if board.legacy else ""))
        ids_txt = (f"corner id k = row x {board.cols} + col, (0, 0) at the first inner corner "
                   "(top-left); as OpenCV's CharucoBoard")
    else:
        T, g, P = board.pitch_mm, board.spacing * board.pitch_mm, board.tag_step_mm
        for ky in range(board.rows + 1):
            for kx in range(board.cols + 1):
                items.append(Item("rect", "corner-square", (*at(kx * P - g, ky * P - g), g, g), fill=INK))
        side = T
        what = f"{board.cols}x{board.rows} tag36h11 tags of {T:g} mm, spacing {board.spacing:g} ({g:g} mm)"
        ids_txt = ("Kalibr aprilgrid: tag 0 bottom-left; point ids as Kalibr's; tofcal origin at the "
                   "top-left tag corner, y down")
    n = bits.shape[1]
    cell = side / n
    for c, b in zip(corners, bits):
        x0, y0 = c.min(axis=0)  # the marker's top-left as printed; bits row 0 at the top
        for r in range(n):
            k = 0
            while k < n:
                if b[r, k]:
                    e = k
                    while e < n and b[r, e]:
                        e += 1
                    items.append(Item("rect", "marker-cell", (*at(x0 + k * cell, y0 + r * cell), (e - k) * cell,
                                                              cell), fill=INK))
                    k = e
                else:
                    k += 1
    label = f"{board.spec}  -  {what}  -  print at 100 %, no fit-to-page"
    y_text = oy + area_h + max(5.0, (ph_plate - area_h) / 2.0 + 4.0)
    y_text = min(y_text, h - 8.0)
    items.append(Item("text", "label", (ox, y_text), text=label, size_mm=2.6, fill=INK))
    items.append(Item("text", "ids", (ox, y_text + 3.6), text=ids_txt, size_mm=2.2, fill=INK))
    _scale_bar(items, ox + area_w - 100.0, y_text - 4.0 if area_w < 230 else y_text)
    summary = f"{board.spec}: {what}, pattern {area_w:g}x{area_h:g} mm on {name} ({w:g}x{h:g} mm)"
    return Sheet(w, h, name, f"tofcal {board.kind} {board.spec}", items, summary)


def _dimension(items: list[Item], a: tuple[float, float], b: tuple[float, float], offset: float,
               text: str, *, horizontal: bool, size: float = 3.0) -> None:
    """A dimension line between feature points a and b, offset (mm) away from them."""
    if horizontal:
        y = offset
        items.append(Item("line", "dim-ext", (a[0], a[1], a[0], y - 1.5 if y < a[1] else y + 1.5),
                          stroke=GREY, width_mm=0.1, dash=True))
        items.append(Item("line", "dim-ext", (b[0], b[1], b[0], y - 1.5 if y < b[1] else y + 1.5),
                          stroke=GREY, width_mm=0.1, dash=True))
        items.append(Item("line", "dim", (a[0], y, b[0], y), stroke=INK, width_mm=0.18))
        for x in (a[0], b[0]):
            items.append(Item("line", "dim-tick", (x - 1.2, y + 1.2, x + 1.2, y - 1.2), stroke=INK, width_mm=0.25))
        items.append(Item("text", "dim-text", ((a[0] + b[0]) / 2.0, y - 1.2), text=text, size_mm=size,
                          anchor="middle", fill=INK))
    else:
        x = offset
        items.append(Item("line", "dim-ext", (a[0], a[1], x - 1.5 if x < a[0] else x + 1.5, a[1]),
                          stroke=GREY, width_mm=0.1, dash=True))
        items.append(Item("line", "dim-ext", (b[0], b[1], x - 1.5 if x < b[0] else x + 1.5, b[1]),
                          stroke=GREY, width_mm=0.1, dash=True))
        items.append(Item("line", "dim", (x, a[1], x, b[1]), stroke=INK, width_mm=0.18))
        for y in (a[1], b[1]):
            items.append(Item("line", "dim-tick", (x - 1.2, y + 1.2, x + 1.2, y - 1.2), stroke=INK, width_mm=0.25))
        items.append(Item("text", "dim-text", (x - 1.2, (a[1] + b[1]) / 2.0 + size / 3), text=text,
                          size_mm=size, anchor="end", fill=INK))


def hole_centres_from_corner_mm(board: Board):
    """(N, 2) hole centres in mm from the plate's top-left corner (x right, y down)."""
    corner = board.outline_mm()[0, :2]
    return board.object_points()[:, :2] - corner


def _holes_sheet(board: Board, page: str) -> Sheet:
    W, H = board.plate_mm
    r = board.hole_diameter_mm / 2.0
    p = board.pitch_mm
    dim_band = 42.0                                  # room for three dimension rows / columns
    table_w = 78.0
    label_band = 22.0
    content_w = dim_band + W + 10.0 + table_w
    content_h = dim_band + H + label_band
    w, h, name = choose_page(content_w, content_h, page)
    ox = (w - content_w) / 2.0 + dim_band              # page position of the plate's corner
    oy = (h - content_h) / 2.0 + dim_band
    items: list[Item] = [Item("rect", "plate", (ox, oy, W, H), stroke=CUT, width_mm=HAIRLINE_MM)]
    centres = hole_centres_from_corner_mm(board)
    cross = min(r * 0.6, 6.0)
    num_size = min(3.0, max(1.5, r * 0.3))
    for k, (x, y) in enumerate(centres):
        cx, cy = ox + x, oy + y
        items.append(Item("circle", "hole", (cx, cy, r), stroke=CUT, width_mm=HAIRLINE_MM))
        items.append(Item("line", "cross", (cx - cross, cy, cx + cross, cy), stroke=INK, width_mm=HAIRLINE_MM))
        items.append(Item("line", "cross", (cx, cy - cross, cx, cy + cross), stroke=INK, width_mm=HAIRLINE_MM))
        items.append(Item("text", "hole-number", (cx + cross * 0.25, cy + cross * 0.25 + num_size), text=str(k),
                          size_mm=num_size, fill=INK))
    x0, y0 = centres[0]
    xl, yl = centres[-1]
    x1 = centres[1][0]
    y1 = centres[board.cols][1]
    corner = (ox, oy)
    # horizontal dimensions above the plate
    _dimension(items, corner, (ox + x0, oy + y0), oy - 10.0, f"{x0:g}", horizontal=True)
    _dimension(items, (ox + x0, oy + y0), (ox + x1, oy + y0), oy - 10.0, f"{p:g}", horizontal=True)
    _dimension(items, (ox + x0, oy + y0), (ox + xl, oy + y0), oy - 22.0,
               f"{xl - x0:g} = {board.cols - 1} x {p:g}", horizontal=True)
    _dimension(items, corner, (ox + W, oy), oy - 34.0, f"{W:g}", horizontal=True)
    # vertical dimensions left of the plate
    _dimension(items, corner, (ox + x0, oy + y0), ox - 10.0, f"{y0:g}", horizontal=False)
    _dimension(items, (ox + x0, oy + y0), (ox + x0, oy + y1), ox - 10.0, f"{p:g}", horizontal=False)
    _dimension(items, (ox + x0, oy + y0), (ox + x0, oy + yl), ox - 22.0, f"{yl - y0:g}", horizontal=False)
    _dimension(items, corner, (ox, oy + H), ox - 34.0, f"{H:g}", horizontal=False)
    # the table of hole centres
    tx, ty = ox + W + 10.0, oy + 4.0
    line_h = 4.2
    rows_txt = [
        "Hole centres (mm) from the plate's",
        "top-left corner, x right, y down.",
        f"hole k = row x {board.cols} + col",
        f"hole 0: x {x0:g}, y {y0:g}",
        f"hole {board.n_points - 1}: x {xl:g}, y {yl:g}",
        f"diameter {board.hole_diameter_mm:g}, pitch {p:g}",
        "",
        "col     x           row     y",
    ]
    for n in range(max(board.cols, board.rows)):
        cx_txt = f"{n:>3}  {x0 + n * p:>7g}" if n < board.cols else " " * 12
        ry_txt = f"{n:>3}  {y0 + n * p:>7g}" if n < board.rows else ""
        rows_txt.append(f"{cx_txt}      {ry_txt}")
    for n, s in enumerate(rows_txt):
        if not s:
            continue
        items.append(Item("text", "table" if n >= 8 else "table-head", (tx, ty + n * line_h), text=s,
                          size_mm=3.0, fill=INK))
    label = (f"{board.spec}  -  {board.cols}x{board.rows} holes of {board.hole_diameter_mm:g} mm at {p:g} mm "
             f"pitch on a {W:g}x{H:g} mm plate  -  red: cut, black: marking only  -  print/cut at 100 %")
    y_text = oy + H + label_band * 0.55
    items.append(Item("text", "label", (ox, y_text), text=label, size_mm=3.5, fill=INK))
    _scale_bar(items, ox + W - 100.0, y_text + 8.0)
    summary = (f"{board.spec}: {board.n_points} holes of {board.hole_diameter_mm:g} mm, pitch {p:g} mm, "
               f"plate {W:g}x{H:g} mm on {name} ({w:g}x{h:g} mm)")
    return Sheet(w, h, name, f"tofcal hole plate {board.spec}", items, summary)


# ----------------------------------------------------------------------------------------
# back ends
# ----------------------------------------------------------------------------------------
def _n(x: float) -> str:
    return f"{x:.4f}".rstrip("0").rstrip(".")


def to_svg(sheet: Sheet) -> str:
    """SVG text: width/height in mm, viewBox in mm (1 user unit = 1 mm)."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{_n(sheet.width_mm)}mm" '
        f'height="{_n(sheet.height_mm)}mm" viewBox="0 0 {_n(sheet.width_mm)} {_n(sheet.height_mm)}">',
        f"<title>{escape(sheet.title)}</title>",
        f'<rect class="page" x="0" y="0" width="{_n(sheet.width_mm)}" height="{_n(sheet.height_mm)}" fill="#ffffff"/>',
    ]
    for it in sheet.items:
        style = f'fill="{it.fill}" stroke="{it.stroke}"'
        if it.stroke != "none":
            style += f' stroke-width="{_n(it.width_mm)}"'
        if it.dash:
            style += ' stroke-dasharray="3 2"'
        g = it.geom
        if it.kind == "rect":
            out.append(f'<rect class="{it.cls}" x="{_n(g[0])}" y="{_n(g[1])}" width="{_n(g[2])}" '
                       f'height="{_n(g[3])}" {style}/>')
        elif it.kind == "circle":
            out.append(f'<circle class="{it.cls}" cx="{_n(g[0])}" cy="{_n(g[1])}" r="{_n(g[2])}" {style}/>')
        elif it.kind == "line":
            out.append(f'<line class="{it.cls}" x1="{_n(g[0])}" y1="{_n(g[1])}" x2="{_n(g[2])}" '
                       f'y2="{_n(g[3])}" {style}/>')
        elif it.kind == "text":
            out.append(f'<text class="{it.cls}" x="{_n(g[0])}" y="{_n(g[1])}" font-size="{_n(it.size_mm)}" '
                       f'font-family="DejaVu Sans Mono, monospace" text-anchor="{it.anchor}" '
                       f'fill="{it.fill}" xml:space="preserve">{escape(it.text)}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def to_pdf(sheet: Sheet) -> bytes:
    """PDF bytes of the sheet at exact physical size (page = mm / 25.4 * 72 points)."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Rectangle

    pt = 72.0 / 25.4
    fig = Figure(figsize=(sheet.width_mm / 25.4, sheet.height_mm / 25.4))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, sheet.width_mm)
    ax.set_ylim(sheet.height_mm, 0)
    ax.set_axis_off()
    for it in sheet.items:
        g = it.geom
        kw = dict(linewidth=it.width_mm * pt if it.stroke != "none" else 0.0,
                  edgecolor=it.stroke if it.stroke != "none" else "none",
                  facecolor=it.fill if it.fill != "none" else "none", snap=False,
                  linestyle=(0, (3 * pt / max(it.width_mm * pt, 1e-9), 2 * pt / max(it.width_mm * pt, 1e-9)))
                  if it.dash else "solid")
        if it.kind == "rect":
            ax.add_patch(Rectangle((g[0], g[1]), g[2], g[3], **kw))
        elif it.kind == "circle":
            ax.add_patch(Circle((g[0], g[1]), g[2], **kw))
        elif it.kind == "line":
            ax.add_line(Line2D([g[0], g[2]], [g[1], g[3]], linewidth=it.width_mm * pt, color=it.stroke,
                               solid_capstyle="butt", snap=False, linestyle=kw["linestyle"]))
        elif it.kind == "text":
            ha = {"start": "left", "middle": "center", "end": "right"}[it.anchor]
            ax.text(g[0], g[1], it.text, fontsize=it.size_mm * pt, ha=ha, va="baseline",
                    family="monospace", color=it.fill)
    buf = io.BytesIO()
    fig.savefig(buf, format="pdf", metadata={"Title": sheet.title, "CreationDate": None,
                                             "Creator": "tofcal pattern"})
    return buf.getvalue()


def _write_bytes_atomic(path: Path, data: bytes, *, force: bool) -> None:
    from .formats.results import write_bytes_atomic

    write_bytes_atomic(path, data, force=force)


def write_pattern(board: Board, path: str | os.PathLike, *, page: str = "auto",
                  force: bool = False) -> Sheet:
    """Write the board's printable sheet to ``path`` (.svg or .pdf); returns the Sheet.

    Never replaces an existing file unless ``force`` (InputError). UsageError for another suffix.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".svg", ".pdf"):
        raise UsageError(f"{path}: output must end in .svg or .pdf")
    if not force and path.exists():
        raise InputError(f"{path}: already exists (use --force to replace it)")
    sheet = layout(board, page=page)
    if suffix == ".svg":
        _write_bytes_atomic(path, to_svg(sheet).encode("utf-8"), force=force)
    else:
        _write_bytes_atomic(path, to_pdf(sheet), force=force)
    return sheet
