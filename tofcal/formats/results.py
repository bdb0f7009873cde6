"""The tofcal results file (docs/results-format.md): versioned JSON, written atomically.

The same schema holds a calibration (``kind`` single, stereo or rig) and a synthetic rig's
ground truth (``kind`` truth). New files are schema version 2; version 1 files stay
readable everywhere (:func:`rig_view` gives both the same N-camera shape).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

SCHEMA = "tofcal.results"
SCHEMA_VERSION = 2
READ_VERSIONS = (1, 2)
KINDS = ("single", "stereo", "truth", "rig")
CAMERA_KINDS = ("color", "tof")
#: the largest image side a results file may declare (px): larger is a corrupted number
MAX_IMAGE_SIDE_PX = 1_000_000


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, (set, tuple)):
        return list(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def strict_jsonable(o: Any) -> Any:
    """``o`` with numpy types, tuples and paths converted and NaN/inf floats as None, so
    ``json.dumps(..., allow_nan=False)`` writes strict JSON (summaries, check reports)."""
    import math

    if isinstance(o, dict):
        return {str(k): strict_jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple, set)):
        return [strict_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return strict_jsonable(o.tolist())
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, (np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return o


def dumps(obj: Any) -> str:
    return json.dumps(obj, indent=2, default=_jsonable, allow_nan=True) + "\n"


def _first_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists."""
    for a in (path, *path.parents):
        if a.exists():
            return a
    return path


def check_output_file(path: str | os.PathLike, *, force: bool = False) -> Path:
    """InputError (one line naming ``path``) unless ``path`` can be written as a file.

    Refuses a folder, an existing file without ``force``, and a path under a regular file
    or an unwritable folder. Meant to run before any expensive work.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; expected a file name")
    if not force and path.exists():
        raise InputError(f"{path}: already exists (use --force to replace it)")
    anc = _first_existing(path.parent)
    if anc.exists() and not anc.is_dir():
        raise InputError(f"{path}: cannot write: {anc} is a file, not a folder")
    if anc.is_dir() and not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"{path}: cannot write: folder {anc} is not writable")
    return path


def make_parent(path: str | os.PathLike) -> None:
    """Create ``path``'s folder (and parents); InputError naming ``path`` if it cannot be."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        anc = _first_existing(path.parent)
        raise InputError(f"{path}: cannot write: {anc} is a file, not a folder") from None
    except OSError as e:
        raise InputError(f"{path}: cannot create folder {path.parent} ({e.strerror or e})") from None


def remove_stale_temps(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary files that writes of ``path`` left behind when their process was
    killed (SIGKILL, power loss) between creating and renaming them: ``.<name>.<pid>.*.tmp``
    whose process no longer runs. Returns the files removed."""
    path = Path(path)
    gone = []
    try:
        candidates = list(path.parent.glob(f".{path.name}.*.tmp"))
    except OSError:
        return gone
    for t in candidates:
        pid = t.name[len(path.name) + 2:].split(".", 1)[0]
        if not pid.isdigit() or _process_alive(int(pid)):
            continue
        try:
            t.unlink()
            gone.append(t)
        except OSError:
            pass
    return gone


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process: leave its file alone
    return True


def write_bytes_atomic(path: str | os.PathLike, data: bytes, *, force: bool = True) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename.

    A reader never sees a half-written file and a failed write leaves nothing behind; the
    temporary file of a write whose process was killed is removed by the next write of
    ``path`` (:func:`remove_stale_temps`).
    With ``force=False`` an existing file is never replaced. Every failure (including an
    OSError: permission, not a folder, disk full) is an InputError naming ``path``.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; expected a file name")
    if not force and path.exists():
        raise InputError(f"{path}: already exists (use --force to replace it)")
    make_parent(path)
    remove_stale_temps(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except OSError as e:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise InputError(f"{path}: cannot write ({e.strerror or e})") from None
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | os.PathLike, text: str, *, force: bool = True) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file and a rename.

    A reader never sees a half-written file. With ``force=False`` an existing file is
    never replaced (InputError). See :func:`write_bytes_atomic`.
    """
    return write_bytes_atomic(path, text.encode("utf-8"), force=force)


def write_json_atomic(path: str | os.PathLike, obj: Any, *, force: bool = True) -> Path:
    return write_text_atomic(path, dumps(obj), force=force)


def read_json(path: str | os.PathLike) -> Any:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not a JSON text file (byte {e.start} is not UTF-8)") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON (truncated?) at line {e.lineno}: {e.msg}") from None


