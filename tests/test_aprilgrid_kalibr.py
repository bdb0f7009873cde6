"""tofcal's AprilGrid against Kalibr's definition (ethz-asl/kalibr, read, not copied):

- ``aslam_cv/aslam_cameras_april/src/createTargetPDF.py`` (kalibr_create_target_pdf),
  ``generateAprilBoard``: tag id ``cols * y + x`` at ``(x (1 + s) T, y (1 + s) T)`` from the
  sheet's bottom-left, y up (PyX coordinates); ``generateAprilTag``: the tag's black square of
  side T holds a 2-bit black border (``borderBits=2``) around the 6 x 6 data cells; a data
  cell is black where the code word's bit ``6 i + j`` is 0, the cell matrix is then turned by
  ``np.rot90(..., 2)`` (``rotation=2``) and row i drawn i cells below the top of the data
  area; black squares of side ``s T`` sit outside each tag corner.
- ``aslam_cv/aslam_cameras_april/src/GridCalibrationTargetAprilgrid.cpp``,
  ``createGridPoints``: point ``r * 2 cols + c`` at ``x = (c // 2) (1 + s) T + (c % 2) T``,
  y likewise from r, y up (the ASCII diagram: 0-1-2-3 along the bottom row of corners);
  ``computeObservation``: tag id's corners are points ``b, b + 1, b + 2 cols + 1, b + 2 cols``,
  ``b = (id // cols) 4 cols + (id % cols) 2`` (bottom-left, bottom-right, top-right, top-left).

The sheet below is drawn from that description alone (Kalibr's tag36h11 code words for ids
0-5, the first six of ``AprilTagCodes.t36h11`` in createTargetPDF.py), then compared with
tofcal's texture (what ``tofcal pattern`` prints and ``tofcal synth`` renders) and decoded
by OpenCV (DICT_APRILTAG_36h11 with the 2-bit border) through tofcal's corner ids.
"""

from __future__ import annotations

import cv2
import numpy as np

from tofcal.board import Board, marker_layout

KALIBR_T36H11 = [0xD5D628584, 0xD97F18B49, 0xDD280910E, 0xE479E9C98, 0xEBCBCA822, 0xF31DAB3AC]
SPEC = "aprilgrid:3x2:60:0.3"
PX_PER_MM = 4.0  # T = 60 mm = 240 px, a cell 24 px, the gap 72 px: every edge on a pixel edge


def _kalibr_sheet(cols: int, rows: int, T: float, s: float, margin_mm: float) -> np.ndarray:
    """Kalibr's print as a uint8 raster (row 0 at the top of the sheet); the sheet's Kalibr
    origin (tag 0's bottom-left corner) is ``margin_mm`` in from the left and the bottom."""
    P = (1 + s) * T
    width = (cols - 1) * P + T + 2 * margin_mm
    height = (rows - 1) * P + T + 2 * margin_mm
    W, H = int(round(width * PX_PER_MM)), int(round(height * PX_PER_MM))
    img = np.full((H, W), 255, np.uint8)

    def fill(x0: float, y0: float, w: float, h: float) -> None:  # Kalibr mm, y up
        c0 = int(round((x0 + margin_mm) * PX_PER_MM))
        c1 = int(round((x0 + w + margin_mm) * PX_PER_MM))
        r1 = H - int(round((y0 + margin_mm) * PX_PER_MM))
        r0 = H - int(round((y0 + h + margin_mm) * PX_PER_MM))
        img[r0:r1, c0:c1] = 0

    cell = T / 10.0
    for y in range(rows):
        for x in range(cols):
            code = KALIBR_T36H11[cols * y + x]
            xp, yp = x * P, y * P
            fill(xp, yp, T, T)  # black square; the white data cells are cut back out below
            black = np.array([[not (code >> (6 * i + j)) & 1 for j in range(6)] for i in range(6)])
            black = np.rot90(black, 2)
            for i in range(6):
                for j in range(6):
                    if not black[i, j]:  # row i: i cells below the top of the data area
                        c0 = int(round((xp + (j + 2) * cell + margin_mm) * PX_PER_MM))
                        r0 = H - int(round((yp + (8 - i) * cell + margin_mm) * PX_PER_MM))
                        img[r0:r0 + int(round(cell * PX_PER_MM)), c0:c0 + int(round(cell * PX_PER_MM))] = 255
            g = s * T
            for cx, cy in ((xp - g, yp - g), (xp + T, yp - g), (xp + T, yp + T), (xp - g, yp + T)):
                fill(cx, cy, g, g)
    return img


