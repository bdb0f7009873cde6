"""RESULTS.md from a results dict: readable tables, every number from the run."""

from __future__ import annotations

from typing import Any

from .accuracy import SINGLE_METHODS, STEREO_METHODS
from .goals import evaluate


def _f(x: Any, fmt: str = "{:.3g}") -> str:
    if x is None:
        return "–"
    try:
        return fmt.format(x)
    except (ValueError, TypeError):
        return str(x)


def _ms(s: dict[str, Any] | None, fmt: str = "{:.3g}") -> str:
    """mean ± std of a summary (just the value for n = 1)."""
    if not s or s.get("mean") is None:
        return "–"
    if s.get("n", 0) > 1:
        return f"{_f(s['mean'], fmt)} ± {_f(s['std'], fmt)}"
    return _f(s["mean"], fmt)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out + [""]


def _verdict(p: bool | None) -> str:
    return {True: "**pass**", False: "**FAIL**", None: "not measured"}[p]


def render(results: dict[str, Any]) -> str:
    L: list[str] = []
    mach = results["machine"]
    L += [f"# tofcal benchmark results ({results['mode']} run)", "",
          "Written by `python bench/run.py" + (" --quick" if results["mode"] == "quick" else "") + "` "
          "(bench/README.md explains every figure). Every number below comes from this run.", ""]
    la0, la1 = results.get("loadavg_start"), results.get("loadavg_end")
    cores = mach.get("cores") or 1
    loaded = any(la and la[0] > 0.75 * cores for la in (la0, la1))
    L += ["## Machine", ""]
    L += _table(["", ""], [
        ["date", mach["date_utc"]], ["CPU", mach["cpu_model"]], ["cores", str(mach["cores"])],
        ["RAM", f"{mach['ram_gb']} GB"], ["OS", mach["os"]],
        ["python / numpy / opencv / scipy / mrcal", f"{mach['python']} / {mach['numpy']} / {mach['opencv']} / "
                                                   f"{mach['scipy']} / {mach['mrcal']}"],
        ["tofcal", f"{mach['tofcal']} (git {mach['git_commit']}{', uncommitted changes' if mach['git_dirty'] else ''})"],
        ["load average (1/5/15 min) at start / end", f"{la0} / {la1}"],
        ["run time", f"{results['run_time_s']:.0f} s (synthetic rendering: {results['synth']['seconds']:.0f} s, "
                     f"{len(results['synth']['rendered_now'])} set(s) rendered now, "
                     f"{len(results['synth'].get('revalidated', {}))} re-checked after a rendering-code change, "
                     f"the rest cached)"],
        ["time per section", ", ".join(f"{k} {v:.0f} s" for k, v in results.get("section_times_s", {}).items())],
    ])
    if loaded:
        L += [f"**The machine was loaded during this run** (1-minute load average above "
              f"{0.75 * cores:.1f} on {cores} cores at the start or end): wall times are pessimistic.", ""]
    if results["mode"] == "quick":
        L += ["**Quick run**: fewer seeds and views than the goals' configuration; the verdicts below "
              "are indicative only. The committed numbers come from the full run.", ""]

    goals = evaluate(results)
    L += ["## Headline (issue 7)", ""]
    L += [f"- {g['goal']}: **{g['measured_text']}** (goal {g['target']}: {_verdict(g['pass'])})"
          for g in goals if g["issue"] == "7"]
    n_pass = sum(g["pass"] is True for g in goals)
    n_fail = sum(g["pass"] is False for g in goals)
    L += [f"- all goals: {n_pass} pass, {n_fail} fail, {len(goals) - n_pass - n_fail} not measured", ""]
    L += ["## Goals", ""]
    L += _table(["goal", "issue", "measured", "target", "verdict", "note"],
                [[g["goal"], g["issue"], g["measured_text"], g["target"], _verdict(g["pass"]), g["note"]]
                 for g in goals])

    agg = results.get("accuracy", {})
    if agg:
        L += _accuracy(results, agg)
    if results.get("efficiency"):
        L += _efficiency(results["efficiency"])
    L += _detection(results)
    if results.get("timing"):
        L += _timing(results["timing"])
    if results.get("memory"):
        L += _memory(results["memory"])
    if results.get("rig"):
        L += _rig(results, goals)
    if results.get("depth"):
        L += _depth(results, goals)
    if results.get("coded"):
        L += _coded(results["coded"])
    if results.get("refine"):
        L += _refine(results["refine"])
    if results.get("hard"):
        L += _hard(results["hard"])
    if results.get("realdata"):
        L += _realdata(results["realdata"])
    return "\n".join(L).rstrip() + "\n"


def _hard(hd: dict[str, Any]) -> list[str]:
    """Issue 16: hard IR views made from the real sets, tofcal against a careful person with OpenCV."""
    from bench.hard import markdown

    return ["## Hard real images (issue 16, bench/hard.py)", "",
            "Views made from the real IR sets (tests/hard_images.py: a saturated hot spot on or beside the board, "
            "a quarter to a half of the board cut off, the exposure / 8-32 with read noise, combinations); found = "
            "every corner (a cut board: 90 % of those one spacing inside the image) within 1.5 px of the reference "
            "(tofcal's corners in the untouched image) and none farther; tofcal's ids must be the reference's, the "
            "person's are assigned by nearest corner. RMS against the reference.", "",
            markdown(hd.get("table", [])), ""]


