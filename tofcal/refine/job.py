"""``tofcal refine`` over a capture set: every shot's floating camera (:func:`refine_set`).

The shots are a capture set without a board whose rig.toml names the calibration's cameras;
each shot with the floating camera's image, the bridge's image and the ToF depth is refined by
:func:`tofcal.refine.shot.refine_shot`, shots in parallel on ``jobs`` threads. A shot that
cannot be refined is reported with its reason and does not stop the others. The CLI
(tofcal.cli.refine) writes the files. docs/refine.md.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..errors import InputError
from .shot import RefineError, RefineOptions, ShotRefinement, refine_shot


@dataclass(frozen=True)
class RefineJobOptions:
    """camera : the floating camera (default ``main``); bridge : the rigid camera the flow
    starts from (default ``wide``); tof : the ToF camera (default: the calibration's first);
    jobs : shots refined in parallel (threads); refine : the per-shot options."""

    camera: str = "main"
    bridge: str = "wide"
    tof: str | None = None
    jobs: int = 1
    refine: RefineOptions = RefineOptions()


@dataclass
class RefinedShot:
    """One shot: ``result`` (a ShotRefinement) or ``error`` (the refusal's message) and
    ``reason`` (RefineError.reason); ``calibration`` : the shot's results dict (None when
    refused); seconds : wall time of the shot."""

    stem: str
    result: ShotRefinement | None
    calibration: dict[str, Any] | None
    error: str | None = None
    reason: str | None = None
    seconds: float = 0.0

    def summary(self) -> dict[str, Any]:
        if self.result is None:
            return {"view": self.stem, "status": "refused", "reason": self.reason, "error": self.error,
                    "seconds": self.seconds}
        r = self.result
        return {"view": self.stem, "status": "refined", **r.refine_block(), "changes": r.changes(),
                "std": r.std, "seconds": self.seconds}


@dataclass
class RefineJob:
    camera: str
    bridge: str
    tof: str | None
    shots: list[RefinedShot]
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def refused(self) -> list[RefinedShot]:
        return [s for s in self.shots if s.result is None]


def _stream(cs, name: str, role: str) -> str:
    spec = cs.camera(name)
    return spec.streams["image" if spec.kind == "color" else "ir"] if role == "image" else spec.streams[role]


def refine_set(calib: dict[str, Any] | str | os.PathLike, capture_set: Any,
               options: RefineJobOptions = RefineJobOptions(), *,
               on_shot: Callable[[RefinedShot], None] | None = None, source: str | None = None) -> RefineJob:
    """Refine the floating camera for every shot of ``capture_set``.

    calib : a results dict or a results file's path (the offline calibration; a synthetic
    set's calib.json or truth.json); ``on_shot(RefinedShot)`` gets each shot in stem order.
    InputError for a calibration or set without the cameras, or no shot with all three
    streams (each names the file or folder). Refused shots are in the job, not raised.
    """
    import time

    from ..capture import CaptureSet, confidence_path_for, load_capture_set, read_confidence, read_image
    from ..depth import map_in_threads
    from ..depth.register import read_tof_depth
    from ..formats.results import read_results, rig_view

    source = source or "calibration"
    if not isinstance(calib, dict):
        source = str(calib)
        calib = read_results(calib)
    cams = rig_view(calib)["cameras"]
    tofs = [n for n, c in cams.items() if c.get("kind") == "tof"]
    tof = options.tof or (tofs[0] if tofs else None)
    for name in (options.camera, options.bridge, tof):
        if name is None or name not in cams:
            raise InputError(f"{source}: no camera {name!r} (cameras: {', '.join(cams)})")
    cs = capture_set if isinstance(capture_set, CaptureSet) else load_capture_set(capture_set)
    s_cam = _stream(cs, options.camera, "image")
    s_bridge = _stream(cs, options.bridge, "image")
    s_depth = _stream(cs, tof, "depth")
    s_amp = cs.camera(tof).streams.get("ir")
    views = [v for v in cs.views if all(v.path(s) is not None for s in (s_cam, s_bridge, s_depth))]
    if not views:
        raise InputError(f"{cs.root}: no shot with the images of {options.camera!r} and {options.bridge!r} and a "
                         f"depth map of {tof!r}")
    job = RefineJob(options.camera, options.bridge, tof, [])
    unit = cs.config.depth_unit_mm

    def one(view) -> RefinedShot:
        t0 = time.perf_counter()
        dpath = view.path(s_depth)
        depth, _ = read_tof_depth(dpath, unit_mm=unit)
        cpath = confidence_path_for(dpath)
        conf = read_confidence(cpath) if cpath.is_file() else None
        amp = read_image(view.path(s_amp)) if conf is None and s_amp and view.path(s_amp) is not None else None
        try:
            r = refine_shot(calib, read_image(view.path(s_cam)), read_image(view.path(s_bridge)), depth,
                            confidence=conf, amplitude=amp, camera=options.camera, bridge=options.bridge, tof=tof,
                            options=options.refine, source=source)
        except RefineError as e:
            return RefinedShot(view.stem, None, None, str(e), e.reason, time.perf_counter() - t0)
        except InputError as e:
            raise InputError(f"{view.stem}: {e}") from None
        return RefinedShot(view.stem, r, r.calibration(calib), seconds=time.perf_counter() - t0)

    for shot in map_in_threads(one, views, options.jobs):
        job.shots.append(shot)
        if on_shot is not None:
            on_shot(shot)
    if job.refused:
        job.warnings.append(f"{len(job.refused)} of {len(job.shots)} shots refused: "
                            + "; ".join(f"{s.stem}: {s.reason}" for s in job.refused))
    return job


def change_rows(job: RefineJob) -> list[dict[str, Any]]:
    """One row per shot for the terminal table: view, status and the parameter changes against
    the offline calibration (px, k1, degrees, mm), inliers and residual."""
    rows = []
    for s in job.shots:
        if s.result is None:
            rows.append({"view": s.stem, "status": f"refused ({s.reason})"})
            continue
        c = s.result.changes()
        rows.append({"view": s.stem, "status": "refined", **{k: c[k] for k in (
            "d_fx_px", "d_fy_px", "d_cx_px", "d_cy_px", "d_k1", "rotation_deg", "d_t_mm")},
            "inliers": s.result.inliers, "residual_px": s.result.residual_px,
            "held": ",".join(s.result.held) or "-"})
    return rows


def summary_dict(job: RefineJob) -> dict[str, Any]:
    """OUT/summary.json's content (without provenance)."""
    ok = [s.result for s in job.shots if s.result is not None]
    return {"schema": "tofcal.refine", "schema_version": 1, "camera": job.camera, "bridge": job.bridge,
            "tof": job.tof, "shots": [s.summary() for s in job.shots], "refined": len(ok),
            "refused": len(job.refused),
            "median_residual_px": float(np.median([r.residual_px for r in ok])) if ok else None}
