"""capture-check on a rig of named cameras: every camera checked, shared views, fisheye poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.check import board_pose, guessed_camera
from tofcal.detect import Detection
from tofcal.geometry import transform

BOARD = Board.parse("checkerboard:9x6:40")
# the phone rig's ultra-wide at a fifth of its size: Kannala-Brandt, about 125 deg wide
FISHEYE = CameraModel((400, 300), 182.5, 182.4, 200.3, 149.6, (0.05, -0.01, 0.004, -0.001),
                      lens_model="fisheye")


def board_at(rx_deg, ry_deg, rz_deg, centre):
    """R_cam_board, t_cam_board_mm with the board centre at ``centre`` (camera frame, mm)."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [rx_deg, ry_deg, rz_deg], degrees=True).as_matrix()
    return R, np.asarray(centre, float) - R @ np.array([*BOARD.centre_mm, 0.0])


# ---------------------------------------------------------------------------------------
# fisheye poses
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("rx, ry, centre", [(30, 0, (0, 0, 600)), (0, 30, (500, 100, 500)),
                                            (20, -25, (-400, -250, 450))])
def test_board_pose_of_a_fisheye_uses_the_lens_model(rx, ry, centre):
    """Boards up to 46 deg off axis in a fisheye: PnP on the undistorted coordinates gets the
    true distance and tilts (cv2.solvePnP with the 4 fisheye coefficients read as OpenCV's
    k1 k2 p1 p2 is 2-16 % off in distance and up to 27 deg off in tilt here)."""
    R, t = board_at(rx, ry, 10, centre)
    pts = FISHEYE.project(transform(R, t, BOARD.object_points()))
    det = Detection("v", "wide", True, FISHEYE.image_size, np.arange(BOARD.n_points), pts)
    p = board_pose(det, BOARD, FISHEYE)
    n = R[:, 2]
    assert p["distance_mm"] == pytest.approx(np.linalg.norm(centre), rel=1e-6)
    assert p["tilt_x_deg"] == pytest.approx(math.degrees(math.atan2(-n[1], n[2])), abs=1e-4)
    assert p["tilt_y_deg"] == pytest.approx(math.degrees(math.atan2(n[0], n[2])), abs=1e-4)
    assert np.allclose(p["R_cam_board"], R, atol=1e-6)


def test_guessed_fisheye_is_equidistant_and_close():
    g = guessed_camera((400, 300), lens_model="fisheye")
    assert g.lens_model == "fisheye" and g.dist == (0.0, 0.0, 0.0, 0.0)
    assert g.fx == pytest.approx(400 / (2 * math.radians(60)))
    assert guessed_camera((400, 300)).lens_model == "opencv5"
    # the guess (f 191 px against the true 182.5 px, no distortion) keeps a board 46 deg off
    # axis within 5 % in distance and 6 deg in tilt; a pinhole guess is far off on both
    R, t = board_at(20, -25, 10, (-400, -250, 450))
    det = Detection("v", "wide", True, FISHEYE.image_size, np.arange(BOARD.n_points),
                    FISHEYE.project(transform(R, t, BOARD.object_points())))
    true_dist, true_tilt = np.linalg.norm([-400, -250, 450]), math.degrees(math.acos(R[2, 2]))
    p = board_pose(det, BOARD, g)
    assert p["distance_mm"] == pytest.approx(true_dist, rel=0.05)
    assert p["tilt_deg"] == pytest.approx(true_tilt, abs=6.0)
    pin = board_pose(det, BOARD, guessed_camera((400, 300)))
    assert abs(pin["distance_mm"] / true_dist - 1) > 0.3 and abs(pin["tilt_deg"] - true_tilt) > 15
