"""tofcal validate: transfer errors on views a calibration never saw (tofcal.check.validate)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.check.validate import folds, holdout_views, merge, validate_points
from tofcal.geometry import R_from_rvec

sys.path.insert(0, str(Path(__file__).parent))
from stereo_sim import make_ideal  # noqa: E402

BOARD = Board.parse("checkerboard:9x6:40")
SIGMA_RGB, SIGMA_TOF, SIGMA_DEPTH = 0.02, 0.12, 3.0


def _calib(rig, R=None, *, v1=False) -> dict:
    """A results dict of the true rig (v2 per-camera extrinsics, or the v1 layout)."""
    R = rig.R_rgb_tof if R is None else R
    rgb, tof = rig.rgb.to_dict(), rig.tof.to_dict()
    dm = {"kind": "scale_offset", "scale": float(rig.depth_params[0]), "offset_mm": float(rig.depth_params[1])}
    if v1:
        return {"schema": "tofcal.results", "schema_version": 1, "kind": "stereo", "cameras": {"rgb": rgb, "tof": tof},
                "extrinsics": {"tof_to_rgb": {"R": R.tolist(), "t_mm": rig.t_rgb_tof_mm.tolist()}},
                "depth_model": dm, "depth_kind": rig.depth_kind}
    rgb.update(kind="color", extrinsics={"to": "rgb", "R": np.eye(3).tolist(), "t_mm": [0.0, 0.0, 0.0]})
    tof.update(kind="tof", extrinsics={"to": "rgb", "R": R.tolist(), "t_mm": rig.t_rgb_tof_mm.tolist()},
               depth_model=dm, depth_kind=rig.depth_kind)
    return {"schema": "tofcal.results", "schema_version": 2, "kind": "rig",
            "rig": {"reference": "rgb", "cameras": ["rgb", "tof"]}, "cameras": {"rgb": rgb, "tof": tof}}


def _observations(views):
    pts = {v.view: {"rgb": (v.rgb_ids, v.rgb_px), "tof": (v.tof_ids, v.tof_px)} for v in views}
    depth = {v.view: {"tof": v.depth_mm} for v in views}
    return pts, depth


@pytest.fixture(scope="module")
def ideal():
    return make_ideal(BOARD, n_views=20, seed=3, sigma_rgb=SIGMA_RGB, sigma_tof=SIGMA_TOF, sigma_depth=SIGMA_DEPTH)


@pytest.mark.parametrize("v1", [False, True], ids=["v2", "v1"])
def test_true_calibration_validates_within_noise(ideal, v1):
    views, rig = ideal
    pts, depth = _observations(views)
    res = validate_points(_calib(rig, v1=v1), BOARD, pts, depth_maps=depth)
    fwd, back = res.summary("rgb", "tof"), res.summary("tof", "rgb")
    assert fwd["n_views"] == back["n_views"] == 20
    # rgb -> tof: the pose from 54 RGB corners (0.02 px at f 1100) moves the ToF points by
    # ~0.02 * 262/1100 = 0.005 px, so the 2-D error is the ToF corner noise alone:
    # rms = sqrt(2) * 0.12 = 0.170 px; 2160 coordinates give the rms to 1.5 % (1 sigma): +-10 %
    expect = np.sqrt(2) * SIGMA_TOF
    assert fwd["rms_px"] == pytest.approx(expect, rel=0.10)
    # tof -> rgb: the ToF PnP pose error predicts each point with mean squared error
    # 6 sigma^2 / N (trace of the hat matrix = 6 pose parameters over N = 54 points, 2-D),
    # scaled to RGB px by (f_rgb / f_tof)^2 = (1100 / 262)^2, plus the RGB noise:
    # sqrt(2 * 0.02^2 + 17.6 * 6 * 0.12^2 / 54) = 0.170 px; the scaling is approximate (the
    # cameras' distortion and baseline), so +-35 %
    expect_back = np.sqrt(2 * SIGMA_RGB ** 2 + (1100 / 262) ** 2 * 6 * SIGMA_TOF ** 2 / 54)
    assert back["rms_px"] == pytest.approx(expect_back, rel=0.35)
    # depth: corrected measured - plane depth has the sensor noise x the scale 1.008:
    # median |res| = 0.6745 * 3.024 mm = 2.04 mm; ~40k samples pin the median to < 1 %: +-7 %;
    # bias: sigma / sqrt(n) ~ 0.02 mm and the RGB pose's depth error ~ 0.01 mm: |bias| < 0.1
    d = res.depth_summary("rgb", "tof")
    assert d["median_abs_mm"] == pytest.approx(0.6745 * SIGMA_DEPTH * rig.depth_params[0], rel=0.07)
    assert abs(d["bias_mm"]) < 0.1
    assert not res.in_sample and {r["view"] for r in res.transfer_views} == set(pts)


def test_perturbed_extrinsic_is_detected(ideal):
    views, rig = ideal
    pts, _ = _observations(views)
    good = validate_points(_calib(rig), BOARD, pts)
    # 0.3 deg more rotation about the ToF y axis moves every ToF point by f_tof * 0.3 deg
    # = 262 * 0.005236 = 1.37 px (up to ~1.5 px off-axis, (1 + x^2) f), on top of the
    # 0.17 px noise: rms between 1.2 and 1.8 px, several times the correct calibration's
    bad_R = rig.R_rgb_tof @ R_from_rvec(np.radians([0.0, 0.3, 0.0]))
    bad = validate_points(_calib(rig, bad_R), BOARD, pts)
    g, b = good.summary("rgb", "tof")["rms_px"], bad.summary("rgb", "tof")["rms_px"]
    assert 1.2 < b < 1.8 and b > 5 * g
    assert bad.summary("tof", "rgb")["rms_px"] > 3 * good.summary("tof", "rgb")["rms_px"]


def test_a_flipped_corner_order_is_paired(ideal):
    """A view whose ToF grid came labelled turned by 180 deg (the symmetric-board case of
    kinect2-alberttjc) is compared corner to corner, not as a 180-degree error."""
    from tofcal.solve.rig import rotated_ids

    views, rig = ideal
    pts, depth = _observations(views)
    first = next(iter(pts))
    ids, px = pts[first]["tof"]
    pts[first]["tof"] = (rotated_ids(np.asarray(ids), BOARD.cols, BOARD.rows, 2), px)
    res = validate_points(_calib(rig), BOARD, pts)
    row = next(r for r in res.transfer_views if r["view"] == first and r["src"] == "rgb")
    assert row["relabelled"] == 180 and row["rms_px"] < 0.5


def test_holdout_and_folds_are_deterministic_and_cover():
    stems = [f"{i:04d}" for i in range(40)]
    h = holdout_views(stems, 5)
    assert h == holdout_views(stems, 5) and len(h) == 5 and len(set(h)) == 5
    assert h[0] != stems[0] and h[-1] != stems[-1]  # spread, not the first five
    f = folds(stems, 4)
    assert sorted(s for x in f for s in x) == sorted(stems) and all(len(x) == 10 for x in f)


def test_merge_pools_the_folds(ideal):
    views, rig = ideal
    pts, _ = _observations(views)
    stems = list(pts)
    parts = [validate_points(_calib(rig), BOARD, {s: pts[s] for s in f}) for f in folds(stems, 2)]
    whole = validate_points(_calib(rig), BOARD, pts)
    m = merge(parts)
    assert m.summary("rgb", "tof")["n_points"] == whole.summary("rgb", "tof")["n_points"]
    assert m.summary("rgb", "tof")["rms_px"] == pytest.approx(whole.summary("rgb", "tof")["rms_px"], rel=1e-9)


# --- the command, on a small rendered set ------------------------------------------------------
@pytest.fixture(scope="module")
def synth_set(tmp_path_factory):
    from tofcal.cli import main

    root = tmp_path_factory.mktemp("val") / "set"
    assert main(["-q", "synth", str(root), "--views", "10", "--rgb-size", "640x480", "--tof-size", "160x120",
                 "--seed", "1"]) == 0
    det = root.parent / "det.json"
    assert main(["-q", "detect", str(root), "-o", str(det), "-j", "1"]) == 0
    return root, det


def test_validate_cli_truth_and_report(synth_set, run_cli, tmp_path):
    root, det = synth_set
    out = tmp_path / "val.json"
    code, stdout, err = run_cli("validate", root / "truth.json", root, "--detections", det, "--json", "-o", out)
    assert code == 0, err
    d = json.loads(stdout)
    assert d == json.loads(out.read_text())
    fwd = next(s for s in d["transfer"] if s["src"] == "rgb")
    # rendered corners: the IR detector's noise at 160x120 is ~0.1 px per axis (the synth
    # goals); an error of the truth itself would show as pixels, not tenths
    assert fwd["n_views"] == 10 and fwd["median_view_rms_px"] < 0.5
    assert "does not list the images" in err  # truth.json says nothing about which views it saw
    # the report shows it
    calib = tmp_path / "c.json"
    code, _, err = run_cli("calibrate", "stereo", root, "--detections", det, "-o", calib, "--no-self-checks")
    assert code == 0, err
    code, _, err = run_cli("report", calib, "--validation", out, "-o", tmp_path / "rep")
    assert code == 0, err
    assert "Validation on views the solve never saw" in (tmp_path / "rep" / "report.html").read_text()


def test_validate_refuses_a_set_the_calibration_used(synth_set, run_cli, tmp_path):
    root, det = synth_set
    calib = tmp_path / "c.json"
    assert run_cli("calibrate", "stereo", root, "--detections", det, "-o", calib, "--no-self-checks")[0] == 0
    code, _, err = run_cli("validate", calib, root, "--detections", det)
    assert code == 1 and "used every view" in err and "--holdout" in err
    code, out, err = run_cli("validate", calib, root, "--detections", det, "--all-views", "--json")
    assert code == 0 and json.loads(out)["in_sample"] is True


def test_calibrate_holdout_stores_the_validation_and_strict_passes_a_clean_set(synth_set, run_cli, tmp_path):
    root, det = synth_set
    calib = tmp_path / "c.json"
    code, out, err = run_cli("calibrate", "stereo", root, "--detections", det, "-o", calib, "--holdout", "3",
                             "--strict")
    assert code == 0, err  # rendered data the model fits: no self-check fires
    d = json.loads(calib.read_text())
    v = d["validation"]
    assert v["method"] == "holdout 3" and len(v["views"]) == 3 and not v["in_sample"]
    assert set(v["views"]) == set(d["solve"]["held_out"])
    assert all(r["view"] not in v["views"] for r in d["cameras"]["rgb"]["per_view"] if not r["excluded"])
    assert "held-out (holdout 3) rgb -> tof" in err
    assert d["checks"]["passed"] is True and d["checks"]["findings"] == []


def test_strict_exits_3_when_a_self_check_fires(synth_set, run_cli, tmp_path):
    """The rendered ToF reports z depth; calibrating it as radial is the wrong model: the
    z-vs-radial check names it, the file is written with it, --strict exits 3."""
    root, det = synth_set
    calib = tmp_path / "c.json"
    code, _, err = run_cli("calibrate", "stereo", root, "--detections", det, "-o", calib, "--depth-kind", "radial",
                           "--depth-samples", "100", "--strict")
    assert code == 3, err
    d = json.loads(calib.read_text())
    kinds = [f for f in d["checks"]["findings"] if f["check"] == "depth_kind"]
    assert kinds and kinds[0]["chosen"] == "radial"
    assert kinds[0]["median_abs_mm"]["z"] < kinds[0]["median_abs_mm"]["radial"]
    assert any("depth kind radial fits worse than z" in w for w in d["solve"]["warnings"])
    assert "self-check" in err


def test_depth_model_auto_chooses_by_held_out_error(synth_set, run_cli, tmp_path):
    """Every registered model cross-validated; the choice and the held-out numbers behind it
    are in the file (the simplest model whose held-out errors, paired over the views, are
    within one standard error of the best's)."""
    from tofcal.depth_model import REGISTRY

    root, det = synth_set
    calib = tmp_path / "c.json"
    code, _, err = run_cli("calibrate", "stereo", root, "--detections", det, "-o", calib, "--depth-model", "auto",
                           "--folds", "2", "--no-self-checks")
    assert code == 0, err
    d = json.loads(calib.read_text())
    sel = d["depth_model_selection"]
    assert set(sel["models"]) == set(REGISTRY) and d["depth_model"]["kind"] == sel["chosen"]
    m = sel["models"]
    assert m[sel["best"]]["vs_best_log_ratio"] == 0.0
    assert sel["best"] == min(m, key=lambda k: m[k]["heldout_log_error"])
    ch = m[sel["chosen"]]
    g = sel["min_gain"]
    assert ch["vs_best_log_ratio"] <= max(ch["vs_best_se"], g) + 1e-12
    assert all(v["n_params"] >= ch["n_params"] for v in m.values() if v["vs_best_log_ratio"] <= max(v["vs_best_se"], g))
    # rendered noise 3 mm per pixel (synth): any of these models predicts held-out depth to
    # about its median |noise| 0.67 * 3 = 2 mm; a broken selection would show as more
    assert ch["heldout_depth_median_abs_mm"] < 3.0
    assert "--depth-model auto: chose" in err


def test_n_camera_rig_every_pair():
    """A three-camera rig (two colour + ToF, schema v2 kind rig): transfer for every ordered
    pair, colour -> colour included, and depth from each colour camera's pose."""
    from rig_sim import make_ideal_rig, robot_rig

    cams = robot_rig()
    views, rig = make_ideal_rig(BOARD, cams, n_views=8, seed=2)
    d = {"schema": "tofcal.results", "schema_version": 2, "kind": "rig",
         "rig": {"reference": cams[0].name, "cameras": [c.name for c in cams]}, "cameras": {}}
    for c in cams:
        b = c.model.to_dict()
        b.update(kind=c.kind, extrinsics={"to": cams[0].name, "R": c.R_ref_cam.tolist(), "t_mm": c.t_ref_cam_mm.tolist()})
        if c.kind == "tof":
            b.update(depth_model={"kind": "scale_offset", "scale": c.depth_params[0], "offset_mm": c.depth_params[1]},
                     depth_kind=c.depth_kind)
        d["cameras"][c.name] = b
    pts = {v.view: dict(v.points) for v in views}
    depth = {v.view: {k: m for k, m in v.depth.items()} for v in views}
    res = validate_points(d, BOARD, pts, depth_maps=depth)
    names = [c.name for c in cams]
    pairs = {(s["src"], s["dst"]) for s in res.transfer}
    both = {(a, b) for a in names for b in names if a != b
            and any(a in p and b in p for p in pts.values())}
    assert pairs == both and len(pairs) == 6
    # true extrinsics: as in the two-camera test, 2-D rms^2 = 2 sigma_dst^2 (the destination's
    # corner noise) + (f_dst / f_src)^2 6 sigma_src^2 / N (the source's PnP pose error, N = 54
    # corners); approximate scaling (baselines, distortion): +-35 %
    by = {c.name: c for c in cams}
    for s in res.transfer:
        a, b = by[s["src"]], by[s["dst"]]
        expect = np.sqrt(2 * b.sigma_px ** 2 + (b.model.fx / a.model.fx) ** 2 * 6 * a.sigma_px ** 2 / BOARD.n_points)
        assert s["rms_px"] == pytest.approx(expect, rel=0.35), s
    tof = next(c for c in cams if c.kind == "tof")
    dsrc = {s["src"] for s in res.depth if s["tof"] == tof.name}
    assert dsrc == set(names)
    for s in res.depth:
        # the rendered depth noise: median |res| = 0.6745 sigma x scale, +-10 %
        assert s["median_abs_mm"] == pytest.approx(0.6745 * tof.sigma_depth_mm * tof.depth_params[0], rel=0.1)
