"""``--depth-model auto`` (issue 16) on small rendered sets: it picks the pixel-position
model when the rendered sensor's depth error depends on the pixel position, and does not
when the sensor has only a scale and offset error; the file lists every model tried with its
held-out errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

# the true pixel-position error (mm): about 35 mm from one image corner to the other, the
# order of the Kinect v2's ~25 mm; the rendered depth noise is depth_noise_k / sqrt(A)
PIXEL_TERMS = (-8.0, 14.0, 5.0, -4.0, 6.0)
PIXEL_MODELS = ("scale_offset_pixel", "scale_pixel_offset", "scale_pixel_offset_wiggle")


def _rendered(tmp_path_factory, kind: str, terms: tuple[float, ...]):
    from tofcal.cli import main
    from tofcal.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp(kind) / "set"
    synthesize(SynthConfig(n_views=8, rgb_size=(640, 480), tof_size=(160, 120), seed=1, supersample=2,
                           tof_supersample=4, depth_model_kind=kind, depth_terms=terms), root)
    det = root.parent / "det.json"
    assert main(["-q", "detect", str(root), "-o", str(det), "-j", "1"]) == 0
    return root, det


def _auto(root, det, run_cli, out):
    code, _, err = run_cli("calibrate", "stereo", root, "--detections", det, "-o", out, "--depth-model", "auto",
                           "--holdout", "4", "--no-self-checks")
    assert code == 0, err
    assert "--depth-model auto: chose" in err
    return json.loads(out.read_text())


def _check_selection(d):
    """The file says which models were tried, with their held-out errors, and the rule holds:
    the chosen model is the simplest within one standard error (paired over the held-out views)
    or the minimum gain of the best."""
    from tofcal.depth_model import REGISTRY

    sel = d["depth_model_selection"]
    m = sel["models"]
    assert set(m) == set(REGISTRY) and d["depth_model"]["kind"] == sel["chosen"]
    for v in m.values():
        assert v["heldout_depth_median_abs_mm"] > 0 and set(v["heldout_transfer_px"]) == {"rgb->tof", "tof->rgb"}
        assert v["vs_best_views"] == 4
    ch = m[sel["chosen"]]
    g = sel["min_gain"]
    assert ch["vs_best_log_ratio"] <= max(ch["vs_best_se"], g) + 1e-12
    assert all(v["n_params"] >= ch["n_params"] for v in m.values() if v["vs_best_log_ratio"] <= max(v["vs_best_se"], g))
    return sel


@pytest.mark.parametrize("kind", ["scale_offset_pixel", "scale_offset"])
def test_auto_picks_the_pixel_model_only_when_the_sensor_has_it(kind, tmp_path_factory, run_cli, tmp_path):
    root, det = _rendered(tmp_path_factory, kind, PIXEL_TERMS if kind == "scale_offset_pixel" else ())
    d = _auto(root, det, run_cli, tmp_path / "auto.json")
    sel = _check_selection(d)
    m = sel["models"]
    if kind == "scale_offset_pixel":
        # a pixel-position model: the additive one rendered or one proportional to the
        # distance (over boards at 0.55-1.1 m they differ by less than the noise)
        assert sel["chosen"] in PIXEL_MODELS, \
            {k: v["vs_best_log_ratio"] for k, v in m.items()}
        # every depth-only model leaves the held-out errors clearly larger: more than 2 of
        # their paired standard errors (a chance miss at 2 SE: ~2 %, one-sided)
        for k in ("scale_offset", "offset", "scale_offset_quadratic", "scale_offset_wiggle"):
            assert m[k]["vs_best_log_ratio"] > 2 * m[k]["vs_best_se"], (k, m[k])
    else:
        # no pixel-position error rendered: the pixel models are not chosen (their extra
        # terms fit noise; held out they do not pay)
        assert sel["chosen"] not in PIXEL_MODELS, m
        assert np.isfinite(m["scale_offset_pixel"]["vs_best_log_ratio"])
