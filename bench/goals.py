"""The goals of issues 3, 4, 7, 12, 13, 15 and 18, each checked against the numbers of one run.

:func:`evaluate` returns one row per goal: what it asks, the issue, the measured value,
the target and pass / fail (None = not measured in this run, with the reason). Nothing
here holds a result; the targets are the issues' numbers.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .accuracy import OPENCV_VARIANTS, config_label, metric, ratio


def _label(results: dict[str, Any], *, board: str = "checkerboard", tof=None, n_views=None) -> str | None:
    n = n_views or results["plan"]["main"]["n_views"]
    tof = tof or results["plan"]["main"]["tof_size"]
    want = config_label({"board": board + ":", "tof_size": list(tof), "n_views": n})
    return want if want in results.get("accuracy", {}) else None


def _row(goal: str, issue: str, measured: float | None, target: str, ok: Callable[[float], bool] | None,
         *, fmt: str = "{:.3g}", note: str = "") -> dict[str, Any]:
    if measured is None or (isinstance(measured, float) and not np.isfinite(measured)):
        return {"goal": goal, "issue": issue, "measured": None, "measured_text": "not measured",
                "target": target, "pass": None, "note": note}
    return {"goal": goal, "issue": issue, "measured": float(measured), "measured_text": fmt.format(measured),
            "target": target, "pass": bool(ok(measured)) if ok else None, "note": note}


def _max(*vals: float | None) -> float | None:
    v = [x for x in vals if x is not None]
    return max(v) if len(v) == len(vals) and v else None


def evaluate(results: dict[str, Any]) -> list[dict[str, Any]]:
    agg = results.get("accuracy", {})
    main = _label(results)
    seeds = len(results["plan"]["main"]["seeds"])
    rows: list[dict[str, Any]] = []
    m = lambda method, name, stat="mean": metric(agg, main, method, name, stat) if main else None  # noqa: E731
    over = f"mean over {seeds} seed(s)"
    failed = {k: e["n_failed"] for k, e in (agg.get(main, {}).get("stereo", {}) if main else {}).items()}
    if failed.get("tofcal_depth") or failed.get("tofcal_nodepth"):
        over += "; tofcal FAILED on " + ", ".join(f"{failed[k]} seed(s) ({k})" for k in ("tofcal_depth", "tofcal_nodepth")
                                                   if failed.get(k))

    def cv_note(name: str) -> str:
        vals = {k: m(k, name) for k in OPENCV_VARIANTS}
        txt = ", ".join(f"{k} {v:.3g}" if v is not None else f"{k} failed" for k, v in vals.items())
        return f"{over}; vs the better OpenCV-only variant ({txt})"

    # --- issue 4: accuracy on the default rig --------------------------------------------------
    rows.append(_row("ToF->RGB translation error", "4", m("tofcal_depth", "t_err_mm"), "<= 0.5 mm",
                     lambda x: x <= 0.5, fmt="{:.3f} mm", note=over))
    rows.append(_row("ToF->RGB rotation error", "4", m("tofcal_depth", "r_err_deg"), "<= 0.05 deg",
                     lambda x: x <= 0.05, fmt="{:.4f} deg", note=over))
    rows.append(_row("ToF fx, fy error (worse of the two)", "4",
                     _max(m("tofcal_depth", "tof_fx_pct"), m("tofcal_depth", "tof_fy_pct")), "<= 0.1 %",
                     lambda x: x <= 0.1, fmt="{:.4f} %", note=over))
    rows.append(_row("ToF principal point error (worse of cx, cy)", "4",
                     _max(m("tofcal_depth", "tof_cx_px"), m("tofcal_depth", "tof_cy_px")), "<= 0.1 px",
                     lambda x: x <= 0.1, fmt="{:.3f} px", note=over))
    rows.append(_row("RGB fx, fy error (worse of the two)", "4",
                     _max(m("tofcal_depth", "rgb_fx_pct"), m("tofcal_depth", "rgb_fy_pct")), "<= 0.03 %",
                     lambda x: x <= 0.03, fmt="{:.4f} %", note=over))
    rows.append(_row("depth correction error, worst over 0.5-2.5 m", "4", m("tofcal_depth", "depth_err_mm"),
                     "<= 1 mm", lambda x: x <= 1.0, fmt="{:.3f} mm", note=over))
    low = _label(results, tof=(160, 120))
    for name, key, lim, unit in (("translation", "t_err_mm", 1.5, "mm"), ("rotation", "r_err_deg", 0.05, "deg"),
                                 ("depth correction", "depth_err_mm", 2.0, "mm")):
        v = metric(agg, low, "tofcal_depth", key) if low else None
        rows.append(_row(f"ToF 160x120: {name} error", "4", v, f"<= {lim:g} {unit}", lambda x, lim=lim: x <= lim,
                         fmt="{:.3f} " + unit, note="seed 0" if low else "160x120 not in this run's plan"))
    rows.append(_row("OpenCV-only translation error / tofcal translation error", "4",
                     ratio(m("opencv_best", "t_err_mm"), m("tofcal_depth", "t_err_mm")), ">= 4",
                     lambda x: x >= 4.0, fmt="{:.1f}x", note=cv_note("t_err_mm")))
    rows.append(_row("depth residuals pay: --no-depth / with-depth ToF principal-point error", "4",
                     ratio(m("tofcal_nodepth", "tof_pp_px"), m("tofcal_depth", "tof_pp_px")), ">= 2",
                     lambda x: x >= 2.0, fmt="{:.2f}x", note=over))
    rows.append(_row("depth residuals pay: --no-depth / with-depth rotation error", "4",
                     ratio(m("tofcal_nodepth", "r_err_deg"), m("tofcal_depth", "r_err_deg")), ">= 2",
                     lambda x: x >= 2.0, fmt="{:.2f}x", note=over))

    # --- issue 7: headline ratios -----------------------------------------------------------------
    rows.append(_row("headline: tofcal / OpenCV-only translation error", "7",
                     ratio(m("tofcal_depth", "t_err_mm"), m("opencv_best", "t_err_mm")), "<= 0.5",
                     lambda x: x <= 0.5, fmt="{:.3f}", note=cv_note("t_err_mm")))
    rows.append(_row("headline: tofcal / OpenCV-only rotation error", "7",
                     ratio(m("tofcal_depth", "r_err_deg"), m("opencv_best", "r_err_deg")), "<= 0.5",
                     lambda x: x <= 0.5, fmt="{:.3f}", note=cv_note("r_err_deg")))
    eff = results.get("efficiency", {})
    kn = eff.get("known_noise_depth", {})
    within = lambda lim: (lambda x: 1 / lim <= x <= lim)  # noqa: E731
    rows.append(_row("efficiency, known corner noise: observed / predicted spread (pooled)", "7",
                     kn.get("pooled_z_rms"), "within 1.2x (0.83-1.2)", within(1.2), fmt="{:.2f}",
                     note=f"{kn.get('n_ok')} noise seeds x {len(kn.get('per_param', {}))} parameters" if kn else ""))
    rd = eff.get("rendered_depth", {})
    rows.append(_row("honest std on rendered images: observed / predicted (pooled)", "4",
                     rd.get("pooled_z_rms"), "within 1.5x", within(1.5), fmt="{:.2f}",
                     note=f"{rd.get('n_sets')} rendered sets; detector bias included" if rd else ""))

    # --- issue 3: detection -------------------------------------------------------------------------
    det = _main_detection(results)
    mt = "x".join(str(x) for x in results["plan"]["main"]["tof_size"])
    for cam, name in (("rgb", "RGB"), ("ir", "IR")):
        rows.append(_row(f"detection rate, {name} at ToF {mt}", "3", det.get(cam, {}).get("rate"), ">= 95 %",
                         lambda x: x >= 0.95, fmt="{:.0%}", note=f"{det.get(cam, {}).get('found')}/"
                         f"{det.get(cam, {}).get('total')} over the main seeds" if det else ""))
    wrong = _all_wrong(results)
    rows.append(_row("wrongly ordered / misplaced grids, all synthetic sets", "3", wrong, "0", lambda x: x == 0,
                     fmt="{:.0f}", note="median corner error > 1 px"))
    rows.append(_row("median corner error, RGB", "3", det.get("rgb", {}).get("median_err_px"), "<= 0.03 px",
                     lambda x: x <= 0.03, fmt="{:.4f} px"))
    rows.append(_row(f"median corner error, IR {mt}", "3", det.get("ir", {}).get("median_err_px"), "<= 0.05 px",
                     lambda x: x <= 0.05, fmt="{:.4f} px"))
    rows.append(_row(f"systematic IR corner error at {mt} (max of pull, common shift)", "3",
                     det.get("ir", {}).get("systematic_px"), "< 0.005 px", lambda x: x < 0.005, fmt="{:.4f} px"))
    hole = _hole_detection(results)
    rows.append(_row("median hole-centre error, IR", "3", hole.get("median_err_px"), "<= 0.1 px",
                     lambda x: x <= 0.1, fmt="{:.4f} px", note="" if hole else "no hole board in this run"))
    sp = results.get("detect_speed", {}).get("12MP")
    t12 = sp["tofcal"]["time_s"] if sp else None
    rows.append(_row("12 MP checkerboard detection time per image", "3", t12, "<= 0.5 s", lambda x: x <= 0.5,
                     fmt="{:.2f} s", note="" if sp else "12 MP not in this run's plan"))
    if sp and sp["tofcal"]["median_err_px"] is not None and sp["sb_accuracy"]["median_err_px"] is not None:
        v = sp["tofcal"]["median_err_px"] / sp["sb_accuracy"]["median_err_px"]
    else:
        v = None
    rows.append(_row("12 MP corner error: tofcal / SB+ACCURACY", "3", v, "<= 1", lambda x: x <= 1.0,
                     fmt="{:.2f}"))

    # real data: beat the plain OpenCV counts of SOURCE.md where they are below 100 %
    base_keys = {"bouguet-calib-example": ("rgb", "sb_found"), "digua-tof-rgb": ("ir", "minmax_sb_found"),
                 "poveryang-tof100": ("ir", "sb_native_found"), "primesense-rgbd-taodu": ("rgb", "sb_found")}
    for name, r in (results.get("realdata") or {}).items():
        if name not in base_keys or not r.get("present") or r.get("error"):
            continue
        cam, key = base_keys[name]
        ref = r["references"].get(key)
        got = r["detected"].get(cam)
        if not ref or not got:
            continue
        need = ref[0] + 1 if ref[0] < ref[1] else ref[1]
        rows.append(_row(f"real data {name}: {cam.upper()} views detected", "3", got["found"],
                         f">= {need}/{ref[1]} (SOURCE.md OpenCV: {ref[0]}/{ref[1]})", lambda x, need=need: x >= need,
                         fmt="{:.0f}" + f"/{got['total']}"))

    # --- issue 7: time and memory ----------------------------------------------------------------------
    e2e = results.get("timing", {}).get("end_to_end", {})
    rows.append(_row("tofcal end-to-end / OpenCV pipeline time, same set", "7", e2e.get("ratio"), "<= 1.5",
                     lambda x: x <= 1.5, fmt="{:.2f}",
                     note="detect + solve + report vs the faster working OpenCV-only variant "
                          f"({e2e.get('opencv_variant') or 'none worked'}: its detection + calibrateCamera x2 + "
                          "stereoCalibrate + depth fit)"))
    # --- issue 16: speed ---------------------------------------------------------------------------
    rows.append(_row("`calibrate stereo` (detect + solve) / OpenCV pipeline time, same set", "16",
                     e2e.get("calibrate_ratio"), "<= 0.5", lambda x: x <= 0.5, fmt="{:.2f}",
                     note="the report stage is `tofcal report`, not part of `calibrate stereo` (with it: "
                          f"{_fmt(e2e.get('ratio'))}); the OpenCV-only pipeline makes no report"))
    oc = results.get("detect_one_core", {})
    for cam, name, lim in (("rgb", "colour", 0.15), ("ir", "IR", 0.05)):
        d = oc.get(cam) or {}
        size = "x".join(str(x) for x in d.get("size", [])) or "?"
        rows.append(_row(f"detection time per {size} {name} image, one core", "16", d.get("time_s"),
                         f"<= {lim} s", lambda x, lim=lim: x <= lim, fmt="{:.3f} s",
                         note=(f"CPU {_fmt(d.get('cpu_s'))} s; tofcal / SB {_fmt(d.get('ratio_wall'))} "
                               f"(CPU {_fmt(d.get('ratio_cpu'))}); median err {_fmt(d.get('median_err_px'))} px, "
                               f"found {d.get('found')}/{d.get('n')}") if d else "not in this run"))
    mem = results.get("memory", {})
    g = mem.get("growth_mib_per_view")
    held = mem.get("held_per_view_mib", {})
    limit = held.get("depth_map_f64", 0) + held.get("detections", 0) if held else None
    rows.append(_row("peak-RSS growth per view (calibrate stereo)", "7", g,
                     f"<= {limit:.2f} MiB (depth map + detections)" if limit else "n/a",
                     (lambda x: x <= limit * 1.1 + 0.05) if limit else None, fmt="{:.2f} MiB",
                     note=f"one decoded RGB image is {held.get('rgb_image_u8', 0):.1f} MiB" if held else ""))
    rows += rig_goals(results)
    rows += depth_goals(results)
    rows += coded_goals(results)
    rows += refine_goals(results)
    return rows


# --- issue 14: the floating (OIS) camera -------------------------------------------------------------

def _rms_bounds(n: int) -> tuple[float, float]:
    """(low, high) for the RMS of n errors / standard errors: [0.5, 2], widened to the 1 % and 99 %
    points of sqrt(chi2_n / n)."""
    if n < 1:
        return 0.5, 2.0
    from scipy.stats import chi2

    return min(0.5, float(np.sqrt(chi2.ppf(0.01, n) / n))), max(2.0, float(np.sqrt(chi2.ppf(0.99, n) / n)))


def refine_goals(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Issue 14 per plan entry of the refine section (worst shot of the entry; DIS flow), and the
    time per 12 MP shot."""
    r = results.get("refine") or {}
    plan = (results.get("plan") or {}).get("refine")
    why = "refine section not in this run's plan" if not plan else "refine section not run"
    rows: list[dict[str, Any]] = []
    entries = r.get("entries") or [{"scale": None, "dis": {}}]
    for e in entries:
        a = e.get("dis") or {}
        m = a.get("methods") or {}
        ref, off, pnp = m.get("refined") or {}, m.get("offline") or {}, m.get("pnp") or {}
        size = (e.get("rows") or [{}])[0].get("size")
        note = (f"phone x{e['scale']:g} (main {'x'.join(map(str, size))}), {a.get('n_refined')} of {a.get('n_shots')} "
                "shots refined, worst shot" if ref else why)
        mx = lambda d, k: (d.get(k) or {}).get("max")  # noqa: E731
        mn = lambda d, k: (d.get(k) or {}).get("min")  # noqa: E731
        tag = f" (x{e['scale']:g})" if e.get("scale") is not None else ""
        rows.append(_row(f"refine{tag}: principal point error", "14", mx(ref, "pp_err_px"), "<= 0.3 px",
                         lambda x: x <= 0.3, fmt="{:.3f} px",
                         note=note + (f"; offline {mx(off, 'pp_err_px'):.2f} px" if ref else "")))
        rows.append(_row(f"refine{tag}: focal length error", "14", mx(ref, "f_err_rel"), "<= 0.05 %",
                         lambda x: x <= 5e-4, fmt="{:.4%}", note=note))
        rows.append(_row(f"refine{tag}: rotation error", "14", mx(ref, "rot_err_deg"), "<= 0.01 deg",
                         lambda x: x <= 0.01, fmt="{:.4f} deg",
                         note=note + (f"; reported standard error (norm) up to {mx(a, 'std_rot_deg'):.4f} deg; pose-only "
                                      f"PnP {mx(pnp, 'rot_err_deg'):.3f} deg" if ref else "")))
        rows.append(_row(f"refine{tag}: projection error of true 3-D points over the image (99th percentile)", "14",
                         mx(ref, "proj_p99_px"), "<= 0.3 px", lambda x: x <= 0.3, fmt="{:.3f} px",
                         note=note + (f"; RMS up to {mx(ref, 'proj_rms_px'):.3f} px, max {mx(ref, 'proj_max_px'):.3f} px"
                                      if ref else "")))
        for k, what in (("pp", "principal point"), ("rot", "rotation")):
            # the reported standard errors are honest when the errors are about 1 of them: the RMS over shots
            # and axes within a factor 2 of 1, widened to the 1 % / 99 % points of the RMS of n standard normals
            # (sqrt(chi2_n / n)) when few shots make that spread larger (n = 4 at two shots: 0.27 - 2)
            lo, hi = _rms_bounds(a.get(f"z_n_{k}") or 0)
            rows.append(_row(f"refine{tag}: {what} error / reported standard error (RMS)", "14", a.get(f"z_rms_{k}"),
                             f"{lo:.2f} - {hi:.2f}", lambda x, lo=lo, hi=hi: lo <= x <= hi, fmt="{:.2f}",
                             note=note.replace(", worst shot", "") + (
                                 f"; standard error up to {mx(a, 'std_pp_px'):.3f} px" if k == "pp" and ref else
                                 f"; standard error (norm) up to {mx(a, 'std_rot_deg'):.4f} deg" if ref else "")))
        for k, what in (("ratio_offline", "the offline calibration"), ("ratio_pnp", "cv2.solvePnPRansac, offline K")):
            base = off if k == "ratio_offline" else pnp
            rows.append(_row(f"refine{tag}: projection RMS of {what} / refined", "14", mn(a, k), ">= 5",
                             lambda x: x >= 5, fmt="{:.1f}x",
                             note=note + (f" (smallest ratio); {what}: RMS {base['proj_rms_px']['mean']:.2f} px mean"
                                          if ref else "")))
    sp = (r.get("speed") or {}).get("dis") or {}
    t = (sp.get("time_s") or {}).get("mean")
    rows.append(_row("refine: time per 12 MP shot (main 4000x3000, ToF 640x480)", "14", t, "measured", None,
                     fmt="{:.1f} s", note=(f"CPU {sp['cpu_s']['mean']:.1f} s; mean over {sp.get('n_refined')} shot(s)"
                                           if t else why)))
    ref = (sp.get("methods") or {}).get("refined") or {}
    note = (f"{sp.get('n_refined')} of {sp.get('n_shots')} shots refined, worst shot (aliased renders: 1x1 colour "
            "supersampling), flow on the 2000 px level") if ref else why
    rows.append(_row("refine (12 MP): principal point error", "14", (ref.get("pp_err_px") or {}).get("max"), "<= 0.3 px",
                     lambda x: x <= 0.3, fmt="{:.3f} px", note=note))
    rows.append(_row("refine (12 MP): rotation error", "14", (ref.get("rot_err_deg") or {}).get("max"), "<= 0.01 deg",
                     lambda x: x <= 0.01, fmt="{:.4f} deg", note=note))
    rows.append(_row("refine (12 MP): projection error of true 3-D points over the image (99th percentile)", "14",
                     (ref.get("proj_p99_px") or {}).get("max"), "<= 0.3 px", lambda x: x <= 0.3, fmt="{:.3f} px",
                     note=note))
    return rows


