"""Depth correction models (registry, inverse, Jacobians) and board-region depth samples."""

from __future__ import annotations

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.errors import InputError
from tofcal.geometry import R_from_rvec
from tofcal.rig import DepthModel
from tofcal.depth_model import REGISTRY, get_model, max_abs_error
from tofcal.solve.depth_samples import board_region_mask, extract_depth_samples

PARAMS = {"scale_offset": [1.006, -8.0], "offset": [4.5], "scale_offset_quadratic": [0.995, 6.0, 2.5],
          "scale_offset_wiggle": [1.003, -5.0, 4.0, -2.5],
          "scale_offset_pixel": [1.004, -6.0, -5.0, 12.0, 3.0, -2.0, 4.0],
          "scale_pixel_offset": [1.004, -6.0, -5.0, 12.0, 3.0, -2.0, 4.0],
          "scale_pixel_offset_wiggle": [1.004, -6.0, -5.0, 12.0, 3.0, -2.0, 4.0, 3.0, -2.0]}


def _pix_n(n: int) -> np.ndarray:
    return np.random.default_rng(3).uniform(-1, 1, (n, 2))


def test_every_registered_model_has_test_parameters():
    assert set(PARAMS) == set(REGISTRY)


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_inverse_round_trips(name):
    m = get_model(name)
    p = np.array(PARAMS[name])
    true = np.linspace(300, 4000, 50)
    pn = _pix_n(50)
    meas = m.measured_from_true(p, true, pix_n=pn)
    assert np.allclose(m.apply(p, meas, pix_n=pn), true, atol=1e-8)
    # images: any shape with pix_n of that shape + (2,)
    img = true.reshape(5, 10)
    assert np.allclose(m.measured_from_true(p, img, pix_n=pn.reshape(5, 10, 2)), meas.reshape(5, 10))


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_results_dict_round_trips(name):
    p = np.array(PARAMS[name])
    dm = DepthModel(kind=name, params=p)
    d = dm.to_dict()
    assert d["kind"] == name and DepthModel.from_dict(d) == dm
    if "wiggle" in name:
        with pytest.raises(InputError, match="period_mm 300"):
            DepthModel.from_dict({**d, "period_mm": 300.0})


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_jacobian_of_the_inverse(name):
    m = get_model(name)
    p = np.array(PARAMS[name])
    true = np.linspace(500, 2500, 7)
    pn = _pix_n(7)
    meas, dp, dt = m.jacobian_measured_from_true(p, true, pix_n=pn)
    h = 1e-6
    for j in range(m.n_params):
        e = np.zeros_like(p)
        e[j] = h * max(1.0, abs(p[j]))
        fd = (m.measured_from_true(p + e, true, pix_n=pn) - m.measured_from_true(p - e, true, pix_n=pn)) / (2 * e[j])
        assert np.allclose(dp[:, j], fd, rtol=1e-6, atol=1e-6)
    fd = (m.measured_from_true(p, true + 1e-3, pix_n=pn) - m.measured_from_true(p, true - 1e-3, pix_n=pn)) / 2e-3
    assert np.allclose(dt, fd, rtol=1e-7)


def test_pixel_model_needs_the_pixels_and_depth_only_models_ignore_them():
    from tofcal.depth_model import normalized_pixel, normalized_pixel_grid

    m = get_model("scale_offset_pixel")
    p = np.array(PARAMS["scale_offset_pixel"])
    assert m.needs_pixel and not get_model("scale_offset").needs_pixel
    with pytest.raises(InputError, match="needs the pixel position"):
        m.apply(p, np.array([1000.0]))
    with pytest.raises(InputError, match="pixel positions"):
        m.apply(p, np.array([1000.0, 1100.0]), pix_n=np.zeros((3, 2)))
    # the image's outer edges at -1 / +1, its centre at 0 (OpenCV pixel centres)
    assert np.allclose(normalized_pixel(np.array([[-0.5, -0.5], [511.5, 423.5], [255.5, 211.5]]), (512, 424)),
                       [[-1, -1], [1, 1], [0, 0]])
    g = normalized_pixel_grid((4, 3))
    assert g.shape == (3, 4, 2) and np.allclose(g[0, 0], [-0.75, -2 / 3]) and np.allclose(g[2, 3], [0.75, 2 / 3])
    # at the image centre the pixel terms vanish; at the right edge x = 1 adds c_x + c_xx
    assert m.apply(p, np.array([1000.0]), pix_n=np.zeros((1, 2)))[0] == pytest.approx(1.004 * 1000 - 6.0)
    assert m.apply(p, np.array([1000.0]), pix_n=np.array([[1.0, 0.0]]))[0] == pytest.approx(1004 - 6 - 5 + 3)
    so = get_model("scale_offset")
    assert np.allclose(so.apply(np.array([1.0, 2.0]), np.array([5.0]), pix_n=np.ones((1, 2))), [7.0])
    dm = DepthModel(kind="scale_offset_pixel", params=p)
    assert dm.needs_pixel and DepthModel.from_dict(dm.to_dict()) == dm


def test_wiggle_period_is_the_modulation_alias_and_is_checked_on_read():
    from tofcal.depth_model import WIGGLE_PERIOD_MM

    m = get_model("scale_offset_wiggle")
    # c / (8 f) at 80 MHz
    assert WIGGLE_PERIOD_MM == pytest.approx(468.43, abs=0.01)
    d = m.to_dict(np.array(PARAMS["scale_offset_wiggle"]))
    assert d["period_mm"] == pytest.approx(WIGGLE_PERIOD_MM)
    assert np.allclose(m.params_from_dict(d), PARAMS["scale_offset_wiggle"])
    with pytest.raises(InputError, match="period_mm 300"):
        m.params_from_dict({**d, "period_mm": 300.0})
    # one period on: the same wiggle
    p = np.array([1.0, 0.0, 4.0, -2.5])
    a = m.apply(p, np.array([1000.0, 1000.0 + WIGGLE_PERIOD_MM])) - np.array([1000.0, 1000.0 + WIGGLE_PERIOD_MM])
    assert a[0] == pytest.approx(a[1])


