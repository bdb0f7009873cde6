"""One capture-check row: load a view's files, detect (or take cached detections), measure.

A bad file never raises out of :func:`check_view`: it becomes an issue on the row.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..board import Board
from ..camera import CameraModel
from ..capture import CameraSpec, View, image_size_of, read_depth, read_image
from ..detect import Detection
from ..errors import InputError
from ..formats.results import strict_jsonable
from . import metrics as M
from .thresholds import CheckThresholds

# issue code -> the text used on the row and in the set-level advice ("views a, b: ...")
ISSUE_TEXT = {
    "missing_file": "file missing in one camera folder (unpaired)",
    "unreadable": "unreadable or empty file",
    "size_mismatch": "image size differs from the rest of its folder",
    "rgb_not_found": "board not found in RGB",
    "ir_not_found": "board not found in IR (after enhancement)",
    "depth_not_found": "hole board not found in depth",
    "ir_dark": "IR too dark even after enhancement",
    "ir_low_range": "IR uses very little of its integer range: raise the exposure/integration time",
    "ir_saturated": "IR saturated on the board: lower the exposure/integration time",
    "ir_saturated_image": "IR saturated over most of the image: lower the exposure/integration time",
    "ir_no_image": "IR has no signal over most of the image (all 0: emitter off or a wrong frame?)",
    "holes_disagree": "IR dots and depth holes disagree (IR and depth not from one sensor frame?)",
    "ir_nosignal": "IR has no signal on part of the board",
    "rgb_blurry": "RGB blurry (wide edge transitions)",
    "ir_blurry": "IR blurry (wide edge transitions)",
    "rgb_clipped": "RGB under- or over-exposed on the board",
    "depth_invalid": "depth missing on much of the board",
    "depth_not_flat": "depth on the board is not a plane (multipath, flying pixels or a bent board)",
    "duplicate": "near-duplicate of an earlier pose",
    "check_error": "could not be checked (unexpected file content)",
}


@dataclass
class ViewCheck:
    """The capture-check figures of one view (one table row).

    found[cam] : True / False, or None when the camera has no file for this view.
    figures : nested dict of every number (see docs/capture-check.md).
    issues : [{"code", "level", "message"}]; detections are kept for the set level.
    """

    view: str
    files: dict[str, str | None] = field(default_factory=dict)
    sizes: dict[str, tuple[int, int] | None] = field(default_factory=dict)
    found: dict[str, bool | None] = field(default_factory=dict)
    figures: dict[str, Any] = field(default_factory=dict)
    issues: list[dict[str, str]] = field(default_factory=list)
    detections: dict[str, Detection] = field(default_factory=dict)

    def add(self, code: str, message: str | None = None, level: str = "WARN") -> None:
        self.issues.append({"code": code, "level": level, "message": message or issue_text(code)})

    def has(self, code: str) -> bool:
        return any(i["code"] == code for i in self.issues)

    def to_dict(self) -> dict[str, Any]:
        return {"view": self.view, "files": self.files,
                "sizes": {k: (list(v) if v else None) for k, v in self.sizes.items()},
                "found": self.found, "figures": strict_jsonable(self.figures), "issues": self.issues}


# ---------------------------------------------------------------------------------------
# detection
# ---------------------------------------------------------------------------------------
def detect_board(img: np.ndarray, board: Board, *, camera: str, view: str) -> Detection:
    """Board detection in one image: the detection stage's dispatch
    (:func:`tofcal.detect.stage.detect_array`) with its default options."""
    if board.kind != "holes" and camera == "depth":
        return Detection(view, camera, False, image_size_of(img), error=f"a {board.kind} board is not seen in depth")
    from ..detect.stage import detect_array

    return detect_array(img, camera, board, view=view)


# ---------------------------------------------------------------------------------------
# cameras and per-camera issue codes
# ---------------------------------------------------------------------------------------
STREAM_KINDS = ("rgb", "ir", "depth")


def default_rig(cameras: tuple[str, ...] | list[str]) -> list[CameraSpec]:
    """The cameras of the default layout for the streams present: ``rgb`` (colour, stream
    ``rgb``) and ``tof`` (streams ``ir``, ``depth``)."""
    rig = []
    if "rgb" in cameras:
        rig.append(CameraSpec("rgb", "color", {"image": "rgb"}))
    if "ir" in cameras or "depth" in cameras:
        rig.append(CameraSpec("tof", "tof", {"ir": "ir", "depth": "depth"}))
    return rig


def stream_kinds(rig: list[CameraSpec]) -> dict[str, str]:
    """{stream key: "rgb" | "ir" | "depth"} of the cameras' streams."""
    return {k: ("rgb" if role == "image" else role) for c in rig for role, k in c.streams.items()}


