"""`tofcal export`: exit codes, Wrote lines, --camera, --force, format conversion."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tofcal.formats import FORMATS, load_any
from tofcal.formats.results import write_results

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "baselines"


def _calib(tmp_path: Path) -> Path:
    d = load_any(EXAMPLES / "opencv_stereo.yaml")
    d.pop("source_format")
    d.pop("source")
    return write_results(tmp_path / "calib.json", d)


def test_export_opencv_writes_and_says_so(tmp_path, run_cli):
    calib = _calib(tmp_path)
    code, out, err = run_cli("export", calib, "--format", "opencv", "-o", tmp_path / "o.yaml")
    assert code == 0, err
    assert out == ""
    wrote = [line for line in err.splitlines() if line.startswith("Wrote ")]
    assert [Path(w[6:]).name for w in wrote] == ["o_tof.yaml", "o_rgb.yaml", "o.yaml"]
    back = load_any(tmp_path / "o.yaml")
    assert back["cameras"]["rgb"]["K"] == load_any(calib)["cameras"]["rgb"]["K"]


def test_export_single_camera_and_force(tmp_path, run_cli):
    calib = _calib(tmp_path)
    target = tmp_path / "tof.yaml"
    code, _, err = run_cli("export", calib, "--format", "ros", "-o", target, "--camera", "tof")
    assert code == 0, err
    assert load_any(target)["cameras"]["tof"]["image_size"] == [320, 240]
    before = target.read_text()
    code, _, err = run_cli("export", calib, "--format", "ros", "-o", target, "--camera", "tof")
    assert code == 1 and "already exists (use --force" in err and len(err.strip().splitlines()) == 1
    assert target.read_text() == before
    code, _, err = run_cli("export", calib, "--format", "ros", "-o", target, "--camera", "tof", "--force")
    assert code == 0 and "Wrote" in err


def test_unknown_format_and_camera_are_usage_errors(tmp_path, run_cli):
    calib = _calib(tmp_path)
    code, _, err = run_cli("export", calib, "--format", "colmap", "-o", tmp_path / "x")
    assert code == 2 and "unknown format 'colmap'" in err and ", ".join(FORMATS) in err
    code, _, err = run_cli("export", calib, "--format", "json", "-o", tmp_path / "x", "--camera", "left")
    assert code == 2 and "unknown camera 'left'; known: tof, rgb, both, all" in err
    assert not (tmp_path / "x").exists()


def test_convert_matlab_baseline_to_mrcal_and_kalibr_refusal(tmp_path, run_cli):
    code, _, err = run_cli("export", EXAMPLES / "matlab_stereo.mat", "--format", "mrcal", "-o", tmp_path / "m.cameramodel")
    assert code == 0, err
    tof = load_any(tmp_path / "m_tof.cameramodel")["cameras"]["tof"]
    np.testing.assert_allclose(tof["K"], [[215.0, 0, 159.25], [0, 215.5, 121.75], [0, 0, 1]], rtol=1e-10)
    # the example cameras have k3 != 0: radtan cannot hold it
    code, _, err = run_cli("export", EXAMPLES / "matlab_stereo.mat", "--format", "kalibr", "-o", tmp_path / "k.yaml")
    assert code == 1 and "radtan has no k3" in err
    assert not (tmp_path / "k.yaml").exists()


def test_bad_input_file_is_one_line(tmp_path, run_cli):
    (tmp_path / "bad.yaml").write_text("hello: world\n")
    code, _, err = run_cli("export", tmp_path / "bad.yaml", "--format", "json", "-o", tmp_path / "o.json")
    assert code == 1 and "bad.yaml: unknown layout" in err and len(err.strip().splitlines()) == 1


def test_failed_export_removes_the_files_it_created(tmp_path, monkeypatch):
    """A later file failing (disk full, say) leaves no partial export behind; a file that
    was there before stays as it was."""
    import tofcal.formats.results as res
    from tofcal.formats import export

    calib = load_any(_calib(tmp_path))
    calib.pop("source_format", None)
    calib.pop("source", None)
    keep = tmp_path / "o_notes.txt"
    keep.write_text("mine")
    real = res.write_text_atomic
    calls = []

    def fail_second(path, text, **kw):
        calls.append(Path(path).name)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real(path, text, **kw)

    monkeypatch.setattr(res, "write_text_atomic", fail_second)
    try:
        export(calib, "ros", tmp_path / "o.yaml")
    except OSError:
        pass
    else:
        raise AssertionError("the export should have failed")
    assert len(calls) == 2
    assert sorted(p.name for p in tmp_path.glob("o*")) == ["o_notes.txt"]
    assert keep.read_text() == "mine"
