"""The report's plots as PNG bytes (matplotlib Agg, no pyplot, imported lazily).

Every plot works from the results file alone (docs/report.md); a plot whose data is not
there is skipped with a one-line reason, never an exception. The ToF-edges overlay also
reads two views of the capture set named in the results' provenance when it is readable.

Speed (the report is part of the end-to-end time, bench/timing.py:report_stage): figures
use fixed margins in inches instead of a layout engine (constrained layout doubled the
draw time), are rendered once by the Agg canvas with unhinted text and written as RGB PNG
with fast zlib settings; point clouds are marker lines (not scatter collections), bars and
board outlines one collection each; the RGB photo of the overlays is resampled once (area
average) to its display size and composited under the drawing; the capture set is read
once for both overlays.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import TofcalError
from .stats import camera_residuals, depth_residual_arrays

DPI = 100
# zlib level of the PNGs (matplotlib's default is 6, several times slower for a few % fewer bytes).
PNG_COMPRESS_LEVEL = 1


@dataclass
class Plot:
    key: str
    title: str
    png: bytes
    caption: str = ""


class Skip(Exception):
    """A plot cannot be drawn from what the results hold; the message says why."""


def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=DPI)


def _axes(fig, *, left: float, right: float, bottom: float, top: float, **kw):
    """An axes with fixed margins in inches (left/right/bottom/top of the figure)."""
    W, H = fig.get_size_inches()
    return fig.add_axes((left / W, bottom / H, 1 - (left + right) / W, 1 - (bottom + top) / H), **kw)


# Margins (inches) of the image-shaped plots: room for tick labels, axis labels, title, colour bar.
_IM_AXES_W = 4.5
_IM_LEFT, _IM_BOTTOM, _IM_TOP = 0.75, 0.55, 0.35
_CB_GAP, _CB_W, _CB_RIGHT = 0.15, 0.18, 1.0


def _image_axes(w_px: float, h_px: float, *, colorbar: bool):
    """Figure, axes (equal aspect, exactly the image's shape) and colour-bar axes (or None)."""
    # the longer side of the image spans _IM_AXES_W inches (portrait images are not made taller)
    aw, ah = (_IM_AXES_W, _IM_AXES_W * h_px / w_px) if w_px >= h_px else (_IM_AXES_W * w_px / h_px, _IM_AXES_W)
    right = _CB_GAP + _CB_W + _CB_RIGHT if colorbar else 0.25
    fig = _figure(_IM_LEFT + aw + right, _IM_BOTTOM + ah + _IM_TOP)
    ax = _axes(fig, left=_IM_LEFT, right=right, bottom=_IM_BOTTOM, top=_IM_TOP)
    cax = None
    if colorbar:
        W, H = fig.get_size_inches()
        cax = fig.add_axes(((_IM_LEFT + aw + _CB_GAP) / W, _IM_BOTTOM / H, _CB_W / W, ah / H))
    return fig, ax, cax


# Text drawn without FreeType hinting: at 100 dpi it looks the same and draws ~30% faster.
_RC = {"text.hinting": "no_hinting"}


def _render(fig) -> np.ndarray:
    """The figure drawn once by Agg: (H, W, 4) uint8 RGBA (straight alpha), a view of the canvas buffer."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    with matplotlib.rc_context(_RC):
        canvas.draw()
    return np.asarray(canvas.buffer_rgba())


def _encode_png(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB as PNG bytes.

    libpng through OpenCV at zlib level 1, run-length matching and the "up" row filter:
    4-10x faster than matplotlib's savefig (Pillow, level 6, adaptive filters) for about the
    same bytes (the overlays' photos even compress better).
    """
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]),
                           [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESS_LEVEL,
                            cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                            cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP])
    if not ok:  # libpng does not fail on a valid 8-bit array; never silently write an empty plot
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _png(fig) -> bytes:
    """The figure as an RGB PNG (no alpha channel: the figures are opaque)."""
    return _encode_png(_render(fig)[:, :, :3])


def _cameras(results: dict[str, Any]) -> list[str]:
    """The camera names in the file's camera order (a rig's ``rig.cameras``)."""
    from ..formats.results import is_rig, rig_view

    return list(rig_view(results)["cameras"]) if is_rig(results) else list(results.get("cameras") or {})


