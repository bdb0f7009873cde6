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
    """One pass over the candidate pixels of quads ``ids``. Per quad and triangle the
    barycentric coordinates are affine in the pixel position (set up once per quad), and the
    per-quad values are spread over the quad's candidates with ``np.repeat`` (no gathers)."""
    total = int(counts.sum())
    first = np.cumsum(counts) - counts
    k = np.arange(total) - np.repeat(first, counts)
    nxr = np.repeat(nx, counts)
    ky = k // nxr
    px = (np.repeat(x0, counts) + (k - ky * nxr)).astype(float)
    py = (np.repeat(y0, counts) + ky).astype(float)
    Pq, iZ = P[ids], 1.0 / Z[ids]
    best_iz = np.full(total, -np.inf)
    for tri in ((0, 1, 2), (0, 2, 3)):
        a, b, c = (Pq[:, i] for i in tri)
        e1, e2 = b - a, c - a
        den = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        good = den != 0
        inv = np.where(good, 1.0 / np.where(good, den, 1.0), 0.0)
        # wb = A dx + B dy, wc = C dx + D dy with (dx, dy) = p - a
        coef = [e2[:, 1] * inv, -e2[:, 0] * inv, -e1[:, 1] * inv, e1[:, 0] * inv]
        A, B, C, D = (np.repeat(v, counts) for v in coef)
        dx = px - np.repeat(a[:, 0], counts)
        dy = py - np.repeat(a[:, 1], counts)
        wb = A * dx + B * dy
        wc = C * dx + D * dy
        wa = 1.0 - wb - wc
        inside = np.repeat(good, counts) & (wa >= -_EPS) & (wb >= -_EPS) & (wc >= -_EPS)
        iza, izb, izc = (np.repeat(iZ[:, i], counts) for i in tri)
        iz = iza + wb * (izb - iza) + wc * (izc - iza)
        best_iz = np.where(inside & (iz > best_iz), iz, best_iz)
    hit = best_iz > 0  # 1 / z of the nearest triangle covering the candidate
    pix = (py[hit] * w + px[hit]).astype(np.int64)
    z = 1.0 / best_iz[hit]
    quad = np.repeat(ids, counts)[hit]
    order = np.lexsort((z, pix))
    pix, z, quad = pix[order], z[order], quad[order]
    lead = np.ones(len(pix), bool)
    lead[1:] = pix[1:] != pix[:-1]
    pix, z, quad = pix[lead], z[lead], quad[lead]
    better = z < zbuf[pix]
    zbuf[pix[better]] = z[better]
    winner[pix[better]] = quad[better]
