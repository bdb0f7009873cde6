"""A synthetic RGB-ToF rig with known ground truth: a real, supersampled renderer.

Every pixel of every image is rendered from the geometry: sub-sample rays through the TRUE
lens distortion (the sub-sample pixel grid is undistorted once per camera and cached) hit
the board plane or a background wall; the board is shaded analytically (checker squares,
white plate margin, or a plate with through-holes that show the wall), sub-samples are
box-filtered into pixels, then blurred slightly, vignetted and made noisy. The ToF depth is
the amplitude-weighted mean of the sub-sample depths (so mixed pixels arise at depth edges)
passed through the systematic error of the true :class:`tofcal.rig.DepthModel`, plus noise
that grows as the amplitude falls, and invalid pixels. docs/synth.md describes the models,
docs/conventions.md the frames (the world frame here is the RGB camera frame, or the
reference camera's for an N-camera rig).

Public API: :class:`SynthConfig`, :func:`true_rig`, :func:`distance_range_mm`,
:func:`sample_poses`, :func:`render_view`, :func:`synthesize`; the N-camera building blocks
that tofcal.synth_rigs uses and the pair goes through: :class:`RigCamera`,
:class:`ViewPlan`, :class:`RigPose`, :func:`sample_rig_poses`, :func:`render_color`,
:func:`render_tof_camera`.
"""

from __future__ import annotations

import os
import re
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .board import Board
from .camera import CameraModel
from .errors import InputError
from .synth_optics import blur as _blur, vignette as _vignette
from .rig import DepthModel, Rig

# Reference geometry: the default checkerboard's printed area (10 x 7 squares of 40 mm)
# is what the default distance range (550-1100 mm) was chosen for.
_REF_PATTERN_DIAG_MM = float(np.hypot(400.0, 280.0))
_REF_DISTANCE_MM = (550.0, 1100.0)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that defines a synthetic capture set (same config => same bytes).

    board : board spec string (tofcal.board).
    n_views, seed : number of views; the seed of every random choice.
    rgb_size, tof_size : (width, height) px; the intrinsics scale with them.
    noise : False renders without any random noise, hot pixels or dropouts (images are
        still quantized; ToF pixels below ``depth_min_amplitude`` are still invalid).
    distance_mm : (near, far) range of the board-centre distance from the RGB camera;
        None picks 550-1100 mm scaled by the board's printed-area diagonal relative to a
        9x6 / 40 mm checkerboard.
    max_tilt_deg, max_roll_deg : board tilt away from facing the RGB camera (about any
        in-plane axis) and roll about the board normal.
    max_incidence_deg : largest angle between the board normal and the line of sight to
        the board centre (rejects grazing views at the image corners).
    border_margin_px : the printed pattern must stay this far inside both images.
    wall_distance_mm : z of the background wall (a plane facing the RGB camera); None puts
        it 1.5 m behind the far end of the distance range.
    depth_scale, depth_offset_mm : the TRUE correction z_true = scale * z_measured + offset;
        the sensor reports ``DepthModel.measured_from_true(true)``.
    depth_model_kind, depth_terms : a richer true correction (tofcal.depth_model): the
        registered model ``depth_model_kind`` with the parameters (scale, offset, *terms),
        e.g. ``"scale_offset_pixel"`` with its five pixel-position terms (mm) or
        ``"scale_offset_wiggle"`` with its sine / cosine amplitudes (:func:`true_depth_model`).
    depth_kind : "z" (along the optical axis) or "radial" (from the optical centre).
    supersample, tof_supersample : sub-samples per pixel side (RGB, ToF).
    partial_views : how many of the views (the last ones) show the board partly outside the
        RGB image: a fraction ``partial_outside`` (default a quarter to a half) of the printed
        pattern's area lies outside it (coded boards only: charuco, aprilgrid; the ToF camera
        sees what it sees). truth.json lists each camera's visible point ids.
    The remaining knobs are the image-formation and noise models (docs/synth.md).
    """

    board: str = "checkerboard:9x6:40"
    n_views: int = 20
    seed: int = 0
    rgb_size: tuple[int, int] = (1280, 960)
    tof_size: tuple[int, int] = (320, 240)
    noise: bool = True
    distance_mm: tuple[float, float] | None = None
    max_tilt_deg: float = 45.0
    max_roll_deg: float = 30.0
    max_incidence_deg: float = 60.0
    border_margin_px: float = 10.0
    wall_distance_mm: float | None = None
    depth_scale: float = 1.004
    depth_offset_mm: float = -6.0
    depth_model_kind: str = "scale_offset"
    depth_terms: tuple[float, ...] = ()
    depth_kind: str = "z"
    supersample: int = 4
    tof_supersample: int = 8
    partial_views: int = 0
    partial_outside: tuple[float, float] = (0.25, 0.5)
    # RGB image formation
    rgb_blur_px: float = 0.6
    rgb_vignetting: float = 0.3
    rgb_white_dn: float = 235.0
    rgb_shot_gain: float = 0.06
    rgb_read_noise_dn: float = 0.8
    # ToF amplitude and depth
    tof_blur_px: float = 0.5
    tof_vignetting: float = 0.35
    ir_white_counts: float = 1000.0
    ir_black_ratio: float = 0.5
    ir_wall_ratio: float = 0.8
    ir_shot_gain: float = 1.0
    ir_read_noise: float = 3.0
    # Hot pixels are off by default: with them a plain min-max stretch finds no board at all
    # (measured: 0/10 views), which would make the OpenCV-only baseline degenerate. Turn them
    # on to test robust enhancement (percentile clipping).
    ir_hot_fraction: float = 0.0
    ir_hot_counts: tuple[float, float] = (2000.0, 6000.0)
    depth_noise_k: float = 45.0
    depth_min_amplitude: float = 15.0
    depth_dropout: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "board", Board.parse(self.board).spec)
        for name in ("rgb_size", "tof_size"):
            w, h = getattr(self, name)
            if int(w) < 32 or int(h) < 32:
                raise InputError(f"synth: {name} must be at least 32x32 px, got {w}x{h}")
            object.__setattr__(self, name, (int(w), int(h)))
        if not float(self.border_margin_px) >= 0:
            raise InputError(f"synth: border margin must be >= 0 px, got {self.border_margin_px}")
        if int(self.n_views) < 1:
            raise InputError(f"synth: number of views must be at least 1, got {self.n_views}")
        if self.depth_kind not in ("z", "radial"):
            raise InputError(f"synth: depth kind must be 'z' or 'radial', got {self.depth_kind!r}")
        for name in ("supersample", "tof_supersample"):
            s = getattr(self, name)
            if not 1 <= int(s) <= 16:
                raise InputError(f"synth: {name} must be between 1 and 16, got {s}")
        if self.distance_mm is not None:
            near, far = (float(x) for x in self.distance_mm)
            if not 0 < near < far:
                raise InputError(f"synth: distance range must be 0 < near < far mm, got {near}-{far}")
            object.__setattr__(self, "distance_mm", (near, far))
        if self.depth_scale <= 0:
            raise InputError(f"synth: depth scale must be positive, got {self.depth_scale}")
        object.__setattr__(self, "depth_terms", tuple(float(x) for x in self.depth_terms))
        true_depth_model(self)  # the kind is registered and takes scale, offset and the terms
        if not 0 <= int(self.partial_views) <= int(self.n_views):
            raise InputError(f"synth: partial views must be between 0 and the {self.n_views} views, "
                             f"got {self.partial_views}")
        if self.partial_views and not Board.parse(self.board).coded:
            raise InputError(f"synth: partial views need a coded board (charuco, aprilgrid): a "
                             f"{Board.parse(self.board).kind} board must be seen whole")
        lo, hi = (float(x) for x in self.partial_outside)
        if not 0 < lo <= hi < 1:
            raise InputError(f"synth: partial_outside must be 0 < lo <= hi < 1, got {lo}-{hi}")
        object.__setattr__(self, "partial_outside", (lo, hi))

    @property
    def board_obj(self) -> Board:
        return Board.parse(self.board)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["board"] = self.board_obj.spec
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SynthConfig":
        known = {f.name for f in fields(cls)}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in known}
        return cls(**kw)


# --- the true rig ---------------------------------------------------------------------


def _scaled_camera(size: tuple[int, int], ref_size: tuple[int, int], *, fx: float, fy: float,
                   cx: float, cy: float, dist: tuple[float, ...], name: str) -> CameraModel:
    """Intrinsics given at ``ref_size``, scaled to ``size`` (pixel-centre convention)."""
    sx, sy = size[0] / ref_size[0], size[1] / ref_size[1]
    return CameraModel(image_size=size, fx=fx * sx, fy=fy * sy, cx=(cx + 0.5) * sx - 0.5,
                       cy=(cy + 0.5) * sy - 0.5, dist=dist, name=name)


def true_rig(cfg: SynthConfig) -> Rig:
    """The rig ``cfg`` renders: both cameras, the ToF->RGB extrinsics and the depth model.

    RGB: ~65 deg horizontal field of view, barrel distortion k1 = -0.21; ToF: ~67 deg,
    k1 = -0.14; the ToF sits 38 mm to the right of the RGB camera, rotated by ~1 deg.
    Intrinsics scale with ``cfg.rgb_size`` / ``cfg.tof_size``; distortion does not.
    """
    from .geometry import R_from_rvec

    rgb = _scaled_camera(cfg.rgb_size, (1280, 960), fx=1002.4, fy=1001.1, cx=645.3, cy=474.6,
                         dist=(-0.21, 0.07, 6e-4, -4e-4, 0.0), name="rgb")
    tof = _scaled_camera(cfg.tof_size, (320, 240), fx=241.7, fy=241.2, cx=161.4, cy=118.3,
                         dist=(-0.14, 0.045, -3e-4, 5e-4, 0.0), name="tof")
    R_rgb_tof = R_from_rvec(np.radians([0.55, -0.8, 0.3]))
    t_rgb_tof_mm = np.array([38.0, -1.6, 2.3])
    return Rig(rgb=rgb, tof=tof, R_rgb_tof=R_rgb_tof, t_rgb_tof_mm=t_rgb_tof_mm,
               depth_model=true_depth_model(cfg), depth_kind=cfg.depth_kind)


def true_depth_model(cfg: SynthConfig) -> DepthModel:
    """The sensor's true depth correction: ``cfg.depth_model_kind`` with (scale, offset,
    *depth_terms); InputError when the kind is unknown or takes another number of parameters."""
    from .depth_model import get_model

    m = get_model(cfg.depth_model_kind)
    p = [cfg.depth_scale, cfg.depth_offset_mm, *cfg.depth_terms]
    if m.param_names[:2] != ("scale", "offset_mm") or len(p) != m.n_params:
        raise InputError(f"synth: depth model {m.name} takes {', '.join(m.param_names)}; the config gives scale, "
                         f"offset and {len(cfg.depth_terms)} terms")
    return DepthModel(kind=m.name, params=tuple(p))


def distance_range_mm(cfg: SynthConfig) -> tuple[float, float]:
    """(near, far) board-centre distances (mm) the poses are drawn from."""
    if cfg.distance_mm is not None:
        return cfg.distance_mm
    o = cfg.board_obj.pattern_outline_mm()
    diag = float(np.linalg.norm(o[2, :2] - o[0, :2]))
    s = diag / _REF_PATTERN_DIAG_MM
    return (_REF_DISTANCE_MM[0] * s, _REF_DISTANCE_MM[1] * s)


def wall_distance_mm(cfg: SynthConfig) -> float:
    """z (RGB frame, mm) of the background wall plane."""
    if cfg.wall_distance_mm is not None:
        return float(cfg.wall_distance_mm)
    return distance_range_mm(cfg)[1] + 1500.0


# --- poses ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Pose:
    """One board pose: X_rgb = R_rgb_board @ X_board + t_rgb_board_mm."""

    R_rgb_board: np.ndarray
    t_rgb_board_mm: np.ndarray
    distance_mm: float  # |board centre| in the RGB frame
    tilt_deg: float  # angle between the board normal and the RGB optical axis
    roll_deg: float
    incidence_deg: float  # angle between the board normal and the line of sight to its centre


def _outline_samples(board: Board, n: int = 16) -> np.ndarray:
    """(4n, 3) points along the printed pattern's outline (distortion bends edges)."""
    o = board.pattern_outline_mm()
    f = np.arange(n)[:, None] / n
    return np.concatenate([o[i] + f * (o[(i + 1) % 4] - o[i]) for i in range(4)])


