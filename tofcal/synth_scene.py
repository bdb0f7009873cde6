"""Synthetic scenes with ground truth: a wall, planes, boxes and spheres seen by a rig.

``tofcal synth OUT --scene [--rig robot]`` renders, instead of a board, a scene in front of
the background wall with depth edges and occlusions: planes at several depths, a box and
spheres, textured and untextured surfaces, and a dark patch on the wall where the ToF
amplitude is too low to give a depth. The cameras, the sub-sample rays through the true
lens, the image formation and every noise model are the board renderer's
(:func:`tofcal.synth.subsample_rays`, :func:`tofcal.synth.color_image_formation`,
:func:`tofcal.synth.tof_image_formation`): ToF pixels are the amplitude-weighted mean of their
sub-samples, so mixed pixels arise at depth edges. The truth is the z-depth of every
camera's pixel centres (``truth/<camera>/<stem>.npy``, float32 mm) and the scene itself in
truth.json. Frames and units: docs/conventions.md (the world frame is the reference
camera's); the layout and the models: docs/synth.md, "Scenes".

Public API: :class:`Material`, :class:`Primitive`, :class:`Scene`, :func:`make_scene`,
:func:`trace`, :func:`render_scene_color`, :func:`render_scene_tof`, :func:`true_depth`,
:class:`OisSpec`, :func:`ois_camera`, :func:`offline_calibration`, :func:`synthesize_scene`.

``--ois`` (:class:`OisSpec`): every shot perturbs one colour camera (the phone's ``main``, a
floating optical-image-stabilized lens) before it is rendered: principal point, focal length,
k1 and a tilt of its pose, drawn per shot; the shot's true camera goes to
``truth/ois/<stem>.json`` and truth.json's view, and ``calib.json`` is the offline
(unperturbed) calibration, the truth written as a results file of kind rig (what
``tofcal refine`` starts from).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .camera import CameraModel
from .errors import InputError
from .rig import DepthModel
from .synth import RigCamera, SynthConfig, true_depth_model

PRIMITIVE_KINDS = ("wall", "rect", "box", "sphere")


@dataclass(frozen=True)
class Material:
    """A surface: colour albedo ``bgr`` (0..1), near-infrared reflectance ``ir`` (the ToF
    amplitude scales with it) and ``texture_mm``: 0 for an untextured surface, else the size
    of the random grey tiles that modulate the colour (the ToF sees no texture)."""

    name: str
    bgr: tuple[float, float, float]
    ir: float
    texture_mm: float = 0.0


@dataclass(frozen=True)
class Primitive:
    """One object of a scene, in the reference frame (mm).

    kind ``wall``: the infinite plane through ``centre`` with normal ``R[:, 2]``; ``rect``: the
    rectangle of half sizes ``half[0], half[1]`` along ``R[:, 0], R[:, 1]`` about ``centre``;
    ``box``: half extents ``half`` along the columns of ``R``; ``sphere``: radius ``half[0]``.
    The texture coordinates are the object's own (the same surface point has the same
    texture in every camera).
    """

    kind: str
    centre: np.ndarray
    R: np.ndarray
    half: tuple[float, ...]
    material: Material

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "centre_mm": [float(v) for v in self.centre],
                "R": np.asarray(self.R, float).tolist(), "half_mm": [float(v) for v in self.half],
                "material": {"name": self.material.name, "bgr": list(self.material.bgr),
                             "ir": self.material.ir, "texture_mm": self.material.texture_mm}}


@dataclass(frozen=True)
class Scene:
    """The objects of one view (the wall first)."""

    primitives: tuple[Primitive, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        return {"frame": "reference", "objects": [p.to_dict() for p in self.primitives]}


WALL = Material("wall", (0.36, 0.40, 0.45), 1.0, 30.0)
DARK = Material("dark_patch", (0.04, 0.04, 0.05), 0.01, 0.0)
_MATERIALS = {
    "far_plane": Material("far_plane", (0.30, 0.55, 0.35), 0.9, 25.0),
    "mid_plane": Material("mid_plane", (0.65, 0.45, 0.25), 0.9, 0.0),
    "box": Material("box", (0.25, 0.45, 0.70), 0.85, 20.0),
    "near_sphere": Material("near_sphere", (0.20, 0.25, 0.75), 0.9, 0.0),
    "sphere": Material("sphere", (0.60, 0.60, 0.55), 0.85, 15.0),
}


def _rot(rvec_deg) -> np.ndarray:
    from .geometry import R_from_rvec

    return R_from_rvec(np.radians(np.asarray(rvec_deg, float)))


def scene_wall_mm(cfg: SynthConfig) -> float:
    """z (reference frame, mm) of a scene's wall: ``cfg.wall_distance_mm``, else 2200 mm (the
    board sets' 2600 mm leaves the wall too dark for the ToF: ~25 counts, 12 % invalid)."""
    return 2200.0 if cfg.wall_distance_mm is None else float(cfg.wall_distance_mm)