def provenance(*, inputs: list[str | os.PathLike] = (), board: Any = None,
               options: dict[str, Any] | None = None, argv: list[str] | None = None) -> dict[str, Any]:
    """What produced a file: tofcal version, command line, time, inputs with hashes, board, options."""
    from .. import __version__

    return {
        "tofcal_version": __version__,
        "command_line": list(sys.argv if argv is None else argv),
        "time_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "inputs": [{"path": str(p), "sha256": sha256_file(p)} for p in inputs],
        "board": board.spec if hasattr(board, "spec") else board,
        "options": options or {},
    }


_REQUIRED_CAMERA = ("image_size", "K", "dist")


def _check_numbers(value: Any, shape: tuple[int, ...] | None, what: str) -> None:
    """InputError ``what: ...`` unless ``value`` is an array of numbers of ``shape``
    (None: any 1-D length)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be numbers, got {str(value)[:60]}") from None
    if shape is None:
        if a.ndim != 1:
            raise InputError(f"{what} must be a list of numbers, got shape {a.shape}")
    elif a.shape != shape:
        want = "x".join(map(str, shape)) if len(shape) > 1 else f"{shape[0]} numbers"
        raise InputError(f"{what} must be {want}, got shape {a.shape}")


def _check_camera_values(cam: dict[str, Any], what: str) -> None:
    """InputError unless the numbers describe a camera: finite, fx, fy > 0, a positive image
    size, K's last row (0, 0, 1) and a lens model tofcal knows (``what`` ends in the quote of
    the field name, which this closes)."""
    from ..camera import LENS_MODELS

    size, K, dist = (np.asarray(cam[k], float) for k in ("image_size", "K", "dist"))
    if (not np.all(np.isfinite(size)) or np.any(size < 1) or np.any(size != np.round(size))
            or np.any(size > MAX_IMAGE_SIDE_PX)):
        raise InputError(f"{what}.image_size' must be two positive whole numbers (at most "
                         f"{MAX_IMAGE_SIDE_PX}), got {cam['image_size']}")
    for k, a in (("K", K), ("dist", dist)):
        if not np.all(np.isfinite(a)):
            raise InputError(f"{what}.{k}' must be finite numbers (NaN or inf found)")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{what}.K': the focal lengths must be positive, got fx {K[0, 0]:g}, fy {K[1, 1]:g}")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise InputError(f"{what}.K' is not a camera matrix (rows [fx s cx], [0 fy cy], [0 0 1])")
    lm = cam.get("lens_model")
    if lm is not None and (not isinstance(lm, str) or lm not in LENS_MODELS):
        raise InputError(f"{what}.lens_model': unknown lens model {lm!r}; known: {', '.join(LENS_MODELS)}")


def _check_rotation(value: Any, what: str) -> None:
    """InputError ``what ...`` unless ``value`` is a 3x3 rotation matrix (to 1e-6)."""
    _check_numbers(value, (3, 3), what)
    R = np.asarray(value, float)
    if not np.all(np.isfinite(R)):
        raise InputError(f"{what} must be finite numbers (NaN or inf found)")
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise InputError(f"{what} is not a rotation matrix (R^T R != I or det(R) != 1)")


def _check_extrinsics(ext: Any, source: str, field: str, reference: str | None) -> None:
    """InputError unless ``ext`` (the value of ``field``) holds ``R`` (3x3 rotation) and
    ``t_mm`` (3,) and, when it names its frame (``to``), names ``reference``."""
    what = f"{source}: field '{field}"
    if not isinstance(ext, dict):
        raise InputError(f"{what}' must be an object")
    for k in ("R", "t_mm"):
        if k not in ext:
            raise InputError(f"{source}: missing field '{field}.{k}'")
    _check_rotation(ext["R"], f"{what}.R'")
    _check_numbers(ext["t_mm"], (3,), f"{what}.t_mm'")
    if not np.all(np.isfinite(np.asarray(ext["t_mm"], float))):
        raise InputError(f"{what}.t_mm' must be finite numbers (NaN or inf found)")
    to = ext.get("to")
    if reference is not None and to is not None and to != reference:
        raise InputError(f"{what}.to' must name the reference camera {reference!r}, got {to!r}")


def _check_rig(d: dict[str, Any], source: str) -> None:
    """The v2 N-camera fields: ``rig`` (reference, camera order) and per-camera ``kind`` and
    ``extrinsics`` (required for kind rig, checked when present otherwise)."""
    cams = d["cameras"]
    is_rig = d["kind"] == "rig"
    rig = d.get("rig")
    reference = None
    if rig is None and is_rig:
        raise InputError(f"{source}: missing field 'rig'")
    if rig is not None:
        if not isinstance(rig, dict):
            raise InputError(f"{source}: field 'rig' must be an object")
        if "reference" not in rig:
            raise InputError(f"{source}: missing field 'rig.reference'")
        reference = rig["reference"]
        if reference not in cams:
            raise InputError(f"{source}: field 'rig.reference' must name a camera "
                             f"({', '.join(cams)}), got {reference!r}")
        order = rig.get("cameras")
        if order is not None:
            if not isinstance(order, list) or sorted(map(str, order)) != sorted(cams) \
                    or len(set(order)) != len(order):
                raise InputError(f"{source}: field 'rig.cameras' must list each camera once "
                                 f"({', '.join(cams)}), got {order!r}")
    for name, cam in cams.items():
        what = f"{source}: field 'cameras.{name}"
        if "kind" not in cam and is_rig:
            raise InputError(f"{source}: missing field 'cameras.{name}.kind'")
        if "kind" in cam and cam["kind"] not in CAMERA_KINDS:
            raise InputError(f"{what}.kind' must be one of {', '.join(CAMERA_KINDS)}, got {cam['kind']!r}")
        if "extrinsics" in cam:
            _check_extrinsics(cam["extrinsics"], source, f"cameras.{name}.extrinsics", reference)
            ext = cam["extrinsics"]
            if name == reference and (np.abs(np.asarray(ext["R"], float) - np.eye(3)).max() > 1e-9
                                      or np.abs(np.asarray(ext["t_mm"], float)).max() > 1e-9):
                raise InputError(f"{what}.extrinsics' of the reference camera must be the identity "
                                 f"(R = I, t_mm = 0)")
        elif is_rig and name != reference:
            raise InputError(f"{source}: missing field 'cameras.{name}.extrinsics'")


# --- the optional fields (docs/results-format.md): checked when present, so that every
# consumer (report, export, gates, priors) may trust their types and shapes

def _is_number(x: Any) -> bool:
    """A JSON number, or a numpy one (a results dict in memory, before it is written)."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _number_or_null(value: Any, what: str) -> None:
    """A statistic: a number (NaN allowed: 'not computed') or null."""
    if value is not None and not _is_number(value):
        raise InputError(f"{what} must be a number, got {str(value)[:60]}")


