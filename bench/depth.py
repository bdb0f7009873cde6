"""The depth-jobs benchmark (issues 13 and 15): raw ToF to depth, registration into a colour
camera and dense fusion, each against ground truth and against the obvious alternative on the
same inputs in the same run.

- **raw** (issue 15): ``tofcal synth --raw`` sets (pair rig, boards before a wall beyond the
  100 MHz ambiguity range) decoded by ``tofcal.depth.tof.tof_depth`` and by a plain numpy
  nearest-integer unwrap written here (:func:`baseline_unwrap`); wrong wraps, confidence,
  error against the 100 MHz noise limit of the injected noise, Spearman of |error| with the
  confidence, an error-versus-confidence plot, time per shot (ratio to the baseline) and per
  8 x 640x480 shot (:func:`vga_stack`);
- **register** (issue 13): ``tofcal synth --scene --rig robot`` sets, ``tofcal.depth.register``
  against ``cv2.registerDepth`` on the same depth (:func:`cv2_register`);
- **fuse** (issue 13): the same scenes, ``tofcal.depth.fuse`` guided (default) against the
  recipe, every stage scored by ``tofcal.depth.fuse.score_depth``.

Rendered sets are cached under ``bench/out/sets/`` keyed by their configuration; each records
a hash of its rendering code and is rendered again when that changes (no spot check here:
these sets render in seconds to a few minutes).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from .common import log, sets_root, summarize

_MARKER = ".rendered-by"
WRONG_SURFACE_MM = 50.0   # issue 13: "on the wrong surface" = more than 50 mm off
SIGMA_A = 20.0            # issue 15's amplitude scale: the baseline's confidence A / (A + sigma_A)
CONF_HI = 0.5             # issue 15: "confidence > 0.5"


# --- configurations and the set cache ----------------------------------------------------------

def _raw_cfg(seed: int, n_views: int, tof_size, rgb_size, synth: dict[str, Any] | None = None):
    from tofcal.synth import SynthConfig

    return SynthConfig(n_views=int(n_views), seed=int(seed), rgb_size=tuple(rgb_size), tof_size=tuple(tof_size),
                       depth_kind="radial", **(synth or {}))


def _scene_cfg(rig: str, seed: int, n_views: int, scale: float, synth: dict[str, Any] | None = None):
    from tofcal.synth import SynthConfig
    from tofcal.synth_rigs import RigSynthConfig

    return RigSynthConfig(rig=rig, scale=float(scale), synth=SynthConfig(n_views=int(n_views), seed=int(seed),
                                                                      **(synth or {})))


def plan_depth_configs(plan: dict[str, Any] | None) -> dict[str, list]:
    """{"raw": [SynthConfig], "scene": [RigSynthConfig]} of a plan's ``depth`` entry."""
    if not plan:
        return {"raw": [], "scene": []}
    r, s = plan.get("raw"), plan.get("scene")
    raw = [_raw_cfg(x, r["n_views"], r["tof_size"], r.get("rgb_size", (320, 240)), r.get("synth"))
           for x in r["seeds"]] if r else []
    scene = [_scene_cfg(s.get("rig", "robot"), x, s["n_views"], s.get("scale", 1.0), s.get("synth"))
             for x in s["seeds"]] if s else []
    return {"raw": raw, "scene": scene}


def _key(d: dict[str, Any]) -> str:
    return hashlib.sha1(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:10]


def raw_set_name(cfg) -> str:
    from tofcal.synth_raw import RawSpec

    (tw, th) = cfg.tof_size
    return f"raw-tof{tw}x{th}-seed{cfg.seed}-{cfg.n_views}v-{_key({'synth': cfg.to_dict(), 'raw': RawSpec().to_dict()})}"


def scene_set_name(cfg) -> str:
    return f"scene-{cfg.rig}-x{cfg.scale:g}-seed{cfg.synth.seed}-{cfg.synth.n_views}v-{_key(cfg.to_dict())}"


