"""tofcal.report: statistics in every convention, tables, HTML/Markdown, CLI and bad input."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest
from test_report_fixtures import make_results, perturbed

from tofcal.cli import main
from tofcal.formats.results import write_results
from tofcal.report import build_summary
from tofcal.report.baseline import compare
from tofcal.report.stats import summarize
from tofcal.report.tables import fmt_se, report_tables


def _used_residuals(d, cam):
    excl = {p["view"] for p in d["cameras"][cam]["per_view"] if p["excluded"]}
    return np.concatenate([np.asarray(e["residuals_px"]) for e in d["residuals"][cam] if e["view"] not in excl])


def test_error_conventions_from_residuals():
    d = make_results()
    s = summarize(d)
    for cam in ("rgb", "tof"):
        r = _used_residuals(d, cam)
        e = np.hypot(r[:, 0], r[:, 1])
        got = s["cameras"][cam]["errors"]
        assert got["from"] == "residuals"
        assert got["n_points"] == len(r) == 5 * 54
        assert got["rms_px"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
        assert got["mean_px"] == pytest.approx(np.mean(e), rel=1e-12)
        assert got["median_px"] == pytest.approx(np.median(e), rel=1e-12)
        assert got["p95_px"] == pytest.approx(np.percentile(e, 95), rel=1e-12)
        assert got["max_px"] == pytest.approx(e.max(), rel=1e-12)
        assert got["std_xy_px"] == pytest.approx(np.std(r, axis=0, ddof=1), rel=1e-12)
        assert got["rms_px"] == pytest.approx(got["stored_rms_px"], rel=1e-12)
        assert got["rms_px"] > got["mean_px"]  # RMS >= mean always; strictly for non-constant errors
    # stereo pools both cameras (what cv2.stereoCalibrate reports)
    both = np.concatenate([_used_residuals(d, "rgb"), _used_residuals(d, "tof")])
    eb = np.hypot(both[:, 0], both[:, 1])
    assert s["stereo"]["rms_px"] == pytest.approx(np.sqrt(np.mean(eb ** 2)), rel=1e-12)
    assert s["stereo"]["rms_px"] == pytest.approx(d["stereo"]["rms_px"], rel=1e-12)
    assert not s["notes"]


def test_rejected_corners_stay_out_of_the_errors():
    """Corners the solve rejected (inlier false) are not in rms/mean/max nor per-view stats,
    so the report agrees with the calibration (and a gate against its own export passes)."""
    d = make_results("single")
    e0 = d["residuals"]["rgb"][0]
    n = len(e0["residuals_px"])
    e0["residuals_px"] = [[5.0, -4.0]] + e0["residuals_px"][1:]  # a 6.4 px corner, rejected
    e0["inlier"] = [False] + [True] * (n - 1)
    clean = np.asarray(e0["residuals_px"][1:])
    d["cameras"]["rgb"]["per_view"][0].update(n_points=n - 1, n_rejected=1,
                                               rms_px=float(np.sqrt(np.mean(np.sum(clean ** 2, 1)))))
    s = summarize(d)
    excl = {p["view"] for p in d["cameras"]["rgb"]["per_view"] if p["excluded"]}
    assert e0["view"] not in excl
    r = np.concatenate([clean] + [np.asarray(e["residuals_px"]) for e in d["residuals"]["rgb"][1:]
                                  if e["view"] not in excl])
    e = np.hypot(r[:, 0], r[:, 1])
    got = s["cameras"]["rgb"]["errors"]
    assert got["n_points"] == len(r)
    assert got["max_px"] == pytest.approx(e.max(), rel=1e-12) and got["max_px"] < 1.0
    assert got["rms_px"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    row = s["cameras"]["rgb"]["per_view"][0]
    assert row["n_rejected"] == 1 and row["max_px"] < 1.0
    t = next(t for t in report_tables(s) if t.key == "per_view_rgb")
    assert t.rows[0][-1] == "used, 1 corner(s) rejected"


def test_solver_warnings_reach_every_report_and_a_tof_calibration_has_its_poses(tmp_path):
    """What the solver said (poorly determined focal length, ...) is in the summary, the HTML,
    the Markdown; a single ToF calibration's poses (R_tof_board) give the 3-D plot."""
    from tofcal.report.html import render_html, render_markdown
    from tofcal.report.plots import rig_3d

    d = make_results("single")
    d["solve"] = {"warnings": ["fx is poorly determined: standard error 27 px (23 % of 118.0)"]}
    s = summarize(d)
    assert s["solve_warnings"] == d["solve"]["warnings"]
    html, md = render_html(s, []), render_markdown(s)
    assert "Solver warnings" in html and "fx is poorly determined" in html
    assert "## Solver warnings" in md and "fx is poorly determined" in md
    assert "Solver warnings" not in render_html(summarize(make_results("single")), [])
    tof = json.loads(json.dumps(d))
    tof["cameras"] = {"tof": tof["cameras"]["rgb"]}
    for v in tof["views"]:
        v["R_tof_board"], v["t_tof_board_mm"] = v.pop("R_rgb_board"), v.pop("t_rgb_board_mm")
    assert rig_3d(tof)[:8] == b"\x89PNG\r\n\x1a\n"