# --- issues 13 and 15: the depth jobs ----------------------------------------------------------------

def _mean(s: dict[str, Any] | None) -> float | None:
    return s.get("mean") if s else None


def depth_goals(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Issue 15 on the raw sets (pooled pixels of every shot) and issue 13 on the scene sets
    (means over frames): registration against the truth, the guided fusion against the recipe."""
    d = results.get("depth") or {}
    plan = (results.get("plan") or {}).get("depth")
    why = "depth section not in this run's plan" if not plan else "depth section not run"
    rows: list[dict[str, Any]] = []
    raw = d.get("raw") or {}
    p = (raw.get("pooled") or {}).get("tofcal")
    b = (raw.get("pooled") or {}).get("baseline") or {}
    note = (f"{raw.get('n_shots')} synth --raw shots {'x'.join(map(str, raw.get('shot_size', [])))}, "
            f"seeds {', '.join(raw.get('per_seed', {}))}, pooled pixels" if p else why)
    g = lambda k: p.get(k) if p else None  # noqa: E731
    rows.append(_row("raw ToF: wrong wraps among pixels with confidence > 0.5", "15", g("wrong_hi"), "<= 0.1 %",
                     lambda x: x <= 1e-3, fmt="{:.3%}",
                     note=note + (f"; all pixels {g('wrong_all'):.3%}; nearest-integer baseline "
                                  f"{b.get('wrong_hi', 0):.3%} at its confidence > 0.5" if p else "")))
    rows.append(_row("raw ToF: non-mixed pixels with confidence > 0.5", "15", g("clean_hi"), ">= 80 %",
                     lambda x: x >= 0.8, fmt="{:.1%}", note=note))
    rows.append(_row("raw ToF: depth error / 100 MHz noise limit (RMS, clean, conf > 0.5, right wrap)", "15",
                     g("noise_ratio"), "<= 1.3", lambda x: x <= 1.3, fmt="{:.2f}",
                     note=note + (f"; limit from the injected noise, median {g('median_limit_mm'):.1f} mm; "
                                  f"baseline {_fmt(b.get('noise_ratio'))}" if p else "")))
    rows.append(_row("raw ToF: Spearman rank correlation of the absolute error with confidence", "15", g("spearman"),
                     "<= -0.4", lambda x: x <= -0.4, fmt="{:.2f}",
                     note=note + (f"; baseline (amplitude confidence) {_fmt(b.get('spearman'))}" if p else "")))
    agg = (d.get("scenes") or {}).get("aggregate") or {}
    reg, fu = agg.get("register") or {}, agg.get("fuse") or {}
    n = agg.get("n_frames")
    note = (f"{n} robot scene frame(s) {'x'.join(map(str, (agg.get('sizes') or {}).get('left', [])))}, mean over "
            "frames" if agg else why)
    rows.append(_row("register: median absolute error / median ToF noise sigma (pixels both cameras see)", "13",
                     _mean(reg.get("noise_ratio")), "<= 1.5", lambda x: x <= 1.5, fmt="{:.2f}",
                     note=note + (f"; median absolute error {_fmt(_mean(reg['tofcal']['median_err_mm']))} mm, noise "
                                  f"{_fmt(_mean(reg['noise_sigma_mm']))} mm; cv2.registerDepth "
                                  f"{_fmt(_mean(reg['cv2']['median_err_mm']))} mm" if reg else "")))
    rows.append(_row("register: registered pixels > 50 mm off (wrong surface)", "13",
                     _mean((reg.get("tofcal") or {}).get("wrong_surface")), "< 0.5 %", lambda x: x < 0.005,
                     fmt="{:.3%}", note=note + (f"; cv2.registerDepth {_mean(reg['cv2']['wrong_surface']):.2%}"
                                                if reg else "")))
    gd = ((fu.get("guided") or {}).get("stages") or {}).get("guided") or {}
    rc_final = (fu.get("recipe") or {}).get("final_stage")
    rc = ((fu.get("recipe") or {}).get("stages") or {}).get(rc_final) or {}
    for key, what in (("mae_mm", "overall"), ("edge_mae_mm", "within 3 px of true depth edges")):
        bad = "edge_bad" if key.startswith("edge") else "bad"
        v = ratio(_mean(gd.get(key)), _mean(rc.get(key))) if gd and rc else None
        rows.append(_row(f"fuse: guided (default) / recipe MAE, {what}", "13", v, "< 1", lambda x: x < 1.0,
                         fmt="{:.2f}", note=note + (f"; guided {_fmt(_mean(gd[key]))} mm, recipe "
                                                    f"{_fmt(_mean(rc[key]))} mm; > 1 % off: guided "
                                                    f"{_mean(gd[bad]):.1%}, recipe {_mean(rc[bad]):.1%}"
                                                    if v is not None else "")))
    rows.append(_row("fuse: guided (default) coverage of the colour image", "13", _mean(gd.get("coverage")),
                     ">= 99 %", lambda x: x >= 0.99, fmt="{:.1%}", note=note))
    return rows


# --- issue 18: coded boards, partial views ---------------------------------------------------------

def coded_goals(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Issue 18: per board kind and camera size, tofcal finds the board in at least as many
    views as OpenCV's detector alone and is at least as accurate on the corners both find;
    partial views lower the image-corner projection error."""
    cd = results.get("coded") or {}
    rows: list[dict[str, Any]] = []
    for r in cd.get("detection", []):
        t, o = r["methods"]["tofcal"], r["methods"]["opencv"]
        dist = r.get("distance_mm")
        where = (f"{r['board']} {r['camera'].upper()} {r['size'][0]}x{r['size'][1]}"
                 + (f" at {dist[0]:.0f}-{dist[1]:.0f} mm" if dist else ""))
        note = f"{r['n_views']} views, OpenCV {o['found']}/{r['n_views']}"
        neither = t["found"] == 0 and o["found"] == 0  # nothing to compare: not a pass
        rows.append(_row(f"{where}: tofcal views found - OpenCV's", "18",
                         None if neither else float(t["found"] - o["found"]), ">= 0",
                         lambda x: x >= 0, fmt="{:+.0f}",
                         note=note + (", neither found the board" if neither else f", tofcal {t['found']}")))
        tc, oc = t["error_common"]["median_px"], o["error_common"]["median_px"]
        rows.append(_row(f"{where}: tofcal / OpenCV median corner error (common corners)", "18",
                         ratio(tc, oc) if tc is not None and oc else None, "<= 1", lambda x: x <= 1.0,
                         fmt="{:.2f}", note=f"tofcal {_fmt(tc)} px, OpenCV {_fmt(oc)} px"
                         if tc is not None else "no corner found by both"))
    pv = (cd.get("partial") or {}).get("sets", {})
    w, p = pv.get("whole", {}), pv.get("partial", {})
    # the joint RGB-ToF calibration with a ChArUco board (partial views in) at the goals of the
    # checkerboard rig (issue 4), depth residuals included: the mean over the plan's seeds, as
    # the checkerboard rows
    pr = cd.get("partial") or {}
    mean = pr.get("mean") or {}
    per = pr.get("partial_seeds") or []
    note = (f"{pr.get('spec', {}).get('board')}, {p.get('n_views')} views ({p.get('n_partial')} partial), "
            f"mean over seeds {', '.join(str(x) for x in mean.get('seeds', []))}" if mean else
            ("a partial-view set failed: " + next((s.get("error", "") for s in per if not s.get("ok")), "")[:80]
             if per else "not run"))

    def each(key: str, cam: str | None = None) -> str:
        vals = []
        for s in per:
            if not s.get("ok"):
                continue
            if cam is None:
                vals.append(f"{s[key]:.3g}")
            else:
                c = s["cameras"][cam]
                vals.append(f"{max(abs(c['fx_pct']), abs(c['fy_pct'])):.3g}")
        return f"; per seed {', '.join(vals)}" if len(vals) > 1 else ""

    for goal, key, cam, lim, fmt in (
            ("ToF->RGB translation error", "t_err_mm", None, 0.5, "{:.3f} mm"),
            ("ToF->RGB rotation error", "r_err_deg", None, 0.05, "{:.4f} deg"),
            ("depth correction error, worst over 0.5-2.5 m", "depth_err_mm", None, 1.0, "{:.3f} mm"),
            ("ToF fx, fy error (worse of the two)", "tof_f_pct", "tof", 0.1, "{:.4f} %"),
            ("RGB fx, fy error (worse of the two)", "rgb_f_pct", "rgb", 0.03, "{:.4f} %")):
        unit = fmt.split()[-1]
        rows.append(_row(f"ChArUco pair: {goal}", "18", mean.get(key), f"<= {lim:g} {unit}",
                         lambda x, lim=lim: x <= lim, fmt=fmt,
                         note=note + (each(key, cam) if mean else "")))
    for cam in ("rgb", "tof"):
        a = w.get("cameras", {}).get(cam, {}).get("corner_rms_px") if w.get("ok") else None
        b = p.get("cameras", {}).get(cam, {}).get("corner_rms_px") if p.get("ok") else None
        rows.append(_row(f"partial views: {cam} image-corner projection error, partial / whole-only", "18",
                         ratio(b, a) if a and b is not None else None, "< 1", lambda x: x < 1.0, fmt="{:.2f}",
                         note=f"whole-only {_fmt(a)} px, with partial views {_fmt(b)} px" if a else "not run"))
    return rows


# --- issue 12: the N-camera rig --------------------------------------------------------------------

#: robot rig: (camera, translation limit mm, rotation limit deg) of tofcal's extrinsics to the
#: reference (left) camera; the colour pair is right -> left
ROBOT_EXTRINSICS = (("right", 0.3, 0.02), ("tof", 1.0, 0.03))
ROBOT_COLOUR, ROBOT_TOF = ("left", "right"), ("tof",)
RIG_BASELINES = (("opencv_multiview", "cv2.calibrateMultiview"), ("mrcal", "mrcal.optimize"))


def _rig_label(results: dict[str, Any], rig: str) -> tuple[str | None, dict[str, Any] | None]:
    """The aggregate label of the plan's first ``rig`` entry, and that entry."""
    from .rig import set_label

    for e in results["plan"].get("rig") or []:
        if e["rig"] == rig:
            label = set_label({"rig": rig, "scale": e.get("scale", 1.0), "n_views": e["n_views"]})
            agg = (results.get("rig") or {}).get("aggregate", {})
            return (label if label in agg else None), e
    return None, None


def rig_goals(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Issue 12 on the plan's robot set (every extrinsic, focal lengths, tofcal's extrinsic
    error against cv2.calibrateMultiview's and mrcal's) and phone set (the fisheye ultra-wide's
    projection difference over the image it saw)."""
    from .rig import rig_metric

    agg = (results.get("rig") or {}).get("aggregate", {})
    rows: list[dict[str, Any]] = []
    label, entry = _rig_label(results, "robot")
    g = agg.get(label, {}) if label else {}
    m = lambda method, cam, name: rig_metric(agg, label, method, cam, name) if label else None  # noqa: E731
    if label:
        over = f"{label}, mean over {len(g['seeds'])} seed(s)"
        tf = g["methods"]["tofcal_depth"]
        if tf["n_failed"]:
            over += f"; tofcal FAILED on {tf['n_failed']} seed(s): {'; '.join(map(str, tf['errors_failed']))[:200]}"
    else:
        over = "robot rig not in this run" if entry is None else "robot rig not run"
    for cam, t_lim, r_lim in ROBOT_EXTRINSICS:
        what = "right->left (colour pair)" if cam == "right" else f"{cam}->left"
        rows.append(_row(f"robot: {what} translation error", "12", m("tofcal_depth", cam, "t_err_mm"),
                         f"<= {t_lim:g} mm", lambda x, t_lim=t_lim: x <= t_lim, fmt="{:.3f} mm", note=over))
        rows.append(_row(f"robot: {what} rotation error", "12", m("tofcal_depth", cam, "r_err_deg"),
                         f"<= {r_lim:g} deg", lambda x, r_lim=r_lim: x <= r_lim, fmt="{:.4f} deg", note=over))
    worse = lambda cams: _max(*(m("tofcal_depth", c, "f_err_pct") for c in cams)) if label else None  # noqa: E731
    rows.append(_row("robot: colour fx, fy error (worst of left, right)", "12", worse(ROBOT_COLOUR), "<= 0.03 %",
                     lambda x: x <= 0.03, fmt="{:.4f} %", note=over))
    rows.append(_row("robot: ToF fx, fy error (worse of the two)", "12", worse(ROBOT_TOF), "<= 0.1 %",
                     lambda x: x <= 0.1, fmt="{:.4f} %", note=over))
    for key, name in RIG_BASELINES:
        for cam, _, _ in ROBOT_EXTRINSICS:
            for metric_key, what in (("t_err_mm", "translation"), ("r_err_deg", "rotation")):
                base = m(key, cam, metric_key)
                note = over + f"; ratio of the means (tofcal {_fmt(m('tofcal_depth', cam, metric_key))}, "
                if base is None and label and g["methods"][key]["n_failed"]:
                    errs = "; ".join(map(str, g["methods"][key]["errors_failed"]))[:200]
                    note += f"{name} FAILED on {g['methods'][key]['n_failed']} seed(s): {errs})"
                else:
                    note += f"{name} {_fmt(base)})"
                rows.append(_row(f"robot: tofcal / {name} {cam} {what} error", "12",
                                 ratio(m("tofcal_depth", cam, metric_key), base), "<= 0.5",
                                 lambda x: x <= 0.5, fmt="{:.3f}", note=note))
    label, entry = _rig_label(results, "phone")
    lm = ((agg.get(label) or {}).get("methods", {}).get("tofcal_depth", {}).get("lens_models") or {}) if label else {}
    if label:
        note = (f"{label}, mean over {len(agg[label]['seeds'])} seed(s); tofcal's wide lens model "
                f"{lm.get('wide')}; over the convex hull of the board points it saw")
    else:
        note = "phone rig not in this run's plan" if entry is None else "phone rig not run"
    v = rig_metric(agg, label, "tofcal_depth", "wide", "proj_max_px") if label else None
    rows.append(_row("phone: ultra-wide (fisheye) max projection difference", "12", v, "<= 0.5 px",
                     lambda x: x <= 0.5 and lm.get("wide") == "fisheye", fmt="{:.3f} px", note=note))
    v5 = rig_metric(agg, label, "tofcal_pinhole", "wide", "proj_max_px") if label else None
    rows.append(_row("phone: ultra-wide with opencv5 instead (the pinhole model fails)", "12", v5, "> 0.5 px",
                     lambda x: x > 0.5, fmt="{:.3f} px",
                     note="same detections, the wide camera solved with opencv5: the measurement that a "
                          "120-degree lens needs the fisheye model" if label else note))
    return rows


def _fmt(x: float | None) -> str:
    return "not measured" if x is None else f"{x:.3g}"


def _main_detection(results: dict[str, Any]) -> dict[str, Any]:
    """Detection stats pooled over the main rows."""
    rows = [r for r in results.get("rows", []) if r.get("section") == "main"]
    out: dict[str, Any] = {}
    for cam in ("rgb", "ir"):
        ds = [r["detection"].get(cam) for r in rows if r.get("detection", {}).get(cam)]
        if not ds:
            continue
        found, total = sum(d["found"] for d in ds), sum(d["total"] for d in ds)
        e = {"found": found, "total": total, "rate": found / total if total else None}
        for k in ("median_err_px", "systematic_px", "pull_px", "shift_px"):
            vals = [d.get(k) for d in ds if d.get(k) is not None]
            e[k] = float(np.mean(vals)) if vals else None
        out[cam] = e
    return out


def _hole_detection(results: dict[str, Any]) -> dict[str, Any]:
    rows = [r for r in results.get("rows", []) if r["config"]["board"].startswith("holes")]
    vals = [r["detection"]["ir"]["median_err_px"] for r in rows
            if r.get("detection", {}).get("ir", {}).get("median_err_px") is not None]
    return {"median_err_px": float(np.mean(vals))} if vals else {}


def _all_wrong(results: dict[str, Any]) -> float | None:
    rows = results.get("rows", [])
    if not rows:
        return None
    # the view-count sweep repeats seed 0's images: counted once
    return float(sum(d.get("n_wrong", 0) for r in rows if r.get("section") != "views"
                     for d in r.get("detection", {}).values()))
