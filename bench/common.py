"""Shared pieces of the benchmark: machine facts, the synthetic-set cache, timers, statistics,
and turning capture sets + detections into solver inputs.

Synthetic sets are cached under ``bench/out/sets/`` keyed by their SynthConfig (everything
but the number of views). ``tofcal.synth`` draws poses and noise view by view from the seed,
so the first n views of a 40-view set are byte-identical to an n-view set of the same
config: a smaller set is a folder of symlinks into the largest one rendered. A cached set
carries a hash of the rendering code (tofcal/synth.py and the core modules it uses); a set
rendered by other code is reused only if :func:`spot_check` passes, else rendered again.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OUT_DIR = REPO / "bench" / "out"
_SETS_ROOT = [OUT_DIR / "sets"]


def sets_root() -> Path:
    """Where synthetic sets are cached (bench/out/sets unless :func:`set_sets_root` changed it)."""
    return _SETS_ROOT[0]


def set_sets_root(path: Path) -> None:
    _SETS_ROOT[0] = Path(path)


# --- machine ---------------------------------------------------------------------------------

def shared_data_dir() -> Path:
    env = os.environ.get("TOFCAL_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _ram_gb() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 1024 ** 2, 1)
    except OSError:
        pass
    return None


def _version(dist: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def machine_info() -> dict[str, Any]:
    """CPU model, cores, RAM, library versions, git commit, date (UTC)."""
    import cv2

    status = _git("status", "--porcelain")
    return {
        "cpu_model": _cpu_model(),
        "cores": os.cpu_count(),
        "ram_gb": _ram_gb(),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "mrcal": _version("mrcal"),
        "scipy": _version("scipy"),
        "tofcal": _version("tofcal"),
        "git_commit": _git("rev-parse", "--short", "HEAD"),
        "git_dirty": bool(status) if status is not None else None,
        "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
    }


def loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def log(msg: str) -> None:
    """Progress on stderr (results go to the files)."""
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# --- timing and statistics -------------------------------------------------------------------

@contextmanager
def timed(into: dict[str, float], key: str) -> Iterator[None]:
    """Add the wall time of the block (s) to ``into[key]``."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        into[key] = into.get(key, 0.0) + time.perf_counter() - t0


def summarize(values: Iterable[float | None]) -> dict[str, Any]:
    """mean, std (ddof=1 when n > 1), min, max, n of the finite values, and the values."""
    vals = [float(v) for v in values if v is not None and np.isfinite(v)]
    if not vals:
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None, "values": []}
    a = np.asarray(vals)
    return {"n": len(a), "mean": float(a.mean()), "std": float(a.std(ddof=1)) if len(a) > 1 else 0.0,
            "min": float(a.min()), "max": float(a.max()), "values": vals}


def jsonable(o: Any) -> Any:
    """Recursively convert numpy types / tuples / paths for json.dump (NaN -> None)."""
    from tofcal.formats.results import strict_jsonable

    return strict_jsonable(o)


# --- the synthetic-set cache ------------------------------------------------------------------

def config_key(cfg) -> str:
    """Hash of a SynthConfig without its number of views."""
    d = cfg.to_dict()
    d.pop("n_views", None)
    return hashlib.sha1(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:10]


def set_name(cfg) -> str:
    kind = cfg.board.split(":", 1)[0]
    (rw, rh), (tw, th) = cfg.rgb_size, cfg.tof_size
    return f"{kind}-rgb{rw}x{rh}-tof{tw}x{th}-seed{cfg.seed}-{config_key(cfg)}"


#: the code a rendered set depends on: a cached set made by other code is rendered again
_RENDER_SOURCES = ("synth.py", "board.py", "geometry.py", "camera.py", "rig.py", "projection.py", "depth_model.py")
_MARKER = ".rendered-by"


def render_code_hash(sources: tuple[str, ...] = _RENDER_SOURCES) -> str:
    """A hash of the tofcal modules ``sources`` (file names in tofcal/): the code a
    rendered set depends on."""
    import tofcal

    h = hashlib.sha1()
    root = Path(tofcal.__file__).parent
    for name in sources:
        h.update((root / name).read_bytes())
    return h.hexdigest()[:16]


def _n_views_in(folder: Path) -> int:
    """Views of a complete cached set rendered by the current code (0 if none)."""
    t = folder / "truth.json"
    if not t.is_file():
        return 0
    m = folder / _MARKER if folder.name == "full" else folder.parent / "full" / _MARKER
    if not m.is_file() or m.read_text().strip() != render_code_hash():
        return 0
    try:
        truth = json.loads(t.read_text())
    except (OSError, ValueError):
        return 0
    n = len(truth.get("views", []))
    ok = all((folder / f).is_file() for f in truth.get("files", {}))
    return n if ok and truth.get("files") else 0


