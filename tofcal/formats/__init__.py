"""On-disk formats: tofcal's own results file and the formats other tools use.

- :func:`load_any` reads a calibration in any known format (tofcal JSON, OpenCV
  FileStorage YAML/JSON, ROS camera_info, mrcal ``.cameramodel``, MATLAB ``.mat``,
  Bouguet ``Calib_Results.m``/``.mat``, Kalibr camchain) into the results schema
  (:mod:`tofcal.formats.results`), with ``source_format`` naming what it was.
- :func:`load_camera` gives one camera of such a file as a :class:`tofcal.camera.CameraModel`.
- :func:`export` writes a results dict in one of :data:`FORMATS`.

Conventions of each format (pixel origin, transposes, transform directions, units) are in
docs/formats.md; tofcal's own conventions in docs/conventions.md.  In every stereo format
camera 1 (or ``cam0``) is the ToF camera and camera 2 (``cam1``) the RGB camera, so the
pair's (R, T) is tofcal's ``R_rgb_tof, t_rgb_tof_mm`` (X_rgb = R X_tof + T).

A rig of N named cameras (kind ``rig``, :func:`tofcal.formats.results.rig_view`) is written
per camera and per pair (the reference camera with each other camera, the reference as
camera 1) and, in Kalibr, as one camchain with the reference as ``cam0``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

#: Export format name -> one-line description.
FORMATS: dict[str, str] = {
    "json": "the tofcal results file itself (pretty JSON)",
    "opencv": "cv2.FileStorage YAML (or JSON with a .json name), per camera plus the stereo pair(s)",
    "ros": "ROS camera_info YAML per camera (plumb_bob / rational_polynomial / equidistant)",
    "mrcal": "mrcal .cameramodel per camera (LENSMODEL_OPENCV5/8), reference frame = RGB or the rig's reference",
    "matlab": "MATLAB .mat with cameraParameters / stereoParameters fields",
    "kalibr": "Kalibr camchain YAML (pinhole-radtan / pinhole-equidistant, T_cn_cnm1), every camera",
}

#: ``--camera`` values that select every camera of the file.
EVERY_CAMERA = ("both", "all")

#: Which camera is camera 1 and camera 2 in the stereo formats.
STEREO_ORDER = ("tof", "rgb")
CAMERA_NAMES = ("rgb", "tof")


# --------------------------------------------------------------------------------------
# helpers shared by the format modules (kept here so the modules do not import each other)

def camera_entry(K: Any, dist: Any, image_size: Any = None, *, source: str = "",
                 lens_model: str | None = None) -> dict[str, Any]:
    """A ``cameras.<name>`` entry of the results schema from K (3, 3) and OpenCV-ordered dist.

    ``dist`` of 4 or 5 values -> ``opencv5`` (padded with zeros), 8 -> ``opencv8``; OpenCV's
    12/14-coefficient forms are accepted only when the thin-prism / tilt terms are zero.
    ``lens_model="fisheye"`` (cv2.fisheye, Kannala-Brandt) takes exactly k1 k2 k3 k4.
    ``image_size`` is (width, height) px; left out of the entry when None.
    """
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise InputError(f"{source}: camera matrix must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{source}: camera matrix has non-finite or non-positive focal lengths")
    d = [float(x) for x in np.ravel(np.asarray(dist, dtype=float))]
    if len(d) in (12, 14):
        if any(d[8:]):
            raise InputError(f"{source}: thin-prism/tilted distortion terms (coefficients 9..{len(d)}) "
                             "are not supported; tofcal models k1 k2 p1 p2 k3 [k4 k5 k6]")
        d = d[:8]
    if lens_model is None:
        lens_model = "opencv8" if len(d) > 5 else "opencv5"
    if lens_model == "fisheye":
        if len(d) != 4:
            raise InputError(f"{source}: a fisheye (Kannala-Brandt) camera takes 4 distortion "
                             f"coefficients k1 k2 k3 k4, got {len(d)}")
    n = {"opencv8": 8, "fisheye": 4}.get(lens_model, 5)
    if len(d) > n or len(d) < 4 and len(d) != 0:
        raise InputError(f"{source}: expected 4, 5 or 8 distortion coefficients, got {len(d)}")
    d = d + [0.0] * (n - len(d))
    e: dict[str, Any] = {}
    if image_size is not None:
        w, h = (int(round(float(v))) for v in np.ravel(image_size)[:2])
        e["image_size"] = [w, h]
    e.update({"lens_model": lens_model, "K": K.tolist(), "dist": d})
    return e


def extrinsics_entry(R_rgb_tof: Any, t_rgb_tof_mm: Any, *, source: str = "") -> dict[str, Any]:
    """The ``extrinsics.tof_to_rgb`` entry (R (3, 3), t_mm (3,), rvec (3,))."""
    from ..geometry import rvec_from_R

    R = np.asarray(R_rgb_tof, dtype=float)
    t = np.asarray(t_rgb_tof_mm, dtype=float).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise InputError(f"{source}: stereo R must be 3x3 and T 3 values, got {R.shape} and {t.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InputError(f"{source}: stereo R is not a rotation matrix")
    return {"R": R.tolist(), "t_mm": t.tolist(), "rvec": rvec_from_R(R).tolist()}


def make_results(cameras: dict[str, dict[str, Any]], *, source_format: str, source: str | os.PathLike,
                 extrinsics: dict[str, Any] | None = None,
                 stereo: dict[str, Any] | None = None, notes: list[str] | None = None) -> dict[str, Any]:
    """A results dict (kind ``single`` or ``stereo``) for an imported calibration."""
    from .results import new_results

    d = new_results("stereo" if extrinsics is not None else "single")
    d["cameras"] = cameras
    if extrinsics is not None:
        d["extrinsics"] = {"tof_to_rgb": extrinsics}
        d["stereo"] = dict(stereo or {})
    d["source_format"] = source_format
    d["source"] = {"path": str(source), "format": source_format, "notes": list(notes or [])}
    return d


def camera_name(name: Any, notes: list[str] | None = None) -> str:
    """A file's camera name as tofcal's: ``rgb``/``tof`` kept, ``ir``/``depth`` -> ``tof``, else ``rgb``."""
    n = str(name or "rgb").strip()
    if n.lower() in ("rgb", "tof"):
        return n.lower()
    if n.lower() in ("ir", "depth", "amplitude"):
        return "tof"
    if notes is not None:
        notes.append(f"camera name {n!r} read as 'rgb'")
    return "rgb"


def unit_scale_to_mm(unit: str, source: str = "") -> float:
    """Factor turning a length in ``unit`` (m, cm, mm) into mm."""
    u = str(unit).strip().lower()
    table = {"mm": 1.0, "millimeters": 1.0, "millimeter": 1.0, "cm": 10.0, "centimeters": 10.0,
             "m": 1000.0, "meters": 1000.0, "metres": 1000.0, "meter": 1000.0}
    if u not in table:
        raise InputError(f"{source}: unknown length unit {unit!r}; known: mm, cm, m")
    return table[u]


def select_cameras(results: dict[str, Any], camera: str = "both", *, source: str = "results"
                   ) -> dict[str, Any]:
    """{name: CameraModel} of the cameras to export: one camera's name or ``both`` (all present)."""
    from ..camera import CameraModel

    cams = results.get("cameras") or {}
    if camera == "both":
        names = [n for n in ("tof", "rgb") if n in cams] + [n for n in cams if n not in ("tof", "rgb")]
    elif camera in cams:
        names = [camera]
    else:
        raise InputError(f"{source}: no camera {camera!r} (it has: {', '.join(cams) or 'none'})")
    out = {}
    for n in names:
        c = cams[n]
        if "image_size" not in c:
            raise InputError(f"{source}: camera {n!r} has no image_size; formats need it")
        K = np.asarray(c["K"], float)
        if abs(K[0, 1]) > 1e-12:
            raise InputError(f"{source}: camera {n!r} has skew (K[0][1] = {K[0, 1]}); "
                             "the export formats take zero skew")
        out[n] = CameraModel.from_dict(c, name=n)
    return out


