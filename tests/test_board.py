import numpy as np
import pytest

from tofcal.board import Board
from tofcal.errors import InputError


def test_checkerboard_spec_round_trip():
    b = Board.parse("checkerboard:9x6:40")
    assert (b.kind, b.cols, b.rows, b.pitch_mm) == ("checkerboard", 9, 6, 40.0)
    assert b.plate_mm == (480.0, 360.0)  # checker area (10x7 squares) + one square each side
    assert Board.parse(b.spec) == b
    pts = b.object_points()
    assert pts.shape == (54, 3)
    # point k = row * cols + col
    np.testing.assert_allclose(pts[9 + 2], [80.0, 40.0, 0.0])


def test_holes_spec_round_trip():
    b = Board.parse("holes:8x8:70:40:800x600")
    assert (b.kind, b.cols, b.rows, b.pitch_mm, b.hole_diameter_mm, b.plate_mm) == (
        "holes", 8, 8, 70.0, 40.0, (800.0, 600.0))
    assert Board.parse(b.spec) == b
    assert Board.from_dict(b.to_dict()) == b
    # hole centres are in holes, the plate between them is not
    assert b.in_hole(np.array([70.0]), np.array([140.0]))[0]
    assert not b.in_hole(np.array([35.0]), np.array([140.0]))[0]
    # the plate is centred on the hole grid
    outline = b.outline_mm()
    np.testing.assert_allclose(outline.mean(axis=0)[:2], [245.0, 245.0])


def test_checker_colours():
    b = Board.parse("checkerboard:9x6:40")
    # the square holding the top-left corner of the checker area is black
    assert b.is_black(np.array([-20.0]), np.array([-20.0]))[0]
    assert not b.is_black(np.array([20.0]), np.array([-20.0]))[0]
    # outside the checker area: white plate
    assert not b.is_black(np.array([-60.0]), np.array([-60.0]))[0]


@pytest.mark.parametrize("spec, hint", [
    ("checkerboard:9x6", "checkerboard:COLSxROWS:SQUARE_MM"),
    ("checkerboard:9by6:40", "inner corners"),
    ("holes:8x8:70:40", "holes:COLSxROWS:PITCH_MM:DIAMETER_MM:PLATE_WxH_MM"),
    ("circles:4x11:20", "checkerboard:COLSxROWS"),
    ("", "expected"),
])
def test_bad_specs_show_expected_form(spec, hint):
    with pytest.raises(InputError) as e:
        Board.parse(spec)
    msg = str(e.value)
    assert hint in msg and "\n" not in msg


@pytest.mark.parametrize("spec, what", [
    ("checkerboard:1x6:40", "at least 2x2"),
    ("checkerboard:5x2:40", "at least 3x3 inner corners"),
    ("checkerboard:9x6:0", "positive"),
    ("holes:8x8:70:80:800x600", "between 0 and the pitch"),
    ("holes:8x8:70:40:300x300", "too small"),
])
def test_inconsistent_boards(spec, what):
    with pytest.raises(InputError, match=what):
        Board.parse(spec)
