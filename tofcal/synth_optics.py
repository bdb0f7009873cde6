"""Image formation shared by the synthetic renderers (boards, scenes, raw ToF frames)."""

from __future__ import annotations

import numpy as np


def vignette(size: tuple[int, int], strength: float) -> np.ndarray:
    """(h, w) multiplicative falloff 1 - strength * r^2, r = 1 at the image corner."""
    w, h = size
    u, v = np.meshgrid((np.arange(w) - (w - 1) / 2) / ((w - 1) / 2),
                       (np.arange(h) - (h - 1) / 2) / ((h - 1) / 2))
    return 1.0 - strength * (u * u + v * v) / 2.0


def blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """``img`` blurred by a Gaussian of ``sigma`` px (reflected borders); unchanged for sigma <= 0."""
    import cv2

    if sigma <= 0:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)
