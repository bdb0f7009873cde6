"""capture-check on a rig of named cameras: every camera checked, shared views, fisheye poses."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.check import board_pose, guessed_camera
from tofcal.detect import Detection
from tofcal.geometry import transform

BOARD = Board.parse("checkerboard:9x6:40")
# the phone rig's ultra-wide at a fifth of its size: Kannala-Brandt, about 125 deg wide
FISHEYE = CameraModel((400, 300), 182.5, 182.4, 200.3, 149.6, (0.05, -0.01, 0.004, -0.001),
                      lens_model="fisheye")


def board_at(rx_deg, ry_deg, rz_deg, centre):
    """R_cam_board, t_cam_board_mm with the board centre at ``centre`` (camera frame, mm)."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [rx_deg, ry_deg, rz_deg], degrees=True).as_matrix()
    return R, np.asarray(centre, float) - R @ np.array([*BOARD.centre_mm, 0.0])


# ---------------------------------------------------------------------------------------
# fisheye poses
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("rx, ry, centre", [(30, 0, (0, 0, 600)), (0, 30, (500, 100, 500)),
                                            (20, -25, (-400, -250, 450))])
def test_board_pose_of_a_fisheye_uses_the_lens_model(rx, ry, centre):
    """Boards up to 46 deg off axis in a fisheye: PnP on the undistorted coordinates gets the
    true distance and tilts (cv2.solvePnP with the 4 fisheye coefficients read as OpenCV's
    k1 k2 p1 p2 is 2-16 % off in distance and up to 27 deg off in tilt here)."""
    R, t = board_at(rx, ry, 10, centre)
    pts = FISHEYE.project(transform(R, t, BOARD.object_points()))
    det = Detection("v", "wide", True, FISHEYE.image_size, np.arange(BOARD.n_points), pts)
    p = board_pose(det, BOARD, FISHEYE)
    n = R[:, 2]
    assert p["distance_mm"] == pytest.approx(np.linalg.norm(centre), rel=1e-6)
    assert p["tilt_x_deg"] == pytest.approx(math.degrees(math.atan2(-n[1], n[2])), abs=1e-4)
    assert p["tilt_y_deg"] == pytest.approx(math.degrees(math.atan2(n[0], n[2])), abs=1e-4)
    assert np.allclose(p["R_cam_board"], R, atol=1e-6)


def test_guessed_fisheye_is_equidistant_and_close():
    g = guessed_camera((400, 300), lens_model="fisheye")
    assert g.lens_model == "fisheye" and g.dist == (0.0, 0.0, 0.0, 0.0)
    assert g.fx == pytest.approx(400 / (2 * math.radians(60)))
    assert guessed_camera((400, 300)).lens_model == "opencv5"
    # the guess (f 191 px against the true 182.5 px, no distortion) keeps a board 46 deg off
    # axis within 5 % in distance and 6 deg in tilt; a pinhole guess is far off on both
    R, t = board_at(20, -25, 10, (-400, -250, 450))
    det = Detection("v", "wide", True, FISHEYE.image_size, np.arange(BOARD.n_points),
                    FISHEYE.project(transform(R, t, BOARD.object_points())))
    true_dist, true_tilt = np.linalg.norm([-400, -250, 450]), math.degrees(math.acos(R[2, 2]))
    p = board_pose(det, BOARD, g)
    assert p["distance_mm"] == pytest.approx(true_dist, rel=0.05)
    assert p["tilt_deg"] == pytest.approx(true_tilt, abs=6.0)
    pin = board_pose(det, BOARD, guessed_camera((400, 300)))
    assert abs(pin["distance_mm"] / true_dist - 1) > 0.3 and abs(pin["tilt_deg"] - true_tilt) > 15


