"""Which units a batch runs: a folder of capture sets or a CSV / JSON manifest.

- a folder: every sub-folder that holds a capture set (rig.toml or an rgb/ folder or any
  camera folder of tofcal.capture) is one unit, its id the sub-folder name, in name order;
- a CSV with a header ``id,path[,rig_toml]`` or a JSON list of ``{"id", "path",
  "rig_toml"}`` objects (or ``{"units": [...]}``): paths relative to the manifest's folder.

``rig_toml`` (optional) is a per-unit rig.toml used instead of the one in the set;
``time_limit_s`` (optional) the unit's own time limit (a unit kind known to take longer).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class Unit:
    """One unit: its id (a file-name-safe string), capture-set folder, optional rig.toml and
    time limit (s; None: the run's)."""

    id: str
    path: Path
    rig_toml: Path | None = None
    time_limit_s: float | None = None


def _is_capture_set(folder: Path) -> bool:
    from ..capture import CAMERA_DIRS

    if (folder / "rig.toml").is_file():
        return True
    return any((folder / n).is_dir() for names in CAMERA_DIRS.values() for n in names)


def load_units(source: str | os.PathLike | list[Unit]) -> list[Unit]:
    """The units of ``source`` (a folder, a .csv or .json manifest, or a list of Unit).

    InputError (one line naming the file) for a missing source, a bad manifest, a unit id
    that is not file-name safe or given twice, a missing unit folder.
    """
    if isinstance(source, (list, tuple)):
        units = list(source)
        where = "units"
    else:
        p = Path(source)
        where = str(p)
        if p.is_dir():
            units = [Unit(d.name, d) for d in sorted(p.iterdir()) if d.is_dir() and _is_capture_set(d)]
            if not units:
                raise InputError(f"{p}: no unit capture sets (sub-folders with rig.toml or camera folders)")
        elif p.is_file():
            units = _read_manifest(p)
        else:
            raise InputError(f"{p}: no such folder or manifest")
    seen: set[str] = set()
    for u in units:
        if not _ID_RE.match(u.id):
            raise InputError(f"{where}: unit id {u.id!r} is not file-name safe (letters, digits, . _ -)")
        if u.id in seen:
            raise InputError(f"{where}: unit id {u.id!r} given twice")
        seen.add(u.id)
        if not Path(u.path).is_dir():
            raise InputError(f"{where}: unit {u.id}: no such capture-set folder {u.path}")
        if u.time_limit_s is not None and not u.time_limit_s > 0:
            raise InputError(f"{where}: unit {u.id}: time_limit_s must be positive, got {u.time_limit_s}")
        if u.rig_toml is not None and not Path(u.rig_toml).is_file():
            raise InputError(f"{where}: unit {u.id}: no such rig.toml {u.rig_toml}")
    return units


def _read_manifest(p: Path) -> list[Unit]:
    base = p.parent
    rows: list[dict]
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: cannot read ({e})") from None
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except ValueError as e:
            raise InputError(f"{p}: not valid JSON ({e})") from None
        rows = data.get("units") if isinstance(data, dict) else data
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise InputError(f"{p}: expected a list of {{\"id\", \"path\"}} objects (or {{\"units\": [...]}})")
    elif p.suffix.lower() == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
        if rows and not {"id", "path"} <= set(rows[0]):
            raise InputError(f"{p}: the CSV header must name the columns id,path[,rig_toml][,time_limit_s]")
    else:
        raise InputError(f"{p}: a manifest must be .csv or .json (or give a folder of unit sets)")
    out = []
    for i, r in enumerate(rows):
        if not r.get("id") or not r.get("path"):
            raise InputError(f"{p}: unit {i + 1}: needs an id and a path")
        rt = r.get("rig_toml") or None
        tl = r.get("time_limit_s")
        try:
            tl = None if tl in (None, "") else float(tl)
        except (TypeError, ValueError):
            raise InputError(f"{p}: unit {r['id']}: time_limit_s must be a number, got {tl!r}") from None
        out.append(Unit(str(r["id"]), (base / str(r["path"])).absolute(),
                        None if rt is None else (base / str(rt)).absolute(), tl))
    if not out:
        raise InputError(f"{p}: the manifest lists no units")
    return out


def input_hash(unit: Unit) -> str:
    """sha256 over (relative path, size, mtime) of every file of the unit's set and its
    rig.toml: cheap on shared storage (no file is read); any change, copy or touch of an
    input re-runs the unit."""
    h = hashlib.sha256()
    root = Path(unit.path)
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in sorted(filenames):
            f = Path(dirpath) / name
            st = f.stat()
            h.update(f"{f.relative_to(root).as_posix()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    if unit.rig_toml is not None:
        st = Path(unit.rig_toml).stat()
        h.update(f"rig.toml={Path(unit.rig_toml).resolve()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()