def _inside(px: np.ndarray, size: tuple[int, int], margin: float) -> bool:
    w, h = size
    return bool(np.all((px[:, 0] >= margin) & (px[:, 0] <= w - 1 - margin)
                       & (px[:, 1] >= margin) & (px[:, 1] <= h - 1 - margin)))


def _max_field_radius(camera: CameraModel) -> float:
    """Largest normalized undistorted radius inside the image (guards against fold-over)."""
    from .geometry import undistort_pixels

    w, h = camera.image_size
    edge = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1], [(w - 1) / 2, 0],
                     [0, (h - 1) / 2], [w - 1, (h - 1) / 2], [(w - 1) / 2, h - 1]], float)
    return float(np.max(np.linalg.norm(undistort_pixels(edge, camera), axis=1)))


def _visible(points_cam: np.ndarray, camera: CameraModel, r_max: float, margin: float) -> bool:
    from .geometry import project_points

    if np.any(points_cam[:, 2] <= 1.0):
        return False
    if np.any(np.linalg.norm(points_cam[:, :2] / points_cam[:, 2:3], axis=1) > r_max):
        return False
    return _inside(project_points(points_cam, camera), camera.image_size, margin)


@dataclass(frozen=True)
class RigCamera:
    """One camera of a synthetic rig and its pose in the rig's reference frame.

    X_ref = R_ref_cam @ X_cam + t_ref_cam_mm (docs/conventions.md); the reference camera
    has R = I, t = 0. ``kind`` is ``"color"`` or ``"tof"``.
    """

    name: str
    kind: str
    model: CameraModel
    R_ref_cam: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_ref_cam_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if self.kind not in ("color", "tof"):
            raise InputError(f"synth: camera {self.name!r}: kind must be 'color' or 'tof', got {self.kind!r}")
        R = np.asarray(self.R_ref_cam, dtype=float).reshape(3, 3)
        t = np.asarray(self.t_ref_cam_mm, dtype=float).reshape(3)
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0:
            raise InputError(f"synth: camera {self.name!r}: R_ref_cam is not a rotation")
        object.__setattr__(self, "R_ref_cam", R)
        object.__setattr__(self, "t_ref_cam_mm", t)

    @property
    def is_reference_frame(self) -> bool:
        """True when the camera frame is the reference frame (R = I, t = 0 exactly)."""
        return bool(np.array_equal(self.R_ref_cam, np.eye(3)) and not np.any(self.t_ref_cam_mm))


