"""IR hole-board detection on views tofcal's own renderers did not make (tests/holes_sim.py),
against OpenCV's findCirclesGrid on the same seeded views.

Per condition (frontal, tilt 30 / 45 degrees about both axes, plate partly out of view,
very dark and noisy, holes brighter than the plate): tofcal finds at least as many views as
OpenCV and at least a stated share, never labels a hole wrongly, and its centres are within
a bound derived from the injected noise. Measured numbers: docs/holeboard.md.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import holes_sim as hs
from tofcal.board import Board
from tofcal.detect.holes import detect_holes_ir

BOARD = Board.parse(hs.BOARD_SPEC)
N_VIEWS = 8
SS = 3            # supersampling per axis (holes_sim's default is 5; 3 keeps the test fast)
# share of the views tofcal must find, per condition (measured on these seeded views: all of
# them, but one tilt45 view whose far column is holes of 3-5 px that neither detector finds,
# and for "bright" and "partial" a margin: holes fading to the plate level across a plate, a
# partial view showing no grid end)
MIN_SHARE = {"frontal": 1.0, "tilt30": 1.0, "tilt45": 0.875, "partial": 0.75, "noisy": 0.875, "bright": 0.75}
# renderer + detector error without noise: area sampling at SS x SS (~0.005 px), the lens
# distortion left in the conic correction (~0.005 px, docs/holeboard.md)
SYSTEMATIC_PX = 0.012


def _views(condition: str):
    cond = hs.CONDITIONS[condition]
    cond = dict(cond, scene=dataclasses.replace(cond["scene"], ss=SS))
    lens = hs.Lens()
    rng = np.random.default_rng([7, list(hs.CONDITIONS).index(condition)])
    out = []
    for _ in range(N_VIEWS):
        R, t = hs.draw_pose(BOARD, lens, cond, rng)
        scene = hs.scene_for_view(cond, float((R @ BOARD.object_points().mean(axis=0) + t)[2]), rng)
        ir = hs.render(BOARD, lens, R, t, scene, rng)
        px, _ = hs.truth(BOARD, lens, R, t)
        out.append((ir, px, _measurable(px, lens, R, t), scene, R, t))
    return out


def _measurable(px: np.ndarray, lens: hs.Lens, R, t) -> np.ndarray:
    """(N,) True for holes the detector can be asked to measure: its centroid window (about
    2 of the hole image's largest radii, plus 2 px) lies in the frame, and the hole image is
    at least 5 px across its narrowest (the far column of a plate at 45 degrees and 0.7 m is
    3-4 px: a blob of a few pixels that the contrast tests may drop)."""
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    r_mm = BOARD.hole_diameter_mm / 2
    w, h = hs.SIZE
    ok = np.zeros(len(px), bool)
    for k, o in enumerate(BOARD.object_points()):
        q = lens.project(np.column_stack([o[0] + r_mm * np.cos(ang), o[1] + r_mm * np.sin(ang),
                                          np.zeros(32)]) @ R.T + t)
        radii = np.linalg.norm(q - px[k], axis=1)
        reach = 2.0 * radii.max() + 2.0
        ok[k] = (reach <= px[k, 0] <= w - 1 - reach and reach <= px[k, 1] <= h - 1 - reach
                 and 2.0 * radii.min() >= 5.0)
    return ok


def _noise_bound_px(ir: np.ndarray, truth_px: np.ndarray, ids: np.ndarray, scene: hs.Scene, R, t) -> float:
    """Expected median |error| of one view's hole centres from the injected noise.

    The centroid is c = sum(w x) / sum(w) with w = (I - P) / (W - P) the covered share of a
    pixel; per-pixel noise sigma (shot: level / e_per_dn, plus read noise^2) gives sigma_w =
    sigma / |W - P|, and over a disc window of radius 1.27 R (the detector's IR window, R the
    hole radius) the per-axis standard error is sigma_w * sqrt(pi (1.27 R)^4 / 4) / (pi R^2)
    = 0.455 sigma_w, whatever the size. The 2-D error's median is 1.177 times that (Rayleigh).
    The edge fit (the default) is about 25 % less noisy, so this bounds it from above; 1.3
    covers the spread of the median of 30-64 holes; plus the systematic floor.
    """
    lens = hs.Lens()
    obj = BOARD.object_points()
    h, w = ir.shape
    yy, xx = np.mgrid[0:h, 0:w]
    ratios = []
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    r_mm = BOARD.hole_diameter_mm / 2
    for k in ids:
        ring = np.column_stack([obj[k, 0] + r_mm * np.cos(ang), obj[k, 1] + r_mm * np.sin(ang), np.zeros(32)])
        q = lens.project(ring @ R.T + t)
        area = 0.5 * abs(np.dot(q[:, 0], np.roll(q[:, 1], 1)) - np.dot(q[:, 1], np.roll(q[:, 0], 1)))
        r_px = np.sqrt(area / np.pi)
        d = np.hypot(xx - truth_px[k, 0], yy - truth_px[k, 1])
        wall = np.median(ir[d <= 0.5 * r_px]) - scene.dark_dn
        plate = np.median(ir[(d >= 1.4 * r_px) & (d <= 1.9 * r_px)]) - scene.dark_dn
        var = 0.5 * (max(wall, 0) + max(plate, 0)) / scene.e_per_dn + scene.read_noise_dn ** 2
        ratios.append(np.sqrt(var) / abs(plate - wall))
    return 1.3 * 1.177 * 0.455 * float(np.median(ratios)) + SYSTEMATIC_PX


@pytest.fixture(scope="module")
def results():
    out = {}
    for condition in hs.CONDITIONS:
        rows = []
        for ir, px, inside, scene, R, t in _views(condition):
            det = detect_holes_ir(ir, BOARD)
            cv_ok = hs.opencv_correct(hs.opencv_grid(ir, BOARD), px)
            rows.append((det, cv_ok, px, inside, ir, scene, R, t))
        out[condition] = rows
    return out


@pytest.mark.parametrize("condition", list(hs.CONDITIONS))
def test_ir_holes_at_least_as_good_as_opencv(results, condition):
    rows = results[condition]
    n_tofcal = sum(det.found for det, *_ in rows)
    n_cv = sum(cv_ok for _, cv_ok, *_ in rows)
    print(f"{condition}: tofcal {n_tofcal}/{len(rows)}, OpenCV {n_cv}/{len(rows)}")
    assert n_tofcal >= n_cv, (condition, n_tofcal, n_cv)
    assert n_tofcal >= MIN_SHARE[condition] * len(rows), [det.error for det, *_ in rows if not det.found]


@pytest.mark.parametrize("condition", list(hs.CONDITIONS))
def test_ir_hole_ids_right_and_centres_within_the_noise(results, condition):
    n_found = n_measurable = 0
    for det, _, px, inside, ir, scene, R, t in results[condition]:
        if not det.found:
            continue
        # no mislabeled hole: each point's nearest true hole is its own id, well inside a pitch
        d = np.linalg.norm(det.points_px[:, None] - px[None], axis=2)
        assert np.array_equal(d.argmin(axis=1), det.ids), condition
        e = d[np.arange(det.n_points), det.ids]
        # the holes a detector can be expected to measure (wholly in the frame, ring too):
        # each view at least the detector's documented floor of 80 %, the condition 95 %
        assert det.n_points >= 0.8 * inside.sum(), (condition, det.n_points, inside.sum())
        n_found += int(np.sum(inside[det.ids]))
        n_measurable += int(inside.sum())
        bound = _noise_bound_px(ir, px, det.ids, scene, R, t)
        assert np.median(e) <= bound, (condition, float(np.median(e)), bound)
        assert e.max() <= 6 * bound, (condition, float(e.max()), bound)
    assert n_found >= 0.95 * n_measurable, (condition, n_found, n_measurable)


def test_tilted_views_need_the_conic_correction(results):
    """Under 40-45 degrees of tilt the ellipse centre is off the projected hole centre by a
    few hundredths of a px: the corrected centres must be clearly closer to the truth."""
    corr, unc = [], []
    for det, _, px, *_ in results["tilt45"]:
        if det.found:
            corr.append(np.median(np.linalg.norm(det.points_px - px[det.ids], axis=1)))
            unc.append(np.median(np.linalg.norm(np.array(det.quality["points_px_uncorrected"]) - px[det.ids], axis=1)))
    print("tilt45 median error corrected", np.round(corr, 4), "uncorrected", np.round(unc, 4))
    assert np.median(corr) < 0.6 * np.median(unc)


def test_partial_views_label_only_when_a_grid_end_is_seen(results):
    """Partial plates give a subset of ids (a solve takes any subset); a plate so close that
    the grid leaves the frame on both sides of a direction is ambiguous: nothing labelled."""
    found = [det for det, *_ in results["partial"] if det.found]
    assert found and all(det.n_points < BOARD.n_points for det in found)
    lens = hs.Lens()
    R = hs.rotation(5.0, -8.0, 4.0)
    z = lens.fx * BOARD.hole_diameter_mm / 21.0        # holes 21 px: the grid is 257 px tall
    t = np.array([0.0, 0.0, z]) - R @ np.array([245.0, 245.0, 0.0])
    scene = hs.Scene(ss=SS, wall_mm=z + 800.0)
    ir = hs.render(BOARD, lens, R, t, scene, np.random.default_rng(3))
    px, inside = hs.truth(BOARD, lens, R, t)
    assert 0 < inside.sum() < BOARD.n_points
    det = detect_holes_ir(ir, BOARD)
    assert not det.found and "ambiguous" in det.error, det.error
    assert hs.opencv_grid(ir, BOARD) is None


def test_partial_detections_feed_a_single_camera_solve(results):
    """The subsets of ids are usable as they are: a single-camera solve on the partial and
    tilted views recovers the ToF focal length."""
    from tofcal.solve.single import calibrate_single

    obj, img = [], []
    for condition in ("partial", "tilt30", "tilt45"):
        for det, *_ in results[condition]:
            if det.found:
                obj.append(BOARD.object_points()[det.ids])
                img.append(det.points_px)
    n_partial = sum(det.found and det.n_points < BOARD.n_points for det, *_ in results["partial"])
    res = calibrate_single(obj, img, hs.SIZE, lens_model="opencv5", fix_k3=True)
    assert all(res.used) and not res.excluded and n_partial >= 4      # partial views are used
    lens = hs.Lens()
    sd = float(res.std["fx"])
    print(f"fx {res.camera.fx:.3f} (true {lens.fx}, standard error {sd:.3f}), rms {res.rms_px:.4f} px")
    # residuals at the centre noise: rms per axis about the 2-D median error (0.015-0.03 px)
    assert res.rms_px < 0.05
    # fx: 3 standard errors, plus what the detector's systematic error (SYSTEMATIC_PX per
    # hole, a consistent pattern under tilt) does to fx on these 24 views: measured 0.06 %
    # (the same views with the true centres + 0.02 px noise: 0.007 %), so 0.1 % of fx
    assert abs(res.camera.fx - lens.fx) <= 3 * sd + 1e-3 * lens.fx, (res.camera.fx, lens.fx, sd)