def _per_stream(code: str) -> tuple[str, str] | None:
    """(stream kind, rest) of a per-stream issue code (``rgb_blurry`` -> ("rgb", "blurry"))."""
    if code == "holes_disagree":
        return ("ir", code)
    kind, _, rest = code.partition("_")
    return (kind, rest) if kind in STREAM_KINDS and rest else None


def stream_code(stream: str, code: str) -> str:
    """The code of a per-stream issue for ``stream``: the default streams keep ISSUE_TEXT's
    codes (``rgb_blurry``), a named colour camera's replace the kind (``left_blurry``), a
    second ToF camera's too (``t2.ir_dark``, ``t2.depth_invalid``, ``t2.ir_holes_disagree``)."""
    kr = _per_stream(code)
    if kr is None or stream == kr[0]:
        return code
    return f"{stream}_{kr[1]}"


def split_code(code: str) -> tuple[str, str] | None:
    """(stream, ISSUE_TEXT code) of a per-stream code made by :func:`stream_code`, or None.

    A colour camera's stream has no dot (it is the camera's name); a second ToF camera's
    ends in ``.ir`` / ``.depth``."""
    if code in ISSUE_TEXT:
        kr = _per_stream(code)
        return (kr[0], code) if kr else None
    for generic in ISSUE_TEXT:
        kr = _per_stream(generic)
        if kr is None or not code.endswith("_" + kr[1]):
            continue
        stream = code[: -len(kr[1]) - 1]
        if (kr[0] == "rgb" and stream and "." not in stream) or (kr[0] != "rgb" and stream.endswith("." + kr[0])):
            return stream, generic
    return None


def issue_text(code: str) -> str:
    """The text of an issue code (ISSUE_TEXT, with a named camera's name for RGB / a
    second ToF camera's name before the text)."""
    if code in ISSUE_TEXT:
        return ISSUE_TEXT[code]
    sp = split_code(code)
    if sp is None:
        return code
    stream, generic = sp
    if generic.startswith("rgb_"):
        return ISSUE_TEXT[generic].replace("RGB", stream)
    return f"{stream.rsplit('.', 1)[0]}: {ISSUE_TEXT[generic]}"


def _label(stream: str, kind: str) -> str:
    """How a stream is named in a message: RGB / IR / depth for the default streams, the
    camera's name for a named colour camera, "<name> IR" / "<name> depth" for a second ToF."""
    if stream == kind:
        return {"rgb": "RGB", "ir": "IR", "depth": "depth"}[kind]
    return stream if kind == "rgb" else f"{stream.rsplit('.', 1)[0]} {'IR' if kind == 'ir' else 'depth'}"


# ---------------------------------------------------------------------------------------
# the row
# ---------------------------------------------------------------------------------------
def _load(view: View, cam: str, *, kind: str, depth_unit_mm: float) -> np.ndarray:
    p = view.path(cam)
    if kind == "depth":
        return read_depth(p, unit_mm=depth_unit_mm)
    img = read_image(p)
    if kind == "ir" and img.ndim == 3:
        img = img.mean(axis=2).astype(img.dtype)
    return img


def _camera_for(cam: str, size: tuple[int, int], priors: dict[str, CameraModel | None], *,
                lens_model: str | None = None) -> tuple[CameraModel, str]:
    """The rough intrinsics of detection stream ``cam``: its prior (scaled to ``size`` when
    made for another size), else guessed for ``lens_model`` (the camera's, from rig.toml)."""
    prior = priors.get(cam)
    if prior is not None and tuple(prior.image_size) == tuple(size):
        return prior, "prior"
    if prior is not None and prior.image_size[0] > 0:
        s = size[0] / prior.image_size[0]
        return prior.with_(image_size=size, fx=prior.fx * s, fy=prior.fy * s,
                           cx=(prior.cx + 0.5) * s - 0.5, cy=(prior.cy + 0.5) * s - 0.5), "prior-scaled"
    return M.guessed_camera(size, lens_model=lens_model or "opencv5"), "guessed"