def code_hash(kind: str) -> str:
    """The code a rendered set depends on: the board renderer's sources plus synth_raw.py
    (raw) or synth_rigs.py and synth_scene.py (scene)."""
    from .common import _RENDER_SOURCES, render_code_hash

    extra = ("synth_raw.py",) if kind == "raw" else ("synth_rigs.py", "synth_scene.py")
    return render_code_hash(_RENDER_SOURCES + extra)


def depth_set_dir(kind: str, cfg, *, root: Path | None = None) -> Path:
    name = raw_set_name(cfg) if kind == "raw" else scene_set_name(cfg)
    return (root or sets_root()) / name / "set"


def _cached(kind: str, folder: Path) -> bool:
    m = folder / _MARKER
    if not (folder / "truth.json").is_file() or not m.is_file() or m.read_text().strip() != code_hash(kind):
        return False
    try:
        files = json.loads((folder / "truth.json").read_text()).get("files") or {}
    except (OSError, ValueError):
        return False
    return bool(files) and all((folder / f).is_file() for f in files)


def _noise_free_raw(cfg, out: Path) -> None:
    """bench/noisefree/<stem>.npz next to a raw set: the true per-frequency amplitude A and
    offset B of every ToF pixel (the same frames rendered without noise, decoded), from which
    the noise limit of the injected noise is computed."""
    from tofcal.synth import sample_poses, true_rig
    from tofcal.synth import render_raw_board
    from tofcal.synth_raw import RawSpec

    spec = RawSpec()
    rig = true_rig(cfg)
    poses = sample_poses(cfg, rig)
    (out / "bench" / "noisefree").mkdir(parents=True, exist_ok=True)
    for i, pose in enumerate(poses):
        q, _, _ = render_raw_board(rig.tof, rig.R_rgb_tof, rig.t_rgb_tof_mm, pose.R_rgb_board, pose.t_rgb_board_mm,
                                   cfg, spec, None, depth_model=rig.depth_model)
        _, A, B = decode_buckets(q, spec.phase_offset_rad)
        np.savez(out / "bench" / "noisefree" / f"{i:04d}.npz", A=A.astype(np.float32), B=B.mean(0).astype(np.float32))


