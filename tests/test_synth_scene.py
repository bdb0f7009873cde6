"""Scenes with ground truth (`tofcal synth --scene`): layout, truth maps that match the images."""

from __future__ import annotations

import numpy as np
import pytest

from tofcal.capture import load_capture_set, read_depth
from tofcal.depth_model import DepthModel
from tofcal.formats.results import read_json, read_results, rig_view
from tofcal.synth import SynthConfig
from tofcal.synth_rigs import RigSynthConfig

# the robot at a quarter size (320x240 colour, 44x36 ToF), one view: a few seconds
CFG = RigSynthConfig("robot", scale=0.25, synth=SynthConfig(n_views=1, seed=5))


@pytest.fixture(scope="module")
def scene_set(tmp_path_factory):
    from tofcal.synth_scene import synthesize_scene

    out = tmp_path_factory.mktemp("scene")
    return synthesize_scene(CFG, out), out


def test_layout_truth_and_calibration(scene_set):
    truth, out = scene_set
    cs = load_capture_set(out)
    assert [c.name for c in cs.rig] == ["left", "right", "tof"] and not cs.problems
    assert [v.stem for v in cs.views] == ["0000"]
    d = read_results(out / "truth.json")  # a valid results file: tofcal register takes it as CALIB
    rv = rig_view(d)
    assert rv["reference"] == "left" and rv["cameras"]["tof"]["depth_model"]["scale"] == CFG.synth.depth_scale
    kinds = [o["kind"] for o in d["views"][0]["scene"]["objects"]]
    assert kinds[0] == "wall" and {"rect", "box", "sphere"} <= set(kinds)
    for name, cam in d["cameras"].items():
        z = np.load(out / d["views"][0]["truth_depth"][name])
        assert z.dtype == np.float32 and z.shape == tuple(cam["image_size"][::-1])
        assert np.isfinite(z).all() and z.min() > 500 and z.max() < 1.05 * truth["synth"]["resolved"]["wall_distance_mm"]  # the wall, seen by rotated cameras


def test_tof_depth_matches_truth_within_noise(scene_set):
    """Away from depth edges the measured depth, corrected by the true model, is the truth
    within the injected noise (sigma = k / sqrt(amplitude)); the dark patch is invalid."""
    from tofcal.capture import read_image

    truth, out = scene_set
    z_true = np.load(out / "truth/tof/0000.npy").astype(float)
    meas = read_depth(out / "depth/0000.png")
    amp = read_image(out / "ir/0000.png").astype(float)
    dm = DepthModel.from_dict(truth["cameras"]["tof"]["depth_model"])
    # interior: the truth varies by < 1 % over the 5x5 neighbourhood (the footprint, blurred)
    pad = np.pad(z_true, 2, mode="edge")
    nb = np.stack([pad[2 + dy:2 + dy + z_true.shape[0], 2 + dx:2 + dx + z_true.shape[1]]
                   for dy in range(-2, 3) for dx in range(-2, 3)])
    interior = (nb.max(0) - nb.min(0) < 0.01 * z_true) & np.isfinite(meas)
    r = dm.apply(meas[interior]) - z_true[interior]
    sigma = CFG.synth.depth_noise_k / np.sqrt(np.clip(amp[interior], 1, None))
    assert np.median(np.abs(r)) < 1.5 * np.median(sigma)  # median |N(0, s)| = 0.67 s, plus 1 mm steps
    assert np.mean(np.abs(r) > 5 * sigma + 1) < 0.01
    # the dark patch: every ToF pixel whose centre ray hits it is invalid
    from tofcal.camera import CameraModel
    from tofcal.synth_scene import Material, Primitive, Scene, trace
    from tofcal.synth import subsample_rays

    cam = truth["cameras"]["tof"]
    model = CameraModel.from_dict(cam, name="tof")
    objs = truth["views"][0]["scene"]["objects"]
    prims = tuple(Primitive(o["kind"], np.array(o["centre_mm"]), np.array(o["R"]), tuple(o["half_mm"]),
                            Material(**o["material"] | {"bgr": tuple(o["material"]["bgr"])})) for o in objs)
    xs, ys = subsample_rays(model, 1)
    _, obj, _, _, _ = trace(Scene(prims), xs[0].astype(float), ys[0].astype(float),
                            np.array(cam["extrinsics"]["R"]), np.array(cam["extrinsics"]["t_mm"]))
    dark = obj == [o["material"]["name"] for o in objs].index("dark_patch")
    import cv2

    inner = cv2.erode(dark.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)  # not mixed with the wall
    assert inner.sum() >= 2 and np.isnan(meas[inner]).all()
    assert np.isfinite(meas[~dark]).mean() > 0.9


def test_same_seed_same_bytes(scene_set, tmp_path):
    from tofcal.synth_scene import synthesize_scene

    truth, _ = scene_set
    again = synthesize_scene(CFG, tmp_path / "again")
    assert again["files"] == truth["files"]


def test_cli_scene(run_cli, tmp_path):
    code, out, err = run_cli("synth", tmp_path / "s", "--scene", "--rig", "robot", "--scale", "0.25",
                             "--views", "1", "--no-noise")
    assert code == 0, err
    assert "scene views rendered" in out
    d = read_json(tmp_path / "s" / "truth.json")
    assert d["synth"]["scene"] is True and d["synth"]["noise"] is False
    assert (tmp_path / "s" / "truth" / "left" / "0000.npy").is_file()
