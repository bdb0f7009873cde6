"""`tofcal calibrate rig` and capture sets with named cameras (rig.toml [cameras.<name>]):
the default layout is cameras rgb + tof and gives calibrate stereo's numbers; renamed
folders declared in rig.toml give the same; bad declarations are one-line errors naming
rig.toml and the key, with no output written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tofcal.capture import load_capture_set
from tofcal.errors import InputError

BOARD = "checkerboard:9x6:40:480x360"


@pytest.fixture(scope="module")
def pair_set(tmp_path_factory) -> Path:
    from tofcal.synth import SynthConfig, synthesize

    root = tmp_path_factory.mktemp("rigcli") / "pair"
    synthesize(SynthConfig(board=BOARD, n_views=6, seed=3, rgb_size=(640, 480), tof_size=(160, 120)), root)
    return root


def _named(src: Path, dst: Path, toml_cameras: str, renames: dict[str, str]) -> Path:
    shutil.copytree(src, dst)
    for a, b in renames.items():
        (dst / a).rename(dst / b)
    text = (dst / "rig.toml").read_text()
    (dst / "rig.toml").write_text(text + "\n" + toml_cameras)
    return dst


def test_default_layout_is_cameras_rgb_and_tof(pair_set):
    cs = load_capture_set(pair_set)
    assert [(c.name, c.kind) for c in cs.rig] == [("rgb", "color"), ("tof", "tof")]
    assert cs.stream_types == {"rgb": "rgb", "ir": "ir", "depth": "depth"}
    assert not cs.named


def test_calibrate_rig_on_declared_cameras_equals_calibrate_stereo(pair_set, tmp_path, run_cli):
    code, _, err = run_cli("calibrate", "stereo", pair_set, "--board", BOARD, "-o", tmp_path / "st.json")
    assert code == 0, err
    named = _named(pair_set, tmp_path / "named", '[cameras.main]\nkind = "color"\n\n[cameras.tof]\nkind = "tof"\n',
                   {"rgb": "main"})
    cs = load_capture_set(named)
    assert [c.name for c in cs.rig] == ["main", "tof"] and cs.stream_types["main"] == "rgb"
    code, out, err = run_cli("calibrate", "rig", named, "--board", BOARD, "-o", tmp_path / "rig.json", "--json")
    assert code == 0, err
    assert "Traceback" not in err
    st = json.loads((tmp_path / "st.json").read_text())
    rg = json.loads((tmp_path / "rig.json").read_text())
    assert rg["schema_version"] == 2 and rg["kind"] == "rig" and rg["rig"] == {"reference": "main",
                                                                              "cameras": ["main", "tof"]}
    np.testing.assert_allclose(rg["cameras"]["main"]["K"], st["cameras"]["rgb"]["K"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rg["cameras"]["tof"]["K"], st["cameras"]["tof"]["K"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rg["cameras"]["tof"]["extrinsics"]["t_mm"], st["extrinsics"]["tof_to_rgb"]["t_mm"],
                               rtol=0, atol=1e-9)
    assert rg["cameras"]["tof"]["depth_model"]["scale"] == pytest.approx(st["depth_model"]["scale"], abs=1e-12)
    assert json.loads(out)["reference"] == "main"
    # the stereo file carries the v2 rig fields too
    assert st["rig"]["reference"] == "rgb" and st["cameras"]["tof"]["extrinsics"]["to"] == "rgb"
    # and the report reads the rig file
    code, _, err = run_cli("report", tmp_path / "rig.json", "-o", tmp_path / "rep")
    assert code == 0, err


def test_reference_and_options_are_checked(pair_set, tmp_path, run_cli):
    code, _, err = run_cli("calibrate", "rig", pair_set, "--board", BOARD, "-o", tmp_path / "x.json",
                           "--reference", "left")
    assert code == 2 and "--reference: no camera 'left'" in err and not (tmp_path / "x.json").exists()
    code, _, err = run_cli("calibrate", "rig", pair_set, "--board", BOARD, "-o", tmp_path / "x.json",
                           "--lens-model", "tof=pinhole")
    assert code == 2 and "unknown lens model" in err and "Traceback" not in err
    code, _, err = run_cli("calibrate", "rig", pair_set, "--board", BOARD, "-o", tmp_path / "x.json",
                           "--weights", "left=3")
    assert code == 2 and "--weights" in err and not (tmp_path / "x.json").exists()


@pytest.mark.parametrize("cameras, message", [
    ('[cameras.left]\nkind = "lidar"\n', "field 'cameras.left.kind' must be one of color, tof, got 'lidar'"),
    ('[cameras.left]\nkind = "color"\n', "field 'cameras.left.images': folder"),
    ('[cameras.left]\nkind = "color"\nimages = "rgb"\n[cameras.right]\nkind = "color"\nimages = "rgb"\n',
     "field 'cameras.right': folder rgb/ is already camera 'left''s"),
    ('[cameras.left]\nkind = "color"\nimages = "rgb"\nlens = "opencv5"\n', "field 'cameras.left.lens': unknown key"),
    ('[cameras.ir]\nkind = "color"\n', "field 'cameras.ir': a camera name must be a plain word"),
    ('[cameras.left]\nkind = "color"\nimages = "rgb"\nlens_model = "pinhole"\n',
     "field 'cameras.left.lens_model': unknown lens model 'pinhole'"),
    ('cameras = 3\n', "field 'cameras' must hold [cameras.<name>] tables"),
])
def test_bad_camera_declarations_are_one_line_errors(pair_set, tmp_path, run_cli, cameras, message):
    root = tmp_path / "set"
    shutil.copytree(pair_set, root)
    text = (root / "rig.toml").read_text()
    if cameras.startswith("cameras ="):  # a top-level key must come before the first table
        text = cameras + text
    else:
        text = text + "\n" + cameras
    (root / "rig.toml").write_text(text)
    with pytest.raises(InputError) as e:
        load_capture_set(root)
    assert str(root / "rig.toml") in str(e.value) and message in str(e.value), str(e.value)
    code, _, err = run_cli("calibrate", "rig", root, "--board", BOARD, "-o", tmp_path / "out.json")
    assert code == 1 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "out.json").exists()


def test_tof_depth_output_weights_the_stereo_solve(tmp_path, run_cli):
    """Issue 15 end to end: raw frames -> tof-depth (depth, amplitude, confidence) -> a set
    with the colour images -> calibrate stereo weights its depth samples by the confidence
    maps and says so; without them the same set solves unweighted."""
    raw = tmp_path / "raw_set"
    code, _, err = run_cli("synth", raw, "--board", BOARD, "--views", "5", "--seed", "4", "--rgb-size", "640x480",
                           "--tof-size", "160x120", "--raw", "--depth-kind", "radial")
    assert code == 0, err
    out = tmp_path / "tofd"
    code, _, err = run_cli("tof-depth", raw, "-o", out)
    assert code == 0, err
    assert sorted(p.name for p in (out / "confidence").iterdir()) == sorted(p.name for p in (out / "depth").iterdir())
    shutil.copytree(raw / "rgb", out / "rgb")
    code, _, err = run_cli("calibrate", "stereo", out, "--board", BOARD, "-o", tmp_path / "w.json")
    assert code == 0, err
    assert "weighted by their confidence maps" in err
    # registration gates the ToF depth by the same maps, and says so
    code, _, err = run_cli("register", tmp_path / "w.json", out, "-o", tmp_path / "reg")
    assert code == 0, err
    assert "gated by its confidence maps" in err
    shutil.rmtree(out / "confidence")
    code, _, err = run_cli("calibrate", "stereo", out, "--board", BOARD, "-o", tmp_path / "u.json")
    assert code == 0, err
    assert "weighted by their confidence maps" not in err