def _render(kind: str, cfg_dict: dict[str, Any], dest: str) -> str:
    """Render one set into ``dest`` (a temporary folder renamed). A pool task."""
    dest_p = Path(dest)
    tmp = dest_p.with_name(dest_p.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    if kind == "raw":
        from tofcal.synth import SynthConfig, synthesize
        from tofcal.synth_raw import RawSpec

        cfg = SynthConfig.from_dict(cfg_dict)
        synthesize(cfg, tmp, raw=RawSpec(), argv=["bench/depth.py", "render", raw_set_name(cfg)])
        _noise_free_raw(cfg, tmp)
    else:
        from tofcal.synth_rigs import RigSynthConfig
        from tofcal.synth_scene import synthesize_scene

        cfg = RigSynthConfig.from_dict(cfg_dict)
        synthesize_scene(cfg, tmp, argv=["bench/depth.py", "render", scene_set_name(cfg)])
    (tmp / _MARKER).write_text(code_hash(kind) + "\n")
    shutil.rmtree(dest_p, ignore_errors=True)
    tmp.rename(dest_p)
    return dest


def ensure_depth_sets(cfgs: dict[str, list], *, root: Path | None = None, jobs: int | None = None) -> dict[str, Any]:
    """Render the raw and scene sets not cached yet (one process per set, up to ``jobs``)."""
    t0 = time.perf_counter()
    todo = [(k, c) for k in ("scene", "raw") for c in cfgs.get(k, []) if not _cached(k, depth_set_dir(k, c, root=root))]
    if todo:
        names = ", ".join(depth_set_dir(k, c, root=root).parent.name for k, c in todo)
        log(f"depth: rendering {len(todo)} set(s) ({names}); cached for re-runs")
        for k, c in todo:
            depth_set_dir(k, c, root=root).parent.mkdir(parents=True, exist_ok=True)
        n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
        if n_jobs == 1:
            for k, c in todo:
                _render(k, c.to_dict(), str(depth_set_dir(k, c, root=root)))
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn")) as ex:
                for f in [ex.submit(_render, k, c.to_dict(), str(depth_set_dir(k, c, root=root))) for k, c in todo]:
                    f.result()
    return {"rendered": [depth_set_dir(k, c, root=root).parent.name for k, c in todo],
            "seconds": time.perf_counter() - t0}


# --- raw ToF: the baseline, the noise limit, the scores ------------------------------------------

def decode_buckets(raw: np.ndarray, phase_offset_rad) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain four-bucket decode, buckets 0, 90, 180, 270 deg per frequency: (phase (F, H, W) in
    [0, 2 pi) with the offset removed, amplitude (F, H, W), offset (F, H, W))."""
    q = np.asarray(raw, np.float64).reshape(-1, 4, *np.shape(raw)[1:])
    s, c = q[:, 3] - q[:, 1], q[:, 0] - q[:, 2]
    off = np.asarray(phase_offset_rad, float)[:, None, None]
    return np.mod(np.arctan2(s, c) - off, 2 * np.pi), 0.5 * np.hypot(s, c), q.mean(axis=1)


def baseline_unwrap(raw: np.ndarray, frequencies_mhz, phase_offset_rad) -> tuple[np.ndarray, np.ndarray]:
    """The obvious method: the highest frequency's wrap count is the nearest integer that puts
    its distance at the lowest frequency's, n = rint((d_low - d_high_wrapped) / R_high).
    Returns (radial distance mm, the issue's amplitude confidence A / (A + sigma_A) of the
    highest frequency)."""
    c = 299_792_458.0e3
    f = np.asarray(frequencies_mhz, float) * 1e6
    lo, hi = int(np.argmin(f)), int(np.argmax(f))
    phase, amp, _ = decode_buckets(raw, phase_offset_rad)
    R_lo, R_hi = c / (2 * f[lo]), c / (2 * f[hi])
    d_lo = phase[lo] / (2 * np.pi) * R_lo
    frac = phase[hi] / (2 * np.pi)
    d = (frac + np.rint(d_lo / R_hi - frac)) * R_hi
    return d, amp[hi] / (amp[hi] + SIGMA_A)


def noise_limit_mm(A_hi: np.ndarray, B: np.ndarray, f_hi_mhz: float, *, shot_gain: float,
                   read_noise: float) -> np.ndarray:
    """The four-bucket noise limit at the highest frequency from the injected noise (sigma_Q^2 =
    shot_gain * Q + read^2, Q averaging B over the buckets): sigma_phi = sigma_Q / (sqrt(2) A),
    sigma_d = c sigma_phi / (4 pi f) (docs/tof-depth.md)."""
    sigma_q = np.sqrt(shot_gain * np.clip(B, 0, None) + read_noise ** 2)
    return 299_792_458.0e3 * sigma_q / (np.sqrt(2) * A_hi) / (4 * np.pi * f_hi_mhz * 1e6)


def score_raw(err: np.ndarray, conf: np.ndarray, valid: np.ndarray, mixed: np.ndarray, limit: np.ndarray,
              wrap_mm: float) -> dict[str, Any]:
    """issue 15's figures on pooled pixels: wrong wraps (|error| > R_high / 2) overall and at
    confidence > 0.5, non-mixed pixels above 0.5, RMS of error / noise limit over clean right-wrap
    pixels above 0.5, Spearman of |error| with confidence over pixels with depth."""
    from scipy.stats import spearmanr

    e = np.where(valid, err, np.nan)
    wrong = valid & (np.abs(e) > wrap_mm)
    hi = valid & (conf > CONF_HI)
    clean = ~mixed
    ok = hi & clean & ~wrong
    rho = spearmanr(np.abs(err[valid]), conf[valid]).statistic if valid.sum() > 2 else None
    return {"n_pixels": int(valid.size), "valid": float(valid.mean()),
            "wrong_all": float(wrong.sum() / max(valid.sum(), 1)), "n_wrong": int(wrong.sum()),
            "wrong_hi": float((wrong & hi).sum() / max(hi.sum(), 1)), "n_wrong_hi": int((wrong & hi).sum()),
            "clean_hi": float((hi & clean).sum() / max(clean.sum(), 1)),
            "noise_ratio": float(np.sqrt(np.mean((err[ok] / limit[ok]) ** 2))) if ok.any() else None,
            "rms_err_mm": float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else None,
            "median_limit_mm": float(np.median(limit[ok])) if ok.any() else None,
            "spearman": None if rho is None or not np.isfinite(rho) else float(rho)}


def deciles(err: np.ndarray, conf: np.ndarray, valid: np.ndarray, n: int = 10) -> list[dict[str, float]]:
    """Pixels with depth ranked by confidence in ``n`` equal groups: median confidence and
    median |error| of each (the error-versus-confidence curve)."""
    e, c = np.abs(err[valid]), conf[valid]
    order = np.argsort(c, kind="stable")
    return [{"confidence": float(np.median(c[g])), "median_abs_err_mm": float(np.median(e[g])), "n": int(len(g))}
            for g in np.array_split(order, n) if len(g)]


def _best_time(fn, repeats: int) -> tuple[float, float, Any]:
    """(best wall s, CPU s of that call, the result) over ``repeats`` calls."""
    best, cpu, out = float("inf"), 0.0, None
    for _ in range(max(1, repeats)):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        if dt < best:
            best, cpu = dt, dc
    return best, cpu, out


def vga_stack(size=(640, 480), *, seed: int = 0, frequencies_mhz=(20.0, 100.0), phase_offset_rad=(0.7, -0.4)):
    """A synthetic 8 x H x W shot for the speed figure (no renderer): radial distance a ramp
    from 0.5 m (left) to 7 m (right) plus 1 mm per row, IR amplitude a = 1500 (1 m / d)^2,
    A = 4 a (x 0.6 at the lowest frequency), B = 4 a + 30, Q_k = B + A cos(phi + k 90 deg)
    (tofcal.depth.tof.encode_raw), Gaussian noise sigma^2 = Q + 9, rounded to uint16."""
    from tofcal.depth.tof import encode_raw

    w, h = size
    rng = np.random.default_rng([seed, 15])
    d = np.linspace(500.0, 7000.0, w)[None, :] + np.arange(h)[:, None] * 1.0
    a = 1500.0 * (1000.0 / d) ** 2
    ratio = np.where(np.asarray(frequencies_mhz) == min(frequencies_mhz), 0.6, 1.0)
    A = 4.0 * a[None] * ratio[:, None, None]
    q = encode_raw(d, A, 4.0 * a + 30.0, frequencies_mhz=frequencies_mhz, phase_offset_rad=phase_offset_rad)
    q = q + rng.standard_normal(q.shape) * np.sqrt(np.clip(q, 0, None) + 9.0)
    return np.clip(np.rint(q), 0, 65535).astype(np.uint16)


def evaluate_raw(cfgs: list, *, repeats: int = 3, speed_size=(640, 480), speed_repeats: int = 5,
                 plot_path: Path | None = None) -> dict[str, Any]:
    """Issue 15's figures over every shot of the raw sets ``cfgs``, pooled and per seed."""
    from tofcal.depth.tof import TofDepthOptions, ambiguity_range_mm, tof_depth
    from tofcal.depth_model import DepthModel

    methods = ("tofcal", "baseline")
    pooled: dict[str, dict[str, list]] = {m: {k: [] for k in ("err", "conf", "valid", "mixed", "limit")} for m in methods}
    per_seed: dict[str, Any] = {}
    times: dict[str, list[float]] = {m: [] for m in methods}
    spec = None
    for cfg in cfgs:
        folder = depth_set_dir("raw", cfg)
        truth = json.loads((folder / "truth.json").read_text())
        spec = truth["raw"]
        freqs, offs = tuple(spec["frequencies_mhz"]), tuple(spec["phase_offset_rad"])
        opt = TofDepthOptions(frequencies_mhz=freqs, phase_offset_rad=offs)
        dm = DepthModel.from_dict(truth["depth_model"])
        f_hi = max(freqs)
        seed_px: dict[str, dict[str, list]] = {m: {k: [] for k in pooled[m]} for m in methods}
        for p in sorted((folder / "raw").glob("*.npy")):
            q = np.load(p)
            target = dm.measured_from_true(np.load(folder / "truth" / "raw" / p.name).astype(float))
            mixed = np.load(folder / "truth" / "raw_mixed" / p.name)
            nf = np.load(folder / "bench" / "noisefree" / f"{p.stem}.npz")
            limit = noise_limit_mm(nf["A"][int(np.argmax(freqs))], nf["B"], f_hi, shot_gain=cfg.ir_shot_gain,
                                   read_noise=cfg.ir_read_noise)
            t_ours, _, r = _best_time(lambda: tof_depth(q, opt), repeats)
            t_base, _, (d_b, c_b) = _best_time(lambda: baseline_unwrap(q, freqs, offs), repeats)
            times["tofcal"].append(t_ours)
            times["baseline"].append(t_base)
            for m, d, c in (("tofcal", r.depth_mm, r.confidence), ("baseline", d_b, c_b)):
                valid = np.isfinite(d)
                for k, v in (("err", np.where(valid, d - target, 0.0)), ("conf", c), ("valid", valid),
                             ("mixed", mixed), ("limit", limit)):
                    seed_px[m][k].append(np.asarray(v).ravel())
        wrap = ambiguity_range_mm(f_hi) / 2
        per_seed[str(cfg.seed)] = {}
        for m in methods:
            arrs = {k: np.concatenate(v) for k, v in seed_px[m].items()}
            per_seed[str(cfg.seed)][m] = score_raw(arrs["err"], arrs["conf"], arrs["valid"], arrs["mixed"],
                                                   arrs["limit"], wrap)
            for k in pooled[m]:
                pooled[m][k] += seed_px[m][k]
        log(f"  raw seed {cfg.seed}: tofcal {per_seed[str(cfg.seed)]['tofcal']}")
    out: dict[str, Any] = {"sets": [depth_set_dir("raw", c).parent.name for c in cfgs], "per_seed": per_seed,
                           "spec": spec, "pooled": {}, "deciles": {}}
    if not cfgs:
        return out
    f_hi = max(spec["frequencies_mhz"])
    for m in methods:
        arrs = {k: np.concatenate(v) for k, v in pooled[m].items()}
        out["pooled"][m] = score_raw(arrs["err"], arrs["conf"], arrs["valid"], arrs["mixed"], arrs["limit"],
                                     ambiguity_range_mm(f_hi) / 2)
        out["deciles"][m] = deciles(arrs["err"], arrs["conf"], arrs["valid"])
    out["n_shots"] = len(times["tofcal"])
    out["shot_size"] = list(cfgs[0].tof_size)
    out["time_per_shot_s"] = {m: summarize(v) for m, v in times.items()}
    out["time_ratio"] = summarize(a / b for a, b in zip(times["tofcal"], times["baseline"]) if b > 0)
    # the speed figure: one 8 x 640x480 shot, best of speed_repeats, wall and CPU time
    q = vga_stack(speed_size, frequencies_mhz=tuple(spec["frequencies_mhz"]),
                  phase_offset_rad=tuple(spec["phase_offset_rad"]))
    opt = TofDepthOptions(frequencies_mhz=tuple(spec["frequencies_mhz"]), phase_offset_rad=tuple(spec["phase_offset_rad"]))
    t_o, c_o, _ = _best_time(lambda: tof_depth(q, opt), speed_repeats)
    t_b, c_b, _ = _best_time(lambda: baseline_unwrap(q, spec["frequencies_mhz"], spec["phase_offset_rad"]),
                             speed_repeats)
    out["speed"] = {"size": list(speed_size), "frames": int(q.shape[0]), "repeats": speed_repeats,
                    "tofcal_s": t_o, "tofcal_cpu_s": c_o, "baseline_s": t_b, "baseline_cpu_s": c_b,
                    "ratio": t_o / t_b if t_b > 0 else None,
                    "stack": "tofcal.depth.tof.encode_raw of a 0.5-7 m ramp (bench.depth.vga_stack), shot + read "
                             "noise, uint16; one process"}
    if plot_path is not None:
        out["plot"] = plot_deciles(out["deciles"], plot_path)
    return out


def plot_deciles(dec: dict[str, list[dict[str, float]]], path: Path) -> str | None:
    """The error-versus-confidence plot: median |error| per confidence decile, per method."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # the figure is optional; the numbers are in results.json
        log(f"depth: no plot ({e})")
        return None
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    labels = {"tofcal": "tofcal.depth.tof (its confidence)",
              "baseline": f"nearest-integer unwrap (A / (A + {SIGMA_A:g}))"}
    for m, rows in dec.items():
        ax.plot([r["confidence"] for r in rows], [max(r["median_abs_err_mm"], 1e-3) for r in rows], "o-",
                label=labels.get(m, m))
    ax.set_yscale("log")
    ax.set_xlabel("confidence (median of the decile)")
    ax.set_ylabel("median |depth error| (mm)")
    ax.set_title("Raw ToF: error per confidence decile (synth --raw)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return str(path)


# --- registration and fusion on the scenes -------------------------------------------------------

def cv2_register(reg, measured: np.ndarray) -> np.ndarray:
    """cv2.registerDepth on the inputs it needs: the depth corrected with the calibration's depth
    model, undistorted with nearest-neighbour remapping (it ignores the depth camera's
    distortion), uint16 mm, Rt in metres, depthDilation on. NaN = no value."""
    import cv2

    fn = getattr(cv2, "registerDepth", None) or cv2.rgbd.registerDepth
    tm, cm = reg.tof_model, reg.camera_model
    z = np.where(np.isfinite(measured), reg.depth_model.apply(np.nan_to_num(measured)), 0.0)
    mx, my = cv2.initUndistortRectifyMap(tm.K, tm.dist_array, None, tm.K, tm.image_size, cv2.CV_32FC1)
    und = cv2.remap(np.clip(np.rint(z), 0, 65535).astype(np.uint16), mx, my, cv2.INTER_NEAREST)
    Rt = np.eye(4)
    Rt[:3, :3] = reg.R_cam_tof
    Rt[:3, 3] = np.asarray(reg.t_cam_tof_mm, float) / 1000.0
    out = fn(tm.K, cm.K, cm.dist_array, Rt, und, cm.image_size, depthDilation=True).astype(float)
    out[out <= 0] = np.nan
    return out


def seen_by_both(reg, z_cam: np.ndarray, z_tof: np.ndarray) -> np.ndarray:
    """(h, w) bool: colour pixels whose true surface point the ToF also sees: the point, moved
    into the ToF frame, projects inside the ToF image where the ToF's true depth is the same
    point's (within 1 %)."""
    from tofcal.geometry import pixel_grid, undistort_pixels

    m = reg.camera_model
    xy = undistort_pixels(pixel_grid(*m.image_size), m)
    X = np.column_stack([xy, np.ones(len(xy))]) * z_cam.reshape(-1, 1)
    X_t = (X - np.asarray(reg.t_cam_tof_mm, float)) @ np.asarray(reg.R_cam_tof, float)
    uv = reg.tof_model.project(X_t)
    w, h = reg.tof_model.image_size
    iu, iv = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h) & (X_t[:, 2] > 0)
    out = np.zeros(len(X_t), bool)
    out[inside] = np.abs(z_tof[iv[inside], iu[inside]] - X_t[inside, 2]) < 0.01 * X_t[inside, 2]
    return out.reshape(z_cam.shape)