def stereo_pair(results: dict[str, Any], *, source: str = "results"):
    """(R_rgb_tof (3, 3), t_rgb_tof_mm (3,)) of a stereo results dict, or None."""
    ext = (results.get("extrinsics") or {}).get("tof_to_rgb")
    if not ext:
        return None
    return np.asarray(ext["R"], float), np.asarray(ext["t_mm"], float)


def rig_cameras(results: dict[str, Any], camera: str = "both", *, source: str = "results"
                ) -> tuple[str, dict[str, Any], dict[str, dict[str, Any]]]:
    """The cameras of an N-camera file to export: (reference, {name: CameraModel}, {name:
    rig_view block}), the reference first, then the file's camera order.

    camera : one camera's name, or ``both`` / ``all`` for every camera.
    """
    from .results import rig_view

    view = rig_view(results)
    ref = view["reference"]
    names = [ref] + [n for n in view["cameras"] if n != ref]
    if camera not in EVERY_CAMERA:
        if camera not in view["cameras"]:
            raise InputError(f"{source}: no camera {camera!r} (it has: {', '.join(names) or 'none'})")
        names = [camera]
    models = {n: select_cameras(results, n, source=source)[n] for n in names}
    return ref, models, {n: view["cameras"][n] for n in names}


def pose_to_reference(block: dict[str, Any], name: str = "", *, source: str = "results"
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(R_ref_cam (3, 3), t_ref_cam_mm (3,)) of a rig_view camera block: X_ref = R X_cam + t."""
    ext = block.get("extrinsics")
    if not isinstance(ext, dict):
        raise InputError(f"{source}: camera {name!r} has no extrinsics to the reference camera")
    return np.asarray(ext["R"], float).reshape(3, 3), np.asarray(ext["t_mm"], float).reshape(3)


def relative_pose(blocks: dict[str, dict[str, Any]], a: str, b: str, *, source: str = "results"
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(R_a_b, t_a_b_mm): X_a = R_a_b X_b + t_a_b, from both cameras' poses to the reference."""
    from ..geometry import compose, invert

    R_ra, t_ra = pose_to_reference(blocks[a], a, source=source)
    R_rb, t_rb = pose_to_reference(blocks[b], b, source=source)
    return compose(*invert(R_ra, t_ra), R_rb, t_rb)


def rig_extrinsics_entry(R_ref_cam: Any, t_ref_cam_mm: Any, reference: str, *, source: str = ""
                         ) -> dict[str, Any]:
    """A v2 ``cameras.<name>.extrinsics`` entry {to, R, t_mm, rvec} (X_ref = R X_cam + t)."""
    return {"to": reference, **extrinsics_entry(R_ref_cam, t_ref_cam_mm, source=source)}


def make_rig_results(cameras: dict[str, dict[str, Any]], reference: str, *, source_format: str,
                     source: str | os.PathLike, notes: list[str] | None = None) -> dict[str, Any]:
    """A kind ``rig`` results dict for an imported N-camera calibration: ``cameras`` in camera
    order, each with ``kind`` and (but the reference) ``extrinsics`` to ``reference``."""
    from .results import new_results

    d = new_results("rig")
    d["rig"] = {"reference": reference, "cameras": list(cameras)}
    d["cameras"] = cameras
    d["source_format"] = source_format
    d["source"] = {"path": str(source), "format": source_format, "notes": list(notes or [])}
    return d


def rig_pair_results(names: tuple[str, str], entries: tuple[dict[str, Any], dict[str, Any]],
                     kinds: tuple[str, str], R_2_1: Any, t_2_1_mm: Any, *, source_format: str,
                     source: str | os.PathLike) -> dict[str, Any]:
    """A kind ``rig`` dict from one pair file of a rig export: camera 1 is the reference and
    (R_2_1, t_2_1) maps its points into camera 2 (X_2 = R X_1 + T, stereoCalibrate's way)."""
    from ..geometry import invert

    (n1, n2), (c1, c2) = names, entries
    c1 = {**c1, "kind": kinds[0]}
    c2 = {**c2, "kind": kinds[1],
          "extrinsics": rig_extrinsics_entry(*invert(np.asarray(R_2_1, float), np.asarray(t_2_1_mm, float)),
                                             n1, source=str(source))}
    return make_rig_results({n1: c1, n2: c2}, n1, source_format=source_format, source=source)


def pair_names(reference: str, names: list[str]) -> list[tuple[str, str]]:
    """The exported pairs of a rig: (reference, camera) for every other camera."""
    return [(reference, n) for n in names if n != reference]


def sibling_files(out_path: Path, names: list[str], suffix: str | None = None) -> dict[str, Path]:
    """{name: ``<stem>_<name><suffix>``}; InputError when two names give one file."""
    paths = {n: sibling(out_path, n, suffix) for n in names}
    seen: dict[Path, str] = {}
    for n, p in paths.items():
        if p in seen:
            raise InputError(f"{p}: two exported files would share this name ({seen[p]!r} and {n!r})")
        seen[p] = n
    return paths


def sibling(out_path: Path, name: str, suffix: str | None = None) -> Path:
    """``calib.yaml`` -> ``calib_<name>.yaml`` (same folder)."""
    out_path = Path(out_path)
    return out_path.with_name(f"{out_path.stem}_{name}{suffix or out_path.suffix}")


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write bytes through a temporary file and a rename (binary twin of write_text_atomic);
    an OSError becomes an InputError naming ``path``."""
    from .results import write_bytes_atomic as _write

    return _write(path, data, force=True)


def check_writable(paths: list[Path], *, force: bool) -> None:
    """InputError if any path exists and not ``force`` (checked before writing anything)."""
    if force:
        return
    for p in paths:
        if Path(p).exists():
            raise InputError(f"{p}: already exists (use --force to replace it)")


# --------------------------------------------------------------------------------------
# reading

_SNIFF_HINT = ("expected a tofcal results JSON, an OpenCV FileStorage YAML/JSON, a ROS camera_info "
               "or Kalibr camchain YAML, a mrcal .cameramodel, a MATLAB .mat or a Bouguet Calib_Results.m")


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None


def load_any(path: str | os.PathLike, *, camera: str | None = None,
             stereo_names: tuple[str, str] | None = None) -> dict[str, Any]:
    """Read a calibration in any known format into the tofcal results schema.

    The format is detected from the extension and the content.  The returned dict has
    ``kind`` ``single``, ``stereo`` or (a tofcal results file, a camchain of three cameras or
    more, a pair file of a tofcal rig export) ``rig``, ``cameras`` (``K`` in the OpenCV pixel-centre
    convention, ``dist`` in OpenCV order), for a pair ``extrinsics.tof_to_rgb`` and
    ``stereo``, whatever errors the source reports (``rms_px``, ``mean_px``, ``std_xy_px``,
    ``per_view``, ``std``), ``source_format`` (``tofcal``, ``opencv``, ``ros``, ``mrcal``,
    ``matlab``, ``bouguet``, ``kalibr``) and ``source`` {path, format, notes}.  Fields the
    source cannot know are absent.

    camera : name for the camera of a single-camera file that does not name it
        (default: the name in the file, else ``rgb``).
    stereo_names : (camera 1, camera 2) of a stereo file that does not name them
        (default ``("tof", "rgb")``).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a calibration file")
    try:
        d = _load_any(path, camera=camera, stereo_names=stereo_names)
    except InputError:
        raise
    except Exception as e:  # a value of the file the format reader did not expect (a word, NaN, a
        # wrong shape, an OpenCV assertion): still a property of the file, so one line naming it
        msg = " ".join(str(e).split())[:160]
        raise InputError(f"{path}: malformed calibration file ({type(e).__name__}: {msg})") from e
    if d.get("source_format") != "tofcal":
        _check_read_values(d, path)
    return d


def _check_read_values(d: dict[str, Any], path: Path) -> None:
    """InputError naming ``path`` unless the cameras a format reader produced hold finite
    numbers, a positive image size (when known) and a known lens model; validate() of the
    results schema does the same for a tofcal file."""
    from .results import MAX_IMAGE_SIDE_PX

    cams = d.get("cameras")
    if not isinstance(cams, dict) or not cams:
        raise InputError(f"{path}: no camera found; {_SNIFF_HINT}")
    for name, c in cams.items():
        for k in ("K", "dist"):
            if not np.all(np.isfinite(np.asarray(c.get(k, []), float))):
                raise InputError(f"{path}: camera {name!r}: {k} must be finite numbers (NaN or inf found)")
        size = c.get("image_size")
        if size is not None and (len(size) != 2 or min(size) < 1 or max(size) > MAX_IMAGE_SIDE_PX):
            raise InputError(f"{path}: camera {name!r}: image size {size} is not a positive width and height")
    ext = (d.get("extrinsics") or {}).get("tof_to_rgb")
    if ext is not None and not np.all(np.isfinite(np.asarray(ext.get("t_mm", []), float))):
        raise InputError(f"{path}: the stereo translation must be finite numbers (NaN or inf found)")
    for name, c in cams.items():
        e = c.get("extrinsics")
        if isinstance(e, dict) and not np.all(np.isfinite(np.asarray(e.get("t_mm", []), float))):
            raise InputError(f"{path}: camera {name!r}: the translation must be finite numbers (NaN or inf found)")


def _load_any(path: Path, *, camera: str | None, stereo_names: tuple[str, str] | None) -> dict[str, Any]:
    names = tuple(stereo_names) if stereo_names else STEREO_ORDER
    ext = path.suffix.lower()
    if ext == ".mat":
        from . import matlab

        return matlab.read_mat(path, camera=camera, stereo_names=names)
    if ext == ".m":
        from . import matlab

        return matlab.read_bouguet_m(path, camera=camera)
    if ext == ".cameramodel":
        from . import mrcal_io

        return mrcal_io.read_cameramodel(path, camera=camera)
    text = _read_text(path)
    stripped = text.lstrip()
    if not stripped:
        raise InputError(f"{path}: empty file; {_SNIFF_HINT}")
    if ext == ".json" or (stripped.startswith("{") and ext not in (".yaml", ".yml")):
        import json

        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"{path}: not valid JSON (truncated?) at line {e.lineno}: {e.msg}") from None
        if isinstance(d, dict) and "schema" in d:
            from .results import validate

            d = validate(d, str(path))
            d.setdefault("source_format", "tofcal")
            d.setdefault("source", {"path": str(path), "format": "tofcal", "notes": []})
            return d
        from . import opencv

        return opencv.read_opencv_dict(opencv.from_json_value(d, path), path, camera=camera, stereo_names=names)
    if stripped.startswith("%YAML") or stripped.startswith("<?xml") or ext == ".xml":
        from . import opencv

        return opencv.read_opencv_dict(opencv.filestorage_to_dict(text, path), path, camera=camera,
                                       stereo_names=names)
    # plain YAML (ROS camera_info, Kalibr camchain, hand-written OpenCV-like)
    import yaml

    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"{path}: not valid YAML{where}; {_SNIFF_HINT}") from None
    if not isinstance(d, dict):
        raise InputError(f"{path}: unknown layout (top level is not a mapping); {_SNIFF_HINT}")
    if "cam0" in d:
        from . import kalibr

        return kalibr.read_camchain_dict(d, path, text=text)
    if "distortion_model" in d or "projection_matrix" in d:
        from . import ros

        return ros.read_camera_info_dict(d, path, camera=camera, text=text)
    from . import opencv

    return opencv.read_opencv_dict(opencv.from_json_value(d, path), path, camera=camera, stereo_names=names)


