"""Joint RGB-ToF solve on ideal synthetic inputs (tests/stereo_sim.py): true projections plus
Gaussian noise of known sigma and rendered board-plane depth with noise and a depth error.
The accuracy goals of issue 4 are asserted here on the solver alone."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stereo_sim import jacobian_error, make_ideal, random_pair_problem, rig_weights
from tofcal.board import Board
from tofcal.errors import SolveError
from tofcal.geometry import rotation_angle_deg
from tofcal.solve import _rig_problem as P
from tofcal.depth_model import get_model, max_abs_error
from tofcal.solve.rig import plane_alignment
from tofcal.solve.stereo import calibrate_stereo, results_dict

BOARD = Board.parse("checkerboard:9x6:40")
SIZES = dict(rgb_size=(1280, 960), tof_size=(320, 240))


def _errors(res, rig) -> dict[str, float]:
    m = get_model("scale_offset")
    return {
        "t_mm": float(np.linalg.norm(res.t_rgb_tof_mm - rig.t_rgb_tof_mm)),
        "r_deg": rotation_angle_deg(res.R_rgb_tof, rig.R_rgb_tof),
        "tof_f_pct": 100 * max(abs(res.tof.fx / rig.tof.fx - 1), abs(res.tof.fy / rig.tof.fy - 1)),
        "tof_pp_px": float(np.hypot(res.tof.cx - rig.tof.cx, res.tof.cy - rig.tof.cy)),
        "rgb_f_pct": 100 * max(abs(res.rgb.fx / rig.rgb.fx - 1), abs(res.rgb.fy / rig.rgb.fy - 1)),
        "depth_mm": (max_abs_error(res.depth_model, res.depth_params, m, rig.depth_params)
                     if res.info["use_depth"] else float("nan")),
    }


@pytest.fixture(scope="module")
def ideal20():
    views, rig = make_ideal(BOARD, n_views=20, seed=0)
    with_depth = calibrate_stereo(views, BOARD, **SIZES)
    no_depth = calibrate_stereo(views, BOARD, **SIZES, use_depth=False)
    return views, rig, with_depth, no_depth


@pytest.mark.parametrize("kind", ["z", "radial"])
@pytest.mark.parametrize("model_name", ["scale_offset", "scale_offset_quadratic"])
def test_jacobian_matches_central_differences(kind, model_name):
    model = get_model(model_name)
    st, data, lay, _ = random_pair_problem(3, kind, model, np.r_[1.01, 12.0, 0.5][:model.n_params])
    w = rig_weights({"rgb": 2.0, "tof": 3.0, "depth": 0.5})
    assert jacobian_error(P, st, data, lay, w) < 1e-5


def test_ideal_inputs_meet_the_accuracy_goals(ideal20):
    _, rig, res, _ = ideal20
    e = _errors(res, rig)
    assert e["t_mm"] <= 0.5, e
    assert e["r_deg"] <= 0.05, e
    assert e["tof_f_pct"] <= 0.1, e
    assert e["tof_pp_px"] <= 0.1, e
    assert e["rgb_f_pct"] <= 0.03, e
    assert e["depth_mm"] <= 1.0, e
    # the noise the simulator injected is what the solve estimated (weights = 1 / sigma)
    assert res.sigmas["rgb"] == pytest.approx(0.02, rel=0.1)
    assert res.sigmas["tof"] == pytest.approx(0.12, rel=0.1)
    assert res.sigmas["depth"] == pytest.approx(3.0, rel=0.1)
    lo, hi = res.valid_range_mm
    assert 450 < lo < 700 and 1000 < hi < 1400


def test_depth_residuals_pay_for_themselves(ideal20):
    """The information argument, seed-free: predicted errors with depth vs --no-depth."""
    _, rig, res, nod = ideal20
    pp = lambda r: np.hypot(r.std["tof"]["cx"], r.std["tof"]["cy"])  # noqa: E731
    rot = lambda r: np.linalg.norm(r.std["rotation_rad"])  # noqa: E731
    assert pp(res) <= 0.5 * pp(nod)
    assert rot(res) <= 0.5 * rot(nod)
    assert not nod.info["use_depth"] and nod.valid_range_mm is None
    assert np.all(nod.std["depth"] == 0)


def test_results_dict_is_valid_stereo_results(ideal20):
    from tofcal.formats.results import validate

    views, _, res, _ = ideal20
    d = results_dict(res, BOARD, all_views=[v.view for v in views])
    validate(d)
    assert d["kind"] == "stereo" and set(d["cameras"]) == {"rgb", "tof"}
    assert len(d["views"]) == 20 and len(d["cameras"]["tof"]["per_view"]) == 20
    assert d["depth_model"]["kind"] == "scale_offset" and d["depth_model"]["std"]["scale"] > 0
    assert d["solve"]["weights"]["depth"] == pytest.approx(1 / res.sigmas["depth"])
    json.dumps(d, default=float)


def test_radial_depth_is_handled_explicitly():
    views, rig = make_ideal(BOARD, n_views=10, seed=5, depth_kind="radial")
    res = calibrate_stereo(views, BOARD, **SIZES, depth_kind="radial", fix_rgb_intrinsics=True,
                           rgb_init=rig.rgb)
    assert _errors(res, rig)["depth_mm"] < 2.0
    wrong = calibrate_stereo(views, BOARD, **SIZES, depth_kind="z", fix_rgb_intrinsics=True, rgb_init=rig.rgb)
    assert wrong.sigmas["depth"] > 2 * res.sigmas["depth"]  # z on radial data does not fit


def test_depth_only_tof_mode_without_ir():
    views, rig = make_ideal(BOARD, n_views=10, seed=7, with_ir=False)
    res = calibrate_stereo(views, BOARD, **SIZES, tof_init=rig.tof)
    e = _errors(res, rig)
    assert res.info["depth_only_tof"]
    assert e["t_mm"] < 3.0 and e["r_deg"] < 0.1 and e["depth_mm"] < 3.0, e
    with pytest.raises(SolveError, match="needs the ToF intrinsics"):
        calibrate_stereo(views, BOARD, **SIZES)


def test_no_depth_maps_is_reprojection_stereo():
    views, rig = make_ideal(BOARD, n_views=8, seed=2, with_depth=False)
    views[0].rgb_ids = views[0].rgb_px = None  # seen by the ToF only: pose from the IR
    views[1].tof_ids = views[1].tof_px = None  # seen by the RGB only
    res = calibrate_stereo(views, BOARD, **SIZES)
    assert not res.info["use_depth"]
    assert _errors(res, rig)["t_mm"] < 1.5
    assert "0000" in res.residuals["tof"] and "0000" not in res.residuals["rgb"]
    assert "0001" in res.residuals["rgb"] and "0001" not in res.residuals["tof"]
    R0, t0 = rig.poses[0]
    assert rotation_angle_deg(res.R_rgb_board[0], R0) < 0.1 and np.linalg.norm(res.t_rgb_board_mm[0] - t0) < 2


def test_standard_errors_are_honest_on_ideal_inputs():
    """Over seeds, the errors divided by the predicted standard errors have RMS ~ 1."""
    z = []
    for seed in range(6):
        views, rig = make_ideal(BOARD, n_views=8, seed=100 + seed, with_depth=False)
        res = calibrate_stereo(views, BOARD, **SIZES)
        z.extend((res.t_rgb_tof_mm - rig.t_rgb_tof_mm) / res.std["t_mm"])
        z.append((res.tof.fx - rig.tof.fx) / res.std["tof"]["fx"])
        z.append((res.tof.cx - rig.tof.cx) / res.std["tof"]["cx"])
    ratio = float(np.sqrt(np.mean(np.square(z))))
    assert 0.6 < ratio < 1.5, ratio


def test_too_few_views_names_them():
    views, _ = make_ideal(BOARD, n_views=4, seed=1, with_depth=False)
    for v in views[1:3]:
        v.rgb_ids = v.rgb_ids[:3]
        v.rgb_px = v.rgb_px[:3]
        v.tof_ids = v.tof_ids[:3]
        v.tof_px = v.tof_px[:3]
    with pytest.raises(SolveError, match=r"only 2 usable views.*0001.*0002"):
        calibrate_stereo(views, BOARD, **SIZES)


def test_no_convergence_is_a_solve_error_with_the_last_cost():
    views, _ = make_ideal(BOARD, n_views=5, seed=9, with_depth=False)
    with pytest.raises(SolveError, match=r"did not converge.*last cost"):
        calibrate_stereo(views, BOARD, **SIZES, max_iterations=1)


def test_parallel_planes_are_degenerate_for_plane_alignment():
    n = np.tile([0.0, 0.0, -1.0], (5, 1)) + np.random.default_rng(0).normal(0, 1e-3, (5, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    with pytest.raises(SolveError, match="parallel"):
        plane_alignment(n, np.full(5, 800.0), n, np.full(5, 800.0))


def test_plane_alignment_recovers_a_transform():
    from tofcal.geometry import R_from_rvec

    rng = np.random.default_rng(4)
    R = R_from_rvec([0.02, -0.01, 0.03])
    t = np.array([40.0, -2.0, 3.0])
    n_t = rng.normal(size=(6, 3)) * 0.4 + [0, 0, -1]
    n_t /= np.linalg.norm(n_t, axis=1, keepdims=True)
    d_t = rng.uniform(600, 1000, 6)
    n_r = n_t @ R.T
    d_r = d_t + n_r @ t
    R2, t2 = plane_alignment(n_r, d_r, n_t, d_t)
    assert np.allclose(R2, R, atol=1e-9) and np.allclose(t2, t, atol=1e-6)


def _cli_set(tmp_path, views):
    """A capture set of blank images with depth maps, and detections.json for ``views``."""
    import cv2

    from tofcal.detect import Detection
    from tofcal.detect.stage import DetectionSet

    root = tmp_path / "set"
    for sub in ("rgb", "ir", "depth"):
        (root / sub).mkdir(parents=True)
    dets = []
    for v in views:
        cv2.imwrite(str(root / "rgb" / f"{v.view}.png"), np.zeros((960, 1280), np.uint8))
        cv2.imwrite(str(root / "ir" / f"{v.view}.png"), np.zeros((240, 320), np.uint16))
        cv2.imwrite(str(root / "depth" / f"{v.view}.png"), np.clip(np.round(v.depth_mm), 0, 65535).astype(np.uint16))
        dets.append(Detection(v.view, "rgb", True, (1280, 960), v.rgb_ids, v.rgb_px))
        dets.append(Detection(v.view, "ir", True, (320, 240), v.tof_ids, v.tof_px))
    (root / "rig.toml").write_text('board = "checkerboard:9x6:40"\n[depth]\nunit_mm = 1.0\nkind = "z"\n')
    DetectionSet(board=BOARD, detections=dets).save(tmp_path / "det.json")
    return root, tmp_path / "det.json"


def test_cli_writes_calib_json(tmp_path, ideal20, run_cli):
    """`tofcal calibrate stereo` on a capture set with reused detections (no images detected)."""
    views, _, _, _ = ideal20
    root, _ = _cli_set(tmp_path, views[:8])
    out = tmp_path / "calib.json"
    args = ["calibrate", "stereo", str(root), "-o", str(out), "--detections", str(tmp_path / "det.json"),
            "--exclude", "0007"]
    code, stdout, stderr = run_cli(*args)
    assert code == 0, stderr
    assert "t_rgb_tof (mm)" in stdout and "Wrote" in stderr
    d = json.loads(out.read_text())
    assert d["kind"] == "stereo" and d["depth_kind"] == "z"
    assert "0007" not in [v["view"] for v in d["views"]]
    assert d["provenance"]["options"]["exclude"] == ["0007"]
    assert abs(d["extrinsics"]["tof_to_rgb"]["t_mm"][0] - (-52.0)) < 2.0
    code, _, stderr = run_cli(*args)
    assert code == 1 and "already exists" in stderr
    code, _, stderr = run_cli(*args, "--force", "--no-depth", "--weights", "rgb=50")
    assert code == 0, stderr
    d3 = json.loads(out.read_text())
    assert d3["solve"]["weights"]["rgb"] == 50 and not d3["depth_model"]["estimated"]
    # what a calibration without depth residuals cannot know is absent, not null or 0 +- 0
    assert "std" not in d3["depth_model"] and "valid_range_mm" not in d3["depth_model"]
    assert "depth_residual_mm" not in d3["stereo"]
    code, stdout, _ = run_cli("report", str(out))
    assert code == 0 and "not estimated (calibrated without depth residuals)" in stdout
    code, _, stderr = run_cli(*args, "--force", "--weights", "rgb=x")
    assert code == 2 and "--weights" in stderr


def test_cli_priors_one_file_per_camera(tmp_path, ideal20, run_cli):
    """--prior is repeatable; --fix-intrinsics holds every camera with a prior and warns about
    one without; a camera given by two files is a usage error."""
    from tofcal.formats.results import new_results

    views, rig, _, _ = ideal20
    root, det = _cli_set(tmp_path, views[:8])
    rgb_prior = rig.rgb.with_(fx=rig.rgb.fx + 3.0)  # off the truth, so holding it shows
    files = {}
    for name, cam in (("rgb", rgb_prior), ("tof", rig.tof)):
        d = new_results("single")
        d["cameras"] = {name: cam.to_dict()}
        files[name] = tmp_path / f"{name}.json"
        files[name].write_text(json.dumps(d))
    base = ["calibrate", "stereo", str(root), "--detections", str(det), "--fix-intrinsics"]
    code, _, err = run_cli(*base, "-o", str(tmp_path / "a.json"), "--prior", str(files["rgb"]),
                           "--prior", str(files["tof"]))
    assert code == 0, err
    a = json.loads((tmp_path / "a.json").read_text())
    assert a["cameras"]["rgb"]["K"][0][0] == pytest.approx(rgb_prior.fx, abs=1e-9)
    assert a["cameras"]["tof"]["K"][0][0] == pytest.approx(rig.tof.fx, abs=1e-9)
    assert a["provenance"]["options"]["prior"] == [str(files["rgb"]), str(files["tof"])]
    code, _, err = run_cli(*base, "-o", str(tmp_path / "b.json"), "--prior", f"tof={files['tof']}")
    assert code == 0, err
    assert "no prior for the rgb camera; its intrinsics are estimated" in err
    b = json.loads((tmp_path / "b.json").read_text())
    assert b["cameras"]["tof"]["K"][0][0] == pytest.approx(rig.tof.fx, abs=1e-9)
    assert b["cameras"]["rgb"]["K"][0][0] != pytest.approx(rgb_prior.fx, abs=0.5)  # estimated
    code, _, err = run_cli(*base, "-o", str(tmp_path / "c.json"), "--prior", str(files["tof"]),
                           "--prior", f"tof={files['tof']}")
    assert code == 2 and "camera 'tof' is in both" in err and not (tmp_path / "c.json").exists()


def test_leverages_in_chunks_equal_the_whole_product():
    """The chunked hat diagonal is exactly diag(J A^-1 J^T) (it only bounds the memory)."""
    import scipy.sparse as sp

    from tofcal.solve.rig import leverages_dense as _leverages

    J = sp.random(900, 40, density=0.2, random_state=4, format="csr") + sp.eye(900, 40, format="csr")
    Ainv = np.linalg.inv((J.T @ J).toarray())
    full = np.einsum("ij,ij->i", J.toarray() @ Ainv, J.toarray())
    np.testing.assert_allclose(_leverages(J, Ainv, chunk_rows=128), full, rtol=1e-10, atol=1e-12)
    assert abs(full.sum() - 40) < 1e-8  # trace of the hat matrix = number of parameters


@pytest.mark.parametrize("spec", ["checkerboard:9x6:40", "checkerboard:7x7:40"])
def test_ir_grids_labelled_rotated_against_rgb_are_relabelled(spec):
    """A board near the canonical-order limit can get its IR grid labelled a half (square:
    quarter) turn off the RGB one; only the right labelling gives one camera-to-camera
    rotation in every view, so it is found and undone and the solve still meets the goals."""
    from tofcal.solve.rig import rotated_ids as _rotated_ids
    from tofcal.solve.stereo import reconcile_ir_order

    board = Board.parse(spec)
    views, rig = make_ideal(board, n_views=12, seed=3)
    truth = [dict(zip(v.tof_ids.tolist(), map(tuple, v.tof_px))) for v in views]
    from tofcal.solve.rig import init_intrinsics as _init_intrinsics

    obj = board.object_points()
    # per-camera intrinsics from a first single calibration: the IR labelling does not change them
    rough = tuple(_init_intrinsics([obj[getattr(v, f"{c}_ids")] for v in views],
                                   [getattr(v, f"{c}_px") for v in views], SIZES[f"{c}_size"], lens_model="opencv5",
                                   fix_k3=False, fix_tangential=False, name=c) for c in ("rgb", "tof"))
    assert reconcile_ir_order(views, board, *rough) == []  # consistent labels are left alone
    # a majority of the views turned: still undone (the rig rotation, not a vote, decides)
    turns = {i: (1 if board.cols == board.rows and i % 4 == 2 else 2) for i in range(0, 12, 2)}
    turns.update({1: 2, 3: 2})
    for i, t in turns.items():
        ids = _rotated_ids(views[i].tof_ids, board.cols, board.rows, t)
        o = np.argsort(ids)
        views[i].tof_ids, views[i].tof_px = ids[o], views[i].tof_px[o]
    msgs = reconcile_ir_order(views, board, *rough)
    assert len(msgs) == len(turns) and all("IR corner ids relabelled" in m for m in msgs)
    for v, tr in zip(views, truth):
        assert dict(zip(v.tof_ids.tolist(), map(tuple, v.tof_px))) == tr, v.view
    # calibrate_stereo does it itself, with the intrinsics it starts from
    views, rig = make_ideal(board, n_views=12, seed=3)
    for i, t in turns.items():
        ids = _rotated_ids(views[i].tof_ids, board.cols, board.rows, t)
        o = np.argsort(ids)
        views[i].tof_ids, views[i].tof_px = ids[o], views[i].tof_px[o]
    res = calibrate_stereo(views, board, **SIZES)
    assert sum("IR corner ids relabelled" in w for w in res.warnings) == len(turns)
    e = _errors(res, rig)
    assert e["t_mm"] < 0.5 and e["r_deg"] < 0.05, e


def test_corner_outliers_are_rejected_and_reported():
    """Two RGB corners 3 px off in one view, one IR corner 2 px off in another: dropped
    (each beyond 5 sigma of its view's noise), named in the warnings and the per-view rows,
    and the extrinsics stay at the goals; clean views lose nothing."""
    views, rig = make_ideal(BOARD, n_views=12, seed=5)
    views[3].rgb_px = views[3].rgb_px.copy()
    views[3].rgb_px[[10, 30]] += [3.0, -2.0]
    views[7].tof_px = views[7].tof_px.copy()
    views[7].tof_px[5] += [0.0, 2.0]
    res = calibrate_stereo(views, BOARD, **SIZES)
    assert res.info["rejected_points"] == {"rgb": {views[3].view: 2}, "tof": {views[7].view: 1}}
    assert any("rejected 2 RGB corner observations" in w for w in res.warnings), res.warnings
    assert len(res.residuals["rgb"][views[3].view]) == BOARD.n_points - 2
    e = _errors(res, rig)
    assert e["t_mm"] < 0.5 and e["r_deg"] < 0.05, e
    d = results_dict(res, BOARD)
    rows = {p["view"]: p for p in d["cameras"]["rgb"]["per_view"]}
    assert rows[views[3].view]["n_rejected"] == 2 and "n_rejected" not in rows[views[4].view]