@dataclass(frozen=True)
class ViewPlan:
    """What one view must show.

    anchor : the camera whose image the board centre is drawn in; the distance, tilt, roll
        and incidence limits are measured from it.
    must_see : cameras that must see the whole printed pattern (``border_margin_px`` inside).
    must_miss : cameras that must miss it (an inner corner at least 1 px outside the image's
        edge, behind the camera or beyond its field: no detector finds the whole board).
    stratified : draw the board-centre pixel stratified over a 3x3 grid of the anchor's
        image cells (else uniformly over the image).
    off_axis_deg : (lo, hi) instead: the board centre's line of sight from the anchor at an
        angle uniform in lo..hi from its optical axis (any azimuth), e.g. the outer field of
        a wide-angle lens; face_camera : the tilt is then measured from facing the anchor
        along that line of sight (else from facing along the optical axis).
    Any other camera either sees the whole pattern or clearly misses it; a pose that leaves
    one in between is redrawn, so ``visible`` never hides a nearly complete board.
    partial : cameras that must see the pattern partly: a fraction ``cfg.partial_outside``
        of its area outside the image (coded boards); the board centre is then drawn over the
        image and a fifth of its size around it, and the other cameras see what they see.
    """

    anchor: str
    must_see: tuple[str, ...]
    must_miss: tuple[str, ...] = ()
    stratified: bool = True
    role: str = "all"
    off_axis_deg: tuple[float, float] | None = None
    face_camera: bool = False
    partial: tuple[str, ...] = ()


@dataclass(frozen=True)
class RigPose:
    """One board pose of an N-camera rig: X_ref = R_ref_board @ X_board + t_ref_board_mm.

    distance_mm, tilt_deg, roll_deg, incidence_deg are measured from the plan's anchor
    camera; ``visible`` lists the cameras (rig order) that see the whole printed pattern.
    """

    R_ref_board: np.ndarray
    t_ref_board_mm: np.ndarray
    anchor: str
    distance_mm: float
    tilt_deg: float
    roll_deg: float
    incidence_deg: float
    visible: tuple[str, ...]
    role: str = "all"


def _outside_fraction(area_cam: np.ndarray, camera: CameraModel, r_max: float) -> float:
    """Fraction of the (M, 3) camera-frame pattern samples that the image does not show."""
    from .geometry import project_points

    ok = area_cam[:, 2] > 1.0
    ok &= np.linalg.norm(area_cam[:, :2] / np.where(ok, area_cam[:, 2], 1.0)[:, None], axis=1) <= r_max
    px = project_points(area_cam, camera)
    w, h = camera.image_size
    ok &= (px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= h - 0.5)
    return 1.0 - float(ok.mean())


def _area_samples(board: Board, n: int = 16) -> np.ndarray:
    """(n*n, 3) points evenly over the printed pattern."""
    o = board.pattern_outline_mm()
    f = (np.arange(n) + 0.5) / n
    x = o[0, 0] + f * (o[1, 0] - o[0, 0])
    y = o[0, 1] + f * (o[2, 1] - o[0, 1])
    X, Y = np.meshgrid(x, y)
    return np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])


def visible_ids(points_cam: np.ndarray, camera: CameraModel, *, r_max: float | None = None) -> np.ndarray:
    """Ids of the (N, 3) camera-frame board points the image shows (in front, inside the
    field, projected inside [-0.5, size - 0.5])."""
    from .geometry import project_points

    r_max = _max_field_radius(camera) if r_max is None else r_max
    z = points_cam[:, 2]
    ok = z > 1.0
    ok &= np.linalg.norm(points_cam[:, :2] / np.where(ok, z, 1.0)[:, None], axis=1) <= r_max
    px = project_points(points_cam, camera)
    w, h = camera.image_size
    ok &= (px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= h - 0.5)
    return np.flatnonzero(ok)


_MISS_PX = 1.0  # an inner corner this far outside the image edge: no detector finds the whole board


def _coverage(outline_cam: np.ndarray, inner_cam: np.ndarray, camera: CameraModel, r_max: float,
              margin: float) -> str:
    """"full" (the pattern outline is ``margin`` px inside the image), "out" (an inner corner
    lies at least 1 px outside the image's edge, behind the camera or beyond its field) or
    "edge" (neither)."""
    from .geometry import project_points

    if _visible(outline_cam, camera, r_max, margin):
        return "full"
    if np.any(inner_cam[:, 2] <= 1.0):
        return "out"
    if np.any(np.linalg.norm(inner_cam[:, :2] / inner_cam[:, 2:3], axis=1) > r_max):
        return "out"
    px = project_points(inner_cam, camera)
    w, h = camera.image_size
    lo = -0.5 - _MISS_PX
    outside = ((px[:, 0] < lo) | (px[:, 0] > w - 1 - lo) | (px[:, 1] < lo) | (px[:, 1] > h - 1 - lo))
    return "out" if outside.any() else "edge"