def _marker_stale(full: Path) -> bool:
    m = full / _MARKER
    return (full / "truth.json").is_file() and (not m.is_file() or m.read_text().strip() != render_code_hash())


def spot_check(full: Path) -> tuple[bool, str]:
    """Does the current code still render this cached set? (when the code hash changed)

    Recomputes the truth (poses, true projections, cameras, depth model) of every view and
    re-renders view 0, comparing pixels with the cached files. A change that touches
    neither (a refactor, an error message) keeps the cache; anything else renders again.
    """
    import cv2

    from tofcal.synth import SynthConfig, render_view, sample_poses, true_rig, truth_dict

    try:
        truth = json.loads((full / "truth.json").read_text())
        d = dict(truth["synth"])
        d["n_views"] = len(truth["views"])
        cfg = SynthConfig.from_dict(d)
        if config_key(cfg) != full.parent.name.rsplit("-", 1)[-1]:
            return False, "configuration changed"
        rig = true_rig(cfg)
        poses = sample_poses(cfg, rig)
        new = json.loads(json.dumps(truth_dict(cfg, rig, poses), default=lambda o: o.tolist()))
        for k in ("cameras", "extrinsics", "depth_model", "views"):
            if new.get(k) != truth.get(k):
                return False, f"truth.json {k} differs"
        imgs = render_view(poses[0], rig, cfg, view=0)
        for sub, img in zip(("rgb", "ir", "depth"), imgs):
            old = cv2.imread(str(full / sub / "0000.png"), cv2.IMREAD_UNCHANGED)
            if old is None or old.shape != img.shape or not np.array_equal(old, img):
                return False, f"{sub}/0000.png differs"
    except Exception as e:  # noqa: BLE001 - anything unexpected: render again
        return False, f"{type(e).__name__}: {e}"
    return True, "same truth and view 0 pixels"


def _render(cfg_dict: dict[str, Any], dest: str) -> str:
    """Render one set into ``dest`` (atomic: a temporary folder renamed). A pool task."""
    from tofcal.synth import SynthConfig, synthesize

    cfg = SynthConfig.from_dict(cfg_dict)
    dest_p = Path(dest)
    tmp = dest_p.with_name(dest_p.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    synthesize(cfg, tmp)
    (tmp / _MARKER).write_text(render_code_hash() + "\n")
    shutil.rmtree(dest_p, ignore_errors=True)
    tmp.rename(dest_p)
    return dest


def ensure_sets(cfgs: Iterable, *, root: Path | None = None, jobs: int | None = None) -> dict[str, Any]:
    """Render every set of ``cfgs`` not yet cached, with the largest n_views asked per config.

    A cached set whose rendering code changed is kept when :func:`spot_check` passes.
    Renders in parallel (one process per set, up to ``jobs``). Returns {"rendered": {set
    name: views} rendered now, "revalidated": {set name: reason}}.
    """
    root = root or sets_root()
    want: dict[str, Any] = {}
    for c in cfgs:
        k = set_name(c)
        if k not in want or c.n_views > want[k].n_views:
            want[k] = c
    checked: dict[str, str] = {}
    for k in want:
        full = root / k / "full"
        if _marker_stale(full):
            ok, why = spot_check(full)
            checked[k] = ("kept: " if ok else "rendered again: ") + why
            log(f"cached set {k}: rendering code changed; {checked[k]}")
            if ok:
                (full / _MARKER).write_text(render_code_hash() + "\n")
    todo = [(k, c) for k, c in want.items() if _n_views_in(root / k / "full") < c.n_views]
    if not todo:
        return {"rendered": {}, "revalidated": checked}
    for k, _ in todo:
        (root / k).mkdir(parents=True, exist_ok=True)
        for sub in (root / k).iterdir():  # subsets point into the set being replaced
            if sub.name.startswith("first"):
                shutil.rmtree(sub, ignore_errors=True)
    log(f"rendering {len(todo)} synthetic set(s) ({sum(c.n_views for _, c in todo)} views); cached for re-runs")
    n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo)))
    if n_jobs == 1:
        for k, c in todo:
            _render(c.to_dict(), str(root / k / "full"))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # biggest first, so the pool is not left waiting on one large set at the end
        order = sorted(todo, key=lambda kc: -kc[1].n_views * (kc[1].rgb_size[0] * kc[1].rgb_size[1]
                                                             + 4 * kc[1].tof_size[0] * kc[1].tof_size[1]))
        with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn")) as ex:
            for f in [ex.submit(_render, c.to_dict(), str(root / k / "full")) for k, c in order]:
                f.result()
    return {"rendered": {k: c.n_views for k, c in todo}, "revalidated": checked}


