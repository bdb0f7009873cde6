"""ToF depth registered into another camera of a calibrated rig (``tofcal register``).

For one frame (:func:`register_depth`, pure on arrays): the measured ToF depth is corrected
with the calibration's depth model (``z = scale * z_measured + offset`` on the quantity the
camera was calibrated with, z or radial), each ToF pixel's **footprint** (the quad of its four
pixel corners, back-projected through the ToF lens at the pixel's depth, the corner depths
shared with the neighbours on the same surface) is moved into the target camera, projected
through its lens and rasterized with a z-buffer (:func:`tofcal.depth.raster.rasterize_quads`),
so the nearest surface wins and no background shows through the cracks a single point per
ToF pixel would leave when the target image is several times finer. A ToF pixel whose depth
differs from a 4-neighbour's by more than ``edge_threshold`` of the depth is a mixed / edge
pixel: its footprint (at its own depth) still occludes in the z-buffer but writes no value.
Invalid depth stays invalid; nothing is interpolated across a depth edge.

The job over a capture set (:func:`register_set`) reads the views and hands each result to
``on_view``; ``tofcal.cli.register`` writes the files. Frames, units and pixel centres:
docs/conventions.md; the method and what it achieves: docs/register.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..camera import CameraModel
from ..depth_model import DepthModel
from ..errors import InputError
from ..projection import model_intrinsics as _intr, model_lens as _lens


@dataclass(frozen=True)
class RegisterOptions:
    """edge_threshold : relative depth jump to a 4-neighbour that makes both pixels edge
    (mixed) pixels (0.03: 30 mm at 1 m, ~10 ToF noise sigmas at the robot's ranges);
    visibility_tolerance : a ToF point is visible in the target camera when its depth there is
    within this fraction of the z-buffer's; max_splat_px : footprints larger than this in the
    target image (grazing or broken geometry) are skipped."""

    edge_threshold: float = 0.03
    visibility_tolerance: float = 0.02
    max_splat_px: int = 64

    def __post_init__(self) -> None:
        if not 0 < float(self.edge_threshold) < 1:
            raise InputError(f"register: edge threshold must be in (0, 1), got {self.edge_threshold}")
        if not 0 < float(self.visibility_tolerance) < 1:
            raise InputError(f"register: visibility tolerance must be in (0, 1), got {self.visibility_tolerance}")
        if int(self.max_splat_px) < 1:
            raise InputError(f"register: max splat size must be at least 1 px, got {self.max_splat_px}")


@dataclass(frozen=True)
class Registration:
    """What registering one ToF camera into one camera needs, from a calibration.

    R_cam_tof, t_cam_tof_mm : X_cam = R X_tof + t (docs/conventions.md); centre_rays
    (h, w, 3) and corner_rays (h + 1, w + 1, 3) : the ToF pixel centres' and corners' rays
    (x_n, y_n, 1) through the ToF lens (corner (i, j) is at pixel (j - 0.5, i - 0.5)).
    """

    tof: str
    camera: str
    tof_model: CameraModel
    camera_model: CameraModel
    R_cam_tof: np.ndarray
    t_cam_tof_mm: np.ndarray
    depth_model: DepthModel
    depth_kind: str
    centre_rays: np.ndarray = field(repr=False)
    corner_rays: np.ndarray = field(repr=False)

    @classmethod
    def from_calib(cls, calib: dict[str, Any], *, tof: str | None = None, to: str | None = None,
                   source: str = "calibration") -> "Registration":
        """From a results dict of any version and kind (``rig_view``: a v2 rig or truth file, a
        v1/v2 stereo file). tof : the ToF camera (default: the first); to : the target camera
        (default: the reference). InputError naming ``source`` for a camera it lacks, a ToF
        camera without extrinsics or a depth kind other than z / radial."""
        from ..formats.results import rig_view
        from ..geometry import pixel_grid, undistort_pixels

        rv = rig_view(calib)
        cams = rv["cameras"]
        tofs = [n for n, c in cams.items() if c.get("kind") == "tof"]
        if tof is None:
            if not tofs:
                raise InputError(f"{source}: no ToF camera (cameras: {', '.join(cams)})")
            tof = tofs[0]
        to = rv["reference"] if to is None else to
        for name, what in ((tof, "ToF camera"), (to, "camera")):
            if name not in cams:
                raise InputError(f"{source}: no {what} {name!r} (cameras: {', '.join(cams)})")
        if cams[tof].get("kind") != "tof":
            raise InputError(f"{source}: camera {tof!r} is not a ToF camera (ToF cameras: {', '.join(tofs) or 'none'})")
        for name in (tof, to):
            if "extrinsics" not in cams[name]:
                raise InputError(f"{source}: camera {name!r} has no extrinsics (pose in the rig)")
        depth_kind = cams[tof].get("depth_kind", "z")
        if depth_kind not in ("z", "radial"):
            raise InputError(f"{source}: camera {tof!r}: depth_kind must be 'z' or 'radial', got {depth_kind!r}")
        dm = cams[tof].get("depth_model")
        depth_model = DepthModel.from_dict(dm) if isinstance(dm, dict) else DepthModel()
        try:
            tof_model = CameraModel.from_dict(cams[tof], name=tof)
            cam_model = CameraModel.from_dict(cams[to], name=to)
        except InputError as e:
            raise InputError(f"{source}: {e}") from None
        e_t, e_c = cams[tof]["extrinsics"], cams[to]["extrinsics"]
        R_ref_tof, t_ref_tof = np.asarray(e_t["R"], float), np.asarray(e_t["t_mm"], float)
        R_ref_cam, t_ref_cam = np.asarray(e_c["R"], float), np.asarray(e_c["t_mm"], float)
        R = R_ref_cam.T @ R_ref_tof
        t = R_ref_cam.T @ (t_ref_tof - t_ref_cam)
        w, h = tof_model.image_size
        centre = undistort_pixels(pixel_grid(w, h), tof_model)
        corner = undistort_pixels(pixel_grid(w + 1, h + 1) - 0.5, tof_model)
        centre_rays = np.concatenate([centre, np.ones((len(centre), 1))], 1).reshape(h, w, 3)
        corner_rays = np.concatenate([corner, np.ones((len(corner), 1))], 1).reshape(h + 1, w + 1, 3)
        return cls(tof, to, tof_model, cam_model, R, t, depth_model, depth_kind, centre_rays, corner_rays)


@dataclass
class RegisteredDepth:
    """One ToF frame registered into camera ``camera``.

    depth_mm : (h, w) float64 z-depth in the camera's frame, NaN = no data (the camera's image
    size); zbuffer_mm : (h, w) the nearest surface, including the footprints of edge pixels
    (NaN where no footprint landed); source : (h, w) int64 the flat index (row * w_tof + col) of
    the ToF pixel that won the z-buffer, -1 none; edge : (h_tof, w_tof) the mixed / edge pixels;
    points_mm : (N, 3) the valid ToF pixels' points (pixel centres) in the camera's frame and
    point_index : (N,) their flat ToF index; n_skipped : footprints too large to splat.
    """

    tof: str
    camera: str
    depth_mm: np.ndarray
    zbuffer_mm: np.ndarray
    source: np.ndarray
    edge: np.ndarray
    points_mm: np.ndarray
    point_index: np.ndarray
    n_skipped: int = 0

    @property
    def coverage(self) -> float:
        """Share of the camera's pixels with a value."""
        return float(np.isfinite(self.depth_mm).mean())