def load_camera(path: str | os.PathLike, camera: str = "tof", *,
                image_size: tuple[int, int] | None = None):
    """One camera of a calibration file (any format :func:`load_any` reads) as a CameraModel.

    A file holding a single camera gives that camera whatever its name; a stereo file gives
    ``cameras.<camera>``.  ``image_size`` (w, h) is used only when the file has none.
    InputError when the camera is missing, has skew, or no image size is known.
    """
    from ..camera import CameraModel

    d = load_any(path, camera=camera)
    cams = d.get("cameras") or {}
    if camera in cams:
        c = cams[camera]
    elif len(cams) == 1:
        c = next(iter(cams.values()))
    else:
        raise InputError(f"{path}: no camera {camera!r} (it has: {', '.join(cams) or 'none'})")
    K = np.asarray(c["K"], float)
    if abs(K[0, 1]) > 1e-12:
        raise InputError(f"{path}: camera {camera!r} has skew {K[0, 1]:g}; tofcal's camera model has none")
    size = c.get("image_size") or image_size
    if size is None:
        raise InputError(f"{path}: camera {camera!r} has no image size (pass it explicitly)")
    return CameraModel.from_K(K, c["dist"], tuple(size), c.get("lens_model"), name=camera)


# --------------------------------------------------------------------------------------
# writing