def _refine(r: dict[str, Any]) -> list[str]:
    L = ["## Floating (OIS) camera: tofcal refine (issue 14)", "",
         "Per shot of `tofcal synth --scene --rig phone --ois` sets: errors of the main camera against the shot's "
         "truth for the refined camera (`refine_shot`), the offline calibration and cv2.solvePnPRansac with the "
         "offline K (pose only); projection = true 3-D points over the image reprojected with each camera (RMS / "
         "99th percentile, px). Mean over shots (max).", ""]
    rows = []
    for e in r.get("entries", []) + ([r["speed"]] if r.get("speed") else []):
        for fm in ("dis", "farneback"):
            a = e.get(fm) or {}
            if not a.get("methods"):
                continue
            for m in ("refined", "offline", "pnp"):
                x = a["methods"][m]
                mm = lambda k, f="{:.3f}": f"{_f(x[k]['mean'], f)} ({_f(x[k]['max'], f)})"  # noqa: E731
                rows.append([f"x{e['scale']:g}", fm if m == "refined" else "", m, mm("pp_err_px"),
                             mm("f_err_rel", "{:.5f}"), mm("rot_err_deg", "{:.4f}"), mm("proj_rms_px"),
                             mm("proj_p99_px"), _f(a["time_s"]["mean"], "{:.1f}") if m == "refined" else ""])
    L += _table(["scale", "flow", "method", "pp err (px)", "f err (rel)", "rot err (deg)", "proj RMS (px)",
                 "proj p99 (px)", "time / shot (s)"], rows)
    return L


# --- sections ----------------------------------------------------------------------------------

def _accuracy(results: dict[str, Any], agg: dict[str, Any]) -> list[str]:
    L = ["## Accuracy against ground truth", "",
         "Synthetic rigs rendered by `tofcal.synth` (RGB 1280x960; errors are |estimate - truth|, mean ± std "
         "over seeds; depth = worst error of the corrected depth over 0.5-2.5 m; IR views = views whose IR "
         "corners the method used).", ""]
    for label, g in agg.items():
        L += [f"### {label} (seeds {', '.join(map(str, g['seeds']))})", ""]
        rows = []
        for m, e in g["stereo"].items():
            if not e["n_ok"]:
                err = "; ".join(sorted({str(x) for x in e["errors_failed"] if x}))[:160]
                rows.append([STEREO_METHODS[m], ("n/a: " if e.get("not_applicable") else "failed: ") + err]
                            + ["–"] * 8)
                continue
            me = e["metrics"]
            rows.append([STEREO_METHODS[m], _ms(me.get("t_err_mm"), "{:.3f}"), _ms(me.get("r_err_deg"), "{:.4f}"),
                         _ms(me.get("tof_fx_pct"), "{:.3f}"), _ms(me.get("tof_pp_px"), "{:.3f}"),
                         _ms(me.get("rgb_fx_pct"), "{:.4f}"), _ms(me.get("rgb_pp_px"), "{:.3f}"),
                         _ms(me.get("depth_err_mm"), "{:.2f}"), _ms(e.get("ir_views"), "{:.0f}"),
                         _ms(e.get("time_s"), "{:.1f}")])
        L += _table(["method", "t err (mm)", "r err (deg)", "ToF fx err (%)", "ToF pp err (px)",
                     "RGB fx err (%)", "RGB pp err (px)", "depth err (mm)", "IR views", "time (s)"], rows)
        srows = []
        for cam in ("rgb", "tof"):
            for m, e in g["single"].get(cam, {}).items():
                me = e["metrics"]
                srows.append([cam, SINGLE_METHODS[m], _ms(me["fx_pct"], "{:.4f}"), _ms(me["fy_pct"], "{:.4f}"),
                              _ms(me["cx_px"], "{:.3f}"), _ms(me["cy_px"], "{:.3f}"),
                              _ms(me["proj_max_px"], "{:.3f}"), _ms(e["rms_px"], "{:.4f}"), _ms(e["time_s"], "{:.2f}")])
        if srows:
            L += ["Single-camera intrinsics on the same (tofcal) detections:", ""]
            L += _table(["camera", "solver", "fx err (%)", "fy err (%)", "cx err (px)", "cy err (px)",
                         "max projection diff (px)", "RMS (px)", "time (s)"], srows)
    return L


def _efficiency(eff: dict[str, Any]) -> list[str]:
    L = ["## Efficiency against the Jacobian-predicted errors", "",
         "Ratio = RMS of (estimate - truth) over seeds / mean predicted standard error; ~1 means the solve "
         "is as precise as its Jacobian says (Cramer-Rao) and its standard errors are honest. "
         "Pooled = RMS of (error / predicted std) over every seed and parameter.", ""]
    for key, title in (("known_noise_depth", "known corner noise (true projections + Gaussian noise), with depth"),
                       ("known_noise_nodepth", "known corner noise, --no-depth"),
                       ("rendered_depth", "rendered images (detector in the loop), with depth"),
                       ("rendered_nodepth", "rendered images, --no-depth")):
        e = eff.get(key)
        if not e or not e.get("per_param"):
            continue
        extra = ""
        if "sigmas" in e:
            s = e["sigmas"]
            extra = (f" Noise: RGB {s['rgb_px']} px, IR {s['tof_px']} px, depth {s['depth_mm']} mm; "
                     f"{e['n_ok']}/{e['n_seeds']} seeds solved, {e['n_views']} views; "
                     f"solve {_ms(e.get('solve_time_s'), '{:.1f}')} s.")
        L += [f"### {title}", "", f"Pooled ratio **{_f(e['pooled_z_rms'], '{:.2f}')}** over {e['n_z']} "
              f"values; median per-parameter ratio {_f(e['median_ratio'], '{:.2f}')}, max "
              f"{_f(e['max_ratio'], '{:.2f}')}.{extra}", ""]
        rows = [[k, str(v["n"]), _f(v["rms_err"], "{:.3g}"), _f(v["mean_err"], "{:.3g}"), _f(v["std_pred"], "{:.3g}"),
                 _f(v["ratio"], "{:.2f}")] for k, v in e["per_param"].items()]
        L += _table(["parameter", "n", "RMS error", "mean error (bias)", "predicted std", "ratio"], rows)
    return L


