"""A z-buffered rasterizer of quads, vectorized with numpy (no per-pixel Python loop).

Each quad is two triangles (corners 0-1-2 and 0-2-3); a pixel centre (OpenCV convention,
docs/conventions.md) inside a triangle gets the depth interpolated linearly in 1/z over the
triangle (exact for a planar patch seen through a pinhole), and where several quads cover a
pixel the nearest wins. The candidate pixels of every quad are its bounding box, generated
for all quads at once (``np.repeat``) in chunks of bounded size, and the winners are found
by one sort per chunk.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-9  # pixel centres on a shared edge belong to both quads (no cracks)


def rasterize_quads(corners_px: np.ndarray, corners_z: np.ndarray, size: tuple[int, int], *,
                    max_px: int = 64, chunk: int = 4_000_000) -> tuple[np.ndarray, np.ndarray, int]:
    """Rasterize N quads into a (h, w) z-buffer.

    corners_px : (N, 4, 2) float, the corners in order around the quad (px);
    corners_z : (N, 4) float, their depth (mm, > 0); size : (width, height);
    max_px : quads whose bounding box is wider or taller than this are skipped (counted);
    chunk : candidate pixels per pass (bounds the memory).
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
        x0 = np.clip(np.ceil(lo[:, 0] - _EPS), 0, w)
        x1 = np.clip(np.floor(hi[:, 0] + _EPS), -1, w - 1)
        y0 = np.clip(np.ceil(lo[:, 1] - _EPS), 0, h)
        y1 = np.clip(np.floor(hi[:, 1] + _EPS), -1, h - 1)
    nx, ny = np.where(ok, x1 - x0 + 1, 0), np.where(ok, y1 - y0 + 1, 0)
    big = (hi[:, 0] - lo[:, 0] > max_px) | (hi[:, 1] - lo[:, 1] > max_px)
    n_big = int(np.sum(big & ok))
    keep = np.nonzero(ok & ~big & (nx > 0) & (ny > 0))[0]
    if keep.size == 0:
        return zbuf.reshape(h, w), winner.reshape(h, w), n_big
    nx, ny = nx[keep].astype(np.int64), ny[keep].astype(np.int64)
    x0, y0 = x0[keep].astype(np.int64), y0[keep].astype(np.int64)
    counts = nx * ny
    ends = np.cumsum(counts)
    start = 0
    while start < keep.size:
        base = ends[start - 1] if start else 0
        stop = int(np.searchsorted(ends, base + chunk, side="right"))
        stop = max(stop, start + 1)
        sel = slice(start, stop)
        _chunk(keep[sel], P, Z, x0[sel], y0[sel], nx[sel], counts[sel], w, zbuf, winner)
        start = stop
    return zbuf.reshape(h, w), winner.reshape(h, w), n_big


def _chunk(ids, P, Z, x0, y0, nx, counts, w, zbuf, winner) -> None:
    total = int(counts.sum())
    q = np.repeat(np.arange(len(ids)), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(total) - first[q]
    px = (x0[q] + k % nx[q]).astype(float)
    py = (y0[q] + k // nx[q]).astype(float)
    quad = ids[q]
    best_z = np.full(total, np.inf)
    for tri in ((0, 1, 2), (0, 2, 3)):
        a, b, c = (P[quad, i] for i in tri)
        za, zb, zc = (Z[quad, i] for i in tri)
        e1x, e1y = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        e2x, e2y = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
        den = e1x * e2y - e1y * e2x
        dx, dy = px - a[:, 0], py - a[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            wb = (dx * e2y - dy * e2x) / den
            wc = (e1x * dy - e1y * dx) / den
        wa = 1.0 - wb - wc
        inside = (den != 0) & (wa >= -_EPS) & (wb >= -_EPS) & (wc >= -_EPS)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = 1.0 / (wa / za + wb / zb + wc / zc)
        best_z = np.where(inside & (z < best_z), z, best_z)
    hit = np.isfinite(best_z)
    pix = (py[hit] * w + px[hit]).astype(np.int64)
    z, quad = best_z[hit], quad[hit]
    order = np.lexsort((z, pix))
    pix, z, quad = pix[order], z[order], quad[order]
    lead = np.ones(len(pix), bool)
    lead[1:] = pix[1:] != pix[:-1]
    pix, z, quad = pix[lead], z[lead], quad[lead]
    better = z < zbuf[pix]
    zbuf[pix[better]] = z[better]
    winner[pix[better]] = quad[better]