def camera_choices(results: dict[str, Any]) -> list[str]:
    """What ``--camera`` takes for ``results``: its cameras, then ``both`` and ``all``."""
    return [*(results.get("cameras") or {}), *EVERY_CAMERA]


def check_camera_choice(results: dict[str, Any], camera: str) -> None:
    """InputError naming the choices unless ``camera`` is one of :func:`camera_choices`."""
    if camera not in camera_choices(results):
        raise InputError(f"unknown camera {camera!r}; known: {', '.join(camera_choices(results))}")


def export(results: dict[str, Any], fmt: str, out_path: str | os.PathLike, *, camera: str = "both",
           rectify: bool = False, force: bool = False) -> list[Path]:
    """Write ``results`` in format ``fmt`` (one of :data:`FORMATS`); returns the paths written.

    camera : a camera of the results (``rgb``, ``tof``, or a rig's camera name), or ``both`` /
        ``all`` (every camera in the results).
    rectify : for ``ros`` and ``opencv`` stereo exports, add cv2.stereoRectify's R/P (and Q).
    force : replace existing files (otherwise InputError before anything is written).

    File names: a single-file format writes ``out_path``; per-camera files are named
    ``<stem>_<camera><suffix>`` next to it (the OpenCV stereo pair file is ``out_path``; the
    pairs of a rig are ``<stem>_<reference>_<camera><suffix>``). Each file is written
    atomically; when one fails, the files this call created are removed.
    """
    from .results import validate

    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    validate(results, "results")
    check_camera_choice(results, camera)
    camera = "both" if camera in EVERY_CAMERA else camera
    out_path = Path(out_path)
    parent = out_path.parent if str(out_path.parent) else Path(".")
    before = set(parent.glob(out_path.stem + "*")) if parent.is_dir() else set()
    try:
        return _export(results, fmt, out_path, camera=camera, rectify=rectify, force=force)
    except BaseException:
        # a later file failed: remove the files this call created, so that no partial
        # export is left looking complete (replaced files, with --force, stay replaced)
        for p in set(parent.glob(out_path.stem + "*")) - before if parent.is_dir() else ():
            if p.is_file():
                p.unlink(missing_ok=True)
        raise


