"""Raw continuous-wave ToF frames to depth, amplitude and a per-pixel confidence (``tofcal tof-depth``).

Pure and vectorized on numpy arrays (no loop over pixels):

- :func:`decode_raw`: (4 F, H, W) four-bucket frames -> per-frequency amplitude, wrapped phase
  and offset (the sample model and the bucket convention: docs/conventions.md, "Raw ToF");
- :func:`estimate_noise`: the per-sample noise model sigma_Q^2 = read^2 + gain * B, fitted to the
  four-bucket residual Q0 + Q2 - Q1 - Q3 (pure noise under the model);
- :func:`unwrap`: the wrap counts of all frequencies chosen jointly (any two or more,
  not necessarily integer multiples): the candidate that minimizes the noise-weighted
  disagreement chi^2 of the per-frequency distances, its posterior against the others, the
  weighted-mean distance and its predicted sigma;
- :func:`tof_depth`: all of it plus the amplitude floor, the confidence and z-depth;
- :func:`encode_raw`: the forward model (tests, the synthetic renderer);
- :func:`tof_depth_set`: the job over a capture set's ``raw/``; the CLI writes the files.

The confidence's functional form and units: docs/tof-depth.md.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import InputError

#: speed of light, mm/s
C_MM_PER_S = 299_792_458.0e3
DEFAULT_BUCKETS_DEG = (0.0, 90.0, 180.0, 270.0)
#: the largest distance a default candidate set reaches when the frequencies' common
#: ambiguity range is longer (mm)
MAX_RANGE_MM = 15_000.0


def ambiguity_range_mm(frequency_mhz: float) -> float:
    """c / (2 f): the distance over which the phase of frequency ``f`` (MHz) wraps once, mm."""
    return C_MM_PER_S / (2.0 * float(frequency_mhz) * 1e6)


def common_range_mm(frequencies_mhz) -> float:
    """c / (2 gcd(f)) with the frequencies rounded to 1 kHz: the distance at which every phase
    wraps at once (beyond it the wraps cannot be told apart), mm."""
    khz = [int(round(float(f) * 1000)) for f in frequencies_mhz]
    g = 0
    for k in khz:
        g = math.gcd(g, k)
    return C_MM_PER_S / (2.0 * g * 1e3)


def _check_buckets(buckets_deg) -> np.ndarray:
    b = np.asarray(buckets_deg, float)
    steps = np.sort(np.round(np.mod(b, 360.0), 6))
    if b.shape != (4,) or not np.allclose(steps, DEFAULT_BUCKETS_DEG):
        raise InputError(f"tof: bucket phases must be the four steps 0, 90, 180, 270 deg in any order "
                         f"(a negative sign for a sensor with the opposite convention), got {list(b)}")
    return np.deg2rad(b)


def _check_frequencies(frequencies_mhz) -> np.ndarray:
    f = np.asarray(frequencies_mhz, float).ravel()
    if f.size < 1 or not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise InputError(f"tof: frequencies must be positive numbers in MHz, got {list(f)}")
    if len(np.unique(f)) != f.size:
        raise InputError(f"tof: frequencies must differ, got {list(f)}")
    return f


@dataclass
class Phasors:
    """Per-frequency decoded frames. amplitude, phase, offset, residual : (F, H, W) float64;
    amplitude A and offset B in the raw units, phase in [0, 2 pi) rad with the sensor's phase
    offset removed (phi - phase_offset_rad, wrapped), residual Q0 + Q2 - Q1 - Q3 (pure noise
    under the sample model, variance 4 sigma_Q^2)."""

    amplitude: np.ndarray
    phase: np.ndarray
    offset: np.ndarray
    residual: np.ndarray


def decode_raw(raw: np.ndarray, *, n_frequencies: int, bucket_phases_deg=DEFAULT_BUCKETS_DEG,
               phase_offset_rad=None) -> Phasors:
    """(4 F, H, W) raw frames, frequency-major -> :class:`Phasors`.

    Frame ``4 i + k`` is frequency i's sample Q_k = B + A cos(phi_i + theta_k) with theta_k =
    ``bucket_phases_deg[k]`` (default 0, 90, 180, 270: phi = atan2(Q3 - Q1, Q0 - Q2),
    A = sqrt((Q3 - Q1)^2 + (Q0 - Q2)^2) / 2, B = mean(Q)). phase_offset_rad : (F,) subtracted
    from phi (default 0). docs/conventions.md, "Raw ToF".
    """
    raw = np.asarray(raw)
    F = int(n_frequencies)
    if raw.ndim != 3 or raw.shape[0] != 4 * F:
        raise InputError(f"tof: raw frames must be (4 x {F} frequencies, H, W) = ({4 * F}, H, W), "
                         f"got shape {raw.shape}")
    theta = _check_buckets(bucket_phases_deg)
    off = np.zeros(F) if phase_offset_rad is None else np.asarray(phase_offset_rad, float).ravel()
    if off.shape != (F,):
        raise InputError(f"tof: phase_offset_rad needs one value per frequency ({F}), got {list(off)}")
    q = raw.astype(np.float64).reshape(F, 4, *raw.shape[1:])
    # sum_k Q_k cos(theta_k) = 2 A cos(phi), sum_k Q_k sin(theta_k) = -2 A sin(phi) for the four steps
    re = np.tensordot(np.cos(theta), q, axes=([0], [1])) / 2.0
    im = -np.tensordot(np.sin(theta), q, axes=([0], [1])) / 2.0
    amplitude = np.hypot(re, im)
    phase = np.mod(np.arctan2(im, re) - off[:, None, None], 2 * np.pi)
    offset = q.mean(axis=1)
    residual = np.tensordot(np.round(np.cos(2 * theta)), q, axes=([0], [1]))
    return Phasors(amplitude, phase, offset, residual)


def encode_raw(distance_mm: np.ndarray, amplitude: np.ndarray, offset: np.ndarray, *, frequencies_mhz,
               bucket_phases_deg=DEFAULT_BUCKETS_DEG, phase_offset_rad=None) -> np.ndarray:
    """The forward model: (4 F, H, W) float64 noise-free samples of (H, W) radial distances (mm).

    amplitude, offset : (F, H, W) or (H, W) (the same for every frequency), raw units.
    phi_i = 4 pi f_i d / c + phase_offset_rad[i]; Q = B + A cos(phi + theta_k).
    """
    f = _check_frequencies(frequencies_mhz)
    theta = _check_buckets(bucket_phases_deg)
    F = len(f)
    d = np.asarray(distance_mm, float)
    off = np.zeros(F) if phase_offset_rad is None else np.asarray(phase_offset_rad, float).ravel()
    A = np.broadcast_to(np.asarray(amplitude, float), (F, *d.shape))
    B = np.broadcast_to(np.asarray(offset, float), (F, *d.shape))
    phi = 4 * np.pi * (f[:, None, None] * 1e6) * d[None] / C_MM_PER_S + off[:, None, None]
    q = B[:, None] + A[:, None] * np.cos(phi[:, None] + theta[None, :, None, None])
    return q.reshape(4 * F, *d.shape)


@dataclass(frozen=True)
class NoiseModel:
    """sigma_Q^2 = read_noise^2 + gain * B: the noise of one raw sample at offset B (raw units)."""

    read_noise: float
    gain: float

    def sigma_q(self, offset: np.ndarray) -> np.ndarray:
        return np.sqrt(self.read_noise ** 2 + self.gain * np.clip(offset, 0.0, None))


def estimate_noise(ph: Phasors) -> NoiseModel:
    """The noise model fitted (least squares) to residual^2 / 4 against the offset B over every
    pixel and frequency; a negative gain or read variance is clipped to 0 (and the other refitted)."""
    r2 = (ph.residual ** 2 / 4.0).ravel()
    b = ph.offset.ravel()
    ok = np.isfinite(r2) & np.isfinite(b)
    r2, b = r2[ok], b[ok]
    if r2.size < 2:
        raise InputError("tof: too few pixels to estimate the noise")
    M = np.column_stack([np.ones_like(b), b])
    (var0, gain), *_ = np.linalg.lstsq(M, r2, rcond=None)
    if gain < 0:
        var0, gain = float(r2.mean()), 0.0
    elif var0 < 0:
        var0, gain = 0.0, float((b @ r2) / max(b @ b, 1e-12))
    return NoiseModel(float(np.sqrt(max(var0, 0.0))), float(max(gain, 0.0)))


@dataclass
class Unwrapped:
    """distance_mm : (H, W) the noise-weighted mean of the unwrapped per-frequency distances;
    sigma_mm : its predicted sigma; chi2 : the best candidate's disagreement (chi^2, F - 1 dof);
    wrap_risk : 1 - the chosen candidate's posterior against the others; wraps : (F, H, W) int."""

    distance_mm: np.ndarray
    sigma_mm: np.ndarray
    chi2: np.ndarray
    wrap_risk: np.ndarray
    wraps: np.ndarray


