"""Capture sets: discovery, pairing by file stem, image and depth loading.

Layout (docs/capture-format.md)::

    SET/rgb/<stem>.<ext>     colour or grey, 8/16-bit, anything OpenCV reads
    SET/ir/<stem>.<ext>      ToF IR amplitude, 8/16-bit image or float .npy (or SET/amplitude/)
    SET/depth/<stem>.<ext>   ToF depth: uint16 PNG/TIFF in depth units (default mm, 0 = invalid) or float .npy
    SET/rig.toml             optional: board, depth unit and kind, priors, [cameras.<name>]

With ``[cameras.<name>]`` tables in rig.toml the set is a rig of named cameras: a colour
camera's images are in ``<name>/`` (key ``images``), a ToF camera's IR and depth in
``ir/`` and ``depth/`` (keys ``ir``, ``depth``). Without them ``rgb/``, ``ir/``, ``depth/``
mean cameras ``rgb`` (colour) and ``tof``. Files are addressed by *stream*: a colour
camera's images are the stream named like the camera, the ToF camera's ``ir`` and
``depth`` (a second ToF camera's ``<name>.ir`` and ``<name>.depth``).

Problems found while loading (unpaired stems, unreadable files, mixed sizes, wrong dtypes)
are collected as one-line messages naming the file; loading never stops at the first.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .board import Board
from .errors import InputError

IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pnm",
              ".webp", ".jp2", ".exr", ".hdr", ".sr", ".ras", ".npy"}
CAMERA_DIRS = {"rgb": ("rgb",), "ir": ("ir", "amplitude"), "depth": ("depth",)}


@dataclass(frozen=True)
class View:
    """One pose of the board: the files that share a stem, by stream key (any may be missing)."""

    stem: str
    files: dict[str, Path] = field(default_factory=dict)

    def path(self, stream: str) -> Path | None:
        return self.files.get(stream)

    @property
    def rgb(self) -> Path | None:
        return self.files.get("rgb")

    @property
    def ir(self) -> Path | None:
        return self.files.get("ir")

    @property
    def depth(self) -> Path | None:
        return self.files.get("depth")


CAMERA_KINDS = ("color", "tof")
#: stream keys a camera may not be named (they name the ToF streams)
RESERVED_NAMES = ("ir", "depth", "amplitude")


@dataclass(frozen=True)
class CameraSpec:
    """One camera of a capture set.

    kind : "color" | "tof"; streams : role -> stream key (a colour camera {"image": key},
    a ToF camera {"ir": key, "depth": key}); lens_model : from rig.toml (None: not given).
    """

    name: str
    kind: str
    streams: dict[str, str]
    lens_model: str | None = None

    @property
    def image_stream(self) -> str:
        """The stream its board corners are detected in (colour images or ToF IR)."""
        return self.streams["image" if self.kind == "color" else "ir"]


@dataclass(frozen=True)
class TofRawConfig:
    """rig.toml's ``[tof]`` table: how the raw frames in ``raw/<stem>.npy`` were taken
    (docs/conventions.md, "Raw ToF"). frequencies_mhz : in frame order; phase_offset_rad :
    per frequency (None: 0); bucket_phases_deg : theta_k of the four samples of each
    frequency in file order (default 0, 90, 180, 270; the opposite sign convention is
    0, -90, -180, -270)."""

    frequencies_mhz: tuple[float, ...]
    phase_offset_rad: tuple[float, ...] | None = None
    bucket_phases_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)


TOF_KEYS = ("frequencies_mhz", "phase_offset_rad", "bucket_phases_deg")


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _numbers(path: Path, key: str, value: Any, n: int | None = None) -> tuple[float, ...]:
    if (not isinstance(value, list) or not value
            or not all(_is_number(x) and math.isfinite(x) for x in value)):
        raise InputError(f"{path}: field 'tof.{key}' must be a list of finite numbers, got {value!r}")
    if n is not None and len(value) != n:
        raise InputError(f"{path}: field 'tof.{key}' needs {n} values, got {len(value)}")
    return tuple(float(x) for x in value)


def read_tof_table(path: Path, table: Any) -> TofRawConfig | None:
    """The [tof] table of rig.toml, None without one; InputError naming rig.toml and the field
    for a missing or malformed value (the frequencies are required)."""
    if table is None:
        return None
    if not isinstance(table, dict):
        raise InputError(f"{path}: field 'tof' must be a table ([tof])")
    if "frequencies_mhz" not in table:
        raise InputError(f"{path}: field 'tof.frequencies_mhz' is missing (the modulation frequencies of "
                         f"the raw frames, e.g. [20, 100])")
    f = _numbers(path, "frequencies_mhz", table["frequencies_mhz"])
    if any(x <= 0 for x in f) or len(set(f)) != len(f):
        raise InputError(f"{path}: field 'tof.frequencies_mhz' must be distinct positive MHz, got {list(f)}")
    off = table.get("phase_offset_rad")
    off = None if off is None else _numbers(path, "phase_offset_rad", off, len(f))
    buckets = _numbers(path, "bucket_phases_deg", table.get("bucket_phases_deg", [0, 90, 180, 270]), 4)
    if sorted(round(b % 360.0, 6) for b in buckets) != [0.0, 90.0, 180.0, 270.0]:
        raise InputError(f"{path}: field 'tof.bucket_phases_deg' must be the steps 0, 90, 180, 270 deg in "
                         f"some order (signs allowed), got {list(buckets)}")
    return TofRawConfig(f, off, buckets)


@dataclass(frozen=True)
class RigConfig:
    """What rig.toml says (all optional)."""

    board: str | None = None
    depth_unit_mm: float = 1.0
    depth_kind: str = "z"
    depth_kind_given: bool = False
    priors: dict[str, dict[str, Any]] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)
    unknown: list[str] = field(default_factory=list)  # keys tofcal does not read (typos)
    cameras: tuple[CameraSpec, ...] = ()  # declared [cameras.*] (empty: the default layout)
    folder_of: dict[str, str] = field(default_factory=dict)  # stream key -> folder name
    tof: TofRawConfig | None = None  # [tof]: the raw frames' frequencies and conventions


#: what rig.toml may hold (docs/capture-format.md); [check] is capture-check's thresholds
RIG_KEYS = {"board": None, "depth": ("unit_mm", "kind"), "priors": None, "check": None, "cameras": None,
            "tof": TOF_KEYS}
CAMERA_KEYS = {"color": ("kind", "images", "lens_model"), "tof": ("kind", "ir", "depth", "lens_model")}


@dataclass
class CaptureSet:
    """A capture set: views paired by stem, the folders found (by stream key) and the rig.

    rig : the cameras (declared in rig.toml, or ``rgb`` + ``tof`` for the default layout),
    only those with at least one folder present; stream_types : stream key -> the kind of
    image it holds, "rgb" (colour), "ir" or "depth" (what the detectors are told).
    """

    root: Path
    views: list[View]
    config: RigConfig
    problems: list[str] = field(default_factory=list)
    folders: dict[str, Path] = field(default_factory=dict)
    rig: list[CameraSpec] = field(default_factory=list)
    stream_types: dict[str, str] = field(default_factory=dict)

    @property
    def cameras(self) -> list[str]:
        """The stream keys present (``rgb``, ``ir``, ``depth`` for the default layout)."""
        return list(self.folders)

    @property
    def named(self) -> bool:
        """The cameras are declared in rig.toml ([cameras.*])."""
        return bool(self.config.cameras)

    def camera(self, name: str) -> CameraSpec:
        for c in self.rig:
            if c.name == name:
                return c
        raise InputError(f"{self.root}: no camera {name!r} (cameras: {', '.join(c.name for c in self.rig)})")

    def stems(self, camera: str) -> list[str]:
        return [v.stem for v in self.views if v.path(camera) is not None]

    def paired(self, *cameras: str) -> list[View]:
        return [v for v in self.views if all(v.path(c) is not None for c in cameras)]


def _stem_key(stem: str) -> tuple:
    """Natural sort: 'Image2' before 'Image10'."""
    import re

    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", stem))


def read_rig_toml(path: Path) -> RigConfig:
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not a TOML text file (byte {e.start} is not UTF-8)") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    depth = raw.get("depth", {})
    if not isinstance(depth, dict):
        raise InputError(f"{path}: field 'depth' must be a table")
    unit = depth.get("unit_mm", 1.0)
    if not _is_number(unit) or not math.isfinite(unit) or unit <= 0:
        raise InputError(f"{path}: field 'depth.unit_mm' must be a positive number, got {unit!r}")
    kind = depth.get("kind", "z")
    if kind not in ("z", "radial"):
        raise InputError(f"{path}: field 'depth.kind' must be 'z' or 'radial', got {kind!r}")
    board = raw.get("board")
    if board is not None:
        from .board import Board

        try:
            Board.parse(str(board))
        except InputError as e:
            raise InputError(f"{path}: field 'board': {e}") from None
    priors = raw.get("priors", {})
    if not isinstance(priors, dict):
        raise InputError(f"{path}: field 'priors' must be a table")
    unknown = [k for k in raw if k not in RIG_KEYS]
    unknown += [f"depth.{k}" for k in depth if k not in RIG_KEYS["depth"]]
    tof = read_tof_table(path, raw.get("tof"))
    unknown += [f"tof.{k}" for k in raw.get("tof", {}) if k not in TOF_KEYS]
    cameras, folder_of = _read_cameras(path, raw.get("cameras"))
    return RigConfig(board=board, depth_unit_mm=float(unit), depth_kind=kind,
                     depth_kind_given="kind" in depth, priors=priors, raw=raw, unknown=unknown,
                     cameras=cameras, folder_of=folder_of, tof=tof)


def _read_cameras(path: Path, table: Any) -> tuple[tuple[CameraSpec, ...], dict[str, str]]:
    """The [cameras.<name>] tables of rig.toml (in file order) and {stream key: folder};
    InputError naming rig.toml and the key for an unknown kind or key, a camera without a
    table, or two streams on one folder."""
    from .camera import LENS_MODELS

    if table is None:
        return (), {}
    if not isinstance(table, dict) or not table:
        raise InputError(f"{path}: field 'cameras' must hold [cameras.<name>] tables")
    n_tof = sum(1 for t in table.values() if isinstance(t, dict) and t.get("kind") == "tof")
    specs, folder_of, owner = [], {}, {}
    for name, t in table.items():
        where = f"{path}: field 'cameras.{name}"
        if not isinstance(t, dict):
            raise InputError(f"{where}' must be a table ([cameras.{name}])")
        if not name or any(ch in name for ch in "/\\. ") or name in RESERVED_NAMES:
            raise InputError(f"{where}': a camera name must be a plain word, not {name!r}"
                             + (" (it names a ToF stream)" if name in RESERVED_NAMES else ""))
        kind = t.get("kind")
        if kind not in CAMERA_KINDS:
            raise InputError(f"{where}.kind' must be one of {', '.join(CAMERA_KINDS)}, got {kind!r}")
        bad = [k for k in t if k not in CAMERA_KEYS[kind]]
        if bad:
            raise InputError(f"{where}.{bad[0]}': unknown key for a {kind} camera "
                             f"(known: {', '.join(CAMERA_KEYS[kind])})")
        lens = t.get("lens_model")
        if lens is not None and lens not in LENS_MODELS:
            raise InputError(f"{where}.lens_model': unknown lens model {lens!r}; known: {', '.join(LENS_MODELS)}")
        if kind == "color":
            streams = {"image": name}
            folders = {name: t.get("images", name)}
        else:
            ir_key, d_key = ("ir", "depth") if n_tof == 1 else (f"{name}.ir", f"{name}.depth")
            streams = {"ir": ir_key, "depth": d_key}
            folders = {ir_key: t.get("ir", "ir" if n_tof == 1 else f"{name}_ir"),
                       d_key: t.get("depth", "depth" if n_tof == 1 else f"{name}_depth")}
        for key, folder in folders.items():
            if not isinstance(folder, str) or not folder or Path(folder).is_absolute() or ".." in Path(folder).parts:
                raise InputError(f"{where}': folder {folder!r} must be a folder name inside the capture set")
            if folder in owner:
                raise InputError(f"{where}': folder {folder}/ is already camera {owner[folder]!r}'s; "
                                 f"two cameras cannot share a folder")
            owner[folder] = name
            folder_of[key] = folder
        specs.append(CameraSpec(name, kind, streams, lens))
    return tuple(specs), folder_of


def load_capture_set(root: str | os.PathLike) -> CaptureSet:
    """Discover a capture set. InputError if the folder or every camera folder is missing."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise InputError(f"{root}: is a file, not a capture-set folder (rgb/, ir/, depth/)")
    if not root.is_dir():
        raise InputError(f"{root}: no such capture-set folder")
    folders: dict[str, Path] = {}
    problems: list[str] = []
    config = read_rig_toml(root / "rig.toml") if (root / "rig.toml").is_file() else RigConfig()
    if config.cameras:
        for key, name in config.folder_of.items():
            if not (root / name).is_dir():
                cam = next(c for c in config.cameras if key in c.streams.values())
                role = next(r for r, k in cam.streams.items() if k == key)
                field_name = {"image": "images"}.get(role, role)
                raise InputError(f"{root / 'rig.toml'}: field 'cameras.{cam.name}.{field_name}': folder "
                                 f"{root / name} does not exist")
            folders[key] = root / name
        rig = list(config.cameras)
        types = {c.streams[r]: ("rgb" if r == "image" else r) for c in rig for r in c.streams}
    else:
        for cam, names in CAMERA_DIRS.items():
            found = [root / n for n in names if (root / n).is_dir()]
            if len(found) > 1:
                problems.append(f"{root}: both {found[0].name}/ and {found[1].name}/ exist; using {found[0].name}/")
            if found:
                folders[cam] = found[0]
        if not folders:
            raise InputError(f"{root}: no rgb/, ir/ (or amplitude/) or depth/ folder: not a capture set "
                             f"(see docs/capture-format.md)")
        rig = []
        if "rgb" in folders:
            rig.append(CameraSpec("rgb", "color", {"image": "rgb"}))
        if "ir" in folders or "depth" in folders:
            rig.append(CameraSpec("tof", "tof", {"ir": "ir", "depth": "depth"}))
        types = {"rgb": "rgb", "ir": "ir", "depth": "depth"}
    for k in config.unknown:
        problems.append(f"{root / 'rig.toml'}: unknown key {k!r} ignored (known: board, depth.unit_mm, "
                        f"depth.kind, priors, check, cameras, tof.{', tof.'.join(TOF_KEYS)})")
    by_cam: dict[str, dict[str, Path]] = {}
    for cam, folder in folders.items():
        files: dict[str, Path] = {}
        for p in sorted(folder.iterdir()):
            if p.name.startswith(".") or not p.is_file():
                continue
            if p.suffix.lower() not in IMAGE_EXTS:
                problems.append(f"{p}: not an image format tofcal reads; ignored")
                continue
            if p.stem in files:
                problems.append(f"{p}: stem {p.stem!r} already taken by {files[p.stem].name}; ignored")
                continue
            files[p.stem] = p
        if not files:
            problems.append(f"{folder}: empty folder")
        by_cam[cam] = files
    stems = sorted(set().union(*[set(f) for f in by_cam.values()]), key=_stem_key)
    views = [View(s, {c: files[s] for c, files in by_cam.items() if s in files}) for s in stems]
    for v in views:
        have = [c for c in by_cam if v.path(c) is not None]
        missing = [c for c in by_cam if v.path(c) is None]
        if missing and have:
            problems.append(f"{v.path(have[0])}: unpaired stem {v.stem!r} (no "
                            f"{', '.join(folders[m].name + '/' for m in missing)} file)")
    # a depth-only folder is allowed (depth-only checks); callers decide
    rig = [c for c in rig if any(k in folders for k in c.streams.values())]
    return CaptureSet(root=root, views=views, config=config, problems=problems, folders=folders, rig=rig,
                      stream_types={k: t for k, t in types.items() if k in folders})


