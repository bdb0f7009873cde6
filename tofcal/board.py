"""Calibration boards and their spec strings.

Spec strings, accepted everywhere a board is asked for:

- ``checkerboard:COLSxROWS:SQUARE[:PLATE_WxPLATE_H]`` -- inner corners (not squares), square
  size in mm, optional plate size in mm (default: the checker area plus one square of
  margin on every side). Example: ``checkerboard:9x6:40``.
- ``holes:COLSxROWS:PITCH:DIAMETER:PLATE_WxPLATE_H`` -- a plate with a grid of round
  through-holes: holes per row and column, centre pitch, hole diameter and plate size, all
  mm. Example: ``holes:8x8:70:40:800x600``.
- ``charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy]`` -- an OpenCV ChArUco board
  (``cv2.aruco.CharucoBoard((COLS, ROWS), SQUARE, MARKER, dictionary)``): COLSxROWS counts
  *squares* (as OpenCV does), DICT is an OpenCV dictionary name (``DICT_5X5_100``), ``legacy``
  the pattern of boards made by OpenCV before 4.6 (``setLegacyPattern``). The points are the
  (COLS-1)x(ROWS-1) inner chessboard corners, ids as OpenCV's ChArUco ids.
  Example: ``charuco:8x6:40:30:DICT_5X5_100``.
- ``aprilgrid:COLSxROWS:TAG:SPACING`` -- a Kalibr AprilGrid of tag36h11 tags
  (``cv2.aruco.DICT_APRILTAG_36h11``): tags per row and column, tag size (black square edge)
  in mm, spacing = gap between tags / tag size (Kalibr's aprilgrid.yaml ``tagSpacing``). The
  points are the 4 corners of every tag, ids as Kalibr's. Example: ``aprilgrid:6x6:40:0.3``.

Board frame (docs/conventions.md): origin at the first inner corner / first hole centre,
x along a row (increasing column), y down the columns (increasing row), z = 0 on the
front surface. Point index k = row * cols + col. An AprilGrid's origin is the top-left
tag corner as printed (its ids follow Kalibr's, id 0 at the bottom-left; docs/conventions.md).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InputError

CHECKER_FORM = "checkerboard:COLSxROWS:SQUARE_MM[:PLATE_WxH_MM] (inner corners, e.g. checkerboard:9x6:40)"
HOLES_FORM = "holes:COLSxROWS:PITCH_MM:DIAMETER_MM:PLATE_WxH_MM (e.g. holes:8x8:70:40:800x600)"

CHARUCO_FORM = ("charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT[:legacy] (squares, an OpenCV dictionary, "
                "e.g. charuco:8x6:40:30:DICT_5X5_100)")
APRILGRID_FORM = "aprilgrid:COLSxROWS:TAG_MM:SPACING (tags, Kalibr's tagSpacing ratio, e.g. aprilgrid:6x6:40:0.3)"
CODED_KINDS = ("charuco", "aprilgrid")
KINDS = ("checkerboard", "holes", *CODED_KINDS)
APRILGRID_DICT = "DICT_APRILTAG_36h11"

_NUM = r"(\d+(?:\.\d+)?)"
#: more points per side than any printable board: a corrupted spec (and a huge allocation)
MAX_POINTS_PER_SIDE = 1000
_CHECKER_RE = re.compile(rf"^checkerboard:(\d+)x(\d+):{_NUM}(?::{_NUM}x{_NUM})?$")
_HOLES_RE = re.compile(rf"^holes:(\d+)x(\d+):{_NUM}:{_NUM}:{_NUM}x{_NUM}$")
_CHARUCO_RE = re.compile(rf"^charuco:(\d+)x(\d+):{_NUM}:{_NUM}:(dict_[a-z0-9_]+)(:legacy)?$")
_APRILGRID_RE = re.compile(rf"^aprilgrid:(\d+)x(\d+):{_NUM}:{_NUM}$")


def _dictionary_id(name: str) -> int:
    """The cv2.aruco predefined dictionary id of ``name`` (``DICT_5X5_100``); InputError if unknown."""
    import cv2

    key = name.upper()
    for cand in (key, key.replace("H", "h")):  # DICT_APRILTAG_36h11
        v = getattr(cv2.aruco, cand, None)
        if isinstance(v, int) and cand.startswith("DICT_"):
            return v
    names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
    raise InputError(f"unknown ArUco dictionary {name!r}; expected an OpenCV name such as "
                     f"{', '.join(names[:4])} ... ({len(names)} known)")


def _canonical_dict(name: str) -> str:
    import cv2

    want = _dictionary_id(name)
    names = [n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == name.upper()
             and getattr(cv2.aruco, n) == want]
    # OpenCV's documented spelling: DICT_APRILTAG_36h11 (some builds also have an upper-case alias)
    names.sort(key=lambda n: (n == n.upper(), n))
    return names[0] if names else name.upper()


@dataclass(frozen=True)
class Board:
    """A planar calibration target.

    kind : ``"checkerboard"``, ``"holes"``, ``"charuco"`` or ``"aprilgrid"``.
    cols, rows : inner corners (checkerboard, charuco: squares - 1), holes (hole board) or
        tags (aprilgrid) per row / per column.
    pitch_mm : square size (checkerboard, charuco), hole centre pitch (hole board) or tag
        size (aprilgrid).
    hole_diameter_mm : hole diameter; 0 for the other kinds.
    plate_mm : (width, height) of the physical plate, centred on the point grid.
    marker_mm : ChArUco marker size; dictionary : the ArUco dictionary's OpenCV name
        (charuco; ``DICT_APRILTAG_36h11`` for an aprilgrid); legacy : OpenCV's pre-4.6
        ChArUco pattern; spacing : AprilGrid gap / tag size.
    """

    kind: str
    cols: int
    rows: int
    pitch_mm: float
    hole_diameter_mm: float = 0.0
    plate_mm: tuple[float, float] = (0.0, 0.0)
    marker_mm: float = 0.0
    dictionary: str = ""
    legacy: bool = False
    spacing: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError(f"unknown board kind {self.kind!r}; expected {', '.join(KINDS)}")
        if self.kind == "aprilgrid":
            if self.cols < 1 or self.rows < 1 or self.cols * self.rows < 2:
                raise InputError(f"an aprilgrid needs at least 2 tags, got {self.cols}x{self.rows}")
        elif self.cols < 2 or self.rows < 2:
            what = " inner corners (3x3 squares)" if self.kind == "charuco" else " points"
            raise InputError(f"board needs at least 2x2{what}, got {self.cols}x{self.rows}")
        if self.cols > MAX_POINTS_PER_SIDE or self.rows > MAX_POINTS_PER_SIDE:
            raise InputError(f"board of {self.cols}x{self.rows} points: at most {MAX_POINTS_PER_SIDE} per side")
        if not all(np.isfinite(x) for x in (self.pitch_mm, self.hole_diameter_mm, *self.plate_mm, self.marker_mm,
                                            self.spacing)):
            raise InputError(f"board sizes must be finite numbers, got pitch {self.pitch_mm}, hole "
                             f"{self.hole_diameter_mm}, plate {self.plate_mm}")
        if self.kind in CODED_KINDS:
            self._check_coded()
        if self.kind == "checkerboard" and (self.cols < 3 or self.rows < 3):
            raise InputError(f"a checkerboard needs at least 3x3 inner corners (OpenCV's detectors), got "
                             f"{self.cols}x{self.rows} (the spec counts inner corners, not squares)")
        if self.pitch_mm <= 0:
            raise InputError(f"board pitch must be positive, got {self.pitch_mm}")
        if self.plate_mm == (0.0, 0.0) and self.kind in ("checkerboard", "charuco"):
            object.__setattr__(
                self, "plate_mm",
                ((self.cols + 3) * self.pitch_mm, (self.rows + 3) * self.pitch_mm),
            )
        if self.plate_mm == (0.0, 0.0) and self.kind == "aprilgrid":
            o = self.pattern_outline_mm()
            m = self.pitch_mm / 2.0  # half a tag of white margin around the corner squares
            object.__setattr__(self, "plate_mm", (float(o[1, 0] - o[0, 0] + 2 * m),
                                                  float(o[2, 1] - o[0, 1] + 2 * m)))
        grid_w, grid_h = self.grid_extent_mm
        pw, ph = self.plate_mm
        if self.kind == "aprilgrid":
            o = self.pattern_outline_mm()
            need_w, need_h = float(o[1, 0] - o[0, 0]), float(o[2, 1] - o[0, 1])
        elif self.kind == "holes":
            if not 0 < self.hole_diameter_mm < self.pitch_mm:
                raise InputError(
                    f"hole diameter {self.hole_diameter_mm} mm must be between 0 and the pitch {self.pitch_mm} mm"
                )
            need_w, need_h = grid_w + self.hole_diameter_mm, grid_h + self.hole_diameter_mm
        else:
            need_w, need_h = grid_w + 2 * self.pitch_mm, grid_h + 2 * self.pitch_mm
        if pw < need_w - 1e-9 or ph < need_h - 1e-9:
            raise InputError(
                f"plate {pw:g}x{ph:g} mm is too small for the {self.cols}x{self.rows} grid "
                f"(needs at least {need_w:g}x{need_h:g} mm)"
            )

    def _check_coded(self) -> None:
        import cv2

        if self.kind == "charuco":
            if not 0 < self.marker_mm < self.pitch_mm:
                raise InputError(f"charuco marker {self.marker_mm:g} mm must be between 0 and the square "
                                 f"{self.pitch_mm:g} mm")
            need = self.n_markers
        else:
            if self.dictionary not in ("", APRILGRID_DICT):
                raise InputError(f"an aprilgrid uses tag36h11 ({APRILGRID_DICT}), got {self.dictionary}")
            object.__setattr__(self, "dictionary", APRILGRID_DICT)
            if not 0 < self.spacing <= 2:
                raise InputError(f"aprilgrid spacing (gap / tag size) must be in (0, 2], got {self.spacing:g}")
            need = self.cols * self.rows
        object.__setattr__(self, "dictionary", _canonical_dict(self.dictionary))
        size = cv2.aruco.getPredefinedDictionary(_dictionary_id(self.dictionary)).bytesList.shape[0]
        if need > size:
            raise InputError(f"{self.kind} board needs {need} marker ids, {self.dictionary} has {size}")

    # --- spec strings -------------------------------------------------------------
    @classmethod
    def parse(cls, spec: str) -> "Board":
        """Parse a board spec string; raises InputError showing the expected form."""
        if not isinstance(spec, str):
            raise InputError(f"bad board spec {spec!r}; expected {CHECKER_FORM} or {HOLES_FORM}")
        s = spec.strip().lower()
        m = _CHARUCO_RE.match(s)
        if m:
            sx, sy = int(m[1]), int(m[2])
            if sx < 3 or sy < 3:
                raise InputError(f"a charuco board needs at least 3x3 squares, got {sx}x{sy}")
            return cls("charuco", sx - 1, sy - 1, float(m[3]), marker_mm=float(m[4]),
                       dictionary=m[5].upper(), legacy=bool(m[6]))
        m = _APRILGRID_RE.match(s)
        if m:
            return cls("aprilgrid", int(m[1]), int(m[2]), float(m[3]), spacing=float(m[4]),
                       dictionary=APRILGRID_DICT)
        m = _CHECKER_RE.match(s)
        if m:
            cols, rows, sq = int(m[1]), int(m[2]), float(m[3])
            plate = (float(m[4]), float(m[5])) if m[4] else (0.0, 0.0)
            return cls("checkerboard", cols, rows, sq, 0.0, plate)
        m = _HOLES_RE.match(s)
        if m:
            return cls("holes", int(m[1]), int(m[2]), float(m[3]), float(m[4]),
                       (float(m[5]), float(m[6])))
        if s.startswith("checkerboard"):
            raise InputError(f"bad board spec {spec!r}; expected {CHECKER_FORM}")
        if s.startswith("holes"):
            raise InputError(f"bad board spec {spec!r}; expected {HOLES_FORM}")
        if s.startswith("charuco"):
            raise InputError(f"bad board spec {spec!r}; expected {CHARUCO_FORM}")
        if s.startswith("aprilgrid"):
            raise InputError(f"bad board spec {spec!r}; expected {APRILGRID_FORM}")
        raise InputError(f"bad board spec {spec!r}; expected {CHECKER_FORM}, {HOLES_FORM}, {CHARUCO_FORM} "
                         f"or {APRILGRID_FORM}")

    @property
    def spec(self) -> str:
        """The canonical spec string (parse(spec) round-trips)."""
        def g(x: float) -> str:
            return f"{x:g}"
        pw, ph = self.plate_mm
        if self.kind == "checkerboard":
            return f"checkerboard:{self.cols}x{self.rows}:{g(self.pitch_mm)}:{g(pw)}x{g(ph)}"
        if self.kind == "charuco":
            return (f"charuco:{self.cols + 1}x{self.rows + 1}:{g(self.pitch_mm)}:{g(self.marker_mm)}:"
                    f"{self.dictionary}" + (":legacy" if self.legacy else ""))
        if self.kind == "aprilgrid":
            return f"aprilgrid:{self.cols}x{self.rows}:{g(self.pitch_mm)}:{g(self.spacing)}"
        return (f"holes:{self.cols}x{self.rows}:{g(self.pitch_mm)}:{g(self.hole_diameter_mm)}:"
                f"{g(pw)}x{g(ph)}")

    # --- geometry -------------------------------------------------------------------
    @property
    def coded(self) -> bool:
        """True for boards whose points are identified by markers (charuco, aprilgrid): any
        part of them identifies its points, so they have no 180-degree ambiguity."""
        return self.kind in CODED_KINDS

    @property
    def n_points(self) -> int:
        return 4 * self.cols * self.rows if self.kind == "aprilgrid" else self.cols * self.rows

    @property
    def n_markers(self) -> int:
        """Markers (charuco: in the white squares) or tags (aprilgrid); 0 for the other kinds."""
        if self.kind == "charuco":
            return (self.cols + 1) * (self.rows + 1) // 2
        return self.cols * self.rows if self.kind == "aprilgrid" else 0

    @property
    def squares(self) -> tuple[int, int]:
        """(cols, rows) of squares of a checkerboard / charuco board (inner corners + 1)."""
        return (self.cols + 1, self.rows + 1)

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows), the OpenCV patternSize (inner corners of a checkerboard)."""
        return (self.cols, self.rows)

    @property
    def tag_step_mm(self) -> float:
        """AprilGrid: tag size + gap (the tag-to-tag pitch)."""
        return self.pitch_mm * (1.0 + self.spacing)

    @property
    def grid_extent_mm(self) -> tuple[float, float]:
        if self.kind == "aprilgrid":
            return ((self.cols - 1) * self.tag_step_mm + self.pitch_mm,
                    (self.rows - 1) * self.tag_step_mm + self.pitch_mm)
        return ((self.cols - 1) * self.pitch_mm, (self.rows - 1) * self.pitch_mm)

    @property
    def centre_mm(self) -> tuple[float, float]:
        w, h = self.grid_extent_mm
        return (w / 2.0, h / 2.0)

    def object_points(self) -> np.ndarray:
        """(N, 3) float board points in mm, index k = row * cols + col, z = 0.

        AprilGrid: Kalibr's point grid of 2 cols x 2 rows tag corners, k = r * 2 cols + c
        with r counted from the bottom of the print (tag i's corners are ids
        b, b + 1, b + 2 cols + 1, b + 2 cols, b = (i // cols) * 4 cols + (i % cols) * 2:
        bottom-left, bottom-right, top-right, top-left); in tofcal's frame y runs down the
        print, so y = grid height - Kalibr's y (docs/conventions.md)."""
        if self.kind == "aprilgrid":
            n_c, n_r = 2 * self.cols, 2 * self.rows
            c, r = np.meshgrid(np.arange(n_c), np.arange(n_r))
            c, r = c.ravel(), r.ravel()
            xk = (c // 2) * self.tag_step_mm + (c % 2) * self.pitch_mm
            yk = (r // 2) * self.tag_step_mm + (r % 2) * self.pitch_mm
            return np.column_stack([xk, self.grid_extent_mm[1] - yk, np.zeros(len(c))]).astype(float)
        c, r = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        pts = np.zeros((self.n_points, 3))
        pts[:, 0] = c.ravel() * self.pitch_mm
        pts[:, 1] = r.ravel() * self.pitch_mm
        return pts

    def outline_mm(self) -> np.ndarray:
        """(4, 3) plate corners in the board frame, clockwise from top-left, z = 0."""
        cx, cy = self.centre_mm
        w, h = self.plate_mm
        return np.array([
            [cx - w / 2, cy - h / 2, 0.0], [cx + w / 2, cy - h / 2, 0.0],
            [cx + w / 2, cy + h / 2, 0.0], [cx - w / 2, cy + h / 2, 0.0],
        ])

    def tag_corner_ids(self, tag: np.ndarray) -> np.ndarray:
        """AprilGrid: (T, 4) point ids of tags ``tag`` (T,) in the order cv2.aruco reports the
        corners of a tag on Kalibr's print: Kalibr prints each tag36h11 tag turned 180 degrees
        from OpenCV's marker image (kalibr_create_target_pdf, docs/conventions.md), so OpenCV's
        first corner (its marker's top-left) is the printed tag's bottom-right: bottom-right,
        bottom-left, top-left, top-right as printed = Kalibr ids b + 1, b, b + 2 cols,
        b + 2 cols + 1."""
        t = np.asarray(tag, int).reshape(-1)
        b = (t // self.cols) * 4 * self.cols + (t % self.cols) * 2
        n = 2 * self.cols
        return np.column_stack([b + 1, b, b + n, b + n + 1])

    def pattern_outline_mm(self) -> np.ndarray:
        """(4, 3) corners of the printed checker area (checkerboard, charuco: the squares;
        aprilgrid: the tags and their corner squares) / hole grid extent."""
        w, h = self.grid_extent_mm
        if self.kind == "aprilgrid":
            m = self.spacing * self.pitch_mm
        else:
            m = self.pitch_mm if self.kind in ("checkerboard", "charuco") else self.hole_diameter_mm / 2
        return np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], float)

    def is_black(self, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        """Printed colour at board coordinates: True for black (the renderer's texture).

        Checkerboard: the square holding the top-left corner of the checker area is black;
        outside the checker area the plate is white. ChArUco: OpenCV's layout
        (``CharucoBoard.generateImage``: black squares, markers in the white ones);
        AprilGrid: Kalibr's (tags and the black squares at their corners). Marker bits come
        from ``cv2.aruco.generateImageMarker``, sampled analytically (exact edges).
        """
        if self.kind in CODED_KINDS:
            return _coded_black(self, np.asarray(x_mm, float), np.asarray(y_mm, float))
        sq = self.pitch_mm
        i = np.floor(x_mm / sq)
        j = np.floor(y_mm / sq)
        inside = (i >= -1) & (i <= self.cols - 1) & (j >= -1) & (j <= self.rows - 1)
        return inside & (((i + j) % 2) == 0)

    def in_hole(self, x_mm: np.ndarray, y_mm: np.ndarray, *, margin_mm: float = 0.0) -> np.ndarray:
        """Hole board: True where board coordinates fall inside a hole (grown by ``margin_mm``)."""
        p = self.pitch_mm
        c = np.clip(np.round(x_mm / p), 0, self.cols - 1)
        r = np.clip(np.round(y_mm / p), 0, self.rows - 1)
        d2 = (x_mm - c * p) ** 2 + (y_mm - r * p) ** 2
        return d2 <= (self.hole_diameter_mm / 2 + margin_mm) ** 2

    def on_plate(self, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        cx, cy = self.centre_mm
        w, h = self.plate_mm
        return (np.abs(x_mm - cx) <= w / 2) & (np.abs(y_mm - cy) <= h / 2)

    def to_dict(self) -> dict[str, Any]:
        d = {"spec": self.spec, "kind": self.kind, "cols": self.cols, "rows": self.rows,
             "pitch_mm": self.pitch_mm, "hole_diameter_mm": self.hole_diameter_mm,
             "plate_mm": list(self.plate_mm)}
        if self.kind == "charuco":
            d.update(marker_mm=self.marker_mm, dictionary=self.dictionary, legacy=self.legacy,
                     squares=list(self.squares))
        elif self.kind == "aprilgrid":
            d.update(dictionary=self.dictionary, spacing=self.spacing)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Board":
        if "spec" in d:
            return cls.parse(d["spec"])
        return cls(d["kind"], int(d["cols"]), int(d["rows"]), float(d["pitch_mm"]),
                   float(d.get("hole_diameter_mm", 0.0)), tuple(d.get("plate_mm", (0, 0))),
                   marker_mm=float(d.get("marker_mm", 0.0)), dictionary=str(d.get("dictionary", "")),
                   legacy=bool(d.get("legacy", False)), spacing=float(d.get("spacing", 0.0)))


# --- coded boards: layout and texture ------------------------------------------------------

def cv2_charuco_board(board: Board):
    """The ``cv2.aruco.CharucoBoard`` of a charuco Board (its frame has the origin at the
    outer top-left corner: tofcal's = OpenCV's - (square, square))."""
    import cv2

    if board.kind != "charuco":
        raise InputError(f"not a charuco board: {board.spec}")
    d = cv2.aruco.getPredefinedDictionary(_dictionary_id(board.dictionary))
    b = cv2.aruco.CharucoBoard(board.squares, float(board.pitch_mm), float(board.marker_mm), d)
    if board.legacy:
        b.setLegacyPattern(True)
    return b


def marker_border_bits(board: Board) -> int:
    """Black border of a coded board's markers, in marker cells: 1 for ChArUco (OpenCV's
    CharucoBoard), 2 for an AprilGrid (Kalibr's print: tag36h11 with a 2-bit border)."""
    return 2 if board.kind == "aprilgrid" else 1


@functools.lru_cache(maxsize=16)
def marker_layout(board: Board) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids (M,), corners_mm (M, 4, 2), bits (M, n, n) bool black) of a coded board's markers in
    tofcal's board frame. Corners in the order cv2.aruco reports them (ChArUco: top-left,
    top-right, bottom-right, bottom-left as printed; AprilGrid: :meth:`Board.tag_corner_ids`);
    bits as printed (row 0 at the top, i.e. the smallest board y), with the black border of
    :func:`marker_border_bits` cells (AprilGrid: OpenCV's tag36h11 marker turned 180 degrees,
    as Kalibr prints it)."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(_dictionary_id(board.dictionary))
    nb = marker_border_bits(board)
    n = d.markerSize + 2 * nb
    if board.kind == "charuco":
        b = cv2_charuco_board(board)
        ids = np.asarray(b.getIds(), int).reshape(-1)
        corners = np.asarray(b.getObjPoints(), float)[:, :, :2] - board.pitch_mm
    else:
        ids = np.arange(board.cols * board.rows)
        obj = board.object_points()[:, :2]
        corners = obj[board.tag_corner_ids(ids)]
    bits = np.stack([cv2.aruco.generateImageMarker(d, int(i), n, borderBits=nb) < 128 for i in ids])
    if board.kind == "aprilgrid":
        bits = np.ascontiguousarray(bits[:, ::-1, ::-1])
    return ids, corners, bits


def _coded_black(board: Board, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    ids, corners, bits = marker_layout(board)
    n = bits.shape[1]
    out = np.zeros(np.broadcast(x, y).shape, bool)
    with np.errstate(invalid="ignore"):
        if board.kind == "charuco":
            sq = board.pitch_mm
            i, j = np.floor(x / sq) + 1, np.floor(y / sq) + 1  # square indices in OpenCV's frame
            nx, ny = board.squares
            inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
            marked = np.zeros((ny, nx), bool)
            tl = corners[:, 0]
            marked[np.floor(tl[:, 1] / sq + 1).astype(int), np.floor(tl[:, 0] / sq + 1).astype(int)] = True
            ii, jj = np.clip(i, 0, nx - 1).astype(int), np.clip(j, 0, ny - 1).astype(int)
            out = inside & ~marked[jj, ii]
            # markers: axis-aligned squares, top-left corner tl, side marker_mm
            step = board.marker_mm
            origin = tl
        else:
            T = board.pitch_mm
            g = board.spacing * T
            P = board.tag_step_mm
            # the black squares at the tag corners: [k P - g, k P] in x and y, k = 0..cols / rows
            kx, ky = np.floor((x + g) / P), np.floor((y + g) / P)
            fx, fy = x + g - kx * P, y + g - ky * P
            out = ((fx < g) & (fy < g) & (kx >= 0) & (kx <= board.cols) & (ky >= 0) & (ky <= board.rows))
            step = T
            origin = corners.min(axis=1)  # top-left as printed (tofcal frame: min x, min y)
        # marker cells: which marker (if any) holds each point
        ox, oy = origin[:, 0], origin[:, 1]
        # markers lie on a regular layout: the one whose top-left is nearest above-left
        xs, ys = np.unique(np.round(ox, 9)), np.unique(np.round(oy, 9))
        cx = np.searchsorted(xs, x, side="right") - 1
        cy = np.searchsorted(ys, y, side="right") - 1
        lookup = -np.ones((len(ys), len(xs)), int)
        lookup[np.searchsorted(ys, np.round(oy, 9)), np.searchsorted(xs, np.round(ox, 9))] = np.arange(len(ids))
        ok = (cx >= 0) & (cy >= 0)
        m = np.where(ok, lookup[np.clip(cy, 0, None), np.clip(cx, 0, None)], -1)
        mm = np.clip(m, 0, None)
        u = (x - ox[mm]) / step * n
        v = (y - oy[mm]) / step * n
        inm = (m >= 0) & (u >= 0) & (u < n) & (v >= 0) & (v < n)
        ui, vi = np.clip(u, 0, n - 1).astype(int), np.clip(v, 0, n - 1).astype(int)
        out = np.where(inm, bits[mm, vi, ui], out)
    return out
