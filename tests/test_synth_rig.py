"""The N-camera synthetic rigs (robot, phone): determinism, layout, truth matching the images."""

from __future__ import annotations

import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.formats.results import read_json
from tofcal.geometry import R_from_rvec, project_points, rotation_angle_deg
from tofcal.synth import SynthConfig, synthesize
from tofcal.synth_rigs import RigSynthConfig, plan_views, rig_preset, synthesize_rig

# small sets: 6 views, the robot at half size; a 5 px border margin keeps the views that
# miss a camera on purpose placeable at that size (10 px at 640 px is 20 px at full size)
ROBOT = RigSynthConfig("robot", scale=0.5, synth=SynthConfig(n_views=6, seed=4, border_margin_px=5.0))


@pytest.fixture(scope="module")
def robot_sets(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("robot_a"), tmp_path_factory.mktemp("robot_b")
    return synthesize_rig(ROBOT, a), a, synthesize_rig(ROBOT, b), b


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def _camera_models(truth: dict) -> dict[str, CameraModel]:
    return {n: CameraModel.from_dict(c, name=n) for n, c in truth["cameras"].items()}


def _board_in(truth: dict, view: dict, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(R_cam_board, t_cam_board) of camera ``name`` in ``view`` from the truth file alone."""
    ref = truth["rig"]["reference"]
    ext = truth["cameras"][name]["extrinsics"]
    R_ref_cam, t_ref_cam = np.array(ext["R"]), np.array(ext["t_mm"])
    R, t = np.array(view[f"R_{ref}_board"]), np.array(view[f"t_{ref}_board_mm"])
    return R_ref_cam.T @ R, R_ref_cam.T @ (t - t_ref_cam)


def _ties(truth: dict) -> set[str]:
    """Cameras tied to the reference through shared views (directly or via other cameras)."""
    linked = {truth["rig"]["reference"]}
    grew = True
    while grew:
        grew = False
        for v in truth["views"]:
            if linked & set(v["visible"]) and not set(v["visible"]) <= linked:
                linked |= set(v["visible"])
                grew = True
    return linked


def test_robot_same_seed_same_bytes(robot_sets):
    truth_a, a, truth_b, b = robot_sets
    names = _files(a)
    assert names == _files(b)
    assert {n.split("/")[0] for n in names if n.endswith(".png")} == {"left", "right", "ir", "depth"}
    # every camera gets an image in every view, seen or not
    assert len([n for n in names if n.endswith(".png")]) == 4 * ROBOT.synth.n_views
    for n in names:
        if n != "truth.json":
            assert (a / n).read_bytes() == (b / n).read_bytes(), n
    ta, tb = read_json(a / "truth.json"), read_json(b / "truth.json")
    ta.pop("provenance"), tb.pop("provenance")
    assert ta == tb and truth_a["files"] == truth_b["files"]


def test_robot_rig_toml_declares_the_cameras(robot_sets):
    _, a, _, _ = robot_sets
    cfg = tomllib.loads((a / "rig.toml").read_text())
    assert Board.parse(cfg["board"]).spec == ROBOT.synth.board_obj.spec
    assert cfg["depth"] == {"unit_mm": 1.0, "kind": "z"}
    assert list(cfg["cameras"]) == ["left", "right", "tof"]
    assert [c["kind"] for c in cfg["cameras"].values()] == ["color", "color", "tof"]
    assert all(c["lens_model"] == "opencv5" for c in cfg["cameras"].values())


def test_robot_truth_v2(robot_sets):
    truth, a, _, _ = robot_sets
    d = read_json(a / "truth.json")
    assert d["schema"] == "tofcal.results" and d["schema_version"] == 2 and d["kind"] == "truth"
    assert d["rig"] == {"reference": "left", "cameras": ["left", "right", "tof"]}
    cams, ref = rig_preset("robot", scale=0.5)
    models = _camera_models(d)
    for name, cam in cams.items():
        c = d["cameras"][name]
        assert c["kind"] == cam.kind and models[name] == cam.model
        ext = c["extrinsics"]
        assert ext["to"] == "left" and set(ext) == {"to", "R", "t_mm", "rvec"}
        assert np.allclose(ext["R"], cam.R_ref_cam, atol=1e-15) and np.allclose(ext["t_mm"], cam.t_ref_cam_mm)
        assert np.allclose(R_from_rvec(ext["rvec"]), ext["R"], atol=1e-12)
    assert d["cameras"]["left"]["extrinsics"]["R"] == np.eye(3).tolist()
    assert d["cameras"]["left"]["extrinsics"]["t_mm"] == [0.0, 0.0, 0.0]
    # the geometry the brief asks for: right ~60 mm right of left, ToF ~40 mm below, < 1 deg
    t_right, t_tof = (np.array(d["cameras"][n]["extrinsics"]["t_mm"]) for n in ("right", "tof"))
    assert 55 < t_right[0] < 65 and np.linalg.norm(t_right[1:]) < 2
    assert 35 < t_tof[1] < 45 and np.hypot(t_tof[0], t_tof[2]) < 3
    for n in ("right", "tof"):
        assert 0.3 < rotation_angle_deg(np.array(d["cameras"][n]["extrinsics"]["R"]), np.eye(3)) < 1.0
    tof = d["cameras"]["tof"]
    assert tof["depth_kind"] == "z"
    assert tof["depth_model"]["kind"] == "scale_offset" and tof["depth_model"]["scale"] == 1.004
    assert tof["depth_model"]["offset_mm"] == -6.0 and len(tof["depth_model"]["valid_range_mm"]) == 2
    fov = 2 * np.degrees(np.arctan(np.array(tof["image_size"]) / 2 / np.diag(tof["K"])[:2]))
    assert 55 < fov[0] < 65 and 44 < fov[1] < 52
    assert RigSynthConfig.from_dict(d["synth"]) == ROBOT
    n_points = Board.from_dict(d["board"]).n_points
    for v in d["views"]:
        assert set(v) >= {"view", "R_left_board", "t_left_board_mm", "points_px", "visible"}
        assert v["visible"] and set(v["points_px"]) == set(v["visible"])
        for name, px in v["points_px"].items():
            assert np.array(px).shape == (n_points, 2)
    assert sorted(d["files"]) == sorted(n for n in _files(a) if n.endswith(".png"))


def test_robot_views_miss_cameras_but_tie_them_all(robot_sets):
    truth, _, _, _ = robot_sets
    visible = [set(v["visible"]) for v in truth["views"]]
    assert any(v == {"left"} for v in visible)  # right misses it
    assert any("right" in v and "left" not in v for v in visible)
    assert any({"left", "right"} <= v and "tof" not in v for v in visible)
    assert visible[0] == {"left", "right", "tof"}
    assert _ties(truth) == {"left", "right", "tof"}


def _square_centres(board: Board) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) centres of the checker squares next to inner corners, and whether each is black."""
    i, j = np.meshgrid(np.arange(-1, board.cols), np.arange(-1, board.rows))
    x, y = (i.ravel() + 0.5) * board.pitch_mm, (j.ravel() + 0.5) * board.pitch_mm
    return np.column_stack([x, y, np.zeros_like(x)]), board.is_black(x, y)


def _check_squares(truth: dict, root: Path) -> int:
    """For every view and camera that sees the board: black squares dark, white ones light,
    at the centres projected through the truth (its intrinsics, extrinsics and board pose)."""
    board = Board.from_dict(truth["board"])
    centres, black = _square_centres(board)
    models = _camera_models(truth)
    checked = 0
    for v in truth["views"]:
        for name in v["visible"]:
            kind = truth["cameras"][name]["kind"]
            img = cv2.imread(str(root / (name if kind == "color" else "ir") / f"{v['view']}.png"),
                             cv2.IMREAD_UNCHANGED).astype(float)
            if img.ndim == 3:
                img = img.mean(axis=2)
            R, t = _board_in(truth, v, name)
            px = np.rint(project_points(centres @ R.T + t, models[name])).astype(int)
            val = img[px[:, 1], px[:, 0]]
            med_dark, med_light = np.median(val[black]), np.median(val[~black])
            if kind == "color":
                assert np.max(val[black]) < np.min(val[~black]), (v["view"], name)
                assert med_dark < 0.3 * med_light, (v["view"], name, med_dark, med_light)
            else:  # small, blurred, noisy IR squares (2-6 px): classify by the midpoint (a
                # board off by one square would score ~0, a random placement ~0.5)
                right = (val < (med_dark + med_light) / 2) == black
                assert np.mean(right) > 0.8 and med_dark < 0.75 * med_light, (v["view"], name)
            checked += 1
    return checked


def test_robot_truth_is_where_the_board_is_rendered(robot_sets):
    truth, a, _, _ = robot_sets
    assert _check_squares(truth, a) == sum(len(v["visible"]) for v in truth["views"])


def test_robot_detected_corners_match_truth(robot_sets):
    from tofcal.detect.checkerboard import detect_checkerboard

    truth, a, _, _ = robot_sets
    board = Board.from_dict(truth["board"])
    done = set()
    for v in truth["views"]:
        for name in ("left", "right"):
            if name in v["visible"] and name not in done:
                img = cv2.imread(str(a / name / f"{v['view']}.png"))
                det = detect_checkerboard(img, board, camera="rgb")
                assert det.found, det.error
                err = np.linalg.norm(det.points_px - np.array(v["points_px"][name]), axis=1)
                assert np.median(err) < 0.2 and err.max() < 0.5, (name, np.median(err), err.max())
                done.add(name)
    assert done == {"left", "right"}


def test_plans_spread_the_special_views():
    cams, ref = rig_preset("robot")
    plans = plan_views("robot", cams, ref, 20)
    roles = [p.role for p in plans]
    assert roles[0] == "all" and roles.count("all") == 14
    assert {r for r in roles if r != "all"} == {"left_not_right", "right_not_left", "colour_not_tof"}
    assert [p.role for p in plan_views("robot", cams, ref, 1)] == ["all"]
    assert plan_views("pair", *rig_preset("pair"), 5) == [plans[0].__class__("rgb", ("rgb", "tof"))] * 5


def test_pair_goes_through_synthesize_unchanged(tmp_path):
    cfg = SynthConfig(n_views=1, rgb_size=(320, 240), tof_size=(160, 120), seed=2)
    a, b = tmp_path / "a", tmp_path / "b"
    ta, tb = synthesize(cfg, a), synthesize_rig(RigSynthConfig("pair", synth=cfg), b)
    assert _files(a) == _files(b) == ["depth/0000.png", "ir/0000.png", "rgb/0000.png", "rig.toml", "truth.json"]
    for n in _files(a)[:-1]:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n
    ta.pop("provenance"), tb.pop("provenance")
    assert ta == tb and ta["schema_version"] == 1 and "rig" not in ta


def test_bad_rig_and_scale():
    from tofcal.errors import InputError

    with pytest.raises(InputError, match="unknown rig 'tripod'"):
        RigSynthConfig("tripod")
    with pytest.raises(InputError, match="at least 32x32"):
        rig_preset("robot", scale=0.1)
    with pytest.raises(InputError, match="--scale applies to the robot and phone"):
        RigSynthConfig("pair", scale=0.5)


def test_cli_rig_options(run_cli, tmp_path):
    code, _, stderr = run_cli("synth", tmp_path / "x", "--rig", "tripod")
    assert code == 2 and len(stderr.strip().splitlines()) == 1 and "--rig" in stderr and "robot" in stderr
    code, _, stderr = run_cli("synth", tmp_path / "x", "--rig", "robot", "--rgb-size", "640x480")
    assert code == 2 and "pair only" in stderr and len(stderr.strip().splitlines()) == 1
    code, _, stderr = run_cli("synth", tmp_path / "x", "--scale", "0.5")
    assert code == 2 and "robot and phone only" in stderr
    assert not (tmp_path / "x").exists()
    out = tmp_path / "set"
    code, stdout, stderr = run_cli("synth", out, "--rig", "robot", "--scale", "0.5", "--views", "2",
                                   "--no-noise", "--seed", "1")
    assert code == 0, stderr
    assert "2 views rendered" in stdout and "1 views miss a camera" in stdout
    for sub in ("left", "right", "ir", "depth"):
        assert f"Wrote {out / sub}" in stderr
    assert read_json(out / "truth.json")["synth"]["rig"] == "robot"
    code, _, stderr = run_cli("synth", tmp_path / "y", "--rig", "robot", "--border-margin", "-1")
    assert code == 1 and "border margin" in stderr and len(stderr.strip().splitlines()) == 1


# the phone at 0.2: main 800x600, wide 400x300, ToF 128x96; a 2 px border margin (10 px
# would be 8 % of the ToF's width at this size)
PHONE = RigSynthConfig("phone", scale=0.2, synth=SynthConfig(n_views=6, seed=5, border_margin_px=2.0))


@pytest.fixture(scope="module")
def phone_sets(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("phone_a"), tmp_path_factory.mktemp("phone_b")
    return synthesize_rig(PHONE, a), a, synthesize_rig(PHONE, b), b


def test_phone_same_seed_same_bytes_and_layout(phone_sets):
    truth_a, a, truth_b, b = phone_sets
    names = _files(a)
    assert names == _files(b)
    assert {n.split("/")[0] for n in names if n.endswith(".png")} == {"main", "wide", "ir", "depth"}
    assert len([n for n in names if n.endswith(".png")]) == 4 * PHONE.synth.n_views
    for n in names:
        if n != "truth.json":
            assert (a / n).read_bytes() == (b / n).read_bytes(), n
    ta, tb = read_json(a / "truth.json"), read_json(b / "truth.json")
    ta.pop("provenance"), tb.pop("provenance")
    assert ta == tb
    cfg = tomllib.loads((a / "rig.toml").read_text())
    assert list(cfg["cameras"]) == ["main", "wide", "tof"]
    assert {n: (c["kind"], c["lens_model"]) for n, c in cfg["cameras"].items()} == {
        "main": ("color", "opencv5"), "wide": ("color", "fisheye"), "tof": ("tof", "opencv5")}
    assert cv2.imread(str(a / "main" / "0000.png")).shape == (600, 800, 3)
    assert cv2.imread(str(a / "wide" / "0000.png")).shape == (300, 400, 3)
    assert cv2.imread(str(a / "ir" / "0000.png"), cv2.IMREAD_UNCHANGED).shape == (96, 128)


def test_phone_cameras(phone_sets):
    from tofcal.geometry import undistort_pixels

    truth, _, _, _ = phone_sets
    assert truth["schema_version"] == 2 and truth["rig"] == {"reference": "main", "cameras": ["main", "wide", "tof"]}
    models = _camera_models(truth)
    wide = models["wide"]
    assert wide.lens_model == "fisheye" and len(wide.dist) == 4
    assert truth["cameras"]["wide"]["dist"] == [0.05, -0.01, 0.004, -0.001]
    # horizontal fields of view through each true model: the ray angles of the edge pixels
    fov = {}
    for name, m in models.items():
        edge = np.array([[-0.5, m.cy], [m.width - 0.5, m.cy]])
        xy = undistort_pixels(edge, m)
        fov[name] = float(np.degrees(np.arctan(abs(xy[0, 0])) + np.arctan(abs(xy[1, 0]))))
    assert 115 < fov["wide"] < 125 and 60 < fov["main"] < 70 and 80 < fov["tof"] < 90, fov
    # the full-size main camera is 4000x3000, the scaled one keeps its field of view
    full = rig_preset("phone")[0]
    assert full["main"].model.image_size == (4000, 3000) and full["tof"].model.image_size == (640, 480)
    assert models["main"].fx == pytest.approx(full["main"].model.fx * 0.2)
    centres = {n: np.array(c["extrinsics"]["t_mm"]) for n, c in truth["cameras"].items()}
    for a_ in centres:
        for b_ in centres:
            if a_ < b_:
                assert 10 < np.linalg.norm(centres[a_] - centres[b_]) < 25, (a_, b_)


def test_phone_views_the_main_camera_misses(phone_sets):
    truth, _, _, _ = phone_sets
    visible = [set(v["visible"]) for v in truth["views"]]
    assert all(visible)
    missed = [v for v in visible if "main" not in v]
    assert missed and all(v & {"wide", "tof"} for v in missed)
    assert any(v == {"wide"} or "wide" in v for v in missed)
    assert _ties(truth) == {"main", "wide", "tof"}
    # the main camera still has its image of such a view (the scene without the whole board)
    v = next(v for v in truth["views"] if "main" not in v["visible"])
    assert f"main/{v['view']}.png" in truth["files"]


def test_phone_truth_is_where_the_board_is_rendered(phone_sets):
    truth, a, _, _ = phone_sets
    assert _check_squares(truth, a) == sum(len(v["visible"]) for v in truth["views"])


def test_phone_detected_corners_match_truth(phone_sets):
    from tofcal.detect.checkerboard import detect_checkerboard

    truth, a, _, _ = phone_sets
    board = Board.from_dict(truth["board"])
    v = next(v for v in truth["views"] if "main" in v["visible"])
    det = detect_checkerboard(cv2.imread(str(a / "main" / f"{v['view']}.png")), board, camera="rgb")
    assert det.found, det.error
    err = np.linalg.norm(det.points_px - np.array(v["points_px"]["main"]), axis=1)
    assert np.median(err) < 0.2 and err.max() < 0.5, (np.median(err), err.max())
