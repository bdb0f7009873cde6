"""The pixel-position depth model on the real Kinect v2 set (issue 16; SOURCE.md of
kinect2-alberttjc): with ``--holdout 8``, against the default scale_offset. Measured
(docs/stereo.md, "Depth models"): held-out median-view transfer rgb->tof 0.077 -> 0.060 px,
tof->rgb 0.229 -> 0.175 px, held-out depth median |error| 1.85 -> 1.88 mm; the ToF principal
point's move against the ToF-only calibration +18.7 px (57 standard errors) -> -0.8 px (2.5),
the focal length's -3.25 % -> -2.41 %; with the wiggle too (scale_pixel_offset_wiggle, what
``--depth-model auto`` keeps on this set) -1.51 % and the ToF noise 0.088 -> 0.042 px. The
assertions keep a margin below what was measured."""

from __future__ import annotations

import json

import pytest


@pytest.fixture(scope="module")
def kinect2_runs(tmp_path_factory, kinect2_detected):
    from tofcal.cli import main

    root, det = kinect2_detected
    tmp = tmp_path_factory.mktemp("k2depth")
    out = {}
    for model in ("scale_offset", "scale_pixel_offset", "scale_pixel_offset_wiggle"):
        calib = tmp / f"{model}.json"
        assert main(["-q", "calibrate", "stereo", str(root), "--detections", str(det), "-o", str(calib),
                     "--holdout", "8", "--depth-model", model]) == 0
        out[model] = json.loads(calib.read_text())
    return out


def _heldout(d):
    v = d["validation"]
    tr = {(s["src"], s["dst"]): s["median_view_rms_px"] for s in v["transfer"]}
    dep = next(s["median_abs_mm"] for s in v["depth"] if not s["own_pose"])
    return tr, dep


def _tof_move(d, k):
    """(joint - ToF-only) of intrinsic ``k`` and that in the ToF-only standard errors."""
    K = d["cameras"]["tof"]["K"]
    j = {"fx": K[0][0], "fy": K[1][1], "cx": K[0][2], "cy": K[1][2]}[k]
    s = d["checks"]["single"]["tof"]
    return j - s[k], (j - s[k]) / s["std"][k]


@pytest.mark.realdata
def test_kinect2_pixel_depth_model_transfers_better_and_keeps_the_tof_principal_point(kinect2_runs):
    so, px = kinect2_runs["scale_offset"], kinect2_runs["scale_pixel_offset"]
    assert px["depth_model"]["kind"] == "scale_pixel_offset" and "pixel_y_mm_per_m" in px["depth_model"]["std"]
    tr_so, dep_so = _heldout(so)
    tr_px, dep_px = _heldout(px)
    assert px["validation"]["views"] == so["validation"]["views"]
    # held-out transfer, median view: measured 0.78x (rgb->tof) and 0.76x (tof->rgb)
    assert tr_px[("rgb", "tof")] < 0.9 * tr_so[("rgb", "tof")], (tr_px, tr_so)
    assert tr_px[("tof", "rgb")] < 0.9 * tr_so[("tof", "rgb")], (tr_px, tr_so)
    # held-out depth: measured 1.02x (no gain: the joint scale_offset solve had bent the ToF
    # intrinsics to absorb the pixel-position error, which the depth residuals do not see)
    assert dep_px < 1.1 * dep_so, (dep_px, dep_so)
    # the principal point no longer moves to absorb the error: measured +18.7 px (57 SE) with
    # scale_offset, -0.8 px (2.5 SE) with the pixel term
    _, n_so = _tof_move(so, "cy")
    _, n_px = _tof_move(px, "cy")
    assert n_so > 30 and abs(n_px) < 5, (n_so, n_px)
    # the focal length moves less: measured -3.25 % -> -2.41 % (still ~11 SE: not all of the
    # joint solve's focal move is the depth model)
    f_so, _ = _tof_move(so, "fx")
    f_px, _ = _tof_move(px, "fx")
    assert abs(f_px) < 0.85 * abs(f_so), (f_px, f_so)


@pytest.mark.realdata
def test_kinect2_pixel_and_wiggle_model_halves_the_focal_move_and_the_tof_noise(kinect2_runs):
    so, pw = kinect2_runs["scale_offset"], kinect2_runs["scale_pixel_offset_wiggle"]
    f_so, _ = _tof_move(so, "fx")
    f_pw, _ = _tof_move(pw, "fx")
    assert abs(f_pw) < 0.6 * abs(f_so), (f_pw, f_so)  # measured 0.46x
    # the joint model fits the IR corners better: measured 0.042 vs 0.088 px (alone 0.021)
    assert pw["cameras"]["tof"]["sigma_px"] < 0.7 * so["cameras"]["tof"]["sigma_px"]
    tr_so, _ = _heldout(so)
    tr_pw, _ = _heldout(pw)
    for k in (("rgb", "tof"), ("tof", "rgb")):  # measured 0.83x, 0.81x
        assert tr_pw[k] < 0.9 * tr_so[k], (k, tr_pw, tr_so)
