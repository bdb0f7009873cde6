"""The quad z-buffer against a per-pixel brute force: coverage, nearest quad, 1/z interpolation."""

from __future__ import annotations

import numpy as np

from tofcal.depth.raster import rasterize_quads


def _brute(P, Z, w, h):
    """Per pixel centre and triangle: barycentric inside test, 1/z interpolation, nearest wins."""
    zbuf, win = np.full((h, w), np.inf), np.full((h, w), -1)
    for q in range(len(P)):
        for tri in ((0, 1, 2), (0, 2, 3)):
            a, b, c = P[q, list(tri)]
            M = np.column_stack([b - a, c - a])
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            for y in range(h):
                for x in range(w):
                    wb, wc = np.linalg.solve(M, np.array([x, y], float) - a)
                    wa = 1 - wb - wc
                    if min(wa, wb, wc) < 0:
                        continue
                    iz = wa / Z[q, tri[0]] + wb / Z[q, tri[1]] + wc / Z[q, tri[2]]
                    if 1 / iz < zbuf[y, x]:
                        zbuf[y, x], win[y, x] = 1 / iz, q
    return zbuf, win


def test_quads_match_a_brute_force_z_buffer():
    rng = np.random.default_rng(3)
    w, h = 24, 18
    n = 30
    centre = rng.uniform([-2, -2], [w + 2, h + 2], (n, 1, 2))  # some quads partly outside
    angle = np.sort(rng.uniform(0, 2 * np.pi, (n, 4)), axis=1)  # convex, either winding
    radius = rng.uniform(1.5, 5, (n, 4, 1))
    P = centre + radius * np.stack([np.cos(angle), np.sin(angle)], -1)
    P[::2] = P[::2, ::-1]  # reversed winding for half of them (no culling)
    Z = rng.uniform(500, 3000, (n, 4))  # tilted patches overlapping in depth
    zbuf, win, n_big = rasterize_quads(P, Z, (w, h), max_px=64)
    z_ref, win_ref = _brute(P, Z, w, h)
    assert n_big == 0
    assert np.array_equal(np.isfinite(zbuf), np.isfinite(z_ref))
    assert np.isfinite(z_ref).sum() > 0.4 * w * h  # the scene is not mostly empty (194 of 432)
    assert np.array_equal(win, win_ref)
    # float64 depth from the winner's 1/z plane: agreement to rounding
    np.testing.assert_allclose(zbuf[np.isfinite(z_ref)], z_ref[np.isfinite(z_ref)], rtol=1e-10)


def test_large_invalid_and_offscreen_quads():
    P = np.array([[[0, 0], [100, 0], [100, 100], [0, 100]],          # bounding box > max_px
                  [[2, 2], [6, 2], [6, 6], [2, 6]],                   # ordinary
                  [[np.nan, 1], [3, 1], [3, 3], [1, 3]],              # not projected
                  [[50, 50], [55, 50], [55, 55], [50, 55]]], float)   # off the image
    Z = np.array([[100.0] * 4, [1000.0] * 4, [10.0] * 4, [10.0] * 4])
    Z2 = Z.copy()
    zbuf, win, n_big = rasterize_quads(P, Z, (10, 8), max_px=20)
    assert n_big == 1
    assert set(np.unique(win)) == {-1, 1}
    assert np.sum(win == 1) == 25 and np.allclose(zbuf[win == 1], 1000.0)
    Z2[1, 0] = -1.0  # a corner behind the camera: the quad is not drawn
    assert (rasterize_quads(P, Z2, (10, 8), max_px=20)[1] == -1).all()