def test_max_abs_error_spans_the_image_for_pixel_models():
    m, so = get_model("scale_offset_pixel"), get_model("scale_offset")
    p = np.array([1.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0])  # 10 mm at the top / bottom edge
    assert max_abs_error(m, p, so, np.array([1.0, 0.0])) == pytest.approx(10.0)


def test_scale_offset_matches_rig_depth_model():
    dm = DepthModel(scale=1.004, offset_mm=-6.0)
    m = get_model("scale_offset")
    z = np.array([500.0, 1234.5, 2500.0])
    assert np.allclose(m.apply(dm.params, z), dm.apply(z))
    assert np.allclose(m.measured_from_true(dm.params, z), dm.measured_from_true(z))


def test_registry_errors_and_dicts():
    with pytest.raises(InputError, match="unknown depth model 'spline'.*scale_offset"):
        get_model("spline")
    m = get_model("scale_offset")
    d = m.to_dict(np.array([1.01, 3.0]), np.array([1e-4, 0.2]))
    assert d == {"kind": "scale_offset", "scale": 1.01, "offset_mm": 3.0,
                 "std": {"scale": 1e-4, "offset_mm": 0.2}}
    assert np.allclose(m.params_from_dict(d), [1.01, 3.0])


def test_max_abs_error_is_the_worst_case_over_the_range():
    m = get_model("scale_offset")
    assert max_abs_error(m, np.array([1.001, 0.0]), m, np.array([1.0, 0.0])) == pytest.approx(2.5)
    with pytest.raises(InputError):
        max_abs_error(m, np.array([1.0, 0.0]), m, np.array([1.0, 0.0]), lo_mm=2000, hi_mm=1000)


# --- board-region depth samples ---------------------------------------------------------------
TOF = CameraModel((160, 120), 120.0, 120.0, 79.5, 59.5, (-0.1, 0.02, 0, 0, 0))


def _pose(board: Board, z: float = 800.0, tilt=(0.3, -0.2, 0.1)):
    R = R_from_rvec(tilt)
    cx, cy = board.centre_mm
    return R, np.array([0.0, 0.0, z]) - R @ np.array([cx, cy, 0.0])


def _render(board: Board, R, t, *, noise=1.0, seed=0, wall=2500.0):
    from tofcal.geometry import pixel_grid, rays_from_pixels

    rng = np.random.default_rng(seed)
    pix = pixel_grid(*TOF.image_size)
    ray = rays_from_pixels(pix, TOF)
    n = R[:, 2]
    z = (n @ t) / (ray @ n)
    Xb = (ray * z[:, None] - t) @ R
    on = board.on_plate(Xb[:, 0], Xb[:, 1])
    if board.kind == "holes":
        on &= ~board.in_hole(Xb[:, 0], Xb[:, 1])
    d = np.where(on, z, wall) + rng.normal(0, noise, len(z))
    return d.reshape(TOF.height, TOF.width), on.reshape(TOF.height, TOF.width)


@pytest.mark.parametrize("spec", ["checkerboard:9x6:40", "holes:6x4:70:40:500x360"])
def test_region_mask_lies_on_the_plate(spec):
    board = Board.parse(spec)
    R, t = _pose(board)
    _, on = _render(board, R, t, noise=0.0)
    mask = board_region_mask(board, TOF, R, t, erode_px=2.0)
    assert mask.sum() > (0.3 if board.kind == "holes" else 0.6) * on.sum()  # holes grown by margins
    assert not np.any(mask & ~on)  # eroded region: never off the plate or in a hole


def test_extract_samples_drops_background_and_bounds_count():
    board = Board.parse("checkerboard:9x6:40")
    R, t = _pose(board)
    depth, _ = _render(board, R, t)
    depth[30:34, 60:64] = 400.0  # a blob of outliers on the board
    depth[50, 50:70] = np.nan
    s = extract_depth_samples(depth, board, TOF, R, t, depth_kind="z", view="0000", max_samples=300)
    assert s.n == 300 and s.counts["inliers"] < s.counts["valid"]
    assert np.all(np.abs(s.measured_mm - 400.0) > 100)
    assert s.plane.rms_mm == pytest.approx(1.0, rel=0.15)


def test_extract_samples_rejects_wrong_shape_and_empty_region():
    board = Board.parse("checkerboard:9x6:40")
    R, t = _pose(board)
    with pytest.raises(InputError, match="depth map is 10x10"):
        extract_depth_samples(np.ones((10, 10)), board, TOF, R, t, depth_kind="z", view="0003")
    s = extract_depth_samples(np.full((120, 160), np.nan), board, TOF, R, t, depth_kind="z")
    assert s.n == 0 and s.plane is None


def test_truth_comparison_spans_the_image_for_pixel_models():
    """tofcal.report.truth: a pixel-position truth against a depth-only estimate is the
    worst difference over the image (here the 10 mm y term at the top / bottom edge)."""
    from tofcal.report.truth import depth_model_error_mm

    true = {"kind": "scale_offset_pixel", "scale": 1.0, "offset_mm": 0.0, "pixel_y_mm": 10.0}
    est = {"kind": "scale_offset", "scale": 1.0, "offset_mm": 0.0}
    assert depth_model_error_mm(est, true) == pytest.approx(10.0)
    assert depth_model_error_mm(true, true) == pytest.approx(0.0, abs=1e-9)