def _model(results: dict[str, Any], camera: str):
    from ..camera import CameraModel

    return CameraModel.from_dict(results["cameras"][camera], name=camera)


def _bars(ax, x: np.ndarray, heights: np.ndarray, width: float, **kw) -> None:
    """Bars centred on x from 0 to heights as one collection (like ``ax.bar``: the y axis starts at 0)."""
    from matplotlib.collections import PolyCollection

    x0, x1 = x - width / 2, x + width / 2
    z = np.zeros_like(heights)
    verts = np.stack([np.column_stack([x0, z]), np.column_stack([x0, heights]),
                      np.column_stack([x1, heights]), np.column_stack([x1, z])], axis=1)
    coll = PolyCollection(verts, linewidths=0.8 if "edgecolor" in kw else 0.0, **kw)
    coll.sticky_edges.y.append(0.0)
    ax.add_collection(coll, autolim=True)


def per_view_bars(results: dict[str, Any]) -> bytes:
    """Mean reprojection error per view with the overall mean line (MATLAB showReprojectionErrors)."""
    cams = [c for c in _cameras(results) if results["cameras"][c].get("per_view")]
    if not cams:
        raise Skip("no per_view entries in the results file")
    views: list[str] = []
    for c in cams:
        for p in results["cameras"][c]["per_view"]:
            if str(p.get("view")) not in views:
                views.append(str(p.get("view")))
    rotate = len(views) > 8
    longest = max(len(v) for v in views)
    # rotated 8-pt tick labels take ~0.06 in per character (x sin 60 deg), then the axis label
    bottom = 0.3 + (0.053 * longest if rotate else 0.15) + 0.25
    legend_w = 2.6  # "tof overall mean error: 0.0578 px" at 8 pt plus the handle, outside the axes
    fig = _figure(max(8.0, 0.3 * len(views) * len(cams) + 4.5) + 0.6, 4.2 + bottom - 0.75)
    ax = _axes(fig, left=0.7, right=legend_w, bottom=bottom, top=0.35)
    width = 0.8 / len(cams)
    colors = ["#2f6fb5", "#d9822b", "#3a9a5b", "#8e44ad", "#c0392b", "#16a085"]
    x = np.arange(len(views))
    for i, c in enumerate(cams):
        pv = {str(p.get("view")): p for p in results["cameras"][c]["per_view"]}
        vals = np.array([float(pv[v].get("mean_px") or np.nan) if v in pv and pv[v].get("mean_px") is not None
                         else np.nan for v in views])
        excl = np.array([bool(pv.get(v, {}).get("excluded", False)) for v in views])
        xs = x + (i - (len(cams) - 1) / 2) * width
        used = ~excl & np.isfinite(vals)
        _bars(ax, xs[used], vals[used], width, facecolor=colors[i % len(colors)], label=f"{c}")
        if excl.any():
            ev = np.where(np.isfinite(vals[excl]), vals[excl], 0.0)
            _bars(ax, xs[excl], ev, width, facecolor="#bbbbbb", hatch="//", edgecolor="#888888",
                  label=f"{c} excluded")
            for xe in xs[excl]:
                ax.text(xe, 0, "x", ha="center", va="bottom", color="#aa0000", fontsize=9)
        m = [float(pv[v]["mean_px"]) * pv[v].get("n_points", 1) for v in views
             if v in pv and not pv[v].get("excluded") and pv[v].get("mean_px") is not None]
        n = [pv[v].get("n_points", 1) for v in views
             if v in pv and not pv[v].get("excluded") and pv[v].get("mean_px") is not None]
        if n and sum(n):
            mean = sum(m) / sum(n)
            ax.axhline(mean, color=colors[i % len(colors)], linestyle="--", linewidth=1.2,
                       label=f"{c} overall mean error: {mean:.3g} px")
    ax.set_xticks(x, views, rotation=60 if rotate else 0, fontsize=8)
    ax.set_xlabel("view")
    ax.set_ylabel("mean error (px)")
    ax.set_title("Mean reprojection error per view")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: never hides a bar
    return _png(fig)


