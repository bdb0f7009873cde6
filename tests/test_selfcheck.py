"""The joint solve's self-checks (tofcal.check.selfcheck), the capture-check IR contrast that
agrees with detection, and the real Kinect v2 set: its unsynchronized views named and left
out, --no-depth converging, ours against the sensor's own calibration on held-out views."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tofcal.check.selfcheck import (depth_kind_fits, depth_trend, disagreeing_views, intrinsics_moves,
                                    noise_ratios)
from tofcal.depth_model import get_model



# --- the pure checks -----------------------------------------------------------------------------
def test_disagreeing_views_names_only_views_the_cameras_disagree_on():
    rng = np.random.default_rng(0)
    views = [f"{i:04d}" for i in range(30)]
    joint = {"rgb": {v: 0.15 * (1 + 0.2 * rng.random()) for v in views},
             "tof": {v: 0.10 * (1 + 0.2 * rng.random()) for v in views}}
    single = {"rgb": {v: 0.09 for v in views}, "tof": {v: 0.03 for v in views}}
    joint["tof"]["0003"], joint["rgb"]["0003"] = 3.8, 0.25   # unsynchronized: joint bad, alone fine
    joint["tof"]["0010"] = 0.6                                 # 5-8x the median: named, kept
    joint["tof"]["0020"], single["tof"]["0020"] = 2.0, 1.5     # bad alone too: a bad detection, not this check
    f = {x.values["view"]: x for x in disagreeing_views(joint, single)}
    assert set(f) == {"0003", "0010"}
    assert f["0003"].values["exclude"] and f["0003"].camera == "tof" and "3.80 px" in f["0003"].message
    assert not f["0010"].values["exclude"] and "kept" in f["0010"].message


def test_intrinsics_moves_in_standard_errors():
    joint = {"tof": {"fx": 355.0, "fy": 365.0, "cx": 256.0, "cy": 212.0}}
    single = {"tof": {"fx": 365.0, "fy": 364.8, "cx": 256.5, "cy": 212.0}}
    se = {"tof": {"fx": 0.74, "fy": 0.78, "cx": 0.5, "cy": 0.3}}
    f = intrinsics_moves(joint, {"tof": {"fx": 0.5}}, single, se, n_sigma=5)
    assert [x.values["parameter"] for x in f] == ["fx"]
    assert f[0].values["n_sigma"] == pytest.approx(10 / 0.74) and "-2.74 %" in f[0].message


def test_noise_ratio_names_the_causes():
    f = noise_ratios({"rgb": 0.10, "tof": 0.48}, {"rgb": 0.07, "tof": 0.021}, worst_views={"tof": ["0003"]})
    assert [x.camera for x in f] == ["tof"]
    assert "unsynchronized views (worst: 0003)" in f[0].message and "--depth-kind" in f[0].message


def test_depth_trend_finds_an_injected_gradient_and_not_noise():
    rng = np.random.default_rng(1)
    n = 20000
    pix = np.column_stack([rng.uniform(0, 320, n), rng.uniform(0, 240, n)])
    dist = rng.uniform(600, 1500, n)
    noise = rng.normal(0, 3.0, n)
    assert depth_trend(pix, dist, noise, (320, 240)) == []
    # +4 mm per half image width along y: across 240 rows that is 6 mm (> max(1, 0.5 * 3) mm)
    y = (pix[:, 1] - 119.5) / 160.0
    f = depth_trend(pix, dist, noise + 4.0 * y, (320, 240))
    assert [x.check for x in f] == ["depth_vs_pixel"] and f[0].values["coef_y_mm"] == pytest.approx(4.0, abs=0.3)
    # 10 mm per m over 0.9 m
    f = depth_trend(pix, dist, noise + 0.01 * (dist - 1000.0), (320, 240))
    assert [x.check for x in f] == ["depth_vs_distance"]
    assert f[0].values["slope_mm_per_m"] == pytest.approx(10.0, abs=1.0)


def test_depth_kind_fits_names_the_worse_kind():
    rng = np.random.default_rng(2)
    n = 5000
    # rays up to ~35 deg off axis, z-depth planes 0.6-1.5 m, a sensor reporting z (+ 1 %, -20 mm)
    xy = rng.uniform(-0.7, 0.7, (n, 2))
    norm = np.sqrt(1 + (xy ** 2).sum(axis=1))
    z = rng.uniform(600, 1500, n)
    measured = (z + 20.0) / 1.01 + rng.normal(0, 2.0, n)
    m = get_model("scale_offset")
    med, f = depth_kind_fits(measured, z, norm, m, chosen="z")
    assert f == [] and med["z"] == pytest.approx(0.6745 * 2.0 * 1.01, rel=0.1) and med["radial"] > 3 * med["z"]
    med, f = depth_kind_fits(measured, z, norm, m, chosen="radial")
    assert len(f) == 1 and "--depth-kind z" in f[0].message


# --- capture-check: the IR contrast agrees with detection ------------------------------------------
def test_inverted_board_contrast_is_a_magnitude_and_found_boards_are_not_too_dark():
    from tofcal.check import CheckThresholds, ViewCheck, square_levels
    from tofcal.check.view import _ir_figures
    from tofcal.detect import Detection
    from test_check import BOARD as B, det_from_pose, pose, render

    R, t = pose(10, 10, 0, (0, 0, 700))
    det = det_from_pose(R, t, camera="ir")
    inv = np.round(render(R, t, black=0.9, white=0.1) * 255).astype(np.uint8)  # printed the other way round
    lv = square_levels(inv, det, B)
    assert lv["inverted"] and lv["contrast"] == pytest.approx(0.8, abs=0.02) and lv["cnr"] > 0
    # a board 3 % above its black squares next to a saturated strip: after the stretch the
    # board is flat (contrast 0 < 0.25)
    rng = np.random.default_rng(1)
    ir = render(R, t, black=0.5, white=0.53, bg=0.3) * 600 + rng.normal(0, 3, inv.shape)
    ir[:, :40] = 60000
    ir = ir.clip(0).astype(np.uint16)
    from tofcal.check import board_region_mask

    region = board_region_mask(det, B, det.image_size)
    none = Detection("0000", "ir", False, det.image_size, np.zeros(0, int), np.zeros((0, 2)))
    row = ViewCheck("0000", detections={"ir": none})
    _ir_figures(row, "ir", ir, region, B, CheckThresholds(), True)   # region from the colour camera
    assert row.has("ir_dark")
    row = ViewCheck("0000", detections={"ir": det})
    f = _ir_figures(row, "ir", ir, region, B, CheckThresholds(), True)  # the detector found it anyway
    assert not row.has("ir_dark") and f["contrast_enhanced"] < 0.25


# --- the real Kinect v2 set ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def kinect2(tmp_path_factory, kinect2_detected):
    root, det = kinect2_detected
    return root, det, tmp_path_factory.mktemp("k2")


def _reference_calib(root: Path, out: Path) -> Path:
    """The calibration iai_kinect2 shipped with the set, as a tofcal file (SOURCE.md: colour
    and IR intrinsics, X_colour = R X_ir + T in metres, corrected depth = measured + depthShift)."""
    import cv2

    from tofcal.formats import camera_entry, extrinsics_entry, make_results
    from tofcal.formats.results import write_results

    def node(name, key):
        fs = cv2.FileStorage(str(root / "reference" / f"{name}.yaml"), cv2.FILE_STORAGE_READ)
        n = fs.getNode(key)
        v = n.real() if n.isReal() else n.mat()
        fs.release()
        return v

    cams = {"rgb": camera_entry(node("calib_color", "cameraMatrix"), node("calib_color", "distortionCoefficients"),
                                (1920, 1080)),
            "tof": camera_entry(node("calib_ir", "cameraMatrix"), node("calib_ir", "distortionCoefficients"),
                                (512, 424))}
    ext = extrinsics_entry(node("calib_pose", "rotation"), node("calib_pose", "translation").ravel() * 1000.0)
    d = make_results(cams, source_format="opencv", source=root / "reference", extrinsics=ext)
    d["depth_model"] = {"kind": "offset", "offset_mm": float(node("calib_depth", "depthShift"))}
    d["depth_kind"] = "z"
    write_results(out, d)
    return out


@pytest.mark.realdata
def test_kinect2_no_depth_converges_names_the_unsynchronized_views_and_beats_the_reference(kinect2, run_cli):
    root, det, tmp = kinect2
    calib = tmp / "nodepth.json"
    code, _, err = run_cli("calibrate", "stereo", root, "--detections", det, "-o", calib, "--no-depth",
                           "--holdout", "8", "--strict")
    # it converges (it used to fail: "no convergence after 100 iterations"), and the
    # self-checks fire: --strict exits 3 with the file written
    assert code == 3 and "self-check" in err and calib.is_file(), err
    d = json.loads(calib.read_text())
    left_out = d["solve"]["excluded_by_self_check"]
    # SOURCE.md: 0003 (and 0078) sit pixels off in a stereo solve, ordinary alone
    assert {"0003", "0078"} <= set(left_out) and len(left_out) <= 4
    msgs = {f["view"]: f for f in d["checks"]["findings"] if f["check"] == "cameras_disagree"}
    assert msgs["0003"]["joint_rms_px"] > 2.0 and msgs["0003"]["single_rms_px"] < 0.2
    assert msgs["0078"]["joint_rms_px"] > 1.0 and msgs["0078"]["single_rms_px"] < 0.2
    assert all(r["reason"].startswith("self-check") for r in d["cameras"]["tof"]["per_view"]
               if r["view"] in ("0003", "0078"))
    # held out: ours against the calibration that came with the sensor, on the same 8 views
    held = d["validation"]["views"]
    ref = _reference_calib(root, tmp / "reference.json")
    code, out, err = run_cli("validate", ref, root, "--detections", det, "--json", *sum((["--view", v] for v in held), []))
    assert code == 0, err
    theirs = {(s["src"], s["dst"]): s["median_view_rms_px"] for s in json.loads(out)["transfer"]}
    ours = {(s["src"], s["dst"]): s["median_view_rms_px"] for s in d["validation"]["transfer"]}
    # measured: ours 0.06 / 0.17 px, the reference 0.5 / 1.5 px (median view, rgb->tof / tof->rgb)
    assert ours[("rgb", "tof")] < 0.5 * theirs[("rgb", "tof")]
    assert ours[("tof", "rgb")] < 0.5 * theirs[("tof", "rgb")]
