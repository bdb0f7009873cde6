"""Per-shot refinement of a floating (OIS) camera (`tofcal refine`, tofcal.refine) against the truth
of `tofcal synth --scene --rig phone --ois`.

The phone at a fifth of its size (main 800x600, fisheye ultra-wide 400x300, ToF 128x96), two
seeded OIS shots: principal point moved up to +-4 px (+-20 px at 4000 px wide), focal +-0.5 %,
k1 +-0.01, tilt up to +-0.3 deg.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tofcal.synth import SynthConfig
from tofcal.synth_rigs import RigSynthConfig

# supersampling 2 x 2 (colour) and 4 x 4 (ToF) instead of 4 x 4 and 8 x 8: a quarter of the rendering
CFG = RigSynthConfig("phone", scale=0.2, synth=SynthConfig(n_views=2, seed=11, supersample=2, tof_supersample=4))


@pytest.fixture(scope="module")
def ois_set(tmp_path_factory):
    from tofcal.synth_scene import OisSpec, synthesize_scene

    out = tmp_path_factory.mktemp("ois")
    truth = synthesize_scene(CFG, out, ois=OisSpec())
    return truth, out


def _shot_inputs(root, stem):
    from tofcal.capture import read_depth, read_image

    return (read_image(root / "main" / f"{stem}.png"), read_image(root / "wide" / f"{stem}.png"),
            read_depth(root / "depth" / f"{stem}.png"), read_image(root / "ir" / f"{stem}.png"))


@pytest.fixture(scope="module")
def refined(ois_set):
    from tofcal.formats.results import read_results
    from tofcal.refine.shot import refine_shot

    _, root = ois_set
    calib = read_results(root / "calib.json")
    out = {}
    for stem in ("0000", "0001"):
        main, wide, depth, amp = _shot_inputs(root, stem)
        out[stem] = refine_shot(calib, main, wide, depth, amplitude=amp)
    return out


def _projection_errors(res, shot_truth, root, stem):
    """|refined - true| projection (px) of true 3-D points over the image, for (refined,
    offline, pose-only PnP): the main camera's pixel grid (every 7th pixel) back-projected with
    the true depth through the true shot camera, in the reference frame."""
    from tofcal.camera import CameraModel
    from tofcal.geometry import pixel_grid, undistort_pixels

    m = CameraModel.from_dict(shot_truth, name="main")
    R, t = np.array(shot_truth["extrinsics"]["R"]), np.array(shot_truth["extrinsics"]["t_mm"])
    z = np.load(root / "truth" / "main" / f"{stem}.npy").astype(float)
    px = pixel_grid(m.width, m.height)[::7]
    xy = undistort_pixels(px, m)
    X_ref = (np.column_stack([xy, np.ones(len(xy))]) * z.ravel()[::7][:, None]) @ R.T + t

    def err(model, R_ref_cam, t_ref_cam):
        return np.linalg.norm(model.project((X_ref - t_ref_cam) @ R_ref_cam) - px, axis=1)

    return (err(res.model, res.R_ref_cam, res.t_ref_cam_mm),
            err(res.offline, res.R_ref_cam_offline, res.t_ref_cam_offline_mm),
            err(res.offline, res.pnp_R_ref_cam, res.pnp_t_ref_cam_mm))


def test_synth_ois_truth_and_offline_calibration(ois_set):
    from tofcal.formats.results import read_results, rig_view

    truth, root = ois_set
    calib = read_results(root / "calib.json")
    assert calib["kind"] == "rig" and rig_view(calib)["cameras"]["main"]["K"] == truth["cameras"]["main"]["K"]
    for v in truth["views"]:
        shot = json.loads((root / "truth" / "ois" / f"{v['view']}.json").read_text())
        assert shot == v["ois"]
        mv = shot["moved"]
        assert abs(mv["d_cx_px"]) <= 4 and abs(mv["d_cy_px"]) <= 4 and abs(mv["focal_rel"]) <= 0.005
        assert abs(mv["d_k1"]) <= 0.01 and max(map(abs, mv["tilt_rvec_deg"])) <= 0.3
        off = truth["cameras"]["main"]
        assert shot["K"][0][2] == pytest.approx(off["K"][0][2] + mv["d_cx_px"])
        assert shot["K"] != off["K"]


def test_refined_shot_against_truth(ois_set, refined):
    """The issue's goals per shot, at this size. The flow noise here is ~0.15 px (refine reports it as
    stats.flow_noise_px) and its errors are correlated over a 24 px DIS patch (~9 ToF points): the
    reported standard errors, inflated for that, are ~0.12 px for fx (0.02 %), 0.12-0.14 px for cx,
    cy and 0.014 deg for the tilt (measured on these two shots). So the focal goal (0.05 %), the
    principal point goal (0.3 px, 2 standard errors) and the projection goal (0.3 px, p99 over the
    image) and the 5x ratios are asserted as they are. The rotation goal (0.01 deg) is at 0.7
    standard errors of a 128x96 ToF's data: it is asserted as the goal or, where a shot misses it,
    within 3 reported standard errors; and the standard error itself below 0.025 deg: with p1 p2
    free (the old prior of 5e-4) the tilt traded with them and the principal point and its standard
    error was 0.041-0.042 deg on these shots (0.34-0.36 px for cx). The bench (bench/refine.py,
    docs/refine.md) measures the rest: errors / reported standard errors RMS ~1 over shots."""
    from tofcal.camera import CameraModel
    from tofcal.geometry import rotation_angle_deg

    truth, root = ois_set
    for v in truth["views"]:
        stem, shot = v["view"], v["ois"]
        res = refined[stem]
        m = CameraModel.from_dict(shot)
        assert res.inliers >= 1000 and res.flow_method == "dis"
        for n in res.held:  # held parameters (the shot does not determine them) keep the offline value
            j = ("k1", "k2", "p1", "p2", "k3").index(n)
            assert res.model.dist[j] == res.offline.dist[j] and any(n in w for w in res.warnings)
        assert {"p1", "p2"} <= set(res.held)  # by their prior: the offline values
        for k in ("cx", "cy"):
            err = abs(getattr(res.model, k) - getattr(m, k))
            assert err < 0.3, (stem, k, err, res.std[k])
        assert abs(res.model.fx / m.fx - 1) < 5e-4 and abs(res.model.fy / m.fy - 1) < 5e-4
        rot = rotation_angle_deg(res.R_ref_cam, np.array(shot["extrinsics"]["R"]))
        sigma_rot = float(np.linalg.norm(res.std["rvec_deg"]))
        assert rot < max(0.01, 3 * sigma_rot) and sigma_rot < 0.025, (stem, rot, sigma_rot)
        e_ref, e_off, e_pnp = _projection_errors(res, shot, root, stem)
        rms = {k: float(np.sqrt(np.mean(e ** 2))) for k, e in (("refined", e_ref), ("offline", e_off), ("pnp", e_pnp))}
        assert np.percentile(e_ref, 99) < 0.3, (stem, np.percentile(e_ref, 99), e_ref.max())
        assert rms["refined"] * 5 <= rms["offline"] and rms["refined"] * 5 <= rms["pnp"], (stem, rms)
        # the shot's calibration: a valid results file, main refined and still the reference
        from tofcal.formats.results import read_results, rig_view, validate

        d = validate(res.calibration(read_results(root / "calib.json")), "shot")
        rv = rig_view(d)
        assert rv["reference"] == "main" and d["cameras"]["main"]["K"] == res.model.K.tolist()
        assert d["refine"]["inliers"] == res.inliers and d["refine"]["flow_method"] == "dis"
        # the ToF and wide poses re-expressed in the shot's main frame
        R_wide = np.array(rv["cameras"]["wide"]["extrinsics"]["R"])
        R_true = np.array(shot["extrinsics"]["R"]).T @ np.array(truth["cameras"]["wide"]["extrinsics"]["R"])
        assert rotation_angle_deg(R_wide, R_true) < max(0.01, 3 * sigma_rot)


def _render_shot(root, stem, scene, cfg=CFG):
    """One shot of ``scene`` by every camera of the phone rig (the renderer of synth --scene)."""
    from tofcal.rig import DepthModel
    from tofcal.synth import _write_png, hot_pixels
    from tofcal.synth_scene import render_scene_color, render_scene_tof

    cams, _ = cfg.cameras()
    s = cfg.synth
    dm = DepthModel(scale=s.depth_scale, offset_mm=s.depth_offset_mm)
    for i, (name, cam) in enumerate(cams.items()):
        rng = np.random.default_rng([s.seed, 50 + i, int(stem)])
        if cam.kind == "color":
            _write_png(root / name / f"{stem}.png", render_scene_color(cam.model, cam.R_ref_cam, cam.t_ref_cam_mm,
                                                                       scene, s, rng))
        else:
            ir, depth = render_scene_tof(cam.model, cam.R_ref_cam, cam.t_ref_cam_mm, scene, s, rng,
                                         hot_pixels(s, size=cam.model.image_size), depth_model=dm)
            _write_png(root / "ir" / f"{stem}.png", ir)
            _write_png(root / "depth" / f"{stem}.png", depth)


@pytest.fixture(scope="module")
def bad_shots(ois_set, tmp_path_factory):
    """0010: a textured flat wall filling the view; 0011: planes and a box, all untextured."""
    from tofcal.synth_scene import WALL, Material, Primitive, Scene

    _, src = ois_set
    root = tmp_path_factory.mktemp("bad")
    shutil.copy(src / "rig.toml", root / "rig.toml")
    wall = Primitive("wall", np.array([0.0, 0.0, 1400.0]), np.eye(3), (np.inf, np.inf), WALL)
    _render_shot(root, "0010", Scene((wall,)))
    plain = Material("plain", (0.5, 0.5, 0.5), 0.9, 0.0)
    _render_shot(root, "0011", Scene((Primitive("wall", np.array([0.0, 0.0, 2000.0]), np.eye(3), (np.inf, np.inf), plain),
                                      Primitive("box", np.array([60.0, 40.0, 1100.0]), np.eye(3), (150.0, 120.0, 150.0),
                                                plain))))
    return root


def test_refuses_flat_wall_and_textureless_shots(ois_set, bad_shots):
    from tofcal.formats.results import read_results
    from tofcal.refine.shot import RefineError, refine_shot

    _, root = ois_set
    calib = read_results(root / "calib.json")
    for stem, reason, words in (("0010", "flat", "flat scene"), ("0011", "texture", "no texture")):
        main, wide, depth, amp = _shot_inputs(bad_shots, stem)
        with pytest.raises(RefineError, match=words) as e:
            refine_shot(calib, main, wide, depth, amplitude=amp)
        assert e.value.reason == reason


def test_tangential_prior_from_the_offline_standard_errors(ois_set):
    """p1, p2 are held about the offline values by a prior whose sigma is the offline calibration's
    own standard error when it has one (else RefineOptions.prior_dist's 2e-5); k2, k3 keep theirs."""
    import copy

    from tofcal.errors import InputError
    from tofcal.formats.results import read_results
    from tofcal.refine.shot import RefineOptions, _offline_priors

    _, root = ois_set
    calib = read_results(root / "calib.json")
    opts = RefineOptions()
    assert _offline_priors(calib, "main", opts) is opts  # the synthetic offline calibration has no std
    with_std = copy.deepcopy(calib)
    with_std["cameras"]["main"]["std"] = {"fx": 0.1, "dist": [1e-3, 4e-3, 3e-5, 0.0, 1e-2]}
    pri = dict(_offline_priors(with_std, "main", opts).prior_dist)
    # p1 from the offline std; p2's offline std is 0 (held in that solve): the default stands
    assert pri == {"k2": 0.02, "p1": 3e-5, "p2": 2e-5, "k3": 0.05}
    pri = dict(_offline_priors(with_std, "main", RefineOptions(prior_from_offline=("p1", "k2"))).prior_dist)
    assert pri["k2"] == 4e-3 and pri["p1"] == 3e-5 and pri["k3"] == 0.05
    with pytest.raises(InputError, match="prior_from_offline names 'k1'"):
        RefineOptions(prior_from_offline=("k1",))
    with pytest.raises(InputError, match="positive sigmas"):
        RefineOptions(prior_dist=(("p1", 0.0),))
    with pytest.raises(InputError, match="texture_window_px must be at least 3"):
        RefineOptions(texture_window_px=1)


def test_bad_inputs_name_the_problem(ois_set):
    from tofcal.errors import InputError
    from tofcal.formats.results import read_results
    from tofcal.refine.shot import refine_shot

    _, root = ois_set
    calib = read_results(root / "calib.json")
    main, wide, depth, amp = _shot_inputs(root, "0000")
    with pytest.raises(InputError, match="no camera 'tele'"):
        refine_shot(calib, main, wide, depth, camera="tele")
    with pytest.raises(InputError, match="wide image is 400x200 px"):
        refine_shot(calib, main, wide[:200], depth)
    with pytest.raises(InputError, match="depth map is 64x96"):
        refine_shot(calib, main, wide, depth[:, :64])


def test_cli_refine(ois_set, bad_shots, run_cli, tmp_path):
    """A set of one good shot and one flat wall: the good shot's calibration is written, the flat
    one refused (exit 3); usage and input errors are one line with their exit codes."""
    _, root = ois_set
    shots = tmp_path / "shots"
    shutil.copytree(bad_shots, shots)
    for sub in ("main", "wide", "ir", "depth"):
        shutil.copy(root / sub / "0000.png", shots / sub / "0000.png")
        (shots / sub / "0011.png").unlink()
    out = tmp_path / "out"
    code, stdout, stderr = run_cli("refine", root / "calib.json", shots, "-o", out, "--jobs", "2")
    assert code == 3, stderr
    assert "refused 0010: refine: flat scene" in stderr and "Wrote" in stderr
    assert "0000" in stdout and "refused (flat)" in stdout
    from tofcal.formats.results import read_results

    d = read_results(out / "0000.json")
    assert set(d["refine"]) >= {"inliers", "residual_px", "flow_method", "warnings"}
    assert not (out / "0010.json").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert [s["status"] for s in summary["shots"]] == ["refined", "refused"]
    assert summary["shots"][1]["reason"] == "flat"
    code, _, stderr = run_cli("refine", root / "calib.json", shots, "-o", out, "--flow", "magic")
    assert code == 2 and "--flow 'magic'" in stderr
    code, _, stderr = run_cli("refine", root / "calib.json", shots, "-o", out, "--camera", "tele")
    assert code == 1 and "no camera 'tele'" in stderr and "Traceback" not in stderr


def _truth_calibration(calib, shot):
    """``calib`` with main replaced by the shot's true camera, main still the reference."""
    from tofcal.formats.results import rig_view

    rv = rig_view(calib)
    R_shot = np.array(shot["extrinsics"]["R"])  # t = 0: the tilt is about the optical centre
    cams = {}
    for n, c in rv["cameras"].items():
        c = dict(c)
        if n == "main":
            c.update({k: shot[k] for k in ("K", "dist", "image_size", "lens_model")})
        else:
            e = dict(c["extrinsics"])
            e["R"] = (R_shot.T @ np.array(e["R"])).tolist()
            e["t_mm"] = (R_shot.T @ np.array(e["t_mm"])).tolist()
            e.pop("rvec", None)
            c["extrinsics"] = e
        cams[n] = c
    return {**calib, "kind": "rig", "cameras": cams}


def test_register_with_the_shot_calibration(ois_set, refined):
    """What fuse and register gain: the ToF depth registered into the OIS shot with its refined
    calibration is as close to the shot's true main depth as with the true shot camera (median
    absolute error within 3 %, the ToF noise dominating both) and no worse than with the offline
    calibration (1.5-5 px off at these shots, which moves every registered pixel by as much)."""
    from tofcal.capture import read_depth
    from tofcal.depth.register import register_depth
    from tofcal.formats.results import read_results

    truth, root = ois_set
    calib = read_results(root / "calib.json")
    for v in truth["views"]:
        stem = v["view"]
        depth = read_depth(root / "depth" / f"{stem}.png")
        z = np.load(root / "truth" / "main" / f"{stem}.npy").astype(float)
        med = {}
        for name, cal in (("offline", calib), ("shot", refined[stem].calibration(calib)),
                          ("truth", _truth_calibration(calib, v["ois"]))):
            d = register_depth(cal, depth, to="main").depth_mm
            ok = np.isfinite(d)
            med[name] = float(np.median(np.abs(d[ok] - z[ok])))
        assert med["shot"] <= med["offline"] and med["shot"] <= 1.03 * med["truth"], (stem, med)


def test_flow_recovers_a_known_shift_and_samples_many_points():
    """DIS on a textured image moved by a known sub-pixel shift; exact bilinear sampling of a
    field at many points (more than cv2.remap takes on one side, 32767)."""
    import cv2

    from tofcal.refine.flow import dense_flow, sample

    rng = np.random.default_rng(3)
    a = cv2.GaussianBlur(rng.uniform(0, 255, (160, 200)).astype(np.float32), (0, 0), 1.5)
    a = cv2.normalize(a, None, 0, 255, cv2.NORM_MINMAX)
    shift = (2.3, -1.7)
    b = cv2.warpAffine(a, np.array([[1, 0, shift[0]], [0, 1, shift[1]]], np.float32), (200, 160),
                       flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    f = dense_flow(a, b, patch_px=12)[20:-20, 20:-20]
    # cubic resampling of a blurred texture: the flow is the shift to well under 0.1 px
    assert np.allclose(np.median(f.reshape(-1, 2), axis=0), shift, atol=0.05)
    uv = rng.uniform(0, [199, 159], (40000, 2))
    s = sample(np.dstack([a, a]), uv)
    x0, y0 = np.floor(uv).astype(int).T
    fx, fy = uv[:, 0] - x0, uv[:, 1] - y0
    x1, y1 = np.minimum(x0 + 1, 199), np.minimum(y0 + 1, 159)
    ref = (a[y0, x0] * (1 - fx) * (1 - fy) + a[y0, x1] * fx * (1 - fy) + a[y1, x0] * (1 - fx) * fy
           + a[y1, x1] * fx * fy)
    assert s.shape == (40000, 2) and np.allclose(s[:, 0], ref, atol=1e-9) and np.allclose(s[:, 1], ref, atol=1e-9)


def test_fuse_set_refines_each_shot(ois_set, tmp_path):
    """fuse with FuseJobOptions.refine: each view's main camera is refined first and the view fused
    with that shot's calibration (the registered stage only: what the calibration changes). One
    shot (0001) copied into its own set."""
    from tofcal.depth.fuse import FuseJobOptions, FuseOptions, fuse_set
    from tofcal.refine.job import RefineJobOptions

    _, src = ois_set
    root = tmp_path / "one"
    for rel in ("rig.toml", "calib.json", "truth/main/0001.npy", "main/0001.png", "wide/0001.png", "ir/0001.png",
                "depth/0001.png"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src / rel, root / rel)
    opts = dict(to="main", fuse=FuseOptions(method="recipe", stages=()))
    base = fuse_set(root / "calib.json", root, FuseJobOptions(**opts))
    ref = fuse_set(root / "calib.json", root, FuseJobOptions(**opts, refine=RefineJobOptions()))
    assert len(ref.views) == 1
    for b, r in zip(base.views, ref.views):
        assert r["refine"]["inliers"] >= 1000 and "refine" not in b
        # truth/main holds the shot's true depth: the registered depth is at least as close with the
        # shot's calibration (test_register_with_the_shot_calibration measures the same)
        assert r["truth"]["registered"]["mae_mm"] <= b["truth"]["registered"]["mae_mm"]