def _need_residuals(results: dict[str, Any], camera: str) -> list[dict[str, Any]]:
    res = camera_residuals(results, camera)
    if not res:
        raise Skip(f"{camera}: no 'residuals.{camera}' section in the results file")
    return res


def residual_scatter(results: dict[str, Any], camera: str) -> bytes:
    """Residuals (observed - projected) of every point, coloured by view."""
    res = _need_residuals(results, camera)
    fig = _figure(5.3, 5.0)
    ax = _axes(fig, left=0.9, right=0.2, bottom=0.55, top=0.35)
    cmap = __import__("matplotlib").colormaps["tab20"]
    allr = np.concatenate([e["residuals_px"] for e in res])
    for i, e in enumerate(res):
        r = e["residuals_px"]
        # marker lines, not scatter: the same dots (ms 3.0 inks as scatter s=4 with its edge), ~10x faster to draw
        ax.plot(r[:, 0], r[:, 1], linestyle="none", marker="o", markersize=3.0, markeredgewidth=0,
                color=cmap(i % 20), label=e["view"] if len(res) <= 12 else None)
    lim = float(np.nanmax(np.abs(allr))) * 1.1 if len(allr) else 1.0
    rej = np.concatenate([e["rejected_residuals_px"] for e in res])
    rej = rej[np.all(np.isfinite(rej), axis=1)]
    if len(rej):  # the corners the solve rejected, grey; the axes stretch for them up to 3x
        ax.plot(rej[:, 0], rej[:, 1], linestyle="none", marker="x", markersize=4.0, color="#888",
                label="rejected" if len(res) <= 12 else None)
        lim = min(max(lim, float(np.max(np.abs(rej))) * 1.1), 3 * lim)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(lim, -lim)
    ax.set_aspect("equal")
    ax.axhline(0, color="#999", linewidth=0.5)
    ax.axvline(0, color="#999", linewidth=0.5)
    ax.set_xlabel("x residual (px)")
    ax.set_ylabel("y residual (px)")
    ax.set_title(f"{camera}: residuals of {len(allr)} points"
                 + (f" ({len(rej)} rejected: grey x)" if len(rej) else ""))
    if len(res) <= 12:
        ax.legend(fontsize=6, markerscale=2, loc="upper right")
    return _png(fig)


def residual_vectors(results: dict[str, Any], camera: str) -> bytes:
    """Residual vectors drawn at their image positions, magnified."""
    res = _need_residuals(results, camera)
    p = np.concatenate([e["points_px"] for e in res])
    r = np.concatenate([e["residuals_px"] for e in res])
    ok = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(r), axis=1)
    if not ok.any():
        raise Skip(f"{camera}: the residuals section has no points_px")
    p, r = p[ok], r[ok]
    w, h = results["cameras"][camera]["image_size"]
    mag = np.hypot(r[:, 0], r[:, 1])
    scale = 0.04 * max(w, h) / max(float(np.percentile(mag, 95)), 1e-9)
    fig, ax, cax = _image_axes(w, h, colorbar=True)
    q = ax.quiver(p[:, 0], p[:, 1], r[:, 0] * scale, r[:, 1] * scale, mag, angles="xy", scale_units="xy",
                  scale=1.0, cmap="viridis", width=0.002)
    fig.colorbar(q, cax=cax, label="|residual| (px)")
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    ax.set_title(f"{camera}: residual vectors (x{scale:.3g})")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    return _png(fig)


def _board_points_per_camera(results: dict[str, Any], camera: str) -> tuple[np.ndarray, str]:
    """Observed points from the residuals section, else board points projected from the poses."""
    from .baseline import coverage_points

    p = coverage_points(results, camera)
    if p is None:
        raise Skip(f"{camera}: neither a residuals section nor board poses ('views') in the results file")
    how = ("observed points (residuals section)" if camera_residuals(results, camera)
           else "board points projected from the solved poses")
    return p, how


