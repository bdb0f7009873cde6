"""tofcal: calibration of colour + time-of-flight camera rigs, as a library.

One entry point per job, typed options in, typed results out (docs/api.md)::

    import tofcal
    job = tofcal.calibrate_rig("SET", "checkerboard:9x6:40", tofcal.RigJobOptions(reference="left"))
    job.result.R_ref_cam["tof"], job.result.t_ref_cam_mm["tof"]   # the solve
    tofcal.write_results("calib.json", job.results)              # the results file (schema v2)

The names below are imported on first use, so ``import tofcal`` (and ``tofcal --help``)
stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: public name -> the module that defines it
_EXPORTS = {
    # jobs on a capture set (load, detect, solve, build the results file)
    "calibrate_rig": "tofcal.calibrate", "RigJobOptions": "tofcal.calibrate", "RigCalibration": "tofcal.calibrate",
    "calibrate_pair": "tofcal.calibrate", "PairJobOptions": "tofcal.calibrate", "PairCalibration": "tofcal.calibrate",
    "calibrate_camera": "tofcal.calibrate", "CameraJobOptions": "tofcal.calibrate",
    "CameraCalibration": "tofcal.calibrate",
    # checking a calibration on views it never saw (and the solve's self-checks)
    "validate": "tofcal.check.validate", "validate_points": "tofcal.check.validate",
    "ValidationResult": "tofcal.check.validate",
    # the solvers on observations
    "solve_rig": "tofcal.solve.rig", "RigView": "tofcal.solve.rig", "RigCamera": "tofcal.solve.rig",
    "RigOptions": "tofcal.solve.rig", "RigResult": "tofcal.solve.rig",
    "calibrate_stereo": "tofcal.solve.stereo", "calibrate_single": "tofcal.solve.single",
    # data types
    "Board": "tofcal.board", "CameraModel": "tofcal.camera", "Rig": "tofcal.rig", "DepthModel": "tofcal.depth_model",
    "normalized_pixel": "tofcal.depth_model",
    "CaptureSet": "tofcal.capture", "CameraSpec": "tofcal.capture", "load_capture_set": "tofcal.capture",
    "detect_set": "tofcal.detect.stage", "DetectionSet": "tofcal.detect.stage",
    # what uses a calibration: ToF depth registered into a camera
    "register_depth": "tofcal.depth.register", "register_set": "tofcal.depth.register",
    "RegisterOptions": "tofcal.depth.register", "RegisterJobOptions": "tofcal.depth.register",
    "RegisteredDepth": "tofcal.depth.register", "Registration": "tofcal.depth.register",
    "sample_color_on_tof": "tofcal.depth.register",
    # ... and made dense with the colour images and stereo
    "fuse_depth": "tofcal.depth.fuse", "fuse_set": "tofcal.depth.fuse", "FuseOptions": "tofcal.depth.fuse",
    "FuseJobOptions": "tofcal.depth.fuse", "FusedDepth": "tofcal.depth.fuse", "StereoPair": "tofcal.depth.fuse",
    "stereo_depth": "tofcal.depth.fuse", "score_depth": "tofcal.depth.fuse", "watch_fuse": "tofcal.depth.fuse",
    # ... and a floating (OIS) camera refined per shot from the scene
    "refine_shot": "tofcal.refine.shot", "RefineOptions": "tofcal.refine.shot", "ShotRefinement": "tofcal.refine.shot",
    "RefineError": "tofcal.refine.shot", "refine_set": "tofcal.refine.job", "RefineJobOptions": "tofcal.refine.job",
    "RefineJob": "tofcal.refine.job",
    # ... and decoded from raw ToF frames
    "tof_depth": "tofcal.depth.tof", "tof_depth_set": "tofcal.depth.tof", "TofDepthOptions": "tofcal.depth.tof",
    "TofDepthJobOptions": "tofcal.depth.tof", "TofDepth": "tofcal.depth.tof", "TofDepthJob": "tofcal.depth.tof",
    "decode_raw": "tofcal.depth.tof", "unwrap": "tofcal.depth.tof",
    # production lines: every unit on Dask into one SQLite store, and the fleet view
    "run_batch": "tofcal.batch.run", "BatchResult": "tofcal.batch.run", "BatchGates": "tofcal.batch.run",
    "load_gates": "tofcal.batch.run", "fleet_view": "tofcal.batch.fleet", "write_fleet_report": "tofcal.batch.fleet",
    # files
    "read_results": "tofcal.formats.results", "write_results": "tofcal.formats.results",
    "rig_view": "tofcal.formats.results", "load_any": "tofcal.formats", "export": "tofcal.formats",
    # ground truth
    "synthesize": "tofcal.synth", "SynthConfig": "tofcal.synth", "synthesize_rig": "tofcal.synth_rigs",
    "RigSynthConfig": "tofcal.synth_rigs", "synthesize_scene": "tofcal.synth_scene",
    "compare_rig_to_truth": "tofcal.report.truth_rig", "synthesize_fleet": "tofcal.synth_fleet",
    "FleetSynthConfig": "tofcal.synth_fleet",
    # errors
    "TofcalError": "tofcal.errors", "InputError": "tofcal.errors", "SolveError": "tofcal.errors",
    "UsageError": "tofcal.errors",
}
_ALIASES = {"solve_rig": "calibrate_rig"}  # tofcal.solve_rig is tofcal.solve.rig.calibrate_rig

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'tofcal' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), _ALIASES.get(name, name))
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