def _detection(results: dict[str, Any]) -> list[str]:
    L: list[str] = []
    rows = results.get("rows", [])
    if rows:
        L += ["## Detection", "",
              "Per synthetic set: tofcal's detector (`tofcal.detect.stage.detect_set`) against the true "
              "projections, and how many views the OpenCV-only pipeline's own detection "
              "(min-max IR, findChessboardCornersSB) found. Pull = consistent scale-like pull toward the "
              "board centre at the outermost corner; shift = consistent common shift (both averaged over views, "
              "outlier corners > 1 px left out). Wrong grid = median corner error > 1 px (flipped or misplaced).", ""]
        L += ["Detection rate by board and resolution (pooled over seeds; the view-count sweep, whose "
              "images repeat those of seed 0, left out):", ""]
        pooled: dict[str, dict[str, list[int]]] = {}
        for r in rows:
            if r.get("section") == "views":
                continue
            c = r["config"]
            lab = f"{c['board'].split(':')[0]} ToF {c['tof_size'][0]}x{c['tof_size'][1]}"
            p = pooled.setdefault(lab, {})
            for cam, d in r["detection"].items():
                p.setdefault(f"tofcal {cam}", [0, 0])
                p[f"tofcal {cam}"][0] += d["found"]
                p[f"tofcal {cam}"][1] += d["total"]
                for var, name in (("opencv", "OpenCV-only"), ("opencv_flags", "OpenCV flag search")):
                    n = _cv_found(r, var, cam)
                    if n is not None:
                        k = f"{name} {cam}"
                        p.setdefault(k, [0, 0])
                        p[k][0] += n
                        p[k][1] += d["total"]
        cols = ["tofcal rgb", "tofcal ir", "tofcal depth", "OpenCV-only rgb", "OpenCV-only ir",
                "OpenCV flag search rgb", "OpenCV flag search ir"]
        L += _table(["set"] + cols, [[lab] + [f"{p[k][0]}/{p[k][1]} ({p[k][0] / p[k][1]:.0%})" if k in p and p[k][1]
                                              else "–" for k in cols] for lab, p in pooled.items()])
        t = []
        for r in rows:
            c = r["config"]
            lab = f"{c['board'].split(':')[0]} tof{c['tof_size'][0]}x{c['tof_size'][1]} {c['n_views']}v s{c['seed']}"
            for cam, d in r["detection"].items():
                ocv = _cv_found(r, "opencv", cam)
                t.append([lab, cam, f"{d['found']}/{d['total']}", f"{ocv}/{d['total']}" if ocv is not None else "–",
                          _f(d.get("median_err_px"), "{:.4f}"), _f(d.get("p95_err_px"), "{:.3f}"),
                          _f(d.get("pull_px"), "{:.4f}"), _f(d.get("shift_px"), "{:.4f}"),
                          f"{d.get('n_wrong', 0)} / {d.get('n_outlier_corners', 0)}",
                          ", ".join(f"{k} {v}" for k, v in sorted(d.get("methods", {}).items())),
                          _f(d.get("time_per_image_s"), "{:.2f}")])
        L += _table(["set", "camera", "tofcal found", "OpenCV-only found", "median err (px)", "p95 err (px)",
                     "pull (px)", "shift (px)", "wrong grids / outlier corners", "methods", "s/image"], t)
    sp = results.get("detect_speed")
    if sp:
        L += ["### Detection time per RGB image", "",
              "Each detector once per image; tofcal's on the colour image (grey conversion included), "
              "OpenCV's on the grey image, at OpenCV's default thread count; median corner error against "
              "the true projections. Images: `synth` = tofcal.synth views (lens distortion, 0.6 px blur); "
              "`detect_speed.render` = the detection helper's bench/detect_speed.py image (pinhole, 1.5 px blur).", ""]
        t = []
        for name, s in sp.items():
            for key, d in s.items():
                if not isinstance(d, dict) or "label" not in d:
                    continue
                for src, b in d.get("by_source", {}).items():
                    t.append([f"{name} ({s['size'][0]}x{s['size'][1]})", src, d["label"], _f(b["time_s"], "{:.3f}"),
                              f"{b['found']}/{b['n']}", _f(b["median_err_px"], "{:.4f}")])
        L += _table(["image", "source", "detector", "time (s/image)", "found", "median err (px)"], t)
    oc = results.get("detect_one_core")
    if oc:
        L += ["### Detection time per image on one core (issue 16)", "",
              f"The colour and IR images of the first main set ({oc['n_views']} views), OpenCV at one thread, "
              f"best of {oc['repeats']} per image: wall time, and CPU time (the work without the waiting for a "
              "core when the machine is shared). The anchor: findChessboardCornersSB (EXHAUSTIVE | "
              "NORMALIZE_IMAGE, min-max 8-bit) on the same images; its found count is OpenCV's.", ""]
        t = []
        for cam, label in (("rgb", "colour"), ("ir", "IR")):
            d = oc.get(cam)
            if not d:
                continue
            t.append([f"{label} {d['size'][0]}x{d['size'][1]}", _f(d["time_s"], "{:.3f}"), _f(d["cpu_s"], "{:.3f}"),
                      _f(d["sb_time_s"], "{:.3f}"), _f(d["sb_cpu_s"], "{:.3f}"), _f(d["ratio_wall"], "{:.2f}"),
                      _f(d["ratio_cpu"], "{:.2f}"), f"{d['found']}/{d['n']}", f"{d['sb_found']}/{d['n']}",
                      _f(d["median_err_px"], "{:.4f}"), _f(d["p95_err_px"], "{:.3f}")])
        L += _table(["images", "tofcal (s/image)", "tofcal CPU (s)", "SB (s/image)", "SB CPU (s)",
                     "tofcal / SB (wall)", "tofcal / SB (CPU)", "tofcal found", "SB found",
                     "tofcal median err (px)", "tofcal p95 err (px)"], t)
    return L


