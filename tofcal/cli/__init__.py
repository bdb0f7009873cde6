"""The ``tofcal`` command line: a typer app whose commands are thin wrappers over the library.

Every command turns a :class:`tofcal.errors.TofcalError` into one line on stderr and its
exit code (0 ok, 1 error, 2 usage, 3 quality gate failed); ``--debug`` shows the traceback.
"""

from __future__ import annotations

import sys

import typer

from .. import __version__
from ._common import err, state

app = typer.Typer(
    name="tofcal",
    help="Calibration toolkit for RGB + time-of-flight camera rigs.",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        print(f"tofcal {__version__}")
        raise typer.Exit()


@app.callback()
def _global(
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress or log lines on stderr."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    state.quiet = quiet
    state.debug = debug


def _register() -> None:
    from . import calibrate, capture_check, demo, detect, enhance, export, fuse, pattern, refine, register, report, synth, tof_depth

    for mod in (capture_check, detect, enhance, report, export, pattern, synth, register, fuse, refine, tof_depth, demo):
        mod.register(app)
    calibrate.register(app)


_register()


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, map errors to one line and an exit code."""
    from ..errors import EXIT_ERROR, EXIT_USAGE, TofcalError

    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    try:
        rv = app(args=args, prog_name="tofcal", standalone_mode=False)
        # click returns (rather than raises) typer.Exit's code when standalone_mode is False
        if isinstance(rv, int) and not isinstance(rv, bool):
            return rv
    except TofcalError as e:
        if debug:
            raise
        err.print(f"tofcal: error: {e}", markup=False, highlight=False)
        return e.exit_code
    except KeyboardInterrupt:
        err.print("tofcal: interrupted", markup=False)
        return 130
    except typer.Exit as e:
        return e.exit_code
    except typer.Abort:
        err.print("tofcal: aborted", markup=False)
        return EXIT_ERROR
    except OSError as e:  # a read or write the command did not wrap: still one line naming the file
        if debug:
            raise
        where = f"{e.filename}: " if e.filename else ""
        what = e.strerror or str(e) or type(e).__name__
        if e.filename2:
            what = f"{what} (-> {e.filename2})"
        err.print(f"tofcal: error: {where}{what}", markup=False, highlight=False)
        return EXIT_ERROR
    except Exception as e:  # click usage errors (typer vendors click) and real bugs
        if hasattr(e, "show") and hasattr(e, "exit_code"):
            e.show(file=sys.stderr)
            return EXIT_USAGE if e.exit_code == 2 else int(e.exit_code)
        if debug:
            raise
        err.print(f"tofcal: internal error: {type(e).__name__}: {e} (run with `tofcal --debug ...` for the traceback)",
                  markup=False, highlight=False)
        return EXIT_ERROR
    return 0


def run() -> None:
    sys.exit(main())
