"""Results schema v2 for a rig of N named cameras: validation, rig_view, exports, report, gates."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from tofcal.errors import InputError
from tofcal.formats.results import new_results, validate
from tofcal.geometry import R_from_rvec, rvec_from_R


def _camera(kind: str, size, fx, cx, cy, dist, *, lens_model="opencv5", rms=0.2, std=True):
    cam = {"kind": kind, "image_size": list(size), "lens_model": lens_model,
           "K": [[fx, 0.0, cx], [0.0, fx * 1.002, cy], [0.0, 0.0, 1.0]], "dist": list(dist),
           "rms_px": rms, "mean_px": rms * 0.85, "sigma_px": rms,
           "per_view": [{"view": "0000", "rms_px": rms, "mean_px": rms * 0.85, "n_points": 54},
                        {"view": "0001", "rms_px": rms * 1.1, "mean_px": rms * 0.9, "n_points": 54}]}
    if std:
        cam["std"] = {"fx": 0.3, "fy": 0.31, "cx": 0.2, "cy": 0.21, "dist": [1e-3] * len(dist)}
    return cam


def _extrinsics(rvec, t_mm, *, to="left"):
    R = R_from_rvec(rvec)
    return {"to": to, "R": R.tolist(), "t_mm": list(t_mm), "rvec": rvec_from_R(R).tolist(),
            "std_rvec_deg": [0.01, 0.02, 0.015], "std_t_mm": [0.1, 0.12, 0.3], "std_rotation_deg": 0.02}


def rig_results(*, fisheye: bool = False, residuals: bool = False) -> dict:
    """A kind "rig" v2 file as SCHEMA-V2.md describes it: left (reference, colour), right
    (colour, fisheye when asked) and tof (ToF with a depth model); with ``residuals`` a
    seeded per-point section for every camera."""
    d = new_results("rig")
    d["board"] = {"spec": "checkerboard:9x6:40", "kind": "checkerboard", "cols": 9, "rows": 6,
                  "pitch_mm": 40.0}
    d["rig"] = {"reference": "left", "cameras": ["left", "right", "tof"]}
    right_dist = [0.02, -0.01, 0.003, -0.001] if fisheye else [-0.12, 0.04, 0.0005, -0.0002, 0.01]
    d["cameras"] = {
        "left": {**_camera("color", (1280, 960), 1000.5, 640.25, 480.125, [-0.1, 0.05, 0.001, -0.0005, 0.01]),
                 "extrinsics": {**_extrinsics([0, 0, 0], [0, 0, 0]), "std_rvec_deg": [0, 0, 0],
                                "std_t_mm": [0, 0, 0], "std_rotation_deg": 0.0}},
        "right": {**_camera("color", (1280, 960), 990.0, 630.5, 470.5, right_dist,
                            lens_model="fisheye" if fisheye else "opencv5", rms=0.25),
                  "extrinsics": _extrinsics([0.01, -0.03, 0.004], [120.0, 1.5, 2.0])},
        "tof": {**_camera("tof", (320, 240), 210.0, 161.5, 119.5, [0.05, -0.02, 0.0002, 0.0001, 0.0], rms=0.1),
                "extrinsics": _extrinsics([-0.02, 0.01, 0.03], [-40.0, -20.0, 5.0]),
                "depth_model": {"kind": "scale_offset", "scale": 1.002, "offset_mm": -3.5,
                                "std": {"scale": 4e-4, "offset_mm": 0.8},
                                "valid_range_mm": [400.0, 2000.0], "estimated": True},
                "depth_kind": "z"},
    }
    d["views"] = [{"view": f"000{i}", "R_left_board": np.eye(3).tolist(),
                   "t_left_board_mm": [-160.0 + 10 * i, -100.0, 900.0 + 50 * i],
                   "cameras": ["left", "right", "tof"],
                   "sigma": {"left_px": 0.2, "right_px": 0.25, "tof_px": 0.1, "tof.depth_mm": 1.5}}
                  for i in range(2)]
    d["depth_residuals"] = {"tof": [{"view": "0000", "distance_mm": [900.0, 950.0, 1000.0],
                                     "residual_mm": [0.5, -0.4, 1.1]},
                                    {"view": "0001", "distance_mm": [960.0, 990.0],
                                     "residual_mm": [-0.9, 0.3]}]}
    d["rig_stats"] = {"rms_px": 0.2, "mean_px": 0.17, "depth_residual_mm": {"tof": 0.8}}
    if residuals:
        rng = np.random.default_rng(3)
        d["residuals"] = {}
        for name, cam in d["cameras"].items():
            w, h = cam["image_size"]
            d["residuals"][name] = [
                {"view": pv["view"], "points_px": (rng.uniform(0.1, 0.9, (54, 2)) * [w, h]).tolist(),
                 "residuals_px": rng.normal(0, cam["rms_px"] / np.sqrt(2), (54, 2)).tolist()}
                for pv in cam["per_view"]]
    return d


def stereo_v1() -> dict:
    """A v1 stereo file (cameras rgb and tof, extrinsics.tof_to_rgb, top-level depth model)."""
    d = new_results("stereo")
    d["schema_version"] = 1
    d["cameras"] = {
        "rgb": _camera("color", (640, 480), 600.5, 320.25, 240.125, [-0.1, 0.05, 0.001, -0.0005, 0.01]),
        "tof": _camera("tof", (320, 240), 210.0, 161.5, 119.5, [0.05, -0.02, 0.0002, 0.0001, 0.0], rms=0.1),
    }
    for cam in d["cameras"].values():
        del cam["kind"]
    R = R_from_rvec([0.01, -0.02, 0.005])
    d["extrinsics"] = {"tof_to_rgb": {"R": R.tolist(), "t_mm": [-25.0, 1.5, 0.3],
                                      "rvec": rvec_from_R(R).tolist(),
                                      "std": {"rvec": [1e-4, 2e-4, 3e-4], "t_mm": [0.1, 0.1, 0.2]}}}
    d["depth_model"] = {"kind": "scale_offset", "scale": 1.001, "offset_mm": 2.0,
                        "std": {"scale": 5e-4, "offset_mm": 1.0}, "valid_range_mm": [300.0, 1500.0],
                        "estimated": True}
    d["depth_kind"] = "z"
    d["stereo"] = {"rms_px": 0.19, "mean_px": 0.15, "depth_residual_mm": 1.1}
    d["views"] = [{"view": "0000", "R_rgb_board": np.eye(3).tolist(), "t_rgb_board_mm": [0.0, 0.0, 800.0]}]
    d["depth_residuals"] = [{"view": "0000", "distance_mm": [800.0, 820.0], "residual_mm": [0.4, -0.6]}]
    return d


# --------------------------------------------------------------------------------------
# validate

def test_validate_accepts_rig_v2_and_v1_stereo():
    assert validate(rig_results())["kind"] == "rig"
    assert validate(stereo_v1())["schema_version"] == 1
    v2 = stereo_v1()
    v2["schema_version"] = 2
    v2["rig"] = {"reference": "rgb", "cameras": ["rgb", "tof"]}
    v2["cameras"]["rgb"]["kind"] = "color"
    v2["cameras"]["tof"]["kind"] = "tof"
    v2["cameras"]["tof"]["extrinsics"] = {"to": "rgb", **{k: v2["extrinsics"]["tof_to_rgb"][k]
                                                          for k in ("R", "t_mm", "rvec")}}
    assert validate(v2)["schema_version"] == 2
    assert new_results("single")["schema_version"] == 2


def _set(d, path, value):
    *head, last = path
    for k in head:
        d = d[k]
    if value is _DELETE:
        del d[last]
    else:
        d[last] = value


_DELETE = object()


@pytest.mark.parametrize("path, value, message", [
    (("schema_version",), 3, "results schema version 3; this tofcal reads versions 1 and 2"),
    (("schema_version",), 1, "field 'kind' is 'rig', which needs schema_version 2"),
    (("rig",), _DELETE, "missing field 'rig'"),
    (("rig",), "left", "field 'rig' must be an object"),
    (("rig", "reference"), _DELETE, "missing field 'rig.reference'"),
    (("rig", "reference"), "middle", "field 'rig.reference' must name a camera (left, right, tof), got 'middle'"),
    (("rig", "cameras"), ["left", "tof"], "field 'rig.cameras' must list each camera once"),
    (("rig", "cameras"), ["left", "left", "tof"], "field 'rig.cameras' must list each camera once"),
    (("cameras", "right", "kind"), _DELETE, "missing field 'cameras.right.kind'"),
    (("cameras", "tof", "kind"), "lidar", "field 'cameras.tof.kind' must be one of color, tof, got 'lidar'"),
    (("cameras", "right", "extrinsics"), _DELETE, "missing field 'cameras.right.extrinsics'"),
    (("cameras", "tof", "extrinsics"), [1, 2, 3], "field 'cameras.tof.extrinsics' must be an object"),
    (("cameras", "tof", "extrinsics", "R"), _DELETE, "missing field 'cameras.tof.extrinsics.R'"),
    (("cameras", "tof", "extrinsics", "t_mm"), _DELETE, "missing field 'cameras.tof.extrinsics.t_mm'"),
    (("cameras", "tof", "extrinsics", "R"), [[1, 0, 0], [0, 1, 0]],
     "field 'cameras.tof.extrinsics.R' must be 3x3, got shape (2, 3)"),
    (("cameras", "tof", "extrinsics", "R"), [[1, 0, 0], [0, 1, 0], [0, 0, 2]],
     "field 'cameras.tof.extrinsics.R' is not a rotation matrix"),
    (("cameras", "tof", "extrinsics", "R"), [[1, 0, 0], [0, 1, 0], [0, 0, -1]],
     "field 'cameras.tof.extrinsics.R' is not a rotation matrix"),
    (("cameras", "right", "extrinsics", "t_mm"), [1.0, 2.0],
     "field 'cameras.right.extrinsics.t_mm' must be 3 numbers, got shape (2,)"),
    (("cameras", "right", "extrinsics", "t_mm"), [1.0, float("nan"), 2.0],
     "field 'cameras.right.extrinsics.t_mm' must be finite numbers"),
    (("cameras", "right", "extrinsics", "to"), "tof",
     "field 'cameras.right.extrinsics.to' must name the reference camera 'left', got 'tof'"),
    (("cameras", "left", "extrinsics", "t_mm"), [1.0, 0.0, 0.0],
     "field 'cameras.left.extrinsics' of the reference camera must be the identity"),
])
def test_validate_rig_bad_field_one_line(path, value, message):
    d = rig_results()
    _set(d, path, value)
    with pytest.raises(InputError) as e:
        validate(d, "calib.json")
    text = str(e.value)
    assert text.startswith("calib.json: ") and message in text and "\n" not in text, text


def test_validate_reference_needs_no_extrinsics():
    d = rig_results()
    del d["cameras"]["left"]["extrinsics"]
    validate(d)
    del d["rig"]["cameras"]
    validate(d)


def test_validate_v2_stereo_keeps_v1_checks():
    d = stereo_v1()
    d["schema_version"] = 2
    del d["extrinsics"]["tof_to_rgb"]["t_mm"]
    with pytest.raises(InputError, match=r"missing field 'extrinsics\.tof_to_rgb\.t_mm'"):
        validate(d)
    d = stereo_v1()
    d["schema_version"] = 2
    d["cameras"]["tof"]["kind"] = "depth"
    with pytest.raises(InputError, match=r"'cameras\.tof\.kind' must be one of color, tof"):
        validate(d)
    d = stereo_v1()
    d["schema_version"] = 2
    d["rig"] = {"reference": "left"}
    with pytest.raises(InputError, match=r"'rig\.reference' must name a camera \(rgb, tof\)"):
        validate(d)


# --------------------------------------------------------------------------------------
# rig_view and the depth residuals per ToF camera

def test_rig_view_of_v2_rig_keeps_order_and_fills_nothing_it_has():
    from tofcal.formats.results import depth_residuals_by_camera, is_rig, rig_view, tof_cameras

    d = rig_results()
    d["rig"]["cameras"] = ["left", "tof", "right"]  # the camera order is rig.cameras, not the dict's
    v = rig_view(d)
    assert v["reference"] == "left" and list(v["cameras"]) == ["left", "tof", "right"]
    assert {n: c["kind"] for n, c in v["cameras"].items()} == {"left": "color", "tof": "tof", "right": "color"}
    assert v["cameras"]["right"]["extrinsics"] == d["cameras"]["right"]["extrinsics"]
    assert v["cameras"]["tof"]["depth_model"]["offset_mm"] == -3.5 and v["cameras"]["tof"]["depth_kind"] == "z"
    assert "depth_model" not in v["cameras"]["right"]
    assert is_rig(d) and tof_cameras(d) == ["tof"]
    assert list(depth_residuals_by_camera(d)) == ["tof"] and len(depth_residuals_by_camera(d)["tof"]) == 2
    # the reference without stored extrinsics gets the identity
    del d["cameras"]["left"]["extrinsics"]
    ext = rig_view(d)["cameras"]["left"]["extrinsics"]
    np.testing.assert_array_equal(ext["R"], np.eye(3))
    assert ext["to"] == "left" and ext["t_mm"] == [0.0, 0.0, 0.0]
    assert "extrinsics" not in d["cameras"]["left"]  # the file itself is untouched


def test_rig_view_of_v1_stereo():
    from tofcal.formats.results import depth_residuals_by_camera, is_rig, rig_view

    d = stereo_v1()
    v = rig_view(d)
    assert v["reference"] == "rgb" and list(v["cameras"]) == ["rgb", "tof"]
    rgb, tof = v["cameras"]["rgb"], v["cameras"]["tof"]
    assert (rgb["kind"], tof["kind"]) == ("color", "tof")
    np.testing.assert_array_equal(rgb["extrinsics"]["R"], np.eye(3))
    pair = d["extrinsics"]["tof_to_rgb"]
    assert tof["extrinsics"]["to"] == "rgb"
    np.testing.assert_array_equal(tof["extrinsics"]["R"], pair["R"])
    assert tof["extrinsics"]["t_mm"] == pair["t_mm"]
    np.testing.assert_allclose(tof["extrinsics"]["std_rvec_deg"], np.degrees([1e-4, 2e-4, 3e-4]))
    assert tof["extrinsics"]["std_t_mm"] == [0.1, 0.1, 0.2]
    assert tof["depth_model"] is d["depth_model"] and tof["depth_kind"] == "z"
    assert "depth_model" not in rgb
    assert not is_rig(d)
    assert depth_residuals_by_camera(d) == {"tof": d["depth_residuals"]}
    assert "kind" not in d["cameras"]["tof"]  # the file itself is untouched


def test_rig_view_of_v1_single_and_of_a_pair_without_extrinsics():
    from tofcal.formats.results import depth_residuals_by_camera, rig_view

    d = stereo_v1()
    d["kind"] = "single"
    del d["cameras"]["rgb"], d["extrinsics"], d["depth_model"], d["depth_kind"], d["depth_residuals"]
    v = rig_view(d)
    assert v["reference"] == "tof" and v["cameras"]["tof"]["kind"] == "tof"
    assert v["cameras"]["tof"]["extrinsics"]["to"] == "tof"
    assert depth_residuals_by_camera(d) == {}
    d = stereo_v1()
    d["kind"] = "single"
    del d["extrinsics"]
    v = rig_view(d)
    assert "extrinsics" in v["cameras"]["rgb"] and "extrinsics" not in v["cameras"]["tof"]


def test_rig_view_of_v2_stereo_prefers_the_per_camera_fields():
    from tofcal.formats.results import rig_view

    d = stereo_v1()
    d["schema_version"] = 2
    d["rig"] = {"reference": "rgb", "cameras": ["rgb", "tof"]}
    R = R_from_rvec([0.0, 0.0, 0.01])
    d["cameras"]["tof"]["extrinsics"] = {"to": "rgb", "R": R.tolist(), "t_mm": [-25.0, 1.5, 0.3],
                                         "rvec": [0.0, 0.0, 0.01], "std_rvec_deg": [0.1, 0.1, 0.1],
                                         "std_t_mm": [0.2, 0.2, 0.2], "std_rotation_deg": 0.1}
    d["cameras"]["tof"]["depth_model"] = {"kind": "scale_offset", "scale": 1.0, "offset_mm": 7.0}
    validate(d)
    tof = rig_view(d)["cameras"]["tof"]
    assert tof["extrinsics"]["std_rotation_deg"] == 0.1 and tof["depth_model"]["offset_mm"] == 7.0


# --------------------------------------------------------------------------------------
# exports of N cameras

@pytest.fixture
def fisheye_known(monkeypatch):
    """The lens model ``fisheye`` (k1..k4) known to tofcal.camera: a no-op once the camera
    module lists it; until then it is added for the test (the model's projection is not used)."""
    from tofcal import camera

    if "fisheye" not in camera.LENS_MODELS:
        monkeypatch.setitem(camera.LENS_MODELS, "fisheye", 4)


def _radtan_ok(d: dict) -> dict:
    """k3 = 0 on the opencv5 cameras (Kalibr's radtan has no k3)."""
    for cam in d["cameras"].values():
        if cam["lens_model"] == "opencv5":
            cam["dist"][4] = 0.0
    return d


def _T_ref(d: dict, name: str) -> np.ndarray:
    """4x4 X_ref = T X_cam (mm) from the file's extrinsics."""
    T = np.eye(4)
    if "extrinsics" in d["cameras"][name]:
        ext = d["cameras"][name]["extrinsics"]
        T[:3, :3], T[:3, 3] = ext["R"], ext["t_mm"]
    return T


def _same_rig(back: dict, d: dict, *, tol: float, rtol: float = 0.0) -> None:
    assert back["kind"] == "rig" and back["rig"]["reference"] == d["rig"]["reference"]
    assert list(back["cameras"]) == d["rig"]["cameras"]
    for n, cam in d["cameras"].items():
        b = back["cameras"][n]
        assert (b["kind"], b["lens_model"], b["image_size"]) == (cam["kind"], cam["lens_model"], cam["image_size"])
        np.testing.assert_allclose(b["K"], cam["K"], rtol=rtol, atol=tol)
        np.testing.assert_allclose(b["dist"], cam["dist"], rtol=rtol, atol=tol)
        np.testing.assert_allclose(_T_ref(back, n), _T_ref(d, n), rtol=rtol, atol=tol)


@pytest.mark.parametrize("fisheye", [False, True])
def test_kalibr_camchain_of_every_camera(tmp_path, fisheye, fisheye_known):
    import yaml

    from tofcal.formats import export, load_any

    d = _radtan_ok(rig_results(fisheye=fisheye))
    validate(d)
    (p,) = export(d, "kalibr", tmp_path / "camchain.yaml")
    y = yaml.safe_load(p.read_text())
    assert sorted(y) == ["cam0", "cam1", "cam2"]
    assert [y[f"cam{i}"]["rostopic"] for i in range(3)] == ["/left/image_raw", "/right/image_raw", "/tof/image_raw"]
    assert "T_cn_cnm1" not in y["cam0"]
    assert y["cam1"]["distortion_model"] == ("equidistant" if fisheye else "radtan")
    assert y["cam1"]["distortion_coeffs"] == d["cameras"]["right"]["dist"][:4]
    assert y["cam2"]["intrinsics"] == [210.0, 210.0 * 1.002, 161.5, 119.5] and y["cam2"]["resolution"] == [320, 240]
    assert y["cam0"]["cam_overlaps"] == [1, 2]
    # the chain composes back to every camera's extrinsics (metres in the file)
    T_n_0 = np.eye(4)
    for i, name in enumerate(["left", "right", "tof"]):
        if i:
            T = np.asarray(y[f"cam{i}"]["T_cn_cnm1"], float)
            T[:3, 3] *= 1000.0
            T_n_0 = T @ T_n_0
        np.testing.assert_allclose(np.linalg.inv(T_n_0), _T_ref(d, name), atol=1e-9)
    back = load_any(p)
    assert back["source_format"] == "kalibr"
    _same_rig(back, d, tol=1e-9)


def test_kalibr_stereo_export_unchanged_by_rig_code(tmp_path):
    """A v1 and a v2 stereo file give the same camchain (cam0 = ToF, cam1 = RGB) as before."""
    from tofcal.formats import export

    d = stereo_v1()
    d["cameras"]["rgb"]["dist"][4] = 0.0
    (a,) = export(d, "kalibr", tmp_path / "a.yaml")
    v2 = copy.deepcopy(d)
    v2["schema_version"] = 2
    v2["rig"] = {"reference": "rgb", "cameras": ["rgb", "tof"]}
    (b,) = export(v2, "kalibr", tmp_path / "b.yaml")
    assert a.read_text() == b.read_text()
    assert a.read_text().startswith("cam0:\n  cam_overlaps: [1]\n") and "/tof/image_raw" in a.read_text().split("cam1")[0]


def test_mrcal_model_per_camera_read_by_mrcal(tmp_path):
    import mrcal

    from tofcal.formats import export, load_any
    from tofcal.formats.mrcal_io import read_rig
    from tofcal.geometry import invert

    d = rig_results()
    paths = export(d, "mrcal", tmp_path / "rig.cameramodel")
    assert [p.name for p in paths] == ["rig_left.cameramodel", "rig_right.cameramodel", "rig_tof.cameramodel"]
    X_ref = np.array([[100.0, -50.0, 1200.0], [-300.0, 80.0, 900.0]])
    for p, name in zip(paths, ["left", "right", "tof"]):
        m = mrcal.cameramodel(str(p))
        assert m.intrinsics()[0] == "LENSMODEL_OPENCV5" and tuple(m.imagersize()) == tuple(d["cameras"][name]["image_size"])
        # mrcal's rt_cam_ref maps reference points into the camera, in metres
        T = _T_ref(d, name)
        R_cam_ref, t_cam_ref = invert(T[:3, :3], T[:3, 3])
        got = mrcal.transform_point_rt(m.rt_cam_ref(), X_ref / 1000.0) * 1000.0
        np.testing.assert_allclose(got, X_ref @ R_cam_ref.T + t_cam_ref, atol=1e-6)
        back = load_any(p)
        assert list(back["cameras"]) == [name] and back["cameras"][name]["kind"] == d["cameras"][name]["kind"]
    _same_rig(read_rig(paths), d, tol=1e-8, rtol=1e-9)


def test_mrcal_refuses_a_fisheye_camera_in_one_line(tmp_path, fisheye_known):
    from tofcal.formats import export

    d = rig_results(fisheye=True)
    with pytest.raises(InputError) as e:
        export(d, "mrcal", tmp_path / "rig.cameramodel")
    assert "camera 'right'" in str(e.value) and "Kannala-Brandt" in str(e.value) and "\n" not in str(e.value)
    assert not list(tmp_path.iterdir())
    (p,) = export(d, "mrcal", tmp_path / "tof.cameramodel", camera="tof")  # the others still export
    assert p.exists()


def test_opencv_files_per_camera_and_per_pair(tmp_path):
    import cv2

    from tofcal.formats import export, load_any

    d = rig_results()
    paths = export(d, "opencv", tmp_path / "o.yaml")
    assert [p.name for p in paths] == ["o_left.yaml", "o_right.yaml", "o_tof.yaml", "o_left_right.yaml",
                                       "o_left_tof.yaml"]
    X_left = np.array([[100.0, -50.0, 1200.0]])
    for other in ("right", "tof"):
        fs = cv2.FileStorage(str(tmp_path / f"o_left_{other}.yaml"), cv2.FILE_STORAGE_READ)
        R, T = fs.getNode("R").mat(), fs.getNode("T").mat().ravel()
        assert (fs.getNode("camera_1_name").string(), fs.getNode("camera_2_name").string()) == ("left", other)
        fs.release()
        # stereoCalibrate's convention: X_2 = R X_1 + T, camera 1 = the reference
        Tr = _T_ref(d, other)
        X_other = (X_left - Tr[:3, 3]) @ Tr[:3, :3]
        np.testing.assert_allclose(X_left @ R.T + T, X_other, atol=1e-9)
        back = load_any(tmp_path / f"o_left_{other}.yaml")
        assert back["kind"] == "rig" and list(back["cameras"]) == ["left", other]
        sub = {**d, "rig": {"reference": "left", "cameras": ["left", other]},
               "cameras": {n: d["cameras"][n] for n in ("left", other)}}
        _same_rig(back, sub, tol=1e-12)
    for name in ("left", "right", "tof"):
        back = load_any(tmp_path / f"o_{name}.yaml")
        cam = back["cameras"][name]
        assert cam["kind"] == d["cameras"][name]["kind"] and cam["K"] == d["cameras"][name]["K"]
        assert cam["dist"] == d["cameras"][name]["dist"] and cam["rms_px"] == d["cameras"][name]["rms_px"]
    (one,) = export(d, "opencv", tmp_path / "solo.yaml", camera="right")
    assert load_any(one)["cameras"]["right"]["K"] == d["cameras"]["right"]["K"]


def test_opencv_and_ros_fisheye_camera(tmp_path, fisheye_known):
    import yaml

    from tofcal.formats import export, load_any

    d = rig_results(fisheye=True)
    export(d, "opencv", tmp_path / "o.yaml")
    back = load_any(tmp_path / "o_right.yaml")["cameras"]["right"]
    assert back["lens_model"] == "fisheye" and back["dist"] == d["cameras"]["right"]["dist"]
    pair = load_any(tmp_path / "o_left_right.yaml")["cameras"]["right"]
    assert pair["lens_model"] == "fisheye" and pair["dist"] == d["cameras"]["right"]["dist"]
    paths = export(d, "ros", tmp_path / "r.yaml")
    assert [p.name for p in paths] == ["r_left.yaml", "r_right.yaml", "r_tof.yaml"]
    y = {n: yaml.safe_load((tmp_path / f"r_{n}.yaml").read_text()) for n in ("left", "right", "tof")}
    assert [y[n]["distortion_model"] for n in y] == ["plumb_bob", "equidistant", "plumb_bob"]
    assert y["right"]["distortion_coefficients"]["data"] == d["cameras"]["right"]["dist"]
    for n in y:
        b = load_any(tmp_path / f"r_{n}.yaml")["cameras"][n]
        assert b["kind"] == d["cameras"][n]["kind"] and b["lens_model"] == d["cameras"][n]["lens_model"]
        assert b["K"] == d["cameras"][n]["K"] and b["dist"] == d["cameras"][n]["dist"]
    with pytest.raises(InputError, match="--rectify needs a stereo calibration"):
        export(d, "ros", tmp_path / "x.yaml", rectify=True)


def test_matlab_per_camera_and_pairs(tmp_path, fisheye_known):
    from tofcal.formats import export, load_any

    d = rig_results()
    paths = export(d, "matlab", tmp_path / "m.mat")
    assert [p.name for p in paths] == ["m_left.mat", "m_right.mat", "m_tof.mat", "m_left_right.mat", "m_left_tof.mat"]
    back = load_any(tmp_path / "m_left_tof.mat")
    sub = {**d, "rig": {"reference": "left", "cameras": ["left", "tof"]},
           "cameras": {n: d["cameras"][n] for n in ("left", "tof")}}
    _same_rig(back, sub, tol=1e-9)
    assert load_any(tmp_path / "m_right.mat")["cameras"]["right"]["kind"] == "color"
    with pytest.raises(InputError, match="camera 'right': MATLAB has no Kannala-Brandt"):
        export(rig_results(fisheye=True), "matlab", tmp_path / "f.mat")
    assert not list(tmp_path.glob("f*"))


def test_json_export_of_one_rig_camera(tmp_path):
    from tofcal.formats import export, load_any

    d = rig_results()
    (p,) = export(d, "json", tmp_path / "all.json")
    back = load_any(p)
    assert back["kind"] == "rig" and back["cameras"] == d["cameras"]
    (p,) = export(d, "json", tmp_path / "tof.json", camera="tof")
    sub = load_any(p)
    assert sub["kind"] == "single" and list(sub["cameras"]) == ["tof"] and "rig" not in sub
    assert list(sub["depth_residuals"]) == ["tof"] and "extrinsics" not in sub["cameras"]["tof"]


def test_export_cli_rig_camera_choice_names_and_rollback(tmp_path, run_cli, monkeypatch):
    from tofcal.formats import export
    from tofcal.formats.results import write_results

    calib = write_results(tmp_path / "rig.json", _radtan_ok(rig_results()))
    code, _, err = run_cli("export", calib, "--format", "ros", "-o", tmp_path / "r.yaml", "--camera", "tof")
    assert code == 0 and [line[6:] for line in err.splitlines() if line.startswith("Wrote ")] == [str(tmp_path / "r.yaml")]
    code, _, err = run_cli("export", calib, "--format", "kalibr", "-o", tmp_path / "k.yaml", "--camera", "all")
    assert code == 0 and (tmp_path / "k.yaml").read_text().count("rostopic") == 3
    code, _, err = run_cli("export", calib, "--format", "opencv", "-o", tmp_path / "o.yaml", "--camera", "rgb")
    assert code == 2 and "unknown camera 'rgb'; known: left, right, tof, both, all" in err
    # a later file failing leaves none of this export behind
    import tofcal.formats.results as res

    real, calls = res.write_text_atomic, []

    def fail_third(path, text, **kw):
        calls.append(Path(path).name)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real(path, text, **kw)

    monkeypatch.setattr(res, "write_text_atomic", fail_third)
    with pytest.raises(OSError):
        export(rig_results(), "opencv", tmp_path / "x.yaml")
    assert calls == ["x_left.yaml", "x_right.yaml", "x_tof.yaml"] and not list(tmp_path.glob("x*"))


def test_all_is_both_for_a_stereo_file_and_overlaps_follow_the_views(tmp_path):
    import yaml

    from tofcal.formats import export

    d = stereo_v1()
    a = export(d, "opencv", tmp_path / "a.yaml", camera="both")
    b = export(d, "opencv", tmp_path / "b.yaml", camera="all")
    assert [p.name[1:] for p in a] == [p.name[1:] for p in b]
    assert [p.read_text() for p in a] == [p.read_text() for p in b]
    r = _radtan_ok(rig_results())
    r["views"][0]["cameras"] = ["left", "tof"]
    r["views"][1]["cameras"] = ["left", "right"]
    (p,) = export(r, "kalibr", tmp_path / "k.yaml")
    y = yaml.safe_load(p.read_text())
    assert [y[f"cam{i}"]["cam_overlaps"] for i in range(3)] == [[1, 2], [0], [0]]


# --------------------------------------------------------------------------------------
# report

def _rig_v2_of(d: dict) -> dict:
    """A v1 stereo file as calibrate stereo writes it in v2: every v1 field plus the new ones."""
    v2 = copy.deepcopy(d)
    v2["schema_version"] = 2
    v2["rig"] = {"reference": "rgb", "cameras": ["rgb", "tof"]}
    v2["cameras"]["rgb"].update(kind="color", extrinsics={"to": "rgb", "R": np.eye(3).tolist(), "t_mm": [0.0] * 3,
                                                          "rvec": [0.0] * 3})
    pair = v2["extrinsics"]["tof_to_rgb"]
    v2["cameras"]["tof"].update(kind="tof", extrinsics={"to": "rgb", "R": pair["R"], "t_mm": pair["t_mm"],
                                                        "rvec": pair["rvec"]},
                                depth_model=v2["depth_model"], depth_kind=v2["depth_kind"])
    return validate(v2)


def test_v2_stereo_report_is_the_v1_report():
    from test_report_fixtures import make_results

    from tofcal.report.html import render_markdown
    from tofcal.report.plots import make_plots
    from tofcal.report.stats import summarize

    v1 = make_results("stereo")
    v1["schema_version"] = 1
    v2 = _rig_v2_of(v1)
    assert summarize(v2) == summarize(v1)
    assert render_markdown(summarize(v2)) == render_markdown(summarize(v1))
    assert [(p.key, p.png) for p in make_plots(v2)[0]] == [(p.key, p.png) for p in make_plots(v1)[0]]


def test_rig_report_shows_every_camera_and_every_pair(tmp_path, run_cli):
    from tofcal.formats.results import write_results

    calib = write_results(tmp_path / "rig.json", rig_results(residuals=True))
    code, out, err = run_cli("report", calib, "-o", tmp_path / "rep")
    assert code == 0, err
    md = (tmp_path / "rep" / "report.md").read_text()
    html = (tmp_path / "rep" / "report.html").read_text()
    for text in (md, html, out):
        for cam in ("left", "right", "tof"):
            assert f"Per view: {cam}" in text
        for pair in ("right -&gt; left", "tof -&gt; left", "tof -&gt; right") if text is html else \
                ("right -> left", "tof -> left", "tof -> right"):
            assert pair in text, pair
        assert "Depth model of tof" in text and "Per view: depth residuals of tof" in text
        assert "rig (all cameras)" in text
    for key in ("scatter", "vectors", "coverage", "distortion"):
        for cam in ("left", "right", "tof"):
            assert f'id="plot-{key}_{cam}"' in html
    for key in ("rig3d", "depth_hist_tof", "depth_dist_tof"):
        assert f'id="plot-{key}"' in html
    # the pair rows carry the file's numbers with their standard errors
    row = next(line for line in md.splitlines() if line.startswith("| tof -> left"))
    assert "-40.00 +- 0.10" in row and "2.144 +- 0.020" in row
    derived = next(line for line in md.splitlines() if line.startswith("| tof -> right"))
    assert "+-" not in derived


def test_rig_summary_numbers():
    from tofcal.geometry import compose, invert, rotation_angle_deg
    from tofcal.report.stats import summarize

    d = rig_results(residuals=True)
    s = summarize(d)
    assert list(s["cameras"]) == ["left", "right", "tof"] and s["stereo"] is None and s["depth"] is None
    rig = s["rig"]
    assert rig["reference"] == "left" and list(rig["extrinsics"]) == ["right", "tof"]
    e = rig["extrinsics"]["tof"]
    assert e["t_mm"] == [-40.0, -20.0, 5.0] and e["rotation_angle_se_deg"] == 0.02
    assert [p["se"] for p in e["params"]] == pytest.approx([0.01, 0.02, 0.015, 0.1, 0.12, 0.3])
    (rel,) = rig["relative"]
    assert (rel["from"], rel["to"]) == ("tof", "right")
    T = {n: _T_ref(d, n) for n in ("right", "tof")}
    R, t = compose(*invert(T["right"][:3, :3], T["right"][:3, 3]), T["tof"][:3, :3], T["tof"][:3, 3])
    np.testing.assert_allclose(rel["t_mm"], t, atol=1e-9)
    assert rel["rotation_angle_deg"] == pytest.approx(rotation_angle_deg(R, np.eye(3)), abs=1e-9)
    allr = np.concatenate([np.asarray(e["residuals_px"]) for c in d["residuals"].values() for e in c])
    assert rig["errors"]["rms_px"] == pytest.approx(np.sqrt(np.mean(np.sum(allr ** 2, axis=1))))
    dep = rig["depth"]["tof"]
    assert dep["params"][1]["value"] == -3.5 and dep["n_samples"] == 5 and dep["stored_residual_rms_mm"] == 0.8
    assert [r["view"] for r in dep["per_view"]] == ["0000", "0001"]


def test_rig_3d_draws_every_camera():
    from tofcal.report.plots import camera_poses, rig_3d

    d = rig_results()
    poses = camera_poses(d, "left")
    assert [p[0] for p in poses] == ["left", "right", "tof"]
    for n, R, t in poses:
        np.testing.assert_allclose(np.vstack([np.column_stack([R, t]), [0, 0, 0, 1]]), _T_ref(d, n))
    assert rig_3d(d)[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p[0] for p in camera_poses(stereo_v1(), "rgb")] == ["rgb", "tof"]


def test_rig_report_with_a_fisheye_camera(fisheye_known):
    from tofcal.report.plots import make_plots
    from tofcal.report.stats import summarize

    d = rig_results(fisheye=True, residuals=True)
    s = summarize(d)
    assert [p["name"] for p in s["cameras"]["right"]["params"]][4:] == ["k1", "k2", "k3", "k4"]
    assert [p["name"] for p in s["cameras"]["left"]["params"]][4:] == ["k1", "k2", "p1", "p2", "k3"]
    plots, notes = make_plots(d)
    assert "distortion_right" in {p.key for p in plots}, notes


def test_coverage_points_of_a_rig_camera_from_the_poses():
    from tofcal.board import Board
    from tofcal.geometry import compose, invert, project_points
    from tofcal.camera import CameraModel
    from tofcal.report.baseline import coverage_points

    d = rig_results()
    d["views"][1]["cameras"] = ["left", "right"]  # the ToF camera missed view 0001
    p = coverage_points(d, "tof")
    obj = Board.from_dict(d["board"]).object_points()
    T = _T_ref(d, "tof")
    v = d["views"][0]
    R, t = compose(*invert(T[:3, :3], T[:3, 3]), np.asarray(v["R_left_board"]), np.asarray(v["t_left_board_mm"]))
    np.testing.assert_allclose(p, project_points(obj @ R.T + t, CameraModel.from_dict(d["cameras"]["tof"])))
    assert len(coverage_points(d, "left")) == 2 * len(obj)


# --------------------------------------------------------------------------------------
# gates and baselines

def _moved(d: dict, *, dfx_left: float = 0.0, dt_tof=(0.0, 0.0, 0.0), drot_tof_deg: float = 0.0) -> dict:
    """A copy with left's fx shifted, the ToF camera moved and turned about z (in the left frame)."""
    d = copy.deepcopy(d)
    d["cameras"]["left"]["K"][0][0] += dfx_left
    ext = d["cameras"]["tof"]["extrinsics"]
    R = R_from_rvec([0.0, 0.0, np.radians(drot_tof_deg)]) @ np.asarray(ext["R"])
    ext.update(R=R.tolist(), rvec=rvec_from_R(R).tolist(), t_mm=(np.asarray(ext["t_mm"]) + dt_tof).tolist())
    return validate(d)


def test_gate_grammar_takes_camera_poses_and_depth():
    from tofcal.errors import UsageError
    from tofcal.report.gates import parse_gate

    assert (parse_gate("left.fx>0.5%").camera, parse_gate("left.fx>0.5%").metric) == ("left", "fx")
    g = parse_gate("tof.t_mm>2")
    assert (g.camera, g.metric, g.relative) == ("tof", "t_mm", False)
    assert (parse_gate("right.rotation_deg>0.1").camera, parse_gate("right.rotation_deg>0.1").metric) == \
        ("right", "rotation_deg")
    assert parse_gate("tof.depth_scale>0.001").camera == "tof"
    assert parse_gate("rig.rms_px>+10%").camera is None
    for bad in ("right.rotation_deg>1%", "tof.t_mm>+5%", "left.rotation>1"):
        with pytest.raises(UsageError):
            parse_gate(bad)


def test_gates_on_rig_cameras_pass_and_fail():
    from tofcal.report.gates import evaluate_gates

    base = rig_results()
    gates = ["left.fx>0.2%", "tof.t_mm>2", "right.rotation_deg>0.01", "tof.rotation_deg>0.05", "rig.rms_px>+10%",
             "tof.depth_offset_mm>0.5"]
    same = evaluate_gates(gates, _moved(base), base)
    assert all(g["passed"] for g in same), [g for g in same if not g["passed"]]
    moved = _moved(base, dfx_left=3.0, dt_tof=(0.0, 0.0, 3.0), drot_tof_deg=0.1)
    got = {g["metric"]: g for g in evaluate_gates(gates, moved, base)}
    assert {m: g["passed"] for m, g in got.items()} == {
        "left.fx": False, "tof.t_mm": False, "right.rotation_deg": True, "tof.rotation_deg": False,
        "rig.rms_px": True, "tof.depth_offset_mm": True}
    assert got["tof.t_mm"]["change"] == pytest.approx(3.0)
    assert got["tof.rotation_deg"]["change"] == pytest.approx(0.1)
    assert got["left.fx"]["change"] == pytest.approx(300.0 / 1000.5)
    # just inside the limits
    near = _moved(base, dfx_left=1.9, dt_tof=(0.0, 1.9, 0.0), drot_tof_deg=0.04)
    assert all(g["passed"] for g in evaluate_gates(gates, near, base))


def test_bare_pose_and_depth_gates_cover_every_rig_camera_and_missing_cameras_fail():
    from tofcal.report.gates import evaluate_gates

    base = rig_results()
    moved = _moved(base, dt_tof=(3.0, 0.0, 0.0))
    got = {g["metric"]: g["passed"] for g in evaluate_gates(["t_mm>2", "depth_scale>0.01", "r_deg>0.5"], moved, base)}
    assert got == {"right.t_mm": True, "tof.t_mm": False, "tof.depth_scale": True, "right.r_deg": True,
                   "tof.r_deg": True}
    res = evaluate_gates(["middle.fx>1%", "middle.t_mm>1", "middle.depth_scale>1", "right.depth_scale>1"], moved, base)
    assert not any(g["passed"] for g in res)
    assert "no camera 'middle'" in res[0]["note"] and "camera 'middle' missing in ours" in res[1]["note"]
    # a baseline of another reference camera: poses not comparable, the gate fails
    other = copy.deepcopy(base)
    other["rig"]["reference"] = "right"
    other["cameras"]["right"]["extrinsics"] = {"to": "right", "R": np.eye(3).tolist(), "t_mm": [0.0] * 3}
    for n in ("left", "tof"):
        other["cameras"][n]["extrinsics"]["to"] = "right"
    (g,) = evaluate_gates(["tof.t_mm>100"], base, validate(other))
    assert not g["passed"] and "reference cameras differ" in g["note"]


def test_v1_gate_semantics_unchanged_and_camera_pose_gates_on_v1():
    from tofcal.report.gates import evaluate_gates

    base = stereo_v1()
    ours = copy.deepcopy(base)
    ours["extrinsics"]["tof_to_rgb"]["t_mm"][0] += 2.5
    v2 = _rig_v2_of(ours)
    for o in (ours, v2):
        got = {g["metric"]: g for g in evaluate_gates(["t_mm>2", "tof.t_mm>2", "rgb.t_mm>0.001", "r_deg>0.1"], o, base)}
        assert list(got) == ["t_mm", "tof.t_mm", "rgb.t_mm", "r_deg"]
        assert got["t_mm"]["change"] == pytest.approx(2.5) and got["tof.t_mm"]["change"] == pytest.approx(2.5)
        assert [g["passed"] for g in got.values()] == [False, False, True, True]


def test_cli_gates_on_rig_files(tmp_path, run_cli):
    from tofcal.formats.results import write_results

    base = write_results(tmp_path / "golden.json", rig_results())
    ok = write_results(tmp_path / "ok.json", _moved(rig_results(), dfx_left=0.5))
    bad = write_results(tmp_path / "bad.json", _moved(rig_results(), dfx_left=3.0, dt_tof=(0.0, 0.0, 3.0)))
    gates = ["--fail-if", "left.fx>0.2%", "--fail-if", "tof.t_mm>2"]
    code, out, err = run_cli("report", ok, "--baseline", base, *gates)
    assert code == 0, err
    code, out, err = run_cli("report", bad, "--baseline", base, *gates)
    assert code == 3 and "2 of 2 regression gates failed" in err
    assert {line.split()[1] for line in out.splitlines() if "FAIL" in line.split()} == {"left.fx", "tof.t_mm"}
    code, _, err = run_cli("report", ok, "--fail-if", "tof.t_mm>2")
    assert code == 2 and "pass --baseline" in err


def test_compare_rig_files_by_camera_name():
    from tofcal.report.baseline import compare

    base = rig_results()
    ours = _moved(base, dfx_left=3.0, dt_tof=(0.0, 0.0, 3.0))
    ours["rig"]["cameras"] = ["left", "tof", "right"]  # order does not matter, names do
    rows = {r["key"]: r for r in compare(ours, base)["rows"]}
    assert rows["left.fx"]["diff"] == pytest.approx(3.0)
    assert rows["tof.t_mm"]["diff"] == pytest.approx(3.0) and rows["tof.tz_mm"]["diff"] == pytest.approx(3.0)
    assert rows["right.t_mm"]["diff"] == 0.0 and rows["right.rotation_deg"]["diff"] == pytest.approx(0.0, abs=1e-12)
    assert rows["tof.tz_mm"]["se_combined"] == pytest.approx(np.hypot(0.3, 0.3))
    assert rows["tof.depth.offset_mm"]["diff"] == 0.0 and "rig.rms_px" in rows
    assert "left.t_mm" not in rows  # the reference has no pose to compare


def test_v1_stereo_baseline_against_a_v2_stereo_file_as_before():
    from tofcal.report.baseline import compare

    base = stereo_v1()
    ours = copy.deepcopy(base)
    ours["cameras"]["rgb"]["K"][0][2] += 0.5
    ours["extrinsics"]["tof_to_rgb"]["t_mm"][1] += 1.0
    assert compare(_rig_v2_of(ours), base) == compare(ours, base)
    rows = {r["key"]: r for r in compare(_rig_v2_of(ours), base)["rows"]}
    assert rows["t_mm"]["diff"] == pytest.approx(1.0) and rows["rgb.cx"]["diff"] == pytest.approx(0.5)