def _export(results: dict[str, Any], fmt: str, out_path: Path, *, camera: str, rectify: bool,
            force: bool) -> list[Path]:
    if fmt == "json":
        from .results import write_results

        check_writable([out_path], force=force)
        if camera not in EVERY_CAMERA:
            import copy

            sub = copy.deepcopy(results)
            cams = select_cameras(results, camera)
            sub["cameras"] = {n: sub["cameras"][n] for n in cams}
            sub["kind"] = "single"
            sub.pop("extrinsics", None)
            sub.pop("stereo", None)
            if "rig" in sub:  # a rig's camera alone: its own reference, its own sections
                for k in ("rig", "rig_stats"):
                    sub.pop(k, None)
                sub["cameras"][camera].pop("extrinsics", None)
                for k in ("residuals", "depth_residuals"):
                    if isinstance(sub.get(k), dict):
                        sub[k] = {n: v for n, v in sub[k].items() if n == camera}
            results = sub
        return [write_results(out_path, results, force=True)]
    if fmt == "opencv":
        from . import opencv

        return opencv.export_opencv(results, out_path, camera=camera, rectify=rectify, force=force)
    if fmt == "ros":
        from . import ros

        return ros.export_ros(results, out_path, camera=camera, rectify=rectify, force=force)
    if fmt == "mrcal":
        from . import mrcal_io

        return mrcal_io.export_mrcal(results, out_path, camera=camera, force=force)
    if fmt == "matlab":
        from . import matlab

        return matlab.export_matlab(results, out_path, camera=camera, force=force)
    from . import kalibr

    return kalibr.export_kalibr(results, out_path, camera=camera, force=force)


__all__ = ["FORMATS", "STEREO_ORDER", "export", "load_any", "load_camera"]