def unwrap(phase: np.ndarray, sigma_phase: np.ndarray, *, frequencies_mhz,
           max_distance_mm: float | None = None) -> Unwrapped:
    """Joint wrap choice over all frequencies.

    phase, sigma_phase : (F, H, W) wrapped phase (rad, offset removed) and its sigma (rad).
    Candidates: every wrap count n_h of the highest frequency up to ``max_distance_mm``
    (default min(c / (2 gcd f), 15 m)); for each, every other frequency takes the wrap whose
    distance is nearest, the candidate's distance is the 1/sigma^2-weighted mean and its
    chi^2 = sum_i (d_i - d)^2 / sigma_i^2. The smallest chi^2 wins; wrap_risk = 1 - 1 / sum_k
    exp(-(chi2_k - chi2_best) / 2) (Gaussian noise, equal prior per candidate).
    """
    f = _check_frequencies(frequencies_mhz)
    phase = np.asarray(phase, float)
    if phase.ndim != 3 or phase.shape[0] != len(f):
        raise InputError(f"tof: phase must be ({len(f)}, H, W), got {phase.shape}")
    R = np.array([ambiguity_range_mm(x) for x in f])
    h = int(np.argmax(f))
    d_max = min(common_range_mm(f), MAX_RANGE_MM) if max_distance_mm is None else float(max_distance_mm)
    K = max(1, int(np.ceil(d_max / R[h] - 1e-9)))
    frac = phase / (2 * np.pi)
    sig_d = np.asarray(sigma_phase, float) / (2 * np.pi) * R[:, None, None]
    w = 1.0 / np.maximum(sig_d, 1e-9) ** 2
    n_h = np.arange(K, dtype=float)[:, None, None]
    d_h = (frac[h][None] + n_h) * R[h]                                # (K, H, W)
    n = np.rint(d_h[None] / R[:, None, None, None] - frac[:, None])   # (F, K, H, W)
    n[h] = n_h
    d_i = (frac[:, None] + n) * R[:, None, None, None]
    wsum = w.sum(axis=0)
    d_mean = (w[:, None] * d_i).sum(axis=0) / wsum                   # (K, H, W)
    chi2 = (w[:, None] * (d_i - d_mean[None]) ** 2).sum(axis=0)
    best = np.argmin(chi2, axis=0)
    pick = best[None]
    chi_best = np.take_along_axis(chi2, pick, 0)[0]
    with np.errstate(over="ignore"):
        z = np.exp(-(chi2 - chi_best[None]) / 2.0).sum(axis=0)
    dist = np.take_along_axis(d_mean, pick, 0)[0]
    wraps = np.take_along_axis(n, np.broadcast_to(pick[None], (len(f), 1) + best.shape), 1)[:, 0]
    return Unwrapped(dist, 1.0 / np.sqrt(wsum), chi_best, 1.0 - 1.0 / z, wraps.astype(np.int64))