def make_scene(cfg: SynthConfig, cameras: dict[str, RigCamera], *, view: int) -> Scene:
    """The scene of view ``view``, drawn from (seed, 3, view).

    The wall is :func:`tofcal.synth.wall_distance_mm` away, facing the reference camera,
    with a dark patch on it (too dark in the near infrared for a ToF depth). In front of it,
    placed along random rays of the (first) ToF camera so that it sees them, overlapping
    each other at random: a textured plane at 1.5-1.9 m and an untextured one at
    1.2-1.5 m (tilted by up to 30 deg), a textured box at 0.95-1.25 m, an untextured sphere
    at 0.7-1.0 m and a textured one at 1.05-1.4 m. The wall is :func:`scene_wall_mm` away.
    """
    rng = np.random.default_rng([cfg.seed, 3, view])
    tof = next((c for c in cameras.values() if c.kind == "tof"), next(iter(cameras.values())))
    w, h = tof.model.image_size
    z_wall = scene_wall_mm(cfg)

    def at(z_lo: float, z_hi: float, lo: float = 0.12, hi: float = 0.88) -> np.ndarray:
        from .geometry import undistort_pixels

        u, v = rng.uniform(lo, hi) * (w - 1), rng.uniform(lo, hi) * (h - 1)
        xy = undistort_pixels(np.array([[u, v]]), tof.model)[0]
        z = rng.uniform(z_lo, z_hi)
        return tof.R_ref_cam @ (z * np.array([xy[0], xy[1], 1.0])) + tof.t_ref_cam_mm

    def tilt(max_deg: float) -> np.ndarray:
        a = rng.uniform(0, 2 * np.pi)
        return _rot(rng.uniform(0, max_deg) * np.array([np.cos(a), np.sin(a), 0.0]))

    prims = [Primitive("wall", np.array([0.0, 0.0, z_wall]), np.eye(3), (np.inf, np.inf), WALL)]
    patch = at(z_wall, z_wall, 0.15, 0.85)
    patch[2] = z_wall - 0.5  # on the wall (0.5 mm in front: no depth edge)
    prims.append(Primitive("rect", patch, np.eye(3), (rng.uniform(150, 250), rng.uniform(110, 180)), DARK))
    prims.append(Primitive("rect", at(1500, 1900), tilt(30), (rng.uniform(250, 350), rng.uniform(180, 260)),
                           _MATERIALS["far_plane"]))
    prims.append(Primitive("rect", at(1200, 1500), tilt(30), (rng.uniform(150, 220), rng.uniform(200, 280)),
                           _MATERIALS["mid_plane"]))
    yaw = rng.uniform(20, 50) * rng.choice([-1, 1])
    prims.append(Primitive("box", at(950, 1250), _rot([rng.uniform(-15, 15), yaw, 0.0]),
                           tuple(rng.uniform(100, 160, size=3)), _MATERIALS["box"]))
    prims.append(Primitive("sphere", at(700, 1000), np.eye(3), (rng.uniform(90, 130),), _MATERIALS["near_sphere"]))
    prims.append(Primitive("sphere", at(1050, 1400), np.eye(3), (rng.uniform(110, 160),), _MATERIALS["sphere"]))
    return Scene(tuple(prims))