def _cv_found(row: dict[str, Any], variant: str, cam: str) -> int | None:
    """Views in which an OpenCV-only variant found the board (0 when it failed for lack of them)."""
    e = row["stereo"].get(variant, {})
    if cam not in ("rgb", "ir") or not e or e.get("not_applicable"):
        return None
    if e.get("ok"):
        return int(e["n_views"]["rgb" if cam == "rgb" else "tof"])
    import re

    m = re.search(r"found in only (\d+) (RGB|IR) views", e.get("error") or "")
    if m and m.group(2).lower() == ("rgb" if cam == "rgb" else "ir"):
        return int(m.group(1))
    return None


def _timing(tm: dict[str, Any]) -> list[str]:
    L = ["## Time", ""]
    e = tm.get("end_to_end", {})
    if e:
        st = e["stages_s"]
        L += ["End to end on the first main set (in-process library calls, as the CLI makes them):", ""]
        L += _table(["stage", "tofcal (s)"], [[k, _f(v, "{:.2f}")] for k, v in st.items()]
                    + [["**total**", _f(e.get("tofcal_total_s"), "{:.2f}")],
                       [f"OpenCV-only pipeline ({e.get('opencv_variant') or 'failed'}: its detection + calibrateCamera x2 "
                        f"+ stereoCalibrate + depth fit; the faster working variant)", _f(e.get("opencv_total_s"), "{:.2f}")],
                       ["**ratio tofcal / OpenCV**", _f(e.get("ratio"), "{:.2f}")],
                       ["ratio without the report stage (detect + solve: what `tofcal calibrate stereo` runs; "
                        "the OpenCV-only pipeline makes no report either) / OpenCV",
                        _f(e.get("calibrate_ratio"), "{:.2f}")]])
    per = tm.get("end_to_end_per_seed", [])
    if len(per) > 1:
        L += _table(["seed", "tofcal total (s)", "OpenCV (s)", "ratio", "ratio without the report"],
                    [[str(p["config"]["seed"]), _f(p["tofcal_total_s"], "{:.2f}"), _f(p["opencv_total_s"], "{:.2f}"),
                      _f(p["ratio"], "{:.2f}"), _f(p.get("calibrate_ratio"), "{:.2f}")] for p in per])
    rep = tm.get("report_stage_s")
    if rep:
        L += [f"Report stage: summary {_f(rep['summary'], '{:.2f}')} s, {rep['n_plots']} plots "
              f"{_f(rep['plots'], '{:.2f}')} s, HTML/JSON/MD {_f(rep['write'], '{:.2f}')} s.", ""]
    for key, title in (("views_scaling", "Growth with the number of views"),
                       ("tof_scaling", "Growth with the ToF resolution")):
        pts = tm.get(key) or []
        if len(pts) < 1:
            continue
        L += [f"### {title}", ""]
        L += _table(["views", "ToF size", "detect (s)", "detect per view (s)", "solve with depth (s)",
                     "solve --no-depth (s)", "OpenCV pipeline (s)", "OpenCV, flag search (s)"],
                    [[str(p["n_views"]), "x".join(map(str, p.get("tof_size") or [])) or "–", _f(p["detect_s"], "{:.1f}"),
                      _f(p["detect_per_view_s"], "{:.2f}"), _f(p["solve_depth_s"], "{:.2f}"),
                      _f(p["solve_nodepth_s"], "{:.2f}"), _f(p["opencv_s"], "{:.1f}"),
                      _f(p.get("opencv_flags_s"), "{:.1f}")] for p in pts])
    return L


def _memory(mem: dict[str, Any]) -> list[str]:
    L = ["## Memory", "", "Peak RSS of `tofcal calibrate stereo` run as a subprocess under GNU `time -v` "
         "(see bench/memory.py).", ""]
    rm = mem.get("remeasured")
    if rm:
        L += [f"**Re-measured separately** at {rm['date_utc']} (load {rm['loadavg']}): {rm['why']}.", ""]
    rows = []
    for key, what in (("with_detections", "--detections (solve only)"), ("full_run", "with detection")):
        for n, r in sorted((mem.get(key) or {}).items(), key=lambda kv: int(kv[0])):
            rows.append([str(n), what, _f(r["maxrss_mib"], "{:.0f}"), _f(r["wall_s"], "{:.1f}"), str(r["returncode"])])
    L += _table(["views", "mode", "peak RSS (MiB)", "wall (s)", "exit"], rows)
    held = mem.get("held_per_view_mib", {})
    if mem.get("growth_full_mib_per_view") is not None:
        L += [f"Growth with detection (10 -> 40 views): {_f(mem['growth_full_mib_per_view'], '{:.2f}')} MiB per view.", ""]
    L += [f"Growth (solve only): {_f(mem.get('growth_mib_per_view'), '{:.2f}')} MiB per view. Held per view when kept: depth map "
          f"(float64) {_f(held.get('depth_map_f64'), '{:.2f}')} MiB, detections {_f(held.get('detections'), '{:.3f}')} "
          f"MiB; one decoded RGB image {_f(held.get('rgb_image_u8'), '{:.1f}')} MiB.", ""]
    return L