def read_image(path: str | os.PathLike, *, grey: bool = False) -> np.ndarray:
    """Read an image as stored (8/16-bit, grey or BGR) or a float .npy.

    grey=True converts colour to single-channel. InputError names the file and the problem.
    """
    import cv2

    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not an image file")
    if not path.is_file():
        raise InputError(f"{path}: no such file" + (" (a broken or looping symlink)" if path.is_symlink() else ""))
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty file")
    if path.suffix.lower() == ".npy":
        img = _read_npy(path)
        if img.dtype.kind not in "fui" or img.ndim not in (2, 3):
            raise InputError(f"{path}: expected a 2-D numeric array, got {img.dtype} of shape {img.shape}")
    else:
        try:
            with _decoder_messages_silenced():
                img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        except cv2.error as e:  # e.g. a header declaring more pixels than OpenCV allows
            msg = " ".join(str(e).split())
            why = " (its declared size exceeds OpenCV's limit)" if "MAX_IMAGE_PIXELS" in msg else ""
            raise InputError(f"{path}: unreadable or corrupted image{why}") from None
        if img is None:
            raise InputError(f"{path}: unreadable or truncated image")
    if img.size == 0:
        raise InputError(f"{path}: image has no pixels")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim == 3 and img.shape[2] in (1, 2):  # grey (and grey + alpha)
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] != 3:
        raise InputError(f"{path}: {img.shape[2]} channels; expected grey (1), colour (3) or colour + alpha (4)")
    if img.dtype not in (np.uint8, np.uint16) and img.dtype.kind != "f":
        if img.dtype.kind in "iu" and img.min() >= 0 and img.max() <= 65535:
            img = img.astype(np.uint16)
        else:
            raise InputError(f"{path}: unsupported dtype {img.dtype}; expected 8/16-bit or float")
    if grey and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.size == 0:
        raise InputError(f"{path}: image has no pixels")
    return img