def _has_non_number(value: Any) -> bool:
    """A list (nested) holding anything but numbers: null, true, a string (np.asarray would
    turn null into NaN and "1.5" into 1.5)."""
    if isinstance(value, (list, tuple)):
        return any(_has_non_number(x) for x in value)
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "iuf":
            return False
        return value.dtype.kind != "O" or any(_has_non_number(x) for x in value.ravel().tolist())
    return not _is_number(value)


def _array(value: Any, shape: tuple[int | None, ...], what: str, *, finite: bool = False) -> np.ndarray:
    """``value`` as a float array of ``shape`` (None: any length in that axis); InputError
    ``what ...`` otherwise (and for NaN / inf when ``finite``)."""
    if isinstance(value, (str, bytes, dict, bool)) or value is None or _has_non_number(value):
        raise InputError(f"{what} must be numbers, got {str(value)[:60]}")
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{what} must be numbers, got {str(value)[:60]}") from None
    if a.size == 0 and len(shape) > 1 and shape[0] is None:
        a = a.reshape((0,) + tuple(n or 0 for n in shape[1:]))
    if a.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, a.shape)):
        want = "x".join("N" if n is None else str(n) for n in shape)
        raise InputError(f"{what} must be {want} numbers, got shape {a.shape}")
    if finite and not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be finite numbers (NaN or inf found)")
    return a