def _realdata(rd: dict[str, Any]) -> list[str]:
    L = ["## Real image sets", "", "No ground truth: detection counts against SOURCE.md's OpenCV baselines, "
         "reprojection errors, agreement between solvers on the same detections, reference numbers "
         "read from each SOURCE.md.", ""]
    for name, r in rd.items():
        L += [f"### {name}", ""]
        if not r.get("present"):
            L += [f"Not run: {r.get('reason')}", ""]
            continue
        if r.get("error"):
            L += [f"Failed: {r['error']}", ""]
            continue
        det = ", ".join(f"{cam} {d['found']}/{d['total']} ({', '.join(d['methods'])})" for cam, d in r["detected"].items())
        L += [f"Board {r['board']}. tofcal detected: {det} in {_f(r['detect_s'], '{:.1f}')} s.", ""]
        refs = {k: v for k, v in r["references"].items() if v is not None}
        missing = [k for k, v in r["references"].items() if v is None]
        if refs:
            L += ["SOURCE.md reference numbers: " + "; ".join(f"{k} = {v}" for k, v in refs.items())
                  + (f" (not found in the text: {', '.join(missing)})" if missing else ""), ""]
        for key in ("single_rgb", "single_rgb_full_model", "single_ir"):
            s = r.get(key)
            if not s:
                continue
            rows = []
            for m, c in s["methods"].items():
                if not c.get("ok"):
                    rows.append([SINGLE_METHODS[m], f"failed: {c.get('error')}"] + ["–"] * 7)
                    continue
                sd = c.get("std") or {}
                rows.append([SINGLE_METHODS[m], str(c.get("n_views")),
                             _f(c["fx"], "{:.2f}") + (f" ± {sd['fx']:.2f}" if sd.get("fx") else ""),
                             _f(c["fy"], "{:.2f}"), _f(c["cx"], "{:.2f}"), _f(c["cy"], "{:.2f}"),
                             ", ".join(f"{x:.4f}" for x in c["dist"][:3]), _f(c.get("rms_px"), "{:.3f}"),
                             _f(s["max_projection_diff_vs_tofcal_px"].get(m), "{:.3f}")])
            cam = key.split("_")[1]
            L += [f"{cam.upper()} intrinsics ({'k3 fixed' if s['fix_k3'] else 'full opencv5'}):", ""]
            L += _table(["solver", "views used", "fx (px)", "fy", "cx", "cy", "k1, k2, p1", "RMS (px)",
                         "max proj. diff vs tofcal (px)"], rows)
            ex = s["methods"].get("tofcal", {}).get("excluded")
            if ex:
                L += ["tofcal left out: " + "; ".join(f"{k} ({v})" for k, v in ex.items()), ""]
            tc = s["methods"].get("tofcal", {})
            if tc.get("std_xy_px"):
                L += [f"tofcal residual std per axis (Bouguet's 'pixel error'): "
                      f"{', '.join(f'{x:.4f}' for x in tc['std_xy_px'])} px.", ""]
        st = r.get("stereo")
        if st:
            rows = []
            for m, e in st.items():
                if not e.get("ok"):
                    rows.append([m, f"failed: {e.get('error')}", "–", "–", "–"])
                    continue
                rows.append([m, ", ".join(f"{x:.2f}" for x in e["t_mm"]), _f(e["baseline_mm"], "{:.2f}"),
                             _f(e["rotation_deg"], "{:.3f}"), _f(e.get("rms_px"), "{:.3f}")])
            T = r["references"].get("stereo_T_mm")
            L += ["ToF->RGB extrinsics" + (f" (SOURCE.md's stereoCalibrate: T = {T} mm, |T| = "
                                           f"{sum(x * x for x in T) ** 0.5:.2f} mm; its direction convention "
                                           f"is not stated, so compare |t|):" if T else ":"), ""]
            L += _table(["method", "t (mm)", "|t| (mm)", "rotation (deg)", "RMS (px)"], rows)
            ag = r.get("stereo_agreement", {})
            if ag:
                L += ["Agreement with tofcal: " + "; ".join(f"{k}: |dt| {v['t_diff_mm']:.2f} mm, "
                                                             f"dR {v['r_diff_deg']:.3f} deg" for k, v in ag.items()), ""]
        reg = r.get("registered_depth")
        if reg:
            if reg.get("returncode") == 0:
                L += [f"`tofcal calibrate stereo` with the registered depth (no IR): depth scale "
                      f"{_f(reg.get('depth_scale'), '{:.5f}')}, offset {_f(reg.get('depth_offset_mm'), '{:.1f}')} mm, "
                      f"depth residual RMS {_f(reg.get('depth_residual_mm'), '{:.1f}')} mm, registration t "
                      f"{reg.get('registration_t_mm')} mm, rotation {_f(reg.get('registration_rotation_deg'), '{:.3f}')} deg "
                      f"({_f(reg.get('wall_s'), '{:.1f}')} s).", ""]
            else:
                L += [f"`tofcal calibrate stereo` with the registered depth failed (exit {reg.get('returncode')}): "
                      f"{' '.join(reg.get('stderr_tail', []))[:300]}", ""]
    return L