def _read_npy(path: Path) -> np.ndarray:
    """A .npy array; InputError naming ``path`` for a bad file, including a header whose
    shape needs more bytes than the file holds (checked before anything is allocated)."""
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f, max_header_size=10000)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f, max_header_size=10000)
            else:
                raise ValueError(f"unknown .npy version {version}")
            need = int(np.prod(shape, dtype=object)) * dtype.itemsize
            have = path.stat().st_size - f.tell()
        if dtype.hasobject:
            raise ValueError("object arrays are not images")
        if need > have:
            raise ValueError(f"its header declares shape {shape} of {dtype} ({need} bytes), the file holds "
                             f"{have} (truncated?)")
        return np.load(path, allow_pickle=False)
    except Exception as e:  # numpy raises several types for a bad file
        raise InputError(f"{path}: cannot read .npy ({' '.join(str(e).split())[:200]})") from None


@contextlib.contextmanager
def _decoder_messages_silenced():
    """Keep libpng / libtiff messages ("libpng error: Read Error", OpenCV [ WARN] lines) off
    stderr while one image is decoded: a bad file gets tofcal's one-line error instead."""
    import cv2

    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    fd = 2  # the C stderr the decoders write to (sys.stderr may be a Python-level capture)
    try:
        saved = os.dup(fd)
    except OSError:  # no fd 2: nothing to hide
        saved = None
    try:
        if saved is not None:
            with contextlib.suppress(Exception):
                sys.stderr.flush()
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), fd)
        yield
    finally:
        if saved is not None:
            os.dup2(saved, fd)
            os.close(saved)
        cv2.utils.logging.setLogLevel(level)