# ---------------------------------------------------------------------------------------
# per-camera issue codes
# ---------------------------------------------------------------------------------------
def test_issue_codes_name_the_camera():
    from tofcal.check.run import _short
    from tofcal.check.view import issue_text, split_code, stream_code

    assert stream_code("rgb", "rgb_blurry") == "rgb_blurry" and stream_code("ir", "ir_dark") == "ir_dark"
    assert stream_code("left", "rgb_blurry") == "left_blurry"
    assert stream_code("t2.ir", "ir_saturated_image") == "t2.ir_saturated_image"
    assert stream_code("t2.ir", "holes_disagree") == "t2.ir_holes_disagree"
    assert issue_text("left_not_found") == "board not found in left"
    assert issue_text("wide_blurry") == "wide blurry (wide edge transitions)"
    assert issue_text("t2.depth_not_flat").startswith("t2: depth on the board is not a plane")
    assert split_code("t2.ir_saturated_image") == ("t2.ir", "ir_saturated_image")
    assert split_code("t2.ir_saturated") == ("t2.ir", "ir_saturated")
    assert split_code("left_cam_clipped") == ("left_cam", "rgb_clipped")
    assert split_code("duplicate") is None
    assert [_short(c) for c in ("rgb_blurry", "left_blurry", "t2.ir_dark", "t2.ir_holes_disagree")] == \
        ["rgb-blur", "left-blur", "t2.ir-dark", "t2.ir!=depth"]


# ---------------------------------------------------------------------------------------
# the rig summary on constructed rows
# ---------------------------------------------------------------------------------------
def _rows(found: dict[str, list[int]], n: int):
    """Rows of n views where camera stream s found the board in the views found[s]."""
    from tofcal.check import ViewCheck

    rows = []
    for i in range(n):
        r = ViewCheck(view=f"{i:04d}")
        r.figures = {"pose": {}, "ros": {}}
        for s, views in found.items():
            r.files[s], r.sizes[s] = f"{s}/{i:04d}.png", None
            r.found[s] = i in views
            if i not in views:
                r.add(f"{s}_not_found", level="INFO")
        rows.append(r)
    return rows


def test_rig_summary_counts_each_camera_and_the_views_they_share():
    from tofcal.capture import CameraSpec
    from tofcal.check import CheckThresholds, summarize

    rig = [CameraSpec(n, "color", {"image": n}) for n in ("a", "b", "c", "d")]
    th = CheckThresholds(pairs_fail=2, pairs_warn=4)
    # a, b see views 0-5; c, d views 6-11: two groups that share no view
    rows = _rows({"a": range(6), "b": range(6), "c": range(6, 12), "d": range(6, 12)}, 12)
    s = summarize(rows, cameras=("a", "b", "c", "d"), board_kind="checkerboard", thresholds=th, rig=rig)
    assert {n: s["cameras"][n]["n_usable"] for n in "abcd"} == {"a": 6, "b": 6, "c": 6, "d": 6}
    assert s["cameras"]["a"]["not_found_views"] == [f"{i:04d}" for i in range(6, 12)]
    assert s["shared"]["a"] == {"a": 6, "b": 6, "c": 0, "d": 0}
    assert s["groups"] == [["a", "b"], ["c", "d"]]
    codes = [a["code"] for a in s["advice"]]
    assert codes == ["rig_split"] and s["verdict"] == "WARN"
    assert "a, b | c, d" in s["advice"][0]["message"]
    # the not-found views are no advice of their own (a rig's cameras miss views by design)
    assert not any("not found" in a["message"] for a in s["advice"])
    # d sees only views 9-11 and shares two of them: too few views, and not tied in
    rows = _rows({"a": range(12), "b": range(12), "c": range(12), "d": (10, 11)}, 12)
    s = summarize(rows, cameras=("a", "b", "c", "d"), board_kind="checkerboard", thresholds=th, rig=rig)
    by = {a["code"]: a for a in s["advice"]}
    assert set(by) == {"few_views_d", "shared_views_d"}
    assert by["few_views_d"]["message"] == "camera d: only 2 usable views; 4 or more recommended"
    assert by["shared_views_d"]["camera"] == "d"
    assert by["shared_views_d"]["message"].startswith(
        "camera d shares only 2 usable views with the other cameras (a 2, b 2, c 2)")
    rows = _rows({"a": range(12), "b": range(12), "c": range(12), "d": (11,)}, 12)
    s = summarize(rows, cameras=("a", "b", "c", "d"), board_kind="checkerboard", thresholds=th, rig=rig)
    assert {a["code"]: a["level"] for a in s["advice"]} == {"too_few_views_d": "FAIL", "shared_views_d": "WARN"}