def check_view(view: View, board: Board, *, cameras: tuple[str, ...],
               thresholds: CheckThresholds | None = None,
               detections: dict[str, Detection | None] | None = None,
               priors: dict[str, CameraModel | None] | None = None,
               depth_unit_mm: float = 1.0, depth_kind: str = "z",
               rig: list[CameraSpec] | None = None) -> ViewCheck:
    """Every per-view figure of one view (see docs/capture-check.md).

    cameras : the stream keys the set has (``rgb``, ``ir``, ``depth`` for the default
    layout); detections : cached Detections by stream (missing ones are detected here);
    priors : rough intrinsics by detection stream (``rgb``, ``ir``, a named colour camera's
    name), else guessed from the image size and the camera's lens model.
    rig : the named cameras (:attr:`tofcal.capture.CaptureSet.rig` of a set whose rig.toml
    declares them); None is the default layout, where a stream without a file or without
    the board is a WARN of the row. On a rig of named cameras a camera that misses the
    board or has no file for the view is normal: an INFO on the row.
    Figures are filed by stream key: ``figures[<colour stream>]``, ``figures[<ir stream>]``,
    ``figures[<depth stream>]``, ``figures["pose"][<stream>]``, ``figures["ros"][<stream>]``.
    """
    th = thresholds or CheckThresholds()
    priors = priors or {}
    detections = dict(detections or {})
    named = rig is not None
    rig = list(rig) if named else default_rig(cameras)
    kinds = stream_kinds(rig)
    owner = {k: c for c in rig for k in c.streams.values()}
    miss_level = "INFO" if named else "WARN"
    row = ViewCheck(view=view.stem)
    images: dict[str, np.ndarray] = {}
    for cam in cameras:
        p = view.path(cam)
        row.files[cam] = str(p) if p else None
        row.sizes[cam] = None
        row.found[cam] = None
        if p is None:
            if named:
                row.add("missing_file", f"no {cam} file for this stem (camera {owner[cam].name} "
                        "does not see this view)", level=miss_level)
            else:
                row.add("missing_file", f"no {cam}/ file for this stem (unpaired)")
            continue
        try:
            images[cam] = _load(view, cam, kind=kinds.get(cam, cam), depth_unit_mm=depth_unit_mm)
        except InputError as e:
            row.add("unreadable", str(e))
            row.found[cam] = False
            continue
        row.sizes[cam] = image_size_of(images[cam])
    streams = [c.streams[r] for c in rig for r in ("image", "ir", "depth") if r in c.streams]
    # detections
    for cam in streams:
        kind = kinds[cam]
        if cam not in images or (kind == "depth" and board.kind != "holes"):
            continue
        det = detections.get(cam)
        if det is None or (det.image_size != (0, 0) and tuple(det.image_size) != row.sizes[cam]):
            try:
                det = detect_board(images[cam], board, camera=kind, view=view.stem)
            except InputError as e:
                det = Detection(view.stem, kind, False, row.sizes[cam], error=str(e))
            det.camera = cam
        row.detections[cam] = det
        row.found[cam] = bool(det.found)
        if not det.found:
            code = stream_code(cam, f"{kind}_not_found")
            row.add(code, issue_text(code) + (f" ({det.error})" if det.error else ""), level=miss_level)
    tofs = [c for c in rig if c.kind == "tof"]
    if board.kind == "holes":
        from ..detect.holes import cross_check

        for c in tofs:
            ir_s, d_s = c.streams["ir"], c.streams["depth"]
            if ir_s in row.detections and d_s in row.detections:
                for flag in cross_check(row.detections[ir_s], row.detections[d_s]):
                    row.add(stream_code(ir_s, "holes_disagree"), flag)
    F = row.figures
    regions: dict[str, np.ndarray] = {}
    for cam in streams:
        det = row.detections.get(cam)
        if kinds[cam] in ("rgb", "ir") and det is not None and det.found:
            regions[cam] = M.board_region_mask(det, board, row.sizes[cam])
    # --- colour cameras ---------------------------------------------------------------
    colour = [c.streams["image"] for c in rig if c.kind == "color"]
    for cam in colour:
        if cam in images:
            F[cam] = _colour_figures(row, cam, images[cam], regions.get(cam), board, th)
    # --- IR ---------------------------------------------------------------------------
    for c in tofs:
        cam = c.streams["ir"]
        if cam in images:
            any_colour = any(row.found.get(k) for k in colour)
            F[cam] = _ir_figures(row, cam, images[cam], regions.get(cam), board, th, any_colour)
    # --- depth on the board -----------------------------------------------------------
    for c in tofs:
        cam, ir_s = c.streams["depth"], c.streams["ir"]
        if cam not in images:
            continue
        size = row.sizes[cam]
        # RGB pixels are depth pixels only for a colour camera with a registered depth map
        # (the default layout's rgb/ + depth/ without ir/)
        cands = [ir_s, cam] + (["rgb"] if not named and "ir" not in cameras else [])
        src = next((k for k in cands if row.detections.get(k) is not None and row.detections[k].found
                    and row.sizes.get(k) == size), None)
        f: dict[str, Any] = {"region_from": src}
        if src is None:
            f["error"] = "no board region in the ToF image (board not found in IR/depth)"
        else:
            det = row.detections[src]
            reg = regions[src] if src in regions else M.board_region_mask(det, board, size)
            prior_key = src if kinds[src] == "rgb" else ir_s
            cam_model, how = _camera_for(prior_key, size, priors, lens_model=owner[prior_key].lens_model)
            f.update(M.depth_on_board(images[cam], reg, cam_model, det=det, board=board,
                                      depth_kind=depth_kind, ransac_mm=th.plane_ransac_mm))
            f["intrinsics"] = how
            lab = _label(cam, "depth")
            vf, rms, inl = f.get("valid_fraction"), f.get("plane_rms_mm"), f.get("inlier_fraction")
            if vf is not None and vf < th.depth_valid_warn:
                row.add(stream_code(cam, "depth_invalid"), f"{lab} valid on only {100 * vf:.0f}% of the board")
            if (rms is not None and rms > th.plane_rms_warn_mm) or (inl is not None and inl < th.plane_inlier_warn):
                row.add(stream_code(cam, "depth_not_flat"), f"{lab} on the board is not a plane: RMS "
                        f"{rms:.1f} mm, {100 * inl:.0f}% inliers")
        F[cam] = f
    # --- pose and ROS parameters --------------------------------------------------------
    F["pose"], F["ros"] = {}, {}
    for cam in streams:
        det = row.detections.get(cam)
        if kinds[cam] not in ("rgb", "ir") or det is None or not det.found:
            continue
        cam_model, how = _camera_for(cam, row.sizes[cam], priors, lens_model=owner[cam].lens_model)
        pose = M.board_pose(det, board, cam_model)
        if pose is not None:
            pose["intrinsics"] = how
            pose["focal_px"] = cam_model.fx
        F["pose"][cam] = pose
        F["ros"][cam] = M.ros_parameters(det, board, row.sizes[cam])
    return row


