"""The fisheye (Kannala-Brandt equidistant, cv2.fisheye) lens model: kernel, geometry, solve."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tofcal.solve import _kernels as K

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
