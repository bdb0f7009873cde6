"""Raw four-bucket ToF frames with ground truth (``tofcal synth --raw``; docs/synth.md, "Raw ToF").

Per ToF sub-sample (the same rays, board and wall as :func:`tofcal.synth.render_tof_camera`):
amplitude ``a`` (falls with the distance squared and with the reflectance) and radial distance
``r``. Per frequency f a pixel's return is the phasor sum mean(a exp(i 4 pi f r' / c)) over
its sub-samples, so pixels that straddle a depth edge are mixed the way a real sensor mixes
them (differently at each frequency), with r' = ``depth_model.measured_from_true(r)`` (the
sensor's systematic error, on radial distance). Vignetting and the optical blur act on the
phasors; then Q_k = B + A cos(phi + theta_k) (docs/conventions.md, "Raw ToF") with
A = raw_gain * amplitude_ratio[f] * |phasor|, phi = arg + phase_offset_rad[f],
B = raw_gain * amplitude + ambient, shot and read noise sigma_Q^2 = ir_shot_gain * Q +
ir_read_noise^2, quantized to uint16.

Truth per pixel: the amplitude-weighted mean true radial distance (mm) and the mixed pixels
(sub-sample distances spanning more than ``mixed_mm``, or a neighbour that far away, grown by one
pixel for the blur).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .camera import CameraModel
from .errors import InputError
from .depth_model import normalized_pixel_grid
from .rig import DepthModel


@dataclass(frozen=True)
class RawSpec:
    """The raw sensor of ``synth --raw``. frequencies_mhz (20 MHz reaches ~7.5 m, 100 MHz wraps
    every 1.5 m); phase_offset_rad per frequency; amplitude_ratio per frequency (the weak
    low-frequency emitter); raw_gain : signal (electrons, raw counts) per IR count: a brighter emitter or a longer exposure than the IR image; ambient_counts : the offset
    B beyond the signal; mixed_mm : the truth's mixed-pixel threshold."""

    frequencies_mhz: tuple[float, ...] = (20.0, 100.0)
    phase_offset_rad: tuple[float, ...] = (0.7, -0.4)
    amplitude_ratio: tuple[float, ...] = (0.6, 1.0)
    raw_gain: float = 4.0
    ambient_counts: float = 30.0
    mixed_mm: float = 50.0

    def __post_init__(self) -> None:
        n = len(self.frequencies_mhz)
        if n < 2 or len(self.phase_offset_rad) != n or len(self.amplitude_ratio) != n:
            raise InputError("synth: raw needs two or more frequencies, one phase offset and one amplitude "
                             "ratio each")
        if not all(0 < r <= 1 for r in self.amplitude_ratio):
            raise InputError(f"synth: raw amplitude ratios must be in (0, 1], got {list(self.amplitude_ratio)}")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def render_raw_bands(bands, camera: CameraModel, cfg, spec: RawSpec, rng: np.random.Generator | None, *,
                     depth_model: DepthModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The raw frames, true radial distance and mixed pixels (as :func:`tofcal.synth.render_raw_board`) of
    whatever ``bands`` traces: an iterable of (r0, r1, a, s, norm) per band of image rows, a
    (S, r1 - r0, w) the sub-samples' amplitude, s their z-depth (mm), norm the ray norms
    (:func:`tofcal.synth.board_tof_bands`, :func:`tofcal.synth_scene.scene_tof_bands`)."""
    from .depth.tof import C_MM_PER_S
    from .synth_optics import blur as _blur, vignette as _vignette

    w, h = camera.image_size
    grid = normalized_pixel_grid((w, h)) if depth_model.needs_pixel else None
    f = np.asarray(spec.frequencies_mhz, float) * 1e6
    F = len(f)
    amp = np.empty((h, w))
    amp_r = np.empty((h, w))
    spread = np.empty((h, w))
    re = np.empty((F, h, w))
    im = np.empty((F, h, w))
    for r0, r1, a, s, norm in bands:
        r = s * norm
        amp[r0:r1] = a.mean(axis=0)
        amp_r[r0:r1] = (a * r).mean(axis=0)
        spread[r0:r1] = r.max(axis=0) - r.min(axis=0)
        r_meas = depth_model.measured_from_true(
            r, pix_n=np.broadcast_to(grid[r0:r1], r.shape + (2,)) if grid is not None else None)
        for i in range(F):
            phi = (4 * np.pi * f[i] / C_MM_PER_S) * r_meas
            re[i, r0:r1] = (a * np.cos(phi)).mean(axis=0)
            im[i, r0:r1] = (a * np.sin(phi)).mean(axis=0)
    vig = _vignette(camera.image_size, cfg.tof_vignetting)
    amp_b, amp_rb = _blur(amp * vig, cfg.tof_blur_px), _blur(amp_r * vig, cfg.tof_blur_px)
    truth = (amp_rb / amp_b).astype(np.float32)
    A = np.empty((F, h, w))
    phase = np.empty((F, h, w))
    for i in range(F):
        c, sn = _blur(re[i] * vig, cfg.tof_blur_px), _blur(im[i] * vig, cfg.tof_blur_px)
        A[i] = spec.raw_gain * spec.amplitude_ratio[i] * np.hypot(c, sn)
        phase[i] = np.arctan2(sn, c)
    # Q_k = B + A cos(phi + theta_k), theta_k = 0, 90, 180, 270 deg (the default bucket order)
    theta = np.deg2rad([0.0, 90.0, 180.0, 270.0])
    B = spec.raw_gain * amp_b + spec.ambient_counts
    off = np.asarray(spec.phase_offset_rad, float)
    q = (B[None, None] + A[:, None] * np.cos(phase[:, None] + off[:, None, None, None]
                                               + theta[None, :, None, None])).reshape(4 * F, h, w)
    if rng is not None:
        q = q + rng.standard_normal(q.shape) * np.sqrt(cfg.ir_shot_gain * np.clip(q, 0, None)
                                                       + cfg.ir_read_noise ** 2)
    raw = np.clip(np.rint(q), 0, 65535).astype(np.uint16)
    mixed = spread > spec.mixed_mm
    jump = np.zeros((h, w), bool)
    jx = np.abs(np.diff(truth, axis=1)) > spec.mixed_mm
    jy = np.abs(np.diff(truth, axis=0)) > spec.mixed_mm
    jump[:, 1:] |= jx
    jump[:, :-1] |= jx
    jump[1:] |= jy
    jump[:-1] |= jy
    mixed |= jump
    import cv2

    mixed = cv2.dilate(mixed.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return raw, truth, mixed


def npy_bytes(a: np.ndarray) -> bytes:
    """``a`` as the bytes of a .npy file."""
    import io

    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()