def coverage_heatmap(results: dict[str, Any], camera: str) -> bytes:
    """2-D histogram of board points over the image."""
    p, how = _board_points_per_camera(results, camera)
    w, h = results["cameras"][camera]["image_size"]
    nx = 16
    ny = max(2, round(nx * h / w))
    H, _, _ = np.histogram2d(p[:, 0], p[:, 1], bins=[nx, ny], range=[[0, w], [0, h]])
    fig, ax, cax = _image_axes(w, h, colorbar=True)
    im = ax.imshow(H.T, extent=(0, w, h, 0), cmap="magma", interpolation="nearest", aspect="equal")
    fig.colorbar(im, cax=cax, label="points per cell")
    empty = 100.0 * float(np.mean(H == 0))
    ax.set_title(f"{camera}: coverage ({empty:.0f}% of cells empty)")
    ax.set_xlabel(f"u (px); {how}", fontsize=8)
    ax.set_ylabel("v (px)")
    return _png(fig)


def _frustum(ax, R: np.ndarray, C: np.ndarray, size: float, color: str, label: str) -> None:
    """Draw a camera pyramid; R columns are the camera axes in the plot frame (RGB camera frame)."""
    c = np.array([[-1, -0.75, 1.5], [1, -0.75, 1.5], [1, 0.75, 1.5], [-1, 0.75, 1.5]]) * size
    pts = c @ R.T + C
    # the base loop and the four edges to the centre as one polyline (one artist; p1-p2 drawn twice)
    P = np.vstack([pts[0], pts[1], pts[2], pts[3], pts[0], C, pts[1], pts[2], C, pts[3]])
    _line3(ax, P, color, label=label)


def _line3(ax, P: np.ndarray, color: str, label: str | None = None, lw: float = 1.2) -> None:
    # plot frame: x right, z forward (depth), -y up
    ax.plot(P[:, 0], P[:, 2], -P[:, 1], color=color, linewidth=lw, label=label)


_FRUSTUM_COLORS = ("#c0392b", "#2471a3", "#1e8449", "#8e44ad", "#d68910", "#17a589")


def camera_poses(results: dict[str, Any], frame: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The cameras the 3-D plot draws: [(name, R_frame_cam (3, 3), t_frame_cam_mm (3,))], the
    ``frame`` camera first. A rig: every camera with extrinsics to its reference; otherwise
    the v1 layout: the ToF camera (``extrinsics.tof_to_rgb``) when ``frame`` is ``rgb``."""
    from ..formats.results import is_rig, rig_view

    out = [(frame, np.eye(3), np.zeros(3))]
    if is_rig(results):
        for n, c in rig_view(results)["cameras"].items():
            ext = c.get("extrinsics")
            if n != frame and ext and ext.get("to") == frame:
                out.append((n, np.asarray(ext["R"], float), np.asarray(ext["t_mm"], float)))
        return out
    ext = (results.get("extrinsics") or {}).get("tof_to_rgb")
    if frame == "rgb" and ext and "R" in ext:
        out.append(("tof", np.asarray(ext["R"], float), np.asarray(ext["t_mm"], float)))
    return out


def rig_3d(results: dict[str, Any]) -> bytes:
    """Every camera and every board pose in the reference camera frame (mm): the RGB camera
    of a stereo file, a rig's reference camera (every camera's frustum drawn at its pose)."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    from ..board import Board
    from ..formats.results import is_rig, rig_view

    allv = results.get("views", []) or []
    rig = rig_view(results) if is_rig(results) else None
    # the RGB frame (stereo, RGB single), a rig's reference, else the one camera a single calibration has
    cams = [c for c in ((rig["reference"],) if rig else ("rgb", "tof", *(results.get("cameras") or {})))
            if any(f"R_{c}_board" in v and f"t_{c}_board_mm" in v for v in allv)]
    if not cams:
        if rig:
            raise Skip(f"no board poses ('views' with R_{rig['reference']}_board / t_{rig['reference']}_board_mm) "
                       "in the results file")
        raise Skip("no board poses ('views' with R_rgb_board / t_rgb_board_mm) in the results file")
    base = cams[0]
    views = [v for v in allv if f"R_{base}_board" in v and f"t_{base}_board_mm" in v]
    board = Board.from_dict(results["board"]) if results.get("board") else None
    outline = board.outline_mm() if board else np.array([[0, 0, 0], [200, 0, 0], [200, 150, 0], [0, 150, 0.0]])
    fig = _figure(7.5, 6.0)
    ax = _axes(fig, left=0.15, right=0.35, bottom=0.1, top=0.35, projection="3d")
    allp = [np.zeros((1, 3))]
    cmap = __import__("matplotlib").colormaps["viridis"]
    loops = []
    for v in views:
        R, t = np.asarray(v[f"R_{base}_board"], float), np.asarray(v[f"t_{base}_board_mm"], float)
        P = outline @ R.T + t
        allp.append(P)
        Q = np.vstack([P, P[:1]])
        loops.append(np.column_stack([Q[:, 0], Q[:, 2], -Q[:, 1]]))  # plot frame, as _line3
    # every board outline in one artist (one 3-D autoscale instead of one per board)
    ax.add_collection3d(Line3DCollection(loops, colors=[cmap(i / max(1, len(views) - 1)) for i in range(len(views))],
                                         linewidths=1.0))
    allp = np.concatenate(allp)
    size = 0.06 * float(np.median(np.linalg.norm(allp[1:], axis=1)))
    poses = camera_poses(results, base)
    for i, (n, R, t) in enumerate(poses):
        if rig:
            color = _FRUSTUM_COLORS[i % len(_FRUSTUM_COLORS)]
        else:  # v1 colours: RGB red, ToF blue
            color = "#c0392b" if n == "rgb" and i == 0 else "#2471a3"
        _frustum(ax, R, t, size if i == 0 else size * 0.8, color, n)
    if rig:  # the axes span every camera of a rig too
        allp = np.vstack([allp, *(t[None, :] for _, _, t in poses)])
    lo, hi = allp.min(0), allp.max(0)
    span = hi - lo
    ax.set_box_aspect((max(span[0], 1), max(span[2], 1), max(span[1], 1)))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm)")
    ax.set_zlabel("-y (mm)")
    ax.set_title(f"Cameras and {len(views)} board poses ({base.upper() if base in ('rgb', 'tof') else base} frame)")
    ax.legend(fontsize=8, loc="upper left")
    ax.view_init(elev=20, azim=-60)
    return _png(fig)


