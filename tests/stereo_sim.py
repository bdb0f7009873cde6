"""Ideal synthetic RGB-ToF observations for the stereo tests: true projections plus Gaussian
noise of known sigma, and depth maps rendered as board-plane depths with noise and the
depth model error. No images, no detector: what the solver alone can reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.geometry import R_from_rvec, pixel_grid, project_points, transform
from tofcal import projection as K
from tofcal.depth_model import get_model
from tofcal.solve.stereo import StereoView


@dataclass
class IdealRig:
    rgb: CameraModel
    tof: CameraModel
    R_rgb_tof: np.ndarray
    t_rgb_tof_mm: np.ndarray
    depth_params: np.ndarray  # scale_offset: true = scale * measured + offset (or depth_model's)
    depth_kind: str
    poses: list[tuple[np.ndarray, np.ndarray]]


def default_rig(*, tof_size=(320, 240), depth_kind="z") -> tuple[CameraModel, CameraModel, np.ndarray, np.ndarray]:
    f = tof_size[0] / 320.0
    rgb = CameraModel((1280, 960), 1100.0, 1102.0, 641.3, 478.6, (-0.12, 0.08, 0.0004, -0.0003, -0.02))
    tof = CameraModel(tof_size, 262.0 * f, 262.5 * f, 160.7 * f - 0.5 * (1 - f), 121.2 * f - 0.5 * (1 - f),
                      (-0.18, 0.06, 0.0006, 0.0004, -0.01))
    R = R_from_rvec(np.radians([0.4, -0.7, 0.3]))
    t = np.array([-52.0, 1.8, -2.5])
    return rgb, tof, R, t


def make_ideal(board: Board, *, n_views=20, seed=0, tof_size=(320, 240), sigma_rgb=0.02,
               sigma_tof=0.12, sigma_depth=3.0, depth_params=(1.008, 12.0), depth_kind="z",
               z_range=(550.0, 1100.0), background_mm=3000.0, with_ir=True, with_depth=True,
               depth_model: str = "scale_offset") -> tuple[list[StereoView], IdealRig]:
    rng = np.random.default_rng(seed)
    rgb, tof, R_e, t_e = default_rig(tof_size=tof_size, depth_kind=depth_kind)
    obj = board.object_points()
    outline = board.outline_mm()
    model = get_model("scale_offset")
    dp = np.asarray(depth_params, float)
    views, poses = [], []
    cx_b, cy_b = board.centre_mm
    k = 0
    while len(views) < n_views:
        k += 1
        if k > 100 * n_views:
            raise RuntimeError("could not place the board")
        z = rng.uniform(*z_range)
        tilt = np.radians(rng.uniform(-35, 35, size=2))
        R_v = R_from_rvec([tilt[0], tilt[1], np.radians(rng.uniform(-15, 15))])
        centre = np.array([rng.uniform(-0.25, 0.25) * z, rng.uniform(-0.2, 0.2) * z, z])
        t_v = centre - R_v @ np.array([cx_b, cy_b, 0.0])
        P_rgb = transform(R_v, t_v, obj)
        P_tof = (P_rgb - t_e) @ R_e
        o_tof = (transform(R_v, t_v, outline) - t_e) @ R_e
        uv_r = project_points(P_rgb, rgb)
        uv_t = project_points(P_tof, tof)
        uv_o = project_points(o_tof, tof)
        if not (_inside(uv_r, rgb, 10) and _inside(uv_t, tof, 4) and _inside(uv_o, tof, -30)):
            continue
        stem = f"{len(views):04d}"
        ids = np.arange(len(obj))
        v = StereoView(stem, ids, uv_r + rng.normal(0, sigma_rgb, uv_r.shape))
        if with_ir:
            v.tof_ids, v.tof_px = ids, uv_t + rng.normal(0, sigma_tof, uv_t.shape)
        if with_depth:
            v.depth_mm = render_depth(board, tof, R_e.T @ R_v, R_e.T @ (t_v - t_e), dp, depth_kind,
                                      sigma_depth, rng, background_mm, model=depth_model)
        views.append(v)
        poses.append((R_v, t_v))
    rig = IdealRig(rgb, tof, R_e, t_e, dp, depth_kind, poses)
    _ = model
    return views, rig


def _inside(uv: np.ndarray, cam: CameraModel, margin: float) -> bool:
    w, h = cam.image_size
    return bool(np.all((uv[:, 0] > margin) & (uv[:, 0] < w - 1 - margin) &
                       (uv[:, 1] > margin) & (uv[:, 1] < h - 1 - margin)))


def render_depth(board: Board, tof: CameraModel, R_tof_board, t_tof_board, depth_params, depth_kind,
                 sigma_mm, rng, background_mm, *, model: str = "scale_offset") -> np.ndarray:
    """(h, w) reported depth: board plane where the pixel centre sees the plate, else a wall;
    the sensor error of the depth model ``model`` (tofcal.depth_model) with ``depth_params``."""
    from tofcal.depth_model import normalized_pixel

    w, h = tof.image_size
    pix = pixel_grid(w, h)
    xy, _ = K.unproject(pix, np.array([tof.fx, tof.fy, tof.cx, tof.cy, *tof.dist]), jac=False)
    ray = np.column_stack([xy, np.ones(len(xy))])
    n = R_tof_board[:, 2]
    z = (n @ t_tof_board) / (ray @ n)
    X = ray * z[:, None]
    Xb = (X - t_tof_board) @ R_tof_board
    on = board.on_plate(Xb[:, 0], Xb[:, 1])
    if board.kind == "holes":
        on &= ~board.in_hole(Xb[:, 0], Xb[:, 1])
    z = np.where(on, z, background_mm)
    L = np.linalg.norm(ray, axis=1) if depth_kind == "radial" else 1.0
    true = z * L
    m = get_model(model)
    meas = (m.measured_from_true(np.asarray(depth_params, float), true, pix_n=normalized_pixel(pix, (w, h)))
            + rng.normal(0, sigma_mm, len(true)))
    return meas.reshape(h, w)


def random_pair_problem(seed, depth_kind, model, dm_params, *, pix_range=(50.0, 250.0), V=3, M=8):
    """(State, Data, Layout, depth pixels (M V, 2)) of a small random pair problem for the
    Jacobian checks: V board poses of M points each, the colour and ToF observations and the
    depth samples (pixels uniform in ``pix_range``) drawn from ``seed``, fixed intrinsics and
    extrinsics, the depth model ``model`` at ``dm_params``."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    R_v = Rotation.from_rotvec(rng.normal(size=(V, 3)) * 0.2).as_matrix()
    t_v = rng.normal(size=(V, 3)) * 50 + [0, 0, 900]
    X = np.c_[rng.uniform(0, 300, (M * V, 2)), np.zeros(M * V)]
    vi = np.repeat(np.arange(V), M)
    rgb_obs = (X, rng.normal(size=(M * V, 2)) * 100 + 500, vi)
    tof_obs = (X, rng.normal(size=(M * V, 2)) * 50 + 150, vi)
    pix = rng.uniform(pix_range[0], pix_range[1], (M * V, 2))
    st, data, lay = two_camera_problem(
        np.r_[1000, 1001, 640, 480, 0.1, -0.2, 1e-3, -2e-3, 0.05], np.r_[250, 251, 160, 120, -0.1, 0.1, 1e-3, 2e-3, -0.02],
        Rotation.from_rotvec([0.01, -0.02, 0.03]).as_matrix(), np.array([50.0, -3, 2]), dm_params, R_v, t_v,
        rgb_obs, tof_obs, (pix, rng.uniform(800, 1000, M * V), vi), depth_kind, model,
        names=[str(i) for i in range(9)])
    return st, data, lay, pix


