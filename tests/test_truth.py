"""Ground-truth comparison (tofcal.report.truth): what the demo, tests and benchmarks read."""

import numpy as np
import pytest

from tofcal.report.truth import camera_errors


def _cam(fx=240.0, cx=160.0, k3=0.0):
    return {"K": [[fx, 0, cx], [0, fx, 120.0], [0, 0, 1]], "dist": [-0.1, 0.02, 0, 0, k3],
            "image_size": [320, 240]}


def test_identical_models_agree_everywhere():
    e = camera_errors(_cam(), _cam(), region_px=np.array([[100, 80], [220, 80], [160, 170]]))
    assert e["fx_pct"] == 0 and e["cx_px"] == 0
    assert e["proj_max_px"] < 1e-6 and e["proj_cov_max_px"] < 1e-6


def test_principal_point_shift_shows_in_full():
    e = camera_errors(_cam(cx=160.5), _cam())
    assert e["cx_px"] == pytest.approx(0.5)
    assert e["proj_max_px"] == pytest.approx(0.5, abs=0.02)
    assert "proj_cov_max_px" not in e  # no region given


def test_covered_region_excludes_the_extrapolated_corners():
    """A k3 difference hardly moves the centre but moves the image corners by pixels."""
    centre = np.array([[120, 90], [200, 90], [200, 150], [120, 150]], float)
    e = camera_errors(_cam(k3=-0.05), _cam(), region_px=centre)
    assert e["proj_cov_max_px"] < 0.05
    assert e["proj_max_px"] > 20 * e["proj_cov_max_px"]
