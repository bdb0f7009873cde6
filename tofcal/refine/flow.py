"""Dense correspondence between a fixed bridge camera and a floating one (tofcal.refine).

Both images are resampled into one virtual pinhole camera ``V``: the floating camera's
offline intrinsics (fx, fy, cx, cy, no distortion, its image size) and offline orientation.
The bridge image is resampled from the bridge's own centre (a rotation and a change of lens:
exact, no depth needed), the floating image from its own centre through its offline lens, so
the two ``V`` images differ by the small parallax of the baseline and by what the floating
lens did in this shot. Dense optical flow between them (:func:`dense_flow`, OpenCV DIS or
Farneback) then moves a bridge pixel to the floating image; :func:`floating_pixels` undoes the
floating image's resampling with the same offline lens, so the offline model's error is not in
the correspondence (it only chose the resampling). Frames, units and pixel centres:
docs/conventions.md; the method: docs/refine.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import CameraModel
from ..errors import InputError
from ..projection import model_intrinsics as _intr, model_lens as _lens

FLOW_METHODS = ("dis", "farneback")


@dataclass(frozen=True)
class VirtualView:
    """The common virtual pinhole camera: K_v (3, 3), size (w, h) and R_cam_v, the rotation
    from V's frame into a camera's frame, per camera ({"floating": ..., "bridge": ...})."""

    K: np.ndarray
    size: tuple[int, int]
    R_floating_v: np.ndarray
    R_bridge_v: np.ndarray


def resample_map(model: CameraModel, R_cam_v: np.ndarray, K_v: np.ndarray, size: tuple[int, int]):
    """(map_x, map_y) float32 (h, w): the pixel of camera ``model`` that each pixel of the
    virtual pinhole (K_v, size) sees along the same ray (rotated by R_cam_v), NaN-free (-1
    outside the model)."""
    from ..geometry import pixel_grid
    from ..projection import project

    w, h = size
    px = pixel_grid(w, h)
    rays = np.column_stack([(px[:, 0] - K_v[0, 2]) / K_v[0, 0], (px[:, 1] - K_v[1, 2]) / K_v[1, 1], np.ones(len(px))])
    rc = rays @ np.asarray(R_cam_v, float).T
    uv = np.full((len(px), 2), -1.0)
    front = rc[:, 2] > 1e-6
    with np.errstate(invalid="ignore", over="ignore"):
        uv[front] = project(rc[front], _intr(model), jac=False, lens_model=_lens(model))[0]
    uv[~np.all(np.isfinite(uv), axis=1)] = -1.0
    return uv[:, 0].reshape(h, w).astype(np.float32), uv[:, 1].reshape(h, w).astype(np.float32)


def grey(img: np.ndarray) -> np.ndarray:
    """(h, w) float32 grey of a BGR or grey image (0..255 scale)."""
    import cv2

    a = np.asarray(img)
    if a.ndim == 3:
        a = cv2.cvtColor(a if a.dtype == np.uint8 else a.astype(np.float32), cv2.COLOR_BGR2GRAY)
    return a.astype(np.float32)


def resample(img: np.ndarray, maps) -> np.ndarray:
    """``img`` (grey float32) resampled through ``maps`` (bilinear, 0 outside)."""
    import cv2

    return cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def dense_flow(a: np.ndarray, b: np.ndarray, *, method: str = "dis", patch_px: int = 8) -> np.ndarray:
    """(h, w, 2) float32 flow F from image ``a`` to image ``b`` (grey float32, same size):
    ``b(p + F(p)) ~ a(p)``. method ``dis``: cv2.DISOpticalFlow (preset medium, patches of
    ``patch_px`` at a stride of a quarter of it, every pyramid level down to full resolution,
    variational refinement); ``farneback``: cv2.calcOpticalFlowFarneback (5 levels, a window
    of ``2 patch_px - 1``)."""
    import cv2

    if method not in FLOW_METHODS:
        raise InputError(f"refine: unknown flow method {method!r}; known: {', '.join(FLOW_METHODS)}")
    a8 = np.clip(a, 0, 255).astype(np.uint8)
    b8 = np.clip(b, 0, 255).astype(np.uint8)
    if method == "dis":
        dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.setFinestScale(0)
        dis.setPatchSize(int(patch_px))
        dis.setPatchStride(max(1, int(patch_px) // 4))
        dis.setGradientDescentIterations(25)
        dis.setVariationalRefinementIterations(10)
        return dis.calc(a8, b8, None)
    return cv2.calcOpticalFlowFarneback(a8, b8, None, 0.5, 5, 2 * int(patch_px) - 1, 5, 5, 1.1, 0)


def sample(field: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, c) of an (h, w[, c]) field at (N, 2) pixels, exact (cv2.remap rounds
    positions to 1/32 px), positions clipped to the image (replicated border)."""
    f = np.asarray(field, np.float64)
    if f.ndim == 2:
        f = f[:, :, None]
    h, w = f.shape[:2]
    u = np.clip(np.asarray(uv[:, 0], float), 0, w - 1)
    v = np.clip(np.asarray(uv[:, 1], float), 0, h - 1)
    x0 = np.minimum(np.floor(u).astype(int), w - 2) if w > 1 else np.zeros(len(u), int)
    y0 = np.minimum(np.floor(v).astype(int), h - 2) if h > 1 else np.zeros(len(v), int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    a, b = (u - x0)[:, None], (v - y0)[:, None]
    return (f[y0, x0] * (1 - a) * (1 - b) + f[y0, x1] * a * (1 - b) + f[y1, x0] * (1 - a) * b
            + f[y1, x1] * a * b)


def texture_strength(img: np.ndarray, *, window_px: int = 7) -> np.ndarray:
    """(h, w) the smaller eigenvalue of the structure tensor over ``window_px`` (grey levels^2
    per px^2, cv2.cornerMinEigenVal): where it is small, flow is not determined (no texture,
    or texture along one direction only)."""
    import cv2

    return cv2.cornerMinEigenVal(np.asarray(img, np.float32) / 255.0, window_px, 3) * 255.0 ** 2


def floating_pixels(q_v: np.ndarray, view: VirtualView, offline: CameraModel) -> np.ndarray:
    """(N, 2) pixels of the floating image from (N, 2) pixels of its virtual resampling: the
    ray of V's pixel, rotated into the floating frame, through the offline lens (the exact
    inverse of the resampling :func:`resample_map` made)."""
    from ..projection import project

    K = view.K
    rays = np.column_stack([(q_v[:, 0] - K[0, 2]) / K[0, 0], (q_v[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(q_v))])
    return project(rays @ view.R_floating_v.T, _intr(offline), jac=False, lens_model=_lens(offline))[0]


def virtual_pixels(points_bridge: np.ndarray, view: VirtualView) -> np.ndarray:
    """(N, 2) pixels in V of (N, 3) points in the bridge frame, seen from the bridge's centre
    (the bridge image's resampling into V holds them there)."""
    P = np.asarray(points_bridge, float) @ view.R_bridge_v  # into V's frame: R_v_bridge = R_bridge_v^T
    K = view.K
    return np.column_stack([K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2], K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]])