def read_depth(path: str | os.PathLike, *, unit_mm: float = 1.0) -> np.ndarray:
    """ToF depth as float64 mm, NaN where invalid (0, negative or non-finite)."""
    img = read_image(path)
    if img.ndim != 2:
        raise InputError(f"{path}: depth must be single-channel, got {img.shape[2]} channels")
    if img.dtype == np.uint8:
        raise InputError(f"{path}: 8-bit depth cannot hold mm; expected uint16 or float")
    d = img.astype(np.float64) * unit_mm
    d[~np.isfinite(d) | (d <= 0)] = np.nan
    return d


def confidence_path_for(depth_path: str | os.PathLike) -> Path:
    """Where the per-pixel confidence of a depth map lives (``tofcal tof-depth`` writes it):
    ``SET/confidence/<stem>.png`` beside ``SET/depth/``, or ``<folder>_confidence/`` beside
    another depth folder. The file may not exist."""
    p = Path(depth_path)
    folder = "confidence" if p.parent.name == "depth" else f"{p.parent.name}_confidence"
    return p.parent.parent / folder / f"{p.stem}.png"


def read_confidence(path: str | os.PathLike) -> np.ndarray:
    """A confidence map as float64 in [0, 1] (uint16: 65535 = 1.0; uint8: 255 = 1.0; float as is)."""
    img = read_image(path)
    if img.ndim != 2:
        raise InputError(f"{path}: a confidence map must be single-channel, got {img.shape[2]} channels")
    scale = {np.dtype(np.uint16): 65535.0, np.dtype(np.uint8): 255.0}.get(img.dtype, 1.0)
    c = img.astype(np.float64) / scale
    if not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1 + 1e-9:
        raise InputError(f"{path}: confidence values must be in [0, 1]")
    return c