def test_rig_near_duplicates_are_per_camera():
    """View 0003 repeats 0001's pose: a duplicate for a, which saw both; b never saw 0001,
    so for b (and the set) 0003 is still a distinct view."""
    from tofcal.capture import CameraSpec
    from tofcal.check import CheckThresholds, summarize

    rig = [CameraSpec("a", "color", {"image": "a"}), CameraSpec("b", "color", {"image": "b"})]
    rows = _rows({"a": range(6), "b": range(2, 6)}, 6)
    for r in rows:
        i = int(r.view)
        for s, seen in (("a", range(6)), ("b", range(2, 6))):
            if i in seen:
                k = 1 if (s == "a" and i == 3) else i
                R, t = board_at(5.0 * k, -4.0 * k, 0, (30.0 * k, 0, 600 + 50 * k))
                centre = R @ np.array([*BOARD.centre_mm, 0.0]) + t
                r.figures["pose"][s] = {"R_cam_board": R, "centre_mm": centre,
                                        "distance_mm": float(np.linalg.norm(centre))}
    s = summarize(rows, cameras=("a", "b"), board_kind="checkerboard", thresholds=CheckThresholds(), rig=rig)
    assert s["cameras"]["a"]["duplicates"] == {"0003": "0001"} and s["cameras"]["a"]["n_distinct"] == 5
    assert s["cameras"]["b"]["duplicates"] == {} and s["cameras"]["b"]["n_distinct"] == 4
    assert s["duplicates"] == {"0003": "0001"} and rows[3].has("duplicate")
    assert (s["n_usable"], s["n_distinct"]) == (6, 6)
    msgs = [a["message"] for a in s["advice"]]
    assert "camera a: only 5 usable views (1 more are near-duplicates); 15 or more recommended, " \
           "at least 11 needed" in msgs


# ---------------------------------------------------------------------------------------
# rendered rigs: robot (left, right, tof) and phone (main, wide fisheye, tof)
# ---------------------------------------------------------------------------------------
class Rendered:
    """A rendered rig set, its detections (also in a detections.json) and its report."""

    def __init__(self, root: Path, cache: Path):
        from tofcal.capture import load_capture_set
        from tofcal.check import run_check
        from tofcal.check.run import detections_for

        self.root, self.cache = root, cache
        self.truth = json.loads((root / "truth.json").read_text())
        cs = load_capture_set(root)
        self.board = Board.parse(cs.config.board)
        self.ds = detections_for(cs, self.board, cs.views, cache=cache, jobs=1, show_progress=False)
        self.report = run_check(cs, self.board, jobs=1, detection_set=self.ds)

    def visible(self, camera: str) -> set[str]:
        return {v["view"] for v in self.truth["views"] if camera in v["visible"]}


def render_rig(tmp_path_factory, rig: str, *, scale: float, margin: float, views: int, seed: int) -> Rendered:
    from tofcal.synth import SynthConfig
    from tofcal.synth_rigs import RigSynthConfig, synthesize_rig

    base = tmp_path_factory.mktemp(rig)
    cfg = RigSynthConfig(rig=rig, scale=scale, synth=SynthConfig(
        n_views=views, seed=seed, border_margin_px=margin, supersample=2, tof_supersample=4))
    synthesize_rig(cfg, base / "set")
    return Rendered(base / "set", base / "detections.json")


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    """4 views: 0001 is not seen by the ToF, 0003 not by the right camera (the ToF's 88x72
    IR shows the board in 0000 and 0002)."""
    return render_rig(tmp_path_factory, "robot", scale=0.5, margin=5.0, views=4, seed=0)