def _rig(results: dict[str, Any], goals: list[dict[str, Any]]) -> list[str]:
    from .rig import RIG_METHODS

    rg = results["rig"]
    syn = rg.get("synth", {})
    L = ["## N-camera rig (issue 12)", "",
         "Synthetic rigs of `tofcal.synth_rigs` (`tofcal synth --rig robot|phone`), detected once per set "
         "(`tofcal.detect.stage.detect_set`); every solver works from those detections: tofcal's "
         "`calibrate_rig` (default options, then `use_depth=False`), `cv2.calibrateMultiview` (board in metres, "
         "detection mask, its own intrinsics initialization) and one `mrcal.optimize` over all cameras "
         "(seeded by `mrcal.seed_stereographic`, no outlier rejection or regularization), the latter two on "
         "the full-board corners. Errors against the truth by `compare_rig_to_truth`, |estimate - truth|, "
         "mean ± std over seeds: extrinsics of each camera to the reference; f = the worse of fx, fy; "
         "proj = the largest projection difference of the estimated and the true lens over the image "
         "region the camera saw; depth = the worst corrected-depth error over the valid range (tofcal "
         "with depth residuals only). Time: the library call of each solver in this run, and its ratio "
         "to cv2.calibrateMultiview's on the same set.",
         "", f"Rendering: {len(syn.get('rendered', {}))} rig set(s) rendered now, the rest cached "
         f"({_f(syn.get('seconds'), '{:.0f}')} s).", ""]
    for label, g in rg.get("aggregate", {}).items():
        sizes = ", ".join(f"{c} {g['kinds'].get(c, '')} {'x'.join(map(str, g['image_sizes'].get(c, [])))} "
                          f"{g['lens_models'].get(c, '')}" for c in g["cameras"])
        L += [f"### {label} (seeds {', '.join(map(str, g['seeds']))}; reference {g['reference']})", "",
              f"Cameras: {sizes}.", ""]
        rows = []
        for cam in g["cameras"]:
            for m, name in RIG_METHODS.items():
                e = g["methods"].get(m)
                if not e or not (e["n_ok"] or e["n_failed"]):  # not run on this set
                    continue
                if not e["n_ok"]:
                    err = "; ".join(sorted({str(x) for x in e["errors_failed"] if x}))[:200]
                    rows.append([cam, name, f"failed: {err}"] + ["–"] * 5)
                    continue
                me = e["cameras"].get(cam, {})
                rows.append([cam, name + (f" ({e['n_failed']} seed(s) failed)" if e["n_failed"] else ""),
                             _ms(me.get("t_err_mm"), "{:.3f}"), _ms(me.get("r_err_deg"), "{:.4f}"),
                             _ms(me.get("f_err_pct"), "{:.4f}"), _ms(me.get("pp_px"), "{:.3f}"),
                             _ms(me.get("proj_max_px"), "{:.3f}"), _ms(me.get("depth_err_mm"), "{:.2f}")])
        L += _table(["camera", "solver", "t err (mm)", "r err (deg)", "f err (%)", "pp err (px)", "proj (px)",
                     "depth err (mm)"], rows)
        t_rows = []
        for m, name in RIG_METHODS.items():
            e = g["methods"].get(m)
            if not e or not e["n_ok"]:
                continue
            lms = ", ".join(f"{c} {v}" for c, v in (e.get("lens_models") or {}).items())
            t_rows.append([name, _ms(e["time_s"], "{:.2f}"), _ms(e["time_ratio_to_opencv"], "{:.1f}"), lms])
        L += _table(["solver", "time (s)", "time / cv2.calibrateMultiview", "lens models"], t_rows)
        det = g.get("detection", {})
        L += ["Detection (pooled over seeds): " + "; ".join(
            f"{c} {d['found']}/{d['images']} full boards (the truth: {d['truth_visible']} seen whole), "
            f"median corner error {_f(d['median_err_px'], '{:.3f}')} px, wrong grids {d['n_wrong']}"
            for c, d in det.items()) + f"; detection {_ms(g.get('detect_time_s'), '{:.1f}')} s per set.", ""]
    rg_goals = [g for g in goals if g["issue"] == "12"]
    if rg_goals:
        L += ["Goals of issue 12 (also in the goal table above):", ""]
        L += _table(["goal", "measured", "target", "verdict", "note"],
                    [[g["goal"], g["measured_text"], g["target"], _verdict(g["pass"]), g["note"]] for g in rg_goals])
    return L