def cached_views(cfg, *, root: Path | None = None) -> int:
    """Views of ``cfg``'s configuration already rendered by the current code."""
    return _n_views_in((root or sets_root()) / set_name(cfg) / "full")


def set_dir(cfg, *, root: Path | None = None) -> Path:
    """Folder of the capture set ``cfg`` (rendered by :func:`ensure_sets`; rendered now if not).

    A set with fewer views than the cached one is a folder of symlinks to its first views,
    with a truth.json cut to those views.
    """
    root = root or sets_root()
    k = set_name(cfg)
    full = root / k / "full"
    n_have = _n_views_in(full)
    if n_have < cfg.n_views:
        ensure_sets([cfg], root=root, jobs=1)
        n_have = _n_views_in(full)
    if n_have == cfg.n_views:
        return full
    sub = root / k / f"first{cfg.n_views}"
    if _n_views_in(sub) == cfg.n_views:
        return sub
    shutil.rmtree(sub, ignore_errors=True)
    truth = json.loads((full / "truth.json").read_text())
    keep = {f"{i:04d}" for i in range(cfg.n_views)}
    truth["views"] = [v for v in truth["views"] if v["view"] in keep]
    truth["files"] = {f: h for f, h in truth["files"].items() if Path(f).stem in keep}
    truth.setdefault("synth", {})["n_views"] = cfg.n_views
    tmp = sub.with_name(sub.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    for f in truth["files"]:
        (tmp / f).parent.mkdir(parents=True, exist_ok=True)
        os.symlink(full / f, tmp / f)
    shutil.copy(full / "rig.toml", tmp / "rig.toml")
    (tmp / "truth.json").write_text(json.dumps(truth, indent=1))
    tmp.rename(sub)
    return sub


def read_truth(folder: Path) -> dict[str, Any]:
    return json.loads((Path(folder) / "truth.json").read_text())


def synth_config(**kw):
    """A tofcal.synth.SynthConfig (imported late so `run.py --help` stays fast)."""
    from tofcal.synth import SynthConfig

    return SynthConfig(**kw)


def with_views(cfg, n: int):
    return replace(cfg, n_views=n)


# --- solver inputs ------------------------------------------------------------------------------

def stereo_views(cs, ds, *, use_depth: bool, rgb_points: dict[str, np.ndarray] | None = None):
    """StereoViews from a capture set and its DetectionSet, as `tofcal calibrate stereo` builds them.

    rgb_points : {stem: (N, 2) px} to use instead of the RGB detections (pitch matching).
    Returns (views, rgb_size, tof_size).
    """
    from tofcal.solve.stereo import stereo_views as _views

    views, rgb_size, tof_size, _ = _views(cs, ds, use_depth=use_depth)
    if rgb_points is not None:
        for sv in views:
            p = rgb_points.get(sv.view)
            sv.rgb_ids, sv.rgb_px = (np.arange(len(p)), p) if p is not None else (None, None)
    return views, rgb_size, tof_size


def detection_points(ds, camera: str) -> dict[str, np.ndarray]:
    """{stem: (N, 2) px} of the found detections of ``camera`` with the full board (all ids)."""
    out = {}
    for d in ds.found(camera):
        if len(d.ids) == ds.board.n_points:
            order = np.argsort(d.ids)
            out[d.view] = np.asarray(d.points_px, float)[order]
    return out


def baseline_results_dict(res) -> dict[str, Any]:
    """A results-layout dict of a tofcal.solve.baseline_opencv.BaselineResult (for compare_to_truth)."""
    from tofcal.geometry import rvec_from_R

    return {
        "cameras": {"rgb": res.rgb.to_dict(), "tof": res.tof.to_dict()},
        "extrinsics": {"tof_to_rgb": {"R": np.asarray(res.R_rgb_tof).tolist(),
                                      "t_mm": np.asarray(res.t_rgb_tof_mm).tolist(),
                                      "rvec": rvec_from_R(res.R_rgb_tof).tolist()}},
        "depth_model": {"kind": "scale_offset", "scale": res.depth_scale, "offset_mm": res.depth_offset_mm},
    }
