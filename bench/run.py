"""Run the tofcal benchmarks and write bench/results.json and bench/RESULTS.md.

    python bench/run.py            # the full run (a few minutes on 2 cores)
    python bench/run.py --quick    # smaller inputs, under a minute; writes bench/out/quick/

Everything in the output files comes from this run: accuracy against ground truth on
synthetic rigs for tofcal, the OpenCV-only pipeline and mrcal on the same inputs;
efficiency against the Jacobian-predicted errors; detection rate, corner error and speed;
wall time per stage; peak memory; the real image sets; the N-camera rigs against
cv2.calibrateMultiview and mrcal (bench/rig.py); the coded boards and partial views of issue
18 (bench/coded.py); hard IR views made from the real sets against a careful person with OpenCV
(issue 16, bench/hard.py). bench/README.md explains each figure.
Synthetic sets are cached in bench/out/sets/ (re-runs skip the rendering); the detection
stage is run and timed every time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # `python bench/run.py`: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import OUT_DIR, REPO, jsonable, loadavg, log, machine_info, timed  # noqa: E402

CHECKER = "checkerboard:9x6:40"
HOLES = "holes:8x8:70:40:800x600"

#: what each mode runs. main: the default synthetic rig of issue 4 (RGB 1280x960, ToF
#: 320x240, 20 views) over seeds; the sweeps vary one thing at a time on seed 0.
PLANS: dict[str, dict[str, Any]] = {
    "full": {
        "main": {"seeds": [0, 1, 2], "n_views": 20, "tof_size": (320, 240)},
        "views": [10, 40],
        "tof_sizes": [(100, 100), (160, 120), (176, 144), (640, 480)],
        "holes": {"n_views": 20, "tof_size": (320, 240)},
        "efficiency": {"n_seeds": 12, "n_views": 20, "no_depth_seeds": 6},
        "speed": {"sizes": {"1280x960": (1280, 960), "12MP": (4000, 3000)},
                  "n_images": {"1280x960": 3, "12MP": 1}},
        "memory": {"with_detections": [10, 20, 40], "full_run": [40]},
        "realdata": ["bouguet-calib-example", "digua-tof-rgb", "poveryang-tof100", "primesense-rgbd-taodu"],
        # issue 16 (bench/hard.py): hard IR views made from the real sets against a careful person with OpenCV
        "hard": {"kinect2-alberttjc": (6, 7), "poveryang-tof100": (5, 3), "digua-tof-rgb": (3, 3)},
        # issue 12: the N-camera rigs of tofcal.synth_rigs. The phone at scale 0.25: main
        # 1000x750, ultra-wide (fisheye) 500x375, ToF 160x120 (the library scales every camera)
        "rig": [{"rig": "robot", "scale": 1.0, "seeds": [0, 1, 2], "n_views": 20},
                {"rig": "phone", "scale": 0.25, "seeds": [0], "n_views": 20}],
        # issues 13 and 15 (bench/depth.py): synth --raw pair sets (ToF 320x240, RGB 640x480: only the
        # ToF is used), synth --scene --rig robot at full size (1280x960 colour, 176x144 ToF)
        "depth": {"raw": {"seeds": [0, 1, 2], "n_views": 6, "tof_size": (320, 240), "rgb_size": (640, 480)},
                  "scene": {"rig": "robot", "scale": 1.0, "seeds": [0, 1], "n_views": 3},
                  "speed": {"size": (640, 480), "repeats": 5}, "repeats": 3},
        # issue 14 (bench/refine.py): synth --scene --rig phone --ois at a fifth (main 800x600, ToF 128x96)
        # and at half size (main 2000x1500, ToF 320x240); three 12 MP shots (less supersampling): time and accuracy
        "refine": {"sets": [{"scale": 0.2, "seeds": [0, 1], "n_views": 3},
                            {"scale": 0.5, "seeds": [0], "n_views": 2, "flow": ["dis"]}],
                   "speed": {"scale": 1.0, "n_views": 3, "synth": {"supersample": 1, "tof_supersample": 2}}},
        # issue 18 (bench/coded.py): coded boards in RGB and IR, against OpenCV's detector alone;
        # what partial views buy on the pair (20 views as the checkerboard rig, 6 of them partial in the
        # second set, which is also held to the checkerboard rig's accuracy goals, mean over 3 seeds as
        # the checkerboard rows). The board is the checkerboard rig's layout as a ChArUco: 10x7 squares =
        # 9x6 inner corners of 40 mm (checkerboard:9x6:40), 30 mm DICT_4X4 markers, at the same distances
        "coded": {"boards": ["charuco:6x5:50:37:DICT_4X4_50", "charuco:5x4:60:45:DICT_4X4_50",
                             "aprilgrid:4x3:50:0.3", "aprilgrid:3x2:60:0.3"], "n_views": 10, "seed": 0,
                  "rgb_sizes": [(1280, 960)], "ir_sizes": [(320, 240), (160, 120)],
                  # a 160x120 ToF sees the board as large as a 320x240 one from about half as far
                  "near": {"160x120": (380.0, 560.0)},
                  "partial": {"board": "charuco:10x7:40:30:DICT_4X4_50", "n_views": 20, "n_partial": 6,
                              "seeds": [0, 1, 2], "rgb_size": (1280, 960), "tof_size": (320, 240)}},
    },
    "quick": {
        "main": {"seeds": [0], "n_views": 8, "tof_size": (320, 240)},
        "views": [4],
        "tof_sizes": [],
        "holes": None,
        "efficiency": {"n_seeds": 3, "n_views": 10, "no_depth_seeds": 0},
        "speed": {"sizes": {"1280x960": (1280, 960)}, "n_images": {"1280x960": 1}},
        "memory": {"with_detections": [4, 8], "full_run": []},
        "realdata": ["bouguet-calib-example"],
        "hard": {"poveryang-tof100": (2, 6)},
        "rig": [{"rig": "robot", "scale": 1.0, "seeds": [0], "n_views": 8}],
        "depth": {"raw": {"seeds": [0], "n_views": 2, "tof_size": (160, 120), "rgb_size": (320, 240)},
                  "scene": {"rig": "robot", "scale": 0.5, "seeds": [0], "n_views": 1},
                  "speed": {"size": (640, 480), "repeats": 3}, "repeats": 2},
        "refine": {"sets": [{"scale": 0.2, "seeds": [0], "n_views": 1}]},
        "coded": {"boards": ["charuco:6x5:50:37:DICT_4X4_50", "charuco:5x4:60:45:DICT_4X4_50",
                             "aprilgrid:4x3:50:0.3", "aprilgrid:3x2:60:0.3"], "n_views": 4, "seed": 0,
                  "rgb_sizes": [(640, 480)], "ir_sizes": [(320, 240), (160, 120)],
                  "near": {"160x120": (380.0, 560.0)},
                  "partial": {"board": "charuco:10x7:40:30:DICT_4X4_50", "n_views": 12, "n_partial": 4,
                              "seeds": [0], "rgb_size": (640, 480), "tof_size": (320, 240)}},
    },
}


def _cfg(**kw):
    from bench.common import synth_config

    return synth_config(**kw)


def plan_configs(plan: dict[str, Any]) -> dict[str, list]:
    """The synthetic SynthConfigs of each section of ``plan``."""
    m = plan["main"]
    rgb = tuple(m.get("rgb_size", (1280, 960)))
    main = [_cfg(board=CHECKER, n_views=m["n_views"], seed=s, rgb_size=rgb, tof_size=m["tof_size"])
            for s in m["seeds"]]
    s0 = m["seeds"][0]
    views = [_cfg(board=CHECKER, n_views=n, seed=s0, rgb_size=rgb, tof_size=m["tof_size"]) for n in plan["views"]]
    tofs = [_cfg(board=CHECKER, n_views=m["n_views"], seed=s0, rgb_size=rgb, tof_size=t) for t in plan["tof_sizes"]]
    holes = []
    if plan.get("holes"):
        h = plan["holes"]
        holes = [_cfg(board=HOLES, n_views=h["n_views"], seed=s0, rgb_size=rgb, tof_size=h["tof_size"])]
    return {"main": main, "views": views, "tof_sizes": tofs, "holes": holes}


def run(mode: str, *, out_dir: Path, jobs: int | None, sections: set[str],
        plan: dict[str, Any] | None = None, figures_dir: Path | None = None) -> dict[str, Any]:
    """Run the ``sections`` of ``plan`` (default PLANS[mode]); work files go to ``out_dir``,
    figures referenced from RESULTS.md (depth_confidence.png) to ``figures_dir`` (default ``out_dir``).

    Returns the results dict that main() writes to results.json and renders as RESULTS.md.
    """
    from bench import accuracy, detection, realdata, timing
    from bench.common import ensure_sets

    plan = plan or PLANS[mode]
    t_start = time.perf_counter()
    results: dict[str, Any] = {"schema": "tofcal.bench", "schema_version": 1, "mode": mode,
                               "machine": machine_info(), "loadavg_start": loadavg(),
                               "plan": jsonable(plan), "sections": sorted(sections)}
    log(f"mode {mode}; load average {results['loadavg_start']}; output {out_dir}")
    cfgs = plan_configs(plan)
    work = out_dir / "work"
    work.mkdir(parents=True, exist_ok=True)
    sec_t: dict[str, float] = {}
    results["section_times_s"] = sec_t
    need_grid = bool(sections & {"accuracy", "timing", "memory", "detection", "efficiency"})

    # synthetic sets (cached; rendered only when missing)
    t0 = time.perf_counter()
    all_cfgs = [c for k in ("main", "views", "tof_sizes", "holes") for c in cfgs[k]] if need_grid else []
    if "detection" in sections:
        all_cfgs += list(detection.speed_sets(plan["speed"]["sizes"], plan["speed"]["n_images"]).values())
    got = ensure_sets(all_cfgs, jobs=jobs)
    results["synth"] = {"rendered_now": got["rendered"], "revalidated": got["revalidated"],
                        "seconds": time.perf_counter() - t0}

    # the accuracy grid: also the source of the detection, efficiency, timing and memory figures
    rows: dict[str, list[dict[str, Any]]] = {k: [] for k in cfgs}
    kept: dict[str, dict[str, Any]] = {}
    with timed(sec_t, "accuracy_grid"):
        for section in ("main", "views", "tof_sizes", "holes") if need_grid else ():
            for c in cfgs[section]:
                keep: dict[str, Any] = {}
                row = accuracy.evaluate_set(c, jobs=jobs, keep=keep)
                row["section"] = section
                rows[section].append(row)
                kept[accuracy.config_label(row["config"]) + f" seed{c.seed}"] = keep
    all_rows = [r for k in rows for r in rows[k]]
    results["rows"] = all_rows
    results["accuracy"] = accuracy.aggregate(all_rows)

    if "efficiency" in sections:
        with timed(sec_t, "efficiency"):
            results["efficiency"] = _efficiency(plan, rows)

    if "detection" in sections:
        with timed(sec_t, "detection_speed"):
            log("detection speed")
            results["detect_speed"] = detection.detect_speed(plan["speed"]["sizes"], plan["speed"]["n_images"])
            if cfgs["main"]:
                from bench.common import set_dir

                results["detect_one_core"] = detection.one_core_speed(set_dir(cfgs["main"][0]), cfgs["main"][0].board)

    if "timing" in sections and rows["main"]:
        with timed(sec_t, "timing"):
            first = kept[accuracy.config_label(rows["main"][0]["config"]) + f" seed{plan['main']['seeds'][0]}"]
            rep = None
            if first["results"].get("tofcal_depth", {}).get("ok"):
                rep = timing.report_stage(first["results"]["tofcal_depth"]["calib"], capture_root=first["folder"],
                                          out_dir=work / "report")
            rep_s = rep["total"] if rep else None
            results["timing"] = {
                "report_stage_s": rep,
                "end_to_end": timing.end_to_end(rows["main"][0], rep_s),
                "end_to_end_per_seed": [timing.end_to_end(r, rep_s) for r in rows["main"]],
                "views_scaling": timing.scaling(rows["views"] + rows["main"][:1], key="n_views"),
                "tof_scaling": timing.scaling(rows["main"][:1] + rows["tof_sizes"], key="tof_size"),
                "stages_main": timing.stage_table(rows["main"]),
            }

    if "memory" in sections and rows["main"]:
        with timed(sec_t, "memory"):
            results["memory"] = _memory(plan, cfgs, kept, work)

    if "rig" in sections and plan.get("rig"):
        from bench import rig

        with timed(sec_t, "rig"):
            results["rig"] = rig.run_rig(plan["rig"], work=work / "rig", jobs=jobs)

    if "depth" in sections and plan.get("depth"):
        from bench import depth

        with timed(sec_t, "depth"):
            results["depth"] = depth.run_depth(plan["depth"], jobs=jobs, figures_dir=figures_dir or out_dir)

    if "refine" in sections and plan.get("refine"):
        from bench import refine

        with timed(sec_t, "refine"):
            results["refine"] = refine.run_refine(plan["refine"])

    if "coded" in sections and plan.get("coded"):
        from bench import coded

        with timed(sec_t, "coded"):
            results["coded"] = coded.run_coded(plan["coded"], work=work / "coded", jobs=jobs)

    if "hard" in sections and plan.get("hard"):
        from bench import hard
        from bench.common import shared_data_dir

        with timed(sec_t, "hard"):
            log("hard real images (issue 16)")
            results["hard"] = hard.run_hard(shared_data_dir(), {k: tuple(v) for k, v in plan["hard"].items()})

    if "realdata" in sections:
        with timed(sec_t, "realdata"):
            results["realdata"] = realdata.run_all(plan["realdata"], out_dir=work / "realdata", jobs=jobs)

    results["loadavg_end"] = loadavg()
    results["run_time_s"] = time.perf_counter() - t_start
    return results


def _efficiency(plan: dict[str, Any], rows: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    from bench import efficiency

    e = plan["efficiency"]
    tof = plan["main"]["tof_size"]
    out = {"known_noise_depth": efficiency.known_noise(n_seeds=e["n_seeds"], n_views=e["n_views"], tof_size=tof),
           "rendered_depth": efficiency.pooled_z(rows["main"], "tofcal_depth"),
           "rendered_nodepth": efficiency.pooled_z(rows["main"], "tofcal_nodepth")}
    if e.get("no_depth_seeds"):
        out["known_noise_nodepth"] = efficiency.known_noise(n_seeds=e["no_depth_seeds"], n_views=e["n_views"],
                                                            tof_size=tof, use_depth=False)
    return out


def _memory(plan: dict[str, Any], cfgs: dict[str, list], kept: dict[str, dict[str, Any]], work: Path) -> dict[str, Any]:
    from bench import memory
    from bench.common import set_dir, with_views

    base = cfgs["main"][0]
    mem = plan["memory"]
    by_n: dict[int, Path] = {}
    dets: dict[int, Path] = {}
    for n in sorted(set(mem["with_detections"]) | set(mem["full_run"])):
        c = with_views(base, n)
        folder = set_dir(c)
        by_n[n] = folder
        label = next((k for k, v in kept.items() if v.get("folder") == folder), None)
        if label is None:
            continue
        p = work / f"detections-{n}.json"
        kept[label]["ds"].save(p)
        dets[n] = p
    out: dict[str, Any] = {"board": base.board}
    w_det = {n: by_n[n] for n in mem["with_detections"] if n in dets}
    if w_det:
        log(f"memory: tofcal calibrate stereo --detections on {sorted(w_det)} views")
        out["with_detections"] = memory.calibrate_runs(w_det, base.board, out_dir=work / "memory",
                                                       detections={n: dets[n] for n in w_det})
        out["growth_mib_per_view"] = memory.per_view_growth(out["with_detections"])
    if mem["full_run"]:
        log(f"memory: tofcal calibrate stereo (with detection) on {mem['full_run']} views")
        out["full_run"] = memory.calibrate_runs({n: by_n[n] for n in mem["full_run"]}, base.board,
                                                out_dir=work / "memory")
    out["held_per_view_mib"] = memory.held_per_view_mib(base.tof_size, base.rgb_size, base.board_obj.n_points)
    return out


def _dry_run(plan: dict[str, Any]) -> int:
    from bench import detection
    from bench.common import cached_views, set_name

    cfgs = plan_configs(plan)
    cfgs["speed"] = list(detection.speed_sets(plan["speed"]["sizes"], plan["speed"]["n_images"]).values())
    for section, cs in cfgs.items():
        for c in cs:
            n = cached_views(c)
            state = "cached" if n >= c.n_views else f"to render ({n} cached)"
            print(f"{section:10s} {set_name(c)}  {c.n_views:3d} views  {state}")
    from bench.rig import _complete, plan_rig_configs, rig_set_dir, rig_set_name

    for c in plan_rig_configs(plan.get("rig")):
        state = "cached" if _complete(rig_set_dir(c)) else "to render"
        print(f"{'rig':10s} {rig_set_name(c)}  {c.synth.n_views:3d} views  {state}")
    from bench.depth import _cached, depth_set_dir, plan_depth_configs

    for kind, cs in plan_depth_configs(plan.get("depth")).items():
        for c in cs:
            d = depth_set_dir(kind, c)
            print(f"{'depth':10s} {d.parent.name}  {'cached' if _cached(kind, d) else 'to render'}")
    return 0


SECTIONS = ("accuracy", "efficiency", "detection", "timing", "memory", "realdata", "rig", "depth", "refine",
            "coded", "hard")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="tofcal benchmarks (bench/README.md)")
    ap.add_argument("--quick", action="store_true", help="small inputs, under a minute; writes bench/out/quick/")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for results.json and RESULTS.md (default: bench/ for the full run, "
                         "bench/out/quick/ for --quick)")
    ap.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(SECTIONS)}")
    ap.add_argument("--jobs", type=int, default=None, help="worker processes for rendering and detection")
    ap.add_argument("--dry-run", action="store_true", help="list the synthetic sets of the plan and whether "
                    "they are cached, then stop")
    a = ap.parse_args(argv)
    mode = "quick" if a.quick else "full"
    if a.dry_run:
        return _dry_run(PLANS[mode])
    sections = set(SECTIONS) if not a.only else {s.strip() for s in a.only.split(",") if s.strip()}
    bad = sections - set(SECTIONS)
    if bad:
        ap.error(f"unknown section(s) {', '.join(sorted(bad))}; known: {', '.join(SECTIONS)}")
    out_dir = a.out or (REPO / "bench" if mode == "full" else OUT_DIR / "quick")
    if mode == "full" and a.only and a.out is None:
        out_dir = OUT_DIR / "partial"  # a partial run never replaces the committed results
    out_dir.mkdir(parents=True, exist_ok=True)
    work_root = out_dir if out_dir != REPO / "bench" else OUT_DIR / "full"
    results = run(mode, out_dir=work_root, jobs=a.jobs, sections=sections, figures_dir=out_dir)
    from bench.markdown import render

    from tofcal.formats.results import write_text_atomic

    write_text_atomic(out_dir / "results.json", json.dumps(jsonable(results), indent=1, allow_nan=False) + "\n")
    write_text_atomic(out_dir / "RESULTS.md", render(results))
    log(f"done in {results['run_time_s']:.0f} s; wrote {out_dir / 'results.json'} and {out_dir / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
