"""Prior intrinsics: the one loader of tofcal (calibrate single / stereo / rig, capture-check).

A prior is a camera's starting (or, held, fixed) intrinsics, from a calibration file of any
format tofcal reads (tofcal.formats.load_any: a results JSON, OpenCV / ROS / Kalibr YAML, a
mrcal .cameramodel, MATLAB ...) or from rig.toml ``[priors.<camera>]`` (``file = ...``
relative to the capture set, or inline ``K`` / ``dist`` / ``image_size``). Precedence: a
``--prior`` option over rig.toml.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

from .camera import CameraModel
from .errors import InputError, UsageError

#: other names a camera's entry may have in a file (a ToF camera's IR images are "ir")
ALIASES = {"tof": ("ir",)}


def camera_in(d: Any, camera: str, source: str) -> CameraModel:
    """The prior of ``camera`` in a parsed calibration (a results-like dict with
    ``cameras``, or one camera's K / dist / image_size): the camera of that name (or an
    alias), else the file's only camera; InputError naming ``source`` otherwise."""
    if not isinstance(d, dict):
        raise InputError(f"{source}: no intrinsics (expected a tofcal results file or K/dist/image_size)")
    try:
        if "cameras" in d:
            cams = d["cameras"]
            for n in (camera, *ALIASES.get(camera, ())):
                if n in cams:
                    return CameraModel.from_dict(cams[n], name=camera)
            if len(cams) == 1:
                return CameraModel.from_dict(next(iter(cams.values())), name=camera)
            raise InputError(f"{source}: no camera {camera!r} in the file (has {', '.join(cams)})")
        if "K" in d:
            if "image_size" not in d:
                raise InputError(f"{source}: missing field 'image_size'")
            return CameraModel.from_dict(d, name=camera)
    except InputError as e:
        msg = str(e)
        raise (e if msg.startswith(source) else InputError(f"{source}: {msg}")) from None
    raise InputError(f"{source}: no intrinsics (expected a tofcal results file or K/dist/image_size)")


def prior_camera(spec: str | os.PathLike | dict[str, Any], *, camera: str, root: Path | None = None) -> CameraModel:
    """``camera``'s prior from a file (any format tofcal reads) or a rig.toml
    ``[priors.<camera>]`` table (``file`` relative to ``root``, or inline K / dist / image_size)."""
    if isinstance(spec, dict):
        if "file" in spec:
            p = Path(spec["file"])
            return prior_camera(p if p.is_absolute() or root is None else root / p, camera=camera)
        return camera_in(spec, camera, f"rig.toml [priors.{camera}]")
    path = Path(spec)
    if not path.is_file():
        raise InputError(f"{path}: no such prior file")
    if path.suffix.lower() == ".json":
        from .formats.results import read_json, validate

        d = read_json(path)
        if isinstance(d, dict) and "schema" in d:
            # names a missing or malformed camera field; only the cameras of a prior are used
            validate({**d, "kind": "single"} if d.get("kind") == "stereo" else d, str(path))
        return camera_in(d, camera, str(path))
    from .formats import load_any

    return camera_in(load_any(path, camera=camera), camera, str(path))


def load_priors(values: Sequence[str], config: Any, root: Path, cameras: Sequence[str]) -> dict[str, CameraModel]:
    """{camera: CameraModel} from ``--prior`` values ([CAM=]FILE, repeatable) over rig.toml
    ``[priors.<camera>]`` (``config``: the set's RigConfig); ``cameras``: the set's camera
    names. One camera given by two options, or ``CAM=`` naming no camera of the set, is a
    UsageError; a FILE without ``CAM=`` gives every camera of the set it holds."""
    out: dict[str, CameraModel] = {}
    for name, entry in (getattr(config, "priors", None) or {}).items():
        if name in cameras and isinstance(entry, dict) and entry:
            out[name] = prior_camera(entry, camera=name, root=root)
    given: dict[str, Path] = {}
    for text in values or []:
        text = str(text)
        cam, sep, rest = text.partition("=")
        if sep and cam in cameras:
            path = Path(rest)
            found = {cam: prior_camera(path, camera=cam)}
        elif sep and not Path(text).exists() and "/" not in cam:
            raise UsageError(f"--prior {text}: no camera {cam!r} in this set (cameras: {', '.join(cameras)})")
        else:
            from .formats import load_any

            path = Path(text)
            if not path.is_file():
                raise InputError(f"{path}: no such prior file")
            d = load_any(path)
            found = {k: CameraModel.from_dict(v, name=k) for k, v in d.get("cameras", {}).items() if k in cameras}
            if not found:
                raise InputError(f"{path}: no {' or '.join(repr(c) for c in cameras)} camera in this "
                                 f"calibration (name the camera: --prior {cameras[-1]}={path})")
        for k, m in found.items():
            if k in given:
                raise UsageError(f"--prior: camera {k!r} is in both {given[k]} and {path}; give it once "
                                 f"(--prior {k}=FILE picks one camera of a file)")
            given[k] = path
            out[k] = m
    return out
