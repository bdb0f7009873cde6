"""Ideal synthetic observations of an N-camera rig for the rig-solver tests: true
projections plus Gaussian noise of known sigma, a camera seeing a view only when the whole
board lies inside its image, and ToF depth maps rendered as board-plane depths with noise
and a depth-model error. No images and no detector: what the solver alone can reach.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stereo_sim import render_depth
from tofcal.board import Board
from tofcal.camera import CameraModel
from tofcal.geometry import R_from_rvec, project_points, transform
from tofcal.solve.rig import RigCamera, RigView


@dataclass
class TrueCamera:
    name: str
    kind: str
    model: CameraModel
    R_ref_cam: np.ndarray
    t_ref_cam_mm: np.ndarray
    sigma_px: float
    depth_params: tuple[float, float] = (1.0, 0.0)
    sigma_depth_mm: float = 3.0
    depth_kind: str = "z"


@dataclass
class IdealRig:
    cameras: list[TrueCamera]
    poses: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # R_ref_board, t_ref_board_mm
    seen: list[list[str]] = field(default_factory=list)

    def cam(self, name: str) -> TrueCamera:
        return next(c for c in self.cameras if c.name == name)

    def rig_cameras(self, **kw) -> list[RigCamera]:
        return [RigCamera(c.name, c.kind, c.model.image_size, c.model.lens_model, depth_kind=c.depth_kind, **kw)
                for c in self.cameras]


def robot_rig() -> list[TrueCamera]:
    """Two 1280x960 colour cameras 60 mm apart and a 176x144 ToF 40 mm below the left one."""
    left = CameraModel((1280, 960), 1100.0, 1101.0, 641.3, 478.6, (-0.12, 0.08, 4e-4, -3e-4, -0.02))
    right = CameraModel((1280, 960), 1104.0, 1104.5, 636.0, 483.2, (-0.11, 0.07, -2e-4, 3e-4, -0.015))
    tof = CameraModel((176, 144), 155.0, 155.3, 88.4, 71.7, (-0.16, 0.05, 5e-4, 3e-4, -0.01))
    return [
        TrueCamera("left", "color", left, np.eye(3), np.zeros(3), 0.03),
        TrueCamera("right", "color", right, R_from_rvec(np.radians([0.3, -0.6, 0.2])), np.array([60.2, 0.4, -0.8]),
                   0.03),
        TrueCamera("tof", "tof", tof, R_from_rvec(np.radians([-0.5, 0.4, 0.3])), np.array([1.2, 40.3, 2.0]), 0.1,
                   depth_params=(1.006, 9.0), sigma_depth_mm=4.0),
    ]


def phone_rig() -> list[TrueCamera]:
    """A narrow main camera, a 120 deg fisheye ultra-wide 12 mm beside it, a 320x240 ToF."""
    main = CameraModel((1000, 750), 1050.0, 1050.0, 501.0, 374.0, (0.05, -0.1, 0.0, 0.0, 0.05))
    # equidistant: 120 deg across 800 px -> f = 400 / theta_d(60 deg)
    wide = CameraModel((800, 600), 382.0, 382.2, 399.2, 301.1, (0.05, -0.01, 0.004, -0.001), lens_model="fisheye")
    tof = CameraModel((320, 240), 262.0, 262.4, 160.6, 121.2, (-0.17, 0.05, 5e-4, 3e-4, -0.01))
    return [
        TrueCamera("main", "color", main, np.eye(3), np.zeros(3), 0.03),
        TrueCamera("wide", "color", wide, R_from_rvec(np.radians([0.2, 0.5, -0.3])), np.array([-12.0, 0.5, 0.3]),
                   0.05),
        TrueCamera("tof", "tof", tof, R_from_rvec(np.radians([0.4, -0.3, 0.2])), np.array([-24.0, 1.5, 0.8]), 0.1,
                   depth_params=(1.004, -6.0), sigma_depth_mm=3.0),
    ]


def _visible(board: Board, cam: TrueCamera, R_v, t_v, margin: float) -> np.ndarray | None:
    P = transform(cam.R_ref_cam.T, -cam.R_ref_cam.T @ cam.t_ref_cam_mm, transform(R_v, t_v, board.object_points()))
    if np.any(P[:, 2] < 100):
        return None
    if cam.model.lens_model == "fisheye":  # stay inside the lens's 60 deg half field
        ang = np.degrees(np.arctan2(np.hypot(P[:, 0], P[:, 1]), P[:, 2]))
        if ang.max() > 58:
            return None
    uv = project_points(P, cam.model)
    w, h = cam.model.image_size
    ok = np.all((uv[:, 0] > margin) & (uv[:, 0] < w - 1 - margin) & (uv[:, 1] > margin) & (uv[:, 1] < h - 1 - margin))
    return uv if ok else None


def make_ideal_rig(board: Board, cameras: list[TrueCamera], *, n_views: int = 20, seed: int = 0,
                   z_range=(550.0, 1100.0), spread=(0.25, 0.2), min_seen: int = 1,
                   with_depth: bool = True, background_mm: float = 3000.0,
                   confidence: tuple[float, float] | None = None) -> tuple[list[RigView], IdealRig]:
    """``n_views`` views of ``board``, posed in the reference (first) camera's frame over
    ``spread`` x z laterally (a list of (x, y) spreads: view i draws from the i-th, cyclically);
    each seen by every camera whose image holds the whole board (at least ``min_seen``).
    confidence : (lo, hi): every ToF pixel gets a confidence c uniform in lo..hi and depth
    noise sigma / c (heteroscedastic, as a raw-ToF decoder reports it), and the view its
    confidence map."""
    rng = np.random.default_rng(seed)
    spreads = [spread] if np.ndim(spread) == 1 else list(spread)
    rig = IdealRig(list(cameras))
    cx_b, cy_b = board.centre_mm
    views: list[RigView] = []
    k = 0
    while len(views) < n_views:
        k += 1
        if k > 400 * n_views:
            raise RuntimeError("could not place the board")
        z = rng.uniform(*z_range)
        tilt = np.radians(rng.uniform(-35, 35, size=2))
        R_v = R_from_rvec([tilt[0], tilt[1], np.radians(rng.uniform(-15, 15))])
        sx, sy = spreads[len(views) % len(spreads)]
        centre = np.array([rng.uniform(-sx, sx) * z, rng.uniform(-sy, sy) * z, z])
        t_v = centre - R_v @ np.array([cx_b, cy_b, 0.0])
        seen = {}
        for c in cameras:
            uv = _visible(board, c, R_v, t_v, 10 if c.kind == "color" else 4)
            if uv is not None:
                seen[c.name] = uv
        if len(seen) < min_seen:
            continue
        v = RigView(f"{len(views):04d}")
        ids = np.arange(board.n_points)
        for name, uv in seen.items():
            v.points[name] = (ids, uv + rng.normal(0, rig.cam(name).sigma_px, uv.shape))
        if with_depth:
            for c in cameras:
                if c.kind == "tof" and c.name in seen:
                    R_cb = c.R_ref_cam.T @ R_v
                    t_cb = c.R_ref_cam.T @ (t_v - c.t_ref_cam_mm)
                    if confidence is None:
                        v.depth[c.name] = render_depth(board, c.model, R_cb, t_cb, c.depth_params, c.depth_kind,
                                                       c.sigma_depth_mm, rng, background_mm)
                    else:
                        d = render_depth(board, c.model, R_cb, t_cb, c.depth_params, c.depth_kind, 0.0, rng,
                                         background_mm)
                        conf = rng.uniform(*confidence, d.shape)
                        v.depth[c.name] = d + rng.normal(0.0, 1.0, d.shape) * c.sigma_depth_mm / conf
                        v.confidence[c.name] = conf
        views.append(v)
        rig.poses.append((R_v, t_v))
        rig.seen.append(sorted(seen))
    return views, rig