@pytest.fixture(scope="module")
def phone(tmp_path_factory):
    """3 views: 0002 is not seen by the main camera (the ToF's 128x96 IR shows the board in
    0000 and 0001)."""
    return render_rig(tmp_path_factory, "phone", scale=0.2, margin=2.0, views=3, seed=2)


STREAM = {"left": "left", "right": "right", "main": "main", "wide": "wide", "tof": "ir"}


def camera_line(text: str, name: str) -> list[str]:
    """The cells of a camera's line in the report's camera table."""
    line = next(ln for ln in text.splitlines() if re.match(rf"{name}\s+(color|tof)\s", ln))
    return line.split()


@pytest.mark.parametrize("which, names", [("robot", ("left", "right", "tof")), ("phone", ("main", "wide", "tof"))])
def test_every_camera_is_checked(which, names, request):
    from tofcal.check import format_report

    r = request.getfixturevalue(which)
    rep = r.report
    assert [c.name for c in rep.rig] == list(names)
    text = format_report(rep)
    head = next(ln for ln in text.splitlines() if ln.startswith("view "))
    for name in names:
        s = STREAM[name]
        found = [row.view for row in rep.rows if row.found.get(s)]
        per = rep.summary["cameras"][name]
        assert per["n_files"] == len(rep.rows) and per["n_found"] == len(found) == per["n_usable"]
        assert per["usable_views"] == found and found
        if name != "tof":  # colour detection at these sizes finds every board in view
            assert set(found) == r.visible(name)
            for row in rep.rows:
                f = row.figures[name]
                assert (f["sharpness_px"] is not None) == (row.view in found) or name == "wide"
                assert (row.figures["pose"].get(name) is not None) == (row.view in found)
            assert f"sh-{name}" in head.split() and f"clip0%-{name}" in head.split()
        cells = camera_line(text, name)
        assert cells[3:7] == [str(len(rep.rows)), str(len(found)), str(len(found)), str(per["n_distinct"])]
        assert f"{name} coverage " in text and per["coverage"]["fraction"] > 0
        assert per["tilt"]["camera"] == name
    assert head.split()[1:5] == [*names[:2], "ir", "ir-rng%"]
    # a camera that misses the board in a view is normal on a rig: no advice line for it
    assert "not found" not in text and all(i["level"] == "INFO" for row in rep.rows for i in row.issues
                                           if i["code"].endswith("_not_found"))
    # the pairs share exactly the views both found the board in
    for a in names:
        for b in names:
            both = [row for row in rep.rows if row.found.get(STREAM[a]) and row.found.get(STREAM[b])]
            assert rep.summary["shared"][a][b] == len(both)


def test_robot_poses_are_each_cameras_own(robot, tmp_path):
    """With the true intrinsics of every camera by name in rig.toml [priors.<name>], each
    camera's PnP distance is the truth's from its own optical centre."""
    from tofcal.check import run_check

    s = copy_set(robot.root, tmp_path / "r")
    with open(s / "rig.toml", "a") as f:
        f.write("".join(f'\n[priors.{n}]\nfile = "truth.json"\n' for n in ("left", "right", "tof")))
    rep = run_check(s, robot.board, jobs=1, detection_set=robot.ds)
    assert rep.priors == {n: f"rig.toml [priors.{n}]" for n in ("left", "right", "tof")}
    truth = robot.truth
    c_board = np.array([*robot.board.centre_mm, 0.0])
    n_checked = 0
    for row, tv in zip(rep.rows, truth["views"]):
        centre_left = np.asarray(tv["R_left_board"]) @ c_board + tv["t_left_board_mm"]
        for name, stream in (("left", "left"), ("right", "right"), ("tof", "ir")):
            ext = truth["cameras"][name]["extrinsics"]
            centre = np.asarray(ext["R"]).T @ (centre_left - ext["t_mm"])
            p = row.figures["pose"].get(stream)
            if p is not None:
                assert p["intrinsics"] == "prior"
                assert p["distance_mm"] == pytest.approx(np.linalg.norm(centre), rel=0.004), (row.view, name)
                n_checked += 1
    assert n_checked >= 8


