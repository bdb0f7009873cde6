"""Depth models richer than scale and offset (issue 16): a pixel-position term and a
distance wiggle, recovered from ideal synthetic observations (tests/stereo_sim.py: true
projections plus Gaussian noise, board-plane depth with a known sensor error).
``--depth-model auto`` on rendered sets: tests/test_depth_auto.py."""

from __future__ import annotations

import numpy as np
import pytest

from stereo_sim import jacobian_error, make_ideal, random_pair_problem, rig_weights
from tofcal.board import Board
from tofcal.depth_model import get_model, max_abs_error, normalized_pixel
from tofcal.solve.stereo import calibrate_stereo

BOARD = Board.parse("checkerboard:9x6:40")
SIZES = dict(rgb_size=(1280, 960), tof_size=(320, 240))
SIGMA_DEPTH = 3.0  # make_ideal's depth noise, mm per pixel
# the true pixel-position error: -8 .. +14 mm linear, 4-6 mm curvature, about 35 mm from
# one image corner to the other (the Kinect v2's measured spread is ~25 mm)
PIXEL_TRUE = (1.004, -6.0, -8.0, 14.0, 5.0, -4.0, 6.0)
WIGGLE_TRUE = (1.004, -6.0, 4.0, -3.0)


@pytest.mark.parametrize("kind", ["z", "radial"])
@pytest.mark.parametrize("model_name", ["scale_offset_pixel", "scale_offset_wiggle", "scale_pixel_offset",
                                        "scale_pixel_offset_wiggle"])
def test_depth_rows_jacobian_with_pixel_terms(kind, model_name):
    """The solve's analytic Jacobian (depth block: d / d pixel-term parameters included)
    against central differences."""
    from tofcal.solve import _rig_problem as P

    model = get_model(model_name)
    params = np.array({"scale_offset_pixel": PIXEL_TRUE, "scale_offset_wiggle": WIGGLE_TRUE,
                       "scale_pixel_offset": PIXEL_TRUE, "scale_pixel_offset_wiggle": PIXEL_TRUE + WIGGLE_TRUE[2:]
                       }[model_name])
    st, data, lay, pix = random_pair_problem(5, kind, model, params, pix_range=(10.0, 310.0))
    data.depth[1].pix_n = normalized_pixel(pix, (320, 240))
    assert isinstance(data.depth[1], P.DepthObs)
    assert jacobian_error(P, st, data, lay, rig_weights({"rgb": 2.0, "tof": 3.0, "depth": 0.5})) < 1e-5


@pytest.fixture(scope="module")
def pixel_views():
    return make_ideal(BOARD, n_views=12, seed=4, depth_params=PIXEL_TRUE, depth_model="scale_offset_pixel")


def test_pixel_term_recovered_and_the_intrinsics_with_it(pixel_views):
    """The sensor's error depends on the pixel position: scale_offset_pixel recovers every term
    within 4 of the standard errors the solve derives from the injected 3 mm noise (Gaussian
    estimates: a 4-sigma miss has probability 6e-5 per parameter), the estimated noise is the
    injected one (so those standard errors are honest), and the ToF principal point is right.
    scale_offset on the same data bends the ToF principal point by tens of its standard
    errors to absorb the error: the joint-solve intrinsics move of the real Kinect v2."""
    views, rig = pixel_views
    res = calibrate_stereo(views, BOARD, **SIZES, depth_model="scale_offset_pixel")
    assert res.depth_model.name == "scale_offset_pixel"
    z = (res.depth_params - np.array(PIXEL_TRUE)) / res.depth_std
    assert np.all(np.abs(z) < 4.0), z
    assert res.sigmas["depth"] == pytest.approx(SIGMA_DEPTH, rel=0.1)
    for k in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(res.tof, k) - getattr(rig.tof, k)) < 4.0 * res.std["tof"][k], k
    # the correction itself, worst over the image and the captured 550-1100 mm: the pixel
    # terms' standard errors are 0.3-0.6 mm here, so a few mm at the image corners (where
    # all five add up) is the noise limit; the injected error is ~35 mm from corner to corner
    m = get_model("scale_offset_pixel")
    worst = max_abs_error(res.depth_model, res.depth_params, m, np.array(PIXEL_TRUE), lo_mm=550, hi_mm=1100)
    assert worst < 4.0 * float(np.sqrt(np.sum(res.depth_std[1:] ** 2))), worst

    simple = calibrate_stereo(views, BOARD, **SIZES, depth_model="scale_offset")
    assert abs(simple.tof.cy - rig.tof.cy) > 20.0 * simple.std["tof"]["cy"]
    assert simple.sigmas["depth"] > res.sigmas["depth"]


def test_wiggle_recovered():
    """A sinusoidal distance error of the fixed period (c / 8 f at 80 MHz, 468 mm) over boards
    at 550-1100 mm (1.2 periods): both amplitudes within 4 standard errors of the truth."""
    views, rig = make_ideal(BOARD, n_views=12, seed=6, depth_params=WIGGLE_TRUE, depth_model="scale_offset_wiggle")
    res = calibrate_stereo(views, BOARD, **SIZES, depth_model="scale_offset_wiggle")
    z = (res.depth_params - np.array(WIGGLE_TRUE)) / res.depth_std
    assert np.all(np.abs(z) < 4.0), z
    assert res.sigmas["depth"] == pytest.approx(SIGMA_DEPTH, rel=0.1)
