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
    assert coverage > 0.8, coverage  # measured 0.86-0.88: the rest is the edge bands and invalid ToF pixels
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


def _cv2_register(reg, measured):
    """cv2.registerDepth on the same inputs, as CALIBRATION-NOTES.md says it needs them: the
    depth corrected by the model, undistorted first (it ignores the depth camera's distortion;
    nearest neighbour, depth is not interpolated), uint16 mm, Rt in metres, with its dilation."""
    import cv2

    fn = getattr(cv2, "registerDepth", None) or cv2.rgbd.registerDepth
    tm, cm = reg.tof_model, reg.camera_model
    corrected = np.where(np.isfinite(measured), reg.depth_model.apply(np.nan_to_num(measured)), 0)
    mx, my = cv2.initUndistortRectifyMap(tm.K, tm.dist_array, None, tm.K, tm.image_size, cv2.CV_32FC1)
    und = cv2.remap(np.rint(corrected).astype(np.uint16), mx, my, cv2.INTER_NEAREST)
    Rt = np.eye(4)
    Rt[:3, :3], Rt[:3, 3] = reg.R_cam_tof, reg.t_cam_tof_mm / 1000.0
    out = fn(tm.K, cm.K, cm.dist_array, Rt, und, cm.image_size, depthDilation=True)
    out = out.astype(float)
    out[out <= 0] = np.nan
    return out


@pytest.mark.parametrize("stem", ["0000"])
def test_cross_check_with_cv2_register_depth(scene, stem):
    """Where both give a value they agree (median |difference| within the ToF noise), and
    tofcal covers more of the pixels both cameras see with a smaller wrong-surface share."""
    import time

    out, calib, reg = scene
    d = read_depth(out / f"depth/{stem}.png")
    t0 = time.perf_counter()
    ours = register_depth(reg, d)
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    theirs = _cv2_register(reg, d)
    t_cv2 = time.perf_counter() - t0
    both, z_true = _seen_by_both(out, calib, reg, stem)
    a, b = np.isfinite(ours.depth_mm), np.isfinite(theirs)
    sigma = _noise_sigma(out, reg, ours, stem)
    assert (a & b).sum() > 0.02 * a.size
    assert np.median(np.abs(ours.depth_mm - theirs)[a & b]) < np.median(sigma)
    cov_ours, cov_cv2 = a[both].mean(), b[both].mean()
    wrong_ours = np.mean(np.abs(ours.depth_mm - z_true)[a] > WRONG_MM)
    wrong_cv2 = np.mean(np.abs(theirs - z_true)[b] > WRONG_MM)
    print(f"coverage {cov_ours:.3f} vs cv2 {cov_cv2:.3f}; wrong surface {wrong_ours:.4f} vs {wrong_cv2:.4f}; "
          f"{1000 * t_ours:.0f} ms vs {1000 * t_cv2:.1f} ms")
    assert cov_ours > cov_cv2 and wrong_ours <= wrong_cv2


def test_color_on_tof_is_occlusion_checked(scene):
    """The colour camera's image sampled onto the ToF grid: a ToF point is marked visible
    exactly when the colour camera's truth sees that point (>= 97 % agreement, the rest at
    depth edges), and its colour is the image's at its projection."""
    out, calib, reg = scene
    stem = "0000"
    r = register_depth(reg, read_depth(out / f"depth/{stem}.png"))
    img = read_image(out / f"left/{stem}.png")
    col, visible = sample_color_on_tof(r, img, reg.camera_model)
    assert col.shape == (*r.edge.shape, 3) and np.isnan(col[~visible]).all()
    # truth: the point's depth in the colour camera against the colour camera's true depth there
    z_c = np.load(out / f"truth/left/{stem}.npy").astype(float)
    uv = reg.camera_model.project(r.points_mm)
    h, w = z_c.shape
    iu, iv = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    truly = np.zeros(len(uv), bool)
    truly[inside] = r.points_mm[inside, 2] < z_c[iv[inside], iu[inside]] * 1.02
    got = visible.ravel()[r.point_index]
    clean = ~r.edge.ravel()[r.point_index]
    assert (~truly).sum() > 50  # the scene hides some ToF points from the colour camera
    assert np.mean(got[clean] == truly[clean]) > 0.97
    k = np.nonzero(got & clean)[0][:50]
    assert np.allclose(col.reshape(-1, 3)[r.point_index[k]], img[iv[k], iu[k]], atol=40)


def test_cli_register(scene, run_cli, tmp_path):
    import cv2

    out, calib, reg = scene
    code, so, se = run_cli("register", out / "truth.json", out, "-o", tmp_path / "r", "--cloud",
                           "--debug-images")
    assert code == 0, se
    assert "2 views of tof registered into left" in so
    png = cv2.imread(str(tmp_path / "r/left/0000.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (480, 640)
    direct = register_depth(reg, read_depth(out / "depth/0000.png")).depth_mm
    assert np.array_equal(png, np.where(np.isfinite(direct), np.rint(np.nan_to_num(direct)), 0).astype(np.uint16))
    ply = (tmp_path / "r/0000.ply").read_bytes()
    n = int(ply.split(b"element vertex ")[1].split(b"\n")[0])
    assert len(ply) - ply.index(b"end_header\n") - 11 == n * 16
    assert (tmp_path / "r/debug/0000.png").is_file() and (tmp_path / "r/register.json").is_file()
    # --jobs 2 gives the same bytes
    code, _, se = run_cli("register", out / "truth.json", out, "-o", tmp_path / "r2", "--jobs", "2", "--to", "left")
    assert code == 0, se
    assert (tmp_path / "r2/left/0001.png").read_bytes() == (tmp_path / "r/left/0001.png").read_bytes()
    # into the right camera
    code, so, se = run_cli("register", out / "truth.json", out, "-o", tmp_path / "r3", "--to", "right")
    assert code == 0 and (tmp_path / "r3/right/0000.png").is_file(), se


def test_cli_register_errors(scene, run_cli, tmp_path):
    import shutil

    out, calib, reg = scene
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    code, _, se = run_cli("register", bad, out, "-o", tmp_path / "o1")
    assert code == 1 and se.count("\n") == 1 and "bad.json" in se
    code, _, se = run_cli("register", out / "truth.json", out, "-o", tmp_path / "o2", "--to", "nosuch")
    assert code == 1 and se.count("\n") == 1 and "truth.json: no camera 'nosuch'" in se
    # a depth map of the wrong size
    s2 = tmp_path / "set"
    shutil.copytree(out, s2)
    import cv2

    cv2.imwrite(str(s2 / "depth/0001.png"), np.full((10, 12), 1000, np.uint16))
    code, _, se = run_cli("register", s2 / "truth.json", s2, "-o", tmp_path / "o3")
    assert code == 1 and se.count("\n") == 1
    assert "depth/0001.png: depth map is 12x10 px; the calibration's ToF camera 'tof' is 88x72" in se
    code, _, se = run_cli("register", out / "truth.json", out, "-o", tmp_path / "o4", "--jobs", "0")
    assert code == 2