def image_size_of(img: np.ndarray) -> tuple[int, int]:
    """(width, height) of an image array."""
    return (int(img.shape[1]), int(img.shape[0]))


def check_sizes(cs: CaptureSet) -> list[str]:
    """One line per file whose size differs from the majority of its folder (reads headers)."""
    import cv2
    from collections import Counter

    out: list[str] = []
    for cam in cs.cameras:
        sizes: dict[Path, tuple[int, int]] = {}
        for v in cs.views:
            p = v.path(cam)
            if p is None:
                continue
            try:
                img = read_image(p)
            except InputError as e:
                out.append(str(e))
                continue
            sizes[p] = image_size_of(img)
        if not sizes:
            continue
        common = Counter(sizes.values()).most_common(1)[0][0]
        for p, s in sizes.items():
            if s != common:
                out.append(f"{p}: image size {s[0]}x{s[1]} differs from the {common[0]}x{common[1]} of the rest of "
                           f"{cs.folders[cam].name}/")
    del cv2
    return out


def file_signature(view: View, cameras: tuple[str, ...]) -> tuple:
    """(stream, path, size, mtime_ns) of each file of a view: what the ``--watch`` loops
    (capture-check, fuse) compare to see a view arrive or change."""
    sig = []
    for cam in cameras:
        p = view.path(cam)
        if p is None:
            sig.append((cam, None))
            continue
        try:
            st = Path(p).stat()
            sig.append((cam, str(p), st.st_size, st.st_mtime_ns))
        except OSError:
            sig.append((cam, str(p), None, None))
    return tuple(sig)


def board_for(spec: str | None, capture_root: Path | None = None) -> Board:
    """The board from ``spec`` (--board), else from ``capture_root``/rig.toml; InputError if
    neither gives one (naming the rig.toml and any unknown keys in it)."""
    if spec:
        return Board.parse(spec)
    where = (Path(capture_root) / "rig.toml") if capture_root is not None else Path("SET/rig.toml")
    has = ""
    if capture_root is not None and where.is_file():
        cfg = read_rig_toml(where)
        if cfg.board:
            return Board.parse(cfg.board)
        typos = ", ".join(repr(k) for k in cfg.unknown)
        has = " (it has no 'board' key" + (f"; unknown keys: {typos}" if typos else "") + ")"
    raise InputError(f"no board given: pass --board SPEC (e.g. checkerboard:9x6:40) or set 'board' in "
                     f"{where}{has}")
