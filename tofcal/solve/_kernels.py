"""Vectorized projection / unprojection with analytic Jacobians for the joint stereo solve.

Intrinsics vectors are ``[fx, fy, cx, cy, d_0 .. d_{n-1}]`` with the distortion in OpenCV
order (k1 k2 p1 p2 k3 [k4 k5 k6]); pixels in the OpenCV centre convention
(docs/conventions.md). All functions take (M, ...) stacks and return (M, ...) stacks.
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """(M, 3) -> (M, 3, 3) cross-product matrices, ``skew(a) @ b == a x b``."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1),
                     np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def distort(xy: np.ndarray, dist: np.ndarray, *, jac: bool = True, jac_dist: bool = True):
    """OpenCV distortion of (M, 2) normalized points.

    Returns (xyd (M, 2), d xyd / d xy (M, 2, 2), d xyd / d dist (M, 2, n)) with n = len(dist)
    (the Jacobians are None when ``jac`` is False; the last one when ``jac_dist`` is False).
    """
    n = len(dist)
    d = np.zeros(8)
    d[:n] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r4, r6 = r2 * r2, r2 * r2 * r2
    num = 1 + k1 * r2 + k2 * r4 + k3 * r6
    den = 1 + k4 * r2 + k5 * r4 + k6 * r6
    rad = num / den
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    out = np.stack([xd, yd], 1)
    if not jac:
        return out, None, None
    dnum = k1 + 2 * k2 * r2 + 3 * k3 * r4
    dden = k4 + 2 * k5 * r2 + 3 * k6 * r4
    drad = (dnum * den - num * dden) / (den * den)
    Jxy = np.empty((len(x), 2, 2))
    Jxy[:, 0, 0] = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
    Jxy[:, 0, 1] = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    Jxy[:, 1, 0] = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    Jxy[:, 1, 1] = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
    if not jac_dist:
        return out, Jxy, None
    Jk = np.zeros((len(x), 2, 8))
    for j, rp in ((0, r2), (1, r4), (4, r6)):
        Jk[:, 0, j] = x * rp / den
        Jk[:, 1, j] = y * rp / den
    for j, rp in ((5, r2), (6, r4), (7, r6)):
        Jk[:, 0, j] = -x * num * rp / (den * den)
        Jk[:, 1, j] = -y * num * rp / (den * den)
    Jk[:, 0, 2] = 2 * x * y
    Jk[:, 1, 2] = r2 + 2 * y * y
    Jk[:, 0, 3] = r2 + 2 * x * x
    Jk[:, 1, 3] = 2 * x * y
    return out, Jxy, Jk[:, :, :n]


def project(P: np.ndarray, intr: np.ndarray, *, jac: bool = True):
    """Project (M, 3) camera-frame points.

    Returns (uv (M, 2), d uv / d P (M, 2, 3), d uv / d intr (M, 2, 4 + n)).
    """
    z = P[:, 2]
    xy = P[:, :2] / z[:, None]
    fx, fy = intr[0], intr[1]
    xyd, Jxy, Jk = distort(xy, intr[4:], jac=jac)
    uv = np.stack([fx * xyd[:, 0] + intr[2], fy * xyd[:, 1] + intr[3]], 1)
    if not jac:
        return uv, None, None
    M = len(z)
    dxy_dP = np.zeros((M, 2, 3))
    dxy_dP[:, 0, 0] = 1 / z
    dxy_dP[:, 1, 1] = 1 / z
    dxy_dP[:, 0, 2] = -xy[:, 0] / z
    dxy_dP[:, 1, 2] = -xy[:, 1] / z
    F = np.array([fx, fy])
    dP = F[None, :, None] * np.einsum("mij,mjk->mik", Jxy, dxy_dP)
    dI = np.zeros((M, 2, len(intr)))
    dI[:, 0, 0] = xyd[:, 0]
    dI[:, 1, 1] = xyd[:, 1]
    dI[:, 0, 2] = 1.0
    dI[:, 1, 3] = 1.0
    dI[:, :, 4:] = F[None, :, None] * Jk
    return uv, dP, dI


def undistort(uv: np.ndarray, intr: np.ndarray, *, iterations: int = 30) -> np.ndarray:
    """Undistorted normalized coordinates (M, 2) of (M, 2) pixels: Newton on the distortion
    from the distorted coordinates, until every step is below 1e-13 (or ``iterations``)."""
    fx, fy, cx, cy = intr[:4]
    dist = intr[4:]
    xd = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy], 1)
    xy = xd.copy()
    if np.any(dist):
        for _ in range(iterations):
            f, Jxy, _ = distort(xy, dist, jac_dist=False)
            res = f - xd
            det = Jxy[:, 0, 0] * Jxy[:, 1, 1] - Jxy[:, 0, 1] * Jxy[:, 1, 0]
            step = np.stack([(Jxy[:, 1, 1] * res[:, 0] - Jxy[:, 0, 1] * res[:, 1]) / det,
                             (-Jxy[:, 1, 0] * res[:, 0] + Jxy[:, 0, 0] * res[:, 1]) / det], 1)
            xy = xy - step
            if np.max(np.abs(step)) < 1e-13:
                break
    return xy


def unproject(uv: np.ndarray, intr: np.ndarray, *, jac: bool = True, iterations: int = 30,
              xy: np.ndarray | None = None):
    """Undistorted normalized coordinates of (M, 2) pixels (:func:`undistort`).

    Returns (xy (M, 2), d xy / d intr (M, 2, 4 + n)); the Jacobian follows from the
    implicit function theorem on ``distort(xy) = ((u - cx) / fx, (v - cy) / fy)``.
    xy : (M, 2) the result of ``undistort(uv, intr)`` when already known (it is not
    recomputed).
    """
    fx, fy, cx, cy = intr[:4]
    dist = intr[4:]
    if xy is None:
        xy = undistort(uv, intr, iterations=iterations)
    if not jac:
        return xy, None
    xd = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy], 1)
    _, Jxy, Jk = distort(xy, dist)
    M = len(xy)
    rhs = np.zeros((M, 2, len(intr)))
    rhs[:, 0, 0] = -xd[:, 0] / fx
    rhs[:, 1, 1] = -xd[:, 1] / fy
    rhs[:, 0, 2] = -1 / fx
    rhs[:, 1, 3] = -1 / fy
    rhs[:, :, 4:] = -Jk
    return xy, np.linalg.solve(Jxy, rhs)
