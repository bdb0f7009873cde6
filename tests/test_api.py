"""The curated public API (tofcal/__init__.py, docs/api.md): every name resolves, lazily,
and the job entry points run on a capture set without the CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import tofcal


def test_every_public_name_resolves():
    for name in tofcal.__all__:
        assert getattr(tofcal, name) is not None, name
    assert tofcal.solve_rig is tofcal.solve.rig.calibrate_rig
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        tofcal.nope  # noqa: B018


def test_import_is_lazy():
    """``import tofcal`` loads none of the numeric stack (the CLI's --help stays instant)."""
    code = "import sys, tofcal; print(any(m in sys.modules for m in ('numpy', 'cv2', 'scipy')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_calibrate_rig_job_on_a_capture_set(tmp_path):
    """The library job: load, detect, solve, results file; same as the pair job's numbers."""
    board = "checkerboard:9x6:40:480x360"
    cfg = tofcal.SynthConfig(board=board, n_views=6, seed=5, rgb_size=(640, 480), tof_size=(160, 120))
    tofcal.synthesize(cfg, tmp_path / "set")
    notes: list[str] = []
    job = tofcal.calibrate_rig(tmp_path / "set", board, tofcal.RigJobOptions(), on_note=notes.append)
    assert isinstance(job, tofcal.RigCalibration) and job.result.reference == "rgb"
    assert any(n.startswith("solving:") for n in notes)
    tofcal.write_results(tmp_path / "rig.json", job.results)
    back = tofcal.read_results(tmp_path / "rig.json")
    assert back["kind"] == "rig" and tofcal.rig_view(back)["reference"] == "rgb"
    pair = tofcal.calibrate_pair(job.capture_set, board, tofcal.PairJobOptions())
    np.testing.assert_array_equal(pair.result.t_rgb_tof_mm, job.result.t_ref_cam_mm["tof"])
    one = tofcal.calibrate_camera(job.capture_set, "tof", board)
    assert one.results["kind"] == "single" and "tof" in one.results["cameras"]