def _depth_arrays(results: dict[str, Any], camera: str | None = None):
    dist, res, views = depth_residual_arrays(results, camera)
    ok = np.isfinite(res)
    if not ok.any():
        raise Skip("no 'depth_residuals' section in the results file" if camera is None
                   else f"{camera}: no 'depth_residuals.{camera}' section in the results file")
    return dist[ok], res[ok], [v for v, o in zip(views, ok) if o]


def depth_histogram(results: dict[str, Any], camera: str | None = None) -> bytes:
    """Histogram of the depth residuals (of a rig's ToF ``camera``; None: the v1 section)."""
    _, r, _ = _depth_arrays(results, camera)
    fig = _figure(6.0, 3.8)
    ax = _axes(fig, left=0.85, right=0.2, bottom=0.55, top=0.35)
    # one step-filled artist instead of one rectangle per bin; same bins and counts
    ax.hist(r, bins=min(60, max(10, int(np.sqrt(len(r))))), color="#2f6fb5", histtype="stepfilled")
    rms = float(np.sqrt(np.mean(r ** 2)))
    ax.axvline(0, color="#333", linewidth=0.8)
    ax.set_title(f"{camera + ': ' if camera else ''}Depth residuals: rms {rms:.3g} mm, {len(r)} samples")
    ax.set_xlabel("depth residual (mm)")
    ax.set_ylabel("samples")
    return _png(fig)


def depth_vs_distance(results: dict[str, Any], camera: str | None = None) -> bytes:
    """Depth residual against distance (of a rig's ToF ``camera``; None: the v1 section)."""
    d, r, _ = _depth_arrays(results, camera)
    ok = np.isfinite(d)
    if not ok.any():
        raise Skip("the depth_residuals section has no distance_mm")
    d, r = d[ok], r[ok]
    fig = _figure(7.0, 3.8)
    ax = _axes(fig, left=0.85, right=0.2, bottom=0.55, top=0.35)
    ax.plot(d, r, linestyle="none", marker="o", markersize=2.75, markeredgewidth=0, alpha=0.6, color="#2f6fb5")
    if len(d) >= 20:
        edges = np.quantile(d, np.linspace(0, 1, 11))
        idx = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, 9)
        mids = [float(np.median(d[idx == k])) for k in range(10) if np.any(idx == k)]
        meds = [float(np.median(r[idx == k])) for k in range(10) if np.any(idx == k)]
        ax.plot(mids, meds, color="#c0392b", linewidth=1.5, label="binned median")
        ax.legend(fontsize=8)
    ax.axhline(0, color="#333", linewidth=0.8)
    ax.set_xlabel("distance (mm)")
    ax.set_ylabel("depth residual (mm)")
    ax.set_title(f"{camera + ': ' if camera else ''}Depth residual against distance")
    return _png(fig)