def _object(value: Any, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise InputError(f"{what} must be an object, got {str(value)[:60]}")
    return value


def _list(value: Any, what: str) -> list[Any]:
    if not isinstance(value, list):
        raise InputError(f"{what} must be a list, got {str(value)[:60]}")
    return value


def _check_std(std: Any, what: str) -> None:
    if std is None:
        return
    std = _object(std, what)
    for k in ("fx", "fy", "cx", "cy", "skew"):
        if k in std and not _is_number(std[k]):  # a standard error is absent, never null
            raise InputError(f"{what[:-1]}.{k}' must be a number, got {str(std[k])[:60]}")
    if "dist" in std:
        _array(std["dist"], (None,), f"{what[:-1]}.dist'")


def _check_per_view(pv: Any, what: str) -> None:
    for i, p in enumerate(_list(pv, what)):
        w = f"{what[:-1]}[{i}]"
        p = _object(p, w + "'")
        for k in ("rms_px", "mean_px"):
            _number_or_null(p.get(k), f"{w}.{k}'")
        for k in ("n_points", "n_rejected"):
            v = p.get(k)
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 0):
                raise InputError(f"{w}.{k}' must be a count (a whole number >= 0), got {str(v)[:60]}")
        if not isinstance(p.get("excluded", False), bool):
            raise InputError(f"{w}.excluded' must be true or false, got {str(p['excluded'])[:60]}")
        if "view" in p and not isinstance(p["view"], (str, int)):
            raise InputError(f"{w}.view' must be a view name, got {str(p['view'])[:60]}")


def _check_depth_model(dm: Any, what: str) -> None:
    from ..depth_model import REGISTRY

    dm = _object(dm, what)
    known = REGISTRY.get(dm.get("kind")) if isinstance(dm.get("kind"), str) else None
    for k in ("scale", "offset_mm", "period_mm", *(known.param_names if known else ())):
        _number_or_null(dm.get(k), f"{what[:-1]}.{k}'")
    if "kind" in dm and not isinstance(dm["kind"], str):
        raise InputError(f"{what[:-1]}.kind' must be a model name, got {str(dm['kind'])[:60]}")
    if dm.get("std") is not None:
        for k, v in _object(dm["std"], f"{what[:-1]}.std'").items():
            _number_or_null(v, f"{what[:-1]}.std.{k}'")
    if dm.get("valid_range_mm") is not None:
        _array(dm["valid_range_mm"], (2,), f"{what[:-1]}.valid_range_mm'")


def _check_depth_kind(kind: Any, what: str) -> None:
    if kind is not None and kind not in ("z", "radial"):
        raise InputError(f"{what} must be 'z' or 'radial', got {str(kind)[:60]}")


