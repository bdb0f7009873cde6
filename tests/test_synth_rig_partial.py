"""Partial views on the N-camera rigs (issue 18): the board partly outside the reference
camera's image, the other cameras seeing what they see; their truth, the CLI option, and a
rig calibration that uses them."""

from __future__ import annotations

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.errors import InputError
from tofcal.formats.results import read_json
from tofcal.geometry import project_points
from tofcal.synth import SynthConfig
from tofcal.synth_rigs import RigSynthConfig, plan_views, rig_preset, synthesize_rig

CHARUCO = "charuco:6x5:50:37:DICT_4X4_50"


def test_plan_views_puts_partial_views_last():
    cams, ref = rig_preset("robot")
    plans = plan_views("robot", cams, ref, 14, partial=4)
    assert [p.role for p in plans[10:]] == ["partial"] * 4
    assert all(p.anchor == ref and p.partial == (ref,) and not p.must_see for p in plans[10:])
    # the special views stay among the whole-board views, as for a set of 10
    assert [p.role for p in plans[:10]] == [p.role for p in plan_views("robot", cams, ref, 10)]
    assert plans[0].role == "all"
    assert plan_views("robot", cams, ref, 14) == plan_views("robot", cams, ref, 14, partial=0)
    with pytest.raises(InputError, match="partial views must be between 0 and the 3 views"):
        plan_views("robot", cams, ref, 3, partial=4)


@pytest.fixture(scope="module")
def robot_partial(tmp_path_factory):
    """The robot at half size, 6 views of a ChArUco board, the last 2 partial (no noise, light
    supersampling: the truth and the geometry are what is tested here)."""
    out = tmp_path_factory.mktemp("robot_partial")
    cfg = RigSynthConfig("robot", scale=0.5, synth=SynthConfig(
        board=CHARUCO, n_views=6, seed=3, partial_views=2, noise=False, supersample=2, tof_supersample=2,
        border_margin_px=5.0))
    return synthesize_rig(cfg, out), out


def test_rig_partial_views_truth(robot_partial):
    """The last views show the board a quarter to a half outside the reference (left) image:
    the truth lists, per camera, the ids its image shows, and they are the points the true
    projection puts inside the image."""
    truth, out = robot_partial
    b = Board.parse(CHARUCO)
    obj = b.object_points()
    views = truth["views"]
    assert [v["role"] == "partial" for v in views] == [False] * 4 + [True] * 2
    assert [v["partial"] for v in views] == [False] * 4 + [True] * 2
    for v in views:
        assert set(v["visible_ids"]) == {"left", "right", "tof"}
    for v in views[4:]:
        assert v["visible"] == [] and v["anchor"] == "left"
        ids = v["visible_ids"]["left"]
        assert 0 < len(ids) < b.n_points  # partly outside: some of the board, never all of it
        # the ids are those whose true projection lies inside the left image
        R, t = np.array(v["R_left_board"]), np.array(v["t_left_board_mm"])
        left = truth["cameras"]["left"]
        from tofcal.camera import CameraModel

        px = project_points(obj @ R.T + t, CameraModel.from_dict(left))
        w, h = left["image_size"]
        inside = np.flatnonzero((px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5)
                                & (px[:, 1] <= h - 0.5))
        assert ids == inside.tolist()
    for v in views[:4]:
        for name in v["visible"]:
            assert len(v["visible_ids"][name]) == b.n_points
    assert read_json(out / "truth.json")["synth"]["partial_views"] == 2


def test_cli_partial_views_on_rigs(run_cli, tmp_path):
    code, _, stderr = run_cli("synth", tmp_path / "x", "--rig", "robot", "--partial-views", "2")
    assert code == 2 and "must be seen whole" in stderr and len(stderr.strip().splitlines()) == 1
    code, _, stderr = run_cli("synth", tmp_path / "x", "--rig", "phone", "--board", CHARUCO, "--views", "3",
                              "--partial-views", "4")
    assert code == 2 and "between 0 and the 3 views" in stderr
    assert not (tmp_path / "x").exists()
