"""mrcal ``.cameramodel`` files, written and read with the mrcal library.

- lens model ``LENSMODEL_OPENCV5`` / ``LENSMODEL_OPENCV8``; intrinsics vector
  (fx, fy, cx, cy, then the distortion in OpenCV order k1 k2 p1 p2 k3 [k4 k5 k6]);
  pixels in the OpenCV convention (mrcal's too: (0, 0) is the centre of the top-left pixel).
- extrinsics ``rt_cam_ref`` (= mrcal's legacy ``extrinsics_rt_fromref``) map reference-frame
  points into the camera: X_cam = R(r) X_ref + t.  tofcal's reference frame is the RGB
  camera: the RGB model has rt = 0, the ToF model rt_tof_rgb (the inverse of R_rgb_tof,
  t_rgb_tof).  Translations are in metres (mrcal is unit-agnostic; metres as in ROS and
  Kalibr); the file's first comment line says so and the reader honours it.
- a rig (kind ``rig``): one model per camera, the reference frame is the rig's reference
  camera (rt = 0), every other camera has rt_cam_ref = the inverse of its extrinsics
  (X_ref = R X_cam + t); the note names the camera, its kind and the reference.
  :func:`read_rig` reads such a set back into a kind ``rig`` dict.
- mrcal has no Kannala-Brandt model: a ``fisheye`` camera is refused with one line.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import (camera_entry, check_writable, make_results, pose_to_reference, rig_cameras, select_cameras, sibling,
               sibling_files, stereo_pair)

_LENS = {"opencv5": "LENSMODEL_OPENCV5", "opencv8": "LENSMODEL_OPENCV8"}
_NOTE = re.compile(r"tofcal camera: ([^;\s]+); (?:kind: (\w+); )?translation unit: (\w+)"
                   r"(?:; reference frame: ([^;\s]+) camera)?")


def _check_lens(name: str, cam) -> None:
    if cam.lens_model not in _LENS:
        raise InputError(f"camera {name!r}: lens model {cam.lens_model} has no mrcal equivalent (mrcal has no "
                         "Kannala-Brandt / OpenCV fisheye model); export it as kalibr, opencv or ros")


def model_for(cam, rt_cam_ref_mm: np.ndarray | None = None):
    """A mrcal.cameramodel of a CameraModel; ``rt_cam_ref_mm`` (6,) with translation in mm."""
    import mrcal

    _check_lens(cam.name, cam)
    intr = np.concatenate([[cam.fx, cam.fy, cam.cx, cam.cy], cam.dist_array])
    rt = np.zeros(6) if rt_cam_ref_mm is None else np.asarray(rt_cam_ref_mm, float).copy()
    rt[3:] /= 1000.0  # mm -> m
    return mrcal.cameramodel(intrinsics=(_LENS[cam.lens_model], intr), imagersize=cam.image_size,
                             extrinsics_rt_fromref=rt)


def _rt_tof_rgb_mm(results: dict[str, Any]) -> np.ndarray:
    from ..geometry import invert, rvec_from_R

    pair = stereo_pair(results)
    R_tof_rgb, t_tof_rgb = invert(*pair)
    return np.concatenate([rvec_from_R(R_tof_rgb), t_tof_rgb])


def export_mrcal(results: dict[str, Any], out_path: str | os.PathLike, *, camera: str = "both",
                 force: bool = False) -> list[Path]:
    """Write ``.cameramodel`` files: ``out_path`` for one camera, ``<stem>_<camera>`` for both."""
    from .. import __version__
    from .results import is_rig, write_text_atomic

    out_path = Path(out_path)
    if is_rig(results):
        return _export_rig(results, out_path, camera=camera, force=force)
    cams = select_cameras(results, camera)
    has_pair = stereo_pair(results) is not None
    if len(cams) == 2 and not has_pair:
        raise InputError("results hold two cameras without extrinsics; export one with --camera rgb|tof")
    files = {}
    for n, cam in cams.items():
        rt = _rt_tof_rgb_mm(results) if (n == "tof" and has_pair) else None
        m = model_for(cam, rt)
        buf = io.StringIO()
        m.write(buf, note=f"tofcal camera: {n}; translation unit: m; reference frame: rgb camera; "
                          f"written by tofcal {__version__}")
        p = out_path if len(cams) == 1 else sibling(out_path, n, out_path.suffix or ".cameramodel")
        files[p] = buf.getvalue()
    check_writable(list(files), force=force)
    return [write_text_atomic(p, text, force=True) for p, text in files.items()]


def read_model(path: str | os.PathLike):
    """(mrcal.cameramodel, camera name from tofcal's note or None, mm per file unit)."""
    import mrcal

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
        m = mrcal.cameramodel(str(path))
    except Exception as e:  # mrcal raises plain Exceptions for bad files
        raise InputError(f"{path}: not a readable mrcal .cameramodel ({str(e).splitlines()[0][:140]})") from None
    note = _NOTE.search(text)
    name = note.group(1) if note else None
    unit = note.group(3) if note else "m"
    from . import unit_scale_to_mm

    return m, name, unit_scale_to_mm(unit, str(path))


def _note(path: Path) -> re.Match | None:
    try:
        return _NOTE.search(path.read_text(encoding="utf-8", errors="replace"))
    except OSError:
        return None


def read_cameramodel(path: str | os.PathLike, *, camera: str | None = None) -> dict[str, Any]:
    """Results (one camera) from a ``.cameramodel``; its extrinsics go to ``source.rt_cam_ref_mm``."""
    path = Path(path)
    m, name, scale = read_model(path)
    lens, intr = m.intrinsics()
    inv = {v: k for k, v in _LENS.items()}
    if lens not in inv:
        raise InputError(f"{path}: lens model {lens} is not supported; known: {', '.join(_LENS.values())}")
    fx, fy, cx, cy = intr[:4]
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    e = camera_entry(K, intr[4:], tuple(int(x) for x in m.imagersize()), source=str(path),
                     lens_model=inv[lens])
    n = camera or name or ("tof" if re.search(r"(^|[_\-.])(tof|ir)$", path.stem) else "rgb")
    note = _note(path)
    if note and note.group(2):
        e["kind"] = note.group(2)
    d = make_results({n: e}, source_format="mrcal", source=path)
    rt = np.asarray(m.extrinsics_rt_fromref(), float).copy()
    rt[3:] *= scale
    d["source"]["rt_cam_ref_mm"] = rt.tolist()
    return d


def read_pair(tof_path: str | os.PathLike, rgb_path: str | os.PathLike) -> dict[str, Any]:
    """Stereo results from a ToF and an RGB ``.cameramodel`` sharing a reference frame."""
    from ..geometry import R_from_rvec, compose, invert
    from . import extrinsics_entry

    a, b = read_cameramodel(tof_path, camera="tof"), read_cameramodel(rgb_path, camera="rgb")
    rt_t, rt_r = np.asarray(a["source"]["rt_cam_ref_mm"]), np.asarray(b["source"]["rt_cam_ref_mm"])
    R_tof_ref, t_tof_ref = R_from_rvec(rt_t[:3]), rt_t[3:]
    R_rgb_ref, t_rgb_ref = R_from_rvec(rt_r[:3]), rt_r[3:]
    R_rgb_tof, t_rgb_tof = compose(R_rgb_ref, t_rgb_ref, *invert(R_tof_ref, t_tof_ref))
    return make_results({"tof": a["cameras"]["tof"], "rgb": b["cameras"]["rgb"]}, source_format="mrcal",
                        source=f"{tof_path} + {rgb_path}",
                        extrinsics=extrinsics_entry(R_rgb_tof, t_rgb_tof, source=str(tof_path)))


def _export_rig(results: dict[str, Any], out_path: Path, *, camera: str, force: bool) -> list[Path]:
    """One model per rig camera (``out_path`` for one, ``<stem>_<name>`` each for all); the
    reference frame is the rig's reference camera."""
    from .. import __version__
    from ..geometry import invert, rvec_from_R
    from .results import write_text_atomic

    ref, cams, blocks = rig_cameras(results, camera)
    for n, cam in cams.items():
        _check_lens(n, cam)
    suffix = out_path.suffix or ".cameramodel"
    paths = ({next(iter(cams)): out_path} if len(cams) == 1
             else sibling_files(out_path, list(cams), suffix))
    files = {}
    for n, cam in cams.items():
        R_cam_ref, t_cam_ref = invert(*pose_to_reference(blocks[n], n))
        m = model_for(cam, np.concatenate([rvec_from_R(R_cam_ref), t_cam_ref]))
        buf = io.StringIO()
        m.write(buf, note=f"tofcal camera: {n}; kind: {blocks[n]['kind']}; translation unit: m; "
                          f"reference frame: {ref} camera; written by tofcal {__version__}")
        files[paths[n]] = buf.getvalue()
    check_writable(list(files), force=force)
    return [write_text_atomic(p, text, force=True) for p, text in files.items()]


def read_rig(paths: list[str | os.PathLike], *, reference: str | None = None) -> dict[str, Any]:
    """A kind ``rig`` dict from ``.cameramodel`` files sharing one mrcal reference frame.

    The reference camera is ``reference``, else the one the notes name, else the first file;
    each other camera's extrinsics X_ref = R X_cam + t come from the two models' rt_cam_ref.
    Camera kinds come from the notes (``color`` when a model has none).
    """
    from ..geometry import R_from_rvec, compose, invert
    from . import make_rig_results, rig_extrinsics_entry

    cams: dict[str, dict[str, Any]] = {}
    poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # X_cam = R X_mref + t, mm
    named_ref = None
    for p in paths:
        d = read_cameramodel(p)
        (n, e), = d["cameras"].items()
        if n in cams:
            raise InputError(f"{p}: a second model of camera {n!r}")
        e.setdefault("kind", "color")
        rt = np.asarray(d["source"]["rt_cam_ref_mm"], float)
        poses[n] = (R_from_rvec(rt[:3]), rt[3:])
        cams[n] = e
        note = _note(Path(p))
        named_ref = named_ref or (note.group(4) if note else None)
    if not cams:
        raise InputError("read_rig: no .cameramodel files given")
    ref = reference or (named_ref if named_ref in cams else next(iter(cams)))
    if ref not in cams:
        raise InputError(f"read_rig: no model of the reference camera {ref!r} (models: {', '.join(cams)})")
    R_ref_m, t_ref_m = poses[ref]
    for n, e in cams.items():
        if n != ref:
            R, t = compose(R_ref_m, t_ref_m, *invert(*poses[n]))  # ref <- mref <- cam
            e["extrinsics"] = rig_extrinsics_entry(R, t, ref, source=str(paths[0]))
    order = [ref] + [n for n in cams if n != ref]
    return make_rig_results({n: cams[n] for n in order}, ref, source_format="mrcal",
                            source=" + ".join(map(str, paths)))
