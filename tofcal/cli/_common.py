"""Shared CLI plumbing: global flags, consoles, one-line errors, 'Wrote' lines.

Results go to stdout; progress, logs and warnings to stderr; ``--quiet`` silences stderr
chatter (errors are always printed).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rich.console import Console


@dataclass
class State:
    quiet: bool = False
    debug: bool = False


state = State()
out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def info(msg: str, *, markup: bool = False) -> None:
    """A progress / log line on stderr (silenced by --quiet).

    ``msg`` is printed literally (paths and "[depth]" survive); markup=True renders rich markup.
    """
    if not state.quiet:
        err.print(msg, markup=markup)


def warn(msg: str) -> None:
    """A warning line on stderr (silenced by --quiet); ``msg`` is printed literally."""
    if not state.quiet:
        from rich.markup import escape

        err.print(f"[yellow]warning:[/yellow] {escape(msg)}")


def wrote(path: str | Path) -> None:
    """The closing 'Wrote <path>' line of a command (stderr, so stdout stays data)."""
    if not state.quiet:
        err.print(f"Wrote {path}", markup=False)


def show_progress() -> bool:
    """Whether to draw progress bars: not with --quiet, and not into a pipe or file."""
    return not state.quiet and err.is_terminal


def progress():
    """A rich progress bar on stderr, disabled by --quiet."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=err, transient=True,
                    disable=not show_progress())  # a pipe gets no bar (nor a blank line)


def board_from_option(spec: str | None, capture_root: Path | None = None):
    """The board from --board, else from SET/rig.toml; InputError if neither gives one."""
    from ..capture import board_for

    return board_for(spec, capture_root)


def check_detections_target(path: str | Path, option: str = "-o") -> None:
    """InputError unless ``path`` is absent, empty or a tofcal detections file.

    A detections file is read as a cache and then replaced; any other file (a calib.json
    given by mistake, an image) would be lost, so it is refused.
    """
    import json

    from ..errors import InputError

    path = Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        return
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        schema = d.get("schema") if isinstance(d, dict) else None
    except (OSError, UnicodeDecodeError, ValueError):
        schema = None
    if schema != "tofcal.detections":
        what = f"schema {schema!r}" if schema else "not a detections JSON"
        raise InputError(f"{path}: exists and is not a tofcal detections file ({what}); refusing to "
                         f"replace it: give {option} another file name or remove it")


def check_not_inputs(targets, cs) -> None:
    """InputError if an output path is one of capture set ``cs``'s input files (never
    replaced, not even with --force: it is the raw data) or lies inside one of its image
    folders (an image written there would be read as a view on the next run)."""
    from ..errors import InputError

    inputs = {p.resolve() for v in cs.views for p in v.files.values()}
    image_dirs = {Path(f).resolve(): Path(f).name for f in cs.folders.values()}
    for t in targets:
        r = Path(t).resolve()
        if r in inputs:
            raise InputError(f"{t}: is an input image of {cs.root}; refusing to replace it "
                             f"(write the output somewhere else)")
        for d, c in image_dirs.items():
            if d in r.parents:
                raise InputError(f"{t}: is inside {cs.root}/{c}/, an image folder of the set: tofcal "
                                 f"writes nothing there, where it would be read as an input (write the "
                                 f"output somewhere else)")