def test_errors_without_residuals_pool_per_view():
    d = make_results("single", residuals=False)
    s = summarize(d)
    e = s["cameras"]["rgb"]["errors"]
    assert e["from"] == "per_view"
    assert e["rms_px"] == pytest.approx(d["cameras"]["rgb"]["rms_px"], rel=1e-12)
    assert e["mean_px"] == pytest.approx(d["cameras"]["rgb"]["mean_px"], rel=1e-12)
    assert e["median_px"] is None and e["std_xy_px"] == [None, None]
    assert any("no 'residuals' section" in n for n in s["notes"])
    assert s["stereo"] is None and s["extrinsics"] is None and s["depth"] is None


def test_per_view_excluded_shown_with_reason():
    s = summarize(make_results(excluded={"0002": "outlier: rms 4x the median"}))
    rows = {r["view"]: r for r in s["cameras"]["rgb"]["per_view"]}
    assert rows["0002"]["excluded"] and rows["0002"]["reason"] == "outlier: rms 4x the median"
    assert s["cameras"]["rgb"]["errors"]["n_excluded"] == 1
    t = next(t for t in report_tables(s) if t.key == "per_view_rgb")
    row = next(r for r in t.rows if r[0] == "0002")
    assert row[-1] == "EXCLUDED: outlier: rms 4x the median"
    assert t.styles[t.rows.index(row)] == "bad"


def test_fmt_se_like_matlab():
    assert fmt_se(657.462902987407, 0.3182) == "657.46 +- 0.32"
    assert fmt_se(-0.254025425598056, 0.00248) == "-0.2540 +- 0.0025"
    assert fmt_se(0.0, 0.0) == "0 (fixed)"
    assert fmt_se(303.1366, None) == "303.137"


def test_extrinsics_and_depth_summary():
    d = make_results()
    s = summarize(d)
    p = {q["name"]: q for q in s["extrinsics"]["params"]}
    assert p["rx_deg"]["value"] == pytest.approx(0.5, abs=1e-9)
    assert p["rz_deg"]["se"] == pytest.approx(np.degrees(2e-4))
    assert p["tx_mm"]["value"] == -25.0 and p["tz_mm"]["se"] == 0.5
    assert s["extrinsics"]["t_norm_mm"] == pytest.approx(np.linalg.norm([-25, 1.5, 3]))
    r = np.concatenate([e["residual_mm"] for e in d["depth_residuals"]])
    assert s["depth"]["residual_rms_mm"] == pytest.approx(np.sqrt(np.mean(r ** 2)), rel=1e-12)
    assert s["depth"]["residual_rms_mm"] == pytest.approx(d["stereo"]["depth_residual_mm"], rel=1e-12)
    dp = {q["name"]: q for q in s["depth"]["params"]}
    assert dp["scale"]["value"] == 1.002 and dp["offset_mm"]["se"] == 0.3


