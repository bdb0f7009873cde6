"""Capture-set discovery and the loading errors it reports."""

import cv2
import numpy as np
import pytest

from tofcal.capture import check_sizes, load_capture_set, read_depth, read_image
from tofcal.errors import InputError


def _img(path, shape=(48, 64), dtype=np.uint8, value=100):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full(shape, value, dtype))


def test_pairs_by_stem_and_reports_unpaired(tmp_path):
    for s in ("0001", "0002", "0010"):
        _img(tmp_path / "rgb" / f"{s}.png")
    for s in ("0001", "0002"):
        _img(tmp_path / "ir" / f"{s}.png", dtype=np.uint16, value=500)
    cs = load_capture_set(tmp_path)
    assert [v.stem for v in cs.views] == ["0001", "0002", "0010"]
    assert [v.stem for v in cs.paired("rgb", "ir")] == ["0001", "0002"]
    assert len(cs.problems) == 1 and "unpaired stem '0010'" in cs.problems[0]
    assert "0010.png" in cs.problems[0]


def test_natural_sort_and_amplitude_folder(tmp_path):
    for s in ("Image10", "Image2", "Image1"):
        _img(tmp_path / "amplitude" / f"{s}.tif", dtype=np.uint16)
    cs = load_capture_set(tmp_path)
    assert cs.cameras == ["ir"]
    assert [v.stem for v in cs.views] == ["Image1", "Image2", "Image10"]


def test_mixed_sizes_and_bad_files(tmp_path):
    _img(tmp_path / "rgb" / "a.png")
    _img(tmp_path / "rgb" / "b.png")
    _img(tmp_path / "rgb" / "c.png", shape=(60, 80))
    (tmp_path / "rgb" / "d.png").write_bytes(b"")
    (tmp_path / "rgb" / "e.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    (tmp_path / "rgb" / "notes.txt").write_text("hello")
    cs = load_capture_set(tmp_path)
    assert any("notes.txt: not an image format" in p for p in cs.problems)
    lines = check_sizes(cs)
    assert any("c.png: image size 80x60 differs from the 64x48" in line for line in lines)
    assert any("d.png: empty file" in line for line in lines)
    assert any("e.png: unreadable or truncated" in line for line in lines)
    assert all("\n" not in line for line in lines)


def test_missing_and_empty_sets(tmp_path):
    with pytest.raises(InputError, match="no such capture-set folder"):
        load_capture_set(tmp_path / "nope")
    with pytest.raises(InputError, match="not a capture set"):
        load_capture_set(tmp_path)


def test_depth_loading(tmp_path):
    d = np.array([[0, 1000], [2000, 65535]], np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), d)
    mm = read_depth(tmp_path / "d.png", unit_mm=0.5)
    assert np.isnan(mm[0, 0]) and mm[0, 1] == 500.0 and mm[1, 0] == 1000.0
    np.save(tmp_path / "f.npy", np.array([[np.nan, 812.5]], np.float32))
    f = read_depth(tmp_path / "f.npy")
    assert np.isnan(f[0, 0]) and f[0, 1] == 812.5
    cv2.imwrite(str(tmp_path / "d8.png"), np.ones((4, 4), np.uint8))
    with pytest.raises(InputError, match="8-bit depth"):
        read_depth(tmp_path / "d8.png")
    np.save(tmp_path / "c.npy", np.ones((2, 2), np.complex64))
    with pytest.raises(InputError, match="c.npy: expected a 2-D numeric array"):
        read_image(tmp_path / "c.npy")


def test_rig_toml(tmp_path):
    _img(tmp_path / "depth" / "0001.png", dtype=np.uint16)
    (tmp_path / "rig.toml").write_text('board = "checkerboard:9x6:40"\n[depth]\nunit_mm = 0.25\nkind = "radial"\n')
    cs = load_capture_set(tmp_path)
    assert cs.config.board == "checkerboard:9x6:40"
    assert cs.config.depth_unit_mm == 0.25 and cs.config.depth_kind == "radial"
    (tmp_path / "rig.toml").write_text('[depth]\nkind = "spherical"\n')
    with pytest.raises(InputError, match=r"rig.toml: field 'depth.kind'"):
        load_capture_set(tmp_path)
    (tmp_path / "rig.toml").write_text('board = "checkerboard:9x6"\n')
    with pytest.raises(InputError, match=r"rig.toml: field 'board'"):
        load_capture_set(tmp_path)


@pytest.mark.realdata
@pytest.mark.parametrize("name, cameras, n", [
    ("bouguet-calib-example", ["rgb"], 20), ("digua-tof-rgb", ["rgb", "ir"], 9),
    ("poveryang-tof100", ["ir"], 15), ("primesense-rgbd-taodu", ["rgb", "depth"], 19)])
def test_real_sets_load(name, cameras, n):
    from conftest import real_set

    cs = load_capture_set(real_set(name))
    assert cs.cameras == cameras and len(cs.views) == n and not cs.problems
    assert not check_sizes(cs)


def test_decoder_messages_stay_off_stderr(tmp_path, capfd):
    """A truncated PNG: libpng's own 'Read Error' line does not reach stderr, only tofcal's
    one-line error (raised); a good image afterwards still reads, stderr still works."""
    import sys

    import cv2
    import numpy as np

    from tofcal.capture import read_image
    from tofcal.errors import InputError

    good = tmp_path / "good.png"
    rng = np.random.default_rng(0)
    cv2.imwrite(str(good), rng.integers(0, 65535, (120, 160)).astype(np.uint16))
    data = good.read_bytes()
    bad = tmp_path / "bad.png"
    bad.write_bytes(data[: len(data) // 3])
    capfd.readouterr()
    with pytest.raises(InputError, match="unreadable or truncated"):
        read_image(bad)
    assert read_image(good).shape == (120, 160)
    print("still here", file=sys.stderr)
    err = capfd.readouterr().err
    assert "libpng" not in err and "still here" in err