@dataclass(frozen=True)
class TofDepthOptions:
    """How raw frames become depth (docs/tof-depth.md).

    frequencies_mhz : modulation frequencies in the order of the frames; phase_offset_rad :
    the sensor's fixed phase offset per frequency (None: 0); bucket_phases_deg : theta_k of
    the four samples of each frequency in file order (docs/conventions.md, "Raw ToF");
    max_distance_mm : the farthest candidate (None: min(c / (2 gcd f), 15 m));
    read_noise, noise_gain : the noise model sigma_Q^2 = read^2 + gain * B (None: fitted to
    the frame's own four-bucket residual); min_snr : the amplitude floor, no depth where any
    frequency's A < min_snr * sigma_Q; ambiguous_risk : no depth where the chosen wrap's
    risk is at least this; confidence scales: sigma_d_mm (predicted noise at which the
    noise cue halves), wrap_risk_scale (risk at which the wrap cue is 1/e), agree_p (the
    chi^2 tail probability below which the agreement cue falls from 1), sigma_grad_mm_px
    (excess neighbour jump, mm per px).
    """

    frequencies_mhz: tuple[float, ...] = (20.0, 100.0)
    phase_offset_rad: tuple[float, ...] | None = None
    bucket_phases_deg: tuple[float, ...] = DEFAULT_BUCKETS_DEG
    max_distance_mm: float | None = None
    read_noise: float | None = None
    noise_gain: float | None = None
    min_snr: float = 2.0
    ambiguous_risk: float = 0.05
    sigma_d_mm: float = 50.0
    wrap_risk_scale: float = 1e-3
    agree_p: float = 0.01
    sigma_grad_mm_px: float = 20.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "frequencies_mhz", tuple(float(x) for x in _check_frequencies(self.frequencies_mhz)))
        if self.phase_offset_rad is not None:
            off = tuple(float(x) for x in np.asarray(self.phase_offset_rad, float).ravel())
            if len(off) != len(self.frequencies_mhz):
                raise InputError(f"tof: phase_offset_rad needs one value per frequency "
                                 f"({len(self.frequencies_mhz)}), got {list(off)}")
            object.__setattr__(self, "phase_offset_rad", off)
        _check_buckets(self.bucket_phases_deg)
        object.__setattr__(self, "bucket_phases_deg", tuple(float(x) for x in self.bucket_phases_deg))
        if (self.read_noise is None) != (self.noise_gain is None):
            raise InputError("tof: give both read_noise and noise_gain, or neither (fitted)")
        for name in ("sigma_d_mm", "wrap_risk_scale", "agree_p", "sigma_grad_mm_px"):
            if not float(getattr(self, name)) > 0:
                raise InputError(f"tof: {name} must be positive, got {getattr(self, name)}")
        if not 0 < float(self.ambiguous_risk) <= 1:
            raise InputError(f"tof: ambiguous_risk must be in (0, 1], got {self.ambiguous_risk}")
        if not float(self.min_snr) >= 0:
            raise InputError(f"tof: min_snr must be >= 0, got {self.min_snr}")


