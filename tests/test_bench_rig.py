"""bench/rig.py's baselines recover a known rig from its true corner projections (no
rendering, no detector): the unit and frame conversions of cv2.calibrateMultiview's and
mrcal's results (metres, X_cam = R X_ref + t) into the v2 layout compare_rig_to_truth reads."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _robot_observations(n_views: int, *, noise_px: float, seed: int = 0):
    """RigObservations of the robot rig made of the true projections (+ Gaussian noise) and
    the truth dict (schema v2) of the same poses."""
    from tofcal.synth import SynthConfig, sample_rig_poses
    from tofcal.synth_rigs import RigSynthConfig, plan_views, rig_truth_dict

    from bench.rig import RigObservations

    cfg = RigSynthConfig(rig="robot", synth=SynthConfig(n_views=n_views, seed=seed))
    cameras, ref = cfg.cameras()
    poses = sample_rig_poses(cfg.synth, cameras, plan_views("robot", cameras, ref, n_views))
    truth = rig_truth_dict(cfg, cameras, ref, poses)
    rng = np.random.default_rng(seed)
    points = {c: {} for c in cameras}
    for v in truth["views"]:
        for c, p in v["points_px"].items():
            points[c][v["view"]] = np.asarray(p, float) + rng.normal(0.0, noise_px, (len(p), 2))
    obs = RigObservations(reference=ref, cameras=list(cameras), kinds={c: k.kind for c, k in cameras.items()},
                          lens_models={c: k.model.lens_model for c, k in cameras.items()},
                          sizes={c: tuple(k.model.image_size) for c, k in cameras.items()},
                          views=[v["view"] for v in truth["views"] if v["points_px"]], points=points)
    return obs, truth, cfg.synth.board_obj


@pytest.fixture(scope="module")
def robot():
    return _robot_observations(12, noise_px=0.001)


@pytest.mark.parametrize("method", ["opencv_multiview", "mrcal"])
def test_baselines_recover_the_robot_rig_from_true_corners(robot, method):
    from tofcal.report.truth_rig import compare_rig_to_truth

    from bench.rig import solve_mrcal, solve_opencv_multiview

    obs, truth, board = robot
    assert obs.counts()["tof"] < len(obs.views)  # some views miss a camera: the mask is used
    r = (solve_opencv_multiview if method == "opencv_multiview" else solve_mrcal)(obs, board)
    assert r["ok"], r.get("error")
    cmp = compare_rig_to_truth(r["calib"], truth)
    assert cmp["missing"] == []
    right, tof = cmp["cameras"]["right"], cmp["cameras"]["tof"]
    # 0.001 px of noise: a wrong unit, direction or reference frame would be off by
    # millimetres and degrees; the noise moves the solution by a few micrometres
    assert right["t_err_mm"] < 0.05 and right["r_err_deg"] < 0.002, right
    assert tof["t_err_mm"] < 0.1 and tof["r_err_deg"] < 0.01, tof
    for c in ("left", "right", "tof"):
        assert abs(cmp["cameras"][c]["fx_pct"]) < 0.01 and cmp["cameras"][c]["pp_px"] < 0.05
    assert r["calib"]["cameras"]["left"]["extrinsics"]["t_mm"] == [0.0, 0.0, 0.0]


def test_a_solver_that_cannot_run_is_a_row_with_its_error(robot):
    from bench.rig import RigObservations, solve_mrcal, solve_opencv_multiview

    obs, _, board = robot
    empty = RigObservations(reference=obs.reference, cameras=obs.cameras, kinds=obs.kinds,
                            lens_models=obs.lens_models, sizes=obs.sizes, views=obs.views[:1],
                            points={c: {} for c in obs.cameras})
    for fn in (solve_opencv_multiview, solve_mrcal):
        r = fn(empty, board)
        assert r["ok"] is False and r["error"] and r["time_s"] >= 0


def test_camera_errors_table_values():
    from bench.rig import camera_errors

    got = camera_errors({"fx_pct": -0.02, "fy_pct": 0.03, "cx_px": 0.1, "cy_px": -0.2, "pp_px": 0.22,
                         "t_err_mm": 0.4, "r_err_deg": 0.01, "proj_max_px": 0.3, "depth_err_mm": 2.0},
                        {"depth_model": {"estimated": False}})
    assert got["f_err_pct"] == pytest.approx(0.03) and got["cy_px"] == pytest.approx(0.2)
    assert "depth_err_mm" not in got  # a depth model that was not estimated is not scored
    got = camera_errors({"fx_pct": 0, "fy_pct": 0, "cx_px": 0, "cy_px": 0, "depth_err_mm": 0.5},
                        {"depth_model": {"estimated": True}})
    assert got["depth_err_mm"] == 0.5 and "t_err_mm" not in got


def test_a_cached_rig_set_is_reused_and_checked_when_the_rendering_code_changed(tmp_path):
    import cv2

    from bench.rig import _MARKER, ensure_rig_sets, rig_config, rig_set_dir, rig_set_name

    c = rig_config("robot", seed=3, n_views=2, scale=0.3,
                   synth={"supersample": 1, "tof_supersample": 1, "border_margin_px": 2.0})
    root = tmp_path / "cache"
    got = ensure_rig_sets([c], root=root, jobs=1)
    assert got["rendered"] == {rig_set_name(c): 2}
    folder = rig_set_dir(c, root=root)
    assert (folder / "truth.json").is_file() and (folder / "left" / "0001.png").is_file()
    assert ensure_rig_sets([c], root=root, jobs=1)["rendered"] == {}  # cached
    (folder / _MARKER).write_text("older-code\n")  # as if tofcal/synth_rigs.py had been edited
    got = ensure_rig_sets([c], root=root, jobs=1)
    assert got["rendered"] == {} and got["revalidated"][rig_set_name(c)].startswith("kept")
    (folder / _MARKER).write_text("older-code\n")
    img = cv2.imread(str(folder / "ir" / "0000.png"), cv2.IMREAD_UNCHANGED)
    img[0, 0] ^= 1  # the old code rendered a different pixel
    cv2.imwrite(str(folder / "ir" / "0000.png"), img)
    got = ensure_rig_sets([c], root=root, jobs=1)
    assert got["rendered"] == {rig_set_name(c): 2}
    assert got["revalidated"][rig_set_name(c)] == "rendered again: ir/0000.png differs"
