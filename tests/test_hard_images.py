"""Issue 16, "Hard real images": tofcal's IR detection on views made from the real sets
(tests/hard_images.py: saturated hot spots, boards cut by the image edge, dark exposures)
against a careful person with OpenCV's tools (hard_images.careful_person), and
capture-check's IR warnings on the same views against what detection does.

A few views per set and condition keep this file under a minute; bench/hard.py runs more
and docs/robustness.md has its table.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

import hard_images as H  # noqa: E402
from conftest import real_set  # noqa: E402

#: the views the test makes hard (stems), a few per set (bench/hard.py runs 14)
VIEWS = {"kinect2-alberttjc": ["0073"], "poveryang-tof100": ["3", "12"], "digua-tof-rgb": ["0001"]}

#: views tofcal recovers that the careful person does not (measured by bench/hard.py, same
#: seeds): a regression here means a recovery was lost
RECOVERED = {
    "hot_inside": {"poveryang-tof100/12"},
    "hot_beside": {"poveryang-tof100/12"},
    "dark+crop": {"digua-tof-rgb/0001"},
}

#: views the careful person finds and tofcal does not (measured; the goal is none): a board
#: cut by the image edge inside a hot spot, which the person labels by hand and tofcal will
#: not place, because next to clipped pixels it cannot tell the board's margin from clipped
#: squares (placing it there put kinect2-alberttjc 0073 one row off). A view added here is a
#: regression; one that leaves is progress: update it.
KNOWN_SHORT = {
    "hot_inside+crop": {"kinect2-alberttjc/0073"},
    "hot_beside+crop": {"kinect2-alberttjc/0073", "digua-tof-rgb/0001"},
}


@pytest.fixture(scope="module")
def results():
    from tofcal.board import Board
    from tofcal.capture import read_image
    from tofcal.detect.checkerboard import detect_checkerboard

    out = []
    for name, stems in VIEWS.items():
        root = real_set(name)
        board = Board.parse(H.SETS[name][0])
        files = {p.stem: p for p in (root / H.SETS[name][1]).iterdir()}
        for stem in stems:
            im = read_image(files[stem])
            ref = detect_checkerboard(im, board, camera="ir")
            assert ref.found, (name, stem, ref.error)
            sigma_ref = H.grid_noise_px(ref.points_px, board.cols, board.rows)
            sigma0 = H.image_noise_dn(im)
            for cond in H.CONDITIONS:
                mv = H.make_view(im, ref.points_px, cond, seed=int(stem))
                d = detect_checkerboard(mv.image, board, camera="ir", partial="crop" in cond)
                bp, _ = H.careful_person(mv.image, board.pattern_size, partial="crop" in cond)
                out.append({"key": f"{name}/{stem}", "cond": cond, "view": mv, "det": d,
                            "tofcal": H.score(mv, d.points_px if d.found else None, d.ids if d.found else None),
                            "person": H.score(mv, bp), "sigma_ref": sigma_ref,
                            "ratio": H.noise_ratio(mv, sigma0)})
    return out


@pytest.mark.realdata
@pytest.mark.parametrize("cond", H.CONDITIONS)
def test_tofcal_finds_at_least_what_a_careful_person_finds(results, cond):
    rs = [r for r in results if r["cond"] == cond]
    t = {r["key"] for r in rs if r["tofcal"].found}
    p = {r["key"] for r in rs if r["person"].found}
    # per view, not only in number: every view the person finds, tofcal finds (but the
    # measured shortfalls, named)
    assert p - t == KNOWN_SHORT.get(cond, set()), \
        f"{cond}: the careful person finds {sorted(p - t)}, tofcal does not (tofcal {len(t)}, person {len(p)})"
    assert RECOVERED.get(cond, set()) <= t - p, (cond, sorted(t - p))


@pytest.mark.realdata
@pytest.mark.parametrize("cond", H.CONDITIONS)
def test_corner_error_within_the_reference_noise(results, cond):
    """Each found view's corners against the reference (the original's corners, shifted by a
    crop). The reference has per-axis noise sigma_ref (hard_images.grid_noise_px, from its own
    grid); the made view's corners have at most ratio x that (hard_images.noise_ratio: the
    injected read noise and quantisation, clipped or cut windows); the difference of the two,
    taken as independent (an upper bound: crops and hot spots keep the same pixel noise), has
    sigma_d = sigma_ref sqrt(1 + ratio^2) per axis, so a 2-D RMS over the corners of
    sqrt(2) sigma_d; 3x that is the bound per view."""
    rs = [r for r in results if r["cond"] == cond and r["tofcal"].found]
    bad = []
    for r in rs:
        bound = 3.0 * np.sqrt(2.0) * r["sigma_ref"] * np.sqrt(1.0 + r["ratio"] ** 2)
        if not r["tofcal"].rms_px <= bound:
            bad.append(f"{r['key']} {r['tofcal'].rms_px:.3f} > {bound:.3f} px")
    assert not bad, f"{cond}: " + "; ".join(bad)


@pytest.mark.realdata
def test_partial_views_have_the_reference_ids(results):
    """Every cut board tofcal returns (found or not by the score's coverage rule) is placed
    right: each corner within MATCH_PX of the reference corner of the same id, and it says
    it is partial. A wrong placement would be worse than none."""
    rs = [r for r in results if "crop" in r["cond"] and r["det"].found]
    assert rs, "no partial view detected at all"
    for r in rs:
        d, mv = r["det"], r["view"]
        assert d.quality.get("partial") and d.n_points < mv.ref_ids.size + 1, r["key"]
        ref = dict(zip(mv.ref_ids.tolist(), mv.ref_px))
        assert set(d.ids.tolist()) <= set(ref), (r["key"], r["cond"], sorted(set(d.ids.tolist()) - set(ref)))
        err = np.array([np.linalg.norm(p - ref[i]) for p, i in zip(d.points_px, d.ids)])
        assert err.max() <= H.MATCH_PX, (r["key"], r["cond"], float(err.max()))


@pytest.mark.realdata
def test_capture_check_warnings_agree_with_detection(results, tmp_path):
    """capture-check on the made views of the whole board (written as a capture set): no
    "IR too dark" warning on a view the detector finds, a not-found warning exactly where it
    does not find the board; saturated boards are said to be saturated."""
    import cv2

    from tofcal.board import Board
    from tofcal.check.run import run_check

    by_set: dict[str, list] = {}
    for r in results:
        if r["view"].whole:
            by_set.setdefault(r["key"].split("/")[0], []).append(r)
    for name, rs in by_set.items():
        root = tmp_path / name
        (root / "ir").mkdir(parents=True)
        stems = {}
        for i, r in enumerate(rs):
            stem = f"{i:03d}"
            cv2.imwrite(str(root / "ir" / f"{stem}.png"), r["view"].image)
            stems[stem] = r
        rep = run_check(root, Board.parse(H.SETS[name][0]), jobs=1, show_progress=False)
        for row in rep.rows:
            r = stems[row.view]
            what = f"{name} {r['key']} {r['cond']}"
            assert row.found["ir"] == r["det"].found, what
            if r["det"].found:
                assert not row.has("ir_dark"), (what, row.to_dict())
                assert not row.has("ir_not_found"), what
            else:
                assert row.has("ir_not_found"), what
            if r["cond"].startswith("hot") and r["det"].found:
                sat = row.figures["ir"]["saturated_board"]
                assert sat is not None and sat > 0, what


def test_partial_board_on_a_render_gets_the_true_ids():
    """A rendered 9x6 board in 320x240 IR (no noise), cut so that a third of it is out of
    the image: with partial=True the corners in view come back with the ids of the whole
    board; without it the board is not found. Error bound: the saddle fit's error on such
    noise-free renders is about 0.05 px (docs/detection.md, "Accuracy, measured"); 3x that
    per view, over the corners one spacing inside the cut, where the window is whole."""
    from test_checkerboard import BOARD, IR_CAM, look_pose, render, to_ir16

    from tofcal.detect.checkerboard import detect_checkerboard

    R, t = look_pose(BOARD, distance_mm=900.0, tilt_deg=(10.0, -15.0), roll_deg=5.0)
    img, true = render(BOARD, IR_CAM, R, t, ss=8, blur_px=0.5)
    ir = to_ir16(img)
    x_cut = int(true[:, 0].min() + 0.35 * np.ptp(true[:, 0]))
    cut = np.ascontiguousarray(ir[:, x_cut:])
    true_cut = true - [x_cut, 0.0]
    assert not detect_checkerboard(cut, BOARD, camera="ir").found
    d = detect_checkerboard(cut, BOARD, camera="ir", partial=True)
    assert d.found and d.quality.get("partial"), d.error
    inside = np.flatnonzero(true_cut[:, 0] >= -0.5)
    assert set(d.ids) <= set(inside.tolist()) and len(d.ids) >= 0.8 * len(inside), (d.ids, inside)
    err = np.linalg.norm(d.points_px - true_cut[d.ids], axis=1)
    sp = np.median(np.linalg.norm(np.diff(true.reshape(BOARD.rows, BOARD.cols, 2), axis=1), axis=2))
    deep = true_cut[d.ids, 0] >= sp
    assert np.sqrt(np.mean(err[deep] ** 2)) < 0.15, err
