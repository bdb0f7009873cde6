"""The N-camera joint solve (tofcal.solve.rig) on ideal synthetic rigs (tests/rig_sim.py):
true projections plus Gaussian noise of known sigma, cameras that miss views, ToF depth maps
with a depth-model error. Tolerances are multiples of the solve's own standard errors (the
noise is known, so those are honest) or of the injected noise."""

from __future__ import annotations

import numpy as np
import pytest

from rig_sim import make_ideal_rig, phone_rig, robot_rig
from stereo_sim import jacobian_error, make_ideal
from tofcal.board import Board
from tofcal.errors import InputError, SolveError
from tofcal.geometry import rotation_angle_deg
from tofcal.solve import _rig_problem as P
from tofcal.depth_model import get_model, max_abs_error
from tofcal.solve.rig import RigCamera, RigOptions, RigView, calibrate_rig

BOARD = Board.parse("checkerboard:9x6:40")


def _ext_err(res, rig, name):
    c = rig.cam(name)
    return (float(np.linalg.norm(res.t_ref_cam_mm[name] - c.t_ref_cam_mm)),
            rotation_angle_deg(res.R_ref_cam[name], c.R_ref_cam))


@pytest.fixture(scope="module")
def robot():
    views, rig = make_ideal_rig(BOARD, robot_rig(), n_views=20, seed=0, spread=(0.3, 0.25))
    res = calibrate_rig(views, BOARD, rig.rig_cameras())
    return views, rig, res