def _colour_figures(row: ViewCheck, cam: str, img: np.ndarray, region: np.ndarray | None,
                    board: Board, th: CheckThresholds) -> dict[str, Any]:
    """Exposure, sharpness and contrast of one colour image (issues added to ``row``)."""
    lab = _label(cam, "rgb")
    lo_i, hi_i = M.clipped_fractions(img)
    f = {"clipped_low_image": lo_i, "clipped_high_image": hi_i, "clipped_low_board": None,
         "clipped_high_board": None, "sharpness_px": None, "contrast": None}
    det = row.detections.get(cam)
    if region is not None:
        lo_b, hi_b = M.clipped_fractions(img, region)
        f["clipped_low_board"], f["clipped_high_board"] = lo_b, hi_b
        g8 = M.grey8(img)
        f["sharpness_px"] = M.sharpness_px(g8, det, board)
        lv = M.square_levels(img, det, board)
        f["contrast"] = lv["contrast"] if lv else M.region_contrast(img, region)
        f["board_fraction"] = float(region.mean())
        if lo_b > th.rgb_clipped_low_warn or hi_b > th.rgb_clipped_high_warn:
            row.add(stream_code(cam, "rgb_clipped"), f"{lab} clipped on the board: {100 * lo_b:.1f}% at 0, "
                    f"{100 * hi_b:.1f}% at full scale")
        if f["sharpness_px"] is not None and f["sharpness_px"] > th.rgb_sharpness_warn_px:
            row.add(stream_code(cam, "rgb_blurry"), f"{lab} blurry: edge width {f['sharpness_px']:.1f} px "
                    f"(> {th.rgb_sharpness_warn_px:g})")
    return f