def _coded(cd: dict[str, Any]) -> list[str]:
    """Issue 18: coded-board detection against OpenCV alone, and what partial views buy."""
    L = ["## Coded boards and partial views (issue 18, bench/coded.py)", "",
         "Detection on synthetic renders (tofcal.synth; IR: dark 16-bit ToF amplitude, black = half "
         "the white, shot noise): views found (>= 6 points), points, corner error against the "
         "renderer's truth (median / p95 px), and on the corners both found.", ""]
    rows = []
    for r in cd.get("detection", []):
        t, o = r["methods"]["tofcal"], r["methods"]["opencv"]
        dist = r.get("distance_mm")
        rows.append([r["board"], r["camera"], f"{r['size'][0]}x{r['size'][1]}"
                     + (f" at {dist[0]:.0f}-{dist[1]:.0f} mm" if dist else ""),
                     f"{t['found']}/{r['n_views']} ({t['points']})", f"{o['found']}/{r['n_views']} ({o['points']})",
                     f"{_f(t['error']['median_px'])} / {_f(t['error']['p95_px'])}",
                     f"{_f(o['error']['median_px'])} / {_f(o['error']['p95_px'])}",
                     f"{_f(t['error_common']['median_px'])} vs {_f(o['error_common']['median_px'])}",
                     _f(r["time_s"]["median"])])
    L += _table(["board", "camera", "size", "tofcal found (points)", "OpenCV found (points)", "tofcal px",
                 "OpenCV px", "common corners: tofcal vs OpenCV", "tofcal s/image"], rows)
    pv = cd.get("partial")
    if pv:
        sp = pv["spec"]
        L += ["", f"What partial views buy: {sp['board']}, {sp['n_views']} views; whole-board views only against "
              f"{sp['n_partial']} of them partial (a quarter to a half outside the RGB image), same seed, the other "
              "views identical. Projection difference of the true rays to the truth, px RMS: image corners "
              "(outer 15 % x 15 %) and the whole image (intrinsics + distortion).", ""]
        rows = []
        for name, s in pv["sets"].items():
            if not s.get("ok"):
                rows.append([name, "failed: " + s.get("error", "")[:80], "", "", "", "", "", ""])
                continue
            for cam, c in s["cameras"].items():
                rows.append([name, cam, f"{c['views_found']} ({c['points']})", _f(c["corner_rms_px"]),
                             _f(c["image_rms_px"]), _f(c["k1_err"]),
                             f"{s['t_err_mm']:.3f} mm / {s['r_err_deg']:.4f} deg",
                             f"{s['depth_err_mm']:.3f} mm" if "depth_err_mm" in s else "–"])
        L += _table(["set", "camera", "views found (points)", "corner px", "image px", "k1 error",
                     "ToF->RGB error", "depth correction error"], rows)
        per = pv.get("partial_seeds") or []
        if len(per) > 1:
            L += ["", f"The partial-view set of every seed (the goal rows use their mean, as the checkerboard "
                  f"rig's): {sp['board']}, {sp['n_views']} views, {sp['n_partial']} partial.", ""]
            rows = []
            for s in per:
                if not s.get("ok"):
                    rows.append([str(s.get("seed")), "failed: " + s.get("error", "")[:80], "", "", "", "", ""])
                    continue
                c = s["cameras"]
                rows.append([str(s["seed"]), f"{c['tof']['views_found']} ({c['tof']['points']})",
                             f"{s['t_err_mm']:.3f}", f"{s['r_err_deg']:.4f}", f"{s['depth_err_mm']:.3f}",
                             f"{max(abs(c['tof']['fx_pct']), abs(c['tof']['fy_pct'])):.4f}",
                             f"{max(abs(c['rgb']['fx_pct']), abs(c['rgb']['fy_pct'])):.4f}"])
            m = pv.get("mean")
            if m:
                rows.append(["mean", "", f"{m['t_err_mm']:.3f}", f"{m['r_err_deg']:.4f}", f"{m['depth_err_mm']:.3f}",
                             f"{m['tof_f_pct']:.4f}", f"{m['rgb_f_pct']:.4f}"])
            L += _table(["seed", "IR views found (points)", "t err (mm)", "r err (deg)", "depth err (mm)",
                         "ToF f err (%)", "RGB f err (%)"], rows)
    return L + [""]


def _pct(x: Any, fmt: str = "{:.2%}") -> str:
    return _f(x, fmt)


