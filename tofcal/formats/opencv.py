"""OpenCV FileStorage calibration files (YAML, JSON, XML): read and write.

Layouts read (docs/formats.md):
- one camera: ``camera_matrix`` (or cameraMatrix / K / M) and ``distortion_coefficients``
  (or dist_coeffs / distCoeffs / D), ``image_width``/``image_height`` (or image_size [w, h]),
  as written by OpenCV's calibration sample; errors ``rms`` / ``avg_reprojection_error``
  (both RMS px, as OpenCV's sample computes them), ``mean_error_px``,
  ``per_view_reprojection_errors`` (RMS per view), ``std_intrinsics``.
- a stereo pair: ``K1 D1 K2 D2 R T`` (or M1/M2, cameraMatrix1/2, ...), as stereoCalibrate
  returns them: (R, T) map camera-1 points into camera 2, X2 = R X1 + T.  tofcal writes
  camera 1 = ToF, camera 2 = RGB, so R = R_rgb_tof and T = t_rgb_tof_mm.

A rig (kind ``rig``) is written per camera (``camera_kind`` added) and per pair: the
reference as camera 1 and each other camera as camera 2 (``camera_1_kind``,
``camera_2_kind``), R, T mapping reference points into the other camera (X2 = R X1 + T);
the reader turns such a pair file back into a kind ``rig`` dict.

Pixel convention: OpenCV's, (0, 0) is the centre of the top-left pixel, same as tofcal.
Lengths: mm unless the file says ``translation_unit``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import (STEREO_ORDER, camera_entry, camera_name, check_writable, extrinsics_entry, make_results, pair_names,
               relative_pose, rig_cameras, rig_pair_results, select_cameras, sibling, sibling_files, stereo_pair,
               unit_scale_to_mm)

_K_KEYS = ("camera_matrix", "cameraMatrix", "K", "M", "intrinsic_matrix", "intrinsics_matrix")
_D_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "dist", "distortion")
_K_KEYS_I = {1: ("K1", "M1", "camera_matrix_1", "camera_matrix1", "cameraMatrix1", "left_camera_matrix"),
             2: ("K2", "M2", "camera_matrix_2", "camera_matrix2", "cameraMatrix2", "right_camera_matrix")}
_D_KEYS_I = {1: ("D1", "dist_coeffs_1", "dist_coeffs1", "distCoeffs1", "distortion_coefficients_1",
                 "distortion_coefficients1", "left_distortion_coefficients"),
             2: ("D2", "dist_coeffs_2", "dist_coeffs2", "distCoeffs2", "distortion_coefficients_2",
                 "distortion_coefficients2", "right_distortion_coefficients")}
_RMS_KEYS = ("rms", "rms_px", "avg_reprojection_error", "reprojection_error", "rms_error")
_MEAN_KEYS = ("mean_error_px", "mean_px", "mean_reprojection_error")


# --------------------------------------------------------------------------------------
# turning files into plain python values

def _opencv_matrix(data: Any, rows: Any, cols: Any, sizes: Any, dt: Any, path: Any) -> np.ndarray:
    """An ``opencv-matrix`` (rows, cols, dt, data) or ``opencv-nd-matrix`` (sizes) as an array;
    InputError naming ``path`` when the data are not numbers or do not fill the shape. Built
    here rather than by cv2.FileNode.mat(), which asserts (or, with a ``rows`` and no
    ``cols``, overruns its buffer) on such a file."""
    where = f"{path}: an opencv-matrix"
    if not isinstance(data, (list, tuple, np.ndarray)) or any(isinstance(x, (str, bytes, list, dict, bool))
                                                              or x is None for x in np.ravel(
                                                                  np.asarray(data, dtype=object))):
        raise InputError(f"{where} must hold a list of numbers in 'data'")
    a = np.asarray(data, dtype=float).reshape(-1)

    def count(x: Any, key: str) -> int:
        if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) \
                or not np.isfinite(x) or x < 0 or x != int(x) or x > 1e9:
            raise InputError(f"{where}: '{key}' must be a whole number >= 0, got {str(x)[:40]}")
        return int(x)

    channels = 1
    if isinstance(dt, str) and dt[:1].isdigit():
        channels = count(int("".join(c for c in dt if c.isdigit()) or 1), "dt")
    if rows is not None or cols is not None:
        if rows is None or cols is None:
            raise InputError(f"{where} needs both 'rows' and 'cols'")
        shape = (count(rows, "rows"), count(cols, "cols")) + ((channels,) if channels > 1 else ())
    else:
        if not isinstance(sizes, (list, tuple)) or not sizes:
            sizes = [a.size]
        shape = tuple(count(x, "sizes") for x in sizes)
    if int(np.prod(shape)) != a.size:
        raise InputError(f"{where} of shape {'x'.join(map(str, shape))} holds {a.size} values")
    return a.reshape(shape)


def from_json_value(v: Any, path: Any = "") -> Any:
    """JSON/YAML values -> python, with OpenCV ``{"type_id": "opencv-matrix", ...}`` as arrays."""
    if isinstance(v, dict):
        if v.get("type_id") in ("opencv-matrix", "opencv-nd-matrix") and "data" in v:
            return _opencv_matrix(v["data"], v.get("rows"), v.get("cols"), v.get("sizes"), v.get("dt"), path)
        return {k: from_json_value(x, path) for k, x in v.items()}
    if isinstance(v, list):
        return [from_json_value(x, path) for x in v]
    return v


def _node_value(n: Any, path: Any = "") -> Any:
    if n.isMap():
        keys = tuple(n.keys())
        if "data" in keys and ("rows" in keys or "sizes" in keys) and "dt" in keys:
            def child(k: str) -> Any:
                return _node_value(n.getNode(k), path) if k in keys else None

            return _opencv_matrix(child("data"), child("rows"), child("cols"), child("sizes"), child("dt"), path)
        return {k: _node_value(n.getNode(k), path) for k in keys}
    if n.isSeq():
        return [_node_value(n.at(i), path) for i in range(n.size())]
    if n.isInt():
        return int(n.real())
    if n.isReal():
        return float(n.real())
    if n.isString():
        return n.string()
    return None


def filestorage_to_dict(text: str, path: str | os.PathLike) -> dict[str, Any]:
    """The top-level map of a FileStorage document (YAML/XML/JSON text) as python values."""
    import cv2

    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as e:
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise InputError(f"{path}: not a readable OpenCV FileStorage file ({msg[:160]})") from None
    if not fs.isOpened():
        raise InputError(f"{path}: not a readable OpenCV FileStorage file")
    try:
        root = fs.root()
        return {k: _node_value(root.getNode(k), path) for k in root.keys()}
    finally:
        fs.release()


# --------------------------------------------------------------------------------------
# reading

def _first(d: dict[str, Any], keys: tuple[str, ...]) -> tuple[str | None, Any]:
    for k in keys:
        if k in d and d[k] is not None:
            return k, d[k]
    return None, None


def as_matrix(v: Any, shape: tuple[int, ...] | None, what: str, path: Any) -> np.ndarray:
    """A matrix from an array, nested lists or a ROS-style {rows, cols, data} map."""
    if isinstance(v, dict):
        if "data" not in v:
            raise InputError(f"{path}: field {what!r} has no 'data'")
        a = np.asarray(v["data"], dtype=float)
        if "rows" in v and "cols" in v:
            try:
                a = a.reshape(int(v["rows"]), int(v["cols"]))
            except ValueError:
                raise InputError(f"{path}: field {what!r}: {a.size} values do not fill "
                                 f"{v['rows']}x{v['cols']}") from None
    else:
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{path}: field {what!r} is not numeric") from None
    if shape is not None:
        if a.size != int(np.prod(shape)):
            raise InputError(f"{path}: field {what!r} must have {int(np.prod(shape))} values "
                             f"({'x'.join(map(str, shape))}), got {a.size}")
        a = a.reshape(shape)
    return a


def _num(d: dict[str, Any], keys: tuple[str, ...]) -> float | None:
    k, v = _first(d, keys)
    if k is None:
        return None
    try:
        return float(np.ravel(np.asarray(v, dtype=float))[0])
    except (TypeError, ValueError, IndexError):
        return None


def _size(d: dict[str, Any], suffix: str = "") -> list[int] | None:
    w = d.get(f"image_width{suffix}", d.get(f"width{suffix}"))
    h = d.get(f"image_height{suffix}", d.get(f"height{suffix}"))
    if w is not None and h is not None:
        return [int(w), int(h)]
    for k in (f"image_size{suffix}", f"imageSize{suffix}"):
        if k in d:
            a = np.ravel(np.asarray(d[k], dtype=float))
            if a.size == 2:
                return [int(a[0]), int(a[1])]
    return None


def _errors(d: dict[str, Any], entry: dict[str, Any], suffix: str = "") -> None:
    rms = _num(d, tuple(k + suffix for k in _RMS_KEYS))
    mean = _num(d, tuple(k + suffix for k in _MEAN_KEYS))
    if rms is not None:
        entry["rms_px"] = rms
    if mean is not None:
        entry["mean_px"] = mean
    pv = d.get("per_view_reprojection_errors" + suffix)
    if pv is not None:
        rmss = np.ravel(np.asarray(pv, dtype=float))
        names = d.get("per_view_names" + suffix)
        means = d.get("per_view_mean_errors" + suffix)
        means = None if means is None else np.ravel(np.asarray(means, dtype=float))
        rows = []
        for i, e in enumerate(rmss):
            row: dict[str, Any] = {"view": str(names[i]) if isinstance(names, list) and len(names) == len(rmss)
                                   else str(i), "rms_px": float(e)}
            if means is not None and len(means) == len(rmss):
                row["mean_px"] = float(means[i])
            rows.append(row)
        entry["per_view"] = rows
    k, std = _first(d, tuple(k + suffix for k in ("std_intrinsics", "stdDeviationsIntrinsics",
                                                  "std_deviations_intrinsics")))
    if k is not None:
        s = np.ravel(np.asarray(std, dtype=float))
        n = len(entry["dist"])
        if s.size >= 4:
            entry["std"] = {"fx": float(s[0]), "fy": float(s[1]), "cx": float(s[2]), "cy": float(s[3]),
                            "dist": [float(x) for x in s[4:4 + n]] + [0.0] * max(0, n - (s.size - 4))}


def _camera_from(d: dict[str, Any], kkeys, dkeys, path, *, suffix: str = "", size_suffix: str = ""
                 ) -> dict[str, Any] | None:
    kk, K = _first(d, kkeys)
    if kk is None:
        return None
    K = as_matrix(K, (3, 3), kk, path)
    dk, D = _first(d, dkeys)
    D = np.zeros(5) if dk is None else np.ravel(as_matrix(D, None, dk, path))
    lens = d.get("lens_model" + suffix)
    e = camera_entry(K, D, _size(d, size_suffix), source=str(path),
                     lens_model=lens if lens in ("opencv5", "opencv8", "fisheye") else None)
    _errors(d, e, suffix)
    return e


def read_opencv_dict(d: Any, path: str | os.PathLike, *, camera: str | None = None,
                     stereo_names: tuple[str, str] = STEREO_ORDER) -> dict[str, Any]:
    """Results dict from the top-level map of an OpenCV-style calibration file."""
    if not isinstance(d, dict):
        raise InputError(f"{path}: unknown layout (top level is not a mapping)")
    notes: list[str] = []
    c1 = _camera_from(d, _K_KEYS_I[1], _D_KEYS_I[1], path, suffix="_1", size_suffix="_1")
    c2 = _camera_from(d, _K_KEYS_I[2], _D_KEYS_I[2], path, suffix="_2", size_suffix="_2")
    if c1 is not None or c2 is not None:
        if c1 is None or c2 is None:
            raise InputError(f"{path}: stereo file has only one camera matrix "
                             f"(missing {'K1' if c1 is None else 'K2'})")
        common = _size(d)
        for c in (c1, c2):
            if "image_size" not in c and common is not None:
                c["image_size"] = list(common)
        n1 = str(d.get("camera_1_name") or stereo_names[0])
        n2 = str(d.get("camera_2_name") or stereo_names[1])
        if "camera_1_kind" in d and "camera_2_kind" in d:  # a pair file of a tofcal rig export
            if "R" not in d or "T" not in d:
                raise InputError(f"{path}: a rig pair file without R and T")
            R = as_matrix(d["R"], (3, 3), "R", path)
            T = as_matrix(d["T"], (3,), "T", path) * unit_scale_to_mm(d.get("translation_unit", "mm"), str(path))
            return rig_pair_results((n1, n2), (c1, c2), (str(d["camera_1_kind"]), str(d["camera_2_kind"])),
                                    R, T, source_format="opencv", source=path)
        if {n1, n2} != {"tof", "rgb"}:
            raise InputError(f"{path}: stereo cameras named {n1!r} and {n2!r}; tofcal needs 'tof' and 'rgb'")
        cameras = {n1: c1, n2: c2}
        if "R" not in d or ("T" not in d and "t" not in d):
            notes.append("no stereo R/T in the file: two cameras without extrinsics")
            return make_results(cameras, source_format="opencv", source=path, notes=notes)
        R = as_matrix(d["R"], None, "R", path)
        if R.size == 3:  # a Rodrigues vector
            from ..geometry import R_from_rvec

            R = R_from_rvec(R.ravel())
        R = R.reshape(3, 3)
        T = as_matrix(d.get("T", d.get("t")), (3,), "T", path)
        T = T * unit_scale_to_mm(d.get("translation_unit", "mm"), str(path))
        R_2_1, t_2_1 = R, T  # X2 = R X1 + T
        if n1 == "tof":
            R_rgb_tof, t_rgb_tof = R_2_1, t_2_1
        else:
            from ..geometry import invert

            R_rgb_tof, t_rgb_tof = invert(R_2_1, t_2_1)
        ext = extrinsics_entry(R_rgb_tof, t_rgb_tof, source=str(path))
        srv, stt = d.get("std_rvec"), d.get("std_T")
        if srv is not None and stt is not None and n1 == "tof":
            ext["std"] = {"rvec": np.ravel(np.asarray(srv, float)).tolist(),
                          "t_mm": (np.ravel(np.asarray(stt, float))
                                   * unit_scale_to_mm(d.get("translation_unit", "mm"), str(path))).tolist()}
        stereo: dict[str, Any] = {}
        for key, ks in (("rms_px", _RMS_KEYS), ("mean_px", _MEAN_KEYS)):
            v = _num(d, ks)
            if v is not None:
                stereo[key] = v
        return make_results(cameras, source_format="opencv", source=path, extrinsics=ext,
                            stereo=stereo, notes=notes)
    c = _camera_from(d, _K_KEYS, _D_KEYS, path)
    if c is None:
        raise InputError(f"{path}: unknown layout: no field 'camera_matrix' (or cameraMatrix, K) for "
                         "one camera, nor 'K1'/'K2' (or M1/M2) for a stereo pair")
    if "camera_kind" in d and d.get("camera_name"):  # a camera of a tofcal rig export: keep its name
        c["kind"] = str(d["camera_kind"])
        return make_results({camera or str(d["camera_name"]): c}, source_format="opencv", source=path)
    name = camera or camera_name(d.get("camera_name") or d.get("name"), notes)
    return make_results({name: c}, source_format="opencv", source=path, notes=notes)


def read_opencv(path: str | os.PathLike, **kw: Any) -> dict[str, Any]:
    """Read an OpenCV calibration file (YAML/XML via cv2.FileStorage, JSON) into results."""
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    if path.suffix.lower() == ".json":
        import json

        try:
            d = from_json_value(json.loads(text), path)
        except json.JSONDecodeError as e:
            raise InputError(f"{path}: not valid JSON at line {e.lineno}: {e.msg}") from None
    else:
        d = filestorage_to_dict(text, path)
    return read_opencv_dict(d, path, **kw)


# --------------------------------------------------------------------------------------
# writing

def filestorage_text(items: list[tuple[str, Any]], *, fmt: str = "yaml") -> str:
    """A FileStorage document (``yaml``, ``json`` or ``xml``) holding ``items`` in order.

    Values: str, int, float, bool, 2-D numpy arrays (written as opencv-matrix), lists of str.
    """
    import cv2

    name = {"yaml": "mem.yaml", "json": "mem.json", "xml": "mem.xml"}[fmt]
    fs = cv2.FileStorage(name, cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    for k, v in items:
        if isinstance(v, (bool, np.bool_)):
            fs.write(k, int(v))
        elif isinstance(v, (int, np.integer)):
            fs.write(k, int(v))
        elif isinstance(v, (float, np.floating)):
            fs.write(k, float(v))
        elif isinstance(v, str):
            fs.write(k, v)
        elif isinstance(v, np.ndarray):
            a = np.asarray(v, dtype=np.float64)
            fs.write(k, a if a.ndim == 2 else a.reshape(-1, 1))
        elif isinstance(v, list) and all(isinstance(s, str) for s in v):
            fs.startWriteStruct(k, cv2.FileNode_SEQ)
            for s in v:
                fs.write("", s)
            fs.endWriteStruct()
        else:
            raise TypeError(f"cannot write {k!r} of type {type(v).__name__}")
    return fs.releaseAndGetString()


def _fmt_of(path: Path) -> str:
    s = path.suffix.lower()
    return "json" if s == ".json" else "xml" if s == ".xml" else "yaml"


def camera_items(name: str, cam, entry: dict[str, Any], *, suffix: str = "") -> list[tuple[str, Any]]:
    """FileStorage items for one camera (``suffix`` ``_1``/``_2`` inside a stereo file)."""
    items: list[tuple[str, Any]] = []
    if not suffix:
        items += [("camera_name", name), ("image_width", cam.width), ("image_height", cam.height),
                  ("lens_model", cam.lens_model), ("camera_matrix", cam.K),
                  ("distortion_coefficients", cam.dist_array.reshape(1, -1))]
    else:
        items += [(f"image_width{suffix}", cam.width), (f"image_height{suffix}", cam.height),
                  (f"lens_model{suffix}", cam.lens_model)]
    if entry.get("rms_px") is not None:
        items.append((f"rms{suffix}", float(entry["rms_px"])))
        if not suffix:
            items.append(("avg_reprojection_error", float(entry["rms_px"])))
    if entry.get("mean_px") is not None:
        items.append((f"mean_error_px{suffix}", float(entry["mean_px"])))
    std = entry.get("std")
    if std and all(k in std for k in ("fx", "fy", "cx", "cy")):
        s = [std["fx"], std["fy"], std["cx"], std["cy"]] + list(std.get("dist", []))
        items.append((f"std_intrinsics{suffix}", np.asarray(s, float).reshape(1, -1)))
    pv = entry.get("per_view")
    if pv and not suffix:
        items.append(("per_view_names", [str(r.get("view", i)) for i, r in enumerate(pv)]))
        items.append(("per_view_reprojection_errors",
                      np.asarray([r.get("rms_px", np.nan) for r in pv], float).reshape(-1, 1)))
        if all("mean_px" in r for r in pv):
            items.append(("per_view_mean_errors", np.asarray([r["mean_px"] for r in pv], float).reshape(-1, 1)))
    return items


def stereo_rectify(cam1, cam2, R_2_1: np.ndarray, t_2_1: np.ndarray, *, source: str = "results"
                   ) -> dict[str, np.ndarray]:
    """cv2.stereoRectify of camera 1 (ToF) and 2 (RGB): R1 R2 (3, 3), P1 P2 (3, 4), Q (4, 4).

    Zero disparity at infinity (CALIB_ZERO_DISPARITY), alpha 0 (only valid pixels).  Both
    cameras must have the same image size: a rectified pair shares one pixel grid.
    """
    import cv2

    if "fisheye" in (cam1.lens_model, cam2.lens_model):
        raise InputError(f"{source}: stereo rectification of a fisheye camera is not supported "
                         "(cv2.stereoRectify models opencv5/8 lenses); export without --rectify")
    if cam1.image_size != cam2.image_size:
        raise InputError(f"{source}: stereo rectification needs equal image sizes (tof "
                         f"{cam1.width}x{cam1.height}, rgb {cam2.width}x{cam2.height}); "
                         "export without --rectify")
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        cam1.K, cam1.dist_array, cam2.K, cam2.dist_array, cam1.image_size,
        np.asarray(R_2_1, float), np.asarray(t_2_1, float).reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    return {"R1": R1, "R2": R2, "P1": P1, "P2": P2, "Q": Q}


def _skew(t: np.ndarray) -> np.ndarray:
    x, y, z = t
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]], float)


def pair_items(c1, c2, R_2_1: np.ndarray, t_2_1_mm: np.ndarray) -> list[tuple[str, Any]]:
    """K1 D1 K2 D2, R T (X2 = R X1 + T, mm), E = [T]x R and F = K2^-T E K1^-1 (F[2][2] = 1)."""
    R, t = np.asarray(R_2_1, float), np.asarray(t_2_1_mm, float)
    items: list[tuple[str, Any]] = [("K1", c1.K), ("D1", c1.dist_array.reshape(1, -1)),
                                    ("K2", c2.K), ("D2", c2.dist_array.reshape(1, -1)),
                                    ("R", R), ("T", t.reshape(3, 1)), ("translation_unit", "mm")]
    E = _skew(t) @ R
    F = np.linalg.inv(c2.K).T @ E @ np.linalg.inv(c1.K)
    return items + [("E", E), ("F", F / F[2, 2] if abs(F[2, 2]) > 1e-300 else F)]


def export_opencv(results: dict[str, Any], out_path: str | os.PathLike, *, camera: str = "both",
                  rectify: bool = False, force: bool = False) -> list[Path]:
    """Write FileStorage files: per camera, plus the stereo pair file at ``out_path``.

    With one camera selected (or only one in the results) ``out_path`` is that camera's file.
    With both: ``out_path`` holds the pair (K1 D1 K2 D2 R T, camera 1 = ToF), and
    ``<stem>_tof`` / ``<stem>_rgb`` the cameras.  Format from the suffix (.json, .xml, else YAML).
    """
    from .. import __version__
    from .results import write_text_atomic

    out_path = Path(out_path)
    fmt = _fmt_of(out_path)
    from .results import is_rig

    if is_rig(results):
        return _export_rig(results, out_path, fmt, camera=camera, rectify=rectify, force=force)
    cams = select_cameras(results, camera)
    pair = stereo_pair(results) if camera == "both" else None
    if rectify and (pair is None or not {"tof", "rgb"} <= set(cams)):
        raise InputError("--rectify needs a stereo calibration and both cameras (--camera both)")
    files: dict[Path, list[tuple[str, Any]]] = {}
    head = [("calibration_tool", f"tofcal {__version__}")]
    if len(cams) == 1:
        (n, cam), = cams.items()
        files[out_path] = head + camera_items(n, cam, results["cameras"][n])
    else:
        for n, cam in cams.items():
            files[sibling(out_path, n)] = head + camera_items(n, cam, results["cameras"][n])
        if pair is not None and {"tof", "rgb"} <= set(cams):
            R, t = pair
            c1, c2 = cams["tof"], cams["rgb"]
            items = head + [("camera_1_name", "tof"), ("camera_2_name", "rgb")]
            items += pair_items(c1, c2, R, t)
            st = results.get("stereo") or {}
            if st.get("rms_px") is not None:
                items.append(("rms", float(st["rms_px"])))
            if st.get("mean_px") is not None:
                items.append(("mean_error_px", float(st["mean_px"])))
            ext_std = results["extrinsics"]["tof_to_rgb"].get("std") or {}
            if "rvec" in ext_std and "t_mm" in ext_std:
                items += [("std_rvec", np.asarray(ext_std["rvec"], float).reshape(1, 3)),
                          ("std_T", np.asarray(ext_std["t_mm"], float).reshape(3, 1))]
            items += camera_items("tof", c1, results["cameras"]["tof"], suffix="_1")
            items += camera_items("rgb", c2, results["cameras"]["rgb"], suffix="_2")
            if rectify:
                items += list(stereo_rectify(c1, c2, R, t).items())
            files[out_path] = items
    check_writable(list(files), force=force)
    return [write_text_atomic(p, filestorage_text(items, fmt=fmt), force=True) for p, items in files.items()]


def _export_rig(results: dict[str, Any], out_path: Path, fmt: str, *, camera: str, rectify: bool,
                force: bool) -> list[Path]:
    """A rig: ``<stem>_<name>`` per camera and ``<stem>_<reference>_<name>`` per pair (the
    reference as camera 1); ``out_path`` itself when one camera is selected."""
    from .. import __version__
    from .results import write_text_atomic

    if rectify:
        raise InputError("--rectify needs a stereo calibration (kind stereo); a rig's pairs are not "
                         "rectified by the opencv export")
    ref, cams, blocks = rig_cameras(results, camera)
    head = [("calibration_tool", f"tofcal {__version__}")]

    def one(n: str) -> list[tuple[str, Any]]:
        items = camera_items(n, cams[n], results["cameras"][n])
        return head + items[:1] + [("camera_kind", blocks[n]["kind"])] + items[1:]

    if len(cams) == 1:
        files = {out_path: one(next(iter(cams)))}
    else:
        pairs = pair_names(ref, list(cams))
        paths = sibling_files(out_path, list(cams) + [f"{a}_{b}" for a, b in pairs])
        files = {paths[n]: one(n) for n in cams}
        for a, b in pairs:
            R, t = relative_pose(blocks, b, a)  # X_b = R X_a + t: camera 1 = the reference
            items = head + [("camera_1_name", a), ("camera_2_name", b), ("camera_1_kind", blocks[a]["kind"]),
                            ("camera_2_kind", blocks[b]["kind"])]
            items += pair_items(cams[a], cams[b], R, t)
            items += camera_items(a, cams[a], results["cameras"][a], suffix="_1")
            items += camera_items(b, cams[b], results["cameras"][b], suffix="_2")
            files[paths[f"{a}_{b}"]] = items
    check_writable(list(files), force=force)
    return [write_text_atomic(p, filestorage_text(items, fmt=fmt), force=True) for p, items in files.items()]
