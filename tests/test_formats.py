"""Calibration formats: round trips, known values computed by hand, and bad input."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from tofcal.errors import InputError
from tofcal.formats import FORMATS, export, load_any, load_camera
from tofcal.formats.results import new_results, validate
from tofcal.geometry import R_from_rvec, invert, project_points, rvec_from_R, transform

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples" / "baselines"


def _results(*, k3_rgb: float = 0.01, same_size: bool = False) -> dict:
    d = new_results("stereo")
    tof_size = [640, 480] if same_size else [320, 240]
    d["cameras"] = {
        "rgb": {"image_size": [640, 480], "lens_model": "opencv5",
                "K": [[600.5, 0, 320.25], [0, 601.75, 240.125], [0, 0, 1]],
                "dist": [-0.1, 0.05, 0.001, -0.0005, k3_rgb], "rms_px": 0.21, "mean_px": 0.18,
                "std": {"fx": 0.3, "fy": 0.31, "cx": 0.2, "cy": 0.21, "dist": [1e-3, 2e-3, 1e-5, 1e-5, 3e-3]},
                "per_view": [{"view": "0000", "rms_px": 0.2, "mean_px": 0.17},
                             {"view": "0001", "rms_px": 0.22, "mean_px": 0.19}]},
        "tof": {"image_size": tof_size, "lens_model": "opencv5",
                "K": [[570.0 if same_size else 210.0, 0, 161.5 if not same_size else 318.5],
                      [0, 571.0 if same_size else 211.0, 119.5 if not same_size else 241.5], [0, 0, 1]],
                "dist": [0.05, -0.02, 0.0002, 0.0001, 0.0], "rms_px": 0.11, "mean_px": 0.09},
    }
    R = R_from_rvec([0.01, -0.02, 0.005])
    d["extrinsics"] = {"tof_to_rgb": {"R": R.tolist(), "t_mm": [-25.0, 1.5, 0.3],
                                      "rvec": rvec_from_R(R).tolist(),
                                      "std": {"rvec": [1e-4, 2e-4, 3e-4], "t_mm": [0.1, 0.1, 0.2]}}}
    d["stereo"] = {"rms_px": 0.19, "mean_px": 0.15}
    return validate(d)


def _same_camera(a: dict, b: dict, *, tol: float = 0.0, rtol: float = 0.0) -> None:
    assert a["image_size"] == b["image_size"]
    assert a["lens_model"] == b["lens_model"]
    np.testing.assert_allclose(a["K"], b["K"], rtol=rtol, atol=tol)
    np.testing.assert_allclose(a["dist"], b["dist"], rtol=rtol, atol=tol)


def _same_pair(a: dict, b: dict, *, tol: float = 0.0, rtol: float = 0.0) -> None:
    ea, eb = a["extrinsics"]["tof_to_rgb"], b["extrinsics"]["tof_to_rgb"]
    np.testing.assert_allclose(ea["R"], eb["R"], rtol=rtol, atol=tol)
    np.testing.assert_allclose(ea["t_mm"], eb["t_mm"], rtol=rtol, atol=tol * 1e3)


# --------------------------------------------------------------------------------------
# OpenCV

@pytest.mark.parametrize("suffix", [".yaml", ".json", ".xml"])
def test_opencv_round_trip_is_exact(tmp_path, suffix):
    d = _results()
    paths = export(d, "opencv", tmp_path / f"calib{suffix}")
    assert [p.name for p in paths] == [f"calib_tof{suffix}", f"calib_rgb{suffix}", f"calib{suffix}"]
    pair = load_any(tmp_path / f"calib{suffix}")
    assert pair["kind"] == "stereo" and pair["source_format"] == "opencv"
    for n in ("rgb", "tof"):
        _same_camera(pair["cameras"][n], d["cameras"][n])  # exact
        assert pair["cameras"][n]["rms_px"] == d["cameras"][n]["rms_px"]
        assert pair["cameras"][n]["mean_px"] == d["cameras"][n]["mean_px"]
    _same_pair(pair, d)
    assert pair["extrinsics"]["tof_to_rgb"]["std"] == d["extrinsics"]["tof_to_rgb"]["std"]
    assert pair["stereo"] == d["stereo"]
    rgb = load_any(tmp_path / f"calib_rgb{suffix}")
    assert list(rgb["cameras"]) == ["rgb"]
    c = rgb["cameras"]["rgb"]
    _same_camera(c, d["cameras"]["rgb"])
    assert c["std"] == d["cameras"]["rgb"]["std"]
    assert c["per_view"] == d["cameras"]["rgb"]["per_view"]


def test_opencv_file_is_readable_by_cv2_filestorage(tmp_path):
    import cv2

    d = _results()
    export(d, "opencv", tmp_path / "c.yaml")
    fs = cv2.FileStorage(str(tmp_path / "c.yaml"), cv2.FILE_STORAGE_READ)
    R, T = fs.getNode("R").mat(), fs.getNode("T").mat()
    K1, K2 = fs.getNode("K1").mat(), fs.getNode("K2").mat()
    fs.release()
    # camera 1 = ToF, camera 2 = RGB: X_rgb = R X_tof + T
    np.testing.assert_array_equal(K1, d["cameras"]["tof"]["K"])
    np.testing.assert_array_equal(K2, d["cameras"]["rgb"]["K"])
    np.testing.assert_array_equal(R, d["extrinsics"]["tof_to_rgb"]["R"])
    np.testing.assert_array_equal(T.ravel(), [-25.0, 1.5, 0.3])
    fs = cv2.FileStorage(str(tmp_path / "c_rgb.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("image_width").real() == 640 and fs.getNode("image_height").real() == 480
    np.testing.assert_array_equal(fs.getNode("distortion_coefficients").mat().ravel(),
                                  d["cameras"]["rgb"]["dist"])
    assert fs.getNode("rms").real() == 0.21 and fs.getNode("avg_reprojection_error").real() == 0.21
    fs.release()


def test_opencv_sample_layouts_known_values(tmp_path):
    # OpenCV's calibration sample layout (5x1 distortion, avg_reprojection_error = RMS)
    d = load_any(EXAMPLES / "opencv_sample_camera.yml")
    c = d["cameras"]["rgb"]
    assert c["K"] == [[532.8, 0, 342.5], [0, 532.9, 233.9], [0, 0, 1]]
    assert c["dist"] == [-0.281, 0.0251, 0.0012, -0.00014, 0.163]
    assert c["image_size"] == [640, 480] and c["rms_px"] == 0.347 and "mean_px" not in c
    # stereo K1/D1/K2/D2/R/T written by hand, T in metres, plain YAML without the header
    text = ("K1: [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]]\nD1: [0.1, -0.2, 0, 0, 0]\n"
            "K2: [[800, 0, 320], [0, 800, 240], [0, 0, 1]]\nD2: [0, 0, 0, 0, 0]\n"
            "R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\nT: [-0.05, 0.001, 0]\ntranslation_unit: m\n"
            "image_width: 640\nimage_height: 480\nrms: 0.3\n")
    (tmp_path / "s.yaml").write_text(text)
    s = load_any(tmp_path / "s.yaml")
    assert s["kind"] == "stereo"
    assert s["cameras"]["tof"]["K"][0] == [500, 0, 319.5] and s["cameras"]["rgb"]["K"][0][0] == 800
    assert s["cameras"]["tof"]["image_size"] == [640, 480]
    np.testing.assert_allclose(s["extrinsics"]["tof_to_rgb"]["t_mm"], [-50.0, 1.0, 0.0], atol=1e-12)
    assert s["stereo"]["rms_px"] == 0.3
    # naming camera 1 rgb instead: the pair is inverted into tof->rgb
    s2 = load_any(tmp_path / "s.yaml", stereo_names=("rgb", "tof"))
    np.testing.assert_allclose(s2["extrinsics"]["tof_to_rgb"]["t_mm"], [50.0, -1.0, 0.0], atol=1e-12)
    assert s2["cameras"]["rgb"]["K"][0][0] == 500


def test_opencv_example_stereo_known_values():
    import importlib.util

    spec = importlib.util.spec_from_file_location("mk", EXAMPLES / "make_examples.py")
    mk = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mk)
    want = mk.results()
    for f in ("opencv_stereo.yaml", "matlab_stereo.mat"):
        got = load_any(EXAMPLES / f)
        tol = 0.0 if f.endswith(".yaml") else 1e-12
        for n in ("tof", "rgb"):
            _same_camera(got["cameras"][n], want["cameras"][n], tol=tol)
            assert got["cameras"][n]["mean_px"] == want["cameras"][n]["mean_px"]
        _same_pair(got, want, tol=1e-15)
        assert got["stereo"] == mk.STEREO
    legacy = load_any(EXAMPLES / "matlab_camera_legacy.mat")["cameras"]["rgb"]
    L = mk.LEGACY
    assert legacy["image_size"] == L["image_size"]
    np.testing.assert_allclose(legacy["K"], [[L["fx"], 0, L["cx"]], [0, L["fy"], L["cy"]], [0, 0, 1]],
                               atol=1e-12)
    assert legacy["dist"] == L["dist"] and legacy["mean_px"] == L["mean_px"]
    for f in EXAMPLES.iterdir():
        assert f.stat().st_size < 20_000, f


# --------------------------------------------------------------------------------------
# MATLAB

def _savemat(path: Path, variables: dict) -> None:
    import scipy.io

    scipy.io.savemat(str(path), variables, oned_as="row")


def test_matlab_reader_known_values_new_and_old_layout(tmp_path):
    # MATLAB 1-based principal point (321.5, 241.25) is OpenCV (320.5, 240.25)
    K_matlab = np.array([[800.0, 0, 321.5], [0, 801.0, 241.25], [0, 0, 1]])
    base = {"RadialDistortion": np.array([[-0.2, 0.1, 0.03]]), "TangentialDistortion": np.array([[1e-3, -2e-3]]),
            "ImageSize": np.array([[480.0, 640.0]]), "MeanReprojectionError": 0.25}
    _savemat(tmp_path / "new.mat", {"cameraParams": {**base, "K": K_matlab}})
    _savemat(tmp_path / "old.mat", {"cameraParams": {**base, "IntrinsicMatrix": K_matlab.T}})
    for f in ("new.mat", "old.mat"):
        d = load_any(tmp_path / f)
        assert d["source_format"] == "matlab" and d["kind"] == "single"
        c = d["cameras"]["rgb"]
        assert c["K"] == [[800, 0, 320.5], [0, 801, 240.25], [0, 0, 1]]
        assert c["dist"] == [-0.2, 0.1, 1e-3, -2e-3, 0.03]  # k1 k2 p1 p2 k3
        assert c["image_size"] == [640, 480]  # ImageSize is [rows cols]
        assert c["mean_px"] == 0.25
    # saved with save(FILE, '-struct', 's'): the fields are the top-level variables
    _savemat(tmp_path / "flat.mat", {**base, "K": K_matlab})
    assert load_any(tmp_path / "flat.mat")["cameras"]["rgb"]["K"][0][2] == 320.5


def test_matlab_stereo_conventions_by_hand(tmp_path):
    # RotationOfCamera2 = R' and TranslationOfCamera2 = T' in MATLAB's row convention:
    # X2_row = X1_row * RotationOfCamera2 + TranslationOfCamera2
    R = R_from_rvec([0.1, -0.05, 0.02])
    T = np.array([-30.0, 2.0, 1.0])
    cam = {"K": np.array([[500.0, 0, 320.5], [0, 500.0, 240.5], [0, 0, 1]]),
           "RadialDistortion": np.zeros((1, 2)), "ImageSize": np.array([[480.0, 640.0]])}
    rng = np.random.default_rng(1)
    # per-view residuals M x 2 x P as MATLAB's ReprojectionErrors
    res = rng.normal(0, 0.2, size=(20, 2, 3))
    cam2 = {**cam, "ReprojectionErrors": res}
    _savemat(tmp_path / "st.mat", {"stereoParams": {"CameraParameters1": cam, "CameraParameters2": cam2,
                                                     "RotationOfCamera2": R.T,
                                                     "TranslationOfCamera2": T.reshape(1, 3),
                                                     "MeanReprojectionError": 0.3}})
    d = load_any(tmp_path / "st.mat")
    assert d["kind"] == "stereo" and set(d["cameras"]) == {"tof", "rgb"}  # camera 1 = tof
    ext = d["extrinsics"]["tof_to_rgb"]
    np.testing.assert_allclose(ext["R"], R, atol=1e-15)
    np.testing.assert_allclose(ext["t_mm"], T, atol=1e-15)
    X1 = rng.normal(size=(5, 3)) * 100 + [0, 0, 1000]
    rotation_of_camera2 = R.T
    np.testing.assert_allclose(transform(ext["R"], ext["t_mm"], X1), X1 @ rotation_of_camera2 + T, atol=1e-9)
    assert d["stereo"]["mean_px"] == 0.3
    e = np.hypot(res[:, 0, :], res[:, 1, :])
    rgb = d["cameras"]["rgb"]
    assert rgb["mean_px"] == pytest.approx(e.mean(), abs=1e-15)
    assert rgb["rms_px"] == pytest.approx(np.sqrt((e ** 2).mean()), abs=1e-15)
    assert [v["mean_px"] for v in rgb["per_view"]] == pytest.approx(e.mean(axis=0).tolist(), abs=1e-15)


def test_matlab_writer_known_values_and_round_trip(tmp_path):
    import scipy.io

    d = _results()
    (p,) = export(d, "matlab", tmp_path / "c.mat")
    m = scipy.io.loadmat(str(p), simplify_cells=True)["stereoParams"]
    c1, c2 = m["CameraParameters1"], m["CameraParameters2"]
    assert m["Camera1Name"] == "tof" and m["Camera2Name"] == "rgb"
    np.testing.assert_allclose(c2["K"], [[600.5, 0, 321.25], [0, 601.75, 241.125], [0, 0, 1]], atol=0)
    np.testing.assert_allclose(c2["IntrinsicMatrix"], np.asarray(c2["K"]).T, atol=0)
    np.testing.assert_allclose(c2["PrincipalPoint"], [321.25, 241.125], atol=0)
    np.testing.assert_allclose(c2["RadialDistortion"], [-0.1, 0.05, 0.01], atol=0)
    np.testing.assert_allclose(c2["TangentialDistortion"], [0.001, -0.0005], atol=0)
    np.testing.assert_allclose(c1["ImageSize"], [240, 320], atol=0)
    assert c2["MeanReprojectionError"] == 0.18
    R = np.asarray(d["extrinsics"]["tof_to_rgb"]["R"])
    np.testing.assert_allclose(m["RotationOfCamera2"], R.T, atol=0)
    np.testing.assert_allclose(m["TranslationOfCamera2"], [-25.0, 1.5, 0.3], atol=0)
    assert m["MeanReprojectionError"] == 0.15
    back = load_any(p)
    for n in ("rgb", "tof"):
        _same_camera(back["cameras"][n], d["cameras"][n], tol=1e-12)
    assert back["cameras"]["rgb"]["std"] == d["cameras"]["rgb"]["std"]
    _same_pair(back, d, tol=1e-15)
    assert p.stat().st_size < 20_000


def test_matlab_bad_input_names_what_is_missing(tmp_path):
    _savemat(tmp_path / "empty.mat", {"foo": np.eye(2)})
    with pytest.raises(InputError, match=r"empty\.mat: no cameraParameters.*variables found: foo"):
        load_any(tmp_path / "empty.mat")
    _savemat(tmp_path / "st.mat", {"stereoParams": {"CameraParameters1": {"K": np.eye(3)},
                                                     "CameraParameters2": {"K": np.eye(3)}}})
    with pytest.raises(InputError, match=r"st\.mat: missing fields RotationOfCamera2 and TranslationOfCamera2"):
        load_any(tmp_path / "st.mat")
    _savemat(tmp_path / "nok.mat", {"cameraParams": {"RadialDistortion": np.zeros((1, 2)), "K0": 1.0}})
    with pytest.raises(InputError, match=r"nok\.mat: no cameraParameters"):
        load_any(tmp_path / "nok.mat")
    _savemat(tmp_path / "half.mat", {"stereoParams": {"CameraParameters1": {"K": np.eye(3)}}})
    with pytest.raises(InputError, match=r"half\.mat: missing field CameraParameters2"):
        load_any(tmp_path / "half.mat")
    (tmp_path / "junk.mat").write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(InputError, match=r"junk\.mat: not a readable MATLAB"):
        load_any(tmp_path / "junk.mat")


def test_matlab_refuses_rational_model(tmp_path):
    d = _results()
    d["cameras"]["rgb"]["lens_model"] = "opencv8"
    d["cameras"]["rgb"]["dist"] = d["cameras"]["rgb"]["dist"] + [0.1, 0, 0]
    with pytest.raises(InputError, match="k4..k6"):
        export(d, "matlab", tmp_path / "c.mat")
    assert not (tmp_path / "c.mat").exists()


# --------------------------------------------------------------------------------------
# Bouguet

def test_bouguet_example_known_values():
    d = load_any(EXAMPLES / "bouguet_calib_results.m")
    assert d["source_format"] == "bouguet" and d["kind"] == "single"
    c = d["cameras"]["rgb"]
    # Bouguet's cc is 0-based (pixel [0;0] = centre of the upper-left pixel): unchanged
    assert c["K"] == [[657.462902987407233, 0.0, 303.136648967949213],
                      [0.0, 657.946729179114413, 242.569349480213276], [0.0, 0.0, 1.0]]
    assert c["dist"] == [-0.254025425598056, 0.121433037265364, -0.000208645992505, 0.000019419182850, 0.0]
    assert c["image_size"] == [640, 480]
    # *_error are 3 sigma
    assert c["std"]["fx"] == pytest.approx(0.318188663814737 / 3, rel=1e-15)
    assert c["std"]["cy"] == pytest.approx(0.592184120026702 / 3, rel=1e-15)
    assert c["std"]["dist"][0] == pytest.approx(0.002482739126438 / 3, rel=1e-15)
    assert c["std_xy_px"] == [0.11689, 0.115]
    assert c["fixed_dist"] == [False, False, False, False, True]
    cam = load_camera(EXAMPLES / "bouguet_calib_results.m", "rgb")
    assert cam.cx == 303.136648967949213 and cam.image_size == (640, 480)


def test_bouguet_mat_and_text_agree_and_round_trip(tmp_path):
    from tofcal.formats.matlab import bouguet_m_text

    m = load_any(EXAMPLES / "bouguet_calib_results.m")
    text = bouguet_m_text(m, "rgb")
    (tmp_path / "Calib_Results.m").write_text(text)
    back = load_any(tmp_path / "Calib_Results.m")
    _same_camera(back["cameras"]["rgb"], m["cameras"]["rgb"], tol=1e-12)
    for k in ("fx", "fy", "cx", "cy"):
        assert back["cameras"]["rgb"]["std"][k] == pytest.approx(m["cameras"]["rgb"]["std"][k], rel=1e-12)
    _savemat(tmp_path / "Calib_Results.mat", {"fc": np.array([[657.5], [658.0]]), "cc": np.array([[303.0], [242.5]]),
                                              "kc": np.array([[-0.25], [0.12], [0.0], [0.0], [0.0]]),
                                              "alpha_c": 0.0, "nx": 640.0, "ny": 480.0,
                                              "fc_error": np.array([[0.3], [0.6]]),
                                              "cc_error": np.array([[0.9], [1.2]]), "err_std": np.array([[0.1], [0.2]])})
    b = load_any(tmp_path / "Calib_Results.mat")["cameras"]["rgb"]
    assert b["K"] == [[657.5, 0, 303.0], [0, 658.0, 242.5], [0, 0, 1]]
    assert b["std"]["fx"] == pytest.approx(0.1) and b["std"]["cy"] == pytest.approx(0.4)
    assert b["std_xy_px"] == [0.1, 0.2]


def test_bouguet_skew_kept_in_K_but_refused_as_camera(tmp_path):
    (tmp_path / "s.m").write_text("fc = [ 500 ; 500 ];\ncc = [ 320 ; 240 ];\nalpha_c = 0.001;\n"
                                  "kc = [ 0 ; 0 ; 0 ; 0 ; 0 ];\nnx = 640;\nny = 480;\n")
    d = load_any(tmp_path / "s.m")
    assert d["cameras"]["rgb"]["K"][0][1] == pytest.approx(0.5)
    with pytest.raises(InputError, match="skew"):
        load_camera(tmp_path / "s.m", "rgb")
    (tmp_path / "bad.m").write_text("fc = [ 500 ; 500 ];\n% cc is missing\n")
    with pytest.raises(InputError, match=r"bad\.m: missing Bouguet variable\(s\) cc, kc"):
        load_any(tmp_path / "bad.m")


# --------------------------------------------------------------------------------------
# ROS

def test_ros_known_values_and_round_trip(tmp_path):
    import yaml

    d = _results()
    paths = export(d, "ros", tmp_path / "cam.yaml")
    assert [p.name for p in paths] == ["cam_tof.yaml", "cam_rgb.yaml"]
    y = yaml.safe_load(paths[1].read_text())
    assert y["image_width"] == 640 and y["camera_name"] == "rgb" and y["distortion_model"] == "plumb_bob"
    assert y["camera_matrix"] == {"rows": 3, "cols": 3, "data": [600.5, 0, 320.25, 0, 601.75, 240.125, 0, 0, 1]}
    assert y["rectification_matrix"]["data"] == [1, 0, 0, 0, 1, 0, 0, 0, 1]
    assert y["projection_matrix"]["data"] == [600.5, 0, 320.25, 0, 0, 601.75, 240.125, 0, 0, 0, 1, 0]
    for p, n in zip(paths, ("tof", "rgb")):
        back = load_any(p)
        assert back["source_format"] == "ros" and list(back["cameras"]) == [n]
        _same_camera(back["cameras"][n], d["cameras"][n])
    # rational_polynomial: 8 coefficients
    d8 = copy.deepcopy(d)
    d8["cameras"]["rgb"].update(lens_model="opencv8", dist=[-0.1, 0.05, 0.001, -0.0005, 0.01, 0.2, 0.01, 0.003])
    (p,) = export(d8, "ros", tmp_path / "r8.yaml", camera="rgb")
    assert yaml.safe_load(p.read_text())["distortion_model"] == "rational_polynomial"
    _same_camera(load_any(p)["cameras"]["rgb"], d8["cameras"]["rgb"])


def test_ros_rectified_pair_rows_align_and_baseline_in_metres(tmp_path):
    import yaml

    d = _results(same_size=True)
    paths = export(d, "ros", tmp_path / "cam.yaml", rectify=True)
    info = {n: yaml.safe_load(p.read_text()) for p, n in zip(paths, ("tof", "rgb"))}
    P1 = np.reshape(info["tof"]["projection_matrix"]["data"], (3, 4))
    P2 = np.reshape(info["rgb"]["projection_matrix"]["data"], (3, 4))
    R1 = np.reshape(info["tof"]["rectification_matrix"]["data"], (3, 3))
    R2 = np.reshape(info["rgb"]["rectification_matrix"]["data"], (3, 3))
    assert P1[0, 3] == 0.0
    t = np.asarray(d["extrinsics"]["tof_to_rgb"]["t_mm"])
    # ROS: P2[0][3] = -fx' * baseline, baseline in metres
    assert -P2[0, 3] / P2[0, 0] == pytest.approx(np.linalg.norm(t) / 1000.0, rel=1e-9)
    # a point seen by both rectified cameras lands on the same row
    R = np.asarray(d["extrinsics"]["tof_to_rgb"]["R"])
    X_tof = np.array([[100.0, -50.0, 1500.0], [-300.0, 200.0, 900.0]])
    X_rgb = transform(R, t, X_tof)
    def proj(P, Rr, X):
        h = (P[:, :3] @ (Rr @ X.T)).T
        return h[:, :2] / h[:, 2:3]
    np.testing.assert_allclose(proj(P1, R1, X_tof)[:, 1], proj(P2, R2, X_rgb)[:, 1], atol=1e-9)
    with pytest.raises(InputError, match="equal image sizes"):
        export(_results(), "ros", tmp_path / "x.yaml", rectify=True)


# --------------------------------------------------------------------------------------
# mrcal

def test_mrcal_projection_matches_tofcal(tmp_path):
    import mrcal

    d = _results()
    d["cameras"]["tof"].update(lens_model="opencv8", dist=[0.05, -0.02, 2e-4, 1e-4, 0.01, 0.02, -0.01, 0.005])
    paths = export(d, "mrcal", tmp_path / "rig.cameramodel")
    assert [p.name for p in paths] == ["rig_tof.cameramodel", "rig_rgb.cameramodel"]
    m_tof, m_rgb = (mrcal.cameramodel(str(p)) for p in paths)
    assert m_tof.intrinsics()[0] == "LENSMODEL_OPENCV8" and m_rgb.intrinsics()[0] == "LENSMODEL_OPENCV5"
    rng = np.random.default_rng(0)
    X_rgb = np.column_stack([rng.uniform(-400, 400, 200), rng.uniform(-300, 300, 200), rng.uniform(500, 3000, 200)])
    from tofcal.camera import CameraModel

    cam_rgb = CameraModel.from_dict(d["cameras"]["rgb"])
    cam_tof = CameraModel.from_dict(d["cameras"]["tof"])
    # RGB is the reference frame
    np.testing.assert_array_equal(m_rgb.extrinsics_rt_fromref(), np.zeros(6))
    q = mrcal.project(X_rgb / 1000.0, *m_rgb.intrinsics())
    assert np.max(np.abs(q - project_points(X_rgb, cam_rgb))) < 1e-6
    # ToF: rt_tof_rgb (metres) maps RGB-frame points into the ToF frame
    R, t = np.asarray(d["extrinsics"]["tof_to_rgb"]["R"]), np.asarray(d["extrinsics"]["tof_to_rgb"]["t_mm"])
    R_tof_rgb, t_tof_rgb = invert(R, t)
    X_tof_m = mrcal.transform_point_rt(m_tof.extrinsics_rt_fromref(), X_rgb / 1000.0)
    np.testing.assert_allclose(X_tof_m * 1000.0, transform(R_tof_rgb, t_tof_rgb, X_rgb), atol=1e-9)
    q = mrcal.project(X_tof_m, *m_tof.intrinsics())
    assert np.max(np.abs(q - project_points(transform(R_tof_rgb, t_tof_rgb, X_rgb), cam_tof))) < 1e-6
    # round trip: each file alone, and the pair (mrcal writes 10 significant digits)
    from tofcal.formats.mrcal_io import read_pair

    for p, n in zip(paths, ("tof", "rgb")):
        back = load_any(p)
        assert list(back["cameras"]) == [n] and back["source_format"] == "mrcal"
        _same_camera(back["cameras"][n], d["cameras"][n], rtol=1e-10)
    _same_pair(read_pair(*paths), d, tol=1e-11, rtol=1e-10)


# --------------------------------------------------------------------------------------
# Kalibr

def test_kalibr_known_values_and_round_trip(tmp_path):
    import yaml

    d = _results(k3_rgb=0.0)
    (p,) = export(d, "kalibr", tmp_path / "camchain.yaml")
    y = yaml.safe_load(p.read_text())
    assert y["cam0"]["rostopic"] == "/tof/image_raw" and y["cam1"]["rostopic"] == "/rgb/image_raw"
    assert y["cam1"]["intrinsics"] == [600.5, 601.75, 320.25, 240.125]
    assert y["cam1"]["distortion_coeffs"] == [-0.1, 0.05, 0.001, -0.0005]
    assert y["cam0"]["resolution"] == [320, 240] and y["cam1"]["distortion_model"] == "radtan"
    T = np.asarray(y["cam1"]["T_cn_cnm1"])
    # maps cam0 (ToF) points into cam1 (RGB), metres
    np.testing.assert_allclose(T[:3, 3], [-0.025, 0.0015, 0.0003], atol=1e-15)
    X_tof = np.array([0.1, -0.2, 1.5])
    R, t = np.asarray(d["extrinsics"]["tof_to_rgb"]["R"]), np.asarray(d["extrinsics"]["tof_to_rgb"]["t_mm"])
    np.testing.assert_allclose((T @ np.append(X_tof, 1))[:3] * 1000, R @ (X_tof * 1000) + t, atol=1e-9)
    back = load_any(p)
    assert back["source_format"] == "kalibr" and back["kind"] == "stereo"
    for n in ("tof", "rgb"):
        _same_camera(back["cameras"][n], d["cameras"][n])
    _same_pair(back, d, tol=1e-15)


def test_kalibr_refuses_k3(tmp_path):
    with pytest.raises(InputError, match="radtan has no k3"):
        export(_results(k3_rgb=0.01), "kalibr", tmp_path / "c.yaml")
    assert not (tmp_path / "c.yaml").exists()


# --------------------------------------------------------------------------------------
# json, registry, bad input, load_camera

def test_json_export_is_the_results_file(tmp_path):
    d = _results()
    (p,) = export(d, "json", tmp_path / "c.json")
    text = p.read_text()
    assert text.startswith("{\n  ")  # pretty
    assert json.loads(text) == json.loads(json.dumps(d))
    back = load_any(p)
    assert back["source_format"] == "tofcal"
    (p1,) = export(d, "json", tmp_path / "tof.json", camera="tof")
    one = load_any(p1)
    assert one["kind"] == "single" and list(one["cameras"]) == ["tof"]


def test_unknown_format_lists_known_ones(tmp_path):
    with pytest.raises(InputError, match="unknown format 'colmap'; known: " + ", ".join(FORMATS)):
        export(_results(), "colmap", tmp_path / "x")


@pytest.mark.parametrize("fmt,name", [("json", "c.json"), ("opencv", "c.yaml"), ("ros", "c.yaml"),
                                      ("mrcal", "c.cameramodel"), ("matlab", "c.mat"),
                                      ("kalibr", "c.yaml")])
def test_never_replaces_without_force(tmp_path, fmt, name):
    d = _results(k3_rgb=0.0)
    paths = export(d, fmt, tmp_path / name)
    before = {p: p.read_bytes() for p in paths}
    with pytest.raises(InputError, match="already exists"):
        export(d, fmt, tmp_path / name)
    assert {p: p.read_bytes() for p in paths} == before
    assert export(d, fmt, tmp_path / name, force=True) == paths


@pytest.mark.parametrize("name,text,message", [
    ("a.yaml", "foo: 1\nbar: [1, 2]\n", r"a\.yaml: unknown layout: no field 'camera_matrix'"),
    ("b.json", '{"camera_matrix": [[1, 0, 0], [0, 1, 0]]}', r"b\.json: field 'camera_matrix' must have 9 values"),
    ("c.json", '{"schema": "tofcal.results", "schema_version": 1, "kind": "single"}',
     r"c\.json: missing field 'cameras'"),
    ("d.json", '{"schema": "tofcal.res', r"d\.json: not valid JSON"),
    ("k.yaml", "cam0:\n  camera_model: pinhole\n  intrinsics: [1, 2, 3, 4]\n",
     r"k\.yaml: missing field 'cam0.resolution'"),
    ("r.yaml", "image_width: 10\ndistortion_model: plumb_bob\n", r"r\.yaml: missing field 'camera_matrix'"),
    ("e.yaml", "a: [1, 2\n", r"e\.yaml: not valid YAML"),
    ("m.cameramodel", "{ 'lensmodel': 'LENSMODEL_OPENCV5' }\n", r"m\.cameramodel: not a readable mrcal"),
    ("nothere.yaml", None, r"nothere\.yaml: no such file"),
])
def test_unknown_layouts_say_what_is_missing(tmp_path, name, text, message):
    if text is not None:
        (tmp_path / name).write_text(text)
    with pytest.raises(InputError, match=message):
        load_any(tmp_path / name)


def test_load_camera_for_priors(tmp_path):
    d = _results()
    export(d, "opencv", tmp_path / "c.yaml")
    tof = load_camera(tmp_path / "c.yaml", "tof")
    assert tof.K.tolist() == d["cameras"]["tof"]["K"] and tof.image_size == (320, 240)
    # a single-camera file gives its camera whatever it is called
    rgb_file = tmp_path / "c_rgb.yaml"
    assert load_camera(rgb_file, "tof").fx == 600.5
    assert load_camera(EXAMPLES / "matlab_stereo.mat", "rgb").image_size == (1280, 960)
    (tmp_path / "k.yaml").write_text("K: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\nD: [0, 0, 0, 0]\n")
    with pytest.raises(InputError, match="no image size"):
        load_camera(tmp_path / "k.yaml")
    assert load_camera(tmp_path / "k.yaml", image_size=(640, 480)).image_size == (640, 480)


@pytest.mark.realdata
def test_bouguet_baseline_matches_source_md():
    """The shipped baseline holds the numbers SOURCE.md quotes for the real set."""
    import re

    from conftest import real_set

    text = (real_set("bouguet-calib-example") / "SOURCE.md").read_text()

    def nums(name: str) -> list[float]:
        m = re.search(rf"^- {name} = \[([^\]]*)\]", text, re.MULTILINE)
        assert m, name
        return [float(x) for x in m.group(1).split(",")]

    c = load_any(EXAMPLES / "bouguet_calib_results.m")["cameras"]["rgb"]
    assert [c["K"][0][0], c["K"][1][1]] == nums("fc")
    assert [c["K"][0][2], c["K"][1][2]] == nums("cc")
    assert c["dist"] == nums("kc")
    fc_err = re.search(r"^- fc = \[[^\]]*\] ± \[([^\]]*)\]", text, re.MULTILINE).group(1)
    np.testing.assert_allclose([3 * c["std"]["fx"], 3 * c["std"]["fy"]],
                               [float(x) for x in fc_err.split(",")], atol=5e-5)
    err = re.search(r"err = \[([^\]]*)\]", text).group(1)
    assert c["std_xy_px"] == [float(x) for x in err.split(",")]