def test_compare_diff_in_combined_se():
    a = make_results()
    b = perturbed(a, dfx=-0.8, dt_mm=(0.0, 0.0, 1.0))
    c = compare(a, b, label="b")
    rows = {r["key"]: r for r in c["rows"]}
    assert rows["rgb.fx"]["diff"] == pytest.approx(0.8)
    assert rows["rgb.fx"]["se_combined"] == pytest.approx(np.hypot(0.4, 0.4))
    assert rows["rgb.fx"]["diff_in_se"] == pytest.approx(0.8 / np.hypot(0.4, 0.4))
    assert rows["tz_mm"]["diff_in_se"] == pytest.approx(-1.0 / np.hypot(0.5, 0.5))
    assert rows["t_mm"]["diff"] == pytest.approx(1.0)
    assert rows["tof.fx"]["diff"] == 0
    assert rows["rgb.rms_px"]["diff_in_se"] is None  # errors carry no SE
    # projection difference of a pure fx change without distortion is analytic; with it, close
    assert 0.3 < rows["rgb.proj_px"]["diff"] < 0.8 * 1.2


def test_compare_single_camera_names_differ():
    a = make_results("single", residuals=False)
    b = make_results("single", residuals=False)
    b["cameras"] = {"cam": b["cameras"]["rgb"]}
    c = compare(a, b)
    assert c["camera_pairs"] == [["rgb", "cam"]]
    assert any("only camera" in n for n in c["notes"])