def test_phone_fisheye_poses_use_the_lens_model_and_priors_by_name(phone, tmp_path):
    """The fisheye's pose: guessed as an equidistant fisheye by default; with its true
    intrinsics from rig.toml [priors.wide], the truth's distance and tilt."""
    from tofcal.check import run_check

    rep, truth = phone.report, phone.truth
    assert rep.priors["wide"].startswith("guessed: equidistant fisheye")
    ext = truth["cameras"]["wide"]["extrinsics"]
    R_ref_wide, t_ref_wide = np.asarray(ext["R"]), np.asarray(ext["t_mm"])
    c_board = np.array([*phone.board.centre_mm, 0.0])

    def wide_truth(tv):
        R = R_ref_wide.T @ np.asarray(tv["R_main_board"])
        centre = R_ref_wide.T @ (np.asarray(tv["R_main_board"]) @ c_board + tv["t_main_board_mm"] - t_ref_wide)
        return np.linalg.norm(centre), math.degrees(math.acos(R[2, 2]))

    for row, tv in zip(rep.rows, truth["views"]):
        p = row.figures["pose"]["wide"]
        assert p["intrinsics"] == "guessed" and p["focal_px"] == pytest.approx(400 / (2 * math.radians(60)))
        dist, tilt = wide_truth(tv)
        assert p["distance_mm"] == pytest.approx(dist, rel=0.1) and p["tilt_deg"] == pytest.approx(tilt, abs=8)
    s = copy_set(phone.root, tmp_path / "p")
    with open(s / "rig.toml", "a") as f:
        f.write('\n[priors.wide]\nfile = "truth.json"\n')
    rep2 = run_check(s, phone.board, jobs=1, detection_set=phone.ds)
    assert rep2.priors["wide"] == "rig.toml [priors.wide]" and rep2.priors["main"].startswith("guessed")
    for row, tv in zip(rep2.rows, truth["views"]):
        p = row.figures["pose"]["wide"]
        dist, tilt = wide_truth(tv)
        assert p["intrinsics"] == "prior"
        assert p["distance_mm"] == pytest.approx(dist, rel=0.01) and p["tilt_deg"] == pytest.approx(tilt, abs=0.5)
        if row.found["main"]:
            assert row.figures["pose"]["main"]["intrinsics"] == "guessed"