def _kalibr_points(cols: int, rows: int, T: float, s: float) -> np.ndarray:
    r, c = np.divmod(np.arange(4 * cols * rows), 2 * cols)
    return np.column_stack([(c // 2) * (1 + s) * T + (c % 2) * T, (r // 2) * (1 + s) * T + (r % 2) * T])


def test_board_points_are_kalibrs():
    b = Board.parse(SPEC)
    H = b.grid_extent_mm[1]
    obj = b.object_points()
    # tofcal's frame: x as Kalibr's, y = H - y_kalibr (docs/conventions.md)
    np.testing.assert_allclose(np.column_stack([obj[:, 0], H - obj[:, 1]]),
                               _kalibr_points(b.cols, b.rows, b.pitch_mm, b.spacing), atol=1e-9)


def test_texture_is_kalibrs_print():
    """tofcal's is_black (the renderer's and the printed sheet's texture) at every pixel centre
    of the Kalibr sheet: identical (every edge lies on a pixel edge at 4 px/mm)."""
    b = Board.parse(SPEC)
    m = 50.0
    sheet = _kalibr_sheet(b.cols, b.rows, b.pitch_mm, b.spacing, m)
    Hs, Ws = sheet.shape
    yy, xx = np.mgrid[0:Hs, 0:Ws]
    x_k = (xx + 0.5) / PX_PER_MM - m
    y_k = (Hs - (yy + 0.5)) / PX_PER_MM - m
    mine = b.is_black(x_k, b.grid_extent_mm[1] - y_k)
    assert np.array_equal(mine, sheet < 128), f"{np.mean(mine != (sheet < 128)):.2%} pixels differ"


def test_printed_layout_bits_are_kalibrs():
    """marker_layout (what `tofcal pattern` draws cell by cell): each tag's 10 x 10 cells as
    printed, read off the Kalibr sheet at the cell centres."""
    b = Board.parse(SPEC)
    m = 50.0
    sheet = _kalibr_sheet(b.cols, b.rows, b.pitch_mm, b.spacing, m)
    ids, corners, bits = marker_layout(b)
    assert bits.shape[1:] == (10, 10)
    H = b.grid_extent_mm[1]
    for i, c, bb in zip(ids, corners, bits):
        x0, y0 = c.min(axis=0)  # top-left as printed, tofcal frame
        k = np.arange(10) + 0.5
        X = x0 + k[None, :] * b.pitch_mm / 10
        Y = y0 + k[:, None] * b.pitch_mm / 10
        rows = (sheet.shape[0] - ((H - Y) + m) * PX_PER_MM).astype(int)
        cols = ((X + m) * PX_PER_MM).astype(int)
        assert np.array_equal(sheet[rows, cols] < 128, bb), f"tag {i}"


def test_opencv_on_kalibrs_print_gives_kalibrs_point_ids():
    """OpenCV's detector (2-bit border) on the Kalibr sheet: every tag found with its id, and
    tofcal's tag_corner_ids put each detected corner on the Kalibr point of that id (within
    the detector's ~1 px at 4 px/mm)."""
    from tofcal.detect.charuco import detect_opencv_only

    b = Board.parse(SPEC)
    m = 50.0
    sheet = _kalibr_sheet(b.cols, b.rows, b.pitch_mm, b.spacing, m)
    sheet = cv2.GaussianBlur(sheet, (0, 0), 1.0)  # a print seen by a camera: edges not steps
    pids, px = detect_opencv_only(sheet, b)
    assert sorted(set(pids.tolist())) == list(range(b.n_points))
    pts = _kalibr_points(b.cols, b.rows, b.pitch_mm, b.spacing)[pids]
    # Kalibr mm -> sheet px: x right, y up from the bottom margin
    want = np.column_stack([(pts[:, 0] + m) * PX_PER_MM - 0.5, sheet.shape[0] - (pts[:, 1] + m) * PX_PER_MM - 0.5])
    err = np.linalg.norm(px - want, axis=1)
    assert err.max() < 1.5, err.max()
    # the corner order itself: the first corner OpenCV reports is the printed bottom-right
    tag0 = b.tag_corner_ids(np.array([0]))[0]
    assert tag0.tolist() == [1, 0, 2 * b.cols, 2 * b.cols + 1]


def test_opencv_marker_turned_half_is_kalibrs_tag():
    """The fact the convention rests on: OpenCV's DICT_APRILTAG_36h11 marker image of id i is
    Kalibr's printed tag i turned 180 degrees (ids 0-5)."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    for i, code in enumerate(KALIBR_T36H11):
        kalibr_black = np.rot90(np.array([[not (code >> (6 * r + c)) & 1 for c in range(6)] for r in range(6)]), 2)
        cv_black = cv2.aruco.generateImageMarker(d, i, 10, borderBits=2)[2:8, 2:8] < 128
        assert np.array_equal(np.rot90(cv_black, 2), kalibr_black), i
        assert not np.array_equal(cv_black, kalibr_black), i  # not the same way up
