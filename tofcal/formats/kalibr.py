"""Kalibr camchain YAML (pinhole camera model, radtan or equidistant distortion): read and write.

- stereo file: ``cam0`` is the ToF camera, ``cam1`` the RGB camera (``rostopic`` names them);
- rig file (N named cameras): ``cam0`` is the reference camera, then the others in the
  file's camera order, each ``rostopic: /<name>/image_raw``; a first comment line
  ``# tofcal rig camchain; reference: NAME; kinds: a=color, b=tof`` keeps the names and
  kinds for tofcal's reader (YAML readers, Kalibr's included, skip comments);
- ``intrinsics`` [fu, fv, pu, pv] px, OpenCV pixel convention;
- ``distortion_model: radtan``, ``distortion_coeffs`` [k1, k2, r1, r2] = OpenCV k1 k2 p1 p2.
  radtan has no k3: exporting a camera with k3 != 0 (or any k4..k6) is refused, since
  dropping it would move pixels;
- ``distortion_model: equidistant`` (a ``fisheye`` camera), ``distortion_coeffs``
  [k1, k2, k3, k4] = cv2.fisheye's (Kannala-Brandt) coefficients;
- ``resolution`` [width, height];
- ``camN.T_cn_cnm1``: 4x4 transform mapping cam(N-1) points into camN (X_camN = T X_camN-1),
  translation in metres (Kalibr's unit); in a stereo file [R_rgb_tof | t_rgb_tof].
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import (camera_entry, check_writable, extrinsics_entry, make_results, make_rig_results, relative_pose,
               rig_cameras, rig_extrinsics_entry, select_cameras, stereo_pair)

#: |k3| (and k4..k6) above this is refused by the radtan export.
K3_TOLERANCE = 0.0


def _cam_name(c: dict[str, Any], default: str) -> str:
    topic = str(c.get("rostopic", "")).lower()
    if "tof" in topic or "/ir" in topic or "depth" in topic:
        return "tof"
    if "rgb" in topic or "color" in topic:
        return "rgb"
    return default


def _camera(c: Any, key: str, path: Any) -> dict[str, Any]:
    if not isinstance(c, dict):
        raise InputError(f"{path}: field {key!r} is not a mapping")
    for f in ("intrinsics", "resolution"):
        if f not in c:
            raise InputError(f"{path}: missing field '{key}.{f}' of a Kalibr camchain")
    model = c.get("camera_model", "pinhole")
    if model != "pinhole":
        raise InputError(f"{path}: {key}.camera_model {model!r} is not supported (only pinhole)")
    dmodel = c.get("distortion_model", "radtan")
    if dmodel not in ("radtan", "none", "equidistant"):
        raise InputError(f"{path}: {key}.distortion_model {dmodel!r} is not supported "
                         "(radtan or equidistant)")
    intr = np.ravel(np.asarray(c["intrinsics"], float))
    if intr.size != 4:
        raise InputError(f"{path}: {key}.intrinsics must be [fu, fv, pu, pv], got {intr.size} values")
    dc = np.ravel(np.asarray(c.get("distortion_coeffs", [0, 0, 0, 0]), float))
    if dmodel == "radtan" and dc.size != 4:
        raise InputError(f"{path}: {key}.distortion_coeffs must be [k1, k2, r1, r2], got {dc.size} values")
    if dmodel == "equidistant" and dc.size != 4:
        raise InputError(f"{path}: {key}.distortion_coeffs must be [k1, k2, k3, k4], got {dc.size} values")
    K = np.array([[intr[0], 0.0, intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]])
    res = np.ravel(np.asarray(c["resolution"], float))
    if dmodel == "equidistant":
        return camera_entry(K, list(dc), res[:2], source=str(path), lens_model="fisheye")
    return camera_entry(K, list(dc) + [0.0], res[:2], source=str(path))


_RIG_HEADER = re.compile(r"^# tofcal rig camchain; reference: (\S+); kinds: (.*)$", re.M)


def _topic_name(c: dict[str, Any]) -> str | None:
    """NAME of a ``rostopic: /NAME/...`` entry, else None."""
    parts = [p for p in str(c.get("rostopic", "")).split("/") if p]
    return parts[0] if parts else None


def _cam_keys(d: dict[str, Any], path: Any) -> list[str]:
    keys = sorted((k for k in d if re.fullmatch(r"cam\d+", str(k))), key=lambda k: int(k[3:]))
    if keys != [f"cam{i}" for i in range(len(keys))]:
        raise InputError(f"{path}: camchain cameras must be cam0, cam1, ... without gaps, got {', '.join(keys)}")
    return keys


def _read_rig(d: dict[str, Any], path: Any, header: re.Match | None) -> dict[str, Any]:
    """A kind ``rig`` dict from a camchain of N cameras; cam0 is the reference."""
    from ..geometry import compose, invert

    keys = _cam_keys(d, path)
    kinds: dict[str, str] = {}
    notes: list[str] = []
    if header:
        for item in header.group(2).split(","):
            if "=" in item:
                n, k = (x.strip() for x in item.split("=", 1))
                kinds[n] = k
    names = [_topic_name(d[k]) if isinstance(d[k], dict) else None for k in keys]
    if None in names or len(set(names)) != len(names):
        names = keys
        notes.append("cameras named cam0, cam1, ... (the rostopics do not name them uniquely)")
    if not header:
        notes.append("camera kinds guessed from the names (tof / ir / depth: tof, else color)")
    cams: dict[str, dict[str, Any]] = {}
    R_i_0, t_i_0 = np.eye(3), np.zeros(3)  # cam_i <- cam0, mm
    for i, (k, n) in enumerate(zip(keys, names)):
        e = _camera(d[k], k, path)
        guess = "tof" if _cam_name(d[k], "rgb") == "tof" or n == "tof" else "color"
        e["kind"] = kinds.get(n, guess)
        if i > 0:
            if "T_cn_cnm1" not in d[k]:
                raise InputError(f"{path}: missing field '{k}.T_cn_cnm1' of a Kalibr camchain")
            T = np.asarray(d[k]["T_cn_cnm1"], float)
            if T.shape != (4, 4):
                raise InputError(f"{path}: {k}.T_cn_cnm1 must be 4x4, got shape {T.shape}")
            R_i_0, t_i_0 = compose(T[:3, :3], T[:3, 3] * 1000.0, R_i_0, t_i_0)  # m -> mm
            e["extrinsics"] = rig_extrinsics_entry(*invert(R_i_0, t_i_0), names[0], source=str(path))
        cams[n] = e
    return make_rig_results(cams, names[0], source_format="kalibr", source=path, notes=notes)


def read_camchain_dict(d: dict[str, Any], path: str | os.PathLike, *, text: str = "") -> dict[str, Any]:
    """Results from a parsed camchain mapping (``text``: the file, for tofcal's header line).

    cam0 alone: one camera. cam0 and cam1: the ToF/RGB stereo pair (as before v2), unless
    the file is a tofcal rig camchain. Three cameras or more, or a rig camchain: kind ``rig``
    with cam0 as the reference.
    """
    header = _RIG_HEADER.search(text or "")
    if header or "cam2" in d:
        return _read_rig(d, path, header)
    c0 = _camera(d["cam0"], "cam0", path)
    n0 = _cam_name(d["cam0"], "tof" if "cam1" in d else "rgb")
    if "cam1" not in d:
        return make_results({n0: c0}, source_format="kalibr", source=path)
    c1 = _camera(d["cam1"], "cam1", path)
    n1 = _cam_name(d["cam1"], "rgb" if n0 == "tof" else "tof")
    if {n0, n1} != {"tof", "rgb"}:
        raise InputError(f"{path}: cannot tell which of cam0/cam1 is the ToF camera (rostopic)")
    if "T_cn_cnm1" not in d["cam1"]:
        raise InputError(f"{path}: missing field 'cam1.T_cn_cnm1' of a Kalibr camchain")
    T = np.asarray(d["cam1"]["T_cn_cnm1"], float)
    if T.shape != (4, 4):
        raise InputError(f"{path}: cam1.T_cn_cnm1 must be 4x4, got shape {T.shape}")
    R_1_0, t_1_0 = T[:3, :3], T[:3, 3] * 1000.0  # m -> mm
    if n0 == "tof":
        R_rgb_tof, t_rgb_tof = R_1_0, t_1_0
    else:
        from ..geometry import invert

        R_rgb_tof, t_rgb_tof = invert(R_1_0, t_1_0)
    ext = extrinsics_entry(R_rgb_tof, t_rgb_tof, source=str(path))
    return make_results({n0: c0, n1: c1}, source_format="kalibr", source=path, extrinsics=ext)


def _check_radtan(name: str, cam) -> None:
    extra = cam.dist[4:]
    if any(abs(x) > K3_TOLERANCE for x in extra):
        raise InputError(f"camera {name!r}: Kalibr radtan has no k3..k6 but k3.. = "
                         f"{', '.join(f'{x:.3g}' for x in extra)}; calibrate with k3 fixed to 0 "
                         "or export another format")


def _row(vals) -> str:
    return "[" + ", ".join(repr(float(x)) for x in vals) + "]"


def _camchain(cams: dict[str, Any], transforms: list[np.ndarray | None], overlaps: list[list[int] | None],
              header: str = "") -> str:
    """camchain YAML text: ``cams`` in order (cam0 first), ``transforms[i]`` the 4x4
    T_cn_cnm1 (metres) of cam i or None, ``overlaps[i]`` its cam_overlaps or None."""
    lines: list[str] = [header] if header else []
    for i, (n, cam) in enumerate(cams.items()):
        fisheye = cam.lens_model == "fisheye"
        if not fisheye:
            _check_radtan(n, cam)
        lines.append(f"cam{i}:")
        if transforms[i] is not None:
            lines.append("  T_cn_cnm1:")
            lines += [f"  - {_row(r)}" for r in transforms[i]]
        if overlaps[i] is not None:
            lines.append(f"  cam_overlaps: [{', '.join(map(str, overlaps[i]))}]")
        lines += ["  camera_model: pinhole",
                  f"  distortion_coeffs: {_row(cam.dist[:4])}",
                  f"  distortion_model: {'equidistant' if fisheye else 'radtan'}",
                  f"  intrinsics: {_row([cam.fx, cam.fy, cam.cx, cam.cy])}",
                  f"  resolution: [{cam.width}, {cam.height}]",
                  f"  rostopic: /{n}/image_raw"]
    return "\n".join(lines) + "\n"


def camchain_text(cams: dict[str, Any], T_rgb_tof_m: np.ndarray | None) -> str:
    """camchain YAML text of one camera or the stereo pair; cams in order (cam0 first)."""
    two = len(cams) > 1
    return _camchain(cams, [None, T_rgb_tof_m][:len(cams)],
                     [[1] if two else None, [0] if T_rgb_tof_m is not None else None][:len(cams)])


def _overlaps(results: dict[str, Any], names: list[str]) -> list[list[int]]:
    """cam_overlaps of each camera: the cameras that saw a view with it (``views[].cameras``);
    every other camera when the views do not say."""
    seen = [set(v["cameras"]) for v in results.get("views") or [] if isinstance(v.get("cameras"), list)]
    out = []
    for i, n in enumerate(names):
        if seen:
            out.append([j for j, m in enumerate(names) if j != i and any(n in s and m in s for s in seen)])
        else:
            out.append([j for j in range(len(names)) if j != i])
    return out


def rig_camchain_text(results: dict[str, Any], camera: str = "both") -> str:
    """camchain YAML of a rig: cam0 = the reference, then the file's camera order; each
    T_cn_cnm1 = T_cn_ref T_ref_cnm1 from the two cameras' extrinsics, translation in metres."""
    ref, cams, blocks = rig_cameras(results, camera)
    names = list(cams)
    transforms: list[np.ndarray | None] = [None]
    for prev, n in zip(names, names[1:]):
        R, t = relative_pose(blocks, n, prev)  # X_n = R X_prev + t, mm
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t / 1000.0  # mm -> m
        transforms.append(T)
    overlaps = _overlaps(results, names) if len(names) > 1 else [None]
    kinds = ", ".join(f"{n}={blocks[n]['kind']}" for n in names)
    header = f"# tofcal rig camchain; reference: {names[0]}; kinds: {kinds}"
    return _camchain(cams, transforms, overlaps, header)


def export_kalibr(results: dict[str, Any], out_path: str | os.PathLike, *, camera: str = "both",
                  force: bool = False) -> list[Path]:
    """Write one camchain YAML: cam0 = ToF, cam1 = RGB for a stereo file; every camera (cam0 =
    the reference) for a rig."""
    from .results import is_rig, write_text_atomic

    out_path = Path(out_path)
    if is_rig(results):
        text = rig_camchain_text(results, camera)
        check_writable([out_path], force=force)
        return [write_text_atomic(out_path, text, force=True)]
    cams = select_cameras(results, camera)
    T = None
    if len(cams) == 2:
        pair = stereo_pair(results)
        if pair is None:
            raise InputError("results hold two cameras without extrinsics; export one with --camera rgb|tof")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = pair[0], pair[1] / 1000.0  # mm -> m
    text = camchain_text(cams, T)
    check_writable([out_path], force=force)
    return [write_text_atomic(out_path, text, force=True)]
