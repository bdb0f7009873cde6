"""The joint solve's self-checks: does the joint model fit what each camera says alone?

Pure functions on numbers the calibration job collects (tofcal.calibrate runs them after a
joint solve and acts on them): each returns a list of :class:`Finding` (a one-line message
and the numbers behind it). The job stores them in the results file (``checks``) and among
the solve's warnings; ``calibrate --strict`` exits 3 when any fired.

- :func:`intrinsics_moves`: an intrinsic of the joint solve more than ``n_sigma`` standard
  errors (of the camera's own single calibration) from that calibration.
- :func:`noise_ratios`: a camera's noise sigma in the joint solve much larger than alone:
  the joint model does not fit (depth kind, depth model, unsynchronized views, board).
- :func:`disagreeing_views`: views whose cameras disagree with each other while each agrees
  with its own calibration (unsynchronized shots, a board moved between exposures).
- :func:`depth_trend`: a depth residual that depends on the pixel position or the distance
  (the depth model is too simple).
- :func:`depth_kind_fits`: the board-plane depth fitted as z and as radial with the same
  correction model: the worse of the two named when it is the one chosen.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

INTRINSICS = ("fx", "fy", "cx", "cy")


@dataclass
class Finding:
    """One fired self-check. check : its name; message : one line for the user;
    values : the numbers behind it (JSON-able)."""

    check: str
    message: str
    camera: str | None = None
    values: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"check": self.check, "camera": self.camera, "message": self.message, **self.values}


def intrinsics_moves(joint: Mapping[str, Mapping[str, float]], joint_std: Mapping[str, Mapping[str, float]],
                     single: Mapping[str, Mapping[str, float]], single_std: Mapping[str, Mapping[str, float]], *,
                     n_sigma: float = 5.0) -> list[Finding]:
    """Intrinsics (fx, fy, cx, cy) of the joint solve farther than ``n_sigma`` standard errors
    from the camera's own single calibration.

    joint / single : {camera: {fx, fy, cx, cy}} px; *_std : their standard errors. The unit
    is the single calibration's standard error (what the camera alone knows); a parameter
    held fixed in the joint solve (std 0 and equal values) never fires.
    """
    out = []
    for cam, j in joint.items():
        if cam not in single:
            continue
        s, ss = single[cam], single_std[cam]
        for p in INTRINSICS:
            se = float(ss.get(p) or 0.0)
            if not se > 0:
                continue
            diff = float(j[p]) - float(s[p])
            z = abs(diff) / se
            if z > n_sigma:
                rel = 100.0 * diff / float(s[p]) if p in ("fx", "fy") else None
                out.append(Finding(
                    "intrinsics_moved",
                    f"{cam} {p} {float(j[p]):.2f} px in the joint solve vs {float(s[p]):.2f} alone: "
                    f"{diff:+.2f} px" + (f" ({rel:+.2f} %)" if rel is not None else "")
                    + f", {z:.1f} standard errors of the {cam}-only calibration (+-{se:.2f})",
                    cam, {"parameter": p, "joint": float(j[p]), "single": float(s[p]), "diff": diff,
                          "n_sigma": z, "single_std": se, "joint_std": float(joint_std[cam].get(p) or 0.0)}))
    return out


def noise_ratios(joint_sigma: Mapping[str, float], single_sigma: Mapping[str, float], *, ratio: float = 2.0,
                 worst_views: Mapping[str, Sequence[str]] | None = None) -> list[Finding]:
    """Cameras whose noise sigma (px per axis) in the joint solve exceeds ``ratio`` x alone."""
    out = []
    for cam, sj in joint_sigma.items():
        sa = single_sigma.get(cam)
        if sa is None or not sa > 0 or sj is None:
            continue
        r = float(sj) / float(sa)
        if r > ratio:
            views = list((worst_views or {}).get(cam) or [])
            out.append(Finding(
                "noise_joint_vs_alone",
                f"{cam} noise sigma {sj:.3f} px in the joint solve vs {sa:.3f} px alone ({r:.1f}x): the joint "
                f"model does not fit these data; likely causes: unsynchronized views"
                + (f" (worst: {', '.join(views)})" if views else "")
                + ", a wrong depth kind (--depth-kind), a depth model too simple (--depth-model), a mislabelled "
                  "board (size or corner order)", cam,
                {"joint_sigma_px": float(sj), "single_sigma_px": float(sa), "ratio": r, "worst_views": views}))
    return out


def disagreeing_views(joint_rms: Mapping[str, Mapping[str, float]], single_rms: Mapping[str, Mapping[str, float]],
                      *, ratio: float = 5.0, exclude_ratio: float = 8.0, own_ratio: float = 3.0,
                      min_px: float = 0.3) -> list[Finding]:
    """Views whose cameras disagree with each other while each agrees with its own calibration.

    joint_rms / single_rms : {camera: {view: rms px}} of the views both solves used. A view
    fires for a camera when its joint rms is > ``ratio`` x that camera's median joint view
    rms (and > ``min_px``) while its single rms is within ``own_ratio`` x the camera's median
    single view rms: the pose the other cameras force on it does not fit, its own does. The
    most deviant camera names the view (one finding per view). Beyond ``exclude_ratio`` x
    the finding says the view is left out (``values["exclude"]``: the job re-solves without
    it); between ``ratio`` and ``exclude_ratio`` it is only named (kept: a borderline view is
    not worth losing the data of).
    """
    med_j = {c: float(np.median(list(v.values()))) for c, v in joint_rms.items() if v}
    med_s = {c: float(np.median(list(v.values()))) for c, v in single_rms.items() if v}
    worst: dict[str, tuple[float, str, float, float]] = {}
    for cam, per in joint_rms.items():
        if cam not in med_s or not med_j.get(cam):
            continue
        for view, j in per.items():
            s = single_rms[cam].get(view)
            if s is None:
                continue
            k = j / med_j[cam]
            if k > ratio and j > min_px and s <= own_ratio * med_s[cam] and (view not in worst or k > worst[view][0]):
                worst[view] = (k, cam, j, s)
    out = []
    for view, (k, cam, j, s) in sorted(worst.items(), key=lambda kv: -kv[1][0]):
        others = {c: float(joint_rms[c][view]) for c in joint_rms if c != cam and view in joint_rms[c]}
        excl = k > exclude_ratio
        out.append(Finding(
            "cameras_disagree",
            f"view {view}: {cam} {j:.2f} px off in the joint solve ({k:.0f}x the median view, "
            + ", ".join(f"{c} {v:.2f} px" for c, v in others.items())
            + f") while its {cam}-only calibration fits it at {s:.2f} px: the cameras disagree (shots not taken at "
            + ("the same instant?); left out of the joint solve, kept for the single-camera calibrations" if excl else
               f"the same instant?); kept (under {exclude_ratio:g}x the median view; --exclude {view} to leave it out)"),
            cam, {"view": view, "joint_rms_px": j, "single_rms_px": s, "x_median": k, "others_px": others,
                  "exclude": bool(excl)}))
    return out


def depth_trend(pixels_px: np.ndarray, distance_mm: np.ndarray, residual_mm: np.ndarray,
                image_size: tuple[int, int], *, camera: str = "tof", min_mm: float = 1.0,
                sigma_fraction: float = 0.5) -> list[Finding]:
    """A depth residual that varies with the pixel position or with the distance.

    Regresses the residual (measured - predicted, mm) on [1, x, y, x^2 + y^2, t] with x, y
    the pixel offset from the image centre over half the width (so the corners are at about
    +-1) and t the distance in m from the mean. A term fires when the change it predicts
    over the image (pixel terms: the range over the samples' pixels) or over the distances
    covered (distance term) is more than max(``min_mm``, ``sigma_fraction`` x the residual
    sigma) and the term is significant (|t| > 5 with the residual scatter per view taken
    into account by using views, not samples, as the degrees of freedom).
    """
    px = np.asarray(pixels_px, float).reshape(-1, 2)
    d = np.asarray(distance_mm, float).ravel()
    r = np.asarray(residual_mm, float).ravel()
    if len(r) < 50:
        return []
    w, h = image_size
    x = (px[:, 0] - (w - 1) / 2) / (w / 2)
    y = (px[:, 1] - (h - 1) / 2) / (w / 2)
    t = (d - d.mean()) / 1000.0
    A = np.column_stack([np.ones_like(x), x, y, x * x + y * y, t])
    coef, *_ = np.linalg.lstsq(A, r, rcond=None)
    fit = A @ coef
    sigma = float(np.std(r - fit))
    thresh = max(min_mm, sigma_fraction * sigma)
    # standard errors with an effective sample size: neighbouring samples of one view share
    # the view's pose error, so count ~ samples / 50 independent ones (>= 2 per parameter)
    n_eff = max(len(r) / 50.0, 2.0 * A.shape[1])
    cov = np.linalg.pinv(A.T @ A) * sigma ** 2 * len(r) / n_eff
    se = np.sqrt(np.maximum(np.diag(cov), 1e-30))
    pix_part = A[:, 1:4] @ coef[1:4]
    dist_part = A[:, 4] * coef[4]
    pix_range = float(np.percentile(pix_part, 97.5) - np.percentile(pix_part, 2.5))
    dist_range = float(np.percentile(dist_part, 97.5) - np.percentile(dist_part, 2.5))
    tstat = np.abs(coef) / se
    out = []
    if pix_range > thresh and np.max(tstat[1:4]) > 5:
        out.append(Finding(
            "depth_vs_pixel",
            f"{camera} depth residual varies by {pix_range:.1f} mm across the image (x {coef[1]:+.1f}, y {coef[2]:+.1f}, "
            f"radial {coef[3]:+.1f} mm at the image edge; residual sigma {sigma:.1f} mm): the depth model is too simple "
            f"for this sensor (a pixel-position term: --depth-model scale_pixel_offset / scale_offset_pixel, or auto; "
            f"or the ToF intrinsics/distortion)", camera,
            {"range_mm": pix_range, "coef_x_mm": float(coef[1]), "coef_y_mm": float(coef[2]),
             "coef_r2_mm": float(coef[3]), "sigma_mm": sigma}))
    if dist_range > thresh and tstat[4] > 5:
        out.append(Finding(
            "depth_vs_distance",
            f"{camera} depth residual changes by {dist_range:.1f} mm over {d.min():.0f}-{d.max():.0f} mm "
            f"({coef[4]:+.1f} mm per m; residual sigma {sigma:.1f} mm): the depth model is too simple (a "
            f"distance-dependent term: --depth-model scale_offset_wiggle / scale_offset_quadratic, or auto)", camera,
            {"range_mm": dist_range, "slope_mm_per_m": float(coef[4]), "sigma_mm": sigma}))
    return out


def fit_depth_model(model, measured_mm: np.ndarray, true_mm: np.ndarray, *,
                    pix_n: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(params, residual = apply(params, measured) - true) of ``model`` (tofcal.depth_model)
    fitted by robust least squares (soft L1 at 10 mm: gross outliers do not steer it);
    ``pix_n`` (N, 2) the samples' scaled pixels (tofcal.depth_model.normalized_pixel), for
    the pixel-position models."""
    from scipy.optimize import least_squares

    m = np.asarray(measured_mm, float)
    t = np.asarray(true_mm, float)
    p0 = np.array(model.identity, float)
    sol = least_squares(lambda p: model.apply(p, m, pix_n=pix_n) - t, p0,
                        jac=lambda p: model.d_apply(p, m, pix_n=pix_n)[0], loss="soft_l1", f_scale=10.0)
    return sol.x, model.apply(sol.x, m, pix_n=pix_n) - t


def depth_kind_fits(measured_mm: np.ndarray, z_plane_mm: np.ndarray, ray_norm: np.ndarray, model, *,
                    chosen: str, camera: str = "tof", margin: float = 1.2, pix_n: np.ndarray | None = None
                    ) -> tuple[dict[str, float], list[Finding]]:
    """The board-plane depth (z along each ray, and ``ray_norm`` = |ray| with z = 1) fitted to
    the measured depth as z and as radial with ``model``; a Finding when ``chosen`` is worse
    than the other by more than ``margin`` x (median absolute residual).

    Returns ({kind: median |residual| mm}, findings).
    """
    med = {}
    for kind in ("z", "radial"):
        true = z_plane_mm * (ray_norm if kind == "radial" else 1.0)
        _, res = fit_depth_model(model, measured_mm, true, pix_n=pix_n)
        med[kind] = float(np.median(np.abs(res)))
    other = "radial" if chosen == "z" else "z"
    out = []
    if med[chosen] > margin * med[other]:
        out.append(Finding(
            "depth_kind",
            f"{camera} depth kind {chosen} fits worse than {other}: board planes from the IR corners leave a median "
            f"|residual| of {med[chosen]:.2f} mm as {chosen} and {med[other]:.2f} mm as {other} (with the {model.name} "
            f"correction); pass --depth-kind {other} (or set [depth] kind in rig.toml) if the sensor reports {other} "
            f"depth (not switched)", camera, {"median_abs_mm": med, "chosen": chosen}))
    return med, out
