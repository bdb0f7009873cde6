"""tofcal register: ToF depth into a colour camera, measured against the scenes' ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from tofcal.capture import read_depth, read_image
from tofcal.depth.register import (RegisterOptions, Registration, edge_pixels, register_depth,
                                   sample_color_on_tof)
from tofcal.errors import InputError
from tofcal.formats.results import read_results
from tofcal.synth import SynthConfig
from tofcal.synth_rigs import RigSynthConfig

# the robot at half size: 640x480 colour, 88x72 ToF (7.3 colour px per ToF px), two scene views
CFG = RigSynthConfig("robot", scale=0.5, synth=SynthConfig(n_views=2, seed=0))
WRONG_MM = 50.0  # the issue's "wrong surface": more than 50 mm off the truth


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from tofcal.synth_scene import synthesize_scene

    out = tmp_path_factory.mktemp("scene")
    synthesize_scene(CFG, out)
    calib = read_results(out / "truth.json")
    return out, calib, Registration.from_calib(calib)


def _seen_by_both(out, calib, reg, stem):
    """(h, w) bool: colour pixels whose true surface point the ToF camera also sees (inside
    its image, not hidden there: the ToF's own truth at that pixel is the same point)."""
    from tofcal.geometry import pixel_grid, undistort_pixels

    z_c = np.load(out / f"truth/left/{stem}.npy").astype(float)
    z_t = np.load(out / f"truth/tof/{stem}.npy").astype(float)
    m = reg.camera_model
    xy = undistort_pixels(pixel_grid(*m.image_size), m)
    X_c = np.column_stack([xy, np.ones(len(xy))]) * z_c.reshape(-1, 1)
    X_t = (X_c - reg.t_cam_tof_mm) @ reg.R_cam_tof  # camera -> ToF frame
    uv = reg.tof_model.project(X_t)
    w, h = reg.tof_model.image_size
    iu, iv = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    same = np.zeros(len(X_t), bool)
    same[inside] = np.abs(z_t[iv[inside], iu[inside]] - X_t[inside, 2]) < 0.01 * X_t[inside, 2]
    return same.reshape(z_c.shape), z_c


def _noise_sigma(out, reg, r, stem):
    """The injected ToF depth noise of each registered pixel's source: k / sqrt(amplitude)."""
    amp = read_image(out / f"ir/{stem}.png").astype(float).ravel()
    src = r.source[np.isfinite(r.depth_mm)]
    return CFG.synth.depth_noise_k / np.sqrt(np.clip(amp[src], 1, None))


@pytest.mark.parametrize("stem", ["0000", "0001"])
def test_register_against_truth(scene, stem):
    """The issue's numbers: median |error| within 1.5x the ToF depth noise where both cameras
    see the true surface; fewer than 0.5 % of registered pixels more than 50 mm off (occlusion
    handled); and no hole inside a surface the ToF measured (the footprints leave no cracks)."""
    out, calib, reg = scene
    r = register_depth(reg, read_depth(out / f"depth/{stem}.png"))
    both, z_true = _seen_by_both(out, calib, reg, stem)
    ok = np.isfinite(r.depth_mm)
    err = r.depth_mm - z_true
    sigma = _noise_sigma(out, reg, r, stem)
    assert np.median(np.abs(err[ok & both])) < 1.5 * np.median(sigma)
    wrong = np.mean(np.abs(err[ok]) > WRONG_MM)
    assert wrong < 0.005
    coverage = ok[both].mean()
    assert coverage > 0.7, coverage  # measured 0.77-0.78: the rest is the edge bands and invalid ToF pixels
    # no cracks: where a 3x3 block of ToF pixels is valid and not an edge, every colour pixel
    # its centre footprint covers has a value
    d = read_depth(out / f"depth/{stem}.png")
    good = np.isfinite(d) & ~r.edge
    import cv2

    solid = cv2.erode(good.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool).ravel()
    won = r.source >= 0
    inner = np.zeros(r.source.shape, bool)
    inner[won] = solid[r.source[won]]
    assert inner.sum() > 0.3 * inner.size
    assert np.isfinite(r.depth_mm[inner]).all()


def test_edges_occlude_but_write_nothing_and_invalid_stays_invalid():
    """A foreground square before a far plane, through pinhole cameras 40 mm apart: the mixed
    pixels on its border write no value but keep the far plane from showing through next to
    it; invalid ToF pixels give no value; elsewhere the depth is the plane's exactly."""
    K = [[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]]
    Kc = [[400.0, 0, 199.5], [0, 400.0, 159.5], [0, 0, 1]]
    calib = {"schema": "tofcal.results", "schema_version": 2, "kind": "truth",
             "rig": {"reference": "rgb", "cameras": ["rgb", "tof"]},
             "cameras": {"rgb": {"kind": "color", "image_size": [400, 320], "K": Kc, "dist": [0] * 5,
                                 "extrinsics": {"to": "rgb", "R": np.eye(3).tolist(), "t_mm": [0, 0, 0]}},
                         "tof": {"kind": "tof", "image_size": [100, 80], "K": K, "dist": [0] * 5,
                                 "extrinsics": {"to": "rgb", "R": np.eye(3).tolist(), "t_mm": [40.0, 0, 0]},
                                 "depth_model": {"kind": "scale_offset", "scale": 1.0, "offset_mm": 0.0},
                                 "depth_kind": "z"}}}
    d = np.full((80, 100), 2000.0)
    d[30:50, 40:60] = 1000.0  # the square
    d[30:50, 39] = 1500.0  # a mixed column on its left border
    d[5:10, 5:10] = np.nan  # invalid
    r = register_depth(calib, d)
    assert edge_pixels(d, 0.03)[30:50, 38:41].all()
    ok = np.isfinite(r.depth_mm)
    # the far plane (z = 2000, frontal) and the square are registered at their own depth
    assert np.allclose(r.depth_mm[ok & (r.depth_mm > 1800)], 2000.0)
    assert np.allclose(r.depth_mm[ok & (r.depth_mm < 1200)], 1000.0)
    assert not np.any(ok & (r.depth_mm > 1200) & (r.depth_mm < 1800))  # the mixed values wrote nothing
    # the invalid block: the colour pixels it maps to have no value (ToF u 5..9 -> colour x ~ 32..51 at 2 m)
    assert not ok[4 * 5 + 2:4 * 10 - 2, 4 * 5 + 8 + 2:4 * 10 + 8 - 2].any()
    # occlusion: every colour pixel the square's footprint covers holds the square or nothing,
    # never the plane behind it (the z-buffer), and inside the square there is no crack
    sq = (r.zbuffer_mm < 1200)
    assert np.all(~ok[sq] | (r.depth_mm[sq] < 1200))
    rows = np.nonzero(sq.any(1))[0]
    cols = np.nonzero(sq.any(0))[0]
    inner = np.zeros_like(sq)
    inner[rows[0] + 8:rows[-1] - 8, cols[0] + 8:cols[-1] - 8] = True
    assert np.all(r.depth_mm[inner] == 1000.0)
    # the mixed column's footprint is in the z-buffer (it occludes) but not in the output
    assert np.any((r.zbuffer_mm > 1400) & (r.zbuffer_mm < 1600)) and not np.any(
        (r.depth_mm > 1400) & (r.depth_mm < 1600))


def test_depth_model_and_radial_depth():
    """The calibration's depth model is applied, and radial depth is the distance along the ray."""
    K = [[100.0, 0, 49.5], [0, 100.0, 39.5], [0, 0, 1]]
    cam = {"kind": "color", "image_size": [100, 80], "K": K, "dist": [0] * 5,
           "extrinsics": {"to": "c", "R": np.eye(3).tolist(), "t_mm": [0, 0, 0]}}
    tof = dict(cam, kind="tof", depth_model={"kind": "scale_offset", "scale": 1.01, "offset_mm": -5.0},
               depth_kind="radial")
    calib = {"schema": "tofcal.results", "schema_version": 2, "kind": "truth",
             "rig": {"reference": "c", "cameras": ["c", "tof"]}, "cameras": {"c": cam, "tof": tof}}
    reg = Registration.from_calib(calib)
    z = 1500.0  # a frontal plane; the sensor reports the radial distance before correction
    norm = np.linalg.norm(reg.centre_rays, axis=2)
    measured = (z * norm + 5.0) / 1.01
    r = register_depth(reg, measured)
    ok = np.isfinite(r.depth_mm)
    assert ok.mean() > 0.9
    assert np.abs(r.depth_mm[ok] - z).max() < 1e-6


def test_bad_inputs_name_the_problem(scene):
    out, calib, reg = scene
    with pytest.raises(InputError, match=r"depth\.png: depth map is 10x8 px; the calibration's ToF camera 'tof' is 88x72"):
        register_depth(reg, np.ones((8, 10)), source="depth.png")
    with pytest.raises(InputError, match=r"truth\.json: no camera 'nosuch' \(cameras: left, right, tof\)"):
        Registration.from_calib(calib, to="nosuch", source="truth.json")
    with pytest.raises(InputError, match="not a ToF camera"):
        Registration.from_calib(calib, tof="right")
    with pytest.raises(InputError, match="edge threshold"):
        RegisterOptions(edge_threshold=0)
