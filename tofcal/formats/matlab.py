"""MATLAB calibrations: Computer Vision Toolbox parameters (.mat) and Bouguet's toolbox.

MATLAB Computer Vision Toolbox (docs/formats.md):
- pixel coordinates are 1-based: the centre of the top-left pixel is (1, 1), so
  MATLAB PrincipalPoint = OpenCV (cx, cy) + 1;
- ``K`` is the column-vector camera matrix [fx s cx; 0 fy cy; 0 0 1] (1-based cx, cy); the
  older ``IntrinsicMatrix`` is its transpose (row-vector convention);
- ``ImageSize`` is [rows cols] = [height width];
- distortion: ``RadialDistortion`` [k1 k2 (k3)], ``TangentialDistortion`` [p1 p2];
- stereo: row vectors post-multiplied, X2 = X1 * RotationOfCamera2 + TranslationOfCamera2,
  so RotationOfCamera2 = R' (transpose of OpenCV's R mapping camera-1 points into camera 2)
  and TranslationOfCamera2 = T' (a row).  tofcal writes camera 1 = ToF, camera 2 = RGB.
- ``MeanReprojectionError`` is the mean Euclidean point error (px), not the RMS.
- a rig (kind ``rig``): ``cameraParams`` per camera (with ``CameraKind``) and a
  ``stereoParams`` per pair with the reference as camera 1 (``Camera1Kind``,
  ``Camera2Kind``); MATLAB's fisheye model is Scaramuzza's, not Kannala-Brandt, so a
  ``fisheye`` camera is refused.

Bouguet's Camera Calibration Toolbox (``Calib_Results.m`` / ``.mat``):
- ``fc`` [fx; fy], ``cc`` [cx; cy], ``alpha_c`` skew (K(1,2) = alpha_c * fc(1)),
  ``kc`` [k1; k2; p1; p2; k3] (OpenCV order), ``nx``, ``ny`` image size;
- pixel origin: Bouguet's convention is that [0; 0] is the centre of the upper-left pixel
  (his parameters page, "Important Convention"), the same as OpenCV, so cc is taken
  unchanged (no 1-based shift, unlike the Computer Vision Toolbox);
- ``fc_error``, ``cc_error``, ``kc_error`` are about three standard deviations (his code
  multiplies the standard errors by 3): tofcal stores ``std = *_error / 3``;
- ``err`` / ``err_std`` is the per-axis standard deviation of the residuals (px), stored as
  ``std_xy_px``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import (STEREO_ORDER, camera_entry, camera_name, check_writable, extrinsics_entry, make_results, pair_names,
               relative_pose, rig_cameras, rig_pair_results, select_cameras, sibling_files, stereo_pair,
               write_bytes_atomic)

#: Bouguet's *_error values are this many standard deviations.
BOUGUET_SIGMAS = 3.0


# --------------------------------------------------------------------------------------
# reading .mat

def _loadmat(path: Path) -> dict[str, Any]:
    import scipy.io

    try:
        d = scipy.io.loadmat(str(path), simplify_cells=True)
    except NotImplementedError:
        raise InputError(f"{path}: a MATLAB v7.3 (HDF5) .mat file; save it with "
                         "save(FILE, VAR, '-v7') so it can be read") from None
    except Exception as e:  # scipy raises ValueError, TypeError, OSError, IndexError, ... for a bad file
        raise InputError(f"{path}: not a readable MATLAB .mat file ({str(e)[:120] or type(e).__name__})") from None
    return {k: v for k, v in d.items() if not k.startswith("__")}


def _is_opaque(v: Any) -> bool:
    return type(v).__name__ == "MatlabOpaque" or (
        isinstance(v, np.ndarray) and v.dtype.names is not None and "s0" in v.dtype.names)


def _arr(s: dict[str, Any], key: str, path: Any, what: str) -> np.ndarray:
    try:
        return np.asarray(s[key], dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{path}: field {what}{key} is not numeric") from None


def _camera_from_struct(s: dict[str, Any], path: Any, what: str = "") -> dict[str, Any]:
    """A results camera entry from cameraParameters-like fields (MATLAB conventions)."""
    if isinstance(s.get("Intrinsics"), dict):  # a nested cameraIntrinsics struct
        inner = dict(s["Intrinsics"])
        merged = {**s, **{k: v for k, v in inner.items() if k not in s}}
        s = merged
    if "K" in s:
        K1 = _arr(s, "K", path, what).reshape(3, 3)
    elif "IntrinsicMatrix" in s:
        K1 = _arr(s, "IntrinsicMatrix", path, what).reshape(3, 3).T
    elif "FocalLength" in s and "PrincipalPoint" in s:
        f = _arr(s, "FocalLength", path, what).ravel()
        c = _arr(s, "PrincipalPoint", path, what).ravel()
        skew = float(np.ravel(s.get("Skew", 0.0))[0]) if np.size(s.get("Skew", 0.0)) else 0.0
        K1 = np.array([[f[0], skew, c[0]], [0.0, f[1], c[1]], [0.0, 0.0, 1.0]])
    else:
        raise InputError(f"{path}: missing field {what}K (or IntrinsicMatrix, or FocalLength and "
                         "PrincipalPoint) of a cameraParameters struct")
    if not np.allclose(K1[2], [0, 0, 1]) or abs(K1[1, 0]) > 1e-9:
        raise InputError(f"{path}: field {what}K is not an upper-triangular camera matrix "
                         "(is IntrinsicMatrix transposed?)")
    K = K1.copy()
    K[0, 2] -= 1.0  # MATLAB 1-based -> OpenCV 0-based
    K[1, 2] -= 1.0
    rad = np.ravel(_arr(s, "RadialDistortion", path, what)) if "RadialDistortion" in s else np.zeros(2)
    tan = np.ravel(_arr(s, "TangentialDistortion", path, what)) if "TangentialDistortion" in s else np.zeros(2)
    if rad.size not in (0, 2, 3) or tan.size not in (0, 2):
        raise InputError(f"{path}: {what}RadialDistortion must have 2 or 3 values and "
                         f"TangentialDistortion 2, got {rad.size} and {tan.size}")
    rad = np.concatenate([rad, np.zeros(3 - rad.size)])
    tan = np.concatenate([tan, np.zeros(2 - tan.size)])
    dist = [rad[0], rad[1], tan[0], tan[1], rad[2]]
    size = None
    if "ImageSize" in s and np.size(s["ImageSize"]) >= 2:
        rows, cols = np.ravel(_arr(s, "ImageSize", path, what))[:2]
        size = [int(cols), int(rows)]
    e = camera_entry(K, dist, size, source=str(path))
    if "ReprojectionErrors" in s and np.size(s["ReprojectionErrors"]):
        _errors_from_residuals(_arr(s, "ReprojectionErrors", path, what), e)
    if "MeanReprojectionError" in s and np.size(s["MeanReprojectionError"]):
        e["mean_px"] = float(np.ravel(s["MeanReprojectionError"])[0])
    if "RMSReprojectionError" in s and np.size(s["RMSReprojectionError"]):
        e["rms_px"] = float(np.ravel(s["RMSReprojectionError"])[0])
    errs = s.get("IntrinsicsErrors") if isinstance(s.get("IntrinsicsErrors"), dict) else s
    if "FocalLengthError" in errs and "PrincipalPointError" in errs:
        fe = np.ravel(np.asarray(errs["FocalLengthError"], float))
        ce = np.ravel(np.asarray(errs["PrincipalPointError"], float))
        re_ = np.ravel(np.asarray(errs.get("RadialDistortionError", np.zeros(3)), float))
        te = np.ravel(np.asarray(errs.get("TangentialDistortionError", np.zeros(2)), float))
        re_ = np.concatenate([re_, np.zeros(max(0, 3 - re_.size))])
        te = np.concatenate([te, np.zeros(max(0, 2 - te.size))])
        e["std"] = {"fx": float(fe[0]), "fy": float(fe[1]), "cx": float(ce[0]), "cy": float(ce[1]),
                    "dist": [float(re_[0]), float(re_[1]), float(te[0]), float(te[1]), float(re_[2])]}
    return e


def _errors_from_residuals(r: np.ndarray, e: dict[str, Any]) -> None:
    """MATLAB ReprojectionErrors (M points x 2 x P views) -> rms_px, mean_px, per_view."""
    r = np.asarray(r, float)
    if r.ndim == 2:
        r = r[:, :, None]
    if r.ndim != 3 or r.shape[1] != 2:
        return
    d = np.hypot(r[:, 0, :], r[:, 1, :])  # (M, P)
    ok = np.isfinite(d)
    e["rms_px"] = float(np.sqrt(np.mean(d[ok] ** 2)))
    e["mean_px"] = float(np.mean(d[ok]))
    rows = []
    for j in range(d.shape[1]):
        dj = d[ok[:, j], j]
        rows.append({"view": str(j + 1), "rms_px": float(np.sqrt(np.mean(dj ** 2))),
                     "mean_px": float(np.mean(dj)), "n_points": int(dj.size)})
    e["per_view"] = rows


def _find_struct(d: dict[str, Any], path: Path) -> dict[str, Any]:
    keys = ("K", "IntrinsicMatrix", "FocalLength", "CameraParameters1", "Intrinsics")
    if any(k in d for k in keys):
        return d  # saved with save(FILE, '-struct', 's')
    structs = {k: v for k, v in d.items() if isinstance(v, dict)}
    good = {k: v for k, v in structs.items() if any(x in v for x in keys)}
    if len(good) >= 1:
        for pref in ("stereoParams", "cameraParams", "params", "s"):
            if pref in good:
                return good[pref]
        return good[sorted(good)[0]]
    opaque = [k for k, v in d.items() if _is_opaque(v)]
    if opaque:
        raise InputError(f"{path}: variable {opaque[0]!r} is a MATLAB object scipy cannot read; in MATLAB "
                         f"run s = toStruct({opaque[0]}); save(FILE, 's') and read that file")
    raise InputError(f"{path}: no cameraParameters / stereoParameters struct (fields K or IntrinsicMatrix, "
                     "or CameraParameters1/CameraParameters2) nor Bouguet variables fc, cc, kc; "
                     f"variables found: {', '.join(sorted(d)) or 'none'}")


def _str(v: Any) -> str | None:
    if isinstance(v, str):
        return v
    if isinstance(v, np.ndarray) and v.dtype.kind in "US" and v.size == 1:
        return str(v.ravel()[0])
    return None


def read_mat(path: str | os.PathLike, *, camera: str | None = None,
             stereo_names: tuple[str, str] = STEREO_ORDER) -> dict[str, Any]:
    """Read a MATLAB .mat: a cameraParameters/stereoParameters-like struct or Bouguet's variables."""
    path = Path(path)
    d = _loadmat(path)
    if all(k in d for k in ("fc", "cc", "kc")):
        return bouguet_results(d, path, camera=camera)
    s = _find_struct(d, path)
    if "CameraParameters1" in s or "CameraParameters2" in s:
        for k in ("CameraParameters1", "CameraParameters2"):
            if not isinstance(s.get(k), dict):
                raise InputError(f"{path}: missing field {k} (a struct) of a stereoParameters struct")
        n1 = _str(s.get("Camera1Name")) or stereo_names[0]
        n2 = _str(s.get("Camera2Name")) or stereo_names[1]
        kinds = (_str(s.get("Camera1Kind")), _str(s.get("Camera2Kind")))
        if None not in kinds:  # a pair of a tofcal rig export: camera 1 is the reference
            for k in ("RotationOfCamera2", "TranslationOfCamera2"):
                if k not in s:
                    raise InputError(f"{path}: missing field {k} of a stereoParameters struct")
            from . import unit_scale_to_mm

            R_2_1 = _arr(s, "RotationOfCamera2", path, "").reshape(3, 3).T
            t_2_1 = _arr(s, "TranslationOfCamera2", path, "").ravel() * unit_scale_to_mm(
                _str(s.get("WorldUnits")) or "mm", str(path))
            c1 = _camera_from_struct(s["CameraParameters1"], path, "CameraParameters1.")
            c2 = _camera_from_struct(s["CameraParameters2"], path, "CameraParameters2.")
            return rig_pair_results((n1, n2), (c1, c2), kinds, R_2_1, t_2_1, source_format="matlab", source=path)
        if {n1, n2} != {"tof", "rgb"}:
            raise InputError(f"{path}: stereo cameras named {n1!r} and {n2!r}; tofcal needs 'tof' and 'rgb'")
        c1 = _camera_from_struct(s["CameraParameters1"], path, "CameraParameters1.")
        c2 = _camera_from_struct(s["CameraParameters2"], path, "CameraParameters2.")
        if "RotationOfCamera2" in s and "TranslationOfCamera2" in s:
            R_2_1 = _arr(s, "RotationOfCamera2", path, "").reshape(3, 3).T
            t_2_1 = _arr(s, "TranslationOfCamera2", path, "").ravel()
        elif isinstance(s.get("PoseCamera2"), dict) and "R" in s["PoseCamera2"]:
            # rigidtform3d pose of camera 2 in camera 1: X1 = R X2 + Translation
            p = s["PoseCamera2"]
            R_1_2 = np.asarray(p["R"], float).reshape(3, 3)
            t_1_2 = np.ravel(np.asarray(p.get("Translation", np.zeros(3)), float))
            R_2_1, t_2_1 = R_1_2.T, -R_1_2.T @ t_1_2
        else:
            raise InputError(f"{path}: missing fields RotationOfCamera2 and TranslationOfCamera2 "
                             "of a stereoParameters struct")
        if t_2_1.size != 3:
            raise InputError(f"{path}: TranslationOfCamera2 must have 3 values, got {t_2_1.size}")
        if n1 == "tof":
            R_rgb_tof, t_rgb_tof = R_2_1, t_2_1
        else:
            from ..geometry import invert

            R_rgb_tof, t_rgb_tof = invert(R_2_1, t_2_1)
        unit = _str(s.get("WorldUnits")) or "mm"
        from . import unit_scale_to_mm

        t_rgb_tof = np.asarray(t_rgb_tof) * unit_scale_to_mm(unit, str(path))
        ext = extrinsics_entry(R_rgb_tof, t_rgb_tof, source=str(path))
        if "RotationOfCamera2Error" in s and "TranslationOfCamera2Error" in s and n1 == "tof":
            ext["std"] = {"rvec": np.ravel(np.asarray(s["RotationOfCamera2Error"], float)).tolist(),
                          "t_mm": (np.ravel(np.asarray(s["TranslationOfCamera2Error"], float))
                                   * unit_scale_to_mm(unit, str(path))).tolist()}
        stereo: dict[str, Any] = {}
        if "MeanReprojectionError" in s and np.size(s["MeanReprojectionError"]):
            stereo["mean_px"] = float(np.ravel(s["MeanReprojectionError"])[0])
        if "RMSReprojectionError" in s and np.size(s["RMSReprojectionError"]):
            stereo["rms_px"] = float(np.ravel(s["RMSReprojectionError"])[0])
        return make_results({n1: c1, n2: c2}, source_format="matlab", source=path, extrinsics=ext,
                            stereo=stereo)
    c = _camera_from_struct(s, path)
    notes: list[str] = []
    if _str(s.get("CameraKind")) and _str(s.get("CameraName")):  # a camera of a tofcal rig export
        c["kind"] = _str(s["CameraKind"])
        return make_results({camera or _str(s["CameraName"]): c}, source_format="matlab", source=path)
    name = camera or camera_name(_str(s.get("CameraName")), notes)
    return make_results({name: c}, source_format="matlab", source=path, notes=notes)


