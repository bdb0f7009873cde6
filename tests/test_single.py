"""Single-camera calibration: ground truth, OpenCV and mrcal agreement, honest errors."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.errors import InputError, SolveError
from tofcal.geometry import R_from_rvec
from tofcal.solve.single import calibrate_single, zhang_intrinsics

TRUE = CameraModel((1280, 960), 1000.0, 1002.0, 645.0, 478.0,
                   (-0.2, 0.08, 0.001, -0.0005, -0.01))


def synth_views(n_views=12, *, seed=0, noise=0.1, board="checkerboard:9x6:40", camera=TRUE,
                tilt_deg=(5.0, 40.0), same_rotation=False):
    """Random board poses seen fully by ``camera``; corners with Gaussian noise (px)."""
    rng = np.random.default_rng(seed)
    b = Board.parse(board)
    P = b.object_points()
    centre = np.array([*b.centre_mm, 0.0])
    w, h = camera.image_size
    obj, img, poses = [], [], []
    R_fixed = None
    while len(obj) < n_views:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R = R_from_rvec(axis * np.radians(rng.uniform(*tilt_deg)))
        if same_rotation:
            R_fixed = R if R_fixed is None else R_fixed
            R = R_fixed
        z = rng.uniform(550, 1100)
        t = np.array([*(rng.uniform(-0.25, 0.25, 2) * z), z]) - R @ centre
        px = camera.project(P @ R.T + t)
        if np.any(px < 0) or np.any(px[:, 0] > w - 1) or np.any(px[:, 1] > h - 1):
            continue
        obj.append(P.copy())
        img.append(px + rng.normal(scale=noise, size=px.shape))
        poses.append((R, t))
    return obj, img, poses


def _params(cam: CameraModel, nd: int | None = None) -> np.ndarray:
    d = cam.dist if nd is None else cam.dist[:nd]
    return np.array([cam.fx, cam.fy, cam.cx, cam.cy, *d])


def _stds(std: dict, nd: int | None = None) -> np.ndarray:
    d = std["dist"] if nd is None else std["dist"][:nd]
    return np.array([std["fx"], std["fy"], std["cx"], std["cy"], *d])


# --- ground truth --------------------------------------------------------------------------

def test_recovers_truth_within_predicted_errors():
    obj, img, poses = synth_views(15, seed=4, noise=0.1)
    r = calibrate_single(obj, img, TRUE.image_size)
    z = (_params(r.camera) - _params(TRUE)) / _stds(r.std)
    assert np.all(np.abs(z) < 3.0), z
    assert r.warnings == [] and r.excluded == {} and r.rejected_points == {}
    assert r.sigma_px == pytest.approx(0.1, rel=0.1)
    assert r.rms_px == pytest.approx(0.1 * np.sqrt(2), rel=0.1)
    assert len(r.per_view) == 15 and all(not v["excluded"] for v in r.per_view)
    # poses: board -> camera, near the truth
    from tofcal.geometry import rvec_from_R

    for (R, t), rv, tv, s in zip(poses, r.rvecs, r.tvecs, r.pose_std):
        assert np.all(np.abs(np.r_[rv - rvec_from_R(R), tv - t]) < 4.5 * s)
    # residual convention: observed - projected
    k = 3
    proj = r.camera.project(obj[k] @ R_from_rvec(r.rvecs[k]).T + r.tvecs[k])
    assert np.allclose(r.residuals[k], img[k] - proj, atol=1e-9)


def test_zhang_initialization_is_close():
    cam = TRUE.with_(dist=(0, 0, 0, 0, 0))
    obj, img, _ = synth_views(6, seed=1, noise=0.0, camera=cam)
    import cv2

    Hs = [cv2.findHomography(P[:, :2], p, 0)[0] for P, p in zip(obj, img)]
    K, how = zhang_intrinsics(Hs, cam.image_size)
    assert how == "zhang"
    assert np.allclose(K, cam.K, rtol=1e-6, atol=1e-4)
    K2, how2 = zhang_intrinsics(Hs[:1], cam.image_size)  # one view: centre + f fallback
    assert how2 == "centre+f"
    assert K2[0, 0] == pytest.approx(1001.0, rel=0.02)


def test_honest_standard_errors_over_seeds():
    """Spread of the estimates over 20 seeds / mean predicted std, per parameter."""
    z, s = [], []
    for seed in range(20):
        obj, img, _ = synth_views(8, seed=100 + seed, noise=0.2, board="checkerboard:6x5:60")
        r = calibrate_single(obj, img, TRUE.image_size)
        z.append(_params(r.camera, 2) - _params(TRUE, 2))
        s.append(_stds(r.std, 2))
    z, s = np.array(z), np.array(s)
    ratio = z.std(axis=0, ddof=1) / s.mean(axis=0)
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio
    assert np.sqrt(np.mean((z / s) ** 2)) == pytest.approx(1.0, abs=0.3)


# --- cross-checks ----------------------------------------------------------------------------

@pytest.mark.parametrize("kw,flags_name", [
    ({}, None),
    ({"fix_k3": True}, "CALIB_FIX_K3"),
    ({"fix_tangential": True}, "CALIB_ZERO_TANGENT_DIST"),
    ({"fix_aspect": True}, "CALIB_FIX_ASPECT_RATIO"),
])
def test_agrees_with_opencv(kw, flags_name):
    import cv2

    obj, img, _ = synth_views(12, seed=7, noise=0.15)
    r = calibrate_single(obj, img, TRUE.image_size, **kw)
    flags = getattr(cv2, flags_name) if flags_name else 0
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    rms, K, d, _, _ = cv2.calibrateCamera(
        [o.astype(np.float32) for o in obj], [p.astype(np.float32) for p in img],
        TRUE.image_size, np.diag([1000.0, 1000.0, 1.0]), None, flags=flags, criteria=crit)
    theirs = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d.ravel()[:5]])
    s = _stds(r.std)
    free = s > 0
    assert np.all(np.abs(_params(r.camera) - theirs)[free] < 0.01 * s[free])
    assert np.all(theirs[~free] == 0) or kw.get("fix_aspect")
    assert r.rms_px == pytest.approx(rms, abs=1e-5)


def test_rational_model_against_opencv():
    import cv2

    cam8 = CameraModel((1280, 960), 1000.0, 1002.0, 645.0, 478.0,
                       (-0.2, 0.08, 0.001, -0.0005, -0.01, 0.05, 0.01, 0.0), "opencv8")
    obj, img, _ = synth_views(15, seed=2, noise=0.1, camera=cam8)
    r = calibrate_single(obj, img, cam8.image_size, lens_model="opencv8")
    assert r.camera.lens_model == "opencv8" and len(r.std["dist"]) == 8
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 300, 1e-15)
    rms, K, d, _, _ = cv2.calibrateCamera(
        [o.astype(np.float32) for o in obj], [p.astype(np.float32) for p in img],
        cam8.image_size, None, None, flags=cv2.CALIB_RATIONAL_MODEL, criteria=crit)
    ours = _params(r.camera)[:4]
    theirs = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    assert np.all(np.abs(ours - theirs) < 0.1 * _stds(r.std)[:4])
    assert r.rms_px <= rms + 1e-6  # at least as good a minimum as OpenCV's
    # the rational terms are strongly correlated: said so
    assert any("near singular" in w for w in r.warnings) or r.condition > 1e6


def test_agrees_with_mrcal():
    mrcal = pytest.importorskip("mrcal")
    import cv2

    obj, img, _ = synth_views(12, seed=11, noise=0.15)
    r = calibrate_single(obj, img, TRUE.image_size)
    # mrcal seeded independently: rough intrinsics, PnP poses with them
    intr = np.array([[950.0, 950.0, 639.5, 479.5, 0, 0, 0, 0, 0]])
    K0 = np.array([[950.0, 0, 639.5], [0, 950.0, 479.5], [0, 0, 1]])
    frames = []
    for P, p in zip(obj, img):
        _, rv, tv = cv2.solvePnP(P, p, K0, None)
        frames.append(np.r_[rv.ravel(), tv.ravel()])
    frames = np.array(frames)
    obs = np.ones((len(obj), 6, 9, 3))
    for k, p in enumerate(img):
        obs[k, :, :, :2] = p.reshape(6, 9, 2)  # H = rows, W = cols: index row * cols + col
    idx = np.array([[k, 0, -1] for k in range(len(obj))], np.int32)
    mrcal.optimize(
        intrinsics=intr, rt_cam_ref=np.zeros((0, 6)), rt_ref_frame=frames, points=None,
        observations_board=obs, indices_frame_camintrinsics_camextrinsics=idx,
        observations_point=None, indices_point_camintrinsics_camextrinsics=None,
        lensmodel="LENSMODEL_OPENCV5", imagersizes=np.array([TRUE.image_size], np.int32),
        calibration_object_spacing=40.0, do_optimize_intrinsics_core=True,
        do_optimize_intrinsics_distortions=True, do_optimize_extrinsics=False,
        do_optimize_frames=True, do_optimize_calobject_warp=False,
        do_apply_outlier_rejection=False, do_apply_regularization=False, verbose=False)
    diff = (intr[0] - _params(r.camera)) / _stds(r.std)
    assert np.all(np.abs(diff) < 0.01), diff


# --- outliers, exclusions, robust loss ----------------------------------------------------------

def test_rejects_corner_outliers_and_bad_views_and_reports_them():
    obj, img, _ = synth_views(12, seed=5, noise=0.1)
    clean = calibrate_single(obj, img, TRUE.image_size)
    img = [p.copy() for p in img]
    img[2][[3, 17, 40]] += [[4.0, -3.0], [-5.0, 2.0], [3.0, 3.0]]  # three bad corners
    img[7] += np.random.default_rng(0).normal(scale=1.5, size=img[7].shape)  # a bad view
    img[9] += np.random.default_rng(1).normal(scale=0.4, size=img[9].shape)  # a noisy view
    names = [f"v{i:02d}" for i in range(12)]
    r = calibrate_single(obj, img, TRUE.image_size, view_names=names)
    assert r.rejected_points.get("v02") == 3
    assert not r.inliers[2][[3, 17, 40]].any() and r.inliers[2].sum() == 51
    assert set(r.excluded) == {"v07", "v09"}
    assert re.match(r"view RMS 2\.\d+ px \(robust\) > 3 x median 0\.1\d+ px", r.excluded["v07"])
    assert re.match(r"view RMS 0\.\d+ px \(robust\) > 3 x median 0\.1\d+ px", r.excluded["v09"])
    row = next(v for v in r.per_view if v["view"] == "v07")
    assert row["excluded"] and row["reason"] and row["rms_px"] > 1.0
    assert next(v for v in r.per_view if v["view"] == "v02")["n_points"] == 51
    assert not r.used[7] and r.rvecs[7] is not None
    assert any("rejected 3 corner" in w for w in r.warnings)
    assert any(w.startswith("view v07 not used") for w in r.warnings)
    z = (_params(r.camera) - _params(clean.camera)) / _stds(clean.std)
    assert np.all(np.abs(z) < 1.0), z
    # without rejection the outliers are kept and hurt
    r0 = calibrate_single(obj, img, TRUE.image_size, view_names=names, reject_outliers=False)
    assert r0.excluded == {} and r0.rejected_points == {} and r0.rms_px > 2 * r.rms_px


@pytest.mark.parametrize("loss", ["huber", "soft_l1"])
def test_robust_loss_downweights_outliers(loss):
    obj, img, _ = synth_views(10, seed=6, noise=0.1)
    img = [p.copy() for p in img]
    rng = np.random.default_rng(1)
    for k in range(10):
        img[k][rng.choice(54, 2, replace=False)] += rng.normal(scale=6.0, size=(2, 2))
    plain = calibrate_single(obj, img, TRUE.image_size, reject_outliers=False)
    robust = calibrate_single(obj, img, TRUE.image_size, robust=loss, reject_outliers=False)
    e_plain = np.abs(_params(plain.camera) - _params(TRUE))[:4]
    e_robust = np.abs(_params(robust.camera) - _params(TRUE))[:4]
    assert np.linalg.norm(e_robust) < 0.5 * np.linalg.norm(e_plain)
    assert robust.options["robust"] == loss and robust.options["robust_scale_px"] > 0


def test_fixed_principal_point_and_aspect_stay_fixed():
    obj, img, _ = synth_views(8, seed=16, noise=0.1)
    init = TRUE.with_(fx=990.0, fy=990.0 * 1.002, cx=640.0, cy=480.0, dist=(0, 0, 0, 0, 0))
    r = calibrate_single(obj, img, TRUE.image_size, init=init, fix_principal_point=True,
                         fix_aspect=True)
    assert (r.camera.cx, r.camera.cy) == (640.0, 480.0) and r.std["cx"] == r.std["cy"] == 0.0
    assert r.camera.fy / r.camera.fx == pytest.approx(1.002, rel=1e-12)
    assert r.param_names[:1] == ["f"] and "cx" not in r.param_names
    assert r.std["fy"] == pytest.approx(1.002 * r.std["fx"])


def test_exclude_by_hand():
    obj, img, _ = synth_views(6, seed=8)
    names = ["a", "b", "c", "d", "e", "f"]
    r = calibrate_single(obj, img, TRUE.image_size, view_names=names, exclude=["c"])
    assert r.excluded == {"c": "excluded by hand"} and r.used == [True, True, False, True, True, True]
    assert r.per_view[2]["excluded"] and r.per_view[2]["reason"] == "excluded by hand"
    with pytest.raises(InputError, match="unknown views: zz"):
        calibrate_single(obj, img, TRUE.image_size, view_names=names, exclude=["zz"])


# --- bad input and warnings ---------------------------------------------------------------------

def test_too_few_views_names_them():
    obj, img, _ = synth_views(5, seed=9)
    empty = (np.zeros((0, 3)), np.zeros((0, 2)))
    obj2 = [empty[0], empty[0], empty[0], obj[0], empty[0], empty[0], empty[0], obj[1]]
    img2 = [empty[1], empty[1], empty[1], img[0], empty[1], empty[1], empty[1], img[1]]
    names = [f"{i:04d}" for i in range(8)]
    with pytest.raises(SolveError) as e:
        calibrate_single(obj2, img2, TRUE.image_size, view_names=names)
    assert str(e.value) == "only 2 views with the board detected (0003, 0007); need at least 3"


def test_parallel_planes_are_degenerate():
    obj, img, _ = synth_views(6, seed=10, same_rotation=True, noise=0.05)
    with pytest.raises(SolveError, match="degenerate geometry: all 6 board planes are parallel"):
        calibrate_single(obj, img, TRUE.image_size)


def test_fronto_parallel_warns_focal_unobservable():
    obj, img, _ = synth_views(8, seed=12, tilt_deg=(2.0, 6.0), noise=0.1)
    r = calibrate_single(obj, img, TRUE.image_size, fix_k3=True)
    assert any("fronto-parallel" in w for w in r.warnings)
    assert any(re.match(r"f[xy] is poorly determined", w) for w in r.warnings)


def test_non_convergence_reports_last_cost():
    obj, img, _ = synth_views(6, seed=13)
    with pytest.raises(SolveError, match=r"did not converge after 1 iterations \(last cost "):
        calibrate_single(obj, img, TRUE.image_size, max_iterations=1)


@pytest.mark.realdata
def test_rejection_that_breaks_convergence_keeps_the_converged_solve():
    """poveryang-tof100 IR (100x101, near-fronto-parallel): after dropping 13 corners the
    solve no longer converges; the calibration keeps the solve before that round (it failed
    outright before) and agrees with cv2.calibrateCamera on the same corners."""
    import cv2

    from conftest import real_set
    from tofcal.detect.stage import detect_set
    from tofcal.capture import load_capture_set

    board = Board.parse("checkerboard:5x4:40")
    ds = detect_set(load_capture_set(real_set("poveryang-tof100")), board, cameras=["ir"], jobs=1)
    dets = [d for d in ds.detections if d.found]
    obj = [board.object_points()[d.ids] for d in dets]
    img = [np.asarray(d.points_px, float) for d in dets]
    r = calibrate_single(obj, img, dets[0].image_size, fix_k3=True)
    assert any("outlier rejection stopped" in w for w in r.warnings), r.warnings
    assert not r.rejected_points and not r.excluded
    rms, K, dist, _, _ = cv2.calibrateCamera(
        [o.astype(np.float32) for o in obj], [p.astype(np.float32) for p in img], dets[0].image_size,
        None, None, flags=cv2.CALIB_FIX_K3,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 500, 1e-15))
    assert r.rms_px == pytest.approx(rms, abs=1e-4)
    assert abs(r.camera.fx - K[0, 0]) < 0.05 * r.std["fx"]


def test_input_validation():
    obj, img, _ = synth_views(4, seed=14)
    with pytest.raises(InputError, match="image points must have shape"):
        calibrate_single(obj, [p[:5] for p in img], TRUE.image_size)
    with pytest.raises(InputError, match="unknown lens model"):
        calibrate_single(obj, img, TRUE.image_size, lens_model="scaramuzza")
    bumpy = [P + np.array([0, 0, 1.0]) for P in obj]
    with pytest.raises(InputError, match="not on the z = 0 plane"):
        calibrate_single(bumpy, img, TRUE.image_size)
    # a non-planar target works from an initial camera
    r = calibrate_single(bumpy, img, TRUE.image_size, init=TRUE.with_(fx=990.0))
    assert abs(r.camera.fx - TRUE.fx) < 5 * r.std["fx"]


def test_block_lm_is_fast_for_20_views():
    import time

    obj, img, _ = synth_views(20, seed=15, noise=0.1)
    t0 = time.perf_counter()
    r = calibrate_single(obj, img, TRUE.image_size)
    assert time.perf_counter() - t0 < 2.0  # measured ~0.03 s idle
    assert r.n_iterations < 30


# --- results file and CLI --------------------------------------------------------------------

def _fake_set(tmp_path, n_views=6, found=None, camera_dir="rgb", camera="rgb", seed=20):
    """A capture set of tiny placeholder images plus a detections.json of synthetic corners."""
    import cv2

    from tofcal.detect import Detection
    from tofcal.detect.stage import DetectionSet

    board = Board.parse("checkerboard:9x6:40")
    root = tmp_path / "set"
    (root / camera_dir).mkdir(parents=True)
    (root / "rig.toml").write_text(f'board = "{board.spec}"\n')
    obj, img, _ = synth_views(n_views, seed=seed, noise=0.1)
    dets = []
    for k in range(n_views):
        stem = f"{k:04d}"
        path = root / camera_dir / f"{stem}.png"
        cv2.imwrite(str(path), np.full((8, 8), 128, np.uint8))
        ok = found is None or k in found
        dets.append(Detection(view=stem, camera=camera, found=ok, image_size=TRUE.image_size,
                              ids=np.arange(54) if ok else np.zeros(0, int),
                              points_px=img[k] if ok else np.zeros((0, 2)),
                              error="" if ok else f"{path}: board not found",
                              image_path=str(path)))
    det_path = tmp_path / "detections.json"
    DetectionSet(board=board, detections=dets, root=str(root)).save(det_path)
    return root, det_path, board


def test_results_file_layout(tmp_path):
    from tofcal.formats.results import validate
    from tofcal.solve.results_io import camera_block, single_results

    obj, img, _ = synth_views(5, seed=21)
    r = calibrate_single(obj, img, TRUE.image_size, view_names=list("abcde"), exclude=["d"])
    blk = camera_block(r)
    assert blk["image_size"] == [1280, 960] and blk["lens_model"] == "opencv5"
    assert np.allclose(blk["K"], r.camera.K) and blk["dist"] == list(r.camera.dist)
    assert set(blk["std"]) == {"fx", "fy", "cx", "cy", "dist"} and len(blk["std"]["dist"]) == 5
    assert blk["rms_px"] == r.rms_px and blk["mean_px"] == r.mean_px
    assert [v["view"] for v in blk["per_view"]] == list("abcde")
    assert blk["per_view"][3] == {**blk["per_view"][3], "excluded": True, "reason": "excluded by hand"}
    assert camera_block(r, view_names=list("vwxyz"))["per_view"][0]["view"] == "v"
    d = single_results(r, Board.parse("checkerboard:9x6:40"), tmp_path, None, {"x": 1},
                       camera_key="tof")
    validate(d)
    assert d["kind"] == "single" and list(d["cameras"]) == ["tof"]
    v0 = d["views"][0]
    assert np.allclose(v0["R_tof_board"], R_from_rvec(r.rvecs[0])) and len(v0["t_tof_board_mm"]) == 3
    assert d["views"][3]["used"] is False and d["views"][3]["reason"] == "excluded by hand"
    assert d["solve"]["excluded_views"] == {"d": "excluded by hand"}
    assert d["provenance"]["options"] == {"x": 1}


def test_cli_calibrate_single(tmp_path, run_cli):
    from tofcal.formats.results import read_results

    root, det, _ = _fake_set(tmp_path)
    out = tmp_path / "calib.json"
    code, stdout, stderr = run_cli("calibrate", "single", root, "-o", out, "--detections", det,
                                   "--exclude", "0002")
    assert code == 0, stderr
    assert "fx (px)" in stdout and "+-" in stdout and "RMS error" in stdout and "mean error" in stdout
    assert "EXCLUDED: excluded by hand" in stdout
    assert f"Wrote {out}" in stderr
    d = read_results(out)
    cam = d["cameras"]["rgb"]
    assert abs(cam["K"][0][0] - TRUE.fx) < 4 * cam["std"]["fx"]
    assert [v["view"] for v in cam["per_view"]] == [f"{k:04d}" for k in range(6)]
    assert "R_rgb_board" in d["views"][0] and d["views"][2]["used"] is False
    assert len(d["residuals"]["rgb"]) == 6 and len(d["residuals"]["rgb"][0]["ids"]) == 54
    assert len(d["provenance"]["inputs"]) == 6
    # never replaced without --force
    before = out.read_text()
    code, _, stderr = run_cli("calibrate", "single", root, "-o", out, "--detections", det)
    assert code == 1 and "already exists (use --force" in stderr and out.read_text() == before
    code, _, stderr = run_cli("calibrate", "single", root, "-o", out, "--detections", det, "--force",
                              "--fix-k3", "--lens-model", "opencv5")
    assert code == 0 and read_results(out)["cameras"]["rgb"]["std"]["dist"][4] == 0.0
    code, stdout, _ = run_cli("calibrate", "single", root, "-o", out, "--detections", det,
                              "--force", "--json", "--robust", "huber")
    assert code == 0 and json.loads(stdout) == read_results(out)["cameras"]["rgb"]
    assert read_results(out)["solve"]["options"]["robust"] == "huber"


def test_cli_too_few_views_and_bad_options(tmp_path, run_cli):
    root, det, _ = _fake_set(tmp_path, n_views=8, found={3, 7})
    out = tmp_path / "calib.json"
    code, stdout, stderr = run_cli("calibrate", "single", root, "-o", out, "--detections", det)
    assert code == 1
    assert stderr.strip().splitlines()[-1] == (  # the folder is named first
        f"tofcal: error: {root / 'rgb'}: only 2 views with the board detected (0003, 0007); need at least 3")
    assert not out.exists() and stdout == ""
    code, _, stderr = run_cli("calibrate", "single", root, "-o", out, "--detections", det,
                              "--exclude", "0099")
    assert code == 2 and "--exclude: no view 0099" in stderr
    code, _, stderr = run_cli("calibrate", "single", root, "-o", out, "--camera", "depth")
    assert code == 2 and "--camera must be rgb or tof" in stderr
    code, _, stderr = run_cli("calibrate", "single", root, "-o", out, "--camera", "tof")
    assert code == 1 and "no ir/ folder" in stderr


def test_cli_tof_camera_uses_ir(tmp_path, run_cli):
    from tofcal.formats.results import read_results

    root, det, _ = _fake_set(tmp_path, camera_dir="ir", camera="ir")
    out = tmp_path / "tof.json"
    code, _, stderr = run_cli("calibrate", "single", root, "--camera", "tof", "-o", out,
                              "--detections", det)
    assert code == 0, stderr
    d = read_results(out)
    assert list(d["cameras"]) == ["tof"] and "R_tof_board" in d["views"][0]


# --- real data ---------------------------------------------------------------------------------

BOUGUET = {  # Calib_Results.m of Bouguet's calib_example (k3 fixed at 0); his +- are ~3 sigma
    "value": [657.462902987407233, 657.946729179114413, 303.136648967949213, 242.569349480213276,
              -0.254025425598056, 0.121433037265364, -0.000208645992505, 0.000019419182850],
    "uncertainty": [0.3182, 0.3405, 0.6468, 0.5922, 0.00248, 0.00986, 0.000134, 0.000132],
}


@pytest.mark.realdata
def test_bouguet_example_matches_opencv_on_the_same_corners(capsys):
    import cv2

    from conftest import real_set

    root = real_set("bouguet-calib-example") / "rgb"
    board = Board.parse("checkerboard:13x12:30")
    obj, img, names = [], [], []
    for k in range(1, 21):
        im = cv2.imread(str(root / f"Image{k}.tif"), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCornersSB(im, board.pattern_size, flags=cv2.CALIB_CB_EXHAUSTIVE)
        assert ok, f"Image{k}"
        obj.append(board.object_points())
        img.append(c.reshape(-1, 2).astype(float))
        names.append(f"Image{k}")
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    rms, K, d, _, _ = cv2.calibrateCamera([o.astype(np.float32) for o in obj],
                                          [p.astype(np.float32) for p in img], (640, 480), None,
                                          None, flags=cv2.CALIB_FIX_K3, criteria=crit)
    cv = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d.ravel()[:4]])
    # the same model and the same corners as OpenCV (no rejection): the same answer
    same = calibrate_single(obj, img, (640, 480), view_names=names, fix_k3=True,
                            reject_outliers=False)
    s = _stds(same.std, 4)
    d_cv = np.abs(_params(same.camera, 4) - cv) / s
    assert np.all(d_cv < 0.01), d_cv
    assert same.rms_px == pytest.approx(rms, abs=1e-6)
    assert same.warnings == []
    # our standard errors against Bouguet's (his are about 3 sigma, from his own corners)
    ratio = np.array(BOUGUET["uncertainty"]) / 3.0 / s
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # with the default outlier rejection: reported, and close to the plain solve
    r = calibrate_single(obj, img, (640, 480), view_names=names, fix_k3=True)
    assert r.rejected_points and sum(r.rejected_points.values()) < 0.03 * 20 * 156
    assert any("rejected" in w for w in r.warnings)
    assert np.all(np.abs(_params(r.camera, 4) - cv)[:4] < 5 * s[:4])
    z_bouguet = (np.array(BOUGUET["value"]) - _params(same.camera, 4)) / s
    # SB corners and Bouguet's corner refinement disagree systematically (SOURCE.md):
    # fx within 0.3 %, the principal point within 3 px
    assert abs(z_bouguet[0] * s[0]) < 0.003 * cv[0] and np.all(np.abs(z_bouguet[2:4] * s[2:4]) < 3.0)
    with capsys.disabled():
        print("\nbouguet-calib-example, (Bouguet - ours) / our std for fx fy cx cy k1 k2 p1 p2:",
              np.array2string(z_bouguet, precision=1), f"; rms {same.rms_px:.4f} px (OpenCV {rms:.4f});",
              f"max |ours - OpenCV| / std {d_cv.max():.2g}")
