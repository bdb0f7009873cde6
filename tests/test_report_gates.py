"""CI regression gates: grammar, evaluation, projection difference, CLI exit codes, golden files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_report_fixtures import make_results, perturbed

from tofcal.camera import CameraModel
from tofcal.cli import main
from tofcal.errors import InputError, UsageError
from tofcal.formats.results import read_results, write_results
from tofcal.geometry import R_from_rvec
from tofcal.report.baseline import projection_diff
from tofcal.report.gates import evaluate_gates, parse_gate, read_gates_file

DATA = Path(__file__).resolve().parent / "data"
GOLDEN = DATA / "report_golden_stereo.json"


def test_parse_grammar():
    g = parse_gate("rms_px>+10%")
    assert (g.metric, g.camera, g.limit, g.relative, g.signed) == ("rms_px", None, 10.0, True, True)
    g = parse_gate(" rgb.fx > 0.5% ")
    assert (g.metric, g.camera, g.relative, g.signed) == ("fx", "rgb", True, False)
    g = parse_gate("t_mm>2")
    assert (g.metric, g.camera, g.limit, g.relative) == ("t_mm", None, 2.0, False)
    assert parse_gate("stereo.rms_px>+0.05").signed
    assert parse_gate("tof.proj_px>1e-1").limit == pytest.approx(0.1)
    for bad in ("rms_px<1", "rms>1", "rgb.t_mmm>1", "t_mm>+5%", "tof.t_mm>+5%", "proj_px>1%", "rms_px>",
                "rms_px>abc%"):
        with pytest.raises(UsageError):
            parse_gate(bad)


def _by_metric(results):
    return {r["metric"]: r for r in results}


def test_relative_and_absolute_gates():
    base = make_results()
    worse = perturbed(base, rms_factor=1.25)
    better = perturbed(base, rms_factor=0.8)
    r = _by_metric(evaluate_gates(["rms_px>+10%"], worse, base))
    assert not r["rgb.rms_px"]["passed"] and not r["tof.rms_px"]["passed"]
    assert r["rgb.rms_px"]["change"] == pytest.approx(25.0)
    assert all(x["passed"] for x in evaluate_gates(["rms_px>+30%"], worse, base))
    # signed: an improvement never fails '+'; unsigned fails on any change beyond the limit
    assert all(x["passed"] for x in evaluate_gates(["rms_px>+10%"], better, base))
    assert not any(x["passed"] for x in evaluate_gates(["rms_px>10%"], better, base))
    res = evaluate_gates(["rgb.fx>0.3", "rgb.fx>+0.3"], perturbed(base, dfx=-0.5), base)
    assert [x["passed"] for x in res] == [False, True]
    assert [x["change"] for x in res] == pytest.approx([0.5, -0.5])
    assert all(x["passed"] for x in evaluate_gates(["fy>0.01"], perturbed(base, dfx=-0.5), base))


def test_difference_gates():
    base = make_results()
    moved = perturbed(base, dt_mm=(1.2, 0.0, -1.6))
    r = _by_metric(evaluate_gates(["t_mm>2", "r_deg>0.01"], moved, base))
    assert r["t_mm"]["change"] == pytest.approx(2.0) and r["t_mm"]["passed"]
    assert r["r_deg"]["change"] == pytest.approx(0.0, abs=1e-6) and r["r_deg"]["passed"]
    assert not evaluate_gates(["t_mm>1.9"], moved, base)[0]["passed"]
    rotated = perturbed(base)
    R = np.asarray(rotated["extrinsics"]["tof_to_rgb"]["R"])
    rotated["extrinsics"]["tof_to_rgb"]["R"] = (R_from_rvec(np.radians([0.0, 0.2, 0.0])) @ R).tolist()
    r = evaluate_gates(["r_deg>0.19", "r_deg>0.21"], rotated, base)
    assert r[0]["change"] == pytest.approx(0.2, rel=1e-6)
    assert [x["passed"] for x in r] == [False, True]


def test_projection_diff_analytic():
    a = CameraModel((640, 480), 500.0, 500.0, 319.5, 239.5)
    assert projection_diff(a, a)["max_px"] < 1e-9
    # pure focal change, no distortion: diff = dfx * |x_n| at the image border, largest at x = 0 / 639
    b = a.with_(fx=501.0)
    d = projection_diff(a, b)
    assert d["max_px"] == pytest.approx(319.5 / 500.0 * 1.0, rel=1e-3)  # worst of both directions
    # a principal-point shift shows in full (no implied rotation fitted)
    assert projection_diff(a, a.with_(cx=320.0))["max_px"] == pytest.approx(0.5, rel=1e-9)
    # distortion: both directions agree and round-trip
    c = a.with_(dist=(-0.2, 0.05, 0.0, 0.0, 0.0))
    d = projection_diff(c, c.with_(dist=(-0.201, 0.05, 0.0, 0.0, 0.0)))
    assert 0 < d["max_px"] < 1.0 and d["n_dropped"] == 0
    with pytest.raises(InputError):
        projection_diff(a, CameraModel((320, 240), 250.0, 250.0, 160, 120))


def test_unevaluable_gate_fails_never_passes():
    single = make_results("single", residuals=False)
    stereo = make_results()
    r = evaluate_gates(["t_mm>100", "tof.rms_px>+1000%", "depth_scale>1"], stereo, single)
    assert [x["passed"] for x in r] == [False, False, False]
    assert "baseline" in r[0]["note"] and "baseline" in r[1]["note"]


def test_a_mistyped_camera_or_a_metric_absent_from_both_fails():
    """A typo in the camera name, or a figure neither file has, is never a pass."""
    stereo = make_results()
    r = evaluate_gates(["tfo.fx>0.01", "RGB.rms_px>+5%"], stereo, stereo)
    assert [x["passed"] for x in r] == [False, False]
    assert "no camera 'tfo' in our results (cameras: rgb, tof)" in r[0]["note"]
    single = make_results("single", residuals=False)
    r = evaluate_gates(["t_mm>100", "depth_scale>1"], single, single)
    assert [x["passed"] for x in r] == [False, False]
    # a gate over every camera skips one that has no such figure in either file
    noir = json.loads(json.dumps(stereo))
    del noir["cameras"]["tof"]["rms_px"], noir["cameras"]["tof"]["mean_px"]
    noir["cameras"]["tof"]["per_view"], noir["residuals"]["tof"] = [], []
    r = {x["metric"]: x for x in evaluate_gates(["rms_px>+5%"], noir, noir)}
    assert r["rgb.rms_px"]["passed"] and r["tof.rms_px"]["passed"]
    assert "not applicable" in r["tof.rms_px"]["note"]
    assert not evaluate_gates(["tof.rms_px>+5%"], noir, noir)[0]["passed"]


def test_gates_without_baseline_are_absolute():
    d = make_results()
    r = _by_metric(evaluate_gates(["rms_px>0.13", "depth_residual_mm>2"], d, None))
    assert not r["rgb.rms_px"]["passed"] and r["tof.rms_px"]["passed"] and r["depth_residual_mm"]["passed"]
    for g in ("rms_px>+10%", "t_mm>1", "rgb.proj_px>1"):
        with pytest.raises(UsageError):
            evaluate_gates([g], d, None)


def test_gates_file(tmp_path):
    p = tmp_path / "gates.toml"
    p.write_text('fail_if = ["rms_px>+10%", "t_mm>2"]\n')
    assert read_gates_file(p) == ["rms_px>+10%", "t_mm>2"]
    p.write_text("gates = 1\n")
    with pytest.raises(InputError, match="fail_if"):
        read_gates_file(p)
    p.write_text("fail_if = [\n")
    with pytest.raises(InputError, match="not valid TOML"):
        read_gates_file(p)
    p.write_text('fail_if = "rms_px>+10%"\n')  # one gate without the brackets
    assert read_gates_file(p) == ["rms_px>+10%"]
    p.write_text("fail_if = 3\n")
    with pytest.raises(InputError, match="'fail_if' must be a list of gate strings"):
        read_gates_file(p)


def _golden_candidate():
    """The synthetic results the committed golden file was made from (fixture, seed 0)."""
    return make_results(n_views=4, residuals=False, depth=False, excluded={})


def test_golden_file_is_what_the_fixture_makes():
    """The committed golden must equal a fresh run: the regression gate's reference is honest.

    The golden stays a schema version 1 file on purpose (the fixture now writes version 2):
    the gate tests below then check that a v1 baseline gates a v2 calibration as before."""
    golden = read_results(GOLDEN)
    fresh = json.loads(json.dumps(_golden_candidate()))
    assert (golden["schema_version"], fresh["schema_version"]) == (1, 2)
    assert golden == {**fresh, "schema_version": 1}


def test_cli_gate_against_golden(tmp_path, capsys):
    ours = tmp_path / "calib.json"
    write_results(ours, _golden_candidate())
    gates = ["--fail-if", "rms_px>+10%", "--fail-if", "t_mm>2", "--fail-if", "r_deg>0.05",
             "--fail-if", "proj_px>0.1", "--fail-if", "fx>0.2%", "--fail-if", "depth_offset_mm>0.5"]
    assert main(["report", str(ours), "--baseline", str(GOLDEN), *gates]) == 0
    out = capsys.readouterr().out
    assert "PASS" in out and "FAIL" not in out
    bad = tmp_path / "bad.json"
    write_results(bad, perturbed(_golden_candidate(), dfx=3.0, dcx=0.8, rms_factor=1.3, dt_mm=(2.5, 0, 0)))
    assert main(["report", str(bad), "--baseline", str(GOLDEN), *gates]) == 3
    cap = capsys.readouterr()
    fails = {line.split()[1] for line in cap.out.splitlines() if "FAIL" in line.split()}
    assert fails == {"rgb.rms_px", "tof.rms_px", "t_mm", "rgb.proj_px", "rgb.fx"}, cap.out
    assert "5 of 9 regression gates failed" in cap.err
    # the same gates from a TOML file, and in the JSON summary
    gf = tmp_path / "gates.toml"
    gf.write_text("fail_if = [%s]\n" % ", ".join(f'"{g}"' for g in gates[1::2]))
    assert main(["report", str(bad), "--baseline", str(GOLDEN), "--gates", str(gf), "--json"]) == 3
    s = json.loads(capsys.readouterr().out)
    assert sorted(g["metric"] for g in s["gates"] if not g["passed"]) == sorted(fails)


def test_cli_gate_usage_errors(tmp_path, capsys):
    ours = tmp_path / "calib.json"
    write_results(ours, _golden_candidate())
    assert main(["report", str(ours), "--fail-if", "rms_px>+10%"]) == 2
    assert "--baseline" in capsys.readouterr().err
    assert main(["report", str(ours), "--baseline", str(GOLDEN), "--fail-if", "bogus>1"]) == 2


def test_projection_diff_in_covered_region():
    a = CameraModel((640, 480), 500.0, 500.0, 319.5, 239.5, (-0.2, 0.05, 0.0, 0.0, 0.0))
    b = a.with_(dist=(-0.2, 0.05, 0.0, 0.0, 0.3))  # k3 differs: matters only far from the centre
    whole = projection_diff(a, b)["max_px"]
    centre = np.array([[220.0, 140.0], [420.0, 140.0], [420.0, 340.0], [220.0, 340.0]])
    inside = projection_diff(a, b, region_px=centre)
    # analytic bound inside the box: k3 r^6 * r * f at the box corner (r = |(100, 100)| / 500)
    r = np.hypot(100.5, 100.5) / 500.0
    assert inside["max_px"] <= 0.3 * r ** 7 * 500.0 * 1.01
    assert whole > 20 * inside["max_px"]
    assert inside["n_points"] < 0.25 * projection_diff(a, b)["n_points"]
    with pytest.raises(InputError, match="degenerate"):
        projection_diff(a, b, region_px=np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))


def test_proj_cov_gate_uses_our_board_points():
    base = make_results()
    moved = perturbed(base)
    K = np.asarray(moved["cameras"]["tof"]["K"])
    K[0, 2] += 0.4
    moved["cameras"]["tof"]["K"] = K.tolist()
    r = _by_metric(evaluate_gates(["proj_cov_px>0.3"], moved, base))
    assert r["rgb.proj_cov_px"]["passed"] and r["rgb.proj_cov_px"]["change"] < 1e-9
    assert not r["tof.proj_cov_px"]["passed"] and r["tof.proj_cov_px"]["change"] == pytest.approx(0.4, rel=1e-6)
    no_pts = perturbed(moved)
    del no_pts["residuals"], no_pts["views"]
    r = _by_metric(evaluate_gates(["proj_cov_px>0.3"], no_pts, base))
    assert not r["rgb.proj_cov_px"]["passed"] and "no covered region" in r["rgb.proj_cov_px"]["note"]
