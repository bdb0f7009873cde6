"""Compare a calibration with a synthetic rig's ground truth (truth.json).

Used by `tofcal demo`, the tests and the benchmarks. Errors are estimate - truth.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..camera import CameraModel
from ..geometry import rotation_angle_deg
from ..depth_model import over_the_image
from ..rig import DepthModel


def camera_errors(est: dict[str, Any], true: dict[str, Any], *,
                  region_px: np.ndarray | None = None) -> dict[str, float]:
    """Intrinsics errors: fx, fy relative (%), cx, cy (px), and the max projection difference
    (px) over the whole image (``proj_max_px``) and, when ``region_px`` (the points where the
    camera saw the board) is given, inside their convex hull (``proj_cov_max_px``). Outside the
    covered region the distortion polynomial is extrapolated, so the whole-image figure is
    dominated by the image corners the board never reached."""
    from .baseline import projection_diff

    a = CameraModel.from_dict(est)
    b = CameraModel.from_dict(true)
    out = {
        "fx_pct": 100.0 * (a.fx - b.fx) / b.fx,
        "fy_pct": 100.0 * (a.fy - b.fy) / b.fy,
        "cx_px": a.cx - b.cx,
        "cy_px": a.cy - b.cy,
    }
    out["proj_max_px"] = projection_diff(a, b)["max_px"]
    if region_px is not None and len(region_px) >= 3:
        out["proj_cov_max_px"] = projection_diff(a, b, region_px=region_px)["max_px"]
    return out


def depth_model_error_mm(est: dict[str, Any], true: dict[str, Any], *,
                         z_range_mm: tuple[float, float] = (500.0, 2500.0)) -> float:
    """Worst |corrected depth (estimated model) - corrected depth (true model)| over z_range,
    for the measured depths a sensor reports in that range; over a 9 x 9 grid of pixel
    positions spanning the image when either model depends on the pixel position."""
    te, tt = DepthModel.from_dict(est), DepthModel.from_dict(true)
    z_true, pn = over_the_image(np.linspace(*z_range_mm, 201), te.needs_pixel or tt.needs_pixel)
    z_meas = tt.measured_from_true(z_true, pix_n=pn)
    return float(np.max(np.abs(te.apply(z_meas, pix_n=pn) - z_true)))


def compare_to_truth(calib: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """Errors of a results dict against a truth dict, for every part both hold."""
    from .baseline import coverage_points

    out: dict[str, Any] = {"cameras": {}}
    for name, cam in calib.get("cameras", {}).items():
        if name in truth.get("cameras", {}):
            out["cameras"][name] = camera_errors(cam, truth["cameras"][name],
                                                 region_px=coverage_points(calib, name))
    ext, text = calib.get("extrinsics", {}).get("tof_to_rgb"), truth.get("extrinsics", {}).get("tof_to_rgb")
    if ext and text:
        out["t_err_mm"] = float(np.linalg.norm(np.subtract(ext["t_mm"], text["t_mm"])))
        out["t_err_xyz_mm"] = np.subtract(ext["t_mm"], text["t_mm"]).tolist()
        out["r_err_deg"] = rotation_angle_deg(np.asarray(ext["R"]), np.asarray(text["R"]))
    if "depth_model" in calib and "depth_model" in truth:
        out["depth_err_mm"] = depth_model_error_mm(calib["depth_model"], truth["depth_model"])
    return out