def _check_camera_optional(cam: dict[str, Any], what: str) -> None:
    """``what`` ends in the open quote of the camera's field name (``field 'cameras.rgb``)."""
    for k in ("rms_px", "mean_px", "sigma_px"):
        _number_or_null(cam.get(k), f"{what}.{k}'")
    _check_std(cam.get("std"), f"{what}.std'")
    if cam.get("per_view") is not None:
        _check_per_view(cam["per_view"], f"{what}.per_view'")
    if cam.get("depth_model") is not None:
        _check_depth_model(cam["depth_model"], f"{what}.depth_model'")
    _check_depth_kind(cam.get("depth_kind"), f"{what}.depth_kind'")
    ext = cam.get("extrinsics")
    if isinstance(ext, dict):
        _check_ext_optional(ext, f"{what}.extrinsics")


def _check_ext_optional(ext: dict[str, Any], what: str) -> None:
    """The std and rvec of an extrinsics block (``what`` without the closing quote)."""
    for k in ("rvec", "std_rvec_deg", "std_t_mm"):
        if ext.get(k) is not None:
            _array(ext[k], (3,), f"{what}.{k}'")
    _number_or_null(ext.get("std_rotation_deg"), f"{what}.std_rotation_deg'")
    if ext.get("std") is not None:
        std = _object(ext["std"], f"{what}.std'")
        for k in ("rvec", "t_mm"):
            if k in std:  # the exporters write them whenever the key is there
                _array(std[k], (3,), f"{what}.std.{k}'")


def _check_residual_entries(entries: Any, what: str, *, depth: bool = False) -> None:
    for i, e in enumerate(_list(entries, what)):
        w = f"{what[:-1]}[{i}]"
        e = _object(e, w + "'")
        if depth:
            n = [len(_array(e[k], (None,), f"{w}.{k}'")) for k in ("distance_mm", "residual_mm") if k in e]
        else:
            n = [len(_array(e[k], (None, 2), f"{w}.{k}'")) for k in ("points_px", "residuals_px") if k in e]
            if e.get("inlier") is not None:
                inl = _list(e["inlier"], f"{w}.inlier'")
                if not all(isinstance(x, bool) for x in inl):
                    raise InputError(f"{w}.inlier' must be a list of true / false")
                n.append(len(inl))
            if e.get("ids") is not None:
                ids = _array(e["ids"], (None,), f"{w}.ids'", finite=True)
                if np.any(ids < 0) or np.any(ids != np.round(ids)) or np.any(ids > 1e9):
                    raise InputError(f"{w}.ids' must be board point indices (whole numbers >= 0)")
                n.append(len(ids))
        if len(set(n)) > 1:
            raise InputError(f"{w}': its arrays differ in length ({', '.join(map(str, n))})")


def _check_views(views: Any, source: str) -> None:
    for i, v in enumerate(_list(views, f"{source}: field 'views'")):
        w = f"{source}: field 'views[{i}]"
        v = _object(v, w + "'")
        for k, val in v.items():
            if k.startswith("R_") and k.endswith("_board"):
                _array(val, (3, 3), f"{w}.{k}'")
            elif k.startswith("t_") and k.endswith("_board_mm"):
                _array(val, (3,), f"{w}.{k}'")
        if v.get("cameras") is not None and not (isinstance(v["cameras"], list)
                                                and all(isinstance(c, str) for c in v["cameras"])):
            raise InputError(f"{w}.cameras' must be a list of camera names")
        if v.get("sigma") is not None:
            for k, val in _object(v["sigma"], f"{w}.sigma'").items():
                _number_or_null(val, f"{w}.sigma.{k}'")