@dataclass
class TofDepth:
    """One shot. depth_mm : (H, W) float64, NaN = no depth (radial unless depth_kind "z");
    amplitude : (H, W) the highest frequency's amplitude (raw units); confidence : (H, W) in
    [0, 1], 0 where there is no depth; cues : the four factors of the confidence and
    sigma_mm (predicted noise), wrap_risk, chi2; noise : the noise model used."""

    depth_mm: np.ndarray
    amplitude: np.ndarray
    confidence: np.ndarray
    depth_kind: str
    cues: dict[str, np.ndarray] = field(repr=False)
    noise: NoiseModel | None = None
    wraps: np.ndarray | None = field(default=None, repr=False)

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.depth_mm)


def _neighbour_excess(d: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(H, W) the largest jump to a valid 4-neighbour beyond 3 sigma of the difference (mm)."""
    out = np.zeros(d.shape)
    H, W = d.shape
    for dy, dx in ((0, 1), (1, 0)):
        a, sa = d[:H - dy, :W - dx], s[:H - dy, :W - dx]
        b, sb = d[dy:, dx:], s[dy:, dx:]
        with np.errstate(invalid="ignore"):
            ex = np.abs(a - b) - 3.0 * np.sqrt(sa * sa + sb * sb)
        ex = np.where(np.isfinite(ex), np.maximum(ex, 0.0), 0.0)
        out[:H - dy, :W - dx] = np.maximum(out[:H - dy, :W - dx], ex)
        out[dy:, dx:] = np.maximum(out[dy:, dx:], ex)
    return out


def _agreement(chi2: np.ndarray, dof: int, p0: float) -> np.ndarray:
    """min(1, P(chi^2_dof > chi2) / p0): 1 while the frequencies agree as well as the noise
    lets them, falling to 0 as the disagreement becomes implausible (mixed pixels)."""
    from scipy.special import gammaincc

    return np.minimum(1.0, gammaincc(dof / 2.0, np.maximum(chi2, 0.0) / 2.0) / p0)


def tof_depth(raw: np.ndarray, options: TofDepthOptions = TofDepthOptions(), *, rays: np.ndarray | None = None,
              source: str = "raw") -> TofDepth:
    """Raw frames of one shot -> depth, amplitude and confidence (docs/tof-depth.md).

    raw : (4 F, H, W) float or integer samples, frequency-major (docs/conventions.md);
    rays : (H, W, 3) the ToF pixels' rays (x_n, y_n, 1) for z-depth (None: radial distance);
    source : the frames' name in errors.
    """
    raw = np.asarray(raw)
    F = len(options.frequencies_mhz)
    if raw.ndim != 3 or raw.shape[0] != 4 * F:
        raise InputError(f"{source}: raw frames must be ({4 * F}, H, W) for {F} frequencies "
                         f"(4 samples each), got shape {raw.shape}")
    if raw.dtype.kind not in "fui":
        raise InputError(f"{source}: raw frames must be float or integer, got {raw.dtype}")
    if rays is not None and np.shape(rays) != (*raw.shape[1:], 3):
        raise InputError(f"{source}: frames are {raw.shape[2]}x{raw.shape[1]} px, the ToF camera's rays are "
                         f"{np.shape(rays)[1]}x{np.shape(rays)[0]}")
    ph = decode_raw(raw, n_frequencies=F, bucket_phases_deg=options.bucket_phases_deg,
                    phase_offset_rad=options.phase_offset_rad)
    if options.read_noise is None:
        noise = estimate_noise(ph)
    else:
        noise = NoiseModel(float(options.read_noise), float(options.noise_gain))
    sigma_q = noise.sigma_q(ph.offset)                                   # (F, H, W)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma_phase = sigma_q / (np.sqrt(2.0) * ph.amplitude)            # four-bucket noise limit
    finite = np.all(np.isfinite(ph.amplitude) & np.isfinite(ph.phase), axis=0)
    strong = np.all(ph.amplitude >= options.min_snr * sigma_q, axis=0) & finite
    sigma_phase = np.where(np.isfinite(sigma_phase), sigma_phase, 1e9)
    u = unwrap(np.where(np.isfinite(ph.phase), ph.phase, 0.0), sigma_phase,
               frequencies_mhz=options.frequencies_mhz, max_distance_mm=options.max_distance_mm)
    valid = strong & (u.wrap_risk < options.ambiguous_risk)
    dist = np.where(valid, u.distance_mm, np.nan)
    sig = np.where(valid, u.sigma_mm, np.nan)
    c_noise = 1.0 / (1.0 + (u.sigma_mm / options.sigma_d_mm) ** 2)
    c_wrap = np.exp(-u.wrap_risk / options.wrap_risk_scale)
    c_agree = _agreement(u.chi2, max(F - 1, 1), options.agree_p)
    c_grad = np.exp(-0.5 * (_neighbour_excess(dist, sig) / options.sigma_grad_mm_px) ** 2)
    conf = np.where(valid, c_noise * c_wrap * c_agree * c_grad, 0.0)
    depth = dist
    kind = "radial"
    if rays is not None:
        depth = dist / np.linalg.norm(np.asarray(rays, float), axis=2)
        kind = "z"
    h = int(np.argmax(options.frequencies_mhz))
    cues = {"noise": c_noise, "wrap": c_wrap, "agree": c_agree, "gradient": c_grad, "sigma_mm": u.sigma_mm,
            "wrap_risk": u.wrap_risk, "chi2": u.chi2, "strong": strong}
    return TofDepth(depth, ph.amplitude[h], np.clip(conf, 0.0, 1.0), kind, cues, noise, u.wraps)


# --- the job over a capture set (tofcal tof-depth) ------------------------------------------------

@dataclass(frozen=True)
class TofDepthJobOptions:
    """depth_kind : "radial" (the sensor's distance) or "z" (needs ``calib``); calib : a results
    dict or file with the ToF camera's intrinsics (z-depth); tof : which ToF camera of the
    calibration (default its first); jobs : shots decoded in parallel (threads); depth : the
    per-shot options, whose frequencies and conventions rig.toml's [tof] overrides."""

    depth_kind: str = "radial"
    calib: Any = None
    tof: str | None = None
    jobs: int = 1
    depth: TofDepthOptions = TofDepthOptions()

    def __post_init__(self) -> None:
        from ..errors import UsageError

        if self.depth_kind not in ("radial", "z"):
            raise UsageError(f"--depth-kind must be radial or z, got {self.depth_kind!r}")
        if self.depth_kind == "z" and self.calib is None:
            raise UsageError("--depth-kind z needs the ToF intrinsics: pass --calib CALIB")
        if int(self.jobs) < 1:
            raise UsageError(f"--jobs must be at least 1, got {self.jobs}")


@dataclass
class TofDepthView:
    """One shot's outputs: PNG bytes of depth (uint16 mm, 0 = none), ir (uint16 amplitude) and
    confidence (uint16, 65535 = 1.0), and its statistics."""

    stem: str
    depth_png: bytes
    ir_png: bytes
    confidence_png: bytes
    stats: dict[str, Any]


@dataclass
class TofDepthJob:
    """root : the source set; depth_kind; rig_toml : the output set's rig.toml text; views : the
    per-shot statistics in stem order; warnings."""

    root: Path
    depth_kind: str
    rig_toml: str
    views: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _png(a: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", a, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:  # pragma: no cover - cv2 encodes any uint16 (h, w) array
        raise InputError("tof-depth: could not encode a PNG")
    return buf.tobytes()


def _u16(a: np.ndarray, scale: float = 1.0) -> np.ndarray:
    return np.clip(np.rint(np.nan_to_num(a * scale, nan=0.0)), 0, 65535).astype(np.uint16)


def raw_frames(path: Path, n_frequencies: int, *, mmap: bool = False) -> np.ndarray:
    """One shot's raw frames from a .npy; InputError naming the file for a wrong shape or dtype."""
    try:
        a = np.load(path, allow_pickle=False, mmap_mode="r" if mmap else None)
    except Exception as e:  # numpy raises several types for a bad file
        raise InputError(f"{path}: cannot read .npy ({e})") from None
    if a.dtype not in (np.float32, np.float64, np.uint16):
        raise InputError(f"{path}: raw frames must be float32 or uint16, got {a.dtype}")
    if a.ndim != 3 or a.shape[0] != 4 * n_frequencies:
        raise InputError(f"{path}: raw frames must be ({4 * n_frequencies}, H, W) (4 samples x {n_frequencies} "
                         f"frequencies), got shape {a.shape}")
    return a


def _out_rig_toml(cfg, depth_kind: str, source: Path) -> str:
    lines = [f"# ToF depth decoded from {source}/raw by `tofcal tof-depth` (docs/tof-depth.md)."]
    if cfg.board:
        lines.append(f'board = "{cfg.board}"')
    lines += ["", "[depth]", "unit_mm = 1.0", f'kind = "{depth_kind}"']
    tofs = [c for c in cfg.cameras if c.kind == "tof"]
    if tofs:
        c = tofs[0]
        lines += ["", f"[cameras.{c.name}]", 'kind = "tof"', 'ir = "ir"', 'depth = "depth"']
        if c.lens_model:
            lines.append(f'lens_model = "{c.lens_model}"')
    return "\n".join(lines) + "\n"


def tof_depth_set(capture_set: str | os.PathLike, options: TofDepthJobOptions = TofDepthJobOptions(), *,
                  on_view: Callable[[TofDepthView], None] | None = None) -> TofDepthJob:
    """Decode every ``SET/raw/<stem>.npy`` with rig.toml's ``[tof]`` into depth, amplitude and
    confidence; ``on_view(TofDepthView)`` gets each shot in stem order (the CLI writes them).

    Every raw file's shape and dtype is checked before the first shot is decoded, so a bad
    input stops the job before anything is handed out. InputError (one line naming the file)
    for a set without rig.toml, [tof] or frequencies, no raw/ files, a wrong shape or dtype,
    or frames whose size is not the calibration's ToF camera's.
    """
    from ..capture import _stem_key, read_rig_toml

    root = Path(capture_set)
    if not root.is_dir():
        raise InputError(f"{root}: no such capture-set folder")
    toml = root / "rig.toml"
    if not toml.is_file():
        raise InputError(f"{toml}: no such file (tof-depth needs its [tof] frequencies_mhz)")
    cfg = read_rig_toml(toml)
    if cfg.tof is None:
        raise InputError(f"{toml}: no [tof] table (tof-depth needs [tof] frequencies_mhz, e.g. [20, 100])")
    opts = TofDepthOptions(**{**{k: getattr(options.depth, k) for k in options.depth.__dataclass_fields__},
                              "frequencies_mhz": cfg.tof.frequencies_mhz,
                              "phase_offset_rad": cfg.tof.phase_offset_rad,
                              "bucket_phases_deg": cfg.tof.bucket_phases_deg})
    F = len(opts.frequencies_mhz)
    raw_dir = root / "raw"
    paths = sorted((p for p in raw_dir.glob("*.npy") if not p.name.startswith(".")),
                   key=lambda p: _stem_key(p.stem)) if raw_dir.is_dir() else []
    if not paths:
        raise InputError(f"{raw_dir}: no raw frames (<stem>.npy)")
    shapes = {p: raw_frames(p, F, mmap=True).shape for p in paths}
    rays = None
    if options.depth_kind == "z":
        rays = _rays_from_calib(options.calib, options.tof)
        for p, s in shapes.items():
            if s[1:] != rays.shape[:2]:
                raise InputError(f"{p}: frames are {s[2]}x{s[1]} px, the calibration's ToF camera is "
                                 f"{rays.shape[1]}x{rays.shape[0]}")
    job = TofDepthJob(root, options.depth_kind, _out_rig_toml(cfg, options.depth_kind, root))
    if cfg.depth_kind_given and cfg.depth_kind != options.depth_kind:
        job.warnings.append(f"{toml}: [depth] kind {cfg.depth_kind!r} describes depth/; the decoded depth is "
                            f"{options.depth_kind!r}")

    def one(p: Path) -> TofDepthView:
        import time

        t0 = time.process_time()
        r = tof_depth(raw_frames(p, F), opts, rays=rays, source=str(p))
        cpu = time.process_time() - t0
        v = r.valid
        stats = {"view": p.stem, "valid": float(v.mean()), "confident": float((r.confidence > 0.5).mean()),
                 "median_sigma_mm": float(np.median(r.cues["sigma_mm"][v])) if v.any() else None,
                 "read_noise": r.noise.read_noise, "noise_gain": r.noise.gain, "cpu_s": cpu}
        return TofDepthView(p.stem, _png(_u16(r.depth_mm)), _png(_u16(r.amplitude)),
                            _png(_u16(r.confidence, 65535.0)), stats)

    from . import map_in_threads

    for view in map_in_threads(one, paths, options.jobs):
        job.views.append(view.stats)
        if on_view is not None:
            on_view(view)
    return job


def _rays_from_calib(calib: Any, tof: str | None) -> np.ndarray:
    """(h, w, 3) rays (x_n, y_n, 1) of the calibration's ToF camera's pixel centres."""
    from ..camera import CameraModel
    from ..formats.results import read_results, rig_view
    from ..geometry import pixel_grid, undistort_pixels

    source = "calibration"
    if not isinstance(calib, dict):
        source = str(calib)
        calib = read_results(calib)
    cams = rig_view(calib)["cameras"]
    tofs = [n for n, c in cams.items() if c.get("kind") == "tof"]
    name = tof or (tofs[0] if tofs else None)
    if name is None or name not in cams:
        raise InputError(f"{source}: no ToF camera {name or ''} (cameras: {', '.join(cams)})".replace("  ", " "))
    try:
        model = CameraModel.from_dict(cams[name], name=name)
    except InputError as e:
        raise InputError(f"{source}: {e}") from None
    w, h = model.image_size
    xy = undistort_pixels(pixel_grid(w, h), model)
    return np.concatenate([xy, np.ones((len(xy), 1))], 1).reshape(h, w, 3)