def distortion_map(results: dict[str, Any], camera: str) -> bytes:
    """|distorted - undistorted| pixel displacement over the image."""
    from ..geometry import undistort_pixels

    cam = _model(results, camera)
    w, h = cam.image_size
    if w <= 1 or h <= 1:
        raise Skip(f"{camera}: no image size")
    u, v = np.meshgrid(np.linspace(0, w - 1, 64), np.linspace(0, h - 1, max(2, round(64 * h / w))))
    px = np.column_stack([u.ravel(), v.ravel()])
    if cam.lens_model == "fisheye":
        # forward: the grid as ideal pinhole pixels, projected through the lens model (the
        # OpenCV undistortion below is for opencv5/8 lenses only)
        from ..geometry import project_points

        rays = np.column_stack([(px[:, 0] - cam.cx) / cam.fx, (px[:, 1] - cam.cy) / cam.fy, np.ones(len(px))])
        ideal, px = px, project_points(rays, cam)
    else:
        xy = undistort_pixels(px, cam)
        ideal = np.column_stack([cam.fx * xy[:, 0] + cam.cx, cam.fy * xy[:, 1] + cam.cy])
    mag = np.hypot(*(px - ideal).T).reshape(u.shape)
    fig, ax, cax = _image_axes(w - 1, h - 1, colorbar=True)
    levels = np.linspace(0, max(float(np.nanmax(mag)), 1e-6), 15)
    cs = ax.contourf(u, v, mag, levels=levels, cmap="viridis")
    ax.contour(u, v, mag, levels=levels[::3], colors="white", linewidths=0.5)
    fig.colorbar(cs, cax=cax, label="|distorted - undistorted| (px)")
    ax.set_xlim(0, w - 1)
    ax.set_ylim(h - 1, 0)
    ax.set_aspect("equal")
    ax.set_title(f"{camera}: distortion magnitude (max {float(np.nanmax(mag)):.3g} px)")
    return _png(fig)


def capture_root(results: dict[str, Any], *, results_path: str | Path | None = None) -> Path | None:
    """The capture set a results file came from, when it is a readable folder.

    Tries ``capture_set`` at the top level, in ``provenance`` and in ``provenance.options``,
    then the folder holding the ``rgb/``, ``ir/`` or ``depth/`` files listed in
    ``provenance.inputs``; relative paths are tried from the working directory and from the
    results file's folder.
    """
    prov = results.get("provenance") or {}
    cands = [results.get("capture_set"), prov.get("capture_set"), (prov.get("options") or {}).get("capture_set")]
    for inp in prov.get("inputs") or []:
        p = Path(str(inp.get("path", ""))) if isinstance(inp, dict) else Path(str(inp))
        if p.parent.name in ("rgb", "ir", "amplitude", "depth"):
            cands.append(str(p.parent.parent))
            break
    bases = [Path.cwd()] + ([Path(results_path).resolve().parent] if results_path else [])
    for c in cands:
        if not isinstance(c, str) or not c:
            continue
        for b in bases:
            p = b / c
            if p.is_dir():
                return p
    return None


_OVERLAY_W = 7.0  # inches: the RGB photo is shown 700 px wide