def _shift(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """a[r + dy, c + dx] with NaN outside."""
    h, w = a.shape
    out = np.full_like(a, np.nan)
    out[max(0, -dy):h - max(0, dy), max(0, -dx):w - max(0, dx)] = \
        a[max(0, dy):h - max(0, -dy), max(0, dx):w - max(0, -dx)]
    return out


def edge_pixels(depth_mm: np.ndarray, threshold: float) -> np.ndarray:
    """(h, w) bool: valid pixels with a valid 4-neighbour whose depth differs by more than
    ``threshold`` times the nearer of the two (both pixels of such a pair are marked)."""
    d = np.asarray(depth_mm, float)
    edge = np.zeros(d.shape, bool)
    with np.errstate(invalid="ignore"):
        for dy, dx in ((0, 1), (1, 0)):
            nb = _shift(d, dy, dx)
            jump = np.abs(d - nb) > threshold * np.fmin(d, nb)  # False where either is NaN
            edge |= jump
            edge |= np.roll(np.roll(jump, dy, 0), dx, 1) & np.isfinite(d)
    return edge


def _corner_depths(d: np.ndarray, edge: np.ndarray, threshold: float) -> np.ndarray:
    """(h, w, 4) depth of each pixel's corners TL, TR, BR, BL: the mean over the pixels that
    share the corner and lie on the pixel's surface (within ``threshold`` of its depth); an
    edge pixel keeps its own depth at every corner."""
    out = np.empty(d.shape + (4,))
    # the pixels sharing each corner, as offsets from the pixel
    shares = {0: ((-1, -1), (-1, 0), (0, -1)), 1: ((-1, 0), (-1, 1), (0, 1)),
              2: ((0, 1), (1, 0), (1, 1)), 3: ((0, -1), (1, -1), (1, 0))}
    with np.errstate(invalid="ignore"):
        for k, offs in shares.items():
            total, count = d.copy(), np.ones(d.shape)
            for dy, dx in offs:
                nb = _shift(d, dy, dx)
                same = np.abs(nb - d) <= threshold * d
                total += np.where(same, nb, 0.0)
                count += same
            out[:, :, k] = np.where(edge, d, total / count)
    return out


def register_depth(calib: dict[str, Any] | Registration, depth_mm: np.ndarray, *, tof: str | None = None,
                   to: str | None = None, options: RegisterOptions = RegisterOptions(),
                   source: str = "depth map") -> RegisteredDepth:
    """Register one ToF depth map into camera ``to`` (default: the reference).

    calib : a results dict (any layout, :func:`tofcal.formats.results.rig_view`) or a
    :class:`Registration` made from one (faster for many frames); depth_mm : (h_tof, w_tof)
    measured depth in mm as the sensor reports it (z or radial as calibrated), NaN or <= 0
    invalid; source : what to name in an error (the depth file). InputError for a depth map
    of another size than the calibration's ToF camera.
    """
    from ..projection import project
    from .raster import rasterize_quads

    reg = calib if isinstance(calib, Registration) else Registration.from_calib(calib, tof=tof, to=to)
    d = np.asarray(depth_mm, float)
    w, h = reg.tof_model.image_size
    if d.ndim != 2 or d.shape != (h, w):
        got = f"{d.shape[1]}x{d.shape[0]}" if d.ndim == 2 else f"of shape {d.shape}"
        raise InputError(f"{source}: depth map is {got} px; the calibration's ToF camera {reg.tof!r} is {w}x{h}")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > 0)
    d = np.where(valid, reg.depth_model.apply_image(np.where(valid, d, 0.0)), np.nan)
    with np.errstate(invalid="ignore"):
        valid &= d > 0
    d[~valid] = np.nan
    if reg.depth_kind == "radial":  # the distance along the ray -> z, smooth over a plane
        d = d / np.linalg.norm(reg.centre_rays, axis=2)
    thr = float(options.edge_threshold)
    edge = edge_pixels(d, thr)
    rows, cols = np.nonzero(valid)
    corner_d = _corner_depths(d, edge, thr)[rows, cols]  # (N, 4)
    cr = reg.corner_rays
    rays = np.stack([cr[rows, cols], cr[rows, cols + 1], cr[rows + 1, cols + 1], cr[rows + 1, cols]], 1)
    centre = reg.centre_rays[rows, cols]
    X = rays * corner_d[:, :, None]  # (N, 4, 3) ToF frame
    Xc = X @ reg.R_cam_tof.T + reg.t_cam_tof_mm
    pts = (centre * d[rows, cols][:, None]) @ reg.R_cam_tof.T + reg.t_cam_tof_mm
    flat = Xc.reshape(-1, 3)
    front = flat[:, 2] > 1.0
    uv = np.full((len(flat), 2), np.nan)
    if front.any():
        uv[front] = project(flat[front], _intr(reg.camera_model), jac=False, lens_model=_lens(reg.camera_model))[0]
    zbuf, win, n_big = rasterize_quads(uv.reshape(-1, 4, 2), np.where(front, flat[:, 2], np.nan).reshape(-1, 4),
                                       reg.camera_model.image_size, max_px=int(options.max_splat_px))
    index = rows * w + cols
    source_px = np.where(win >= 0, index[np.maximum(win, 0)], -1)
    zb = np.where(np.isfinite(zbuf), zbuf, np.nan)
    is_edge = np.zeros(win.shape, bool)
    is_edge[win >= 0] = edge[rows, cols][win[win >= 0]]
    depth_out = np.where(is_edge, np.nan, zb)
    return RegisteredDepth(reg.tof, reg.camera, depth_out, zb, source_px, edge, pts, index, n_big)