def _check_optional(d: dict[str, Any], source: str) -> None:
    """Types and shapes of the optional fields that the report and the exporters read."""
    f = f"{source}: field '"
    for name, cam in d["cameras"].items():
        _check_camera_optional(cam, f"{f}cameras.{name}")
    if d.get("depth_model") is not None:
        _check_depth_model(d["depth_model"], f"{f}depth_model'")
    _check_depth_kind(d.get("depth_kind"), f"{f}depth_kind'")
    ext = d.get("extrinsics")
    if ext is not None:
        ext = _object(ext, f"{f}extrinsics'")
        if ext.get("tof_to_rgb") is not None:
            pair = _object(ext["tof_to_rgb"], f"{f}extrinsics.tof_to_rgb'")
            if "R" in pair:
                _check_rotation(pair["R"], f"{f}extrinsics.tof_to_rgb.R'")
            if "t_mm" in pair:
                _array(pair["t_mm"], (3,), f"{f}extrinsics.tof_to_rgb.t_mm'", finite=True)
            _check_ext_optional(pair, f"{f}extrinsics.tof_to_rgb")
    for block in ("stereo", "rig_stats"):
        if d.get(block) is not None:
            b = _object(d[block], f"{f}{block}'")
            for k in ("rms_px", "mean_px"):
                _number_or_null(b.get(k), f"{f}{block}.{k}'")
            dr = b.get("depth_residual_mm")
            if isinstance(dr, dict):
                for k, v in dr.items():
                    _number_or_null(v, f"{f}{block}.depth_residual_mm.{k}'")
            else:
                _number_or_null(dr, f"{f}{block}.depth_residual_mm'")
    if d.get("views") is not None:
        _check_views(d["views"], source)
    if d.get("residuals") is not None:
        for cam, entries in _object(d["residuals"], f"{f}residuals'").items():
            if entries is not None:
                _check_residual_entries(entries, f"{f}residuals.{cam}'")
    dr = d.get("depth_residuals")
    if isinstance(dr, dict):
        for cam, entries in dr.items():
            if entries is not None:
                _check_residual_entries(entries, f"{f}depth_residuals.{cam}'", depth=True)
    elif dr is not None:
        _check_residual_entries(dr, f"{f}depth_residuals'", depth=True)
    if d.get("board") is not None:
        b = _object(d["board"], f"{f}board'")
        if b.get("spec") is not None and not isinstance(b["spec"], str):
            raise InputError(f"{f}board.spec' must be a board spec string, got {str(b['spec'])[:60]}")
    for block in ("solve", "provenance", "source"):
        if d.get(block) is not None:
            _object(d[block], f"{f}{block}'")
    warns = (d.get("solve") or {}).get("warnings")
    if warns is not None:
        _list(warns, f"{f}solve.warnings'")


