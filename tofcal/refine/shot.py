"""Per-shot refinement of a floating (OIS) camera from the scene itself (``tofcal refine``).

A phone's main camera floats: between shots its principal point, focal length, distortion and
pose move. The ToF camera and a bridge camera (the ultra-wide) are rigid and calibrated
offline. For one shot (:func:`refine_shot`, pure on arrays):

1. the ToF depth, corrected with the calibration's depth model, gives 3-D points; mixed pixels
   at depth edges, low-confidence pixels and points the bridge does not see (z-buffered) are
   left out;
2. each point's pixel in the bridge is moved into the floating camera by dense optical flow
   between the two images resampled into one virtual pinhole (:mod:`tofcal.refine.flow`),
   kept only where the flow is textured and forward-backward consistent;
3. cv2.solvePnPRansac with the offline intrinsics removes occlusions, flow errors and ToF
   outliers (and is itself the pose-only baseline), then Levenberg-Marquardt
   (:func:`tofcal.solve.lm.levenberg_marquardt`) over fx, fy, cx, cy, k1 k2 p1 p2 k3 and the
   pose, from the offline values, Huber loss, ToF confidence as weights, with priors on what
   does not move (the aspect fx / fy, the optical centre, the tangential p1 p2) and weak ones on k2, k3.
   A parameter the shot does not determine is held at its offline value (named in
   ``warnings``); a shot that determines nothing (a flat wall, no texture, too few inliers)
   raises :class:`RefineError` with the reason.

Frames and units: docs/conventions.md; the method and what it achieves: docs/refine.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..camera import CameraModel
from ..errors import InputError, SolveError
from ..projection import project_board

#: the floating camera's parameters, in the order of the solve
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")
REASONS = ("points", "texture", "flat", "inliers")
#: after the first solve, the inliers are chosen again with the refined camera this many times
#: (three: five or a 4 px gate changed nothing measurable on the 12 MP shots)
REGATE_PASSES = 3


class RefineError(SolveError):
    """A shot that cannot determine the floating camera; ``reason`` is one of
    :data:`REASONS`: ``points`` (too few valid ToF points seen by the bridge), ``texture``
    (too few points where the images have texture for the flow), ``flat`` (the points lie on
    one plane: a flat wall), ``inliers`` (too few RANSAC inliers)."""

    def __init__(self, message: str, *, reason: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class RefineOptions:
    """flow_method : ``dis`` (default) or ``farneback`` (docs/refine.md compares them);
    fb_max_px : forward-backward flow consistency (px of the virtual view) a point must meet;
    min_texture : smallest structure-tensor eigenvalue (grey levels^2 / px^2) of the bridge
    image at a point for its flow to count, over texture_window_px (px of V; docs/refine.md measures
    larger ones); min_confidence : ToF confidence below this is left
    out (the amplitude stands in as A / (A + 20) without a confidence map); edge_threshold :
    relative depth jump that marks mixed pixels (as tofcal register's); ransac_px : RANSAC's
    reprojection threshold; min_inliers : fewer RANSAC inliers refuse the shot; min_relief :
    the points' RMS distance from their best plane over their median depth below this is a
    flat scene (refused); huber_px : the Huber loss's scale in units of the flow noise;
    prior_aspect : sigma of fx / fy about the offline aspect; prior_centre_mm : sigma of the
    optical centre about its offline position (an OIS lens moves by micrometres);
    prior_dist : sigmas of k2, p1, p2, k3 about the offline values (k2, k3 weak; p1, p2 tight:
    the tangential distortion is the lens's own decentering, which a micrometre OIS shift does not
    change to first order, and left free it trades with the tilt and the principal point, which
    move a pinhole image almost alike: docs/refine.md measures it); prior_from_offline : the
    parameters (of prior_dist) whose prior sigma is the offline calibration's own standard error
    when it has one (``std.dist``), else prior_dist's value; max_std : the
    largest standard error (fx, fy relative; cx, cy px; k1) that still counts as determined;
    undetermined_ratio : a prior-held parameter whose standard error stays above this share of
    its prior sigma is not determined by the shot (held at the offline value); iterations :
    flow passes (the second resamples with the first pass's refined model; measured no better);
    flow_scale : the virtual view's size against the floating image (0: auto, at most
    max_flow_px wide: a 12 MP floating image is matched on its half-resolution level, low-passed
    first, where the scene's texture has the pixel scale the texture window, the DIS patch and the
    thresholds were measured at, docs/refine.md); patch_px : DIS patch size (0: auto, patch_bridge_px bridge pixels across,
    :func:`flow_geometry`); blur : the floating image is blurred by ``blur sqrt(s^2 - 1)`` px
    (s: V pixels per bridge pixel) to match the resampled bridge image's softness (0: not)."""

    flow_method: str = "dis"
    fb_max_px: float = 0.5
    min_texture: float = 4.0
    texture_window_px: int = 7
    min_confidence: float = 0.5
    edge_threshold: float = 0.03
    ransac_px: float = 2.0
    min_inliers: int = 200
    min_relief: float = 0.02
    huber_px: float = 2.0
    prior_aspect: float = 1e-5
    prior_centre_mm: float = 0.1
    prior_dist: tuple[tuple[str, float], ...] = (("k2", 0.02), ("p1", 2e-5), ("p2", 2e-5), ("k3", 0.05))
    prior_from_offline: tuple[str, ...] = ("p1", "p2")
    max_std: tuple[tuple[str, float], ...] = (("fx", 0.005), ("fy", 0.005), ("cx", 2.0), ("cy", 2.0), ("k1", 0.02))
    undetermined_ratio: float = 0.5
    iterations: int = 1
    flow_scale: float = 0.0
    max_flow_px: int = 2000
    patch_px: int = 0
    patch_bridge_px: float = 7.0
    blur: float = 0.5

    def __post_init__(self) -> None:
        from .flow import FLOW_METHODS

        if self.flow_method not in FLOW_METHODS:
            raise InputError(f"refine: unknown flow method {self.flow_method!r}; known: {', '.join(FLOW_METHODS)}")
        for k in ("fb_max_px", "ransac_px", "huber_px", "prior_aspect", "prior_centre_mm"):
            if not float(getattr(self, k)) > 0:
                raise InputError(f"refine: {k} must be positive, got {getattr(self, k)}")
        for n, sd in self.prior_dist:
            if n not in INTRINSIC_NAMES[4:] or not float(sd) > 0:
                raise InputError(f"refine: prior_dist needs positive sigmas of k1 k2 p1 p2 k3, got {n}={sd}")
        known = {n for n, _ in self.prior_dist}
        for n in self.prior_from_offline:
            if n not in known:
                raise InputError(f"refine: prior_from_offline names {n!r}, which has no prior in prior_dist")
        if int(self.min_inliers) < 20:
            raise InputError(f"refine: min_inliers must be at least 20, got {self.min_inliers}")
        if int(self.texture_window_px) < 3:
            raise InputError(f"refine: texture_window_px must be at least 3, got {self.texture_window_px}")
        if int(self.iterations) < 1:
            raise InputError(f"refine: iterations must be at least 1, got {self.iterations}")


@dataclass
class ShotRefinement:
    """One shot's floating camera.

    model : the refined CameraModel; R_ref_cam, t_ref_cam_mm : its refined pose
    (X_ref = R X_cam + t); offline, R_ref_cam_offline, t_ref_cam_offline_mm : the offline
    ones; std : standard errors {fx, fy, cx, cy (px), k1, k2, p1, p2, k3, rvec_deg (3,),
    t_mm (3,)} (parameters held at the offline value have 0); held : the parameters held at
    their offline value; inliers / n_pairs : RANSAC inliers of the point pairs; residual_px :
    RMS reprojection residual of the inliers; flow_method; warnings; pnp_R_ref_cam,
    pnp_t_ref_cam_mm : the pose-only baseline (cv2.solvePnPRansac with the offline
    intrinsics, refined on its inliers); points_ref_mm / pixels_px : the inlier pairs.
    """

    camera: str
    bridge: str
    tof: str
    reference: str
    model: CameraModel
    R_ref_cam: np.ndarray
    t_ref_cam_mm: np.ndarray
    offline: CameraModel
    R_ref_cam_offline: np.ndarray
    t_ref_cam_offline_mm: np.ndarray
    std: dict[str, Any]
    held: tuple[str, ...]
    inliers: int
    n_pairs: int
    residual_px: float
    flow_method: str
    warnings: list[str] = field(default_factory=list)
    pnp_R_ref_cam: np.ndarray | None = None
    pnp_t_ref_cam_mm: np.ndarray | None = None
    points_ref_mm: np.ndarray = field(default=None, repr=False)
    pixels_px: np.ndarray = field(default=None, repr=False)
    stats: dict[str, Any] = field(default_factory=dict)

    def refine_block(self) -> dict[str, Any]:
        """The ``refine`` block of the shot's calibration file."""
        return {"camera": self.camera, "bridge": self.bridge, "tof": self.tof, "inliers": self.inliers,
                "pairs": self.n_pairs, "residual_px": self.residual_px, "flow_method": self.flow_method,
                "held_at_offline": list(self.held), "warnings": list(self.warnings), **self.stats}

    def changes(self) -> dict[str, float]:
        """Refined minus offline: d_fx_px, d_fy_px, d_cx_px, d_cy_px, d_k1 .. d_k3, rotation_deg
        (the angle between the refined and offline orientation), d_t_mm (|translation change|)."""
        from ..geometry import rotation_angle_deg

        m, o = self.model, self.offline
        out = {"d_fx_px": m.fx - o.fx, "d_fy_px": m.fy - o.fy, "d_cx_px": m.cx - o.cx, "d_cy_px": m.cy - o.cy}
        for i, n in enumerate(("k1", "k2", "p1", "p2", "k3")):
            out[f"d_{n}"] = m.dist[i] - o.dist[i]
        out["rotation_deg"] = rotation_angle_deg(self.R_ref_cam, self.R_ref_cam_offline)
        out["d_t_mm"] = float(np.linalg.norm(self.t_ref_cam_mm - self.t_ref_cam_offline_mm))
        return out

    def calibration(self, calib: dict[str, Any]) -> dict[str, Any]:
        """``calib`` (any results layout) as this shot's calibration: a results dict of kind
        rig (schema v2) with the floating camera's K, dist, std and extrinsics refined and the
        ``refine`` block. When the floating camera is the rig's reference its refined frame
        stays the reference: every other camera's extrinsics are re-expressed in it."""
        from ..formats.results import SCHEMA, rig_view
        from ..geometry import rvec_from_R

        rv = rig_view(calib)
        ref = rv["reference"]
        cams = {n: dict(c) for n, c in rv["cameras"].items()}
        if self.camera == ref:
            # X_shot = R_shot_ref X_ref + t: the refined camera's frame is the new reference
            R_shot_ref, t_shot_ref = self.R_ref_cam.T, -self.R_ref_cam.T @ self.t_ref_cam_mm
            for n, c in cams.items():
                if n == ref or "extrinsics" not in c:
                    continue
                e = dict(c["extrinsics"])
                R = R_shot_ref @ np.asarray(e["R"], float)
                t = R_shot_ref @ np.asarray(e["t_mm"], float) + t_shot_ref
                e.update({"to": ref, "R": R.tolist(), "t_mm": t.tolist(), "rvec": rvec_from_R(R).tolist()})
                c["extrinsics"] = e
            ext = {"to": ref, "R": np.eye(3).tolist(), "t_mm": [0.0, 0.0, 0.0], "rvec": [0.0, 0.0, 0.0]}
        else:
            ext = {"to": ref, "R": self.R_ref_cam.tolist(), "t_mm": self.t_ref_cam_mm.tolist(),
                   "rvec": rvec_from_R(self.R_ref_cam).tolist()}
        ext["std_rvec_deg"] = list(self.std["rvec_deg"])
        ext["std_t_mm"] = list(self.std["t_mm"])
        cam = dict(cams[self.camera])
        cam.update(self.model.to_dict())
        cam["extrinsics"] = ext
        cam["std"] = {k: self.std[k] for k in ("fx", "fy", "cx", "cy")} | {
            "dist": [self.std[k] for k in ("k1", "k2", "p1", "p2", "k3")]}
        cams[self.camera] = cam
        return {"schema": SCHEMA, "schema_version": 2, "kind": "rig",
                "rig": {"reference": ref, "cameras": list(cams)}, "cameras": cams,
                "refine": {**self.refine_block(), "changes": self.changes(),
                           "offline": {**self.offline.to_dict(),
                                       "extrinsics": {"to": ref, "R": self.R_ref_cam_offline.tolist(),
                                                      "t_mm": self.t_ref_cam_offline_mm.tolist()}}}}


# --- inputs from a calibration ------------------------------------------------------------------


@dataclass(frozen=True)
class _Rig:
    reference: str
    models: dict[str, CameraModel]
    R_ref: dict[str, np.ndarray]
    t_ref: dict[str, np.ndarray]


def _rig(calib: dict[str, Any], names: tuple[str, ...], source: str) -> _Rig:
    from ..formats.results import rig_view

    rv = rig_view(calib)
    cams = rv["cameras"]
    models, R, t = {}, {}, {}
    for n in names:
        if n not in cams:
            raise InputError(f"{source}: no camera {n!r} (cameras: {', '.join(cams)})")
        if "extrinsics" not in cams[n]:
            raise InputError(f"{source}: camera {n!r} has no extrinsics (pose in the rig)")
        try:
            models[n] = CameraModel.from_dict(cams[n], name=n)
        except InputError as e:
            raise InputError(f"{source}: {e}") from None
        R[n] = np.asarray(cams[n]["extrinsics"]["R"], float)
        t[n] = np.asarray(cams[n]["extrinsics"]["t_mm"], float)
    return _Rig(rv["reference"], models, R, t)


def _offline_priors(calib: dict[str, Any], camera: str, options: RefineOptions) -> RefineOptions:
    """``options`` with the prior sigmas of ``options.prior_from_offline`` taken from the offline
    calibration's standard errors of ``camera`` (``std.dist``, k1 k2 p1 p2 k3) where it has a
    positive one."""
    from dataclasses import replace

    from ..formats.results import rig_view

    sd = (rig_view(calib)["cameras"][camera].get("std") or {}).get("dist")
    if not sd or not options.prior_from_offline:
        return options
    names = INTRINSIC_NAMES[4:]
    pri = []
    for n, s in options.prior_dist:
        j = names.index(n)
        v = float(sd[j]) if j < len(sd) and sd[j] is not None else 0.0
        pri.append((n, v if n in options.prior_from_offline and np.isfinite(v) and v > 0 else float(s)))
    return replace(options, prior_dist=tuple(pri))


def _check_image(img: Any, model: CameraModel, what: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim not in (2, 3) or a.shape[:2] != (model.height, model.width):
        got = f"{a.shape[1]}x{a.shape[0]}" if a.ndim >= 2 else f"of shape {a.shape}"
        raise InputError(f"refine: {what} image is {got} px; the calibration's camera {model.name!r} is "
                         f"{model.width}x{model.height}")
    return a


# --- the correspondences --------------------------------------------------------------------------


def _tof_points(calib, depth_mm, confidence, amplitude, *, tof, bridge, options, source):
    """ToF points in the bridge frame that the bridge sees: (points_bridge (N, 3), weight (N,),
    counts)."""
    from ..depth.register import RegisterOptions, Registration, _visible, register_depth

    reg = Registration.from_calib(calib, tof=tof, to=bridge, source=source)
    d = np.asarray(depth_mm, float)
    w, h = reg.tof_model.image_size
    if d.shape != (h, w):
        raise InputError(f"refine: depth map is {d.shape[1]}x{d.shape[0]} px; the calibration's ToF camera "
                         f"{reg.tof!r} is {w}x{h}")
    ropts = RegisterOptions(edge_threshold=options.edge_threshold)
    r = register_depth(reg, d, options=ropts, source="depth map")
    vis, _ = _visible(r, reg.camera_model, ropts)
    idx = r.point_index
    keep = vis & ~r.edge.ravel()[idx]
    if confidence is not None:
        c = np.asarray(confidence, float)
        if c.shape != d.shape:
            raise InputError(f"refine: confidence map is {c.shape[1]}x{c.shape[0]}, the depth map {w}x{h}")
        wgt = c.ravel()[idx]
    elif amplitude is not None:
        a = np.asarray(amplitude, float)
        if a.shape != d.shape:
            raise InputError(f"refine: amplitude image is {a.shape[1]}x{a.shape[0]}, the depth map {w}x{h}")
        a = np.clip(a.ravel()[idx], 0, None)
        wgt = a / (a + 20.0)
    else:
        wgt = np.ones(len(idx))
    keep &= wgt >= options.min_confidence
    counts = {"tof_valid": int(len(idx)), "tof_edge": int(r.edge.sum()), "seen_by_bridge": int(vis.sum()),
              "tof_points": int(keep.sum())}
    return r.points_mm[keep], wgt[keep], reg.tof, counts


def _virtual(rig: _Rig, camera: str, bridge: str, model: CameraModel, R_ref_cam: np.ndarray, scale: float):
    """V: ``model``'s pinhole K (resampled by ``scale``, pixel centres as docs/conventions.md)
    with the floating camera's orientation R_ref_cam."""
    from .flow import VirtualView

    w, h = model.image_size
    size = (max(16, int(round(w * scale))), max(16, int(round(h * scale))))
    sx, sy = size[0] / w, size[1] / h
    K = np.array([[model.fx * sx, 0.0, (model.cx + 0.5) * sx - 0.5], [0.0, model.fy * sy, (model.cy + 0.5) * sy - 0.5],
                  [0.0, 0.0, 1.0]])
    return VirtualView(K, size, np.eye(3), rig.R_ref[bridge].T @ R_ref_cam)


def flow_geometry(floating: CameraModel, bridge: CameraModel, options: "RefineOptions") -> tuple[float, int]:
    """(scale of V against the floating image, DIS patch size in V px). Auto (options 0): V at
    the floating image's size but at most ``options.max_flow_px`` wide, and patches
    ``options.patch_bridge_px`` bridge pixels across (the bridge is the coarser image: its
    pixels set how much texture a patch holds)."""
    scale = float(options.flow_scale) or min(1.0, float(options.max_flow_px) / floating.width)
    s = floating.fx * scale / bridge.fx  # V pixels per bridge pixel at the centre
    patch = int(options.patch_px) or int(np.clip(round(options.patch_bridge_px * max(s, 1.0)), 8, 64))
    return scale, patch


def _bridge_side(rig, camera, bridge, bridge_img, P_bridge, model, R_ref_cam, options):
    """The bridge's half of a pass: the virtual view, the bridge image resampled into it, the
    points' pixels there, which are inside and which fall on texture."""
    from .flow import grey, resample, resample_map, sample, texture_strength, virtual_pixels

    scale, patch = flow_geometry(model, rig.models[bridge], options)
    view = _virtual(rig, camera, bridge, model, R_ref_cam, scale)
    vb = resample(grey(bridge_img), resample_map(rig.models[bridge], view.R_bridge_v, view.K, view.size))
    p_v = virtual_pixels(P_bridge, view)
    w, h = view.size
    with np.errstate(invalid="ignore"):
        inside = (P_bridge[:, 2] > 0) & (p_v[:, 0] >= 2) & (p_v[:, 0] <= w - 3) & (p_v[:, 1] >= 2) & \
            (p_v[:, 1] <= h - 3)
    tex = sample(texture_strength(vb, window_px=int(options.texture_window_px)), np.where(inside[:, None], p_v, 0.0))[:, 0]
    textured = inside & (tex >= options.min_texture)
    counts = {"flow_size": list(view.size), "patch_px": patch, "in_view": int(inside.sum()),
              "textured": int(textured.sum())}
    return view, vb, p_v, textured, patch, counts


def _pairs(rig, camera, bridge, cam_img, side, model, options):
    """(floating-camera pixels, keep mask, counts) of one pass: the flow from the bridge's
    virtual image to the floating one's (resampled with ``model``, the offline one on the first
    pass), kept where textured and forward-backward consistent."""
    from .flow import dense_flow, floating_pixels, grey, resample, resample_map, sample

    view, vb, p_v, textured, patch, _ = side
    g = grey(cam_img)
    d = float(model.fx / view.K[0, 0])  # floating pixels per V pixel: > 1 when V is a reduced level
    if d > 1.2:  # low-pass before the bilinear reduction (as a pyramid level), or V aliases
        import cv2

        g = cv2.GaussianBlur(g, (0, 0), 0.5 * np.sqrt(d * d - 1.0))
    vf = resample(g, resample_map(model, view.R_floating_v, view.K, view.size))
    # the bridge's image, resampled up, is softer than the floating camera's: blur the latter to
    # match (the scale ratio at the centre), so the flow compares like with like
    s = float(view.K[0, 0] / rig.models[bridge].fx)
    if s > 1.2 and options.blur > 0:
        import cv2

        vf = cv2.GaussianBlur(vf, (0, 0), float(options.blur) * np.sqrt(s * s - 1.0))
    fwd = dense_flow(vb, vf, method=options.flow_method, patch_px=patch)
    bwd = dense_flow(vf, vb, method=options.flow_method, patch_px=patch)
    w, h = view.size
    q_v = p_v + sample(fwd, np.where(textured[:, None], p_v, 0.0))
    ok = textured & (q_v[:, 0] >= 2) & (q_v[:, 0] <= w - 3) & (q_v[:, 1] >= 2) & (q_v[:, 1] <= h - 3)
    back = q_v + sample(bwd, np.where(ok[:, None], q_v, 0.0))
    keep = ok & (np.linalg.norm(back - p_v, axis=1) <= options.fb_max_px)
    return floating_pixels(q_v, view, model), keep, {"flow_consistent": int(keep.sum())}


def _relief(P: np.ndarray) -> float:
    """RMS distance of (N, 3) points from their least-squares plane over their median depth."""
    c = P.mean(axis=0)
    s = np.linalg.svd(P - c, full_matrices=False)[1]
    return float(s[-1] / np.sqrt(len(P)) / max(np.median(P[:, 2]), 1e-9))


# --- the solve ------------------------------------------------------------------------------------


def _pose_pnp(P_ref, q, model, R_ref_cam, t_ref_cam, options):
    """cv2.solvePnPRansac with the offline intrinsics from the offline pose, refined on its
    inliers: (rvec, tvec of X_cam = R X_ref + t, inlier mask)."""
    import cv2

    from ..geometry import pnp_inputs, rvec_from_R

    Pp, qp, K, dist = pnp_inputs(P_ref, q, model)
    R0 = R_ref_cam.T
    rvec0 = rvec_from_R(R0).reshape(3, 1)
    tvec0 = (-R0 @ t_ref_cam).reshape(3, 1)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(Pp, qp, K, dist, rvec0.copy(), tvec0.copy(), useExtrinsicGuess=True,
                                             iterationsCount=300, reprojectionError=float(options.ransac_px),
                                             confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
    mask = np.zeros(len(Pp), bool)
    if not ok or inl is None or len(inl) < 6:
        return rvec0.ravel(), tvec0.ravel(), mask
    mask[inl.ravel()] = True
    rvec, tvec = cv2.solvePnPRefineLM(Pp[mask], qp[mask], K, dist, rvec, tvec)
    return rvec.ravel(), tvec.ravel(), mask


class _Problem:
    """Residuals and Jacobian of the floating camera's solve: data rows (sqrt(w) / sigma_px
    times predicted - observed px) and prior rows; parameters x = intrinsics (9, INTRINSIC_NAMES)
    and pose (rvec, tvec: X_cam = R X_ref + t)."""

    def __init__(self, P, q, w, x_prior, centre_prior_mm, free, *, sigma_px, options):
        self.P, self.q = P, q
        self.sw = np.repeat(np.sqrt(w) / sigma_px, 2)
        self.x0, self.free = np.asarray(x_prior, float).copy(), free
        self.f_scale = float(options.huber_px)
        self.aspect0 = self.x0[0] / self.x0[1]
        self.s_aspect = float(options.prior_aspect)
        self.s_centre = float(options.prior_centre_mm)
        self.dist_priors = [(INTRINSIC_NAMES.index(n), float(s)) for n, s in options.prior_dist]
        self.c0 = np.asarray(centre_prior_mm, float)

    @staticmethod
    def centre(x):
        from ..geometry import R_from_rvec

        return -R_from_rvec(x[9:12]).T @ x[12:15]

    def data(self, x, jac=True):
        from ..solve.lm import project_with_jacobian

        if not jac:
            uv = _project(self.P, x)
            return (uv - self.q).ravel() * self.sw, None
        uv, J = project_with_jacobian(self.P, x[9:12], x[12:15], *x[:4], x[4:9])
        # J columns: rvec, tvec, fx fy cx cy, dist (OpenCV order k1 k2 p1 p2 k3) -> x's order
        J = np.concatenate([J[:, 6:], J[:, :6]], axis=1)
        return (uv - self.q).ravel() * self.sw, J * self.sw[:, None]

    def priors(self, x, jac=True):
        rows, Js = [], []
        n = len(x)
        a = x[0] / x[1]
        rows.append((a - self.aspect0) / self.s_aspect)
        g = np.zeros(n)
        g[0], g[1] = 1 / x[1] / self.s_aspect, -x[0] / x[1] ** 2 / self.s_aspect
        Js.append(g)
        for j, s in self.dist_priors:
            rows.append((x[j] - self.x0[j]) / s)
            g = np.zeros(n)
            g[j] = 1 / s
            Js.append(g)
        c = self.centre(x)
        rows.extend((c - self.c0) / self.s_centre)
        if jac:
            Jc = np.zeros((3, n))
            eps = 1e-7
            for k in range(9, 15):
                xp = x.copy()
                xp[k] += eps
                Jc[:, k] = (self.centre(xp) - c) / eps / self.s_centre
            Js.extend(Jc)
        return np.asarray(rows), (np.asarray(Js) if jac else None)

    def robust(self, r):
        from ..solve.lm import loss_rho

        rg = r.reshape(-1, 2)
        z = np.sum(rg * rg, axis=1) / self.f_scale ** 2
        rho, drho = loss_rho(z, "huber")
        return 0.5 * self.f_scale ** 2 * float(rho.sum()), np.repeat(drho, 2)

    def cost(self, x):
        rd, _ = self.data(x, jac=False)
        rp, _ = self.priors(x, jac=False)
        c, _ = self.robust(rd)
        return c + 0.5 * float(rp @ rp), None

    def normal(self, x, _cache=None):
        from ..solve.lm import Normal

        rd, Jd = self.data(x)
        rp, Jp = self.priors(x)
        c, om = self.robust(rd)
        Jd, Jp = Jd[:, self.free], Jp[:, self.free]
        A = Jd.T @ (Jd * om[:, None]) + Jp.T @ Jp
        g = Jd.T @ (om * rd) + Jp.T @ rp
        ns = int(self.free.sum())
        return Normal(A, np.zeros((0, ns, 0)), np.zeros((0, 0, 0)), g, np.zeros((0, 0)),
                      np.concatenate([rd, rp]), robust_cost=c + 0.5 * float(rp @ rp))

    def step(self, x, d_shared, _d_local):
        out = x.copy()
        d = np.zeros(len(x))
        d[self.free] = d_shared
        return out + d  # the Jacobian is d / d rvec (tofcal.projection.project_board)


def _project(P: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of the (N, 3) reference-frame points ``P`` in the camera of the solve's
    vector ``x`` (intrinsics x[:9], rvec x[9:12], tvec x[12:15])."""
    return project_board(P, x[9:12].reshape(1, 3), x[12:15].reshape(1, 3), x[:9], jac=False)[0]


def _solve(P, q, w, x0, free, *, x_prior, centre_prior_mm, sigma_px, options):
    """LM from x0 with the priors about x_prior's intrinsics and the optical centre
    centre_prior_mm (reference frame): (x, standard errors (15,), LMInfo, the problem)."""
    from ..solve.lm import covariance, levenberg_marquardt

    prob = _Problem(P, q, w, x_prior, centre_prior_mm, free, sigma_px=sigma_px, options=options)
    x, info = levenberg_marquardt(prob.cost, prob.normal, prob.step, x0, n_params=int(free.sum()),
                                  max_iterations=50)
    ne = prob.normal(x)
    cov = covariance(ne, pinv_if_singular=True)
    std = np.zeros(len(x))
    std[free] = np.sqrt(np.maximum(np.diag(cov.shared), 0.0))
    return x, std, info, prob


# --- the entry point ------------------------------------------------------------------------------


def refine_shot(calib: dict[str, Any], camera_image: np.ndarray, bridge_image: np.ndarray, depth_mm: np.ndarray, *,
                confidence: np.ndarray | None = None, amplitude: np.ndarray | None = None, camera: str = "main",
                bridge: str = "wide", tof: str | None = None, options: RefineOptions = RefineOptions(),
                source: str = "calibration") -> ShotRefinement:
    """Refine the floating camera ``camera`` of ``calib`` for one shot.

    calib : a results dict (any layout, :func:`tofcal.formats.results.rig_view`) with the
    cameras ``camera``, ``bridge`` and the ToF camera ``tof`` (default: the first), each with
    extrinsics; camera_image, bridge_image : the shot's images (h, w[, 3]) at the calibration's
    sizes; depth_mm : (h_tof, w_tof) the ToF depth as measured (NaN or <= 0 invalid; the depth
    model is applied here); confidence : (h_tof, w_tof) in [0, 1] (``tofcal tof-depth``), else
    amplitude : the ToF amplitude (IR image), used as weights (neither: equal weights).
    Returns a :class:`ShotRefinement`. RefineError (a SolveError) when the shot cannot
    determine the camera (``reason``: points, texture, flat, inliers); InputError for
    calibrations without the cameras or inputs of the wrong size.
    """
    from ..geometry import R_from_rvec

    if camera == bridge:
        raise InputError(f"refine: the bridge camera must differ from the floating camera {camera!r}")
    rig = _rig(calib, (camera, bridge), source)
    off = rig.models[camera]
    if off.lens_model != "opencv5":
        raise InputError(f"refine: camera {camera!r} has lens model {off.lens_model}; the floating camera's "
                         "refinement models opencv5 (k1 k2 p1 p2 k3)")
    options = _offline_priors(calib, camera, options)
    cam_img = _check_image(camera_image, off, camera)
    br_img = _check_image(bridge_image, rig.models[bridge], bridge)
    P_b, wgt, tof, counts = _tof_points(calib, depth_mm, confidence, amplitude, tof=tof, bridge=bridge,
                                        options=options, source=source)
    if len(P_b) < options.min_inliers:
        raise RefineError(f"refine: only {len(P_b)} valid ToF points seen by {bridge!r} (need {options.min_inliers})",
                          reason="points")
    P_ref = P_b @ rig.R_ref[bridge].T + rig.t_ref[bridge]
    R_off, t_off = rig.R_ref[camera], rig.t_ref[camera]
    x_off = np.array([off.fx, off.fy, off.cx, off.cy, *off.dist, *np.zeros(6)])
    model, R_cur, t_cur = off, R_off, t_off
    x = x_off.copy()
    warnings: list[str] = []
    pnp_pose = None
    for it in range(int(options.iterations)):
        side = _bridge_side(rig, camera, bridge, br_img, P_b, model, R_cur, options)
        # the flow's errors are correlated over a DIS patch, which holds (patch / point spacing)^2
        # ToF points: the standard errors of independent errors are inflated by patch / spacing
        corr = max(1.0, side[4] / max(float(side[0].K[0, 0] / rig_tof_fx(calib, tof)), 1e-9))
        if it == 0:  # the gates that need no flow first
            c = side[-1]
            counts.update(c)
            if c["textured"] < options.min_inliers:
                raise RefineError(f"refine: no texture: only {c['textured']} of {c['in_view']} ToF points fall on "
                                  f"texture in {bridge!r} (need {options.min_inliers}); the flow to {camera!r} is "
                                  "not determined", reason="texture")
            relief = _relief(P_ref[side[3]])
            counts["relief"] = relief
            if relief < options.min_relief:
                raise RefineError(f"refine: flat scene: the points lie within {100 * relief:.2f} % of their depth "
                                  f"from one plane (need {100 * options.min_relief:.1f} %): a flat wall does not "
                                  "determine focal length, principal point and pose apart", reason="flat")
        q, keep, c = _pairs(rig, camera, bridge, cam_img, side, model, options)
        if it == 0:
            counts.update(c)
            if c["flow_consistent"] < options.min_inliers:
                raise RefineError(f"refine: only {c['flow_consistent']} ToF points have a consistent flow "
                                  f"{bridge!r} -> {camera!r} (need {options.min_inliers})", reason="inliers")
        idx = np.nonzero(keep)[0]
        rvec, tvec, inl = _pose_pnp(P_ref[idx], q[idx], off, R_off, t_off, options)
        if it == 0:
            pnp_pose = (R_from_rvec(rvec).T, -R_from_rvec(rvec).T @ tvec)
            counts["pnp_inliers"] = int(inl.sum())
        if inl.sum() < options.min_inliers:
            raise RefineError(f"refine: only {int(inl.sum())} RANSAC inliers of {len(idx)} point pairs "
                              f"(need {options.min_inliers})", reason="inliers")
        sel = idx[inl]
        P, qq, w = P_ref[sel], q[sel], wgt[sel]
        if it == 0:
            x0 = x_off.copy()
            x0[9:12], x0[12:15] = rvec, tvec
        else:  # the previous pass's solve (RANSAC only chose the inliers)
            x0 = x.copy()
        free = np.ones(15, bool)
        prior = {"x_prior": x_off, "centre_prior_mm": t_off}
        # pass 1 at a nominal 1 px, then the flow noise measured from its residuals
        x, std, info, prob = _solve(P, qq, w, x0, free, sigma_px=1.0, **prior, options=options)
        rd = prob.data(x, jac=False)[0] / prob.sw
        sigma = max(1.4826 * float(np.median(np.abs(rd))), 1e-3)
        x, std, info, prob = _solve(P, qq, w, x, free, sigma_px=sigma, **prior, options=options)
        # RANSAC with the offline intrinsics keeps only what one pose fits with them: on a 12 MP
        # shot, the back wall alone (a plane, where focal length, principal point, k1 and tilt
        # trade; measured: 0 of 4846 near points kept, principal point 1.5 px off). The inliers
        # are chosen again with the refined camera and the solve repeated.
        for _ in range(REGATE_PASSES):
            uv = _project(P_ref[idx], x)
            inl = np.linalg.norm(uv - q[idx], axis=1) <= float(options.ransac_px)
            sel = idx[inl]
            P, qq, w = P_ref[sel], q[sel], wgt[sel]
            x, std, info, prob = _solve(P, qq, w, x, free, sigma_px=sigma, **prior, options=options)
        held: list[str] = []
        limits = dict(options.max_std)
        for n, s in options.prior_dist:
            j = INTRINSIC_NAMES.index(n)
            if corr * std[j] > options.undetermined_ratio * s:
                held.append(n)
        for n, lim in limits.items():
            j = INTRINSIC_NAMES.index(n)
            rel = corr * std[j] / x[j] if n in ("fx", "fy") else corr * std[j]
            if rel > lim:
                held.append(n)
        if held:
            free = np.array([INTRINSIC_NAMES[j] not in held for j in range(9)] + [True] * 6)
            xh = x.copy()
            for n in held:
                xh[INTRINSIC_NAMES.index(n)] = x_off[INTRINSIC_NAMES.index(n)]
            x, std, info, prob = _solve(P, qq, w, xh, free, sigma_px=sigma, **prior, options=options)
        R_cam_ref = R_from_rvec(x[9:12])
        model = off.with_(fx=x[0], fy=x[1], cx=x[2], cy=x[3], dist=tuple(x[4:9]))
        R_cur, t_cur = R_cam_ref.T, -R_cam_ref.T @ x[12:15]
    if held:
        warnings.append(f"not determined by this shot, held at the offline value: {', '.join(held)}")
    if not info.converged:
        warnings.append(f"the solve did not converge: {info.message}")
    std = std * corr
    res = prob.data(x, jac=False)[0] / prob.sw
    residual = float(np.sqrt(np.mean(res ** 2) * 2))  # RMS of the 2-D residual vector
    # standard errors: pose ones in the reference's terms (rotation in degrees, centre in mm)
    C_std = [corr * v for v in _centre_std(x, std, prob, free)]
    std_d = {n: float(std[j]) for j, n in enumerate(INTRINSIC_NAMES)}
    std_d["rvec_deg"] = np.degrees(std[9:12]).tolist()
    std_d["t_mm"] = C_std
    stats = {**counts, "flow_noise_px": sigma, "std_inflation": corr, "lm_iterations": info.iterations,
             "prior_dist": dict(options.prior_dist)}
    return ShotRefinement(camera, bridge, tof, rig.reference, model, R_cur, t_cur, off, R_off, t_off, std_d,
                          tuple(held), int(inl.sum()), int(len(idx)), residual, options.flow_method, warnings,
                          pnp_pose[0], pnp_pose[1], P, qq, stats)


def rig_tof_fx(calib: dict[str, Any], tof: str) -> float:
    """The ToF camera's fx (px) in ``calib``."""
    from ..formats.results import rig_view

    return float(rig_view(calib)["cameras"][tof]["K"][0][0])


def _centre_std(x, std, prob, free) -> list[float]:
    """Standard errors (mm) of the optical centre in the reference frame, propagated from the
    solve's covariance."""
    from ..solve.lm import covariance

    cov = covariance(prob.normal(x), pinv_if_singular=True).shared
    full = np.zeros((15, 15))
    fi = np.nonzero(free)[0]
    full[np.ix_(fi, fi)] = cov
    c = prob.centre(x)
    Jc = np.zeros((3, 15))
    for k in range(9, 15):
        xp = x.copy()
        xp[k] += 1e-7
        Jc[:, k] = (prob.centre(xp) - c) / 1e-7
    return np.sqrt(np.maximum(np.diag(Jc @ full @ Jc.T), 0.0)).tolist()
