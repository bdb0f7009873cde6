"""`tofcal demo` runs the whole pipeline on a small synthetic rig and reports against the truth."""

import json

import pytest


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    from tofcal.cli import main

    d = tmp_path_factory.mktemp("demo") / "out"
    code = main(["--quiet", "demo", "-o", str(d), "--views", "8", "--seed", "2", "--rig", "pair"])
    assert code == 0
    return d


def test_demo_runs_every_stage(demo_dir):
    summary = json.loads((demo_dir / "demo-summary.json").read_text())
    assert set(summary["stages"]) == {"synth", "capture-check", "detect", "calibrate stereo", "report"}
    assert all(v.startswith(("ok", "ran")) for v in summary["stages"].values()), summary["stages"]
    for name in ("calib.json", "detections.json", "report/report.html", "set/truth.json", "demo.log"):
        assert (demo_dir / name).is_file(), name


def test_demo_recovers_the_rig(demo_dir):
    """Even 8 views get the extrinsics to within a millimetre and a tenth of a degree."""
    cmp = json.loads((demo_dir / "demo-summary.json").read_text())["truth_comparison"]
    assert cmp["t_err_mm"] < 1.0 and cmp["r_err_deg"] < 0.1
    assert abs(cmp["cameras"]["tof"]["fx_pct"]) < 0.2
    assert cmp["depth_err_mm"] < 3.0
    for cam in ("rgb", "tof"):  # inside the region the board covered the models agree
        e = cmp["cameras"][cam]
        assert e["proj_cov_max_px"] < 0.3, (cam, e)
        assert e["proj_cov_max_px"] <= e["proj_max_px"] + 1e-9, (cam, e)


def test_demo_refuses_a_foreign_folder(tmp_path, run_cli):
    (tmp_path / "precious.txt").write_text("keep me")
    code, _, err = run_cli("demo", "-o", tmp_path, "--force")
    assert code == 1 and "not a tofcal demo folder" in err
    assert (tmp_path / "precious.txt").read_text() == "keep me"
    code, _, err = run_cli("demo", "-o", tmp_path)
    assert code == 1 and "not empty" in err


def test_demo_prints_what_it_wrote(tmp_path, run_cli):
    """The stages run quietly, but the demo still ends with its Wrote lines."""
    code, out, err = run_cli("demo", "-o", tmp_path / "d", "--views", "4", "--seed", "1", "--rig", "pair")
    assert code == 0
    assert "recovered vs ground truth" in out
    assert f"Wrote {tmp_path / 'd' / 'demo-summary.json'}" in err


def test_demo_on_the_robot_rig(tmp_path, run_cli):
    """The default demo: a rig of named cameras through calibrate rig, every camera scored."""
    code, out, err = run_cli("demo", "-o", tmp_path / "r", "--views", "8", "--seed", "0", "--scale", "0.5")
    assert code == 0, err
    summary = json.loads((tmp_path / "r" / "demo-summary.json").read_text())
    assert "calibrate rig" in summary["stages"] and summary["rig"] == "robot"
    assert all(v.startswith(("ok", "ran")) for v in summary["stages"].values()), summary["stages"]
    cmp = summary["truth_comparison"]
    assert set(cmp["cameras"]) == {"left", "right", "tof"}
    assert cmp["cameras"]["right"]["t_err_mm"] < 1.0 and cmp["cameras"]["tof"]["t_err_mm"] < 3.0, cmp
    assert "recovered vs ground truth" in out
