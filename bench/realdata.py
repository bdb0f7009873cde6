"""Real image sets (../shared/data): no ground truth, so reprojection errors, agreement
between methods on the same detections, and the reference numbers of each SOURCE.md.

Reference numbers are read from the SOURCE.md text at run time (regular expressions on
the lines quoted below); a number the text no longer holds is reported as missing, never
filled in. Board specs are the ones the data README gives for each set.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import solvers
from .common import log, shared_data_dir

BOARDS = {
    "bouguet-calib-example": "checkerboard:13x12:30",
    "digua-tof-rgb": "checkerboard:11x8:30",
    "poveryang-tof100": "checkerboard:5x4:40",
    # square size not stated; ~28 mm by SOURCE.md's depth check
    "primesense-rgbd-taodu": "checkerboard:8x6:28",
}


def _num(pattern: str, text: str, n: int = 1, flags: int = re.MULTILINE) -> list[float] | None:
    m = re.search(pattern, text, flags)
    if not m:
        return None
    try:
        return [float(m.group(i + 1)) for i in range(n)]
    except (IndexError, ValueError):
        return None


def _list(pattern: str, text: str) -> list[float] | None:
    m = re.search(pattern, text, re.MULTILINE)
    return [float(x) for x in m.group(1).split(",")] if m else None


def _frac(pattern: str, text: str) -> list[int] | None:
    m = re.search(pattern, text, re.MULTILINE)
    return [int(m.group(1)), int(m.group(2))] if m else None


def references(name: str, text: str) -> dict[str, Any]:
    """The reference numbers SOURCE.md quotes for set ``name`` (None where not found)."""
    n = r"(-?\d+(?:\.\d+)?)"
    fx4 = rf"fx={n} fy={n} cx={n} cy={n}"
    if name == "bouguet-calib-example":
        return {
            "bouguet_fc": _list(r"^- fc = \[([^\]]*)\]", text),
            "bouguet_fc_3sigma": _list(r"^- fc = \[[^\]]*\] ± \[([^\]]*)\]", text),
            "bouguet_cc": _list(r"^- cc = \[([^\]]*)\]", text),
            "bouguet_cc_3sigma": _list(r"^- cc = \[[^\]]*\] ± \[([^\]]*)\]", text),
            "bouguet_kc": _list(r"^- kc = \[([^\]]*)\]", text),
            "bouguet_err_std_xy_px": _list(r"err = \[([^\]]*)\]", text),
            "sb_found": _frac(r"findChessboardCornersSB \(13,12\): \*\*(\d+)/(\d+)\*\*", text),
            "classic_found": _frac(r"Classic findChessboardCorners: only \*\*(\d+)/(\d+)\*\*", text),
            "opencv_k3fixed_fx_fy_cx_cy": _num(r"k3 fixed \(Bouguet's model\):\s*\n\s*- RMS \*\*[\d.]+ px\*\*.*?"
                                               + fx4, text, 4, re.DOTALL),
            "opencv_rms_px": _num(r"k3 fixed \(Bouguet's model\):\s*\n\s*- RMS \*\*([\d.]+) px\*\*", text),
        }
    if name == "digua-tof-rgb":
        return {
            "rgb_found": _frac(r"finds the board in \*\*(\d+)/(\d+)\*\* images\. calibrateCamera", text),
            "rgb_fx_fy_cx_cy": _num(r"RGB: .*?RMS \*\*[\d.]+ px\*\*, " + fx4, text, 4),
            "rgb_rms_px": _num(r"RGB: .*?RMS \*\*([\d.]+) px\*\*", text),
            "ir_fx_fy_cx_cy": _num(r"ToF IR after .*?RMS \*\*[\d.]+ px\*\*, " + fx4, text, 4),
            "ir_rms_px": _num(r"ToF IR after .*?RMS \*\*([\d.]+) px\*\*", text),
            "minmax_sb_found": _frac(r"min-max normalisation gives SB (\d+)/(\d+)", text),
            "stereo_rms_px": _num(r"Stereo RGB->ToF .*?RMS \*\*([\d.]+) px\*\*", text),
            "stereo_T_mm": _num(r"T = \(([-\d.]+), ([-\d.]+), ([-\d.]+)\) mm", text, 3),
        }
    if name == "poveryang-tof100":
        return {
            "sb_native_found": _frac(r"findChessboardCornersSB finds the board in \*\*(\d+)/(\d+)\*\* at native", text),
            "sb_4x_found": _frac(r"\*\*(\d+)/(\d+)\*\* after 4x", text),
            "classic_native_found": _frac(r"Classic findChessboardCorners finds \*\*(\d+)/(\d+)\*\* native", text),
            "author_tof_fx_fy_cx_cy": _num(r"ToF \(rotated images, 101x100\): " + fx4, text, 4),
            "opencv_4x_fix_k3_fx_fy": _num(rf"with CALIB_FIX_K3, RMS [\d.]+ px, fx={n} fy={n}", text, 2),
        }
    if name == "primesense-rgbd-taodu":
        return {
            "sb_found": _frac(r"findChessboardCornersSB \(8,6\): \*\*(\d+)/(\d+)\*\*", text),
            "opencv_rms_px": _num(r"calibrateCamera \(square = 1 unit\): RMS \*\*([\d.]+) px\*\*", text),
            "opencv_fx_fy_cx_cy": _num(r"calibrateCamera \(square = 1 unit\): .*?" + fx4, text, 4),
            "depth_per_board_unit_median": _num(r"median \*\*([\d.]+)\*\* across views", text),
        }
    return {}


def _cam_summary(r: dict[str, Any]) -> dict[str, Any]:
    if not r.get("ok"):
        return {"ok": False, "error": r.get("error")}
    from tofcal.camera import CameraModel

    c = CameraModel.from_dict(r["camera"])
    out = {"ok": True, "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "dist": list(c.dist),
           "rms_px": r.get("rms_px"), "n_views": r.get("n_views"), "time_s": r.get("time_s")}
    for k in ("std", "std_xy_px", "excluded", "warnings"):
        if r.get(k) is not None:
            out[k] = r[k]
    return out


def _agreement(cams: dict[str, dict[str, Any]], ref: str = "tofcal") -> dict[str, Any]:
    """Projection difference (px, max over the image) of every method against ``ref``."""
    from tofcal.camera import CameraModel
    from tofcal.report.baseline import projection_diff

    if not cams.get(ref, {}).get("ok"):
        return {}
    a = CameraModel.from_dict(cams[ref]["camera"])
    out = {}
    for m, r in cams.items():
        if m != ref and r.get("ok"):
            out[m] = projection_diff(CameraModel.from_dict(r["camera"]), a)["max_px"]
    return out


def _singles(ds, cam: str, board, *, fix_k3: bool) -> dict[str, Any]:
    raw = {"tofcal": solvers.single_tofcal(ds, cam, board, fix_k3=fix_k3),
           "opencv": solvers.single_opencv(ds, cam, board, fix_k3=fix_k3),
           "mrcal": solvers.single_mrcal(ds, cam, board, fix_k3=fix_k3)}
    return {"fix_k3": fix_k3, "methods": {m: _cam_summary(r) for m, r in raw.items()},
            "max_projection_diff_vs_tofcal_px": _agreement(raw)}


def _counts(ds) -> dict[str, Any]:
    out = {}
    for cam in ds.cameras:
        dets = ds.of(cam)
        out[cam] = {"found": sum(d.found for d in dets), "total": len(dets),
                    "methods": sorted({d.method for d in dets if d.found})}
    return out


def run_set(name: str, *, out_dir: Path, jobs: int | None = None) -> dict[str, Any]:
    from tofcal.board import Board
    from tofcal.capture import load_capture_set
    from tofcal.detect.stage import detect_set

    folder = shared_data_dir() / name
    if not folder.is_dir():
        return {"present": False, "reason": f"{folder} not found"}
    text = (folder / "SOURCE.md").read_text(encoding="utf-8") if (folder / "SOURCE.md").is_file() else ""
    board = Board.parse(BOARDS[name])
    cs = load_capture_set(folder)
    row: dict[str, Any] = {"present": True, "board": board.spec, "references": references(name, text)}
    t0 = time.perf_counter()
    ds = detect_set(cs, board, cameras=[c for c in ("rgb", "ir") if c in cs.folders], jobs=jobs, progress=False)
    row["detect_s"] = time.perf_counter() - t0
    row["detected"] = _counts(ds)
    log(f"real set {name}: detected {row['detected']} in {row['detect_s']:.1f} s")
    if name == "bouguet-calib-example":
        row["single_rgb"] = _singles(ds, "rgb", board, fix_k3=True)
        row["single_rgb_full_model"] = _singles(ds, "rgb", board, fix_k3=False)
    elif name == "poveryang-tof100":
        row["single_ir"] = _singles(ds, "ir", board, fix_k3=True)
    elif name == "digua-tof-rgb":
        row["single_rgb"] = _singles(ds, "rgb", board, fix_k3=False)
        row["single_ir"] = _singles(ds, "ir", board, fix_k3=False)
        st = solvers.tofcal_stereo(cs, ds, board, use_depth=False)
        cv = solvers.opencv_pipeline(cs, board)
        cvd = solvers.opencv_pipeline(cs, board, rgb_points=_pts(ds, "rgb"), ir_points=_pts(ds, "ir"))
        row["stereo"] = {k: _stereo_summary(v) for k, v in
                         (("tofcal_nodepth", st), ("opencv", cv), ("opencv_on_tofcal_det", cvd))}
        row["stereo_agreement"] = _stereo_agreement(row["stereo"])
    elif name == "primesense-rgbd-taodu":
        row["single_rgb"] = _singles(ds, "rgb", board, fix_k3=False)
        row["registered_depth"] = _registered(folder, ds, board, out_dir=out_dir)
    return row


def _pts(ds, cam):
    from .common import detection_points

    return detection_points(ds, cam)


def _stereo_summary(r: dict[str, Any]) -> dict[str, Any]:
    if not r.get("ok"):
        return {"ok": False, "error": r.get("error")}
    from tofcal.geometry import rotation_angle_deg

    c = r["calib"]
    e = c["extrinsics"]["tof_to_rgb"]
    R = np.asarray(e["R"])
    out = {"ok": True, "t_mm": e["t_mm"], "baseline_mm": float(np.linalg.norm(e["t_mm"])),
           "rotation_deg": rotation_angle_deg(R, np.eye(3)), "R": e["R"], "time_s": r.get("time_s"),
           "n_views": r.get("n_views")}
    if "std" in e:
        out["t_std_mm"] = e["std"]["t_mm"]
    if "stereo" in c:
        out["rms_px"] = c["stereo"].get("rms_px")
    if "rms_px" in r:
        out["rms_px"] = r["rms_px"].get("stereo")
    for cam in ("rgb", "tof"):
        K = c["cameras"][cam]["K"]
        out[f"{cam}_fx_fy_cx_cy"] = [K[0][0], K[1][1], K[0][2], K[1][2]]
    return out


def _stereo_agreement(st: dict[str, Any]) -> dict[str, Any]:
    from tofcal.geometry import rotation_angle_deg

    a = st.get("tofcal_nodepth", {})
    out = {}
    if not a.get("ok"):
        return out
    for k, b in st.items():
        if k != "tofcal_nodepth" and b.get("ok"):
            out[k] = {"t_diff_mm": float(np.linalg.norm(np.subtract(a["t_mm"], b["t_mm"]))),
                      "r_diff_deg": rotation_angle_deg(np.asarray(a["R"]), np.asarray(b["R"]))}
    return out


def _registered(folder: Path, ds, board, *, out_dir: Path) -> dict[str, Any]:
    """`tofcal calibrate stereo` on an RGB + registered-depth set (no IR), as a subprocess."""
    import json

    from .memory import run_measured, tofcal_cmd

    out_dir.mkdir(parents=True, exist_ok=True)
    det = out_dir / "primesense-detections.json"
    ds.save(det)
    calib = out_dir / "primesense-calib.json"
    r = run_measured(tofcal_cmd("--quiet", "calibrate", "stereo", str(folder), "--board", board.spec,
                                "-o", str(calib), "--force", "--detections", str(det)),
                     log_dir=out_dir / "logs", name="primesense")
    out: dict[str, Any] = {"returncode": r["returncode"], "wall_s": r["wall_s"], "stderr_tail": r["stderr_tail"]}
    if r["returncode"] == 0 and calib.is_file():
        from tofcal.geometry import rotation_angle_deg

        c = json.loads(calib.read_text())
        dm = c.get("depth_model", {})
        e = c["extrinsics"]["tof_to_rgb"]
        out.update({"depth_scale": dm.get("scale"), "depth_offset_mm": dm.get("offset_mm"),
                    "depth_std": dm.get("std"), "depth_residual_mm": c.get("stereo", {}).get("depth_residual_mm"),
                    "registration_t_mm": e["t_mm"],
                    "registration_rotation_deg": rotation_angle_deg(np.asarray(e["R"]), np.eye(3)),
                    "rgb_rms_px": c["cameras"]["rgb"].get("rms_px"),
                    "warnings": c.get("solve", {}).get("warnings", [])})
    return out


def run_all(names: list[str] | None = None, *, out_dir: Path, jobs: int | None = None) -> dict[str, Any]:
    out = {}
    for name in names or list(BOARDS):
        try:
            out[name] = run_set(name, out_dir=out_dir, jobs=jobs)
        except Exception as e:  # noqa: BLE001 - one broken set must not stop the others
            out[name] = {"present": True, "error": f"{type(e).__name__}: {e}"}
            log(f"real set {name} failed: {type(e).__name__}: {e}")
    return out