def sample_rig_poses(cfg: SynthConfig, cameras: dict[str, RigCamera], plans: list[ViewPlan], *,
                     max_tries: int = 20000) -> list[RigPose]:
    """One board pose per plan, in the reference frame of ``cameras``.

    For each view the board-centre distance from the plan's anchor camera is uniform over
    :func:`distance_range_mm`, the tilt away from facing the anchor uniform in [0, max_tilt]
    about a uniformly random in-plane axis, the roll uniform in [-max_roll, max_roll]; the
    board-centre pixel of the anchor's image is stratified over a 3x3 grid of image cells
    (per anchor) or uniform. Poses whose line of sight meets the board beyond
    ``max_incidence_deg``, whose plate reaches the wall or lies behind any camera, or that
    break the plan (:class:`ViewPlan`) are redrawn. InputError after ``max_tries`` draws.
    """
    from scipy.spatial.transform import Rotation

    from .geometry import compose, invert, transform, undistort_pixels

    for plan in plans:
        for name in (plan.anchor, *plan.must_see, *plan.must_miss):
            if name not in cameras:
                raise InputError(f"synth: view plan names camera {name!r}; the rig has {', '.join(cameras)}")
    board = cfg.board_obj
    near, far = distance_range_mm(cfg)
    z_wall = wall_distance_mm(cfg)
    rng = np.random.default_rng([cfg.seed, 1])
    outline = _outline_samples(board)
    area = _area_samples(board)
    inner = board.object_points()
    plate = board.outline_mm()
    centre = np.array([*board.centre_mm, 0.0])
    to_cam = {n: invert(c.R_ref_cam, c.t_ref_cam_mm) for n, c in cameras.items()}
    r_max = {n: _max_field_radius(c.model) for n, c in cameras.items()}
    cells = [(i, j) for i in range(3) for j in range(3)]
    orders: dict[str, list[tuple[int, int]]] = {}
    poses: list[RigPose] = []
    tries = 0
    while len(poses) < len(plans):
        plan = plans[len(poses)]
        anchor = cameras[plan.anchor]
        order = orders.setdefault(plan.anchor, [])
        if plan.stratified:
            if not order:
                order.extend(cells[k] for k in rng.permutation(len(cells)))
            ci, cj = order[-1]
        tries += 1
        if tries > max_tries:
            if len(cameras) == 2 and not plan.must_miss:
                where = "inside both images"
            else:
                where = (f"(view {len(poses)}: seen by {', '.join(plan.must_see)}"
                         + (f", missed by {', '.join(plan.must_miss)}" if plan.must_miss else "") + ")")
            hint = ("a larger --scale or a smaller --border-margin" if plan.must_miss
                    else "a larger distance range")
            raise InputError(
                f"synth: could not place {len(plans)} views of {board.spec} {where} "
                f"at {near:.0f}-{far:.0f} mm (placed {len(poses)}); try {hint}")
        d = rng.uniform(near, far)
        tilt = rng.uniform(0.0, cfg.max_tilt_deg)
        phi = rng.uniform(0.0, 2 * np.pi)
        roll = rng.uniform(-cfg.max_roll_deg, cfg.max_roll_deg)
        w, h = anchor.model.image_size
        if plan.partial:
            u = rng.uniform(-0.2, 1.2) * (w - 1)
            v = rng.uniform(-0.2, 1.2) * (h - 1)
            ray = np.append(undistort_pixels(np.array([[u, v]]), anchor.model)[0], 1.0)
        elif plan.off_axis_deg is not None:
            th, az = np.radians(rng.uniform(*plan.off_axis_deg)), rng.uniform(0.0, 2 * np.pi)
            ray = np.array([np.tan(th) * np.cos(az), np.tan(th) * np.sin(az), 1.0])
        else:
            if plan.stratified:
                u = (ci + rng.uniform()) / 3 * (w - 1)
                v = (cj + rng.uniform()) / 3 * (h - 1)
            else:
                u = rng.uniform() * (w - 1)
                v = rng.uniform() * (h - 1)
            ray = np.append(undistort_pixels(np.array([[u, v]]), anchor.model)[0], 1.0)
        C = d * ray / np.linalg.norm(ray)
        R = (Rotation.from_rotvec(np.radians(tilt) * np.array([np.cos(phi), np.sin(phi), 0.0]))
             * Rotation.from_rotvec([0.0, 0.0, np.radians(roll)])).as_matrix()
        if plan.face_camera:  # turn the board to face the anchor along the line of sight
            los = C / np.linalg.norm(C)
            axis = np.cross([0.0, 0.0, 1.0], los)
            ang = np.arctan2(np.linalg.norm(axis), los[2])
            if np.linalg.norm(axis) > 0:
                R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * ang).as_matrix() @ R
        t = C - R @ centre
        n = R[:, 2]
        incidence = float(np.degrees(np.arccos(np.clip(n @ C / np.linalg.norm(C), -1, 1))))
        if incidence > cfg.max_incidence_deg:
            continue
        if anchor.is_reference_frame:
            R_ref, t_ref = R, t
        else:
            R_ref, t_ref = compose(anchor.R_ref_cam, anchor.t_ref_cam_mm, R, t)
        pts_ref = transform(R_ref, t_ref, outline)
        plate_ref = transform(R_ref, t_ref, plate)
        if np.any(plate_ref[:, 2] >= z_wall - 50.0):
            continue
        ok, visible = True, []
        for name, cam in cameras.items():
            ref = cam.is_reference_frame
            pts = pts_ref if ref else transform(*to_cam[name], pts_ref)
            if plan.partial:
                plate_cam = plate_ref if ref else transform(*to_cam[name], plate_ref)
                if name in plan.partial:
                    area_cam = transform(R_ref, t_ref, area) if ref else \
                        transform(*to_cam[name], transform(R_ref, t_ref, area))
                    lo, hi = cfg.partial_outside
                    if not lo <= _outside_fraction(area_cam, cam.model, r_max[name]) <= hi:
                        ok = False
                        break
                if np.any(plate_cam[:, 2] <= 1.0):
                    ok = False
                    break
                continue
            if name in plan.must_see:
                state = "full" if _visible(pts, cam.model, r_max[name], cfg.border_margin_px) else "edge"
            else:
                inner_cam = transform(R_ref, t_ref, inner) if ref else \
                    transform(*to_cam[name], transform(R_ref, t_ref, inner))
                state = _coverage(pts, inner_cam, cam.model, r_max[name], cfg.border_margin_px)
            plate_cam = plate_ref if ref else transform(*to_cam[name], plate_ref)
            if (state == "edge" or (name in plan.must_see and state != "full")
                    or (name in plan.must_miss and state != "out") or np.any(plate_cam[:, 2] <= 1.0)):
                ok = False
                break
            if state == "full":
                visible.append(name)
        if not ok:
            continue
        if plan.stratified:
            order.pop()
        poses.append(RigPose(R_ref, t_ref, plan.anchor, float(np.linalg.norm(C)),
                             float(np.degrees(np.arccos(np.clip(n[2], -1, 1)))), float(roll), incidence,
                             tuple(visible), plan.role))
    return poses


def pair_cameras(rig: Rig) -> dict[str, RigCamera]:
    """The two cameras of the RGB-ToF pair rig: ``rgb`` (the reference) and ``tof``."""
    return {"rgb": RigCamera("rgb", "color", rig.rgb),
            "tof": RigCamera("tof", "tof", rig.tof, rig.R_rgb_tof, rig.t_rgb_tof_mm)}


def sample_poses(cfg: SynthConfig, rig: Rig, *, max_tries: int = 20000) -> list[Pose]:
    """``cfg.n_views`` board poses that keep the pattern inside both images.

    Distance uniform over :func:`distance_range_mm`, tilt uniform in [0, max_tilt] about a
    uniformly random in-plane axis, roll uniform in [-max_roll, max_roll]; the board-centre
    image position is stratified over a 3x3 grid of RGB image cells so the set covers the
    image; the last ``cfg.partial_views`` views show the board partly outside the RGB image
    (:class:`ViewPlan` ``partial``). Poses that put any point of the printed pattern within ``border_margin_px`` of
    a border of either image, behind a camera, or beyond the grazing limit are redrawn.
    This is :func:`sample_rig_poses` with both cameras in every view, anchored at the RGB
    camera.
    """
    n_part = int(cfg.partial_views)
    plans = [ViewPlan("rgb", ("rgb", "tof"))] * (cfg.n_views - n_part) \
        + [ViewPlan("rgb", (), stratified=False, partial=("rgb",), role="partial")] * n_part
    return [Pose(p.R_ref_board, p.t_ref_board_mm, p.distance_mm, p.tilt_deg, p.roll_deg, p.incidence_deg)
            for p in sample_rig_poses(cfg, pair_cameras(rig), plans, max_tries=max_tries)]


# --- sub-sample rays (cached per camera) -----------------------------------------------


def _subsample_offsets(s: int) -> np.ndarray:
    """(s*s, 2) sub-sample offsets in px from the pixel centre, inside [-0.5, 0.5).

    A sheared s x s lattice: the s*s samples take s*s distinct, evenly spaced x and y
    offsets, so an axis-aligned edge is located to 1/s^2 px rather than 1/s px, while the
    samples still tile the pixel uniformly (box filter).
    """
    i, j = np.meshgrid(np.arange(s), np.arange(s), indexing="ij")
    ox = (s * i + j + 0.5) / (s * s) - 0.5
    oy = (s * j + i + 0.5) / (s * s) - 0.5
    return np.column_stack([ox.ravel(), oy.ravel()])


