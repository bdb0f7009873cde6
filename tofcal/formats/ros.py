"""ROS camera_info YAML (camera_calibration_parsers layout): read and write, one file per camera.

Fields: image_width, image_height, camera_name, camera_matrix (K), distortion_model
(``plumb_bob``: k1 k2 p1 p2 k3; ``rational_polynomial``: k1 k2 p1 p2 k3 k4 k5 k6;
``equidistant``: cv2.fisheye's k1 k2 k3 k4, a tofcal ``fisheye`` camera),
distortion_coefficients (D), rectification_matrix (R), projection_matrix (P, 3x4), each matrix
as {rows, cols, data} in row-major order.  Pixels: OpenCV convention (ROS uses OpenCV).

Without rectification R = I and P = [K | 0].  With ``rectify`` (a stereo pair of equal image
sizes), R and P come from cv2.stereoRectify with camera 1 = ToF as the ROS "left" camera
(P[0][3] = 0) and camera 2 = RGB as the "right" one, P[0][3] = -fx' * baseline with the
baseline in metres, as ROS expects (tofcal lengths are mm; divided by 1000 here).

A rig's cameras (kind ``rig``) are written one file each, with a first comment line
``# tofcal camera: NAME; kind: KIND; rig reference: REF`` that tofcal's reader uses to keep
the name and kind (ROS's YAML parser skips comments); camera_info holds no extrinsics.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import (camera_entry, camera_name, check_writable, make_results, rig_cameras, select_cameras, sibling,
               sibling_files, stereo_pair)

_MODELS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
_LENS = {"plumb_bob": "opencv5", "rational_polynomial": "opencv8", "equidistant": "fisheye"}
_HEADER = re.compile(r"^# tofcal camera: (\S+); kind: (\w+); rig reference: (\S+)$", re.M)


def _mat(d: dict[str, Any], key: str, shape: tuple[int, int] | None, path: Any) -> np.ndarray:
    from .opencv import as_matrix

    if key not in d or d[key] is None:
        raise InputError(f"{path}: missing field {key!r} of a ROS camera_info file")
    return as_matrix(d[key], shape, key, path)


def read_camera_info_dict(d: dict[str, Any], path: str | os.PathLike, *, camera: str | None = None,
                          text: str = "") -> dict[str, Any]:
    """Results (one camera) from a parsed ROS camera_info YAML mapping (``text``: the file,
    whose tofcal header line, when present, gives the camera's name and kind)."""
    K = _mat(d, "camera_matrix", (3, 3), path)
    model = str(d.get("distortion_model", "plumb_bob"))
    if model not in _MODELS:
        raise InputError(f"{path}: distortion_model {model!r} is not supported; known: "
                         f"{', '.join(_MODELS)}")
    D = np.ravel(_mat(d, "distortion_coefficients", None, path)) if "distortion_coefficients" in d \
        else np.zeros(_MODELS[model])
    if D.size > _MODELS[model]:
        raise InputError(f"{path}: {model} takes {_MODELS[model]} distortion coefficients, got {D.size}")
    for k in ("image_width", "image_height"):
        if k not in d:
            raise InputError(f"{path}: missing field {k!r} of a ROS camera_info file")
    e = camera_entry(K, D, (d["image_width"], d["image_height"]), source=str(path), lens_model=_LENS[model])
    notes = []
    header = _HEADER.search(text or "")
    if header:
        e["kind"] = header.group(2)
        return make_results({camera or header.group(1): e}, source_format="ros", source=path)
    if "rectification_matrix" in d:
        R = _mat(d, "rectification_matrix", (3, 3), path)
        if not np.allclose(R, np.eye(3)):
            notes.append("rectification_matrix is not identity (a rectified stereo camera)")
    name = camera or camera_name(d.get("camera_name"), notes)
    return make_results({name: e}, source_format="ros", source=path, notes=notes)


def _block(name: str, a: np.ndarray) -> list[str]:
    a = np.asarray(a, dtype=float)
    vals = ", ".join(repr(float(x)) for x in a.ravel())
    return [f"{name}:", f"  rows: {a.shape[0]}", f"  cols: {a.shape[1]}", f"  data: [{vals}]"]


def camera_info_text(name: str, cam, *, R: np.ndarray | None = None, P: np.ndarray | None = None) -> str:
    """A camera_info YAML document for one camera."""
    model = {v: k for k, v in _LENS.items()}.get(cam.lens_model, "plumb_bob")
    R = np.eye(3) if R is None else R
    P = np.hstack([cam.K, np.zeros((3, 1))]) if P is None else P
    lines = [f"image_width: {cam.width}", f"image_height: {cam.height}", f"camera_name: {name}"]
    lines += _block("camera_matrix", cam.K)
    lines += [f"distortion_model: {model}"]
    lines += _block("distortion_coefficients", cam.dist_array.reshape(1, -1))
    lines += _block("rectification_matrix", R)
    lines += _block("projection_matrix", P)
    return "\n".join(lines) + "\n"


def export_ros(results: dict[str, Any], out_path: str | os.PathLike, *, camera: str = "both",
               rectify: bool = False, force: bool = False) -> list[Path]:
    """Write camera_info YAML: ``out_path`` for one camera, ``<stem>_tof``/``<stem>_rgb`` for both."""
    from .results import is_rig, write_text_atomic

    out_path = Path(out_path)
    if is_rig(results):
        return _export_rig(results, out_path, camera=camera, rectify=rectify, force=force)
    cams = select_cameras(results, camera)
    rect: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if rectify:
        pair = stereo_pair(results)
        if pair is None or not {"tof", "rgb"} <= set(cams):
            raise InputError("--rectify needs a stereo calibration and both cameras (--camera both)")
        from .opencv import stereo_rectify

        r = stereo_rectify(cams["tof"], cams["rgb"], *pair)
        P1, P2 = r["P1"].copy(), r["P2"].copy()
        P1[:, 3] /= 1000.0  # mm -> m (zero for the left camera)
        P2[:, 3] /= 1000.0
        rect = {"tof": (r["R1"], P1), "rgb": (r["R2"], P2)}
    files = {}
    for n, cam in cams.items():
        p = out_path if len(cams) == 1 else sibling(out_path, n)
        R, P = rect.get(n, (None, None))
        files[p] = camera_info_text(n, cam, R=R, P=P)
    check_writable(list(files), force=force)
    return [write_text_atomic(p, text, force=True) for p, text in files.items()]


def _export_rig(results: dict[str, Any], out_path: Path, *, camera: str, rectify: bool, force: bool
                ) -> list[Path]:
    """camera_info per rig camera: ``out_path`` for one, ``<stem>_<name>`` each for all."""
    from .results import write_text_atomic

    if rectify:
        raise InputError("--rectify needs a stereo calibration (kind stereo); a rig's pairs are not "
                         "rectified by the ros export")
    ref, cams, blocks = rig_cameras(results, camera)
    paths = {next(iter(cams)): out_path} if len(cams) == 1 else sibling_files(out_path, list(cams))
    files = {paths[n]: f"# tofcal camera: {n}; kind: {blocks[n]['kind']}; rig reference: {ref}\n"
                       + camera_info_text(n, cam) for n, cam in cams.items()}
    check_writable(list(files), force=force)
    return [write_text_atomic(p, text, force=True) for p, text in files.items()]