def _display_rgb(img: np.ndarray, w_px: int, h_px: int) -> np.ndarray:
    """The image as 8-bit RGB, or grey stretched min..max (as ``imshow(cmap="gray")`` shows it),
    resampled (area average) to w_px x h_px for display. img : (H, W, 3) BGR or (H, W)."""
    import cv2

    if (img.shape[1], img.shape[0]) != (w_px, h_px):  # shrink first: the conversions below then touch fewer pixels
        ok = img.dtype in (np.uint8, np.uint16, np.float32)  # what cv2.resize takes as it is
        img = cv2.resize(img if ok else img.astype(np.float32), (w_px, h_px), interpolation=cv2.INTER_AREA)
    if img.ndim == 3:
        if img.dtype != np.uint8:  # 16-bit / float colour: scaled by its maximum
            f = np.nan_to_num(img.astype(np.float32))
            img = np.clip(f * (255.0 / max(1.0, float(f.max()))), 0, 255).astype(np.uint8)
        return img[:, :, ::-1]
    f = np.nan_to_num(img.astype(np.float32))
    lo, hi = float(f.min()), float(f.max())
    return ((f - lo) * (255.0 / (hi - lo)) if hi > lo else np.zeros_like(f)).astype(np.uint8)


def depth_edges_overlay(results: dict[str, Any], root: Path, stem: str, *, capture_set=None) -> bytes:
    """ToF depth edges (corrected, mapped through the extrinsics) drawn over the RGB image.

    capture_set : the already loaded :class:`tofcal.capture.CaptureSet` of ``root`` (default: load it).
    """
    from scipy import ndimage

    from ..capture import load_capture_set, read_depth, read_image
    from ..geometry import points_from_depth, project_points
    from ..rig import DepthModel

    cs = capture_set if capture_set is not None else load_capture_set(root)
    v = next((v for v in cs.views if v.stem == stem), None)
    if v is None or v.rgb is None or v.depth is None:
        raise Skip(f"view {stem}: no rgb and depth files in {root}")
    rgb_cam, tof_cam = _model(results, "rgb"), _model(results, "tof")
    depth = read_depth(v.depth, unit_mm=cs.config.depth_unit_mm)
    if (depth.shape[1], depth.shape[0]) != tuple(tof_cam.image_size):
        raise Skip(f"{v.depth}: depth size {depth.shape[1]}x{depth.shape[0]} is not the ToF image size")
    img = read_image(v.rgb)
    valid = np.isfinite(depth)
    filled = np.where(valid, depth, 0.0)
    hi = ndimage.maximum_filter(filled, size=3)
    lo = ndimage.minimum_filter(np.where(valid, depth, np.inf), size=3)
    thr = np.maximum(30.0, 0.03 * filled)
    edge = valid & (hi - lo > thr) & (filled - lo < thr / 2)
    vv, uu = np.nonzero(edge)
    if not len(uu):
        raise Skip(f"view {stem}: no depth edges found")
    dm = DepthModel.from_dict(results.get("depth_model") or {})
    from ..depth_model import normalized_pixel

    z = dm.apply(depth[vv, uu], pix_n=normalized_pixel(np.column_stack([uu, vv]), tof_cam.image_size))
    P_tof = points_from_depth(np.column_stack([uu, vv]).astype(float), z, tof_cam,
                              depth_kind=results.get("depth_kind", "z"))
    ext = results["extrinsics"]["tof_to_rgb"]
    P_rgb = P_tof @ np.asarray(ext["R"], float).T + np.asarray(ext["t_mm"], float)
    P_rgb = P_rgb[P_rgb[:, 2] > 0]
    p = project_points(P_rgb, rgb_cam)
    ih, iw = img.shape[:2]
    top = 0.35
    fig = _figure(_OVERLAY_W, _OVERLAY_W * ih / iw + top)
    fig.patch.set_alpha(0.0)  # drawn transparent, then composited over the photo and white (below)
    ax = _axes(fig, left=0.0, right=0.0, bottom=0.0, top=top)
    ax.plot(p[:, 0], p[:, 1], linestyle="none", marker="o", markersize=2.2, markeredgewidth=0,
            color="#00ff66")
    ax.set_xlim(0, iw)
    ax.set_ylim(ih, 0)
    ax.set_title(f"view {stem}: ToF depth edges (green) over RGB")
    ax.set_axis_off()
    return _encode_png(_over_photo(_render(fig), ax, img))