def _reg_scores(depth: np.ndarray, truth: np.ndarray, both: np.ndarray) -> dict[str, float | None]:
    ok = np.isfinite(depth)
    err = np.abs(depth - truth)
    sel = ok & both
    return {"coverage_both": float(sel.sum() / max(both.sum(), 1)),
            "median_err_mm": float(np.median(err[sel])) if sel.any() else None,
            "wrong_surface": float(np.mean(err[ok] > WRONG_SURFACE_MM)) if ok.any() else None,
            "coverage_image": float(ok.mean())}


def evaluate_scene_set(cfg, *, repeats: int = 2) -> list[dict[str, Any]]:
    """Per view of one scene set: registration (tofcal vs cv2.registerDepth) and fusion (guided
    vs recipe, every stage), scored against truth/<left>/<stem>.npy."""
    from tofcal.capture import read_depth, read_image
    from tofcal.depth import fuse as F
    from tofcal.depth.register import Registration, register_depth
    from tofcal.formats.results import read_results

    folder = depth_set_dir("scene", cfg)
    calib = read_results(folder / "truth.json")
    reg = Registration.from_calib(calib)
    pair = F.StereoPair.from_calib(calib)
    left, tof = pair.left, reg.tof
    k = cfg.synth.depth_noise_k
    rows = []
    for v in calib["views"]:
        stem = v["view"]
        measured = read_depth(folder / "depth" / f"{stem}.png")
        z_cam = np.load(folder / "truth" / left / f"{stem}.npy").astype(float)
        z_tof = np.load(folder / "truth" / tof / f"{stem}.npy").astype(float)
        both = seen_by_both(reg, z_cam, z_tof)
        t_ours, c_ours, r = _best_time(lambda: register_depth(reg, measured), repeats)
        t_cv, c_cv, d_cv = _best_time(lambda: cv2_register(reg, measured), repeats)
        amp = read_image(folder / "ir" / f"{stem}.png").astype(float).ravel()
        src = r.source[np.isfinite(r.depth_mm)]
        sigma = k / np.sqrt(np.clip(amp[src], 1.0, None))
        row: dict[str, Any] = {"set": folder.parent.name, "seed": cfg.synth.seed, "view": stem,
                               "sizes": {"tof": list(reg.tof_model.image_size), left: list(reg.camera_model.image_size)},
                               "register": {"tofcal": {**_reg_scores(r.depth_mm, z_cam, both), "time_s": t_ours,
                                                       "cpu_s": c_ours},
                                            "cv2": {**_reg_scores(d_cv, z_cam, both), "time_s": t_cv, "cpu_s": c_cv}},
                               "noise_sigma_mm": float(np.median(sigma)) if len(sigma) else None,
                               "both_share": float(both.mean())}
        row["register"]["time_ratio"] = t_ours / t_cv if t_cv > 0 else None
        me = row["register"]["tofcal"]["median_err_mm"]
        row["register"]["noise_ratio"] = me / row["noise_sigma_mm"] if me is not None and row["noise_sigma_mm"] else None
        L = read_image(folder / left / f"{stem}.png")
        R = read_image(folder / pair.right / f"{stem}.png")
        fuse: dict[str, Any] = {}
        for method in F.METHODS:
            t_f, c_f, fd = _best_time(lambda: F.fuse_depth(r.depth_mm, L, R, pair,
                                                          options=F.FuseOptions(method=method)), 1)
            stages = {name: F.score_depth(d, z_cam) for name, d in fd.stages.items()}
            final = list(fd.stages)[-1]
            fuse[method] = {"stages": stages, "final_stage": final, "result": stages[final],
                            "time_s": t_f, "cpu_s": c_f}
        fuse["stereo_alone"] = F.score_depth(F.stereo_depth(L, R, pair).depth_mm, z_cam)
        fuse["time_ratio"] = fuse["guided"]["time_s"] / fuse["recipe"]["time_s"]
        row["fuse"] = fuse
        rows.append(row)
        log(f"  scene {folder.parent.name} view {stem}: register {row['register']['tofcal']} vs cv2 "
            f"{row['register']['cv2']}; fuse guided {fuse['guided']['result']['mae_mm']:.1f} mm / recipe "
            f"{fuse['recipe']['result']['mae_mm']:.1f} mm")
    return rows