# --------------------------------------------------------------------------------------
# Bouguet

def bouguet_results(v: dict[str, Any], path: Any, *, camera: str | None = None) -> dict[str, Any]:
    """Results from Bouguet's variables (fc, cc, kc, alpha_c, nx, ny, *_error, err)."""
    def vec(name: str, n: int | None) -> np.ndarray | None:
        if name not in v:
            return None
        a = np.ravel(np.asarray(v[name], dtype=float))
        if n is not None and a.size != n:
            raise InputError(f"{path}: Bouguet variable {name} must have {n} values, got {a.size}")
        return a

    missing = [k for k in ("fc", "cc", "kc") if k not in v]
    if missing:
        raise InputError(f"{path}: missing Bouguet variable(s) {', '.join(missing)} "
                         "(expected fc, cc, kc and optionally alpha_c, nx, ny, fc_error, cc_error, kc_error, err)")
    fc, cc = vec("fc", 2), vec("cc", 2)
    kc = vec("kc", None)
    if kc.size not in (1, 2, 4, 5):
        raise InputError(f"{path}: Bouguet variable kc must have 5 values, got {kc.size}")
    kc = np.concatenate([kc, np.zeros(5 - kc.size)])
    alpha = float(vec("alpha_c", 1)[0]) if "alpha_c" in v else 0.0
    # Bouguet: pixel [0;0] is the centre of the upper-left pixel (as OpenCV): no shift.
    K = np.array([[fc[0], alpha * fc[0], cc[0]], [0.0, fc[1], cc[1]], [0.0, 0.0, 1.0]])
    size = None
    if "nx" in v and "ny" in v:
        size = [int(vec("nx", 1)[0]), int(vec("ny", 1)[0])]
    e = camera_entry(K, kc, size, source=str(path))
    fe, ce, ke = vec("fc_error", 2), vec("cc_error", 2), vec("kc_error", None)
    if fe is not None and ce is not None:
        ke = np.zeros(5) if ke is None else np.concatenate([ke, np.zeros(5 - ke.size)])[:5]
        s = BOUGUET_SIGMAS
        e["std"] = {"fx": float(fe[0] / s), "fy": float(fe[1] / s), "cx": float(ce[0] / s),
                    "cy": float(ce[1] / s), "dist": [float(x / s) for x in ke]}
    for name in ("err_std", "err"):
        if name in v:
            err = vec(name, 2)
            e["std_xy_px"] = [float(err[0]), float(err[1])]
            break
    notes = [f"Bouguet *_error values divided by {BOUGUET_SIGMAS:g} to give 1-sigma std",
             "Bouguet pixel origin: [0;0] = centre of the upper-left pixel (same as OpenCV)"]
    if alpha:
        notes.append(f"skew alpha_c = {alpha:g} kept in K[0][1] = alpha_c * fc(1)")
    if "est_dist" in v:
        e["fixed_dist"] = [bool(x == 0) for x in np.ravel(np.asarray(v["est_dist"], float))]
    return make_results({camera or "rgb": e}, source_format="bouguet", source=path, notes=notes)


