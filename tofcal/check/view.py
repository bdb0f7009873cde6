"""One capture-check row: load a view's files, detect (or take cached detections), measure.

A bad file never raises out of :func:`check_view`: it becomes an issue on the row.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..board import Board
from ..camera import CameraModel
from ..capture import View, image_size_of, read_depth, read_image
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
        self.issues.append({"code": code, "level": level, "message": message or ISSUE_TEXT[code]})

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
    if board.kind == "checkerboard" and camera == "depth":
        return Detection(view, camera, False, image_size_of(img), error="checkerboards are not seen in depth")
    from ..detect.stage import detect_array

    return detect_array(img, camera, board, view=view)


# ---------------------------------------------------------------------------------------
# the row
# ---------------------------------------------------------------------------------------
def _load(view: View, cam: str, *, depth_unit_mm: float) -> np.ndarray:
    p = view.path(cam)
    if cam == "depth":
        return read_depth(p, unit_mm=depth_unit_mm)
    img = read_image(p)
    if cam == "ir" and img.ndim == 3:
        img = img.mean(axis=2).astype(img.dtype)
    return img


def _camera_for(cam: str, size: tuple[int, int], priors: dict[str, CameraModel | None]) -> tuple[CameraModel, str]:
    prior = priors.get(cam)
    if prior is not None and tuple(prior.image_size) == tuple(size):
        return prior, "prior"
    if prior is not None and prior.image_size[0] > 0:
        s = size[0] / prior.image_size[0]
        return prior.with_(image_size=size, fx=prior.fx * s, fy=prior.fy * s,
                           cx=(prior.cx + 0.5) * s - 0.5, cy=(prior.cy + 0.5) * s - 0.5), "prior-scaled"
    return M.guessed_camera(size), "guessed"


def check_view(view: View, board: Board, *, cameras: tuple[str, ...],
               thresholds: CheckThresholds | None = None,
               detections: dict[str, Detection | None] | None = None,
               priors: dict[str, CameraModel | None] | None = None,
               depth_unit_mm: float = 1.0, depth_kind: str = "z") -> ViewCheck:
    """Every per-view figure of one view (see docs/capture-check.md).

    cameras : the camera folders the set has ("rgb", "ir", "depth"); detections : cached
    Detections by camera (missing ones are detected here); priors : rough intrinsics by
    camera ("rgb", "ir"), else guessed from the image size.
    """
    th = thresholds or CheckThresholds()
    priors = priors or {}
    detections = dict(detections or {})
    row = ViewCheck(view=view.stem)
    images: dict[str, np.ndarray] = {}
    for cam in cameras:
        p = view.path(cam)
        row.files[cam] = str(p) if p else None
        row.sizes[cam] = None
        row.found[cam] = None
        if p is None:
            row.add("missing_file", f"no {cam}/ file for this stem (unpaired)")
            continue
        try:
            images[cam] = _load(view, cam, depth_unit_mm=depth_unit_mm)
        except InputError as e:
            row.add("unreadable", str(e))
            row.found[cam] = False
            continue
        row.sizes[cam] = image_size_of(images[cam])
    # detections
    for cam in ("rgb", "ir", "depth"):
        if cam not in images or (cam == "depth" and board.kind != "holes"):
            continue
        det = detections.get(cam)
        if det is None or (det.image_size != (0, 0) and tuple(det.image_size) != row.sizes[cam]):
            try:
                det = detect_board(images[cam], board, camera=cam, view=view.stem)
            except InputError as e:
                det = Detection(view.stem, cam, False, row.sizes[cam], error=str(e))
        row.detections[cam] = det
        row.found[cam] = bool(det.found)
        if not det.found:
            row.add(f"{cam}_not_found", f"{ISSUE_TEXT[cam + '_not_found']}"
                    + (f" ({det.error})" if det.error else ""))
    if board.kind == "holes" and "ir" in row.detections and "depth" in row.detections:
        from ..detect.holes import cross_check

        for flag in cross_check(row.detections["ir"], row.detections["depth"]):
            row.add("holes_disagree", flag)
    F = row.figures
    regions: dict[str, np.ndarray] = {}
    for cam in ("rgb", "ir"):
        det = row.detections.get(cam)
        if det is not None and det.found:
            regions[cam] = M.board_region_mask(det, board, row.sizes[cam])
    # --- RGB --------------------------------------------------------------------------
    if "rgb" in images:
        img = images["rgb"]
        lo_i, hi_i = M.clipped_fractions(img)
        f = {"clipped_low_image": lo_i, "clipped_high_image": hi_i, "clipped_low_board": None,
             "clipped_high_board": None, "sharpness_px": None, "contrast": None}
        det = row.detections.get("rgb")
        if "rgb" in regions:
            lo_b, hi_b = M.clipped_fractions(img, regions["rgb"])
            f["clipped_low_board"], f["clipped_high_board"] = lo_b, hi_b
            g8 = M.grey8(img)
            f["sharpness_px"] = M.sharpness_px(g8, det, board)
            lv = M.square_levels(img, det, board)
            f["contrast"] = lv["contrast"] if lv else M.region_contrast(img, regions["rgb"])
            f["board_fraction"] = float(regions["rgb"].mean())
            if lo_b > th.rgb_clipped_low_warn or hi_b > th.rgb_clipped_high_warn:
                row.add("rgb_clipped", f"RGB clipped on the board: {100 * lo_b:.1f}% at 0, "
                        f"{100 * hi_b:.1f}% at full scale")
            if f["sharpness_px"] is not None and f["sharpness_px"] > th.rgb_sharpness_warn_px:
                row.add("rgb_blurry", f"RGB blurry: edge width {f['sharpness_px']:.1f} px "
                        f"(> {th.rgb_sharpness_warn_px:g})")
        F["rgb"] = f
    # --- IR ---------------------------------------------------------------------------
    if "ir" in images:
        ir = images["ir"]
        img8, sat, nos, method = M.enhance_ir8(ir, nosignal_level=th.ir_nosignal_counts)
        f = {"range_used": M.range_used(ir), "enhance": method, "contrast_raw": None,
             "contrast_enhanced": None, "cnr_enhanced": None, "saturated_board": None,
             "nosignal_board": None, "sharpness_px": None}
        det = row.detections.get("ir")
        if f["range_used"] < th.ir_range_warn and ir.dtype.kind in "ui":
            top = float(np.mean(ir >= np.iinfo(ir.dtype).max))
            zero = float(np.mean(ir == 0))
            if top > 0.5:  # a low range at the top of the scale: too much light, not too little
                row.add("ir_saturated_image", f"IR saturated: {100 * top:.0f}% of the image at full scale: "
                        "lower the exposure/integration time")
            elif zero > 0.5:
                row.add("ir_no_image", f"IR has no signal: {100 * zero:.0f}% of the image is 0 "
                        "(emitter off or a wrong frame?)")
            else:
                row.add("ir_low_range", f"IR uses only {100 * f['range_used']:.2f}% of its "
                        f"{8 * ir.dtype.itemsize}-bit range: raise the exposure/integration time")
        if "ir" in regions:
            reg = regions["ir"]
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
            dark = []
            if f["contrast_enhanced"] is not None and f["contrast_enhanced"] < th.ir_contrast_warn:
                dark.append(f"contrast {f['contrast_enhanced']:.2f} < {th.ir_contrast_warn:g}")
            if f["cnr_enhanced"] is not None and f["cnr_enhanced"] < th.ir_cnr_warn:
                dark.append(f"contrast/noise {f['cnr_enhanced']:.1f} < {th.ir_cnr_warn:g}")
            if dark:
                row.add("ir_dark", "IR too dark even after enhancement (" + ", ".join(dark) + ")")
            if f["saturated_board"] > th.ir_saturated_warn:
                row.add("ir_saturated", f"IR saturated on {100 * f['saturated_board']:.1f}% of the board")
            if f["nosignal_board"] > th.ir_nosignal_warn:
                row.add("ir_nosignal", f"IR has no signal on {100 * f['nosignal_board']:.1f}% of the board")
            if f["sharpness_px"] is not None and f["sharpness_px"] > th.ir_sharpness_warn_px:
                row.add("ir_blurry", f"IR blurry: edge width {f['sharpness_px']:.1f} px "
                        f"(> {th.ir_sharpness_warn_px:g})")
        elif row.found.get("rgb"):
            lv = M.region_contrast(img8, np.ones(img8.shape, bool))
            f["contrast_enhanced_image"] = lv
        F["ir"] = f
    # --- depth on the board -----------------------------------------------------------
    if "depth" in images:
        depth = images["depth"]
        size = row.sizes["depth"]
        src = None
        for cam in ("ir", "depth", "rgb"):
            d = row.detections.get(cam)
            if d is not None and d.found and row.sizes.get(cam) == size:
                if cam == "rgb" and "ir" in cameras:
                    continue  # RGB pixels are not depth pixels when the set has an IR camera
                src = cam
                break
        f = {"region_from": src}
        if src is None:
            f["error"] = "no board region in the ToF image (board not found in IR/depth)"
        else:
            det = row.detections[src]
            reg = regions[src] if src in regions else M.board_region_mask(det, board, size)
            cam_model, how = _camera_for("rgb" if src == "rgb" else "ir", size, priors)
            f.update(M.depth_on_board(depth, reg, cam_model, det=det, board=board,
                                      depth_kind=depth_kind, ransac_mm=th.plane_ransac_mm))
            f["intrinsics"] = how
            vf, rms, inl = f.get("valid_fraction"), f.get("plane_rms_mm"), f.get("inlier_fraction")
            if vf is not None and vf < th.depth_valid_warn:
                row.add("depth_invalid", f"depth valid on only {100 * vf:.0f}% of the board")
            if (rms is not None and rms > th.plane_rms_warn_mm) or (inl is not None and inl < th.plane_inlier_warn):
                row.add("depth_not_flat", f"depth on the board is not a plane: RMS {rms:.1f} mm, "
                        f"{100 * inl:.0f}% inliers")
        F["depth"] = f
    # --- pose and ROS parameters --------------------------------------------------------
    F["pose"], F["ros"] = {}, {}
    for cam in ("rgb", "ir"):
        det = row.detections.get(cam)
        if det is None or not det.found:
            continue
        cam_model, how = _camera_for(cam, row.sizes[cam], priors)
        pose = M.board_pose(det, board, cam_model)
        if pose is not None:
            pose["intrinsics"] = how
            pose["focal_px"] = cam_model.fx
        F["pose"][cam] = pose
        F["ros"][cam] = M.ros_parameters(det, board, row.sizes[cam])
    return row


def file_signature(view: View, cameras: tuple[str, ...]) -> tuple:
    """(path, size, mtime_ns) of each file of a view: what --watch compares."""
    sig = []
    for cam in cameras:
        p = view.path(cam)
        if p is None:
            sig.append((cam, None))
            continue
        try:
            st = Path(p).stat()
            sig.append((cam, str(p), st.st_size, st.st_mtime_ns))
        except OSError:
            sig.append((cam, str(p), None, None))
    return tuple(sig)
