"""How much the joint solve depends on its random depth-sample draw, and what block means would do.

    PYTHONPATH=$PWD python bench/depth_draws.py [--seed 0] [--draws 6] [--upsample F]

On one default set (``tofcal synth`` pair rig, cached in bench/out/sets/ like the rest of the
bench), the board is detected once (``detect_set``; ``--upsample 1`` searches the IR grid at 1x
instead of the default attempts), then ``calibrate_stereo`` runs on the same corners:

- with depth residuals, the solve's own sampling (500 random board pixels per view, one random
  stream for all views), for draw seeds 0 .. ``--draws`` - 1;
- with depth residuals, every plane-inlier board pixel averaged in b x b blocks
  (b = ceil(sqrt(inliers / 500)), so about 500 blocks per view: the same number of rows), each
  block at its mean pixel and mean depth and weighted by sqrt(pixel count) (the solve's
  per-sample weight multiplies the residual: a block of n pixels has 1/sqrt(n) of one pixel's
  noise). This replaces ``extract_depth_samples`` in the rig solve for the run: a measurement,
  not a mode of the library;
- without depth residuals.

Prints the ToF principal-point error (px), rotation (deg), translation (mm) and the depth
correction's worst error over 0.5-2.5 m (mm) of each against truth.json
(``tofcal.report.truth.compare_to_truth``). tests/test_goals.py asks, on seed 0, for a ToF
principal-point error at most half the --no-depth one: this shows which draws give it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def block_means(extract, *, max_samples: int):
    """A wrapper of ``extract_depth_samples`` that returns block means of all inlier pixels."""

    def wrapped(depth_mm, board, camera, R, t, *, depth_kind, view="", max_samples=max_samples, rng=None, **kw):
        s = extract(depth_mm, board, camera, R, t, depth_kind=depth_kind, view=view, max_samples=0, rng=rng, **kw)
        if not max_samples or s.n <= max_samples or s.confidence is not None:
            return s
        b = int(np.ceil(np.sqrt(s.n / max_samples)))
        u, v = s.pixels_px[:, 0].astype(int) // b, s.pixels_px[:, 1].astype(int) // b
        _, inv, cnt = np.unique(v * (u.max() + 1) + u, return_inverse=True, return_counts=True)
        s.pixels_px = np.column_stack([np.bincount(inv, s.pixels_px[:, 0]) / cnt,
                                       np.bincount(inv, s.pixels_px[:, 1]) / cnt])
        s.measured_mm = np.bincount(inv, s.measured_mm) / cnt
        s.confidence = np.sqrt(cnt.astype(float))  # the solve's per-sample weight
        s.counts["used"] = int(len(cnt))
        return s

    return wrapped


def main(argv=None) -> int:
    from bench.common import read_truth, set_dir, stereo_views, synth_config
    from tofcal.board import Board
    from tofcal.capture import load_capture_set
    from tofcal.detect.stage import detect_set
    from tofcal.report.truth import compare_to_truth
    from tofcal.solve import rig
    from tofcal.solve.stereo import calibrate_stereo, results_dict

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--draws", type=int, default=6)
    ap.add_argument("--upsample", type=float, default=None)
    a = ap.parse_args(argv)
    cfg = synth_config(board="checkerboard:9x6:40", n_views=20, seed=a.seed, rgb_size=(1280, 960),
                       tof_size=(320, 240))
    folder = set_dir(cfg)
    cs, board, truth = load_capture_set(folder), Board.parse(cfg.board), read_truth(folder)
    ds = detect_set(cs, board, progress=False, jobs=1, upsample=a.upsample)
    if a.upsample is not None:  # the RGB corners as the default detection gives them
        rgb = detect_set(cs, board, progress=False, jobs=1, cameras=["rgb"])
        ds.detections = [d for d in ds.detections if d.camera != "rgb"] + rgb.detections

    def solve(use_depth: bool, seed: int = 0) -> str:
        views, rgb_size, tof_size = stereo_views(cs, ds, use_depth=use_depth)
        r = calibrate_stereo(views, board, rgb_size=rgb_size, tof_size=tof_size, use_depth=use_depth,
                             depth_kind=cs.config.depth_kind, seed=seed)
        e = compare_to_truth(results_dict(r, board, all_views=[v.stem for v in cs.views]), truth)
        tof = e["cameras"]["tof"]
        out = f"pp {np.hypot(tof['cx_px'], tof['cy_px']):.4f} px  r {e['r_err_deg']:.4f} deg  t {e['t_err_mm']:.3f} mm"
        return out + (f"  depth {e['depth_err_mm']:.3f} mm" if use_depth else "")

    print(f"set {folder}; IR methods {sorted({d.method for d in ds.found('ir')})}", flush=True)
    for k in range(a.draws):
        print(f"random 500/view, draw {k}: {solve(True, k)}", flush=True)
    orig = rig.extract_depth_samples
    rig.extract_depth_samples = block_means(orig, max_samples=500)
    try:
        print(f"block means (~500/view):   {solve(True)}", flush=True)
    finally:
        rig.extract_depth_samples = orig
    print(f"--no-depth:                {solve(False)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
