"""The recorded real image sets that CI regression-gates, and how each is calibrated.

`python tests/data/real_goldens.py` (re)writes tests/data/golden_<set>.json from a fresh
`tofcal calibrate` of each set in ../shared/data; do it only when the pipeline changes on
purpose, and say why in the commit. The goldens hold numbers only (no images): the sets
themselves stay in ../shared/data (their licenses, see each SOURCE.md).

Gate limits are about three standard errors of each calibration (from the golden's own
`std` fields), so a change within the noise passes and a real drift fails.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

# name: (calibrate arguments after SET, gates)
SETS: dict[str, tuple[list[str], list[str]]] = {
    # Bouguet's MATLAB example: one grey camera, his model (k3 fixed); fx SE 0.09 px
    "bouguet-calib-example": (
        ["single", "--camera", "rgb", "--board", "checkerboard:13x12:30", "--fix-k3"],
        ["rms_px>+10%", "mean_px>+10%", "fx>0.3", "fy>0.3", "cx>0.5", "cy>0.5", "proj_cov_px>0.15"]),
    # webcam + dark 16-bit ToF IR, 9 pairs, no depth: reprojection-only stereo
    # (t SE 0.10 / 0.10 / 0.51 mm, rotation SE 0.054 deg)
    "digua-tof-rgb": (
        ["stereo", "--board", "checkerboard:11x8:30"],
        ["rms_px>+10%", "mean_px>+10%", "proj_cov_px>0.3", "t_mm>1.5", "r_deg>0.16"]),
    # 100x100 ToF IR alone, 20 corners a view, near fronto-parallel: with k1 k2 p1 p2 and
    # fx != fy free the solve crawls along a flat valley toward parallel board planes
    # (measured: 1700 LM iterations, then "degenerate geometry"), so the model is reduced
    # to what such views determine (fx = fy, k1 k2); focal length SE still ~8 px, so the
    # gate is the reprojection error and the covered projection
    "poveryang-tof100": (
        ["single", "--camera", "tof", "--board", "checkerboard:5x4:40", "--fix-k3",
         "--fix-tangential", "--fix-aspect"],
        ["rms_px>+10%", "mean_px>+10%", "proj_cov_px>0.3"]),
    # PrimeSense colour + registered depth, square assumed 28 mm (SOURCE.md): depth model
    # from the board planes (scale SE 0.0012, offset SE 0.36 mm, t SE 0.3 / 0.25 / 0.8 mm)
    "primesense-rgbd-taodu": (
        ["stereo", "--board", "checkerboard:8x6:28"],
        ["rms_px>+10%", "rgb.proj_cov_px>0.3", "t_mm>2.5", "r_deg>0.1", "depth_scale>0.0036",
         "depth_offset_mm>1.1"]),
}


def golden_path(name: str) -> Path:
    return HERE / f"golden_{name}.json"


def calibrate(name: str, set_dir: Path, out: Path) -> int:
    from tofcal.cli import main

    args, _ = SETS[name]
    return main(["-q", "calibrate", args[0], str(set_dir), *args[1:], "-o", str(out), "--force"])


def make(shared: Path) -> None:
    from tofcal.formats.results import read_results, write_results

    for name in SETS:
        out = golden_path(name)
        if calibrate(name, shared / name, out) != 0:
            sys.exit(f"calibrating {name} failed")
        d = read_results(out)
        prov = d.get("provenance", {})
        for i in prov.get("inputs", []):  # paths relative to the shared data folder
            p = Path(i["path"])
            i["path"] = str(p.relative_to(shared)) if p.is_absolute() and shared in p.parents else i["path"]
        prov["command_line"] = ["tofcal", "calibrate", *SETS[name][0][:1], f"../shared/data/{name}",
                                *SETS[name][0][1:], "-o", out.name]
        prov["note"] = "golden for tests/test_regression_realdata.py (tests/data/real_goldens.py)"
        write_results(out, d)
        print(f"Wrote {out}")


if __name__ == "__main__":
    make(HERE.parents[2] / "shared" / "data")