# --- ray casting ------------------------------------------------------------------------


def _in_camera(prim: Primitive, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray):
    """(centre, R) of ``prim`` in the camera frame (X_cam = R_ref_cam^T (X_ref - t))."""
    R_ref_cam = np.asarray(R_ref_cam, float)
    return R_ref_cam.T @ (prim.centre - np.asarray(t_ref_cam_mm, float)), R_ref_cam.T @ prim.R


def _hit_plane(x, y, c, R, half):
    n = R[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        s = float(n @ c) / (n[0] * x + n[1] * y + n[2])
        qx, qy, qz = s * x - c[0], s * y - c[1], s - c[2]
        ta = R[0, 0] * qx + R[1, 0] * qy + R[2, 0] * qz
        tb = R[0, 1] * qx + R[1, 1] * qy + R[2, 1] * qz
        hit = (s > 0) & (np.abs(ta) <= half[0]) & (np.abs(tb) <= half[1])
    shape = np.shape(x)
    return s, hit, tuple(np.full(shape, v, x.dtype) for v in n), ta, tb


def _hit_box(x, y, c, R, half):
    # slabs in the box frame: p' = R^T (s d - c), d = (x, y, 1)
    o = -(R.T @ c)
    d = [R[0, k] * x + R[1, k] * y + R[2, k] for k in range(3)]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t_lo, t_hi = [], []
        for k in range(3):
            t1, t2 = (-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]
            t_lo.append(np.minimum(t1, t2))
            t_hi.append(np.maximum(t1, t2))
        near = np.maximum(np.maximum(t_lo[0], t_lo[1]), t_lo[2])
        far = np.minimum(np.minimum(t_hi[0], t_hi[1]), t_hi[2])
        hit = (near <= far) & (near > 0)
        face = np.argmax(np.stack(t_lo), axis=0)
        p = [o[k] + near * d[k] for k in range(3)]
    nrm = tuple(np.choose(face, [np.full(np.shape(x), R[i, k], x.dtype) for k in range(3)]) for i in range(3))
    ta = np.choose(face, [p[1], p[2], p[0]])
    tb = np.choose(face, [p[2], p[0], p[1]])
    return near, hit, nrm, ta, tb


def _hit_sphere(x, y, c, R, half, R_ref_cam):
    r = half[0]
    a = x * x + y * y + 1.0
    b = -2.0 * (c[0] * x + c[1] * y + c[2])
    cc = float(c @ c) - r * r
    disc = b * b - 4 * a * cc
    hit = disc >= 0
    with np.errstate(invalid="ignore"):
        s = (-b - np.sqrt(np.where(hit, disc, 0.0))) / (2 * a)
    hit &= s > 0
    nx, ny, nz = (s * x - c[0]) / r, (s * y - c[1]) / r, (s - c[2]) / r
    # texture on the sphere's own surface: longitude and latitude (in the reference frame) as arcs
    Rr = np.asarray(R_ref_cam, float)
    gx = Rr[0, 0] * nx + Rr[0, 1] * ny + Rr[0, 2] * nz
    gy = Rr[1, 0] * nx + Rr[1, 1] * ny + Rr[1, 2] * nz
    gz = Rr[2, 0] * nx + Rr[2, 1] * ny + Rr[2, 2] * nz
    ta = r * np.arctan2(gx, -gz)
    tb = r * np.arcsin(np.clip(gy, -1, 1))
    return s, hit, (nx, ny, nz), ta, tb


def trace(scene: Scene, x: np.ndarray, y: np.ndarray, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray):
    """Cast the rays (x, y, 1) of a camera at pose (R_ref_cam, t_ref_cam_mm) into ``scene``.

    x, y : normalized undistorted coordinates, any shape. Returns (s, obj, (nx, ny, nz),
    ta, tb): s the camera z of the nearest hit (the point is s * (x, y, 1)), obj the index
    of the primitive hit (-1: none), the unit normal in the camera frame (sign arbitrary),
    and the object's texture coordinates (mm).
    """
    shape = np.shape(x)
    s_best = np.full(shape, np.inf, x.dtype)
    obj = np.full(shape, -1, np.int16)
    nx, ny, nz, ta, tb = (np.zeros(shape, x.dtype) for _ in range(5))
    for i, prim in enumerate(scene.primitives):
        c, R = _in_camera(prim, R_ref_cam, t_ref_cam_mm)
        if prim.kind in ("wall", "rect"):
            s, hit, n, a, b = _hit_plane(x, y, c, R, prim.half)
        elif prim.kind == "box":
            s, hit, n, a, b = _hit_box(x, y, c, R, prim.half)
        elif prim.kind == "sphere":
            s, hit, n, a, b = _hit_sphere(x, y, c, R, prim.half, R_ref_cam)
        else:
            raise InputError(f"scene: unknown primitive kind {prim.kind!r}; known: {', '.join(PRIMITIVE_KINDS)}")
        win = hit & (s < s_best)
        s_best = np.where(win, s, s_best)
        obj[win] = i
        for dst, src in zip((nx, ny, nz, ta, tb), (*n, a, b)):
            dst[win] = np.asarray(src, x.dtype)[win] if np.ndim(src) else src
    return s_best, obj, (nx, ny, nz), ta, tb


def _tile_value(ta: np.ndarray, tb: np.ndarray, cell: float, salt: int) -> np.ndarray:
    """Random grey tiles in [0.35, 1]: a hash of the tile index (deterministic, no state)."""
    i = np.floor(np.nan_to_num(ta / cell, nan=0.0, posinf=0.0, neginf=0.0)).astype(np.int64)
    j = np.floor(np.nan_to_num(tb / cell, nan=0.0, posinf=0.0, neginf=0.0)).astype(np.int64)
    m = np.int64(0xFFFFFFFF)
    hsh = ((i * 73856093) ^ (j * 19349663) ^ (salt * 83492791)) & m
    hsh = ((hsh ^ (hsh >> 13)) * 1274126177) & m
    hsh ^= hsh >> 16
    return 0.35 + 0.65 * (hsh & 0xFFFF).astype(np.float64) / 65535.0


def _shade(scene: Scene, obj, n, ta, tb, x, y, R_ref_cam):
    """Per ray: (albedo (..., 3) BGR including the texture, NIR reflectance, |cos incidence|,
    the Lambert factor 0.6 + 0.4 max(n . light, 0) of the board renderer)."""
    from .synth import _LIGHT_DIR

    nx, ny, nz = n
    norm = np.sqrt(x * x + y * y + 1.0)
    dot = nx * x + ny * y + nz
    cos = np.abs(dot) / norm
    sign = -np.sign(dot)  # the normal facing the camera
    Rr = np.asarray(R_ref_cam, float)
    L = Rr.T @ _LIGHT_DIR  # the light direction in the camera frame
    lam = 0.6 + 0.4 * np.maximum(sign * (nx * L[0] + ny * L[1] + nz * L[2]), 0.0)
    albedo = np.zeros(obj.shape + (3,))
    ir = np.zeros(obj.shape)
    for i, prim in enumerate(scene.primitives):
        m = obj == i
        if not m.any():
            continue
        mat = prim.material
        t = _tile_value(ta[m], tb[m], mat.texture_mm, i) if mat.texture_mm > 0 else 1.0
        albedo[m] = np.asarray(mat.bgr)[None, :] * np.reshape(t, (-1, 1))
        ir[m] = mat.ir
    return albedo, ir, cos, lam


def render_scene_color(camera: CameraModel, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray, scene: Scene,
                       cfg: SynthConfig, rng: np.random.Generator | None) -> np.ndarray:
    """(h, w, 3) uint8 BGR image a colour camera takes of ``scene`` (rng None: no noise):
    ``cfg.supersample``^2 rays per pixel through the true lens, Lambertian shading under the
    board renderer's light, then :func:`tofcal.synth.color_image_formation`."""
    from .synth import _BAND_ROWS, _RGB_ALBEDO, color_image_formation, subsample_rays

    xs, ys = subsample_rays(camera, cfg.supersample)
    w, h = camera.image_size
    img = np.zeros((h, w, 3))
    gain = cfg.rgb_white_dn / _RGB_ALBEDO["white"]
    for r0 in range(0, h, _BAND_ROWS):
        r1 = min(r0 + _BAND_ROWS, h)
        x, y = xs[:, r0:r1], ys[:, r0:r1]
        _, obj, n, ta, tb = trace(scene, x, y, R_ref_cam, t_ref_cam_mm)
        albedo, _, _, lam = _shade(scene, obj, n, ta, tb, x, y, R_ref_cam)
        img[r0:r1] = gain * (albedo * lam[..., None]).mean(axis=0)
    return color_image_formation(img, camera, cfg, rng)


def render_scene_tof(camera: CameraModel, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray, scene: Scene,
                     cfg: SynthConfig, rng: np.random.Generator | None,
                     hot: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, *,
                     depth_model: DepthModel) -> tuple[np.ndarray, np.ndarray]:
    """(amplitude (h, w) uint16, depth (h, w) uint16 mm, 0 invalid) a ToF camera measures of
    ``scene``: per sub-sample ir_white_counts * NIR reflectance * cos(incidence) *
    (near / range)^2 as for the board, the amplitude-weighted mean depth per pixel (mixed
    pixels at depth edges, ``cfg.depth_kind``), then :func:`tofcal.synth.tof_image_formation`."""
    from .synth import tof_image_formation

    w, h = camera.image_size
    amp = np.empty((h, w))
    amp_depth = np.empty((h, w))
    for r0, r1, a, s, norm in scene_tof_bands(camera, R_ref_cam, t_ref_cam_mm, scene, cfg):
        d = s if cfg.depth_kind == "z" else s * norm
        amp[r0:r1] = a.mean(axis=0)
        amp_depth[r0:r1] = (a * d).mean(axis=0)
    return tof_image_formation(amp, amp_depth, camera, cfg, rng, hot, depth_model=depth_model)


def scene_tof_bands(camera: CameraModel, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray, scene: Scene,
                    cfg: SynthConfig):
    """The ToF sub-samples of ``scene``, band by band, as :func:`tofcal.synth.board_tof_bands`:
    yields (r0, r1, a, s, norm), a the sub-samples' amplitude (ir_white_counts * NIR reflectance
    * cos(incidence) * (near / range)^2), s their z-depth (mm), norm the ray norms."""
    from .synth import _BAND_ROWS, distance_range_mm, subsample_rays

    xs, ys = subsample_rays(camera, cfg.tof_supersample)
    h = camera.image_size[1]
    near = distance_range_mm(cfg)[0]
    for r0 in range(0, h, _BAND_ROWS):
        r1 = min(r0 + _BAND_ROWS, h)
        x, y = xs[:, r0:r1], ys[:, r0:r1]
        s, obj, n, ta, tb = trace(scene, x, y, R_ref_cam, t_ref_cam_mm)
        _, ir, cos, _ = _shade(scene, obj, n, ta, tb, x, y, R_ref_cam)
        norm = np.sqrt(x * x + y * y + 1.0)
        yield r0, r1, float(cfg.ir_white_counts) * ir * cos * (near / (s * norm)) ** 2, s, norm


def true_depth(camera: CameraModel, R_ref_cam: np.ndarray, t_ref_cam_mm: np.ndarray, scene: Scene) -> np.ndarray:
    """(h, w) float32 true z-depth (mm, the camera's frame) of ``scene`` at the pixel centres
    (the ray through each centre, true lens); the wall is behind everything, so no NaN."""
    from .synth import subsample_rays

    xs, ys = subsample_rays(camera, 1)
    s = trace(scene, xs[0].astype(np.float64), ys[0].astype(np.float64), R_ref_cam, t_ref_cam_mm)[0]
    return s.astype(np.float32)


# --- a floating (OIS) camera -------------------------------------------------------------


@dataclass(frozen=True)
class OisSpec:
    """How a floating (OIS) camera moves between shots (each bound drawn uniformly in +-bound).

    camera : the floating camera (None: the rig's reference camera, the phone's ``main``);
    principal_point_px : the largest shift of cx and of cy, in px of the 4000 px wide product
    image (multiplied by the rig's ``scale``: +-4 px at 0.2); focal_rel : the largest relative
    change of fx and fy (one factor: the aspect does not change); k1 : the largest change of k1;
    tilt_deg : the largest rotation about the camera's x and y axes (about its optical centre:
    ``R_ref_shot = R_ref_cam @ R(rx, ry, 0)``, t unchanged).
    """

    camera: str | None = None
    principal_point_px: float = 20.0
    focal_rel: float = 0.005
    k1: float = 0.01
    tilt_deg: float = 0.3

    def to_dict(self) -> dict[str, Any]:
        return {"camera": self.camera, "principal_point_px": self.principal_point_px, "focal_rel": self.focal_rel,
                "k1": self.k1, "tilt_deg": self.tilt_deg}


def ois_camera(cam: RigCamera, spec: OisSpec, *, seed: int, view: int, scale: float = 1.0) -> tuple[RigCamera, dict]:
    """The floating camera ``cam`` as shot ``view`` sees (drawn from (seed, 7, view)) and what
    moved: {"d_cx_px", "d_cy_px", "focal_rel", "d_k1", "tilt_rvec_deg"} (tilt in the camera's
    frame)."""
    from .geometry import R_from_rvec

    rng = np.random.default_rng([seed, 7, view])
    d_c = rng.uniform(-1, 1, 2) * spec.principal_point_px * float(scale)
    f_rel = rng.uniform(-1, 1) * spec.focal_rel
    d_k1 = rng.uniform(-1, 1) * spec.k1
    tilt = np.array([*rng.uniform(-1, 1, 2) * spec.tilt_deg, 0.0])
    m = cam.model
    dist = list(m.dist)
    dist[0] += d_k1
    model = m.with_(fx=m.fx * (1 + f_rel), fy=m.fy * (1 + f_rel), cx=m.cx + d_c[0], cy=m.cy + d_c[1],
                    dist=tuple(dist))
    R = cam.R_ref_cam @ R_from_rvec(np.radians(tilt))
    moved = {"d_cx_px": float(d_c[0]), "d_cy_px": float(d_c[1]), "focal_rel": float(f_rel), "d_k1": float(d_k1),
             "tilt_rvec_deg": tilt.tolist()}
    return RigCamera(cam.name, cam.kind, model, R, cam.t_ref_cam_mm.copy()), moved


def _shot_truth(cam: RigCamera, reference: str, moved: dict, view: str) -> dict[str, Any]:
    from .geometry import rvec_from_R

    return {"view": view, "camera": cam.name, **cam.model.to_dict(),
            "extrinsics": {"to": reference, "R": cam.R_ref_cam.tolist(), "t_mm": cam.t_ref_cam_mm.tolist(),
                           "rvec": rvec_from_R(cam.R_ref_cam).tolist()},
            "moved": moved}


def offline_calibration(truth: dict[str, Any], *, argv: list[str] | None = None) -> dict[str, Any]:
    """The offline calibration of an OIS scene set: its truth's (unperturbed) cameras as a
    results file of kind ``rig`` (schema v2), what ``tofcal refine`` starts from."""
    from .formats.results import SCHEMA, provenance

    return {"schema": SCHEMA, "schema_version": 2, "kind": "rig", "rig": dict(truth["rig"]),
            "cameras": truth["cameras"],
            "notes": ["offline calibration of a synthetic OIS set: the rig's unperturbed true cameras "
                      "(tofcal synth --scene --ois); each shot's floating camera is in truth/ois/<stem>.json"],
            "provenance": provenance(options={"synth": truth["synth"]}, argv=argv)}


# --- writing the set ----------------------------------------------------------------------


def synthesize_scene(cfg, out_dir: str | os.PathLike, *, force: bool = False,
                     on_view: Callable[[int, int], None] | None = None,
                     argv: list[str] | None = None, ois: OisSpec | None = None, raw: Any = None) -> dict[str, Any]:
    """Render ``cfg.synth.n_views`` scene views of rig ``cfg`` (a RigSynthConfig) into ``out_dir``.

    Writes the capture layout of the rig (one folder per colour camera, the ToF's ``ir/``
    and ``depth/``, ``rig.toml`` with [cameras.<name>] and no board), the true z-depth of
    every camera ``truth/<camera>/<stem>.npy`` (float32 mm at the pixel centres) and
    ``truth.json`` (results schema v2, kind "truth": the true cameras, extrinsics and depth
    model, which ``tofcal register`` takes as its calibration, and per view the scene).
    ``ois`` (:class:`OisSpec`): one colour camera floats; each shot renders it as
    :func:`ois_camera` draws it, writes ``truth/ois/<stem>.json`` (the shot's camera: K, dist,
    extrinsics to the reference, what moved; also in truth.json's view as ``ois``) and the
    offline calibration ``calib.json`` (:func:`offline_calibration`). ``raw`` (a
    :class:`tofcal.synth_raw.RawSpec`): also the first ToF camera's raw four-bucket frames of
    every scene (raw/<stem>.npy, truth/raw/, truth/raw_mixed/: the mixed pixels at the scene's
    depth edges) and rig.toml's [tof]. Returns the truth dict written.
    """
    from .formats.results import SCHEMA, provenance, sha256_file, write_bytes_atomic, write_json_atomic, \
        write_text_atomic
    from .synth import _STEM_RE, _prepare_out, _raw_toml, _write_png, distance_range_mm, hot_pixels
    from .synth_rigs import _folders, rig_toml, truth_cameras

    out_dir = Path(out_dir)
    cameras, reference = cfg.cameras()
    folders = _folders(cameras)
    _prepare_out(out_dir, force, [f for fs in folders.values() for f in fs])
    if raw is not None and not any(c.kind == "tof" for c in cameras.values()):
        raise InputError(f"synth: --raw: the {cfg.rig} rig has no ToF camera")
    for name in cameras:  # stale truth maps of an earlier scene set
        d = out_dir / "truth" / name
        if d.is_dir():
            for p in d.iterdir():
                if _STEM_RE.match(p.stem + ".png") and p.suffix == ".npy":
                    p.unlink()
    scfg = cfg.synth
    floating = None
    if ois is not None:
        floating = reference if ois.camera is None else ois.camera
        if floating not in cameras or cameras[floating].kind != "color":
            raise InputError(f"synth: --ois: no colour camera {floating!r} in the {cfg.rig} rig "
                             f"(cameras: {', '.join(cameras)})")
        if cameras[floating].model.lens_model == "fisheye":
            raise InputError(f"synth: --ois: camera {floating!r} is a fisheye; the floating camera must be an "
                             "OpenCV-model lens")
        d = out_dir / "truth" / "ois"
        if d.is_dir():
            for p in d.iterdir():
                if p.suffix == ".json":
                    p.unlink()
    depth_model = true_depth_model(scfg)
    files: dict[str, str] = {}
    views = []
    for i in range(scfg.n_views):
        stem = f"{i:04d}"
        scene = make_scene(scfg, cameras, view=i)
        n_color = n_tof = 0
        truth_files = {}
        shot = dict(cameras)
        shot_truth = None
        if floating is not None:
            shot[floating], moved = ois_camera(cameras[floating], ois, seed=scfg.seed, view=i,
                                               scale=getattr(cfg, "scale", 1.0))
            shot_truth = _shot_truth(shot[floating], reference, moved, stem)
            rel = f"truth/ois/{stem}.json"
            write_json_atomic(out_dir / rel, shot_truth)
            files[rel] = sha256_file(out_dir / rel)
        for name, cam in shot.items():
            if cam.kind == "color":
                rng = np.random.default_rng([scfg.seed, 100 + n_color, i]) if scfg.noise else None
                images = (render_scene_color(cam.model, cam.R_ref_cam, cam.t_ref_cam_mm, scene, scfg, rng),)
                n_color += 1
            else:
                rng = np.random.default_rng([scfg.seed, 200 + n_tof, i]) if scfg.noise else None
                hot = hot_pixels(scfg, size=cam.model.image_size, index=n_tof) if scfg.noise else None
                images = render_scene_tof(cam.model, cam.R_ref_cam, cam.t_ref_cam_mm, scene, scfg, rng, hot,
                                          depth_model=depth_model)
                n_tof += 1
            for sub, img in zip(folders[name], images):
                path = out_dir / sub / f"{stem}.png"
                _write_png(path, img)
                files[f"{sub}/{path.name}"] = sha256_file(path)
            z = true_depth(cam.model, cam.R_ref_cam, cam.t_ref_cam_mm, scene)
            rel = f"truth/{name}/{stem}.npy"
            write_bytes_atomic(out_dir / rel, _npy_bytes(z))
            files[rel] = sha256_file(out_dir / rel)
            truth_files[name] = rel
        if raw is not None:  # the first ToF camera's raw frames of this scene
            from .synth import write_raw_arrays
            from .synth_raw import render_raw_bands

            cam = next(c for c in shot.values() if c.kind == "tof")
            rng = np.random.default_rng([scfg.seed, 300, i]) if scfg.noise else None
            bands = scene_tof_bands(cam.model, cam.R_ref_cam, cam.t_ref_cam_mm, scene, scfg)
            write_raw_arrays(out_dir, stem, *render_raw_bands(bands, cam.model, scfg, raw, rng,
                                                              depth_model=depth_model), files)
        views.append({"view": stem, "scene": scene.to_dict(), "truth_depth": truth_files})
        if shot_truth is not None:
            views[-1]["ois"] = shot_truth
        if on_view is not None:
            on_view(i + 1, scfg.n_views)
    near, far = distance_range_mm(scfg)
    synth = cfg.to_dict()
    synth["scene"] = True
    if ois is not None:
        synth["ois"] = {**ois.to_dict(), "camera": floating}
    synth["resolved"] = {"distance_mm": [near, far], "wall_distance_mm": scene_wall_mm(scfg),
                         "image_sizes": {n: list(c.model.image_size) for n, c in cameras.items()}}
    truth = {"schema": SCHEMA, "schema_version": 2, "kind": "truth",
             "rig": {"reference": reference, "cameras": list(cameras)},
             "cameras": truth_cameras(cfg, cameras, reference), "views": views, "synth": synth,
             "truth_depth": {"kind": "z", "unit": "mm", "dtype": "float32",
                             "where": "pixel centres, each camera's own frame"},
             "files": files}
    if raw is not None:
        from .synth import raw_truth_entry

        truth["raw"] = raw_truth_entry(raw)
    write_text_atomic(out_dir / "rig.toml", rig_toml(cfg, cameras, scene=True) + ("" if raw is None else _raw_toml(raw)))
    truth["provenance"] = provenance(options=synth, argv=argv)
    write_json_atomic(out_dir / "truth.json", truth)
    if ois is not None:
        from .formats.results import write_results

        write_results(out_dir / "calib.json", offline_calibration(truth, argv=argv))
    return truth


def _npy_bytes(a: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()