def _over_photo(rgba: np.ndarray, ax, img: np.ndarray) -> np.ndarray:
    """The transparent rendering ``rgba`` (H, W, 4) composited over white with ``img`` filling the
    axes box: the same picture as ``imshow`` under the artists, without matplotlib resampling the photo."""
    H, W = rgba.shape[:2]
    bb = ax.get_window_extent()  # display px, origin bottom-left
    x0, x1 = int(round(bb.x0)), int(round(bb.x1))
    r0, r1 = H - int(round(bb.y1)), H - int(round(bb.y0))
    x0, x1, r0, r1 = max(0, x0), min(W, x1), max(0, r0), min(H, r1)
    bg = np.full((H, W, 3), 255, np.uint8)
    if x1 > x0 and r1 > r0:
        shown = _display_rgb(img, x1 - x0, r1 - r0)
        bg[r0:r1, x0:x1] = shown[:, :, None] if shown.ndim == 2 else shown
    a = rgba[:, :, 3:4].astype(np.uint16)
    out = (rgba[:, :, :3].astype(np.uint16) * a + bg.astype(np.uint16) * (255 - a) + 127) // 255
    return out.astype(np.uint8)


def make_plots(results: dict[str, Any], *, root: str | Path | None = None,
               results_path: str | Path | None = None) -> tuple[list[Plot], list[str]]:
    """Every plot the results allow, and one note per plot that was skipped.

    root : the capture set for the ToF-edges overlay (default: :func:`capture_root`).
    """
    plots: list[Plot] = []
    notes: list[str] = []

    def add(key: str, title: str, fn: Callable[[], bytes], caption: str = "") -> None:
        try:
            plots.append(Plot(key, title, fn(), caption))
        except (Skip, TofcalError) as e:
            notes.append(f"{title}: omitted ({e})")

    add("per_view", "Per-view mean reprojection error", lambda: per_view_bars(results),
        "Mean error per view (MATLAB showReprojectionErrors); dashed: overall mean; hatched: excluded.")
    for c in _cameras(results):
        add(f"scatter_{c}", f"Residual scatter: {c}", lambda c=c: residual_scatter(results, c))
        add(f"vectors_{c}", f"Residual vectors: {c}", lambda c=c: residual_vectors(results, c))
        add(f"coverage_{c}", f"Coverage: {c}", lambda c=c: coverage_heatmap(results, c))
        add(f"distortion_{c}", f"Distortion magnitude: {c}", lambda c=c: distortion_map(results, c))
    add("rig3d", "Cameras and board poses", lambda: rig_3d(results))
    cams = results.get("cameras") or {}
    from ..formats.results import is_rig, tof_cameras

    if is_rig(results):
        for c in tof_cameras(results):
            add(f"depth_hist_{c}", f"Depth residual histogram: {c}", lambda c=c: depth_histogram(results, c))
            add(f"depth_dist_{c}", f"Depth residual against distance: {c}", lambda c=c: depth_vs_distance(results, c))
        if tof_cameras(results):
            notes.append("ToF depth edges over RGB: omitted (not drawn for a rig file yet)")
    elif "tof" in cams or results.get("depth_model") or results.get("depth_residuals"):
        add("depth_hist", "Depth residual histogram", lambda: depth_histogram(results))
        add("depth_dist", "Depth residual against distance", lambda: depth_vs_distance(results))
    if "rgb" in cams and "tof" in cams and (results.get("extrinsics") or {}).get("tof_to_rgb", {}).get("R"):
        r = Path(root) if root else capture_root(results, results_path=results_path)
        if r is None or not r.is_dir():
            notes.append("ToF depth edges over RGB: omitted (the capture set is not readable: no existing "
                         "'capture_set' folder in the results' provenance; pass --capture-set)")
        else:
            cs = None
            try:
                from ..capture import load_capture_set

                cs = load_capture_set(r)
                stems = [v.stem for v in cs.paired("rgb", "depth")]
            except Exception as e:  # an unreadable capture set must not stop the report
                stems = []
                notes.append(f"ToF depth edges over RGB: omitted ({e})")
            else:
                if not stems:
                    notes.append(f"ToF depth edges over RGB: omitted ({r}: no view with rgb and depth)")
            for s in stems[:1] + stems[len(stems) // 2: len(stems) // 2 + 1] if len(stems) > 1 else stems:
                add(f"edges_{s}", f"ToF depth edges over RGB: view {s}",
                    lambda s=s: depth_edges_overlay(results, r, s, capture_set=cs))
    return plots, notes