def two_camera_problem(rgb, tof, R_e, t_e, dm, R_v, t_v, rgb_obs, tof_obs, depth_obs, depth_kind, model, *,
                       names, ext_free=True, rgb_free=None, tof_free=None, dm_free=None):
    """(State, Data, Layout) of the rig problem (tofcal.solve._rig_problem) for the pair
    ``rgb`` (reference) + ``tof`` from stereo-style arrays.

    rgb_obs / tof_obs : (X (M, 3), uv (M, 2), vi (M,)); depth_obs : (pix, meas, vi);
    R_e, t_e : R_rgb_tof, t_rgb_tof_mm; names : the intrinsics' parameter names.
    Weights of this problem are keyed rgb, tof, tof.depth (see :data:`WEIGHT_KEYS`).
    """
    from tofcal.solve import _rig_problem as P

    n = len(rgb)
    st = P.State([np.asarray(rgb, float), np.asarray(tof, float)], np.stack([np.eye(3), R_e]),
                 np.stack([np.zeros(3), t_e]), [np.zeros(0), np.asarray(dm, float)], R_v, t_v)
    data = P.Data(["rgb", "tof"], ["opencv5" if n == 9 else "opencv8"] * 2,
                  [P.Reproj(*rgb_obs), P.Reproj(*tof_obs)],
                  [None, P.DepthObs(*depth_obs, depth_kind, model)])
    lay = P.Layout.build(cameras=["rgb", "tof"],
                         intr_free=[np.ones(n, bool) if rgb_free is None else rgb_free,
                                    np.ones(n, bool) if tof_free is None else tof_free],
                         intr_names=[list(names), list(names)], ext_free=[False, ext_free],
                         dm_free=[np.zeros(0, bool), np.ones(model.n_params, bool) if dm_free is None else dm_free],
                         dm_names=[[], list(model.param_names)], n_views=len(R_v))
    return st, data, lay


def rig_weights(w: dict) -> dict:
    """Stereo block weights {rgb, tof, depth} -> the rig problem's {rgb, tof, tof.depth}."""
    return {{"depth": "tof.depth"}.get(k, k): v for k, v in w.items()}


def jacobian_error(P, st, data, lay, w, *, h: float = 1e-6) -> float:
    """Largest |analytic - central-difference| Jacobian entry of the rig problem ``P``
    (tofcal.solve._rig_problem) at ``st``, relative to each column's largest entry."""
    _, J = P.evaluate(st, data, lay, w)
    J = J.toarray()
    Jn = np.zeros_like(J)
    for j in range(lay.n):
        e = np.zeros(lay.n)
        e[j] = h
        Jn[:, j] = (P.evaluate(lay.apply(st, e), data, lay, w, jac=False)
                    - P.evaluate(lay.apply(st, -e), data, lay, w, jac=False)) / (2 * h)
    scale = np.abs(Jn).max(axis=0) + 1e-9
    return float(np.max(np.abs(J - Jn) / scale))