def _ir_figures(row: ViewCheck, cam: str, ir: np.ndarray, region: np.ndarray | None, board: Board,
                th: CheckThresholds, any_colour_found: bool) -> dict[str, Any]:
    """Range, contrast, saturation, no-signal and sharpness of one IR image (issues added to ``row``)."""
    lab = _label(cam, "ir")
    img8, sat, nos, method = M.enhance_ir8(ir, nosignal_level=th.ir_nosignal_counts)
    f = {"range_used": M.range_used(ir), "enhance": method, "contrast_raw": None,
         "contrast_enhanced": None, "cnr_enhanced": None, "saturated_board": None,
         "nosignal_board": None, "sharpness_px": None}
    det = row.detections.get(cam)
    if f["range_used"] < th.ir_range_warn and ir.dtype.kind in "ui":
        top = float(np.mean(ir >= np.iinfo(ir.dtype).max))
        zero = float(np.mean(ir == 0))
        if top > 0.5:  # a low range at the top of the scale: too much light, not too little
            row.add(stream_code(cam, "ir_saturated_image"), f"{lab} saturated: {100 * top:.0f}% of the image "
                    "at full scale: lower the exposure/integration time")
        elif zero > 0.5:
            row.add(stream_code(cam, "ir_no_image"), f"{lab} has no signal: {100 * zero:.0f}% of the image is 0 "
                    "(emitter off or a wrong frame?)")
        else:
            row.add(stream_code(cam, "ir_low_range"), f"{lab} uses only {100 * f['range_used']:.2f}% of its "
                    f"{8 * ir.dtype.itemsize}-bit range: raise the exposure/integration time")
    if region is not None:
        reg = region
        lv_raw = M.square_levels(ir, det, board)
        lv_enh = M.square_levels(img8, det, board)
        f["contrast_raw"] = lv_raw["contrast"] if lv_raw else M.region_contrast(ir, reg)
        f["contrast_enhanced"] = lv_enh["contrast"] if lv_enh else M.region_contrast(img8, reg)
        f["cnr_enhanced"] = lv_enh["cnr"] if lv_enh else None
        n = max(1, int(reg.sum()))
        f["saturated_board"] = float((sat & reg).sum() / n)
        f["nosignal_board"] = float((nos & reg).sum() / n)
        f["sharpness_px"] = M.sharpness_px(img8, det, board)
        f["board_fraction"] = float(reg.mean())
        f["inverted"] = lv_enh["inverted"] if lv_enh else None
        dark = []
        found_here = det is not None and det.found
        # a low contrast where the board was found in this very image is contradicted by the
        # detection: figures only (the warning is for views the detector then fails on)
        if not found_here and f["contrast_enhanced"] is not None and f["contrast_enhanced"] < th.ir_contrast_warn:
            dark.append(f"contrast {f['contrast_enhanced']:.2f} < {th.ir_contrast_warn:g}")
        if not found_here and f["cnr_enhanced"] is not None and f["cnr_enhanced"] < th.ir_cnr_warn:
            dark.append(f"contrast/noise {f['cnr_enhanced']:.1f} < {th.ir_cnr_warn:g}")
        if dark:
            row.add(stream_code(cam, "ir_dark"), f"{lab} too dark even after enhancement ({', '.join(dark)})")
        if f["saturated_board"] > th.ir_saturated_warn:
            row.add(stream_code(cam, "ir_saturated"),
                    f"{lab} saturated on {100 * f['saturated_board']:.1f}% of the board")
        if f["nosignal_board"] > th.ir_nosignal_warn:
            row.add(stream_code(cam, "ir_nosignal"),
                    f"{lab} has no signal on {100 * f['nosignal_board']:.1f}% of the board")
        if f["sharpness_px"] is not None and f["sharpness_px"] > th.ir_sharpness_warn_px:
            row.add(stream_code(cam, "ir_blurry"), f"{lab} blurry: edge width {f['sharpness_px']:.1f} px "
                    f"(> {th.ir_sharpness_warn_px:g})")
    elif any_colour_found:
        lv = M.region_contrast(img8, np.ones(img8.shape, bool))
        f["contrast_enhanced_image"] = lv
    return f
