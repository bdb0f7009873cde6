"""compare_rig_to_truth: an N-camera truth against itself and against injected errors."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from tofcal.errors import InputError
from tofcal.geometry import R_from_rvec
from tofcal.report.truth_rig import compare_rig_to_truth, covered_points_px
from tofcal.synth import SynthConfig, sample_rig_poses
from tofcal.synth_rigs import RigSynthConfig, plan_views, rig_truth_dict


@pytest.fixture(scope="module")
def truth():
    """A robot truth (poses only, nothing rendered)."""
    cfg = RigSynthConfig("robot", synth=SynthConfig(n_views=8, seed=3))
    cameras, ref = cfg.cameras()
    poses = sample_rig_poses(cfg.synth, cameras, plan_views("robot", cameras, ref, 8))
    return rig_truth_dict(cfg, cameras, ref, poses)


def _as_calib(truth: dict) -> dict:
    calib = copy.deepcopy(truth)
    calib["kind"] = "rig"
    for v in calib["views"]:
        v.pop("points_px")
    return calib


def test_truth_against_itself_is_exact(truth):
    res = compare_rig_to_truth(_as_calib(truth), truth)
    assert res["reference"] == "left" and res["missing"] == []
    assert list(res["cameras"]) == ["left", "right", "tof"]
    for name, e in res["cameras"].items():
        for k in ("fx_pct", "fy_pct", "cx_px", "cy_px", "pp_px", "proj_max_px", "proj_mean_px"):
            assert abs(e[k]) < 1e-9, (name, k, e[k])
    for name in ("right", "tof"):
        assert res["cameras"][name]["t_err_mm"] < 1e-12 and res["cameras"][name]["r_err_deg"] < 1e-9
    assert "t_err_mm" not in res["cameras"]["left"]
    assert res["cameras"]["tof"]["depth_err_mm"] < 1e-9 and res["cameras"]["tof"]["depth_kind_ok"]


def test_injected_errors_come_back(truth):
    calib = _as_calib(truth)
    cams = calib["cameras"]
    cams["right"]["K"][0][0] *= 1.005  # fx +0.5 %
    cams["left"]["K"][0][2] += 1.2  # cx +1.2 px: every pixel moves by 1.2 px
    cams["left"]["K"][1][2] -= 0.5
    ext = cams["tof"]["extrinsics"]
    ext["t_mm"] = (np.array(ext["t_mm"]) + [0.8, -0.6, 0.0]).tolist()  # 1 mm
    dR = R_from_rvec(np.radians([0.0, 0.2, 0.0]))
    cams["right"]["extrinsics"]["R"] = (dR @ np.array(cams["right"]["extrinsics"]["R"])).tolist()
    cams["tof"]["depth_model"]["offset_mm"] += 2.0
    cams["tof"]["depth_model"]["scale"] = 1.004  # unchanged
    res = compare_rig_to_truth(calib, truth)["cameras"]
    assert res["right"]["fx_pct"] == pytest.approx(0.5, abs=1e-9)
    assert res["right"]["fy_pct"] == 0 and res["right"]["pp_px"] == 0
    assert res["left"]["cx_px"] == pytest.approx(1.2) and res["left"]["pp_px"] == pytest.approx(1.3)
    assert res["left"]["proj_max_px"] == pytest.approx(1.3, abs=1e-6)
    assert res["left"]["proj_mean_px"] == pytest.approx(1.3, abs=1e-6)
    assert res["tof"]["t_err_mm"] == pytest.approx(1.0) and res["tof"]["r_err_deg"] < 1e-9
    assert res["right"]["r_err_deg"] == pytest.approx(0.2, abs=1e-9) and res["right"]["t_err_mm"] < 1e-12
    assert res["tof"]["depth_err_mm"] == pytest.approx(2.0)
    # a 0.5 % focal error moves the covered region's edge by up to ~0.005 * its radius
    w = truth["cameras"]["right"]["image_size"][0]
    assert 0.2 < res["right"]["proj_max_px"] < 0.005 * w and res["right"]["proj_mean_px"] < res["right"]["proj_max_px"]


def test_calibration_with_another_reference(truth):
    """The same rig solved with ``right`` as reference compares exactly."""
    calib = _as_calib(truth)
    R_l_r = np.array(truth["cameras"]["right"]["extrinsics"]["R"])
    t_l_r = np.array(truth["cameras"]["right"]["extrinsics"]["t_mm"])
    for name, cam in calib["cameras"].items():
        R, t = np.array(cam["extrinsics"]["R"]), np.array(cam["extrinsics"]["t_mm"])
        cam["extrinsics"] = {"to": "right", "R": (R_l_r.T @ R).tolist(), "t_mm": (R_l_r.T @ (t - t_l_r)).tolist()}
    calib["rig"]["reference"] = "right"
    res = compare_rig_to_truth(calib, truth)["cameras"]
    assert res["right"]["t_err_mm"] < 1e-9 and res["tof"]["t_err_mm"] < 1e-9
    assert res["right"]["r_err_deg"] < 1e-6 and res["tof"]["r_err_deg"] < 1e-6


def test_missing_camera_and_bad_input(truth):
    calib = _as_calib(truth)
    del calib["cameras"]["tof"]
    calib["rig"]["cameras"].remove("tof")
    res = compare_rig_to_truth(calib, truth)
    assert res["missing"] == ["tof"] and list(res["cameras"]) == ["left", "right"]
    v1 = {k: v for k, v in _as_calib(truth).items() if k != "rig"}
    with pytest.raises(InputError, match="schema v2"):
        compare_rig_to_truth(v1, truth)


def test_covered_points_are_the_visible_views(truth):
    n = sum("right" in v["visible"] for v in truth["views"])
    assert covered_points_px(truth, "right").shape == (n * 54, 2)
    assert covered_points_px({"views": []}, "right") is None


def test_phone_fisheye_camera_compares():
    """The fisheye ultra-wide goes through the same comparison (geometry's fisheye branch)."""
    cfg = RigSynthConfig("phone", scale=0.2, synth=SynthConfig(n_views=6, seed=5, border_margin_px=2.0))
    cameras, ref = cfg.cameras()
    truth = rig_truth_dict(cfg, cameras, ref, sample_rig_poses(cfg.synth, cameras,
                                                               plan_views("phone", cameras, ref, 6)))
    calib = _as_calib(truth)
    res = compare_rig_to_truth(calib, truth)["cameras"]
    assert res["wide"]["proj_max_px"] < 1e-6 and res["wide"]["t_err_mm"] < 1e-12
    calib["cameras"]["wide"]["K"][0][2] += 0.7
    calib["cameras"]["wide"]["dist"][0] += 0.01
    res = compare_rig_to_truth(calib, truth)["cameras"]
    assert res["wide"]["cx_px"] == pytest.approx(0.7) and res["wide"]["proj_max_px"] > 0.7
    assert res["main"]["proj_max_px"] < 1e-6
