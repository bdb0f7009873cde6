"""ToF IR amplitude enhancement: 16-bit stretch for viewing and 8-bit input for detectors.

A ToF amplitude image is dark, low in contrast, often 16-bit with a few hot pixels and a
strong illumination fall-off. :func:`minmax16` is the seed method (per-image min-max to the
full 16-bit range); :func:`enhance_ir` adds percentile clipping (default 0.5 / 99.5 % so a
hot pixel cannot waste the range), optional CLAHE on the 16-bit result and a gamma.

Masks are always built from the ORIGINAL data, never from the stretched image:

- ``saturated_mask``: pixels at the top code of the input (65535 for uint16, 255 for uint8;
  for float input, the maximum when more than one pixel holds it -- a clipped sensor).
- ``nosignal_mask``: pixels at or near zero (``<= nosignal_level``, by default 0.1 % of the
  image's 99.5th percentile: a dark 16-bit sensor's weak but valid pixels are not "no signal").

Contrast figures (``stats``): when a board mask is given, the board contrast is the
Michelson contrast ``(p95 - p5) / (p95 + p5)`` of the pixels under the mask. Without one,
a robust proxy is used: the same figure over the central region (the middle half of the
image in each axis), where a board usually is. Both are computed on the input and on the
16-bit output (each normalised by its own code range), so "before" and "after" are
comparable. Pixel coordinates follow docs/conventions.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError

METHODS = ("percentile", "minmax")


@dataclass
class EnhanceResult:
    """Result of :func:`enhance_ir`.

    image16 : (h, w) uint16, the stretched image.
    image8 : (h, w) uint8, the same stretch at 8 bits (for detectors that need 8-bit).
    saturated_mask, nosignal_mask : (h, w) bool, from the original data.
    stats : range_used_before / range_used_after (fraction of the 16-bit range spanned by
        the p0.5..p99.5 values), contrast_before / contrast_after, contrast_region
        ("board" or "central"), low / high (input values mapped to 0 and 65535),
        saturated_fraction, nosignal_fraction, method.
    """

    image16: np.ndarray
    image8: np.ndarray
    saturated_mask: np.ndarray
    nosignal_mask: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)


def _check_ir(ir: np.ndarray, source: str) -> np.ndarray:
    a = np.asarray(ir)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        # a colour-coded IR file: use the first channel (all channels equal for grey PNGs)
        a = a[:, :, 0]
    if a.ndim != 2 or a.size == 0:
        raise InputError(f"{source}: IR must be a non-empty 2-D array, got shape {a.shape}")
    if a.dtype.kind not in "uif" or a.dtype == np.bool_:
        raise InputError(f"{source}: IR must be numeric, got dtype {a.dtype}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        a = np.where(np.isfinite(a), a, 0.0)
    return a


def _top_code(a: np.ndarray) -> float | None:
    if a.dtype.kind in "ui":
        return float(np.iinfo(a.dtype).max)
    return None


def _check_signal(a: np.ndarray, source: str) -> tuple[float, float]:
    lo, hi = float(a.min()), float(a.max())
    if hi <= 0 and lo >= 0:
        raise InputError(f"{source}: image is all zero (no signal)")
    if hi == lo:
        top = _top_code(a)
        what = "saturated" if top is not None and hi >= top else f"constant ({hi:g})"
        raise InputError(f"{source}: image is {what}: nothing to enhance")
    return lo, hi


def minmax16(ir: np.ndarray, *, source: str = "IR image") -> np.ndarray:
    """The seed method: per-image min and max mapped linearly to 0..65535.

    ir : (h, w) uint8/uint16/float. Returns (h, w) uint16. InputError for an all-zero or
    constant image (``source`` names it in the message).
    """
    a = _check_ir(ir, source).astype(np.float64)
    lo, hi = _check_signal(a, source)
    out = (a - lo) * (65535.0 / (hi - lo))
    return np.clip(np.rint(out), 0, 65535).astype(np.uint16)


def _contrast(values: np.ndarray) -> float:
    """Michelson contrast of the 5th and 95th percentiles of non-negative values."""
    if values.size < 4:
        return 0.0
    p5, p95 = np.percentile(values, [5.0, 95.0])
    s = p95 + p5
    return float((p95 - p5) / s) if s > 0 else 0.0


def _central(a: np.ndarray) -> np.ndarray:
    h, w = a.shape
    return a[h // 4: h - h // 4, w // 4: w - w // 4]


def _range_used(a: np.ndarray, full: float, pct: tuple[float, float] | None = None) -> float:
    """Fraction of ``full`` spanned by the p0.5..p99.5 values of ``a`` (``pct``: those two
    percentiles when already known)."""
    p_lo, p_hi = np.percentile(a, [0.5, 99.5]) if pct is None else pct
    return float(min(1.0, (p_hi - p_lo) / full)) if full > 0 else 0.0


def enhance_ir(
    ir: np.ndarray,
    *,
    method: str = "percentile",
    low_pct: float = 0.5,
    high_pct: float = 99.5,
    clahe: bool = False,
    clahe_clip: float = 2.0,
    clahe_tiles: int = 8,
    gamma: float = 1.0,
    board_mask: np.ndarray | None = None,
    nosignal_level: float | None = None,
    source: str = "IR image",
) -> EnhanceResult:
    """Stretch an IR amplitude image to 16 bits (and 8 bits) for viewing and detection.

    ir : (h, w) uint8 / uint16 / float amplitude (a 3-channel grey file uses channel 0).
    method : ``"percentile"`` maps the ``low_pct`` / ``high_pct`` percentiles to 0 / 65535
        (clipping outside); ``"minmax"`` is :func:`minmax16`.
    clahe : apply CLAHE (``clahe_clip``, ``clahe_tiles`` x ``clahe_tiles`` tiles) to the
        16-bit result. gamma : output = stretched ** (1 / gamma) (gamma > 1 brightens).
    board_mask : optional (h, w) bool; the board contrast is measured there, else in the
        central region (see the module docstring).
    Raises InputError (naming ``source``) for an all-zero, constant or saturated image.
    """
    import cv2

    if method not in METHODS:
        raise InputError(f"unknown enhancement method {method!r}; expected one of {', '.join(METHODS)}")
    if not 0.0 <= low_pct < high_pct <= 100.0:
        raise InputError(f"percentiles must satisfy 0 <= low < high <= 100, got {low_pct}, {high_pct}")
    if gamma <= 0:
        raise InputError(f"gamma must be positive, got {gamma}")
    a = _check_ir(ir, source)
    top = _top_code(a)
    lo_all, hi_all = _check_signal(a, source)
    af = a.astype(np.float64)

    if top is not None:
        saturated = a >= top
    else:
        saturated = (af >= hi_all) if np.count_nonzero(af >= hi_all) > 1 else np.zeros(a.shape, bool)
    # every percentile of the input in one pass over it (np.percentile of several q gives
    # each the value a call of its own would)
    qs = sorted({0.5, 99.5} | ({low_pct, high_pct} if method == "percentile" else set()))
    pv = dict(zip(qs, (float(v) for v in np.percentile(af, qs))))
    if nosignal_level is None:  # "at or near zero" relative to the image's own bright level
        nosignal_level = 1e-3 * pv[99.5]
    nosignal = af <= max(nosignal_level, 0.0)

    if method == "minmax":
        lo, hi = lo_all, hi_all
    else:
        lo, hi = pv[low_pct], pv[high_pct]
        if hi <= lo:  # e.g. a mostly-constant image: fall back to the full range
            lo, hi = lo_all, hi_all
    x = np.clip((af - lo) / (hi - lo), 0.0, 1.0)
    if gamma != 1.0:
        x = x ** (1.0 / gamma)
    img16 = np.rint(x * 65535.0).astype(np.uint16)
    if clahe:
        tiles = max(1, int(clahe_tiles))
        img16 = cv2.createCLAHE(clipLimit=float(clahe_clip), tileGridSize=(tiles, tiles)).apply(img16)
    img8 = (img16 >> 8).astype(np.uint8)

    if board_mask is not None:
        m = np.asarray(board_mask, bool)
        if m.shape != a.shape:
            raise InputError(f"{source}: board mask shape {m.shape} differs from the image {a.shape}")
        region, before, after = "board", af[m], img16[m].astype(np.float64)
    else:
        region, before, after = "central", _central(af).ravel(), _central(img16).astype(np.float64).ravel()
    # integer input: its dtype's code range; float input: its own span from min(0, lo)
    base = 0.0 if top is not None else min(lo_all, 0.0)
    full_in = top if top is not None else max(hi_all - base, 1e-300)
    stats = {
        "method": method + ("+clahe" if clahe else "") + (f"+gamma{gamma:g}" if gamma != 1.0 else ""),
        "low": lo, "high": hi,
        "range_used_before": _range_used(af - base, full_in, (pv[0.5], pv[99.5]) if base == 0.0 else None),
        "range_used_after": _range_used(img16.astype(np.float64), 65535.0),
        "contrast_before": _contrast(before - base),
        "contrast_after": _contrast(after),
        "contrast_region": region,
        "saturated_fraction": float(saturated.mean()),
        "nosignal_fraction": float(nosignal.mean()),
    }
    return EnhanceResult(img16, img8, saturated, nosignal, stats)


def to_float01(image: np.ndarray) -> np.ndarray:
    """Any 8/16-bit or float grey image as float64 in [0, 1] (by dtype range; float: min-max)."""
    a = np.asarray(image)
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    if a.dtype == np.uint16:
        return a.astype(np.float64) / 65535.0
    af = a.astype(np.float64)
    lo, hi = float(np.nanmin(af)), float(np.nanmax(af))
    return (af - lo) / (hi - lo) if hi > lo else np.zeros_like(af)