_ASSIGN = re.compile(r"^\s*([A-Za-z_]\w*)\s*=\s*(\[[^\]]*\]|[-+0-9.eEinfINFaN]+)\s*;", re.MULTILINE)


def parse_m_assignments(text: str) -> dict[str, np.ndarray]:
    """Numeric assignments ``name = [ a ; b ];`` / ``name = 3;`` of a MATLAB script (comments dropped)."""
    text = "\n".join(line.split("%", 1)[0] for line in text.splitlines())
    out: dict[str, np.ndarray] = {}
    for m in _ASSIGN.finditer(text):
        body = m.group(2).strip().strip("[]")
        vals = [t for t in re.split(r"[\s,;]+", body) if t]
        try:
            out[m.group(1)] = np.array([float(t) for t in vals], dtype=float)
        except ValueError:
            continue
    return out


def read_bouguet_m(path: str | os.PathLike, *, camera: str | None = None) -> dict[str, Any]:
    """Read a Bouguet ``Calib_Results.m``-style script (fc, cc, kc, ... assignments)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    return bouguet_results(parse_m_assignments(text), path, camera=camera)


def bouguet_m_text(results: dict[str, Any], camera: str = "rgb") -> str:
    """A Calib_Results.m-style script for one camera (fc, cc, kc, alpha_c, nx, ny, *_error = 3 std)."""
    c = results["cameras"][camera]
    K = np.asarray(c["K"], float)
    d = list(c["dist"])[:5]
    if any(abs(x) > 0 for x in list(c["dist"])[5:]):
        raise InputError(f"camera {camera!r}: Bouguet's kc has no k4..k6 (rational model)")

    def v(a: Any) -> str:
        return "[ " + " ; ".join(f"{float(x):.15f}" for x in a) + " ]"

    lines = ["% Intrinsic camera parameters (Bouguet Calib_Results.m layout), written by tofcal",
             "% pixel origin: [0;0] = centre of the upper-left pixel; *_error = 3 standard deviations", "",
             f"fc = {v([K[0, 0], K[1, 1]])};", f"cc = {v([K[0, 2], K[1, 2]])};",
             f"alpha_c = {K[0, 1] / K[0, 0]:.15f};", f"kc = {v(d)};"]
    std = c.get("std")
    if std:
        s = BOUGUET_SIGMAS
        lines += [f"fc_error = {v([s * std['fx'], s * std['fy']])};",
                  f"cc_error = {v([s * std['cx'], s * std['cy']])};",
                  f"kc_error = {v([s * x for x in list(std.get('dist', [0] * 5))[:5]])};"]
    if "std_xy_px" in c:
        lines.append(f"err = {v(c['std_xy_px'])};")
    if "image_size" in c:
        lines += [f"nx = {int(c['image_size'][0])};", f"ny = {int(c['image_size'][1])};"]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# writing .mat

def camera_struct(name: str, cam, entry: dict[str, Any]) -> dict[str, Any]:
    """cameraParameters fields (MATLAB conventions) for one camera."""
    if cam.lens_model == "fisheye":
        raise InputError(f"camera {name!r}: MATLAB has no Kannala-Brandt (OpenCV fisheye) model (its "
                         "fisheyeParameters are Scaramuzza's); export it as kalibr, opencv or ros")
    if cam.lens_model == "opencv8" and any(cam.dist[5:]):
        raise InputError(f"camera {name!r}: MATLAB cameraParameters has no k4..k6 "
                         "(rational model); calibrate with lens model opencv5")
    k1, k2, p1, p2, k3 = cam.dist[:5]
    K1 = cam.K.copy()
    K1[0, 2] += 1.0  # OpenCV 0-based -> MATLAB 1-based
    K1[1, 2] += 1.0
    s: dict[str, Any] = {
        "CameraName": name,
        "K": K1,
        "IntrinsicMatrix": K1.T,
        "FocalLength": np.array([[cam.fx, cam.fy]]),
        "PrincipalPoint": np.array([[K1[0, 2], K1[1, 2]]]),
        "Skew": 0.0,
        "RadialDistortion": np.array([[k1, k2, k3]]),
        "TangentialDistortion": np.array([[p1, p2]]),
        "ImageSize": np.array([[cam.height, cam.width]], dtype=float),
        "NumRadialDistortionCoefficients": 3.0,
        "EstimateTangentialDistortion": True,
        "EstimateSkew": False,
        "WorldUnits": "mm",
    }
    if entry.get("mean_px") is not None:
        s["MeanReprojectionError"] = float(entry["mean_px"])
    if entry.get("rms_px") is not None:
        s["RMSReprojectionError"] = float(entry["rms_px"])
    std = entry.get("std")
    if std and all(k in std for k in ("fx", "fy", "cx", "cy")):
        sd = list(std.get("dist", [0.0] * 5)) + [0.0] * 5
        s["IntrinsicsErrors"] = {
            "FocalLengthError": np.array([[std["fx"], std["fy"]]]),
            "PrincipalPointError": np.array([[std["cx"], std["cy"]]]),
            "RadialDistortionError": np.array([[sd[0], sd[1], sd[4]]]),
            "TangentialDistortionError": np.array([[sd[2], sd[3]]]),
            "SkewError": 0.0,
        }
    return s


def export_matlab(results: dict[str, Any], out_path: str | os.PathLike, *, camera: str = "both",
                  force: bool = False) -> list[Path]:
    """Write a .mat: variable ``cameraParams`` (one camera) or ``stereoParams`` (the pair).

    ``stereoParams``: CameraParameters1 = ToF, CameraParameters2 = RGB, RotationOfCamera2 =
    R_rgb_tof' and TranslationOfCamera2 = t_rgb_tof_mm' (MATLAB row-vector convention).
    """
    import io

    import scipy.io

    out_path = Path(out_path)
    if out_path.suffix.lower() != ".mat":
        raise InputError(f"{out_path}: a MATLAB export needs a .mat file name")
    from .results import is_rig

    if is_rig(results):
        return _export_rig(results, out_path, camera=camera, force=force)
    cams = select_cameras(results, camera)
    pair = stereo_pair(results) if camera == "both" else None
    if len(cams) == 1 or pair is None:
        if len(cams) != 1:
            raise InputError("results hold two cameras without extrinsics; export one with --camera rgb|tof")
        (n, cam), = cams.items()
        var = {"cameraParams": camera_struct(n, cam, results["cameras"][n])}
    else:
        R, t = pair
        s = {"CameraParameters1": camera_struct("tof", cams["tof"], results["cameras"]["tof"]),
             "CameraParameters2": camera_struct("rgb", cams["rgb"], results["cameras"]["rgb"]),
             "Camera1Name": "tof", "Camera2Name": "rgb",
             "RotationOfCamera2": R.T, "TranslationOfCamera2": t.reshape(1, 3), "WorldUnits": "mm"}
        st = results.get("stereo") or {}
        if st.get("mean_px") is not None:
            s["MeanReprojectionError"] = float(st["mean_px"])
        if st.get("rms_px") is not None:
            s["RMSReprojectionError"] = float(st["rms_px"])
        ext_std = results["extrinsics"]["tof_to_rgb"].get("std") or {}
        if "rvec" in ext_std and "t_mm" in ext_std:
            # MATLAB's rotation vector is that of R' = -rvec: same standard deviations
            s["RotationOfCamera2Error"] = np.asarray(ext_std["rvec"], float).reshape(1, 3)
            s["TranslationOfCamera2Error"] = np.asarray(ext_std["t_mm"], float).reshape(1, 3)
        var = {"stereoParams": s}
    check_writable([out_path], force=force)
    buf = io.BytesIO()
    scipy.io.savemat(buf, var, oned_as="row", do_compression=True)
    return [write_bytes_atomic(out_path, buf.getvalue())]


def _mat_bytes(var: dict[str, Any]) -> bytes:
    import io

    import scipy.io

    buf = io.BytesIO()
    scipy.io.savemat(buf, var, oned_as="row", do_compression=True)
    return buf.getvalue()


def _export_rig(results: dict[str, Any], out_path: Path, *, camera: str, force: bool) -> list[Path]:
    """A rig: ``cameraParams`` in ``<stem>_<name>.mat`` per camera and ``stereoParams`` in
    ``<stem>_<reference>_<name>.mat`` per pair (camera 1 = the reference); ``out_path``
    itself when one camera is selected."""
    ref, cams, blocks = rig_cameras(results, camera)

    def one(n: str) -> dict[str, Any]:
        return {"cameraParams": {**camera_struct(n, cams[n], results["cameras"][n]),
                                 "CameraKind": blocks[n]["kind"]}}

    if len(cams) == 1:
        files = {out_path: one(next(iter(cams)))}
    else:
        pairs = pair_names(ref, list(cams))
        paths = sibling_files(out_path, list(cams) + [f"{a}_{b}" for a, b in pairs])
        files = {paths[n]: one(n) for n in cams}
        for a, b in pairs:
            R, t = relative_pose(blocks, b, a)  # X_b = R X_a + t
            files[paths[f"{a}_{b}"]] = {"stereoParams": {
                "CameraParameters1": camera_struct(a, cams[a], results["cameras"][a]),
                "CameraParameters2": camera_struct(b, cams[b], results["cameras"][b]),
                "Camera1Name": a, "Camera2Name": b,
                "Camera1Kind": blocks[a]["kind"], "Camera2Kind": blocks[b]["kind"],
                "RotationOfCamera2": R.T, "TranslationOfCamera2": t.reshape(1, 3), "WorldUnits": "mm"}}
    data = {p: _mat_bytes(var) for p, var in files.items()}  # every struct built before any write
    check_writable(list(data), force=force)
    return [write_bytes_atomic(p, b) for p, b in data.items()]
