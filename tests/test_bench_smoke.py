"""Smoke test of the benchmark harness (bench/): every section runs on a tiny 3-view set and
the outputs are complete. Nothing is timed here; the benchmark itself does the timing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

TINY_PLAN = {
    "main": {"seeds": [0], "n_views": 3, "rgb_size": (320, 240), "tof_size": (160, 120)},
    "views": [],
    "tof_sizes": [],
    "holes": None,
    "efficiency": {"n_seeds": 2, "n_views": 4, "no_depth_seeds": 0},
    "speed": {"sizes": {"small": (320, 240)}, "n_images": {"small": 1}},
    "memory": {"with_detections": [3], "full_run": []},
    "realdata": ["poveryang-tof100"],  # looked up in an empty folder: reported absent
    # the N-camera section on the smallest robot set that still ties every camera: half-size
    # images (640x480 colour, 88x72 ToF), 5 views of which 2 miss a camera on purpose, lighter
    # supersampling (~10 s, most of it the detector giving up on the views a camera misses)
    "rig": [{"rig": "robot", "scale": 0.5, "seeds": [0], "n_views": 5,
             "synth": {"supersample": 2, "tof_supersample": 4, "border_margin_px": 5.0}}],
    # the depth jobs (issues 13, 15): one synth --raw shot at 160x120, one half-size robot scene
    # with lighter supersampling, the speed stack at 160x120 (~15 s, most of it the scene render)
    "depth": {"raw": {"seeds": [0], "n_views": 1, "tof_size": (160, 120), "rgb_size": (160, 120),
                      "synth": {"supersample": 1, "tof_supersample": 4}},
              "scene": {"rig": "robot", "scale": 0.5, "seeds": [0], "n_views": 1,
                        "synth": {"supersample": 2, "tof_supersample": 4}},
              "speed": {"size": (160, 120), "repeats": 1}, "repeats": 1},
    # issue 18's detection table on one small render per camera (~5 s); no partial-view solve
    "coded": {"boards": ["charuco:5x4:60:45:DICT_4X4_50"], "n_views": 1, "seed": 0,
              "rgb_sizes": [(320, 240)], "ir_sizes": [(160, 120)], "partial": None},
}


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    from bench import common
    from bench.run import SECTIONS, run

    root = tmp_path_factory.mktemp("bench")
    old = common.sets_root()
    common.set_sets_root(root / "sets")
    (root / "no-shared-data").mkdir()
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("TOFCAL_SHARED_DATA", str(root / "no-shared-data"))
            results = run("quick", out_dir=root / "work", jobs=1, sections=set(SECTIONS), plan=TINY_PLAN)
    finally:
        common.set_sets_root(old)
    return root, results


def test_every_section_ran_on_the_tiny_set(bench_run):
    root, r = bench_run
    assert r["mode"] == "quick" and r["machine"]["cores"] >= 1 and r["machine"]["cpu_model"]
    [row] = r["rows"]
    assert row["config"]["n_views"] == 3
    assert set(row["detection"]) == {"rgb", "ir"}
    assert row["detection"]["rgb"]["total"] == 3
    # every stereo method has a row: a result or the reason it failed
    assert set(row["stereo"]) == {"tofcal_depth", "tofcal_nodepth", "tofcal_pitch", "opencv", "opencv_flags",
                                  "opencv_on_tofcal_det"}
    for m, e in row["stereo"].items():
        assert e["ok"] or e["error"], m
        if e["ok"]:
            assert np.isfinite(e["errors"]["t_err_mm"]) and np.isfinite(e["errors"]["r_err_deg"])
    assert row["stereo"]["tofcal_depth"]["ok"], row["stereo"]["tofcal_depth"].get("error")
    # the three single-camera solvers ran on the same RGB detections and agree closely
    singles = row["single"]["rgb"]
    assert all(singles[m]["ok"] for m in ("tofcal", "opencv", "mrcal")), singles
    fx = [singles[m]["camera"]["K"][0][0] for m in ("tofcal", "opencv", "mrcal")]
    assert max(fx) - min(fx) < 0.01 * fx[0]
    # the OpenCV-convention RMS is recomputed for mrcal, not its per-coordinate figure
    assert singles["mrcal"]["rms_px"] == pytest.approx(singles["opencv"]["rms_px"], rel=0.2)

    agg = r["accuracy"]
    assert list(agg) == ["checkerboard tof160x120 3v"]
    assert agg["checkerboard tof160x120 3v"]["stereo"]["tofcal_depth"]["metrics"]["t_err_mm"]["n"] == 1

    kn = r["efficiency"]["known_noise_depth"]
    assert kn["n_ok"] == 2 and np.isfinite(kn["pooled_z_rms"]) and "tof_fx" in kn["per_param"]

    sp = r["detect_speed"]["small"]
    assert sp["size"] == [320, 240]
    assert set(sp) >= {"tofcal", "sb", "sb_accuracy", "classic"}
    assert "synth" in sp["sources"] and len(sp["tofcal"]["times_s"]) == sp["n_images"] >= 1

    tm = r["timing"]
    assert tm["report_stage_s"]["n_plots"] >= 1
    assert tm["end_to_end"]["stages_s"]["detect"] > 0

    mem = r["memory"]["with_detections"]
    assert mem[3]["returncode"] == 0, mem[3]["stderr_tail"]
    assert mem[3]["maxrss_mib"] > 10

    assert r["realdata"]["poveryang-tof100"]["present"] is False

    cd = r["coded"]["detection"]
    assert [(e["camera"], e["size"]) for e in cd] == [("rgb", [320, 240]), ("ir", [160, 120])]
    assert all(set(e["methods"]) == {"tofcal", "opencv"} for e in cd)
    assert cd[0]["methods"]["tofcal"]["found"] == 1

    # the N-camera section: one set, every solver on the same detections, scored per camera
    rg = r["rig"]
    [rrow] = rg["rows"]
    assert rrow["cameras"] == ["left", "right", "tof"] and rrow["reference"] == "left"
    assert rrow["times_s"]["detect"] > 0
    assert set(rrow["methods"]) == {"tofcal_depth", "tofcal_nodepth", "opencv_multiview", "mrcal"}
    for m, e in rrow["methods"].items():
        assert e["ok"] or e["error"], m
        if e["ok"]:
            assert set(e["errors"]) == {"left", "right", "tof"}, m
            for cam in ("right", "tof"):
                assert np.isfinite(e["errors"][cam]["t_err_mm"]) and np.isfinite(e["errors"][cam]["r_err_deg"])
    assert rrow["methods"]["tofcal_depth"]["ok"], rrow["methods"]["tofcal_depth"].get("error")
    assert "depth_err_mm" in rrow["methods"]["tofcal_depth"]["errors"]["tof"]
    assert "depth_err_mm" not in rrow["methods"]["tofcal_nodepth"]["errors"]["tof"]
    agg = rg["aggregate"]["robot x0.5 5v"]
    assert agg["methods"]["tofcal_depth"]["cameras"]["right"]["t_err_mm"]["n"] == 1
    if rrow["methods"]["opencv_multiview"]["ok"]:
        assert rrow["methods"]["opencv_multiview"]["time_ratio_to_opencv"] == pytest.approx(1.0)

    # the depth jobs: both raw methods scored on the same shot, registration and fusion per frame
    dp = r["depth"]
    raw = dp["raw"]
    assert raw["n_shots"] == 1 and set(raw["pooled"]) == {"tofcal", "baseline"}
    for m, e in raw["pooled"].items():
        assert 0 <= e["wrong_hi"] <= 1 and 0 <= e["clean_hi"] <= 1, m
        assert np.isfinite(e["noise_ratio"]) and -1 <= e["spearman"] <= 1, m
        assert len(raw["deciles"][m]) == 10
    assert raw["speed"]["tofcal_s"] > 0 and raw["speed"]["ratio"] > 0 and raw["time_ratio"]["n"] == 1
    assert Path(raw["plot"]).is_file() and Path(raw["plot"]).parent == root / "work"
    [frame] = dp["scenes"]["frames"]
    assert set(frame["register"]) >= {"tofcal", "cv2", "time_ratio", "noise_ratio"}
    assert 0 < frame["register"]["tofcal"]["coverage_both"] <= 1
    assert frame["fuse"]["guided"]["final_stage"] == "guided" and frame["fuse"]["recipe"]["final_stage"] == "median"
    assert frame["fuse"]["guided"]["result"]["coverage"] > 0.9
    [watch] = dp["scenes"]["watch"]
    assert watch["frames"] == 1 and watch["fps"] > 0


def test_outputs_are_json_and_markdown_with_the_goal_table(bench_run):
    from bench.common import jsonable
    from bench.goals import evaluate
    from bench.markdown import render

    _, r = bench_run
    text = json.dumps(jsonable(r))
    assert json.loads(text)["schema"] == "tofcal.bench"
    md = render(r)
    assert md.startswith("# tofcal benchmark results (quick run)")
    for section in ("## Machine", "## Goals", "## Accuracy against ground truth", "## Efficiency",
                    "## Detection", "## Time", "## Memory", "## Real image sets", "## N-camera rig (issue 12)",
                    "### robot x0.5 5v", "## Depth jobs (issues 13, 15)", "### Raw ToF to depth (issue 15)",
                    "### Registration into the left colour camera (issue 13)",
                    "### Dense depth for the left camera (issue 13)", "](depth_confidence.png)"):
        assert section in md, section
    goals = evaluate(r)
    assert len(goals) >= 20
    for g in goals:
        assert g["pass"] in (True, False, None)
        assert f"| {g['goal']} |" in md
        # a verdict is only given for something measured
        assert g["pass"] is None or g["measured"] is not None
    # 12 MP was not in the plan: said so, not passed
    g12 = next(g for g in goals if g["goal"].startswith("12 MP checkerboard detection time"))
    assert g12["pass"] is None and g12["measured"] is None
    # issue 12: the robot goals measured on the plan's robot set, the phone not in the plan
    rig_goals = [g for g in goals if g["issue"] == "12"]
    assert len(rig_goals) == 16
    assert next(g for g in rig_goals if g["goal"] == "robot: right->left (colour pair) translation error")["measured"]
    phone = [g for g in rig_goals if g["goal"].startswith("phone:")]
    assert len(phone) == 2  # the fisheye model, and opencv5 in its place
    assert all(g["pass"] is None and g["measured"] is None for g in phone)
    assert "not in this run's plan" in phone[0]["note"]
    # issues 13 and 15: every depth goal measured on the tiny plan (verdicts are not asserted)
    depth_goals = [g for g in goals if g["issue"] in ("13", "15")]
    assert len(depth_goals) == 9 and all(g["measured"] is not None for g in depth_goals), depth_goals


def test_subsets_share_the_rendered_views(tmp_path):
    """A smaller set is symlinks into the largest rendered one, and is byte-identical to
    rendering the smaller set directly (the assumption the cache rests on)."""
    from tofcal.synth import synthesize

    from bench.common import read_truth, set_dir, synth_config

    def cfg(n):
        return synth_config(n_views=n, seed=1, rgb_size=(160, 120), tof_size=(96, 72), supersample=1,
                            tof_supersample=1, distance_mm=(900.0, 1400.0))

    full = set_dir(cfg(3), root=tmp_path / "cache")
    sub = set_dir(cfg(2), root=tmp_path / "cache")
    assert sub != full and sub.parent == full.parent
    assert [v["view"] for v in read_truth(sub)["views"]] == ["0000", "0001"]
    assert (sub / "rgb" / "0001.png").resolve() == (full / "rgb" / "0001.png").resolve()
    assert not (sub / "rgb" / "0002.png").exists()
    direct = synthesize(cfg(2), tmp_path / "direct")
    t_sub = read_truth(sub)
    assert t_sub["files"] == direct["files"]
    assert t_sub["views"] == json.loads(json.dumps(direct["views"]))
    assert set_dir(cfg(3), root=tmp_path / "cache") == full  # cached


def test_a_set_from_changed_rendering_code_is_checked_before_reuse(tmp_path):
    import cv2

    from bench.common import _MARKER, ensure_sets, set_dir, set_name, synth_config

    c = synth_config(n_views=3, seed=2, rgb_size=(160, 120), tof_size=(96, 72), supersample=1,
                     tof_supersample=1, distance_mm=(900.0, 1400.0))
    root = tmp_path / "cache"
    full = set_dir(c, root=root)
    assert ensure_sets([c], root=root) == {"rendered": {}, "revalidated": {}}
    (full / _MARKER).write_text("older-code\n")  # as if synth.py had been edited
    got = ensure_sets([c], root=root)
    assert got["rendered"] == {} and got["revalidated"][set_name(c)].startswith("kept")
    (full / _MARKER).write_text("older-code\n")
    img = cv2.imread(str(full / "rgb" / "0000.png"), cv2.IMREAD_UNCHANGED)
    img[0, 0] ^= 1  # the old code rendered a different pixel
    cv2.imwrite(str(full / "rgb" / "0000.png"), img)
    got = ensure_sets([c], root=root)
    assert got["rendered"] == {set_name(c): 3}
    assert got["revalidated"][set_name(c)] == "rendered again: rgb/0000.png differs"


def test_reference_numbers_are_read_from_the_source_text():
    from bench.realdata import references

    text = ("- fc = [657.46, 657.94] ± [0.3182, 0.3405]\n- cc = [303.1, 242.5] ± [0.6, 0.5]\n"
            "- findChessboardCornersSB (13,12): **20/20** detected. Classic findChessboardCorners: only **12/20**.\n")
    ref = references("bouguet-calib-example", text)
    assert ref["bouguet_fc"] == [657.46, 657.94] and ref["bouguet_fc_3sigma"] == [0.3182, 0.3405]
    assert ref["sb_found"] == [20, 20] and ref["classic_found"] == [12, 20]
    assert ref["bouguet_kc"] is None  # not in the text: missing, never filled in


def test_method_agreement_on_real_sets_is_a_projection_difference():
    """bench.realdata._agreement: each method's camera against tofcal's, max px over the image."""
    from bench.realdata import _agreement

    def cam(cx):
        return {"ok": True, "camera": {"K": [[500, 0, cx], [0, 500, 240], [0, 0, 1]],
                                       "dist": [0, 0, 0, 0, 0], "image_size": [640, 480]}}

    got = _agreement({"tofcal": cam(320.0), "opencv": cam(320.5), "mrcal": cam(320.0),
                      "broken": {"ok": False}})
    assert set(got) == {"opencv", "mrcal"}
    assert got["opencv"] == pytest.approx(0.5, abs=1e-6) and got["mrcal"] < 1e-9
    assert _agreement({"tofcal": {"ok": False}, "opencv": cam(320.0)}) == {}