def validate(d: Any, source: str = "results") -> dict[str, Any]:
    """Check a results dict against schema version 1 or 2; InputError names what is wrong.

    Kind ``rig`` (version 2 only) needs ``rig.reference`` naming a camera, a ``kind``
    (color | tof) on every camera and ``extrinsics`` (R 3x3, t_mm (3,)) on every camera but
    the reference. Kind ``stereo`` keeps the version 1 checks in both versions; the v2
    fields are checked wherever they are present.
    """
    if not isinstance(d, dict):
        raise InputError(f"{source}: not a tofcal results file (top level is not an object)")
    if d.get("schema") != SCHEMA:
        raise InputError(f"{source}: not a tofcal results file (schema is {d.get('schema')!r}, "
                         f"expected {SCHEMA!r})")
    v = d.get("schema_version")
    if type(v) is not int or v not in READ_VERSIONS:
        raise InputError(f"{source}: results schema version {v!r}; this tofcal reads versions "
                         f"{' and '.join(map(str, READ_VERSIONS))}")
    if d.get("kind") not in KINDS:
        raise InputError(f"{source}: field 'kind' must be one of {', '.join(KINDS)}, got {d.get('kind')!r}")
    if d["kind"] == "rig" and v < 2:
        raise InputError(f"{source}: field 'kind' is 'rig', which needs schema_version 2, got {v}")
    cams = d.get("cameras")
    if not isinstance(cams, dict) or not cams:
        raise InputError(f"{source}: missing field 'cameras'")
    for name, cam in cams.items():
        if not isinstance(cam, dict):
            raise InputError(f"{source}: field 'cameras.{name}' must be an object")
        for k in _REQUIRED_CAMERA:
            if k not in cam:
                raise InputError(f"{source}: missing field 'cameras.{name}.{k}'")
        _check_numbers(cam["image_size"], (2,), f"{source}: field 'cameras.{name}.image_size'")
        _check_numbers(cam["K"], (3, 3), f"{source}: field 'cameras.{name}.K'")
        _check_numbers(cam["dist"], None, f"{source}: field 'cameras.{name}.dist'")
        _check_camera_values(cam, f"{source}: field 'cameras.{name}")
    if d["kind"] == "stereo":
        for k in ("extrinsics", "stereo"):
            if k not in d:
                raise InputError(f"{source}: missing field {k!r}")
        ext = d["extrinsics"].get("tof_to_rgb") if isinstance(d["extrinsics"], dict) else None
        if not isinstance(ext, dict):
            raise InputError(f"{source}: missing field 'extrinsics.tof_to_rgb'")
        for k, shape in (("R", (3, 3)), ("t_mm", (3,))):
            if k not in ext:
                raise InputError(f"{source}: missing field 'extrinsics.tof_to_rgb.{k}'")
            _check_numbers(ext[k], shape, f"{source}: field 'extrinsics.tof_to_rgb.{k}'")
    if v >= 2:
        _check_rig(d, source)
    _check_optional(d, source)
    return d


def new_results(kind: str) -> dict[str, Any]:
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "kind": kind, "cameras": {}}


def read_results(path: str | os.PathLike) -> dict[str, Any]:
    return validate(read_json(path), str(path))


def write_results(path: str | os.PathLike, d: dict[str, Any], *, force: bool = True) -> Path:
    validate(d, str(path))
    return write_json_atomic(path, d, force=force)


# --------------------------------------------------------------------------------------
# One N-camera view of every layout (v1 single / stereo / truth, v2 stereo / rig / truth)

def is_rig(d: dict[str, Any]) -> bool:
    """True for an N-camera file read through :func:`rig_view` only: kind ``rig``, or a v2
    ``truth`` of an N-camera synthetic rig (a ``rig`` block and no v1 ``extrinsics.tof_to_rgb``).
    Single and stereo files (v1 or v2) keep their v1 layout and are False."""
    if d.get("kind") == "rig":
        return True
    return (d.get("kind") == "truth" and isinstance(d.get("rig"), dict)
            and not (d.get("extrinsics") or {}).get("tof_to_rgb"))


def _camera_kind(name: str) -> str:
    """The kind of a v1 camera, which the v1 layout gives by name only: ``tof`` or ``rgb``."""
    return "tof" if name == "tof" else "color"


def _identity_extrinsics(reference: str) -> dict[str, Any]:
    return {"to": reference, "R": np.eye(3).tolist(), "t_mm": [0.0, 0.0, 0.0], "rvec": [0.0, 0.0, 0.0]}


def _v2_extrinsics(ext: dict[str, Any], reference: str) -> dict[str, Any]:
    """``ext`` (v2 per-camera extrinsics or the v1 ``extrinsics.tof_to_rgb``) in the v2 form:
    to, R, t_mm, rvec and, when known, std_rvec_deg, std_t_mm, std_rotation_deg."""
    from ..geometry import R_from_rvec, rvec_from_R

    out = {k: v for k, v in ext.items() if k != "std"}
    out.setdefault("to", reference)
    if "R" not in out:
        out["R"] = R_from_rvec(out["rvec"]).tolist()
    if "rvec" not in out:
        out["rvec"] = rvec_from_R(np.asarray(out["R"], float)).tolist()
    std = ext.get("std") or {}  # v1: {"rvec": rad, "t_mm": mm}
    if "rvec" in std and "std_rvec_deg" not in out:
        out["std_rvec_deg"] = np.degrees(np.asarray(std["rvec"], float)).tolist()
    if "t_mm" in std and "std_t_mm" not in out:
        out["std_t_mm"] = list(std["t_mm"])
    return out


