"""A z-buffered rasterizer of quads on OpenCV's triangle rasterizer (``cv2.triangleRasterize``).

Each quad is two triangles (corners 0-1-2 and 0-2-3); a pixel centre (OpenCV convention,
docs/conventions.md) inside a triangle gets the depth interpolated linearly in 1/z over the
triangle (exact for a planar patch seen through a pinhole), and where several quads cover a
pixel the nearest wins.

The quads come already projected (through any lens model), so they are handed to OpenCV's
pinhole rasterizer as points whose pinhole image is the given pixel position at the given
depth; its z-buffer picks the nearest triangle per pixel, and its flat-shaded colour buffer
carries the winning triangle's id. The depth itself is then evaluated in float64 from that
triangle's 1/z plane (OpenCV's buffer is float32).
"""

from __future__ import annotations

import cv2
import numpy as np

_ID_BITS = 12  # the triangle id travels as two 12-bit fractions of the colour channels


def rasterize_quads(corners_px: np.ndarray, corners_z: np.ndarray, size: tuple[int, int], *,
                    max_px: int = 64) -> tuple[np.ndarray, np.ndarray, int]:
    """Rasterize N quads into a (h, w) z-buffer.

    corners_px : (N, 4, 2) float, the corners in order around the quad (px);
    corners_z : (N, 4) float, their depth (mm, > 0); size : (width, height);
    max_px : quads whose bounding box is wider or taller than this are skipped (counted).
    Returns (zbuf (h, w) float64, inf where no quad; winner (h, w) int64, the index of the
    quad that won, -1 where none; the number of quads skipped as too large).
    """
    w, h = int(size[0]), int(size[1])
    P = np.asarray(corners_px, float).reshape(-1, 4, 2)
    Z = np.asarray(corners_z, float).reshape(-1, 4)
    zbuf = np.full(h * w, np.inf)
    winner = np.full(h * w, -1, np.int64)
    ok = np.isfinite(P).all(axis=(1, 2)) & np.isfinite(Z).all(axis=1) & (Z > 0).all(axis=1)
    lo, hi = P.min(axis=1), P.max(axis=1)
    with np.errstate(invalid="ignore"):
        big = (hi[:, 0] - lo[:, 0] > max_px) | (hi[:, 1] - lo[:, 1] > max_px)
        seen = (hi[:, 0] >= -1) & (lo[:, 0] <= w) & (hi[:, 1] >= -1) & (lo[:, 1] <= h)
    n_big = int(np.sum(big & ok))
    keep = np.nonzero(ok & ~big & seen)[0]
    n = len(keep)
    if n == 0 or 2 * n >= 1 << (2 * _ID_BITS):
        if n:
            raise ValueError(f"{n} quads: more than the rasterizer's {1 << (2 * _ID_BITS - 1)}")
        return zbuf.reshape(h, w), winner.reshape(h, w), n_big
    tri = np.concatenate([P[keep][:, [0, 1, 2]], P[keep][:, [0, 2, 3]]])  # (2n, 3, 2) px
    tz = np.concatenate([Z[keep][:, [0, 1, 2]], Z[keep][:, [0, 2, 3]]])  # (2n, 3) mm
    tid = _opencv_ids(tri, tz, w, h)
    pix = np.nonzero(tid >= 0)[0]
    t = tid[pix]
    # 1/z is affine in the pixel position over a triangle: 1/z = al x + be y + ga
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    den = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    inv = np.where(den != 0, 1.0 / np.where(den != 0, den, 1.0), 0.0)
    iz = 1.0 / tz
    d1, d2 = iz[:, 1] - iz[:, 0], iz[:, 2] - iz[:, 0]
    al = (e2[:, 1] * d1 - e1[:, 1] * d2) * inv
    be = (e1[:, 0] * d2 - e2[:, 0] * d1) * inv
    ga = iz[:, 0] - al * a[:, 0] - be * a[:, 1]
    y, x = np.divmod(pix, w)
    zbuf[pix] = 1.0 / (al[t] * x + be[t] * y + ga[t])
    winner[pix] = keep[t % n]
    return zbuf.reshape(h, w), winner.reshape(h, w), n_big


def _opencv_ids(tri: np.ndarray, tz: np.ndarray, w: int, h: int) -> np.ndarray:
    """OpenCV's z-buffered pass over triangles ``tri`` (T, 3, 2) px at depths ``tz`` (T, 3): the
    id of the nearest triangle per pixel, flat (h*w,), -1 where none.

    OpenCV's camera looks down -z with y up, the principal point at the image centre, pixel
    centres at +0.5 and fovY = 90 deg (a focal length of h/2): a point at pixel (u, v), depth
    z is ((u + 0.5 - w/2) z / f, (h/2 - v - 0.5) z / f, -z).
    """
    f = 0.5 * h
    V = np.empty(tri.shape[:2] + (3,))
    V[..., 0] = (tri[..., 0] + 0.5 - 0.5 * w) / f * tz
    V[..., 1] = (0.5 * h - 0.5 - tri[..., 1]) / f * tz
    V[..., 2] = -tz
    verts = V.reshape(-1, 3).astype(np.float32)
    ind = np.arange(len(verts), dtype=np.int32).reshape(-1, 3)
    colors = np.zeros((len(verts), 3), np.float32)
    tid = np.arange(1, len(tri) + 1)  # 0 = no triangle
    scale = float(1 << _ID_BITS)
    colors[0::3, 0] = (tid & ((1 << _ID_BITS) - 1)) / scale  # flat shading: the first vertex's colour
    colors[0::3, 1] = (tid >> _ID_BITS) / scale
    near, far = 0.5 * float(tz.min()), 2.0 * float(tz.max())
    settings = (cv2.TriangleRasterizeSettings().setShadingType(cv2.RASTERIZE_SHADING_FLAT)
                .setCullingMode(cv2.RASTERIZE_CULLING_NONE))
    color_buf, _ = cv2.triangleRasterize(
        verts, ind, colors, np.zeros((h, w, 3), np.float32), np.full((h, w), far, np.float32),
        np.eye(4), np.pi / 2, near, far, settings)
    ids = np.rint(color_buf[..., 0] * scale).astype(np.int64) + \
        (np.rint(color_buf[..., 1] * scale).astype(np.int64) << _ID_BITS)
    return ids.ravel() - 1
