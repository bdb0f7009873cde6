"""CI regression gates: ``--fail-if "rms_px>+10%"`` against a baseline (docs/report.md).

Grammar of one gate: ``METRIC>LIMIT`` where LIMIT is

- ``+P%``: fails when the metric rose by more than P percent of the baseline value;
- ``P%``: fails when it changed (either way) by more than P percent;
- ``+X``: fails when it rose by more than X (the metric's unit);
- ``X``: fails when it changed (either way) by more than X; with no baseline, when the
  value itself exceeds X.

METRIC is ``[CAMERA.]NAME``: rms_px, mean_px, fx, fy, cx, cy, k1..k6 and proj_px take a camera
(``rgb.rms_px``, ``left.fx``; a bare name gates every camera of our results); ``stereo.rms_px``,
``stereo.mean_px``, ``rig.rms_px``, ``rig.mean_px`` take none. t_mm, r_deg (= rotation_deg),
depth_scale, depth_offset_mm, depth_residual_mm take a camera or none: with a camera
(``tof.t_mm``, ``right.rotation_deg``, ``tof.depth_scale``) they are that camera's pose to
the reference camera / that ToF camera's depth model, in any layout
(:func:`tofcal.formats.results.rig_view`); bare, they are the v1 ToF->RGB pair and depth
model of a stereo file, and every non-reference camera / every ToF camera of a rig file.
t_mm (norm of the translation difference), r_deg / rotation_deg (angle of the rotation
difference) and proj_px (max projection difference over the image,
:func:`tofcal.report.baseline.projection_diff`) and proj_cov_px (the same, only inside the
convex hull of our calibration's board points) are differences in themselves: they need a
baseline and an absolute limit. Pose differences need both files to have the same
reference camera.

A gate that cannot be evaluated (metric missing from our results or the baseline) fails:
a CI gate never passes by default.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, UsageError
from .stats import DIST_NAMES, camera_errors, depth_summary, dist_names, rig_errors, stereo_errors

CAMERA_METRICS = ("rms_px", "mean_px", "fx", "fy", "cx", "cy", *DIST_NAMES, "proj_px", "proj_cov_px")
#: with a camera: its pose to the reference camera; bare: the v1 pair (every other camera of a rig)
POSE_METRICS = ("t_mm", "r_deg", "rotation_deg")
#: with a camera: that ToF camera's depth model; bare: the v1 one (every ToF camera of a rig)
DEPTH_METRICS = ("depth_scale", "depth_offset_mm", "depth_residual_mm")
GLOBAL_METRICS = ("stereo.rms_px", "stereo.mean_px", "rig.rms_px", "rig.mean_px", *POSE_METRICS, *DEPTH_METRICS)
DIFF_METRICS = ("t_mm", "r_deg", "rotation_deg", "proj_px", "proj_cov_px")
_GATE_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_.]*)\s*>\s*(\+)?\s*(\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)\s*(%)?\s*$")
GATE_FORM = "METRIC>+P% | METRIC>P% | METRIC>+X | METRIC>X (e.g. rms_px>+10%, rgb.fx>0.5%, t_mm>2)"


@dataclass(frozen=True)
class Gate:
    """One parsed gate: ``camera`` None for a bare camera metric (= every camera) or a global one."""

    text: str
    metric: str
    camera: str | None
    limit: float
    relative: bool
    signed: bool

    @property
    def name(self) -> str:
        return f"{self.camera}.{self.metric}" if self.camera else self.metric


def parse_gate(text: str) -> Gate:
    """Parse one gate; UsageError (one line) for bad grammar or an unknown metric."""
    m = _GATE_RE.match(text)
    if not m:
        raise UsageError(f"bad gate {text!r}; expected {GATE_FORM}")
    name, plus, num, pct = m.groups()
    camera, metric = None, name
    if name not in GLOBAL_METRICS and "." in name:
        camera, metric = name.split(".", 1)
    if not ((camera is None and (metric in CAMERA_METRICS or metric in GLOBAL_METRICS))
            or (camera is not None and metric in CAMERA_METRICS + POSE_METRICS + DEPTH_METRICS)):
        raise UsageError(f"bad gate {text!r}: unknown metric {name!r}; known: "
                         f"{', '.join(CAMERA_METRICS + GLOBAL_METRICS)} (camera metrics, pose and depth "
                         "metrics as CAMERA.NAME too)")
    if metric in DIFF_METRICS and pct:
        raise UsageError(f"bad gate {text!r}: {metric} is a difference, give an absolute limit (e.g. {metric}>2)")
    return Gate(text=text.strip(), metric=metric, camera=camera, limit=float(num), relative=bool(pct),
                signed=bool(plus))


def read_toml(path: str | os.PathLike) -> dict[str, Any]:
    """A TOML file as a dict; InputError naming the file when it is missing, unreadable or not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML ({e})") from None