def _depth(results: dict[str, Any], goals: list[dict[str, Any]]) -> list[str]:
    from .depth import SIGMA_A

    d = results["depth"]
    syn = d.get("synth", {})
    L = ["## Depth jobs (issues 13, 15)", "",
         f"Rendering: {len(syn.get('rendered', []))} set(s) rendered now ({_f(syn.get('seconds'), '{:.0f}')} s), "
         "the rest cached. Times are best of the plan's repeats in this run; the ratios compare the two "
         "methods on the same frames.", ""]
    raw = d.get("raw") or {}
    if raw.get("pooled"):
        spec = raw.get("spec") or {}
        L += ["### Raw ToF to depth (issue 15)", "",
              f"`tofcal synth --raw` pair sets ({raw['n_shots']} shots of 8 frames, ToF "
              f"{'x'.join(map(str, raw['shot_size']))}, {', '.join(f'{x:g}' for x in spec.get('frequencies_mhz', []))} "
              "MHz, a wall beyond the 100 MHz range), decoded by `tofcal.depth.tof.tof_depth` (default options, the "
              "set's frequencies and phase offsets) and by a plain numpy nearest-integer unwrap "
              "(`bench.depth.baseline_unwrap`: the 100 MHz wrap count that puts it nearest the 20 MHz distance; "
              f"its confidence is the issue's amplitude cue alone, A / (A + {SIGMA_A:g}) of the 100 MHz amplitude). "
              "Error = decoded radial distance - `measured_from_true(truth)`; wrong wrap = |error| > half the "
              "100 MHz range; noise limit = c sigma_Q / (sqrt(2) A) / (4 pi f) at 100 MHz with sigma_Q^2 = "
              "shot gain x B + read^2 of the injected noise and the true A, B (the same frames rendered without "
              "noise); ratio = RMS of error / limit over non-mixed pixels with confidence > 0.5 and a right wrap; "
              "Spearman over pixels with depth. Pooled over every pixel of every shot; per seed below.", ""]
        rows = []
        for m, name in (("tofcal", "tofcal.depth.tof"), ("baseline", "nearest-integer unwrap")):
            e = raw["pooled"][m]
            rows.append([name, _pct(e["valid"], "{:.1%}"), _pct(e["wrong_all"], "{:.3%}"),
                         _pct(e["wrong_hi"], "{:.3%}"), _pct(e["clean_hi"], "{:.1%}"), _f(e["noise_ratio"], "{:.2f}"),
                         _f(e["median_limit_mm"], "{:.1f}"), _f(e["spearman"], "{:.2f}"),
                         _ms(raw["time_per_shot_s"][m], "{:.4f}")])
        L += _table(["method", "with depth", "wrong wraps, all", "wrong wraps, conf > 0.5", "non-mixed conf > 0.5",
                     "error / noise limit", "limit (mm, median)", "Spearman", "time per shot (s)"], rows)
        L += [f"Time per shot, tofcal / baseline on the same frames: {_ms(raw.get('time_ratio'), '{:.1f}')}.", ""]
        ps = raw.get("per_seed") or {}
        if len(ps) > 1:
            L += _table(["seed", "method", "wrong wraps, conf > 0.5", "non-mixed conf > 0.5", "error / limit",
                         "Spearman"],
                        [[s, m, _pct(e["wrong_hi"], "{:.3%}"), _pct(e["clean_hi"], "{:.1%}"),
                          _f(e["noise_ratio"], "{:.2f}"), _f(e["spearman"], "{:.2f}")]
                         for s, bym in ps.items() for m, e in bym.items()])
        sp = raw.get("speed")
        if sp:
            L += [f"Speed: one {sp['frames']} x {'x'.join(map(str, sp['size']))} shot to depth + amplitude + "
                  f"confidence: tofcal **{sp['tofcal_s']:.3f} s** wall ({sp['tofcal_cpu_s']:.3f} s CPU, one process), "
                  f"baseline {sp['baseline_s']:.4f} s ({sp['baseline_cpu_s']:.4f} s CPU); ratio "
                  f"{_f(sp['ratio'], '{:.1f}')}; best of {sp['repeats']}. The stack: {sp['stack']}.", ""]
        dec = raw.get("deciles") or {}
        if dec:
            L += ["Median \\|error\\| (mm) per confidence decile (lowest confidence first):", ""]
            L += _table(["method"] + [f"d{i + 1}" for i in range(len(dec['tofcal']))],
                        [[m] + [f"{_f(r['median_abs_err_mm'], '{:.3g}')} @ {_f(r['confidence'], '{:.2f}')}" for r in rows]
                         for m, rows in dec.items()])
        if raw.get("plot"):
            L += ["![error versus confidence](depth_confidence.png)", ""]
    agg = (d.get("scenes") or {}).get("aggregate") or {}
    if agg:
        sizes = ", ".join(f"{c} {'x'.join(map(str, s))}" for c, s in agg["sizes"].items())
        reg = agg["register"]
        L += ["### Registration into the left colour camera (issue 13)", "",
              f"`tofcal synth --scene --rig robot` ({agg['n_frames']} frame(s), {sizes}; sets "
              f"{', '.join(d['scenes']['sets'])}), registered with the true calibration by "
              "`tofcal.depth.register.register_depth` and by `cv2.registerDepth` on the same depth (corrected with "
              "the depth model, undistorted with nearest-neighbour remapping, uint16 mm, Rt in metres, "
              "depthDilation; its preparation is timed with it). Against `truth/left`: coverage and median |error| "
              "on the pixels whose true surface point the ToF also sees; wrong surface = registered pixels more "
              "than 50 mm off. Mean ± std over frames.", ""]
        rows = []
        for m, name in (("tofcal", "tofcal register"), ("cv2", "cv2.registerDepth")):
            e = reg[m]
            rows.append([name, _ms(e["coverage_both"], "{:.3f}"), _ms(e["coverage_image"], "{:.3f}"),
                         _ms(e["median_err_mm"], "{:.2f}"), _ms(e["wrong_surface"], "{:.4f}"),
                         _ms(e["time_s"], "{:.3f}")])
        L += _table(["method", "coverage (both see)", "coverage (image)", "median \\|error\\| (mm)", "wrong surface",
                     "time per frame (s)"], rows)
        L += [f"ToF noise sigma of the source pixels (depth_noise_k / sqrt(amplitude), median): "
              f"{_ms(reg['noise_sigma_mm'], '{:.2f}')} mm; median \\|error\\| / noise {_ms(reg['noise_ratio'], '{:.2f}')}; "
              f"time tofcal / cv2.registerDepth {_ms(reg['time_ratio'], '{:.1f}')}.", ""]
        fu = agg["fuse"]
        L += ["### Dense depth for the left camera (issue 13)", "",
              "`tofcal.depth.fuse.fuse_depth` on tofcal's registered depth, the left and right images and the true "
              "pair, guided (default) and the recipe, every stage scored by `tofcal.depth.fuse.score_depth` "
              "against `truth/left`: coverage, MAE, share > 1 % off, overall and within 3 px of true depth edges. "
              "Mean ± std over frames; time = the fuse_depth call (registration excluded).", ""]
        rows = [["stereo alone (LR-checked SGBM)", ""] + [_ms(fu["stereo_alone"][k], f) for k, f in _FUSE_COLS]]
        for m in ("recipe", "guided"):
            for st, e in fu[m]["stages"].items():
                bold = m == "guided" and st == fu[m]["final_stage"]
                cells = [_ms(e[k], f) for k, f in _FUSE_COLS]
                rows.append([("**guided (default)**" if bold else m), st] + ([f"**{c}**" for c in cells] if bold else cells))
        L += _table(["method", "stage", "coverage", "MAE (mm)", "> 1 %", "edge coverage", "edge MAE (mm)",
                     "edge > 1 %"], rows)
        L += [f"Time per frame: guided {_ms(fu['guided']['time_s'], '{:.2f}')} s, recipe "
              f"{_ms(fu['recipe']['time_s'], '{:.2f}')} s; guided / recipe {_ms(fu['time_ratio'], '{:.2f}')}.", ""]
        for w in d["scenes"].get("watch") or []:
            if w.get("fps"):
                L += [f"`tofcal fuse --watch` on {w['set']} ({w['frames']} frames already in the folder; each read, "
                      f"registered, fused (guided), encoded): {w['fps']:.2f} frames/s.", ""]
    dg = [g for g in goals if g["issue"] in ("13", "15")]
    if dg:
        L += ["Goals of issues 13 and 15 (also in the goal table above):", ""]
        L += _table(["goal", "issue", "measured", "target", "verdict", "note"],
                    [[g["goal"], g["issue"], g["measured_text"], g["target"], _verdict(g["pass"]), g["note"]] for g in dg])
    return L


_FUSE_COLS = (("coverage", "{:.3f}"), ("mae_mm", "{:.1f}"), ("bad", "{:.3f}"), ("edge_coverage", "{:.3f}"),
              ("edge_mae_mm", "{:.0f}"), ("edge_bad", "{:.3f}"))