def sample_color_on_tof(registered: RegisteredDepth, image: np.ndarray, camera_model: CameraModel, *,
                        options: RegisterOptions = RegisterOptions()) -> tuple[np.ndarray, np.ndarray]:
    """The other direction: the camera's colour sampled onto the ToF grid, occlusion-checked.

    image : the camera's image (h, w[, 3]) of the same frame; camera_model : its model (the
    calibration's). Returns (color (h_tof, w_tof[, 3]) float32, bilinear, NaN where not
    visible; visible (h_tof, w_tof) bool): a valid ToF pixel is visible when its point
    projects inside the image and is no more than ``visibility_tolerance`` of its depth behind
    the z-buffer's nearest surface there (else another surface hides it from the camera).
    """
    import cv2

    h_t, w_t = registered.edge.shape
    vis, uv = _visible(registered, camera_model, options)
    img = np.asarray(image)
    if img.shape[:2] != registered.depth_mm.shape:
        raise InputError(f"colour image is {img.shape[1]}x{img.shape[0]} px; camera {registered.camera!r} "
                         f"is {registered.depth_mm.shape[1]}x{registered.depth_mm.shape[0]}")
    mx = np.full(h_t * w_t, -1.0, np.float32)
    my = np.full(h_t * w_t, -1.0, np.float32)
    mx[registered.point_index[vis]] = uv[vis, 0]
    my[registered.point_index[vis]] = uv[vis, 1]
    col = cv2.remap(img.astype(np.float32), mx.reshape(h_t, w_t), my.reshape(h_t, w_t), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    visible = np.zeros(h_t * w_t, bool)
    visible[registered.point_index[vis]] = True
    visible = visible.reshape(h_t, w_t)
    col[~visible] = np.nan
    return col, visible


def _visible(registered: RegisteredDepth, camera_model: CameraModel, options: RegisterOptions):
    """(visible (N,) bool, uv (N, 2)) of the registered ToF points in the camera."""
    from ..projection import project

    P = registered.points_mm
    uv = np.full((len(P), 2), np.nan)
    front = P[:, 2] > 1.0
    if front.any():
        uv[front] = project(P[front], _intr(camera_model), jac=False, lens_model=_lens(camera_model))[0]
    h, w = registered.zbuffer_mm.shape
    with np.errstate(invalid="ignore"):
        inside = front & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
    iu = np.clip(np.rint(np.nan_to_num(uv[:, 0])), 0, w - 1).astype(int)
    iv = np.clip(np.rint(np.nan_to_num(uv[:, 1])), 0, h - 1).astype(int)
    zb = registered.zbuffer_mm[iv, iu]
    with np.errstate(invalid="ignore"):
        vis = inside & np.isfinite(zb) & (P[:, 2] <= zb * (1 + float(options.visibility_tolerance)))
    return vis, uv


# --- encoders for the files the CLI writes (pure: bytes out) ----------------------------------


def depth_png(depth_mm: np.ndarray) -> bytes:
    """uint16 PNG of a z-depth map in mm (rounded; 0 = no data; beyond 65535 mm: no data)."""
    import cv2

    d = np.asarray(depth_mm, float)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(d) & (d > 0) & (d < 65535.5)
    img = np.where(ok, np.rint(np.where(ok, d, 0)), 0).astype(np.uint16)
    okk, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not okk:
        raise InputError("register: could not encode the depth PNG")
    return buf.tobytes()


def ply_bytes(points_mm: np.ndarray, bgr: np.ndarray | None = None, visible: np.ndarray | None = None) -> bytes:
    """Binary little-endian PLY: x y z (float32, mm), red green blue (uchar) and visible (uchar:
    1 where the colour was seen by the camera, 0 where the point is hidden from it or outside
    its image, colour 0)."""
    P = np.asarray(points_mm, float).reshape(-1, 3)
    n = len(P)
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                   ("visible", "u1")])
    a = np.zeros(n, dt)
    a["x"], a["y"], a["z"] = P[:, 0], P[:, 1], P[:, 2]
    if bgr is not None:
        c = np.clip(np.rint(np.nan_to_num(np.asarray(bgr, float).reshape(n, -1))), 0, 255).astype(np.uint8)
        if c.shape[1] == 1:
            c = np.repeat(c, 3, axis=1)
        a["blue"], a["green"], a["red"] = c[:, 0], c[:, 1], c[:, 2]
    if visible is not None:
        a["visible"] = np.asarray(visible, bool).reshape(n)
    header = ("ply\nformat binary_little_endian 1.0\ncomment tofcal register: ToF points in the target camera's "
              f"frame, mm\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar visible\nend_header\n")
    return header.encode("ascii") + a.tobytes()