def read_gates_file(path: str | os.PathLike) -> list[str]:
    """Gate strings from a TOML file: ``fail_if = ["rms_px>+10%", "t_mm>2"]``."""
    path = Path(path)
    data = read_toml(path)
    gates = data.get("fail_if")
    if gates is None:
        raise InputError(f"{path}: missing field 'fail_if' (a list of gate strings such as \"rms_px>+10%\")")
    if isinstance(gates, str):
        gates = [gates]  # one gate written without the list brackets
    if not isinstance(gates, list) or not all(isinstance(g, str) for g in gates):
        raise InputError(f"{path}: field 'fail_if' must be a list of gate strings such as "
                         f"[\"rms_px>+10%\"], got {type(gates).__name__}")
    return gates


def _value(results: dict[str, Any], metric: str, camera: str | None) -> float | None:
    """A scalar metric of one results dict, None when it is not there."""
    if metric in ("rms_px", "mean_px") and camera:
        if camera not in results.get("cameras", {}):
            return None
        return camera_errors(results, camera).get(metric)
    if metric.startswith("stereo.") or metric.startswith("rig."):
        s = stereo_errors(results) if metric.startswith("stereo.") else rig_errors(results)
        return None if s is None else s.get(metric.split(".", 1)[1])
    if camera and metric not in DEPTH_METRICS:
        cam = results.get("cameras", {}).get(camera)
        if cam is None:
            return None
        K = np.asarray(cam["K"], float)
        if metric in ("fx", "fy", "cx", "cy"):
            return float({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}[metric])
        names = dist_names(cam.get("lens_model"))  # a fisheye camera's k3 is its third coefficient
        if metric not in names:
            return None
        i = names.index(metric)
        dist = list(np.ravel(cam.get("dist", [])))
        return float(dist[i]) if i < len(dist) else None
    d = depth_summary(results, camera)
    if d is None:
        return None
    if metric == "depth_residual_mm":
        return d.get("residual_rms_mm")
    if not d.get("estimated", True):
        return None  # the identity a --no-depth solve assumed is not a measured scale / offset
    p = {q["name"]: q["value"] for q in d["params"]}
    return p.get({"depth_scale": "scale", "depth_offset_mm": "offset_mm"}[metric])


def _difference(ours: dict[str, Any], base: dict[str, Any], metric: str, camera: str | None) -> tuple[float | None, str]:
    from .stats import rotation_diff_deg
    from .baseline import coverage_points, projection_diff
    from .stats import extrinsics_params

    if metric in ("proj_px", "proj_cov_px"):
        ca, cb = ours.get("cameras", {}).get(camera), base.get("cameras", {}).get(camera)
        if ca is None or cb is None:
            return None, f"camera {camera!r} missing in {'ours' if ca is None else 'the baseline'}"
        region = None
        if metric == "proj_cov_px":
            region = coverage_points(ours, camera)
            if region is None:
                return None, "no covered region: needs a residuals section or board poses ('views')"
        try:
            return projection_diff(ca, cb, region_px=region)["max_px"], ""
        except InputError as e:
            return None, str(e)
    if camera is not None:  # a camera's pose to the reference camera, any layout
        return _pose_difference(ours, base, metric, camera)
    xa = (ours.get("extrinsics") or {}).get("tof_to_rgb")
    xb = (base.get("extrinsics") or {}).get("tof_to_rgb")
    if not xa or not xb:
        return None, f"no extrinsics in {'ours' if not xa else 'the baseline'}"
    ea, eb = extrinsics_params(xa), extrinsics_params(xb)
    if metric == "t_mm":
        return float(np.linalg.norm(np.subtract(ea["t_mm"], eb["t_mm"]))), ""
    return rotation_diff_deg(ea["R"], eb["R"]), ""


def _pose_difference(ours: dict[str, Any], base: dict[str, Any], metric: str, camera: str
                     ) -> tuple[float | None, str]:
    """|t_ours - t_base| (t_mm) or the rotation angle between (r_deg, rotation_deg) of
    ``camera``'s pose to the reference camera in both files."""
    from ..formats.results import rig_view
    from .stats import rotation_diff_deg

    va, vb = rig_view(ours), rig_view(base)
    ca, cb = va["cameras"].get(camera), vb["cameras"].get(camera)
    if ca is None or cb is None:
        return None, f"camera {camera!r} missing in {'ours' if ca is None else 'the baseline'}"
    if va["reference"] != vb["reference"]:
        return None, (f"the reference cameras differ ({va['reference']!r} in ours, {vb['reference']!r} "
                      "in the baseline)")
    ea, eb = ca.get("extrinsics"), cb.get("extrinsics")
    if not ea or not eb:
        return None, f"no extrinsics of {camera!r} in {'ours' if not ea else 'the baseline'}"
    if metric == "t_mm":
        return float(np.linalg.norm(np.subtract(ea["t_mm"], eb["t_mm"]))), ""
    return rotation_diff_deg(ea["R"], eb["R"]), ""


