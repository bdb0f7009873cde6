"""The fisheye (Kannala-Brandt equidistant, cv2.fisheye) lens model: kernel, geometry, solve."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tofcal import projection as K

#: a 1280x960 camera with a 120 deg horizontal field of view: an equidistant lens maps 60 deg
#: to u - cx = fx theta_d(60 deg) = 1.096 fx = 640 px, so fx = 584 (370 = 640 / tan(60 deg)
#: is the pinhole focal length of that field of view)
FISH_INTR = np.array([584.0, 584.4, 641.3, 478.2, 0.05, -0.01, 0.004, -0.001])
OPENCV_INTR = np.array([900.0, 905.0, 320.0, 241.0,
                        -0.25, 0.1, 0.001, -0.002, -0.02, 0.05, -0.01, 0.003])


def _K(intr: np.ndarray) -> np.ndarray:
    return np.array([[intr[0], 0.0, intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]])


def _points_in_cone(n: int, max_deg: float, *, seed: int) -> np.ndarray:
    """(n, 3) camera-frame points (mm) up to ``max_deg`` off the optical axis, 0.3..2 m away,
    with a few on and next to the axis (where the fisheye terms are 0/0)."""
    rng = np.random.default_rng(seed)
    off = np.radians(rng.uniform(0.0, max_deg, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    z = rng.uniform(300.0, 2000.0, n)
    P = np.column_stack([np.tan(off) * np.cos(phi) * z, np.tan(off) * np.sin(phi) * z, z])
    P[:5] = [[0.0, 0.0, 500.0], [1e-9, -2e-9, 500.0], [0.02, -0.03, 500.0],
             [0.04, 0.01, 500.0], [0.1, 0.0, 500.0]]
    return P


def _numeric_jacobian(f, x, h):
    """Central differences of f (-> (M, 2)) w.r.t. x, as (M, 2, len(x))."""
    cols = []
    for k in range(len(x)):
        dx = np.zeros_like(x)
        dx[k] = h[k]
        cols.append((f(x + dx) - f(x - dx)) / (2 * h[k]))
    return np.stack(cols, axis=-1)


# Central differences with relative steps of 1e-6 are accurate to about 1e-10 relative
# (rounding 1e-16 / 1e-6, truncation 1e-12); a wrong derivative term is off by O(1).
FD_RTOL = 1e-6


# --- the kernel ---------------------------------------------------------------------------------

def test_fisheye_projection_matches_cv2_fisheye():
    P = _points_in_cone(2000, 60.0, seed=1)
    uv, _, _ = K.project(P, FISH_INTR, lens_model="fisheye")
    ref, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                       _K(FISH_INTR), FISH_INTR[4:])
    assert np.max(np.abs(uv - ref.reshape(-1, 2))) < 1e-9
    # the corner of the field of view: 60 deg off axis lands at the image edge
    edge = K.project(np.array([[np.tan(np.radians(60.0)), 0.0, 1.0]]), FISH_INTR,
                     lens_model="fisheye", jac=False)[0]
    assert 1270 < edge[0, 0] < 1290


def test_fisheye_project_jacobians_match_finite_differences():
    P = _points_in_cone(60, 60.0, seed=2)
    uv, dP, dI = K.project(P, FISH_INTR, lens_model="fisheye")
    assert dP.shape == (60, 2, 3) and dI.shape == (60, 2, 8)
    for m in range(len(P)):
        Jn = _numeric_jacobian(
            lambda p: K.project(p[None], FISH_INTR, jac=False, lens_model="fisheye")[0][0],
            P[m], np.full(3, 1e-6 * np.linalg.norm(P[m])))
        assert np.max(np.abs(Jn - dP[m])) < FD_RTOL * np.max(np.abs(dP[m])), m
    h = np.maximum(np.abs(FISH_INTR) * 1e-6, 1e-8)
    Jn = _numeric_jacobian(lambda x: K.project(P, x, jac=False, lens_model="fisheye")[0],
                           FISH_INTR, h)
    assert np.max(np.abs(Jn - dI) / np.maximum(np.abs(Jn).max(axis=(0, 1)), 1e-12)) < FD_RTOL


def test_fisheye_near_the_axis():
    """Below r = 1e-4 (normalized) the 0/0 terms use their series; on both sides of the switch
    the values and Jacobians equal the Taylor expansion (exact to r^6 ~ 1e-18 here):
    theta_d / r = 1 + s1 r^2 + s2 r^4, s1 = k1 - 1/3, s2 = k2 - k1 + 1/5."""
    k1, k2 = FISH_INTR[4:6]
    s1, s2 = k1 - 1 / 3, k2 - k1 + 0.2
    r = np.logspace(-8, -3, 41)
    xy = np.column_stack([r * 0.6, -r * 0.8])
    out, Jxy, Jk = K.distort_fisheye(xy, FISH_INTR[4:])
    s = 1 + s1 * r ** 2 + s2 * r ** 4
    assert np.max(np.abs(out - xy * s[:, None]) / r[:, None]) < 1e-15
    q = 2 * s1 + 4 * s2 * r ** 2  # s'(r) / r; its O(r^4) remainder times xy xy^T ~ 1e-18
    ref = s[:, None, None] * np.eye(2) + q[:, None, None] * xy[:, :, None] * xy[:, None, :]
    assert np.max(np.abs(Jxy - ref)) < 1e-15
    # d xyd / d k_j ~ xy r^(2 j + 2) to leading order
    lead = xy[:, :, None] * (r[:, None] ** (2 * np.arange(1, 5)))[:, None, :]
    assert np.max(np.abs(Jk / lead - 1)) < 1e-5
    # at the centre: the identity
    out0, J0, Jk0 = K.distort_fisheye(np.zeros((1, 2)), FISH_INTR[4:])
    assert np.all(out0 == 0) and np.array_equal(J0[0], np.eye(2)) and np.all(Jk0 == 0)


def test_fisheye_unproject_round_trip_and_cv2():
    P = _points_in_cone(2000, 60.0, seed=3)
    uv = K.project(P, FISH_INTR, lens_model="fisheye", jac=False)[0]
    xy = K.undistort(uv, FISH_INTR, lens_model="fisheye")
    assert np.max(np.abs(xy - P[:, :2] / P[:, 2:])) < 1e-12 * np.tan(np.radians(60.0))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    ref = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), _K(FISH_INTR), FISH_INTR[4:],
                                      criteria=crit).reshape(-1, 2)
    assert np.max(np.abs(xy - ref)) < 1e-10
    # unproject with xy known returns it unchanged
    assert np.array_equal(K.unproject(uv, FISH_INTR, lens_model="fisheye", jac=False, xy=xy)[0], xy)


def test_fisheye_unproject_jacobian_matches_finite_differences():
    P = _points_in_cone(80, 60.0, seed=4)
    uv = K.project(P, FISH_INTR, lens_model="fisheye", jac=False)[0]
    xy, dxy = K.unproject(uv, FISH_INTR, lens_model="fisheye")
    assert dxy.shape == (80, 2, 8)
    h = np.maximum(np.abs(FISH_INTR) * 1e-6, 1e-8)
    Jn = _numeric_jacobian(lambda x: K.unproject(uv, x, jac=False, lens_model="fisheye")[0],
                           FISH_INTR, h)
    assert np.max(np.abs(Jn - dxy) / np.maximum(np.abs(Jn).max(axis=(0, 1)), 1e-12)) < FD_RTOL


def test_fisheye_beyond_90_degrees_is_nan():
    # theta_d(90 deg) = 1.70 for these k: a pixel at normalized distance 2.5 has no ray
    intr = FISH_INTR.copy()
    uv = np.array([[intr[2] + 2.5 * intr[0], intr[3]], [intr[2] + 10.0, intr[3] - 5.0]])
    xy = K.undistort(uv, intr, lens_model="fisheye")
    assert np.all(np.isnan(xy[0])) and np.all(np.isfinite(xy[1]))


def test_lens_model_names():
    P = _points_in_cone(50, 30.0, seed=5)
    base = K.project(P, OPENCV_INTR)
    for name in ("opencv", "opencv5", "opencv8"):
        got = K.project(P, OPENCV_INTR, lens_model=name)
        assert all(np.array_equal(a, b) for a, b in zip(base, got))
    with pytest.raises(ValueError, match="unknown lens model 'kb8'"):
        K.project(P, FISH_INTR, lens_model="kb8")
    with pytest.raises(ValueError, match="unknown lens model"):
        K.unproject(P[:, :2], FISH_INTR, lens_model="Fisheye")
    with pytest.raises(ValueError, match="takes 4 distortion coefficients"):
        K.project(P, OPENCV_INTR[:9], lens_model="fisheye")
    with pytest.raises(ValueError, match="takes 4 distortion coefficients"):
        K.undistort(P[:, :2], OPENCV_INTR[:9], lens_model="fisheye")


@pytest.mark.parametrize("nd", [5, 8])
def test_opencv_branch_unchanged(nd):
    """The default branch is still cv2.projectPoints (values and its analytic Jacobian)."""
    P = _points_in_cone(200, 35.0, seed=6)
    intr = OPENCV_INTR[:4 + nd]
    uv, dP, dI = K.project(P, intr)
    ref, Jcv = cv2.projectPoints(P, np.zeros(3), np.zeros(3), _K(intr), intr[4:])
    assert np.max(np.abs(uv - ref.reshape(-1, 2))) < 1e-9
    # cv2's columns: rvec, tvec, fx fy cx cy, dist; at a zero pose d uv / d tvec = d uv / d P
    Jcv = Jcv.reshape(-1, 2, 10 + nd)
    assert np.max(np.abs(dP - Jcv[:, :, 3:6])) < 1e-9 * np.abs(dP).max()
    assert np.max(np.abs(dI - Jcv[:, :, 6:])) < 1e-9 * np.abs(dI).max()
    xy, dxy = K.unproject(uv, intr)
    assert np.max(np.abs(xy - P[:, :2] / P[:, 2:])) < 1e-11
    h = np.maximum(np.abs(intr) * 1e-6, 1e-8)
    Jn = _numeric_jacobian(lambda x: K.unproject(uv, x, jac=False)[0], intr, h)
    assert np.max(np.abs(Jn - dxy) / np.maximum(np.abs(Jn).max(axis=(0, 1)), 1e-12)) < FD_RTOL


# --- board poses: the kernel single calibration uses for every lens model ---------------------

ROTATIONS = [[0.3, -0.2, 0.1], [0.0, 0.0, 0.0], [0.0, 3.1, 0.2], [-1.2, 0.4, 2.0]]


@pytest.mark.parametrize("lens_model", ["opencv5", "opencv8", "fisheye"])
def test_project_board_matches_cv2_values_and_jacobians(lens_model):
    """Values and every Jacobian column against cv2.projectPoints / cv2.fisheye.projectPoints
    (columns rvec, tvec, fx fy cx cy, dist; fisheye: f, c, k, om, T, alpha)."""
    rng = np.random.default_rng(7)
    P = np.column_stack([rng.uniform(-300, 300, (30, 2)), np.zeros(30)])
    intr = FISH_INTR if lens_model == "fisheye" else OPENCV_INTR[:9 if lens_model == "opencv5" else 12]
    for rv in ROTATIONS:
        rv, tv = np.array(rv), np.array([20.0, -10.0, 500.0 if lens_model == "fisheye" else 1200.0])
        uv, J_pose, J_intr = K.project_board(P, rv[None], tv[None], intr, lens_model=lens_model)
        if lens_model == "fisheye":
            ref, J = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), rv, tv, _K(intr), intr[4:])
            J = J.reshape(-1, 2, 15)
            J = np.concatenate([J[:, :, 8:14], J[:, :, :8]], axis=2)
        else:
            ref, J = cv2.projectPoints(P, rv, tv, _K(intr), intr[4:])
            J = J.reshape(-1, 2, J.shape[1])
        ours = np.concatenate([J_pose, J_intr], axis=2)
        assert np.max(np.abs(uv - ref.reshape(-1, 2))) < 1e-9
        scale = np.abs(J).max(axis=(0, 1))
        assert np.max(np.abs(ours - J) / np.maximum(scale, 1e-300)) < 1e-12, rv


def test_rodrigues_and_its_jacobian():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(8)
    v = np.vstack([rng.normal(size=(20, 3)), [[0.0, 0.0, 0.0]],
                   rng.normal(size=(6, 3)) * np.array([1e-9, 1e-6, 0.99e-4, 1.01e-4, 1e-3, 3.0])[:, None]])
    R, J = K.rodrigues(v)
    assert np.max(np.abs(R - Rotation.from_rotvec(v).as_matrix())) < 1e-15
    # d (R p) / d v = -skew(R p) J, against central differences; the small angles, where the
    # series applies (and cv2.Rodrigues's own Jacobian loses ~1e-10), included
    p = np.array([120.0, -80.0, 30.0])
    for k in range(len(v)):
        ana = -K.skew((R[k] @ p)[None])[0] @ J[k]
        num = np.stack([(K.rodrigues(v[k] + d)[0][0] @ p - K.rodrigues(v[k] - d)[0][0] @ p) / 2e-6
                        for d in np.eye(3) * 1e-6], axis=1)
        assert np.max(np.abs(ana - num)) < 1e-7 * np.linalg.norm(p), k
    # at small angles: J = I + skew(v) / 2 + O(|v|^2)
    small = np.linalg.norm(v, axis=1) < 2e-4
    assert np.max(np.abs(J[small] - np.eye(3) - K.skew(v[small]) / 2)) < 1e-8


def test_series_branches_match_the_exact_formulas(monkeypatch):
    """The Taylor series (used below 1e-4) against the exact formulas at 1e-2, where both are
    good to ~1e-12 (series truncation ~ x^6 or x^4 * x^2, rounding 1e-16 / x^2): a wrong
    series coefficient shows as ~1e-4."""
    x = np.array([0.6e-2, -0.8e-2])
    exact_fe = K.distort_fisheye(x[None], FISH_INTR[4:])
    exact_rot = K.rodrigues(np.r_[x, 0.3e-2][None])
    monkeypatch.setattr(K, "_FISHEYE_SERIES_R", 1.0)
    monkeypatch.setattr(K, "_RODRIGUES_SERIES_RAD", 1.0)
    series_fe = K.distort_fisheye(x[None], FISH_INTR[4:])
    series_rot = K.rodrigues(np.r_[x, 0.3e-2][None])
    for a, b in zip(exact_fe + exact_rot, series_fe + series_rot):
        assert np.max(np.abs(a - b)) < 1e-11 * max(1.0, np.abs(a).max())


# --- CameraModel and geometry --------------------------------------------------------------------

from tofcal.board import Board  # noqa: E402
from tofcal.camera import DIST_NAMES, CameraModel  # noqa: E402
from tofcal.errors import InputError  # noqa: E402
from tofcal.geometry import (R_from_rvec, points_from_depth, project_points,  # noqa: E402
                             rays_from_pixels, undistort_pixels)
from tofcal.solve.single import calibrate_single  # noqa: E402

FISH = CameraModel((1280, 960), *FISH_INTR[:4], tuple(FISH_INTR[4:]), "fisheye")


def test_fisheye_camera_model():
    assert FISH.dist == (0.05, -0.01, 0.004, -0.001) and DIST_NAMES["fisheye"] == ("k1", "k2", "k3", "k4")
    assert CameraModel.from_dict(FISH.to_dict()) == FISH
    assert FISH.to_dict()["lens_model"] == "fisheye"
    with pytest.raises(InputError, match="lens model fisheye takes 4"):
        CameraModel((640, 480), 300, 300, 320, 240, (0.1,) * 5, "fisheye")
    # never guessed from the count: 4 coefficients are OpenCV's k1 k2 p1 p2
    assert CameraModel.from_K(FISH.K, FISH.dist, FISH.image_size).lens_model == "opencv5"
    assert CameraModel.from_K(FISH.K, FISH.dist, FISH.image_size, "fisheye") == FISH


def test_geometry_dispatches_on_the_lens_model():
    P = _points_in_cone(1000, 60.0, seed=9)
    px = project_points(P, FISH)
    ref, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), FISH.K,
                                       FISH.dist_array)
    assert np.max(np.abs(px - ref.reshape(-1, 2))) < 1e-9
    assert np.array_equal(FISH.project(P), px)
    # cv2.fisheye.undistortPoints gives our rays back (and we give its back)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    cv_xy = cv2.fisheye.undistortPoints(px.reshape(-1, 1, 2), FISH.K, FISH.dist_array,
                                        criteria=crit).reshape(-1, 2)
    xy = undistort_pixels(px, FISH)
    assert np.max(np.abs(xy - cv_xy)) < 1e-10
    assert np.max(np.abs(xy - P[:, :2] / P[:, 2:])) < 1e-11
    np.testing.assert_allclose(points_from_depth(px, P[:, 2], FISH), P, atol=1e-7)
    np.testing.assert_allclose(points_from_depth(px, np.linalg.norm(P, axis=1), FISH,
                                                 depth_kind="radial"), P, atol=1e-7)
    assert np.array_equal(rays_from_pixels(px, FISH)[:, :2], xy)
    # the same numbers through an OpenCV camera are OpenCV's (the opencv branch is untouched)
    cam5 = CameraModel((1280, 960), 900.0, 905.0, 640.0, 480.0, (-0.25, 0.1, 0.001, -0.002, -0.02))
    P5 = _points_in_cone(300, 30.0, seed=10)
    ref5, _ = cv2.projectPoints(P5, np.zeros(3), np.zeros(3), cam5.K, cam5.dist_array)
    assert np.max(np.abs(project_points(P5, cam5) - ref5.reshape(-1, 2))) < 1e-9


# --- calibrating a 120 degree lens ---------------------------------------------------------------

BOARD = Board.parse("checkerboard:9x6:40")
#: the angles (deg) of the board centres off the optical axis: the views fill the 120 deg field
OFF_AXIS_DEG = (0, 12, 12, 25, 25, 25, 35, 35, 35, 42, 42, 42, 48, 48, 48)
NOISE_PX = 0.1


def fisheye_views(*, seed=0, noise=NOISE_PX, camera=FISH):
    """15 views of the 9x6 / 40 mm board 0.4-0.9 m away, one per ``OFF_AXIS_DEG``: the board
    faces the camera, tilted 15-45 deg about a random axis, and lies wholly inside the image
    (5 px margin). Corners get Gaussian noise (px). Returns (obj, img, poses (R, t))."""
    rng = np.random.default_rng(seed)
    P = BOARD.object_points()
    centre = np.array([*BOARD.centre_mm, 0.0])
    w, h = camera.image_size
    obj, img, poses = [], [], []
    for off_deg in OFF_AXIS_DEG:
        while True:
            off, az = np.radians(off_deg), rng.uniform(0, 2 * np.pi)
            ray = np.array([np.sin(off) * np.cos(az), np.sin(off) * np.sin(az), np.cos(off)])
            x_b = np.cross([0.0, 1.0, 0.0], ray)
            x_b /= np.linalg.norm(x_b)
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            R = R_from_rvec(axis * np.radians(rng.uniform(15, 45))) @ np.column_stack(
                [x_b, np.cross(ray, x_b), ray])
            t = rng.uniform(400, 900) * ray - R @ centre
            X = P @ R.T + t
            if np.all(X[:, 2] > 0):
                px = project_points(X, camera)
                if np.all(px >= 5) and np.all(px <= [w - 6, h - 6]):
                    break
        obj.append(P.copy())
        img.append(px + rng.normal(scale=noise, size=px.shape))
        poses.append((R, t))
    return obj, img, poses


def _covered_pixels(poses, camera, n=20):
    """(15 n^2, 2) pixels of the board area (outer corners) in every view."""
    u, v = np.meshgrid(np.linspace(0, 8 * 40.0, n), np.linspace(0, 5 * 40.0, n))
    G = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    return np.concatenate([project_points(G @ R.T + t, camera) for R, t in poses])


def _projection_difference(result, truth, pixels):
    """|projection by the fit - pixel| for the true rays of ``pixels`` (px), and its standard
    deviation predicted by the fit's covariance: sqrt(trace(J C J^T)), J = d uv / d intrinsics
    for the fixed ray."""
    c = result.camera
    X = np.column_stack([undistort_pixels(pixels, truth), np.ones(len(pixels))])
    intr = np.array([c.fx, c.fy, c.cx, c.cy, *c.dist])
    uv, _, J = K.project(X, intr, lens_model=c.lens_model)
    full = ["fx", "fy", "cx", "cy", *DIST_NAMES[c.lens_model]]
    J = J[:, :, [full.index(n) for n in result.param_names]]
    C = np.einsum("nij,jk,nlk->nil", J, result.covariance, J)
    return np.linalg.norm(uv - pixels, axis=1), np.sqrt(np.trace(C, axis1=1, axis2=2))


def _z(result, truth):
    est = np.array([result.camera.fx, result.camera.fy, result.camera.cx, result.camera.cy,
                    *result.camera.dist])
    std = np.array([result.std[k] for k in ("fx", "fy", "cx", "cy")] + result.std["dist"])
    return (est - np.array([truth.fx, truth.fy, truth.cx, truth.cy, *truth.dist])) / std


def test_fisheye_calibration_recovers_a_120_degree_lens_and_opencv5_cannot(capsys):
    """15 views over the whole 120 deg field, 0.1 px noise.

    fisheye: every parameter within 4 of its standard errors, the noise estimate within 10 %
    of the injected 0.1 px (the fit has 1500 degrees of freedom: sampling error 2 %), and the
    projection of the true rays within 4 predicted standard deviations at every pixel the board
    covered. opencv5 on the same corners: a model error, not noise: its noise estimate over
    1.5x the injected one and projection differences many times its own uncertainty.
    """
    obj, img, poses = fisheye_views(seed=0)
    off_axis = max(np.degrees(np.arctan(np.hypot(*(P @ R.T + t)[:, :2].T) / (P @ R.T + t)[:, 2])).max()
                   for P, (R, t) in zip(obj, poses))
    assert off_axis > 58.0  # the corners reach the edge of the 120 deg field
    px = _covered_pixels(poses, FISH)

    r = calibrate_single(obj, img, FISH.image_size, lens_model="fisheye")
    assert r.camera.lens_model == "fisheye" and r.warnings == [] and r.excluded == {}
    assert r.param_names == ["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"]
    z = _z(r, FISH)
    assert np.all(np.abs(z) < 4.0), z
    assert r.sigma_px == pytest.approx(NOISE_PX, rel=0.1)
    diff, sd = _projection_difference(r, FISH, px)
    assert np.max(diff / sd) < 4.0

    r5 = calibrate_single(obj, img, FISH.image_size, lens_model="opencv5", reject_outliers=False)
    diff5, sd5 = _projection_difference(r5, FISH, px)
    assert r5.sigma_px > 1.5 * NOISE_PX
    assert np.max(diff5 / sd5) > 4.0 and np.max(diff5) > 10 * np.max(diff)
    with capsys.disabled():
        print(f"\n120 deg fisheye, 0.1 px noise: fisheye RMS {r.rms_px:.4f} px (sigma "
              f"{r.sigma_px:.4f}), projection difference max {diff.max():.3f} px (predicted std "
              f"max {sd.max():.3f}), fx {r.camera.fx:.2f} +- {r.std['fx']:.2f}; opencv5 RMS "
              f"{r5.rms_px:.4f} px (sigma {r5.sigma_px:.4f}), projection difference max "
              f"{diff5.max():.1f} px, median {np.median(diff5):.1f} px")


def test_fisheye_initialization_converges_on_strong_lenses():
    """Zhang's closed form on the raw corners of a wide lens can fail outright (a 120 deg lens
    with k = (-0.08, 0.03, -0.01, 0.002), seed 18 here: its centre + f fallback put f at 6x the
    truth and LM needed 240 iterations); the equidistant scan starts within a few % and LM
    converges in a few iterations, for lenses on both sides of the equidistant one."""
    from tofcal.solve.single import fisheye_zhang_intrinsics

    for k, seed in (((-0.08, 0.03, -0.01, 0.002), 18), ((0.2, -0.05, 0.02, -0.004), 3)):
        theta = np.pi / 3  # 120 deg across the width
        f = 640 / (theta * (1 + k[0] * theta ** 2 + k[1] * theta ** 4 + k[2] * theta ** 6
                            + k[3] * theta ** 8))
        cam = FISH.with_(fx=f, fy=1.0007 * f, dist=k)
        obj, img, _ = fisheye_views(seed=seed, camera=cam)
        K0, how = fisheye_zhang_intrinsics(obj, img, cam.image_size)
        assert how == "zhang" and abs(K0[0, 0] / f - 1) < 0.05 and abs(K0[0, 2] - cam.cx) < 20
        r = calibrate_single(obj, img, cam.image_size, lens_model="fisheye")
        assert r.n_iterations < 20 and np.all(np.abs(_z(r, cam)) < 4.0)


def test_fisheye_fix_k3_holds_k3_and_k4_and_fix_tangential_is_a_no_op():
    obj, img, _ = fisheye_views(seed=1)
    free = calibrate_single(obj, img, FISH.image_size, lens_model="fisheye")
    same = calibrate_single(obj, img, FISH.image_size, lens_model="fisheye", fix_tangential=True)
    assert same.param_names == free.param_names and same.camera == free.camera
    held = calibrate_single(obj, img, FISH.image_size, lens_model="fisheye", fix_k3=True)
    assert held.param_names == ["fx", "fy", "cx", "cy", "k1", "k2"]
    assert held.camera.dist[2:] == (0.0, 0.0) and held.std["dist"][2:] == [0.0, 0.0]
    assert held.std["dist"][0] > 0 and held.std["dist"][1] > 0
    # from an OpenCV camera: its distortion means nothing here, so it starts at 0
    init = CameraModel(FISH.image_size, 580.0, 580.0, 640.0, 480.0, (-0.3, 0.1, 0.0, 0.0, 0.0))
    r = calibrate_single(obj, img, FISH.image_size, lens_model="fisheye", init=init)
    assert r.options["init"] == "given"
    assert np.allclose(_z(r, FISH), _z(free, FISH), atol=0.01)


# --- CLI -------------------------------------------------------------------------------------

def test_cli_calibrate_single_fisheye(tmp_path, run_cli):
    from tofcal.detect import Detection
    from tofcal.detect.stage import DetectionSet
    from tofcal.formats.results import read_results

    root = tmp_path / "set"
    (root / "rgb").mkdir(parents=True)
    (root / "rig.toml").write_text(f'board = "{BOARD.spec}"\n')
    obj, img, _ = fisheye_views(seed=2)
    dets = []
    for k, p in enumerate(img):
        path = root / "rgb" / f"{k:04d}.png"
        cv2.imwrite(str(path), np.full((8, 8), 128, np.uint8))
        dets.append(Detection(view=f"{k:04d}", camera="rgb", found=True, image_size=FISH.image_size,
                              ids=np.arange(len(p)), points_px=p, error="", image_path=str(path)))
    det = tmp_path / "detections.json"
    DetectionSet(board=BOARD, detections=dets, root=str(root)).save(det)
    out = tmp_path / "calib.json"
    code, stdout, stderr = run_cli("calibrate", "single", root, "-o", out, "--detections", det,
                                   "--lens-model", "fisheye", "--fix-k3")
    assert code == 0, stderr
    cam = read_results(out)["cameras"]["rgb"]
    assert cam["lens_model"] == "fisheye" and len(cam["dist"]) == 4 and cam["dist"][2:] == [0.0, 0.0]
    assert abs(cam["K"][0][0] - FISH.fx) < 4 * cam["std"]["fx"]
    rows = {line.split()[1] for line in stdout.splitlines() if line.startswith("│ k")}
    assert rows == {"k1", "k2", "k3", "k4"}  # fisheye's names, not OpenCV's p1 p2
    assert "k3 " in stdout and "(fixed)" in stdout and "p1" not in stdout
    code, _, stderr = run_cli("calibrate", "single", root, "-o", out, "--detections", det,
                              "--lens-model", "kb8", "--force")
    assert code == 2 and "--lens-model must be one of opencv5, opencv8, fisheye" in stderr
