"""Where the time of `tofcal calibrate stereo` goes, as ratios to anchors timed in the same run.

    PYTHONPATH=$PWD python bench/profile_speed.py [--views 20] [--seed 0] [--repeat 3] [--profile]

On one default-like set (``tofcal synth`` pair rig: checkerboard 9x6 / 40 mm, 1280x960 colour,
320x240 ToF; cached in bench/out/sets/ like the rest of the bench):

- per image kind (colour, IR), on one core (OpenCV at one thread): tofcal's
  ``detect_checkerboard`` against ``cv2.findChessboardCornersSB`` (EXHAUSTIVE |
  NORMALIZE_IMAGE: the OpenCV user's first flags; IR min-max stretched to 8 bits) on the same
  image, best of ``--repeat`` per image in CPU time (process_time: on a loaded machine the
  work, not the waiting for a core); median corner error against the true projections and
  the number found, for both;
- per stage, as the bench's Time section does: detect (``detect_set``, default jobs and
  ``jobs=1`` side by side: the default uses every core, so read its wall-time ratio on an
  otherwise idle machine only), the joint
  solve with depth, the report stage (bench.timing.report_stage), against the OpenCV-only
  pipeline (the faster of its two variants, bench.solvers), best of ``--repeat`` each, in wall
  time and in CPU time (this process and its joined children: the detection workers);
- with ``--profile``: cProfile of the in-process detection of a few views of each kind, the
  solve and the report, top functions by cumulative and internal time (stderr).

The machine may be shared: read the ratios, not the seconds.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def _best(fn, repeat: int, clock=time.perf_counter):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = clock()
        out = fn()
        best = min(best, clock() - t0)
    return best, out


def _cpu() -> float:
    """CPU seconds of this process and its waited-for children (the detection workers are
    joined when detect_set returns): on a loaded machine the work done, without the waiting."""
    import resource

    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def _sb(img8, board):
    import cv2

    cv2.setRNGSeed(0x7f4a)
    ok, c = cv2.findChessboardCornersSB(img8, board.pattern_size,
                                        flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_NORMALIZE_IMAGE)
    return c.reshape(-1, 2).astype(float) if ok else None


def per_image(cs, truth, board, *, repeat: int) -> dict:
    """Per kind: summed best-of times of tofcal and SB, their ratio, found, median error."""
    import cv2

    from bench.detection import _median_err
    from bench.solvers import _minmax8
    from tofcal.capture import read_image
    from tofcal.detect.checkerboard import detect_checkerboard

    cv2.setNumThreads(1)
    tv = {v["view"]: v for v in truth["views"]}
    out = {}
    for cam, key in (("rgb", "rgb_points_px"), ("ir", "tof_points_px")):
        t_tc, t_sb, e_tc, e_sb, methods = [], [], [], [], {}
        for v in cs.views:
            img = read_image(v.path(cam))
            true = np.asarray(tv[v.stem][key], float)
            dt, det = _best(lambda: detect_checkerboard(img, board, camera=cam, view=v.stem), repeat,
                            time.process_time)
            t_tc.append(dt)
            if det.found:
                methods[det.method] = methods.get(det.method, 0) + 1
                e_tc.append(np.linalg.norm(det.points_px - true[det.ids], axis=1))
            img8 = _minmax8(img)
            dt, pts = _best(lambda: _sb(img8, board), repeat, time.process_time)
            t_sb.append(dt)
            e = _median_err(pts, true, board)
            if e is not None:
                e_sb.append(e)
        allerr = np.concatenate(e_tc) if e_tc else np.zeros(0)
        out[cam] = {"n": len(t_tc), "tofcal_s_per_image": float(np.mean(t_tc)),
                    "sb_s_per_image": float(np.mean(t_sb)), "ratio_tofcal_sb": float(np.sum(t_tc) / np.sum(t_sb)),
                    "tofcal_found": len(e_tc), "sb_found": len(e_sb),
                    "tofcal_median_err_px": float(np.median(allerr)) if allerr.size else None,
                    "tofcal_p95_err_px": float(np.percentile(allerr, 95)) if allerr.size else None,
                    "sb_median_err_px": float(np.median(e_sb)) if e_sb else None,
                    "methods": methods, "tofcal_times_s": [round(t, 4) for t in t_tc]}
    cv2.setNumThreads(-1)
    return out


def _best2(fn, repeat: int):
    """(best wall s, best CPU s, result) over ``repeat`` runs."""
    wall = cpu = float("inf")
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), _cpu()
        out = fn()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, _cpu() - c0)
    return wall, cpu, out


def stages(cs, board, folder, *, repeat: int, work: Path) -> dict:
    from bench import solvers, timing
    from bench.common import read_truth
    from bench.detection import detection_stats
    from tofcal.detect.stage import detect_set

    # detection with one process (--jobs 1) and with the default (one per core), side by side:
    # the default spends both cores, so its wall time is the one the goal is read on only
    # when the machine is otherwise idle; the CPU time says what the work costs
    t_det1, c_det1, _ = _best2(lambda: detect_set(cs, board, progress=False, jobs=1), repeat)
    t_det, c_det, ds = _best2(lambda: detect_set(cs, board, progress=False), repeat)
    t_sol, c_sol, sol = _best2(lambda: solvers.tofcal_stereo(cs, ds, board, use_depth=True), repeat)
    if not sol.get("ok"):
        raise SystemExit(f"tofcal solve failed: {sol.get('error')}")
    t_rep, c_rep, _ = _best2(lambda: timing.report_stage(sol["calib"], capture_root=folder,
                                                          out_dir=work / "report"), repeat)
    t_cv, c_cv, cv = _best2(lambda: solvers.opencv_pipeline(cs, board), repeat)
    t_cvf, c_cvf, cvf = _best2(lambda: solvers.opencv_pipeline_flag_search(cs, board), repeat)
    cv_best = min(t for t, r in ((t_cv, cv), (t_cvf, cvf)) if r.get("ok"))
    cv_best_cpu = min(t for t, r in ((c_cv, cv), (c_cvf, cvf)) if r.get("ok"))
    from tofcal.report.truth import compare_to_truth

    truth = read_truth(folder)
    cmp = compare_to_truth(sol["calib"], truth)
    total, total_cpu = t_det + t_sol + t_rep, c_det + c_sol + c_rep
    return {"detect_s": t_det, "solve_s": t_sol, "report_s": t_rep, "total_s": total,
            "opencv_s": t_cv, "opencv_flags_s": t_cvf, "opencv_best_s": cv_best,
            "ratio": total / cv_best, "ratio_without_report": (t_det + t_sol) / cv_best,
            "detect_jobs1_s": t_det1, "ratio_without_report_jobs1": (t_det1 + t_sol) / cv_best,
            "cpu_s": {"detect": c_det, "solve": c_sol, "report": c_rep, "total": total_cpu,
                      "opencv": c_cv, "opencv_flags": c_cvf, "opencv_best": cv_best_cpu,
                      "ratio": total_cpu / cv_best_cpu, "ratio_without_report": (c_det + c_sol) / cv_best_cpu,
                      "detect_jobs1": c_det1, "ratio_without_report_jobs1": (c_det1 + c_sol) / cv_best_cpu},
            "detection": {c: {k: e[k] for k in ("found", "total", "median_err_px", "p95_err_px")}
                          for c, e in detection_stats(ds, truth, board).items()},
            "accuracy": {"t_err_mm": cmp.get("t_err_mm"), "r_err_deg": cmp.get("r_err_deg"),
                         "depth_err_mm": cmp.get("depth_err_mm")}}, ds, sol


def profile(cs, board, ds, sol, folder, work: Path, *, n_views: int = 4, top: int = 25) -> None:
    from bench import solvers, timing
    from tofcal.capture import read_image
    from tofcal.detect.checkerboard import detect_checkerboard

    def show(title, fn):
        pr = cProfile.Profile(time.process_time)  # CPU time: the load of other processes left out
        pr.enable()
        fn()
        pr.disable()
        for key in ("cumulative", "tottime"):
            s = io.StringIO()
            pstats.Stats(pr, stream=s).sort_stats(key).print_stats(top)
            print(f"==== {title} by {key}\n{s.getvalue()}", file=sys.stderr)

    import cv2

    cv2.setNumThreads(1)
    for cam in ("rgb", "ir"):
        imgs = [read_image(v.path(cam)) for v in cs.views[:n_views]]
        show(f"detect {cam} x{n_views}", lambda: [detect_checkerboard(i, board, camera=cam) for i in imgs])
    cv2.setNumThreads(-1)
    show("solve", lambda: solvers.tofcal_stereo(cs, ds, board, use_depth=True))
    show("report", lambda: timing.report_stage(sol["calib"], capture_root=folder, out_dir=work / "report"))


def main(argv=None) -> int:
    from bench.common import OUT_DIR, loadavg, read_truth, set_dir, synth_config
    from tofcal.board import Board
    from tofcal.capture import load_capture_set

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--skip", default="", help="comma-separated: images, stages")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    cfg = synth_config(board="checkerboard:9x6:40", n_views=a.views, seed=a.seed, rgb_size=(1280, 960),
                       tof_size=(320, 240))
    folder = set_dir(cfg)
    cs = load_capture_set(folder)
    truth = read_truth(folder)
    board = Board.parse(cfg.board)
    work = OUT_DIR / "profile_speed"
    work.mkdir(parents=True, exist_ok=True)
    skip = set(a.skip.split(","))
    res = {"set": str(folder), "loadavg_start": loadavg()}
    if "images" not in skip:
        res["per_image"] = per_image(cs, truth, board, repeat=a.repeat)
        for cam, e in res["per_image"].items():
            print(f"{cam}: tofcal {e['tofcal_s_per_image']:.4f} s/image, SB {e['sb_s_per_image']:.4f} s/image, "
                  f"ratio {e['ratio_tofcal_sb']:.2f}; found {e['tofcal_found']}/{e['n']} (SB {e['sb_found']}); "
                  f"median err {e['tofcal_median_err_px']:.4f} px p95 {e['tofcal_p95_err_px']:.4f} "
                  f"(SB {e['sb_median_err_px']}); {e['methods']}", flush=True)
    if "stages" not in skip or a.profile:
        st, ds, sol = stages(cs, board, folder, repeat=a.repeat, work=work)
        res["stages"] = st
        print(f"calibrate stereo (detect + solve) / OpenCV-only pipeline, wall: {st['ratio_without_report']:.3f} "
              f"(default jobs), {st['ratio_without_report_jobs1']:.3f} (--jobs 1); CPU: "
              f"{st['cpu_s']['ratio_without_report']:.3f} / {st['cpu_s']['ratio_without_report_jobs1']:.3f}",
              flush=True)
        print(f"detect {st['detect_s']:.2f} (--jobs 1: {st['detect_jobs1_s']:.2f}) solve {st['solve_s']:.2f} report {st['report_s']:.2f} = "
              f"{st['total_s']:.2f} s; OpenCV {st['opencv_s']:.2f} / flags {st['opencv_flags_s']:.2f}; "
              f"ratio {st['ratio']:.3f} (without report {st['ratio_without_report']:.3f})", flush=True)
        c = st["cpu_s"]
        print(f"CPU s: detect {c['detect']:.2f} solve {c['solve']:.2f} report {c['report']:.2f} = {c['total']:.2f}; "
              f"OpenCV {c['opencv']:.2f} / flags {c['opencv_flags']:.2f}; ratio {c['ratio']:.3f} "
              f"(without report {c['ratio_without_report']:.3f})", flush=True)
        print(f"detection {json.dumps(st['detection'])}\naccuracy {json.dumps(st['accuracy'])}", flush=True)
        if a.profile:
            profile(cs, board, ds, sol, folder, work)
    res["loadavg_end"] = loadavg()
    print(f"load average {res['loadavg_start']} -> {res['loadavg_end']}")
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
