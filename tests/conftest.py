"""Shared fixtures: the real image sets in ../shared/data and CLI helpers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    env = os.environ.get("TOFCAL_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real image sets not found at {d} (set TOFCAL_SHARED_DATA)")
    return d


def real_set(name: str) -> Path:
    """Path of a real set, or skip the test with the reason."""
    d = shared_data_dir() / name
    if not d.is_dir():
        pytest.skip(f"real image set {name} not found at {d}")
    return d


@pytest.fixture(scope="session")
def kinect2_detected(tmp_path_factory):
    """The real Kinect v2 set and its detections (``tofcal detect``, once per session):
    (set folder, detections.json)."""
    from tofcal.cli import main

    root = real_set("kinect2-alberttjc")
    det = tmp_path_factory.mktemp("k2det") / "det.json"
    assert main(["-q", "detect", str(root), "-o", str(det), "-j", "2"]) == 0
    return root, det


@pytest.fixture
def run_cli(capsys):
    """Run the tofcal CLI in-process: returns (exit_code, stdout, stderr)."""
    from tofcal.cli import main

    def _run(*args: str):
        code = main([str(a) for a in args])
        cap = capsys.readouterr()
        return code, cap.out, cap.err

    return _run
