"""Calibration boards and their spec strings.

Spec strings, accepted everywhere a board is asked for:

- ``checkerboard:COLSxROWS:SQUARE[:PLATE_WxPLATE_H]`` -- inner corners (not squares), square
  size in mm, optional plate size in mm (default: the checker area plus one square of
  margin on every side). Example: ``checkerboard:9x6:40``.
- ``holes:COLSxROWS:PITCH:DIAMETER:PLATE_WxPLATE_H`` -- a plate with a grid of round
  through-holes: holes per row and column, centre pitch, hole diameter and plate size, all
  mm. Example: ``holes:8x8:70:40:800x600``.

Board frame (docs/conventions.md): origin at the first inner corner / first hole centre,
x along a row (increasing column), y down the columns (increasing row), z = 0 on the
front surface. Point index k = row * cols + col.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InputError

CHECKER_FORM = "checkerboard:COLSxROWS:SQUARE_MM[:PLATE_WxH_MM] (inner corners, e.g. checkerboard:9x6:40)"
HOLES_FORM = "holes:COLSxROWS:PITCH_MM:DIAMETER_MM:PLATE_WxH_MM (e.g. holes:8x8:70:40:800x600)"

_NUM = r"(\d+(?:\.\d+)?)"
#: more points per side than any printable board: a corrupted spec (and a huge allocation)
MAX_POINTS_PER_SIDE = 1000
_CHECKER_RE = re.compile(rf"^checkerboard:(\d+)x(\d+):{_NUM}(?::{_NUM}x{_NUM})?$")
_HOLES_RE = re.compile(rf"^holes:(\d+)x(\d+):{_NUM}:{_NUM}:{_NUM}x{_NUM}$")


@dataclass(frozen=True)
class Board:
    """A planar calibration target.

    kind : ``"checkerboard"`` or ``"holes"``.
    cols, rows : inner corners (checkerboard) or holes (hole board) per row / per column.
    pitch_mm : square size (checkerboard) or hole centre pitch (hole board).
    hole_diameter_mm : hole diameter; 0 for a checkerboard.
    plate_mm : (width, height) of the physical plate, centred on the point grid.
    """

    kind: str
    cols: int
    rows: int
    pitch_mm: float
    hole_diameter_mm: float = 0.0
    plate_mm: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in ("checkerboard", "holes"):
            raise InputError(f"unknown board kind {self.kind!r}; expected checkerboard or holes")
        if self.cols < 2 or self.rows < 2:
            raise InputError(f"board needs at least 2x2 points, got {self.cols}x{self.rows}")
        if self.cols > MAX_POINTS_PER_SIDE or self.rows > MAX_POINTS_PER_SIDE:
            raise InputError(f"board of {self.cols}x{self.rows} points: at most {MAX_POINTS_PER_SIDE} per side")
        if not all(np.isfinite(x) for x in (self.pitch_mm, self.hole_diameter_mm, *self.plate_mm)):
            raise InputError(f"board sizes must be finite numbers, got pitch {self.pitch_mm}, hole "
                             f"{self.hole_diameter_mm}, plate {self.plate_mm}")
        if self.kind == "checkerboard" and (self.cols < 3 or self.rows < 3):
            raise InputError(f"a checkerboard needs at least 3x3 inner corners (OpenCV's detectors), got "
                             f"{self.cols}x{self.rows} (the spec counts inner corners, not squares)")
        if self.pitch_mm <= 0:
            raise InputError(f"board pitch must be positive, got {self.pitch_mm}")
        if self.plate_mm == (0.0, 0.0) and self.kind == "checkerboard":
            object.__setattr__(
                self, "plate_mm",
                ((self.cols + 3) * self.pitch_mm, (self.rows + 3) * self.pitch_mm),
            )
        grid_w, grid_h = self.grid_extent_mm
        pw, ph = self.plate_mm
        if self.kind == "holes":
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

    # --- spec strings -------------------------------------------------------------
    @classmethod
    def parse(cls, spec: str) -> "Board":
        """Parse a board spec string; raises InputError showing the expected form."""
        if not isinstance(spec, str):
            raise InputError(f"bad board spec {spec!r}; expected {CHECKER_FORM} or {HOLES_FORM}")
        s = spec.strip().lower()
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
        raise InputError(f"bad board spec {spec!r}; expected {CHECKER_FORM} or {HOLES_FORM}")

    @property
    def spec(self) -> str:
        """The canonical spec string (parse(spec) round-trips)."""
        def g(x: float) -> str:
            return f"{x:g}"
        pw, ph = self.plate_mm
        if self.kind == "checkerboard":
            return f"checkerboard:{self.cols}x{self.rows}:{g(self.pitch_mm)}:{g(pw)}x{g(ph)}"
        return (f"holes:{self.cols}x{self.rows}:{g(self.pitch_mm)}:{g(self.hole_diameter_mm)}:"
                f"{g(pw)}x{g(ph)}")

    # --- geometry -------------------------------------------------------------------
    @property
    def n_points(self) -> int:
        return self.cols * self.rows

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows), the OpenCV patternSize."""
        return (self.cols, self.rows)

    @property
    def grid_extent_mm(self) -> tuple[float, float]:
        return ((self.cols - 1) * self.pitch_mm, (self.rows - 1) * self.pitch_mm)

    @property
    def centre_mm(self) -> tuple[float, float]:
        w, h = self.grid_extent_mm
        return (w / 2.0, h / 2.0)

    def object_points(self) -> np.ndarray:
        """(N, 3) float board points in mm, index k = row * cols + col, z = 0."""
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

    def pattern_outline_mm(self) -> np.ndarray:
        """(4, 3) corners of the printed checker area (checkerboard) / hole grid extent."""
        w, h = self.grid_extent_mm
        m = self.pitch_mm if self.kind == "checkerboard" else self.hole_diameter_mm / 2
        return np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], float)

    def is_black(self, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        """Checkerboard colour at board coordinates: True for black squares.

        The square holding the top-left corner of the checker area is black; outside the
        checker area the plate is white.
        """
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
        return {"spec": self.spec, "kind": self.kind, "cols": self.cols, "rows": self.rows,
                "pitch_mm": self.pitch_mm, "hole_diameter_mm": self.hole_diameter_mm,
                "plate_mm": list(self.plate_mm)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Board":
        if "spec" in d:
            return cls.parse(d["spec"])
        return cls(d["kind"], int(d["cols"]), int(d["rows"]), float(d["pitch_mm"]),
                   float(d.get("hole_diameter_mm", 0.0)), tuple(d.get("plate_mm", (0, 0))))