def test_cli_terminal_json_and_report_dir(tmp_path, capsys):
    calib = tmp_path / "calib.json"
    d = make_results()
    d["cameras"]["tof"]["per_view"][3].update(rms_px=float("nan"), mean_px=float("nan"), n_points=0)  # no detection
    write_results(calib, d)
    assert main(["report", str(calib)]) == 0
    text = capsys.readouterr().out
    for word in ("rms", "mean", "std x", "p95", "EXCLUDED: outlier", "520.00 +- 0.40", "tx_mm",
                 "depth-to-plane residual rms", "stereoCalibrate"):
        assert word in text, word
    assert main(["report", str(calib), "--json"]) == 0
    raw = capsys.readouterr().out
    s = json.loads(raw, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert s["schema"] == "tofcal.report" and s["cameras"]["rgb"]["errors"]["from"] == "residuals"
    out = tmp_path / "rep"
    assert main(["report", str(calib), "-o", str(out)]) == 0
    capsys.readouterr()
    html = (out / "report.html").read_text()
    summary = json.loads((out / "summary.json").read_text())
    md = (out / "report.md").read_text()
    assert summary["cameras"]["rgb"]["errors"]["rms_px"] == pytest.approx(s["cameras"]["rgb"]["errors"]["rms_px"])
    rms = f"{summary['cameras']['rgb']['errors']['rms_px']:.3g}"
    assert rms in html and rms in md
    # self-contained: every image is an embedded PNG, nothing external
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', html)
    assert len(srcs) >= 10
    for src in srcs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert not re.search(r'(src|href)="(https?:|//|file:)', html)
    assert "<link" not in html
    # the ToF edge overlay needs the capture set: omitted with a note, not a crash
    assert "ToF depth edges over RGB: omitted" in html
    # never silently overwrite
    assert main(["report", str(calib), "-o", str(out)]) == 1
    assert "already exists (use --force" in capsys.readouterr().err
    assert main(["report", str(calib), "-o", str(out), "--force"]) == 0


def test_plots_omitted_with_notes_when_sections_absent(tmp_path, capsys):
    d = make_results("single", residuals=False)
    del d["views"]
    calib = tmp_path / "c.json"
    write_results(calib, d)
    assert main(["report", str(calib), "-o", str(tmp_path / "r")]) == 0
    html = (tmp_path / "r" / "report.html").read_text()
    for n in ("Residual scatter: rgb: omitted", "Residual vectors: rgb: omitted", "Coverage: rgb: omitted",
              "Cameras and board poses: omitted"):
        assert n in html, n
    assert 'id="plot-per_view"' in html and 'id="plot-distortion_rgb"' in html


def test_edges_overlay_from_capture_set(tmp_path):
    from tofcal.report.plots import make_plots
    from tofcal.synth import SynthConfig, synthesize

    cfg = SynthConfig(n_views=2, rgb_size=(160, 120), tof_size=(80, 60), supersample=1, tof_supersample=2, seed=3)
    truth = synthesize(cfg, tmp_path / "set")
    truth["provenance"] = {**truth.get("provenance", {}), "capture_set": str(tmp_path / "set")}
    plots, notes = make_plots(truth)
    keys = [p.key for p in plots]
    assert "edges_0000" in keys and "edges_0001" in keys, notes
    assert "rig3d" in keys and "coverage_tof" in keys  # from the poses, no residuals section


def test_build_summary_comparisons_and_gates(tmp_path):
    a = make_results()
    base = tmp_path / "golden.json"
    write_results(base, perturbed(a, rms_factor=0.5))
    s = build_summary(a, baselines=[base], gates=["rms_px>+10%", "t_mm>1"])
    assert len(s["comparisons"]) == 1 and s["gate_baseline"] == str(base)
    got = {g["metric"]: g["passed"] for g in s["gates"]}
    assert got == {"rgb.rms_px": False, "tof.rms_px": False, "t_mm": True}


@pytest.mark.parametrize("content, message", [
    ('{"schema": "tofcal.results", "schema_version": 2, "kind": "single", "cameras": {}}',
     "results schema version 2"),
    ('{"schema": "tofcal.results", "schema_version": 1, "kind": "sin', "not valid JSON (truncated?)"),
    ('{"schema": "tofcal.results", "schema_version": 1, "kind": "single", "cameras": {"rgb": {"K": 1}}}',
     "missing field 'cameras.rgb.image_size'"),
    *[(json.dumps({"schema": "tofcal.results", "schema_version": 1, "kind": "single",
                   "cameras": {"rgb": {"image_size": size, "K": K, "dist": dist, **extra}}}), message)
      for size, K, dist, extra, message in [
          ([640, 480], [[float("nan"), 0, 320], [0, 500, 240], [0, 0, 1]], [0] * 5, {},
           "'cameras.rgb.K' must be finite numbers"),
          ([640, 480], [[-5, 0, 320], [0, 500, 240], [0, 0, 1]], [0] * 5, {}, "focal lengths must be positive"),
          ([640, 480], [[500, 0, 320], [0, 500, 240], [0, 0, 1]], [0.1, float("inf"), 0, 0, 0], {},
           "'cameras.rgb.dist' must be finite"),
          ([640, 0], [[500, 0, 320], [0, 500, 240], [0, 0, 1]], [0] * 5, {}, "two positive whole numbers"),
          ([640, 480], [[500, 0, 320], [0, 500, 240], [0, 0, 2]], [0] * 5, {}, "is not a camera matrix"),
          ([640, 480], [[500, 0, 320], [0, 500, 240], [0, 0, 1]], [0] * 4, {"lens_model": "scaramuzza"},
           "unknown lens model 'scaramuzza'"),
      ]],
])
def test_bad_calib_one_line(tmp_path, capsys, content, message):
    p = tmp_path / "calib.json"
    p.write_text(content)
    assert main(["report", str(p)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and message in err, err


def test_binary_calib_one_line(tmp_path, capsys):
    p = tmp_path / "calib.json"
    p.write_bytes(b"\x89PNG\r\n\x1a\n")
    assert main(["report", str(p)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{p}: not a JSON text file" in err, err


def test_bad_baselines_one_line(tmp_path, capsys):
    import scipy.io

    calib = tmp_path / "calib.json"
    write_results(calib, make_results("single", residuals=False))
    junk = tmp_path / "junk.yaml"
    junk.write_text("hello: world\nanswer: 42\n")
    mat = tmp_path / "params.mat"
    scipy.io.savemat(mat, {"cameraParams": {"ImageSize": np.array([480.0, 640.0])}})
    for b in (junk, mat, tmp_path / "missing.json"):
        assert main(["report", str(calib), "--baseline", str(b)]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(b) in err, err


def test_md_and_html_show_same_tables():
    from tofcal.report.html import render_html, render_markdown

    s = summarize(make_results())
    html, md = render_html(s, []), render_markdown(s)
    for t in report_tables(s):
        for row in t.rows:
            for cell in row:
                assert cell.replace("|", "\\|") in md
                assert cell.replace(">", "&gt;").replace("'", "&#x27;") in html


def test_capture_root_from_provenance_inputs(tmp_path, monkeypatch):
    from tofcal.report.plots import capture_root

    (tmp_path / "set" / "rgb").mkdir(parents=True)
    d = {"provenance": {"inputs": [{"path": "set/rgb/0000.png", "sha256": "x"}], "options": {}}}
    monkeypatch.chdir(tmp_path / "set")
    assert capture_root(d) is None  # relative to neither the cwd ...
    assert capture_root(d, results_path=tmp_path / "calib.json") == tmp_path / "set"  # ... but the results' folder
    monkeypatch.chdir(tmp_path)
    assert capture_root(d) == tmp_path / "set"
    assert capture_root({"provenance": {"capture_set": str(tmp_path / "nope")}}) is None


def test_section_helpers_round_trip():
    from tofcal.report.stats import depth_residuals_section, residuals_section

    d = make_results("single")
    pts = {"rgb": {e["view"]: np.asarray(e["points_px"]) for e in d["residuals"]["rgb"]}}
    res = {"rgb": {e["view"]: np.asarray(e["residuals_px"]) for e in d["residuals"]["rgb"]}}
    before = summarize(d)["cameras"]["rgb"]["errors"]
    d["residuals"] = residuals_section(pts, res)
    after = summarize(d)
    assert after["cameras"]["rgb"]["errors"]["rms_px"] == pytest.approx(before["rms_px"], rel=1e-6)
    assert not after["notes"]
    rng = np.random.default_rng(1)
    dist = {"0000": rng.uniform(500, 900, 1000), "0001": rng.uniform(500, 900, 50)}
    dres = {k: rng.normal(0, 2, len(v)) for k, v in dist.items()}
    sec = depth_residuals_section(dist, dres, max_per_view=300)
    assert [len(e["residual_mm"]) for e in sec] == [300, 50]
    assert sec == depth_residuals_section(dist, dres, max_per_view=300)  # seeded: same samples
    pairs = set(zip(np.round(dist["0000"], 3).tolist(), np.round(dres["0000"], 3).tolist()))
    assert set(zip(sec[0]["distance_mm"], sec[0]["residual_mm"])) <= pairs  # samples stay paired


def test_report_dir_never_overwrites_any_output(tmp_path, capsys):
    calib = tmp_path / "calib.json"
    write_results(calib, make_results("single", residuals=False))
    out = tmp_path / "rep"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    assert main(["report", str(calib), "-o", str(out)]) == 1
    assert "summary.json: already exists" in capsys.readouterr().err
    assert not (out / "report.html").exists() and (out / "summary.json").read_text() == "{}"


def test_depth_per_view_from_view_extras():
    d = make_results(depth=False)
    for i, v in enumerate(d["views"]):
        v.update(depth_rms_mm=1.0 + i, depth_mean_mm=0.1, depth_samples=500, plane_rms_mm=0.9)
    rows = summarize(d)["depth_per_view"]
    assert [r["rms_mm"] for r in rows] == [1.0 + i for i in range(len(d["views"]))]
    t = next(t for t in report_tables(summarize(d)) if t.key == "per_view_depth")
    assert t.rows[0] == ["0000", "1.000", "0.1000", "500", "0.9000"]
