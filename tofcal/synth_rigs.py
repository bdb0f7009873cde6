"""Synthetic N-camera rigs with known ground truth: ``pair``, ``robot`` and ``phone``.

``pair`` is :mod:`tofcal.synth`'s RGB-ToF rig (``synthesize`` writes it, results schema
v1). ``robot`` (two colour cameras ``left`` / ``right`` and a ToF ``tof``) and ``phone``
(a main colour camera ``main``, an ultra-wide fisheye ``wide`` and a ToF ``tof``) are
rendered by the same code (:func:`tofcal.synth.render_color`,
:func:`tofcal.synth.render_tof_camera`) into the named-camera capture layout, with a truth
file in results schema v2 (/work/coord/SCHEMA-V2.md, docs/synth.md). The world frame is
the reference camera's (``left`` / ``main``); frames and units as docs/conventions.md.

Public API: :data:`RIGS`, :func:`rig_preset`, :func:`plan_views`, :class:`RigSynthConfig`,
:func:`render_rig_view`, :func:`rig_truth_dict`, :func:`rig_toml`, :func:`synthesize_rig`.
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
from .synth import RigCamera, RigPose, SynthConfig, ViewPlan, true_depth_model

RIGS = ("pair", "robot", "phone")


def _camera(size: tuple[int, int], scale: float, *, fx: float, fy: float, cx: float, cy: float,
            dist: tuple[float, ...], lens_model: str = "opencv5", name: str) -> CameraModel:
    """Intrinsics given at ``size``, for the image ``scale`` times as large (pixel-centre
    convention: f * s, (c + 0.5) * s - 0.5; the distortion does not change)."""
    w, h = max(1, int(round(size[0] * scale))), max(1, int(round(size[1] * scale)))
    if w < 32 or h < 32:
        raise InputError(f"synth: camera {name} would be {w}x{h} px at scale {scale:g}; "
                         "it must be at least 32x32")
    sx, sy = w / size[0], h / size[1]
    return CameraModel(image_size=(w, h), fx=fx * sx, fy=fy * sy, cx=(cx + 0.5) * sx - 0.5,
                       cy=(cy + 0.5) * sy - 0.5, dist=dist, lens_model=lens_model, name=name)


def _R_deg(*rvec_deg: float) -> np.ndarray:
    from .geometry import R_from_rvec

    return R_from_rvec(np.radians(rvec_deg))


def _robot(scale: float) -> dict[str, RigCamera]:
    # two 1280x960 colour cameras ~70 deg wide, 60 mm apart, 0.74 deg between them; a
    # 176x144 ToF (59 x 50 deg) 40 mm below the left one, 0.71 deg off
    left = _camera((1280, 960), scale, fx=914.2, fy=913.6, cx=643.1, cy=478.9,
                   dist=(-0.118, 0.052, 3e-4, -2e-4, 0.0), name="left")
    right = _camera((1280, 960), scale, fx=917.5, fy=916.8, cx=636.4, cy=483.2,
                    dist=(-0.112, 0.047, -2e-4, 4e-4, 0.0), name="right")
    tof = _camera((176, 144), scale, fx=154.8, fy=154.5, cx=88.6, cy=71.2,
                  dist=(-0.09, 0.03, 2e-4, -3e-4, 0.0), name="tof")
    return {"left": RigCamera("left", "color", left),
            "right": RigCamera("right", "color", right, _R_deg(0.35, -0.6, 0.25), [60.2, 0.4, -0.8]),
            "tof": RigCamera("tof", "tof", tof, _R_deg(-0.5, 0.4, -0.3), [1.2, 40.5, 1.8])}


def _phone(scale: float) -> dict[str, RigCamera]:
    # main 4000x3000, 65 deg wide; ultra-wide fisheye (Kannala-Brandt) 120 deg wide at
    # 2000x1500; ToF 640x480, 80 x 64 deg; 13-15 mm apart on the phone's back
    main = _camera((4000, 3000), scale, fx=3139.0, fy=3138.2, cx=2004.3, cy=1493.6,
                   dist=(-0.04, 0.09, 1e-4, -2e-4, -0.05), name="main")
    wide = _camera((2000, 1500), scale, fx=912.4, fy=912.0, cx=1001.7, cy=748.2,
                   dist=(0.05, -0.01, 0.004, -0.001), lens_model="fisheye", name="wide")
    tof = _camera((640, 480), scale, fx=381.2, fy=381.0, cx=321.4, cy=238.7,
                  dist=(-0.18, 0.07, 3e-4, -2e-4, -0.01), name="tof")
    return {"main": RigCamera("main", "color", main),
            "wide": RigCamera("wide", "color", wide, _R_deg(0.6, -0.4, 0.9), [0.6, 14.2, -0.4]),
            "tof": RigCamera("tof", "tof", tof, _R_deg(-0.3, 0.7, -0.5), [11.8, 6.5, 0.9])}


def rig_preset(name: str, *, scale: float = 1.0) -> tuple[dict[str, RigCamera], str]:
    """(cameras in rig order, reference camera name) of a named synthetic rig.

    name : ``pair`` (the RGB-ToF pair of :func:`tofcal.synth.true_rig` at its default sizes),
    ``robot`` or ``phone`` (docs/synth.md gives their values). scale : every image size
    times ``scale``, intrinsics scaled with it (e.g. 0.2 renders the phone's main camera at
    800x600). InputError for an unknown rig or a scale that makes an image smaller than 32 px.
    """
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
        raise InputError(f"synth: scale must be a positive number, got {scale!r}")
    if name == "pair":
        from .synth import pair_cameras, true_rig

        base = SynthConfig()
        rgb, tof = ((int(round(w * scale)), int(round(h * scale))) for w, h in (base.rgb_size, base.tof_size))
        return pair_cameras(true_rig(SynthConfig(rgb_size=rgb, tof_size=tof))), "rgb"
    if name == "robot":
        return _robot(float(scale)), "left"
    if name == "phone":
        return _phone(float(scale)), "main"
    raise InputError(f"synth: unknown rig {name!r}; known: {', '.join(RIGS)}")


# --- which views miss which camera ------------------------------------------------------

_SPECIAL_VIEWS: dict[str, list[ViewPlan]] = {
    "robot": [ViewPlan("left", ("left", "right"), ("tof",), stratified=False, role="colour_not_tof"),
              ViewPlan("left", ("left",), ("right",), stratified=False, role="left_not_right"),
              ViewPlan("right", ("right",), ("left",), stratified=False, role="right_not_left")],
    "phone": [ViewPlan("wide", ("wide",), ("main",), stratified=False, role="wide_not_main"),
              ViewPlan("tof", ("tof",), ("main",), stratified=False, role="tof_not_main"),
              # the ultra-wide's outer field (35-58 deg off axis), where a fisheye lens departs
              # most from a pinhole: what the fisheye model is there for
              ViewPlan("wide", ("wide",), ("main",), stratified=False, role="wide_edge", off_axis_deg=(35.0, 58.0),
                       face_camera=True),
              ViewPlan("wide", ("wide",), ("main",), stratified=False, role="wide_edge", off_axis_deg=(35.0, 58.0),
                       face_camera=True)],
}


def plan_views(rig: str, cameras: dict[str, RigCamera], reference: str, n_views: int, *,
               partial: int = 0) -> list[ViewPlan]:
    """What each of ``n_views`` views must show.

    Most views are seen whole by every camera (board centre stratified over the reference
    image, as for the pair). Spread among them, ``max(1, n // 7)`` rounds of the rig's
    special views (at most half of the set) leave a camera out on purpose: robot
    ``colour_not_tof``, ``left_not_right``, ``right_not_left``; phone ``wide_not_main``,
    ``tof_not_main`` and twice ``wide_edge`` (the board 35-58 deg off the ultra-wide's axis,
    facing it: the outer field where the fisheye model matters). View 0 is always
    seen by every camera, so the set ties every camera to the reference.
    partial : the last ``partial`` views (coded boards) show the board partly outside the
    reference camera's image (``SynthConfig.partial_outside`` of its area, role
    ``partial``); the other cameras see what they see. The special views are spread over
    the other ``n_views - partial``.
    """
    partial = int(partial)
    if not 0 <= partial <= n_views:
        raise InputError(f"synth: partial views must be between 0 and the {n_views} views, got {partial}")
    n_whole = n_views - partial
    everyone = ViewPlan(reference, tuple(cameras))
    specials = _SPECIAL_VIEWS.get(rig, [])
    k = min(len(specials) * max(1, n_whole // 7), n_whole // 2) if specials else 0
    plans = [everyone] * n_whole
    for i in range(k):
        plans[int(round((i + 0.5) * n_whole / k))] = specials[i % len(specials)]
    return plans + [ViewPlan(reference, (), stratified=False, partial=(reference,), role="partial")] * partial


# --- configuration ----------------------------------------------------------------------


@dataclass(frozen=True)
class RigSynthConfig:
    """A synthetic capture set of a named rig (same config => same bytes).

    rig : one of :data:`RIGS`. scale : image sizes of robot / phone times ``scale`` (the
    pair's sizes are ``synth.rgb_size`` / ``synth.tof_size`` instead). synth : every other
    knob (board, views, seed, noise, depth model and kind, image formation), shared by all
    cameras; its ``rgb_size`` / ``tof_size`` apply to the pair only.
    """

    rig: str = "pair"
    scale: float = 1.0
    synth: SynthConfig = field(default_factory=SynthConfig)

    def __post_init__(self) -> None:
        if self.rig not in RIGS:
            raise InputError(f"synth: unknown rig {self.rig!r}; known: {', '.join(RIGS)}")
        if self.rig == "pair" and self.scale != 1.0:
            raise InputError("synth: --scale applies to the robot and phone rigs; the pair's sizes are "
                             "--rgb-size and --tof-size")
        rig_preset(self.rig, scale=self.scale)  # the sizes are valid
        object.__setattr__(self, "scale", float(self.scale))

    def to_dict(self) -> dict[str, Any]:
        """The truth file's ``synth`` block: ``rig``, ``scale`` and the SynthConfig fields that
        apply (robot / phone leave out the pair's ``rgb_size`` / ``tof_size``)."""
        d = {"rig": self.rig, "scale": self.scale, **self.synth.to_dict()}
        if self.rig != "pair":
            d.pop("rgb_size"), d.pop("tof_size")
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RigSynthConfig":
        return cls(rig=d.get("rig", "pair"), scale=float(d.get("scale", 1.0)), synth=SynthConfig.from_dict(d))

    def cameras(self) -> tuple[dict[str, RigCamera], str]:
        """(cameras, reference) this config renders."""
        if self.rig == "pair":
            from .synth import pair_cameras, true_rig

            return pair_cameras(true_rig(self.synth)), "rgb"
        return rig_preset(self.rig, scale=self.scale)


# --- rendering and writing --------------------------------------------------------------


def render_rig_view(pose: RigPose, cameras: dict[str, RigCamera], cfg: SynthConfig, *, view: int,
                    depth_model: DepthModel) -> dict[str, Any]:
    """One view of every camera: {name: (h, w, 3) uint8 BGR} for colour cameras and
    {name: (ir (h, w) uint16, depth (h, w) uint16 mm)} for ToF cameras.

    Every camera gets its image whether or not it sees the board. The i-th colour camera's
    noise comes from (seed, 100 + i, view), the j-th ToF camera's from (seed, 200 + j, view)
    and its hot pixels from :func:`tofcal.synth.hot_pixels` (index j): the pair's streams.
    """
    from .synth import hot_pixels, render_color, render_tof_camera

    out: dict[str, Any] = {}
    n_color = n_tof = 0
    for name, cam in cameras.items():
        if cam.kind == "color":
            rng = np.random.default_rng([cfg.seed, 100 + n_color, view]) if cfg.noise else None
            out[name] = render_color(cam.model, cam.R_ref_cam, cam.t_ref_cam_mm, pose.R_ref_board,
                                     pose.t_ref_board_mm, cfg, rng)
            n_color += 1
        else:
            rng = np.random.default_rng([cfg.seed, 200 + n_tof, view]) if cfg.noise else None
            hot = hot_pixels(cfg, size=cam.model.image_size, index=n_tof) if cfg.noise else None
            out[name] = render_tof_camera(cam.model, cam.R_ref_cam, cam.t_ref_cam_mm, pose.R_ref_board,
                                          pose.t_ref_board_mm, cfg, rng, hot, depth_model=depth_model)
            n_tof += 1
    return out


def _folders(cameras: dict[str, RigCamera]) -> dict[str, tuple[str, ...]]:
    """Capture folders per camera (SCHEMA-V2 layout): a colour camera's images in a folder
    named like it; the single ToF camera's in ir/ and depth/ (a second one: <name>.ir, ...)."""
    out: dict[str, tuple[str, ...]] = {}
    tofs = [n for n, c in cameras.items() if c.kind == "tof"]
    for name, cam in cameras.items():
        if cam.kind == "color":
            out[name] = (name,)
        elif name == tofs[0]:
            out[name] = ("ir", "depth")
        else:
            out[name] = (f"{name}.ir", f"{name}.depth")
    return out


def rig_toml(cfg: RigSynthConfig, cameras: dict[str, RigCamera], *, scene: bool = False) -> str:
    """rig.toml of an N-camera set: board, [depth], one [cameras.<name>] table per camera
    (rig order) with its kind and lens model, and the folders of a second ToF camera.
    ``scene``: a scene set (tofcal.synth_scene), which has no board."""
    folders = _folders(cameras)
    if scene:
        lines = [f"# Scene set rendered by `tofcal synth --scene --rig {cfg.rig}`; ground truth in truth.json "
                 "and truth/.", "", "[depth]", "unit_mm = 1.0", f'kind = "{cfg.synth.depth_kind}"']
    else:
        lines = [f"# Capture set rendered by `tofcal synth --rig {cfg.rig}`; ground truth in truth.json.",
                 f'board = "{cfg.synth.board_obj.spec}"', "", "[depth]", "unit_mm = 1.0",
                 f'kind = "{cfg.synth.depth_kind}"']
    for name, cam in cameras.items():
        lines += ["", f"[cameras.{name}]", f'kind = "{cam.kind}"', f'lens_model = "{cam.model.lens_model}"']
        if cam.kind == "tof" and folders[name] != ("ir", "depth"):
            lines += [f'ir = "{folders[name][0]}"', f'depth = "{folders[name][1]}"']
    return "\n".join(lines) + "\n"


def truth_cameras(cfg: RigSynthConfig, cameras: dict[str, RigCamera], reference: str) -> dict[str, Any]:
    """The truth file's ``cameras`` block: per camera kind, image_size, lens_model, K, dist,
    extrinsics {to, R, t_mm, rvec} (X_<reference> = R X_<name> + t) and for ToF cameras the
    true depth_model {kind, scale, offset_mm, valid_range_mm} and depth_kind."""
    from .geometry import rvec_from_R
    from .synth import distance_range_mm

    scfg = cfg.synth
    near, far = distance_range_mm(scfg)
    depth_model = true_depth_model(scfg)
    cams: dict[str, Any] = {}
    for name, cam in cameras.items():
        c = {"kind": cam.kind, **cam.model.to_dict(),
             "extrinsics": {"to": reference, "R": cam.R_ref_cam.tolist(), "t_mm": cam.t_ref_cam_mm.tolist(),
                            "rvec": rvec_from_R(cam.R_ref_cam).tolist()}}
        if cam.kind == "tof":
            c["depth_model"] = {**depth_model.to_dict(), "valid_range_mm": [near, far]}
            c["depth_kind"] = scfg.depth_kind
        cams[name] = c
    return cams


def rig_truth_dict(cfg: RigSynthConfig, cameras: dict[str, RigCamera], reference: str,
                   poses: list[RigPose]) -> dict[str, Any]:
    """The ground truth in results schema v2, kind "truth", without ``files`` / provenance.

    cameras.<name>: kind, image_size, lens_model, K, dist, extrinsics {to, R, t_mm, rvec}
    (X_<reference> = R X_<name> + t) and for ToF cameras depth_model {kind, scale,
    offset_mm, valid_range_mm} and depth_kind. views: view, R_<ref>_board,
    t_<ref>_board_mm, points_px {camera: (N, 2) true projections of
    ``Board.object_points()``} for the cameras in ``visible`` (those that see the whole
    printed pattern), and how the pose was drawn (anchor, role, distance_mm, tilt_deg,
    roll_deg, incidence_deg, all from the anchor camera). Coded boards also: ``partial``
    (the view shows the board partly outside the reference image) and ``visible_ids``
    {camera: ids of the board points its image shows} for every camera.
    """
    from .formats.results import SCHEMA
    from .geometry import project_points, transform
    from .synth import distance_range_mm, visible_ids, wall_distance_mm

    scfg = cfg.synth
    board = scfg.board_obj
    near, far = distance_range_mm(scfg)
    cams = truth_cameras(cfg, cameras, reference)
    obj = board.object_points()
    views = []
    for i, p in enumerate(poses):
        pts_ref = transform(p.R_ref_board, p.t_ref_board_mm, obj)
        in_cam = {name: pts_ref if cam.is_reference_frame else (pts_ref - cam.t_ref_cam_mm) @ cam.R_ref_cam
                  for name, cam in cameras.items()}
        points = {name: project_points(in_cam[name], cameras[name].model).tolist() for name in p.visible}
        extra: dict[str, Any] = {}
        if board.coded:
            seen = {name: visible_ids(in_cam[name], cam.model).tolist() for name, cam in cameras.items()}
            extra = {"partial": p.role == "partial", "visible_ids": seen}
        views.append({"view": f"{i:04d}", f"R_{reference}_board": p.R_ref_board.tolist(),
                      f"t_{reference}_board_mm": p.t_ref_board_mm.tolist(), "points_px": points,
                      "visible": list(p.visible), "anchor": p.anchor, "role": p.role,
                      "distance_mm": p.distance_mm, "tilt_deg": p.tilt_deg, "roll_deg": p.roll_deg,
                      "incidence_deg": p.incidence_deg, **extra})
    synth = cfg.to_dict()
    synth["resolved"] = {"distance_mm": [near, far], "wall_distance_mm": wall_distance_mm(scfg),
                         f"wall_plane_{reference}": {"normal": [0.0, 0.0, 1.0], "z_mm": wall_distance_mm(scfg)},
                         "image_sizes": {n: list(c.model.image_size) for n, c in cameras.items()}}
    return {"schema": SCHEMA, "schema_version": 2, "kind": "truth", "board": board.to_dict(),
            "rig": {"reference": reference, "cameras": list(cameras)}, "cameras": cams, "views": views,
            "synth": synth}


def _check_ties(poses: list[RigPose], cameras: dict[str, RigCamera], reference: str) -> None:
    """InputError unless every view is seen by a camera and shared views tie every camera
    to the reference (directly or through other cameras)."""
    linked, frontier = {reference}, [reference]
    for i, p in enumerate(poses):
        if not p.visible and p.role != "partial":  # a partial view is seen in part by design
            raise InputError(f"synth: view {i:04d} is seen by no camera")
    while frontier:
        a = frontier.pop()
        for p in poses:
            if a in p.visible:
                for b in p.visible:
                    if b not in linked:
                        linked.add(b)
                        frontier.append(b)
    missing = [n for n in cameras if n not in linked]
    if missing:
        raise InputError(f"synth: no shared views tie {', '.join(missing)} to {reference}")


def synthesize_rig(cfg: RigSynthConfig, out_dir: str | os.PathLike, *, force: bool = False,
                   on_view: Callable[[int, int], None] | None = None,
                   argv: list[str] | None = None, raw: Any = None) -> dict[str, Any]:
    """Render the capture set of ``cfg`` into ``out_dir``; returns the truth dict written.

    ``pair`` is :func:`tofcal.synth.synthesize` (rgb/, ir/, depth/, truth schema v1). The
    other rigs write one folder per colour camera (``left/``, ``right/`` or ``main/``,
    ``wide/``), the ToF's ``ir/`` and ``depth/``, ``rig.toml`` with a [cameras.<name>]
    table per camera and ``truth.json`` (schema v2, :func:`rig_truth_dict`, plus ``files``:
    sha256 of every image, and provenance). Every camera gets an image in every view, seen
    or not. Refuses a non-empty ``out_dir`` unless ``force`` (then only the NNNN.png views
    of the earlier set are deleted). ``on_view(done, total)`` after each view. ``raw`` (a
    :class:`tofcal.synth_raw.RawSpec`): also the ToF camera's raw four-bucket frames
    (raw/<stem>.npy) and their truth (truth/raw/, truth/raw_mixed/), and rig.toml's [tof].
    """
    from .formats.results import provenance, sha256_file, write_json_atomic, write_text_atomic
    from .synth import _prepare_out, _raw_toml, _write_png, _write_raw_view, raw_truth_entry, sample_rig_poses, synthesize

    if cfg.rig == "pair":
        return synthesize(cfg.synth, out_dir, force=force, on_view=on_view, argv=argv, raw=raw)
    out_dir = Path(out_dir)
    cameras, reference = cfg.cameras()
    folders = _folders(cameras)
    _prepare_out(out_dir, force, [f for fs in folders.values() for f in fs])
    scfg = cfg.synth
    poses = sample_rig_poses(scfg, cameras, plan_views(cfg.rig, cameras, reference, scfg.n_views,
                                                       partial=scfg.partial_views))
    _check_ties(poses, cameras, reference)
    truth = rig_truth_dict(cfg, cameras, reference, poses)
    depth_model = true_depth_model(scfg)
    files: dict[str, str] = {}
    for i, pose in enumerate(poses):
        images = render_rig_view(pose, cameras, scfg, view=i, depth_model=depth_model)
        for name, img in images.items():
            for sub, a in zip(folders[name], img if cameras[name].kind == "tof" else (img,)):
                path = out_dir / sub / f"{i:04d}.png"
                _write_png(path, a)
                files[f"{sub}/{path.name}"] = sha256_file(path)
        if raw is not None:
            for name, cam in cameras.items():
                if cam.kind == "tof":
                    _write_raw_view(out_dir, f"{i:04d}", cam.model, cam.R_ref_cam, cam.t_ref_cam_mm, pose.R_ref_board,
                                    pose.t_ref_board_mm, scfg, raw, files, view=i, depth_model=depth_model)
        if on_view is not None:
            on_view(i + 1, len(poses))
    write_text_atomic(out_dir / "rig.toml", rig_toml(cfg, cameras) + ("" if raw is None else _raw_toml(raw)))
    if raw is not None:
        truth["raw"] = raw_truth_entry(raw)
    truth["files"] = files
    truth["provenance"] = provenance(board=scfg.board_obj, options=cfg.to_dict(), argv=argv)
    write_json_atomic(out_dir / "truth.json", truth)
    return truth