_RAY_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def subsample_rays(camera: CameraModel, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalized undistorted (x, y) of every sub-sample: two (s*s, h, w) float32 arrays.

    Computed once per (camera, s) with :func:`tofcal.geometry.undistort_pixels` through the
    camera's true distortion, then cached (the same camera renders every view).
    """
    from .geometry import undistort_pixels

    key = (camera.image_size, camera.fx, camera.fy, camera.cx, camera.cy, camera.dist, s)
    if key in _RAY_CACHE:
        return _RAY_CACHE[key]
    w, h = camera.image_size
    offs = _subsample_offsets(s)
    xs = np.empty((len(offs), h, w), np.float32)
    ys = np.empty((len(offs), h, w), np.float32)
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    for k, (ox, oy) in enumerate(offs):
        xy = undistort_pixels(np.column_stack([(u + ox).ravel(), (v + oy).ravel()]), camera,
                              iterations=20, eps=1e-9)
        xs[k] = xy[:, 0].reshape(h, w)
        ys[k] = xy[:, 1].reshape(h, w)
    if len(_RAY_CACHE) >= 4:
        _RAY_CACHE.pop(next(iter(_RAY_CACHE)))
    _RAY_CACHE[key] = (xs, ys)
    return xs, ys


# --- shading --------------------------------------------------------------------------


def _board_hits(x: np.ndarray, y: np.ndarray, R: np.ndarray, t: np.ndarray, board: Board, *,
                holes: bool = True):
    """Ray-plane intersection for rays (x, y, 1): (s, bx, by, hit); the point is s * ray.

    s is the z of the hit point, (bx, by) its board coordinates (mm), hit True where the
    ray meets the solid plate (not a hole, not beyond the plate edge). Computed in the
    dtype of ``x`` (float32 keeps ~1e-4 px accuracy at the working distances).
    """
    R = [[float(v) for v in row] for row in np.asarray(R)]
    t = [float(v) for v in np.asarray(t)]
    n = [R[0][2], R[1][2], R[2][2]]
    # rays parallel to the plane give s = inf and NaN coordinates: no hit, no warning
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        s = (n[0] * t[0] + n[1] * t[1] + n[2] * t[2]) / (n[0] * x + n[1] * y + n[2])
        px, py, pz = s * x - t[0], s * y - t[1], s - t[2]
        bx = R[0][0] * px + R[1][0] * py + R[2][0] * pz
        by = R[0][1] * px + R[1][1] * py + R[2][1] * pz
        hit = (s > 0) & board.on_plate(bx, by)
        if holes and board.kind == "holes":
            hit &= ~board.in_hole(bx, by)
    return s, bx, by, hit


def _board_window(xs: np.ndarray, ys: np.ndarray, R: np.ndarray, t: np.ndarray, board: Board,
                  pad: int = 2) -> tuple[slice, slice] | None:
    """(rows, cols) slices of the image that can contain the plate; None if it is not seen.

    The plate is convex, so the bounding box of the pixels whose first sub-sample hits it,
    padded by ``pad`` px, holds every sub-sample that can hit it.
    """
    _, _, _, hit = _board_hits(xs[0], ys[0], R, t, board, holes=False)
    rows, cols = np.nonzero(hit.any(axis=1))[0], np.nonzero(hit.any(axis=0))[0]
    if rows.size == 0:
        return None
    h, w = hit.shape
    return (slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, h)),
            slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, w)))


_RGB_ALBEDO = {"white": 0.88, "black": 0.05, "plate": 0.85}
_WALL_BGR = np.array([0.36, 0.40, 0.45])  # a slightly warm grey wall
_LIGHT_DIR = np.array([-0.35, -0.55, -1.0]) / np.linalg.norm([-0.35, -0.55, -1.0])  # towards the light
_BAND_ROWS = 24


def _albedo(board: Board, bx: np.ndarray, by: np.ndarray, *, white: float, black: float,
            plate: float) -> np.ndarray:
    if board.kind != "holes":  # printed boards: checkerboard, charuco, aprilgrid
        with np.errstate(invalid="ignore"):  # NaN coordinates (no hit) are masked by the caller
            return np.where(board.is_black(bx, by), black, white)
    return np.full(bx.shape, plate)


def _board_in_camera(R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray, R_ref_board: np.ndarray,
                     t_ref_board_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(R_cam_ref, t_cam_ref, R_cam_board, t_cam_board) from the camera and board poses in
    the reference frame (the board pose is passed through as is for the reference camera)."""
    from .geometry import compose, invert

    R_cam_ref, t_cam_ref = invert(R_ref_cam, t_ref_cam_mm)
    if np.array_equal(R_ref_cam, np.eye(3)) and not np.any(t_ref_cam_mm):
        return R_cam_ref, t_cam_ref, np.asarray(R_ref_board, float), np.asarray(t_ref_board_mm, float)
    R, t = compose(R_cam_ref, t_cam_ref, R_ref_board, t_ref_board_mm)
    return R_cam_ref, t_cam_ref, R, t


def render_rgb(pose: Pose, rig: Rig, cfg: SynthConfig, rng: np.random.Generator | None) -> np.ndarray:
    """(h, w, 3) uint8 BGR image of the board at ``pose`` (rng None: no noise)."""
    return render_color(rig.rgb, np.eye(3), np.zeros(3), pose.R_rgb_board, pose.t_rgb_board_mm, cfg, rng)


def render_color(camera: CameraModel, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray,
                 R_ref_board: np.ndarray, t_ref_board_mm: np.ndarray, cfg: SynthConfig,
                 rng: np.random.Generator | None) -> np.ndarray:
    """(h, w, 3) uint8 BGR image a colour camera takes of the board (rng None: no noise).

    camera : the true model; R_ref_cam, t_ref_cam_mm : its pose in the reference frame
    (X_ref = R X_cam + t); R_ref_board, t_ref_board_mm : the board pose in that frame. The
    light and the wall are fixed in the reference frame (docs/synth.md).
    """
    board = cfg.board_obj
    xs, ys = subsample_rays(camera, cfg.supersample)
    w, h = camera.image_size
    _, _, R, t = _board_in_camera(R_ref_cam, t_ref_cam_mm, R_ref_board, t_ref_board_mm)
    n_front = -np.asarray(R_ref_board, float)[:, 2]
    shade_board = 0.6 + 0.4 * max(float(n_front @ _LIGHT_DIR), 0.0)
    shade_wall = 0.6 + 0.4 * max(float(-_LIGHT_DIR[2]), 0.0)
    board_rad = np.zeros((h, w))
    wall_cov = np.ones((h, w))
    win = _board_window(xs, ys, R, t, board)
    if win is not None:
        rows, cols = win
        for r0 in range(rows.start, rows.stop, _BAND_ROWS):
            r1 = min(r0 + _BAND_ROWS, rows.stop)
            _, bx, by, hit = _board_hits(xs[:, r0:r1, cols], ys[:, r0:r1, cols], R, t, board)
            a = _albedo(board, bx, by, white=_RGB_ALBEDO["white"], black=_RGB_ALBEDO["black"],
                        plate=_RGB_ALBEDO["plate"])
            board_rad[r0:r1, cols] = np.where(hit, a, 0.0).mean(axis=0)
            wall_cov[r0:r1, cols] = 1.0 - hit.mean(axis=0)
    gain = cfg.rgb_white_dn / _RGB_ALBEDO["white"]
    img = (gain * shade_board * board_rad)[:, :, None] + (gain * shade_wall * wall_cov)[:, :, None] * _WALL_BGR
    return color_image_formation(img, camera, cfg, rng)


def color_image_formation(img: np.ndarray, camera: CameraModel, cfg: SynthConfig,
                          rng: np.random.Generator | None) -> np.ndarray:
    """(h, w, 3) uint8 from the box-filtered radiance ``img`` (h, w, 3) in DN: vignetting,
    blur, shot and read noise (rng None: none), quantization. Shared by the board and the
    scene renderers (tofcal.synth_scene)."""
    img = img * _vignette(camera.image_size, cfg.rgb_vignetting)[:, :, None]
    img = _blur(img, cfg.rgb_blur_px)
    if rng is not None:
        sigma = np.sqrt(cfg.rgb_shot_gain * np.clip(img, 0, None) + cfg.rgb_read_noise_dn ** 2)
        img = img + rng.standard_normal(img.shape) * sigma
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _plane_in(R_c_w: np.ndarray, t_c_w: np.ndarray, n_w: np.ndarray, c_w: float):
    """Plane n_w . X_w = c_w expressed in camera frame c: (n_c, c_c)."""
    n_c = R_c_w @ n_w
    return n_c, float(c_w + n_c @ t_c_w)


def render_tof(pose: Pose, rig: Rig, cfg: SynthConfig, rng: np.random.Generator | None,
               hot: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(amplitude (h, w) uint16, depth (h, w) uint16 mm, 0 invalid) of the board at ``pose``:
    :func:`render_tof_camera` for the pair rig's ToF camera."""
    return render_tof_camera(rig.tof, rig.R_rgb_tof, rig.t_rgb_tof_mm, pose.R_rgb_board, pose.t_rgb_board_mm,
                             cfg, rng, hot, depth_model=rig.depth_model)


def board_tof_bands(camera: CameraModel, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray,
                    R_ref_board: np.ndarray, t_ref_board_mm: np.ndarray, cfg: SynthConfig):
    """The ToF sub-samples of the board (and the wall behind it), band by band: yields
    (r0, r1, a, s, norm) for image rows r0:r1, with a (S, r1 - r0, w) the sub-samples'
    amplitude (ir_white_counts * reflectance * cos(incidence) * (near / range)^2), s their
    z-depth (mm) and norm = ||(x_n, y_n, 1)|| (radial distance = s * norm)."""
    board = cfg.board_obj
    xs, ys = subsample_rays(camera, cfg.tof_supersample)
    w, h = camera.image_size
    R_tof_rgb, t_tof_rgb, R, t = _board_in_camera(R_ref_cam, t_ref_cam_mm, R_ref_board, t_ref_board_mm)
    n_wall, c_wall = _plane_in(R_tof_rgb, t_tof_rgb, np.array([0.0, 0.0, 1.0]), wall_distance_mm(cfg))
    near = distance_range_mm(cfg)[0]
    n_board = R[:, 2]
    nw = [float(v) for v in n_wall]
    nb = [float(v) for v in n_board]
    win = _board_window(xs, ys, R, t, board)
    white = float(cfg.ir_white_counts)
    for r0 in range(0, h, _BAND_ROWS):
        r1 = min(r0 + _BAND_ROWS, h)
        x, y = xs[:, r0:r1], ys[:, r0:r1]
        norm = np.sqrt(x * x + y * y + 1.0)
        dot_w = nw[0] * x + nw[1] * y + nw[2]
        s = c_wall / dot_w  # z of the wall point
        a = (white * cfg.ir_wall_ratio) * (np.abs(dot_w) / norm) * (near / (s * norm)) ** 2
        if win is not None and win[0].start < r1 and win[0].stop > r0:
            cols = win[1]
            xb, yb, nb_ = x[:, :, cols], y[:, :, cols], norm[:, :, cols]
            s_b, bx, by, hit = _board_hits(xb, yb, R, t, board)
            refl = _albedo(board, bx, by, white=1.0, black=cfg.ir_black_ratio, plate=1.0)
            cos_b = np.abs(nb[0] * xb + nb[1] * yb + nb[2]) / nb_
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # only used where hit
                a_b = white * refl * cos_b * (near / (s_b * nb_)) ** 2
            a[:, :, cols] = np.where(hit, a_b, a[:, :, cols])
            s[:, :, cols] = np.where(hit, s_b, s[:, :, cols])
        yield r0, r1, a, s, norm


def render_tof_camera(camera: CameraModel, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray,
                      R_ref_board: np.ndarray, t_ref_board_mm: np.ndarray, cfg: SynthConfig,
                      rng: np.random.Generator | None,
                      hot: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, *,
                      depth_model: DepthModel) -> tuple[np.ndarray, np.ndarray]:
    """(amplitude (h, w) uint16, depth (h, w) uint16 mm, 0 invalid) a ToF camera measures.

    camera, R_ref_cam, t_ref_cam_mm : its true model and pose in the reference frame;
    R_ref_board, t_ref_board_mm : the board pose there (the wall is the plane z =
    :func:`wall_distance_mm` of the reference frame). Amplitude per sub-sample:
    ir_white_counts * reflectance * cos(incidence) * (near / range)^2; depth per pixel: the
    amplitude-weighted mean of the sub-sample depths (mixed pixels, ``cfg.depth_kind``),
    then ``depth_model.measured_from_true``, noise sigma = depth_noise_k / sqrt(A) and
    invalid (0) where the amplitude is below depth_min_amplitude or dropped out.
    ``hot``: (rows, cols, values) of hot pixels; rng None: no noise and no hot pixels.
    """
    w, h = camera.image_size
    amp = np.empty((h, w))
    amp_depth = np.empty((h, w))
    for r0, r1, a, s, norm in board_tof_bands(camera, R_ref_cam, t_ref_cam_mm, R_ref_board, t_ref_board_mm, cfg):
        d = s if cfg.depth_kind == "z" else s * norm
        amp[r0:r1] = a.mean(axis=0)
        amp_depth[r0:r1] = (a * d).mean(axis=0)
    return tof_image_formation(amp, amp_depth, camera, cfg, rng, hot, depth_model=depth_model)


def tof_image_formation(amp: np.ndarray, amp_depth: np.ndarray, camera: CameraModel, cfg: SynthConfig,
                        rng: np.random.Generator | None,
                        hot: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, *,
                        depth_model: DepthModel) -> tuple[np.ndarray, np.ndarray]:
    """(amplitude (h, w) uint16, depth (h, w) uint16 mm, 0 invalid) from the box-filtered
    amplitude ``amp`` and amplitude-weighted depth ``amp_depth`` (h, w) of the sub-samples
    (their ratio is the mixed-pixel depth): vignetting, blur, the sensor's depth error
    (``depth_model.measured_from_true``), noise sigma = depth_noise_k / sqrt(A), invalid
    pixels (amplitude below depth_min_amplitude, dropout), hot pixels, quantization.
    Shared by the board and the scene renderers (tofcal.synth_scene)."""
    vig = _vignette(camera.image_size, cfg.tof_vignetting)
    amp, amp_depth = _blur(amp * vig, cfg.tof_blur_px), _blur(amp_depth * vig, cfg.tof_blur_px)
    depth_true = amp_depth / amp
    depth = depth_model.measured_from_true_image(depth_true)
    if rng is not None:
        amp_n = amp + rng.standard_normal(amp.shape) * np.sqrt(cfg.ir_shot_gain * amp + cfg.ir_read_noise ** 2)
        depth = depth + rng.standard_normal(amp.shape) * cfg.depth_noise_k / np.sqrt(np.clip(amp, 1.0, None))
        invalid = (amp_n < cfg.depth_min_amplitude) | (rng.uniform(size=amp.shape) < cfg.depth_dropout)
        if hot is not None:
            amp_n[hot[0], hot[1]] = hot[2]
    else:
        amp_n = amp
        invalid = amp < cfg.depth_min_amplitude
    ir = np.clip(np.rint(amp_n), 0, 65535).astype(np.uint16)
    depth = np.where(invalid, 0.0, np.clip(np.rint(depth), 0, 65535)).astype(np.uint16)
    return ir, depth


def hot_pixels(cfg: SynthConfig, *, size: tuple[int, int] | None = None,
               index: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, values) of a ToF sensor's hot pixels: fixed for the sensor (all views).

    size : the sensor's (w, h), default ``cfg.tof_size``; index : which ToF camera of the
    rig (0 draws from (seed, 2), camera k > 0 from (seed, 2, k)).
    """
    w, h = cfg.tof_size if size is None else size
    rng = np.random.default_rng([cfg.seed, 2] if index == 0 else [cfg.seed, 2, index])
    n = int(round(cfg.ir_hot_fraction * w * h))
    idx = rng.choice(w * h, size=n, replace=False)
    return idx // w, idx % w, rng.uniform(*cfg.ir_hot_counts, size=n)


def render_view(pose: Pose, rig: Rig, cfg: SynthConfig, *, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (h, w, 3) uint8 BGR, ir (h, w) uint16, depth (h, w) uint16 mm) of one view.

    The noise of view ``view`` is drawn from its own streams, seeded by (cfg.seed, 100, view)
    for RGB and (cfg.seed, 200, view) for ToF, so a view does not depend on the others.
    """
    rng_rgb = np.random.default_rng([cfg.seed, 100, view]) if cfg.noise else None
    rng_tof = np.random.default_rng([cfg.seed, 200, view]) if cfg.noise else None
    rgb = render_rgb(pose, rig, cfg, rng_rgb)
    ir, depth = render_tof(pose, rig, cfg, rng_tof, hot_pixels(cfg) if cfg.noise else None)
    return rgb, ir, depth


# --- writing the set ------------------------------------------------------------------


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    from .formats.results import write_bytes_atomic

    write_bytes_atomic(path, data, force=True)


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise InputError(f"{path}: could not encode PNG")
    _write_bytes_atomic(path, buf.tobytes())


_STEM_RE = re.compile(r"^\d{4}\.png$")


def check_out_dir(out_dir: str | os.PathLike, *, force: bool = False) -> None:
    """InputError unless ``out_dir`` is absent, an empty folder, or ``force`` is given."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not force:
            raise InputError(f"{out_dir}: exists and is not empty (use --force to replace the synthetic "
                             "set there)")
        if not _is_synth_set(out_dir):
            raise InputError(f"{out_dir}: not a tofcal synth set (no truth.json of kind 'truth'); "
                             "refusing to replace its images even with --force")
    if not out_dir.exists():
        from .formats.results import check_output_file

        check_output_file(out_dir / "truth.json", force=force)  # a parent that is a file, ...


def _is_synth_set(folder: Path) -> bool:
    """True when ``folder`` holds a truth.json that ``synthesize`` wrote (kind "truth")."""
    from .formats.results import read_json

    try:
        d = read_json(folder / "truth.json")
    except InputError:
        return False
    return isinstance(d, dict) and d.get("kind") == "truth"


def _earlier_folders(out_dir: Path) -> set[str]:
    """Folders of the images an earlier synth run's truth.json lists (``files``)."""
    from .formats.results import read_json

    try:
        files = read_json(out_dir / "truth.json").get("files") or {}
    except (InputError, AttributeError):
        return set()
    return {Path(k).parent.name for k in files if len(Path(k).parts) == 2}


def _prepare_out(out_dir: Path, force: bool, folders: tuple[str, ...] | list[str] = ("rgb", "ir", "depth")) -> None:
    """Check ``out_dir`` (:func:`check_out_dir`) and create it; with ``force``, delete the
    NNNN.png views in ``folders`` and in those of the earlier set (its truth.json's files)."""
    check_out_dir(out_dir, force=force)
    if out_dir.is_dir() and any(out_dir.iterdir()):
        # remove stale views of an earlier synth run so the set stays consistent
        for sub in sorted(set(folders) | _earlier_folders(out_dir)):
            d = out_dir / sub
            if d.is_dir():
                for p in d.iterdir():
                    if _STEM_RE.match(p.name):
                        p.unlink()
    out_dir.mkdir(parents=True, exist_ok=True)


def truth_dict(cfg: SynthConfig, rig: Rig, poses: list[Pose]) -> dict[str, Any]:
    """The ground truth in the results schema (kind "truth"), without provenance."""
    from .formats.results import new_results
    from .geometry import compose, invert, project_points, rvec_from_R

    board = cfg.board_obj
    d = new_results("truth")
    d["schema_version"] = 1  # the pair's truth keeps the v1 layout (rgb_points_px, extrinsics.tof_to_rgb)
    d["board"] = board.to_dict()
    d["cameras"] = {"rgb": rig.rgb.to_dict(), "tof": rig.tof.to_dict()}
    d["extrinsics"] = {"tof_to_rgb": {"R": rig.R_rgb_tof.tolist(), "t_mm": rig.t_rgb_tof_mm.tolist(),
                                      "rvec": rvec_from_R(rig.R_rgb_tof).tolist()}}
    near, far = distance_range_mm(cfg)
    dm = rig.depth_model.to_dict()
    dm["valid_range_mm"] = [near, far]
    d["depth_model"] = dm
    d["depth_kind"] = rig.depth_kind
    R_tof_rgb, t_tof_rgb = invert(rig.R_rgb_tof, rig.t_rgb_tof_mm)
    obj = board.object_points()
    views = []
    n_full = cfg.n_views - int(cfg.partial_views)
    for i, p in enumerate(poses):
        R_tof_board, t_tof_board = compose(R_tof_rgb, t_tof_rgb, p.R_rgb_board, p.t_rgb_board_mm)
        extra: dict[str, Any] = {}
        if board.coded:  # the points each image shows (a coded board may be seen in part)
            extra = {"partial": i >= n_full,
                     "rgb_visible_ids": visible_ids(obj @ p.R_rgb_board.T + p.t_rgb_board_mm, rig.rgb).tolist(),
                     "tof_visible_ids": visible_ids(obj @ R_tof_board.T + t_tof_board, rig.tof).tolist()}
        views.append({
            "view": f"{i:04d}",
            "R_rgb_board": p.R_rgb_board.tolist(),
            "t_rgb_board_mm": p.t_rgb_board_mm.tolist(),
            "rgb_points_px": project_points(obj @ p.R_rgb_board.T + p.t_rgb_board_mm, rig.rgb).tolist(),
            "tof_points_px": project_points(obj @ R_tof_board.T + t_tof_board, rig.tof).tolist(),
            "distance_mm": p.distance_mm,
            "tilt_deg": p.tilt_deg,
            "roll_deg": p.roll_deg,
            "incidence_deg": p.incidence_deg,
            **extra,
        })
    d["views"] = views
    synth = cfg.to_dict()
    synth["resolved"] = {"distance_mm": [near, far], "wall_distance_mm": wall_distance_mm(cfg),
                         "wall_plane_rgb": {"normal": [0.0, 0.0, 1.0], "z_mm": wall_distance_mm(cfg)}}
    d["synth"] = synth
    return d


def _rig_toml(cfg: SynthConfig) -> str:
    return (
        "# Capture set rendered by `tofcal synth`; ground truth in truth.json.\n"
        f'board = "{cfg.board_obj.spec}"\n\n'
        "[depth]\n"
        "unit_mm = 1.0\n"
        f'kind = "{cfg.depth_kind}"\n'
    )


def _raw_toml(spec) -> str:
    f = ", ".join(f"{x:g}" for x in spec.frequencies_mhz)
    o = ", ".join(repr(float(x)) for x in spec.phase_offset_rad)
    return ("\n# raw four-bucket frames in raw/<stem>.npy (docs/conventions.md, Raw ToF)\n[tof]\n"
            f"frequencies_mhz = [{f}]\nphase_offset_rad = [{o}]\nbucket_phases_deg = [0, 90, 180, 270]\n")


def raw_truth_entry(spec) -> dict[str, Any]:
    """The truth file's ``raw`` block: the raw sensor and the layout of its files."""
    return {**spec.to_dict(), "frames": "raw/<stem>.npy (4 F, h, w) uint16, frequency-major, "
            "buckets 0, 90, 180, 270 deg", "truth": "truth/raw/<stem>.npy: true radial distance, "
            "float32 mm; truth/raw_mixed/<stem>.npy: bool mixed pixels",
            "encoded_distance": "depth_model.measured_from_true(true radial distance)"}


def render_raw_board(camera: CameraModel, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray,
                     R_ref_board: np.ndarray, t_ref_board_mm: np.ndarray, cfg, spec,
                     rng: np.random.Generator | None, *, depth_model: DepthModel
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(raw (4 F, h, w) uint16, true radial distance (h, w) float32 mm, mixed (h, w) bool) of the
    board at its pose (see the module docstring); rng None: no noise."""
    from .synth_raw import render_raw_bands

    bands = board_tof_bands(camera, R_ref_cam, t_ref_cam_mm, R_ref_board, t_ref_board_mm, cfg)
    return render_raw_bands(bands, camera, cfg, spec, rng, depth_model=depth_model)


def _write_raw_view(out_dir: Path, stem: str, tof: CameraModel, R_ref_tof: np.ndarray, t_ref_tof_mm: np.ndarray,
                    R_ref_board: np.ndarray, t_ref_board_mm: np.ndarray, cfg: SynthConfig, spec,
                    files: dict[str, str], *, view: int, depth_model: DepthModel) -> None:
    """raw/<stem>.npy and its truth (tofcal.synth_raw) of the ToF camera ``tof`` (its pose in
    the reference frame) for the board pose of view ``view``; noise from the stream
    (seed, 300, view)."""

    rng = np.random.default_rng([cfg.seed, 300, view]) if cfg.noise else None
    frames, radial, mixed = render_raw_board(tof, R_ref_tof, t_ref_tof_mm, R_ref_board, t_ref_board_mm, cfg, spec,
                                             rng, depth_model=depth_model)
    write_raw_arrays(out_dir, stem, frames, radial, mixed, files)


def write_raw_arrays(out_dir: Path, stem: str, frames: np.ndarray, radial: np.ndarray, mixed: np.ndarray,
                     files: dict[str, str]) -> None:
    """raw/<stem>.npy, truth/raw/<stem>.npy and truth/raw_mixed/<stem>.npy (atomic), hashed in ``files``."""
    from .formats.results import sha256_file
    from .synth_raw import npy_bytes

    for rel, a in ((f"raw/{stem}.npy", frames), (f"truth/raw/{stem}.npy", radial),
                   (f"truth/raw_mixed/{stem}.npy", mixed)):
        _write_bytes_atomic(out_dir / rel, npy_bytes(a))
        files[rel] = sha256_file(out_dir / rel)


def synthesize(cfg: SynthConfig, out_dir: str | os.PathLike, *, force: bool = False,
               on_view: Callable[[int, int], None] | None = None,
               argv: list[str] | None = None, raw: Any = None, rig: Rig | None = None) -> dict[str, Any]:
    """Render the capture set of ``cfg`` into ``out_dir``; returns the truth dict written.

    ``rig`` : the true rig to render (default :func:`true_rig` of ``cfg``; a fleet unit's own
    intrinsics, mounting and depth model, tofcal.synth_fleet); its image sizes must be
    ``cfg``'s. Writes ``rgb/NNNN.png`` (8-bit BGR), ``ir/NNNN.png`` (uint16 amplitude),
    ``depth/NNNN.png`` (uint16 mm, 0 invalid), ``rig.toml`` and ``truth.json`` (results
    schema, kind "truth"; its ``files`` maps every written image to its sha256). With ``raw``
    (a :class:`tofcal.synth_raw.RawSpec`) also ``raw/NNNN.npy`` (4 F, h, w) uint16 four-bucket
    frames, their truth ``truth/raw/NNNN.npy`` (true radial distance, float32 mm) and
    ``truth/raw_mixed/NNNN.npy`` (bool mixed pixels), and a ``[tof]`` table in rig.toml
    (docs/synth.md, "Raw ToF"; the other images are the same bytes as without). Refuses a
    non-empty ``out_dir`` unless ``force``. Views are rendered one at a time (bounded
    memory); ``on_view(done, total)`` is called after each. Only
    ``truth.json``'s ``provenance`` (time, command line) differs between runs of one config.
    """
    from .formats.results import provenance, sha256_file, write_results, write_text_atomic

    out_dir = Path(out_dir)
    if rig is None:
        rig = true_rig(cfg)
    elif (tuple(rig.rgb.image_size), tuple(rig.tof.image_size)) != (cfg.rgb_size, cfg.tof_size):
        raise InputError(f"synth: the rig's image sizes {rig.rgb.image_size} / {rig.tof.image_size} are not the "
                         f"config's {cfg.rgb_size} / {cfg.tof_size}")
    _prepare_out(out_dir, force)
    poses = sample_poses(cfg, rig)
    truth = truth_dict(cfg, rig, poses)
    files: dict[str, str] = {}
    for i, pose in enumerate(poses):
        rgb, ir, depth = render_view(pose, rig, cfg, view=i)
        for sub, img in (("rgb", rgb), ("ir", ir), ("depth", depth)):
            path = out_dir / sub / f"{i:04d}.png"
            _write_png(path, img)
            files[f"{sub}/{path.name}"] = sha256_file(path)
        if raw is not None:
            _write_raw_view(out_dir, f"{i:04d}", rig.tof, rig.R_rgb_tof, rig.t_rgb_tof_mm, pose.R_rgb_board,
                            pose.t_rgb_board_mm, cfg, raw, files, view=i, depth_model=rig.depth_model)
        if on_view is not None:
            on_view(i + 1, len(poses))
    write_text_atomic(out_dir / "rig.toml", _rig_toml(cfg) + ("" if raw is None else _raw_toml(raw)))
    if raw is not None:
        truth["raw"] = raw_truth_entry(raw)
    truth["files"] = files
    truth["provenance"] = provenance(board=cfg.board_obj, options=cfg.to_dict(), argv=argv)
    write_results(out_dir / "truth.json", truth)
    return truth