def rig_view(d: dict[str, Any]) -> dict[str, Any]:
    """A results dict of any version and kind as N named cameras (docs/results-format.md).

    Returns ``{"reference": name, "cameras": {name: block}}`` in the file's camera order
    (``rig.cameras``, else the order of ``cameras``). Each block is the file's camera block
    with ``kind`` (color | tof) and ``extrinsics`` {to, R, t_mm, rvec, [std_rvec_deg,
    std_t_mm, std_rotation_deg]} (X_reference = R X_camera + t, mm) filled in, and for a
    ToF camera ``depth_model`` and ``depth_kind`` when the file has them.

    v1 (and v2 stereo files without the v2 fields): the reference is ``rgb`` (else the only
    camera), the ``tof`` camera's extrinsics are ``extrinsics.tof_to_rgb`` (its std in
    radians becomes ``std_rvec_deg``) and its depth model the top-level ``depth_model`` /
    ``depth_kind``. A camera whose pose the file does not hold (two cameras without a pair)
    has no ``extrinsics``. The blocks are new dicts; the values inside are shared with ``d``.
    """
    cams = d.get("cameras") or {}
    rig = d.get("rig") if isinstance(d.get("rig"), dict) else {}
    listed = [n for n in (rig.get("cameras") or []) if n in cams]
    order = listed + [n for n in cams if n not in listed]
    reference = rig.get("reference")
    if reference not in cams:
        reference = "rgb" if "rgb" in cams else (order[0] if order else None)
    pair = (d.get("extrinsics") or {}).get("tof_to_rgb") if isinstance(d.get("extrinsics"), dict) else None
    out: dict[str, dict[str, Any]] = {}
    for name in order:
        cam = dict(cams[name])
        cam.setdefault("kind", _camera_kind(name))
        if isinstance(cam.get("extrinsics"), dict):
            cam["extrinsics"] = _v2_extrinsics(cam["extrinsics"], reference)
        elif name == reference:
            cam["extrinsics"] = _identity_extrinsics(reference)
        elif name == "tof" and reference == "rgb" and isinstance(pair, dict) and "R" in pair:
            cam["extrinsics"] = _v2_extrinsics(pair, "rgb")
        else:
            cam.pop("extrinsics", None)
        if cam["kind"] == "tof":
            if "depth_model" not in cam and isinstance(d.get("depth_model"), dict):
                cam["depth_model"] = d["depth_model"]
            if "depth_kind" not in cam and d.get("depth_kind") is not None:
                cam["depth_kind"] = d["depth_kind"]
        out[name] = cam
    return {"reference": reference, "cameras": out}


def tof_cameras(d: dict[str, Any]) -> list[str]:
    """Names of the ToF cameras of ``d`` (any layout), in camera order."""
    return [n for n, c in rig_view(d)["cameras"].items() if c["kind"] == "tof"]


def depth_residuals_by_camera(d: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The ``depth_residuals`` entries per ToF camera: {camera: [{"view", "distance_mm",
    "residual_mm"}, ...]}, from the v2 rig layout (a dict by camera) or the v1 layout (one
    list, the ToF camera's: ``tof``, else the file's only ToF camera). Absent: {}."""
    dr = d.get("depth_residuals")
    if isinstance(dr, dict):
        return {str(k): list(v or []) for k, v in dr.items()}
    if isinstance(dr, list) and dr:
        tofs = tof_cameras(d)
        return {"tof" if "tof" in tofs or not tofs else tofs[0]: list(dr)}
    return {}