def copy_set(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_a_camera_that_sees_too_few_views_is_named(robot, tmp_path):
    """Delete the right camera's images but two: its own view count and its ties to the
    others are WARNs naming it; the missing files are no per-view error."""
    from tofcal.check import format_report, resolve_thresholds, run_check
    s = copy_set(robot.root, tmp_path / "r")
    keep = robot.report.summary["cameras"]["right"]["usable_views"][:2]
    for p in (s / "right").iterdir():
        if p.stem not in keep:
            p.unlink()
    rep = run_check(s, robot.board, jobs=1, detection_set=robot.ds,
                    thresholds=resolve_thresholds(overrides=["pairs_fail=2", "pairs_warn=4"]))
    out = format_report(rep)
    d = rep.to_dict()
    by = {a["code"]: a for a in d["summary"]["advice"]}
    assert by["few_views_right"]["message"] == "camera right: only 2 usable views; 4 or more recommended"
    assert by["shared_views_right"]["level"] == "WARN" and by["shared_views_right"]["camera"] == "right"
    assert by["shared_views_right"]["message"].startswith("camera right shares only 2 usable views with the "
                                                          "other cameras (left 2, tof ")
    assert "few_views_left" not in by and "shared_views_left" not in by
    assert "missing_file" not in by and "loading" not in by
    assert "WARN: camera right: only 2 usable views; 4 or more recommended" in out
    assert "WARN: camera right shares only 2 usable views" in out
    per = d["summary"]["cameras"]["right"]
    assert per["n_files"] == 2 and per["n_usable"] == 2 and len(per["missing_views"]) == len(d["views"]) - 2
    assert camera_line(out, "right")[3:6] == ["2", "2", "2"]
    assert all(i["level"] == "INFO" for r in rep.rows for i in r.issues if i["code"] == "missing_file")


def test_cli_json_holds_every_camera(robot, tmp_path, run_cli):
    from tofcal.detect.stage import DetectionSet

    js = tmp_path / "cc.json"
    code, out, err = run_cli("capture-check", robot.root, "-j", "1", "--detections", robot.cache, "--json", js)
    assert code == 3 and "verdict: FAIL" in out
    d = json.loads(js.read_text())
    assert [c["name"] for c in d["rig"]] == ["left", "right", "tof"]
    assert d["cameras"] == ["left", "right", "ir", "depth"]
    assert set(d["priors"]) == {"left", "right", "tof"}
    for name in ("left", "right", "tof"):
        per = d["summary"]["cameras"][name]
        assert per == json.loads(json.dumps(robot.report.to_dict()["summary"]["cameras"][name]))
    for v, row in zip(d["views"], robot.report.rows):
        assert set(v["found"]) == {"left", "right", "ir", "depth"}
        assert v["found"] == row.found
        for name in ("left", "right"):
            if row.found[name]:
                assert v["figures"][name]["clipped_high_board"] is not None
    # every named stream was detected and is in the shared cache
    ds = DetectionSet.load(robot.cache)
    assert {dt.camera for dt in ds.detections} == {"left", "right", "ir"}
    # --rgb-prior is the reference camera's (the file's camera of its name)
    code, out, err = run_cli("capture-check", robot.root, "-j", "1", "--detections", robot.cache,
                             "--json", js, "--force", "--rgb-prior", robot.root / "truth.json")
    d = json.loads(js.read_text())
    assert d["priors"]["left"].endswith("truth.json") and d["priors"]["right"].startswith("guessed")
    v = next(v for v in d["views"] if v["found"]["left"])
    assert v["figures"]["pose"]["left"]["focal_px"] == pytest.approx(457.1)


def test_second_tof_camera_has_its_own_streams(robot, tmp_path):
    """A second ToF camera (here a copy of the first) gets its own columns, figures and
    counts; the streams are tof.ir / tof.depth and t2.ir / t2.depth."""
    from tofcal.check import format_report, run_check

    s = copy_set(robot.root, tmp_path / "t2")
    for stream in ("ir", "depth"):  # two ToF cameras: <name>_ir/, <name>_depth/ by default
        shutil.copytree(s / stream, s / f"t2_{stream}")
        (s / stream).rename(s / f"tof_{stream}")
    with open(s / "rig.toml", "a") as f:
        f.write('\n[cameras.t2]\nkind = "tof"\n')

    class Dets:  # the first ToF camera's detections stand for the copy's
        def get(self, view, camera):
            return robot.ds.get(view, "ir" if camera in ("t2.ir", "tof.ir") else camera)

    rep = run_check(s, robot.board, jobs=1, detection_set=Dets())
    # with two ToF cameras, every ToF stream is named after its camera
    assert rep.cameras == ("left", "right", "tof.ir", "tof.depth", "t2.ir", "t2.depth")
    for row, old in zip(rep.rows, robot.report.rows):
        assert row.found["t2.ir"] == row.found["tof.ir"] == old.found["ir"]
        assert row.figures["t2.ir"] == row.figures["tof.ir"]
        depth = {**old.figures["depth"], "region_from": row.figures["tof.depth"]["region_from"]}
        assert row.figures["t2.depth"] == {**depth, "region_from": "t2.ir" if old.found["ir"] else None}
        assert row.figures["tof.depth"] == {**depth, "region_from": "tof.ir" if old.found["ir"] else None}
        assert [i["code"].replace("t2.", "") for i in row.issues if i["code"].startswith("t2.")] == \
            [i["code"].replace("tof.", "") for i in row.issues if i["code"].startswith("tof.")]
    per = rep.summary["cameras"]
    assert per["t2"]["n_usable"] == per["tof"]["n_usable"] == robot.report.summary["cameras"]["tof"]["n_usable"]
    assert rep.summary["shared"]["tof"]["t2"] == per["tof"]["n_usable"]
    text = format_report(rep)
    head = next(ln for ln in text.splitlines() if ln.startswith("view ")).split()
    assert {"tof.ir", "t2.ir", "ir-rng%-t2", "ir-rng%-tof", "d-valid%-t2"} <= set(head)
    assert camera_line(text, "t2")[:2] == ["t2", "tof"]


# ---------------------------------------------------------------------------------------
# the default layout is reported as before
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pair_set(tmp_path_factory):
    from tofcal.synth import SynthConfig, synthesize

    out = tmp_path_factory.mktemp("pair") / "set"
    synthesize(SynthConfig(n_views=2, seed=0, rgb_size=(480, 360), tof_size=(240, 180), supersample=2,
                           tof_supersample=2), out)
    return out


def test_default_layout_report_is_unchanged(pair_set, tmp_path, run_cli):
    js = tmp_path / "cc.json"
    code, out, err = run_cli("capture-check", pair_set, "-j", "1", "--json", js)
    lines = out.splitlines()
    assert code == 3 and lines[-1] == "verdict: FAIL"
    assert lines[0].endswith("cameras rgb, ir, depth")
    assert lines[2].split() == ["view", "rgb", "ir", "ir-rng%", "con-raw", "con-enh", "sat%", "nosig%", "sh-ir",
                                "sh-rgb", "clip0%", "clip255%", "d-valid%", "plane-mm", "inl%", "dist-mm",
                                "tilt-x", "tilt-y", "notes"]
    assert "views 2, usable 2, distinct 2" in lines
    assert any(ln.startswith("RGB coverage ") for ln in lines) and any(ln.startswith("ToF coverage ") for ln in lines)
    assert any(ln.startswith("tilt (RGB): max ") for ln in lines)
    assert "FAIL: only 2 usable pairs; 15 or more recommended, at least 11 needed" in lines
    assert not any(re.match(r"(camera|rgb|tof)\s+(kind|color|tof)\s", ln) for ln in lines)
    d = json.loads(js.read_text())
    assert "rig" not in d and d["cameras"] == ["rgb", "ir", "depth"] and set(d["priors"]) == {"rgb", "ir"}
    assert set(d["summary"]) == {"n_views", "size", "duplicates", "n_usable", "n_distinct", "usable_views",
                                 "coverage", "ros", "tilt", "distance", "verdict", "advice"}
    assert set(d["summary"]["coverage"]) == {"rgb", "ir"} and d["summary"]["tilt"]["camera"] == "rgb"
    assert all(set(a) == {"level", "code", "message", "views"} for a in d["summary"]["advice"])
    # a stem missing from one folder is still an unpaired WARN here (a pair needs both)
    s = tmp_path / "mixed"
    shutil.copytree(pair_set, s)
    (s / "depth" / "0001.png").unlink()
    code, out, err = run_cli("capture-check", s, "-j", "1")
    assert "WARN: view 0001: no depth/ file for this stem (unpaired)" in out
