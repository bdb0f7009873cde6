"""The measurable goals of issues 3 and 4 on RENDERED synthetic sets, end to end.

Every set is `tofcal.synth` at its defaults (RGB 1280x960, ToF 320x240, 20 views of a
9x6 / 40 mm checkerboard, depth scale 1.004 / offset -6 mm), seeds 0, 1, 2, plus seed 0 at
ToF 160x120. The images go through the real detection stage (`detect_set`, what
`tofcal detect` runs) and the real `tofcal calibrate stereo` command (with and without
`--no-depth`); the written calib.json is compared with truth.json by
`tofcal.report.truth.compare_to_truth`. Tolerances are the issues' numbers.

tests/test_stereo.py asserts the same goals on ideal (simulated) corners: what the solver
alone reaches. Here the detector's noise and bias are in the loop.

Cost: the four sets are rendered two at a time in spawned processes (about 35-40 s on an
idle 2-core machine), detected with two workers, solved in 1-3 s each.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tofcal.board import Board
from tofcal.synth import SynthConfig, synthesize

SEEDS = (0, 1, 2)
CONFIGS = {**{f"seed{s}": SynthConfig(seed=s) for s in SEEDS},
           "tof160": SynthConfig(seed=0, tof_size=(160, 120))}
BOARD = Board.parse(CONFIGS["seed0"].board)


def _render(cfg: SynthConfig, out: str) -> str:
    synthesize(cfg, out)
    return out


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> dict[str, Path]:
    """{name: capture-set folder} for every config in CONFIGS, rendered in parallel."""
    base = tmp_path_factory.mktemp("goals")
    outs = {k: base / k for k in CONFIGS}
    with ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn")) as pool:
        futs = {k: pool.submit(_render, cfg, str(outs[k])) for k, cfg in CONFIGS.items()}
        for f in futs.values():
            f.result()
    return outs


@dataclass
class Case:
    """One rendered set with its detections and its stereo calibrations."""

    root: Path
    truth: dict[str, Any]
    ds: Any
    calib: dict[str, dict[str, Any]] = field(default_factory=dict)  # "depth" | "nodepth" -> calib.json
    errors: dict[str, dict[str, Any]] = field(default_factory=dict)  # same keys -> compare_to_truth

    def corner_errors(self, camera: str) -> tuple[int, list[np.ndarray]]:
        """(views found, per-view (N,) distance of each detected corner to its true projection)."""
        key = "rgb_points_px" if camera == "rgb" else "tof_points_px"
        true = {v["view"]: np.asarray(v[key]) for v in self.truth["views"]}
        found = self.ds.found(camera)
        return len(found), [np.linalg.norm(d.points_px - true[d.view][d.ids], axis=1) for d in found]


class Cases:
    """Lazily detected and solved sets (each once per module)."""

    def __init__(self, rendered: dict[str, Path], tmp: Path):
        self.rendered, self.tmp, self._cases = rendered, tmp, {}

    def __getitem__(self, name: str) -> Case:
        if name not in self._cases:
            from tofcal.capture import load_capture_set
            from tofcal.detect.stage import detect_set

            root = self.rendered[name]
            truth = json.loads((root / "truth.json").read_text())
            ds = detect_set(load_capture_set(root), BOARD, jobs=2, progress=False)
            self._cases[name] = Case(root, truth, ds)
        return self._cases[name]

    def solved(self, name: str, mode: str = "depth") -> Case:
        """The case with `tofcal calibrate stereo` run on it (mode "depth" or "nodepth")."""
        from tofcal.cli import main
        from tofcal.report.truth import compare_to_truth

        case = self[name]
        if mode not in case.calib:
            det = self.tmp / f"{name}-detections.json"
            if not det.exists():
                case.ds.save(det)
            out = self.tmp / f"{name}-{mode}.json"
            args = ["calibrate", "stereo", str(case.root), "-o", str(out), "--detections", str(det)]
            code = main(args + (["--no-depth"] if mode == "nodepth" else []))
            assert code == 0, f"tofcal {' '.join(args)} exited {code}"
            case.calib[mode] = json.loads(out.read_text())
            case.errors[mode] = compare_to_truth(case.calib[mode], case.truth)
        return case


@pytest.fixture(scope="module")
def cases(rendered, tmp_path_factory) -> Cases:
    return Cases(rendered, tmp_path_factory.mktemp("goals_out"))


def _summary(e: dict[str, Any]) -> dict[str, float]:
    """The issue-4 figures of a compare_to_truth dict (absolute values)."""
    tof, rgb = e["cameras"]["tof"], e["cameras"]["rgb"]
    out = {"t_mm": e["t_err_mm"], "r_deg": e["r_err_deg"],
           "tof_f_pct": max(abs(tof["fx_pct"]), abs(tof["fy_pct"])),
           "tof_pp_px": float(np.hypot(tof["cx_px"], tof["cy_px"])),
           "rgb_f_pct": max(abs(rgb["fx_pct"]), abs(rgb["fy_pct"]))}
    if "depth_err_mm" in e:
        out["depth_mm"] = e["depth_err_mm"]
    return out


# --- issue 3: detection on the synthetic rig -----------------------------------------------------

@pytest.mark.parametrize("camera", ["rgb", "ir"])
def test_detection_rate_and_order_at_320x240(cases, camera):
    """>= 95 % of the views found in RGB and in IR (320x240), no wrongly ordered grid, ever."""
    for s in SEEDS:
        n_found, errs = cases[f"seed{s}"].corner_errors(camera)
        assert n_found >= 0.95 * CONFIGS[f"seed{s}"].n_views, (s, camera, n_found)
        # a reversed or shifted grid is off by at least a square (> 10 px); 1 px is generous
        assert all(e.max() < 1.0 for e in errs), (s, camera, [round(float(e.max()), 3) for e in errs])
        assert all(len(e) == BOARD.n_points for e in errs)


def test_median_corner_error_rgb(cases):
    errs = np.concatenate([e for s in SEEDS for e in cases[f"seed{s}"].corner_errors("rgb")[1]])
    assert np.median(errs) <= 0.03, np.median(errs)


def test_median_corner_error_ir_320x240(cases):
    """Issue 3: median IR corner error <= 0.05 px at 320x240, pooled over the three seeds
    (measured 0.0483 px: 0.0483 / 0.0537 / 0.0441 per seed; the synth IR is shot-noise
    limited, docs/detection.md)."""
    errs = [np.median(np.concatenate(cases[f"seed{s}"].corner_errors("ir")[1])) for s in SEEDS]
    pooled = np.median(np.concatenate([e for s in SEEDS for e in cases[f"seed{s}"].corner_errors("ir")[1]]))
    assert pooled <= 0.05, (pooled, errs)


def test_ir_common_corner_bias_at_320x240(cases):
    """The part of the IR corner bias common to all views (mean shift, mean pull toward the
    board centre at the outermost corner), averaged over the 60 noisy views so that the
    noise averages out: < 0.005 px. This is the bias that moves the extrinsics consistently.
    The per-view systematic part (issue 3) is asserted on noise-free renders in
    tests/test_checkerboard.py::test_synth_ir_noise_free_error_and_systematic_part."""
    from tofcal.detect.checkerboard import corner_bias

    shifts, pulls = [], []
    for s in SEEDS:
        c = cases[f"seed{s}"]
        true = {v["view"]: np.asarray(v["tof_points_px"]) for v in c.truth["views"]}
        for d in c.ds.found("ir"):
            b = corner_bias(d.points_px, true[d.view][d.ids])
            shifts.append([b["shift_x_px"], b["shift_y_px"]])
            pulls.append(b["scale"] * b["half_extent_px"])
    shift = np.linalg.norm(np.mean(shifts, axis=0))
    pull = abs(float(np.mean(pulls)))
    assert shift < 0.005 and pull < 0.005, (shift, pull)


# --- issue 4: accuracy of the joint solve on the default rig -------------------------------------

def test_stereo_accuracy_goals_default_rig(cases):
    """Default synth, seed 0, through `tofcal calibrate stereo`: every accuracy goal of issue 4."""
    e = _summary(cases.solved("seed0").errors["depth"])
    assert e["t_mm"] <= 0.5, e
    assert e["r_deg"] <= 0.05, e
    assert e["tof_f_pct"] <= 0.1, e
    assert e["tof_pp_px"] <= 0.1, e
    assert e["rgb_f_pct"] <= 0.03, e
    assert e["depth_mm"] <= 1.0, e  # worst over 0.5-2.5 m (compare_to_truth)


def test_stereo_accuracy_goals_at_tof_160x120(cases):
    e = _summary(cases.solved("tof160").errors["depth"])
    assert e["t_mm"] <= 1.5, e
    assert e["r_deg"] <= 0.05, e
    assert e["depth_mm"] <= 2.0, e


def test_depth_residuals_pay_for_themselves(cases):
    """Against --no-depth: >= 2x smaller ToF principal-point error (seed 0, and on average
    over seeds 0-2) and, averaged over seeds, >= 2x smaller rotation error."""
    with_d = [_summary(cases.solved(f"seed{s}", "depth").errors["depth"]) for s in SEEDS]
    no_d = [_summary(cases.solved(f"seed{s}", "nodepth").errors["nodepth"]) for s in SEEDS]
    assert not cases[f"seed{SEEDS[0]}"].calib["nodepth"]["depth_model"]["estimated"]
    pp, pp_nd = [e["tof_pp_px"] for e in with_d], [e["tof_pp_px"] for e in no_d]
    rot, rot_nd = [e["r_deg"] for e in with_d], [e["r_deg"] for e in no_d]
    assert pp[0] <= 0.5 * pp_nd[0], (pp, pp_nd)
    assert np.mean(pp) <= 0.5 * np.mean(pp_nd), (pp, pp_nd)
    assert np.mean(rot) <= 0.5 * np.mean(rot_nd), (rot, rot_nd)


def test_standard_errors_are_honest_over_seeds(cases):
    """Errors / predicted standard errors over seeds 0-2 (extrinsics, ToF fx, cx): RMS within
    1.5x of 1 either way."""
    z = []
    for s in SEEDS:
        c = cases.solved(f"seed{s}")
        d, t = c.calib["depth"], c.truth
        ext, ext_t = d["extrinsics"]["tof_to_rgb"], t["extrinsics"]["tof_to_rgb"]
        z.extend(np.subtract(ext["t_mm"], ext_t["t_mm"]) / ext["std"]["t_mm"])
        z.extend(np.subtract(ext["rvec"], ext_t["rvec"]) / ext["std"]["rvec"])
        tof, tof_t = d["cameras"]["tof"], t["cameras"]["tof"]
        for k, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2))):
            z.append((tof["K"][i][j] - tof_t["K"][i][j]) / tof["std"][k])
    ratio = float(np.sqrt(np.mean(np.square(z))))
    assert 1 / 1.5 <= ratio <= 1.5, (ratio, np.round(z, 2))


def test_beats_the_opencv_only_pipeline(cases):
    """>= 4x smaller translation error than the OpenCV-only pipeline on the same images.

    The pipeline as the issue defines it (min-max IR, findChessboardCornersSB, calibrateCamera
    twice, stereoCalibrate) is run on the images; where it loses so many IR views that it
    cannot calibrate at all (SolveError) the goal holds trivially, so the OpenCV chain
    (calibrateCamera x2 + stereoCalibrate FIX_INTRINSIC) is also run on tofcal's own
    detections: the solver comparison alone, which must also give >= 4x."""
    from tofcal.capture import load_capture_set
    from tofcal.errors import SolveError
    from tofcal.solve.baseline_opencv import opencv_only_pipeline

    ours, theirs_same_det = [], []
    for s in SEEDS:
        c = cases.solved(f"seed{s}")
        t_true = np.asarray(c.truth["extrinsics"]["tof_to_rgb"]["t_mm"])
        ours.append(c.errors["depth"]["t_err_mm"])
        pts = {cam: {d.view: d.points_px[np.argsort(d.ids)] for d in c.ds.found(cam)
                     if len(d.ids) == BOARD.n_points} for cam in ("rgb", "ir")}
        b = opencv_only_pipeline(load_capture_set(c.root), BOARD, rgb_points=pts["rgb"], ir_points=pts["ir"])
        theirs_same_det.append(float(np.linalg.norm(b.t_rgb_tof_mm - t_true)))
        if s == SEEDS[0]:
            try:
                full = opencv_only_pipeline(load_capture_set(c.root), BOARD)
            except SolveError as e:
                assert "IR views" in str(e), e  # it lost the IR views: what the issue predicts
            else:
                assert np.linalg.norm(full.t_rgb_tof_mm - t_true) >= 4 * ours[0], (full.t_rgb_tof_mm, ours[0])
    assert np.mean(theirs_same_det) >= 4 * np.mean(ours), (theirs_same_det, ours)
    assert theirs_same_det[0] >= 4 * ours[0], (theirs_same_det, ours)


# --- issue 4: cross-checks on the same (rendered, detected) corners --------------------------------

@pytest.mark.parametrize("camera", ["rgb", "ir"])
def test_single_agrees_with_opencv_and_mrcal_on_detections(cases, camera):
    """tofcal.solve.single, cv2.calibrateCamera and mrcal.optimize (LENSMODEL_OPENCV5) on the
    same detected corners of seed 0: agree within a tenth of our standard errors (their stated
    uncertainty is the same statistic)."""
    import cv2

    from tofcal.solve.single import calibrate_single

    mrcal = pytest.importorskip("mrcal")
    c = cases["seed0"]
    dets = [d for d in c.ds.found(camera) if len(d.ids) == BOARD.n_points]
    size = tuple(dets[0].image_size)
    obj = BOARD.object_points()
    img = [d.points_px[np.argsort(d.ids)] for d in dets]
    r = calibrate_single([obj] * len(img), img, size, reject_outliers=False)
    ours = np.array([r.camera.fx, r.camera.fy, r.camera.cx, r.camera.cy, *r.camera.dist[:5]])
    std = np.array([r.std["fx"], r.std["fy"], r.std["cx"], r.std["cy"], *r.std["dist"][:5]])

    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    rms, K, dist, _, _ = cv2.calibrateCamera([obj.astype(np.float32)] * len(img),
                                             [p.astype(np.float32) for p in img], size, None, None,
                                             criteria=crit)
    cv = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist.ravel()[:5]])
    assert np.all(np.abs(ours - cv) < 0.1 * std), (ours - cv) / std
    assert r.rms_px == pytest.approx(rms, rel=1e-3)

    # mrcal seeded independently (rough intrinsics, PnP poses with them)
    w, h = size
    f0 = 0.9 * r.camera.fx
    intr = np.array([[f0, f0, (w - 1) / 2, (h - 1) / 2, 0, 0, 0, 0, 0]])
    K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1]])
    frames = []
    for p in img:
        _, rv, tv = cv2.solvePnP(obj, p, K0, None)
        frames.append(np.r_[rv.ravel(), tv.ravel()])
    obs = np.ones((len(img), BOARD.rows, BOARD.cols, 3))
    for k, p in enumerate(img):
        obs[k, :, :, :2] = p.reshape(BOARD.rows, BOARD.cols, 2)
    idx = np.array([[k, 0, -1] for k in range(len(img))], np.int32)
    mrcal.optimize(
        intrinsics=intr, rt_cam_ref=np.zeros((0, 6)), rt_ref_frame=np.array(frames), points=None,
        observations_board=obs, indices_frame_camintrinsics_camextrinsics=idx,
        observations_point=None, indices_point_camintrinsics_camextrinsics=None,
        lensmodel="LENSMODEL_OPENCV5", imagersizes=np.array([size], np.int32),
        calibration_object_spacing=BOARD.pitch_mm, do_optimize_intrinsics_core=True,
        do_optimize_intrinsics_distortions=True, do_optimize_extrinsics=False,
        do_optimize_frames=True, do_optimize_calobject_warp=False,
        do_apply_outlier_rejection=False, do_apply_regularization=False, verbose=False)
    assert np.all(np.abs(intr[0] - ours) < 0.1 * std), (intr[0] - ours) / std