def _expand(g: Gate, ours: dict[str, Any]) -> list[tuple[str | None, str]]:
    if g.camera is None and g.metric in CAMERA_METRICS:
        cams = list(ours.get("cameras", {}))
        return [(c, f"{c}.{g.metric}") for c in cams] or [(None, g.metric)]
    from ..formats.results import is_rig, rig_view

    if g.camera is None and g.metric in POSE_METRICS + DEPTH_METRICS and is_rig(ours):
        view = rig_view(ours)
        if g.metric in POSE_METRICS:
            cams = [n for n in view["cameras"] if n != view["reference"]]
        else:
            cams = [n for n, c in view["cameras"].items() if c["kind"] == "tof"]
        return [(c, f"{c}.{g.metric}") for c in cams] or [(None, g.metric)]
    return [(g.camera, g.name)]


def _limit_text(g: Gate, unit: str) -> str:
    sign = "+" if g.signed else ("" if g.metric in DIFF_METRICS else "+-")
    return f"{sign}{g.limit:g}%" if g.relative else f"{sign}{g.limit:g} {unit}".rstrip()


def _unit(metric: str) -> str:
    if metric.endswith("_px") or metric in ("fx", "fy", "cx", "cy"):
        return "px"
    if metric.endswith("_mm"):
        return "mm"
    return "deg" if metric in ("r_deg", "rotation_deg") else ""


def evaluate_gates(gates: list[Gate | str], ours: dict[str, Any], base: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Evaluate gates of ``ours`` against ``base`` (None: absolute thresholds only).

    Returns one dict per (gate, camera): gate, metric, camera, ours, baseline, change,
    change_text, limit_text, passed, note. UsageError for a gate that needs a baseline
    when there is none.
    """
    out = []
    for g in gates:
        g = parse_gate(g) if isinstance(g, str) else g
        if base is None and (g.relative or g.metric in DIFF_METRICS):
            raise UsageError(f"gate {g.text!r} compares against a baseline: pass --baseline FILE")
        for camera, name in _expand(g, ours):
            unit = _unit(g.metric)
            r: dict[str, Any] = {"gate": g.text, "metric": name, "camera": camera, "ours": None, "baseline": None,
                                 "change": None, "change_text": "-", "limit": g.limit,
                                 "limit_text": _limit_text(g, unit), "passed": False, "note": ""}
            if g.metric in DIFF_METRICS:
                if g.metric in ("proj_px", "proj_cov_px") and camera is None:
                    r["note"] = "no camera"
                    out.append(r)
                    continue
                d, note = _difference(ours, base, g.metric, camera)
                r["note"] = note
                if d is not None and math.isfinite(d):
                    r.update(change=d, change_text=f"{d:.4g} {unit}".rstrip(), passed=d <= g.limit)
                elif not note:
                    r["note"] = "not computable"
                out.append(r)
                continue
            if g.camera is not None and g.camera not in ours.get("cameras", {}):
                have = ", ".join(ours.get("cameras", {})) or "none"
                r["note"] = f"no camera {g.camera!r} in our results (cameras: {have})"
                out.append(r)
                continue
            a = _value(ours, g.metric, camera)
            b = _value(base, g.metric, camera) if base is not None else None
            r.update(ours=a, baseline=b)
            a_missing = a is None or not math.isfinite(a)
            if (a_missing and g.camera is None and camera is not None and base is not None
                    and (b is None or not math.isfinite(b))):
                # a gate over every camera, on one that has no such figure in either file (e.g.
                # the rms of a depth camera without IR observations); a gate that names its
                # camera, or a global metric, fails when absent: a typo never passes
                r.update(passed=True, note="absent in both results (not applicable)")
            elif a_missing:
                r["note"] = "missing in our results"
            elif base is None:
                r.update(change=a, change_text=f"{a:.4g} {unit}".rstrip(), passed=a <= g.limit,
                         limit_text=f"{g.limit:g} {unit}".rstrip(), note="absolute (no baseline)")
            elif b is None or not math.isfinite(b):
                r["note"] = "missing in the baseline"
            elif g.relative:
                if b == 0:
                    r["note"] = "baseline value is 0: relative change undefined"
                else:
                    c = (a - b) / abs(b) * 100.0
                    c = c if g.signed else abs(c)
                    r.update(change=c, change_text=f"{(a - b) / abs(b) * 100.0:+.3g}%", passed=c <= g.limit)
            else:
                c = (a - b) if g.signed else abs(a - b)
                r.update(change=c, change_text=f"{a - b:+.4g} {unit}".rstrip(), passed=c <= g.limit)
            out.append(r)
    return out


def failed(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in results if not r["passed"]]