def test_jacobian_of_three_cameras_matches_central_differences():
    """Reprojection of a colour reference, a fisheye camera and a ToF camera, and the ToF's
    depth rows (radial, quadratic depth model): the analytic Jacobian of every free
    parameter (intrinsics, extrinsics, depth model, poses) against central differences."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    model = get_model("scale_offset_quadratic")
    V, M = 3, 8
    R_v = Rotation.from_rotvec(rng.normal(size=(V, 3)) * 0.2).as_matrix()
    t_v = rng.normal(size=(V, 3)) * 50 + [0, 0, 900]
    X = np.c_[rng.uniform(0, 300, (M * V, 2)), np.zeros(M * V)]
    vi = np.repeat(np.arange(V), M)
    intr = [np.r_[1000, 1001, 640, 480, 0.1, -0.2, 1e-3, -2e-3, 0.05], np.r_[380, 381, 400, 300, 0.05, -0.01, 4e-3, -1e-3],
            np.r_[250, 251, 160, 120, -0.1, 0.1, 1e-3, 2e-3, -0.02]]
    R_c = np.stack([np.eye(3), Rotation.from_rotvec([0.01, -0.02, 0.03]).as_matrix(),
                    Rotation.from_rotvec([-0.02, 0.01, 0.01]).as_matrix()])
    t_c = np.array([[0, 0, 0], [-12.0, 0.5, 0.3], [50.0, -3, 2]])
    st = P.State(intr, R_c, t_c, [np.zeros(0), np.zeros(0), np.r_[1.01, 12.0, 0.5]], R_v, t_v)
    reproj = [P.Reproj(X, rng.normal(size=(M * V, 2)) * s + c, vi) for s, c in ((100, 500), (80, 350), (50, 150))]
    depth = P.DepthObs(rng.uniform(50, 250, (M * V, 2)), rng.uniform(800, 1000, M * V), vi, "radial", model)
    data = P.Data(["main", "wide", "tof"], ["opencv5", "fisheye", "opencv5"], reproj, [None, None, depth])
    names = [[str(i) for i in range(len(a))] for a in intr]
    lay = P.Layout.build(cameras=data.cameras, intr_free=[np.ones(len(a), bool) for a in intr], intr_names=names,
                         ext_free=[False, True, True], dm_free=[np.zeros(0, bool)] * 2 + [np.ones(3, bool)],
                         dm_names=[[], [], list(model.param_names)], n_views=V)
    w = {"main": 2.0, "wide": 2.5, "tof": 3.0, "tof.depth": 0.5}
    assert jacobian_error(P, st, data, lay, w) < 1e-5
    assert lay.n == 9 + 8 + 9 + 6 + 6 + 3 + 6 * V  # the reference's extrinsics are not parameters


def test_robot_rig_recovers_the_truth_within_its_standard_errors(robot):
    views, rig, res = robot
    assert set(res.cameras) == {"left", "right", "tof"} and res.reference == "left"
    missed = [s for s in rig.seen if len(s) < 3]
    assert missed, "the simulated views should include some a camera misses"
    assert len(res.views) == len(views)
    for name in ("right", "tof"):
        t_err, r_err = _ext_err(res, rig, name)
        t_std = np.linalg.norm(res.ext_std[name]["t_mm"])
        r_std = np.degrees(np.linalg.norm(res.ext_std[name]["rotation_rad"]))
        assert t_err < 4 * t_std and r_err < 4 * r_std, (name, t_err, t_std, r_err, r_std)
    for c in rig.cameras:
        m, s = res.cameras[c.name], res.std[c.name]
        for k in ("fx", "fy", "cx", "cy"):
            assert abs(getattr(m, k) - getattr(c.model, k)) < 4 * s[k], (c.name, k)
        # the noise the simulator injected is what the solve estimated (weights = 1 / sigma)
        assert res.sigmas[c.name] == pytest.approx(c.sigma_px, rel=0.12), c.name
    tof = rig.cam("tof")
    assert res.sigmas["tof.depth"] == pytest.approx(tof.sigma_depth_mm, rel=0.1)
    m = get_model("scale_offset")
    fit = res.depth["tof"]
    assert max_abs_error(fit.model, fit.params, m, np.array(tof.depth_params), lo_mm=550, hi_mm=1100) < 1.0


def test_robot_rig_meets_the_issue_goals(robot):
    """Issue 12 on ideal detections: the colour pair within 0.3 mm / 0.02 deg, the ToF within
    1 mm / 0.03 deg, colour f within 0.03 %, ToF f within 0.1 %."""
    _, rig, res = robot
    t, r = _ext_err(res, rig, "right")
    assert t < 0.3 and r < 0.02, (t, r)
    t, r = _ext_err(res, rig, "tof")
    assert t < 1.0 and r < 0.03, (t, r)
    for name, lim in (("left", 0.03), ("right", 0.03), ("tof", 0.1)):
        c = rig.cam(name)
        assert 100 * abs(res.cameras[name].fx / c.model.fx - 1) < lim, name


def test_two_cameras_are_the_stereo_solve():
    """calibrate_stereo is calibrate_rig with cameras rgb + tof: the same numbers."""
    from tofcal.solve.stereo import calibrate_stereo

    views, _ = make_ideal(BOARD, n_views=10, seed=2)
    st = calibrate_stereo(views, BOARD, rgb_size=(1280, 960), tof_size=(320, 240))
    views, _ = make_ideal(BOARD, n_views=10, seed=2)
    from tofcal.solve.stereo import _rig_view

    cams = [RigCamera("rgb", "color", (1280, 960)), RigCamera("tof", "tof", (320, 240))]
    rg = calibrate_rig([_rig_view(v) for v in views], BOARD, cams)
    np.testing.assert_array_equal(rg.t_ref_cam_mm["tof"], st.t_rgb_tof_mm)
    np.testing.assert_array_equal(rg.depth["tof"].params, st.depth_params)
    assert rg.cameras["tof"] == st.tof and rg.cameras["rgb"] == st.rgb


def test_wide_camera_tied_in_through_views_the_main_camera_never_sees():
    """Phone: a fisheye ultra-wide sees board positions far off the main camera's field, and
    the ToF shares views with the wide camera; every view any camera saw is used, the
    fisheye model recovers the wide camera (projection error below 0.5 px over its image)."""
    from tofcal.geometry import pixel_grid, undistort_pixels

    views, rig = make_ideal_rig(BOARD, phone_rig(), n_views=24, seed=1, spread=[(0.12, 0.1), (0.7, 0.55)],
                                z_range=(500, 900))
    only_wide = [i for i, s in enumerate(rig.seen) if "main" not in s]
    assert len(only_wide) >= 3, rig.seen
    res = calibrate_rig(views, BOARD, rig.rig_cameras())
    assert len(res.views) == len(views)
    assert all(views[i].view in res.residuals["wide"] for i in only_wide if "wide" in rig.seen[i])
    t, r = _ext_err(res, rig, "wide")
    assert t < 4 * np.linalg.norm(res.ext_std["wide"]["t_mm"]), t
    # the wide camera's projection against the truth over the image it saw
    w_true, w_est = rig.cam("wide").model, res.cameras["wide"]
    pix = pixel_grid(*w_true.image_size)[::97]
    seen = np.concatenate([v.points["wide"][1] for v in views if "wide" in v.points])
    lo, hi = seen.min(axis=0), seen.max(axis=0)
    pix = pix[np.all((pix >= lo) & (pix <= hi), axis=1)]
    rays = np.column_stack([undistort_pixels(pix, w_true), np.ones(len(pix))])
    from tofcal.geometry import project_points

    diff = np.linalg.norm(project_points(rays, w_est) - pix, axis=1)
    assert diff.max() < 0.5, diff.max()


def test_camera_tied_only_through_another_camera():
    """A ToF that shares no view with the reference is placed through the camera it does
    share views with (the spanning tree), and still lands within its standard errors."""
    views, rig = make_ideal_rig(BOARD, robot_rig(), n_views=18, seed=4, spread=(0.3, 0.25))
    for v in views:  # the left camera never sees a view the ToF sees
        if "tof" in v.points and "left" in v.points and int(v.view) % 3:
            del v.points["left"]
        elif "tof" in v.points and "left" in v.points:
            del v.points["tof"]
            v.depth.pop("tof", None)
    assert not any("tof" in v.points and "left" in v.points for v in views)
    res = calibrate_rig(views, BOARD, rig.rig_cameras())
    assert ["right", "tof"] in res.info["tree"]
    t, r = _ext_err(res, rig, "tof")
    assert t < 4 * np.linalg.norm(res.ext_std["tof"]["t_mm"]) and r < 0.1, (t, r)


def test_rig_input_errors():
    views, rig = make_ideal_rig(BOARD, robot_rig(), n_views=8, seed=0, spread=(0.3, 0.25))
    with pytest.raises(InputError, match="reference camera 'middle' is not in the rig"):
        calibrate_rig(views, BOARD, rig.rig_cameras(), RigOptions(reference="middle"))
    with pytest.raises(InputError, match="unknown kind"):
        RigCamera("x", "lidar", (10, 10))
    with pytest.raises(InputError, match="unknown weight block 'depth'"):
        calibrate_rig(views, BOARD, rig.rig_cameras(), RigOptions(weights={"depth": 1.0}))
    for v in views:  # the right camera shares no view with the others
        if "right" in v.points and int(v.view) % 2 == 0:
            v.points = {"right": v.points["right"]}
            v.depth = {}
        else:
            v.points.pop("right", None)
    with pytest.raises(SolveError, match="camera right shares no view with the left camera"):
        calibrate_rig(views, BOARD, rig.rig_cameras())


def test_spanning_tree_ties_are_broken_the_same_way_every_run():
    """Equal shared-view counts: the tree (and so the start and the depth samples) must not
    depend on set iteration order (PYTHONHASHSEED); the camera nearer the reference, then
    the earlier camera, wins."""
    import subprocess
    import sys

    from tofcal.solve.rig import spanning_tree

    shared = {("a", "b"): 5, ("a", "c"): 5, ("b", "d"): 3, ("c", "d"): 3}
    assert spanning_tree(["a", "b", "c", "d"], "a", shared) == [("a", "b"), ("a", "c"), ("b", "d")]
    code = ("from tofcal.solve.rig import spanning_tree; print(spanning_tree(list('abcdefgh'), 'a', "
            "{(x, y): 2 for x in 'abcdefgh' for y in 'abcdefgh' if x < y}))")
    outs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={"PYTHONHASHSEED": str(h), "PATH": ""}).stdout for h in range(4)}
    assert len(outs) == 1, outs


def test_confidence_maps_weight_the_depth_samples():
    """Issue 15: a ToF camera's per-pixel confidence (noise sigma / c) weights its depth
    samples (and drops those below 0.5). Over seeds, the depth correction and the ToF pose
    come out at least as accurate as from the same depth without the maps, and the solve says
    it used them."""
    m = get_model("scale_offset")
    err = {True: [], False: []}
    for seed in range(3):
        views, rig = make_ideal_rig(BOARD, robot_rig(), n_views=12, seed=seed, spread=(0.3, 0.25),
                                    confidence=(0.15, 1.0))
        tof = rig.cam("tof")
        for use in (True, False):
            vs = views if use else [RigView(v.view, v.points, v.depth, v.depth_unit_mm) for v in views]
            res = calibrate_rig(vs, BOARD, rig.rig_cameras())
            fit = res.depth["tof"]
            assert any("weighted by their confidence maps" in w for w in res.warnings) == use
            err[use].append((max_abs_error(fit.model, fit.params, m, np.array(tof.depth_params), lo_mm=550, hi_mm=1100),
                             _ext_err(res, rig, "tof")[0], *fit.std))
    with_w, without = np.array(err[True]), np.array(err[False])
    rms = lambda a: np.sqrt(np.mean(a ** 2, axis=0))  # noqa: E731
    assert np.all(rms(with_w)[:2] <= rms(without)[:2]), (rms(with_w), rms(without))
    # and the information argument, seed-free: the weighted solve predicts smaller errors
    assert np.all(with_w[:, 2:] < without[:, 2:]), (with_w[:, 2:], without[:, 2:])