def edge_overlay(image: np.ndarray, registered: RegisteredDepth, *,
                 options: RegisterOptions = RegisterOptions()) -> np.ndarray:
    """(h, w, 3) uint8 BGR: the colour image (dimmed) with the registered depth's edges in red
    (a jump of more than ``edge_threshold`` between neighbouring registered pixels, or the border
    of data and no data) and the footprints of mixed / edge ToF pixels in yellow."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    out = (img.astype(np.float32) * 0.6).astype(np.uint8)
    d = registered.depth_mm
    mixed = np.isfinite(registered.zbuffer_mm) & ~np.isfinite(d)
    e = np.zeros(d.shape, bool)
    with np.errstate(invalid="ignore"):
        for dy, dx in ((0, 1), (1, 0)):
            nb = _shift(d, dy, dx)
            jump = (np.abs(d - nb) > options.edge_threshold * np.fmin(d, nb)) | (np.isfinite(d) != np.isfinite(nb))
            e |= jump & (np.isfinite(d) | np.isfinite(nb))
    out[mixed] = (0, 200, 255)
    out[e] = (0, 0, 255)
    return out


# --- the job over a capture set -----------------------------------------------------------------


@dataclass(frozen=True)
class RegisterJobOptions:
    """to : target camera (default: the calibration's reference); tof : the ToF camera (default:
    the first); cloud : also the coloured point cloud; debug_images : also the edge overlay;
    jobs : views registered in parallel (threads); register : the per-frame options."""

    to: str | None = None
    tof: str | None = None
    cloud: bool = False
    debug_images: bool = False
    jobs: int = 1
    register: RegisterOptions = RegisterOptions()


@dataclass
class RegisteredView:
    """One view's outputs, encoded: depth_png (uint16 mm), ply and overlay_png (or None) and
    its numbers (coverage, pixels, mixed pixels, points visible)."""

    stem: str
    camera: str
    depth_png: bytes
    ply: bytes | None
    overlay_png: bytes | None
    stats: dict[str, Any]


@dataclass
class RegisterJob:
    """The job's result: camera, tof, per-view stats, notes and warnings."""

    camera: str
    tof: str
    views: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