def watch_rate(cfg) -> dict[str, Any]:
    """``tofcal fuse --watch``'s frame rate on a scene set already in its folder (every view
    read, registered, fused with the default method, encoded; nothing written)."""
    from tofcal.depth.fuse import watch_fuse

    folder = depth_set_dir("scene", cfg)
    job = watch_fuse(folder / "truth.json", folder, interval_s=0.0, iterations=2)
    return {"set": folder.parent.name, "frames": len(job.views), "fps": job.views[-1]["fps"] if job.views else None}


def aggregate_scenes(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Summaries (mean, std, min, max over frames) of every per-frame figure."""
    if not rows:
        return {}
    reg = {m: {k: summarize(r["register"][m][k] for r in rows) for k in rows[0]["register"][m]}
           for m in ("tofcal", "cv2")}
    reg["time_ratio"] = summarize(r["register"]["time_ratio"] for r in rows)
    reg["noise_ratio"] = summarize(r["register"]["noise_ratio"] for r in rows)
    reg["noise_sigma_mm"] = summarize(r["noise_sigma_mm"] for r in rows)
    fuse: dict[str, Any] = {}
    for m in ("guided", "recipe"):
        st = rows[0]["fuse"][m]["stages"]
        fuse[m] = {"stages": {s: {k: summarize(r["fuse"][m]["stages"][s][k] for r in rows) for k in st[s]}
                              for s in st},
                   "final_stage": rows[0]["fuse"][m]["final_stage"],
                   "time_s": summarize(r["fuse"][m]["time_s"] for r in rows)}
    fuse["stereo_alone"] = {k: summarize(r["fuse"]["stereo_alone"][k] for r in rows)
                            for k in rows[0]["fuse"]["stereo_alone"]}
    fuse["time_ratio"] = summarize(r["fuse"]["time_ratio"] for r in rows)
    return {"n_frames": len(rows), "sizes": rows[0]["sizes"], "register": reg, "fuse": fuse}


def run_depth(plan: dict[str, Any], *, jobs: int | None = None, figures_dir: Path | None = None) -> dict[str, Any]:
    """The depth section of a bench run: render (cached), then the raw, register and fuse figures."""
    cfgs = plan_depth_configs(plan)
    synth = ensure_depth_sets(cfgs, jobs=jobs)
    out: dict[str, Any] = {"synth": synth}
    if cfgs["raw"]:
        log(f"depth: raw ToF on {len(cfgs['raw'])} set(s)")
        sp = plan.get("speed", {})
        out["raw"] = evaluate_raw(cfgs["raw"], repeats=plan.get("repeats", 3),
                                  speed_size=tuple(sp.get("size", (640, 480))), speed_repeats=sp.get("repeats", 5),
                                  plot_path=(figures_dir / "depth_confidence.png") if figures_dir else None)
    if cfgs["scene"]:
        log(f"depth: register + fuse on {len(cfgs['scene'])} scene set(s)")
        rows = [r for c in cfgs["scene"] for r in evaluate_scene_set(c, repeats=plan.get("repeats", 3))]
        out["scenes"] = {"sets": [depth_set_dir("scene", c).parent.name for c in cfgs["scene"]], "frames": rows,
                         "aggregate": aggregate_scenes(rows), "watch": [watch_rate(c) for c in cfgs["scene"]]}
    return out