#: depth pixels whose confidence map (``tofcal tof-depth``) is below this are left out
MIN_CONFIDENCE = 0.5


def read_tof_depth(path: str | os.PathLike, *, unit_mm: float = 1.0,
                   min_confidence: float = MIN_CONFIDENCE) -> tuple[np.ndarray, int | None]:
    """A ToF depth map (mm, NaN invalid) with the pixels its confidence map rates below
    ``min_confidence`` made invalid; returns (depth, how many were, or None without a
    confidence map beside it: tofcal.capture.confidence_path_for)."""
    from ..capture import confidence_path_for, read_confidence, read_depth

    d = read_depth(path, unit_mm=unit_mm)
    cpath = confidence_path_for(path)
    if not cpath.is_file():
        return d, None
    c = read_confidence(cpath)
    if c.shape != d.shape:
        raise InputError(f"{cpath}: confidence map is {c.shape[1]}x{c.shape[0]}, the depth map {path} "
                         f"{d.shape[1]}x{d.shape[0]}")
    low = np.isfinite(d) & ~(c >= min_confidence)
    d[low] = np.nan
    return d, int(low.sum())


def register_set(calib: dict[str, Any] | str | os.PathLike, capture_set: Any,
                 options: RegisterJobOptions = RegisterJobOptions(), *,
                 on_view: Callable[[RegisteredView], None] | None = None,
                 source: str | None = None) -> RegisterJob:
    """Register every view of ``capture_set`` with a ToF depth map into camera ``options.to``.

    calib : a results dict or the path of a results file (a calibration, or a synthetic set's
    truth.json); capture_set : a folder or a CaptureSet whose camera names are the calibration's.
    ``on_view(RegisteredView)`` gets each view, in stem order (the CLI writes the files there).
    source : the calibration's name in errors (default: its path, or "calibration").
    InputError for a calibration without the cameras, a set without the ToF camera's depth, a
    depth map or image whose size is not the calibration's (each names the file).
    """
    import cv2

    from ..capture import CaptureSet, load_capture_set, read_image
    from ..formats.results import read_results

    source = source or "calibration"
    if not isinstance(calib, dict):
        source = str(calib)
        calib = read_results(calib)
    reg = Registration.from_calib(calib, tof=options.tof, to=options.to, source=source)
    cs = capture_set if isinstance(capture_set, CaptureSet) else load_capture_set(capture_set)
    tof_spec = cs.camera(reg.tof)
    depth_stream = tof_spec.streams["depth"]
    job = RegisterJob(reg.camera, reg.tof, [])
    want_image = options.cloud or options.debug_images
    image_stream = None
    if want_image:
        try:
            spec = cs.camera(reg.camera)
            image_stream = spec.streams["image" if spec.kind == "color" else "ir"]
        except InputError as e:
            job.warnings.append(f"{e}: no colour for --cloud / --debug-images")
    views = [v for v in cs.views if v.path(depth_stream) is not None]
    if not views:
        raise InputError(f"{cs.root}: no depth maps of camera {reg.tof!r}")
    unit = cs.config.depth_unit_mm
    if cs.config.depth_kind_given and cs.config.depth_kind != reg.depth_kind:
        job.warnings.append(f"{cs.root}/rig.toml says depth kind {cs.config.depth_kind!r}; the calibration's "
                            f"{reg.depth_kind!r} is used")
    opts = options.register
    w, h = reg.camera_model.image_size

    def one(view) -> RegisteredView:
        dpath = view.path(depth_stream)
        depth, n_low = read_tof_depth(dpath, unit_mm=unit)
        r = register_depth(reg, depth, options=opts, source=str(dpath))
        stats = {"view": view.stem, "coverage": r.coverage, "pixels": int(np.isfinite(r.depth_mm).sum()),
                 "tof_valid": int(len(r.point_index)), "tof_edge": int(r.edge.sum()),
                 "skipped_footprints": r.n_skipped}
        if n_low is not None:
            stats["tof_low_confidence"] = n_low
        ply = overlay = None
        ipath = view.path(image_stream) if image_stream else None
        img = None
        if ipath is not None:
            img = read_image(ipath)
            if img.shape[:2] != (h, w):
                raise InputError(f"{ipath}: image is {img.shape[1]}x{img.shape[0]} px; the calibration's camera "
                                 f"{reg.camera!r} is {w}x{h}")
        if options.cloud:
            if img is not None:
                col, visible = sample_color_on_tof(r, img, reg.camera_model, options=opts)
                flat = col.reshape(len(visible.ravel()), -1)[r.point_index]
                vis = visible.ravel()[r.point_index]
            else:
                flat, vis = None, np.zeros(len(r.point_index), bool)
            stats["points_visible"] = int(vis.sum())
            ply = ply_bytes(r.points_mm, flat, vis)
        if options.debug_images and img is not None:
            ok, buf = cv2.imencode(".png", edge_overlay(img, r, options=opts))
            overlay = buf.tobytes() if ok else None
        return RegisteredView(view.stem, reg.camera, depth_png(r.depth_mm), ply, overlay, stats)

    from . import map_in_threads

    for rv in map_in_threads(one, views, options.jobs):
        job.views.append(rv.stats)
        if on_view is not None:
            on_view(rv)
    low = [v["tof_low_confidence"] for v in job.views if "tof_low_confidence" in v]
    if low:
        job.notes.append(f"ToF depth gated by its confidence maps: {sum(low)} pixels below {MIN_CONFIDENCE} left out "
                         f"in {len(low)} view(s)")
    return job
